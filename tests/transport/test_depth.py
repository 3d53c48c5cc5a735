"""The depth model of the normal transport (rgbnwarp.transport.depth, issue 25): the field's
Hessian, the scale model's normals against finite differences of the warped height, the
relief and its base plane, every path of the pipeline, and each mode on its own 3-D truth."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import naive
from rgbnwarp._shared import parallel as _parallel
from rgbnwarp import transport as T
from rgbnwarp.errors import InputError
from rgbnwarp.field import HBRBFField, _kernels
from rgbnwarp.field.tiling import iter_tiles
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "field"))  # (a test module, not a package)
from test_field import sketch_samples  # noqa: E402

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


# -- the field's second derivatives --------------------------------------------------------


@pytest.fixture(scope="module")
def field():
    P, D, X = sketch_samples()
    return HBRBFField.fit(P, D, X)


def test_hessian_matches_finite_differences_of_the_analytic_jacobian(field, rng):
    q = rng.uniform([40, 20], [280, 220], (400, 2))
    H = field.hessian(q)
    h = 1e-3
    dJ = [(field.jacobian(q + e) - field.jacobian(q - e)) / (2 * h) for e in ([h, 0.0], [0.0, h])]
    # [n, k, i] d/dx_j: F_k,xx = dJ_x[k, 0], F_k,xy = dJ_x[k, 1] = dJ_y[k, 0], F_k,yy = dJ_y[k, 1]
    fd = np.stack([dJ[0][:, :, 0], dJ[0][:, :, 1], dJ[1][:, :, 1]], axis=-1)
    assert np.abs(H).max() > 1e-3  # the field really curves here
    assert np.abs(H - fd).max() < 1e-7
    assert np.abs(dJ[0][:, :, 1] - dJ[1][:, :, 0]).max() < 1e-7  # symmetric, as the layout assumes


@pytest.mark.parametrize("n_fixed", [0, 20])
def test_hessian_kernels_match_their_numpy_twin_and_each_other(rng, n_fixed):
    P, D, X = sketch_samples(n_fixed=n_fixed) if n_fixed else sketch_samples()[:2] + (None,)
    fld = HBRBFField.fit(P, D, X)
    extra = [P] if X is None else [P, X]  # on samples: the r = 0 terms
    q = np.concatenate([rng.uniform(-40, 340, (777, 2))] + extra)
    want = naive.field_hessian_from_kernel_tables(q, fld._norm, fld._vals, fld._herm)
    for kernel in (_kernels.field_hessian_points, _kernels.field_hessian_points_serial):
        out = np.empty((len(q), 2, 3))
        kernel(q, fld._norm, *fld._hessian_tables, out)
        assert np.isfinite(out).all()
        off = np.ones(len(q), bool)
        off[777:] = False  # on a sample the direction terms' limit is taken as 0 by both
        assert np.abs(out[off] - want[off]).max() <= 1e-9 * max(1.0, np.abs(want).max())
        assert np.abs(out[~off] - want[~off]).max() <= 1e-9 * max(1.0, np.abs(want).max())
    # a grid kernel evaluating the same pixels gives the same bits
    r, c = np.divmod(np.arange(63), 9)
    Hp = fld.hessian(np.stack([3.0 + 5.0 * c, -2.0 + 5.0 * r], axis=1))
    for grid_kernel in (_kernels.field_hessian_grid, _kernels.field_hessian_grid_serial):
        Hg = np.empty((63, 2, 3))
        grid_kernel(3.0, -2.0, 5.0, 9, fld._norm, *fld._hessian_tables, Hg)
        assert np.array_equal(Hg, Hp)


def test_on_grid_hessian_exact_coarse_and_tiled(field):
    shape, origin = (150, 210), (50, 40)
    exact = field.on_grid(shape, 1, origin=origin, hessian=True)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    q = np.stack([xx + origin[0], yy + origin[1]], -1).astype(np.float64)
    assert np.array_equal(exact.hessian, field.hessian(q))
    assert field.on_grid(shape, 1, origin=origin).hessian is None
    from rgbnwarp.field import GRID_TOL
    from rgbnwarp.field._grid import HESSIAN_TOL

    for step in (4, 8):
        coarse = field.on_grid(shape, step, origin=origin, hessian=True)
        plain = field.on_grid(shape, step, origin=origin, tol=None)
        loose = field.on_grid(shape, step, origin=origin, hessian=True, tol=None)
        # F and DF are the plain lattice's where no cell is refined, and as exact where they are
        assert np.array_equal(loose.displacement, plain.displacement)
        assert np.array_equal(loose.jacobian, plain.jacobian)
        assert np.abs(coarse.displacement - exact.displacement).max() <= GRID_TOL
        # the Hessian's own tolerance refines the cells near the samples where it misses
        err = np.abs(coarse.hessian - exact.hessian).max()
        err_loose = np.abs(loose.hessian - exact.hessian).max()
        assert 0 < coarse.max_hessian_error <= err <= 2 * HESSIAN_TOL * GRID_TOL < err_loose
        # tiles give the window's bits
        got = np.full(exact.hessian.shape, np.nan)
        for (r0, r1, c0, c1), grid in iter_tiles(field, shape, step, origin=origin, tile=48,
                                                 hessian=True):
            got[r0:r1, c0:c1] = grid.hessian
        assert np.array_equal(got, coarse.hessian)


# -- the scale model's normals --------------------------------------------------------------


def _synthetic(shape=(70, 80)):
    """A bump on a tilted plane (heights in px), its normals, a smooth non-affine inverse map
    with its analytic DW and second derivatives, and a base plane."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)

    def z_of(x, y):
        return 12.0 * np.exp(-((x - 40) ** 2 + (y - 34) ** 2) / (2 * 11.0 ** 2)) + 0.3 * x - 0.2 * y

    def map_of(x, y):
        u, v = x - 40.0, y - 34.0
        return (x + 0.12 * u + 2.0 * np.sin(y / 15.0) + 0.002 * u * v,
                y - 0.08 * v + 1.5 * np.cos(x / 13.0) + 0.0015 * u * u)

    e = 1e-5
    gx = (z_of(xx + e, yy) - z_of(xx - e, yy)) / (2 * e)
    gy = (z_of(xx, yy + e) - z_of(xx, yy - e)) / (2 * e)
    n = np.stack([-gx, gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    Wx, Wy = map_of(xx, yy)
    u, v = xx - 40.0, yy - 34.0
    dw = np.empty((h, w, 2, 2))
    dw[..., 0, 0] = 1.12 + 0.002 * v
    dw[..., 0, 1] = 2.0 / 15.0 * np.cos(yy / 15.0) + 0.002 * u
    dw[..., 1, 0] = -1.5 / 13.0 * np.sin(xx / 13.0) + 0.003 * u
    dw[..., 1, 1] = 0.92 + 0 * u
    hess = np.zeros((h, w, 2, 3))
    hess[..., 0, 1] = 0.002
    hess[..., 0, 2] = -2.0 / 225.0 * np.sin(yy / 15.0)
    hess[..., 1, 0] = -1.5 / 169.0 * np.cos(xx / 13.0) + 0.003
    base = np.array([1.5, 0.3, -0.2])
    return z_of, map_of, n.astype(np.float32), np.stack([Wx, Wy], -1), dw, hess, base


def test_scale_normals_are_those_of_the_warped_height_by_finite_differences():
    """z* = b + s (z - b) o W, s = det(DW)^-1/2, differentiated numerically, against the
    compiled transport reading the normals and the relief at W bilinearly."""
    z_of, map_of, n, m, dw, hess, base = _synthetic()
    h, w = n.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    relief = z_of(xx, yy) - (base[0] + base[1] * xx + base[2] * yy)
    bend = np.zeros((h, w, 2))
    height = T.SourceHeight(relief, bend, np.ones((h, w), np.uint8), (0, 0), base, 0)
    region = np.zeros((h, w), bool)
    region[12:-12, 12:-12] = True
    st = naive.exact_stretch(dw, hess)  # the exact s and grad s: the model's formula checked
    got = T.warp_normals(n, m, dw, region=region, stretch=st, height=height)

    def zstar(x, y):
        Wx, Wy = map_of(x, y)
        e = 1e-5
        jx = [(np.array(map_of(x + e, y)) - np.array(map_of(x - e, y))) / (2 * e)]
        jy = [(np.array(map_of(x, y + e)) - np.array(map_of(x, y - e))) / (2 * e)]
        det = jx[0][0] * jy[0][1] - jy[0][0] * jx[0][1]
        b = lambda X, Y: base[0] + base[1] * X + base[2] * Y  # noqa: E731
        return b(x, y) + det ** -0.5 * (z_of(Wx, Wy) - b(Wx, Wy))

    e = 1e-3
    Gx = (zstar(xx + e, yy) - zstar(xx - e, yy)) / (2 * e)
    Gy = (zstar(xx, yy + e) - zstar(xx, yy - e)) / (2 * e)
    want = np.stack([-Gx, Gy, np.ones_like(Gx)], -1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip((got * want).sum(-1), -1, 1)))[region]
    keep = T.warp_normals(n, m, dw, region=region)
    ang_keep = np.degrees(np.arccos(np.clip((keep * want).sum(-1), -1, 1)))[region]
    # what is left is the bilinear reading of normals and relief between pixel centres
    assert ang.max() < 0.25 and ang.mean() < 0.05
    assert ang_keep.mean() > 20 * ang.mean()  # and keep is another model
    # the compiled rule is the plain formula (naive twin) to float32 rounding
    rel = naive.relief_at(relief, np.ones((h, w)), (0, 0), m, (h, w))
    nw = naive.bilinear_deform(n, m)
    nw /= np.linalg.norm(nw, axis=-1, keepdims=True)
    twin = naive.scale_normals(nw, dw, st, rel, base)
    assert np.abs(got[region] - twin[region]).max() < 2e-6


def test_scale_keeps_the_normals_of_a_uniform_scale_and_of_the_identity():
    z_of, _, n, _, _, _, base = _synthetic()
    h, w = n.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    height = T.SourceHeight(z_of(xx, yy) - 7.0, np.zeros((h, w, 2)), np.ones((h, w), np.uint8), (0, 0),
                            np.array([7.0, 0, 0]), 0)
    flat = np.zeros((h, w, 3))
    flat[..., 0] = 1.0
    ident = T.identity_map((h, w))
    got = T.warp_normals(n, ident, np.broadcast_to(np.eye(2), (h, w, 2, 2)), stretch=flat, height=height)
    assert np.abs(got - n).max() < 1e-6
    # grown by k about a centre: W = c + (x - c) / k reads pixel centres where k divides the offsets
    k = 2.0
    c = np.array([40.0, 34.0])
    m = c + (np.stack([xx, yy], -1) - c) / k
    dw = np.broadcast_to(np.eye(2) / k, (h, w, 2, 2))
    region = (np.abs(xx - 40) % 2 == 0) & (np.abs(yy - 34) % 2 == 0)
    flat[..., 0] = 1.0 / k  # q = 1/s = sqrt(det(I / k)), no gradient
    got = T.warp_normals(n, m, dw, region=region, stretch=flat, height=height)
    src = n[m[..., 1][region].astype(int), m[..., 0][region].astype(int)]
    assert np.abs(got[region] - src).max() < 1e-6  # the same shape, k times bigger
    keep = T.warp_normals(n, m, dw, region=region)
    assert np.abs(keep[region] - src).max() > 0.05  # keep flattens it


def test_silhouettes_and_folds_give_finite_unit_normals():
    h, w = 6, 7
    n = np.zeros((h, w, 3), np.float32)
    n[..., 0] = 1.0  # a silhouette everywhere (n_z = 0)
    n[3:, :] = [0.0, 0.6, 0.8]
    m = T.identity_map((h, w))
    dw = np.broadcast_to(np.array([[0.5, 0.3], [-0.2, -0.4]]), (h, w, 2, 2))  # det < 0: folds
    st = naive.exact_stretch(dw, np.full((h, w, 2, 3), 0.7))  # det clamped at MIN_DET
    relief = np.full((h, w), 30.0)
    height = T.SourceHeight(relief, np.full((h, w, 2), 0.2), np.ones((h, w), np.uint8), (0, 0),
                            np.array([0.0, 0.4, -0.3]), 0)
    out = T.warp_normals(n, m, dw, stretch=st, height=height)
    assert np.isfinite(out).all()
    assert np.allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-6)
    assert np.all(out[:3, :, 2] == 0.0)  # a silhouette stays a silhouette, the relief term vanishes


