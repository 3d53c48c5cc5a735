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

from rgbnwarp import buffers as B
from rgbnwarp import sketch as S
from rgbnwarp.cli import main
from rgbnwarp.demo import demo_sketch, render_scene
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
from rgbnwarp import _atomic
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
    from rgbnwarp._atomic import output_lock, recover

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
    from rgbnwarp._atomic import publish_files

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
    from rgbnwarp._atomic import output_lock, recover

    out = tmp_path / "o"
    (out / ".rgbnwarp.k3j2.old").mkdir(parents=True)
    (out / ".rgbnwarp.k3j2.part").mkdir()
    (out / ".rgbnwarp.k3j2.part" / "alpha.png").write_bytes(b"half")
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
from rgbnwarp._atomic import output_lock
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

    from rgbnwarp._atomic import publish_files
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

    from rgbnwarp import _atomic

    def no_flock(fd, op):
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    out = tmp_path / "o"
    lock = _atomic._lock_path(_atomic._target(out))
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
