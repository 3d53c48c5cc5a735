"""How sure a light estimated from strokes is: figures, and warnings that name the stroke.

:func:`rgbnwarp.light.estimate_lighting` fits one light to whatever pixels the strokes cover;
a stroke in the wrong place still gives a light, only a wrong one (a highlight stroke moved onto
a white matte area turns the light by tens of degrees; one moved beside the glossy spot fits a
lobe that peaks where no pixel of the stroke is and, under a new light, shows as a spot
thousands of times brighter than white). This module measures, after the fit, what the strokes
cover and how well the highlight stroke looks like a highlight under the fitted light, and turns
the measurements that fall outside what good strokes give into warnings
(``diagnostics["confidence"]``; :func:`estimate_lighting` issues them as
:class:`~rgbnwarp.errors.RGBNWarpWarning`). The thresholds were chosen on DiLiGenT photos with
hand-placed strokes and the same strokes moved to wrong places (``benchmarks/light_confidence.py``;
``docs/light.md`` gives the figures).

Conventions: README, "Conventions"; normals and light directions in the OpenGL frame, the
viewer at (0, 0, 1); strokes named as in the sketch file (``light.highlight[0]``).
"""

from __future__ import annotations

__all__ = ["assess", "coverage", "confidence_warnings", "confidence_summary", "COVER_MIN", "PEAK_DEG",
           "LOBE_PEAK_MAX", "LOBE_PEAK_MIN", "LOBE_PEAK_ABSURD", "EXCESS_MIN", "AGREE_DEG", "AGREE_ERROR",
           "AGREE_MIN_DEG", "MIDTONE_ERROR_MAX", "SHADE_MIN"]

import math

import numpy as np

# The figures below were measured with benchmarks/light_confidence.py on DiLiGenT ball, cat and
# pot1 (26 photos with hand-placed strokes, 46 misplaced variants each); "harmful": the relighting
# error over 1.25x the good strokes' or the direction 8 deg further off. docs/light.md has the table.
#
# A stroke with less than this share of its pixels on known area (inside the mask, a known
# normal, an albedo) lies partly off the object: what the user meant is not what is fitted.
COVER_MIN = 0.5
# The highlight stroke holds the lobe's peak when some pixel's normal is within this angle of
# the fitted light's half vector. Good strokes: at most 16.9 deg (cat 024), 23 of 26 under 5;
# harmful moved highlights: median 19 deg. 15 would catch 20 % more of them but warn on cat 024.
PEAK_DEG = 20.0
# The lobe's peak value (k_s i s at h.n = 1, largest channel) over the brightest value under
# the highlight stroke. Good strokes: 0.05-1.13; a lobe fitted beside the stroke (shininess at
# its bound, k_s up to 1e135) relights as a spot that many times brighter than white. Below
# LOBE_PEAK_MIN the fit has left the lobe out: the stroke shows no highlight (good: >= 0.05).
# Above LOBE_PEAK_ABSURD the estimate is refused (a LightingError naming the stroke).
LOBE_PEAK_MAX = 10.0
LOBE_PEAK_MIN = 0.02
LOBE_PEAK_ABSURD = 1000.0
# The 90th percentile of the highlight stroke's brightness above the fitted diffuse shading,
# relative to rho i: at most this, the stroke shows no highlight (good strokes: >= 0.021).
EXCESS_MIN = 0.0
# The highlight and the midtones contradict each other when the midtones alone give a light
# more than AGREE_DEG away and fit AGREE_ERROR times better than under the estimate, or more
# than AGREE_MIN_DEG away and MIDTONE_ERROR_MAX times better (good strokes: at most 13.6 deg,
# and 2.34 times). Closer than AGREE_MIN_DEG a large ratio says the midtones fit themselves
# very well, not that the highlight is wrong (a noiseless render whose albedo is wrong under
# the midtones: 3 deg, 4.8 times, the highlight right; DiLiGenT ball_full16 044: 3 deg, 3.6 times).
AGREE_DEG = 15.0
AGREE_ERROR = 2.0
AGREE_MIN_DEG = 5.0
MIDTONE_ERROR_MAX = 3.0
# Without a highlight stroke the midtones alone set the direction: under this 10-90th percentile
# range of n.d they cover about one shade (good strokes: 0.085-0.61; one-shade strokes, no
# highlight: 0.05-0.21, 8 of 13 harmful ones below 0.10). With a highlight stroke one shade
# did no harm on any photo (26 of 26), and nothing is said.
SHADE_MIN = 0.10


