"""Compiled kernels of the light's cast shadows (:mod:`rgbnwarp.light.shadows`): the horizon
march toward the light over a height field, and the height's least squares (Jacobi-preconditioned
CG on a sparse matrix, and CG preconditioned by a multigrid V-cycle on the pixel grid).

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.light.shadows` validate, allocate and document); ``cache=True``; every kernel
has a NumPy twin in ``tests/naive.py``. (Apart from :mod:`rgbnwarp.light._kernels` so that
neither module is over the house's 900 lines; the parallel kernels follow its "Parallel
kernels" rule: a prange over rows calling a serial row function.)
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

# -- cast shadows (rgbnwarp.light.shadows) ---------------------------------------
# The light's visibility over a height field z (pixel units, z toward the viewer, [row, col]):
# from each known pixel, march toward the light in the image plane and keep the steepest
# occluder, s = max_t (z(p + t u) - z(p)) / t, t = 1, 2, ... px; the occluder's elevation
# atan(s) against the light's, atan2(d_z, |d_xy|), gives the visible fraction of a light disc
# of angular radius beta: clip(1/2 + (elev_light - atan s) / (2 beta), 0, 1). Occluders are
# bilinear samples whose four corners are known (off the mask nothing occludes: it is not
# modelled); the march stops at the box or once the ray is above the highest known point.


@nb.njit(cache=True, fastmath=False, parallel=True)
def horizon_visibility_kernel(z, mask, zmax, ux, uy, rise, elev, beta, out):
    """out[r, c] = the visible fraction of the light at known pixels (1 elsewhere); (ux, uy):
    the unit step toward the light in (col, row); rise = tan(elev) (the ray's climb per px)."""
    for r in nb.prange(z.shape[0]):
        _horizon_visibility_row(z, mask, zmax, ux, uy, rise, elev, beta, out, np.int64(r))


@nb.njit(cache=True, fastmath=False)
def _horizon_visibility_row(z, mask, zmax, ux, uy, rise, elev, beta, out, r):
    """Row ``r`` of :func:`horizon_visibility_kernel` (see "Parallel kernels" above)."""
    height, width = z.shape
    for c in range(width):
        out[r, c] = 1.0
        if mask[r, c] == 0:
            continue
        z0 = z[r, c]
        best = -np.inf
        t = 1.0
        while True:
            x = c + t * ux
            y = r + t * uy
            if x < 0.0 or y < 0.0 or x > width - 1 or y > height - 1:
                break
            if z0 + t * rise > zmax:
                break
            xi = min(int(x), width - 2) if width > 1 else 0
            yi = min(int(y), height - 2) if height > 1 else 0
            x1 = min(xi + 1, width - 1)
            y1 = min(yi + 1, height - 1)
            if mask[yi, xi] != 0 and mask[yi, x1] != 0 and mask[y1, xi] != 0 and mask[y1, x1] != 0:
                fx = x - xi
                fy = y - yi
                zq = ((z[yi, xi] * (1.0 - fx) + z[yi, x1] * fx) * (1.0 - fy)
                      + (z[y1, xi] * (1.0 - fx) + z[y1, x1] * fx) * fy)
                s = (zq - z0) / t
                if s > best:
                    best = s
            t += 1.0
        if best > -np.inf:
            v = 0.5 + (elev - np.arctan(best)) / (2.0 * beta)
            out[r, c] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)


@nb.njit(cache=True, fastmath=False, parallel=True)
def _csr_times(indptr, indices, data, v, out):
    """out = M v for the CSR matrix M, rows in parallel (each row's sum in its own order)."""
    for i in nb.prange(out.shape[0]):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += data[k] * v[indices[k]]
        out[i] = s


@nb.njit(cache=True, fastmath=False)
def pcg_csr_kernel(indptr, indices, data, b, x, iterations, r, z, p, q):
    """Jacobi-preconditioned conjugate gradients on the CSR matrix (indptr, indices, data),
    ``iterations`` steps from x (updated in place); r, z, p, q: scratch of b's length. Stops
    early when the preconditioned residual is 0. The products M p run on every core
    (_csr_times); the dot products stay in one sequential order, so the result does not
    depend on the number of threads."""
    n = b.shape[0]
    inv = np.empty(n)
    for i in range(n):
        d = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            if indices[k] == i:
                d += data[k]
        inv[i] = 1.0 / d
    rz = 0.0
    _csr_times(indptr, indices, data, x, q)
    for i in range(n):
        r[i] = b[i] - q[i]
        z[i] = inv[i] * r[i]
        p[i] = z[i]
        rz += r[i] * z[i]
    for _ in range(iterations):
        if rz <= 0.0:
            break
        pq = 0.0
        _csr_times(indptr, indices, data, p, q)
        for i in range(n):
            pq += p[i] * q[i]
        alpha = rz / pq
        rz_new = 0.0
        for i in range(n):
            x[i] += alpha * p[i]
            r[i] -= alpha * q[i]
            z[i] = inv[i] * r[i]
            rz_new += r[i] * z[i]
        beta = rz_new / rz
        for i in range(n):
            p[i] = z[i] + beta * p[i]
        rz = rz_new


