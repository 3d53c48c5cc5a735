"""Polyline geometry shared by the constraint builder and the sketch checks: arc length,
shoelace area, resampling, projection, crossings, sub-arcs and polygon rasterisation.

Conventions: points are (x, y) = (column, row) pixels, y down; the centre of pixel
``[row, col]`` is ``(col, row)``; closed curves are stored without a repeated last point.
"""

from __future__ import annotations

import math

import numpy as np


# -- basic geometry ------------------------------------------------------------


def _closed_points(points):
    """Drop a repeated last point of a closed curve."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > 1 and np.hypot(*(pts[0] - pts[-1])) < 1e-9:
        pts = pts[:-1]
    return pts


def _dedup(points):
    pts = np.asarray(points, dtype=np.float64)
    keep = np.ones(len(pts), bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9
    return pts[keep]


def arc_length(points, closed=False):
    """Cumulative arc length at each vertex.

    Parameters
    ----------
    points : (N, 2) float array
    closed : bool
        When True the result has ``N + 1`` entries, the last being the
        perimeter (the closing segment included).

    Returns
    -------
    (N,) or (N + 1,) float array

    Examples
    --------
    >>> import numpy as np
    >>> square = np.array([[0, 0], [3, 0], [3, 4], [0, 4]], float)
    >>> arc_length(square).tolist(), float(arc_length(square, closed=True)[-1])
    ([0.0, 3.0, 7.0, 10.0], 14.0)
    """
    pts = np.asarray(points, dtype=np.float64)
    if closed:
        pts = np.concatenate([pts, pts[:1]])
    # (the plain form's values, with fewer temporaries: every curve step calls this often)
    out = np.zeros(max(len(pts), 1))
    if len(pts) > 1:
        d = pts[1:] - pts[:-1]
        np.cumsum(np.hypot(d[:, 0], d[:, 1]), out=out[1:])
    return out


def _next(a):
    """``np.roll(a, -1, axis=0)`` (the same values, without its generality's cost)."""
    return np.concatenate([a[1:], a[:1]])


def signed_area(points):
    """Shoelace area of a closed polygon; positive = clockwise on screen (y down)."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.sum(x * _next(y) - _next(x) * y))


def point_at(points, s, closed=False):
    """Points at arc-length positions ``s`` (array) along a polyline."""
    pts = np.asarray(points, dtype=np.float64)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    cum = arc_length(pts)
    s = np.asarray(s, dtype=np.float64)
    if closed:
        s = np.mod(s, cum[-1])
    return np.column_stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])])


def resample(points, spacing, closed=False):
    """Resample a polyline uniformly by arc length.

    Parameters
    ----------
    points : (N, 2) float array
    spacing : float
        Largest allowed spacing (px); the actual spacing is ``length / n`` for
        the smallest integer ``n`` that respects it.
    closed : bool

    Returns
    -------
    (M, 2) float array
        Open: both ends kept. Closed: no repeated last point.
    """
    pts = _dedup(points)
    if closed:
        pts = _closed_points(pts)
    length = arc_length(pts, closed)[-1]
    n = max(1, int(math.ceil(length / spacing - 1e-9)))
    if closed:
        return point_at(pts, np.arange(n) * (length / n), closed=True)
    return point_at(pts, np.linspace(0.0, length, n + 1))


def _unit(v):
    return v / max(float(np.hypot(*v)), 1e-300)


def project(curve, q, closed=False):
    """Closest points on a polyline.

    Parameters
    ----------
    curve : (N, 2) float array
    q : (K, 2) float array
    closed : bool

    Returns
    -------
    dist : (K,) float array
    s : (K,) float array
        Arc-length position of the foot along ``curve``.
    foot : (K, 2) float array
        On ties the first closest segment wins.
    """
    pts = np.asarray(curve, dtype=np.float64)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    a, d = pts[:-1], np.diff(pts, axis=0)
    dd = np.maximum(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1], 1e-300)
    cum = arc_length(pts)
    dist = np.empty(len(q))
    s = np.empty(len(q))
    foot = np.empty((len(q), 2))
    # queries in blocks, all segments at once (bounded memory)
    block = max(1, 200_000 // max(1, len(a)))
    for k0 in range(0, len(q), block):
        p = q[k0 : k0 + block, None, :]
        t = np.clip(((p[..., 0] - a[:, 0]) * d[:, 0] + (p[..., 1] - a[:, 1]) * d[:, 1]) / dd, 0.0, 1.0)
        fx = a[:, 0] + t * d[:, 0]
        fy = a[:, 1] + t * d[:, 1]
        e = np.hypot(fx - p[..., 0], fy - p[..., 1])
        i = np.argmin(e, axis=1)
        r = np.arange(len(i))
        dist[k0 : k0 + block] = e[r, i]
        foot[k0 : k0 + block, 0] = fx[r, i]
        foot[k0 : k0 + block, 1] = fy[r, i]
        s[k0 : k0 + block] = cum[i] + t[r, i] * np.sqrt(dd[i])
    return dist, s, foot


def _segments(curve, closed):
    pts = np.asarray(curve, dtype=np.float64)
    if closed:
        pts = np.vstack([pts, pts[:1]])
    return pts[:-1], pts[1:]


def _cross2(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _intersect(a0, a1, b0, b1):
    """Proper crossings of segment pairs; returns (mask, points)."""
    r, s = a1 - a0, b1 - b0
    den = _cross2(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(b0 - a0, s) / den
        u = _cross2(b0 - a0, r) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (t < 1) & (u > 0) & (u < 1)
    return ok, a0 + np.where(ok, t, 0)[:, None] * r


def _near_pairs(p, q, r):
    """Index pairs ``(i, j)`` with ``|p_i - q_j| <= r`` (and a few more a hair farther), ordered by i.

    A sweep over x: ``q`` sorted by x, each ``p_i`` paired with the ``q`` in ``[x_i - r,
    x_i + r]``, then the pairs farther than ``r`` dropped. For the short segments of the
    processed curves (``r`` well below the curves' extent) a slab holds a handful of points,
    and this costs a fraction of building k-d trees.
    """
    order = np.argsort(q[:, 0], kind="stable")
    xs = q[order, 0]
    lo = np.searchsorted(xs, p[:, 0] - r, side="left")
    hi = np.searchsorted(xs, p[:, 0] + r, side="right")
    cnt = hi - lo
    total = int(cnt.sum())
    ia = np.repeat(np.arange(len(p), dtype=np.int64), cnt)
    start = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt)
    ib = order[start + np.arange(total, dtype=np.int64)]
    d = p[ia] - q[ib]
    # (a little looser than r: only the exact crossing test decides; this only keeps its work small)
    near = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= r * r * (1.0 + 1e-9) + 1e-12
    return ia[near], ib[near]


def _crossings(a, a_closed, b, b_closed, *, same=False):
    """Crossing points between two polylines (or one with itself when ``same``).

    Broad phase: segment midpoints closer than the mean of the two longest
    segments (a superset of the crossing pairs), found by a sweep over x
    (:func:`_near_pairs`); then the exact proper-crossing test on those pairs.

    Returns
    -------
    list of (point (2,), index_a, index_b)
        Ordered by ``index_a``, then ``index_b``.
    """
    a0, a1 = _segments(a, a_closed)
    b0, b1 = _segments(b, b_closed)
    if len(a0) == 0 or len(b0) == 0:
        return []
    la = np.hypot(*(a1 - a0).T)
    lb = np.hypot(*(b1 - b0).T)
    r = 0.5 * (la.max() + lb.max()) + 1e-9
    if len(a0) * len(b0) <= 4096:
        ia, ib = (x.ravel() for x in np.meshgrid(np.arange(len(a0)), np.arange(len(b0)), indexing="ij"))
    else:
        ia, ib = _near_pairs((a0 + a1) / 2, (b0 + b1) / 2, r)
        if same:
            ia, ib = ia[ia < ib], ib[ia < ib]
    if same:
        n = len(a0)
        gap = np.abs(ia - ib)
        if a_closed:
            gap = np.minimum(gap, n - gap)
        keep = (ia < ib) & (gap > 1)  # query_pairs gives i < j; the brute pairs both ways
        ia, ib = ia[keep], ib[keep]
    if len(ia) == 0:
        return []
    ok, pts = _intersect(a0[ia], a1[ia], b0[ib], b1[ib])
    k = np.flatnonzero(ok)
    k = k[np.lexsort((ib[k], ia[k]))]
    return [(pts[j], int(ia[j]), int(ib[j])) for j in k]


def self_intersections(curve, closed=False):
    """Points where a polyline crosses itself, ``(K, 2)`` float array."""
    hits = _crossings(curve, closed, curve, closed, same=True)
    return np.array([h[0] for h in hits]).reshape(-1, 2)


def _sub_arc(curve, s0, s1, closed=True, *, positions=False, cum=None):
    """The part of a closed curve from arc position s0 forward to s1 (inclusive ends).

    With ``positions`` also returns the arc positions (on ``curve``, in
    ``[0, perimeter)`` for a closed curve) of the returned points. ``cum``:
    ``arc_length(curve, closed)`` when the caller has it.
    """
    cum = arc_length(curve, closed) if cum is None else cum
    total = cum[-1]
    if closed:
        s0 = s0 % total
        s1 = s1 % total
        if s1 <= s0:
            s1 += total
        inner = np.concatenate([cum[:-1], cum[:-1] + total])
        idx = np.concatenate([np.arange(len(curve)), np.arange(len(curve))])
    else:
        inner, idx = cum, np.arange(len(curve))
    sel = (inner > s0 + 1e-9) & (inner < s1 - 1e-9)
    mid = curve[idx[sel]]
    ring = np.vstack([curve, curve[:1]]) if closed else curve
    e = np.mod([s0, s1], total) if closed else np.array([s0, s1])
    ends = np.column_stack([np.interp(e, cum, ring[:, 0]), np.interp(e, cum, ring[:, 1])])  # as point_at
    pts = np.vstack([ends[:1], mid, ends[1:]])
    keep = np.ones(len(pts), bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9  # as _dedup
    if not positions:
        return pts[keep]
    pos = np.concatenate([[s0], inner[sel], [s1]])
    return pts[keep], (np.mod(pos, total) if closed else pos)[keep]


# -- rasterisation -----------------------------------------------------------------


def _polygon_spans(polygon, h, w):
    """The runs of pixel centres inside a closed polygon (even-odd rule), row by row.

    Parameters
    ----------
    polygon : (N, 2) float array
        Vertices in pixel ``(x, y)``; the last joins the first.
    h, w : int
        The picture's size (both > 0 for any span).

    Returns
    -------
    (rows, c0, c1) : three (K,) int64 arrays, or None
        Row ``rows[k]`` is inside for the columns ``c0[k] <= c < c1[k]`` (clipped to
        ``[0, w]``), sorted by row then column; None when fewer than 3 vertices, an empty
        picture or no row ``0 <= r < h`` meets the polygon. Conventions: a scanline at each
        row's centre meets the edges half-open in y (:func:`rasterize_polygon`).
    """
    p = np.asarray(polygon, dtype=np.float64)
    if len(p) < 3 or h == 0 or w == 0:
        return None
    a, b = p, np.roll(p, -1, axis=0)
    y0, y1 = a[:, 1], b[:, 1]
    lo, hi = np.minimum(y0, y1), np.maximum(y0, y1)
    r0 = np.clip(np.ceil(lo), 0, h).astype(np.int64)
    r1 = np.clip(np.ceil(hi), 0, h).astype(np.int64)  # rows r with lo <= r < hi
    counts = np.maximum(r1 - r0, 0)
    total = int(counts.sum())
    if total == 0:
        return None
    edge = np.repeat(np.arange(len(p)), counts)
    first = np.cumsum(counts) - counts
    rows = (r0[edge] + (np.arange(total) - first[edge])).astype(np.float64)
    ea, eb = a[edge], b[edge]
    t = (rows - ea[:, 1]) / (eb[:, 1] - ea[:, 1])
    xs = ea[:, 0] + t * (eb[:, 0] - ea[:, 0])
    order = np.lexsort((xs, rows))
    rows, xs = rows[order].astype(np.int64), xs[order]
    # crossings come in pairs per row under the even-odd rule
    start, end = xs[0::2], xs[1::2]
    c0 = np.clip(np.ceil(start), 0, w).astype(np.int64)
    c1 = np.clip(np.ceil(end), 0, w).astype(np.int64)
    return rows[0::2], c0, c1


def rasterize_polygon(polygon, shape):
    """Pixels whose centre lies inside a closed polygon (even-odd rule).

    Parameters
    ----------
    polygon : (N, 2) float array
        Vertices in pixel ``(x, y)``; the last joins the first.
    shape : (H, W)

    Returns
    -------
    (H, W) bool array

    Notes
    -----
    Exact point-in-polygon for the pixel centres ``(col, row)``: a scanline at
    each row's centre meets the edges (half-open in y), and the columns
    ``c`` with ``x_a <= c < x_b`` between consecutive crossings are inside.
    Only the polygon's bounding box is filled (then placed into the mask), so
    the cost grows with the polygon, not with the image.
    """
    h, w = int(shape[0]), int(shape[1])
    mask = np.zeros((h, w), dtype=bool)
    spans = _polygon_spans(polygon, h, w)
    if spans is None:
        return mask
    rr, c0, c1 = spans
    rlo, rhi = int(rr.min()), int(rr.max()) + 1
    clo, chi = int(c0.min()), int(c1.max())
    if chi <= clo:
        return mask
    # The spans [c0, c1) are disjoint and sorted (row, then x), so in the row-major
    # bounding box they are increasing runs: write it as alternating runs of
    # False/True (one pass, no per-pixel sums).
    bw = chi - clo + 1
    bounds = np.empty(2 * len(rr) + 2, dtype=np.int64)
    bounds[0], bounds[-1] = 0, (rhi - rlo) * bw
    bounds[1:-1:2] = (rr - rlo) * bw + (c0 - clo)
    bounds[2:-1:2] = (rr - rlo) * bw + (c1 - clo)
    runs = np.zeros(2 * len(rr) + 1, dtype=bool)
    runs[1::2] = True
    inside = np.repeat(runs, np.diff(bounds)).reshape(rhi - rlo, bw)
    mask[rlo:rhi, clo:chi] = inside[:, : chi - clo]
    return mask


def _raw_curve(points, closed):
    """A drawn curve as :func:`smooth` reads it: no repeated points (nor a repeated last one)."""
    pts = _dedup(points)
    return _closed_points(pts) if closed else pts
