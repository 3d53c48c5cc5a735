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
   picture is kept bit for bit, but for a band ``outline`` px wide beyond L where the
   warped picture reaches, its coverage falling softly to 0 (:mod:`rgbnwarp.compose.outline`:
   the new outline as soft as the photo's own edges);
5. Γ = Ω − Λ (what the object no longer covers) is filled from the background
   around it (:func:`rgbnwarp.compose.fill_uncovered`), the band is blended over it, and
   the seam mask is extended along L and where W read outside the picture.

Step 3 runs as a compiled pass over Λ's pixels only
(:func:`rgbnwarp.transport.warp_relit_step`; :func:`rgbnwarp.transport.warp_step_colors`
in colour-only mode) that reads the previous state and writes straight into the
output pictures and the residue split, and step 4 is one compiled pass too.

Every option of a warp is one :class:`WarpOptions`, built by every front end.

Memory and work are the region's, not the picture's (issue 19): the state a warp carries
(colours, result, albedo, residue, normals, known, the residue split, alpha, Γ) is held
over the box it changes -- Λ's windows, what W reads (:func:`rgbnwarp.transport.read_box`),
the fill's and the seam's margins -- grown as steps need it (``_WarpState``), and the rest
of the picture is the input's own, shared: the result is a :class:`WindowedResult` whose
fields become full arrays only when read, and :func:`save_result` writes the files from
the input's codes with the box's pasted in. The same pictures to the bit as a state over
the whole picture (tests/test_streaming.py). A one-step warp with ``tile`` holds no residue
split at all: each block of rows is relit as soon as it is transported
(:func:`rgbnwarp.streaming.step_tiled`), and ``residue_split`` is made again when read.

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
- *global*: ``light=(azimuth, elevation)`` (or a direction; else the sketch's ``new_light``,
  which the editor's light widget sets): the known region (all of it, or
  the mask's) is relit under a new light (of the estimated light's colour, or
  ``light_color``), with the same material and the residue split carried over
  (:func:`rgbnwarp.light.split_residue`); the rest of a masked picture is kept. The new light casts shadows over the surface
  integrated from the normals (:func:`rgbnwarp.light.visibility`), the old
  light's leave the split (:func:`rgbnwarp.light.unshadow_split`), and the direct
  ratio's light-independent part is carried in full (:func:`rgbnwarp.light.direct_gain`).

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
from ._box import mask_box
from ._jsonsafe import jsonable
from .buffers import LINEAR_FLOAT, RGBNImage
from .errors import CurveError, InputError, LightingError

__all__ = ["WarpOptions", "WarpResult", "warp", "estimate_light", "auto_field_step", "light_direction", "EXACT_PIXELS",
           "WindowedResult", "check_warp_memory", "strokes_give_light", "premultiplied"]

#: Windows of at most this many pixels get the exact field (step 1); larger ones the coarse
#: lattice with refinement (:func:`auto_field_step`).
EXACT_PIXELS = 40_000


@dataclass
class WarpResult:
    """Everything one warp produces.

    Attributes
    ----------
    result : (H, W, 3) float32
        The final picture, linear (straight: not multiplied by ``opacity``).
    color_warp : (H, W, 3) float32
        The plain colour warp of the shaded picture, for comparison.
    warped_albedo, warped_normals, residue : (H, W, 3) float32 or None
        The warped buffers (None in colour-only mode); normals are zero where
        unknown; ``residue`` is the transported R.
    seam : (H, W) float32
        Seam mask in [0, 1] (along L and where W read outside the picture): where the
        composite may break and a user may refine it. Not the picture's transparency
        (that is ``opacity``); written as ``seam.png``.
    uncovered : (H, W) bool
        Γ: what the deformed objects no longer cover (filled in ``result``
        unless ``fill="none"``).
    coverage : (H, W) float32
        How much of each pixel the warped pictures cover (:mod:`rgbnwarp.compose.outline`):
        1 on the target regions, falling to 0 over the soft band beyond each new outline L,
        0 on Γ and where nothing moved; ``result = coverage · layer + (1 − coverage) ·
        under`` along L. The alpha of the new outline for a picture with transparency.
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
        looking at). A one-step warp with ``tile`` relights block by block and
        does not keep it: it is made again (the field evaluated again, the same
        bits) when first read.
    original : (H, W, 3) float32 or None
        The shaded input itself (not a copy), for comparison.
    opacity : (H, W) float32 or None
        The picture's alpha, warped (docs/rgba.md), for an input with an alpha channel
        (:attr:`rgbnwarp.buffers.RGBNImage.alpha`); None for an opaque one. Carried with the
        colours (premultiplied, so that transparent pixels' colours do not bleed), times
        ``coverage`` along the new outline, and Γ's filled like its colours: transparent
        where the background was. ``result``, ``color_warp``, ``warped_albedo`` and
        ``residue`` are straight (divided by it; 0 where it is 0).
    original_opacity : (H, W) float32 or None
        The input's alpha itself (not a copy), beside ``original``.

    In a notebook the result displays itself (:mod:`rgbnwarp.display`):
    input | colour-only | relit | residue, and the report's key figures.

    :func:`warp` returns a :class:`WindowedResult` (a subclass) when it changed only a box
    of the picture: the same fields, made full-size when first read.
    """

    result: np.ndarray
    color_warp: np.ndarray
    warped_albedo: np.ndarray | None
    warped_normals: np.ndarray | None
    residue: np.ndarray | None
    seam: np.ndarray
    uncovered: np.ndarray
    known: np.ndarray
    lighting: object = None
    new_lighting: object = None
    report: dict = field(default_factory=dict)
    encoding: object = LINEAR_FLOAT
    residue_split: np.ndarray | None = None
    original: np.ndarray | None = field(default=None, repr=False)
    coverage: np.ndarray | None = None
    opacity: np.ndarray | None = None
    original_opacity: np.ndarray | None = field(default=None, repr=False)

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
        raise InputError(f"light=({azimuth!r}, {elevation!r}): must be (azimuth, elevation) in "
                         "degrees") from None
    if not (math.isfinite(az) and math.isfinite(el)) or not -90.0 <= float(elevation) <= 90.0:
        raise InputError(f"light=({azimuth!r}, {elevation!r}): azimuth must be a finite number of "
                         "degrees and elevation one in [-90, 90] (azimuth from +x toward +y up, "
                         "elevation toward the viewer), e.g. (30, 45)")
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def auto_field_step(n_pixels: int, exact_pixels: int = EXACT_PIXELS) -> int:
    """Grid step for the field: exact up to ``exact_pixels``, the field's ``COARSE_STEP`` beyond.

    ``COARSE_STEP`` (8) is the field's documented default lattice: Catmull–Rom
    upsampling with exact re-evaluation of the cells that miss by more than
    0.005 px; the error it measured is reported (``max_error_px``).
    """
    from .field import COARSE_STEP

    return 1 if n_pixels <= exact_pixels else COARSE_STEP


def _jsonable(value):
    return jsonable(value, max_array=64)


def as_rgbn(rgbn):
    """``rgbn`` as an RGBNImage: an RGBNImage itself, or a plain (H, W, 3) picture wrapped as a
    colour-only one; anything else is refused with an InputError naming ``rgbn``.

    A plain picture is checked as :class:`rgbnwarp.buffers.RGBNImage` checks every buffer
    (the file readers' rules): linear floats, finite; integer codes are refused with the
    conversion to make (``rgbnwarp.buffers.srgb_to_linear(arr / 255)`` for 8-bit sRGB)."""
    from .buffers import _float_values

    if isinstance(rgbn, RGBNImage):
        return rgbn
    arr = np.asarray(rgbn)
    if arr.ndim == 3 and arr.shape[2] in (1, 3, 4):  # (4: RGBA, straight)
        return RGBNImage(None, None, _float_values("rgbn (a plain picture)", arr))
    raise InputError("rgbn must be an RGBNImage (rgbnwarp.buffers.load_rgbn) or a plain (H, W, 3) "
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


_CURVE_KEYS = ("snap_distance", "spacing", "fixed_spacing", "density")

#: Smallest ``tile`` (pixels a side): each tile evaluates the field over a halo around it,
#: so below this a tile is mostly halo (docs/limits.md).
MIN_TILE = 16
#: Most tiles ``tile`` may cut the picture into: each costs a few milliseconds of its own
#: (its halo, its lattice), so a 1-px tile over a photo would run for hours (docs/limits.md).
MAX_TILES = 16384
#: Largest factor of ``light_color`` per channel: the new light's direct term at 100 times
#: the estimated light's already saturates every pixel it reaches (docs/limits.md).
MAX_LIGHT_COLOR = 100.0
#: Largest ``density`` of the curve processing (as :func:`rgbnwarp.constraints.curve_lengths`).
MAX_DENSITY = 1000.0


def _positive(name, value, *, none=False, integer=False):
    if value is None and none:
        return None
    ok = not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.integer, np.floating))
    if ok:
        ok = math.isfinite(float(value)) and value > 0 and (not integer or float(value).is_integer())
    if not ok:
        kind = "a positive whole number" if integer else "a positive number"
        raise InputError(f"{name}={value!r}: must be {kind}{' or None' if none else ''}")
    return int(value) if integer else float(value)