def _angle(u, v):
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    c = float(u @ v) / max(float(np.linalg.norm(u) * np.linalg.norm(v)), 1e-300)
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def coverage(names, strokes, usable, saturated):
    """Per stroke, how many of its pixels the estimate can use.

    Parameters
    ----------
    names : list of str
        The strokes' names (``light.midtone[1]``).
    strokes : list of (N_k,) int arrays
        Each stroke's flat pixel indices (all of them, before the mask).
    usable, saturated : callables
        ``usable(idx)``: (N,) bool, the pixel is inside the mask with a known normal and an
        albedo; ``saturated(idx)``: (N,) bool, clipped.

    Returns
    -------
    list of dict
        ``stroke``, ``pixels``, ``known`` (usable), ``unsaturated`` (usable and not clipped)
        and ``known_share``.
    """
    out = []
    for name, idx in zip(names, strokes):
        idx = np.asarray(idx, np.int64)
        ok = usable(idx) if len(idx) else np.zeros(0, bool)
        sat = saturated(idx) if len(idx) else np.zeros(0, bool)
        out.append({"stroke": name, "pixels": int(len(idx)), "known": int(ok.sum()),
                    "unsaturated": int((ok & ~sat).sum()),
                    "known_share": float(ok.mean()) if len(idx) else 0.0})
    return out


def _model_parts(rho, n, lighting):
    """Diffuse part and lobe (per channel) of ``lighting`` at some pixels (float64)."""
    d = np.asarray(lighting.direction, float)
    colour = np.ones(3) if lighting.color is None else np.asarray(lighting.color, float)
    diffuse = rho * (np.asarray(lighting.ambient, float)[None, :]
                     + lighting.intensity * np.maximum(n @ d, 0.0)[:, None] * colour[None, :])
    K = np.asarray(lighting.params()[10:13], float)
    h = d + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    lobe = K[None, :] * (np.maximum(n @ h, 0.0) ** lighting.shininess)[:, None]
    return diffuse, lobe, h, K


