"""Composition of the relit region over the untouched original (paper section 7).

Inside the target region Λ the result is the warped buffers relit by the
estimated light plus the warped residue, ``shade(ρ∘W, n*) + R∘W``
(:func:`compose_relit`, :func:`relight_step`); the residue
``R = I − shade(ρ, n)`` holds whatever the shading model does not explain
(estimation errors, global illumination), so adding it back keeps the relit
region from showing a seam against the original. The pipeline carries it
split into ratios of the model's terms and an additive part
(:func:`warp_split_step`, :func:`rgbnwarp.shading.relight_split`), which keeps
shadows dark, lets a highlight's error move with the lobe and never goes below
zero. Outside Λ the original picture is copied bit for bit.

Two masks go with the result:

- ``alpha``, the seam mask: where the composite may break and a user may want
  to blend. It is 1 on the moving boundary L (the fixed arc joins with C¹
  continuity and needs nothing) and where the warp read outside the picture,
  falling linearly to 0 over ``width`` pixels.
- ``uncovered``, Γ = Ω − Λ: what the deformed object no longer covers. It is
  filled by OpenCV inpainting (``telea`` or ``ns``), or left as it was (``none``).

Conventions: arrays ``[row, col, channel]``; polylines are (N, 2) pixel
``(x, y)`` = (column, row) points; a window ``origin`` is the ``(x0, y0)``
pixel of its top-left pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError

__all__ = ["FILL_METHODS", "RelitBuffers", "compose_relit", "paste", "seam_mask", "fill_uncovered",
           "relight_step", "warp_relit_step", "warp_split_step", "window_slices", "NEUTRAL_SPLIT"]

# the residue split of a pixel the model knows nothing about: ratios 1, additive part 0
NEUTRAL_SPLIT = np.array([1.0] * 9 + [0.0] * 3, np.float32)

FILL_METHODS = ("telea", "ns", "none")


def window_slices(shape, origin, image_shape):
    """Row and column slices of a window of ``shape`` at ``origin`` = (x0, y0) in an image.

    Raises InputError when the window does not fit inside the image.
    """
    h, w = int(shape[0]), int(shape[1])
    x0, y0 = int(origin[0]), int(origin[1])
    if x0 < 0 or y0 < 0 or y0 + h > image_shape[0] or x0 + w > image_shape[1]:
        raise InputError(f"window {w}x{h} at (x={x0}, y={y0}) does not fit inside the "
                         f"{image_shape[1]}x{image_shape[0]} image")
    return slice(y0, y0 + h), slice(x0, x0 + w)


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


def compose_relit(original, relit, residue, region, *, known=None, fallback=None,
                  origin=(0, 0), out=None):
    """The paper's local composition: ``relit + residue`` inside Λ, the original outside.

    Parameters
    ----------
    original : (H, W, 3) float32 array
        The picture before this warp.
    relit : (h, w, 3) float array
        ``shade(ρ∘W, n*)`` over the window.
    residue : (h, w, 3) float array
        ``R∘W`` over the window.
    region : (h, w) bool array
        Λ inside the window.
    known : (h, w) bool array, optional
        Where the warped albedo and normals are known; elsewhere in Λ the
        ``fallback`` (the colour warp) is used. All True when None.
    fallback : (h, w, 3) float array, optional
        Needed when ``known`` is not all True inside ``region``.
    origin : (x0, y0)
        Window position.
    out : array, optional
        ``original`` itself, to compose in place.

    Returns
    -------
    (H, W, 3) float32 array, bit-identical to ``original`` outside ``region``.
    """
    relit = np.asarray(relit, dtype=np.float32)
    residue = np.asarray(residue, dtype=np.float32)
    if relit.shape != residue.shape:
        raise InputError(f"relit {relit.shape} and residue {residue.shape} must have the same shape")
    patch = relit + residue
    if known is not None:
        known = np.asarray(known, dtype=bool)
        missing = np.asarray(region, bool) & ~known
        if missing.any():
            if fallback is None:
                raise InputError(f"{int(missing.sum())} pixels of the target region read unknown "
                                 "albedo/normals; pass fallback= (the colour warp) for them")
            np.copyto(patch, np.asarray(fallback, np.float32), where=~known[:, :, None])
    return paste(original if out is not None else np.asarray(original, dtype=np.float32), patch,
                 region, origin=origin, out=out)


@dataclass
class RelitBuffers:
    """The full-size state a relit warp step reads (the previous one) and writes.

    Attributes
    ----------
    color : (H, W, 3) float32
        The plain colour warp so far.
    result : (H, W, 3) float32
        The relit picture so far.
    albedo, residue, normals : (H, W, 3) float32
        The transported buffers (normals unit, zero where unknown).
    known : (H, W) bool
        Where albedo and normals are known.
    """

    color: np.ndarray
    result: np.ndarray
    albedo: np.ndarray
    residue: np.ndarray
    normals: np.ndarray
    known: np.ndarray

    def copy(self) -> "RelitBuffers":
        return RelitBuffers(*(np.array(getattr(self, n), copy=True) for n in _BUFFER_NAMES))


_BUFFER_NAMES = ("color", "result", "albedo", "residue", "normals", "known")


def _check_buffers(buf, name, shape=None, *, writable=False):
    shape = tuple(buf.color.shape[:2]) if shape is None else shape
    for n in _BUFFER_NAMES:
        a = getattr(buf, n)
        want = shape if n == "known" else shape + (3,)
        dtype = np.bool_ if n == "known" else np.float32
        if not (isinstance(a, np.ndarray) and a.shape == want and a.dtype == dtype
                and a.flags.c_contiguous and (a.flags.writeable or not writable)):
            raise InputError(f"{name}.{n} must be a C-contiguous {np.dtype(dtype).name} array of "
                             f"shape {want}{' (written in place)' if writable else ''}, got "
                             f"{getattr(a, 'dtype', type(a).__name__)} {np.shape(a)}")
    return shape


def warp_relit_step(src, dst, displacement, jacobian, region, *, origin=(0, 0),
                    prev_is_color=False):
    """The transport of a relit warp step (paper section 6), fused and written in place.

    For the window pixels where ``region`` (Λ) is True, with ``W(x) = x + F(x)``
    and ``DW = I + DF``: the colour and the previous result are sampled
    bilinearly at W(x) (:func:`rgbnwarp.deform.warp_colors`), albedo and residue
    from the known corners only (:func:`rgbnwarp.deform.warp_masked`), the
    normals carried by ``g(W(x)) · DW(x)`` (:func:`rgbnwarp.deform.warp_normals`),
    and ``known`` is where albedo and normals came out known. ``dst.result``
    gets the warped previous result, the fallback of :func:`compose_relit`;
    :func:`relight_step` then relights the known pixels. Same operations in the
    same order and precision as those functions one after the other (and
    :func:`paste`), so the same bits, in one pass over Λ with no window-sized
    temporaries; every pixel outside Λ of every ``dst`` buffer is left as it is.

    Parameters
    ----------
    src : RelitBuffers
        The state before the step (read only).
    dst : RelitBuffers
        Written in place at Λ's pixels (usually ``src.copy()``); no buffer may
        share memory with ``src``'s (``src.result`` may be ``src.color``).
    displacement, jacobian, region, origin :
        The field's F and DF over the window, Λ in it, and the window's
        position, as in :func:`rgbnwarp.deform.warp_step_colors`.
    prev_is_color : bool
        The previous result equals the colour warp (no relit step yet): the
        colour sample is used for it, and ``src.result`` is not read.

    Returns
    -------
    (outside, min_det, n_folded)
        As :func:`rgbnwarp.deform.warp_step_colors` returns them: the region
        pixels whose W(x) read beyond the picture, the smallest det(DW) over the
        region and the number of pixels with det(DW) ≤ 0 (no warning; see
        :func:`rgbnwarp.deform.fold_warning`).

    Conventions: pixel (x, y) = (column, row), y down; normals OpenGL frame.
    """
    from . import _kernels as K
    from . import deform as D

    shape = _check_buffers(src, "src")
    _check_buffers(dst, "dst", shape, writable=True)
    for n in _BUFFER_NAMES:
        for m in _BUFFER_NAMES:
            if np.may_share_memory(getattr(dst, n), getattr(src, m)):
                raise InputError(f"dst.{n} shares memory with src.{m}; dst is written while src "
                                 "is read: pass copies")
    F, J, reg, x0, y0 = D._step_inputs(displacement, jacobian, region, origin, shape)
    outside = np.empty(reg.shape, np.bool_)
    det_min = np.empty(reg.shape[0])
    n_folded = np.empty(reg.shape[0], np.int64)
    D._parallel(K.warp_step_buffers_kernel, src.color, src.result, not prev_is_color, src.albedo,
                src.residue, src.normals, src.known, F, J, x0, y0, reg, 0.5, dst.color,
                dst.result, dst.albedo, dst.residue, dst.normals, dst.known, outside, det_min,
                n_folded)
    return outside, D._min_det(det_min), int(n_folded.sum())


def warp_split_step(split, known, displacement, region, *, origin=(0, 0)):
    """Transport the residue split over Λ as the residue is transported (known corners only).

    Parameters
    ----------
    split : (H, W, 12) float32 array
        :func:`rgbnwarp.shading.split_residue` before the step (read only).
    known : (H, W) bool array
        Where it is known before the step.
    displacement : (h, w, 2) float array
        F over the window (W(x) = x + F(x)).
    region : (h, w) bool array
        Λ inside the window at ``origin`` = (x0, y0).

    Returns
    -------
    (H, W, 12) float32: ``split`` itself, Λ's pixels transported in place (neutral where
    nothing known is read). The window is sampled in full before any pixel is written, so
    reading and writing the same array is safe (and saves a full-size copy per step).

    Conventions: pixel (x, y) = (column, row), y down.
    """
    from . import deform as D

    region = np.asarray(region, dtype=bool)
    rows, cols = window_slices(region.shape, origin, split.shape)
    inverse = D.identity_map(region.shape, origin)
    inverse += np.asarray(displacement, np.float64)
    warped, ok = D.warp_masked(split, known, inverse, region=region)
    warped[~ok] = NEUTRAL_SPLIT
    split[rows, cols][region] = warped[region]
    return split


def relight_step(buf, region, lighting, *, origin=(0, 0)):
    """Relight the known pixels of Λ in place: ``result = shade(ρ, n) + R`` (paper section 7).

    Where ``region`` is True and ``buf.known``, ``buf.result`` becomes the
    float32 Blinn–Phong value of ``buf.albedo`` and ``buf.normals``
    (:func:`rgbnwarp.shading.shade`) plus ``buf.residue``, added in float32 as
    :func:`compose_relit` does; every other pixel is left as it is (after
    :func:`warp_relit_step` they hold the colour-warp fallback).

    Parameters
    ----------
    buf : RelitBuffers
        The warped state (``result`` is written in place).
    region : (h, w) bool array
        Λ inside the window.
    lighting : rgbnwarp.shading.Lighting
    origin : (x0, y0)
        Pixel of the window's top-left pixel centre.
    """
    from . import _kernels as K
    from . import deform as D

    shape = _check_buffers(buf, "buf", writable=True)
    reg = np.asarray(region)
    if reg.dtype != np.bool_ or reg.ndim != 2:
        raise InputError(f"region must be a boolean (h, w) array, got {reg.dtype} {reg.shape}")
    rows, cols = window_slices(reg.shape, origin, shape)
    D._parallel(K.relight_region_kernel, buf.albedo, buf.normals, buf.residue, buf.known,
                np.ascontiguousarray(reg).view(np.uint8), cols.start, rows.start,
                lighting.params(), buf.result)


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
    offsets = sorted(((dy * dy + dx * dx, dy, dx) for dy in range(-r, r + 1)
                      for dx in range(-r, r + 1) if dy * dy + dx * dx < width * width), reverse=True)
    if ys.size * len(offsets) > h * w // 4:
        dist = cv2.distanceTransform(np.where(seeds > 0, 0, 255).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
        return np.clip(1.0 - dist / np.float32(width), 0.0, 1.0).astype(np.float32)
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


def fill_uncovered(image, uncovered, method="telea", *, radius=5.0, out=None, exclude=None,
                   noise=True, seed=0):
    """Fill Γ (what the object no longer covers) by OpenCV inpainting, from the background side.

    Parameters
    ----------
    image : (H, W, C) float32 array
        Linear picture; only pixels of ``uncovered`` change.
    uncovered : (H, W) bool array
        Γ = Ω − Λ.
    method : {"telea", "ns", "none"}
        Telea's fast marching, Navier–Stokes, or no fill.
    radius : float
        Neighbourhood radius of the inpainting in pixels.
    out : array, optional
        ``image`` itself (a float32 array) to fill in place, without copying
        the picture.
    exclude : (H, W) bool array, optional
        Pixels that must not feed the fill: the deformed object (Λ). The
        inpainting treats them as unknown too, so Γ takes the background's
        colour only, not the object's (a halo otherwise).
    noise : bool
        Add the background's own fine texture to the smooth fill: zero-mean
        Gaussian noise with the per-channel standard deviation of the known
        background around Γ after a 5x5 blur is taken off (seeded by ``seed``),
        so the filled patch is as grainy as what surrounds it.

    Returns
    -------
    (H, W, C) float32 array (``out`` when given)

    Notes
    -----
    Each channel is inpainted as 16-bit codes spanning the window's own value
    range (OpenCV 5.1's Telea returns garbage for float32 input), on the
    bounding box of Γ plus a margin, so a small Γ costs little on a large
    picture. Pixels outside Γ are returned unchanged, bit for bit.
    """
    if method not in FILL_METHODS:
        raise InputError(f"fill method must be one of {', '.join(FILL_METHODS)}, got {method!r}")
    img = np.asarray(image, dtype=np.float32)
    mask = np.asarray(uncovered, dtype=bool)
    if mask.shape != img.shape[:2]:
        raise InputError(f"uncovered mask has shape {mask.shape} but the image is {img.shape[:2]}")
    if exclude is not None:
        exclude = np.asarray(exclude, dtype=bool)
        if exclude.shape != mask.shape:
            raise InputError(f"exclude mask has shape {exclude.shape} but the image is {img.shape[:2]}")
    if out is None:
        out = img.copy()
    elif out is not image or img is not image:
        raise InputError("fill_uncovered(out=...) must be the image itself, a float32 array "
                         "(in-place fill)")
    if method == "none" or not mask.any():
        return out
    flag = cv2.INPAINT_TELEA if method == "telea" else cv2.INPAINT_NS
    rows, cols = np.nonzero(mask)
    pad = int(np.ceil(radius)) + 10
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, img.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, img.shape[1])
    m = mask[r0:r1, c0:c1]
    hole = m.copy()
    if exclude is not None:
        hole |= exclude[r0:r1, c0:c1]  # the object is no source: only the background feeds Γ
    sub_mask = hole.astype(np.uint8) * 255
    flat = img.ndim == 2
    sub = img[r0:r1, c0:c1]
    if flat:
        sub = sub[:, :, None]
    filled = np.empty_like(sub)
    source = sub_mask == 0
    if not source.any():  # nothing to take the fill from: keep the plain inpainting of Γ
        sub_mask = m.astype(np.uint8) * 255
        source = ~m
    feed = sub
    if exclude is not None and source.any() and (hole & ~m).any():
        # The object must not feed Γ, but inpainting all of it costs what Λ's size does (150 ms
        # on a 0.3-Mpx case): give its pixels the colour of the nearest background pixel instead
        # (one exact distance transform) and inpaint Γ alone, from background colours only.
        from scipy.ndimage import distance_transform_edt

        # (smoothed over the background alone, so that Γ's fill is as smooth as Telea's own and
        # the grain added below is the background's, not twice it)
        iy, ix = distance_transform_edt(hole, return_distances=False, return_indices=True)
        w8 = source.astype(np.float32)
        den = cv2.blur(w8, (7, 7))
        smooth = np.stack([cv2.blur(np.ascontiguousarray(sub[:, :, k]) * w8, (7, 7)) for k in range(sub.shape[2])],
                          axis=2) / np.maximum(den, 1e-6)[:, :, None]
        feed = sub.copy()
        obj = hole & ~m
        feed[obj] = smooth[iy[obj], ix[obj]]
        sub_mask = m.astype(np.uint8) * 255
    for k in range(sub.shape[2]):
        # 16-bit codes over the window's value range: OpenCV 5's Telea gives garbage on
        # float32 input, and 1/65535 of the range is far below anything visible.
        chan = feed[:, :, k]
        lo = float(chan[source].min()) if source.any() else 0.0
        hi = float(chan[source].max()) if source.any() else 1.0
        scale = (hi - lo) / 65535.0 if hi > lo else 1.0
        codes = np.rint(np.clip((chan - lo) / scale, 0, 65535)).astype(np.uint16)
        res = cv2.inpaint(codes, sub_mask, float(radius), flag)
        filled[:, :, k] = res.astype(np.float32) * np.float32(scale) + np.float32(lo)
    if noise:
        # the background's fine texture: what a 5x5 blur takes off it, in a ring around Γ
        near = cv2.dilate(m.astype(np.uint8), np.ones((17, 17), np.uint8)) > 0
        ring = near & source
        ring_in = cv2.erode(source.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        ring &= ring_in
        if ring.sum() >= 16:
            rng = np.random.default_rng(seed)
            for k in range(sub.shape[2]):
                chan = np.where(source, sub[:, :, k], filled[:, :, k]).astype(np.float32)
                fine = chan - cv2.blur(chan, (5, 5))
                # a 5x5 box mean removes 1/25 of white noise's variance: undo that
                sd = float(np.std(fine[ring])) * math.sqrt(25.0 / 24.0)
                grain = rng.standard_normal(int(m.sum())).astype(np.float32) * np.float32(sd)
                filled[:, :, k][m] += grain
    view = out[r0:r1, c0:c1]
    view[m] = (filled[:, :, 0] if flat else filled)[m]
    return out
