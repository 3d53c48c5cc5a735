"""One step of a warp: geometry (constraints, field), transport (in the box or tiled), compose
and its report.
"""

from __future__ import annotations

import dataclasses
from dataclasses import field
import numpy as np
from .. import compose as C
from ..transport import height_box, read_box, source_height, warp_relit_step, warp_step_colors
from .._shared.box import mask_box
from ..errors import CurveError
# (imports of the other parts of the former module)
from .options import auto_field_step

from .result import _jsonable

from .state import _crop, _inside, _pad_box, _union
from .tiled import band_hold, band_take, SplitRecipe, step_tiled
from ..constraints import build_constraints
from ..light import NEUTRAL_SPLIT, relight_split
from ..field import HBRBFField


@dataclasses.dataclass
class _StepGeometry:
    """A step's constraints and field, Λ's window and the box the step needs."""

    cons: object  # constraints.Constraints
    fld: object  # field.HBRBFField
    window: tuple  # (x0, y0, x1, y1) of Λ
    win: tuple  # (h, w) of the window
    gstep: int  # the field's grid step
    region: np.ndarray  # Λ in the window
    region_full: np.ndarray  # Λ in the picture
    gamma_full: np.ndarray  # Γ = Ω − Λ in the picture, with the object's old near field
    need: tuple  # (x0, y0, x1, y1) the step writes, blends and fills
    layer: object = None  # compose.OutlineLayer: the band beyond L the warped picture covers


@dataclasses.dataclass
class _StepMotion:
    """What a step's transport reports."""

    outside: np.ndarray  # (h, w) bool: Λ's pixels whose W(x) read beyond the picture
    min_det: float
    n_folded: int
    grid_errors: tuple  # (max |F| error px, max |DF| error) of the field's grid
    prev_is_color: bool  # the result still equals the colour warp
    depth: dict | None = None  # the scale depth model's relief and Hessian error (its report)


@dataclasses.dataclass
class StepContext:
    """One warp step's inputs: the run's options, the box state and the values derived from them.

    Every stage of the step (:func:`_step_geometry`, :func:`_step_transport`,
    :func:`_step_compose`, :func:`_step_report`) reads it; the transport's strategy --
    in the box, or tile by tile (:func:`rgbnwarp.warp.tiled.step_tiled`) -- is chosen from
    ``opt.tile`` and reads the same context, so tiling adds no argument list of its own.
    """

    state: object  # state._WarpState: the buffers over the box the warp changes
    opt: object  # options.WarpOptions
    clock: object  # run._Clock: seconds per stage, progress
    index: int  # the step's index in the sketch
    tag: str  # "step i/n", for the progress texts
    relit: bool  # relit mode (albedo and normals), else colour only
    lighting: object  # light.Lighting (relit mode)
    prev_is_color: bool  # the result still equals the colour warp before this step
    seam_pad: int  # the seam's fall-off width, whole pixels, with a margin
    fill_pad: int  # compose.fill_margin of the fill
    opacity: bool = False  # the picture has an alpha channel
    geo: _StepGeometry | None = None  # set by _step_geometry
    height: object = None  # transport.SourceHeight of the scale depth model, during the transport
    defect_light: object = None  # the split's own light, where its defect is carried (relit)
    split_gain: object = None  # the view gain taken out of the split (global mode, a changed light)

    @property
    def defect(self):
        """(light, prev_is_color, gain) of a step that carries its interpolation defect
        (``defect_light``: relit mode), else None."""
        return None if self.defect_light is None else (self.defect_light, self.prev_is_color,
                                                       self.split_gain)

    @property
    def origin(self):
        """(x0, y0): the top-left pixel of Λ's window."""
        return self.geo.window[:2]


