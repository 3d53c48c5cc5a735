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

__all__ = ["PROFILES", "profile_exponent", "solve_poisson", "profile_height", "gradient_to_normals",
           "height_gradient", "DIRECT_LIMIT"]

#: Named profiles and their exponent ``e`` in ``z ∝ h^e``.
PROFILES = {"round": 0.5, "flat": 0.25}

#: Unknowns up to which the Poisson system is factorised directly; larger ones
#: are solved by conjugate gradients with a two-grid preconditioner.
DIRECT_LIMIT = 20_000

_COARSE_TARGET = 10_000  # unknowns of the two-grid coarse level (factorised once)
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
        rr, cc = rows + dr, cols + dc
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        j = np.full(n, -1, dtype=np.int64)
        j[inside] = index[rr[inside], cc[inside]]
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


def _prolongation(rows, cols, shape, factor):
    """Bilinear interpolation from a grid of cell centres ``factor`` px apart to the
    pixels (rows, cols); only the coarse nodes that reach a pixel are kept."""
    h, w = shape
    hc, wc = -(-h // factor) + 1, -(-w // factor) + 1
    # coarse node (i, j) sits at fine position ((i + 0.5) factor - 0.5, ...)
    fy = (rows + 0.5) / factor - 0.5
    fx = (cols + 0.5) / factor - 0.5
    i0 = np.clip(np.floor(fy).astype(np.int64), -1, hc - 2)
    j0 = np.clip(np.floor(fx).astype(np.int64), -1, wc - 2)
    ty, tx = fy - i0, fx - j0
    i0 += 1  # shift by one so that node -1 (beyond the top/left edge) exists
    j0 += 1
    wc1 = wc + 1
    n = rows.size
    cols_, vals = [], []
    for di, dj, wt in ((0, 0, (1 - ty) * (1 - tx)), (0, 1, (1 - ty) * tx),
                       (1, 0, ty * (1 - tx)), (1, 1, ty * tx)):
        cols_.append((i0 + di) * wc1 + (j0 + dj))
        vals.append(wt)
    r = np.tile(np.arange(n), 4)
    c = np.concatenate(cols_)
    v = np.concatenate(vals)
    keep = v > 1e-12  # a node that reaches a pixel with weight 0 would make Pᵀ A P singular
    r, c, v = r[keep], c[keep], v[keep]
    used, c = np.unique(c, return_inverse=True)
    return sp.csr_matrix((v, (r, c)), shape=(n, used.size))


def _two_grid_solve(A, b, rows, cols, shape, rtol=1e-8):
    """Solve the SPD system ``A x = b`` by CG preconditioned with one symmetric
    two-grid cycle (damped Jacobi, Galerkin coarse grid ``Pᵀ A P`` with bilinear P)."""
    n = A.shape[0]
    factor = max(2, int(math.ceil(math.sqrt(n / _COARSE_TARGET))))
    P = _prolongation(rows, cols, shape, factor)
    Pt = P.T.tocsr()
    Ac = (Pt @ A @ P).tocsc()
    coarse = spla.factorized(Ac)
    dinv = 0.8 / A.diagonal()  # damped Jacobi (ω = 0.8 for the 5-point stencil)

    def cycle(r):
        z = dinv * r
        z = z + P @ coarse(Pt @ (r - A @ z))
        return z + dinv * (r - A @ z)

    M = spla.LinearOperator((n, n), matvec=cycle, dtype=np.float64)
    x0 = P @ coarse(Pt @ b)
    x, info = spla.cg(A, b, x0=x0, rtol=rtol, maxiter=500, M=M)
    if info != 0:  # pragma: no cover - the preconditioned system is well conditioned
        x = spla.spsolve(A.tocsc(), b)
    return x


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
    Up to :data:`DIRECT_LIMIT` unknowns the system is factorised (SuperLU);
    beyond, CG with a two-grid preconditioner (relative residual 1e-8).
    """
    mask = np.asarray(mask, bool)
    A, index, rows, cols, B = _laplacian(mask, fixed)
    b = np.full(rows.size, float(source))
    if B is not None:
        b = b + B @ np.where(fixed, fixed_values, 0.0).ravel()
    if rows.size <= DIRECT_LIMIT:
        x = spla.spsolve(A.tocsc(), b) if rows.size else np.zeros(0)
    else:
        x = _two_grid_solve(A, b, rows, cols, mask.shape)
    h = np.zeros(mask.shape)
    h[rows, cols] = x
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
