"""The soft new outline (rgbnwarp.compose.outline, issue 25 item 2): exact sub-pixel coverage,
the kernel against its NumPy twin, the band against rendered 3-D truth and a thin-plate-spline
warp, tiled = untiled, and the coverage kept with the result."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import naive
import outline_scenes as OS
from rgbnwarp import compose as C
from rgbnwarp.compose import _kernels as K
from rgbnwarp.compose.outline import half_plane_coverage, polyline_distance
from rgbnwarp._shared.polyline import rasterize_polygon
from rgbnwarp.errors import InputError
from rgbnwarp.warp.run import warp


def _rotated_square(cx, cy, half, angle):
    a = math.radians(angle)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * half
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return corners @ rot.T + (cx, cy)


def test_half_plane_coverage_is_the_exact_area_of_the_clipped_pixel(rng):
    for _ in range(400):
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([math.cos(ang), math.sin(ang)])
        t = rng.uniform(-1.0, 1.0)
        # the half-plane n.(p - centre) <= t, pixel centred at the origin
        sq = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
        want = naive.polygon_area(naive.clip_polygon(sq, n[0], n[1], t))
        got = half_plane_coverage(np.array([t]), np.array([abs(n[0])]), np.array([abs(n[1])]))[0]
        assert got == pytest.approx(want, abs=1e-12)
    # axis-aligned and diagonal edges, and the ends of the ramp
    np.testing.assert_allclose(half_plane_coverage(np.array([-0.5, 0.0, 0.25, 0.5]), 1.0, 0.0),
                               [0.0, 0.5, 0.75, 1.0], atol=1e-15)
    d = math.sqrt(0.5)
    np.testing.assert_allclose(half_plane_coverage(np.array([-d, 0.0, d]), d, d), [0, 0.5, 1],
                               atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 17.0, 45.0, 63.0])
@pytest.mark.parametrize("rim", [0.8, 1.0, 2.0])
def test_coverage_is_the_exact_area_of_the_grown_polygon_along_its_edges(angle, rim):
    """Λ a rotated square, L its whole outline: outside Λ, each pixel's coverage is the exact
    area (Sutherland–Hodgman clipping, tests/naive.py) of the pixel inside the square grown
    by ``rim`` -- for every pixel whose nearest point of L lies on an edge, not at a corner."""
    h, w = 70, 80
    square = _rotated_square(40.3, 34.7, 22.0, angle)
    inside = rasterize_polygon(square, (h, w))
    cov = C.outline_coverage(np.vstack([square, square[:1]]), inside, rim=rim, closed=True)
    assert cov.dtype == np.float32 and np.all(cov[inside] == 1.0)
    # the grown square's straight edges: each edge moved out by rim
    grown = _rotated_square(40.3, 34.7, 22.0 + rim, angle)
    corners = square
    checked = 0
    for r in range(h):
        for c in range(w):
            if inside[r, c] or cov[r, c] == 0:
                continue
            if np.min(np.hypot(corners[:, 0] - c, corners[:, 1] - r)) < rim + 2.0:
                continue  # near a corner the grown region is rounded, not the square
            want = naive.pixel_area_in_convex(grown, c, r)
            assert cov[r, c] == pytest.approx(want, abs=2e-6), (r, c)
            checked += 1
    assert checked > 150
    # nothing farther than rim + half the pixel's diagonal
    dist = polyline_distance(np.vstack([square, square[:1]]), (h, w), reach=rim + 2, closed=True)[0]
    assert np.all(cov[~inside & (dist > rim + math.sqrt(0.5) + 1e-9)] == 0)


def test_coverage_of_a_disc_sums_to_the_area_of_the_grown_disc():
    """A circle of radius R grown by the rim: the coverage adds up to pi (R + rim)^2 within
    0.1 % (the half-plane coverage of a curve of radius 30 px), per pixel within 0.01 of the
    exact area (a 64 x 64 sampling of each pixel)."""
    h, w, cx, cy, R, rim = 90, 100, 50.2, 44.6, 30.0, 2.0
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    circle = np.stack([cx + R * np.cos(t), cy + R * np.sin(t)], axis=1)
    inside = rasterize_polygon(circle, (h, w))
    cov = C.outline_coverage(np.vstack([circle, circle[:1]]), inside, rim=rim, closed=True)
    # the polygon's own area and its grown outline (the 720-gon, not the circle)
    area = naive.polygon_area(circle) + 2 * np.pi * (R * np.cos(np.pi / 720)) * rim + np.pi * rim ** 2
    # inside pixels count whole: add back the parts of them the polygon misses (their exact
    # coverage is the grown disc's too: R is far above the pixel)
    assert cov.sum() == pytest.approx(area, rel=1e-3)
    o = (np.arange(64) + 0.5) / 64 - 0.5
    for r, c in [(44, 83), (44, 84), (20, 70), (70, 30), (14, 50), (75, 52)]:
        yy, xx = np.meshgrid(r + o, c + o, indexing="ij")
        exact = np.mean(np.hypot(xx - cx, yy - cy) <= R + rim)
        if not inside[r, c]:
            assert cov[r, c] == pytest.approx(exact, abs=0.01), (r, c)


def test_rim_zero_is_the_binary_region_and_bad_inputs_are_refused():
    inside = np.zeros((10, 12), bool)
    inside[3:7, 4:9] = True
    line = np.array([[4.0, 3.0], [9.0, 3.0]])
    np.testing.assert_array_equal(C.outline_coverage(line, inside, rim=0), inside.astype(np.float32))
    with pytest.raises(InputError, match=r"rim must be a number of pixels >= 0, got -1"):
        C.outline_coverage(line, inside, rim=-1)
    with pytest.raises(InputError, match=r"curve must be an \(N, 2\) array of N >= 2 finite"):
        C.outline_coverage(line[:1], inside)
    with pytest.raises(InputError, match=r"inside must be an \(h, w\) mask"):
        C.outline_coverage(line, inside[0])


def test_distance_kernel_equals_its_numpy_twin(rng):
    for closed in (False, True):
        pts = rng.uniform([5, 4], [45, 36], size=(9, 2))
        pts[3] = pts[2]  # a zero-length segment
        shape, origin, reach = (30, 40), (3, 2), 3.5
        dist = np.full(shape, np.inf)
        ax, ay = np.zeros(shape), np.zeros(shape)
        K.polyline_distance_kernel(pts, closed, origin[0], origin[1], reach, dist, ax, ay)
        want, wx, wy = naive.polyline_distance(pts, closed, shape, origin, reach)
        np.testing.assert_array_equal(np.isfinite(dist), np.isfinite(want))
        ok = np.isfinite(want)
        np.testing.assert_allclose(dist[ok], want[ok], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ax[ok], wx[ok], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ay[ok], wy[ok], rtol=0, atol=1e-12)


# -- against rendered 3-D truth and a thin-plate-spline warp ----------------------------------


def _tps(picture, step, shape):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from outline import tps_warp

    return tps_warp(picture, step, shape)


SCENE = ((240, 320), (160.0, 120.0), 60.0)


@pytest.mark.slow
@pytest.mark.parametrize("edit, sx, sy, depth, shadow, soft_vs_tps", [
    ("stretch", 1.2, 1.0, "keep", True, 1.06),
    ("squeeze", 0.8, 1.0, "keep", True, 1.06),
    ("shrink", 0.85, 0.85, "scale", False, 0.95),
    ("grow", 1.15, 1.15, "scale", True, 1.0),
])
def test_the_band_around_a_new_outline_is_no_worse_than_a_thin_plate_spline_warps(
        edit, sx, sy, depth, shadow, soft_vs_tps):
    """The ellipsoid reshaped, its truth rendered 4x4 supersampled, the ROI drawn on its
    outline (benchmarks/outline.py, table 1): the mean error within 2.5 px of the new
    outline is within the table's bound of a TPS colour warp's, and at most 0.75 of the hard
    composite's where a contact shadow lies beyond the ROI."""
    shape, centre, r = SCENE
    bg = OS.backdrop(shape)
    render = OS.render
    OS.render = lambda b, c, a, **k: render(b, c, a, shadow=shadow)
    try:
        src, truth, sketch, _ = OS.edit(bg, centre, r, sx, sy, margin=0.0, depth=depth)
    finally:
        OS.render = render
    band = OS.band(shape, centre, sx * r, sy * r)

    def err(p):
        return float(np.abs(np.asarray(p) - truth.shaded)[band].mean())

    soft, hard = warp(src.shaded, sketch), warp(src.shaded, sketch, outline=0.0)
    tps = _tps(src.shaded, sketch.steps[0], shape)
    assert err(soft.result) <= soft_vs_tps * err(tps)
    if shadow:
        assert err(soft.result) <= 0.75 * err(hard.result)


