"""Running Numba's parallel kernels with dynamic chunks, for every stage.

Numba splits a ``prange`` statically by default: when another process takes one of the
cores, the thread on it finishes last and the whole call waits for it. Handing out small
chunks keeps every core busy; each stage chooses the chunk for its loop (the rows of Λ
differ in work, so the transport hands out one row at a time; the field's pixel blocks are
even, so four at a time).
"""

from __future__ import annotations

import numba

ROWS = 1
"""Chunk for row loops whose rows differ in work (transport, light): on an idle machine one
row per chunk measured as fast as Numba's static split, 4 or more rows 10-25 % slower."""

BLOCKS = 4
"""Chunk for the field's even pixel blocks and lattice rows."""


def run(kernel, *args, chunk=ROWS):
    """Call a parallel kernel with dynamic chunks of ``chunk`` iterations."""
    with numba.parallel_chunksize(chunk):
        kernel(*args)
