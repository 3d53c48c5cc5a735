"""Soft outlines and the uncovered area Γ (issue 25, items 2 and 3), measured.

Tables
------
1. **The band around a new silhouette** against rendered 3-D truth
   (``tests/outline_scenes.py``: a Blinn–Phong ellipsoid on a textured backdrop, with and
   without its contact shadow, rendered 4x4 supersampled, before and after the edit; the
   edit is a closed L, the ROI drawn ``margin`` px from the object's outline): mean absolute
   error (linear) over the pixels within 2.5 px of the true new outline, for the hard
   composite (``outline=0``, what rgbnwarp did before), the soft one (the default) and a
   thin-plate-spline colour warp of the same constraint samples with the picture's border
   pinned (SciPy ``RBFInterpolator(kernel="thin_plate_spline")``, then bilinear sampling);
   colour-only pictures (the relit ones differ from them by the depth model inside the
   object, not at the outline).
2. **Γ against a known background**: the same object over a rendered backdrop and over
   real photographed backgrounds (DiLiGenT ``ball_full16``: its cloth and table, the mean
   of the 12 photos), squeezed; per fill method: Γ's error against the true background
   over a flat fill's (the mean of the background around Γ), its grain (std of what a
   Gaussian of sigma 1 px takes off) and its chroma grain (the same on R − G and
   B − (R + G)/2) over the surrounding background's, the smallest value of every output
   array, and the fill's time (median of ``--repeat``). Beside the error: the structure
   error (the same with the grain under 1.5 px taken off both pictures) and, on the rendered
   backdrops, the ideal's (the true background's structure with another draw of its grain:
   what the best fill that is as grainy as its surroundings scores, since no fill can know
   the grain pixel by pixel).
3. **DiLiGenT objects squeezed** (pot1 as in issue 25, cat, ball): Γ's mean against the
   background around it, its chroma grain, and the negative or non-finite values of every
   output array; and the width of the photo's own edge (10-90 % rise across the outline)
   beside the new outline's, hard, soft and TPS (``ball_full16`` squeezed).

``--pictures DIR`` writes the zooms (8x on the outline, 4x on Γ) of the rendered truth, the
hard and soft composites and the TPS warp, and of the photos.

Run:  .venv/bin/python benchmarks/outline.py [--data DIR] [--repeat N] [--pictures DIR] [--quick] [--tables 1,2,3]

Timings are wall-clock medians on whatever machine runs it (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE.parent / "src"))

import outline_scenes as OS  # noqa: E402
from _common import data_folder  # noqa: E402

from rgbnwarp import constraints as CV  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.io.colour import linear_to_srgb8
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.sketch import Sketch, Step  # noqa: E402

warnings.simplefilter("ignore")
FILLS = ("membrane", "telea", "ns")


# -- the thin-plate-spline peer --------------------------------------------------------------


def tps_warp(picture, step, shape, border=32):
    """The colour warp of the same edit by a thin-plate spline: the inverse map through the
    step's constraint samples (L's to the moving arc's, the fixed arc's to themselves) and
    ``border`` points along each side of the picture pinned, sampled bilinearly."""
    from scipy.interpolate import RBFInterpolator

    h, w = shape
    cons = CV.build_constraints(step, shape)
    t = np.linspace(0, 1, border, endpoint=False)
    edge = np.concatenate([np.stack([t * (w - 1), 0 * t], 1), np.stack([(w - 1) + 0 * t, t * (h - 1)], 1),
                           np.stack([(1 - t) * (w - 1), (h - 1) + 0 * t], 1),
                           np.stack([0 * t, (1 - t) * (h - 1)], 1)])
    src = np.concatenate([cons.points, cons.fixed, edge])
    dst = np.concatenate([cons.sources, cons.fixed, edge])
    f = RBFInterpolator(src, dst - src, kernel="thin_plate_spline")
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d = f(np.stack([xx.ravel(), yy.ravel()], 1)).reshape(h, w, 2)
    return cv2.remap(np.ascontiguousarray(picture, np.float32), (xx + d[..., 0]).astype(np.float32),
                     (yy + d[..., 1]).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


# -- measures -----------------------------------------------------------------------------


def highpass(a):
    return a - cv2.GaussianBlur(a, (0, 0), 1.0)


def opponent(a):
    a = np.asarray(a, np.float64)
    return np.stack([a[..., 0] - a[..., 1], a[..., 2] - 0.5 * (a[..., 0] + a[..., 1])], axis=-1)


def grain(a, where):
    """Mean over channels of the std of ``a``'s high-pass over ``where``."""
    a = np.asarray(a, np.float64)
    return float(np.mean([highpass(a[..., k])[where].std() for k in range(a.shape[2])]))


