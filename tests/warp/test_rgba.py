"""Pictures with an alpha channel (issue 27, docs/rgba.md): read, warped premultiplied, written RGBA.

A sprite here is the demo scene's object on a transparent background: its alpha is the
mask, softened over about a pixel at the rim, and the background's colours are what the
transparent pixels happen to hold.
"""

from __future__ import annotations

import json
import zipfile

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import warp as P
from rgbnwarp import sketch as S
from rgbnwarp.io.image import RGBNImage
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.io.result import LEGACY_NAMES, OUTPUT_NAMES, save_result

SHAPE = (120, 160)


def soft_alpha(mask):
    """The mask's coverage, softened at the rim (partial values on both sides of it)."""
    a = cv2.GaussianBlur(mask.astype(np.float32), (5, 5), 0.8)
    a = np.where(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0, 1.0, a)
    return np.clip(a, 0.0, 1.0).astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene(SHAPE)
    return rgbn, lighting, soft_alpha(rgbn.mask)


@pytest.fixture(scope="module")
def sketch():
    return demo_sketch(SHAPE)


@pytest.fixture(scope="module")
def sprite_run(scene, sketch):
    rgbn, lighting, alpha = scene
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=alpha)
    return sprite, P.warp(sprite, sketch, lighting=lighting)


def codes(path):
    """A PNG's codes, RGB(A) order."""
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return arr[:, :, [2, 1, 0, 3]] if arr.shape[2] == 4 else arr[:, :, ::-1]


# -- reading and writing -------------------------------------------------------------------


def rgba_picture(h=24, w=32):
    """A disc of colour on a transparent background with a soft rim."""
    yy, xx = np.mgrid[0:h, 0:w]
    d = np.hypot(xx - w / 2, yy - h / 2)
    alpha = np.clip(8.0 - d, 0.0, 1.0).astype(np.float32)
    rgb = np.stack([0.8 * np.ones((h, w)), xx / w, yy / h], axis=2).astype(np.float32)
    return np.concatenate([rgb, alpha[:, :, None]], axis=2)


FORMATS = [("png", B.ImageEncoding("uint8", "srgb", 4, ".png"), 1 / 255),
           ("png", B.ImageEncoding("uint16", "srgb", 4, ".png"), 1 / 65535),
           ("tif", B.ImageEncoding("uint8", "srgb", 4, ".tif"), 1 / 255),
           ("tif", B.ImageEncoding("uint16", "linear", 4, ".tif"), 1 / 65535),
           ("exr", None, 1e-7),
           ("npy", None, 0.0)]


@pytest.mark.parametrize("suffix, enc, tol", FORMATS,
                         ids=["png8", "png16", "tif8", "tif16", "exr", "npy"])
def test_rgba_round_trips_with_a_transparent_background(tmp_path, suffix, enc, tol):
    if suffix == "exr":
        pytest.importorskip("OpenEXR")
    pic = rgba_picture()
    path = tmp_path / f"sprite.{suffix}"
    B.write_image(path, pic, enc)
    rgbn = B.load_rgbn(None, None, path, colorspace=None if enc is None else enc.colorspace)
    assert rgbn.has_alpha and rgbn.encoding.channels == 4
    np.testing.assert_allclose(rgbn.alpha, pic[:, :, 3], atol=tol / 2 + 1e-7)
    assert rgbn.alpha[0, 0] == 0.0 and rgbn.alpha[12, 16] == 1.0
    # the mask of a sprite without one is where it is there at all
    np.testing.assert_array_equal(rgbn.mask, rgbn.alpha > 0)
    # the colour is straight (not multiplied by the alpha), as stored
    inside = pic[:, :, 3] > 0.5
    np.testing.assert_allclose(rgbn.shaded[inside], pic[:, :, :3][inside], atol=0.01 if tol else 0)
    # a warp of it writes RGBA files whose alpha is the warped one, with the report saying 4
    sk = S.Sketch(steps=[S.Step(roi=np.array([[10.0, 6], [22, 6], [22, 18], [10, 18]]),
                                target=np.array([[22.0, 6], [27, 12], [22, 18]]))])
    res = P.warp(rgbn, sk, fill="membrane")
    out = save_result(res, tmp_path / "out", float_arrays=True)
    got = codes(out["result.png"])
    assert got.shape[2] == 4 and codes(out["color_warp.png"]).shape[2] == 4
    top = 65535 if got.dtype == np.uint16 else 255
    # (the codes' rounding in float32: a code apart at most)
    assert np.abs(got[:, :, 3] - np.rint(np.clip(res.opacity, 0, 1) * top)).max() <= 1
    assert got[0, 0, 3] == 0  # the background stays transparent
    report = json.loads(out["report.json"].read_text())
    assert report["image"]["encoding"]["channels"] == 4 and report["image"]["alpha"] is True
    npy = np.load(out["result.npy"])
    assert npy.shape == SHAPE_OF(pic) + (4,)
    np.testing.assert_array_equal(npy[:, :, 3], res.opacity)
    # the bulge made the disc opaque where the background was transparent
    assert np.any((res.opacity > 0.99) & (pic[:, :, 3] == 0))