def _step_geometry(ctx, step):
    """Constraints (paper section 5.1), the fitted field (5.2), the field's window (Λ and the
    soft band beyond L) and the box the step writes, blends and fills (what it reads is added
    once the field is known)."""
    h, w = ctx.state.shape
    index, tag, opt, clock = ctx.index, ctx.tag, ctx.opt, ctx.clock
    seam_pad, fill_pad, relit, opacity = ctx.seam_pad, ctx.fill_pad, ctx.relit, ctx.opacity
    clock.start("constraints", f"{tag}: curves and constraint samples")
    cons = build_constraints(step, (h, w), step_index=index, **opt.curve_options)
    region_full = cons.target_region
    if not region_full.any():
        raise CurveError([f"steps[{index}]: the target region holds no pixel centre; draw a "
                          "larger target curve"])
    clock.start("fit", f"{tag}: fitting the field ({cons.n_values} samples, "
                       f"{cons.n_hermite} Hermite)")
    fixed = cons.fixed if len(cons.fixed) else None
    fld = HBRBFField.fit(cons.points, cons.displacements, fixed)
    window = mask_box(region_full)
    closed = bool(cons.curves.closed)
    band = C.outline_band(cons.curves.target, region_full, rim=opt.outline, closed=closed)
    if band is not None:
        window = _union(window, band.box)
    x0, y0, x1, y1 = window
    win = (y1 - y0, x1 - x0)
    gstep = opt.field_step if opt.field_step is not None else auto_field_step(win[0] * win[1],
                                                                              opt.exact_pixels)
    # Γ = Ω − Λ, and with a band the object's old near field (its soft rim, the start of its
    # contact shadow), which the layer beyond L carries: refilled from the background beyond it
    gamma_full = C.uncovered_area(cons, soft=band is not None)
    need = _pad_box((x0, y0, x1, y1), seam_pad, (h, w))
    if gamma_full.any():
        need = _union(need, _pad_box(mask_box(gamma_full), fill_pad, (h, w)))
    layer = None
    if band is not None:
        layer = C.OutlineLayer(band.rows, band.cols, band.alpha, (x0, y0), win, relit,
                               carry=band.carry)
        if opacity:  # the picture's alpha there, transported with the band
            layer.opacity = np.full((len(layer), 1), np.nan, np.float32)
    return _StepGeometry(cons, fld, (x0, y0, x1, y1), win, gstep, region_full[y0:y1, x0:x1],
                         region_full, gamma_full, need, layer)


def _step_transport(ctx):
    """The field over Λ's window, the state grown to hold what the step reads, and the
    transport of every buffer (paper section 6) with the relighting of Λ (section 7), in the
    box or (``opt.tile``) tile by tile."""
    ctx.state.step = ctx.index
    if ctx.opt.tile is None:
        moved = _transport_box(ctx)
    else:
        # (what a tile reads is known tile by tile: step_tiled grows the box as it goes)
        _ready_state(ctx, ctx.geo.need)
        moved = _transport_tiled(ctx)
    ctx.height = None  # (the relief is the transport's only)
    return moved


def _ready_state(ctx, need):
    """The state grown to hold ``need``, a later step's snapshot of it, and the step's relief."""
    state, index = ctx.state, ctx.index
    if index:  # a later step reads a snapshot of the state before it (taken below)
        state.src = state.src_color = state.ta_src = None
    if state.box is None or not _inside(need, state.box):
        ctx.clock.start("residue", f"{ctx.tag}: residue of the shading model over the step's box")
        state.ensure(need)
    if index:
        state.snapshot()
    if ctx.relit and ctx.opt.depth == "scale":  # the scale depth model needs F's Hessian
        ctx.clock.start("height", f"{ctx.tag}: the surface's height for the scale depth model")
        ctx.height = _step_height(state, ctx.geo)


def _transport_tiled(ctx):
    """The tiled strategy: field, transport and relighting one tile at a time, the same bits
    (:mod:`rgbnwarp.warp`); the field never exists for the whole window."""
    geo, state, opt = ctx.geo, ctx.state, ctx.opt
    win = geo.win
    ctx.clock.start("field+deform", f"{ctx.tag}: field, transport and relighting of "
                                    f"{win[1]}x{win[0]} px in tiles of {opt.tile} px (step {geo.gstep})")
    outside, min_det, n_folded, err_f, err_j = step_tiled(ctx)
    if ctx.relit and state.split is None:  # how to make the split when it is read
        # (Λ's window, not the picture's mask)
        state.split_recipe = SplitRecipe(geo.fld, win, geo.gstep, ctx.origin, opt.tile,
                                         geo.region.copy(), opt.field_tol, False, ctx.defect)
    return _StepMotion(outside, min_det, n_folded, (err_f, err_j),
                       ctx.prev_is_color and not ctx.relit, _depth_report(ctx.height))


