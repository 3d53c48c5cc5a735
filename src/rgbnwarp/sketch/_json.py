"""The sketch's JSON form (``"format": "rgbnwarp.sketch"``, ``"version": 1``; docs/formats.md, "The
sketch file"): :func:`loads` and :func:`dumps` round-trip exactly (floats as Python's shortest
round-trip ``repr``); every problem of a file is reported at once with its JSON path.

Conventions: points are pixel (x, y) = (column, row), y down.
"""

from __future__ import annotations

import difflib

import json
from pathlib import Path

import numpy as np

from .._shared.atomic import atomic_write_text
from ..errors import SketchError
from .model import FORMAT, VERSION, LightStrokes, Pin, Sketch, Skeleton, Step, validate
from .._shared.jsonsafe import JSONTextError, loads as json_loads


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
    meant = set()
    for key in obj:
        if key not in allowed:
            # a misspelt key: named with the key it likely is (and that key not also "missing")
            close = difflib.get_close_matches(str(key), [k for k in allowed if k not in obj], n=1)
            meant.update(close)
            problems.append(f"{name}: unknown key {key!r}; allowed keys are " + ", ".join(allowed)
                            + (f" (did you mean {close[0]!r}?)" if close else ""))
    for key in required:
        if key not in obj and key not in meant:
            problems.append(f"{name}: missing key {key!r}")
    return True


_STEP_KEYS = ("roi", "target", "skeletons", "split_points", "fixed", "pins")
_LIGHT_KEYS = ("highlight", "midtone", "brush_radius")
_TOP_KEYS = ("format", "version", "steps", "light", "new_light")


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _parse_point(value, name, problems):
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
        problems.append(f"{name}: must be one [x, y] number pair")
        return None
    return np.array(value, dtype=np.float64)


def _parse_pins(value, where, problems):
    """The optional ``pins`` of a step: ``[{"source": [x, y], "target": [x, y]}, ...]``."""
    if not isinstance(value, list):
        problems.append(f"{where}.pins: must be a list of {{source, target}} objects")
        return []
    pins = []
    for k, pin in enumerate(value):
        name = f"{where}.pins[{k}]"
        if not _check_keys(pin, name, ("source", "target"), ("source", "target"), problems):
            continue
        src = _parse_point(pin.get("source"), f"{name}.source", problems) if "source" in pin else None
        tgt = _parse_point(pin.get("target"), f"{name}.target", problems) if "target" in pin else None
        if src is not None and tgt is not None:
            pins.append(Pin(src, tgt))
    return pins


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
    pins = _parse_pins(obj.get("pins", []), where, problems)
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
    return Step(roi, target, skeletons, split, fixed, pins)


def _parse(data, problems):
    if not isinstance(data, dict):
        problems.append("sketch: the file must hold a JSON object")
        return None
    _check_keys(data, "sketch", _TOP_KEYS, ("format", "version"), problems)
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
    new_light = None
    raw = data.get("new_light")
    if raw is not None and _check_keys(raw, "new_light", ("direction",), ("direction",), problems):
        d = raw.get("direction")
        if "direction" in raw:
            if isinstance(d, list) and len(d) == 3 and all(_is_number(v) for v in d):
                new_light = np.array(d, dtype=np.float64)
            else:
                problems.append("new_light.direction: must be three numbers [x, y, z] (normal frame: "
                                "x right, y up, z toward the viewer; toward the light)")
    return Sketch(steps, light, new_light)


def loads(text: str, *, source=None, shape=None) -> Sketch:
    """Parse a sketch from JSON text and validate it.

    ``shape`` (H, W), when given, is the picture's size, passed on to :func:`validate`
    (points far outside it are reported too, in the same pass).

    Raises
    ------
    SketchError
        Listing every problem (syntax, unknown keys, wrong version, NaN,
        too few points, empty strokes, skeletons without a partner, ...).

    Examples
    --------
    >>> sk = loads('{"format": "rgbnwarp.sketch", "version": 1, "steps": [{"roi": '
    ...            '[[0, 0], [10, 0], [10, 10], [0, 10]], "target": [[10, 2], [14, 5], [10, 8]]}]}')
    >>> len(sk.steps), sk.steps[0].roi.shape
    (1, (4, 2))
    >>> loads('{"format": "rgbnwarp.sketch", "version": 1, "steps": [{"roi": [[0, 0]]}]}')
    Traceback (most recent call last):
    ...
    rgbnwarp.errors.SketchError: steps[0]: missing key 'target'
    """
    try:
        data = json_loads(text)
    except JSONTextError as exc:
        raise SketchError([str(exc)], source) from None
    problems = []
    sketch = _parse(data, problems)
    if sketch is not None and not problems:
        try:
            validate(sketch, shape, source=source)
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


def _pt(p) -> str:
    p = np.asarray(p).reshape(2)
    return f"[{_num(p[0])}, {_num(p[1])}]"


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
        ]
        if step.pins:  # optional: a sketch without pins is written as before
            pins = ", ".join(f'{{"source": {_pt(p.source)}, "target": {_pt(p.target)}}}' for p in step.pins)
            lines.append(f'      "pins": [{pins}],')
        lines += [
            f'      "fixed": {fixed}',
            "    }" + ("," if i + 1 < len(sketch.steps) else ""),
        ]
    tail = []
    if sketch.light is not None:
        li = sketch.light
        tail.append(
            '  "light": {\n'
            '    "highlight": [' + ", ".join(_pts(s) for s in li.highlight) + "],\n"
            '    "midtone": [' + ", ".join(_pts(s) for s in li.midtone) + "],\n"
            f'    "brush_radius": {_num(li.brush_radius)}\n'
            "  }")
    if sketch.new_light is not None:
        d = np.asarray(sketch.new_light).reshape(3)
        tail.append(f'  "new_light": {{"direction": [{_num(d[0])}, {_num(d[1])}, {_num(d[2])}]}}')
    lines.append("  ]" + ("," if tail else ""))
    lines += [",\n".join(tail)] if tail else []
    lines.append("}")
    return "\n".join(lines) + "\n"


def save(sketch: Sketch, path) -> None:
    """Validate ``sketch`` and write it to ``path`` atomically."""
    atomic_write_text(path, dumps(sketch))
