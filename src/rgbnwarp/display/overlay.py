"""Draw what the system understood from a sketch (``rgbnwarp sketch show``).

The picture is drawn with OpenCV on an 8-bit sRGB copy of the backdrop:
Ω (source region) and Λ (target region) as translucent fills, the ROI, the
fixed arc, the moving arc, L and the skeletons as lines of different colours,
the value samples y_j with their source points c_j joined by correspondence
lines, the fixed samples as squares, the split pairs, and a legend.

Conventions: input points are pixel ``(x, y)``, y down, pixel centres at
integers; the drawing is upscaled by an integer factor for small images so
that lines and labels stay legible.
"""

from __future__ import annotations

import math

import numpy as np
from pathlib import Path
import cv2
from .._shared.atomic import atomic_path
from ..errors import ImageFileError
from ..io.colour import linear_to_srgb8
from ..io.files import read_image

__all__ = ["backdrop_from_file", "draw_constraints", "write_overlay"]

# BGR colours (OpenCV order)
_COLORS = {
    "source": (230, 140, 40),  # Ω only (uncovered Γ): blue
    "target": (40, 170, 250),  # Λ only (newly covered): orange
    "both": (170, 90, 170),  # Ω ∩ Λ: purple
    "roi": (235, 235, 235),
    "fixed": (240, 120, 20),
    "moving": (60, 60, 235),
    "L": (60, 230, 80),
    "skel_src": (220, 80, 220),
    "skel_tgt": (230, 230, 60),
    "corr": (250, 250, 250),
    "split": (0, 240, 255),
    "highlight": (200, 250, 255),
    "midtone": (240, 200, 40),
}


def backdrop_from_file(path, colorspace=None):
    """Read an image for display: ``(H, W, 3)`` uint8 sRGB in BGR order.

    Uses :func:`rgbnwarp.io.read_image` (linear float; ``colorspace``
    "linear" for 8/16-bit files that store linear values, such as
    photometric-stereo photos, which would otherwise be drawn dark) and encodes
    it to 8-bit sRGB; linear HDR images are scaled by their 99.5th percentile.
    """
    image, _ = read_image(path, colorspace=colorspace)
    rgb = image[:, :, :3] if image.shape[2] >= 3 else np.repeat(image[:, :, :1], 3, axis=2)
    top = float(np.percentile(rgb, 99.5)) if rgb.size else 1.0
    if top > 1.0:
        rgb = rgb / top
    return cv2.cvtColor(linear_to_srgb8(rgb), cv2.COLOR_RGB2BGR)


def draw_polyline(img, pts, color, thickness, scale, closed=False):
    """Draw a polyline of pixel (x, y) points into ``img`` (BGR, in place), anti-aliased, at
    ``scale`` times its coordinates (sub-pixel precision via OpenCV's shift)."""
    if pts is None or len(pts) < 2:
        return
    shift = 4
    p = np.round((np.asarray(pts) * scale + (scale - 1) / 2) * (1 << shift)).astype(np.int32)
    cv2.polylines(img, [p.reshape(-1, 1, 2)], closed, color, thickness, cv2.LINE_AA, shift)


def _fill(img, mask, color, alpha):
    m = cv2.resize(mask.astype(np.uint8), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST) > 0
    tint = np.empty_like(img)
    tint[:] = color
    img[m] = (img[m] * (1 - alpha) + tint[m] * alpha).astype(np.uint8)


