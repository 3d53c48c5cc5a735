"""Checks of a sketch the editor adds to the library's: mistakes that are legal but rarely meant.

:func:`sketch_warnings` returns words for the page's problem list; nothing here
refuses a sketch (the library's :mod:`rgbnwarp.sketch` and
:mod:`rgbnwarp.constraints` do that).

Conventions: pixel coordinates ``(x, y)`` = (column, row), y down, as in the
sketch file.
"""

from __future__ import annotations

import numpy as np

__all__ = ["reversed_skeletons", "sketch_warnings"]

# The target counts as reversed when pairing its ends the other way round brings
# them together this much better than pairing start to start.
_REVERSED_RATIO = 0.5


def _fmt(p):
    return f"({p[0]:.1f}, {p[1]:.1f})"


def reversed_skeletons(step):
    """Indices of the skeleton pairs whose target runs the opposite way to its source.

    Skeletons are paired start to start (:mod:`rgbnwarp.constraints` samples both by
    arc length from their first points), so a target drawn from the source's end
    back to its start maps the limb onto itself mirrored: the field turns the
    picture over along it (det(DW) < 0). Reversed here means both that the
    cross pairing of the ends (source start with target end, source end with
    target start) is less than half as far as the direct one, and that the
    chords ``end - start`` point in opposite directions (a half turn of a limb
    that was meant would keep its start where it was).

    Parameters
    ----------
    step : rgbnwarp.sketch.Step

    Returns
    -------
    list of int
    """
    out = []
    for k, sk in enumerate(step.skeletons):
        s = np.asarray(sk.source, dtype=np.float64).reshape(-1, 2)
        t = np.asarray(sk.target, dtype=np.float64).reshape(-1, 2)
        if len(s) < 2 or len(t) < 2:
            continue
        direct = np.hypot(*(s[0] - t[0])) + np.hypot(*(s[-1] - t[-1]))
        cross = np.hypot(*(s[0] - t[-1])) + np.hypot(*(s[-1] - t[0]))
        opposed = float(np.dot(s[-1] - s[0], t[-1] - t[0])) < 0.0
        if opposed and cross < _REVERSED_RATIO * direct:
            out.append(k)
    return out


def sketch_warnings(sk):
    """Words for legal but probably unintended parts of a sketch.

    Parameters
    ----------
    sk : rgbnwarp.sketch.Sketch

    Returns
    -------
    list of str
        Each names the element (``steps[i].skeletons[k]``) and the fix.
    """
    words = []
    for i, step in enumerate(sk.steps):
        for k in reversed_skeletons(step):
            t = np.asarray(step.skeletons[k].target, dtype=np.float64).reshape(-1, 2)
            words.append(
                f"steps[{i}].skeletons[{k}]: the target is drawn in the opposite direction to its source "
                f"(it starts at {_fmt(t[0])}, near the source's end), which mirrors the picture along it; "
                "skeletons pair start to start: erase it and draw the target from the source's start")
    return words
