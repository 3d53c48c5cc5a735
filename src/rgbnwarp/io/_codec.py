"""Compiled encoding of linear pictures to 8/16-bit codes, for :mod:`rgbnwarp.io` only.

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

from .._shared import numba_cache as _numba_cache

_numba_cache.ensure(_Path(__file__).parent.parent)  # before numba reads its cache settings

import threading  # noqa: E402

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

from .._shared import parallel as _parallel  # noqa: E402

# Outputs are written from several threads at once (pipeline.save_result); Numba's
# "workqueue" threading layer aborts on concurrent parallel calls, so the compiled passes
# run one at a time (each uses every core) while the PNG encoders run side by side.
_LOCK = threading.RLock()  # re-entrant: a locked caller job may encode


def _kernel(kernel, pixels):
    """The pass for a picture of ``pixels`` pixels: the parallel one, or its serial twin up to
    rgbnwarp._shared.parallel.SERIAL_PIXELS (a pass takes a millisecond or two there, and the serial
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
# The same values as the NumPy formulations they replace, to the bit (tests/io/test_codec.py);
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
            # any finite non-zero vector is a direction (a map scaled by 1e-20 included)
            ok = np.isfinite(norm) and norm > 0.0 and not stored_zero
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
        Finite, not zero and not stored as all zeros.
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
            if not (np.isfinite(norm) and norm > 0.0):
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


# -- compressed data checks (rgbnwarp.io._formats: damage found before a decoder sees it) ------------
# OpenCV decodes a TIFF whose LZW or PackBits data is damaged into a picture (it only logs the
# codec's complaint) and libjpeg decodes a JPEG with a bad Huffman code with a warning on fd 2:
# these walks of the compressed data find what those decoders complain about, without decoding.
# Each returns a status (0: whole) and the byte where it stopped; tests/naive.py has their twins.

OK, BAD_CODE, SHORT, EXTRA, BAD_RESTART = 0, 1, 2, 3, 4


@nb.njit(cache=True, nogil=True)
def check_jpeg_scan(data, start, end, n_mcus, dc_table, ac_table, lut_len, lut_val, mincode,
                    maxcode, valptr, huffval, restart):
    """Walk the Huffman codes of one sequential JPEG scan (``data[start:end]``; ``dc_table`` and
    ``ac_table`` give the tables of each block of an MCU). Returns ``(status, byte)``: a bad
    code, data that ends before the last MCU, bytes left over after it (or before a restart
    marker), or a restart marker missing or out of order, as libjpeg would warn about them.

    The bits come through a 64-bit buffer of whole bytes (0xFF 0x00 unstuffed, fill bytes
    skipped, as libjpeg reads them); codes of up to 9 bits are found by table (``lut_len``,
    ``lut_val``: length and symbol of every 9-bit prefix), longer ones by JPEG F.2.2.3's walk.
    One loop decodes every symbol of a block: the DC category (table ``dc_table[b]``), then
    the AC run/size pairs (``ac_table[b]``) up to the end of block.
    """
    pos = start
    buf = np.uint64(0)
    nbits = 0
    n_rst = 0
    n_blocks = dc_table.shape[0]
    for m in range(n_mcus):
        if restart > 0 and m > 0 and m % restart == 0:
            if nbits >= 8:  # whole bytes unused before the restart marker
                return EXTRA, pos
            nbits = 0
            while pos + 1 < end and data[pos] == 0xFF and data[pos + 1] == 0xFF:
                pos += 1
            if pos >= end or data[pos] != 0xFF:
                return (EXTRA if pos < end else BAD_RESTART), pos
            if pos + 1 >= end or data[pos + 1] != 0xD0 + (n_rst % 8):
                return BAD_RESTART, pos
            pos += 2
            n_rst += 1
        for b in range(n_blocks):
            t = dc_table[b]
            k = 0  # 0: the DC symbol comes next; 1..63: the next AC coefficient
            while True:
                if nbits < 32:  # refill whole bytes, up to the next marker
                    while nbits <= 56 and pos < end:
                        byte = data[pos]
                        if byte == 0xFF:
                            q = pos + 1
                            while q < end and data[q] == 0xFF:
                                q += 1
                            if q >= end or data[q] != 0:
                                break  # a marker (RST or the scan's end)
                            pos = q + 1
                        else:
                            pos += 1
                        buf = (buf << np.uint64(8)) | np.uint64(byte)
                        nbits += 8
                if nbits >= 9:
                    peek = np.int64((buf >> np.uint64(nbits - 9)) & np.uint64(511))
                else:  # near a marker: zeros after the last bits (as libjpeg pads)
                    peek = np.int64((buf << np.uint64(9 - nbits)) & np.uint64(511))
                size = lut_len[t, peek]
                if size > 0:
                    if size > nbits:
                        return SHORT, pos
                    sym = lut_val[t, peek]
                    nbits -= size
                else:
                    length = 9
                    while True:
                        length += 1
                        if length > 16:
                            return BAD_CODE, pos
                        if length > nbits:
                            return SHORT, pos
                        code = np.int64((buf >> np.uint64(nbits - length))
                                        & np.uint64((1 << length) - 1))
                        if code <= maxcode[t, length]:
                            break
                    sym = huffval[t, valptr[t, length] + code - mincode[t, length]]
                    nbits -= length
                if k == 0:
                    extra = sym
                    if extra > 16:
                        return BAD_CODE, pos
                    k = 1
                    t = ac_table[b]
                else:
                    r = sym >> 4
                    extra = sym & 15
                    if extra == 0 and r != 15:
                        break  # end of block
                    k += r + 1
                if extra:
                    if nbits < extra:
                        while nbits <= 56 and pos < end:
                            byte = data[pos]
                            if byte == 0xFF:
                                q = pos + 1
                                while q < end and data[q] == 0xFF:
                                    q += 1
                                if q >= end or data[q] != 0:
                                    break
                                pos = q + 1
                            else:
                                pos += 1
                            buf = (buf << np.uint64(8)) | np.uint64(byte)
                            nbits += 8
                        if nbits < extra:
                            return SHORT, pos
                    nbits -= extra
                if k >= 64:
                    break
    if nbits >= 8:  # after the last code: whole bytes unused...
        return EXTRA, pos
    while pos < end:  # ...or anything but fill bytes (and a restart marker) before the marker
        if data[pos] != 0xFF:
            return EXTRA, pos
        if pos + 1 < end and 0xD0 <= data[pos + 1] <= 0xD7:
            pos += 1
        pos += 1
    return OK, pos


@nb.njit(cache=True, nogil=True)
def check_lzw(data, start, end, expected):
    """Walk a TIFF LZW strip (MSB-first codes of 9-12 bits, Clear 256, EOI 257, the table grown
    one code early): a code not yet in the table, a table overflow, or fewer bytes than
    ``expected`` is damage. Returns ``(status, decoded bytes)``."""
    lengths = np.zeros(5120, np.int64)  # libtiff's table: 4096 codes and 1024 of slack
    for i in range(256):
        lengths[i] = 1
    width = 9
    nxt = 258
    prev = -1
    out = 0
    bitpos = start * 8
    limit = end * 8
    while out < expected:  # libtiff stops when the strip is full
        if bitpos + width > limit:
            break  # no EOI: whole if the data is all there
        i = bitpos >> 3  # the code lies in three bytes from here (12 bits + 7 of offset)
        v = np.int64(data[i]) << 16
        if i + 1 < end:
            v |= np.int64(data[i + 1]) << 8
        if i + 2 < end:
            v |= np.int64(data[i + 2])
        code = (v >> (24 - (bitpos & 7) - width)) & ((1 << width) - 1)
        bitpos += width
        if code == 257:
            break
        if code == 256:
            width = 9
            nxt = 258
            prev = -1
            continue
        if prev < 0:
            if code > 255:
                return BAD_CODE, out
            out += 1
            prev = code
            continue
        if code < nxt:
            size = lengths[code]
        elif code == nxt:
            size = lengths[prev] + 1
        else:
            return BAD_CODE, out  # "using code not yet in table"
        if nxt > 5118:
            return BAD_CODE, out  # the table overflows (no Clear came)
        lengths[nxt] = lengths[prev] + 1
        nxt += 1
        if nxt >= (1 << width) - 1 and width < 12:
            width += 1
        out += size
        prev = code
    return (OK if out >= expected else SHORT), out


@nb.njit(cache=True, nogil=True)
def check_packbits(data, start, end, expected):
    """Walk a TIFF PackBits strip: it must give exactly ``expected`` bytes before its data ends.
    Returns ``(status, decoded bytes)``."""
    i = start
    out = 0
    while out < expected:
        if i >= end:
            return SHORT, out
        n = np.int64(data[i])
        i += 1
        if n < 128:  # n + 1 literal bytes
            if i + n + 1 > end:
                return SHORT, out
            out += n + 1
            i += n + 1
        elif n > 128:  # one byte repeated 257 - n times
            if i + 1 > end:
                return SHORT, out
            out += 257 - n
            i += 1
    # a run past the strip's end: libtiff discards it "to avoid buffer overrun"
    return (OK if out == expected else EXTRA), out


@nb.njit(cache=True, nogil=True)
def check_strips(data, offsets, counts, expected, lzw):
    """:func:`check_lzw` (``lzw``) or :func:`check_packbits` of every strip or tile; returns
    ``(status, index, decoded bytes)`` of the first damaged one, ``(OK, -1, 0)`` when whole.
    Old-style LZW strips (least significant bit first: 0x00 then an odd byte) are skipped."""
    for k in range(offsets.shape[0]):
        off = offsets[k]
        end = off + counts[k]
        if lzw:
            if counts[k] >= 2 and data[off] == 0 and (data[off + 1] & 1):
                continue
            status, got = check_lzw(data, off, end, expected[k])
        else:
            status, got = check_packbits(data, off, end, expected[k])
        if status != OK:
            return status, k, got
    return OK, -1, 0