def test_the_band_changes_only_pixels_near_l_and_is_the_coverage_blend():
    """Outside Λ, Γ and the band, the picture is the input's to the bit; in the band the
    result lies between the layer and what is under it; coverage is 1 on Λ and 0 on Γ's
    inside, and the colour warp carries the same outline."""
    shape, centre, r = (120, 160), (80.0, 60.0), 30.0
    bg = OS.backdrop(shape)
    src, _, sketch, _ = OS.edit(bg, centre, r, 0.8, 1.0, margin=0.0)
    res = warp(src, sketch, lighting=OS.LIGHT)
    from rgbnwarp import constraints as CV

    cons = CV.build_constraints(sketch.steps[0], shape)
    lam = cons.target_region
    cov = res.coverage
    assert cov.dtype == np.float32 and cov.min() >= 0 and cov.max() <= 1
    assert np.all(cov[lam] == 1) and np.all(cov[res.uncovered & (cov == 0)] == 0)
    soft = (cov > 0) & (cov < 1)
    assert soft.sum() > 2 * np.pi * 0.8 * r  # a ring of partly covered pixels along all of L
    dist = polyline_distance(cons.curves.target, shape, reach=12, closed=True)[0]
    band = (cov > 0) & ~lam
    assert np.all(dist[band] < C.RIM + 0.71)
    untouched = ~lam & ~res.uncovered & (cov == 0)
    untouched &= dist > C.REACH + 1  # (the layer's carried shading reaches that far)
    assert res.result[untouched].tobytes() == src.shaded[untouched].tobytes()
    assert res.color_warp[untouched].tobytes() == src.shaded[untouched].tobytes()
    hard = warp(src, sketch, lighting=OS.LIGHT, outline=0.0)
    assert np.all(hard.coverage[lam] == 1) and np.all(hard.coverage[~lam] == 0)


