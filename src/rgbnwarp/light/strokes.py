"""Light strokes to pixels: which pixels a highlight or midtone stroke covers (paper section 4).

Strokes are polylines painted with a round brush of ``brush_radius`` pixels; the pixels are
listed as flat indices (work proportional to the strokes, not the picture).

Conventions: stroke points are pixel (x, y) = (column, row), y down; pixel ``[r, c]`` is
centred at ``(x=c, y=r)``.
"""

from __future__ import annotations

__all__ = ["stroke_pixels", "stroke_masks"]

import math

import numpy as np

from ..errors import InputError, LightingError


# -- strokes to masks -------------------------------------------------------------


def _unique_ints(values):
    """Sorted unique values of an int array (sort and drop repeats; cheaper than np.unique's hash)."""
    values = np.sort(np.asarray(values, dtype=np.int64), kind="stable")
    if len(values) < 2:
        return values
    return values[np.r_[True, values[1:] != values[:-1]]]


def stroke_pixels(light, shape, *, per_stroke=False):
    """Flat indices of the pixels under the highlight and midtone strokes.

    Parameters
    ----------
    light : rgbnwarp.sketch.LightStrokes
        ``highlight`` and ``midtone`` lists of (N, 2) polylines in pixel
        (x, y), and ``brush_radius`` in pixels.
    shape : (H, W)
        Image size.
    per_stroke : bool
        False (default): one list per kind, the union of its strokes. True:
        per kind a list with one array per stroke, in the sketch's order, so
        that :func:`estimate_lighting` can name the stroke its confidence
        checks are about (``light.highlight[0]``); the union is the same.

    Returns
    -------
    highlight, midtone : (N,) int64 arrays, or lists of them with ``per_stroke``
        Sorted, unique ``row * W + col`` of the pixels whose centre lies
        within ``brush_radius`` of a stroke's polyline (a one-point stroke is a
        disc). Parts outside the image are dropped. Each segment is painted
        in short pieces, each against its own small box, so the cost is the
        strokes', not the picture's; :func:`estimate_lighting` takes these
        lists directly.

    Raises
    ------
    LightingError
        For a stroke with non-finite points, one that covers no pixel of the
        picture, or strokes that would need over ``_PAINT_BUDGET`` pixel tests.

    Conventions: pixel ``[r, c]`` has its centre at ``(x=c, y=r)``.
    """
    try:
        height, width = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InputError(f"stroke_pixels: shape must be (H, W), got {shape!r}") from None
    radius = float(getattr(light, "brush_radius", 2.0))
    if not math.isfinite(radius) or radius <= 0:
        raise LightingError(f"light.brush_radius must be > 0, got {radius}")
    lists = []
    for kind in ("highlight", "midtone"):
        strokes = []
        for index, stroke in enumerate(getattr(light, kind) or []):
            pts = np.asarray(stroke, dtype=np.float64).reshape(-1, 2)
            if len(pts) == 0 or not np.all(np.isfinite(pts)):
                raise LightingError(f"light.{kind}[{index}]: needs finite (x, y) points; redraw the stroke")
            strokes.append(_thinned(pts))
        if not strokes:
            lists.append([] if per_stroke else np.zeros(0, np.int64))
            continue
        indices, touched = _stroke_indices(strokes, radius, height, width,
                                           per_stroke=per_stroke)
        if not touched.all():
            # the same for both kinds: a stroke off the picture is a mistake, not k_s = 0
            index = int(np.argmin(touched))
            raise LightingError(f"light.{kind}[{index}]: covers no pixel of the {width}x{height} "
                                "image (it lies outside, or misses every pixel centre with this "
                                "brush_radius); redraw it on the picture or remove it")
        lists.append(indices)
    return lists[0], lists[1]


def stroke_masks(light, shape):
    """Boolean masks of the pixels under the highlight and midtone strokes.

    Parameters
    ----------
    light : rgbnwarp.sketch.LightStrokes
        ``highlight`` and ``midtone`` lists of (N, 2) polylines in pixel
        (x, y), and ``brush_radius`` in pixels.
    shape : (H, W)
        Image size.

    Returns
    -------
    highlight, midtone : (H, W) bool arrays
        The pixels of :func:`stroke_pixels` (centre within ``brush_radius`` of
        a stroke's polyline; parts outside the image dropped).

    Conventions: pixel ``[r, c]`` has its centre at ``(x=c, y=r)``.
    """
    try:
        height, width = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InputError(f"stroke_masks: shape must be (H, W), got {shape!r}") from None
    masks = []
    for idx in stroke_pixels(light, (height, width)):
        mask = np.zeros((height, width), dtype=bool)
        mask.reshape(-1)[idx] = True
        masks.append(mask)
    return masks[0], masks[1]


_THIN_PX = 0.01
"""Stroke points closer than this along the stroke to the last kept one are dropped (the brush's
edge moves by at most this much), so a stroke of a million sub-pixel steps costs what its pixels do."""


def _thinned(pts):
    """``pts`` without the points less than :data:`_THIN_PX` along the polyline past the last kept one."""
    if len(pts) < 3:
        return pts
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    cell = np.floor(cum / _THIN_PX)
    keep = np.concatenate([[True], cell[1:] != cell[:-1]])
    keep[-1] = True
    return pts[keep]


_PAINT_BUDGET = 400_000_000
"""Most (pixel, stroke piece) distance evaluations :func:`stroke_masks` does for one kind."""


