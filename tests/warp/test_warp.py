"""The whole method end to end (rgbnwarp.warp, paper sections 3-7)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import naive
from demo_scenes import full_rgbn
from rgbnwarp import constraints as CV
from rgbnwarp import transport as D
from rgbnwarp import light as SH
from rgbnwarp.io.image import RGBNImage
from rgbnwarp.io.rgbn import load_rgbn
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError, LightingError
from rgbnwarp.warp.options import light_direction
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import LightStrokes, Sketch, Step


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene()
    return rgbn, lighting, demo_sketch()


@pytest.fixture(scope="module")
def demo_run(scene):
    rgbn, lighting, sketch = scene
    return warp(rgbn, sketch, lighting=lighting, fill="none")


def sample(img, pts):
    """Bilinear samples of img at (N, 2) pixel (x, y) points."""
    out, _ = D.warp_colors(img, pts.reshape(-1, 1, 2))
    return out[:, 0]


# -- identity -----------------------------------------------------------------------------------


def test_closed_target_drawn_on_the_roi_gives_back_the_input(scene):
    rgbn, lighting, sketch = scene
    roi = sketch.steps[0].roi
    step = Step(roi=roi, target=np.vstack([roi, roi[:1]]))
    res = warp(rgbn, Sketch(steps=[step], light=sketch.light), lighting=lighting)
    np.testing.assert_allclose(res.result, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.color_warp, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.warped_normals, rgbn.normals, atol=1e-6, rtol=0)
    assert res.report["steps"][0]["min_det"] == pytest.approx(1.0)


def test_open_target_drawn_on_the_moving_arc_gives_back_the_input(scene):
    # L made of the ROI's own vertices: the target boundary L ∪ fixed arc is the
    # ROI itself and is smoothed as one closed curve, so every sample reads from
    # where it sits and the field vanishes.
    rgbn, lighting, sketch = scene
    st = sketch.steps[0]
    step = Step(roi=st.roi, target=st.roi[:41].copy(), fixed=st.fixed)
    assert np.abs(CV.build_constraints(step, rgbn.shape).displacements).max() < 1e-9
    res = warp(rgbn, Sketch(steps=[step], light=sketch.light), lighting=lighting)
    np.testing.assert_allclose(res.result, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.color_warp, rgbn.shaded, atol=1e-6, rtol=0)
    np.testing.assert_allclose(res.warped_normals, rgbn.normals, atol=1e-6, rtol=0)


def test_relit_unwarped_buffers_plus_residue_reproduce_the_input(scene):
    rgbn, lighting, _ = scene
    relit = SH.shade(rgbn.albedo, rgbn.normals, lighting)
    residue = SH.residue(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting)
    np.testing.assert_allclose(relit + residue, rgbn.shaded, atol=1e-6, rtol=0)


# -- composition ------------------------------------------------------------------------------------


def test_outside_the_target_region_the_result_is_bit_identical(scene, demo_run):
    # (but for the soft band beyond L, where the warped picture's coverage falls to 0: no
    # farther from L than the rim and half a pixel's diagonal)
    from rgbnwarp.compose import RIM
    from rgbnwarp.compose.outline import polyline_distance

    # (its low frequencies, a contact shadow, reach REACH px as a gain)
    from rgbnwarp.compose import REACH

    rgbn, _, sketch = scene
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    band = (demo_run.coverage > 0) & ~cons.target_region
    dist = polyline_distance(cons.curves.target, rgbn.shape, reach=REACH + 1.0)[0]
    assert band.sum() > 100 and np.all(dist[band] < RIM + 0.71)
    outside = ~cons.target_region & (dist > REACH + 0.71)
    assert demo_run.result[outside].tobytes() == rgbn.shaded[outside].tobytes()
    assert demo_run.color_warp[outside].tobytes() == rgbn.shaded[outside].tobytes()
    changed = np.abs(demo_run.result - rgbn.shaded).max(axis=2) > 1e-3
    assert changed.sum() > 0.5 * cons.target_region.sum()


def test_no_seam_on_the_fixed_arc(scene):
    # Across the fixed arc Ω₁^b the field is C¹ with F = 0 and DF = 0 there, so
    # the warped height gradient g* = g(W)·DW meets the original one on the arc:
    # the deviation of the warped normals (and of the relit colour) from the
    # original grows from zero with the distance d into Λ. Measure it at
    # d = 1..5 px and extrapolate (quadratic fit) to the arc, d = 0. (The paper's rule,
    # depth="keep"; the scale model's join: tests/transport/test_depth.py.)
    rgbn, lighting, sketch = scene
    demo_run = warp(rgbn, sketch, lighting=lighting, fill="none", depth="keep")
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    arc = cons.curves.fixed_arc
    tangent = np.gradient(arc, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    probe = np.rint(arc + 3 * normal).astype(int)
    normal[~cons.target_region[probe[:, 1], probe[:, 0]]] *= -1  # point into Λ
    on_ball = rgbn.mask[np.rint(arc[:, 1]).astype(int), np.rint(arc[:, 0]).astype(int)]
    keep = on_ball & (np.arange(len(arc)) > 20) & (np.arange(len(arc)) < len(arc) - 20)
    arc, normal = arc[keep], normal[keep]
    assert len(arc) > 200
    dists = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    angle, colour = [], []
    for d in dists:
        q = arc + d * normal
        a, b = sample(demo_run.warped_normals, q), sample(rgbn.normals, q)
        cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        angle.append(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
        colour.append(np.abs(sample(demo_run.result, q) - sample(rgbn.shaded, q)).mean())
    _, slope, at_arc = np.polyfit(dists, angle, 2)
    assert abs(at_arc) < 0.05 and slope > 0.1, (at_arc, slope)  # continuous, and it does bend
    _, slope_c, at_arc_c = np.polyfit(dists, colour, 2)
    assert abs(at_arc_c) < 2e-4 and slope_c > 1e-4, (at_arc_c, slope_c)
    # outside Λ nothing changed at all (2 px out: no bilinear corner inside Λ)
    q = arc - 2 * normal
    assert np.abs(sample(demo_run.result, q) - sample(rgbn.shaded, q)).max() == 0


def test_seam_mask_lies_along_l(scene, demo_run):
    rgbn, _, sketch = scene
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    on_l = np.rint(cons.curves.target).astype(int)
    assert np.all(demo_run.seam[on_l[:, 1], on_l[:, 0]] > 0.4)
    fixed = np.rint(cons.curves.fixed_arc[5:-5]).astype(int)
    assert np.all(demo_run.seam[fixed[:, 1], fixed[:, 0]] == 0)


def test_relighting_differs_from_the_colour_warp_where_the_shape_changed(scene, demo_run):
    rgbn, lighting, sketch = scene
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    lam = cons.target_region & demo_run.known
    diff = np.abs(demo_run.result - demo_run.color_warp).max(axis=2)
    assert diff[lam].mean() > 0.01
    # the relit result is the warped buffers relit with the warped residue split (ratios of the
    # model's terms and an additive part), never negative; close to model + warped residue
    relit = SH.relight_split(demo_run.warped_albedo, demo_run.warped_normals, demo_run.residue_split,
                             lighting, known=demo_run.known)
    np.testing.assert_array_equal(relit[lam], demo_run.result[lam])
    assert demo_run.result[lam].min() >= 0
    model = SH.shade(demo_run.warped_albedo, demo_run.warped_normals, lighting)
    # (the ratios scale the residue with the model's terms where the normals turn: 0.0011 of
    # white in the median on the demo)
    assert np.median(np.abs(model + demo_run.residue - demo_run.result)[lam]) < 2e-3


def test_uncovered_region_is_reported_and_filled(scene):
    rgbn, lighting, sketch = scene
    st = sketch.steps[0]
    # shrink the right side instead of bulging it: L inside the ball
    c = np.array([140.0, 122.0])
    moving = st.roi[:41]
    target = c + (moving - c) * np.array([0.8, 1.0])
    target[0], target[-1] = moving[0], moving[-1]
    shrink = Sketch(steps=[Step(roi=st.roi, target=target, fixed=st.fixed)], light=sketch.light)
    res = warp(rgbn, shrink, lighting=lighting, fill="telea")
    res_none = warp(rgbn, shrink, lighting=lighting, fill="none")
    cons = CV.build_constraints(shrink.steps[0], rgbn.shape)
    gamma = cons.uncovered & ~cons.target_region
    assert gamma.sum() > 200
    # Γ, and the near field the object left just outside the ROI (refilled: the layer
    # carries it beyond L)
    from rgbnwarp.compose import REACH
    from rgbnwarp.compose.outline import polyline_distance

    assert np.all(res.uncovered[gamma])
    extra = res.uncovered & ~gamma
    to_arc = polyline_distance(cons.curves.moving_arc, rgbn.shape, reach=REACH + 1)[0]
    assert extra.sum() > 50 and not (extra & cons.source_region).any()
    assert np.all(to_arc[extra] <= REACH)
    assert not res.known[res.uncovered].any()
    to_l = polyline_distance(cons.curves.target, rgbn.shape, reach=REACH + 1)[0]
    untouched = ~cons.target_region & ~res.uncovered & (to_l > REACH + 0.71)
    assert res.result[untouched].tobytes() == rgbn.shaded[untouched].tobytes()
    kept = gamma & (to_l > REACH + 0.71)  # (the soft outline reaches into Γ)
    assert kept.sum() > 0.4 * gamma.sum()
    assert res_none.result[kept].tobytes() == rgbn.shaded[kept].tobytes()
    # the fill continues the backdrop rather than the ball's ghost
    backdrop = rgbn.shaded[~rgbn.mask].mean(axis=0)
    assert np.abs(res.result[gamma].mean(axis=0) - backdrop).max() < np.abs(
        rgbn.shaded[gamma].mean(axis=0) - backdrop).max()


def test_steps_run_in_order_on_the_previous_result(scene, demo_run):
    rgbn, lighting, sketch = scene
    roi = sketch.steps[0].roi
    identity = Step(roi=roi, target=np.vstack([roi, roi[:1]]))
    two = Sketch(steps=[sketch.steps[0], identity], light=sketch.light)
    res = warp(rgbn, two, lighting=lighting, fill="none")
    # the second step relights its region again: float32 rounding of shade + residue
    np.testing.assert_allclose(res.result, demo_run.result, atol=3e-6, rtol=0)
    assert len(res.report["steps"]) == 2


def test_coarse_field_grid_is_close_to_the_exact_one(scene, demo_run):
    rgbn, lighting, sketch = scene
    res = warp(rgbn, sketch, lighting=lighting, fill="none", field_step=4)
    step = res.report["steps"][0]
    assert step["field_step"] == 4 and 0 < step["field_grid_max_error_px"] < 0.05
    assert np.abs(res.result - demo_run.result).mean() < 1e-3


def test_report_contents(demo_run):
    rep = demo_run.report
    assert rep["mode"] == "relit"
    assert set(rep["lighting"]) >= {"ambient", "direction", "intensity", "specular", "shininess"}
    step = rep["steps"][0]
    assert step["n_hermite"] > 0 and step["n_values"] > step["n_hermite"]
    assert step["fit"]["max_value_residual_px"] < 1e-6
    assert step["folded_pixels"] == 0 and 0 < step["min_det"] < 1
    assert {"constraints", "fit", "field", "deform", "relight", "compose"} <= set(rep["seconds"])


# -- modes ----------------------------------------------------------------------------------------------


def test_colour_only_mode_for_a_plain_picture(scene, demo_run):
    rgbn, _, sketch = scene
    res = warp(rgbn.shaded, sketch, fill="none")
    assert res.report["mode"] == "color" and res.warped_normals is None and res.lighting is None
    np.testing.assert_array_equal(res.result, res.color_warp)
    np.testing.assert_array_equal(res.color_warp, demo_run.color_warp)
    res = warp(rgbn, sketch, relight=False, fill="none")
    assert res.report["mode"] == "color"
    np.testing.assert_array_equal(res.result, demo_run.color_warp)


def test_light_strokes_are_used_when_no_lighting_is_given(scene):
    rgbn, lighting, sketch = scene
    res = warp(rgbn, sketch, fill="none")
    angle = np.degrees(np.arccos(np.clip(np.dot(res.lighting.direction, lighting.direction), -1, 1)))
    assert angle < 5
    assert res.report["lighting"]["diagnostics"] is not None


def test_global_mode_relights_everything_under_a_new_light(scene):
    _, _, sketch = scene
    rgbn, lighting = full_rgbn()
    res = warp(rgbn, sketch, lighting=lighting, light=(150.0, 40.0), fill="none")
    assert res.report["mode"] == "global"
    new = res.new_lighting
    np.testing.assert_allclose(new.direction, light_direction(150, 40))
    assert new.specular == lighting.specular and new.shininess == lighting.shininess
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    # the soft band beyond L (coverage > 0) blends the warped layer's buffers over the object's
    # (tests/compose/test_object_band.py); beyond it nothing moved
    band = ~cons.target_region & (res.coverage > 0)
    assert 0 < band.sum() < 0.05 * (~cons.target_region).sum()
    out = ~cons.target_region & ~band
    # outside Λ and its band nothing moved: the split residue relit under the new light, carrying what the
    # light change keeps (the model's values up to that share of the residue), without the old
    # light's cast shadows and with the new one's (of the warped surface)
    split = SH.split_residue(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting, rgbn.mask)
    seen0 = SH.visibility(rgbn.normals, rgbn.mask, lighting.direction)
    gain = SH.direct_gain(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting, mask=rgbn.mask,
                          visibility=seen0, saturated=rgbn.saturated)
    assert res.report["direct_gain"] == list(gain)
    np.testing.assert_allclose(gain, (1.0, 0.0), atol=1e-3)  # the model's own render: no gain
    SH.unshadow_split(split, seen0, normals=rgbn.normals, direct_gain=gain)
    seen = SH.visibility(res.warped_normals, res.known, new.direction)
    assert (seen[out] < 0.5).sum() > 100  # the ball casts a shadow on the backdrop
    expect = SH.relight_split(rgbn.albedo, rgbn.normals, split, new,
                              carry=SH.light_change_carry(lighting, new), visibility=seen,
                              direct_gain=gain)
    np.testing.assert_array_equal(res.result[out], expect[out])
    lit = out & (seen == 1)
    np.testing.assert_allclose(res.result[lit], SH.shade(rgbn.albedo, rgbn.normals, new)[lit], atol=3e-3)
    assert np.abs(res.result - rgbn.shaded).max(axis=2)[out].mean() > 0.01
    assert res.result.min() >= 0


def test_global_mode_under_the_estimated_light_gives_the_relit_picture(scene, demo_run):
    """The editor's first frame once "new light" is ticked: the new light is the estimated one.
    The split relights the picture as it is, the interpolation defect included (a silhouette's
    pixels mix two surfaces: transport.carry_defect), so the picture is own mode's, bit for
    bit, untiled and tiled, with the estimated light's colour given as the new one, and with its
    direction rounded (the page's round trip: 1e-6 rad off, within SH.SAME_LIGHT_ANGLE)."""
    rgbn, lighting, sketch = scene
    d = lighting.direction
    same = (np.degrees(np.arctan2(d[1], d[0])), np.degrees(np.arcsin(d[2])))
    rounded = (same[0] + np.degrees(1e-6), same[1])
    assert lighting.color is None  # (white)
    for tile, color in ((None, None), (64, None), (None, (1.0, 1.0, 1.0))):
        res = warp(rgbn, sketch, lighting=lighting, light=same, light_color=color, fill="none", tile=tile)
        assert res.report["mode"] == "global"
        np.testing.assert_array_equal(res.result, demo_run.result)
    # (the rounded direction relights with itself: float32 rounding apart, the same picture)
    res = warp(rgbn, sketch, lighting=lighting, light=rounded, fill="none")
    np.testing.assert_allclose(res.result, demo_run.result, rtol=0, atol=2e-6)
    # a light moved (a hundredth of a degree) is a new one: the old light's shadows come out
    assert SH.light_change_carry(lighting, dataclasses.replace(
        lighting, direction=light_direction(same[0] + 0.01, same[1]))) < (1.0, 1.0)


def test_global_mode_on_a_masked_picture_relights_the_known_region_and_keeps_the_rest(scene):
    rgbn, lighting, sketch = scene
    assert not rgbn.mask.all()
    res = warp(rgbn, Sketch([], sketch.light), lighting=lighting, light=(150.0, 40.0), fill="none")
    assert res.report["mode"] == "global"
    outside = ~rgbn.mask
    np.testing.assert_array_equal(res.result[outside], rgbn.shaded[outside])
    assert np.abs(res.result - rgbn.shaded).max(axis=2)[rgbn.mask].mean() > 0.01
    assert res.result.min() >= 0


# -- errors ----------------------------------------------------------------------------------------------


def test_pipeline_errors(scene):
    rgbn, lighting, sketch = scene
    no_light = Sketch(steps=sketch.steps)
    with pytest.raises(LightingError, match=r"relighting needs the light, and the sketch has no light "
                                            r"strokes: draw a midtone stroke .*lighting=.*relight=False"):
        warp(rgbn, no_light)
    with pytest.raises(InputError, match=r"fill='smear': must be one of membrane, telea, ns, none"):
        warp(rgbn, sketch, lighting=lighting, fill="smear")
    with pytest.raises(InputError, match=r"field_step=0: must be a positive whole number or None"):
        warp(rgbn, sketch, lighting=lighting, field_step=0)
    with pytest.raises(InputError, match=r"field_tol=-1: must be a positive number"):
        warp(rgbn, sketch, lighting=lighting, field_tol=-1)
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'flil'"):
        warp(rgbn, sketch, lighting=lighting, flil="ns")
    with pytest.raises(InputError, match=r"the sketch has no warping steps"):
        warp(rgbn, Sketch(steps=[], light=sketch.light), lighting=lighting)
    with pytest.raises(InputError, match=r"light=\(0.0, 120.0\): azimuth must be a finite number of "
                                         r"degrees and elevation one in \[-90, 90\]"):
        warp(rgbn, sketch, lighting=lighting, light=(0.0, 120.0))
    with pytest.raises(InputError, match=r"light=\(0, 0, 0\): must be .* not all zero"):
        warp(rgbn, sketch, lighting=lighting, light=(0, 0, 0))
    with pytest.raises(InputError, match=r"rgbn must be an RGBNImage"):
        warp(np.zeros((4, 4)), sketch)


# -- real data -----------------------------------------------------------------------------------------------


def ball_sketch(mask, shaded, side=1.0, bulge_frac=0.35):
    """Bulge the ball's right (side=1) or left (side=-1) cap; strokes on the highlight and midtones."""
    rows, cols = np.nonzero(mask)
    cx, cy = cols.mean(), rows.mean()
    r = np.sqrt(mask.sum() / np.pi)
    a = np.radians(np.linspace(-60, 60, 31))
    sx = np.array([side, 1.0])
    c = np.array([cx, cy])
    moving = c + sx * np.stack([(r + 2) * np.cos(a), (r + 2) * np.sin(a)], axis=1)
    t = np.linspace(0, 1, 15)[1:-1, None]
    lo, hi, mid = moving[-1], moving[0], c + sx * [-0.1 * r, 0.0]
    fixed = (1 - t) ** 2 * lo + 2 * t * (1 - t) * mid + t ** 2 * hi
    bulge = (r + 2) + bulge_frac * r * np.cos(a * 1.5) ** 2
    target = c + sx * np.stack([bulge * np.cos(a), bulge * np.sin(a)], axis=1)
    grey = shaded.mean(axis=2) * mask
    pr, pc = np.unravel_index(np.argmax(grey), grey.shape)
    highlight = [np.array([[pc - 2.0, pr], [pc + 2.0, pr]])]

    def arc(rad, a0, a1):
        th = np.radians(np.linspace(a0, a1, 9))
        return c + sx * np.stack([rad * r * np.cos(th), rad * r * np.sin(th)], axis=1)

    midtone = [arc(0.7, 100, 150), arc(0.7, 210, 260), arc(0.45, 60, 100)]
    roi = np.vstack([moving, fixed])
    if side < 0:  # keep the drawing's orientation as on the right
        roi, target = roi[::-1], target[::-1]
    step = Step(roi=roi, target=target, fixed=tuple(float(v) for v in c + sx * [-0.3 * r, 0.0]))
    return Sketch(steps=[step], light=LightStrokes(highlight=highlight, midtone=midtone,
                                                   brush_radius=2.0))


def test_diligent_ball_end_to_end(data_dir):
    # ball_full16: the whole 16-bit frame, with room around the ball for the bulge;
    # photo 044's light comes from the left, (-0.61, -0.03, 0.79)
    d = data_dir / "ball_full16"
    rgbn = load_rgbn(d / "albedo_ls.npy", d / "normal_gt.npy", d / "044.png", d / "mask.png",
                     colorspace="linear")
    assert rgbn.encoding.dtype == "uint16"
    sketch = ball_sketch(rgbn.mask, rgbn.shaded, side=-1.0)
    res = warp(rgbn, sketch, fill="none")
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    lam = cons.target_region
    from rgbnwarp.compose import REACH
    from rgbnwarp.compose.outline import polyline_distance

    far = polyline_distance(cons.curves.target, rgbn.shape, reach=REACH + 1)[0] > REACH + 0.71
    keep = ~lam & far & ~res.uncovered  # (beyond the soft outline and the old near field)
    assert res.result[keep].tobytes() == rgbn.shaded[keep].tobytes()
    assert res.report["folded_pixels"] == 0
    # the light found from the strokes points to the left, like the photo's
    assert res.lighting.direction[0] < -0.3
    # the highlight goes where the warped normals face the half vector h ...
    h = res.lighting.half_vector
    ok = lam & res.known

    def peak(values):
        values = np.where(ok, values, -np.inf)
        return np.array(np.unravel_index(np.argmax(values), values.shape))

    want = peak(np.einsum("...i,i->...", res.warped_normals, h))
    # ... which is not where merely copying the normals along with the colours would put it
    st = res.report["steps"][0]["window"]
    from rgbnwarp.field import HBRBFField
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed)
    F, _ = fld.on_grid((st["height"], st["width"]), 1, origin=(st["x"], st["y"]))
    copied_w, _ = D.warp_masked(rgbn.normals, rgbn.mask,
                                D.identity_map(F.shape[:2], origin=(st["x"], st["y"])) + F)
    copied = np.zeros_like(res.warped_normals)
    copied[st["y"]:st["y"] + st["height"], st["x"]:st["x"] + st["width"]] = copied_w
    assert np.hypot(*(peak(np.einsum("...i,i->...", copied, h)) - want)) >= 2
    # the relit model's specular lobe peaks there, and the result is brighter there than
    # the colour warp
    diffuse = SH.Lighting(res.lighting.ambient, res.lighting.direction, res.lighting.intensity)
    spec = (SH.shade(res.warped_albedo, res.warped_normals, res.lighting)
            - SH.shade(res.warped_albedo, res.warped_normals, diffuse)).mean(axis=2)
    assert np.hypot(*(peak(spec) - want)) <= 1.0
    near = np.hypot(*(np.mgrid[0:rgbn.shape[0], 0:rgbn.shape[1]] - want[:, None, None])) <= 2
    assert res.result[near].mean() > res.color_warp[near].mean() + 0.02


