"""Normals and albedo from the photo stack: least squares and the robust estimator.

Lambertian model (Woodham): for pixel p and photo k, the intensity-normalised
value is ``I_kc = ρ_c max(n · l_k, 0)``; with the grey value ``g_k`` (mean of
the channels) and ``b = ρ n``, every lit, unspoiled observation gives the
linear equation ``g_k = b · l_k``.

Plain least squares uses every observation. Real photos break the model in
two directions: shadows (attached, ``n · l <= 0``, and cast) read darker,
highlights and interreflections brighter. The robust estimator works per pixel:

1. drop saturated observations and those with a zero code (censored: the
   true value is anywhere below one code); a nearly black pixel with fewer
   than 3 left reads its zero codes as zeros instead;
2. order statistics: rank the rest by value and keep the ranks in
   ``[lo, hi)`` (default the 10 % to 50 % band): the darkest are shadows, the
   brighter half carries nearly all of the specular energy, and the middle of
   the distribution is the most Lambertian part (the idea behind the
   "use the dark but lit observations" estimators, e.g. Shi et al. 2014);
3. least squares on that band, then a few iteratively reweighted steps with
   Cauchy weights ``1 / (1 + (r / (c ρ))²)`` on the residuals ``r``, and weight 0
   where the current normal says the light is at grazing incidence
   (``n · l <= τ``), so residual shadows and specular spots inside the band lose
   their pull (an M-estimator; cf. the sparse-error model of Ikehata et al. 2012,
   whose L1 penalty it approximates);
4. albedo per channel with the final weights: ``ρ_c = Σ w I_c (n·l) / Σ w (n·l)²``.

Everything runs in a Numba kernel (``_kernels.robust_ps``), in chunks of
pixels, so a disk-backed stack is read once, chunk by chunk.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from . import _kernels

__all__ = ["RobustOptions", "check_lights", "estimate_robust", "estimate_ls", "integrability",
           "CHUNK_PIXELS"]

CHUNK_PIXELS = 1 << 16
"""Pixels per call of the kernel (bounds the temporaries; progress is per chunk)."""


class RobustOptions:
    """Parameters of the robust estimator (module docstring).

    Parameters
    ----------
    dark : float
        Fraction of each pixel's usable observations, darkest first, treated as shadow.
    bright : float
        Fraction, brightest first, treated as highlight (the kept band is
        ``[dark, 1 - bright)``).
    cauchy : float
        Scale of the Cauchy weights, relative to the pixel's grey albedo.
    grazing : float
        ``τ``: observations with ``n · l <= τ`` get weight 0 in the reweighting.
    iterations : int
        Reweighting steps after the order-statistics fit.
    min_band : int
        Fewest observations in the band (it is widened when there are few
        photos: 12 photos would otherwise leave 4).
    """

    def __init__(self, dark=0.1, bright=0.5, cauchy=0.1, grazing=0.1, iterations=3, min_band=6):
        for name, value, low, high in (("dark", dark, 0.0, 0.9), ("bright", bright, 0.0, 0.9)):
            if not (isinstance(value, (int, float)) and low <= value <= high):
                raise InputError(f"{name} must be a fraction in [{low}, {high}], got {value!r}")
        if dark + bright > 0.9:
            raise InputError(f"dark + bright = {dark + bright:g} leaves under 10 % of the "
                             "observations; keep their sum at most 0.9")
        if not (isinstance(cauchy, (int, float)) and cauchy > 0):
            raise InputError(f"cauchy must be a positive number, got {cauchy!r}")
        if not (isinstance(grazing, (int, float)) and -1.0 < grazing < 1.0):
            raise InputError(f"grazing must be in (-1, 1), got {grazing!r}")
        if not (isinstance(iterations, int) and 0 <= iterations <= 100):
            raise InputError(f"iterations must be an integer in [0, 100], got {iterations!r}")
        if not (isinstance(min_band, int) and 3 <= min_band <= 1000):
            raise InputError(f"min_band must be an integer in [3, 1000], got {min_band!r}")
        self.min_band = min_band
        self.dark, self.bright = float(dark), float(bright)
        self.cauchy, self.grazing, self.iterations = float(cauchy), float(grazing), iterations

    def to_dict(self):
        return {"dark": self.dark, "bright": self.bright, "cauchy": self.cauchy,
                "grazing": self.grazing, "iterations": self.iterations, "min_band": self.min_band}


def check_lights(directions, labels=None):
    """Refuse light sets that cannot determine a normal.

    Parameters
    ----------
    directions : (K, 3) float array
        Unit directions.
    labels : list of str, optional
        Names of the rows for the message.

    Raises
    ------
    InputError
        Fewer than 3 lights, or lights (nearly) coplanar: the smallest singular
        value of the K x 3 matrix under 2 % of the largest.
    """
    L = np.asarray(directions, dtype=np.float64)
    if L.ndim != 2 or L.shape[1] != 3:
        raise InputError(f"lights must have shape (K, 3), got {L.shape}")
    bad = ~np.isfinite(L).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        where = labels[i] if labels else f"lights[{i}]"
        raise InputError(f"{where}: direction ({', '.join(f'{v:g}' for v in L[i])}) is not finite")
    if len(L) < 3:
        raise InputError(f"only {len(L)} usable light(s); photometric stereo needs at least 3 "
                         "photos under lights from different directions")
    s = np.linalg.svd(L, compute_uv=False)
    if s[2] < 0.02 * s[0]:
        raise InputError(f"the {len(L)} light directions are (nearly) coplanar (smallest singular "
                         f"value {s[2]:.3g} against {s[0]:.3g}): a normal out of their plane "
                         "cannot be measured; add photos lit from outside that plane")
    return s[0] / s[2]


def estimate_robust(stack, directions, options=None, progress=None):
    """Robust per-pixel normals and albedo (module docstring).

    Parameters
    ----------
    stack : PhotoStack
    directions : (K, 3) float array
        Unit light directions (checked with :func:`check_lights` by the caller).
    options : RobustOptions, optional
    progress : callable(str), optional

    Returns
    -------
    dict of arrays over the P stacked pixels
        ``normals`` (P, 3) float64 (zero where unsolved), ``albedo`` (P, 3),
        ``counts`` (P, 4) int32 (inliers, shadowed, saturated, bright outliers),
        ``residual`` (P,) relative RMS residual (NaN where unsolved).
    """
    o = options or RobustOptions()
    L = np.ascontiguousarray(directions, dtype=np.float64)
    P = stack.bad.shape[0]
    out = {"normals": np.zeros((P, 3)), "albedo": np.zeros((P, 3)),
           "counts": np.zeros((P, 4), np.int32), "residual": np.full(P, np.nan)}
    chunks = range(0, P, CHUNK_PIXELS)
    for i, a in enumerate(chunks):
        b = min(P, a + CHUNK_PIXELS)
        _kernels.robust_ps(np.ascontiguousarray(stack.obs[a:b]), np.ascontiguousarray(stack.bad[a:b]),
                           L, o.dark, 1.0 - o.bright, o.min_band, o.cauchy, o.grazing, o.iterations,
                           out["normals"][a:b], out["albedo"][a:b], out["counts"][a:b],
                           out["residual"][a:b])
        if progress and len(chunks) > 2:
            progress(f"estimated {b:,}/{P:,} pixels")
    return out


def estimate_ls(stack, directions):
    """Plain least squares (Woodham) over every observation, saturated ones included.

    Returns the same dict as :func:`estimate_robust` (counts: every observation
    an inlier; residual relative to the grey albedo). This is the baseline the
    DiLiGenT README computes: ``b = pinv(L) g``, ``n = b / |b|``, per channel
    ``ρ_c = (pinv(L) I_c) · n``.
    """
    L = np.asarray(directions, dtype=np.float64)
    pinv = np.linalg.pinv(L)  # (3, K)
    P, K = stack.bad.shape
    normals = np.zeros((P, 3))
    albedo = np.zeros((P, 3))
    residual = np.full(P, np.nan)
    for a in range(0, P, CHUNK_PIXELS):
        b = min(P, a + CHUNK_PIXELS)
        obs = np.asarray(stack.obs[a:b], dtype=np.float64)  # (p, K, 3)
        g = obs.mean(axis=2)
        bb = g @ pinv.T
        rho = np.linalg.norm(bb, axis=1)
        ok = rho > 0
        n = np.where(ok[:, None], bb / np.where(ok, rho, 1.0)[:, None], 0.0)
        normals[a:b] = n
        bc = np.einsum("pkc,ik->pci", obs, pinv)
        albedo[a:b] = np.einsum("pci,pi->pc", bc, n)
        r = g - bb @ L.T
        with np.errstate(invalid="ignore", divide="ignore"):
            residual[a:b] = np.where(ok, np.sqrt((r * r).mean(axis=1)) / rho, np.nan)
    counts = np.zeros((P, 4), np.int32)
    counts[:, _kernels.C_INLIER] = K
    return {"normals": normals, "albedo": albedo, "counts": counts, "residual": residual}


def integrability(normals, mask, *, min_nz=0.1):
    """How far a normal map is from the gradient field of a surface (its curl).

    Parameters
    ----------
    normals : (H, W, 3) float array
        Unit normals (x right, y up, z toward the viewer).
    mask : (H, W) bool array
    min_nz : float
        Pixels with ``n_z`` below this (silhouettes) are left out: their
        gradients are unbounded.

    Returns
    -------
    dict
        ``mean_abs_curl``, ``median_abs_curl``, ``p95_abs_curl`` (in 1/px: the
        height gradient's curl ``∂p/∂row − ∂q/∂x`` over 2x2 cells inside the mask),
        ``cells`` (how many were measured) and ``gradient_rms`` for scale.

    Conventions
    -----------
    Height gradients w.r.t. pixel axes (DESIGN.md): ``p = ∂z/∂x = −n_x/n_z``,
    ``q = ∂z/∂row = +n_y/n_z``. A true surface has zero curl; photometric
    stereo normals show small curl from noise and larger curl where shadows or
    highlights corrupted them.
    """
    n = np.asarray(normals, dtype=np.float64)
    ok = np.asarray(mask, bool) & (n[:, :, 2] > min_nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(ok, -n[:, :, 0] / n[:, :, 2], 0.0)
        q = np.where(ok, n[:, :, 1] / n[:, :, 2], 0.0)
    cell = ok[:-1, :-1] & ok[1:, :-1] & ok[:-1, 1:] & ok[1:, 1:]
    # cell-centred differences of the 2x2 block (both derivatives at the same point)
    dp_drow = 0.5 * ((p[1:, :-1] - p[:-1, :-1]) + (p[1:, 1:] - p[:-1, 1:]))
    dq_dx = 0.5 * ((q[:-1, 1:] - q[:-1, :-1]) + (q[1:, 1:] - q[1:, :-1]))
    curl = np.abs(dp_drow - dq_dx)[cell]
    if curl.size == 0:
        return {"cells": 0, "mean_abs_curl": None, "median_abs_curl": None,
                "p95_abs_curl": None, "gradient_rms": None}
    grad = np.sqrt(p[ok] ** 2 + q[ok] ** 2)
    return {"cells": int(curl.size), "mean_abs_curl": float(curl.mean()),
            "median_abs_curl": float(np.median(curl)), "p95_abs_curl": float(np.percentile(curl, 95)),
            "gradient_rms": float(np.sqrt((grad ** 2).mean()))}
