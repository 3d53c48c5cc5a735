"""Reading and writing stored values (PNG, JPEG, TIFF, OpenEXR, ``.npy``) by content,
atomically; OpenEXR through the official bindings.
"""

from __future__ import annotations

import os
from pathlib import Path  # noqa: E402
import cv2  # noqa: E402
import numpy as np  # noqa: E402
from .._shared.atomic import atomic_path  # noqa: E402
from ..errors import ImageFileError
# (imports of the other parts of the former module)
from .._shared.limits import _check_pixels, max_pixels_limit

from .colour import CODE_TOP, ImageEncoding, LINEAR_FLOAT, _check_colorspace, _decode_lut

from .headers import _FileBytes, _KIND_NAMES, _check_file_size, _check_header, _check_whole, _parse_header, _sniffed, _suffix

from .png import png_params


__all__ = ['read_image', 'write_image']


# OpenCV reads this when it is first imported; set it so that an OpenCV build
# with OpenEXR support would read .exr as well (the PyPI wheels have none).
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")


def _decode(path: Path, data, header):
    """Decode a whole, checked PNG/JPEG/TIFF file's bytes with OpenCV (as stored, BGR order).

    Damage is found from the file's structure (:func:`_check_whole`, before this) and from the
    decoder's own answer (None or an exception); nothing is read from file descriptor 2,
    which any thread may write to.
    """
    kind = _KIND_NAMES[header.kind]
    buf = np.frombuffer(data, np.uint8)
    try:
        arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        raise ImageFileError(f"{path}: cannot decode as {kind} "
                             f"({' '.join(str(exc).split())[:200]}); export it again") from None
    finally:
        del buf
    if arr is None:
        raise ImageFileError(f"{path}: cannot decode as {kind}: the decoder refused it (damaged, "
                             "truncated or an unsupported variant of the format); export it again")
    return arr


def _exr_module(path):
    try:
        import OpenEXR  # noqa: PLC0415
    except ImportError:
        raise ImageFileError(
            f"{path}: reading or writing OpenEXR needs the 'OpenEXR' Python package (the "
            "opencv-python-headless wheels are built without OpenEXR); install it with "
            "'pip install OpenEXR', or use .npy for float buffers") from None
    return OpenEXR


