"""Every length of curve processing as a fraction of the drawing's size (:func:`step_size`,
:func:`curve_lengths`), and the rule that says whether a step's L is closed
(:func:`target_is_closed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
import numpy as np
from ..errors import CurveError
from .._shared.polyline import _raw_curve, _closed_points, _dedup, project, signed_area


__all__ = ['SNAP_FRACTION', 'SUPERSAMPLE', 'SNAP_DISTANCE', 'SPACING', 'FIXED_SPACING', 'CLOSE_DISTANCE', 'MIN_TARGET_SAMPLES', 'CurveLengths', 'curve_lengths', 'step_size', 'target_is_closed']


#: Default snapping distance, as a fraction of the step's size (the square
#: root of the area its ROI encloses): L's ends, split points and skeleton ends
#: within it of a boundary are moved onto it, and an L whose ends are within
#: it of each other (away from the ROI) is closed. See :mod:`rgbnwarp.constraints`.
SNAP_FRACTION = 1 / 16
#: Supersampling spacing before smoothing (fraction of the step size), paper
#: section 5.1; the smoothing drops detail below ``2**LEVELS`` times this.
SUPERSAMPLE = 1 / 200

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
