"""The light's colour (Lighting.color): the model and its kernels, the estimate, global mode, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import naive
from demo_scenes import full_rgbn
from rgbnwarp import light as SH
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch
from rgbnwarp.errors import InputError
from rgbnwarp.light import Lighting, estimate_lighting, shade
from rgbnwarp.light import _kernels as K
from rgbnwarp.warp.options import WarpOptions, light_direction
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import Sketch

BLUISH = (0.8, 0.95, 1.25)  # mean 1, as a fitted colour is
TRUE = dict(ambient=[0.05, 0.04, 0.06], direction=[0.4, 0.3, 0.8], intensity=0.8, specular=0.5, shininess=40.0)


def sphere(size=160, radius=70.0):
    """Normals of a sphere (OpenGL frame: y up), zero outside; a textured albedo."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    x, y = (xx - size / 2) / radius, -(yy - size / 2) / radius
    r2 = x * x + y * y
    inside = r2 < 0.98
    n = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    n[~inside] = 0.0
    tex = 0.2 * np.sin(xx / 7)[..., None] * np.array([1.0, 0.5, -0.7]) + 0.1 * np.cos(yy / 5)[..., None]
    return np.clip(0.5 + tex, 0.05, 1.0), n, inside


def scene(light, *, noise=0.0, seed=0):
    """The sphere rendered under ``light`` (float64, optional Gaussian noise), the highlight spot
    and a partial lit band as strokes."""
    albedo, n, inside = sphere()
    img = shade(albedo, n, light).astype(np.float64)
    if noise:
        img = img + noise * np.random.default_rng(seed).standard_normal(img.shape)
    hn, dn = n @ light.half_vector, n @ light.direction
    highlight = inside & (hn > 0.97) if light.specular > 0 else np.zeros(inside.shape, bool)
    midtone = inside & (dn > 0.3) & (dn < 0.8) & (hn < 0.9)
    midtone[:, :80] = False
    return albedo, n, img, highlight, midtone, inside


def buffers(rng, shape=(30, 40)):
    albedo = rng.uniform(0.05, 0.9, shape + (3,)).astype(np.float32)
    n = rng.normal(size=shape + (3,))
    n[..., 2] = np.abs(n[..., 2]) + 0.2
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n = n.astype(np.float32)
    n[0, :5] = 0.0  # unknown normals: ambient only
    return albedo, n


# -- the record -------------------------------------------------------------------------------


