"""The sketch file: dataclasses, JSON reading and writing, validation, SVG import.

A sketch holds what the user drew (paper, section 5.1): per warping step the
boundary of the region of interest Ω^b (``roi``), the curve L (``target``),
optional skeleton pairs, split points and pins, and which arc of the ROI stays
fixed; plus the highlight and midtone strokes used to estimate light (section 4)
and, optionally, a new light to relight the whole result under (global mode).

Conventions: every point array is ``(N, 2)`` float64 in pixel coordinates
``(x, y)`` = (column, row), y down; the centre of pixel ``[row, col]`` is at
``(x=col, y=row)``.

The JSON form (``"format": "rgbnwarp.sketch"``, ``"version": 1``) is described
in docs/formats.md, "The sketch file". :func:`loads` and :func:`dumps` round-trip
exactly (floats are written with Python's shortest round-trip ``repr``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import SketchError
from .._shared.pictures import draw
from .._shared.polyline import self_intersections, signed_area
from .lengths import SNAP_FRACTION, target_is_closed as closed_rule


__all__ = [
    "FORMAT",
    "VERSION",
    "FIXED_CHOICES",
    "SNAP_FRACTION",
    "MAX_STEPS",
    "Skeleton",
    "Pin",
    "Step",
    "LightStrokes",
    "Sketch",
    "validate",
    "step_problems",
    "target_is_closed",
]

FORMAT = "rgbnwarp.sketch"
VERSION = 1

#: Named values of ``Step.fixed``. A ``(x, y)`` tuple is the fourth form:
#: the arc nearer that point stays fixed (JSON ``{"contains": [x, y]}``).
FIXED_CHOICES = ("auto", "shorter", "longer", "none")


#: Most warping steps one sketch may hold. Each step is a warp of its own (curves, a
#: field fitted and evaluated, the buffers transported), run in order, and the editor
#: runs them all at every preview; the paper's edits take one to three. Checked by
#: :func:`validate`, before any work (docs/limits.md).
MAX_STEPS = 100

#: Coordinates more than ``max(FAR_MIN_PX, FAR_FRACTION * max(H, W))`` outside
#: the image are reported as "far outside" (usually wrong units).
FAR_MIN_PX = 64.0
FAR_FRACTION = 0.25


def _as_points(value):
    """Convert ``value`` to an ``(N, 2)`` float64 array when it looks like one.

    Anything that cannot be converted is returned unchanged so that
    :func:`validate` can report it with its field name.
    """
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.ndim == 2:
        return value
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return value
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    return arr


def _same_points(a, b) -> bool:
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    return a == b


@dataclass(eq=False)
class Skeleton:
    """A skeleton pair: a curve inside Ω and where it should go inside Λ.

    Parameters
    ----------
    source : (N, 2) float array
        Skeleton Ω^s in the input picture, pixel ``(x, y)``.
    target : (M, 2) float array
        Skeleton Λ^s in the deformed picture. Paired with ``source`` start to
        start, by uniform arc length: draw both in the same direction.
    """

    source: np.ndarray
    target: np.ndarray

    def __post_init__(self):
        self.source = _as_points(self.source)
        self.target = _as_points(self.target)

    def __eq__(self, other):
        if not isinstance(other, Skeleton):
            return NotImplemented
        return _same_points(self.source, other.source) and _same_points(self.target, other.target)


def _as_point(value):
    """``value`` as a (2,) float64 array when it looks like one point (else unchanged)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return value
    return arr


@dataclass(eq=False)
class Pin:
    """A point pin: one point of the picture carried to a place of the result (or held still).

    A pin is one skeleton sample (paper, section 5.2): the field reads the
    output position ``target`` from the input position ``source``, ``W(target) =
    source``. A pin that holds still has ``source == target``. Both lie inside the
    step's ROI (the source) and inside the deformed region Λ (the target).

    Parameters
    ----------
    source : (2,) float array
        Pixel ``(x, y)`` in the input picture.
    target : (2,) float array
        Pixel ``(x, y)`` in the deformed picture.
    """

    source: np.ndarray
    target: np.ndarray

    def __post_init__(self):
        self.source = _as_point(self.source)
        self.target = _as_point(self.target)

    def __eq__(self, other):
        if not isinstance(other, Pin):
            return NotImplemented
        return _same_points(self.source, other.source) and _same_points(self.target, other.target)


