"""Single-photo normals on real data (DiLiGenT ball, cat, pot1): accuracy, relit warp, speed;
and on rendered objects with known normals (``--scene rendered``: the docs' picture).

For each object, one photo (``--photo``, default 008) divided by its light
intensity, and the mask as given: the mean (and median) angular error of the
estimated normals against the ground truth, from the silhouette alone and after
the shading refinement, for three sources of the light:

``calibrated``
    the dataset's calibrated direction (ambient 0; the albedo level is fitted);
``strokes``
    estimated from the hand-placed strokes of ``benchmarks/sketches/<object>_<photo>.json``
    (placed by looking at the photo) with the inflated normals;
``auto``
    estimated from pixels chosen by brightness (``rgbnwarp.normals.auto_light_masks``).

The "kept height" column is the refinement with the height scale held at the
inflation's own (``RefineSettings(scales=None)``, ``--keep-height``): the
per-pixel step alone.

Then the relit warp on the ball: one bulge step built around the ball (its right
side pushed out, left arc fixed) with the strokes above, warped once with the
ground-truth normals and the least-squares albedo and once with the estimated
normals and albedo (strokes light), both by ``rgbnwarp.warp.warp`` from the
same photo; the table gives the mean absolute difference of the two results
inside Λ (linear).

Last, the time of the library call ``estimate_normals`` for a 0.25-Mpx ROI (a
500 x 500 box holding a disc) inside a 6000 x 4000 (24 Mpx) photo, median of
repeats, beside the same ROI in a photo just larger than it (the photo's size
should not matter), a small ROI (160 x 160) in the 24-Mpx photo, and the
silhouette step alone (``refine=False``), all in the same run.

    .venv/bin/python benchmarks/normals_diligent.py [--data DIR] [--photo 008] [--repeats 3]
    .venv/bin/python benchmarks/normals_diligent.py --keep-rules 001,008,010,020,024,059
    PYTHONPATH=src:benchmarks python benchmarks/normals_diligent.py --scene rendered --picture docs/normals.png

The data folder defaults to $RGBNWARP_DATA, then ../shared/data beside the checkout.
``--picture`` of the data must be written outside docs/: the DiLiGenT photos may not be
redistributed. ``--scene rendered`` needs no data: the same table and picture on rendered
objects with known normals (``benchmarks/_rendered.py``: a plain ball, a sitting figure with
relief and painted spots, a pot with a collar, a knob, ribs and painted bands), the light given
(the render's own) or from strokes placed with the render's truth; the picture is docs/normals.png.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from _common import data_folder, format_table, time_median  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.constraints import build_constraints  # noqa: E402
from rgbnwarp.normals import RefineSettings, angular_error, estimate_normals  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.light import Lighting  # noqa: E402
from rgbnwarp.sketch import Sketch, Step  # noqa: E402
from rgbnwarp.sketch import load as load_sketch  # noqa: E402

HERE = Path(__file__).resolve().parent
OBJECTS = ("ball", "cat", "pot1")


def load_photo(folder: Path, photo: str):
    raw = cv2.imread(str(folder / f"{photo}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    row = int(photo) - 1  # line k of the light files is photo k
    intensity = np.loadtxt(folder / "light_intensities.txt")[row]
    direction = np.loadtxt(folder / "light_directions.txt")[row]
    radiance = (raw.astype(np.float64) / 255.0 / intensity).astype(np.float32)
    mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    gt = np.load(folder / "normal_gt.npy")
    albedo = np.maximum(np.load(folder / "albedo_ls.npy"), 0.0)
    return radiance, (raw >= 255).any(-1), mask, direction, gt, albedo


def angle(u, v):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(u, v))))))


def bulge_step(mask):
    """A bulge of the object's right side (like the demo's), around the mask's disc."""
    rows, cols = np.nonzero(mask)
    cx, cy = cols.mean(), rows.mean()
    r = math.sqrt(mask.sum() / math.pi)
    big = r + 3.0
    a = 60.0
    t = np.radians(np.linspace(-a, a, 41))
    moving = np.stack([cx + big * np.cos(t), cy + big * np.sin(t)], 1)
    lo, hi = moving[-1], moving[0]
    s = np.linspace(0, 1, 21)[1:-1, None]
    mid = np.array([cx - 0.05 * r, cy])
    fixed = (1 - s) ** 2 * lo + 2 * s * (1 - s) * mid + s ** 2 * hi
    bulge = big + 0.30 * r * np.cos(t * 90.0 / a) ** 2
    target = np.stack([cx + bulge * np.cos(t), cy + bulge * np.sin(t)], 1)
    return Step(roi=np.concatenate([moving, fixed]), target=target, fixed=(float(cx - 0.3 * r), float(cy)))


