"""An object turned in the picture against a real photo of it turned, and against a render of
it turned (benchmarks/turn.py).

DiLiGenT's photos i and j have lights turned about the view axis by t from each other, so
photo j turned by t is the truth of an edit that turns the object of photo i by t under its
own light: the relit warp must be much nearer to it than the colour-only warp, which turns
the shading with the object.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))


@pytest.fixture(scope="module")
def cat_turn(data_dir):
    import turn

    return turn, turn.run_case(turn.load_pair(data_dir / "cat", "010", "019"))


def test_the_pairs_lights_are_turned_copies_of_each_other(data_dir):
    import turn

    for obj, i, j in turn.CASES:
        li = np.loadtxt(data_dir / obj / "light_directions.txt")[int(i) - 1]
        lj = np.loadtxt(data_dir / obj / "light_directions.txt")[int(j) - 1]
        t, miss = turn.turn_angle(li, lj)
        assert miss < 0.6, (obj, i, j, miss)  # (the calibration's own error is about as large)
        assert 15.0 <= abs(t) <= 70.0


def test_the_sketch_turns_the_object_rigidly(cat_turn):
    turn, case = cat_turn
    f = case["calibrated"]
    assert f["min_det"] == pytest.approx(1.0, abs=1e-6)
    # the colour-only warp is the photo turned by OpenCV (bilinear both), over the compared pixels
    rgbn, res, where = case["rgbn"], f["res"], f["where"]
    _, M = turn.turn_step(rgbn.mask, case["turn"])
    h, w = rgbn.shape
    turned = cv2.warpAffine(rgbn.shaded, M, (w, h), flags=cv2.INTER_LINEAR)
    assert np.abs(res.color_warp - turned)[where].mean() < 2e-3 * case["white"]
    assert f["px"] > 30_000


@pytest.mark.parametrize("light", ["strokes", "calibrated"])
def test_the_relit_turn_is_much_nearer_the_real_photo_than_the_colour_warp(cat_turn, light):
    _, case = cat_turn
    f = case[light]
    # measured: strokes 0.0113 against 0.0438, calibrated 0.0169 against 0.0438 (of white)
    assert f["relit"] <= 0.5 * f["colour"], f
    assert f["relit"] <= 0.025, f


@pytest.mark.parametrize("name, at_most", [("figure", 0.15), ("pot", 0.4)])
def test_a_rendered_object_turned_is_relit_as_its_turned_render(name, at_most):
    """The same test on a rendered object (no data needed): its truth is rendered under the
    light turned back, then turned (measured ratios: figure 0.05, pot 0.17)."""
    import turn

    case = turn.run_case(turn.rendered_pair(name))
    assert case["miss"] < 1e-6
    for light in ("strokes", "calibrated"):
        f = case[light]
        assert f["min_det"] == pytest.approx(1.0, abs=1e-6)
        assert f["relit"] <= at_most * f["colour"], (light, f["relit"], f["colour"])
