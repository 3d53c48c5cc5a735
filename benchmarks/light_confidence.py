"""Does the light estimate say when it is unsure? Good strokes against strokes moved to wrong places.

For each DiLiGenT object and photo with hand-placed strokes (``benchmarks/sketches/<object>_<photo>.json``,
as :mod:`light_diligent` uses them), the light is estimated from the good strokes and from
variants with one stroke moved where a user might misplace it:

- ``hl_move``: the highlight stroke moved 10, 20, 40 and 60 px in 8 directions;
- ``hl_matte``: the highlight stroke moved onto the brightest matte area (the largest albedo
  times n.l over pixels lit at n.l > 0.5 whose normal is more than 25 deg from the calibrated
  light's half vector);
- ``hl_bg``: the highlight stroke moved onto the background (the nearest shift that puts all of
  its pixels off the mask);
- ``mt_move``: the first midtone stroke moved 20 and 60 px in 4 directions; ``mt_move_all``:
  every midtone stroke moved 40 px right;
- ``mt_bg``: the first midtone stroke moved onto the background (the others kept);
- ``mt_shade``: the midtones replaced by one stroke along an isophote of the calibrated n.l
  (one shade, normals spread along it); ``mt_shade_nohl``: the same without the highlight;
  ``mt_short``: the midtones replaced by one 6 px stroke.

Per estimate: the direction error against the calibrated light, the relighting error (global
mode, ``rgbnwarp.warp(..., light=...)`` with the estimate, against photos 001, 033 and 065 --
or the next ones when the source is one of them -- as in :mod:`relight_diligent`: relative mean
absolute error over the mask's pixels unsaturated in both), the confidence
(``diagnostics["confidence"]``: level, warnings) or the error raised. A moved stroke is
*harmful* when its relighting error is more than 1.25x the good strokes' or its direction
error more than 8 deg above theirs. Printed: per photo the good strokes' figures and the
count of harmful / warned variants, then per kind of variant how many were harmful, warned
(or refused with an error), caught (harmful and warned or refused), missed, and "said,
harmless" (a moved stroke warned about that did no measurable harm: the stroke is misplaced all
the same), and the false-alarm rate on the good strokes.

    .venv/bin/python benchmarks/light_confidence.py [--data DIR] [--json FILE] [OBJECT ...]

``--json``: every row (figures of the confidence included) to FILE, for choosing thresholds.
Takes about 20 minutes on a shared 2-core machine (objects ball cat pot1).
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

from light_diligent import angle_deg, data_folder, load_photo, sketched  # noqa: E402
from relight_diligent import az_el, rel_mae  # noqa: E402

from rgbnwarp import light as SH  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.errors import RGBNWarpError, RGBNWarpWarning  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.sketch import LightStrokes, Sketch, load as load_sketch  # noqa: E402

OBJECTS = ("ball", "cat", "pot1")
TARGETS = ("001", "033", "065", "002", "034")
DIRS = [(1, 0), (0, 1), (-1, 0), (0, -1), (0.7071, 0.7071), (-0.7071, 0.7071), (0.7071, -0.7071),
        (-0.7071, -0.7071)]
HARMFUL_RELIGHT = 1.25
HARMFUL_DEG = 8.0


def _pixels(polylines, radius, shape):
    """Each polyline's flat pixel indices ([] where it misses the picture)."""
    out = []
    for p in polylines:
        try:
            out.append(SH.stroke_pixels(LightStrokes(highlight=[p], brush_radius=radius), shape)[0])
        except RGBNWarpError:
            out.append(np.zeros(0, np.int64))
    return out


def _shift(p, dx, dy):
    return np.asarray(p, float) + np.array([dx, dy])


def _off_mask(stroke, radius, mask):
    """The nearest shift (dx, dy) that puts every pixel of ``stroke`` off ``mask``, or None."""
    for r in range(20, 400, 5):
        for ang in np.linspace(0, 2 * np.pi, 24, endpoint=False):
            dx, dy = r * math.cos(ang), r * math.sin(ang)
            p = _pixels([_shift(stroke, dx, dy)], radius, mask.shape)[0]
            if len(p) and not mask.reshape(-1)[p].any():
                return dx, dy
    return None


