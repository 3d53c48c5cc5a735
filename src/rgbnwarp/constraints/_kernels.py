"""Compiled kernels of the curve processing (paper section 5.1): the cyclic alignment of a
closed target curve with the ROI.

Plain loops writing into arrays the caller preallocated; no validation (the wrapper,
:func:`rgbnwarp.constraints.build._best_shift`, prepares the inputs); ``cache=True``; every
kernel has a NumPy twin in ``tests/naive.py`` that the tests compare against.
"""

from __future__ import annotations

from pathlib import Path as _Path

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import numba as nb  # noqa: E402


@nb.njit(cache=True, fastmath=False)
def shift_cost_kernel(roi, sq, y, offsets, cost):
    """cost[k] = sum_j (sq[(k + o_j) % N] - 2 roi[(k + o_j) % N] . y_j), summed in j's order.

    roi (N, 2) float64 ROI vertices, sq (N,) their squared norms, y (n, 2) float64 samples
    of L, offsets (n,) int64 in [0, N), cost (N,) float64 written.
    """
    count = roi.shape[0]
    for k in range(count):
        cost[k] = 0.0
    for j in range(y.shape[0]):
        yx, yy = y[j, 0], y[j, 1]
        for k in range(count):
            m = k + offsets[j]
            if m >= count:
                m -= count
            cost[k] += sq[m] - 2.0 * (roi[m, 0] * yx + roi[m, 1] * yy)