# -- fast paths ------------------------------------------------------------------------------------


def test_tiled_field_evaluation_gives_the_same_pictures(scene):
    rgbn, lighting, sketch = scene
    want = warp(rgbn, sketch, lighting=lighting, fill="telea", field_step=4)
    got = warp(rgbn, sketch, lighting=lighting, fill="telea", field_step=4, tile=40)
    for name in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "uncovered", "known"):
        assert getattr(got, name).tobytes() == getattr(want, name).tobytes(), name
    window = got.report["steps"][0]["window"]
    assert max(window["width"], window["height"]) > 40  # more than one tile
    assert got.report["steps"][0]["field_tile"] == 40
    assert want.report["steps"][0]["field_tile"] is None
    colour = warp(rgbn.shaded, sketch, fill="none", field_step=1, tile=40)
    assert colour.result.tobytes() == warp(rgbn.shaded, sketch, fill="none",
                                           field_step=1).result.tobytes()
    with pytest.raises(InputError, match=r"tile=0: must be a positive whole number"):
        warp(rgbn, sketch, lighting=lighting, tile=0)


def test_residue_output_is_the_masked_residue_outside_the_target_region(scene, demo_run):
    rgbn, lighting, sketch = scene
    cons = CV.build_constraints(sketch.steps[0], rgbn.shape)
    out = ~cons.target_region
    want = np.where(rgbn.mask[..., None], SH.residue(rgbn.shaded, rgbn.albedo, rgbn.normals,
                                                     lighting), 0.0).astype(np.float32)
    assert demo_run.residue[out].tobytes() == want[out].tobytes()
    twin = naive.residue_masked_shading(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting)
    np.testing.assert_allclose(demo_run.residue[out], twin[out], atol=1e-6, rtol=0)
    assert demo_run.warped_albedo[out].tobytes() == rgbn.albedo[out].tobytes()
    assert demo_run.warped_normals[out].tobytes() == rgbn.normals[out].tobytes()
    np.testing.assert_array_equal(demo_run.known[out], rgbn.mask[out])


