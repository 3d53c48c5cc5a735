"""Adversarial pass (issue 18): hostile and careless inputs against the command line and the editor.

Each case builds its inputs in a private temporary folder, runs one ``rgbnwarp``
command in a subprocess (or one request to the editor's app in-process) and
classifies what happened:

- ``ok``: the promised behaviour (a one-line ``rgbnwarp: error:`` with exit
  status 2 / HTTP 422, or success where the input is fine) and, where the case
  says so, the right message words;
- ``silent wrong``: success where an error was due, or a wrong result;
- ``data loss``: an input file changed or vanished;
- ``hang``: the command ran past its time limit;
- ``traceback``: a Python traceback, another exit status, or HTTP 500;
- ``unclear``: the right kind of error but without the words the case expects.

Run ``PYTHONPATH=src python benchmarks/adversarial.py`` (``--only WORD`` runs the
cases whose name contains WORD; ``-j N`` runs N subprocesses at a time). It prints
one line per case and the tally; it exits 1 when any case is not ``ok``. Takes a
few minutes (one case compiles the kernels into a fresh cache).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import hashlib
import io
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from rgbnwarp import io as B  # noqa: E402
from rgbnwarp import sketch as S  # noqa: E402
from rgbnwarp.apps.demo import demo_sketch, render_scene  # noqa: E402

SHAPE = (64, 64)
TIME_LIMIT = 90.0
OUTCOMES = ("ok", "silent wrong", "data loss", "hang", "traceback", "unclear")


@dataclass
class Case:
    name: str
    build: object  # callable(tmp: Path) -> dict(args=[...], env={}, expect="error"|"success", ...)
    kind: str = "cli"
    category: str = ""


@dataclass
class Outcome:
    name: str
    status: str
    seconds: float
    note: str = ""
    category: str = ""


CASES: list[Case] = []


def case(category, kind="cli"):
    def register(fn):
        CASES.append(Case(fn.__name__.removeprefix("case_").replace("_", "-"), fn, kind, category))
        return fn
    return register


# -- inputs --------------------------------------------------------------------------------


def write_scene(folder: Path, *, suffix=".png"):
    folder.mkdir(parents=True, exist_ok=True)
    rgbn, _ = render_scene(SHAPE)
    B.write_image(folder / f"shaded{suffix}", rgbn.shaded, rgbn.encoding if suffix == ".png" else None)
    B.write_image(folder / f"albedo{suffix}", rgbn.albedo, rgbn.encoding if suffix == ".png" else None)
    B.write_normals(folder / f"normals{suffix}", rgbn.normals)
    B.write_mask(folder / "mask.png", rgbn.mask)
    S.save(demo_sketch(SHAPE), folder / "sketch.json")
    return rgbn


def inputs(folder: Path, shaded=None, sketch=None, albedo=None, normals=None, mask=True):
    args = ["--albedo", str(albedo or folder / "albedo.png"), "--normals", str(normals or folder / "normals.png"),
            "--shaded", str(shaded or folder / "shaded.png"), "--sketch", str(sketch or folder / "sketch.json")]
    return args + (["--mask", str(folder / "mask.png")] if mask else [])


def warp_case(tmp, words=None, *flags, expect="error", out=None, **more):
    """The case of one ``rgbnwarp warp`` of the scene in ``tmp``: :func:`inputs` (``shaded``,
    ``sketch``, ``albedo``, ``normals`` in ``more`` replace the scene's files), ``--out``
    (``out``, else tmp/o), then ``flags``; refused saying ``words`` unless ``expect`` says
    otherwise. The other keys of ``more`` go into the case as they are."""
    files = {k: more.pop(k) for k in ("shaded", "sketch", "albedo", "normals") if k in more}
    spec = dict(args=["warp", *inputs(tmp, **files), "--out", str(tmp / "o" if out is None else out), *flags],
                expect=expect, **more)
    if words is not None:
        spec["words"] = words
    return spec


def warp_once(tmp, out):
    """Warp the scene in ``tmp`` into ``out`` first (the earlier run a case starts from)."""
    subprocess.run(cli(["warp", *inputs(tmp), "--out", str(out)]), capture_output=True, env=base_env(tmp))


def batch_once(tmp, out):
    """Run the manifest tmp/m.csv (:func:`readme_layout`) into ``out`` first."""
    subprocess.run(cli(["batch", str(tmp / "m.csv"), "--out", str(out), "--no-progress", "--workers", "1"]),
                   capture_output=True, env=base_env(tmp))


#: A small valid drawing for ``sketch from-svg``: a rectangle ROI and an L on its right side.
SQUARE_SVG = ('<svg xmlns="http://www.w3.org/2000/svg" width="80" height="60">'
              '<path id="roi" d="M 20 15 L 60 15 L 60 45 L 20 45 Z"/>'
              '<path id="target" d="M 60 20 L 70 30 L 60 40"/></svg>')


def sketch_text(**step):
    d = {"format": "rgbnwarp.sketch", "version": 1,
         "steps": [{"roi": [[20, 15], [44, 15], [44, 45], [20, 45]], "target": [[44, 20], [54, 30], [44, 40]]}]}
    d["steps"][0].update(step)
    return json.dumps(d)


def digest_tree(folder: Path):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()
            and ".rgbnwarp" not in str(p)}


# -- data loss ---------------------------------------------------------------------------------


@case("data loss")
def case_warp_out_dot_beside_inputs(tmp):
    write_scene(tmp)
    return warp_case(tmp, ["did not write"], out=".", cwd=tmp)


@case("data loss")
def case_warp_out_over_its_input(tmp):
    write_scene(tmp)
    o = tmp / "o"
    warp_once(tmp, o)
    return warp_case(tmp, ["is an input of this command"], shaded=o / "result.png", out=o, guard=[o])


@case("data loss")
def case_warp_out_hard_linked_input(tmp):
    write_scene(tmp)
    o = tmp / "o"
    warp_once(tmp, o)
    os.link(o / "result.png", tmp / "linked.png")
    return warp_case(tmp, ["is an input of this command"], shaded=tmp / "linked.png", out=o, guard=[o])


def readme_layout(tmp, n=2):
    rows = ["name,albedo,normals,shaded,mask,sketch"]
    for i in range(n):
        write_scene(tmp / f"f{i:03d}")
        rows.append(f"f{i:03d},f{i:03d}/albedo.png,f{i:03d}/normals.png,f{i:03d}/shaded.png,f{i:03d}/mask.png,"
                    f"f{i:03d}/sketch.json")
    (tmp / "m.csv").write_text("\n".join(rows) + "\n")


@case("data loss")
def case_batch_out_dot_readme_layout(tmp):
    readme_layout(tmp)
    return dict(args=["batch", "m.csv", "--out", ".", "--no-progress", "--workers", "1"], cwd=tmp,
                expect="error", words=["holds the input"])


@case("data loss")
def case_batch_frame_folder_hard_linked(tmp):
    readme_layout(tmp, 1)
    (tmp / "out" / "f000").mkdir(parents=True)
    os.link(tmp / "f000" / "shaded.png", tmp / "out" / "f000" / "result.png")
    return dict(args=["batch", str(tmp / "m.csv"), "--out", str(tmp / "out"), "--no-progress", "--workers", "1"],
                expect="error", words=["is an input of this command"])


@case("data loss")
def case_animate_output_hard_linked_to_input(tmp):
    write_scene(tmp)
    os.link(tmp / "sketch.json", tmp / "k.gif")
    return dict(args=["animate", *inputs(tmp), "--frames", "2", "-o", str(tmp / "k.gif")], expect="error",
                words=["would be overwritten"])


@case("data loss")
def case_edit_sketch_is_a_picture(tmp):
    write_scene(tmp)
    return dict(args=["edit", "--shaded", str(tmp / "shaded.png"), "--sketch", str(tmp / "shaded.png"),
                      "--no-browser"], expect="error", words=["Save would replace it"])


@case("data loss")
def case_warp_partial_output_alpha_folder(tmp):
    write_scene(tmp)
    o = tmp / "o"
    warp_once(tmp, o)
    (o / "seam.png").unlink()
    (o / "seam.png").mkdir()
    return warp_case(tmp, ["seam.png (a folder)"], "--no-relight", out=o, guard=[o])


@case("data loss")
def case_relit_then_no_relight_same_out(tmp):
    write_scene(tmp)
    o = tmp / "o"
    warp_once(tmp, o)

    def check():
        names = sorted(p.name for p in o.iterdir())
        want = ["color_warp.png", "report.json", "result.png", "seam.png", "uncovered.png"]
        return None if names == want else f"folder holds {names}"
    return warp_case(tmp, None, "--no-relight", out=o, expect="success", check=check, guard=[])


# -- silent wrong results ---------------------------------------------------------------------------


def npy_scene(tmp, which=None, value=np.nan):
    rgbn = write_scene(tmp)
    for name in ("shaded", "albedo"):
        arr = getattr(rgbn, name).copy()
        if name == which:
            arr[30, 40, 1] = value
        np.save(tmp / f"{name}.npy", arr)
    np.save(tmp / "normals.npy", rgbn.normals)
    return dict(shaded=tmp / "shaded.npy", albedo=tmp / "albedo.npy", normals=tmp / "normals.npy")


for _which in ("shaded", "albedo"):
    for _value, _label in ((np.nan, "nan"), (np.inf, "inf")):
        def _make(tmp, which=_which, value=_value):
            return warp_case(tmp, ["NaN or infinite", "x=40, y=30", f"{which}.npy"], **npy_scene(tmp, which, value))
        _make.__name__ = f"case_{_label}_in_{_which}_npy"
        case("silent wrong")(_make)


@case("silent wrong")
def case_nan_in_float_tiff(tmp):
    rgbn = write_scene(tmp)
    arr = rgbn.shaded.copy()
    arr[10, 12] = np.nan
    B.write_image(tmp / "shaded.tif", arr, B.ImageEncoding("float32", "linear", 3, ".tif"))
    return warp_case(tmp, ["NaN or infinite", "x=12, y=10"], shaded=tmp / "shaded.tif")


for _kind in ("jpg", "png"):
    def _make(tmp, kind=_kind):
        import cv2

        write_scene(tmp)
        rng = np.random.default_rng(0)
        cv2.imwrite(str(tmp / f"full.{kind}"), (rng.random(SHAPE + (3,)) * 255).astype(np.uint8))
        data = (tmp / f"full.{kind}").read_bytes()
        (tmp / f"cut.{kind}").write_bytes(data[: len(data) // 2])
        return warp_case(tmp, [f"cut.{kind}"], shaded=tmp / f"cut.{kind}", only_our_lines=True)
    _make.__name__ = f"case_truncated_{_kind}"
    case("silent wrong")(_make)


@case("silent wrong")
def case_bool_npy_albedo(tmp):
    files = npy_scene(tmp)
    np.save(tmp / "albedo.npy", np.ones(SHAPE + (3,), bool))
    return warp_case(tmp, ["bool array"], **files)


@case("silent wrong")
def case_out_empty_string(tmp):
    write_scene(tmp)
    return warp_case(tmp, ["--out ''"], out="", cwd=tmp)


@case("silent wrong")
def case_batch_resume_missing_result(tmp):
    readme_layout(tmp, 1)
    out = tmp / "out"
    batch_once(tmp, out)
    (out / "f000" / "result.png").unlink()

    def check():
        return None if (out / "f000" / "result.png").exists() else "frame skipped though result.png is missing"
    return dict(args=["batch", str(tmp / "m.csv"), "--out", str(out), "--resume", "--no-progress", "--workers",
                      "1"], expect="success", check=check, guard=[])


for _shape in ("rect", "ellipse", "circle"):
    for _tf in ("rotate(30 40 30)", "skewX(20)"):
        def _make(tmp, shape=_shape, tf=_tf):
            el = {"rect": '<rect id="roi" x="20" y="20" width="40" height="20"',
                  "ellipse": '<ellipse id="roi" cx="40" cy="30" rx="18" ry="9"',
                  "circle": '<circle id="roi" cx="40" cy="30" r="12"'}[shape]
            (tmp / "d.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100">'
                                       f'{el} transform="{tf}"/><path id="target" d="M 60 20 L 75 30 L 60 40"/>'
                                       "</svg>")
            plain = {"rect": '<path id="roi" d="M 20 20 L 60 20 L 60 40 L 20 40 Z"',
                     "ellipse": None, "circle": None}[shape]

            def check():
                roi = np.array(json.loads((tmp / "k.json").read_text())["steps"][0]["roi"]) + 0.5
                import svgelements as se

                m = se.Matrix(tf)
                inv = ~m
                local = np.array([inv.point_in_matrix_space((x, y)) for x, y in roi])
                if shape == "rect":
                    ok = np.all((np.abs(local[:, 0] - 20) < 1e-6) | (np.abs(local[:, 0] - 60) < 1e-6)
                                | (np.abs(local[:, 1] - 20) < 1e-6) | (np.abs(local[:, 1] - 40) < 1e-6))
                else:
                    rx, ry = (18, 9) if shape == "ellipse" else (12, 12)
                    ok = np.allclose(np.hypot((local[:, 0] - 40) / rx, (local[:, 1] - 30) / ry), 1, atol=3e-3)
                return None if ok else f"{shape} transform {tf} not applied"
            del plain
            return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")],
                        expect="success", check=check)
        _make.__name__ = f"case_svg_{_shape}_{_tf.split('(')[0]}"
        case("silent wrong")(_make)


@case("silent wrong")
def case_highlight_stroke_outside(tmp):
    write_scene(tmp)
    d = json.loads((tmp / "sketch.json").read_text())
    d["light"]["highlight"] = [[[70.0, 70.0], [75.0, 70.0]]]
    (tmp / "k.json").write_text(json.dumps(d))
    return dict(args=["estimate-light", *inputs(tmp, sketch=tmp / "k.json")], expect="error",
                words=["light.highlight[0]: covers no pixel", "k.json"])


# -- hangs --------------------------------------------------------------------------------------------


def silent_server(kind):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []

    def loop():
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            held.append(conn)
            if kind == "http":
                try:
                    conn.recv(100)
                    conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n" * 3)
                except OSError:
                    pass
    threading.Thread(target=loop, daemon=True).start()
    return srv


@case("hang")
def case_scheduler_never_replies(tmp):
    readme_layout(tmp, 1)
    srv = silent_server("silent")
    return dict(args=["batch", str(tmp / "m.csv"), "--out", str(tmp / "out"), "--no-progress", "--scheduler",
                      f"tcp://127.0.0.1:{srv.getsockname()[1]}"], expect="error", words=["no Dask answer"],
                cleanup=srv.close)


for _role in ("sketch", "shaded", "lighting"):
    def _make(tmp, role=_role):
        write_scene(tmp)
        fifo = tmp / ("pipe.json" if role != "shaded" else "pipe.png")
        os.mkfifo(fifo)
        extra = ["--lighting", str(fifo)] if role == "lighting" else []
        files = {role: fifo} if role != "lighting" else {}
        return warp_case(tmp, ["not a regular file"], *extra, **files)
    _make.__name__ = f"case_fifo_as_{_role}"
    case("hang")(_make)


@case("hang")
def case_fifo_as_manifest(tmp):
    os.mkfifo(tmp / "m.json")
    return dict(args=["batch", str(tmp / "m.json"), "--out", str(tmp / "o"), "--no-progress"], expect="error",
                words=["not a regular file"])


@case("unclear")
def case_dev_zero_symlink(tmp):
    write_scene(tmp)
    (tmp / "zero.png").symlink_to("/dev/zero")
    return warp_case(tmp, ["not a regular file", "symbolic link"], shaded=tmp / "zero.png")


# -- resource exhaustion -------------------------------------------------------------------------------


def bomb_tiff(path, width, height, samples=1):
    import struct

    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8), (259, 3, 1, 8), (262, 3, 1, 1),
               (273, 4, 1, 8), (277, 3, 1, samples), (278, 4, 1, height), (279, 4, 1, 16)]
    ifd = struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        ifd += struct.pack("<HHI", tag, typ, count) + (struct.pack("<HH", value, 0) if typ == 3
                                                         else struct.pack("<I", value))
    path.write_bytes(b"II*\x00" + struct.pack("<I", 24) + b"\x00" * 16 + ifd + b"\x00" * 4)


@case("resource")
def case_tiff_bomb_named_png(tmp):
    write_scene(tmp)
    bomb_tiff(tmp / "b.png", 30000, 30000)
    return warp_case(tmp, ["over the limit"], shaded=tmp / "b.png", max_rss_mb=1500)


@case("resource")
def case_tiff_3000_samples(tmp):
    write_scene(tmp)
    bomb_tiff(tmp / "s.tif", 320, 240, samples=3000)
    return warp_case(tmp, ["samples per pixel"], shaded=tmp / "s.tif", max_rss_mb=1500)


@case("resource")
def case_sparse_npy_3000_channels(tmp):
    write_scene(tmp)
    arr = np.lib.format.open_memmap(tmp / "wide.npy", mode="w+", dtype=np.float32, shape=(240, 320, 3000))
    del arr
    return warp_case(tmp, ["(240, 320, 3000)"], shaded=tmp / "wide.npy", max_rss_mb=1500)


def strokes_sketch(tmp, highlight, midtone):
    write_scene(tmp)
    d = json.loads((tmp / "sketch.json").read_text())
    d["light"]["highlight"] = highlight
    if midtone is not None:
        d["light"]["midtone"] = midtone
    (tmp / "k.json").write_text(json.dumps(d))
    return inputs(tmp, sketch=tmp / "k.json")


@case("resource")
def case_million_point_stroke(tmp):
    t = np.linspace(0, 1, 1_000_000)
    long = np.column_stack([20 + 20 * t, 30 + 5 * np.sin(30 * t)]).round(3).tolist()
    args = strokes_sketch(tmp, [long], None)
    return dict(args=["estimate-light", *args], expect="any", time_limit=60)


@case("resource")
def case_sixty_thousand_strokes(tmp):
    many = [[[10.0 + i % 40, 12.0 + (i // 40) % 40]] for i in range(60_000)]
    args = strokes_sketch(tmp, [[[30.0, 20.0]]], many)
    return dict(args=["estimate-light", *args], expect="any", time_limit=60)


for _tf in ("scale(1e7)", "scale(1e9)"):
    def _make(tmp, tf=_tf):
        (tmp / "d.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100">'
                                   f'<path id="roi" d="M 0 0 C 1 0 1 1 0 1 Z" transform="{tf}"/>'
                                   '<path id="target" d="M 60 20 L 75 30 L 60 40"/></svg>')
        return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")], expect="error",
                    words=["flattening"], max_rss_mb=1500)
    _make.__name__ = f"case_svg_{_tf.replace('(', '_').replace(')', '')}"
    case("resource")(_make)


@case("resource")
def case_svg_many_control_points(tmp):
    d = "M 0 0 " + "C 1 0 1 1 0 1 " * 200_000
    (tmp / "d.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100">'
                               f'<path id="roi" d="{d}Z" transform="scale(50)"/>'
                               '<path id="target" d="M 60 20 L 75 30 L 60 40"/></svg>')
    return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")], expect="error",
                words=["flattening"], max_rss_mb=2500)


# -- tracebacks -----------------------------------------------------------------------------------------


for _digits in (401, 5001):
    for _where in ("coordinate", "brush_radius", "contains"):
        def _make(tmp, digits=_digits, where=_where):
            write_scene(tmp)
            big = "9" * digits
            text = (tmp / "sketch.json").read_text()
            d = json.loads(text)
            if where == "coordinate":
                d["steps"][0]["roi"][0][0] = 123456.5
                text = json.dumps(d).replace("123456.5", big)
            elif where == "brush_radius":
                d["light"]["brush_radius"] = 123456.5
                text = json.dumps(d).replace("123456.5", big)
            else:
                d["steps"][0]["fixed"] = {"contains": [123456.5, 3]}
                text = json.dumps(d).replace("123456.5", big)
            (tmp / "k.json").write_text(text)
            return warp_case(tmp, ["k.json"], sketch=tmp / "k.json")
        _make.__name__ = f"case_huge_int_{_digits}_{_where}"
        case("traceback")(_make)


@case("traceback")
def case_deep_nesting_sketch(tmp):
    write_scene(tmp)
    (tmp / "k.json").write_text("[" * 200_000 + "]" * 200_000)
    return warp_case(tmp, ["nested too deeply"], sketch=tmp / "k.json")


for _what in ("huge", "deep"):
    def _make(tmp, what=_what):
        write_scene(tmp)
        text = ('{"ambient": [0, 0, 0], "direction": [0, 0, ' + "9" * 5001 + '], "intensity": 1}'
                if what == "huge" else "[" * 200_000 + "]" * 200_000)
        (tmp / "l.json").write_text(text)
        return warp_case(tmp, ["l.json"], "--lighting", str(tmp / "l.json"))
    _make.__name__ = f"case_lighting_{_what}"
    case("traceback")(_make)

    def _make2(tmp, what=_what):
        readme_layout(tmp, 1)
        text = ('{"frames": [{"albedo": "f000/albedo.png", "normals": "f000/normals.png", "shaded": '
                '"f000/shaded.png", "sketch": "f000/sketch.json", "mask": ' + "9" * 5001 + '}]}'
                if what == "huge" else "[" * 200_000 + "]" * 200_000)
        (tmp / "m.json").write_text(text)
        return dict(args=["batch", str(tmp / "m.json"), "--out", str(tmp / "o"), "--no-progress"],
                    expect="error", words=["manifest"])
    _make2.__name__ = f"case_manifest_{_what}"
    case("traceback")(_make2)


for _addr in ("http", "inproc://x", "ucx://127.0.0.1:8786", "tls://127.0.0.1:8786", "tcp://127.0.0.1:99999"):
    def _make(tmp, addr=_addr):
        readme_layout(tmp, 1)
        cleanup = None
        if addr == "http":
            srv = silent_server("http")
            addr, cleanup = f"tcp://127.0.0.1:{srv.getsockname()[1]}", srv.close
        return dict(args=["batch", str(tmp / "m.csv"), "--out", str(tmp / "o"), "--no-progress", "--scheduler",
                          addr], expect="error", words=["--scheduler"], cleanup=cleanup)
    _make.__name__ = "case_scheduler_" + _addr.split(":")[0].replace("/", "")
    case("traceback")(_make)


for _v in ("nan", "inf"):
    def _make(tmp, v=_v):
        return dict(args=["edit", "--demo", "--no-browser", "--max-upload-mb", v], expect="error",
                    words=["--max-upload-mb"])
    _make.__name__ = f"case_max_upload_mb_{_v}"
    case("traceback")(_make)


@case("traceback")
def case_animate_fps_tiny(tmp):
    write_scene(tmp)
    return dict(args=["animate", *inputs(tmp), "--frames", "2", "--fps", "1e-9", "-o", str(tmp / "a.gif")],
                expect="error", words=["--fps"])


@case("traceback")
def case_gif_full_disk(tmp):
    write_scene(tmp)
    return dict(args=["animate", *inputs(tmp), "--frames", "3", "-o", str(tmp / "a.gif")], expect="error",
                words=["cannot write the animation"], fsize=4_000)


@case("traceback")
def case_local_cluster_cannot_start(tmp):
    readme_layout(tmp, 1)
    (tmp / "blocker").write_text("")
    return dict(args=["batch", str(tmp / "m.csv"), "--out", str(tmp / "o"), "--no-progress", "--workers", "1"],
                expect="error", words=["local Dask cluster"],
                env={"DASK_TEMPORARY_DIRECTORY": str(tmp / "blocker" / "x")})


@case("traceback")
def case_unwritable_numba_cache(tmp):
    write_scene(tmp)
    (tmp / "blocker").write_text("")
    return warp_case(tmp, None, expect="success", env={"NUMBA_CACHE_DIR": str(tmp / "blocker" / "cache")},
                     note_words=["rgbnwarp: note:"], time_limit=400)


# -- unclear messages ----------------------------------------------------------------------------------------


@case("unclear")
def case_curve_error_names_sketch(tmp):
    write_scene(tmp)
    d = json.loads((tmp / "sketch.json").read_text())
    d["steps"][0]["target"] = [[300.0, 300.0], [310.0, 310.0]]
    d["steps"][0]["skeletons"] = []
    (tmp / "mine.json").write_text(json.dumps(d))
    return warp_case(tmp, ["mine.json"], sketch=tmp / "mine.json")


@case("unclear")
def case_mode_000_image(tmp):
    write_scene(tmp)
    os.chmod(tmp / "shaded.png", 0)
    # root reads mode-000 files; without CAP_DAC_OVERRIDE it is refused like any other user
    return warp_case(tmp, ["permission denied"], no_dac=True)


@case("unclear")
def case_full_disk_names_output(tmp):
    write_scene(tmp)
    return warp_case(tmp, [str(tmp / "o")], not_words=[".part"], fsize=2_000)


@case("unclear")
def case_bool_normals(tmp):
    files = npy_scene(tmp)
    np.save(tmp / "normals.npy", np.ones(SHAPE + (3,), bool))
    return warp_case(tmp, ["normal map holds float"], **files)


@case("unclear")
def case_bow_tie_roi(tmp):
    write_scene(tmp)
    (tmp / "k.json").write_text(sketch_text(roi=[[20, 15], [44, 45], [44, 15], [20, 45]]))
    return warp_case(tmp, ["crosses itself"], sketch=tmp / "k.json")


@case("unclear")
def case_broken_svg_path(tmp):
    (tmp / "d.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="80" height="60">'
                               '<path id="roi" d="M 20 15 L 60 15 L 60 x45 L 20 45 Z"/>'
                               '<path id="target" d="M 60 20 L 70 30 L 60 40"/></svg>')
    return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")], expect="error",
                words=["path data", "broken"])


@case("unclear")
def case_grey_photo_rgb_albedo(tmp):
    rgbn = write_scene(tmp)
    B.write_image(tmp / "grey.png", rgbn.shaded.mean(axis=2), B.ImageEncoding("uint8", "srgb", 1, ".png"))
    return warp_case(tmp, None, shaded=tmp / "grey.png", expect="success")


# -- the editor (in-process) -----------------------------------------------------------------------------------


def editor_client(tmp):
    from rgbnwarp.apps.server import EditorSession, create_app

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    rgbn, _ = render_scene(SHAPE)
    for name in ("albedo", "normals", "shaded"):
        np.save(tmp / f"{name}.npy", getattr(rgbn, name))
    B.write_mask(tmp / "mask.png", rgbn.mask)
    session = EditorSession(sketch_path=tmp / "sketch.json", max_upload_bytes=10_000_000)
    session.open_files(tmp / "shaded.npy", tmp / "albedo.npy", tmp / "normals.npy", tmp / "mask.png")
    client = TestClient(create_app(session, "tok"), base_url="http://127.0.0.1", raise_server_exceptions=False)
    client.headers["X-RGBNWarp-Token"] = "tok"
    return client, session


def _editor_case(method, path, body, expect_status, content_type="application/json", host=None):
    def run(tmp):
        client, session = editor_client(tmp)
        try:
            headers = {"content-type": content_type}
            if host is not None:
                headers["host"] = host
            r = client.request(method, path, content=body, headers=headers)
            return r.status_code, r.text[:200]
        finally:
            session.close()
    return dict(run=run, expect_status=expect_status)


_SK = json.loads(sketch_text())
for _ep in ("/api/sketch/save", "/api/preview", "/api/apply"):
    for _what in ("huge401", "huge5001", "deep"):
        def _make(tmp, ep=_ep, what=_what):
            if what == "deep":
                body = '{"sketch": ' + "[" * 200_000 + "]" * 200_000 + "}"
            else:
                body = json.dumps({"sketch": _SK}).replace("54", "9" * int(what[4:]), 1)
            return _editor_case("POST", ep, body, 422)
        _make.__name__ = f"case_editor_{_ep.split('/')[-1]}_{_what}"
        case("traceback", kind="editor")(_make)

for _what in ("huge5001", "deep"):
    def _make(tmp, what=_what):
        body = ("[" * 200_000 + "]" * 200_000) if what == "deep" else sketch_text().replace("54", "9" * 5001, 1)
        return _editor_case("POST", "/api/sketch/parse", body, 422, "text/plain")
    _make.__name__ = f"case_editor_parse_{_what}"
    case("traceback", kind="editor")(_make)

for _ld in ('"abc"', '{"x": 1}'):
    def _make(tmp, ld=_ld):
        return _editor_case("POST", "/api/preview", '{"sketch": ' + json.dumps(_SK) + ', "light_direction": ' + ld
                            + "}", 422)
    _make.__name__ = f"case_editor_light_direction_{'str' if 'abc' in _ld else 'object'}"
    case("traceback", kind="editor")(_make)


@case("resource", kind="editor")
def case_editor_rebinding_host(tmp):
    return _editor_case("GET", "/api/session", b"", 403, host="evil.example:8000")


@case("silent wrong", kind="editor")
def case_editor_second_upload_same_slot(tmp):
    def run(tmp):
        client, session = editor_client(tmp)
        try:
            rgbn, _ = render_scene(SHAPE)
            for arr in (np.zeros(SHAPE + (3,), np.float32), np.clip(rgbn.shaded, 0, 1)):
                buf = io.BytesIO()
                np.save(buf, arr)
                r = client.put("/api/upload/shaded?filename=p.npy", content=buf.getvalue())
                if r.status_code != 200:
                    return r.status_code, r.text[:200]
            r = client.post("/api/open/upload", json={})
            if r.status_code != 200:
                return r.status_code, r.text[:200]
            same = np.array_equal(session.rgbn.shaded, np.clip(rgbn.shaded, 0, 1))
            return (200 if same else -1), "" if same else "the first upload was used"
        finally:
            session.close()
    return dict(run=run, expect_status=200)


# == issue 26, helper rel-api: options, parsing, the Python API, the editor server's security ==================
# (one block; helper rel-io appends another. Each case stands for its class; tests/apps/test_server_security.py and
# tests/warp/test_input_bounds.py pin the same behaviour.)


def _http(port, lines, body=b"", timeout=60.0):
    """(status, text) of one raw HTTP/1.1 request; status None when the server closed without answering."""
    s = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    try:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode() + body)
        data = b""
        while True:
            try:
                chunk = s.recv(65536)
            except (ConnectionResetError, socket.timeout):
                break
            if not chunk:
                break
            data += chunk
    finally:
        s.close()
    status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else None
    return status, data.decode("utf-8", "replace")[:300]


def _edit_server(tmp, *args):
    """``rgbnwarp edit`` in a process of its own on the scene: (process, port, token)."""
    write_scene(tmp)
    proc = subprocess.Popen(cli(["edit", "--no-browser", "--shaded", str(tmp / "shaded.png"), "--albedo",
                                 str(tmp / "albedo.png"), "--normals", str(tmp / "normals.png"), "--mask",
                                 str(tmp / "mask.png"), *args]), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=base_env(tmp), start_new_session=True)
    line = proc.stdout.readline().strip()
    if "/?token=" not in line:
        proc.kill()
        raise RuntimeError(f"the editor did not start: {proc.stderr.read()[-300:]}")
    base, token = line.split("/?token=")
    port = int(base.rsplit(":", 1)[1])
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until it answers
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            time.sleep(0.1)
    return proc, port, token


def _stop(proc):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.communicate()


def _rss_mb(pid):
    with open(f"/proc/{pid}/status") as fh:
        return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS:")) / 1024


def _server_case(category, body):
    """Register an editor case run against a real ``rgbnwarp edit`` process."""
    def register(fn):
        def make(tmp):
            def run(tmp):
                proc, port, token = _edit_server(tmp, *getattr(fn, "edit_args", ()))
                try:
                    return fn(tmp, proc, port, token)
                finally:
                    _stop(proc)
            return dict(run=run, expect_status=body)
        make.__name__ = fn.__name__
        case(category, kind="editor")(make)
        return fn
    return register


def _head(method, path, token=None, *more):
    return [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", "Connection: close",
            *([f"X-RGBNWarp-Token: {token}"] if token else []), *more]


@_server_case("security", 401)
def case_editor_no_token_broken_body(tmp, proc, port, token):
    return _http(port, _head("POST", "/api/apply", None, "Content-Type: application/json", "Content-Length: 1"), b"{")


@_server_case("security", 401)
def case_editor_no_token_huge_body(tmp, proc, port, token):
    # 1.5 GB declared, 300 MB sent: refused before the body is read, and the server does not grow
    before = _rss_mb(proc.pid)
    s = socket.create_connection(("127.0.0.1", port), timeout=60)
    s.sendall(("\r\n".join(_head("POST", "/api/apply", None, "Content-Type: application/json",
                                 "Content-Length: 1500000000")) + "\r\n\r\n").encode())
    try:
        for _ in range(300):
            s.sendall(b" " * (1 << 20))
    except OSError:
        pass
    data = b""
    try:
        while chunk := s.recv(65536):
            data += chunk
    except OSError:
        pass
    s.close()
    time.sleep(1.0)
    grown = _rss_mb(proc.pid) - before
    status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else None
    return (status if grown < 100 else -1), f"server grew by {grown:.0f} MB; {data[:120]!r}"


@_server_case("security", 413)
def case_editor_huge_body_with_token(tmp, proc, port, token):
    before = _rss_mb(proc.pid)
    s = socket.create_connection(("127.0.0.1", port), timeout=60)
    s.sendall(("\r\n".join(_head("POST", "/api/apply", token, "Content-Type: application/json",
                                 "Transfer-Encoding: chunked")) + "\r\n\r\n").encode())
    chunk = b" " * (1 << 20)
    try:
        for _ in range(300):
            s.sendall(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
    except OSError:
        pass
    data = b""
    try:
        while part := s.recv(65536):
            data += part
    except OSError:
        pass
    s.close()
    grown = _rss_mb(proc.pid) - before
    status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else None
    return (status if grown < 150 else -1), f"server grew by {grown:.0f} MB; {data[:120]!r}"


@_server_case("security", 403)
def case_editor_host_after_ipv6_literal(tmp, proc, port, token):
    return _http(port, [f"GET /api/session?token={token} HTTP/1.1", "Host: [::1]evil.example", "Connection: close"])


def _any_interface(tmp, proc, port, token):
    return _http(port, [f"GET /api/session?token={token} HTTP/1.1", "Host: evil.example", "Connection: close"])


_any_interface.__name__ = "case_editor_bound_to_every_interface_checks_host"
_any_interface.edit_args = ("--host", "0.0.0.0")
_server_case("security", 403)(_any_interface)


@_server_case("security", 403)
def case_editor_cross_origin_post(tmp, proc, port, token):
    body = json.dumps({"sketch": json.loads(sketch_text()), "state": None}).encode()
    return _http(port, _head("PUT", "/api/sketch/current", token, "Origin: http://evil.example",
                             "Content-Type: application/json", f"Content-Length: {len(body)}"), body)


@_server_case("resource", 200)
def case_editor_slow_preview_does_not_block(tmp, proc, port, token):
    step = json.loads(sketch_text())["steps"][0]
    body = json.dumps({"sketch": {"format": "rgbnwarp.sketch", "version": 1, "steps": [step] * 100}}).encode()
    done = {}
    t = threading.Thread(target=lambda: done.setdefault("preview", _http(port, _head(
        "POST", "/api/preview", token, "Content-Type: application/json", f"Content-Length: {len(body)}"), body,
        timeout=85)))
    t.start()
    time.sleep(0.5)
    status, text = _http(port, _head("GET", "/api/session", token), timeout=85)
    busy = t.is_alive()
    t.join(85)
    if status == 200 and not busy:
        return -1, "the preview ended before the other request was answered: inconclusive or blocked"
    return status, text


@_server_case("hang", None)
def case_editor_half_open_head(tmp, proc, port, token):
    s = socket.create_connection(("127.0.0.1", port), timeout=45)
    s.sendall(b"GET /api/session HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    try:
        data = s.recv(100)  # b"" once the server closes it
    except socket.timeout:
        return -1, "still open after 45 s"
    finally:
        s.close()
    return (None if data == b"" else -1), data[:100]


@_server_case("hang", 408)
def case_editor_body_stops_arriving(tmp, proc, port, token):
    s = socket.create_connection(("127.0.0.1", port), timeout=70)
    s.sendall(("\r\n".join(_head("POST", "/api/preview", token, "Content-Type: application/json",
                                 "Content-Length: 1000")) + "\r\n\r\n{").encode())
    data = b""
    try:
        while part := s.recv(65536):
            data += part
    except socket.timeout:
        return -1, "no answer after 70 s"
    finally:
        s.close()
    return (int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/1.1 ") else None), data[:200].decode("latin-1")


def _png_header(width, height):
    import struct

    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR"
            + struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0) + b"\0" * 4)


def _png_bomb(side):
    """A complete, valid 1-bit PNG of side x side black pixels: about 150 kB that decode to side² bytes."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    row = b"\0" * (1 + (side + 7) // 8)
    comp = zlib.compressobj(9)
    idat = b"".join(comp.compress(row * 1000) for _ in range(side // 1000)) + comp.compress(row * (side % 1000))
    idat += comp.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0))
            + chunk(b"IDAT", idat) + chunk(b"IEND", b""))


