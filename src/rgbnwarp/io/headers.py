"""What a file is, from its first bytes: its kind by content, the size in its header, regular
files only, read whole or refused.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path  # noqa: E402
import numpy as np  # noqa: E402
from ..errors import ImageFileError, InputError
# (imports of the other parts of the former module)
from .._shared.limits import _check_pixels, max_pixels_limit
import stat


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy")


def _open_regular(path: Path):
    """``(open binary file, size)`` of the regular file at ``path``.

    Folders, missing files, broken links, devices, FIFOs and sockets are refused before
    anything is read: the file is opened without blocking (a FIFO with no writer would
    block an ordinary open; /dev/zero never ends) and its type checked on the open file.
    """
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


@contextlib.contextmanager
def _sniffed(path: Path, suffix: str):
    """The regular file at ``path`` (its name's ``suffix`` from :func:`_suffix`), open, with
    what its content says it is: yields ``(fh, size, content)``, the open binary file, its
    size in bytes and its kind from its first 64 KiB (:func:`_content`); closed after."""
    fh, size = _open_regular(path)
    with fh:
        head = _read_exactly(fh, path, 1 << 16)
        yield fh, size, _content(path, suffix, head, size)


def _parse_header(path, fh, size, content):
    """:func:`rgbnwarp.io._formats.read_header` of the open file ``fh`` (``size`` bytes, of
    kind ``content``, not .npy), with the path and the fix in its errors."""
    from ._formats import FormatError, Source, read_header

    try:
        return read_header(Source(fh=fh, size=size), content)
    except FormatError as exc:
        raise ImageFileError(f"{path}: cannot read the image size from its "
                             f"{_KIND_NAMES[content]} header: the file {exc}; export it "
                             "again") from None
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None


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
        from the content), or a layer of an ``.ora`` file (:class:`rgbnwarp.io.openraster.OraLayer`).

    Returns
    -------
    rgbnwarp.io._formats.Header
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
    path = Path(path)
    with _sniffed(path, _suffix(path)) as (fh, size, content):
        if content == ".npy":
            fh.seek(0)
            return _npy_header(path, fh)
        return _parse_header(path, fh, size, content)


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
    """Refuse a truncated or damaged file from its structure (:mod:`rgbnwarp.io._formats`)."""
    from ._formats import FormatError, check_structure

    try:
        check_structure(data, header)
    except FormatError as exc:
        raise ImageFileError(f"{path}: cannot decode as {_KIND_NAMES[header.kind]}: the file "
                             f"{exc}; export it again") from None


def _suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ImageFileError(f"{path}: unsupported file type {path.suffix or '(none)'!r}; use one "
                             f"of {', '.join(IMAGE_SUFFIXES)}")
    return suffix
