"""rgbnwarp.capture._kernels against slow, plainly written NumPy twins."""

from __future__ import annotations

import math

import numpy as np

from rgbnwarp.capture import _kernels as K


def naive_robust_ps(obs, bad, lights, lo, hi, min_band, cauchy, tau, iters):
    """One pixel at a time, with np.linalg.solve: the rules of the kernel, spelled out."""
    P, nK = bad.shape
    normals = np.zeros((P, 3))
    albedo = np.zeros((P, 3))
    counts = np.zeros((P, 4), np.int64)
    resid = np.full(P, np.nan)

    def fit(g, w):
        A = (w[:, None, None] * lights[:, :, None] * lights[:, None, :]).sum(axis=0)
        if not np.trace(A) > 0:
            return None
        eig = np.linalg.eigvalsh(A)
        # the kernel's Cholesky refuses pivots below 1e-9 of the trace; an eigenvalue that
        # small is where it would (the cases tested are far from that edge either way)
        if eig[0] <= 1e-9 * np.trace(A):
            return None
        return np.linalg.solve(A, (w * g) @ lights)

    def weights(g, window, b):
        rho = np.linalg.norm(b)
        pred = lights @ b
        w = 1.0 / (1.0 + ((g - pred) / (cauchy * rho)) ** 2)
        return np.where(window & (pred > tau * rho), w, 0.0)

    for p in range(P):
        g = obs[p].astype(np.float64).sum(axis=1) / 3.0
        flags = bad[p]
        use = flags == 0
        n_dark = int((flags == 2).sum())
        if use.sum() < 3:
            use = flags != 1
            n_dark = 0
        counts[p, 2] = int((flags == 1).sum())
        ids = np.flatnonzero(use)
        nv = ids.size
        b = None
        if nv >= 3:
            order = ids[np.argsort(g[ids], kind="stable")]
            rank = np.full(nK, -1)
            rank[order] = np.arange(nv)
            start, stop = math.ceil(lo * nv), min(nv, math.ceil(hi * nv))
            if stop - start < min_band:
                stop = min(nv, start + min_band)
                start = max(0, stop - min_band)
            window = np.zeros(nK, bool)
            window[order[start:stop]] = True
            b = fit(g, window.astype(float))
            if b is None:
                window = use.copy()
                start, stop = 0, nv
                b = fit(g, window.astype(float))
            if b is not None and not np.dot(b, b) > 0:
                b = None
        if b is None:
            counts[p, 1] = n_dark
            continue
        for _ in range(iters):
            b2 = fit(g, weights(g, window, b))
            if b2 is None or not np.dot(b2, b2) > 0:
                break
            b = b2
        w = weights(g, window, b)
        rho = np.linalg.norm(b)
        n = b / rho
        normals[p] = n
        nl = lights @ n
        inw = use & window
        den = (w * nl * nl)[inw].sum()
        albedo[p] = ((w * nl)[inw][:, None] * obs[p][inw]).sum(axis=0) / den if den > 0 else 0.0
        r = g - rho * nl
        inlier = inw & (w >= 0.5)
        counts[p, 0] = inlier.sum()
        out_low = use & ~window & (rank < start)
        out_high = use & ~window & ~(rank < start)
        rej = inw & (w < 0.5)
        counts[p, 1] = n_dark + out_low.sum() + (rej & ((nl <= tau) | (r < 0))).sum()
        counts[p, 3] = out_high.sum() + (rej & ~((nl <= tau) | (r < 0))).sum()
        resid[p] = np.sqrt((r[inlier] ** 2).mean()) / rho if inlier.any() else np.nan
    return normals, albedo, counts, resid


