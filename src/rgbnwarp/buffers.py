"""RGBN buffers: the albedo, normal and shaded images, their files and colour spaces.

An RGBN image is three aligned buffers of one picture (paper section 3): the
diffuse albedo ρ, the per-pixel unit normal n, and the shaded photo I, plus an
optional mask of the pixels where ρ and n are known (the paper's local case,
where they are given only around the part being deformed).

Conventions
-----------
- Arrays are indexed ``[row, col, channel]``; colour channels are RGB (files
  read through OpenCV are converted from its BGR order).
- Colour is linear float32 inside. 8- and 16-bit PNG/JPEG/TIFF files are
  sRGB-encoded unless ``colorspace="linear"`` (photometric-stereo captures such
  as DiLiGenT are linear); ``.npy`` and ``.exr`` files are linear floats.
  The exact IEC 61966-2-1 transfer functions are used both ways.
- Normals are unit vectors in the OpenGL frame: x right, y **up**, z toward the
  viewer. A PNG/TIFF normal map stores ``(n + 1) / 2``; ``normals_y="down"``
  reads (and writes) DirectX maps, whose y axis points down. An all-zero stored
  pixel (black in a PNG, a zero vector in a float file) means "unknown".
- A pixel is *saturated* when its stored value is the top code (255, 65535, or
  ``>= 1.0`` for float files) in any colour channel.

Supported files: ``.png`` (8/16-bit), ``.jpg``/``.jpeg`` (8-bit), ``.tif``/``.tiff``
(8/16-bit, 32-bit float; classic TIFF and BigTIFF), ``.exr`` (half/float, through the
``OpenEXR`` Python package: the ``opencv-python-headless`` wheels are built without
OpenEXR), and ``.npy`` (float arrays; masks may be bool).

Images larger than a pixel limit are refused before they are decoded
(decompression bombs): the limit is ``max_pixels`` or, when that is not given,
the environment variable ``RGBNWARP_MAX_PIXELS``, else :data:`DEFAULT_MAX_PIXELS`.
A truncated or damaged file is refused from its structure before it is decoded
(:mod:`rgbnwarp._formats`; docs/files.md), never from what a decoder prints.
"""

from __future__ import annotations

import os

# OpenCV reads this when it is first imported; set it so that an OpenCV build
# with OpenEXR support would read .exr as well (the PyPI wheels have none).
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")

import struct  # noqa: E402
import warnings  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from ._atomic import atomic_path  # noqa: E402
from .errors import ImageFileError, InputError, RGBNWarpWarning  # noqa: E402

__all__ = [
    "DEFAULT_MAX_PIXELS",
    "MAX_PIXELS_ENV",
    "ImageEncoding",
    "RGBNImage",
    "read_image",
    "write_image",
    "read_normals",
    "write_normals",
    "read_mask",
    "write_mask",
    "load_rgbn",
    "save_rgbn",
    "srgb_to_linear",
    "linear_to_srgb8",
    "linear_to_srgb",
    "max_pixels_limit",
]

DEFAULT_MAX_PIXELS = 50_000_000
"""Default largest image, in pixels, that the readers accept (50 megapixels)."""

