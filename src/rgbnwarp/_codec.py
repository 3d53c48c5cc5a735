"""Compiled encoding of linear pictures to 8/16-bit codes, for :mod:`rgbnwarp.buffers` only.

``buffers._encode`` (every picture written) and ``buffers.linear_to_srgb8`` (pictures
shown to people) call :func:`encode_codes`; it never validates (they do). One pass
over the values, both cores (one for a small picture, see :func:`_kernel`), no float64
temporaries: the NumPy formulation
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

from . import _parallel  # noqa: E402

# Outputs are written from several threads at once (pipeline.save_result); Numba's
# "workqueue" threading layer aborts on concurrent parallel calls, so the compiled passes
# run one at a time (each uses every core) while the PNG encoders run side by side.
_LOCK = threading.RLock()  # re-entrant: a locked caller job may encode


def _kernel(kernel, pixels):
    """The pass for a picture of ``pixels`` pixels: the parallel one, or its serial twin up to
    rgbnwarp._parallel.SERIAL_PIXELS (a pass takes a millisecond or two there, and the serial
    twin compiles in half the time on a first run)."""
    return _parallel.serial(kernel) if pixels <= _parallel.SERIAL_PIXELS else kernel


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


@nb.njit(cache=True)
def _srgb_code(v, top):
    """The code of one linear value, exactly as ``_encode_flat`` computes it."""
    if not v > 0.0:
        v = 0.0
    elif v > 1.0:
        v = 1.0
    if v <= 0.0031308:
        e = 12.92 * v
    else:
        e = 1.055 * v ** (1.0 / 2.4) - 0.055
    return np.rint(np.float64(np.float32(e)) * top)


# The sRGB encoder by table: the float32 bit pattern of a value in (0, 1) shifted by _SHIFT
# picks a bucket of consecutive float32 values; the table holds the code of the bucket's first
# value, and the code boundaries inside a bucket (up to the next bucket's code) are found by
# bisection in the exact first bit pattern of every code (``thresholds``). The codes are a non-decreasing function of the
# value (tested exhaustively around the formula's junction), so this gives the formula's
# codes to the bit at a fraction of a power's cost.
_SHIFT = 12
_ONE_BITS = 0x3F800000  # float32 1.0
_TABLE_MIN = 1 << 16  # values from which the table pays for itself once it is built
# values from which building it (~6 ms of CPU, 262k codes by the formula) pays on the first
# picture: measured, formula / table with its build, 2.4 / 6.3 ms at 230k values, 10.8 / 7.8 ms
# at 1M, 44 / 12.5 ms at 4M (benchmarks/README.md, 2026-12-24 cold start)
_TABLE_BUILD_MIN = 1 << 20


@nb.njit(parallel=True, cache=True)
def _build_tables(top, bucket, thresholds):
    ntop = int(top)
    for k in nb.prange(1, ntop + 1):
        # smallest bit pattern b in [0, 1.0] whose code is >= k (bisection over the patterns)
        lo, hi = 0, _ONE_BITS
        while lo < hi:
            mid = (lo + hi) // 2
            v = np.float64(np.array([mid], np.int32).view(np.float32)[0])
            if _srgb_code(v, top) >= k:
                hi = mid
            else:
                lo = mid + 1
        thresholds[k] = lo
    thresholds[0] = 0
    thresholds[ntop + 1] = _ONE_BITS + 1  # never reached
    for j in nb.prange(bucket.shape[0]):
        b = j << _SHIFT
        v = np.float64(np.array([b], np.int32).view(np.float32)[0])
        bucket[j] = int(_srgb_code(v, top))


@nb.njit(parallel=True, cache=True, nogil=True)
def _encode_srgb_table(bits, out, top, bucket, thresholds):
    ntop = int(top)
    for i in nb.prange(bits.shape[0]):
        b = bits[i]
        if b <= 0:  # +0, and every pattern with the sign bit set (negatives, -0, -NaN)
            out[i] = 0
            continue
        if b >= _ONE_BITS:
            # 1.0 and above, +inf; NaN patterns are above +inf: NaN -> 0 like the formula
            out[i] = 0 if b > 0x7F800000 else ntop
            continue
        j = b >> _SHIFT
        lo, hi = bucket[j], bucket[j + 1]  # codes of this bucket's first and the next one's
        while lo < hi:  # the largest code k in [lo, hi] whose first pattern is <= b
            mid = (lo + hi + 1) // 2
            if thresholds[mid] <= b:
                lo = mid
            else:
                hi = mid - 1
        out[i] = lo


_TABLES: dict = {}


def _tables(top):
    if top not in _TABLES:
        bucket = np.empty((_ONE_BITS >> _SHIFT) + 2, np.int32)  # + the bucket of 1.0
        thresholds = np.empty(int(top) + 2, np.int64)
        _build_tables(float(top), bucket, thresholds)
        _TABLES[top] = (bucket, thresholds)
    return _TABLES[top]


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
        # the table is 5x faster than the formula for 8-bit codes (measured on 72M values);
        # for 16-bit codes its bisection costs what the power does
        pixels = src.size // 3
        if srgb and top <= 255 and src.size >= _TABLE_MIN and (
                float(top) in _TABLES or src.size >= _TABLE_BUILD_MIN):
            bucket, thresholds = _tables(float(top))
            _kernel(_encode_srgb_table, pixels)(src.reshape(-1).view(np.int32), out.reshape(-1),
                                                float(top), bucket, thresholds)
        else:
            _kernel(_encode_flat, pixels)(src.reshape(-1), out.reshape(-1), float(top), bool(srgb))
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
        _kernel(_encode_normals, src.size // 3)(src.reshape(-1, 3), out.reshape(-1, 3), float(top),
                                                bool(flip_y))
    return out


# -- decoding (buffers.read_colour / read_normals / RGBNImage) -------------------------------
# The same values as the NumPy formulations they replace, to the bit (tests/test_codec.py);
# one pass each, no float64 picture-sized temporaries.


@nb.njit(parallel=True, cache=True, nogil=True)
def _decode_lut(raw, lut, top, alpha_top, out, saturated):
    for r in nb.prange(raw.shape[0]):
        for c in range(raw.shape[1]):
            sat = False
            for k in range(raw.shape[2]):
                code = raw[r, c, k]
                if k == 3:  # alpha: scaled, not decoded
                    out[r, c, k] = np.float32(code) / alpha_top
                else:
                    out[r, c, k] = lut[code]
                    if code >= top:
                        sat = True
            saturated[r, c] = sat


def decode_colour(raw, lut, top):
    """Linear float32 picture and saturation mask of stored integer codes, in one pass.

    Parameters
    ----------
    raw : (H, W, C) uint8 or uint16 array, C = 1, 3 or 4
    lut : (top + 1,) float32 array
        Linear value of every code.
    top : int
        The top code (a colour channel at it is saturated; the alpha channel, if any, is not
        decoded but scaled by it).

    Returns
    -------
    image : (H, W, C) float32
    saturated : (H, W) bool
    """
    raw = np.ascontiguousarray(raw)
    out = np.empty(raw.shape, np.float32)
    sat = np.empty(raw.shape[:2], np.bool_)
    with _LOCK:
        _kernel(_decode_lut, raw.shape[0] * raw.shape[1])(
            raw, np.ascontiguousarray(lut, np.float32), int(top), np.float32(top), out, sat)
    return out, sat


@nb.njit(parallel=True, cache=True, nogil=True)
def _decode_normals(raw, scale, is_int, flip_y, out, known, far):
    for r in nb.prange(raw.shape[0]):
        n_far = 0
        for c in range(raw.shape[1]):
            x = np.float32(raw[r, c, 0])
            y = np.float32(raw[r, c, 1])
            z = np.float32(raw[r, c, 2])
            if is_int:
                stored_zero = x == 0 and y == 0 and z == 0
                # float32(code) * float32(2 / top) - 1, each rounded to float32
                x = np.float32(np.float32(np.float64(x) * scale) - np.float32(1.0))
                y = np.float32(np.float32(np.float64(y) * scale) - np.float32(1.0))
                z = np.float32(np.float32(np.float64(z) * scale) - np.float32(1.0))
            else:
                stored_zero = not (x != 0 or y != 0 or z != 0)
            if flip_y:
                y = -y
            xd, yd, zd = np.float64(x), np.float64(y), np.float64(z)
            norm = np.sqrt(xd * xd + yd * yd + zd * zd)
            ok = np.isfinite(norm) and norm > 1e-6 and not stored_zero
            known[r, c] = ok
            if ok:
                out[r, c, 0] = np.float32(xd / norm)
                out[r, c, 1] = np.float32(yd / norm)
                out[r, c, 2] = np.float32(zd / norm)
                if abs(norm - 1.0) > 0.2:
                    n_far += 1
            else:
                out[r, c, 0] = 0.0
                out[r, c, 1] = 0.0
                out[r, c, 2] = 0.0
        far[r] = n_far


def decode_normals(raw, top, flip_y):
    """Unit normals of a stored normal map, in one pass (what ``buffers.read_normals`` did).

    Parameters
    ----------
    raw : (H, W, 3) array
        Integer codes of ``(n + 1) / 2`` (``top`` given) or float vectors (``top`` None).
    top : int or None
    flip_y : bool
        Negate y (DirectX maps).

    Returns
    -------
    normals : (H, W, 3) float32
        Renormalised (float64 norm), zero where unknown.
    known : (H, W) bool
        Finite, longer than 1e-6 and not stored as all zeros.
    n_far : int
        Known pixels whose stored length was more than 0.2 from 1.
    """
    raw = np.ascontiguousarray(raw)
    out = np.empty(raw.shape, np.float32)
    known = np.empty(raw.shape[:2], np.bool_)
    far = np.empty(raw.shape[0], np.int64)
    scale = float(np.float32(2.0 / top)) if top is not None else 1.0
    with _LOCK:
        _kernel(_decode_normals, raw.shape[0] * raw.shape[1])(raw, scale, top is not None,
                                                              bool(flip_y), out, known, far)
    return out, known, int(far.sum())


@nb.njit(parallel=True, cache=True, nogil=True)
def _renormalise(normals, mask, bad):
    for r in nb.prange(normals.shape[0]):
        n_bad = 0
        for c in range(normals.shape[1]):
            if not mask[r, c]:
                continue
            xd = np.float64(normals[r, c, 0])
            yd = np.float64(normals[r, c, 1])
            zd = np.float64(normals[r, c, 2])
            norm = np.sqrt(xd * xd + yd * yd + zd * zd)
            if not (np.isfinite(norm) and norm > 1e-6):
                n_bad += 1
                continue
            normals[r, c, 0] = np.float32(xd / norm)
            normals[r, c, 1] = np.float32(yd / norm)
            normals[r, c, 2] = np.float32(zd / norm)
        bad[r] = n_bad


def renormalise(normals, mask):
    """Renormalise ``normals`` in place where ``mask`` (float64 norm, float32 result);
    returns the number of masked pixels with zero or non-finite normals (left as they are)."""
    bad = np.empty(normals.shape[0], np.int64)
    with _LOCK:
        _kernel(_renormalise, normals.shape[0] * normals.shape[1])(
            normals, np.ascontiguousarray(mask, dtype=np.bool_), bad)
    return int(bad.sum())


# -- channel order -------------------------------------------------------------------------
# OpenCV reads and writes BGR(A); the pictures are RGB(A). A swapped copy is one more
# picture-sized array per file (144 MB for a 24-Mpx 16-bit RGB picture), so the first and
# third channels are exchanged in place.


@nb.njit(parallel=True, cache=True, nogil=True)
def _swap_rb(flat):
    for i in nb.prange(flat.shape[0]):
        v = flat[i, 0]
        flat[i, 0] = flat[i, 2]
        flat[i, 2] = v


def swap_red_blue_inplace(arr):
    """Exchange channels 0 and 2 of a C-contiguous (H, W, 3 or 4) array in place (RGB(A) <->
    BGR(A)); returns ``arr``."""
    with _LOCK:
        _kernel(_swap_rb, arr.shape[0] * arr.shape[1])(arr.reshape(-1, arr.shape[2]))
    return arr