def _isophote(start, nl, mask, steps=12, spacing=2.0):
    """A polyline through ``start`` along the level line of ``nl`` (n.l of the calibrated light)."""
    h, w = mask.shape
    pts = [np.asarray(start, float)]
    for sign in (1, -1):
        p = np.asarray(start, float).copy()
        for _ in range(steps):
            r, c = int(round(p[1])), int(round(p[0]))
            if not (1 <= r < h - 1 and 1 <= c < w - 1) or not mask[r, c]:
                break
            gx, gy = (nl[r, c + 1] - nl[r, c - 1]) / 2, (nl[r + 1, c] - nl[r - 1, c]) / 2
            g = math.hypot(gx, gy)
            if g < 1e-9:
                break
            p = p + spacing * sign * np.array([-gy, gx]) / g
            if sign == 1:
                pts.append(p.copy())
            else:
                pts.insert(0, p.copy())
    return np.array(pts)


def variants(strokes, mask, normals, albedo, light):
    """(name, kind, highlight polylines, midtone polylines) of the good strokes and the moved ones."""
    hl, mt, radius = strokes.highlight, strokes.midtone, strokes.brush_radius
    yield "good", "good", hl, mt
    for dist in (10, 20, 40, 60):
        for j, (ux, uy) in enumerate(DIRS):
            yield f"highlight {dist} px dir {j}", "hl_move", [_shift(hl[0], dist * ux, dist * uy)], mt
    for dist in (20, 60):
        for j, (ux, uy) in enumerate(DIRS[:4]):
            yield f"midtone[0] {dist} px dir {j}", "mt_move", hl, [_shift(mt[0], dist * ux, dist * uy)] + list(mt[1:])
    yield "all midtones 40 px right", "mt_move_all", hl, [_shift(s, 40, 0) for s in mt]
    off = _off_mask(hl[0], radius, mask)
    if off is not None:
        yield "highlight on the background", "hl_bg", [_shift(hl[0], *off)], mt
    off = _off_mask(mt[0], radius, mask)
    if off is not None and len(mt) > 1:
        yield "midtone[0] on the background", "mt_bg", hl, [_shift(mt[0], *off)] + list(mt[1:])
    h = light + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    nl = normals @ light
    score = np.where(mask & (normals @ h < math.cos(math.radians(25))) & (nl > 0.5), albedo.sum(-1) * nl, -1.0)
    score = cv2.blur(score.astype(np.float32), (9, 9))
    r, c = np.unravel_index(int(np.argmax(score)), score.shape)
    to_matte = np.array([c, r]) - np.asarray(hl[0], float).mean(0)
    yield "highlight on the brightest matte area", "hl_matte", [_shift(hl[0], *to_matte)], mt
    start = np.asarray(mt[0], float).mean(0)
    shade = [_isophote(start, nl, mask)]
    yield "midtones on one shade", "mt_shade", hl, shade
    yield "midtones on one shade, no highlight", "mt_shade_nohl", [], shade
    yield "one 6 px midtone stroke", "mt_short", hl, [np.array([start, start + [6.0, 0.0]])]


def _relight_error(rgbn, strokes, est, targets, photo, mask, sat):
    errs = []
    for k, (_, _, photo_k, sat_k, light_k) in targets.items():
        if k == photo or len(errs) == 3:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RGBNWarpWarning)
            res = warp(rgbn, Sketch([], strokes), lighting=est, light=az_el(light_k), fill="none")
        sel = np.repeat((mask & ~sat & ~sat_k)[..., None], 3, axis=2)
        errs.append(rel_mae(res.result, photo_k, sel))
    return float(np.mean(errs))


