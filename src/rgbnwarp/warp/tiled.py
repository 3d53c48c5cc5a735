"""Big pictures: one warp step streamed tile by tile, the soft band beyond the outline, the
first step's split of the photo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ..light import relight_split
from ..transport import carry_defect, read_box, split_window, warp_relit_step, warp_step_colors


__all__ = ['step_tiled', 'first_step_split', 'SplitRecipe']


def step_tiled(ctx):
    """One warp step of :func:`rgbnwarp.warp.warp`, field and transport tile by tile: the
    tiled strategy of the step runner (:class:`rgbnwarp.warp.step.StepContext`).

    Parameters
    ----------
    ctx : rgbnwarp.warp.step.StepContext
        The step: its geometry (``ctx.geo``: the field, Λ's window of size ``win`` at
        ``ctx.origin``, the lattice step ``gstep``, Λ in the window ``region``, the soft
        band beyond L ``layer``), the options (tile side ``opt.tile``, the field's refinement
        tolerance ``opt.field_tol``), relit or colour only (``relit``, ``prev_is_color``,
        ``lighting``), the scale depth model's relief (``height``: the normals follow it,
        its stretch read per tile: the untiled bits) and the state.

        The state holds the buffers over a box of the picture (``src``, ``buf``, ``split`` or
        ``src_color``, ``color``; ``box``), grown by ``state.ensure(box)`` when a tile reads
        beyond it (:func:`rgbnwarp.transport.read_box`). The split is transported in place
        (the tiles read it as it was before the step: the new values are written once every
        tile has read). A first step over a state whose ``split`` is None (a one-step warp)
        relights each block of rows as soon as it is transported and keeps no split
        (:func:`first_step_split` makes it again). Each tile's part of the band is
        transported first (:func:`band_layer`), while the state is still the one before the step.

    Returns
    -------
    outside : (h, w) bool array
        Λ's pixels whose W(x) read beyond the picture.
    min_det : float
    n_folded : int
    max_error_px, max_jacobian_error : float
        The largest over the evaluated tiles' own error samples.
    """
    from ..field import tiling

    tiles = _TiledPass(ctx)
    tol = ctx.opt.field_tol
    kw = {} if tol is None else {"tol": tol}
    for (r0, r1, c0, c1), grid in tiling.iter_tiles(ctx.geo.fld, (tiles.h, tiles.w), ctx.geo.gstep,
                                                    origin=(tiles.x0, tiles.y0), tile=ctx.opt.tile,
                                                    skip=tiles.empty, **kw):
        tiles.transport(r0, r1, c0, c1, grid)
        del grid
    if ctx.relit and not tiles.local_split:
        tiles.write_split_and_relight()
    return tiles.outside, tiles.min_det, tiles.n_folded, tiles.err_f, tiles.err_j


class _TiledPass:
    """One tiled step's pass over its tiles, and what it gathers from them: the outside
    mask, the folds, the field's errors, the tiles evaluated and (a later relit step) the
    split values, written once every tile has read."""

    def __init__(self, ctx):
        geo = ctx.geo
        self.ctx = ctx
        self.state, self.layer, self.relit = ctx.state, geo.layer, ctx.relit
        self.prev_is_color, self.lighting, self.gain = ctx.prev_is_color, ctx.lighting, ctx.split_gain
        self.height = ctx.height if ctx.relit else None
        self.h, self.w = int(geo.win[0]), int(geo.win[1])
        self.x0, self.y0 = int(ctx.origin[0]), int(ctx.origin[1])
        self.region = np.asarray(geo.region, dtype=bool)
        self.band = self.layer.band if self.layer is not None else None
        self.outside = np.zeros((self.h, self.w), bool)
        self.min_det, self.n_folded, self.err_f, self.err_j = math.inf, 0, 0.0, 0.0
        self.evaluated = []
        self.pending = []  # (picture rows, columns, split values) of each tile, written after all read
        # (a later step: the split it reads is the one it writes)
        self.local_split = self.relit and self.state.split is None  # each block relit as it goes (one step)

    def empty(self, r0, r1, c0, c1):
        """Whether a tile holds no pixel of Λ (or of the band): skipped (one look at each tile's
        Λ: one pass over the window in all, and no window-sized table of counts)."""
        band = self.band
        return not (self.region[r0:r1, c0:c1].any() or band is not None and band[r0:r1, c0:c1].any())

    def transport(self, r0, r1, c0, c1, grid):
        """One tile: the state grown to what it reads, its band, then Λ's transport (and split)."""
        state = self.state
        shape = state.shape
        F, J = grid
        reg = np.ascontiguousarray(self.region[r0:r1, c0:c1])
        t_origin = (self.x0 + c0, self.y0 + r0)
        reads, blocks = read_box(F, reg, origin=t_origin, image_shape=shape,
                                   block_rows=SPLIT_ROWS)
        t_band = None if self.band is None else self.band[r0:r1, c0:c1]
        if t_band is not None and t_band.any():
            reads = _union(reads, read_box(F, np.ascontiguousarray(t_band), origin=t_origin,
                                             image_shape=shape))
        else:
            t_band = None
        if reads is not None:
            state.ensure(reads)
        box_kw = {"box_origin": state.origin, "image_shape": shape}
        if t_band is not None:
            band_layer(self.ctx, F, J, t_origin, window=(r0, c0))
        if self.relit:
            out_t, md, nf = warp_relit_step(state.src, state.buf, F, J, reg, origin=t_origin,
                                              prev_is_color=self.prev_is_color,
                                              height=self.height, **box_kw)
            self._split(F, reg, t_origin, blocks, box_kw)
        else:
            out_t, md, nf = warp_step_colors(state.src_color, state.color, F, J, reg,
                                               origin=t_origin, **box_kw)
        if getattr(state, "ta", None) is not None:  # the picture's alpha (warp.state._WarpState)
            warp_step_colors(state.ta_src, state.ta, F, J, reg, origin=t_origin, **box_kw)
        self.outside[r0:r1, c0:c1] = out_t
        self.min_det, self.n_folded = min(self.min_det, md), self.n_folded + nf
        self.err_f = max(self.err_f, grid.max_error_px)
        self.err_j = max(self.err_j, grid.max_jacobian_error)
        self.evaluated.append((r0, r1, c0, c1))

    def _split(self, F, reg, t_origin, blocks, box_kw):
        """The tile's residue split as warp_split_step transports it (known corners, neutral
        elsewhere): into the state (first step), relit at once (no split held), or pending."""
        state = self.state
        if state.step == 0:
            # the first step reads the original's split: made from the inputs over each
            # block's read box (per pixel, the same bits), so the new values go straight
            # into the state -- no copy of the split is read while it is written -- or,
            # when the state holds no split (a one-step warp), relight the block at once
            # and keep nothing: the split never exists beyond a block of rows
            for ys, xs, breg, warped in _first_split_blocks(state, F, reg, t_origin, blocks, self.ctx.defect):
                if state.split is not None:
                    state.split[ys, xs][breg] = warped[breg]
                else:
                    _relight_block(state.buf, warped, breg, ys, xs, self.lighting, self.gain)
                del warped
            return
        rr, cc = np.nonzero(reg)
        warped = split_window(state.split, state.src_known_f(), F, reg, origin=t_origin, **box_kw)
        _carry_defect(state, self.ctx.defect, F, reg, t_origin, warped)
        self.pending.append((rr + t_origin[1], cc + t_origin[0], warped[rr, cc]))
        del warped

    def write_split_and_relight(self):
        """A relit step holding the split: the pending split values written, then every
        evaluated tile's Λ relit from it."""
        state = self.state
        bx, by = state.origin
        split = state.split
        bw = split.shape[1]
        flat = split.reshape(-1, split.shape[2])
        for rows, cols, values in self.pending:
            flat[(rows - by) * bw + (cols - bx)] = values
        self.pending.clear()
        buf = state.buf
        for r0, r1, c0, c1 in self.evaluated:
            relight_split(buf.albedo, buf.normals, split, self.lighting, known=buf.known,
                             out=buf.result, region=self.region[r0:r1, c0:c1],
                             origin=(self.x0 + c0 - bx, self.y0 + r0 - by), direct_gain=self.gain)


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
    from ..compose.object_band import BUFFERS, record_layer_buffers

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


