"""The Hermite–Birkhoff RBF field: maths, kernels and the grid evaluation (paper section 5.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.interpolate import RBFInterpolator

import naive
from rgbnwarp.field import _kernels
from rgbnwarp.field import COARSE_STEP, GridField, HBRBFField, catmull_rom_weights


def sketch_samples(n_values=40, n_fixed=20, centre=(160.0, 120.0), radii=(90.0, 60.0), bulge=25.0):
    """Samples laid out like a sketch: a bulging target curve L over the moving arc of an
    elliptical ROI (value samples, displacement = source - target), and fixed samples on the
    other arc (Hermite). Returns points, displacements, fixed."""
    cx, cy = centre
    rx, ry = radii
    s = np.linspace(0.0, 1.0, n_values + 2)[1:-1]
    th = np.pi * (1.0 + s)  # upper arc, y down: angles pi..2pi
    src = np.stack([cx + rx * np.cos(th), cy + ry * np.sin(th)], axis=1)
    grow = 1.0 + (bulge / ry) * np.sin(np.pi * s)
    tgt = np.stack([cx + rx * grow * np.cos(th), cy + ry * grow * np.sin(th)], axis=1)
    th_f = np.pi * np.linspace(0.0, 1.0, n_fixed)
    fixed = np.stack([cx + rx * np.cos(th_f), cy + ry * np.sin(th_f)], axis=1)
    return tgt, src - tgt, fixed


def spread_points(rng, n, lo=0.0, hi=300.0, min_sep=8.0):
    """n random points in a square, at least min_sep apart (rejection sampling)."""
    pts = []
    while len(pts) < n:
        p = rng.uniform(lo, hi, 2)
        if all(np.hypot(*(p - q)) >= min_sep for q in pts):
            pts.append(p)
    return np.array(pts)


def query_points(rng, n=400, lo=-40.0, hi=340.0):
    return rng.uniform(lo, hi, (n, 2))


# -- maths -------------------------------------------------------------------


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 60))
def test_no_fixed_points_equals_scipy_rbfinterpolator(seed, n):
    rng = np.random.default_rng(seed)
    P = spread_points(rng, n)
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    assume(sv[-1] > 0.05 * sv[0])  # nearly collinear triples leave the linear part ill-determined
    D = rng.normal(0.0, 8.0, (n, 2))
    q = np.concatenate([query_points(rng), P])
    ours = HBRBFField.fit(P, D)(q)
    ref = RBFInterpolator(P, D, kernel="cubic", degree=1)(q)
    assert np.abs(ours - ref).max() < 1e-8


def test_constraints_reproduced_and_jacobian_zero_at_fixed_points():
    P, D, X = sketch_samples()
    XD = np.full_like(X, 0.0)
    XD[:, 0] = 0.25  # non-zero fixed displacements are honoured too
    field = HBRBFField.fit(P, D, X, fixed_displacements=XD)
    F, J = field.evaluate(P)
    assert np.abs(F - D).max() < 1e-8
    Fx, Jx = field.evaluate(X)
    assert np.abs(Fx - XD).max() < 1e-8
    assert np.abs(Jx).max() < 1e-8
    assert field.report.max_value_residual_px < 1e-8
    assert field.report.max_jacobian_residual < 1e-8


def test_jacobian_matches_central_finite_differences(rng):
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    q = rng.uniform([40, 20], [280, 220], (300, 2))
    h = 1e-3
    fd = np.empty((q.shape[0], 2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd[:, :, j] = (field(q + e) - field(q - e)) / (2 * h)
    J = field.jacobian(q)
    assert np.abs(J).max() > 0.1  # the field really bends here
    assert np.abs(J - fd).max() < 1e-6


def test_affine_displacements_are_reproduced_exactly(rng):
    A = np.array([[0.05, -0.2], [0.12, 0.03]])
    t = np.array([3.5, -7.25])
    P = spread_points(rng, 25)
    field = HBRBFField.fit(P, P @ A.T + t)
    q = query_points(rng)
    F, J = field.evaluate(q)
    assert np.abs(F - (q @ A.T + t)).max() < 1e-9
    assert np.abs(J - A).max() < 1e-11


def test_constant_displacement_with_fixed_points_is_constant(rng):
    P, _, X = sketch_samples()
    c = np.array([1.5, -2.0])
    field = HBRBFField.fit(P, np.tile(c, (len(P), 1)), X, fixed_displacements=np.tile(c, (len(X), 1)))
    F, J = field.evaluate(query_points(rng))
    assert np.abs(F - c).max() < 1e-9
    assert np.abs(J).max() < 1e-11


@settings(max_examples=25, deadline=None)
@given(
    scale=st.floats(0.02, 50.0),
    tx=st.floats(-5000.0, 5000.0),
    ty=st.floats(-5000.0, 5000.0),
)
def test_invariant_under_translation_and_uniform_scaling(scale, tx, ty):
    P, D, X = sketch_samples(n_values=30, n_fixed=15)
    t = np.array([tx, ty])
    q = np.random.default_rng(7).uniform([40, 20], [280, 220], (200, 2))
    F, J = HBRBFField.fit(P, D, X).evaluate(q)
    F2, J2 = HBRBFField.fit(P * scale + t, D * scale, X * scale + t).evaluate(q * scale + t)
    assert np.abs(F2 / scale - F).max() < 1e-8
    assert np.abs(J2 - J).max() < 1e-9


def test_one_factorisation_serves_both_components(rng):
    """Fitting the x and y displacements separately (other one zero) sums to the joint fit."""
    P, D, X = sketch_samples()
    q = query_points(rng)
    both = HBRBFField.fit(P, D, X)(q)
    only_x = HBRBFField.fit(P, D * [1, 0], X)(q)
    only_y = HBRBFField.fit(P, D * [0, 1], X)(q)
    assert np.abs(only_x[:, 1]).max() < 1e-9 and np.abs(only_y[:, 0]).max() < 1e-9
    assert np.abs(both - (only_x + only_y)).max() < 1e-8


# -- kernels against their NumPy twins -----------------------------------------


@pytest.mark.parametrize("kernel", ["field_eval_points", "field_eval_points_serial"])
@pytest.mark.parametrize("n_fixed", [0, 20])
def test_kernel_matches_naive_twin(rng, n_fixed, kernel):
    P, D, X = sketch_samples(n_fixed=n_fixed) if n_fixed else sketch_samples()[:2] + (None,)
    field = HBRBFField.fit(P, D, X)
    # include points exactly on samples (r = 0 branch) and a non-multiple of the block size
    extra = [P] if X is None else [P, X]
    q = np.concatenate([query_points(rng, 777)] + extra)
    F = np.empty((len(q), 2))
    J = np.empty((len(q), 2, 2))
    getattr(_kernels, kernel)(q, field._norm, field._vals, field._herm, field._poly, F, J)
    Fn, Jn = naive.field_from_kernel_tables(q, field._norm, field._vals, field._herm, field._poly)
    # The sum cancels large terms (a C^1 join is built from big Hermite coefficients), so two
    # summation orders agree to ~1e-10 px, not to the last bit.
    assert np.abs(F - Fn).max() <= 1e-9
    assert np.abs(J - Jn).max() <= 1e-11
    # a grid kernel evaluating the same pixels gives the same bits
    Fg = np.empty((7 * 9, 2))
    Jg = np.empty((7 * 9, 2, 2))
    r, c = np.divmod(np.arange(63), 9)
    Fp, Jp = field.evaluate(np.stack([3.0 + 5.0 * c, -2.0 + 5.0 * r], axis=1))
    for grid_kernel in (_kernels.field_eval_grid, _kernels.field_eval_grid_serial):
        grid_kernel(3.0, -2.0, 5.0, 9, field._norm, field._vals, field._herm, field._poly, Fg, Jg)
        assert np.array_equal(Fg, Fp) and np.array_equal(Jg, Jp)


def _tiles_runner(tiles):
    """A jitted caller of one variant of the field's vector tiles (the intrinsics inline
    into whatever function calls them)."""
    import numba

    @numba.njit
    def run(bx, by, nvec, vt, ht, acc):
        tiles(bx, by, nvec, vt, ht, acc)

    return run


@pytest.mark.parametrize("estimate", [True, False], ids=["rsqrt14", "sqrt"])
def test_field_tiles_match_naive_twin_on_both_root_paths(rng, estimate):
    """Both ways of taking |d| (the AVX-512 estimate + refinement, and the sqrt + division
    that other CPUs get) against the NumPy twin, for point tiles and row tiles."""
    if estimate and not _kernels._RSQRT14:
        pytest.skip("this CPU has no AVX-512: the estimate path cannot run here")
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    norm, vals, herm, poly = field._norm, field._vals, field._herm, field._poly
    n = 4 * _kernels._LANES
    # one row of pixels (the row tiles need a common y), one of them exactly on a sample
    q = np.stack([np.linspace(40.0, 290.0, n), np.full(n, X[3, 1])], axis=1)
    q[5, 0] = X[3, 0]
    u = (q - norm[:2]) * norm[2]
    Fn, Jn = naive.field_from_kernel_tables(q, norm, vals, herm, poly)
    base = np.zeros((6, n))
    base[0] = u @ poly[0, :2] + poly[0, 2]
    base[1] = u @ poly[1, :2] + poly[1, 2]
    base[2:] = poly[:, :2].reshape(4, 1)
    expect = np.concatenate([Fn.T, Jn.reshape(n, 4).T])
    nvec = n // _kernels._LANES
    run = _tiles_runner(_kernels._make_field_tiles(row=False, estimate=estimate))
    acc = base.copy()
    run(u[:, 0].copy(), u[:, 1].copy(), nvec, vals, herm, acc)
    # same tolerances as the whole-kernel comparison above (J in pixel units)
    assert np.abs(acc[:2] - expect[:2]).max() <= 1e-9
    assert np.abs(acc[2:] * norm[2] - expect[2:]).max() <= 1e-11
    run_row = _tiles_runner(_kernels._make_field_tiles(row=True, estimate=estimate))
    vt, ht = _kernels._row_tables(u[0, 1], vals, herm)
    acc_row = base.copy()
    run_row(u[:, 0].copy(), u[0, 1], nvec, vt, ht, acc_row)
    assert np.array_equal(acc_row, acc)  # the row tables reorder nothing


def test_grid_errors_kernel_matches_naive_twin(rng):
    F = rng.normal(size=(7, 9, 2))
    J = rng.normal(size=(7, 9, 2, 2))
    rows = rng.integers(0, 7, 60)
    cols = rng.integers(0, 9, 60)
    Fe = rng.normal(size=(60, 2))
    Je = rng.normal(size=(60, 2, 2))
    J[rows[7], cols[7], 1, 0] = np.nan  # a NaN must show, as NumPy's max shows it
    ef, ej = np.empty(60), np.empty(60)
    _kernels.grid_errors(F, J, rows, cols, Fe, Je, ef, ej)
    ef_n, ej_n = naive.grid_errors(F, J, rows, cols, Fe, Je)
    assert np.array_equal(ef, ef_n) and np.array_equal(ej, ej_n, equal_nan=True)
    assert np.isnan(ej[7])


@pytest.mark.parametrize("shape", [(23, 31), (1, 1), (2, 9), (5, 1)])
@pytest.mark.parametrize("step", [2, 3, 5])
@pytest.mark.parametrize("channels", [2, 3, 4])
def test_upsample_kernel_matches_naive_twin(rng, step, channels, shape):
    H, W = shape
    Hl, Wl = (H - 1) // step + 4, (W - 1) // step + 4
    G = rng.normal(size=(Hl, Wl, channels))
    w, dw = catmull_rom_weights(step)
    out = np.empty((H, W, channels))
    _kernels.cubic_upsample(G, w, w, out)
    assert np.abs(out - naive.catmull_rom_upsample(G, step, (H, W))).max() < 1e-12
    # with derivative weights along x: the x-derivative of the same tensor-product cubic
    _kernels.cubic_upsample(G, w, dw, out)
    for r in range(H):
        ly, fy = divmod(r, step)
        for c in range(W):
            lx, fx = divmod(c, step)
            expect = np.einsum("a,b,abk->k", w[fy], dw[fx], G[ly : ly + 4, lx : lx + 4])
            assert np.abs(out[r, c] - expect).max() < 1e-12


def test_catmull_rom_weights_reproduce_linear_functions():
    for step in (2, 4, 7):
        w, dw = catmull_rom_weights(step)
        t = np.arange(step) / step
        offsets = np.array([-1.0, 0.0, 1.0, 2.0])
        assert np.abs(w.sum(axis=1) - 1).max() < 1e-15
        assert np.abs(w @ offsets - t).max() < 1e-15
        assert np.abs(dw.sum(axis=1)).max() < 1e-15
        assert np.abs(dw @ offsets - 1.0 / step).max() < 1e-15


# -- grid evaluation -------------------------------------------------------------


def pixel_centres(shape, origin):
    H, W = shape
    x0, y0 = origin
    ys, xs = np.mgrid[0:H, 0:W]
    return np.stack([xs + x0, ys + y0], axis=-1).astype(np.float64)


@pytest.mark.parametrize("origin", [(0, 0), (57, -13)])
def test_on_grid_step_1_equals_pointwise_evaluation(origin):
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    shape = (37, 53)
    grid = field.on_grid(shape, origin=origin)
    F, J = grid
    Fq, Jq = field.evaluate(pixel_centres(shape, origin))
    assert F.shape == (37, 53, 2) and J.shape == (37, 53, 2, 2)
    assert np.array_equal(F, Fq) and np.array_equal(J, Jq)
    assert grid.step == 1 and grid.max_error_px == 0.0 and grid.origin == origin
    # origin means "pixel (x0, y0) is the top-left pixel centre"
    x0, y0 = origin
    assert np.array_equal(F[5, 9], field([[x0 + 9, y0 + 5]])[0])


@pytest.mark.parametrize("shape", [(1, 1), (1, 300), (13, 1), (3, 7), (2, 263)])
def test_on_grid_narrow_windows_equal_points_and_naive_twin(shape):
    """Windows narrower than a vector, single rows and rows that end in a partial vector."""
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    F, J = field.on_grid(shape, origin=(-13, 7))
    q = pixel_centres(shape, (-13, 7)).reshape(-1, 2)
    Fq, Jq = field.evaluate(q)
    assert np.array_equal(F.reshape(-1, 2), Fq) and np.array_equal(J.reshape(-1, 2, 2), Jq)
    Fn, Jn = naive.field_from_kernel_tables(q, field._norm, field._vals, field._herm, field._poly)
    assert np.abs(Fq - Fn).max() <= 1e-9 and np.abs(Jq - Jn).max() <= 1e-11


PORTABLE_CHILD = """
import sys
import numpy as np
sys.path.insert(0, {tests!r})
import naive
from rgbnwarp.field import _kernels
from rgbnwarp.field import HBRBFField
assert not _kernels._RSQRT14, "the portable path was not selected"
d = np.load({path!r})
field = HBRBFField.fit(d["P"], d["D"], d["X"])
F, J = field.on_grid((37, 53), origin=(20, 40))
ys, xs = np.mgrid[40:77, 20:73]
q = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(float)
q = np.concatenate([q, d["P"], d["X"]])
Fq, Jq = field.evaluate(q)
assert np.array_equal(F.reshape(-1, 2), Fq[:37 * 53]) and np.array_equal(J.reshape(-1, 2, 2), Jq[:37 * 53])
Fn, Jn = naive.field_from_kernel_tables(q, field._norm, field._vals, field._herm, field._poly)
print(np.abs(Fq - Fn).max(), np.abs(Jq - Jn).max())
"""


@pytest.mark.subprocess
def test_portable_root_path_end_to_end(tmp_path):
    """The sqrt + division path that CPUs without AVX-512 take, through the whole grid and point
    kernels: a new process compiling for a generic x86-64 target (NUMBA_CPU_NAME=generic, which
    the kernels honour), with its own Numba cache."""
    import os
    import platform
    import subprocess
    import sys
    from pathlib import Path

    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the generic target name used here is x86-64's")
    P, D, X = sketch_samples()
    path = tmp_path / "samples.npz"
    np.savez(path, P=P, D=D, X=X)
    env = dict(os.environ, NUMBA_CPU_NAME="generic", NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    code = PORTABLE_CHILD.format(tests=str(Path(__file__).parents[1]), path=str(path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    ferr, jerr = (float(v) for v in out.stdout.split())
    assert ferr <= 1e-9 and jerr <= 1e-11


@pytest.mark.parametrize("step", [2, 4, 8])
def test_on_grid_coarse_is_within_its_reported_error_small_window(step):
    """Windows up to 4096 pixels are checked at every pixel: the report is the true maximum."""
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    shape, origin = (50, 70), (60, 40)
    grid = field.on_grid(shape, step=step, origin=origin)
    Fq, Jq = field.evaluate(pixel_centres(shape, origin))
    err = np.sqrt(((grid.displacement - Fq) ** 2).sum(axis=-1)).max()
    jerr = np.abs(grid.jacobian - Jq).max()
    assert err <= grid.max_error_px * (1 + 1e-12)
    assert jerr <= grid.max_jacobian_error * (1 + 1e-12)
    assert 0.0 < grid.max_error_px < 0.5  # the coarse path really interpolates, and sanely


@pytest.mark.parametrize("jacobian", ["interpolate", "differentiate"])
@pytest.mark.parametrize("step", sorted({2, 4, 8, COARSE_STEP}))
def test_on_grid_coarse_large_window_within_reported_error(jacobian, step):
    """Large windows are checked at every cell centre, in every unrefined cell touching a refined
    one and in the cells holding samples: on this sketch-like field that finds the true maximum."""
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    shape, origin = (240, 320), (0, 0)
    grid = field.on_grid(shape, step=step, origin=origin, jacobian=jacobian)
    Fq, Jq = field.evaluate(pixel_centres(shape, origin))
    err = np.sqrt(((grid.displacement - Fq) ** 2).sum(axis=-1)).max()
    jerr = np.abs(grid.jacobian - Jq).max()
    assert err <= grid.max_error_px * (1 + 1e-12)
    assert jerr <= grid.max_jacobian_error * (1 + 1e-12)
    assert err <= 0.01 and jerr <= 0.01  # tol's default


def test_on_grid_refinement_is_what_meets_the_tolerance():
    """Without refinement the cubic misses by far more than 0.01 px near the fixed arc's ends."""
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    shape = (240, 320)
    Fq, _ = field.evaluate(pixel_centres(shape, (0, 0)))
    plain = field.on_grid(shape, step=4, tol=None)
    tight = field.on_grid(shape, step=4, tol=0.002)
    err_plain = np.sqrt(((plain.displacement - Fq) ** 2).sum(axis=-1)).max()
    err_tight = np.sqrt(((tight.displacement - Fq) ** 2).sum(axis=-1)).max()
    assert err_plain > 0.05
    assert err_tight <= 0.002 < err_plain


