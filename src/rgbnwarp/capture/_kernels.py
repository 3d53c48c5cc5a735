"""Compiled per-pixel loops of photometric stereo (Numba), private to rgbnwarp.capture.

Same rules as the stages' own ``_kernels`` modules (e.g. :mod:`rgbnwarp.field._kernels`): plain loops writing into arrays the
caller preallocated, no validation, ``cache=True``; each kernel has a slow
NumPy twin in ``tests/capture/test_capture_kernels.py`` that the tests compare with.

Observation flags (``bad``): 0 usable, 1 saturated (top code in a channel),
2 censored dark (code 0 in a channel: the true value is anywhere below one
code, so the observation says "shadow or nearly", not a number).
"""

from __future__ import annotations

import math
from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

#: Flag values of the ``bad`` array.
USABLE, SATURATED, DARK = 0, 1, 2
#: Columns of the ``counts`` output.
C_INLIER, C_SHADOW, C_SATURATED, C_BRIGHT = 0, 1, 2, 3


@nb.njit(cache=True, inline="always")
def _solve3(A, rhs, out):
    """Cholesky solve of the symmetric 3x3 system A x = rhs; False when A is (nearly) singular.

    A pivot below 1e-9 of the trace means the weighted lights span less than
    three dimensions (coplanar directions): no normal can be read from them.
    """
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    eps = 1e-9 * tr
    if not tr > 0.0:
        return False
    l00 = A[0, 0]
    if l00 <= eps:
        return False
    l00 = math.sqrt(l00)
    l10 = A[1, 0] / l00
    l20 = A[2, 0] / l00
    d1 = A[1, 1] - l10 * l10
    if d1 <= eps:
        return False
    l11 = math.sqrt(d1)
    l21 = (A[2, 1] - l20 * l10) / l11
    d2 = A[2, 2] - l20 * l20 - l21 * l21
    if d2 <= eps:
        return False
    l22 = math.sqrt(d2)
    y0 = rhs[0] / l00
    y1 = (rhs[1] - l10 * y0) / l11
    y2 = (rhs[2] - l20 * y0 - l21 * y1) / l22
    out[2] = y2 / l22
    out[1] = (y1 - l21 * out[2]) / l11
    out[0] = (y0 - l10 * out[1] - l20 * out[2]) / l00
    return True


# _weighted_fit and _reweight are functions of their own, not inlined: robust_ps calls them
# three and two times, and each inlined copy was typed and lowered anew (a third of its compile).
@nb.njit(cache=True)
def _weighted_fit(g, w, lights, A, rhs, out):
    """b minimising sum_k w_k (g_k - b . l_k)^2 into ``out``; False when singular."""
    for i in range(3):
        rhs[i] = 0.0
        for j in range(3):
            A[i, j] = 0.0
    for k in range(g.shape[0]):
        wk = w[k]
        if wk == 0.0:
            continue
        for i in range(3):
            li = wk * lights[k, i]
            rhs[i] += li * g[k]
            for j in range(3):
                A[i, j] += li * lights[k, j]
    return _solve3(A, rhs, out)


@nb.njit(cache=True)
def _reweight(g, window, lights, b, cauchy, tau, w):
    """Cauchy weights on the window's residuals, zero where n . l <= tau (attached shadow)."""
    rho = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    scale = cauchy * rho
    for k in range(g.shape[0]):
        if window[k] == 0:
            w[k] = 0.0
            continue
        pred = b[0] * lights[k, 0] + b[1] * lights[k, 1] + b[2] * lights[k, 2]
        if pred <= tau * rho:
            w[k] = 0.0
            continue
        r = (g[k] - pred) / scale
        w[k] = 1.0 / (1.0 + r * r)


@nb.njit(cache=True, parallel=True)
def robust_ps(obs, bad, lights, lo, hi, min_band, cauchy, tau, iters, normals, albedo, counts,
              resid):
    """Per-pixel robust photometric stereo (order statistics, then Cauchy IRLS).

    obs (P, K, 3) float32: intensity-normalised linear values; bad (P, K) uint8
    flags (module docstring); lights (K, 3) float64 unit directions.
    Writes normals (P, 3) (zero where unsolved), albedo (P, 3), counts (P, 4)
    int32 (inliers, shadowed, saturated, bright outliers) and resid (P,)
    (RMS inlier residual over the grey albedo; NaN where unsolved).
    The rank band is ``[ceil(lo nv), ceil(hi nv))`` of the nv usable
    observations, widened to at least ``min_band`` ranks (>= 3).
    """
    # the pixel's work is a function of its own: Numba types and lowers a parfor's body twice
    # (the kernel, then its gufunc), a call costs little twice; int64 p: one specialisation
    for p in nb.prange(bad.shape[0]):
        _robust_pixel(obs, bad, lights, lo, hi, min_band, cauchy, tau, iters, normals, albedo,
                      counts, resid, np.int64(p))