MAX_PIXELS_ENV = "RGBNWARP_MAX_PIXELS"
"""Environment variable that overrides :data:`DEFAULT_MAX_PIXELS`."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy")
CODE_TOP = {"uint8": 255.0, "uint16": 65535.0}


# -- encodings and transfer functions -------------------------------------------


@dataclass(frozen=True)
class ImageEncoding:
    """How an image was (or is to be) stored.

    Attributes
    ----------
    dtype : str
        ``"uint8"``, ``"uint16"`` or ``"float32"`` (float files, half included).
    colorspace : str
        ``"srgb"`` or ``"linear"``; float encodings are always linear.
    channels : int
        Stored channel count (1, 3 or 4).
    suffix : str
        File type it came from (``".png"``, ...), ``""`` for arrays.
    """

    dtype: str = "float32"
    colorspace: str = "linear"
    channels: int = 3
    suffix: str = ""

    @property
    def top_code(self) -> float:
        """Largest stored value (255, 65535, or 1.0 for floats)."""
        return CODE_TOP.get(self.dtype, 1.0)

    @property
    def is_float(self) -> bool:
        return self.dtype == "float32"

    def to_dict(self) -> dict:
        return {"dtype": self.dtype, "colorspace": self.colorspace,
                "channels": self.channels, "suffix": self.suffix}


LINEAR_FLOAT = ImageEncoding()


def srgb_to_linear(values):
    """Decode sRGB values in [0, 1] to linear light (IEC 61966-2-1).

    Parameters
    ----------
    values : array of float
        Encoded values; values outside [0, 1] are decoded by the same formula
        (odd extension below 0).

    Returns
    -------
    array of float32
    """
    v = np.asarray(values, dtype=np.float64)
    a = np.abs(v)
    out = np.where(a <= 0.04045, a / 12.92, ((a + 0.055) / 1.055) ** 2.4)
    return (np.sign(v) * out).astype(np.float32)


def linear_to_srgb(values):
    """Encode linear values to sRGB (IEC 61966-2-1), the inverse of :func:`srgb_to_linear`.

    Parameters
    ----------
    values : array of float

    Returns
    -------
    array of float32
    """
    v = np.asarray(values, dtype=np.float64)
    a = np.abs(v)
    out = np.where(a <= 0.0031308, 12.92 * a, 1.055 * a ** (1.0 / 2.4) - 0.055)
    return (np.sign(v) * out).astype(np.float32)


def linear_to_srgb8(values):
    """8-bit sRGB codes of linear values, clipped to [0, 1] (for pictures shown to people).

    Parameters
    ----------
    values : array of float
        Linear values, any shape (e.g. (H, W, 3) RGB).

    Returns
    -------
    uint8 array of the same shape
    """
    from ._codec import encode_codes

    return encode_codes(values, np.uint8, 255.0, True)


_LUTS: dict = {}


def _decode_lut(dtype: str, colorspace: str):
    """Table stored code -> linear float32 value (fast decode of 8/16-bit images)."""
    key = (dtype, colorspace)
    if key not in _LUTS:
        top = CODE_TOP[dtype]
        codes = np.arange(int(top) + 1, dtype=np.float64) / top
        _LUTS[key] = srgb_to_linear(codes) if colorspace == "srgb" else codes.astype(np.float32)
    return _LUTS[key]


def _check_colorspace(colorspace, name="colorspace"):
    if colorspace not in (None, "srgb", "linear"):
        raise InputError(f"{name} must be 'srgb' or 'linear' (or None to decide by file type), "
                         f"got {colorspace!r}")


def _check_normals_y(normals_y):
    if normals_y not in ("up", "down"):
        raise InputError(f"normals_y must be 'up' (OpenGL maps) or 'down' (DirectX maps), "
                         f"got {normals_y!r}")


# -- pixel limit ------------------------------------------------------------------


def max_pixels_limit(max_pixels=None) -> int:
    """The pixel limit in force: ``max_pixels``, else ``$RGBNWARP_MAX_PIXELS``, else the default."""
    if max_pixels is not None:
        try:
            value = int(max_pixels)
        except (TypeError, ValueError):
            raise InputError(f"max_pixels must be a positive integer, got {max_pixels!r}") from None
        if value <= 0:
            raise InputError(f"max_pixels must be a positive integer, got {max_pixels!r}")
        return value
    env = os.environ.get(MAX_PIXELS_ENV)
    if env:
        try:
            value = int(env)
            if value <= 0:
                raise ValueError
        except ValueError:
            raise InputError(f"environment variable {MAX_PIXELS_ENV}={env!r} must be a positive "
                             "integer (a pixel count)") from None
        return value
    return DEFAULT_MAX_PIXELS


def _check_pixels(path, height, width, limit):
    if int(height) * int(width) > limit:
        raise ImageFileError(
            f"{path}: image is {width}x{height} = {int(width) * int(height):,} pixels, over the "
            f"limit of {limit:,} pixels (a guard against decompression bombs); raise it with "
            f"max_pixels=... or the environment variable {MAX_PIXELS_ENV}")


def _open_regular(path: Path):
    """``(open binary file, size)`` of the regular file at ``path``.

    Folders, missing files, broken links, devices, FIFOs and sockets are refused before
    anything is read: the file is opened without blocking (a FIFO with no writer would
    block an ordinary open; /dev/zero never ends) and its type checked on the open file.
    """
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise ImageFileError(f"{path}: is a symbolic link to a missing file; check the "
                                 "path") from None
        raise ImageFileError(f"{path}: no such file; check the path") from None
    except PermissionError:
        raise ImageFileError(f"{path}: permission denied (a folder on the path cannot be "
                             "searched); check the path and its permissions") from None
    except (OSError, ValueError) as exc:
        raise ImageFileError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})"
                             ) from None
    if stat.S_ISDIR(st.st_mode):
        raise ImageFileError(f"{path}: is a folder; give the image file inside it")
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except PermissionError:
        raise ImageFileError(f"{path}: permission denied; make the file readable "
                             f"(chmod u+r {path}) or copy it somewhere readable") from None
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):  # replaced between the two looks
        os.close(fd)
        raise _not_regular(path)
    return os.fdopen(fd, "rb"), st.st_size


def _not_regular(path):
    return ImageFileError(f"{path}: is not a regular file (a device, FIFO or socket"
                          f"{', through a symbolic link' if os.path.islink(path) else ''}); give "
                          "an image file")


def _read_exactly(fh, path, n):
    try:
        return fh.read(n)
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None


_KIND_NAMES = {".png": "PNG", ".jpg": "JPEG", ".tif": "TIFF", ".exr": "OpenEXR", ".npy": ".npy"}


def _content(path: Path, suffix: str, head: bytes, size: int) -> str:
    """The file type from the content's first bytes, refusing names that contradict it."""
    from ._formats import sniff

    content = sniff(head)
    if size == 0:
        raise ImageFileError(f"{path}: is empty (0 bytes); export it again")
    if content is None:
        raise ImageFileError(f"{path}: cannot decode as {suffix[1:].upper()}: its content is not "
                             "PNG, JPEG, TIFF, OpenEXR or .npy, whatever its name (damaged or not "
                             "an image file); convert it to one of those")
    if content != suffix and {content, suffix} != {".jpg", ".jpeg"} \
            and {content, suffix} != {".tif", ".tiff"}:
        if ".npy" in (content, suffix) or ".exr" in (content, suffix):
            raise ImageFileError(f"{path}: named {suffix} but holds {content[1:].upper()} data; "
                                 "rename it to match its content")
    return content


def _parse_header(path, src, content):
    """:func:`rgbnwarp._formats.read_header` with the path and the fix in its errors."""
    from ._formats import FormatError, read_header

    try:
        return read_header(src, content)
    except FormatError as exc:
        raise ImageFileError(f"{path}: cannot read the image size from its "
                             f"{_KIND_NAMES[content]} header: the file {exc}; export it "
                             "again") from None


def _npy_header(path, fh):
    from ._formats import Header

    try:
        fmt = np.lib.format
        version = fmt.read_magic(fh)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _, dtype = read(fh)
    except Exception as exc:  # noqa: BLE001 - NumPy raises several kinds for a bad header
        raise ImageFileError(f"{path}: cannot read as a NumPy .npy array "
                             f"({' '.join(str(exc).split())[:160]})") from None
    if len(shape) < 2:
        return Header(".npy", 0, 0, None, None, {"shape": shape, "dtype": dtype})
    return Header(".npy", shape[0], shape[1], shape[2] if len(shape) == 3 else 1, None,
                  {"shape": shape, "dtype": dtype})