#: Scale (px) below which a background counts as grain in the structure error.
STRUCTURE_SIGMA = 1.5


def ideal_ratio(truth, other, res, picture, mask):
    """Error over a flat fill's of the best fill that keeps the background's grain: the true
    background's structure with the grain of another draw of the same backdrop (``other``)."""
    G = np.asarray(res.uncovered)
    cov = np.asarray(res.coverage)
    dil = lambda m, k: cv2.dilate(m.astype(np.uint8), np.ones((k, k), np.uint8)) > 0  # noqa: E731
    ring = dil(G, 25) & ~dil(G, 5) & ~(cov > 0) & ~mask
    flat = np.asarray(picture, np.float64)[ring].mean(axis=0)
    t = np.asarray(truth, np.float64)[G]
    return float(np.abs(np.asarray(other, np.float64)[G] - t).mean() / np.abs(flat - t).mean())


def gamma_stats(res, picture, mask, truth=None):
    """Γ's figures: error over a flat fill's (with ``truth``), grain and chroma grain over
    the background around Γ's. ``picture`` is the input, ``mask`` the object's."""
    G = np.asarray(res.uncovered)
    cov = np.asarray(res.coverage)
    dil = lambda m, k: cv2.dilate(m.astype(np.uint8), np.ones((k, k), np.uint8)) > 0  # noqa: E731
    ring = dil(G, 25) & ~dil(G, 5) & ~(cov > 0) & ~mask
    inner = (cv2.erode(G.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0) & (cov == 0)
    out = {"gamma_px": int(G.sum())}
    result = np.asarray(res.result, np.float64)
    if truth is not None:
        flat = picture[ring].mean(axis=0)
        out["error_ratio"] = float(np.abs(result - truth)[G].mean() / np.abs(flat - truth[G]).mean())
        # the same with the grain taken off both (a Gaussian of STRUCTURE_SIGMA px): a fill
        # cannot know the background's grain pixel by pixel, only its structure and its level
        low = lambda a: np.stack([cv2.GaussianBlur(np.asarray(a, np.float64)[..., k], (0, 0), STRUCTURE_SIGMA)  # noqa: E731
                                  for k in range(a.shape[2])], axis=-1)
        lt = low(truth)[G]
        out["structure_ratio"] = float(np.abs(low(result)[G] - lt).mean() / np.abs(flat - lt).mean())
    out["noise_ratio"] = grain(result, inner) / grain(picture, ring)
    out["chroma_ratio"] = grain(opponent(result), inner) / grain(opponent(picture), ring)
    out["mean"] = float(result[G].mean())
    out["ring_mean"] = float(np.asarray(picture, np.float64)[ring].mean())
    return out


def outputs_min(res):
    """The smallest value among the output arrays that hold light or masks (result,
    colour warp, albedo, seam, coverage, the split's ratios) and the count of non-finite
    values in every output array."""
    lo, bad = np.inf, 0
    for name in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "coverage", "residue_split"):
        a = getattr(res, name)
        if a is None:
            continue
        a = np.asarray(a, np.float64)
        bad += int((~np.isfinite(a)).sum())
        if name in ("result", "color_warp", "warped_albedo", "seam", "coverage"):
            lo = min(lo, float(a.min()))
        elif name == "residue_split":
            lo = min(lo, float(a[..., :9].min()))
    return lo, bad


def timed_fill(fn, repeat):
    times, res = [], None
    for _ in range(repeat):
        res = fn()
        times.append(res.report["seconds"].get("fill", 0.0))
    return statistics.median(times), res


# -- table 1: the band around the new silhouette -------------------------------------------


EDITS = [("stretch x1.2", 1.2, 1.0, "keep"), ("squeeze x0.8", 0.8, 1.0, "keep"),
         ("shrink 0.85", 0.85, 0.85, "scale"), ("grow 1.15", 1.15, 1.15, "scale")]


