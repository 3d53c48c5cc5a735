"""The depth models on real photos (DiLiGenT): a uniform scale, where the scaled photo is the
truth, and the edits of issue 25 (the cat's head bulged, pot1 squeezed), to look at.

A whole object scaled uniformly by k under the same distant light, seen by an orthographic
camera, looks like its photo scaled by k: on the object the colour-only warp is the truth. The
table gives the mean absolute difference (linear, all channels) between each mode's relit
result and that truth over the scaled object (its mask warped, 3 px from its outline), and the
same for the relit result of the unwarped picture (what relighting alone changes: the floor).

    python benchmarks/depth_photos.py [--data DIR] [--pictures DIR]

The light is estimated from the stroke sketch of each photo (benchmarks/sketches/), once, and
used by both modes. ``--pictures`` writes input | colour-only | keep | scale for the uniform
growth and for the two edits, zoomed 2x, and crops of the edits zoomed 4x.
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

PHOTOS = (("ball", "008"), ("cat", "001"), ("pot1", "020"))


def load(data, obj, photo):
    """(RGBNImage, Lighting) of a DiLiGenT photo, the light estimated from its strokes."""
    import light_diligent as LD

    from rgbnwarp import sketch as S
    from rgbnwarp.io.image import RGBNImage
    from rgbnwarp.warp.run import estimate_light

    al, nr, rad, sat, _ = LD.load_photo(data / obj, photo)
    mask = np.any(nr != 0, axis=-1)
    img = RGBNImage(albedo=al.astype(np.float32), normals=nr.astype(np.float32),
                    shaded=np.clip(rad, 0, None).astype(np.float32), mask=mask, saturated=sat)
    strokes = S.load(HERE / "sketches" / f"{obj}_{photo}.json").light
    return img, estimate_light(img, strokes)


def outline(mask, pad=6, n=240, harmonics=10):
    """A smooth loop around the mask: its outer contour pushed out by ``pad`` px and kept to
    its first ``harmonics`` Fourier terms (a smooth ROI, so that the closed L scaled from it is
    paired with it as a scaled copy: the drawn outline's corners would be smoothed differently
    at another size, and the field would not be the uniform scale), ``n`` points (x, y)."""
    m = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=int(pad))
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea)[:, 0, :].astype(np.float64)
    seg = np.hypot(*np.diff(np.vstack([c, c[:1]]), axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, s[-1], n, endpoint=False)
    closed = np.vstack([c, c[:1]])
    z = np.interp(t, s, closed[:, 0]) + 1j * np.interp(t, s, closed[:, 1])
    f = np.fft.fft(z)
    f[harmonics + 1:n - harmonics] = 0
    z = np.fft.ifft(f)
    return np.stack([z.real, z.imag], 1)


def uniform(img, k):
    """A closed L: the object's outline scaled by k about the mask's centroid."""
    from rgbnwarp import sketch as S

    roi = outline(img.mask)
    ys, xs = np.nonzero(img.mask)
    c = np.array([xs.mean(), ys.mean()])
    return S.Sketch(steps=[S.Step(roi=roi, target=c + k * (roi - c), fixed="none")])


def _arc(c, rx, ry, a0, a1, n):
    t = np.radians(np.linspace(a0, a1, n))
    return np.stack([c[0] + rx * np.cos(t), c[1] + ry * np.sin(t)], 1)


def cat_head():
    """The cat's head bulged: its right side pushed out (an open L; the left arc fixed)."""
    from rgbnwarp import sketch as S

    c, r = np.array([208.0, 92.0]), 62.0
    roi = _arc(c, r, r, -180, 180, 121)[:-1]
    t = np.radians(np.linspace(-75, 75, 61))
    bulge = r * (1 + 0.22 * np.cos(t * 90 / 75) ** 2)
    target = np.stack([c[0] + bulge * np.cos(t), c[1] + bulge * np.sin(t)], 1)
    return S.Sketch(steps=[S.Step(roi=roi, target=target, fixed=(float(c[0] - r), float(c[1])))])


