"""The README's relighting picture (docs/relight_shadows.png): two pairs of
``relight_diligent.py`` (cat 024 -> 089, pot1 008 -> 081), photo j, photo k, the oracle, the
model alone and the pipeline, each with its relative MAE against photo k.

    .venv/bin/python benchmarks/relight_picture.py [--data DIR] [OUT.png]
"""

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "src"))

import relight_diligent as RB  # noqa: E402
from light_diligent import data_folder, load_photo  # noqa: E402

from rgbnwarp import light  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.sketch import Sketch, load as load_sketch  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("out", nargs="?", default=str(HERE.parent / "docs" / "relight_shadows.png"))
parser.add_argument("--data", default=None)
args = parser.parse_args()
data = data_folder(args.data)
rows = []
alllabels = []
for obj, j, k in (("cat", "024", "089"), ("pot1", "008", "081")):
    folder = data / obj
    albedo, normals, rad, sj, lj = load_photo(folder, j)
    _, _, pk, sk, lk = load_photo(folder, k)
    mask = np.linalg.norm(normals, axis=-1) > 0
    rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32), rad.astype(np.float32), mask, saturated=sj)
    strokes = load_sketch(HERE / "sketches" / f"{obj}_{j}.json").light
    hl, mt = light.stroke_pixels(strokes, rgbn.shape)
    est = light.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=mask, saturated=sj)
    res = warp(rgbn, Sketch([], strokes), lighting=est, light=RB.az_el(lk), fill="none")
    model = light.shade(rgbn.albedo, rgbn.normals, res.new_lighting)
    oracle = albedo * np.maximum(normals @ lk, 0)[..., None]
    s = np.percentile(pk[mask], 99.5)
    def tone(x, label):
        x = np.where(mask[..., None], x, 0)
        v = np.clip(x / s, 0, 1)
        v = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
        img = (v * 255).astype(np.uint8)[..., ::-1].copy()
        labels.append(label)
        return img
    labels = []
    sel = np.repeat((mask & ~sj & ~sk)[..., None], 3, 2)
    e = lambda x: RB.rel_mae(x, pk, sel)
    row = [tone(rad, f"photo {j} (input)"), tone(pk, f"photo {k} (target)"),
           tone(oracle, f"oracle {e(oracle):.3f}"), tone(model, f"model alone {e(model):.3f}"),
           tone(res.result, f"pipeline {e(res.result):.3f}")]
    row = np.hstack(row)
    rows.append(row)
    alllabels.append(labels)
w = max(r.shape[1] for r in rows)
rows = [cv2.resize(r, (w, int(r.shape[0] * w / r.shape[1])), interpolation=cv2.INTER_AREA) for r in rows]
img = np.vstack(rows)
scale = 1100 / img.shape[1]
img = cv2.resize(img, (1100, int(img.shape[0] * scale)), interpolation=cv2.INTER_AREA)
y = 0
for r, labels in zip(rows, alllabels):
    hgt = int(round(r.shape[0] * scale))
    for i, lab in enumerate(labels):
        cv2.putText(img, lab, (i * 220 + 5, y + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    y += hgt
cv2.imwrite(args.out, img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
print(args.out, img.shape)
