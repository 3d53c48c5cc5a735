"""Adversarial inputs (issue 18): every case of the hardening pass, kept as a test.

Each test feeds one kind of hostile or careless input and checks the promise of
DESIGN.md: a one-line error naming the input and the fix (exit status 2, HTTP
422), nothing lost, nothing half-written, no silent wrong result, no hang.
Everything is written under pytest's tmp_path.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import ImageFileError, InputError, RGBNWarpWarning, SketchError

SHAPE = (64, 64)


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tree(folder):
    """{relative path: digest} of every file under ``folder``."""
    return {str(p.relative_to(folder)): _digest(p) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo scene as files (albedo, normals, shaded, mask, sketch) in one folder."""
    root = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene(SHAPE)
    B.write_image(root / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_image(root / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(root / "normals.png", rgbn.normals)
    B.write_mask(root / "mask.png", rgbn.mask)
    S.save(demo_sketch(SHAPE), root / "sketch.json")
    return root


def warp_args(folder, out, *extra, shaded=None):
    return ["warp", "--albedo", str(folder / "albedo.png"), "--normals", str(folder / "normals.png"),
            "--shaded", str(shaded or folder / "shaded.png"), "--mask", str(folder / "mask.png"),
            "--sketch", str(folder / "sketch.json"), "--out", str(out), *extra]


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("rgbnwarp: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# -- data loss: outputs never replace inputs; output folders all or none ----------------


def test_warp_out_dot_beside_its_inputs_is_refused(scene, tmp_path, capsys, monkeypatch):
    work = tmp_path / "w"
    work.mkdir()
    for p in scene.iterdir():
        (work / p.name).write_bytes(p.read_bytes())
    before = _tree(work)
    monkeypatch.chdir(work)
    assert main(warp_args(work, ".")) == 2
    _one_line_error(capsys, "did not write", "choose a new or empty folder")
    assert _tree(work) == before


@pytest.mark.parametrize("link", ["same", "hardlink"])
def test_warp_refuses_an_output_that_is_its_own_input(scene, tmp_path, capsys, link):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    capsys.readouterr()
    shaded = out / "result.png"
    if link == "hardlink":
        shaded = tmp_path / "linked.png"
        os.link(out / "result.png", shaded)
    before = _tree(out)
    assert main(warp_args(scene, out, shaded=shaded)) == 2
    _one_line_error(capsys, "is an input of this command")
    assert _tree(out) == before


def test_output_folder_holds_exactly_one_runs_files(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    assert (out / "warped_albedo.png").exists()
    assert main(warp_args(scene, out, "--no-relight")) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "color"
    names = sorted(p.name for p in out.iterdir())
    assert names == ["color_warp.png", "report.json", "result.png", "seam.png", "uncovered.png"]


def test_output_folder_is_replaced_all_or_none(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    (out / "seam.png").unlink()
    (out / "seam.png").mkdir()
    before = _tree(out)
    assert main(warp_args(scene, out, "--no-relight")) == 2
    _one_line_error(capsys, "seam.png (a folder)")
    assert _tree(out) == before and (out / "seam.png").is_dir()


def test_empty_out_is_refused(scene, capsys):
    assert main(warp_args(scene, "")) == 2
    _one_line_error(capsys, "--out ''")


def test_write_failure_names_the_output_not_a_staging_folder(tmp_path):
    from rgbnwarp._shared.atomic import publish_files

    def fails(path):
        raise ImageFileError(f"{path}: cannot write (No space left on device)")

    out = tmp_path / "o"
    with pytest.raises(ImageFileError) as info:
        publish_files(out, {"a.png": lambda p: p.write_bytes(b"x"), "b.png": fails}, {"a.png", "b.png"})
    assert ".part" not in str(info.value) and str(out) in str(info.value)
    assert not out.exists()  # created for this run, removed again


# -- image files: format from content, header checks before decoding, damage is an error --------


def _deflate_tiff(path, width, height):
    """A small TIFF whose header claims ``width`` x ``height`` (the data need not be there)."""
    import struct

    entries = [(256, 4, 1, width), (257, 4, 1, height), (258, 3, 1, 8), (259, 3, 1, 8),
               (262, 3, 1, 1), (273, 4, 1, 8), (277, 3, 1, 1), (278, 4, 1, height), (279, 4, 1, 16)]
    ifd = struct.pack("<H", len(entries))
    for tag, typ, count, value in entries:
        ifd += struct.pack("<HHI", tag, typ, count) + (struct.pack("<HH", value, 0) if typ == 3
                                                         else struct.pack("<I", value))
    body = b"\x00" * 16
    path.write_bytes(b"II*\x00" + struct.pack("<I", 8 + len(body)) + body + ifd + b"\x00\x00\x00\x00")


@pytest.mark.parametrize("name", ["b.png", "b.jpg", "b.tif"])
def test_pixel_limit_is_checked_from_the_content_not_the_name(tmp_path, name):
    path = tmp_path / name
    _deflate_tiff(path, 30000, 30000)
    with pytest.raises(ImageFileError, match=r"30000x30000 = 900,000,000 pixels, over the limit"):
        B.read_image(path)


def test_tiff_with_thousands_of_samples_is_refused_before_decoding(tmp_path):
    import struct

    path = tmp_path / "s.tif"
    _deflate_tiff(path, 10, 10)
    data = bytearray(path.read_bytes())
    i = data.index(struct.pack("<HHI", 277, 3, 1))
    data[i + 8:i + 10] = struct.pack("<H", 3000)
    path.write_bytes(bytes(data))
    with pytest.raises(ImageFileError, match="3000 samples per pixel"):
        B.read_image(path)


def test_sparse_npy_with_thousands_of_channels_is_refused_from_its_header(tmp_path):
    path = tmp_path / "wide.npy"
    arr = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=(240, 320, 3000))
    del arr
    with pytest.raises(ImageFileError, match=r"shape \(240, 320, 3000\); expected"):
        B.read_image(path)


@pytest.mark.parametrize("kind", ["jpg", "png"])
def test_truncated_pictures_are_errors_without_decoder_chatter(tmp_path, kind, capfd):
    import cv2

    rng = np.random.default_rng(0)
    full = tmp_path / f"full.{kind}"
    cv2.imwrite(str(full), (rng.random((64, 64, 3)) * 255).astype(np.uint8))
    cut = tmp_path / f"cut.{kind}"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageFileError, match=r"cut\.(jpg|png): (the decoder reports a damaged|cannot decode)"):
        B.read_image(cut)
    assert capfd.readouterr().err == ""  # libjpeg/libpng printed nothing of their own


@pytest.mark.parametrize("where", ["shaded", "albedo"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_are_refused_naming_file_and_pixel(tmp_path, where, value):
    rgbn, _ = render_scene(SHAPE)
    files = {}
    for name in ("shaded", "albedo"):
        arr = getattr(rgbn, name).copy()
        if name == where:
            arr[30, 40, 1] = value
        files[name] = tmp_path / f"{name}.npy"
        np.save(files[name], arr)
    files["normals"] = tmp_path / "normals.npy"
    np.save(files["normals"], rgbn.normals)
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    with pytest.raises(InputError, match=rf"{where} '.*{where}\.npy': 1 pixel\(s\).* NaN or infinite "
                                         r"\(first at x=40, y=30\)"):
        B.load_rgbn(files["albedo"], files["normals"], files["shaded"], tmp_path / "mask.png")


def test_non_finite_albedo_outside_the_mask_is_harmless(tmp_path):
    rgbn, _ = render_scene(SHAPE)
    albedo = rgbn.albedo.copy()
    albedo[0, 0] = np.nan
    assert not rgbn.mask[0, 0]
    img = B.load_rgbn(albedo, rgbn.normals, rgbn.shaded, rgbn.mask)
    assert np.isfinite(img.albedo).all()


@pytest.mark.parametrize("role", ["albedo", "shaded", "normals"])
def test_bool_npy_is_refused_except_as_a_mask(tmp_path, role):
    rgbn, _ = render_scene(SHAPE)
    paths = {"albedo": tmp_path / "a.npy", "normals": tmp_path / "n.npy", "shaded": tmp_path / "s.npy"}
    np.save(paths["albedo"], rgbn.albedo)
    np.save(paths["normals"], rgbn.normals)
    np.save(paths["shaded"], rgbn.shaded)
    np.save(paths[role], np.ones(SHAPE + (3,), bool))
    np.save(tmp_path / "m.npy", rgbn.mask)
    with pytest.raises(ImageFileError, match="is a bool array, which holds a mask"):
        B.load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], tmp_path / "m.npy")
    np.save(paths[role], getattr(rgbn, role))
    assert B.load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], tmp_path / "m.npy").mask.sum() \
        == rgbn.mask.sum()


def test_grey_photo_with_rgb_albedo_is_accepted(tmp_path):
    rgbn, _ = render_scene(SHAPE)
    grey = rgbn.shaded.mean(axis=2)
    with pytest.warns(RGBNWarpWarning, match="has colour but the shaded photo is grey; its luminance"):
        img = B.load_rgbn(rgbn.albedo, rgbn.normals, grey, rgbn.mask)
    assert img.shaded.shape == SHAPE + (3,)
    np.testing.assert_allclose(img.shaded[:, :, 0], grey, atol=0)
    lum = rgbn.albedo @ np.array(B.LUMINANCE, np.float32)  # grey against grey (issue 26)
    np.testing.assert_allclose(img.albedo, np.repeat(lum[:, :, None], 3, axis=2), atol=1e-6)


def test_special_files_are_named_as_such(tmp_path, monkeypatch):
    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    with pytest.raises(ImageFileError, match="is not a regular file"):
        B.read_image(fifo)
    link = tmp_path / "zero.png"
    link.symlink_to("/dev/zero")
    with pytest.raises(ImageFileError, match="is not a regular file.*through a symbolic link"):
        B.read_image(link)
    dangling = tmp_path / "gone.png"
    dangling.symlink_to(tmp_path / "nothing.png")
    with pytest.raises(ImageFileError, match="symbolic link to a missing file"):
        B.read_image(dangling)


def test_unreadable_image_says_permission_denied(tmp_path, monkeypatch):
    import cv2

    path = tmp_path / "locked.png"
    cv2.imwrite(str(path), np.zeros((4, 4, 3), np.uint8))
    real_open = os.open

    def deny(file, *args, **kwargs):  # what a mode-000 file gives a non-root user
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(os, "open", deny)  # the readers open without blocking, through os.open
    with pytest.raises(ImageFileError, match="permission denied; make the file readable"):
        B.read_image(path)


def test_bool_normals_message_says_what_is_wrong(tmp_path):
    np.save(tmp_path / "n.npy", np.ones((4, 4, 3), bool))
    with pytest.raises(ImageFileError, match="a normal map holds float unit vectors"):
        B.read_normals(tmp_path / "n.npy")


# -- JSON from users: huge integers, deep nesting ----------------------------------------------

_BASE_SKETCH = {"format": "rgbnwarp.sketch", "version": 1,
                "steps": [{"roi": [[20, 15], [60, 15], [60, 45], [20, 45]],
                           "target": [[60, 20], [70, 30], [60, 40]]}]}


def _with(text_from, value):
    return json.dumps(_BASE_SKETCH).replace(text_from, value, 1)


@pytest.mark.parametrize("digits", [401, 5001])
@pytest.mark.parametrize("where", ["coordinate", "brush_radius", "contains"])
def test_huge_integers_in_a_sketch_are_one_line_errors(digits, where):
    big = "9" * digits
    if where == "coordinate":
        text = _with("70", big)
    elif where == "brush_radius":
        text = json.dumps({**_BASE_SKETCH, "light": {"highlight": [], "midtone": [[[1, 2], [3, 4]]],
                                                     "brush_radius": 1}}).replace(
            '"brush_radius": 1', f'"brush_radius": {big}')
    else:
        text = _with('"target"', f'"fixed": {{"contains": [{big}, 3]}}, "target"')
    with pytest.raises(SketchError, match="k.json: .*(NaN or infinite|positive number)"):
        S.loads(text, source="k.json")


def test_deeply_nested_json_is_a_one_line_error(tmp_path):
    deep = "[" * 200_000 + "]" * 200_000
    with pytest.raises(SketchError, match="nested too deeply"):
        S.loads(deep, source="k.json")
    (tmp_path / "m.json").write_text(deep)
    from rgbnwarp.apps.batch import read_manifest

    with pytest.raises(InputError, match="manifest .*m.json: not readable JSON: nested too deeply"):
        read_manifest(tmp_path / "m.json")
    (tmp_path / "l.json").write_text('{"ambient": [0, 0, 0], "direction": [0, 0, ' + "9" * 5001
                                     + '], "intensity": 1}')
    from rgbnwarp.light import Lighting

    with pytest.raises(InputError, match="l.json: Lighting.direction: needs 3 finite numbers"):
        Lighting.load(tmp_path / "l.json")


@pytest.mark.parametrize("what", ["fifo", "picture"])
def test_sketch_that_is_a_fifo_or_a_picture_is_refused_without_blocking(tmp_path, what):
    path = tmp_path / ("k.json" if what == "fifo" else "k.png")
    if what == "fifo":
        os.mkfifo(path)
        match = "not a regular file"
    else:
        path.write_bytes(b"\x89PNG")
        match = "is a PNG file, not a sketch"
    with pytest.raises(SketchError, match=match):
        S.load(path)


# -- the editor's server: Host header, 422 for hostile bodies, uploads ----------------------


@pytest.fixture
def editor(tmp_path):
    import warnings

    from rgbnwarp.apps.server import EditorSession, create_app

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
        from fastapi.testclient import TestClient

    rgbn, _ = render_scene(SHAPE)
    for name in ("albedo", "normals", "shaded"):
        np.save(tmp_path / f"{name}.npy", getattr(rgbn, name))
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    session = EditorSession(sketch_path=tmp_path / "sketch.json", max_upload_bytes=10_000_000)
    session.open_files(tmp_path / "shaded.npy", tmp_path / "albedo.npy", tmp_path / "normals.npy",
                       tmp_path / "mask.png")
    token = "tok-adversarial"
    with TestClient(create_app(session, token), base_url="http://127.0.0.1") as client:
        client.headers["X-RGBNWarp-Token"] = token
        yield client, session, tmp_path
    session.close()


@pytest.mark.parametrize("host, status", [("127.0.0.1:8000", 200), ("localhost:1", 200),
                                          ("[::1]:80", 200), ("evil.example:8000", 403),
                                          ("127.0.0.1.evil.example", 403), ("", 403)])
def test_editor_checks_the_host_header(editor, host, status):
    client, _, _ = editor
    r = client.get("/api/session", headers={"host": host})
    assert r.status_code == status
    if status == 403:
        assert "Host header" in r.json()["error"]


def _sketch_obj(**changes):
    sk = json.loads(json.dumps(_BASE_SKETCH))
    sk["steps"][0].update(changes)
    return sk


@pytest.mark.parametrize("endpoint", ["/api/sketch/save", "/api/preview", "/api/apply"])
@pytest.mark.parametrize("body", ["huge", "huge5001", "deep"])
def test_editor_answers_hostile_json_with_422(editor, endpoint, body):
    client, _, _ = editor
    if body == "deep":
        text = '{"sketch": ' + "[" * 200_000 + "]" * 200_000 + "}"
    else:
        big = "9" * (401 if body == "huge" else 5001)
        text = json.dumps({"sketch": _sketch_obj()}).replace("70", big, 1)
    r = client.post(endpoint, content=text, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["error"]


@pytest.mark.parametrize("body", ["huge", "deep"])
def test_editor_sketch_parse_answers_hostile_text_with_422(editor, body):
    client, _, _ = editor
    text = ("[" * 200_000 + "]" * 200_000) if body == "deep" else _with("70", "9" * 5001)
    r = client.post("/api/sketch/parse", content=text)
    assert r.status_code == 422, r.text


@pytest.mark.parametrize("direction", ["abc", {"x": 1}, [1, 2], [True, 0, 1], [0, 0, 0]])
def test_editor_bad_light_direction_is_422(editor, direction):
    client, _, _ = editor
    r = client.post("/api/preview", json={"sketch": _sketch_obj(), "light_direction": direction})
    assert r.status_code == 422, r.text
    assert r.json()["error"]


def test_editor_second_upload_to_a_slot_replaces_the_first(editor):
    client, session, tmp = editor
    rgbn, _ = render_scene(SHAPE)
    import io

    def npy(arr):
        buf = io.BytesIO()
        np.save(buf, arr)
        return buf.getvalue()

    first = npy(np.zeros(SHAPE + (3,), np.float32))
    second = npy(np.clip(rgbn.shaded, 0, 1))
    for data in (first, second):
        r = client.put("/api/upload/shaded?filename=photo.npy", content=data)
        assert r.status_code == 200, r.text
    r = client.post("/api/open/upload", json={})
    assert r.status_code == 200, r.text
    np.testing.assert_array_equal(session.rgbn.shaded, np.clip(rgbn.shaded, 0, 1))
    r = client.put("/api/upload/shaded?filename=photo.png", content=b"\x89PNG\r\n\x1a\n")  # new type
    assert r.status_code == 200
    assert sorted(p.name for p in (session._workdir / "uploads").iterdir()) == ["shaded.png"]


# -- command line: editor, animate, batch ----------------------------------------------------


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0"])
def test_edit_max_upload_mb_must_be_finite(value, capsys):
    assert main(["edit", "--demo", "--no-browser", "--max-upload-mb", value]) == 2
    _one_line_error(capsys, "--max-upload-mb must be a finite number")


def test_edit_refuses_a_picture_as_the_sketch_file(scene, capsys):
    before = _digest(scene / "shaded.png")
    assert main(["edit", "--shaded", str(scene / "shaded.png"), "--sketch", str(scene / "shaded.png"),
                 "--no-browser"]) == 2
    _one_line_error(capsys, "Save would replace it")
    assert _digest(scene / "shaded.png") == before


@pytest.mark.parametrize("fps", ["1e-9", "1e9", "nan"])
def test_animate_fps_is_bounded(scene, tmp_path, fps, capsys):
    args = warp_args(scene, "unused")[:-2]
    assert main(["animate", *args[1:], "-o", str(tmp_path / "a.gif"), "--fps", fps]) == 2
    _one_line_error(capsys, "--fps")


@pytest.mark.parametrize("link", ["same", "hardlink"])
def test_animate_refuses_to_overwrite_an_input(scene, tmp_path, link, capsys):
    src = scene / "sketch.json"
    target = tmp_path / "k.gif"
    if link == "hardlink":
        os.link(src, target)
    else:
        target = src.with_suffix(".gif")
        target.write_bytes(src.read_bytes())
        src = target
    args = ["animate", "--albedo", str(scene / "albedo.png"), "--normals", str(scene / "normals.png"),
            "--shaded", str(scene / "shaded.png"), "--sketch", str(scene / "sketch.json"),
            "--lighting" if link == "same" else "--mask", str(src) if link == "same" else str(target),
            "-o", str(target)]
    before = _digest(target)
    assert main(args) == 2
    _one_line_error(capsys, "would be overwritten")
    assert _digest(target) == before


def test_gif_write_failure_is_one_error_without_a_traceback(tmp_path):
    import subprocess
    import sys

    code = ("import resource, signal, numpy as np\n"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))  # a full disk, as it looks\n"
            "from rgbnwarp.apps import animate as A\n"
            "from rgbnwarp.errors import InputError\n"
            "frames = [np.random.default_rng(i).random((96, 96, 3)).astype(np.float32) for i in range(8)]\n"
            "try:\n"
            f"    A.write_animation({str(tmp_path / 'a.gif')!r}, frames, fps=5)\n"
            "except InputError as e:\n"
            "    print('ERR', e)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert "ERR -o" in proc.stdout and "cannot write the animation" in proc.stdout, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "a.gif").exists() and list(tmp_path.iterdir()) == []


def _readme_layout(root, n=2):
    """The README's batch layout: fNNN/albedo.png ... and a manifest naming the frames fNNN."""
    rgbn, _ = render_scene(SHAPE)
    S.save(demo_sketch(SHAPE), root / "sketch.json")
    rows = ["name,albedo,normals,shaded,mask,sketch"]
    for i in range(n):
        f = root / f"f{i:03d}"
        f.mkdir()
        B.write_image(f / "shaded.png", rgbn.shaded, rgbn.encoding)
        B.write_image(f / "albedo.png", rgbn.albedo, rgbn.encoding)
        B.write_normals(f / "normals.png", rgbn.normals)
        B.write_mask(f / "mask.png", rgbn.mask)
        rows.append(f"f{i:03d},f{i:03d}/albedo.png,f{i:03d}/normals.png,f{i:03d}/shaded.png,"
                    f"f{i:03d}/mask.png,sketch.json")
    (root / "m.csv").write_text("\n".join(rows) + "\n")


def test_batch_out_dot_with_the_readme_layout_loses_nothing(tmp_path, capsys, monkeypatch):
    _readme_layout(tmp_path)
    before = _tree(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert main(["batch", "m.csv", "--out", ".", "--no-progress"]) == 2
    _one_line_error(capsys, "frame f000", "holds the input")
    assert _tree(tmp_path) == before


def test_batch_refuses_a_frame_folder_hard_linked_to_an_input(tmp_path, capsys):
    _readme_layout(tmp_path, n=1)
    out = tmp_path / "out"
    (out / "f000").mkdir(parents=True)
    os.link(tmp_path / "f000" / "shaded.png", out / "f000" / "result.png")
    before = _tree(tmp_path)
    assert main(["batch", str(tmp_path / "m.csv"), "--out", str(out), "--no-progress"]) == 2
    _one_line_error(capsys, "is an input of this command")
    assert _tree(tmp_path) == before


def test_batch_empty_out_is_refused(tmp_path, capsys):
    _readme_layout(tmp_path, n=1)
    assert main(["batch", str(tmp_path / "m.csv"), "--out", "", "--no-progress"]) == 2
    _one_line_error(capsys, "--out ''")


def test_resume_does_not_skip_a_frame_with_a_missing_picture(scene, tmp_path):
    from rgbnwarp.apps.batch import frame_is_complete

    out = tmp_path / "f"
    assert main(warp_args(scene, out)) == 0
    assert frame_is_complete(out)
    for name in ("result.png", "warped_normals.png"):
        data = (out / name).read_bytes()
        (out / name).unlink()
        assert not frame_is_complete(out)
        (out / name).write_bytes(b"")
        assert not frame_is_complete(out)
        (out / name).write_bytes(data)
    assert frame_is_complete(out)


@pytest.mark.parametrize("address, words", [
    ("inproc://x", "transport is not supported"), ("ucx://127.0.0.1:8786", "transport is not supported"),
    ("tls://127.0.0.1:8786", "transport is not supported"), ("tcp://127.0.0.1:99999", "port 1 to 65535"),
    ("tcp://127.0.0.1", "tcp://HOST:PORT"), ("127.0.0.1:8786", "tcp://HOST:PORT")])
def test_bad_scheduler_addresses_are_one_line_errors(address, words):
    from rgbnwarp.apps.batch import dask_client

    with pytest.raises(InputError, match=words):
        with dask_client(scheduler=address):
            pass


def _server(kind):
    """A local socket server that never answers ('silent') or answers like HTTP."""
    import socket
    import threading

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
    return srv, held


@pytest.mark.parametrize("kind, words", [("silent", "gave no Dask answer within 2 s"),
                                         ("http", "did not answer as a Dask scheduler")])
@pytest.mark.slow
def test_scheduler_that_is_not_dask_is_a_bounded_one_line_error(kind, words, monkeypatch):
    from rgbnwarp.apps import batch
    from rgbnwarp.apps.batch import dask_client

    monkeypatch.setattr(batch, "HANDSHAKE_TIMEOUT", 2.0)
    srv, held = _server(kind)
    try:
        with pytest.raises(InputError, match=words):
            with dask_client(scheduler=f"tcp://127.0.0.1:{srv.getsockname()[1]}"):
                pass
    finally:
        srv.close()
        for c in held:
            c.close()


def test_local_cluster_that_cannot_start_is_one_line(monkeypatch):
    from rgbnwarp.apps.batch import dask_client

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("rgbnwarp.apps.batch.LocalCluster", broken)
    with pytest.raises(InputError, match="cannot start a local Dask cluster of 1 worker"):
        with dask_client(workers=1):
            pass


# -- SVG import: shape transforms, bounded flattening, broken path data ------------------------


def _svg(tmp_path, body, w=100, h=100):
    path = tmp_path / "d.svg"
    path.write_text(f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}">{body}</svg>')
    return path


def _rotate(points, deg, cx, cy):
    a = np.radians(deg)
    p = np.asarray(points, float) - (cx, cy)
    return p @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]]) + (cx, cy)


