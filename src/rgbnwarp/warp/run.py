"""The whole method end to end: ``warp(rgbn, sketch) -> WarpResult`` (paper sections 3-7;
the steps are :mod:`rgbnwarp.warp`'s docstring).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
import numpy as np
from .. import compose as C
from ..transport import fold_warning
from ..io.image import RGBNImage
from ..errors import InputError, LightingError
# (imports of the other parts of the former module)
from .options import WarpOptions, _check_lengths, strokes_give_light

from .result import WarpResult, _jsonable, _result

from .state import _WarpState, _pad_box, _union

from .step import StepContext, _step_compose, _step_geometry, _step_report, _step_transport
import warnings
from .memory import BOX_MARGIN, check_memory, LOAD_BYTES_PER_PIXEL, SAVE_BYTES_PER_PIXEL
from ..light import (Lighting, SPLIT_CHANNELS, confidence_summary, direct_gain, estimate_lighting,
                     light_change_carry, relight_split, stroke_pixels, unshadow_split, visibility)
from ..sketch import Sketch, load as load_sketch, validate as validate_sketch
from ..errors import RGBNWarpWarning
from ..io.image import _float_values


__all__ = ['warp', 'estimate_light', 'check_warp_memory', 'premultiplied']


def as_rgbn(rgbn):
    """``rgbn`` as an RGBNImage: an RGBNImage itself, or a plain (H, W, 3) picture wrapped as a
    colour-only one; anything else is refused with an InputError naming ``rgbn``.

    A plain picture is checked as :class:`rgbnwarp.io.RGBNImage` checks every buffer
    (the file readers' rules): linear floats, finite; integer codes are refused with the
    conversion to make (``rgbnwarp.io.srgb_to_linear(arr / 255)`` for 8-bit sRGB)."""
    if isinstance(rgbn, RGBNImage):
        return rgbn
    arr = np.asarray(rgbn)
    if arr.ndim == 3 and arr.shape[2] in (1, 3, 4):  # (4: RGBA, straight)
        return RGBNImage(None, None, _float_values("rgbn (a plain picture)", arr))
    raise InputError("rgbn must be an RGBNImage (rgbnwarp.io.load_rgbn) or a plain (H, W, 3) "
                     f"or RGBA (H, W, 4) picture, got {type(rgbn).__name__} {getattr(arr, 'shape', '')}")


def premultiplied(rgbn):
    """``(shaded, albedo)`` of an RGBNImage as a warp reads them: multiplied by its alpha
    (new arrays) when it has one, else its own (albedo None for a plain picture).

    A caller that passes ``initial_split`` to :func:`warp` for a picture with an alpha channel
    makes it from these (:func:`rgbnwarp.light.split_residue`)."""
    shaded, albedo = rgbn.shaded, rgbn.albedo
    if rgbn.alpha is None:
        return shaded, albedo
    a = np.asarray(rgbn.alpha, np.float32)[:, :, None]
    return shaded * a, None if albedo is None else albedo * a


def as_sketch(sketch):
    """``sketch`` as a Sketch: a Sketch itself, or the sketch file at a path."""
    if isinstance(sketch, (str, Path)):
        return load_sketch(sketch)
    if not isinstance(sketch, Sketch):
        raise InputError(f"sketch must be a rgbnwarp.sketch.Sketch or a path to a sketch file, got "
                         f"{type(sketch).__name__}")
    return sketch


class _Clock:
    """Seconds per stage, summed over steps; reports progress as stages start."""

    def __init__(self, progress):
        self.times = {}
        self.progress = progress
        self._stage = None
        self._t = None

    def start(self, stage, detail=""):
        self.stop()
        if self.progress is not None:
            self.progress(f"{stage}{': ' + detail if detail else ''}")
        self._stage, self._t = stage, time.perf_counter()

    def stop(self):
        if self._stage is not None:
            self.times[self._stage] = self.times.get(self._stage, 0.0) + time.perf_counter() - self._t
            self._stage = None


def estimate_light(rgbn, strokes, options=None, *, warn=True):
    """The light and material of a picture from its light strokes, as :func:`warp` estimates it.

    Parameters
    ----------
    rgbn : RGBNImage
        With albedo and normals.
    strokes : rgbnwarp.sketch.LightStrokes or None
        The sketch's highlight and midtone strokes.
    options : WarpOptions, optional
        ``light_method``, ``specular_color`` and ``fit_light_color`` are used.
    warn : bool
        Issue the estimate's confidence warnings (a stroke to redraw, and why) as
        RGBNWarpWarning; False: only in ``diagnostics["confidence"]["warnings"]``.

    Returns
    -------
    rgbnwarp.light.Lighting

    Raises
    ------
    LightingError
        No strokes, or too few usable pixels under them.
    """
    opt = WarpOptions() if options is None else options
    if not strokes_give_light(strokes):
        drawn = "has highlight strokes but no midtone stroke" if strokes is not None and strokes.highlight \
            else "has no light strokes"
        raise LightingError(
            f"relighting needs the light, and the sketch {drawn}: draw a midtone stroke (and "
            "highlight strokes for the gloss), or give lighting= (a Lighting, or the JSON of "
            "'rgbnwarp estimate-light --json'); or warp the colours only (relight=False)")
    # stroke pixel lists (one per stroke, so that the confidence's warnings name the stroke) and
    # the known mask read at them: the cost is the strokes'
    hl, mt = stroke_pixels(strokes, rgbn.shape, per_stroke=True)
    return estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=rgbn.mask,
                                saturated=rgbn.saturated, method=opt.light_method,
                                specular_color=opt.specular_color, light_color=opt.fit_light_color,
                                warn=warn)


def _guard_memory(rgbn, sketch, relit, tile, memory_limit, light=None, *, shape=None, inputs=None,
                  depth="scale"):
    """Refuse, before any work, a warp whose estimated peak exceeds the memory available
    (:func:`rgbnwarp.warp.check_memory`); each step's window is bounded by the box of
    its ROI, target and skeleton points, and the box the warp changes by those windows
    padded by ``streaming.BOX_MARGIN`` (the whole picture for a new light). ``shape`` and
    ``inputs`` (bytes) instead of ``rgbn``: the check before the buffers are loaded."""
    h, w = rgbn.shape if shape is None else (int(shape[0]), int(shape[1]))
    windows = []
    box = None  # what the warp changes: the windows with a margin for reading and filling
    for step in sketch.steps:
        pts = [np.asarray(step.roi, float).reshape(-1, 2), np.asarray(step.target, float).reshape(-1, 2)]
        for sk in getattr(step, "skeletons", None) or ():
            pts += [np.asarray(sk.source, float).reshape(-1, 2),
                    np.asarray(sk.target, float).reshape(-1, 2)]
        p = np.vstack(pts)
        x0, y0 = max(int(np.floor(p[:, 0].min())), 0), max(int(np.floor(p[:, 1].min())), 0)
        x1, y1 = min(int(np.ceil(p[:, 0].max())) + 1, w), min(int(np.ceil(p[:, 1].max())) + 1, h)
        windows.append((max(y1 - y0, 0), max(x1 - x0, 0)))
        if x1 > x0 and y1 > y0:
            box = _union(box, _pad_box((x0, y0, x1, y1), BOX_MARGIN, (h, w)))
    if box is None or light is not None:  # global relighting changes the whole picture
        box = (0, 0, w, h)
    if inputs is None:
        inputs = sum(a.size * 4 for a in (rgbn.shaded, rgbn.albedo, rgbn.normals)
                     if a is not None and (a.dtype != np.float32 or not a.flags.c_contiguous))
    return check_memory((h, w), windows, relit=relit, tile=tile, memory_limit=memory_limit,
                        inputs=inputs, box=(box[3] - box[1], box[2] - box[0]),
                        keep_split=True if light is not None else None, depth=depth)


def check_warp_memory(shape, sketch, options=None, *, relit=True):
    """Refuse a warp of a picture of ``shape`` that will not fit, before its files are read.

    For a command-line run: the estimate of :func:`rgbnwarp.warp.check_memory` plus
    what loading the buffers (:func:`rgbnwarp.io.load_rgbn`: float32 RGB per buffer,
    the masks, one file's codes while it is decoded) and writing the outputs
    (:func:`save_result`: the PNG codes of the files written at once) will hold, so that a
    picture too big is refused from the files' headers in one line, not after seconds of
    decoding.

    Parameters
    ----------
    shape : (H, W)
        From the shaded file's header (:func:`rgbnwarp.io.header_size`).
    sketch : rgbnwarp.sketch.Sketch or path
    options : WarpOptions, optional
        ``tile``, ``memory_limit``, ``light`` and ``relight`` are used.
    relit : bool
        Albedo and normals are given (with ``options.relight``: a relit warp).

    Returns
    -------
    dict
        :func:`rgbnwarp.warp.check_memory`'s estimate.

    Raises
    ------
    rgbnwarp.warp.MemoryLimitError
    """
    opt = WarpOptions() if options is None else options
    _check_lengths(opt, shape)
    relit = bool(relit and opt.relight)
    n = int(shape[0]) * int(shape[1])
    extra = n * (LOAD_BYTES_PER_PIXEL["relit" if relit else "colour"] + SAVE_BYTES_PER_PIXEL)
    sketch = as_sketch(sketch)
    light = opt.light if opt.light is not None else (sketch.new_light if relit else None)
    return _guard_memory(None, sketch, relit, opt.tile, opt.memory_limit, light,
                         shape=shape, inputs=extra, depth=opt.depth)


def _light_changes(lighting, new_dir):
    """Whether global mode's new light is not the estimated one (the same light relights
    with the split alone, which gives the picture back). Its direction decides: a new colour
    (``light_color``) casts the same shadows, and the split's ratios carry over as they are."""
    new = Lighting(lighting.ambient, new_dir, lighting.intensity)
    return light_change_carry(lighting, new) != (1.0, 1.0)


def _sketch_new_light(opt, sketch, rgbn):
    """The options with the sketch's ``new_light`` when they give none; and where the new light
    comes from (``"options"``, ``"sketch"`` or None).

    An explicit ``light=`` (the CLI's ``--light``) wins over the sketch's. A
    colour-only warp cannot relight: the sketch's light is then left out, with
    a warning (an explicit ``light=`` is refused by :func:`warp` instead).
    """
    if opt.light is not None:
        return opt, "options"
    if sketch.new_light is None:
        return opt, None
    if not (opt.relight and rgbn.has_normals):
        warnings.warn("the sketch's new_light is not used: a colour-only warp (no albedo and normals, "
                      "or relight=False) cannot relight", RGBNWarpWarning, stacklevel=3)
        return opt, None
    return WarpOptions.build(opt, light=tuple(float(v) for v in sketch.new_light)), "sketch"


def warp(rgbn, sketch, options=None, *, lighting=None, progress=None, initial_split=None,
         **changes) -> WarpResult:
    """Warp (and relight) an RGBN image by a sketch.

    Parameters
    ----------
    rgbn : RGBNImage or (H, W, 3) float array
        The buffers (:func:`rgbnwarp.io.load_rgbn`); a plain array is a
        picture without albedo and normals (colour-only mode).
    sketch : rgbnwarp.sketch.Sketch or path
        Warping steps (run in order) and optional light strokes.
    options : WarpOptions, optional
        How to warp (defaults: :class:`WarpOptions`).
    lighting : rgbnwarp.light.Lighting, optional
        Light and material to relight with; default: estimated from the
        sketch's strokes.
    progress : callable, optional
        Called with a short text as each stage starts (an exception it raises,
        e.g. to cancel, stops the warp there and reaches the caller).
    initial_split : (H, W, 12) float32 array, optional
        :func:`rgbnwarp.light.split_residue` of this picture under
        ``lighting``, for a caller that warps one picture under one light many
        times (the editor's live preview keeps it): copied, never modified, so
        the result is the one computed without it. Needs ``lighting``. For a picture
        with an alpha channel, of its premultiplied buffers (:func:`premultiplied`).
    **changes
        Any :class:`WarpOptions` field (``relight=False``, ``fill="ns"``,
        ``light=(azimuth, elevation)``, ``field_step=1``, ``tile=1024``, ...), applied
        over ``options``; ``curve_options={...}`` spreads into the curve fields.

    Returns
    -------
    WarpResult

    Raises
    ------
    InputError, SketchError, CurveError, FieldError, LightingError
        With a message naming the input and the fix.

    Examples
    --------
    >>> from rgbnwarp.apps.demo import demo_sketch, render_scene
    >>> scene, _ = render_scene((120, 160))
    >>> res = warp(scene, demo_sketch((120, 160)), fill="ns")
    >>> res.report["mode"], res.result.shape, res.report["folded_pixels"]
    ('relit', (120, 160, 3), 0)
    """
    t_total = time.perf_counter()
    opt = WarpOptions.build(options, **changes)
    rgbn = as_rgbn(rgbn)
    sketch = as_sketch(sketch)
    validate_sketch(sketch, rgbn.shape)
    _check_lengths(opt, rgbn.shape)
    opt, new_light_from = _sketch_new_light(opt, sketch, rgbn)
    run = _Run(opt, rgbn, sketch, _Clock(progress), *_modes(opt, sketch, rgbn, lighting, initial_split),
               new_light_from)
    _guard_memory(rgbn, sketch, run.relit, opt.tile, opt.memory_limit, opt.light,
                  depth=opt.depth)  # before any work
    _start_state(run, lighting, initial_split)
    if run.new_dir is not None:  # global mode relights every known pixel: the box is the picture
        _unshadow_globally(run)
    state, clock = run.state, run.clock
    # until the first relit step, result == color; under a changed light the first step's
    # defect reads the unshadowed split's render instead (_unshadow_globally)
    prev_is_color = not run.changes
    steps_report = []
    for index, step in enumerate(sketch.steps):
        ctx = StepContext(state, opt, clock, index, f"step {index + 1}/{len(sketch.steps)}", run.relit,
                          run.lighting, prev_is_color, int(math.ceil(opt.seam_width)) + 2,
                          C.fill_margin(opt.fill), opacity=run.straight is not None)
        if run.relit:
            # the interpolation defect under the split's own light (transport.carry_defect),
            # carried in the additive part: a new light keeps a share c_e of it, as of the rest
            ctx.defect_light = run.lighting
            ctx.split_gain = run.gain  # (None unless the light changes: _unshadow_globally)
        ctx.geo = _step_geometry(ctx, step)
        if run.new_dir is not None and ctx.geo.layer is not None:
            ctx.geo.layer.buffers = {}  # (its buffers kept: the new light relights it at the end)
        moved = _step_transport(ctx)
        prev_is_color = moved.prev_is_color
        fold_warning(moved.min_det, moved.n_folded, stacklevel=2)
        n_gamma = _step_compose(ctx, moved.outside)
        steps_report.append(_step_report(ctx, moved, n_gamma))
        del ctx, moved
    state.src = state.src_color = None  # what the steps read is not kept with the result
    new_lighting = _relight_globally(run) if run.new_dir is not None else None
    clock.stop()
    report = _report(run, steps_report, new_lighting, t_total)
    return _result(state, rgbn, run.lighting if run.relit else None, new_lighting, _jsonable(report))


@dataclasses.dataclass
class _Run:
    """One warp's checked inputs and what its stages derive from them, passed from stage to stage."""

    opt: WarpOptions
    rgbn: RGBNImage
    sketch: object  # sketch.Sketch
    clock: _Clock
    relit: bool  # relit mode: albedo and normals, with relight=True
    new_dir: np.ndarray | None  # global mode's new light direction
    new_light_from: str | None
    lighting: object = None  # light.Lighting (relit mode)
    state: _WarpState | None = None
    straight: tuple | None = None  # a picture with alpha: the inputs' own (shaded, albedo)
    gain: object = None  # global mode's direct gain (light.direct_gain), when the light changes
    changes: bool = False  # global mode's new light is not the estimated one


def _modes(opt, sketch, rgbn, lighting, initial_split):
    """(relit mode, the new light's direction or None); InputError for a combination that cannot run."""
    if initial_split is not None and lighting is None:
        raise InputError("initial_split needs the lighting it was computed under (lighting=)")
    if not sketch.steps and opt.light is None:
        raise InputError("the sketch has no warping steps; draw at least one step (roi and target), "
                         "or give a new light=(azimuth, elevation) to relight only")
    relit_mode = opt.relight and rgbn.has_normals
    new_dir = np.array(opt.light) if opt.light is not None else None
    if opt.light is not None and not relit_mode:
        raise InputError("a new light= relights the picture and needs albedo= and normals=, "
                         "with relight=True")
    return relit_mode, new_dir


def _start_state(run, lighting, initial_split):
    """Light and material (paper section 4), once on the original, and the box state made from the inputs."""
    rgbn, opt, clock = run.rgbn, run.opt, run.clock
    h, w = rgbn.shape
    shaded = np.ascontiguousarray(rgbn.shaded, dtype=np.float32)
    albedo0 = normals0 = mask0 = None
    if run.relit:
        if lighting is None:
            clock.start("light", "estimating light and material from the strokes")
            lighting = estimate_light(rgbn, run.sketch.light, opt)
        elif not isinstance(lighting, Lighting):
            raise InputError(f"lighting must be a rgbnwarp.light.Lighting, got "
                             f"{type(lighting).__name__}")
        albedo0 = np.ascontiguousarray(rgbn.albedo, dtype=np.float32)
        normals0 = np.ascontiguousarray(rgbn.normals, dtype=np.float32)
        mask0 = np.ascontiguousarray(rgbn.mask, dtype=bool)
        if initial_split is not None:
            initial_split = np.asarray(initial_split)
            if initial_split.shape != (h, w, SPLIT_CHANNELS):
                raise InputError(f"initial_split must have shape {(h, w, SPLIT_CHANNELS)} (the "
                                 f"picture's split_residue), got {initial_split.shape}")
    run.lighting = lighting
    # Everything a warp changes lies in a box of the picture (Λ's windows, what the steps
    # read, the fill's and the seam's margins): the state is held over that box only
    # (_WarpState), made there from the inputs -- the residue R = I - shade(ρ, n) and its
    # split (ratios of the model's terms + an additive part, what relights), in one pass --
    # and the outside stays the input's, shared, not copied.
    # A one-step tiled warp relights each block of rows as it is transported, so the
    # residue split (48 B/px) is never held over the box: made again when it is read
    # (_WarpState.transported_split). Later steps and a new light read the state's.
    keep_split = not (opt.tile is not None and len(run.sketch.steps) == 1 and run.new_dir is None)
    opacity = None
    if rgbn.alpha is not None:
        # a picture with an alpha channel is warped and relit premultiplied (docs/rgba.md):
        # a transparent pixel's colour, whatever it holds, is 0 and does not bleed into the
        # bilinear samples, the fill or the soft outline; the outputs are divided back
        opacity = np.ascontiguousarray(rgbn.alpha, dtype=np.float32)
        run.straight = (shaded, albedo0)
        shaded = shaded * opacity[:, :, None]
        if albedo0 is not None:
            albedo0 = albedo0 * opacity[:, :, None]  # (as premultiplied(rgbn) makes them)
    run.state = _WarpState(shaded, albedo0, normals0, mask0, lighting, initial_split, run.relit,
                           keep_split=keep_split, opacity=opacity, straight=run.straight)


def _unshadow_globally(run):
    """Global mode: the state over the whole picture, and the old light's cast shadows taken out of its split."""
    state, lighting, clock = run.state, run.lighting, run.clock
    h, w = run.rgbn.shape
    clock.start("residue", "residue of the shading model")
    state.ensure((0, 0, w, h))
    run.changes = _light_changes(lighting, run.new_dir)
    if run.changes:
        # a pixel in the old light's cast shadow says nothing about how bright it is under
        # the new one; its darkness leaves the direct ratios, and so does their smooth part
        # that no light change alters (carried in full as the direct gain). The steps relight
        # with this split too, but the new light relights every known pixel at the end.
        # (A streamed first step reads the original's split, state.original_split, which
        # does the same. The surface is integrated once: light.visibility remembers it.)
        clock.start("shadows", "cast shadows of the old light")
        normals0, mask0 = state.normals, state.mask
        seen0 = visibility(normals0, mask0, lighting.direction)
        run.gain = direct_gain(*(run.straight or (state.shaded, state.albedo)), normals0, lighting,
                                  mask=mask0, visibility=seen0, saturated=run.rgbn.saturated)  # (straight colours)
        unshadow_split(state.split, seen0, normals=normals0, direct_gain=run.gain)
        state.unshadow = (seen0, run.gain)
        # what the steps relight under the old light is no longer the photo: the first one
        # reads, for its interpolation defect, the render of the split it transports (the
        # photo without the old light's cast shadows), so that the defect is the footprint's
        # mix alone (as the later steps read the relit picture so far)
        src = state.src
        render = np.array(src.color, dtype=np.float32, order="C")
        relight_split(src.albedo, src.normals, state.split, lighting, known=src.known, out=render,
                      direct_gain=run.gain)
        state.src = dataclasses.replace(src, result=render)


def _relight_globally(run):
    """Global mode, after the steps: every known pixel (and each step's soft band) relit under the new light."""
    state, lighting, opt, gain = run.state, run.lighting, run.opt, run.gain
    buf = state.buf
    run.clock.start("relight", "relighting the whole picture under the new light")
    new_lighting = dataclasses.replace(lighting, direction=run.new_dir, diagnostics=None)
    if opt.light_color is not None:  # else the estimated light's colour
        new_lighting = dataclasses.replace(new_lighting, color=np.array(opt.light_color))
    # the known region is relit (the rest of a masked picture is kept); the old light's
    # shadows and rim lights are carried in proportion to how close the new light is, and
    # the new light's cast shadows come from the surface integrated from the normals
    seen = visibility(buf.normals, buf.known, new_lighting.direction) if run.changes else None
    carry = light_change_carry(lighting, new_lighting)
    relight_split(buf.albedo, buf.normals, state.split, new_lighting, known=buf.known,
                     carry=carry, out=buf.result, visibility=seen,
                     direct_gain=gain if run.changes else None)
    _relight_layers(state, new_lighting, carry, seen, gain if run.changes else None)
    return new_lighting


def _report(run, steps_report, new_lighting, t_total):
    """The warp's report: the mode, the image, the lights, each step's entry and the totals."""
    rgbn, opt, state, lighting = run.rgbn, run.opt, run.state, run.lighting
    relit_mode, new_dir = run.relit, run.new_dir
    h, w = rgbn.shape
    gain = run.gain
    min_dets = [s["min_det"] for s in steps_report]
    report = {
        "mode": "global" if new_dir is not None else ("relit" if relit_mode else "color"),
        "new_light_from": run.new_light_from,
        "depth": opt.depth if relit_mode else None,
        "image": {"width": w, "height": h, "known_pixels": int(rgbn.mask.sum()) if relit_mode else 0,
                  "encoding": rgbn.encoding.to_dict(),
                  **({"alpha": True} if rgbn.alpha is not None else {})},
        "lighting": lighting.to_dict() if lighting is not None and relit_mode else None,
        "light_confidence": confidence_summary(lighting) if lighting is not None and relit_mode else None,
        "new_lighting": new_lighting.to_dict() if new_lighting is not None else None,
        "direct_gain": list(gain) if gain is not None else None,
        "steps": steps_report,
        "n_values": int(sum(s["n_values"] for s in steps_report)),
        "n_hermite": int(sum(s["n_hermite"] for s in steps_report)),
        "min_det": float(min(min_dets)) if min_dets else None,
        "folded_pixels": int(sum(s["folded_pixels"] for s in steps_report)),
        "uncovered_pixels": int(state.uncovered.sum()),
        "fill": opt.fill,
        "outline": opt.outline,
        "box": dict(zip(("x", "y", "width", "height"),
                        (state.box[0], state.box[1], state.box[2] - state.box[0],
                         state.box[3] - state.box[1]))),
        "seconds": {k: round(v, 6) for k, v in run.clock.times.items()},
        "seconds_total": round(time.perf_counter() - t_total, 6),
    }
    if report["min_det"] is not None and not math.isfinite(report["min_det"]):
        report["min_det"] = None
    return report


def _relight_layers(state, lighting, carry, seen, gain):
    """Global mode: each step's soft band beyond L relit under the new light as the known
    pixels are (its own transported buffers and split, ``carry``, the cast shadows ``seen``
    of the known pixel nearest to each band pixel, the direct ``gain``) and blended again
    over what lay under it, at the band pixels that no later step wrote over and that are
    not known (those the final relighting has relit)."""
    if not state.layers:
        return
    buf = state.buf
    bw = state.box[2] - state.box[0]
    result = buf.result.reshape(-1, 3)
    known = buf.known.reshape(-1)
    for layer in state.layers:
        b = layer.buffers
        flat = layer.flat(state.origin, bw)
        todo = ~known[flat] & np.all(result[flat] == layer.written, axis=1)
        if not todo.any():
            continue
        vals = layer.result.copy()
        vis = None if seen is None else _nearest_known(seen, buf.known, layer, state.origin)[None]
        relight_split(b["albedo"][None], b["normals"][None], b["split"][None], lighting,
                         known=b["known"][None], carry=carry, out=vals[None], visibility=vis,
                         direct_gain=gain)
        out = layer.composite(vals, layer.under)
        result[flat[todo]] = out[todo]
        layer.release()


def _nearest_known(values, known, layer, origin, pad=8):
    """``values`` ((H, W) over the state's box at ``origin``) at the known pixel nearest to
    each of the layer's band pixels: (n,) (1 where none is near)."""
    from scipy.ndimage import distance_transform_edt

    bx, by = origin
    x0, y0, x1, y1 = (int(layer.cols.min()) - bx, int(layer.rows.min()) - by,
                      int(layer.cols.max()) + 1 - bx, int(layer.rows.max()) + 1 - by)
    h, w = known.shape
    x0, y0, x1, y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
    sub = known[y0:y1, x0:x1]
    if not sub.any():
        return np.ones(len(layer), np.float32)
    iy, ix = distance_transform_edt(~sub, return_distances=False, return_indices=True)
    r, c = layer.rows - by - y0, layer.cols - bx - x0
    return np.ascontiguousarray(values[y0:y1, x0:x1][iy[r, c], ix[r, c]], dtype=np.float32)
