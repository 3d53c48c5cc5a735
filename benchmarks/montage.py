"""Before/after montages of sketched edits on real photos (DiLiGenT), beside a thin-plate-spline peer.

Each case is a sketch in ``benchmarks/sketches/<case>.json`` (one warping step drawn on the
photo, and the light strokes of that photo's ``<object>_<photo>.json``), run on the photo's
RGBN image as :mod:`light_diligent` loads it (the photo divided by its light's intensity, the
ground-truth normals, the least-squares albedo clamped at 0, the mask). The light comes from
the strokes, as ``rgbnwarp warp`` estimates it. Per case the montage has one row of

    input | colour-only warp | relit warp | thin-plate-spline colour warp (the peer)

and one row of 4x zooms (nearest neighbour) of the same four pictures: around the middle of
the new outline L, then around the uncovered area Γ. The peer is a thin-plate spline
(SciPy ``RBFInterpolator(kernel="thin_plate_spline")``) fitted to the same correspondences as
the field (the value samples on L read the moving arc, the fixed arc's samples stay, and so
does a ring of samples on the picture's border), applied as an inverse map to the shaded
photo with bilinear interpolation: what a user of a plain warp tool would get.

Figures per case (linear values; "white" is the input's 99.9th percentile of the largest
channel over the mask):

- blown-out pixels: in Λ, relit at least 0.7 of white and brighter than the colour-only warp
  by at least 0.15 of white (largest channel);
- Γ: the mean and the noise (standard deviation of the picture less its 5x5 box blur; luma
  and chroma) of the relit result over Γ, against the same over a 6 px ring around Γ outside
  Λ and Γ;
- negative values: the count of values below 0 in the relit result, the colour-only warp,
  the warped albedo and the peer;
- the band along L (pixels within 2.5 px of L, inside the picture): mean |relit - peer| and
  mean |colour-only - peer| (how far the edit's outline is from the smooth warp's), and the
  edge hardness: the 95th percentile of the gradient magnitude across the band over the same
  on the input's own silhouette (mask edge, +-2.5 px); above 1 the new outline is harder
  than the photo's edges.

Options of :class:`rgbnwarp.warp.WarpOptions` pass through generically: ``--opt KEY=VALUE``
(repeatable; the value is read as JSON where it parses, else as a string), e.g. ``--opt
depth=scale --opt fill=ns``.

    .venv/bin/python benchmarks/montage.py [--data DIR] [--out DIR] [--opt KEY=VALUE ...]
        [--docs docs/montage.png] [CASE ...]

Writes ``<out>/<case>.png`` (default out: ``montage-out/`` in the working directory) and, with
``--docs``, a small picture for the README (< 300 KB): per case the four pictures cropped around
the edit, the cases two by two.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from light_diligent import data_folder, load_photo  # noqa: E402

from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.constraints import build_constraints  # noqa: E402
from rgbnwarp.errors import RGBNWarpWarning  # noqa: E402
from rgbnwarp.warp.options import WarpOptions  # noqa: E402
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import load as load_sketch  # noqa: E402

#: case -> (object, photo, what the edit is)
CASES = {
    "cat_belly_down": ("cat", "010", "a belly pushed down over a crease"),
    "cat_head_bulge": ("cat", "010", "a head bulged outward"),
    "pot1_squeeze": ("pot1", "010", "a pot squeezed (its bottom pulled up)"),
    "ball_squash": ("ball", "044", "a ball squashed from the top (side light)"),
}
ZOOM = 4  # zoom factor of the detail row
BAND_PX = 2.5


def parse_opts(items):
    """``KEY=VALUE`` strings to WarpOptions keywords (VALUE as JSON where it parses)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            sys.exit(f"--opt {item!r}: needs KEY=VALUE, e.g. --opt depth=scale")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
        if isinstance(out[key.strip()], list):
            out[key.strip()] = tuple(out[key.strip()])
    return out


def load_case(data, case):
    obj, photo, _ = CASES[case]
    albedo, normals, radiance, saturated, _ = load_photo(data / obj, photo)
    mask = np.linalg.norm(normals, axis=-1) > 0
    rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32), radiance.astype(np.float32),
                     mask, saturated=saturated)
    return rgbn, load_sketch(HERE / "sketches" / f"{case}.json")