def image_header(path):
    """What an image file's header declares, read without decoding (never blocks).

    Parameters
    ----------
    path : str or Path
        A ``.png``, ``.jpg``, ``.tif``, ``.exr`` or ``.npy`` file (the type is taken
        from the content), or a layer of an ``.ora`` file (:class:`rgbnwarp.openraster.OraLayer`).

    Returns
    -------
    rgbnwarp._formats.Header
        ``kind``, ``height``, ``width`` (and ``samples``, ``bits`` where the format
        says).

    Raises
    ------
    ImageFileError
        A missing, non-regular or unreadable file, an unknown type, a short or damaged
        header (the message names the file).
    """
    if hasattr(path, "read_stored"):  # a layer of an .ora file: the canvas its stack declares
        return path.header()
    from ._formats import Source

    path = Path(path)
    suffix = _suffix(path)
    fh, size = _open_regular(path)
    with fh:
        head = _read_exactly(fh, path, 1 << 16)
        content = _content(path, suffix, head, size)
        if content == ".npy":
            fh.seek(0)
            return _npy_header(path, fh)
        try:
            return _parse_header(path, Source(fh=fh, size=size), content)
        except OSError as exc:
            raise ImageFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def header_size(path: Path, suffix: str | None = None):
    """(height, width) from the file header without decoding, or None when it is unknown or
    unreadable (never raises, never blocks: the readers give the error). ``suffix`` is
    ignored (the content decides; kept for callers that pass it)."""
    try:
        header = image_header(path)
    except (InputError, OSError):
        return None
    return (header.height, header.width) if header.height else None  # 0: a 0-d or 1-d .npy


def _check_header(path, header, limit):
    """What one file's header alone refuses: the pixel limit, a TIFF's samples per pixel, a
    .npy array's shape (before anything is decoded, and before sizes are compared)."""
    if header.kind == ".npy":
        shape = header.info["shape"]
        if len(shape) not in (2, 3) or (len(shape) == 3 and not 1 <= shape[2] <= 4):
            raise ImageFileError(f"{path}: .npy array has shape {tuple(shape)}; expected (H, W) "
                                 "or (H, W, C) with C = 1, 3 or 4")
    _check_pixels(path, header.height, header.width, limit)
    if header.kind == ".tif" and not 1 <= (header.samples or 0) <= 4:
        raise ImageFileError(f"{path}: TIFF has {header.samples} samples per pixel; "
                             "expected 1 (grey), 3 (RGB) or 4 (RGBA)")


def check_headers(files, *, max_pixels=None):
    """Refuse, from their headers alone (nothing decoded), inputs that are damaged, over the
    pixel limit, or not all of one size.

    Parameters
    ----------
    files : dict
        ``{label: path or None}`` in the order to compare (the first file given is the
        reference), e.g. ``{"shaded 'a.png'": "a.png", "mask 'm.png'": "m.png"}``; arrays
        and None are skipped.
    max_pixels : int, optional

    Returns
    -------
    (H, W) of the reference, or None when no file was given.

    Raises
    ------
    ImageFileError, InputError
    """
    limit = max_pixels_limit(max_pixels)
    ref = None
    for label, path in files.items():
        if not isinstance(path, (str, os.PathLike)):
            continue
        header = image_header(path)
        _check_header(path, header, limit)
        if ref is None:
            ref = (label, header)
            continue
        h, w, rh, rw = header.height, header.width, ref[1].height, ref[1].width
        if (h, w) != (rh, rw):
            if label.startswith("mask"):
                raise InputError(f"{label} is {w}x{h} but {ref[0]} is {rw}x{rh}: all buffers "
                                 "must be the same size")
            raise InputError(f"{label} has shape {h}x{w} but {ref[0]} has {rh}x{rw} (rows x "
                             "columns, from the files' headers): all buffers must be the same "
                             "size")
    return None if ref is None else (ref[1].height, ref[1].width)


def _check_file_size(path, size, header):
    """Refuse a file far larger than any encoding of the picture its header declares
    (it would be read whole before decoding)."""
    samples = header.samples or 4
    bits = header.bits or 32
    raw = header.height * (header.width * samples * bits // 8 + 1)
    allowed = 2 * raw + (256 << 20)
    if size > allowed:
        raise ImageFileError(f"{path}: is {size / 2**20:,.0f} MB, far more than any "
                             f"{_KIND_NAMES[header.kind]} encoding of the "
                             f"{header.width}x{header.height} picture its header declares; the "
                             "file is damaged or holds other data: export it again")


class _FileBytes:
    """The whole of an open file as a buffer: read for small files, memory-mapped for large
    ones (no copy of a big photo's bytes). Use as a context manager."""

    MAP_FROM = 1 << 20

    def __init__(self, fh, path, size):
        self.map = None
        try:
            if size >= self.MAP_FROM:
                import mmap

                self.map = mmap.mmap(fh.fileno(), size, access=mmap.ACCESS_READ)
                self.data = self.map
            else:
                fh.seek(0)
                self.data = fh.read()
        except (OSError, ValueError) as exc:
            raise ImageFileError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})"
                                 ) from None
        if len(self.data) != size:
            raise ImageFileError(f"{path}: changed while it was read; read it again when it "
                                 "is complete")

    def __enter__(self):
        return self.data

    def __exit__(self, *exc):
        self.data = None
        if self.map is not None:
            try:
                self.map.close()
            except BufferError:  # a view is still referenced (an exception's frame): GC closes it
                pass


def _check_whole(path, data, header):
    """Refuse a truncated or damaged file from its structure (:mod:`rgbnwarp._formats`)."""
    from ._formats import FormatError, check_structure

    try:
        check_structure(data, header)
    except FormatError as exc:
        raise ImageFileError(f"{path}: cannot decode as {_KIND_NAMES[header.kind]}: the file "
                             f"{exc}; export it again") from None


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


