"""Global relighting against real photographs (DiLiGenT ball, cat, pot1).

Photo j (with the light strokes of ``benchmarks/sketches/<object>_<j>.json``, placed by
looking at the photo's brightness) is relit under the calibrated light of photo k by
``rgbnwarp.warp(..., light=(azimuth, elevation))`` -- global mode, the light and material
estimated from photo j's strokes, on the masked picture -- and compared with photo k inside
the mask: relative mean absolute error ``sum |result - photo k| / sum |photo k|`` over the
pixels unsaturated in both photos (all channels). Photos are divided by their light
intensities, the albedo is the least-squares one (clamped at 0), normals the ground truth.

Baselines in the same run, on the same pixels:

- no relight: photo j itself;
- model alone: the Blinn-Phong model under the new light, no residue;
- additive residue: the model plus the residue ``I - model`` carried as it is (how the
  global mode relit before the residue split);
- oracle: a Lambertian render with the calibrated light of photo k and the LS albedo
  (``albedo * max(n . l_k, 0)``): the light is known exactly, no specular, no residue;
- oracle x V (for reference): the oracle times the pipeline's cast-shadow visibility of the
  calibrated light (``rgbnwarp.light.visibility``);
- pipeline, no gain: the pipeline's cast shadows without the direct gain
  (``rgbnwarp.light.direct_gain``), i.e. how much of the pipeline's figure the shadows give.

Targets k: every eighth photo (001, 009, ..., 089); pairs are grouped by the angle between the
two calibrated lights (under / at least 55 degrees). The table gives the mean over the pairs
of each group, the ratio of the pipeline to the oracle, and the negative pixels of the
pipeline's results (there must be none).

    .venv/bin/python benchmarks/relight_diligent.py [--data DIR] [--colour] [OBJECT ...]

``--colour``: the colour group instead (:func:`run_colour`): the photos divided by the mean of
their intensities keep the light's colour; photo j is relit under photo k's calibrated
direction and colour (``light_color=`` k's intensity / its mean) and compared with photo k,
the oracle rendered with k's colour; baselines in the same run: a white light estimated and
kept (``light_color=False``: photo j's colour only in the carried ratios), the same relit with
k's colour, and the oracle without a colour.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "src"))

from light_diligent import data_folder, light_colour, load_photo, sketched  # noqa: E402

from rgbnwarp import light  # noqa: E402
from rgbnwarp.io.image import RGBNImage  # noqa: E402
from rgbnwarp.warp.run import warp  # noqa: E402
from rgbnwarp.sketch import Sketch, load as load_sketch  # noqa: E402

OBJECTS = ("ball", "cat", "pot1")
TARGETS = tuple(f"{k:03d}" for k in range(1, 97, 8))
SPLIT_DEG = 55.0


def angle_deg(u, v):
    c = float(np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def az_el(d):
    return math.degrees(math.atan2(d[1], d[0])), math.degrees(math.asin(max(-1.0, min(1.0, d[2]))))


def rel_mae(pred, ref, sel):
    return float(np.abs(pred[sel] - ref[sel]).sum() / max(np.abs(ref[sel]).sum(), 1e-12))


def _prepare(folder, path, j, estimates, *, keep_colour=False):
    """Photo j's buffers, strokes, estimates (one per entry of ``estimates``: options of
    ``estimate_lighting``) and, for the first estimate, what every pair reuses: the additive
    residue, the height field and the split without the old light's shadows."""
    albedo, normals, radiance, sat_j, light_j = load_photo(folder, j, keep_colour=keep_colour)
    mask = np.linalg.norm(normals, axis=-1) > 0
    rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32),
                     radiance.astype(np.float32), mask, saturated=sat_j)
    strokes = load_sketch(path).light
    hl, mt = light.stroke_pixels(strokes, rgbn.shape)
    ests = [light.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=mask,
                                    saturated=sat_j, **options) for options in estimates]
    est = ests[0]
    residue = light.residue(rgbn.shaded, rgbn.albedo, rgbn.normals, est)
    height = light.height_from_normals(rgbn.normals, mask)
    seen_j = light.visibility(rgbn.normals, mask, est.direction, height=height)
    no_gain = light.unshadow_split(light.split_residue(rgbn.shaded, rgbn.albedo, rgbn.normals, est, mask),
                                   seen_j)
    return dict(albedo=albedo, normals=normals, radiance=radiance, sat=sat_j, light=light_j, mask=mask,
                rgbn=rgbn, strokes=strokes, ests=ests, residue=residue, height=height, no_gain=no_gain)


