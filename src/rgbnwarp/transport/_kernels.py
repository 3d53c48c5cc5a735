"""Compiled kernels of the transport stage (paper section 6): bilinear sampling through the
inverse map, the normal <-> gradient conversion, normals warped through the Jacobian, and the
fused warp step.

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.transport.deform` and :mod:`rgbnwarp.transport.step` validate, allocate and
document); ``cache=True``; every kernel has a NumPy twin in ``tests/naive.py``.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402, F401  (used by the sections below)
import numpy as np  # noqa: F401

from ..light._kernels import _shade_terms, _split_value, _view_gain  # noqa: E402  (the defect's relight)


# -- deform: colour and normal transport (paper section 6) ---------------------
# The normal <-> height-gradient conversion lives here, once, as two scalar
# helpers; deform.normals_to_gradients / gradients_to_normals and the fused
# normal-warping kernel all call them.


@nb.njit(cache=True, fastmath=False, inline="always")
def normal_to_gradient(nx, ny, nz, min_nz):
    """Unit normal (OpenGL frame, y up) -> (dz/dx, dz/drow) = (-nx/nz, +ny/nz).

    n_z below ``min_nz`` (silhouettes, back-facing) is replaced by the normal of
    the same azimuth with n_z = min_nz, so the slope stays finite.
    """
    if nz >= min_nz:
        return -nx / nz, ny / nz
    rxy = np.sqrt(nx * nx + ny * ny)
    if rxy <= 0.0:
        return 0.0, 0.0
    slope = np.sqrt(1.0 - min_nz * min_nz) / min_nz
    return -nx / rxy * slope, ny / rxy * slope


@nb.njit(cache=True, fastmath=False, inline="always")
def gradient_to_normal(gx, gy):
    """(dz/dx, dz/drow) -> unit normal (-gx, +gy, 1) / sqrt(1 + |g|^2)."""
    inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    return -gx * inv, gy * inv, inv


@nb.njit(cache=True, fastmath=False, inline="always")
def warp_normal(nx, ny, nz, j00, j01, j10, j11):
    """The gradient rule g* = g . DW for g = normal_to_gradient(n) (no clamp), turned back
    by gradient_to_normal, in homogeneous form: multiplying (-g*_x, g*_y, 1) by n_z
    gives (nx j00 - ny j10, -nx j01 + ny j11, nz), which needs no division, so
    silhouettes (n_z = 0) stay exact. Returns zeros when the result is undefined."""
    ax = nx * j00 - ny * j10
    ay = -nx * j01 + ny * j11
    norm = np.sqrt(ax * ax + ay * ay + nz * nz)
    if norm <= 1e-12:
        return 0.0, 0.0, 0.0
    return ax / norm, ay / norm, nz / norm


@nb.njit(cache=True, fastmath=False, inline="always")
def warp_normal_scale(nx, ny, nz, j00, j01, j10, j11, st, r, c, rel, mx, my, px, py, has):
    """The scale depth model's normal (rgbnwarp.transport.depth): the normal of
    z* = P + m o W + s (rho o W), for the base plane P (gradient p = (px, py)), the base's
    membrane m (gradient (mx, my) read at W) and the relief rho = rel (read at W):
    G = p + (s (g - p) - (s - 1) grad m) . DW + rho grad s. s and grad s are the low-passed
    stretch's (depth.Stretch): st[r, c] = (q, t_x, t_y), q = 1/s, t = grad log s. In the
    homogeneous form of warp_normal (the normal times n_z / s; no division by n_z), with
    u = (-nx, ny) - nz (p + (1 - q) grad m):
    (-nz q px - u . DW_x - nz rel t_x, nz q py + u . DW_y + nz rel t_y, nz q). has is the
    part's share of the read (height_at): 0 where W reads the surface beyond an open L's cut,
    not the part (s = 1 and DW = I: the normal as read); between 0 and 1 where the read
    straddles the cut, s_eff = 1 + has (s - 1), DW_eff = I + has (DW - I). Zeros when
    undefined."""
    q = st[r, c, 0]
    if has < 1.0:
        # W reads the surface beyond an open L's cut (has = 0: the band beyond L), which the
        # edit does not deform: its normals as read, as the colour warp shows it (s = 1, no
        # relief, DW = I: the field is extrapolated there, its stretch not the sketch's). A
        # read straddling the cut goes between the rules by the part's share of it:
        # s_eff = 1 + has (s - 1), DW_eff = I + has (DW - I) (one rule or the other by
        # has >= 1/2 drew one-pixel streaks along L, where has flips around 1/2)
        q = q / (q + has * (1.0 - q))
        j00 = 1.0 + has * (j00 - 1.0)
        j01 = has * j01
        j10 = has * j10
        j11 = 1.0 + has * (j11 - 1.0)
    tx = st[r, c, 1]
    ty = st[r, c, 2]
    u0 = -nx - nz * (px + (1.0 - q) * mx)
    u1 = ny - nz * (py + (1.0 - q) * my)
    ax = -nz * q * px - (u0 * j00 + u1 * j10) - nz * rel * tx
    ay = nz * q * py + (u0 * j01 + u1 * j11) + nz * rel * ty
    az = nz * q
    norm = np.sqrt(ax * ax + ay * ay + az * az)
    if not norm > 1e-12:  # (also NaN)
        return 0.0, 0.0, 0.0
    return ax / norm, ay / norm, az / norm


@nb.njit(cache=True, fastmath=False, inline="always")
def height_at(z, zg, zk, zx0, zy0, x, y, h, w):
    """(relief, d m/dx, d m/drow, has) at W = (x, y), bilinear from the known corners of the
    relief box (rgbnwarp.transport.depth): ``z`` (hz, wz) the relief and ``zg`` (hz, wz, 2) the
    base membrane's gradient at picture pixels (zx0 + col, zy0 + row), ``zk`` (hz, wz) uint8
    codes, 1 where they are known, 2 on the surface beyond an open L's cut; corners clamped in
    the (h, w) picture as every sample is. Zeros where W is outside the picture or the box, or
    the known corners carry less than half the weight (no relief: no slope term). has: the
    part's share of the read: where corners beyond the cut carry weight and both codes at
    least half, the read straddles the cut: the relief and the membrane's gradient are 0 at
    the corners beyond it (renormalised over both codes) and has = (code 1 weight) / (both),
    0 when it lies beyond the cut alone; else 1."""
    xa, xb, ya, yb, fx, fy, out_, fits = _box_corners(x, y, h, w, zx0, zy0, z.shape[0], z.shape[1])
    if out_ or not fits:
        return 0.0, 0.0, 0.0, 1.0
    w00 = (1.0 - fx) * (1.0 - fy) * (zk[ya, xa] == 1)
    w01 = fx * (1.0 - fy) * (zk[ya, xb] == 1)
    w10 = (1.0 - fx) * fy * (zk[yb, xa] == 1)
    w11 = fx * fy * (zk[yb, xb] == 1)
    s = w00 + w01 + w10 + w11
    wb = ((1.0 - fx) * (1.0 - fy) * (zk[ya, xa] == 2) + fx * (1.0 - fy) * (zk[ya, xb] == 2)
          + (1.0 - fx) * fy * (zk[yb, xa] == 2) + fx * fy * (zk[yb, xb] == 2))
    share = 1.0
    if wb > 0.0 and s + wb >= 0.5:
        # straddling the cut: the surface beyond it has no relief (0 at its corners) and
        # s = 1, so the read's relief and stretch share go continuously to the carried rule
        share = s / (s + wb)
        s = s + wb
    elif s < 0.5:
        return 0.0, 0.0, 0.0, (0.0 if wb >= 0.5 else 1.0)
    inv = 1.0 / s
    return ((w00 * z[ya, xa] + w01 * z[ya, xb] + w10 * z[yb, xa] + w11 * z[yb, xb]) * inv,
            (w00 * zg[ya, xa, 0] + w01 * zg[ya, xb, 0] + w10 * zg[yb, xa, 0] + w11 * zg[yb, xb, 0]) * inv,
            (w00 * zg[ya, xa, 1] + w01 * zg[ya, xb, 1] + w10 * zg[yb, xa, 1] + w11 * zg[yb, xb, 1]) * inv, share)


@nb.njit(cache=True, fastmath=False, parallel=True)
def normals_to_gradients_kernel(normals, min_nz, out):
    h, w = normals.shape[0], normals.shape[1]
    for r in nb.prange(h):
        for c in range(w):
            nx, ny, nz = normals[r, c, 0], normals[r, c, 1], normals[r, c, 2]
            if nx == 0.0 and ny == 0.0 and nz == 0.0:
                out[r, c, 0] = 0.0
                out[r, c, 1] = 0.0
            else:
                gx, gy = normal_to_gradient(nx, ny, nz, min_nz)
                out[r, c, 0] = gx
                out[r, c, 1] = gy


@nb.njit(cache=True, fastmath=False, parallel=True)
def gradients_to_normals_kernel(g, out):
    h, w = g.shape[0], g.shape[1]
    for r in nb.prange(h):
        for c in range(w):
            nx, ny, nz = gradient_to_normal(g[r, c, 0], g[r, c, 1])
            out[r, c, 0] = nx
            out[r, c, 1] = ny
            out[r, c, 2] = nz


@nb.njit(cache=True, fastmath=False, inline="always")
def _bilinear_corners(x, y, h, w):
    """Clamped corner indices and weights of (x, y); flag reads beyond the half-pixel border."""
    outside = not (x >= -0.5 and x <= w - 0.5 and y >= -0.5 and y <= h - 0.5)
    if not (np.isfinite(x) and np.isfinite(y)):
        return 0, 0, 0, 0, 0.0, 0.0, True
    xc = min(max(x, 0.0), w - 1.0)
    yc = min(max(y, 0.0), h - 1.0)
    x0 = min(int(np.floor(xc)), max(w - 2, 0))
    y0 = min(int(np.floor(yc)), max(h - 2, 0))
    x1 = min(x0 + 1, w - 1)
    y1 = min(y0 + 1, h - 1)
    return x0, x1, y0, y1, xc - x0, yc - y0, outside


@nb.njit(cache=True, fastmath=False, inline="always")
def _box_corners(x, y, h, w, bx, by, sh, sw):
    """_bilinear_corners of (x, y) in an (h, w) picture, as indices into the (sh, sw) box at
    (bx, by); the last value says whether the box holds all four corners."""
    x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(x, y, h, w)
    x0 -= bx
    x1 -= bx
    y0 -= by
    y1 -= by
    return x0, x1, y0, y1, fx, fy, out_, not (x0 < 0 or y0 < 0 or x1 >= sw or y1 >= sh)


@nb.njit(cache=True, fastmath=False, parallel=True)
def bilinear_kernel(src, maps, where, out, outside):
    """out[r, c] = src bilinearly sampled at maps[r, c] = (x, y); edge-clamped.
    Pixels with where[r, c] == 0 are skipped (zero, not outside)."""
    h, w, nch = src.shape[0], src.shape[1], src.shape[2]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            if where[r, c] == 0:
                outside[r, c] = False
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(maps[r, c, 0], maps[r, c, 1], h, w)
            outside[r, c] = out_
            w00 = (1.0 - fx) * (1.0 - fy)
            w01 = fx * (1.0 - fy)
            w10 = (1.0 - fx) * fy
            w11 = fx * fy
            for k in range(nch):
                out[r, c, k] = (w00 * src[y0, x0, k] + w01 * src[y0, x1, k]
                                + w10 * src[y1, x0, k] + w11 * src[y1, x1, k])


@nb.njit(cache=True, fastmath=False, parallel=True)
def bilinear_known_kernel(src, known, maps, where, out, wsum, h, w, bx, by, bad):
    """Bilinear sampling that uses only ``known`` corners, renormalising their weights.

    wsum[r, c] receives the summed weight of the known corners (0: none known).
    Pixels with where[r, c] == 0 are skipped (zero weight). src and known cover the box
    at (bx, by) of an (h, w) picture (maps are in the picture's pixels); a row that would
    read outside the box gets bad[r] = 1.
    """
    nch = src.shape[2]
    sh, sw = src.shape[0], src.shape[1]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        bad[r] = 0
        for c in range(wo):
            if where[r, c] == 0:
                wsum[r, c] = 0.0
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            x0, x1, y0, y1, fx, fy, out_, fits = _box_corners(maps[r, c, 0], maps[r, c, 1], h, w,
                                                              bx, by, sh, sw)
            if not fits:
                bad[r] = 1
                wsum[r, c] = 0.0
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            w00 = (1.0 - fx) * (1.0 - fy) * known[y0, x0]
            w01 = fx * (1.0 - fy) * known[y0, x1]
            w10 = (1.0 - fx) * fy * known[y1, x0]
            w11 = fx * fy * known[y1, x1]
            s = w00 + w01 + w10 + w11
            if out_:
                s = 0.0
            wsum[r, c] = s
            if s <= 0.0:
                for k in range(nch):
                    out[r, c, k] = 0.0
                continue
            inv = 1.0 / s
            for k in range(nch):
                out[r, c, k] = (w00 * src[y0, x0, k] + w01 * src[y0, x1, k]
                                + w10 * src[y1, x0, k] + w11 * src[y1, x1, k]) * inv


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_normals_kernel(normals, known, maps, jac, where, min_weight, out, with_depth, st, zrel,
                        zg, zk, zx0, zy0, px, py):
    """Fused normal transport (paper section 6): interpolate the unit normals of the
    known corners at W(x), renormalise, apply g* = g . DW(x) (row vector times
    jac[r, c]) through warp_normal (with_depth: the scale depth model, warp_normal_scale,
    with the stretch st (Ho, Wo, 3) and the relief box zrel, zg, zk at (zx0, zy0)). Unknown or
    where[r, c] == 0 -> 0."""
    h, w = normals.shape[0], normals.shape[1]
    ho, wo = maps.shape[0], maps.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            out[r, c, 0] = 0.0
            out[r, c, 1] = 0.0
            out[r, c, 2] = 0.0
            if where[r, c] == 0:
                continue
            x0, x1, y0, y1, fx, fy, out_ = _bilinear_corners(maps[r, c, 0], maps[r, c, 1], h, w)
            if out_:
                continue
            w00 = (1.0 - fx) * (1.0 - fy) * known[y0, x0]
            w01 = fx * (1.0 - fy) * known[y0, x1]
            w10 = (1.0 - fx) * fy * known[y1, x0]
            w11 = fx * fy * known[y1, x1]
            s = w00 + w01 + w10 + w11
            if s < min_weight or s <= 0.0:
                continue
            n0 = w00 * normals[y0, x0, 0] + w01 * normals[y0, x1, 0] + w10 * normals[y1, x0, 0] + w11 * normals[y1, x1, 0]
            n1 = w00 * normals[y0, x0, 1] + w01 * normals[y0, x1, 1] + w10 * normals[y1, x0, 1] + w11 * normals[y1, x1, 1]
            n2 = w00 * normals[y0, x0, 2] + w01 * normals[y0, x1, 2] + w10 * normals[y1, x0, 2] + w11 * normals[y1, x1, 2]
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            if norm <= 1e-12:
                continue
            if with_depth:
                rel, mx, my, has = height_at(zrel, zg, zk, zx0, zy0, maps[r, c, 0], maps[r, c, 1], h, w)
                nx, ny, nz = warp_normal_scale(n0 / norm, n1 / norm, n2 / norm, jac[r, c, 0, 0],
                                               jac[r, c, 0, 1], jac[r, c, 1, 0], jac[r, c, 1, 1],
                                               st, r, c, rel, mx, my, px, py, has)
            else:
                nx, ny, nz = warp_normal(n0 / norm, n1 / norm, n2 / norm, jac[r, c, 0, 0],
                                         jac[r, c, 0, 1], jac[r, c, 1, 0], jac[r, c, 1, 1])
            out[r, c, 0] = nx
            out[r, c, 1] = ny
            out[r, c, 2] = nz


# One warp step, fused (the pipeline's path): W(x) = x + F(x) and DW = I + DF are
# formed per pixel from the field's window arrays, det(DW) is reduced per row for
# the fold-over count, and the results are written straight into the full-size
# destination picture at the pixels of Λ only; the source is a different array
# (the previous state), so reads never see this step's writes. The arithmetic is
# that of identity_map + F, bilinear_kernel and fold_count, operation for
# operation, so the outputs are the same bits.


@nb.njit(cache=True, fastmath=False, inline="always")
def _step_map(F, J, r, c, x0, y0):
    """W = (x0 + c, y0 + r) + F[r, c] and DW = I + J[r, c] at window pixel (r, c)."""
    mx = np.float64(x0 + c) + F[r, c, 0]
    my = np.float64(y0 + r) + F[r, c, 1]
    return mx, my, J[r, c, 0, 0] + 1.0, J[r, c, 0, 1], J[r, c, 1, 0], J[r, c, 1, 1] + 1.0


@nb.njit(cache=True, fastmath=False, inline="always")
def _det_update(mn, nf, j00, j01, j10, j11):
    """Running (min det(DW), count det <= 0) of a row; NaN propagates like np.min."""
    d = j00 * j11 - j01 * j10
    if d < mn or d != d:
        mn = d
    if d <= 0.0:
        nf += 1
    return mn, nf


@nb.njit(cache=True, fastmath=False, inline="always")
def _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf, bx, by, sh, sw):
    """At window pixel (r, c) of a step: W and DW, the row's det(DW) update, W's bilinear
    corners (clamped in the (h, w) picture, then indexed in the (sh, sw) box at (bx, by)) and
    weights. Returns (mn, nf, DW entries, corners, weights, outside, fits): ``fits`` is False
    when a corner lies outside the box (nothing may be read)."""
    mx, my, j00, j01, j10, j11 = _step_map(F, J, r, c, x0, y0)
    mn, nf = _det_update(mn, nf, j00, j01, j10, j11)
    xa, xb, ya, yb, fx, fy, out_, fits = _box_corners(mx, my, h, w, bx, by, sh, sw)
    return (mn, nf, j00, j01, j10, j11, xa, xb, ya, yb, (1.0 - fx) * (1.0 - fy), fx * (1.0 - fy),
            (1.0 - fx) * fy, fx * fy, out_, fits)


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_step_color_kernel(src, F, J, x0, y0, region, dst, outside, det_min, n_folded,
                           h, w, bx, by, bad):
    """Colour-only step: dst[y0 + r, x0 + c] = src bilinearly at W for window pixels
    with region[r, c] != 0; outside[r, c] flags reads beyond the half-pixel border
    (False off the region); det_min[r], n_folded[r]: per-row min det(DW) and
    count of det(DW) <= 0 over the region (inf, 0 for an empty row). ``region`` holds
    codes: bit 1 Λ, bit 2 pixels transported alike but neither counted nor flagged in
    ``outside`` (the soft band beyond L, compose.outline).

    src and dst cover the box at (bx, by) of an (h, w) picture (the whole picture: 0, 0
    and its shape): W, its corners and the clamping are the picture's, the indices the
    box's; a row that would read outside the box gets bad[r] = 1 (nothing read)."""
    nch = src.shape[2]
    sh, sw = src.shape[0], src.shape[1]
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        mn = np.inf
        nf = 0
        bad[r] = 0
        for c in range(wo):
            outside[r, c] = False
            if region[r, c] == 0:
                continue
            (mp, nq, j00, j01, j10, j11, xa, xb, ya, yb, w00, w01, w10, w11,
             out_, fits) = _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf, bx, by, sh, sw)
            counted = (region[r, c] & 1) != 0  # (code 2: the band beyond L, not counted)
            if counted:
                mn, nf = mp, nq
            if not fits:
                bad[r] = 1
                continue
            outside[r, c] = out_ and counted
            for k in range(nch):
                dst[y0 + r - by, x0 + c - bx, k] = (w00 * src[ya, xa, k] + w01 * src[ya, xb, k]
                                                    + w10 * src[yb, xa, k] + w11 * src[yb, xb, k])
        det_min[r] = mn
        n_folded[r] = nf


