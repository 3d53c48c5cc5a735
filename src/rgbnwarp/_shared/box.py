"""The bounding box of a mask's pixels: what the stages crop their work to."""

from __future__ import annotations

import numpy as np


def mask_box(mask):
    """Bounding box of the True pixels of a 2-D mask.

    Parameters
    ----------
    mask : (H, W) bool array

    Returns
    -------
    (x0, y0, x1, y1) ints, or None when no pixel is set
        Columns ``x0:x1`` and rows ``y0:y1`` hold every set pixel.

    Conventions: pixel ``[r, c]`` is (x=c, y=r); the box is half-open. Two passes of
    ``any`` (the second over the box's rows only): a tenth of ``np.nonzero``'s cost on a
    large, mostly unset mask.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    cols = np.flatnonzero(mask[r0:r1].any(axis=0))
    return int(cols[0]), r0, int(cols[-1]) + 1, r1