def _scores(p, photo_k, sat_k, light_k, *, colour_k=None, new_colour=None):
    """The existing table's scores of one pair (photo j prepared by :func:`_prepare`, target k):
    the pipeline with photo j's first estimate, relit under ``light_k`` (and ``new_colour``
    when given: ``light_color=``), the oracle rendered with ``colour_k`` (white when None)."""
    rgbn, mask, albedo, normals, est = p["rgbn"], p["mask"], p["albedo"], p["normals"], p["ests"][0]
    changes = {} if new_colour is None else {"light_color": tuple(new_colour)}
    res = warp(rgbn, Sketch([], p["strokes"]), lighting=est, light=az_el(light_k), fill="none", **changes)
    new = res.new_lighting
    model = light.shade(rgbn.albedo, rgbn.normals, new)
    oracle = albedo * np.maximum(normals @ light_k, 0.0)[..., None]
    if colour_k is not None:
        oracle = oracle * colour_k
    seen_k = light.visibility(rgbn.normals, mask, new.direction, height=p["height"])
    shadows_only = light.relight_split(rgbn.albedo, rgbn.normals, p["no_gain"], new, known=mask,
                                       carry=light.light_change_carry(est, new), visibility=seen_k,
                                       out=rgbn.shaded.copy())
    sel = mask & ~p["sat"] & ~sat_k
    selc = np.repeat(sel[..., None], 3, axis=2)
    residue = p["residue"]
    scores = {
        "no relight": rel_mae(p["radiance"], photo_k, selc),
        "model alone": rel_mae(model, photo_k, selc),
        "additive residue": rel_mae(np.where(mask[..., None], model + residue, p["radiance"]),
                                    photo_k, selc),
        "pipeline": rel_mae(res.result, photo_k, selc),
        "oracle": rel_mae(oracle, photo_k, selc),
        "oracle x V": rel_mae(oracle * seen_k[..., None], photo_k, selc),
        "no gain": rel_mae(shadows_only, photo_k, selc),
        "negative": int((res.result[mask] < 0).sum()),
        "negative additive": int(((model + residue)[mask] < 0).sum()),
    }
    return scores, selc


def _group(light_j, light_k):
    return "< 55°" if angle_deg(light_j, light_k) < SPLIT_DEG else ">= 55°"


def _means(obj, groups, rows, label="pipeline/oracle"):
    for name, items in groups.items():
        if not items:
            continue
        mean = {key: float(np.mean([it[key] for it in items])) for key in items[0]}
        neg = sum(it["negative"] for it in items)
        neg_add = sum(it["negative additive"] for it in items)
        rows.append((obj, name, len(items), mean, neg, neg_add))
        print(f"{obj:5} {name:7} pairs {len(items):3}  {label} {mean['pipeline'] / mean['oracle']:.3f}",
              flush=True)


def _print_table(title, rows, extra=()):
    """The table: the existing columns, then ``extra`` ``(header, key)`` columns."""
    print()
    print(title)
    head = (f"| {'object':6} | {'light change':12} | {'pairs':>5} | {'no relight':>10} | {'model alone':>11} | "
            f"{'additive residue':>16} | {'pipeline, no gain':>17} | {'pipeline':>8} | {'oracle':>6} | "
            f"{'oracle x V':>10} | {'pipeline / oracle':>17} | {'negative px':>11} | {'negative px, additive':>21} |")
    head += "".join(f" {h:>{max(len(h), 7)}} |" for h, _ in extra)
    print(head)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|")
    for obj, name, count, m, neg, neg_add in rows:
        line = (f"| {obj:6} | {name:12} | {count:>5} | {m['no relight']:>10.3f} | {m['model alone']:>11.3f} | "
                f"{m['additive residue']:>16.3f} | {m['no gain']:>17.3f} | {m['pipeline']:>8.3f} | "
                f"{m['oracle']:>6.3f} | {m['oracle x V']:>10.3f} | {m['pipeline'] / m['oracle']:>16.3f}x | "
                f"{neg:>11} | {neg_add:>21} |")
        for h, key in extra:
            width = max(len(h), 7)
            base = key[:-len(" / oracle")] if key.endswith(" / oracle") else key
            if base not in m:
                line += f" {'n/a':>{width}} |"
            elif base != key:
                line += f" {m[base] / m['oracle']:>{width - 1}.3f}x |"
            else:
                line += f" {m[key]:>{width}.3f} |"
        print(line)