def test_colour_is_validated_compared_and_in_the_parameter_block():
    with pytest.raises(InputError, match=r"Lighting\.color: needs 3 numbers >= 0, not all 0 \(None: white\), "
                                         r"got \[1\.0, -0\.1, 1\.0\]"):
        Lighting(**TRUE, color=[1.0, -0.1, 1.0])
    with pytest.raises(InputError, match=r"Lighting\.color: needs 3 numbers >= 0, not all 0"):
        Lighting(**TRUE, color=[0, 0, 0])
    with pytest.raises(InputError, match=r"Lighting\.color: needs 3 finite numbers, got \[1, nan, 1\]"):
        Lighting(**TRUE, color=[1, float("nan"), 1])
    with pytest.raises(InputError, match=r"Lighting\.color: needs 3 finite numbers"):
        Lighting(**TRUE, color=[1, 1])
    white, blue = Lighting(**TRUE), Lighting(**TRUE, color=BLUISH)
    assert white.color is None and blue.color.dtype == np.float64
    assert blue != white and blue == Lighting(**TRUE, color=list(BLUISH))
    assert Lighting(**TRUE, color=[1, 1, 1]) != white  # explicit white is a colour, None is none
    p = blue.params()
    assert p.shape == (17,)
    np.testing.assert_array_equal(p[14:17], BLUISH)
    np.testing.assert_array_equal(white.params()[14:17], [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(white.params()[:14], blue.params()[:14])


def test_json_round_trip_with_and_without_colour_and_old_files(tmp_path):
    for light in (Lighting(**TRUE), Lighting(**TRUE, color=BLUISH, specular_color=[1.1, 1.0, 0.9])):
        data = json.loads(json.dumps(light.to_dict()))
        assert data["color"] == (None if light.color is None else list(BLUISH))
        assert Lighting.from_dict(data) == light
        light.save(tmp_path / "l.json")
        assert Lighting.load(tmp_path / "l.json") == light
    old = Lighting(**TRUE).to_dict()
    del old["color"]  # a file written before the light had a colour
    assert Lighting.from_dict(old).color is None
    with pytest.raises(InputError, match=r"f\.json: Lighting\.color: needs 3 finite numbers, got 'blue'"):
        Lighting.from_dict(dict(old, color="blue"), source="f.json")


# -- the model and its kernels ------------------------------------------------------------------


def test_a_white_colour_keeps_every_bit(rng):
    albedo, n = buffers(rng)
    shaded = (shade(albedo, n, Lighting(**TRUE)) * rng.uniform(0.8, 1.2, albedo.shape)).astype(np.float32)
    none, ones = Lighting(**TRUE), Lighting(**TRUE, color=[1.0, 1.0, 1.0])
    assert shade(albedo, n, none).tobytes() == shade(albedo, n, ones).tobytes()
    assert SH.residue(shaded, albedo, n, none).tobytes() == SH.residue(shaded, albedo, n, ones).tobytes()
    split = SH.split_residue(shaded, albedo, n, none)
    assert split.tobytes() == SH.split_residue(shaded, albedo, n, ones).tobytes()
    new = dict(TRUE, direction=[-0.3, 0.4, 0.8])
    assert (SH.relight_split(albedo, n, split, Lighting(**new), carry=(0.5, 0.2)).tobytes()
            == SH.relight_split(albedo, n, split, Lighting(**new, color=[1, 1, 1]), carry=(0.5, 0.2)).tobytes())


def test_coloured_light_kernels_match_their_twins(rng):
    albedo, n = buffers(rng)
    light = Lighting(**TRUE, color=BLUISH)
    want = naive.blinn_phong_shade(albedo, n, light.ambient, light.direction, light.intensity, light.specular,
                                   light.shininess, None, light.color)
    np.testing.assert_allclose(shade(albedo, n, light), want, rtol=1e-6, atol=1e-7)
    white = naive.blinn_phong_shade(albedo, n, light.ambient, light.direction, light.intensity,
                                    light.specular, light.shininess)
    assert np.abs(want - white).max() > 0.05  # the colour is used
    shaded = (want * rng.uniform(0.7, 1.3, want.shape)).astype(np.float32)
    mask = np.ones(albedo.shape[:2], bool)
    mask[3, 3:9] = False
    np.testing.assert_allclose(SH.residue(shaded, albedo, n, light),
                               naive.residue_masked_shading(shaded, albedo, n, np.ones_like(mask), light),
                               atol=1e-6)
    split = SH.split_residue(shaded, albedo, n, light, mask)
    np.testing.assert_allclose(split, naive.split_residue(shaded, albedo, n, light, mask), rtol=1e-5, atol=1e-6)
    # the same light gives the picture back; another light, colour and cast shadows match the twin
    assert SH.relight_split(albedo, n, split, light, known=mask)[mask].tobytes() == shaded[mask].tobytes()
    other = Lighting(ambient=[0.02, 0.03, 0.02], direction=[-0.3, 0.5, 0.8], intensity=1.1, specular=0.2,
                     shininess=20.0, color=[1.2, 1.0, 0.7])
    vis = rng.uniform(0, 1, mask.shape).astype(np.float32)
    for carry, visibility, gain in (((1.0, 1.0), None, None), ((0.3, 0.1), vis, (0.9, -0.3))):
        got = SH.relight_split(albedo, n, split, other, known=mask, carry=carry, visibility=visibility,
                               direct_gain=gain)
        np.testing.assert_allclose(got, naive.relight_split(albedo, n, split, other, mask, carry, visibility,
                                                            gain), atol=3e-6)


def test_direct_gain_and_carry_under_a_coloured_light(rng):
    # a photo whose direct light has a view gain c n_z^q, taken under a coloured light: the gain is
    # measured against the coloured direct term (white, the colour would read as a gain)
    albedo, n = buffers(rng, (60, 80))
    n[0, :5] = [0.0, 0.0, 1.0]
    mask = np.ones(albedo.shape[:2], bool)
    old = Lighting(ambient=[0.03, 0.03, 0.04], direction=[0.2, 0.3, 0.93], intensity=0.9, color=(1.4, 1.2, 1.0))
    photo = SH.relight_split(albedo, n, np.tile(SH.NEUTRAL_SPLIT, mask.shape + (1,)), old,
                             direct_gain=(0.85, -0.4))
    np.testing.assert_allclose(SH.direct_gain(photo, albedo, n, old, mask=mask), (0.85, -0.4), atol=1e-4)
    white = Lighting(ambient=old.ambient, direction=old.direction, intensity=0.9)
    assert SH.direct_gain(photo, albedo, n, white, mask=mask)[0] > 1.0  # the colour, read as a gain
    plain = SH.relight_split(albedo, n, np.tile(SH.NEUTRAL_SPLIT, mask.shape + (1,)), old)
    np.testing.assert_allclose(SH.direct_gain(plain, albedo, n, old, mask=mask), (1.0, 0.0), atol=1e-6)
    # what a new light carries depends on the directions only
    new = Lighting(ambient=old.ambient, direction=[-0.4, 0.2, 0.89], intensity=0.9)
    recoloured = Lighting(ambient=old.ambient, direction=new.direction, intensity=0.9, color=(0.7, 1.0, 1.3))
    assert SH.light_change_carry(old, new) == SH.light_change_carry(old, recoloured) != (1.0, 1.0)


def test_single_photo_albedo_divides_by_the_coloured_shading():
    from rgbnwarp.normals.estimate import _albedo

    albedo, n, inside = sphere()
    albedo = (0.8 * albedo / albedo.max()).astype(np.float32)
    light = Lighting(ambient=[0.05, 0.05, 0.05], direction=[0.3, 0.2, 0.93], intensity=0.9, color=BLUISH)
    photo = shade(albedo, n, light)
    got, light_out, info = _albedo(photo, n.astype(np.float32), inside, np.zeros_like(inside), light, 1.0)
    lit = inside & (n @ light.direction > 0.3)
    np.testing.assert_allclose(got[lit], albedo[lit], atol=1e-5)
    np.testing.assert_array_equal(light_out.color, light.color)
    white = Lighting(ambient=light.ambient, direction=light.direction, intensity=0.9)
    assert np.abs(_albedo(photo, n.astype(np.float32), inside, np.zeros_like(inside), white, 1.0)[0][lit]
                  - albedo[lit]).max() > 0.05


def test_light_colour_kernel_matches_a_scipy_minimisation(rng):
    N = 300
    rho = rng.uniform(0.1, 0.9, (N, 3))
    dn = np.maximum(rng.uniform(-0.3, 1.0, N), 0.0)
    y = rho * (np.array([0.03, 0.05, 0.08]) + dn[:, None] * np.array([0.7, 0.8, 1.0])) \
        + 0.01 * rng.standard_normal((N, 3))
    y[::37] += 0.3  # outliers
    w = rng.uniform(0.5, 2.0, N)
    cens = np.zeros(N, np.uint8)
    cens[::23] = 1
    for scale, lo, hi in ((0.02, np.zeros(3), np.array([np.inf, 0.04, np.inf])),
                          (0.0, np.full(3, -np.inf), np.full(3, np.inf))):
        a, i, cost = np.full(3, 0.01), np.full(3, 0.8), np.zeros((2, 3))
        K.light_colour_kernel(rho, dn, y, w, cens, lo, hi, scale, 200, a, i, cost)
        wa, wi, wc = naive.light_colour_fit(rho, dn, y, w, cens, lo, hi, scale)
        np.testing.assert_allclose(cost[1], wc, rtol=1e-7)
        np.testing.assert_allclose(a, wa, atol=2e-5)
        np.testing.assert_allclose(i, wi, atol=2e-5)
        assert np.all(cost[1] <= cost[0])
    a, i, cost = np.full(3, 0.01), np.full(3, 0.8), np.zeros((2, 3))
    K.light_colour_kernel(rho, dn, y, w, cens, np.zeros(3), np.array([np.inf, 0.04, np.inf]), 0.02, 200, a, i,
                          cost)
    assert a[1] == 0.04  # at its ceiling: the free optimum (0.05) lies above it


# -- estimation -------------------------------------------------------------------------------


def test_a_white_noiseless_render_comes_back_white_with_the_old_parameters():
    albedo, n, img, hl, mid, _ = scene(Lighting(**TRUE))
    sat = np.zeros(hl.shape, bool)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=sat)
    white = estimate_lighting(albedo, n, img, hl, mid, saturated=sat, light_color=False)
    assert est.color is None and white.color is None
    assert est.params().tobytes() == white.params().tobytes()
    assert est.diagnostics["residual_rms"] == white.diagnostics["residual_rms"]
    why = est.diagnostics["light_color"]
    assert why["mode"] == "auto" and why["kept"] is False and why["why"].startswith("white: ")
    np.testing.assert_allclose(why["fitted"], 1.0, atol=1e-6)
    # the colour looked at before any lobe is white too, so nothing was held (the white path alone)
    assert why["early"]["held"] is False and why["early"]["departure"] < 0.02
    assert "path_costs" not in why
    assert white.diagnostics["light_color"] == {"mode": "white", "fitted": None, "kept": False,
                                                "why": "white, as asked"}
    forced = estimate_lighting(albedo, n, img, hl, mid, saturated=sat, light_color=True)
    assert forced.diagnostics["light_color"]["kept"] is True
    np.testing.assert_allclose(forced.color, 1.0, atol=1e-6)


@pytest.mark.parametrize("lobe", [True, False])
@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_a_coloured_light_is_recovered(lobe, noise):
    light = Lighting(**dict(TRUE, specular=TRUE["specular"] if lobe else 0.0), color=BLUISH)
    albedo, n, img, hl, mid, _ = scene(light, noise=noise, seed=3)
    est = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool))
    lc = est.diagnostics["light_color"]
    assert lc["kept"] is True and lc["why"].startswith("coloured: "), lc
    assert lc["refits"] == 1  # direction and lobe fitted again with the colour held, once
    # the colour before any lobe (midtones, attached shadows, the starting direction) is close
    # already (measured within 0.0002-0.005) and held from the start
    assert lc["early"]["held"] is True
    np.testing.assert_allclose(lc["early"]["colour"], BLUISH, atol=0.01)
    assert est.color.mean() == pytest.approx(1.0, abs=1e-12)
    # noiseless: what the white fit's lean leaves after one refit (1e-4); with noise of 0.002: close
    tol = dict(col=3e-4, amb=5e-4, rel_i=1e-3, deg=5e-3, rel_s=5e-3) if noise == 0 else \
        dict(col=0.005, amb=0.005, rel_i=0.015, deg=0.5, rel_s=0.05)
    np.testing.assert_allclose(est.color, BLUISH, atol=tol["col"])
    np.testing.assert_allclose(est.ambient, light.ambient, atol=tol["amb"])
    assert est.intensity == pytest.approx(light.intensity, rel=tol["rel_i"])
    assert np.degrees(np.arccos(min(1.0, est.direction @ light.direction))) < tol["deg"]
    if lobe:
        assert est.specular == pytest.approx(light.specular, rel=tol["rel_s"])
        assert est.shininess == pytest.approx(light.shininess, rel=tol["rel_s"])
    # white, the fit buys blue with ambient and takes red's below 0 (bounded): the symptom
    white = estimate_lighting(albedo, n, img, hl, mid, saturated=np.zeros(hl.shape, bool), light_color=False)
    assert white.ambient[0] < 0.005 and white.ambient[0] < light.ambient[0] - 0.04