def run(data, objects, json_path=None):
    rows = []
    for obj, folder, files in sketched(data, objects):
        targets = {k: load_photo(folder, k) for k in TARGETS}
        print(f"\n{obj}")
        print(f"{'photo':>5} {'good: direction':>15} {'relight':>7} {'level':>5} {'variants':>8} {'harmful':>7} "
              f"{'warned/refused':>14} {'caught':>6} {'said, harmless':>14}")
        for path in files:
            photo = path.stem.split("_")[-1]
            albedo, normals, radiance, sat, light = load_photo(folder, photo)
            mask = np.linalg.norm(normals, axis=-1) > 0
            rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32), radiance.astype(np.float32),
                             mask, saturated=sat)
            strokes = load_sketch(path).light
            mine = []
            for name, kind, hls, mts in variants(strokes, mask, normals, albedo, light):
                hl = _pixels(hls, strokes.brush_radius, mask.shape)
                mt = _pixels(mts, strokes.brush_radius, mask.shape)
                row = {"object": obj, "photo": photo, "variant": name, "kind": kind}
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", RGBNWarpWarning)
                    try:
                        est = SH.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=mask,
                                                   saturated=sat)
                    except RGBNWarpError as exc:
                        row["error"] = " ".join(str(exc).split())
                        est = None
                row["warnings"] = [" ".join(str(w.message).split()) for w in caught
                                   if issubclass(w.category, RGBNWarpWarning)]
                if est is not None:
                    row["direction_error"] = angle_deg(est.direction, light)
                    row["relight_error"] = _relight_error(rgbn, LightStrokes(highlight=hls, midtone=mts,
                                                                             brush_radius=strokes.brush_radius),
                                                          est, targets, photo, mask, sat)
                    row["specular"], row["shininess"] = est.specular, est.shininess
                    row["confidence"] = est.diagnostics["confidence"]
                mine.append(row)
            good = mine[0]
            for row in mine:
                row["said"] = bool(row["warnings"]) or "error" in row
                if "error" in good or "error" in row:
                    row["harmful"] = None if "error" in good else True  # refused: the user is told
                    continue
                row["harmful"] = bool(row["relight_error"] > HARMFUL_RELIGHT * good["relight_error"]
                                      or row["direction_error"] > good["direction_error"] + HARMFUL_DEG)
            moved = mine[1:]
            harmful = [r for r in moved if r["harmful"]]
            said = [r for r in moved if r["said"]]
            caught = [r for r in harmful if r["said"]]
            false = [r for r in moved if r["said"] and r["harmful"] is False]
            gd = "failed" if "error" in good else f"{good['direction_error']:.2f}"
            gr = "-" if "error" in good else f"{good['relight_error']:.3f}"
            gl = "error" if "error" in good else good["confidence"]["level"]
            print(f"{photo:>5} {gd:>15} {gr:>7} {gl:>5} {len(moved):>8} {len(harmful):>7} {len(said):>14} "
                  f"{len(caught):>6} {len(false):>14}", flush=True)
            for w in good.get("warnings", []):
                print(f"      good strokes warned: {w}")
            rows += mine
    summary(rows)
    if json_path:
        with open(json_path, "w") as f:
            json.dump(rows, f, default=lambda v: v.tolist() if hasattr(v, "tolist") else float(v))


def summary(rows):
    print("\nper kind of variant (harmful: relighting error > 1.25x the good strokes' or direction error "
          "> 8 deg above theirs; said: a warning or an error; an error counts as harmful and said)")
    print(f"{'kind':<14} {'variants':>8} {'harmful':>7} {'said':>5} {'caught':>6} {'missed':>6} {'said, harmless':>14} "
          f"{'median relight x good':>21} {'median direction + deg':>22}")
    kinds = sorted({r["kind"] for r in rows}, key=lambda k: (k != "good", k))
    goods = {(r["object"], r["photo"]): r for r in rows if r["kind"] == "good"}
    for kind in kinds:
        rs = [r for r in rows if r["kind"] == kind and r["harmful"] is not None]
        harmful = sum(1 for r in rs if r["harmful"])
        said = sum(1 for r in rs if r["said"])
        caught = sum(1 for r in rs if r["harmful"] and r["said"])
        false = sum(1 for r in rs if r["said"] and not r["harmful"])
        ratios = [r["relight_error"] / goods[(r["object"], r["photo"])]["relight_error"] for r in rs
                  if "relight_error" in r]
        extra = [r["direction_error"] - goods[(r["object"], r["photo"])]["direction_error"] for r in rs
                 if "direction_error" in r]
        med = f"{np.median(ratios):.2f}" if ratios else "-"
        mde = f"{np.median(extra):.2f}" if extra else "-"
        print(f"{kind:<14} {len(rs):>8} {harmful:>7} {said:>5} {caught:>6} {harmful - caught:>6} {false:>14} "
              f"{med:>21} {mde:>22}")
    good = [r for r in rows if r["kind"] == "good"]
    print(f"\ngood strokes: {sum(1 for r in good if r['said'])} of {len(good)} warned or refused (false-alarm rate)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("objects", nargs="*", default=list(OBJECTS))
    parser.add_argument("--data", default=None)
    parser.add_argument("--json", default=None, metavar="FILE", help="write every row here")
    args = parser.parse_args(argv)
    run(data_folder(args.data), args.objects, args.json)


if __name__ == "__main__":
    main()
