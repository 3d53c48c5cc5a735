"""The same drawing means the same deformation at any picture size (issue 11).

Every length of the curve processing is relative to the step's size, and the
pairing has unit speed at L's feet, so:

- a drawing scaled with its picture gives the field scaled (F'(s x) = s F(x)),
- the field converges as the sampling densifies and does not overshoot L,
- the direction L (or the ROI) was drawn in does not matter,
- a closed L is one definition, whatever way it is stored.
"""

from __future__ import annotations

import rgbnwarp.constraints.build  # noqa: F401 (private helpers under test)
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rgbnwarp import constraints as cv
from rgbnwarp.errors import CurveError
from rgbnwarp.field import HBRBFField
from rgbnwarp.sketch import Skeleton, Step

SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _scaled_step(step, s):
    """The step as drawn over the picture scaled by ``s`` (pixel areas aligned, as the editor's preview)."""

    def f(a):
        a = np.asarray(a, dtype=np.float64)
        return (a + 0.5) * s - 0.5 if a.size else a

    fixed = step.fixed
    if isinstance(fixed, tuple):
        fixed = tuple(float(v) for v in f(np.array([fixed]))[0])
    return Step(f(step.roi), f(step.target), [Skeleton(f(k.source), f(k.target)) for k in step.skeletons],
                f(step.split_points), fixed)


def freehand_bulge(seed, amp, half, skeleton):
    """A jittered blob ROI (radius 60 px) and a freehand L bulging out of (amp > 0) or into it."""
    rng = np.random.default_rng(seed)
    c, R = np.array([160.0, 120.0]), 60.0
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    wob = 1 + 0.06 * np.cos(3 * t + rng.uniform(0, 6))
    roi = c + np.c_[np.cos(t), np.sin(t)] * (R * wob)[:, None] + rng.normal(0, 0.3, (120, 2))
    mid = rng.uniform(-np.pi, np.pi)
    th = np.linspace(mid - half, mid + half, 70)
    w = 1 + 0.06 * np.cos(3 * th + 0.0)
    r = R * (1 + amp * np.sin(np.pi * (th - th[0]) / (2 * half)))
    L = c + np.c_[np.cos(th), np.sin(th)] * r[:, None] + rng.normal(0, 0.3, (70, 2))
    del w
    skeletons = []
    if skeleton:
        u = np.array([np.cos(mid), np.sin(mid)])
        src = c + np.outer(np.linspace(0.1, 0.45, 12), u) * R
        tgt = c + np.outer(np.linspace(0.1, 0.45 + 0.5 * max(amp, 0.0), 12), u) * R
        skeletons = [Skeleton(src, tgt)]
    return Step(roi, L, skeletons)


@st.composite
def drawings(draw, skeletons=True):
    seed = draw(st.integers(0, 2**31))
    amp = draw(st.sampled_from([-0.2, 0.15, 0.3, 0.45]))
    half = draw(st.floats(0.45, 0.9))
    sk = skeletons and draw(st.booleans())
    return freehand_bulge(seed, amp, half, sk)


def _field(step, shape, **options):
    wc = cv.build_constraints(step, shape, **options)
    return wc, HBRBFField.fit(wc.points, wc.displacements, wc.fixed)


def _inside(wc):
    rr, cc = np.nonzero(wc.target_region)
    return np.c_[cc, rr].astype(np.float64)


def _det_dw(field, q):
    j = field.jacobian(q) + np.eye(2)
    return j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]


@pytest.mark.slow
@SETTINGS
@given(drawings(), st.sampled_from([0.5, 2.0, 4.0, 8.0]))
def test_scaled_drawing_gives_the_scaled_field(step, s):
    shape = (240, 320)
    wc1, f1 = _field(step, shape)
    q = _inside(wc1)[::7]
    F1, J1 = f1(q), f1.jacobian(q)
    biggest = float(np.hypot(*wc1.displacements.T).max())

    big = _scaled_step(step, s)
    wcs, fs = _field(big, (int(round(shape[0] * s)), int(round(shape[1] * s))))
    assert (len(wcs.points), len(wcs.fixed)) == (len(wc1.points), len(wc1.fixed))
    qs = (q + 0.5) * s - 0.5
    Fs, Js = fs(qs) / s, fs.jacobian(qs)
    assert float(np.hypot(*(Fs - F1).T).max()) <= 0.02 * biggest
    assert float(np.abs(Js - J1).max()) <= 0.05
    # no fold at this scale where the drawn scale has none (every pixel of Λ at both)
    if _det_dw(f1, _inside(wc1)).min() > 0:
        assert _det_dw(fs, _inside(wcs)).min() > 0