def test_the_ambient_is_not_inflated_into_one_channel_under_a_bluish_light():
    # the dark photo under a bluish light, no attached shadow in sight (light near the view):
    # a white light put the blue channel's missing direct light into its ambient
    albedo, n, inside = sphere()
    for spec in (0.5, 0.0):
        light = Lighting(ambient=[0.02, 0.02, 0.02], direction=[0.25, 0.2, 0.95], intensity=0.8, specular=spec,
                         shininess=40.0, color=BLUISH)
        img = shade(albedo, n, light).astype(np.float64)
        img += 0.002 * np.random.default_rng(3).standard_normal(img.shape)
        hn, dn = n @ light.half_vector, n @ light.direction
        hl = inside & (hn > 0.97) if spec else np.zeros_like(inside)
        mid = inside & (dn > 0.3) & (dn < 0.8) & (hn < 0.9)
        white = estimate_lighting(albedo, n, img, hl, mid, mask=inside, light_color=False)
        assert white.diagnostics["shadow"]["used"] == 0
        assert white.ambient[2] > 0.15 and white.ambient[2] - white.ambient[0] > 0.15  # the symptom
        est = estimate_lighting(albedo, n, img, hl, mid, mask=inside)
        assert est.diagnostics["light_color"]["kept"] is True
        np.testing.assert_allclose(est.color, BLUISH, atol=0.015)
        # honest: grey and at most the truth (the ambient's prior pulls it toward 0 without shadows)
        assert np.ptp(est.ambient) < 0.002 and np.all(est.ambient <= 0.02 + 1e-3)
        assert est.intensity == pytest.approx(light.intensity, rel=0.06)