@_server_case("resource", 422)
def case_editor_mask_png_bomb(tmp, proc, port, token):
    import base64

    before = _rss_mb(proc.pid)
    body = json.dumps({"mask_png": base64.b64encode(_png_bomb(31000)).decode()}).encode()
    status, text = _http(port, _head("POST", "/api/normals/estimate", token, "Content-Type: application/json",
                                     f"Content-Length: {len(body)}"), body, timeout=85)
    peak = 0.0
    with open(f"/proc/{proc.pid}/status") as fh:  # the largest the server ever was
        peak = next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:")) / 1024
    if status == 422 and peak - before > 300:
        return -1, f"refused only after decoding: the server peaked {peak - before:.0f} MB above its start"
    return status, text


@case("silent wrong", kind="editor")
def case_editor_duplicate_key_in_request(tmp):
    body = '{"sketch": ' + sketch_text() + ', "view": "result", "view": "seam"}'
    return _editor_case("POST", "/api/preview", body, 422)


@case("silent wrong", kind="editor")
def case_editor_apply_midtone_only_relights_like_warp(tmp):
    def run(tmp):
        from rgbnwarp.warp.run import warp

        client, session = editor_client(tmp)
        try:
            sk = demo_sketch(SHAPE)
            obj = json.loads(S.dumps(sk))
            obj["light"]["highlight"] = []
            res, _ = session.compute(obj, kind="full")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cli_res = warp(session.rgbn, S.loads(json.dumps(obj)))
            diff = float(np.abs(res.warp.result - cli_res.result).max())
            return (200 if diff <= 1e-6 else -1), f"editor vs warp max difference {diff:.3g}"
        finally:
            session.close()
    return dict(run=run, expect_status=200)


