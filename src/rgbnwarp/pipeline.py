"""The whole method end to end: ``warp(rgbn, sketch) -> WarpResult`` (paper sections 3-7).

For every step of the sketch, in order, each deforming the result of the one
before:

1. the step's curves become constraint samples (:func:`rgbnwarp.constraints.build_constraints`);
2. the Hermite–Birkhoff RBF field F is fitted and evaluated, with its analytic
   Jacobian, only over the bounding box of the target region Λ (the rest of the
   picture cannot change), optionally on a coarse grid;
3. colours, albedo and the residue are transported by ``W(x) = x + F(x)``;
   normals are transported as height gradients, ``g(W(x)) · DW(x)``;
4. inside Λ the warped buffers are relit with the estimated light and the
   warped residue split (:func:`rgbnwarp.light.relight_split`: ratios of the
   model's terms plus an additive part, never negative); outside Λ the previous
   picture is kept bit for bit;
5. Γ = Ω − Λ (what the object no longer covers) is filled by inpainting from
   the background side, and the seam mask is extended along L and where W read
   outside the picture.

Step 3 runs as a compiled pass over Λ's pixels only
(:func:`rgbnwarp.compose.warp_relit_step`; :func:`rgbnwarp.transport.warp_step_colors`
in colour-only mode) that reads the previous state and writes straight into the
output pictures, the split is transported beside it
(:func:`rgbnwarp.compose.warp_split_step`), and step 4 is one compiled pass too.

The light and material are estimated once, on the original buffers, from the
sketch's highlight and midtone strokes (or given as ``lighting``); the residue
``R = I − shade(ρ, n)`` (reported) and its split
(:func:`rgbnwarp.light.split_residue`, which relights) are computed once on
the original and transported like colour through every step.

Modes
-----
- *relit* (default): an RGBN image, relit under the estimated light.
- *colour-only*: a plain picture (no albedo/normals) or ``relight=False``:
  the same C¹ field warps the colours only.
- *global*: ``light=(azimuth, elevation)``: the known region (all of it, or
  the mask's) is relit under a new light, with the same material and the
  residue split carried over (:func:`rgbnwarp.light.split_residue`); the
  rest of a masked picture is kept.

Conventions: pixel (x, y) = (column, row), y down; normals in the OpenGL frame;
azimuth from +x toward +y (up) in the image plane, elevation from the image
plane toward the viewer, both in degrees.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import compose as C
from . import transport as D
from .buffers import LINEAR_FLOAT, RGBNImage
from .errors import CurveError, InputError, LightingError

__all__ = ["WarpResult", "warp", "auto_field_step", "light_direction"]


@dataclass
class WarpResult:
    """Everything one warp produces.

    Attributes
    ----------
    result : (H, W, 3) float32
        The final picture, linear.
    color_warp : (H, W, 3) float32
        The plain colour warp of the shaded picture, for comparison.
    warped_albedo, warped_normals, residue : (H, W, 3) float32 or None
        The warped buffers (None in colour-only mode); normals are zero where
        unknown; ``residue`` is the transported R.
    alpha : (H, W) float32
        Seam mask in [0, 1] (along L and where W read outside the picture).
    uncovered : (H, W) bool
        Γ: what the deformed objects no longer cover (filled in ``result``
        unless ``fill="none"``).
    known : (H, W) bool
        Where the warped albedo and normals are known.
    lighting : Lighting or None
        The light and material used for relighting.
    new_lighting : Lighting or None
        The new light of global mode.
    report : dict
        JSON-ready: mode, lighting, per-step sample counts, fit residuals,
        smallest det(DW), folded pixels, grid error, and seconds per stage.
    encoding : ImageEncoding
        The shaded input's encoding (outputs are written the same way).
    residue_split : (H, W, 12) float32 or None
        The transported residue split (:func:`rgbnwarp.light.split_residue`)
        that relit the result (``residue`` is the plain ``I - model``, for
        looking at).
    original : (H, W, 3) float32 or None
        The shaded input itself (not a copy), for comparison.

    In a notebook the result displays itself (:mod:`rgbnwarp.display`):
    input | colour-only | relit | residue, and the report's key figures.
    """

    result: np.ndarray
    color_warp: np.ndarray
    warped_albedo: np.ndarray | None
    warped_normals: np.ndarray | None
    residue: np.ndarray | None
    alpha: np.ndarray
    uncovered: np.ndarray
    known: np.ndarray
    lighting: object = None
    new_lighting: object = None
    report: dict = field(default_factory=dict)
    encoding: object = LINEAR_FLOAT
    residue_split: np.ndarray | None = None
    original: np.ndarray | None = field(default=None, repr=False)

    def _repr_png_(self):
        from .display import warp_result_png
        return warp_result_png(self)

    def _repr_html_(self):
        from .display import warp_result_html
        return warp_result_html(self)


def light_direction(azimuth, elevation):
    """Unit light direction from (azimuth, elevation) in degrees.

    Conventions: OpenGL frame (x right, y up, z toward the viewer); azimuth from
    +x toward +y in the image plane, elevation from the image plane toward the
    viewer (90: light at the camera).
    """
    try:
        az, el = math.radians(float(azimuth)), math.radians(float(elevation))
    except (TypeError, ValueError):
        raise InputError(f"light must be (azimuth, elevation) in degrees, got "
                         f"({azimuth!r}, {elevation!r})") from None
    if not (math.isfinite(az) and math.isfinite(el)):
        raise InputError(f"light azimuth and elevation must be finite numbers of degrees, got "
                         f"({azimuth!r}, {elevation!r})")
    if not -90.0 <= float(elevation) <= 90.0:
        raise InputError(f"light elevation must be a number in [-90, 90] degrees, got {elevation!r}")
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def auto_field_step(n_pixels: int) -> int:
    """Grid step for the field: exact up to 40k pixels, the field's ``COARSE_STEP`` beyond.

    ``COARSE_STEP`` (8) is the field's documented default lattice: Catmull–Rom
    upsampling with exact re-evaluation of the cells that miss by more than
    0.005 px; the error it measured is reported (``max_error_px``).
    """
    from .field import COARSE_STEP

    return 1 if n_pixels <= 40_000 else COARSE_STEP


def _jsonable(value):
    if hasattr(value, "to_dict") and not isinstance(value, type):
        return _jsonable(value.to_dict())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist()) if value.size <= 64 else {
            "shape": list(value.shape), "max_abs": float(np.max(np.abs(value))) if value.size else 0.0}
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else str(v)
    if isinstance(value, (np.integer, int, np.bool_, bool)):
        return value.item() if hasattr(value, "item") else value
    if value is None or isinstance(value, str):
        return value
    return str(value)


def as_rgbn(rgbn):
    """``rgbn`` as an RGBNImage: an RGBNImage itself, or a plain (H, W, 3) picture wrapped as a
    colour-only one; anything else is refused with an InputError naming ``rgbn``."""
    if isinstance(rgbn, RGBNImage):
        return rgbn
    arr = np.asarray(rgbn)
    if arr.ndim == 3 and arr.shape[2] in (1, 3):
        return RGBNImage(None, None, arr)
    raise InputError("rgbn must be an RGBNImage (rgbnwarp.buffers.load_rgbn) or a plain (H, W, 3) "
                     f"picture, got {type(rgbn).__name__} {getattr(arr, 'shape', '')}")


def as_sketch(sketch):
    """``sketch`` as a Sketch: a Sketch itself, or the sketch file at a path."""
    from . import sketch as S

    if isinstance(sketch, (str, Path)):
        return S.load(sketch)
    if not isinstance(sketch, S.Sketch):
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


def _bbox(mask):
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def warp(rgbn, sketch, *, lighting=None, relight=True, fill="telea", field_step=None,
         progress=None, light=None, seam_width=2.0, estimate_options=None,
         curve_options=None, tile=None) -> WarpResult:
    """Warp (and relight) an RGBN image by a sketch.

    Parameters
    ----------
    rgbn : RGBNImage or (H, W, 3) float array
        The buffers (:func:`rgbnwarp.buffers.load_rgbn`); a plain array is a
        picture without albedo and normals (colour-only mode).
    sketch : rgbnwarp.sketch.Sketch or path
        Warping steps (run in order) and optional light strokes.
    lighting : rgbnwarp.light.Lighting, optional
        Light and material to relight with; default: estimated from the
        sketch's strokes.
    relight : bool
        False: colour-only warp even when normals are present.
    fill : {"telea", "ns", "none"}
        How Γ = Ω − Λ is filled.
    field_step : int, optional
        Evaluate the field every ``field_step`` pixels and upsample bicubically
        (1 = exact); default :func:`auto_field_step` of the window size
        (exact up to 40k pixels, ``rgbnwarp.field.COARSE_STEP`` beyond).
    progress : callable, optional
        Called with a short text as each stage starts.
    light : (azimuth, elevation), optional
        Global mode: relight the known region under this new light (degrees);
        pixels outside the mask keep their values.
    seam_width : float
        Width in pixels of the seam mask's fall-off.
    estimate_options : dict, optional
        Extra keyword arguments of :func:`rgbnwarp.light.estimate_lighting`.
    curve_options : dict, optional
        Keyword arguments of :func:`rgbnwarp.constraints.build_constraints`
        (``snap_distance``, ``spacing``, ``fixed_spacing`` in pixels, ``density``);
        by default every length is relative to the step's ROI.
    tile : int, optional
        Evaluate the field tile by tile, tiles of ``tile`` pixels a side, with
        :func:`rgbnwarp.field.tiling.field_on_grid` (needs ``dask``): the same
        displacement and Jacobian to the bit, so the same pictures; only the
        reported grid error comes from the tiles' own error samples. For
        windows of tens of megapixels. None (default): one ``on_grid`` call.

    Returns
    -------
    WarpResult

    Raises
    ------
    InputError, SketchError, CurveError, FieldError, LightingError
        With a message naming the input and the fix.
    """
    from . import constraints as CV
    from . import light as SH
    from . import sketch as S
    from .field import HBRBFField

    t_total = time.perf_counter()
    clock = _Clock(progress)
    rgbn = as_rgbn(rgbn)
    sketch = as_sketch(sketch)
    if fill not in C.FILL_METHODS:
        raise InputError(f"fill must be one of {', '.join(C.FILL_METHODS)}, got {fill!r}")
    if field_step is not None and (int(field_step) != field_step or field_step < 1):
        raise InputError(f"field_step must be a positive integer, got {field_step!r}")
    h, w = rgbn.shape
    S.validate(sketch, (h, w))
    if not sketch.steps and light is None:
        raise InputError("the sketch has no warping steps; draw at least one step (roi and target), "
                         "or give a new light (--light AZIMUTH,ELEVATION; light= in Python) to relight only")

    relit_mode = bool(relight) and rgbn.has_normals
    new_dir = light_direction(*light) if light is not None else None
    if light is not None and not relit_mode:
        raise InputError("a new light (--light / light=) relights the picture and needs albedo and "
                         "normals (--albedo, --normals), with relighting on")

    # -- light and material (paper section 4), once on the original ------------------
    shaded = np.ascontiguousarray(rgbn.shaded, dtype=np.float32)
    if relit_mode:
        if lighting is None:
            strokes = sketch.light
            if strokes is None or not (strokes.highlight or strokes.midtone):
                raise LightingError(
                    "relighting needs the light: draw highlight and midtone strokes in the sketch, "
                    "or pass a lighting file (--lighting, the JSON of 'rgbnwarp estimate-light "
                    "--json'); or warp the colours only (--no-relight / relight=False)")
            clock.start("light", "estimating light and material from the strokes")
            # stroke pixel lists and the known mask read at them: the cost is the strokes'
            hl, mt = SH.stroke_pixels(strokes, (h, w))
            lighting = SH.estimate_lighting(rgbn.albedo, rgbn.normals, shaded, hl, mt, mask=rgbn.mask,
                                            saturated=rgbn.saturated, **(estimate_options or {}))
        elif not isinstance(lighting, SH.Lighting):
            raise InputError(f"lighting must be a rgbnwarp.light.Lighting, got "
                             f"{type(lighting).__name__}")
        clock.start("residue", "residue of the shading model")
        albedo0 = np.ascontiguousarray(rgbn.albedo, dtype=np.float32)
        normals0 = np.ascontiguousarray(rgbn.normals, dtype=np.float32)
        mask0 = np.ascontiguousarray(rgbn.mask, dtype=bool)
        # Step 1 reads the inputs themselves (and the residue) and writes into the outputs,
        # which are the only full-size copies made, all in one pass with the residue; a
        # later step reads a snapshot of the state before it.
        src, buf = D.start(shaded, albedo0, normals0, mask0, lighting)
        color = buf.color
        # the residue split (ratios of the model's terms + an additive part) is what relights
        split = SH.split_residue(shaded, albedo0, normals0, lighting, mask0)
    else:
        src_color, color = shaded, shaded.copy()
    prev_is_color = True  # until the first relit step, result == color
    alpha = np.zeros((h, w), np.float32)
    uncovered = np.zeros((h, w), bool)
    steps_report = []
    build_kwargs = dict(curve_options or {})
    unknown = sorted(set(build_kwargs) - {"snap_distance", "spacing", "fixed_spacing", "density"})
    if unknown:
        raise InputError(f"curve_options: unknown key(s) {', '.join(unknown)}; known: snap_distance, "
                         "spacing, fixed_spacing, density")
    if tile is not None:
        from .field import tiling

    for index, step in enumerate(sketch.steps):
        tag = f"step {index + 1}/{len(sketch.steps)}"
        clock.start("constraints", f"{tag}: curves and constraint samples")
        cons = CV.build_constraints(step, (h, w), step_index=index, **build_kwargs)
        region_full = cons.target_region
        if not region_full.any():
            raise CurveError([f"steps[{index}]: the target region holds no pixel centre; draw a "
                              "larger target curve"])
        clock.start("fit", f"{tag}: fitting the field ({cons.n_values} samples, "
                           f"{cons.n_hermite} Hermite)")
        fixed = cons.fixed if len(cons.fixed) else None
        fld = HBRBFField.fit(cons.points, cons.displacements, fixed)
        x0, y0, x1, y1 = _bbox(region_full)
        win = (y1 - y0, x1 - x0)
        gstep = int(field_step) if field_step is not None else auto_field_step(win[0] * win[1])
        clock.start("field", f"{tag}: evaluating the field on {win[1]}x{win[0]} px (step {gstep}"
                             f"{f', tiles of {tile} px' if tile is not None else ''})")
        if tile is None:
            grid = fld.on_grid(win, gstep, origin=(x0, y0))
        else:
            grid = tiling.field_on_grid(fld, win, gstep, origin=(x0, y0), tile=tile)
        F, J = grid
        region = region_full[y0:y1, x0:x1]

        clock.start("deform", f"{tag}: transporting colours and buffers (Λ only)")
        # one compiled pass over Λ writes every buffer in place: W = x + F, DW = I + DF,
        # det(DW) for the fold-over count (paper section 6)
        if relit_mode:
            if index:
                src = buf.copy()
            outside, min_det, n_folded = D.warp_relit_step(src, buf, F, J, region, origin=(x0, y0),
                                                           prev_is_color=prev_is_color)
            split = D.warp_split_step(split, src.known, F, region, origin=(x0, y0))
            clock.start("relight", f"{tag}: relighting the warped buffers")
            SH.relight_split(buf.albedo, buf.normals, split, lighting, known=buf.known,
                             out=buf.result, region=region, origin=(x0, y0))
            prev_is_color = False
        else:
            if index:
                src_color = color.copy()
            outside, min_det, n_folded = D.warp_step_colors(src_color, color, F, J, region,
                                                            origin=(x0, y0))
        D.fold_warning(min_det, n_folded, stacklevel=2)

        clock.start("compose", f"{tag}: seam mask")
        curves = cons.curves
        # the seam is L (the moving boundary); the fixed arc joins with C¹ continuity. L lies
        # on Λ's boundary, so the window of Λ padded by the fall-off width holds the whole mask.
        pad = int(math.ceil(seam_width)) + 2
        sx0, sy0 = max(x0 - pad, 0), max(y0 - pad, 0)
        sx1, sy1 = min(x1 + pad, w), min(y1 + pad, h)
        out_win = np.zeros((sy1 - sy0, sx1 - sx0), bool)
        out_win[y0 - sy0:y1 - sy0, x0 - sx0:x1 - sx0] = outside  # False off Λ
        seam = C.seam_mask(out_win.shape, [curves.target - (sx0, sy0)], outside=out_win,
                           width=seam_width, closed=bool(curves.closed))
        np.maximum(alpha[sy0:sy1, sx0:sx1], seam, out=alpha[sy0:sy1, sx0:sx1])

        gamma = cons.uncovered  # Γ = Ω − Λ (already without Λ)
        n_gamma = int(np.count_nonzero(gamma))
        clock.start("fill", f"{tag}: filling the uncovered region ({n_gamma} px, {fill})")
        if n_gamma:
            # from the background side only (the object now covers Λ), with its grain
            C.fill_uncovered(color, gamma, fill, out=color, exclude=region_full, seed=index)
            if relit_mode:
                C.fill_uncovered(buf.result, gamma, fill, out=buf.result, exclude=region_full,
                                 seed=index)
                gx0, gy0, gx1, gy1 = _bbox(gamma)
                g_win = (slice(gy0, gy1), slice(gx0, gx1))
                g = gamma[g_win]
                buf.known[g_win][g] = False
                buf.albedo[g_win][g] = 0.0
                buf.residue[g_win][g] = 0.0
                buf.normals[g_win][g] = 0.0
                split[g_win][g] = SH.NEUTRAL_SPLIT
        uncovered &= ~region_full
        uncovered |= gamma
        clock.stop()
        steps_report.append({
            "step": index,
            "closed": bool(curves.closed),
            "fixed_arc": getattr(curves, "fixed_choice", ""),
            "n_values": int(cons.n_values),
            "n_hermite": int(cons.n_hermite),
            "n_samples_on_target": int(len(cons.points)),
            "target_pixels": int(np.count_nonzero(region)),
            "uncovered_pixels": n_gamma,
            "window": {"x": x0, "y": y0, "width": win[1], "height": win[0]},
            "field_step": gstep,
            "field_tile": tile,
            "field_grid_max_error_px": float(getattr(grid, "max_error_px", 0.0)),
            "field_grid_max_jacobian_error": float(getattr(grid, "max_jacobian_error", 0.0)),
            "fit": _jsonable(getattr(fld, "report", None)),
            "min_det": min_det,
            "folded_pixels": n_folded,
            "read_outside_pixels": int(np.count_nonzero(outside)),
            "notes": list(getattr(cons, "notes", [])),
        })

    if relit_mode:
        result, albedo, residue, normals, known = (buf.result, buf.albedo, buf.residue, buf.normals,
                                                   buf.known)
    else:
        result, albedo, residue, normals, known = color, None, None, None, np.zeros((h, w), bool)
    new_lighting = None
    if new_dir is not None:
        clock.start("relight", "relighting the whole picture under the new light")
        new_lighting = dataclasses.replace(lighting, direction=new_dir, diagnostics=None)
        # the known region is relit (the rest of a masked picture is kept); the old light's
        # shadows and rim lights are carried in proportion to how close the new light is
        SH.relight_split(albedo, normals, split, new_lighting, known=known,
                         carry=SH.light_change_carry(lighting, new_lighting), out=result)
    clock.stop()

    min_dets = [s["min_det"] for s in steps_report]
    report = {
        "mode": "global" if new_dir is not None else ("relit" if relit_mode else "color"),
        "image": {"width": w, "height": h, "known_pixels": int(rgbn.mask.sum()) if relit_mode else 0,
                  "encoding": rgbn.encoding.to_dict()},
        "lighting": lighting.to_dict() if lighting is not None and relit_mode else None,
        "new_lighting": new_lighting.to_dict() if new_lighting is not None else None,
        "steps": steps_report,
        "n_values": int(sum(s["n_values"] for s in steps_report)),
        "n_hermite": int(sum(s["n_hermite"] for s in steps_report)),
        "min_det": float(min(min_dets)) if min_dets else None,
        "folded_pixels": int(sum(s["folded_pixels"] for s in steps_report)),
        "uncovered_pixels": int(uncovered.sum()),
        "fill": fill,
        "seconds": {k: round(v, 6) for k, v in clock.times.items()},
        "seconds_total": round(time.perf_counter() - t_total, 6),
    }
    if report["min_det"] is not None and not math.isfinite(report["min_det"]):
        report["min_det"] = None
    return WarpResult(
        result=result, color_warp=color, warped_albedo=albedo, warped_normals=normals,
        residue=residue, alpha=alpha, uncovered=uncovered, known=known,
        lighting=lighting if relit_mode else None, new_lighting=new_lighting,
        report=_jsonable(report), encoding=rgbn.encoding,
        residue_split=split if relit_mode else None, original=shaded)


# -- writing the outputs ---------------------------------------------------------------

OUTPUT_NAMES = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "alpha",
                "uncovered")


#: Every file name :func:`save_result` may write (without ``extra``); an output folder holding
#: anything else is somebody else's and is refused rather than replaced.
OUTPUT_NAMES = frozenset(
    [f"{n}.png" for n in ("result", "color_warp", "alpha", "uncovered", "warped_albedo",
                          "warped_normals", "residue")]
    + [f"{n}.npy" for n in ("result", "color_warp", "alpha", "uncovered", "warped_albedo",
                            "warped_normals", "residue")]
    + ["report.json"])


def save_result(res: WarpResult, out, *, float_arrays=False, normals_y="up", extra=None,
                protect=()):
    """Write a WarpResult's pictures and ``report.json`` into the folder ``out``.

    All files are first written into a staging folder and moved in only when
    every one of them succeeded, so an error leaves no partial output; the
    earlier run's files are replaced all together (stale ones removed), so the
    folder holds exactly this run's files. A folder that holds anything else
    (files not in :data:`OUTPUT_NAMES` or ``extra``, or one of ``protect``) is
    refused before anything is written.

    Parameters
    ----------
    res : WarpResult
    out : str or Path
        Output folder (created when missing).
    float_arrays : bool
        Also write float32 ``.npy`` arrays of every output.
    normals_y : {"up", "down"}
        Frame of the written normal map (``"down"``: DirectX).
    extra : dict, optional
        ``{file name: callable(path)}`` for more files to write the same way
        (the demo's picture, for example).
    protect : sequence of paths
        The run's inputs: refused if the folder's files are one of them (hard
        links included), since replacing them would lose the input.

    Returns
    -------
    dict
        ``{name: Path}`` of every file written.

    Notes
    -----
    ``result``, ``color_warp`` and ``warped_albedo`` use the shaded input's
    encoding and bit depth (float inputs give 16-bit sRGB PNGs);
    ``warped_normals`` is a 16-bit ``(n + 1) / 2`` map (black = unknown);
    ``residue.png`` stores ``0.5 + R`` as 16-bit linear; ``alpha`` and
    ``uncovered`` are 8-bit masks.
    """
    import json

    from . import _atomic
    from . import buffers as B
    from ._atomic import atomic_write_text

    enc = res.encoding
    png = B.ImageEncoding(enc.dtype, enc.colorspace, 3, ".png") if not enc.is_float else enc
    jobs = {
        "result.png": lambda p: B.write_image(p, res.result, png),
        "color_warp.png": lambda p: B.write_image(p, res.color_warp, png),
        "alpha.png": lambda p: B.write_mask(p, res.alpha),
        "uncovered.png": lambda p: B.write_mask(p, res.uncovered),
    }
    if res.warped_albedo is not None:
        jobs["warped_albedo.png"] = lambda p: B.write_image(p, res.warped_albedo, png)
        jobs["warped_normals.png"] = lambda p: B.write_normals(p, res.warped_normals,
                                                               normals_y=normals_y)
        jobs["residue.png"] = lambda p: B.write_image(
            p, 0.5 + res.residue, B.ImageEncoding("uint16", "linear", 3, ".png"))
    if float_arrays:
        arrays = {"result": res.result, "color_warp": res.color_warp,
                  "alpha": res.alpha, "uncovered": res.uncovered.astype(np.float32)}
        if res.warped_albedo is not None:
            arrays.update(warped_albedo=res.warped_albedo, residue=res.residue,
                          warped_normals=res.warped_normals)
        for name, arr in arrays.items():
            jobs[f"{name}.npy"] = (lambda a: lambda p: B.write_image(p, np.asarray(a, np.float32)))(arr)
    for name, fn in (extra or {}).items():
        jobs[name] = fn
    jobs["report.json"] = lambda p: atomic_write_text(p, json.dumps(res.report, indent=2) + "\n")
    return _atomic.publish_files(out, jobs, OUTPUT_NAMES | set(jobs), protect=protect)
