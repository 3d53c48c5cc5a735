"""Curve processing and warp constraints (rgbnwarp.constraints), paper section 5.1."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rgbnwarp import constraints as cv
from rgbnwarp.errors import CurveError, InputError
from rgbnwarp.sketch import Skeleton, Step

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CENTRE = np.array([200.0, 200.0])
SHAPE = (400, 400)
JOIN_DEG = 5.0  # largest angle between L and the ROI where they meet (first 0.5 px segments; was up to 60)


# -- generators ------------------------------------------------------------------------


def radius_function(kind, params):
    """r(theta) of a star-shaped test outline around CENTRE."""
    if kind == "circle":
        R = params["R"]
        return lambda th: np.full_like(th, R)
    if kind == "ellipse":
        rx, ry = params["rx"], params["ry"]
        return lambda th: 1.0 / np.sqrt(np.cos(th) ** 2 / rx**2 + np.sin(th) ** 2 / ry**2)
    R, amps, phases = params["R"], params["amps"], params["phases"]
    return lambda th: R * (1 + sum(a * np.cos((k + 2) * th + p) for k, (a, p) in enumerate(zip(amps, phases))))


@st.composite
def outlines(draw):
    kind = draw(st.sampled_from(["circle", "ellipse", "blob"]))
    params = {
        "R": draw(st.floats(60, 130)),
        "rx": draw(st.floats(60, 140)),
        "ry": draw(st.floats(60, 140)),
        "amps": draw(st.lists(st.floats(-0.06, 0.06), min_size=3, max_size=3)),
        "phases": draw(st.lists(st.floats(0, 2 * np.pi), min_size=3, max_size=3)),
    }
    return kind, radius_function(kind, params), draw(st.integers(0, 2**31))


def outline_points(r, seed, noise=0.2, spacing=2.0, theta=None):
    rng = np.random.default_rng(seed)
    if theta is None:
        n = int(2 * np.pi * 130 / spacing)
        theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rr = r(theta)
    pts = CENTRE + np.c_[np.cos(theta), np.sin(theta)] * rr[:, None]
    return pts + rng.normal(0, noise, pts.shape) if noise else pts


@st.composite
def bulges(draw):
    """An outline and an open L bulging in (a < 0) or out (a > 0) over the arc [t1, t2]."""
    kind, r, seed = draw(outlines())
    mid = draw(st.floats(0, 2 * np.pi))
    half = draw(st.floats(0.45, 1.1))
    a = draw(st.one_of(st.floats(-0.35, -0.12), st.floats(0.12, 0.45)))
    theta = np.linspace(mid - half, mid + half, 80)
    bump = 1 + a * np.sin(np.pi * (theta - theta[0]) / (2 * half))
    L = CENTRE + np.c_[np.cos(theta), np.sin(theta)] * (r(theta) * bump)[:, None]
    L += np.random.default_rng(seed + 1).normal(0, 0.15, L.shape) * np.r_[0, np.ones(78), 0][:, None]
    # ends a few pixels off the ROI (inside or outside), within the snapping distance
    off0, off1 = draw(st.floats(-3.5, 3.5)), draw(st.floats(-3.5, 3.5))
    w = np.clip(1 - np.arange(80) / 8, 0, 1)
    radial = (L - CENTRE) / np.hypot(*(L - CENTRE).T)[:, None]
    L += radial * (off0 * w + off1 * w[::-1])[:, None]
    roi = outline_points(r, seed)
    return roi, L, (mid, half, a)


def dist_to(curve, pts, closed=False):
    return cv.project(curve, pts, closed=closed)[0]


def brute_inside(polygon, q):
    """Even-odd point-in-polygon by ray crossing (slow reference)."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    inside = np.zeros(len(q), bool)
    for (x0, y0), (x1, y1) in zip(a, b):
        cond = (y0 <= q[:, 1]) != (y1 <= q[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            xs = x0 + (q[:, 1] - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cond & (q[:, 0] < xs)
    return inside


def check_mask(mask, polygon, rng, n=1500):
    """The mask equals point-in-polygon at random pixels and at pixels near the boundary."""
    h, w = mask.shape
    ring = polygon[rng.integers(0, len(polygon), 300)]
    near = np.round(ring + rng.normal(0, 1.0, ring.shape))
    rnd = np.c_[rng.integers(0, w, n), rng.integers(0, h, n)]
    q = np.vstack([near, rnd]).astype(int)
    q = q[(q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)]
    expect = brute_inside(polygon, q.astype(float))
    got = mask[q[:, 1], q[:, 0]]
    assert np.array_equal(got, expect)


# -- smoothing -------------------------------------------------------------------------


def test_reverse_subdivision_undoes_subdivision(rng):
    for closed, n in ((True, 24), (False, 25)):
        c = rng.normal(size=(n, 2)) * 10
        assert np.allclose(cv.reverse_subdivide(cv.subdivide(c, closed), closed), c, atol=1e-10)


def _plain_reversal(f, closed):
    """Least-squares reversal with P read off :func:`subdivide` (dense lstsq: obviously right)."""
    m = len(f) // 2 if closed else (len(f) + 1) // 2
    P = np.column_stack([cv.subdivide(np.c_[np.eye(m)[j], np.zeros(m)], closed)[:, 0] for j in range(m)])
    if closed:
        return np.linalg.lstsq(P, f, rcond=None)[0]
    c = np.empty((m, 2))
    c[0], c[-1] = f[0], f[-1]
    rhs = f - np.outer(P[:, 0], f[0]) - np.outer(P[:, -1], f[-1])
    c[1:-1] = np.linalg.lstsq(P[:, 1:-1], rhs, rcond=None)[0]
    return c


@pytest.mark.parametrize("closed, n", [(True, 2), (True, 10), (True, 64), (True, 250),
                                       (False, 3), (False, 5), (False, 7), (False, 65), (False, 301)])
def test_reverse_subdivision_is_the_least_squares_reversal(closed, n, rng):
    f = rng.normal(size=(n, 2)) * 50 + 300
    assert np.abs(cv.reverse_subdivide(f, closed) - _plain_reversal(f, closed)).max() < 1e-9


@pytest.mark.parametrize("period_px, max_gain", [(2, 0.02), (4, 0.02), (8, 0.02), (64, 1.01)])
def test_smoothing_removes_jitter_and_keeps_shape(period_px, max_gain):
    # four levels: wiggles below ~8 px vanish, slow undulations stay (and nothing is amplified)
    R = 150.0
    theta = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    perim = 2 * np.pi * R
    k = round(perim / period_px)
    amp = 0.5
    pts = np.c_[np.cos(theta), np.sin(theta)] * (R + amp * np.cos(k * theta))[:, None]
    sm = cv.smooth(pts, closed=True, supersample=0.5)
    dev = np.abs(np.hypot(*sm.T) - R).max()
    assert dev <= max_gain * amp + 0.01
    if period_px >= 64:
        assert dev > 0.9 * amp


@SETTINGS
@given(st.floats(40, 150), st.floats(0.02, 0.2), st.floats(1.0, 2.0), st.integers(0, 2**31))
def test_noisy_circle_is_smoothed_to_half_a_pixel(R, sigma, spacing, seed):
    rng = np.random.default_rng(seed)
    n = int(2 * np.pi * R / spacing)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(0, 2 * np.pi)
    pts = np.c_[R * np.cos(t), R * np.sin(t)] + rng.normal(0, sigma, (n, 2))
    sm = cv.smooth(pts, closed=True, supersample=0.5)
    err = np.hypot(*sm.T) - R
    raw = np.hypot(*pts.T) - R
    assert np.abs(err).max() < 0.5
    assert np.sqrt(np.mean(err**2)) < np.sqrt(np.mean(raw**2))
    # uniformly resampled, closed (no repeated point), spacing <= 0.5 px
    gaps = np.hypot(*np.diff(np.vstack([sm, sm[:1]]), axis=0).T)
    assert gaps.max() <= 0.5 + 1e-9 and gaps.max() - gaps.min() < 0.05


def test_open_curve_keeps_its_ends(rng):
    x = np.linspace(0, 100, 60)
    pts = np.c_[x, 10 * np.sin(x / 15)] + rng.normal(0, 0.3, (60, 2))
    sm = cv.smooth(pts, closed=False)
    assert np.array_equal(sm[0], pts[0]) and np.array_equal(sm[-1], pts[-1])
    assert np.hypot(*np.diff(sm, axis=0).T).max() <= 0.5 + 1e-9


def test_tiny_closed_curve_does_not_collapse():
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    sm = cv.smooth(np.c_[3 * np.cos(t), 3 * np.sin(t)], closed=True)
    assert abs(np.hypot(*sm.T).mean() - 3) < 0.3


def test_resample_spacing_bound():
    pts = np.array([[0.0, 0], [10, 0], [10, 7]])
    out = cv.resample(pts, 2.0)
    gaps = np.hypot(*np.diff(out, axis=0).T)
    assert np.array_equal(out[0], pts[0]) and np.allclose(out[-1], pts[-1])
    assert gaps.max() <= 2.0 + 1e-9 and len(out) == 10


# -- rasterisation ------------------------------------------------------------------------


@SETTINGS
@given(outlines())
def test_rasterized_polygon_matches_point_in_polygon(outline):
    _, r, seed = outline
    poly = outline_points(r, seed, noise=0.7, spacing=3.0)
    mask = cv.rasterize_polygon(poly, SHAPE)
    check_mask(mask, poly, np.random.default_rng(seed))


@pytest.mark.parametrize("seed", range(6))
def test_rasterized_polygon_equals_point_in_polygon_at_every_pixel(seed):
    # polygons partly outside the image, vertices on pixel centres and half pixels,
    # horizontal edges and self-crossings: the bounding-box fill must change nothing
    rng = np.random.default_rng(seed)
    h, w = 40, 55
    n = int(rng.integers(3, 40))
    poly = rng.uniform(-15, 70, (n, 2))
    if seed % 2:
        poly = np.round(poly * 2) / 2
    mask = cv.rasterize_polygon(poly, (h, w))
    rows, cols = np.mgrid[0:h, 0:w]
    expect = brute_inside(poly, np.c_[cols.ravel(), rows.ravel()].astype(float)).reshape(h, w)
    assert np.array_equal(mask, expect)


def test_rasterize_pixel_centre_convention():
    # square whose edges pass half a pixel around pixels 2..4
    sq = np.array([[1.5, 1.5], [4.5, 1.5], [4.5, 4.5], [1.5, 4.5]])
    mask = cv.rasterize_polygon(sq, (8, 8))
    expect = np.zeros((8, 8), bool)
    expect[2:5, 2:5] = True
    assert np.array_equal(mask, expect)
    # polygon partly outside the image is clipped, not wrapped
    big = np.array([[-10.0, -10], [3.2, -10], [3.2, 3.2], [-10, 3.2]])
    m = cv.rasterize_polygon(big, (8, 8))
    assert m[:4, :4].all() and m.sum() == 16


# -- constraints: open L --------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bulges(), st.sampled_from([6.0, 8.0, 12.0]))
def test_open_bulge_invariants(bulge, spacing):
    roi, L, (mid, half, a) = bulge
    wc = cv.build_constraints(Step(roi, L), SHAPE, spacing=spacing)
    cur = wc.curves
    assert not cur.closed and cur.fixed_choice == "auto"
    assert dist_to(cur.roi, cur.target[[0, -1]], closed=True).max() < 1e-6  # ends snapped
    # the moving arc is the one L replaces, in and out: its middle is at the bulge's angle
    m = cur.moving_arc[len(cur.moving_arc) // 2] - CENTRE
    ang = (math.atan2(m[1], m[0]) - mid + np.pi) % (2 * np.pi) - np.pi
    assert abs(ang) < half
    # samples: y on L, c on the moving arc, fixed on the fixed arc
    assert dist_to(cur.target, wc.points).max() < 1e-6
    assert dist_to(cur.moving_arc, wc.sources).max() < 1e-6
    assert dist_to(cur.fixed_arc, wc.fixed).max() < 1e-6
    assert np.all(wc.kinds == "boundary")
    # monotone pairing (no crossing correspondences) and spacing bounds
    sy = cv.project(cur.target, wc.points)[1]
    sc = cv.project(cur.moving_arc, wc.sources)[1]
    assert np.all(np.diff(sy) > 0) and np.all(np.diff(sc) > 0)
    ly, lc = cv.arc_length(cur.target)[-1], cv.arc_length(cur.moving_arc)[-1]
    assert np.diff(np.r_[0, sy, ly]).max() <= spacing + 1e-6
    assert np.diff(np.r_[0, sc, lc]).max() <= spacing + 1e-6
    sf = cv.project(cur.fixed_arc, wc.fixed)[1]
    assert np.diff(sf).max() <= wc.lengths.fixed_spacing + 1e-6
    assert np.allclose(wc.fixed[[0, -1]], cur.fixed_arc[[0, -1]])
    # L runs P -> Q like the moving arc; the fixed arc closes the loop; Λ^b clockwise
    assert np.allclose(cur.target[0], cur.moving_arc[0]) and np.allclose(cur.target[-1], cur.moving_arc[-1])
    assert np.allclose(cur.fixed_arc[0], cur.target[-1]) and np.allclose(cur.fixed_arc[-1], cur.target[0])
    assert cv.signed_area(cur.target_boundary) > 0 and cv.signed_area(cur.roi) > 0
    # C¹ join: L leaves each foot along the ROI (as the moving arc does), although the
    # drawn bulges leave it at up to ~60 degrees
    for Lc, M in ((cur.target, cur.moving_arc), (cur.target[::-1], cur.moving_arc[::-1])):
        u, v = Lc[1] - Lc[0], M[1] - M[0]
        assert math.degrees(math.acos(np.clip(u @ v / np.hypot(*u) / np.hypot(*v), -1, 1))) < JOIN_DEG
    # W(y_j) = c_j
    assert np.allclose(wc.points + wc.displacements, wc.sources)
    # counts like the paper's Table 1
    assert 3 <= len(wc.points) <= 250 and 10 <= len(wc.fixed) <= 250
    # masks agree with the boundaries
    rng = np.random.default_rng(0)
    check_mask(wc.target_region, cur.target_boundary, rng, n=400)
    check_mask(wc.source_region, cur.roi, rng, n=400)
    assert np.array_equal(wc.uncovered, wc.source_region & ~wc.target_region)
    if a > 0:  # bulge out: the target covers the source
        assert wc.uncovered.sum() <= 0.01 * wc.source_region.sum()
        assert wc.target_region.sum() > wc.source_region.sum()
    else:
        assert wc.target_region.sum() < wc.source_region.sum()
        assert wc.uncovered.sum() > 0


def _circle(R=100.0, n=400, c=CENTRE):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return c + R * np.c_[np.cos(t), np.sin(t)]


def _bump(a=0.3, half=0.6, R=100.0, n=60, mid=0.0):
    th = np.linspace(mid - half, mid + half, n)
    bump = 1 + a * np.sin(np.pi * (th - th[0]) / (2 * half))
    return CENTRE + np.c_[np.cos(th), np.sin(th)] * (R * bump)[:, None]


def _noisy_blob(n=300, seed=3):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return CENTRE + np.c_[np.cos(t), np.sin(t)] * (100 + 8 * np.cos(3 * t))[:, None] + rng.normal(0, 0.4, (n, 2))


@pytest.mark.parametrize("i, j, backwards, fixed", [
    (20, 90, False, "auto"), (150, 299, False, "longer"), (0, 60, False, "auto"),
    (-40, 10, False, "auto"),  # L runs over the ROI's first vertex
    (250, 340, True, "auto"),  # ... and is drawn against the ROI's direction
    (100, 180, True, (200.0, 80.0)),
])
def test_l_on_the_rois_own_vertices_moves_nothing(i, j, backwards, fixed):
    # Issue 5's identity: L drawn on the moving arc itself. L and the target
    # boundary are smoothed together, exactly as the ROI is, so they coincide.
    from rgbnwarp.field import HBRBFField

    roi = _noisy_blob()
    L = roi[np.arange(i, j) % len(roi)]
    if backwards:
        L = L[::-1]
    wc = cv.build_constraints(Step(roi, L, fixed=fixed), SHAPE)
    assert not wc.curves.closed and len(wc.points) >= 5 and len(wc.fixed) >= 10
    assert np.abs(wc.displacements).max() < 1e-9
    assert np.abs(wc.curves.target - wc.curves.moving_arc).max() < 1e-9
    assert np.array_equal(wc.uncovered, np.zeros(SHAPE, bool))
    field = HBRBFField.fit(wc.points, wc.displacements, wc.fixed)
    rows, cols = np.nonzero(wc.source_region)
    assert np.abs(field(np.c_[cols, rows].astype(float))).max() < 1e-6


def test_l_between_points_inside_roi_segments_moves_nothing():
    # the ends need not be vertices: L starts and ends inside ROI segments
    roi = _noisy_blob()
    P = roi[20] + 0.3 * (roi[21] - roi[20])
    Q = roi[90] + 0.6 * (roi[91] - roi[90])
    wc = cv.build_constraints(Step(roi, np.vstack([P, roi[21:91], Q])), SHAPE)
    assert np.abs(wc.displacements).max() < 1e-9


def test_l_on_the_moving_arc_gives_back_the_picture_end_to_end():
    # Issue 5's identity through rgbnwarp.warp.warp, relit and composed
    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.warp.run import warp
    from rgbnwarp.sketch import Sketch

    shape = (120, 160)
    rgbn, lighting = render_scene(shape)
    sketch = demo_sketch(shape)
    st = sketch.steps[0]
    n_moving = 41  # the demo's ROI: 41 points along the ball's right side, then the fixed arc
    step = Step(roi=st.roi, target=st.roi[:n_moving].copy(), fixed=st.fixed)
    wc = cv.build_constraints(step, shape)
    assert not wc.curves.closed and np.abs(wc.displacements).max() < 1e-9
    res = warp(rgbn, Sketch(steps=[step], light=sketch.light), lighting=lighting)
    np.testing.assert_allclose(res.result, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.color_warp, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.warped_normals, rgbn.normals, atol=1e-6, rtol=0)


def test_reversed_drawing_gives_the_same_constraints():
    a = cv.build_constraints(Step(_circle(), _bump()), SHAPE)
    b = cv.build_constraints(Step(_circle()[::-1], _bump()[::-1]), SHAPE)
    assert np.allclose(a.curves.target[[0, -1]], b.curves.target[[0, -1]], atol=1e-6)
    assert np.array_equal(a.target_region, b.target_region)


@pytest.mark.parametrize("shift", [1, 37, 150])
def test_where_the_roi_starts_does_not_matter(shift):
    # the ROI is supersampled from L's feet, not from its first point
    roi = _noisy_blob()
    L = CENTRE + (roi[20:80] - CENTRE) * (1 + 0.25 * np.sin(np.linspace(0, np.pi, 60)))[:, None]  # a bulge
    a = cv.build_constraints(Step(roi, L), SHAPE)
    b = cv.build_constraints(Step(np.roll(roi, shift, axis=0), L), SHAPE)
    for name in ("points", "displacements", "fixed"):
        assert np.abs(getattr(a, name) - getattr(b, name)).max() < 1e-9
    assert np.array_equal(a.target_region, b.target_region) and np.array_equal(a.source_region, b.source_region)


def test_explicit_fixed_choices():
    step = Step(_circle(), _bump(a=0.3, half=0.6))
    auto = cv.build_constraints(step, SHAPE)
    longer = cv.build_constraints(Step(_circle(), _bump(), fixed="longer"), SHAPE)
    shorter = cv.build_constraints(Step(_circle(), _bump(), fixed="shorter"), SHAPE)
    near = cv.build_constraints(Step(_circle(), _bump(), fixed=(100.0, 200.0)), SHAPE)
    la = cv.arc_length(auto.curves.fixed_arc)[-1]
    assert la == pytest.approx(cv.arc_length(longer.curves.fixed_arc)[-1])
    assert cv.arc_length(shorter.curves.fixed_arc)[-1] < la
    assert near.curves.fixed_arc.shape == auto.curves.fixed_arc.shape
    # shorter fixed arc: Λ is the small lens between L and the short arc
    assert shorter.target_region.sum() < 0.2 * shorter.source_region.sum()


def test_auto_prefers_the_arc_that_l_does_not_cross():
    # an S-shaped L that is partly inside and partly outside crosses the moving arc only
    th = np.linspace(-0.6, 0.6, 80)
    bump = 1 + 0.15 * np.sin(2 * np.pi * (th + 0.6) / 1.2)
    L = CENTRE + np.c_[np.cos(th), np.sin(th)] * (100 * bump)[:, None]
    wc = cv.build_constraints(Step(_circle(), L), SHAPE)
    assert cv.arc_length(wc.curves.fixed_arc)[-1] > cv.arc_length(wc.curves.moving_arc)[-1]
    assert wc.uncovered.sum() > 0 and (wc.target_region & ~wc.source_region).sum() > 0


def test_ends_within_snapping_distance_are_snapped():
    L = _bump()
    L[0] += (L[0] - CENTRE) / 100 * 4  # end 4 px outside
    L[-1] -= (L[-1] - CENTRE) / 100 * 3  # end 3 px inside
    overshoot = np.vstack([L, L[-1] + (L[-1] - CENTRE) / 100 * 8])  # and then 5 px past the ROI
    for curve in (L, overshoot):
        wc = cv.build_constraints(Step(_circle(), curve), SHAPE)
        ends = wc.curves.target[[0, -1]]
        assert dist_to(wc.curves.roi, ends, closed=True).max() < 1e-6


def test_split_points_pair_segments():
    roi, L = _circle(), _bump(a=0.3, half=0.6)
    split = np.array([[100.0 * 1.0 + 200, 200.0], [130.0 + 200, 200.0]])  # moving arc, then L
    wc = cv.build_constraints(Step(roi, L, split_points=split), SHAPE)
    assert wc.curves.splits.shape == (1, 2, 2)
    assert np.allclose(wc.curves.splits[0, 0], [330, 200], atol=0.5)
    assert np.allclose(wc.curves.splits[0, 1], [300, 200], atol=0.5)
    # the pair is a sample: the point of L at the split reads from the ROI's split point
    k = np.argmin(np.hypot(*(wc.points - wc.curves.splits[0, 0]).T))
    assert np.allclose(wc.sources[k], wc.curves.splits[0, 1], atol=1e-9)


def test_skeleton_samples_and_boundary_touching_ends():
    roi, L = _circle(), _bump(a=0.3, half=0.6)
    src = np.c_[np.linspace(150, 300, 30), np.full(30, 200.0)]
    tgt = np.c_[np.linspace(150, 330, 30), 200 + 5 * np.sin(np.linspace(0, np.pi, 30))]
    wc = cv.build_constraints(Step(roi, L, [Skeleton(src, tgt)]), SHAPE)
    sk = wc.kinds == "skeleton"
    assert sk.sum() >= 180 / wc.lengths.spacing - 1
    cur = wc.curves
    s_src, s_tgt = cur.skeletons[0]
    assert dist_to(s_tgt, wc.points[sk]).max() < 1e-6
    assert dist_to(s_src, wc.sources[sk]).max() < 1e-6
    # the end touching the boundary became a split pair instead of a skeleton sample
    assert cur.splits.shape == (1, 2, 2)
    assert dist_to(cur.target, cur.splits[:, 0]).max() < 1e-6


# -- constraints: closed L ---------------------------------------------------------------------


@SETTINGS
@given(outlines(), st.floats(0.7, 1.3), st.floats(-20, 20), st.floats(-20, 20), st.booleans())
def test_closed_target_invariants(outline, scale, dx, dy, reverse):
    _, r, seed = outline
    roi = outline_points(r, seed)
    L = (outline_points(r, seed + 7) - CENTRE) * scale + CENTRE + [dx, dy]
    L = np.vstack([L, L[:1]])  # closed: last point repeats the first
    if reverse:
        L = L[::-1]
    wc = cv.build_constraints(Step(roi, L), SHAPE)
    cur = wc.curves
    assert cur.closed and cur.fixed_arc is None and cur.moving_arc is None
    assert len(wc.fixed) == 0
    assert dist_to(cur.target, wc.points, closed=True).max() < 1e-6
    assert dist_to(cur.roi, wc.sources, closed=True).max() < 1e-6
    # cyclically monotone pairing
    sy = cv.project(cur.target, wc.points, closed=True)[1]
    sc = cv.project(cur.roi, wc.sources, closed=True)[1]
    assert (np.diff(sy) < 0).sum() <= 1 and (np.diff(sc) < 0).sum() <= 1
    # the best cyclic alignment of a scaled+shifted copy is the natural one:
    # displacements are close to the similarity's
    expect = (wc.points - CENTRE - [dx, dy]) / scale + CENTRE - wc.points
    assert np.median(np.hypot(*(wc.displacements - expect).T)) < 3.0
    check_mask(wc.target_region, cur.target_boundary, np.random.default_rng(1), n=400)


@pytest.mark.parametrize("n_splits", [1, 2, 3])
def test_closed_target_split_pairs_set_the_rotation(n_splits):
    t = np.linspace(0, 2 * np.pi, 500, endpoint=False)
    roi = CENTRE + np.c_[np.cos(t), np.sin(t)] * (100 + 12 * np.cos(3 * t))[:, None]
    ang = np.deg2rad(30)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    L = (roi - CENTRE) @ rot.T + CENTRE
    L = np.vstack([L, L[:1]])
    p = roi[[0, 180, 330][:n_splits]]
    split = np.vstack([p, (p - CENTRE) @ rot.T + CENTRE])
    wc = cv.build_constraints(Step(roi, L, split_points=split), SHAPE)
    assert wc.curves.splits.shape == (n_splits, 2, 2)
    expect = (wc.points - CENTRE) @ rot + CENTRE  # R^-1 y
    err = np.hypot(*(wc.sources - expect).T)
    assert np.median(err) < 0.5 and err.max() < 2.0


def test_fixed_none_makes_open_l_a_full_object_deformation():
    L = _circle(R=80)[:380]
    wc = cv.build_constraints(Step(_circle(), L, fixed="none"), SHAPE)
    assert wc.curves.closed and len(wc.fixed) == 0


# -- diagnostics -----------------------------------------------------------------------------------


def test_end_too_far_names_the_distance():
    L = _bump()
    L[0] = CENTRE + (L[0] - CENTRE) * 1.2
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: the start of L \(\d+\.\d, \d+\.\d\) is 20\.\d px from the ROI boundary \(snap_distance 11\.1 px\); redraw L so that it starts on the ROI, or raise snap_distance"):
        cv.build_constraints(Step(_circle(), L), SHAPE)
    with pytest.raises(CurveError, match=r"steps\[3\]\.target: the start of L \(.*\) is 20\.\d px"):
        cv.build_constraints(Step(_circle(), L), SHAPE, step_index=3)
    cv.build_constraints(Step(_circle(), L), SHAPE, snap_distance=25.0)


def test_self_intersecting_roi():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    eight = CENTRE + np.c_[100 * np.sin(t), 60 * np.sin(2 * t) * (1 + 0.6 * np.sin(t))]
    with pytest.raises(CurveError, match=r"steps\[0\]\.roi: crosses itself near \(200\.0, 200\.0\); redraw the ROI as a simple loop"):
        cv.build_constraints(Step(eight, _bump()), SHAPE)


def test_self_intersecting_target():
    th = np.linspace(-0.6, 0.6, 100)
    loop = CENTRE + np.c_[np.cos(th), np.sin(th)] * 100 * (1 + 0.3 * np.sin(np.pi * (th + 0.6) / 1.2))[:, None]
    loop[40:60] += np.c_[np.sin(np.linspace(0, 2 * np.pi, 20)) * 40, np.zeros(20)] + [0, 0]
    loop[40:60, 1] = loop[40, 1] + np.sin(np.linspace(0, 2 * np.pi, 20)) * 25
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: L crosses itself near .*; redraw L without loops"):
        cv.build_constraints(Step(_circle(), loop), SHAPE)


def test_l_crossing_both_arcs():
    # L leaves the ROI, re-enters across the far side and comes back: it crosses both arcs
    q = CENTRE + 100 * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])
    L = np.array([[300.0, 200], [340, 200], [340, 260], [150, 260], [150, 330], [250, 330], q])
    L = cv.resample(L, 1.0)
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: L crosses the ROI boundary between its ends near \(.*\) and near \(.*\); redraw L so that it meets the ROI only at its ends"):
        cv.build_constraints(Step(_circle(), L), SHAPE)


def test_l_crossing_the_explicitly_fixed_arc():
    th = np.linspace(-0.6, 0.6, 80)
    bump = 1 + 0.15 * np.sin(2 * np.pi * (th + 0.6) / 1.2)
    L = CENTRE + np.c_[np.cos(th), np.sin(th)] * (100 * bump)[:, None]
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: L crosses the fixed arc near \(.*\); redraw L so that it meets the ROI only at its ends, or choose the other arc as fixed"):
        cv.build_constraints(Step(_circle(), L, fixed="shorter"), SHAPE)


def test_both_ends_on_one_point():
    # ends 2.5 px apart, both on the ROI: more than the close distance (1.8 px), so L is open
    L = np.vstack([[300.0, 199.0], [340, 150], [380, 200], [340, 250], [300.0, 201.5]])
    L = cv.resample(L, 1.0)
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: both ends of L meet the ROI at the same point \(300\.0, 199\.0\); draw L from one point of the ROI to another"):
        cv.build_constraints(Step(_circle(), L), SHAPE)


def test_close_sheets():
    # a skeleton whose target runs along the fixed arc, half a pixel inside it, but moves
    roi, L = _circle(), _bump()
    th = np.linspace(2.0, 2.6, 40)
    tgt = CENTRE + np.c_[np.cos(th), np.sin(th)] * 99.5
    src = tgt * 0.0 + CENTRE + np.c_[np.cos(th), np.sin(th)] * 60
    with pytest.raises(CurveError, match=r"steps\[0\]: close sheets: a skeleton sample at \(.*\) and a fixed sample at \(.*\) are 0\.\d\d px apart but move \d+\.\d px differently; keep L, the skeletons and the fixed arc at least 1\.8 px apart"):
        cv.build_constraints(Step(roi, L, [Skeleton(src, tgt)]), SHAPE, snap_distance=0.2)


def test_close_sheets_from_a_squeezed_l():
    # a quarter of the circle (157 px) maps onto the first 4 px of L
    roi = _circle()
    L = np.vstack([CENTRE + [0, -100] + np.c_[np.linspace(0, 3, 10), np.linspace(0, 3, 10)],
                   CENTRE + [3, -97] + np.c_[np.linspace(0, -3, 10), np.linspace(0, 197, 10)]])
    split = np.array([[300.0, 200.0], L[9]])
    with pytest.raises(CurveError, match=r"close sheets: a boundary sample at .* and a boundary sample at .*; a long stretch of the ROI is squeezed onto a short piece of L; add split points"):
        cv.build_constraints(Step(roi, L, split_points=split, fixed=(100.0, 200.0)), SHAPE)  # left half fixed


def test_auto_keeps_the_longer_arc_on_a_near_tie():
    # a straight cut through the middle: both choices change about half the disc
    L = np.c_[np.full(50, 203.0), np.linspace(100.05, 299.95, 50)]
    wc = cv.build_constraints(Step(_circle(), L), SHAPE)
    assert cv.arc_length(wc.curves.fixed_arc)[-1] > cv.arc_length(wc.curves.moving_arc)[-1]


def test_skeleton_end_mismatch():
    src = np.c_[np.linspace(150, 300, 30), np.full(30, 200.0)]
    tgt = np.c_[np.linspace(150, 280, 30), np.full(30, 200.0)]
    with pytest.raises(CurveError, match=r"steps\[0\]\.skeletons\[0\]: the source's end touches the moving part of the ROI but the target's end is inside the region"):
        cv.build_constraints(Step(_circle(), _bump(), [Skeleton(src, tgt)]), SHAPE)
    # drawn in opposite directions: the message says how they are paired
    tgt = np.c_[np.linspace(330, 150, 30), np.full(30, 200.0)]
    with pytest.raises(CurveError, match=r"the source's start is inside the region but the target's start touches L.*draw the source and the target in the same direction"):
        cv.build_constraints(Step(_circle(), _bump(), [Skeleton(src, tgt)]), SHAPE)


def test_split_point_far_from_boundary_and_unbalanced():
    with pytest.raises(CurveError, match=r"steps\[0\]\.split_points\[0\]: \(250\.0, 200\.0\) is 50\.0 px from the boundary"):
        cv.build_constraints(Step(_circle(), _bump(), split_points=[[250.0, 200.0]]), SHAPE)
    with pytest.raises(CurveError, match=r"steps\[0\]\.split_points: 1 lie on the moving part of the ROI and 0 on L; split points come in pairs: mark each split once on the ROI and once on L"):
        cv.build_constraints(Step(_circle(), _bump(), split_points=[[300.0, 200.0]]), SHAPE)


def test_splits_out_of_order():
    # two skeletons whose boundary ends pair ROI and L points in opposite orders
    th = np.array([-0.3, 0.3])
    on_roi = CENTRE + 100 * np.c_[np.cos(th), np.sin(th)]
    L = _bump(a=0.3, half=0.6, n=200)
    inner = CENTRE + 40 * np.c_[np.cos(th), np.sin(th)]
    sks = [
        Skeleton(np.vstack([inner[0], on_roi[0]]), np.vstack([inner[0], L[150]])),
        Skeleton(np.vstack([inner[1], on_roi[1]]), np.vstack([inner[1], L[50]])),
    ]
    with pytest.raises(CurveError, match=r"steps\[0\]\.split_points: the splits \(split points and skeleton ends\) are in a different order along the ROI and along L"):
        cv.build_constraints(Step(_circle(), L, sks), SHAPE)


def test_malformed_step_is_reported_before_geometry():
    with pytest.raises(CurveError, match=r"steps\[0\]\.roi: needs at least 3 distinct points, got 2"):
        cv.build_constraints(Step([[0.0, 0], [1, 1]], _bump()), SHAPE)
    with pytest.raises(CurveError, match=r"steps\[0\]\.target\[5\]: point \(.*\) lies \d+ px outside the 400x400 image"):
        L = _bump()
        L[5] = [5000.0, 10]
        cv.build_constraints(Step(_circle(), L), SHAPE)
    with pytest.raises(CurveError, match=r"spacing: must be a positive number of pixels"):
        cv.build_constraints(Step(_circle(), _bump()), SHAPE, spacing=0)


def test_summary_text():
    text = cv.summarize(__import__("rgbnwarp.sketch", fromlist=["Sketch"]).Sketch([Step(_circle(), _bump())]), SHAPE)
    assert "steps[0]: open L, fixed arc: auto" in text and "value samples" in text


# -- the remembered curves of a live preview (constraints.build._Recent) ----------------


def _drag_steps(n=4):
    """A demo step and copies with only the middle of L moved (the ends, ROI and skeletons kept)."""
    from rgbnwarp.apps.demo import demo_sketch

    step = demo_sketch((256, 256)).steps[0]
    out = []
    for k in range(n):
        t = step.target.copy()
        m = len(t)
        w = np.clip(1 - np.abs(np.arange(m) - m / 2) / (m / 4), 0, None)
        t[:, 0] += 1.5 * k * w
        out.append(Step(step.roi.copy(), t, [Skeleton(s.source.copy(), s.target.copy()) for s in step.skeletons],
                        step.split_points.copy(), step.fixed))
    return out


def _constraint_arrays(c):
    cur = c.curves
    return [c.points, c.displacements, c.fixed, c.target_region, c.source_region, c.uncovered,
            cur.roi, cur.target, cur.moving_arc, cur.fixed_arc, cur.target_boundary, cur.splits,
            *[a for pair in cur.skeletons for a in pair]]


def test_remembered_curves_give_the_same_constraints_as_computing_them_again(monkeypatch):
    from rgbnwarp.constraints import build

    steps = _drag_steps()
    monkeypatch.setattr(build, "_RECENT", build._Recent(size=0))  # nothing remembered
    fresh = [_constraint_arrays(cv.build_constraints(s, (256, 256))) for s in steps]
    monkeypatch.setattr(build, "_RECENT", build._Recent())
    for _ in range(2):  # the second round reads everything it can from the cache
        again = [_constraint_arrays(cv.build_constraints(s, (256, 256))) for s in steps]
        for a, b in zip(fresh, again):
            assert len(a) == len(b)
            for x, y in zip(a, b):
                assert x.dtype == y.dtype and np.array_equal(x, y)
    assert len(build._RECENT._items) > 0


def test_changing_a_result_does_not_change_the_next_one(monkeypatch):
    from rgbnwarp.constraints import build

    monkeypatch.setattr(build, "_RECENT", build._Recent())
    step = _drag_steps(1)[0]
    first = cv.build_constraints(step, (256, 256))
    expected = [a.copy() for a in _constraint_arrays(first)]
    for a in _constraint_arrays(first):  # a caller scribbling over what it got
        a[...] = 0
    second = cv.build_constraints(step, (256, 256))
    for x, y in zip(expected, _constraint_arrays(second)):
        assert np.array_equal(x, y)


def test_recent_keeps_only_the_last_few_and_caches_no_failure():
    from rgbnwarp.constraints import build

    recent = build._Recent(size=2)
    calls = []
    for k in (1, 2, 1, 3, 1):
        assert recent.get(k, lambda k=k: calls.append(k) or k * 10) == k * 10
    assert calls == [1, 2, 3]  # 1 was kept (used again before 3 came), 2 was pushed out
    assert list(recent._items) == [3, 1]
    with pytest.raises(ZeroDivisionError):
        recent.get(4, lambda: 1 / 0)
    assert 4 not in recent._items


@pytest.mark.parametrize("closed", [False, True])
def test_arc_length_and_area_are_the_plain_formulas(closed, rng):
    from rgbnwarp._shared.polyline import arc_length, signed_area

    for n in (0, 1, 2, 7, 300):
        pts = rng.normal(0, 50, (n, 2))
        ring = np.vstack([pts, pts[:1]]) if closed else pts
        plain = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ring, axis=0).T))])
        assert np.array_equal(arc_length(pts, closed), plain)
        if n:
            x, y = pts[:, 0], pts[:, 1]
            assert signed_area(pts) == 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@pytest.mark.parametrize("same", [False, True])