def test_on_grid_coarse_reproduces_affine_fields_exactly(rng):
    A = np.array([[0.05, -0.2], [0.12, 0.03]])
    P = spread_points(rng, 20)
    field = HBRBFField.fit(P, P @ A.T + [1.0, 2.0])
    for jac in ("interpolate", "differentiate"):
        F, J = field.on_grid((45, 61), step=4, origin=(10, 20), jacobian=jac)
        q = pixel_centres((45, 61), (10, 20))
        assert np.abs(F - (q @ A.T + [1.0, 2.0])).max() < 1e-9
        assert np.abs(J - A).max() < 1e-10


def test_grid_field_unpacks_and_has_attributes():
    P, D, X = sketch_samples()
    grid = HBRBFField.fit(P, D, X).on_grid((10, 12), step=3, origin=(4, 5))
    assert isinstance(grid, GridField)
    F, J = grid
    assert F is grid.displacement and J is grid.jacobian
    assert grid.step == 3 and grid.origin == (4, 5)
    assert F.dtype == np.float64 and J.dtype == np.float64
    assert F.flags.c_contiguous and J.flags.c_contiguous


def test_evaluate_keeps_leading_shape():
    P, D, X = sketch_samples()
    field = HBRBFField.fit(P, D, X)
    q = pixel_centres((4, 6), (100, 100))
    F, J = field.evaluate(q)
    assert F.shape == (4, 6, 2) and J.shape == (4, 6, 2, 2)
    assert np.array_equal(F.reshape(-1, 2), field(q.reshape(-1, 2)))


# -- fit report ------------------------------------------------------------------


def test_fit_report_counts_residuals_and_condition():
    P, D, X = sketch_samples(n_values=40, n_fixed=20)
    field = HBRBFField.fit(P, D, X)
    rep = field.report
    assert (rep.n_values, rep.n_hermite, rep.n_unknowns, rep.n_merged) == (40, 20, 40 + 3 * 20 + 3, 0)
    assert rep.value_residuals.shape == (60,) and rep.jacobian_residuals.shape == (20,)
    assert 0.0 < rep.rcond < 1.0 and rep.condition == pytest.approx(1.0 / rep.rcond)
    assert rep.scale == pytest.approx(0.5 * np.ptp(np.concatenate([P, X])[:, 0]))
    d = json.loads(json.dumps(rep.to_dict()))
    assert d["n_values"] == 40 and d["n_hermite"] == 20
    assert d["closest_pair"][0].startswith(("points[", "fixed["))


def test_field_is_built_by_fit_only():
    with pytest.raises(TypeError, match="HBRBFField.fit"):
        HBRBFField()
