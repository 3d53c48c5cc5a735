"""Global mode against own mode as the new light leaves the estimated one (the demo scene).

For each angle, the demo's edit under a new light that much from the estimated one (azimuth
moved) against the same edit under the picture's own light: the largest and the mean |difference|
over the picture (linear values). At 0 the two are the same picture; a small move of the light
should move the picture by little (the interpolation defect is carried, c_e of it kept).

    .venv/bin/python benchmarks/global_continuity.py [--angles 0,0.01,1,5] [--steps 1]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import format_table  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--angles", default="0,0.01,1,5", help="degrees of azimuth from the estimate")
    ap.add_argument("--steps", type=int, default=1, help="the demo's step repeated this many times")
    args = ap.parse_args(argv)
    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.sketch import Sketch
    from rgbnwarp.warp.run import warp

    rgbn, light = render_scene()
    sk = demo_sketch()
    sk = Sketch(steps=[sk.steps[0]] * args.steps, light=sk.light)
    d = light.direction
    az, el = math.degrees(math.atan2(d[1], d[0])), math.degrees(math.asin(d[2]))
    own = warp(rgbn, sk, lighting=light, fill="none")
    rows = []
    for a in (float(x) for x in args.angles.split(",")):
        g = warp(rgbn, sk, lighting=light, light=(az + a, el), fill="none")
        diff = np.abs(own.result - g.result).max(axis=2)
        rows.append((f"{a:g}", f"{diff.max():.4f}", f"{diff.mean():.6f}", int((diff > 1e-3).sum())))
    print(format_table(["light moved (deg)", "max |global - own|", "mean", "px > 1e-3"], rows))


if __name__ == "__main__":
    main()
