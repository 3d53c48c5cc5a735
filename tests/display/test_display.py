"""Rich display (rgbnwarp.display): every picture is a valid PNG of bounded size, showing what it says."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from rgbnwarp import display as DP
from rgbnwarp.io.image import RGBNImage
from rgbnwarp.io.colour import linear_to_srgb8
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError, SketchError
from rgbnwarp.warp.options import light_direction
from rgbnwarp.warp.run import warp
from rgbnwarp.light import Lighting
from rgbnwarp.sketch import LightStrokes, Sketch, Step

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def decode(data):
    """(H, W, 3) uint8 RGB of PNG bytes; fails unless they are a valid 8-bit colour PNG."""
    assert isinstance(data, bytes) and data[:8] == PNG_MAGIC
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] <= DP.MAX_SIDE and img.shape[1] <= DP.MAX_SIDE
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene()
    sketch = demo_sketch()
    res = warp(rgbn, sketch, lighting=lighting, field_step=4)
    return rgbn, lighting, sketch, res


def panel(img, k, n):
    """Panel k (title strip cut off) of a strip of n panels of equal width."""
    w = (img.shape[1] - DP.pictures._GAP * (n - 1)) // n
    x0 = k * (w + DP.pictures._GAP)
    return img[DP.pictures._HEAD:, x0:x0 + w]


# -- WarpResult ----------------------------------------------------------------------------------


def test_warp_result_png_shows_input_colour_relit_and_residue(scene):
    rgbn, _, _, res = scene
    img = decode(res._repr_png_())
    h, w = rgbn.shape
    s = DP.PANEL_SIDE / max(h, w)
    ph, pw = round(h * s), round(w * s)
    assert img.shape == (ph + DP.pictures._HEAD, 4 * pw + 3 * DP.pictures._GAP, 3)
    # each panel is the area-averaged buffer, encoded as sRGB (to within rounding)
    for k, buf in enumerate([rgbn.shaded, res.color_warp, res.result]):
        want = linear_to_srgb8(cv2.resize(buf, (pw, ph), interpolation=cv2.INTER_AREA))
        got = panel(img, k, 4)[:ph, :pw]
        assert np.abs(got.astype(int) - want).max() <= 1, k
    # residue: 0.5 + 4 R, grey where the model explains the photo (off the ball, R = 0)
    res_panel = panel(img, 3, 4)
    assert np.all(res_panel[:6, :6] == 128)
    assert res.original is rgbn.shaded or np.shares_memory(res.original, rgbn.shaded)


def test_colour_only_result_shows_two_panels(scene):
    rgbn, _, sketch, _ = scene
    res = warp(rgbn.shaded, sketch, field_step=4)
    img = decode(res._repr_png_())
    h, w = rgbn.shape
    s = DP.PANEL_SIDE / max(h, w)
    assert img.shape[1] == 2 * round(w * s) + DP.pictures._GAP
    assert "colour" in res._repr_html_()


def test_result_without_input_and_large_results_stay_bounded():
    # a 3000 x 2000 picture: reduced before drawing, the PNG within MAX_SIDE
    h, w = 2000, 3000
    big = np.random.default_rng(1).random((h, w, 3), dtype=np.float32)
    res = dataclasses.replace(_fake_result(big), original=None)
    img = decode(res._repr_png_())
    assert img.shape[1] <= DP.MAX_SIDE and img.shape[0] <= DP.PANEL_SIDE + DP.pictures._HEAD
    assert img.shape[1] == 3 * DP.PANEL_SIDE + 2 * DP.pictures._GAP  # colour-only | relit | residue
    # png_bytes itself bounds whatever it is given
    out = decode(DP.png_bytes(np.zeros((50, 5000, 3), np.uint8)))
    assert out.shape == (10, 1024, 3)


def _fake_result(image):
    from rgbnwarp.warp.result import WarpResult

    h, w = image.shape[:2]
    n = np.zeros_like(image)
    n[..., 2] = 1
    return WarpResult(result=image, color_warp=image, warped_albedo=image, warped_normals=n,
                      residue=np.zeros_like(image), seam=np.zeros((h, w), np.float32),
                      uncovered=np.zeros((h, w), bool), known=np.ones((h, w), bool), original=image)


def test_warp_result_html_has_the_report_figures(scene):
    _, lighting, _, res = scene
    text = res._repr_html_()
    assert text.startswith("<div class='rgbnwarp-result'>") and "data:image/png;base64," in text
    import base64
    import re

    png = base64.b64decode(re.search(r"base64,([A-Za-z0-9+/=]+)'", text).group(1))
    decode(png)
    rep = res.report
    assert f"{rep['n_values']}, {rep['n_hermite']}" in text
    assert f"{rep['min_det']:.3g}" in text
    az, el = lighting.azimuth_elevation
    assert f"az {az:.1f}°, el {el:.1f}°" in text
    assert "relit" in text


def test_global_mode_panel_is_titled_with_the_new_light():
    rgbn, lighting = render_scene((60, 80))
    full = RGBNImage(np.full(rgbn.shaded.shape, 0.5, np.float32),
                     np.where(rgbn.mask[..., None], rgbn.normals, np.array([0, 0, 1], np.float32)),
                     rgbn.shaded)
    res = warp(full, demo_sketch((60, 80)), lighting=lighting, light=(120.0, 30.0))
    assert res.report["mode"] == "global"
    decode(res._repr_png_())
    assert "new light" in res._repr_html_()


# -- RGBNImage -----------------------------------------------------------------------------------


def test_rgbn_png_shows_its_three_buffers(scene):
    rgbn = scene[0]
    img = decode(rgbn._repr_png_())
    h, w = rgbn.shape
    s = DP.PANEL_SIDE / max(h, w)
    ph, pw = round(h * s), round(w * s)
    assert img.shape == (ph + DP.pictures._HEAD, 3 * pw + 2 * DP.pictures._GAP, 3)
    normals = panel(img, 2, 3)
    # normals as (n + 1) / 2, black where unknown: the ball's centre faces the viewer
    cy, cx = int(122 * s), int(140 * s)
    assert np.abs(normals[cy, cx].astype(int) - [128, 128, 255]).max() <= 12
    assert np.all(normals[2, 2] == 0)


def test_plain_picture_shows_one_panel():
    img = decode(RGBNImage(None, None, np.full((30, 40, 3), 0.2, np.float32))._repr_png_())
    # small pictures are enlarged by a whole factor, pixels kept square
    assert img.shape[0] == DP.pictures._HEAD + 30 * (DP.PANEL_SIDE // 40)
    assert np.all(img[DP.pictures._HEAD + 3, 3] == linear_to_srgb8(np.full((1, 1, 3), 0.2, np.float32))[0, 0])


def test_hdr_buffers_are_exposed_to_fit():
    shaded = np.full((20, 20, 3), 5.0, np.float32)
    shaded[0, 0] = 50.0
    img = decode(RGBNImage(None, None, shaded)._repr_png_())
    # the 99.5th percentile (5.0) becomes white, not everything
    assert img[DP.pictures._HEAD + 20, 20].min() == 255


# -- Sketch --------------------------------------------------------------------------------------


def test_sketch_show_draws_the_curves_over_the_picture(scene):
    rgbn, _, sketch, _ = scene
    pic = sketch.show(rgbn)
    img = decode(pic._repr_png_())
    assert img.shape == (480, 640, 3)  # 320 x 240 enlarged twice
    # the target curve L is drawn in the editor's colour (#39d0ff) along its points
    colour = np.array([0x39, 0xD0, 0xFF])
    hits = 0
    for x, y in sketch.steps[0].target[::5]:
        px = img[int(round((y + 0.5) * 2 - 0.5)), int(round((x + 0.5) * 2 - 0.5))].astype(int)
        hits += np.abs(px - colour).max() <= 40
    assert hits >= 0.8 * len(sketch.steps[0].target[::5])
    # other image types: a uint8 picture (sRGB codes), a float array, a file, a WarpResult
    same = sketch.show(linear_to_srgb8(rgbn.shaded)).rgb
    assert np.abs(same.astype(int) - pic.rgb).max() <= 2
    assert sketch.show(rgbn.shaded).shape == pic.shape
    assert sketch.show(scene[3]).shape == pic.shape


def test_sketch_show_from_file_and_save(scene, tmp_path):
    rgbn, _, sketch, _ = scene
    path = tmp_path / "shaded.png"
    cv2.imwrite(str(path), cv2.cvtColor(linear_to_srgb8(rgbn.shaded), cv2.COLOR_RGB2BGR))
    pic = sketch.show(path)
    pic.save(tmp_path / "over.png")
    back = cv2.cvtColor(cv2.imread(str(tmp_path / "over.png")), cv2.COLOR_BGR2RGB)
    assert back.tobytes() == pic.rgb.tobytes()


def test_sketch_show_step_is_the_constraints_picture(scene):
    rgbn, _, sketch, _ = scene
    img = decode(sketch.show(rgbn, step=0)._repr_png_())
    assert img.shape[1] <= DP.SINGLE_SIDE
    with pytest.raises(InputError, match=r"step must be a step index in 0\.\.0, got 3"):
        sketch.show(rgbn, step=3)
    with pytest.raises(InputError, match="needs the picture; pass image="):
        sketch.show(step=0)


def test_sketch_displays_itself_on_a_canvas_holding_it():
    sk = Sketch(steps=[Step(roi=[[10, 10], [200, 10], [200, 120], [10, 120]],
                            target=[[200, 10], [260, 65], [200, 120]])],
                light=LightStrokes(highlight=[[[50, 50]]], midtone=[[[60, 60], [90, 60]]]))
    img = decode(sk._repr_png_())
    # canvas: 0..max + 16 px, enlarged twice (longer side 276 -> 552)
    assert img.shape == (2 * (120 + 16), 2 * (260 + 16), 3)
    assert decode(Sketch()._repr_png_()).shape == (640, 640, 3)


def test_sketch_show_refuses_what_does_not_fit(scene):
    rgbn = scene[0]
    far = Sketch(steps=[Step(roi=[[0, 0], [5000, 0], [5000, 10], [0, 10]], target=[[5000, 0], [5000, 10]])])
    with pytest.raises(SketchError, match="outside"):
        far.show(rgbn)
    with pytest.raises(InputError, match=r"image must be an \(H, W, 3\) picture"):
        demo_sketch().show(np.zeros((4, 4, 2)))


# -- Lighting ------------------------------------------------------------------------------------


def test_lighting_png_lights_the_sphere_where_the_model_says():
    # a sharp lobe that does not saturate, so the brightest pixel is the lobe's peak
    light = Lighting(ambient=[0.05] * 3, direction=light_direction(35, 50), intensity=0.5,
                     specular=0.4, shininess=300)
    img = decode(light._repr_png_())
    side = 256
    assert img.shape == (side + 40, side, 3)
    r, c = side / 2 - 6, (side - 1) / 2
    # the brightest point of the sphere is where its normal is the half vector
    sphere = img[:side].astype(int).sum(axis=2)
    y, x = np.mgrid[0:side, 0:side]
    h = light.half_vector
    hx, hy = c + r * h[0], c - r * h[1]
    far_from_mark = np.hypot(x - (c + r * light.direction[0]), y - (c - r * light.direction[1])) > 12
    inside = (np.hypot(x - c, y - c) < r - 2) & far_from_mark
    by, bx = np.unravel_index(np.argmax(np.where(inside, sphere, -1)), sphere.shape)
    assert np.hypot(bx - hx, by - hy) <= 3
    # the light's mark: yellow at the projected direction, up and to the right
    mx, my = int(round(c + r * light.direction[0])), int(round(c - r * light.direction[1]))
    assert mx > c and my < c
    assert np.abs(img[my, mx].astype(int) - [255, 230, 0]).max() <= 30


def test_light_behind_is_a_ring():
    light = Lighting(ambient=[0.1] * 3, direction=[0.6, 0.0, -0.8], intensity=1.0)
    img = decode(light._repr_png_())
    c, r = 127.5, 122
    mx, my = int(round(c + r * 0.6)), int(round(c))
    assert np.abs(img[my, mx + 6].astype(int) - [255, 230, 0]).max() <= 60  # the ring
    assert np.abs(img[my, mx].astype(int) - [255, 230, 0]).max() > 60  # hollow


# -- to_picture ----------------------------------------------------------------------------------


def test_to_picture_kinds_and_errors(scene):
    _, _, _, res = scene
    pic = DP.to_picture(res.result, res.warped_normals, res.residue, res.seam,
                        kind=["color", "normals", "residue", "mask"], titles=list("abcd"))
    img = decode(pic._repr_png_())
    assert img.shape[1] <= DP.MAX_SIDE
    one = DP.to_picture(np.ones((10, 10), bool), kind="mask")
    assert one.shape == (640, 640, 3) and np.all(one.rgb == 255)
    with pytest.raises(InputError, match="kind must be one of color, normals, residue, mask"):
        DP.to_picture(res.result, kind="depth")
    with pytest.raises(InputError, match=r"buffer 0: expected an \(H, W\) or \(H, W, 3\)"):
        DP.to_picture(np.zeros((3, 3, 5)))
    with pytest.raises(InputError, match="titles: give one per buffer"):
        DP.to_picture(res.result, titles=["a", "b"])


def test_sketch_show_on_a_large_picture_is_reduced_first():
    big = np.full((1500, 2000, 3), 0.25, np.float32)
    sk = Sketch(steps=[Step(roi=[[100, 100], [1900, 100], [1900, 1400], [100, 1400]],
                            target=[[1900, 100], [1950, 750], [1900, 1400]])])
    pic = sk.show(big)
    assert pic.shape == (480, 640, 3)
    # the backdrop is the reduced picture, darkened a little under the curves
    grey = int(linear_to_srgb8(np.full((1, 1, 3), 0.25, np.float32))[0, 0, 0])
    assert abs(int(pic.rgb[240, 10, 0]) - int(0.8 * grey)) <= 1
    # the ROI's left edge (x = 100) lands at (100 + 0.5) * 640 / 2000 - 0.5 = 31.7
    row = pic.rgb[240].astype(int)
    roi = np.array([0xFF, 0xD5, 0x4A])
    cols = np.flatnonzero(np.abs(row - roi).max(axis=1) <= 60)
    assert cols.size and abs(cols.min() - 31.7) <= 1.5
