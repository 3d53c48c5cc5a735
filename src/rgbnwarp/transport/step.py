"""One warp step of the pipeline, fused: every buffer transported through W in one pass over Λ.

The stage-by-stage functions of :mod:`rgbnwarp.transport.deform` (``warp_colors``,
``warp_masked``, ``warp_normals``) each make a window-sized result; a step of the pipeline
instead writes straight into the state it carries from step to step (:class:`RelitBuffers`,
held over the box the warp changes: :mod:`rgbnwarp.warp.state`), pixel by pixel, with the
same operations in the same order and
precision, so the same bits.

Call chain::

    start(shaded, albedo, normals, mask, lighting)     -> (src, dst) RelitBuffers
    warp_relit_step(src, dst, F, DF, Λ, origin,        colour, result, albedo, residue,
                    split=)                            normals (through DW), known, and the
                                                       residue split (light.split_residue)
    warp_split_step(split, known, F, Λ, origin)        the split alone (unfused; the reference)
      split_window(...)                                the window it writes (also per tile)
    warp_step_colors(src, dst, F, DF, Λ, origin)       colour-only mode

Public: everything in ``__all__``.

Conventions: pixel (x, y) = (column, row), y down (README, "Conventions"); ``displacement``
is F over the window and ``jacobian`` is DF (of F, not of W = x + F; DW = I + DF);
normals in the OpenGL frame; a window's ``origin`` = (x0, y0) is its top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
from .._shared import parallel as _parallel
from ..errors import InputError
from ..light import NEUTRAL_SPLIT, relit_start
from . import _kernels as K
from .deform import identity_map, warp_masked
from .depth import kernel_args
# (imports of the other parts of the former module)
from ._window import _box, _refuse_bad


__all__ = ['RelitBuffers', 'start', 'warp_relit_step', 'carry_defect', 'warp_split_step', 'split_window', 'warp_step_colors', 'window_slices', 'read_box']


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


def read_box(displacement, region, *, origin=(0, 0), image_shape, block_rows=None):
    """The box of picture pixels a warp step reads: the bilinear corners of W(x) = x + F(x)
    over Λ, as the step kernels clamp them.

    Parameters
    ----------
    displacement : (h, w, 2) float array
        F over the window at ``origin`` = (x0, y0).
    region : (h, w) bool array
        Λ inside the window.
    image_shape : (H, W)
        The picture.
    block_rows : int, optional
        Also give the box of each block of that many window rows (from the same pass).

    Returns
    -------
    (x0, y0, x1, y1) or None
        The half-open box (None when Λ is empty); a step whose buffers cover it (at
        ``box_origin`` = (x0, y0)) reads nothing else.
    blocks : list of (x0, y0, x1, y1) or None
        With ``block_rows`` only (the result is then ``(box, blocks)``): the box that rows
        ``k * block_rows`` to ``(k + 1) * block_rows`` of the window read, None for a block
        without a pixel of Λ.

    Conventions: pixel (x, y) = (column, row), y down.
    """
    F = np.ascontiguousarray(displacement, dtype=np.float64)
    reg = np.ascontiguousarray(np.asarray(region, dtype=bool)).view(np.uint8)
    if F.ndim != 3 or F.shape[2] != 2 or reg.shape != F.shape[:2]:
        raise InputError(f"displacement (h, w, 2) and region (h, w) must match, got {F.shape} and "
                         f"{reg.shape}")
    H, W = int(image_shape[0]), int(image_shape[1])
    rows = np.empty((reg.shape[0], 4), np.int64)
    _parallel.run(K.read_box_kernel, F, reg, int(origin[0]), int(origin[1]), H, W, rows)
    if block_rows is None:
        return _rows_box(rows)
    k = int(block_rows)
    if k < 1:
        raise InputError(f"block_rows={block_rows!r}: must be a positive number of rows")
    return _rows_box(rows), [_rows_box(rows[b:b + k]) for b in range(0, len(rows), k)]


def _rows_box(rows):
    """The box of read_box_kernel's per-row boxes (None when no row holds Λ)."""
    if not len(rows) or rows[:, 1].max() < 0:
        return None
    return (int(rows[:, 0].min()), int(rows[:, 2].min()), int(rows[:, 1].max()) + 1,
            int(rows[:, 3].max()) + 1)


