"""The sketch file (rgbnwarp.sketch): dataclasses, JSON round trip, validation, SVG import."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rgbnwarp import sketch as sk
from rgbnwarp.constraints import build_constraints
from rgbnwarp.errors import SketchError
from rgbnwarp.sketch import LightStrokes, Pin, Skeleton, Sketch, Step

DATA = Path(__file__).parents[1] / "data" / "sketch"


def _circle(n=40, r=50.0, c=(100.0, 100.0)):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[c[0] + r * np.cos(t), c[1] + r * np.sin(t)]


def _arc(n=20):
    t = np.linspace(-0.5, 0.5, n)
    bump = 1 + 0.3 * np.sin(np.pi * (t + 0.5))
    return np.c_[100 + 50 * np.cos(t) * bump, 100 + 50 * np.sin(t) * bump]


def _doc(**step):
    base = {"roi": _circle().tolist(), "target": _arc().tolist()}
    base.update(step)
    return {"format": "rgbnwarp.sketch", "version": 1, "steps": [base]}


def _problems(text):
    with pytest.raises(SketchError) as info:
        sk.loads(text if isinstance(text, str) else json.dumps(text))
    return info.value.problems


# -- round trip --------------------------------------------------------------------------

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


@st.composite
def sketches(draw):
    def curve(lo, hi):
        n = draw(st.integers(lo, hi))
        return np.array(draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n, unique=True)))

    steps = []
    for _ in range(draw(st.integers(0, 2))):
        roi = _circle(draw(st.integers(3, 12)), draw(st.floats(5, 500)))
        roi = roi + np.array(draw(st.tuples(finite, finite)))
        fixed = draw(st.one_of(st.sampled_from(["auto", "shorter", "longer"]), st.tuples(finite, finite)))
        skels = [Skeleton(curve(2, 5), curve(2, 5)) for _ in range(draw(st.integers(0, 2)))]
        split = curve(0, 3).reshape(-1, 2)
        pins = [Pin(*curve(2, 2)) for _ in range(draw(st.integers(0, 2)))]
        step = Step(roi, curve(2, 8), skels, split, fixed, pins)
        if sk.target_is_closed(step):  # arc choices need an open L
            step.fixed = "auto"
        steps.append(step)
    light = None
    if draw(st.booleans()) or not steps:
        light = LightStrokes(
            [curve(1, 4) for _ in range(draw(st.integers(1, 2)))],
            [curve(1, 4) for _ in range(draw(st.integers(0, 2)))],
            draw(st.floats(0.1, 20)),
        )
    new_light = np.array(draw(st.tuples(finite, finite, finite))) if draw(st.booleans()) else None
    if new_light is not None and np.linalg.norm(new_light) < 1e-6:
        new_light = None
    return Sketch(steps, light, new_light)


@settings(max_examples=40, deadline=None)
@given(sketches())
def test_round_trip_is_exact(s):
    text = sk.dumps(s)
    back = sk.loads(text)
    assert back == s
    assert sk.dumps(back) == text
    for step in back.steps:
        assert step.roi.dtype == np.float64 and step.roi.shape[1] == 2


def test_save_and_load(tmp_path):
    s = Sketch([Step(_circle(), _arc(), fixed=(1.5, 2.25))], LightStrokes([np.array([[1.0, 2.0]])], []))
    path = tmp_path / "s.json"
    sk.save(s, path)
    assert sk.load(path) == s
    assert json.loads(path.read_text())["steps"][0]["fixed"] == {"contains": [1.5, 2.25]}


def test_defaults_and_equality():
    a = Step(_circle().tolist(), _arc().tolist())
    assert a.fixed == "auto" and a.skeletons == [] and a.split_points.shape == (0, 2)
    assert a == Step(_circle(), _arc())
    assert a != Step(_circle(), _arc(), fixed="longer")
    assert Sketch([a]) != Sketch([a], LightStrokes())


def test_light_only_sketch_is_valid():
    s = sk.loads(json.dumps({"format": "rgbnwarp.sketch", "version": 1, "steps": [],
                             "light": {"highlight": [[[1, 2], [3, 4]]], "midtone": [[[5, 6]]]}}))
    assert s.steps == [] and len(s.light.highlight) == 1 and s.light.brush_radius == 2.0


def test_closed_target_detection():
    closed = np.vstack([_circle(30, 40), _circle(30, 40)[:1]])
    assert sk.target_is_closed(Step(_circle(), closed))
    assert not sk.target_is_closed(Step(_circle(), _arc()))
    assert sk.target_is_closed(Step(_circle(), _arc(), fixed="none"))


# -- problems, each pinned by its message ----------------------------------------------------


def test_every_problem_is_reported_at_once():
    doc = _doc(roi=[[0, 0], [1, 1]], colour="red", fixed="left")
    doc["version"] = 2
    doc["steps"][0]["skeletons"] = [{"source": [[1, 1], [2, 2]], "target": []}]
    doc["extra"] = 1
    probs = _problems(doc)
    joined = "\n".join(probs)
    assert "sketch: unknown key 'extra'" in joined
    assert "version: 2 is not supported; this rgbnwarp reads version 1" in joined
    assert "steps[0]: unknown key 'colour'" in joined
    # the step with a bad key is not parsed further, so fix one thing at a time there
    doc = _doc(roi=[[0, 0], [1, 1]], fixed="left")
    doc["steps"][0]["skeletons"] = [{"source": [[1, 1], [2, 2]], "target": []}]
    probs = _problems(doc)
    assert "steps[0].roi: needs at least 3 distinct points, got 2" in probs
    assert any(p.startswith("steps[0].fixed: unknown choice 'left'; use one of 'auto', 'shorter'") for p in probs)
    assert ("steps[0].skeletons[0]: has a source but no target; every skeleton needs a partner "
            "(draw its target or remove it)") in probs
    assert len(probs) == 3


@pytest.mark.parametrize(
    "doc, message",
    [
        ("{not json", r"not valid JSON \(Expecting property name enclosed in double quotes at line 1, column 2\)"),
        ({"format": "other", "version": 1, "steps": []}, r"format: expected 'rgbnwarp.sketch', got 'other'; is this a sketch file\?"),
        ({"format": "rgbnwarp.sketch", "version": 1, "steps": []}, r"sketch: has no steps and no light strokes"),
        ({"format": "rgbnwarp.sketch", "steps": []}, r"sketch: missing key 'version'"),
        (_doc(target=[[1, 2], [float("nan"), 3]]), r"steps\[0\]\.target\[1\]: is NaN or infinite; every coordinate must be a finite number"),
        (_doc(target=[]), r"steps\[0\]\.target: is empty; draw it or remove it"),
        (_doc(target=[[1, 2, 3]]), r"steps\[0\]\.target: must be a list of \[x, y\] number pairs"),
        (_doc(target=[[1, 2], [1, 2]]), r"steps\[0\]\.target: needs at least 2 distinct points, got 1"),
        (_doc(roi=[[0, 0], [10, 0], [20, 0]]), r"steps\[0\]\.roi: encloses no area; draw a closed loop"),
        (_doc(roi=[[10, 10], [30, 30], [30, 10], [10, 30]]),  # a figure 8: no net area
         r"steps\[0\]\.roi: crosses itself near \(20\.0, 20\.0\); redraw the ROI as a simple loop"),
        (_doc(roi=_circle(60)[:40].tolist()), r"steps\[0\]\.roi: is open \(its ends are \d+\.\d px apart\); close the loop"),
        (_doc(fixed={"contains": [1]}), r'steps\[0\]\.fixed: a point choice must be \{"contains": \[x, y\]\}'),
        (_doc(fixed=3), r'steps\[0\]\.fixed: must be a string or \{"contains": \[x, y\]\}'),
        (_doc(skeletons=[{"source": [], "target": [[1, 1], [2, 3]]}]), r"steps\[0\]\.skeletons\[0\]: has a target but no source"),
        (_doc(skeletons=[{"source": [[1, 1], [2, 3]], "target": [[1, 1], [2, 3]], "width": 3}]), r"steps\[0\]\.skeletons\[0\]: unknown key 'width'"),
        (_doc(split_points=[[1, float("inf")]]), r"steps\[0\]\.split_points\[0\]: is NaN or infinite"),
        ({"format": "rgbnwarp.sketch", "version": 1, "steps": [], "light": {"highlight": [[]], "midtone": []}},
         r"light\.highlight\[0\]: is empty; draw it or remove it"),
        ({"format": "rgbnwarp.sketch", "version": 1, "steps": [], "light": {"highlight": [[[1, 1]]], "brush_radius": -1}},
         r"light\.brush_radius: must be a positive number of pixels, got -1\.0"),
        ({"format": "rgbnwarp.sketch", "version": 1, "steps": [], "light": {"highlights": []}},
         r"light: unknown key 'highlights'; allowed keys are highlight, midtone, brush_radius"),
        ([1, 2], r"sketch: the file must hold a JSON object"),
        ({"format": "rgbnwarp.sketch", "version": True, "steps": []}, r"version: True is not supported"),
    ],
)
def test_problem_messages(doc, message):
    text = doc if isinstance(doc, str) else json.dumps(doc)
    with pytest.raises(SketchError, match=message):
        sk.loads(text)


def test_closed_target_with_arc_choice():
    closed = np.vstack([_circle(30, 40), _circle(30, 40)[:1]])
    with pytest.raises(SketchError, match=r"steps\[0\]\.fixed: 'shorter' needs an open target curve L, but L is closed"):
        sk.validate(Sketch([Step(_circle(), closed, fixed="shorter")]))


def test_coordinates_far_outside_the_image():
    s = Sketch([Step(_circle() * 10, _arc())])
    sk.validate(s)  # fine without an image size
    with pytest.raises(SketchError, match=r"steps\[0\]\.roi\[\d+\]: point \(1000\.0, 1500\.0\) lies \d+ px outside the 300x200 image; coordinates must be image pixels"):
        sk.validate(s, (200, 300))
    # slightly outside (a ROI hugging the border) is fine
    sk.validate(Sketch([Step(_circle(r=110.0), _arc())]), (200, 300))


def test_load_names_the_file(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"format": "rgbnwarp.sketch", "version": 3, "steps": []}')
    with pytest.raises(SketchError, match=r"bad\.json: version: 3 is not supported; this rgbnwarp reads version 1"):
        sk.load(path)
    with pytest.raises(SketchError, match=r"missing\.json: no such sketch file; check the path"):
        sk.load(tmp_path / "missing.json")


def test_dumps_refuses_invalid_sketch():
    with pytest.raises(SketchError, match=r"steps\[0\]\.target\[0\]: is NaN"):
        sk.dumps(Sketch([Step(_circle(), [[np.nan, 1.0], [2.0, 3.0]])]))


def test_documented_example_loads_and_builds():
    import re

    text = (Path(__file__).parents[2] / "docs" / "formats.md").read_text(encoding="utf-8")
    section = text.split("## The sketch file (JSON, version 1)")[1].split("\n## ")[0]
    example = re.search(r"```json\n(.*?)```", section, re.S).group(1)
    s = sk.loads(example)
    wc = build_constraints(s.steps[0], (240, 320))
    assert len(wc.points) > 10 and len(wc.fixed) > 10 and len(wc.curves.splits) == 1


def test_fixed_point_given_as_ints():
    step = Step(_circle(), _arc(), fixed=(1, 2))
    assert step.fixed == (1.0, 2.0)
    sk.validate(Sketch([step]))


def test_bundled_example_is_valid():
    s = sk.load(DATA / "bulge.json")
    sk.validate(s, (240, 320))
    assert len(s.steps) == 1 and s.light is not None


# -- SVG import --------------------------------------------------------------------------------


def test_svg_with_transforms_and_beziers():
    s = sk.from_svg(DATA / "transformed.svg")
    step = s.steps[0]
    # the ROI: four cubic Beziers of a circle, radius 40 scaled by 2, centred at (160, 120)
    # in the drawing, which is pixel (159.5, 119.5) under the pixel-centre convention
    r = np.hypot(step.roi[:, 0] - 159.5, step.roi[:, 1] - 119.5)
    assert abs(r - 80).max() < 0.05
    assert np.hypot(*np.diff(step.roi, axis=0).T).max() <= 0.25 + 1e-9  # finely flattened
    # L: a cubic inside translate(10 0)
    assert np.allclose(step.target[0], [220.7836, 68.0769]) and np.allclose(step.target[-1], [220.7836, 170.9231])
    mid = step.target[np.argmax(step.target[:, 0])]
    assert mid[0] == pytest.approx(264.8218, abs=0.01)
    # split circles by id prefix, light strokes by group label and id prefix
    assert np.allclose(step.split_points, [[239.5, 119.5], [264.8218, 119.5]])
    assert len(s.light.highlight) == 2 and len(s.light.midtone) == 1
    assert np.allclose(s.light.highlight[0], [[139.5, 89.5], [149.5, 94.5], [159.5, 95.5]])
    assert np.allclose(s.light.midtone[0][[0, -1]], [[119.5, 149.5], [179.5, 159.5]])
    wc = build_constraints(step, (240, 320))
    assert len(wc.curves.splits) == 1 and not wc.curves.closed


def test_svg_image_size_scales_to_pixels():
    half = sk.from_svg(DATA / "transformed.svg").steps[0]
    double = sk.from_svg(DATA / "transformed.svg", image_size=(640, 480)).steps[0]
    for a, b in ((half.target, double.target), (half.roi, double.roi)):
        assert np.allclose((a[[0, -1]] + 0.5) * 2 - 0.5, b[[0, -1]])
        assert np.allclose((a.max(axis=0) + 0.5) * 2 - 0.5, b.max(axis=0), atol=1e-3)


def test_svg_closed_target_arcs_and_skeletons():
    s = sk.from_svg(DATA / "closed_arcs.svg", image_size=(600, 400))
    step = s.steps[0]
    assert sk.target_is_closed(step)
    # ellipse element: rx 80, ry 50 at (150, 100), scaled by 2
    x, y = (step.roi[:, 0] + 0.5) / 2 - 150, (step.roi[:, 1] + 0.5) / 2 - 100
    assert abs((x / 80) ** 2 + (y / 50) ** 2 - 1).max() < 1e-3
    # L: two elliptical arcs, radii 90 x 60
    x, y = (step.target[:, 0] + 0.5) / 2 - 150, (step.target[:, 1] + 0.5) / 2 - 100
    assert abs((x / 90) ** 2 + (y / 60) ** 2 - 1).max() < 1e-3
    assert np.allclose(step.skeletons[0].target, [[219.5, 189.5], [299.5, 179.5], [379.5, 189.5]])
    wc = build_constraints(step, (400, 600))
    assert wc.curves.closed and len(wc.fixed) == 0 and (wc.kinds == "skeleton").sum() > 0


def test_svg_own_name_beats_the_group_label(tmp_path):
    p = tmp_path / "g.svg"
    p.write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" '
        'width="100" height="100"><g inkscape:label="highlight strokes" id="layer1">'
        '<path id="target" d="M 50 10 L 95 50 L 50 90"/><path id="roi" d="M 50 10 L 60 50 L 50 90 L 40 50 Z"/>'
        '<path id="path9" d="M 45 50 L 55 50"/></g></svg>'
    )
    s = sk.from_svg(p)
    assert len(s.light.highlight) == 1 and len(s.steps) == 1
    assert np.allclose(s.steps[0].target[[0, -1]], [[49.5, 9.5], [49.5, 89.5]])


def test_svg_illustrator_layers(tmp_path):
    # Illustrator: layers are groups whose id is the layer name, duplicates get "_1_"
    p = tmp_path / "ai.svg"
    p.write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 100 100">'
        '<g id="roi_1_"><polygon points="50,10 90,50 50,90 10,50"/></g>'
        '<g id="target"><g><polyline points="50,10 95,50 50,90"/></g></g>'
        '<g id="highlight"><line x1="40" y1="40" x2="45" y2="42"/><line x1="30" y1="60" x2="35" y2="60"/></g>'
        '</svg>'
    )
    s = sk.from_svg(p)
    assert len(s.steps) == 1 and len(s.light.highlight) == 2
    assert np.allclose(s.steps[0].roi[:4], [[49.5, 9.5], [89.5, 49.5], [49.5, 89.5], [9.5, 49.5]])


def test_svg_problems(tmp_path):
    def svg(body):
        p = tmp_path / "d.svg"
        p.write_text(f'<svg xmlns="http://www.w3.org/2000/svg" width="100" height="100">{body}</svg>')
        return p

    with pytest.raises(SketchError, match=r"found no paths named roi, target, highlight… or midtone…"):
        sk.from_svg(svg('<path id="x" d="M 0 0 L 1 1"/>'))
    with pytest.raises(SketchError, match=r"target: expected one path named 'target', found 0 \(sub\)paths"):
        sk.from_svg(svg('<path id="roi" d="M 10 10 L 90 10 L 50 90 Z"/>'))
    with pytest.raises(SketchError, match=r"skeleton-target-2: expected one path, found 0"):
        sk.from_svg(svg('<path id="roi" d="M 10 10 L 90 10 L 50 90 Z"/><path id="target" d="M 10 10 L 50 0 L 90 10"/>'
                        '<path id="skeleton-source-2" d="M 40 30 L 60 30"/>'))
    with pytest.raises(SketchError, match=r"none\.svg: no such SVG file; check the path"):
        sk.from_svg(tmp_path / "none.svg")
    bad = tmp_path / "bad.svg"
    bad.write_text("<svg><path id='roi'")
    with pytest.raises(SketchError, match=r"bad\.svg: cannot parse the SVG \(ParseError"):
        sk.from_svg(bad)


def test_distinct_point_count_agrees_with_unique():
    from rgbnwarp.sketch.model import _has_distinct

    rng = np.random.default_rng(3)
    for _ in range(400):
        n = int(rng.integers(0, 7))
        pts = rng.integers(0, 3, (n, 2)).astype(np.float64)  # many repeats
        if rng.random() < 0.2:
            pts[rng.random(n) < 0.5] = -0.0 if rng.random() < 0.5 else 0.0  # -0 and 0 are one point
        distinct = len(np.unique(pts, axis=0))
        for k in range(0, 6):
            assert _has_distinct(pts, k) == (distinct >= k), (pts, k)