def pot_squeeze():
    """pot1's belly squeezed: the bottom of its body pushed up (an open L; the top arc fixed)."""
    from rgbnwarp import sketch as S

    c = np.array([205.0, 168.0])
    rx, ry = 150.0, 66.0
    roi = _arc(c, rx, ry, -180, 180, 121)[:-1]
    t = np.radians(np.linspace(10, 170, 61))
    squeeze = 1 - 0.22 * np.sin(t) ** 2
    target = np.stack([c[0] + rx * np.cos(t), c[1] + ry * squeeze * np.sin(t)], 1)
    return S.Sketch(steps=[S.Step(roi=roi, target=target, fixed=(float(c[0]), float(c[1] - ry)))])


EDITS = {"cat": ("head bulged", cat_head), "pot1": ("belly squeezed", pot_squeeze)}


def interior(res, erode=3):
    k = res.known.astype(np.uint8)
    return cv2.erode(k, np.ones((3, 3), np.uint8), iterations=erode).astype(bool)


def main(argv=None):
    from _common import data_folder

    from rgbnwarp.warp.run import warp

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data")
    ap.add_argument("--pictures")
    a = ap.parse_args(argv)
    data = data_folder(a.data)
    out = Path(a.pictures) if a.pictures else None
    rows = []
    warnings.simplefilter("ignore")
    for obj, photo in PHOTOS:
        img, light = load(data, obj, photo)
        for k in (1.12, 0.88):
            sk = uniform(img, k)
            res = {d: warp(img, sk, lighting=light, depth=d) for d in ("keep", "scale")}
            where = interior(res["keep"]) & interior(res["scale"])
            truth = res["keep"].color_warp
            e = {d: float(np.abs(res[d].result - truth)[where].mean()) for d in res}
            rows.append((obj, photo, k, e["keep"], e["scale"], int(where.sum())))
            if out is not None and k > 1:
                _strip(out / f"depth_{obj}_grow.png", [img.shaded, truth, res["keep"].result,
                                                     res["scale"].result], 2)
        if obj in EDITS and out is not None:
            name, make = EDITS[obj]
            sk = make()
            res = {d: warp(img, sk, lighting=light, depth=d) for d in ("keep", "scale")}
            panels = [img.shaded, res["keep"].color_warp, res["keep"].result, res["scale"].result]
            _strip(out / f"depth_{obj}_edit.png", panels, 2)
            x0, y0, x1, y1 = _box(sk)
            _strip(out / f"depth_{obj}_edit_zoom.png", [p[y0:y1, x0:x1] for p in panels], 4)
            d = np.abs(res["keep"].result - res["scale"].result)[res["scale"].known]
            print(f"{obj} {name}: mean |keep - scale| {d.mean():.4f} over {d.shape[0]} px; "
                  f"wrote {out}/depth_{obj}_edit.png, _edit_zoom.png")
    print("uniform scale of the whole object (closed L): mean |relit - scaled photo| (linear) "
          "over the scaled object")
    print(f"{'object':7} {'photo':5} {'k':>5} | {'keep':>7} {'scale':>7} | {'px':>6}")
    for r in rows:
        print(f"{r[0]:7} {r[1]:5} {r[2]:5.2f} | {r[3]:7.4f} {r[4]:7.4f} | {r[5]:6d}")


def _box(sketch, pad=12):
    p = np.vstack([sketch.steps[0].roi, sketch.steps[0].target])
    x0, y0 = np.floor(p.min(0) - pad).astype(int)
    x1, y1 = np.ceil(p.max(0) + pad).astype(int)
    return max(x0, 0), max(y0, 0), x1, y1


def _strip(path, panels, zoom, exposure=2.0):
    """input | ... panels side by side, sRGB with ``exposure`` (the photos are dark), zoomed."""
    from rgbnwarp.io.colour import linear_to_srgb8

    path.parent.mkdir(parents=True, exist_ok=True)
    pic = np.concatenate([linear_to_srgb8(np.clip(exposure * np.asarray(p), 0, 1)) for p in panels], 1)
    pic = cv2.resize(pic, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(path), pic[:, :, ::-1])


if __name__ == "__main__":
    main()