def test_tiled_and_multi_step_warps_keep_the_outline_bit_for_bit():
    """tile= gives the untiled pictures and coverage to the bit with the band, over two steps
    (the second reshaping the first's result) and in colour-only mode."""
    from rgbnwarp.sketch import Sketch

    shape, centre, r = (120, 160), (80.0, 60.0), 30.0
    src, _, sk1, _ = OS.edit(OS.backdrop(shape), centre, r, 0.85, 1.0, margin=0.0)
    _, _, sk2, _ = OS.edit(OS.backdrop(shape), centre, 0.85 * r, 1.0, 1.1, margin=2.0)
    two = Sketch(steps=[sk1.steps[0], sk2.steps[0]])
    names = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
             "uncovered", "known", "residue_split", "coverage")
    for picture, kw in ((src, {"lighting": OS.LIGHT}), (src.shaded, {})):
        for sketch in (sk1, two):
            want = warp(picture, sketch, **kw)
            got = warp(picture, sketch, tile=24, **kw)
            for n in names:
                a, b = getattr(got, n), getattr(want, n)
                assert (a is None) == (b is None), n
                if b is not None:
                    assert a.tobytes() == b.tobytes(), n
            assert want.coverage.min() >= 0 and want.coverage.max() <= 1


def test_coverage_is_saved_with_the_float_arrays(tmp_path):
    shape, centre, r = (80, 100), (50.0, 40.0), 20.0
    src, _, sketch, _ = OS.edit(OS.backdrop(shape), centre, r, 1.2, 1.0, margin=0.0)
    from rgbnwarp.io.result import save_result

    res = warp(src.shaded, sketch)
    written = save_result(res, tmp_path / "out", float_arrays=True)
    got = np.load(written["coverage.npy"])
    np.testing.assert_array_equal(got, res.coverage)
    assert "coverage.png" not in written  # (a picture's own alpha goes into RGBA outputs: docs/rgba.md)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert res.report["outline"] == C.RIM and res.report["steps"][0]["outline_pixels"] > 100