# -- reading and writing files ---------------------------------------------------------


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ImageFileError(f"{path}: unsupported file type {path.suffix or '(none)'!r}; use one "
                             f"of {', '.join(IMAGE_SUFFIXES)}")
    return suffix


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
    decoded, and the file's structure (:mod:`rgbnwarp._formats`) before the decoder sees it.
    A layer of an OpenRaster file (:class:`rgbnwarp.openraster.OraLayer`) is read from its
    archive the same way.
    """
    if hasattr(path, "read_stored"):  # a layer of an .ora file: its codes, as a PNG's
        return path.read_stored(max_pixels)
    from ._formats import Source

    path = Path(path)
    if os.path.isdir(path):
        raise ImageFileError(f"{path}: is a folder; give the image file inside it")
    suffix = _suffix(path)
    limit = max_pixels_limit(max_pixels)
    fh, size = _open_regular(path)
    with fh:
        head = _read_exactly(fh, path, 1 << 16)
        content = _content(path, suffix, head, size)
        if content == ".exr":
            _exr_module(path)  # the missing package is the first thing to say
        if content != ".npy":
            try:
                header = _parse_header(path, Source(fh=fh, size=size), content)
            except OSError as exc:
                raise ImageFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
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


def png_params(png_compression):
    """cv2.imwrite parameters of a PNG compression level (None: OpenCV's speed setting)."""
    if png_compression is None:
        return []
    if isinstance(png_compression, bool) or not isinstance(png_compression, (int, np.integer)) \
            or not 0 <= png_compression <= 9:
        raise InputError(f"png_compression={png_compression!r}: must be an integer level from 0 (fastest, largest) to "
                         "9 (smallest, slowest)")
    return [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]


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
    import zlib

    fh.write(struct.pack(">I", len(data)) + kind + data)
    fh.write(struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)) & 0xFFFFFFFF))


