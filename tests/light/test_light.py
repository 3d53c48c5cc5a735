"""Light and material estimation, Blinn–Phong shading and the residue (paper sections 4 and 7)."""

from __future__ import annotations

import rgbnwarp.light.estimate  # noqa: F401 (private helpers under test)
import json
import math

import numpy as np
import pytest

from rgbnwarp.errors import RGBNWarpWarning, InputError, LightingError
from rgbnwarp.light import Lighting, estimate_lighting, residue, shade, stroke_masks
from rgbnwarp.sketch import LightStrokes

import naive

TRUE = dict(ambient=[0.05, 0.04, 0.06], direction=[0.4, 0.3, 0.8], intensity=0.8, specular=0.5, shininess=40.0)


def angle(u, v):
    u = np.asarray(u, float) / np.linalg.norm(u)
    v = np.asarray(v, float) / np.linalg.norm(v)
    return math.degrees(math.acos(min(1.0, float(u @ v))))


def sphere(size=160, radius=70.0):
    """Normals of a sphere (OpenGL frame: y up), zero outside; textured albedo."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    x = (xx - size / 2) / radius
    y = -(yy - size / 2) / radius
    r2 = x * x + y * y
    inside = r2 < 0.98
    n = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    n[~inside] = 0.0
    tex = 0.2 * np.sin(xx / 7)[..., None] * np.array([1.0, 0.5, -0.7]) + 0.1 * np.cos(yy / 5)[..., None]
    albedo = np.clip(0.5 + tex, 0.05, 1.0)
    return albedo, n, inside


def height_field(rng, size=140):
    """Normals of a random smooth height field z(x, y) (sum of Gaussian bumps)."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    z = np.zeros((size, size))
    for _ in range(12):
        cx, cy = rng.uniform(0, size, 2)
        s = rng.uniform(10, 25)
        z += rng.uniform(-15, 25) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))
    dzdx = np.gradient(z, axis=1)
    dzdrow = np.gradient(z, axis=0)
    # DESIGN.md: dz/dx = -nx/nz, dz/drow = +ny/nz
    n = np.stack([-dzdx, dzdrow, np.ones_like(z)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    albedo = np.clip(0.45 + 0.15 * rng.standard_normal((size, size, 3)).cumsum(1) / 10, 0.05, 1.0)
    return albedo, n


def scene(noise=0.0, rng=None, lighting=None):
    """A sphere rendered with TRUE; strokes: the highlight spot and a lit band away from it."""
    albedo, n, inside = sphere()
    light = lighting or Lighting(**TRUE)
    img = shade(albedo, n, light).astype(np.float64)
    if noise:
        img = img + noise * rng.standard_normal(img.shape)
    hn = n @ light.half_vector
    dn = n @ light.direction
    highlight = inside & (hn > 0.97)
    midtone = inside & (dn > 0.3) & (dn < 0.8) & (hn < 0.9)
    midtone[:, :80] = False  # a partial band, as a user would draw it
    return albedo, n, img, highlight, midtone, light


# -- the model ----------------------------------------------------------------------


def test_shade_matches_naive_twin(rng):
    albedo, n = height_field(rng, 64)
    n[:3] = 0.0  # unknown normals
    light = Lighting(**TRUE, specular_color=[1.2, 1.0, 0.8])
    got = shade(albedo, n, light)
    want = naive.blinn_phong_shade(albedo, n, light.ambient, light.direction, light.intensity, light.specular,
                                   light.shininess, light.specular_color)
    assert got.dtype == np.float32 and got.shape == albedo.shape
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)


def test_zero_normal_gives_ambient_only():
    albedo = np.full((2, 2, 3), 0.5)
    n = np.zeros((2, 2, 3))
    out = shade(albedo, n, Lighting(**TRUE))
    np.testing.assert_allclose(out, np.broadcast_to(0.5 * np.array(TRUE["ambient"]), out.shape), rtol=1e-6)


def test_shade_plus_residue_gives_back_the_input(rng):
    albedo, n = height_field(rng, 80)
    shaded = rng.uniform(0, 1, albedo.shape).astype(np.float32)
    light = Lighting(**TRUE)
    model = shade(albedo, n, light)
    res = residue(shaded, albedo, n, light)
    assert res.dtype == np.float32
    back = model + res
    np.testing.assert_allclose(back, shaded, rtol=0, atol=2 * np.finfo(np.float32).eps)
    # and the residue of a picture the model explains is (float32-)zero
    assert np.abs(residue(model, albedo, n, light)).max() == 0.0


def test_buffers_of_different_sizes_are_refused():
    with pytest.raises(InputError, match="normals: has size 3x3 but the other buffers are 4x4"):
        shade(np.zeros((4, 4, 3)), np.zeros((3, 3, 3)), Lighting(**TRUE))


# -- Lighting record ----------------------------------------------------------------


def test_lighting_json_round_trip():
    light = Lighting(**TRUE, specular_color=[1.1, 1.0, 0.9], diagnostics={"pixels": np.int64(3), "v": np.ones(2)})
    text = json.dumps(light.to_dict())
    back = Lighting.from_dict(json.loads(text))
    assert back == light
    assert back.diagnostics == {"pixels": 3, "v": [1.0, 1.0]}
    assert set(light.to_dict()) >= {"ambient", "direction", "intensity", "specular", "shininess", "diagnostics"}
    assert np.linalg.norm(light.direction) == pytest.approx(1.0)


def test_lighting_from_dict_errors():
    with pytest.raises(InputError, match="lighting is missing direction"):
        Lighting.from_dict({"ambient": [0, 0, 0], "intensity": 1})
    with pytest.raises(InputError, match="unknown key"):
        Lighting.from_dict({"ambient": [0, 0, 0], "direction": [0, 0, 1], "intensity": 1, "colour": 3})
    with pytest.raises(InputError, match="direction: is the zero vector"):
        Lighting(ambient=[0, 0, 0], direction=[0, 0, 0], intensity=1)


def test_azimuth_elevation_convention():
    az, el = Lighting(ambient=[0, 0, 0], direction=[0, 1, 1], intensity=1).azimuth_elevation
    assert az == pytest.approx(90.0) and el == pytest.approx(45.0)  # up in the picture, 45 deg toward viewer


# -- strokes to masks ---------------------------------------------------------------


def test_stroke_masks_pixel_centre_convention():
    light = LightStrokes(highlight=[np.array([[4.0, 5.0]])], midtone=[np.array([[2.0, 3.0], [6.0, 3.0]])],
                         brush_radius=1.0)
    hl, mid = stroke_masks(light, (8, 10))
    assert hl.shape == (8, 10) and mid.dtype == bool
    # a dot of radius 1 at x=4, y=5: pixel [5, 4] and its four neighbours
    assert set(zip(*np.nonzero(hl))) == {(5, 4), (4, 4), (6, 4), (5, 3), (5, 5)}
    # the segment y=3 from x=2 to 6, radius 1: rows 2..4 over columns 2..6, plus the end caps
    assert mid[3, 1:8].all() and not mid[3, 0] and not mid[3, 8]
    assert mid[2, 2:7].all() and mid[4, 2:7].all() and not mid[2, 1] and not mid[5, 4]


@pytest.mark.parametrize("kind", ["highlight", "midtone"])
def test_stroke_outside_the_image_is_an_error_for_either_kind(kind):
    # issue 18: a highlight off the picture used to be dropped silently (k_s = 0)
    strokes = {"highlight": [], "midtone": []}
    strokes[kind] = [np.array([[50.0, 50.0], [60.0, 50.0]])]
    with pytest.raises(LightingError, match=rf"light\.{kind}\[0\]: covers no pixel of the 10x10 image"):
        stroke_masks(LightStrokes(brush_radius=2.0, **strokes), (10, 10))
    strokes[kind] = [np.array([[8.0, 5.0], [60.0, 5.0]])]  # partly outside: the inside part counts
    hl, mid = stroke_masks(LightStrokes(brush_radius=2.0, **strokes), (10, 10))
    assert (hl if kind == "highlight" else mid)[5, 6:].all()


# -- estimation: synthetic renders -----------------------------------------------------


def assert_close_to_truth(est, light, *, deg, rel_i, abs_a, rel_spec):
    assert angle(est.direction, light.direction) <= deg
    assert abs(est.intensity - light.intensity) <= rel_i * light.intensity
    assert np.abs(est.ambient - light.ambient).max() <= abs_a
    assert abs(est.specular - light.specular) <= rel_spec * light.specular
    assert abs(est.shininess - light.shininess) <= rel_spec * light.shininess


def test_joint_recovers_a_noiseless_render_exactly():
    albedo, n, img, hl, mid, light = scene()
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool))
    assert est.diagnostics["method"] == "joint"
    assert_close_to_truth(est, light, deg=1e-5, rel_i=1e-6, abs_a=1e-6, rel_spec=1e-5)
    assert est.diagnostics["residual_rms"] < 1e-6


