"""Light and material from two strokes; Blinn–Phong shading and the residue.

The shading model (paper section 4) is, per pixel and colour channel c,

    I_c = rho_c a_c + rho_c i max(d.n, 0) + k_s s_c i max(h.n, 0)^alpha

with albedo ``rho``, unit normal ``n``, ambient ``a`` (RGB), light direction ``d``
(unit, from the surface to the light), light intensity ``i``, specular
coefficient ``k_s``, shininess ``alpha``, specular colour ``s`` (all ones unless
fitted) and half vector ``h = normalize(d + v)``, ``v = (0, 0, 1)``.

Conventions: normals and directions are in the OpenGL frame (x right, y up,
z toward the viewer), the viewer is at ``v = (0, 0, 1)`` (orthographic); stroke
points are pixel ``(x, y)`` = (column, row) with the centre of pixel
``[r, c]`` at ``(x=c, y=r)``. Azimuth is the angle of ``(d_x, d_y)`` in the
image plane, from +x (right) toward +y (up); elevation is the angle from the
image plane toward the viewer (90 degrees: light at the camera).

Estimation (:func:`estimate_lighting`) offers two methods:

``"joint"`` (default)
    Two starting directions: the highlight's own cue (at the specular peak
    the normal is the half vector, so ``d = 2 (n.v) n - v`` from the peak's
    normals: the saturated core's mean normal, else the brightest tenth of the
    stroke relative to its albedo) and the midtones' trimmed least squares.
    From each: ambient and intensity by bounded least squares for that
    direction, the lobe by the paper's log-linear fit, then all parameters
    together by robust (soft-L1) non-linear least squares of the full model
    over both strokes. Saturated highlight pixels enter as one-sided
    (censored) residuals: the true value is at least the clipped one. The
    ambient is kept honest twice: it is bounded at 0, and the pixels of the
    picture that lie in attached shadow for the current light (``n.d < -0.2``)
    join the fit, where the model is ``rho a`` alone, so the ambient cannot
    trade against the light. The highlight stroke's residuals are weighted
    30 times a midtone pixel's (``highlight_weight``): the midtone equations
    carry the albedo buffer's own multiplicative errors, which more pixels do
    not average out, while the lobe's position pins ``h = normalize(d + v)``;
    so the highlight sets the direction. The start whose fit explains the
    strokes better (in the same weighted cost) is refined once more with the
    shadow pixels re-selected; then, with that direction fixed, ambient,
    intensity and lobe are fitted again with every pixel weighted alike, so
    that the midtones set the ambient and the intensity. A noiseless
    Blinn–Phong render is recovered exactly (any weight leaves the exact
    solution exact).
``"paper"``
    The paper's two linear steps: least squares in the six unknowns
    ``(a, l = i d)`` on the midtones, then ``log k_s + alpha log(h.n) = log S``
    on the unsaturated highlight pixels with ``S > 0`` and ``h.n > 0``.
    ``nonnegative_ambient=True`` solves the first step by bounded least squares
    and ``robust=True`` trims shadowed and outlying midtone pixels iteratively.

:func:`residue` is what the model does not explain (paper section 7);
``shade(...) + residue(...)`` gives back the shaded input to float32 rounding.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, LightingError

__all__ = [
    "Lighting",
    "shade",
    "residue",
    "estimate_lighting",
    "stroke_masks",
    "METHODS",
    "DEFAULT_METHOD",
]

METHODS = ("joint", "paper")
DEFAULT_METHOD = "joint"

_VIEW = np.array([0.0, 0.0, 1.0])
_MIN_MIDTONE = 8  # pixels: six unknowns need well more than six equations' worth of pixels
_MIN_HIGHLIGHT = 3  # pixels: k_s and alpha need two, plus one to see a trend
_ALPHA_RANGE = (1.0, 5000.0)


# -- the Lighting record --------------------------------------------------------


def _vec3(value, name):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"Lighting.{name}: needs 3 finite numbers, got {value!r}")
    return arr


def _jsonable(value):
    """Diagnostics to plain JSON types (numpy scalars and arrays included)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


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

    def __eq__(self, other):
        """Equal parameters to 1e-12 relative (JSON round trips and renormalising the
        direction may move the last bit); the diagnostics are not compared."""
        if not isinstance(other, Lighting):
            return NotImplemented
        same_colour = (self.specular_color is None and other.specular_color is None) or (
            self.specular_color is not None and other.specular_color is not None
            and np.allclose(self.specular_color, other.specular_color, rtol=1e-12, atol=0))
        mine = np.r_[self.ambient, self.direction, self.intensity, self.specular, self.shininess]
        theirs = np.r_[other.ambient, other.direction, other.intensity, other.specular, other.shininess]
        return bool(np.allclose(mine, theirs, rtol=1e-12, atol=1e-300)) and same_colour

    __hash__ = None

    def _repr_png_(self):
        """Notebook display: a lit sphere, the light marked (:func:`rgbnwarp.display.lighting_picture`)."""
        from .display import lighting_png
        return lighting_png(self)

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
        """(14,) float64 parameter block of the compiled shading kernels."""
        p = np.zeros(14)
        p[0:3] = self.ambient
        p[3:6] = self.light
        p[6:9] = self.half_vector
        p[9] = self.shininess
        colour = np.ones(3) if self.specular_color is None else self.specular_color
        p[10:13] = self.specular * self.intensity * colour
        # below this h.n the lobe h.n^alpha < 1e-38 (float32's smallest normal): the kernels skip the power
        p[13] = math.exp(-87.0 / self.shininess) if np.any(p[10:13] != 0) else np.inf
        return p

    # JSON form (what `rgbnwarp estimate-light --json` prints and `warp --lighting` reads)
    def to_dict(self) -> dict:
        """JSON-ready dict with keys ambient, direction, intensity, specular,
        shininess, specular_color (or None) and diagnostics."""
        return {
            "ambient": [float(v) for v in self.ambient],
            "direction": [float(v) for v in self.direction],
            "intensity": float(self.intensity),
            "specular": float(self.specular),
            "shininess": float(self.shininess),
            "specular_color": None if self.specular_color is None else [float(v) for v in self.specular_color],
            "diagnostics": _jsonable(self.diagnostics) if self.diagnostics is not None else None,
        }

    @classmethod
    def from_dict(cls, data, *, source=None) -> "Lighting":
        """Build a Lighting from :meth:`to_dict`'s form; ``source`` names the input in errors."""
        where = f"{source}: " if source else ""
        if not isinstance(data, dict):
            raise InputError(f"{where}lighting must be a JSON object, got {type(data).__name__}")
        missing = [k for k in ("ambient", "direction", "intensity") if k not in data]
        if missing:
            raise InputError(
                f"{where}lighting is missing {', '.join(missing)}; write it with 'rgbnwarp estimate-light --json'"
            )
        known = {"ambient", "direction", "intensity", "specular", "shininess", "specular_color", "diagnostics"}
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
                diagnostics=data.get("diagnostics"),
            )
        except InputError as exc:
            raise InputError(f"{where}{exc}") from None

    def save(self, path) -> None:
        """Write :meth:`to_dict` as JSON to ``path`` (atomically)."""
        from ._atomic import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path) -> "Lighting":
        """Read a lighting JSON file written by :meth:`save` or ``estimate-light --json``."""
        try:
            with open(path, encoding="utf-8") as handle:
                text = handle.read()
        except OSError as exc:
            raise InputError(f"{path}: cannot read the lighting file ({exc.strerror})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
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
        ``rho a + rho i max(d.n, 0) + k_s s i max(h.n, 0)^alpha``, computed in
        float64 per pixel and stored as float32.
    """
    from . import _kernels

    albedo = _image3(albedo, "albedo")
    normals = _image3(normals, "normals", albedo.shape[:2])
    out = np.empty(albedo.shape, dtype=np.float32)
    _kernels.shade_kernel(_f32(albedo), _f32(normals), lighting.params(), out)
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
    from . import _kernels

    shaded = _image3(shaded, "shaded")
    albedo = _image3(albedo, "albedo", shaded.shape[:2])
    normals = _image3(normals, "normals", shaded.shape[:2])
    out = np.empty(shaded.shape, dtype=np.float32)
    _kernels.residue_kernel(_f32(shaded), _f32(albedo), _f32(normals), lighting.params(), out)
    return out


def _model(rho, n, ambient, light, K, alpha):
    """Float64 model on a few pixels: rho (N,3), n (N,3); K (3,) = k_s i s."""
    intensity = float(np.linalg.norm(light))
    d = light / intensity if intensity > 0 else np.zeros(3)
    h = d + _VIEW
    hn_len = np.linalg.norm(h)
    h = h / hn_len if hn_len > 1e-12 else np.zeros(3)
    dn = np.maximum(n @ light, 0.0)
    hn = np.maximum(n @ h, 0.0)
    return rho * (ambient[None, :] + dn[:, None]) + K[None, :] * (hn**alpha)[:, None]


# -- strokes to masks -------------------------------------------------------------


def stroke_masks(light, shape):
    """Boolean masks of the pixels under the highlight and midtone strokes.

    Parameters
    ----------
    light : rgbnwarp.sketch.LightStrokes
        ``highlight`` and ``midtone`` lists of (N, 2) polylines in pixel
        (x, y), and ``brush_radius`` in pixels.
    shape : (H, W)
        Image size.

    Returns
    -------
    highlight, midtone : (H, W) bool arrays
        Pixels whose centre lies within ``brush_radius`` of a stroke's
        polyline (a one-point stroke is a disc). Parts outside the image are
        dropped.

    Conventions: pixel ``[r, c]`` has its centre at ``(x=c, y=r)``.
    """
    try:
        height, width = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InputError(f"stroke_masks: shape must be (H, W), got {shape!r}") from None
    radius = float(getattr(light, "brush_radius", 2.0))
    if not math.isfinite(radius) or radius <= 0:
        raise LightingError(f"light.brush_radius must be > 0, got {radius}")
    masks = []
    for kind in ("highlight", "midtone"):
        mask = np.zeros((height, width), dtype=bool)
        for index, stroke in enumerate(getattr(light, kind) or []):
            pts = np.asarray(stroke, dtype=np.float64).reshape(-1, 2)
            if len(pts) == 0 or not np.all(np.isfinite(pts)):
                raise LightingError(f"light.{kind}[{index}]: needs finite (x, y) points; redraw the stroke")
            _paint_polyline(mask, pts, radius)
        masks.append(mask)
    return masks[0], masks[1]


def _paint_polyline(mask, pts, radius):
    height, width = mask.shape
    x0 = max(int(math.floor(pts[:, 0].min() - radius)), 0)
    x1 = min(int(math.ceil(pts[:, 0].max() + radius)), width - 1)
    y0 = max(int(math.floor(pts[:, 1].min() - radius)), 0)
    y1 = min(int(math.ceil(pts[:, 1].max() + radius)), height - 1)
    if x0 > x1 or y0 > y1:
        return
    yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1].astype(np.float64)
    best = np.full(xx.shape, np.inf)
    segments = [(pts[0], pts[0])] if len(pts) == 1 else list(zip(pts[:-1], pts[1:]))
    for a, b in segments:
        ab = b - a
        length2 = float(ab @ ab)
        if length2 > 0:
            t = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / length2, 0.0, 1.0)
        else:
            t = np.zeros_like(xx)
        dist2 = (xx - a[0] - t * ab[0]) ** 2 + (yy - a[1] - t * ab[1]) ** 2
        np.minimum(best, dist2, out=best)
    mask[y0 : y1 + 1, x0 : x1 + 1] |= best <= radius * radius + 1e-9


# -- estimation -------------------------------------------------------------------


def _angle_deg(u, v):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v)))))


def _select(mask, valid, counts):
    """Pixels of one stroke mask that can be used, with the reasons for the rest."""
    in_mask = mask.sum()
    counts["under_stroke"] = int(in_mask)
    excluded = {}
    keep = mask.copy()
    for reason, bad in valid:
        hit = keep & bad
        if hit.any():
            excluded[reason] = int(hit.sum())
            keep &= ~bad
    counts["excluded"] = excluded
    return keep


def _midtone_ls(rho, n, I, *, nonnegative, weights=None):
    """Least squares for (a, l) in rho_c a_c + rho_c (l.n) = I_c (paper section 4)."""
    N = len(rho)
    A = np.zeros((N, 3, 6))
    for c in range(3):
        A[:, c, c] = rho[:, c]
        A[:, c, 3:] = rho[:, c : c + 1] * n
    A = A.reshape(-1, 6)
    b = I.reshape(-1)
    if weights is not None:
        w = np.repeat(np.sqrt(weights), 3)
        A = A * w[:, None]
        b = b * w
    # column scaling keeps the bounded solver well conditioned
    scale = np.sqrt((A**2).sum(0))
    scale[scale == 0] = 1.0
    As = A / scale
    cond = float(np.linalg.cond(As)) if np.all(np.isfinite(As)) else float("inf")
    if nonnegative:
        from scipy.optimize import lsq_linear

        lower = np.array([0, 0, 0, -np.inf, -np.inf, -np.inf])
        res = lsq_linear(As, b, bounds=(lower * scale, np.full(6, np.inf)), method="bvls")
        x = res.x / scale
    else:
        x = np.linalg.lstsq(As, b, rcond=None)[0] / scale
    return x[:3], x[3:], cond


def _robust_midtone(rho, n, I, *, nonnegative, iterations=10):
    """Iteratively trimmed midtone LS: drop pixels the fit puts in shadow
    (n.l <= 0, where the linear equation does not hold) and pixels whose
    residual exceeds 3 robust standard deviations."""
    keep = np.ones(len(rho), dtype=bool)
    shadow = np.zeros(len(rho), dtype=bool)
    outlier = np.zeros(len(rho), dtype=bool)
    a, l, cond = _midtone_ls(rho, n, I, nonnegative=nonnegative)
    for _ in range(iterations):
        pred = rho * (a[None, :] + (n @ l)[:, None])
        r = np.sqrt(((I - pred) ** 2).mean(1))
        sigma = 1.4826 * np.median(r[keep]) + 1e-12
        shadow = (n @ l) <= 0
        outlier = r > 3.0 * sigma
        new_keep = ~shadow & ~outlier
        if new_keep.sum() < _MIN_MIDTONE or np.array_equal(new_keep, keep):
            break
        keep = new_keep
        a, l, cond = _midtone_ls(rho[keep], n[keep], I[keep], nonnegative=nonnegative)
    return a, l, cond, keep, {"shadow (n.l <= 0 in the fit)": int((shadow & ~keep).sum()),
                              "outlier (robust trimming)": int((outlier & ~shadow & ~keep).sum())}


def _loglinear_specular(rho, n, I, ambient, light, *, per_channel):
    """Paper section 4: log k_s + alpha log(h.n) = log S on pixels with S > 0, h.n > 0.

    Returns (k_s, alpha, colour or None, usable mask (N,), reasons dict)."""
    intensity = float(np.linalg.norm(light))
    d = light / intensity
    h = d + _VIEW
    h /= np.linalg.norm(h)
    hn = n @ h
    S = (I - rho * (ambient[None, :] + np.maximum(n @ light, 0.0)[:, None])) / intensity
    ok_hn = hn > 0
    # log(h.n) = 0 at the exact peak carries no information about alpha but is a valid equation
    ok = (S > 0) & ok_hn[:, None]
    reasons = {"h.n <= 0": int((~ok_hn).sum()), "S <= 0 (no specular excess)": int(((~ok).any(1) & ok_hn).sum())}
    rows = []
    rhs = []
    for c in range(3):
        sel = ok[:, c]
        if not sel.any():
            continue
        cols = np.zeros((int(sel.sum()), 4))
        cols[:, c if per_channel else 0] = 1.0
        cols[:, 3] = np.log(hn[sel])
        rows.append(cols)
        rhs.append(np.log(S[sel, c]))
    if not rows:
        return None
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    used_cols = [c for c in range(3) if (A[:, c] != 0).any()] + [3]
    A = A[:, used_cols]
    if len(b) < 2 or np.ptp(A[:, -1]) < 1e-9:
        return None
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    alpha = float(x[-1])
    logk = np.zeros(3)
    for j, c in enumerate(used_cols[:-1]):
        logk[c] = x[j]
    if per_channel:
        missing = [c for c in range(3) if c not in used_cols[:-1]]
        present = [c for c in range(3) if c in used_cols[:-1]]
        for c in missing:
            logk[c] = np.mean(logk[present])
        K = np.exp(logk)
        ks = float(K.mean())
        colour = K / ks
    else:
        ks = float(np.exp(logk[0]))
        colour = None
    return ks, alpha, colour, ok.any(1), reasons


def _highlight_direction(rho, n, I, saturated):
    """The highlight's own cue (mirror geometry): at the specular peak n = h, so
    d = 2 (n.v) n - v. The peak normal is the mean normal of the saturated core
    when there is one, else the brightness-weighted mean normal of the
    brightest tenth of the stroke (brightness relative to the albedo)."""
    if saturated.any():
        peak = n[saturated].mean(0)
        how = "saturated core"
    else:
        e = I.sum(1) / np.maximum(rho.sum(1), 1e-12)
        threshold = np.quantile(e, 0.9)
        top = e >= threshold
        w = e[top] - e.min() + 1e-12
        peak = (n[top] * w[:, None]).sum(0)
        how = "brightest pixels"
    norm = np.linalg.norm(peak)
    if norm < 1e-12:
        return None, how
    peak = peak / norm
    d = 2.0 * peak[2] * peak - _VIEW
    return d / np.linalg.norm(d), how


def _tangent_basis(d):
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return e1, e2


def _joint_fit(groups, a0, i0, d0, K0, alpha0, *, nonnegative, robust, per_channel, n_scale=None,
               weights=None, fixed_direction=False):
    """Robust non-linear least squares of the full model over the given pixel groups.

    groups: list of (rho, n, I, censored) with censored (N,) bool: saturated
    pixels whose residual is one-sided (the true value is at least the clipped
    one, so only a model below it is an error). ``K0=None`` fits no specular
    term. The robust scale is taken from the first ``n_scale`` pixels (the
    strokes; attached-shadow pixels fit almost exactly and would shrink it).
    ``weights`` (N,) multiply each pixel's residuals (and Jacobian rows);
    ``fixed_direction`` keeps d at d0 and fits the other parameters only.
    The direction is parametrised in the tangent plane of ``d0`` (no pole).
    Returns (a, i, d, K, alpha, info)."""
    from scipy.optimize import least_squares

    e1, e2 = _tangent_basis(d0)
    rho = np.vstack([g[0] for g in groups])
    n = np.vstack([g[1] for g in groups])
    I = np.vstack([g[2] for g in groups])
    cens = np.concatenate([g[3] for g in groups])
    specular = K0 is not None
    nK = (3 if per_channel else 1) if specular else 0

    def unpack(x):
        d = d0 + x[4] * e1 + x[5] * e2
        d = d / np.linalg.norm(d)
        K = x[6 : 6 + nK] if specular else np.zeros(1)
        alpha = math.exp(x[6 + nK]) if specular else 1.0
        return x[0:3], x[3], d, K, alpha

    def residuals(x):
        a, i, d, K, alpha = unpack(x)
        r = rho * (a[None, :] + i * np.maximum(n @ d, 0.0)[:, None]) - I
        if specular:
            h = d + _VIEW
            h = h / max(np.linalg.norm(h), 1e-12)
            hn = np.maximum(n @ h, 0.0)
            r += (hn**alpha)[:, None] * (K if per_channel else np.repeat(K, 3))[None, :]
        r[cens] = np.minimum(r[cens], 0.0)
        if weights is not None:
            r *= weights[:, None]
        return r.ravel()

    def jacobian(x):
        # analytic: d = u/|u| with u = d0 + p e1 + q e2; h = (d + v)/|d + v|; alpha = exp(t)
        a, i, d, K, alpha = unpack(x)
        u_norm = np.linalg.norm(d0 + x[4] * e1 + x[5] * e2)
        proj_d = (np.eye(3) - np.outer(d, d)) / u_norm
        dd = np.stack([proj_d @ e1, proj_d @ e2], axis=1)  # (3, 2): dd/dp, dd/dq
        N = len(rho)
        J = np.zeros((N, 3, 6 + nK + (1 if specular else 0)))
        dn = n @ d
        lit = dn > 0
        for c in range(3):
            J[:, c, c] = rho[:, c]
        J[:, :, 3] = rho * np.where(lit, dn, 0.0)[:, None]
        J[:, :, 4:6] = (rho * i)[:, :, None] * (np.where(lit[:, None], n @ dd, 0.0))[:, None, :]
        if specular:
            w = d + _VIEW
            w_norm = max(np.linalg.norm(w), 1e-12)
            h = w / w_norm
            dh = (np.eye(3) - np.outer(h, h)) @ dd / w_norm  # (3, 2)
            hn = n @ h
            on = hn > 0
            hp = np.where(on, np.maximum(hn, 1e-300), 1.0)
            lobe = np.where(on, hp**alpha, 0.0)
            Kc = K if per_channel else np.repeat(K, 3)
            dlobe_dpq = np.where(on[:, None], alpha * hp[:, None] ** (alpha - 1) * (n @ dh), 0.0)  # (N, 2)
            J[:, :, 4:6] += Kc[None, :, None] * dlobe_dpq[:, None, :]
            if per_channel:
                for c in range(3):
                    J[:, c, 6 + c] = lobe
            else:
                J[:, :, 6] = lobe[:, None]
            J[:, :, 6 + nK] = Kc[None, :] * (lobe * alpha * np.where(on, np.log(hp), 0.0))[:, None]
        # censored rows: zero where the one-sided residual is clamped to 0
        r = rho * (a[None, :] + i * np.maximum(dn, 0.0)[:, None]) - I
        if specular:
            r += lobe[:, None] * Kc[None, :]
        clamp = np.zeros((N, 3), bool)
        clamp[cens] = r[cens] > 0
        J[clamp] = 0.0
        if weights is not None:
            J *= weights[:, None, None]
        return J.reshape(3 * N, -1)

    x0 = [np.asarray(a0, float), [i0, 0.0, 0.0]]
    # a fixed direction keeps its tangent-plane offsets in (-1e-12, 1e-12): d stays d0 to ~1e-12 rad
    step = 1e-12 if fixed_direction else np.inf
    lo = [np.zeros(3) if nonnegative else np.full(3, -np.inf), [0.0, -step, -step]]
    hi = [np.full(3, np.inf), [np.inf, step, step]]
    if specular:
        K0 = np.atleast_1d(np.asarray(K0, float))
        x0 += [K0[:3] if per_channel else [float(K0.mean())], [math.log(alpha0)]]
        lo += [np.zeros(nK), [math.log(_ALPHA_RANGE[0])]]
        hi += [np.full(nK, np.inf), [math.log(_ALPHA_RANGE[1])]]
    x0, lo, hi = (np.concatenate(v).astype(float) for v in (x0, lo, hi))
    x0 = np.minimum(np.maximum(x0, np.where(np.isfinite(lo), lo + 1e-12, lo)), np.where(np.isfinite(hi), hi - 1e-12, hi))

    def solve(x, loss, scale):
        return least_squares(residuals, x, jac=jacobian, bounds=(lo, hi), loss=loss, f_scale=scale,
                             method="trf", x_scale="jac", xtol=1e-11, ftol=1e-11, gtol=1e-11, max_nfev=100)

    if robust:
        # soft-L1 with a scale of three robust sigmas of the stroke residuals: pass 1 takes
        # the scale from the starting point, pass 2 from pass 1's fit
        rows = 3 * (len(rho) if n_scale is None else n_scale)
        floor = 1e-3 * float(np.median(np.abs(I[: rows // 3]))) + 1e-12
        f_scale = max(3.0 * 1.4826 * float(np.median(np.abs(residuals(x0)[:rows]))), floor)
        res = solve(x0, "soft_l1", f_scale)
        f_scale = max(3.0 * 1.4826 * float(np.median(np.abs(res.fun[:rows]))), floor)
        res = solve(res.x, "soft_l1", f_scale)
        loss = "soft_l1"
    else:
        res, loss, f_scale = solve(x0, "linear", 1.0), "linear", 1.0
    a, i, d, K, alpha = unpack(res.x)
    return a, float(i), d, K, alpha, {"loss": loss, "f_scale": f_scale, "evaluations": int(res.nfev),
                                      "cost": float(res.cost), "converged": bool(res.status > 0)}


def estimate_lighting(
    albedo,
    normals,
    shaded,
    highlight,
    midtone,
    *,
    saturated=None,
    method: str = DEFAULT_METHOD,
    nonnegative_ambient: bool | None = None,
    robust: bool | None = None,
    shadows: bool | None = None,
    specular_color: bool = False,
    highlight_weight: float | None = None,
) -> Lighting:
    """Estimate the light and the material from highlight and midtone pixels.

    Parameters
    ----------
    albedo : (H, W, 3) float array
        Linear diffuse albedo (negative values are treated as 0).
    normals : (H, W, 3) float array
        Unit normals (OpenGL frame); zero where unknown (never used).
    shaded : (H, W, 3) float array
        The linear shaded picture.
    highlight, midtone : (H, W) bool arrays
        Pixels under the strokes (:func:`stroke_masks`). Pixels in both count
        as highlight. An all-False highlight switches the specular term off.
    saturated : (H, W) bool array, optional
        Clipped pixels (top code in any channel). Default: ``shaded >= 1`` in
        any channel, right for pictures decoded to [0, 1].
    method : {"joint", "paper"}
        ``"joint"`` (default): highlight-direction cue + robust joint fit of
        the full model over both strokes; ``"paper"``: the paper's midtone
        least squares in (a, l) then the log-linear specular fit.
    nonnegative_ambient : bool, optional
        Keep the ambient >= 0 (bounded least squares). Default: True for
        "joint", False for "paper" (as published).
    robust : bool, optional
        Down-weight midtone pixels that catch a shadow or a highlight
        ("paper": iterative trimming; "joint": soft-L1 loss). Default: True for
        "joint", False for "paper".
    shadows : bool, optional
        ("joint" only; default True) also fit the pixels of the whole image
        that lie in attached shadow for the current light (``n.d < -0.2``,
        outside the strokes, not clipped): there the model is ``rho a``, so
        they measure the ambient that the midtones alone trade against the
        light. Ignored when no such pixel exists.
    specular_color : bool
        Fit a per-channel specular colour (mean 1) instead of a white one.
    highlight_weight : float, optional
        ("joint" only; default 30) weight of a highlight-stroke pixel's
        residual against a midtone pixel's in the joint fit (its square in the
        cost). Large values let the lobe's position under the highlight stroke
        set the direction, which is robust to errors of the albedo buffer under
        the midtones; 1 weights every pixel alike.

    Returns
    -------
    Lighting
        With ``diagnostics``: the method and options, pixels used and
        excluded per stroke with the reasons, residual RMS per stroke, the
        highlight cue's direction and its angle to the result.

    Raises
    ------
    LightingError
        Masks of the wrong shape; too few usable pixels under a stroke; a
        midtone stroke in shadow; a highlight stroke whose pixels are all
        saturated or that shows no highlight. The message says which stroke to
        redraw and why.
    """
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    nonneg = (method == "joint") if nonnegative_ambient is None else bool(nonnegative_ambient)
    robust = (method == "joint") if robust is None else bool(robust)
    shadows = (method == "joint") if shadows is None else bool(shadows)
    hl_weight = _HIGHLIGHT_WEIGHT if highlight_weight is None else highlight_weight
    try:
        hl_weight = float(hl_weight)
    except (TypeError, ValueError):
        raise InputError(f"highlight_weight must be a number > 0, got {highlight_weight!r}") from None
    if not (math.isfinite(hl_weight) and hl_weight > 0):
        raise InputError(f"highlight_weight must be a finite number > 0, got {highlight_weight!r}")
    if highlight_weight is not None and method == "paper":
        raise InputError("highlight_weight needs method='joint'; the paper's estimator weights every pixel alike")
    if shadows and method == "paper":
        raise InputError("shadows=True needs method='joint'; the paper's estimator uses the strokes only")

    shaded = _image3(shaded, "shaded")
    shape = shaded.shape[:2]
    albedo = np.maximum(np.asarray(_image3(albedo, "albedo", shape), dtype=np.float64), 0.0)
    normals = np.asarray(_image3(normals, "normals", shape), dtype=np.float64)
    image = np.asarray(shaded, dtype=np.float64)
    highlight = _mask(highlight, "highlight", shape)
    midtone = _mask(midtone, "midtone", shape)
    if saturated is None:
        saturated = (image >= 1.0).any(-1)
    else:
        saturated = _mask(saturated, "saturated", shape)

    norm = np.linalg.norm(normals, axis=-1)
    zero_normal = ~(norm > 1e-6)
    nonfinite = ~np.isfinite(image).all(-1) | ~np.isfinite(albedo).all(-1) | ~np.isfinite(normals).all(-1)
    zero_albedo = albedo.max(-1) <= 1e-8
    n_unit = np.where(zero_normal[..., None], 0.0, normals / np.where(zero_normal, 1.0, norm)[..., None])

    diag = {"method": method, "nonnegative_ambient": nonneg, "robust": robust, "shadows": shadows,
            "specular_color": bool(specular_color), "midtone": {}, "highlight": {}}
    common = [("zero normal", zero_normal), ("not finite", nonfinite), ("zero albedo", zero_albedo)]

    # midtones: drop what the highlight stroke covers, and clipped pixels
    mid_keep = _select(midtone, common + [("under the highlight stroke", highlight),
                                          ("saturated", saturated)], diag["midtone"])
    if midtone.sum() == 0:
        raise LightingError("midtone stroke: covers no pixel of the image; draw it on a lit, matte area")
    if mid_keep.sum() < _MIN_MIDTONE:
        why = ", ".join(f"{v} {k}" for k, v in diag["midtone"]["excluded"].items()) or "none excluded"
        if zero_normal[midtone].all():
            raise LightingError(
                f"midtone stroke: all {int(midtone.sum())} pixels under it have zero (unknown) normals; "
                "redraw it on the object, where the normal map is known"
            )
        raise LightingError(
            f"midtone stroke: too few usable pixels ({int(mid_keep.sum())} of {int(midtone.sum())}; {why}); "
            f"need at least {_MIN_MIDTONE}: draw it longer on a lit, matte area"
        )

    hl_any = highlight.sum() > 0
    if hl_any:
        hl_valid = _select(highlight, common, diag["highlight"])
        if not hl_valid.any():
            raise LightingError(
                f"highlight stroke: all {int(highlight.sum())} pixels under it have zero (unknown) normals "
                "or zero albedo; redraw it on the object's glossy spot"
            )
        hl_sat = hl_valid & saturated
        hl_unsat = hl_valid & ~saturated
        if not hl_unsat.any():
            raise LightingError(
                f"highlight stroke: every one of its {int(hl_valid.sum())} usable pixels is saturated, so k_s and "
                "alpha cannot be measured; extend it past the clipped spot onto the glow around it"
            )
        diag["highlight"]["saturated"] = int(hl_sat.sum())

    def take(mask):
        return albedo[mask], n_unit[mask], image[mask]

    rho_m, n_m, I_m = take(mid_keep)
    # a midtone stroke far darker (relative to its albedo) than the lit parts of the picture is in shadow
    known = ~(zero_normal | nonfinite | saturated)
    # (near-black albedo would make I / rho explode: compare pixels of ordinary albedo only)
    lit_pool = known & (albedo.sum(-1) > max(1e-6, 0.1 * float(np.median(albedo[known].sum(-1)))))
    ratio_img = float(np.percentile(image[lit_pool].sum(-1) / albedo[lit_pool].sum(-1), 95))
    ratio_mid = float(np.median(I_m.sum(-1) / np.maximum(rho_m.sum(-1), 1e-12)))
    diag["midtone"]["relative_brightness"] = ratio_mid / ratio_img if ratio_img > 0 else None
    if ratio_img > 0 and ratio_mid < 0.1 * ratio_img:
        raise LightingError(
            f"midtone stroke: lies in shadow (its pixels are {100 * ratio_mid / ratio_img:.0f}% as bright, for their "
            "albedo, as the lit parts of the picture); redraw it on an area the light reaches"
        )

    if method == "paper":
        a, intensity, direction, ks, alpha, colour, keep = _estimate_paper(
            rho_m, n_m, I_m, take(hl_unsat) if hl_any else None, nonneg, robust, specular_color, diag)
    else:
        pool = None
        if shadows:
            pool_mask = ~(zero_normal | nonfinite | saturated | highlight | midtone) & (albedo.min(-1) > 0.02)
            pool = _subsample(take(pool_mask), 20000)
        hl_data = None
        if hl_any:
            rho_h, n_h, I_h = take(hl_valid)
            hl_data = (rho_h, n_h, I_h, saturated[hl_valid], hl_unsat[hl_valid])
        a, intensity, direction, ks, alpha, colour = _estimate_joint(
            (rho_m, n_m, I_m), hl_data, pool, nonneg, robust, specular_color, diag, highlight_weight=hl_weight)
        keep = np.ones(len(rho_m), dtype=bool)
    if not intensity > 0:
        raise LightingError(
            "midtone stroke: shows no shading from a light (fitted intensity is 0): it lies in shadow or on a "
            "flat area; redraw it on a lit area whose brightness varies"
        )

    l = intensity * direction
    # a midtone stroke that the fitted light does not reach is in shadow
    facing = (n_m @ direction) > 0.02
    diag["midtone"]["facing_light"] = int(facing.sum())
    # (the paper's unconstrained light may point anywhere; only the joint fit's verdict is trusted)
    if method == "joint" and facing.mean() < 0.5:
        raise LightingError(
            f"midtone stroke: {int((~facing).sum())} of its {len(facing)} usable pixels face away from the estimated "
            "light (it lies in shadow); redraw it on an area the light reaches"
        )

    lighting = Lighting(ambient=a, direction=direction, intensity=intensity, specular=max(ks, 0.0),
                        shininess=alpha, specular_color=colour, diagnostics=None)
    K = lighting.params()[10:13]
    res_m = _model(rho_m, n_m, a, l, K, alpha) - I_m
    diag["midtone"]["used"] = int(keep.sum())
    diag["midtone"]["residual_rms"] = float(np.sqrt((res_m[keep] ** 2).mean()))
    if hl_any:
        rho_h, n_h, I_h = take(hl_unsat)
        res_h = _model(rho_h, n_h, a, l, K, alpha) - I_h
        diag["highlight"]["used"] = int(hl_unsat.sum()) + (int(hl_sat.sum()) if method == "joint" else 0)
        diag["highlight"]["residual_rms"] = float(np.sqrt((res_h**2).mean()))
    else:
        diag["highlight"]["used"] = 0
    all_res = res_m[keep].ravel() if not hl_any else np.concatenate([res_m[keep].ravel(), res_h.ravel()])
    diag["residual_rms"] = float(np.sqrt((all_res**2).mean()))
    if hl_any and alpha >= 0.999 * _ALPHA_RANGE[1]:
        diag["highlight"]["note"] = f"shininess reached its upper bound {_ALPHA_RANGE[1]:g}: the lobe is sharper"
    diag["pixels_used"] = diag["midtone"]["used"] + diag["highlight"]["used"]
    lighting.diagnostics = diag
    return lighting


def _ambient_intensity(rho, n, I, d, *, nonnegative, robust):
    """Ambient (3) and intensity for a known direction: rho_c a_c + rho_c i max(d.n, 0) = I_c.

    Returns (a, i, keep) where keep marks the pixels kept by the trimming."""
    from scipy.optimize import lsq_linear

    dn = np.maximum(n @ d, 0.0)
    keep = np.ones(len(rho), dtype=bool)
    for _ in range(10 if robust else 1):
        r_, dn_, I_ = rho[keep], dn[keep], I[keep]
        A = np.zeros((len(r_), 3, 4))
        for c in range(3):
            A[:, c, c] = r_[:, c]
            A[:, c, 3] = r_[:, c] * dn_
        A = A.reshape(-1, 4)
        b = I_.reshape(-1)
        lower = np.array([0.0, 0.0, 0.0, 0.0]) if nonnegative else np.array([-np.inf] * 3 + [0.0])
        x = lsq_linear(A, b, bounds=(lower, np.full(4, np.inf)), method="bvls").x
        if not robust:
            break
        pred = rho * (x[None, :3] + x[3] * dn[:, None])
        r = np.sqrt(((I - pred) ** 2).mean(1))
        sigma = 1.4826 * np.median(r[keep]) + 1e-12
        new_keep = r <= 3.0 * sigma
        if new_keep.sum() < _MIN_MIDTONE or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return x[:3], float(x[3]), keep


def _subsample(arrays, limit):
    """Every k-th row so that at most ``limit`` remain (deterministic)."""
    count = len(arrays[0])
    step = max(1, int(math.ceil(count / limit)))
    return tuple(arr[::step] for arr in arrays)


def _estimate_paper(rho_m, n_m, I_m, hl, nonneg, robust, specular_color, diag):
    """The paper's two linear steps (section 4), with the optional bounded / trimmed first step."""
    if robust:
        a, l, cond, keep, why = _robust_midtone(rho_m, n_m, I_m, nonnegative=nonneg)
        diag["midtone"]["excluded"].update({k: v for k, v in why.items() if v})
    else:
        a, l, cond = _midtone_ls(rho_m, n_m, I_m, nonnegative=nonneg)
        keep = np.ones(len(rho_m), dtype=bool)
    diag["midtone"]["condition"] = cond
    intensity = float(np.linalg.norm(l))
    if not intensity > 0:
        return a, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None, keep
    ks, alpha, colour = 0.0, 1.0, None
    if hl is not None:
        fit = _loglinear_specular(*hl, a, l, per_channel=specular_color)
        if fit is None or not fit[1] > 0:
            raise LightingError(
                "highlight stroke: shows no highlight under the estimated light (no pixel brighter than the "
                "diffuse shading, or brightness falls toward h.n = 1); redraw it on the brightest glossy spot"
            )
        ks, alpha, colour, used, reasons = fit
        diag["highlight"]["loglinear_used"] = int(used.sum())
        diag["highlight"]["loglinear_excluded"] = {k: v for k, v in reasons.items() if v}
    return a, intensity, l / intensity, ks, alpha, colour, keep