def plain_bulge(aspect, turn, amp, half, mid):
    """A smooth elliptic ROI and a smooth L bulging out of it (amp > 0) or into it, no jitter."""
    c = np.array([160.0, 120.0])
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    t = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    axes = np.array([60.0 * aspect, 60.0 / aspect])
    roi = c + (np.c_[np.cos(t), np.sin(t)] * axes) @ rot.T
    th = np.linspace(mid - half, mid + half, 120)
    r = 1 + amp * np.sin(np.pi * (th - th[0]) / (2 * half))
    L = c + (np.c_[np.cos(th), np.sin(th)] * axes * r[:, None]) @ rot.T
    return Step(roi, L)


@pytest.mark.slow
@SETTINGS
@given(st.floats(0.8, 1.25), st.floats(0, np.pi), st.sampled_from([-0.2, 0.15, 0.3, 0.45]),
       st.floats(0.45, 0.9), st.floats(-np.pi, np.pi))
@example(0.8046875, 0.0, 0.15, 0.59375, 0.0)  # 1.07 % of the biggest
@example(0.80078125, 0.0, 0.3, 0.8125, 0.0)  # the largest change found so far: 1.56 %
def test_field_converges_as_sampling_densifies_and_does_not_overshoot(aspect, turn, amp, half, mid):
    step = plain_bulge(aspect, turn, amp, half, mid)
    shape = (240, 320)
    wc, f = _field(step, shape)
    q = _inside(wc)[::5]
    biggest = float(np.hypot(*wc.displacements.T).max())
    F1 = f(q)
    assert float(np.hypot(*F1.T).max()) <= 1.05 * biggest
    wc2, f2 = _field(step, shape, density=2.0)
    assert len(wc2.points) > 1.8 * len(wc.points)
    F2 = f2(q)
    # doubling the samples moves the field by under 1 % of the largest displacement on most
    # bulges and 1.6 % on the worst found (an ellipse of aspect 0.8 along the axes, where the
    # change jumps with the bulge's width: the samples' positions shift when their count does)
    assert float(np.hypot(*(F2 - F1).T).max()) <= 0.02 * biggest
    assert float(np.hypot(*F2.T).max()) <= 1.05 * biggest


def test_displacement_leaves_the_feet_with_zero_slope():
    # unit pairing speed at the feet: sample spacing along L equals that along the moving arc there
    step = freehand_bulge(3, 0.45, 0.6, False)
    wc = cv.build_constraints(step, (240, 320), density=4.0)
    cur = wc.curves
    sy = cv.project(cur.target, wc.points)[1]
    sc = cv.project(cur.moving_arc, wc.sources)[1]
    ly, lc = cv.arc_length(cur.target)[-1], cv.arc_length(cur.moving_arc)[-1]
    assert lc / ly < 0.8  # L is much longer than the arc it replaces
    np.testing.assert_allclose(sc[0] / sy[0], 1.0, atol=0.02)  # at P
    np.testing.assert_allclose((lc - sc[-1]) / (ly - sy[-1]), 1.0, atol=0.02)  # at Q
    assert np.all(np.diff(sc) > 0)  # still monotone
    np.testing.assert_allclose(np.diff(sy).max(), np.diff(sy).min(), rtol=1e-6)  # uniform along L


@pytest.mark.parametrize("l, m", [(100.0, 30.0), (100.0, 60.0), (100.0, 100.0), (60.0, 100.0), (10.0, 200.0)])
@pytest.mark.parametrize("anchored", [(True, True), (True, False), (False, True), (False, False)])
def test_end_speed_map(l, m, anchored):
    mu, speed = rgbnwarp.constraints.build._end_speed_map(l, m, anchored)
    s = np.linspace(0.0, l, 20001)
    v = mu(s)
    np.testing.assert_allclose([v[0], v[-1]], [0.0, m], atol=1e-9 * m)
    d = np.diff(v) / np.diff(s)
    assert d.min() > 0 and d.max() <= speed * (1 + 1e-6)
    for end, on in ((0, anchored[0]), (-1, anchored[1])):
        if on:
            np.testing.assert_allclose(d[end], 1.0, atol=1e-3)
    if not any(anchored):
        np.testing.assert_allclose(d, m / l, rtol=1e-9)


