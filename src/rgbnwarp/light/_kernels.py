"""Compiled kernels of the light stage (paper sections 4 and 7): the Blinn–Phong model, the
residue and its split, relighting a step, and the joint Levenberg–Marquardt fit (the cast
shadows' kernels, the horizon march and the height's solvers, are in ``_shadow_kernels``).

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.light` validate, allocate and document); ``cache=True``; every kernel has a
NumPy twin in ``tests/naive.py``.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402, F401  (used by the sections below)
import numpy as np  # noqa: F401

from .._shared.compiling import declared  # noqa: E402


# Parallel kernels: the big ones are a prange over rows that calls a serial row function
# (``_<name>_row``). Numba types and lowers a parfor's body twice (in the kernel, then in the
# gufunc it makes of it), which made them the slowest compiles of a first run; a call costs
# little twice. The row index goes in as int64 (prange hands out uint64 in the gufunc), so
# the row function is compiled once. The arithmetic is the same, pixel for pixel.


# -- shading: Blinn–Phong model (paper section 4) ------------------------------
# params (float64, length 17): ambient a (3), light l = i*d (3), half vector h (3),
# shininess alpha, specular colour K_c = k_s * i * specular_color_c (3), the h.n below which
# the lobe is taken as 0 (h.n^alpha under float32's smallest normal; inf without a specular term),
# and the light's colour (3), a factor on the direct term only (rho * dn * p[14 + ch]: ones for a
# white light, and a product with 1.0 is exact, so white keeps the bits of no factor).
# A zero normal gives the ambient term only (unknown pixels, DESIGN.md).


@nb.njit(cache=True, fastmath=False, inline="always")
def _shade_terms(nx, ny, nz, p):
    """(max(l.n, 0), max(h.n, 0)^alpha) at one pixel; (0, 0) for a zero normal."""
    if nx == 0.0 and ny == 0.0 and nz == 0.0:
        return 0.0, 0.0
    dn = p[3] * nx + p[4] * ny + p[5] * nz
    hn = p[6] * nx + p[7] * ny + p[8] * nz
    lobe = hn ** p[9] if hn > p[13] else 0.0
    return (dn if dn > 0.0 else 0.0), lobe


@nb.njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(albedo, normals, params, out):
    """out[r, c, :] = Blinn–Phong(albedo, normals) as float32 (see ``shading.shade``)."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for col in range(width):
            dn, lobe = _shade_terms(np.float64(normals[r, col, 0]), np.float64(normals[r, col, 1]),
                                    np.float64(normals[r, col, 2]), params)
            for ch in range(3):
                rho = np.float64(albedo[r, col, ch])
                out[r, col, ch] = rho * params[ch] + rho * dn * params[14 + ch] + params[10 + ch] * lobe


@nb.njit(cache=True, fastmath=False, inline="always")
def _residue_px(shaded, albedo, normals, params, r, col, out):
    """out[r, col] = shaded - float32(Blinn–Phong) at one pixel, in float32."""
    dn, lobe = _shade_terms(np.float64(normals[r, col, 0]), np.float64(normals[r, col, 1]),
                            np.float64(normals[r, col, 2]), params)
    _residue_at(shaded, albedo, params, r, col, dn, lobe, out)


@nb.njit(cache=True, fastmath=False, inline="always")
def _residue_at(shaded, albedo, params, r, col, dn, lobe, out):
    """_residue_px with the pixel's (max(l.n, 0), lobe) given."""
    for ch in range(3):
        rho = np.float64(albedo[r, col, ch])
        model = np.float32(rho * params[ch] + rho * dn * params[14 + ch] + params[10 + ch] * lobe)
        out[r, col, ch] = shaded[r, col, ch] - model


@nb.njit(cache=True, fastmath=False, parallel=True)
def residue_kernel(shaded, albedo, normals, params, out):
    """out = shaded - float32(Blinn–Phong), in float32, so that shade + residue == shaded."""
    height, width = albedo.shape[0], albedo.shape[1]
    for r in nb.prange(height):
        for col in range(width):
            _residue_px(shaded, albedo, normals, params, r, col, out)