def assess(lighting, mid, hl, strokes, *, midtone_only=None, named=True):
    """The confidence of ``lighting`` (module docs): figures and warnings.

    Parameters
    ----------
    lighting : Lighting
        The estimate.
    mid : tuple of (N, 3) float arrays
        (rho, n, I) of the midtone pixels the fit used.
    hl : list of tuple or None
        Per highlight stroke, (rho, n, I, saturated) of its usable pixels (None: no highlight
        stroke, or none on known area).
    strokes : list of dict
        :func:`coverage` of every stroke (highlight strokes first).
    midtone_only : tuple or None
        (Lighting or None, reason) of the same estimator on the midtones alone (None: not run).
    named : bool
        Whether the strokes are known one by one (else the warnings say "the highlight
        stroke" / "a midtone stroke").

    Returns
    -------
    dict
        ``level`` ("ok" or "low"), ``warnings`` (list of str, each naming the stroke to
        redraw and why), ``residual_rel`` (the midtones' RMS residual over their median
        brightness), ``strokes`` (coverage), ``midtone`` (``ndotl_range``: the 10-90th
        percentile range of n.d over the midtone pixels; ``normal_spread_deg``: the normals'
        spread, square roots of their covariance's eigenvalues, degrees), ``highlight``
        (per stroke: ``peak_angle_deg``, ``lobe_corr``, ``lobe_peak_ratio``, ``excess``) and
        ``agreement`` (``angle_deg``, ``midtone_error_ratio``), with the thresholds used.

    Warnings: a stroke off the object (all of it, or more than ``1 - COVER_MIN`` of it); a
    highlight stroke whose lobe peaks outside it (``LOBE_PEAK_MAX``), that holds no normal within
    ``PEAK_DEG`` of the half vector, or that shows no highlight (``LOBE_PEAK_MIN``,
    ``EXCESS_MIN``); a highlight that the midtones contradict (``AGREE_DEG`` with
    ``AGREE_ERROR``, or ``AGREE_MIN_DEG`` with ``MIDTONE_ERROR_MAX``); midtones on about one shade with no highlight
    stroke (``SHADE_MIN``).
    """
    warnings = []
    rho, n, I = mid
    d = np.asarray(lighting.direction, float)
    diffuse, lobe, h, K = _model_parts(rho, n, lighting)
    res = diffuse + lobe - I
    bright = max(float(np.median(I.mean(1))), 1e-12)
    nd = n @ d
    cov = np.cov(n.T) if len(n) > 1 else np.zeros((3, 3))
    spread = [math.degrees(math.sqrt(max(float(e), 0.0))) for e in np.sort(np.linalg.eigvalsh(cov))]
    out = {"level": "ok", "warnings": warnings,
           "residual_rel": float(np.sqrt((res ** 2).mean()) / bright),
           "strokes": strokes,
           "midtone": {"ndotl_range": float(np.percentile(nd, 90) - np.percentile(nd, 10)),
                       "normal_spread_deg": spread},
           "highlight": None, "agreement": None,
           "thresholds": {"cover_min": COVER_MIN, "peak_deg": PEAK_DEG, "lobe_peak_max": LOBE_PEAK_MAX,
                          "lobe_peak_min": LOBE_PEAK_MIN, "excess_min": EXCESS_MIN, "agree_deg": AGREE_DEG,
                          "agree_error": AGREE_ERROR, "agree_min_deg": AGREE_MIN_DEG,
                          "midtone_error_max": MIDTONE_ERROR_MAX,
                          "shade_min": SHADE_MIN}}

    _coverage_warnings(strokes, named, warnings)
    if hl:
        out["highlight"] = _highlight_checks(lighting, hl, h, K, strokes, named, warnings)
    if midtone_only is not None:
        out["agreement"] = _agreement(midtone_only, mid, res, d, strokes, named, warnings)
    # -- the midtones alone set the direction: do they cover more than one shade
    if not hl and out["midtone"]["ndotl_range"] < SHADE_MIN:
        warnings.append(f"{'the midtone strokes' if named else 'a midtone stroke'}: cover about one shade "
                        f"(n.l varies by {out['midtone']['ndotl_range']:.2f} under them) and there is no "
                        "highlight stroke, so the light's direction is a guess: draw a midtone stroke across "
                        "the shading, from the lit side toward the shadow, or a highlight stroke on the "
                        "glossy spot")
    if warnings:
        out["level"] = "low"
    return out


def _coverage_warnings(strokes, named, warnings):
    """Warnings for strokes off the object (all of them, or more than ``1 - COVER_MIN``)."""
    for s in strokes:
        name = s["stroke"] if named else ("the highlight stroke" if "highlight" in s["stroke"]
                                          else "a midtone stroke")
        kind = "highlight" if "highlight" in s["stroke"] else "midtone"
        if s["pixels"] and s["known"] == 0:
            what = ("so the estimate has no highlight (k_s 0)" if kind == "highlight"
                    and all(t["known"] == 0 for t in strokes if "highlight" in t["stroke"])
                    else "so it was not used")
            warnings.append(f"{name}: lies off the object (none of its {s['pixels']} pixels has a "
                            f"known normal), {what}; redraw it on the object"
                            + ("'s brightest glossy spot" if kind == "highlight" else ", on a lit matte area"))
        elif s["pixels"] and s["known_share"] < COVER_MIN:
            warnings.append(f"{name}: {s['pixels'] - s['known']} of its {s['pixels']} pixels lie off "
                            "the object (unknown normals); only the rest was used: redraw it on the object")


