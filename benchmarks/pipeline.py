"""End-to-end timing of rgbnwarp.warp on cases sized like the paper's Table 1.

Each case is the demo scene (a glossy textured ball, rendered by the package)
scaled to the pixel count of a Table 1 row, with a sketch whose sample counts
match the row: an open target curve with a fixed arc (Hermite samples) or a
closed one (nothing fixed, full-object deformation). For each case it prints
the time of the ``warp()`` call (no file I/O) both ways: with the light and
material given, and estimating them from the sketch's strokes inside the call
(what ``rgbnwarp warp`` does); the estimation on its own; the same call in
colour-only mode (``relight=False``), the time per stage, and, in
the same run, a colour-only warp of the same samples with SciPy
(``RBFInterpolator(kernel="cubic", degree=1)`` on the value and fixed samples,
evaluated at every pixel of the same window -- and, as the paper did, at every
pixel of the picture -- then ``map_coordinates(order=1)``).
Last, it times ``rgbnwarp demo`` in a fresh process.

Every figure is the median of ``--repeat`` runs (after one warm-up run); the
stage table is the median of each stage over the same runs ("other" is what
the stages do not cover: argument checks, the first full-size copies, the
report). The load average before and after is printed: on a shared machine
the wall-clock figures are only as good as it is quiet.

A second table times the light estimation alone for the same strokes (the
demo's strokes at 556k pixels, the same pixels) on pictures of growing size
(the 556k-pixel scene inside a larger, unknown frame, up to 24 Mpx): its cost
is the strokes', not the picture's.

Targets (this machine, 556k pixels, about 155 samples): ``warp()`` <= 80 ms,
estimation included, and >= 8x faster than the SciPy colour-only warp; the
estimate alone <= 15 ms at 556k pixels and <= 30 ms at 24 Mpx;
``rgbnwarp demo`` <= 3 s.

``--load 1`` keeps one core busy (a plain Python loop in another process) during every
measurement, the SciPy peer's included: what a user with one other busy program waits for.

Run:  .venv/bin/python benchmarks/pipeline.py [--repeat N] [--quick] [--no-scaling] [--load N] [--fill F]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small solves: threads only contend

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from _common import busy_cores  # noqa: E402

from rgbnwarp import constraints as CV  # noqa: E402
from rgbnwarp import light as SH  # noqa: E402
from rgbnwarp.apps.demo import SHAPE, demo_sketch, render_scene  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.sketch import Sketch, Step  # noqa: E402

# (name, samples, Hermite, pixels) from the paper's Table 1
CASES = [
    ("Sphere (Fig. 8)", 51, 0, 53_000),
    ("Helmet step 1 (Fig. 1)", 68, 40, 101_000),
    ("Squirrel (Fig. 11)", 133, 33, 282_000),
    ("Pine (Fig. 19)", 155, 0, 340_000),
    ("Shell (Fig. 13)", 155, 0, 556_000),
]


def scaled_shape(pixels):
    s = math.sqrt(pixels / (SHAPE[0] * SHAPE[1]))
    return int(round(SHAPE[0] * s)), int(round(SHAPE[1] * s))


def case_sketch(shape, n_samples, n_hermite):
    """A sketch for the scaled scene and the curve spacings that give about the wanted counts."""
    base = demo_sketch(shape)
    if n_hermite == 0:  # closed L: a new, egg-shaped silhouette for the whole ball
        h, w = shape
        s = h / SHAPE[0]
        cx, cy, r = 140.0 * s, 122.0 * s, 88.0 * s
        t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        roi = np.stack([cx + (r + 3 * s) * np.cos(t), cy + (r + 3 * s) * np.sin(t)], axis=1)
        rr = (r + 3 * s) * (1 + 0.18 * np.cos(t) ** 2 * (np.cos(t) > 0))
        target = np.stack([cx + rr * np.cos(t), cy + rr * np.sin(t)], axis=1)
        target = np.vstack([target, target[:1]])
        step = Step(roi=roi, target=target)
    else:
        step = base.steps[0]
    sketch = Sketch(steps=[step], light=base.light)
    # choose the spacings from the curve lengths
    probe = CV.build_constraints(step, shape)
    c = probe.curves
    len_l = CV.arc_length(c.target, c.closed)[-1]
    opts = {"spacing": len_l / max(n_samples - n_hermite, 1)}
    if n_hermite:
        opts["fixed_spacing"] = CV.arc_length(c.fixed_arc)[-1] / n_hermite
    return sketch, opts


def scipy_colour_warp(shaded, cons, window):
    """Colour-only warp of the same samples with SciPy: RBFInterpolator + map_coordinates."""
    from scipy.interpolate import RBFInterpolator
    from scipy.ndimage import map_coordinates

    pts = np.concatenate([cons.points, cons.fixed]) if len(cons.fixed) else cons.points
    disp = np.concatenate([cons.displacements, np.zeros_like(cons.fixed)]) if len(cons.fixed) \
        else cons.displacements
    x0, y0, w, h = window["x"], window["y"], window["width"], window["height"]
    yy, xx = np.mgrid[y0:y0 + h, x0:x0 + w]
    q = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    rbf = RBFInterpolator(pts, disp, kernel="cubic", degree=1)
    src = q + rbf(q)
    out = np.empty((h * w, 3), np.float32)
    for k in range(3):
        out[:, k] = map_coordinates(shaded[:, :, k], [src[:, 1], src[:, 0]], order=1, mode="nearest")
    result = shaded.copy()
    region = cons.target_region[y0:y0 + h, x0:x0 + w]
    # (a reshaped window of the picture is a copy: index the window itself)
    result[y0:y0 + h, x0:x0 + w][region] = out.reshape(h, w, 3)[region]
    return result


def estimate(rgbn, strokes):
    """The light estimate exactly as ``warp()`` makes it from the strokes."""
    hl, mt = SH.stroke_pixels(strokes, rgbn.shape)
    return SH.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=rgbn.mask,
                                saturated=rgbn.saturated)


def framed(rgbn, factor):
    """The scene inside a frame ``factor`` times as wide and high (unknown outside it)."""
    from rgbnwarp.io.image import RGBNImage

    h, w = rgbn.shape
    H, W = h * factor, w * factor
    out = []
    for arr in (rgbn.albedo, rgbn.normals, rgbn.shaded):
        big = np.zeros((H, W, 3), np.float32)
        big[:h, :w] = arr
        out.append(big)
    mask = np.zeros((H, W), bool)
    mask[:h, :w] = rgbn.mask
    return RGBNImage(out[0], out[1], out[2], mask, encoding=rgbn.encoding)


def light_scaling(rep):
    """Median estimate time for the same strokes on growing pictures (the table's second part)."""
    shape = scaled_shape(556_000)
    rgbn, _ = render_scene(shape)
    strokes = demo_sketch(shape).light
    hl, mt = SH.stroke_pixels(strokes, shape)
    print(f"light estimation, the same strokes ({len(hl)} highlight + {len(mt)} midtone px), "
          f"median of {rep}")
    head = f"| {'picture':>13} | {'pixels':>10} | {'estimate ms':>11} | {'vs 556k':>7} |"
    print(head)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|")
    base = None
    for factor in (1, 2, 4, 7):
        big = rgbn if factor == 1 else framed(rgbn, factor)
        t, _, _ = median_of(lambda: estimate(big, strokes), rep, warmup=1)
        base = t if base is None else base
        h, w = big.shape
        print(f"| {w:>6}x{h:<6} | {h * w:>10} | {1e3 * t:>11.1f} | {t / base:>6.2f}x |")
        del big


def median_of(fn, repeat, warmup=0, keep=None):
    """Median wall time of fn() over ``repeat`` runs after ``warmup``, the last value, and
    ``keep(value)`` of every run. Only the last value is kept alive (as a caller that
    drops each result would), so every run allocates into memory the previous one freed."""
    for _ in range(warmup):
        fn()
    times, kept, value = [], [], None
    for _ in range(max(1, repeat)):
        value = None
        t = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - t)
        if keep is not None:
            kept.append(keep(value))
    return statistics.median(times), value, kept