@nb.njit(cache=True, fastmath=False, parallel=True)
def relit_init_kernel(shaded, albedo, normals, mask, params, residue0, color, result, albedo1,
                      normals1, known1, residue1, split, with_split):
    """The first state of a relit warp in one pass over the picture: residue0 and residue1
    = R = residue_kernel's value where mask != 0, exactly 0 elsewhere; color, result = shaded;
    albedo1, normals1, known1 = copies of albedo, normals, mask; when with_split, split =
    split_residue_kernel's value (all outputs preallocated, so the pages are first touched
    by both threads, not by one memcpy after another)."""
    for r in nb.prange(albedo.shape[0]):
        _relit_init_row(shaded, albedo, normals, mask, params, residue0, color, result, albedo1,
                        normals1, known1, residue1, split, with_split, np.int64(r))


@nb.njit(cache=True, fastmath=False)
def _relit_init_row(shaded, albedo, normals, mask, params, residue0, color, result, albedo1,
                    normals1, known1, residue1, split, with_split, r):
    """Row ``r`` of :func:`relit_init_kernel` (see "Parallel kernels" above)."""
    for col in range(albedo.shape[1]):
        m = mask[r, col]
        known1[r, col] = m
        for ch in range(3):
            color[r, col, ch] = shaded[r, col, ch]
            result[r, col, ch] = shaded[r, col, ch]
            albedo1[r, col, ch] = albedo[r, col, ch]
            normals1[r, col, ch] = normals[r, col, ch]
        if m == 0:
            for ch in range(3):
                residue0[r, col, ch] = 0.0
            if with_split:
                _split_px(shaded, albedo, normals, m, params, r, col, split)
        else:
            # the model's terms once for the residue and its split (the same values)
            dn, lobe = _shade_terms(np.float64(normals[r, col, 0]), np.float64(normals[r, col, 1]),
                                    np.float64(normals[r, col, 2]), params)
            _residue_at(shaded, albedo, params, r, col, dn, lobe, residue0)
            if with_split:
                _split_at(shaded, albedo, params, r, col, dn, lobe, split)
        for ch in range(3):
            residue1[r, col, ch] = residue0[r, col, ch]


# -- light estimation: the joint fit (paper section 4, rgbnwarp.light.estimate) --------
# A bounded Levenberg–Marquardt solve of the full Blinn–Phong model over a few
# hundred stroke pixels, in one compiled call: SciPy's least_squares spent
# ~0.5 s per estimate in Python overhead (SVD, call-backs) for what is an
# 8-11 parameter problem. Parameters x: ambient a (3), intensity i, the
# direction's offsets (p, q) in the tangent plane of d0 (d = normalize(d0 + p e1
# + q e2)), then when specular: K (1 shared or 3 per channel) and t = log alpha.
# Residual of pixel j, channel c: w_j (model - I), one-sided where censored
# (a clipped pixel: only a model below the clipped value is an error). Robust
# (soft-L1, scale s > 0): cost 0.5 s^2 sum 2(sqrt(1 + r^2/s^2) - 1), solved by
# Gauss-Newton steps on the loss: gradient weights rho'(z), curvature weights
# rho'(z) + 2 z rho''(z) (SciPy's scaling), z = r^2/s^2, damped and accepted
# only when the cost decreases. col (3,): the light's colour, held, on the direct term (ones: white,
# the bits of no factor).
# Bounds: variables at a bound whose gradient points outward are held; steps
# are clipped into the box; hi - lo < 1e-9 holds a variable fixed.


# One signature: joint_lm_kernel passes want_jac as the literals True and False, each of which
# would otherwise be a compile of its own (as long as the fit's), besides the wrapper's bool.
@declared("void(f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], u1[::1], f8[::1], f8[::1], f8[::1], "
          "f8[::1], i8, b1, f8[::1], f8[::1], f8[:, ::1], b1)", cache=True, fastmath=False)