def test_crossings_sweep_finds_what_testing_every_pair_finds(same, rng):
    """The x sweep of the broad phase against the exact test on every pair of segments."""
    from rgbnwarp._shared.polyline import _crossings, _intersect, _segments

    found = 0
    for trial in range(30):
        n = int(rng.integers(70, 160))  # more than 4096 pairs: the sweep, not the brute force
        a = np.cumsum(rng.normal(0, 1.5, (n, 2)), axis=0)
        b = a if same else np.cumsum(rng.normal(0, 1.5, (n + 7, 2)), axis=0) + rng.normal(0, 3, 2)
        closed = bool(trial % 2)
        got = _crossings(a, closed, b, closed, same=same)
        a0, a1 = _segments(a, closed)
        b0, b1 = _segments(b, closed)
        ia, ib = (x.ravel() for x in np.meshgrid(np.arange(len(a0)), np.arange(len(b0)), indexing="ij"))
        if same:
            gap = np.abs(ia - ib)
            if closed:
                gap = np.minimum(gap, len(a0) - gap)
            keep = (ia < ib) & (gap > 1)
            ia, ib = ia[keep], ib[keep]
        ok, pts = _intersect(a0[ia], a1[ia], b0[ib], b1[ib])
        want = [(int(i), int(j)) for i, j in zip(ia[ok], ib[ok])]
        assert [(i, j) for _, i, j in got] == sorted(want)
        for (p, i, j), q in zip(got, pts[ok][np.lexsort((ib[ok], ia[ok]))]):
            assert np.array_equal(p, q)
        found += len(got)
    assert found > 30  # random walks cross: the comparison is not of empty lists


