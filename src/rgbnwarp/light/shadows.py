"""Cast shadows: the surface's height integrated from its normals, and a light's visibility over it.

The paper's shading model is local (section 7: "it cannot generate cast shadows"); under a new
light that leaves the relit picture lit where the photo of that light is in shadow, and the old
light's cast shadows, carried in the residue's direct ratio, dark where the new light reaches.
Both need to know what the surface hides from a light::

    height_from_normals(n, mask)          least-squares integration of the normals' slopes
                                          (Neumann: the silhouette is free), on a work grid
                                          of at most WORK_PIXELS box pixels
      -> visibility(n, mask, d, height=)  horizon march toward the light (_shadow_kernels.py):
                                          the visible share of a small light disc, (H, W)

Conventions (README, "Conventions"): arrays ``[row, col]``; normals and light directions in the
OpenGL frame (x right, y up, z toward the viewer), directions from the surface to the light;
the camera is orthographic, so a height is in pixel units and ``dz/dx = -n_x/n_z``,
``dz/drow = +n_y/n_z``.
"""

from __future__ import annotations

import hashlib
import math

import cv2
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .._shared import parallel as _parallel
from .._shared.box import mask_box
from .._shared.recent import Recent
from ..errors import InputError
from . import _shadow_kernels

__all__ = ["height_from_normals", "visibility", "WORK_PIXELS", "MAX_SLOPE", "LIGHT_RADIUS_DEG"]

#: Box pixels (of the mask's bounding box) up to which heights and visibility are computed at
#: full resolution; a larger picture is integrated on a grid downsampled to about this many
#: and the visibility upsampled (cast shadows are smooth at that scale).
WORK_PIXELS = 1 << 18

#: Slopes are clamped at this many px per px (n_z >= 0.05, 87 degrees). At an occluding contour
#: the normals turn away from the viewer and the depth jump behind it is not in them: the
#: integrated jump is the clamped slopes' sum. A limit of 1000 (the normals stage's) raised
#: contour ridges into occluders that cast shadows nobody sees; 5 flattened real ones (DiLiGenT
#: relighting, benchmarks/README.md); 20-100 behave alike.
MAX_SLOPE = 20.0

#: Angular radius of the light in degrees: the penumbra's width, and the tolerance for the
#: normals' angular error at a grazing light (1 and 3 degrees gave the same relighting).
LIGHT_RADIUS_DEG = 2.0


def _check(normals, mask):
    normals = np.asarray(normals)
    if normals.ndim != 3 or normals.shape[2] != 3:
        raise InputError(f"normals: needs an (H, W, 3) array, got shape {normals.shape}")
    mask = np.asarray(mask)
    if mask.shape != normals.shape[:2] or mask.dtype != bool:
        raise InputError(f"mask: needs a bool array of shape {normals.shape[:2]}, got {mask.dtype} {mask.shape}")
    return normals, mask


def _box(mask):
    x0, y0, x1, y1 = mask_box(mask)
    return slice(y0, y1), slice(x0, x1)


