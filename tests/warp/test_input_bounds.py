"""Bounded option values, the Python API's checks at the boundary, strict parsing (issue 26).

Every option of WarpOptions, of the curve processing and of the command line has a
bound (docs/limits.md), stated relative to the picture or the drawing where it is a
length, and checked before the work it would cost; errors name the parameter (the
command line maps it to its flag, one line, exit status 2). Arrays given to the library
are checked as the file readers check files; JSON keys given twice and SVG numbers that
are not numbers are refused; a grey photo with an RGB albedo and normals of any finite
length are handled; the editor relights by the pipeline's own rule.
"""

from __future__ import annotations

import json
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import warp as P
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import CurveError, InputError, LightingError, RGBNWarpWarning, SketchError
from rgbnwarp.light import Lighting
from rgbnwarp.warp.options import WarpOptions
from rgbnwarp.warp.run import warp

SHAPE = (64, 64)


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene(SHAPE)
    return rgbn, lighting, demo_sketch(SHAPE)


@pytest.fixture
def files(tmp_path, scene):
    rgbn, _, sketch = scene
    B.write_image(tmp_path / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_image(tmp_path / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(tmp_path / "normals.png", rgbn.normals)
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    S.save(sketch, tmp_path / "sketch.json")
    return tmp_path


def warp_args(folder, *extra):
    return ["warp", "--albedo", str(folder / "albedo.png"), "--normals", str(folder / "normals.png"),
            "--shaded", str(folder / "shaded.png"), "--mask", str(folder / "mask.png"), "--sketch",
            str(folder / "sketch.json"), "--out", str(folder / "out"), *extra]


def one_line_error(capsys, argv):
    """The command's status and its one stderr line (asserted to be the only one, no traceback)."""
    status = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("rgbnwarp: warning")
             and not ln.startswith("rgbnwarp: compiling") and not ln.startswith("rgbnwarp: note")]
    assert status == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- option values: bounded, named ---------------------------------------------------------------


@pytest.mark.parametrize("changes, message", [
    (dict(tile=1), r"tile=1: tiles must be at least 16 px a side"),
    (dict(density=2000), r"density: must be a number in \(0, 1000\] \(a factor on the default number of "
                         r"samples\), got 2000"),
    (dict(density=-1), r"density: must be a number in \(0, 1000\]"),
    (dict(spacing=0), r"spacing=0: must be a positive number or None"),
    (dict(fixed_spacing=float("inf")), r"fixed_spacing=inf: must be a positive number or None"),
    (dict(snap_distance="2"), r"snap_distance='2': must be a positive number or None"),
    (dict(light=(30, 40), light_color=(1e300, 1, 1)), r"light_color=\(1e\+300, 1, 1\): each factor must be "
                                                      r"at most 100"),
])
def test_options_without_the_picture_are_bounded_when_made(changes, message):
    with pytest.raises(InputError, match=message):
        WarpOptions(**changes)


@pytest.mark.parametrize("changes, message", [
    (dict(field_step=10**9), r"field_step=1000000000: is larger than the 64x64 picture; the lattice's step "
                             r"must be at most 64 px"),
    (dict(field_step=65), r"field_step=65: is larger than the 64x64 picture"),
    (dict(seam_width=1e9), r"seam_width=1e\+09: is wider than the 64x64 picture; the seam's fall-off must "
                           r"be at most 64 px"),
    (dict(tile=16), None),  # 16 tiles over 64 x 64: fine
])
def test_lengths_are_bounded_by_the_picture_before_any_work(scene, monkeypatch, changes, message):
    rgbn, lighting, sketch = scene
    if message is None:
        assert warp(rgbn, sketch, lighting=lighting, **changes).result.shape == SHAPE + (3,)
        return
    monkeypatch.setattr(P.run, "_step_geometry", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(InputError, match=message):
        warp(rgbn, sketch, lighting=lighting, **changes)
    # and from the header alone, before a command line's files are decoded
    with pytest.raises(InputError, match=message):
        P.check_warp_memory(SHAPE, sketch, WarpOptions(**changes))


def test_a_tile_that_cuts_a_photo_into_too_many_tiles_is_refused():
    sketch = demo_sketch((4000, 6000))
    with pytest.raises(InputError, match=r"tile=16: cuts the 6000x4000 picture into more than 16384 tiles; "
                                         r"use tiles of at least 39 px"):
        P.check_warp_memory((4000, 6000), sketch, WarpOptions(tile=16))
    P.check_warp_memory((4000, 6000), sketch, WarpOptions(tile=39, memory_limit="off"))


def test_a_wide_seam_costs_the_picture_not_the_square_of_its_width():
    """seam_mask counts its offsets before listing them: a seam as wide as the picture takes the
    distance transform (the same values) without making millions of offsets first."""
    from rgbnwarp.compose import seam_mask

    line = np.array([[10.0, 10.0], [50.0, 40.0]])
    wide = seam_mask((64, 64), [line], width=64.0)
    import cv2

    seeds = np.zeros((64, 64), np.uint8)
    cv2.polylines(seeds, [np.rint(line * 16).astype(np.int32).reshape(-1, 1, 2)], False, 255, 1,
                  cv2.LINE_8, 4)
    dist = cv2.distanceTransform(np.where(seeds > 0, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    # the same values to an ulp (OpenCV's transform may take another SIMD/thread path per call)
    np.testing.assert_allclose(wide, np.clip(1 - dist / np.float32(64.0), 0, 1).astype(np.float32),
                               rtol=0, atol=2e-7)
    assert seam_mask((4000, 6000), [line * 50], width=6000.0).shape == (4000, 6000)


@pytest.mark.parametrize("option", ["spacing", "fixed_spacing"])
def test_a_tiny_spacing_is_refused_by_the_sample_budget_before_sampling(scene, option):
    rgbn, lighting, sketch = scene
    with pytest.raises(CurveError, match=rf"steps\[0\]: the sampling asks for about \d+ samples \(at most "
                                         rf"4000\); raise spacing"):
        warp(rgbn, sketch, lighting=lighting, **{option: 1e-9})


@pytest.mark.parametrize("flags, words", [
    (["--spacing", "1e-9"], "the sampling asks for about"),
    (["--field-step", "1000000000"], "--field-step 1000000000: is larger than the 64x64 picture; the "
                                     "lattice's step must be at most 64 px"),
    (["--seam-width", "1e9"], "--seam-width 1e+09: is wider than the 64x64 picture"),
    (["--tile", "1"], "--tile 1: tiles must be at least 16 px a side"),
    (["--density", "5000"], "--density: must be a number in (0, 1000] (a factor on the default number of "
                            "samples), got 5000.0"),
    (["--light", "30,40", "--light-color", "1e300,1,1"], "--light-color '1e300,1,1': each factor must be at "
                                                          "most 100"),
])
def test_the_command_line_names_the_flag_in_one_line(files, capsys, flags, words):
    line = one_line_error(capsys, warp_args(files, *flags))
    assert words in line
    assert not (files / "out").exists()


def test_height_scale_is_bounded(files, capsys):
    from rgbnwarp.normals import estimate_normals

    rgbn, _ = render_scene(SHAPE)
    with pytest.raises(InputError, match=r"height_scale must be a number in \(0, 100\]"):
        estimate_normals(rgbn.shaded, rgbn.mask, height_scale=1e300)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warnings on the way either
        line = one_line_error(capsys, ["normals", "--shaded", str(files / "shaded.png"), "--mask",
                                       str(files / "mask.png"), "--height-scale", "1e300", "--out",
                                       str(files / "n")])
    assert "--height-scale must be a number in (0, 100]" in line


def test_local_workers_are_bounded():
    from rgbnwarp.apps.batch import dask_client, max_local_workers

    with pytest.raises(InputError, match=rf"workers=1000000: at most {max_local_workers()} worker processes"):
        with dask_client(1_000_000):
            pass


# -- sketch steps, JSON keys -----------------------------------------------------------------------


def test_sketch_steps_are_capped(scene):
    rgbn, lighting, sketch = scene
    many = S.Sketch([sketch.steps[0]] * (S.MAX_STEPS + 1), sketch.light)
    with pytest.raises(SketchError, match=rf"steps: the sketch has {S.MAX_STEPS + 1} warping steps, more "
                                          rf"than the {S.MAX_STEPS} one sketch may hold"):
        warp(rgbn, many, lighting=lighting)
    obj = json.loads(S.dumps(S.Sketch([sketch.steps[0]], sketch.light)))
    obj["steps"] *= 3000
    with pytest.raises(SketchError, match=r"k.json: steps: the sketch has 3000 warping steps"):
        S.loads(json.dumps(obj), source="k.json")
    S.validate(S.Sketch([sketch.steps[0]] * S.MAX_STEPS, sketch.light))  # the cap itself is fine


@pytest.mark.parametrize("text, key", [
    ('{"format": "rgbnwarp.sketch", "version": 1, "steps": [], "steps": []}', "steps"),
    ('{"format": "rgbnwarp.sketch", "version": 1, "light": {"midtone": [[[1, 2]]], "brush_radius": 2, '
     '"brush_radius": 9}}', "brush_radius"),
])
def test_a_key_given_twice_in_a_sketch_is_refused_by_name(text, key):
    with pytest.raises(SketchError, match=rf"k.json: the key '{key}' appears twice in one object"):
        S.loads(text, source="k.json")


def test_a_key_given_twice_in_a_lighting_file_or_manifest_is_refused(tmp_path, scene):
    _, lighting, _ = scene
    d = lighting.to_dict()
    text = json.dumps(d)[:-1] + ', "intensity": 5.0}'
    (tmp_path / "l.json").write_text(text)
    with pytest.raises(InputError, match=r"l.json: .*the key 'intensity' appears twice in one object"):
        Lighting.load(tmp_path / "l.json")
    from rgbnwarp.apps.batch import read_manifest

    (tmp_path / "m.json").write_text('{"frames": [{"albedo": "a.png", "albedo": "b.png", "normals": "n.png", '
                                     '"shaded": "s.png", "sketch": "k.json"}]}')
    with pytest.raises(InputError, match=r"m.json: .*the key 'albedo' appears twice in one object"):
        read_manifest(tmp_path / "m.json")


# -- SVG: bounded before the work, numbers that are numbers ---------------------------------------------


def svg(tmp_path, body, root=""):
    path = tmp_path / "d.svg"
    path.write_text('<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
                    f'width="100" height="100"{root}>{body}</svg>')
    return path


STEP = '<path id="roi" d="M 20 20 L 60 20 L 60 40 L 20 40 Z"/><path id="target" d="M 60 22 L 75 30 L 60 38"/>'


@pytest.mark.parametrize("root, body, words", [
    (' viewBox="0 0 NaN 240"', STEP, r"viewBox='0 0 NaN 240': must be four finite numbers"),
    (' viewBox="0 0 -5 240"', STEP, r"viewBox='0 0 -5 240'"),
    (' viewBox="0 0 100"', STEP, r"viewBox='0 0 100'"),
    ("", STEP + '<circle id="split1" cx="NaN" cy="30" r="1"/>', r"<circle id='split1'>: cx='NaN' is not a number"),
    ("", STEP + '<circle id="split1" cx="1e999" cy="30" r="1"/>', r"cx='1e999' is not a finite number"),
    ("", '<rect id="roi" x="20" y="20" width="abc" height="20"/>' + STEP[STEP.index('<path id="target"'):],
     r"<rect id='roi'>: width='abc' is not a number"),
    ("", STEP + '<path id="skeleton-source-' + "9" * 5000 + '" d="M 30 30 L 40 30"/>',
     r"skeleton-source-9{24}\.\.\.: a skeleton's number has 5000 digits \(at most 6\)"),
])
def test_svg_numbers_must_be_numbers(tmp_path, root, body, words):
    with pytest.raises(SketchError, match=r"d\.svg: .*" + words):
        S.from_svg(svg(tmp_path, body, root))


def test_svg_use_fan_out_is_refused_before_it_is_expanded(tmp_path, monkeypatch):
    import svgelements

    monkeypatch.setattr(svgelements.SVG, "parse", lambda *a, **k: pytest.fail("svgelements ran"))
    defs = '<defs><path id="g0" d="M 1 1 L 2 2"/>'
    for i in range(1, 8):
        defs += f'<g id="g{i}">' + f'<use xlink:href="#g{i - 1}"/>' * 10 + "</g>"
    with pytest.raises(SketchError, match=r"more than 50,000 elements once its <use> references are expanded"):
        S.from_svg(svg(tmp_path, STEP + defs + '</defs><use id="midtone" xlink:href="#g7"/>'))
    loop = '<g id="a"><use xlink:href="#b"/></g><g id="b"><use xlink:href="#a"/></g>'
    with pytest.raises(SketchError, match=r"a <use> refers \(through others\) to an element that holds it"):
        S.from_svg(svg(tmp_path, STEP + loop))


def test_svg_path_data_is_bounded_before_it_is_parsed(tmp_path, monkeypatch):
    import svgelements

    from rgbnwarp.sketch import _svg

    monkeypatch.setattr(svgelements.SVG, "parse", lambda *a, **k: pytest.fail("svgelements ran"))
    monkeypatch.setattr(_svg, "SVG_MAX_ATTRIBUTE_CHARS", 10_000)
    with pytest.raises(SketchError, match=r"<path id='roi'>: its d attribute holds 12,007 characters, over the "
                                          r"limit of 10,000"):
        S.from_svg(svg(tmp_path, '<path id="roi" d="M 0 0 ' + "L 1 1 " * 2000 + 'Z"/>'))
    monkeypatch.setattr(_svg, "SVG_MAX_ATTRIBUTE_CHARS", 10**7)
    monkeypatch.setattr(_svg, "SVG_MAX_PATH_NUMBERS", 1000)
    with pytest.raises(SketchError, match=r"the drawing's paths hold more than 1,000 numbers"):
        S.from_svg(svg(tmp_path, '<path id="roi" d="M 0 0 ' + "L 1 1 " * 600 + 'Z"/>'))


def test_an_ordinary_drawing_still_imports(tmp_path):
    sk = S.from_svg(svg(tmp_path, STEP + '<circle id="split1" cx="60" cy="30" r="1"/>', ' viewBox="0 0 100 100"'))
    np.testing.assert_allclose(sk.steps[0].split_points, [[59.5, 29.5]])


# -- the Python API checks what the readers check --------------------------------------------------------


def test_integer_arrays_are_refused_naming_the_conversion(scene):
    rgbn, lighting, sketch = scene
    codes = np.rint(B.linear_to_srgb(np.clip(rgbn.shaded, 0, 1)) * 255).astype(np.uint8)
    with pytest.raises(InputError, match=r"rgbn \(a plain picture\): is a uint8 array of integer codes; .*"
                                         r"srgb_to_linear\(arr / 255\)"):
        warp(codes, sketch)
    with pytest.raises(InputError, match=r"albedo: is a uint16 array of integer codes; .*arr / 65535"):
        B.RGBNImage(rgbn.albedo.astype(np.uint16), rgbn.normals, rgbn.shaded)
    with pytest.raises(InputError, match=r"normals: is a uint8 array .*arr / 255 \* 2 - 1"):
        B.load_rgbn(rgbn.albedo, (rgbn.normals * 127 + 128).astype(np.uint8), rgbn.shaded)
    with pytest.raises(InputError, match=r"shaded: is a bool array, which holds a mask"):
        B.RGBNImage(None, None, rgbn.shaded > 0.5)
    # the conversion the message names gives the picture back
    back = B.srgb_to_linear(codes / 255)
    assert np.abs(back - np.clip(rgbn.shaded, 0, 1)).max() < 0.01


@pytest.mark.parametrize("which, value", [("shaded", np.nan), ("shaded", np.inf), ("albedo", -np.inf)])
def test_non_finite_arrays_are_refused(scene, which, value):
    rgbn, lighting, sketch = scene
    buffers = {"albedo": rgbn.albedo.copy(), "normals": rgbn.normals, "shaded": rgbn.shaded.copy()}
    y, x = np.argwhere(rgbn.mask)[len(np.argwhere(rgbn.mask)) // 2]
    buffers[which][y, x, 1] = value
    with pytest.raises(InputError, match=rf"{which}: 1 pixel\(s\).* are NaN or infinite \(first at x={x}, y={y}\)"):
        B.RGBNImage(buffers["albedo"], buffers["normals"], buffers["shaded"], mask=rgbn.mask)
    if which == "shaded":
        with pytest.raises(InputError, match=r"NaN or infinite"):
            warp(buffers["shaded"], sketch)


def test_albedo_outside_the_mask_is_not_used_and_not_checked(scene):
    rgbn, _, _ = scene
    albedo = rgbn.albedo.copy()
    albedo[~rgbn.mask] = np.nan
    img = B.RGBNImage(albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask)
    assert np.isfinite(img.albedo).all()


def test_masks_follow_the_readers_rule_and_refuse_nan(scene, tmp_path):
    rgbn, _, _ = scene
    m = rgbn.mask.astype(np.float32)
    m[5, 7] = np.nan
    with pytest.raises(InputError, match=r"mask: 1 pixel\(s\) are NaN or infinite \(first at x=7, y=5\)"):
        B.RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=m)
    np.save(tmp_path / "m.npy", m)
    with pytest.raises(InputError, match=r"mask '.*m\.npy': 1 pixel\(s\) are NaN or infinite"):
        B.read_mask(tmp_path / "m.npy")
    soft = rgbn.mask * np.float32(0.3)  # a float mask: above one half is inside, as in a float file
    assert not B.RGBNImage(None, None, rgbn.shaded, mask=soft).mask.any()
    np.save(tmp_path / "soft.npy", soft)
    assert not B.read_mask(tmp_path / "soft.npy").any()


def test_a_nan_mask_file_is_named_not_blamed_on_a_stroke(files, capsys, tmp_path):
    m = B.read_mask(files / "mask.png").astype(np.float32)
    m[20, 20] = np.nan
    np.save(files / "nan_mask.npy", m)
    line = one_line_error(capsys, ["normals", "--shaded", str(files / "shaded.png"), "--mask",
                                   str(files / "nan_mask.npy"), "--out", str(tmp_path / "n")])
    assert "nan_mask.npy': 1 pixel(s) are NaN or infinite (first at x=20, y=20)" in line
    assert "stroke" not in line


@pytest.mark.parametrize("scale", [1e-20, 1e-30, 1e5])
def test_normals_of_any_finite_length_are_directions(scene, scale, tmp_path):
    rgbn, lighting, sketch = scene
    img = B.RGBNImage(rgbn.albedo, rgbn.normals * np.float32(scale), rgbn.shaded, mask=rgbn.mask)
    np.testing.assert_allclose(img.normals[rgbn.mask], rgbn.normals[rgbn.mask], atol=2e-7)
    np.save(tmp_path / "n.npy", rgbn.normals * np.float32(scale))
    with pytest.warns(RGBNWarpWarning, match="far from unit length"):  # said, and read all the same
        n, known, _ = B.read_normals(tmp_path / "n.npy")
    assert known[rgbn.mask].all()
    np.testing.assert_allclose(n[rgbn.mask], rgbn.normals[rgbn.mask], atol=2e-7)


def test_zero_and_nan_normals_are_told_apart(scene):
    rgbn, _, _ = scene
    n = rgbn.normals.copy()
    inside = np.argwhere(rgbn.mask)
    n[tuple(inside[0])] = 0.0
    n[tuple(inside[1])] = 0.0
    n[tuple(inside[2])] = np.nan
    with pytest.raises(InputError, match=r"normals: 2 pixels have zero normals and 1 have NaN or infinite "
                                         r"normals inside the mask \(the mask= array\) \(first at"):
        B.RGBNImage(rgbn.albedo, n, rgbn.shaded, mask=rgbn.mask)
    with pytest.raises(InputError, match=r"normals: 1 pixels have NaN or infinite normals and no mask was given"):
        B.RGBNImage(rgbn.albedo, np.where(np.isnan(n), np.nan, 1.0).astype(np.float32), rgbn.shaded)


def test_a_grey_photo_with_an_rgb_albedo_relights_like_the_colour_one(scene):
    rgbn, lighting, sketch = scene
    grey = rgbn.shaded @ np.array(B.LUMINANCE, np.float32)
    with pytest.warns(RGBNWarpWarning, match="has colour but the shaded photo is grey; its luminance is used"):
        img = B.RGBNImage(rgbn.albedo, rgbn.normals, grey, mask=rgbn.mask)
    colour = P.estimate_light(rgbn, sketch.light)
    got = P.estimate_light(img, sketch.light)
    angle = math.degrees(math.acos(min(1.0, float(np.dot(colour.direction, got.direction)))))
    assert angle < 1.0 and abs(got.intensity - colour.intensity) < 0.05 * colour.intensity
    assert angle < math.degrees(math.acos(float(np.dot(lighting.direction, got.direction)))) + 1.0
    res = warp(img, sketch)  # no "midtone stroke: shows no shading"
    assert res.report["mode"] == "relit"
    np.testing.assert_allclose(res.result[..., 0], res.result[..., 2], atol=1e-6)  # grey, like the photo


# -- one relighting rule for the editor and the pipeline ---------------------------------------------------


def test_midtone_strokes_alone_relight_in_the_editor_as_in_warp(tmp_path, scene):
    from rgbnwarp.apps.server import EditorSession

    rgbn, _, sketch = scene
    folder = tmp_path / "in"
    paths = B.save_rgbn(rgbn, folder)
    only_midtone = S.Sketch(sketch.steps, S.LightStrokes([], sketch.light.midtone, sketch.light.brush_radius))
    assert P.strokes_give_light(only_midtone.light) and not P.strokes_give_light(S.LightStrokes(sketch.light.highlight, []))
    session = EditorSession()
    try:
        session.open_files(paths["shaded"], paths["albedo"], paths["normals"], paths["mask"])
        obj = json.loads(S.dumps(only_midtone))
        assert obj["light"]["highlight"] == []
        res, _ = session.compute(obj, kind="full")
        cli = warp(session.rgbn, only_midtone)
    finally:
        session.close()
    assert res.report["mode"] == "relit" and cli.report["mode"] == "relit"
    assert np.abs(res.warp.result - cli.result).max() == 0.0
    colour = warp(session.rgbn, only_midtone, relight=False)
    assert np.abs(cli.result - colour.result).max() > 0.01  # relit, not the colours only
    with pytest.raises(LightingError, match="the sketch has highlight strokes but no midtone stroke"):
        warp(rgbn, S.Sketch(sketch.steps, S.LightStrokes(sketch.light.highlight, [])))
