"""L's feet (issue 25, item 4): det(DW) and the outline where an open L leaves the ROI steeply,
section 5.1 alone ("paper": ``build_constraints(..., blend_feet=False)``) against the feet
blended into the ROI (the default).

Tables:

0. what changes the folds at a steep foot: section 5.1 with its pairing's unit-speed reach,
   L's samples near the feet, the Hermite samples' density or the C¹ join varied, against the
   blend;
1. the angle sweep: four ROI shapes, an L leaving at 10 to 170 degrees out of or into the ROI
   (tests/feet_family.py, the family the tests draw from): smallest det(DW) and folded pixels over
   Λ as the pipeline measures them, the blend (px and % of L) and how far the outline moved (% of L);
2. the random family: ``--cases`` drawings over shapes, picture sizes (x0.5, x1, x2), densities
   (0.5, 1, 2), angles, sides, depths: how many fold with and without the blend, the blends'
   and the departures' percentiles, and how far the new outline is from the drawn L away from
   the feet;
3. the cost of ``build_constraints`` (median of ``--repeat``, ms; a shared machine) on the demo's
   step (nothing blended) and on a steep step.

With ``--out DIR`` it writes, for the demo ball with an L leaving at 105 and 120 degrees, the
relit result and the det(DW) heat map before and after, whole and zoomed at L's feet
(``feet_<angle>_{result,det}_{paper,blended}[_zoom].png``): det <= 0 magenta, 0 to 1 dark to
white, above 1 yellow; L blue, the drawn L red, the fixed arc green.

Run:  .venv/bin/python benchmarks/feet.py [--cases 150] [--repeat 7] [--out /tmp/feet]
"""

from __future__ import annotations

import argparse
import functools
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(REPO / "tests"))  # the family of Ls the tests draw from
from _common import format_table  # noqa: E402
from feet_family import SHAPES, drawn_ok, family_step, pipeline_folds, steep_l  # noqa: E402

import rgbnwarp.constraints as cv  # noqa: E402
from rgbnwarp.errors import CurveError  # noqa: E402