@dataclass(eq=False)
class Step:
    """One warping step (paper, section 5.1).

    Parameters
    ----------
    roi : (N, 2) float array
        Closed boundary Ω^b of the region of interest (the last point joins
        the first), pixel ``(x, y)``.
    target : (M, 2) float array
        The curve L. Open: its ends lie on (or within the snapping distance
        of) ``roi``. Closed (see :func:`target_is_closed`; no repeated last
        point needed): new silhouette for the whole ROI.
    skeletons : list of Skeleton
        Optional skeleton pairs.
    split_points : (K, 2) float array
        Optional points on the moving arc and on L that partition them; the
        i-th point on the moving arc pairs with the i-th point on L.
    fixed : str or (float, float)
        Which ROI arc stays fixed when L is open: ``"auto"`` (the arc whose
        replacement by L changes the least area), ``"shorter"``,
        ``"longer"``, ``"none"`` (nothing fixed: L is treated as closed, a
        full-object deformation), or an ``(x, y)`` point: the arc nearer it.
    pins : list of Pin
        Optional point pins inside the ROI (each one skeleton sample).
    """

    roi: np.ndarray
    target: np.ndarray
    skeletons: list = field(default_factory=list)
    split_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    fixed: object = "auto"
    pins: list = field(default_factory=list)

    def __post_init__(self):
        self.roi = _as_points(self.roi)
        self.target = _as_points(self.target)
        self.split_points = _as_points(self.split_points)
        if isinstance(self.fixed, (list, tuple, np.ndarray)):
            try:
                self.fixed = tuple(float(v) for v in self.fixed)
            except (TypeError, ValueError):
                pass
        self.skeletons = list(self.skeletons)
        self.pins = list(self.pins)

    def __eq__(self, other):
        if not isinstance(other, Step):
            return NotImplemented
        return (
            _same_points(self.roi, other.roi)
            and _same_points(self.target, other.target)
            and _same_points(self.split_points, other.split_points)
            and self.fixed == other.fixed
            and self.skeletons == other.skeletons
            and self.pins == other.pins
        )


@dataclass(eq=False)
class LightStrokes:
    """Highlight and midtone strokes for light and material estimation.

    Parameters
    ----------
    highlight, midtone : list of (N, 2) float arrays
        Polylines in pixel ``(x, y)``; a one-point stroke is a dot.
    brush_radius : float
        Pixels whose centre is within this distance (px) of a stroke are
        constraint pixels.
    """

    highlight: list = field(default_factory=list)
    midtone: list = field(default_factory=list)
    brush_radius: float = 2.0

    def __post_init__(self):
        self.highlight = [_as_points(s) for s in self.highlight]
        self.midtone = [_as_points(s) for s in self.midtone]

    def __eq__(self, other):
        if not isinstance(other, LightStrokes):
            return NotImplemented
        return (
            len(self.highlight) == len(other.highlight)
            and len(self.midtone) == len(other.midtone)
            and all(_same_points(a, b) for a, b in zip(self.highlight, other.highlight))
            and all(_same_points(a, b) for a, b in zip(self.midtone, other.midtone))
            and self.brush_radius == other.brush_radius
        )


@dataclass(eq=False)
class Sketch:
    """A whole sketch: warping steps (run in order), optional light strokes and a new light.

    Parameters
    ----------
    steps : list of Step
    light : LightStrokes, optional
    new_light : (3,) float array, optional
        A direction to relight the whole result under (global mode, the
        pipeline's ``light=``), as the editor's light widget sets it.
        Conventions: normal frame (x right, y up, z toward the viewer), from the
        surface toward the light; need not be unit length (it is normalised
        where it is used). An explicit ``light=`` option (the CLI's ``--light``)
        overrides it.
    """

    steps: list = field(default_factory=list)
    light: LightStrokes | None = None
    new_light: object = None

    def __post_init__(self):
        self.steps = list(self.steps)
        if self.new_light is not None:
            self.new_light = _as_point(self.new_light)

    def __eq__(self, other):
        if not isinstance(other, Sketch):
            return NotImplemented
        same_light = (self.new_light is None) == (other.new_light is None) and (
            self.new_light is None or _same_points(self.new_light, other.new_light))
        return self.steps == other.steps and self.light == other.light and same_light

    def show(self, image=None, *, step=None):
        """The curves over ``image`` as a picture a notebook displays (:func:`rgbnwarp.display.sketch_picture`)."""
        return draw("sketch_picture", self, image, step=step)

    def _repr_png_(self):
        return draw("sketch_png", self)


def target_is_closed(step: Step) -> bool:
    """Whether ``step`` is a full-object deformation (closed L, or ``fixed="none"``).

    The rule, with the default snapping distance, is
    :func:`rgbnwarp.constraints.target_is_closed`'s: L is closed when its ends
    coincide, or when they are near each other and L does not run from the
    ROI to the ROI.
    """
    return closed_rule(step)


# -- validation ----------------------------------------------------------------


