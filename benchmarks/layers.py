"""What ``--layers`` costs (issue 27, item 2): writing a warp's OpenRaster file beside writing its
output folder, for the demo scene at a few sizes and both bit depths.

One table: per picture size and input depth, the warp's time, ``save_result`` (the output
folder, the peer), ``save_layers`` (the ``.ora``), in seconds (median of ``--repeat``; a shared
machine: compare the columns of one row, not rows of different runs), and the sizes of the
folder and of the ``.ora``.

Run:  .venv/bin/python benchmarks/layers.py [--repeat 3] [--sizes 240x320,960x1280]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from rgbnwarp import io as B
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.io.openraster import save_layers
from rgbnwarp.io.result import save_result
from rgbnwarp.warp.run import warp


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="240x320,960x1280")
    args = ap.parse_args()
    rows = [("size", "depth", "warp s", "save_result s", "save_layers s", "folder MB", ".ora MB")]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for size in args.sizes.split(","):
            h, w = (int(v) for v in size.split("x"))
            scene, _ = render_scene((h, w))
            for depth in ("uint8", "uint16"):
                files = B.save_rgbn(scene, tmp / "in", encoding=B.ImageEncoding(depth, "srgb", 3, ".png"))
                rgbn = B.load_rgbn(files["albedo"], files["normals"], files["shaded"], files["mask"])
                sketch = demo_sketch((h, w))
                t_warp = timed(lambda: warp(rgbn, sketch), 1)
                res = warp(rgbn, sketch)

                def folder():
                    shutil.rmtree(tmp / "out", ignore_errors=True)
                    save_result(res, tmp / "out")

                t_folder = timed(folder, args.repeat)
                t_layers = timed(lambda: save_layers(res, tmp / "l.ora"), args.repeat)
                mb_folder = sum(p.stat().st_size for p in (tmp / "out").iterdir()) / 1e6
                rows.append((size, depth, f"{t_warp:.2f}", f"{t_folder:.2f}", f"{t_layers:.2f}",
                             f"{mb_folder:.1f}", f"{(tmp / 'l.ora').stat().st_size / 1e6:.1f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, r in enumerate(rows):
        print("  ".join(c.rjust(wd) for c, wd in zip(r, widths)))
        if k == 0:
            print("  ".join("-" * wd for wd in widths))


if __name__ == "__main__":
    main()