def _build(step, shape, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cv.build_constraints(step, shape, **kw)


def _folds(cons):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pipeline_folds(cons)


def _measure(step, shape, **kw):
    """(min det, folded px, constraints) or (None, error text, None) when refused."""
    try:
        cons = _build(step, shape, **kw)
    except CurveError as e:
        return None, str(e).split(";")[0].replace("steps[0].target: ", ""), None
    md, nf = _folds(cons)[:2]
    return md, nf, cons


def sweep(args):
    rows = []
    for kind in SHAPES:
        for outward in (True, False):
            for theta in (10, 30, 60, 90, 120, 150, 170):
                step, shape, drawn = family_step(kind, theta_p=theta, theta_q=theta, outward=outward)
                if not drawn_ok(step.roi, drawn, moving=(0.0, 0.9)):
                    continue
                md0, nf0, _ = _measure(step, shape, blend_feet=False)
                md1, nf1, cons = _measure(step, shape)
                paper = f"{md0:+.2f} / {nf0}" if md0 is not None else f"refused ({nf0})"
                if cons is None:
                    rows.append([kind, "out" if outward else "in", theta, paper, f"refused ({nf1})", "", ""])
                    continue
                blend = max(f["blend_fraction_of_target"] for f in cons.feet)
                dep = max(f["departure_fraction_of_target"] for f in cons.feet)
                px = "/".join(f"{f['blend_px']:.0f}" for f in cons.feet)
                rows.append([kind, "out" if outward else "in", theta, paper, f"{md1:+.2f} / {nf1}",
                             f"{px} ({100 * blend:.0f}%)", f"{100 * dep:.1f}%"])
    print("1. L leaving the ROI at an angle (both feet), depth 0.35 of the radius, lead 0.12 of the size,")
    print("   320x240, density 1: min det(DW) / folded px over Λ (the pipeline's measure)")
    print(format_table(["ROI", "side", "deg", "paper", "blended", "blend px (max % of L)", "moved (% of L)"], rows))


def family(args):
    rng = np.random.default_rng(args.seed)
    n = folded0 = folded1 = refused0 = refused1 = 0
    blends, deps, drawn_dev, paper_dev = [], [], [], []
    for _ in range(args.cases):
        kind = str(rng.choice(SHAPES))
        scale = float(rng.choice([0.5, 1.0, 2.0]))
        density = float(rng.choice([0.5, 1.0, 2.0]))
        th_p, th_q = rng.uniform(10, 170, 2)
        outward = bool(rng.integers(2))
        depth, lead = float(rng.uniform(0.15, 0.45)), float(rng.uniform(0.04, 0.15))
        mid, half, phase = float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(0.6, 1.2)), float(rng.uniform(0, 6))
        step, shape, drawn = family_step(kind, scale, phase, mid, half, th_p, th_q, outward, depth, lead)
        if not drawn_ok(step.roi, drawn, moving=(mid, half)):
            continue
        gentle = family_step(kind, scale, phase, mid, half, 30.0, 30.0, outward, depth, lead)
        g = _measure(*gentle[:2], density=density, blend_feet=False)
        if g[0] is None or g[1]:
            continue  # folds (or a refusal) that are not the feet's
        n += 1
        md0, nf0, paper = _measure(step, shape, density=density, blend_feet=False)
        md1, nf1, cons = _measure(step, shape, density=density)
        refused0 += md0 is None
        refused1 += md1 is None
        folded0 += md0 is not None and nf0 > 0
        folded1 += md1 is not None and nf1 > 0
        if cons is None:
            continue
        L = cons.curves.target
        length = cv.arc_length(L)[-1]
        for f in cons.feet:
            if f["blend_px"] > 0:
                blends.append(f["blend_fraction_of_target"])
                deps.append(f["departure_fraction_of_target"])
        b0, b1 = (f["blend_px"] for f in cons.feet)
        s = cv.arc_length(drawn)
        away = drawn[(s > b0 + 0.05 * length) & (s < s[-1] - b1 - 0.05 * length)]
        if len(away):
            drawn_dev.append(cv.project(L, away)[0].max() / length)
            if paper is not None:
                paper_dev.append(cv.project(paper.curves.target, away)[0].max() / length)

    def pct(v):
        return "/".join(f"{100 * x:.1f}" for x in np.percentile(v, [50, 90, 100])) if v else "-"

    print(f"\n2. the random family (seed {args.seed}): {n} drawings whose gentle version (30 degrees) does not fold")
    print(format_table(
        ["", "paper", "blended"],
        [["drawings that fold over Λ", folded0, folded1], ["drawings refused (CurveError)", refused0, refused1]]))
    print(f"   blended feet: {len(blends)}; blend % of L (median/90 %/max): {pct(blends)}; outline moved "
          f"% of L: {pct(deps)}")
    print(f"   drawn L away from the blends (more than 5 % of L from them), farthest from the new outline, % of L: "
          f"{pct(drawn_dev)} (section 5.1's own L: {pct(paper_dev)})")


def cost(args):
    from rgbnwarp.apps.demo import demo_sketch

    demo = demo_sketch((240, 320)).steps[0]
    steep, shape, _ = family_step("circle", theta_p=150.0, theta_q=150.0, outward=True)
    rows = []
    for name, step, shp in (("demo step (nothing blended)", demo, (240, 320)), ("L leaving at 150 degrees", steep, shape)):
        times = {}
        for blend in (False, True):
            _build(step, shp, blend_feet=blend)
            t = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                _build(step, shp, blend_feet=blend)
                t.append(time.perf_counter() - t0)
            times[blend] = 1000 * statistics.median(t)
        rows.append([name, f"{times[False]:.1f}", f"{times[True]:.1f}"])
    print(f"\n3. build_constraints, median of {args.repeat} (ms; shared machine)")
    print(format_table(["step", "paper", "blended"], rows))


