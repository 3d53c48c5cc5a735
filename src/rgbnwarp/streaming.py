"""Big pictures: one warp step streamed tile by tile, and the memory a warp will need.

Call chain (from :func:`rgbnwarp.pipeline.warp` with ``tile=``)::

    step_tiled(field, window, step, origin, tile, Λ, ...)
      for each tile of Λ's window holding a pixel of Λ:
        field.tiling.iter_tiles            F, DF of the padded, aligned tile (the same bits)
        transport.warp_relit_step          colours, result, albedo, residue, normals, known
          (or transport.warp_step_colors)  ... at the tile's origin, in place
        transport.split_window             the residue split of the tile, SPLIT_ROWS rows at
                                           a time; first step: made from the inputs over
                                           each block's read box only
        (one step: light.relight_split     each block relit at once; no split kept)
      (else) write the split back, then light.relight_split tile by tile

    first_step_split(...)                  that split again, when a caller reads it

    estimate_peak(shape, windows, ...)     bytes a warp will hold at its peak (the guard)
    check_memory(...)                      refuse, in one line, what will not fit

The tiles are the field's own (:mod:`rgbnwarp.field.tiling`: edges on the lattice, halos
wider than the refinement rule's reach), so every pixel gets the F and DF of the untiled
window to the bit, and every later operation is per pixel: a tiled warp gives the untiled
pictures bit for bit. Only one tile's F and DF (48 B/px of the tile) exist at a time, where
the untiled step holds them for the whole window; tiles without a pixel of Λ are not
evaluated at all. A one-step warp does not hold the residue split (48 B/px) over its box
either: the first step reads the original's, made from the inputs block by block, and each
block is relit as soon as it is transported (relighting is per pixel: the same bits).

The state a warp carries is the pipeline's, over the box it changes; a tile that reads
beyond that box grows it (``state.ensure``) before it is transported.

Public: :func:`step_tiled`, :func:`first_step_split`, :func:`estimate_peak`, :func:`check_memory`,
:func:`available_memory`, :class:`MemoryLimitError`.

Conventions: pixel (x, y) = (column, row), y down; a window's ``origin`` (x0, y0) is its
top-left pixel; F's Jacobian DF is of F (DW = I + DF).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

__all__ = ["step_tiled", "first_step_split", "estimate_peak", "check_memory", "available_memory",
           "MemoryLimitError", "SUGGESTED_TILE"]

SUGGESTED_TILE = 1024
"""Tile side the memory guard suggests (pixels)."""


class MemoryLimitError(InputError):
    """The warp would need more memory than is available (raised before any work)."""


def step_tiled(fld, window, gstep, origin, tile, region, *, relit, state, prev_is_color=True,
               lighting=None, tol=None, height=None, layer=None):
    """One warp step of :func:`rgbnwarp.pipeline.warp`, field and transport tile by tile.

    Parameters
    ----------
    fld : rgbnwarp.field.HBRBFField
    window : (h, w)
        Size of Λ's window; ``origin`` = (x0, y0) its top-left pixel.
    gstep : int
        Field lattice step (``on_grid``'s ``step``).
    tile : int
        Tile side in pixels.
    region : (h, w) bool array
        Λ inside the window.
    relit : bool
        Relit step (``prev_is_color``, ``lighting``) or colour only.
    state : the pipeline's warp state
        The buffers over a box of the picture (``src``, ``buf``, ``split`` or
        ``src_color``, ``color``; ``box``), grown by ``state.ensure(box)`` when a tile reads
        beyond it (:func:`rgbnwarp.transport.read_box`). The split is transported in place
        (the tiles read it as it was before the step: the new values are written once every
        tile has read). A first step over a state whose ``split`` is None (a one-step warp)
        relights each block of rows as soon as it is transported and keeps no split
        (:func:`first_step_split` makes it again).
    tol : float, optional
        The field's refinement tolerance (``on_grid``'s ``tol``; default the field's).
    height : rgbnwarp.transport.SourceHeight, optional
        The scale depth model's relief (relit steps), with its stretch (``height.stretch``,
        read per tile: the untiled bits): the normals follow it
        (:func:`rgbnwarp.transport.warp_relit_step`).
    layer : rgbnwarp.compose.OutlineLayer, optional
        The soft band beyond L (in the same window): each tile's part is transported first
        (:func:`band_layer`), while the state is still the one before the step.

    Returns
    -------
    outside : (h, w) bool array
        Λ's pixels whose W(x) read beyond the picture.
    min_det : float
    n_folded : int
    max_error_px, max_jacobian_error : float
        The largest over the evaluated tiles' own error samples.
    """
    from . import light as SH
    from . import transport as D
    from .field import tiling

    h, w = int(window[0]), int(window[1])
    x0, y0 = int(origin[0]), int(origin[1])
    region = np.asarray(region, dtype=bool)
    shape = state.shape
    band = layer.band if layer is not None else None
    # tiles that hold no pixel of Λ (or of the band) are skipped (one look at each tile's Λ:
    # one pass over the window in all, and no window-sized table of counts)
    def empty(r0, r1, c0, c1):
        return not (region[r0:r1, c0:c1].any() or band is not None and band[r0:r1, c0:c1].any())

    outside = np.zeros((h, w), bool)
    min_det, n_folded, err_f, err_j = math.inf, 0, 0.0, 0.0
    with_depth = relit and height is not None
    evaluated = []
    pending = []  # (picture rows, columns, split values) of each tile, written after all read
    # (a later step: the split it reads is the one it writes)
    known_f = None
    local_split = relit and state.split is None  # each block relit as it goes (one step)
    kw = {} if tol is None else {"tol": tol}
    for (r0, r1, c0, c1), grid in tiling.iter_tiles(fld, (h, w), gstep, origin=(x0, y0),
                                                    tile=tile, skip=empty,
                                                    **kw):
        F, J = grid
        reg = np.ascontiguousarray(region[r0:r1, c0:c1])
        t_origin = (x0 + c0, y0 + r0)
        reads, blocks = D.read_box(F, reg, origin=t_origin, image_shape=shape,
                                   block_rows=SPLIT_ROWS)
        t_band = None if band is None else band[r0:r1, c0:c1]
        if t_band is not None and t_band.any():
            reads = _union(reads, D.read_box(F, np.ascontiguousarray(t_band), origin=t_origin,
                                             image_shape=shape))
        else:
            t_band = None
        if reads is not None and state.ensure(reads):
            known_f = None  # the box grew: the arrays are new
        box_kw = {"box_origin": state.origin, "image_shape": shape}
        if t_band is not None:
            band_layer(state, layer, F, J, t_origin, relit=relit, prev_is_color=prev_is_color,
                       lighting=lighting, window=(r0, c0),
                       height=height if with_depth else None)
        if relit:
            out_t, md, nf = D.warp_relit_step(state.src, state.buf, F, J, reg, origin=t_origin,
                                              prev_is_color=prev_is_color,
                                              height=height if with_depth else None, **box_kw)
            # the split as warp_split_step transports it (known corners, neutral elsewhere)
            if state.step == 0:
                # the first step reads the original's split: made from the inputs over each
                # block's read box (per pixel, the same bits), so the new values go straight
                # into the state -- no copy of the split is read while it is written -- or,
                # when the state holds no split (a one-step warp), relight the block at once
                # and keep nothing: the split never exists beyond a block of rows
                for ys, xs, breg, warped in _first_split_blocks(state, F, reg, t_origin, blocks):
                    if state.split is not None:
                        state.split[ys, xs][breg] = warped[breg]
                    else:
                        _relight_block(state.buf, warped, breg, ys, xs, lighting)
                    del warped
            else:
                rr, cc = np.nonzero(reg)
                if known_f is None:
                    known_f = state.src.known.astype(np.float32)  # once per box, not per tile
                warped = D.split_window(state.split, known_f, F, reg, origin=t_origin, **box_kw)
                pending.append((rr + t_origin[1], cc + t_origin[0], warped[rr, cc]))
                del warped
        else:
            out_t, md, nf = D.warp_step_colors(state.src_color, state.color, F, J, reg,
                                               origin=t_origin, **box_kw)
        if getattr(state, "ta", None) is not None:  # the picture's alpha (pipeline._WarpState)
            D.warp_step_colors(state.ta_src, state.ta, F, J, reg, origin=t_origin, **box_kw)
        outside[r0:r1, c0:c1] = out_t
        min_det, n_folded = min(min_det, md), n_folded + nf
        err_f, err_j = max(err_f, grid.max_error_px), max(err_j, grid.max_jacobian_error)
        evaluated.append((r0, r1, c0, c1))
        del F, J, grid
    if relit and not local_split:
        bx, by = state.origin
        split = state.split
        bw = split.shape[1]
        flat = split.reshape(-1, split.shape[2])
        for rows, cols, values in pending:
            flat[(rows - by) * bw + (cols - bx)] = values
        pending.clear()
        buf = state.buf
        for r0, r1, c0, c1 in evaluated:
            SH.relight_split(buf.albedo, buf.normals, split, lighting, known=buf.known,
                             out=buf.result, region=region[r0:r1, c0:c1],
                             origin=(x0 + c0 - bx, y0 + r0 - by))
    return outside, min_det, n_folded, err_f, err_j


#: Rows of a tile whose residue split is made, transported and (one step) relit at a time.
SPLIT_ROWS = 128


def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


_BAND_BUFFERS = ("color", "result", "albedo", "residue", "normals", "known")


def _rows_of(a):
    """A C-contiguous box array as (pixels, channels) (or (pixels,)): a view."""
    return a.reshape((-1,) + a.shape[2:])


def _put_rows(a, flat, values):
    """``a``'s pixels ``flat`` (a C-contiguous box array's flat indices) set to ``values``
    ((n, channels) or (n,)): each pixel's channels moved as one item (several times faster
    than a fancy assignment of rows)."""
    item = np.dtype((np.void, a.dtype.itemsize * (a.shape[2] if a.ndim == 3 else 1)))
    dst = a.reshape(a.shape[0] * a.shape[1], -1).view(item).reshape(-1)
    src = np.ascontiguousarray(values, dtype=a.dtype).reshape(len(flat), -1).view(item).reshape(-1)
    np.put(dst, flat, src)


def band_hold(state, layer, relit, at=None, split=True):
    """The state's values at the band's pixels (``at``: some of them, indices), before a
    transport writes them there: what :func:`band_take` puts back (the residue split's too
    with ``split``, when the transport writes it).

    Returns ``(at, flat, kept)``: the band pixels' indices, their flat indices in the state's
    box and the buffers' (and the residue split's) values there (takes of C-ordered rows,
    not fancy 2-D indexing: a tenth of its cost)."""
    flat = layer.flat(state.origin, state.box[2] - state.box[0])
    if at is not None:
        flat = flat[at]
    if not relit:
        return at, flat, {"color": _rows_of(state.color).take(flat, axis=0)}
    kept = {n: _rows_of(getattr(state.buf, n)).take(flat, axis=0) for n in _BAND_BUFFERS}
    if split and state.split is not None:
        kept["split"] = _rows_of(state.split).take(flat, axis=0)
    return at, flat, kept


def band_take(state, layer, held, relit, split=None):
    """After the transport (and the relighting) of the band: its values into ``layer``
    (``color``, ``result``; global mode also its ``buffers``, the transported residue split
    from the state's or ``split``, (n, 12)), and the state's values held by
    :func:`band_hold` put back, so that what lies under the layer stays the picture before
    the step."""
    at, flat, kept = held
    sel = slice(None) if at is None else at
    if not relit:
        layer.color[sel] = _rows_of(state.color).take(flat, axis=0)
        _put_rows(state.color, flat, kept["color"])
        return
    buf = state.buf
    layer.color[sel] = _rows_of(buf.color).take(flat, axis=0)
    layer.result[sel] = _rows_of(buf.result).take(flat, axis=0)
    # the layer's buffers too: where the band lies over object they are blended (compose.object_band)
    from .compose.object_band import BUFFERS, record_layer_buffers

    record_layer_buffers(layer, sel, {n: _rows_of(getattr(buf, n)).take(flat, axis=0) for n in BUFFERS})
    if layer.buffers is not None:
        # (global mode: what relights the layer under the new light at the end)
        b = layer.buffers
        for n, width in (("albedo", 3), ("normals", 3), ("known", 0), ("split", 12)):
            if n not in b:
                b[n] = np.zeros((len(layer), width) if width else len(layer),
                                bool if n == "known" else np.float32)
        for n in ("albedo", "normals", "known"):
            b[n][sel] = _rows_of(getattr(buf, n)).take(flat, axis=0)
        if split is not None:
            b["split"][sel] = split
        elif state.split is not None:
            b["split"][sel] = _rows_of(state.split).take(flat, axis=0)
    for n, v in kept.items():
        _put_rows(state.split if n == "split" else getattr(buf, n), flat, v)


def band_layer(state, layer, F, J, origin, *, relit, prev_is_color, lighting, window=(0, 0),
               height=None):
    """The warped values of the soft band beyond L (:class:`rgbnwarp.compose.OutlineLayer`)
    over one tile of :func:`step_tiled`, the state left as it was.

    The band's pixels are transported and relit exactly as Λ's would be (the same kernels,
    per pixel: the same bits tiled or not) into the state, their values are taken into
    ``layer.color`` (and ``layer.result``), and the state's buffers there are put back
    (:func:`band_hold`, :func:`band_take`): what lies under the layer stays the picture
    before the step (or becomes Γ's fill), and the layer is blended over it afterwards
    (:meth:`OutlineLayer.blend`). (An untiled step transports the band in Λ's own pass:
    ``band=`` of :func:`rgbnwarp.transport.warp_relit_step`.)

    Parameters
    ----------
    state : the pipeline's warp state, holding the box the band reads (``state.ensure``).
    layer : OutlineLayer
    F, J : (h, w, 2) and (h, w, 2, 2) float arrays
        The field and its Jacobian over the tile at ``origin``.
    window : (r0, c0)
        The tile's offset in the layer's (field window's) frame.
    height : optional
        The scale depth model, as Λ's transport has it
        (:func:`rgbnwarp.transport.warp_relit_step`): the
        step's relief.

    The residue split the band reads is the original's made from the inputs (the first
    step; earlier tiles have written theirs) or the state's (later steps: written once every
    tile has read). Must run before the tile's own transport of Λ: both read the state
    before the step.
    """
    from . import transport as D

    r0, c0 = window
    h, w = F.shape[:2]
    band = np.ascontiguousarray(layer.band[r0:r0 + h, c0:c0 + w])
    rr, cc = np.nonzero(band)
    if not rr.size:
        return
    k = layer.positions(rr + origin[1], cc + origin[0])
    bx, by = state.origin
    box_kw = {"box_origin": (bx, by), "image_shape": state.shape}
    if getattr(state, "ta", None) is not None:  # the picture's alpha, carried by the layer too
        ys, xs = rr + origin[1] - by, cc + origin[0] - bx
        kept = state.ta[ys, xs]
        D.warp_step_colors(state.ta_src, state.ta, F, J, band, origin=origin, **box_kw)
        layer.opacity[k] = state.ta[ys, xs]
        state.ta[ys, xs] = kept
    if not relit:
        held = band_hold(state, layer, False, at=k)
        D.warp_step_colors(state.src_color, state.color, F, J, band, origin=origin, **box_kw)
        band_take(state, layer, held, False)
        return
    buf = state.buf
    # (the tiles' split is written once every tile has read: the band's is not written)
    held = band_hold(state, layer, True, at=k, split=False)
    D.warp_relit_step(state.src, buf, F, J, band, origin=origin, prev_is_color=prev_is_color,
                      height=height, **box_kw)
    split = None if layer.buffers is None else np.empty((rr.size, 12), np.float32)
    if state.step == 0:
        _, blocks = D.read_box(F, band, origin=origin, image_shape=state.shape,
                               block_rows=SPLIT_ROWS)
        for bys, bxs, breg, warped in _first_split_blocks(state, F, band, origin, blocks):
            _relight_block(buf, warped, breg, bys, bxs, lighting)
            if split is not None:
                b0 = bys.start - (origin[1] - by)
                sel = (rr >= b0) & (rr < b0 + breg.shape[0])
                split[sel] = warped[rr[sel] - b0, cc[sel]]
    else:
        warped = D.split_window(state.split, state.src.known.astype(np.float32), F, band,
                                origin=origin, **box_kw)
        wys = slice(origin[1] - by, origin[1] - by + h)
        wxs = slice(origin[0] - bx, origin[0] - bx + w)
        _relight_block(buf, warped, band, wys, wxs, lighting)
        if split is not None:
            split[:] = warped[rr, cc]
    band_take(state, layer, held, True, split=split)


def _first_split_blocks(state, F, reg, t_origin, blocks):
    """The first step's residue split over a tile's Λ, ``SPLIT_ROWS`` rows at a time
    (``blocks``: what each block reads, :func:`rgbnwarp.transport.read_box`).

    Yields ``(ys, xs, region, warped)``: the block's rows and columns in the state's box,
    Λ in it and the split transported there (:func:`rgbnwarp.transport.split_window` of the original's
    split, made from the inputs over the block's read box only; neutral where nothing
    known is read) -- per pixel the bits of the split transported over the whole window.
    """
    from . import transport as D

    bx, by = state.origin
    for b0, reads in zip(range(0, reg.shape[0], SPLIT_ROWS), blocks):
        if reads is None:  # no pixel of Λ in these rows
            continue
        b1 = min(b0 + SPLIT_ROWS, reg.shape[0])
        breg = reg[b0:b1]
        b_origin = (t_origin[0], t_origin[1] + b0)
        src_split, src_known = state.original_split(reads)
        warped = D.split_window(src_split, src_known, F[b0:b1], breg, origin=b_origin,
                                box_origin=reads[:2], image_shape=state.shape)
        del src_split, src_known
        ys = slice(b_origin[1] - by, b_origin[1] - by + breg.shape[0])
        xs = slice(b_origin[0] - bx, b_origin[0] - bx + breg.shape[1])
        yield ys, xs, breg, warped


def _relight_block(buf, split, region, ys, xs, lighting):
    """Relight the box's rows ``ys``, columns ``xs`` where ``region`` (Λ) and known, from
    the block's own split (:func:`rgbnwarp.light.relight_split`, per pixel: the bits of
    relighting the whole window once every tile is transported)."""
    from . import light as SH

    out = np.ascontiguousarray(buf.result[ys, xs])  # the block's result (a copy unless whole rows)
    SH.relight_split(buf.albedo[ys, xs], buf.normals[ys, xs], split, lighting,
                     known=buf.known[ys, xs], out=out, region=region)
    if not np.shares_memory(out, buf.result):
        buf.result[ys, xs] = out


def first_step_split(fld, window, gstep, origin, tile, region, *, state, tol=None, hessian=False):
    """The residue split after a first step streamed by :func:`step_tiled` over a state
    that holds none: the original's over ``state.box``, Λ's pixels transported.

    The field is evaluated again tile by tile (the same bits: ``hessian`` as the step had it,
    since the second derivatives' tolerance refines cells too), so the split of a one-step
    tiled warp costs its memory and time only when it is asked for
    (``WarpResult.residue_split``).

    Returns
    -------
    (bh, bw, 12) float32 array over ``state.box``.
    """
    from . import transport as D
    from .field import tiling

    h, w = int(window[0]), int(window[1])
    x0, y0 = int(origin[0]), int(origin[1])
    region = np.asarray(region, dtype=bool)
    split, _ = state.original_split(state.box)
    kw = {} if tol is None else {"tol": tol}
    for (r0, r1, c0, c1), grid in tiling.iter_tiles(
            fld, (h, w), gstep, origin=(x0, y0), tile=tile, hessian=hessian,
            skip=lambda r0, r1, c0, c1: not region[r0:r1, c0:c1].any(), **kw):  # as step_tiled
        reg = np.ascontiguousarray(region[r0:r1, c0:c1])
        t_origin = (x0 + c0, y0 + r0)
        _, blocks = D.read_box(grid.displacement, reg, origin=t_origin, image_shape=state.shape,
                               block_rows=SPLIT_ROWS)
        for ys, xs, breg, warped in _first_split_blocks(state, grid.displacement, reg, t_origin,
                                                        blocks):
            split[ys, xs][breg] = warped[breg]
        del grid
    return split


# -- the memory guard -----------------------------------------------------------------------

# Bytes a warp allocates beyond its inputs (measured with tracemalloc on the demo scene
# scaled up; see tests/test_streaming.py). Per picture pixel: only the constraints'
# full-size masks (Λ, Γ and their rasterising); the rest is per pixel of the box the warp
# changes (pipeline._WarpState: Λ's windows, what they read, the fill's and seam's
# margins): the inputs cropped to it (37), the state (colour, result, albedo, residue,
# normals float32 RGB + known: 61), the residue the first step reads (12), the residue
# split (12 float32), alpha, Γ and the coverage (compose.outline); per picture pixel the
# constraints' masks and Γ with the old near field (compose.outline: 2 more).
_PICTURE = 6
_BOX_RELIT = 37 + 5 * 12 + 1 + 12 + 48 + 4 + 1 + 4
_BOX_COLOUR = 12 + 12 + 4 + 1 + 4
# a later step reads a snapshot of the state before it
_SNAPSHOT_RELIT = 5 * 12 + 1
_SNAPSHOT_COLOUR = 12
# per window pixel of an untiled step: F (16) + DF (32) and on_grid's upsampling and
# refinement temporaries, the transport's outside/det rows, and in relit mode the split's
# window-sized warp (map 16 + split 48 + weights 8 + mask)
_WINDOW_FIELD = 48 + 40
_WINDOW_RELIT = 16 + 48 + 8 + 4
# per pixel of Λ in a tiled relit step: the split values kept until every tile has read
_REGION_TILED = 48 + 16
# the scale depth model (transport.depth): per window (or tile) pixel the field's Hessian and
# its lattice (48 + 8), per pixel of the relief's box (about the window) the normals read,
# the height, the relief and the integration's work (measured: +61 B per window pixel at
# 0.5 Mpx untiled, +50 tiled; tracemalloc, tests/test_depth.py)
_WINDOW_HESSIAN = 48 + 8
_HEIGHT_BOX = 64
# the residue split over the box (not held by a one-step tiled warp: step_tiled)
_SPLIT = 48
_BASE = 64 << 20  # interpreter, kernels, small arrays
#: Bytes per picture pixel that loading the buffers holds (:func:`rgbnwarp.buffers.load_rgbn`:
#: float32 RGB shaded, albedo, normals; the saturated mask and the mask; one file's 16-bit
#: codes while it is decoded), relit or colour only, and that writing the outputs holds
#: (:func:`rgbnwarp.pipeline.save_result`: two files' 16-bit RGB codes at once).
LOAD_BYTES_PER_PIXEL = {"relit": 3 * 12 + 2 + 6, "colour": 12 + 1 + 6}
SAVE_BYTES_PER_PIXEL = 12
#: Pixels the estimate pads each window by for what a step reads and fills around it.
BOX_MARGIN = 32


def estimate_peak(shape, windows, *, relit, tile=None, inputs=0, box=None, keep_split=None,
                  depth="scale"):
    """Bytes a warp will hold at its peak, beyond what is already allocated.

    Parameters
    ----------
    shape : (H, W)
        The picture.
    windows : list of (h, w)
        Each step's window (an upper bound on Λ's bounding box; the ROI's is fine).
    relit : bool
        Relit (or global) mode rather than colour only.
    tile : int, optional
        Tile side of a streamed step (``warp(tile=...)``).
    inputs : int
        Bytes of input copies the warp itself makes (0 when the buffers are float32
        already).
    box : (h, w), optional
        The box of the picture the warp changes (every window with what it reads and fills
        around it); default: the whole picture (global relighting; or unknown).
    keep_split : bool, optional
        The state holds the residue split over the box; default: unless a single step is
        tiled (it relights block by block; a new light reads the split: pass True).
    depth : {"scale", "keep"}
        The depth model (``scale``, the warp's default, also holds the field's Hessian and a
        step's relief).

    Returns
    -------
    dict
        ``{"total", "picture", "field"}`` in bytes: the part held for the whole warp (the
        picture's masks, the box's buffers) and the largest step's window (or tile) part.
    """
    h, w = int(shape[0]), int(shape[1])
    n = h * w
    nb = n if box is None else min(int(box[0]) * int(box[1]), n)
    if keep_split is None:
        keep_split = tile is None or len(windows) != 1
    picture = n * _PICTURE + nb * (_BOX_RELIT if relit else _BOX_COLOUR) + inputs
    if relit and not keep_split:
        picture -= nb * _SPLIT
    if len(windows) > 1:
        picture += nb * (_SNAPSHOT_RELIT if relit else _SNAPSHOT_COLOUR)
    step_peak = 0
    scale = relit and depth == "scale"
    field = _WINDOW_FIELD + (_WINDOW_HESSIAN if scale else 0)
    for wh, ww in windows:
        npx = int(wh) * int(ww)
        if tile is None:
            part = npx * (field + (_WINDOW_RELIT if relit else 0))
        else:
            t = int(tile) + 2 * 48  # padded by the refinement halo
            part = min(npx, t * t) * (field + (_WINDOW_RELIT if relit else 0)) * 2
            part += npx * 2  # the window's Λ and outside
            if relit and keep_split:
                part += npx * _REGION_TILED
        if scale:
            part += npx * _HEIGHT_BOX
        step_peak = max(step_peak, part)
    return {"total": _BASE + picture + step_peak, "picture": picture, "field": step_peak}


def available_memory():
    """Bytes this process may still allocate: the smaller of the system's available memory
    (``MemAvailable``) and what an address-space or data limit (``ulimit -v``) leaves."""
    free = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    free = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    try:
        import resource

        for which in (resource.RLIMIT_AS, resource.RLIMIT_DATA):
            soft, _ = resource.getrlimit(which)
            if soft != resource.RLIM_INFINITY:
                used = _vm_size()
                if used is not None:
                    left = max(soft - used, 0)
                    free = left if free is None else min(free, left)
    except (ImportError, OSError, ValueError):
        pass
    return free


def _vm_size():
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _gb(nbytes):
    return f"{nbytes / 1e9:.2f} GB" if nbytes < 10e9 else f"{nbytes / 1e9:.0f} GB"


def check_memory(shape, windows, *, relit, tile=None, memory_limit=None, inputs=0, box=None,
                 keep_split=None, depth="scale"):
    """Refuse a warp that will not fit, before any work, with what fits and how to tile.

    Parameters
    ----------
    shape, windows, relit, tile, inputs, box, keep_split, depth :
        As in :func:`estimate_peak`.
    memory_limit : int, float, str or None
        Bytes the warp may use (``"8G"``, ``"500M"`` and plain numbers of bytes are
        accepted); None: :func:`available_memory`; 0 or ``"off"``: no check.

    Returns
    -------
    dict
        :func:`estimate_peak`'s estimate, with ``"limit"`` (bytes, or None).

    Raises
    ------
    MemoryLimitError
        One line: the estimate, the limit, and ``tile=`` (with the estimate it gives) or a
        smaller ROI / picture.
    InputError
        ``memory_limit`` is not a size.
    """
    limit = parse_size(memory_limit) if memory_limit is not None else available_memory()
    est = estimate_peak(shape, windows, relit=relit, tile=tile, inputs=inputs, box=box,
                        keep_split=keep_split, depth=depth)
    est["limit"] = limit
    if not limit or est["total"] <= limit:
        return est
    h, w = int(shape[0]), int(shape[1])
    what = (f"a {w}x{h} warp needs about {_gb(est['total'])} ({_gb(est['picture'])} for the "
            f"picture's buffers, {_gb(est['field'])} for the field and transport of the largest "
            f"window{'' if tile is None else f' in tiles of {tile} px'}) but "
            f"{_gb(limit)} are available (memory_limit)")
    tiled = estimate_peak(shape, windows, relit=relit, tile=SUGGESTED_TILE, inputs=inputs, box=box,
                          keep_split=keep_split, depth=depth)
    if (tile is None or tile > SUGGESTED_TILE) and tiled["total"] <= limit:
        fix = (f"pass tile={SUGGESTED_TILE} (about {_gb(tiled['total'])}, the same pictures), "
               "or draw a smaller ROI")
    elif est["picture"] + _BASE <= limit:
        fix = "draw a smaller ROI (its window sets the rest), or a smaller tile"
    else:
        need = est["picture"] + _BASE + tiled["field"]
        fix = (f"the picture alone needs {_gb(est['picture'])}: free memory or raise "
               f"memory_limit to at least {_gb(need)}, or warp a smaller picture "
               f"(colour only needs less: relight=False)")
    raise MemoryLimitError(f"{what}; {fix}")


_UNITS = {"": 1, "b": 1, "k": 1 << 10, "kb": 1 << 10, "m": 1 << 20, "mb": 1 << 20,
          "g": 1 << 30, "gb": 1 << 30, "t": 1 << 40, "tb": 1 << 40}


def parse_size(value):
    """Bytes of a memory size: a number of bytes, or text such as ``"8G"``, ``"750M"``;
    0, ``"0"`` or ``"off"`` give 0 (no limit)."""
    if isinstance(value, bool):
        raise InputError(f"memory_limit must be a size such as '8G' or a number of bytes, got {value!r}")
    if isinstance(value, (int, float, np.integer, np.floating)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(f"memory_limit must be a size such as '8G' or a number of bytes, "
                             f"got {value!r}")
        return int(value)
    text = str(value).strip().lower()
    if text in ("off", "none", "0"):
        return 0
    num = text.rstrip("kmgtb")
    unit = text[len(num):]
    try:
        size = float(num)
    except ValueError:
        size = -1.0
    if unit not in _UNITS or not (math.isfinite(size) and size >= 0) or not num:
        raise InputError(f"memory_limit must be a size such as '8G', '750M' or a number of bytes "
                         f"('off': no check), got {value!r}")
    return int(size * _UNITS[unit])