def test_depth_arguments_are_checked():
    n = np.zeros((4, 4, 3), np.float32)
    n[..., 2] = 1
    m = T.identity_map((4, 4))
    height = T.SourceHeight(np.zeros((4, 4)), np.zeros((4, 4, 2)), np.ones((4, 4), np.uint8), (0, 0),
                            np.zeros(3), 0)
    with pytest.raises(InputError, match=r"height has no stretch: pass height.with_stretch"):
        T.warp_normals(n, m, height=height)
    with pytest.raises(InputError, match=r"stretch must have shape \(4, 4, 3\)"):
        T.warp_normals(n, m, stretch=np.zeros((4, 4, 2, 3)), height=height)
    with pytest.raises(InputError, match="height must be a rgbnwarp.transport.SourceHeight"):
        T.warp_normals(n, m, stretch=np.zeros((4, 4, 3)), height={"relief": 0})


# -- the relief and its base plane ----------------------------------------------------------


def test_the_base_plane_of_a_tilted_plane_is_the_plane_and_its_relief_zero():
    h, w = 60, 70
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    p = np.array([0.4, -0.25])  # dz/dx, dz/drow
    n = np.stack([-p[0] + 0 * xx, p[1] + 0 * xx, 1 + 0 * xx], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    roi = (xx - 35) ** 2 / 25 ** 2 + (yy - 30) ** 2 / 20 ** 2 < 1
    sh = T.source_height(n.astype(np.float32), np.ones((h, w), bool), roi, origin=(100, 50))
    # (the border is carried out as a rim with a vertical tangent would be, twice a plane's
    # half-pixel step: the fitted slope is a little steeper, by about 1 px / the ROI's radius)
    assert np.allclose(sh.base[1:], p, rtol=0.03)
    assert np.abs(sh.relief[roi]).max() < 0.3
    # a tilted plane warped by scale stays flat (its normals do not change)
    z_of, map_of, _, m, dw, hess, _ = _synthetic((h, w))
    region = np.zeros((h, w), bool)
    region[15:-15, 15:-15] = True
    sh0 = T.SourceHeight(sh.relief, sh.bend, sh.known, (0, 0), np.array([0.0, *sh.base[1:]]), 0)  # (b0 unread)
    out = T.warp_normals(n.astype(np.float32), m, dw, region=region, stretch=naive.exact_stretch(dw, hess),
                         height=sh0)
    assert np.abs(out[region] - n[region]).max() < 5e-3  # (the boundary's sub-pixel steps)
    keep = T.warp_normals(n.astype(np.float32), m, dw, region=region)
    assert np.abs(keep[region] - n[region]).max() > 0.02


def test_the_relief_of_a_dome_rises_from_its_outline():
    """A cap meeting the plane at 60 degrees: the relief is its height above the plane within
    a pixel, the base plane the plane (the border carried out to the outline)."""
    h, w, R = 90, 100, 30.0
    Rs = R / math.sin(math.radians(60))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    q2 = (xx - 50) ** 2 + (yy - 45) ** 2
    on = q2 < R * R
    z = np.where(on, np.sqrt(np.clip(Rs ** 2 - q2, 0, None)) - math.sqrt(Rs ** 2 - R * R), 0.0)
    n = np.where(on[..., None], np.stack([(xx - 50) / Rs, -(yy - 45) / Rs,
                                          np.sqrt(np.clip(1 - q2 / Rs ** 2, 0, None))], -1), [0, 0, 1])
    box = T.height_box(on, (h, w))
    x0, y0, x1, y1 = box
    sh = T.source_height(n[y0:y1, x0:x1].astype(np.float32), np.ones((y1 - y0, x1 - x0), bool),
                         on[y0:y1, x0:x1], origin=(x0, y0))
    assert sh.n_border > 100 and abs(sh.base[1]) < 1e-3 and abs(sh.base[2]) < 1e-3
    inner = on[y0:y1, x0:x1] & (z[y0:y1, x0:x1] > 3)
    err = sh.relief[inner] - z[y0:y1, x0:x1][inner]
    assert abs(err.mean()) < 1.0 and err.std() < 0.3
    assert T.height_box(np.zeros((5, 5), bool), (5, 5)) is None


# -- the pipeline: every path ---------------------------------------------------------------

OUTPUTS = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
           "uncovered", "known", "residue_split")