@pytest.mark.parametrize("seed", range(6))
def test_shift_cost_kernel_equals_rolling_the_roi(seed):
    """The closed L's start search (constraints._kernels) against its NumPy twin: the same
    costs to 1e-12 relative and the same best start, on jittered loops of any vertex count."""
    from naive import shift_costs
    from rgbnwarp.constraints import _kernels

    rng = np.random.default_rng(seed)
    N, n = int(rng.integers(5, 900)), int(rng.integers(3, 300))
    t = np.linspace(0, 2 * np.pi, N, endpoint=False)
    roi = np.c_[200 + 80 * np.cos(t), 150 + 60 * np.sin(t)] + rng.normal(0, 2, (N, 2))
    s = rng.uniform(0, 2 * np.pi) + np.linspace(0, 2 * np.pi, n, endpoint=False)
    y = np.c_[210 + 90 * np.cos(s), 140 + 55 * np.sin(s)]
    offsets = np.round(np.arange(n) * (N / n)).astype(np.int64) % N
    want = shift_costs(roi, y, offsets)
    got = np.empty(N)
    _kernels.shift_cost_kernel(roi, np.einsum("ij,ij->i", roi, roi), y, offsets, got)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9 * np.abs(want).max())
    assert int(np.argmin(got)) == int(np.argmin(want))


