"""Normal maps (``(n + 1) / 2`` pictures or float vectors, OpenGL or DirectX y) and masks (white
is inside; 8-bit pictures or bool/float ``.npy``).
"""

from __future__ import annotations

import warnings  # noqa: E402
from pathlib import Path  # noqa: E402
import numpy as np  # noqa: E402
from ..errors import ImageFileError, InputError, RGBNWarpWarning
# (imports of the other parts of the former module)
from .colour import CODE_TOP, ImageEncoding, _check_normals_y

from .files import _as_3d, read_raw, write_stored

from .headers import _suffix

from .image import _refuse_non_finite


__all__ = ['read_normals', 'write_normals', 'read_mask', 'write_mask']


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
