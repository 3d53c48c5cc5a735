"""The ROI's checks and its split where L's feet land (section 5.1): simple loops, snapping, the
lobes of a self-crossing ROI.
"""

from __future__ import annotations

import math
import numpy as np
from ..errors import CurveError
from .._shared.polyline import (_crossings,
    _dedup, _sub_arc, arc_length, point_at, project, rasterize_polygon, self_intersections,
    signed_area)
from ._smooth import LEVELS, _raw_curve, _SmoothLoop
# (imports of the other parts of the former module)
from .curves import ProcessedCurves, _fmt
from ._feet import FOOT_BLEND_MAX


def _snap_end(L, roi, end, lengths, where, name="start"):
    """Make one end of L land on the ROI: trim an overshoot or bend a shortfall.

    ``end`` is 0 (first point) or -1 (last point); ``name`` is what the user calls
    that end in messages (``"start"`` or ``"end"`` as drawn: :func:`_feet` may have
    turned L round). Returns the new L.
    """
    if end == -1:
        return _snap_end(L[::-1], roi, 0, lengths, where, name=name)[::-1]
    snap = lengths.snap
    cum = arc_length(L)
    # Overshoot: L crosses the ROI within the snapping distance of its end.
    head = L[: int(np.searchsorted(cum, snap, side="right")) + 1]  # the segments starting within snap
    hits = [h for h in _crossings(head, False, roi, True) if cum[h[1]] <= snap]
    if hits:
        pt, i, _ = max(hits, key=lambda h: cum[h[1]])
        return _dedup(np.vstack([pt, L[i + 1 :]]))
    dist, _, foot = project(roi, L[:1], closed=True)
    d = float(dist[0])
    if d > snap:
        raise CurveError(
            [
                f"{where}.target: the {name} of L {_fmt(L[0])} is {d:.1f} px from the ROI boundary "
                f"(snap_distance {snap:.1f} px); redraw L so that it {name}s on the ROI, "
                "or raise snap_distance"
            ]
        )
    return _bend_start(L, foot[0], lengths, cum)


def _bend_start(curve, point, lengths, cum=None):
    """``curve`` with its first stretch bent smoothly (C¹, smoothstep) so that it starts at ``point``."""
    cum = arc_length(curve) if cum is None else cum
    d = float(np.hypot(*(point - curve[0])))
    if d == 0.0:
        return curve
    reach = min(cum[-1] / 2, max(4 * d, 8 * lengths.supersample))
    w = np.clip(1.0 - cum / reach, 0.0, 1.0)
    w = w * w * (3 - 2 * w)  # smoothstep: C1 join with the untouched part
    return curve + w[:, None] * (point - curve[0])


def _canonical_roi(roi):
    """The drawn ROI as :func:`_raw_curve` reads it, clockwise on screen.

    Together with the orientation rule for L in :func:`_feet`, this makes the
    result independent of the direction either curve was drawn in.
    """
    R = _raw_curve(roi, True)
    return R[::-1].copy() if signed_area(R) < 0 else R


def _check_simple_target(L, closed, where):
    hits = self_intersections(L, closed=closed)
    if len(hits):
        raise CurveError(
            [f"{where}.target: L crosses itself near {_fmt(hits[0])}; redraw L without loops"]
        )