def _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, want_jac):
    """Residuals r (3N) and, when want_jac, the Jacobian J (3N, P) at x."""
    N = rho.shape[0]
    P = x.shape[0]
    u0 = d0[0] + x[4] * e1[0] + x[5] * e2[0]
    u1 = d0[1] + x[4] * e1[1] + x[5] * e2[1]
    u2 = d0[2] + x[4] * e1[2] + x[5] * e2[2]
    un = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    d = np.array([u0 / un, u1 / un, u2 / un])
    w = np.array([d[0], d[1], d[2] + 1.0])
    wn = max(np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), 1e-12)
    h = w / wn
    # dd/dp, dd/dq = (I - d d^T) e / |u|; dh = (I - h h^T) dd / |w|
    dd = np.empty((2, 3))
    dh = np.empty((2, 3))
    for k in range(2):
        e = e1 if k == 0 else e2
        de = d[0] * e[0] + d[1] * e[1] + d[2] * e[2]
        for m in range(3):
            dd[k, m] = (e[m] - d[m] * de) / un
        hd = h[0] * dd[k, 0] + h[1] * dd[k, 1] + h[2] * dd[k, 2]
        for m in range(3):
            dh[k, m] = (dd[k, m] - h[m] * hd) / wn
    a0, a1, a2, inten = x[0], x[1], x[2], x[3]
    alpha = np.exp(x[6 + nK]) if specular else 1.0
    for j in range(N):
        nx, ny, nz = n[j, 0], n[j, 1], n[j, 2]
        dn = nx * d[0] + ny * d[1] + nz * d[2]
        lit = dn > 0.0
        dnp = dn if lit else 0.0
        lobe = 0.0
        lobe_d = 0.0  # d lobe / d hn = alpha hn^(alpha - 1)
        lobe_t = 0.0  # d lobe / d log(alpha) = lobe alpha log(hn)
        on = False
        if specular:
            hn = nx * h[0] + ny * h[1] + nz * h[2]
            on = hn > 0.0
            if on:
                hp = max(hn, 1e-300)
                lh = np.log(hp)
                lobe = np.exp(alpha * lh)
                lobe_d = alpha * lobe / hp
                lobe_t = lobe * alpha * lh
        wt = wts[j]
        for c in range(3):
            row = 3 * j + c
            ac = a0 if c == 0 else (a1 if c == 1 else a2)
            Kc = 0.0
            if specular:
                Kc = x[6 + c] if nK == 3 else x[6]
            model = rho[j, c] * (ac + inten * dnp * col[c]) + Kc * lobe
            res = wt * (model - I[j, c])
            clamp = cens[j] != 0 and res > 0.0
            r[row] = 0.0 if clamp else res
            if not want_jac:
                continue
            for k in range(P):
                J[row, k] = 0.0
            if clamp:
                continue
            J[row, c] = wt * rho[j, c]
            J[row, 3] = wt * rho[j, c] * dnp * col[c]
            for k in range(2):
                g = 0.0
                if lit:
                    g = rho[j, c] * inten * col[c] * (nx * dd[k, 0] + ny * dd[k, 1] + nz * dd[k, 2])
                if on:
                    g += Kc * lobe_d * (nx * dh[k, 0] + ny * dh[k, 1] + nz * dh[k, 2])
                J[row, 4 + k] = wt * g
            if specular:
                J[row, 6 + (c if nK == 3 else 0)] = wt * lobe
                if on:
                    J[row, 6 + nK] = wt * Kc * lobe_t


@nb.njit(cache=True, fastmath=False)
def _robust_cost(r, fscale):
    """The loss of the residuals r: soft-L1 with scale fscale (> 0), else half their squares."""
    cost = 0.0
    if fscale > 0.0:
        s2 = fscale * fscale
        for k in range(r.shape[0]):
            cost += s2 * (np.sqrt(1.0 + r[k] * r[k] / s2) - 1.0)
    else:
        for k in range(r.shape[0]):
            cost += 0.5 * r[k] * r[k]
    return cost


# The steps of joint_lm_kernel are inlined into it (inline="always"): as separate functions
# each took its own compile, about a second more on a first run (benchmarks/README.md, arch3).
@nb.njit(cache=True, fastmath=False, inline="always")
def _loss_weights(r, J, fscale, gr, Js):
    """gr = the loss's gradient weight times r, Js = J scaled by the square root of its
    curvature weight, row by row (plain least squares: r and J themselves)."""
    M, P = Js.shape
    for row in range(M):
        og = 1.0
        oh = 1.0
        if fscale > 0.0:
            # gradient weight rho'(z) = (1 + z)^-1/2; curvature rho' + 2 z rho'' = (1 + z)^-3/2
            # (SciPy's scaling of the soft-L1 loss), z = r^2 / s^2
            og = 1.0 / np.sqrt(1.0 + r[row] * r[row] / (fscale * fscale))
            oh = og * og * og
        gr[row] = og * r[row]
        sh = np.sqrt(oh)
        for k in range(P):
            Js[row, k] = sh * J[row, k]