@dataclass(frozen=True)
class WarpOptions:
    """How a warp runs: the one set of options of :func:`warp`, built by every front end
    (the CLI's ``warp``, ``batch``, ``animate`` and ``edit``, the editor's server, notebooks).

    Every value is checked when the options are made; errors name the parameter
    (``fill='x': ...``), and the command line maps the names to its flags.

    Attributes
    ----------
    relight : bool
        False: warp the colours only, even when albedo and normals are given.
    fill : {"membrane", "telea", "ns", "none"}
        How Γ = Ω − Λ (what the object no longer covers) is filled
        (:func:`rgbnwarp.compose.fill_uncovered`): the background's gradients and texture
        continued (``membrane``, the default), OpenCV inpainting, or not at all.
    outline : float
        How far beyond the new outline L the warped picture reaches, softly (px; 0: the
        hard composite of Λ's pixels; :mod:`rgbnwarp.compose.outline`).
    light : (3,) tuple of float or None
        Global mode: relight the known region under this new light direction (unit, OpenGL
        frame, toward the light). Given as a direction ``(x, y, z)`` or as ``(azimuth,
        elevation)`` in degrees (:func:`light_direction`); stored as the unit direction.
    light_color : (3,) tuple of float or None
        Global mode only: the new light's colour (a factor per channel on its direct term,
        :attr:`rgbnwarp.light.Lighting.color`; not normalised, so (0.5, 0.5, 0.5) halves the
        light). None: the estimated light's colour (white unless the strokes asked for one).
    light_method : {"joint", "paper"}
        How the light is estimated from the strokes (:func:`rgbnwarp.light.estimate_lighting`).
    specular_color : bool
        Also fit a per-channel specular colour.
    fit_light_color : bool or None
        Whether the estimate fits a colour for the light (``light_color`` of
        :func:`rgbnwarp.light.estimate_lighting`): None, where the strokes ask for one; True,
        always; False, a white light.
    field_step : int or None
        Lattice spacing of the field's evaluation (1: exact at every pixel); None:
        :func:`auto_field_step` of each window with ``exact_pixels``.
    field_tol : float or None
        Largest error of the coarse lattice before a cell is evaluated exactly (pixels; see
        :meth:`rgbnwarp.field.HBRBFField.on_grid`); None: no refinement.
    exact_pixels : int
        Windows up to this many pixels get the exact field when ``field_step`` is None.
    seam_width : float
        Fall-off of the seam mask along L, in pixels.
    tile : int or None
        Stream each step tile by tile, tiles of ``tile`` px a side
        (:func:`rgbnwarp.streaming.step_tiled`): field, transport and relighting one tile at
        a time, so the field's memory is the tile's, not the window's; the same pictures to
        the bit (only the reported grid error comes from the tiles' own samples).
    memory_limit : int, str or None
        Bytes the warp may use (``"8G"``; 0 or ``"off"``: no check); None: what the system
        has available. The peak is estimated before any work
        (:func:`rgbnwarp.streaming.check_memory`) and a warp that would not fit is refused
        with a MemoryLimitError saying what fits and which ``tile`` to pass.
    density, spacing, fixed_spacing, snap_distance : float or None
        Curve processing (:func:`rgbnwarp.constraints.build_constraints`, which checks them
        against each step's ROI): sample density relative to the default (in (0, 1000]), or
        explicit pixel lengths; by default every length is relative to the step's ROI.
    depth : {"scale", "keep"}
        How the height changes with the warp when the normals are transported
        (:mod:`rgbnwarp.transport.depth`, docs/depth.md): ``"scale"`` (default), the height
        above the region's base follows the local stretch, det(DW)^(-1/2) (a part grown or
        shrunk uniformly keeps its shape and its shading); ``"keep"``, the paper's rule, the
        height is carried (a stretched part flattens, a squeezed one steepens: right for a
        stretch meant to keep the depth). Relit steps only.

    Bounds (docs/limits.md): what needs no picture is checked here (``tile`` at least
    :data:`MIN_TILE`, ``light_color`` at most :data:`MAX_LIGHT_COLOR` per channel, ``density``
    at most 1000); lengths are checked against the picture by :func:`warp` and
    :func:`check_warp_memory` (``field_step`` and ``seam_width`` at most the picture's longer
    side, ``tile`` cutting it into at most :data:`MAX_TILES` tiles) and against each step's curves by the curve processing (the samples ``spacing``
    and ``fixed_spacing`` ask for, at most :data:`rgbnwarp.constraints.MAX_SAMPLES` a step;
    ``snap_distance`` at most the step's size).

    Examples
    --------
    >>> from rgbnwarp.pipeline import WarpOptions
    >>> WarpOptions(fill="ns", light=(0.0, 0.6, 0.8)).light
    (0.0, 0.6, 0.8)
    >>> [round(v, 3) for v in WarpOptions(light=(90.0, 30.0)).light]  # (azimuth, elevation)
    [0.0, 0.866, 0.5]
    >>> WarpOptions(density=2).curve_options
    {'density': 2.0}
    >>> WarpOptions(fill="smudge")
    Traceback (most recent call last):
    ...
    rgbnwarp.errors.InputError: fill='smudge': must be one of membrane, telea, ns, none
    """

    relight: bool = True
    fill: str = C.DEFAULT_FILL
    outline: float = C.RIM
    light: tuple | None = None
    light_color: tuple | None = None
    light_method: str = "joint"
    specular_color: bool = False
    fit_light_color: bool | None = None
    field_step: int | None = None
    field_tol: float | None = None
    exact_pixels: int = EXACT_PIXELS
    seam_width: float = 2.0
    tile: int | None = None
    memory_limit: object = None
    density: float = 1.0
    spacing: float | None = None
    fixed_spacing: float | None = None
    snap_distance: float | None = None
    depth: str = "scale"

    def __post_init__(self):
        from .field import GRID_TOL
        from .light import METHODS

        def put(name, value):
            object.__setattr__(self, name, value)

        if not isinstance(self.relight, (bool, np.bool_)):
            raise InputError(f"relight={self.relight!r}: must be True or False")
        put("relight", bool(self.relight))
        if self.fill not in C.FILL_METHODS:
            raise InputError(f"fill={self.fill!r}: must be one of {', '.join(C.FILL_METHODS)}")
        if self.light_method not in METHODS:
            raise InputError(f"light_method={self.light_method!r}: must be one of {', '.join(METHODS)}")
        if self.depth not in D.DEPTH_MODES:
            raise InputError(f"depth={self.depth!r}: must be one of {', '.join(D.DEPTH_MODES)} "
                             "(keep: the height is carried; scale: it follows the stretch)")
        put("specular_color", bool(self.specular_color))
        if self.fit_light_color is not None:
            if not isinstance(self.fit_light_color, (bool, np.bool_)):
                raise InputError(f"fit_light_color={self.fit_light_color!r}: must be None (where the "
                                 "strokes ask for a colour), True or False")
            if self.fit_light_color and self.light_method == "paper":
                raise InputError("fit_light_color=True needs light_method='joint'; the paper's "
                                 "estimator has a white light")
            put("fit_light_color", bool(self.fit_light_color))
        if self.light is not None:
            put("light", tuple(float(v) for v in _direction(self.light)))
        if self.light_color is not None:
            if self.light is None:
                raise InputError(f"light_color={self.light_color!r}: colours global mode's new light; "
                                 "give light=(azimuth, elevation) too")
            put("light_color", _light_color(self.light_color))
        put("field_step", _positive("field_step", self.field_step, none=True, integer=True))
        put("field_tol", GRID_TOL if self.field_tol is None else _positive("field_tol", self.field_tol))
        put("exact_pixels", _positive("exact_pixels", self.exact_pixels, integer=True))
        put("seam_width", _positive("seam_width", self.seam_width))
        if not (isinstance(self.outline, (int, float, np.integer, np.floating))
                and not isinstance(self.outline, bool) and math.isfinite(self.outline)
                and 0 <= self.outline <= 16):
            raise InputError(f"outline={self.outline!r}: must be a number of pixels from 0 (a hard "
                             "outline) to 16")
        put("outline", float(self.outline))
        put("tile", _positive("tile", self.tile, none=True, integer=True))
        if self.tile is not None and self.tile < MIN_TILE:
            raise InputError(f"tile={self.tile}: tiles must be at least {MIN_TILE} px a side (each "
                             "tile evaluates the field over a halo around it); 1024 is a good size")
        d = self.density
        if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(float(d)) and 0 < d <= MAX_DENSITY):
            # the curve processing's words (constraints.curve_lengths), here before any work
            raise InputError(f"density: must be a number in (0, {MAX_DENSITY:g}] (a factor on the default "
                             f"number of samples), got {d!r}")
        put("density", float(d))
        for name in ("spacing", "fixed_spacing", "snap_distance"):
            put(name, _positive(name, getattr(self, name), none=True))
        if self.memory_limit is not None:
            from .streaming import parse_size

            put("memory_limit", parse_size(self.memory_limit))

    @property
    def curve_options(self) -> dict:
        """The curve keywords of :func:`rgbnwarp.constraints.build_constraints` that differ
        from the defaults."""
        out = {k: getattr(self, k) for k in ("snap_distance", "spacing", "fixed_spacing")
               if getattr(self, k) is not None}
        if self.density != 1.0:
            out["density"] = self.density
        return out

    def replace(self, **changes) -> "WarpOptions":
        """A copy with some options changed (checked like new ones)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def build(cls, options=None, **changes) -> "WarpOptions":
        """``options`` (a WarpOptions, or None for the defaults) with ``changes``; a
        ``curve_options`` dict is spread into its curve fields."""
        base = cls() if options is None else options
        if not isinstance(base, WarpOptions):
            raise InputError(f"options: expected a rgbnwarp.pipeline.WarpOptions, got "
                             f"{type(base).__name__}")
        curves = changes.pop("curve_options", None) or {}
        unknown = sorted(set(curves) - set(_CURVE_KEYS))
        if unknown:
            raise InputError(f"curve_options: unknown key(s) {', '.join(unknown)}; known: "
                             f"{', '.join(_CURVE_KEYS)}")
        changes.update(curves)
        return dataclasses.replace(base, **changes) if changes else base


def _direction(light):
    """Unit direction from a (3,) direction or (azimuth, elevation) degrees."""
    try:
        values = [float(v) for v in light]
    except (TypeError, ValueError):
        raise InputError(f"light={light!r}: must be (azimuth, elevation) in degrees or a direction "
                         "(x, y, z)") from None
    if len(values) == 2:
        return light_direction(*values)
    v = np.asarray(values, np.float64)
    n = float(np.linalg.norm(v)) if v.shape == (3,) and np.isfinite(v).all() else 0.0
    if n == 0.0:
        raise InputError(f"light={light!r}: must be (azimuth, elevation) in degrees or a direction "
                         "(x, y, z) of three finite numbers, not all zero")
    return v / n


def _light_color(value):
    """(r, g, b) floats, finite, >= 0, not all 0."""
    if isinstance(value, (str, bytes, dict)):  # (iterable, but not three numbers)
        raise InputError(f"light_color={value!r}: must be three numbers (r, g, b)")
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"light_color={value!r}: must be three numbers (r, g, b)") from None
    if len(values) != 3 or not all(math.isfinite(v) and v >= 0 for v in values) or not any(values):
        raise InputError(f"light_color={value!r}: must be three finite numbers (r, g, b) >= 0, "
                         "not all 0")
    if max(values) > MAX_LIGHT_COLOR:
        raise InputError(f"light_color={value!r}: each factor must be at most {MAX_LIGHT_COLOR:g} "
                         "(a factor on the estimated light's direct term; 100 already saturates "
                         "every lit pixel)")
    return values


def strokes_give_light(strokes) -> bool:
    """Whether light strokes are enough to estimate the light from: at least one midtone stroke.

    Highlight strokes are optional (without them the specular term is off,
    :func:`rgbnwarp.light.estimate_lighting`). The one rule of every front end:
    :func:`warp` relights an RGBN image by its sketch's strokes when it holds one (and
    :func:`estimate_light` refuses strokes without), the editor warps the colours only
    until one is drawn.

    Parameters
    ----------
    strokes : rgbnwarp.sketch.LightStrokes or None
    """
    return strokes is not None and len(strokes.midtone) > 0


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
    from . import light as SH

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
    hl, mt = SH.stroke_pixels(strokes, rgbn.shape, per_stroke=True)
    return SH.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=rgbn.mask,
                                saturated=rgbn.saturated, method=opt.light_method,
                                specular_color=opt.specular_color, light_color=opt.fit_light_color,
                                warn=warn)


def _check_lengths(opt, shape):
    """Refuse the options whose pixel lengths a picture of ``shape`` (H, W) cannot hold:
    ``field_step`` and ``seam_width`` at most its longer side (a lattice or a fall-off longer
    than the picture means nothing, and their cost grows with them, not with the picture)."""
    side = max(int(shape[0]), int(shape[1]))
    h, w = int(shape[0]), int(shape[1])
    if opt.field_step is not None and opt.field_step > side:
        raise InputError(f"field_step={opt.field_step}: is larger than the {w}x{h} picture; the "
                         f"lattice's step must be at most {side} px (the default lattice is 8 px)")
    if opt.seam_width > side:
        raise InputError(f"seam_width={opt.seam_width:g}: is wider than the {w}x{h} picture; the "
                         f"seam's fall-off must be at most {side} px (default 2 px)")
    if opt.tile is not None and math.ceil(h / opt.tile) * math.ceil(w / opt.tile) > MAX_TILES:
        least = next(t for t in range(opt.tile, side + 1)
                     if math.ceil(h / t) * math.ceil(w / t) <= MAX_TILES)
        raise InputError(f"tile={opt.tile}: cuts the {w}x{h} picture into more than {MAX_TILES} tiles; "
                         f"use tiles of at least {least} px (1024 is a good size)")


def _guard_memory(rgbn, sketch, relit, tile, memory_limit, light=None, *, shape=None, inputs=None,
                  depth="scale"):
    """Refuse, before any work, a warp whose estimated peak exceeds the memory available
    (:func:`rgbnwarp.streaming.check_memory`); each step's window is bounded by the box of
    its ROI, target and skeleton points, and the box the warp changes by those windows
    padded by ``streaming.BOX_MARGIN`` (the whole picture for a new light). ``shape`` and
    ``inputs`` (bytes) instead of ``rgbn``: the check before the buffers are loaded."""
    from .streaming import BOX_MARGIN, check_memory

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

    For a command-line run: the estimate of :func:`rgbnwarp.streaming.check_memory` plus
    what loading the buffers (:func:`rgbnwarp.buffers.load_rgbn`: float32 RGB per buffer,
    the masks, one file's codes while it is decoded) and writing the outputs
    (:func:`save_result`: the PNG codes of the files written at once) will hold, so that a
    picture too big is refused from the files' headers in one line, not after seconds of
    decoding.

    Parameters
    ----------
    shape : (H, W)
        From the shaded file's header (:func:`rgbnwarp.buffers.header_size`).
    sketch : rgbnwarp.sketch.Sketch or path
    options : WarpOptions, optional
        ``tile``, ``memory_limit``, ``light`` and ``relight`` are used.
    relit : bool
        Albedo and normals are given (with ``options.relight``: a relit warp).

    Returns
    -------
    dict
        :func:`rgbnwarp.streaming.check_memory`'s estimate.

    Raises
    ------
    rgbnwarp.streaming.MemoryLimitError
    """
    from .streaming import LOAD_BYTES_PER_PIXEL, SAVE_BYTES_PER_PIXEL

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
    from . import light as SH

    new = SH.Lighting(lighting.ambient, new_dir, lighting.intensity)
    return SH.light_change_carry(lighting, new) != (1.0, 1.0)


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
        import warnings

        from .errors import RGBNWarpWarning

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
        The buffers (:func:`rgbnwarp.buffers.load_rgbn`); a plain array is a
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
    >>> from rgbnwarp.demo import demo_sketch, render_scene
    >>> scene, _ = render_scene((120, 160))
    >>> res = warp(scene, demo_sketch((120, 160)), fill="ns")
    >>> res.report["mode"], res.result.shape, res.report["folded_pixels"]
    ('relit', (120, 160, 3), 0)
    """
    from . import light as SH
    from . import sketch as S

    t_total = time.perf_counter()
    opt = WarpOptions.build(options, **changes)
    fill, tile = opt.fill, opt.tile
    clock = _Clock(progress)
    rgbn = as_rgbn(rgbn)
    sketch = as_sketch(sketch)
    h, w = rgbn.shape
    S.validate(sketch, (h, w))
    _check_lengths(opt, (h, w))
    opt, new_light_from = _sketch_new_light(opt, sketch, rgbn)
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

    _guard_memory(rgbn, sketch, relit_mode, tile, opt.memory_limit, opt.light,
                  depth=opt.depth)  # before any work
    gain = None  # global mode's direct gain (light.direct_gain), when the light changes
    changes = False  # global mode's new light is not the estimated one

    # -- light and material (paper section 4), once on the original ------------------
    shaded = np.ascontiguousarray(rgbn.shaded, dtype=np.float32)
    albedo0 = normals0 = mask0 = None
    if relit_mode:
        if lighting is None:
            clock.start("light", "estimating light and material from the strokes")
            lighting = estimate_light(rgbn, sketch.light, opt)
        elif not isinstance(lighting, SH.Lighting):
            raise InputError(f"lighting must be a rgbnwarp.light.Lighting, got "
                             f"{type(lighting).__name__}")
        albedo0 = np.ascontiguousarray(rgbn.albedo, dtype=np.float32)
        normals0 = np.ascontiguousarray(rgbn.normals, dtype=np.float32)
        mask0 = np.ascontiguousarray(rgbn.mask, dtype=bool)
        if initial_split is not None:
            initial_split = np.asarray(initial_split)
            if initial_split.shape != (h, w, SH.SPLIT_CHANNELS):
                raise InputError(f"initial_split must have shape {(h, w, SH.SPLIT_CHANNELS)} (the "
                                 f"picture's split_residue), got {initial_split.shape}")
    # Everything a warp changes lies in a box of the picture (Λ's windows, what the steps
    # read, the fill's and the seam's margins): the state is held over that box only
    # (_WarpState), made there from the inputs -- the residue R = I - shade(ρ, n) and its
    # split (ratios of the model's terms + an additive part, what relights), in one pass --
    # and the outside stays the input's, shared, not copied.
    # A one-step tiled warp relights each block of rows as it is transported, so the
    # residue split (48 B/px) is never held over the box: made again when it is read
    # (_WarpState.transported_split). Later steps and a new light read the state's.
    keep_split = not (tile is not None and len(sketch.steps) == 1 and new_dir is None)
    straight = opacity = None
    if rgbn.alpha is not None:
        # a picture with an alpha channel is warped and relit premultiplied (docs/rgba.md):
        # a transparent pixel's colour, whatever it holds, is 0 and does not bleed into the
        # bilinear samples, the fill or the soft outline; the outputs are divided back
        opacity = np.ascontiguousarray(rgbn.alpha, dtype=np.float32)
        straight = (shaded, albedo0)
        shaded = shaded * opacity[:, :, None]
        if albedo0 is not None:
            albedo0 = albedo0 * opacity[:, :, None]  # (as premultiplied(rgbn) makes them)
    state = _WarpState(shaded, albedo0, normals0, mask0, lighting, initial_split, relit_mode,
                       keep_split=keep_split, opacity=opacity, straight=straight)
    if new_dir is not None:  # global mode relights every known pixel: the box is the picture
        clock.start("residue", "residue of the shading model")
        state.ensure((0, 0, w, h))
        changes = _light_changes(lighting, new_dir)
        if changes:
            # a pixel in the old light's cast shadow says nothing about how bright it is under
            # the new one; its darkness leaves the direct ratios, and so does their smooth part
            # that no light change alters (carried in full as the direct gain). The steps relight
            # with this split too, but the new light relights every known pixel at the end.
            # (A streamed first step reads the original's split, state.original_split, which
            # does the same. The surface is integrated once: light.visibility remembers it.)
            clock.start("shadows", "cast shadows of the old light")
            seen0 = SH.visibility(normals0, mask0, lighting.direction)
            gain = SH.direct_gain(*(straight or (shaded, albedo0)), normals0, lighting, mask=mask0,
                                  visibility=seen0, saturated=rgbn.saturated)  # (straight colours)
            SH.unshadow_split(state.split, seen0, normals=normals0, direct_gain=gain)
            state.unshadow = (seen0, gain)
    prev_is_color = True  # until the first relit step, result == color
    steps_report = []
    fill_pad = C.fill_margin(fill)
    seam_pad = int(math.ceil(opt.seam_width)) + 2

    for index, step in enumerate(sketch.steps):
        tag = f"step {index + 1}/{len(sketch.steps)}"
        geo = _step_geometry(step, index, tag, (h, w), opt, clock, seam_pad, fill_pad, relit_mode,
                             opacity=straight is not None)
        if new_dir is not None and geo.layer is not None:
            geo.layer.buffers = {}  # (its buffers kept: the new light relights it at the end)
        moved = _step_transport(state, geo, index, tag, opt, clock, relit_mode, lighting,
                                prev_is_color)
        prev_is_color = moved.prev_is_color
        D.fold_warning(moved.min_det, moved.n_folded, stacklevel=2)
        n_gamma = _step_compose(state, geo, moved.outside, index, tag, opt, clock, relit_mode,
                                seam_pad)
        steps_report.append(_step_report(index, geo, moved, n_gamma, tile))
        del geo, moved
    state.src = state.src_color = None  # what the steps read is not kept with the result

    new_lighting = None
    if new_dir is not None:
        buf = state.buf
        clock.start("relight", "relighting the whole picture under the new light")
        new_lighting = dataclasses.replace(lighting, direction=new_dir, diagnostics=None)
        if opt.light_color is not None:  # else the estimated light's colour
            new_lighting = dataclasses.replace(new_lighting, color=np.array(opt.light_color))
        # the known region is relit (the rest of a masked picture is kept); the old light's
        # shadows and rim lights are carried in proportion to how close the new light is, and
        # the new light's cast shadows come from the surface integrated from the normals
        seen = SH.visibility(buf.normals, buf.known, new_lighting.direction) if changes else None
        carry = SH.light_change_carry(lighting, new_lighting)
        SH.relight_split(buf.albedo, buf.normals, state.split, new_lighting, known=buf.known,
                         carry=carry, out=buf.result, visibility=seen,
                         direct_gain=gain if changes else None)
        _relight_layers(state, new_lighting, carry, seen, gain if changes else None)
    clock.stop()

    min_dets = [s["min_det"] for s in steps_report]
    report = {
        "mode": "global" if new_dir is not None else ("relit" if relit_mode else "color"),
        "new_light_from": new_light_from,
        "depth": opt.depth if relit_mode else None,
        "image": {"width": w, "height": h, "known_pixels": int(rgbn.mask.sum()) if relit_mode else 0,
                  "encoding": rgbn.encoding.to_dict(),
                  **({"alpha": True} if rgbn.alpha is not None else {})},
        "lighting": lighting.to_dict() if lighting is not None and relit_mode else None,
        "light_confidence": SH.confidence_summary(lighting) if lighting is not None and relit_mode else None,
        "new_lighting": new_lighting.to_dict() if new_lighting is not None else None,
        "direct_gain": list(gain) if gain is not None else None,
        "steps": steps_report,
        "n_values": int(sum(s["n_values"] for s in steps_report)),
        "n_hermite": int(sum(s["n_hermite"] for s in steps_report)),
        "min_det": float(min(min_dets)) if min_dets else None,
        "folded_pixels": int(sum(s["folded_pixels"] for s in steps_report)),
        "uncovered_pixels": int(state.uncovered.sum()),
        "fill": fill,
        "outline": opt.outline,
        "box": dict(zip(("x", "y", "width", "height"),
                        (state.box[0], state.box[1], state.box[2] - state.box[0],
                         state.box[3] - state.box[1]))),
        "seconds": {k: round(v, 6) for k, v in clock.times.items()},
        "seconds_total": round(time.perf_counter() - t_total, 6),
    }
    if report["min_det"] is not None and not math.isfinite(report["min_det"]):
        report["min_det"] = None
    return _result(state, rgbn, lighting if relit_mode else None, new_lighting, _jsonable(report))


# -- one warping step (paper sections 5-7), as warp() runs it ---------------------------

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


def _step_geometry(step, index, tag, shape, opt, clock, seam_pad, fill_pad, relit=False,
                   opacity=False):
    """Constraints (paper section 5.1), the fitted field (5.2), the field's window (Λ and the
    soft band beyond L) and the box the step writes, blends and fills (what it reads is added
    once the field is known)."""
    from . import constraints as CV
    from .field import HBRBFField

    h, w = shape
    clock.start("constraints", f"{tag}: curves and constraint samples")
    cons = CV.build_constraints(step, (h, w), step_index=index, **opt.curve_options)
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


def _step_transport(state, geo, index, tag, opt, clock, relit_mode, lighting, prev_is_color):
    """The field over Λ's window, the state grown to hold what the step reads, and the
    transport of every buffer (paper section 6) with the relighting of Λ (section 7)."""
    from . import light as SH

    h, w = state.shape
    x0, y0 = geo.window[:2]
    win, gstep, region, tile = geo.win, geo.gstep, geo.region, opt.tile
    need = geo.need
    state.step = index
    scale = relit_mode and opt.depth == "scale"  # the scale depth model needs F's Hessian
    grid = None
    if tile is None:
        clock.start("field", f"{tag}: evaluating the field on {win[1]}x{win[0]} px "
                             f"(step {gstep})")
        grid = geo.fld.on_grid(win, gstep, origin=(x0, y0), tol=opt.field_tol)
        F, J = grid
        reads = region if geo.layer is None else region | geo.layer.band
        need = _union(need, D.read_box(F, reads, origin=(x0, y0), image_shape=(h, w)))
    if index:  # a later step reads a snapshot of the state before it (taken below)
        state.src = state.src_color = state.ta_src = None
    if state.box is None or not _inside(need, state.box):
        clock.start("residue", f"{tag}: residue of the shading model over the step's box")
        state.ensure(need)
    if index:
        state.snapshot()
    height = None
    if scale:
        clock.start("height", f"{tag}: the surface's height for the scale depth model")
        height = _step_height(state, geo)
    bx, by = state.origin
    box_kw = {"box_origin": (bx, by), "image_shape": (h, w)}
    if tile is not None:
        from .streaming import step_tiled

        # streamed: field, transport and relighting one tile at a time, the same bits
        # (rgbnwarp.streaming); the field never exists for the whole window
        clock.start("field+deform", f"{tag}: field, transport and relighting of "
                                    f"{win[1]}x{win[0]} px in tiles of {tile} px (step {gstep})")
        outside, min_det, n_folded, err_f, err_j = step_tiled(
            geo.fld, win, gstep, (x0, y0), tile, region, relit=relit_mode,
            prev_is_color=prev_is_color, lighting=lighting, tol=opt.field_tol, state=state,
            height=height, layer=geo.layer)
        if relit_mode and state.split is None:  # how to make the split when it is read
            state.split_recipe = (geo.fld, win, gstep, (x0, y0), tile, region.copy(),
                                  opt.field_tol, False)  # (Λ's window, not the picture's mask)
        return _StepMotion(outside, min_det, n_folded, (err_f, err_j),
                           prev_is_color and not relit_mode, _depth_report(height))
    grid_errors = (grid.max_error_px, grid.max_jacobian_error)
    layer = geo.layer
    band = held = None
    if layer is not None:
        from .streaming import band_hold

        # the soft band beyond L is transported (and relit) in Λ's pass, not counted in its
        # folds; its values are then taken into the layer and the state put back there
        band, held = layer.band, band_hold(state, layer, relit_mode)
    clock.start("deform", f"{tag}: transporting colours and buffers (Λ only)")
    if state.ta is not None:  # the picture's alpha, bilinear like the (premultiplied) colours
        _transport_opacity(state, layer, band, F, J, region, (x0, y0), box_kw)
    # one compiled pass over Λ writes every buffer in place: W = x + F, DW = I + DF,
    # det(DW) for the fold-over count (paper section 6)
    if not relit_mode:
        outside, min_det, n_folded = D.warp_step_colors(state.src_color, state.color, F, J,
                                                        region, origin=(x0, y0), band=band,
                                                        **box_kw)
        _band_take(state, layer, held, False, clock, tag)
        return _StepMotion(outside, min_det, n_folded, grid_errors, prev_is_color)
    # (the residue split is transported in the same pass, in place)
    outside, min_det, n_folded = D.warp_relit_step(state.src, state.buf, F, J, region,
                                                   origin=(x0, y0), prev_is_color=prev_is_color,
                                                   split=state.split, band=band,
                                                   height=height, **box_kw)
    depth = _depth_report(height)
    del F, J, grid
    clock.start("relight", f"{tag}: relighting the warped buffers")
    buf = state.buf
    SH.relight_split(buf.albedo, buf.normals, state.split, lighting, known=buf.known,
                     out=buf.result, region=region if band is None else region | band,
                     origin=(x0 - bx, y0 - by))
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
    D.warp_step_colors(state.ta_src, state.ta, F, J, region, origin=origin, band=band, **box_kw)
    if band is not None:
        layer.opacity[:] = ta[flat]
        ta[flat] = kept


def _step_height(state, geo):
    """The relief the scale depth model reads in this step (:func:`rgbnwarp.transport.source_height`):
    the step's source normals (the state before it) over Ω's padded box, the base along Ω's
    boundary and the fixed arc. The box is Ω's, not the state's, so a tiled step reads the
    same relief."""
    box = D.height_box(geo.cons.source_region, state.shape)
    if box is None:
        return None
    normals, known = state.source_normals(box)
    height = D.source_height(normals, known, np.ascontiguousarray(_crop(geo.cons.source_region, box)),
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
    from .streaming import band_take

    clock.start("outline", f"{tag}: the warped band beyond L ({len(layer)} px)")
    band_take(state, layer, held, relit)


def _step_compose(state, geo, outside, index, tag, opt, clock, relit_mode, seam_pad):
    """The seam's blend weights (paper section 5.3) and Γ's fill; returns Γ's pixel count."""
    from . import light as SH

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
                state.split[g_win][g] = SH.NEUTRAL_SPLIT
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
            from .compose.object_band import blend_object_band, object_band_pixels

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