def test_the_default_field_grid_is_the_fields_coarse_step():
    from rgbnwarp.field import COARSE_STEP
    from rgbnwarp.warp.options import auto_field_step

    assert auto_field_step(40_000) == 1 and auto_field_step(40_001) == COARSE_STEP


def test_the_first_relit_state_is_copies_and_the_masked_residue(scene):
    """transport.start (light.relit_start, relit_init_kernel): one pass for the residue and
    every copy."""
    from rgbnwarp.transport import start as _relit_start

    rgbn, lighting, _ = scene
    src, out = _relit_start(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting)
    assert src.color is rgbn.shaded and src.result is rgbn.shaded and src.albedo is rgbn.albedo
    assert src.normals is rgbn.normals and src.known is rgbn.mask
    for name, want in (("color", rgbn.shaded), ("result", rgbn.shaded), ("albedo", rgbn.albedo),
                       ("normals", rgbn.normals), ("known", rgbn.mask), ("residue", src.residue)):
        got = getattr(out, name)
        assert got is not want and got.tobytes() == want.tobytes(), name
    model = np.where(rgbn.mask[..., None], SH.residue(rgbn.shaded, rgbn.albedo, rgbn.normals,
                                                      lighting), 0.0).astype(np.float32)
    assert src.residue.tobytes() == model.tobytes()
    assert np.count_nonzero(src.residue[~rgbn.mask]) == 0 and np.abs(src.residue).max() > 0.01
    twin = naive.residue_masked_shading(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting)
    np.testing.assert_allclose(src.residue, twin, atol=1e-6, rtol=0)


