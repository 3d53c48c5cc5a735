"""The relighting picture of docs/lighting.md (docs/relight_shadows.png): photo j, photo k, the
oracle, the model alone and the pipeline, each with its relative MAE against photo k, one row
per object and light change.

``--scene rendered`` (the default, the picture in the docs): two rendered objects with known
3-D truth (``benchmarks/_rendered.py``: a sitting figure and a pot, textured, Blinn-Phong with
cast shadows and a darkening toward the outline the model does not know), each rendered under
two lights. Photo j's light and material are estimated from highlight and midtone strokes
placed with the render's truth (a dot on the highlight's peak, dots on lit mid-tones, as a user
places them by eye); the pipeline (``rgbnwarp.warp``, global mode, ``light=`` photo k's
direction) is given the true albedo and normals; the oracle is the Lambertian render of the
true albedo under photo k's true light (ambient and direct, no lobe, no shadow).

``--scene diligent``: the pairs of ``relight_diligent.py`` (cat 024 -> 089, pot1 008 -> 081)
on the DiLiGenT photos. That picture is made of the data, which may not be redistributed: it
needs an explicit OUT outside the repository's docs/.

    .venv/bin/python benchmarks/relight_picture.py [--scene rendered] [OUT.png]
    .venv/bin/python benchmarks/relight_picture.py --scene diligent [--data DIR] OUT.png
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

DOCS = HERE.parent / "docs"
WIDTH = 1100  # the picture's width; five panels a row
# the rendered pairs: object, photo j's light, photo k's light (azimuth, elevation in degrees)
RENDERED = (("figure", (70.0, 55.0), (200.0, 25.0)), ("pot", (60.0, 62.0), (195.0, 30.0)))
MATERIAL = dict(ambient=[0.06, 0.06, 0.065], intensity=0.85, specular=0.25, shininess=40.0)


def tone_row(panels, mask, scale):
    """Each linear panel black off ``mask``, divided by ``scale``, as 8-bit sRGB (BGR for OpenCV)."""
    out = []
    for x in panels:
        v = np.clip(np.where(mask[..., None], x, 0) / scale, 0, 1)
        v = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
        out.append((v * 255).astype(np.uint8)[..., ::-1].copy())
    return out


def relight(rgbn, strokes, saturated, light_k):
    """Photo j (``rgbn``) relit under ``light_k`` by the pipeline, with the light and material
    estimated from ``strokes``. Returns (pipeline result, model alone, the estimated lighting)."""
    hl, mt = light.stroke_pixels(strokes, rgbn.shape)
    est = light.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=rgbn.mask,
                                  saturated=saturated)
    res = warp(rgbn, Sketch([], strokes), lighting=est, light=RB.az_el(light_k), fill="none")
    return res.result, light.shade(rgbn.albedo, rgbn.normals, res.new_lighting), est


def diligent_rows(data):
    rows = []
    for obj, j, k in (("cat", "024", "089"), ("pot1", "008", "081")):
        folder = data / obj
        albedo, normals, rad, sj, lj = load_photo(folder, j)
        _, _, pk, sk, lk = load_photo(folder, k)
        mask = np.linalg.norm(normals, axis=-1) > 0
        rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32), rad.astype(np.float32), mask,
                         saturated=sj)
        strokes = load_sketch(HERE / "sketches" / f"{obj}_{j}.json").light
        result, model, _ = relight(rgbn, strokes, sj, lk)
        oracle = albedo * np.maximum(normals @ lk, 0)[..., None]
        sel = np.repeat((mask & ~sj & ~sk)[..., None], 3, 2)
        e = lambda x: RB.rel_mae(x, pk, sel)  # noqa: E731
        labels = [f"photo {j} (input)", f"photo {k} (target)", f"oracle {e(oracle):.3f}",
                  f"model alone {e(model):.3f}", f"pipeline {e(result):.3f}"]
        panels = tone_row([rad, pk, oracle, model, result], mask, np.percentile(pk[mask], 99.5))
        rows.append((panels, labels))
    return rows


def rendered_rows():
    import _rendered as R

    rows = []
    for name, (az_j, el_j), (az_k, el_k) in RENDERED:
        scene = getattr(R, name)()
        light_j = light.Lighting(direction=R.direction(az_j, el_j), **MATERIAL)
        light_k = light.Lighting(direction=R.direction(az_k, el_k), **MATERIAL)
        pj, lit_j = R.render(scene, light_j)
        pk, _ = R.render(scene, light_k)
        sj, sk = (pj >= 1).any(-1), (pk >= 1).any(-1)
        mask = scene.mask
        rgbn = RGBNImage(scene.albedo, scene.normals, pj, mask, saturated=sj)
        strokes = R.truth_strokes(scene, light_j, lit_j, sj)
        result, model, est = relight(rgbn, strokes, sj, light_k.direction)
        n = scene.normals.astype(np.float64)
        oracle = scene.albedo * (light_k.ambient + light_k.intensity * np.maximum(n @ light_k.direction, 0)[..., None])
        sel = np.repeat((mask & ~sj & ~sk)[..., None], 3, 2)
        e = lambda x: RB.rel_mae(x, pk, sel)  # noqa: E731
        print(f"{name}: light j az {az_j:.0f} el {el_j:.0f} -> k az {az_k:.0f} el {el_k:.0f} "
              f"({RB.angle_deg(light_j.direction, light_k.direction):.0f} deg apart; estimated light j "
              f"{RB.angle_deg(est.direction, light_j.direction):.1f} deg off); relative MAE vs photo k: "
              f"photo j {e(pj):.3f}, oracle {e(oracle):.3f}, model alone {e(model):.3f}, "
              f"pipeline {e(result):.3f}; pipeline/oracle {e(result) / e(oracle):.2f}; "
              f"negative pixels {int((result[mask] < 0).sum())}")
        labels = [f"photo j (az {az_j:.0f}, el {el_j:.0f})", f"photo k (az {az_k:.0f}, el {el_k:.0f})",
                  f"oracle {e(oracle):.3f}", f"model alone {e(model):.3f}", f"pipeline {e(result):.3f}"]
        panels = tone_row([pj, pk, oracle, model, result], mask, np.percentile(pk[mask], 99.5))
        rows.append((panels, labels))
    return rows


def compose(rows):
    """Five equal columns a row, each panel fitted into its cell, the labels in a strip above."""
    cell = WIDTH // 5
    strips = []
    for panels, labels in rows:
        h, w = panels[0].shape[:2]
        scale = min(cell / w, 240 / h)  # as large as the cell allows, at most 240 px tall
        ph, pw = int(round(h * scale)), int(round(w * scale))
        strip = np.zeros((ph + 22, WIDTH, 3), np.uint8)
        for i, (p, lab) in enumerate(zip(panels, labels)):
            x0 = i * cell + (cell - pw) // 2
            strip[22:, x0:x0 + pw] = cv2.resize(p, (pw, ph), interpolation=cv2.INTER_AREA)
            cv2.putText(strip, lab, (i * cell + 5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1,
                        cv2.LINE_AA)
        strips.append(strip)
    return np.vstack(strips)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", nargs="?", help="picture to write (default, rendered: docs/relight_shadows.png)")
    parser.add_argument("--scene", choices=("rendered", "diligent"), default="rendered")
    parser.add_argument("--data", default=None, help="DiLiGenT folder (--scene diligent)")
    args = parser.parse_args(argv)
    if args.scene == "diligent":
        if args.out is None or DOCS.resolve() in Path(args.out).resolve().parents:
            parser.error("--scene diligent: give OUT.png outside docs/ (the DiLiGenT photos may not be "
                         "redistributed, so no picture of them belongs in the repository)")
        rows = diligent_rows(data_folder(args.data))
    else:
        rows = rendered_rows()
    out = args.out or str(DOCS / "relight_shadows.png")
    img = compose(rows)
    cv2.imwrite(out, img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({img.shape[1]}x{img.shape[0]}, {Path(out).stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