def _relight_layers(state, lighting, carry, seen, gain):
    """Global mode: each step's soft band beyond L relit under the new light as the known
    pixels are (its own transported buffers and split, ``carry``, the cast shadows ``seen``
    of the known pixel nearest to each band pixel, the direct ``gain``) and blended again
    over what lay under it, at the band pixels that no later step wrote over and that are
    not known (those the final relighting has relit)."""
    from . import light as SH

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
        SH.relight_split(b["albedo"][None], b["normals"][None], b["split"][None], lighting,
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


def _step_report(index, geo, moved, n_gamma, tile):
    """The step's entry of the warp's report."""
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


# -- the warp's state over a box of the picture -----------------------------------------

def _union(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))


def _pad_box(box, pad, shape):
    h, w = shape
    return (max(box[0] - pad, 0), max(box[1] - pad, 0), min(box[2] + pad, w), min(box[3] + pad, h))


def _inside(inner, outer):
    return (outer is not None and inner[0] >= outer[0] and inner[1] >= outer[1]
            and inner[2] <= outer[2] and inner[3] <= outer[3])


def _crop(a, box):
    return a[box[1]:box[3], box[0]:box[2]]


class _WarpState:
    """What a warp changes, held over a box of the picture that grows as steps need it.

    Outside ``box`` every buffer is the input's own (colour and result the shaded picture,
    albedo, normals and known the inputs, the residue and its split those of the original,
    alpha 0, nothing uncovered), so only the box is stored: the memory and the work are
    the region's, not the picture's. Everything per pixel (the residue, its split, the
    relighting) gives the same bits on a box as on the picture; the transport reads the
    box with the picture's coordinates (``box_origin``/``image_shape`` of
    :func:`rgbnwarp.transport.warp_relit_step`); the box holds every pixel a step reads
    (:func:`rgbnwarp.transport.read_box`), writes, fills and blends.
    """

    def __init__(self, shaded, albedo, normals, mask, lighting, initial_split, relit, *,
                 keep_split=True, opacity=None, straight=None):
        self.shaded, self.albedo, self.normals, self.mask = shaded, albedo, normals, mask
        # a picture with an alpha channel: ``shaded`` and ``albedo`` are premultiplied,
        # ``straight`` the inputs' own (shaded, albedo); ``ta`` the alpha over the box,
        # (h, w, 1), transported and filled like the colours, ``ta_src`` what a step reads
        self.opacity = opacity
        self.original_shaded, self.original_albedo = straight if straight is not None else (shaded, albedo)
        self.ta = self.ta_src = None
        self.lighting, self.initial_split, self.relit = lighting, initial_split, relit
        # False: the residue split is not held (``split`` None; a one-step tiled warp relights
        # block by block); ``split_recipe`` says how transported_split makes it again
        self.keep_split = keep_split
        self.split_recipe = None
        self.split_patches = []  # (rows, cols, split) of blended band pixels (compose.object_band)
        self.shape = shaded.shape[:2]
        self.box = None
        self.src = self.buf = self.split = self.src_color = self.color = None
        self.seam = self.uncovered = self.coverage = None
        self.step = 0  # index of the step running (0: src is the original itself)
        self.unshadow = None  # (old light's visibility, direct gain) the original split is taken by
        self.layers = []  # global mode: each step's soft band, relit under the new light at the end

    @property
    def origin(self):
        return self.box[0], self.box[1]

    def original(self, box):
        """(src, out, split) of the original picture over ``box``: relit, ``out`` holds
        copies (:func:`rgbnwarp.transport.start`); colour only, (src, copy, None)."""
        from . import light as SH

        # the inputs' crops are views (read only): the box's copies are the outputs' alone
        sh = _crop(self.shaded, box)
        if not self.relit:
            return sh, np.array(sh, order="C"), None
        al, nr, mk = (_crop(a, box) for a in (self.albedo, self.normals, self.mask))
        if not self.keep_split:
            split = None
            src, out = D.start(sh, al, nr, mk, self.lighting)
        elif self.initial_split is None:
            split = np.empty(sh.shape[:2] + (SH.SPLIT_CHANNELS,), np.float32)
            src, out = D.start(sh, al, nr, mk, self.lighting, split=split)
        else:
            split = np.array(_crop(self.initial_split, box), dtype=np.float32, order="C")
            src, out = D.start(sh, al, nr, mk, self.lighting)
        return src, out, split

    def original_split(self, box):
        """(split, known as float32) of the original over ``box``: what the first step reads
        (:func:`rgbnwarp.light.split_residue`, the values the state starts from)."""
        from . import light as SH

        known = np.ascontiguousarray(_crop(self.mask, box), dtype=np.float32)
        if self.initial_split is not None:
            split = np.array(_crop(self.initial_split, box), dtype=np.float32, order="C")
        else:
            split = SH.split_residue(*(_crop(a, box) for a in (self.shaded, self.albedo, self.normals)),
                                     self.lighting, mask=_crop(self.mask, box))
        if self.unshadow is not None:  # global mode under a changed light (see warp)
            seen, gain = self.unshadow
            SH.unshadow_split(split, _crop(seen, box), normals=_crop(self.normals, box), direct_gain=gain)
        return split, known

    def source_normals(self, box):
        """(normals, known) over ``box`` as the running step reads them: the state it reads
        (``src``) inside the state's box, the input's outside it (where no step changed a
        thing). Copies."""
        normals = np.array(_crop(self.normals, box), dtype=np.float32, order="C")
        known = np.array(_crop(self.mask, box), dtype=bool, order="C")
        ob = self.box
        if self.src is not None and ob is not None:
            ov = (max(box[0], ob[0]), max(box[1], ob[1]), min(box[2], ob[2]), min(box[3], ob[3]))
            if ov[0] < ov[2] and ov[1] < ov[3]:
                dst = (ov[0] - box[0], ov[1] - box[1], ov[2] - box[0], ov[3] - box[1])
                src = (ov[0] - ob[0], ov[1] - ob[1], ov[2] - ob[0], ov[3] - ob[1])
                _crop(normals, dst)[...] = _crop(self.src.normals, src)
                _crop(known, dst)[...] = _crop(self.src.known, src)
        return normals, known

    def residue_rows(self, r0, r1):
        """The original's residue on rows r0:r1 (what the state holds outside the box)."""
        from . import light as SH

        rows = slice(r0, r1)
        res = SH.residue(self.shaded[rows], self.albedo[rows], self.normals[rows], self.lighting)
        np.copyto(res, 0.0, where=~self.mask[rows, :, None])  # exactly 0 where unknown
        return res

    def ensure(self, need):
        """Grow the box to hold ``need`` = (x0, y0, x1, y1); the state outside the old box is
        the original's, so the new part is made from the inputs and the old box pasted in."""
        if _inside(need, self.box):
            return False
        new = _union(self.box, need)
        old, ob = self, self.box
        src0, buf, split = self.original(new)
        seam = np.zeros((new[3] - new[1], new[2] - new[0]), np.float32)
        uncovered = np.zeros(seam.shape, bool)
        coverage = np.zeros(seam.shape, np.float32)

        def paste(dst, a):
            _crop(dst, (ob[0] - new[0], ob[1] - new[1], ob[2] - new[0], ob[3] - new[1]))[...] = a

        def paste_state(dst, state):
            if self.relit:
                for name in D.RelitBuffers.__dataclass_fields__:
                    paste(getattr(dst, name), getattr(state, name))
            else:
                paste(dst, state)

        if ob is None or self.step == 0:
            src = src0
        elif (old.src if self.relit else old.src_color) is None:
            src = None  # a snapshot is taken next (snapshot())
        else:
            # a later step's snapshot of the state before it, grown the same way: outside the
            # old box it is the original's, which the new outputs hold before the old box is
            # pasted into them
            src = buf.copy()
        ta = ta_src = None
        if self.opacity is not None:
            ta = np.array(_crop(self.opacity, new)[:, :, None], dtype=np.float32, order="C")
            if ob is None or self.step == 0:
                ta_src = _crop(self.opacity, new)[:, :, None]  # (a view: read only)
            elif old.ta_src is not None:
                ta_src = ta.copy()  # (the state before the step, pasted below)
        if ob is not None:
            if ta is not None:
                paste(ta, old.ta)
                if ta_src is not None and self.step > 0:
                    paste(ta_src, old.ta_src)
            paste(seam, old.seam)
            paste(uncovered, old.uncovered)
            paste(coverage, old.coverage)
            paste_state(buf, old.buf if self.relit else old.color)
            if self.relit and split is not None:
                paste(split, old.split)
            if src is not None and src is not src0:
                paste_state(src, old.src if self.relit else old.src_color)
        self.box, self.seam, self.uncovered, self.coverage = new, seam, uncovered, coverage
        self.ta, self.ta_src = ta, ta_src
        if self.relit:
            self.src, self.buf, self.split, self.color = src, buf, split, buf.color
        else:
            self.src_color, self.color = src, buf
        return True

    def transported_split(self):
        """The residue split over the box after the warp, for a state that did not hold it
        (a one-step tiled warp): the original's, transported over Λ
        (:func:`rgbnwarp.streaming.first_step_split`, the field evaluated again) and neutral
        on Γ, as the pipeline's fill leaves it -- the bits of the split the state would hold."""
        from . import light as SH
        from .streaming import first_step_split

        if self.split is not None:
            return self.split
        fld, win, gstep, origin, tile, region, tol, hessian = self.split_recipe
        split = first_step_split(fld, win, gstep, origin, tile, region, state=self, tol=tol,
                                 hessian=hessian)
        split[self.uncovered] = SH.NEUTRAL_SPLIT  # one step: what is uncovered is its Γ
        bx, by = self.origin
        for rows, cols, values in self.split_patches:  # the band blended over the object
            split[rows - by, cols - bx] = values
        return split

    def snapshot(self):
        """A later step reads a copy of the state before it."""
        if self.relit:
            self.src = self.buf.copy()
        else:
            self.src_color = self.color.copy()
        if self.ta is not None:
            self.ta_src = self.ta.copy()


