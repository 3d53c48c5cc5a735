"""Files, formats and outputs under attack (issue 26): every case of the pass, kept as a test.

Decoding valid photos while other threads print (the blocker: damage was read from file
descriptor 2), damaged and short files of every format, TIFF headers of every integer type,
all-or-nothing publishing of output folders (killed at each step), the output lock, full
disks and over-long names. Everything is written under pytest's tmp_path.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
import zlib

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import ImageFileError, InputError

SHAPE = (64, 64)

RNG = np.random.default_rng(26)


def _picture(shape=(48, 64, 3), dtype=np.uint8):
    top = np.iinfo(dtype).max
    return RNG.integers(0, top + 1, size=shape, dtype=dtype)


def _write(path, arr):
    assert cv2.imwrite(str(path), arr)
    return path


# -- the blocker: damage is never read from file descriptor 2 ---------------------------------


def test_decoding_while_another_thread_prints_refuses_nothing(tmp_path, capfd):
    """200 decodes of valid photos while a thread writes progress lines to stderr (fd 2):
    every photo reads back as stored, and every progress line stays visible."""
    files = []
    for k, ext in enumerate(("png", "jpg", "tif", "png")):
        dtype = np.uint16 if k == 3 else np.uint8
        files.append(_write(tmp_path / f"p{k}.{ext}", _picture(dtype=dtype)))
    want = [B.read_raw(f, None)[0] for f in files]
    stop = threading.Event()
    printed = []

    def chatter():
        n = 0
        while not stop.is_set():
            n += 1
            line = f"rgbnwarp: read {n}/200 photos"
            print(line, file=sys.stderr, flush=True)
            os.write(2, b"libfoo: a C library's own line\n")  # straight to fd 2, as C code does
            printed.append(line)

    thread = threading.Thread(target=chatter)
    thread.start()
    try:
        for i in range(200):
            raw, _, _ = B.read_raw(files[i % len(files)], None)
            assert np.array_equal(raw, want[i % len(files)])
    finally:
        stop.set()
        thread.join()
    err = capfd.readouterr().err
    assert printed and all(line in err for line in printed[:-1])
    assert err.count("libfoo: a C library's own line") >= len(printed) - 1


def _truncated(path):
    data = path.read_bytes()
    out = path.with_name("cut" + path.suffix)
    out.write_bytes(data[: len(data) * 2 // 3])
    return out


def _scribbled(path, at=0.5):
    data = bytearray(path.read_bytes())
    k = int(len(data) * at)
    data[k:k + 64] = bytes((b ^ 0xA5) for b in data[k:k + 64])
    out = path.with_name("bad" + path.suffix)
    out.write_bytes(bytes(data))
    return out


@pytest.mark.parametrize("ext", ["png", "jpg", "tif", "exr"])
def test_truncated_files_are_refused_naming_the_file_and_printing_nothing(tmp_path, ext, capfd):
    full = tmp_path / f"full.{ext}"
    if ext == "exr":
        B.write_image(full, RNG.random((48, 64, 3)).astype(np.float32))
    elif ext == "tif":
        # the IFD first (as many writers put it), so that the cut leaves the header readable
        _write(full, _picture())
    else:
        _write(full, _picture())
    cut = _truncated(full)
    with pytest.raises(ImageFileError, match=rf"cut\.{ext}: cannot (decode as|read the image size)"
                                             r".*(truncated|past its end).*export it again"):
        B.read_image(cut)
    assert capfd.readouterr().err == ""  # no decoder printed anything of its own


def test_a_damaged_png_chunk_is_refused_by_its_checksum(tmp_path, capfd):
    bad = _scribbled(_write(tmp_path / "full.png", _picture()))
    with pytest.raises(ImageFileError, match=r"bad\.png: cannot decode as PNG: the file has a "
                                             r"damaged PNG chunk \(IDAT at byte [\d,]+ fails its "
                                             r"CRC checksum\); export it again"):
        B.read_image(bad)
    assert capfd.readouterr().err == ""


def test_a_jpeg_with_a_broken_marker_structure_is_refused(tmp_path, capfd):
    full = _write(tmp_path / "full.jpg", _picture())
    data = bytearray(full.read_bytes())
    sos = data.index(b"\xff\xda")
    k = sos + 200
    data[k:k + 2] = b"\xff\x05"  # a reserved marker inside the scan: not a JPEG any more
    (tmp_path / "bad.jpg").write_bytes(bytes(data))
    with pytest.raises(ImageFileError, match=r"bad\.jpg: cannot decode as JPEG: the file has an "
                                             r"invalid JPEG marker 0xFF05 at byte"):
        B.read_image(tmp_path / "bad.jpg")
    without_eoi = full.read_bytes()[:-2]
    (tmp_path / "noend.jpg").write_bytes(without_eoi)
    with pytest.raises(ImageFileError, match=r"noend\.jpg: .*without the JPEG end-of-image marker"):
        B.read_image(tmp_path / "noend.jpg")
    assert capfd.readouterr().err == ""


# -- output folders: all or nothing, killed at every step, recovered by the next run -----------

_PUBLISH = r"""
import os, sys
from pathlib import Path
from rgbnwarp._shared import atomic as _atomic
if os.environ.get("NO_EXCHANGE"):
    _atomic._exchange = lambda a, b: False  # a system without renameat2(RENAME_EXCHANGE)