def test_light_color_option_errors():
    albedo, n, img, hl, mid, _ = scene(Lighting(**TRUE))
    with pytest.raises(InputError, match=r"light_color must be None, True or False, got 'yes'"):
        estimate_lighting(albedo, n, img, hl, mid, light_color="yes")
    with pytest.raises(InputError, match=r"light_color=True needs method='joint'"):
        estimate_lighting(albedo, n, img, hl, mid, method="paper", light_color=True)
    est = estimate_lighting(albedo, n, img, hl, mid, method="paper")
    assert est.color is None and est.diagnostics["light_color"]["mode"] == "white"


# -- the pipeline -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def coloured():
    """The demo's buffers, known everywhere, rendered under a warm light; its sketch."""
    rgbn, light = full_rgbn(color=[1.15, 1.0, 0.85])
    return rgbn, light, demo_sketch()


def test_a_relit_warp_under_a_coloured_light_matches_the_twin(coloured):
    rgbn, light, sketch = coloured
    res = warp(rgbn, sketch, lighting=light, fill="none")
    assert res.report["lighting"]["color"] == pytest.approx([1.15, 1.0, 0.85])
    want = naive.relight_split(res.warped_albedo, res.warped_normals, res.residue_split, light, res.known)
    lam = res.known
    np.testing.assert_allclose(res.result[lam], want[lam], atol=3e-6)
    white = naive.relight_split(res.warped_albedo, res.warped_normals, res.residue_split,
                                Lighting(**{k: getattr(light, k) for k in ("ambient", "direction", "intensity",
                                                                           "specular", "shininess")}), res.known)
    assert np.abs(white - want)[lam].max() > 0.05  # the colour is used


