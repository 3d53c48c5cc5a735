"""The lattice of ``on_grid(step > 1)`` and its refinement rule: the contract tiling relies on.

A window is evaluated exactly on a lattice of spacing ``step`` (one ring of nodes outside it),
upsampled with Catmull–Rom weights, then checked against the exact field at the centre pixel of
every cell near a sample and of every :data:`CHECK_EVERY`-th cell (in each direction, counted
from the window's top-left cell) elsewhere; cells that miss are refined. A tile therefore gives
the whole window's bits only when its padded window starts on a lattice node whose cell index is
a multiple of :data:`CHECK_EVERY`, and its halo covers the dilation of refined cells:
:func:`tile_alignment` and :func:`tile_halo` state both, and :mod:`rgbnwarp.field.tiling` uses
them.

Conventions: window pixel coordinates (col, row) relative to the window's origin; a cell
``(cy, cx)`` covers rows ``cy*step ... cy*step + step - 1``.
"""

from __future__ import annotations

__all__ = ["GRID_TOL", "HESSIAN_TOL", "CHECK_EVERY", "tile_alignment", "tile_halo", "catmull_rom_weights"]

import math

import numpy as np

from ..errors import InputError
from . import _kernels


#: Default largest error of ``on_grid(step > 1)`` (pixels for F, px/px for a DF entry).
GRID_TOL = 0.01

#: A Hessian entry's tolerance is ``HESSIAN_TOL * tol`` (px⁻¹): the scale depth model turns a
#: Hessian error δ into a slope error of about the relief times δ, and reliefs reach 100 px, so
#: this keeps that slope error near ``tol``. (At 1: up to 1.9 degrees near the samples of
#: benchmarks/pipeline.py's Squirrel case at step 4; see docs/depth.md.)
HESSIAN_TOL = 0.01

# Cells checked at their centre away from the samples: every CHECK_EVERY-th one in each
# direction, counted from the window's first cell (the phase tiles must keep).
CHECK_EVERY = 3
# Pixels sampled to measure the coarse-grid error against the exact field.
ERROR_SAMPLE = 4096
# Lattice cells within this distance of a sample get their centre checked.
NEAR_PX = 16.0
NEAR_CELLS_MAX = 8


def tile_alignment(step):
    """Pixels a tile's padded window must start on (relative to the whole window's origin)
    so that its lattice nodes and its checked cells are the whole window's: the lattice
    spacing times :data:`CHECK_EVERY` (1 for exact evaluation)."""
    return CHECK_EVERY * step if step > 1 else 1


