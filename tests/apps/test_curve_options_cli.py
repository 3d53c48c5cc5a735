"""Curve options reach every front end, and errors name the flags on the command line (issue 11)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import build_parser, main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.apps.server.session import EditorSession, _curve_options
from rgbnwarp.sketch import Sketch, Step


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene()
    B.save_rgbn(rgbn, folder)
    step = demo_sketch().steps[0]
    # L starts short of the ROI, 7-9 px off it: past the default snapping distance (6 px here), within 10 px
    from rgbnwarp.constraints import project, resample

    dense = resample(step.target, 0.25)
    dist = project(step.roi, dense, closed=True)[0]
    target = dense[int(np.argmax(dist > 8.0)):]
    assert 7.0 < project(step.roi, target[:1], closed=True)[0][0] < 9.0
    S.save(Sketch([Step(step.roi, target, step.skeletons, step.split_points, step.fixed)]), folder / "far.json")
    return folder


def _warp_args(folder, out, *extra):
    return ["warp", "--albedo", str(folder / "albedo.png"), "--normals", str(folder / "normals.png"),
            "--shaded", str(folder / "shaded.png"), "--mask", str(folder / "mask.png"),
            "--sketch", str(folder / "far.json"), "--out", str(out),
            "--no-relight", *extra]


def test_check_and_warp_agree_on_the_snapping_distance(scene, tmp_path, capsys):
    # without the option both refuse, naming the flag (not the library's parameter)
    assert main(["sketch", "check", str(scene / "far.json")]) == 2
    err = capsys.readouterr().err
    assert "the start of L (" in err and "--snap-distance" in err and "snap_distance" not in err
    assert main(_warp_args(scene, tmp_path / "a")) == 2
    assert "raise --snap-distance" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()
    # with it, both accept the same file
    assert main(["sketch", "check", str(scene / "far.json"), "--snap-distance", "10"]) == 0
    out = capsys.readouterr().out
    assert "snap distance 10 px" in out
    assert main(_warp_args(scene, tmp_path / "b", "--snap-distance", "10")) == 0
    report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert report["n_values"] > 0


def test_density_doubles_the_value_samples(scene, tmp_path, capsys):
    assert main(_warp_args(scene, tmp_path / "a", "--snap-distance", "10")) == 0
    assert main(_warp_args(scene, tmp_path / "b", "--snap-distance", "10", "--density", "2")) == 0
    a = json.loads((tmp_path / "a" / "report.json").read_text())
    b = json.loads((tmp_path / "b" / "report.json").read_text())
    assert b["n_values"] - b["n_hermite"] > 1.8 * (a["n_values"] - a["n_hermite"])


@pytest.mark.parametrize("flags, message", [
    (["--spacing", "1e-4", "--snap-distance", "10"], r"raise --spacing .* and --fixed-spacing .* or lower --density"),
    (["--snap-distance", "1e9"], r"--snap-distance: 1e\+09 px is larger than the step itself"),
    (["--density", "0", "--snap-distance", "10"], r"--density: must be a number in \(0, 1000\]"),
])
def test_bad_curve_options_are_one_line_errors(scene, tmp_path, capsys, flags, message):
    import re

    assert main(_warp_args(scene, tmp_path / "o", *flags)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(message, err), err
    assert not (tmp_path / "o").exists()


def test_every_front_end_takes_the_curve_options():
    parser = build_parser()
    for argv in (["warp", "--sketch", "k", "--shaded", "s", "--out", "o"],
                 ["batch", "m.csv", "--out", "o"],
                 ["animate", "--sketch", "k", "--shaded", "s", "-o", "a.gif"],
                 ["edit"],
                 ["sketch", "show", "k", "-o", "x.png"]):
        args = parser.parse_args(argv + ["--snap-distance", "7", "--density", "1.5", "--spacing", "3"])
        assert (args.snap_distance, args.density, args.spacing) == (7.0, 1.5, 3.0)


def test_sketch_far_from_the_origin_without_its_picture(tmp_path, capsys):
    step = demo_sketch().steps[0]
    far = Sketch([Step(step.roi + 60000, step.target + 60000)])
    S.save(far, tmp_path / "far.json")
    assert main(["sketch", "check", str(tmp_path / "far.json")]) == 2
    err = capsys.readouterr().err
    assert "beyond a canvas of the pixel limit" in err and "(--image)" in err


def test_editor_preview_scales_pixel_options_but_not_density():
    opts = {"snap_distance": 10.0, "spacing": 4.0, "density": 2.0}
    assert _curve_options(opts, (0.25, 0.25)) == {"snap_distance": 2.5, "spacing": 1.0, "density": 2.0}
    from rgbnwarp.warp.options import WarpOptions

    assert EditorSession(options=WarpOptions(**opts)).options.curve_options == opts
