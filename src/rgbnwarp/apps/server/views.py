"""Pictures the editor shows: 8-bit sRGB copies of buffers, masks, the field and det(DW).

Everything here turns arrays into ``(H, W, 3) uint8`` RGB pictures drawn with
OpenCV on an 8-bit sRGB copy, and encodes them as PNG. Nothing here is used
for computing results; exports of results go through :mod:`rgbnwarp.io`.

Conventions: arrays are indexed ``[row, col, channel]``; inverse maps are
``(H, W, 2)`` of ``(x, y)`` source positions with x = column, y = row (down);
normals are in the OpenGL frame (x right, y up, z toward the viewer) and are
shown as the usual normal-map colours ``(n + 1) / 2``.
"""

from __future__ import annotations

import cv2
import numpy as np

from ...io.colour import linear_to_srgb8
from ...transport import map_dw

__all__ = [
    "srgb8",
    "normals8",
    "residue8",
    "mask8",
    "mask_over",
    "grid_over",
    "det_heat",
    "png_bytes",
]

# Colours (RGB) for marks drawn over pictures.
UNCOVERED_RGB = (255, 70, 50)
FOLD_RGB = (255, 0, 255)


def srgb8(image):
    """Linear float image -> 8-bit sRGB picture.

    Parameters
    ----------
    image : (H, W, 3) or (H, W) float array
        Linear values; clipped to [0, 1].

    Returns
    -------
    (H, W, 3) uint8 array
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    return linear_to_srgb8(img[:, :, :3])


def normals8(normals):
    """Unit normals -> normal-map colours ``(n + 1) / 2``; unknown (zero) normals are black.

    Parameters
    ----------
    normals : (H, W, 3) float array, OpenGL frame
    """
    n = np.asarray(normals, dtype=np.float32)
    out = np.rint((np.clip(n, -1.0, 1.0) + 1.0) * 127.5).astype(np.uint8)
    out[~np.any(n != 0, axis=2)] = 0
    return out


def residue8(residue, gain=4.0):
    """Signed residue -> grey 128 at zero, brighter where the photo is brighter than the model.

    Parameters
    ----------
    residue : (H, W, 3) float array
        Linear residue ``I - model``.
    gain : float
        Display gain (a residue of ``0.5 / gain`` reaches white).
    """
    r = np.asarray(residue, dtype=np.float32)
    return np.rint(np.clip(0.5 + gain * r, 0.0, 1.0) * 255.0).astype(np.uint8)


def mask8(mask):
    """Bool or [0, 1] mask -> grey picture (white = 1)."""
    m = np.clip(np.asarray(mask, dtype=np.float32), 0.0, 1.0)
    g = np.rint(m * 255.0).astype(np.uint8)
    return np.repeat(g[:, :, None], 3, axis=2)


def mask_over(base, mask, color=UNCOVERED_RGB, dim=0.45):
    """A mask drawn over a dimmed picture, with its outline, so that it can be placed.

    Parameters
    ----------
    base : (H, W, 3) uint8 picture
    mask : (H, W) bool or [0, 1] float array
    color : (3,) RGB of the mask
    dim : float
        Brightness kept of the picture under the mask's surroundings.
    """
    m = np.clip(np.asarray(mask, dtype=np.float32), 0.0, 1.0)[:, :, None]
    out = base.astype(np.float32) * dim
    out = out * (1 - m) + (0.35 * out + 0.65 * np.asarray(color, np.float32)) * m
    out = np.rint(out).astype(np.uint8)
    binary = (m[:, :, 0] > 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(binary, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, tuple(int(c) for c in color), 1)
    return out


def grid_over(base, inverse_map, jacobian=None, spacing=None, color=(255, 255, 255)):
    """The source picture's square grid carried by the warp, drawn over a dimmed picture.

    A pixel x lies on a grid line when ``W(x)`` is near a multiple of
    ``spacing`` in x or in y; dividing the distance by ``|grad W_k|`` measures it
    in output pixels, so the lines keep their width where the warp stretches or
    squeezes.

    Parameters
    ----------
    base : (H, W, 3) uint8 picture
    inverse_map : (H, W, 2) float array
        ``W(x)``: (x, y) source position read by each output pixel.
    jacobian : (H, W, 2, 2) float array, optional
        ``DW``, ``J[..., i, j] = dW_i/dx_j``; finite differences when None.
    spacing : float, optional
        Grid period in pixels (default: about 16 cells across the short side).
    """
    wmap = np.asarray(inverse_map, dtype=np.float64)
    h, w = wmap.shape[:2]
    if spacing is None:
        spacing = max(6.0, round(min(h, w) / 16.0))
    if jacobian is None:
        jacobian = map_dw(wmap)
    cover = np.zeros((h, w), np.float32)
    for k in range(2):
        v = wmap[:, :, k] / spacing
        dist = np.abs(v - np.rint(v)) * spacing  # source pixels to the nearest line
        grad = np.hypot(jacobian[:, :, k, 0], jacobian[:, :, k, 1])
        # output pixels to the line, through a 2-px triangle filter: lines about one pixel
        # wide, anti-aliased so that they stay continuous when a preview is upscaled
        cover = np.maximum(cover, np.clip(1.0 - dist / np.maximum(grad, 1e-6), 0.0, 1.0))
    cover = cover[:, :, None]
    out = base.astype(np.float32) * 0.5 * (1 - cover) + np.asarray(color, np.float32) * cover
    return np.rint(out).astype(np.uint8)


def det_heat(base, det, region=None, span=2.0):
    """det(DW) as a heat map over a grey copy of the picture, folds (det <= 0) marked.

    W is the inverse map, so det(DW) is the source area one output pixel reads:
    blue (det < 1) is where the picture is stretched, red (det > 1) where it
    is squeezed, white (det = 1) where areas are kept; the scale is
    ``log2(det)`` clipped to ``[-log2(span), log2(span)]``. Folded pixels
    (det <= 0: the warp turns the picture over) are magenta and outlined.

    Parameters
    ----------
    base : (H, W, 3) uint8 picture
    det : (H, W) float array
    region : (H, W) bool array, optional
        Where the warp acts (Λ); outside it the picture is shown grey.
    span : float
        det values at which the colours saturate (``1/span`` and ``span``).
    """
    d = np.asarray(det, dtype=np.float64)
    grey = cv2.cvtColor(cv2.cvtColor(base, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB).astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.log2(np.maximum(d, 1e-12)) / np.log2(span), -1.0, 1.0)
    t = np.nan_to_num(t)
    blue = np.array([40.0, 90.0, 255.0])
    red = np.array([255.0, 60.0, 40.0])
    white = np.array([255.0, 255.0, 255.0])
    a = np.abs(t)[:, :, None]
    colour = np.where(t[:, :, None] < 0, white * (1 - a) + blue * a, white * (1 - a) + red * a)
    heat = 0.35 * grey + 0.65 * colour
    inside = np.ones(d.shape, bool) if region is None else np.asarray(region, bool)
    out = np.where(inside[:, :, None], heat, 0.6 * grey)
    folds = inside & ~(d > 0)
    out[folds] = FOLD_RGB
    out = np.rint(out).astype(np.uint8)
    if folds.any():
        contours, _ = cv2.findContours(folds.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, FOLD_RGB, 2)
    return out


def png_bytes(picture, fast=False):
    """Encode an (H, W, 3) uint8 RGB (or (H, W) grey) picture as PNG bytes.

    ``fast`` uses the lowest zlib level (previews, where the round trip counts).
    """
    pic = np.asarray(picture)
    if pic.ndim == 3:
        pic = cv2.cvtColor(pic, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", pic, [cv2.IMWRITE_PNG_COMPRESSION, 1 if fast else 6])
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 pictures
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
