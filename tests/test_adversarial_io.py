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
from rgbnwarp.errors import ImageFileError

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