# The buffers of a relit step (paper sections 6-7), in one pass over Λ: the
# colour and the previous result are sampled bilinearly at W(x); albedo and
# residue with the weights of the known corners only (renormalised; known where
# they carry >= min_weight of the weight and W(x) is inside the picture); the
# known corners' unit normals are blended, renormalised and carried by
# g* = g(W) . DW (warp_normal). Same operations, order and precision as
# warp_colors, warp_masked and warp_normals on identity_map + F, then paste.
# With with_split, the residue split (light.split_residue, 12 channels) is
# carried like the residue -- the known corners' weights, renormalised, neutral
# (ratios 1, additive 0) where albedo and residue are not known -- into the
# window scratch w_split, which paste_split_kernel then writes into the split
# (the split is read at the corners, so it cannot be written in the same pass).


@nb.njit(cache=True, fastmath=False, parallel=True)
def warp_step_buffers_kernel(color, prev, use_prev, albedo, residue, normals, known, F, J, x0, y0,
                             region, min_weight, d_color, d_result, d_albedo, d_residue,
                             d_normals, d_known, outside, det_min, n_folded, split, w_split,
                             with_split, neutral, h, w, bx, by, bad, with_depth, st, zrel, zg,
                             zk, zx0, zy0, px, py):
    """Transport of every buffer of a relit step over window pixels with
    region[r, c] != 0 (see above); d_result gets the warped previous result
    (``prev``, sampled only when use_prev, else the colour sample), which
    relight_region_kernel then replaces where d_known. outside, det_min,
    n_folded as in warp_step_color_kernel (its region codes too). When with_split: w_split[r, c] (window
    scratch, (ho, wo, 12)) = split at W(x) from the known corners, ``neutral`` (12,)
    where the residue is not known (not written off the region). Every buffer covers the
    box at (bx, by) of an (h, w) picture, as in warp_step_color_kernel (bad likewise).
    When with_depth: the normals follow the scale depth model (warp_normal_scale) with the
    window's low-passed stretch st (ho, wo, 3) and the relief box zrel, zg, zk at picture
    pixel (zx0, zy0) (height_at); else the paper's rule (warp_normal), bit for bit."""
    sh, sw = color.shape[0], color.shape[1]
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        mn = np.inf
        nf = 0
        bad[r] = 0
        cw = np.empty(3, np.float32)
        pw = np.empty(3, np.float32)
        for c in range(wo):
            outside[r, c] = False
            if region[r, c] == 0:
                continue
            Y = y0 + r - by
            X = x0 + c - bx
            (mp, nq, j00, j01, j10, j11, xa, xb, ya, yb, w00, w01, w10, w11,
             out_, fits) = _step_pixel(F, J, r, c, x0, y0, h, w, mn, nf, bx, by, sh, sw)
            counted = (region[r, c] & 1) != 0  # (code 2: the band beyond L, not counted)
            if counted:
                mn, nf = mp, nq
            if not fits:
                bad[r] = 1
                continue
            outside[r, c] = out_ and counted
            for k in range(3):
                cw[k] = (w00 * color[ya, xa, k] + w01 * color[ya, xb, k]
                         + w10 * color[yb, xa, k] + w11 * color[yb, xb, k])
                d_color[Y, X, k] = cw[k]
            if use_prev:
                for k in range(3):
                    pw[k] = (w00 * prev[ya, xa, k] + w01 * prev[ya, xb, k]
                             + w10 * prev[yb, xa, k] + w11 * prev[yb, xb, k])
            else:
                for k in range(3):
                    pw[k] = cw[k]
            k00 = w00 if known[ya, xa] else 0.0
            k01 = w01 if known[ya, xb] else 0.0
            k10 = w10 if known[yb, xa] else 0.0
            k11 = w11 if known[yb, xb] else 0.0
            s = k00 + k01 + k10 + k11
            ok = not out_ and s >= min_weight and s > 0.0
            nx = np.float32(0.0)
            ny = np.float32(0.0)
            nz = np.float32(0.0)
            if ok:
                inv = 1.0 / s
                for k in range(3):
                    d_albedo[Y, X, k] = (k00 * albedo[ya, xa, k] + k01 * albedo[ya, xb, k]
                                         + k10 * albedo[yb, xa, k] + k11 * albedo[yb, xb, k]) * inv
                    d_residue[Y, X, k] = (k00 * residue[ya, xa, k] + k01 * residue[ya, xb, k]
                                          + k10 * residue[yb, xa, k] + k11 * residue[yb, xb, k]) * inv
                n0 = (k00 * normals[ya, xa, 0] + k01 * normals[ya, xb, 0]
                      + k10 * normals[yb, xa, 0] + k11 * normals[yb, xb, 0])
                n1 = (k00 * normals[ya, xa, 1] + k01 * normals[ya, xb, 1]
                      + k10 * normals[yb, xa, 1] + k11 * normals[yb, xb, 1])
                n2 = (k00 * normals[ya, xa, 2] + k01 * normals[ya, xb, 2]
                      + k10 * normals[yb, xa, 2] + k11 * normals[yb, xb, 2])
                if with_split:
                    for k in range(split.shape[2]):
                        w_split[r, c, k] = (k00 * split[ya, xa, k] + k01 * split[ya, xb, k]
                                            + k10 * split[yb, xa, k] + k11 * split[yb, xb, k]) * inv
                norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                if norm > 1e-12:
                    if with_depth:
                        mx, my = _step_map(F, J, r, c, x0, y0)[:2]
                        rel, gmx, gmy, has = height_at(zrel, zg, zk, zx0, zy0, mx, my, h, w)
                        ax, ay, az = warp_normal_scale(n0 / norm, n1 / norm, n2 / norm, j00, j01,
                                                       j10, j11, st, r, c, rel, gmx, gmy, px, py, has)
                    else:
                        ax, ay, az = warp_normal(n0 / norm, n1 / norm, n2 / norm, j00, j01, j10,
                                                 j11)
                    nx = np.float32(ax)
                    ny = np.float32(ay)
                    nz = np.float32(az)
            else:
                for k in range(3):
                    d_albedo[Y, X, k] = 0.0
                    d_residue[Y, X, k] = 0.0
                if with_split:
                    for k in range(split.shape[2]):
                        w_split[r, c, k] = neutral[k]
            d_normals[Y, X, 0] = nx
            d_normals[Y, X, 1] = ny
            d_normals[Y, X, 2] = nz
            d_known[Y, X] = ok and (nx != 0.0 or ny != 0.0 or nz != 0.0)
            for k in range(3):
                d_result[Y, X, k] = pw[k]
        det_min[r] = mn
        n_folded[r] = nf


