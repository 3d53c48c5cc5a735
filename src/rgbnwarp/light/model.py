"""The Blinn–Phong model (paper section 4), the Lighting record, and the residue (section 7).

The shading model (paper section 4) is, per pixel and colour channel c,

    I_c = rho_c a_c + rho_c i l_c max(d.n, 0) + k_s s_c i max(h.n, 0)^alpha

with albedo ``rho``, unit normal ``n``, ambient ``a`` (RGB), light direction ``d``
(unit, from the surface to the light), light intensity ``i``, light colour ``l``
(RGB, a factor on the direct term only; all ones, white, unless fitted), specular
coefficient ``k_s``, shininess ``alpha``, specular colour ``s`` (all ones unless
fitted: the lobe's colour) and half vector ``h = normalize(d + v)``, ``v = (0, 0, 1)``.

Conventions: normals and directions are in the OpenGL frame (x right, y up,
z toward the viewer), the viewer is at ``v = (0, 0, 1)`` (orthographic); stroke
points are pixel ``(x, y)`` = (column, row) with the centre of pixel
``[r, c]`` at ``(x=c, y=r)``. Azimuth is the angle of ``(d_x, d_y)`` in the
image plane, from +x (right) toward +y (up); elevation is the angle from the
image plane toward the viewer (90 degrees: light at the camera).

:func:`residue` is what the model does not explain (paper section 7);
``shade(...) + residue(...)`` gives back the shaded input to float32 rounding.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np


from .._shared import parallel as _parallel
from .._shared.jsonsafe import jsonable
from ..errors import InputError, LightingError
from . import _kernels
from .._shared.pictures import draw
import os
from .._shared.atomic import atomic_write_text
from .._shared.jsonsafe import JSONTextError, loads

__all__ = [
    "Lighting",
    "shade",
    "residue",
    "split_residue",
    "SPLIT_CHANNELS",
    "NEUTRAL_SPLIT",
    "relit_start",
    "relight_split",
    "light_change_carry",
    "SAME_LIGHT_ANGLE",
    "unshadow_split",
    "direct_gain",
]

_VIEW = np.array([0.0, 0.0, 1.0])


# -- the Lighting record --------------------------------------------------------


def _vec3(value, name):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):  # (text in a JSON file)
        raise InputError(f"Lighting.{name}: needs 3 finite numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"Lighting.{name}: needs 3 finite numbers, got {value!r}")
    return arr


def _jsonable(value):
    """Diagnostics to plain JSON types; non-finite numbers as null."""
    return jsonable(value, nonfinite="null")


@dataclass(eq=False)
class Lighting:
    """One directional light, an ambient term and a Blinn–Phong material.

    Parameters
    ----------
    ambient : (3,) float array
        Ambient light ``a`` per channel (multiplied by the albedo).
    direction : (3,) float array
        Unit direction from the surface to the light, normal frame (x right,
        y up, z toward the viewer). Normalised on construction.
    intensity : float
        Light intensity ``i`` (>= 0).
    specular : float
        Specular coefficient ``k_s`` (>= 0; 0 switches the highlight off).
    shininess : float
        Blinn–Phong exponent ``alpha`` (> 0).
    specular_color : (3,) float array or None
        Per-channel specular colour ``s`` (mean 1 when fitted); None means white.
    color : (3,) float array or None
        The light's colour ``l`` per channel, a factor on the direct (diffuse) term only:
        ``rho_c (a_c + i l_c max(d.n, 0))`` (the lobe's colour is ``specular_color``).
        Finite, >= 0, not all 0; mean 1 when fitted (the intensity keeps the brightness);
        None means white (1, 1, 1), with the bits of a light without it.
    diagnostics : dict or None
        What the estimator used, excluded and why, and the residuals.
    """

    ambient: np.ndarray
    direction: np.ndarray
    intensity: float
    specular: float = 0.0
    shininess: float = 1.0
    specular_color: np.ndarray | None = None
    diagnostics: dict | None = field(default=None, compare=False)
    color: np.ndarray | None = None

    def __post_init__(self):
        self.ambient = _vec3(self.ambient, "ambient")
        direction = _vec3(self.direction, "direction")
        norm = float(np.linalg.norm(direction))
        if norm < 1e-12:
            raise InputError("Lighting.direction: is the zero vector; give a direction toward the light")
        self.direction = direction / norm
        for name in ("intensity", "specular", "shininess"):
            try:
                value = float(getattr(self, name))
            except (TypeError, ValueError):
                raise InputError(f"Lighting.{name}: needs a number, got {getattr(self, name)!r}") from None
            if not math.isfinite(value):
                raise InputError(f"Lighting.{name}: needs a finite number, got {value}")
            setattr(self, name, value)
        if self.intensity < 0 or self.specular < 0:
            raise InputError(
                f"Lighting: intensity and specular must be >= 0, got {self.intensity} and {self.specular}"
            )
        if self.shininess <= 0:
            raise InputError(f"Lighting.shininess: must be > 0, got {self.shininess}")
        if self.specular_color is not None:
            self.specular_color = _vec3(self.specular_color, "specular_color")
        if self.color is not None:
            self.color = _vec3(self.color, "color")
            if np.any(self.color < 0) or not np.any(self.color > 0):
                raise InputError(f"Lighting.color: needs 3 numbers >= 0, not all 0 (None: white), "
                                 f"got {self.color.tolist()}")

    def __eq__(self, other):
        """Equal parameters to 1e-12 relative (JSON round trips and renormalising the
        direction may move the last bit); the diagnostics are not compared."""
        if not isinstance(other, Lighting):
            return NotImplemented
        def same(u, v):
            return (u is None and v is None) or (
                u is not None and v is not None and np.allclose(u, v, rtol=1e-12, atol=0))

        same_colour = same(self.specular_color, other.specular_color) and same(self.color, other.color)
        mine = np.r_[self.ambient, self.direction, self.intensity, self.specular, self.shininess]
        theirs = np.r_[other.ambient, other.direction, other.intensity, other.specular, other.shininess]
        return bool(np.allclose(mine, theirs, rtol=1e-12, atol=1e-300)) and same_colour

    __hash__ = None

    def _repr_png_(self):
        """Notebook display: a lit sphere, the light marked (:func:`rgbnwarp.display.lighting_picture`)."""
        return draw("lighting_png", self)

    # derived quantities
    @property
    def light(self) -> np.ndarray:
        """(3,) float64: ``l = i d``, the paper's light vector."""
        return self.intensity * self.direction

    @property
    def half_vector(self) -> np.ndarray:
        """(3,) float64: ``h = normalize(d + v)`` (zeros when the light is exactly behind)."""
        h = self.direction + _VIEW
        norm = np.linalg.norm(h)
        return h / norm if norm > 1e-12 else np.zeros(3)

    @property
    def azimuth_elevation(self) -> tuple[float, float]:
        """(azimuth, elevation) in degrees.

        Conventions: azimuth from +x (right) toward +y (up) in the image plane,
        in (-180, 180]; elevation from the image plane toward the viewer, 90 =
        light at the camera.
        """
        dx, dy, dz = self.direction
        return math.degrees(math.atan2(dy, dx)), math.degrees(math.asin(max(-1.0, min(1.0, dz))))

    def params(self) -> np.ndarray:
        """(17,) float64 parameter block of the compiled shading kernels (layout in
        ``_kernels.py``; ``[14:17]`` the light's colour, ones when white)."""
        p = np.zeros(17)
        p[0:3] = self.ambient
        p[3:6] = self.light
        p[6:9] = self.half_vector
        p[9] = self.shininess
        colour = np.ones(3) if self.specular_color is None else self.specular_color
        p[10:13] = self.specular * self.intensity * colour
        # below this h.n the lobe h.n^alpha < 1e-38 (float32's smallest normal): the kernels skip the power
        p[13] = math.exp(-87.0 / self.shininess) if np.any(p[10:13] != 0) else np.inf
        p[14:17] = 1.0 if self.color is None else self.color
        return p

    # JSON form (what `rgbnwarp estimate-light --json` prints and `warp --lighting` reads)
    def to_dict(self) -> dict:
        """JSON-ready dict with keys ambient, direction, intensity, specular,
        shininess, specular_color (or None), color (or None: white) and diagnostics."""
        return {
            "ambient": [float(v) for v in self.ambient],
            "direction": [float(v) for v in self.direction],
            "intensity": float(self.intensity),
            "specular": float(self.specular),
            "shininess": float(self.shininess),
            "specular_color": None if self.specular_color is None else [float(v) for v in self.specular_color],
            "color": None if self.color is None else [float(v) for v in self.color],
            "diagnostics": _jsonable(self.diagnostics) if self.diagnostics is not None else None,
        }

    @classmethod
    def from_dict(cls, data, *, source=None) -> "Lighting":
        """Build a Lighting from :meth:`to_dict`'s form; ``source`` names the input in errors.
        A missing or null ``color`` is white (files written before the light had a colour)."""
        where = f"{source}: " if source else ""
        if not isinstance(data, dict):
            raise InputError(f"{where}lighting must be a JSON object, got {type(data).__name__}")
        missing = [k for k in ("ambient", "direction", "intensity") if k not in data]
        if missing:
            raise InputError(
                f"{where}lighting is missing {', '.join(missing)}; write it with 'rgbnwarp estimate-light --json'"
            )
        # "warnings": what 'rgbnwarp estimate-light --json' adds (the confidence's, also in the
        # diagnostics); read and ignored
        known = {"ambient", "direction", "intensity", "specular", "shininess", "specular_color", "color",
                 "diagnostics", "warnings"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"{where}lighting has unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        try:
            return cls(
                ambient=data["ambient"],
                direction=data["direction"],
                intensity=data["intensity"],
                specular=data.get("specular", 0.0),
                shininess=data.get("shininess", 1.0),
                specular_color=data.get("specular_color"),
                color=data.get("color"),
                diagnostics=data.get("diagnostics"),
            )
        except InputError as exc:
            raise InputError(f"{where}{exc}") from None

    def save(self, path) -> None:
        """Write :meth:`to_dict` as JSON to ``path`` (atomically)."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path) -> "Lighting":
        """Read a lighting JSON file written by :meth:`save` or ``estimate-light --json``."""
        if os.path.exists(path) and not os.path.isfile(path):  # a FIFO would block forever
            raise InputError(f"{path}: is not a regular file; give the lighting JSON file")
        try:
            with open(path, encoding="utf-8") as handle:
                text = handle.read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read the lighting file ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise InputError(f"{path}: is not UTF-8 text; give the lighting JSON file") from None
        try:
            data = loads(text)
        except JSONTextError as exc:
            raise InputError(f"{path}: {exc}") from None
        return cls.from_dict(data, source=str(path))


# -- input checks ---------------------------------------------------------------


def _image3(array, name, shape=None):
    arr = np.asarray(array)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{name}: needs an (H, W, 3) array, got shape {arr.shape}")
    if shape is not None and arr.shape[:2] != tuple(shape):
        raise InputError(
            f"{name}: has size {arr.shape[0]}x{arr.shape[1]} but the other buffers are {shape[0]}x{shape[1]}"
        )
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"{name}: needs a numeric array, got dtype {arr.dtype}")
    return arr


def _mask(mask, name, shape):
    arr = np.asarray(mask)
    if arr.shape != tuple(shape):
        raise LightingError(
            f"{name} mask has shape {arr.shape} but the image is {shape[0]}x{shape[1]}; "
            f"build it with stroke_masks(light, shape=({shape[0]}, {shape[1]}))"
        )
    if arr.dtype != bool:
        raise LightingError(f"{name} mask must be boolean, got dtype {arr.dtype}")
    return arr


def _f32(array):
    return np.ascontiguousarray(array, dtype=np.float32)


# -- the model ------------------------------------------------------------------


def shade(albedo, normals, lighting: Lighting):
    """Blinn–Phong shading of albedo and normal buffers.

    Parameters
    ----------
    albedo : (H, W, 3) float array
        Linear diffuse albedo.
    normals : (H, W, 3) float array
        Unit normals (OpenGL frame); zero where unknown, which gives the
        ambient term only.
    lighting : Lighting

    Returns
    -------
    (H, W, 3) float32
        ``rho a + rho i l max(d.n, 0) + k_s s i max(h.n, 0)^alpha`` (``l`` the light's
        colour), computed in float64 per pixel and stored as float32.

    Examples
    --------
    >>> import numpy as np
    >>> light = Lighting(ambient=[0.1, 0.1, 0.1], direction=[0, 0, 1], intensity=0.8)
    >>> albedo = np.full((1, 2, 3), 0.5, np.float32)
    >>> normals = np.array([[[0, 0, 1], [0, 0, 0]]], np.float32)  # facing the light; unknown
    >>> [round(float(v), 3) for v in shade(albedo, normals, light)[0, :, 0]]  # 0.5 (0.1 + 0.8), 0.5 * 0.1
    [0.45, 0.05]
    """

    albedo = _image3(albedo, "albedo")
    normals = _image3(normals, "normals", albedo.shape[:2])
    out = np.empty(albedo.shape, dtype=np.float32)
    _parallel.run(_kernels.shade_kernel, _f32(albedo), _f32(normals), lighting.params(), out)
    return out


def residue(shaded, albedo, normals, lighting: Lighting):
    """What the model does not explain: ``shaded - shade(albedo, normals, lighting)``.

    Parameters
    ----------
    shaded : (H, W, 3) float array
        The linear shaded picture.
    albedo, normals : (H, W, 3) float arrays
        As in :func:`shade`.
    lighting : Lighting

    Returns
    -------
    (H, W, 3) float32
        The residue R (paper section 7), computed in float32 against the same
        float32 model that :func:`shade` returns, so that
        ``shade(...) + residue(...)`` equals ``shaded`` up to float32 rounding
        (exactly where ``shaded`` is float32 and the sum does not round).
    """

    shaded = _image3(shaded, "shaded")
    albedo = _image3(albedo, "albedo", shaded.shape[:2])
    normals = _image3(normals, "normals", shaded.shape[:2])
    out = np.empty(shaded.shape, dtype=np.float32)
    _parallel.run(_kernels.residue_kernel, _f32(shaded), _f32(albedo), _f32(normals), lighting.params(),
                  out)
    return out


SPLIT_CHANNELS = 12  # ratios of the ambient, direct and specular terms (3 each), additive part (3)

# the residue split of a pixel the model knows nothing about: ratios 1, additive part 0
NEUTRAL_SPLIT = np.array([1.0] * 9 + [0.0] * 3, np.float32)


def split_residue(shaded, albedo, normals, lighting: Lighting, mask=None):
    """What the model does not explain, split into ratios of its terms and an additive part.

    Parameters
    ----------
    shaded : (H, W, 3) float array
        The linear shaded picture.
    albedo, normals : (H, W, 3) float arrays
        As in :func:`shade`.
    lighting : Lighting
    mask : (H, W) bool array, optional
        Where albedo and normals are known (default: everywhere).

    Returns
    -------
    (H, W, 12) float32
        Per channel c, with the model's terms ambient ``A = rho a``, direct
        ``D = rho i l max(d.n, 0)`` (``l`` the light's colour) and specular ``S = k_s s i max(h.n, 0)^alpha``:
        ``[..., c]`` the ambient's ratio, ``[..., 3 + c]`` the direct light's
        (visibility: shadowing, occlusion, albedo error), ``[..., 6 + c]`` the
        lobe's, ``[..., 9 + c]`` the additive part ``e``, with
        ``I = r_a A + r_d D + r_s S + e``. A photo darker than the model takes
        the deficit from the lobe first (an over-predicted highlight), then from
        the direct light, then from the ambient: ratios in [0, 1], so a
        transported shadow stays dark and a transported anti-highlight goes
        where the lobe goes. A photo brighter than the model gives the lobe its
        share of the excess (``r_s`` up to 2) and the rest is additive: what the
        model cannot explain (interreflection, a missed highlight). Outside the
        mask: ratios 1 and ``e = 0``. :func:`relight_split` with the same
        buffers and light gives back ``shaded`` (float32 rounding of the last
        addition; exactly in the tests' cases).
    """

    shaded = _image3(shaded, "shaded")
    albedo = _image3(albedo, "albedo", shaded.shape[:2])
    normals = _image3(normals, "normals", shaded.shape[:2])
    m = np.ones(shaded.shape[:2], np.uint8) if mask is None else \
        np.ascontiguousarray(_mask(mask, "mask", shaded.shape[:2])).view(np.uint8)
    out = np.empty(shaded.shape[:2] + (SPLIT_CHANNELS,), dtype=np.float32)
    _parallel.run(_kernels.split_residue_kernel, _f32(shaded), _f32(albedo), _f32(normals), m,
                  lighting.params(), out)
    return out


def relight_split(albedo, normals, split, lighting: Lighting, *, known=None, carry=(1.0, 1.0),
                  out=None, region=None, origin=(0, 0), visibility=None, direct_gain=None):
    """Relight with the split residue: ``max(0, r_a A + r_d V g D + r_s V S + e)`` (paper section 7).

    Parameters
    ----------
    albedo, normals : (H, W, 3) float32 arrays
        The (warped) buffers; zero normals give the ambient term only.
    split : (H, W, 12) float32 array
        :func:`split_residue` (transported like the buffers).
    lighting : Lighting
        The light to relight with (the estimated one, or a new one).
    known : (H, W) bool array, optional
        Pixels to relight (default: all); others keep ``out``'s values.
    carry : (float, float)
        Shares in [0, 1] of the ratios' departures from 1 (``r' = 1 + c (r - 1)``)
        and of the additive part carried over; (1, 1) for the light the split
        was made under. A new light's shadows, lobe and rim lights are not the
        old ones': see :func:`light_change_carry`; (0, 0) is the model alone.
    out : (H, W, 3) float32 array, optional
        Written in place (default: a new array of zeros).
    region : (h, w) bool array, optional
        Only this window (at ``origin`` = (x0, y0)) is relit; default: all.
    visibility : (H, W) float array in [0, 1], optional
        ``V``: the share of ``lighting``'s light each pixel sees (cast shadows,
        :func:`rgbnwarp.light.visibility`); it scales the direct light and the lobe. Default:
        1 everywhere (the bits of a call without it). Under a new light, give the split
        :func:`unshadow_split` of the old light's visibility, so that the old cast shadows
        are not carried as well.
    direct_gain : (float, float), optional
        ``(c, q)``: the direct light times ``g = c max(n_z, 0.05)^q``, the smooth,
        light-independent part of the direct ratio (:func:`direct_gain`); give the split
        :func:`unshadow_split` with the same gain. Default: none (``g = 1``, the same bits).

    Returns
    -------
    (H, W, 3) float32, never negative where relit.
    """

    albedo = _image3(albedo, "albedo")
    shape = albedo.shape[:2]
    normals = _image3(normals, "normals", shape)
    split = np.asarray(split)
    if split.shape != shape + (SPLIT_CHANNELS,):
        raise InputError(f"split: needs shape {shape + (SPLIT_CHANNELS,)} (split_residue), got {split.shape}")
    known = np.ones(shape, bool) if known is None else _mask(known, "known", shape)
    if out is None:
        out = np.zeros(shape + (3,), np.float32)
    if region is None:
        region, origin = np.ones(shape, np.uint8), (0, 0)
    else:
        region = np.ascontiguousarray(np.asarray(region, dtype=bool)).view(np.uint8)
    cd, ce = (float(v) for v in carry)
    if not (0.0 <= cd <= 1.0 and 0.0 <= ce <= 1.0):
        raise InputError(f"carry: both shares must be in [0, 1], got {carry!r}")
    if visibility is None:
        vis, with_vis = np.ones((1, 1), np.float32), False  # not read
    else:
        vis, with_vis = _visibility_map(visibility, "visibility", shape), True
    gc, gq = _gain(direct_gain)
    _parallel.run(_kernels.relight_split_kernel, _f32(albedo), _f32(normals),
                  np.ascontiguousarray(split, np.float32), np.ascontiguousarray(known), region,
                  int(origin[0]), int(origin[1]), lighting.params(), cd, ce, vis, with_vis, gc, gq, out)
    return out


def _gain(direct_gain):
    if direct_gain is None:
        return 1.0, 0.0
    try:
        gc, gq = (float(v) for v in direct_gain)
    except (TypeError, ValueError):
        raise InputError(f"direct_gain: needs two numbers (c, q), got {direct_gain!r}") from None
    if not (math.isfinite(gc) and math.isfinite(gq) and gc > 0):
        raise InputError(f"direct_gain: needs c > 0 and a finite q, got {direct_gain!r}")
    return gc, gq


def _visibility_map(visibility, name, shape):
    arr = np.asarray(visibility)
    if arr.shape != tuple(shape):
        raise InputError(f"{name}: needs shape {tuple(shape)} (the picture's), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating) or not np.all((arr >= 0) & (arr <= 1)):
        raise InputError(f"{name}: needs floats in [0, 1] (rgbnwarp.light.visibility), "
                         f"got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, np.float32)


def unshadow_split(split, visibility, *, normals=None, direct_gain=None):
    """The split's direct and lobe ratios relative to the part of the light a pixel saw.

    Parameters
    ----------
    split : (H, W, 12) float32 array
        :func:`split_residue` under a light; changed in place.
    visibility : (H, W) float array in [0, 1]
        That light's visibility (:func:`rgbnwarp.light.visibility`).
    normals : (H, W, 3) float array, optional
        The normals the split was made with; needed with ``direct_gain``.
    direct_gain : (float, float), optional
        ``(c, q)`` of :func:`direct_gain`: the measured direct ratios are divided by
        ``g = c max(n_z, 0.05)^q`` too (what the gain does not explain stays), those the
        shadow hid stay 1 (the gain's guess).

    Returns
    -------
    (H, W, 12) float32: ``split`` itself. A direct or lobe ratio ``r < 1`` (a deficit) becomes
    ``min(r / V, 1)``, and 1 where ``V = 0``: a pixel in the old light's cast shadow says
    nothing about how bright the surface is under another light, so its darkness is not
    carried; what is darker than its visible part (albedo error, an over-predicted lobe) still
    is. Excess ratios (> 1) and the ambient's, and the additive part, are unchanged. Only for
    a new light: under the old one, :func:`relight_split` of the changed split with the same
    visibility gives back the input only where the visibility was right.
    """
    split = np.asarray(split)
    if not (isinstance(split, np.ndarray) and split.ndim == 3 and split.shape[2] == SPLIT_CHANNELS
            and split.dtype == np.float32 and split.flags.c_contiguous and split.flags.writeable):
        raise InputError(f"split: needs a writable C-contiguous float32 (H, W, {SPLIT_CHANNELS}) array "
                         f"(split_residue), got {split.dtype} {split.shape}")
    vis = _visibility_map(visibility, "visibility", split.shape[:2])
    gc, gq = _gain(direct_gain)
    if direct_gain is not None and normals is None:
        raise InputError("unshadow_split: direct_gain needs the normals the split was made with (normals=)")
    n = np.zeros((1, 1, 3), np.float32) if normals is None else _f32(_image3(normals, "normals", split.shape[:2]))
    _parallel.run(_kernels.unshadow_split_kernel, split, vis, n, gc, gq)
    return split


_GAIN_SAMPLES = 4096  # pixels the gain is fitted on at most (a seeded subsample)
_GAIN_LIT = 0.3  # n.d at least (72 degrees): well lit, away from the terminator's normal errors
_GAIN_Q = (-1.0, 1.0)  # q is kept in this range
_GAIN_C = (0.5, 2.0)


def direct_gain(shaded, albedo, normals, lighting: Lighting, *, mask, visibility=None, saturated=None,
                seed=0):
    """The smooth, light-independent part of the direct light's ratio: ``g = c n_z^q``.

    The direct ratio ``r_d`` of :func:`split_residue` mixes what belongs to the old light
    (its cast shadows, its falloff) with what does not: an error of the estimated intensity
    (a new light of global mode keeps it) and an error that varies with the viewing angle
    (an albedo or reflectance off at grazing view; the view does not change when the light
    does). The second kind is fitted here, as ``log(I_direct / D) = log c + q log n_z`` over
    well-lit (``n . d >= 0.3``), visible, unsaturated pixels, weighted by ``D`` (the noise
    of a log ratio falls with the signal), on a seeded subsample of at most 4096 of them.

    Parameters
    ----------
    shaded, albedo, normals : (H, W, 3) float arrays
        As in :func:`split_residue`.
    lighting : Lighting
        The light the photo was taken under (estimated).
    mask : (H, W) bool array
        Where albedo and normals are known.
    visibility : (H, W) float array, optional
        That light's visibility (:func:`rgbnwarp.light.visibility`); pixels below 0.999 are
        not used. Default: all visible.
    saturated : (H, W) bool array, optional
        Clipped pixels (not used).
    seed : int
        Of the subsample.

    Returns
    -------
    (float, float)
        ``(c, q)``, ``c`` in [0.5, 2], ``q`` in [-1, 1]; ``(1, 0)`` (no gain) with fewer than
        50 usable pixels.
    """
    shaded = _image3(shaded, "shaded")
    shape = shaded.shape[:2]
    albedo = _image3(albedo, "albedo", shape)
    normals = _image3(normals, "normals", shape)
    ok = _mask(mask, "mask", shape).copy()
    if saturated is not None:
        ok &= ~_mask(saturated, "saturated", shape)
    if visibility is not None:
        ok &= _visibility_map(visibility, "visibility", shape) >= 0.999
    idx = np.flatnonzero(ok)
    if idx.size > 4 * _GAIN_SAMPLES:  # a coarse draw first: the n.d test needs the normals
        idx = np.sort(np.random.default_rng(seed).choice(idx, 4 * _GAIN_SAMPLES, replace=False))
    n = normals.reshape(-1, 3)[idx].astype(np.float64)
    rho = albedo.reshape(-1, 3)[idx].astype(np.float64)
    I = shaded.reshape(-1, 3)[idx].astype(np.float64)
    dn = n @ lighting.direction
    lit = dn >= _GAIN_LIT
    n, rho, I, dn = n[lit], rho[lit], I[lit], dn[lit]
    if len(dn) > _GAIN_SAMPLES:
        keep = np.sort(np.random.default_rng(seed + 1).choice(len(dn), _GAIN_SAMPLES, replace=False))
        n, rho, I, dn = n[keep], rho[keep], I[keep], dn[keep]
    p = lighting.params()
    hn = np.maximum(n @ lighting.half_vector, 0.0)
    lobe = np.where(hn > p[13], hn ** lighting.shininess, 0.0)
    D = rho * lighting.intensity * dn[:, None]
    if lighting.color is not None:
        D = D * lighting.color
    D = D.sum(1)
    seen = (I - rho * lighting.ambient - lobe[:, None] * p[10:13]).sum(1)
    use = (D > 1e-6) & (seen > 0) & (n[:, 2] > 0)
    if use.sum() < 50:
        return 1.0, 0.0
    y = np.log(seen[use] / D[use])
    X = np.c_[np.ones(use.sum()), np.log(np.maximum(n[use, 2], _kernels.NZ_MIN))]
    w = D[use]
    coef, *_ = np.linalg.lstsq(X * w[:, None], y * w, rcond=None)
    return (float(np.clip(math.exp(coef[0]), *_GAIN_C)), float(np.clip(coef[1], *_GAIN_Q)))


def relit_start(shaded, albedo, normals, mask, lighting: Lighting, *, split=None):
    """The residue and copies of every buffer a relit warp starts from, in one compiled pass.

    Parameters
    ----------
    shaded, albedo, normals : (H, W, 3) float32 C-contiguous arrays
    mask : (H, W) bool C-contiguous array
        Where albedo and normals are known.
    lighting : Lighting
    split : (H, W, 12) float32 C-contiguous array, optional
        Written in the same pass with :func:`split_residue`'s values (the same bits).

    Returns
    -------
    residue0 : (H, W, 3) float32
        R = I − shade(ρ, n) where ``mask`` (:func:`residue`'s float32 arithmetic), exactly 0
        elsewhere.
    copies : tuple of arrays
        ``(color, result, albedo, residue, normals, known)``: copies of ``shaded`` (twice),
        ``albedo``, ``residue0``, ``normals`` and ``mask``, written by the same pass (so both
        threads first touch the pages, not one memcpy after another).
    """
    def new():
        return np.empty(shaded.shape, np.float32)

    residue0, color, result, albedo1, residue1, normals1 = (new() for _ in range(6))
    known1 = np.empty(mask.shape, bool)
    with_split = split is not None
    if with_split:
        want = shaded.shape[:2] + (SPLIT_CHANNELS,)
        if not (isinstance(split, np.ndarray) and split.shape == want and split.dtype == np.float32
                and split.flags.c_contiguous and split.flags.writeable):
            raise InputError(f"split: needs a writable C-contiguous float32 array of shape {want}, "
                             f"got {getattr(split, 'dtype', type(split).__name__)} {np.shape(split)}")
    else:
        split = np.empty((1, 1, SPLIT_CHANNELS), np.float32)  # not written
    _parallel.run(_kernels.relit_init_kernel, shaded, albedo, normals, mask.view(np.uint8),
                  lighting.params(), residue0, color, result, albedo1, normals1, known1, residue1,
                  split, with_split)
    return residue0, (color, result, albedo1, residue1, normals1, known1)


#: Largest angle (radians) between two light directions that :func:`light_change_carry` takes
#: as the same light (its carry then 1 to within 4e-10: a rounding of the direction, not a move).
SAME_LIGHT_ANGLE = 1e-5
_SAME_LIGHT_COS = math.cos(SAME_LIGHT_ANGLE)


def light_change_carry(old, new) -> tuple[float, float]:
    """How much of the split residue a new light keeps (ratios' departures, additive part).

    Shadows, a lobe's error and rim lights belong to the light they were
    photographed under: the closer the new light to the old, the more of them
    stays. Returns ``(c^4, c^8)`` with ``c = max(cos(angle), 0)`` between the
    two light directions: 1 for the same light, 0.11 and 0.01 at 55 degrees,
    0 at 90 or more. The lights' colours do not enter: a ratio of the direct term is
    carried to a light of another colour as it is. The exponents were chosen on the DiLiGenT relighting
    benchmark (``benchmarks/relight_diligent.py``; 2, 4, 8 were tried). Directions within
    :data:`SAME_LIGHT_ANGLE` of each other are the same light, (1, 1) exactly: the editor's
    new light starts at the estimated one, and its round trip through the page is not exact.
    """
    c = float(np.clip(np.dot(old.direction, new.direction), 0.0, 1.0))
    if c >= _SAME_LIGHT_COS:
        return 1.0, 1.0
    return c ** 4, c ** 8


def _model(rho, n, ambient, light, K, alpha, color=None):
    """Float64 model on a few pixels: rho (N,3), n (N,3); K (3,) = k_s i s; color (3,) the
    light's colour on the direct term (None: white, the bits of no factor)."""
    intensity = float(np.linalg.norm(light))
    d = light / intensity if intensity > 0 else np.zeros(3)
    h = d + _VIEW
    hn_len = np.linalg.norm(h)
    h = h / hn_len if hn_len > 1e-12 else np.zeros(3)
    dn = np.maximum(n @ light, 0.0)
    hn = np.maximum(n @ h, 0.0)
    direct = dn[:, None] if color is None else dn[:, None] * np.asarray(color, float)[None, :]
    return rho * (ambient[None, :] + direct) + K[None, :] * (hn**alpha)[:, None]