class _Lazy:
    """A WarpResult field held as the input's picture with the warp's box pasted in,
    made into a full array only when it is read (then kept)."""

    def __init__(self, name):
        self.name = name

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        d = obj.__dict__
        if self.name not in d:
            d[self.name] = obj._materialise(self.name)
        return d[self.name]

    def __set__(self, obj, value):
        if value is not _PENDING:
            obj.__dict__[self.name] = value


_PENDING = object()
_LAZY_FIELDS = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                "uncovered", "known", "residue_split", "coverage", "opacity")


class WindowedResult(WarpResult):
    """A :class:`WarpResult` whose pictures are held as the input plus the box the warp
    changed (``report["box"]``): every field reads as the full array (made on first use,
    then kept), and :func:`save_result` writes the files straight from the input and the
    box, so a small region on a big picture costs memory in proportion to the region.
    """

    def __init__(self, state=None, rgbn=None, lighting=None, new_lighting=None, report=None,
                 **fields):
        if fields:  # dataclasses.replace(): every field given, as a plain WarpResult's
            self._state = None
            super().__init__(lighting=lighting, new_lighting=new_lighting, report=report, **fields)
            return
        self._state = state
        relit = state.relit
        super().__init__(
            result=_PENDING, color_warp=_PENDING,
            warped_albedo=_PENDING if relit else None, warped_normals=_PENDING if relit else None,
            residue=_PENDING if relit else None, seam=_PENDING, uncovered=_PENDING,
            known=_PENDING, lighting=lighting, new_lighting=new_lighting, report=report,
            encoding=rgbn.encoding, residue_split=_PENDING if relit else None,
            original=state.original_shaded, coverage=_PENDING,
            opacity=_PENDING if state.opacity is not None else None,
            original_opacity=state.opacity)

    def pending(self, name):
        """True while field ``name`` is still held as input + box (not made full yet)."""
        return name in _LAZY_FIELDS and name not in self.__dict__

    def parts(self, name):
        """``(outside, box, window)`` of a pending field: the full-size picture outside the
        box (an input array, None for zeros, or a callable ``rows(r0, r1)`` for the
        original's residue and split, made band by band), the box (x0, y0, x1, y1), and
        the window's values."""
        s = self._state
        relit = s.relit
        win = {"result": s.buf.result if relit else s.color, "color_warp": s.color,
               "seam": s.seam, "uncovered": s.uncovered, "coverage": s.coverage,
               "known": s.buf.known if relit else np.zeros(s.seam.shape, bool)}
        base = {"result": s.shaded, "color_warp": s.shaded, "seam": None, "uncovered": None,
                "coverage": None, "known": s.mask if relit else None}
        if relit:
            win.update(warped_albedo=s.buf.albedo, warped_normals=s.buf.normals,
                       residue=s.buf.residue)
            if name == "residue_split":  # made now when the state does not hold it
                win["residue_split"] = s.transported_split()
            base.update(warped_albedo=s.albedo, warped_normals=s.normals,
                        residue=s.residue_rows,
                        residue_split=(s.initial_split if s.initial_split is not None else
                                       (lambda r0, r1: s.original_split((0, r0, s.shape[1], r1))[0])))
        if s.opacity is not None:
            return _straight_parts(s, name, base[name], win[name]) if name != "opacity" else (
                s.opacity, s.box, s.ta[:, :, 0])
        return base[name], s.box, win[name]

    def _materialise(self, name):
        outside, box, window = self.parts(name)
        h, w = self._state.shape
        full = np.zeros((h, w) + window.shape[2:], window.dtype)
        if callable(outside):
            for r0 in range(0, h, _BAND):
                r1 = min(r0 + _BAND, h)
                full[r0:r1] = outside(r0, r1)
        elif outside is not None:
            full[...] = outside
        _crop(full, box)[...] = window
        return full


