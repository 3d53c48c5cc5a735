"""PNG written a band of rows at a time (the codes never exist whole), and its levels."""

from __future__ import annotations

import struct  # noqa: E402
from pathlib import Path  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402
from .._shared.atomic import atomic_path  # noqa: E402
from ..errors import ImageFileError, InputError
import zlib


def png_params(png_compression):
    """cv2.imwrite parameters of a PNG compression level (None: OpenCV's speed setting)."""
    if png_compression is None:
        return []
    if isinstance(png_compression, bool) or not isinstance(png_compression, (int, np.integer)) \
            or not 0 <= png_compression <= 9:
        raise InputError(f"png_compression={png_compression!r}: must be an integer level from 0 (fastest, largest) to "
                         "9 (smallest, slowest)")
    return [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]


def write_png_bands(path, shape, bands, *, png_compression=None, band_rows=64) -> None:
    """Write a PNG band of rows at a time, atomically: the picture's codes never exist whole.

    Parameters
    ----------
    path : str or Path
    shape : (H, W)
    bands : callable
        ``bands(r0, r1)`` returns rows r0:r1 as stored codes, ``(r1 - r0, W)`` or
        ``(r1 - r0, W, C)`` (C = 1-4, RGB(A) order) of uint8 or uint16, the same dtype and
        channels for every band.
    png_compression : int, optional
        zlib level 0-9 (default 1, OpenCV's speed setting).
    band_rows : int
        Rows per band.

    Notes
    -----
    Every row is filtered with PNG's "Up" filter and the bands are deflated as one zlib
    stream (``zlib`` releases the GIL, so files written in threads compress side by side);
    any PNG reader gives back the codes exactly. Memory: one band and its bytes.
    """
    path = Path(path)
    h, w = int(shape[0]), int(shape[1])
    params = png_params(png_compression)  # refused before anything is written
    level = 1 if not params else params[1]

    with atomic_path(path) as tmp:
        try:
            with open(tmp, "wb") as fh:
                _png_stream(fh, h, w, bands, level, band_rows)
        except OSError as exc:  # as write_stored says it (a full disk, a read-only folder)
            raise ImageFileError(f"{path}: cannot write ({exc.strerror or exc}; the disk may be "
                                 "full, or the folder is missing or not writable)") from None


def _png_chunk(fh, kind, data):
    fh.write(struct.pack(">I", len(data)) + kind + data)
    fh.write(struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)) & 0xFFFFFFFF))


def _png_stream(fh, h, w, bands, level, band_rows):
    """The PNG of :func:`write_png_bands` into an open binary file."""
    fh.write(b"\x89PNG\r\n\x1a\n")
    z = zlib.compressobj(level)
    prev = None
    for r0 in range(0, h, band_rows):
        r1 = min(r0 + band_rows, h)
        band = np.asarray(bands(r0, r1))
        if band.ndim == 2:
            band = band[:, :, None]
        if prev is None:  # the header, from the first band
            channels = band.shape[2]
            depth = {np.dtype(np.uint8): 8, np.dtype(np.uint16): 16}[band.dtype]
            colour = {1: 0, 2: 4, 3: 2, 4: 6}[channels]  # grey, grey+alpha, RGB, RGBA
            _png_chunk(fh, b"IHDR", struct.pack(">IIBBBBB", w, h, depth, colour, 0, 0, 0))
            prev = np.zeros(w * channels * depth // 8, np.uint8)
        raw = np.ascontiguousarray(band, dtype=">u2" if depth == 16 else np.uint8)
        raw = raw.view(np.uint8).reshape(r1 - r0, -1)
        rows = np.empty((r1 - r0, raw.shape[1] + 1), np.uint8)
        rows[:, 0] = 2  # "Up": each byte minus the one above it, modulo 256
        np.subtract(raw[0], prev, out=rows[0, 1:])
        np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])
        prev = raw[-1].copy()
        data = z.compress(rows.data)
        if data:
            _png_chunk(fh, b"IDAT", data)
        del band, raw, rows
    _png_chunk(fh, b"IDAT", z.flush())
    _png_chunk(fh, b"IEND", b"")
