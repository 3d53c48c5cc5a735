"""What curve processing returns: :class:`ProcessedCurves` and :class:`WarpConstraints`."""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np
# (imports of the other parts of the former module)
from ..sketch.lengths import CurveLengths


__all__ = ['MAX_SAMPLES', 'SQUEEZE_RATIO', 'WarpConstraints', 'ProcessedCurves']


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
    pairing : (split_l, split_m), the arc positions on L and on the moving curve that the
        samples are paired between (the splits in order; for a closed L without splits, L's
        start and the best-aligned start on the ROI), set with the samples; see
        :func:`rgbnwarp.constraints.pair_curves`.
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
    pairing: tuple | None = None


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