out, tag, names = Path(sys.argv[1]), sys.argv[2], sys.argv[3].split(",")
jobs = {n: (lambda p, n=n: p.write_text(f"{tag} {n}")) for n in names}
_atomic.publish_files(out, jobs, {"a.txt", "b.txt", "c.txt"})
"""
OLD = {"a.txt": "old a.txt", "b.txt": "old b.txt", "c.txt": "old c.txt"}
NEW = {"a.txt": "new a.txt", "b.txt": "new b.txt"}  # c.txt is not written again: removed


def _publish_proc(out, tag, names, *, kill=None, cwd=None, no_exchange=False):
    import subprocess

    env = dict(os.environ)
    env.pop("RGBNWARP_TEST_KILL_AT", None)
    if kill:
        env["RGBNWARP_TEST_KILL_AT"] = kill
    if no_exchange:
        env["NO_EXCHANGE"] = "1"
    return subprocess.run([sys.executable, "-c", _PUBLISH, str(out), tag, ",".join(names)],
                          cwd=cwd or out.parent, env=env, capture_output=True, text=True,
                          timeout=120)


def _state(out):
    if not out.exists():
        return "absent"
    files = {p.name: p.read_text() for p in out.iterdir() if p.is_file() and ".rgbnwarp" not in p.name}
    return "old" if files == OLD else "new" if files == NEW else f"mixed {sorted(files.items())}"


def _leftovers(out):
    return sorted(p.name for folder in (out.parent, out) if folder.is_dir()
                  for p in folder.iterdir() if ".rgbnwarp" in p.name)


def _old_folder(tmp_path):
    out = tmp_path / "parent" / "out"
    out.mkdir(parents=True)
    for name, text in OLD.items():
        (out / name).write_text(text)
    (out / "again").mkdir()  # somebody else's sub-folder: it stays in the folder
    (out / "again" / "x.txt").write_text("keep me")
    return out


# (mode, kill point, state right after the kill, state after recovery)
_KILLS = [
    ("exchange", "staged", "old", "old"), ("exchange", "exchanged", "new", "new"),
    ("exchange", "carried", "new", "new"),
    ("two renames", "staged", "old", "old"), ("two renames", "renamed-new", "old", "old"),
    ("two renames", "renamed-old", "absent", "new"), ("two renames", "carried", "new", "new"),
    ("in place", "staged", "old", "old"), ("in place", "ready", "old", "new"),
    ("in place", "moved-first", None, "new"),
]


@pytest.mark.subprocess
@pytest.mark.parametrize("mode,point,after_kill,after_recovery", _KILLS)
def test_a_publish_killed_at_any_step_leaves_old_or_new_and_the_next_run_recovers(
        tmp_path, mode, point, after_kill, after_recovery):
    from rgbnwarp._shared.atomic import output_lock, recover

    out = _old_folder(tmp_path)
    cwd = out if mode == "in place" else None  # the current folder is published in place
    proc = _publish_proc(out, "new", ["a.txt", "b.txt"], kill=point, cwd=cwd,
                         no_exchange=mode == "two renames")
    assert proc.returncode == -9, proc.stderr  # it did die there
    state = _state(out)
    if after_kill is None:  # in place, between two moves: mixed until the next run completes it
        assert state.startswith("mixed") or state in ("old", "new")
    else:
        assert state == after_kill
    assert _leftovers(out)  # what the kill left behind...
    with output_lock(out):
        recover(out)  # ...is completed or rolled back by the next run
    assert _state(out) == after_recovery
    assert not _leftovers(out)
    assert (out / "again" / "x.txt").read_text() == "keep me"
    # and the next run publishes as usual
    OLD_NEXT = {"a.txt": "next a.txt", "b.txt": "next b.txt", "c.txt": "next c.txt"}
    proc = _publish_proc(out, "next", ["a.txt", "b.txt", "c.txt"], cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert {p.name: p.read_text() for p in out.iterdir() if p.is_file()} == OLD_NEXT
    assert not _leftovers(out) and (out / "again" / "x.txt").read_text() == "keep me"


def test_publishing_replaces_the_folder_in_one_step_and_keeps_its_sub_folders(tmp_path):
    from rgbnwarp._shared.atomic import publish_files

    out = _old_folder(tmp_path)
    os.chmod(out, 0o750)
    written = publish_files(out, {n: (lambda p, n=n: p.write_text(f"new {n}")) for n in NEW},
                            set(OLD))
    assert _state(out) == "new" and set(written) == set(NEW)
    assert (out / "again" / "x.txt").read_text() == "keep me"
    assert (out.stat().st_mode & 0o777) == 0o750  # the folder keeps its permissions
    assert not _leftovers(out)


def test_an_earlier_versions_leftovers_are_cleaned_up(tmp_path):
    """What the old publish left when killed: the old outputs hidden in .rgbnwarp.*.old, the
    folder half-filled (result.png without report.json), a .part staging folder."""
    from rgbnwarp._shared.atomic import output_lock, recover

    out = tmp_path / "o"
    (out / ".rgbnwarp.k3j2.old").mkdir(parents=True)
    (out / ".rgbnwarp.k3j2.part").mkdir()
    (out / ".rgbnwarp.k3j2.part" / "seam.png").write_bytes(b"half")
    for name in ("result.png", "report.json"):
        (out / ".rgbnwarp.k3j2.old" / name).write_text(f"old {name}")
    (out / "result.png").write_text("new result.png")  # moved in before the kill
    with output_lock(out):
        recover(out)
    assert {p.name: p.read_text() for p in out.iterdir()} == {
        "result.png": "old result.png", "report.json": "old report.json"}


# -- the output lock ------------------------------------------------------------------------


_HOLD = r"""
import sys, time
from rgbnwarp._shared.atomic import output_lock
with output_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def _holder(out, seconds):
    import subprocess

    proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(out), str(seconds)],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


@pytest.mark.subprocess
def test_a_second_writer_is_refused_naming_the_first_and_a_dead_owner_never_blocks(tmp_path):
    import signal

    from rgbnwarp._shared.atomic import publish_files
    from rgbnwarp.errors import InputError

    out = tmp_path / "o"
    holder = _holder(out, 60)
    try:
        with pytest.raises(InputError, match=rf"out={out}: another rgbnwarp run \(pid "
                                             rf"{holder.pid} on .*, started .*\) is writing this "
                                             r"folder; wait for it to finish, or choose another"):
            publish_files(out, {"a.txt": lambda p: p.write_text("x")}, {"a.txt"})
        assert not out.exists()
    finally:
        holder.send_signal(signal.SIGKILL)  # dies holding the lock: its lock file stays...
        holder.wait()
        holder.stdout.close()
    assert any(p.name.endswith(".rgbnwarp.lock") for p in out.parent.iterdir())
    publish_files(out, {"a.txt": lambda p: p.write_text("x")}, {"a.txt"})  # ...and is taken over
    assert (out / "a.txt").read_text() == "x"
    assert not _leftovers(out)


def test_a_stale_pid_lock_is_taken_over_where_flock_is_missing(tmp_path, monkeypatch):
    import fcntl

    from rgbnwarp._shared import atomic as _atomic

    def no_flock(fd, op):
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "o"
    lock = _atomic._lock_path(_atomic._target(out))
    _atomic.publish_files(out, {"a.txt": lambda p: p.write_text("w")}, {"a.txt"})  # no lock yet
    assert (out / "a.txt").read_text() == "w" and not lock.exists()
    import socket

    lock.write_text(f"999999999 {socket.gethostname()} 2026-01-01T00:00:00\n")  # no such pid
    _atomic.publish_files(out, {"a.txt": lambda p: p.write_text("x")}, {"a.txt"})
    assert (out / "a.txt").read_text() == "x" and not lock.exists()
    lock.write_text(f"{os.getppid()} {socket.gethostname()} 2026-01-01T00:00:00\n")  # alive
    with pytest.raises(InputError, match=rf"another rgbnwarp run \(pid {os.getppid()}\)"):
        _atomic.publish_files(out, {"a.txt": lambda p: p.write_text("y")}, {"a.txt"})
    assert (out / "a.txt").read_text() == "x"