def accuracy(data, photo):
    rows = []
    results = {}
    for obj in OBJECTS:
        img, sat, mask, direction, gt, _ = load_photo(data / obj, photo)
        stroke_file = HERE / "sketches" / f"{obj}_{photo}.json"
        sources = {"calibrated": {"lighting": Lighting(ambient=[0, 0, 0], direction=direction, intensity=1.0)}}
        if stroke_file.is_file():
            sources["strokes"] = {"light_strokes": load_sketch(stroke_file).light}
        sources["auto"] = {}
        for name, kw in sources.items():
            res, row = _accuracy_row(img, mask, sat, gt, direction, kw)
            rows.append([obj, name] + row)
            results[obj, name] = res
    print(f"\nnormals from one photo ({photo}.png), mean/median angular error vs ground truth (degrees)")
    print(format_table(["object", "light", "light err", "silhouette", "median", "refined", "median",
                        "change", "scale", "kept height", "s"], rows))
    return results


def _accuracy_row(img, mask, sat, gt, direction, kw):
    """One photo's normals estimated with the light source ``kw``: (result, the table's columns
    from "light err" on: silhouette and refined errors, the depth scale, the kept-height error, s)."""
    t0 = time.perf_counter()
    res = estimate_normals(img, mask, saturated=sat, **kw)
    seconds = time.perf_counter() - t0
    e0 = angular_error(res.inflated, gt, mask)
    e1 = angular_error(res.rgbn.normals, gt, mask)
    kept = estimate_normals(img, mask, saturated=sat, settings=RefineSettings(scales=None), **kw)
    e2 = angular_error(kept.rgbn.normals, gt, mask)
    return res, [f"{angle(res.lighting.direction, direction):.1f}",
                 f"{e0.mean():.2f}", f"{np.median(e0):.2f}", f"{e1.mean():.2f}", f"{np.median(e1):.2f}",
                 f"{e1.mean() - e0.mean():+.2f}", f"{res.report['refinement']['height_scale']:.2f}",
                 f"{e2.mean():.2f}", f"{seconds:.2f}"]


def relit_warp(data, photo, results):
    img, sat, mask, direction, gt, albedo = load_photo(data / "ball", photo)
    stroke_file = HERE / "sketches" / f"ball_{photo}.json"
    if not stroke_file.is_file():
        print(f"\n(no stroke file {stroke_file.name}: relit warp skipped)")
        return
    light = load_sketch(stroke_file).light
    sketch = Sketch(steps=[bulge_step(mask)], light=light)
    true_rgbn = RGBNImage(albedo.astype(np.float32), gt, img, mask=mask, saturated=sat)
    est = results["ball", "strokes"].rgbn
    est_rgbn = RGBNImage(est.albedo, est.normals, img, mask=mask, saturated=sat)
    region = build_constraints(sketch.steps[0], mask.shape).target_region
    rows = []
    ref = warp(true_rgbn, sketch, fill="none")
    for name, rgbn in (("estimated (refined)", est_rgbn),
                       ("estimated (silhouette)", RGBNImage(est.albedo, results["ball", "strokes"].inflated,
                                                            img, mask=mask, saturated=sat))):
        out = warp(rgbn, sketch, fill="none")
        diff = np.abs(out.result - ref.result)[region]
        colour = np.abs(out.color_warp - ref.result)[region]
        rows.append([name, f"{diff.mean():.4f}", f"{np.percentile(diff, 95):.4f}", f"{colour.mean():.4f}",
                     f"{ref.result[region].mean():.4f}"])
    print(f"\nrelit warp on the ball ({photo}.png, one bulge step, strokes light), inside Λ "
          f"({int(region.sum())} px), linear")
    print(format_table(["normals", "mean |diff|", "p95", "colour-only warp vs truth", "mean value"], rows))


