"""Light-direction accuracy on real photometric-stereo data (DiLiGenT).

For each object and each photo with a stroke file in ``benchmarks/sketches/``
(``<object>_<photo>.json``, light strokes placed by looking at the photo),
estimate the light from the ground-truth normals, the least-squares albedo
(clamped at 0) and the photo divided by its light intensity, and print the
angular error of the light direction against the calibrated one, for the
default estimator, for the same estimator with every pixel weighted alike
(``highlight_weight=1``, the default before the highlight was weighted), and
for the paper's plain least squares, in the same run.

    .venv/bin/python benchmarks/light_diligent.py [--data DIR] [--colour] [OBJECT ...]

``--colour``: the light's colour instead (:func:`run_colour`). DiLiGenT's lights are coloured
and calibrated; a photo divided by the mean of its three intensities keeps the colour, which the
estimator should find (``light_color=None``, the default, and ``light_color=True``). Per object:
the colour's error against the calibrated one (intensity / its mean; largest channel, in % of
the mean), how often it was kept, the colour the photo shows against the LS albedo under the
calibrated light (the floor of that error), the default's colour on the divided photos (white
light), and the direction error and the ambient per channel of the divided photo, the
coloured photo with a white light (``light_color=False``, the estimator before the colour) and
with the colour.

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


def light_colour(folder: Path, photo: str):
    """Photo's calibrated light colour: its RGB intensity over the intensity's mean (mean 1)."""
    intensities = np.loadtxt(folder / "light_intensities.txt")[int(photo) - 1]
    return intensities / intensities.mean()


def photo_colour(albedo, normals, radiance, saturated, light):
    """The colour the photo itself shows against the albedo under its calibrated light: per
    channel the median ratio of the radiance to ``albedo * n.l`` over the well-lit
    (``n.l >= 0.3``), unsaturated pixels of the mask whose albedo is not near black, over its
    mean (a median: highlights and the ball's specular spots baked into the LS albedo stay out).
    On a photo that keeps its colour it is the calibrated colour times what the LS albedo's
    colour is off by: about the floor of an estimate's error against the calibrated colour."""
    dn = normals @ light
    use = (dn >= 0.3) & ~saturated & (np.abs(normals).sum(-1) > 0) & (albedo.min(-1) > 0.02)
    ratio = np.median(radiance[use] / (albedo[use] * dn[use, None]), axis=0)
    return ratio / ratio.mean()


def load_photo(folder: Path, photo: str, *, keep_colour=False):
    """albedo, normals (zero outside the mask), radiance, saturated, calibrated light.

    The radiance is the photo divided by its light's RGB intensity (neutral light), or with
    ``keep_colour`` by the mean of the three intensities: the light's colour
    (:func:`light_colour`) stays in the photo, the LS albedo (fitted from divided photos) is
    neutral, so an estimator that fits a light colour should find the calibrated one.
    """
    raw = cv2.imread(str(folder / f"{photo}.png"), cv2.IMREAD_UNCHANGED)
    if raw is None:
        return None
    raw = raw[..., ::-1]  # BGR -> RGB
    top = 65535 if raw.dtype == np.uint16 else 255
    row = int(photo) - 1  # line k of the light files is photo k (filenames.txt)
    intensities = np.loadtxt(folder / "light_intensities.txt")[row]
    light = np.loadtxt(folder / "light_directions.txt")[row]
    if keep_colour:
        intensities = intensities.mean()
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


def sketched(data: Path, objects):
    """(object, its data folder, its sketch files) for the objects with both, in order."""
    for obj in objects:
        files = sorted(HERE.glob(f"sketches/{obj}_[0-9][0-9][0-9].json"))
        if files and (data / obj).is_dir():
            yield obj, data / obj, files


def run(data: Path, objects):
    summary = []
    for obj, _, files in sketched(data, objects):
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


WHITE = np.ones(3)


def colour_error(color, calibrated):
    """Largest |estimated - calibrated| over the channels, in % of the mean (both mean 1;
    None is white)."""
    return 100.0 * float(np.abs((WHITE if color is None else np.asarray(color)) - calibrated).max())


def _rgb(v):
    return "white" if v is None else "/".join(f"{x:.3f}" for x in v)


def run_colour(data: Path, objects):
    """The light's colour, estimated from photos that keep it (divided by the mean intensity).

    Per photo with strokes: the default estimate of the divided photo (as in :func:`run`), then
    of the photo that keeps the colour with a white light (``light_color=False``: the estimator
    before the colour), the default (``light_color=None``: a colour where the data ask for it)
    and a colour always fitted (``light_color=True``); and the default on the divided photo,
    whose colour should be white. Failed estimates count as 90 degrees and are left out of the
    colour and ambient figures.
    """
    variants = ("divided", "white", "default", "fit", "divided colour")
    options = {"divided": {}, "white": {"light_color": False}, "default": {"light_color": None},
               "fit": {"light_color": True}, "divided colour": {"light_color": None}}
    summary = []
    for obj, _, files in sketched(data, objects):
        print(f"\n{obj}: light colour (photos divided by the mean intensity keep it)")
        print(f"{'photo':>6} {'calibrated':>17} {'default':>17} {'fit':>17} {'Δ% default':>10} {'Δ% fit':>7} "
              f"{'divided':>17}  direction error: divided / white / default / fit")
        rows = []
        for path in files:
            photo = path.stem.split("_")[-1]
            divided = load_photo(data / obj, photo)
            if divided is None:
                continue
            kept = load_photo(data / obj, photo, keep_colour=True)
            calibrated = light_colour(data / obj, photo)
            strokes = load_sketch(path).light
            light = divided[4]
            highlight, midtone = SH.stroke_masks(strokes, divided[2].shape[:2])
            row = {"calibrated": calibrated, "photo": photo_colour(*kept)}
            for name in variants:
                albedo, normals, radiance, saturated, _ = divided if name.startswith("divided") else kept
                try:
                    est = SH.estimate_lighting(albedo, normals, radiance, highlight, midtone,
                                                    saturated=saturated, **options[name])
                except RGBNWarpError as exc:
                    print(f"   ({name} on {photo}: {exc})")
                    row[name] = None
                    continue
                row[name] = (angle_deg(est.direction, light), est.ambient.copy(), est.color)
            rows.append(row)

            def cell(name, what):
                if row[name] is None:
                    return "failed"
                if what == "colour":
                    return _rgb(row[name][2])
                if what == "error":
                    return f"{colour_error(row[name][2], calibrated):.1f}"
                return f"{row[name][0]:.2f}"

            dirs = " / ".join(cell(name, "direction") for name in ("divided", "white", "default", "fit"))
            divided_colour = cell("divided colour", "colour")
            print(f"{photo:>6} {_rgb(calibrated):>17} {cell('default', 'colour'):>17} {cell('fit', 'colour'):>17} "
                  f"{cell('default', 'error'):>10} {cell('fit', 'error'):>7} {divided_colour:>17}  {dirs}")
        summary.append((obj, rows))

    def med(values):
        return statistics.median(values) if values else float("nan")

    print("\nlight colour from photos that keep it: max |Δ| over the channels against the calibrated "
          "colour (intensity / its mean), % of the mean; median and largest over the photos")
    print("(photo's own: the colour the photo shows against the LS albedo under the calibrated light, "
          "photo_colour(); divided: the default on the divided photos, whose light is white)")
    print(f"{'object':<12} {'photos':>6} {'photo own, median':>17} {'kept (default)':>14} {'default, median':>15} "
          f"{'default, max':>12} {'fit, median':>11} {'fit, max':>8} {'divided: kept':>13} "
          f"{'divided: max Δ from white':>25}")
    for obj, rows in summary:
        own = med([colour_error(r["photo"], r["calibrated"]) for r in rows])
        err = {name: [colour_error(r[name][2], r["calibrated"]) for r in rows if r[name] is not None]
               for name in ("default", "fit")}
        kept = sum(1 for r in rows if r["default"] is not None and r["default"][2] is not None)
        div = [r["divided colour"][2] for r in rows if r["divided colour"] is not None]
        div_kept = sum(1 for c in div if c is not None)
        div_err = max((colour_error(c, WHITE) for c in div), default=float("nan"))
        print(f"{obj:<12} {len(rows):>6} {own:>17.2f} {kept:>8} of {len(rows):<3} {med(err['default']):>15.2f} "
              f"{max(err['default'], default=float('nan')):>12.2f} {med(err['fit']):>11.2f} "
              f"{max(err['fit'], default=float('nan')):>8.2f} {div_kept:>7} of {len(div):<3} {div_err:>25.2f}")

    def by_variant(title, cell):
        print(f"\n{title}")
        print(f"{'object':<12} {'divided (default)':>17} {'colour kept, white':>18} {'colour kept, default':>20} "
              f"{'colour kept, fit':>16}")
        for obj, rows in summary:
            cells = [cell(rows, name) for name in ("divided", "white", "default", "fit")]
            print(f"{obj:<12} {cells[0]:>17} {cells[1]:>18} {cells[2]:>20} {cells[3]:>16}")

    def direction(rows, name):
        return f"{med([90.0 if r[name] is None else r[name][0] for r in rows]):.2f}"

    def ambient(rows, name):
        amb = [r[name][1] for r in rows if r[name] is not None]
        return "-" if not amb else "/".join(f"{x:.3f}" for x in np.median(amb, axis=0))

    by_variant("angular error of the light direction, median per object (degrees; a failed estimate "
               "counts 90)", direction)
    by_variant("ambient per channel (R/G/B), median per object", ambient)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("objects", nargs="*", default=list(OBJECTS))
    parser.add_argument("--data", default=None)
    parser.add_argument("--colour", action="store_true",
                        help="the light colour from photos that keep it, instead of the direction table")
    args = parser.parse_args(argv)
    if args.colour:
        run_colour(data_folder(args.data), args.objects)
    else:
        run(data_folder(args.data), args.objects)


if __name__ == "__main__":
    main()