def test_joint_recovers_a_height_field_render_exactly(rng):
    albedo, n = height_field(rng)
    light = Lighting(ambient=[0.02, 0.03, 0.01], direction=[-0.3, 0.5, 0.8], intensity=1.2, specular=0.3,
                     shininess=25.0)
    img = shade(albedo, n, light).astype(np.float64)
    hn, dn = n @ light.half_vector, n @ light.direction
    hl = hn > 0.96
    mid = (dn > 0.4) & (hn < 0.85)
    mid[:, 70:] = False
    # no attached shadow in sight: exact without the ambient's prior, biased low (toward 0) with it
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool), ambient_prior=0)
    assert_close_to_truth(est, light, deg=1e-5, rel_i=1e-6, abs_a=1e-6, rel_spec=1e-5)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool))
    assert est.diagnostics["shadow"]["used"] == 0
    assert np.all(est.ambient <= light.ambient + 1e-9) and np.all(est.ambient >= 0)
    assert_close_to_truth(est, light, deg=1e-2, rel_i=0.02, abs_a=0.015, rel_spec=0.05)


def test_paper_method_is_exact_where_its_assumptions_hold():
    # midtones where the lobe is negligible (h.n < 0.6: 0.6^40 ~ 1e-9)
    albedo, n, img, hl, _, light = scene()
    _, _, inside = sphere()
    mid = inside & ((n @ light.direction) > 0.2) & ((n @ light.half_vector) < 0.6)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool), method="paper")
    assert est.diagnostics["method"] == "paper"
    assert_close_to_truth(est, light, deg=1e-4, rel_i=1e-5, abs_a=1e-5, rel_spec=1e-3)