@pytest.mark.parametrize("transform", ["rotate(30 50 50)", "skewX(20)", "matrix(0.8 0.3 -0.2 0.9 5 7)"])
def test_svg_rect_transform_is_applied_like_on_a_path(tmp_path, transform):
    target = '<path id="target" d="M 60 40 L 75 50 L 60 60"/>'
    rect = _svg(tmp_path, f'<rect id="roi" x="30" y="35" width="30" height="30" transform="{transform}"/>'
                + target)
    got = S.from_svg(rect).steps[0].roi
    path = _svg(tmp_path, f'<path id="roi" d="M 30 35 L 60 35 L 60 65 L 30 65 Z" transform="{transform}"/>'
                + target)
    want = S.from_svg(path).steps[0].roi
    np.testing.assert_allclose(got[:4], want[:4], atol=1e-9)


@pytest.mark.parametrize("shape", ["circle", "ellipse"])
@pytest.mark.parametrize("transform", ["rotate(40 50 50)", "skewX(25)"])
def test_svg_circle_and_ellipse_transforms_are_applied(tmp_path, shape, transform):
    el = ('<circle id="roi" cx="50" cy="50" r="15"' if shape == "circle"
          else '<ellipse id="roi" cx="50" cy="50" rx="18" ry="9"')
    svg = _svg(tmp_path, f'{el} transform="{transform}"/><path id="target" d="M 60 40 L 75 50 L 60 60"/>')
    roi = S.from_svg(svg).steps[0].roi + 0.5  # back to drawing units (pixel centres at -0.5)
    rx, ry = (15, 15) if shape == "circle" else (18, 9)
    if transform.startswith("rotate"):
        local = _rotate(roi, -40, 50, 50)
    else:
        local = roi.copy()
        local[:, 0] -= np.tan(np.radians(25)) * local[:, 1]
    radius = np.hypot((local[:, 0] - 50) / rx, (local[:, 1] - 50) / ry)
    np.testing.assert_allclose(radius, 1.0, atol=2e-3)