def SHAPE_OF(pic):
    return pic.shape[:2]


def test_grey_and_alpha_png_is_read_as_grey_with_alpha(tmp_path):
    pic = rgba_picture()
    grey = np.rint(pic[:, :, 1] * 255).astype(np.uint8)
    alpha = np.rint(pic[:, :, 3] * 255).astype(np.uint8)
    # a grey + alpha PNG (PNG colour type 4)
    B.write_png_bands(tmp_path / "ga.png", grey.shape, lambda r0, r1: np.stack([grey, alpha], 2)[r0:r1])
    rgbn = B.load_rgbn(None, None, tmp_path / "ga.png")
    assert rgbn.has_alpha
    np.testing.assert_allclose(rgbn.alpha, alpha / 255.0, atol=1e-6)


def test_bad_alpha_is_refused_naming_it(scene):
    rgbn, _, alpha = scene
    with pytest.raises(InputError, match=r"alpha: opacity must be finite and in \[0, 1\]"):
        RGBNImage(None, None, rgbn.shaded, alpha=alpha * 2)
    with pytest.raises(InputError, match=r"alpha has shape \(3, 3\) but the picture is 120x160"):
        RGBNImage(None, None, rgbn.shaded, alpha=np.ones((3, 3)))


def test_an_rgba_array_is_a_picture_with_alpha(scene):
    rgbn, _, alpha = scene
    img = RGBNImage(None, None, np.concatenate([rgbn.shaded, alpha[:, :, None]], axis=2))
    assert img.shaded.shape == SHAPE + (3,)
    np.testing.assert_array_equal(img.alpha, alpha)
    assert P.as_rgbn(np.concatenate([rgbn.shaded, alpha[:, :, None]], axis=2)).has_alpha


# -- the warp --------------------------------------------------------------------------------


def test_the_alpha_moves_with_the_shape(scene, sketch, sprite_run):
    rgbn, lighting, alpha = scene
    sprite, res = sprite_run
    assert res.opacity.shape == SHAPE and res.opacity.dtype == np.float32
    # on Λ the alpha is the input's carried by the field, exactly as the colour transport
    # carries a picture of it
    grey = np.repeat(alpha[:, :, None], 3, axis=2)
    moved = P.warp(grey, sketch, relight=False)
    on = (res.coverage == 1.0) & ~res.uncovered
    assert on.sum() > 500
    np.testing.assert_allclose(res.opacity[on], moved.result[:, :, 0][on], atol=1e-6)
    # the object went where the sketch put it: opaque where it was not, and Γ transparent
    # where the background was
    gained = (res.opacity > 0.99) & (alpha == 0)
    assert gained.sum() > 50
    # along the new outline the alpha falls with the coverage (never above it there)
    band = (res.coverage > 0) & (res.coverage < 1)
    assert band.any()
    assert np.all(res.opacity[band & (alpha == 0)] <= res.coverage[band & (alpha == 0)] + 1e-6)
    # the colour where nothing is seen is 0, not what the transparent pixels held
    assert np.all(res.result[res.opacity == 0] == 0)