@pytest.mark.parametrize("method", ["joint", "paper"])
def test_recovery_under_noise(rng, method):
    albedo, n, img, hl, mid, light = scene(noise=0.002, rng=rng)
    if method == "paper":
        _, _, inside = sphere()
        mid = inside & ((n @ light.direction) > 0.2) & ((n @ light.half_vector) < 0.6)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool), method=method)
    assert_close_to_truth(est, light, deg=0.5, rel_i=0.02, abs_a=0.005, rel_spec=0.10)


def test_highlight_weight_resists_albedo_errors_under_the_midtones():
    # a noiseless render, but the albedo buffer is 10 % off under the midtone stroke, in proportion
    # to n_x (as shading baked into a fitted albedo would be): weighting the highlight's lobe lets it,
    # not the biased midtones, set the direction
    albedo, n, img, hl, mid, light = scene()
    biased = albedo.copy()
    biased[mid] *= 1.0 + 0.1 * n[mid][:, :1]
    none = np.zeros(hl.shape, bool)
    default = estimate_lighting(biased, n, img, hl, mid, saturated=none)
    even = estimate_lighting(biased, n, img, hl, mid, saturated=none, highlight_weight=1.0)
    assert default.diagnostics["joint"]["highlight_weight"] == 30.0
    assert even.diagnostics["joint"]["highlight_weight"] == 1.0
    # the weighted fit sets the direction only: ambient and intensity are refitted unweighted
    assert default.diagnostics["joint"]["refit_with_direction_fixed"] is True
    assert even.diagnostics["joint"]["refit_with_direction_fixed"] is False
    assert angle(default.direction, light.direction) < 0.15 < 0.3 < angle(even.direction, light.direction)
    # and with exact buffers any weight is exact
    exact = estimate_lighting(albedo, n, img, hl, mid, saturated=none, highlight_weight=1.0)
    assert_close_to_truth(exact, light, deg=1e-5, rel_i=1e-6, abs_a=1e-6, rel_spec=1e-5)


def test_highlight_weight_errors():
    albedo, n, img, hl, mid, _ = scene()
    for bad in (0.0, -1.0, float("nan"), "heavy"):
        with pytest.raises(InputError, match="highlight_weight must be a .*number > 0"):
            estimate_lighting(albedo, n, img, hl, mid, highlight_weight=bad)
    with pytest.raises(InputError, match="highlight_weight needs method='joint'"):
        estimate_lighting(albedo, n, img, hl, mid, method="paper", highlight_weight=10.0)


def test_saturated_pixels_are_excluded(rng):
    albedo, n, img, hl, mid, light = scene(noise=0.002, rng=rng)
    clip = np.quantile(img[hl].max(-1), 0.6)  # clip the brightest 40 % of the highlight
    saturated = (img >= clip).any(-1)
    clipped = np.minimum(img, clip)
    est = estimate_lighting(albedo, n, clipped, hl, mid, saturated=saturated)
    assert est.diagnostics["highlight"]["saturated"] == int((saturated & hl).sum()) > 0
    assert est.diagnostics["midtone"]["excluded"].get("saturated", 0) == int((saturated & mid).sum())
    assert_close_to_truth(est, light, deg=0.5, rel_i=0.02, abs_a=0.005, rel_spec=0.10)
    # the paper's fit drops them too: its k_s and alpha come from the unsaturated rim only
    paper = estimate_lighting(albedo, n, clipped, hl, mid, saturated=saturated, method="paper")
    assert paper.diagnostics["highlight"]["loglinear_used"] <= int((hl & ~saturated).sum())


def test_default_saturation_is_values_at_one():
    albedo, n, img, hl, mid, light = scene()
    img = img / img[hl].max() * 1.2  # the peak is now above 1: clipped
    est = estimate_lighting(albedo, n, np.minimum(img, 1.0), hl, mid)
    assert est.diagnostics["highlight"]["saturated"] > 0


