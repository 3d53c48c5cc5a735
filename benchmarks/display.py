"""Cost of the notebook displays (rgbnwarp.display): milliseconds per picture, and PNG sizes.

For the demo scene (320 x 240) and the same scene rendered at ``--big`` (default 4000 x 3000,
12 megapixels), each rich display is timed (median of ``--repeat`` calls after one warm-up):
``WarpResult._repr_png_`` (4 panels), ``WarpResult._repr_html_`` (the same picture inline and the
report's figures), ``RGBNImage._repr_png_`` (3 panels), ``Sketch.show(rgbn)``, ``Lighting._repr_png_``.
The peer is what showing the full-size result without reduction would cost: one PNG of
``WarpResult.result`` at full size (sRGB conversion + OpenCV encoding at the same zlib level);
"vs full PNG" is the display's time over the peer's.

The WarpResult of the big scene is put together from its buffers (no warp is run: the warp's own
cost is measured by benchmarks/pipeline.py).

Run:  .venv/bin/python benchmarks/display.py [--big 4000x3000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "benchmarks"))

from _common import format_table, time_median  # noqa: E402


def scene(shape):
    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.warp.result import WarpResult

    rgbn, lighting = render_scene(shape)
    sketch = demo_sketch(shape)
    h, w = shape
    res = WarpResult(result=rgbn.shaded, color_warp=rgbn.shaded, warped_albedo=rgbn.albedo,
                     warped_normals=rgbn.normals, residue=np.zeros_like(rgbn.shaded),
                     seam=np.zeros((h, w), np.float32), uncovered=np.zeros((h, w), bool),
                     known=rgbn.mask, lighting=lighting, report={"mode": "relit"},
                     original=rgbn.shaded)
    return rgbn, lighting, sketch, res


def main():
    import cv2

    from rgbnwarp.io.colour import linear_to_srgb8

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--big", default="4000x3000", help="WIDTHxHEIGHT of the large scene")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    bw, bh = (int(v) for v in args.big.lower().split("x"))
    rows = []
    for label, shape in (("demo 320x240", (240, 320)), (f"{bw}x{bh}", (bh, bw))):
        rgbn, lighting, sketch, res = scene(shape)

        def full_png():
            pic = cv2.cvtColor(linear_to_srgb8(res.result), cv2.COLOR_RGB2BGR)
            return cv2.imencode(".png", pic, [cv2.IMWRITE_PNG_COMPRESSION, 3])[1].tobytes()

        peer, peer_png = time_median(full_png, args.repeat)
        cases = [
            ("WarpResult._repr_png_", res._repr_png_),
            ("WarpResult._repr_html_", lambda: res._repr_html_().encode()),
            ("RGBNImage._repr_png_", rgbn._repr_png_),
            ("Sketch.show(rgbn)", lambda: sketch.show(rgbn)._repr_png_()),
            ("Lighting._repr_png_", lighting._repr_png_),
        ]
        for name, fn in cases:
            t, data = time_median(fn, args.repeat)
            if name.endswith("_html_"):
                size = "-"
            else:
                img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                size = f"{img.shape[1]}x{img.shape[0]}"
            rows.append([label, name, f"{1e3 * t:.1f}", size, f"{len(data) / 1024:.0f}",
                         f"{t / peer:.3f}x"])
        rows.append([label, "peer: full-size PNG of result", f"{1e3 * peer:.1f}",
                     f"{shape[1]}x{shape[0]}", f"{len(peer_png) / 1024:.0f}", "1.000x"])
    print(format_table(["scene", "display", "ms (median)", "PNG px", "KiB", "vs full PNG"], rows))


if __name__ == "__main__":
    main()
