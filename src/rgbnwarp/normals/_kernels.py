"""Compiled kernels of the normals stage: the masked 5-point Laplacian and its multigrid parts.

They act on the ROI's box grid (``[row, col]``) where ``free`` marks the unknowns; every
other pixel is a Dirichlet node whose value the caller has folded into the right-hand
side, so vectors are full box images that are 0 off ``free``.

Plain loops writing into arrays the caller preallocated; no validation (the wrappers in
:mod:`rgbnwarp.normals.inflate` validate, allocate and document); ``cache=True``; every
kernel has a NumPy twin in ``tests/normals/test_normals_kernels.py``.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402


@nb.njit(cache=True)
def neg_laplacian(free, x, scale, out):
    """``out = scale · (4 x − Σ neighbours)`` on ``free``, 0 elsewhere (x is 0 off ``free``)."""
    h, w = free.shape
    for r in range(h):
        for c in range(w):
            if not free[r, c]:
                out[r, c] = 0.0
                continue
            s = 4.0 * x[r, c]
            if r > 0:
                s -= x[r - 1, c]
            if r < h - 1:
                s -= x[r + 1, c]
            if c > 0:
                s -= x[r, c - 1]
            if c < w - 1:
                s -= x[r, c + 1]
            out[r, c] = scale * s


@nb.njit(cache=True)
def gauss_seidel_colour(free, b, x, scale, colour):
    """One red–black Gauss–Seidel half-sweep of ``scale · (4 x − Σ nb) = b``: the pixels
    with ``(row + col) % 2 == colour`` are set from their (other-colour) neighbours."""
    h, w = free.shape
    inv = 1.0 / (4.0 * scale)
    for r in range(h):
        for c in range((r + colour) % 2, w, 2):
            if not free[r, c]:
                continue
            s = 0.0
            if r > 0:
                s += x[r - 1, c]
            if r < h - 1:
                s += x[r + 1, c]
            if c > 0:
                s += x[r, c - 1]
            if c < w - 1:
                s += x[r, c + 1]
            x[r, c] = b[r, c] * inv + 0.25 * s


@nb.njit(cache=True)
def restrict_mean(fine, coarse_free, out):
    """``out[i, j]`` = mean of the 2 × 2 block ``fine[2i:2i+2, 2j:2j+2]`` (zero-padded)
    on ``coarse_free``, 0 elsewhere."""
    hc, wc = out.shape
    h, w = fine.shape
    for i in range(hc):
        for j in range(wc):
            if not coarse_free[i, j]:
                out[i, j] = 0.0
                continue
            s = 0.0
            for di in range(2):
                r = 2 * i + di
                if r >= h:
                    continue
                for dj in range(2):
                    c = 2 * j + dj
                    if c < w:
                        s += fine[r, c]
            out[i, j] = 0.25 * s


@nb.njit(cache=True)
def prolong_add(coarse, fine_free, x):
    """``x[r, c] += coarse[r // 2, c // 2]`` on ``fine_free`` (piecewise-constant prolongation)."""
    h, w = x.shape
    for r in range(h):
        for c in range(w):
            if fine_free[r, c]:
                x[r, c] += coarse[r // 2, c // 2]
