"""Tiled evaluation of the warping field, with ``dask.array``.

For pictures of tens of megapixels the field's window is evaluated tile by
tile, in parallel, with the same result as the untiled path to the bit:

- :func:`field_on_grid` gives exactly what
  :meth:`rgbnwarp.field.HBRBFField.on_grid` gives (``displacement`` and
  ``jacobian`` bit for bit, for every ``step``);
- :func:`field_blocks` is the same field as lazy dask arrays, for pipelines
  that keep the window out of memory.

Why tiles give the same bits
----------------------------
With ``step == 1`` every pixel is evaluated on its own, so any tiling is exact.
With ``step > 1`` the field is evaluated exactly on a lattice anchored at the
window's origin and upsampled with a 4-tap cubic, then the lattice cells whose
centre misses the exact field are re-evaluated (see ``on_grid``). Each tile is
therefore evaluated as a window whose origin lies on the global lattice and
keeps the phase of the checked cells (tile edges and halo at multiples of
:func:`rgbnwarp.field._grid.tile_alignment`), padded by a halo wider than the
reach of the refinement decision (:func:`~rgbnwarp.field._grid.tile_halo`),
and cropped: the rule and the alignment it needs live together in ``_grid``. The reported ``max_error_px`` is the largest over the tiles' own
samples (a different, larger sample than the untiled call's).

Conventions: pixel (x, y) = (column, row), y down; a window's ``origin``
``(x0, y0)`` is the pixel of its top-left pixel centre; ``J[..., i, j] =
dF_i/dx_j`` (of F, not of W).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ._grid import GRID_TOL, _check_origin, _check_shape, _check_step, tile_alignment, tile_halo
from .hbrbf import GridField
import dask
import dask.array as da

__all__ = ["DEFAULT_TILE", "tile_grid", "iter_tiles", "field_blocks", "field_on_grid"]

DEFAULT_TILE = 1024
"""Default tile side in pixels (rounded up to a multiple of ``3 * step``)."""


def _check_tile(tile, step):
    if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or tile < 1:
        raise InputError(f"tile: expected a positive tile side in pixels, got {tile!r}")
    align = tile_alignment(step)
    return int(math.ceil(int(tile) / align) * align), align


def tile_grid(shape, tile):
    """Row and column boundaries of the tiles of a window.

    Parameters
    ----------
    shape : (H, W)
    tile : int
        Tile side in pixels.

    Returns
    -------
    rows, cols : tuple of int
        Chunk sizes along rows and columns (dask's ``chunks``), each summing to H or W.
    """
    h, w = int(shape[0]), int(shape[1])
    rows = tuple(min(tile, h - r) for r in range(0, h, tile))
    cols = tuple(min(tile, w - c) for c in range(0, w, tile))
    return rows, cols


def _tile_field(field, shape, step, origin, r0, r1, c0, c1, halo, tol, jacobian, hessian=False):
    """F, J (and the measured error) of window rows r0:r1, cols c0:c1, via a padded on_grid;
    with ``hessian``, also the tile's second derivatives and their error (a 5-tuple)."""
    h, w = shape
    er0, er1 = max(0, r0 - halo), min(h, r1 + halo)
    ec0, ec1 = max(0, c0 - halo), min(w, c1 + halo)
    grid = field.on_grid((er1 - er0, ec1 - ec0), step, origin=(origin[0] + ec0, origin[1] + er0),
                         tol=tol, jacobian=jacobian, hessian=hessian)
    sl = (slice(r0 - er0, r1 - er0), slice(c0 - ec0, c1 - ec0))
    out = (np.ascontiguousarray(grid.displacement[sl]), np.ascontiguousarray(grid.jacobian[sl]),
           np.array([[[grid.max_error_px, grid.max_jacobian_error]]]))
    if hessian:  # (the halo's lattice and refinement are the window's: the same bits too)
        out += (np.ascontiguousarray(grid.hessian[sl]), grid.max_hessian_error)
    return out


def _tiles(shape, step, origin, tile):
    """Validated ``(h, w), step, (x0, y0), halo`` and the tiles ``(r0, r1, c0, c1)`` row by row."""
    h, w = _check_shape(shape)
    step = _check_step(step)
    x0, y0 = _check_origin(origin)
    tile, _ = _check_tile(tile, step)
    rows, cols = tile_grid((h, w), tile)
    r_edges = np.concatenate([[0], np.cumsum(rows)]).astype(int)
    c_edges = np.concatenate([[0], np.cumsum(cols)]).astype(int)
    layout = [[(int(r_edges[i]), int(r_edges[i + 1]), int(c_edges[j]), int(c_edges[j + 1]))
               for j in range(len(cols))] for i in range(len(rows))]
    return (h, w), step, (x0, y0), tile_halo(step), layout


def iter_tiles(field, shape, step=1, *, origin=(0, 0), tile=DEFAULT_TILE, tol=GRID_TOL,
               jacobian="interpolate", skip=None, hessian=False):
    """The field on a window, one tile after the other, without dask (the pipeline's stream).

    Each tile is evaluated as :func:`field_on_grid` evaluates it (a padded, aligned
    ``on_grid`` call, cropped), so the tiles put together are ``on_grid``'s F and DF to the
    bit; only one tile's arrays exist at a time.

    Parameters
    ----------
    field : rgbnwarp.field.HBRBFField
    shape, step, origin, tol, jacobian :
        As in :meth:`~rgbnwarp.field.HBRBFField.on_grid`.
    tile : int
        Tile side in pixels (rounded up to a multiple of ``3 * step``).
    skip : callable, optional
        ``skip(r0, r1, c0, c1) -> bool``: tiles for which it is True are not evaluated
        (for example tiles holding no pixel of the target region).
    hessian : bool
        Also each tile's second derivatives (``grid.hessian``, ``on_grid(hessian=True)``'s
        bits).

    Yields
    ------
    (r0, r1, c0, c1) : int
        The tile's rows and columns in the window.
    grid : rgbnwarp.field.GridField
        F (th, tw, 2) and DF (th, tw, 2, 2) of the tile, its ``origin`` the tile's top-left
        pixel in the picture, and the error measured on the tile's own samples.
    """
    shape, step, origin, halo, layout = _tiles(shape, step, origin, tile)
    for row in layout:
        for r0, r1, c0, c1 in row:
            if skip is not None and skip(r0, r1, c0, c1):
                continue
            F, J, err, *second = _tile_field(field, shape, step, origin, r0, r1, c0, c1, halo,
                                             tol, jacobian, hessian)
            grid = GridField(F, J, step, (origin[0] + c0, origin[1] + r0),
                             float(err[0, 0, 0]) if step > 1 else 0.0,
                             float(err[0, 0, 1]) if step > 1 else 0.0,
                             second[0] if second else None,
                             float(second[1]) if second else 0.0)
            del F, J, second  # the caller's tile only: not held here while the next one is made
            yield (r0, r1, c0, c1), grid
            del grid


def field_blocks(field, shape, step=1, *, origin=(0, 0), tile=DEFAULT_TILE, tol=GRID_TOL,
                 jacobian="interpolate", hessian=False):
    """The field on a window as lazy dask arrays, one block per tile.

    Parameters
    ----------
    field : rgbnwarp.field.HBRBFField
    shape : (H, W)
        Window size in pixels.
    step, tol, jacobian :
        As in :meth:`~rgbnwarp.field.HBRBFField.on_grid`.
    origin : (x0, y0)
        Pixel of the window's top-left pixel centre.
    tile : int
        Tile side in pixels (rounded up to a multiple of ``3 * step``).

    Returns
    -------
    F : dask array (H, W, 2) float64
    J : dask array (H, W, 2, 2) float64
        ``J[r, c, i, j] = dF_i/dx_j``.
    errors : dask array (n_tile_rows, n_tile_cols, 2) float64
        Each tile's measured largest error of F (pixels) and of a Jacobian entry.
    H, hessian_errors : dask arrays (H, W, 2, 3) and (n_tile_rows, n_tile_cols) float64
        With ``hessian`` only (the result is then a 5-tuple): the second derivatives
        (``on_grid(hessian=True)``'s bits) and each tile's measured Hessian error.
    """
    shape, step, origin, halo, layout = _tiles(shape, step, origin, tile)
    field = dask.delayed(field, pure=True)  # into the graph once, not once per tile
    blocks = {"F": [], "J": [], "err": []}
    if hessian:
        blocks.update(H=[], herr=[])
    for row in layout:
        for key in blocks:
            blocks[key].append([])
        for r0, r1, c0, c1 in row:
            part = dask.delayed(_tile_field, nout=5 if hessian else 3, pure=True)(
                field, shape, step, origin, r0, r1, c0, c1, halo, tol, jacobian, hessian)
            th, tw = r1 - r0, c1 - c0
            blocks["F"][-1].append(da.from_delayed(part[0], (th, tw, 2), np.float64))
            blocks["J"][-1].append(da.from_delayed(part[1], (th, tw, 2, 2), np.float64))
            blocks["err"][-1].append(da.from_delayed(part[2], (1, 1, 2), np.float64))
            if hessian:
                blocks["H"][-1].append(da.from_delayed(part[3], (th, tw, 2, 3), np.float64))
                herr = dask.delayed(np.reshape)(part[4], (1, 1))
                blocks["herr"][-1].append(da.from_delayed(herr, (1, 1), np.float64))
    keys = ("F", "J", "err") + (("H", "herr") if hessian else ())
    return tuple(da.concatenate([da.concatenate(row, axis=1) for row in blocks[key]], axis=0)
                 for key in keys)


def field_on_grid(field, shape, step=1, *, origin=(0, 0), tile=DEFAULT_TILE, tol=GRID_TOL,
                  jacobian="interpolate", scheduler="synchronous", hessian=False):
    """Tiled twin of :meth:`HBRBFField.on_grid <rgbnwarp.field.HBRBFField.on_grid>`.

    Same parameters and the same ``displacement`` and ``jacobian`` (and, with ``hessian``,
    ``hessian``) to the bit; the tiles run in parallel on ``scheduler`` (a dask scheduler name or a
    ``distributed.Client``).

    Parameters
    ----------
    field : rgbnwarp.field.HBRBFField
    shape, step, origin, tol, jacobian :
        As in ``on_grid``.
    tile : int
        Tile side in pixels.
    scheduler : str or distributed.Client
        Where the tiles run: ``"synchronous"`` (default: one tile after the
        other in this thread; the compiled kernels already use every core),
        ``"threads"`` (only with Numba's thread-safe ``omp`` or ``tbb``
        threading layer: the ``workqueue`` layer aborts on concurrent parallel
        calls), ``"processes"``, or a ``distributed.Client`` to spread the
        tiles over a cluster.

    Returns
    -------
    rgbnwarp.field.GridField
        ``max_error_px`` / ``max_jacobian_error``: the largest over the tiles.
    """
    parts = field_blocks(field, shape, step, origin=origin, tile=tile, tol=tol, jacobian=jacobian,
                         hessian=hessian)
    F, J, err, *second = dask.compute(*parts, **_scheduler_kwargs(scheduler))
    step = int(step)
    return GridField(F, J, step, (int(origin[0]), int(origin[1])),
                     float(err[..., 0].max()) if step > 1 else 0.0,
                     float(err[..., 1].max()) if step > 1 else 0.0,
                     second[0] if second else None,
                     float(second[1].max()) if second and step > 1 else 0.0)


def _scheduler_kwargs(scheduler):
    if isinstance(scheduler, str):
        return {"scheduler": scheduler}
    return {"scheduler": scheduler.get} if hasattr(scheduler, "get") else {}