def band_table(quick, pictures):
    shape, centre, r = (240, 320), (160.0, 120.0), 60.0
    bg = OS.backdrop(shape)
    print("\n1. Mean abs error (x1e-3, linear) within 2.5 px of the new outline, against the "
          "rendered truth (colour-only pictures); ROI: px from the object's outline; the last two "
          "columns split soft/TPS into the band's half inside the new outline (the field's "
          "interior) and outside it (the composite's)")
    print(f"{'edit':14s} {'shadow':6s} {'ROI':>5s} {'hard':>7s} {'soft':>7s} {'TPS':>7s} "
          f"{'soft/TPS':>8s} {'hard/TPS':>8s} {'in':>6s} {'out':>6s}")
    rows = []
    margins = (0.0,) if quick else (-1.0, 0.0, 1.5, 4.0)
    for name, sx, sy, depth in EDITS:
        for shadow in (False, True):
            for margin in margins:
                src, truth, sketch, cover = _scene(bg, centre, r, sx, sy, margin, depth, shadow)
                band = OS.band(shape, centre, sx * r, sy * r)
                hard = warp(src.shaded, sketch, outline=0.0)
                soft = warp(src.shaded, sketch)
                tps = tps_warp(src.shaded, sketch.steps[0], shape)

                def err(p, where=band):
                    return float(np.abs(np.asarray(p) - truth.shaded)[where].mean())

                e = [err(p) for p in (hard.result, soft.result, tps)]
                half = [err(soft.result, band & m) / err(tps, band & m) for m in (cover > 0.5, cover <= 0.5)]
                rows.append((name, shadow, margin, *e, *half))
                print(f"{name:14s} {'yes' if shadow else 'no':6s} {margin:+5.1f} {e[0]*1e3:7.2f} "
                      f"{e[1]*1e3:7.2f} {e[2]*1e3:7.2f} {e[1]/e[2]:8.2f} {e[0]/e[2]:8.2f} "
                      f"{half[0]:6.2f} {half[1]:6.2f}")
                if pictures and margin == 0.0 and shadow:
                    relit = warp(src, sketch, lighting=OS.LIGHT)
                    _zoom_outline(pictures / f"outline_{name.split()[0]}.png", centre,
                                  (sx * r, sy * r),
                                  [truth.shaded, hard.result, soft.result, relit.result, tps],
                                  ["truth", "before (hard)", "now, colour only", "now, relit", "TPS"])
    ratios = [row[4] / row[5] for row in rows]
    outer = [row[7] for row in rows]
    print(f"soft/TPS: median {np.median(ratios):.2f}, worst {max(ratios):.2f} (outside the new "
          f"outline: median {np.median(outer):.2f}, worst {max(outer):.2f}); "
          f"hard/TPS: median {np.median([row[3] / row[5] for row in rows]):.2f}")
    return rows


def _scene(bg, centre, r, sx, sy, margin, depth, shadow):
    render = OS.render
    try:
        OS.render = lambda b, c, a, **k: render(b, c, a, shadow=shadow)
        src, truth, sketch, cover = OS.edit(bg, centre, r, sx, sy, margin=margin, depth=depth)
    finally:
        OS.render = render
    return src, truth, sketch, cover


# -- table 2: Γ against known backgrounds ----------------------------------------------------


def photo_backgrounds(data):
    """Crops of the mean of DiLiGenT ball_full16's photos (its cloth and its table), scaled to
    a mean of 0.25 (linear)."""
    if data is None or not (data / "ball_full16").is_dir():
        return {}
    frames = sorted((data / "ball_full16").glob("[0-9][0-9][0-9].png"))
    stack = np.mean([cv2.imread(str(f), cv2.IMREAD_UNCHANGED)[..., ::-1].astype(np.float64) / 65535
                     for f in frames], axis=0)
    out = {}
    for name, (r0, c0) in (("photo: cloth", (20, 20)), ("photo: table", (330, 380)),
                           ("photo: table edge", (200, 400))):
        crop = stack[r0:r0 + 160, c0:c0 + 200]
        out[name] = (crop * (0.25 / crop.mean())).astype(np.float32)
    return out