for _n in _LAZY_FIELDS:
    setattr(WindowedResult, _n, _Lazy(_n))
del _n

_BAND = 64  # rows of the original's residue and split made at a time


class _SplitOnRead(WarpResult):
    """A WarpResult of the whole picture whose ``residue_split`` is made when first read
    (a one-step tiled warp does not hold it: :meth:`_WarpState.transported_split`)."""

    def __init__(self, state=None, **fields):
        self._state = state
        if state is None:  # dataclasses.replace(): every field given
            super().__init__(**fields)
            return
        super().__init__(residue_split=_PENDING, **fields)

    def _materialise(self, name):
        return self._state.transported_split()


_SplitOnRead.residue_split = _Lazy("residue_split")


def _result(state, rgbn, lighting, new_lighting, report):
    """The WarpResult of a warp's state: plain full arrays when the box is the picture,
    else a WindowedResult (the input plus the box)."""
    h, w = state.shape
    if state.box != (0, 0, w, h):
        return WindowedResult(state, rgbn, lighting, new_lighting, report)
    relit = state.relit
    buf = state.buf
    fields = dict(
        result=buf.result if relit else state.color, color_warp=state.color,
        warped_albedo=buf.albedo if relit else None, warped_normals=buf.normals if relit else None,
        residue=buf.residue if relit else None, seam=state.seam, uncovered=state.uncovered,
        known=buf.known if relit else np.zeros((h, w), bool), lighting=lighting,
        new_lighting=new_lighting, report=report, encoding=rgbn.encoding,
        original=state.original_shaded, coverage=state.coverage,
        original_opacity=state.opacity)
    if state.opacity is not None:  # the premultiplied state divided by the warped alpha
        a = state.ta[:, :, 0]
        for name in _PREMULTIPLIED:
            if fields[name] is not None:
                fields[name] = _unpremultiply(fields[name], a)
        fields["opacity"] = np.ascontiguousarray(a)
    if relit and state.split is None:  # the split made when it is read
        return _SplitOnRead(state, **fields)
    return WarpResult(residue_split=state.split if relit else None, **fields)


