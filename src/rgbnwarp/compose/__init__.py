"""Composition of a warp step over the untouched original (paper section 7): outline, seam, fill.

Inside the target region Λ the pipeline writes the relit, transported buffers
(:mod:`rgbnwarp.transport.step`, :func:`rgbnwarp.light.relight_split`); outside Λ
the previous picture is kept bit for bit (the fused step writes Λ's pixels only; :func:`paste`
puts a window's patch over a picture the same way, for the unfused reference), except in a
band a pixel or two wide beyond the new outline L, where the warped picture is a layer
whose coverage falls softly to 0 (:mod:`rgbnwarp.compose.outline`): the new outline is as
soft as the photo's own edges, not a pixel staircase.

Three masks go with the result:

- ``coverage``, the warped layers' coverage (:func:`outline_coverage`): 1 on Λ, falling to 0
  over the band beyond L with the exact area of each pixel inside Λ grown by the rim.
- ``seam``, the seam mask (:func:`seam_mask`): where the composite may break and a
  user may want to blend. It is 1 on the moving boundary L (the fixed arc joins with
  C¹ continuity and needs nothing) and where the warp read outside the picture,
  falling linearly to 0 over ``width`` pixels.
- ``uncovered``, Γ = Ω − Λ: what the deformed object no longer covers. It is filled
  (:func:`fill_uncovered`, :mod:`rgbnwarp.compose.fill`) from the background around it: a
  membrane continues its low frequencies and its own texture is copied in (``membrane``),
  or OpenCV inpainting (``telea``, ``ns``), or it is left as it was (``none``).

The reference text is docs/compose.md.

Conventions: arrays ``[row, col, channel]``; polylines are (N, 2) pixel ``(x, y)`` =
(column, row) points; a window ``origin`` is the ``(x0, y0)`` pixel of its top-left
pixel (README, "Conventions").
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..errors import InputError
from ..transport import window_slices
from .fill import DEFAULT_FILL, FILL_METHODS, fill_margin, fill_uncovered, membrane
from .outline import (REACH, RIM, OutlineBand, OutlineLayer, carry_weight, half_plane_coverage,
                      near_field, outline_band, outline_coverage, uncovered_area)

__all__ = ["FILL_METHODS", "DEFAULT_FILL", "RIM", "paste", "seam_mask", "fill_uncovered",
           "fill_margin", "membrane", "outline_coverage", "half_plane_coverage", "carry_weight",
           "OutlineLayer", "OutlineBand", "outline_band", "near_field", "uncovered_area", "REACH"]


def paste(base, patch, region, *, origin=(0, 0), out=None):
    """Copy of ``base`` with ``patch`` written where ``region`` is True.

    Parameters
    ----------
    base : (H, W, ...) array
    patch : (h, w, ...) array
        Window values, same trailing shape and dtype kind as ``base``.
    region : (h, w) bool array
        Pixels of the window to replace.
    origin : (x0, y0)
        Window position in ``base``.
    out : array, optional
        ``base`` itself to paste in place (no copy of the whole picture).

    Returns
    -------
    array like ``base``; every pixel outside ``region`` is ``base``'s, bit for bit.
    """
    base = np.asarray(base)
    patch = np.asarray(patch)
    region = np.asarray(region, dtype=bool)
    if patch.shape[:2] != region.shape or patch.shape[2:] != base.shape[2:]:
        raise InputError(f"patch {patch.shape} and region {region.shape} do not match each other "
                         f"or the base {base.shape}")
    rows, cols = window_slices(region.shape, origin, base.shape)
    if out is None:
        out = base.copy()
    elif out is not base:
        raise InputError("paste(out=...) must be the base array itself (in-place paste)")
    where = region.reshape(region.shape + (1,) * (patch.ndim - 2))
    np.copyto(out[rows, cols], patch, casting="same_kind", where=where)
    return out


def seam_mask(shape, polylines=(), *, outside=None, width=2.0, closed=False):
    """Alpha mask of the seams: 1 on the curves and where the warp read outside the picture.

    Parameters
    ----------
    shape : (H, W)
    polylines : sequence of (N, 2) float arrays
        Curves in pixel (x, y) along which the composite may break (L).
    outside : (H, W) bool array, optional
        Pixels whose W(x) lay outside the picture.
    width : float
        Distance in pixels over which the mask falls from 1 to 0 (> 0).
    closed : bool
        Draw each polyline closed.

    Returns
    -------
    (H, W) float32 array in [0, 1].
    """
    if not width > 0:
        raise InputError(f"seam width must be a positive number of pixels, got {width}")
    h, w = int(shape[0]), int(shape[1])
    seeds = np.zeros((h, w), np.uint8)
    shift = 4  # sub-pixel precision of the drawing: 1/16 px
    for line in polylines:
        pts = np.asarray(line, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            continue
        fixed = np.rint(pts * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(seeds, [fixed], bool(closed), 255, 1, cv2.LINE_8, shift)
    if outside is not None:
        outside = np.asarray(outside, dtype=bool)
        if outside.shape != (h, w):
            raise InputError(f"outside mask has shape {outside.shape}, expected {(h, w)}")
        seeds[outside] = 255
    nz = cv2.findNonZero(seeds)  # (x, y) points; a few times faster than np.nonzero
    if nz is None:
        return np.zeros((h, w), np.float32)
    nz = nz.reshape(-1, 2)
    xs, ys = nz[:, 0].astype(np.intp), nz[:, 1].astype(np.intp)
    # The mask is non-zero only closer than `width` to a seed, where the exact distance is
    # sqrt(dx² + dy²) to a seed at a small integer offset: splatting those offsets from the
    # seeds gives the same float32 values as OpenCV's exact (DIST_MASK_PRECISE) transform of
    # the whole window (tested), at a cost set by the seeds, not the window. Dense seeds
    # (large read-outside areas) take the transform.
    r = int(np.ceil(width))
    # how many offsets there are, counted row by row before they are listed: a wide seam
    # (thousands of pixels) takes the transform without making millions of them first
    count = sum(2 * _half_row(width * width - dy * dy) + 1 for dy in range(-r, r + 1)
                if dy * dy < width * width)
    if ys.size * count > h * w // 4:
        dist = cv2.distanceTransform(np.where(seeds > 0, 0, 255).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
        return np.clip(1.0 - dist / np.float32(width), 0.0, 1.0).astype(np.float32)
    offsets = sorted(((dy * dy + dx * dx, dy, dx) for dy in range(-r, r + 1)
                      for dx in range(-r, r + 1) if dy * dy + dx * dx < width * width), reverse=True)
    d2 = np.full((h, w), -1, np.int32)
    for dd, dy, dx in offsets:  # nearest last: the smallest squared distance wins
        yy, xx = ys + dy, xs + dx
        ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
        d2[yy[ok], xx[ok]] = dd
    near = d2 >= 0
    alpha = np.zeros((h, w), np.float32)
    dist = np.sqrt(d2[near].astype(np.float32))
    alpha[near] = np.clip(1.0 - dist / np.float32(width), 0.0, 1.0)
    return alpha


def _half_row(limit):
    """The largest integer ``dx >= 0`` with ``dx * dx < limit`` (``limit > 0``), as the offsets'
    test ``dy * dy + dx * dx < width * width`` counts them."""
    dx = int(math.isqrt(max(int(math.ceil(limit)) - 1, 0)))
    while (dx + 1) * (dx + 1) < limit:
        dx += 1
    while dx > 0 and dx * dx >= limit:
        dx -= 1
    return dx
