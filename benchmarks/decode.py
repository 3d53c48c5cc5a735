"""Decode cost of the photo readers (issue 26): damage found from the file's structure and the
decoder's answer, against the earlier reader that watched file descriptor 2.

``rgbnwarp capture`` reads every photo of a capture (96 for DiLiGenT) through
:func:`rgbnwarp.buffers.read_raw`. The earlier reader pointed file descriptor 2 at a temporary
file around ``cv2.imread`` and took anything written there as damage (which refused valid
photos whenever another thread printed); the reader now reads the file, checks its structure
(:mod:`rgbnwarp._formats`: PNG chunks and CRCs up to IEND, JPEG markers up to EOI, TIFF strips
inside the file) and decodes the bytes with ``cv2.imdecode``. Three readers are timed on the
same files in one run (median of ``--repeat`` passes over every photo, after a warm-up):

- ``imread``: plain ``cv2.imread``, no checks at all (the floor);
- ``fd 2 (before)``: the earlier reader's decoding step, re-created here;
- ``read_raw (now)``: the project's reader, header and structure checks included.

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

from rgbnwarp import buffers as B  # noqa: E402
from rgbnwarp import _formats as F  # noqa: E402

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
    args = p.parse_args(argv)
    data = data_folder(args.data)
    sets = {"pot1 (96 photos, 440x252 8-bit PNG)": sorted((data / "pot1").glob("0*.png")),
            "ball_full16 (12 photos, 612x512 16-bit PNG)": sorted((data / "ball_full16").glob("0*.png"))}
    readers = {"imread": lambda f: cv2.imread(str(f), cv2.IMREAD_UNCHANGED),
               "fd 2 (before)": fd2_imread,
               "read_raw (now)": lambda f: B.read_raw(f, None),
               "structure check alone": structure_only}
    rows = []
    for label, files in sets.items():
        times = {}
        for name, fn in readers.items():
            for f in files:  # warm-up: page cache, imports
                fn(f)
            runs = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                for f in files:
                    fn(f)
                runs.append(time.perf_counter() - t)
            times[name] = statistics.median(runs)
        base = times["imread"]
        for name, t in times.items():
            rows.append([label, name, f"{1000 * t / len(files):.2f}", f"{t:.3f}", f"{t / base:.2f}x"])
    print(format_table(["photos", "reader", "ms / photo", "s / pass", "vs imread"], rows))


if __name__ == "__main__":
    main()