def test_the_curves_squeeze_limit_is_the_fields_close_sheet_limit():
    from rgbnwarp.field import CLOSE_SHEET_SQUEEZE

    assert cv.SQUEEZE_RATIO == CLOSE_SHEET_SQUEEZE


@pytest.mark.parametrize("kind", ["open", "open with a split", "closed"])
def test_pair_curves_is_the_pairing_of_the_samples(kind):
    """At the samples' own spacing, pair_curves gives the boundary samples themselves (and, for
    an open L, the feet they leave out); finer, its points lie on L and on the moving curve."""
    roi = _circle()
    if kind == "closed":
        t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        L = np.column_stack([200 + 115 * np.cos(t), 200 + 95 * np.sin(t)])
        step = Step(roi, L)
    elif kind == "open":
        step = Step(roi, _bump(a=0.3, half=0.6))
    else:
        split = np.array([[300.0, 200.0], [330.0, 200.0]])
        step = Step(roi, _bump(a=0.3, half=0.6), split_points=split)
    wc = cv.build_constraints(step, SHAPE)
    L = wc.curves.target
    closed = bool(wc.curves.closed)
    spacing = wc.lengths.target_spacing(cv.arc_length(L, closed)[-1])
    on_l, on_m = cv.pair_curves(wc, spacing)
    b = wc.kinds == "boundary"
    y, c = wc.points[b], wc.sources[b]
    if not closed:
        np.testing.assert_array_equal(on_l[[0, -1]], L[[0, -1]])
        np.testing.assert_array_equal(on_m[[0, -1]], wc.curves.moving_arc[[0, -1]])
        on_l, on_m = on_l[1:-1], on_m[1:-1]
    np.testing.assert_allclose(on_l, y, atol=1e-9)
    np.testing.assert_allclose(on_m, c, atol=1e-9)
    fine_l, fine_m = cv.pair_curves(wc, 0.25 * spacing)
    M = wc.curves.roi if closed else wc.curves.moving_arc
    assert len(fine_l) > 3 * len(on_l)
    assert cv.project(L, fine_l, closed=closed)[0].max() < 1e-6
    assert cv.project(M, fine_m, closed=closed)[0].max() < 1e-6
    with pytest.raises(InputError, match="spacing must be a positive number"):
        cv.pair_curves(wc, 0.0)
