"""Pins (one skeleton sample each) and the sketch's new light: the file, the constraints, the
field, the pipeline and `rgbnwarp warp --sketch` (the editor's browser tests are in
tests/apps/test_editor_browser_pins.py)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from rgbnwarp import constraints as cv
from rgbnwarp import sketch as sk
from rgbnwarp.errors import CurveError, RGBNWarpWarning, SketchError
from rgbnwarp.sketch import Pin, Sketch, Step

SHAPE = (400, 400)
C = np.array([200.0, 200.0])


def _circle(R=100.0, n=200):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return C + R * np.c_[np.cos(t), np.sin(t)]


def _bump(a=0.3, half=0.6, R=100.0, n=60):
    t = np.linspace(-half, half, n)
    r = R * (1 + a * np.cos(0.5 * np.pi * t / half) ** 2)
    return C + np.c_[r * np.cos(t), r * np.sin(t)]


# -- the file ---------------------------------------------------------------------------------


def test_pins_and_new_light_round_trip_and_old_files_are_written_as_before():
    plain = Sketch([Step(_circle(), _bump())])
    text = sk.dumps(plain)
    assert '"pins"' not in text and '"new_light"' not in text  # nothing new in a file without them
    assert sk.dumps(sk.loads(text)) == text
    pinned = Sketch([Step(_circle(), _bump(), pins=[Pin([210.5, 190.25], [230.0, 191.0]),
                                                    Pin([180.0, 200.0], [180.0, 200.0])])],
                    new_light=np.array([-0.3, 0.5, 0.8]))
    text = sk.dumps(pinned)
    back = sk.loads(text)
    assert back == pinned and sk.dumps(back) == text
    doc = json.loads(text)
    assert doc["version"] == 1  # optional keys: version 1 files stay readable
    assert doc["steps"][0]["pins"][0] == {"source": [210.5, 190.25], "target": [230.0, 191.0]}
    assert doc["new_light"] == {"direction": [-0.3, 0.5, 0.8]}
    assert back != Sketch([Step(_circle(), _bump(), pins=pinned.steps[0].pins)])  # the light counts
    assert back != Sketch(pinned.steps[:0] + [Step(_circle(), _bump())], new_light=pinned.new_light)


@pytest.mark.parametrize("pins, new_light, message", [
    ([{"source": [1, 2]}], None, r"steps\[0\]\.pins\[0\]: missing key 'target'"),
    ([{"source": [1, 2], "target": [1, 2, 3]}], None, r"steps\[0\]\.pins\[0\]\.target: must be one \[x, y\] number pair"),
    ([{"source": [1, 2], "target": [3, 4], "weight": 1}], None, r"steps\[0\]\.pins\[0\]: unknown key 'weight'"),
    ({"source": [1, 2]}, None, r"steps\[0\]\.pins: must be a list of \{source, target\} objects"),
    ([], {"direction": [0, 0, 0]}, r"new_light\.direction: must be three finite numbers \[x, y, z\], not all 0"),
    ([], {"direction": [1, 2]}, r"new_light\.direction: must be three numbers \[x, y, z\]"),
    ([], {"azimuth": 30}, r"new_light: unknown key 'azimuth'; allowed keys are direction"),
])
def test_bad_pins_and_new_light_are_named(pins, new_light, message):
    doc = {"format": "rgbnwarp.sketch", "version": 1,
           "steps": [{"roi": _circle().tolist(), "target": _bump().tolist(), "pins": pins}]}
    if new_light is not None:
        doc["new_light"] = new_light
    with pytest.raises(SketchError, match=message):
        sk.loads(json.dumps(doc))


def test_pins_far_outside_the_picture_are_reported():
    s = Sketch([Step(_circle(), _bump(), pins=[Pin([200.0, 200.0], [5000.0, 200.0])])])
    with pytest.raises(SketchError, match=r"steps\[0\]\.pins\[0\]\.target\[0\]: point \(5000\.0, 200\.0\) lies"):
        sk.validate(s, SHAPE)


# -- the constraints and the field --------------------------------------------------------------


def test_a_pin_is_one_sample_the_field_reproduces():
    from rgbnwarp.field import HBRBFField

    src, tgt = np.array([230.0, 185.0]), np.array([244.0, 178.0])
    still = np.array([270.0, 200.0])  # where the bump alone moves the picture 2.3 px
    step = Step(_circle(), _bump(), pins=[Pin(src, tgt), Pin(still, still)])
    base = cv.build_constraints(Step(_circle(), _bump()), SHAPE)
    cons = cv.build_constraints(step, SHAPE)
    assert len(cons.points) == len(base.points) + 2 and list(cons.kinds[-2:]) == ["pin", "pin"]
    np.testing.assert_array_equal(cons.points[-2:], [tgt, still])
    np.testing.assert_array_equal(cons.sources[-2:], [src, still])
    np.testing.assert_array_equal(cons.curves.pins, [[tgt, src], [still, still]])
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed)
    w = np.vstack([tgt, still]) + fld(np.vstack([tgt, still]))
    np.testing.assert_allclose(w, [src, still], atol=1e-6)  # W(target) = source; the still pin stays
    # without the pins the field moves both points elsewhere
    free = HBRBFField.fit(base.points, base.displacements, base.fixed)
    w0 = np.vstack([tgt, still]) + free(np.vstack([tgt, still]))
    assert np.hypot(*(w0[0] - src)) > 3.0 and np.hypot(*(w0[1] - still)) > 1.0
    assert "1 pin(s)" not in cv.summarize(Sketch([Step(_circle(), _bump())]), SHAPE)
    assert "2 pin(s)" in cv.summarize(Sketch([step]), SHAPE)


def test_pins_outside_the_roi_or_the_deformed_region_are_refused_by_name():
    with pytest.raises(CurveError, match=r"steps\[0\]\.pins\[0\]: its source \(20\.0, 20\.0\) lies outside the ROI"):
        cv.build_constraints(Step(_circle(), _bump(), pins=[Pin([20.0, 20.0], [200.0, 200.0])]), SHAPE)
    with pytest.raises(CurveError, match=r"steps\[0\]\.pins\[0\]: its target \(380\.0, 200\.0\) lies outside "
                                         r"the deformed region \(inside L and the fixed arc\); move it inside"):
        cv.build_constraints(Step(_circle(), _bump(), pins=[Pin([200.0, 200.0], [380.0, 200.0])]), SHAPE)


def test_a_pin_on_a_moving_curve_is_a_close_sheet_named_as_a_pin():
    # a pin dragged onto L from deep inside: beside L's samples, which read from the ROI
    on_l = _bump()[30]
    pin = Pin(C + 0.5 * (on_l - C), C + 0.998 * (on_l - C))
    with pytest.raises(CurveError, match=r"close sheets: a boundary sample at .* and a pin sample at .* px apart "
                                         r"but move .* px differently; keep pins at least .* px from L"):
        cv.build_constraints(Step(_circle(), _bump(), pins=[pin]), SHAPE)


def test_the_end_of_L_off_the_roi_is_named_as_drawn_even_when_L_is_turned_round():
    L = _bump()
    far = C + (L[-1] - C) * 1.25  # the drawn last point, off the ROI
    bad = np.vstack([L[:-1], far])
    for drawn, name, point in ((bad, "end", far), (bad[::-1], "start", far)):
        with pytest.raises(CurveError) as info:
            cv.build_constraints(Step(_circle(), drawn), SHAPE)
        text = str(info.value)
        assert f"the {name} of L ({point[0]:.1f}, {point[1]:.1f}) is" in text, text
        assert f"so that it {name}s on the ROI" in text


# -- the pipeline and the command line ------------------------------------------------------------


@pytest.fixture(scope="module")
def scene():
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    rgbn, _ = render_scene((120, 160))
    return rgbn, demo_sketch((120, 160))


def test_the_sketchs_new_light_relights_and_light_overrides_it(scene):
    from rgbnwarp.warp.run import warp

    rgbn, drawing = scene
    d = np.array([-0.5, 0.2, 0.8])
    lit = Sketch(drawing.steps, drawing.light, new_light=d)
    a = warp(rgbn, lit, fill="ns")
    b = warp(rgbn, drawing, fill="ns", light=tuple(d))
    assert a.report["mode"] == "global" and a.report["new_light_from"] == "sketch"
    assert b.report["new_light_from"] == "options"
    np.testing.assert_allclose(a.new_lighting.direction, d / np.linalg.norm(d), atol=1e-12)
    np.testing.assert_array_equal(a.result, b.result)  # the same as giving it as light=
    c = warp(rgbn, lit, fill="ns", light=(30.0, 45.0))  # an explicit light wins
    assert c.report["new_light_from"] == "options" and c.new_lighting.azimuth_elevation[0] == pytest.approx(30.0)
    assert warp(rgbn, drawing, fill="ns").report["new_light_from"] is None
    with pytest.warns(RGBNWarpWarning, match=r"the sketch's new_light is not used: a colour-only warp"):
        out = warp(rgbn, lit, fill="ns", relight=False)
    assert out.report["mode"] == "color"


def test_a_pin_changes_the_warp_where_it_is_and_the_picture_follows_it(scene):
    from rgbnwarp.warp.run import warp

    rgbn, drawing = scene
    step = drawing.steps[0]
    src = np.array([100.0, 40.0])  # inside the demo's ROI, above its skeleton
    assert cv.build_constraints(step, (120, 160)).target_region[40, 100]
    plain = warp(rgbn, drawing, fill="ns")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        moved = warp(rgbn, Sketch([Step(step.roi, step.target, step.skeletons, step.split_points, step.fixed,
                                        [Pin(src, src + [2.0, 0.0])])], drawing.light), fill="ns")
    assert moved.report["n_values"] == plain.report["n_values"] + 1
    assert not np.array_equal(moved.result, plain.result)


def test_warp_sketch_with_a_new_light_and_pins_and_light_overrides_it(tmp_path, capsys):
    from rgbnwarp.apps.cli import main
    from rgbnwarp.apps.demo import run_demo

    run_demo(tmp_path / "d")
    d = tmp_path / "d"
    drawing = sk.load(d / "sketch.json")
    step = drawing.steps[0]
    drawing = Sketch([Step(step.roi, step.target, step.skeletons, step.split_points, step.fixed,
                           [Pin([175.0, 150.0], [178.0, 150.0])])], drawing.light, new_light=[-0.6, 0.3, 0.74])
    sk.save(drawing, tmp_path / "lit.json")
    common = ["warp", "--albedo", str(d / "input_albedo.png"), "--normals", str(d / "input_normals.png"),
              "--shaded", str(d / "input_shaded.png"), "--mask", str(d / "input_mask.png"),
              "--sketch", str(tmp_path / "lit.json")]
    assert main(common + ["--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "(global mode)" in out and "new light: azimuth" in out and "the sketch's new_light" in out
    report = json.loads((tmp_path / "a" / "report.json").read_text())
    assert report["new_light_from"] == "sketch"
    np.testing.assert_allclose(report["new_lighting"]["direction"],
                               np.array([-0.6, 0.3, 0.74]) / np.linalg.norm([-0.6, 0.3, 0.74]), atol=1e-9)
    assert main(common + ["--out", str(tmp_path / "b"), "--light", "30,45"]) == 0
    capsys.readouterr()
    report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert report["new_light_from"] == "options"
    np.testing.assert_allclose(report["new_lighting"]["direction"][2], np.sin(np.radians(45)), atol=1e-9)


def test_a_tiny_closed_L_the_pen_left_is_refused_at_once_as_a_squeeze():
    # the editor's old 6-px stroke: a 4-point L whose ends are 2 px apart, away from the ROI, is a
    # closed L; the whole ROI squeezed onto it gave millions of sample pairs to check one by one
    stub = np.array([[200.0, 200.0], [200.7, 200.0], [201.3, 200.0], [202.0, 200.0]])
    step = Step(_circle(), stub)
    assert cv.target_is_closed(step)
    with pytest.raises(CurveError, match=r"close sheets: .*a long stretch of the ROI is squeezed onto a short "
                                         r"piece of L"):
        cv.build_constraints(step, SHAPE)