def gamma_table(data, repeat, quick, pictures):
    print("\n2. Γ against a known background (an ellipsoid squeezed to 0.8 of its width, its "
          "contact shadow inside the ROI; relit)")
    print("   error/flat: mean abs error over Γ against the true background, over a flat fill's; "
          f"structure: the same with the grain (under {STRUCTURE_SIGMA} px) taken off both; ideal: "
          "error/flat of the true background's structure with another draw of its grain (the best a "
          "fill as grainy as its surroundings can do; rendered backdrops only)")
    print(f"{'background':18s} {'fill':9s} {'error/flat':>10s} {'structure':>9s} {'ideal':>6s} {'grain':>6s} "
          f"{'chroma':>7s} {'min out':>8s} {'non-finite':>10s} {'fill ms':>8s}")
    backgrounds = {"rendered": OS.backdrop((160, 200)),
                   "rendered, 3% grain": OS.backdrop((160, 200), texture=0.03)}
    others = {"rendered": OS.backdrop((160, 200), seed=4),
              "rendered, 3% grain": OS.backdrop((160, 200), seed=4, texture=0.03)}
    backgrounds.update(photo_backgrounds(data))
    rows = []
    for bname, bg in backgrounds.items():
        centre, r = (100.0, 80.0), 40.0
        src, truth, sketch, _ = OS.edit(bg, centre, r, 0.8, 1.0, margin=8.0)
        for fill in FILLS:
            ms, res = timed_fill(lambda: warp(src, sketch, lighting=OS.LIGHT, fill=fill), repeat)
            st = gamma_stats(res, src.shaded, src.mask, truth.shaded)
            if bname in others:
                st["ideal_ratio"] = ideal_ratio(truth.shaded, others[bname], res, src.shaded, src.mask)
            lo, bad = outputs_min(res)
            rows.append((bname, fill, st, lo, bad, ms))
            ideal = f"{st['ideal_ratio']:6.2f}" if "ideal_ratio" in st else f"{'-':>6s}"
            print(f"{bname:18s} {fill:9s} {st['error_ratio']:10.2f} {st['structure_ratio']:9.2f} {ideal} "
                  f"{st['noise_ratio']:6.2f} {st['chroma_ratio']:7.2f} {lo:8.4f} {bad:10d} {ms*1e3:8.1f}")
            if pictures and fill == "membrane":
                tel = warp(src, sketch, lighting=OS.LIGHT, fill="telea", outline=0.0)
                tps = tps_warp(src.shaded, sketch.steps[0], src.shape)
                _zoom_gamma(pictures / f"gamma_{bname.replace(':', '').replace(',', '').replace('%', '').replace(' ', '_')}.png",
                            res.uncovered, [truth.shaded, tel.result, res.result, tps],
                            ["truth", "before (hard, telea)", "now (membrane)", "TPS"])
        if quick:
            break
    return rows


# -- table 3: DiLiGenT objects ---------------------------------------------------------------


def diligent(data, photo_of):
    from light_diligent import load_photo

    from rgbnwarp.sketch import load as load_sketch

    for obj, photo in photo_of:
        folder = data / obj
        if not folder.is_dir():
            continue
        albedo, normals, radiance, sat, _ = load_photo(folder, photo)
        mask = np.linalg.norm(normals, axis=-1) > 0
        rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32),
                         np.clip(radiance, 0, None).astype(np.float32), mask, saturated=sat)
        strokes = load_sketch(HERE / "sketches" / f"{obj}_{photo}.json").light \
            if (HERE / "sketches" / f"{obj}_{photo}.json").is_file() else None
        yield obj, photo, rgbn, strokes


def squeeze_sketch(mask, light, pad=8, sx=0.9):
    """A closed ROI ``pad`` px outside the object's outline and L: the ROI squeezed to ``sx``
    of its width about the object's centre (issue 25's pot)."""
    m = cv2.dilate(mask.astype(np.uint8), np.ones((2 * pad + 1, 2 * pad + 1), np.uint8))
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=len).reshape(-1, 2).astype(np.float64)[::3]
    cx = c[:, 0].mean()
    L = c.copy()
    L[:, 0] = cx + sx * (c[:, 0] - cx)
    return Sketch(steps=[Step(roi=c, target=np.vstack([L, L[:1]]))], light=light)