def test_the_first_relit_state_writes_the_residue_split_in_the_same_pass(scene):
    """transport.start(split=): the split is split_residue's, bit for bit, and the rest of the
    state is what it is without it."""
    from rgbnwarp.errors import InputError
    from rgbnwarp.transport import start as _relit_start

    rgbn, lighting, _ = scene
    split = np.full(rgbn.shape + (SH.SPLIT_CHANNELS,), np.nan, np.float32)
    src, out = _relit_start(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting, split=split)
    want = SH.split_residue(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting, rgbn.mask)
    assert split.tobytes() == want.tobytes()
    src0, out0 = _relit_start(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting)
    for name in ("color", "result", "albedo", "residue", "normals", "known"):
        assert getattr(out, name).tobytes() == getattr(out0, name).tobytes(), name
    assert src.residue.tobytes() == src0.residue.tobytes()
    with pytest.raises(InputError, match=r"split: needs a writable C-contiguous float32 array of shape"):
        _relit_start(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, lighting, split=split[:, :, :3])


@pytest.mark.slow
def test_no_negative_pixel_on_real_photos(data_dir):
    """DiLiGenT ball, cat, pot1 with drawn light strokes: a warp that bulges the object and a
    global relight under another photo's light give no pixel below zero."""
    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[2] / "benchmarks"
    sys.path.insert(0, str(bench))
    from light_diligent import load_photo

    from rgbnwarp.sketch import load as load_sketch

    for obj, photo, other in (("ball", "044", "089"), ("cat", "020", "068"), ("pot1", "059", "008")):
        albedo, normals, radiance, sat, _ = load_photo(data_dir / obj, photo)
        light_k = load_photo(data_dir / obj, other)[4]
        mask = np.linalg.norm(normals, axis=-1) > 0
        rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32),
                         radiance.astype(np.float32), mask, saturated=sat)
        strokes = load_sketch(bench / "sketches" / f"{obj}_{photo}.json").light
        rows, cols = np.nonzero(mask)
        cx, cy = cols.mean(), rows.mean()
        r = 0.35 * min(np.ptp(cols), np.ptp(rows))
        t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
        roi = np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], axis=1)
        rr = r * (1 + 0.25 * np.cos(t) ** 2 * (np.cos(t) > 0))
        target = np.stack([cx + rr * np.cos(t), cy + rr * np.sin(t)], axis=1)
        sketch = Sketch(steps=[Step(roi=roi, target=np.vstack([target, target[:1]]))], light=strokes)
        local = warp(rgbn, sketch)
        assert local.report["mode"] == "relit"
        assert local.result.min() >= 0, obj
        az = np.degrees(np.arctan2(light_k[1], light_k[0]))
        el = np.degrees(np.arcsin(light_k[2]))
        glob = warp(rgbn, Sketch([], strokes), lighting=local.lighting, light=(az, el))
        assert glob.result.min() >= 0, obj
        np.testing.assert_array_equal(glob.result[~mask], rgbn.shaded[~mask])


@pytest.mark.parametrize("depth", ["keep", "scale"])
def test_a_fractional_translation_relit_is_the_colour_warp(scene, depth):
    """A step that moves the part by a fraction of a pixel keeps its normals (DW = I), so
    the relit edit is the colour warp, rims and creases included: the interpolation defect
    carried with the residue (transport.carry_defect) makes up what relighting one
    interpolated normal misses of the four pixels' mixed colours."""
    rgbn, lighting, sketch = scene
    roi = sketch.steps[0].roi
    moved = roi + (0.37, 0.61)
    step = Step(roi=roi, target=np.vstack([moved, moved[:1]]))
    res = warp(rgbn, Sketch(steps=[step], light=sketch.light), lighting=lighting, depth=depth)
    lam = CV.build_constraints(step, rgbn.shape).target_region & np.asarray(res.known)
    lam &= ~np.asarray(res.uncovered)
    assert lam.sum() > 1000
    diff = np.abs(np.asarray(res.result) - np.asarray(res.color_warp)).max(axis=2)[lam]
    # (float32 rounding only: without the defect, 0.12 at the rim pixels)
    assert diff.max() < 1e-5, diff.max()
