"""The README's before/after picture: a rendered scene, the demo's edit, three panels.

    original (with the sketch) | colour-only warp | relit

The scene is the bundled demo's (:func:`rgbnwarp.apps.demo.render_scene`: a glossy, textured ball
rendered with the package's own Blinn–Phong model plus a rim darkening and a bounce light the
model does not know), rendered larger than the demo, and edited with the demo's sketch scaled to
that size (:func:`rgbnwarp.apps.demo.demo_sketch`), skeleton included, as ``rgbnwarp demo`` edits
it: the ball's right side bulged, the light estimated from the sketch's strokes, as ``rgbnwarp
warp`` does. (Until 2026-12-25 the skeleton was left out here: it stretched 1.6x from a start
that hardly moved and drew a pinch there under the default depth model; the demo's skeleton now
stretches 1.17x.) Rendered, so the picture may be shared
(the DiLiGenT photos may not be redistributed).

    .venv/bin/python benchmarks/readme_picture.py [--out docs/readme.png] [--height 270]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np


def make(height=270):
    """Return the picture, (height + 28, 3 * width, 3) uint8 RGB, width = height * 4 / 3."""
    from rgbnwarp.apps.demo import demo_sketch, render_scene, side_by_side
    from rgbnwarp.warp.run import warp

    shape = (int(height), int(round(height * 4 / 3)))
    rgbn, _ = render_scene(shape)
    sketch = demo_sketch(shape)
    res = warp(rgbn, sketch)
    strip = side_by_side(rgbn.shaded, sketch, res.color_warp, res.result, res.residue)
    return strip[:, : 3 * shape[1]]  # the residue panel is the demo's, not the README's


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/readme.png")
    p.add_argument("--height", type=int, default=270, help="scene height in pixels")
    args = p.parse_args(argv)
    pic = make(args.height)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.ascontiguousarray(pic[:, :, ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"{out}: {pic.shape[1]}x{pic.shape[0]} px, {out.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
