"""Photometric stereo on real photos (DiLiGenT): normals' angular error and time.

For each object, run :func:`rgbnwarp.capture.photometric_stereo` on its photos
(decoded from the PNG files, mask from ``mask.png``) with plain least squares and
with the robust estimator, each with the two readings of the 8-bit codes:

- ``round``: code c is the value c / 255 (what the data README's least-squares
  figures use: ball 4.61, cat 8.77, pot1 10.08 degrees);
- ``floor``: code c is c + 1/2 (the 8-bit crops are the high byte of 16-bit
  raw values, ``v16 >> 8``, so c stands for [c, c + 1)); ``--quantization floor``.

and print the mean and median angular error against ``normal_gt.npy`` inside
the mask (pixels left unsolved count as 90 degrees), the robust/LS ratio in the
same run, and the median wall time of the whole call (reading the 96 PNGs
included) over ``--repeats`` runs, and its CPU time (all threads: on a busy machine the
wall time waits for cores, the CPU time does not; on an idle one the wall time is at most
the CPU time). ``ball_full16`` (12 of the 96 photos, 16-bit)
is listed when present.

Then the mirror-sphere calibration: a chrome ball of radius ``--sphere-radius``
px is rendered under each of the ball's 96 calibrated light directions (a
narrow lobe around the mirror reflection, clipped at 1 like a saturated photo)
and the lights are read back from the highlights; the table gives the mean and
largest angular error.

    .venv/bin/python benchmarks/capture_diligent.py [--data DIR] [--repeats N] [OBJECT ...]
    .venv/bin/python benchmarks/capture_diligent.py --docs-preview docs/capture.png

``--docs-preview`` instead photographs the demo's glossy ball under 24 rendered
lights (16-bit linear PNGs in a DiLiGenT-layout folder), runs ``rgbnwarp capture``
on it and copies the preview picture (the README's; rendered, because the
DiLiGenT photos may not be redistributed).

The data folder defaults to $RGBNWARP_DATA, then ../shared/data beside the checkout.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from rgbnwarp import io as buffers
from rgbnwarp.capture import SphereCircle, photometric_stereo, resolve_inputs, sphere_light

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import data_folder, format_table  # noqa: E402

HERE = Path(__file__).resolve().parent
OBJECTS = ("ball", "cat", "pot1", "ball_full16")


def errors(normals, gt, gt_mask, solved):
    """Angular errors (degrees) over the GT mask; unsolved pixels count as 90."""
    c = np.clip((normals[gt_mask].astype(np.float64) * gt[gt_mask]).sum(axis=1), -1, 1)
    err = np.degrees(np.arccos(c))
    err[~solved[gt_mask]] = 90.0
    return err


def run_object(folder, repeats):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ball_full16 ships 12 of its 96 listed photos
        ci = resolve_inputs([folder])
    gt = np.load(folder / "normal_gt.npy")
    mask = buffers.read_mask(ci.mask)
    photos = [str(p) for p in ci.photos]
    rows = {}
    for quant in ("round", "floor"):
        for method in ("ls", "robust"):
            times, cpu = [], []
            for _ in range(repeats):
                t, c = time.perf_counter(), time.process_time()
                rgbn, rep = photometric_stereo(photos, ci.directions, ci.intensities, mask,
                                               colorspace="linear", quantization=quant,
                                               method=method)
                times.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
            err = errors(rgbn.normals, gt, mask, rgbn.mask)
            rows[(quant, method)] = (err.mean(), float(np.median(err)), statistics.median(times),
                                     rep["unsolved_pixels"], rep["observations"]["outlier_fraction"],
                                     statistics.median(cpu))
    return len(photos), int(mask.sum()), rows


def sphere_benchmark(lights, radius):
    size = int(2 * radius + 20)
    circle = (size / 2 + 0.37, size / 2 - 0.21, radius)
    h = w = size
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (x - circle[0]) / radius, -(y - circle[1]) / radius
    inside = u * u + v * v < 1
    nz = np.sqrt(np.clip(1 - u * u - v * v, 0, None))
    refl = np.stack([2 * nz * u, 2 * nz * v, 2 * nz * nz - 1], axis=-1)
    sphere = SphereCircle(*circle)
    errs = []
    t = time.perf_counter()
    for l in lights:
        # a small source: lobe of about 6 degrees, clipped like a saturated photo
        img = np.where(inside, np.clip(0.03 + 1.5 * np.exp((refl @ l - 1) / 0.005), 0, 1), 0)
        d, _ = sphere_light(np.repeat(img[..., None], 3, axis=2), sphere, saturated=img >= 1)
        errs.append(np.degrees(np.arccos(np.clip(d @ l, -1, 1))))
    return np.array(errs), time.perf_counter() - t


def docs_preview(path):
    import shutil
    import tempfile

    from rgbnwarp.apps.cli import main as cli
    from rgbnwarp.apps.demo import render_scene

    rgbn, _ = render_scene()
    lights = []
    for i, el in enumerate((35.0, 55.0, 75.0)):
        for a in np.radians(np.arange(0, 360, 45) + 20 * i):
            e = np.radians(el)
            lights.append([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    lights = np.array(lights)
    n, alb = rgbn.normals.astype(np.float64), rgbn.albedo.astype(np.float64)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "ball"
        folder.mkdir()
        enc = buffers.ImageEncoding("uint16", "linear", 3, ".png")
        names = []
        for k, l in enumerate(lights):
            nl = np.clip(n @ l, 0, None)
            hv = (l + [0, 0, 1]) / np.linalg.norm(l + [0, 0, 1])
            img = 0.8 * alb * nl[..., None] + 0.5 * (np.clip(n @ hv, 0, None) ** 60 * (nl > 0))[..., None]
            names.append(f"{k + 1:03d}.png")
            buffers.write_image(folder / names[-1], np.clip(img, 0, 1), enc)
        (folder / "filenames.txt").write_text("\n".join(names) + "\n")
        np.savetxt(folder / "light_directions.txt", lights)
        buffers.write_mask(folder / "mask.png", rgbn.mask)
        if cli(["capture", str(folder), "--out", str(Path(tmp) / "out")]) != 0:
            sys.exit("capture failed")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(tmp) / "out" / "preview.png", path)
    print(f"wrote {path}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("objects", nargs="*", default=list(OBJECTS))
    ap.add_argument("--data", help="folder holding ball/, cat/, pot1/")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sphere-radius", type=float, default=60.0)
    ap.add_argument("--docs-preview", metavar="PNG", help="write the README's preview picture and stop")
    args = ap.parse_args(argv)
    if args.docs_preview:
        docs_preview(args.docs_preview)
        return
    data = data_folder(args.data)
    # compile the kernels outside the timings
    ci = resolve_inputs([data / "ball"])
    photometric_stereo([str(p) for p in ci.photos[::7]], ci.directions[::7], ci.intensities[::7],
                       colorspace="linear")
    table = []
    for obj in args.objects:
        folder = data / obj
        if not (folder / "normal_gt.npy").is_file():
            print(f"skipping {obj}: not in {data}")
            continue
        k, px, rows = run_object(folder, args.repeats)
        for quant in ("round", "floor"):
            ls = rows[(quant, "ls")]
            rb = rows[(quant, "robust")]
            for method, r in (("ls", ls), ("robust", rb)):
                table.append([obj, k, f"{px:,}", quant, method, f"{r[0]:.2f}", f"{r[1]:.2f}",
                              "" if method == "ls" else f"{100 * (1 - rb[0] / ls[0]):.0f}%",
                              r[3], f"{100 * r[4]:.0f}%", f"{r[2]:.2f}", f"{r[5]:.2f}"])
    print(format_table(["object", "photos", "pixels", "codes", "method", "mean deg", "median deg",
                        "below LS", "unsolved", "rejected", "time s", "cpu s"], table))
    lights = np.loadtxt(data / "ball" / "light_directions.txt")
    errs, secs = sphere_benchmark(lights, args.sphere_radius)
    print()
    print(format_table(["mirror sphere", "lights", "radius px", "mean deg", "max deg", "time s"],
                       [["rendered", len(lights), f"{args.sphere_radius:g}", f"{errs.mean():.3f}",
                         f"{errs.max():.3f}", f"{secs:.2f}"]]))


if __name__ == "__main__":
    main()