def test_global_mode_keeps_the_estimated_colour_or_takes_light_color(coloured):
    rgbn, light, sketch = coloured
    strokes = Sketch([], sketch.light)
    kept = warp(rgbn, strokes, lighting=light, light=(150.0, 40.0), fill="none")
    np.testing.assert_array_equal(kept.new_lighting.color, light.color)
    res = warp(rgbn, strokes, lighting=light, light=(150.0, 40.0), light_color=(1.0, 0.8, 0.6), fill="none")
    new = res.new_lighting
    np.testing.assert_array_equal(new.color, [1.0, 0.8, 0.6])
    np.testing.assert_allclose(new.direction, light_direction(150, 40))
    assert res.report["new_lighting"]["color"] == [1.0, 0.8, 0.6]
    # the twin: the split under the old light, its old shadows and view gain out, relit under the new one
    split = SH.split_residue(rgbn.shaded, rgbn.albedo, rgbn.normals, light, rgbn.mask)
    seen0 = SH.visibility(rgbn.normals, rgbn.mask, light.direction)
    gain = tuple(res.report["direct_gain"])
    SH.unshadow_split(split, seen0, normals=rgbn.normals, direct_gain=gain)
    seen = SH.visibility(rgbn.normals, rgbn.mask, new.direction)
    want = naive.relight_split(rgbn.albedo, rgbn.normals, split, new, rgbn.mask,
                               SH.light_change_carry(light, new), seen, gain)
    np.testing.assert_allclose(res.result, want, atol=3e-6)
    assert np.abs(res.result - kept.result).max() > 0.05 and res.result.min() >= 0
    # only the colour changes: the picture is the model under the new colour (the split carries 1s)
    same = warp(rgbn, strokes, lighting=light, light=light.direction, light_color=(1.0, 0.8, 0.6), fill="none")
    recoloured = Lighting(ambient=light.ambient, direction=light.direction, intensity=light.intensity,
                          specular=light.specular, shininess=light.shininess, color=[1.0, 0.8, 0.6])
    np.testing.assert_allclose(same.result, shade(rgbn.albedo, rgbn.normals, recoloured), atol=2e-6)


