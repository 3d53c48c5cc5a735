"""An RGBN image to and from its files (:func:`load_rgbn`, :func:`save_rgbn`)."""

from __future__ import annotations

import os
from pathlib import Path  # noqa: E402
import numpy as np  # noqa: E402
from ..errors import InputError
# (imports of the other parts of the former module)
from .colour import LINEAR_FLOAT, _check_colorspace, _check_normals_y

from .files import _as_3d, read_colour, write_image

from .headers import check_headers

from .image import RGBNImage, _OWNED, _UNIT, _float_values, _mask_values, _refuse_non_finite

from .maps import read_mask, read_normals, write_mask, write_normals


__all__ = ['load_rgbn', 'save_rgbn']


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
            if not m.any():  # a wrong file, not a sketch drawn off the object: say so first
                raise InputError(f"{m_label}: the mask is empty (no pixel is white), so no pixel has "
                                 "known albedo and normals; give the object's mask, white where "
                                 "they are known")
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
