"""Hashes of what the stages make outside the warp's pictures, to compare two versions of rgbnwarp.

``picture_hashes.py`` covers the warp; this covers what it does not reach: photometric stereo
(robust and least squares, the first 12 photos of DiLiGenT cat: buffers, residual, outlier
fraction, report without its times), single-photo normals (round profile refined, flat
unrefined) and the light's estimate under five option sets, on the photometric-stereo result.
A refactor that promises the same results must print the same table.

    PYTHONPATH=src python benchmarks/stage_hashes.py [--data DIR] > after.json
"""
import hashlib
import json
import os
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np

warnings.simplefilter("ignore")
from rgbnwarp import light as L  # noqa: E402
from rgbnwarp.capture import photometric_stereo  # noqa: E402
from rgbnwarp.normals import estimate_normals  # noqa: E402

HERE = Path(__file__).resolve().parent


def h(*arrays):
    m = hashlib.sha256()
    for a in arrays:
        m.update(np.ascontiguousarray(a).tobytes())
    return m.hexdigest()[:16]


def hj(obj):
    return hashlib.sha256(json.dumps(obj, default=str).encode()).hexdigest()[:12]


def main():
    data = Path(sys.argv[sys.argv.index("--data") + 1]) if "--data" in sys.argv else Path(
        os.environ.get("RGBNWARP_DATA") or HERE.parent.parent / "shared" / "data")
    cat = data / "cat"
    if not cat.is_dir():
        sys.exit(f"DiLiGenT cat not found under {data}: give --data DIR")
    files = sorted(cat.glob("[0-9][0-9][0-9].png"))[:12]
    dirs = np.loadtxt(cat / "light_directions.txt")[:12]
    ints = np.loadtxt(cat / "light_intensities.txt")[:12]
    mask = cv2.imread(str(cat / "mask.png"), 0) > 127
    out = {}
    for method in ("robust", "ls"):
        cap = photometric_stereo([str(f) for f in files], dirs, ints, mask, method=method,
                                 quantization="floor")
        r = cap.rgbn
        rep = {k: v for k, v in cap.report.items() if k != "seconds"}
        out[f"capture {method}"] = (h(r.albedo, r.normals, r.shaded, r.mask, cap.residual,
                                      cap.outlier_fraction) + " " + hj(rep))
    for profile, refine in (("round", True), ("flat", False)):
        nr = estimate_normals(r.shaded, mask, profile=profile, refine=refine)
        rep = {k: v for k, v in nr.report.items() if k != "seconds"}
        out[f"normals {profile} refine={refine}"] = (
            h(nr.rgbn.albedo, nr.rgbn.normals, nr.inflated, nr.height, nr.residue) + " " + hj(rep))
    # strokes from the least-squares result: its brightest 200 pixels (for their albedo) and
    # 600 around the median
    al, n, sh = r.albedo, r.normals, r.shaded
    ratio = sh.mean(-1) / np.maximum(al.mean(-1), 1e-6)
    ys, xs = np.nonzero(r.mask)
    order = np.argsort(ratio[ys, xs])
    hl = np.zeros(mask.shape, bool)
    mt = np.zeros(mask.shape, bool)
    top, mid = order[-200:], order[len(order) // 2 - 300: len(order) // 2 + 300]
    hl[ys[top], xs[top]] = True
    mt[ys[mid], xs[mid]] = True
    for kw in ({}, {"method": "paper"}, {"light_color": True},
               {"shadows": False, "specular_color": True}, {"highlight_weight": 1.0}):
        try:
            lt = L.estimate_lighting(al, n, sh, hl, mt, mask=r.mask, warn=False, **kw)
            out[f"light {kw}"] = hj(lt.to_dict())
        except Exception as e:  # an error is a result too: the same one on both versions
            out[f"light {kw}"] = "ERR " + str(e)[:60]
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
