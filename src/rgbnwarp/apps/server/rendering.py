"""What the editor shows: the preview copy reduced, the sketch scaled, the views rendered, the
coordinate map and the report.
"""

from __future__ import annotations

import contextlib
import json
import warnings
import cv2
import numpy as np
from ... import io as buffers
from ... import sketch as sketch_mod
from ..._shared.jsonsafe import jsonable
from ...errors import InputError, RGBNWarpWarning
from . import views as V
import base64
import binascii
import struct
import numba
from ...light import residue
from ...transport import identity_map, map_dw
from ...warp.maps import inverse_map
from ...warp.result import WarpResult


def _resize(array, size, interpolation=cv2.INTER_AREA):
    return cv2.resize(np.ascontiguousarray(array), size, interpolation=interpolation)


def reduce_rgbn(rgbn, max_side):
    """A copy of ``rgbn`` whose longer side is at most ``max_side`` pixels.

    Colours are area-averaged; normals are area-averaged and renormalised; the
    mask keeps the pixels that were mostly inside; a reduced pixel is saturated
    when any of its source pixels was.

    Returns
    -------
    small : RGBNImage
    scale : (sx, sy) float
        ``small width / width`` and ``small height / height``.
    """
    h, w = rgbn.shape
    factor = max(h, w) / float(max_side)
    if factor <= 1.0:
        return rgbn, (1.0, 1.0)
    size = (max(1, round(w / factor)), max(1, round(h / factor)))
    opacity = None
    if rgbn.alpha is not None:  # averaged premultiplied: transparent pixels' colours do not bleed
        opacity = _resize(rgbn.alpha, size)
        shaded = _straight(_resize(rgbn.shaded * rgbn.alpha[:, :, None], size), opacity)
    else:
        shaded = _resize(rgbn.shaded, size)
    mask = _resize(rgbn.mask.astype(np.float32), size) > 0.5
    saturated = _resize(rgbn.saturated.astype(np.float32), size) > 0
    albedo = normals = None
    if rgbn.has_normals:
        albedo = (_resize(rgbn.albedo, size) if opacity is None else
                  _straight(_resize(rgbn.albedo * rgbn.alpha[:, :, None], size), opacity))
        normals = _resize(rgbn.normals, size)
        norm = np.linalg.norm(normals, axis=2)
        mask &= norm > 1e-3
        normals[~mask] = 0.0
    small = buffers.RGBNImage(albedo, normals, shaded, mask=mask, saturated=saturated,
                              encoding=rgbn.encoding,
                              alpha=None if opacity is None else np.clip(opacity, 0.0, 1.0))
    return small, (size[0] / w, size[1] / h)


def _straight(premultiplied, opacity):
    """Straight colour of an averaged premultiplied picture (0 where nothing is opaque)."""
    a = np.asarray(opacity, np.float32)[:, :, None]
    out = np.zeros(premultiplied.shape, np.float32)
    np.divide(premultiplied, a, out=out, where=a > 1e-6)
    return out


def scale_sketch(sk, scale):
    """The sketch with every curve mapped into a picture scaled by ``(sx, sy)``.

    Uses ``x' = (x + 0.5) sx - 0.5`` so that pixel areas stay aligned; the light
    brush radius is scaled by the mean factor. ``fixed`` point choices and pins move too.
    """
    sx, sy = scale
    factor = np.array([sx, sy])

    def pts(a):
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        return (a + 0.5) * factor - 0.5

    steps = []
    for st in sk.steps:
        fixed = st.fixed
        if isinstance(fixed, tuple):
            fixed = tuple(float(v) for v in pts([fixed])[0])
        steps.append(sketch_mod.Step(
            pts(st.roi), pts(st.target),
            [sketch_mod.Skeleton(pts(k.source), pts(k.target)) for k in st.skeletons],
            pts(st.split_points), fixed,
            [sketch_mod.Pin(pts(p.source)[0], pts(p.target)[0]) for p in st.pins],
        ))
    light = None
    if sk.light is not None:
        light = sketch_mod.LightStrokes(
            [pts(s) for s in sk.light.highlight], [pts(s) for s in sk.light.midtone],
            sk.light.brush_radius * 0.5 * (sx + sy),
        )
    return sketch_mod.Sketch(steps, light, sk.new_light)  # a direction: the same at any scale


