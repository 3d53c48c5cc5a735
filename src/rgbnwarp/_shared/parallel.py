"""Running Numba's parallel kernels with dynamic chunks, or on one thread when the picture is
small, for every stage.

Numba splits a ``prange`` statically by default: when another process takes one of the
cores, the thread on it finishes last and the whole call waits for it. Handing out small
chunks keeps every core busy; each stage chooses the chunk for its loop (the rows of Λ
differ in work, so the transport hands out one row at a time; the field's pixel blocks are
even, so four at a time).

Row loops over a picture of at most :data:`SERIAL_PIXELS` pixels run the kernel's serial
twin instead (the same function compiled without ``parallel=True``; ``prange`` is then
``range``): there the thread team's start and its waits for a busy core cost about what the
second thread saves, while compiling the parallel version costs twice the serial one's
seconds on a first run. Both give the same bits (every row is computed alone).
"""

from __future__ import annotations

import types

import numba

ROWS = 1
"""Chunk for row loops whose rows differ in work (transport, light): on an idle machine one
row per chunk measured as fast as Numba's static split, 4 or more rows 10-25 % slower."""

BLOCKS = 4
"""Chunk for the field's even pixel blocks and lattice rows."""

SERIAL_PIXELS = 512 * 512
"""Row loops (chunk ``ROWS``) whose largest array argument covers at most this many pixels
(``shape[0] * shape[1]``) run on one thread. The editor measured its previews of this size
(rgbnwarp.apps.server.session.SERIAL_PREVIEW_PIXELS): 27 ms of CPU on one thread against 81 ms on
two with one core busy."""


def run(kernel, *args, chunk=ROWS):
    """Call a parallel kernel with dynamic chunks of ``chunk`` iterations; a row loop
    (``chunk=ROWS``) over a small picture calls its serial twin."""
    if chunk == ROWS and pixels(args) <= SERIAL_PIXELS:
        serial(kernel)(*args)
        return
    with numba.parallel_chunksize(chunk):
        kernel(*args)


def pixels(args) -> int:
    """The largest ``shape[0] * shape[1]`` of the array arguments (1-D arrays: their length)."""
    most = 0
    for a in args:
        shape = getattr(a, "shape", None)
        if shape:
            most = max(most, shape[0] * (shape[1] if len(shape) > 1 else 1))
    return most


_TWINS: dict = {}
SUFFIX = "__serial"


def serial(kernel):
    """The kernel compiled without ``parallel=True``: the same Python function under the name
    ``<name>__serial`` (Numba's on-disk cache is keyed by the qualified name, not by the
    options, so the twin needs a name of its own), with the kernel's other options."""
    twin = _TWINS.get(kernel)
    if twin is None:
        fn = kernel.py_func
        copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + SUFFIX,
                                  fn.__defaults__, fn.__closure__)
        copy.__qualname__ = fn.__qualname__ + SUFFIX
        copy.__doc__ = fn.__doc__
        options = {k: v for k, v in kernel.targetoptions.items()
                   if k not in ("parallel", "nopython", "boundscheck")}
        twin = numba.njit(cache=kernel._cache.__class__.__name__ != "NullCache", **options)(copy)
        _TWINS[kernel] = twin
    return twin