# The steps of _robust_pixel are inlined into it (inline="always"), so that a first run
# compiles one function, as before the split (benchmarks/README.md, arch3).
@nb.njit(cache=True, inline="always")
def _grey_values(obs, bad, p, g, val, idx, use):
    """Pixel ``p``'s grey values ``g`` (K,), and the usable ones (``val``, their photos ``idx``,
    flagged in ``use``); returns (usable count, saturated count, dark count)."""
    K = bad.shape[1]
    nv = 0
    n_sat = 0
    n_dark = 0
    for k in range(K):
        g[k] = (np.float64(obs[p, k, 0]) + np.float64(obs[p, k, 1])
                + np.float64(obs[p, k, 2])) / 3.0
        f = bad[p, k]
        if f == 0:
            val[nv] = g[k]
            idx[nv] = k
            use[k] = 1
            nv += 1
        elif f == 1:
            n_sat += 1
        else:
            n_dark += 1
    if nv < 3:
        # a nearly black pixel: read its zero codes as values (0) rather than give up
        nv = 0
        for k in range(K):
            if bad[p, k] != 1:
                val[nv] = g[k]
                idx[nv] = k
                use[k] = 1
                nv += 1
        n_dark = 0
    return nv, n_sat, n_dark


@nb.njit(cache=True, inline="always")
def _rank_window(val, idx, nv, lo, hi, min_band, rank, window, w):
    """Rank the ``nv`` usable values (``rank`` per photo) and put the band of ranks
    [start, stop) in the window, weight 1; returns (start, stop)."""
    order = np.argsort(val[:nv], kind="mergesort")
    for r in range(nv):
        rank[idx[order[r]]] = r
    # Order statistics: the darkest ranks are (cast or attached) shadow,
    # the brightest carry highlights and interreflections.
    start = int(math.ceil(lo * nv))
    stop = int(math.ceil(hi * nv))
    if stop > nv:
        stop = nv
    if stop - start < min_band:
        # few photos: widen the band upward, then downward, to min_band ranks
        stop = min(nv, start + min_band)
        start = max(0, stop - min_band)
    for r in range(start, stop):
        window[idx[order[r]]] = 1
        w[idx[order[r]]] = 1.0
    return start, stop


@nb.njit(cache=True, inline="always")
def _classify(obs, lights, g, use, window, rank, w, b, start, n_dark, tau, p, normals, albedo,
              counts, resid):
    """Pixel ``p``'s outputs from its final fit ``b`` = rho n and weights ``w``: the normal, the
    weighted colour albedo, each observation's class and the inlier residual."""
    K = g.shape[0]
    rho = math.sqrt(b[0] * b[0] + b[1] * b[1] + b[2] * b[2])
    n0 = b[0] / rho
    n1 = b[1] / rho
    n2 = b[2] / rho
    normals[p, 0] = n0
    normals[p, 1] = n1
    normals[p, 2] = n2
    num0 = 0.0
    num1 = 0.0
    num2 = 0.0
    den = 0.0
    n_in = 0
    n_shadow = n_dark
    n_bright = 0
    ss = 0.0
    for k in range(K):
        if use[k] == 0:
            continue
        nl = n0 * lights[k, 0] + n1 * lights[k, 1] + n2 * lights[k, 2]
        if window[k] == 0:
            # outside the rank window: below it shadow, above it highlight
            if rank[k] < start:
                n_shadow += 1
            else:
                n_bright += 1
            continue
        wk = w[k]
        num0 += wk * obs[p, k, 0] * nl
        num1 += wk * obs[p, k, 1] * nl
        num2 += wk * obs[p, k, 2] * nl
        den += wk * nl * nl
        r = g[k] - rho * nl
        if wk >= 0.5:
            n_in += 1
            ss += r * r
        elif nl <= tau or r < 0.0:
            n_shadow += 1
        else:
            n_bright += 1
    if den > 0.0:
        albedo[p, 0] = num0 / den
        albedo[p, 1] = num1 / den
        albedo[p, 2] = num2 / den
    else:
        albedo[p, 0] = 0.0
        albedo[p, 1] = 0.0
        albedo[p, 2] = 0.0
    counts[p, C_INLIER] = n_in
    counts[p, C_SHADOW] = n_shadow
    counts[p, C_BRIGHT] = n_bright
    resid[p] = math.sqrt(ss / n_in) / rho if n_in > 0 else np.nan


