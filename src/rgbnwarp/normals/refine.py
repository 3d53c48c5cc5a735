"""Shading refinement: a regularised shape-from-shading step on the height field.

The unknown is a height correction δ on top of the inflated surface, so the
refined normals always come from one height field (integrable by construction).
With ``p = ∂z₀/∂x + D_x δ`` and ``q = ∂z₀/∂row + D_y δ`` (central differences,
δ = 0 on the silhouette), the normal is ``n = (−p, q, 1)/sqrt(1 + p² + q²)``
and the grey model is the diffuse part of the paper's shading model (section 4),

    Y ≈ A + G max(n · d, 0),

with ``A`` the ambient term and ``G`` the light's intensity times the grey albedo.
The energy is

    E(δ) = Σ_p w_p a(e_p) φ(e_p) / Σ w  +  λ_g δᵀ L δ / N  +  λ_s |L δ|² / N,
    e_p = (model_p − Y_p) / G,

minimised by Gauss–Newton (iteratively reweighted for the robust loss,
the first step's Hessian factorised once and used as the preconditioner of a few
CG iterations in the later steps, backtracking on E), where φ is the Charbonnier
loss (scale τ) that lets albedo edges and highlights the model cannot explain
stay in the residue, ``L`` is the Dirichlet ``−Δ`` (so ``δᵀ L δ = Σ |∇δ|²``: a
prior that keeps the normals near the inflated ones) and ``|L δ|²`` keeps the
correction smooth.

Why the loss is one-sided, ``a(e) = darker`` (< 1) where the photo is darker
than the model and 1 where it is brighter: with one grey albedo for the whole
object, darker paint and cast shadows look like surface turned away from the
light, and a symmetric fit reads them as shape (on DiLiGenT cat and pot1 the
residual at the *true* normals is nearly as large as at the inflated ones, and a
symmetric fit of the height scale picks a steeper, worse surface). Paint and
shadows only ever darken a pixel; a pixel brighter than the model is shape (or a
highlight, which the caller excludes). The same loss picks the global height
scale first (``RefineSettings.scales``), searched only below the inflation's
own height: the round profile is already exact for a sphere or a cylinder, and
objects deeper than their round inflation are rare, while flatter ones (reliefs,
faces, the DiLiGenT cat and pot) are common.

What is returned is chosen, not just the last iterate: of the inflated start,
the scaled start and the Gauss–Newton iterates, the one with the lowest data
term (the first term of E, reported as ``sqrt(2 E_data)``, the "shading
error"), the inflated normals unchanged when none is below the start's. The
prior and the smoothness could otherwise buy a lower E with a worse fit.
``RefineSettings.keep="rms"`` judges by the symmetric RMS of ``e`` instead,
which is blind to the one-sided reasoning above (benchmarks/README.md,
2026-12-25, measures both).

Conventions: arrays ``[row, col]``; normals in the OpenGL frame (x right,
y up, z toward the viewer); d from the surface to the light.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize as so
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from .inflate import _laplacian, _neighbour, factorize_spd

__all__ = ["refine_height", "RefineSettings", "KEEP_RULES", "difference_operators", "energy_and_gradient"]


#: How :func:`refine_height` chooses its result (``RefineSettings.keep``).
KEEP_RULES = ("data", "rms", "last")


class RefineSettings:
    """Weights of the refinement energy (see the module docstring).

    Attributes
    ----------
    prior : float
        λ_g, weight of ``Σ|∇δ|²/N`` (stay near the inflated normals).
    smooth : float
        λ_s, weight of ``|Lδ|²/N`` (smooth correction).
    tau : float
        Charbonnier scale of the data term, relative to G.
    max_iter : int
        Gauss–Newton iterations (0: the height scale only).
    scales : (float, float) or None
        Range searched for the global height scale before the per-pixel step
        (default (0.5, 1): at most the inflation's own height, down to half of
        it); None keeps the inflated height. Searched up to 2, it picks 1.1 for
        the DiLiGenT ball, whose inflation is exact at 1 (its glaze falls off
        faster than Lambert's cosine): 1.8–2.2° instead of 0.7°.
    darker : float
        Weight of the data term where the photo is darker than the model
        (paint, shadows), against 1 where it is brighter; 1: a symmetric loss.
    keep : {"data", "rms", "last"}
        Which candidate is returned, of the inflated start, the scaled start and the
        Gauss–Newton iterates (the inflated normals unchanged when no other is lower):
        ``"data"`` (default) the lowest data term (:func:`energy_and_gradient`'s one-sided
        robust loss, the shading error the report prints); ``"rms"`` the lowest
        symmetric weighted RMS of the relative residual (it refuses depths that dark
        paint makes look worse: benchmarks/README.md, 2026-12-25); ``"last"`` the last
        iterate, whatever its data term (the behaviour before 2026-12-25).
    """

    def __init__(self, prior=0.2, smooth=2.0, tau=0.05, max_iter=10, scales=(0.5, 1.0), darker=0.2,
                 keep="data"):
        if keep not in KEEP_RULES:
            raise InputError(f"keep must be one of {', '.join(map(repr, KEEP_RULES))}, got {keep!r}")
        self.keep = keep
        self.scales = (float(scales[0]), float(scales[1])) if scales else None
        self.darker = float(darker)
        self.prior = float(prior)
        self.smooth = float(smooth)
        self.tau = float(tau)
        self.max_iter = int(max_iter)

    def to_dict(self):
        return {"prior": self.prior, "smooth": self.smooth, "tau": self.tau, "max_iter": self.max_iter,
                "darker": self.darker, "keep": self.keep,
                "scales": None if self.scales is None else list(self.scales)}


_CG_RTOL = 1e-3  # relative residual of the preconditioned CG steps
_CG_MAXITER = 40  # beyond this the step is factorised afresh


def difference_operators(index, rows, cols):
    """Central differences ``D_x, D_y`` on the pixels (rows, cols), zero outside.

    Parameters
    ----------
    index : (H, W) int array
        Unknown number of each pixel, −1 where the value is 0 (outside).
    rows, cols : (N,) int arrays

    Returns
    -------
    Dx, Dy : (N, N) sparse CSR matrices
        ``(D_x δ)_k = (δ[r, c+1] − δ[r, c−1]) / 2`` and the same along rows.
    """
    n = rows.size
    mats = []
    for dr, dc in ((0, 1), (1, 0)):
        r_, c_, v_ = [], [], []
        for sign in (1, -1):
            j = _neighbour(index, rows, cols, sign * dr, sign * dc)[3]
            ok = j >= 0
            r_.append(np.nonzero(ok)[0])
            c_.append(j[ok])
            v_.append(np.full(int(ok.sum()), 0.5 * sign))
        mats.append(sp.csr_matrix((np.concatenate(v_), (np.concatenate(r_), np.concatenate(c_))),
                                  shape=(n, n)))
    return mats[0], mats[1]


def _model(delta, ops, data):
    """The shading model at δ: slopes ``p, q``, ``s2 = 1 + p² + q²``, ``s = sqrt(s2)``, the
    unnormalised ``u = n·d · s``, where the pixel is lit, and the relative residual
    ``e = (model − Y) / G`` (one place for energy, linearisation and RMS)."""
    Dx, Dy = ops[0], ops[1]
    p = data["g0x"] + Dx @ delta
    q = data["g0y"] + Dy @ delta
    dx, dy, dz = data["d"]
    s2 = 1.0 + p * p + q * q
    s = np.sqrt(s2)
    u = -p * dx + q * dy + dz
    c = u / s
    lit = c > 0
    G = data["G"]
    e = (data["A"] + G * np.where(lit, c, 0.0) - data["Y"]) / G
    return p, q, s2, s, u, lit, e


def energy_and_gradient(delta, ops, data, settings):
    """E(δ) and ∂E/∂δ of the module docstring (float64).

    Parameters
    ----------
    delta : (N,) float array
    ops : tuple
        ``(Dx, Dy, L)`` sparse matrices.
    data : dict
        ``g0x, g0y, Y, w`` (N,) arrays; ``A`` (N,) ambient term; ``G`` float;
        ``d`` (3,) light direction.
    settings : RefineSettings
    """
    Dx, Dy, L = ops
    p, q, s2, s, u, lit, e = _model(delta, ops, data)
    dx, dy, _ = data["d"]
    tau = settings.tau
    root = np.sqrt(1.0 + (e / tau) ** 2)
    wsum = float(data["w"].sum())
    w = data["w"] * np.where(e > 0, settings.darker, 1.0)
    E_data = float((w * tau * tau * (root - 1.0)).sum()) / wsum
    de = w * (e / root) / wsum  # φ'(e) = e / sqrt(1 + (e/τ)²)
    de = np.where(lit, de, 0.0)
    s3 = s2 * s
    dcdp = -dx / s - u * p / s3
    dcdq = dy / s - u * q / s3
    grad = Dx.T @ (de * dcdp) + Dy.T @ (de * dcdq)
    n = delta.size
    Ld = L @ delta
    E_prior = settings.prior * float(delta @ Ld) / n
    E_smooth = settings.smooth * float(Ld @ Ld) / n
    grad = grad + (2.0 * settings.prior / n) * Ld + (2.0 * settings.smooth / n) * (L.T @ Ld)
    return E_data + E_prior + E_smooth, grad


def refine_height(mask, g0x, g0y, Y, weights, ambient, gain, direction, settings=None):
    """Minimise the refinement energy over δ; return δ and a summary.

    Parameters
    ----------
    mask : (H, W) bool array
        Working-grid silhouette.
    g0x, g0y : (H, W) float arrays
        Gradient of the inflated height (``∂z₀/∂x``, ``∂z₀/∂row``).
    Y : (H, W) float array
        Grey photo (linear).
    weights : (H, W) float array
        Data weights (0: unused pixel, e.g. saturated).
    ambient : (H, W) float array or float
        A, the ambient part of the model.
    gain : float
        G, light intensity times grey albedo (> 0).
    direction : (3,) float array
        Unit light direction (OpenGL frame).
    settings : RefineSettings, optional

    Returns
    -------
    delta : (H, W) float64 array
        Height correction (0 outside the mask), added to ``scale`` times the
        inflated height.
    info : dict
        ``height_scale`` (the scale of the result: 1 when the inflated start is kept),
        ``searched_height_scale`` (the scale the search found), ``iterations`` (Gauss–Newton
        steps run), ``kept`` (``"refined"``, or ``"inflated"``: no candidate lowered the
        measure ``keep`` names), ``kept_iteration`` (0: the scaled start); the data term
        ``sqrt(2 E_data)`` as ``data_error_before`` (the inflated start), ``_after`` (the
        result), ``_refined`` (the last iterate) and ``_trail`` (start, scaled start, each
        iterate); the same four of the symmetric weighted RMS of the relative residual as
        ``data_rms_*``; factorisations and CG iterations.
    """
    settings = settings or RefineSettings()
    L, index, rows, cols, _ = _laplacian(mask)
    Dx, Dy = difference_operators(index, rows, cols)
    amb = np.broadcast_to(np.asarray(ambient, np.float64), mask.shape)
    data = {"g0x": g0x[rows, cols], "g0y": g0y[rows, cols], "Y": Y[rows, cols],
            "w": weights[rows, cols].astype(np.float64), "A": amb[rows, cols], "G": float(gain),
            "d": np.asarray(direction, np.float64)}
    ops = (Dx, Dy, L)
    n = rows.size
    x = np.zeros(n)
    before = _rms(x, ops, data)
    scale = 1.0
    g0x, g0y = data["g0x"].copy(), data["g0y"].copy()
    if settings.scales is not None:
        # the global height scale first: the silhouette fixes the shape's outline, not its depth

        def cost(log_s):
            data["g0x"], data["g0y"] = g0x * np.exp(log_s), g0y * np.exp(log_s)
            return energy_and_gradient(x, ops, data, settings)[0]

        lo, hi = np.log(settings.scales[0]), np.log(settings.scales[1])
        grid = np.linspace(lo, hi, 9)
        best = grid[int(np.argmin([cost(v) for v in grid]))]
        step = grid[1] - grid[0]
        found = so.minimize_scalar(cost, bounds=(max(lo, best - step), min(hi, best + step)),
                                   method="bounded", options={"xatol": 1e-3})
        scale = float(np.exp(found.x))
        data["g0x"], data["g0y"] = g0x * scale, g0y * scale
    # the candidates the result is chosen from: the inflated start (scale 1, δ = 0), the scaled
    # start and every Gauss–Newton iterate, each with both measures of the shading error
    unscaled = dict(data, g0x=g0x, g0y=g0y)
    trail = [(np.zeros(n), 1.0, before, _data_error(x, ops, unscaled, settings)),
             (np.zeros(n), scale, _rms(x, ops, data), _data_error(x, ops, data, settings))]
    R = ((2.0 * settings.prior / n) * L + (2.0 * settings.smooth / n) * (L.T @ L)).tocsr()
    energy, grad = energy_and_gradient(x, ops, data, settings)
    iterations = factorisations = cg_steps = 0
    first = None  # the first step's factorisation preconditions the later steps' CG
    for _ in range(settings.max_iter):
        a_p, a_q, omega = _linearise(x, ops, data, settings)
        J = sp.diags(a_p) @ Dx + sp.diags(a_q) @ Dy
        Hm = (J.T @ sp.diags(omega) @ J + R).tocsc()
        step = None
        if first is not None:
            # the Hessian changes little between Gauss–Newton steps: a few preconditioned CG
            # iterations replace a new factorisation (an inexact Newton step; the line search follows)
            M = spla.LinearOperator(Hm.shape, matvec=first.solve, dtype=np.float64)
            count = [0]
            step, cg_info = spla.cg(Hm, -grad, x0=first.solve(-grad), rtol=_CG_RTOL, maxiter=_CG_MAXITER,
                                    M=M, callback=lambda xk: count.__setitem__(0, count[0] + 1))
            cg_steps += count[0]
            if cg_info != 0:
                step = None
        if step is None:
            first = factorize_spd(Hm)
            factorisations += 1
            step = first.solve(-grad)
        t = 1.0
        while t > 1e-3:
            e_new, g_new = energy_and_gradient(x + t * step, ops, data, settings)
            if e_new < energy:
                break
            t *= 0.5
        else:
            break
        iterations += 1
        x = x + t * step
        trail.append((x, scale, _rms(x, ops, data), _data_error(x, ops, data, settings)))
        done = energy - e_new < 1e-7 * abs(energy)
        energy, grad = e_new, g_new
        if done:
            break
    delta, info = _chosen(trail, settings.keep, mask.shape, rows, cols)
    info.update(searched_height_scale=scale, iterations=iterations, unknowns=int(rows.size),
                energy_after=float(energy), factorisations=factorisations, cg_iterations=cg_steps)
    return delta, info


def _chosen(trail, keep, shape, rows, cols):
    """(δ on the grid, its report) of the candidate ``keep`` picks from ``trail``, a list of
    ``(δ, scale, symmetric RMS, data term)``: start, scaled start, each iterate."""
    # the energy adds the prior and the smoothness to the data term, so its descent may raise
    # the data term: keep the candidate that lowers the chosen measure most, else the start
    if keep == "last":
        at = len(trail) - 1
    else:
        column = 3 if keep == "data" else 2
        at = min(range(len(trail)), key=lambda k: (trail[k][column], k))
    delta = np.zeros(shape)
    delta[rows, cols] = trail[at][0]
    return delta, {
        "height_scale": trail[at][1], "kept": "inflated" if at == 0 else "refined",
        "kept_iteration": max(at - 1, 0), "keep": keep,
        "data_error_before": trail[0][3], "data_error_after": trail[at][3], "data_error_refined": trail[-1][3],
        "data_rms_before": trail[0][2], "data_rms_after": trail[at][2], "data_rms_refined": trail[-1][2],
        "data_error_trail": [float(c[3]) for c in trail], "data_rms_trail": [float(c[2]) for c in trail]}


def _linearise(delta, ops, data, settings):
    """∂e/∂p, ∂e/∂q and the IRLS weights ω = w / (W sqrt(1 + (e/τ)²)) at δ."""
    p, q, s2, s, u, lit, e = _model(delta, ops, data)
    dx, dy, _ = data["d"]
    s3 = s2 * s
    a_p = np.where(lit, -dx / s - u * p / s3, 0.0)
    a_q = np.where(lit, dy / s - u * q / s3, 0.0)
    side = np.where(e > 0, settings.darker, 1.0)  # the one-sided weight a(e) of the module docstring
    omega = data["w"] * side / (float(data["w"].sum()) * np.sqrt(1.0 + (e / settings.tau) ** 2))
    return a_p, a_q, omega


def _data_error(delta, ops, data, settings):
    """The data term as an RMS-like figure, ``sqrt(2 E_data)``: the one-sided robust loss the
    refinement fits (the weighted RMS of the relative residual, darker pixels counting
    ``settings.darker``, for residuals below τ)."""
    e = _model(delta, ops, data)[-1]
    tau = settings.tau
    w = data["w"] * np.where(e > 0, settings.darker, 1.0)
    loss = float((w * tau * tau * (np.sqrt(1.0 + (e / tau) ** 2) - 1.0)).sum())
    return float(np.sqrt(2.0 * loss / max(float(data["w"].sum()), 1e-300)))


def _rms(delta, ops, data):
    """Weighted RMS of the relative residual ``(model − Y)/G``."""
    e = _model(delta, ops, data)[-1]
    w = data["w"]
    return float(np.sqrt((w * e * e).sum() / max(w.sum(), 1e-300)))