#: The fields a warp of a picture with an alpha channel holds premultiplied (colour times
#: alpha) while it runs, and gives straight.
_PREMULTIPLIED = ("result", "color_warp", "warped_albedo", "residue")

#: Below this opacity a pixel's colour is not divided out (0): nothing of it is seen, and
#: the quotient of two vanishing numbers would be noise.
_MIN_OPACITY = 1e-6


def _unpremultiply(values, alpha):
    """Straight colour ``values / alpha`` ((h, w, 3) by (h, w)) where ``alpha`` is at least
    :data:`_MIN_OPACITY`, 0 elsewhere; a new float32 array."""
    a = np.asarray(alpha, dtype=np.float32)[:, :, None]
    out = np.zeros(np.shape(values), np.float32)
    np.divide(values, a, out=out, where=a >= np.float32(_MIN_OPACITY))
    return out


def _straight_parts(s, name, base, window):
    """:meth:`WindowedResult.parts` of a picture with an alpha channel: the premultiplied
    fields straight (the input's straight pictures outside the box, 0 where transparent;
    the box's divided by its warped alpha), the others as they are."""
    if name not in _PREMULTIPLIED:
        return base, s.box, window
    a_box = s.ta[:, :, 0]
    if name in ("result", "color_warp", "warped_albedo"):
        full = s.original_albedo if name == "warped_albedo" else s.original_shaded

        def rows(r0, r1):
            # the input's own straight values outside the box (not re-divided: bit for bit)
            return np.where(s.opacity[r0:r1, :, None] > 0, full[r0:r1], np.float32(0.0))
    else:  # the residue, made from the premultiplied inputs band by band

        def rows(r0, r1):
            return _unpremultiply(base(r0, r1), s.opacity[r0:r1])
    return rows, s.box, _unpremultiply(window, a_box)