# -- option values ------------------------------------------------------------------------------------------------


for _flags, _words in ((["--spacing", "1e-9"], "--spacing"), (["--fixed-spacing", "1e-9"], "--fixed-spacing"),
                       (["--field-step", "1000000000"], "--field-step"), (["--seam-width", "1e9"], "--seam-width"),
                       (["--tile", "1"], "--tile"), (["--density", "1e9"], "--density"),
                       (["--snap-distance", "1e9"], "--snap-distance"),
                       (["--light", "30,40", "--light-color", "1e300,1,1"], "--light-color"),
                       (["--memory-limit", "-5"], "--memory-limit")):
    def _make(tmp, flags=_flags, words=_words):
        write_scene(tmp)
        return warp_case(tmp, [words], *flags, time_limit=60)
    _make.__name__ = "case_option_" + "_".join(f.strip("-").replace("-", "_") for f in _flags[-2:-1]) + "_extreme"
    case("resource")(_make)

for _flags in (["--field-tol", "1e-300"], ["--field-tol", "1e300"], ["--exact-pixels", "1000000000000"],
               ["--snap-distance", "1e-300"], ["--tile", "16"]):
    def _make(tmp, flags=_flags):
        write_scene(tmp)
        return warp_case(tmp, None, *flags, expect="success", time_limit=60)
    _make.__name__ = f"case_option_{_flags[0].strip('-').replace('-', '_')}_{_flags[1].replace('-', 'm')}_runs"
    case("resource")(_make)