def shrink_sketch():
    """The demo's ROI with its right arc pulled in toward the left: Γ is the strip it left."""
    st = demo_sketch(SHAPE).steps[0]
    arc = st.roi[:41].copy()
    arc[:, 0] = 87.0 + 0.55 * (arc[:, 0] - 87.0)
    return S.Sketch(steps=[S.Step(roi=st.roi.copy(), target=arc)], light=demo_sketch(SHAPE).light)


@pytest.mark.parametrize("relight", [True, False], ids=["relit", "colour"])
def test_gamma_is_transparent_where_the_background_was(scene, relight):
    rgbn, lighting, _ = scene
    hard = rgbn.mask.astype(np.float32)
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=hard)
    kw = {"lighting": lighting} if relight else {"relight": False}
    res = P.warp(sprite, shrink_sketch(), **kw)
    gamma = np.asarray(res.uncovered)
    assert gamma.sum() > 100
    # filled from the background, and the background is transparent: so is Γ (relit, the
    # mask keeps the object out of the fill; colour only, the object's pixels beside Ω feed
    # its ends a little, as they do its colours)
    if relight:
        assert res.opacity[gamma].max() == 0.0 and np.all(res.result[gamma] == 0)
    else:
        assert res.opacity[gamma].max() < 0.1 and np.median(res.opacity[gamma]) < 0.01
    # the object is still there, opaque, left of the new outline
    assert res.opacity[60, 60] == 1.0 and res.opacity[60, 112] < 0.01


def test_transparent_pixels_colour_does_not_bleed(scene, sketch, sprite_run):
    rgbn, lighting, alpha = scene
    _, res = sprite_run
    rng = np.random.default_rng(3)
    garbage = rng.uniform(0, 4, rgbn.shaded.shape).astype(np.float32)
    clear = alpha[:, :, None] == 0
    for mode in ("relit", "colour"):
        with_garbage = RGBNImage(rgbn.albedo, rgbn.normals, np.where(clear, garbage, rgbn.shaded),
                                 mask=rgbn.mask, alpha=alpha)
        with_zeros = RGBNImage(rgbn.albedo, rgbn.normals, np.where(clear, 0.0, rgbn.shaded),
                               mask=rgbn.mask, alpha=alpha)
        kw = {"lighting": lighting} if mode == "relit" else {"relight": False}
        a = P.warp(with_garbage, sketch, **kw)
        b = res if mode == "relit" else P.warp(with_zeros, sketch, **kw)
        for name in ("result", "color_warp", "opacity"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{mode} {name}")


def test_premultiplied_relight_equals_the_opaque_relight_where_alpha_is_1(scene, sketch, sprite_run):
    rgbn, lighting, alpha = scene
    _, res = sprite_run
    opaque = P.warp(rgbn, sketch, lighting=lighting)
    solid = res.opacity == 1.0
    assert solid.sum() > 3000
    np.testing.assert_allclose(res.result[solid], opaque.result[solid], rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.warped_albedo[solid], opaque.warped_albedo[solid], atol=1e-6)
    # and the global mode's new light too
    g = P.warp(RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=alpha), sketch,
               lighting=lighting, light=(-30.0, 40.0))
    g0 = P.warp(rgbn, sketch, lighting=lighting, light=(-30.0, 40.0))
    solid = g.opacity == 1.0
    np.testing.assert_allclose(g.result[solid], g0.result[solid], atol=1e-6)


def test_partial_alpha_is_straight_in_the_result(scene):
    """Where nothing moved, a half-transparent pixel keeps its straight colour and alpha."""
    rgbn, lighting, alpha = scene
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=alpha)
    res = P.warp(sprite, demo_sketch(SHAPE), lighting=lighting)
    b = res.report["box"]
    far = np.ones(SHAPE, bool)
    far[b["y"]:b["y"] + b["height"], b["x"]:b["x"] + b["width"]] = False
    part = far & (alpha > 0.05) & (alpha < 0.95)
    assert part.sum() > 20
    np.testing.assert_allclose(res.opacity[part], alpha[part], atol=0)
    np.testing.assert_allclose(res.color_warp[part], rgbn.shaded[part], rtol=1e-6, atol=1e-7)


