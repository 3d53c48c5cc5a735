"""The bundled demo: an RGBN scene rendered by the package, a sketch, the whole pipeline.

The scene is a glossy, textured ball on a matte backdrop, rendered with the
package's own Blinn–Phong model (:func:`rgbnwarp.light.shade`) plus two
effects the model does not know (a darkening toward the silhouette and a bluish
bounce light from the backdrop), so the residue has something to carry. The
albedo and normals are known on the ball only (the paper's local case).

The sketch bulges the ball's right side outward (one step with an open target
curve L, the left arc of the region fixed, a skeleton through the middle) and
marks the highlight and the midtones with light strokes.

Conventions: pixel (x, y) = (column, row), y down; normals in the OpenGL frame
(x right, y up, z toward the viewer).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import shutil
import tempfile
from .. import io as B, sketch as S
from .._shared.atomic import atomic_path
from ..io.colour import ImageEncoding, linear_to_srgb8, srgb_to_linear
from ..io.image import RGBNImage
from ..io.openraster import save_layers
from ..io.result import save_result
from ..light import Lighting, shade
from ..sketch import LightStrokes, Skeleton, Sketch, Step
from ..warp.options import light_direction
from ..warp.run import warp

__all__ = ["SHAPE", "LIGHTING", "render_scene", "demo_sketch", "side_by_side", "run_demo"]

SHAPE = (240, 320)
_CENTRE = (140.0, 122.0)
_RADIUS = 88.0

LIGHTING = {
    "ambient": [0.10, 0.11, 0.13],
    "direction": None,  # filled from the azimuth/elevation below
    "intensity": 0.80,
    "specular": 0.45,
    "shininess": 60.0,
}
_AZIMUTH, _ELEVATION = 35.0, 50.0


def _lighting():
    spec = dict(LIGHTING)
    spec["direction"] = light_direction(_AZIMUTH, _ELEVATION)
    return Lighting(**spec)


def render_scene(shape=SHAPE):
    """Render the demo's RGBN image.

    Returns
    -------
    rgbn : RGBNImage
        Albedo and normals on the ball (mask), the shaded picture quantised to
        8-bit sRGB like a saved photo (``encoding`` says so).
    lighting : Lighting
        The light and material it was rendered with.
    """
    h, w = shape
    sy, sx = h / SHAPE[0], w / SHAPE[1]
    cx, cy, r = _CENTRE[0] * sx, _CENTRE[1] * sy, _RADIUS * min(sx, sy)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (x - cx) / r, (y - cy) / r
    rho2 = u * u + v * v
    mask = rho2 < 1.0
    nz = np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
    normals = np.stack([u, -v, nz], axis=-1) * mask[..., None]

    # texture in the ball's own coordinates: longitude/latitude checker with soft edges
    lon = np.arctan2(u, nz + 1e-9)
    lat = np.arcsin(np.clip(-v, -1, 1))
    check = np.tanh(6 * np.sin(7 * lon)) * np.tanh(6 * np.sin(6 * lat))
    t = 0.5 + 0.5 * check
    warm = np.array([0.80, 0.30, 0.08])
    cream = np.array([0.85, 0.78, 0.60])
    albedo_ball = t[..., None] * warm + (1 - t[..., None]) * cream
    # backdrop: pale, faint diagonal stripes (not known to the method: outside the mask)
    stripes = 0.5 + 0.5 * np.sin((x + y) * 2 * math.pi / 24.0)
    backdrop = np.array([0.42, 0.47, 0.52]) * (0.9 + 0.1 * stripes[..., None])

    lighting = _lighting()
    albedo = np.where(mask[..., None], albedo_ball, 0.0).astype(np.float32)
    flat = np.zeros_like(normals)
    flat[..., 2] = 1.0
    ball = shade(albedo, normals.astype(np.float32), lighting)
    # effects outside the model: darkening toward the rim, blue bounce light from below
    rim = 0.80 + 0.20 * np.sqrt(nz)
    bounce = 0.06 * np.clip(-normals[..., 1], 0, 1)[..., None] * np.array([0.35, 0.5, 0.8])
    ball = ball * rim[..., None] + bounce * albedo
    back = shade(backdrop.astype(np.float32), flat.astype(np.float32), lighting)
    # soft contact shadow of the ball on the backdrop, down and to the left of the light
    d = np.hypot(x - (cx - 0.25 * r), y - (cy + 0.35 * r)) / r
    back = back * (1.0 - 0.45 * np.exp(-np.clip(d - 0.9, 0, None) ** 2 * 6))[..., None]
    linear = np.where(mask[..., None], ball, back)
    codes = linear_to_srgb8(linear)
    shaded = srgb_to_linear(codes / 255.0)
    rgbn = RGBNImage(albedo, normals.astype(np.float32), shaded, mask=mask,
                     saturated=(codes == 255).any(axis=2),
                     encoding=ImageEncoding("uint8", "srgb", 3, ".png"))
    return rgbn, lighting


def _arc(cx, cy, radius, a0, a1, n):
    t = np.radians(np.linspace(a0, a1, n))
    return np.stack([cx + radius * np.cos(t), cy + radius * np.sin(t)], axis=1)


def demo_sketch(shape=SHAPE):
    """The demo's sketch: a bulge of the ball's right side, a skeleton, light strokes.

    Returns
    -------
    rgbnwarp.sketch.Sketch
    """
    h, w = shape
    sy, sx = h / SHAPE[0], w / SHAPE[1]
    s = min(sx, sy)
    cx, cy, r = _CENTRE[0] * sx, _CENTRE[1] * sy, _RADIUS * s
    big = r + 3 * s  # just outside the silhouette
    a = 68.0  # the region spans screen angles -a..a (y down: -a is upper right)
    moving = _arc(cx, cy, big, -a, a, 41)  # the ball's right silhouette, top to bottom
    lo, hi = moving[-1], moving[0]
    # the fixed arc bows to the left through the ball, from the lower end back to the upper
    t = np.linspace(0, 1, 21)[1:-1, None]
    mid = np.array([cx - 0.05 * r, cy])
    fixed = (1 - t) ** 2 * lo + 2 * t * (1 - t) * mid + t ** 2 * hi
    roi = np.concatenate([moving, fixed])
    theta = np.radians(np.linspace(-a, a, 41))
    bulge = big + 0.40 * r * np.cos(theta * 90.0 / a) ** 2
    target = np.stack([cx + bulge * np.cos(theta), cy + bulge * np.sin(theta)], axis=1)
    # (stretched 1.17x from a start that hardly moves: a skeleton stretched 1.6x there, as the
    # demo had, draws a pinch at its start under the scale depth model; docs/depth.md, Limits)
    skeleton = Skeleton(source=np.array([[cx + 0.30 * r, cy], [cx + 0.60 * r, cy]]),
                        target=np.array([[cx + 0.31 * r, cy], [cx + 0.66 * r, cy]]))
    step = Step(roi=roi, target=target, skeletons=[skeleton], fixed=(float(cx - 0.3 * r), float(cy)))

    lighting = _lighting()
    hv = lighting.half_vector
    peak = np.array([cx + r * hv[0], cy - r * hv[1]])
    # across the whole highlight, so the stroke sees the lobe fall off (fixes the shininess)
    highlight = [np.array([peak - [10 * s, 6 * s], peak + [10 * s, 6 * s]])]
    midtone = [
        _arc(cx, cy, 0.55 * r, 150, 215, 9),
        _arc(cx, cy, 0.80 * r, 100, 160, 9),
        _arc(cx, cy, 0.35 * r, 60, 120, 7),
    ]
    light = LightStrokes(highlight=highlight, midtone=midtone, brush_radius=3.0 * s)
    return Sketch(steps=[step], light=light)


def _to_display(linear):
    """8-bit sRGB copy of a linear picture (for OpenCV drawing)."""
    return np.ascontiguousarray(linear_to_srgb8(linear)[:, :, ::-1])  # BGR


def _draw(img, pts, colour, closed=False, thickness=1):
    p = np.rint(np.asarray(pts) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [p], closed, colour, thickness, cv2.LINE_AA, 4)


def side_by_side(original, sketch, color_warp, result, residue, *, gain=4.0):
    """The comparison picture: original (with the sketch) | colour-only warp | relit | residue.

    Parameters
    ----------
    original, color_warp, result : (H, W, 3) float arrays, linear
    sketch : Sketch
        Drawn over the original: ROI white, L red, skeletons yellow, highlight
        strokes magenta, midtone strokes cyan.
    residue : (H, W, 3) float array
        Shown as ``0.5 + gain * R``.

    Returns
    -------
    (H + 28, 4 W, 3) uint8 array, RGB (8-bit sRGB)
    """
    panels = [_to_display(original), _to_display(color_warp), _to_display(result),
              _to_display(np.clip(0.5 + gain * np.asarray(residue), 0, 1) ** 2.2)]
    for step in sketch.steps:
        _draw(panels[0], step.roi, (255, 255, 255), closed=True)
        _draw(panels[0], step.target, (40, 40, 255), thickness=2)
        for sk in step.skeletons:
            _draw(panels[0], sk.source, (0, 220, 255))
            _draw(panels[0], sk.target, (0, 160, 255), thickness=2)
    if sketch.light is not None:
        for stroke in sketch.light.highlight:
            _draw(panels[0], stroke, (255, 0, 255), thickness=3)
        for stroke in sketch.light.midtone:
            _draw(panels[0], stroke, (255, 255, 0), thickness=2)
    h, w = panels[0].shape[:2]
    titles = ["original + sketch", "colour-only warp", "relit (ours)", f"residue x{gain:g}"]
    strip = []
    for panel, title in zip(panels, titles):
        head = np.full((28, w, 3), 32, np.uint8)
        cv2.putText(head, title, (8, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (235, 235, 235), 1,
                    cv2.LINE_AA)
        strip.append(np.concatenate([head, panel], axis=0))
    return np.concatenate(strip, axis=1)[:, :, ::-1].copy()


def run_demo(out="rgbnwarp-demo", *, progress=None, layers=None):
    """Render the scene, warp and relight it, write every output and the comparison picture.

    Parameters
    ----------
    out : str or Path
        Output folder.
    progress : callable, optional
        Passed to :func:`rgbnwarp.warp.warp`.
    layers : str or Path, optional
        Also write the warp as an OpenRaster file there
        (:func:`rgbnwarp.io.openraster.save_layers`); inside ``out`` it is written with the
        folder's other files, all together.

    Returns
    -------
    result : WarpResult
    written : dict
        ``{file name: Path}``: the pipeline's outputs, the scene's input
        buffers (``input_*.png``, ``sketch.json``, so ``rgbnwarp warp`` can be run
        on them) and ``demo.png``.
    """
    scene, _ = render_scene()
    sketch = demo_sketch()
    with tempfile.TemporaryDirectory(prefix="rgbnwarp-demo-") as tmp:
        # Warp the scene as stored in its input files (8-bit sRGB PNGs), so that running
        # `rgbnwarp warp` on those files gives back exactly the demo's pictures.
        files = B.save_rgbn(scene, tmp, prefix="input_")
        rgbn = B.load_rgbn(files["albedo"], files["normals"], files["shaded"], files["mask"])
        res = warp(rgbn, sketch, progress=progress)
        picture = side_by_side(rgbn.shaded, sketch, res.color_warp, res.result, res.residue)
        extra = {src.name: (lambda p, src=src: shutil.copyfile(src, p)) for src in files.values()}
        extra["demo.png"] = lambda p: B.write_stored(p, picture)
        extra["sketch.json"] = lambda p: S.save(sketch, p)
        inside = layers is not None and Path(layers).parent.resolve() == Path(out).resolve()
        if inside:
            extra[Path(layers).name] = lambda p: save_layers(res, p)
        if layers is None or inside:
            written = save_result(res, Path(out), extra=extra)
        else:
            # the .ora outside the folder is written first and renamed once the folder is
            # published: both or neither
            with atomic_path(layers) as tmp:
                save_layers(res, tmp)
                written = save_result(res, Path(out), extra=extra)
    return res, written


#: The files :func:`run_demo` writes beside the warp's outputs (its scene and sketch).
DEMO_FILES = frozenset(["input_shaded.png", "input_albedo.png", "input_normals.png",
                        "input_mask.png", "demo.png", "sketch.json"])