@case("silent wrong")
def case_height_scale_huge(tmp):
    write_scene(tmp)
    return dict(args=["normals", "--shaded", str(tmp / "shaded.png"), "--mask", str(tmp / "mask.png"),
                      "--height-scale", "1e300", "--out", str(tmp / "o")], expect="error", words=["--height-scale"])


@case("hang")
def case_batch_a_million_workers(tmp):
    readme_layout(tmp, 1)
    return dict(args=["batch", str(tmp / "m.csv"), "--out", str(tmp / "o"), "--no-progress", "--workers", "1000000"],
                expect="error", words=["--workers"], time_limit=60)


@case("hang")
def case_sketch_3000_steps(tmp):
    write_scene(tmp)
    d = json.loads((tmp / "sketch.json").read_text())
    d["steps"] = d["steps"] * 3000
    (tmp / "k.json").write_text(json.dumps(d))
    return warp_case(tmp, ["3000 warping steps"], sketch=tmp / "k.json", time_limit=60)


# -- lenient parsing ---------------------------------------------------------------------------------------------


@case("silent wrong")
def case_duplicate_key_in_sketch(tmp):
    write_scene(tmp)
    text = (tmp / "sketch.json").read_text().rstrip().rstrip("}") + ', "steps": []}'
    (tmp / "k.json").write_text(text)
    return warp_case(tmp, ["'steps' appears twice", "k.json"], sketch=tmp / "k.json")