def run(data: Path, objects):
    rows = []
    for obj, folder, files in sketched(data, objects):
        targets = {k: load_photo(folder, k) for k in TARGETS}
        groups = {"< 55°": [], ">= 55°": []}
        for path in files:
            j = path.stem.split("_")[-1]
            p = _prepare(folder, path, j, [{}])
            for k, (_, _, photo_k, sat_k, light_k) in targets.items():
                if k == j:
                    continue
                scores, _ = _scores(p, photo_k, sat_k, light_k)
                groups[_group(p["light"], light_k)].append(scores)
        _means(obj, groups, rows)
    _print_table("relative mean absolute error against photo k (mean over pairs), DiLiGenT, global mode", rows)


def run_colour(data: Path, objects):
    """The colour group: photos divided by the mean of their intensities (the light's colour
    kept), photo j relit under photo k's calibrated direction and colour, against photo k.

    The table's columns are the existing ones, for the light and its colour estimated from
    photo j (``light_color=None``) and relit with ``light_color=`` photo k's colour; the oracle
    is rendered with photo k's colour. Then, in the same run: the pipeline with a white light
    estimated (``light_color=False``) and kept (photo j's colour carried only by the residue
    split's ratios: how the pipeline relit coloured photos before the light had a colour); the
    same white estimate relit with photo k's colour; and the oracle without a colour.
    """
    estimates = [{"light_color": None}, {"light_color": False}]
    rows = []
    for obj, folder, files in sketched(data, objects):
        targets = {k: load_photo(folder, k, keep_colour=True) + (light_colour(folder, k),) for k in TARGETS}
        groups = {"< 55°": [], ">= 55°": []}
        for path in files:
            j = path.stem.split("_")[-1]
            p = _prepare(folder, path, j, estimates, keep_colour=True)
            for k, (_, _, photo_k, sat_k, light_k, colour_k) in targets.items():
                if k == j:
                    continue
                scores, selc = _scores(p, photo_k, sat_k, light_k, colour_k=colour_k, new_colour=colour_k)
                for key, changes in (("white", {}), ("white, k's colour", {"light_color": tuple(colour_k)})):
                    res = warp(p["rgbn"], Sketch([], p["strokes"]), lighting=p["ests"][1], light=az_el(light_k),
                               fill="none", **changes)
                    scores[key] = rel_mae(res.result, photo_k, selc)
                oracle_white = p["albedo"] * np.maximum(p["normals"] @ light_k, 0.0)[..., None]
                scores["oracle, white"] = rel_mae(oracle_white, photo_k, selc)
                groups[_group(p["light"], light_k)].append(scores)
        _means(obj, groups, rows)
    _print_table("relative mean absolute error against photo k (mean over pairs), DiLiGenT, global mode, "
                 "photos keep the light's colour (divided by the mean intensity)", rows,
                 extra=(("pipeline, white light", "white"), ("white / oracle", "white / oracle"),
                        ("white light, k's colour", "white, k's colour"), ("oracle, white", "oracle, white")))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("objects", nargs="*", default=list(OBJECTS))
    parser.add_argument("--data", default=None)
    parser.add_argument("--colour", action="store_true",
                        help="the colour group (photos keep the light's colour) instead of the default table")
    args = parser.parse_args(argv)
    (run_colour if args.colour else run)(data_folder(args.data), args.objects)


if __name__ == "__main__":
    main()
