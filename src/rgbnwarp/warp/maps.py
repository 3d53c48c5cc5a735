"""The composed inverse map W of a sketch and its Jacobian DW, without a picture.

Every step of a sketch deforms the result of the one before; the map a warp reads through is
the composition of the steps' ``W(x) = x + F(x)``. :func:`inverse_map` gets it exactly as the
warp's colour transport sees it: a picture whose channels are the pixel coordinates is warped in
colour-only mode without filling, and bilinear interpolation reproduces linear functions, so
each output pixel holds the source position it reads through every step in order. ``DW`` is
its finite-difference Jacobian (:func:`rgbnwarp.transport.map_dw`).

Conventions: pixel (x, y) = (column, row), y down; ``W[r, c] = (x, y)``; ``DW[r, c]`` is
``[[dx/dx, dx/dy], [dy/dx, dy/dy]]`` (README, "Conventions").
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import RGBNWarpWarning
from ..transport import map_dw
from .run import warp

__all__ = ["inverse_map"]


def inverse_map(sketch, shape, *, field_step=None, jacobian=False):
    """W (and DW) of ``sketch`` over a picture of ``shape``, composed over its steps.

    Parameters
    ----------
    sketch : rgbnwarp.sketch.Sketch
    shape : (H, W)
        Size of the picture the sketch deforms.
    field_step : int, optional
        The field's grid step, as :func:`rgbnwarp.warp.warp` takes it (None: its default).
    jacobian : bool
        Also return DW.

    Returns
    -------
    W : (H, W, 2) float64 array of (x, y)
        The source position each pixel reads; the identity where no step moves anything.
    DW : (H, W, 2, 2) float array, only with ``jacobian=True``

    Folds are not warned about here (a warp of the same sketch reports them).
    """
    h, w = (int(v) for v in shape)
    coords = np.zeros((h, w, 3), np.float32)
    coords[:, :, 0] = np.arange(w, dtype=np.float32)[None, :]
    coords[:, :, 1] = np.arange(h, dtype=np.float32)[:, None]
    if sketch.steps:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RGBNWarpWarning)  # folds are reported by the warp itself
            coords = warp(coords, sketch, relight=False, fill="none", field_step=field_step).color_warp
    wmap = np.ascontiguousarray(coords[:, :, :2], dtype=np.float64)
    return (wmap, map_dw(wmap)) if jacobian else wmap