def _work_grid(normals, mask, work_pixels=None, compiled=False):
    """Normals and mask on the box, downsampled by an integer factor to <= ``work_pixels``
    (default :data:`WORK_PIXELS`); ``compiled``: the downsampling in one compiled pass
    (``_shadow_kernels.block_normals_kernel``: the same block means up to rounding)."""
    work_pixels = WORK_PIXELS if work_pixels is None else work_pixels
    box = _box(mask)
    m = mask[box]
    factor = max(1, int(math.ceil(math.sqrt(m.size / work_pixels))))
    if compiled and factor > 1:
        size = (-(-m.shape[0] // factor), -(-m.shape[1] // factor))
        n, small = np.empty(size + (3,)), np.empty(size, bool)
        raw = normals[box]
        if raw.dtype not in (np.float32, np.float64):
            raw = raw.astype(np.float64)
        _shadow_kernels.block_normals_kernel(raw, np.ascontiguousarray(m), factor, n, small)
        return n, small, box, factor
    n = np.asarray(normals[box], np.float64) * m[..., None]
    n, m = _downsample(n, m, factor)
    return n, m, box, factor


#: Unknowns up to which the height is solved directly; a larger grid starts conjugate gradients
#: from the solution of a grid coarsened to at most this many box pixels (two-grid: the direct
#: solve of 2^18 unknowns took seconds, the editor's previews need a fraction of one).
DIRECT_PIXELS = 1 << 15
_CG_ITER = 60  # fine-grid CG steps after the coarse start (smooths what the coarse grid lacks)


def _downsample(n, m, factor):
    """Block means of the normals (renormalised) and a half-covered mask, 1/factor size."""
    if factor == 1:
        return n, m
    size = (max(1, -(-m.shape[1] // factor)), max(1, -(-m.shape[0] // factor)))
    pad = ((0, size[1] * factor - m.shape[0]), (0, size[0] * factor - m.shape[1]))
    n = np.pad(n * m[..., None], pad + ((0, 0),))
    frac = np.pad(m.astype(np.float64), pad)
    n = n.reshape(size[1], factor, size[0], factor, 3).mean((1, 3))
    frac = frac.reshape(size[1], factor, size[0], factor).mean((1, 3))
    length = np.linalg.norm(n, axis=-1)
    small = (frac >= 0.5) & (length > 1e-6)
    return np.where(small[..., None], n / np.maximum(length, 1e-12)[..., None], 0.0), small


def _slopes(n):
    """(dz/dx, dz/drow) of the normals, clamped at :data:`MAX_SLOPE`."""
    nz = np.maximum(n[..., 2], 1.0 / math.sqrt(1.0 + MAX_SLOPE**2))
    gx = -n[..., 0] / nz
    gy = n[..., 1] / nz
    slope = np.hypot(gx, gy)
    shrink = np.where(slope > MAX_SLOPE, MAX_SLOPE / np.maximum(slope, 1e-300), 1.0)
    return gx * shrink, gy * shrink


def _integrate(n, m):
    """Least-squares height of the slopes on the work grid: every pair of 4-neighbours inside
    ``m`` asks ``z_q - z_p`` = the mean slope of the two along that edge (free boundary);
    mean 0 over each connected part (a tiny ridge fixes the constant). Beyond DIRECT_PIXELS
    unknowns: CG (Jacobi-preconditioned) from the coarse grid's solution."""
    gx, gy = _slopes(n)
    index = -np.ones(m.shape, np.int64)
    rows, cols = np.nonzero(m)
    index[rows, cols] = np.arange(rows.size)
    blocks, rhs = [], []
    for axis, g in ((1, gx), (0, gy)):
        both = (m[:, :-1] & m[:, 1:]) if axis == 1 else (m[:-1, :] & m[1:, :])
        r, c = np.nonzero(both)
        r2, c2 = (r, c + 1) if axis == 1 else (r + 1, c)
        e = np.arange(r.size)
        blocks.append(sp.csr_matrix((np.r_[np.ones(r.size), -np.ones(r.size)],
                                     (np.r_[e, e], np.r_[index[r2, c2], index[r, c]])),
                                    shape=(r.size, rows.size)))
        rhs.append(0.5 * (g[r, c] + g[r2, c2]))
    A = sp.vstack(blocks).tocsr()
    b = np.concatenate(rhs)
    normal = (A.T @ A + 1e-8 * sp.identity(rows.size)).tocsc()
    if rows.size <= DIRECT_PIXELS:
        solve = spla.splu(normal, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options={"SymmetricMode": True})
        z = solve.solve(A.T @ b)
    else:
        factor = int(2 ** math.ceil(math.log2(math.sqrt(m.size / DIRECT_PIXELS))))
        coarse = _integrate(*_downsample(n, m, factor)) * factor  # in this grid's pixels
        start = cv2.resize(coarse, (coarse.shape[1] * factor, coarse.shape[0] * factor),
                           interpolation=cv2.INTER_LINEAR)[:m.shape[0], :m.shape[1]]
        z = _pcg(normal.tocsr(), A.T @ b, start[rows, cols], _CG_ITER)
    out = np.zeros(m.shape)
    out[rows, cols] = z
    count, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=4)
    for label in range(1, count):
        part = labels == label
        out[part] -= out[part].mean()
    return out


def _pcg(M, b, x, iterations):
    """Jacobi-preconditioned CG on the sparse SPD ``M``, a fixed number of steps (compiled)."""
    M = sp.csr_matrix(M)
    x = np.array(x, np.float64)
    scratch = [np.empty_like(x) for _ in range(4)]
    _shadow_kernels.pcg_csr_kernel(M.indptr.astype(np.int64), M.indices.astype(np.int64), M.data.astype(np.float64),
                            np.ascontiguousarray(b, np.float64), x, int(iterations), *scratch)
    return x


_HEIGHTS = Recent(4)  # digest of a work grid's normals and mask -> its heights (read-only)


def _digest(n, m):
    """The work grid's content and the integration's settings, as a key of :data:`_HEIGHTS`."""
    digest = hashlib.blake2b(digest_size=20)
    for part in (np.asarray(m.shape, np.int64), np.array([MAX_SLOPE, DIRECT_PIXELS, _CG_ITER], np.float64),
                 np.ascontiguousarray(m), np.ascontiguousarray(n, np.float64)):
        digest.update(part.tobytes())
    return digest.digest()


def _integrate_cached(n, m, key=None, solver="direct"):
    """:func:`_integrate` (``solver="multigrid"``: :func:`_integrate_mg`), remembered for the
    last few work grids (by content, ``key``: their :func:`_digest`): the editor relights the
    same picture under one light after another, and the surface does not change."""

    def make():
        z = _integrate(n, m) if solver == "direct" else _integrate_mg(n, m)
        z.flags.writeable = False
        return z

    key = _digest(n, m) if key is None else key
    if solver != "direct":
        key += b"multigrid" + np.array([MG_TOL, MG_SWEEPS, MG_COARSE, MG_COARSE_SWEEPS, MG_BOOST]).tobytes()
    return _HEIGHTS.get(key, make)


_SEEN = Recent(8)  # (work grid's digest, light) -> its visibility on the work grid (read-only)


def height_from_normals(normals, mask, *, work_pixels=None, solver="direct"):
    """The surface's height, integrated from its normals in the least-squares sense.

    Parameters
    ----------
    normals : (H, W, 3) float array
        Unit normals (OpenGL frame), used where ``mask``.
    mask : (H, W) bool array
        Where the normals are known.
    work_pixels : int, optional
        Largest work grid (box pixels) integrated at full resolution (default
        :data:`WORK_PIXELS`; the scale depth model, :mod:`rgbnwarp.transport.depth`, asks for
        a smaller one).
    solver : {"direct", "multigrid"}
        How the least squares is solved: a sparse factorisation (up to ``DIRECT_PIXELS``
        unknowns; beyond, a coarse start and a fixed number of CG steps), or
        :func:`integrate_multigrid` (multigrid-preconditioned CG to a relative residual of
        :data:`MG_TOL`, at any size; several times faster; the scale depth model's).

    Returns
    -------
    (H, W) float64
        Height toward the viewer in pixel units, mean 0 over each 4-connected part of the
        mask, 0 outside. Slopes are clamped at :data:`MAX_SLOPE`. A picture whose mask's
        box has more than :data:`WORK_PIXELS` pixels is integrated on a downsampled grid
        and upsampled bilinearly (heights in full-resolution pixels).

    Conventions
    -----------
    ``dz/dx = -n_x / n_z`` along columns, ``dz/drow = +n_y / n_z`` (rows go down, the
    frame's y up); the camera is orthographic.
    """
    normals, mask = _check(normals, mask)
    if solver not in ("direct", "multigrid"):
        raise InputError(f"solver: needs 'direct' or 'multigrid', got {solver!r}")
    out = np.zeros(mask.shape)
    if not mask.any():
        return out
    n, m, box, factor = _work_grid(normals, mask, None if work_pixels is None else int(work_pixels),
                                   compiled=solver == "multigrid")
    z = _integrate_cached(n, m, solver=solver) * factor if m.any() else np.zeros(m.shape)
    if factor > 1:
        rows, cols = box[0].stop - box[0].start, box[1].stop - box[1].start
        z = cv2.resize(z, (z.shape[1] * factor, z.shape[0] * factor),
                       interpolation=cv2.INTER_LINEAR)[:rows, :cols]
    out[box] = np.where(mask[box], z, 0.0)
    return out


def _march(z, m, direction):
    d = np.asarray(direction, np.float64)
    out = np.ones(m.shape, np.float32)
    flat = math.hypot(d[0], d[1])
    if flat < 1e-9 or not m.any():
        return out  # a light at the viewer (or behind it) casts no visible shadow
    ux, uy = d[0] / flat, -d[1] / flat  # toward the light in (col, row): rows go down
    elev = math.atan2(d[2], flat)
    zmax = float(z[m].max())
    z = np.ascontiguousarray(z, np.float64)
    if not z.flags.writeable:  # one specialisation: the kernel is compiled for writable arrays
        z = z.copy()
    _parallel.run(_shadow_kernels.horizon_visibility_kernel, z, np.ascontiguousarray(m).view(np.uint8), zmax,
                  ux, uy, math.tan(elev), elev, math.radians(LIGHT_RADIUS_DEG), out)
    return out


def visibility(normals, mask, direction, *, height=None):
    """The share of a distant light that each pixel sees: 0 in its cast shadow, 1 in its light.

    Parameters
    ----------
    normals : (H, W, 3) float array
        Unit normals (OpenGL frame), used where ``mask``.
    mask : (H, W) bool array
        Where the normals are known; nothing off it occludes.
    direction : (3,) float array
        Toward the light, OpenGL frame (normalised here).
    height : (H, W) float array, optional
        :func:`height_from_normals` of the same normals (computed when not given; pass it to
        test several lights on one surface). Read only when the mask's box has at most
        :data:`WORK_PIXELS` pixels; a larger picture works on its downsampled grid.

    Returns
    -------
    (H, W) float32 in [0, 1]
        The visible share of a light disc of radius :data:`LIGHT_RADIUS_DEG` above the
        horizon toward the light (1 off the mask). Attached shadows (``n . d <= 0``) are the
        shading model's and are not repeated here: only what other parts of the surface hide.

    Conventions
    -----------
    As :func:`height_from_normals`: ``[row, col]`` arrays, y up in the normal frame.
    """
    normals, mask = _check(normals, mask)
    d = np.asarray(direction, np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-12:
        raise InputError(f"direction: needs a non-zero 3-vector toward the light, got {direction!r}")
    d = d / np.linalg.norm(d)
    out = np.ones(mask.shape, np.float32)
    if not mask.any():
        return out
    box = _box(mask)
    factor = max(1, int(math.ceil(math.sqrt(mask[box].size / WORK_PIXELS))))
    if factor == 1 and height is not None:
        z = np.asarray(height, np.float64)
        if z.shape != mask.shape:
            raise InputError(f"height: needs shape {mask.shape}, got {z.shape}")
        out[box] = _march(z[box], mask[box], d)
        return out
    # on the work grid (its own heights, in its pixels: the slopes do not change; at full size the
    # box's normals and mask themselves), the surface integrated once and its shadows marched once
    # per light, both remembered by the grid's content: the editor relights one picture under one
    # light after another, and global mode asks for the old light's shadows at every call
    n, m, _, _ = _work_grid(normals, mask)
    key = _digest(n, m)
    z = _integrate_cached(n, m, key) if m.any() else np.zeros(m.shape)

    def march():
        seen = _march(z, m, d)
        seen.flags.writeable = False
        return seen

    small = _SEEN.get(key + np.r_[d, LIGHT_RADIUS_DEG].tobytes(), march)
    if factor == 1:
        out[box] = small
    else:
        rows, cols = box[0].stop - box[0].start, box[1].stop - box[1].start
        big = cv2.resize(small, (small.shape[1] * factor, small.shape[0] * factor),
                         interpolation=cv2.INTER_LINEAR)[:rows, :cols]
        out[box] = np.where(mask[box], np.clip(big, 0.0, 1.0), 1.0)
    return out


#: Relative residual at which :func:`integrate_multigrid` stops (|L z - b| <= tol |b|).
MG_TOL = 1e-8
MG_MAX_ITER = 200
MG_SWEEPS = 1  # Gauss-Seidel sweeps before and after each coarse-grid correction
MG_COARSE = 4  # levels are halved until the coarsest is at most this many pixels a side
MG_COARSE_SWEEPS = 20
MG_BOOST = 1.8  # the coarse correction's factor: a piecewise-constant P's coarse operator is
# about twice too stiff (measured on the Shell's work grid: 37 CG steps at 1, 14 at 1.7)
#: A solve whose relative residual misses MG_TOL by more than this factor (CG stopped on a
#: breakdown) is done again directly.
MG_FALLBACK = 1e3


def solve_grid_laplacian(wx, wy, ground, rhs, *, tol=MG_TOL):
    """Solve ``L z = rhs`` for a weighted graph Laplacian on a pixel grid by CG preconditioned
    with a multigrid V-cycle (``_shadow_kernels.mg_pcg_kernel``), from z = 0.

    Parameters
    ----------
    wx, wy : (h, w) float arrays
        Weight of the edge from each pixel to its right (``wx``) and lower (``wy``) neighbour,
        0 where there is none (the last column's ``wx``, the last row's ``wy`` must be 0).
    ground : (h, w) float array or None
        Weight of each pixel's edges to a fixed 0 (Dirichlet neighbours, whose values the
        caller has moved into ``rhs``); None: none (a free boundary).
    rhs : (h, w) float array
        Right-hand side; 0 at pixels without edges (they stay 0).
    tol : float
        Relative residual at which CG stops.

    Returns
    -------
    z : (h, w) float64
    iterations : int

    Conventions: arrays ``[row, col]``.
    """
    h, w = rhs.shape
    shapes = [(h, w)]
    while max(shapes[-1]) > MG_COARSE:
        shapes.append((-(-shapes[-1][0] // 2), -(-shapes[-1][1] // 2)))
    shapes = np.array(shapes, np.int64)
    pad = w + 1  # zeros before and after the levels: every neighbour read is in the array
    off = (pad + np.concatenate([[0], np.cumsum(shapes[:, 0] * shapes[:, 1])])).astype(np.int64)
    total = int(off[-1]) + pad
    level0 = slice(pad, pad + h * w)
    flat_wx, flat_wy, flat_g, flat_rhs = (np.zeros(total) for _ in range(4))
    flat_wx[level0] = np.asarray(wx, np.float64).ravel()
    flat_wy[level0] = np.asarray(wy, np.float64).ravel()
    if ground is not None:
        flat_g[level0] = np.asarray(ground, np.float64).ravel()
    flat_rhs[level0] = np.asarray(rhs, np.float64).ravel()
    dg, inv = np.zeros(total), np.zeros(total)
    _shadow_kernels.mg_levels_kernel(shapes, off, flat_wx, flat_wy, flat_g, dg, inv)
    z = np.zeros(total)
    scratch = [np.zeros(total) for _ in range(6)]  # finite everywhere: the pads are read
    it = _shadow_kernels.mg_pcg_kernel(shapes, off, flat_wx, flat_wy, dg, inv, flat_rhs, z, float(tol),
                                MG_MAX_ITER, MG_SWEEPS, MG_COARSE_SWEEPS, MG_BOOST, *scratch)
    return z[level0].reshape(h, w), int(it)


def _integrate_mg(n, m):
    """:func:`integrate_multigrid` at :data:`MG_TOL`, the direct :func:`_integrate` where it
    did not converge."""
    z, _ = integrate_multigrid(n, m)
    if _relative_residual(n, m, z) > MG_FALLBACK * MG_TOL:
        return _integrate(n, m)
    return z


def _relative_residual(n, m, z):
    """|A^T (A z - b)| / |A^T b| of the integrator's least squares at ``z``."""
    gx, gy = _slopes(np.asarray(n, np.float64))
    ex = m[:, :-1] & m[:, 1:]
    ey = m[:-1, :] & m[1:, :]
    ux = np.where(ex, 0.5 * (gx[:, :-1] + gx[:, 1:]), 0.0)
    uy = np.where(ey, 0.5 * (gy[:-1, :] + gy[1:, :]), 0.0)
    rx = np.where(ex, z[:, 1:] - z[:, :-1] - ux, 0.0)
    ry = np.where(ey, z[1:, :] - z[:-1, :] - uy, 0.0)
    res = np.zeros(m.shape)
    rhs = np.zeros(m.shape)
    for out, ax, ay in ((res, rx, ry), (rhs, ux, uy)):
        out[:, 1:] += ax
        out[:, :-1] -= ax
        out[1:, :] += ay
        out[:-1, :] -= ay
    return float(np.linalg.norm(res) / max(np.linalg.norm(rhs), 1e-300))


def integrate_multigrid(n, m, *, tol=MG_TOL):
    """The least-squares height of :func:`_integrate` (the same normal equations: every pair of
    4-neighbours inside ``m`` asks ``z_q - z_p`` = their mean slope, free boundary, mean 0 over
    each 4-connected part), solved by CG preconditioned with a multigrid V-cycle (compiled,
    ``_shadow_kernels.mg_pcg_kernel``) to a relative residual ``tol`` instead of a sparse
    factorisation: O(pixels) per step and a few tens of steps.

    Parameters
    ----------
    n : (h, w, 3) float array
        Unit normals (OpenGL frame), used where ``m``.
    m : (h, w) bool array
        Where they are known.
    tol : float
        Relative residual at which CG stops.

    Returns
    -------
    z : (h, w) float64
        Heights in pixels (0 off ``m``).
    iterations : int
        CG steps taken.

    Conventions: ``dz/dx = -n_x / n_z``, ``dz/drow = +n_y / n_z``.
    """
    h, w = m.shape
    gx, gy = _slopes(np.asarray(n, np.float64))
    ex = m[:, :-1] & m[:, 1:]  # edges to the right neighbour
    ey = m[:-1, :] & m[1:, :]
    sx = np.where(ex, 0.5 * (gx[:, :-1] + gx[:, 1:]), 0.0)
    sy = np.where(ey, 0.5 * (gy[:-1, :] + gy[1:, :]), 0.0)
    rhs = np.zeros((h, w))  # A^T b: each edge pushes its slope into its far end, pulls the near
    rhs[:, 1:] += sx
    rhs[:, :-1] -= sx
    rhs[1:, :] += sy
    rhs[:-1, :] -= sy
    z, it = solve_grid_laplacian(np.pad(ex, ((0, 0), (0, 1))).astype(np.float64),
                                 np.pad(ey, ((0, 1), (0, 0))).astype(np.float64), None, rhs, tol=tol)
    z[~m] = 0.0
    count, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=4)
    if count > 1:
        sums = np.bincount(labels.ravel(), z.ravel(), count)
        sizes = np.bincount(labels.ravel(), None, count)
        z -= np.where(m, (sums / np.maximum(sizes, 1))[labels], 0.0)
    return z, int(it)