def tps_peer(image, sketch, shape):
    """The thin-plate-spline colour warp of the sketch's steps (inverse maps, one per step)."""
    from scipy.interpolate import RBFInterpolator

    h, w = shape
    out = np.asarray(image, np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    grid = np.stack([xx.ravel(), yy.ravel()], axis=1)
    for step in sketch.steps:
        cons = build_constraints(step, shape)
        # the picture's border stays where it is (a plain warp tool pins its corners and edges)
        t = np.linspace(0.0, 1.0, 17)
        border = np.concatenate([np.stack([t * (w - 1), np.zeros_like(t)], 1),
                                 np.stack([t * (w - 1), np.full_like(t, h - 1)], 1),
                                 np.stack([np.zeros_like(t), t * (h - 1)], 1),
                                 np.stack([np.full_like(t, w - 1), t * (h - 1)], 1)])
        centres = np.concatenate([cons.points, cons.fixed, border])
        values = np.concatenate([cons.displacements, np.zeros((len(cons.fixed) + len(border), 2))])
        centres, keep = np.unique(np.round(centres, 6), axis=0, return_index=True)
        values = values[keep]
        field = RBFInterpolator(centres, values, kernel="thin_plate_spline", smoothing=1e-6)(grid)
        map_x = (grid[:, 0] + field[:, 0]).reshape(h, w).astype(np.float32)
        map_y = (grid[:, 1] + field[:, 1]).reshape(h, w).astype(np.float32)
        out = cv2.remap(out, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out


def _luma(img):
    return img @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def _noise(img, where):
    """Std of the luma and of the chroma (RGB less luma) of ``img`` less its 5x5 box blur, over ``where``."""
    if not where.any():
        return float("nan"), float("nan")
    hp = img - cv2.blur(img, (5, 5))
    luma = _luma(hp)
    chroma = hp - luma[..., None]
    return float(luma[where].std()), float(np.sqrt((chroma[where] ** 2).sum(-1).mean()))


def _band(polyline, shape, radius):
    """Pixels whose centre is within ``radius`` of the polyline."""
    img = np.zeros(shape, np.uint8)
    pts = np.round(np.asarray(polyline) * 16).astype(np.int32)
    cv2.polylines(img, [pts], False, 255, thickness=max(1, int(round(2 * radius))), lineType=cv2.LINE_8, shift=4)
    return img > 0


def figures(rgbn, res, peer, sketch):
    """The case's figures (module docs)."""
    mask = rgbn.mask
    white = float(np.percentile(rgbn.shaded[mask].max(-1), 99.9))
    shape = rgbn.shape
    cons = build_constraints(sketch.steps[0], shape)
    lam = cons.target_region
    relit, colour = np.asarray(res.result), np.asarray(res.color_warp)
    gain = (relit - colour).max(-1)
    blown = lam & (relit.max(-1) >= 0.7 * white) & (gain >= 0.15 * white)
    gamma = np.asarray(res.uncovered, bool)
    ring = cv2.dilate(gamma.astype(np.uint8), np.ones((13, 13), np.uint8)) > 0
    ring &= ~gamma & ~lam
    f = {"white": white, "blown_px": int(blown.sum()),
         "relit_minus_colour_max": float(gain[lam].max()) / white if lam.any() else float("nan"),
         "gamma_px": int(gamma.sum())}
    for name, img in (("relit", relit), ("colour", colour), ("peer", peer)):
        f[f"gamma_mean_{name}"] = float(_luma(img)[gamma].mean()) if gamma.any() else float("nan")
        f[f"gamma_noise_{name}"] = _noise(img, gamma)
    f["ring_mean"] = float(_luma(relit)[ring].mean()) if ring.any() else float("nan")
    f["ring_noise"] = _noise(relit, ring)
    f["negative"] = {name: int((np.asarray(arr) < 0).sum()) for name, arr in
                     (("relit", relit), ("colour", colour), ("albedo", res.warped_albedo), ("peer", peer))}
    band = _band(cons.curves.target, shape, BAND_PX)
    f["band_px"] = int(band.sum())
    f["band_relit_vs_peer"] = float(np.abs(relit - peer)[band].mean()) / white
    f["band_colour_vs_peer"] = float(np.abs(colour - peer)[band].mean()) / white
    own = (cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8))
           - cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8))) > 0
    own = cv2.dilate(own.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0

    def grad95(img, where):
        g = _luma(img)
        gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8, cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8
        return float(np.percentile(np.hypot(gx, gy)[where], 95)) if where.any() else float("nan")

    ref = grad95(rgbn.shaded, own)
    f["hardness"] = {name: grad95(img, band) / ref for name, img in
                     (("relit", relit), ("colour", colour), ("peer", peer))}
    return f


def to_display(img, white):
    """Linear picture to 8-bit sRGB-ish (gamma 2.2) with ``white`` at 1 (BGR for OpenCV)."""
    v = np.clip(np.asarray(img, np.float32) / white, 0.0, 1.0) ** (1 / 2.2)
    return (v * 255 + 0.5).astype(np.uint8)[..., ::-1]


def _label(tile, text):
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def _zoom(img, centre, side, zoom=ZOOM):
    h, w = img.shape[:2]
    x0 = int(np.clip(round(centre[0]) - side // 2, 0, max(w - side, 0)))
    y0 = int(np.clip(round(centre[1]) - side // 2, 0, max(h - side, 0)))
    crop = img[y0:y0 + side, x0:x0 + side]
    return cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)


def zoom_centres(sketch, res, shape):
    """Where the two zooms look: L at 30 % of its length (where it leaves the object's
    middle), and the pixel of Γ farthest from the rest of the picture (L's middle when
    there is no Γ)."""
    L = build_constraints(sketch.steps[0], shape).curves.target
    at_l = L[int(0.3 * (len(L) - 1))]
    gamma = np.asarray(res.uncovered, bool)
    if not gamma.any():
        return at_l, L[len(L) // 2]
    dist = cv2.distanceTransform(gamma.astype(np.uint8), cv2.DIST_L2, 3)
    r, c = np.unravel_index(np.argmax(dist), dist.shape)
    return at_l, np.array([c, r], float)


def panels(rgbn, res, peer, sketch, f, *, markers=True):
    """The four pictures (display BGR), the input with the ROI and L drawn (and, with
    ``markers``, the zooms' frames), and the zoom centres and side."""
    white = f["white"]
    pics = [to_display(p, white) for p in (rgbn.shaded, res.color_warp, res.result, peer)]
    L = build_constraints(sketch.steps[0], rgbn.shape).curves.target
    at_l, at_g = zoom_centres(sketch, res, rgbn.shape)
    side = max(8, rgbn.shape[1] // (2 * ZOOM))
    drawn = pics[0].copy()
    roi = np.round(np.asarray(sketch.steps[0].roi) * 16).astype(np.int32)
    cv2.polylines(drawn, [roi], True, (255, 200, 0), 1, cv2.LINE_AA, shift=4)
    cv2.polylines(drawn, [np.round(L * 16).astype(np.int32)], False, (0, 200, 255), 1, cv2.LINE_AA, shift=4)
    if markers:
        for c in (at_l, at_g):
            cv2.rectangle(drawn, (int(c[0]) - side // 2, int(c[1]) - side // 2),
                          (int(c[0]) + side // 2, int(c[1]) + side // 2), (255, 255, 255), 1)
    return pics, drawn, (at_l, at_g, side)


NAMES = ["input", "colour-only", "relit", "thin-plate spline"]


def montage(rgbn, res, peer, sketch, f):
    """The case's picture: the four panels, then under each its zooms of L and of Γ."""
    pics, drawn, (at_l, at_g, side) = panels(rgbn, res, peer, sketch, f)
    top, below = [], []
    for k, (pic, name) in enumerate(zip(pics, NAMES)):
        top.append(_label((drawn if k == 0 else pic).copy(), name))
        z1 = _label(_zoom(pic, at_l, side), "L")
        z2 = _label(_zoom(pic, at_g, side), "Gamma" if np.asarray(res.uncovered).any() else "L, middle")
        below.append(np.hstack([z1, np.zeros((z1.shape[0], 2, 3), np.uint8), z2]))
    row1 = np.hstack([np.pad(t, ((0, 0), (0, 4), (0, 0))) for t in top])
    row2 = np.hstack([np.pad(b, ((0, 0), (0, 4 + t.shape[1] - b.shape[1]), (0, 0))) for b, t in zip(below, top)])
    width = max(row1.shape[1], row2.shape[1])

    def pad(row):
        return np.pad(row, ((0, 4), (0, width - row.shape[1]), (0, 0)))

    return np.vstack([pad(row1), pad(row2)])


def docs_row(rgbn, res, peer, sketch, f, side=170):
    """One case for the README's picture: the four panels cropped to a square around the
    edit (the ROI and L, padded by a third) and shown ``side`` px a side, labelled alike."""
    pics, drawn, _ = panels(rgbn, res, peer, sketch, f, markers=False)
    L = build_constraints(sketch.steps[0], rgbn.shape).curves.target
    pts = np.vstack([np.asarray(sketch.steps[0].roi, float), L])
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    half = 0.5 * max(x1 - x0, y1 - y0) * 1.33
    h, w = rgbn.shape
    half = min(half, 0.5 * min(h, w))
    cx = float(np.clip(0.5 * (x0 + x1), half, w - half))
    cy = float(np.clip(0.5 * (y0 + y1), half, h - half))
    box = (int(cx - half), int(cy - half), int(cx + half), int(cy + half))
    tiles = []
    for k, (pic, name) in enumerate(zip(pics, NAMES)):
        img = (drawn if k == 0 else pic)[box[1]:box[3], box[0]:box[2]]
        tile = cv2.resize(img, (side, side), interpolation=cv2.INTER_AREA)
        tiles.append(np.pad(_label(tile, name), ((0, 3), (0, 3), (0, 0))))
    return np.hstack(tiles)


def run(data, cases, out, opts, docs=None):
    out.mkdir(parents=True, exist_ok=True)
    options = WarpOptions(**opts)
    firsts = []
    for case in cases:
        obj, photo, what = CASES[case]
        rgbn, sketch = load_case(data, case)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RGBNWarpWarning)
            res = warp(rgbn, sketch, options)
        peer = tps_peer(rgbn.shaded, sketch, rgbn.shape)
        f = figures(rgbn, res, peer, sketch)
        cv2.imwrite(str(out / f"{case}.png"), montage(rgbn, res, peer, sketch, f))
        firsts.append(docs_row(rgbn, res, peer, sketch, f))
        az, el = res.lighting.azimuth_elevation
        print(f"\n{case}: {what} ({obj} {photo}); light from the strokes: azimuth {az:.1f}, elevation "
              f"{el:.1f} deg, k_s {res.lighting.specular:.3g}, shininess {res.lighting.shininess:.3g}")
        for w in caught:
            print(f"  warning: {' '.join(str(w.message).split())}")
        conf = (res.lighting.diagnostics or {}).get("confidence")
        if conf is not None:
            print(f"  light confidence: {conf.get('level')}")
        print(f"  blown-out px (relit >= 0.7 white and >= 0.15 white above colour-only, in Λ): {f['blown_px']}; "
              f"largest relit - colour-only in Λ: {f['relit_minus_colour_max']:.3f} of white")
        gn = f["gamma_noise_relit"]
        rn = f["ring_noise"]
        if f["gamma_px"]:
            print(f"  Γ: {f['gamma_px']} px; mean luma relit {f['gamma_mean_relit']:.4f} (colour-only "
                  f"{f['gamma_mean_colour']:.4f}, peer {f['gamma_mean_peer']:.4f}) against the ring's "
                  f"{f['ring_mean']:.4f}; "
                  f"noise luma/chroma {gn[0]:.4f}/{gn[1]:.4f} against the ring's {rn[0]:.4f}/{rn[1]:.4f}")
        else:
            print("  Γ: none (the edit uncovers nothing)")
        neg = f["negative"]
        print("  negative values: " + ", ".join(f"{k} {v}" for k, v in neg.items()))
        hd = f["hardness"]
        print(f"  band ±{BAND_PX} px along L ({f['band_px']} px): mean |relit - peer| {f['band_relit_vs_peer']:.4f}, "
              f"|colour-only - peer| {f['band_colour_vs_peer']:.4f} of white; edge hardness (95th pct gradient "
              f"over the photo's own silhouette's) relit {hd['relit']:.2f}, colour-only {hd['colour']:.2f}, "
              f"peer {hd['peer']:.2f}")
        print(f"  wrote {out / (case + '.png')}")
    if docs:
        # the cases two by two (each: four panels around the edit), as a compressed PNG under 300 KB
        if len(firsts) % 2:
            firsts.append(np.zeros_like(firsts[0]))
        pic = np.vstack([np.hstack([firsts[i], np.zeros((firsts[i].shape[0], 8, 3), np.uint8), firsts[i + 1]])
                         for i in range(0, len(firsts), 2)])
        for colours in (256, 128, 64):
            # a palette keeps the file small (the pictures are smooth)
            small = _quantise(pic, colours)
            cv2.imwrite(str(docs), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
            if Path(docs).stat().st_size < 300_000:
                break
        print(f"\nwrote {docs} ({Path(docs).stat().st_size / 1000:.0f} KB)")


def _quantise(pic, colours):
    """``pic`` with its colours reduced to ``colours`` levels by k-means (smaller PNG)."""
    if colours >= 256 and pic.size < 600_000:
        return pic
    data = pic.reshape(-1, 3).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 10, 1.0)
    cv2.setRNGSeed(1)
    _, labels, centres = cv2.kmeans(data, colours, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    return centres.astype(np.uint8)[labels.ravel()].reshape(pic.shape)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cases", nargs="*", default=list(CASES), help=f"cases (default all: {', '.join(CASES)})")
    parser.add_argument("--data", default=None)
    parser.add_argument("--out", default="montage-out", help="folder for the montages")
    parser.add_argument("--opt", action="append", metavar="KEY=VALUE", help="a WarpOptions keyword (repeatable)")
    parser.add_argument("--docs", default=None, metavar="PNG", help="also write the README's small picture here")
    args = parser.parse_args(argv)
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        sys.exit(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    run(data_folder(args.data), args.cases, Path(args.out), parse_opts(args.opt), args.docs)


if __name__ == "__main__":
    main()