def _transport_box(ctx):
    """The strategy in the box: the field over the whole window, then one compiled pass over Λ
    (and the soft band beyond L) writes every buffer, and Λ is relit."""
    state, geo, opt, clock, tag = ctx.state, ctx.geo, ctx.opt, ctx.clock, ctx.tag
    h, w = state.shape
    x0, y0 = ctx.origin
    win, region = geo.win, geo.region
    clock.start("field", f"{tag}: evaluating the field on {win[1]}x{win[0]} px "
                         f"(step {geo.gstep})")
    grid = geo.fld.on_grid(win, geo.gstep, origin=(x0, y0), tol=opt.field_tol)
    F, J = grid
    reads = region if geo.layer is None else region | geo.layer.band
    _ready_state(ctx, _union(geo.need, read_box(F, reads, origin=(x0, y0), image_shape=(h, w))))
    height = ctx.height
    bx, by = state.origin
    box_kw = {"box_origin": (bx, by), "image_shape": (h, w)}
    grid_errors = (grid.max_error_px, grid.max_jacobian_error)
    layer = geo.layer
    band = held = None
    if layer is not None:
        # the soft band beyond L is transported (and relit) in Λ's pass, not counted in its
        # folds; its values are then taken into the layer and the state put back there
        band, held = layer.band, band_hold(state, layer, ctx.relit)
    clock.start("deform", f"{tag}: transporting colours and buffers (Λ only)")
    if state.ta is not None:  # the picture's alpha, bilinear like the (premultiplied) colours
        _transport_opacity(state, layer, band, F, J, region, (x0, y0), box_kw)
    # one compiled pass over Λ writes every buffer in place: W = x + F, DW = I + DF,
    # det(DW) for the fold-over count (paper section 6)
    if not ctx.relit:
        outside, min_det, n_folded = warp_step_colors(state.src_color, state.color, F, J,
                                                        region, origin=(x0, y0), band=band,
                                                        **box_kw)
        _band_take(state, layer, held, False, clock, tag)
        return _StepMotion(outside, min_det, n_folded, grid_errors, ctx.prev_is_color)
    # (the residue split is transported in the same pass, in place)
    outside, min_det, n_folded = warp_relit_step(state.src, state.buf, F, J, region,
                                                   origin=(x0, y0), prev_is_color=ctx.prev_is_color,
                                                   split=state.split, band=band,
                                                   height=height, defect_light=ctx.defect_light,
                                                   defect_gain=ctx.split_gain, **box_kw)
    depth = _depth_report(height)
    del F, J, grid
    clock.start("relight", f"{tag}: relighting the warped buffers")
    buf = state.buf
    relight_split(buf.albedo, buf.normals, state.split, ctx.lighting, known=buf.known,
                     out=buf.result, region=region if band is None else region | band,
                     origin=(x0 - bx, y0 - by), direct_gain=ctx.split_gain)
    _band_take(state, layer, held, True, clock, tag)
    return _StepMotion(outside, min_det, n_folded, grid_errors, False, depth)


def _transport_opacity(state, layer, band, F, J, region, origin, box_kw):
    """The picture's alpha carried over Λ (and the soft band beyond L, in the same pass, its
    values taken into ``layer.opacity`` and the state's put back there, as the colours')."""
    flat = kept = None
    ta = state.ta.reshape(-1, 1)
    if band is not None:
        flat = layer.flat(state.origin, state.box[2] - state.box[0])
        kept = ta[flat]
    warp_step_colors(state.ta_src, state.ta, F, J, region, origin=origin, band=band, **box_kw)
    if band is not None:
        layer.opacity[:] = ta[flat]
        ta[flat] = kept