_SHADOW_COS = -0.2
# n.d below _SHADOW_COS: attached shadow, safely away from the terminator
_MAX_SHADOW = 1500
# residual weight of a highlight-stroke pixel against a midtone pixel (cost weight: its square).
# The midtone equations carry the albedo buffer's own errors (baked-in shading, interreflection),
# which do not average out over more pixels; the lobe's position under the highlight stroke pins
# h = normalize(d + v). Weighted equally per pixel, the 4-15x more numerous midtone pixels decide
# the direction; weighted 30x, the highlight does and the midtones set ambient and intensity.
# Chosen from a scan over the DiLiGenT benchmark (3, 10, 20, 30, 50, 100); see the README.
_HIGHLIGHT_WEIGHT = 30.0


def _estimate_joint(mid, hl, pool, nonneg, robust, specular_color, diag, highlight_weight=1.0):
    """Default estimator: highlight cue and midtone least squares as starting
    directions, each refined by the robust joint fit (midtones + highlight +
    attached-shadow pixels for the ambient) with the highlight's residuals
    weighted ``highlight_weight``; the start whose fit explains the strokes
    best wins, and its direction is kept for a last unweighted fit of ambient,
    intensity and lobe."""
    rho_m, n_m, I_m = mid
    starts = []
    if hl is not None:
        d_h, how = _highlight_direction(hl[0], hl[1], hl[2], hl[3])
        if d_h is not None:
            starts.append(("highlight cue", d_h))
            diag["highlight"]["cue_direction"] = d_h
            diag["highlight"]["cue_from"] = how
    a_ls, l_ls, cond, _, _ = _robust_midtone(rho_m, n_m, I_m, nonnegative=nonneg)
    diag["midtone"]["condition"] = cond
    if np.linalg.norm(l_ls) > 0:
        starts.append(("midtone least squares", l_ls / np.linalg.norm(l_ls)))
    if not starts:
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None
    # one round from every start; the best one is refined with its shadows re-selected
    best = None
    for name, d0 in starts:
        fit = _joint_rounds(mid, hl, pool, d0, nonneg, robust, specular_color, rounds=1,
                           highlight_weight=highlight_weight)
        if fit is None:
            continue
        if best is None or fit["score"] < best["score"]:
            best = dict(fit, start=name)
    if best is not None:
        refined = _joint_rounds(mid, hl, pool, best["params"][2], nonneg, robust, specular_color, rounds=2,
                               highlight_weight=highlight_weight)
        if refined is not None:
            best = dict(refined, start=best["start"])
    if best is None:
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None
    refit = hl is not None and highlight_weight != 1.0
    if refit:
        # the weighted fit sets the direction; with it fixed, ambient, intensity and lobe are fitted
        # again with every pixel weighted alike, so that the midtones (not the few highlight pixels)
        # set the ambient and the intensity
        even = _joint_rounds(mid, hl, pool, best["params"][2], nonneg, robust, specular_color, rounds=1,
                             fixed_direction=True)
        if even is not None:
            best = dict(even, start=best["start"])
    a, intensity, d, K, alpha = best["params"]
    diag["joint"] = dict(best["info"], start=best["start"], starts=[s[0] for s in starts],
                         highlight_weight=highlight_weight if hl is not None else None,
                         refit_with_direction_fixed=bool(refit))
    diag["shadow"] = {"used": best["n_shadow"], "cos_threshold": _SHADOW_COS}
    if hl is None:
        diag["highlight"]["note"] = "no highlight stroke: specular term off"
        return a, intensity, d, 0.0, 1.0, None
    if "cue_direction" in diag["highlight"]:
        diag["highlight"]["cue_angle_deg"] = _angle_deg(diag["highlight"]["cue_direction"], d)
    if specular_color:
        mean = float(np.mean(K))
        return a, intensity, d, mean / intensity if intensity > 0 else 0.0, alpha, (K / mean if mean > 0 else None)
    return a, intensity, d, float(K[0]) / intensity if intensity > 0 else 0.0, alpha, None