def test_tiled_and_windowed_warps_give_the_same_rgba(scene, sketch, sprite_run, tmp_path):
    sprite, res = sprite_run
    _, lighting, _ = scene
    tiled = P.warp(sprite, sketch, lighting=lighting, tile=64)
    for name in ("result", "color_warp", "warped_albedo", "opacity"):
        np.testing.assert_array_equal(getattr(tiled, name), getattr(res, name), err_msg=name)
    # the files of a WindowedResult (written band by band) are those of its full arrays
    assert isinstance(res, P.WindowedResult)
    fresh = P.warp(sprite, sketch, lighting=lighting)
    written = save_result(fresh, tmp_path / "w")
    enc = B.ImageEncoding(sprite.encoding.dtype, sprite.encoding.colorspace, 4, ".png")
    full = B.image_codes(tmp_path / "x.png", np.concatenate([res.result, res.opacity[:, :, None]], 2), enc)
    np.testing.assert_array_equal(codes(written["result.png"]), full)


def test_an_opaque_picture_writes_rgb_and_the_seam_is_seam_png(scene, sketch, tmp_path):
    rgbn, lighting, _ = scene
    res = P.warp(rgbn, sketch, lighting=lighting)
    assert res.opacity is None and not hasattr(res, "alpha")
    written = save_result(res, tmp_path / "o", float_arrays=True)
    assert "seam.png" in written and "seam.npy" in written
    assert not (tmp_path / "o" / "alpha.png").exists()
    assert codes(written["result.png"]).shape[2] == 3
    # alpha.png is only the old name of the seam mask: an earlier version's folder is replaced whole
    assert "seam.png" in OUTPUT_NAMES and "alpha.png" not in written and "alpha.png" in LEGACY_NAMES
    np.testing.assert_array_equal(cv2.imread(str(written["seam.png"]), cv2.IMREAD_UNCHANGED),
                                  B.mask_codes(res.seam))


# -- the front ends ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sprite_files(tmp_path_factory, scene, sketch):
    rgbn, lighting, alpha = scene
    folder = tmp_path_factory.mktemp("sprite")
    enc = B.ImageEncoding("uint8", "srgb", 4, ".png")
    B.write_image(folder / "shaded.png", np.concatenate([rgbn.shaded, alpha[:, :, None]], 2), enc)
    B.write_image(folder / "albedo.png", rgbn.albedo, B.ImageEncoding("uint8", "srgb", 3, ".png"))
    B.write_normals(folder / "normals.png", rgbn.normals)
    B.write_mask(folder / "mask.png", rgbn.mask)
    S.save(sketch, folder / "sketch.json")
    return folder


def test_cli_warp_of_an_rgba_sprite_writes_rgba(sprite_files, tmp_path, capsys):
    from rgbnwarp.apps.cli import main

    f = sprite_files
    out = tmp_path / "out"
    rc = main(["warp", "--albedo", str(f / "albedo.png"), "--normals", str(f / "normals.png"),
               "--shaded", str(f / "shaded.png"), "--mask", str(f / "mask.png"),
               "--sketch", str(f / "sketch.json"), "--out", str(out), "--layers", str(tmp_path / "l.ora")])
    assert rc in (0, None), capsys.readouterr().err
    names = sorted(p.name for p in out.iterdir())
    assert "seam.png" in names and "alpha.png" not in names
    res = codes(out / "result.png")
    assert res.shape == SHAPE + (4,) and res[0, 0, 3] == 0 and res[60, 80, 3] == 255
    assert codes(out / "warped_albedo.png").shape[2] == 4
    assert json.loads((out / "report.json").read_text())["image"]["encoding"]["channels"] == 4
    # the folder form finds the same files by name
    out2 = tmp_path / "out2"
    assert main(["warp", str(f), "--out", str(out2)]) in (0, None)
    np.testing.assert_array_equal(codes(out2 / "result.png"), res)


def ora_layer(path, name):
    with zipfile.ZipFile(path) as z:
        import xml.etree.ElementTree as ET

        stack = ET.fromstring(z.read("stack.xml"))
        src = [e.get("src") for e in stack.iter("layer") if e.get("name") == name][0]
        data = np.frombuffer(z.read(src), np.uint8)
    arr = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    return arr[:, :, [2, 1, 0, 3]]


