"""Decode cost of the photo readers (issue 26): damage found from the file's structure and the
decoder's answer, against the earlier reader that watched file descriptor 2.

``rgbnwarp capture`` reads every photo of a capture (96 for DiLiGenT) through
:func:`rgbnwarp.io.read_raw`. The earlier reader pointed file descriptor 2 at a temporary
file around ``cv2.imread`` and took anything written there as damage (which refused valid
photos whenever another thread printed); the reader now reads the file, checks its structure
(:mod:`rgbnwarp.io._formats`: PNG chunks and CRCs up to IEND, JPEG markers up to EOI, TIFF strips
inside the file) and decodes the bytes with ``cv2.imdecode``. Three readers are timed on the
same files in one run (median of ``--repeat`` passes over every photo, after a warm-up):

- ``imread``: plain ``cv2.imread``, no checks at all (the floor);
- ``fd 2 (before)``: the earlier reader's decoding step, re-created here;
- ``read_raw (now)``: the project's reader, header and structure checks included.

A second table (``--damage N``) corrupts N copies of a picture of each format (a run of 1-40
random bytes at a random place in its image data) and counts, for each, whether the decoder
complained (``cv2.imread`` in a child process printed something: what the earlier reader
refused), whether the picture ``cv2.imdecode`` gives differs from the intact one, and whether
``read_raw`` refused the file now.

Run ``PYTHONPATH=src python benchmarks/decode.py`` (``--data DIR`` for the DiLiGenT folder).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import data_folder, format_table  # noqa: E402

from rgbnwarp import io as B  # noqa: E402
from rgbnwarp.io import _formats as F  # noqa: E402

_LOCK = threading.Lock()


def fd2_imread(path):
    """The earlier reader's decode (buffers._imread_strict before issue 26)."""
    with _LOCK, tempfile.TemporaryFile() as sink:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        sink.seek(0)
        said = sink.read(2000)
    if said:
        raise ValueError(said)
    return arr


def structure_only(path):
    data = Path(path).read_bytes()
    kind = F.sniff(data[:16])
    F.check_structure(data, F.read_header(F.Source(data), kind))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--damage", type=int, default=0, metavar="N",
                   help="also damage N copies of a picture of each format (see above)")
    args = p.parse_args(argv)
    data = data_folder(args.data)
    pot1 = sorted((data / "pot1").glob("0*.png"))
    ball = sorted((data / "ball_full16").glob("0*.png"))
    tmp = tempfile.TemporaryDirectory(prefix="rgbnwarp-decode-")
    converted = {}
    for label, files, ext, params in (
            ("pot1 as JPEG (q 90)", pot1, ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
            ("pot1 as TIFF (LZW)", pot1, ".tif", [cv2.IMWRITE_TIFF_COMPRESSION, 5]),
            ("ball_full16 as TIFF (LZW, 16-bit)", ball, ".tif", [cv2.IMWRITE_TIFF_COMPRESSION, 5])):
        out = []
        for f in files:
            path = Path(tmp.name) / f"{label[:4]}{ext[1:]}-{f.stem}{ext}"
            cv2.imwrite(str(path), cv2.imread(str(f), cv2.IMREAD_UNCHANGED), params)
            out.append(path)
        converted[label] = out
    sets = {"pot1 (96 photos, 440x252 8-bit PNG)": pot1,
            "ball_full16 (12 photos, 612x512 16-bit PNG)": ball, **converted}
    readers = {"imread": lambda f: cv2.imread(str(f), cv2.IMREAD_UNCHANGED),
               "fd 2 (before)": fd2_imread,
               "read_raw (now)": lambda f: B.read_raw(f, None),
               "structure check alone": structure_only}
    rows = []
    for label, files in sets.items():
        runs = {name: [] for name in readers}
        for name, fn in readers.items():
            for f in files:  # warm-up: page cache, imports, compiled kernels
                fn(f)
        for _ in range(args.repeat):  # the readers take turns, so a busy moment hits them all
            for name, fn in readers.items():
                t = time.perf_counter()
                for f in files:
                    fn(f)
                runs[name].append(time.perf_counter() - t)
        times = {name: statistics.median(r) for name, r in runs.items()}
        base = times["imread"]
        for name, t in times.items():
            rows.append([label, name, f"{1000 * t / len(files):.2f}", f"{t:.3f}", f"{t / base:.2f}x"])
    print(format_table(["photos", "reader", "ms / photo", "s / pass", "vs imread"], rows))
    if args.damage:
        print()
        print(damage_table(args.damage))


def damage_table(n, seed=26):
    """Random damage of each format: what the decoder said, what it gave, what we refuse."""
    import subprocess

    import numpy as np

    rng = np.random.default_rng(seed)
    h, w = 200, 300
    y, x = np.mgrid[:h, :w]
    img = (128 + 60 * np.sin(x / 7.0)[..., None] * np.cos(y / 5.0)[..., None]
           + rng.normal(0, 12, (h, w, 3))).clip(0, 255).astype(np.uint8)
    kinds = {"PNG": (".png", []), "JPEG (baseline)": (".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]),
             "TIFF LZW": (".tif", [cv2.IMWRITE_TIFF_COMPRESSION, 5]),
             "TIFF Deflate": (".tif", [cv2.IMWRITE_TIFF_COMPRESSION, 8]),
             "TIFF PackBits": (".tif", [cv2.IMWRITE_TIFF_COMPRESSION, 32773])}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, (ext, params) in kinds.items():
            good = cv2.imencode(ext, img, params)[1].tobytes()
            ref = cv2.imdecode(np.frombuffer(good, np.uint8), cv2.IMREAD_UNCHANGED)
            counts = dict.fromkeys(("complained", "changed", "refused", "refused+complained",
                                    "changed, accepted", "refused, intact and silent"), 0)
            path = Path(tmp) / f"bad{ext}"
            for _ in range(n):
                bad = bytearray(good)
                k = int(rng.integers(len(good) // 10, len(good) - 50))
                size = int(rng.integers(1, 41))
                bad[k:k + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
                path.write_bytes(bytes(bad))
                said = subprocess.run([sys.executable, "-c", f"import cv2; cv2.imread({str(path)!r})"],
                                      capture_output=True, text=True).stderr.strip() != ""
                got = cv2.imdecode(np.frombuffer(bytes(bad), np.uint8), cv2.IMREAD_UNCHANGED)
                changed = got is None or got.shape != ref.shape or not np.array_equal(got, ref)
                try:
                    B.read_raw(path, None)
                    refused = False
                except Exception:  # noqa: BLE001 - any refusal counts
                    refused = True
                counts["complained"] += said
                counts["changed"] += changed
                counts["refused"] += refused
                counts["refused+complained"] += refused and said
                counts["changed, accepted"] += changed and not refused
                counts["refused, intact and silent"] += refused and not changed and not said
            rows.append([label, n, *counts.values()])
    return format_table(["format", "damaged", "decoder complained", "picture changed",
                         "refused now", "refused & complained", "changed but accepted",
                         "refused though intact and silent"], rows)


if __name__ == "__main__":
    main()
