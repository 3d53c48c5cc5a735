"""Light-direction accuracy on real photometric-stereo data (DiLiGenT).

For each object and each photo with a stroke file in ``benchmarks/sketches/``
(``<object>_<photo>.json``, light strokes placed by looking at the photo),
estimate the light from the ground-truth normals, the least-squares albedo
(clamped at 0) and the photo divided by its light intensity, and print the
angular error of the light direction against the calibrated one, for the
default estimator, for the same estimator with every pixel weighted alike
(``highlight_weight=1``, the default before the highlight was weighted), and
for the paper's plain least squares, in the same run.

    .venv/bin/python benchmarks/light_diligent.py [--data DIR] [OBJECT ...]

The data folder defaults to $RGBNWARP_DATA, then ../shared/data beside the
checkout (see /work/shared/data/README.md for the conventions).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from rgbnwarp import light as SH
from rgbnwarp.errors import RGBNWarpError
from rgbnwarp.sketch import load as load_sketch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import data_folder  # noqa: E402

HERE = Path(__file__).resolve().parent
OBJECTS = ("ball", "cat", "pot1", "ball_full16")


def load_photo(folder: Path, photo: str):
    """albedo, normals (zero outside the mask), radiance, saturated, calibrated light."""
    raw = cv2.imread(str(folder / f"{photo}.png"), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return None
    raw = raw[..., ::-1]  # BGR -> RGB
    top = 65535 if raw.dtype == np.uint16 else 255
    row = int(photo) - 1  # line k of the light files is photo k (filenames.txt)
    intensities = np.loadtxt(folder / "light_intensities.txt")[row]
    light = np.loadtxt(folder / "light_directions.txt")[row]
    radiance = raw.astype(np.float64) / top / intensities
    saturated = (raw >= top).any(-1)
    mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    normals = np.load(folder / "normal_gt.npy").astype(np.float64)
    normals[~mask] = 0.0
    albedo = np.maximum(np.load(folder / "albedo_ls.npy").astype(np.float64), 0.0)
    return albedo, normals, radiance, saturated, light


def angle_deg(u, v):
    c = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def run(data: Path, objects):
    summary = []
    for obj in objects:
        files = sorted(HERE.glob(f"sketches/{obj}_[0-9][0-9][0-9].json"))
        if not files or not (data / obj).is_dir():
            continue
        print(f"\n{obj}")
        print(f"{'photo':>6} {'calibrated light':>26} {'joint (default)':>16} {'unweighted':>11} {'paper LS':>10} "
              f"{'highlight cue':>14} {'ms':>6}")
        errors = {"joint": [], "even": [], "paper": []}
        for path in files:
            photo = path.stem.split("_")[-1]
            loaded = load_photo(data / obj, photo)
            if loaded is None:
                continue
            albedo, normals, radiance, saturated, light = loaded
            strokes = load_sketch(path).light
            highlight, midtone = SH.stroke_masks(strokes, radiance.shape[:2])
            cells = {}
            cue = "-"
            elapsed = 0.0
            for method in ("joint", "even", "paper"):
                try:
                    t0 = time.perf_counter()
                    options = {"method": "paper"} if method == "paper" else {}
                    if method == "even":
                        options["highlight_weight"] = 1.0
                    est = SH.estimate_lighting(albedo, normals, radiance, highlight, midtone,
                                                    saturated=saturated, **options)
                    if method == "joint":
                        elapsed = 1e3 * (time.perf_counter() - t0)
                        cue_dir = (est.diagnostics or {}).get("highlight", {}).get("cue_direction")
                        if cue_dir is not None:
                            cue = f"{angle_deg(cue_dir, light):.2f}"
                    err = angle_deg(est.direction, light)
                    errors[method].append(err)
                    cells[method] = f"{err:.2f}"
                except RGBNWarpError as exc:
                    retry = None
                    if method == "paper" and str(exc).startswith("highlight stroke"):
                        # the paper's light comes from the midtones alone: score its direction even
                        # when its specular step rejects the highlight stroke (marked *)
                        try:
                            retry = SH.estimate_lighting(
                                albedo, normals, radiance, np.zeros_like(highlight), midtone & ~highlight,
                                saturated=saturated, method="paper")
                        except RGBNWarpError:
                            retry = None
                    if retry is not None:
                        err = angle_deg(retry.direction, light)
                        errors[method].append(err)
                        cells[method] = f"{err:.2f}*"
                    else:
                        # a failed estimate counts as 90 degrees in the median
                        errors[method].append(90.0)
                        cells[method] = "failed"
                    print(f"   ({method} on {photo}: {exc})")
            lx, ly, lz = light
            print(f"{photo:>6} ({lx:+.3f}, {ly:+.3f}, {lz:+.3f}) {cells['joint']:>16} {cells['even']:>11} "
                  f"{cells['paper']:>10} {cue:>14} {elapsed:6.0f}")
        med = {k: statistics.median(v) for k, v in errors.items()}
        print(f"{'median':>6} {'':>26} {med['joint']:>16.2f} {med['even']:>11.2f} {med['paper']:>10.2f}")
        summary.append((obj, len(errors["joint"]), med["joint"], med["even"], med["paper"]))
    print("\n* the paper's specular step rejected the highlight stroke; its midtone light is scored")
    print("angular error of the light direction, median per object (degrees)")
    print(f"{'object':<12} {'photos':>6} {'joint (default)':>16} {'unweighted':>11} {'paper LS':>10}")
    for obj, count, joint, even, paper in summary:
        print(f"{obj:<12} {count:>6} {joint:>16.2f} {even:>11.2f} {paper:>10.2f}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("objects", nargs="*", default=list(OBJECTS))
    parser.add_argument("--data", default=None)
    args = parser.parse_args(argv)
    run(data_folder(args.data), args.objects)


if __name__ == "__main__":
    main()