@pytest.mark.parametrize("body", [
    '<path id="roi" d="M 0 0 C 1 0 1 1 0 1 Z" transform="scale(1e7)"/>',
    '<path id="roi" d="M 0 0 ' + "C 1 0 1 1 0 1 " * 1 + 'Z" transform="scale(1e9)"/>',
    '<circle id="roi" cx="0" cy="0" r="1" transform="rotate(10) scale(1e7)"/>',
])
def test_svg_flattening_is_bounded(tmp_path, body):
    svg = _svg(tmp_path, body + '<path id="target" d="M 60 40 L 75 50 L 60 60"/>')
    with pytest.raises(SketchError, match=r"d.svg: roi: flattening the drawing needs more than 1,000,000 points"):
        S.from_svg(svg)


@pytest.mark.parametrize("d, words", [("M 20 15 L 60 15 L 60 x45 L 20 45 Z", "unexpected 'x'"),
                                      ("M 20 15 L 60 15 60 45 Q 20 Z", "'Q' has 1 number"),
                                      ("L 20 15 L 60 15 L 60 45 Z", "starts with .L. instead of a moveto")])
def test_broken_svg_path_data_is_named(tmp_path, d, words):
    svg = _svg(tmp_path, f'<path id="roi" d="{d}"/><path id="target" d="M 60 20 L 70 30 L 60 40"/>', 80, 60)
    with pytest.raises(SketchError, match=r"roi: the path data \(d attribute\) of 'roi' is broken \(" + words):
        S.from_svg(svg)