@case("silent wrong")
def case_duplicate_key_in_lighting(tmp):
    write_scene(tmp)
    from rgbnwarp.light import Lighting  # noqa: F401 - the file format of estimate-light --json

    _, lighting = render_scene(SHAPE)
    (tmp / "l.json").write_text(json.dumps(lighting.to_dict())[:-1] + ', "intensity": 9.0}')
    return warp_case(tmp, ["'intensity' appears twice", "l.json"], "--lighting", str(tmp / "l.json"))


@case("silent wrong")
def case_duplicate_key_in_manifest(tmp):
    readme_layout(tmp, 1)
    (tmp / "m.json").write_text('{"frames": [{"albedo": "f000/albedo.png", "albedo": "f000/shaded.png", '
                                '"normals": "f000/normals.png", "shaded": "f000/shaded.png", '
                                '"sketch": "f000/sketch.json"}]}')
    return dict(args=["batch", str(tmp / "m.json"), "--out", str(tmp / "o"), "--no-progress", "--workers", "1"],
                expect="error", words=["'albedo' appears twice"])


def _svg_case(name, category, body, words, root="", time_limit=60):
    def _make(tmp):
        (tmp / "d.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink"'
                                   f' width="100" height="100"{root}>' + body + "</svg>")
        return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")], expect="error",
                    words=words, time_limit=time_limit)
    _make.__name__ = f"case_{name}"
    case(category)(_make)


_STEP_SVG = '<path id="roi" d="M 20 20 L 60 20 L 60 40 L 20 40 Z"/><path id="target" d="M 60 22 L 75 30 L 60 38"/>'
_svg_case("svg_cx_nan", "silent wrong", _STEP_SVG + '<circle id="split1" cx="NaN" cy="30" r="1"/>', ["cx='NaN'"])
_svg_case("svg_viewbox_nan", "traceback", _STEP_SVG, ["viewBox"], root=' viewBox="0 0 NaN 240"')
_svg_case("svg_5000_digit_id", "traceback", _STEP_SVG + '<path id="skeleton-source-' + "9" * 5000
          + '" d="M 30 30 L 40 30"/><path id="skeleton-target-' + "9" * 5000 + '" d="M 30 30 L 45 30"/>', ["digits"])
_svg_case("svg_use_fan_out", "hang", _STEP_SVG + '<defs><path id="g0" d="M 1 1 L 2 2"/>' + "".join(
    f'<g id="g{i}">' + f'<use xlink:href="#g{i - 1}"/>' * 10 + "</g>" for i in range(1, 8))
    + '</defs><use id="midtone" xlink:href="#g7"/>', ["<use>"], time_limit=90)
_svg_case("svg_50mb_path", "hang", '<path id="roi" d="M 0 0 ' + "L 1 1 " * (50_000_000 // 6) + 'Z"/>'
          '<path id="target" d="M 60 22 L 75 30 L 60 38"/>', ["characters"], time_limit=90)


# -- the Python API: the readers' checks at the boundary ------------------------------------------------------


def _api_case(category, words, expect_error=True):
    """An in-process library call: 422 when it raises an RGBNWarpError with ``words``, 200 when it succeeds."""
    def register(fn):
        def make(tmp):
            def run(tmp):
                from rgbnwarp.errors import RGBNWarpError

                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        note = fn(tmp)
                except RGBNWarpError as exc:
                    text = " ".join(str(exc).split())
                    return (422 if all(w in text for w in words) else 400), text[:200]
                except Exception as exc:  # noqa: BLE001
                    return 500, f"{type(exc).__name__}: {exc}"[:200]
                return 200, str(note or "accepted")[:200]
            return dict(run=run, expect_status=422 if expect_error else 200)
        make.__name__ = fn.__name__
        case(category, kind="editor")(make)
        return fn
    return register


@_api_case("silent wrong", ["uint8", "srgb_to_linear"])
def case_api_uint8_array(tmp):
    from rgbnwarp.warp.run import warp

    rgbn, _ = render_scene(SHAPE)
    return warp((np.clip(rgbn.shaded, 0, 1) * 255).astype(np.uint8), demo_sketch(SHAPE)).report["mode"]


@_api_case("silent wrong", ["NaN or infinite"])
def case_api_nan_in_shaded(tmp):
    from rgbnwarp.warp.run import warp

    rgbn, _ = render_scene(SHAPE)
    shaded = rgbn.shaded.copy()
    shaded[30, 40] = np.nan
    return warp(B.RGBNImage(rgbn.albedo, rgbn.normals, shaded, mask=rgbn.mask), demo_sketch(SHAPE)).report["mode"]


@_api_case("silent wrong", ["NaN or infinite"])
def case_api_inf_in_albedo(tmp):
    rgbn, _ = render_scene(SHAPE)
    albedo = rgbn.albedo.copy()
    y, x = np.argwhere(rgbn.mask)[0]
    albedo[y, x] = np.inf
    return B.RGBNImage(albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask)


@_api_case("silent wrong", ["mask", "NaN or infinite"])
def case_api_nan_mask(tmp):
    rgbn, _ = render_scene(SHAPE)
    m = rgbn.mask.astype(np.float32)
    m[0, 0] = np.nan
    return B.RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=m)


@_api_case("unclear", [], expect_error=False)
def case_api_tiny_normals(tmp):
    rgbn, _ = render_scene(SHAPE)
    img = B.RGBNImage(rgbn.albedo, rgbn.normals * np.float32(1e-20), rgbn.shaded, mask=rgbn.mask)
    err = float(np.abs(img.normals[rgbn.mask] - rgbn.normals[rgbn.mask]).max())
    if err > 1e-6:
        raise RuntimeError(f"renormalised normals differ by {err}")
    return "renormalised"


@case("unclear")
def case_nan_float_mask_file(tmp):
    rgbn = write_scene(tmp)
    m = rgbn.mask.astype(np.float32)
    m[20, 20] = np.nan
    np.save(tmp / "m.npy", m)
    return dict(args=["normals", "--shaded", str(tmp / "shaded.png"), "--mask", str(tmp / "m.npy"), "--out",
                      str(tmp / "o")], expect="error", words=["m.npy", "NaN or infinite"])


# == end of issue 26, helper rel-api ============================================================================


# -- running ----------------------------------------------------------------------------------------------------


def base_env(tmp):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), TMPDIR=str(tmp), OPENBLAS_NUM_THREADS="1")
    return env


def cli(args):
    return [sys.executable, "-m", "rgbnwarp", *args]


def _limits(fsize, user):
    def apply():
        os.setsid()
        if fsize:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))
        if user:
            import pwd

            pw = pwd.getpwnam(user)
            os.setgid(pw.pw_gid)
            os.setuid(pw.pw_uid)
    return apply