def _threads():
    import numba

    return numba.config.NUMBA_NUM_THREADS


def _band(rng, shape=(23, 31), p=0.3):
    band = rng.random(shape) < p
    return np.nonzero(band)


def test_band_means_kernel_equals_its_numpy_twin(rng):
    rr, cc = _band(rng)
    rr, cc = rr + 40, cc + 7  # (picture rows and columns: the band's first row is not 0)
    values, under = rng.random((rr.size, 3)), rng.random((rr.size, 3))
    g = np.exp(-0.5 * np.arange(-3, 4) ** 2.0)
    at = rng.choice(rr.size, size=40, replace=False)
    y0 = int(rr[0])
    row_start = np.searchsorted(rr, np.arange(y0, int(rr[-1]) + 2))
    ml, mu = np.empty((40, 3)), np.empty((40, 3))
    taps = len(g) ** 2
    K.band_means_kernel(row_start, cc.astype(np.int64), y0, rr[at].astype(np.int64),
                        cc[at].astype(np.int64), g, values, under, ml, mu,
                        np.empty((_threads(), taps), np.int64), np.empty((_threads(), taps)))
    wl, wu = naive.band_means(rr, cc, rr[at], cc[at], g, values, under)
    np.testing.assert_allclose(ml, wl, rtol=0, atol=1e-14)
    np.testing.assert_allclose(mu, wu, rtol=0, atol=1e-14)


@pytest.mark.parametrize("closed", [False, True])
def test_band_pixels_kernel_equals_its_numpy_twin(rng, closed):
    shape = (70, 90)
    t = np.linspace(0, 2 * np.pi, 41)[:-1]
    pts = np.c_[45 + 25 * np.cos(t) + rng.normal(0, 0.7, t.size), 35 + 18 * np.sin(t)]
    if not closed:
        pts = pts[:28]
    region = np.zeros(shape, bool)
    region[20:50, 25:60] = True
    for rim, reach in ((2.0, 5.0), (1.3, 0.0), (0.6, 3.5)):
        pad = float(int(math.ceil(max(rim + 1.0, reach))) + 1)
        box = (5, 3, 88, 69)
        h, w = box[3] - box[1], box[2] - box[0]
        rows, cols = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
        alpha, carry = np.empty(h * w, np.float32), np.empty(h * w, np.float32)
        scratch = np.empty((_threads(), 3, K.STRIP, w))
        n = K.band_pixels_kernel(pts, closed, box[0], box[1], h, w, region, rim, reach, pad, rows,
                                 cols, alpha, carry, scratch)
        wr, wc, wa, wk = naive.band_pixels(pts, closed, box, region, rim, reach, pad)
        assert n == wr.size > 100
        np.testing.assert_array_equal(rows[:n], wr)
        np.testing.assert_array_equal(cols[:n], wc)
        np.testing.assert_allclose(alpha[:n], wa, rtol=0, atol=1e-7)
        np.testing.assert_allclose(carry[:n], wk, rtol=0, atol=1e-7)


