"""The pixel limit of every picture read and every canvas rasterised (decompression bombs):
``max_pixels``, ``$RGBNWARP_MAX_PIXELS`` or 50 Mpx.
"""

from __future__ import annotations

import os
from ..errors import ImageFileError, InputError


__all__ = ['DEFAULT_MAX_PIXELS', 'MAX_PIXELS_ENV', 'max_pixels_limit']


DEFAULT_MAX_PIXELS = 50_000_000


"""Default largest image, in pixels, that the readers accept (50 megapixels)."""


MAX_PIXELS_ENV = "RGBNWARP_MAX_PIXELS"


"""Environment variable that overrides :data:`DEFAULT_MAX_PIXELS`."""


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