# -- writing the outputs ---------------------------------------------------------------

OUTPUT_NAMES = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                "uncovered")


#: Every file name :func:`save_result` may write (without ``extra``; ``layers.ora`` is the
#: OpenRaster file ``--layers`` and ``batch --layers`` add); an output folder holding
#: anything else is somebody else's and is refused rather than replaced.
OUTPUT_NAMES = frozenset(
    [f"{n}.png" for n in ("result", "color_warp", "seam", "uncovered", "warped_albedo",
                          "warped_normals", "residue")]
    + [f"{n}.npy" for n in ("result", "color_warp", "seam", "uncovered", "warped_albedo",
                            "warped_normals", "residue", "coverage")]
    + ["report.json", "layers.ora"])


def _windowed_bands(res, name, encode):
    """``bands(r0, r1)``: the stored codes of rows r0:r1 of a WindowedResult's field, made
    from the input's picture outside the box (computed band by band where it is not stored)
    and the box's values, for :func:`rgbnwarp.buffers.write_png_bands`: no full-size array."""
    outside, box, window = res.parts(name)
    bx0, by0, bx1, by1 = box
    w = res._state.shape[1]

    def bands(r0, r1):
        if outside is None:
            probe = encode(window[:1, :1])
            codes = np.zeros((r1 - r0, w) + probe.shape[2:], probe.dtype)
        elif callable(outside):
            codes = encode(outside(r0, r1))
        else:
            codes = encode(outside[r0:r1])
        y0, y1 = max(r0, by0), min(r1, by1)
        if y0 < y1:
            codes[y0 - r0:y1 - r0, bx0:bx1] = encode(window[y0 - by0:y1 - by0])
        return codes

    return bands


