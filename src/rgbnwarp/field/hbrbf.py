"""The Hermite–Birkhoff RBF warping field (paper section 5.2).

Each displacement component F_k is a scalar interpolant with the Duchon kernel
psi(v) = |v|^3 and a linear polynomial,

    F_k(p) = sum_i [alpha_i psi(p - x_i) - <beta_i, grad psi(p - x_i)>]
           + sum_j gamma_j psi(p - y_j) + <a, p> + b,

that takes the prescribed displacement at every value sample y_j, takes the
fixed displacement (zero by default) at every Hermite sample x_i **and** has a
zero gradient there (the C^1 join with the untouched outside of the region of
interest). Both components share one symmetric indefinite system, factored
once with LAPACK's Bunch–Kaufman LDL^T (``dsytrf``) and solved for two
right-hand sides (``dsytrs``); its reciprocal condition number comes from
``dsycon``.

Conventions: all points, displacements and query positions are pixel
coordinates (x, y) = (column, row), y down; the centre of pixel [row, col] is at
(x=col, y=row). ``J[..., i, j] = dF_i / dx_j`` is the Jacobian of the
displacement F, not of the inverse map W(x) = x + F(x) (that is J + I).

Coordinates are normalised (centred on the samples' bounding box and scaled to
[-1, 1]) before the system is built: the interpolant does not change (psi is
homogeneous of degree 3 and the polynomial space is affine invariant), but the
raw pixel-coordinate system has a condition number near 1e18.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field as dc_field

import numpy as np

from ..errors import FieldError, InputError, RGBNWarpWarning
from .._shared import parallel as _parallel
from . import _kernels
from ._grid import (CHECK_EVERY, GRID_TOL, HESSIAN_TOL, _cell_pixels, _check_origin, _check_shape, _check_step, _dilate,
                    _error_sample, _grid_errors, _near_cells, catmull_rom_weights)
from scipy.linalg import lapack


__all__ = [
    "HBRBFField",
    "FitReport",
    "GridField",
    "COARSE_STEP",
]

#: Recommended lattice spacing for ``on_grid(step=...)`` in the pipeline, chosen
#: with ``benchmarks/field.py --steps``: with the default ``tol`` refinement,
#: steps 2 to 12 all keep the displacement within 0.006 px of the exact field
#: on the paper's configurations; 6 to 12 cost about the same (the exact lattice
#: and checks shrink as 1/step^2 while the refined band near the samples grows)
#: and 8 had the smallest error of them; 16 misses 0.01 px on three of the four
#: configurations (error spots between checked cells). See benchmarks/README.md, "The warping field".
COARSE_STEP = 8

# Two samples closer than this are the same point (merged when their
# prescribed displacements agree, an error otherwise).
SAME_POINT_PX = 1e-6
# Displacements that differ by less than this are "equal" when merging.
SAME_DISPLACEMENT_PX = 1e-9
# "Close sheets" (DESIGN.md, Correspondence): samples closer than this fraction
# of the samples' extent (so the same at any picture size) whose sources come in
# the opposite order (the segment between them turned by more than 135 degrees:
# W folds there), or more than CLOSE_SHEET_SQUEEZE times farther apart than they are.
CLOSE_SHEET_FRACTION = 0.005
CLOSE_SHEET_SQUEEZE = 8.0
# Only a numerically zero reciprocal condition number is fatal by itself:
# nearly coincident samples that agree give tiny rcond but an accurate field.
# Whether the solve is usable is decided by the constraint residuals below.
RCOND_MIN = 0.0
# Constraint residual tolerated after the solve (pixels, and px/px for gradients).
RESIDUAL_MAX = 1e-6
# A dense system beyond this size does not fit comfortably in memory/time.
MAX_UNKNOWNS = 20_000


@dataclass(frozen=True)
class FitReport:
    """What :meth:`HBRBFField.fit` did and how well the constraints hold.

    Attributes
    ----------
    n_values : int
        Value samples y_j used (after merging exact duplicates).
    n_hermite : int
        Hermite (fixed, zero-Jacobian) samples x_i used.
    n_unknowns : int
        Size of the symmetric system (n_values + 3 n_hermite + 3).
    n_merged : int
        Input samples dropped because they repeated another sample exactly
        (same place, same displacement).
    rcond : float
        LAPACK ``dsycon`` estimate of the reciprocal 1-norm condition number of
        the normalised system.
    condition : float
        ``1 / rcond``.
    value_residuals : (n_values + n_hermite,) float array
        ``|F(p) - prescribed|`` in pixels at every value and Hermite sample,
        measured by evaluating the fitted field.
    jacobian_residuals : (n_hermite,) float array
        Largest ``|dF_i/dx_j|`` at every Hermite sample (should be 0).
    max_value_residual_px, max_jacobian_residual : float
        Their maxima (0.0 when empty).
    closest_pair : tuple or None
        ``(label_a, label_b, distance_px)`` of the two closest samples whose
        prescribed displacements differ (labels like ``"points[3]"`` or
        ``"fixed[0]"``, indices into the arrays given to ``fit``).
    centre : (2,) float array
        Centre c of the normalisation u = (x - c) / scale.
    scale : float
        Its scale in pixels.
    """

    n_values: int
    n_hermite: int
    n_unknowns: int
    n_merged: int
    rcond: float
    condition: float
    value_residuals: np.ndarray = dc_field(repr=False)
    jacobian_residuals: np.ndarray = dc_field(repr=False)
    max_value_residual_px: float
    max_jacobian_residual: float
    closest_pair: tuple | None
    centre: np.ndarray = dc_field(repr=False)
    scale: float

    def to_dict(self):
        """JSON-ready summary (no per-sample arrays)."""
        return {
            "n_values": self.n_values,
            "n_hermite": self.n_hermite,
            "n_unknowns": self.n_unknowns,
            "n_merged": self.n_merged,
            "rcond": float(self.rcond),
            "condition": float(self.condition),
            "max_value_residual_px": float(self.max_value_residual_px),
            "max_jacobian_residual": float(self.max_jacobian_residual),
            "closest_pair": None
            if self.closest_pair is None
            else [self.closest_pair[0], self.closest_pair[1], float(self.closest_pair[2])],
        }


@dataclass(frozen=True)
class GridField:
    """The field on every pixel centre of a window; unpacks as ``F, J = grid``.

    Attributes
    ----------
    displacement : (H, W, 2) float64 array
        F at pixel centres; ``displacement[r, c]`` is F(x0 + c, y0 + r).
    jacobian : (H, W, 2, 2) float64 array
        ``jacobian[r, c, i, j] = dF_i/dx_j`` (of F, not of W = x + F).
    step : int
        Lattice spacing that was evaluated exactly (1: every pixel exactly).
    origin : (int, int)
        (x0, y0), pixel coordinates of the window's top-left pixel centre.
    max_error_px : float
        Largest ``|F_coarse - F_exact|`` (Euclidean, pixels) measured on the
        checked pixels: lattice-cell centres, every pixel of the cells that
        border refined ones or hold a sample, and a low-discrepancy pixel
        sequence (every pixel for windows up to 4096 pixels). An estimate of
        the true maximum over the window (equal to it in the benchmarks
        wherever cells were refined, up to 20 % low on very smooth fields);
        0.0 for step 1.
    max_jacobian_error : float
        Largest absolute difference of a Jacobian entry on the same sample.
    hessian : (H, W, 2, 3) float64 array or None
        With ``on_grid(hessian=True)`` only: ``hessian[r, c, k] = (∂²F_k/∂x², ∂²F_k/∂x∂y,
        ∂²F_k/∂y²)`` (px⁻¹), upsampled from the exact lattice like the Jacobian and exact in
        the refined cells (the scale depth model, :mod:`rgbnwarp.transport.depth`).
    max_hessian_error : float
        Largest absolute difference of a Hessian entry on the same sample (0.0 for step 1 or
        without the Hessian).
    """

    displacement: np.ndarray
    jacobian: np.ndarray
    step: int
    origin: tuple
    max_error_px: float
    max_jacobian_error: float = 0.0
    hessian: np.ndarray | None = dc_field(default=None, repr=False)
    max_hessian_error: float = 0.0

    def __iter__(self):
        yield self.displacement
        yield self.jacobian


def _as_points(name, value, *, allow_empty=False):
    """(N, 2) finite float64 copy of a point array, or FieldError naming it."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FieldError(f"{name}: expected an (N, 2) array of numbers (x, y), got {type(value).__name__}") from exc
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise FieldError(f"{name}: expected shape (N, 2) (one (x, y) pair per row), got {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise FieldError(f"{name}: is empty; give at least one (x, y) row")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise FieldError(
            f"{name}[{i}] = {arr[i].tolist()} is not finite ({int(bad.sum())} non-finite rows); "
            "remove NaN/inf entries before fitting"
        )
    return np.ascontiguousarray(arr)