def _has_distinct(pts, k):
    """Whether the (N, 2) finite ``pts`` hold at least ``k`` distinct points.

    ``len(np.unique(pts, axis=0)) >= k``, without sorting for the small ``k`` the checks
    use (a live preview validates every sketch it draws).
    """
    if k > 3:
        return len(np.unique(pts, axis=0)) >= k
    if k <= 1 or len(pts) == 0:
        return len(pts) >= k
    other = (pts != pts[0]).any(axis=1)
    if not other.any():
        return False
    if k == 2:
        return True
    third = other & (pts != pts[int(np.argmax(other))]).any(axis=1)
    return bool(third.any())


def _curve_problems(name, pts, min_points, problems, shape=None):
    """Append the problems of one polyline; return True when it is usable."""
    if not isinstance(pts, np.ndarray) or pts.ndim != 2 or pts.shape[1:] != (2,):
        problems.append(f"{name}: must be a list of [x, y] points")
        return False
    if len(pts) == 0:
        problems.append(f"{name}: is empty; draw it or remove it")
        return False
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        problems.append(f"{name}[{i}]: is NaN or infinite; every coordinate must be a finite number")
        return False
    if not _has_distinct(pts, min_points):
        distinct = len(np.unique(pts, axis=0))
        problems.append(
            f"{name}: needs at least {min_points} distinct points, got {distinct}"
        )
        return False
    if shape is not None:
        h, w = int(shape[0]), int(shape[1])
        margin = max(FAR_MIN_PX, FAR_FRACTION * max(h, w))
        out = np.maximum.reduce(
            [-0.5 - pts[:, 0], pts[:, 0] - (w - 0.5), -0.5 - pts[:, 1], pts[:, 1] - (h - 0.5)]
        )
        if out.max() > margin:
            i = int(np.argmax(out))
            problems.append(
                f"{name}[{i}]: point ({pts[i, 0]:.1f}, {pts[i, 1]:.1f}) lies {out[i]:.0f} px outside "
                f"the {w}x{h} image; coordinates must be image pixels (x = column, y = row)"
            )
            return False
    return True


def _roi_crossing(roi):
    """A point where the closed ROI polyline crosses itself, or None."""

    if len(roi) < 4 or not np.all(np.isfinite(roi)):
        return None
    hits = self_intersections(roi, closed=True)
    return hits[0] if len(hits) else None


def step_problems(step, where, shape=None):
    """Every problem of one step, as messages naming ``where`` (e.g. ``"steps[0]"``).

    Parameters
    ----------
    step : Step
    where : str
        Prefix of every message.
    shape : (H, W), optional
        The picture's size: points far outside it are reported.

    Returns
    -------
    list of str
        Empty when the step is usable. Conventions: points are pixel (x, y).
    """

    problems = []
    if not isinstance(step, Step):
        return [f"{where}: must be a Step, got {type(step).__name__}"]
    if _curve_problems(f"{where}.roi", step.roi, 3, problems, shape):
        roi = step.roi
        area = abs(signed_area(roi))
        seg = np.hypot(*np.diff(roi, axis=0).T)
        length = float(seg.sum())
        gap = float(np.hypot(*(roi[-1] - roi[0])))
        crossing = _roi_crossing(roi) if area < 1.0 else None
        if crossing is not None:
            # a figure 8 encloses no net area: say what is wrong with it
            problems.append(f"{where}.roi: crosses itself near ({crossing[0]:.1f}, {crossing[1]:.1f}); "
                            "redraw the ROI as a simple loop")
        elif area < 1.0:
            problems.append(f"{where}.roi: encloses no area; draw a closed loop around the region to deform")
        elif len(roi) >= 8 and gap > 4 * float(np.median(seg)) and gap > 0.15 * (length + gap):
            # A hand-drawn loop (many short segments) whose ends are far apart was
            # probably not finished; a clicked polygon (few long sides) is fine.
            problems.append(
                f"{where}.roi: is open (its ends are {gap:.1f} px apart); close the loop around the region"
            )
    closed = False
    if _curve_problems(f"{where}.target", step.target, 2, problems, shape):
        closed = target_is_closed(step)
    fixed = step.fixed
    if isinstance(fixed, str):
        if fixed not in FIXED_CHOICES:
            problems.append(
                f"{where}.fixed: unknown choice {fixed!r}; use one of "
                + ", ".join(repr(c) for c in FIXED_CHOICES)
                + ' or {"contains": [x, y]}'
            )
        elif closed and fixed not in ("auto", "none"):
            problems.append(f"{where}.fixed: {fixed!r} needs an open target curve L, but L is closed")
    elif isinstance(fixed, tuple) and len(fixed) == 2 and all(isinstance(v, float) for v in fixed):
        if not all(math.isfinite(v) for v in fixed):
            problems.append(f"{where}.fixed.contains: is NaN or infinite; give a finite point")
        elif closed:
            problems.append(f"{where}.fixed: a point choice needs an open target curve L, but L is closed")
    else:
        problems.append(f'{where}.fixed: must be a string or {{"contains": [x, y]}}')
    if not isinstance(step.skeletons, list):
        problems.append(f"{where}.skeletons: must be a list")
    else:
        for k, sk in enumerate(step.skeletons):
            name = f"{where}.skeletons[{k}]"
            if not isinstance(sk, Skeleton):
                problems.append(f"{name}: must be a Skeleton")
                continue
            empty = [
                part for part in ("source", "target")
                if isinstance(getattr(sk, part), np.ndarray) and getattr(sk, part).size == 0
            ]
            if len(empty) == 1:
                other = "target" if empty[0] == "source" else "source"
                problems.append(
                    f"{name}: has a {other} but no {empty[0]}; every skeleton needs a partner "
                    f"(draw its {empty[0]} or remove it)"
                )
                continue
            _curve_problems(f"{name}.source", sk.source, 2, problems, shape)
            _curve_problems(f"{name}.target", sk.target, 2, problems, shape)
    sp = step.split_points
    if not isinstance(sp, np.ndarray) or (sp.size and (sp.ndim != 2 or sp.shape[1] != 2)):
        problems.append(f"{where}.split_points: must be a list of [x, y] points")
    elif sp.size:
        bad = ~np.isfinite(sp).all(axis=1)
        if bad.any():
            problems.append(f"{where}.split_points[{int(np.argmax(bad))}]: is NaN or infinite")
    if not isinstance(step.pins, list):
        problems.append(f"{where}.pins: must be a list")
    else:
        for k, pin in enumerate(step.pins):
            name = f"{where}.pins[{k}]"
            if not isinstance(pin, Pin):
                problems.append(f"{name}: must be a Pin")
                continue
            for part in ("source", "target"):
                _curve_problems(f"{name}.{part}", _one_point(getattr(pin, part)), 1, problems, shape)
    return problems