def test_reversing_l_changes_nothing():
    step = freehand_bulge(11, 0.35, 0.7, True)
    a = cv.build_constraints(step, (240, 320))
    rev = Step(step.roi, step.target[::-1].copy(), step.skeletons)
    b = cv.build_constraints(rev, (240, 320))
    for x, y in ((a.points, b.points), (a.displacements, b.displacements), (a.fixed, b.fixed)):
        assert np.array_equal(x, y)
    assert np.array_equal(a.target_region, b.target_region)


def test_reversing_the_roi_changes_almost_nothing():
    step = freehand_bulge(5, 0.3, 0.6, False)
    a = cv.build_constraints(step, (240, 320))
    b = cv.build_constraints(Step(step.roi[::-1].copy(), step.target), (240, 320))
    np.testing.assert_allclose(a.points, b.points, atol=1e-6)
    np.testing.assert_allclose(a.displacements, b.displacements, atol=1e-6)
    np.testing.assert_allclose(a.fixed, b.fixed, atol=1e-6)


def test_lengths_are_relative_to_the_roi():
    step = freehand_bulge(2, 0.3, 0.6, False)
    ln = cv.curve_lengths(step.roi)
    size = math.sqrt(abs(cv.signed_area(step.roi)))
    assert ln.size == pytest.approx(size)
    assert ln.spacing == pytest.approx(cv.SPACING * size)
    assert ln.fixed_spacing == pytest.approx(cv.FIXED_SPACING * size)
    assert ln.snap == pytest.approx(cv.SNAP_DISTANCE * size)
    big = cv.curve_lengths(step.roi * 3.0)
    assert big.spacing == pytest.approx(3.0 * ln.spacing) and big.snap == pytest.approx(3.0 * ln.snap)
    dense = cv.curve_lengths(step.roi, density=2.0, snap_distance=5.0)
    assert dense.spacing == pytest.approx(ln.spacing / 2) and dense.snap == 5.0
    # explicit pixel overrides win
    wc = cv.build_constraints(step, (240, 320), spacing=3.0, fixed_spacing=4.0)
    assert wc.lengths.spacing == 3.0 and wc.lengths.fixed_spacing == 4.0


def test_smoothing_scales_with_the_curve():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    pts = np.c_[np.cos(t), np.sin(t)] * 40 + rng.normal(0, 0.4, (200, 2))
    for closed in (True, False):
        a = cv.smooth(pts, closed=closed)
        b = cv.smooth(pts * 7.0, closed=closed)
        np.testing.assert_allclose(b, a * 7.0, atol=1e-9)


# -- closed L: one definition -------------------------------------------------------------


def _ellipse(c=(160.0, 120.0), a=70.0, b=50.0, n=48):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[c[0] + a * np.cos(t), c[1] + b * np.sin(t)]


@pytest.mark.parametrize("n", [24, 48, 200])
def test_ellipse_stored_like_the_roi_is_a_closed_l(n):
    roi = _ellipse(a=60.0, b=45.0, n=60)
    L = _ellipse(a=72.0, b=48.0, n=n)  # no repeated point
    step = Step(roi, L)
    assert cv.target_is_closed(step)
    wc = cv.build_constraints(step, (240, 320))
    assert wc.curves.closed and len(wc.fixed) == 0
    # the same curve with its first point repeated gives the same constraints
    wc2 = cv.build_constraints(Step(roi, np.vstack([L, L[:1]])), (240, 320))
    np.testing.assert_allclose(wc.points, wc2.points, atol=1e-6)


def test_near_ends_away_from_the_roi_close_l_and_on_the_roi_keep_it_open():
    roi = _ellipse(a=60.0, b=45.0, n=60)
    big = _ellipse(a=75.0, b=55.0, n=200)
    gap_l = big[:-1]  # ends two samples apart (4 px, within the 5.8 px snap distance), 15 px from the ROI
    assert cv.target_is_closed(Step(roi, gap_l))
    # an open L from the ROI to the ROI is open, whatever its ends' distance
    th = np.linspace(-0.6, 0.6, 50)
    bump = np.c_[160 + 60 * np.cos(th) * (1 + 0.3 * np.cos(th * 2.6)), 120 + 45 * np.sin(th)]
    assert not cv.target_is_closed(Step(roi, bump))
    # a loop drawn with far-apart ends is open (and then its ends must reach the ROI); the end off
    # the ROI is the drawn last point, named so although the orientation rule turns L round
    assert not cv.target_is_closed(Step(roi, big[:150]))
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: the end of L \(157\.6, 65\.0\) is .* px from the ROI boundary"):
        cv.build_constraints(Step(roi, big[:150]), (240, 320))
    assert cv.target_is_closed(Step(roi, bump, fixed="none"))