@pytest.fixture(scope="module")
def demo():
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    rgbn, lighting = render_scene((150, 200))
    return rgbn, lighting, demo_sketch((150, 200))


def _same(a, b):
    for name in OUTPUTS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.tobytes() == y.tobytes(), name


def test_scale_is_the_default_and_keep_the_paper_rule(demo):
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import warp

    rgbn, lighting, sketch = demo
    assert WarpOptions().depth == "scale"
    _same(warp(rgbn, sketch, lighting=lighting), warp(rgbn, sketch, lighting=lighting, depth="scale"))
    plain = warp(rgbn, sketch, lighting=lighting, depth="keep")
    assert plain.report["depth"] == "keep" and "depth" not in plain.report["steps"][0]
    scale = warp(rgbn, sketch, lighting=lighting)
    assert scale.report["depth"] == "scale"
    d = scale.report["steps"][0]["depth"]
    assert d["n_border"] > 0 and d["max_relief_px"] > 5 and len(d["base"]) == 3
    # only the normals (and what they relight) differ
    assert np.array_equal(scale.color_warp, plain.color_warp)
    assert np.array_equal(scale.warped_albedo, plain.warped_albedo)
    assert np.abs(scale.warped_normals - plain.warped_normals).max() > 0.05
    assert warp(rgbn.shaded, sketch, depth="scale").report["depth"] is None  # colour only


def test_depth_is_refused_naming_the_parameter():
    from rgbnwarp.warp.options import WarpOptions

    with pytest.raises(InputError, match=r"depth='deep': must be one of keep, scale"):
        WarpOptions(depth="deep")


@pytest.mark.parametrize("field_step", [1, 8])
def test_scale_tiled_and_multi_step_give_the_untiled_pictures_bit_for_bit(demo, field_step):
    from rgbnwarp.warp.run import warp
    from rgbnwarp.sketch import Sketch

    rgbn, lighting, sketch = demo
    two = Sketch(steps=[sketch.steps[0], sketch.steps[0]], light=sketch.light)  # state carried
    want = warp(rgbn, two, lighting=lighting, field_step=field_step, depth="scale")
    got = warp(rgbn, two, lighting=lighting, field_step=field_step, depth="scale", tile=24)
    _same(got, want)
    one = warp(rgbn, Sketch(steps=sketch.steps, light=sketch.light), lighting=lighting,
               field_step=field_step, depth="scale")
    _same(warp(rgbn, Sketch(steps=sketch.steps, light=sketch.light), lighting=lighting,
               field_step=field_step, depth="scale", tile=24), one)
    # the second step read the first one's normals: it differs from the first step alone
    assert np.abs(want.warped_normals - one.warped_normals).max() > 0.01
    for a, b in zip(got.report["steps"], want.report["steps"]):
        assert a["depth"]["base"] == b["depth"]["base"]


def test_scale_on_the_coarse_lattice_is_close_to_exact(demo):
    from rgbnwarp.warp.run import warp

    rgbn, lighting, sketch = demo
    exact = warp(rgbn, sketch, lighting=lighting, field_step=1, depth="scale")
    coarse = warp(rgbn, sketch, lighting=lighting, field_step=8, depth="scale")
    k = exact.known & coarse.known
    ang = np.degrees(np.arccos(np.clip((exact.warped_normals * coarse.warped_normals).sum(-1), -1, 1)))[k]
    assert ang.max() < 1.0 and ang.mean() < 0.05
    sigma = coarse.report["steps"][0]["depth"]["stretch_sigma_px"]
    assert sigma == exact.report["steps"][0]["depth"]["stretch_sigma_px"] > 1.0


def test_fused_scale_step_matches_the_separate_functions_and_the_twin(rng):
    from test_transport_step import relit_scene

    src, lighting = relit_scene(rng)
    h, w = src.known.shape
    shape = (22, 30)
    F = rng.normal(0.0, 1.0, size=shape + (2,))
    J = rng.normal(0.0, 0.1, size=shape + (2, 2))
    H = naive.exact_stretch(J + np.eye(2), rng.normal(0.0, 0.01, size=shape + (2, 3)))
    region = rng.random(shape) > 0.25
    origin = (12, 9)
    box = (5, 3, 45, 38)
    x0, y0, x1, y1 = box
    sh = T.source_height(src.normals[y0:y1, x0:x1], src.known[y0:y1, x0:x1],
                         src.known[y0:y1, x0:x1].copy(), origin=(x0, y0))
    dst = src.copy()
    T.warp_relit_step(src, dst, F, J, region, origin=origin, stretch=H, height=sh)
    m = T.identity_map(shape, origin=origin) + F
    normals_w = T.warp_normals(src.normals, m, J + np.eye(2), known=src.known, region=region,
                               stretch=H, height=sh)
    win = dst.normals[9:31, 12:42]
    assert win[region].tobytes() == normals_w[region].tobytes()
    twin = naive.warp_relit_step_deform({n: getattr(src, n) for n in T.step._BUFFER_NAMES}, F, J,
                                        region, origin, None, prev_is_color=False, stretch=H,
                                        height=sh)
    np.testing.assert_array_equal(dst.known, twin["known"])
    np.testing.assert_allclose(dst.normals, twin["normals"], atol=2e-6, rtol=0)
    keep = src.copy()
    T.warp_relit_step(src, keep, F, J, region, origin=origin)
    assert np.abs(keep.normals - dst.normals).max() > 0.01