def test_the_ora_layers_carry_the_pictures_alpha(sprite_run, tmp_path):
    from rgbnwarp.io.openraster import LAYER_NAMES, save_layers

    sprite, res = sprite_run
    path = save_layers(res, tmp_path / "s.ora")
    result = ora_layer(path, LAYER_NAMES["result"])
    top = 65535.0 if result.dtype == np.uint16 else 255.0  # (a float input: 16-bit layers)
    assert np.abs(result[:, :, 3] - np.rint(np.clip(res.opacity, 0, 1) * top)).max() <= 1
    assert result[0, 0, 3] == 0 and result[60, 60, 3] == top
    original = ora_layer(path, LAYER_NAMES["original"])
    assert np.abs(original[:, :, 3] - np.rint(sprite.alpha * top)).max() <= 1
    seam = ora_layer(path, LAYER_NAMES["seam"])
    assert np.abs(seam[:, :, 3] - np.rint(res.seam * top)).max() <= 1


def test_animate_frames_and_gif_keep_the_alpha(scene, sketch, tmp_path):
    from PIL import Image

    from rgbnwarp.apps.animate import animate, write_animation

    rgbn, lighting, alpha = scene
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=alpha)
    anim = animate(sprite, sketch, frames=3, lighting=lighting)
    assert all(f.shape == SHAPE + (4,) for f in anim.frames)
    np.testing.assert_array_equal(anim.frames[0][:, :, 3], alpha)
    np.testing.assert_array_equal(anim.frames[-1][:, :, 3], anim.final.opacity)
    gif = write_animation(tmp_path / "a.gif", anim.frames, fps=5)
    with Image.open(gif) as im:
        im.seek(2)
        last = np.asarray(im.convert("RGBA"))
    assert last[0, 0, 3] == 0 and last[60, 80, 3] == 255


def test_batch_frame_of_an_rgba_sprite_writes_rgba(sprite_files, tmp_path):
    from rgbnwarp.apps import batch as BT

    f = sprite_files
    frame = BT.Frame(index=0, name="s", albedo=str(f / "albedo.png"), normals=str(f / "normals.png"),
                     shaded=str(f / "shaded.png"), sketch=str(f / "sketch.json"), mask=str(f / "mask.png"),
                     where="row 1")
    done = BT.process_frame(frame, tmp_path / "b")
    assert done.status == "done", done.message
    got = codes(tmp_path / "b" / "s" / "result.png")
    assert got.shape[2] == 4 and got[0, 0, 3] == 0
    assert (tmp_path / "b" / "s" / "seam.png").exists()


def test_editor_export_of_an_rgba_sprite_is_rgba(sprite_files, tmp_path):
    from rgbnwarp.apps.server.session import EditorSession
    from rgbnwarp.apps.server.rendering import reduce_rgbn

    f = sprite_files
    session = EditorSession(sketch_path=tmp_path / "e" / "sketch.json")
    try:
        session.open_files(f / "shaded.png", f / "albedo.png", f / "normals.png", f / "mask.png")
        assert session.rgbn.has_alpha
        small, _ = reduce_rgbn(session.rgbn, 64)
        assert small.has_alpha and small.alpha.shape == small.shape
        sk = json.loads((f / "sketch.json").read_text())
        res, _ = session.compute(sk, kind="full")
        data, name, media = session.export(res.id, "result")
        arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert name == "result.png" and arr.shape == SHAPE + (4,) and arr[0, 0, 3] == 0
        seam, name, _ = session.export(res.id, "seam")
        assert name == "seam.png"
        preview, _ = session.compute(sk, kind="preview")
        assert preview.warp.opacity is not None
    finally:
        session.close()


