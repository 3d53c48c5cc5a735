"""Benchmark of rgbnwarp.constraints.build_constraints (sketch step -> warp constraints and masks).

For each case (image size, ROI perimeter, sample counts) it times build_constraints and, in the
same run, the same function with its geometric primitives swapped for the plain versions the
module used before they were made fast (sparse-matrix least-squares reversal rebuilt at every
level, full-image mask rasterisation, one point at a time projection, k-d-tree crossings with
Python pair lists). The "max diff" column is the largest difference between the two results
(samples, displacements, fixed samples, in px) and "masks" says whether the masks are identical:
the speed-up must not change results.

With --previous PATH it also times a whole earlier copy of curves.py (for example the committed
one, `git show HEAD:src/rgbnwarp/curves.py > /tmp/curves_prev.py`); that one computes L
differently (open L smoothed on its own), so only its time is comparable.

Times are medians of repeats (ms); "(best)" is the fastest repeat, a hint of what an idle machine
does when neighbours inflate the median.

A second table draws one freehand bulge (300-point strokes) and the demo sketch over pictures of
0.25 to 24 Mpx (the drawing scaled with the picture): sample counts and times must not grow, and
the field must be the 1x field scaled ("field vs 1x").

A third table (``--convergence``) doubles the sampling density on 64 blob bulges, smooth or
freehand-like, and prints how much the field changes (the field must converge) and how far it
overshoots L.

Run:  .venv/bin/python benchmarks/curves.py [--repeats 15] [--previous /tmp/curves_prev.py] [--sizes] [--convergence]
"""

from __future__ import annotations

import rgbnwarp._shared.polyline  # noqa: F401 (private helpers under test)
import argparse
import contextlib
import importlib.util
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import format_table, time_runs  # noqa: E402

from rgbnwarp import constraints as cv  # noqa: E402
from rgbnwarp.apps.demo import demo_sketch  # noqa: E402
from rgbnwarp.sketch import Step  # noqa: E402


# -- cases ----------------------------------------------------------------------------------


def _bulge_case(shape, radius, n_roi, seed=0):
    """A jittered blob ROI of ``radius`` px in an image of ``shape`` and an L bulging out of it."""
    h, w = shape
    c = np.array([w / 2, h / 2])
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n_roi, endpoint=False)
    r = radius * (1 + 0.05 * np.cos(3 * t + 0.4))
    roi = c + np.c_[np.cos(t), np.sin(t)] * r[:, None] + rng.normal(0, 0.3, (n_roi, 2))
    th = np.linspace(-0.6, 0.6, 80)
    bump = radius * (1 + 0.05 * np.cos(3 * th + 0.4)) * (1 + 0.25 * np.sin(np.pi * (th + 0.6) / 1.2))
    L = c + np.c_[np.cos(th), np.sin(th)] * bump[:, None]
    return Step(roi, L)


def cases():
    return [
        ("demo 240x320", demo_sketch().steps[0], (240, 320)),
        ("demo 512x1086", demo_sketch((512, 1086)).steps[0], (512, 1086)),
        ("blob r=150, 750x750", _bulge_case((750, 750), 150, 600), (750, 750)),
        ("blob r=450, 1500x2000", _bulge_case((1500, 2000), 450, 1500), (1500, 2000)),
    ]


# -- the plain primitives (as curves.py had them) ------------------------------------------


def _plain_subdivision_matrix(m, closed):
    from scipy import sparse

    rows, cols, vals = [], [], []
    if closed:
        for j in range(m):
            for col, v in (((j - 1) % m, 1 / 8), (j, 3 / 4), ((j + 1) % m, 1 / 8)):
                rows.append(2 * j), cols.append(col), vals.append(v)
            for col, v in ((j, 1 / 2), ((j + 1) % m, 1 / 2)):
                rows.append(2 * j + 1), cols.append(col), vals.append(v)
        shape = (2 * m, m)
    else:
        rows, cols, vals = [0, 2 * m - 2], [0, m - 1], [1.0, 1.0]
        for j in range(1, m - 1):
            for col, v in ((j - 1, 1 / 8), (j, 3 / 4), (j + 1, 1 / 8)):
                rows.append(2 * j), cols.append(col), vals.append(v)
        for j in range(m - 1):
            for col, v in ((j, 1 / 2), (j + 1, 1 / 2)):
                rows.append(2 * j + 1), cols.append(col), vals.append(v)
        shape = (2 * m - 1, m)
    return sparse.csr_matrix((vals, (rows, cols)), shape=shape)