# -- each mode on its own 3-D truth (benchmarks/depth_truth.py, small) ----------------------


@pytest.fixture(scope="module")
def truth():
    sys.path.insert(0, str(BENCH))
    import depth_truth

    return depth_truth


@pytest.mark.parametrize("name", ["stretch", "grow", "shrink", "push/keep", "push/cap60"])
def test_each_mode_is_exact_on_its_own_rendered_truth(truth, name):
    """Interior mean abs error <= 0.003 (linear) for the mode whose truth it is, and clearly
    better than the other mode and the colour-only warp where they differ."""
    (row,) = truth.run(radius=24.0, cases=[name])
    _, mode, keep, scale, colour = row[:5]
    own, other = (keep, scale) if mode == "keep" else (scale, keep)
    assert own <= 0.003, row
    assert other > 3 * own, row
    if name not in ("grow", "shrink"):  # (a uniform scale's colour warp is right too)
        assert colour > 3 * own, row


@pytest.mark.parametrize("name", ["grow", "shrink", "stretch", "push", "turn"])
def test_the_relit_band_around_the_new_outline_is_no_worse_than_the_colour_warps(truth, name):
    """Issue 25, item 2 on rendered truth: within 2.5 px of the new silhouette, the relit
    edit (its truth's own mode) is at most the colour-only warp's error. The rim pixels mix
    the part and what lies beyond it; the interpolation defect carried with the residue
    (transport.carry_defect) relights that mix instead of one interpolated normal -- without
    it, a grown ball's band was 1.15x the colour warp's and a shrunk one's 1.32x."""
    (row,) = truth.run(radius=24.0, cases=[name])
    mode, band_keep, band_scale, band_colour = row[1], row[5], row[6], row[7]
    own = band_keep if mode in ("keep", "both") else band_scale
    # (a uniform scale under the scale model is the colour warp itself, to rounding)
    assert own <= 1.002 * band_colour, row


def test_a_turned_object_is_exact_under_both_models_and_its_colour_warp_is_not(truth):
    """A turn in the picture plane (det DW = 1) carries the normals exactly under either model;
    the colour-only warp turns the shading with the object, as if the light had turned too."""
    (row,) = truth.run(radius=24.0, cases=["turn"])
    _, mode, keep, scale, colour = row[:5]
    assert mode == "both"
    assert keep <= 0.003 and scale <= 0.003, row
    assert colour > 30 * max(keep, scale), row


# -- every front end takes the option -------------------------------------------------------


