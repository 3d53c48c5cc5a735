"""Shape from the silhouette: inflate a mask into a smooth height field.

The height comes from a Poisson problem on the mask, ``Δh = −4`` with ``h = 0``
outside (5-point Laplacian in pixel units), followed by a profile transform
``z = s · sqrt(h_max) · (h / h_max)^e``. For a disc of radius R the Poisson
solution is ``h = R² − r²``, so the ``"round"`` profile (``e = 1/2``, ``s = 1``)
is exactly the hemisphere of radius R: its normals tilt into the image plane at
the silhouette. ``"flat"`` (``e = 1/4``) keeps the vertical silhouette and
flattens the top (a cushion). User curves enter the Poisson problem as interior
Dirichlet values (see :func:`solve_poisson`): a curve held higher than its
surroundings makes a sharp ridge, one held lower a crease.

Conventions: arrays are ``[row, col]``; the silhouette lies on the centres of
the first pixels outside the mask (the Dirichlet nodes). Heights are in pixel
units, z toward the viewer. The height gradient with respect to pixel axes is
turned into normals by :func:`gradient_to_normals` (``∂z/∂x = −n_x/n_z``,
``∂z/∂row = +n_y/n_z``, DESIGN.md).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from . import _kernels as K

__all__ = ["PROFILES", "profile_exponent", "solve_poisson", "profile_height", "gradient_to_normals",
           "height_gradient", "DIRECT_LIMIT", "factorize_spd"]

#: Named profiles and their exponent ``e`` in ``z ∝ h^e``.
PROFILES = {"round": 0.5, "flat": 0.25}

#: Unknowns up to which the Poisson system is factorised directly; larger ones
#: are solved by conjugate gradients with a multigrid preconditioner.
DIRECT_LIMIT = 4_000

_COARSE_TARGET = 2_000  # unknowns of the multigrid's coarsest level (factorised once)
_MIN_SLOPE_NZ = 1e-3  # n_z floor of the normals (a slope of 1000 px/px), see gradient_to_normals


def profile_exponent(profile) -> float:
    """The exponent ``e`` of a profile name or number (``0 < e <= 1``)."""
    if isinstance(profile, str):
        if profile not in PROFILES:
            raise InputError(f"profile must be one of {', '.join(PROFILES)} or a number in (0, 1], "
                             f"got {profile!r}")
        return PROFILES[profile]
    try:
        e = float(profile)
    except (TypeError, ValueError):
        raise InputError(f"profile must be one of {', '.join(PROFILES)} or a number in (0, 1], "
                         f"got {profile!r}") from None
    if not (math.isfinite(e) and 0 < e <= 1):
        raise InputError(f"profile exponent must be in (0, 1] (0.5 = round, 0.25 = flat), got {e}")
    return e


def factorize_spd(A):
    """SuperLU factorisation of a sparse SPD matrix (symmetric mode, AᵀA-free ordering).

    Symmetric mode with the minimum-degree ordering of ``A + Aᵀ`` and diagonal
    pivots keeps the fill of a 2-D stencil about half that of the default
    column ordering (an SPD matrix needs no pivoting).
    """
    return spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True})


def _neighbour(index, rows, cols, dr, dc):
    """The neighbour (row + dr, col + dc) of each pixel (rows, cols): ``(rr, cc, inside, j)``,
    its row and column, whether it lies inside ``index`` ((H, W)) and its unknown number
    there (−1 outside or where ``index`` holds −1)."""
    h, w = index.shape
    rr, cc = rows + dr, cols + dc
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    j = np.full(rows.size, -1, dtype=np.int64)
    j[inside] = index[rr[inside], cc[inside]]
    return rr, cc, inside, j


def _laplacian(mask, fixed=None):
    """5-point ``−Δ`` on the free pixels of ``mask`` (SPD); the neighbours that are
    outside or ``fixed`` are Dirichlet nodes. Returns (A, index image, rows, cols,
    coupling matrix to the fixed pixels' values)."""
    free = mask if fixed is None else mask & ~fixed
    rows, cols = np.nonzero(free)
    n = rows.size
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[rows, cols] = np.arange(n)
    h, w = mask.shape
    r_i, c_i, v_i = [np.arange(n)], [np.arange(n)], [np.full(n, 4.0)]
    fr, fc = [], []
    for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        rr, cc, inside, j = _neighbour(index, rows, cols, dr, dc)
        ok = j >= 0
        r_i.append(np.nonzero(ok)[0])
        c_i.append(j[ok])
        v_i.append(-np.ones(int(ok.sum())))
        if fixed is not None:
            fx = np.zeros(n, bool)
            fx[inside] = fixed[rr[inside], cc[inside]]
            fr.append(np.nonzero(fx)[0])
            fc.append(rr[fx] * w + cc[fx])
    A = sp.csr_matrix((np.concatenate(v_i), (np.concatenate(r_i), np.concatenate(c_i))), shape=(n, n))
    B = None
    if fixed is not None:
        fr_, fc_ = np.concatenate(fr), np.concatenate(fc)
        B = sp.csr_matrix((np.ones(fr_.size), (fr_, fc_)), shape=(n, h * w))
    return A, index, rows, cols, B


def _coarsen(free):
    """The next multigrid level: a 2 × 2 block is an unknown when at least two of its pixels are."""
    h, w = free.shape
    pad = np.zeros((h + h % 2, w + w % 2), np.uint8)
    pad[:h, :w] = free
    count = pad[0::2, 0::2] + pad[1::2, 0::2] + pad[0::2, 1::2] + pad[1::2, 1::2]
    return count >= 2


class _Multigrid:
    """A symmetric V-cycle for ``−Δ`` on the unknowns ``free`` of a box grid.

    Cell-centred levels (each 2 × 2 block of the level above, kept where at least
    two of its pixels are unknowns), red–black Gauss–Seidel smoothing (red then
    black before the coarse correction, black then red after, so the cycle is a
    symmetric operator), mean restriction and piecewise-constant prolongation
    (restriction = Pᵀ / 4), the operator rediscretised on each level (``−Δ`` with
    spacing 2^k, i.e. the 5-point stencil times 4^−k), the coarsest level
    (at most :data:`_COARSE_TARGET` unknowns) factorised once. Used as the
    preconditioner of CG, which makes the solve exact to its tolerance whatever
    the levels' quality.
    """

    def __init__(self, free, sweeps=2):
        self.levels = [np.ascontiguousarray(free)]
        while int(self.levels[-1].sum()) > _COARSE_TARGET and min(self.levels[-1].shape) >= 8:
            self.levels.append(_coarsen(self.levels[-1]))
        self.scales = [4.0 ** -k for k in range(len(self.levels))]
        self.sweeps = sweeps
        A, _, rows, cols, _ = _laplacian(self.levels[-1])
        self.coarse_rows, self.coarse_cols = rows, cols
        self.coarse = factorize_spd(A) if rows.size else None

    def cycle(self, r, k=0):
        """Approximate solution of ``A_k e = r`` (box image, 0 off the level's unknowns)."""
        free, s = self.levels[k], self.scales[k]
        e = np.zeros_like(r)
        if k == len(self.levels) - 1:
            if self.coarse is not None:
                e[self.coarse_rows, self.coarse_cols] = self.coarse.solve(
                    r[self.coarse_rows, self.coarse_cols]) / s
            return e
        for _ in range(self.sweeps):
            K.gauss_seidel_colour(free, r, e, s, 0)
            K.gauss_seidel_colour(free, r, e, s, 1)
        tmp = np.empty_like(r)
        K.neg_laplacian(free, e, s, tmp)
        np.subtract(r, tmp, out=tmp)
        nxt = self.levels[k + 1]
        rc = np.empty(nxt.shape)
        K.restrict_mean(tmp, nxt, rc)
        K.prolong_add(self.cycle(rc, k + 1), free, e)
        for _ in range(self.sweeps):
            K.gauss_seidel_colour(free, r, e, s, 1)
            K.gauss_seidel_colour(free, r, e, s, 0)
        return e


def _multigrid_solve(free, b, rtol=1e-8, maxiter=200):
    """Solve ``−Δx = b`` on ``free`` (box images, 0 off it) by multigrid-preconditioned CG.

    Returns the solution and the number of CG iterations."""
    free = np.ascontiguousarray(free, dtype=np.bool_)
    b = np.where(free, b, 0.0)
    mg = _Multigrid(free)
    x = np.zeros_like(b)
    r = b.copy()
    z = mg.cycle(r)
    p = z.copy()
    rz = float((r * z).sum())
    limit = rtol * float(np.sqrt((b * b).sum()))
    Ap = np.empty_like(b)
    it = 0
    while it < maxiter and float(np.sqrt((r * r).sum())) > limit:
        K.neg_laplacian(free, p, 1.0, Ap)
        alpha = rz / float((p * Ap).sum())
        x += alpha * p
        r -= alpha * Ap
        z = mg.cycle(r)
        rz_new = float((r * z).sum())
        p *= rz_new / rz
        p += z
        rz = rz_new
        it += 1
    return x, it


def solve_poisson(mask, *, fixed=None, fixed_values=None, source=4.0):
    """Solve ``−Δh = source`` on ``mask`` with ``h = 0`` outside.

    Parameters
    ----------
    mask : (H, W) bool array
        The silhouette (work on its bounding box: the cost grows with the mask).
    fixed : (H, W) bool array, optional
        Pixels inside the mask whose height is prescribed (user curves).
    fixed_values : (H, W) float array, optional
        The prescribed ``h`` at ``fixed`` pixels.
    source : float
        Right-hand side; 4 makes a disc of radius R give ``R² − r²``.

    Returns
    -------
    (H, W) float64 array
        ``h`` (0 outside the mask, ``fixed_values`` on ``fixed``).

    Notes
    -----
    Up to :data:`DIRECT_LIMIT` unknowns the system is factorised (SuperLU,
    symmetric mode); beyond, CG preconditioned by a multigrid V-cycle on the box
    grid (:class:`_Multigrid`; relative residual 1e-8).
    """
    mask = np.asarray(mask, bool)
    free = mask if fixed is None else mask & ~fixed
    if int(free.sum()) <= DIRECT_LIMIT:
        A, index, rows, cols, B = _laplacian(mask, fixed)
        b = np.full(rows.size, float(source))
        if B is not None:
            b = b + B @ np.where(fixed, fixed_values, 0.0).ravel()
        h = np.zeros(mask.shape)
        if rows.size:
            h[rows, cols] = factorize_spd(A).solve(b)
    else:
        b = np.full(mask.shape, float(source))
        if fixed is not None:
            # a fixed neighbour's value moves to the right-hand side (Dirichlet node)
            held = np.pad(np.where(fixed & mask, fixed_values, 0.0), 1)
            b += held[:-2, 1:-1] + held[2:, 1:-1] + held[1:-1, :-2] + held[1:-1, 2:]
        h, _ = _multigrid_solve(free, b)
    if fixed is not None:
        h[fixed & mask] = fixed_values[fixed & mask]
    return h


def profile_height(h, exponent, scale=1.0, hmax=None):
    """``z = scale · sqrt(h_max) · (h / h_max)^e`` and its derivative ``dz/dh``.

    Parameters
    ----------
    h : (H, W) float array
        Poisson height (>= 0).
    exponent : float
        ``e`` (0.5: round, sphere for a disc; 0.25: flat).
    scale : float
        Height scale ``s`` (1: the sphere's own height for a disc).
    hmax : float, optional
        The ``h_max`` of the formula (default ``h.max()``; a solve with user
        curves passes the free solve's, so that curve heights keep their meaning).

    Returns
    -------
    z, dz_dh : (H, W) float64 arrays
        ``dz_dh`` is 0 where ``h <= 0``.
    """
    h = np.maximum(np.asarray(h, np.float64), 0.0)
    if hmax is None:
        hmax = float(h.max()) if h.size else 0.0
    if hmax <= 0:
        return np.zeros_like(h), np.zeros_like(h)
    u = h / hmax
    k = scale * math.sqrt(hmax)
    z = k * u ** exponent
    with np.errstate(divide="ignore", invalid="ignore"):
        dz = np.where(h > 0, k * exponent * u ** (exponent - 1.0) / hmax, 0.0)
    return z, dz


def height_gradient(z, mask):
    """(∂z/∂x, ∂z/∂row) by central differences, one-sided next to unknown pixels.

    Parameters
    ----------
    z : (H, W) float array
        Height, valid where ``mask``; taken as 0 on the pixels just outside
        (the silhouette's Dirichlet nodes).
    mask : (H, W) bool array

    Returns
    -------
    gx, gy : (H, W) float64 arrays
        Derivatives along columns (x) and rows (y down), zero outside the mask.
    """
    zp = np.pad(np.where(mask, z, 0.0), 1)
    gx = 0.5 * (zp[1:-1, 2:] - zp[1:-1, :-2])
    gy = 0.5 * (zp[2:, 1:-1] - zp[:-2, 1:-1])
    return np.where(mask, gx, 0.0), np.where(mask, gy, 0.0)


def gradient_to_normals(gx, gy, mask=None):
    """Unit normals (OpenGL frame) of a height field from its pixel-axis gradient.

    Parameters
    ----------
    gx, gy : (H, W) float arrays
        ``∂z/∂x`` (along columns) and ``∂z/∂row`` (rows grow downward).
    mask : (H, W) bool array, optional
        Zero normals outside it.

    Returns
    -------
    (H, W, 3) float64 array
        ``n = (−gx, +gy, 1) / |·|``.

    Conventions
    -----------
    x right, y up, z toward the viewer; so ``∂z/∂x = −n_x/n_z`` and
    ``∂z/∂row = +n_y/n_z`` (rows go down, the frame's y goes up). Slopes are
    clamped at 1000 (``n_z >= 1e-3``), which keeps silhouettes finite.
    """
    gx = np.asarray(gx, np.float64)
    gy = np.asarray(gy, np.float64)
    slope = np.hypot(gx, gy)
    limit = math.sqrt(1.0 / _MIN_SLOPE_NZ**2 - 1.0)
    shrink = np.where(slope > limit, limit / np.maximum(slope, 1e-300), 1.0)
    gx, gy = gx * shrink, gy * shrink
    n = np.stack([-gx, gy, np.ones_like(gx)], axis=-1)
    n /= np.sqrt(1.0 + gx * gx + gy * gy)[..., None]
    if mask is not None:
        n[~np.asarray(mask, bool)] = 0.0
    return n


def downsample_mask(mask, factor):
    """Area-fraction ≥ 1/2 mask at 1/factor resolution (cv2 INTER_AREA)."""
    if factor == 1:
        return mask.copy()
    h, w = mask.shape
    size = (max(1, -(-w // factor)), max(1, -(-h // factor)))
    pad = np.zeros((size[1] * factor, size[0] * factor), np.float32)
    pad[:h, :w] = mask
    small = cv2.resize(pad, size, interpolation=cv2.INTER_AREA)
    return small >= 0.5