def causes(args):
    """What changes the folds at a steep foot (section 5.1 alone, with one thing varied)."""
    import contextlib

    import rgbnwarp.constraints.build as B
    import rgbnwarp.constraints.roi as R

    @contextlib.contextmanager
    def patched(name, value, module=None):
        module = module or B
        old = getattr(module, name)
        setattr(module, name, value)
        try:
            yield
        finally:
            setattr(module, name, old)

    def reach(fraction):
        # the unit-speed pairing's blend at the feet over `fraction` of the size instead of l/4
        orig = B._end_speed_map

        def esm(l, m, anchored):
            a = int(anchored[0]) + int(anchored[1])
            if a == 0 or abs(m / l - 1) < 1e-12:
                return orig(l, m, anchored)
            r = m / l
            delta = min(0.5 * l / a, fraction * SIZE[0])
            if r < 1.0:
                delta = min(delta, (l / a) * r / (1.0 - 0.5 * r))
            k = 1.0 + (m - l) / (l - 0.5 * a * delta)

            def ramp(x):
                u = np.clip(x / delta, 0.0, 1.0)
                return np.where(x < delta, delta * (u**3 - 0.5 * u**4), x - 0.5 * delta)

            def mu(sigma):
                sigma = np.asarray(sigma, dtype=np.float64)
                if anchored[0] and anchored[1]:
                    W = np.where(sigma <= 0.5 * l, ramp(sigma), (l - delta) - ramp(l - sigma))
                elif anchored[0]:
                    W = ramp(sigma)
                else:
                    W = (l - 0.5 * delta) - ramp(l - sigma)
                return sigma + (k - 1.0) * W

            return mu, max(1.0, k)

        return patched("_end_speed_map", esm)

    def drop(fraction):
        # L's value samples within `fraction` of the size of a foot dropped
        orig = B._check_close

        def check(y, c, kinds, ids, fixed, close, where):
            y, c, kinds = orig(y, c, kinds, ids, fixed, close, where)
            d = np.min(np.hypot(*(y[:, None, :] - fixed[[0, -1]][None]).transpose(2, 0, 1)), axis=1)
            keep = (d > fraction * SIZE[0]) | (kinds != "boundary")
            return y[keep], c[keep], kinds[keep]

        return patched("_check_close", check)

    def no_join():
        # L smoothed on its own and put on the feet: a true corner where it meets the ROI
        def target(self):
            L = cv.smooth(self.L_raw, closed=False, supersample=self.loop.supersample)
            L = (L[::-1] if self.fixed_first else L).copy()
            L[0], L[-1] = self.loop.at(np.array([self.rp, self.rq]))
            return L

        return patched("_Candidate", type("C", (R._Candidate,), {"_target": target}), R)

    SIZE = [0.0]
    rows = []
    for label, outward, theta in (("out 120", True, 120.0), ("in 150", False, 150.0)):
        step, shape, _ = family_step("circle", theta_p=theta, theta_q=theta, outward=outward)
        SIZE[0] = cv.step_size(step.roi)
        variants = [
            ("section 5.1 (pairing at unit speed over l/4 from the feet)", contextlib.nullcontext(), {}),
            ("unit-speed reach 0.05 s", reach(0.05), {}),
            ("unit-speed reach 0.15 s", reach(0.15), {}),
            ("L's samples within 0.05 s of a foot dropped", drop(0.05), {}),
            ("L's samples within 0.10 s of a foot dropped", drop(0.10), {}),
            ("Hermite samples 3x denser (fixed_spacing s/30)", contextlib.nullcontext(),
             {"fixed_spacing": SIZE[0] / 30}),
            ("density 2 (all samples 2x denser)", contextlib.nullcontext(), {"density": 2.0}),
            ("no C1 join (a corner at the foot)", no_join(), {}),
        ]
        for name, ctx, kw in variants:
            with ctx:
                md, nf, _ = _measure(step, shape, blend_feet=False, **kw)
            rows.append([label, name, f"{md:+.2f}" if md is not None else "refused", nf])
        md, nf, _ = _measure(step, shape)
        rows.append([label, "the feet blended into the ROI (this change)", f"{md:+.2f}", nf])
    print("\n0. what changes the folds at a steep foot (circle ROI, 320x240, both feet at the angle)")
    print(format_table(["L", "variant", "min det", "folded px"], rows))


# -- pictures ---------------------------------------------------------------------------------