@nb.njit(cache=True, fastmath=False, inline="always")
def _free_variables(x, lo, hi, g, free):
    """Mark in ``free`` the variables neither fixed (lo = hi) nor held at a bound by the
    gradient; returns the largest |g| over them."""
    gmax = 0.0
    for k in range(x.shape[0]):
        fixed = hi[k] - lo[k] < 1e-9
        at_lo = x[k] <= lo[k] and g[k] > 0.0
        at_hi = x[k] >= hi[k] and g[k] < 0.0
        free[k] = not (fixed or at_lo or at_hi)
        if free[k]:
            gmax = max(gmax, abs(g[k]))
    return gmax


@nb.njit(cache=True, fastmath=False, inline="always")
def _damped_step(H, g, free, lam, A, b, step):
    """Solve (H + lam diag(H)) step = -g on the free variables by Cholesky (A, b scratch; the
    fixed ones get step 0); False when the matrix is not positive definite."""
    P = g.shape[0]
    for k in range(P):
        for m in range(P):
            A[k, m] = H[k, m] if (free[k] and free[m]) else 0.0
        if free[k]:
            A[k, k] = H[k, k] * (1.0 + lam) + 1e-300
            b[k] = -g[k]
        else:
            A[k, k] = 1.0
            b[k] = 0.0
    for k in range(P):
        s = A[k, k]
        for m in range(k):
            s -= A[k, m] * A[k, m]
        if not s > 0.0:
            return False
        A[k, k] = np.sqrt(s)
        for m in range(k + 1, P):
            t = A[m, k]
            for q in range(k):
                t -= A[m, q] * A[k, q]
            A[m, k] = t / A[k, k]
    for k in range(P):
        t = b[k]
        for m in range(k):
            t -= A[k, m] * step[m]
        step[k] = t / A[k, k]
    for k in range(P - 1, -1, -1):
        t = step[k]
        for m in range(k + 1, P):
            t -= A[m, k] * step[m]
        step[k] = t / A[k, k]
    return True


@nb.njit(cache=True, fastmath=False, inline="always")
def _trial_point(x, step, free, lo, hi, tol, xn):
    """xn = x + step on the free variables, clipped to the bounds; True when no variable
    moves by more than tol relative to itself."""
    small = True
    for k in range(x.shape[0]):
        xn[k] = min(max(x[k] + step[k], lo[k]), hi[k]) if free[k] else x[k]
        if abs(xn[k] - x[k]) > tol * (abs(x[k]) + tol):
            small = False
    return small


@nb.njit(cache=True, fastmath=False)
def joint_lm_kernel(rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, x, lo, hi, fscale, max_iter,
                    tol, r, J, info):
    """Bounded (robust) Levenberg–Marquardt of the joint light fit, x updated in place.

    rho, n, I (N, 3) float64; cens (N,) uint8; wts (N,) float64; d0, e1, e2, col (3,);
    x, lo, hi (P,); fscale > 0: soft-L1 with that scale, 0: plain least squares;
    r (3N,), J (3N, P) scratch. info (4,) receives cost, evaluations, iterations
    and 1.0 when converged (relative cost decrease or step below tol)."""
    P = x.shape[0]
    M = r.shape[0]
    _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, True)
    nfev = 1
    cost = _robust_cost(r, fscale)
    lam = 1e-3
    gr = np.empty(M)
    Js = np.empty((M, P))
    A = np.empty((P, P))
    b = np.empty(P)
    step = np.empty(P)
    xn = np.empty(P)
    free = np.empty(P, np.bool_)
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        # gradient and Gauss-Newton matrix of the loss
        _loss_weights(r, J, fscale, gr, Js)
        # new arrays, not H[:, :] = ...: a slice assignment compiles Numba's shape-mismatch
        # message (string formatting), ~5 s of the first run for the same products
        H = Js.T @ Js
        g = J.T @ gr
        gmax = _free_variables(x, lo, hi, g, free)
        if gmax <= 1e-15 * max(cost, 1e-300) or gmax == 0.0:
            converged = True
            break
        accepted = False
        while lam < 1e12:
            if not _damped_step(H, g, free, lam, A, b, step):
                lam = max(lam * 10.0, 1e-6)
                continue
            small = _trial_point(x, step, free, lo, hi, tol, xn)
            _joint_eval(xn, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, False)
            nfev += 1
            cost_new = _robust_cost(r, fscale)
            if cost_new <= cost:
                decrease = cost - cost_new
                for k in range(P):
                    x[k] = xn[k]
                cost = cost_new
                lam = max(lam / 10.0, 1e-12)
                accepted = True
                if decrease <= tol * cost or small:
                    converged = True
                break
            if small:
                converged = True
                break
            lam *= 4.0
        if not accepted:
            if lam >= 1e12:
                converged = True
            break
        _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, True)
        if converged:
            break
    _joint_eval(x, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, False)
    info[0] = _robust_cost(r, fscale)
    info[1] = nfev
    info[2] = it
    info[3] = 1.0 if converged else 0.0


