"""Cast shadows: the surface's height integrated from its normals, and a light's visibility over it.

The paper's shading model is local (section 7: "it cannot generate cast shadows"); under a new
light that leaves the relit picture lit where the photo of that light is in shadow, and the old
light's cast shadows, carried in the residue's direct ratio, dark where the new light reaches.
Both need to know what the surface hides from a light::

    height_from_normals(n, mask)          least-squares integration of the normals' slopes
                                          (Neumann: the silhouette is free), on a work grid
                                          of at most WORK_PIXELS box pixels
      -> visibility(n, mask, d, height=)  horizon march toward the light (_kernels.py):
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

from .._box import mask_box
from .._recent import Recent
from ..errors import InputError
from . import _kernels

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


def _work_grid(normals, mask, work_pixels=None):
    """Normals and mask on the box, downsampled by an integer factor to <= ``work_pixels``
    (default :data:`WORK_PIXELS`)."""
    work_pixels = WORK_PIXELS if work_pixels is None else work_pixels
    box = _box(mask)
    n = np.asarray(normals[box], np.float64) * mask[box][..., None]
    m = mask[box]
    factor = max(1, int(math.ceil(math.sqrt(m.size / work_pixels))))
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


def _integrate(n, m):
    """Least-squares height of the slopes on the work grid: every pair of 4-neighbours inside
    ``m`` asks ``z_q - z_p`` = the mean slope of the two along that edge (free boundary);
    mean 0 over each connected part (a tiny ridge fixes the constant). Beyond DIRECT_PIXELS
    unknowns: CG (Jacobi-preconditioned) from the coarse grid's solution."""
    nz = np.maximum(n[..., 2], 1.0 / math.sqrt(1.0 + MAX_SLOPE**2))
    gx = -n[..., 0] / nz
    gy = n[..., 1] / nz
    slope = np.hypot(gx, gy)
    shrink = np.where(slope > MAX_SLOPE, MAX_SLOPE / np.maximum(slope, 1e-300), 1.0)
    gx, gy = gx * shrink, gy * shrink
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
    _kernels.pcg_csr_kernel(M.indptr.astype(np.int64), M.indices.astype(np.int64), M.data.astype(np.float64),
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


def _integrate_cached(n, m, key=None):
    """:func:`_integrate`, remembered for the last few work grids (by content, ``key``: their
    :func:`_digest`): the editor relights the same picture under one light after another, and
    the surface does not change."""

    def make():
        z = _integrate(n, m)
        z.flags.writeable = False
        return z

    return _HEIGHTS.get(_digest(n, m) if key is None else key, make)


_SEEN = Recent(8)  # (work grid's digest, light) -> its visibility on the work grid (read-only)


def height_from_normals(normals, mask, *, work_pixels=None):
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
    out = np.zeros(mask.shape)
    if not mask.any():
        return out
    n, m, box, factor = _work_grid(normals, mask, None if work_pixels is None else int(work_pixels))
    z = _integrate_cached(n, m) * factor if m.any() else np.zeros(m.shape)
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
    _kernels.horizon_visibility_kernel(np.ascontiguousarray(z, np.float64), np.ascontiguousarray(m).view(np.uint8),
                                       zmax, ux, uy, math.tan(elev), elev, math.radians(LIGHT_RADIUS_DEG), out)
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