# -- the height's least squares by multigrid-preconditioned CG -----------------------------
# The integrator's normal equations are a graph Laplacian on the mask's 4-neighbour edges
# (free boundary). Levels are stacked in one flat array: level k is an (h_k, w_k) grid at
# offset off[k]; wx (wy) holds the weight of the edge to the right (below) neighbour, 0 where
# there is none. The flat arrays carry w_0 + 1 zero entries before level 0 and after the last
# level, so every pixel reads its 4 neighbours without a branch (a missing one has weight 0
# and a finite value). A coarse cell aggregates 2x2 fine cells (piecewise-constant
# prolongation P); its operator is P^T L P, again a weighted graph Laplacian (the fine edges
# between two aggregates summed), so every level is the same kind of grid and the V-cycle
# (forward Gauss-Seidel down, backward up, symmetric sweeps at the bottom) is symmetric: a
# valid CG preconditioner. ``dg`` is the diagonal, ``inv`` 1/dg (0 off the mask: those
# pixels stay 0).


@nb.njit(cache=True, fastmath=False)
def mg_levels_kernel(shapes, off, wx, wy, ground, dg, inv):
    """Fill the coarse levels' edge weights and ``ground`` (a weight to a fixed 0: a
    Dirichlet neighbour; 0 for the free boundary) and every level's diagonal ``dg`` and
    ``inv`` (1/diagonal, 0 where the diagonal is 0) from level 0's. ``shapes`` (K, 2) int64;
    ``off`` (K + 1,) int64 offsets into the flat arrays."""
    for k in range(shapes.shape[0]):
        h, w = shapes[k, 0], shapes[k, 1]
        o = off[k]
        if k > 0:
            hf, wf = shapes[k - 1, 0], shapes[k - 1, 1]
            of = off[k - 1]
            for i in range(h):
                for j in range(w):
                    sx = 0.0
                    sy = 0.0
                    for a in range(2):
                        fi = 2 * i + a
                        fj = 2 * j + 1  # the fine edges from column 2j+1 to 2j+2
                        if fi < hf and fj + 1 < wf:
                            sx += wx[of + fi * wf + fj]
                        fj = 2 * j + a
                        fi = 2 * i + 1
                        if fi + 1 < hf and fj < wf:
                            sy += wy[of + fi * wf + fj]
                    wx[o + i * w + j] = sx if j + 1 < w else 0.0
                    wy[o + i * w + j] = sy if i + 1 < h else 0.0
                    ground[o + i * w + j] = 0.0
            for fi in range(hf):
                for fj in range(wf):
                    ground[o + (fi // 2) * w + fj // 2] += ground[of + fi * wf + fj]
        for i in range(h):
            for j in range(w):
                p = o + i * w + j
                d = wx[p] + wy[p] + ground[p]
                if j > 0:
                    d += wx[p - 1]
                if i > 0:
                    d += wy[p - w]
                dg[p] = d
                inv[p] = 1.0 / d if d > 0.0 else 0.0


@nb.njit(cache=True, fastmath=False, inline="always")
def _mg_neighbours(wx, wy, x, p, w):
    """Sum of the edge weights times x over the 4 neighbours of flat pixel p (row length w)."""
    return wx[p] * x[p + 1] + wy[p] * x[p + w] + wx[p - 1] * x[p - 1] + wy[p - w] * x[p - w]


@nb.njit(cache=True, fastmath=False)
def _mg_residual(n, w, o, wx, wy, dg, x, b, out):
    """out = b - L x on one level of n pixels at offset o."""
    for p in range(o, o + n):
        out[p] = b[p] - dg[p] * x[p] + _mg_neighbours(wx, wy, x, p, w)


@nb.njit(cache=True, fastmath=False)
def _mg_sweep(n, w, o, wx, wy, inv, x, b, forward):
    """One Gauss-Seidel sweep on one level, lexicographic (forward) or reversed."""
    if forward:
        for p in range(o, o + n):
            x[p] = (b[p] + _mg_neighbours(wx, wy, x, p, w)) * inv[p]
    else:
        for p in range(o + n - 1, o - 1, -1):
            x[p] = (b[p] + _mg_neighbours(wx, wy, x, p, w)) * inv[p]


@nb.njit(cache=True, fastmath=False)
def _mg_vcycle(shapes, off, wx, wy, dg, inv, b, x, r, sweeps, coarse_sweeps, boost):
    """x = M b on level 0 (one symmetric V-cycle from x = 0); b, x, r span every level."""
    K = shapes.shape[0]
    for p in range(off[0], off[1]):
        x[p] = 0.0
    for k in range(K - 1):
        o = off[k]
        h, w = shapes[k, 0], shapes[k, 1]
        for _ in range(sweeps):
            _mg_sweep(h * w, w, o, wx, wy, inv, x, b, True)
        _mg_residual(h * w, w, o, wx, wy, dg, x, b, r)
        wc = shapes[k + 1, 1]
        oc = off[k + 1]
        for p in range(oc, off[k + 2]):
            b[p] = 0.0
            x[p] = 0.0
        for i in range(h):
            for j in range(w):
                b[oc + (i // 2) * wc + j // 2] += r[o + i * w + j]  # restriction = P^T
    o = off[K - 1]
    h, w = shapes[K - 1, 0], shapes[K - 1, 1]
    for _ in range(coarse_sweeps):
        _mg_sweep(h * w, w, o, wx, wy, inv, x, b, True)
        _mg_sweep(h * w, w, o, wx, wy, inv, x, b, False)
    for k in range(K - 2, -1, -1):
        o = off[k]
        h, w = shapes[k, 0], shapes[k, 1]
        wc = shapes[k + 1, 1]
        oc = off[k + 1]
        for i in range(h):
            for j in range(w):
                p = o + i * w + j
                if inv[p] != 0.0:
                    x[p] += boost * x[oc + (i // 2) * wc + j // 2]  # prolongation P
        for _ in range(sweeps):
            _mg_sweep(h * w, w, o, wx, wy, inv, x, b, False)


@nb.njit(cache=True, fastmath=False)
def mg_pcg_kernel(shapes, off, wx, wy, dg, inv, rhs, z, tol, max_iter, sweeps, coarse_sweeps,
                  boost, b, x, r, res, d, q):
    """Solve L z = rhs on level 0 by CG preconditioned with one V-cycle, from the start ``z``
    (updated in place), until |residual| <= tol |rhs| or ``max_iter`` steps; returns the
    steps. rhs, z, res, d, q: level 0's pixels at the same offsets as the flat arrays (their
    pads 0); b, x, r: scratch over every level, 0 in the pads. Sequential."""
    o, n = off[0], off[1] - off[0]
    w = shapes[0, 1]
    _mg_residual(n, w, o, wx, wy, dg, z, rhs, res)
    bnorm = 0.0
    for p in range(o, o + n):
        bnorm += rhs[p] * rhs[p]
    bnorm = np.sqrt(bnorm)
    if bnorm == 0.0:
        return 0
    for p in range(o, o + n):
        b[p] = res[p]
    _mg_vcycle(shapes, off, wx, wy, dg, inv, b, x, r, sweeps, coarse_sweeps, boost)
    rz = 0.0
    for p in range(o, o + n):
        d[p] = x[p]
        rz += res[p] * x[p]
    it = 0
    while it < max_iter:
        rnorm = 0.0
        for p in range(o, o + n):
            rnorm += res[p] * res[p]
        if np.sqrt(rnorm) <= tol * bnorm or rz <= 0.0:
            break
        dq = 0.0
        for p in range(o, o + n):  # q = L d
            q[p] = dg[p] * d[p] - _mg_neighbours(wx, wy, d, p, w)
            dq += d[p] * q[p]
        if not dq > 0.0:
            break
        alpha = rz / dq
        for p in range(o, o + n):
            z[p] += alpha * d[p]
            res[p] -= alpha * q[p]
            b[p] = res[p]
        _mg_vcycle(shapes, off, wx, wy, dg, inv, b, x, r, sweeps, coarse_sweeps, boost)
        rz_new = 0.0
        for p in range(o, o + n):
            rz_new += res[p] * x[p]
        beta = rz_new / rz
        rz = rz_new
        for p in range(o, o + n):
            d[p] = x[p] + beta * d[p]
        it += 1
    return it


@nb.njit(cache=True, fastmath=False)
def block_normals_kernel(n, m, factor, out, small):
    """The integrator's work grid downsampled by ``factor`` (one pass over the box): per block
    of factor x factor pixels (the box's far edges padded with unknown pixels), the mean of the
    known normals (unknown ones count as 0) renormalised, kept (``small``) where at least half
    the block is known and the mean is not ~0; 0 elsewhere. ``n`` (H, W, 3) float32/64, ``m``
    (H, W) bool, ``out`` (h, w, 3) float64, ``small`` (h, w) bool with h = ceil(H / factor)."""
    H, W = m.shape
    h, w = small.shape
    area = float(factor * factor)
    for i in range(h):
        for j in range(w):
            sx = 0.0
            sy = 0.0
            sz = 0.0
            count = 0
            for a in range(factor):
                r = i * factor + a
                if r >= H:
                    break
                for b in range(factor):
                    c = j * factor + b
                    if c >= W:
                        break
                    if m[r, c]:
                        sx += n[r, c, 0]
                        sy += n[r, c, 1]
                        sz += n[r, c, 2]
                        count += 1
            sx /= area
            sy /= area
            sz /= area
            length = np.sqrt(sx * sx + sy * sy + sz * sz)
            keep = count / area >= 0.5 and length > 1e-6
            small[i, j] = keep
            if keep:
                out[i, j, 0] = sx / length
                out[i, j, 1] = sy / length
                out[i, j, 2] = sz / length
            else:
                out[i, j, 0] = 0.0
                out[i, j, 1] = 0.0
                out[i, j, 2] = 0.0