def _step_inputs(displacement, jacobian, region, origin, image_shape, band=None):
    """Check the field window arrays of one warp step; returns (F, J, region uint8, x0, y0)
    (``image_shape``: :func:`_box` of the buffers; ``band``: pixels transported with the
    region but not counted, code 2 in the kernels' region)."""
    F = np.asarray(displacement)
    J = np.asarray(jacobian)
    if F.ndim != 3 or F.shape[2] != 2:
        raise InputError(f"displacement must have shape (H, W, 2) (the field's F over the window), "
                         f"got {F.shape}")
    if J.shape != F.shape[:2] + (2, 2):
        raise InputError(f"jacobian must have shape {F.shape[:2] + (2, 2)} (of F, like the "
                         f"displacement plus 2x2), got {J.shape}")
    reg = np.asarray(region)
    if reg.shape != F.shape[:2] or reg.dtype != np.bool_:
        raise InputError(f"region must be a boolean (H, W) array like the displacement "
                         f"{F.shape[:2]}, got {reg.dtype} {reg.shape}")
    bx, by, H, W, bh, bw = image_shape
    window_slices(F.shape[:2], origin, (H, W))  # inside the picture (the message says so)
    rows, cols = window_slices(F.shape[:2], (int(origin[0]) - bx, int(origin[1]) - by), (bh, bw))
    x0, y0 = cols.start + bx, rows.start + by
    codes = np.ascontiguousarray(reg).view(np.uint8)
    if band is not None:
        b = np.asarray(band)
        if b.shape != reg.shape or b.dtype != np.bool_:
            raise InputError(f"band must be a boolean (H, W) array like the region {reg.shape}, got "
                             f"{b.dtype} {b.shape}")
        codes = codes | (np.ascontiguousarray(b).view(np.uint8) << 1)  # (1: Λ, 2: the band)
    return (np.ascontiguousarray(F, dtype=np.float64), np.ascontiguousarray(J, dtype=np.float64),
            codes, x0, y0)


def _out_buffer(dst, shape, name):
    """dst must be a C-contiguous float32 array of ``shape`` that the kernels write in place."""
    if not (isinstance(dst, np.ndarray) and dst.dtype == np.float32 and dst.shape == tuple(shape)
            and dst.flags.c_contiguous and dst.flags.writeable):
        raise InputError(f"{name} must be a writable C-contiguous float32 array of shape "
                         f"{tuple(shape)} (it is written in place), got "
                         f"{getattr(dst, 'dtype', type(dst).__name__)} {np.shape(dst)}")
    return dst