# -- every command that writes a folder publishes it all or nothing --------------------------


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo scene as files (albedo, normals, shaded, mask, sketch), a capture folder of
    12 rendered photos (DiLiGenT layout), and a batch manifest of two frames."""
    import capture_scenes as CS

    root = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene(SHAPE)
    B.write_image(root / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_image(root / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(root / "normals.png", rgbn.normals)
    B.write_mask(root / "mask.png", rgbn.mask)
    S.save(demo_sketch(SHAPE), root / "sketch.json")
    lights = CS.lights_ring(12, elevations=(40.0, 60.0, 80.0))
    _, n, albedo = CS.bumps((40, 48))
    CS.write_diligent(root / "photos", CS.render(n, albedo, lights), lights)
    (root / "m.csv").write_text("name,albedo,normals,shaded,mask,sketch\n" + "".join(
        f"f{i},albedo.png,normals.png,shaded.png,mask.png,sketch.json\n" for i in range(2)))
    return root


def _command(kind, root, out):
    """The command line of ``kind`` writing into ``out``, and the folder that checks it."""
    warp = ["--albedo", root / "albedo.png", "--normals", root / "normals.png", "--shaded",
            root / "shaded.png", "--mask", root / "mask.png", "--sketch", root / "sketch.json"]
    args = {"warp": ["warp", *warp, "--out", out],
            "capture": ["capture", root / "photos", "--out", out],
            "normals": ["normals", "--shaded", root / "shaded.png", "--mask", root / "mask.png",
                        "--sketch", root / "sketch.json", "--out", out],
            "demo": ["demo", "--out", out],
            "batch": ["batch", root / "m.csv", "--out", out, "--workers", "1", "--no-progress"]}
    folder = out / "f0" if kind == "batch" else out
    return [str(a) for a in args[kind]], folder


def _run(args, kill=None, cwd=None):
    import subprocess

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    env.pop("RGBNWARP_TEST_KILL_AT", None)
    if kill:
        env["RGBNWARP_TEST_KILL_AT"] = kill
        # a batch's killed worker is not replaced to run the frame again (each retry would be
        # killed the same way, and a worker takes long to start on a busy machine)
        env["DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES"] = "0"
    return subprocess.run([sys.executable, "-m", "rgbnwarp", *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def _digests(folder):
    import hashlib

    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())
            if p.is_file() and ".rgbnwarp" not in p.name}


@pytest.mark.subprocess
@pytest.mark.parametrize("kind", ["warp", "capture", "normals", "demo", "batch"])
def test_each_command_killed_while_publishing_leaves_the_old_or_the_new_folder(scene, tmp_path,
                                                                              kind):
    out = tmp_path / "out"
    args, folder = _command(kind, scene, out)
    proc = _run(args)
    assert proc.returncode == 0, proc.stderr
    old = _digests(folder)
    (folder / "report.json").write_text('{"marked": "old"}\n')  # tells the old folder apart
    old["report.json"] = _digests(folder)["report.json"]
    (folder / "again").mkdir()
    (folder / "again" / "keep.txt").write_text("mine")
    for point, want in (("staged", "old"), ("exchanged", "new")):
        proc = _run(args, kill=point)
        if kind == "batch":  # the frame's worker is killed (and the frame retried): see below
            assert proc.returncode in (0, 2, -9), proc.stderr
        else:
            assert proc.returncode == -9, proc.stderr
        now = _digests(folder)
        is_old = now == old
        is_new = set(now) == set(old) and now["report.json"] != old["report.json"] \
            and json.loads((folder / "report.json").read_text()) != {"marked": "old"}
        if kind == "batch":
            assert is_old or is_new, now
        else:
            assert (is_old, is_new) == (want == "old", want == "new"), (point, now)
        # a sub-folder moves with the folder; killed between the swap and its move it waits
        # in the hidden earlier folder, where the next run finds it
        kept = [folder / "again" / "keep.txt"] + list(folder.parent.glob(".*.rgbnwarp-*/again/keep.txt"))
        assert [k.read_text() for k in kept if k.exists()] == ["mine"]
    proc = _run(args)  # the next run recovers, publishes, and leaves nothing hidden behind
    assert proc.returncode == 0, proc.stderr
    assert set(_digests(folder)) == set(old) and (folder / "again" / "keep.txt").exists()
    assert not [p.name for d in (out.parent, out, folder) for p in d.iterdir()
                if ".rgbnwarp" in p.name]


# -- TIFF headers of every integer type, BigTIFF -------------------------------------------


_TIFF_CODES = {1: "B", 3: "H", 4: "I", 5: "Q", 16: "Q"}  # 5 (RATIONAL): 8 bytes


def tiff_bytes(pixels, *, big=False, order="<", types=None, declare=None):
    """An uncompressed TIFF of uint8 ``pixels`` (H, W, C) in one strip; ``types`` maps a tag to
    the TIFF integer type of its field (3 SHORT, 4 LONG, 16 LONG8), ``declare`` overrides values."""
    types = types or {}
    h, w, c = pixels.shape
    data = np.ascontiguousarray(pixels, np.uint8).tobytes()
    fields = {256: [w], 257: [h], 258: [8] * c, 259: [1], 262: [2 if c >= 3 else 1], 273: [0],
              277: [c], 278: [h], 279: [len(data)]}
    for tag, value in (declare or {}).items():
        fields[tag] = [value]
    tags = sorted(fields)
    entry, inline, word = (20, 8, "Q") if big else (12, 4, "I")
    head = (b"II" if order == "<" else b"MM") + (struct.pack(order + "HHHQ", 43, 8, 0, 16) if big
                                              else struct.pack(order + "HI", 42, 8))
    extra_at = len(head) + (8 if big else 2) + len(tags) * entry + (8 if big else 4)

    def typ(tag):
        return types.get(tag, 16 if big and tag in (273, 279) else 4 if tag in (256, 257, 273, 278, 279)
                         else 3)

    def layout(strip_at):
        entries, extra = b"", b""
        for tag in tags:
            vals = [strip_at] if tag == 273 else fields[tag]
            raw = struct.pack(order + _TIFF_CODES[typ(tag)] * len(vals), *vals)
            if len(raw) <= inline:
                value = raw.ljust(inline, b"\0")
            else:
                value = struct.pack(order + word, extra_at + len(extra))
                extra += raw
            entries += struct.pack(order + "HH" + word, tag, typ(tag), len(vals)) + value
        return entries, extra

    _, extra = layout(0)
    entries, extra = layout(extra_at + len(extra))
    ifd = struct.pack(order + ("Q" if big else "H"), len(tags)) + entries + b"\0" * (8 if big else 4)
    return head + ifd + extra + data


@pytest.mark.parametrize("variant", [
    {}, {"order": ">"}, {"big": True}, {"big": True, "order": ">"},
    {"types": {256: 16, 257: 16}}, {"types": {256: 3, 257: 4}}, {"types": {256: 1, 257: 3}},
    {"types": {278: 3, 279: 16}}])
def test_tiff_headers_of_every_integer_type_read_the_right_size(tmp_path, variant):
    px = _picture((30, 40, 3))
    path = tmp_path / "t.tif"
    path.write_bytes(tiff_bytes(px, **variant))
    assert B.header_size(path) == (30, 40)
    raw, kind, _ = B.read_raw(path, None)
    assert kind == "uint8" and np.array_equal(raw, px)


@pytest.mark.parametrize("variant,size", [
    ({"types": {256: 16, 257: 16}}, (30000, 30000)),  # LONG8 in a classic TIFF (issue 26)
    ({"types": {256: 3, 257: 4}}, (65000, 30000)),  # a SHORT width with a LONG height
    ({"big": True}, (30000, 30000))])
def test_a_tiff_declaring_a_bomb_in_any_field_type_is_refused_before_decoding(tmp_path, monkeypatch,
                                                                             variant, size):
    path = tmp_path / "bomb.tif"
    path.write_bytes(tiff_bytes(_picture((8, 8, 1)), declare={256: size[0], 257: size[1]}, **variant))
    assert path.stat().st_size < 8000
    monkeypatch.setattr(cv2, "imdecode", lambda *a: pytest.fail("decoded"))
    with pytest.raises(ImageFileError, match=rf"bomb\.tif: image is {size[0]}x{size[1]} = "
                                             r"[\d,]+ pixels, over the limit"):
        B.read_image(path)


def test_damaged_tiff_structures_are_refused(tmp_path):
    px = _picture((30, 40, 3))
    good = tiff_bytes(px)
    path = tmp_path / "t.tif"
    path.write_bytes(good[:-100])  # the strip's end is cut off
    with pytest.raises(ImageFileError, match=r"t\.tif: cannot decode as TIFF: the file has "
                                             r"TIFF strip 0 \(bytes [\d,]+ to [\d,]+\) past the end"):
        B.read_image(path)
    path.write_bytes(tiff_bytes(px, declare={279: 100}))  # a strip shorter than its rows
    with pytest.raises(ImageFileError, match=r"has uncompressed TIFF strip 0 of 100 bytes where "
                                             r"its size needs 3,600"):
        B.read_image(path)
    path.write_bytes(tiff_bytes(px, declare={258: 8})[:8] + b"\xff\xff" + b"\0" * 40)
    with pytest.raises(ImageFileError, match=r"t\.tif: cannot read the image size"):
        B.read_image(path)
    path.write_bytes(tiff_bytes(px, types={256: 5}))  # a RATIONAL width
    with pytest.raises(ImageFileError, match=r"TIFF field ImageWidth stored as type 5, not an "
                                             r"integer"):
        B.read_image(path)


# -- short and damaged files, any format, any input -------------------------------------------


SHORT = {"png20.png": b"\x89PNG\r\n\x1a\n\x00\x00\x00\x0dIHDR\x00\x00\x00\x40\x00\x00",
         "png8.png": b"\x89PNG\r\n\x1a\n", "tif5.tif": b"II*\x00\x08", "jpg3.jpg": b"\xff\xd8\xff",
         "exr6.exr": b"v/1\x01\x02\x00", "empty.png": b"",
         "noidat.png": b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR"
         + struct.pack(">IIBBBBB", 4, 4, 8, 2, 0, 0, 0)
         + struct.pack(">I", zlib.crc32(b"IHDR" + struct.pack(">IIBBBBB", 4, 4, 8, 2, 0, 0, 0)))
         + struct.pack(">I", 0) + b"IEND" + struct.pack(">I", zlib.crc32(b"IEND"))}


@pytest.mark.parametrize("name", sorted(SHORT))
def test_short_files_are_one_error_naming_the_file(tmp_path, name, capfd):
    path = tmp_path / name
    path.write_bytes(SHORT[name])
    assert B.header_size(path) == ((4, 4) if name == "noidat.png" else None)
    for reader in (B.read_image, B.read_mask, B.read_normals):
        with pytest.raises(ImageFileError, match=rf"{name.replace('.', r'[.]')}: (cannot read the "
                                                 r"image size|cannot decode|is empty)"):
            reader(path)
    assert capfd.readouterr().err == ""


def _fifo(tmp_path, name="pipe.png"):
    path = tmp_path / name
    os.mkfifo(path)
    return path


def _never_blocks(fn, *args):
    """Run ``fn(*args)`` in a thread; fail (instead of hanging the suite) if it blocks. Not a
    timing: the calls take microseconds; a FIFO that blocks them blocks them forever."""
    box = {}

    def call():
        try:
            box["value"] = fn(*args)
        except Exception as exc:  # noqa: BLE001 - handed back to the test
            box["error"] = exc
    thread = threading.Thread(target=call, daemon=True)
    thread.start()
    thread.join(120)
    assert not thread.is_alive(), f"{fn.__name__} blocked on a FIFO"
    if "error" in box:
        raise box["error"]
    return box.get("value")


def test_a_fifo_is_refused_before_anything_is_read(tmp_path):
    from rgbnwarp._shared.jsonsafe import read_text

    fifo = _fifo(tmp_path)
    assert _never_blocks(B.header_size, fifo) is None
    for fn in (B.read_image, B.image_header):
        with pytest.raises(ImageFileError, match=r"pipe\.png: is not a regular file \(a device, "
                                                 r"FIFO or socket\)"):
            _never_blocks(fn, fifo)
    with pytest.raises(InputError, match=r"pipe\.txt: is not a regular file; give the light file"):
        _never_blocks(read_text, _fifo(tmp_path, "pipe.txt"), "light file")


def test_a_file_far_larger_than_its_picture_is_not_read_whole(tmp_path):
    path = tmp_path / "fat.png"
    _write(path, _picture((4, 4, 3)))
    with open(path, "ab") as fh:
        fh.truncate(400 << 20)  # sparse: 400 MB of nothing after the picture
    with pytest.raises(ImageFileError, match=r"fat\.png: is 400 MB, far more than any PNG "
                                             r"encoding of the 4x4 picture its header declares"):
        B.read_image(path)


def test_sizes_are_compared_from_the_headers_before_any_file_is_decoded(tmp_path, monkeypatch):
    rgbn, _ = render_scene(SHAPE)
    B.write_image(tmp_path / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_normals(tmp_path / "normals.png", rgbn.normals)
    _write(tmp_path / "big.png", np.zeros((6000, 5000, 3), np.uint8))
    monkeypatch.setattr(cv2, "imdecode", lambda *a: pytest.fail("a file was decoded"))
    with pytest.raises(InputError, match=r"albedo '.*big\.png' has shape 6000x5000 but shaded "
                                         r"'.*shaded\.png' has 64x64 \(rows x columns, from the "
                                         r"files' headers\)"):
        B.load_rgbn(tmp_path / "big.png", tmp_path / "normals.png", tmp_path / "shaded.png")
    with pytest.raises(InputError, match=r"mask '.*big\.png' is 5000x6000 but shaded "
                                         r"'.*shaded\.png' is 64x64"):
        B.load_rgbn(None, None, tmp_path / "shaded.png", tmp_path / "big.png")


# -- writing: full disks, long names, no encoder chatter ----------------------------------------


def _full_disk(monkeypatch, folder):
    """Every file opened for writing under ``folder`` fails as a full disk does."""
    import builtins
    import errno

    real = builtins.open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.fh, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    def fake(file, mode="r", *args, **kwargs):
        fh = real(file, mode, *args, **kwargs)
        if "w" in mode and str(file).startswith(str(folder)):
            return Full(fh)
        return fh
    monkeypatch.setattr(builtins, "open", fake)


def test_a_full_disk_is_one_error_and_leaves_nothing(tmp_path, monkeypatch, capfd):
    from rgbnwarp._shared.atomic import atomic_write_text, publish_files

    out = tmp_path / "disk"
    out.mkdir()
    (out / "keep.json").write_text("old")
    _full_disk(monkeypatch, out)
    with pytest.raises(InputError, match=r"keep\.json: cannot write \(No space left on device\); "
                                         r"nothing was written there"):
        atomic_write_text(out / "keep.json", "new")
    with pytest.raises(InputError, match=r"a\.png: cannot write \(No space left on device\)"):
        B.write_image(out / "a.png", np.zeros((8, 8, 3), np.float32))
    with pytest.raises(InputError, match=r"folder/a\.npy: cannot write \(No space left"):
        publish_files(out / "folder", {"a.npy": lambda p: B.write_image(p, np.zeros((4, 4, 3)))},
                      {"a.npy"})
    assert sorted(p.name for p in out.iterdir()) == ["keep.json"]
    assert (out / "keep.json").read_text() == "old"
    assert capfd.readouterr().err == ""  # no "libpng error: Write Error"


def test_sketch_from_svg_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capsys):
    (tmp_path / "d.svg").write_text(SVG)
    _full_disk(monkeypatch, tmp_path / "o")
    (tmp_path / "o").mkdir()
    assert main(["sketch", "from-svg", str(tmp_path / "d.svg"), "-o", str(tmp_path / "o" / "k.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "k.json: cannot write (No space left on device)" in err
    assert not list((tmp_path / "o").iterdir())


SVG = ('<svg xmlns="http://www.w3.org/2000/svg" width="80" height="60">'
       '<path id="roi" d="M 20 15 L 60 15 L 60 45 L 20 45 Z"/>'
       '<path id="target" d="M 60 20 L 70 30 L 60 40"/></svg>')


def test_names_over_the_file_systems_limit_are_refused_before_the_work(tmp_path, capsys):
    from rgbnwarp._shared.atomic import atomic_write_text, publish_files

    long = "n" * 300
    with pytest.raises(InputError, match=r"a name in it is 305 bytes long, over the file system's "
                                         r"limit of 255 bytes; choose a shorter name"):
        atomic_write_text(tmp_path / f"{long}.json", "x")
    with pytest.raises(InputError, match=r"out=.*: a name in it is 300 bytes"):
        publish_files(tmp_path / long, {"a.txt": lambda p: p.write_text("x")}, {"a.txt"})
    near = "m" * 250 + ".json"  # fits, though its temporary name would not at full length
    atomic_write_text(tmp_path / near, "x")
    assert (tmp_path / near).read_text() == "x"
    (tmp_path / "d.svg").write_text(SVG)
    assert main(["sketch", "from-svg", str(tmp_path / "d.svg"), "-o", str(tmp_path / f"{long}.json")]) == 2
    assert "-o " in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["d.svg", near])


# -- data loss: normals' folder, from-svg's output ------------------------------------------------


@pytest.fixture
def photo(tmp_path):
    rgbn, _ = render_scene(SHAPE)
    B.write_image(tmp_path / "photo.png", rgbn.shaded, rgbn.encoding)
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    S.save(demo_sketch(SHAPE), tmp_path / "sketch.json")
    return tmp_path


def _tree(folder):
    import hashlib

    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _normals_args(folder, out):
    return ["normals", "--shaded", str(folder / "photo.png"), "--mask", str(folder / "mask.png"),
            "--sketch", str(folder / "sketch.json"), "--out", str(out)]


def _one_line(capsys, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("rgbnwarp: error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_normals_never_writes_into_the_photos_folder_or_a_capture_folder(photo, capsys):
    before = _tree(photo)
    assert main(_normals_args(photo, photo)) == 2  # the photo's own folder: mask.png is an input
    _one_line(capsys, "--out", "which this command did not write")
    capture = photo / "cap"
    capture.mkdir()
    for name in ("albedo.png", "normals.png", "shaded.png", "mask.png", "report.json", "lights.json",
                 "preview.png"):
        (capture / name).write_bytes(b"from capture " + name.encode())
    before = _tree(photo)
    assert main(_normals_args(photo, capture)) == 2
    _one_line(capsys, "lights.json (a file), preview.png (a file)", "did not write")
    assert _tree(photo) == before
    (photo / "only_mask").mkdir()
    os.link(photo / "mask.png", photo / "only_mask" / "mask.png")  # the input itself, hard-linked
    assert main(_normals_args(photo, photo / "only_mask")) == 2
    _one_line(capsys, "its mask.png is an input of this command")
    assert _tree(photo) == {**before, "only_mask/mask.png": before["mask.png"]}


@pytest.mark.slow
def test_normals_replaces_its_own_folder_whole(photo, capsys):
    out = photo / "est"
    assert main([*_normals_args(photo, out), "--float"]) == 0
    assert {p.name for p in out.iterdir()} >= {"albedo.npy", "normals.npy"}
    assert main(_normals_args(photo, out)) == 0  # again, without --float: the .npy files go
    capsys.readouterr()
    from rgbnwarp.normals.io import OUTPUT_FILES

    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)


@pytest.mark.parametrize("existing", ["picture", "notes", "folder", "other-json"])
def test_from_svg_never_replaces_a_file_that_is_not_a_sketch(tmp_path, capsys, existing):
    (tmp_path / "d.svg").write_text(SVG)
    target = tmp_path / ("pic.png" if existing == "picture" else "k.json")
    if existing == "picture":
        _write(target, _picture((8, 8, 3)))
    elif existing == "notes":
        target.write_text("remember: the ball needs a bigger bulge\n")
    elif existing == "folder":
        target.mkdir()
    else:
        target.write_text(json.dumps({"format": "rgbnwarp.lights", "lights": []}))
    before = _tree(tmp_path)
    assert main(["sketch", "from-svg", str(tmp_path / "d.svg"), "-o", str(target)]) == 2
    _one_line(capsys, f"-o {target}", "would replace it")
    assert _tree(tmp_path) == before
    # an earlier sketch is replaced as before
    S.save(demo_sketch(SHAPE), tmp_path / "old.json")
    assert main(["sketch", "from-svg", str(tmp_path / "d.svg"), "-o", str(tmp_path / "old.json")]) == 0
    assert len(S.load(tmp_path / "old.json").steps) == 1


# -- capture: every pixel saturated; its readers of light files and manifests -----------------


def test_capture_with_every_photo_saturated_is_an_error_naming_photos_and_fix():
    from rgbnwarp.capture import photometric_stereo

    lights = np.array([[0.3, 0.2, 0.93], [-0.4, 0.1, 0.91], [0.1, -0.5, 0.86], [0.5, 0.5, 0.7]])
    photos = [np.full((20, 24, 3), 255, np.uint8) for _ in lights]
    photos[2][:, :, 1] = 254  # one channel below the top code is still a saturated pixel
    with pytest.raises(InputError, match=r"no pixel could be solved: every one of the 480 mask "
                                         r"pixels has fewer than 3 usable observations of the 4 "
                                         r"photos; 4 of the photos are saturated \(the top code\) "
                                         r"at nearly every pixel, the most: images\[0\] \(100%\).*"
                                         r"retake them with a shorter exposure"):
        photometric_stereo(photos, lights)


@pytest.fixture
def photos_dir(tmp_path):
    import capture_scenes as CS

    lights = CS.lights_ring(6, elevations=(45.0, 70.0))
    _, n, albedo = CS.bumps((20, 24))
    CS.write_diligent(tmp_path / "photos", CS.render(n, albedo, lights), lights)
    return tmp_path / "photos", lights


@pytest.mark.parametrize("what", ["deep", "huge", "bool", "fifo", "not-utf8"])
def test_light_files_and_manifests_say_what_is_wrong_in_one_line(photos_dir, what):
    from rgbnwarp.capture.inputs import read_light_rows, read_manifest

    folder, lights = photos_dir
    rows = lights.tolist()
    entries = [{"file": f"{k + 1:03d}.png", "direction": d} for k, d in enumerate(rows)]
    texts = {"deep": "[" * 100_000 + "]" * 100_000,
             "huge": json.dumps(rows).replace(repr(rows[0][2]), "9" * 5000, 1),
             "bool": json.dumps([[True, 0, 1]] + rows[1:])}
    words = {"deep": "nested too deeply", "huge": r"row 1: \(.*, inf\) is not finite",
             "bool": r"row 1: \[True, 0, 1\] is not a light direction", "fifo": "is not a regular file",
             "not-utf8": r"line 1 is not UTF-8 text \(byte 0xff\)"}
    path = folder / "l.json"
    if what == "fifo":
        os.mkfifo(path)
    elif what == "not-utf8":
        path.write_bytes(b"\xff\xfe[1, 2, 3]")
    else:
        path.write_text(texts[what])
    with pytest.raises(InputError, match=rf"l\.json.*{words[what]}"):
        _never_blocks(read_light_rows, path)
    if what in ("deep", "huge"):
        manifest = folder / "m.json"
        text = texts[what] if what == "deep" else json.dumps({"photos": entries}).replace(
            repr(rows[0][2]), "9" * 5000, 1)
        manifest.write_text(text)
        with pytest.raises(InputError, match=rf"m\.json.*{'nested too deeply' if what == 'deep' else 'not finite'}"):
            read_manifest(manifest)


def test_a_filenames_txt_that_is_not_utf8_is_one_error(photos_dir, tmp_path, capsys):
    folder, _ = photos_dir
    (folder / "filenames.txt").write_bytes(b"001.png\n002.png\n\xe9t\xe9.png\n")
    assert main(["capture", str(folder), "--out", str(tmp_path / "o")]) == 2
    _one_line(capsys, "filenames.txt: line 3 is not UTF-8 text (byte 0xe9); save the photo list as UTF-8")
    assert not (tmp_path / "o").exists()


# -- batch: one run per folder; --resume checks what it keeps ------------------------------------


def test_a_second_batch_into_the_same_folder_is_refused_at_once(scene, tmp_path):
    from rgbnwarp.apps.batch import run_batch

    out = tmp_path / "out"
    holder = _holder(out, 60)  # what a first batch holds while it runs
    try:
        with pytest.raises(InputError, match=rf"out={out}: another rgbnwarp run \(pid {holder.pid} "
                                             r"on .*\) is writing this folder"):
            run_batch(scene / "m.csv", out, workers=1, progress=False)
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()


def test_resume_keeps_only_frames_whose_pictures_are_whole(tmp_path):
    from rgbnwarp.apps.batch import frame_is_complete

    frame = tmp_path / "f0"
    frame.mkdir()
    report = {"mode": "color", "image": {"width": 16, "height": 12}}
    (frame / "report.json").write_text(json.dumps(report))
    for name in ("result.png", "color_warp.png", "seam.png", "uncovered.png"):
        _write(frame / name, _picture((12, 16, 3)))
    assert frame_is_complete(frame)
    good = (frame / "result.png").read_bytes()
    for bad in (os.urandom(len(good)), good[: len(good) // 2], b"\x89PNG\r\n\x1a\n" + os.urandom(200),
                good[:-20] + bytes(20)):
        (frame / "result.png").write_bytes(bad)
        assert not frame_is_complete(frame)
    _write(frame / "result.png", _picture((12, 15, 3)))  # a whole PNG of another size
    assert not frame_is_complete(frame)
    (frame / "result.png").write_bytes(good)
    (frame / "report.json").write_text("[" * 100_000)
    assert not frame_is_complete(frame)


# -- memory: normals refuses a run that will not fit, before decoding the photo ---------------


def test_normals_memory_is_checked_from_the_mask_before_the_photo_is_decoded(tmp_path, monkeypatch,
                                                                          capsys):
    from rgbnwarp.normals import check_normals_memory

    mask = np.zeros((5000, 5200), bool)
    mask[100:-100, 100:-100] = True
    need = check_normals_memory((5000, 5200), mask, available=1 << 50)
    assert 7e9 < need < 9e9  # about 300 bytes per pixel of the object's box
    with pytest.raises(InputError, match=r"m: the object's box is 5000x4800 pixels in a 5200x5000 "
                                         r"photo; estimating its normals needs about [\d.]+ GB but "
                                         r"2\.1 GB are available: scale the photo and the mask down "
                                         r"to about \d+%"):
        check_normals_memory((5000, 5200), mask, label="m", available=2_147_483_648)
    B.write_mask(tmp_path / "m.png", mask)
    _write(tmp_path / "p.png", np.full((5000, 5200, 3), 128, np.uint8))
    # (patched where the normals' check and the command bind them)
    monkeypatch.setattr("rgbnwarp.normals.io.available_memory", lambda: 2 << 30)
    real = B.read_colour
    for where in ("rgbnwarp.io.files", "rgbnwarp.io.rgbn", "rgbnwarp.apps.cli_commands"):
        monkeypatch.setattr(f"{where}.read_colour", lambda *a, **k: pytest.fail("the photo was decoded"))
    assert main(["normals", "--shaded", str(tmp_path / "p.png"), "--mask", str(tmp_path / "m.png"),
                 "--out", str(tmp_path / "o")]) == 2
    _one_line(capsys, "--mask", "m.png: the object's box is 5000x4800", "GB are available")
    assert not (tmp_path / "o").exists()
    del real


# -- messages: the file is named; no decoder prints its own lines --------------------------------


def test_a_tiny_file_declaring_a_huge_picture_is_named_in_the_cli_error(tmp_path, capsys):
    rgbn, _ = render_scene(SHAPE)
    B.write_image(tmp_path / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(tmp_path / "normals.png", rgbn.normals)
    S.save(demo_sketch(SHAPE), tmp_path / "sketch.json")
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    (tmp_path / "tiny.png").write_bytes(
        b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
        + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))
    assert (tmp_path / "tiny.png").stat().st_size < 100
    assert main(["warp", "--albedo", str(tmp_path / "albedo.png"), "--normals",
                 str(tmp_path / "normals.png"), "--shaded", str(tmp_path / "tiny.png"), "--sketch",
                 str(tmp_path / "sketch.json"), "--out", str(tmp_path / "o")]) == 2
    _one_line(capsys, "tiny.png: image is 100000x100000", "over the limit",
              "the environment variable RGBNWARP_MAX_PIXELS")


# -- the compressed-data walks against their twins (tests/naive.py) ---------------------------


def _jpegs():
    """JPEGs of the encoders at hand: OpenCV and Pillow, grey and colour, every subsampling,
    optimised tables, restart intervals, sizes that are not multiples of a block."""
    import io

    from PIL import Image

    out = []
    for h, w in ((1, 1), (9, 7), (40, 56), (37, 61)):
        y, x = np.mgrid[:h, :w]
        img = (128 + 60 * np.sin(x / 5.0)[..., None] * np.cos(y / 3.0)[..., None]
               + RNG.normal(0, 25, (h, w, 3))).clip(0, 255).astype(np.uint8)
        for grey in (False, True):
            a = img[:, :, 0] if grey else img
            for params in ([], [cv2.IMWRITE_JPEG_QUALITY, 100], [cv2.IMWRITE_JPEG_OPTIMIZE, 1],
                           [cv2.IMWRITE_JPEG_RST_INTERVAL, 2]):
                out.append(cv2.imencode(".jpg", a, params)[1].tobytes())
            for sub in ((0, 1, 2, "4:2:2") if not grey else (0,)):
                buf = io.BytesIO()
                Image.fromarray(a).save(buf, "JPEG", quality=80, subsampling=sub, optimize=True)
                out.append(buf.getvalue())
    return out


def _both_jpeg_walks(data):
    from rgbnwarp.io import _codec, _formats as F
    import naive

    a, frame, scans = F._jpeg_segments(data)
    results = []
    for body, tables, restart, start, stop in scans:
        n_mcus, dc, ac = F._jpeg_scan_layout(frame, body, tables)
        fast, _ = _codec.check_jpeg_scan(a, start, stop, n_mcus, np.array(dc, np.int32),
                                         np.array(ac, np.int32), *F._huffman_arrays(tables), restart)
        slow = naive.jpeg_scan_status(a, start, stop, n_mcus, list(zip(dc, [x - 4 for x in ac])),
                                      tables, restart)
        results.append((int(fast), slow))
    return results


def test_the_jpeg_walk_agrees_with_its_twin_on_whole_and_damaged_scans():
    from rgbnwarp.io._formats import FormatError

    damaged = agree = 0
    for data in _jpegs():
        assert all(r == (0, 0) for r in _both_jpeg_walks(data))  # whole files are whole
        for _ in range(6):
            bad = bytearray(data)
            sos = bad.index(b"\xff\xda")
            k = int(RNG.integers(sos + 14, len(bad) - 2)) if len(bad) > sos + 20 else len(bad) - 3
            bad[k] ^= 1 << int(RNG.integers(8))
            try:
                pairs = _both_jpeg_walks(bytes(bad))
            except FormatError:
                continue  # the markers broke: refused before any walk
            damaged += any(f != 0 for f, _ in pairs)
            agree += all((f != 0) == (s != 0) for f, s in pairs)
            assert all((f != 0) == (s != 0) for f, s in pairs), pairs
    assert damaged > 20 and agree > 20


def _tiff_strips(compression, shape, dtype=np.uint8):
    from rgbnwarp.io import _formats as F

    img = _picture(shape, dtype)
    data = cv2.imencode(".tif", img, [cv2.IMWRITE_TIFF_COMPRESSION, compression])[1].tobytes()
    header = F.read_header(F.Source(data), ".tif")
    f = header.info["fields"]
    rowbytes = shape[1] * (shape[2] if len(shape) == 3 else 1) * np.dtype(dtype).itemsize
    rps = int(f[278][0]) if 278 in f else shape[0]
    strips = []
    for k, (off, cnt) in enumerate(zip(f[273].tolist(), f[279].tolist())):
        rows = min(rps, shape[0] - k * rps)
        strips.append((data, off, cnt, rows * rowbytes))
    return strips


@pytest.mark.parametrize("compression", [5, 32773])
def test_the_lzw_and_packbits_walks_agree_with_their_twins(compression):
    from rgbnwarp.io import _codec
    import naive

    twin = naive.lzw_decode if compression == 5 else naive.packbits_decode
    fast_walk = _codec.check_lzw if compression == 5 else _codec.check_packbits
    seen_bad = 0
    for shape, dtype in (((1, 1), np.uint8), ((33, 47, 3), np.uint8), ((20, 30, 3), np.uint16),
                         ((64, 80), np.uint16)):
        for data, off, cnt, want in _tiff_strips(compression, shape, dtype):
            a = np.frombuffer(data, np.uint8)
            status, _ = fast_walk(a, off, off + cnt, want)
            slow = twin(data[off:off + cnt], want)
            slow = slow[0] if isinstance(slow, tuple) else slow
            assert status == 0 and slow == 0
            for _ in range(10):
                bad = bytearray(data)
                k = off + int(RNG.integers(cnt))
                bad[k] = int(RNG.integers(256))
                cut = int(RNG.integers(1, cnt + 1))
                b = np.frombuffer(bytes(bad), np.uint8)
                fast, _ = fast_walk(b, off, off + cut, want)
                slow = twin(bytes(bad[off:off + cut]), want)
                slow = slow[0] if isinstance(slow, tuple) else slow
                assert (fast == 0) == (slow == 0), (shape, k, cut, fast, slow)
                seen_bad += fast != 0
    assert seen_bad > 10


@pytest.mark.parametrize("compression", [5, 8, 32773])
def test_damaged_compressed_tiff_data_is_refused_though_opencv_decodes_it(tmp_path, compression):
    """OpenCV turns a TIFF with damaged LZW, Deflate or PackBits data into a picture (it only
    logs the codec's complaint); the structure check refuses it, naming the strip."""
    img = np.tile(np.arange(0, 240, 3, dtype=np.uint8)[None, :, None], (60, 1, 3))
    data = cv2.imencode(".tif", img, [cv2.IMWRITE_TIFF_COMPRESSION, compression])[1].tobytes()
    from rgbnwarp.io import _formats as F

    f = F.read_header(F.Source(data), ".tif").info["fields"]
    off, cnt = int(f[273][0]), int(f[279][0])
    bad = bytearray(data)
    bad[off + cnt // 3:off + cnt // 3 + 6] = b"\xff\x00\xff\x00\xff\x00"
    (tmp_path / "bad.tif").write_bytes(bytes(bad))
    assert cv2.imdecode(np.frombuffer(bytes(bad), np.uint8), cv2.IMREAD_UNCHANGED) is not None
    with pytest.raises(ImageFileError, match=r"bad\.tif: cannot decode as TIFF: the file has "
                                             r"(damaged (LZW|Deflate|PackBits) data in TIFF strip 0|"
                                             r"TIFF strip 0 whose \w+ data gives)"):
        B.read_image(tmp_path / "bad.tif")


def test_a_jpeg_damaged_inside_its_image_data_is_refused(tmp_path, capfd):
    full = _write(tmp_path / "full.jpg", _picture((64, 80, 3)))
    data = bytearray(full.read_bytes())
    sos = data.index(b"\xff\xda")
    k = (sos + len(data)) // 2
    data[k:k + 40] = bytes(RNG.integers(0, 255, 40, dtype=np.uint8))  # no 0xFF: markers intact
    (tmp_path / "bad.jpg").write_bytes(bytes(data))
    with pytest.raises(ImageFileError, match=r"bad\.jpg: cannot decode as JPEG: the file has "
                                             r"damaged JPEG image data \((a bad Huffman code|image "
                                             r"data (that ends|left over)).*near byte [\d,]+\)"):
        B.read_image(tmp_path / "bad.jpg")
    assert capfd.readouterr().err == ""


def test_a_files_own_problem_is_said_before_sizes_are_compared(tmp_path):
    """A TIFF of 3000 samples or a .npy of 3000 channels beside inputs of another size: the
    file's own problem comes first (it is what to fix), from the header alone."""
    rgbn, _ = render_scene(SHAPE)
    B.write_image(tmp_path / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(tmp_path / "normals.png", rgbn.normals)
    (tmp_path / "s.tif").write_bytes(tiff_bytes(_picture((24, 32, 1)), declare={277: 3000}))
    with pytest.raises(ImageFileError, match=r"s\.tif: TIFF has 3000 samples per pixel; expected 1"):
        B.load_rgbn(tmp_path / "albedo.png", tmp_path / "normals.png", tmp_path / "s.tif")
    arr = np.lib.format.open_memmap(tmp_path / "wide.npy", mode="w+", dtype=np.float32,
                                    shape=(24, 32, 3000))
    del arr
    with pytest.raises(ImageFileError, match=r"wide\.npy: \.npy array has shape \(24, 32, 3000\)"):
        B.load_rgbn(tmp_path / "albedo.png", tmp_path / "normals.png", tmp_path / "wide.npy")


def test_an_openexr_with_damaged_zip_data_is_refused(tmp_path, capfd):
    """OpenEXR's bindings decode a damaged ZIP chunk without a word; its zlib checksum says."""
    y, x = np.mgrid[:48, :64]
    smooth = np.stack([np.sin(x / 9.0), np.cos(y / 7.0), (x + y) / 120.0], -1).astype(np.float32)
    B.write_image(tmp_path / "good.exr", smooth)
    data = bytearray((tmp_path / "good.exr").read_bytes())
    k = len(data) * 2 // 3
    data[k:k + 8] = bytes((b ^ 0x5A) for b in data[k:k + 8])
    (tmp_path / "bad.exr").write_bytes(bytes(data))
    with pytest.raises(ImageFileError, match=r"bad\.exr: cannot decode as OpenEXR: the file has "
                                             r"damaged ZIP data in OpenEXR chunk \d+"):
        B.read_image(tmp_path / "bad.exr")
    got, _ = B.read_image(tmp_path / "good.exr")
    assert np.array_equal(got, smooth)
    assert capfd.readouterr().err == ""