class NotFound(LookupError):
    """A result, view, layer or export the session does not have (HTTP 404).

    Distinct from ``KeyError`` so that a bug's ``KeyError`` is reported as one (500), not
    hidden as "not found".
    """

    def __init__(self, what, name):
        super().__init__(f"{what} {name!r}")
        self.what, self.name = what, name


@contextlib.contextmanager
def _serial_kernels(serial):
    """Numba's parallel kernels on one thread, for this thread only, while ``serial`` holds.

    A preview works on a copy of at most ``preview_side`` pixels a side: its
    kernels take a few milliseconds, and on a machine whose other cores are
    busy (the browser drawing, other programs) the waits of a parallel region
    for its slowest thread cost more than the region itself (measured: a 512²
    demo preview under one busy core, 27 ms of CPU on one thread, 81 ms on
    two). Apply keeps every thread, and so does a preview copy larger than
    :data:`SERIAL_PREVIEW_PIXELS`.
    """
    if not serial:
        yield
        return

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


def unit_direction(direction):
    """The page's light direction, checked and normalised, as ``pipeline.warp(light=...)`` takes it.

    Conventions: normal frame (x right, y up, z toward the viewer), toward the light.
    """
    try:
        d = np.asarray(direction, dtype=np.float64)
    except (TypeError, ValueError):
        d = np.zeros(0)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
        raise InputError("light_direction: needs three finite numbers, not all zero")
    return tuple(float(v) for v in d / np.linalg.norm(d))


def unwarped(rgbn, lighting):
    """The WarpResult of a sketch without steps: the picture as it is (W = identity)."""
    h, w = rgbn.shape
    res = None
    if lighting is not None:
        res = residue(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting)
        res[~rgbn.mask] = 0.0
    return WarpResult(result=rgbn.shaded, color_warp=rgbn.shaded, warped_albedo=rgbn.albedo,
                      warped_normals=rgbn.normals, residue=res, seam=np.zeros((h, w), np.float32),
                      uncovered=np.zeros((h, w), bool), known=rgbn.mask, lighting=lighting,
                      report={"mode": "none", "lighting": lighting.to_dict() if lighting else None},
                      encoding=rgbn.encoding, opacity=rgbn.alpha)


def coordinate_map(res):
    """The composed inverse map W of all steps of a result, (H, W, 2) of (x, y)
    (:func:`rgbnwarp.warp.inverse_map`; kept with the result once made)."""
    if res.inverse_map is None:
        res.inverse_map = inverse_map(res.run_sketch, res.rgbn.shape, field_step=res.field_step)
    return res.inverse_map


def pipeline_report(out):
    """The page's summary of a WarpResult's report (JSON-ready)."""
    rep = out.report or {}
    steps = rep.get("steps", [])
    summary = {
        "size": list(np.asarray(out.result).shape[:2][::-1]),
        "mode": rep.get("mode"),
        "depth": rep.get("depth"),
        "samples": f"{rep.get('n_values', 0)}, {rep.get('n_hermite', 0)}" if steps else None,
        "min_det": rep.get("min_det"),
        "folded": rep.get("folded_pixels"),
        "uncovered": rep.get("uncovered_pixels"),
        "stages": rep.get("seconds"),
        "field_step": [st.get("field_step") for st in steps] or None,
        "field_error_px": max((st.get("field_grid_max_error_px", 0.0) for st in steps), default=None),
        "notes": [n for st in steps for n in st.get("notes", [])],
    }
    return json.loads(json.dumps(summary, default=jsonable))


def fill_holes(mask):
    """``mask`` with the parts of its complement that do not touch the picture's border set."""
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask
    flood = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(pad, flood, (0, 0), 2)  # the complement reachable from outside becomes 2
    return pad[1:-1, 1:-1] != 2


