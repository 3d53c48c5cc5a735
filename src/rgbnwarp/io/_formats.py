"""What an image file says about itself, read without decoding it: its type, size and wholeness.

:mod:`rgbnwarp.io` asks this module two things about every PNG, JPEG, TIFF and
OpenEXR file before a decoder sees it:

- :func:`read_header`: the picture's size (and, for TIFF, samples and bits), from the
  header alone, so that a decompression bomb is refused from a few bytes and inputs of
  different sizes are refused before any of them is decoded;
- :func:`check_structure`: whether the file is whole. A truncated or damaged file is
  refused here, from the format's own structure (PNG's chunk lengths and CRC-32
  checksums and its IEND chunk; JPEG's marker segments, its end-of-image marker and, for
  sequential Huffman scans, every code; TIFF's strips or tiles lying inside the file, at
  their full length for uncompressed data, and the data of LZW, PackBits and Deflate
  strips; OpenEXR's offset table, chunk leaders and ZIP checksums), instead of from what a
  decoder prints on file descriptor 2 (which any thread may write to, so it cannot say
  which file is damaged).

The compressed-data walks (compiled, in :mod:`rgbnwarp.io._codec`) find what libjpeg and
libtiff complain about when they decode (and then decode anyway: OpenCV returns the
picture); a decoder may still refuse a file that passes (cv2.imdecode returns None or
raises, and buffers says so). What no structure protects is not detected: data without a
checksum that still decodes to valid codes (a JPEG's entropy-coded data, PackBits literals,
uncompressed samples), and the scans of progressive JPEGs, whose markers alone are checked.

Errors are :class:`FormatError`, whose text says what is wrong in a few words; the
caller prefixes the path and the fix.
"""

from __future__ import annotations

import struct
import zlib
from typing import NamedTuple

import numpy as np
from . import _codec

__all__ = ["FormatError", "Header", "sniff", "read_header", "check_structure", "Source"]


class FormatError(ValueError):
    """The file is not a whole, readable file of its format; ``str()`` says why."""


class Header(NamedTuple):
    """What a file's header declares.

    Attributes
    ----------
    kind : str
        ``".png"``, ``".jpg"``, ``".tif"`` (classic and BigTIFF) or ``".exr"``.
    height, width : int
    samples : int or None
        Samples (channels) per pixel where the header says (PNG, JPEG, TIFF).
    bits : int or None
        Bits per sample where the header says.
    info : dict
        Format details :func:`check_structure` uses (TIFF strips, EXR chunk layout).
    """

    kind: str
    height: int
    width: int
    samples: int | None = None
    bits: int | None = None
    info: dict = {}


