"""Every way HBRBFField.fit / evaluation can be misused gets a message that says what to change."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rgbnwarp.errors import FieldError, InputError, RGBNWarpError, RGBNWarpWarning
from rgbnwarp.field import HBRBFField

from test_field import sketch_samples

P0 = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
D0 = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def test_errors_belong_to_the_family():
    assert issubclass(FieldError, RGBNWarpError) and issubclass(FieldError, ValueError)


def test_fewer_than_three_samples():
    with pytest.raises(FieldError, match=r"at least 3 samples .* got 2"):
        HBRBFField.fit(P0[:2], D0[:2])
    with pytest.raises(FieldError, match=r"at least 3 distinct samples, got 2 after merging"):
        HBRBFField.fit(np.array([[0, 0], [0, 0], [5, 5.0]]), np.zeros((3, 2)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(points=np.array([[0, 0], [np.nan, 1], [2, 2]]), displacements=np.zeros((3, 2))), r"points\[1\] .* not finite"),
        (dict(points=P0, displacements=np.where(D0 == 1.0, np.inf, D0)), r"displacements\[0\] .* not finite"),
        (dict(points=P0, displacements=D0, fixed=np.array([[50, 50], [np.inf, 0]])), r"fixed\[1\] .* not finite"),
        (
            dict(points=P0, displacements=D0, fixed=P0 + 30, fixed_displacements=np.full((4, 2), np.nan)),
            r"fixed_displacements\[0\] .* not finite",
        ),
    ],
)
def test_non_finite_inputs(kwargs, match):
    with pytest.raises(FieldError, match=match):
        HBRBFField.fit(**kwargs)


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        ((np.zeros((4, 3)), D0), {}, r"points: expected shape \(N, 2\) .* got \(4, 3\)"),
        ((P0, D0[:3]), {}, r"same number of rows, got 4 and 3"),
        ((P0, D0), dict(fixed_displacements=np.zeros((2, 2))), r"fixed_displacements given without fixed points"),
        ((P0, D0, P0 + 40), dict(fixed_displacements=np.zeros((2, 2))), r"fixed and fixed_displacements .* got 4 and 2"),
        ((P0, "abc"), {}, r"displacements: expected"),
        ((P0, D0, np.zeros(3)), {}, r"fixed: expected shape \(N, 2\)"),
    ],
)
def test_shape_errors(args, kwargs, match):
    with pytest.raises(FieldError, match=match):
        HBRBFField.fit(*args, **kwargs)


def test_duplicate_point_with_different_displacements():
    P = np.concatenate([P0, P0[2:3]])
    D = np.concatenate([D0, [[5.0, 5.0]]])
    with pytest.raises(FieldError, match=r"points\[2\] and points\[4\] are the same point .* remove one"):
        HBRBFField.fit(P, D)


def test_duplicate_point_with_same_displacement_is_merged(rng):
    P = np.concatenate([P0, P0[1:2]])
    D = np.concatenate([D0, D0[1:2]])
    field = HBRBFField.fit(P, D)
    assert field.report.n_merged == 1 and field.report.n_values == 4
    q = rng.uniform(-5, 15, (50, 2))
    assert np.abs(field(q) - HBRBFField.fit(P0, D0)(q)).max() < 1e-12


def test_fixed_point_on_top_of_displaced_point():
    X = np.array([[10.0, 0.0], [30.0, 30.0]])
    with pytest.raises(FieldError, match=r"points\[1\] .* lies on fixed\[0\] .* a fixed sample cannot move"):
        HBRBFField.fit(P0, D0, X)


def test_value_point_agreeing_with_a_fixed_point_is_merged():
    X = np.array([[10.0, 0.0], [30.0, 30.0]])
    D = D0.copy()
    D[1] = 0.0
    field = HBRBFField.fit(P0, D, X)
    assert field.report.n_merged == 1 and field.report.n_values == 3 and field.report.n_hermite == 2


def test_collinear_value_points_without_fixed_points():
    P = np.stack([np.linspace(0, 100, 8), 2.0 * np.linspace(0, 100, 8) + 3], axis=1)
    with pytest.raises(FieldError, match=r"all 8 value samples lie on one line.*add a sample off that line"):
        HBRBFField.fit(P, np.ones((8, 2)))


def test_collinear_value_points_are_fine_with_fixed_points():
    """Gradient constraints at fixed samples determine the linear part (unisolvent)."""
    P = np.stack([np.linspace(0, 100, 8), np.zeros(8)], axis=1)
    X = np.array([[50.0, 60.0], [0.0, 80.0]])
    field = HBRBFField.fit(P, np.ones((8, 2)), X)
    assert np.abs(field(P) - 1.0).max() < 1e-8


def test_ill_conditioned_system_names_the_offending_pair():
    P, D, X = sketch_samples()
    P2 = np.concatenate([P, P[10:11] + [1e-3, 0.0]])
    D2 = np.concatenate([D, D[10:11] + [5.0, 0.0]])
    n = len(P)
    with pytest.raises(FieldError, match=rf"ill-conditioned.*points\[10\] .* and points\[{n}\] .*0\.001 px apart.*close sheets"):
        HBRBFField.fit(P2, D2, X)


def test_close_sheets_warn_and_name_the_pair():
    P, D, X = sketch_samples()
    # half a pixel to the right, but reading its source 2.5 px to the left: W folds between them
    P2 = np.concatenate([P, P[10:11] + [0.5, 0.0]])
    D2 = np.concatenate([D, D[10:11] + [-3.0, 0.0]])
    n = len(P)
    with pytest.warns(RGBNWarpWarning, match=rf"close sheets: 1 sample pair.*points\[10\] .* points\[{n}\] .*0\.5 px apart"):
        field = HBRBFField.fit(P2, D2, X)
    assert field.report.max_value_residual_px < 1e-6
    # the same pair reading its sources in order (a 7x stretch, no fold) is fine
    D3 = np.concatenate([D, D[10:11] + [3.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        HBRBFField.fit(P2, D3, X)


def test_nearly_coincident_agreeing_samples_are_accepted():
    """A curve end snapped onto the fixed boundary: tiny rcond, but the field is accurate."""
    P, D, X = sketch_samples()
    P2 = np.concatenate([P, X[5:6] + [0.01, 0.0]])
    D2 = np.concatenate([D, [[0.0, 0.0]]])
    field = HBRBFField.fit(P2, D2, X)
    assert field.report.rcond < 1e-12
    assert field.report.max_value_residual_px < 1e-8


def test_too_many_samples():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1000, (20_001, 2))
    with pytest.raises(FieldError, match=r"20004-unknown dense system .* sample the curves more sparsely"):
        HBRBFField.fit(P, np.zeros_like(P))


@pytest.fixture(scope="module")
def field():
    P, D, X = sketch_samples()
    return HBRBFField.fit(P, D, X)


@pytest.mark.parametrize(
    "q, match",
    [
        (np.zeros((5, 3)), r"q: expected an \(N, 2\) array .* got shape \(5, 3\)"),
        (np.array([[1.0, np.nan]]), r"q: contains NaN or inf"),
        (np.float64(3.0), r"q: expected an \(N, 2\) array"),
    ],
)
def test_bad_query_points(field, q, match):
    with pytest.raises(InputError, match=match):
        field(q)
    with pytest.raises(InputError, match=match):
        field.jacobian(q)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(shape=(0, 5)), r"shape: expected \(H, W\) with two positive integers"),
        (dict(shape=(4,)), r"shape: expected \(H, W\)"),
        (dict(shape=(4, 5.5)), r"shape: expected \(H, W\)"),
        (dict(shape=(4, 5), step=0), r"step: expected a positive integer"),
        (dict(shape=(4, 5), step=2.5), r"step: expected a positive integer"),
        (dict(shape=(4, 5), origin=(0.5, 0)), r"origin: expected \(x0, y0\), integer pixel"),
        (dict(shape=(4, 5), origin=3), r"origin: expected \(x0, y0\)"),
        (dict(shape=(4, 5), step=2, jacobian="fd"), r"jacobian: expected 'interpolate' or 'differentiate'"),
        (dict(shape=(4, 5), step=2, tol=-1.0), r"tol: expected a positive number of pixels or None"),
    ],
)
def test_bad_grid_arguments(field, kwargs, match):
    with pytest.raises(InputError, match=match):
        field.on_grid(**kwargs)