def _over_checker(picture, opacity, cell=8):
    """A picture with an alpha channel shown over a grey checkerboard, as editors show
    transparency (linear light); an opaque one (``opacity`` None) as it is."""
    if opacity is None:
        return picture
    h, w = opacity.shape
    yy, xx = np.mgrid[0:h, 0:w]
    board = np.where((yy // cell + xx // cell) % 2 == 0, np.float32(0.21), np.float32(0.46))
    a = np.asarray(opacity, np.float32)[:, :, None]
    return np.asarray(picture, np.float32) * a + board[:, :, None] * (np.float32(1.0) - a)


def render_view(res, view):
    """The (H, W, 3) uint8 picture of one view of a result."""
    out = res.warp
    if view in ("result", "color_warp"):
        return V.srgb8(_over_checker(getattr(out, view), out.opacity))
    if view == "warped_albedo" and out.warped_albedo is not None:
        return V.srgb8(_over_checker(out.warped_albedo, out.opacity))
    if view == "warped_normals" and out.warped_normals is not None:
        return V.normals8(out.warped_normals)
    if view == "residue" and out.residue is not None:
        return V.residue8(out.residue)
    base = V.srgb8(out.result)
    if view in ("warped_albedo", "warped_normals", "residue"):
        return base  # a colour-only warp has none of these: show the result
    if view == "seam":
        return V.mask_over(base, out.seam, color=(80, 200, 255))
    if view == "uncovered":
        return V.mask_over(base, out.uncovered)

    wmap = coordinate_map(res)
    jac = map_dw(wmap)
    if view == "grid":
        return V.grid_over(base, wmap, jac)
    if view == "jacobian":
        det = jac[..., 0, 0] * jac[..., 1, 1] - jac[..., 0, 1] * jac[..., 1, 0]
        moved = np.hypot(*(wmap - identity_map(wmap.shape[:2])).transpose(2, 0, 1)) > 1e-3
        # A point the warp keeps in place (a skeleton's fixed end, the centre of a turn)
        # is still inside the region it deforms: fill holes that do not reach the border.
        moved = fill_holes(moved)
        # Finite differences across the seam (W jumps at L) are not derivatives: colour
        # only the pixels whose 3x3 neighbourhood the warp moves as a whole.
        region = cv2.erode(moved.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        return V.det_heat(base, det, region)
    raise NotFound("view", view)


def _painted_mask(data, width, height, max_pixels=None):
    """The silhouette brush's mask from its base64 PNG (the picture's size): (H, W) bool.

    The PNG's size is read from its header and checked (the picture's size, and the
    pixel limit of every picture, :func:`rgbnwarp._shared.limits.max_pixels_limit`) before it
    is decoded: a few bytes can declare a picture of gigabytes.
    """
    if not isinstance(data, str):
        raise InputError("mask_png: must be a base64 PNG string (the painted silhouette)")
    if data.startswith("data:"):
        data = data.split(",", 1)[-1]
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise InputError("mask_png: is not base64; send the painted silhouette as a base64 PNG") from None
    # signature, then the IHDR chunk: length 13, b"IHDR", width, height (big-endian)
    if len(raw) < 24 or raw[:8] != b"\x89PNG\r\n\x1a\n" or raw[12:16] != b"IHDR":
        raise InputError("mask_png: is not a PNG picture; send the painted silhouette as a base64 PNG")
    pw, ph = struct.unpack(">II", raw[16:24])
    limit = buffers.max_pixels_limit(max_pixels)
    if pw * ph > limit:
        raise InputError(f"mask_png: declares {pw}x{ph} pixels, over the limit of {limit:,} pixels of "
                         "every picture; paint the silhouette on this picture")
    if (pw, ph) != (width, height):
        raise InputError(f"mask_png: is {pw}x{ph} but the picture is {width}x{height}; "
                         "paint the silhouette on this picture")
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("mask_png: is not a PNG picture; send the painted silhouette as a base64 PNG")
    if img.shape[0] != height or img.shape[1] != width:
        raise InputError(f"mask_png: is {img.shape[1]}x{img.shape[0]} but the picture is {width}x{height}; "
                         "paint the silhouette on this picture")
    top = 255.0 if img.dtype == np.uint8 else 65535.0
    if img.ndim == 2:
        return img > 0.5 * top
    alpha = img[..., 3] if img.shape[2] == 4 else np.full(img.shape[:2], top)
    return (alpha > 0.5 * top) & (img[..., :3].max(axis=2) > 0.5 * top)