def test_robust_option_survives_a_stroke_that_catches_a_shadow(rng):
    albedo, n, img, hl, mid, light = scene(noise=0.002, rng=rng)
    _, _, inside = sphere()
    shadowed = inside & ((n @ light.direction) < -0.2)
    mid2 = mid | (shadowed & (np.arange(160)[None, :] > 60))
    plain = estimate_lighting(albedo, n, img, hl, mid2, saturated=np.zeros(hl.shape, bool), method="paper")
    robust = estimate_lighting(albedo, n, img, hl, mid2, saturated=np.zeros(hl.shape, bool), method="paper",
                               robust=True, nonnegative_ambient=True)
    # the shadowed pixels (rho a, not rho (a + l.n)) drag the plain fit's ambient and light
    plain_err = np.abs(plain.ambient - light.ambient).max()
    assert np.abs(robust.ambient - light.ambient).max() < 0.005 < plain_err
    assert angle(robust.direction, light.direction) < min(0.5, angle(plain.direction, light.direction))
    assert robust.diagnostics["midtone"]["excluded"]["shadow (n.l <= 0 in the fit)"] > 0
    joint = estimate_lighting(albedo, n, img, hl, mid2, saturated=np.zeros(hl.shape, bool))
    assert angle(joint.direction, light.direction) < 0.5


def test_nonnegative_ambient_is_bounded(rng):
    light = Lighting(ambient=[0.0, 0.0, 0.0], direction=TRUE["direction"], intensity=0.8, specular=0.5,
                     shininess=40.0)
    albedo, n, img, hl, mid, _ = scene(noise=0.01, rng=rng, lighting=light)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool), method="paper",
                            nonnegative_ambient=True)
    assert (est.ambient >= 0).all()


def test_no_highlight_stroke_switches_the_specular_off():
    light = Lighting(ambient=[0.05, 0.04, 0.06], direction=TRUE["direction"], intensity=0.8)
    albedo, n, img, _, mid, _ = scene(lighting=light)
    est = estimate_lighting(albedo, n, img, np.zeros(mid.shape, bool), mid, saturated=np.zeros(mid.shape, bool))
    assert est.specular == 0.0
    assert angle(est.direction, light.direction) < 1e-5


def test_diagnostics_say_what_was_used_and_why():
    albedo, n, img, hl, mid, light = scene()
    mid = mid.copy()
    mid[0:3, :] = True  # background rows: zero normals
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool))
    d = est.diagnostics
    assert d["midtone"]["excluded"]["zero normal"] >= 3 * 160 - 0
    assert d["midtone"]["used"] + sum(d["midtone"]["excluded"].values()) == d["midtone"]["under_stroke"]
    assert d["pixels_used"] == d["midtone"]["used"] + d["highlight"]["used"]
    assert d["residual_rms"] >= 0 and "shadow" in d
    json.dumps(est.to_dict())  # JSON-ready


# -- estimation: errors ----------------------------------------------------------------


def test_mask_of_the_wrong_shape():
    albedo, n, img, hl, mid, _ = scene()
    with pytest.raises(LightingError, match=r"midtone mask has shape \(10, 10\) but the image is 160x160"):
        estimate_lighting(albedo, n, img, hl, np.zeros((10, 10), bool))
    with pytest.raises(LightingError, match="highlight mask must be boolean"):
        estimate_lighting(albedo, n, img, hl.astype(np.uint8), mid)


def test_too_few_usable_pixels():
    albedo, n, img, hl, mid, _ = scene()
    few = np.zeros_like(mid)
    few[np.nonzero(mid)[0][:4], np.nonzero(mid)[1][:4]] = True
    with pytest.raises(LightingError, match=r"midtone stroke: too few usable pixels \(4 of 4"):
        estimate_lighting(albedo, n, img, hl, few)
    with pytest.raises(LightingError, match="midtone stroke: covers no pixel"):
        estimate_lighting(albedo, n, img, hl, np.zeros_like(mid))


def test_zero_normals_under_the_strokes():
    """Strokes on the background of a picture without a mask (zero normals there): the midtones
    are refused, naming the stroke and the fix; a highlight there is left out (k_s 0) with a
    warning that names it, as a highlight off the mask is (docs/light.md)."""
    albedo, n, img, hl, mid, _ = scene()
    background = np.zeros_like(mid)
    background[0:5, 0:20] = True
    with pytest.raises(LightingError, match=r"^midtone stroke: lies off the object \(none of its 100 pixels has "
                                            r"a known normal\); redraw it on the object's lit, matte part$"):
        estimate_lighting(albedo, n, img, hl, background)
    with pytest.warns(RGBNWarpWarning, match=r"^the highlight stroke: lies off the object \(none of its 100 "
                                             r"pixels has a known normal\), so the estimate has no highlight \(k_s 0\)"):
        lit = estimate_lighting(albedo, n, img, background, mid)
    assert lit.specular == 0.0
    with pytest.warns(RGBNWarpWarning, match=r"^light\.highlight\[0\]: lies off the object"):
        estimate_lighting(albedo, n, img, [background], [mid])


@pytest.mark.parametrize("method", ["joint", "paper"])
def test_midtone_stroke_in_shadow(method):
    albedo, n, img, hl, _, light = scene()
    _, _, inside = sphere()
    dark = inside & ((n @ light.direction) < -0.3)
    with pytest.raises(LightingError, match="midtone stroke: lies in shadow"):
        estimate_lighting(albedo, n, img, hl, dark, saturated=np.zeros(hl.shape, bool), method=method)