def _segments(strokes):
    """All strokes' segments as (S, 2) starts, ends and (S,) stroke numbers (a point: a == b)."""
    lens = np.array([len(p) for p in strokes])
    pts = np.concatenate(strokes)
    sid = np.repeat(np.arange(len(strokes)), lens)
    inner = sid[:-1] == sid[1:]
    a, b, ids = pts[:-1][inner], pts[1:][inner], sid[:-1][inner]
    single = np.flatnonzero(lens == 1)
    if len(single):
        first = (np.cumsum(lens) - lens)[single]
        a = np.concatenate([a, pts[first]])
        b = np.concatenate([b, pts[first]])
        ids = np.concatenate([ids, single])
    return a, b, ids


def _stroke_indices(strokes, radius, height, width, *, per_stroke=False):
    """Flat indices of the pixels whose centre is within ``radius`` of any of the polylines ``strokes``.

    Every segment is cut into pieces no longer than ``max(radius, 1)`` px and each
    piece is tested only against the pixels of its own small box, all strokes in
    one vectorised pass, so the work grows with the pixels the strokes cover, not
    with segments times a stroke's bounding box (the distance to a polyline is the
    least distance to its pieces, so the mask is the same). More than
    :data:`_PAINT_BUDGET` pixel tests raise LightingError.

    Returns
    -------
    indices : (N,) int64 array, or a list of them (one per stroke) with ``per_stroke``
        Sorted, unique ``row * width + col``; no picture-sized array is made.
    touched : (len(strokes),) bool array
        Whether each stroke reached a pixel centre of the image.
    """
    n = len(strokes)
    found, owner = [], []  # flat indices, and the stroke each batch of them belongs to
    step = max(radius, 1.0)
    side = int(math.ceil(step + 2 * radius)) + 2
    a, b, ids = _segments(strokes)
    length = np.hypot(*(b - a).T)
    m = np.maximum(1, np.ceil(length / step)).astype(np.int64)
    if float(m.sum()) * min(side * side, 65536) > _PAINT_BUDGET:
        _spend([0], 1)
    seg = np.repeat(np.arange(len(a)), m)
    k = np.arange(len(seg)) - np.repeat(np.cumsum(m) - m, m)
    t0 = (k / m[seg])[:, None]
    t1 = ((k + 1) / m[seg])[:, None]
    d = (b - a)[seg]
    starts, ends, ids = a[seg] + t0 * d, np.where(t1 >= 1.0, b[seg], a[seg] + t1 * d), ids[seg]
    lo = np.floor(np.minimum(starts, ends) - radius).astype(np.int64)
    hi = np.ceil(np.maximum(starts, ends) + radius).astype(np.int64)
    keep = (hi[:, 0] >= 0) & (lo[:, 0] <= width - 1) & (hi[:, 1] >= 0) & (lo[:, 1] <= height - 1)
    starts, ends, lo, hi, ids = starts[keep], ends[keep], lo[keep], hi[keep], ids[keep]
    touched = np.zeros(n, bool)
    r2 = radius * radius + 1e-9
    if side * side > 65536:  # a wide brush: few pieces, each against its own clipped box
        budget = [_PAINT_BUDGET]
        for p0, p1, l0, h0, i in zip(starts, ends, lo, hi, ids):
            x0, y0 = max(int(l0[0]), 0), max(int(l0[1]), 0)
            x1, y1 = min(int(h0[0]), width - 1), min(int(h0[1]), height - 1)
            yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64)
            _spend(budget, xx.size)
            near = _dist2(xx, yy, p0, p1) <= r2
            touched[i] |= bool(near.any())
            rows, cols = np.nonzero(near)
            found.append((rows + y0).astype(np.int64) * width + (cols + x0))
            owner.append(np.full(len(rows), i, np.int64))
        return _collect(found, owner, n, per_stroke), touched
    oy, ox = np.divmod(np.arange(side * side), side)
    chunk = max(1, 2_000_000 // (side * side))
    for j in range(0, len(starts), chunk):
        p0, p1, l0 = starts[j : j + chunk], ends[j : j + chunk], lo[j : j + chunk]
        xx = l0[:, 0:1] + ox[None, :]
        yy = l0[:, 1:2] + oy[None, :]
        hit = (xx >= 0) & (xx < width) & (yy >= 0) & (yy < height)
        hit &= _dist2(xx.astype(np.float64), yy.astype(np.float64), p0[:, None, :], p1[:, None, :]) <= r2
        found.append(yy[hit].astype(np.int64) * width + xx[hit])
        if per_stroke:
            owner.append(np.broadcast_to(ids[j : j + chunk][:, None], hit.shape)[hit])
        touched[ids[j : j + chunk][hit.any(axis=1)]] = True
    return _collect(found, owner, n, per_stroke), touched


def _collect(found, owner, n, per_stroke):
    """The union of the found indices, or with ``per_stroke`` one sorted unique array per stroke."""
    if not found:
        return [np.zeros(0, np.int64) for _ in range(n)] if per_stroke else np.zeros(0, np.int64)
    flat = np.concatenate(found)
    if not per_stroke:
        return _unique_ints(flat)
    ids = np.concatenate(owner)
    return [_unique_ints(flat[ids == k]) for k in range(n)]


def _spend(budget, n):
    if budget is None:
        return
    budget[0] -= n
    if budget[0] < 0:
        raise LightingError(f"the light strokes are too long or too many for the brush (over "
                            f"{_PAINT_BUDGET:,} pixel tests); draw fewer or shorter strokes")


def _dist2(xx, yy, a, b):
    """Squared distance of pixel centres (xx, yy) to the segment a-b (broadcasting)."""
    ax, ay = a[..., 0], a[..., 1]
    abx, aby = b[..., 0] - ax, b[..., 1] - ay
    length2 = abx * abx + aby * aby
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(length2 > 0, ((xx - ax) * abx + (yy - ay) * aby) / np.where(length2 > 0, length2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return (xx - ax - t * abx) ** 2 + (yy - ay - t * aby) ** 2
