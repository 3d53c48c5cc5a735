"""One set of warp options (pipeline.WarpOptions) for the library and every front end."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

from rgbnwarp import warp as P
from rgbnwarp.apps.cli_options import _flags_for_parameters
from rgbnwarp.apps.cli import build_parser, main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.warp.options import WarpOptions
from rgbnwarp.warp.run import warp

SHAPE = (120, 160)


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene(SHAPE)
    return rgbn, lighting, demo_sketch(SHAPE)


def test_defaults_and_normalised_values():
    o = WarpOptions()
    assert (o.relight, o.fill, o.light, o.field_step, o.tile) == (True, "membrane", None, None, None)
    assert o.outline == 2.0
    assert o.field_tol == 0.01 and o.exact_pixels == P.EXACT_PIXELS and o.curve_options == {}
    # a light given as (azimuth, elevation) or as a direction is stored as the unit direction
    np.testing.assert_allclose(WarpOptions(light=(90.0, 0.0)).light, (0.0, 1.0, 0.0), atol=1e-15)
    np.testing.assert_allclose(WarpOptions(light=(0, 3, 4)).light, (0.0, 0.6, 0.8))
    assert WarpOptions(spacing=4.0, density=2.0).curve_options == {"spacing": 4.0, "density": 2.0}
    with pytest.raises(Exception):
        WarpOptions().fill = "ns"  # frozen: one value for every stage of one warp


@pytest.mark.parametrize("changes, message", [
    (dict(fill="smear"), r"fill='smear': must be one of membrane, telea, ns, none"),
    (dict(relight="yes"), r"relight='yes': must be True or False"),
    (dict(light_method="magic"), r"light_method='magic': must be one of joint, paper"),
    (dict(field_step=2.5), r"field_step=2.5: must be a positive whole number or None"),
    (dict(field_tol=0), r"field_tol=0: must be a positive number"),
    (dict(exact_pixels=True), r"exact_pixels=True: must be a positive whole number"),
    (dict(seam_width=float("nan")), r"seam_width=nan: must be a positive number"),
    (dict(tile=-4), r"tile=-4: must be a positive whole number or None"),
    (dict(outline=-1.0), r"outline=-1.0: must be a number of pixels from 0 \(a hard outline\) to 16"),
    (dict(outline=True), r"outline=True: must be a number of pixels"),
    (dict(outline=float("inf")), r"outline=inf: must be a number of pixels"),
    (dict(light=(0.0, 95.0)), r"light=\(0.0, 95.0\): .*elevation one in \[-90, 90\]"),
    (dict(light="up"), r"light='up': must be \(azimuth, elevation\)"),
])
def test_bad_options_name_the_parameter(changes, message):
    with pytest.raises(InputError, match=message):
        WarpOptions(**changes)


def test_build_spreads_curve_options_and_refuses_unknown_keys():
    o = WarpOptions.build(WarpOptions(fill="ns"), relight=False, curve_options={"density": 2.0})
    assert (o.fill, o.relight, o.density) == ("ns", False, 2.0)
    assert WarpOptions.build(None) == WarpOptions()
    with pytest.raises(InputError, match=r"curve_options: unknown key\(s\) spacin; known: "):
        WarpOptions.build(None, curve_options={"spacin": 3})
    with pytest.raises(InputError, match=r"options: expected a rgbnwarp.warp.WarpOptions, got dict"):
        WarpOptions.build({"fill": "ns"})


def test_options_and_keywords_give_the_same_warp(scene):
    rgbn, lighting, sketch = scene
    opts = WarpOptions(fill="ns", field_step=2, seam_width=3.0, density=1.5)
    a = warp(rgbn, sketch, opts, lighting=lighting)
    b = warp(rgbn, sketch, lighting=lighting, fill="ns", field_step=2, seam_width=3.0,
             curve_options={"density": 1.5})
    for name in ("result", "color_warp", "seam", "uncovered", "warped_normals"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    # keywords apply over the options
    c = warp(rgbn, sketch, opts, lighting=lighting, fill="telea")
    assert c.report["fill"] == "telea"


def test_field_options_reach_the_field(scene):
    rgbn, lighting, sketch = scene
    exact = warp(rgbn, sketch, lighting=lighting, exact_pixels=10**9)
    coarse = warp(rgbn, sketch, lighting=lighting, exact_pixels=1, field_tol=1e-4)
    assert exact.report["steps"][0]["field_step"] == 1
    assert coarse.report["steps"][0]["field_step"] == P.auto_field_step(10**9)
    # the strict tolerance refines the lattice until it meets it
    assert coarse.report["steps"][0]["field_grid_max_error_px"] <= 1e-4
    assert np.abs(coarse.result - exact.result).max() < 1e-3


def test_every_warping_command_has_the_same_warp_flags():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")

    def flags(name):
        return {s for a in sub.choices[name]._actions for s in a.option_strings}

    want = {"--no-relight", "--lighting", "--fill", "--light", "--method", "--specular-color",
            "--field-step", "--field-tol", "--exact-pixels", "--seam-width", "--tile", "--density",
            "--spacing", "--fixed-spacing", "--snap-distance"}
    for name in ("warp", "batch", "animate"):
        assert want <= flags(name), (name, want - flags(name))
    assert {"--density", "--spacing", "--fixed-spacing", "--snap-distance"} <= flags("edit")


@pytest.mark.parametrize("message, cli", [
    ("fill='x': must be one of", "--fill 'x': must be one of"),
    ("out=results: exists and is not a folder", "--out results: exists and is not a folder"),
    ("leave scheduler= out to run locally", "leave --scheduler out to run locally"),
    ("or warp the colours only (relight=False)", "or warp the colours only (--no-relight)"),
    ("raise spacing (now 3 px) or lower density", "raise --spacing (now 3 px) or lower --density"),
    ("light_method='x': must be", "--method 'x': must be"),
    ("the light strokes; mask.png is missing", "the light strokes; mask.png is missing"),
])
def test_library_parameters_become_flags_on_the_command_line(message, cli):
    assert _flags_for_parameters(message) == cli


def test_a_bad_warp_option_is_a_one_line_error_naming_the_flag(tmp_path, capsys):
    from rgbnwarp import io as B
    from rgbnwarp import sketch as S

    rgbn, _ = render_scene(SHAPE)
    B.save_rgbn(rgbn, tmp_path)
    S.save(demo_sketch(SHAPE), tmp_path / "sketch.json")
    base = ["warp", "--albedo", str(tmp_path / "albedo.png"), "--normals", str(tmp_path / "normals.png"),
            "--shaded", str(tmp_path / "shaded.png"), "--mask", str(tmp_path / "mask.png"),
            "--sketch", str(tmp_path / "sketch.json"), "--out", str(tmp_path / "out")]
    for extra, want in ((["--field-tol", "-1"], "--field-tol -1.0: must be a positive number"),
                        (["--tile", "0"], "--tile 0: must be a positive whole number"),
                        (["--seam-width", "0"], "--seam-width 0.0: must be a positive number")):
        assert main(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"rgbnwarp: error: {want} or None" or err == f"rgbnwarp: error: {want}", err
        assert not (tmp_path / "out").exists()


def test_the_pipeline_examples_run():
    """The numpydoc Examples of the pipeline's public API, as doctests."""
    results = [doctest.testmod(m, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
               for m in (P.options, P.run, P.result, P.state, P.step)]
    assert sum(r.attempted for r in results) >= 5 and sum(r.failed for r in results) == 0


@pytest.mark.parametrize("module", ["rgbnwarp.constraints.build", "rgbnwarp._shared.polyline",
                                    "rgbnwarp.light.model", "rgbnwarp.transport.deform",
                                    "rgbnwarp.sketch._json", "rgbnwarp.field.hbrbf"])
def test_the_stages_examples_run(module):
    """The numpydoc Examples of each stage's public functions, as doctests."""
    import importlib

    result = doctest.testmod(importlib.import_module(module),
                             optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 2 and result.failed == 0