def load_average():
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="runs per measurement (the median is shown)")
    ap.add_argument("--quick", action="store_true", help="only the largest case, no demo timing")
    ap.add_argument("--no-scaling", action="store_true", help="skip the light-estimation scaling table")
    ap.add_argument("--load", type=int, default=0, help="busy cores in the background during the run")
    ap.add_argument("--fill", default="telea", choices=("telea", "membrane", "ns", "none"),
                    help="Γ's fill in every timed warp (default telea, as the tables before "
                    "2026-12-24; the library's default is membrane)")
    args = ap.parse_args(argv)
    with busy_cores(args.load):
        run(args)


def run(args):
    cases = CASES[-1:] if args.quick else CASES
    rep = args.repeat

    print(f"rgbnwarp pipeline benchmark: {os.cpu_count()} CPUs, median of {rep}, {args.load} busy "
          f"core(s) in the background, fill={args.fill}; {load_average()}")
    # compile / load the cached kernels once, outside the timings
    rgbn0, light0 = render_scene()
    warp(rgbn0, demo_sketch(), lighting=light0, fill="none")

    header = (f"| {'case':24} | {'pixels':>7} | {'samples':>7} | {'Hermite':>7} | {'window':>9} | "
              f"{'step':>4} | {'grid err px':>11} | {'warp() ms':>9} | {'+ estimate ms':>13} | "
              f"{'colour-only ms':>14} | {'light est. ms':>13} | {'SciPy window ms':>15} | "
              f"{'speed-up':>8} | {'SciPy full ms':>13} | {'speed-up':>8} |")
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    stage_rows = []
    peer_checks = []
    for name, n_samples, n_hermite, pixels in cases:
        shape = scaled_shape(pixels)
        rgbn, lighting = render_scene(shape)
        sketch, opts = case_sketch(shape, n_samples, n_hermite)
        t_warp, res, reports = median_of(lambda: warp(rgbn, sketch, lighting=lighting, fill=args.fill,
                                                      curve_options=opts), rep, warmup=1,
                                         keep=lambda r: r.report)
        t_est, _, _ = median_of(lambda: warp(rgbn, sketch, fill=args.fill, curve_options=opts), rep,
                                warmup=1)
        t_colour, _, _ = median_of(lambda: warp(rgbn, sketch, relight=False, fill=args.fill,
                                             curve_options=opts), rep, warmup=1)
        t_light, _, _ = median_of(lambda: estimate(rgbn, sketch.light), rep, warmup=1)
        step = res.report["steps"][0]
        cons = CV.build_constraints(sketch.steps[0], shape, **opts)
        # the peer as ours: the median of as many runs, after one warm-up
        t_scipy, _, _ = median_of(lambda: scipy_colour_warp(rgbn.shaded, cons, step["window"]), rep,
                                  warmup=1)
        everything = {"x": 0, "y": 0, "width": shape[1], "height": shape[0]}
        t_full, _, _ = median_of(lambda: scipy_colour_warp(rgbn.shaded, cons, everything), rep, warmup=1)
        # the peer must really warp: its Λ differs from the input and agrees with ours
        theirs = scipy_colour_warp(rgbn.shaded, cons, step["window"])
        ours = warp(rgbn, sketch, relight=False, fill="none", curve_options=opts).result
        lam = cons.target_region
        if np.array_equal(theirs[lam], rgbn.shaded[lam]):
            raise SystemExit(f"{name}: the SciPy peer returned the picture unwarped")
        peer_checks.append(f"{name}: SciPy vs rgbnwarp colour warp in Λ, largest |Δ| "
                           f"{float(np.abs(theirs[lam] - ours[lam]).max()):.2e} (linear)")
        win = step["window"]
        print(f"| {name:24} | {shape[0] * shape[1]:>7} | {step['n_values']:>7} | "
              f"{step['n_hermite']:>7} | {win['width']:>4}x{win['height']:<4} | "
              f"{step['field_step']:>4} | {step['field_grid_max_error_px']:>11.2e} | "
              f"{1e3 * t_warp:>9.1f} | {1e3 * t_est:>13.1f} | {1e3 * t_colour:>14.1f} | "
              f"{1e3 * t_light:>13.1f} | {1e3 * t_scipy:>15.0f} | {t_scipy / t_est:>7.1f}x | "
              f"{1e3 * t_full:>13.0f} | {t_full / t_est:>7.1f}x |")
        stage_rows.append((name, reports))

    for line in peer_checks:
        print(line)
    print()
    stages = ["residue", "constraints", "fit", "field", "outline", "deform", "relight", "compose", "fill"]
    head = ("| " + f"{'stage ms (median)':24} | " + " | ".join(f"{s:>11}" for s in stages)
            + f" | {'other':>7} | {'total':>7} |")
    print(head)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|")
    for name, reports in stage_rows:
        med = {s: statistics.median(r["seconds"].get(s, 0.0) for r in reports) for s in stages}
        total = statistics.median(r["seconds_total"] for r in reports)
        other = statistics.median(r["seconds_total"] - sum(r["seconds"].get(s, 0.0) for s in stages)
                                  for r in reports)
        print("| " + f"{name:24} | " + " | ".join(f"{1e3 * med[s]:>11.1f}" for s in stages)
              + f" | {1e3 * other:>7.1f} | {1e3 * total:>7.1f} |")

    if not args.no_scaling:
        print()
        light_scaling(rep)

    if not args.quick:
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
            cmd = [sys.executable, "-m", "rgbnwarp", "demo", "--out", str(Path(tmp) / "demo")]
            subprocess.run(cmd, env=env, capture_output=True, check=True)  # warm the kernel cache
            t_demo, _, _ = median_of(lambda: subprocess.run(cmd, env=env, capture_output=True,
                                                         check=True), max(1, min(rep, 5)))
        print()
        print(f"`rgbnwarp demo` in a fresh process: {t_demo:.2f} s (median of {max(1, min(rep, 5))})")
    print(f"after: {load_average()}")


if __name__ == "__main__":
    main()