def _read_exr(path: Path, header):
    OpenEXR = _exr_module(path)
    try:
        with OpenEXR.File(str(path)) as f:  # the pixel arrays live only while the file is open
            channels = {k: np.array(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as exc:  # the bindings raise plain RuntimeError/OSError
        raise ImageFileError(f"{path}: cannot read as OpenEXR ({exc})") from None
    for key in ("RGBA", "RGB", "Y"):
        if key in channels:
            return channels[key]
    if len(channels) == 1:
        return next(iter(channels.values()))
    raise ImageFileError(f"{path}: OpenEXR file has channels {sorted(channels)}; expected RGB, "
                         "RGBA or a single channel")


def read_raw(path, max_pixels):
    """Read a file as stored: (array as stored, dtype name, suffix). Colour order RGB.

    The format is taken from the file's content (its first bytes), not its name; the size
    and channel count in its header are checked against the pixel limit before anything is
    decoded, and the file's structure (:mod:`rgbnwarp.io._formats`) before the decoder sees it.
    A layer of an OpenRaster file (:class:`rgbnwarp.io.openraster.OraLayer`) is read from its
    archive the same way.
    """
    if hasattr(path, "read_stored"):  # a layer of an .ora file: its codes, as a PNG's
        return path.read_stored(max_pixels)
    path = Path(path)
    if os.path.isdir(path):
        raise ImageFileError(f"{path}: is a folder; give the image file inside it")
    suffix = _suffix(path)
    limit = max_pixels_limit(max_pixels)
    with _sniffed(path, suffix) as (fh, size, content):
        if content == ".exr":
            _exr_module(path)  # the missing package is the first thing to say
        if content != ".npy":
            header = _parse_header(path, fh, size, content)
            _check_header(path, header, limit)
            _check_file_size(path, size, header)
            with _FileBytes(fh, path, size) as data:
                _check_whole(path, data, header)
                arr = None if content == ".exr" else _decode(path, data, header)
    if content == ".npy":
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except Exception as exc:
            raise ImageFileError(f"{path}: cannot read as a NumPy .npy array ({exc})") from None
        if arr.ndim not in (2, 3) or (arr.ndim == 3 and not 1 <= arr.shape[2] <= 4):
            raise ImageFileError(f"{path}: .npy array has shape {arr.shape}; expected (H, W) or "
                                 "(H, W, C) with C = 1, 3 or 4")
        _check_pixels(path, arr.shape[0], arr.shape[1], limit)
        if arr.dtype == np.bool_:
            return np.array(arr), "bool", suffix
        if arr.dtype.kind != "f":
            raise ImageFileError(f"{path}: .npy array has dtype {arr.dtype}; store linear values as "
                                 "float32 or float64 (or bool for a mask)")
        return np.array(arr, dtype=np.float32), "float32", suffix
    if content == ".exr":
        return _read_exr(path, header), "float32", suffix
    _check_pixels(path, arr.shape[0], arr.shape[1], limit)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        from ._codec import swap_red_blue_inplace

        # cv2's own new array: swapped in place, not copied
        arr = swap_red_blue_inplace(np.ascontiguousarray(arr))
    if arr.dtype == np.uint8:
        kind = "uint8"
    elif arr.dtype == np.uint16:
        kind = "uint16"
    elif arr.dtype.kind == "f":
        kind, arr = "float32", arr.astype(np.float32)
    else:
        raise ImageFileError(f"{path}: pixel type {arr.dtype} is not supported; use 8- or 16-bit "
                             "integer or 32-bit float")
    return arr, kind, suffix


def read_image(path, *, colorspace=None, max_pixels=None):
    """Read a colour image as linear float32.

    Parameters
    ----------
    path : str or Path
        ``.png``, ``.jpg``, ``.tif``, ``.exr`` or ``.npy``.
    colorspace : {"srgb", "linear", None}
        How 8/16-bit values are encoded; None means sRGB for integer files.
        Float files are always linear.
    max_pixels : int, optional
        Pixel limit (see the module docstring).

    Returns
    -------
    image : (H, W, C) float32 array
        Linear values, C = 1, 3 or 4 as stored, RGB(A) order; an alpha channel
        is scaled to [0, 1] but not sRGB-decoded.
    encoding : ImageEncoding
        How the file was stored (for writing outputs the same way).
    """
    image, encoding, _ = read_colour(path, colorspace, max_pixels)
    return image, encoding


def read_colour(path, colorspace, max_pixels):
    """(linear image, encoding, saturated (H, W) bool) of a colour file."""
    _check_colorspace(colorspace)
    raw, kind, suffix = read_raw(path, max_pixels)
    if kind == "bool":
        raise ImageFileError(f"{path}: is a bool array, which holds a mask, not colour; store "
                             "linear colour as float32 (or give it as the mask)")
    if raw.ndim == 2:
        raw = raw[:, :, None]
    channels = raw.shape[2]
    if kind in CODE_TOP:
        from ._codec import decode_colour

        space = colorspace or "srgb"
        # one compiled pass: the table's values, the alpha scaled, the saturation mask
        image, saturated = decode_colour(raw, _decode_lut(kind, space), int(CODE_TOP[kind]))
    else:
        colour = raw[:, :, :3] if channels == 4 else raw
        saturated = (colour >= 1.0).any(axis=2)
        space = "linear"
        image = np.ascontiguousarray(raw, dtype=np.float32)
    return image, ImageEncoding(kind, space, channels, suffix), saturated


def _encode(array, encoding: ImageEncoding):
    """Linear float array -> stored values of ``encoding`` (clipped and rounded for integers)."""
    arr = np.asarray(array, dtype=np.float32)
    if encoding.dtype not in CODE_TOP:
        return arr
    from ._codec import encode_codes

    top = CODE_TOP[encoding.dtype]
    srgb = encoding.colorspace == "srgb"
    if srgb and arr.ndim == 3 and arr.shape[2] == 4:  # alpha is stored linear
        return np.concatenate([encode_codes(arr[:, :, :3], encoding.dtype, top, True),
                               encode_codes(arr[:, :, 3:], encoding.dtype, top, False)], axis=2)
    return encode_codes(arr, encoding.dtype, top, srgb)


def _swap_red_blue(arr):
    """RGB(A) <-> BGR(A) order of an (H, W, 3 or 4) array, as a new C-contiguous array (OpenCV's
    channel swap: several times faster than NumPy's strided copy on big pictures)."""
    if arr.shape[2] not in (3, 4):
        return np.ascontiguousarray(arr)
    if arr.dtype in (np.uint8, np.uint16, np.float32):
        code = cv2.COLOR_RGB2BGR if arr.shape[2] == 3 else cv2.COLOR_RGBA2BGRA
        return cv2.cvtColor(np.ascontiguousarray(arr), code)
    return np.ascontiguousarray(arr[:, :, ::-1] if arr.shape[2] == 3 else arr[:, :, [2, 1, 0, 3]])


def write_stored(path: Path, stored, *, png_compression=None) -> None:
    """Write stored values (RGB order) to ``path`` atomically, by suffix.

    ``png_compression``: zlib level of PNG files, 0-9; None (default) is OpenCV's
    speed setting (level 1), several times faster than 9 for files a few percent larger.
    """
    suffix = _suffix(path)
    params = png_params(png_compression) if suffix == ".png" else []
    stored = np.asarray(stored)
    if suffix == ".npy":
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, stored)
        return
    if suffix == ".exr":
        OpenEXR = _exr_module(path)
        arr = np.ascontiguousarray(stored, dtype=np.float32)
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        key = "Y" if arr.ndim == 2 else {3: "RGB", 4: "RGBA"}.get(arr.shape[2])
        if key is None:
            raise ImageFileError(f"{path}: cannot write {arr.shape[2]} channels to OpenEXR")
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        with atomic_path(path) as tmp:
            with OpenEXR.File(header, {key: arr}) as f:
                f.write(str(tmp))
        return
    if suffix in (".jpg", ".jpeg") and stored.dtype != np.uint8:
        raise ImageFileError(f"{path}: JPEG holds 8-bit values only; write .png or .tif for "
                             f"{stored.dtype} data")
    if suffix == ".png" and stored.dtype not in (np.uint8, np.uint16):
        raise ImageFileError(f"{path}: PNG holds 8- or 16-bit values; write .npy, .exr or .tif "
                             "for float data")
    if stored.ndim == 3:
        if stored.shape[2] == 1:
            stored = stored[:, :, 0]
        else:
            stored = _swap_red_blue(stored)
    stored = np.ascontiguousarray(stored)
    # encoded in memory, then written by Python: a full disk is an OSError with its reason
    # (atomic_path reports it), not a "libpng error: Write Error" printed by the encoder
    ext = ".jpg" if suffix in (".jpg", ".jpeg") else ".tif" if suffix in (".tif", ".tiff") else suffix
    try:
        ok, encoded = cv2.imencode(ext, stored, params)
    except cv2.error as exc:
        raise ImageFileError(f"{path}: cannot write ({' '.join(str(exc).split())})") from None
    if not ok:
        raise ImageFileError(f"{path}: cannot encode {stored.dtype} values of shape "
                             f"{stored.shape} as {suffix[1:].upper()}")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(memoryview(encoded))


def write_image(path, array, encoding=None, *, png_compression=None) -> None:
    """Write a linear float image in the given encoding, atomically.

    Parameters
    ----------
    path : str or Path
        Output file; its suffix chooses the format.
    array : (H, W) or (H, W, C) float array
        Linear values; integer encodings clip to [0, 1], sRGB-encode when
        ``encoding.colorspace == "srgb"``, and round.
    encoding : ImageEncoding, optional
        Bit depth and colour space; defaults to 8-bit sRGB for ``.png``/``.jpg``/
        ``.tif``, float32 linear for ``.npy``/``.exr``. A float encoding
        written to PNG or JPEG becomes 16-bit (PNG) or 8-bit (JPEG) sRGB.
    png_compression : int, optional
        PNG zlib level 0-9 (see :func:`write_stored`; default: fast).
    """
    path = Path(path)
    write_stored(path, image_codes(path, array, encoding), png_compression=png_compression)


def _file_encoding(path, encoding):
    """The encoding :func:`write_image` writes ``path`` in, given the one asked for."""
    suffix = _suffix(Path(path))
    if suffix in (".npy", ".exr"):
        return LINEAR_FLOAT
    if encoding is None:
        return ImageEncoding("uint8", "srgb", 3, suffix)
    if encoding.is_float and suffix in (".png", ".jpg", ".jpeg"):
        return ImageEncoding("uint16" if suffix == ".png" else "uint8", "srgb",
                             encoding.channels, suffix)
    if suffix in (".jpg", ".jpeg") and encoding.dtype != "uint8":
        return ImageEncoding("uint8", encoding.colorspace, encoding.channels, suffix)
    return encoding


def image_codes(path, array, encoding=None):
    """The stored values :func:`write_image` writes for ``array`` into ``path`` (integer
    codes, or float32 for float files), pixel by pixel: the codes of a crop are the crop of
    the codes, so a picture can be written as codes of its parts
    (:func:`rgbnwarp.io.result.save_result` of a windowed result)."""
    return _encode(array, _file_encoding(path, encoding))


def _as_3d(arr):
    return arr[:, :, None] if arr.ndim == 2 else arr