def test_outline_band_is_the_coverage_and_the_carry_beyond_lambda():
    """outline_band's sparse band: outline_coverage and carry_weight (the public, window-
    sized functions) at every pixel outside Λ where either is above 0, and nowhere else."""
    shape = (80, 100)
    t = np.linspace(0, 2 * np.pi, 200)[:-1]
    L = np.c_[50 + 22 * np.cos(t), 40 + 15 * np.sin(t)]
    region = rasterize_polygon(L, shape)
    band = C.outline_band(L, region, closed=True)
    cov = C.outline_coverage(L, region, rim=C.RIM, closed=True)
    dist = polyline_distance(L, shape, reach=C.REACH + 4, closed=True)[0]
    carry = C.carry_weight(np.where(region, np.inf, dist), C.RIM, C.REACH)
    want = ~region & ((cov > 0) | (carry > 0))
    rr, cc = np.nonzero(want)
    np.testing.assert_array_equal(band.rows, rr)
    np.testing.assert_array_equal(band.cols, cc)
    np.testing.assert_array_equal(band.alpha, cov[rr, cc])
    np.testing.assert_array_equal(band.carry, carry[rr, cc])
    assert band.box == (cc.min(), rr.min(), cc.max() + 1, rr.max() + 1)
    assert C.outline_band(L, region, rim=0.0) is None
    with pytest.raises(InputError, match=r"curve must be an \(N, 2\) array"):
        C.outline_band(L[:1], region)


def test_near_field_kernel_equals_its_numpy_twin(rng):
    shape = (60, 80)
    arc = np.c_[np.linspace(10, 70, 30), 30 + 6 * np.sin(np.linspace(0, 3, 30))]
    L = arc + [0.0, -4.0] + rng.normal(0, 0.3, arc.shape)
    source = np.zeros(shape, bool)
    source[5:30, 10:70] = True
    region = np.zeros(shape, bool)
    region[5:24, 12:66] = True
    box = (2, 10, 79, 50)
    h, w = box[3] - box[1], box[2] - box[0]
    for reach in (5.0, 2.5):
        rows, cols = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
        n = K.near_field_kernel(arc, False, L, False, box[0], box[1], h, w, source, region, reach,
                                reach + 1.0, rows, cols, np.empty((_threads(), 4, K.STRIP, w)))
        wr, wc = naive.near_field(arc, False, L, False, box, source, region, reach, reach + 1.0)
        assert n == wr.size > 20
        np.testing.assert_array_equal(rows[:n], wr)
        np.testing.assert_array_equal(cols[:n], wc)
    got = C.near_field(arc, L, source, region)
    assert got is not None and not (source | region)[got].any()
    assert C.near_field(None, L, source, region) is None


def test_blend_kernel_equals_its_numpy_twin(rng):
    n = 300
    values = rng.random((n, 3)).astype(np.float32)
    under = rng.random((n, 3)).astype(np.float32)
    alpha = rng.random(n).astype(np.float32)
    carry = np.where(rng.random(n) < 0.5, rng.random(n), 0.0).astype(np.float32)
    at = np.flatnonzero(carry > 0)
    ml = rng.random((at.size, 3)).astype(np.float32)
    mu = rng.random((at.size, 3)).astype(np.float32) + np.float32(0.01)
    picture = np.zeros((2 * n, 3), np.float32)
    flat = rng.permutation(2 * n)[:n]
    out = np.empty((n, 3), np.float32)
    K.blend_kernel(picture, flat, values, under, alpha, carry, at, ml, mu, out)
    want = naive.outline_blend(values, under, alpha, carry, at, ml, mu)
    np.testing.assert_allclose(out, want, rtol=2e-7, atol=0)
    np.testing.assert_array_equal(picture[flat], out)
    assert not picture[np.setdiff1d(np.arange(2 * n), flat)].any()


def test_outline_layer_refuses_a_band_out_of_row_order():
    with pytest.raises(InputError, match="in row order"):
        C.OutlineLayer([3, 2], [0, 0], [0.5, 0.5], (0, 0), (5, 5), False)
    with pytest.raises(InputError, match=r"one value per band pixel \(2\)"):
        C.OutlineLayer([2, 3], [0, 0], [0.5], (0, 0), (5, 5), False)


