"""The normals stage's compiled kernels against slow NumPy twins, and the multigrid built on them."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp.normals import _kernels as K
from rgbnwarp.normals import inflate as INF

# -- NumPy twins (slow and plainly correct) ---------------------------------------------------


def neg_laplacian_np(free, x, scale):
    xp = np.pad(np.where(free, x, 0.0), 1)
    s = 4.0 * xp[1:-1, 1:-1] - xp[:-2, 1:-1] - xp[2:, 1:-1] - xp[1:-1, :-2] - xp[1:-1, 2:]
    return np.where(free, scale * s, 0.0)


def gauss_seidel_colour_np(free, b, x, scale, colour):
    x = x.copy()
    rr, cc = np.indices(free.shape)
    sel = free & ((rr + cc) % 2 == colour)
    xp = np.pad(x, 1)
    nb = xp[:-2, 1:-1] + xp[2:, 1:-1] + xp[1:-1, :-2] + xp[1:-1, 2:]
    # pixels of one colour only have neighbours of the other colour: all can be updated at once
    x[sel] = b[sel] / (4.0 * scale) + 0.25 * nb[sel]
    return x


def restrict_mean_np(fine, coarse_free):
    hc, wc = coarse_free.shape
    pad = np.zeros((2 * hc, 2 * wc))
    pad[:fine.shape[0], :fine.shape[1]] = fine
    mean = 0.25 * (pad[0::2, 0::2] + pad[1::2, 0::2] + pad[0::2, 1::2] + pad[1::2, 1::2])
    return np.where(coarse_free, mean, 0.0)


def prolong_add_np(coarse, fine_free, x):
    up = np.repeat(np.repeat(coarse, 2, axis=0), 2, axis=1)[:x.shape[0], :x.shape[1]]
    return np.where(fine_free, x + up, x)


def blob(h, w, seed):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:h, :w]
    free = ((xx - w / 2) ** 2 / (0.4 * w) ** 2 + (yy - h / 2) ** 2 / (0.4 * h) ** 2) < 1
    free &= rng.uniform(size=(h, w)) > 0.05  # holes: isolated Dirichlet nodes
    return free, rng


@pytest.mark.parametrize("shape", [(17, 23), (40, 31)])
def test_kernels_match_their_numpy_twins(shape):
    free, rng = blob(*shape, seed=3)
    x = np.where(free, rng.normal(size=shape), 0.0)
    b = np.where(free, rng.normal(size=shape), 0.0)
    out = np.empty(shape)
    K.neg_laplacian(free, x, 0.25, out)
    np.testing.assert_allclose(out, neg_laplacian_np(free, x, 0.25), atol=1e-14)
    for colour in (0, 1):
        y = x.copy()
        K.gauss_seidel_colour(free, b, y, 0.5, colour)
        np.testing.assert_allclose(y, gauss_seidel_colour_np(free, b, x, 0.5, colour), atol=1e-14)
    coarse_free = INF._coarsen(free)
    assert coarse_free.shape == (-(-shape[0] // 2), -(-shape[1] // 2))
    rc = np.empty(coarse_free.shape)
    K.restrict_mean(x, coarse_free, rc)
    np.testing.assert_allclose(rc, restrict_mean_np(x, coarse_free), atol=1e-14)
    y = x.copy()
    K.prolong_add(rc, free, y)
    np.testing.assert_allclose(y, prolong_add_np(rc, free, x), atol=1e-14)


def test_v_cycle_is_a_symmetric_positive_preconditioner():
    # CG needs M symmetric positive definite: <u, M v> = <M u, v> and <u, M u> > 0
    free, rng = blob(70, 90, seed=5)
    mg = INF._Multigrid(free)
    assert len(mg.levels) >= 2
    u = np.where(free, rng.normal(size=free.shape), 0.0)
    v = np.where(free, rng.normal(size=free.shape), 0.0)
    Mu, Mv = mg.cycle(u), mg.cycle(v)
    assert float((u * Mv).sum()) == pytest.approx(float((Mu * v).sum()), rel=1e-10)
    assert float((u * Mu).sum()) > 0
    assert not Mu[~free].any()


def test_multigrid_poisson_with_held_pixels_matches_the_direct_solve():
    free, _ = blob(150, 170, seed=8)
    mask = free.copy()
    fixed = np.zeros_like(mask)
    fixed[70:75, 40:130] = True
    fixed &= mask
    values = np.where(fixed, 300.0, 0.0)
    assert int((mask & ~fixed).sum()) > INF.DIRECT_LIMIT
    h = INF.solve_poisson(mask, fixed=fixed, fixed_values=values)
    A, index, rows, cols, B = INF._laplacian(mask, fixed)
    b = np.full(rows.size, 4.0) + B @ values.ravel()
    direct = INF.factorize_spd(A).solve(b)
    np.testing.assert_allclose(h[rows, cols], direct, rtol=0, atol=1e-6 * direct.max())
    np.testing.assert_array_equal(h[fixed], 300.0)
    assert not h[~mask].any()