def speed(repeats):
    rows = []
    base = None
    for side, photos in ((500, (("24 Mpx photo", (4000, 6000)), ("photo = ROI + 20 px", (520, 520)))),
                         (160, (("24 Mpx photo", (4000, 6000)),))):
        base = _speed_rows(side, photos, repeats, rows, base)
    print(f"\ntime of estimate_normals (library call), ROI = a disc in a square box, median of {repeats}; "
          "target 0.5 s for a 0.25-Mpx ROI")
    print(format_table(["ROI box", "photo", "refine", "mask px", "s", "vs first", "inflate s", "refine s",
                        "albedo s"], rows))


def _speed_rows(side, photos, repeats, rows, base):
    radius = side / 2 - 2
    yy, xx = np.mgrid[:side, :side].astype(np.float64)
    r2 = (xx - side / 2) ** 2 + (yy - side / 2) ** 2
    disc = r2 < radius ** 2
    nz = np.sqrt(np.maximum(0, 1 - r2 / radius ** 2))
    light = Lighting(ambient=[0.05] * 3, direction=[0.3, 0.4, 0.866], intensity=0.8)
    shade_small = (0.05 + 0.8 * np.maximum(0, (0.3 * (xx - side / 2) - 0.4 * (yy - side / 2)) / radius
                                           + 0.866 * nz)) * 0.6
    cases = []
    for label, shape in photos:
        photo = np.zeros(shape + (3,), np.float32)
        mask = np.zeros(shape, bool)
        y0, x0 = (shape[0] - side) // 2, (shape[1] - side) // 2
        photo[y0:y0 + side, x0:x0 + side] = np.where(disc, shade_small, 0.02)[..., None]
        mask[y0:y0 + side, x0:x0 + side] = disc
        cases.append((label, photo, mask))
    for label, photo, mask in cases:
        for refine in (True, False):
            t, res = time_median(lambda: estimate_normals(photo, mask, lighting=light, refine=refine),
                                 repeats=repeats, warmup=1)
            stages = res.report["seconds"]
            base = base or t
            rows.append([f"{side}x{side}", label, "yes" if refine else "no", f"{int(mask.sum())}", f"{t:.3f}",
                         f"{t / base:.2f}x", f"{stages['inflate']:.3f}", f"{stages.get('refine', 0.0):.3f}",
                         f"{stages['albedo']:.3f}"])
    if side >= 500:
        # a peer in the same run (its time follows the machine's load): SciPy's direct sparse solve
        # of the same mask's 5-point Poisson system
        import scipy.sparse as sps
        import scipy.sparse.linalg as spl

        d = sps.diags([np.full(side, 2.0), np.full(side - 1, -1.0), np.full(side - 1, -1.0)], [0, 1, -1])
        eye = sps.identity(side)
        keep = np.flatnonzero(disc.ravel())
        A = (sps.kron(eye, d) + sps.kron(d, eye)).tocsr()[keep][:, keep].tocsc()
        b = np.full(keep.size, 4.0)
        t, _ = time_median(lambda: spl.spsolve(A, b), repeats=repeats, warmup=1)
        rows.append([f"{side}x{side}", "peer: scipy spsolve of its Poisson system", "-", f"{keep.size}",
                     f"{t:.3f}", f"{t / base:.2f}x", "", "", ""])
    return base


ERROR_TOP = 45.0  # degrees shown as the top of the error colour scale
PANEL = 150  # picture panel height (pixels)