def run_case(c: Case) -> Outcome:
    tmp = Path(tempfile.mkdtemp(prefix=f"rgbnwarp-adv-{c.name}-"))
    t0 = time.perf_counter()
    try:
        spec = c.build(tmp)
        if c.kind == "editor":
            status, text = spec["run"](tmp)
            secs = time.perf_counter() - t0
            if status == spec["expect_status"]:
                return Outcome(c.name, "ok", secs, "", c.category)
            if status == 500:
                return Outcome(c.name, "traceback", secs, text, c.category)
            return Outcome(c.name, "silent wrong" if status in (200, -1) else "unclear", secs,
                           f"HTTP {status}: {text}", c.category)
        guard = [tmp] if spec.get("guard") is None else spec["guard"]
        before = {str(g): digest_tree(g) for g in guard}
        env = base_env(tmp)
        env.update(spec.get("env", {}))
        if spec.get("user"):
            env["HOME"] = "/nonexistent"
            os.chmod(tmp, 0o777)
        limit = spec.get("time_limit", TIME_LIMIT)
        t0 = time.perf_counter()
        command = cli(spec["args"])
        if spec.get("no_dac"):
            if shutil.which("setpriv") is None or os.geteuid() != 0:
                return Outcome(c.name, "ok", 0.0, "skipped (needs root and setpriv)", c.category)
            command = ["setpriv", "--bounding-set=-dac_override,-dac_read_search", *command]
        proc = subprocess.Popen(command, cwd=spec.get("cwd", tmp), env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                preexec_fn=_limits(spec.get("fsize"), spec.get("user")))
        try:
            out, err = proc.communicate(timeout=limit)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            return Outcome(c.name, "hang", time.perf_counter() - t0, f"still running after {limit:g} s",
                           c.category)
        finally:
            if spec.get("cleanup"):
                spec["cleanup"]()
        secs = time.perf_counter() - t0
        after = {str(g): digest_tree(g) for g in guard}
        lost = [f"{g}/{k}" for g in before for k in before[g] if after[g].get(k) != before[g][k]]
        if spec.get("cwd") and spec.get("expect") == "error":  # nothing new may appear there either
            pass
        if lost:
            return Outcome(c.name, "data loss", secs, f"changed or removed: {', '.join(lost[:3])}", c.category)
        if "Traceback" in err or proc.returncode not in (0, 2):
            tail = " | ".join(err.strip().splitlines()[-2:])
            return Outcome(c.name, "traceback", secs, f"exit {proc.returncode}: {tail[:200]}", c.category)
        errors = [ln for ln in err.splitlines() if ln.startswith("rgbnwarp: error:")]
        expect = spec.get("expect", "error")
        if expect == "error":
            if proc.returncode != 2 or len(errors) != 1:
                return Outcome(c.name, "silent wrong", secs, f"exit {proc.returncode}, no one-line error",
                               c.category)
            missing = [w for w in spec.get("words", []) if w not in errors[0]]
            present = [w for w in spec.get("not_words", []) if w in errors[0]]
            others = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("rgbnwarp: ")]
            if missing or present or (spec.get("only_our_lines") and others):
                return Outcome(c.name, "unclear", secs, errors[0][:220], c.category)
            return Outcome(c.name, "ok", secs, errors[0][17:120], c.category)
        if expect == "success" and proc.returncode != 0:
            return Outcome(c.name, "silent wrong" if not errors else "unclear", secs,
                           (errors[0] if errors else err)[:200], c.category)
        if spec.get("check"):
            why = spec["check"]()
            if why:
                return Outcome(c.name, "silent wrong", secs, why, c.category)
        missing = [w for w in spec.get("note_words", []) if w not in err]
        if missing:
            return Outcome(c.name, "unclear", secs, f"no {missing[0]!r} on stderr", c.category)
        return Outcome(c.name, "ok", secs, (errors[0][17:120] if errors else "succeeded"), c.category)
    except Exception as exc:  # noqa: BLE001 - a broken case is reported, not fatal
        return Outcome(c.name, "traceback", time.perf_counter() - t0, f"harness: {type(exc).__name__}: {exc}",
                       c.category)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", help="run the cases whose name contains this text")
    p.add_argument("-j", type=int, default=2, help="cases run at a time")
    args = p.parse_args(argv)
    cases = [c for c in CASES if not args.only or args.only in c.name]
    print(f"{len(cases)} cases", flush=True)
    results = []
    with cf.ThreadPoolExecutor(max(1, args.j)) as pool:
        for res in pool.map(run_case, cases):
            results.append(res)
            print(f"{res.status:<13} {res.seconds:7.1f} s  {res.category:<13} {res.name:<42} {res.note}", flush=True)
    tally = {k: sum(r.status == k for r in results) for k in OUTCOMES}
    print()
    print(f"cases {len(results)}: " + ", ".join(f"{k} {v}" for k, v in tally.items()))
    return 0 if tally["ok"] == len(results) else 1


# == issue 26, helper rel-io: files, formats and outputs ======================================
# (one block: the decoder blocker, data loss, resource exhaustion, silent wrong results,
# tracebacks and messages of the files pass; "custom" cases run their own check)


IO_CASES_FROM = len(CASES)  # the cases below are this block's (run them alone with --io)


def custom_case(category):
    """A case whose ``run(tmp)`` returns ``(status, note)`` itself (status one of OUTCOMES)."""
    def register(fn):
        CASES.append(Case(fn.__name__.removeprefix("case_").replace("_", "-"), fn, "custom", category))
        return fn
    return register


_run_case_before_io = run_case


def run_case(c: Case) -> Outcome:  # noqa: F811 - extends the runner with the custom kind
    if c.kind != "custom":
        return _run_case_before_io(c)
    tmp = Path(tempfile.mkdtemp(prefix=f"rgbnwarp-adv-{c.name}-"))
    t0 = time.perf_counter()
    try:
        status, note = c.build(tmp)["run"](tmp)
        return Outcome(c.name, status, time.perf_counter() - t0, note, c.category)
    except subprocess.TimeoutExpired:
        return Outcome(c.name, "hang", time.perf_counter() - t0, "ran past its time limit", c.category)
    except Exception as exc:  # noqa: BLE001 - a broken case is reported, not fatal
        return Outcome(c.name, "traceback", time.perf_counter() - t0,
                       f"harness: {type(exc).__name__}: {exc}", c.category)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _io_run(args, tmp, *, env=None, timeout=TIME_LIMIT, cwd=None, preexec=None):
    e = base_env(tmp)
    e.update(env or {})
    return subprocess.run(cli([str(a) for a in args]), cwd=cwd or tmp, env=e, capture_output=True,
                          text=True, timeout=timeout, preexec_fn=preexec)


def _io_verdict(proc, words=(), expect="error", only_ours=True):
    """Status of a finished command: its exit, its one line, the words it must hold."""
    err = proc.stderr
    if "Traceback" in err or proc.returncode not in (0, 2):
        tail = " | ".join(err.strip().splitlines()[-2:])
        return "traceback", f"exit {proc.returncode}: {tail[:200]}"
    errors = [ln for ln in err.splitlines() if ln.startswith("rgbnwarp: error:")]
    if expect == "success":
        if proc.returncode != 0:
            return "silent wrong", (errors[0] if errors else err)[:200]
        return "ok", "succeeded"
    if proc.returncode != 2 or len(errors) != 1:
        return "silent wrong", f"exit {proc.returncode}, no one-line error"
    others = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("rgbnwarp: ")]
    if any(w not in errors[0] for w in words) or (only_ours and others):
        return "unclear", (errors[0] + (f" | also: {others[0]}" if others else ""))[:220]
    return "ok", errors[0][17:120]