def _png_stream(fh, h, w, bands, level, band_rows):
    """The PNG of :func:`write_png_bands` into an open binary file."""
    import zlib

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
    (:func:`rgbnwarp.pipeline.save_result` of a windowed result)."""
    return _encode(array, _file_encoding(path, encoding))


def _as_3d(arr):
    return arr[:, :, None] if arr.ndim == 2 else arr


def read_normals(path, *, normals_y="up", max_pixels=None):
    """Read a normal map as unit vectors in the OpenGL frame.

    Parameters
    ----------
    path : str or Path
        8/16-bit PNG/TIFF storing ``(n + 1) / 2``, or float ``.npy``/``.exr``/TIFF
        storing the vectors themselves.
    normals_y : {"up", "down"}
        ``"down"`` for DirectX maps: their y component is flipped on reading.

    Returns
    -------
    normals : (H, W, 3) float32 array
        Renormalised unit vectors, (0, 0, 0) where the map stores "unknown"
        (an all-zero pixel) or a non-finite value.
    known : (H, W) bool array
        Where the map holds a usable vector.
    encoding : ImageEncoding

    Conventions: x right, y up, z toward the viewer.
    """
    _check_normals_y(normals_y)
    raw, kind, suffix = read_raw(path, max_pixels)
    raw = _as_3d(raw)
    if kind == "bool":
        raise ImageFileError(f"{path}: is a bool array, which holds a mask; a normal map holds "
                             "float unit vectors (x, y, z), or (n + 1) / 2 in an 8/16-bit picture")
    if raw.shape[2] not in (3, 4):
        raise ImageFileError(f"{path}: a normal map needs 3 channels (x, y, z), got shape "
                             f"{raw.shape} ({kind})")
    raw = raw[:, :, :3]
    from ._codec import decode_normals

    # one compiled pass: codes -> vectors, flip, float64 norm, renormalise, the known mask
    n, known, n_far = decode_normals(raw, CODE_TOP.get(kind), normals_y == "down")
    n_known = int(np.count_nonzero(known)) if n_far else 0
    if n_far and n_far / n_known > 0.1:
        warnings.warn(f"{path}: {100 * n_far / n_known:.0f}% of the normals are far from unit "
                      "length before renormalising: is this really a normal map "
                      "((n + 1) / 2 for 8/16-bit files, unit vectors for float files)?",
                      RGBNWarpWarning, stacklevel=2)
    space = "linear"
    return n, known, ImageEncoding(kind, space, 3, suffix)


def write_normals(path, normals, *, normals_y="up", encoding=None, png_compression=None) -> None:
    """Write unit normals, atomically.

    Parameters
    ----------
    path : str or Path
        ``.png``/``.tif`` (``(n + 1) / 2``; zero vectors are written black, meaning
        unknown) or ``.npy``/``.exr`` (float32 vectors).
    normals : (H, W, 3) float array
    normals_y : {"up", "down"}
        ``"down"`` writes a DirectX map.
    encoding : ImageEncoding, optional
        Bit depth for PNG/TIFF (default 16-bit for PNG, 8-bit for JPEG).
    """
    _check_normals_y(normals_y)
    path = Path(path)
    suffix = _suffix(path)
    float_file = suffix in (".npy", ".exr") or (encoding is not None and encoding.is_float
                                                and suffix in (".tif", ".tiff"))
    n = np.asarray(normals)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"{path}: normals must have shape (H, W, 3), got {n.shape}")
    if float_file:
        n = np.array(n, dtype=np.float32)
        if normals_y == "down":
            n[:, :, 1] *= -1.0
        write_stored(path, n)
        return
    stored = normal_codes(path, n, normals_y=normals_y, encoding=encoding)
    write_stored(path, stored, png_compression=png_compression)


def normal_codes(path, normals, *, normals_y="up", encoding=None):
    """The integer codes :func:`write_normals` writes for ``normals`` into an 8/16-bit
    ``path`` (``(n + 1) / 2``, 0 for unknown), pixel by pixel like :func:`image_codes`."""
    suffix = _suffix(Path(path))
    dtype = "uint8" if suffix in (".jpg", ".jpeg") else "uint16"
    if encoding is not None and not encoding.is_float and suffix not in (".jpg", ".jpeg"):
        dtype = encoding.dtype
    from ._codec import encode_normal_codes

    # one compiled pass: rint((clip(n, -1, 1) + 1) / 2 * top), 0 for unknown (zero) vectors
    return encode_normal_codes(np.asarray(normals), np.dtype(dtype), CODE_TOP[dtype],
                               normals_y == "down")


def read_mask(path, *, max_pixels=None):
    """Read a mask: True where the value is above half the top code in any channel.

    Parameters
    ----------
    path : str or Path
        Any supported image (white = inside), or a bool/float ``.npy``. With an alpha
        channel the pixel must also be more than half opaque (a mask painted white on a
        transparent layer, whatever colour its transparent pixels store).

    Returns
    -------
    (H, W) bool array
    """
    raw, kind, _ = read_raw(path, max_pixels)
    raw = _as_3d(raw)
    if kind == "bool":
        return raw.any(axis=2)
    colour = raw[:, :, :3] if raw.shape[2] == 4 else raw
    if kind == "float32":  # NaN > 0.5 is False: a NaN mask would lose its pixels silently
        _refuse_non_finite(f"mask '{path}'", colour, None)
    # compared as stored (no float copy of the picture): the same as its float32 values > half
    half = 0.5 * CODE_TOP.get(kind, 1.0)
    inside = (colour > half).any(axis=2)
    if raw.shape[2] == 4:
        inside &= raw[:, :, 3] > half
    return inside


def write_mask(path, mask, *, png_compression=None) -> None:
    """Write a bool or [0, 1] float mask as an 8-bit picture (or ``.npy``), atomically."""
    path = Path(path)
    arr = np.asarray(mask)
    if _suffix(path) == ".npy":
        write_stored(path, arr.astype(np.float32) if arr.dtype != np.bool_ else arr)
        return
    write_stored(path, mask_codes(arr), png_compression=png_compression)


def mask_codes(mask):
    """The 8-bit codes :func:`write_mask` writes (pixel by pixel like :func:`image_codes`)."""
    arr = np.asarray(mask)
    if arr.dtype == np.bool_:
        return arr.view(np.uint8) * np.uint8(255)  # the same codes, without float copies
    return np.rint(np.clip(arr.astype(np.float32), 0, 1) * 255).astype(np.uint8)


# -- the RGBN image ---------------------------------------------------------------------


# Arrays load_rgbn made itself (by id while it builds the image): RGBNImage keeps them
# instead of copying (a caller's arrays are copied, since the image changes its own).
_OWNED: set = set()
# Normals load_rgbn decoded with read_normals (by id while it builds the image) and where they
# are known: already unit vectors (renormalised once, in the decoding pass), so RGBNImage only
# checks the mask against ``known`` instead of renormalising them a second time.
_UNIT: dict = {}


def _top_code(dtype):
    return int(CODE_TOP.get(np.dtype(dtype).name, np.iinfo(dtype).max))


def _float_values(name, value, *, normals=False):
    """``value`` as an array of floats, or an InputError naming ``name`` and the conversion.

    Integer arrays hold a file's codes, not the linear values (or unit vectors) inside, and
    are refused rather than guessed at: ``uint8`` 128 is 0.216 as sRGB, 0.502 as linear,
    and 0.004 as a normal's component."""
    arr = np.asarray(value)
    kind = arr.dtype.kind
    if kind == "f":
        return arr
    if kind in "iu":
        top = _top_code(arr.dtype)
        if normals:
            raise InputError(f"{name}: is a {arr.dtype} array of integer codes; give float unit vectors "
                             f"(x, y, z): codes of (n + 1) / 2 are arr / {top} * 2 - 1 (or read the file "
                             "with rgbnwarp.buffers.read_normals)")
        raise InputError(f"{name}: is a {arr.dtype} array of integer codes; rgbnwarp takes linear float "
                         f"values: convert sRGB codes with rgbnwarp.buffers.srgb_to_linear(arr / {top}) "
                         f"(linear codes: arr / {top}), or read the file with rgbnwarp.buffers.load_rgbn")
    if kind == "b":
        raise InputError(f"{name}: is a bool array, which holds a mask; give float "
                         + ("unit vectors (x, y, z)" if normals else "linear colour values"))
    raise InputError(f"{name}: expected an array of floats, got dtype {arr.dtype}")


