"""The RGBN image: albedo, normals and the shaded photo, checked once."""

from __future__ import annotations

import warnings  # noqa: E402
from dataclasses import dataclass, field
import numpy as np  # noqa: E402
from ..errors import InputError, RGBNWarpWarning
# (imports of the other parts of the former module)
from .colour import CODE_TOP, ImageEncoding, LINEAR_FLOAT
from .._shared.pictures import draw


__all__ = ['RGBNImage']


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
                             "with rgbnwarp.io.read_normals)")
        raise InputError(f"{name}: is a {arr.dtype} array of integer codes; rgbnwarp takes linear float "
                         f"values: convert sRGB codes with rgbnwarp.io.srgb_to_linear(arr / {top}) "
                         f"(linear codes: arr / {top}), or read the file with rgbnwarp.io.load_rgbn")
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
        return draw("rgbn_png", self)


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
        # a file's label says "mask" already ("mask 'm.png'"): not "the mask mask 'm.png'"
        where = ("and no mask was given" if not mask_name else f"inside the {mask_name}"
                 if mask_name.startswith("mask") else f"inside the mask {mask_name}")
        hint = ("fix the mask so that it excludes them" if mask_name else
                "give a mask= of the pixels where albedo and normals are known")
        raise InputError(f"{name}: {' and '.join(parts)} {where} (first at x={cols[0]}, y={rows[0]}); "
                         f"{hint}")
    good = mask
    with np.errstate(invalid="ignore", divide="ignore"):
        normals[good] = (normals[good] / norm[good][:, None]).astype(np.float32)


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