# -- options are bounded, with one-line errors -----------------------------------------------


def test_tiny_spacing_is_refused_before_any_allocation():
    step = freehand_bulge(1, 0.3, 0.6, False)
    with pytest.raises(CurveError, match=r"steps\[0\]: the sampling asks for about \d+ samples \(at most 4000\); "
                       r"raise spacing .* and fixed_spacing .* or lower density"):
        cv.build_constraints(step, (240, 320), spacing=1e-4)
    with pytest.raises(CurveError, match=r"samples \(at most 4000\)"):
        cv.build_constraints(step, (240, 320), density=900.0)


@pytest.mark.parametrize("value", [1e9, 500.0])
def test_huge_snap_distance_is_refused(value):
    step = freehand_bulge(1, 0.3, 0.6, False)
    with pytest.raises(CurveError, match=r"snap_distance: .* px is larger than the step itself \(its ROI is "
                       r"\d+ px across\)"):
        cv.build_constraints(step, (240, 320), snap_distance=value)


@pytest.mark.parametrize("name, value", [("spacing", -1.0), ("fixed_spacing", float("nan")),
                                         ("snap_distance", 0.0), ("density", 0.0), ("density", float("inf")),
                                         ("spacing", True)])
def test_bad_option_values(name, value):
    step = freehand_bulge(1, 0.3, 0.6, False)
    with pytest.raises(CurveError, match=rf"^{name}: must be"):
        cv.build_constraints(step, (240, 320), **{name: value})


def test_far_away_sketch_needs_its_picture():
    from rgbnwarp.sketch import Sketch

    step = _scaled_step(freehand_bulge(1, 0.3, 0.6, False), 1.0)
    far = Step(step.roi + 60000, step.target + 60000)
    with pytest.raises(CurveError, match=r"the sketch reaches \(60\d+, 60\d+\), beyond a canvas of the pixel "
                       r"limit .*; give the picture it was drawn on"):
        cv.canvas_shape(Sketch([far]))


def test_skeleton_ends_touching_the_boundary_are_bent_onto_it():
    # the README's example: the skeleton's target ends 4 px beside L, its source on the ROI
    from rgbnwarp.sketch import loads

    text = """{"format": "rgbnwarp.sketch", "version": 1, "steps": [{
      "roi": [[250.0, 120.0], [240.1, 150.3], [160.0, 200.0], [80.0, 120.0], [160.0, 40.0], [240.1, 89.7]],
      "target": [[240.1, 89.7], [285.0, 120.0], [240.1, 150.3]],
      "skeletons": [{"source": [[120.0, 120.0], [250.0, 120.0]], "target": [[120.0, 120.0], [285.0, 125.0]]}]}]}"""
    step = loads(text).steps[0]
    for density in (1.0, 2.0, 4.0):
        wc = cv.build_constraints(step, (240, 320), density=density)  # no close sheets at any density
        src, tgt = wc.curves.skeletons[0]
        (pl, pm), = wc.curves.splits
        assert np.hypot(*(tgt[-1] - pl)) < 1e-9 and np.hypot(*(src[-1] - pm)) < 1e-9
        assert cv.project(wc.curves.target, tgt[-1:])[0][0] < 1e-9
    # an end pinned to the fixed arc: source and target end on the same point of it
    roi = _ellipse(a=60.0, b=45.0, n=80)
    th = np.linspace(-0.5, 0.5, 60)
    L = np.c_[160 + 60 * np.cos(th) * (1 + 0.25 * np.cos(np.pi * th)), 120 + 45 * np.sin(th)]
    sk = Skeleton(np.array([[101.5, 120.0], [190.0, 120.0]]), np.array([[102.0, 121.0], [205.0, 120.0]]))
    wc = cv.build_constraints(Step(roi, L, [sk]), (240, 320))
    src, tgt = wc.curves.skeletons[0]
    assert np.array_equal(src[0], tgt[0]) and cv.project(wc.curves.fixed_arc, src[:1])[0][0] < 1e-9