def sniff(head: bytes):
    """The file type of some leading bytes (``".png"``, ...), or None when unrecognised."""
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return ".png"
    if head[:3] == b"\xff\xd8\xff":
        return ".jpg"
    if head[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return ".tif"
    if head[:6] == b"\x93NUMPY":
        return ".npy"
    if head[:4] == b"\x76\x2f\x31\x01":
        return ".exr"
    return None


class Source:
    """Random access to a file's bytes: an open binary file or a bytes-like object."""

    def __init__(self, data=None, fh=None, size=None):
        self.data = data
        self.fh = fh
        self.size = len(data) if data is not None else int(size)

    def read(self, offset, n, what="a header field"):
        """``n`` bytes at ``offset``; FormatError when they lie past the end of the file."""
        if offset < 0 or n < 0 or offset + n > self.size:
            raise FormatError(f"has {what} past its end (at byte {offset:,} of "
                              f"{self.size:,}; truncated or damaged)")
        if self.data is not None:
            return bytes(self.data[offset:offset + n])
        self.fh.seek(offset)
        raw = self.fh.read(n)
        if len(raw) != n:
            raise FormatError(f"has {what} past its end (truncated)")
        return raw


# -- headers ---------------------------------------------------------------------------------


def read_header(src: Source, kind: str) -> Header:
    """The header of a file of type ``kind`` (from :func:`sniff`).

    Raises
    ------
    FormatError
        The header is short, inconsistent or declares an empty picture.
    """
    if kind == ".png":
        return _png_header(src)
    if kind == ".jpg":
        return _jpeg_header(src)
    if kind == ".tif":
        return _tiff_header(src)
    if kind == ".exr":
        return _exr_header(src)
    raise FormatError(f"has no header this reader knows ({kind})")


def _positive(width, height):
    if width < 1 or height < 1:
        raise FormatError(f"its header declares an empty picture ({width}x{height})")


def _png_header(src):
    if src.size < 33:
        raise FormatError(f"is {src.size} bytes long, shorter than a PNG header (33 bytes; "
                          "truncated)")
    raw = src.read(8, 25)
    length, ctype = struct.unpack(">I4s", raw[:8])
    if ctype != b"IHDR" or length != 13:
        raise FormatError("its first chunk is not a PNG header (IHDR)")
    width, height, depth, colour = struct.unpack(">IIBB", raw[8:18])
    _positive(width, height)
    samples = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(colour)
    if samples is None or depth not in (1, 2, 4, 8, 16):
        raise FormatError(f"its header declares an impossible PNG pixel format (colour type "
                          f"{colour}, {depth} bits)")
    return Header(".png", height, width, samples, depth)


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_header(src):
    if src.size < 4:
        raise FormatError(f"is {src.size} bytes long, too short for a JPEG file (truncated)")
    pos = 2
    while True:
        # a marker: 0xFF (any number of fill bytes), then its code
        byte = src.read(pos, 1, "a JPEG marker")
        if byte != b"\xff":
            raise FormatError(f"has no JPEG marker at byte {pos:,} (damaged)")
        while byte == b"\xff":
            pos += 1
            byte = src.read(pos, 1, "a JPEG marker")
        marker = byte[0]
        pos += 1
        if marker in (0x01,) or 0xD0 <= marker <= 0xD7:
            continue
        if marker == 0xD9 or marker == 0xDA:
            raise FormatError("has no frame header (SOF) before its image data (damaged)")
        if marker < 0xC0 or marker == 0xD8:
            raise FormatError(f"has an invalid JPEG marker 0xFF{marker:02X} at byte {pos - 2:,} "
                              "(damaged)")
        (length,) = struct.unpack(">H", src.read(pos, 2, "a JPEG segment length"))
        if length < 2:
            raise FormatError(f"has a JPEG segment of impossible length {length} (damaged)")
        if marker in _SOF:
            data = src.read(pos + 2, 6, "the JPEG frame header")
            bits, height, width, comps = struct.unpack(">BHHB", data)
            if height == 0:
                raise FormatError("declares its height later in the file (DNL marker), which "
                                  "is not supported; save it again as a plain JPEG")
            _positive(width, height)
            return Header(".jpg", height, width, comps, bits)
        pos += length


# TIFF field types: struct code and size in bytes (RATIONAL kinds have no integer value)
_TIFF_TYPES = {1: ("B", 1), 2: ("B", 1), 3: ("H", 2), 4: ("I", 4), 5: (None, 8), 6: ("b", 1),
               7: ("B", 1), 8: ("h", 2), 9: ("i", 4), 10: (None, 8), 11: ("f", 4),
               12: ("d", 8), 13: ("I", 4), 16: ("Q", 8), 17: ("q", 8), 18: ("Q", 8)}
_TIFF_INTEGER = {1, 3, 4, 6, 8, 9, 13, 16, 17, 18}
_TIFF_NAMES = {256: "ImageWidth", 257: "ImageLength", 258: "BitsPerSample", 259: "Compression",
               273: "StripOffsets", 277: "SamplesPerPixel", 278: "RowsPerStrip",
               279: "StripByteCounts", 284: "PlanarConfiguration", 322: "TileWidth",
               323: "TileLength", 324: "TileOffsets", 325: "TileByteCounts"}
_TIFF_MAX_ENTRIES = 4096
_TIFF_MAX_VALUES = 1 << 24  # strips or tiles of one picture (16 M: far beyond any real file)


def _tiff_header(src):
    if src.size < 8:
        raise FormatError(f"is {src.size} bytes long, shorter than a TIFF header (8 bytes; "
                          "truncated)")
    head = src.read(0, 8, "the TIFF header")
    order = "<" if head[:2] == b"II" else ">"
    (magic,) = struct.unpack(order + "H", head[2:4])
    if magic == 43:  # BigTIFF: 8-byte offsets and counts
        more = src.read(4, 12, "the BigTIFF header")
        size, zero, first = struct.unpack(order + "HHQ", more)
        if size != 8 or zero != 0:
            raise FormatError("has an impossible BigTIFF header (damaged)")
        big = True
    else:
        (first,) = struct.unpack(order + "I", head[4:8])
        big = False
    count_fmt, count_size, entry_size, inline = ("Q", 8, 20, 8) if big else ("H", 2, 12, 4)
    (n,) = struct.unpack(order + count_fmt, src.read(first, count_size, "the TIFF directory"))
    if not 1 <= n <= _TIFF_MAX_ENTRIES:
        raise FormatError(f"has a TIFF directory of {n} entries (damaged)")
    table = src.read(first + count_size, n * entry_size, "the TIFF directory")
    fields = {}
    for i in range(n):
        entry = table[i * entry_size:(i + 1) * entry_size]
        tag, typ = struct.unpack(order + "HH", entry[:4])
        if tag not in _TIFF_NAMES:
            continue
        (count,) = struct.unpack(order + ("Q" if big else "I"), entry[4:4 + inline])
        name = _TIFF_NAMES[tag]
        if typ not in _TIFF_INTEGER:
            raise FormatError(f"has its TIFF field {name} stored as type {typ}, not an integer "
                              "(damaged)")
        code, width = _TIFF_TYPES[typ]
        if not 1 <= count <= _TIFF_MAX_VALUES:
            raise FormatError(f"has its TIFF field {name} with {count:,} values (damaged)")
        nbytes = count * width
        value_field = entry[4 + inline:4 + 2 * inline]
        if nbytes <= inline:
            raw = value_field[:nbytes]
        else:  # stored elsewhere: the field holds its offset
            (offset,) = struct.unpack(order + ("Q" if big else "I"), value_field)
            raw = src.read(offset, nbytes, f"the TIFF field {name}")
        values = np.frombuffer(raw, np.dtype(order + code), count)
        if values.min() < 0 or values.max() >= 1 << 62:
            raise FormatError(f"has an impossible TIFF field {name} (a value of "
                              f"{int(values.min() if values.min() < 0 else values.max())}; damaged)")
        fields[tag] = values.astype(np.int64)

    def one(tag, default=None):
        if tag not in fields:
            if default is None:
                raise FormatError(f"has no TIFF field {_TIFF_NAMES[tag]} (damaged)")
            return default
        v = fields[tag]
        return int(v[0])

    width, height = one(256), one(257)
    _positive(width, height)
    samples = one(277, 1)
    bits = fields.get(258)
    if bits is not None and len(set(int(b) for b in bits)) > 1:
        raise FormatError("stores channels of different bit depths, which is not supported; "
                          "save it with one bit depth")
    info = {"fields": fields, "big": big}
    return Header(".tif", height, width, samples, int(bits[0]) if bits is not None else 1, info)


_EXR_LINES = {0: 1, 1: 1, 2: 1, 3: 16, 4: 32, 5: 16, 6: 32, 7: 32, 8: 32, 9: 256}
_EXR_MAX_HEADER = 1 << 24


def _exr_header(src):
    if src.size < 8:
        raise FormatError(f"is {src.size} bytes long, shorter than an OpenEXR header (8 bytes; "
                          "truncated)")
    (flags,) = struct.unpack("<I", src.read(4, 4, "the OpenEXR version field"))
    if flags & 0xFF != 2:
        raise FormatError(f"has OpenEXR version {flags & 0xFF}; version 2 is supported")
    tiled, long_names, deep, multi = (bool(flags & b) for b in (0x200, 0x400, 0x800, 0x1000))
    limit = 255 if long_names else 31
    pos = 8
    attrs = {}

    def text(at):
        if at >= src.size:
            raise FormatError("ends inside its OpenEXR header (truncated)")
        raw = src.read(at, min(limit + 1, src.size - at), "an OpenEXR attribute")
        end = raw.find(b"\x00")
        if end < 0 and len(raw) <= limit:
            raise FormatError("ends inside its OpenEXR header (truncated)")
        if end < 0:
            raise FormatError("has an OpenEXR attribute name longer than allowed (damaged)")
        return raw[:end].decode("latin-1"), at + end + 1

    while True:
        if pos - 8 > _EXR_MAX_HEADER:
            raise FormatError("has an OpenEXR header over 16 MB (damaged)")
        name, pos = text(pos)
        if not name:
            break
        typ, pos = text(pos)
        (size,) = struct.unpack("<i", src.read(pos, 4, f"the OpenEXR attribute {name}"))
        if size < 0:
            raise FormatError(f"has the OpenEXR attribute {name} of negative size (damaged)")
        if name in ("dataWindow", "compression", "chunkCount", "channels"):
            attrs[name] = (typ, src.read(pos + 4, size, f"the OpenEXR attribute {name}"))
        else:
            src.read(pos + 4, size, f"the OpenEXR attribute {name}")  # it must lie in the file
        pos += 4 + size
    if "dataWindow" not in attrs or len(attrs["dataWindow"][1]) != 16:
        raise FormatError("has no OpenEXR dataWindow (damaged)")
    x0, y0, x1, y1 = struct.unpack("<iiii", attrs["dataWindow"][1])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    _positive(width, height)
    compression = attrs["compression"][1][0] if "compression" in attrs else None
    info = {"table": pos, "scanline": not (tiled or deep or multi), "compression": compression,
            "y0": y0, "channels": _exr_channels(attrs["channels"][1]) if "channels" in attrs
            else None}
    return Header(".exr", height, width, None, None, info)


# -- structure -------------------------------------------------------------------------------


def check_structure(data, header: Header) -> None:
    """Refuse a file whose structure is broken (see the module docstring).

    Parameters
    ----------
    data : bytes-like
        The whole file.
    header : Header
        From :func:`read_header` on the same bytes.

    Raises
    ------
    FormatError
    """
    if header.kind == ".png":
        _png_structure(data)
    elif header.kind == ".jpg":
        _jpeg_structure(data)
    elif header.kind == ".tif":
        _tiff_structure(data, header)
    elif header.kind == ".exr":
        _exr_structure(data, header)


def _png_structure(data):
    view = memoryview(data)
    n = len(view)
    pos = 8
    seen_data = False
    while True:
        if pos + 12 > n:
            raise FormatError(f"ends at byte {n:,}, inside a chunk, before the PNG end marker "
                              "IEND (truncated)")
        length, ctype = struct.unpack_from(">I4s", view, pos)
        end = pos + 8 + length
        if length > 0x7FFFFFFF or end + 4 > n:
            raise FormatError(f"has a PNG chunk at byte {pos:,} running past the end of the file "
                              "(truncated)")
        (stored,) = struct.unpack_from(">I", view, end)
        if zlib.crc32(view[pos + 4:end]) != stored:
            name = ctype.decode("latin-1") if ctype.isalpha() else "?"
            raise FormatError(f"has a damaged PNG chunk ({name} at byte {pos:,} fails its CRC "
                              "checksum)")
        if ctype == b"IDAT":
            seen_data = True
        elif ctype == b"IEND":
            break
        pos = end + 4
    if not seen_data:
        raise FormatError("holds no image data (no IDAT chunk)")


def _jpeg_structure(data):
    a, frame, scans = _jpeg_segments(data)
    if frame is not None and frame[0] in (0xC0, 0xC1):  # sequential Huffman: walk every code
        for body, tabs, rst, start, stop in scans:
            _jpeg_scan(a, frame, body, tabs, rst, start, stop)


def _jpeg_segments(data):
    """Walk a JPEG's marker segments up to its end marker: ``(bytes as uint8, frame, scans)``;
    ``frame`` = (SOF marker, height, width, {component: (h, v)}), each scan = (its header,
    the Huffman tables in force, the restart interval, the first byte of its entropy-coded
    data, the byte of the marker that ends it)."""
    a = np.frombuffer(data, np.uint8)
    n = a.size
    # candidate markers in entropy-coded data: 0xFF followed by neither a stuffed 0x00, a
    # fill byte 0xFF nor a restart marker (computed once, for every scan)
    ff = np.flatnonzero(a[:-1] == 0xFF)
    nxt = a[ff + 1]
    markers = ff[~((nxt == 0x00) | (nxt == 0xFF) | ((nxt >= 0xD0) & (nxt <= 0xD7)))]
    pos = 2
    tables, frame, restart, scans = {}, None, 0, []
    while True:
        if pos + 1 >= n:
            raise FormatError("ends without the JPEG end-of-image marker (truncated)")
        if a[pos] != 0xFF:
            raise FormatError(f"has no JPEG marker at byte {pos:,} (damaged)")
        while pos + 1 < n and a[pos + 1] == 0xFF:
            pos += 1
        marker = int(a[pos + 1]) if pos + 1 < n else None
        if marker is None:
            raise FormatError("ends without the JPEG end-of-image marker (truncated)")
        pos += 2
        if marker == 0xD9:
            if not scans:
                raise FormatError("holds no image data (no JPEG scan)")
            break
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            continue
        if marker < 0xC0 or marker == 0xD8:
            raise FormatError(f"has an invalid JPEG marker 0xFF{marker:02X} at byte {pos - 2:,} "
                              "(damaged)")
        if pos + 2 > n:
            raise FormatError("ends inside a JPEG segment (truncated)")
        length = (int(a[pos]) << 8) | int(a[pos + 1])
        if length < 2 or pos + length > n:
            raise FormatError(f"has a JPEG segment at byte {pos - 2:,} running past the end of the "
                              "file (truncated)")
        body = a[pos + 2:pos + length]
        pos += length
        if marker == 0xC4:
            _jpeg_tables(body, tables)
        elif marker in _SOF and frame is None:
            frame = _jpeg_frame(marker, body)
        elif marker == 0xDD and body.size >= 2:
            restart = (int(body[0]) << 8) | int(body[1])
        elif marker == 0xDA:  # a scan: entropy-coded data up to the next marker
            k = int(np.searchsorted(markers, pos))
            if k >= markers.size:
                raise FormatError("ends inside its image data, without the JPEG end-of-image "
                                  "marker (truncated)")
            scans.append((body, dict(tables), restart, pos, int(markers[k])))
            pos = int(markers[k])
    return a, frame, scans


def _jpeg_tables(body, tables):
    """The Huffman tables of a DHT segment into ``tables`` ({(class, id): (counts, values)})."""
    i = 0
    while i < body.size:
        if i + 17 > body.size:
            raise FormatError("has a damaged JPEG Huffman table")
        tc, th = int(body[i]) >> 4, int(body[i]) & 15
        counts = body[i + 1:i + 17].astype(np.int64)
        total = int(counts.sum())
        if tc > 1 or th > 3 or total > 256 or i + 17 + total > body.size:
            raise FormatError("has a damaged JPEG Huffman table")
        tables[(tc, th)] = (counts, body[i + 17:i + 17 + total].astype(np.int32))
        i += 17 + total


def _jpeg_frame(marker, body):
    if body.size < 6:
        raise FormatError("has a damaged JPEG frame header")
    height = (int(body[1]) << 8) | int(body[2])
    width = (int(body[3]) << 8) | int(body[4])
    comps = {}
    for c in range(int(body[5])):
        j = 6 + 3 * c
        if j + 3 > body.size:
            raise FormatError("has a damaged JPEG frame header")
        comps[int(body[j])] = (int(body[j + 1]) >> 4, int(body[j + 1]) & 15)
    if not comps or any(not (1 <= h <= 4 and 1 <= v <= 4) for h, v in comps.values()):
        raise FormatError("has impossible JPEG sampling factors (damaged)")
    return marker, height, width, comps


def _huffman_arrays(tables):
    """The 4 DC (rows 0-3) and 4 AC (rows 4-7) Huffman tables as arrays: a 9-bit lookahead
    table (code length and symbol of every 9-bit prefix that starts a code of up to 9 bits,
    length 0 otherwise) and JPEG F.2.2.3's mincode/maxcode/valptr/huffval for longer codes."""
    lut_len = np.zeros((8, 512), np.int32)
    lut_val = np.zeros((8, 512), np.int32)
    mincode = np.zeros((8, 17), np.int32)
    maxcode = np.full((8, 18), -1, np.int32)
    valptr = np.zeros((8, 17), np.int32)
    huffval = np.zeros((8, 256), np.int32)
    for (tc, th), (counts, values) in tables.items():
        t = 4 * tc + th
        code = k = 0
        for length in range(1, 17):
            count = int(counts[length - 1])
            if count:
                valptr[t, length], mincode[t, length] = k, code
                if length <= 9:
                    for j in range(count):
                        lo = (code + j) << (9 - length)
                        lut_len[t, lo:lo + (1 << (9 - length))] = length
                        lut_val[t, lo:lo + (1 << (9 - length))] = values[k + j]
                code += count
                k += count
                maxcode[t, length] = code - 1
                if code > (1 << length):
                    raise FormatError("has an impossible JPEG Huffman table (damaged)")
            code <<= 1
        huffval[t, :values.size] = values
    return lut_len, lut_val, mincode, maxcode, valptr, huffval


_JPEG_PROBLEMS = {1: "a bad Huffman code", 2: "image data that ends before its last block",
                  3: "image data left over after its last block",
                  4: "a missing or misplaced restart marker"}


def _jpeg_scan(a, frame, body, tables, restart, start, stop):
    """Walk one sequential scan's Huffman codes (rgbnwarp.io._codec.check_jpeg_scan)."""
    n_mcus, dc, ac = _jpeg_scan_layout(frame, body, tables)
    status, where = _codec.check_jpeg_scan(a, start, stop, n_mcus, np.array(dc, np.int32),
                                           np.array(ac, np.int32), *_huffman_arrays(tables),
                                           restart)
    if status:
        raise FormatError(f"has damaged JPEG image data ({_JPEG_PROBLEMS[status]}, near byte "
                          f"{int(where):,})")


def _jpeg_scan_layout(frame, body, tables):
    """``(MCUs, DC table of each block of an MCU, AC table (4 + id) of each)`` of a scan."""
    _, height, width, comps = frame
    if body.size < 1 or body.size < 1 + 2 * int(body[0]) + 3:
        raise FormatError("has a damaged JPEG scan header")
    ns = int(body[0])
    hmax = max(h for h, _ in comps.values())
    vmax = max(v for _, v in comps.values())
    dc, ac = [], []
    for c in range(ns):
        cid, sel = int(body[1 + 2 * c]), int(body[2 + 2 * c])
        if cid not in comps or (0, sel >> 4) not in tables or (1, sel & 15) not in tables:
            raise FormatError("has a JPEG scan whose component or Huffman table is not defined "
                              "(damaged)")
        h, v = comps[cid]
        blocks = 1 if ns == 1 else h * v
        dc += [sel >> 4] * blocks
        ac += [4 + (sel & 15)] * blocks
    if ns == 1:
        h, v = comps[int(body[1])]
        n_mcus = (-(-(-(-width * h // hmax)) // 8)) * (-(-(-(-height * v // vmax)) // 8))
    else:
        n_mcus = -(-width // (8 * hmax)) * -(-height // (8 * vmax))
    return n_mcus, dc, ac


def _tiff_structure(data, header):
    src = Source(data)
    f = header.info["fields"]
    width, height = header.width, header.height
    samples = header.samples or 1
    bits = header.bits or 1
    compression = int(f[259][0]) if 259 in f else 1
    planar = int(f[284][0]) if 284 in f else 1
    planes = samples if planar == 2 else 1
    chunky = 1 if planar == 2 else samples
    if 324 in f or 322 in f:  # tiled
        if 322 not in f or 323 not in f or 324 not in f:
            raise FormatError("is a tiled TIFF without its tile size or offsets (damaged)")
        tw, th = int(f[322][0]), int(f[323][0])
        if tw < 1 or th < 1:
            raise FormatError("declares empty TIFF tiles (damaged)")
        per_plane = -(-width // tw) * -(-height // th)
        expected = np.full(per_plane * planes, -(-tw * chunky * bits // 8) * th, np.int64)
        offsets, counts, what = f[324], f.get(325), "tile"
    else:
        if 273 not in f:
            raise FormatError("has no TIFF strip offsets (damaged)")
        rps = int(f[278][0]) if 278 in f else height
        rps = min(max(rps, 1), height)
        per_plane = -(-height // rps)
        rows = np.full(per_plane, rps, np.int64)
        rows[-1] = height - rps * (per_plane - 1)
        expected = np.tile(rows * -(-width * chunky * bits // 8), planes)
        offsets, counts, what = f[273], f.get(279), "strip"
    if offsets.size < expected.size:
        raise FormatError(f"lists {offsets.size} TIFF {what}s where its size needs "
                          f"{expected.size} (damaged)")
    offsets = offsets[:expected.size].astype(np.int64)
    if counts is None:
        if compression != 1:
            raise FormatError(f"has no TIFF {what} byte counts (damaged)")
        counts = expected
    elif counts.size < expected.size:
        raise FormatError(f"lists {counts.size} TIFF {what} byte counts for {expected.size} "
                          f"{what}s (damaged)")
    counts = counts[:expected.size].astype(np.int64)
    ends = offsets + counts
    if ends.max(initial=0) > src.size:
        k = int(np.argmax(ends > src.size))
        raise FormatError(f"has TIFF {what} {k} (bytes {int(offsets[k]):,} to {int(ends[k]):,}) "
                          f"past the end of the file, {src.size:,} bytes (truncated)")
    if compression == 1 and np.any(counts < expected):
        k = int(np.argmax(counts < expected))
        raise FormatError(f"has uncompressed TIFF {what} {k} of {int(counts[k]):,} bytes where "
                          f"its size needs {int(expected[k]):,} (truncated or damaged)")
    if compression in _TIFF_CHECKED:
        _tiff_data(data, compression, what, offsets, counts, expected)


# TIFF compressions whose data is walked (OpenCV decodes damaged data of these into a picture,
# logging only the codec's complaint): LZW, PackBits, Deflate (Adobe and the old code)
_TIFF_CHECKED = {5: "LZW", 32773: "PackBits", 8: "Deflate", 32946: "Deflate"}


def _tiff_data(data, compression, what, offsets, counts, expected):
    name = _TIFF_CHECKED[compression]
    if compression in (8, 32946):
        for k, (off, cnt, want) in enumerate(zip(offsets.tolist(), counts.tolist(),
                                                 expected.tolist())):
            try:
                got = len(zlib.decompress(memoryview(data)[off:off + cnt]))
                status = 0 if got >= want else 2
            except zlib.error:
                status, got = 1, 0
            if status:
                break
    else:
        status, k, got = _codec.check_strips(np.frombuffer(data, np.uint8), offsets, counts,
                                             expected.astype(np.int64), compression == 5)
    if not status:
        return
    off, cnt, want = int(offsets[k]), int(counts[k]), int(expected[k])
    if status in (1, 3):
        raise FormatError(f"has damaged {name} data in TIFF {what} {k} (bytes {off:,} to "
                          f"{off + cnt:,})")
    raise FormatError(f"has TIFF {what} {k} whose {name} data gives {int(got):,} of its "
                      f"{want:,} bytes (truncated or damaged)")


def _exr_channels(raw):
    """[(bytes per sample, x sampling, y sampling)] of an OpenEXR ``chlist`` attribute."""
    out, i = [], 0
    while i < len(raw) and raw[i] != 0:
        end = raw.find(b"\x00", i)
        if end < 0 or end + 17 > len(raw):
            raise FormatError("has a damaged OpenEXR channel list")
        ptype, _, xs, ys = struct.unpack("<iB3xii", raw[end + 1:end + 17])
        if ptype not in (0, 1, 2) or xs < 1 or ys < 1:
            raise FormatError("has a damaged OpenEXR channel list")
        out.append((2 if ptype == 1 else 4, xs, ys))
        i = end + 17
    return out


def _exr_structure(data, header):
    info = header.info
    lines = _EXR_LINES.get(info["compression"])
    if not info["scanline"] or lines is None:
        return  # tiled, deep or multi-part files: the header was checked, the rest is OpenEXR's
    src = Source(data)
    chunks = -(-header.height // lines)
    table = np.frombuffer(src.read(info["table"], 8 * chunks, "the OpenEXR offset table"),
                          np.dtype("<u8"))
    first = info["table"] + 8 * chunks
    for k, offset in enumerate(table.tolist()):
        if offset < first or offset + 8 > src.size:
            raise FormatError(f"has OpenEXR chunk {k} at byte {offset:,}, outside the file "
                              f"of {src.size:,} bytes (truncated or damaged)")
        y, size = struct.unpack("<ii", src.read(offset, 8))
        if size < 0 or offset + 8 + size > src.size:
            raise FormatError(f"has OpenEXR chunk {k} (rows from {y}) running past the end of "
                              f"the file, {src.size:,} bytes (truncated)")
        if info["compression"] in (2, 3) and info["channels"]:
            # ZIP chunks are zlib streams (with a checksum); a chunk that would not shrink is
            # stored as it is: OpenEXR decodes damaged ZIP data without a word
            rows = min(lines, header.height - k * lines)
            raw = sum(-(-header.width // xs) * -(-rows // ys) * nbytes
                      for nbytes, xs, ys in info["channels"])
            if size < raw:
                try:
                    got = len(zlib.decompress(memoryview(data)[offset + 8:offset + 8 + size]))
                except zlib.error:
                    got = -1
                if got != raw:
                    raise FormatError(f"has damaged ZIP data in OpenEXR chunk {k} (rows from {y})")