@pytest.mark.parametrize("sx", [1.2, 0.8])
def test_a_new_light_relights_the_soft_band_beyond_l(sx):
    """Global mode: the band beyond L where the layer's buffers are known is relit under the
    new light (pipeline._relight_layers): closer than the old light's shading to the same warp
    of the scene rendered under the new light (0.018 against 0.019 at sx 1.2, 0.014 against
    0.015 at 0.8; without the layers relit 1.01x the old). The rest of the band's gap is its
    mixed reads: the reference carries their residue and interpolation defect under its own
    light, and a light this far keeps 0.0005 of the old ones (c_e). Against the edited scene
    rendered under the new light, the ±2.5 px band around the new silhouette (both sides of L)
    is within 2.5x the reference's error (0.017 against 0.009) and under a quarter of the old
    light's shading (0.105-0.110)."""
    import dataclasses

    from rgbnwarp import constraints as CV

    shape, centre, r = (120, 160), (80.0, 60.0), 30.0
    bg = OS.backdrop(shape)
    d2 = np.array([0.55, -0.2, 0.81]) / np.linalg.norm([0.55, -0.2, 0.81])
    light2 = dataclasses.replace(OS.LIGHT, direction=list(d2))
    src, _, sketch, _ = OS.edit(bg, centre, r, sx, 1.0)
    src2, _ = OS.render(bg, centre, (r, r, r), light=light2)
    truth2, _ = OS.render(bg, centre, (sx * r, r, r), light=light2)
    new = warp(src, sketch, lighting=OS.LIGHT, light=tuple(d2))
    old = warp(src, sketch, lighting=OS.LIGHT)
    ref = warp(src2, sketch, lighting=light2)
    lam = CV.build_constraints(sketch.steps[0], shape).target_region
    band = (new.coverage > 0) & ~lam & ~new.known
    # (the band's pixels the new light relit: the others keep the colour warp's values)
    moved = band & (np.abs(new.result - new.color_warp).max(axis=2) > 1e-6)
    assert moved.sum() > 0.15 * band.sum()
    near = {k: float(np.abs(v.result - ref.result)[band].mean()) for k, v in (("new", new), ("old", old))}
    assert near["new"] < (0.99 if sx > 1 else 0.95) * near["old"], near
    rim = OS.band(shape, centre, sx * r, r)
    err = {k: float(np.abs(v.result - truth2.shaded)[rim].mean()) for k, v in
           (("new", new), ("old", old), ("ref", ref))}
    assert err["new"] < 2.5 * err["ref"] and err["new"] < 0.25 * err["old"], err


def test_a_new_light_over_the_band_is_the_same_tiled_and_over_two_steps():
    """Global mode: each step's band relit under the new light gives the same bits tiled as
    untiled (the tiles' band_layer keeps the layer's buffers and split as Λ's pass does)."""
    from rgbnwarp.sketch import Sketch

    shape, centre, r = (80, 100), (50.0, 40.0), 20.0
    src, _, sk, _ = OS.edit(OS.backdrop(shape), centre, r, 1.2, 1.0, margin=-1.0)
    two = Sketch(steps=[sk.steps[0], sk.steps[0]])
    for sketch in (sk, two):
        want = warp(src, sketch, lighting=OS.LIGHT, light=(-40.0, 35.0))
        got = warp(src, sketch, lighting=OS.LIGHT, light=(-40.0, 35.0), tile=24)
        plain = warp(src, sketch, lighting=OS.LIGHT)
        for n in ("result", "color_warp", "coverage", "known", "uncovered"):
            assert getattr(got, n).tobytes() == getattr(want, n).tobytes(), n
        band = (want.coverage > 0) & (want.coverage < 1) & ~want.known
        assert not np.array_equal(want.result[band], plain.result[band])
