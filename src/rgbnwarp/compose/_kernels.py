"""Compiled kernels of the compose stage (paper section 7): the distance of pixel centres to
the new outline L (its soft coverage) and the membrane relaxation of Γ's fill.

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.compose.outline` and :mod:`rgbnwarp.compose.fill` validate, allocate and
document); ``cache=True``; every kernel has a NumPy twin in ``tests/naive.py``.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .. import _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402


# -- outline: distance of pixel centres to a polyline ---------------------------------------
# Serial over the segments (each writes the pixels near it, and neighbours overlap); the
# work is the band's, a few pixels around each segment, not the window's.


@nb.njit(cache=True, fastmath=False)
def polyline_distance_kernel(pts, closed, x0, y0, reach, dist, ax, ay):
    """For every pixel centre (x0 + c, y0 + r) of the window within ``reach`` of a segment
    of ``pts`` ((N, 2) float64 (x, y); ``closed``: the last point joins the first), the
    smallest distance to the polyline (``dist``, (h, w) float64, set to inf by the caller)
    and the absolute components (``ax``, ``ay``) of the unit vector from the nearest point
    to the centre (the segment's normal when the centre lies on it). Ties keep the first
    segment."""
    h, w = dist.shape
    n = pts.shape[0]
    nseg = n if closed else n - 1
    for s in range(nseg):
        px, py = pts[s, 0], pts[s, 1]
        e = s + 1
        if e == n:
            e = 0
        qx, qy = pts[e, 0], pts[e, 1]
        ex = qx - px
        ey = qy - py
        l2 = ex * ex + ey * ey
        c0 = max(int(np.floor(min(px, qx) - reach)) - x0, 0)
        c1 = min(int(np.ceil(max(px, qx) + reach)) - x0 + 1, w)
        r0 = max(int(np.floor(min(py, qy) - reach)) - y0, 0)
        r1 = min(int(np.ceil(max(py, qy) + reach)) - y0 + 1, h)
        for r in range(r0, r1):
            cy = np.float64(y0 + r)
            for c in range(c0, c1):
                cx = np.float64(x0 + c)
                t = 0.0
                if l2 > 0.0:
                    t = ((cx - px) * ex + (cy - py) * ey) / l2
                    if t < 0.0:
                        t = 0.0
                    elif t > 1.0:
                        t = 1.0
                dx = cx - (px + t * ex)
                dy = cy - (py + t * ey)
                d = np.sqrt(dx * dx + dy * dy)
                if d < dist[r, c]:
                    dist[r, c] = d
                    if d > 1e-12:
                        ax[r, c] = abs(dx) / d
                        ay[r, c] = abs(dy) / d
                    elif l2 > 0.0:
                        ln = np.sqrt(l2)
                        ax[r, c] = abs(ey) / ln
                        ay[r, c] = abs(ex) / ln
                    else:
                        ax[r, c] = 1.0
                        ay[r, c] = 0.0


# -- fill: the membrane (Laplace) fill of Γ, relaxed level by level -------------------------
# kind: 0 not part of the problem (a Neumann side: the object, beyond the window), 1 fixed
# (the background's data), 2 free (Γ). Red-black Gauss-Seidel over the free pixels only (their
# rows and columns listed, the pixels with r + c even first): a pixel of one colour reads only
# pixels of the other, so the order within a colour does not change the bits. Serial: the
# work is Γ's, a few thousand pixels a sweep, less than a parallel launch costs.


@nb.njit(cache=True, fastmath=False, inline="always")
def _neighbours(u, kind, r, c, s):
    """s = the sum of the 4-neighbours of (r, c) whose kind is not 0 (up, down, left, right,
    in that order); returns their count."""
    h, w, nch = u.shape
    cnt = 0
    for k in range(nch):
        s[k] = 0.0
    if r > 0 and kind[r - 1, c] != 0:
        cnt += 1
        for k in range(nch):
            s[k] += u[r - 1, c, k]
    if r + 1 < h and kind[r + 1, c] != 0:
        cnt += 1
        for k in range(nch):
            s[k] += u[r + 1, c, k]
    if c > 0 and kind[r, c - 1] != 0:
        cnt += 1
        for k in range(nch):
            s[k] += u[r, c - 1, k]
    if c + 1 < w and kind[r, c + 1] != 0:
        cnt += 1
        for k in range(nch):
            s[k] += u[r, c + 1, k]
    return cnt


@nb.njit(cache=True, fastmath=False)
def membrane_sweeps_kernel(u, kind, b, rows, cols, n_even, sweeps):
    """``sweeps`` red-black Gauss-Seidel sweeps of ``n u_i − Σ_j u_j = b_i`` on the free
    pixels (``rows``, ``cols``; the first ``n_even`` with r + c even) of ``u`` ((h, w, C)
    float64, in place), j over the n 4-neighbours whose ``kind`` is not 0: each becomes
    (Σ_j u_j + b_i) / n; one without such a neighbour keeps its value. b = 0: Laplace's
    equation with the fixed pixels' values as data."""
    nch = u.shape[2]
    n = rows.shape[0]
    s = np.empty(nch, np.float64)
    for _ in range(sweeps):
        for colour in range(2):
            start = 0 if colour == 0 else n_even
            stop = n_even if colour == 0 else n
            for i in range(start, stop):
                r = rows[i]
                c = cols[i]
                cnt = _neighbours(u, kind, r, c, s)
                if cnt > 0:
                    for k in range(nch):
                        u[r, c, k] = (s[k] + b[r, c, k]) / cnt


@nb.njit(cache=True, fastmath=False)
def membrane_residual_kernel(u, kind, b, rows, cols, res):
    """res[r, c] = b − (n u − Σ_j u_j) at the listed free pixels (0 elsewhere is the
    caller's)."""
    nch = u.shape[2]
    s = np.empty(nch, np.float64)
    for i in range(rows.shape[0]):
        r = rows[i]
        c = cols[i]
        cnt = _neighbours(u, kind, r, c, s)
        for k in range(nch):
            res[r, c, k] = b[r, c, k] - (cnt * u[r, c, k] - s[k])


@nb.njit(cache=True, fastmath=False)
def coarsen_kernel(u, kind, cu, ck):
    """One pyramid level up: coarse cell (R, C) of ``cu`` ((H, W, nch)) and ``ck`` ((H, W))
    over fine pixels (2R..2R+1, 2C..2C+1) inside ``u``/``kind``: fixed (1) with the mean of
    its fixed pixels when it holds any, else free (2) when it holds a free pixel, else 0."""
    h, w, nch = u.shape
    H, W = ck.shape
    for R in range(H):
        for Cc in range(W):
            cnt = 0
            free = False
            for k in range(nch):
                cu[R, Cc, k] = 0.0
            for dr in range(2):
                r = 2 * R + dr
                if r >= h:
                    continue
                for dc in range(2):
                    c = 2 * Cc + dc
                    if c >= w:
                        continue
                    if kind[r, c] == 1:
                        cnt += 1
                        for k in range(nch):
                            cu[R, Cc, k] += u[r, c, k]
                    elif kind[r, c] == 2:
                        free = True
            if cnt > 0:
                ck[R, Cc] = 1
                for k in range(nch):
                    cu[R, Cc, k] /= cnt
            elif free:
                ck[R, Cc] = 2
            else:
                ck[R, Cc] = 0


@nb.njit(cache=True, fastmath=False)
def refine_kernel(cu, ck, u, kind):
    """One pyramid level down: every free pixel (r, c) of ``u`` gets the coarse solution
    bilinearly at ((r + 0.5) / 2 − 0.5, (c + 0.5) / 2 − 0.5), from the coarse cells whose
    ``ck`` is not 0 (weights renormalised), or the value of the cell holding it when none is."""
    h, w, nch = u.shape
    H, W = ck.shape
    for r in range(h):
        for c in range(w):
            if kind[r, c] != 2:
                continue
            y = (r + 0.5) * 0.5 - 0.5
            x = (c + 0.5) * 0.5 - 0.5
            y0 = int(np.floor(y))
            x0 = int(np.floor(x))
            fy = y - y0
            fx = x - x0
            tot = 0.0
            for k in range(nch):
                u[r, c, k] = 0.0
            for dy in range(2):
                yy = y0 + dy
                wy = fy if dy else 1.0 - fy
                if yy < 0 or yy >= H:
                    continue
                for dx in range(2):
                    xx = x0 + dx
                    wx = fx if dx else 1.0 - fx
                    if xx < 0 or xx >= W or ck[yy, xx] == 0:
                        continue
                    wgt = wy * wx
                    if wgt <= 0.0:
                        continue
                    tot += wgt
                    for k in range(nch):
                        u[r, c, k] += wgt * cu[yy, xx, k]
            if tot > 0.0:
                for k in range(nch):
                    u[r, c, k] /= tot
            else:
                for k in range(nch):
                    u[r, c, k] = cu[r // 2, c // 2, k]


@nb.njit(cache=True, fastmath=False)
def restrict_kernel(res, kind, cb, ck):
    """The coarse correction problem: cell (R, C) fixed (1, a correction of 0) when it holds
    a fixed fine pixel (the coarse problem keeps a boundary with data), else free (2) when it
    holds a free one, with ``cb`` the sum of their residuals (the 5-point operator on twice
    the spacing), else 0."""
    h, w, nch = res.shape
    H, W = ck.shape
    for R in range(H):
        for Cc in range(W):
            free = False
            fixed = False
            for k in range(nch):
                cb[R, Cc, k] = 0.0
            for dr in range(2):
                r = 2 * R + dr
                if r >= h:
                    continue
                for dc in range(2):
                    c = 2 * Cc + dc
                    if c >= w:
                        continue
                    if kind[r, c] == 2:
                        free = True
                        for k in range(nch):
                            cb[R, Cc, k] += res[r, c, k]
                    elif kind[r, c] == 1:
                        fixed = True
            ck[R, Cc] = 1 if fixed else (2 if free else 0)


@nb.njit(cache=True, fastmath=False)
def prolong_add_kernel(ce, ck, u, kind):
    """Every free pixel of ``u`` gains the coarse correction ``ce`` bilinearly at
    ((r + 0.5) / 2 − 0.5, (c + 0.5) / 2 − 0.5), from the coarse cells whose ``ck`` is not 0
    (fixed cells' correction is 0; weights renormalised), the holding cell's when none is."""
    h, w, nch = u.shape
    H, W = ck.shape
    for r in range(h):
        for c in range(w):
            if kind[r, c] != 2:
                continue
            y = (r + 0.5) * 0.5 - 0.5
            x = (c + 0.5) * 0.5 - 0.5
            y0 = int(np.floor(y))
            x0 = int(np.floor(x))
            fy = y - y0
            fx = x - x0
            tot = 0.0
            acc = np.zeros(nch)
            for dy in range(2):
                yy = y0 + dy
                wy = fy if dy else 1.0 - fy
                if yy < 0 or yy >= H:
                    continue
                for dx in range(2):
                    xx = x0 + dx
                    wx = fx if dx else 1.0 - fx
                    if xx < 0 or xx >= W or ck[yy, xx] == 0:
                        continue
                    wgt = wy * wx
                    if wgt <= 0.0:
                        continue
                    tot += wgt
                    if ck[yy, xx] == 2:
                        for k in range(nch):
                            acc[k] += wgt * ce[yy, xx, k]
            for k in range(nch):
                if tot > 0.0:
                    u[r, c, k] += acc[k] / tot
                elif ck[r // 2, c // 2] == 2:
                    u[r, c, k] += ce[r // 2, c // 2, k]


# -- outline: the layer's and the under picture's local means over the band ----------------


@nb.njit(cache=True, fastmath=False, parallel=True)
def band_means_kernel(index, rows, cols, g, values, under, mean_l, mean_u):
    """For each listed pixel i at window (rows[i], cols[i]) (mean_l, mean_u: one row each): the
    means of ``values`` and ``under`` ((n, C), one row per band pixel) over the band pixels
    j = index[r + dy, c + dx] >= 0 within the Gaussian's reach,
    weighted g[dy + R] g[dx + R] (``g`` of length 2R + 1) and normalised by the weights the
    band holds (dy outer, dx inner, in increasing order)."""
    nch = values.shape[1]
    h, w = index.shape
    R = (g.shape[0] - 1) // 2
    for i in nb.prange(rows.shape[0]):
        r = rows[i]
        c = cols[i]
        wsum = 0.0
        al = np.zeros(nch)
        au = np.zeros(nch)
        for dy in range(-R, R + 1):
            y = r + dy
            if y < 0 or y >= h:
                continue
            for dx in range(-R, R + 1):
                x = c + dx
                if x < 0 or x >= w:
                    continue
                j = index[y, x]
                if j < 0:
                    continue
                wt = g[dy + R] * g[dx + R]
                wsum += wt
                for k in range(nch):
                    al[k] += wt * values[j, k]
                    au[k] += wt * under[j, k]
        for k in range(nch):
            mean_l[i, k] = al[k] / wsum
            mean_u[i, k] = au[k] / wsum
