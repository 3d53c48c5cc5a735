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
(:mod:`rgbnwarp.io._formats`; docs/files.md), never from what a decoder prints.

Layout of the package::

    image.py    RGBNImage (checked once), LUMINANCE       rgbn.py     load_rgbn, save_rgbn
    colour.py   ImageEncoding, sRGB transfer functions    files.py    read_*/write_* by content, EXR
    headers.py  kind, size and wholeness from the bytes   png.py      PNG a band of rows at a time
    maps.py     normal maps and masks                     result.py   save_result (all or nothing)
    inputs.py   one folder (or .ora) in: the resolver     openraster.py  .ora layers out and in
    _formats.py structure checks      _codec.py  compiled encoders and scan checks
"""

from __future__ import annotations

from .._shared.limits import DEFAULT_MAX_PIXELS, MAX_PIXELS_ENV, max_pixels_limit
from .colour import CODE_TOP, ImageEncoding, LINEAR_FLOAT, srgb_to_linear, linear_to_srgb, linear_to_srgb8
from .headers import IMAGE_SUFFIXES, image_header, header_size, check_headers
from .files import read_raw, read_image, read_colour, write_stored, write_image, image_codes
from .png import png_params, write_png_bands
from .maps import read_normals, write_normals, normal_codes, read_mask, write_mask, mask_codes
from .image import RGBNImage, LUMINANCE
from .rgbn import save_rgbn, load_rgbn

__all__ = ['DEFAULT_MAX_PIXELS', 'MAX_PIXELS_ENV', 'max_pixels_limit', 'CODE_TOP', 'ImageEncoding', 'LINEAR_FLOAT', 'srgb_to_linear', 'linear_to_srgb', 'linear_to_srgb8', 'IMAGE_SUFFIXES', 'image_header', 'header_size', 'check_headers', 'read_raw', 'read_image', 'read_colour', 'write_stored', 'write_image', 'image_codes', 'png_params', 'write_png_bands', 'read_normals', 'write_normals', 'normal_codes', 'read_mask', 'write_mask', 'mask_codes', 'RGBNImage', 'LUMINANCE', 'save_rgbn', 'load_rgbn']
