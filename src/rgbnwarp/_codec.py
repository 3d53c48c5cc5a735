"""Compiled encoding of linear pictures to 8/16-bit codes, for :mod:`rgbnwarp.buffers` only.

``buffers._encode`` (every picture written) and ``buffers.linear_to_srgb8`` (pictures
shown to people) call :func:`encode_codes`; it never validates (they do). One pass
over the values, both cores, no float64 temporaries: the NumPy formulation
(``linear_to_srgb`` in float64, then a float64 multiply and ``rint``) made four
picture-sized temporaries and took ~7 s per 24-Mpx RGB picture (issue 19).

The codes are those of the NumPy formulation to the bit (tested against
``tests/naive.py``): clip to [0, 1], sRGB-encode in float64 (IEC 61966-2-1),
round to float32, scale by the top code in float64, round half to even. NaN
becomes 0.
"""

from __future__ import annotations

from pathlib import Path as _Path

from . import _numba_cache

_numba_cache.ensure(_Path(__file__).parent)  # before numba reads its cache settings

import threading  # noqa: E402

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

# Outputs are written from several threads at once (pipeline.save_result); Numba's
# "workqueue" threading layer aborts on concurrent parallel calls, so the compiled passes
# run one at a time (each uses every core) while the PNG encoders run side by side.
_LOCK = threading.RLock()  # re-entrant: a locked caller job may encode


@nb.njit(parallel=True, cache=True, nogil=True)
def _encode_flat(src, out, top, srgb):
    for i in nb.prange(src.shape[0]):
        v = np.float64(src[i])
        if not v > 0.0:  # negatives and NaN
            v = 0.0
        elif v > 1.0:
            v = 1.0
        if srgb:
            if v <= 0.0031308:
                e = 12.92 * v
            else:
                e = 1.055 * v ** (1.0 / 2.4) - 0.055
            v = np.float64(np.float32(e))
        out[i] = np.rint(v * top)


def encode_codes(values, dtype, top, srgb):
    """Integer codes of linear values.

    Parameters
    ----------
    values : array of float32
        Linear values, any shape.
    dtype : numpy dtype
        ``uint8`` or ``uint16``.
    top : float
        The top code (255 or 65535).
    srgb : bool
        sRGB-encode (else the codes are linear).

    Returns
    -------
    array of ``dtype``, the shape of ``values``
    """
    src = np.ascontiguousarray(values, dtype=np.float32)
    out = np.empty(src.shape, dtype=dtype)
    with _LOCK:
        _encode_flat(src.reshape(-1), out.reshape(-1), float(top), bool(srgb))
    return out


@nb.njit(parallel=True, cache=True, nogil=True)
def _encode_normals(src, out, top, flip_y):
    for i in nb.prange(src.shape[0]):
        zero = src[i, 0] == 0 and src[i, 1] == 0 and src[i, 2] == 0
        for k in range(3):
            v = np.float32(src[i, k])
            if flip_y and k == 1:
                v = -v
            if zero:
                out[i, k] = 0
                continue
            # the float32 arithmetic of rint((clip(n, -1, 1) + 1) * 0.5 * top) in NumPy:
            # each operation rounded to float32 (exact in float64 first, then rounded once)
            if v < -1.0:
                v = np.float32(-1.0)
            elif v > 1.0:
                v = np.float32(1.0)
            v = np.float32(np.float64(v) + 1.0)
            v = np.float32(np.float64(v) * 0.5)
            v = np.float32(np.float64(v) * np.float64(np.float32(top)))
            out[i, k] = np.rint(v)


def encode_normal_codes(normals, dtype, top, flip_y):
    """Integer codes ``(n + 1) / 2 * top`` of unit normals; zero vectors (unknown) give 0.

    Parameters
    ----------
    normals : (H, W, 3) float array
    dtype : numpy dtype
        ``uint8`` or ``uint16``.
    top : float
        The top code.
    flip_y : bool
        Negate y first (DirectX maps).

    Returns
    -------
    (H, W, 3) array of ``dtype``: the codes of NumPy's
    ``rint((clip(n, -1, 1) + 1) * 0.5 * top)`` in float32, to the bit (tested against
    ``tests/naive.py``); callers pass finite normals.
    """
    src = np.ascontiguousarray(normals, dtype=np.float32)
    out = np.empty(src.shape, dtype=dtype)
    with _LOCK:
        _encode_normals(src.reshape(-1, 3), out.reshape(-1, 3), float(top), bool(flip_y))
    return out