def _highlight_checks(lighting, hl, h, K, strokes, named, warnings):
    """Per highlight stroke: does it hold the lobe's peak, and is the lobe sane (figures; warnings)."""
    per = []
    for s, group in zip([t for t in strokes if "highlight" in t["stroke"] and t["known"] > 0], hl):
        h_rho, h_n, h_I, h_sat = group
        if not len(h_rho):
            continue
        dif, lob, _, _ = _model_parts(h_rho, h_n, lighting)
        peak_angle = math.degrees(math.acos(max(-1.0, min(1.0, float((h_n @ h).max())))))
        S = (h_I - dif).mean(1)
        L = lob.mean(1)
        free = ~h_sat
        corr = None
        if free.sum() >= 3 and np.std(S[free]) > 0 and np.std(L[free]) > 0:
            corr = float(np.corrcoef(S[free], L[free])[0, 1])
        top = max(float(h_I.max()), 1e-12)
        ratio = float(K.max()) / top
        excess = float(np.percentile(S / np.maximum((h_rho * lighting.intensity).mean(1), 1e-12), 90))
        per.append({"stroke": s["stroke"], "peak_angle_deg": peak_angle, "lobe_corr": corr,
                    "lobe_peak_ratio": ratio, "excess": excess})
        name = s["stroke"] if named else "the highlight stroke"
        if ratio > LOBE_PEAK_MAX:
            warnings.append(f"{name}: the fitted highlight peaks outside it, {ratio:.3g} times "
                            "brighter than any pixel under it (a new light would show it as a blown-out "
                            "spot); redraw the stroke across the whole glossy spot, its brightest "
                            "pixels included")
        elif peak_angle > PEAK_DEG:
            warnings.append(f"{name}: does not look like a highlight under the fitted light (no pixel "
                            f"under it faces within {peak_angle:.0f} deg of the mirror direction, "
                            f"where a highlight would be); it may lie on a matte or white area: "
                            "redraw it on the object's brightest glossy spot")
        elif ratio < LOBE_PEAK_MIN or excess <= EXCESS_MIN:
            warnings.append(f"{name}: shows no highlight under the fitted light (its brightest pixels "
                            "are no brighter than the diffuse shading there"
                            + (", and the fit leaves the lobe out" if ratio < LOBE_PEAK_MIN else "")
                            + "); it may lie on a matte or white area: redraw it on the object's "
                            "brightest glossy spot")
    return per


def _agreement(midtone_only, mid, res, d, strokes, named, warnings):
    """The highlight against the midtones: the midtones' own light, its angle to the estimate
    and how much better it fits them (a warning when they contradict the highlight)."""
    rho, n, I = mid
    alone, why = midtone_only
    hl_name = "light.highlight[0]" if named and len([t for t in strokes if "highlight" in t["stroke"]]) == 1 \
        else "the highlight stroke"
    if alone is None:
        return {"angle_deg": None, "midtone_error_ratio": None, "midtones_alone": None, "why": why}
    dif_m, lob_m, _, _ = _model_parts(rho, n, alone)
    err_alone = float(np.median(np.abs(dif_m + lob_m - I)))
    err_est = float(np.median(np.abs(res)))
    angle = _angle(alone.direction, d)
    ratio = err_est / max(err_alone, 1e-12)
    contradicts = ((angle > AGREE_DEG and ratio > AGREE_ERROR)
                   or (angle > AGREE_MIN_DEG and ratio > MIDTONE_ERROR_MAX))
    if contradicts and not any(hl_name in w for w in warnings):
        warnings.append(f"{hl_name} and the midtone strokes disagree: the midtones alone give a "
                        f"light {angle:.0f} deg away that fits them {ratio:.1f} times better; "
                        "redraw the highlight on the object's brightest glossy spot, or check that "
                        "the midtone strokes lie on lit, matte parts of one material")
    return {"angle_deg": angle, "midtone_error_ratio": ratio,
            "midtones_alone": [float(v) for v in alone.direction]}


def confidence_warnings(lighting):
    """The warnings of an estimate's confidence (``diagnostics["confidence"]["warnings"]``):
    list of str, empty for a light given rather than estimated, or estimated before the
    confidence existed."""
    conf = (getattr(lighting, "diagnostics", None) or {}).get("confidence") or {}
    return list(conf.get("warnings") or [])


def confidence_summary(lighting):
    """The confidence's level, warnings and main figures (for a warp's report), or None when
    ``lighting`` has none."""
    conf = (getattr(lighting, "diagnostics", None) or {}).get("confidence")
    if not conf:
        return None
    hl = conf.get("highlight") or []
    agree = conf.get("agreement") or {}
    return {"level": conf.get("level"), "warnings": list(conf.get("warnings") or []),
            "residual_rel": conf.get("residual_rel"),
            "ndotl_range": (conf.get("midtone") or {}).get("ndotl_range"),
            "peak_angle_deg": max((h["peak_angle_deg"] for h in hl), default=None),
            "lobe_peak_ratio": max((h["lobe_peak_ratio"] for h in hl), default=None),
            "midtones_alone_angle_deg": agree.get("angle_deg")}