def picture(items, path):
    """Before/after: photo | silhouette normals | refined | ground truth | their errors | albedo, one row
    per object (error 0 to ERROR_TOP degrees, viridis).

    ``items``: (photo (H, W, 3) linear, mask (H, W), ground-truth normals (H, W, 3),
    ``NormalsResult``) per row."""
    from rgbnwarp.io.colour import ImageEncoding, linear_to_srgb8
    from rgbnwarp.io.files import write_image

    def norm8(n, mask):
        out = np.rint((np.clip(n, -1, 1) + 1) * 127.5).astype(np.uint8)
        out[~mask] = 0
        return out

    rows = []
    for img, mask, gt, res in items:
        disp = img / max(float(np.percentile(img[mask], 99.5)), 1e-6)
        albedo = res.rgbn.albedo / max(float(np.percentile(res.rgbn.albedo[mask], 99.5)), 1e-6)
        def error8(n):
            e = np.zeros(mask.shape)
            e[mask] = angular_error(n, gt, mask)
            out = cv2.applyColorMap(np.clip(e / ERROR_TOP * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
            out = out[..., ::-1].copy()  # OpenCV's BGR -> RGB
            out[~mask] = 0
            return out

        panels = [linear_to_srgb8(np.clip(disp, 0, 1)), norm8(res.inflated, mask), norm8(res.rgbn.normals, mask),
                  norm8(gt, mask), error8(res.inflated), error8(res.rgbn.normals),
                  linear_to_srgb8(np.clip(albedo, 0, 1) * mask[..., None])]
        h = PANEL
        panels = [cv2.resize(p, (int(round(p.shape[1] * h / p.shape[0])), h), interpolation=cv2.INTER_AREA)
                  for p in panels]
        rows.append(panels)
    labels = ["photo", "silhouette", "refined", "ground truth", "error: silhouette", "error: refined",
              "albedo"]
    widths = [max(max(r[k].shape[1] for r in rows), 8 * len(labels[k]) + 8) for k in range(len(labels))]
    canvas = np.full((22 + (PANEL + 4) * len(rows), sum(widths) + 4 * len(labels), 3), 255, np.uint8)
    x = 0
    for k in range(len(labels)):
        cv2.putText(canvas, labels[k], (x + 4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        for i, r in enumerate(rows):
            y = 22 + i * (PANEL + 4)
            off = (widths[k] - r[k].shape[1]) // 2  # narrower objects centred in their column
            canvas[y:y + PANEL, x + off:x + off + r[k].shape[1]] = r[k]
        x += widths[k] + 4
    write_image(path, canvas.astype(np.float32) / 255.0, ImageEncoding("uint8", "linear", 3, ".png"),
                png_compression=9)
    print(f"\nwrote {path} ({canvas.shape[1]}x{canvas.shape[0]}, {Path(path).stat().st_size / 1024:.0f} KB)")


def diligent_picture(data, photo, results, path):
    items = []
    for obj in OBJECTS:
        img, _, mask, _, gt, _ = load_photo(data / obj, photo)
        items.append((img, mask, gt, results.get((obj, "strokes")) or results[obj, "calibrated"]))
    picture(items, path)


RENDERED_LIGHT = dict(direction_az_el=(100.0, 60.0), ambient=[0.04, 0.04, 0.045], intensity=0.9,
                      specular=0.2, shininess=40.0)


def rendered(path=None):
    """The accuracy table (and the picture) on rendered objects with known normals
    (``benchmarks/_rendered.py``: a plain ball, a figure, a pot; Blinn-Phong with cast shadows and
    a rim darkening the model does not know), lit from above (azimuth 100, elevation 60 degrees).
    The light is given (the render's own, as a calibrated one) or estimated from strokes placed
    with the render's truth (``truth_strokes``); the picture shows the given light's rows."""
    import _rendered as R

    az, el = RENDERED_LIGHT["direction_az_el"]
    lighting = Lighting(direction=R.direction(az, el), **{k: v for k, v in RENDERED_LIGHT.items()
                                                           if k != "direction_az_el"})
    rows, items = [], []
    for scene in (R.ball(), R.figure(), R.pot()):
        img, lit = R.render(scene, lighting)
        sat = (img >= 1).any(-1)
        mask, gt = scene.mask, scene.normals
        sources = {"given": {"lighting": lighting},
                   "strokes": {"light_strokes": R.truth_strokes(scene, lighting, lit, sat)}}
        for name, kw in sources.items():
            res, row = _accuracy_row(img, mask, sat, gt, lighting.direction, kw)
            rows.append([scene.name, name] + row)
            if name == "given":
                items.append((img, mask, gt, res))
    print(f"\nnormals from one rendered photo (light from azimuth {az:.0f}, elevation {el:.0f} degrees), "
          "mean/median angular error vs the render's normals (degrees)")
    print(format_table(["object", "light", "light err", "silhouette", "median", "refined", "median",
                        "change", "scale", "kept height", "s"], rows))
    if path:
        picture(items, path)


def _outside_docs(parser, path):
    docs = (HERE.parent / "docs").resolve()
    if docs == Path(path).resolve().parent or docs in Path(path).resolve().parents:
        parser.error("--picture: the DiLiGenT photos may not be redistributed, so their picture does not "
                     "belong in docs/; write it elsewhere, or use --scene rendered for the docs' picture")


def keep_rules(data, photos, objects=("cat", "pot1", "ball")):
    """What the refinement keeps under each ``RefineSettings.keep`` rule, on the demo's textured
    ball (truth: the rendered sphere) and on DiLiGenT photos (light from the hand-placed strokes):
    the data term (``sqrt(2 E_data)``, what the CLI prints since 2026-12-25), the symmetric RMS
    (what it printed before) and the mean angular error against the truth, start -> kept."""
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    cases = []
    rgbn, _ = render_scene()
    cases.append(("demo ball", rgbn.shaded, rgbn.saturated, rgbn.mask, rgbn.normals, demo_sketch().light))
    for obj in objects:
        for photo in photos:
            stroke_file = HERE / "sketches" / f"{obj}_{photo}.json"
            if not stroke_file.is_file():
                continue
            img, sat, mask, _, gt, _ = load_photo(data / obj, photo)
            cases.append((f"{obj}/{photo}", img, sat, mask, gt, load_sketch(stroke_file).light))
    rows = []
    for name, img, sat, mask, gt, strokes in cases:
        for keep in ("last", "data", "rms"):
            res = estimate_normals(img, mask, saturated=sat, light_strokes=strokes,
                                   settings=RefineSettings(keep=keep))
            ref = res.report["refinement"]
            e0 = angular_error(res.inflated, gt, mask).mean()
            e1 = angular_error(res.rgbn.normals, gt, mask).mean()
            rows.append([name, keep, f"{ref['data_error_before']:.4f} -> {ref['data_error_after']:.4f}",
                         f"{ref['data_rms_before']:.3f} -> {ref['data_rms_after']:.3f}",
                         f"{ref['height_scale']:.2f}", ref["kept"], f"{e0:.2f} -> {e1:.2f}"])
    print("\nwhat the shading refinement keeps, by RefineSettings.keep (strokes light; last = before 2026-12-25)")
    print(format_table(["photo", "keep", "data term", "symmetric RMS", "scale", "kept",
                        "mean error vs truth (deg)"], rows))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", help="DiLiGenT folder (default: $RGBNWARP_DATA, ../shared/data)")
    p.add_argument("--photo", default="008", help="photo number (default 008)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--speed-only", action="store_true", help="only the timing table")
    p.add_argument("--picture", metavar="PNG", help="also write the before/after picture")
    p.add_argument("--scene", choices=("diligent", "rendered"), default="diligent",
                   help="diligent (default): the tables on the data; rendered: the table and the picture "
                        "(docs/normals.png) on rendered objects with known normals, no data needed")
    p.add_argument("--keep-rules", metavar="PHOTOS",
                   help="only the table of what the refinement keeps under each rule, for these "
                        "comma-separated photos (e.g. 001,008,010,020,024,059) and the demo's ball")
    args = p.parse_args(argv)
    if args.keep_rules:
        keep_rules(data_folder(args.data), args.keep_rules.split(","))
        return
    if args.speed_only:
        speed(args.repeats)
        return
    if args.scene == "rendered":
        rendered(args.picture)
        return
    if args.picture:
        _outside_docs(p, args.picture)
    data = data_folder(args.data)
    results = accuracy(data, args.photo)
    relit_warp(data, args.photo, results)
    if args.picture:
        diligent_picture(data, args.photo, results, args.picture)
    if not args.skip_speed:
        speed(args.repeats)


if __name__ == "__main__":
    main()