# -- the light's colour (rgbnwarp.light.estimate._light_colour) -------------------------
# With the direction, the lobe and the shininess held, each channel c is a two-unknown problem
# in (a_c, i_c): r_j = w_j (rho_jc (a_c + i_c dn_j) - y_jc), y the picture less the lobe, one-sided
# where censored (a clipped pixel above the model is no error), the soft-L1 cost of the joint fit
# (scale > 0; plain least squares for scale <= 0) under lo_c <= a_c <= hi_c, i_c >= 0. Solved by
# iteratively reweighted least squares (the quadratic majorant of the soft-L1 cost at the current
# residuals, weights 1 / sqrt(1 + r^2 / s^2)), each step a bounded 2x2 solve, accepted only while
# the cost does not rise.


@nb.njit(cache=True, fastmath=False, inline="always")
def _q2(Saa, Sai, Sii, ba, bi, a, i):
    return Saa * a * a + 2.0 * Sai * a * i + Sii * i * i - 2.0 * ba * a - 2.0 * bi * i


@nb.njit(cache=True, fastmath=False)
def _box_2x2(Saa, Sai, Sii, ba, bi, lo, hi):
    """argmin of _q2 over lo <= a <= hi, i >= 0 (convex): the free optimum where feasible, else
    the best of the optima along the edges a = lo, a = hi (where finite) and i = 0."""
    det = Saa * Sii - Sai * Sai
    if det > 1e-14 * max(Saa * Sii, 1e-300):
        a = (ba * Sii - bi * Sai) / det
        i = (Saa * bi - Sai * ba) / det
        if lo <= a <= hi and i >= 0.0:
            return a, i
    best_a = 0.0
    best_i = 0.0
    best_q = np.inf
    for k in range(2):
        edge = lo if k == 0 else hi
        if not np.isfinite(edge):
            continue
        i = (bi - Sai * edge) / Sii if Sii > 0.0 else 0.0
        i = max(i, 0.0)
        q = _q2(Saa, Sai, Sii, ba, bi, edge, i)
        if q < best_q:
            best_a, best_i, best_q = edge, i, q
    a = ba / Saa if Saa > 0.0 else 0.0
    a = min(max(a, lo), hi)
    if not np.isfinite(a):
        a = lo if np.isfinite(lo) else (hi if np.isfinite(hi) else 0.0)
    q = _q2(Saa, Sai, Sii, ba, bi, a, 0.0)
    if q < best_q:
        best_a, best_i = a, 0.0
    return best_a, best_i


@nb.njit(cache=True, fastmath=False, inline="always")
def _colour_cost(rho, dn, y, w, cens, c, a, i, scale):
    cost = 0.0
    for j in range(rho.shape[0]):
        r = w[j] * (rho[j, c] * (a + i * dn[j]) - y[j, c])
        if cens[j] != 0 and r > 0.0:
            r = 0.0
        if scale > 0.0:
            cost += 2.0 * scale * scale * (np.sqrt(1.0 + r * r / (scale * scale)) - 1.0)
        else:
            cost += r * r
    return cost