@nb.njit(cache=True)
def _robust_pixel(obs, bad, lights, lo, hi, min_band, cauchy, tau, iters, normals, albedo, counts,
                  resid, p):
    """Pixel ``p`` of :func:`robust_ps`."""
    K = bad.shape[1]
    g = np.empty(K)
    val = np.empty(K)
    idx = np.empty(K, np.int64)
    window = np.zeros(K, np.uint8)
    rank = np.full(K, -1, np.int64)
    use = np.zeros(K, np.uint8)
    w = np.zeros(K)
    A = np.empty((3, 3))
    rhs = np.empty(3)
    b = np.empty(3)
    b2 = np.empty(3)
    nv, n_sat, n_dark = _grey_values(obs, bad, p, g, val, idx, use)
    counts[p, C_SATURATED] = n_sat
    ok = nv >= 3
    start = 0
    if ok:
        start, _ = _rank_window(val, idx, nv, lo, hi, min_band, rank, window, w)
        ok = _weighted_fit(g, w, lights, A, rhs, b)
        if not ok:
            # the window's lights are (nearly) coplanar: fall back on every usable one
            for r in range(nv):
                window[idx[r]] = 1
                w[idx[r]] = 1.0
            start = 0
            ok = _weighted_fit(g, w, lights, A, rhs, b)
        if ok:
            ok = b[0] * b[0] + b[1] * b[1] + b[2] * b[2] > 0.0
    if not ok:
        for i in range(3):
            normals[p, i] = 0.0
            albedo[p, i] = 0.0
        counts[p, C_INLIER] = 0
        counts[p, C_SHADOW] = n_dark
        counts[p, C_BRIGHT] = 0
        resid[p] = np.nan
        return
    for it in range(iters):
        _reweight(g, window, lights, b, cauchy, tau, w)
        if not _weighted_fit(g, w, lights, A, rhs, b2):
            break  # too few lit observations left: keep the previous fit
        if not b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2] > 0.0:
            break
        for i in range(3):
            b[i] = b2[i]
    _reweight(g, window, lights, b, cauchy, tau, w)
    _classify(obs, lights, g, use, window, rank, w, b, start, n_dark, tau, p, normals, albedo,
              counts, resid)


@nb.njit(cache=True, nogil=True)
def gather_codes(raw, idx, lut, top, inv_int, k, obs, bad):
    """Masked pixels of one integer-coded photo into column k of the stack.

    raw (H*W, 3) uint8/uint16 stored codes; idx (P,) flat pixel indices;
    lut (top + 1,) code -> linear float32; inv_int (3,) reciprocal light
    intensities. Writes obs[:, k, :] (linear / intensity) and bad[:, k];
    returns whether any value is above zero (False: an all-black photo).
    """
    lit = False
    for p in range(idx.shape[0]):
        q = idx[p]
        flag = 0
        for c in range(3):
            code = raw[q, c]
            obs[p, k, c] = lut[code] * inv_int[c]
            if code >= top:
                flag = 1
                lit = True
            elif code == 0:
                if flag == 0:
                    flag = 2
            else:
                lit = True
        bad[p, k] = flag
    return lit


@nb.njit(cache=True, nogil=True)
def gather_floats(raw, idx, inv_int, k, obs, bad):
    """Same as :func:`gather_codes` for linear float photos (saturated >= 1, dark <= 0)."""
    lit = False
    for p in range(idx.shape[0]):
        q = idx[p]
        flag = 0
        for c in range(3):
            v = raw[q, c]
            obs[p, k, c] = v * inv_int[c]
            if v >= 1.0:
                flag = 1
                lit = True
            elif v <= 0.0:
                if flag == 0:
                    flag = 2
            else:
                lit = True
        bad[p, k] = flag
    return lit