def test_a_file_whose_alpha_is_out_of_range_is_refused_naming_it(tmp_path, capsys):
    from rgbnwarp.apps.cli import main

    pic = rgba_picture()
    pic[0, 0, 3] = 1.5
    np.save(tmp_path / "bad.npy", pic)
    with pytest.raises(InputError, match=r"shaded '.*bad\.npy' \(its alpha channel\): opacity must be "
                                         r"finite and in \[0, 1\]"):
        B.load_rgbn(None, None, tmp_path / "bad.npy")
    sk = S.Sketch(steps=[S.Step(roi=np.array([[10.0, 6], [22, 6], [22, 18], [10, 18]]),
                                target=np.array([[22.0, 6], [27, 12], [22, 18]]))])
    S.save(sk, tmp_path / "sk.json")
    rc = main(["warp", "--shaded", str(tmp_path / "bad.npy"), "--sketch", str(tmp_path / "sk.json"),
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "its alpha channel" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_the_editor_shows_a_sprite_over_a_checkerboard(sprite_files, tmp_path):
    from rgbnwarp.apps.server.session import EditorSession
    from rgbnwarp.apps.server.rendering import render_view

    f = sprite_files
    session = EditorSession(sketch_path=tmp_path / "e" / "sketch.json")
    try:
        session.open_files(f / "shaded.png", f / "albedo.png", f / "normals.png", f / "mask.png")
        res, _ = session.compute(json.loads((f / "sketch.json").read_text()), kind="full")
        pic = render_view(res, "result")
        assert pic.shape == SHAPE + (3,) and pic.dtype == np.uint8
        # transparent: the two greys of the board; opaque: the result's own colour
        assert len({tuple(pic[0, 0]), tuple(pic[0, 8])}) == 2
        np.testing.assert_array_equal(pic[60, 60], B.linear_to_srgb8(np.clip(res.warp.result[60:61, 60:61], 0, 1))[0, 0])
    finally:
        session.close()


def test_an_ora_layer_is_a_sprite_only_when_it_is_transparent_somewhere(tmp_path):
    from rgbnwarp.io.openraster import Layer, layer_sources, write_ora

    pic = rgba_picture()
    codes8 = B.image_codes(tmp_path / "x.png", pic, B.ImageEncoding("uint8", "srgb", 4, ".png"))
    opaque = codes8.copy()
    opaque[:, :, 3] = 255
    path = write_ora(tmp_path / "s.ora", pic.shape[:2],
                     [Layer("sprite", lambda r0, r1: codes8[r0:r1]),
                      Layer("solid", lambda r0, r1: opaque[r0:r1])])
    layers = {ly.name: ly for ly in layer_sources(path)}
    sprite = B.load_rgbn(None, None, layers["sprite"])
    assert sprite.has_alpha
    np.testing.assert_array_equal(sprite.alpha, codes8[:, :, 3] / np.float32(255))
    # every layer of an OpenRaster file is RGBA by the format: a fully opaque one is opaque
    assert not B.load_rgbn(None, None, layers["solid"]).has_alpha


def test_a_two_step_sketch_carries_the_alpha_through_both(scene):
    """The second step reads the first's warped alpha (a snapshot, as it reads the colours)."""
    rgbn, lighting, alpha = scene
    push, pull = demo_sketch(SHAPE), shrink_sketch()
    both = S.Sketch(steps=[pull.steps[0], push.steps[0]], light=push.light)
    sprite = RGBNImage(rgbn.albedo, rgbn.normals, rgbn.shaded, mask=rgbn.mask, alpha=alpha)
    res = P.warp(sprite, both, lighting=lighting)
    tiled = P.warp(sprite, both, lighting=lighting, tile=48)
    np.testing.assert_array_equal(res.opacity, tiled.opacity)
    np.testing.assert_array_equal(res.result, tiled.result)
    opaque = P.warp(rgbn, both, lighting=lighting)
    solid = res.opacity == 1.0
    np.testing.assert_allclose(res.result[solid], opaque.result[solid], atol=1e-6)
    # the second step's Λ carries the first step's alpha: as a picture of that alpha warped
    # by the second step alone
    first = P.warp(sprite, S.Sketch(steps=both.steps[:1], light=push.light), lighting=lighting)
    grey = np.repeat(np.asarray(first.opacity)[:, :, None], 3, axis=2)
    second = P.warp(grey, S.Sketch(steps=both.steps[1:]), relight=False)
    on = (res.coverage == 1.0) & ~np.asarray(res.uncovered)
    on &= np.asarray(second.coverage) == 1.0
    assert on.sum() > 500
    np.testing.assert_allclose(res.opacity[on], second.result[:, :, 0][on], atol=1e-6)