#: The outputs that carry the picture's alpha as a fourth channel (RGBA files) when it has one.
RGBA_OUTPUTS = ("result", "color_warp", "warped_albedo")


def _with_alpha(res, name, encode):
    """``bands(r0, r1)`` of an RGBA output: rows of field ``name`` (straight) with the warped
    alpha beside them, encoded together (the alpha stored linear); from the full arrays, or
    from a WindowedResult's input and box without a picture-sized array."""
    def rows(field, r0, r1):
        if not (isinstance(res, WindowedResult) and res._state is not None and res.pending(field)):
            return np.asarray(getattr(res, field))[r0:r1]
        outside, (bx0, by0, bx1, by1), window = res.parts(field)
        vals = np.array(outside(r0, r1) if callable(outside) else outside[r0:r1], np.float32)
        y0, y1 = max(r0, by0), min(r1, by1)
        if y0 < y1:
            vals[y0 - r0:y1 - r0, bx0:bx1] = window[y0 - by0:y1 - by0]
        return vals

    def bands(r0, r1):
        return encode(np.concatenate([rows(name, r0, r1), rows("opacity", r0, r1)[:, :, None]],
                                     axis=2))
    return bands


def _locked(lock, fn, path):
    with lock:
        return fn(path)


def save_result(res: WarpResult, out, *, float_arrays=False, normals_y="up", extra=None,
                protect=(), png_compression=None, threads=None, label="out="):
    """Write a WarpResult's pictures and ``report.json`` into the folder ``out``.

    All files are first written into a staging folder, which takes the folder's place
    only when every one of them succeeded (:func:`rgbnwarp._atomic.publish_files`: one
    directory operation, so an error or a kill leaves the earlier outputs or the new ones,
    never a mix); the folder then holds exactly this run's files. A folder that holds anything else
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
        Frame of the written normal maps, ``warped_normals.png`` and ``.npy`` (``"down"``:
        DirectX); give the input's, so that the output follows its convention.
    extra : dict, optional
        ``{file name: callable(path)}`` for more files to write the same way
        (the demo's picture, for example).
    protect : sequence of paths
        The run's inputs: refused if the folder's files are one of them (hard
        links included), since replacing them would lose the input.
    png_compression : int, optional
        PNG zlib level, 0 (fastest) to 9 (smallest); default OpenCV's speed
        setting (level 1).
    threads : int, optional
        Files written at the same time (default: one per core, at most 4).
    label : str
        How the folder is named in messages (``out=``; ``frame folder`` in a batch).

    Returns
    -------
    dict
        ``{name: Path}`` of every file written.

    Notes
    -----
    ``result``, ``color_warp`` and ``warped_albedo`` use the shaded input's
    encoding and bit depth (float inputs give 16-bit sRGB PNGs);
    ``warped_normals`` is a 16-bit ``(n + 1) / 2`` map (black = unknown);
    ``residue.png`` stores ``0.5 + R`` as 16-bit linear; ``seam`` and
    ``uncovered`` are 8-bit masks. A picture with an alpha channel (``res.opacity``) gives
    RGBA ``result``, ``color_warp`` and ``warped_albedo`` files, PNG and ``.npy``
    (straight colour, the alpha stored linear; docs/rgba.md).

    A :class:`WindowedResult`'s PNGs are written a band of rows at a time
    (:func:`rgbnwarp.buffers.write_png_bands`) from the input's picture and the box's
    values, so writing holds no picture-sized array; the codes are those of the full
    arrays, to the bit.
    """
    import json

    from . import _atomic
    from . import buffers as B
    from ._atomic import atomic_write_text

    enc = res.encoding
    png = B.ImageEncoding(enc.dtype, enc.colorspace, 3, ".png") if not enc.is_float else enc
    B.png_params(png_compression)  # refused before anything is written
    z = {} if png_compression is None else {"png_compression": png_compression}
    res_enc = B.ImageEncoding("uint16", "linear", 3, ".png")
    windowed = isinstance(res, WindowedResult) and res._state is not None
    has_buffers = res._state.relit if windowed else res.warped_albedo is not None
    # every PNG is written a band of rows at a time (buffers.write_png_bands), from the full
    # arrays or, for a WindowedResult's fields still held as input + box, from the input's
    # codes with the box's pasted in: the same bytes either way, no picture-sized copy
    codes = {"result": lambda p, a: B.image_codes(p, a, png),
             "color_warp": lambda p, a: B.image_codes(p, a, png),
             "seam": lambda p, a: B.mask_codes(a),
             "uncovered": lambda p, a: B.mask_codes(a)}
    if has_buffers:
        codes.update(warped_albedo=lambda p, a: B.image_codes(p, a, png),
                     warped_normals=lambda p, a: B.normal_codes(p, a, normals_y=normals_y),
                     residue=lambda p, a: B.image_codes(p, 0.5 + a, res_enc))

    rgba = res.opacity is not None if not windowed else res._state.opacity is not None

    def png_job(name, encode):
        def job(path):
            if rgba and name in RGBA_OUTPUTS:
                shape = res._state.shape if windowed else np.shape(res.opacity)
                bands = _with_alpha(res, name, lambda a: encode(path, a))
            elif windowed and res.pending(name):
                shape = res._state.shape
                bands = _windowed_bands(res, name, lambda a: encode(path, a))
            else:
                arr = np.asarray(getattr(res, name))
                want = 2 if name in ("seam", "uncovered") else 3
                if arr.ndim != want or (want == 3 and arr.shape[2] != 3):
                    raise InputError(f"{name}: expected an array of shape (H, W{', 3' * (want == 3)}), "
                                     f"got {arr.shape}")
                shape = arr.shape[:2]
                bands = (lambda a: lambda r0, r1: encode(path, a[r0:r1]))(arr)
            B.write_png_bands(path, shape, bands, **z)
        return job

    jobs = {f"{name}.png": png_job(name, fn) for name, fn in codes.items()}
    if float_arrays:
        arrays = {"result": res.result, "color_warp": res.color_warp,
                  "seam": res.seam, "uncovered": res.uncovered.astype(np.float32)}
        if res.coverage is not None:  # the warped layers' coverage (the new outline's alpha)
            arrays["coverage"] = res.coverage
        if res.warped_albedo is not None:
            arrays.update(warped_albedo=res.warped_albedo, residue=res.residue,
                          warped_normals=res.warped_normals)
        if rgba:  # straight RGBA, as the PNGs
            for name in RGBA_OUTPUTS:
                if name in arrays:
                    arrays[name] = np.concatenate([arrays[name], res.opacity[:, :, None]], axis=2)
        for name, arr in arrays.items():
            jobs[f"{name}.npy"] = (lambda a: lambda p: B.write_image(p, np.asarray(a, np.float32)))(arr)
        if "warped_normals" in arrays:  # in the input's frame, like warped_normals.png
            jobs["warped_normals.npy"] = lambda p: B.write_normals(p, res.warped_normals,
                                                                   normals_y=normals_y)
    from ._codec import _LOCK

    for name, fn in (extra or {}).items():
        # a caller's job may run compiled kernels too: one at a time (see rgbnwarp._codec)
        jobs[name] = (lambda f: lambda p: _locked(_LOCK, f, p))(fn)
    jobs["report.json"] = lambda p: atomic_write_text(p, json.dumps(res.report, indent=2) + "\n")
    if threads is None:
        import os

        threads = min(4, os.cpu_count() or 1)
    return _atomic.publish_files(out, jobs, OUTPUT_NAMES | set(jobs), protect=protect,
                                 threads=threads, label=label)