def test_warp_options_light_color_errors():
    assert WarpOptions(light=(30.0, 40.0), light_color=[1, 0.9, 0.8]).light_color == (1.0, 0.9, 0.8)
    with pytest.raises(InputError, match=r"light_color='red': must be three numbers \(r, g, b\)"):
        WarpOptions(light=(30.0, 40.0), light_color="red")
    for bad in ((1.0, -0.1, 1.0), (0, 0, 0), (1.0, float("inf"), 1.0), (1.0, 1.0)):
        with pytest.raises(InputError, match=r"light_color=.*: must be three finite numbers \(r, g, b\) >= 0, "
                                             r"not all 0"):
            WarpOptions(light=(30.0, 40.0), light_color=bad)
    with pytest.raises(InputError, match=r"light_color=\(1, 1, 1\): colours global mode's new light; give "
                                         r"light=\(azimuth, elevation\) too"):
        WarpOptions(light_color=(1, 1, 1))


# -- the command line ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cli_inputs(tmp_path_factory, coloured):
    from rgbnwarp import sketch as S

    folder = tmp_path_factory.mktemp("colour")
    rgbn, light, sketch = coloured
    for name in ("albedo", "normals", "shaded"):  # linear float buffers
        np.save(folder / f"{name}.npy", getattr(rgbn, name))
    S.save(S.Sketch([], sketch.light), folder / "strokes.json")
    light.save(folder / "lighting.json")
    return folder


def cli_args(folder, out, *extra):
    return ["warp", "--albedo", str(folder / "albedo.npy"), "--normals", str(folder / "normals.npy"),
            "--shaded", str(folder / "shaded.npy"), "--sketch", str(folder / "strokes.json"),
            "--lighting", str(folder / "lighting.json"), "--fill", "none", "--out", str(out), *extra]


