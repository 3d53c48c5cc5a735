"""Make docs/rgba.png: a rendered sprite on a transparent background, warped and relit.

    python docs/rgba_picture.py [--out docs/rgba.png]

The demo scene's object with its mask softened into an alpha channel, its transparent
pixels holding magenta (which must not show anywhere), warped by the demo's sketch (the
right side pushed out) and by the same ROI pulled in (Γ left behind). Each row: the input
over a checkerboard | the RGBA result over the checkerboard | the result's alpha.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHAPE = (240, 320)


def soft_alpha(mask):
    """The mask's coverage, softened at the rim (as tests/warp/test_rgba.py makes it)."""
    a = cv2.GaussianBlur(mask.astype(np.float32), (5, 5), 0.8)
    a = np.where(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0, 1.0, a)
    return np.clip(a, 0.0, 1.0).astype(np.float32)


def pulled_in(sketch):
    """The sketch's ROI with its moving arc pulled in toward the ROI's far side."""
    from rgbnwarp import sketch as S

    st = sketch.steps[0]
    n = len(st.target)
    arc = st.roi[:n].copy()
    x0 = arc[0, 0]
    arc[:, 0] = x0 + 0.55 * (arc[:, 0] - x0)
    return S.Sketch(steps=[S.Step(roi=st.roi.copy(), target=arc)], light=sketch.light)


def main():
    from rgbnwarp import io as B
    from rgbnwarp import warp as P
    from rgbnwarp.io.image import RGBNImage
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "docs" / "rgba.png"))
    args = ap.parse_args()

    rgbn, lighting = render_scene(SHAPE)
    alpha = soft_alpha(rgbn.mask)
    shaded = np.where(alpha[:, :, None] == 0, np.float32([1, 0, 1]), rgbn.shaded).astype(np.float32)
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, shaded, mask=rgbn.mask, alpha=alpha)
    sketch = demo_sketch(SHAPE)

    yy, xx = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    checker = B.srgb_to_linear(0.55 + 0.25 * ((yy // 12 + xx // 12) % 2).astype(np.float32))
    checker = np.repeat(checker[:, :, None], 3, axis=2)

    def over(rgb, a):
        return np.asarray(rgb) * a[:, :, None] + checker * (1.0 - a[:, :, None])

    def s8(x):
        return B.linear_to_srgb8(np.clip(x, 0.0, 1.0))

    rows = []
    for sk in (sketch, pulled_in(sketch)):
        res = P.warp(sprite, sk, lighting=lighting)
        a8 = np.repeat((np.clip(res.opacity, 0, 1) * 255).round().astype(np.uint8)[:, :, None], 3, axis=2)
        rows.append(np.concatenate([s8(over(sprite.shaded, alpha)), s8(over(res.result, res.opacity)), a8],
                                   axis=1))
    picture = np.concatenate(rows, axis=0)
    B.write_stored(Path(args.out), picture, png_compression=9)
    print(args.out)


if __name__ == "__main__":
    main()
