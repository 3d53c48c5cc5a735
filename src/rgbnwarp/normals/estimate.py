"""Normals and albedo for a single photo: inflate, light, refine, divide.

See the package docstring for the call chain. Everything runs on the mask's
bounding box (padded by one pixel), so the cost follows the object, not the
photo.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..light import Lighting, estimate_lighting, residue as light_residue, stroke_masks
from .._shared.box import mask_box
from ..io.colour import LINEAR_FLOAT
from ..io.image import RGBNImage
from ..errors import InputError, LightingError
from . import inflate as INF
from .refine import RefineSettings, refine_height

__all__ = ["NormalsResult", "estimate_normals", "auto_light_masks", "Curve", "CURVE_KINDS",
           "WORK_PIXELS", "angular_error"]

#: Pixels of the grid the shading refinement runs on (the ROI is reduced to about this many).
WORK_PIXELS = 10_000

#: Kinds of user curve: ``ridge`` (sharp, held above the inflated surface), ``crease``
#: (sharp, held below), ``height`` (held at a given height in pixels).
CURVE_KINDS = ("ridge", "crease", "height")
_CURVE_FACTOR = {"ridge": 1.25, "crease": 0.8}

_MIN_PIXELS = 16
#: Largest ``height_scale``: a hundred times the round profile's height is already a needle of a
#: surface (its normals all but in the image plane off its top); far beyond, the heights and
#: their squares overflow (docs/limits.md).
MAX_HEIGHT_SCALE = 100.0
_RIM_NZ = 0.5  # data weight (n_z / _RIM_NZ)² below this n_z of the inflated normal
_BRIGHT_LIMIT = 1.0  # grey above this times the level x (ambient + intensity): a highlight
_SHADE_FLOOR = 0.15  # shading below this fraction of (ambient + intensity): albedo from neighbours


@dataclass
class Curve:
    """A user curve for the inflation (a polyline held at a fixed height).

    Parameters
    ----------
    points : (N, 2) float array
        Pixel ``(x, y)`` = (column, row), y down.
    kind : {"ridge", "crease", "height"}
        ``ridge``/``crease``: held at ``factor`` times the inflated height along
        the curve (default 1.25 / 0.8), which makes a sharp ridge / crease;
        ``height``: held at ``height`` pixels above the silhouette.
    height : float, optional
        For ``height``: the height in pixels (>= 0); for ``ridge``/``crease``:
        the factor (> 0).
    """

    points: np.ndarray
    kind: str = "ridge"
    height: float | None = None

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.all(np.isfinite(pts)):
            raise InputError(f"curve points: need an (N, 2) array of finite (x, y), got shape {pts.shape}")
        self.points = pts
        if self.kind not in CURVE_KINDS:
            raise InputError(f"curve kind must be one of {', '.join(CURVE_KINDS)}, got {self.kind!r}")
        if self.kind == "height" and self.height is None:
            raise InputError("curve of kind 'height': give its height in pixels (height=...)")
        if self.height is not None:
            v = float(self.height)
            if not math.isfinite(v) or v < 0 or (self.kind != "height" and v <= 0):
                raise InputError(f"curve height must be a finite number >= 0 (a factor > 0 for "
                                 f"{self.kind}), got {self.height!r}")
            self.height = v


@dataclass
class NormalsResult:
    """What :func:`estimate_normals` produces.

    Attributes
    ----------
    rgbn : RGBNImage
        Albedo, normals, the photo and the mask, full size (zero outside the mask);
        ``rgbn.alpha`` is the photo's alpha (None for an opaque photo).
    lighting : Lighting
        The light the refinement and the albedo used (consistent with ``rgbn``:
        ``shade(albedo, normals, lighting) + residue = photo``).
    inflated : (H, W, 3) float32 array
        Normals of the silhouette alone (before refinement).
    height : (H, W) float32 array
        The height field (pixels, z toward the viewer) the normals come from.
    residue : (H, W, 3) float32 array
        ``photo − shade(albedo, normals, lighting)``: what the model does not explain.
    report : dict
        JSON-ready: ROI, grid, profile, light source and values, refinement
        figures, seconds per stage.
    """

    rgbn: RGBNImage
    lighting: Lighting
    inflated: np.ndarray
    height: np.ndarray
    residue: np.ndarray
    report: dict = field(default_factory=dict)


def angular_error(a, b, mask):
    """Angles in degrees between two normal buffers on ``mask`` ((K,) float64)."""
    a = np.asarray(a, np.float64)[mask]
    b = np.asarray(b, np.float64)[mask]
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


# -- input checks -----------------------------------------------------------------


def _check_inputs(shaded, mask, saturated):
    img = np.asarray(shaded)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise InputError(f"shaded: needs an (H, W, 3), (H, W, 4) (RGBA) or (H, W) picture, got shape "
                         f"{np.shape(shaded)}")
    if img.dtype.kind not in "fiu":
        raise InputError(f"shaded: needs a numeric array, got dtype {img.dtype}")
    img = np.ascontiguousarray(img, dtype=np.float32)
    alpha = None
    if img.shape[2] in (2, 4):  # grey + alpha or RGBA: straight colour, the alpha split off
        alpha = np.ascontiguousarray(img[:, :, -1])
        if not (np.isfinite(alpha).all() and alpha.min() >= 0.0 and alpha.max() <= 1.0):
            raise InputError("shaded: its alpha channel must hold finite values in [0, 1]")
        img = np.ascontiguousarray(img[:, :, :-1])
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    if mask is None:
        if alpha is None:
            raise InputError("mask: not given, and shaded has no alpha channel to take it from; "
                             "give the object's silhouette (white on black)")
        mask = alpha > 0  # a sprite's silhouette is where it is there at all
    m = np.asarray(mask)
    if m.shape != img.shape[:2]:
        raise InputError(f"mask: is {m.shape[1] if m.ndim > 1 else '?'}x{m.shape[0]} (width x height) "
                         f"but shaded is {img.shape[1]}x{img.shape[0]}: give the mask of this photo, "
                         "the same size")
    m = m if m.dtype == np.bool_ else m.astype(bool)
    count = int(np.count_nonzero(m))
    if count == 0:
        raise InputError("mask: is empty (no pixel inside); paint the object white on black")
    if count == m.size:
        raise InputError("mask: covers the whole picture, so there is no silhouette to inflate; "
                         "paint only the object white and the background black")
    if count < _MIN_PIXELS:
        raise InputError(f"mask: holds only {count} pixels; paint the whole object (at least "
                         f"{_MIN_PIXELS} pixels)")
    c0, r0, c1, r1 = mask_box(m)  # the values are checked on the mask's box only (a small ROI of a big photo)
    inside = img[r0:r1, c0:c1][m[r0:r1, c0:c1]]
    if not np.isfinite(inside).all():
        raise InputError("shaded: holds NaN or infinite values inside the mask; fix the picture")
    if saturated is None:
        sat = None  # computed on the ROI only
    else:
        sat = np.asarray(saturated, bool)
        if sat.shape != m.shape:
            raise InputError(f"saturated: has shape {sat.shape} but shaded is {img.shape[:2]}")
    lum = inside.mean(axis=1)
    if float(lum.max()) <= 0:
        raise InputError("shaded: is black everywhere inside the mask, so there is no shading to use; "
                         "check that the mask belongs to this photo")
    return img, m, sat, (r0, r1, c0, c1), alpha


def _crop(arr, box, pad, fill=0):
    """``arr[box]`` padded by ``pad`` pixels (``fill`` beyond the picture)."""
    r0, r1, c0, c1 = box
    h, w = arr.shape[:2]
    R0, R1, C0, C1 = r0 - pad, r1 + pad, c0 - pad, c1 + pad
    out = np.full((R1 - R0, C1 - C0) + arr.shape[2:], fill, dtype=arr.dtype)
    sr0, sr1, sc0, sc1 = max(R0, 0), min(R1, h), max(C0, 0), min(C1, w)
    out[sr0 - R0:sr1 - R0, sc0 - C0:sc1 - C0] = arr[sr0:sr1, sc0:sc1]
    return out


# -- light ------------------------------------------------------------------------


def auto_light_masks(grey, mask, saturated):
    """Highlight and midtone pixel masks chosen by brightness (no strokes drawn).

    Parameters
    ----------
    grey : (H, W) float array
        Linear grey photo.
    mask, saturated : (H, W) bool arrays

    Returns
    -------
    highlight, midtone : (H, W) bool arrays
        Midtones: the interior (mask eroded by 2 % of its size, at least 2 px),
        unclipped pixels between the 30th and 85th brightness percentiles.
        Highlight: only when the object shows a glossy peak (clipped pixels, or
        a peak at least 1.5 times the 90th percentile): the pixels at least 60 % as
        bright as the peak, grown by 2 px, inside the peak's connected part.
    """
    h, w = mask.shape
    size = max(2, int(round(0.02 * math.sqrt(mask.sum()))))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * size + 1, 2 * size + 1))
    interior = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
    if interior.sum() < 50:
        interior = mask
    valid = interior & ~saturated
    if valid.sum() < 16:
        valid = mask & ~saturated
    values = grey[valid]
    highlight = np.zeros_like(mask)
    peak = float(grey[mask].max())
    p90 = float(np.percentile(values, 90)) if values.size else 0.0
    if (saturated & mask).any() or (p90 > 0 and peak >= 1.5 * p90):
        bright = mask & ((grey >= 0.6 * peak) | saturated)
        n_lab, labels = cv2.connectedComponents(bright.astype(np.uint8), connectivity=8)
        if n_lab > 1:
            r, c = np.unravel_index(np.argmax(np.where(mask, grey, -np.inf)), (h, w))
            core = labels == labels[r, c]
            highlight = cv2.dilate(core.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & mask
    lo, hi = (np.percentile(values, [30, 85]) if values.size else (0.0, 0.0))
    midtone = valid & (grey >= lo) & (grey <= hi) & ~highlight
    return highlight, midtone


def _estimate_light(albedo0, normals0, img, highlight, midtone, saturated):
    """The joint estimator; without a usable highlight, once more with none."""
    try:
        return estimate_lighting(albedo0, normals0, img, highlight, midtone, saturated=saturated)
    except LightingError:
        if not highlight.any():
            raise
    return estimate_lighting(albedo0, normals0, img, np.zeros_like(highlight), midtone,
                               saturated=saturated)


# -- the estimator -------------------------------------------------------------------


def _curve_pixels(curves, shape, offset):
    """(index, mask) per curve, rasterised one pixel wide on the ROI grid."""
    out = []
    for k, curve in enumerate(curves):
        canvas = np.zeros(shape, np.uint8)
        pts = np.rint(curve.points - np.asarray(offset, np.float64)).astype(np.int32)
        if len(pts) == 1:
            canvas[np.clip(pts[0, 1], 0, shape[0] - 1), np.clip(pts[0, 0], 0, shape[1] - 1)] = 1
        else:
            cv2.polylines(canvas, [pts.reshape(-1, 1, 2)], False, 1, thickness=1)
        out.append((k, canvas.astype(bool)))
    return out


def _inflate(mask, exponent, scale, curves, offset):
    """Height h (Poisson), z, dz/dh and the gradient of z on the ROI grid."""
    h = INF.solve_poisson(mask)
    hmax = float(h.max())
    fixed_info = []
    if curves:
        fixed = np.zeros(mask.shape, bool)
        values = np.zeros(mask.shape)
        z_free, _ = INF.profile_height(h, exponent, scale, hmax)
        k = scale * math.sqrt(hmax)
        for index, pix in _curve_pixels(curves, mask.shape, offset):
            pix &= mask
            if not pix.any():
                raise InputError(f"curves[{index}]: lies outside the mask; draw it on the object")
            curve = curves[index]
            if curve.kind == "height":
                z_target = np.full(mask.shape, curve.height)
            else:
                factor = curve.height if curve.height is not None else _CURVE_FACTOR[curve.kind]
                z_target = np.full(mask.shape, factor * float(z_free[pix].mean()))
            # invert z = k (h / hmax)^e for the Poisson height that gives the target z
            values[pix] = hmax * np.clip(z_target[pix] / k, 0.0, None) ** (1.0 / exponent)
            fixed |= pix
            fixed_info.append({"kind": curve.kind, "pixels": int(pix.sum()),
                               "height_px": float(z_target[pix].mean())})
        h = INF.solve_poisson(mask, fixed=fixed, fixed_values=values)
    z, dz = INF.profile_height(h, exponent, scale, hmax)
    hx, hy = INF.height_gradient(h, mask)
    return h, z, dz * hx, dz * hy, hmax, fixed_info


def estimate_normals(shaded, mask=None, *, lighting=None, light_strokes=None, saturated=None,
                     profile="round", height_scale=1.0, refine=True, curves=None,
                     settings=None, encoding=None, progress=None) -> NormalsResult:
    """Estimate normals and albedo of the object in one photo.

    Parameters
    ----------
    shaded : (H, W, 3), (H, W, 4) or (H, W) float array
        The photo, linear; (H, W, 4): straight RGBA, its alpha carried to ``rgbn.alpha``.
    mask : (H, W) bool array, optional
        The object's silhouette (white = object; default for RGBA: ``alpha > 0``).
    lighting : Lighting, optional
        A known light (e.g. calibrated). Its direction and the ratio of ambient
        to intensity are used; the albedo's level is fitted to the photo.
    light_strokes : rgbnwarp.sketch.LightStrokes, optional
        Highlight and midtone strokes: the light is estimated from the pixels
        under them with the inflated normals (:func:`rgbnwarp.light.estimate_lighting`).
        With neither ``lighting`` nor strokes, the pixels are chosen by
        brightness (:func:`auto_light_masks`).
    saturated : (H, W) bool array, optional
        Clipped pixels (default: any channel ``>= 1``).
    profile : {"round", "flat"} or float
        Inflation profile ``z ∝ h^e``: round (e = 1/2, a disc gives the
        sphere), flat (e = 1/4, a cushion), or ``e`` in (0, 1].
    height_scale : float
        Multiplies the inflated height (1: a disc gives the hemisphere).
    refine : bool
        Run the shading refinement (True; kept if it lowers its data term) or not.
    curves : list of Curve, optional
        Ridges, creases and fixed-height curves for the inflation.
    settings : RefineSettings, optional
        Weights of the refinement energy, and which of its candidates is kept.
    encoding : ImageEncoding, optional
        Stored with the result (outputs are written the same way).
    progress : callable, optional
        Called with a short text as each stage starts.

    Returns
    -------
    NormalsResult

    Raises
    ------
    InputError
        Empty or missing mask, a mask covering the whole picture or of another size, an
        alpha outside [0, 1], a photo black under the mask, a curve off the object.
    LightingError
        Strokes the light cannot be estimated from.

    Conventions
    -----------
    Pixel ``(x, y)`` = (column, row), y down; normals in the OpenGL frame
    (x right, y up, z toward the viewer); light directions from the surface to
    the light. The albedo is ``(photo − specular) / (ambient + i l max(n·d, 0))`` (``l`` the light's colour)
    per channel, taken from neighbouring pixels where any channel's shading is below 15 %
    of its range or the photo is clipped, capped at 4 times the median, and clamped to [0, 1] (the light's
    ambient and intensity are scaled so that the 99.5th percentile fits);
    whatever the model cannot explain is in ``residue``.
    """
    say = progress or (lambda text: None)
    clock = {}
    t0 = time.perf_counter()
    img, m, sat, box, alpha = _check_inputs(shaded, mask, saturated)
    exponent = INF.profile_exponent(profile)
    height_scale = _checked_height_scale(height_scale)
    if lighting is not None and not isinstance(lighting, Lighting):
        raise InputError(f"lighting must be an rgbnwarp.light.Lighting, got {type(lighting).__name__}")
    curves = [c if isinstance(c, Curve) else Curve(**c) for c in (curves or [])]
    settings = settings or RefineSettings()
    roi = _Roi.of(img, m, sat, box)
    mr = roi.m

    say(f"inflating the silhouette ({int(mr.sum())} pixels)")
    t = time.perf_counter()
    h, z0, g0x, g0y, hmax, fixed_info = _inflate(mr, exponent, height_scale, curves, roi.offset)
    n0 = INF.gradient_to_normals(g0x, g0y, mr)
    clock["inflate"] = time.perf_counter() - t

    # light: given, from the strokes, or from pixels chosen by brightness
    t = time.perf_counter()
    say("estimating the light")
    albedo0 = roi.albedo0()
    source, light = _first_light(roi, n0, albedo0, lighting, light_strokes)
    clock["light"] = time.perf_counter() - t

    fit = _shading_level(roi, n0, albedo0, light, settings)
    info = {"ran": False}
    nr, zr = n0, z0
    if refine:
        t = time.perf_counter()
        nr, zr, info = _refine(roi, fit, (h, z0, g0x, g0y), n0, exponent, height_scale, curves,
                               settings, say)
        clock["refine"] = time.perf_counter() - t

    t = time.perf_counter()
    say("dividing the photo by the shading (albedo)")
    albedo, light_out, albedo_info = _albedo(roi.img, nr, mr, roi.sat, light, fit.gain)
    clock["albedo"] = time.perf_counter() - t

    rgbn = _trusted_rgbn(roi.place(albedo, 3), roi.place(nr, 3), img, m, roi.sat_full,
                         encoding or LINEAR_FLOAT, alpha)
    small = light_residue(roi.img, albedo, nr.astype(np.float32), light_out)  # on the ROI only
    small[~mr] = 0.0
    res = roi.place(small, 3)
    clock["total"] = time.perf_counter() - t0
    report = {
        "roi": {"x": box[2], "y": box[0], "width": box[3] - box[2], "height": box[1] - box[0],
                "mask_pixels": int(m.sum())},
        "profile": {"name": profile if isinstance(profile, str) else None, "exponent": exponent,
                    "height_scale": height_scale, "hmax": hmax},
        "curves": fixed_info,
        "light_source": source,
        "lighting": light_out.to_dict(),
        "albedo_gain": fit.gain,
        "refinement": {**info, "settings": settings.to_dict()} if refine else {"ran": False},
        "albedo": albedo_info,
        "seconds": clock,
    }
    return NormalsResult(rgbn=rgbn, lighting=light_out, inflated=roi.place(n0, 3),
                         height=roi.place(zr, 0), residue=res, report=report)


def _checked_height_scale(height_scale):
    """``height_scale`` as a float in (0, MAX_HEIGHT_SCALE]; InputError otherwise."""
    try:
        height_scale = float(height_scale)
    except (TypeError, ValueError):
        raise InputError(f"height_scale must be a number > 0, got {height_scale!r}") from None
    if not (math.isfinite(height_scale) and height_scale > 0):
        raise InputError(f"height_scale must be a finite number > 0, got {height_scale!r}")
    if height_scale > MAX_HEIGHT_SCALE:
        raise InputError(f"height_scale must be a number in (0, {MAX_HEIGHT_SCALE:g}] (1: a disc gives "
                         f"the hemisphere; {MAX_HEIGHT_SCALE:g} is already a needle), "
                         f"got {height_scale!r}")
    return height_scale


@dataclass
class _Roi:
    """The mask's bounding box padded by one pixel, where all the work is done, and its buffers."""

    box: tuple  # (r0, r1, c0, c1) of the mask in the picture
    pad: int
    shape: tuple  # (H, W) of the picture
    offset: tuple  # (x, y) of the ROI grid's pixel [0, 0]
    m: np.ndarray  # the mask on the ROI
    img: np.ndarray  # the photo on the ROI (0 beyond the picture)
    sat: np.ndarray  # the clipped pixels on the ROI
    sat_full: np.ndarray  # and on the picture
    grey: np.ndarray  # the photo's grey values (mean of RGB), float64

    @classmethod
    def of(cls, img, m, sat, box, pad=1):
        """The ROI of ``box``; without ``sat``, the clipped pixels are those >= 1 in any channel."""
        H, W = m.shape
        offset = (box[2] - pad, box[0] - pad)
        mr = _crop(m, box, pad, False)
        ir = _crop(img, box, pad, 0.0)
        if sat is None:
            sr = (ir >= 1.0).any(axis=2)
            sat = np.zeros((H, W), bool)
            r0, r1, c0, c1 = box
            sat[r0:r1, c0:c1] = sr[pad:pad + r1 - r0, pad:pad + c1 - c0]
        else:
            sr = _crop(sat, box, pad, False)
        grey = ir.mean(axis=2).astype(np.float64)
        return cls(box, pad, (H, W), offset, mr, ir, sr, sat, grey)

    def place(self, small, channels):
        """A full-size float32 buffer, zero off the ROI, holding the ROI's values ``small``."""
        H, W = self.shape
        pad = self.pad
        full = np.zeros((H, W) + ((channels,) if channels else ()), np.float32)
        r0, r1, c0, c1 = self.box
        full[r0:r1, c0:c1] = small[pad:pad + r1 - r0, pad:pad + c1 - c0]
        return full

    def albedo0(self):
        """The first albedo: the photo's chromaticity (mean 1 over RGB) on the mask."""
        grey, ir = self.grey, self.img
        with np.errstate(invalid="ignore", divide="ignore"):
            chroma = np.where(grey[..., None] > 1e-6, ir / grey[..., None], 1.0)  # mean 1 over RGB
        return np.where(self.m[..., None], chroma, 0.0)


def _first_light(roi, n0, albedo0, lighting, light_strokes):
    """(where the light comes from, the light): given, from the strokes, or from pixels chosen by
    brightness, estimated with the inflated normals ``n0`` and the first albedo ``albedo0``."""
    mr, box, pad = roi.m, roi.box, roi.pad
    if lighting is not None:
        return "given", lighting
    if light_strokes is not None and (light_strokes.midtone or light_strokes.highlight):
        source = "strokes"
        hl, mid = stroke_masks(light_strokes, roi.shape)
        hl, mid = _crop(hl, box, pad, False) & mr, _crop(mid, box, pad, False) & mr
        if not mid.any():
            raise LightingError("light.midtone: no midtone stroke touches the mask; draw one on "
                                "the object's lit, matte part")
    else:
        source = "auto"
        hl, mid = auto_light_masks(roi.grey, mr, roi.sat)
    return source, _estimate_light(albedo0, n0, roi.img, hl, mid, roi.sat)


@dataclass
class _Level:
    """The grey shading model under the first light and the albedo's level fitted to the photo."""

    d: np.ndarray  # the light's direction
    amb_grey: np.ndarray  # A of the grey model, per pixel
    i_grey: float  # the grey intensity
    weights: np.ndarray  # how much each ROI pixel's shading is trusted
    gain: float  # photo ≈ gain (A + i max(n·d, 0))


def _shading_level(roi, n0, albedo0, light, settings):
    """The albedo level under the inflated normals, and the pixels whose shading is data."""
    mr, sr, grey = roi.m, roi.sat, roi.grey
    d = np.asarray(light.direction, np.float64)
    amb_grey = (albedo0 * light.ambient[None, None, :]).mean(axis=2)  # A of the grey model
    i_grey = _grey_intensity(light)
    spec0 = _specular(n0, light)
    weights = (mr & ~sr & (spec0 < 0.1 * max(i_grey, 1e-12))).astype(np.float64)
    # near the outline the shading of a pixel mixes grazing slopes and the background: trust it less
    weights *= np.clip(n0[..., 2] / _RIM_NZ, 0.0, 1.0) ** 2
    # the albedo level: photo ≈ g (A + i max(n·d, 0)) on the usable pixels (about 1 for a light
    # estimated from this photo, a given light's level otherwise)
    model0 = amb_grey + i_grey * np.maximum((n0 * d).sum(-1), 0.0)
    gain = float((weights * grey * model0).sum() / max((weights * model0 * model0).sum(), 1e-300))
    for _ in range(10 if settings.darker < 1 else 0):
        # the level of the bright envelope: a pixel darker than the model may be paint or a cast
        # shadow and counts `darker` times, one brighter cannot be either (same loss as refine.py)
        a = weights * np.where(grey < gain * model0, settings.darker, 1.0)
        gain = float((a * grey * model0).sum() / max((a * model0 * model0).sum(), 1e-300))
    if not gain > 0:
        raise LightingError("the photo does not brighten where the light faces the inflated surface: "
                            "check the light (direction toward the light, OpenGL frame)")
    # a pixel brighter than any Lambertian normal could make it is a highlight: no data there
    bright = mr & (grey > _BRIGHT_LIMIT * gain * (amb_grey + i_grey))
    if bright.any():
        bright = cv2.dilate(bright.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        weights[bright] = 0.0
    return _Level(d, amb_grey, i_grey, weights, gain)


def _refine(roi, fit, inflated, n0, exponent, height_scale, curves, settings, say):
    """The shading refinement on a work grid of bounded size: (normals, height, its report)."""
    h, z0, g0x, g0y = inflated
    mr = roi.m
    factor = max(1, int(math.ceil(math.sqrt(mr.sum() / WORK_PIXELS))))
    say(f"refining by the shading (grid 1/{factor})")
    mw, gwx, gwy, Yw, ww, aw = _work_grid(mr, factor, exponent, height_scale, curves, roi.offset,
                                          roi.grey, fit.weights, fit.amb_grey, (h, g0x, g0y))
    delta_w, info = refine_height(mw, gwx, gwy, Yw, ww, fit.gain * aw, fit.gain * fit.i_grey, fit.d,
                                  settings)
    info["ran"] = True
    info["grid_factor"] = factor
    if info["kept"] == "inflated":  # no refined candidate lowered the shading error
        info["mean_change_deg"] = 0.0
        return n0, z0, info
    delta = _upsample(delta_w, factor, mr.shape) * factor  # heights scale with the pixel size
    delta[~mr] = 0.0
    dx, dy = INF.height_gradient(delta, mr)
    k = info["height_scale"]
    nr = INF.gradient_to_normals(k * g0x + dx, k * g0y + dy, mr)
    zr = k * z0 + delta
    cos = np.einsum("ij,ij->i", nr[mr], n0[mr])  # both unit on the mask
    info["mean_change_deg"] = float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).mean())
    return nr, zr, info


