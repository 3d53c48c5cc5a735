"""The sketch file: dataclasses, JSON reading and writing, validation, SVG import.

A sketch holds what the user drew (paper, section 5.1): per warping step the
boundary of the region of interest Ω^b (``roi``), the curve L (``target``),
optional skeleton pairs and split points, and which arc of the ROI stays fixed;
plus the highlight and midtone strokes used to estimate light (section 4).

Conventions: every point array is ``(N, 2)`` float64 in pixel coordinates
``(x, y)`` = (column, row), y down; the centre of pixel ``[row, col]`` is at
``(x=col, y=row)``.

The JSON form (``"format": "rgbnwarp.sketch"``, ``"version": 1``) is described
in the README's "sketch" section. :func:`loads` and :func:`dumps` round-trip
exactly (floats are written with Python's shortest round-trip ``repr``).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._atomic import atomic_write_text
from .errors import SketchError

__all__ = [
    "FORMAT",
    "VERSION",
    "FIXED_CHOICES",
    "SNAP_FRACTION",
    "Skeleton",
    "Step",
    "LightStrokes",
    "Sketch",
    "load",
    "loads",
    "dumps",
    "save",
    "validate",
    "target_is_closed",
    "from_svg",
]

FORMAT = "rgbnwarp.sketch"
VERSION = 1

#: Named values of ``Step.fixed``. A ``(x, y)`` tuple is the fourth form:
#: the arc nearer that point stays fixed (JSON ``{"contains": [x, y]}``).
FIXED_CHOICES = ("auto", "shorter", "longer", "none")

#: Default snapping distance, as a fraction of the step's size (the square
#: root of the area its ROI encloses): L's ends, split points and skeleton ends
#: within it of a boundary are moved onto it, and an L whose ends are within
#: it of each other (away from the ROI) is closed. See :mod:`rgbnwarp.curves`.
SNAP_FRACTION = 1 / 16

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
    """

    roi: np.ndarray
    target: np.ndarray
    skeletons: list = field(default_factory=list)
    split_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    fixed: object = "auto"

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

    def __eq__(self, other):
        if not isinstance(other, Step):
            return NotImplemented
        return (
            _same_points(self.roi, other.roi)
            and _same_points(self.target, other.target)
            and _same_points(self.split_points, other.split_points)
            and self.fixed == other.fixed
            and self.skeletons == other.skeletons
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
    """A whole sketch: warping steps (run in order) and optional light strokes."""

    steps: list = field(default_factory=list)
    light: LightStrokes | None = None

    def __post_init__(self):
        self.steps = list(self.steps)

    def __eq__(self, other):
        if not isinstance(other, Sketch):
            return NotImplemented
        return self.steps == other.steps and self.light == other.light

    def show(self, image=None, *, step=None):
        """The curves over ``image`` as a picture a notebook displays (:func:`rgbnwarp.display.sketch_picture`)."""
        from .display import sketch_picture
        return sketch_picture(self, image, step=step)

    def _repr_png_(self):
        from .display import sketch_png
        return sketch_png(self)


def target_is_closed(step: Step) -> bool:
    """Whether ``step`` is a full-object deformation (closed L, or ``fixed="none"``).

    The rule, with the default snapping distance, is
    :func:`rgbnwarp.curves.target_is_closed`'s: L is closed when its ends
    coincide, or when they are near each other and L does not run from the
    ROI to the ROI.
    """
    from .curves import target_is_closed as closed_rule

    return closed_rule(step)


# -- validation ----------------------------------------------------------------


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
    distinct = len(np.unique(pts, axis=0))
    if distinct < min_points:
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


def _polygon_area(pts):
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _roi_crossing(roi):
    """A point where the closed ROI polyline crosses itself, or None."""
    from .curves import self_intersections  # curves imports this module

    if len(roi) < 4 or not np.all(np.isfinite(roi)):
        return None
    hits = self_intersections(roi, closed=True)
    return hits[0] if len(hits) else None


def _step_problems(step, where, shape=None):
    problems = []
    if not isinstance(step, Step):
        return [f"{where}: must be a Step, got {type(step).__name__}"]
    if _curve_problems(f"{where}.roi", step.roi, 3, problems, shape):
        roi = step.roi
        area = abs(_polygon_area(roi))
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
    return problems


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
    :func:`rgbnwarp.curves.build_constraints`.
    """
    problems = []
    if not isinstance(sketch, Sketch):
        raise SketchError([f"sketch: must be a Sketch, got {type(sketch).__name__}"], source)
    light_strokes = 0
    if sketch.light is not None:
        problems += _light_problems(sketch.light, shape)
        if isinstance(sketch.light, LightStrokes):
            light_strokes = len(sketch.light.highlight) + len(sketch.light.midtone)
    if not sketch.steps and light_strokes == 0:
        problems.append("sketch: has no steps and no light strokes; draw a warping step or light strokes")
    for i, step in enumerate(sketch.steps):
        problems += _step_problems(step, f"steps[{i}]", shape)
    if problems:
        raise SketchError(problems, source)


# -- JSON ------------------------------------------------------------------------


def _parse_points(value, name, problems):
    if not isinstance(value, list) or not all(
        isinstance(p, list)
        and len(p) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
        for p in value
    ):
        problems.append(f"{name}: must be a list of [x, y] number pairs")
        return None
    if not value:
        return np.zeros((0, 2), dtype=np.float64)
    return np.array(value, dtype=np.float64)


def _check_keys(obj, name, allowed, required, problems):
    if not isinstance(obj, dict):
        problems.append(f"{name}: must be an object")
        return False
    for key in obj:
        if key not in allowed:
            problems.append(
                f"{name}: unknown key {key!r}; allowed keys are " + ", ".join(allowed)
            )
    for key in required:
        if key not in obj:
            problems.append(f"{name}: missing key {key!r}")
    return True


_STEP_KEYS = ("roi", "target", "skeletons", "split_points", "fixed")
_LIGHT_KEYS = ("highlight", "midtone", "brush_radius")


def _parse_step(obj, where, problems):
    if not _check_keys(obj, where, _STEP_KEYS, ("roi", "target"), problems):
        return None
    n0 = len(problems)
    roi = _parse_points(obj.get("roi", []), f"{where}.roi", problems)
    target = _parse_points(obj.get("target", []), f"{where}.target", problems)
    skeletons = []
    sks = obj.get("skeletons", [])
    if not isinstance(sks, list):
        problems.append(f"{where}.skeletons: must be a list of {{source, target}} objects")
    else:
        for k, sk in enumerate(sks):
            name = f"{where}.skeletons[{k}]"
            if not _check_keys(sk, name, ("source", "target"), (), problems):
                continue
            src = _parse_points(sk.get("source", []), f"{name}.source", problems)
            tgt = _parse_points(sk.get("target", []), f"{name}.target", problems)
            if src is not None and tgt is not None:
                skeletons.append(Skeleton(src, tgt))
    split = _parse_points(obj.get("split_points", []), f"{where}.split_points", problems)
    fixed = obj.get("fixed", "auto")
    if isinstance(fixed, dict):
        pt = fixed.get("contains")
        if set(fixed) != {"contains"} or not (
            isinstance(pt, list) and len(pt) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pt)
        ):
            problems.append(f'{where}.fixed: a point choice must be {{"contains": [x, y]}}')
        else:
            fixed = (float(pt[0]), float(pt[1]))
    elif not isinstance(fixed, str):
        problems.append(f'{where}.fixed: must be a string or {{"contains": [x, y]}}')
    if len(problems) > n0:
        return None
    return Step(roi, target, skeletons, split, fixed)


def _parse(data, problems):
    if not isinstance(data, dict):
        problems.append("sketch: the file must hold a JSON object")
        return None
    _check_keys(data, "sketch", ("format", "version", "steps", "light"), ("format", "version"), problems)
    if "format" in data and data["format"] != FORMAT:
        problems.append(f"format: expected {FORMAT!r}, got {data['format']!r}; is this a sketch file?")
    if "version" in data and (data["version"] != VERSION or isinstance(data["version"], bool)):
        problems.append(
            f"version: {data['version']!r} is not supported; this rgbnwarp reads version {VERSION}"
        )
    steps = []
    raw_steps = data.get("steps", [])
    if not isinstance(raw_steps, list):
        problems.append("steps: must be a list")
        raw_steps = []
    for i, obj in enumerate(raw_steps):
        step = _parse_step(obj, f"steps[{i}]", problems)
        if step is not None:
            steps.append(step)
    light = None
    raw = data.get("light")
    if raw is not None and _check_keys(raw, "light", _LIGHT_KEYS, (), problems):
        strokes = {}
        for kind in ("highlight", "midtone"):
            strokes[kind] = []
            lst = raw.get(kind, [])
            if not isinstance(lst, list):
                problems.append(f"light.{kind}: must be a list of strokes")
                continue
            for k, s in enumerate(lst):
                pts = _parse_points(s, f"light.{kind}[{k}]", problems)
                if pts is not None:
                    strokes[kind].append(pts)
        r = raw.get("brush_radius", 2.0)
        if isinstance(r, bool) or not isinstance(r, (int, float)):
            problems.append(f"light.brush_radius: must be a number of pixels, got {r!r}")
            r = 2.0
        light = LightStrokes(strokes["highlight"], strokes["midtone"], float(r))
    return Sketch(steps, light)


def loads(text: str, *, source=None) -> Sketch:
    """Parse a sketch from JSON text and validate it.

    Raises
    ------
    SketchError
        Listing every problem (syntax, unknown keys, wrong version, NaN,
        too few points, empty strokes, skeletons without a partner, ...).
    """
    from ._jsonsafe import JSONTextError
    from ._jsonsafe import loads as json_loads

    try:
        data = json_loads(text)
    except JSONTextError as exc:
        raise SketchError([str(exc)], source) from None
    problems = []
    sketch = _parse(data, problems)
    if sketch is not None and not problems:
        try:
            validate(sketch, source=source)
        except SketchError as exc:
            problems += exc.problems
    if problems:
        raise SketchError(problems, source)
    return sketch


def load(path) -> Sketch:
    """Read and validate a sketch file (JSON, version 1)."""
    path = Path(path)
    if path.exists() and not path.is_file():
        what = "a folder" if path.is_dir() else "not a regular file (a FIFO, device or socket)"
        raise SketchError([f"is {what}; give the sketch file (JSON)"], str(path))
    if path.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy", ".svg"):
        raise SketchError([f"is a {path.suffix.lower()[1:].upper()} file, not a sketch; a sketch is "
                           "JSON (import an SVG drawing with 'rgbnwarp sketch from-svg')"], str(path))
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SketchError(["no such sketch file; check the path"], str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SketchError([f"cannot read the sketch file ({exc})"], str(path)) from None
    return loads(text, source=str(path))


def _num(v) -> str:
    return json.dumps(float(v))


def _pts(a) -> str:
    return "[" + ", ".join(f"[{_num(p[0])}, {_num(p[1])}]" for p in np.asarray(a).reshape(-1, 2)) + "]"


def dumps(sketch: Sketch) -> str:
    """Return the JSON text of ``sketch`` (one curve per line; exact floats).

    Raises
    ------
    SketchError
        When ``sketch`` is invalid (see :func:`validate`); nothing invalid is written.
    """
    validate(sketch)
    lines = ["{", f'  "format": "{FORMAT}",', f'  "version": {VERSION},', '  "steps": [']
    for i, step in enumerate(sketch.steps):
        if isinstance(step.fixed, tuple):
            fixed = f'{{"contains": [{_num(step.fixed[0])}, {_num(step.fixed[1])}]}}'
        else:
            fixed = json.dumps(step.fixed)
        sks = ", ".join(
            f'{{"source": {_pts(s.source)}, "target": {_pts(s.target)}}}' for s in step.skeletons
        )
        lines += [
            "    {",
            f'      "roi": {_pts(step.roi)},',
            f'      "target": {_pts(step.target)},',
            f'      "skeletons": [{sks}],',
            f'      "split_points": {_pts(step.split_points)},',
            f'      "fixed": {fixed}',
            "    }" + ("," if i + 1 < len(sketch.steps) else ""),
        ]
    if sketch.light is None:
        lines += ["  ]", "}"]
    else:
        li = sketch.light
        lines += [
            "  ],",
            '  "light": {',
            '    "highlight": [' + ", ".join(_pts(s) for s in li.highlight) + "],",
            '    "midtone": [' + ", ".join(_pts(s) for s in li.midtone) + "],",
            f'    "brush_radius": {_num(li.brush_radius)}',
            "  }",
            "}",
        ]
    return "\n".join(lines) + "\n"


def save(sketch: Sketch, path) -> None:
    """Validate ``sketch`` and write it to ``path`` atomically."""
    atomic_write_text(path, dumps(sketch))


# -- SVG import --------------------------------------------------------------------

_SKELETON_RE = re.compile(r"^skeleton-(source|target)-(\d+)$")
#: Curves are flattened so that chords are at most this long (image pixels).
SVG_FLATTEN_PX = 0.25


def _svg_name(element):
    """The recognised sketch name of an SVG element (own label, own id, then inherited label)."""
    label_key = "{http://www.inkscape.org/namespaces/inkscape}label"
    own = element.values.get("attributes", {})
    candidates = [own.get(label_key), own.get("id"), element.values.get(label_key)]
    for c in candidates:
        if not c:
            continue
        # Illustrator makes duplicate names unique with a "_1_" suffix
        name = re.sub(r"_\d+_$", "", str(c).strip().lower())
        if name in ("roi", "target") or _SKELETON_RE.match(name):
            return name
        for prefix in ("highlight", "midtone", "split"):
            if name.startswith(prefix):
                return prefix
    return None


_PATH_TOKEN = re.compile(r"[MmLlHhVvCcSsQqTtAaZz]|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_PATH_ARITY = {"m": 2, "l": 2, "h": 1, "v": 1, "c": 6, "s": 4, "q": 4, "t": 2, "a": 7, "z": 0}


def _path_data_problem(d):
    """Why SVG path data ``d`` is malformed (a short text), or None when it reads cleanly.

    svgelements stops quietly at the first bad token (keeping what came before), so a
    typo would silently drop the rest of a curve or split it; this checks the whole text.
    """
    d = str(d)
    rest = _PATH_TOKEN.sub(" ", d)
    bad = re.search(r"[^\s,]", rest)
    if bad:
        return f"unexpected {rest[bad.start():bad.start() + 10].split()[0]!r}"
    tokens = _PATH_TOKEN.findall(d)
    if not tokens:
        return None
    if tokens[0] not in "Mm":
        return f"starts with {tokens[0]!r} instead of a moveto (M)"
    i = 0
    while i < len(tokens):
        cmd = tokens[i]
        j = i + 1
        while j < len(tokens) and tokens[j][-1] not in "MmLlHhVvCcSsQqTtAaZz":
            j += 1
        n, arity = j - i - 1, _PATH_ARITY[cmd.lower()]
        # arcs may run their two flags into the next number ("a5 5 0 1120 20"): not counted
        if arity == 0 and n or arity and (n == 0 or (cmd.lower() != "a" and n % arity)):
            return f"{cmd!r} has {n} number(s), expected {'none' if not arity else f'a multiple of {arity}'}"
        i = j
    return None


#: Most points all curves of one SVG may flatten to (a guard against huge scale()
#: transforms and absurd curves: a million points is a 250,000-px-long curve).
SVG_MAX_POINTS = 1_000_000


def _flatten(shape, to_px, scale, budget, name="a curve"):
    """Subpaths of an svgelements shape as lists of ``(N, 2)`` arrays and closed flags.

    The shape's own transform (rotate/skew that svgelements keeps on ``<rect>``,
    ``<circle>``, ``<ellipse>`` instead of applying it) is applied to the flattened
    points here, so chords are measured in image pixels after it. ``budget`` is a
    one-item list holding how many points may still be made (:data:`SVG_MAX_POINTS`
    in all); exceeding it raises ValueError with a message.
    """
    import svgelements as se

    m = shape.transform
    lin = np.array([[m.a, m.c], [m.b, m.d]], dtype=np.float64)
    off = np.array([m.e, m.f], dtype=np.float64)
    if not (np.isfinite(lin).all() and np.isfinite(off).all()):
        raise ValueError(f"{name}: its transform is not finite")
    # a chord of length l in the shape's own space is at most sigma_max * l after the transform
    local_scale = scale * float(np.linalg.norm(lin, 2))

    def spend(n):
        budget[0] -= n
        if budget[0] < 0:
            raise ValueError(
                f"{name}: flattening the drawing needs more than {SVG_MAX_POINTS:,} points at "
                f"{SVG_FLATTEN_PX} px chords (a curve hundreds of thousands of pixels long after its "
                "transforms); check scale() transforms, units and the --image size")

    out = []
    subpaths, pts, closed = [], [], False
    for seg in shape.segments(transformed=False):
        if isinstance(seg, se.Move):
            if pts:
                subpaths.append((pts, closed))
            pts, closed = [], False
            if seg.end is not None:
                pts.append((seg.end.x, seg.end.y))
                spend(1)
        elif isinstance(seg, se.Close):
            closed = True
            if seg.end is not None:
                pts.append((seg.end.x, seg.end.y))
                spend(1)
        elif isinstance(seg, se.Line):
            pts.append((seg.end.x, seg.end.y))
            spend(1)
        else:
            length = seg.length(error=1e-4) * local_scale
            if not math.isfinite(length):
                raise ValueError(f"{name}: a curve segment has no finite length")
            n = max(2, int(math.ceil(min(length / SVG_FLATTEN_PX, 4.0 * SVG_MAX_POINTS))))
            spend(n)
            start = np.array([[seg.start.x, seg.start.y]])
            while True:  # parameter speed varies along a curve: refine until chords are short
                p = np.asarray(seg.npoint(np.linspace(0.0, 1.0, n + 1)[1:]), dtype=np.float64)
                chords = np.hypot(*np.diff(np.vstack([start, p]), axis=0).T) * local_scale
                if chords.max() <= SVG_FLATTEN_PX or n > 1_000_000:
                    break
                spend(n)
                n *= 2
            pts.extend(map(tuple, p))
    if pts:
        subpaths.append((pts, closed))
    for pts, closed in subpaths:
        arr = np.asarray(pts, dtype=np.float64) @ lin.T + off
        arr = to_px(arr)
        keep = np.ones(len(arr), bool)
        keep[1:] = np.any(np.abs(np.diff(arr, axis=0)) > 1e-9, axis=1)
        out.append((arr[keep], closed))
    return out


def from_svg(path, *, image_size=None) -> Sketch:
    """Build a one-step sketch from an SVG drawing (Inkscape, Illustrator, ...).

    Elements are picked by ``inkscape:label`` or ``id`` (case-insensitive):
    ``roi``, ``target``, ``skeleton-source-N`` / ``skeleton-target-N``, and
    names starting with ``highlight``, ``midtone`` or ``split``. A group with
    such a name (an Inkscape layer label, an Illustrator layer id) passes it
    to its children; Illustrator's ``_1_`` suffixes are ignored. Transforms, units and viewBox are
    applied; Béziers and arcs are flattened to chords of at most
    :data:`SVG_FLATTEN_PX` image pixels.

    Parameters
    ----------
    path : str or Path
    image_size : (W, H), optional
        Size of the picture the drawing was made over. The picture's rectangle
        in the drawing is the first ``<image>`` element when there is one, else
        the whole page (viewBox). Without ``image_size`` the picture has the
        ``<image>`` element's width/height, else the viewBox's (or the page's
        width/height), one user unit per pixel.

    Conventions
    -----------
    The picture's rectangle spans pixel edges, so a drawing coordinate at the
    rectangle's top-left corner is pixel ``(-0.5, -0.5)`` and the centre of the
    first pixel is ``(0, 0)``.
    """
    import svgelements as se

    path = Path(path)
    src = str(path)
    try:
        svg = se.SVG.parse(str(path))
    except FileNotFoundError:
        raise SketchError(["no such SVG file; check the path"], src) from None
    except Exception as exc:  # svgelements raises assorted parser errors
        raise SketchError([f"cannot parse the SVG ({type(exc).__name__}: {exc})"], src) from None
    elements = list(svg.elements())
    images = [e for e in elements if isinstance(e, se.Image)]
    if images:
        im = images[0]
        m = im.transform
        x0, y0 = m.point_in_matrix_space((im.x, im.y))
        x1, y1 = m.point_in_matrix_space((im.x + im.width, im.y + im.height))
        rect = (min(x0, x1), min(y0, y1), abs(x1 - x0), abs(y1 - y0))
        natural = (float(im.width), float(im.height))
    else:
        width, height = float(svg.width), float(svg.height)
        rect = (0.0, 0.0, width, height)
        vb = svg.viewbox
        natural = (float(vb.width), float(vb.height)) if vb is not None else (width, height)
    if rect[2] <= 0 or rect[3] <= 0:
        raise SketchError(["the picture's rectangle (image element or page) has no area"], src)
    size = natural if image_size is None else (float(image_size[0]), float(image_size[1]))
    sx, sy = size[0] / rect[2], size[1] / rect[3]

    def to_px(p):
        return np.column_stack([(p[:, 0] - rect[0]) * sx - 0.5, (p[:, 1] - rect[1]) * sy - 0.5])

    found = {}

    def walk(group, inherited):
        # a group's name (Inkscape layer label, Illustrator layer id) passes to its children
        for child in group:
            name = _svg_name(child) or inherited
            if isinstance(child, se.Group):
                walk(child, name)
            elif isinstance(child, se.Shape) and name is not None:
                found.setdefault(name, []).append(child)

    walk(svg, None)
    problems = []
    curves = {}
    budget = [SVG_MAX_POINTS]
    for name, elems in found.items():
        subs = []
        for e in elems:
            if name == "split" and isinstance(e, se.Circle):
                c = e.implicit_center if hasattr(e, "implicit_center") else None
                cx, cy = (c.x, c.y) if c is not None else (e.cx, e.cy)
                subs.append((to_px(np.array([[cx, cy]], dtype=np.float64)), False))
            else:
                raw = e.values.get("d") if isinstance(e, se.Path) else None
                why = _path_data_problem(raw) if raw is not None else None
                if why:
                    label = e.values.get("attributes", {}).get("id") or name
                    raise SketchError([f"{name}: the path data (d attribute) of {label!r} is broken "
                                       f"({why}); fix the path in the drawing program"], src)
                try:
                    subs.extend(_flatten(e, to_px, max(sx, sy), budget, name))
                except ValueError as exc:
                    raise SketchError([str(exc)], src) from None
        curves[name] = subs
    steps = []
    if "roi" in curves or "target" in curves:
        for name in ("roi", "target"):
            if len(curves.get(name, [])) != 1:
                problems.append(
                    f"{name}: expected one path named {name!r}, found {len(curves.get(name, []))} "
                    "(sub)paths; label exactly one"
                )
        skeletons = []
        numbers = sorted({int(_SKELETON_RE.match(n).group(2)) for n in curves if _SKELETON_RE.match(n)})
        for n in numbers:
            parts = {}
            for part in ("source", "target"):
                subs = curves.get(f"skeleton-{part}-{n}", [])
                if len(subs) != 1:
                    problems.append(
                        f"skeleton-{part}-{n}: expected one path, found {len(subs)}; every skeleton "
                        "needs exactly one source and one target path"
                    )
                else:
                    parts[part] = subs[0][0]
            if len(parts) == 2:
                skeletons.append(Skeleton(parts["source"], parts["target"]))
        if not problems:
            target, closed = curves["target"][0]
            if closed and len(target) > 1 and np.hypot(*(target[0] - target[-1])) > 1e-9:
                target = np.vstack([target, target[:1]])  # a closed SVG path: its ends coincide
            split = [p for sub, _ in curves.get("split", []) for p in sub]
            steps.append(
                Step(
                    roi=curves["roi"][0][0],
                    target=target,
                    skeletons=skeletons,
                    split_points=np.array(split, dtype=np.float64).reshape(-1, 2),
                )
            )
    light = None
    if "highlight" in curves or "midtone" in curves:
        light = LightStrokes(
            [s for s, _ in curves.get("highlight", [])], [s for s, _ in curves.get("midtone", [])]
        )
    if problems:
        raise SketchError(problems, src)
    sketch = Sketch(steps, light)
    if not steps and light is None:
        raise SketchError(
            ["found no paths named roi, target, highlight… or midtone… (by id or inkscape:label)"], src
        )
    shape = (int(round(size[1])), int(round(size[0])))
    validate(sketch, shape, source=src)
    return sketch