def _taper(x):
    """1 at x = 0 with zero slope, 0 from x = 1 on (reversed smoothstep)."""
    x = np.clip(x, 0.0, 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


class _Candidate:
    """One way of splitting the ROI: which raw arc is fixed, and the L and arcs it gives.

    Conventions: ``fixed_first`` False means the arc from P forward to Q (in
    the drawn ROI's orientation) moves, True that it stays fixed. Curves are
    returned with L and the moving arc running P -> Q, the fixed arc Q -> P.
    """

    def __init__(self, loop, L_raw, fixed_first):
        self.loop, self.L_raw = loop, L_raw
        self.sign = -1.0 if fixed_first else 1.0
        self.rp, self.rq = (float(x) for x in loop.anchor_positions)
        if fixed_first:
            self.moving = loop.sub_arc(self.rq, self.rp)[::-1].copy()
            self.fixed = loop.sub_arc(self.rp, self.rq)[::-1].copy()
        else:
            self.moving = loop.sub_arc(self.rp, self.rq)
            self.fixed = loop.sub_arc(self.rq, self.rp)
        self.fixed_first = fixed_first
        self._L = None

    @property
    def L(self):
        if self._L is None:
            self._L = self._target()
        return self._L

    def _target(self):
        """L cut from the smoothed Λ^b, joined to the fixed arc with C¹ continuity.

        The raw target boundary (raw L plus the raw fixed arc) is smoothed
        exactly as the ROI was (:class:`_SmoothLoop`, anchored at L's feet P
        and Q), and L is cut out between the images of P and Q. So an L drawn
        along the ROI's own vertices gives back the moving arc exactly (the
        identity of section 5.1), and L joins the fixed arc smoothly. Where L
        meets the fixed arc, the two smoothings differ by a small offset δ
        (and tangent difference ε) between Λ^b's and the ROI's versions of the
        fixed arc; the fixed arc is the ROI's (it must not move), and L absorbs
        δ + t·ε over its first ``2 · supersample · 2**LEVELS`` px with a zero-slope
        taper, so that it starts on the ROI's foot with the fixed arc's
        tangent (the field then needs no kink there: F = 0 and DF = 0 on the
        fixed arc, section 5.1).
        """
        loop, L_raw = self.loop, self.L_raw
        R = loop.raw
        sp, sq = loop.anchors
        if self.fixed_first:
            fixed = _sub_arc(R, sp, sq)  # P -> Q stays
            raw = np.vstack([fixed, L_raw[::-1][1:-1]])
            i_q = len(fixed) - 1
        else:
            fixed = _sub_arc(R, sq, sp)  # Q -> P stays
            raw = np.vstack([L_raw, fixed[1:-1]])
            i_q = len(L_raw) - 1
        # raw[0] is P; Q's position along raw Λ^b (repeated vertices add no length,
        # so it is also its position on _raw_curve(raw), which drops them)
        tb = _SmoothLoop(_raw_curve(raw, True), (0.0, arc_length(raw)[i_q]), loop.supersample)
        tp, tq = tb.anchor_positions
        L = tb.sub_arc(tq, tp)[::-1].copy() if self.fixed_first else tb.sub_arc(tp, tq)
        # C¹ join onto the ROI's fixed arc (see the docstring)
        p_r, q_r = loop.at(np.array([self.rp, self.rq]))
        d_p, d_q = p_r - L[0], q_r - L[-1]
        e_p = self.sign * (loop.tangent(self.rp) - tb.tangent(float(tp)))
        e_q = -self.sign * (loop.tangent(self.rq) - tb.tangent(float(tq)))
        t = arc_length(L)
        reach = min(2.0 * loop.supersample * 2**LEVELS, 0.5 * t[-1])
        back = t[-1] - t
        # A join that turns by more than a right angle (a cusp, e.g. a thin lens
        # between L and a short fixed arc) cannot be made tangent without a hook:
        # the tangent correction fades out between 90 and 135 degrees of turn.
        ahead = point_at(L, np.array([reach, t[-1] - reach]))
        k_p = self._tangent_weight(ahead[0] - p_r, self.sign * loop.tangent(self.rp))
        k_q = self._tangent_weight(ahead[1] - q_r, -self.sign * loop.tangent(self.rq))
        L = (L + _taper(t / reach)[:, None] * (d_p + k_p * t[:, None] * e_p)
             + _taper(back / reach)[:, None] * (d_q + k_q * back[:, None] * e_q))
        L[0], L[-1] = p_r, q_r
        return L

    @staticmethod
    def _tangent_weight(chord, tangent):
        """1 when L's first stretch turns <= 90 degrees from the fixed arc's tangent, 0 from 135 on."""
        cos = float(np.dot(chord, tangent)) / max(float(np.hypot(*chord)), 1e-300)
        return float(np.clip((cos + math.sqrt(0.5)) / math.sqrt(0.5), 0.0, 1.0))


def _lobes_area(polygon, size, cells=256):
    """Area (px²) a self-crossing polygon encloses, every lobe counted once (even-odd rule).

    Rasterised on a lattice of about ``cells`` cells across ``size`` px (the step's size),
    so the result is relative to the drawing: about 1 % of a lobe's area for lobes a tenth of
    the size across.
    """
    cell = size / cells
    lo = polygon.min(axis=0) - cell
    q = (polygon - lo) / cell
    hi = np.ceil(q.max(axis=0)).astype(int) + 2
    return float(np.count_nonzero(rasterize_polygon(q, (int(hi[1]), int(hi[0]))))) * cell * cell


def _simple_roi(roi, where):
    """The smoothed ROI, clockwise; raises when it crosses itself."""
    if signed_area(roi) < 0:
        roi = roi[::-1].copy()
    hits = self_intersections(roi, closed=True)
    if len(hits):
        raise CurveError(
            [f"{where}.roi: crosses itself near {_fmt(hits[0])}; redraw the ROI as a simple loop"]
        )
    return roi


def _feet(step, R, lengths, where):
    """Snap the drawn open L onto the drawn (clockwise) ROI ``R``.

    L is first oriented by a rule that does not depend on the direction it was
    drawn in: the arc of ``R`` running clockwise from L's start to its end is
    the shorter one. Drawing L the other way round then gives the same result
    to the bit.

    Returns
    -------
    L : (N, 2) float array
        The drawn L, its ends trimmed or bent onto ``R`` (the feet P, Q).
    sp, sq : float
        Arc positions of P and Q along ``R``.
    """
    L = _dedup(step.target)
    perim = arc_length(R, True)[-1]
    _, s_raw, _ = project(R, L[[0, -1]], closed=True)
    names = ("start", "end")  # of L as drawn: messages name the end the user drew
    if (s_raw[1] - s_raw[0]) % perim > 0.5 * perim:
        L = L[::-1].copy()
        names = ("end", "start")
    L = _snap_end(L, R, 0, lengths, where, name=names[0])
    L = _snap_end(L, R, -1, lengths, where, name=names[1])
    _, s, feet = project(R, np.vstack([L[0], L[-1]]), closed=True)
    L[0], L[-1] = feet[0], feet[1]
    sp, sq = float(s[0]), float(s[1])
    gap = abs(sp - sq)
    gap = min(gap, perim - gap)
    if gap < 4.0 * lengths.supersample:
        raise CurveError(
            [
                f"{where}.target: both ends of L meet the ROI at the same point {_fmt(feet[0])}; "
                "draw L from one point of the ROI to another, or close L (ends together, away from the "
                "ROI, or fixed 'none') for a full-object deformation"
            ]
        )
    return L, sp, sq


def _split_roi(step, loop, roi, L, lengths, where, lenient=False):
    """Split the ROI at L's feet, choose the fixed arc, build L, orient.

    ``loop`` is the ROI smoothed from the feet (:class:`_SmoothLoop`, drawn
    orientation), ``roi`` its clockwise version, ``L`` the drawn L with its
    ends on the drawn ROI.

    Returns ``(curves, L, deferred)``: with ``lenient``, a processed L that crosses
    the fixed arc only beside a foot while the drawn L does not (the C¹ join of an L
    that leaves the ROI very steeply) is returned with the CurveError it would raise
    as ``deferred`` (its ``points`` say where), for the feet's blend to remove;
    ``deferred`` is None otherwise.
    """
    # candidate 0: the arc P -> Q (drawn orientation) moves; candidate 1: it stays fixed
    cands = [_Candidate(loop, L, False), _Candidate(loop, L, True)]

    crossed = {}

    def crossing(c):
        if id(c) not in crossed:
            hits = _crossings(c.L, False, c.fixed, False)
            near = 3.0 * lengths.supersample  # crossings at the feet themselves do not count
            hits = [h for h in hits if min(np.hypot(*(h[0] - c.L[0])), np.hypot(*(h[0] - c.L[-1]))) > near]
            crossed[id(c)] = hits[0][0] if hits else None
        return crossed[id(c)]

    def change(c):
        # the area between L and the arc it replaces; where L crosses that arc the lobes
        # on its two sides have opposite signs, and their shoelace sum would call a large
        # change small: they are counted apart (rasterised, every lobe once)
        poly = np.vstack([c.L, c.moving[::-1][1:-1]])
        near = 3.0 * lengths.supersample
        hits = [h for h in _crossings(c.L, False, c.moving, False)
                if min(np.hypot(*(h[0] - c.L[0])), np.hypot(*(h[0] - c.L[-1]))) > near]
        if not hits:
            return abs(signed_area(poly))
        return _lobes_area(poly, lengths.size)

    choice = step.fixed
    if isinstance(choice, tuple):
        d = [project(c.fixed, np.array([choice]))[0][0] for c in cands]
        pick, how = int(np.argmin(d)), f"contains {_fmt(choice)}"
    elif choice == "shorter":
        pick, how = int(np.argmin([arc_length(c.fixed)[-1] for c in cands])), "shorter"
    elif choice == "longer":
        pick, how = int(np.argmax([arc_length(c.fixed)[-1] for c in cands])), "longer"
    else:
        hits = [crossing(c) for c in cands]
        valid = [k for k in (0, 1) if hits[k] is None]
        if not valid:
            _check_simple_target(cands[0].L, False, where)  # a loop in L is the thing to redraw first
            raise CurveError(
                [
                    f"{where}.target: L crosses the ROI boundary between its ends near {_fmt(hits[0])} "
                    f"and near {_fmt(hits[1])}; redraw L so that it meets the ROI only at its ends"
                ]
            )
        # auto: the arc whose replacement by L changes the least area moves;
        # when both change about as much (within 5 %), the longer arc stays fixed.
        # The rule is applied to both arcs, crossed or not: an L that crosses the arc the
        # rule keeps fixed is refused below, not turned into the other, far larger
        # deformation (which folded over thousands of pixels; issue 26).
        areas = {k: change(cands[k]) for k in (0, 1)}
        pick = min((0, 1), key=lambda k: areas[k])
        if abs(areas[0] - areas[1]) <= 0.05 * max(areas[0], areas[1]):
            pick = max((0, 1), key=lambda k: arc_length(cands[k].fixed)[-1])
        how = "auto"
    c = cands[pick]
    deferred = None
    loops = self_intersections(c.L, closed=False)
    if len(loops):
        err = CurveError([f"{where}.target: L crosses itself near {_fmt(loops[0])}; redraw L without loops"])
        err.points = [tuple(map(float, q)) for q in loops]
        # (the join of a very steep L can loop beside its foot although the drawn L does not)
        if not (lenient and _beside_feet(c.L, loops, lengths) and not len(self_intersections(L))):
            raise err
        deferred = err
    hit = crossing(c)
    if hit is not None:
        other = cands[1 - pick]
        alt = "shorter" if arc_length(other.fixed)[-1] < arc_length(c.fixed)[-1] else "longer"
        why = (" (fixed 'auto' keeps this arc: L replacing the other one changes the least area)"
               if how == "auto" else "")
        err = CurveError(
            [
                f"{where}.target: L crosses the fixed arc near {_fmt(hit)}{why}; redraw L so that it "
                f"meets the ROI only at its ends, or choose the other arc as fixed (fixed: '{alt}')"
            ]
        )
        err.points = [(float(hit[0]), float(hit[1]))]
        if not (lenient and _crossing_beside_foot(c, L, lengths)):
            raise err
        if deferred is None:
            deferred = err
        else:
            deferred.points += err.points
    L, moving, fixed_arc = c.L, c.moving, c.fixed
    boundary = np.vstack([L, fixed_arc[1:-1]])
    if signed_area(boundary) < 0:
        L, moving, fixed_arc = L[::-1].copy(), moving[::-1].copy(), fixed_arc[::-1].copy()
        boundary = np.vstack([L, fixed_arc[1:-1]])
    curves = ProcessedCurves(roi, L, moving, fixed_arc, boundary, False, fixed_choice=how)
    return curves, L, deferred


def _beside_feet(L, points, lengths):
    """Whether every point (on ``L``) lies within the longest blend of a foot of L
    (:data:`~rgbnwarp.constraints._feet.FOOT_BLEND_MAX` of L's length along it)."""
    cum = arc_length(L)
    _, s, _ = project(L, np.asarray(points, dtype=np.float64).reshape(-1, 2))
    return bool(np.all(np.minimum(s, cum[-1] - s) <= FOOT_BLEND_MAX * cum[-1]))


def _crossing_beside_foot(c, L_drawn, lengths):
    """Whether candidate ``c``'s processed L crosses its fixed arc only within the longest
    blend of a foot (:data:`~rgbnwarp.constraints._feet.FOOT_BLEND_MAX` of L) while the drawn
    L, ``L_drawn``, does not cross the drawn arc that stays fixed."""
    near = 3.0 * lengths.supersample
    if not _beside_feet(c.L, [h[0] for h in _crossings(c.L, False, c.fixed, False)], lengths):
        return False
    R = c.loop.raw
    sp, sq = c.loop.anchors
    drawn_fixed = _sub_arc(R, sp, sq) if c.fixed_first else _sub_arc(R, sq, sp)
    ends = L_drawn[[0, -1]]
    for pt, _, _ in _crossings(L_drawn, False, drawn_fixed, False):
        if np.min(np.hypot(*(ends - pt).T)) > near:
            return False
    return True