def _trusted_rgbn(albedo, normals, shaded, mask, saturated, encoding, alpha=None):
    """An RGBNImage of buffers made here (float32, unit normals on the mask, zero off it).

    ``RGBNImage.__post_init__`` re-validates and copies every full-size buffer, which
    on a 24-Mpx photo costs seconds for a small ROI; these buffers are valid by construction.
    """
    rgbn = RGBNImage.__new__(RGBNImage)
    rgbn.albedo, rgbn.normals, rgbn.shaded = albedo, normals, shaded
    rgbn.mask, rgbn.saturated, rgbn.encoding, rgbn.sources = mask, saturated, encoding, {}
    rgbn.alpha = alpha  # the sprite's opacity, carried to the folder (docs/rgba.md)
    return rgbn


def _specular(n, light):
    """Grey specular term ``k_s i max(h·n, 0)^α`` (H, W)."""
    if light.specular <= 0:
        return np.zeros(n.shape[:2])
    hn = np.maximum((n * light.half_vector).sum(-1), 0.0)
    return light.specular * light.intensity * hn ** light.shininess


def _work_grid(mr, factor, exponent, scale, curves, offset, grey, weights, amb, full):
    """The refinement's grid: the ROI reduced by ``factor`` (area averages)."""
    if factor == 1:
        h, gx, gy = full
        return mr, gx, gy, grey, weights, amb
    mw = INF.downsample_mask(mr, factor)
    size = (mw.shape[1], mw.shape[0])
    hh, ww_ = mw.shape[0] * factor, mw.shape[1] * factor

    def shrink(a):
        pad = np.zeros((hh, ww_), np.float64)
        pad[:a.shape[0], :a.shape[1]] = a
        return cv2.resize(pad, size, interpolation=cv2.INTER_AREA)

    wsum = shrink(weights * mr)
    with np.errstate(invalid="ignore", divide="ignore"):
        Yw = np.where(wsum > 0, shrink(grey * weights * mr) / wsum, 0.0)
        aw = np.where(wsum > 0, shrink(amb * weights * mr) / wsum, 0.0)
    ww = np.where(mw, wsum, 0.0)
    small_curves = [Curve(points=(c.points - offset + 0.5) / factor - 0.5, kind=c.kind, height=(
        c.height / factor if (c.kind == "height") else c.height)) for c in curves]
    _, _, gx, gy, _, _ = _inflate(mw, exponent, scale, small_curves, (0.0, 0.0))
    return mw, gx, gy, Yw, ww, aw


