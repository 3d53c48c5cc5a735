"""Curve processing: from drawn curves to the warp constraints of section 5.1.

Pipeline of :func:`build_constraints` for one :class:`~rgbnwarp.sketch.Step`:

0. every length below is a fraction of the step's size (:func:`step_size`, the
   square root of the area the drawn ROI encloses; :class:`CurveLengths`), so
   the same drawing gives the same constraints, scaled, at any resolution;
1. every curve is supersampled to at most :data:`SUPERSAMPLE` spacing and
   smoothed by :data:`LEVELS` levels of the cubic B-spline reverse-subdivision
   filter of Samavati & Bartels (:func:`smooth`), then resampled uniformly;
2. open L: its ends are snapped onto the drawn ROI (trimmed where L
   overshoots, bent onto the boundary where it falls short, error beyond
   ``snap_distance``); the ROI is supersampled from the two feet and smoothed
   (:class:`_SmoothLoop`) and split there into two arcs, one arc is chosen as
   fixed (Ω₁^b) and the other moves (Ω₂^b); the raw target boundary
   Λ^b = L ∪ fixed arc is smoothed as one closed curve the same way and L is
   cut back out of it, then joined to the fixed arc with C¹ continuity
   (:meth:`_Candidate._target`). An L drawn along the ROI itself thus gives
   back the moving arc exactly (no displacement). Closed L: the whole ROI maps
   onto L, nothing is fixed;
3. split points and skeleton ends touching the boundary partition the moving
   arc and L into corresponding segments, sampled uniformly along L every
   ``spacing`` and paired by arc length, with unit pairing speed at the feet
   (:func:`_end_speed_map`) so that the displacement leaves the fixed arc with
   zero slope, as its Hermite samples ask; skeletons are paired the same
   way; the fixed arc is sampled every ``fixed_spacing``;
4. the regions Λ (inside Λ^b) and Ω (inside the ROI) are rasterised with the
   pixel-centre convention (even-odd rule), over their bounding boxes only;
5. open L: where the field those samples give folds beside a foot of L (det(DW)
   <= 0: L leaves the ROI steeply), that end of L is blended into the ROI and
   steps 3-4 are redone (:mod:`rgbnwarp.constraints._feet`); ``feet`` and
   ``notes`` say what changed.

Everything is vectorised (no Python loop over points or pixels) and nothing
is assembled as a sparse matrix: a step costs a few milliseconds
(``benchmarks/curves.py``), plus one field fit and a few thousand field
evaluations to look for folds at L's feet, and, where L's feet are blended,
that again for each blend tried (``benchmarks/feet.py``).

Conventions: points are ``(x, y)`` = (column, row) pixels, y down; the centre
of pixel ``[row, col]`` is ``(col, row)``. Closed curves are stored without a
repeated last point and oriented clockwise on screen (positive shoelace area
in these y-down coordinates). L and the moving arc both run from the foot P
to the foot Q; the fixed arc runs from Q back to P, so that L followed by the
fixed arc is Λ^b, clockwise.
"""

from __future__ import annotations

import math
import numpy as np
from scipy.spatial import cKDTree
from .._shared.recent import Recent as _Recent
from ..errors import CurveError, InputError
from ..sketch import Step, step_problems
from .._shared.polyline import (arc_length,
    point_at, project, rasterize_polygon, resample, signed_area)
from ._smooth import LEVELS, _SmoothLoop, smooth
from ._feet import blend_feet as _blend_feet
# (imports of the other parts of the former module)
from .curves import MAX_SAMPLES, ProcessedCurves, SQUEEZE_RATIO, WarpConstraints, _fmt
from ..sketch.lengths import curve_lengths, target_is_closed

from .roi import _bend_start, _canonical_roi, _check_simple_target, _feet, _simple_roi, _split_roi
from .._shared.limits import max_pixels_limit


__all__ = ['build_constraints', 'canvas_shape', 'summarize']


# A live preview builds the constraints of nearly the same step at every pointer move, and
# most of a step (the ROI smoothed from L's feet, the skeletons, the ROI's pixels) does not
# change while one curve is dragged: these are remembered by their exact inputs and handed
# out as copies, so that a result is the same, to the bit, as computing it again, and a
# caller that changes it changes nothing here.
_RECENT = _Recent()