def diligent_table(data, quick, pictures):
    print("\n3. DiLiGenT objects squeezed to 0.9 of their width (ROI 8 px outside the mask; "
          "relit): Γ's mean against the background around it, its grain and chroma grain over "
          "that background's, the smallest value and non-finite count of the output arrays")
    print(f"{'object':8s} {'fill':9s} {'Γ px':>6s} {'Γ mean':>8s} {'around':>8s} {'grain':>6s} "
          f"{'chroma':>7s} {'min out':>9s} {'negative result px':>18s} {'non-finite':>10s}")
    todo = [("pot1", "020"), ("cat", "001"), ("ball", "044")][:1 if quick else 3]
    for obj, photo, rgbn, strokes in diligent(data, todo):
        sketch = squeeze_sketch(rgbn.mask, strokes)
        for fill in FILLS:
            res = warp(rgbn, sketch, fill=fill)
            st = gamma_stats(res, rgbn.shaded, rgbn.mask)
            lo, bad = outputs_min(res)
            neg = int((np.asarray(res.result) < 0).any(axis=2).sum())
            print(f"{obj:8s} {fill:9s} {st['gamma_px']:6d} {st['mean']:8.5f} {st['ring_mean']:8.5f} "
                  f"{st['noise_ratio']:6.2f} {st['chroma_ratio']:7.2f} {lo:9.5f} {neg:18d} {bad:10d}")
            if pictures and fill == "membrane":
                hard = warp(rgbn, sketch, outline=0.0, fill="telea")
                colour = warp(rgbn, sketch, relight=False)
                tps = tps_warp(rgbn.shaded, sketch.steps[0], rgbn.shape)
                gain = 0.25 / max(float(rgbn.shaded[rgbn.mask].mean()), 1e-6)
                _zoom_gamma(pictures / f"gamma_{obj}.png", res.uncovered,
                            [rgbn.shaded, hard.result, colour.result, res.result, tps],
                            ["input", "before (hard, telea)", "now, colour only", "now, relit", "TPS"],
                            gain=gain, zoom=3)
    edge_table(data, pictures)


