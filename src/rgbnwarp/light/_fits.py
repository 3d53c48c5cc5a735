"""The fits behind :func:`rgbnwarp.light.estimate_lighting`: the paper's least squares (section
4), the joint fit with attached shadows and the light's colour.
"""

from __future__ import annotations

import math
import numpy as np
from ..errors import LightingError
from . import _kernels
from .model import _VIEW, _model


_MIN_MIDTONE = 8  # pixels: six unknowns need well more than six equations' worth of pixels


_MIN_HIGHLIGHT = 3  # pixels: k_s and alpha need two, plus one to see a trend


_ALPHA_RANGE = (1.0, 5000.0)


def _angle_deg(u, v):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v)))))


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
    starts, a_ls = _joint_starts(mid, hl, nonneg, diag)
    if not starts:
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None, None
    job = _JointFit(mid, hl, pool, nonneg, robust, specular_color, highlight_weight, group_weights,
                    starts)
    # the light's colour before any lobe (see _colour_start): a clearly coloured light is also
    # held through the fits that choose direction and lobe, which a white light can bend into a
    # broad white lobe to make up for the colour (DiLiGenT cat 068, pot1 008, 024, 068); of that
    # and the white path, the estimate that explains the strokes better wins. A white-looking
    # light takes the white path alone, unchanged
    early = None if light_color is False else _colour_start(mid, pool, starts[0][1], nonneg, group_weights)
    held = None if early is None or early["departure"] < _COLOUR_VISIBLE else early["colour"]
    best = job.white_or_held(None)
    if best is None:
        return a_ls, 0.0, np.array([0.0, 0.0, 1.0]), 0.0, 1.0, None, None
    a, intensity, light_colour = _light_colour(best, nonneg, robust, light_color, diag)
    if light_colour is not None:
        best, a, intensity, light_colour = job.refits(best, a, intensity, light_colour, diag["light_color"])
    if held is not None:
        best, a, intensity, light_colour = job.held_path(held, (best, a, intensity, light_colour),
                                                         light_color, diag)
    if early is not None:
        diag["light_color"]["early"] = {"colour": early["colour"], "departure": early["departure"],
                                        "held": held is not None}
    return _joint_result(best, a, intensity, light_colour, job, diag)


def _joint_starts(mid, hl, nonneg, diag):
    """The joint fit's starting directions (the highlight's cue, the midtones' least squares),
    and the least squares' ambient (the answer when no start exists)."""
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
    return starts, a_ls