def warp_step_colors(src, dst, displacement, jacobian, region, *, origin=(0, 0),
                     box_origin=(0, 0), image_shape=None, band=None):
    """One warp step of a colour picture, written in place: ``dst = src ∘ W`` on Λ.

    The pipeline's colour transport, fused: for the window pixels where
    ``region`` is True it forms ``W(x) = x + F(x)``, samples ``src``
    bilinearly there (exactly as :func:`warp_colors` does on
    ``identity_map + F``) and writes the sample into ``dst`` at the pixel;
    every other pixel of ``dst`` is left as it is, bit for bit. It also
    reduces ``det(DW) = det(I + DF)`` over the region, as :func:`fold_count`
    would (without the warning).

    Parameters
    ----------
    src : (H, W, C) float array
        The picture to read; must not share memory with ``dst``.
    dst : (H, W, C) float32 C-contiguous array
        Written in place at the region's pixels (usually a copy of ``src``).
    displacement : (h, w, 2) float array
        The field F over the window (``F[r, c] = F(x0 + c, y0 + r)``).
    jacobian : (h, w, 2, 2) float array
        DF over the window (of F, not of W).
    region : (h, w) bool array
        Λ inside the window.
    origin : (x0, y0)
        Pixel of the window's top-left pixel centre.
    box_origin, image_shape : (x, y) and (H, W), optional
        ``src`` and ``dst`` cover only the box at ``box_origin`` of a picture of
        ``image_shape`` (default: they are the whole picture): W(x), its clamping and
        ``outside`` are the picture's, so the same bits as on the whole picture, as long
        as the box holds the window and :func:`read_box` (else InputError).
    band : (h, w) bool array, optional
        More window pixels transported in the same pass, the same way, but left out of
        ``outside``, ``min_det`` and ``n_folded`` (the soft band beyond L that the pipeline
        takes out of ``dst`` and puts back, :mod:`rgbnwarp.compose.outline`).

    Returns
    -------
    outside : (h, w) bool array
        Region pixels whose W(x) lay beyond the picture's half-pixel border.
    min_det : float
        Smallest det(DW) over the region (``inf`` when it is empty).
    n_folded : int
        Region pixels with det(DW) ≤ 0.

    Conventions: pixel (x, y) = (column, row), y down.
    """
    s = np.asarray(src)
    flat = s.ndim == 2
    if s.ndim not in (2, 3):
        raise InputError(f"src must have shape (H, W) or (H, W, C), got {s.shape}")
    s = np.asarray(s[:, :, None] if flat else s, dtype=np.float32)  # a view is read as it is
    d = _out_buffer(dst, np.shape(src), "dst")
    if np.may_share_memory(s, d):
        raise InputError("src and dst must be different arrays (dst is written while src is read)")
    box = _box(box_origin, image_shape, s.shape)
    F, J, reg, x0, y0 = _step_inputs(displacement, jacobian, region, origin, box, band)
    outside = np.empty(reg.shape, np.bool_)
    det_min = np.empty(reg.shape[0])
    n_folded = np.empty(reg.shape[0], np.int64)
    bad = np.empty(reg.shape[0], np.uint8)
    _parallel.run(K.warp_step_color_kernel, s, F, J, x0, y0, reg,
                  d[:, :, None] if flat else d, outside, det_min, n_folded, box[2], box[3],
                  box[0], box[1], bad)
    _refuse_bad(bad)
    return outside, _min_det(det_min), int(n_folded.sum())


def _min_det(det_min):
    return float(np.min(det_min)) if det_min.size else float("inf")