def test_highlight_stroke_all_saturated():
    albedo, n, img, hl, mid, _ = scene()
    saturated = hl.copy()
    with pytest.raises(LightingError, match="highlight stroke: every one of its .* usable pixels is saturated"):
        estimate_lighting(albedo, n, img, hl, mid, saturated=saturated)


def test_unknown_method():
    albedo, n, img, hl, mid, _ = scene()
    with pytest.raises(InputError, match="method must be one of joint, paper"):
        estimate_lighting(albedo, n, img, hl, mid, method="magic")


# -- real data: conventions and accuracy --------------------------------------------------


def _diligent(data_dir, obj, photo):
    import cv2

    folder = data_dir / obj
    raw = cv2.imread(str(folder / f"{photo}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    top = 65535 if raw.dtype == np.uint16 else 255
    row = int(photo) - 1
    img = raw.astype(np.float64) / top / np.loadtxt(folder / "light_intensities.txt")[row]
    light = np.loadtxt(folder / "light_directions.txt")[row]
    mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    n = np.load(folder / "normal_gt.npy").astype(np.float64)
    n[~mask] = 0
    albedo = np.maximum(np.load(folder / "albedo_ls.npy").astype(np.float64), 0)
    return albedo, n, img, (raw >= top).any(-1), light, mask


@pytest.mark.data
def test_real_data_lit_halves_follow_n_dot_l(data_dir):
    for photo, brighter in (("092", "right"), ("044", "left")):
        albedo, n, img, sat, light, mask = _diligent(data_dir, "ball", photo)
        use = mask & ~sat
        grey = img.mean(-1)
        right = use & (n[..., 0] > 0.2)
        left = use & (n[..., 0] < -0.2)
        assert (grey[right].mean() > grey[left].mean()) == (brighter == "right")
        # the model with the calibrated light predicts the same ordering and correlates with the photo
        model = shade(albedo, n, Lighting(ambient=[0, 0, 0], direction=light, intensity=1.0))[..., :].mean(-1)
        assert (model[right].mean() > model[left].mean()) == (brighter == "right")
        assert np.corrcoef(model[use], grey[use])[0, 1] > 0.9


@pytest.mark.data
def test_real_data_estimate_from_drawn_strokes(data_dir):
    from pathlib import Path

    from rgbnwarp.sketch import load

    sketch = load(Path(__file__).resolve().parents[2] / "benchmarks" / "sketches" / "ball_044.json")
    albedo, n, img, sat, light, _ = _diligent(data_dir, "ball", "044")
    hl, mid = stroke_masks(sketch.light, img.shape[:2])
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=sat)
    assert angle(est.direction, light) < 3.0


def test_ambient_is_no_more_than_the_attached_shadows_show():
    # A midtone stroke whose response is flatter than Lambertian (I = rho (0.3 + 0.7 n.l) under
    # it: baked-in shading, interreflection) fits a large ambient with a weaker light; the
    # picture's attached shadows are black, so the ambient is capped at what they show (0) and
    # the light keeps its strength.
    albedo, n, inside = sphere()
    light = Lighting(ambient=[0, 0, 0], direction=[0.7, 0.1, 0.7], intensity=1.0)
    img = shade(albedo, n, light).astype(np.float64)
    dn = n @ light.direction
    midtone = inside & (dn > 0.35) & (dn < 0.9)
    img[midtone] = albedo[midtone] * (0.3 + 0.7 * dn[midtone])[:, None]
    assert (inside & (dn < -0.2)).sum() > 900  # shadows the picture sample sees
    est = estimate_lighting(albedo, n, img, np.zeros_like(midtone), midtone, mask=inside)
    assert est.diagnostics["shadow"]["ambient_ceiling"] == pytest.approx([0, 0, 0], abs=1e-12)
    np.testing.assert_allclose(est.ambient, 0.0, atol=1e-9)
    # the light is not traded for ambient: between the true intensity and the stroke's own
    # least squares value for I = rho i n.l (the robust fit leans toward the stroke's lit end)
    x, y = (albedo[midtone] * dn[midtone][:, None]).ravel(), img[midtone].ravel()
    assert 1.0 <= est.intensity <= float(x @ y / (x @ x)) + 1e-9


@pytest.mark.data
def test_real_data_ambient_under_a_top_light_is_what_the_shadows_show(data_dir):
    # DiLiGenT cat 068 (a top light; the midtone stroke's response is flatter than the
    # picture's): the ambient came out 0.29 with intensity 0.68; its attached shadows are black
    from pathlib import Path

    from rgbnwarp.light import stroke_pixels
    from rgbnwarp.sketch import load

    sketch = load(Path(__file__).resolve().parents[2] / "benchmarks" / "sketches" / "cat_068.json")
    albedo, n, img, sat, light, mask = _diligent(data_dir, "cat", "068")
    hl, mid = stroke_pixels(sketch.light, img.shape[:2])
    est = estimate_lighting(albedo, n, img, hl, mid, mask=mask, saturated=sat)
    assert np.all(est.ambient <= 0.02)
    assert 0.9 <= est.intensity <= 1.1  # photos divided by their calibrated intensities


# -- estimation from stroke pixels: cost that does not grow with the picture -----------


def test_stroke_pixels_match_the_masks_and_a_brute_force_painting():
    from rgbnwarp.light import stroke_pixels

    light = LightStrokes(highlight=[np.array([[4.3, 5.1], [9.7, 12.2], [3.0, 14.0]])],
                         midtone=[np.array([[20.5, 3.0]]), np.array([[2.0, 3.0], [30.0, 18.0]])],
                         brush_radius=2.5)
    shape = (20, 33)
    hl, mt = stroke_pixels(light, shape)
    mh, mm = stroke_masks(light, shape)
    assert np.array_equal(hl, np.flatnonzero(mh)) and np.array_equal(mt, np.flatnonzero(mm))
    assert np.array_equal(mh, naive.paint_stroke_mask(shape, light.highlight[0], 2.5))
    want = naive.paint_stroke_mask(shape, light.midtone[0], 2.5) | naive.paint_stroke_mask(
        shape, light.midtone[1], 2.5)
    assert np.array_equal(mm, want)
    assert hl.dtype == np.int64 and np.all(np.diff(hl) > 0)


@pytest.mark.parametrize("radius", [0.4, 1.0, 2.5, 7.0])
def test_compiled_stroke_painting_matches_brute_force_on_random_strokes(rng, radius):
    # stroke_pixels (each piece against its own box) against naive.paint_stroke_mask
    # (every pixel against every segment): strokes crossing the border, leaving the picture,
    # single points and repeated points
    from rgbnwarp.light import stroke_pixels

    shape = (37, 53)
    strokes = [rng.uniform([-10, -10], [63, 47], size=(int(rng.integers(1, 7)), 2)) for _ in range(5)]
    strokes.append(np.array([[20.0, 10.0], [20.0, 10.0], [30.5, 12.25]]))
    strokes = [s for s in strokes if naive.paint_stroke_mask(shape, s, radius).any()]
    hl, _ = stroke_pixels(LightStrokes(strokes, [], radius), shape)
    want = np.zeros(shape, bool)
    for s in strokes:
        want |= naive.paint_stroke_mask(shape, s, radius)
    np.testing.assert_array_equal(hl, np.flatnonzero(want))


def test_index_lists_and_masks_give_the_same_light():
    albedo, n, img, hl, mid, light = scene()
    none = np.zeros(hl.shape, bool)
    by_mask = estimate_lighting(albedo, n, img, hl, mid, saturated=none)
    by_list = estimate_lighting(albedo, n, img, np.flatnonzero(hl), np.flatnonzero(mid)[::-1], saturated=none)
    assert by_mask == by_list


def test_mask_drops_the_stroke_pixels_outside_it():
    albedo, n, img, hl, mid, light = scene()
    none = np.zeros(hl.shape, bool)
    keep = np.ones(hl.shape, bool)
    keep[:, 110:] = False
    # half the midtone stroke lies off the mask: the estimate is made from the rest, and says so
    with pytest.warns(RGBNWarpWarning, match=r"midtone stroke: \d+ of its \d+ pixels lie off the object"):
        est = estimate_lighting(albedo, n, img, hl, mid, saturated=none, mask=keep)
    ref = estimate_lighting(albedo, n, img, hl & keep, mid & keep, saturated=none)
    assert est == ref
    assert est.diagnostics["midtone"]["under_stroke"] == int((mid & keep).sum())
    with pytest.raises(LightingError, match="midtone stroke: lies off the object"):
        estimate_lighting(albedo, n, img, hl, mid, saturated=none, mask=np.zeros(hl.shape, bool))


def test_bad_pixel_lists_are_refused():
    albedo, n, img, hl, mid, _ = scene()
    with pytest.raises(LightingError, match="midtone: pixel index out of range"):
        estimate_lighting(albedo, n, img, hl, np.array([0, hl.size]))
    with pytest.raises(LightingError, match="midtone: needs an"):
        estimate_lighting(albedo, n, img, hl, np.zeros(5, float) + 0.5)


def test_long_strokes_are_fitted_on_a_weighted_subsample(rng):
    # a wide brush: thousands of stroke pixels, fitted on a bounded seeded subsample; the
    # noiseless render is still recovered, the noisy one about as well as from every pixel
    from rgbnwarp import light as SH

    albedo, n, inside = sphere(size=400, radius=180.0)
    light = Lighting(**TRUE)
    img = shade(albedo, n, light).astype(np.float64)
    hn, dn = n @ light.half_vector, n @ light.direction
    hl = inside & (hn > 0.985)
    mid = inside & (dn > 0.3) & (dn < 0.8) & (hn < 0.9)
    assert mid.sum() > 10 * rgbnwarp.light.estimate._MAX_MIDTONE and hl.sum() > rgbnwarp.light.estimate._MAX_HIGHLIGHT
    none = np.zeros(hl.shape, bool)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=none)
    assert est.diagnostics["midtone"]["fitted"] == rgbnwarp.light.estimate._MAX_MIDTONE
    assert est.diagnostics["midtone"]["used"] == int(mid.sum())
    assert_close_to_truth(est, light, deg=1e-4, rel_i=1e-5, abs_a=1e-5, rel_spec=1e-3)
    again = estimate_lighting(albedo, n, img, hl, mid, saturated=none)
    assert again == est  # seeded: the same input gives the same light
    noisy = img + 0.01 * rng.standard_normal(img.shape)
    est = estimate_lighting(albedo, n, noisy, hl, mid, saturated=none)
    assert_close_to_truth(est, light, deg=1.0, rel_i=0.05, abs_a=0.02, rel_spec=0.3)