@nb.njit(cache=True, fastmath=False)
def light_colour_kernel(rho, dn, y, w, cens, lo, hi, scale, max_iter, a, i, cost):
    """Per channel c, (a[c], i[c]) from the start given in a, i (updated in place); rho, y (N, 3),
    dn, w (N,) float64, cens (N,) uint8, lo, hi (3,); cost (2, 3) receives each channel's cost
    at the start and at the end."""
    N = rho.shape[0]
    for c in range(3):
        ac = a[c]
        ic = i[c]
        cur = _colour_cost(rho, dn, y, w, cens, c, ac, ic, scale)
        cost[0, c] = cur
        for _ in range(max_iter):
            Saa = 0.0
            Sai = 0.0
            Sii = 0.0
            ba = 0.0
            bi = 0.0
            for j in range(N):
                rr = rho[j, c]
                r = w[j] * (rr * (ac + ic * dn[j]) - y[j, c])
                if cens[j] != 0 and r >= 0.0:
                    continue  # a clipped pixel above the model: no error, no weight
                og = w[j] * w[j]
                if scale > 0.0:
                    og /= np.sqrt(1.0 + r * r / (scale * scale))
                rd = rr * dn[j]
                Saa += og * rr * rr
                Sai += og * rr * rd
                Sii += og * rd * rd
                ba += og * rr * y[j, c]
                bi += og * rd * y[j, c]
            an, inn = _box_2x2(Saa, Sai, Sii, ba, bi, lo[c], hi[c])
            new = _colour_cost(rho, dn, y, w, cens, c, an, inn, scale)
            if not new <= cur:
                break
            moved = max(abs(an - ac), abs(inn - ic))
            ac = an
            ic = inn
            cur = new
            if moved <= 1e-12 * (abs(ic) + 1e-300):
                break
        a[c] = ac
        i[c] = ic
        cost[1, c] = cur


# -- the residue split (paper section 7, rgbnwarp.light.split_residue) -------
# The model's three terms at a pixel: ambient A_c = rho_c a_c, direct D_c = rho_c max(l.n, 0) col_c
# (col the light's colour, params[14:17]),
# specular S_c = K_c max(h.n, 0)^alpha. split (H, W, 12) float32 holds, per channel, the
# ratios (r_a, r_d, r_s) of the three terms and the additive part e:
#   I = r_a A + r_d D + r_s S + e.
# A deficit (I below the model) is taken from the specular term first (an over-predicted lobe),
# then from the direct light (shadowing, visibility), then from the ambient: ratios in [0, 1].
# An excess over a predicted lobe goes to the lobe in proportion to its share of the model
# (r_s > 1, at most 2: a lobe brighter than fitted moves with the lobe); the rest is additive
# (an excess at a lit matte pixel is interreflection or a light-specific effect more often than
# an albedo error: carried as a ratio of the new light it made relighting worse on DiLiGenT).
# Where a term is below _TINY_TERM its ratio is 1.

_TINY_TERM = 1e-9
_MAX_SPEC_RATIO = 2.0


@nb.njit(cache=True, fastmath=False, inline="always")
def _terms(albedo, params, Y, X, ch, dn, lobe):
    rho = np.float64(albedo[Y, X, ch])
    return rho * params[ch], rho * dn * params[14 + ch], params[10 + ch] * lobe


@nb.njit(cache=True, fastmath=False, inline="always")
def _split_value(split, Y, X, ch, amb, dire, spec):
    """r_a A + r_d D + r_s S in float64 with the stored float32 ratios (both kernels use it)."""
    return (np.float64(split[Y, X, ch]) * amb + np.float64(split[Y, X, 3 + ch]) * dire
            + np.float64(split[Y, X, 6 + ch]) * spec)


@nb.njit(cache=True, fastmath=False)
def _f32_step(x, up):
    """The float32 next to x upward (up) or downward, through its bits (rare: no speed needed)."""
    box = np.empty(1, np.float32)
    box[0] = x
    bits = box.view(np.int32)
    if x == 0.0:
        bits[0] = 1 if up else -2147483647  # the smallest subnormals, + or -
    elif (x > 0.0) == up:
        bits[0] += 1
    else:
        bits[0] -= 1
    return box[0]