def _one_point(value):
    """A pin's point as the (1, 2) polyline :func:`_curve_problems` checks (else unchanged)."""
    if isinstance(value, np.ndarray) and value.shape == (2,):
        return value.reshape(1, 2)
    return value


def _light_problems(light, shape=None):
    problems = []
    if not isinstance(light, LightStrokes):
        return [f"light: must be LightStrokes, got {type(light).__name__}"]
    for kind in ("highlight", "midtone"):
        strokes = getattr(light, kind)
        if not isinstance(strokes, list):
            problems.append(f"light.{kind}: must be a list of strokes")
            continue
        for k, stroke in enumerate(strokes):
            _curve_problems(f"light.{kind}[{k}]", stroke, 1, problems, shape)
    r = light.brush_radius
    if isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r) or r <= 0:
        problems.append(f"light.brush_radius: must be a positive number of pixels, got {r!r}")
    return problems


def validate(sketch: Sketch, shape=None, *, source=None) -> None:
    """Check a sketch and raise :class:`~rgbnwarp.errors.SketchError` listing every problem.

    Parameters
    ----------
    sketch : Sketch
    shape : (H, W), optional
        Image size in pixels; when given, coordinates far outside the image
        are reported (usually a sign of wrong units).
    source : str, optional
        Name of the file, prefixed to the message.

    Notes
    -----
    This checks the file's structure and values. Geometric problems that need
    the processed curves (self-intersections, L's ends missing the ROI, L
    crossing the fixed arc, close sheets) are reported by
    :func:`rgbnwarp.constraints.build_constraints`.
    """
    problems = []
    if not isinstance(sketch, Sketch):
        raise SketchError([f"sketch: must be a Sketch, got {type(sketch).__name__}"], source)
    light_strokes = 0
    if sketch.light is not None:
        problems += _light_problems(sketch.light, shape)
        if isinstance(sketch.light, LightStrokes):
            light_strokes = len(sketch.light.highlight) + len(sketch.light.midtone)
    if sketch.new_light is not None:
        d = sketch.new_light
        if not (isinstance(d, np.ndarray) and d.shape == (3,) and np.isfinite(d).all()
                and float(np.linalg.norm(d)) > 1e-9):
            problems.append("new_light.direction: must be three finite numbers [x, y, z], not all 0 "
                            "(normal frame: x right, y up, z toward the viewer; toward the light)")
    if not sketch.steps and light_strokes == 0:
        problems.append("sketch: has no steps and no light strokes; draw a warping step or light strokes")
    if isinstance(sketch.steps, list) and len(sketch.steps) > MAX_STEPS:
        # refused before the steps are checked one by one: the count alone is the problem
        raise SketchError([f"steps: the sketch has {len(sketch.steps)} warping steps, more than the "
                           f"{MAX_STEPS} one sketch may hold (each step is a warp of its own); merge "
                           "steps, or split the edit into several sketches run one after the other"],
                          source)
    for i, step in enumerate(sketch.steps):
        problems += step_problems(step, f"steps[{i}]", shape)
    if problems:
        raise SketchError(problems, source)