def _step_height(state, geo):
    """The relief the scale depth model reads in this step (:func:`rgbnwarp.transport.source_height`):
    the step's source normals (the state before it) over Ω's padded box, the base along Ω's
    boundary and the fixed arc. The box is Ω's, not the state's, so a tiled step reads the
    same relief."""
    box = height_box(geo.cons.source_region, state.shape)
    if box is None:
        return None
    normals, known = state.source_normals(box)
    height = source_height(normals, known, np.ascontiguousarray(_crop(geo.cons.source_region, box)),
                             origin=box[:2], fixed=geo.cons.curves.fixed_arc)
    return height.with_stretch(geo.fld, geo.window, geo.cons.source_region)  # s, ∇s low-passed


def _depth_report(height):
    """A scale-depth step's report entry (None in keep mode)."""
    if height is None:
        return None
    out = height.to_dict()
    return out


def _band_take(state, layer, held, relit, clock, tag):
    """The transported band's values into its layer, the state's put back (streaming.band_take)."""
    if layer is None:
        return

    clock.start("outline", f"{tag}: the warped band beyond L ({len(layer)} px)")
    band_take(state, layer, held, relit)


def _step_compose(ctx, outside):
    """The seam's blend weights (paper section 5.3) and Γ's fill; returns Γ's pixel count."""
    state, geo, index, tag, opt, clock = ctx.state, ctx.geo, ctx.index, ctx.tag, ctx.opt, ctx.clock
    relit_mode, seam_pad = ctx.relit, ctx.seam_pad
    h, w = state.shape
    x0, y0, x1, y1 = geo.window
    bx, by = state.origin  # (a tiled step may have grown the box)
    box = state.box
    seam_state, color = state.seam, state.color
    clock.start("compose", f"{tag}: seam mask")
    curves = geo.cons.curves
    # the seam is L (the moving boundary); the fixed arc joins with C¹ continuity. L lies
    # on Λ's boundary, so the window of Λ padded by the fall-off width holds the whole mask.
    sx0, sy0, sx1, sy1 = _pad_box((x0, y0, x1, y1), seam_pad, (h, w))
    out_win = np.zeros((sy1 - sy0, sx1 - sx0), bool)
    out_win[y0 - sy0:y1 - sy0, x0 - sx0:x1 - sx0] = outside  # False off Λ
    seam = C.seam_mask(out_win.shape, [curves.target - (sx0, sy0)], outside=out_win,
                       width=opt.seam_width, closed=bool(curves.closed))
    a_win = seam_state[sy0 - by:sy1 - by, sx0 - bx:sx1 - bx]
    np.maximum(a_win, seam, out=a_win)

    gamma = np.ascontiguousarray(_crop(geo.gamma_full, box))
    region_box = _crop(geo.region_full, box)
    if relit_mode:
        # what the mask says is object beyond Ω is not the near field of the part that moved
        gamma &= ~(state.buf.known & ~_crop(geo.cons.source_region, box))
    n_gamma = int(np.count_nonzero(gamma))
    clock.start("fill", f"{tag}: filling the uncovered region ({n_gamma} px, {opt.fill})")
    if n_gamma:
        # from the background only: not the object that now covers Λ, nor (where enough
        # background is left) what the mask says is object; the box holds Γ's fill window
        # (compose.fill_margin), so the same bits as on the whole picture
        # (the relit result the same way as the colour warp, from one geometry)
        # (the picture's alpha filled the same way: transparent where the background is)
        C.fill_uncovered(color, gamma, opt.fill, out=color, exclude=region_box,
                         avoid=state.buf.known if relit_mode else None, seed=index,
                         also=((state.buf.result,) if relit_mode else ())
                         + ((state.ta,) if state.ta is not None else ()))
        if relit_mode:
            buf = state.buf
            gx0, gy0, gx1, gy1 = mask_box(gamma)
            g_win = (slice(gy0, gy1), slice(gx0, gx1))
            g = gamma[g_win]
            buf.known[g_win][g] = False
            buf.albedo[g_win][g] = 0.0
            buf.residue[g_win][g] = 0.0
            buf.normals[g_win][g] = 0.0
            if state.split is not None:  # (else made neutral there when it is read)
                state.split[g_win][g] = NEUTRAL_SPLIT
    state.uncovered &= ~region_box
    state.uncovered |= gamma
    # the soft outline: the warped band beyond L over what lies under it (the picture before
    # the step, or Γ's fill), in linear light; the coverage records how much is the layers'
    cov = state.coverage
    cov[gamma] = 0.0
    cov[region_box] = 1.0
    layer = geo.layer
    if layer is not None and len(layer):
        clock.start("outline", f"{tag}: blending the soft outline ({len(layer)} px)")
        ys, xs = layer.rows - by, layer.cols - bx
        if state.ta is not None:
            # over a transparent background the object's near field has nothing to fall on:
            # what the layer carries beyond its coverage goes as the under picture is opaque
            layer.carry = layer.carry * state.ta[ys, xs, 0]
        if not relit_mode:
            layer.blend(color, layer.color, (bx, by))
        else:
            # the colour warp as colour-only mode's; over what is not known the relit picture
            # is blended as a picture (known False: a later step takes it as one; a new light
            # relights the layer itself at the end: _relight_layers)
            flat = layer.flat((bx, by), box[2] - box[0])
            # over object (both the layer and the picture under it known) the relit result is
            # blended too, and the buffers with it, their split made to relight them to it
            # (compose.object_band): later steps and a new light keep the soft edge
            from ..compose.object_band import blend_object_band, object_band_pixels

            under_known = state.buf.known.reshape(-1)[flat]
            over_object = object_band_pixels(layer, under_known)
            at = flat[over_object]
            under = state.buf.result.reshape(-1, 3)[at]
            layer.blend_relit(color, state.buf.result, under_known & ~over_object, (bx, by))
            # over object the coverage blend alone (no carried shading: the buffers carry
            # the layer's shading there, and the carry's gain drew the band's staircase again)
            a = layer.alpha[over_object, None]
            state.buf.result.reshape(-1, 3)[at] = (a * layer.result[over_object]
                                                   + (np.float32(1.0) - a) * under)
            _, split_values = blend_object_band(layer, state.buf, state.split, state.lighting,
                                                (bx, by))
            if state.split is None and split_values.size:  # (transported_split writes them)
                state.split_patches.append((layer.rows[over_object], layer.cols[over_object],
                                            split_values))
            if layer.buffers is not None:
                layer.release()
                state.layers.append(layer)
        flat = layer.flat((bx, by), box[2] - box[0])
        cf = cov.reshape(-1)
        cf[flat] = layer.alpha + (np.float32(1.0) - layer.alpha) * cf[flat]
        if state.ta is not None:  # the new outline's coverage times the layer's own alpha
            a = layer.alpha[:, None]
            taf = state.ta.reshape(-1, 1)
            taf[flat] = a * layer.opacity + (np.float32(1.0) - a) * taf[flat]
    clock.stop()
    return n_gamma