def _mask_values(name, value, shape=None):
    """A mask given as an array, as (H, W) bool: the file readers' rule (bool as it is, floats
    above one half, integers not zero); NaN or infinite values are refused (NaN > 0.5 is
    False, so the pixel would leave the mask unsaid)."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        return arr
    kind = arr.dtype.kind
    if kind in "iu":
        return arr != 0
    if kind != "f":
        raise InputError(f"{name}: expected a bool (or float, or integer) array, got dtype {arr.dtype}")
    if arr.ndim == 2:
        _refuse_non_finite(name, arr[:, :, None], None)
    elif arr.ndim == 3:
        _refuse_non_finite(name, arr, None)
    return arr > 0.5


def _float_image(name, value, channels=3, *, normals=False):
    arr = _float_values(name, value, normals=normals)
    if id(value) in _OWNED and arr.dtype == np.float32:
        pass  # load_rgbn's own decoded buffer: no copy
    else:
        arr = arr.astype(np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise InputError(f"{name}: expected shape (H, W, {channels}), got {arr.shape}")
    if arr.shape[2] == 1 and channels == 3:
        arr = np.repeat(arr, 3, axis=2)
    if arr.shape[2] != channels:
        raise InputError(f"{name}: expected {channels} channels, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


@dataclass
class RGBNImage:
    """An RGBN image: albedo, normals and the shaded photo, aligned pixel for pixel.

    Parameters
    ----------
    albedo : (H, W, 3) float32 array or None
        Diffuse albedo ρ, linear; zero outside ``mask``. None for a plain
        picture (colour-only warping).
    normals : (H, W, 3) float32 array or None
        Unit normals, zero outside ``mask``. None together with ``albedo``.
    shaded : (H, W, 3) float32 array
        The photo I, linear, straight (not premultiplied). An (H, W, 4) array is RGBA: its
        fourth channel becomes ``alpha``.
    mask : (H, W) bool array, optional
        Where albedo and normals are known; all True when not given (``alpha > 0`` for a
        picture with an alpha channel).
    saturated : (H, W) bool array, optional
        Stored top code in any channel of ``shaded``; computed from
        ``shaded >= 1`` when not given.
    encoding : ImageEncoding, optional
        How ``shaded`` was stored (outputs are written the same way).
    sources : dict, optional
        Labels of the files the buffers came from, for messages.
    alpha : (H, W) float array, optional
        The picture's opacity in [0, 1] (a sprite's transparency), straight: colours are
        not multiplied by it. None for an opaque picture. A warp carries it with the
        colours and writes RGBA outputs (docs/rgba.md).

    Conventions: normals in the OpenGL frame (x right, y up, z toward the viewer).
    """

    albedo: np.ndarray | None
    normals: np.ndarray | None
    shaded: np.ndarray
    mask: np.ndarray | None = None
    saturated: np.ndarray | None = None
    encoding: ImageEncoding = field(default=LINEAR_FLOAT)
    sources: dict = field(default_factory=dict, repr=False)
    alpha: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        # The one check of buffers given as arrays (the library's way in), with the file
        # readers' rules: floats only (integer codes refused, naming the conversion), no NaN
        # or infinity in the photo (nor in the albedo where it is used), masks without NaN.
        # Buffers load_rgbn decoded itself were checked as they were read.
        given = self.shaded
        if np.ndim(given) == 3 and np.shape(given)[2] == 4:  # RGBA: the alpha is split off
            rgba = _float_values("shaded", given)
            if self.alpha is None:
                self.alpha = rgba[:, :, 3]
            given = rgba[:, :, :3]
        grey = np.ndim(given) == 2 or (np.ndim(given) == 3 and np.shape(given)[2] == 1)
        self.shaded = _float_image("shaded", given)
        h, w = self.shaded.shape[:2]
        if id(given) not in _OWNED:
            _refuse_non_finite("shaded", self.shaded, None)
        if self.alpha is not None:
            self.alpha = _alpha_values(self.sources.get("alpha", "alpha"), self.alpha, (h, w))
        if (self.albedo is None) != (self.normals is None):
            raise InputError("albedo and normals go together: give both (RGBN image) or neither "
                             "(plain picture, colour-only warping)")
        mask_given = self.mask is not None
        if self.mask is None:
            # a sprite's albedo and normals are known where it is there at all
            self.mask = np.ones((h, w), bool) if self.alpha is None else self.alpha > 0
        self.mask = _mask_values("mask", self.mask)
        if self.mask.shape != (h, w):
            raise InputError(f"mask has shape {self.mask.shape} but shaded is {h}x{w}")
        if self.saturated is None:
            self.saturated = (self.shaded >= 1.0).any(axis=2)
        self.saturated = _mask_values("saturated", self.saturated)
        if self.saturated.shape != (h, w):
            raise InputError(f"saturated has shape {self.saturated.shape} but shaded is {h}x{w}")
        if self.albedo is not None:
            given_albedo = self.albedo
            if np.ndim(given_albedo) == 3 and np.shape(given_albedo)[2] == 4:
                given_albedo = np.asarray(given_albedo)[:, :, :3]  # the picture's alpha is shaded's
            self.albedo = _float_image("albedo", given_albedo)
            self.normals = _float_image("normals", self.normals, normals=True)
            for name in ("albedo", "normals"):
                arr = getattr(self, name)
                if arr.shape[:2] != (h, w):
                    raise InputError(f"{name} has shape {arr.shape} but shaded has "
                                     f"{self.shaded.shape}: all buffers must be the same size")
            if id(given_albedo) not in _OWNED:
                _refuse_non_finite(self.sources.get("albedo", "albedo"), self.albedo, self.mask)
            if grey and np.ndim(given_albedo) == 3 and np.shape(given_albedo)[2] == 3 \
                    and not (np.array_equal(self.albedo[..., 0], self.albedo[..., 1])
                             and np.array_equal(self.albedo[..., 1], self.albedo[..., 2])):
                self.albedo = _grey_albedo(self.albedo, self.sources)
            _validate_normals(self.normals, self.mask, self.sources.get("normals", "normals"),
                              self.sources.get("mask", "(the mask= array)" if mask_given else None),
                              known=_UNIT.get(id(self.normals)))
            # zero outside the mask in place (boolean indexing made picture-sized index arrays)
            outside = ~self.mask[:, :, None]
            np.copyto(self.albedo, 0.0, where=outside)
            np.copyto(self.normals, 0.0, where=outside)

    @property
    def shape(self):
        """(H, W) in pixels."""
        return self.shaded.shape[:2]

    @property
    def has_alpha(self) -> bool:
        """Whether the picture has an alpha channel (False: opaque)."""
        return self.alpha is not None

    @property
    def has_normals(self) -> bool:
        """Whether albedo and normals are present (False: a plain picture)."""
        return self.normals is not None

    def _repr_png_(self):
        """Notebook display: shaded | albedo | normals (:func:`rgbnwarp.display.rgbn_picture`)."""
        from .display import rgbn_png
        return rgbn_png(self)


#: Rec. 709 luminance weights of linear RGB: the grey of a grey photo of a coloured object.
LUMINANCE = (0.2126, 0.7152, 0.0722)


def _alpha_values(name, value, shape):
    """An alpha channel as a (H, W) float32 array in [0, 1]; refused (naming ``name``) when it
    is not the picture's size, not finite, or outside [0, 1]."""
    arr = np.asarray(_float_values(name, value), dtype=np.float32)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.shape != tuple(shape):
        raise InputError(f"{name} has shape {arr.shape} but the picture is {shape[0]}x{shape[1]}: "
                         "give one opacity per pixel, (H, W)")
    if not np.isfinite(arr).all() or arr.min(initial=0.0) < 0.0 or arr.max(initial=0.0) > 1.0:
        raise InputError(f"{name}: opacity must be finite and in [0, 1] (0 transparent, 1 opaque); "
                         "clip or rescale it")
    return np.ascontiguousarray(arr)