@nb.njit(cache=True, fastmath=False, parallel=True)
def paste_split_kernel(w_split, region, x0, y0, split):
    """split[y0 + r, x0 + c, :] = w_split[r, c, :] where region[r, c] != 0."""
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        for c in range(wo):
            if region[r, c] != 0:
                for k in range(split.shape[2]):
                    split[y0 + r, x0 + c, k] = w_split[r, c, k]


@nb.njit(cache=True, fastmath=False, parallel=True)
def defect_kernel(prev, albedo, normals, known, F, x0, y0, region, params, gain_c, gain_q, h, w, bx,
                  by, split, bad):
    """split[r, c, 9:12] += prev(W) - relight(albedo(W), n(W), split[r, c]) for window pixels
    with region != 0: the interpolation defect (transport.carry_defect). W = (x0 + c, y0 + r)
    + F[r, c]; prev is read bilinearly, albedo and normals from the known corners renormalised
    (those carrying at least half the weight, W inside the half-pixel border, the normal not
    zero: else nothing is added), the normal then made unit; relight = max(0, r_a A + r_d D +
    r_s S + e) under params with the split's own ratios and e, the direct term D times the view
    gain gain_c max(n_z, NZ_MIN)^gain_q unless (gain_c, gain_q) = (1, 0). Reads within 1e-6 px of a pixel
    centre add nothing. prev, albedo, normals and known cover the box at (bx, by) of an
    (h, w) picture; a row that reads outside the box gets bad[r] = 1."""
    sh, sw = known.shape[0], known.shape[1]
    for r in nb.prange(region.shape[0]):
        bad[r] = 0
        for c in range(region.shape[1]):
            if region[r, c] == 0:
                continue
            mx = x0 + c + F[r, c, 0]
            my = y0 + r + F[r, c, 1]
            fx = mx - np.floor(mx)
            fy = my - np.floor(my)
            if min(fx, 1.0 - fx) < 1e-6 and min(fy, 1.0 - fy) < 1e-6:
                continue  # (one pixel's own values: its split renders them again)
            xa, xb, ya, yb, wx, wy, out_, fits = _box_corners(mx, my, h, w, bx, by, sh, sw)
            if not fits:
                bad[r] = 1
                continue
            w00 = (1.0 - wx) * (1.0 - wy)
            w01 = wx * (1.0 - wy)
            w10 = (1.0 - wx) * wy
            w11 = wx * wy
            k00 = w00 if known[ya, xa] else 0.0
            k01 = w01 if known[ya, xb] else 0.0
            k10 = w10 if known[yb, xa] else 0.0
            k11 = w11 if known[yb, xb] else 0.0
            ks = k00 + k01 + k10 + k11
            if out_ or ks < 0.5:
                continue
            n = np.empty(3, np.float32)
            for k in range(3):
                n[k] = np.float32((k00 * normals[ya, xa, k] + k01 * normals[ya, xb, k]
                                   + k10 * normals[yb, xa, k] + k11 * normals[yb, xb, k]) / ks)
            norm = np.sqrt(np.float64(n[0]) * n[0] + np.float64(n[1]) * n[1]
                           + np.float64(n[2]) * n[2])
            if norm <= 1e-12:
                continue
            nz = np.float64(np.float32(n[2] / norm))
            dn, lobe = _shade_terms(np.float64(np.float32(n[0] / norm)),
                                    np.float64(np.float32(n[1] / norm)), nz, params)
            if gain_c != 1.0 or gain_q != 0.0:
                dn *= _view_gain(nz, gain_c, gain_q)
            for k in range(3):
                rho = np.float64(np.float32((k00 * albedo[ya, xa, k] + k01 * albedo[ya, xb, k]
                                             + k10 * albedo[yb, xa, k]
                                             + k11 * albedo[yb, xb, k]) / ks))
                v = _split_value(split, r, c, k, rho * params[k], rho * dn * params[14 + k],
                                 params[10 + k] * lobe)
                again = np.float32(v + np.float64(split[r, c, 9 + k]))
                if again < 0.0:
                    again = np.float32(0.0)
                colour = np.float32(w00 * prev[ya, xa, k] + w01 * prev[ya, xb, k]
                                    + w10 * prev[yb, xa, k] + w11 * prev[yb, xb, k])
                split[r, c, 9 + k] = split[r, c, 9 + k] + (colour - again)


