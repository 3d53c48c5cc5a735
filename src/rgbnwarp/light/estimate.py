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

__all__ = ["estimate_lighting", "METHODS", "DEFAULT_METHOD"]

import math
import warnings

import numpy as np

from ..errors import InputError, LightingError, RGBNWarpWarning
from . import _kernels
from . import confidence as _confidence
from .model import _VIEW, Lighting, _image3, _mask, _model
from .strokes import _unique_ints


METHODS = ("joint", "paper")
DEFAULT_METHOD = "joint"
_MIN_MIDTONE = 8  # pixels: six unknowns need well more than six equations' worth of pixels
_MIN_HIGHLIGHT = 3  # pixels: k_s and alpha need two, plus one to see a trend
_ALPHA_RANGE = (1.0, 5000.0)


# -- estimation -------------------------------------------------------------------


def _angle_deg(u, v):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v)))))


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
               weights=None, fixed_direction=False, ambient_hi=None, colour=None):
    """Robust non-linear least squares of the full model over the given pixel groups.

    groups: list of (rho, n, I, censored) with censored (N,) bool: saturated
    pixels whose residual is one-sided (the true value is at least the clipped
    one, so only a model below it is an error). ``K0=None`` fits no specular
    term. The robust scale is taken from the first ``n_scale`` pixels (the
    strokes; attached-shadow pixels fit almost exactly and would shrink it).
    ``weights`` (N,) multiply each pixel's residuals (and Jacobian rows);
    ``fixed_direction`` keeps d at d0 and fits the other parameters only;
    ``ambient_hi`` (3,) bounds the ambient from above (default: unbounded);
    ``colour`` (3,): the light's colour, held, on the direct term (None: white).
    The direction is parametrised in the tangent plane of ``d0`` (no pole).
    Solved by the compiled bounded Levenberg–Marquardt ``_kernels.joint_lm_kernel``
    (its SciPy ``least_squares`` twin is ``tests/naive.py: joint_fit``).
    Returns (a, i, d, K, alpha, info)."""

    e1, e2 = _tangent_basis(d0)
    rho = np.ascontiguousarray(np.vstack([g[0] for g in groups]), dtype=np.float64)
    n = np.ascontiguousarray(np.vstack([g[1] for g in groups]), dtype=np.float64)
    I = np.ascontiguousarray(np.vstack([g[2] for g in groups]), dtype=np.float64)
    cens = np.concatenate([g[3] for g in groups]).astype(np.uint8)
    wts = np.ones(len(rho)) if weights is None else np.ascontiguousarray(weights, dtype=np.float64)
    specular = K0 is not None
    nK = (3 if per_channel else 1) if specular else 0
    d0 = np.asarray(d0, dtype=np.float64)
    col = np.ones(3) if colour is None else np.ascontiguousarray(colour, dtype=np.float64)

    def unpack(x):
        d = d0 + x[4] * e1 + x[5] * e2
        d = d / np.linalg.norm(d)
        K = x[6 : 6 + nK] if specular else np.zeros(1)
        alpha = math.exp(x[6 + nK]) if specular else 1.0
        return x[0:3], x[3], d, K, alpha

    x0 = [np.asarray(a0, float), [i0, 0.0, 0.0]]
    # a fixed direction keeps its tangent-plane offsets at 0 (lo = hi): d stays d0
    step = 0.0 if fixed_direction else np.inf
    lo = [np.zeros(3) if nonnegative else np.full(3, -np.inf), [0.0, -step, -step]]
    hi = [np.full(3, np.inf) if ambient_hi is None else np.asarray(ambient_hi, float), [np.inf, step, step]]
    if specular:
        K0 = np.atleast_1d(np.asarray(K0, float))
        x0 += [K0[:3] if per_channel else [float(K0.mean())], [math.log(alpha0)]]
        lo += [np.zeros(nK), [math.log(_ALPHA_RANGE[0])]]
        hi += [np.full(nK, np.inf), [math.log(_ALPHA_RANGE[1])]]
    x0, lo, hi = (np.concatenate(v).astype(float) for v in (x0, lo, hi))
    x0 = np.minimum(np.maximum(x0, lo), hi)
    P = len(x0)
    r = np.empty(3 * len(rho))
    J = np.empty((3 * len(rho), P))
    info_arr = np.zeros(4)

    def solve(x, scale):
        x = x.copy()
        _kernels.joint_lm_kernel(rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, x, lo, hi, scale,
                                 200, 1e-11, r, J, info_arr)
        return x, r.copy(), info_arr.copy()

    if robust:
        # soft-L1 with a scale of three robust sigmas of the stroke residuals: pass 1 takes
        # the scale from the starting point, pass 2 from pass 1's fit
        rows = 3 * (len(rho) if n_scale is None else n_scale)
        floor = 1e-3 * float(np.median(np.abs(I[: rows // 3]))) + 1e-12
        _kernels._joint_eval(x0, rho, n, I, cens, wts, d0, e1, e2, nK, specular, col, r, J, False)
        f_scale = max(3.0 * 1.4826 * float(np.median(np.abs(r[:rows]))), floor)
        x, fun, info1 = solve(x0, f_scale)
        f_scale = max(3.0 * 1.4826 * float(np.median(np.abs(fun[:rows]))), floor)
        x, fun, info2 = solve(x, f_scale)
        loss, nfev = "soft_l1", int(info1[1] + info2[1])
    else:
        x, fun, info2 = solve(x0, 0.0)
        loss, f_scale, nfev = "linear", 1.0, int(info2[1])
    a, i, d, K, alpha = unpack(x)
    return a, float(i), d, K, alpha, {"loss": loss, "f_scale": f_scale, "evaluations": nfev,
                                      "cost": float(info2[0]), "converged": bool(info2[3] > 0)}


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
        indices ``row * W + col`` (:func:`stroke_pixels`, which costs what the
        strokes cost, not what the picture does). Pixels in both count as
        highlight. An empty highlight switches the specular term off. A list
        (or tuple) of masks or index arrays gives the strokes one by one
        (``stroke_pixels(light, shape, per_stroke=True)``): the fit uses their
        union, the same estimate, and the confidence's warnings name the
        stroke (``light.highlight[0]``).
    saturated : (H, W) bool array, optional
        Clipped pixels (top code in any channel). Default: ``shaded >= 1`` in
        any channel, right for pictures decoded to [0, 1]. Read at the stroke
        pixels and the picture sample only.
    mask : (H, W) bool array, optional
        Where albedo and normals are known; stroke pixels outside it are not
        used, nor are the picture's. Default: every pixel.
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
        light. Ignored when no such pixel exists. They come from a seeded
        sample of the picture of bounded size (as does the brightness of its
        lit parts, against which a midtone stroke in shadow is told), and
        strokes longer than a few hundred pixels are fitted on a seeded
        subsample weighted for the pixels it stands for, so the cost of an
        estimate does not grow with the picture or the brush.
    specular_color : bool
        Fit a per-channel specular colour (mean 1) instead of a white one.
    ambient_prior : float, optional
        ("joint" only; default 4) where no attached-shadow pixel measures the
        ambient (a light near the view), the midtones alone trade ambient
        against intensity and tend to inflate the ambient: a prior pulls it
        toward 0 with this weight (times the midtone stroke's). 0 switches it
        off (a noiseless render is then recovered exactly; with it, the
        ambient is biased low when no shadow is in sight). Chosen on the
        DiLiGenT relighting benchmark (1 and 4 tried; benchmarks/README.md).
    light_color : bool, optional
        ("joint" only) the light's colour per channel (:attr:`Lighting.color`, mean 1):
        fitted with the direction, the lobe and the shininess of the last fit held, as
        per-channel ambient and intensity by robust least squares (the ambient's bounds,
        ceiling included, per channel). None (default): kept only where the data ask for
        it -- it lowers the fit's robust cost by more than two extra parameters would by
        chance (the chi-square quantile with 2 degrees of freedom at 1e-3, 13.8, times the
        strokes' robust residual variance) and a channel departs from the mean by at least
        2 % (the data see the product of albedo and light colour, and a smaller tint is within
        an albedo buffer's colour balance); otherwise white (None) with the
        white fit's parameters unchanged, so a white render keeps its bits. True: always
        fitted and kept; False: white. Diagnostics ``light_color``: the fitted colour, the
        decision and why.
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
        midtone stroke in shadow, or off the object; a highlight stroke whose
        pixels are all saturated, that shows no highlight, or that puts the
        midtones in shadow when they alone show a light. The message says
        which stroke to redraw and why.
    """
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

    shaded = _image3(shaded, "shaded")
    shape = shaded.shape[:2]
    albedo = _image3(albedo, "albedo", shape)
    normals = _image3(normals, "normals", shape)
    hl_strokes, hl_named = _stroke_lists(highlight, "highlight", shape)
    mt_strokes, mt_named = _stroke_lists(midtone, "midtone", shape)
    named = hl_named and mt_named
    hl_idx, mt_idx = _union(hl_strokes), _union(mt_strokes)
    if saturated is not None:
        saturated = _mask(saturated, "saturated", shape)
    if mask is not None:
        mask = _mask(mask, "mask", shape)
    # what each stroke covers, before the mask drops its pixels off the object
    cover = _coverage(albedo, normals, shaded, saturated, mask, shape, hl_strokes, mt_strokes, named)
    if mask is not None and len(mt_idx) and not _at(mask, mt_idx, shape).any():
        # (not "covers no pixel of the image": it does, only none of the object's)
        raise LightingError(f"midtone stroke: lies off the object (none of its {len(mt_idx)} pixels is inside "
                            "the mask of known pixels); redraw it on the object's lit, matte part")
    if mask is not None:
        hl_idx = hl_idx[_at(mask, hl_idx, shape)]
        mt_idx = mt_idx[_at(mask, mt_idx, shape)]
    rng = np.random.default_rng(_SEED)

    diag = {"method": method, "nonnegative_ambient": nonneg, "robust": robust, "shadows": shadows,
            "specular_color": bool(specular_color), "midtone": {}, "highlight": {}}

    # Everything below reads the stroke pixels (and a bounded, seeded sample of the picture
    # for the two global statistics), never the whole picture: the cost does not grow with it.
    mid = _gather(albedo, normals, shaded, saturated, mt_idx, shape)
    hl = _gather(albedo, normals, shaded, saturated, hl_idx, shape)
    # midtones: drop what the highlight stroke covers, and clipped pixels
    mid_keep = _select(mid, [("under the highlight stroke", _in_sorted(mt_idx, hl_idx)),
                             ("saturated", mid["saturated"])], diag["midtone"])
    if len(mt_idx) == 0:
        raise LightingError("midtone stroke: covers no pixel of the image; draw it on a lit, matte area")
    if mid_keep.sum() < _MIN_MIDTONE:
        why = ", ".join(f"{v} {k}" for k, v in diag["midtone"]["excluded"].items()) or "none excluded"
        if mid["zero_normal"].all():
            raise LightingError(
                f"midtone stroke: all {len(mt_idx)} pixels under it have zero (unknown) normals; "
                "redraw it on the object, where the normal map is known"
            )
        raise LightingError(
            f"midtone stroke: too few usable pixels ({int(mid_keep.sum())} of {len(mt_idx)}; {why}); "
            f"need at least {_MIN_MIDTONE}: draw it longer on a lit, matte area"
        )

    hl_any = len(hl_idx) > 0
    if hl_any:
        hl_valid = _select(hl, [], diag["highlight"])
        if not hl_valid.any():
            raise LightingError(
                f"highlight stroke: all {len(hl_idx)} pixels under it have zero (unknown) normals "
                "or zero albedo; redraw it on the object's glossy spot"
            )
        hl_sat = hl_valid & hl["saturated"]
        hl_unsat = hl_valid & ~hl["saturated"]
        if not hl_unsat.any():
            raise LightingError(
                f"highlight stroke: every one of its {int(hl_valid.sum())} usable pixels is saturated, so k_s and "
                "alpha cannot be measured; extend it past the clipped spot onto the glow around it"
            )
        diag["highlight"]["saturated"] = int(hl_sat.sum())

    # long strokes (a large picture, a wide brush) are fitted on a bounded, seeded subsample,
    # each kept pixel weighted for the ones it stands for (sqrt of the count: residuals are weighted)
    mid_sel, mid_w = _stroke_sample(np.flatnonzero(mid_keep), None, _MAX_MIDTONE, rng)
    rho_m, n_m, I_m = mid["rho"][mid_sel], mid["n"][mid_sel], mid["I"][mid_sel]
    diag["midtone"]["fitted"] = int(len(mid_sel))
    # a midtone stroke far darker (relative to its albedo) than the lit parts of the picture is in shadow
    sample = _picture_sample(albedo, normals, shaded, saturated, mask, shape, rng)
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

    def take(group, sel):
        return group["rho"][sel], group["n"][sel], group["I"][sel]

    midtone_only = None
    if method == "paper":
        # the paper's linear steps use every stroke pixel (up to the bound), equally weighted
        hl_fit = None
        if hl_any:
            hl_sel, _ = _stroke_sample(np.flatnonzero(hl_unsat), None, _MAX_HIGHLIGHT, rng)
            hl_fit = take(hl, hl_sel)
        a, intensity, direction, ks, alpha, colour, keep = _estimate_paper(
            rho_m, n_m, I_m, hl_fit, nonneg, robust, specular_color, diag)
        light_colour = None
        diag["light_color"] = {"mode": "white", "kept": False, "why": "the paper's estimator has a white light"}
    else:
        pool = None
        if shadows:
            in_strokes = _in_sorted(sample["index"], hl_idx) | _in_sorted(sample["index"], mt_idx)
            ok = known & ~in_strokes & (sample["rho"].min(-1) > 0.02)
            pool = (sample["rho"][ok], sample["n"][ok], sample["I"][ok])
            # the sample stands for this many pool pixels of the picture (the old, whole-picture
            # pool was capped at 20000): the shadow group keeps that weight whatever its size
            pool_total = float(ok.mean()) * float(sample["population"])
            pool = (pool, min(pool_total, 20000.0) / max(int(ok.sum()), 1))
        hl_data = None
        hl_w = 1.0
        if hl_any:
            valid = np.flatnonzero(hl_valid)
            # the brightest pixels (relative to the albedo) hold the lobe: keep all of them
            e = hl["I"][valid].sum(-1) / np.maximum(hl["rho"][valid].sum(-1), 1e-12)
            hl_sel, hl_w = _stroke_sample(valid, e, _MAX_HIGHLIGHT, rng)
            rho_h, n_h, I_h = take(hl, hl_sel)
            hl_data = (rho_h, n_h, I_h, hl["saturated"][hl_sel], hl_unsat[hl_sel])
            diag["highlight"]["fitted"] = int(len(hl_sel))
        a, intensity, direction, ks, alpha, colour, light_colour = _estimate_joint(
            (rho_m, n_m, I_m), hl_data, pool, nonneg, robust, specular_color, diag, highlight_weight=hl_weight,
            group_weights=(mid_w, hl_w, prior), light_color=light_color)
        keep = np.ones(len(rho_m), dtype=bool)
        if hl_data is not None:
            # the same estimator on the midtones alone: whether the highlight agrees with them
            midtone_only = _midtone_only((rho_m, n_m, I_m), pool, nonneg, robust, mid_w, prior, light_color)
            lit = intensity > 0 and float(((n_m @ direction) > 0.02).mean()) >= 0.5
            if not lit and midtone_only[0] is not None:
                alone = midtone_only[0]
                az, el = alone.azimuth_elevation
                raise LightingError(
                    f"{_hl_name(named, hl_strokes)}: contradicts the midtone strokes: with it the fitted light "
                    f"leaves the midtones in shadow, while they alone show a light at azimuth {az:.0f} deg, "
                    f"elevation {el:.0f} deg; redraw the highlight on the object's brightest glossy spot (where "
                    "the light mirrors toward the viewer), or remove it")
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

    if hl_any and method == "joint":
        # a lobe fitted beside the stroke, peaking where none of its pixels is: a new light shows it
        # as a spot up to 1e135 times brighter than white (DiLiGenT, highlight strokes moved 10 px)
        top = float(np.max(hl["I"][hl_valid])) if hl_valid.any() else 0.0
        peak = float(ks) * intensity * (1.0 if colour is None else float(np.max(colour)))
        if not (math.isfinite(peak) and peak <= _confidence.LOBE_PEAK_ABSURD * max(top, 1e-12)):
            raise LightingError(
                f"{_hl_name(named, hl_strokes)}: the fitted highlight peaks outside it, far brighter than any "
                "pixel under it (its k_s is {:.3g}); redraw the stroke across the whole glossy spot, its "
                "brightest pixels included".format(ks))
    lighting = Lighting(ambient=a, direction=direction, intensity=intensity, specular=max(ks, 0.0),
                        shininess=alpha, specular_color=colour, diagnostics=None, color=light_colour)
    K = lighting.params()[10:13]
    res_m = _model(rho_m, n_m, a, l, K, alpha, light_colour) - I_m
    # (the fitted pixels stand for every usable one; the trimming's share applies to all of them)
    diag["midtone"]["used"] = int(mid_keep.sum()) if keep.all() else int(round(keep.mean() * mid_keep.sum()))
    diag["midtone"]["residual_rms"] = float(np.sqrt((res_m[keep] ** 2).mean()))
    if hl_any:
        rho_h, n_h, I_h = take(hl, hl_unsat)
        res_h = _model(rho_h, n_h, a, l, K, alpha, light_colour) - I_h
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
    hl_groups = None
    if hl_any:
        # each highlight stroke's usable pixels (all of them: the checks look for the lobe's peak)
        hl_groups = []
        for c, idx in zip([c for c in cover if "highlight" in c["stroke"]], hl_strokes):
            if mask is not None:
                idx = idx[_at(mask, idx, shape)]
            g = _gather(albedo, normals, shaded, saturated, idx, shape)
            ok = ~(g["zero_normal"] | g["nonfinite"] | g["zero_albedo"])
            if ok.any():
                hl_groups.append((g["rho"][ok], g["n"][ok], g["I"][ok], g["saturated"][ok]))
            elif c["known"]:
                hl_groups.append((np.zeros((0, 3)),) * 3 + (np.zeros(0, bool),))
    diag["confidence"] = _confidence.assess(
        lighting, (rho_m, n_m, I_m), hl_groups, cover,
        midtone_only=midtone_only if method == "joint" and hl_any else None, named=named)
    if warn:
        for text in diag["confidence"]["warnings"]:
            warnings.warn(text, RGBNWarpWarning, stacklevel=2)
    return lighting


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


def _attached_shadows(pool, d):
    """The picture sample's attached shadows for the light direction ``d`` (``n.d`` below
    _SHADOW_COS), or None when too few: ((rho, n, I) subsampled to _MAX_SHADOW, their residual
    weights -- the group weighs what up to _SHADOW_EQUIV picture pixels would -- and (rho, I)
    of every selected pixel, for the ambient's ceiling). ``pool``: ((rho, n, I), pixels of the
    picture each sample pixel stands for) or None."""
    if pool is None:
        return None
    (p_rho, p_n, p_I), stands_for = pool
    sel = (p_n @ d) < _SHADOW_COS
    if not (sel.sum() >= 10 and sel.sum() * stands_for >= 30):
        return None
    shadow = _subsample((p_rho[sel], p_n[sel], p_I[sel]), _MAX_SHADOW)
    equiv = min(float(sel.sum()) * stands_for, _SHADOW_EQUIV)
    weights = np.full(len(shadow[0]), math.sqrt(max(equiv, 1.0) / len(shadow[0])))
    return shadow, weights, (p_rho[sel], p_I[sel])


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
# the ambient's ceiling: this quantile of I / rho over the attached shadows. A uniform ambient lights
# every shadowed pixel; light that some shadows show and others do not is local (interreflection,
# normal errors at the silhouette), and a new light does not carry it: the lower quartile is what
# they share (DiLiGenT relighting over 55 degrees, cat: median 1.06x the oracle, quartile 0.97x).
_SHADOW_AMBIENT_Q = 0.25
_MAX_SHADOW = 256  # attached-shadow pixels fitted at most, weighted to stand for up to _SHADOW_EQUIV
_SHADOW_EQUIV = 1500
_AMBIENT_PRIOR = 4.0  # weight of the ambient's prior (toward 0) against the midtone stroke's
# residual weight of a highlight-stroke pixel against a midtone pixel (cost weight: its square).
# The midtone equations carry the albedo buffer's own errors (baked-in shading, interreflection),
# which do not average out over more pixels; the lobe's position under the highlight stroke pins
# h = normalize(d + v). Weighted equally per pixel, the 4-15x more numerous midtone pixels decide
# the direction; weighted 30x, the highlight does and the midtones set ambient and intensity.
# Chosen from a scan over the DiLiGenT benchmark (3, 10, 20, 30, 50, 100); see benchmarks/README.md.
_HIGHLIGHT_WEIGHT = 30.0


def _estimate_joint(mid, hl, pool, nonneg, robust, specular_color, diag, highlight_weight=1.0,
                    group_weights=(1.0, 1.0), light_color=None):
    """Default estimator: highlight cue and midtone least squares as starting
    directions, each refined by the robust joint fit (midtones + highlight +
    attached-shadow pixels for the ambient) with the highlight's residuals
    weighted ``highlight_weight``; the start whose fit explains the strokes
    best wins, and its direction is kept for a last unweighted fit of ambient,
    intensity and lobe. ``group_weights`` (midtone, highlight): per-pixel
    residual weights of subsampled strokes (scalars or arrays); ``pool`` is
    ((rho, n, I), pixels of the picture each pool pixel stands for) or None. ``light_color``:
    :func:`_light_colour` on the last fit (None: where the data ask for it, True: always,
    False: white); unless False, the colour before any lobe (:func:`_colour_start`) may also
    be held from the start (module notes). Returns (a, i, d, k_s, alpha, specular colour,
    light colour)."""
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
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None, None
    refit = hl is not None and highlight_weight != 1.0

    def white_or_held(colour):
        """The fits that choose direction and lobe, the light's colour held (None: white)."""
        # one round from every start; the best one is refined with its shadows re-selected. The
        # ambient's ceiling enters the last fit only, where the direction is fixed: there it stops the
        # ambient trading against the light; in the direction fits it moved the direction instead
        # (cat 068: 4.2 -> 8.8 degrees)
        best = None
        for name, d0 in starts:
            fit = _joint_rounds(mid, hl, pool, d0, nonneg, robust, specular_color, rounds=1,
                                highlight_weight=highlight_weight, group_weights=group_weights,
                                cap_ambient=not refit, colour=colour)
            if fit is None:
                continue
            if best is None or fit["score"] < best["score"]:
                best = dict(fit, start=name)
        if best is not None:
            refined = _joint_rounds(mid, hl, pool, best["params"][2], nonneg, robust, specular_color, rounds=2,
                                    highlight_weight=highlight_weight, group_weights=group_weights,
                                    cap_ambient=not refit, colour=colour)
            if refined is not None:
                best = dict(refined, start=best["start"])
        if best is not None and refit:
            # the weighted fit sets the direction; with it fixed, ambient, intensity and lobe are fitted
            # again with every pixel weighted alike, so that the midtones (not the few highlight pixels)
            # set the ambient and the intensity
            even = _joint_rounds(mid, hl, pool, best["params"][2], nonneg, robust, specular_color, rounds=1,
                                 fixed_direction=True, group_weights=group_weights, colour=colour)
            if even is not None:
                best = dict(even, start=best["start"])
        return best

    def refits(best, a, intensity, light_colour, record):
        """A kept colour: direction and lobe fitted again with it held, then the colour again."""
        # the white fit's direction and lobe leaned to make up for the colour: fitted again with
        # it held (as the white ones were, from the white fit's values), then the colour again
        for k in range(_COLOUR_REFITS):
            start = best
            init = (a, intensity, best["params"][3], best["params"][4])
            d = best["params"][2]
            if refit:
                lean = _joint_rounds(mid, hl, pool, d, nonneg, robust, specular_color, rounds=1,
                                     highlight_weight=highlight_weight, group_weights=group_weights,
                                     cap_ambient=False, colour=light_colour, init=init)
                if lean is None:
                    break
                d = lean["params"][2]
                init = (lean["params"][0], lean["params"][1], lean["params"][3], lean["params"][4])
            fit = _joint_rounds(mid, hl, pool, d, nonneg, robust, specular_color, rounds=1,
                                fixed_direction=refit, group_weights=group_weights, colour=light_colour,
                                init=init)
            if fit is None:
                break
            a2, i2, c2 = _light_colour(fit, nonneg, robust, True, {}, start_colour=light_colour)
            if c2 is None:
                break
            moved = float(np.max(np.abs(c2 - light_colour)))
            best, a, intensity, light_colour = dict(fit, start=start["start"]), a2, i2, c2
            record.update(fitted=light_colour, ambient=a, intensity=intensity, refits=k + 1)
            if moved < 1e-9:
                break
        return best, a, intensity, light_colour

    # the light's colour before any lobe (see _colour_start): a clearly coloured light is also
    # held through the fits that choose direction and lobe, which a white light can bend into a
    # broad white lobe to make up for the colour (DiLiGenT cat 068, pot1 008, 024, 068); of that
    # and the white path, the estimate that explains the strokes better wins. A white-looking
    # light takes the white path alone, unchanged
    early = None if light_color is False else _colour_start(mid, pool, starts[0][1], nonneg, group_weights)
    held = None if early is None or early["departure"] < _COLOUR_VISIBLE else early["colour"]
    best = white_or_held(None)
    if best is None:
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None, None
    a, intensity, light_colour = _light_colour(best, nonneg, robust, light_color, diag)
    if light_colour is not None:
        best, a, intensity, light_colour = refits(best, a, intensity, light_colour, diag["light_color"])
    if held is not None:
        other = white_or_held(held)
        record = {}
        if other is not None:
            a2, i2, c2 = _light_colour(other, nonneg, robust, light_color, record, start_colour=held)
            if c2 is not None:
                other, a2, i2, c2 = refits(other, a2, i2, c2, record["light_color"])
                scale = float(best["info"].get("f_scale", 1.0)) if robust else 0.0
                mine = _stroke_cost(best, a, intensity, light_colour, scale)
                theirs = _stroke_cost(other, a2, i2, c2, scale)
                paths = {"white first": mine, "held from the start": theirs}
                if theirs < _HELD_GAIN * mine:
                    best, a, intensity, light_colour = other, a2, i2, c2
                    diag["light_color"] = dict(record["light_color"])
                diag["light_color"]["path_costs"] = paths
    if early is not None:
        diag["light_color"]["early"] = {"colour": early["colour"], "departure": early["departure"],
                                        "held": held is not None}
    _, _, d, K, alpha = best["params"]
    diag["joint"] = dict(best["info"], start=best["start"], starts=[s[0] for s in starts],
                         highlight_weight=highlight_weight if hl is not None else None,
                         refit_with_direction_fixed=bool(refit))
    diag["shadow"] = {"used": best["n_shadow"], "cos_threshold": _SHADOW_COS,
                      "ambient_ceiling": None if best.get("ambient_ceiling") is None
                      else [float(v) if np.isfinite(v) else None for v in best["ambient_ceiling"]]}
    if hl is None:
        diag["highlight"]["note"] = "no highlight stroke: specular term off"
        return a, intensity, d, 0.0, 1.0, None, light_colour
    if "cue_direction" in diag["highlight"]:
        diag["highlight"]["cue_angle_deg"] = _angle_deg(diag["highlight"]["cue_direction"], d)
    if specular_color:
        mean = float(np.mean(K))
        return (a, intensity, d, mean / intensity if intensity > 0 else 0.0, alpha,
                (K / mean if mean > 0 else None), light_colour)
    return a, intensity, d, float(K[0]) / intensity if intensity > 0 else 0.0, alpha, None, light_colour


def _joint_rounds(mid, hl, pool, d0, nonneg, robust, specular_color, rounds=3, highlight_weight=1.0,
                  fixed_direction=False, group_weights=(1.0, 1.0), cap_ambient=True, colour=None, init=None):
    """From one starting direction: linear ambient and intensity, log-linear lobe,
    then joint fits, re-selecting the attached-shadow pixels for the current light;
    ``cap_ambient``: the ambient at most the shadows' ceiling (``_shadow_ambient``);
    ``colour``: the light's colour, held (None: white); ``init`` (a, i, K, alpha): start
    from these instead of the linear fits."""
    rho_m, n_m, I_m = mid
    d = d0
    K = alpha = None
    info = {}
    n_shadow = 0
    a = np.zeros(3)
    intensity = 0.0
    w_mid = np.broadcast_to(np.asarray(group_weights[0], float), (len(rho_m),))
    prior = group_weights[2] if len(group_weights) > 2 else 0.0
    w_hl = None if hl is None else np.broadcast_to(np.asarray(group_weights[1], float), (len(hl[0]),))
    for round_ in range(rounds):
        groups = [(rho_m, n_m, I_m, np.zeros(len(rho_m), bool))]
        wlist = [w_mid]
        if hl is not None:
            groups.append((hl[0], hl[1], hl[2], hl[3]))
            wlist.append(w_hl * highlight_weight)
        n_strokes = sum(len(g[0]) for g in groups)
        shadow = None
        attached = _attached_shadows(pool, d)
        if attached is not None:
            shadow, w_shadow, selected = attached
            groups.append((*shadow, np.zeros(len(shadow[0]), bool)))
            wlist.append(w_shadow)
        n_shadow = 0 if shadow is None else len(shadow[0])
        ceiling = None
        if shadow is not None and cap_ambient:
            # what the attached shadows show is all the ambient there is: the robust fit gives a
            # coherent group of dark pixels a bounded pull, and a midtone stroke whose response is
            # flatter than the picture's (baked-in shading, interreflection, normal error) would
            # otherwise buy a large ambient with a smaller intensity (DiLiGenT cat under top
            # lights: 0.09-0.29 against ~0 in its shadows), which a new light then shows as a
            # washed-out, low-contrast relight. The ceiling is the shadows' lower quartile of I / rho.
            ceiling = _shadow_ambient(*selected)
        if shadow is None and prior > 0:
            # no attached shadow to measure the ambient (a light near the view, a small pool):
            # the midtones alone trade ambient against intensity, so a weak prior pulls the
            # ambient toward 0 -- one pseudo-pixel facing away from the light, of the midtones'
            # median albedo and black, weighted like ``prior`` times the midtone stroke
            rho_p = np.median(rho_m, axis=0)[None, :]
            groups.append((rho_p, -np.asarray(d0, float)[None, :], np.zeros((1, 3)), np.zeros(1, bool)))
            wlist.append(np.full(1, math.sqrt(prior * float(np.sum(w_mid ** 2)))))
        if round_ == 0 and init is not None:
            a, intensity, K, alpha = init
            a = np.minimum(a, ceiling) if ceiling is not None else a
            K = None if hl is None else K
        elif round_ == 0:
            rho_a = rho_m if shadow is None else np.vstack([rho_m, shadow[0]])
            n_a = n_m if shadow is None else np.vstack([n_m, shadow[1]])
            I_a = I_m if shadow is None else np.vstack([I_m, shadow[2]])
            # a held colour c: rho_c (a_c + i c_c dn) = (rho_c c_c) (a_c / c_c + i dn), the white
            # linear fits on the albedo times the colour (white: the albedo itself, the old bits)
            col = None if colour is None else np.asarray(colour, float)
            tint = (lambda r: r) if col is None else (lambda r: r * col[None, :])
            a, intensity, _ = _ambient_intensity(tint(rho_a), n_a, I_a, d, nonnegative=nonneg, robust=False)
            if col is not None:
                a = a * col
            if ceiling is not None and np.any(a > ceiling):
                # the intensity for the capped ambient (least squares over the same pixels)
                a = np.minimum(a, ceiling)
                dn_a = np.maximum(n_a @ d, 0.0)[:, None] * tint(rho_a)
                intensity = float(np.sum(dn_a * (I_a - rho_a * a)) / max(np.sum(dn_a * dn_a), 1e-300))
            if not intensity > 0:
                return None
            if hl is not None:
                unsat = hl[4]
                fit = _loglinear_specular(tint(hl[0][unsat]), hl[1][unsat], hl[2][unsat],
                                          a if col is None else a / col, intensity * d, per_channel=specular_color)
                if fit is not None and fit[1] > 0:
                    ks, alpha, spec = fit[0], float(np.clip(fit[1], *_ALPHA_RANGE)), fit[2]
                    K = ks * intensity * (spec if spec is not None else np.ones(3))
                else:
                    direct = intensity * np.maximum(hl[1] @ d, 0.0)[:, None]
                    excess = hl[2] - hl[0] * (a[None, :] + (direct if col is None else direct * col[None, :]))
                    K, alpha = np.full(3, max(float(excess[unsat].max()), 1e-6)), 50.0
        weights = np.concatenate(wlist)
        if np.all(weights == 1.0):
            weights = None
        a, intensity, d, K_fit, alpha_fit, info = _joint_fit(
            groups, a, intensity, d, K, alpha if alpha is not None else 1.0, nonnegative=nonneg, robust=robust,
            per_channel=specular_color, n_scale=n_strokes, weights=weights, fixed_direction=fixed_direction,
            ambient_hi=ceiling, colour=colour)
        if hl is not None:
            K, alpha = (K_fit if specular_color else np.repeat(K_fit, 3)), alpha_fit
        if not intensity > 0:
            return None
    # score: robust cost on the strokes only, so that starts compare on the same pixels
    strokes = [(rho_m, n_m, I_m, np.zeros(len(rho_m), bool))]
    if hl is not None:
        strokes.append((hl[0], hl[1], hl[2], hl[3]))
    sw = [w_mid] + ([w_hl * highlight_weight] if hl is not None else [])
    r = np.concatenate([(_group_residual(g, a, intensity, d, K, alpha, colour) * sw[j][:, None]).ravel()
                        for j, g in enumerate(strokes)])
    scale = info.get("f_scale", 1.0) if robust else 1.0
    score = float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale) ** 2) - 1.0))) if robust else float(np.sum(r**2))
    return {"params": (a, intensity, d, K if K is not None else np.zeros(3), alpha if alpha is not None else 1.0),
            "info": info, "score": score, "n_shadow": n_shadow, "ambient_ceiling": ceiling,
            # the last fit's pixels, for the light's colour (_light_colour)
            "groups": groups, "weights": weights, "n_strokes": n_strokes}


def _shadow_ambient(rho, I):
    """Per channel, the ``_SHADOW_AMBIENT_Q`` quantile of ``I / rho`` over attached-shadow pixels
    (``rho > 1e-3``): the ambient they all show (at least 0); +inf for a channel with fewer
    than 10 of them."""
    out = np.full(3, np.inf)
    for c in range(3):
        ok = rho[:, c] > 1e-3
        if ok.sum() >= 10:
            out[c] = max(float(np.quantile(I[ok, c] / rho[ok, c], _SHADOW_AMBIENT_Q)), 0.0)
    return out


def _group_residual(group, a, intensity, d, K, alpha, colour=None):
    rho, n, I, cens = group
    K = np.zeros(3) if K is None else np.broadcast_to(np.asarray(K, float), (3,))
    r = _model(rho, n, a, intensity * d, K, alpha if alpha is not None else 1.0, colour) - I
    r[cens] = np.minimum(r[cens], 0.0)
    return r


# -- the light's colour --------------------------------------------------------------
# A light of one intensity for all channels that is in truth coloured (a bluish sky, a warm lamp)
# makes the fit buy the missing direct light of one channel with its ambient (a dark photo under
# a bluish light: ambient (0.00, 0.08, 0.31)). With the direction, the lobe and the shininess of
# the last fit held, ambient and intensity of each channel are a two-unknown linear problem; the
# colour is the intensities over their mean. Kept where the data ask for it: a colour lowers the
# (robust) cost by more than two free parameters would by chance, i.e. more than the chi-square
# quantile with two degrees of freedom at 1e-3 (-2 ln 1e-3 = 13.8) times the strokes' residual
# variance (the cost is a sum of squares where residuals are small), and departs from grey by
# more than an albedo buffer's colour balance: the data see rho_c * colour_c only, so a light's
# tint and a colour cast of the albedo are one and the same, and the significance test alone
# takes any systematic misfit for a colour (the demo's bluish bounce light: 0.6 %; DiLiGenT
# ball 044: 1.7 %, pot1 020: 5.2 %, whose white fit put 0.016 of ambient in red alone).
# Otherwise the white fit is returned unchanged (a white render keeps its bits).
#
# The estimate with the colour held from the start replaces the white path's where it explains the
# strokes clearly better: its cost (one soft-L1 scale for both) at most this share of the white
# path's. Two estimates of about equal cost are two optima of the same data; the white path's is
# the one the rest of the estimator was tuned on. DiLiGenT (light_diligent.py --colour): the four
# photos whose white path took a broad white lobe 0.62-0.93, the divided photos (a white light,
# the albedo's tint held) 0.98-1.36, the other coloured photos 0.99-1.00
_HELD_GAIN = 0.95
_COLOUR_CHI2 = -2.0 * math.log(1e-3)
_COLOUR_VISIBLE = 0.02  # |colour_c - 1| at least this in some channel
_COLOUR_ITER = 12  # IRLS rounds at most (the soft-L1 cost falls at every one)
_COLOUR_REFITS = 1  # direction-and-lobe fits with a kept colour held (then the colour again): one
# takes a noiseless render's 25 % colour error of the direction (1 degree) to 1e-3 degrees for 3 ms; each
# further one divides the error by ~25 for as much again


def _colour_start(mid, pool, d, nonneg, group_weights):
    """The light's colour before any lobe is chosen, for the starting direction ``d``.

    Per channel c, ambient a_c and intensity i_c of ``rho_c (a_c + i_c max(d.n, 0))`` on the
    midtone stroke and the picture's attached shadows for ``d`` (as :func:`_joint_rounds` selects
    and weights them; the ambient within [0, the shadows' ceiling]), by least squares, then
    soft-L1 with three robust sigmas of its midtone residuals (``light_colour_kernel``, no lobe).
    The highlight stroke stays out: a lobe is what a white fit trades against a colour (DiLiGenT
    cat 068, pot1 008, 024, 068). The shading's shape is the same in every channel, so a few
    degrees of error in ``d`` scale the channels alike and leave their ratio. Returns
    {"colour": (3,) mean 1, "departure": max |colour - 1|} or None (no light in some channel)."""
    rho_m, n_m, I_m = mid
    parts = [(rho_m, n_m, I_m, np.broadcast_to(np.asarray(group_weights[0], float), (len(rho_m),)))]
    hi = np.full(3, np.inf)
    attached = _attached_shadows(pool, d)
    if attached is not None:
        shadow, w_shadow, selected = attached
        parts.append((*shadow, w_shadow))
        hi = _shadow_ambient(*selected)
    rho = np.ascontiguousarray(np.vstack([q[0] for q in parts]), dtype=np.float64)
    n = np.vstack([q[1] for q in parts])
    I = np.ascontiguousarray(np.vstack([q[2] for q in parts]), dtype=np.float64)
    w = np.ascontiguousarray(np.concatenate([q[3] for q in parts]), dtype=np.float64)
    dn = np.ascontiguousarray(np.maximum(n @ np.asarray(d, float), 0.0))
    cens = np.zeros(len(rho), np.uint8)
    lo = np.zeros(3) if nonneg else np.full(3, -np.inf)
    a, i, cost = np.minimum(np.maximum(np.zeros(3), lo), hi), np.zeros(3), np.zeros((2, 3))
    _kernels.light_colour_kernel(rho, dn, I, w, cens, lo, hi, 0.0, _COLOUR_ITER, a, i, cost)
    m = len(rho_m)
    r = w[:m, None] * (rho[:m] * (a[None, :] + dn[:m, None] * i[None, :]) - I[:m])
    scale = max(3.0 * 1.4826 * float(np.median(np.abs(r))), 1e-3 * float(np.median(np.abs(I[:m]))) + 1e-12)
    _kernels.light_colour_kernel(rho, dn, I, w, cens, lo, hi, scale, _COLOUR_ITER, a, i, cost)
    mean = float(i.mean())
    if not (mean > 0 and np.all(np.isfinite(i)) and np.all(i > 0)):
        return None
    colour = i / mean
    return {"colour": colour, "departure": float(np.max(np.abs(colour - 1.0)))}


def _fit_pixels(fit):
    """(rho, n, I, censored, weights) of every pixel of a :func:`_joint_rounds` fit, its groups
    stacked (the strokes first, ``fit["n_strokes"]`` of them); weights 1 where it had none."""
    groups = fit["groups"]
    rho = np.vstack([g[0] for g in groups])
    w = np.ones(len(rho)) if fit["weights"] is None else np.asarray(fit["weights"], float)
    return (rho, np.vstack([g[1] for g in groups]), np.vstack([g[2] for g in groups]),
            np.concatenate([g[3] for g in groups]), w)


def _stroke_cost(fit, a, intensity, colour, scale):
    """The strokes' (weighted, censored) cost of ``fit``'s direction and lobe with ambient ``a``,
    intensity and colour (None: white): soft-L1 at ``scale`` (> 0), else the sum of squares,
    so that two fits compare at one scale."""
    m = fit["n_strokes"]
    rho, n, I, cens, w = (v[:m] for v in _fit_pixels(fit))
    _, _, d, K, alpha = fit["params"]
    r = (_model(rho, n, np.asarray(a, float), intensity * d, np.asarray(K, float), alpha, colour) - I) * w[:, None]
    r[cens] = np.minimum(r[cens], 0.0)
    if scale > 0:
        return float(np.sum(2.0 * scale * scale * (np.sqrt(1.0 + (r / scale) ** 2) - 1.0)))
    return float(np.sum(r * r))


def _white_cost(rho, n, y, cens, w, d, lo, hi, scale):
    """The light_colour_kernel's cost of the best white light for the same pixels, lobe and
    direction: ambient a_c per channel and one intensity (``joint_lm_kernel``, direction and
    lobe held; its cost is half the colour kernel's)."""
    e1, e2 = _tangent_basis(d)
    x = np.zeros(6)
    x[:3] = np.minimum(np.maximum(0.0, lo), hi)
    dn = np.maximum(n @ d, 0.0)
    den = float(np.sum((w[:, None] * rho * dn[:, None]) ** 2))
    x[3] = max(float(np.sum((w[:, None] ** 2) * rho * dn[:, None] * y)) / max(den, 1e-300), 0.0)
    xlo = np.concatenate([lo, [0.0, 0.0, 0.0]])
    xhi = np.concatenate([hi, [np.inf, 0.0, 0.0]])
    r = np.empty(3 * len(rho))
    J = np.empty((3 * len(rho), 6))
    info = np.zeros(4)
    _kernels.joint_lm_kernel(np.ascontiguousarray(rho, float), np.ascontiguousarray(n, float),
                             np.ascontiguousarray(y, float), cens, np.ascontiguousarray(w, float),
                             np.asarray(d, float), e1, e2, 0, False, np.ones(3), x, xlo, xhi,
                             scale, 200, 1e-11, r, J, info)
    return 2.0 * float(info[0])


def _light_colour(fit, nonneg, robust, mode, diag, start_colour=None):
    """The light's colour on the last fit's pixels (``fit``: :func:`_joint_rounds`' result).

    Per channel c, ambient a_c and intensity i_c of ``rho_c (a_c + i_c max(d.n, 0)) + K_c lobe``
    by iteratively reweighted least squares of the fit's (soft-L1, weighted, censored) cost, d,
    K and alpha held; the ambient within the fit's bounds (>= 0, at most the shadows' ceiling).
    Returns (ambient, intensity, colour or None): the white fit's own ambient and intensity
    unless the colour is kept (``mode``: None where the data ask for it, True always, False
    never; see the module's notes above); ``start_colour``: the colour ``fit`` was made with
    (None: white; with one, the white light the colour must beat is the best one for the
    fit's lobe, :func:`_white_cost`). Records ``diag["light_color"]``."""
    a, intensity, d, K, alpha = fit["params"]
    out = {"mode": {None: "auto", True: "fit", False: "white"}[mode], "fitted": None, "kept": False}
    diag["light_color"] = out
    if mode is False:
        out["why"] = "white, as asked"
        return a, intensity, None
    rho, n, I, cens, w = _fit_pixels(fit)
    scale = float(fit["info"].get("f_scale", 1.0)) if robust else 0.0
    h = d + _VIEW
    h = h / np.linalg.norm(h)
    dn = np.ascontiguousarray(np.maximum(n @ d, 0.0))
    hn = np.maximum(n @ h, 0.0)
    y = np.ascontiguousarray(I - np.asarray(K, float)[None, :] * (hn ** alpha)[:, None])  # less the lobe
    lo = np.zeros(3) if nonneg else np.full(3, -np.inf)
    ceiling = fit.get("ambient_ceiling")
    hi = np.full(3, np.inf) if ceiling is None else np.asarray(ceiling, float)
    a_c = np.array(a, float)
    i_c = float(intensity) * (np.ones(3) if start_colour is None else np.asarray(start_colour, float))
    costs = np.zeros((2, 3))
    _kernels.light_colour_kernel(np.ascontiguousarray(rho, float), dn, y, np.ascontiguousarray(w),
                                 cens.astype(np.uint8), lo, hi, scale, _COLOUR_ITER, a_c, i_c, costs)
    cost_white, cost = float(costs[0].sum()), float(costs[1].sum())
    if start_colour is not None and mode is None:
        # the fit was made with a colour held: the white light to beat is the best one for its lobe
        cost_white = _white_cost(rho, n, y, cens.astype(np.uint8), w, d, lo, hi, scale)
    mean = float(i_c.mean())
    if not (mean > 0 and np.all(np.isfinite(i_c)) and np.all(np.isfinite(a_c))):
        out["why"] = "the per-channel fit has no light: white"
        return a, intensity, None
    colour = i_c / mean
    m = fit["n_strokes"]
    strokes = w[:m, None] * (rho[:m] * (a_c[None, :] + dn[:m, None] * i_c[None, :]) - y[:m])
    strokes = np.where(cens[:m, None] & (strokes > 0), 0.0, strokes)
    sigma2 = (1.4826 * float(np.median(np.abs(strokes)))) ** 2
    threshold = _COLOUR_CHI2 * sigma2
    departure = float(np.max(np.abs(colour - 1.0)))
    out.update(fitted=colour, ambient=a_c, intensity=mean, ambient_white=np.asarray(a, float),
               intensity_white=float(intensity), cost_white=cost_white, cost_color=cost,
               chance_threshold=threshold, departure=departure)
    if mode is True:
        keep, why = True, "fitted and kept, as asked"
    elif not cost_white - cost > threshold:
        keep, why = False, (f"white: the colour lowers the cost by {cost_white - cost:.3g}, not more than "
                            f"two parameters would by chance ({threshold:.3g})")
    elif departure < _COLOUR_VISIBLE:
        keep, why = False, (f"white: the colour departs from grey by {departure:.2%} only (< 2 %, within "
                            "an albedo's colour balance)")
    else:
        keep, why = True, (f"coloured: the colour lowers the cost by {cost_white - cost:.3g} > "
                           f"{threshold:.3g} (chance) and departs from grey by {departure:.1%}")
    out["kept"], out["why"] = keep, why
    if not keep:
        return a, intensity, None
    return a_c, mean, colour