def _array_key(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a.shape, a.tobytes()


def _smooth_recent(points, closed, supersample):
    """:func:`smooth` of ``points`` (a copy of the remembered one when they did not change)."""
    key = ("smooth", _array_key(points), bool(closed), float(supersample))
    return _RECENT.get(key, lambda: smooth(points, closed=closed, supersample=supersample)).copy()


def _raster_recent(polygon, shape):
    """:func:`rasterize_polygon` of ``polygon`` (a copy of the remembered mask when unchanged)."""
    key = ("raster", _array_key(polygon), int(shape[0]), int(shape[1]))
    return _RECENT.get(key, lambda: rasterize_polygon(polygon, shape)).copy()


def _roi_loop(R, sp, sq, supersample, where):
    """The ROI smoothed from L's feet: ``(loop, roi)`` as ``_SmoothLoop`` and ``_simple_roi`` give them.

    ``loop`` is shared with later calls (read only: :class:`_Candidate` cuts new arrays
    from it); ``roi`` is the caller's copy.
    """
    def make():
        loop = _SmoothLoop(R, (sp, sq), supersample)
        return loop, _simple_roi(loop.dense, where)

    key = ("roi_loop", _array_key(R), float(sp), float(sq), float(supersample))
    loop, roi = _RECENT.get(key, make)
    return loop, roi.copy()


def _end_speed_map(l, m, anchored):
    """Arc-length map from a segment of length ``l`` onto one of length ``m``, unit speed at anchored ends.

    Plain arc-length pairing reads the partner at ``sigma * m / l``: where a
    segment ends on the fixed arc (L's feet, a skeleton pinned to the fixed
    arc), the displacement then changes along the curve at the rate
    ``m / l - 1`` right beside Hermite samples that ask for DF = 0, and the
    field has to turn ever more steeply there as the samples densify
    (section 5.1's C¹ border). Here the speed ``dmu/dsigma`` is 1 at each
    anchored end and blends (smoothstep, zero slope at both ends of the blend)
    to a constant speed ``k`` over a reach ``delta`` chosen from the lengths
    alone (so the map does not change with the sampling density) and small
    enough that ``k`` stays at least half of ``m / l`` (no fold along the curve).

    Parameters
    ----------
    l, m : float
        Lengths of the sampled segment and of its partner.
    anchored : (bool, bool)
        Whether the start and the end of the segment sit on the fixed arc.

    Returns
    -------
    mu : callable
        ``mu(sigma)`` for arrays ``sigma`` in ``[0, l]``; ``mu(0) = 0``, ``mu(l) = m``.
    speed : float
        The largest speed ``dmu/dsigma`` (so that samples every ``h`` along the
        segment are at most ``speed * h`` apart on the partner).
    """
    a = int(anchored[0]) + int(anchored[1])
    r = m / l
    if a == 0 or abs(r - 1.0) < 1e-12:
        return (lambda sigma: np.asarray(sigma, dtype=np.float64) * r), r
    # delta <= l / (2a) keeps the blends apart; for r < 1 the second bound keeps k >= r / 2
    delta = 0.5 * l / a
    if r < 1.0:
        delta = min(delta, (l / a) * r / (1.0 - 0.5 * r))
    k = 1.0 + (m - l) / (l - 0.5 * a * delta)

    def ramp_integral(x):
        # integral over [0, x] of the smoothstep blend w(t) = S(t / delta), S(u) = 3u^2 - 2u^3, and 1 past delta
        u = np.clip(x / delta, 0.0, 1.0)
        return np.where(x < delta, delta * (u**3 - 0.5 * u**4), x - 0.5 * delta)

    def mu(sigma):
        sigma = np.asarray(sigma, dtype=np.float64)
        # W(sigma): integral of the blend weight, which is 0 at anchored ends and 1 elsewhere
        if anchored[0] and anchored[1]:
            W = np.where(sigma <= 0.5 * l, ramp_integral(sigma), (l - delta) - ramp_integral(l - sigma))
        elif anchored[0]:
            W = ramp_integral(sigma)
        else:
            W = (l - 0.5 * delta) - ramp_integral(l - sigma)
        return sigma + (k - 1.0) * W

    return mu, max(1.0, k)


def _pair_segments(L, M, splits_l, splits_m, spacing, closed, skip_first):
    """Arc-length pairing of corresponding segments, with unit speed at L's feet.

    For an open L the first segment starts and the last one ends on the fixed
    arc (the feet P and Q): there the pairing is :func:`_end_speed_map`'s.
    Samples are uniform in arc length along L.

    Returns (y, c) arrays of paired samples.
    """
    cl = arc_length(L, closed)
    cm = arc_length(M, closed)
    bl = np.concatenate([[0.0], splits_l, [cl[-1]]]) if not closed else np.asarray(splits_l)
    bm = np.concatenate([[0.0], splits_m, [cm[-1]]]) if not closed else np.asarray(splits_m)
    ys, cs = [], []
    nseg = len(bl) - 1 if not closed else len(bl)
    for k in range(nseg):
        l0, m0 = bl[k], bm[k]
        if closed:
            # next split, one lap ahead when it is behind (or the only split)
            l1, m1 = bl[(k + 1) % len(bl)], bm[(k + 1) % len(bm)]
            if l1 <= l0 + 1e-12:
                l1 += cl[-1]
            if m1 <= m0 + 1e-12:
                m1 += cm[-1]
        else:
            l1, m1 = bl[k + 1], bm[k + 1]
        anchored = (not closed and k == 0, not closed and k == nseg - 1)
        mu, speed = _end_speed_map(l1 - l0, m1 - m0, anchored)
        n = max(1, int(math.ceil((l1 - l0) * max(1.0, speed) / spacing - 1e-9)))
        f = np.arange(n) / n
        if k == 0 and skip_first:
            f = f[1:]
        ys.append(point_at(L, l0 + f * (l1 - l0), closed=closed))
        cs.append(point_at(M, m0 + mu(f * (l1 - l0)), closed=closed))
    return np.vstack(ys), np.vstack(cs)


def pair_curves(cons, spacing):
    """Corresponding points on L and on the moving curve, paired as the step's samples are.

    The same arc-length pairing between the same splits as the boundary samples of
    :func:`build_constraints` (unit speed at L's feet, section 5.1), sampled every ``spacing``
    px along L instead of the samples' spacing: what animates L from the moving curve
    (``rgbnwarp animate``) without pairing the curves again.

    Parameters
    ----------
    cons : WarpConstraints
        A step's constraints.
    spacing : float
        Arc length between successive points on L (px), > 0.

    Returns
    -------
    on_l, on_m : (N, 2) float arrays
        ``on_l[k]`` on L and ``on_m[k]`` its partner on the moving arc (the ROI for a closed L).
        An open L's points run from foot to foot, both included; a closed L's once round,
        without repeating the first.

    Conventions
    -----------
    Pixel ``(x, y)``, y down.
    """
    curves = cons.curves
    if curves.pairing is None:
        raise InputError("cons: these constraints hold no pairing (build them with build_constraints)")
    if not (spacing > 0 and math.isfinite(spacing)):
        raise InputError(f"spacing must be a positive number of pixels, got {spacing!r}")
    closed = bool(curves.closed)
    L = curves.target
    M = curves.roi if closed else curves.moving_arc
    split_l, split_m = curves.pairing
    on_l, on_m = _pair_segments(L, M, split_l, split_m, float(spacing), closed, skip_first=False)
    if not closed:  # the foot Q ends the last segment
        on_l, on_m = np.vstack([on_l, L[-1:]]), np.vstack([on_m, M[-1:]])
    return on_l, on_m


def _best_shift(L, roi, spacing):
    """Start position on the ROI that best aligns uniform samples of a closed L.

    Tries every vertex of the (uniformly resampled) ROI as the start and
    returns the arc position minimising the sum of squared distances between
    paired samples.
    """
    ll, lr = arc_length(L, True)[-1], arc_length(roi, True)[-1]
    n = max(3, int(math.ceil(max(ll, lr) / spacing)))
    y = point_at(L, np.arange(n) * ll / n, closed=True)
    N = len(roi)
    offsets = np.round(np.arange(n) * (N / n)).astype(np.int64)
    # sum_j |roi[k + o_j] - y_j|^2 = const + sum_j |roi[k + o_j]|^2 - 2 roi[k + o_j] . y_j
    sq = np.einsum("ij,ij->i", roi, roi)
    cost = np.empty(N)
    from . import _kernels  # (here: the curve checks load without Numba)

    _kernels.shift_cost_kernel(np.ascontiguousarray(roi, dtype=np.float64), sq,
                               np.ascontiguousarray(y, dtype=np.float64), offsets % N, cost)
    return float(arc_length(roi, True)[int(np.argmin(cost))])


def build_constraints(
    step: Step,
    shape,
    *,
    snap_distance: float | None = None,
    spacing: float | None = None,
    fixed_spacing: float | None = None,
    density: float = 1.0,
    step_index: int = 0,
    blend_feet: bool = True,
) -> WarpConstraints:
    """Turn one sketch step into warp constraints and regions (paper, section 5.1).

    Every length is relative to the step's size (:func:`step_size`, the
    square root of the area its drawn ROI encloses): the same drawing scaled
    with the picture gives the same samples scaled, so the same field.

    Parameters
    ----------
    step : Step
    shape : (H, W)
        Size of the image the masks are rasterised for.
    snap_distance : float, optional
        Largest distance (px) between L's ends (and split points, skeleton
        ends) and the boundary they should touch; default
        :data:`SNAP_DISTANCE` times the step size.
    spacing : float, optional
        Largest arc-length spacing (px) of the value samples along L, the
        moving arc and the skeletons; default :data:`SPACING` times the step
        size (an L as long as the ROI's perimeter gets about 40 samples, like
        the paper's Table 1).
    fixed_spacing : float, optional
        Largest spacing (px) of the fixed (Hermite) samples along the fixed
        arc; default :data:`FIXED_SPACING` times the step size.
    density : float
        Multiplies the default sample densities (2: twice as many samples);
        the curves' shapes do not change.
    step_index : int
        Index of the step, used in messages (``steps[i].target: ...``).
    blend_feet : bool
        Where the field folds (det(DW) <= 0) beside a foot of an open L, blend
        that end of L into the ROI (:mod:`rgbnwarp.constraints._feet`,
        ``docs/curves.md``); what changed is in ``feet`` and ``notes``. False:
        L as processed by section 5.1 alone (folds are only reported).

    Returns
    -------
    WarpConstraints

    Raises
    ------
    CurveError
        (a :class:`~rgbnwarp.errors.SketchError`) for a malformed step (the
        problems :func:`rgbnwarp.sketch.validate` reports), an unusable
        option, or unusable geometry; the message names the step and field
        and says what to redraw.

    Conventions
    -----------
    Pixel ``(x, y)``, y down, pixel centres at integers; regions use the
    pixel-centre convention.

    Examples
    --------
    >>> from rgbnwarp.apps.demo import demo_sketch
    >>> cons = build_constraints(demo_sketch((120, 160)).steps[0], (120, 160))
    >>> cons.points.shape[1], cons.n_values >= 36, bool(cons.target_region.any())
    (2, True, True)
    """
    where = f"steps[{step_index}]"
    problems = step_problems(step, where, shape)
    if problems:
        raise CurveError(problems)
    lengths = curve_lengths(step.roi, spacing=spacing, fixed_spacing=fixed_spacing,
                            snap_distance=snap_distance, density=density)
    h, w = int(shape[0]), int(shape[1])
    notes = []

    closed = target_is_closed(step, lengths)
    if closed:
        ss = lengths.supersample
        roi = _simple_roi(_smooth_recent(step.roi, True, ss), where)
        L = smooth(step.target, closed=True, supersample=ss)
        _check_simple_target(L, True, where)
        if signed_area(L) < 0:
            L = L[::-1].copy()
        curves = ProcessedCurves(roi, L, None, None, L.copy(), True, fixed_choice="closed L")
        moving, moving_closed = roi, True
        deferred = None
    else:
        # L's feet on the drawn ROI, then the ROI smoothed from them (see _SmoothLoop)
        R = _canonical_roi(step.roi)
        try:
            L_raw, sp, sq = _feet(step, R, lengths, where)
        except CurveError:
            _simple_roi(smooth(R, closed=True, supersample=lengths.supersample), where)  # redraw a crossing ROI first
            raise
        loop, roi = _roi_loop(R, sp, sq, lengths.supersample, where)
        curves, L, deferred = _split_roi(step, loop, roi, L_raw, lengths, where, lenient=blend_feet)
        moving, moving_closed = curves.moving_arc, False

    def assemble(L, curves):
        return _assemble(step, L, closed, moving, moving_closed, curves, roi, lengths, where, (h, w),
                         list(notes))

    if closed or not blend_feet:
        return assemble(L, curves)
    # Where L leaves the ROI steeply the field can fold at L's feet (and, steeper still, the
    # processed L can cross the fixed arc or lie on it there): blend those ends into the ROI.
    base = None
    if deferred is None:
        try:
            base = assemble(L, curves)
        except CurveError as err:
            if not getattr(err, "points", None):
                raise
            deferred = err  # close sheets: blended away if they lie beside a foot
    return _blend_feet(base, deferred, curves, assemble, lengths)


def _assemble(step, L, closed, moving, moving_closed, curves, roi, lengths, where, shape, notes):
    """Everything of a step that follows from its L: splits, skeletons, paired samples, regions.

    ``curves`` is updated in place (splits, skeletons) and becomes the result's.
    """
    h, w = shape
    # before anything is sampled: a spacing far below the curves' lengths (``spacing=1e-9``)
    # would otherwise allocate its samples first
    _check_sample_budget(L, closed, curves, lengths, where)
    split_l, split_m, notes_split = _boundary_splits(step, L, closed, moving, moving_closed, curves, lengths, where)
    notes += notes_split
    skel_y, skel_c = _skeleton_samples(step, L, closed, moving, moving_closed, curves, lengths, where,
                                       split_l, split_m)
    pin_y, pin_c = _pin_samples(step, roi, curves.target_boundary, where)
    curves.pins = np.stack([pin_y, pin_c], axis=1).reshape(-1, 2, 2)
    split_l, split_m = _ordered_splits(split_l, split_m, closed, where)
    curves.splits = np.stack(
        [point_at(L, split_l, closed=closed), point_at(moving, split_m, closed=moving_closed)], axis=1
    ).reshape(-1, 2, 2)
    if closed and len(split_l) == 0:
        # no split: anchor the pairing at the cyclic shift that best aligns the loops
        split_l = np.array([0.0])
        split_m = np.array([_best_shift(L, roi, lengths.spacing)])
    curves.pairing = (np.asarray(split_l, np.float64).copy(), np.asarray(split_m, np.float64).copy())

    spacing_l = lengths.target_spacing(arc_length(L, closed)[-1])
    y, c = _pair_segments(L, moving, split_l, split_m, spacing_l, closed, skip_first=not closed)
    kinds = ["boundary"] * len(y)
    curve_ids = [np.zeros(len(y), np.int64)] + [np.full(len(s), k + 1) for k, s in enumerate(skel_y)]
    if skel_y:
        y = np.vstack([y, *skel_y])
        c = np.vstack([c, *skel_c])
        kinds += ["skeleton"] * sum(len(s) for s in skel_y)
    if len(pin_y):
        # each pin is a curve of its own (one sample): two pins close together must agree
        curve_ids.append(np.arange(len(pin_y)) + len(skel_y) + 1)
        y, c = np.vstack([y, pin_y]), np.vstack([c, pin_c])
        kinds += ["pin"] * len(pin_y)
    kinds = np.array(kinds)
    if curves.fixed_arc is not None:
        fixed = resample(curves.fixed_arc, lengths.fixed_spacing)
    else:
        fixed = np.zeros((0, 2))
    y, c, kinds = _check_close(y, c, kinds, np.concatenate(curve_ids), fixed, lengths.close, where)

    target_region = rasterize_polygon(curves.target_boundary, (h, w))
    source_region = _raster_recent(roi, (h, w))
    return WarpConstraints(
        points=y,
        displacements=c - y,
        fixed=fixed,
        target_region=target_region,
        source_region=source_region,
        uncovered=source_region & ~target_region,
        curves=curves,
        kinds=kinds,
        notes=notes,
        lengths=lengths,
    )


def _boundary_splits(step, L, closed, moving, moving_closed, curves, lengths, where):
    """Split points as corresponding arc positions on L and on the moving curve."""
    snap = lengths.snap
    pairs = []  # (s on L, s on moving)
    ignored = 0
    notes = []
    split_points = np.asarray(step.split_points, dtype=np.float64).reshape(-1, 2)
    on_target = _Distances(split_points, L, closed, moving, moving_closed, curves.fixed_arc)
    for k, p in enumerate(split_points):
        dl, sl, dm, sm, dfx = on_target[k]
        if min(dl, dm, dfx) > snap:
            raise CurveError(
                [
                    f"{where}.split_points[{k}]: {_fmt(p)} is {min(dl, dm, dfx):.1f} px from the "
                    f"boundary (snap_distance {snap:.1f} px); put split points on the ROI and on L"
                ]
            )
        if dfx < min(dl, dm):
            ignored += 1
            continue
        pairs.append(("L", sl) if dl <= dm else ("M", sm))
    if ignored:
        notes.append(f"{ignored} split point(s) on the fixed arc ignored (nothing moves there)")
    on_l = sorted(s for kind, s in pairs if kind == "L")
    on_m = sorted(s for kind, s in pairs if kind == "M")
    if len(on_l) != len(on_m):
        raise CurveError(
            [
                f"{where}.split_points: {len(on_m)} lie on the moving part of the ROI and {len(on_l)} on L; "
                "split points come in pairs: mark each split once on the ROI and once on L, in the same order"
            ]
        )
    return list(on_l), list(on_m), notes


def _skeleton_samples(step, L, closed, moving, moving_closed, curves, lengths, where, split_l, split_m):
    """Paired samples of the skeletons; ends on the moving arc and L become splits (appended in place).

    An end that touches the boundary is bent onto it, like L's ends onto the
    ROI: a source end onto the moving arc and its target end onto L at the
    split they make, or both ends onto the same point of the fixed arc (the
    source's foot: a pinned end does not move). A pinned end also gets unit
    pairing speed (:func:`_end_speed_map`), like L's feet, so the skeleton's
    samples agree with the boundary's there instead of forming close sheets.
    """
    snap, ss = lengths.snap, lengths.supersample
    skel_y, skel_c = [], []
    skeletons = [(_smooth_recent(sk.source, False, ss), _smooth_recent(sk.target, False, ss))
                 for sk in step.skeletons]
    curves.skeletons = list(skeletons)
    # ends: source ends against the moving curve and the fixed arc, target ends against L and the fixed arc
    ends_src = np.array([src[e] for src, _ in skeletons for e in (0, -1)]).reshape(-1, 2)
    ends_tgt = np.array([tgt[e] for _, tgt in skeletons for e in (0, -1)]).reshape(-1, 2)
    src_at = _Distances(ends_src, L, closed, moving, moving_closed, curves.fixed_arc)
    tgt_at = _Distances(ends_tgt, L, closed, moving, moving_closed, curves.fixed_arc)
    for k, (src, tgt) in enumerate(skeletons):
        keep = [True, True]
        pinned = [False, False]
        onto = [None, None]  # (source point, target point) each end is bent onto
        for e in (0, 1):
            _, _, dm, sm, dfs = src_at[2 * k + e]
            dl, sl, _, _, dft = tgt_at[2 * k + e]
            src_touch = "fixed" if dfs <= snap and dfs < dm else ("moving" if dm <= snap else None)
            tgt_touch = "fixed" if dft <= snap and dft < dl else ("L" if dl <= snap else None)
            name = "start" if e == 0 else "end"
            if (src_touch, tgt_touch) == ("moving", "L"):
                split_l.append(sl)
                split_m.append(sm)
                keep[e] = False
                onto[e] = (point_at(moving, [sm], closed=moving_closed)[0], point_at(L, [sl], closed=closed)[0])
            elif (src_touch, tgt_touch) == ("fixed", "fixed"):
                keep[e] = False
                pinned[e] = True
                foot = project(curves.fixed_arc, (src[0] if e == 0 else src[-1])[None])[2][0]
                onto[e] = (foot, foot)
            elif src_touch != tgt_touch:
                what = {"moving": "touches the moving part of the ROI", "fixed": "touches the fixed arc",
                        None: "is inside the region"}
                twhat = {"L": "touches L", "fixed": "touches the fixed arc", None: "is inside the region"}
                raise CurveError(
                    [
                        f"{where}.skeletons[{k}]: the source's {name} {what[src_touch]} but the target's "
                        f"{name} {twhat[tgt_touch]}; make both {name}s touch the matching boundary or "
                        "keep both inside (skeletons are paired start to start: draw the source and the "
                        "target in the same direction)"
                    ]
                )
        for e, ends in enumerate(onto):
            if ends is not None:
                if e == 0:
                    src, tgt = _bend_start(src, ends[0], lengths), _bend_start(tgt, ends[1], lengths)
                else:
                    src = _bend_start(src[::-1], ends[0], lengths)[::-1]
                    tgt = _bend_start(tgt[::-1], ends[1], lengths)[::-1]
        curves.skeletons[k] = (src, tgt)
        ls, lt = arc_length(src)[-1], arc_length(tgt)[-1]
        mu, speed = _end_speed_map(lt, ls, pinned)
        n = max(1, int(math.ceil(lt * max(1.0, speed) / lengths.spacing - 1e-9)))
        f = np.linspace(0.0, 1.0, n + 1)
        sel = np.ones(n + 1, bool)
        sel[0], sel[-1] = keep
        skel_y.append(point_at(tgt, f[sel] * lt))
        skel_c.append(point_at(src, mu(f[sel] * lt)))
    return skel_y, skel_c


def _inside(polygon, pts):
    """Whether each of the (N, 2) ``pts`` lies inside the closed ``polygon`` (even-odd rule)."""
    a = np.asarray(polygon, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    x, y = pts[:, 0:1], pts[:, 1:2]
    straddle = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        at = a[None, :, 0] + (y - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (b[None, :, 1] - a[None, :, 1])
    return (np.sum(straddle & (x < at), axis=1) % 2) == 1


def _pin_samples(step, roi, target_boundary, where):
    """The pins' value samples ``(y, c)``: ``W(target) = source``, one skeleton sample each.

    A pin's source must lie inside the ROI (Ω) and its target inside the
    deformed region Λ: the field is used inside Λ only, and a pin outside
    would bend it there for nothing the picture shows.
    """
    if not step.pins:
        return np.zeros((0, 2)), np.zeros((0, 2))
    src = np.array([p.source for p in step.pins], dtype=np.float64).reshape(-1, 2)
    tgt = np.array([p.target for p in step.pins], dtype=np.float64).reshape(-1, 2)
    problems = []
    for k in np.flatnonzero(~_inside(roi, src)):
        problems.append(f"{where}.pins[{k}]: its source {_fmt(src[k])} lies outside the ROI; "
                        "put pins inside the region to deform")
    for k in np.flatnonzero(~_inside(target_boundary, tgt)):
        problems.append(f"{where}.pins[{k}]: its target {_fmt(tgt[k])} lies outside the deformed "
                        "region (inside L and the fixed arc); move it inside")
    if problems:
        raise CurveError(problems)
    return tgt, src


def _ordered_splits(split_l, split_m, closed, where):
    """Sort the splits along the moving curve; they must run the same way along L."""
    order = np.argsort(split_m, kind="stable")
    split_m = np.asarray(split_m, dtype=np.float64)[order]
    split_l = np.asarray(split_l, dtype=np.float64)[order]
    if len(split_l) > 1:
        seq = split_l
        if closed:
            # cyclic order: rotate so the smallest comes first, then it must increase
            seq = np.roll(seq, -int(np.argmin(seq)))
        if np.any(np.diff(seq) <= 0):
            raise CurveError(
                [
                    f"{where}.split_points: the splits (split points and skeleton ends) are in a different "
                    "order along the ROI and along L, which would cross correspondences; reorder them"
                ]
            )
    return split_l, split_m


def _check_sample_budget(L, closed, curves, lengths, where):
    """Refuse, before sampling, a step that would ask for more than :data:`MAX_SAMPLES` samples."""
    n = arc_length(L, closed)[-1] / lengths.target_spacing(arc_length(L, closed)[-1])
    n += sum(max(arc_length(a)[-1], arc_length(b)[-1]) for a, b in curves.skeletons) / lengths.spacing
    n += len(curves.pins)
    if curves.fixed_arc is not None:
        n += arc_length(curves.fixed_arc)[-1] / lengths.fixed_spacing
    if n > MAX_SAMPLES:
        raise CurveError(
            [
                f"{where}: the sampling asks for about {n:.0f} samples (at most {MAX_SAMPLES}); raise "
                f"spacing (now {lengths.spacing:.3g} px) and fixed_spacing (now {lengths.fixed_spacing:.3g} "
                "px) or lower density"
            ]
        )


class _Distances:
    """Distances and arc positions of points to L, the moving curve and the fixed arc, in one go.

    ``self[k]`` is ``(d_L, s_L, d_moving, s_moving, d_fixed)`` for point k
    (``d_fixed`` is infinite when nothing is fixed).
    """

    def __init__(self, pts, L, closed, moving, moving_closed, fixed_arc):
        n = len(pts)
        self.dl, self.sl, _ = project(L, pts, closed=closed) if n else (np.zeros(0),) * 3
        self.dm, self.sm, _ = project(moving, pts, closed=moving_closed) if n else (np.zeros(0),) * 3
        self.df = project(fixed_arc, pts)[0] if n and fixed_arc is not None else np.full(n, np.inf)

    def __getitem__(self, k):
        return (float(self.dl[k]), float(self.sl[k]), float(self.dm[k]), float(self.sm[k]), float(self.df[k]))


def _close_pairs(tree, y, c, curve_ids, close):
    """The sample pairs within ``close`` in ascending order; a squeezed pair of neighbours first.

    Neighbours along one curve (sample k and k + 1) that a squeeze makes bad come
    first, found in O(N): a closed L a few pixels across (a stub the pen left)
    pairs the whole ROI with samples a fraction of a pixel apart, whose pairs
    within ``close`` number millions; the check stops at the first bad one.
    """
    if len(y) > 1:
        same = (curve_ids[1:] == curve_ids[:-1]) & (curve_ids[1:] >= 0)
        dy = np.hypot(*(y[1:] - y[:-1]).T)
        dc = np.hypot(*(c[1:] - c[:-1]).T)
        squeezed = np.flatnonzero(same & (dy <= close) & (dc > SQUEEZE_RATIO * np.maximum(dy, 1e-300)))
        if len(squeezed):
            k = int(squeezed[0])
            yield k, k + 1
    pairs = tree.query_pairs(close, output_type="ndarray").reshape(-1, 2)
    yield from (tuple(int(v) for v in p) for p in pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))])