@nb.njit(cache=True, fastmath=False, inline="always")
def _split_px(shaded, albedo, normals, m, params, r, c, split):
    """split[r, c] as above where m != 0; ratios 1 and e = 0 elsewhere (no model)."""
    if m == 0:
        for ch in range(3):
            split[r, c, ch] = 1.0
            split[r, c, 3 + ch] = 1.0
            split[r, c, 6 + ch] = 1.0
            split[r, c, 9 + ch] = 0.0
        return
    dn, lobe = _shade_terms(np.float64(normals[r, c, 0]), np.float64(normals[r, c, 1]),
                            np.float64(normals[r, c, 2]), params)
    _split_at(shaded, albedo, params, r, c, dn, lobe, split)


@nb.njit(cache=True, fastmath=False, inline="always")
def _split_at(shaded, albedo, params, r, c, dn, lobe, split):
    """_split_px at a known pixel, its (max(l.n, 0), lobe) given."""
    for ch in range(3):
        amb, dire, spec = _terms(albedo, params, r, c, ch, dn, lobe)
        I = np.float64(shaded[r, c, ch])
        model = amb + dire + spec
        ra = 1.0
        rd = 1.0
        rs = 1.0
        if I < model:
            rest = I - model  # < 0
            if spec > _TINY_TERM:
                take = max(rest, -spec)
                rs = (spec + take) / spec
                rest -= take
            if dire > _TINY_TERM:
                take = max(rest, -dire)
                rd = (dire + take) / dire
                rest -= take
            if amb > _TINY_TERM:
                take = max(rest, -amb)
                ra = (amb + take) / amb
        elif spec > _TINY_TERM and model > 0.0:
            # the lobe's share of the excess moves with the lobe (at most doubling it:
            # beyond, the excess is not the lobe's error); the rest is additive
            rs = min(1.0 + (I - model) / model, _MAX_SPEC_RATIO)
        if I <= 0.0:
            # black (8-bit zeros, deep shadow): the ratio of every term present is 0,
            # exactly (a term that is 0 keeps ratio 1: a new light may still light it)
            if amb != 0.0:
                ra = 0.0
            if dire != 0.0:
                rd = 0.0
            if spec != 0.0:
                rs = 0.0
        split[r, c, ch] = np.float32(ra)
        split[r, c, 3 + ch] = np.float32(rd)
        split[r, c, 6 + ch] = np.float32(rs)
        v = _split_value(split, r, c, ch, amb, dire, spec)
        target = shaded[r, c, ch]
        split[r, c, 9 + ch] = np.float32(np.float64(target) - v)
        # float32(v + e), rounded once from float64 as relight_split_kernel does, must
        # give the input back: the float32 difference can miss by an ulp, which a
        # neighbour of it fixes (one always does: e's spacing is at most the input's)
        for _ in range(8):
            back = np.float32(v + np.float64(split[r, c, 9 + ch]))
            if back == target:
                break
            split[r, c, 9 + ch] = _f32_step(split[r, c, 9 + ch], back < target)


@nb.njit(cache=True, fastmath=False, parallel=True)
def split_residue_kernel(shaded, albedo, normals, mask, params, split):
    """split[r, c] as above where mask != 0; ratios 1 and e = 0 elsewhere (no model)."""
    for r in nb.prange(albedo.shape[0]):
        _split_residue_row(shaded, albedo, normals, mask, params, split, np.int64(r))


@nb.njit(cache=True, fastmath=False)
def _split_residue_row(shaded, albedo, normals, mask, params, split, r):
    """Row ``r`` of :func:`split_residue_kernel` (see "Parallel kernels" above)."""
    for c in range(albedo.shape[1]):
        _split_px(shaded, albedo, normals, mask[r, c], params, r, c, split)


NZ_MIN = 0.05  # n_z floor of the view gain (87 degrees: the slope limit of the height field)


@nb.njit(cache=True, fastmath=False, inline="always")
def _view_gain(nz, gain_c, gain_q):
    """g = gain_c max(n_z, NZ_MIN)^gain_q: the direct light's smooth, light-independent gain."""
    return gain_c * max(nz, NZ_MIN) ** gain_q