def _grey_albedo(albedo, sources):
    """The albedo for a grey photo: its luminance in every channel, with a warning.

    A grey photo records the luminance of the object's colour times the shading; the
    shading model ``I = ρ (a + k n·l) + ...`` only compares like with like when ρ is the
    same grey, so the albedo's colour is dropped (a coloured ρ against a grey I made the
    light estimate see no shading at all)."""
    name = sources.get("albedo", "albedo")
    warnings.warn(f"{name}: has colour but the shaded photo is grey; its luminance is used, so that "
                  "the shading model compares grey with grey (the result is grey, like the photo)",
                  RGBNWarpWarning, stacklevel=3)
    lum = albedo @ np.asarray(LUMINANCE, np.float32)
    return np.ascontiguousarray(np.repeat(lum[:, :, None], 3, axis=2), dtype=np.float32)


def _validate_normals(normals, mask, name, mask_name=None, known=None):
    """Renormalise in place; raise on zero or non-finite normals inside the mask. ``known``: the
    normals are read_normals' unit vectors, known there (zero elsewhere): only checked."""
    from ._codec import renormalise

    if known is not None and known.shape == mask.shape:
        # decoded unit vectors: one validation per buffer (the decoding pass renormalised
        # them); a masked pixel the map does not know is the only way to fail
        if not np.any(mask > known):
            return
    elif normals.dtype == np.float32 and normals.flags.c_contiguous and normals.shape[2] == 3:
        # one compiled pass (the same values as below); the slow path only to name the error
        if not renormalise(normals, mask):
            return
    norm = np.sqrt(np.einsum("...i,...i->...", normals, normals, dtype=np.float64))
    # any finite non-zero vector is a direction, however short (a map scaled by 1e-20 too)
    bad = mask & ~(np.isfinite(norm) & (norm > 0))
    if bad.any():
        rows, cols = np.nonzero(bad)
        n_nan = int(np.count_nonzero(bad & ~np.isfinite(norm)))
        n_zero = int(bad.sum()) - n_nan
        parts = [f"{n_zero} pixels have zero normals"] if n_zero else []
        if n_nan:
            parts.append(f"{n_nan} {'have' if parts else 'pixels have'} NaN or infinite normals")
        where = f"inside the mask {mask_name}" if mask_name else "and no mask was given"
        hint = ("fix the mask so that it excludes them" if mask_name else
                "give a mask= of the pixels where albedo and normals are known")
        raise InputError(f"{name}: {' and '.join(parts)} {where} (first at x={cols[0]}, y={rows[0]}); "
                         f"{hint}")
    good = mask
    with np.errstate(invalid="ignore", divide="ignore"):
        normals[good] = (normals[good] / norm[good][:, None]).astype(np.float32)


def _load_colour(name, value, colorspace, max_pixels):
    """(linear image (H, W, C), encoding, label, saturated) from a path or an array."""
    if isinstance(value, (str, os.PathLike)):
        image, enc, sat = read_colour(value, colorspace, max_pixels)
        return image, enc, f"{name} '{value}'", sat
    return _as_3d(np.asarray(_float_values(name, value), dtype=np.float32)), LINEAR_FLOAT, name, None


def save_rgbn(rgbn, folder, *, encoding=None, prefix=""):
    """Write an RGBN image as the four files :func:`load_rgbn` reads back.

    Parameters
    ----------
    rgbn : RGBNImage
        With albedo and normals.
    folder : str or Path
        Created if needed.
    encoding : ImageEncoding, optional
        For the shaded picture and the albedo (default: ``rgbn.encoding``).
    prefix : str
        Prefix of the file names (``"input_"`` gives ``input_shaded.png`` ...).

    Returns
    -------
    dict
        ``{"shaded", "albedo", "normals", "mask"}`` -> Path of the PNG written
        (each atomically; normals as ``(n + 1) / 2``, the mask as 0/255).
    """
    folder = Path(folder)
    enc = rgbn.encoding if encoding is None else encoding
    paths = {name: folder / f"{prefix}{name}.png" for name in ("shaded", "albedo", "normals", "mask")}
    write_image(paths["shaded"], rgbn.shaded, enc)
    write_image(paths["albedo"], rgbn.albedo, enc)
    write_normals(paths["normals"], rgbn.normals)
    write_mask(paths["mask"], rgbn.mask)
    return paths