class _JointFit:
    """The fits of :func:`_estimate_joint` on one set of strokes: the data and the options they share."""

    def __init__(self, mid, hl, pool, nonneg, robust, specular_color, highlight_weight, group_weights,
                 starts):
        self.mid, self.hl, self.pool = mid, hl, pool
        self.nonneg, self.robust, self.specular_color = nonneg, robust, specular_color
        self.highlight_weight, self.group_weights, self.starts = highlight_weight, group_weights, starts
        # the highlight weighted: its direction is kept for a last fit with every pixel alike
        self.refit = hl is not None and highlight_weight != 1.0

    def rounds(self, d0, rounds, weighted, **kw):
        """:func:`_joint_rounds` from direction ``d0``, the highlight weighted or (False) not."""
        if weighted:
            kw["highlight_weight"] = self.highlight_weight
        return _joint_rounds(self.mid, self.hl, self.pool, d0, self.nonneg, self.robust,
                             self.specular_color, rounds=rounds, group_weights=self.group_weights, **kw)

    def white_or_held(self, colour):
        """The fits that choose direction and lobe, the light's colour held (None: white)."""
        # one round from every start; the best one is refined with its shadows re-selected. The
        # ambient's ceiling enters the last fit only, where the direction is fixed: there it stops the
        # ambient trading against the light; in the direction fits it moved the direction instead
        # (cat 068: 4.2 -> 8.8 degrees)
        best = None
        for name, d0 in self.starts:
            fit = self.rounds(d0, 1, True, cap_ambient=not self.refit, colour=colour)
            if fit is None:
                continue
            if best is None or fit["score"] < best["score"]:
                best = dict(fit, start=name)
        if best is not None:
            refined = self.rounds(best["params"][2], 2, True, cap_ambient=not self.refit, colour=colour)
            if refined is not None:
                best = dict(refined, start=best["start"])
        if best is not None and self.refit:
            # the weighted fit sets the direction; with it fixed, ambient, intensity and lobe are fitted
            # again with every pixel weighted alike, so that the midtones (not the few highlight pixels)
            # set the ambient and the intensity
            even = self.rounds(best["params"][2], 1, False, fixed_direction=True, colour=colour)
            if even is not None:
                best = dict(even, start=best["start"])
        return best

    def refits(self, best, a, intensity, light_colour, record):
        """A kept colour: direction and lobe fitted again with it held, then the colour again."""
        # the white fit's direction and lobe leaned to make up for the colour: fitted again with
        # it held (as the white ones were, from the white fit's values), then the colour again
        for k in range(_COLOUR_REFITS):
            start = best
            init = (a, intensity, best["params"][3], best["params"][4])
            d = best["params"][2]
            if self.refit:
                lean = self.rounds(d, 1, True, cap_ambient=False, colour=light_colour, init=init)
                if lean is None:
                    break
                d = lean["params"][2]
                init = (lean["params"][0], lean["params"][1], lean["params"][3], lean["params"][4])
            fit = self.rounds(d, 1, False, fixed_direction=self.refit, colour=light_colour, init=init)
            if fit is None:
                break
            a2, i2, c2 = _light_colour(fit, self.nonneg, self.robust, True, {}, start_colour=light_colour)
            if c2 is None:
                break
            moved = float(np.max(np.abs(c2 - light_colour)))
            best, a, intensity, light_colour = dict(fit, start=start["start"]), a2, i2, c2
            record.update(fitted=light_colour, ambient=a, intensity=intensity, refits=k + 1)
            if moved < 1e-9:
                break
        return best, a, intensity, light_colour

    def held_path(self, held, white, light_color, diag):
        """The estimate with the early colour ``held`` from the start, where it explains the
        strokes clearly better than the ``white`` path's (best, a, intensity, light colour)."""
        best, a, intensity, light_colour = white
        other = self.white_or_held(held)
        record = {}
        if other is not None:
            a2, i2, c2 = _light_colour(other, self.nonneg, self.robust, light_color, record, start_colour=held)
            if c2 is not None:
                other, a2, i2, c2 = self.refits(other, a2, i2, c2, record["light_color"])
                scale = float(best["info"].get("f_scale", 1.0)) if self.robust else 0.0
                mine = _stroke_cost(best, a, intensity, light_colour, scale)
                theirs = _stroke_cost(other, a2, i2, c2, scale)
                paths = {"white first": mine, "held from the start": theirs}
                if theirs < _HELD_GAIN * mine:
                    best, a, intensity, light_colour = other, a2, i2, c2
                    diag["light_color"] = dict(record["light_color"])
                diag["light_color"]["path_costs"] = paths
        return best, a, intensity, light_colour


def _joint_result(best, a, intensity, light_colour, job, diag):
    """The winning fit's diagnostics, and (a, i, d, k_s, alpha, specular colour, light colour)."""
    hl, highlight_weight = job.hl, job.highlight_weight
    _, _, d, K, alpha = best["params"]
    diag["joint"] = dict(best["info"], start=best["start"], starts=[s[0] for s in job.starts],
                         highlight_weight=highlight_weight if hl is not None else None,
                         refit_with_direction_fixed=bool(job.refit))
    diag["shadow"] = {"used": best["n_shadow"], "cos_threshold": _SHADOW_COS,
                      "ambient_ceiling": None if best.get("ambient_ceiling") is None
                      else [float(v) if np.isfinite(v) else None for v in best["ambient_ceiling"]]}
    if hl is None:
        diag["highlight"]["note"] = "no highlight stroke: specular term off"
        return a, intensity, d, 0.0, 1.0, None, light_colour
    if "cue_direction" in diag["highlight"]:
        diag["highlight"]["cue_angle_deg"] = _angle_deg(diag["highlight"]["cue_direction"], d)
    if job.specular_color:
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
