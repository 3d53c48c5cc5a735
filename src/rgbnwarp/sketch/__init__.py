"""The sketch: what the user drew, its file forms, and the one validation every front end uses.

Call chain::

    load(path) / loads(text)        _json.py   JSON -> Sketch (every problem at once)
    from_svg(path, image_size)      _svg.py    SVG drawing -> Sketch
    validate(sketch, shape)         model.py   the one check (steps, curves, strokes)
    dumps(sketch) / save(sketch)    _json.py   exact round trip, atomic write

Public: the names below (``Sketch`` holds ``Step`` s, each with its ``Skeleton`` s, and
``LightStrokes``).

Conventions (README, "Conventions"): every point array is (N, 2) float64 pixel (x, y) =
(column, row), y down; the centre of pixel ``[row, col]`` is ``(x=col, y=row)``.
"""

from ._json import dumps, load, loads, save
from ._svg import SVG_FLATTEN_PX, from_svg
from .model import (FIXED_CHOICES, FORMAT, MAX_STEPS, SNAP_FRACTION, VERSION, LightStrokes, Pin, Sketch,
                    Skeleton, Step, step_problems, target_is_closed, validate)

__all__ = ["Sketch", "Step", "Skeleton", "Pin", "LightStrokes", "load", "loads", "dumps", "save",
           "validate", "step_problems", "target_is_closed", "from_svg", "FORMAT", "VERSION",
           "FIXED_CHOICES", "SNAP_FRACTION", "SVG_FLATTEN_PX", "MAX_STEPS"]
