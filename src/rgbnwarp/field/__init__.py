"""The warping field (paper section 5.2): a Hermite–Birkhoff RBF interpolant with a C¹ border.

Call chain::

    HBRBFField.fit(points, displacements, fixed)     hbrbf.py   one LDLᵀ solve, FitReport
      .evaluate(q) / __call__ / .jacobian(q)                    F and DF at points
      .on_grid(shape, step, origin, tol)             hbrbf.py   -> GridField (F, DF over a window)
          lattice, upsampling, refinement rule       _grid.py   (the contract tiling keeps)
    tiling.field_on_grid(field, shape, ..., tile)    tiling.py  the same bits, tile by tile (dask)

Public: the names below and :mod:`rgbnwarp.field.tiling`; ``_kernels.py`` (compiled loops,
NumPy twins in ``tests/naive.py``) and ``_grid.py`` are private.

Conventions (README, "Conventions"): points, displacements and queries are pixel (x, y) =
(column, row), y down; ``jacobian[..., i, j] = dF_i/dx_j`` is DF, of the displacement
(DW = I + DF is ``dw`` in :mod:`rgbnwarp.transport`).
"""

from ._grid import GRID_TOL, catmull_rom_weights
from .hbrbf import (CLOSE_SHEET_FRACTION, CLOSE_SHEET_SQUEEZE, COARSE_STEP, FitReport, GridField,
                    HBRBFField)

__all__ = ["HBRBFField", "FitReport", "GridField", "COARSE_STEP", "GRID_TOL", "catmull_rom_weights",
           "CLOSE_SHEET_FRACTION", "CLOSE_SHEET_SQUEEZE"]