@dataclass
class RelitBuffers:
    """The state a relit warp step reads (the previous one) and writes: over the whole
    picture, or over a box of it (``box_origin``/``image_shape`` of :func:`warp_relit_step`).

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
        # what is only read may be a view (a crop of the inputs); what is written is whole
        if not (isinstance(a, np.ndarray) and a.shape == want and a.dtype == dtype
                and (a.flags.c_contiguous and a.flags.writeable or not writable)):
            raise InputError(f"{name}.{n} must be a{' C-contiguous' if writable else 'n'} "
                             f"{np.dtype(dtype).name} array of "
                             f"shape {want}{' (written in place)' if writable else ''}, got "
                             f"{getattr(a, 'dtype', type(a).__name__)} {np.shape(a)}")
    return shape


def warp_relit_step(src, dst, displacement, jacobian, region, *, origin=(0, 0),
                    prev_is_color=False, split=None, box_origin=(0, 0), image_shape=None,
                    band=None, stretch=None, height=None, defect_light=None, defect_gain=None):
    """The transport of a relit warp step (paper section 6), fused and written in place.

    For the window pixels where ``region`` (Λ) is True, with ``W(x) = x + F(x)``
    and ``DW = I + DF``: the colour and the previous result are sampled
    bilinearly at W(x) (:func:`rgbnwarp.transport.warp_colors`), albedo and residue
    from the known corners only (:func:`rgbnwarp.transport.warp_masked`), the
    normals carried by ``g(W(x)) · DW(x)`` (:func:`rgbnwarp.transport.warp_normals`),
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
        position, as in :func:`rgbnwarp.transport.warp_step_colors`.
    prev_is_color : bool
        The previous result equals the colour warp (no relit step yet): the
        colour sample is used for it, and ``src.result`` is not read.
    split : (H, W, 12) float32 C-contiguous array, optional
        The residue split (:func:`rgbnwarp.light.split_residue`) before the
        step, transported over Λ in place in the same pass: the bits of
        :func:`warp_split_step` with ``src.known`` (known corners only, neutral
        where nothing known is read).
    box_origin, image_shape : optional
        Every buffer (and ``split``) covers only this box of the picture, as in
        :func:`warp_step_colors`.
    band : (h, w) bool array, optional
        More window pixels transported (the split too) in the same pass but not counted,
        as in :func:`warp_step_colors`.
    stretch : (h, w, 3) float array, optional
        With ``height``: (√det, ∂log s/∂x, ∂log s/∂row) per window pixel; None (the
        pipeline's way): ``height.stretch`` (:class:`rgbnwarp.transport.Stretch`) read at the
        window's pixels, the same bits for a tile as for the whole window.
    height : SourceHeight, optional
        The scale depth model (:mod:`rgbnwarp.transport.depth`): the normals follow
        ``z* = P + m ∘ W + s · ρ ∘ W``, s the low-passed det(DW)^(-1/2), with the relief ρ and
        base of :func:`source_height` (read at W(x)). None: the paper's rule (``keep``), bit
        for bit.
    defect_light : Lighting, optional
        The light ``split`` was made under (with no visibility or gain taken out). Given, the
        interpolation defect -- the colour read at W(x) less the split read there relit under
        that light with the normal read there before DW -- is added to the split's additive
        part, so that a step that keeps the normals gives the colour warp back where the
        buffers vary within a pixel (an outline, a crease).
    defect_gain : (float, float), optional
        The view gain taken out of ``split`` (:func:`carry_defect`'s ``direct_gain``).

    Returns
    -------
    (outside, min_det, n_folded)
        As :func:`rgbnwarp.transport.warp_step_colors` returns them: the region
        pixels whose W(x) read beyond the picture, the smallest det(DW) over the
        region and the number of pixels with det(DW) ≤ 0 (no warning; see
        :func:`rgbnwarp.transport.fold_warning`).

    Conventions: pixel (x, y) = (column, row), y down; normals OpenGL frame.
    """

    shape = _check_buffers(src, "src")
    _check_buffers(dst, "dst", shape, writable=True)
    for n in _BUFFER_NAMES:
        for m in _BUFFER_NAMES:
            if np.may_share_memory(getattr(dst, n), getattr(src, m)):
                raise InputError(f"dst.{n} shares memory with src.{m}; dst is written while src "
                                 "is read: pass copies")
    box = _box(box_origin, image_shape, shape)
    F, J, reg, x0, y0 = _step_inputs(displacement, jacobian, region, origin, box, band)
    outside = np.empty(reg.shape, np.bool_)
    det_min = np.empty(reg.shape[0])
    n_folded = np.empty(reg.shape[0], np.int64)
    bad = np.empty(reg.shape[0], np.uint8)
    with_split = split is not None
    if with_split:
        want = shape + (len(NEUTRAL_SPLIT),)
        if not (isinstance(split, np.ndarray) and split.shape == want and split.dtype == np.float32
                and split.flags.c_contiguous and split.flags.writeable):
            raise InputError(f"split must be a writable C-contiguous float32 array of shape {want} "
                             f"(light.split_residue), got {getattr(split, 'dtype', type(split).__name__)} "
                             f"{np.shape(split)}")
        for n in _BUFFER_NAMES:
            if np.may_share_memory(split, getattr(dst, n)) or np.may_share_memory(split, getattr(src, n)):
                raise InputError(f"split shares memory with src.{n} or dst.{n}: pass its own array")
        w_split = np.empty(reg.shape + (want[2],), np.float32)  # the window's new split
    else:
        split = w_split = np.empty((1, 1, len(NEUTRAL_SPLIT)), np.float32)  # not read
    depth = kernel_args(height, stretch, (x0, y0), reg.shape)
    _parallel.run(K.warp_step_buffers_kernel, src.color, src.result, not prev_is_color, src.albedo,
                src.residue, src.normals, src.known, F, J, x0, y0, reg, 0.5, dst.color,
                dst.result, dst.albedo, dst.residue, dst.normals, dst.known, outside, det_min,
                n_folded, split, w_split, with_split, NEUTRAL_SPLIT, box[2], box[3], box[0],
                box[1], bad, *depth)
    _refuse_bad(bad)
    if with_split:
        if defect_light is not None:
            carry_defect(src, F, reg, w_split, defect_light, prev_is_color=prev_is_color,
                         origin=(x0, y0), box_origin=box[:2], image_shape=(box[2], box[3]),
                         direct_gain=defect_gain)
        _parallel.run(K.paste_split_kernel, w_split, reg, x0 - box[0], y0 - box[1], split)
    return outside, _min_det(det_min), int(n_folded.sum())


def carry_defect(src, displacement, region, split, light, *, prev_is_color=False, origin=(0, 0),
                 box_origin=(0, 0), image_shape=None, direct_gain=None):
    """Carry a relit step's interpolation defect into its transported residue split, in place.

    Where the buffers vary within a pixel (an outline, a crease), the colour read bilinearly
    at W(x) mixes its four pixels' colours, but relighting the split read there renders one
    interpolated normal: the rim pixels of a grown or shrunk part come out as neither side.
    The defect -- the colour read at W(x) less the split read there relit under ``light``
    with the albedo and the normal read there before DW -- is added to the split's additive
    part (``split[..., 9:12]``, :func:`rgbnwarp.light.split_residue`), so that a step that
    keeps the normals gives the colour warp back and one that turns them relights the mix
    (the residue rule of the paper's section 6.2 applied to the read's own footprint).

    Parameters
    ----------
    src : RelitBuffers
        The buffers the step reads (the state before it), over the box.
    displacement : (h, w, 2) float array
        F over the window at ``origin``.
    region : (h, w) bool or uint8 array
        The window's pixels to carry the defect at (nonzero: Λ, or the band beyond L).
    split : (h, w, 12) float32 C-contiguous array
        The split transported over the window (:func:`split_window`, or the one
        :func:`warp_relit_step` makes), written where ``region`` and the read is known (the
        known corners carry at least half the weight, as the transport's).
    light : rgbnwarp.light.Lighting
        The light the split was made under (no visibility or gain taken out).
    prev_is_color : bool
        The colour read is ``src.color`` (the step before was colour only), else ``src.result``.
    origin, box_origin, image_shape : (x, y), (x, y) and (H, W)
        As in :func:`warp_relit_step`.
    direct_gain : (float, float), optional
        The view gain (c, q) taken out of the split (:func:`rgbnwarp.light.unshadow_split`):
        the relight multiplies the direct term by it, as :func:`rgbnwarp.light.relight_split`
        does with ``direct_gain``. Default none.

    Every value is read here, per pixel, from ``src``: a window, a tile or a block of rows
    give the same bits. Reads that land within 1e-6 px of a pixel centre are left alone:
    there the read is one pixel's own values, which its split renders again to float32
    rounding, so an identity warp still gives its input back.

    Conventions: pixel (x, y) = (column, row), y down; normals OpenGL frame.
    """
    shape = _check_buffers(src, "src")
    bx, by, H, W = _box(box_origin, image_shape, shape)[:4]
    F = np.ascontiguousarray(displacement, dtype=np.float64)
    reg = np.ascontiguousarray(np.asarray(region) != 0).view(np.uint8)
    if F.shape != reg.shape + (2,) or np.shape(split) != reg.shape + (len(NEUTRAL_SPLIT),):
        raise InputError(f"displacement {F.shape} and split {np.shape(split)} must cover the "
                         f"region's window {reg.shape}")
    if not (isinstance(split, np.ndarray) and split.dtype == np.float32 and split.flags.c_contiguous
            and split.flags.writeable):
        raise InputError("split must be a writable C-contiguous float32 array (it is written in place)")
    gain_c, gain_q = (1.0, 0.0) if direct_gain is None else (float(direct_gain[0]), float(direct_gain[1]))
    bad = np.empty(reg.shape[0], np.uint8)
    _parallel.run(K.defect_kernel, src.color if prev_is_color else src.result, src.albedo,
                  src.normals, src.known, F, int(origin[0]), int(origin[1]), reg, light.params(),
                  gain_c, gain_q, H, W, bx, by, split, bad)
    _refuse_bad(bad)


def warp_split_step(split, known, displacement, region, *, origin=(0, 0)):
    """Transport the residue split over Λ as the residue is transported (known corners only).

    Parameters
    ----------
    split : (H, W, 12) float32 array
        :func:`rgbnwarp.light.split_residue` before the step (read only).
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

    region = np.asarray(region, dtype=bool)
    rows, cols = window_slices(region.shape, origin, split.shape)
    warped = split_window(split, known, displacement, region, origin=origin)
    split[rows, cols][region] = warped[region]
    return split


def split_window(split, known, displacement, region, *, origin=(0, 0), box_origin=(0, 0),
                 image_shape=None):
    """The residue split transported over a window's Λ, as :func:`warp_split_step` writes it.

    Parameters
    ----------
    split : (Hb, Wb, 12) float32 array
        The split before the step over a box of the picture at ``box_origin`` (the whole
        picture by default; ``image_shape`` then is its shape), read only.
    known : (Hb, Wb) bool or float array
        Where it is known, over the same box.
    displacement : (h, w, 2) float array
        F over the window at ``origin`` = (x0, y0) (W(x) = x + F(x)).
    region : (h, w) bool array
        Λ inside the window.

    Returns
    -------
    (h, w, 12) float32: the split at W(x) from the known corners
    (:func:`rgbnwarp.transport.warp_masked`), neutral where nothing known is read.

    Conventions: pixel (x, y) = (column, row), y down; ``box_origin`` and ``origin`` in the
    picture's pixels.
    """
    inverse = identity_map(region.shape, origin)
    inverse += np.asarray(displacement, np.float64)
    warped, ok = warp_masked(split, known, inverse, region=region, box_origin=box_origin,
                             image_shape=image_shape)
    warped[~ok] = NEUTRAL_SPLIT
    return warped


def start(shaded, albedo, normals, mask, lighting, *, split=None):
    """The state before the first relit step (what it reads) and the outputs it writes into.

    The residue R = I − shade(ρ, n) where albedo and normals are known, exactly 0
    elsewhere (:func:`rgbnwarp.light.residue`'s float32 arithmetic), and copies of every
    buffer, in one compiled pass (:func:`rgbnwarp.light.relit_start`).

    Parameters
    ----------
    shaded, albedo, normals : (H, W, 3) float32 C-contiguous arrays
    mask : (H, W) bool C-contiguous array
        Where albedo and normals are known.
    lighting : rgbnwarp.light.Lighting
    split : (H, W, 12) float32 C-contiguous array, optional
        Receives the residue split (:func:`rgbnwarp.light.split_residue`) in the same pass.

    Returns
    -------
    (src, out) : two RelitBuffers
        ``src`` holds the inputs themselves (colour and result both ``shaded``)
        and the residue; ``out`` holds copies of all of them.
    """
    residue0, copies = relit_start(shaded, albedo, normals, mask, lighting, split=split)
    return RelitBuffers(shaded, shaded, albedo, residue0, normals, mask), RelitBuffers(*copies)
