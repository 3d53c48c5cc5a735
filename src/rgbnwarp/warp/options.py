"""The warp's options (:class:`WarpOptions`), checked once, and the value parsers the front ends
share (light direction, light colour, field step).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
import numpy as np
from .. import compose as C
from .._shared.choices import DEFAULT_DEPTH
from ..transport import DEPTH_MODES
from ..errors import InputError
from .memory import parse_size
from ..field import COARSE_STEP, GRID_TOL
from ..light import METHODS


__all__ = ['WarpOptions', 'auto_field_step', 'light_direction', 'EXACT_PIXELS', 'strokes_give_light']


#: Windows of at most this many pixels get the exact field (step 1); larger ones the coarse
#: lattice with refinement (:func:`auto_field_step`).
EXACT_PIXELS = 40_000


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
    return 1 if n_pixels <= exact_pixels else COARSE_STEP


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
        (:func:`rgbnwarp.warp.step_tiled`): field, transport and relighting one tile at
        a time, so the field's memory is the tile's, not the window's; the same pictures to
        the bit (only the reported grid error comes from the tiles' own samples).
    memory_limit : int, str or None
        Bytes the warp may use (``"8G"``; 0 or ``"off"``: no check); None: what the system
        has available. The peak is estimated before any work
        (:func:`rgbnwarp.warp.check_memory`) and a warp that would not fit is refused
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
    >>> from rgbnwarp.warp import WarpOptions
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
    depth: str = DEFAULT_DEPTH

    def __post_init__(self):
        def put(name, value):
            object.__setattr__(self, name, value)

        if not isinstance(self.relight, (bool, np.bool_)):
            raise InputError(f"relight={self.relight!r}: must be True or False")
        put("relight", bool(self.relight))
        if self.fill not in C.FILL_METHODS:
            raise InputError(f"fill={self.fill!r}: must be one of {', '.join(C.FILL_METHODS)}")
        if self.light_method not in METHODS:
            raise InputError(f"light_method={self.light_method!r}: must be one of {', '.join(METHODS)}")
        if self.depth not in DEPTH_MODES:
            raise InputError(f"depth={self.depth!r}: must be one of {', '.join(DEPTH_MODES)} "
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
            put("light_color", check_light_color(self.light_color))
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
            raise InputError(f"options: expected a rgbnwarp.warp.WarpOptions, got "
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


def check_light_color(value):
    """``value`` as (r, g, b) floats, checked: finite, >= 0, not all 0, each at most :data:`MAX_LIGHT_COLOR` (the one rule of every front end for a light colour)."""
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
