"""L's feet: where an open L leaves the ROI steeply, its ends are blended into the ROI so that
the field does not fold there (issue 25; docs/curves.md, "L's feet").

Why the field folds there. At a foot P the fixed arc's last Hermite sample asks for F = 0 and
DF = 0, so DW(P) = I (section 5.1's C¹ border), and the C¹ join makes L leave P along the ROI
(:meth:`rgbnwarp.constraints.roi._Candidate._target`). An L drawn to leave the ROI at an
angle θ therefore turns by θ within the smoothing's reach of P, a few hundredths of the
step's size, and beyond that an outward L overhangs the fixed arc (a horn) while an inward
one runs beside it (a sliver). The interpolant is smooth at the scale of its samples (L's
every ``spacing``, the fixed arc's every ``fixed_spacing``: 4 and 10 hundredths of the size)
and held to DW = I along the fixed arc, so it cannot rotate DW as fast as the horn or the
sliver asks: it overshoots and det(DW) drops below zero there. Neither the pairing's
unit-speed reach, dropping L's first samples, nor denser Hermite samples changes the folds;
replacing L's steep first stretch by a gentler one removes them (benchmarks/README.md,
"L's feet").

What is done. The constraints are built as section 5.1 does; the field is fitted and det(DW)
= det(I + DF) is evaluated on lattices fixed to the drawing (:func:`_foot_folds`): within
:data:`FOOT_REACH` of each foot and, coarser, over the whole of Λ. Only where it folds beside
a foot (det <= 0) is that end of L blended into the ROI: its first stretch, up to ``b`` along
L, is replaced by a cubic that leaves the foot along the ROI and meets L with L's tangent (C¹
at both ends; :func:`blend_end`). ``b`` climbs the ladder :data:`FOOT_BLENDS` (fractions of the
step's size, at most :data:`FOOT_BLEND_MAX` of L's length) until det(DW) beside the foot is at
least :data:`FOOT_DET` and Λ folds nowhere; the best rung is kept, none if no rung helps. A
sketch whose field does not fold at L's feet is left exactly as section 5.1 processes it. The
fixed arc and its Hermite samples never change (F = 0, DF = 0 there); L beyond the blended
stretches is the processed L itself, vertex for vertex; the outline moves by at most the blend
length. Where section 5.1 refuses a step because its processed L crosses the fixed arc or
itself, or lies on the fixed arc (close sheets), beside a foot although the drawn L does not,
the same blends are tried before the refusal stands.

Conventions: points are (x, y) = (column, row) pixels, y down; ``L`` runs from its start foot
to its end foot and the fixed arc from the end foot back to the start, so that L followed by
the fixed arc is Λ^b, clockwise on screen. Lengths are fractions of the step's size.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
from scipy.spatial import cKDTree

from ..errors import CurveError
from .._shared.polyline import (_unit,
    arc_length, point_at, rasterize_polygon, resample, self_intersections)
from ..errors import FieldError
from ..field import HBRBFField

__all__ = ["FOOT_BLENDS", "FOOT_BLEND_MAX", "FOOT_REACH", "FOOT_DET", "FOOT_LATTICE", "FOOT_SCREEN", "FOOT_TIP", "FOOT_WHOLE",
           "FOOT_HANDLE", "blend_feet", "blend_end", "foot_tangents", "leaving_angle"]

#: Blend lengths tried, in order, at a foot where the field folds (fractions of the step's
#: size), each about 1.5 times the one before: from under L's sample spacing (1/24 of the size)
#: to half the size, then on by the same ratio up to :data:`FOOT_BLEND_MAX` of L.
FOOT_BLENDS = (0.03, 0.045, 0.07, 0.1, 0.15, 0.23, 0.35, 0.5)
#: Longest blend, as a fraction of L's length (at each foot: L's middle fifth is never touched;
#: the median blend of benchmarks/feet.py's family is 0.22 of L, the outline moving by 0.08).
FOOT_BLEND_MAX = 0.4
#: Radius (fraction of the step's size) of the disc around each foot where det(DW) is
#: evaluated: the folds of a steep foot reach about 0.3 of the size into the horn or the sliver.
FOOT_REACH = 0.35
#: det(DW) that a blend must reach beside its foot (a margin over 0 for the pipeline's coarse
#: grid, whose Jacobian is interpolated to 0.01 per entry).
FOOT_DET = 0.05
#: Lattice points per step size on which det(DW) is evaluated beside each foot (0.8 px at the
#: demo's step, about 6,000 points per foot); four times finer within :data:`FOOT_TIP`.
FOOT_LATTICE = 128
#: Smallest det(DW) beside both feet, on lattices twice as coarse, above which a step's feet are
#: not checked more closely (their folds start from det near 0 over tens of lattice points).
FOOT_SCREEN = 0.25
#: Radius (fraction of the step's size) of the finer lattice at the foot itself.
FOOT_TIP = 0.04
#: How many times coarser than beside the feet the lattice over the whole of Λ is.
FOOT_WHOLE = 2
#: Handle length of the blend's cubic, as a fraction of its chord (or of half the stretch it
#: replaces, when L doubles back and the chord is short), plus a quarter of that per 180
#: degrees the cubic turns (a hairpin's cubic needs longer handles to stay round).
FOOT_HANDLE = 0.25
#: Longer handles tried, in order, at the longest blend when a foot still folds there.
FOOT_ROUNDER = (0.35, 0.5)
_HANDLE_ARC = 0.5
_TURN_HANDLE = 0.25
#: Where, as fractions of the blend length, the cubic may join L.
_JOIN_FRACTIONS = (0.6, 0.7, 0.8, 0.9, 1.0)


@dataclasses.dataclass
class _Check:
    """det(DW) beside one foot."""

    min_det: float
    n_folded: int
    n_points: int
    spacing: float
    worst: tuple


def foot_tangents(fixed_arc):
    """Directions in which L leaves its start and its end foot, continuing the fixed arc (C¹).

    Parameters
    ----------
    fixed_arc : (K, 2) float array
        The fixed arc, from L's end foot back to its start foot.

    Returns
    -------
    t_start, t_end : (2,) float arrays
        Unit vectors: the fixed arc's direction arriving at L's start, and the reverse of
        its direction leaving L's end (the way L, read backwards, leaves that foot).
    """
    n = min(3, len(fixed_arc) - 1)
    t_start = _unit(fixed_arc[-1] - fixed_arc[-1 - n])
    t_end = _unit(fixed_arc[0] - fixed_arc[n])
    return t_start, t_end


def leaving_angle(L, tangent, along, outward_sign):
    """Angle (degrees) between the ROI's tangent at a foot and L's chord ``along`` px from it.

    Parameters
    ----------
    L : (N, 2) float array
        Starting at the foot.
    tangent : (2,) float array
        The ROI's direction at the foot, toward the moving arc.
    along : float
        Arc length of the chord (px).
    outward_sign : float
        +1 when the ROI's outward normal is ``tangent`` turned clockwise on screen, -1 when
        counter-clockwise.

    Returns
    -------
    angle : float
        In [0, 180]: 0 when L continues the ROI, 90 when it leaves it at a right angle.
    side : str
        ``"outward"`` or ``"inward"``.
    """
    chord = point_at(L, np.array([min(along, arc_length(L)[-1])]))[0] - L[0]
    normal = outward_sign * np.array([tangent[1], -tangent[0]])
    ang = math.degrees(math.atan2(float(np.dot(chord, normal)), float(np.dot(chord, tangent))))
    return abs(ang), ("outward" if ang >= 0 else "inward")


def blend_end(L, tangent, b, supersample, handle=FOOT_HANDLE):
    """``L`` with its first stretch (up to ``b`` px) replaced by a cubic leaving ``L[0]`` along ``tangent``.

    The cubic (Bézier) starts at the foot ``L[0]`` with direction ``tangent`` and ends on a
    vertex of L within ``b`` of the foot, with L's direction there: the result is C¹ at both
    ends, and L from that vertex on is kept as it is.

    Parameters
    ----------
    L : (N, 2) float array
        A processed open L (vertices about ``supersample`` apart), from the foot.
    tangent : (2,) float array
        Unit direction of the ROI at the foot (toward the moving arc).
    b : float
        Blend length along L (px).
    supersample : float
        Spacing of the new vertices (px).
    handle : float
        Handle length as a fraction of the chord (see :data:`FOOT_HANDLE`).

    Returns
    -------
    L : (M, 2) float array or None
        ``L`` itself when ``b`` is 0; None when L is too short for ``b``.
    used : float
        The blend's length along the original L (px): the cubic joins L at one of the
        vertices at :data:`_JOIN_FRACTIONS` of ``b``, the one where it bends least.
    """
    if b <= 0:
        return L, 0.0
    cum = arc_length(L)
    best = None
    # the cubic joins L at one of a few vertices up to b along it: the one whose cubic bends
    # least (joining L where it turns away from the blend would put a peak at the join)
    for f in _JOIN_FRACTIONS:
        k = int(np.searchsorted(cum, f * b, side="right")) - 1  # the last vertex within f * b
        if k < 2 or k > len(L) - 3:
            continue
        p0, p1 = L[0], L[k]
        d1 = _unit(L[k + 1] - L[k - 1])
        chord = float(np.hypot(*(p1 - p0)))
        u_chord = _unit(p1 - p0)
        # how far the cubic turns: from the foot's tangent to the chord and from the chord to
        # L's tangent (an S-shaped blend turns twice although its end tangents agree)
        turn = sum(math.acos(float(np.clip(np.dot(v, u_chord), -1.0, 1.0))) for v in (tangent, d1))
        h = max(chord, _HANDLE_ARC * cum[k]) * (handle + _TURN_HANDLE * turn / math.pi)
        a, c = p0 + h * tangent, p1 - h * d1
        u = np.linspace(0.0, 1.0, 65)[:, None]
        d = 3 * ((1 - u) ** 2 * (a - p0) + 2 * (1 - u) * u * (c - a) + u ** 2 * (p1 - c))
        dd = 6 * ((1 - u) * (c - 2 * a + p0) + u * (p1 - 2 * c + a))
        speed = np.hypot(d[:, 0], d[:, 1])
        kappa = float(np.max(np.abs(d[:, 0] * dd[:, 1] - d[:, 1] * dd[:, 0]) / np.maximum(speed, 1e-300) ** 3))
        if best is None or kappa < best[0]:
            best = (kappa, k, p0, a, c, p1, h, chord)
    if best is None:
        return None, 0.0
    _, k, p0, a, c, p1, h, chord = best
    u = np.linspace(0.0, 1.0, max(32, int(math.ceil(8 * (2 * h + chord) / supersample))))[:, None]
    bez = (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * a + 3 * (1 - u) * u ** 2 * c + u ** 3 * p1
    bez = resample(bez, supersample)
    return np.vstack([bez[:-1], L[k:]]), float(cum[k])


def _blend(L, blends, tangents, supersample, handles=(FOOT_HANDLE, FOOT_HANDLE)):
    """L with both ends blended (``blends`` = the longest blends, px, at its start and end;
    ``handles`` their cubics' handle fractions).

    Returns (L, the blend lengths used), or (None, None) when L is too short.
    """
    out, b0 = blend_end(L, tangents[0], blends[0], supersample, handles[0])
    if out is None:
        return None, None
    out, b1 = blend_end(out[::-1].copy(), tangents[1], blends[1], supersample, handles[1])
    return (None, None) if out is None else (out[::-1].copy(), (b0, b1))


def _loops(L, fixed_arc, supersample):
    """Where Λ^b = L + fixed arc crosses itself (L crossing itself or the fixed arc), away from
    the feet themselves (as :func:`rgbnwarp.constraints.roi._split_roi` counts them)."""
    hits = self_intersections(np.vstack([L, fixed_arc[1:-1]]), closed=True)
    if not len(hits):
        return hits
    near = 3.0 * supersample
    d = np.minimum(np.hypot(*(hits - L[0]).T), np.hypot(*(hits - L[-1]).T))
    return hits[d > near]


def _foot_folds(cons, feet, reach, spacing, whole=True):
    """det(DW) in Λ beside each foot and over the whole of Λ, from the field the constraints give.

    det is evaluated on square lattices fixed to the drawing (points inside Λ^b by the
    even-odd rule), so the same drawing is checked at the same places, and decided the same
    way, at any picture size: beside each foot, a lattice of ``spacing`` px over the disc of
    radius ``reach`` and one four times finer within :data:`FOOT_TIP` (where DF turns from the
    fixed arc's zero to what L asks for within a few hundredths of the size); over Λ, one
    :data:`FOOT_WHOLE` times coarser (folds that a steep foot causes farther along L).

    Returns a list of three :class:`_Check` (the start foot, the end foot, the whole of Λ; the
    last left out when ``whole`` is False), or None when the field cannot be fitted (the
    pipeline then reports why).
    """
    fixed = cons.fixed if len(cons.fixed) else None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # close sheets: the pipeline's own fit warns
            fld = HBRBFField.fit(cons.points, cons.displacements, fixed)
    except FieldError:
        return None
    boundary = cons.curves.target_boundary
    discs = []
    for r, h in ((reach, spacing), (FOOT_TIP * reach / FOOT_REACH, spacing / 4)):
        n = int(math.ceil(r / h))
        rows, cols = np.mgrid[-n:n + 1, -n:n + 1]
        discs.append((h, np.array([n, n]), rows, cols, rows * rows + cols * cols <= (r / h) ** 2))
    jobs = [[(p, *d) for d in discs] for p in feet]
    if not whole:
        jobs = jobs[:2]
    # the whole of Λ, on a coarser lattice anchored at the start foot
    h = spacing * FOOT_WHOLE
    lo = np.floor((boundary.min(axis=0) - feet[0]) / h)
    hi = np.ceil((boundary.max(axis=0) - feet[0]) / h)
    rows, cols = np.mgrid[int(lo[1]):int(hi[1]) + 1, int(lo[0]):int(hi[0]) + 1]
    if whole:
        jobs.append([(feet[0], h, -lo, rows, cols, np.ones(rows.shape, bool))])
    # Λ^b's outline itself, four times finer than the lattice beside the feet: the field can
    # fold on L while every lattice point inside stays unfolded, and the pipeline's pixels come
    # arbitrarily close to L
    rim = resample(np.vstack([boundary, boundary[:1]]), spacing / 4)
    rim_at = [rim[np.hypot(*(rim - p).T) <= reach] for p in feet] + [rim]
    out = []
    for j, parts in enumerate(jobs):
        pts = [rim_at[j]]
        for p, h, offset, rows, cols, keep in parts:
            # Λ^b in lattice units: lattice point (i, j) at "pixel centre" (i, j) + offset
            inside = rasterize_polygon((boundary - p) / h + offset, keep.shape) & keep
            pts.append(p + h * np.column_stack([cols[inside], rows[inside]]).astype(np.float64))
        q = np.vstack(pts)
        if not len(q):
            out.append(_Check(math.inf, 0, 0, parts[0][1], tuple(map(float, parts[0][0]))))
            continue
        _, J = fld.evaluate(q)
        det = (1.0 + J[:, 0, 0]) * (1.0 + J[:, 1, 1]) - J[:, 0, 1] * J[:, 1, 0]
        k = int(np.argmin(det))
        out.append(_Check(float(det[k]), int(np.count_nonzero(det <= 0.0)), len(q), parts[0][1],
                          (float(q[k, 0]), float(q[k, 1]))))
    return out


def _ladder(size, cap):
    """The blend lengths tried (px): :data:`FOOT_BLENDS` of the size, then on by the same ratio
    up to ``cap`` (a spike of L at its foot takes twice its length to cut)."""
    out = [f * size for f in FOOT_BLENDS if f * size < cap]
    ratio = FOOT_BLENDS[-1] / FOOT_BLENDS[-2]
    while out and out[-1] * ratio < cap:
        out.append(out[-1] * ratio)
    return out + [cap]


def _finite(x):
    """``x``, or None where it is not finite (a foot with no pixel of Λ beside it)."""
    return float(x) if math.isfinite(x) else None


def _fmt_det(x):
    return "n/a" if x is None else f"{x:.2f}"


def _score(checks, blends):
    """Order of merit of a rung: fewest folded points (beside the feet and over Λ), then fewest
    feet below :data:`FOOT_DET`, then the shortest blends."""
    return (sum(c.n_folded for c in checks), sum(c.min_det < FOOT_DET for c in checks[:2]), sum(blends))


def _departure(new, old, supersample):
    """Largest distance (px) between two polylines, both ways (a Hausdorff distance)."""
    a = resample(new, 0.5 * supersample)
    b = resample(old, 0.5 * supersample)
    return max(float(cKDTree(b).query(a)[0].max()), float(cKDTree(a).query(b)[0].max()))


def _within_blends(L, L0, blends, ss):
    """Whether each blended stretch of ``L`` stays within its own blend length of ``L0``'s
    (so the outline never moves by more than the blend, at most FOOT_BLEND_MAX of L)."""
    return all(b == 0 or _departure(_end_stretch(L, b + 2 * ss, k), _end_stretch(L0, b + 2 * ss, k), ss) <= b
               for k, b in enumerate(blends))


def _end_stretch(L, b, end):
    """The first (``end`` 0) or last (1) ``b`` px of ``L`` (the whole of L when b covers it)."""
    cum = arc_length(L)
    if end == 0:
        return L[: int(np.searchsorted(cum, b)) + 1]
    return L[int(np.searchsorted(cum, cum[-1] - b, side="right")) - 1:]


def blend_feet(base, problem, curves, assemble, lengths):
    """Blend L's ends into the ROI where the field folds beside them; report what was done.

    Parameters
    ----------
    base : WarpConstraints or None
        The step as section 5.1 processes it (open L), or None when that is refused with
        ``problem``.
    problem : CurveError or None
        Why ``base`` is None: beside a foot, the processed L crosses the fixed arc or itself
        although the drawn L does not, or its samples and the fixed arc's are close sheets
        (its ``points`` say where). Raised again when a point is not beside a foot or no
        blend removes it.
    curves : ProcessedCurves
        The processed curves (L from its start foot to its end foot).
    assemble : callable
        ``assemble(L, curves)`` builds the step's constraints for another L (splits,
        skeletons, samples, regions); it may raise :class:`~rgbnwarp.errors.CurveError`.
    lengths : CurveLengths

    Returns
    -------
    WarpConstraints
        ``base`` itself when nothing folds beside the feet (or no blend helps), else the
        constraints of the blended L. Its ``feet`` holds one dict per foot with keys
        ``end`` ("start"/"end" of L as processed), ``at`` ([x, y] px), ``leaves_at_deg`` and
        ``side`` (how L leaves the ROI: the angle between the ROI's tangent toward the moving
        arc and L's chord over the smoothing's reach, and whether L goes out of or into the
        ROI), ``min_det_before``/``folded_before`` (det(DW) beside the foot as section 5.1
        alone gives it, and how many checked points have det <= 0; None if that L was refused
        or its field could not be fitted), ``problem_before`` (the refusal, or None),
        ``min_det``/``folded`` (the same for the result), ``checked_points`` and
        ``check_spacing_px`` (the lattice), ``blend_px`` and ``blend_fraction_of_target``
        (how far along L that end was blended into the ROI, px and as a fraction of the
        length of section 5.1's L; 0 when untouched), ``departure_px`` and
        ``departure_fraction_of_target`` (the largest distance between the new L and section
        5.1's, both ways), ``samples_on_blend`` (L's value samples that lie on the blended
        stretch) and ``rungs_tried``.

    Conventions
    -----------
    Pixel ``(x, y)``, y down; L from its start foot to its end foot, the fixed arc back.

    Raises
    ------
    CurveError
        ``problem``, when no blend removes it.
    """
    L0, fixed_arc = curves.target, curves.fixed_arc
    size, ss = lengths.size, lengths.supersample
    length = float(arc_length(L0)[-1])
    feet = [L0[0].copy(), L0[-1].copy()]
    tangents = foot_tangents(fixed_arc)
    # the angle at which L leaves the ROI, read over the smoothing's reach (16 supersamples)
    reach_angle = 16.0 * ss
    sides = [leaving_angle(L0, tangents[0], reach_angle, 1.0),
             leaving_angle(L0[::-1].copy(), tangents[1], reach_angle, -1.0)]
    cap = FOOT_BLEND_MAX * length
    ladder = _ladder(size, cap)
    reach, spacing = FOOT_REACH * size, size / FOOT_LATTICE
    if base is not None:
        # a screen on lattices twice as coarse first: a foot that is far from folding there
        # (det(DW) >= FOOT_SCREEN) is not looked at more closely (most drawings; a quarter of
        # the cost)
        first = _foot_folds(base, feet, reach, 2 * spacing, whole=False)
        if first is not None and min(c.min_det for c in first) < FOOT_SCREEN:
            first = _foot_folds(base, feet, reach, spacing)
        if first is None or all(c.n_folded == 0 for c in first[:2]):
            base.feet = _entries(first, first, (0.0, 0.0), base, L0, feet, sides, None, (0, 0), length, ss)
            return base
        need = [c.n_folded > 0 for c in first[:2]]
        best = (_score(first, (0.0, 0.0)), base, (0.0, 0.0), first)
    else:
        first = None
        need = [False, False]
        for q in problem.points:
            d = [float(np.hypot(*(np.asarray(q) - f))) for f in feet]
            k = int(np.argmin(d))
            if d[k] > reach:
                raise problem
            need[k] = True
        best = None

    search = _Search(L0, curves, assemble, tangents, feet, reach, spacing, ss, need, ladder, best)
    search.climb()
    search.halfway_back()
    search.rounder()
    if search.best is None:
        raise problem
    _, chosen, blends, checks = search.best
    chosen.feet = _entries(first, checks, blends, chosen, L0, feet, sides, problem, tuple(search.tried),
                           length, ss)
    chosen.notes += [_note(e) for e in chosen.feet if e["blend_px"] > 0 or e["folded_before"]]
    return chosen


def _note(e):
    """The report's line for a foot that was blended, or that folds and no blend helped."""
    head = (f"L's {e['end']} at ({e['at'][0]:.1f}, {e['at'][1]:.1f}) leaves the ROI at "
            f"{e['leaves_at_deg']:.0f} degrees ({e['side']})")
    if e["blend_px"] > 0:
        why = (f"smallest det(DW) beside it {_fmt_det(e['min_det_before'])} -> {_fmt_det(e['min_det'])}"
               if e["problem_before"] is None else
               f"else: {e['problem_before']}; now smallest det(DW) beside it {_fmt_det(e['min_det'])}")
        return (f"{head}: blended into the ROI over {e['blend_px']:.1f} px "
                f"({100 * e['blend_fraction_of_target']:.0f} % of L; the outline moves by at most "
                f"{e['departure_px']:.1f} px) so that the warp does not fold there ({why})")
    return (f"{head} and the warp folds beside it (smallest det(DW) {_fmt_det(e['min_det_before'])}); "
            f"no blend into the ROI up to {100 * FOOT_BLEND_MAX:.0f} % of L removed the folds: "
            "redraw that end of L to leave the ROI less steeply")


@dataclasses.dataclass
class _Search:
    """The blends tried at L's feet, and the best so far: ``best`` is (score, constraints,
    blends, checks) or None, ``need`` which feet still fold, ``rung`` each foot's place on
    ``ladder`` (-1: not blended), ``tried`` how many blends each foot was given."""

    L0: np.ndarray
    curves: object
    assemble: object
    tangents: tuple
    feet: list
    reach: float
    spacing: float
    ss: float
    need: list
    ladder: list
    best: tuple | None
    rung: list = dataclasses.field(default_factory=lambda: [-1, -1])
    tried: list = dataclasses.field(default_factory=lambda: [0, 0])

    def attempt(self, targets, handles=(FOOT_HANDLE, FOOT_HANDLE)):
        """Build and check L blended by ``targets`` (px per foot); (checks, trial, blends) or None."""
        L0, ss, fixed_arc = self.L0, self.ss, self.curves.fixed_arc
        L, blends = _blend(L0, targets, self.tangents, ss, handles)
        if L is None or not _within_blends(L, L0, blends, ss):
            return None
        loops = _loops(L, fixed_arc, ss)
        if len(loops):  # the other foot may loop too (beside a foot, section 5.1 counts none)
            for q in loops:
                d = [float(np.hypot(*(q - f))) for f in self.feet]
                if min(d) <= self.reach:
                    self.need[int(np.argmin(d))] = True
            return None
        new_curves = dataclasses.replace(self.curves, target=L, target_boundary=np.vstack([L, fixed_arc[1:-1]]),
                                         skeletons=[], splits=np.zeros((0, 2, 2)))
        try:
            trial = self.assemble(L, new_curves)
        except CurveError:
            return None
        checks = _foot_folds(trial, self.feet, self.reach, self.spacing)
        return None if checks is None else (checks, trial, blends)

    @staticmethod
    def done(checks, k):
        """Whether foot ``k`` is done: det(DW) beside it reaches FOOT_DET and Λ folds nowhere (a
        steep foot can fold Λ beyond its own disc)."""
        return checks[k].n_folded == 0 and checks[k].min_det >= FOOT_DET and checks[2].n_folded == 0

    def all_done(self, checks):
        return all(self.done(checks, k) for k in (0, 1))

    def keep(self, got, always=False):
        """Keep ``got`` (an :meth:`attempt`) as the best when it scores better (or ``always``)."""
        checks, trial, blends = got
        if always or self.best is None or _score(checks, blends) < self.best[0]:
            self.best = (_score(checks, blends), trial, blends, checks)

    def targets(self):
        return tuple(self.ladder[r] if r >= 0 else 0.0 for r in self.rung)

    def climb(self):
        """Each foot that folds climbs the ladder a rung at a time, until none folds."""
        while True:
            advanced = False
            for k in (0, 1):
                if self.need[k] and self.rung[k] + 1 < len(self.ladder):
                    self.rung[k] += 1
                    self.tried[k] += 1
                    advanced = True
            if not advanced:
                return
            got = self.attempt(self.targets())
            if got is None:
                continue
            self.keep(got)
            checks = got[0]
            # (a foot that folds once the other is blended needs its blend too: when section
            # 5.1's own L was refused, nothing was known of it)
            self.need = [checks[k].n_folded > 0 or (self.need[k] and not self.done(checks, k)) for k in (0, 1)]
            if not any(self.need):
                return

    def halfway_back(self):
        """The ladder climbs by half each rung: once it succeeds, one rung halfway back (the
        geometric mean) is tried, and kept when it succeeds too."""
        if self.best is None or not self.all_done(self.best[3]):
            return
        ladder, blends = self.ladder, self.best[2]
        back = [math.sqrt(ladder[r - 1] * ladder[r]) if r > 0 and blends[k] > 0 else blends[k]
                for k, r in enumerate(self.rung)]
        if back != list(blends):
            got = self.attempt(tuple(back))
            if got is not None and self.all_done(got[0]):
                self.keep(got, always=True)
                self.tried = [t + (b > 0) for t, b in zip(self.tried, back)]

    def rounder(self):
        """A foot still folding at the longest blend: the same blend with rounder cubics (longer
        handles spread the turn that a hairpin's short blend packs beside the foot)."""
        if self.best is None or self.all_done(self.best[3]):
            return
        for handle in FOOT_ROUNDER:
            handles = tuple(handle if self.rung[k] >= 0 and not self.done(self.best[3], k) else FOOT_HANDLE
                            for k in (0, 1))
            got = self.attempt(self.targets(), handles)
            self.tried = [t + (h != FOOT_HANDLE) for t, h in zip(self.tried, handles)]
            if got is None:
                continue
            self.keep(got)
            if self.all_done(self.best[3]):
                return


def _entries(first, checks, blends, chosen, L0, feet, sides, problem, tried, length, ss):
    """The ``feet`` report of :func:`blend_feet` (one dict per foot)."""
    out = []
    boundary = chosen.points[chosen.kinds == "boundary"]
    for k in (0, 1):
        b = blends[k]
        dep, on_blend = 0.0, 0
        if b > 0:
            dep = _departure(_end_stretch(chosen.curves.target, b + 2 * ss, k), _end_stretch(L0, b + 2 * ss, k), ss)
            if len(boundary):
                d = cKDTree(_end_stretch(chosen.curves.target, b, k)).query(boundary)[0]
                on_blend = int(np.count_nonzero(d <= ss))
        c0 = first[k] if first is not None else None
        c1 = checks[k] if checks is not None else None
        out.append({
            "end": "start" if k == 0 else "end",
            "at": [float(feet[k][0]), float(feet[k][1])],
            "leaves_at_deg": round(sides[k][0], 2),
            "side": sides[k][1],
            "min_det_before": None if c0 is None else _finite(c0.min_det),
            "folded_before": None if c0 is None else c0.n_folded,
            "problem_before": None if problem is None or b == 0 else str(problem),
            "min_det": None if c1 is None else _finite(c1.min_det),
            "folded": None if c1 is None else c1.n_folded,
            "checked_points": None if c1 is None else c1.n_points,
            "check_spacing_px": None if c1 is None else float(c1.spacing),
            "blend_px": float(b),
            "blend_fraction_of_target": float(b / length),
            "departure_px": dep,
            "departure_fraction_of_target": dep / length,
            "samples_on_blend": on_blend,
            "rungs_tried": tried[k],
        })
    return out
