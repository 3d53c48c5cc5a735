"""What a picture's alpha channel costs a warp: the demo scene as RGB and as an RGBA sprite.

    python benchmarks/rgba.py [--size 480x640] [--repeats 11]

The same buffers twice, once with the mask as alpha (docs/rgba.md: premultiplied transport
and relight, the alpha carried, filled and blended with the colours), interleaved so that a
shared machine's load falls on both alike; medians in ms, relit and colour-only.
"""
import argparse
import time
import warnings

import numpy as np

warnings.simplefilter("ignore")
from rgbnwarp import warp as P  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.apps.demo import demo_sketch, render_scene  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="480x640")
    ap.add_argument("--repeats", type=int, default=11)
    args = ap.parse_args()
    shape = tuple(int(v) for v in args.size.split("x"))
    scene, light = render_scene(shape)
    sketch = demo_sketch(shape)
    sprite = RGBNImage(scene.albedo, scene.normals, scene.shaded, mask=scene.mask,
                       alpha=scene.mask.astype(np.float32))
    print(f"{'mode':<12} {'RGB ms':>8} {'RGBA ms':>8} {'ratio':>6}   ({shape[1]}x{shape[0]} px)")
    for name, kw in (("relit", {}), ("colour-only", {"relight": False})):
        for img in (scene, sprite):
            P.warp(img, sketch, lighting=light, **kw)  # compiled, and the caches warm
        times = {id(scene): [], id(sprite): []}
        for _ in range(args.repeats):
            for img in (scene, sprite):
                t0 = time.perf_counter()
                P.warp(img, sketch, lighting=light, **kw)
                times[id(img)].append(time.perf_counter() - t0)
        a, b = (1000 * float(np.median(times[id(i)])) for i in (scene, sprite))
        print(f"{name:<12} {a:8.0f} {b:8.0f} {b / a:6.2f}")


if __name__ == "__main__":
    main()