def test_cli_light_color(cli_inputs, tmp_path, capsys):
    for name, extra, want in (("kept", [], [1.15, 1.0, 0.85]),
                              ("spaced", ["--light-color", "1,0.8,0.6"], [1.0, 0.8, 0.6]),
                              ("equals", ["--light-color=1,0.8,0.6"], [1.0, 0.8, 0.6])):
        assert main(cli_args(cli_inputs, tmp_path / name, "--light", "150,40", *extra)) == 0, capsys.readouterr()
        rep = json.loads((tmp_path / name / "report.json").read_text())
        assert rep["new_lighting"]["color"] == pytest.approx(want), name
        assert rep["lighting"]["color"] == pytest.approx([1.15, 1.0, 0.85])
    assert "colour 1.15,1,0.85" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--light", "150,40", "--light-color", "1,2"],
     r"--light-color '1,2': expected R,G,B, three finite numbers >= 0 and not all 0, e\.g\. 1,0\.9,0\.75$"),
    (["--light", "150,40", "--light-color", "-1,1,1"], r"--light-color '-1,1,1': expected R,G,B"),
    (["--light", "150,40", "--light-color", "0,0,0"], r"--light-color '0,0,0': expected R,G,B"),
    (["--light-color", "1,1,1"], r"--light-color \(1\.0, 1\.0, 1\.0\): colours global mode's new light; "
                                 r"give --light \(azimuth, elevation\) too"),
])
def test_cli_bad_light_color_exits_2_with_one_line(cli_inputs, tmp_path, capsys, extra, message):
    import re

    assert main(cli_args(cli_inputs, tmp_path / "out", *extra)) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rgbnwarp: error: "), err
    assert re.search(message, lines[0]), lines[0]
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_cli_help_explains_light_color(capsys):
    with pytest.raises(SystemExit):
        main(["warp", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--light-color R,G,B" in text and "the new light's colour, a factor per channel" in text


def test_estimate_light_shows_the_colour(tmp_path, capsys):
    light = Lighting(**TRUE, color=BLUISH)
    albedo, n, img, hl, mid, inside = scene(light)
    np.save(tmp_path / "albedo.npy", albedo.astype(np.float32))
    np.save(tmp_path / "normals.npy", n.astype(np.float32))
    np.save(tmp_path / "shaded.npy", img.astype(np.float32))
    import cv2

    cv2.imwrite(str(tmp_path / "mask.png"), inside.astype(np.uint8) * 255)
    h = light.half_vector
    hx, hy = 80 + 70 * h[0], 80 - 70 * h[1]
    sketch = {"format": "rgbnwarp.sketch", "version": 1, "steps": [],
              "light": {"highlight": [[[hx - 3, hy], [hx + 3, hy]]],
                        "midtone": [[[100, 50], [110, 80], [112, 110]]], "brush_radius": 3.0}}
    (tmp_path / "sketch.json").write_text(json.dumps(sketch))
    args = ["estimate-light", "--albedo", str(tmp_path / "albedo.npy"), "--normals", str(tmp_path / "normals.npy"),
            "--shaded", str(tmp_path / "shaded.npy"), "--mask", str(tmp_path / "mask.png"),
            "--sketch", str(tmp_path / "sketch.json")]
    assert main(args) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("light colour"))
    assert "coloured: " in line
    np.testing.assert_allclose([float(v.strip(",")) for v in line.split()[2:5]], BLUISH, atol=0.02)
    assert main(args + ["--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(data["color"], BLUISH, atol=0.02)
    assert data["diagnostics"]["light_color"]["kept"] is True
    # --fit-light-color never: a white light, the ambient taking the blue (the symptom)
    assert main(args + ["--fit-light-color", "never"]) == 0
    out = capsys.readouterr().out
    assert "light colour      white  (white, as asked)" in out
    assert main(args + ["--fit-light-color", "always", "--method", "paper"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rgbnwarp: error: --fit-light-color always needs --method joint; the paper's "
                   "estimator has a white light"]


def test_warp_options_fit_light_color_reaches_the_estimate(coloured):
    """WarpOptions.fit_light_color is the estimate's light_color (warp() estimates with it);
    --fit-light-color maps onto it, and the paper's method refuses True with flags named."""
    from rgbnwarp.warp.run import estimate_light

    rgbn, light, sketch = coloured
    auto = estimate_light(rgbn, sketch.light)
    assert auto.color is not None
    assert estimate_light(rgbn, sketch.light, WarpOptions(fit_light_color=False)).color is None
    assert estimate_light(rgbn, sketch.light, WarpOptions(fit_light_color=True)).color is not None
    with pytest.raises(InputError, match=r"fit_light_color='yes': must be None \(where the strokes "
                                         r"ask for a colour\), True or False"):
        WarpOptions(fit_light_color="yes")
    with pytest.raises(InputError, match=r"fit_light_color=True needs light_method='joint'"):
        WarpOptions(fit_light_color=True, light_method="paper")


def test_single_photo_normals_read_a_given_colour_s_brightness():
    """estimate_normals with a given lighting: a grey colour (0.5, 0.5, 0.5) at intensity 2 is the
    same light as white at intensity 1, so the refined normals and the albedo are the same (the
    grey model of the refinement takes the colour's mean, not the intensity alone)."""
    from rgbnwarp.normals import estimate_normals

    albedo, n, inside = sphere()
    albedo = (0.6 * albedo / albedo.max()).astype(np.float32)
    white = Lighting(ambient=[0.05, 0.05, 0.05], direction=[0.3, 0.2, 0.93], intensity=1.0)
    photo = shade(albedo, n, white)
    grey = Lighting(ambient=white.ambient, direction=white.direction, intensity=2.0, color=(0.5, 0.5, 0.5))
    np.testing.assert_array_equal(shade(albedo, n, grey), photo)  # the same light
    a = estimate_normals(photo, inside, lighting=white)
    b = estimate_normals(photo, inside, lighting=grey)
    np.testing.assert_allclose(b.rgbn.normals, a.rgbn.normals, atol=1e-5)
    np.testing.assert_allclose(b.rgbn.albedo, a.rgbn.albedo, atol=1e-5)



def test_cli_warp_fit_light_color(cli_inputs, tmp_path, capsys):
    """warp --fit-light-color: 'never' estimates a white light from the strokes (the report's
    lighting has no colour), the default keeps the warm one; 'always' with --method paper exits 2
    with one line naming the flags; --light-color '' is an error, not ignored."""
    argv = [a for a in cli_args(cli_inputs, tmp_path / "x") if a]
    i = argv.index("--lighting")
    base = argv[:i] + argv[i + 2:argv.index("--out")] + ["--light", "150,40"]  # estimated from the strokes
    for name, extra, want_colour in (("auto", [], True), ("never", ["--fit-light-color", "never"], False)):
        assert main(base + ["--out", str(tmp_path / name), *extra]) == 0, capsys.readouterr()
        rep = json.loads((tmp_path / name / "report.json").read_text())
        assert (rep["lighting"]["color"] is not None) == want_colour, name
    for extra, message in ((["--fit-light-color", "always", "--method", "paper"],
                            "rgbnwarp: error: --fit-light-color always needs --method joint; the paper's "
                            "estimator has a white light"),
                           (["--light-color="],
                            "rgbnwarp: error: --light-color '': expected R,G,B, three finite numbers >= 0 "
                            "and not all 0, e.g. 1,0.9,0.75")):
        capsys.readouterr()
        assert main(base + ["--out", str(tmp_path / "bad"), *extra]) == 2
        assert capsys.readouterr().err.strip().splitlines() == [message]
        assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize("bad", ["123", b"123", {1: 0, 2: 0, 3: 0}])
def test_light_color_refuses_iterables_that_are_not_three_numbers(bad):
    with pytest.raises(InputError, match=r"light_color=.*: must be three numbers \(r, g, b\)"):
        WarpOptions(light=(30.0, 40.0), light_color=bad)