def _check_close(y, c, kinds, curve_ids, fixed, close, where):
    """Drop exact duplicates; raise on samples closer than ``close`` px that move incompatibly.

    Two samples of different curves (or far apart along one) that are closer
    than ``close`` but whose displacements differ by more than that are close
    sheets: the field would fold or be near-singular between them. Two
    samples of the same curve are only a problem when the pairing
    squeezes a stretch of the source more than :data:`SQUEEZE_RATIO` times
    onto them (their distance alone is just the sampling density); nor are
    L's samples next to the feet (the fixed arc's end samples), where L meets
    the fixed arc by construction and the pairing's unit speed keeps the
    displacement in step with the distance.
    """
    pts = np.vstack([y, fixed])
    disp = np.vstack([c - y, np.zeros_like(fixed)])
    labels = list(kinds) + ["fixed"] * len(fixed)
    ids = np.concatenate([curve_ids, np.full(len(fixed), -1)])
    feet = {len(y), len(y) + len(fixed) - 1} if len(fixed) else set()
    tree = cKDTree(pts)
    drop = set()
    for i, j in _close_pairs(tree, y, c, curve_ids, close):
        d = float(np.hypot(*(pts[i] - pts[j])))
        jump = float(np.hypot(*(disp[i] - disp[j])))
        same_curve = ids[i] == ids[j] >= 0  # both on L, or both on one skeleton
        at_foot = j in feet and ids[i] == 0
        if at_foot:
            bad = False
        elif same_curve:
            bad = float(np.hypot(*((pts[j] + disp[j]) - (pts[i] + disp[i])))) > SQUEEZE_RATIO * max(d, 1e-300)
        else:
            bad = jump > close
        if bad:
            if labels[i] == labels[j] == "boundary":
                fix = ("a long stretch of the ROI is squeezed onto a short piece of L; add split points "
                       "or redraw L so that its pieces are not much shorter than the arcs they replace")
            elif "pin" in (labels[i], labels[j]):
                fix = (f"keep pins at least {close:.2g} px from L, the skeletons, the fixed arc and each "
                       "other, or move them alike")
            else:
                fix = f"keep L, the skeletons and the fixed arc at least {close:.2g} px apart"
            err = CurveError(
                [
                    f"{where}: close sheets: a {labels[i]} sample at {_fmt(pts[i])} and a {labels[j]} "
                    f"sample at {_fmt(pts[j])} are {d:.2f} px apart but move {jump:.1f} px differently; "
                    + fix
                ]
            )
            # where, for build_constraints: a sliver of L beside a foot can be blended away
            err.points = [(float(pts[i][0]), float(pts[i][1]))]
            raise err
        if d < 1e-6 * close:
            drop.add(i if i < len(y) else j)
    keep = np.array([k not in drop for k in range(len(y))], bool)
    return y[keep], c[keep], kinds[keep]