def _query(q):
    """``(leading shape, (N, 2) contiguous float64)`` of the query positions ``q`` ((..., 2),
    pixel (x, y)), or InputError naming ``q``."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 1 or q.shape[-1] != 2:
        raise InputError(f"q: expected an (N, 2) array of pixel positions (x, y), got shape {q.shape}")
    flat = np.ascontiguousarray(q.reshape(-1, 2))
    if not np.isfinite(flat).all():
        raise InputError("q: contains NaN or inf; pass finite pixel positions")
    return q.shape[:-1], flat


# Below this many pixel x sample pairs (~0.5 ms on one core) a batch of points
# is evaluated on one thread.
_SERIAL_PAIRS = 500_000


def _serial(q, vals, herm):
    """Whether the batch of points q is small enough for one thread (see _SERIAL_PAIRS)."""
    return q.shape[0] * (vals.shape[0] + 2 * herm.shape[0]) < _SERIAL_PAIRS


def _eval_points(q, norm, vals, herm, poly, F, J):
    if _serial(q, vals, herm):
        _kernels.field_eval_points_serial(q, norm, vals, herm, poly, F, J)
    else:
        _parallel.run(_kernels.field_eval_points, q, norm, vals, herm, poly, F, J, chunk=_parallel.BLOCKS)


def _hessian_points(q, norm, vals, herm, out):
    if _serial(q, vals, herm):
        _kernels.field_hessian_points_serial(q, norm, vals, herm, out)
    else:
        _parallel.run(_kernels.field_hessian_points, q, norm, vals, herm, out, chunk=_parallel.BLOCKS)


def _fmt(p):
    return f"({p[0]:.6g}, {p[1]:.6g})"


def _check_off_one_line(Y):
    """FieldError when the (normalised) value samples Y all lie on one line: without gradient
    constraints the linear part is fixed by the value samples alone."""
    sv = np.linalg.svd(Y - Y.mean(axis=0), compute_uv=False)
    if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
        raise FieldError(
            f"all {Y.shape[0]} value samples lie on one line, so the field's linear part is undetermined; "
            "add a sample off that line or fixed samples (e.g. the fixed ROI boundary)"
        )


def _constraint_residuals(field, M, K):
    """The fitted field's misses of its constraints, measured with the evaluation kernel itself:
    (|F - target| per value and Hermite sample, max |DF| per Hermite sample, their maxima)."""
    q = np.concatenate([field.points, field.fixed])
    F = np.empty((q.shape[0], 2))
    J = np.empty((q.shape[0], 2, 2))
    _eval_points(q, field._norm, field._vals, field._herm, field._poly, F, J)
    target = np.concatenate([field.displacements, field.fixed_displacements])
    vres = np.sqrt(((F - target) ** 2).sum(axis=1))
    jres = np.abs(J[M:]).reshape(K, 4).max(axis=1) if K else np.zeros(0)
    max_v = float(vres.max()) if vres.size else 0.0
    max_j = float(jres.max()) if jres.size else 0.0
    return vres, jres, max_v, max_j


class HBRBFField:
    """A fitted C^1 displacement field F: R^2 -> R^2 (paper section 5.2).

    Build it with :meth:`fit`; evaluate with ``field(q)``, :meth:`jacobian`,
    :meth:`evaluate` (both at once) or :meth:`on_grid` (a pixel window).

    Conventions: pixel coordinates (x, y) = (column, row), y down.

    Attributes
    ----------
    points, displacements : (M, 2) float arrays
        Value samples used (after merging duplicates) and their displacements.
    fixed, fixed_displacements : (K, 2) float arrays
        Hermite samples used and their displacements.
    report : FitReport
    """

    def __init__(self, *args, **kwargs):
        raise TypeError("build an HBRBFField with HBRBFField.fit(points, displacements, fixed=...)")

    # -- fitting -------------------------------------------------------------

    @classmethod
    def fit(cls, points, displacements, fixed=None, *, fixed_displacements=None):
        """Fit the field to value samples and fixed (Hermite) samples.

        Parameters
        ----------
        points : (M, 2) float array
            Value samples y_j, pixel (x, y).
        displacements : (M, 2) float array
            Prescribed F(y_j), pixels (c_j - y_j: W(y_j) = c_j).
        fixed : (K, 2) float array, optional
            Hermite samples x_i where F = ``fixed_displacements`` and DF = 0.
        fixed_displacements : (K, 2) float array, optional
            F(x_i); zero when omitted.

        Returns
        -------
        HBRBFField

        Raises
        ------
        FieldError
            Bad shapes or non-finite values, fewer than 3 samples, a point given
            twice with different displacements, a fixed sample on top of a
            displaced one, value samples on one line with no fixed samples
            (the linear part is undetermined), too many samples, or an
            ill-conditioned system whose solution misses the constraints by
            more than 1e-6 px (names the pair of samples asking for the
            steepest field).

        Warns
        -----
        RGBNWarpWarning
            "Close sheets": two samples closer than 1 px whose displacements
            differ by more than their distance (the warp folds between them).
            If such samples make the solve miss its constraints by more than
            1e-6 px, a FieldError names the steepest pair instead.
    
        Examples
        --------
        >>> import numpy as np
        >>> pts = np.array([[10.0, 10.0], [30.0, 10.0], [20.0, 30.0]])
        >>> field = HBRBFField.fit(pts, [[2.0, 0.0]] * 3, fixed=[[20.0, 60.0]])
        >>> F, J = field.evaluate(pts)
        >>> np.allclose(F, [2.0, 0.0]), np.allclose(field.jacobian([[20.0, 60.0]]), 0.0)
        (True, True)
    """
        P, D, X, XD = _fit_inputs(points, displacements, fixed, fixed_displacements)
        labels = [f"points[{i}]" for i in range(P.shape[0])] + [f"fixed[{i}]" for i in range(X.shape[0])]
        allp = np.concatenate([P, X])
        alld = np.concatenate([D, XD])
        is_fixed = np.concatenate([np.zeros(P.shape[0], bool), np.ones(X.shape[0], bool)])
        idx, dist, ddist = _merge_samples(allp, alld, is_fixed, labels)
        n_merged = int(allp.shape[0] - idx.size)
        vidx = idx[~is_fixed[idx]]
        hidx = idx[is_fixed[idx]]
        M, K = vidx.size, hidx.size
        n_unknowns = M + 3 * K + 3

        # Normalisation: bounding-box centre, half the largest extent -> [-1, 1].
        used = allp[idx]
        lo, hi = used.min(axis=0), used.max(axis=0)
        centre = 0.5 * (lo + hi)
        scale = 0.5 * float((hi - lo).max())
        U = (allp - centre) / scale
        Y = U[vidx]
        Xn = U[hidx]
        if K == 0:
            _check_off_one_line(Y)

        closest_pair, offending, sheet_warning = _close_sheets(
            allp, alld, labels, idx, dist[np.ix_(idx, idx)], ddist[np.ix_(idx, idx)], scale)
        A, rhs = _build_system(Y, Xn, alld[vidx], alld[hidx])
        coef, rcond = _solve(A, rhs, f"steepest pair of samples: {offending}")

        self = object.__new__(cls)
        self.points = P[vidx]
        self.displacements = D[vidx]
        self.fixed = X[hidx - P.shape[0]]
        self.fixed_displacements = XD[hidx - P.shape[0]]
        self._norm = np.array([centre[0], centre[1], 1.0 / scale])
        self._vals, self._herm, self._poly = _pack(Y, Xn, coef, M, K)

        vres, jres, max_v, max_j = _constraint_residuals(self, M, K)
        if not (max_v <= RESIDUAL_MAX and max_j <= RESIDUAL_MAX):
            raise FieldError(
                f"the field's linear system is ill-conditioned: the fitted field misses its constraints by "
                f"{max_v:.2e} px (Jacobian {max_j:.2e}; reciprocal condition {rcond:.2e}; steepest pair "
                f"of samples: {offending}); "
                "samples closer than about a pixel with different displacements ('close sheets') cause this: "
                "resample the curves more sparsely or move them apart"
            )
        self.report = FitReport(
            n_values=M,
            n_hermite=K,
            n_unknowns=n_unknowns,
            n_merged=n_merged,
            rcond=float(rcond),
            condition=float(1.0 / rcond) if rcond > 0 else float("inf"),
            value_residuals=vres,
            jacobian_residuals=jres,
            max_value_residual_px=max_v,
            max_jacobian_residual=max_j,
            closest_pair=closest_pair,
            centre=centre,
            scale=scale,
        )
        if sheet_warning is not None:  # only once the fit succeeded (an error says it all otherwise)
            warnings.warn(sheet_warning, RGBNWarpWarning, stacklevel=2)
        return self

    # -- evaluation ------------------------------------------------------------

    def __repr__(self):
        r = self.report
        return f"HBRBFField(n_values={r.n_values}, n_hermite={r.n_hermite}, rcond={r.rcond:.2e})"

    def evaluate(self, q):
        """Displacement and Jacobian at arbitrary points, in one fused pass.

        Parameters
        ----------
        q : (N, 2) float array
            Pixel positions (x, y); any leading shape (..., 2) is accepted and kept.

        Returns
        -------
        F : (N, 2) float64 array
            Displacements in pixels.
        J : (N, 2, 2) float64 array
            ``J[n, i, j] = dF_i/dx_j`` (analytic).
        """
        lead, flat = _query(q)
        F = np.empty((flat.shape[0], 2))
        J = np.empty((flat.shape[0], 2, 2))
        _eval_points(flat, self._norm, self._vals, self._herm, self._poly, F, J)
        return F.reshape(*lead, 2), J.reshape(*lead, 2, 2)

    def __call__(self, q):
        """Displacement F(q), (N, 2) float64 pixels, at pixel positions q (N, 2) (x, y)."""
        return self.evaluate(q)[0]

    def jacobian(self, q):
        """Jacobian (N, 2, 2), ``J[n, i, j] = dF_i/dx_j``, at pixel positions q (N, 2) (x, y)."""
        return self.evaluate(q)[1]

    @property
    def _hessian_tables(self):
        """(hvals (M, 4), hherm (K, 12)): the Hessian kernels' tables (rgbnwarp.field._kernels)."""
        tables = self.__dict__.get("_htables")
        if tables is None:
            v, h = self._vals, self._herm
            hvals = np.ascontiguousarray(np.concatenate([v[:, :2], v[:, 4:6]], axis=1))
            hherm = np.ascontiguousarray(np.concatenate([h[:, :2], h[:, 4:10], 2.0 * h[:, 6:10]], axis=1))
            tables = self.__dict__["_htables"] = (hvals, hherm)
        return tables

    def hessian(self, q):
        """Second derivatives of F at pixel positions q (N, 2) (x, y), analytic.

        Returns
        -------
        (N, 2, 3) float64 array
            ``H[n, k] = (∂²F_k/∂x², ∂²F_k/∂x∂y, ∂²F_k/∂y²)`` in px⁻¹ (any leading shape of
            ``q`` is kept). The field is C² away from the Hermite samples; on a Hermite
            sample itself the value is the limit along no direction (the direction terms
            vanish there).

        Conventions: pixel (x, y) = (column, row), y down.
        """
        lead, flat = _query(q)
        out = np.empty((flat.shape[0], 2, 3))
        _hessian_points(flat, self._norm, *self._hessian_tables, out)
        return out.reshape(*lead, 2, 3)

    def _hessian_grid_exact(self, x0, y0, step, H, W):
        out = np.empty((H, W, 2, 3))
        args = (float(x0), float(y0), float(step), W, self._norm, *self._hessian_tables,
                out.reshape(H * W, 2, 3))
        if H * W * (self._vals.shape[0] + 2 * self._herm.shape[0]) < _SERIAL_PAIRS:
            _kernels.field_hessian_grid_serial(*args)
        else:
            _parallel.run(_kernels.field_hessian_grid, *args, chunk=_parallel.BLOCKS)
        return out

    def _hessian_pixels(self, rows, cols, x0, y0):
        """Exact second derivatives (n, 2, 3) at window pixels (rows, cols); no validation."""
        q = np.empty((rows.size, 2))
        q[:, 0] = cols
        q[:, 0] += x0
        q[:, 1] = rows
        q[:, 1] += y0
        out = np.empty((rows.size, 2, 3))
        _hessian_points(q, self._norm, *self._hessian_tables, out)
        return out

    def _grid_exact(self, x0, y0, step, H, W):

        F = np.empty((H, W, 2))
        J = np.empty((H, W, 2, 2))
        args = (float(x0), float(y0), float(step), W, self._norm, self._vals, self._herm, self._poly,
                F.reshape(H * W, 2), J.reshape(H * W, 2, 2))
        if H * W * (self._vals.shape[0] + 2 * self._herm.shape[0]) < _SERIAL_PAIRS:
            _kernels.field_eval_grid_serial(*args)
        else:
            _parallel.run(_kernels.field_eval_grid, *args, chunk=_parallel.BLOCKS)
        return F, J

    def on_grid(self, shape, step=1, *, origin=(0, 0), tol=GRID_TOL, jacobian="interpolate",
                hessian=False):
        """The field at every pixel centre of a window.

        Parameters
        ----------
        shape : (int, int)
            (H, W) pixels of the window.
        step : int, default 1
            1: exact evaluation at every pixel. ``step > 1``: exact evaluation
            on a lattice with that spacing (plus one ring of nodes outside the
            window), Catmull–Rom upsampling of the displacement (which
            reproduces linear fields) and of its Jacobian, then exact
            re-evaluation of the lattice cells where the upsampled result
            misses the exact one (see ``tol``).
            :data:`COARSE_STEP` is the recommended coarse spacing.
        origin : (int, int), default (0, 0)
            (x0, y0): pixel coordinates of the window's top-left pixel centre,
            so ``F[r, c] = F(x0 + c, y0 + r)``.
        tol : float or None, default 0.01
            Target largest error with ``step > 1`` (pixels for F, px/px for
            any Jacobian entry). The exact field is also evaluated at the
            centre pixel of every lattice cell within 16 px of a sample and of
            every third cell (in each direction) elsewhere; a cell whose centre
            misses by more than ``tol / 2``, and its eight neighbours, are
            evaluated exactly at every pixel. The cubic's error concentrates within a few
            pixels of the samples (the field is only C^1 at Hermite samples),
            so few cells are refined. None: no refinement (plain upsampling).
        jacobian : {"interpolate", "differentiate"}
            With ``step > 1``: upsample the exact lattice Jacobian with the same
            cubic (default; more accurate: benchmarks/README.md, "The warping field") or differentiate the
            upsampled displacement (exactly consistent with it).
        hessian : bool
            Also the second derivatives (``GridField.hessian``): exact on the lattice,
            upsampled with the same cubic as the Jacobian, exact in the refined cells; a
            checked cell whose Hessian misses by more than ``HESSIAN_TOL * tol / 2`` (px⁻¹)
            is refined too (so F and DF may be exact in more cells than without it);
            ``max_hessian_error`` is measured on the same pixel sample.

        Returns
        -------
        GridField
            Unpacks as ``F, J``: F (H, W, 2), J (H, W, 2, 2) of F. Its
            ``max_error_px`` is measured against the exact field at the cell
            centres and at a further pixel sample (every pixel of windows up to
            4096 pixels).
        """

        H, W = _check_shape(shape)
        step = _check_step(step)
        x0, y0 = _check_origin(origin)
        if tol is not None and not (np.isfinite(tol) and tol > 0):
            raise InputError(f"tol: expected a positive number of pixels or None, got {tol!r}")
        if jacobian not in ("interpolate", "differentiate"):
            raise InputError(f"jacobian: expected 'interpolate' or 'differentiate', got {jacobian!r}")
        if step == 1:
            F, J = self._grid_exact(x0, y0, 1, H, W)
            Hs = self._hessian_grid_exact(x0, y0, 1, H, W) if hessian else None
            return GridField(F, J, 1, (x0, y0), 0.0, 0.0, Hs, 0.0)

        F, J, Hs = self._upsampled(x0, y0, step, H, W, jacobian, hessian)
        ef, ej, eh = self._check_and_refine(F, J, Hs, x0, y0, step, tol)
        return GridField(F, J, step, (x0, y0), ef, ej, Hs, eh)

    def _upsampled(self, x0, y0, step, H, W, jacobian, hessian):
        """F, J (and the Hessian, or None) of the window: exact on the lattice with one ring of
        nodes outside, Catmull–Rom upsampled to every pixel."""
        Hl = (H - 1) // step + 4
        Wl = (W - 1) // step + 4
        GF, GJ = self._grid_exact(x0 - step, y0 - step, step, Hl, Wl)
        w, dw = catmull_rom_weights(step)
        F = np.empty((H, W, 2))
        _parallel.run(_kernels.cubic_upsample, GF, w, w, F, chunk=_parallel.BLOCKS)
        if jacobian == "interpolate":
            J = np.empty((H, W, 2, 2))
            _parallel.run(_kernels.cubic_upsample, GJ.reshape(Hl, Wl, 4), w, w, J.reshape(H, W, 4), chunk=_parallel.BLOCKS)
        else:
            Jx = np.empty((H, W, 2))
            Jy = np.empty((H, W, 2))
            _parallel.run(_kernels.cubic_upsample, GF, w, dw, Jx, chunk=_parallel.BLOCKS)
            _parallel.run(_kernels.cubic_upsample, GF, dw, w, Jy, chunk=_parallel.BLOCKS)
            J = np.stack([Jx, Jy], axis=-1)
        Hs = None
        if hessian:
            GH = self._hessian_grid_exact(x0 - step, y0 - step, step, Hl, Wl)
            Hs = np.empty((H, W, 2, 3))
            _parallel.run(_kernels.cubic_upsample, GH.reshape(Hl, Wl, 6), w, w, Hs.reshape(H, W, 6),
                          chunk=_parallel.BLOCKS)
            del GH
        return F, J, Hs

    def _check_and_refine(self, F, J, Hs, x0, y0, step, tol):
        """Measure the upsampled window against the exact field (cell centres and a pixel sample)
        and, with ``tol``, evaluate exactly every pixel of the cells that miss it (and their
        neighbours), in place; returns the largest remaining errors of F, J and the Hessian."""
        H, W = F.shape[:2]
        hessian = Hs is not None
        # Cell-centre check. The cubic's error concentrates near the samples
        # (the field is only C^1 at Hermite samples, C^2 at value samples), so
        # every cell within NEAR_PX of a sample is checked at its centre pixel,
        # and every third cell in each direction elsewhere.
        ncy = (H + step - 1) // step
        ncx = (W + step - 1) // step
        centres = np.concatenate([self.points, self.fixed]) - (x0, y0)
        check = _near_cells(centres, step, ncy, ncx)
        check[::CHECK_EVERY, ::CHECK_EVERY] = True
        cy, cx = np.nonzero(check)
        cr = np.minimum(cy * step + step // 2, H - 1)
        cc = np.minimum(cx * step + step // 2, W - 1)
        # ... plus the pixels of the cells holding samples and pseudo-random ones.
        rows, cols = _error_sample(H, W, step, centres)
        n_c = cr.size
        rows, cols = np.concatenate([cr, rows]), np.concatenate([cc, cols])
        ef, ej = _grid_errors(F, J, rows, cols, *self._eval_pixels(rows, cols, x0, y0))
        if hessian:  # its error on the same sample (the refined cells are made exact below)
            eh = np.abs(Hs[rows, cols] - self._hessian_pixels(rows, cols, x0, y0)).reshape(-1, 6).max(axis=1)
        refined = np.zeros((ncy, ncx), bool)
        if tol is not None:
            bad_c = (ef[:n_c] > 0.5 * tol) | (ej[:n_c] > 0.5 * tol)
            if hessian:  # and the second derivatives (their own tolerance, see HESSIAN_TOL)
                bad_c |= eh[:n_c] > 0.5 * HESSIAN_TOL * tol
            if bad_c.any():
                bad = np.zeros((ncy, ncx), bool)
                bad[cy[bad_c], cx[bad_c]] = True
                refined = _dilate(bad, 1)
                rr, rc = _cell_pixels(refined, step, H, W)
                # ... and every pixel of the unrefined cells that touch refined
                # ones, where the largest remaining errors sit: one evaluation
                # for both (one parallel region fewer).
                ring = _dilate(refined, 1) & ~refined
                gr, gc = _cell_pixels(ring, step, H, W)
                Fx, Jx = self._eval_pixels(np.concatenate([rr, gr]), np.concatenate([rc, gc]), x0, y0)
                F[rr, rc], J[rr, rc] = Fx[: rr.size], Jx[: rr.size]
                done = refined[rows // step, cols // step]
                ef[done] = 0.0
                ej[done] = 0.0
                er, jr = _grid_errors(F, J, gr, gc, Fx[rr.size :], Jx[rr.size :])
                ef = np.concatenate([ef, er])
                ej = np.concatenate([ej, jr])
                if hessian:
                    Hx = self._hessian_pixels(np.concatenate([rr, gr]), np.concatenate([rc, gc]), x0, y0)
                    Hs[rr, rc] = Hx[: rr.size]
                    eh[done] = 0.0
                    eh = np.concatenate([eh, np.abs(Hs[gr, gc] - Hx[rr.size :]).reshape(-1, 6).max(axis=1)])
        return float(ef.max()), float(ej.max()), float(eh.max()) if hessian else 0.0

    def _eval_pixels(self, rows, cols, x0, y0):
        """Exact F (n, 2), J (n, 2, 2) at window pixels (rows, cols); no validation."""
        q = np.empty((rows.size, 2))
        q[:, 0] = cols
        q[:, 0] += x0
        q[:, 1] = rows
        q[:, 1] += y0
        F = np.empty((rows.size, 2))
        J = np.empty((rows.size, 2, 2))
        _eval_points(q, self._norm, self._vals, self._herm, self._poly, F, J)
        return F, J


def _fit_inputs(points, displacements, fixed, fixed_displacements):
    """The fit's inputs checked: (P, D, X, XD) float64 arrays, at least 3 samples, within
    MAX_UNKNOWNS (before any O(n^2) work)."""
    P = _as_points("points", points, allow_empty=True)
    D = _as_points("displacements", displacements, allow_empty=True)
    if P.shape[0] != D.shape[0]:
        raise FieldError(
            f"points and displacements must have the same number of rows, got {P.shape[0]} and {D.shape[0]}"
        )
    if fixed is None:
        if fixed_displacements is not None:
            raise FieldError("fixed_displacements given without fixed points; pass fixed=(K, 2) as well")
        X = np.zeros((0, 2))
    else:
        X = _as_points("fixed", fixed, allow_empty=True)
    if fixed_displacements is None:
        XD = np.zeros_like(X)
    else:
        XD = _as_points("fixed_displacements", fixed_displacements, allow_empty=True)
        if XD.shape[0] != X.shape[0]:
            raise FieldError(
                f"fixed and fixed_displacements must have the same number of rows, "
                f"got {X.shape[0]} and {XD.shape[0]}"
            )
    n_in = P.shape[0] + X.shape[0]
    if n_in < 3:
        raise FieldError(
            f"need at least 3 samples (points + fixed) to fit a field with a linear part, got {n_in}; "
            "sample the curves more densely"
        )
    n_unknowns = P.shape[0] + 3 * X.shape[0] + 3
    if n_unknowns > MAX_UNKNOWNS:
        raise FieldError(
            f"{P.shape[0]} value samples and {X.shape[0]} fixed samples give a {n_unknowns}-unknown dense system "
            f"(limit {MAX_UNKNOWNS}); sample the curves more sparsely"
        )
    return P, D, X, XD


def _merge_samples(allp, alld, is_fixed, labels):
    """Merge repeated samples that agree; refuse the ones that do not.

    Returns
    -------
    idx : (n,) int array
        The samples kept (a value sample on a fixed one that agrees is implied by it).
    dist, ddist : (N, N) float arrays
        Pairwise distances of the positions (inf on the diagonal) and of the displacements,
        in pixels (reused for the close-sheet check).
    """
    diff = allp[:, None, :] - allp[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    ddiff = alld[:, None, :] - alld[None, :, :]
    ddist = np.sqrt(np.einsum("ijk,ijk->ij", ddiff, ddiff))
    np.fill_diagonal(dist, np.inf)
    keep = np.ones(allp.shape[0], bool)
    ii, jj = np.nonzero(np.triu(dist < SAME_POINT_PX, 1))
    for i, j in zip(ii.tolist(), jj.tolist()):
        if not (keep[i] and keep[j]):
            continue
        same_disp = ddist[i, j] <= SAME_DISPLACEMENT_PX * max(1.0, np.abs(alld[i]).max())
        if is_fixed[i] != is_fixed[j]:
            a, b = (i, j) if not is_fixed[i] else (j, i)  # a: value sample, b: fixed
            if same_disp:
                keep[a] = False  # implied by the fixed sample
                continue
            raise FieldError(
                f"{labels[a]} {_fmt(allp[a])} lies on {labels[b]} {_fmt(allp[b])} but asks for displacement "
                f"{_fmt(alld[a])} where the field is fixed to {_fmt(alld[b])}; a fixed sample cannot move: "
                "remove the point or keep the moving curve away from the fixed boundary"
            )
        if same_disp:
            keep[j] = False
            continue
        raise FieldError(
            f"{labels[i]} and {labels[j]} are the same point {_fmt(allp[i])} with different displacements "
            f"{_fmt(alld[i])} and {_fmt(alld[j])}; remove one of them (a field has one value per point)"
        )
    idx = np.flatnonzero(keep)
    if idx.size < 3:
        raise FieldError(
            f"need at least 3 distinct samples, got {idx.size} after merging repeated points; "
            "sample the curves more densely"
        )
    return idx, dist, ddist


def _close_sheets(allp, alld, labels, idx, sub_d, sub_dd, scale):
    """(closest pair, steepest pair in words, close-sheet warning or None) of the kept samples.

    Close sheets (warning, DESIGN.md "Correspondence"): samples under CLOSE_SHEET_FRACTION
    of the extent apart whose sources (p + displacement) come in the opposite order, so that
    W = x + F reverses the segment between them (a fold), or are squeezed onto them more
    than CLOSE_SHEET_SQUEEZE times. The "offending" pair is the one that asks for the
    steepest field, |delta displacement| / distance.
    """
    differ = sub_dd > SAME_DISPLACEMENT_PX
    closest_pair = None
    if differ.any():
        masked = np.where(differ, sub_d, np.inf)
        a, b = np.unravel_index(int(np.argmin(masked)), masked.shape)
        closest_pair = (labels[idx[a]], labels[idx[b]], float(sub_d[a, b]))

    def pair(a, b):
        return (f"{labels[idx[a]]} {_fmt(allp[idx[a]])} -> {_fmt(alld[idx[a]])} and "
                f"{labels[idx[b]]} {_fmt(allp[idx[b]])} -> {_fmt(alld[idx[b]])}, {sub_d[a, b]:.3g} px apart "
                f"with displacements {sub_dd[a, b]:.3g} px apart")

    slope = sub_dd / sub_d
    a, b = np.unravel_index(int(np.argmax(slope)), slope.shape)
    offending = pair(a, b)
    close_px = CLOSE_SHEET_FRACTION * 2.0 * scale
    near = (sub_d < close_px) & (sub_dd > sub_d)
    sheet_warning = None
    if near.any():
        a_i, b_i = np.nonzero(np.triu(near, 1))
        dp = allp[idx[b_i]] - allp[idx[a_i]]
        dc = dp + alld[idx[b_i]] - alld[idx[a_i]]
        ndp, ndc = np.hypot(*dp.T), np.hypot(*dc.T)
        # turned by more than 135 degrees (a reversal; a quarter turn is a shear W may make)
        bad = (np.einsum("ij,ij->i", dp, dc) < -math.sqrt(0.5) * ndp * ndc) | (ndc > CLOSE_SHEET_SQUEEZE * ndp)
        if bad.any():
            k = int(np.argmax(np.where(bad, sub_dd[a_i, b_i] / sub_d[a_i, b_i], -np.inf)))
            sheet_warning = (
                f"close sheets: {int(bad.sum())} sample pair(s) closer than {close_px:.3g} px read their "
                f"sources in the opposite order or from much farther apart, e.g. "
                f"{pair(int(a_i[k]), int(b_i[k]))}; the warp folds there: keep the curves further apart"
            )
    return closest_pair, offending, sheet_warning


def _solve(A, rhs, conflict):
    """Bunch–Kaufman LDLᵀ of the symmetric system (``dsytrf``), its reciprocal condition
    (``dsycon``) and the solution for both right-hand sides (``dsytrs``); a singular system
    is a FieldError naming ``conflict`` (the steepest pair of samples)."""
    anorm = float(np.abs(A).sum(axis=0).max())
    # The blocked (level-3) factorisation needs the optimal workspace; the
    # default minimal one falls back to the unblocked code, ~30x slower here.
    lwork = max(A.shape[0], int(lapack.dsytrf_lwork(A.shape[0], lower=0)[0]))
    ldu, ipiv, info = lapack.dsytrf(A, lower=0, lwork=lwork, overwrite_a=1)
    if info > 0:
        raise FieldError(
            f"the field's linear system is exactly singular ({conflict}); "
            "samples that nearly coincide must ask for nearly the same displacement: remove or merge them"
        )
    rcond, _ = lapack.dsycon(ldu, ipiv, anorm, lower=0)
    if not rcond > RCOND_MIN:
        raise FieldError(
            f"the field's linear system is numerically singular (reciprocal condition {rcond:.2e}; {conflict}); "
            "samples closer than about a pixel with different displacements ('close sheets') cause this: "
            "resample the curves more sparsely or move them apart"
        )
    coef, info = lapack.dsytrs(ldu, ipiv, rhs, lower=0)
    return coef, rcond


def _build_system(Y, X, dy, dx):
    """Symmetric Hermite–Birkhoff system in normalised coordinates.

    Unknown order (and row order): gamma_j (values at y), alpha_i (values at x),
    beta_i (two gradient unknowns per x, interleaved), a (2), b. Blocks:
    psi(p_l - p_m); -d_n psi(p_l - x_i); -d_n d_m psi(x_l - x_i); [p, 1] and
    [e_n, 0]. The gradient rows apply d/dp to F, whose beta part is
    -<beta, grad psi>, so every block is its own transpose's partner.
    """
    M, K = Y.shape[0], X.shape[0]
    Pts = np.concatenate([Y, X])
    nv = M + K
    n = nv + 2 * K + 3
    A = np.zeros((n, n))
    d = Pts[:, None, :] - Pts[None, :, :]  # p_l - p_m
    r = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
    A[:nv, :nv] = r**3
    if K:
        dv = Pts[:, None, :] - X[None, :, :]  # p_l - x_i, (nv, K, 2)
        rv = r[:, M:]
        # -d_n psi(p_l - x_i) = -3 |v| v_n
        A[:nv, nv : nv + 2 * K] = (-3.0 * rv[:, :, None] * dv).reshape(nv, 2 * K)
        A[nv : nv + 2 * K, :nv] = A[:nv, nv : nv + 2 * K].T
        dg = dv[M:]  # x_l - x_i, (K, K, 2)
        rg = rv[M:]
        with np.errstate(divide="ignore", invalid="ignore"):
            outer = np.where(rg[:, :, None, None] > 0, dg[:, :, :, None] * dg[:, :, None, :] / rg[:, :, None, None], 0.0)
        hess = 3.0 * (rg[:, :, None, None] * np.eye(2) + outer)  # (l, i, n, m)
        A[nv : nv + 2 * K, nv : nv + 2 * K] = -hess.transpose(0, 2, 1, 3).reshape(2 * K, 2 * K)
    o = nv + 2 * K
    A[:nv, o : o + 2] = Pts
    A[:nv, o + 2] = 1.0
    if K:
        A[nv : nv + 2 * K, o : o + 2] = np.tile(np.eye(2), (K, 1))
    A[o:, :o] = A[:o, o:].T
    rhs = np.zeros((n, 2))
    rhs[:M] = dy
    rhs[M:nv] = dx
    return A, rhs


def _pack(Y, X, coef, M, K):
    """Kernel tables (see the comments of rgbnwarp.field._kernels)."""
    nv = M + K
    w = coef[:M]
    vals = np.ascontiguousarray(np.concatenate([Y, w, 3.0 * w], axis=1))
    alpha = coef[M:nv]
    beta = coef[nv : nv + 2 * K].reshape(K, 2, 2)  # [i, n, k]
    bk = beta.transpose(0, 2, 1).reshape(K, 4)  # [i, (k, n)]
    herm = np.ascontiguousarray(np.concatenate([X, alpha, 3.0 * alpha, 3.0 * bk], axis=1))
    o = nv + 2 * K
    poly = np.ascontiguousarray(coef[o : o + 3].T)  # (2, 3): a_x, a_y, b per component
    return vals, herm, poly
