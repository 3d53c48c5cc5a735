"""Colour encodings: :class:`ImageEncoding` and the exact sRGB transfer functions."""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np  # noqa: E402
from ..errors import InputError


__all__ = ['ImageEncoding', 'srgb_to_linear', 'linear_to_srgb8', 'linear_to_srgb']


CODE_TOP = {"uint8": 255.0, "uint16": 65535.0}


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
