"""Small helpers shared by the benchmark scripts: median-of-repeats timing, a plain table, and
where the DiLiGenT data is.

Benchmarks print tables; they never assert. Run them on an otherwise idle machine and re-run
when numbers look noisy (the medians hide single hiccups, not a busy neighbour).
"""

from __future__ import annotations

import contextlib
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def data_folder(arg):
    """The DiLiGenT folder: ``arg`` (``--data``), ``$RGBNWARP_DATA`` or ``../shared/data``; exits
    with a message when none holds the data."""
    for path in (arg, os.environ.get("RGBNWARP_DATA"), HERE.parent.parent / "shared" / "data"):
        if path and (Path(path) / "ball" / "normal_gt.npy").is_file():
            return Path(path)
    sys.exit("DiLiGenT data not found: pass --data DIR or set RGBNWARP_DATA")


def time_runs(fn, repeats=5, warmup=1):
    """Wall times (seconds) of ``repeats`` calls of ``fn()`` after ``warmup`` calls.

    Returns
    -------
    (list of float, object)
        The times and the result of the last call.
    """
    result = None
    for _ in range(warmup):
        result = fn()
    times = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return times, result


def time_median(fn, repeats=5, warmup=1):
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls, after ``warmup`` calls.

    Returns
    -------
    (float, object)
        The median time and the result of the last call.
    """
    times, result = time_runs(fn, repeats, warmup)
    return statistics.median(times), result


def format_table(headers, rows):
    """A plain-text table: columns padded to their widest cell, numbers right-aligned.

    ``rows`` hold already-formatted strings (or anything ``str()`` accepts).
    """
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]

    def line(r):
        return "  ".join(c.rjust(w) if _numberish(c) else c.ljust(w) for c, w in zip(r, widths)).rstrip()

    out = [line(cells[0]), "  ".join("-" * w for w in widths)]
    out += [line(r) for r in cells[1:]]
    return "\n".join(out)


def _numberish(text):
    t = text.strip().rstrip("x%").replace("e-", "").replace("e+", "").replace(".", "").replace(",", "")
    return t.lstrip("-").isdigit()


@contextlib.contextmanager
def busy_cores(n):
    """Keep ``n`` CPU cores busy (plain Python loops in other processes) while the block runs:
    what a user's machine with one other busy program looks like."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(max(0, n))]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()