def _step_report(ctx, moved, n_gamma):
    """The step's entry of the warp's report."""
    index, geo, tile = ctx.index, ctx.geo, ctx.opt.tile
    cons, (x0, y0, _, _), win = geo.cons, geo.window, geo.win
    return {
        "step": index,
        "closed": bool(cons.curves.closed),
        "fixed_arc": getattr(cons.curves, "fixed_choice", ""),
        "n_values": int(cons.n_values),
        "n_hermite": int(cons.n_hermite),
        "n_samples_on_target": int(len(cons.points)),
        "target_pixels": int(np.count_nonzero(geo.region)),
        "outline_pixels": len(geo.layer) if geo.layer is not None else 0,
        "uncovered_pixels": n_gamma,
        "window": {"x": x0, "y": y0, "width": win[1], "height": win[0]},
        "field_step": geo.gstep,
        "field_tile": tile,
        "field_grid_max_error_px": float(moved.grid_errors[0]),
        "field_grid_max_jacobian_error": float(moved.grid_errors[1]),
        "fit": _jsonable(getattr(geo.fld, "report", None)),
        "min_det": moved.min_det,
        "folded_pixels": moved.n_folded,
        "read_outside_pixels": int(np.count_nonzero(moved.outside)),
        "notes": list(getattr(cons, "notes", [])),
        # L's feet: the angle L leaves the ROI at, det(DW) beside each foot, and how far that
        # end of L was blended into the ROI so the warp does not fold there (docs/curves.md)
        "feet": _jsonable(list(getattr(cons, "feet", []))),
        **({"depth": moved.depth} if moved.depth is not None else {}),
    }