def _upsample(a, factor, shape):
    """Cubic upsampling from the working grid, pixel areas aligned."""
    big = cv2.resize(a.astype(np.float32), (a.shape[1] * factor, a.shape[0] * factor),
                     interpolation=cv2.INTER_CUBIC)
    return big[:shape[0], :shape[1]].astype(np.float64)


def _blur(a, sigma):
    """Gaussian blur of an (H, W[, C]) float32 image; wide ones on a reduced copy.

    Beyond σ = 4 the image is area-reduced by σ/2 (a power of two), blurred with
    σ = 2 there and enlarged bilinearly: the same low-pass at a fraction of the
    cost (the fill below needs a smooth value, not an exact Gaussian)."""
    if sigma <= 4:
        return cv2.GaussianBlur(a, (0, 0), sigma)
    k = int(sigma // 2)
    h, w = a.shape[:2]
    small = cv2.resize(a, (max(1, -(-w // k)), max(1, -(-h // k))), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), 2.0)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _grey_intensity(light):
    """The direct light's grey level: the intensity times its colour's mean (1 for a fitted
    colour, but a given lighting file's colour need not be normalised)."""
    return light.intensity if light.color is None else light.intensity * float(np.mean(light.color))


def _albedo(ir, n, mr, sr, light, gain):
    """Photo / shading per channel; unreliable pixels from their neighbours; clamped."""
    d = np.asarray(light.direction, np.float32)
    n32 = n.astype(np.float32)
    facing = np.maximum(n32 @ d, 0.0)
    amb = np.asarray(light.ambient, np.float32)
    direct = np.float32(light.intensity) * facing[..., None]
    if light.color is not None:  # the light's colour, on its direct term only (white: no factor)
        direct = direct * np.asarray(light.color, np.float32)[None, None, :]
    shading = amb[None, None, :] + direct
    floor = _SHADE_FLOOR * (float(light.ambient.mean()) + _grey_intensity(light))
    # every channel's shading above the floor (a channel without ambient light is 0 in shadow)
    weakest = light.intensity if light.color is None else light.intensity * float(np.min(light.color))
    reliable = mr & ~sr & (float(amb.min()) + weakest * facing >= floor)
    num = ir
    if light.specular > 0:
        spec = _specular(n, light).astype(np.float32)[..., None]
        if light.specular_color is not None:
            spec = spec * np.asarray(light.specular_color, np.float32)[None, None, :]
        num = np.maximum(ir - spec, 0.0)
    else:
        num = np.maximum(ir, 0.0)
    ratio = np.zeros_like(ir)
    np.divide(num, shading, out=ratio, where=reliable[..., None])
    if reliable.any():
        # a ratio far above the object's typical albedo is a highlight or a wrong normal: cap it
        typical = ratio[reliable]
        typical = np.median(typical[::max(1, typical.shape[0] // 50_000)], axis=0)
        cap = np.float32(4.0 * float(typical.max()))
        np.minimum(ratio, cap, out=ratio)
    filled = ratio.copy()
    missing = mr & ~reliable
    if missing.any():
        if reliable.any():
            wt = reliable.astype(np.float32)
            weighted = ratio * wt[..., None]
            sigma = 2.0
            todo = missing.copy()
            while todo.any() and sigma < 4 * max(mr.shape):
                num_b = _blur(weighted, sigma)
                den_b = _blur(wt, sigma)
                ok = todo & (den_b > 1e-3)
                filled[ok] = num_b[ok] / den_b[ok, None]
                todo &= ~ok
                sigma *= 2.0
            if todo.any():
                filled[todo] = typical
        else:
            filled[missing] = np.median(np.maximum(ir[mr], 0.0) / max(gain, 1e-12), axis=0)
    top = float(np.percentile(filled[mr].max(-1), 99.5)) if mr.any() else 1.0
    scale = top / 0.95 if top > 0.95 else 1.0
    albedo = np.clip(filled / np.float32(scale), 0.0, 1.0)
    albedo[~mr] = 0.0
    light_out = light
    if scale != 1.0:
        light_out = Lighting(ambient=light.ambient * scale, direction=light.direction,
                               intensity=light.intensity * scale, specular=light.specular * scale,
                               shininess=light.shininess, specular_color=light.specular_color,
                               diagnostics=light.diagnostics, color=light.color)
    info = {"reliable_pixels": int(reliable.sum()), "filled_pixels": int(missing.sum()),
            "scale": scale, "clipped_pixels": int((filled[mr] > scale).any(-1).sum())}
    return albedo.astype(np.float32), light_out, info