def band_layer(ctx, F, J, origin, *, window=(0, 0)):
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
    ctx : rgbnwarp.warp.step.StepContext
        The step: its state, holding the box the band reads (``state.ensure``), the layer
        (``ctx.geo.layer``, an OutlineLayer), relit or colour only (``relit``,
        ``prev_is_color``, ``lighting``) and the scale depth model's relief (``height``, as
        Λ's transport has it: :func:`rgbnwarp.transport.warp_relit_step`).
    F, J : (h, w, 2) and (h, w, 2, 2) float arrays
        The field and its Jacobian over the tile at ``origin``.
    window : (r0, c0)
        The tile's offset in the layer's (field window's) frame.

    The residue split the band reads is the original's made from the inputs (the first
    step; earlier tiles have written theirs) or the state's (later steps: written once every
    tile has read). Must run before the tile's own transport of Λ: both read the state
    before the step.
    """
    state, layer, relit, lighting = ctx.state, ctx.geo.layer, ctx.relit, ctx.lighting
    prev_is_color, height = ctx.prev_is_color, ctx.height if ctx.relit else None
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
        warp_step_colors(state.ta_src, state.ta, F, J, band, origin=origin, **box_kw)
        layer.opacity[k] = state.ta[ys, xs]
        state.ta[ys, xs] = kept
    if not relit:
        held = band_hold(state, layer, False, at=k)
        warp_step_colors(state.src_color, state.color, F, J, band, origin=origin, **box_kw)
        band_take(state, layer, held, False)
        return
    buf = state.buf
    # (the tiles' split is written once every tile has read: the band's is not written)
    held = band_hold(state, layer, True, at=k, split=False)
    warp_relit_step(state.src, buf, F, J, band, origin=origin, prev_is_color=prev_is_color,
                      height=height, **box_kw)
    split = None if layer.buffers is None else np.empty((rr.size, 12), np.float32)
    if state.step == 0:
        _, blocks = read_box(F, band, origin=origin, image_shape=state.shape,
                               block_rows=SPLIT_ROWS)
        for bys, bxs, breg, warped in _first_split_blocks(state, F, band, origin, blocks, ctx.defect):
            _relight_block(buf, warped, breg, bys, bxs, lighting, ctx.split_gain)
            if split is not None:
                b0 = bys.start - (origin[1] - by)
                sel = (rr >= b0) & (rr < b0 + breg.shape[0])
                split[sel] = warped[rr[sel] - b0, cc[sel]]
    else:
        warped = split_window(state.split, state.src_known_f(), F, band, origin=origin, **box_kw)
        _carry_defect(state, ctx.defect, F, band, origin, warped)
        wys = slice(origin[1] - by, origin[1] - by + h)
        wxs = slice(origin[0] - bx, origin[0] - bx + w)
        _relight_block(buf, warped, band, wys, wxs, lighting, ctx.split_gain)
        if split is not None:
            split[:] = warped[rr, cc]
    band_take(state, layer, held, True, split=split)


def _carry_defect(state, defect, F, reg, origin, warped):
    """The step's interpolation defect added to a tile's (or block's) transported split
    (:func:`rgbnwarp.transport.carry_defect`: per pixel the bits of the untiled step's)."""
    if defect is None:
        return
    carry_defect(state.src, F, reg, warped, defect[0], prev_is_color=defect[1], origin=origin,
                 box_origin=state.origin, image_shape=state.shape, direct_gain=defect[2])


def _first_split_blocks(state, F, reg, t_origin, blocks, defect=None):
    """The first step's residue split over a tile's Λ, ``SPLIT_ROWS`` rows at a time
    (``blocks``: what each block reads, :func:`rgbnwarp.transport.read_box`), its
    interpolation defect carried when ``defect`` says so (:func:`_carry_defect`).

    Yields ``(ys, xs, region, warped)``: the block's rows and columns in the state's box,
    Λ in it and the split transported there (:func:`rgbnwarp.transport.split_window` of the original's
    split, made from the inputs over the block's read box only; neutral where nothing
    known is read) -- per pixel the bits of the split transported over the whole window.
    """
    bx, by = state.origin
    for b0, reads in zip(range(0, reg.shape[0], SPLIT_ROWS), blocks):
        if reads is None:  # no pixel of Λ in these rows
            continue
        b1 = min(b0 + SPLIT_ROWS, reg.shape[0])
        breg = reg[b0:b1]
        b_origin = (t_origin[0], t_origin[1] + b0)
        src_split, src_known = state.original_split(reads)
        warped = split_window(src_split, src_known, F[b0:b1], breg, origin=b_origin,
                                box_origin=reads[:2], image_shape=state.shape)
        del src_split, src_known
        if defect is not None and state.src is None:
            # (the split made again after the warp, which kept no source: the step's source
            # is the original, made from the inputs over the block's read box -- the same bits)
            carry_defect(state.original(reads)[0], F[b0:b1], breg, warped, defect[0],
                         prev_is_color=defect[1], origin=b_origin, box_origin=reads[:2],
                         image_shape=state.shape, direct_gain=defect[2])
        else:
            _carry_defect(state, defect, F[b0:b1], breg, b_origin, warped)
        ys = slice(b_origin[1] - by, b_origin[1] - by + breg.shape[0])
        xs = slice(b_origin[0] - bx, b_origin[0] - bx + breg.shape[1])
        yield ys, xs, breg, warped


def _relight_block(buf, split, region, ys, xs, lighting, gain=None):
    """Relight the box's rows ``ys``, columns ``xs`` where ``region`` (Λ) and known, from
    the block's own split (:func:`rgbnwarp.light.relight_split`, with the view ``gain`` taken
    out of it; per pixel: the bits of relighting the whole window once every tile is transported)."""
    out = np.ascontiguousarray(buf.result[ys, xs])  # the block's result (a copy unless whole rows)
    relight_split(buf.albedo[ys, xs], buf.normals[ys, xs], split, lighting,
                     known=buf.known[ys, xs], out=out, region=region, direct_gain=gain)
    if not np.shares_memory(out, buf.result):
        buf.result[ys, xs] = out


@dataclass(frozen=True)
class SplitRecipe:
    """How :func:`first_step_split` makes again the residue split of a one-step tiled warp
    (``_WarpState.split_recipe``): the step's field, Λ's window and the tiling it was run with."""

    fld: object  # field.HBRBFField
    window: tuple  # (h, w) of Λ's window
    gstep: int  # the field's lattice step
    origin: tuple  # (x0, y0) of the window
    tile: int
    region: np.ndarray  # (h, w) Λ in the window (a copy)
    tol: float | None = None  # the field's refinement tolerance
    hessian: bool = False  # the second derivatives were evaluated (they refine cells too)
    defect: tuple | None = None  # (light, prev_is_color, gain) where the step carried its defect


def first_step_split(recipe, state):
    """The residue split after a first step streamed by :func:`step_tiled` over a state
    that holds none: the original's over ``state.box``, Λ's pixels transported, as ``recipe``
    (a :class:`SplitRecipe`) says.

    The field is evaluated again tile by tile (the same bits: ``hessian`` as the step had it,
    since the second derivatives' tolerance refines cells too), so the split of a one-step
    tiled warp costs its memory and time only when it is asked for
    (``WarpResult.residue_split``).

    Returns
    -------
    (bh, bw, 12) float32 array over ``state.box``.
    """
    from ..field import tiling

    h, w = int(recipe.window[0]), int(recipe.window[1])
    x0, y0 = int(recipe.origin[0]), int(recipe.origin[1])
    region = np.asarray(recipe.region, dtype=bool)
    split, _ = state.original_split(state.box)
    kw = {} if recipe.tol is None else {"tol": recipe.tol}
    for (r0, r1, c0, c1), grid in tiling.iter_tiles(
            recipe.fld, (h, w), recipe.gstep, origin=(x0, y0), tile=recipe.tile, hessian=recipe.hessian,
            skip=lambda r0, r1, c0, c1: not region[r0:r1, c0:c1].any(), **kw):  # as step_tiled
        reg = np.ascontiguousarray(region[r0:r1, c0:c1])
        t_origin = (x0 + c0, y0 + r0)
        _, blocks = read_box(grid.displacement, reg, origin=t_origin, image_shape=state.shape,
                               block_rows=SPLIT_ROWS)
        for ys, xs, breg, warped in _first_split_blocks(state, grid.displacement, reg, t_origin,
                                                        blocks, recipe.defect):
            split[ys, xs][breg] = warped[breg]
        del grid
    return split
