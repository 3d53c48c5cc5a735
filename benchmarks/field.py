"""Benchmark of the HBRBF warping field on the paper's Table 1 configurations.

For each configuration (total samples / Hermite samples / pixels) it lays samples out like a
real sketch -- value samples on a target curve L that bulges out of an elliptical region of
interest, Hermite samples on the fixed arc of the ROI boundary (or a closed L deforming the
whole ROI when nothing is fixed) -- and evaluates the field on a window of that many pixels:

- fit: HBRBFField.fit (validation, system build, LDL^T, residual check);
- exact: on_grid(step=1), value + Jacobian at every pixel;
- coarse: on_grid(step=COARSE_STEP) and its largest error against the exact field over ALL
  pixels (displacement in px, Jacobian entries in px/px);
- scipy: scipy.interpolate.RBFInterpolator(kernel="cubic", degree=1) value-only evaluation of
  the same pixels (fixed samples used as plain zero-displacement samples, so the same number of
  kernel evaluations per pixel), in the same run, interleaved with the exact and coarse
  evaluations, round by round; ratio = the median over rounds of scipy / exact ("(best)":
  fastest scipy / fastest exact);
- paper: the seconds of Table 1 (one 2.66 GHz core, whole warp), where the paper has the row.

BLAS runs on one thread (see below). Times are medians of repeats; "(best)" is the fastest
repeat, a hint of what an idle machine does when the median is inflated by neighbours. Also
measured: a fresh Python process that imports rgbnwarp.field, fits and evaluates the 155/57/556k
field (compiled kernels come from Numba's cache).

Run:  .venv/bin/python benchmarks/field.py            (the table)
      .venv/bin/python benchmarks/field.py --cpu      (plus single-thread CPU times, for busy machines)
      .venv/bin/python benchmarks/field.py --steps    (coarse-step / Jacobian-mode sweep, CPU time)
      .venv/bin/python benchmarks/field.py --config Shell+fix --repeats 15   (one row)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# BLAS on one thread, as the rgbnwarp command runs it. Otherwise OpenBLAS's idle workers spin
# for ~0.1 s after every BLAS call (SciPy's evaluation makes several), and on two cores the
# next measurement pays for that. RBFInterpolator's evaluation takes the same time either way
# (330-340 ms for Shell+fix, measured both ways); export the variable to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402  (after the BLAS setting)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import format_table, time_median  # noqa: E402

# (label, samples, hermite, pixels, paper seconds or None)
CONFIGS = [
    ("Box", 46, 24, 31_000, 3.0),
    ("Helmet 3", 87, 57, 147_000, 33.0),
    ("Penguin", 136, 70, 314_000, 86.0),
    ("Shell", 155, 0, 556_000, 112.0),
    ("Shell+fix", 155, 57, 556_000, None),
    ("1 Mpx", 300, 100, 1_000_000, None),
]


def window_shape(n_pixels, aspect=4 / 3):
    H = int(round(np.sqrt(n_pixels / aspect)))
    W = int(round(n_pixels / H))
    return H, W


def sketch_layout(n_samples, n_hermite, shape, bulge=0.12):
    """Sketch-like constraint samples for a window of ``shape`` (H, W).

    Returns points (M, 2), displacements (M, 2), fixed (K, 2) in pixel (x, y).
    The ROI is an ellipse filling most of the window. With fixed samples, its upper half is the
    moving arc: L bulges out of it by up to ``bulge`` of the radius, and each L sample reads from
    the arc point at the same parameter (displacement = source - target); the lower half is the
    fixed arc, sampled uniformly. Without fixed samples L is a closed, three-lobed outline.
    """
    H, W = shape
    cx, cy = (W - 1) / 2, (H - 1) / 2
    rx, ry = 0.42 * W, 0.42 * H
    n_values = n_samples - n_hermite
    if n_hermite:
        s = np.linspace(0.0, 1.0, n_values + 2)[1:-1]
        th = np.pi * (1.0 + s)
        grow = 1.0 + bulge * np.sin(np.pi * s)
        th_f = np.pi * np.linspace(0.0, 1.0, n_hermite)
        fixed = np.stack([cx + rx * np.cos(th_f), cy + ry * np.sin(th_f)], axis=1)
    else:
        th = 2 * np.pi * np.arange(n_values) / n_values
        grow = 1.0 + 0.5 * bulge * np.cos(3 * th)
        fixed = np.zeros((0, 2))
    src = np.stack([cx + rx * np.cos(th), cy + ry * np.sin(th)], axis=1)
    tgt = np.stack([cx + rx * grow * np.cos(th), cy + ry * grow * np.sin(th)], axis=1)
    return tgt, src - tgt, fixed


def pixel_grid(shape):
    H, W = shape
    ys, xs = np.mgrid[0:H, 0:W]
    return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)


def _seconds(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench_row(label, n_samples, n_hermite, n_pixels, paper, repeats):
    from scipy.interpolate import RBFInterpolator

    from rgbnwarp.field import COARSE_STEP, HBRBFField

    shape = window_shape(n_pixels)
    P, D, X = sketch_layout(n_samples, n_hermite, shape)
    t_fit, field = time_median(lambda: HBRBFField.fit(P, D, X if len(X) else None), repeats=repeats)
    allp = np.concatenate([P, X])
    alld = np.concatenate([D, np.zeros_like(X)])
    q = pixel_grid(shape)
    rbf = RBFInterpolator(allp, alld, kernel="cubic", degree=1)
    exact = field.on_grid(shape)
    coarse = field.on_grid(shape, step=COARSE_STEP)
    rbf(q[:1000])
    # Rounds of (exact, coarse, scipy): a neighbour that slows this shared machine for a
    # while slows both sides of a round's ratio alike; the ratio is the median of the rounds'.
    ts_exact, ts_coarse, ts_scipy = [], [], []
    for _ in range(repeats):
        ts_exact.append(_seconds(lambda: field.on_grid(shape)))
        ts_coarse.append(_seconds(lambda: field.on_grid(shape, step=COARSE_STEP)))
        ts_scipy.append(_seconds(lambda: rbf(q)))
    t_exact, t_coarse, t_scipy = (float(np.median(t)) for t in (ts_exact, ts_coarse, ts_scipy))
    ratio = float(np.median(np.array(ts_scipy) / np.array(ts_exact)))
    F, J = exact
    err = np.sqrt(((coarse.displacement - F) ** 2).sum(axis=-1)).max()
    jerr = np.abs(coarse.jacobian - J).max()
    return [
        label,
        f"{n_samples}/{n_hermite}",
        f"{shape[0]}x{shape[1]}",
        f"{t_fit * 1e3:.2f}",
        f"{t_exact * 1e3:.1f}",
        f"{min(ts_exact) * 1e3:.1f}",
        f"{t_coarse * 1e3:.1f}",
        f"{min(ts_coarse) * 1e3:.1f}",
        f"{err:.1e}",
        f"{jerr:.1e}",
        f"{coarse.max_error_px:.1e}",
        f"{t_scipy * 1e3:.0f}",
        f"{min(ts_scipy) * 1e3:.0f}",
        f"{ratio:.1f}x",
        f"{min(ts_scipy) / min(ts_exact):.1f}x",
        "-" if paper is None else f"{paper:g}",
    ]


HEADERS = [
    "config",
    "samples/hermite",
    "window",
    "fit ms",
    "exact ms",
    "(best)",
    "coarse ms",
    "(best)",
    "coarse err px",
    "coarse J err",
    "reported err",
    "scipy ms",
    "(best)",
    "ratio",
    "(best)",
    "paper s",
]


CHILD = r"""
import time
t0 = time.perf_counter()
import numpy as np
from rgbnwarp.field import HBRBFField
d = np.load({path!r})
field = HBRBFField.fit(d["P"], d["D"], d["X"])
F, J = field.on_grid(tuple(d["shape"]))
print(time.perf_counter() - t0)
"""


def fresh_process(n_samples=155, n_hermite=57, n_pixels=556_000, runs=3):
    """Seconds for a new interpreter to import rgbnwarp.field, fit and evaluate once.

    Returns (inside, wall): time measured inside the child from its first statement, and the
    wall time of the whole subprocess (interpreter start-up included); medians of ``runs``
    after one run that fills Numba's cache.
    """
    shape = window_shape(n_pixels)
    P, D, X = sketch_layout(n_samples, n_hermite, shape)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "samples.npz")
        np.savez(path, P=P, D=D, X=X, shape=np.array(shape))
        code = CHILD.format(path=path)
        inside, wall = [], []
        for i in range(runs + 1):
            t = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            if i:
                wall.append(time.perf_counter() - t)
                inside.append(float(out.stdout.strip().splitlines()[-1]))
    return float(np.median(inside)), float(np.median(wall))


def _cpu_median(fn, repeats):
    """Median single-call CPU time (time.process_time) after one warm-up call."""
    fn()
    ts = []
    for _ in range(max(1, repeats)):
        t = time.process_time()
        fn()
        ts.append(time.process_time() - t)
    return float(np.median(ts))


def step_sweep(repeats):
    """Coarse error and single-thread CPU time for several steps, both Jacobian modes, and
    without refinement (tol=None). CPU time, because the choice must not depend on neighbours."""
    import numba

    from rgbnwarp.field import HBRBFField

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    rows = []
    try:
        for label, n, k, npx, _ in CONFIGS:
            if label not in ("Helmet 3", "Penguin", "Shell", "Shell+fix"):
                continue
            shape = window_shape(npx)
            P, D, X = sketch_layout(n, k, shape)
            field = HBRBFField.fit(P, D, X if len(X) else None)
            F, J = field.on_grid(shape)
            for step in (2, 4, 6, 8, 12, 16):
                for mode, tol in (("interpolate", 0.01), ("differentiate", 0.01), ("interpolate", None)):
                    t = _cpu_median(lambda: field.on_grid(shape, step=step, jacobian=mode, tol=tol), repeats)
                    g = field.on_grid(shape, step=step, jacobian=mode, tol=tol)
                    err = np.sqrt(((g.displacement - F) ** 2).sum(axis=-1)).max()
                    jerr = np.abs(g.jacobian - J).max()
                    rows.append([label, step, mode, "none" if tol is None else f"{tol:g}", f"{t * 1e3:.1f}",
                                 f"{err:.1e}", f"{jerr:.1e}", f"{g.max_error_px:.1e}"])
    finally:
        numba.set_num_threads(threads)
    print(format_table(["config", "step", "jacobian", "tol", "cpu ms", "max err px", "max J err", "reported err"],
                       rows))


def cpu_table(repeats):
    """Single-thread CPU time per call (time.process_time): robust to a busy neighbour.

    On 2 idle cores the parallel kernels take about half of it in wall time.
    """
    import numba

    from rgbnwarp.field import COARSE_STEP, HBRBFField

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    rows = []
    try:
        for label, n, k, npx, _ in CONFIGS:
            shape = window_shape(npx)
            P, D, X = sketch_layout(n, k, shape)
            fixed = X if len(X) else None
            t_fit = _cpu_median(lambda: HBRBFField.fit(P, D, fixed), repeats)
            field = HBRBFField.fit(P, D, fixed)
            t_exact = _cpu_median(lambda: field.on_grid(shape), max(1, repeats // 2))
            t_coarse = _cpu_median(lambda: field.on_grid(shape, step=COARSE_STEP), repeats)
            pairs = (n - k) * npx / 1e6, k * npx / 1e6
            rows.append([label, f"{n}/{k}", f"{t_fit * 1e3:.2f}", f"{t_exact * 1e3:.1f}", f"{t_coarse * 1e3:.1f}",
                         f"{t_exact * 1e9 / (n * npx):.2f}", f"{pairs[0]:.1f}+{pairs[1]:.1f}"])
    finally:
        numba.set_num_threads(threads)
    print(format_table(["config", "samples/hermite", "fit cpu ms", "exact cpu ms", "coarse cpu ms",
                        "ns/(pixel*sample)", "Mpairs value+hermite"], rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7, help="repeats per timing (median); default 7")
    ap.add_argument("--steps", action="store_true", help="sweep coarse steps and Jacobian modes instead")
    ap.add_argument("--cpu", action="store_true", help="also print single-thread CPU times (busy machines)")
    ap.add_argument("--config", action="append", choices=[c[0] for c in CONFIGS], metavar="NAME",
                    help="only this configuration (repeatable): " + ", ".join(c[0] for c in CONFIGS))
    args = ap.parse_args(argv)
    import numba

    from rgbnwarp.field import COARSE_STEP

    print(f"rgbnwarp field benchmark: numba {numba.__version__}, {numba.get_num_threads()} threads, "
          f"{os.cpu_count()} CPUs, coarse step {COARSE_STEP}")
    if args.steps:
        step_sweep(args.repeats)
        return 0
    rows = [bench_row(*cfg, repeats=args.repeats) for cfg in CONFIGS if not args.config or cfg[0] in args.config]
    print(format_table(HEADERS, rows))
    if args.cpu:
        print()
        print("single-thread CPU time per call (median):")
        cpu_table(args.repeats)
    inside, wall = fresh_process()
    print(f"fresh process, import + fit + first exact evaluation (155/57, 556k px): "
          f"{inside:.2f} s inside the process, {wall:.2f} s including interpreter start-up")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
