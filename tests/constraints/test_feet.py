"""No folds at L's feet (issue 25, item 4) and an L crossing the fixed arc refused (issue 26).

Where an open L leaves the ROI steeply, the curve processing blends that end of L into the
ROI (rgbnwarp.constraints._feet) until the field no longer folds beside it. The family of Ls
(tests/feet_family.py) leaves the ROI at 10 to 170 degrees, out of it or into it, on four ROI
shapes, three picture sizes and three sample densities; every length is relative to the
drawing. Folds are measured as the pipeline measures them (det(I + DF) over Λ on the
pipeline's grid, :func:`rgbnwarp.transport.fold_count`).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from feet_family import SHAPES, drawn_ok, family_step, pipeline_folds
from rgbnwarp import constraints as cv
from rgbnwarp.constraints import _feet
from rgbnwarp.errors import CurveError
from rgbnwarp.field import HBRBFField
from rgbnwarp.sketch import Sketch, Step

FEET_KEYS = {"end", "at", "leaves_at_deg", "side", "min_det_before", "folded_before", "problem_before",
             "min_det", "folded", "checked_points", "check_spacing_px", "blend_px", "blend_fraction_of_target",
             "departure_px", "departure_fraction_of_target", "samples_on_blend", "rungs_tried"}


def _build(step, shape, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # close-sheet warnings of the fits: not what is tested here
        return cv.build_constraints(step, shape, **options)


def _folds(cons):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pipeline_folds(cons)[:2]


def _steep(theta=120.0, outward=True, **kw):
    """A circle ROI and an L leaving it at ``theta`` degrees at both feet."""
    args = dict(kind="circle", scale=1.0, phase=0.0, mid=0.0, half=0.9, theta_p=theta, theta_q=theta,
                outward=outward, depth=0.35, lead=0.12)
    args.update(kw)
    return family_step(**args)


# -- the angle family ------------------------------------------------------------------------


@st.composite
def steep_drawings(draw):
    return dict(
        kind=draw(st.sampled_from(SHAPES)),
        scale=draw(st.sampled_from([0.5, 1.0, 2.0])),
        density=draw(st.sampled_from([0.5, 1.0, 2.0])),
        theta_p=draw(st.floats(10, 170)),
        theta_q=draw(st.floats(10, 170)),
        outward=draw(st.booleans()),
        depth=draw(st.floats(0.15, 0.45)),
        lead=draw(st.floats(0.04, 0.15)),
        mid=draw(st.floats(-math.pi, math.pi)),
        half=draw(st.floats(0.6, 1.2)),
        phase=draw(st.floats(0, 6)),
    )


def _check_family_case(case):
    density = case.pop("density")
    step, shape, drawn = family_step(**case)
    assume(drawn_ok(step.roi, drawn, moving=(case["mid"], case["half"])))
    # the same drawing leaving the ROI gently must not fold: a fold it has is not the feet's
    gentle = dict(case, theta_p=30.0, theta_q=30.0)
    try:
        g = _build(*family_step(**gentle)[:2], density=density, blend_feet=False)
    except CurveError:
        assume(False)
    assume(_folds(g)[1] == 0)

    cons = _build(step, shape, density=density)
    min_det, n_folded = _folds(cons)
    assert n_folded == 0 and min_det > 0, (min_det, n_folded, json.dumps(cons.feet))

    # what the paper guarantees and what the report says
    assert [f["end"] for f in cons.feet] == ["start", "end"] and all(set(f) == FEET_KEYS for f in cons.feet)
    for f in cons.feet:
        assert 0.0 <= f["blend_fraction_of_target"] <= _feet.FOOT_BLEND_MAX + 1e-12
        assert 0.0 <= f["departure_px"] <= f["blend_px"]  # the outline moves by at most the blend
        if f["blend_px"] == 0:
            assert f["departure_px"] == 0 and f["samples_on_blend"] == 0 and f["problem_before"] is None
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed)
    F, J = fld.evaluate(cons.fixed)
    assert np.abs(F).max() < 1e-6 and np.abs(J).max() < 1e-6  # the fixed arc stays fixed, DF = 0 there
    try:
        paper = _build(step, shape, density=density, blend_feet=False)
    except CurveError:
        return  # section 5.1 alone refuses this drawing (a crossing or close sheets at a foot)
    assert np.array_equal(cons.fixed, paper.fixed)
    # L away from the blended stretches is section 5.1's L, vertex for vertex
    L0, L = paper.curves.target, cons.curves.target
    c0 = cv.arc_length(L0)
    b0, b1 = (f["blend_px"] for f in cons.feet)
    middle = L0[(c0 > b0 + 1e-9) & (c0 < c0[-1] - b1 - 1e-9)]
    tree = cKDTree(L)
    assert tree.query(middle)[0].max() == 0.0


EXAMPLES = [
    # the steep Ls of the issue: out of the ROI (an overhang) and into it (a sliver), both feet
    dict(kind="circle", scale=1.0, density=1.0, theta_p=120.0, theta_q=120.0, outward=True, depth=0.35, lead=0.12,
         mid=0.0, half=0.9, phase=0.0),
    dict(kind="circle", scale=1.0, density=1.0, theta_p=170.0, theta_q=170.0, outward=False, depth=0.35, lead=0.12,
         mid=0.0, half=0.9, phase=0.0),
    dict(kind="blob", scale=1.0, density=1.0, theta_p=170.0, theta_q=150.0, outward=True, depth=0.35, lead=0.12,
         mid=0.0, half=0.9, phase=0.7),
    # at the longest blend before FOOT_BLEND_MAX was 0.4 (a rounded square's corner, sparse samples)
    dict(kind="rounded square", scale=2.0, density=2.0, theta_p=135.27918077680613, theta_q=56.4725244791571,
         outward=True, depth=0.4243573106915163, lead=0.12920791477666216, mid=-0.17357198993883616,
         half=0.658895032695474, phase=5.847321469760777),
    dict(kind="blob", scale=1.0, density=0.5, theta_p=153.69800131827685, theta_q=51.21484914194944, outward=False,
         depth=0.20374850478582476, lead=0.13506693784784266, mid=0.5549305512974891, half=0.9812328566036097,
         phase=2.5499947293597645),
    # an inward L whose field, once the start foot was blended, folded on L itself 0.5 of the
    # size from that foot, between the lattice points inside Λ (CI, 2026-12-24)
    dict(kind="blob", scale=0.5, density=2.0, theta_p=140.0, theta_q=103.0, outward=False, depth=0.1875,
         lead=0.0625, mid=1.875, half=1.125, phase=3.75),
]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(steep_drawings())
@example(EXAMPLES[0])
@example(EXAMPLES[1])
@example(EXAMPLES[2])
def test_no_folds_at_the_feet_of_steep_ls(case):
    _check_family_case(case)


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(steep_drawings())
@example(EXAMPLES[3])
@example(EXAMPLES[4])
@example(EXAMPLES[5])
def test_no_folds_at_the_feet_of_steep_ls_many(case):
    _check_family_case(case)


@pytest.mark.parametrize("theta", [10, 30, 60, 90, 120, 150, 170])
@pytest.mark.parametrize("outward", [True, False])
def test_angle_sweep_on_a_circle(theta, outward):
    # the fixed sweep of benchmarks/feet.py: every angle, both sides, fold-free at the feet
    step, shape, drawn = _steep(theta, outward)
    assert drawn_ok(step.roi, drawn, moving=(0.0, 0.9))
    cons = _build(step, shape)
    min_det, n_folded = _folds(cons)
    assert n_folded == 0 and min_det > 0
    blended = [f["blend_px"] > 0 for f in cons.feet]
    if theta <= 90:  # gentle or square feet fold nowhere: nothing is blended
        assert blended == [False, False]


# -- what is changed, and what is not --------------------------------------------------------


def test_gentle_l_is_left_exactly_as_the_paper_processes_it():
    step, shape, _ = _steep(30.0)
    paper = _build(step, shape, blend_feet=False)
    cons = _build(step, shape)
    for name in ("points", "displacements", "fixed", "target_region", "source_region"):
        assert np.array_equal(getattr(cons, name), getattr(paper, name)), name
    assert np.array_equal(cons.curves.target, paper.curves.target)
    assert [f["blend_px"] for f in cons.feet] == [0.0, 0.0]
    assert all(f["folded_before"] == 0 and f["min_det"] == f["min_det_before"] > 0 for f in cons.feet)
    assert not any("blended" in n for n in cons.notes) and paper.feet == []


def test_steep_l_report_and_what_stays():
    step, shape, drawn = _steep(120.0)
    paper = _build(step, shape, blend_feet=False)
    assert _folds(paper)[1] > 100  # what issue 25 saw: the warp folds beside the feet
    cons = _build(step, shape)
    assert _folds(cons)[1] == 0
    L0, L = paper.curves.target, cons.curves.target
    len0 = cv.arc_length(L0)[-1]
    for k, f in enumerate(cons.feet):
        assert f["folded_before"] > 0 and f["min_det_before"] < 0 and f["problem_before"] is None
        assert f["folded"] == 0 and f["min_det"] >= _feet.FOOT_DET
        assert 0 < f["blend_px"] <= _feet.FOOT_BLEND_MAX * len0
        assert f["blend_fraction_of_target"] == pytest.approx(f["blend_px"] / len0)
        assert f["departure_fraction_of_target"] == pytest.approx(f["departure_px"] / len0)
        assert 0 < f["departure_px"] <= f["blend_px"]
        assert f["leaves_at_deg"] == pytest.approx(120, abs=15) and f["side"] == "outward"
        assert f["samples_on_blend"] > 0 and f["rungs_tried"] >= 1
        assert f["at"] == pytest.approx(list(L0[0] if k == 0 else L0[-1]))
    notes = [n for n in cons.notes if "blended into the ROI" in n]
    assert len(notes) == 2 and "degrees (outward)" in notes[0] and "det(DW)" in notes[0]
    # the fixed arc, its Hermite samples and the feet do not move
    assert np.array_equal(cons.curves.fixed_arc, paper.curves.fixed_arc)
    assert np.array_equal(cons.fixed, paper.fixed)
    assert np.array_equal(L[[0, -1]], L0[[0, -1]])
    # L beyond the blended stretches is the processed L itself, vertex for vertex
    c0 = cv.arc_length(L0)
    b0, b1 = (f["blend_px"] for f in cons.feet)
    middle = L0[(c0 > b0 + 1e-9) & (c0 < c0[-1] - b1 - 1e-9)]
    assert len(middle) > 0.2 * len(L0)
    assert np.min(np.abs(L[:, None, :] - middle[None]).sum(axis=2), axis=0).max() == 0.0
    # the drawn L is reproduced away from the feet: within 1 % of L's length of the new outline
    s = cv.arc_length(drawn)
    away = drawn[(s > b0 + 0.05 * len0) & (s < s[-1] - b1 - 0.05 * len0)]
    assert cv.project(L, away)[0].max() < 0.01 * len0
    # C¹ at the feet: the blend leaves each foot along the ROI
    t_start, t_end = _feet.foot_tangents(cons.curves.fixed_arc)
    for d, t in ((L[1] - L[0], t_start), (L[-2] - L[-1], t_end)):  # the first 0.5 px segments
        assert np.degrees(np.arccos(np.dot(d / np.hypot(*d), t))) < 5.0


def test_blend_is_independent_of_the_picture_size():
    # every length is relative to the drawing: the same drawing at twice the size blends by twice as much
    a = _build(*_steep(150.0, scale=1.0)[:2])
    b = _build(*_steep(150.0, scale=2.0)[:2])
    for fa, fb in zip(a.feet, b.feet):
        assert fb["blend_fraction_of_target"] == pytest.approx(fa["blend_fraction_of_target"], rel=0.02)
        assert fb["departure_fraction_of_target"] == pytest.approx(fa["departure_fraction_of_target"], abs=0.01)


def test_blend_end_is_c1_and_keeps_the_rest():
    L = np.c_[np.zeros(200), -np.arange(200) * 0.5]  # straight up from the origin
    t = np.array([1.0, 0.0])  # the ROI runs to the right: a 90 degree foot
    out, used = _feet.blend_end(L, t, 30.0, 0.5)
    assert 0.6 * 30 <= used <= 30.0
    assert np.array_equal(out[0], L[0])
    d0 = out[1] - out[0]
    assert np.degrees(np.arccos(d0[0] / np.hypot(*d0))) < 3.0  # leaves along t (first 0.5 px)
    k = int(np.searchsorted(cv.arc_length(L), used))
    assert np.array_equal(out[-(len(L) - k):], L[k:])  # L from the join on, untouched
    seg = np.hypot(*np.diff(out, axis=0).T)
    assert seg.max() <= 0.5 + 1e-9
    assert _feet.blend_end(L, t, 0.0, 0.5)[0] is L
    assert _feet.blend_end(L[:4], t, 30.0, 0.5)[0] is None


def test_leaving_angle_and_side():
    L = np.c_[np.arange(100) * 0.5 * math.cos(math.radians(60)), -np.arange(100) * 0.5 * math.sin(math.radians(60))]
    # a clockwise ROI running right here has its outside up (y down): L leaves outward at 60 degrees
    ang, side = _feet.leaving_angle(L, np.array([1.0, 0.0]), 10.0, 1.0)
    assert ang == pytest.approx(60.0) and side == "outward"
    ang, side = _feet.leaving_angle(L * [1, -1], np.array([1.0, 0.0]), 10.0, 1.0)
    assert ang == pytest.approx(60.0) and side == "inward"


def test_refusals_of_the_paper_processing_beside_a_foot_are_blended_away():
    # a very steep foot with a short lead: section 5.1's C¹ join makes L cross the fixed arc, or
    # itself, or lie on it (close sheets) there, although the drawn L does neither
    cases = [
        (("rounded square", 2.0, 5.436806033373363, -0.9691946932197761, 0.8813448980534908, 165.07155393440885,
          130.8574128709264, False, 0.1599224062132286, 0.03803075816644877), 0.5, "L crosses the fixed arc"),
        (("ellipse", 2.0, 4.855199437458374, -2.59858525088277, 0.9980118947650195, 157.3036580850512,
          138.26711732055392, False, 0.19607310367341974, 0.053007918208031767), 0.5, "L crosses itself"),
        (("circle", 2.0, 2.472750565749553, -3.042855313611722, 0.7191523376815956, 167.13944488062597,
          161.0771013148796, True, 0.42524040437523314, 0.0351219165114268), 2.0, "close sheets"),
    ]
    for args, density, words in cases:
        step, shape, drawn = family_step(*args)
        assert drawn_ok(step.roi, drawn, moving=(args[3], args[4]))
        with pytest.raises(CurveError, match=words):
            _build(step, shape, density=density, blend_feet=False)
        cons = _build(step, shape, density=density)
        assert _folds(cons)[1] == 0
        fixed = [f for f in cons.feet if f["problem_before"] is not None]
        assert fixed and all(words in f["problem_before"] and f["blend_px"] > 0 for f in fixed)
        assert all(f["min_det_before"] is None for f in cons.feet if f["problem_before"] is not None)


def test_a_crossing_away_from_the_feet_is_still_refused():
    # L really crosses the fixed arc (far from its feet): no blend, the CurveError of the README
    step = Step(np.array([[20, 15], [44, 15], [44, 45], [20, 45]], float) * 4,
                np.array([[44, 20], [54, 10], [30, 5], [30, 25], [44, 40]], float) * 4, fixed="longer")
    with pytest.raises(CurveError, match=r"steps\[0\]\.target: L crosses the fixed arc near \(120\.0, 60\.0\); "
                                         r"redraw L so that it meets the ROI only at its ends, or choose the other "
                                         r"arc as fixed \(fixed: 'shorter'\)"):
        cv.build_constraints(step, (256, 256))


# -- issue 26: an L crossing the arc that 'auto' keeps --------------------------------------------


def _crossing_step(s=6.5):
    """A bump L on a rectangle's right edge that leaves the ROI and comes back in across its
    bottom edge: the arc 'auto' keeps fixed (the long one) is crossed."""
    roi = np.array([[20, 15], [44, 15], [44, 45], [20, 45]], float) * s
    L = np.array([[44, 20], [50, 50], [30, 50], [30, 40], [44, 40]], float) * s
    return Step(roi, cv.resample(L, 1.0)), (int(64 * s), int(64 * s))


def test_auto_refuses_an_l_crossing_the_arc_it_keeps():
    step, shape = _crossing_step()
    with pytest.raises(CurveError, match=r"^steps\[0\]\.target: L crosses the fixed arc near \(194\.8, 292\.5\) "
                                         r"\(fixed 'auto' keeps this arc: L replacing the other one changes the "
                                         r"least area\); redraw L so that it meets the ROI only at its ends, or "
                                         r"choose the other arc as fixed \(fixed: 'shorter'\)$"):
        cv.build_constraints(step, shape)
    # what 'auto' silently made of it before: the other arc kept, and the warp folding over
    # thousands of pixels (issue 26 saw 8,026)
    other = _build(Step(step.roi, step.target, fixed="shorter"), shape)
    assert _folds(other)[1] > 5000


def test_auto_still_keeps_the_arc_an_s_shaped_l_does_not_cross():
    # L partly inside and partly outside crosses the moving arc only: accepted, longer arc fixed
    c = np.array([200.0, 200.0])
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    roi = c + 100 * np.c_[np.cos(t), np.sin(t)]
    th = np.linspace(-0.6, 0.6, 80)
    L = c + np.c_[np.cos(th), np.sin(th)] * (100 * (1 + 0.15 * np.sin(2 * np.pi * (th + 0.6) / 1.2)))[:, None]
    wc = cv.build_constraints(Step(roi, L), (400, 400))
    assert cv.arc_length(wc.curves.fixed_arc)[-1] > cv.arc_length(wc.curves.moving_arc)[-1]


def test_crossing_refusal_from_the_cli(tmp_path, capsys):
    from rgbnwarp import sketch as sk
    from rgbnwarp.apps.cli import main

    step, shape = _crossing_step(1.0)
    path = tmp_path / "cross.json"
    sk.save(Sketch(steps=[step]), path)
    code = main(["sketch", "check", str(path)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1
    assert "steps[0].target: L crosses the fixed arc near (30.0, 45.0)" in err and "fixed: 'shorter'" in err


# -- the pipeline's report -----------------------------------------------------------------------


def _demo_steep_sketch(theta, shape):
    """The demo ball's sketch with L leaving the ball's right side at ``theta`` degrees."""
    from feet_family import steep_l
    from rgbnwarp.apps.demo import demo_sketch

    sk = demo_sketch(shape)
    st = sk.steps[0]
    roi = cv.resample(st.roi, 1.0, closed=True)
    c = roi.mean(axis=0)
    phi = [math.atan2(*(p - c)[::-1]) for p in (st.roi[0], st.roi[40])]  # the moving arc's ends
    L, _ = steep_l(roi, phi[0], phi[1], theta, theta, outward=True, depth=0.25, lead=0.1)
    return Sketch(steps=[Step(st.roi, L, fixed=st.fixed)], light=sk.light)


@pytest.mark.slow
def test_warp_report_says_what_changed_at_the_feet(monkeypatch):
    import functools

    from rgbnwarp import warp as P
    from rgbnwarp.apps.demo import render_scene

    shape = (240, 320)
    scene, _ = render_scene(shape)
    sketch = _demo_steep_sketch(105.0, shape)
    res = P.warp(scene, sketch)
    rep = res.report
    assert rep["folded_pixels"] == 0 and rep["min_det"] > 0
    feet = rep["steps"][0]["feet"]
    assert [f["end"] for f in feet] == ["start", "end"] and all(set(f) == FEET_KEYS for f in feet)
    assert all(f["blend_px"] > 0 and f["folded_before"] > 0 and f["folded"] == 0 for f in feet)
    assert sum("blended into the ROI" in n for n in rep["steps"][0]["notes"]) == 2
    json.loads(json.dumps(rep, allow_nan=False))  # report.json stays strict JSON
    # section 5.1 alone folds there, and the pipeline says so
    monkeypatch.setattr("rgbnwarp.warp.step.build_constraints",  # (where the warp binds it)
                        functools.partial(cv.build_constraints, blend_feet=False))
    with pytest.warns(Warning, match="the warp folds over"):
        before = P.warp(scene, sketch).report
    assert before["folded_pixels"] > 0 and before["steps"][0]["feet"] == []