def draw_constraints(constraints, backdrop=None, *, scale=None):
    """Draw one step's constraints over a backdrop.

    Parameters
    ----------
    constraints : rgbnwarp.constraints.WarpConstraints
    backdrop : (H, W, 3) uint8 BGR array, optional
        The picture (a dark canvas when None). Must match the masks' shape.
    scale : int, optional
        Upscaling factor; by default the smallest integer that makes the
        longer side at least 720 px.

    Returns
    -------
    (H * scale, W * scale, 3) uint8 BGR array
    """
    h, w = constraints.target_region.shape
    if backdrop is None:
        backdrop = np.full((h, w, 3), 40, np.uint8)
    if scale is None:
        scale = max(1, int(math.ceil(720 / max(h, w, 1))))
    img = cv2.resize(backdrop, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    # darken a little so that the drawing stands out
    img = (img * 0.75).astype(np.uint8)
    om, lam = constraints.source_region, constraints.target_region
    _fill(img, om & ~lam, _COLORS["source"], 0.45)
    _fill(img, lam & ~om, _COLORS["target"], 0.45)
    _fill(img, om & lam, _COLORS["both"], 0.30)
    cur = constraints.curves
    t = max(1, scale)
    draw_polyline(img, cur.roi, _COLORS["roi"], 1, scale, closed=True)
    if cur.fixed_arc is not None:
        draw_polyline(img, cur.fixed_arc, _COLORS["fixed"], t, scale)
        draw_polyline(img, cur.moving_arc, _COLORS["moving"], t, scale)
    else:
        draw_polyline(img, cur.roi, _COLORS["moving"], t, scale, closed=True)
    draw_polyline(img, cur.target, _COLORS["L"], t, scale, closed=cur.closed)
    for src, tgt in cur.skeletons:
        draw_polyline(img, src, _COLORS["skel_src"], t, scale)
        draw_polyline(img, tgt, _COLORS["skel_tgt"], t, scale)
    off = (scale - 1) / 2
    for y, c in zip(constraints.points, constraints.sources):
        draw_polyline(img, np.array([y, c]), _COLORS["corr"], 1, scale)
    r = max(3, t + 2)
    for pts, color in ((constraints.points, _COLORS["L"]), (constraints.sources, _COLORS["moving"])):
        for y in pts:
            centre = tuple(int(round(v * scale + off)) for v in y)
            cv2.circle(img, centre, r + 1, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(img, centre, r, color, -1, cv2.LINE_AA)
    for x in constraints.fixed:
        cx, cy = (int(round(v * scale + off)) for v in x)
        cv2.rectangle(img, (cx - r - 1, cy - r - 1), (cx + r + 1, cy + r + 1), (255, 255, 255), -1)
        cv2.rectangle(img, (cx - r, cy - r), (cx + r, cy + r), _COLORS["fixed"], -1)
    for pair in cur.splits:
        for p in pair:
            cv2.circle(img, tuple(int(round(v * scale + off)) for v in p), r + 3, _COLORS["split"], 2, cv2.LINE_AA)
    _legend(img, constraints)
    return img


def blank_overlay(backdrop, shape, scale=None):
    """The upscaled, slightly darkened backdrop (or a dark canvas) that the drawings go on.

    Returns (image, scale) with ``scale`` as :func:`draw_constraints` picks it."""
    h, w = shape
    if backdrop is None:
        backdrop = np.full((h, w, 3), 40, np.uint8)
    if scale is None:
        scale = max(1, int(math.ceil(720 / max(h, w, 1))))
    img = cv2.resize(backdrop, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    return (img * 0.75).astype(np.uint8), scale


def draw_light_strokes(img, light, scale):
    """Draw the sketch's light strokes on an overlay, in place: highlight strokes yellow-white,
    midtone strokes cyan, each as wide as its brush (2 x brush_radius) with a dark edge, and
    the labels H and M at their starts.

    Parameters
    ----------
    img : (H * scale, W * scale, 3) uint8 BGR array
    light : rgbnwarp.sketch.LightStrokes or None
    scale : int
        The overlay's upscaling factor.

    Conventions: stroke points are pixel (x, y) = (column, row), y down.
    """
    if light is None:
        return img
    width = max(1, int(round(2 * float(light.brush_radius) * scale)))
    for kind, color, label in (("midtone", _COLORS["midtone"], "M"), ("highlight", _COLORS["highlight"], "H")):
        for stroke in getattr(light, kind) or []:
            pts = np.asarray(stroke, float).reshape(-1, 2)
            if len(pts) == 1:
                pts = np.vstack([pts, pts])
            draw_polyline(img, pts, (0, 0, 0), width + 2, scale)
            draw_polyline(img, pts, color, width, scale)
            x, y = (int(round(v * scale + (scale - 1) / 2)) for v in pts[0])
            cv2.putText(img, label, (x + width, y - width), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3,
                        cv2.LINE_AA)
            cv2.putText(img, label, (x + width, y - width), cv2.FONT_HERSHEY_SIMPLEX, 0.5, color, 1,
                        cv2.LINE_AA)
    return img


def _legend(img, constraints):
    cur = constraints.curves
    rows = [
        ("source only: uncovered (ROI minus target)", _COLORS["source"], "fill"),
        ("target only: newly covered", _COLORS["target"], "fill"),
        ("source and target", _COLORS["both"], "fill"),
        ("fixed arc / fixed samples", _COLORS["fixed"], "line") if cur.fixed_arc is not None else None,
        ("moving arc / source points c", _COLORS["moving"], "line"),
        ("target curve L / samples y", _COLORS["L"], "line"),
        ("skeleton source / target", (_COLORS["skel_src"], _COLORS["skel_tgt"]), "line2") if cur.skeletons else None,
        ("correspondence", _COLORS["corr"], "line"),
        ("split pairs", _COLORS["split"], "ring") if len(cur.splits) else None,
    ]
    rows = [r for r in rows if r is not None]
    info = f"{len(constraints.points)} samples, {len(constraints.fixed)} fixed ({cur.fixed_choice})"
    font, fs, lh = cv2.FONT_HERSHEY_SIMPLEX, 0.45, 18
    width = 10 + max(cv2.getTextSize(s, font, fs, 1)[0][0] for s in [r[0] for r in rows] + [info]) + 34
    height = lh * (len(rows) + 1) + 10
    # the corner with the least drawing under it
    h, w = img.shape[:2]
    drawn = (constraints.source_region | constraints.target_region).astype(np.uint8)
    drawn = cv2.resize(drawn, (w, h), interpolation=cv2.INTER_NEAREST)
    corners = [(8, 8), (w - width - 8, 8), (8, h - height - 8), (w - width - 8, h - height - 8)]
    corners = [(max(0, x), max(0, y)) for x, y in corners]
    x0, y0 = min(corners, key=lambda c: int(drawn[c[1] : c[1] + height, c[0] : c[0] + width].sum()))
    box = img[y0 : y0 + height, x0 : x0 + width]
    box[:] = (box * 0.35).astype(np.uint8)
    for k, (text, color, kind) in enumerate(rows):
        y = y0 + 14 + k * lh
        if kind == "fill":
            cv2.rectangle(img, (x0 + 8, y - 8), (x0 + 30, y + 2), color, -1)
        elif kind == "line2":
            cv2.line(img, (x0 + 8, y - 3), (x0 + 18, y - 3), color[0], 3, cv2.LINE_AA)
            cv2.line(img, (x0 + 20, y - 3), (x0 + 30, y - 3), color[1], 3, cv2.LINE_AA)
        elif kind == "ring":
            cv2.circle(img, (x0 + 19, y - 3), 5, color, 2, cv2.LINE_AA)
        else:
            cv2.line(img, (x0 + 8, y - 3), (x0 + 30, y - 3), color, 3, cv2.LINE_AA)
        cv2.putText(img, text, (x0 + 38, y), font, fs, (245, 245, 245), 1, cv2.LINE_AA)
    cv2.putText(img, info, (x0 + 8, y0 + 14 + len(rows) * lh), font, fs, (245, 245, 245), 1, cv2.LINE_AA)


def write_overlay(path, image):
    """Write a BGR uint8 picture atomically (format from the suffix)."""
    if Path(path).suffix.lower() not in (".png", ".jpg", ".jpeg", ".tif", ".tiff"):
        raise ImageFileError(f"{path}: the overlay is a picture; name it .png, .jpg or .tif")
    # encoded in memory, written by Python: a full disk is one error naming the file, not a
    # "libpng error: Write Error" printed by the encoder
    suffix = Path(path).suffix.lower()
    ok, encoded = cv2.imencode(".jpg" if suffix == ".jpeg" else ".tif" if suffix == ".tiff" else suffix,
                               image)
    if not ok:
        raise ImageFileError(f"{path}: cannot encode the overlay; use a .png or .jpg name")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(memoryview(encoded))
