"""Rich display in notebooks: small PNG pictures of results, buffers, sketches and lights.

Jupyter shows an object by calling its ``_repr_png_`` / ``_repr_html_``; the
classes keep those methods as one-liners that call the functions below::

    WarpResult._repr_png_   -> warp_result_png  -> warp_result_picture -> _strip -> png_bytes
    WarpResult._repr_html_  -> warp_result_html (the same picture, inline, and the report's figures)
    RGBNImage._repr_png_    -> rgbn_png         -> rgbn_picture        -> _strip -> png_bytes
    Sketch.show(image)      -> sketch_picture   -> Picture (displays itself; ``.rgb`` holds the pixels)
    to_picture(buffer)      -> Picture of one buffer (colour, normals, residue or mask), side by side
    Sketch._repr_png_       -> sketch_png       (on a canvas just large enough for the curves)
    Lighting._repr_png_     -> lighting_png     -> lighting_picture (a lit sphere, the light marked)

Public: :class:`Picture`, :data:`MAX_SIDE`, :data:`PANEL_SIDE` and the
functions above. Every picture is drawn with OpenCV on 8-bit sRGB copies of
buffers reduced first (area averaging), so a display costs milliseconds even
for large images, and every PNG is at most :data:`MAX_SIDE` (1024) pixels wide
and high: :func:`png_bytes` reduces anything larger before encoding.

Conventions: pictures are ``(H, W, 3)`` uint8 **RGB** (OpenCV's BGR only
inside the drawing helpers); buffers are linear float, shown through the sRGB
transfer function; normals (OpenGL frame: x right, y up, z toward the viewer)
as ``(n + 1) / 2``, black where unknown; the residue as ``0.5 + 4 R`` (grey =
the model explains the photo). Points are pixel ``(x, y)`` = (column, row),
y down, pixel centres at integers; a picture reduced by ``s`` maps a point as
``x' = (x + 0.5) s - 0.5``.

Layout: :mod:`.pictures` draws (the functions above), :mod:`.overlay` draws curves and
constraints over a picture and writes overlay files. The data types do not import this
package: their notebook methods call :func:`rgbnwarp._shared.pictures.draw`, and this package
registers its drawing functions there when it is loaded.
"""

from __future__ import annotations

from .pictures import MAX_SIDE, PANEL_SIDE, SINGLE_SIDE, RESIDUE_GAIN, Picture, png_bytes, to_picture, warp_result_picture, warp_result_png, warp_result_html, rgbn_picture, rgbn_png, sketch_picture, sketch_png, lighting_picture, lighting_png

__all__ = ['MAX_SIDE', 'PANEL_SIDE', 'SINGLE_SIDE', 'RESIDUE_GAIN', 'Picture', 'png_bytes', 'to_picture', 'warp_result_picture', 'warp_result_png', 'warp_result_html', 'rgbn_picture', 'rgbn_png', 'sketch_picture', 'sketch_png', 'lighting_picture', 'lighting_png']

from .._shared.pictures import register as _register

for _name in ('rgbn_png', 'lighting_png', 'sketch_picture', 'sketch_png', 'warp_result_png', 'warp_result_html'):
    _register(_name, globals()[_name])
del _name
