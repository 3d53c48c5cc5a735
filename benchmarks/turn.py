"""An object turned in the picture, against a real photo of it turned: what relighting adds.

Turning an object in the image plane by an angle t under a fixed light l shows it as it
would look, unturned, under the light turned back by t about the view axis, then turned:
the photo of the turned object is ``turn(photo under R(-t) l)``. DiLiGenT's 96 calibrated
lights hold many pairs (i, j) with l_j = R(-t) l_i to within 0.6 deg (the same elevation,
azimuths t apart; column "miss"), so an edit that turns the object of photo i has a real photo for truth:
photo j turned by t (OpenCV, bilinear). A colour-only warp turns the shading with the object
(the light seems to turn too); the relit warp carries the normals through DW (a rotation: the
paper's transport is exact for it under both depth models) and shades them under the light
of photo i.

The edit is one step: the ROI is the object's outline grown by 4 px, L the same outline
turned by t about the object's centroid (a closed L: the whole object moves), split points
near every eighth of the ROI paired with their turned places on L, and one skeleton across
the object turned with it, which pins the turn inside. The field is then
the turn itself (det DW = 1 to 1e-12; the colour-only warp equals the photo turned by
OpenCV). The photos are padded by 50 px of their background's median colour so that the
turned object stays in the frame. The light comes from the strokes of
``benchmarks/sketches/<object>_<photo>.json``, as ``rgbnwarp warp`` estimates it (a user's
path), and, for comparison, from the calibrated direction with its ambient and intensity
fitted by least squares (column "calibrated").

Figures (linear values over the pixels inside both the turned truth's mask, eroded by 3 px,
and Λ; "white" is the input's 99.9th percentile of the largest channel over the mask): mean
|warp - truth| of the relit and the colour-only warps, and their ratio. The truth differs from
any warp where the material is not the model's (interreflections, the cast shadows of the
new light direction relative to the object), so neither error is 0.

The same holds for rendered objects (``--scene rendered``: ``benchmarks/_rendered.py``'s
figure and pot, Blinn-Phong with cast shadows and a darkening toward the outline the model
does not know), rendered under l_i and under l_j = R(-t) l_i exactly; their light strokes are
placed where a user would put them (``truth_strokes``). The README's picture is made from
those, so that no DiLiGenT photo is copied into the repository.

    .venv/bin/python benchmarks/turn.py [--data DIR] [--scene photos|rendered|both] [--out DIR]
        [--docs docs/turn.png] [CASE ...]

Writes ``<out>/<object>_<i>_<j>.png`` per case (input with the sketch | colour-only | relit |
truth, and under the two warps their error maps) and, with ``--docs``, the README's picture.
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from light_diligent import data_folder, load_photo  # noqa: E402
from montage import _label, to_display  # noqa: E402

from rgbnwarp._shared.polyline import arc_length, project  # noqa: E402
from rgbnwarp.errors import RGBNWarpWarning  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.light.model import Lighting  # noqa: E402
from rgbnwarp.sketch import LightStrokes, Sketch, Skeleton, Step  # noqa: E402
from rgbnwarp.sketch import load as load_sketch  # noqa: E402
from rgbnwarp.warp.options import WarpOptions  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402

#: (object, photo i, photo j): l_j is l_i turned about the view axis (photos with strokes)
CASES = [(obj, i, j) for obj in ("cat", "pot1")
         for i, j in (("010", "019"), ("068", "069"), ("002", "050"), ("001", "066"),
                      ("010", "058"), ("024", "072"))]
PAD = 50          # px of background added around the photos
GROW = 4          # px the ROI lies outside the object's outline
ERODE = 3         # px the compared pixels lie inside the truth's outline


def turn_angle(li, lj):
    """The angle t (degrees, counter-clockwise on screen) with R(t) l_j = l_i, and the
    angle (degrees) left between them.

    Conventions: light directions x right, y up, z to the viewer (the data's frame and
    ours), so a turn counter-clockwise on screen is a positive rotation about z.
    """
    t = math.atan2(li[1], li[0]) - math.atan2(lj[1], lj[0])
    c, s = math.cos(t), math.sin(t)
    turned = np.array([c * lj[0] - s * lj[1], s * lj[0] + c * lj[1], lj[2]])
    miss = math.degrees(math.acos(min(1.0, float(turned @ li) / np.linalg.norm(li) / np.linalg.norm(lj))))
    return (math.degrees(t) + 180.0) % 360.0 - 180.0, miss


def _padded(a, value=0.0):
    width = [(PAD, PAD), (PAD, PAD)] + [(0, 0)] * (a.ndim - 2)
    out = np.pad(np.asarray(a, np.float64), width)
    if np.any(value):
        out[:PAD], out[-PAD:], out[:, :PAD], out[:, -PAD:] = value, value, value, value
    return out


def _pair(name, j, albedo, normals, rad_i, rad_j, sat, li, lj, light):
    """A case's inputs, padded: the RGBN image of the first picture, the second's radiance,
    the colour around it, both lights, the strokes (moved by the padding) or None."""
    background = ~(np.linalg.norm(normals, axis=-1) > 0)
    around = np.median(rad_j[background], axis=0)
    rad_i = _padded(rad_i, np.median(rad_i[background], axis=0))
    rad_j = _padded(rad_j, around)
    normals = _padded(normals)
    mask = np.linalg.norm(normals, axis=-1) > 0
    rgbn = RGBNImage(_padded(albedo).astype(np.float32), normals.astype(np.float32),
                     rad_i.astype(np.float32), mask, saturated=_padded(sat) > 0)
    if light is not None:
        light = LightStrokes(highlight=[np.asarray(s, float) + PAD for s in light.highlight],
                             midtone=[np.asarray(s, float) + PAD for s in light.midtone],
                             brush_radius=light.brush_radius)
    return {"name": name, "j": j, "rgbn": rgbn, "rad_j": rad_j.astype(np.float32), "around": around,
            "li": np.asarray(li, float), "lj": np.asarray(lj, float), "strokes": light}


def load_pair(folder, i, j):
    """The case of photos i and j of the DiLiGenT object in ``folder``."""
    albedo, normals, rad_i, sat, li = load_photo(folder, i)
    _, _, rad_j, _, lj = load_photo(folder, j)
    path = HERE / "sketches" / f"{folder.name}_{i}.json"
    light = load_sketch(path).light if path.exists() else None
    return _pair(f"{folder.name} {i} -> {j}", f"photo {j}", albedo, normals, rad_i, rad_j, sat, li, lj, light)


#: rendered cases: object -> (azimuth, elevation of l_i in degrees, turn t in degrees)
RENDERED = {"figure": (135.0, 40.0, 35.0), "pot": (60.0, 60.0, -50.0)}


def rendered_pair(name):
    """The case of a rendered object (``benchmarks/_rendered.py``) under l_i and l_j = R(-t) l_i."""
    import _rendered as R

    az, el, t = RENDERED[name]
    scene = getattr(R, name)()
    light_i = Lighting(ambient=np.full(3, 0.08), direction=R.direction(az, el), intensity=0.9,
                       specular=0.25, shininess=40.0)
    light_j = Lighting(ambient=light_i.ambient, direction=R.direction(az - t, el), intensity=0.9,
                       specular=0.25, shininess=40.0)
    rad_i, lit_i = R.render(scene, light_i)
    rad_j, _ = R.render(scene, light_j)
    sat = (rad_i >= 1.0).any(-1)
    normals = np.where(scene.mask[..., None], scene.normals, 0.0)
    strokes = R.truth_strokes(scene, light_i, lit_i, sat)
    return _pair(f"rendered {name}", "rendered", scene.albedo, normals, rad_i, rad_j, sat,
                 light_i.direction, light_j.direction, strokes)


def turn_step(mask, t):
    """The step that turns the object of ``mask`` by ``t`` degrees about its centroid, and
    the 2x3 forward matrix (OpenCV's ``getRotationMatrix2D``)."""
    ys, xs = np.nonzero(mask)
    centre = (float(xs.mean()), float(ys.mean()))
    M = cv2.getRotationMatrix2D(centre, t, 1.0)

    def fwd(p):
        return p @ M[:, :2].T + M[:, 2]

    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * GROW + 1, 2 * GROW + 1))
    grown = cv2.dilate(mask.astype(np.uint8), disc)
    outline = max(cv2.findContours(grown, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0], key=len)
    roi = cv2.approxPolyDP(outline.astype(np.float32), 1.0, True)[:, 0, :].astype(np.float64)
    row = int(round(centre[1]))
    cols = np.nonzero(mask[row])[0]
    across = np.linspace([cols.min() + 2 * GROW, row], [cols.max() - 2 * GROW, row], 12)
    # split points pair the ROI with L as the turn does (a roundish outline's best alignment
    # with itself turned is not the turn): vertices near every eighth of the ROI, each away
    # from where the ROI and L cross (a split point must be clearly on one curve)
    target = fwd(roi)
    arc = arc_length(roi, closed=True)
    gap = np.minimum(project(target, roi, closed=True)[0], project(roi, target, closed=True)[0])
    picks = []
    for k in range(8):
        near = np.argsort(np.abs(arc[:-1] - k * arc[-1] / 8))
        good = [v for v in near[:len(roi) // 16 + 1] if gap[v] > 3.0]
        if good:
            picks.append(good[0])
    splits = np.concatenate([roi[picks], target[picks]])
    return Step(roi=roi, target=target, skeletons=[Skeleton(across, fwd(across))],
                split_points=splits), M


def calibrated_lighting(rgbn, direction):
    """The calibrated direction with a grey ambient and an intensity fitted by least squares
    to the unsaturated object pixels (I = rho (a + k max(n.l, 0)))."""
    alb, rad = rgbn.albedo.astype(np.float64), rgbn.shaded.astype(np.float64)
    nl = np.maximum(rgbn.normals.astype(np.float64) @ direction, 0.0)
    m = rgbn.mask & ~rgbn.saturated & (alb.max(-1) > 1e-3)
    A = np.stack([alb[m].ravel(), (alb * nl[..., None])[m].ravel()], axis=1)
    (a, k), *_ = np.linalg.lstsq(A, rad[m].ravel(), rcond=None)
    return Lighting(ambient=np.full(3, max(float(a), 0.0)), direction=np.asarray(direction, float),
                    intensity=float(k))


def run_case(pair):
    """One case (:func:`load_pair`, :func:`rendered_pair`): its figures and the pictures the
    montage shows."""
    rgbn, rad_j, li, lj, around = (pair[k] for k in ("rgbn", "rad_j", "li", "lj", "around"))
    t, miss = turn_angle(li, lj)
    step, M = turn_step(rgbn.mask, t)
    h, w = rgbn.shape
    truth = cv2.warpAffine(rad_j, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=tuple(float(v) for v in around))
    inside = cv2.warpAffine(rgbn.mask.astype(np.uint8) * 255, M, (w, h), flags=cv2.INTER_LINEAR) > 250
    inside = cv2.erode(inside.astype(np.uint8), np.ones((2 * ERODE + 1,) * 2, np.uint8)) > 0
    white = float(np.percentile(rgbn.shaded[rgbn.mask].max(-1), 99.9))
    out = {"name": pair["name"], "j": pair["j"], "turn": t, "miss": miss, "truth": truth,
           "white": white, "rgbn": rgbn, "step": step}
    light = pair["strokes"]
    runs = {"calibrated": dict(lighting=calibrated_lighting(rgbn, li))}
    if light is not None:
        runs["strokes"] = {}
    for name, kw in runs.items():
        sketch = Sketch(steps=[step], light=light if name == "strokes" else None)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RGBNWarpWarning)
            res = warp(rgbn, sketch, WarpOptions(), **kw)
        where = inside & (res.coverage >= 1.0)
        err = lambda img: float(np.abs(img - truth)[where].mean()) / white  # noqa: E731
        out[name] = {"relit": err(res.result), "colour": err(res.color_warp), "px": int(where.sum()),
                     "min_det": float(res.report["steps"][0]["min_det"]), "res": res, "where": where}
    return out


def _error_map(img, truth, where, white, top=0.15):
    e = np.abs(img - truth).mean(-1) / white / top
    pic = cv2.applyColorMap((np.clip(e, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    pic[~where] = 0
    return pic


def pictures(case, key, labels=True):
    """input (with the ROI and L) | colour-only | relit | truth, and the warps' error maps."""
    res, white, truth, step = case[key]["res"], case["white"], case["truth"], case["step"]
    where = case[key]["where"]
    pics = [to_display(p, white) for p in (case["rgbn"].shaded, res.color_warp, res.result, truth)]
    drawn = pics[0].copy()
    for curve, colour in ((step.roi, (255, 200, 0)), (step.target, (0, 200, 255))):
        cv2.polylines(drawn, [np.round(curve * 16).astype(np.int32)], True, colour, 1, cv2.LINE_AA, shift=4)
    names = ["input", "colour-only", "relit", f"truth: {case['j']} turned"]
    top = [_label(p.copy(), n) if labels else p for p, n in zip([drawn] + pics[1:], names)]
    errs = [_label(_error_map(img, truth, where, white), f"|{n} - truth|")
            for img, n in ((res.color_warp, "colour-only"), (res.result, "relit"))]
    blank = np.zeros_like(top[0])
    _label(blank, f"turned {case['turn']:+.1f} deg")
    cv2.putText(blank, "error: black 0, yellow 0.15 of white", (4, 34), cv2.FONT_HERSHEY_SIMPLEX,
                0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return top, [blank] + errs + [blank * 0]


def montage(case, key):
    top, bottom = pictures(case, key)
    gap = lambda row: np.hstack([np.pad(t, ((0, 4), (0, 4), (0, 0))) for t in row])  # noqa: E731
    return np.vstack([gap(top), gap(bottom)])


def docs_picture(cases, key, side=190):
    """The README's picture: per case colour-only | relit | truth, cropped to the object."""
    rows = []
    for case in cases:
        top, _ = pictures(case, key, labels=False)
        drawn = np.vstack([case["step"].roi, case["step"].target])
        cover = np.nonzero(case[key]["res"].coverage > 0)
        boxes = [(drawn[:, 1], drawn[:, 0]), cover]  # the input shows the whole sketch
        tiles = []
        for k in (0, 1, 2, 3):
            ys, xs = boxes[min(k, 1)]
            y0, y1, x0, x1 = (int(v) for v in (ys.min() - 4, ys.max() + 5, xs.min() - 4, xs.max() + 5))
            crop = top[k][max(y0, 0):y1, max(x0, 0):x1]
            scale = side / max(crop.shape[:2])
            tile = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            tile = np.pad(tile, ((0, side - tile.shape[0]), (0, side - tile.shape[1]), (0, 0)))
            tiles.append(_label(np.pad(tile, ((0, 3), (0, 3), (0, 0))),
                                ["input, sketch", "colour-only", "relit", "truth"][k]))
        rows.append(np.hstack(tiles))
    return np.vstack(rows)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cases", nargs="*", help="photo cases as OBJECT:I:J (default: all)")
    parser.add_argument("--data", type=Path, default=None, help="the DiLiGenT folder (default: ../shared/data)")
    parser.add_argument("--scene", choices=("photos", "rendered", "both"), default="both",
                        help="DiLiGenT photo pairs, rendered objects, or both (default)")
    parser.add_argument("--out", type=Path, default=Path("turn-out"), help="where the montages go")
    parser.add_argument("--docs", type=Path, default=None,
                        help="also write the README's picture (the rendered cases) here")
    args = parser.parse_args(argv)
    pairs = []
    if args.scene in ("rendered", "both"):
        pairs += [lambda n=n: rendered_pair(n) for n in RENDERED]
    if args.scene in ("photos", "both"):
        data = data_folder(args.data)
        cases = [tuple(c.split(":")) for c in args.cases] or CASES
        pairs += [lambda c=c: load_pair(data / c[0], c[1], c[2]) for c in cases]
    args.out.mkdir(parents=True, exist_ok=True)
    print("| case | turn | lights' miss | light | px | relit | colour-only | relit / colour |")
    print("|---|---|---|---|---|---|---|---|")
    rendered = []
    for make in pairs:
        case = run_case(make())
        for key in ("strokes", "calibrated"):
            if key in case:
                f = case[key]
                print(f"| {case['name']} | {case['turn']:+.1f} deg | {case['miss']:.2f} deg | {key} | {f['px']} | "
                      f"{f['relit']:.4f} | {f['colour']:.4f} | {f['relit'] / f['colour']:.2f} |", flush=True)
        key = "strokes" if "strokes" in case else "calibrated"
        cv2.imwrite(str(args.out / (case["name"].replace(" -> ", "_").replace(" ", "_") + ".png")),
                    montage(case, key))
        if case["name"].startswith("rendered"):
            rendered.append(case)
    if args.docs:
        if not rendered:
            sys.exit("--docs draws the rendered cases: use --scene rendered or both")
        cv2.imwrite(str(args.docs), docs_picture(rendered, "strokes"), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f"\nwrote {args.docs} ({args.docs.stat().st_size / 1000:.0f} KB)")
    print(f"montages in {args.out}/")


if __name__ == "__main__":
    main()