def _demo_step(theta, shape=(480, 640)):
    """The demo ball's step with L leaving its ROI at ``theta`` degrees (outward bulge)."""
    from rgbnwarp.apps.demo import demo_sketch
    from rgbnwarp.sketch import Sketch, Step

    sk = demo_sketch(shape)
    st = sk.steps[0]
    roi = cv.resample(st.roi, 1.0, closed=True)
    c = roi.mean(axis=0)
    # the moving arc is the ball's right silhouette: its ends, as polar angles about the ROI's centroid
    top, bottom = st.roi[0], st.roi[40]
    phi = [math.atan2(*(p - c)[::-1]) for p in (top, bottom)]
    L, _ = steep_l(roi, phi[0], phi[1], theta, theta, outward=True, depth=0.25, lead=0.1)
    return Sketch(steps=[Step(st.roi, L, fixed=st.fixed)], light=sk.light), L


def _heat(det, region, x0, y0, curves, drawn, zoom=1):
    import cv2

    H, W = det.shape
    col = np.full((H, W, 3), 40, np.uint8)
    d = np.clip(det, -1, 3)
    g = (60 + 195 * np.clip(d, 0, 1)).astype(np.uint8)
    img = np.stack([g, g, g], axis=-1)
    hi = d > 1
    img[hi, 0] = (255 - 80 * np.clip(d[hi] - 1, 0, 2)).astype(np.uint8)  # BGR: less blue = yellow
    img[det <= 0] = (255, 0, 255)
    col[region] = img[region]
    big = cv2.resize(col, (W * zoom, H * zoom), interpolation=cv2.INTER_NEAREST)
    for curve, colour in ((curves.fixed_arc, (0, 170, 0)), (drawn, (0, 0, 255)), (curves.target, (255, 90, 0))):
        q = np.round((np.asarray(curve) - (x0, y0) + 0.5) * zoom - 0.5).astype(np.int32)
        cv2.polylines(big, [q], False, colour, 1, cv2.LINE_AA)
    return big


def pictures(args):
    import cv2

    import rgbnwarp.constraints as C
    from rgbnwarp import warp as P
    from rgbnwarp.io.colour import linear_to_srgb8
    from rgbnwarp.apps.demo import render_scene

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    shape = (480, 640)
    scene, _ = render_scene(shape)
    original = C.build_constraints
    for theta in (105, 120):
        sketch, drawn = _demo_step(theta, shape)
        for tag, blend in (("paper", False), ("blended", True)):
            C.build_constraints = functools.partial(original, blend_feet=blend)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = P.warp(scene, sketch)
                    cons = C.build_constraints(sketch.steps[0], shape)
            finally:
                C.build_constraints = original
            md, nf, det, (x0, y0) = _folds(cons)
            rep = res.report["steps"][0]
            print(f"demo, L at {theta} degrees, {tag}: report min det {res.report['min_det']:.3f}, folded px "
                  f"{res.report['folded_pixels']}; feet blends {[round(f['blend_px'], 1) for f in rep['feet']]} px, "
                  f"outline moved {[round(f['departure_px'], 1) for f in rep['feet']]} px")
            rgb = linear_to_srgb8(np.clip(res.result, 0, 1))[..., ::-1]
            cv2.imwrite(str(out / f"feet_{theta}_result_{tag}.png"), rgb)
            H, W = det.shape
            region = cons.target_region[y0:y0 + H, x0:x0 + W]
            cv2.imwrite(str(out / f"feet_{theta}_det_{tag}.png"), _heat(det, region, x0, y0, cons.curves, drawn))
            for k, foot in enumerate(cons.curves.target[[0, -1]]):
                fx, fy = int(round(foot[0])), int(round(foot[1]))
                r = 40
                ys, xs = slice(max(fy - r, 0), fy + r), slice(max(fx - r, 0), fx + r)
                cv2.imwrite(str(out / f"feet_{theta}_result_{tag}_zoom{k}.png"),
                            cv2.resize(rgb[ys, xs], None, fx=6, fy=6, interpolation=cv2.INTER_NEAREST))
                big = _heat(det, region, x0, y0, cons.curves, drawn, zoom=6)
                zy, zx = (fy - y0) * 6, (fx - x0) * 6
                cv2.imwrite(str(out / f"feet_{theta}_det_{tag}_zoom{k}.png"),
                            big[max(zy - 6 * r, 0):zy + 6 * r, max(zx - 6 * r, 0):zx + 6 * r])
    print(f"pictures in {out}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=150)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    causes(args)
    sweep(args)
    family(args)
    cost(args)
    if args.out:
        pictures(args)


if __name__ == "__main__":
    main()
