"""Hashes of the pictures the pipeline makes, to compare two versions of rgbnwarp.

Run it on both versions (same machine: the field's kernels take another code path on CPUs
without AVX-512) and compare the tables; a refactor that promises the same pictures must
print the same hashes.

    python benchmarks/picture_hashes.py [--data DIR] > before.json
"""
import hashlib
import json
import os
import sys
import warnings
from pathlib import Path

import numpy as np
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
warnings.simplefilter("ignore")
import rgbnwarp.warp as P
from rgbnwarp.apps.demo import render_scene, demo_sketch
import pipeline as BP   # benchmarks/pipeline.py

def h(res):
    out = {}
    for k in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "alpha",
              "uncovered", "known", "residue_split", "coverage"):
        # (the seam mask was WarpResult.alpha; hashed under its old label so that the table
        # compares with earlier versions')
        v = getattr(res, "seam" if k == "alpha" else k, None)
        if v is not None:
            out[k] = hashlib.sha256(np.ascontiguousarray(v).tobytes()).hexdigest()[:16]
    return hashlib.sha256(json.dumps(out, sort_keys=True).encode()).hexdigest()[:16]

rows = {}
scene, _ = render_scene()
sk = demo_sketch()
rows["demo"] = h(P.warp(scene, sk))
rows["demo colour-only"] = h(P.warp(scene, sk, relight=False))
rows["demo global"] = h(P.warp(scene, sk, light=(-30.0, 40.0)))
rows["demo step1"] = h(P.warp(scene, sk, field_step=1))
try:
    rows["demo tile64"] = h(P.warp(scene, sk, tile=64))
except Exception as e:
    rows["demo tile64"] = "ERR " + type(e).__name__
for name, n, nh, px in BP.CASES[:3]:
    shape = BP.scaled_shape(px)
    sc, _ = render_scene(shape)
    sketch, opts = BP.case_sketch(shape, n, nh)
    rows[name] = h(P.warp(sc, sketch, curve_options=opts))
data = Path(sys.argv[sys.argv.index("--data") + 1]) if "--data" in sys.argv else Path(
    os.environ.get("RGBNWARP_DATA") or HERE.parent.parent / "shared" / "data")
if (data / "cat").is_dir():
    from rgbnwarp import sketch as S
    import light_diligent as LD
    from rgbnwarp.io.image import RGBNImage
    for obj, photo in (("cat", "001"), ("pot1", "020")):
        al, nr, rad, sat, _ = LD.load_photo(data / obj, photo)
        mask = np.any(nr != 0, axis=-1)
        img = RGBNImage(albedo=al.astype(np.float32), normals=nr.astype(np.float32),
                        shaded=np.clip(rad, 0, None).astype(np.float32), mask=mask, saturated=sat)
        strokes = S.load(HERE / "sketches" / f"{obj}_{photo}.json")
        # the demo's step moved onto the object: a bulge on its right side
        ys, xs = np.nonzero(mask)
        cx, cy = xs.mean(), ys.mean()
        r = 0.25 * (xs.max() - xs.min())
        t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
        roi = np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], 1)
        tt = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 40)
        target = np.stack([cx + 1.25 * r * np.cos(tt), cy + r * np.sin(tt)], 1)
        sk2 = S.Sketch(steps=[S.Step(roi=roi, target=target)], light=strokes.light)
        try:
            rows[obj] = h(P.warp(img, sk2))
        except Exception as e:
            rows[obj] = "ERR " + str(e)[:80]
json.dump(rows, sys.stdout, indent=1)
print()