def test_bow_tie_roi_says_it_crosses_itself():
    with pytest.raises(SketchError, match="roi: crosses itself"):
        S.loads(json.dumps({**_BASE_SKETCH, "steps": [{"roi": [[20, 15], [60, 45], [60, 15], [20, 45]],
                                                          "target": [[60, 20], [70, 30], [60, 40]]}]}))
    with pytest.raises(SketchError, match="roi: encloses no area"):  # a flat loop that does not cross
        S.loads(json.dumps({**_BASE_SKETCH, "steps": [{"roi": [[20, 15], [40, 15], [60, 15], [40, 15]],
                                                          "target": [[60, 20], [70, 30], [60, 40]]}]}))


# -- light strokes: bounded work, same masks as the plain rule ----------------------------------


def _brute_stroke_mask(strokes, radius, shape):
    """Plain NumPy twin: a pixel is in when its centre is within radius of any segment."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    mask = np.zeros(shape, bool)
    for pts in strokes:
        segs = [(pts[0], pts[0])] if len(pts) == 1 else list(zip(pts[:-1], pts[1:]))
        for a, b in segs:
            ab = b - a
            l2 = float(ab @ ab)
            t = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / l2, 0, 1) if l2 > 0 else 0.0
            d2 = (xx - a[0] - t * ab[0]) ** 2 + (yy - a[1] - t * ab[1]) ** 2
            mask |= d2 <= radius * radius + 1e-9
    return mask


@pytest.mark.parametrize("radius", [0.3, 1.0, 2.5, 7.0, 140.0])
def test_stroke_masks_match_the_plain_rule(rng, radius):
    from rgbnwarp.light import stroke_masks
    from rgbnwarp.sketch import LightStrokes

    shape = (50, 70)
    strokes = [rng.uniform(-20, 90, size=(n, 2)) for n in (1, 2, 7, 40)]
    for pts in strokes:
        pts[0] = rng.integers((0, 0), (70, 50))  # each covers a pixel centre (else it is an error)
    strokes.append(np.cumsum(rng.normal(0, 0.3, size=(500, 2)), axis=0) + (35, 25))  # a dense hand stroke
    midtone = [np.array([[5.0, 5.0]]), np.array([[-3.0, 10.0], [80.0, 12.0]])]
    hl, mid = stroke_masks(LightStrokes(highlight=strokes, midtone=midtone, brush_radius=radius), shape)
    np.testing.assert_array_equal(hl, _brute_stroke_mask(strokes, radius, shape))
    np.testing.assert_array_equal(mid, _brute_stroke_mask(midtone, radius, shape))


def test_huge_strokes_are_bounded_by_the_pixels_they_cover():
    from rgbnwarp.light import stroke_masks
    from rgbnwarp.sketch import LightStrokes

    t = np.linspace(0, 1, 1_000_000)
    long = np.column_stack([20 + 30 * t, 20 + 10 * np.sin(20 * t)])  # 1e6 points, a small area
    many = [np.array([[10.0 + i % 50, 10.0 + (i // 50) % 30]]) for i in range(60_000)]
    hl, mid = stroke_masks(LightStrokes(highlight=[long], midtone=many, brush_radius=2.0), (64, 80))
    assert hl.sum() < 64 * 80 and mid.sum() > 0
    with pytest.raises(Exception, match="too long or too many for the brush"):
        zigzag = np.tile([[0.0, 0.0], [4000.0, 4000.0]], (200_000, 1))
        stroke_masks(LightStrokes(highlight=[zigzag], midtone=[], brush_radius=3.0), (4000, 4000))


# -- messages name the sketch file ---------------------------------------------------------------


def test_curve_errors_name_the_sketch_file(scene, tmp_path, capsys):
    sketch = tmp_path / "mine.json"
    d = json.loads((scene / "sketch.json").read_text())
    d["steps"][0]["target"] = [[300.0, 300.0], [310.0, 310.0]]  # ends far from the ROI
    d["steps"][0]["skeletons"] = []
    sketch.write_text(json.dumps(d))
    args = warp_args(scene, tmp_path / "o")
    args[args.index("--sketch") + 1] = str(sketch)
    assert main(args) == 2
    line = _one_line_error(capsys)
    assert "mine.json" in line


def test_light_stroke_errors_name_the_sketch_file(scene, tmp_path, capsys):
    sketch = tmp_path / "mine.json"
    d = json.loads((scene / "sketch.json").read_text())
    d["light"]["highlight"] = [[[75.0, 75.0], [80.0, 75.0]]]  # just off the 64x64 picture
    sketch.write_text(json.dumps(d))
    args = warp_args(scene, tmp_path / "o")
    args[args.index("--sketch") + 1] = str(sketch)
    assert main(args) == 2
    _one_line_error(capsys, "mine.json", "light.highlight[0]: covers no pixel")


# -- an unwritable Numba cache ----------------------------------------------------------------------


def test_unwritable_numba_cache_falls_back_to_a_private_folder(tmp_path, monkeypatch):
    from rgbnwarp._shared import numba_cache as _numba_cache

    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setattr(_numba_cache.tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    env = {"XDG_CACHE_HOME": str(blocker / "cache")}
    folder, note = _numba_cache.choose(blocker / "pkg", env)
    assert folder == str(tmp_path / "tmp" / f"rgbnwarp-numba-cache-{os.getuid()}")
    assert "is writable" in note and "cached in" in note
    folder, note = _numba_cache.choose(tmp_path / "pkg", env)  # a writable install: left alone
    assert folder is None and note is None
    folder, note = _numba_cache.choose(tmp_path / "pkg", {"NUMBA_CACHE_DIR": str(blocker / "x")})
    assert folder is not None and "NUMBA_CACHE_DIR=" in note


@pytest.mark.slow
def test_unwritable_numba_cache_end_to_end(tmp_path):
    import subprocess
    import sys

    blocker = tmp_path / "file"
    blocker.write_text("")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(blocker / "cache"), TMPDIR=str(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "demo", "--out", str(tmp_path / "demo")],
                          capture_output=True, text=True, env=env, timeout=1200)
    assert proc.returncode == 0, proc.stderr
    assert "rgbnwarp: note: NUMBA_CACHE_DIR=" in proc.stderr and "Traceback" not in proc.stderr
    assert any((tmp_path / f"rgbnwarp-numba-cache-{os.getuid()}").rglob("*.nbi"))


def test_full_disk_during_warp_names_the_output_and_changes_nothing(scene, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    before = _tree(out)
    code = ("import resource, signal, sys\n"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000))  # a full disk, as it looks\n"
            "from rgbnwarp.apps.cli import main\n"
            f"sys.exit(main({warp_args(scene, out, '--no-relight')!r}))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and ".part" not in proc.stderr
    assert f"{out}/" in proc.stderr and "the disk may be full" in proc.stderr
    assert _tree(out) == before