def plain_reverse_subdivide(points, closed=False):
    from scipy.sparse.linalg import spsolve

    f = np.asarray(points, dtype=np.float64)
    n = len(f)
    m = n // 2 if closed else (n + 1) // 2
    P = _plain_subdivision_matrix(m, closed)
    if closed:
        return np.asarray(spsolve((P.T @ P).tocsc(), P.T @ f)).reshape(m, 2)
    c = np.empty((m, 2))
    c[0], c[-1] = f[0], f[-1]
    if m > 2:
        inner = P[:, 1:-1]
        rhs = f - P[:, [0]] @ f[:1] - P[:, [m - 1]] @ f[-1:]
        c[1:-1] = np.asarray(spsolve((inner.T @ inner).tocsc(), inner.T @ rhs)).reshape(m - 2, 2)
    return c


def plain_rasterize_polygon(polygon, shape):
    # the library's scanline spans, summed over the full image (the fast one fills only the
    # polygon's bounding box)
    h, w = int(shape[0]), int(shape[1])
    mask = np.zeros((h, w), dtype=bool)
    spans = rgbnwarp._shared.polyline._polygon_spans(polygon, h, w)
    if spans is None:
        return mask
    rr, c0, c1 = spans
    diff = np.zeros((h, w + 1), dtype=np.int32)
    np.add.at(diff, (rr, c0), 1)
    np.add.at(diff, (rr, c1), -1)
    mask[:] = np.cumsum(diff, axis=1)[:, :w] > 0
    return mask


def plain_project(curve, q, closed=False):
    pts = np.asarray(curve, dtype=np.float64)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    a, b = pts[:-1], pts[1:]
    d = b - a
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    cum = cv.arc_length(pts)
    dist, s, foot = np.empty(len(q)), np.empty(len(q)), np.empty((len(q), 2))
    for k, p in enumerate(q):
        t = np.clip(np.einsum("ij,ij->i", p - a, d) / dd, 0.0, 1.0)
        f = a + t[:, None] * d
        e = np.hypot(*(f - p).T)
        i = int(np.argmin(e))
        dist[k], foot[k] = e[i], f[i]
        s[k] = cum[i] + t[i] * math.sqrt(dd[i])
    return dist, s, foot


def plain_crossings(a, a_closed, b, b_closed, *, same=False):
    from scipy.spatial import cKDTree

    a0, a1 = rgbnwarp._shared.polyline._segments(a, a_closed)
    b0, b1 = rgbnwarp._shared.polyline._segments(b, b_closed)
    if len(a0) == 0 or len(b0) == 0:
        return []
    la, lb = np.hypot(*(a1 - a0).T), np.hypot(*(b1 - b0).T)
    r = 0.5 * (la.max() + lb.max()) + 1e-9
    ta = cKDTree((a0 + a1) / 2)
    tb = ta if same else cKDTree((b0 + b1) / 2)
    pairs = ta.query_ball_tree(tb, r)
    ia = np.repeat(np.arange(len(pairs)), [len(p) for p in pairs])
    ib = np.fromiter((j for p in pairs for j in p), dtype=np.int64, count=len(ia))
    if same:
        gap = np.abs(ia - ib)
        if a_closed:
            gap = np.minimum(gap, len(a0) - gap)
        keep = (ia < ib) & (gap > 1)
        ia, ib = ia[keep], ib[keep]
    if len(ia) == 0:
        return []
    ok, pts = rgbnwarp._shared.polyline._intersect(a0[ia], a1[ia], b0[ib], b1[ib])
    k = np.flatnonzero(ok)
    k = k[np.lexsort((ib[k], ia[k]))]
    return [(pts[j], int(ia[j]), int(ib[j])) for j in k]


PLAIN = {
    "reverse_subdivide": plain_reverse_subdivide,
    "rasterize_polygon": plain_rasterize_polygon,
    "project": plain_project,
    "_crossings": plain_crossings,
}


@contextlib.contextmanager
def plain_primitives():
    # swapped in every module that holds the name (since the stages became packages the
    # callers import the primitives by name; the package's own copy alone changes nothing)
    import rgbnwarp.constraints._feet
    import rgbnwarp.constraints._smooth
    import rgbnwarp.constraints.build
    import rgbnwarp.constraints.roi

    mods = (cv, rgbnwarp.constraints.build, rgbnwarp.constraints.roi,
            rgbnwarp.constraints._smooth, rgbnwarp.constraints._feet, rgbnwarp._shared.polyline)
    saved = [(m, name, vars(m)[name]) for m in mods for name in PLAIN if name in vars(m)]
    try:
        for m, name, _ in saved:
            setattr(m, name, PLAIN[name])
        yield
    finally:
        for m, name, fn in saved:
            setattr(m, name, fn)