def _random_case(rng, P=300, nK=24):
    lights = rng.normal(size=(nK, 3))
    lights[:, 2] = np.abs(lights[:, 2]) + 0.5
    lights /= np.linalg.norm(lights, axis=1, keepdims=True)
    n = rng.normal(size=(P, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.3
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rho = rng.uniform(0.2, 0.9, size=(P, 3))
    shade = np.clip(n @ lights.T, 0, None)  # (P, K)
    obs = rho[:, None, :] * shade[:, :, None]
    obs += rng.exponential(0.3, size=(P, nK, 1)) * (rng.random((P, nK, 1)) < 0.15)  # highlights
    obs *= np.where(rng.random((P, nK, 1)) < 0.1, 0.2, 1.0)  # cast shadows
    obs = np.round(obs * 64) / 64  # coarse codes: many ties, the kernel must break them alike
    bad = np.zeros((P, nK), np.uint8)
    bad[(obs >= 1.0).any(axis=2)] = K.SATURATED
    bad[(obs <= 0.0).any(axis=2) & (bad == 0)] = K.DARK
    # pixels that force the fallbacks: almost everything dark, or coplanar usable lights
    bad[0, 3:] = K.DARK
    bad[1, :] = K.SATURATED
    return obs.astype(np.float32), bad, lights


def test_robust_kernel_matches_its_numpy_twin(rng):
    obs, bad, lights = _random_case(rng)
    P = bad.shape[0]
    args = (0.1, 0.5, 6, 0.1, 0.1, 3)
    normals, albedo = np.zeros((P, 3)), np.zeros((P, 3))
    counts, resid = np.zeros((P, 4), np.int32), np.zeros(P)
    K.robust_ps(obs, bad, lights, *args, normals, albedo, counts, resid)
    n2, a2, c2, r2 = naive_robust_ps(obs, bad, lights, *args)
    np.testing.assert_allclose(normals, n2, atol=1e-9)
    np.testing.assert_allclose(albedo, a2, atol=1e-9)
    np.testing.assert_array_equal(counts, c2)
    np.testing.assert_allclose(resid, r2, atol=1e-9, equal_nan=True)
    assert (normals[1] == 0).all() and np.isnan(resid[1])  # nothing usable: unsolved
    assert np.abs(np.linalg.norm(normals[2:], axis=1) - 1).max() < 1e-12
    # every observation is classified exactly once
    assert (counts.sum(axis=1)[2:] == bad.shape[1]).all()


def test_robust_kernel_other_bands_and_no_reweighting(rng):
    obs, bad, lights = _random_case(rng, P=120, nK=12)
    for args in ((0.0, 1.0, 3, 0.05, 0.0, 0), (0.3, 0.7, 3, 0.2, 0.2, 5), (0.1, 0.4, 8, 0.1, 0.1, 2)):
        P = bad.shape[0]
        normals, albedo = np.zeros((P, 3)), np.zeros((P, 3))
        counts, resid = np.zeros((P, 4), np.int32), np.zeros(P)
        K.robust_ps(obs, bad, lights, *args, normals, albedo, counts, resid)
        n2, a2, c2, r2 = naive_robust_ps(obs, bad, lights, *args)
        np.testing.assert_allclose(normals, n2, atol=1e-9)
        np.testing.assert_allclose(albedo, a2, atol=1e-9)
        np.testing.assert_array_equal(counts, c2)


def naive_gather(raw, idx, lut, top, inv_int):
    pix = raw.reshape(-1, 3)[idx]
    vals = lut[pix] * inv_int if lut is not None else pix * inv_int
    hi = top if lut is not None else 1.0
    flags = np.where((pix <= 0).any(axis=1), K.DARK, 0)
    flags[(pix >= hi).any(axis=1)] = K.SATURATED
    return vals.astype(np.float32), flags.astype(np.uint8), bool((pix > 0).any())


def test_gather_kernels_match_numpy(rng):
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        raw = rng.integers(0, top + 1, size=(20, 30, 3)).astype(dtype)
        raw[0, :5] = 0
        raw[1, :5, 1] = top
        idx = np.flatnonzero(rng.random((20, 30)) < 0.5)
        lut = (np.arange(top + 1) / top).astype(np.float32) ** 2
        inv = np.array([1.0, 0.5, 2.0], np.float32)
        obs = np.zeros((idx.size, 4, 3), np.float32)
        bad = np.zeros((idx.size, 4), np.uint8)
        lit = K.gather_codes(raw.reshape(-1, 3), idx, lut, top, inv, 2, obs, bad)
        v, f, l2 = naive_gather(raw, idx, lut, top, inv)
        np.testing.assert_array_equal(obs[:, 2], v)
        np.testing.assert_array_equal(bad[:, 2], f)
        assert lit == l2
        assert not K.gather_codes(np.zeros((600, 3), dtype), idx, lut, top, inv, 1, obs, bad)
    raw = rng.uniform(-0.1, 1.2, size=(20, 30, 3)).astype(np.float32)
    idx = np.arange(600)
    obs = np.zeros((600, 2, 3), np.float32)
    bad = np.zeros((600, 2), np.uint8)
    inv = np.ones(3, np.float32)
    assert K.gather_floats(raw.reshape(-1, 3), idx, inv, 0, obs, bad)
    v, f, _ = naive_gather(raw, idx, None, None, inv)
    np.testing.assert_array_equal(obs[:, 0], v)
    np.testing.assert_array_equal(bad[:, 0], f)