def load_rgbn(albedo, normals, shaded, mask=None, *, colorspace=None, normals_y="up",
              max_pixels=None) -> RGBNImage:
    """Load an RGBN image from files (or arrays).

    Parameters
    ----------
    albedo, normals : str, Path, array or None
        Albedo image and normal map (see :func:`read_normals`); both None for a
        plain picture. Arrays are taken as linear floats / unit vectors.
    shaded : str, Path or array
        The photo.
    mask : str, Path, (H, W) bool array or None
        Where albedo and normals are known (white in a picture).
    colorspace : {"srgb", "linear", None}
        Encoding of 8/16-bit colour files (albedo and shaded); None: sRGB.
    normals_y : {"up", "down"}
        ``"down"`` for DirectX normal maps.
    max_pixels : int, optional
        Pixel limit for every file (see the module docstring).

    Returns
    -------
    RGBNImage
        ``saturated`` marks the stored top code in any colour channel of the
        shaded file; ``encoding`` is the shaded file's.
    """
    _check_colorspace(colorspace)
    _check_normals_y(normals_y)
    if (albedo is None) != (normals is None):
        raise InputError("albedo and normals go together: give both (RGBN image) or neither "
                         "(plain picture, colour-only warping)")
    sources = {}
    unit = None
    # every file's header first: a damaged or mismatched input fails before any is decoded
    check_headers({f"{name} '{value}'": value for name, value in
                   (("shaded", shaded), ("albedo", albedo), ("normals", normals), ("mask", mask))},
                  max_pixels=max_pixels)
    shaded_img, enc, s_label, sat = _load_colour("shaded", shaded, colorspace, max_pixels)
    # the picture's transparency is the shaded file's alpha channel (docs/rgba.md); an
    # albedo's alpha says the same about the same sprite and is not needed beside it
    shaded_img, opacity = _split_alpha(shaded_img)
    if opacity is not None and hasattr(shaded, "read_stored") and bool(np.all(opacity == 1.0)):
        # an OpenRaster layer is RGBA by the format's rule: a fully opaque one is an opaque
        # picture (as the same codes in an RGB file), not a sprite
        opacity = None
    if opacity is not None:
        sources["alpha"] = f"{s_label} (its alpha channel)"
    h, w = shaded_img.shape[:2]
    buffers = {}
    if albedo is not None:
        a_img, a_enc, a_label, _ = _load_colour("albedo", albedo, colorspace, max_pixels)
        a_img, _ = _split_alpha(a_img)
        # a grey photo goes with an RGB albedo (documented; grey is repeated to RGB below)
        _same_size(a_label, a_img, s_label, shaded_img, channels=shaded_img.shape[2] != 1)
        if isinstance(normals, (str, os.PathLike)):
            n_img, known, _ = read_normals(normals, normals_y=normals_y, max_pixels=max_pixels)
            n_label = f"normals '{normals}'"
            unit = (n_img, known)
        else:
            n_img = _as_3d(np.array(_float_values("normals", normals, normals=True), dtype=np.float32))
            if normals_y == "down" and n_img.shape[-1] == 3:
                n_img[:, :, 1] *= -1.0
            n_label = "normals"
        if n_img.shape[2] != 3:
            raise InputError(f"{n_label} has shape {n_img.shape}: a normal map needs 3 channels")
        _same_size(n_label, n_img, s_label, shaded_img)
        buffers = {"albedo": a_img, "normals": n_img}
        sources["normals"] = n_label
    if mask is not None:
        if isinstance(mask, (str, os.PathLike)):
            m = read_mask(mask, max_pixels=max_pixels)
            m_label = f"mask '{mask}'"
        else:
            m = _mask_values("mask", mask)
            m_label = "mask"
        if m.shape != (h, w):
            raise InputError(f"{m_label} is {m.shape[1] if m.ndim > 1 else '?'}x{m.shape[0]} "
                             f"but {s_label} is {w}x{h}: all buffers must be the same size")
        sources["mask"] = m_label
        mask = m
    # decoded 8/16-bit files are finite by construction (the decoding table is)
    if enc.is_float:
        _refuse_non_finite(s_label, shaded_img, None)
    if buffers and a_enc.is_float:
        _refuse_non_finite(a_label, buffers["albedo"], mask)
    # a grey photo stays one channel here: RGBNImage repeats it, and gives a coloured albedo
    # its luminance (see _grey_albedo)
    if buffers and buffers["albedo"].shape[2] == 1:
        buffers["albedo"] = np.repeat(buffers["albedo"], 3, axis=2)
    if shaded_img.shape[2] not in (1, 3):
        raise InputError(f"{s_label} has {shaded_img.shape[2]} channels; expected RGB or grey")
    if buffers:
        sources["albedo"] = a_label
    # only what was decoded from files here is this function's own (arrays may be the caller's)
    own = [a for a, src in ((shaded_img, shaded), (buffers.get("albedo"), albedo),
                            (buffers.get("normals"), normals))
           if a is not None and isinstance(src, (str, os.PathLike))]
    _OWNED.update(id(a) for a in own)
    if unit is not None and buffers["normals"] is unit[0]:
        _UNIT[id(unit[0])] = unit[1]
    try:
        return RGBNImage(buffers.get("albedo"), buffers.get("normals"), shaded_img, mask=mask,
                         saturated=sat, encoding=enc, sources=sources, alpha=opacity)
    finally:
        _OWNED.difference_update(id(a) for a in own)
        if unit is not None:
            _UNIT.pop(id(unit[0]), None)


def _refuse_non_finite(label, image, mask):
    """NaN or infinity in a colour buffer (where it is used) would spread through the result."""
    finite = np.isfinite(image).all(axis=2)
    bad = ~finite if mask is None else (~finite & mask)
    if bad.any():
        rows, cols = np.nonzero(bad)
        where = "" if mask is None else " inside the mask"
        raise InputError(f"{label}: {int(bad.sum())} pixel(s){where} are NaN or infinite (first at "
                         f"x={cols[0]}, y={rows[0]}); every value must be a finite number: fix or "
                         "fill those pixels")


def _split_alpha(img):
    """(colour (H, W, C), alpha (H, W) or None) of a decoded picture: RGBA's fourth channel
    apart (a copy, so the colour stays a view of the decoded array)."""
    if img.shape[2] in (2, 4):  # grey + alpha, RGBA
        return img[:, :, :-1], np.ascontiguousarray(img[:, :, -1])
    return img, None


def _same_size(label_a, a, label_b, b, channels=False):
    if a.shape[:2] != b.shape[:2] or (channels and a.shape[2] != b.shape[2]):
        raise InputError(f"{label_a} has shape {a.shape[0]}x{a.shape[1]}x{a.shape[2]} but "
                         f"{label_b} has {b.shape[0]}x{b.shape[1]}x{b.shape[2]} (rows x columns x "
                         "channels): all buffers must be the same size, with the same channels")