def load_previous(path):
    spec = importlib.util.spec_from_file_location("rgbnwarp._curves_previous", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


# -- run ------------------------------------------------------------------------------------


def _diff(a, b):
    d = 0.0
    for name in ("points", "displacements", "fixed"):
        x, y = getattr(a, name), getattr(b, name)
        if x.shape != y.shape:
            return math.inf
        if x.size:
            d = max(d, float(np.abs(x - y).max()))
    return d


def _ms(times):
    return f"{1e3 * float(np.median(times)):.2f} ({1e3 * min(times):.2f})"


def _freehand_drawing(seed=7):
    """A freehand-like bulge over a 640x480 picture: a 300-point jittered ROI and a 300-point L."""
    rng = np.random.default_rng(seed)
    c, R = np.array([320.0, 240.0]), 150.0
    t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    roi = c + np.c_[np.cos(t), np.sin(t)] * (R * (1 + 0.05 * np.cos(3 * t + 0.4)))[:, None]
    th = np.linspace(-0.7, 0.7, 300)
    r = R * (1 + 0.05 * np.cos(3 * th + 0.4)) * (1 + 0.3 * np.sin(np.pi * (th + 0.7) / 1.4))
    L = c + np.c_[np.cos(th), np.sin(th)] * r[:, None]
    return Step(roi + rng.normal(0, 0.4, roi.shape), L + rng.normal(0, 0.4, L.shape)), (480, 640)


def _scaled(step, s):
    f = lambda a: (np.asarray(a, dtype=np.float64) + 0.5) * s - 0.5  # noqa: E731 - the editor's mapping
    fixed = step.fixed
    if isinstance(fixed, tuple):
        fixed = tuple(float(v) for v in f([fixed])[0])
    return Step(f(step.roi), f(step.target), [type(k)(f(k.source), f(k.target)) for k in step.skeletons],
                f(step.split_points) if step.split_points.size else step.split_points, fixed)


@contextlib.contextmanager
def _no_masks():
    saved = cv.rasterize_polygon
    cv.rasterize_polygon = lambda polygon, shape: np.zeros((1, 1), bool)
    try:
        yield
    finally:
        cv.rasterize_polygon = saved


def sizes_table(repeats):
    """The same drawing at picture sizes from 0.25 to 24 Mpx: sample counts, times, field sameness."""
    from rgbnwarp.field import HBRBFField

    headers = ["drawing", "picture", "Mpx", "values/fixed", "curves ms (best)", "with masks ms (best)",
               "field vs 1x (% of max disp.)"]
    rows = []
    for label, (step, shape) in (("freehand bulge", _freehand_drawing()), ("demo", (demo_sketch().steps[0], (240, 320)))):
        base = cv.build_constraints(step, shape)
        fb = HBRBFField.fit(base.points, base.displacements, base.fixed)
        rr, cc = np.nonzero(base.target_region)
        q = np.c_[cc, rr][:: max(1, len(rr) // 4000)].astype(np.float64)
        Fb = fb(q)
        biggest = float(np.hypot(*base.displacements.T).max())
        for mpx in (0.25, 1.0, 4.0, 12.0, 24.0):
            s = math.sqrt(mpx * 1e6 / (shape[0] * shape[1]))
            st = _scaled(step, s)
            sh = (int(round(shape[0] * s)), int(round(shape[1] * s)))
            with _no_masks():  # the curve work alone
                curves_t, _ = time_runs(lambda: cv.build_constraints(st, sh), repeats)
            full_t, wc = time_runs(lambda: cv.build_constraints(st, sh), max(3, repeats // 3))
            f = HBRBFField.fit(wc.points, wc.displacements, wc.fixed)
            same = float(np.hypot(*(f((q + 0.5) * s - 0.5) / s - Fb).T).max()) / biggest
            rows.append([label, f"{sh[1]}x{sh[0]}", f"{sh[0] * sh[1] / 1e6:.2f}", f"{len(wc.points)}/{len(wc.fixed)}",
                         _ms(curves_t), _ms(full_t), f"{100 * same:.1e}"])
    print(f"the same drawing at every size (median of {repeats}; with masks: of {max(3, repeats // 3)})")
    print(format_table(headers, rows))


def _blob_bulge(seed, amp, half, jitter, wobble):
    """A blob ROI (radius 60 px, ``wobble`` 3-lobed) and an L bulging by ``amp``, both with ``jitter`` px noise."""
    rng = np.random.default_rng(seed)
    c, R = np.array([160.0, 120.0]), 60.0
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    roi = c + np.c_[np.cos(t), np.sin(t)] * (R * (1 + wobble * np.cos(3 * t + rng.uniform(0, 6))))[:, None]
    mid = rng.uniform(-np.pi, np.pi)
    th = np.linspace(mid - half, mid + half, 70)
    L = c + np.c_[np.cos(th), np.sin(th)] * (R * (1 + amp * np.sin(np.pi * (th - th[0]) / (2 * half))))[:, None]
    return Step(roi + rng.normal(0, jitter, roi.shape), L + rng.normal(0, jitter, L.shape))


def convergence_table():
    """How much the field changes when the sampling density doubles, and how far it overshoots L."""
    from rgbnwarp.field import HBRBFField

    headers = ["drawings", "cases", "density", "max change (% of max disp.)", "median change", "max |F| / max disp."]
    rows = []
    for label, jitter, wobble in (("smooth blob bulges", 0.0, 0.0), ("freehand: 0.3 px jitter, 3 % wobble", 0.3, 0.03),
                                  ("freehand: 0.3 px jitter, 6 % wobble", 0.3, 0.06)):
        for d0 in (1.0, 2.0):
            changes, over = [], []
            for seed in range(8):
                for amp in (-0.2, 0.15, 0.3, 0.45):
                    for half in (0.45, 0.9):
                        step = _blob_bulge(seed, amp, half, jitter, wobble)
                        fields = []
                        for d in (d0, 2 * d0):
                            wc = cv.build_constraints(step, (240, 320), density=d)
                            fields.append((wc, HBRBFField.fit(wc.points, wc.displacements, wc.fixed)))
                        wc = fields[0][0]
                        rr, cc = np.nonzero(wc.target_region)
                        q = np.c_[cc, rr][::3].astype(np.float64)
                        big = float(np.hypot(*wc.displacements.T).max())
                        a, b = fields[0][1](q), fields[1][1](q)
                        changes.append(float(np.hypot(*(b - a).T).max()) / big)
                        over.append(float(np.hypot(*a.T).max()) / big)
            rows.append([label, len(changes), f"{d0:g} -> {2 * d0:g}", f"{100 * max(changes):.2f}",
                         f"{100 * float(np.median(changes)):.2f}", f"{max(over):.3f}"])
    print("the field as the sampling densifies (value and Hermite samples doubled, shapes unchanged)")
    print(format_table(headers, rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--previous", type=Path, help="an earlier copy of curves.py to time as well")
    ap.add_argument("--sizes", action="store_true",
                    help="only the table of one drawing at picture sizes from 0.25 to 24 Mpx")
    ap.add_argument("--convergence", action="store_true",
                    help="only the table of the field's change when the sampling density doubles")
    args = ap.parse_args(argv)
    if args.sizes:
        sizes_table(args.repeats)
        return
    if args.convergence:
        convergence_table()
        return
    previous = load_previous(args.previous) if args.previous else None

    headers = ["case", "ROI px", "values/fixed", "plain ms (best)", "build_constraints ms (best)",
               "speed-up", "max diff px", "masks"]
    if previous is not None:
        headers.insert(3, "previous ms (best)")
    rows = []
    for label, step, shape in cases():
        fast_t, fast = time_runs(lambda: cv.build_constraints(step, shape), args.repeats)
        with plain_primitives():
            plain_t, plain = time_runs(lambda: cv.build_constraints(step, shape), max(3, args.repeats // 3))
        same = all(np.array_equal(getattr(fast, m), getattr(plain, m))
                   for m in ("target_region", "source_region", "uncovered"))
        row = [label, f"{cv.arc_length(fast.curves.roi, True)[-1]:.0f}", f"{len(fast.points)}/{len(fast.fixed)}",
               _ms(plain_t), _ms(fast_t), f"{np.median(plain_t) / np.median(fast_t):.1f}x",
               f"{_diff(fast, plain):.1e}", "equal" if same else "DIFFER"]
        if previous is not None:
            prev_t, _ = time_runs(lambda: previous.build_constraints(step, shape), max(3, args.repeats // 3))
            row.insert(3, _ms(prev_t))
        rows.append(row)
    print(f"build_constraints, median of {args.repeats} repeats (plain/previous: of {max(3, args.repeats // 3)})")
    print(format_table(headers, rows))
    print()
    sizes_table(args.repeats)


if __name__ == "__main__":
    main()