def edge_width(picture, curve, closed=True, inward=None, lo=0.1, hi=0.9, reach=6.0):
    """Median 10-90 % rise width (px) across a closed outline: luminance profiles sampled
    along the normals of ``curve`` (bilinear, 0.25 px steps), normalised between their two
    ends; profiles whose ends differ by less than 30 % of the largest are left out."""
    y = np.asarray(picture, np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    c = np.asarray(curve, np.float64)
    tang = np.roll(c, -1, 0) - np.roll(c, 1, 0)
    nrm = np.stack([tang[:, 1], -tang[:, 0]], 1)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    centre = c.mean(axis=0)
    nrm[np.sum((c - centre) * nrm, axis=1) < 0] *= -1  # outward
    s = np.arange(-reach, reach + 1e-9, 0.25)
    pts = c[:, None, :] + s[None, :, None] * nrm[:, None, :]
    prof = cv2.remap(y.astype(np.float32), pts[..., 0].astype(np.float32),
                     pts[..., 1].astype(np.float32), cv2.INTER_LINEAR)
    a, b = prof[:, :4].mean(axis=1), prof[:, -4:].mean(axis=1)
    keep = np.abs(a - b) > 0.3 * np.abs(a - b).max()
    widths = []
    for p, pa, pb in zip(prof[keep], a[keep], b[keep]):
        t = (p - pb) / (pa - pb)  # 1 inside, 0 outside
        i_hi = np.flatnonzero(t >= hi)
        i_lo = np.flatnonzero(t <= lo)
        if i_hi.size and i_lo.size:
            widths.append((i_lo.min() - i_hi[i_hi < i_lo.min()].max()) * 0.25
                          if (i_hi < i_lo.min()).any() else np.nan)
    return float(np.nanmedian(widths)) if widths else float("nan")


def edge_table(data, pictures):
    """The photo's own edge width beside the new outline's (ball_full16, squeezed)."""
    if data is None or not (data / "ball_full16").is_dir():
        return
    for obj, photo, rgbn, strokes in diligent(data, [("ball_full16", "008")]):
        ys, xs = np.nonzero(rgbn.mask)
        cx, cy = xs.mean(), ys.mean()
        r = 0.5 * (np.ptp(xs) + np.ptp(ys)) / 2 + 0.5
        old = OS.ellipse((cx, cy), r, r, n=720)
        new = OS.ellipse((cx, cy), 0.85 * r, r, n=720)
        sketch = Sketch(steps=[Step(roi=OS.ellipse((cx, cy), r, r), target=np.vstack(
            [OS.ellipse((cx, cy), 0.85 * r, r)] * 1 + [OS.ellipse((cx, cy), 0.85 * r, r)[:1]]))],
            light=strokes)
        hard = warp(rgbn.shaded, sketch, outline=0.0)
        soft = warp(rgbn.shaded, sketch)
        tps = tps_warp(rgbn.shaded, sketch.steps[0], rgbn.shape)
        print(f"\n   edge 10-90 % width (px, median over the outline; {obj} {photo}, its outline "
              f"squeezed to 0.85 of its width with the ROI on it): photo's own "
              f"{edge_width(rgbn.shaded, old):.2f}, hard {edge_width(hard.result, new):.2f}, "
              f"soft {edge_width(soft.result, new):.2f}, TPS {edge_width(tps, new):.2f}")
        if pictures:
            gain = 0.3 / float(rgbn.shaded[rgbn.mask].mean())
            relit = warp(rgbn, sketch) if strokes is not None else soft
            _zoom_outline(pictures / "outline_ball_full16.png", (cx, cy), (0.85 * r, r),
                          [rgbn.shaded, hard.result, soft.result, relit.result, tps],
                          ["photo", "before (hard)", "now, colour only", "now, relit", "TPS"],
                          gain=gain, angles=(0, 135), first=(r, r))


# -- pictures ------------------------------------------------------------------------------


def _label(tile, text):
    head = np.full((18, tile.shape[1], 3), 32, np.uint8)
    cv2.putText(head, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (235, 235, 235), 1, cv2.LINE_AA)
    return np.concatenate([head, tile], axis=0)


def _zoom_outline(path, centre, axes, pictures, titles, gain=1.0, angles=(-40, 160), first=None):
    """8x zooms (24 px squares) on the outline at two angles, one column per picture."""
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = []
    for k, (pic, title) in enumerate(zip(pictures, titles)):
        ax = first if (first is not None and k == 0) else axes
        tiles = []
        for ang in angles:
            t = np.radians(ang)
            x, y = int(round(centre[0] + ax[0] * np.cos(t))), int(round(centre[1] + ax[1] * np.sin(t)))
            crop = np.asarray(pic)[y - 12:y + 12, x - 12:x + 12] * gain
            tiles.append(cv2.resize(linear_to_srgb8(np.clip(crop, 0, 1)), None, fx=8, fy=8,
                                    interpolation=cv2.INTER_NEAREST))
        cols.append(_label(np.concatenate(tiles, axis=0), title))
        cols.append(np.full((cols[-1].shape[0], 4, 3), 255, np.uint8))
    cv2.imwrite(str(path), np.concatenate(cols[:-1], axis=1)[:, :, ::-1])
    print(f"   wrote {path}")


def _zoom_gamma(path, gamma, pictures, titles, gain=1.0, zoom=4):
    """Zooms on Γ's bounding box (plus 6 px), one column per picture, Γ's outline marked on
    the first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    g = np.asarray(gamma)
    ys, xs = np.nonzero(g)
    r0, r1 = max(ys.min() - 6, 0), min(ys.max() + 7, g.shape[0])
    c0, c1 = max(xs.min() - 6, 0), min(xs.max() + 7, g.shape[1])
    # the right half of Γ's box (its whole width on a small Γ)
    if c1 - c0 > 120:
        c0 = max(c1 - 120, 0)
    cols = []
    for k, (pic, title) in enumerate(zip(pictures, titles)):
        crop = linear_to_srgb8(np.clip(np.asarray(pic)[r0:r1, c0:c1] * gain, 0, 1)).copy()
        if k == 0:
            edge = cv2.morphologyEx(g[r0:r1, c0:c1].astype(np.uint8), cv2.MORPH_GRADIENT,
                                    np.ones((3, 3), np.uint8)) > 0
            crop[edge] = (255, 40, 40)
        tile = cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
        cols.append(_label(tile, title))
        cols.append(np.full((cols[-1].shape[0], 4, 3), 255, np.uint8))
    cv2.imwrite(str(path), np.concatenate(cols[:-1], axis=1)[:, :, ::-1])
    print(f"   wrote {path}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="folder holding the DiLiGenT objects (ball_full16/, pot1/, ...)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--pictures", type=Path, help="write the zooms into this folder")
    ap.add_argument("--quick", action="store_true", help="one case of each table")
    ap.add_argument("--tables", default="1,2,3", help="which tables to print (comma-separated, default all)")
    args = ap.parse_args(argv)
    tables = {t.strip() for t in args.tables.split(",")}
    try:
        data = data_folder(args.data)
    except SystemExit:
        data = None
        print("(no DiLiGenT data: tables 2's photos and 3 are left out)")
    t = time.perf_counter()
    if "1" in tables:
        band_table(args.quick, args.pictures)
    if "2" in tables:
        gamma_table(data, args.repeat, args.quick, args.pictures)
    if data is not None and "3" in tables:
        diligent_table(data, args.quick, args.pictures)
    print(f"\n({time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    main()