def canvas_shape(sketch, margin=16, max_pixels=None):
    """(H, W) of a canvas that holds every point of ``sketch`` (when no image is given).

    Raises
    ------
    CurveError
        When that canvas would exceed the pixel limit
        (:func:`rgbnwarp._shared.limits.max_pixels_limit`): the masks are rasterised
        over it, so a sketch drawn far from the origin needs its picture.
    """
    pts = [np.zeros((1, 2))]
    for step in sketch.steps:
        pts += [step.roi, step.target] + [a for s in step.skeletons for a in (s.source, s.target)]
        pts += [a for p in step.pins for a in (p.source, p.target)]
    if sketch.light is not None:
        pts += list(sketch.light.highlight) + list(sketch.light.midtone)
    allp = np.vstack([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pts])
    hi = np.nanmax(allp, axis=0)
    limit = max_pixels_limit(max_pixels)
    if not np.all(np.isfinite(hi)) or (hi[0] + margin + 1) * (hi[1] + margin + 1) > limit:
        raise CurveError(
            [
                f"the sketch reaches ({hi[0]:.0f}, {hi[1]:.0f}), beyond a canvas of the pixel limit "
                f"({limit:,} pixels); give the picture it was drawn on, so that its size is known"
            ]
        )
    return int(math.ceil(hi[1])) + margin, int(math.ceil(hi[0])) + margin


