"""Light and material from two strokes (paper section 4): :func:`estimate_lighting`.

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
    ambient is kept honest three times: it is bounded at 0; the pixels of the
    picture that lie in attached shadow for the current light (``n.d < -0.2``)
    join the fit, where the model is ``rho a`` alone, so the ambient cannot
    trade against the light; and in the fit that sets ambient and intensity
    (the last one, direction fixed) it is at most the lower quartile of those
    pixels' ``I / rho`` (diagnostics: ``shadow.ambient_ceiling``). The
    highlight stroke's residuals are weighted 30 times a midtone pixel's
    (``highlight_weight``): the midtone equations carry the albedo buffer's
    own multiplicative errors, which more pixels do not average out, while the
    lobe's position pins ``h = normalize(d + v)``; so the highlight sets the
    direction. The start whose fit explains the strokes better (in the same
    weighted cost) is refined once more with the shadow pixels re-selected;
    then, with that direction fixed, ambient, intensity and lobe are fitted
    again with every pixel weighted alike, so that the midtones set the
    ambient and the intensity. A noiseless Blinn–Phong render is recovered
    exactly (any weight leaves the exact solution exact). The light's colour
    (``light_color``) is looked at twice. First, before any lobe: per channel
    ambient and intensity on the midtones and the attached shadows for the
    first starting direction (linear, robust). A light that is more than a 2 %
    tint there is estimated a second time with that colour held through every
    fit above (a white light can turn a coloured one into a broad white lobe,
    which a colour fitted after it keeps), and that estimate replaces the
    white one where it explains the strokes clearly better (cost at most
    0.95 of the white path's). Last, on each path: with the direction and the
    lobe held, per channel ambient and intensity, kept only where the colour
    explains the strokes better than two free parameters would by chance and
    is more than a 2 % tint. A kept colour is held while direction and lobe
    are fitted once more (a white render, whose colour before the lobe is
    within 2 %, takes the white path alone and keeps its bits; a coloured one
    is recovered to about 1e-4).
``"paper"``
    The paper's two linear steps: least squares in the six unknowns
    ``(a, l = i d)`` on the midtones, then ``log k_s + alpha log(h.n) = log S``
    on the unsaturated highlight pixels with ``S > 0`` and ``h.n > 0``.
    ``nonnegative_ambient=True`` solves the first step by bounded least squares
    and ``robust=True`` trims shadowed and outlying midtone pixels iteratively.

After either method, :mod:`rgbnwarp.light.confidence` measures how sure the estimate is (what the
strokes cover, how well the highlight stroke's pixels fit a lobe, whether the midtones alone
agree) into ``diagnostics["confidence"]``, and its warnings, each naming the stroke to redraw, are
issued as :class:`~rgbnwarp.errors.RGBNWarpWarning` (docs/light.md).

Conventions: README, "Conventions"; directions in the OpenGL frame, stroke points pixel (x, y).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from ..errors import InputError, LightingError, RGBNWarpWarning
from . import confidence as _confidence
from .model import Lighting, _image3, _mask, _model
from .strokes import _unique_ints
# (imports of the other parts of the former module)
from ._fits import _ALPHA_RANGE, _AMBIENT_PRIOR, _HIGHLIGHT_WEIGHT, _MIN_MIDTONE, _estimate_joint, _estimate_paper


__all__ = ['estimate_lighting', 'METHODS', 'DEFAULT_METHOD']


# (one list for the command line too: rgbnwarp._shared.choices)
from .._shared.choices import DEFAULT_LIGHT_METHOD as DEFAULT_METHOD, LIGHT_METHODS as METHODS  # noqa: E402


_SEED = 20240612  # the picture sample and stroke subsamples are seeded: the same input, the same light


_MAX_MIDTONE = 384  # midtone pixels fitted at most (a uniform subsample beyond)


_MAX_HIGHLIGHT = 160  # highlight pixels fitted at most (the brightest half kept, the rest sampled)


_PICTURE_SAMPLE = 4096  # pixels drawn from the picture for its global statistics


_PICTURE_SAMPLE_MAX = 65536  # drawn at most when few of them fall on known pixels


_PICTURE_USABLE = 1024  # usable pixels the picture sample aims at


def _pixel_list(pixels, name, shape):
    """Sorted unique flat indices ``row * W + col`` of a stroke given as a mask or an index list."""
    arr = np.asarray(pixels)
    if arr.ndim == 2:
        return np.flatnonzero(_mask(arr, name, shape))
    if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or arr.size == 0):
        raise LightingError(
            f"{name}: needs an (H, W) bool mask or a 1-D array of flat pixel indices (row * W + col), "
            f"got {arr.dtype} {arr.shape}; build it with stroke_pixels(light, shape)")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= shape[0] * shape[1]):
        raise LightingError(f"{name}: pixel index out of range for a {shape[0]}x{shape[1]} image; "
                            "build it with stroke_pixels(light, shape)")
    return _unique_ints(arr)


def _in_sorted(values, sorted_set):
    """Which of ``values`` are in the sorted unique int array ``sorted_set``."""
    if len(sorted_set) == 0:
        return np.zeros(len(values), bool)
    pos = np.minimum(np.searchsorted(sorted_set, values), len(sorted_set) - 1)
    return sorted_set[pos] == values


def _at(mask2d, idx, shape):
    """mask2d's values at the flat pixel indices idx (no whole-picture copy)."""
    return mask2d[idx // shape[1], idx % shape[1]]


def _gather(albedo, normals, shaded, saturated, idx, shape):
    """The buffers at a list of pixels, float64, with the usability flags of each pixel."""
    rows, cols = idx // shape[1], idx % shape[1]
    rho = np.maximum(np.asarray(albedo[rows, cols], dtype=np.float64), 0.0)
    nrm = np.asarray(normals[rows, cols], dtype=np.float64)
    img = np.asarray(shaded[rows, cols], dtype=np.float64)
    # per channel, not reductions over the last axis: numpy's short-axis reductions cost ~40 us
    # each here, a third of the estimate's Python time (same values: a norm over three
    # channels adds them in this order)
    nx, ny, nz = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    zero_normal = ~(length > 1e-6)
    finite = np.ones(len(idx), bool)
    for arr in (img, rho, nrm):
        for ch in range(3):
            finite &= np.isfinite(arr[:, ch])
    n_unit = np.where(zero_normal[:, None], 0.0, nrm / np.where(zero_normal, 1.0, length)[:, None])
    if saturated is None:
        sat = (img[:, 0] >= 1.0) | (img[:, 1] >= 1.0) | (img[:, 2] >= 1.0)
    else:
        sat = saturated[rows, cols]
    zero_albedo = (rho[:, 0] <= 1e-8) & (rho[:, 1] <= 1e-8) & (rho[:, 2] <= 1e-8)
    return {"index": idx, "rho": rho, "n": n_unit, "I": img, "zero_normal": zero_normal,
            "nonfinite": ~finite, "zero_albedo": zero_albedo, "saturated": sat}


def _select(group, extra, counts):
    """Pixels of one stroke that can be used, with the reasons for the rest."""
    counts["under_stroke"] = int(len(group["index"]))
    excluded = {}
    keep = np.ones(len(group["index"]), dtype=bool)
    reasons = [("zero normal", group["zero_normal"]), ("not finite", group["nonfinite"]),
               ("zero albedo", group["zero_albedo"])] + list(extra)
    for reason, bad in reasons:
        hit = keep & bad
        if hit.any():
            excluded[reason] = int(hit.sum())
            keep &= ~bad
    counts["excluded"] = excluded
    return keep


def _stroke_sample(positions, brightness, limit, rng):
    """At most ``limit`` of ``positions`` and the residual weight of each kept one.

    Without ``brightness``: a uniform seeded subsample, weight sqrt(count / kept). With it:
    the brightest ``limit // 2`` are all kept (weight 1) and the rest subsampled uniformly
    (weight sqrt(rest / kept rest)), so the cost of the fit estimates the full stroke's."""
    count = len(positions)
    if count <= limit:
        return positions, np.ones(count)
    if brightness is None:
        keep = np.sort(rng.choice(count, size=limit, replace=False))
        return positions[keep], np.full(limit, math.sqrt(count / limit))
    order = np.argsort(-brightness, kind="stable")
    top, rest = order[: limit // 2], order[limit // 2:]
    picked = rng.choice(len(rest), size=limit - len(top), replace=False)
    chosen = np.concatenate([top, rest[picked]])
    weights = np.concatenate([np.ones(len(top)), np.full(len(picked), math.sqrt(len(rest) / len(picked)))])
    order = np.argsort(chosen)
    return positions[chosen[order]], weights[order]


def _picture_sample(albedo, normals, shaded, saturated, mask, shape, rng):
    """A seeded sample of the picture's usable pixels, of bounded size.

    Draws ``_PICTURE_SAMPLE`` pixel positions uniformly, and four times more
    (up to ``_PICTURE_SAMPLE_MAX``) while fewer than ``_PICTURE_USABLE`` of
    them are usable (inside ``mask``, known normal, finite): the statistics of
    the picture cost the same at any size, and a small object in a large
    frame still gets enough pixels. ``population`` estimates how many usable
    pixels the whole picture has."""
    population = shape[0] * shape[1]
    draw = min(_PICTURE_SAMPLE, population)
    while True:
        # (with replacement, unsorted: a repeat or two in thousands changes no statistic, and
        # sorting would cost more than the look-ups)
        idx = rng.integers(0, population, size=draw) if draw < population else np.arange(population)
        drawn = len(idx)
        if mask is not None:
            idx = idx[_at(mask, idx, shape)]
        sample = _gather(albedo, normals, shaded, saturated, idx, shape)
        usable = ~(sample["zero_normal"] | sample["nonfinite"])
        if usable.sum() >= _PICTURE_USABLE or draw >= min(_PICTURE_SAMPLE_MAX, population):
            break
        draw = min(draw * 4, _PICTURE_SAMPLE_MAX, population)
    sample = {k: v[usable] for k, v in sample.items()}
    # positions drawn, of which this share is usable
    sample["population"] = float(usable.sum()) / max(drawn, 1) * population
    return sample


def estimate_lighting(
    albedo,
    normals,
    shaded,
    highlight,
    midtone,
    *,
    saturated=None,
    mask=None,
    method: str = DEFAULT_METHOD,
    nonnegative_ambient: bool | None = None,
    robust: bool | None = None,
    shadows: bool | None = None,
    specular_color: bool = False,
    highlight_weight: float | None = None,
    ambient_prior: float | None = None,
    light_color: bool | None = None,
    warn: bool = True,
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
    highlight, midtone : (H, W) bool arrays or (N,) int arrays, or lists of them
        Pixels under the strokes: masks (:func:`stroke_masks`) or flat pixel
        indices ``row * W + col`` (:func:`stroke_pixels`). Pixels in both count
        as highlight; an empty highlight switches the specular term off. A list
        gives the strokes one by one (``stroke_pixels(light, shape,
        per_stroke=True)``): the fit uses their union and the warnings name the
        stroke (``light.highlight[0]``).
    saturated : (H, W) bool array, optional
        Clipped pixels (top code in any channel). Default: ``shaded >= 1`` in
        any channel, right for pictures decoded to [0, 1]. Read at the stroke
        pixels and the picture sample only.
    mask : (H, W) bool array, optional
        Where albedo and normals are known; stroke pixels outside it are not
        used, nor are the picture's. Default: every pixel.
    method : {"joint", "paper"}
        ``"joint"`` (default): robust joint fit of the full model over both
        strokes; ``"paper"``: the paper's two linear steps (module docstring).
    nonnegative_ambient : bool, optional
        Keep the ambient >= 0 (bounded least squares). Default: True for
        "joint", False for "paper" (as published).
    robust : bool, optional
        Down-weight midtone pixels that catch a shadow or a highlight
        ("paper": iterative trimming; "joint": soft-L1 loss). Default: True for
        "joint", False for "paper".
    shadows : bool, optional
        ("joint" only; default True) also fit the picture's pixels in attached
        shadow for the current light (``n.d < -0.2``, off the strokes, not
        clipped), where the model is ``rho a``: they measure the ambient. They
        come from a seeded picture sample of bounded size, and long strokes are
        fitted on a weighted seeded subsample: the cost does not grow with the
        picture or the brush.
    specular_color : bool
        Fit a per-channel specular colour (mean 1) instead of a white one.
    ambient_prior : float, optional
        ("joint" only; default 4) weight (times the midtone stroke's) of a
        prior pulling the ambient toward 0 where no shadow pixel measures it;
        0 switches it off (a noiseless render is then recovered exactly).
        Chosen on the DiLiGenT relighting benchmark (benchmarks/README.md).
    light_color : bool, optional
        ("joint" only) the light's colour per channel (:attr:`Lighting.color`,
        mean 1), fitted with direction and lobe held. None (default): kept only
        where it lowers the robust cost by more than two free parameters would
        by chance and tints by more than 2 % (else white, with the white fit's
        bits); True: always; False: white. Why, and the diagnostics
        ``light_color``: the module's docstring and docs/lighting.md.
    highlight_weight : float, optional
        ("joint" only; default 30) weight of a highlight-stroke pixel's
        residual against a midtone pixel's in the joint fit (its square in the
        cost). Large values let the lobe's position under the highlight stroke
        set the direction, which is robust to errors of the albedo buffer under
        the midtones; 1 weights every pixel alike.
    warn : bool
        Issue the confidence's warnings as :class:`RGBNWarpWarning` (they are
        in ``diagnostics["confidence"]`` either way).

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
        midtone stroke in shadow or off the object; a highlight stroke all
        saturated, without a highlight, or that puts the midtones in shadow
        when they alone show a light. The message names the stroke to redraw.
    """
    opts = _settings(method, nonnegative_ambient, robust, shadows, specular_color, highlight_weight,
                     ambient_prior, light_color)
    st = _prepare(opts, albedo, normals, shaded, highlight, midtone, saturated, mask)
    diag, hl, mid_fit = st.diag, st.hl, st.mid_fit
    hl_name = _hl_name(st.strokes.named, st.strokes.hl_strokes)
    if opts.method == "paper":
        fit = _fit_paper(mid_fit, hl, opts, diag, st.rng)
    else:
        pool = _shadow_pool(st.sample, st.known, st.hl_idx, st.mt_idx) if opts.shadows else None
        fit = _fit_joint(mid_fit, st.mid_w, hl, pool, opts, diag, st.rng, hl_name)
    _check_fit(fit, mid_fit, hl, opts, diag, hl_name)
    lighting = fit.lighting()
    _residual_diagnostics(lighting, fit, mid_fit, st.mid_keep, hl, opts, diag)
    lighting.diagnostics = diag
    hl_groups = _highlight_groups(st.pic, st.strokes, st.cover) if hl.any else None
    diag["confidence"] = _confidence.assess(
        lighting, mid_fit, hl_groups, st.cover,
        midtone_only=fit.midtone_only if opts.method == "joint" and hl.any else None, named=st.strokes.named)
    for text in diag["confidence"]["warnings"] if warn else ():
        warnings.warn(text, RGBNWarpWarning, stacklevel=2)
    return lighting


@dataclass
class _Stage:
    """The pixels an estimate fits, read and checked once: what its steps pass along."""

    pic: "_Picture"
    strokes: "_Strokes"
    cover: list          # confidence.coverage of every stroke, before the mask
    hl_idx: np.ndarray   # the strokes' pixels on the object
    mt_idx: np.ndarray
    diag: dict
    rng: np.random.Generator
    mid_keep: np.ndarray  # usable midtone pixels
    hl: "_Highlight"
    mid_fit: tuple        # (rho, n, I) of the fitted midtone subsample
    mid_w: np.ndarray     # and the residual weight of each
    sample: dict          # the picture sample
    known: np.ndarray     # its known, unclipped pixels


def _prepare(opts, albedo, normals, shaded, highlight, midtone, saturated, mask):
    """Check the inputs, gather the strokes' usable pixels and the picture sample; LightingError on a bad stroke."""
    pic, strokes = _read_inputs(albedo, normals, shaded, highlight, midtone, saturated, mask)
    # what each stroke covers, before the mask drops its pixels off the object
    cover = _coverage(pic.albedo, pic.normals, pic.shaded, pic.saturated, pic.mask, pic.shape,
                      strokes.hl_strokes, strokes.mt_strokes, strokes.named)
    if pic.mask is not None and len(strokes.mt_idx) and not _at(pic.mask, strokes.mt_idx, pic.shape).any():
        # (not "covers no pixel of the image": it does, only none of the object's)
        raise LightingError(f"midtone stroke: lies off the object (none of its {len(strokes.mt_idx)} pixels is "
                            "inside the mask of known pixels); redraw it on the object's lit, matte part")
    hl_idx, mt_idx = pic.on_object(strokes.hl_idx), pic.on_object(strokes.mt_idx)
    rng = np.random.default_rng(_SEED)
    diag = {"method": opts.method, "nonnegative_ambient": opts.nonneg, "robust": opts.robust,
            "shadows": opts.shadows, "specular_color": opts.specular_color, "midtone": {}, "highlight": {}}
    # Everything below reads the stroke pixels (and a bounded, seeded sample of the picture
    # for the two global statistics), never the whole picture: the cost does not grow with it.
    mid = pic.gather(mt_idx)
    hl = _Highlight(pic.gather(hl_idx))
    mid_keep = _usable_midtones(mid, mt_idx, hl_idx, diag)
    if hl.any:
        hl.select(diag)
    # long strokes (a large picture, a wide brush) are fitted on a bounded, seeded subsample,
    # each kept pixel weighted for the ones it stands for (sqrt of the count: residuals are weighted)
    mid_sel, mid_w = _stroke_sample(np.flatnonzero(mid_keep), None, _MAX_MIDTONE, rng)
    mid_fit = _take(mid, mid_sel)
    diag["midtone"]["fitted"] = int(len(mid_sel))
    sample = _picture_sample(pic.albedo, pic.normals, pic.shaded, pic.saturated, pic.mask, pic.shape, rng)
    known = _check_midtone_lit(sample, mid_fit, diag)
    return _Stage(pic, strokes, cover, hl_idx, mt_idx, diag, rng, mid_keep, hl, mid_fit, mid_w, sample, known)


@dataclass(frozen=True)
class _Settings:
    """The estimate's options, resolved to the method's defaults and checked."""

    method: str
    nonneg: bool
    robust: bool
    shadows: bool
    specular_color: bool
    hl_weight: float
    prior: float
    light_color: bool | None  # as given: None lets the data decide


def _settings(method, nonnegative_ambient, robust, shadows, specular_color, highlight_weight,
              ambient_prior, light_color):
    """Resolve the options of :func:`estimate_lighting` to the method's defaults; InputError if one is bad."""
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    nonneg = (method == "joint") if nonnegative_ambient is None else bool(nonnegative_ambient)
    robust = (method == "joint") if robust is None else bool(robust)
    shadows = (method == "joint") if shadows is None else bool(shadows)
    hl_weight = _HIGHLIGHT_WEIGHT if highlight_weight is None else highlight_weight
    prior = _AMBIENT_PRIOR if ambient_prior is None else ambient_prior
    try:
        prior = float(prior)
    except (TypeError, ValueError):
        raise InputError(f"ambient_prior must be a number >= 0, got {ambient_prior!r}") from None
    if not (math.isfinite(prior) and prior >= 0):
        raise InputError(f"ambient_prior must be a finite number >= 0, got {ambient_prior!r}")
    try:
        hl_weight = float(hl_weight)
    except (TypeError, ValueError):
        raise InputError(f"highlight_weight must be a number > 0, got {highlight_weight!r}") from None
    if not (math.isfinite(hl_weight) and hl_weight > 0):
        raise InputError(f"highlight_weight must be a finite number > 0, got {highlight_weight!r}")
    if highlight_weight is not None and method == "paper":
        raise InputError("highlight_weight needs method='joint'; the paper's estimator weights every pixel alike")
    if light_color is not None and not isinstance(light_color, (bool, np.bool_)):
        raise InputError(f"light_color must be None, True or False, got {light_color!r}")
    if light_color and method == "paper":
        raise InputError("light_color=True needs method='joint'; the paper's estimator has a white light")
    if shadows and method == "paper":
        raise InputError("shadows=True needs method='joint'; the paper's estimator uses the strokes only")
    return _Settings(method, nonneg, robust, shadows, bool(specular_color), hl_weight, prior, light_color)


@dataclass(frozen=True)
class _Picture:
    """The checked buffers; read at lists of pixels only."""

    albedo: np.ndarray
    normals: np.ndarray
    shaded: np.ndarray
    saturated: np.ndarray | None
    mask: np.ndarray | None
    shape: tuple

    def gather(self, idx):
        """:func:`_gather` of these buffers at the flat pixel indices ``idx``."""
        return _gather(self.albedo, self.normals, self.shaded, self.saturated, idx, self.shape)

    def on_object(self, idx):
        """The indices of ``idx`` inside the mask of known pixels (all without a mask)."""
        return idx if self.mask is None else idx[_at(self.mask, idx, self.shape)]


@dataclass(frozen=True)
class _Strokes:
    """The strokes as sorted unique flat indices: one by one, and the union of each kind."""

    hl_strokes: list
    mt_strokes: list
    named: bool  # given one by one, so that warnings name ``light.highlight[k]``
    hl_idx: np.ndarray
    mt_idx: np.ndarray


def _read_inputs(albedo, normals, shaded, highlight, midtone, saturated, mask):
    """Check the buffers and the strokes (in the order the errors are documented) and wrap them."""
    shaded = _image3(shaded, "shaded")
    shape = shaded.shape[:2]
    albedo = _image3(albedo, "albedo", shape)
    normals = _image3(normals, "normals", shape)
    hl_strokes, hl_named = _stroke_lists(highlight, "highlight", shape)
    mt_strokes, mt_named = _stroke_lists(midtone, "midtone", shape)
    strokes = _Strokes(hl_strokes, mt_strokes, hl_named and mt_named, _union(hl_strokes), _union(mt_strokes))
    if saturated is not None:
        saturated = _mask(saturated, "saturated", shape)
    if mask is not None:
        mask = _mask(mask, "mask", shape)
    return _Picture(albedo, normals, shaded, saturated, mask, shape), strokes


def _take(group, sel):
    """(rho, n, I) of a gathered group at the positions ``sel``."""
    return group["rho"][sel], group["n"][sel], group["I"][sel]


def _usable_midtones(mid, mt_idx, hl_idx, diag):
    """Which midtone pixels are fitted (not under the highlight stroke, not clipped); LightingError if too few."""
    mid_keep = _select(mid, [("under the highlight stroke", _in_sorted(mt_idx, hl_idx)),
                             ("saturated", mid["saturated"])], diag["midtone"])
    if len(mt_idx) == 0:
        raise LightingError("midtone stroke: covers no pixel of the image; draw it on a lit, matte area")
    if mid_keep.sum() < _MIN_MIDTONE:
        why = ", ".join(f"{v} {k}" for k, v in diag["midtone"]["excluded"].items()) or "none excluded"
        if mid["zero_normal"].all():
            raise LightingError(
                f"midtone stroke: lies off the object (none of its {len(mt_idx)} pixels has a known "
                "normal); redraw it on the object's lit, matte part"
            )
        raise LightingError(
            f"midtone stroke: too few usable pixels ({int(mid_keep.sum())} of {len(mt_idx)}; {why}); "
            f"need at least {_MIN_MIDTONE}: draw it longer on a lit, matte area"
        )
    return mid_keep


class _Highlight:
    """The highlight stroke's gathered pixels and which of them are usable, clipped or not."""

    def __init__(self, group):
        self.group = group
        self.any = len(group["index"]) > 0  # an empty highlight switches the specular term off
        self.valid = self.sat = self.unsat = None

    def select(self, diag):
        """Flag the usable pixels; LightingError when all usable ones are clipped. None usable
        (zero normals or albedo under every stroke: on the background of a picture without a
        mask) switches the specular term off, as strokes off the mask do: confidence warns,
        naming each stroke to redraw."""
        hl = self.group
        self.valid = _select(hl, [], diag["highlight"])
        if not self.valid.any():
            self.any = False
            return
        self.sat = self.valid & hl["saturated"]
        self.unsat = self.valid & ~hl["saturated"]
        if not self.unsat.any():
            raise LightingError(
                f"highlight stroke: every one of its {int(self.valid.sum())} usable pixels is saturated, so k_s and "
                "alpha cannot be measured; extend it past the clipped spot onto the glow around it"
            )
        diag["highlight"]["saturated"] = int(self.sat.sum())


def _check_midtone_lit(sample, mid_fit, diag):
    """LightingError when the midtones are far darker, for their albedo, than the picture's lit parts.

    Returns which pixels of the picture sample are known and unclipped (the shadow pool's candidates)."""
    rho_m, _, I_m = mid_fit
    known = ~(sample["zero_normal"] | sample["nonfinite"] | sample["saturated"])
    asum = sample["rho"].sum(-1)
    # (near-black albedo would make I / rho explode: compare pixels of ordinary albedo only)
    ratio_img = 0.0
    if known.any():
        lit_pool = known & (asum > max(1e-6, 0.1 * float(np.median(asum[known]))))
        if lit_pool.any():
            ratio_img = float(np.percentile(sample["I"][lit_pool].sum(-1) / asum[lit_pool], 95))
    diag["picture_sample"] = {"pixels": int(len(asum)), "usable": int(known.sum()), "seed": _SEED}
    ratio_mid = float(np.median(I_m.sum(-1) / np.maximum(rho_m.sum(-1), 1e-12)))
    diag["midtone"]["relative_brightness"] = ratio_mid / ratio_img if ratio_img > 0 else None
    if ratio_img > 0 and ratio_mid < 0.1 * ratio_img:
        raise LightingError(
            f"midtone stroke: lies in shadow (its pixels are {100 * ratio_mid / ratio_img:.0f}% as bright, for their "
            "albedo, as the lit parts of the picture); redraw it on an area the light reaches"
        )
    return known


@dataclass
class _Fit:
    """What either estimator found; ``keep`` marks the midtone pixels its trimming kept."""

    a: np.ndarray
    intensity: float
    direction: np.ndarray
    ks: float
    alpha: float
    colour: np.ndarray | None
    light_colour: np.ndarray | None
    keep: np.ndarray
    midtone_only: tuple | None = None  # ("joint" with a highlight) the midtones' own estimate

    def lighting(self):
        """The fitted :class:`Lighting`, without diagnostics (a negative k_s clipped to 0)."""
        return Lighting(ambient=self.a, direction=self.direction, intensity=self.intensity,
                        specular=max(self.ks, 0.0), shininess=self.alpha, specular_color=self.colour,
                        diagnostics=None, color=self.light_colour)


def _fit_paper(mid_fit, hl, opts, diag, rng):
    """The paper's two linear steps, on every stroke pixel up to the bound, equally weighted."""
    hl_fit = None
    if hl.any:
        hl_sel, _ = _stroke_sample(np.flatnonzero(hl.unsat), None, _MAX_HIGHLIGHT, rng)
        hl_fit = _take(hl.group, hl_sel)
    a, intensity, direction, ks, alpha, colour, keep = _estimate_paper(
        *mid_fit, hl_fit, opts.nonneg, opts.robust, opts.specular_color, diag)
    diag["light_color"] = {"mode": "white", "kept": False, "why": "the paper's estimator has a white light"}
    return _Fit(a, intensity, direction, ks, alpha, colour, None, keep)


def _shadow_pool(sample, known, hl_idx, mt_idx):
    """The picture sample's pixels off the strokes that may lie in attached shadow, and their weight."""
    in_strokes = _in_sorted(sample["index"], hl_idx) | _in_sorted(sample["index"], mt_idx)
    ok = known & ~in_strokes & (sample["rho"].min(-1) > 0.02)
    pool = (sample["rho"][ok], sample["n"][ok], sample["I"][ok])
    # the sample stands for this many pool pixels of the picture (the old, whole-picture
    # pool was capped at 20000): the shadow group keeps that weight whatever its size
    pool_total = float(ok.mean()) * float(sample["population"])
    return pool, min(pool_total, 20000.0) / max(int(ok.sum()), 1)


def _fit_joint(mid_fit, mid_w, hl, pool, opts, diag, rng, hl_name):
    """The joint estimator; with a highlight, also on the midtones alone, which must see a light too."""
    hl_data = None
    hl_w = 1.0
    if hl.any:
        valid = np.flatnonzero(hl.valid)
        g = hl.group
        # the brightest pixels (relative to the albedo) hold the lobe: keep all of them
        e = g["I"][valid].sum(-1) / np.maximum(g["rho"][valid].sum(-1), 1e-12)
        hl_sel, hl_w = _stroke_sample(valid, e, _MAX_HIGHLIGHT, rng)
        hl_data = _take(g, hl_sel) + (g["saturated"][hl_sel], hl.unsat[hl_sel])
        diag["highlight"]["fitted"] = int(len(hl_sel))
    a, intensity, direction, ks, alpha, colour, light_colour = _estimate_joint(
        mid_fit, hl_data, pool, opts.nonneg, opts.robust, opts.specular_color, diag,
        highlight_weight=opts.hl_weight, group_weights=(mid_w, hl_w, opts.prior), light_color=opts.light_color)
    fit = _Fit(a, intensity, direction, ks, alpha, colour, light_colour, np.ones(len(mid_fit[0]), dtype=bool))
    if hl_data is not None:
        # the same estimator on the midtones alone: whether the highlight agrees with them
        fit.midtone_only = _midtone_only(mid_fit, pool, opts.nonneg, opts.robust, mid_w, opts.prior,
                                         opts.light_color)
        lit = intensity > 0 and float(((mid_fit[1] @ direction) > 0.02).mean()) >= 0.5
        if not lit and fit.midtone_only[0] is not None:
            az, el = fit.midtone_only[0].azimuth_elevation
            raise LightingError(
                f"{hl_name}: contradicts the midtone strokes: with it the fitted light "
                f"leaves the midtones in shadow, while they alone show a light at azimuth {az:.0f} deg, "
                f"elevation {el:.0f} deg; redraw the highlight on the object's brightest glossy spot (where "
                "the light mirrors toward the viewer), or remove it")
    return fit


def _check_fit(fit, mid_fit, hl, opts, diag, hl_name):
    """LightingError when the fitted light shows no shading, leaves the midtones dark, or peaks off the stroke."""
    if not fit.intensity > 0:
        raise LightingError(
            "midtone stroke: shows no shading from a light (fitted intensity is 0): it lies in shadow or on a "
            "flat area; redraw it on a lit area whose brightness varies"
        )
    # a midtone stroke that the fitted light does not reach is in shadow
    facing = (mid_fit[1] @ fit.direction) > 0.02
    diag["midtone"]["facing_light"] = int(facing.sum())
    # (the paper's unconstrained light may point anywhere; only the joint fit's verdict is trusted)
    if opts.method == "joint" and facing.mean() < 0.5:
        raise LightingError(
            f"midtone stroke: {int((~facing).sum())} of its {len(facing)} usable pixels face away from the estimated "
            "light (it lies in shadow); redraw it on an area the light reaches"
        )
    if hl.any and opts.method == "joint":
        # a lobe fitted beside the stroke, peaking where none of its pixels is: a new light shows it
        # as a spot up to 1e135 times brighter than white (DiLiGenT, highlight strokes moved 10 px)
        top = float(np.max(hl.group["I"][hl.valid])) if hl.valid.any() else 0.0
        peak = float(fit.ks) * fit.intensity * (1.0 if fit.colour is None else float(np.max(fit.colour)))
        if not (math.isfinite(peak) and peak <= _confidence.LOBE_PEAK_ABSURD * max(top, 1e-12)):
            raise LightingError(
                f"{hl_name}: the fitted highlight peaks outside it, far brighter than any "
                "pixel under it (its k_s is {:.3g}); redraw the stroke across the whole glossy spot, its "
                "brightest pixels included".format(fit.ks))


def _residual_diagnostics(lighting, fit, mid_fit, mid_keep, hl, opts, diag):
    """Pixels used and residual RMS per stroke (and overall) of the fitted model, into ``diag``."""
    rho_m, n_m, I_m = mid_fit
    l = fit.intensity * fit.direction
    keep = fit.keep
    K = lighting.params()[10:13]
    res_m = _model(rho_m, n_m, fit.a, l, K, fit.alpha, fit.light_colour) - I_m
    # (the fitted pixels stand for every usable one; the trimming's share applies to all of them)
    diag["midtone"]["used"] = int(mid_keep.sum()) if keep.all() else int(round(keep.mean() * mid_keep.sum()))
    diag["midtone"]["residual_rms"] = float(np.sqrt((res_m[keep] ** 2).mean()))
    if hl.any:
        rho_h, n_h, I_h = _take(hl.group, hl.unsat)
        res_h = _model(rho_h, n_h, fit.a, l, K, fit.alpha, fit.light_colour) - I_h
        diag["highlight"]["used"] = int(hl.unsat.sum()) + (int(hl.sat.sum()) if opts.method == "joint" else 0)
        diag["highlight"]["residual_rms"] = float(np.sqrt((res_h**2).mean()))
    else:
        diag["highlight"]["used"] = 0
    all_res = res_m[keep].ravel() if not hl.any else np.concatenate([res_m[keep].ravel(), res_h.ravel()])
    diag["residual_rms"] = float(np.sqrt((all_res**2).mean()))
    if hl.any and fit.alpha >= 0.999 * _ALPHA_RANGE[1]:
        diag["highlight"]["note"] = f"shininess reached its upper bound {_ALPHA_RANGE[1]:g}: the lobe is sharper"
    diag["pixels_used"] = diag["midtone"]["used"] + diag["highlight"]["used"]


def _highlight_groups(pic, strokes, cover):
    """Each highlight stroke's usable pixels (all of them: the confidence checks look for the lobe's peak)."""
    hl_groups = []
    for c, idx in zip([c for c in cover if "highlight" in c["stroke"]], strokes.hl_strokes):
        g = pic.gather(pic.on_object(idx))
        ok = ~(g["zero_normal"] | g["nonfinite"] | g["zero_albedo"])
        if ok.any():
            hl_groups.append((g["rho"][ok], g["n"][ok], g["I"][ok], g["saturated"][ok]))
        elif c["known"]:
            hl_groups.append((np.zeros((0, 3)),) * 3 + (np.zeros(0, bool),))
    return hl_groups


def _stroke_lists(pixels, name, shape):
    """The strokes of one kind as a list of sorted unique flat index arrays, and whether they
    were given one by one (a list or tuple of masks / index arrays) rather than as one set."""
    if isinstance(pixels, (list, tuple)) and all(np.ndim(p) >= 1 for p in pixels):
        # (an empty list: no stroke of this kind, the same as an empty index array)
        return [_pixel_list(p, f"{name}[{k}]", shape) for k, p in enumerate(pixels)], True
    return [_pixel_list(pixels, name, shape)], False


def _union(strokes):
    """The sorted unique union of some strokes' flat indices."""
    if len(strokes) == 1:
        return strokes[0]
    return _unique_ints(np.concatenate(strokes)) if strokes else np.zeros(0, np.int64)


def _hl_name(named, hl_strokes):
    """How a warning names the highlight stroke(s)."""
    if named and len(hl_strokes) == 1:
        return "light.highlight[0]"
    return "the highlight stroke"


def _coverage(albedo, normals, shaded, saturated, mask, shape, hl_strokes, mt_strokes, named):
    """:func:`confidence.coverage` of every stroke (highlights first), read at its pixels only."""
    def usable(idx):
        g = _gather(albedo, normals, shaded, saturated, idx, shape)
        ok = ~(g["zero_normal"] | g["nonfinite"] | g["zero_albedo"])
        return ok & _at(mask, idx, shape) if mask is not None else ok

    def clipped(idx):
        return _gather(albedo, normals, shaded, saturated, idx, shape)["saturated"]

    names, strokes = [], []
    for kind, lists in (("highlight", hl_strokes), ("midtone", mt_strokes)):
        for k, idx in enumerate(lists):
            if not len(idx) and not named:
                continue
            names.append(f"light.{kind}[{k}]" if named else f"light.{kind}")
            strokes.append(idx)
    return _confidence.coverage(names, strokes, usable, clipped)


def _midtone_only(mid, pool, nonneg, robust, mid_w, prior, light_color):
    """(Lighting or None, why) of the joint estimator on the midtone pixels alone."""
    scratch = {"midtone": {}, "highlight": {}}
    a, intensity, d, _, _, _, colour = _estimate_joint(mid, None, pool, nonneg, robust, False, scratch,
                                                       group_weights=(mid_w, 1.0, prior),
                                                       light_color=light_color)
    if not intensity > 0:
        return None, "the midtones alone show no light"
    if float(((mid[1] @ d) > 0.02).mean()) < 0.5:
        return None, "the midtones alone put themselves in shadow"
    return Lighting(ambient=a, direction=d, intensity=intensity, color=colour), None