def test_cli_warp_takes_depth_and_the_report_records_it(tmp_path, capsys):
    import json

    from rgbnwarp import io as B
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.cli import main
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    rgbn, lighting = render_scene((120, 160))
    files = B.save_rgbn(rgbn, tmp_path / "in")
    S.save(demo_sketch((120, 160)), tmp_path / "sketch.json")
    base = ["warp", "--albedo", str(files["albedo"]), "--normals", str(files["normals"]),
            "--shaded", str(files["shaded"]), "--mask", str(files["mask"]),
            "--sketch", str(tmp_path / "sketch.json")]
    for depth in ("keep", "scale"):
        assert main(base + ["--out", str(tmp_path / depth), "--depth", depth]) == 0
        report = json.loads((tmp_path / depth / "report.json").read_text())
        assert report["depth"] == depth
        assert ("depth" in report["steps"][0]) == (depth == "scale")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # argparse's usage error: one line, status 2
        main(base + ["--out", str(tmp_path / "bad"), "--depth", "deep"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--depth" in err and "invalid choice: 'deep'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("command", ["batch", "animate", "edit"])
def test_batch_animate_and_edit_parse_depth_into_their_warp_options(command, tmp_path):
    from rgbnwarp.apps import cli, cli_options

    parser = cli.build_parser()
    argv = {"batch": ["batch", "manifest.csv", "--out", str(tmp_path)],
            "animate": ["animate", "--shaded", "s.png", "--sketch", "k.json", "--out", "a.gif"],
            "edit": ["edit", "--no-browser"]}[command]
    args = parser.parse_args(argv + ["--depth", "keep"])
    options = cli_options._edit_options(args) if command == "edit" else cli_options._warp_options(args)
    assert options.depth == "keep"
    args = parser.parse_args(argv)
    options = cli_options._edit_options(args) if command == "edit" else cli_options._warp_options(args)
    assert options.depth == "scale"  # the default


def test_animate_frames_use_the_depth_model():
    from rgbnwarp.apps import animate as A
    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.warp.run import warp

    rgbn, lighting = render_scene((64, 64))
    sketch = demo_sketch((64, 64))
    for depth in ("keep", "scale"):
        anim = A.animate(rgbn, sketch, 3, depth=depth)
        assert np.array_equal(anim.frames[-1], warp(rgbn, sketch, depth=depth).result)
        assert all(r["depth"] == depth for r in anim.reports[1:])


def test_the_editor_server_passes_depth_into_the_warp(tmp_path):
    import warnings

    with warnings.catch_warnings():  # (Starlette prefers httpx2; the client works with httpx)
        warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
        from fastapi.testclient import TestClient

    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import warp
    from rgbnwarp.apps.server import create_app
    from rgbnwarp.apps.server.session import EditorSession

    session = EditorSession(options=WarpOptions(depth="keep"))
    session.open_demo()
    H = {"X-RGBNWarp-Token": "t"}
    body = {"sketch": json.loads(S.dumps(demo_sketch()))}
    with TestClient(create_app(session, "t"), base_url="http://127.0.0.1") as c:
        assert c.get("/api/session", headers=H).json()["depth"] == "keep"
        for depth in (None, "keep", "scale"):
            r = c.post("/api/apply", json=dict(body, **({} if depth is None else {"depth": depth})),
                       headers=H)
            assert r.status_code == 200, r.text
            assert r.json()["report"]["depth"] == (depth or "keep")  # the session's default
            res = session._results[r.json()["result_id"]].warp
            want = warp(session.rgbn, demo_sketch(), lighting=res.lighting, depth=depth or "keep")
            assert np.array_equal(res.result, want.result)
        r = c.post("/api/preview", json=dict(body, depth="deep"), headers=H)
        assert r.status_code == 422 and "depth: 'keep' or 'scale'" in r.json()["error"]
    session.close()


def test_the_notebook_editor_starts_with_the_depth_model():
    from rgbnwarp.apps.demo import render_scene
    from rgbnwarp.apps.notebook import Editor
    from rgbnwarp.warp.options import WarpOptions

    rgbn = render_scene((48, 64))[0]
    with Editor(rgbn) as ed:
        assert ed.session.options.depth == "scale"
    with Editor(rgbn, depth="keep") as ed:
        assert ed.session.options.depth == "keep"
    with Editor(rgbn, options=WarpOptions(depth="keep", fill="ns")) as ed:
        assert ed.session.options.depth == "keep" and ed.session.options.fill == "ns"
    with pytest.raises(InputError, match="depth='up'"):
        Editor(rgbn, depth="up")


def test_the_memory_estimate_bounds_a_scale_warp():
    import tracemalloc

    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.warp.run import _guard_memory, warp

    rgbn, lighting = render_scene((600, 800))
    sketch = demo_sketch((600, 800))
    keep = _guard_memory(rgbn, sketch, True, None, "off", depth="keep")
    est = _guard_memory(rgbn, sketch, True, None, "off")  # (the default: scale)
    assert est["total"] > keep["total"]
    from rgbnwarp.light import shadows
    from rgbnwarp.transport import depth as DD

    warp(rgbn, sketch, lighting=lighting, depth="scale")  # (compiled before measuring)
    for tile in (None, 64):
        est = _guard_memory(rgbn, sketch, True, tile, "off", depth="scale")
        DD._RECENT._items.clear()  # the relief made again, not remembered
        shadows._HEIGHTS._items.clear()
        tracemalloc.start()
        try:
            warp(rgbn, sketch, lighting=lighting, memory_limit="off", depth="scale", tile=tile)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert peak <= est["total"] - (64 << 20), tile  # (the fixed base left out)
        if tile is None:  # (the tiled estimate is the guard's own, looser, bound)
            assert peak >= 0.5 * (est["total"] - (64 << 20))


def test_scale_joins_the_fixed_arc_with_c1_continuity():
    """Across the fixed arc (F = 0, DF = 0 there) the relief is 0 (the base's membrane), so the
    scaled height meets the original one: the warped normals leave the original ones from
    zero, as keep's do, and beyond the arc nothing changes."""
    from rgbnwarp import constraints as CV
    from rgbnwarp.apps.demo import demo_sketch, render_scene
    from rgbnwarp.warp.run import warp

    rgbn, lighting = render_scene()
    sketch = demo_sketch()
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    arc = cons.curves.fixed_arc
    tangent = np.gradient(arc, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    probe = np.rint(arc + 3 * normal).astype(int)
    normal[~cons.target_region[probe[:, 1], probe[:, 0]]] *= -1  # into Λ
    on_ball = rgbn.mask[np.rint(arc[:, 1]).astype(int), np.rint(arc[:, 0]).astype(int)]
    keep = on_ball & (np.arange(len(arc)) > 20) & (np.arange(len(arc)) < len(arc) - 20)
    arc, normal = arc[keep], normal[keep]
    dev = {}
    for depth in ("keep", "scale"):
        run = warp(rgbn, sketch, lighting=lighting, fill="none", depth=depth)
        dev[depth] = []
        for d in (-2.0, 0.5, 1.0, 3.0):  # (2 px out: no bilinear corner inside Λ)
            q = arc + d * normal
            a = T.warp_colors(run.warped_normals, q.reshape(-1, 1, 2))[0][:, 0]
            b = T.warp_colors(rgbn.normals, q.reshape(-1, 1, 2))[0][:, 0]
            cos = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
            dev[depth].append(float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean()))
    assert dev["scale"][0] == 0.0  # outside Λ
    assert dev["scale"][1] <= dev["keep"][1] + 0.02 and dev["scale"][1] < 0.2  # no kink at the arc
    # and it does bend inside: 0.05 degrees half a pixel in, 0.52 three pixels in on the demo
    assert dev["scale"][3] > max(dev["scale"][1] + 0.3, 5 * dev["scale"][1])


@pytest.mark.parametrize("side", [60, 240])
def test_the_membrane_is_harmonic_and_keeps_its_boundary_values(side):
    from rgbnwarp.transport.depth import MEMBRANE_PIXELS, _membrane

    yy, xx = np.mgrid[0:side, 0:side].astype(np.float64)
    dom = (xx - side / 2) ** 2 + (yy - side / 2) ** 2 < (0.45 * side) ** 2
    core = np.pad(dom, 1)
    inner = dom & core[:-2, 1:-1] & core[2:, 1:-1] & core[1:-1, :-2] & core[1:-1, 2:]
    border = dom & ~inner
    f = 0.1 * xx - 0.05 * yy + 0.002 * (xx * xx - yy * yy)  # harmonic
    m = _membrane(np.where(border, f, 0.0), border, dom)
    assert np.array_equal(m[border], f[border]) and np.all(m[~dom] == 0)
    tol = 1e-9 if inner.sum() <= MEMBRANE_PIXELS else 0.01 * np.ptp(f[dom])  # coarse beyond
    assert np.abs(m - f)[dom].max() <= tol


def test_the_distance_to_the_fixed_arc_is_to_its_segments():
    from rgbnwarp.transport.depth import _distance_to_arc

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.2, 9)
    arc = np.stack([40 + 30 * np.cos(t), 50 + 30 * np.sin(t)], 1)  # sparse: 4 px apart
    p = np.stack([rng.uniform(30, 75, 400), rng.uniform(45, 85, 400)], 1)
    s = np.linspace(0, 1, 4001)[:, None, None]
    dense = (arc[:-1] + s * (arc[1:] - arc[:-1])).reshape(-1, 2)  # every segment, 1 ms of a px
    brute = np.hypot(*(p[:, None, :] - dense[None]).transpose(2, 0, 1)).min(1)
    got = _distance_to_arc(p, arc)
    near = brute < 3.0  # where the fixed border is decided (k nearest samples suffice there)
    assert near.sum() > 20
    assert np.abs(got - brute)[near].max() < 2e-3
    assert np.all(got >= brute - 2e-3)


def test_the_demo_relief_has_no_spike_along_the_fixed_arc():
    """The demo's fixed arc crosses pixel rows on a staircase: a border pixel whose missing
    neighbour lies across the arc can sit just over 1 px from the arc's samples (1.004 px on
    the demo). Left out of the fixed border it kept the plane's relief, 18 px beside 0-6 px
    around it: a bright dot in the relit demo. The relief now varies by at most about the
    surface's own slope between neighbours there."""
    from rgbnwarp.apps import demo
    from rgbnwarp.constraints import build_constraints
    from rgbnwarp.transport.depth import _distance_to_arc, height_box, source_height

    scene, _ = demo.render_scene()
    cons = build_constraints(demo.demo_sketch().steps[0], demo.SHAPE)
    x0, y0, x1, y1 = height_box(cons.source_region, demo.SHAPE)
    n = np.ascontiguousarray(scene.normals[y0:y1, x0:x1], np.float64)
    kn = np.ascontiguousarray(scene.mask[y0:y1, x0:x1])
    ht = source_height(n, kn, np.ascontiguousarray(cons.source_region[y0:y1, x0:x1]),
                       origin=(x0, y0), fixed=cons.curves.fixed_arc)
    dom = ht.known.astype(bool)
    rr, cc = np.nonzero(dom)
    d = _distance_to_arc(np.stack([cc + x0, rr + y0], 1).astype(np.float64), cons.curves.fixed_arc)
    near = np.zeros_like(dom)
    near[rr[d <= 3.0], cc[d <= 3.0]] = True
    near &= n[..., 2] > 0.5  # away from the ball's silhouette (its rim is steep by nature)
    rel = ht.relief
    jumps = np.r_[np.abs(np.diff(rel, axis=1))[near[:, 1:] & near[:, :-1]],
                  np.abs(np.diff(rel, axis=0))[near[1:] & near[:-1]]]
    assert jumps.size > 300
    # the surface's own slope there is below 1.8 (nz > 0.5), plus the membrane's step
    assert jumps.max() < 3.0, jumps.max()


# -- the low-passed stretch (transport.Stretch) ----------------------------------------------


class _UniformScale:
    """A field that grows everything by k (DF = (1/k - 1) I): det(DW) = 1/k², s = k."""

    def __init__(self, k):
        self.k = k

    def evaluate(self, q):
        q = np.asarray(q, np.float64)
        J = np.zeros(q.shape[:-1] + (2, 2))
        J[..., 0, 0] = J[..., 1, 1] = 1.0 / self.k - 1.0
        return np.zeros_like(q), J


def test_the_stretch_of_a_uniform_scale_is_its_factor_and_flat():
    st = T.Stretch(_UniformScale(2.0), (3, 5, 40, 30), 900)
    got = st.sample((3, 5), (25, 37))
    assert np.allclose(got[..., 0], 0.5, rtol=0, atol=1e-12)
    assert np.abs(got[..., 1:]).max() < 1e-12
    assert st.sigma == pytest.approx(T.depth.STRETCH_SIGMA * 30.0)


def test_the_stretch_is_the_gaussian_low_pass_of_log_s_and_its_gradient(field):
    """Against the plain Gaussian mean of log s over a fine lattice (naive.smoothed_log_s),
    value and gradient (central differences of the plain mean), at pixels of the window."""
    window = (-20, -25, 30, 20)
    area = 40 * 40  # σ = 1.6 px
    st = T.Stretch(field, window, area)
    got = st.sample(window[:2], (window[3] - window[1], window[2] - window[0]))
    rng = np.random.default_rng(3)
    rr = rng.integers(0, got.shape[0], 12)
    cc = rng.integers(0, got.shape[1], 12)
    pts = np.stack([cc + window[0], rr + window[1]], 1).astype(np.float64)
    want = naive.smoothed_log_s(field, pts, st.sigma)
    e = 0.25
    gx = (naive.smoothed_log_s(field, pts + [e, 0], st.sigma) - naive.smoothed_log_s(field, pts - [e, 0], st.sigma)) / (2 * e)
    gy = (naive.smoothed_log_s(field, pts + [0, e], st.sigma) - naive.smoothed_log_s(field, pts - [0, e], st.sigma)) / (2 * e)
    val = -np.log(got[rr, cc, 0])
    scale = np.abs(want).max()
    assert scale > 0.01  # the field stretches there
    # the lattice (σ/2) and its Catmull-Rom reading against the plain mean
    assert np.abs(val - want).max() < 0.01 * scale, np.abs(val - want).max()
    gscale = np.abs(np.r_[gx, gy]).max()
    assert np.abs(got[rr, cc, 1] - gx).max() < 0.05 * gscale
    assert np.abs(got[rr, cc, 2] - gy).max() < 0.05 * gscale


def test_the_stretch_kernel_matches_its_numpy_twin(field):
    from rgbnwarp.transport import _kernels as K
    from rgbnwarp.transport.depth import _catmull_rom

    st = T.Stretch(field, (-20, -25, 30, 20), 1600)
    lat = st._lattice
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0, (lat.shape[1] - 3) * st.spacing, 13))
    y = np.sort(rng.uniform(0, (lat.shape[0] - 3) * st.spacing, 11))
    ix, wx, dx = _catmull_rom(x / st.spacing)
    iy, wy, dy = _catmull_rom(y / st.spacing)
    args = (lat, ix, np.stack(wx, 1), np.stack(dx, 1), iy, np.stack(wy, 1), np.stack(dy, 1), st.spacing)
    want = naive.stretch_sample(*args)
    for kernel in (K.stretch_sample_kernel, _parallel.serial(K.stretch_sample_kernel)):
        got = np.empty((11, 13, 3))
        kernel(*args, got)
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)


