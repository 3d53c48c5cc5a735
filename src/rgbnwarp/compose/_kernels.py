"""Compiled kernels of the compose stage (paper section 7): the distance of pixel centres to
the new outline L (its soft coverage) and the membrane relaxation of Γ's fill.

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.compose.outline` and :mod:`rgbnwarp.compose.fill` validate, allocate and
document); ``cache=True``; every kernel has a NumPy twin in ``tests/naive.py``.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402


# -- outline: distance of pixel centres to a polyline ---------------------------------------
# Serial over the segments (each writes the pixels near it, and neighbours overlap); the
# work is the band's, a few pixels around each segment, not the window's. The band and the
# near field take it a strip of rows at a time into small arrays used again (fresh box-sized
# arrays cost more to touch than the distances do to compute).


@nb.njit(cache=True, fastmath=False, inline="always")
def _distance_rows(pts, closed, x0, y0, reach, ra, rb, dist, ax, ay, skip_a, skip_b, nskip):
    """polyline_distance_kernel over the window rows ra:rb only, into ``dist``, ``ax``, ``ay``
    whose row 0 is window row ``ra`` (the same bits, row for row, as over the whole
    window); the window pixels where ``skip_a`` (``nskip`` >= 1) or ``skip_b`` (2) ((h, w)
    bool, window rows) is True are left as they are (no caller reads them)."""
    h = rb - ra
    w = dist.shape[1]
    n = pts.shape[0]
    nseg = n if closed else n - 1
    # (margins far above the roots' rounding: a skipped visit could not have won)
    lim = reach * reach * (1.0 + 1e-9)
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
        r0 = max(int(np.floor(min(py, qy) - reach)) - y0 - ra, 0)
        r1 = min(int(np.ceil(max(py, qy) + reach)) - y0 - ra + 1, h)
        for r in range(r0, r1):
            cy = np.float64(y0 + ra + r)
            for c in range(c0, c1):
                if nskip > 0 and (skip_a[ra + r, c] or nskip > 1 and skip_b[ra + r, c]):
                    continue
                cx = np.float64(x0 + c)
                # the distance to the segment's line, a lower bound, first (no division):
                # farther than reach or than the pixel's best, the segment cannot win
                cr = (cx - px) * ey - (cy - py) * ex
                best = dist[r, c]
                if cr * cr > min(lim, best * best) * l2 * (1.0 + 1e-9):
                    continue
                t = 0.0
                if l2 > 0.0:
                    t = ((cx - px) * ex + (cy - py) * ey) / l2
                    if t < 0.0:
                        t = 0.0
                    elif t > 1.0:
                        t = 1.0
                dx = cx - (px + t * ex)
                dy = cy - (py + t * ey)
                d2 = dx * dx + dy * dy
                if d2 > lim or d2 > best * best * (1.0 + 1e-9):
                    continue
                d = np.sqrt(d2)
                if d <= reach and d < best:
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


@nb.njit(cache=True, fastmath=False)
def polyline_distance_kernel(pts, closed, x0, y0, reach, dist, ax, ay):
    """For every pixel centre (x0 + c, y0 + r) of the window within ``reach`` of a segment
    of ``pts`` ((N, 2) float64 (x, y); ``closed``: the last point joins the first), the
    smallest distance to the polyline (``dist``, (h, w) float64, set to inf by the caller;
    left so where no segment is within ``reach``) and the absolute components (``ax``,
    ``ay``) of the unit vector from the nearest point to the centre (the segment's normal
    when the centre lies on it). Ties keep the first segment. (A squared distance that
    cannot beat the pixel's best nor lie within ``reach`` skips the root: most visits.)"""
    none = np.zeros((1, 1), np.bool_)
    _distance_rows(pts, closed, x0, y0, reach, 0, dist.shape[0], dist, ax, ay, none, none, 0)


#: Rows of the strips the band and the near field are computed in (each thread's strip
#: arrays stay small enough to be reused, not fresh memory every call).
STRIP = 16


@nb.njit(cache=True, fastmath=False, inline="always")
def _half_plane(t, ax, ay):
    """compose.outline.half_plane_coverage at one pixel, operation for operation."""
    a = max(ax, ay)
    b = min(ax, ay)
    a = max(a, 1e-12)
    lo = 0.5 * (a + b)
    mid = 0.5 * (a - b)
    thin = b < 1e-9
    bb = 1.0 if thin else b
    if t <= -lo:
        out = 0.0
    elif t >= lo:
        out = 1.0
    elif thin:
        out = t / a + 0.5
    elif t <= -mid:
        u = t + lo
        out = u * u / (2.0 * a * bb)
    elif t < mid:
        out = 0.5 * b / a + (t + mid) / a
    else:
        u = lo - t
        out = 1.0 - u * u / (2.0 * a * bb)
    return min(max(out, 0.0), 1.0)


@nb.njit(cache=True, fastmath=False)
def _compact(counts, cap, a):
    """Move each strip's ``counts[s]`` entries of ``a`` (written from s * cap on) down to
    follow the previous strips' (row order kept); returns the total."""
    n = 0
    for s in range(counts.shape[0]):
        start = s * cap
        for q in range(counts[s]):
            a[n] = a[start + q]
            n += 1
    return n


@nb.njit(cache=True, fastmath=False)
def _band_strip(pts, closed, x0, y0, w, inside, rim, reach, pad, ra, rb, n, rows, cols, alpha,
                carry, dist, ax, ay):
    """One strip (rows ra..rb of the box) of :func:`band_pixels_kernel`, written from entry
    ``n`` on; returns the next free entry. A plain function, not inlined: the parallel loop
    around it is then typed and lowered small (compiling a parfor body costs twice its size)."""
    near = rim + 1.0
    dist[:] = np.inf  # (ax, ay are read only where a distance was written)
    _distance_rows(pts, closed, x0, y0, pad, ra, rb, dist, ax, ay, inside, inside, 1)
    for i in range(rb - ra):
        r = ra + i
        for c in range(w):
            if inside[r, c]:
                continue
            d = dist[i, c]
            if not d <= pad:
                continue
            a = np.float32(0.0)
            if d <= near:
                a = np.float32(_half_plane(rim - d, ax[i, c], ay[i, c]))
            k = np.float32(0.0)
            if reach > 0.0:
                q = (reach - d) / (0.5 * reach)
                q = min(max(q, 0.0), 1.0)
                k = np.float32(q * q * (3.0 - 2.0 * q))
            if a > 0.0 or k > 0.0:
                rows[n] = r
                cols[n] = c
                alpha[n] = a
                carry[n] = k
                n += 1
    return n


@nb.njit(cache=True, fastmath=False, parallel=True)
def band_pixels_kernel(pts, closed, x0, y0, h, w, region, rim, reach, pad, rows, cols, alpha,
                       carry, scratch):
    """The band beyond L (``pts``, as polyline_distance_kernel) in the (h, w) box at picture
    pixel (x0, y0): every pixel not in ``region`` (Λ, the picture's (H, W) bool) whose
    distance to L is at most ``pad`` and whose coverage or carry is above 0, in row order,
    into ``rows``, ``cols`` (box indices), ``alpha`` and ``carry`` (float32, sized for the
    box); returns their count. Coverage: :func:`_half_plane` of ``rim - d`` within
    ``rim + 1`` of L (else 0); carry: compose.outline.carry_weight's smoothstep, 1 up to
    ``reach / 2``, 0 from ``reach`` on (none when ``reach`` is not above 0). The distance
    is taken :data:`STRIP` rows at a time (polyline_distance_kernel's bits), the strips in
    parallel, each thread in its own ``scratch`` ((threads, 3, STRIP, w) float64)."""
    nstrip = (h + STRIP - 1) // STRIP
    cap = STRIP * w
    counts = np.zeros(nstrip, np.int64)
    inside = region[y0:y0 + h, x0:x0 + w]
    for s in nb.prange(nstrip):
        t = nb.get_thread_id()
        ra = s * STRIP
        n = _band_strip(pts, closed, x0, y0, w, inside, rim, reach, pad, ra, min(ra + STRIP, h),
                        s * cap, rows, cols, alpha, carry, scratch[t, 0], scratch[t, 1],
                        scratch[t, 2])
        counts[s] = n - s * cap
    for a in (alpha, carry):
        _compact(counts, cap, a)
    _compact(counts, cap, cols)
    return _compact(counts, cap, rows)


@nb.njit(cache=True, fastmath=False)
def _near_strip(arc, arc_closed, target, closed, x0, y0, w, src, reg, reach, far, ra, rb, n,
                rows, cols, d_arc, d_l, sx, sy):
    """One strip (rows ra..rb of the box) of :func:`near_field_kernel`, written from entry
    ``n`` on; returns the next free entry (not inlined: see :func:`_band_strip`)."""
    d_arc[:] = np.inf
    _distance_rows(arc, arc_closed, x0, y0, reach, ra, rb, d_arc, sx, sy, src, reg, 2)
    some = False
    for i in range(rb - ra):
        for c in range(w):
            if d_arc[i, c] <= reach and not (src[ra + i, c] or reg[ra + i, c]):
                some = True
    if not some:
        return n
    d_l[:] = np.inf
    _distance_rows(target, closed, x0, y0, far, ra, rb, d_l, sx, sy, src, reg, 2)
    for i in range(rb - ra):
        for c in range(w):
            d = d_arc[i, c]
            if d <= reach and not (src[ra + i, c] or reg[ra + i, c]):
                tl = d_l[i, c] if d_l[i, c] <= far else 1e9
                if tl - d >= 1.0:
                    rows[n] = ra + i
                    cols[n] = c
                    n += 1
    return n


@nb.njit(cache=True, fastmath=False, parallel=True)
def near_field_kernel(arc, arc_closed, target, closed, x0, y0, h, w, source, region, reach, far,
                      rows, cols, scratch):
    """The object's old near field in the (h, w) box at picture pixel (x0, y0): the pixels
    within ``reach`` of the polyline ``arc`` (the moving arc), in neither ``source`` (Ω) nor
    ``region`` (Λ) (the picture's (H, W) bool arrays), and at least 1 px farther from
    ``target`` (L) than from the arc, in row order into ``rows``, ``cols`` (box indices);
    returns their count. The distance to L is taken up to ``far`` (>= reach + 1: farther is
    far enough), only in strips that hold a candidate; both :data:`STRIP` rows at a time
    (polyline_distance_kernel's bits), the strips in parallel (``scratch``: (threads, 4,
    STRIP, w) float64)."""
    nstrip = (h + STRIP - 1) // STRIP
    cap = STRIP * w
    counts = np.zeros(nstrip, np.int64)
    src = source[y0:y0 + h, x0:x0 + w]
    reg = region[y0:y0 + h, x0:x0 + w]
    for s in nb.prange(nstrip):
        t = nb.get_thread_id()
        ra = s * STRIP
        n = _near_strip(arc, arc_closed, target, closed, x0, y0, w, src, reg, reach, far, ra,
                        min(ra + STRIP, h), s * cap, rows, cols, scratch[t, 0], scratch[t, 1],
                        scratch[t, 2], scratch[t, 3])
        counts[s] = n - s * cap
    _compact(counts, cap, cols)
    return _compact(counts, cap, rows)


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


# (a helper inlined into both kernels: Numba's IR inlining keeps them as fast as the loops
# written out, with the bounds tests where LLVM sees them guard the reads)
@nb.njit(cache=True, fastmath=False, inline="always")
def _masked_bilinear(src, ck, r, c, least, acc):
    """The coarse grid's bilinear read at fine pixel (r, c)'s centre, ((r + 0.5) / 2 − 0.5,
    (c + 0.5) / 2 − 0.5), over the cells whose ``ck`` ((H, W)) is not 0: returns the sum of
    their weights and adds weight x ``src`` ((H, W, nch)) into ``acc`` ((nch,)) for those
    whose ``ck`` is at least ``least`` (1: all of them; 2: the free ones); corners
    (dy outer, dx inner) in increasing order."""
    H, W = ck.shape
    y = (r + 0.5) * 0.5 - 0.5
    x = (c + 0.5) * 0.5 - 0.5
    y0 = int(np.floor(y))
    x0 = int(np.floor(x))
    fy = y - y0
    fx = x - x0
    tot = 0.0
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
            if ck[yy, xx] >= least:
                for k in range(acc.shape[0]):
                    acc[k] += wgt * src[yy, xx, k]
    return tot


@nb.njit(cache=True, fastmath=False)
def refine_kernel(cu, ck, u, kind):
    """One pyramid level down: every free pixel (r, c) of ``u`` gets the coarse solution
    bilinearly at ((r + 0.5) / 2 − 0.5, (c + 0.5) / 2 − 0.5), from the coarse cells whose
    ``ck`` is not 0 (weights renormalised), or the value of the cell holding it when none is."""
    h, w, nch = u.shape
    for r in range(h):
        for c in range(w):
            if kind[r, c] != 2:
                continue
            for k in range(nch):
                u[r, c, k] = 0.0
            tot = _masked_bilinear(cu, ck, r, c, 1, u[r, c])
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
    for r in range(h):
        for c in range(w):
            if kind[r, c] != 2:
                continue
            acc = np.zeros(nch)
            tot = _masked_bilinear(ce, ck, r, c, 2, acc)
            for k in range(nch):
                if tot > 0.0:
                    u[r, c, k] += acc[k] / tot
                elif ck[r // 2, c // 2] == 2:
                    u[r, c, k] += ce[r // 2, c // 2, k]


# -- outline: the layer's and the under picture's local means over the band ----------------


@nb.njit(cache=True, fastmath=False, parallel=True)
def band_means_kernel(row_start, bcols, y0, rows, cols, g, values, under, mean_l, mean_u,
                      scratch_j, scratch_w):
    """For each listed pixel i at picture (rows[i], cols[i]) (mean_l, mean_u: one row each):
    the means of ``values`` and ``under`` ((n, C), one row per band pixel) over the band's
    pixels within the Gaussian's reach, weighted g[dy + R] g[dx + R] (``g`` of length
    2R + 1) and normalised by the weights the band holds (dy outer, dx inner, in increasing
    order). The band's pixels are in row order: those of picture row y0 + k are
    row_start[k]:row_start[k + 1], their columns ``bcols`` increasing (a binary search
    finds each row's first one in reach: no window-sized table). Each pixel's neighbours
    and weights are gathered first (``scratch_j``, ``scratch_w``: a row of (2R + 1)^2 per
    thread of the pool), then each channel summed over them in that order in a register."""
    nch = values.shape[1]
    nrows = row_start.shape[0] - 1
    R = (g.shape[0] - 1) // 2
    for i in nb.prange(rows.shape[0]):
        t = nb.get_thread_id()
        js = scratch_j[t]
        ws = scratch_w[t]
        r = rows[i]
        c = cols[i]
        m = 0
        wsum = 0.0
        for dy in range(-R, R + 1):
            iy = r + dy - y0
            if iy < 0 or iy >= nrows:
                continue
            lo = row_start[iy]
            hi = row_start[iy + 1]
            while lo < hi:  # the first pixel of the row at column >= c - R
                mid = (lo + hi) // 2
                if bcols[mid] < c - R:
                    lo = mid + 1
                else:
                    hi = mid
            gy = g[dy + R]
            j = lo
            end = row_start[iy + 1]
            while j < end and bcols[j] <= c + R:
                wt = gy * g[bcols[j] - c + R]
                wsum += wt
                js[m] = j
                ws[m] = wt
                m += 1
                j += 1
        for k in range(nch):
            al = 0.0
            au = 0.0
            for q in range(m):
                al += ws[q] * values[js[q], k]
                au += ws[q] * under[js[q], k]
            mean_l[i, k] = al / wsum
            mean_u[i, k] = au / wsum


# -- outline: the layer blended over the picture under it ------------------------------------


@nb.njit(cache=True, fastmath=False)
def blend_kernel(picture, flat, values, under, alpha, carry, at, mean_l, mean_u, out):
    """The soft outline's composite at the band's pixels, in float32 as NumPy's arithmetic of
    compose.outline.OutlineLayer.composite: out[i] = alpha[i] values[i] + (1 − alpha[i])
    under[i]; at the carried pixels at[q] (the rows q of ``mean_l``, ``mean_u``), with
    c = carry[at[q]]: out · (1 + c (m_l / m_u − 1)) where m_l < m_u, else
    out + c (m_l − m_u); then picture[flat[i]] = out[i] (``picture``: (P, C) rows)."""
    one = np.float32(1.0)
    n, nch = values.shape
    for i in range(n):
        a = alpha[i]
        b = one - a
        for k in range(nch):
            out[i, k] = a * values[i, k] + b * under[i, k]
    for q in range(at.shape[0]):
        i = at[q]
        c = carry[i]
        for k in range(nch):
            ml = mean_l[q, k]
            mu = mean_u[q, k]
            if ml < mu:
                out[i, k] = out[i, k] * (one + c * (ml / mu - one))
            else:
                out[i, k] = out[i, k] + c * (ml - mu)
    for i in range(n):
        for k in range(nch):
            picture[flat[i], k] = out[i, k]