def summarize(sketch, shape=None, **options):
    """Build every step's constraints and describe them in a few lines of text.

    Parameters
    ----------
    sketch : Sketch
    shape : (H, W), optional
        Image size; by default a canvas holding the sketch.
    **options
        Passed to :func:`build_constraints` (``snap_distance``, ``spacing``,
        ``fixed_spacing``, ``density``).

    Raises
    ------
    SketchError, CurveError
        From :func:`build_constraints`, naming the step.
    """
    shape = canvas_shape(sketch) if shape is None else shape
    lines = [f"sketch: {len(sketch.steps)} step(s), image {shape[1]}x{shape[0]}"]
    for i, step in enumerate(sketch.steps):
        wc = build_constraints(step, shape, step_index=i, **options)
        cur = wc.curves
        kind = "closed L (full-object deformation)" if cur.closed else f"open L, fixed arc: {cur.fixed_choice}"
        ln = wc.lengths
        lines.append(
            f"steps[{i}]: size {ln.size:.0f} px (square root of the ROI's area); spacing {ln.spacing:.3g} px, "
            f"fixed spacing {ln.fixed_spacing:.3g} px, snap distance {ln.snap:.3g} px, smoothing reach "
            f"{ln.supersample * 2**LEVELS:.3g} px"
        )
        lines.append(
            f"steps[{i}]: {kind}; L {arc_length(cur.target, cur.closed)[-1]:.0f} px, "
            f"ROI {arc_length(cur.roi, True)[-1]:.0f} px; {len(wc.points)} value samples "
            f"({int(np.sum(wc.kinds == 'skeleton'))} on skeletons"
            + (f", {int(np.sum(wc.kinds == 'pin'))} pin(s)" if np.any(wc.kinds == 'pin') else "")
            + f"), {len(wc.fixed)} fixed; "
            f"{len(cur.splits)} split pair(s); regions: source {int(wc.source_region.sum())} px, "
            f"target {int(wc.target_region.sum())} px, uncovered {int(wc.uncovered.sum())} px"
        )
        lines += [f"steps[{i}]: note: {n}" for n in wc.notes]
    if sketch.light is not None:
        li = sketch.light
        lines.append(
            f"light: {len(li.highlight)} highlight and {len(li.midtone)} midtone stroke(s), "
            f"brush radius {li.brush_radius:g} px"
        )
    if sketch.new_light is not None:
        d = np.asarray(sketch.new_light, dtype=np.float64)
        d = d / np.linalg.norm(d)
        lines.append(f"new light: direction ({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}) (relights the whole "
                     "result; --light overrides it)")
    return "\n".join(lines)