def test_the_stretch_gives_a_tile_the_bits_of_the_window_and_of_a_wider_window(field):
    window = (-20, -25, 30, 20)
    st = T.Stretch(field, window, 1600)
    whole = st.sample(window[:2], (45, 50))
    for (x0, y0, h, w) in [(-20, -25, 7, 9), (0, 3, 17, 30), (29, 19, 1, 1)]:
        part = st.sample((x0, y0), (h, w))
        r0, c0 = y0 - window[1], x0 - window[0]
        assert part.tobytes() == whole[r0:r0 + h, c0:c0 + w].tobytes()
    # the lattice is anchored at picture pixel (0, 0): a window that holds this one reads the
    # same values at the same pixels (a band's wider window, a tile's)
    wider = T.Stretch(field, (-31, -40, 44, 26), 1600).sample((-20, -25), (45, 50))
    assert wider.tobytes() == whole.tobytes()
    with pytest.raises(InputError, match=r"outside the stretch's window"):
        st.sample((25, 0), (5, 10))


def _largest_neighbour_angle(n):
    n = np.asarray(n, np.float64)
    ok = np.linalg.norm(n, axis=-1) > 0.5
    out = np.zeros(n.shape[:2])
    for a, b, oa, ob, sl in [(n[:, :-1], n[:, 1:], ok[:, :-1], ok[:, 1:], (slice(None), slice(0, -1))),
                             (n[:-1], n[1:], ok[:-1], ok[1:], (slice(0, -1), slice(None)))]:
        ang = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))
        out[sl] = np.maximum(out[sl], np.where(oa & ob, ang, 0.0))
    return out


def test_scale_has_no_cone_at_the_skeleton_ends_of_the_demo():
    """det(DW) has a sharp minimum at the demo skeleton's start (between two samples 3.7 px
    apart): with the exact ∇s, ρ ∇s drew a cone there (9.3° between neighbouring normals;
    keep 0.9°). With the low-passed stretch (σ = STRETCH_SIGMA √area(Ω)) it is 3.4°: within a
    small factor of keep's."""
    from rgbnwarp.apps import demo
    from rgbnwarp.warp.run import warp

    scene, _ = demo.render_scene()
    sk = demo.demo_sketch()
    start = (slice(110, 135), slice(160, 181))  # around the skeleton's first sample (168, 122)
    keep = _largest_neighbour_angle(warp(scene, sk, depth="keep").warped_normals)[start].max()
    scale = _largest_neighbour_angle(warp(scene, sk, depth="scale").warped_normals)[start].max()
    assert 0.3 < keep < 2.0
    assert scale < 4.0 * keep, (scale, keep)  # (exact ∇s: 10x)