@pytest.mark.parametrize("robust,specular,per_channel,colour", [
    (True, True, False, None), (False, True, True, None), (True, False, False, None),
    (True, True, False, (0.8, 0.95, 1.25)), (False, False, False, (1.2, 1.0, 0.8))])
def test_joint_lm_kernel_matches_scipy_least_squares(rng, robust, specular, per_channel, colour):
    from rgbnwarp.light import _kernels as K
    from rgbnwarp.light._fits import _tangent_basis

    N = 300
    n = rng.normal(size=(N, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.5
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rho = rng.uniform(0.2, 0.8, (N, 3))
    d_true = np.array([0.3, 0.4, 0.85]) / np.linalg.norm([0.3, 0.4, 0.85])
    h = (d_true + [0, 0, 1]) / np.linalg.norm(d_true + [0, 0, 1])
    col = np.ones(3) if colour is None else np.asarray(colour, float)
    I = rho * (0.05 + 0.8 * np.maximum(n @ d_true, 0)[:, None] * col)  # the light's colour, held
    if specular:
        I += 0.4 * (np.maximum(n @ h, 0) ** 30)[:, None] * [1.0, 0.9, 0.8]
    I += 0.01 * rng.standard_normal(I.shape)
    I[:10] += 0.3  # outliers
    cens = np.zeros(N, bool)
    cens[10:14] = True
    wts = np.where(np.arange(N) < 50, 3.0, 1.0)
    d0 = np.array([0.25, 0.35, 0.9]) / np.linalg.norm([0.25, 0.35, 0.9])
    e1, e2 = _tangent_basis(d0)
    nK = (3 if per_channel else 1) if specular else 0
    P = 6 + (nK + 1 if specular else 0)
    x0 = np.r_[0.02, 0.02, 0.02, 0.7, 0.0, 0.0, [0.3] * nK, [math.log(20.0)] * bool(specular)]
    lo = np.r_[0.0, 0.0, 0.0, 0.0, -np.inf, -np.inf, [0.0] * nK, [0.0] * bool(specular)]
    hi = np.r_[[np.inf] * 6, [np.inf] * nK, [math.log(5000.0)] * bool(specular)]
    fscale = 0.03 if robust else 0.0
    x = x0.copy()
    info = np.zeros(4)
    K.joint_lm_kernel(rho, n, I, cens.astype(np.uint8), wts, d0, e1, e2, nK, specular, col, x, lo, hi, fscale,
                      200, 1e-12, np.empty(3 * N), np.empty((3 * N, P)), info)
    assert info[3] == 1.0
    want = naive.joint_fit_scipy(rho, n, I, cens, wts, d0, e1, e2, x0, lo, hi, fscale, specular, per_channel,
                                 colour)
    np.testing.assert_allclose(x, want, rtol=1e-5, atol=1e-6)


def _timed_estimates(rgbn_small, rgbn_big, strokes, repeats=7):
    """Median estimate time on each picture, the runs interleaved (load changes hit both)."""
    import statistics
    import time

    from rgbnwarp.light import stroke_pixels

    def run(rgbn):
        hl, mt = stroke_pixels(strokes, rgbn.shape)
        t = time.perf_counter()
        estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=rgbn.mask,
                          saturated=rgbn.saturated)
        return time.perf_counter() - t

    run(rgbn_small), run(rgbn_big)  # warm-up: compiled kernels, caches
    small, big = [], []
    for _ in range(repeats):
        small.append(run(rgbn_small))
        big.append(run(rgbn_big))
    return statistics.median(small), statistics.median(big)


def test_estimate_cost_does_not_grow_with_the_picture():
    # The one timing ratio the issue asks for: the same strokes on 4x the pixels take at
    # most 1.5x the time, medians of interleaved runs measured in this test (no absolute time).
    from rgbnwarp.io.image import RGBNImage
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    rgbn, _ = render_scene((240, 320))
    strokes = demo_sketch((240, 320)).light
    big = []
    for arr in (rgbn.albedo, rgbn.normals, rgbn.shaded):
        frame = np.zeros((480, 640, 3), np.float32)
        frame[:240, :320] = arr
        big.append(frame)
    mask = np.zeros((480, 640), bool)
    mask[:240, :320] = rgbn.mask
    rgbn_big = RGBNImage(*big, mask, encoding=rgbn.encoding)
    t_small, t_big = _timed_estimates(rgbn, rgbn_big, strokes)
    if t_big > 1.5 * t_small:  # one retry: a neighbour's burst can hit one series only
        t_small, t_big = _timed_estimates(rgbn, rgbn_big, strokes, repeats=11)
    assert t_big <= 1.5 * t_small, f"{t_big * 1e3:.1f} ms at 4x the pixels vs {t_small * 1e3:.1f} ms"


# -- the residue split -------------------------------------------------------------------


def split_scene(rng):
    """A rendered sphere with a cast shadow, an over-predicted lobe, a missed glow and noise."""
    albedo, n, inside = sphere()
    light = Lighting(**TRUE)
    img = shade(albedo, n, light).astype(np.float64)
    img[60:80, 30:70] *= 0.15  # cast shadow
    img *= 1.0 - 0.6 * ((n @ light.half_vector) > 0.995)[..., None]  # the lobe over-predicted
    img[100:110, 90:120] += 0.2  # bounce light the model does not know
    img = np.clip(img + 0.003 * rng.standard_normal(img.shape), 0.0, None)
    return albedo.astype(np.float32), n.astype(np.float32), img.astype(np.float32), inside, light


def test_split_residue_matches_its_naive_twin(rng):
    from rgbnwarp.light import relight_split, split_residue

    albedo, n, img, inside, light = split_scene(rng)
    got = split_residue(img, albedo, n, light, inside)
    want = naive.split_residue(img, albedo, n, light, inside)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert got[..., :9].min() >= 0 and got[..., 3:6].max() <= 1.0 + 1e-7 and got[..., 6:9].max() <= 2.0
    other = Lighting(**{**TRUE, "direction": [-0.5, 0.2, 0.8]})
    for carry in ((1.0, 1.0), (0.3, 0.1), (0.0, 0.0)):
        np.testing.assert_allclose(relight_split(albedo, n, got, other, known=inside, carry=carry),
                                   naive.relight_split(albedo, n, got, other, inside, carry), atol=2e-6)
    # no carry is the model alone (never negative)
    np.testing.assert_allclose(relight_split(albedo, n, got, other, known=inside, carry=(0.0, 0.0))[inside],
                               np.maximum(shade(albedo, n, other), 0)[inside], atol=2e-6)


def test_residue_split_gives_back_the_input_exactly_when_nothing_moves(rng):
    from rgbnwarp.light import relight_split, split_residue

    albedo, n, img, inside, light = split_scene(rng)
    split = split_residue(img, albedo, n, light, inside)
    back = relight_split(albedo, n, split, light, known=inside)
    np.testing.assert_array_equal(back[inside], img[inside])
    # the deficits are ratios: the cast shadow's direct light and the lobe's error
    assert split[70, 50, 3:6].max() < 0.3
    peak = np.unravel_index(np.argmax(np.where(inside, n @ light.half_vector, -1)), inside.shape)
    # (the lobe gives first: all of it here, the direct light the rest of the 60 % deficit)
    assert split[peak][6:9].max() < 0.05 and split[peak][3:6].min() > 0.3
    # the glow the model does not know is additive
    assert split[105, 100, 9:12].min() > 0.15


def test_residue_split_gives_back_real_photos_exactly(data_dir):
    from rgbnwarp.light import relight_split, split_residue, stroke_pixels
    from rgbnwarp.sketch import load as load_sketch

    import sys
    from pathlib import Path

    bench = Path(__file__).resolve().parents[2] / "benchmarks"
    sys.path.insert(0, str(bench))
    from light_diligent import load_photo

    for obj, photo in (("ball", "044"), ("cat", "020"), ("pot1", "059")):
        albedo, normals, radiance, sat, _ = load_photo(data_dir / obj, photo)
        mask = np.linalg.norm(normals, axis=-1) > 0
        A, N, I = (a.astype(np.float32) for a in (albedo, normals, radiance))
        hl, mt = stroke_pixels(load_sketch(bench / "sketches" / f"{obj}_{photo}.json").light, mask.shape)
        est = estimate_lighting(A, N, I, hl, mt, mask=mask, saturated=sat)
        split = split_residue(I, A, N, est, mask)
        np.testing.assert_array_equal(relight_split(A, N, split, est, known=mask)[mask], I[mask])


def test_a_stroke_of_a_million_points_costs_what_its_pixels_do():
    # sub-pixel steps are thinned to 0.01 px along the stroke: the brush's edge moves by at most that
    from rgbnwarp.light import stroke_pixels

    a, b = np.array([10.0, 10.0]), np.array([100.0, 60.0])
    t = np.linspace(0.0, 1.0, 1_000_000)[:, None]
    stroke = a + t * (b - a)
    hl, _ = stroke_pixels(LightStrokes([stroke], [], 2.5), (80, 120))
    yy, xx = np.mgrid[0:80, 0:120].astype(np.float64)
    ab = b - a
    u = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / (ab @ ab), 0, 1)
    dist = np.hypot(xx - a[0] - u * ab[0], yy - a[1] - u * ab[1])
    exact = np.flatnonzero(dist.ravel() <= 2.5)
    differ = np.setxor1d(hl, exact)
    assert np.all(np.abs(dist.ravel()[differ] - 2.5) < 0.011)
    assert len(differ) <= 2 and len(hl) > 500