def tile_halo(step):
    """Pixels of padding around a tile so that every refinement decision inside it is the
    whole window's: a checked cell decides its own refinement and its eight neighbours', and
    cells near a sample within ``NEAR_PX`` are checked, so the halo spans more than that
    (two cells beyond ``NEAR_PX``), rounded up to :func:`tile_alignment`."""
    if step == 1:
        return 0
    cells = int(math.ceil(NEAR_PX / step)) + 2
    cells = -(-cells // CHECK_EVERY) * CHECK_EVERY
    return cells * step


def catmull_rom_weights(step):
    """4-tap Catmull–Rom weights for every phase of an integer upsampling.

    Parameters
    ----------
    step : int
        Lattice spacing in pixels.

    Returns
    -------
    w : (step, 4) float array
        ``w[f]`` weights of the nodes at offsets -1, 0, +1, +2 (in lattice
        units) for a pixel at fraction t = f / step past node 0. They sum to 1
        and reproduce linear functions exactly.
    dw : (step, 4) float array
        Their derivatives with respect to the pixel coordinate (d/dt / step).
    """
    t = np.arange(step, dtype=np.float64) / step
    t2 = t * t
    t3 = t2 * t
    w = np.stack(
        [
            0.5 * (-t3 + 2.0 * t2 - t),
            0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
            0.5 * (-3.0 * t3 + 4.0 * t2 + t),
            0.5 * (t3 - t2),
        ],
        axis=1,
    )
    dw = np.stack(
        [
            0.5 * (-3.0 * t2 + 4.0 * t - 1.0),
            0.5 * (9.0 * t2 - 10.0 * t),
            0.5 * (-9.0 * t2 + 8.0 * t + 1.0),
            0.5 * (3.0 * t2 - 2.0 * t),
        ],
        axis=1,
    ) / step
    return np.ascontiguousarray(w), np.ascontiguousarray(dw)


def _grid_errors(F, J, rows, cols, Fe, Je):
    """(|F - Fe| in px, largest |J - Je| entry) at window pixels (rows, cols)."""

    ef = np.empty(rows.size)
    ej = np.empty(rows.size)
    _kernels.grid_errors(F, J, rows.astype(np.int64, copy=False), cols.astype(np.int64, copy=False), Fe, Je, ef, ej)
    return ef, ej


def _dilate(mask, k):
    """Boolean (square, radius k cells) dilation of a 2-D mask."""
    out = mask.copy()
    if k <= 0 or not mask.any():
        return out
    tmp = out.copy()
    for d in range(1, k + 1):
        tmp[d:] |= out[:-d]
        tmp[:-d] |= out[d:]
    out = tmp.copy()
    for d in range(1, k + 1):
        out[:, d:] |= tmp[:, :-d]
        out[:, :-d] |= tmp[:, d:]
    return out


def _near_cells(centres, step, ncy, ncx):
    """(ncy, ncx) mask of lattice cells within about NEAR_PX of a sample (window pixel coords)."""
    mask = np.zeros((ncy, ncx), bool)
    cell = np.floor((centres + 0.5) / step).astype(np.int64)
    ok = (cell[:, 0] >= -NEAR_CELLS_MAX) & (cell[:, 0] < ncx + NEAR_CELLS_MAX)
    ok &= (cell[:, 1] >= -NEAR_CELLS_MAX) & (cell[:, 1] < ncy + NEAR_CELLS_MAX)
    k = int(np.ceil(NEAR_PX / step))
    cell = cell[ok]
    inside = (cell[:, 0] >= 0) & (cell[:, 0] < ncx) & (cell[:, 1] >= 0) & (cell[:, 1] < ncy)
    mask[cell[inside, 1], cell[inside, 0]] = True
    # samples just outside the window still make the cells near its edge hard
    edge = cell[~inside]
    if edge.size:
        mask[np.clip(edge[:, 1], 0, ncy - 1), np.clip(edge[:, 0], 0, ncx - 1)] = True
    return _dilate(mask, k)


def _cell_pixels(cells, step, H, W):
    """(rows, cols) of every window pixel inside the flagged (ncy, ncx) lattice cells."""
    cy, cx = np.nonzero(cells)
    off = np.arange(step)
    rows = np.broadcast_to(cy[:, None, None] * step + off[None, :, None], (cy.size, step, step))
    cols = np.broadcast_to(cx[:, None, None] * step + off[None, None, :], (cy.size, step, step))
    ok = (rows < H) & (cols < W)
    return rows[ok], cols[ok]


def _check_shape(shape):
    try:
        H, W = (int(v) for v in shape)
        ok = all(float(v) == int(v) for v in shape)
    except (TypeError, ValueError):
        ok = False
    if not ok or H < 1 or W < 1:
        raise InputError(f"shape: expected (H, W) with two positive integers, got {shape!r}")
    return H, W


def _check_step(step):
    if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)) or step < 1:
        raise InputError(f"step: expected a positive integer lattice spacing in pixels, got {step!r}")
    return int(step)


def _check_origin(origin):
    try:
        x0, y0 = origin
        ok = float(x0) == int(x0) and float(y0) == int(y0)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"origin: expected (x0, y0), integer pixel coordinates of the top-left pixel, got {origin!r}")
    return int(x0), int(y0)


def _error_sample(H, W, step, centres):
    """Pixels (rows, cols) where the coarse result is checked against the exact field
    (besides the lattice-cell centres that ``on_grid`` checks itself).

    Every pixel for windows up to ERROR_SAMPLE pixels. Otherwise every pixel of
    the lattice cells that hold a sample (the field's third derivative jumps at
    the samples, so the cubic's error peaks there; at most ERROR_SAMPLE / 2
    pixels), and ERROR_SAMPLE / 2 pixels of a low-discrepancy (R2) sequence over
    the window. ``centres`` (S, 2) are sample positions in window pixel
    coordinates (col, row). Pixels may repeat.
    """
    if H * W <= ERROR_SAMPLE:
        r, c = np.divmod(np.arange(H * W), W)
        return r, c
    rows, cols = [], []
    inside = (centres[:, 0] > -1) & (centres[:, 0] < W) & (centres[:, 1] > -1) & (centres[:, 1] < H)
    if inside.any():
        cells = np.floor(centres[inside] / step).astype(np.int64)
        cells = cells[: max(1, (ERROR_SAMPLE // 2) // ((step + 1) ** 2))]
        off = np.arange(step + 1)
        cc = (cells[:, 0, None, None] * step + off[None, None, :]).repeat(step + 1, axis=1).ravel()
        rr = (cells[:, 1, None, None] * step + off[None, :, None]).repeat(step + 1, axis=2).ravel()
        ok = (cc >= 0) & (cc < W) & (rr >= 0) & (rr < H)
        rows.append(rr[ok])
        cols.append(cc[ok])
    k = np.arange(ERROR_SAMPLE // 2)
    rows.append(((0.5 + k * 0.7548776662466927) % 1.0 * H).astype(np.int64))
    cols.append(((0.5 + k * 0.5698402909980532) % 1.0 * W).astype(np.int64))
    return np.concatenate(rows), np.concatenate(cols)