@nb.njit(cache=True, fastmath=False, parallel=True)
def relight_split_kernel(albedo, normals, split, known, region, x0, y0, params, carry_d, carry_e,
                         vis, with_vis, gain_c, gain_q, out):
    """out[y0 + r, x0 + c] = max(0, float32(r_a' A + r_d' V g D + r_s' V S + e')) for window
    pixels with region != 0 and known, where r' = 1 + carry_d (r - 1) for each ratio and
    e' = carry_e e (a new light carries a share of what the old one's photo showed:
    shadowing, a lobe's error, rim lights; 1 and 1 for the same light); V = vis[Y, X] the
    light's visibility when with_vis (cast shadows), else 1; g = gain_c max(n_z, NZ_MIN)^gain_q
    the direct light's view gain, skipped (not multiplied by 1) for (1, 0). Other pixels
    untouched."""
    for r in nb.prange(region.shape[0]):
        _relight_split_row(albedo, normals, split, known, region, x0, y0, params, carry_d, carry_e,
                           vis, with_vis, gain_c, gain_q, out, np.int64(r))


@nb.njit(cache=True, fastmath=False)
def _relight_split_row(albedo, normals, split, known, region, x0, y0, params, carry_d, carry_e,
                       vis, with_vis, gain_c, gain_q, out, r):
    """Window row ``r`` of :func:`relight_split_kernel` (see "Parallel kernels" above)."""
    Y = y0 + r
    for c in range(region.shape[1]):
        X = x0 + c
        if region[r, c] == 0 or not known[Y, X]:
            continue
        dn, lobe = _shade_terms(np.float64(normals[Y, X, 0]), np.float64(normals[Y, X, 1]),
                                np.float64(normals[Y, X, 2]), params)
        if with_vis:  # a cast shadow hides the direct light and its lobe
            seen = np.float64(vis[Y, X])
            dn *= seen
            lobe *= seen
        if gain_c != 1.0 or gain_q != 0.0:
            dn *= _view_gain(np.float64(normals[Y, X, 2]), gain_c, gain_q)
        for k in range(3):
            amb, dire, spec = _terms(albedo, params, Y, X, k, dn, lobe)
            if carry_d == 1.0:
                v = _split_value(split, Y, X, k, amb, dire, spec)
            else:
                ra = 1.0 + carry_d * (np.float64(split[Y, X, k]) - 1.0)
                rd = 1.0 + carry_d * (np.float64(split[Y, X, 3 + k]) - 1.0)
                rs = 1.0 + carry_d * (np.float64(split[Y, X, 6 + k]) - 1.0)
                v = ra * amb + rd * dire + rs * spec
            total = np.float32(v + carry_e * np.float64(split[Y, X, 9 + k]))
            out[Y, X, k] = total if total > 0.0 else np.float32(0.0)


# -- the old light's shadows out of the split (rgbnwarp.light.unshadow_split) ----------



@nb.njit(cache=True, fastmath=False, parallel=True)
def unshadow_split_kernel(split, vis, normals, gain_c, gain_q):
    """Divide the direct and lobe ratios below 1 by the old light's visibility, at most 1
    (and 1 where nothing was visible): the ratio of what the old light's visible part shows;
    then the direct ratios (of known pixels: non-zero normals) by the view gain g, unless
    (gain_c, gain_q) = (1, 0): what the gain does not explain."""
    for r in nb.prange(vis.shape[0]):
        _unshadow_split_row(split, vis, normals, gain_c, gain_q, np.int64(r))


@nb.njit(cache=True, fastmath=False)
def _unshadow_split_row(split, vis, normals, gain_c, gain_q, r):
    """Row ``r`` of :func:`unshadow_split_kernel` (see "Parallel kernels" above)."""
    with_gain = gain_c != 1.0 or gain_q != 0.0
    for c in range(vis.shape[1]):
        v = np.float64(vis[r, c])
        known = normals[r, c, 0] != 0.0 or normals[r, c, 1] != 0.0 or normals[r, c, 2] != 0.0
        g = _view_gain(np.float64(normals[r, c, 2]), gain_c, gain_q) if with_gain and known else 1.0
        for k in range(3, 9):
            ratio = np.float64(split[r, c, k])
            unknown = False
            if v < 1.0 and ratio < 1.0:
                if v > 0.0 and ratio < v:
                    ratio = ratio / v
                else:
                    ratio = 1.0  # nothing seen: the gain's guess stands (ratio 1 of g D)
                    unknown = True
            if k < 6 and g != 1.0 and not unknown:
                ratio = ratio / g
            if v < 1.0 or (k < 6 and g != 1.0):
                split[r, c, k] = np.float32(ratio)