@nb.njit(cache=True, fastmath=False, parallel=True)
def read_box_kernel(F, region, x0, y0, h, w, rows):
    """Per window row r: rows[r] = (min x, max x, min y, max y) of the bilinear corners
    that a step's W = x + F reads at the region's pixels (_bilinear_corners in an (h, w)
    picture, the same clamping); (w, -1, h, -1) for a row without region pixels."""
    ho, wo = region.shape[0], region.shape[1]
    for r in nb.prange(ho):
        ax, bx_, ay, by_ = w, -1, h, -1
        for c in range(wo):
            if region[r, c] == 0:
                continue
            mx = np.float64(x0 + c) + F[r, c, 0]
            my = np.float64(y0 + r) + F[r, c, 1]
            xa, xb, ya, yb, fx, fy, out_ = _bilinear_corners(mx, my, h, w)
            ax = min(ax, xa)
            bx_ = max(bx_, xb)
            ay = min(ay, ya)
            by_ = max(by_, yb)
        rows[r, 0] = ax
        rows[r, 1] = bx_
        rows[r, 2] = ay
        rows[r, 3] = by_


# -- depth: the low-passed stretch read at pixels (transport.depth.Stretch) ---------------


@nb.njit(cache=True, fastmath=False, parallel=True)
def stretch_sample_kernel(lat, ix, wx, dx, iy, wy, dy, hl, out):
    """out[r, c] = (exp(-v), d v/dx, d v/drow) of the Catmull-Rom spline v through the
    lattice ``lat`` (ny, nx) at output pixel (r, c): taps lat[iy[r] + a, ix[c] + b] (a, b in
    0..3) with the weights wx[c, b] wy[r, a] (value), dx[c, b] wy[r, a] and wx[c, b] dy[r, a]
    (the derivatives per lattice step, divided by the spacing ``hl``). Along x first, then
    along rows, each pixel alone: a tile's pixels get the window's bits."""
    h, w = out.shape[0], out.shape[1]
    for r in nb.prange(h):
        j = iy[r]
        for c in range(w):
            i = ix[c]
            v = 0.0
            gx = 0.0
            gy = 0.0
            for a in range(4):
                sv = 0.0
                sd = 0.0
                for b in range(4):
                    t = lat[j + a, i + b]
                    sv += wx[c, b] * t
                    sd += dx[c, b] * t
                v += wy[r, a] * sv
                gx += wy[r, a] * sd
                gy += dy[r, a] * sv
            out[r, c, 0] = np.exp(-v)
            out[r, c, 1] = gx / hl
            out[r, c, 2] = gy / hl