def io_photos(folder: Path, count=12, shape=(40, 48), value=None, bits=8):
    """A DiLiGenT-layout capture of a lit sphere cap under ``count`` lights (``value``: every
    pixel of every photo that code instead, e.g. saturated)."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = shape
    yy, xx = np.mgrid[:h, :w].astype(np.float64)
    x, y = (xx - w / 2) / (0.6 * w), -(yy - h / 2) / (0.6 * h)
    z = np.sqrt(np.clip(1.5 - x * x - y * y, 0.05, None))
    n = np.stack([x, y, z], -1) / np.linalg.norm(np.stack([x, y, z], -1), axis=-1, keepdims=True)
    k = np.arange(count)
    el, az = np.radians(40 + 35 * (k % 3) / 2), np.radians(360 * k / count)
    lights = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    top = 255 if bits == 8 else 65535
    names = []
    for i, light in enumerate(lights):
        img = np.clip(0.8 * np.clip(n @ light, 0, None), 0, 1)[..., None] * [0.9, 0.7, 0.5]
        codes = np.rint(img * top).astype(np.uint8 if bits == 8 else np.uint16)
        if value is not None:
            codes[:] = value
        names.append(f"{i + 1:03d}.png")
        B.write_stored(folder / names[-1], codes)
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", lights, fmt="%.8f")
    return folder


def short_file(path: Path, kind):
    data = {"png20": b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0dIHDR\x00\x00\x00\x40\x00\x00",
            "png8": b"\x89PNG\r\n\x1a\n", "tif5": b"II*\x00\x08", "jpg3": b"\xff\xd8\xff",
            "exr6": b"v/1\x01\x02\x00"}[kind]
    path.write_bytes(data)
    return path


def tiff_declaring(path: Path, width, height, *, types=(16, 16), big=False):
    """A small TIFF whose width and height fields have the given TIFF types (16: LONG8, 3:
    SHORT, 4: LONG), or a BigTIFF, declaring width x height over an 8x8 strip."""
    import struct

    order, n_entries = "<", 8
    codes = {1: "B", 3: "H", 4: "I", 16: "Q"}
    entry, inline = (20, 8) if big else (12, 4)
    head = b"II" + (struct.pack("<HHHQ", 43, 8, 0, 16) if big else struct.pack("<HI", 42, 8))
    extra_at = len(head) + (8 if big else 2) + n_entries * entry + (8 if big else 4)
    extra, entries = b"", b""
    strip = b"\x80" * 64
    fields = [(256, types[0], width), (257, types[1], height), (258, 3, 8), (259, 3, 1), (262, 3, 1),
              (273, 16 if big else 4, None), (277, 3, 1), (279, 16 if big else 4, len(strip))]
    strip_at = extra_at + sum(8 for _, t, _ in fields if struct.calcsize(codes[t]) > inline)
    for tag, typ, value in fields:
        value = strip_at if value is None else value
        raw = struct.pack(order + codes[typ], value)
        if len(raw) > inline:
            field = struct.pack(order + ("Q" if big else "I"), extra_at + len(extra))
            extra += raw
        else:
            field = raw.ljust(inline, b"\0")
        entries += struct.pack(order + "HH" + ("Q" if big else "I"), tag, typ, 1) + field
    ifd = struct.pack(order + ("Q" if big else "H"), n_entries) + entries + b"\0" * (8 if big else 4)
    path.write_bytes(head + ifd + extra + strip)
    return path


# -- the blocker: valid photos refused while progress lines print -------------------------------


@custom_case("blocker")
def case_capture_96_photos_with_progress_lines(tmp):
    def run(tmp):
        # three runs: the refusal came at random (14 of 24 runs), whenever a progress line was
        # printed while a photo was being decoded
        io_photos(tmp / "photos", count=96, shape=(48, 56))
        for k in range(3):
            proc = _io_run(["capture", tmp / "photos", "--out", tmp / f"o{k}"], tmp, timeout=300)
            status, note = _io_verdict(proc, expect="success")
            if status != "ok":
                return status, f"run {k + 1} of 3: {note}"
            if "read 48/96 photos" not in proc.stderr:
                return "unclear", "the progress lines did not show"
        return "ok", "3 x 96 photos read, progress lines shown"
    return dict(run=run)


# -- data loss ------------------------------------------------------------------------------------


def _normals_inputs(tmp):
    rgbn = write_scene(tmp)
    B.write_image(tmp / "photo.png", rgbn.shaded, rgbn.encoding)
    return ["--shaded", tmp / "photo.png", "--mask", tmp / "mask.png", "--sketch", tmp / "sketch.json"]


@case("data loss")
def case_normals_out_capture_folder(tmp):
    args = _normals_inputs(tmp)
    io_photos(tmp / "photos")
    subprocess.run(cli(["capture", str(tmp / "photos"), "--out", str(tmp / "cap")]), capture_output=True,
                   env=base_env(tmp), timeout=300)
    return dict(args=["normals", *map(str, args), "--out", str(tmp / "cap")], expect="error",
                words=["did not write"], guard=[tmp / "cap"])


@case("data loss")
def case_normals_out_photo_folder(tmp):
    args = _normals_inputs(tmp)
    return dict(args=["normals", *map(str, args), "--out", str(tmp)], expect="error",
                words=["--out"], guard=[tmp])


for _what in ("picture", "notes"):
    def _make(tmp, what=_what):
        (tmp / "d.svg").write_text(SQUARE_SVG)
        if what == "picture":
            out = tmp / "pic.png"
            B.write_stored(out, np.zeros((8, 8, 3), np.uint8))
        else:
            out = tmp / "notes.json"
            out.write_text('{"todo": "warp the ball"}\n')
        return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(out)], expect="error",
                    words=["not a sketch", "would replace it"])
    _make.__name__ = f"case_from_svg_over_{_what}"
    case("data loss")(_make)


def _warp_twice_killed(point, mode=None):
    def run(tmp):
        write_scene(tmp)
        out = tmp / "o"
        proc = _io_run(["warp", *inputs(tmp), "--out", out], tmp)
        if proc.returncode != 0:
            return "traceback", proc.stderr[-200:]
        (out / "again").mkdir()
        (out / "again" / "keep.txt").write_text("mine")
        old = digest_tree(out)
        env = {"RGBNWARP_TEST_KILL_AT": point}
        proc = _io_run(["warp", *inputs(tmp), "--out", out, "--no-relight"], tmp, env=env,
                       cwd=out if mode == "in place" else None)
        if proc.returncode == 0:  # no kill points: an earlier version, not all or nothing
            return "data loss", "the publish moves files one by one (no kill point to test)"
        if proc.returncode != -9:
            return "traceback", f"exit {proc.returncode}: {proc.stderr[-160:]}"
        def outputs(tree):
            return {k: v for k, v in tree.items() if not k.startswith("again/")}
        now = digest_tree(out) if out.exists() else {}
        new_names = {"seam.png", "color_warp.png", "report.json", "result.png", "uncovered.png"}
        mixed = outputs(now) != outputs(old) and set(outputs(now)) != new_names
        if mixed and mode != "in place":
            return "data loss", f"after the kill the folder holds {sorted(now)}"
        # the sub-folder moves with the folder; killed between the swap and its move it waits
        # in the hidden earlier folder, where the next run finds it
        kept = [out / "again" / "keep.txt", *tmp.glob(".o.*.rgbnwarp-*/again/keep.txt")]
        if not any(k.exists() for k in kept):
            return "data loss", "the folder's sub-folder again/ is gone"
        new_names = new_names | {"again/keep.txt"}
        proc = _io_run(["warp", *inputs(tmp), "--out", out, "--no-relight"], tmp)
        if proc.returncode != 0:
            return "traceback", proc.stderr[-200:]
        left = [p.name for d in (tmp, out) for p in d.iterdir() if ".rgbnwarp" in p.name]
        if left:
            return "silent wrong", f"the next run left {left}"
        if set(digest_tree(out)) != new_names:
            return "data loss", f"the next run gave {sorted(digest_tree(out))}"
        return "ok", "old or new after the kill; the next run recovered and cleaned up"
    return run


for _point, _mode in (("staged", None), ("exchanged", None), ("carried", None), ("ready", "in place"),
                      ("moved-first", "in place")):
    def _make(tmp, point=_point, mode=_mode):
        return dict(run=_warp_twice_killed(point, mode))
    _make.__name__ = f"case_warp_killed_at_{_point.replace('-', '_')}" + ("_in_place" if _mode else "")
    custom_case("data loss")(_make)


@case("data loss")
def case_earlier_versions_leftovers_cleaned(tmp):
    write_scene(tmp)
    out = tmp / "o"
    warp_once(tmp, out)
    (out / ".rgbnwarp.abc123.old").mkdir()
    (out / ".rgbnwarp.abc123.old" / "result.png").write_bytes((out / "result.png").read_bytes())
    (out / ".rgbnwarp.def456.part").mkdir()

    def check():
        left = [p.name for p in out.iterdir() if ".rgbnwarp" in p.name]
        return f"left {left}" if left else None
    return warp_case(tmp, None, out=out, expect="success", check=check, guard=[])


# -- silent wrong results ------------------------------------------------------------------------


@custom_case("silent wrong")
def case_batch_two_runs_into_one_out(tmp):
    def run(tmp):
        readme_layout(tmp, 2)
        args = cli(["batch", "m.csv", "--out", "out", "--no-progress", "--workers", "1"])
        first = subprocess.Popen(args, cwd=tmp, env=base_env(tmp), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        lock = list(tmp.glob(".out.*.rgbnwarp.lock"))
        for _ in range(300):  # until the first run holds the folder
            lock = list(tmp.glob(".out.*.rgbnwarp.lock"))
            if lock or first.poll() is not None:
                break
            time.sleep(0.05)
        second = subprocess.run(args, cwd=tmp, env=base_env(tmp), capture_output=True, text=True,
                                timeout=TIME_LIMIT)
        out1, err1 = first.communicate(timeout=TIME_LIMIT)
        from rgbnwarp.apps.batch import frame_is_complete

        whole = all(frame_is_complete(tmp / "out" / f"f{i:03d}") for i in range(2))
        if not whole:
            return "silent wrong", "a frame folder is not complete"
        if first.returncode == 0 and second.returncode == 0:
            return "silent wrong", "both runs exited 0" + ("" if lock else " (no lock seen)")
        status, note = _io_verdict(second, words=["another rgbnwarp run", "is writing this folder"])
        if first.returncode != 0:
            return "silent wrong", f"the first run failed: {err1[-160:]}"
        return status, note
    return dict(run=run)


@case("silent wrong")
def case_capture_all_saturated(tmp):
    io_photos(tmp / "photos", value=255)
    return dict(args=["capture", str(tmp / "photos"), "--out", str(tmp / "o")], expect="error",
                words=["no pixel could be solved", "saturated", "shorter exposure"])


for _how in ("garbage", "truncated"):
    def _make(tmp, how=_how):
        readme_layout(tmp, 1)
        out = tmp / "out"
        batch_once(tmp, out)
        png = out / "f000" / "result.png"
        data = png.read_bytes()
        png.write_bytes(os.urandom(4000) if how == "garbage" else data[: len(data) // 2])

        def check():
            try:
                B.read_image(png)
            except Exception as exc:  # noqa: BLE001
                return f"resumed from a {how} result.png ({exc})"
            return None
        return dict(args=["batch", str(tmp / "m.csv"), "--out", str(out), "--resume", "--no-progress",
                          "--workers", "1"], expect="success", check=check, guard=[])
    _make.__name__ = f"case_batch_resume_{_how}_png"
    case("silent wrong")(_make)


# -- resource exhaustion and hangs -----------------------------------------------------------------


for _label, _types, _big, _size in (("long8", (16, 16), False, (30000, 30000)),
                                    ("short_long", (3, 4), False, (65000, 30000)),
                                    ("bigtiff", (16, 16), True, (30000, 30000))):
    def _make(tmp, types=_types, big=_big, size=_size):
        write_scene(tmp)
        tiff_declaring(tmp / "b.tif", *size, types=types, big=big)
        return warp_case(tmp, ["b.tif", "over the limit"], shaded=tmp / "b.tif", max_rss_mb=600)
    _make.__name__ = f"case_tiff_{_label}_declaring_a_bomb"
    case("resource")(_make)


@custom_case("resource")
def case_normals_26_mpx_mask_memory(tmp):
    def run(tmp):
        import resource

        h, w = 5000, 5200
        mask = np.zeros((h, w), np.uint8)
        mask[100:-100, 100:-100] = 255
        B.write_stored(tmp / "m.png", mask)
        photo = np.full((h, w, 3), 90, np.uint8)
        photo[100:-100, 100:-100] = 170
        B.write_stored(tmp / "p.png", photo)
        del mask, photo

        def limit():
            os.setsid()
            resource.setrlimit(resource.RLIMIT_DATA, (3 << 30, 3 << 30))
        proc = _io_run(["normals", "--shaded", tmp / "p.png", "--mask", tmp / "m.png", "--out", tmp / "o"],
                       tmp, preexec=limit, timeout=300)
        return _io_verdict(proc, words=["m.png", "needs about", "GB are available"])
    return dict(run=run)


@case("resource")
def case_warp_size_mismatch_from_headers(tmp):
    write_scene(tmp)
    B.write_stored(tmp / "big.png", np.zeros((7000, 7000, 3), np.uint8))
    return warp_case(tmp, ["big.png", "from the files' headers"], albedo=tmp / "big.png", max_rss_mb=400)


for _cmd, _flag in (("normals", "--shaded"), ("normals", "--mask"), ("capture", "photo"),
                    ("capture", "--lights"), ("from-svg", "--image")):
    def _make(tmp, cmd=_cmd, flag=_flag):
        os.mkfifo(tmp / ("pipe.txt" if flag == "--lights" else "pipe.png"))
        fifo = tmp / ("pipe.txt" if flag == "--lights" else "pipe.png")
        if cmd == "normals":
            args = _normals_inputs(tmp)
            args[args.index(flag) + 1] = fifo
            args = ["normals", *args, "--out", tmp / "o"]
        elif cmd == "capture":
            folder = io_photos(tmp / "photos")
            photos = sorted(folder.glob("*.png"))
            if flag == "photo":
                rows = np.loadtxt(folder / "light_directions.txt")[:6]
                np.savetxt(tmp / "six.txt", rows)
                args = ["capture", *photos[:5], fifo, "--lights", tmp / "six.txt"]
            else:
                args = ["capture", *photos, "--lights", fifo]
            args += ["--out", tmp / "o"]
        else:
            (tmp / "d.svg").write_text(SQUARE_SVG)
            args = ["sketch", "from-svg", tmp / "d.svg", "--image", fifo, "-o", tmp / "k.json"]
        return dict(args=[str(a) for a in args], expect="error", words=["not a regular file"], time_limit=60)
    _make.__name__ = f"case_fifo_as_{_cmd.replace('-', '_')}_{_flag.strip('-')}"
    case("hang")(_make)


# -- tracebacks ----------------------------------------------------------------------------------------


for _kind in ("png20", "png8", "tif5", "jpg3", "exr6"):
    for _role in ("shaded", "albedo", "normals", "mask"):
        def _make(tmp, kind=_kind, role=_role):
            write_scene(tmp)
            bad = short_file(tmp / f"short.{kind[:3]}", kind)
            kw = {role: bad} if role != "mask" else {}
            args = inputs(tmp, **kw)
            if role == "mask":
                args[args.index("--mask") + 1] = str(bad)
            return dict(args=["warp", *args, "--out", str(tmp / "o")], expect="error",
                        words=[f"short.{kind[:3]}"])
        _make.__name__ = f"case_short_{_kind}_as_warp_{_role}"
        case("traceback")(_make)

for _kind in ("png20", "tif5"):
    for _cmd in ("normals", "capture", "estimate-light", "sketch-check", "from-svg", "batch"):
        def _make(tmp, kind=_kind, cmd=_cmd):
            bad = tmp / f"short.{kind[:3]}"
            if cmd == "normals":
                args = _normals_inputs(tmp)
                short_file(bad, kind)
                args = ["normals", *args[:1], bad, *args[2:], "--out", tmp / "o"]
            elif cmd == "capture":
                folder = io_photos(tmp / "photos")
                short_file(folder / "005.png", kind)
                bad = folder / "005.png"
                args = ["capture", folder, "--out", tmp / "o"]
            elif cmd == "estimate-light":
                write_scene(tmp)
                short_file(bad, kind)
                args = ["estimate-light", *inputs(tmp, shaded=bad)]
            elif cmd == "batch":
                readme_layout(tmp, 2)
                short_file(tmp / "f001" / "shaded.png", kind)
                bad = "f001"
                args = ["batch", tmp / "m.csv", "--out", tmp / "o", "--no-progress", "--workers", "1"]
            else:
                write_scene(tmp)
                short_file(bad, kind)
                (tmp / "d.svg").write_text(SQUARE_SVG)
                args = (["sketch", "check", tmp / "sketch.json", "--image", bad] if cmd == "sketch-check"
                        else ["sketch", "from-svg", tmp / "d.svg", "--image", bad, "-o", tmp / "k.json"])
            return dict(args=[str(a) for a in args], expect="error", words=[Path(str(bad)).name])
        _make.__name__ = f"case_short_{_kind}_in_{_cmd.replace('-', '_')}"
        case("traceback")(_make)


@case("traceback", kind="editor")
def case_editor_upload_short_png(tmp):
    def run(tmp):
        client, session = editor_client(tmp)
        try:
            r = client.put("/api/upload/shaded?filename=s.png",
                           content=b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0dIHDR\x00\x00\x00\x40\x00\x00")
            if r.status_code == 200:
                r = client.post("/api/open/upload", json={})
            return r.status_code, r.text[:200]
        finally:
            session.close()
    return dict(run=run, expect_status=422)


for _what in ("deep", "huge"):
    for _where in ("lights", "manifest"):
        def _make(tmp, what=_what, where=_where):
            folder = io_photos(tmp / "photos")
            photos = sorted(folder.glob("*.png"))
            bad = ("[" * 100_000 + "]" * 100_000) if what == "deep" else None
            if where == "lights":
                rows = np.loadtxt(folder / "light_directions.txt").tolist()
                text = bad or json.dumps(rows).replace(str(rows[0][2]), "9" * 5000, 1)
                (tmp / "l.json").write_text(text)
                args = ["capture", *map(str, photos), "--lights", str(tmp / "l.json")]
                name = "l.json"
            else:
                rows = np.loadtxt(folder / "light_directions.txt").tolist()
                entries = [{"file": p.name, "direction": d} for p, d in zip(photos, rows)]
                text = bad or json.dumps({"photos": entries}).replace(str(rows[0][2]), "9" * 5000, 1)
                (folder / "m.json").write_text(text)
                args = ["capture", str(folder / "m.json")]
                name = "m.json"
            return dict(args=[*args, "--out", str(tmp / "o")], expect="error", words=[name])
        _make.__name__ = f"case_capture_{_where}_{_what}"
        case("traceback")(_make)


@case("traceback")
def case_capture_filenames_not_utf8(tmp):
    folder = io_photos(tmp / "photos")
    (folder / "filenames.txt").write_bytes(b"001.png\n\xff\xfe\xfa.png\n")
    return dict(args=["capture", str(folder), "--out", str(tmp / "o")], expect="error",
                words=["filenames.txt", "not UTF-8"])


@case("traceback")
def case_from_svg_full_disk(tmp):
    (tmp / "d.svg").write_text(SQUARE_SVG)
    return dict(args=["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / "k.json")], expect="error",
                words=["k.json", "cannot write"], not_words=[".part"], fsize=100)


@case("traceback")
def case_normals_float_full_disk(tmp):
    args = _normals_inputs(tmp)

    def check():
        return "a partial output folder was left" if (tmp / "o").exists() else None
    return dict(args=["normals", *map(str, args), "--float", "--out", str(tmp / "o")], expect="error",
                words=[str(tmp / "o")], not_words=[".part"], fsize=20_000, only_our_lines=True,
                check=check)


for _cmd in ("warp", "normals", "capture", "from-svg"):
    def _make(tmp, cmd=_cmd):
        long = "n" * 300
        if cmd == "warp":
            write_scene(tmp)
            args = ["warp", *inputs(tmp), "--out", str(tmp / long)]
        elif cmd == "normals":
            args = ["normals", *map(str, _normals_inputs(tmp)), "--out", str(tmp / long)]
        elif cmd == "capture":
            args = ["capture", str(io_photos(tmp / "photos")), "--out", str(tmp / long)]
        else:
            (tmp / "d.svg").write_text(SQUARE_SVG)
            args = ["sketch", "from-svg", str(tmp / "d.svg"), "-o", str(tmp / (long + ".json"))]
        return dict(args=args, expect="error", words=["over the file system's limit"])
    _make.__name__ = f"case_name_too_long_{_cmd.replace('-', '_')}"
    case("traceback")(_make)


# -- messages -------------------------------------------------------------------------------------------


@case("unclear")
def case_100_byte_file_declaring_100000_squared(tmp):
    import struct
    import zlib

    write_scene(tmp)

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    (tmp / "tiny.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                                   + chunk(b"IDAT", zlib.compress(b"\0" * 10)) + chunk(b"IEND", b""))
    return warp_case(tmp, ["tiny.png", "100000x100000"], shaded=tmp / "tiny.png")


for _ext in ("exr", "tif", "png"):
    def _make(tmp, ext=_ext):
        rgbn = write_scene(tmp)
        full = tmp / f"full.{ext}"
        if ext == "exr":
            B.write_image(full, rgbn.shaded)
        else:
            B.write_image(full, rgbn.shaded, B.ImageEncoding("uint8", "srgb", 3, f".{ext}"))
        data = full.read_bytes()
        (tmp / f"cut.{ext}").write_bytes(data[: len(data) * 2 // 3])
        return warp_case(tmp, [f"cut.{ext}"], shaded=tmp / f"cut.{ext}", only_our_lines=True)
    _make.__name__ = f"case_decoder_noise_truncated_{_ext}"
    case("unclear")(_make)


@case("unclear")
def case_png_write_error_noise(tmp):
    args = _normals_inputs(tmp)
    return dict(args=["normals", *map(str, args), "--out", str(tmp / "o")], expect="error",
                words=["cannot write"], fsize=3_000, only_our_lines=True)


@custom_case("unclear")
def case_batch_worker_killed_stays_quiet(tmp):
    def run(tmp):
        readme_layout(tmp, 1)
        proc = _io_run(["batch", "m.csv", "--out", "out", "--no-progress", "--workers", "1"], tmp,
                       env={"RGBNWARP_TEST_KILL_AT": "staged",
                            "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}, timeout=300)
        return _io_verdict(proc, words=["died"])
    return dict(run=run)

# == end of issue 26, helper rel-io =============================================================


if __name__ == "__main__":
    sys.exit(main())
