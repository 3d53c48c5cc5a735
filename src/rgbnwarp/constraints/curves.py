"""The lengths every curve rule is relative to (:func:`step_size`, :func:`curve_lengths`), the
closure rule, and the types the processing returns (:class:`ProcessedCurves`,
:class:`WarpConstraints`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
import numpy as np
from ..errors import CurveError
from ..sketch import SNAP_FRACTION, Step
from .._shared.polyline import _closed_points, _dedup, project, signed_area
from ._smooth import SUPERSAMPLE, _raw_curve


__all__ = ['SNAP_DISTANCE', 'SPACING', 'FIXED_SPACING', 'CLOSE_DISTANCE', 'MAX_SAMPLES', 'MIN_TARGET_SAMPLES', 'SQUEEZE_RATIO', 'CurveLengths', 'curve_lengths', 'step_size', 'target_is_closed', 'WarpConstraints', 'ProcessedCurves']


#: Default snapping distance for L's ends, split points and skeleton ends
#: (fraction of the step size).
SNAP_DISTANCE = SNAP_FRACTION


#: Default spacing of the value samples along L and the skeletons (fraction of the step size).
SPACING = 1 / 24


#: Default spacing of the fixed (Hermite) samples along the fixed arc (fraction of the step size).
FIXED_SPACING = 1 / 10


#: Two samples closer than this (fraction of the step size) whose displacements
#: differ by more than their distance are "close sheets": the field would fold
#: or be near-singular.
CLOSE_DISTANCE = 1 / 100


#: Fewest value samples along L (scaled by ``density``; not with an explicit
#: ``spacing``): a short L sampled at :data:`SPACING` alone leaves the field
#: between its few samples to the Hermite samples, and it then changes by a few
#: per cent when the sampling doubles.
MIN_TARGET_SAMPLES = 36


#: Neighbouring samples along one curve whose sources are more than this many
#: times farther apart than they are squeeze the source onto the target so
#: hard that the field is near-singular there (close sheets along a curve): the
#: field's own close-sheet limit (:data:`rgbnwarp.field.CLOSE_SHEET_SQUEEZE`), so the
#: curves refuse what the field would warn of (a test keeps them equal; not imported,
#: so that the curves load without the field's compiled kernels).
SQUEEZE_RATIO = 8.0


#: Most constraint samples one step may ask for (the field's dense solve grows
#: as the cube of the count; the paper's Table 1 uses 46-155).
MAX_SAMPLES = 4000


@dataclass(frozen=True)
class CurveLengths:
    """The lengths (px) that the curve processing of one step works with.

    Build it with :func:`curve_lengths`; every field but ``size`` is either a
    default fraction of ``size`` or an explicit pixel override.

    Attributes
    ----------
    size : float
        The step's size (px): the square root of the area its drawn ROI encloses.
    supersample : float
        Supersampling spacing before smoothing; also the spacing of the processed
        polylines. The smoothing's reach is ``supersample * 2**LEVELS``.
    spacing : float
        Largest spacing of the value samples along L, the moving arc and the skeletons.
    fixed_spacing : float
        Largest spacing of the fixed (Hermite) samples along the fixed arc.
    snap : float
        Snapping distance of L's ends, split points and skeleton ends.
    close : float
        Close-sheet distance (see :data:`CLOSE_DISTANCE`).
    min_target_samples : float
        Fewest value samples along L (0 with an explicit ``spacing``); see
        :data:`MIN_TARGET_SAMPLES`.
    """

    size: float
    supersample: float
    spacing: float
    fixed_spacing: float
    snap: float
    close: float
    min_target_samples: float = 0.0

    def target_spacing(self, length: float) -> float:
        """The value-sample spacing along an L of ``length`` px."""
        if self.min_target_samples > 0:
            return min(self.spacing, length / self.min_target_samples)
        return self.spacing


def step_size(roi) -> float:
    """The size (px) of a step: the square root of the area its drawn ROI encloses.

    Parameters
    ----------
    roi : (N, 2) float array
        The drawn ROI, pixel ``(x, y)``.

    Returns
    -------
    float
        Scales with the drawing and does not depend on how many points it has,
        where it starts or which way it runs.
    """
    pts = _closed_points(_dedup(roi))
    return math.sqrt(abs(signed_area(pts))) if len(pts) >= 3 else 0.0


def curve_lengths(roi, *, spacing=None, fixed_spacing=None, snap_distance=None, density=1.0) -> CurveLengths:
    """The lengths for a step whose drawn ROI is ``roi``.

    Parameters
    ----------
    roi : (N, 2) float array
        The drawn ROI, pixel ``(x, y)``.
    spacing, fixed_spacing, snap_distance : float, optional
        Explicit pixel values; by default :data:`SPACING`, :data:`FIXED_SPACING`
        and :data:`SNAP_DISTANCE` times the step size.
    density : float
        Sample density relative to the default: 2 halves both default
        spacings (explicit ones are kept). The shape does not change.

    Returns
    -------
    CurveLengths

    Raises
    ------
    CurveError
        For a non-positive or non-finite option, or a snapping distance larger
        than the step itself.
    """
    size = step_size(roi)
    if not size > 0:
        raise CurveError(["roi: encloses no area; draw a closed loop around the region to deform"])
    if not (_is_number(density) and 0 < density <= 1000):
        raise CurveError([f"density: must be a number in (0, 1000], got {density!r}"])
    for name, value in (("spacing", spacing), ("fixed_spacing", fixed_spacing), ("snap_distance", snap_distance)):
        if value is not None and not (_is_number(value) and value > 0):
            raise CurveError([f"{name}: must be a positive number of pixels, got {value!r}"])
    if snap_distance is not None and snap_distance > size:
        raise CurveError(
            [
                f"snap_distance: {snap_distance:g} px is larger than the step itself (its ROI is "
                f"{size:.0f} px across); use a distance well below that, or leave it to the default "
                f"({SNAP_DISTANCE * size:.1f} px here)"
            ]
        )
    return CurveLengths(
        size=size,
        supersample=SUPERSAMPLE * size,
        spacing=float(spacing) if spacing is not None else SPACING * size / density,
        fixed_spacing=float(fixed_spacing) if fixed_spacing is not None else FIXED_SPACING * size / density,
        snap=float(snap_distance) if snap_distance is not None else SNAP_DISTANCE * size,
        close=CLOSE_DISTANCE * size,
        min_target_samples=0.0 if spacing is not None else MIN_TARGET_SAMPLES * density,
    )


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass
class ProcessedCurves:
    """The processed curves of one step, for drawing and for the seam mask.

    All are float64 ``(N, 2)`` pixel ``(x, y)`` polylines at about
    ``lengths.supersample`` spacing; closed ones have no repeated last point.

    Attributes
    ----------
    roi : closed, clockwise Ω^b.
    target : L (open: from foot P to foot Q; closed: clockwise).
    moving_arc : Ω₂^b from P to Q, or None for a closed L.
    fixed_arc : Ω₁^b from Q to P, or None for a closed L.
    target_boundary : closed, clockwise Λ^b (L then the fixed arc; L itself when closed).
    closed : bool, True for a full-object deformation.
    skeletons : list of (source, target) processed skeleton pairs.
    splits : (K, 2, 2) float array, corresponding split positions
        ``[k, 0]`` on L (or Λ^b) and ``[k, 1]`` on the moving arc (or the ROI).
    fixed_choice : str, how the fixed arc was chosen (for reports).
    pins : (P, 2, 2) float array, the pins ``[k, 0]`` target and ``[k, 1]`` source.
    """

    roi: np.ndarray
    target: np.ndarray
    moving_arc: np.ndarray | None
    fixed_arc: np.ndarray | None
    target_boundary: np.ndarray
    closed: bool
    skeletons: list = field(default_factory=list)
    splits: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    fixed_choice: str = ""
    pins: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))


@dataclass
class WarpConstraints:
    """Constraint samples and regions of one warping step (paper, section 5.1).

    Attributes
    ----------
    points : (M, 2) float64
        Value samples y_j in the target (on L and on target skeletons).
    displacements : (M, 2) float64
        ``c_j - y_j``, so that the inverse warp W(x) = x + F(x) reads
        ``W(y_j) = c_j`` (c_j on the moving arc / source skeleton).
    fixed : (K, 2) float64
        Samples x_i on the fixed arc: F(x_i) = 0 and DF(x_i) = 0.
    target_region : (H, W) bool
        Λ, pixel centres inside Λ^b.
    source_region : (H, W) bool
        Ω, pixel centres inside the ROI.
    uncovered : (H, W) bool
        Γ = Ω − Λ.
    curves : ProcessedCurves
    kinds : (M,) str array
        ``"boundary"``, ``"skeleton"`` or ``"pin"`` for each value sample.
    notes : list of str
        Things worth telling the user that are not errors.
    lengths : CurveLengths
        The lengths the step was processed with.
    feet : list of dict
        For an open L, one entry per foot (L's start, then its end): the angle
        at which L leaves the ROI, the smallest det(DW) found beside the foot,
        and how far that end of L was blended into the ROI to keep the field
        from folding there (:func:`rgbnwarp.constraints._feet.blend_feet`
        documents the keys). Empty for a closed L.
    """

    points: np.ndarray
    displacements: np.ndarray
    fixed: np.ndarray
    target_region: np.ndarray
    source_region: np.ndarray
    uncovered: np.ndarray
    curves: ProcessedCurves
    kinds: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype="<U8"))
    notes: list = field(default_factory=list)
    lengths: CurveLengths | None = None
    feet: list = field(default_factory=list)

    @property
    def sources(self):
        """(M, 2) float64, c_j = y_j + displacement_j."""
        return self.points + self.displacements

    @property
    def n_values(self) -> int:
        """Number of value samples (y_j plus fixed x_i), as in the paper's Table 1 'Samples'."""
        return len(self.points) + len(self.fixed)

    @property
    def n_hermite(self) -> int:
        """Number of samples with derivative constraints (the fixed ones)."""
        return len(self.fixed)


def _fmt(p):
    return f"({p[0]:.1f}, {p[1]:.1f})"


def target_is_closed(step: Step, lengths: CurveLengths | None = None) -> bool:
    """Whether ``step`` is a full-object deformation (a closed L).

    L is closed when ``fixed`` is ``"none"``, when its ends coincide (within
    the close-sheet distance), or when its ends are near each other (within
    the snapping distance, or no farther apart than twice L's median segment,
    as for a loop stored like the ROI without a repeated point) and L does
    not run from the ROI to the ROI (both ends within the snapping distance
    of the ROI). Like the ROI, a closed L needs no repeated last point.

    Parameters
    ----------
    step : Step
    lengths : CurveLengths, optional
        Default: :func:`curve_lengths` of the step's ROI.
    """
    if isinstance(step.fixed, str) and step.fixed == "none":
        return True
    t = step.target
    if not (isinstance(t, np.ndarray) and t.ndim == 2 and t.shape[1:] == (2,) and len(t) >= 4):
        return False
    if lengths is None:
        size = step_size(step.roi) if isinstance(step.roi, np.ndarray) and step.roi.ndim == 2 else 0.0
        if not size > 0:
            return bool(np.hypot(*(t[0] - t[-1])) <= 1e-9)
        lengths = curve_lengths(step.roi)
    gap = float(np.hypot(*(t[0] - t[-1])))
    if gap <= lengths.close:
        return True
    seg = np.hypot(*np.diff(t, axis=0).T)
    if gap > max(lengths.snap, 2.0 * float(np.median(seg))):
        return False
    dist = project(_raw_curve(step.roi, True), t[[0, -1]], closed=True)[0]
    return not bool(np.all(dist <= lengths.snap))