def _joint_rounds(mid, hl, pool, d0, nonneg, robust, specular_color, rounds=3, highlight_weight=1.0,
                  fixed_direction=False):
    """From one starting direction: linear ambient and intensity, log-linear lobe,
    then joint fits, re-selecting the attached-shadow pixels for the current light."""
    rho_m, n_m, I_m = mid
    d = d0
    K = alpha = None
    info = {}
    n_shadow = 0
    a = np.zeros(3)
    intensity = 0.0
    for round_ in range(rounds):
        groups = [(rho_m, n_m, I_m, np.zeros(len(rho_m), bool))]
        if hl is not None:
            groups.append((hl[0], hl[1], hl[2], hl[3]))
        n_strokes = sum(len(g[0]) for g in groups)
        shadow = None
        if pool is not None:
            sel = (pool[1] @ d) < _SHADOW_COS
            if sel.sum() >= 30:
                shadow = _subsample(tuple(arr[sel] for arr in pool), _MAX_SHADOW)
                groups.append((*shadow, np.zeros(len(shadow[0]), bool)))
        n_shadow = 0 if shadow is None else len(shadow[0])
        if round_ == 0:
            rho_a = rho_m if shadow is None else np.vstack([rho_m, shadow[0]])
            n_a = n_m if shadow is None else np.vstack([n_m, shadow[1]])
            I_a = I_m if shadow is None else np.vstack([I_m, shadow[2]])
            a, intensity, _ = _ambient_intensity(rho_a, n_a, I_a, d, nonnegative=nonneg, robust=False)
            if not intensity > 0:
                return None
            if hl is not None:
                unsat = hl[4]
                fit = _loglinear_specular(hl[0][unsat], hl[1][unsat], hl[2][unsat], a, intensity * d,
                                          per_channel=specular_color)
                if fit is not None and fit[1] > 0:
                    ks, alpha, colour = fit[0], float(np.clip(fit[1], *_ALPHA_RANGE)), fit[2]
                    K = ks * intensity * (colour if colour is not None else np.ones(3))
                else:
                    excess = hl[2] - hl[0] * (a[None, :] + intensity * np.maximum(hl[1] @ d, 0.0)[:, None])
                    K, alpha = np.full(3, max(float(excess[unsat].max()), 1e-6)), 50.0
        weights = None
        if hl is not None and highlight_weight != 1.0:
            weights = np.concatenate([np.full(len(g[0]), highlight_weight if j == 1 else 1.0)
                                      for j, g in enumerate(groups)])
        a, intensity, d, K_fit, alpha_fit, info = _joint_fit(
            groups, a, intensity, d, K, alpha if alpha is not None else 1.0, nonnegative=nonneg, robust=robust,
            per_channel=specular_color, n_scale=n_strokes, weights=weights, fixed_direction=fixed_direction)
        if hl is not None:
            K, alpha = (K_fit if specular_color else np.repeat(K_fit, 3)), alpha_fit
        if not intensity > 0:
            return None
    # score: robust cost on the strokes only, so that starts compare on the same pixels
    strokes = [(rho_m, n_m, I_m, np.zeros(len(rho_m), bool))]
    if hl is not None:
        strokes.append((hl[0], hl[1], hl[2], hl[3]))
    r = np.concatenate([_group_residual(g, a, intensity, d, K, alpha).ravel() * (highlight_weight if j == 1 else 1.0)
                        for j, g in enumerate(strokes)])
    scale = info.get("f_scale", 1.0) if robust else 1.0
    score = float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale) ** 2) - 1.0))) if robust else float(np.sum(r**2))
    return {"params": (a, intensity, d, K if K is not None else np.zeros(3), alpha if alpha is not None else 1.0),
            "info": info, "score": score, "n_shadow": n_shadow}


def _group_residual(group, a, intensity, d, K, alpha):
    rho, n, I, cens = group
    K = np.zeros(3) if K is None else np.broadcast_to(np.asarray(K, float), (3,))
    r = _model(rho, n, a, intensity * d, K, alpha if alpha is not None else 1.0) - I
    r[cens] = np.minimum(r[cens], 0.0)
    return r