# -- a moving arc drawn across the surface (issue 25: the cat's belly pushed over a crease) --


def _hill_across_the_roi():
    """A hill on a tilted plane and a ROI (a disc) whose lower half, the moving arc, runs over
    the hill (a cut through the surface, as the cat's ROI crosses its belly) and along the
    mask's edge on the right (a silhouette): normals, known, Ω, the fixed arc (the disc's upper
    half) and the height."""
    h, w = 80, 90
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    z = 20.0 * np.exp(-((xx - 35) ** 2 + (yy - 60) ** 2) / (2 * 8.0 ** 2)) + 0.2 * xx  # on the arc
    gy, gx = np.gradient(z)
    n = np.stack([-gx, gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    known = xx < 60  # the object's outline, a silhouette through the ROI's right side
    n[~known] = 0.0
    roi = (xx - 45) ** 2 + (yy - 42) ** 2 < 24.0 ** 2
    t = np.linspace(math.pi, 2 * math.pi, 90)  # the upper half: rows above the centre
    arc = np.stack([45 + 24 * np.cos(t), 42 + 24 * np.sin(t)], 1)
    return n.astype(np.float32), known, roi, arc, z


def test_the_relief_is_zero_where_a_moving_arc_cuts_through_the_surface():
    """With a fixed arc, the border pixels of Ω whose missing neighbours are known (the moving
    arc across the surface) take the membrane: no relief there, which s would scale into a
    cliff at L. Silhouette border pixels keep the plane's relief (a grown part rises from its
    outline), and a closed L (no fixed arc) keeps the base plane alone."""
    n, known, roi, arc, _ = _hill_across_the_roi()
    open_ = T.source_height(n, known, roi, fixed=arc)
    closed = T.source_height(n, known, roi)
    inner, seen = np.pad(roi & known, 1), np.pad(known, 1)
    border = np.zeros_like(roi)
    edge = np.zeros_like(roi)  # a missing 4-neighbour is not known: a silhouette
    for dy, dx in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        sl = np.s_[1 + dy:inner.shape[0] - 1 + dy, 1 + dx:inner.shape[1] - 1 + dx]
        missing = roi & known & ~inner[sl]
        border |= missing
        edge |= missing & ~seen[sl]
    cut = border & ~edge
    lower = np.zeros_like(roi)
    lower[46:] = True  # the moving arc (rows below the fixed half and its feet)
    on_cut = cut & lower
    silhouette = border & ~cut & lower
    assert on_cut.sum() > 25 and silhouette.sum() > 10
    # the plane misses the cut by several px; the membrane takes it (smoothed along the cut)
    assert np.abs(closed.relief[on_cut]).mean() > 3.0
    assert np.abs(open_.relief[on_cut]).mean() < 0.15 * np.abs(closed.relief[on_cut]).mean()
    assert np.abs(open_.relief[on_cut]).max() < 2.0
    # a silhouette's relief is the plane's (the membrane is 0 there)
    np.testing.assert_allclose(open_.relief[silhouette], closed.relief[silhouette], atol=1e-9)
    assert not closed.bend.any()  # closed: no membrane


def test_beyond_an_open_ls_cut_the_normals_are_carried_as_read():
    """Where W reads the surface beyond an open L's cut (known pixels outside Ω: the band
    beyond L), that surface is not the part and the edit does not deform it: s = 1, no
    relief and DW = I, its normals as read at W (as the colour warp shows it; until
    2026-12-25 G = p + (g - p) DW, through the extrapolated field's stretch). A closed L has no
    cut (its band keeps the part's scaled slopes, continuous across its edge)."""
    n, known, roi, arc, _ = _hill_across_the_roi()
    open_ = T.source_height(n, known, roi, fixed=arc)
    closed = T.source_height(n, known, roi)
    assert set(np.unique(open_.known)) == {0, 1, 2} and set(np.unique(closed.known)) == {0, 1}
    np.testing.assert_array_equal(open_.known == 1, roi & known)
    np.testing.assert_array_equal(open_.known == 2, known & ~roi)
    z_of, _, n2, m, dw, hess, base = _synthetic()
    h, w = n2.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    relief = z_of(xx, yy) - (base[0] + base[1] * xx + base[2] * yy)
    part = np.where(xx < 36, 1, 2).astype(np.uint8)  # the part on the left, the surface beyond
    height = T.SourceHeight(relief * (part == 1), np.zeros((h, w, 2)), part, (0, 0), base, 0)
    region = np.zeros((h, w), bool)
    region[12:-12, 12:-12] = True
    st = naive.exact_stretch(dw, hess)
    st[..., 0] = 1.0 / 1.6  # s = 1.6: a part grown as next to a pushed L
    got = T.warp_normals(n2, m, dw, region=region, stretch=st, height=height)
    nw = naive.bilinear_deform(n2.astype(np.float64), m)
    nw /= np.linalg.norm(nw, axis=-1, keepdims=True)
    outside = region & (m[..., 0] > 37)  # every corner of the read beyond the part
    assert outside.sum() > 200
    want = nw
    assert np.abs(got[outside] - want[outside]).max() < 2e-6
    # (the extrapolated DW is no identity here: carrying the slopes through it would differ)
    g = np.stack([-nw[..., 0] / nw[..., 2], nw[..., 1] / nw[..., 2]], -1)
    G = base[1:3] + np.einsum("...i,...ij->...j", g - base[1:3], dw)
    carried = np.stack([-G[..., 0], G[..., 1], np.ones((h, w))], -1)
    carried /= np.linalg.norm(carried, axis=-1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((carried[outside] * want[outside]).sum(-1), -1, 1))).mean() > 1.0
    rel = naive.relief_at(height.relief, height.known, (0, 0), m, (h, w))
    far = naive.relief_at(None, height.known, (0, 0), m, (h, w), beyond=True)
    assert far[outside].all() and not far[region & (m[..., 0] < 34)].any()
    share = naive.relief_at(None, height.known, (0, 0), m, (h, w), share=True)
    assert (share[outside] == 0).all() and (share[region & (m[..., 0] < 34)] == 1).all()
    twin = naive.scale_normals(nw, dw, st, rel, base, share=share)
    assert np.abs(got[region] - twin[region]).max() < 2e-6
    # without the cut (a closed L's box: 0 beyond) the slopes there are scaled, as before
    closed_h = T.SourceHeight(height.relief, height.bend, (part == 1).astype(np.uint8), (0, 0), base, 0)
    scaled = T.warp_normals(n2, m, dw, region=region, stretch=st, height=closed_h)
    assert np.degrees(np.arccos(np.clip((scaled[outside] * want[outside]).sum(-1), -1, 1))).mean() > 3.0


def _sweep_across_a_cut(dw):
    """Reads that cross an open L's cut slowly (W's x from 36 to 42 in steps of 1/60 px along
    each row, the cut between source columns 39 and 40), a crease's dip (relief −2 px) left on
    the part's side of the cut, s = 2.7 there: the situation beside the cat's leg
    (benchmarks/README.md, 2026-12-25). Returns the scale model's normals (rows, 360, 3), the
    paper's rule's (keep) and the part's share of each read."""
    h, w = 24, 80
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    gx = 0.8 * np.cos(xx / 5.0)  # a smooth surface, steep enough for the rules to differ
    gy = -0.9 + 0.1 * np.sin(yy / 4.0)
    n = np.stack([-gx, gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    part = np.where(xx < 40, 1, 2).astype(np.uint8)
    relief = np.where(part == 1, -2.0, 0.0)
    height = T.SourceHeight(relief, np.zeros((h, w, 2)), part, (0, 0), np.zeros(3), 0)
    rows, cols = 8, 360
    m = np.empty((rows, cols, 2))
    m[..., 0] = 36.0 + np.arange(cols)[None, :] / 60.0
    m[..., 1] = 6.0 + 1.37 * np.arange(rows)[:, None]
    jac = np.broadcast_to(np.asarray(dw, np.float64), (rows, cols, 2, 2)).copy()
    st = np.empty((rows, cols, 3))
    st[..., 0] = 1.0 / 2.7
    st[..., 1], st[..., 2] = 0.04, 0.02
    region = np.ones((rows, cols), bool)
    got = T.warp_normals(n, m, jac, region=region, stretch=st, height=height)
    keep = T.warp_normals(n, m, jac, region=region)
    share = naive.relief_at(None, part, (0, 0), m, (h, w), share=True)
    return got, keep, share, (n, m, jac, st, height)


def test_the_scale_rule_goes_continuously_to_the_carried_one_across_an_open_ls_cut():
    """A read that straddles an open L's cut (part of its bilinear weight on Ω, part on the
    surface beyond, whose normals are taken as read: s = 1, no relief, DW = I) takes
    s = 1 + a (s − 1), DW = I + a (DW − I) and the relief 0 at the corners beyond, a the
    part's share of the read: the normal moves continuously from the scale rule to the read
    one as W crosses the cut. Before
    (2026-12-25) the read switched rule where the share passed 1/2, and along L, where the
    share flips around 1/2 from pixel to pixel, the cat's belly drew one-pixel bright and dark
    streaks (a 25° jump here)."""
    dw = [[0.62, -0.39], [-0.19, 0.32]]  # DW at the cat's worst pixel (det 0.12, a shear)
    got, keep, share, (n, m, jac, st, height) = _sweep_across_a_cut(dw)
    h, w = n.shape[:2]
    # the twin: the same rule, plainly
    nw = naive.bilinear_deform(n, m)
    nw /= np.linalg.norm(nw, axis=-1, keepdims=True)
    rel = naive.relief_at(height.relief, height.known, (0, 0), m, (h, w))
    twin = naive.scale_normals(nw, jac, st, rel, np.zeros(3), share=share)
    assert np.abs(got - twin).max() < 2e-6
    # each end is its own rule: all on the part the scale rule, all beyond the cut the
    # normals as read
    x = m[0, :, 0]
    assert (share[:, x <= 39.0] == 1).all() and (share[:, x >= 40.0] == 0).all()
    np.testing.assert_allclose(got[:, x >= 40.0], nw[:, x >= 40.0], atol=2e-6)
    ends = np.degrees(np.arccos(np.clip((got[:, x <= 39.0] * nw[:, x <= 39.0]).sum(-1), -1, 1)))
    assert ends.mean() > 10.0  # (the two rules differ a lot here: the crossing matters)
    # keep's rule, which carried the slopes beyond the cut until 2026-12-25, differs too
    assert np.degrees(np.arccos(np.clip((keep[:, x >= 40.0] * nw[:, x >= 40.0]).sum(-1), -1, 1))).mean() > 10.0
    # continuity: W moves 1/60 px between neighbours; the source normals turn < 0.2° per
    # step, the crossing (s from 2.7 to 1 over one px) a few tenths more
    step = np.degrees(np.arccos(np.clip((got[:, 1:] * got[:, :-1]).sum(-1), -1, 1)))
    src = np.degrees(np.arccos(np.clip((nw[:, 1:] * nw[:, :-1]).sum(-1), -1, 1)))
    assert src.max() < 0.2
    assert step.max() < 1.5, step.max()


@pytest.mark.data
def test_a_belly_pushed_over_a_crease_is_not_shaded_dark_along_l(data_dir):
    """DiLiGenT's cat, the montage's belly pushed down over a crease (benchmarks/montage.py):
    in Λ within 2.5 px of L the relit edit stays within 2x keep's (the paper's rule) distance
    to the colour-only warp and is not darker on the whole. Before the fix the plane's miss at
    the moving arc (−15..+7 px of relief) was scaled by s (up to 3.3 next to L): mean
    |relit − colour-only| there 0.061 of white (keep 0.011), 0.060 darker; over the whole band
    0.041 darker."""
    sys.path.insert(0, str(BENCH))
    import warnings

    import montage as M
    from rgbnwarp.constraints import build_constraints
    from rgbnwarp.warp.run import warp

    rgbn, sketch = M.load_case(data_dir, "cat_belly_down")
    white = float(np.percentile(rgbn.shaded[rgbn.mask].max(-1), 99.9))
    cons = build_constraints(sketch.steps[0], rgbn.shape)
    band = M._band(cons.curves.target, rgbn.shape, M.BAND_PX)
    inside = band & cons.target_region
    diff = {}
    for depth in ("keep", "scale"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = warp(rgbn, sketch, depth=depth)
        diff[depth] = (np.asarray(res.result, np.float64) - res.color_warp) / white
    scale_abs, keep_abs = (np.abs(diff[d][inside]).mean() for d in ("scale", "keep"))
    assert scale_abs <= 2.0 * keep_abs, (scale_abs, keep_abs)
    assert diff["scale"][inside].mean() > -0.005, diff["scale"][inside].mean()
    assert diff["scale"][band].mean() > -0.015, diff["scale"][band].mean()


@pytest.mark.data
def test_where_ls_bottom_crosses_the_cats_crease_no_pixel_is_lit_far_above_the_colour_warp(data_dir):
    """DiLiGenT's cat, the montage's belly pushed down over a crease: where L's bottom crosses
    the crease beside the leg (x 156..169, y 252..261) every read straddles the moving arc's cut
    or lies beyond it, through DW ≈ [[0.62, −0.39], [−0.19, 0.32]] (a 6.7× stretch across the
    crease). Before 2026-12-25 the reads switched between the scale rule and the slopes carried
    through that DW from pixel to pixel: x 163, y 257 was relit 0.12 of white above the
    colour-only warp (0.82 against 0.70), one-pixel streaks; now at most 0.078."""
    sys.path.insert(0, str(BENCH))
    import warnings

    import montage as M
    from rgbnwarp.warp.run import warp

    rgbn, sketch = M.load_case(data_dir, "cat_belly_down")
    white = float(np.percentile(rgbn.shaded[rgbn.mask].max(-1), 99.9))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = warp(rgbn, sketch)  # (scale, the default)
    box = (slice(252, 262), slice(156, 170))
    relit = np.asarray(res.result, np.float64)[box].max(-1) / white
    colour = np.asarray(res.color_warp, np.float64)[box].max(-1) / white
    assert (relit - colour).max() <= 0.09, (relit - colour).max()
    assert relit[257 - 252, 163 - 156] <= colour[257 - 252, 163 - 156] + 0.03
