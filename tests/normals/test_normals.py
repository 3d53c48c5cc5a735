"""Normals and albedo for a single photo (rgbnwarp.normals): inflation, refinement, albedo, errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from rgbnwarp.errors import InputError, LightingError
from rgbnwarp.normals import (Curve, RefineSettings, angular_error, auto_light_masks,
                              estimate_normals)
from rgbnwarp.normals import inflate as INF
from rgbnwarp.normals import refine as RF
from rgbnwarp.light import Lighting, shade
from rgbnwarp.sketch import LightStrokes


def disc(n, radius, centre=None):
    c = (n / 2 - 0.3, n / 2 + 0.2) if centre is None else centre
    yy, xx = np.mgrid[:n, :n].astype(np.float64)
    r2 = (xx - c[0]) ** 2 + (yy - c[1]) ** 2
    return r2 < radius * radius, xx - c[0], yy - c[1], r2


def sphere_normals(dx, dy, r2, radius, mask):
    n = np.stack([dx / radius, -dy / radius, np.sqrt(np.maximum(0.0, 1 - r2 / radius**2))], -1)
    n[~mask] = 0
    return n


def normals_of_height(z, mask):
    gx, gy = INF.height_gradient(z, mask)
    return INF.gradient_to_normals(gx, gy, mask)


# -- conventions and solvers -------------------------------------------------------------------


def test_gradient_to_normals_follows_the_frame():
    # z rises to the right (x) and toward the top of the picture (rows decreasing, y up)
    gx = np.full((3, 3), 0.5)
    gy = np.full((3, 3), -0.25)  # ∂z/∂row < 0: higher toward the top
    n = INF.gradient_to_normals(gx, gy)
    expect = np.array([-0.5, -0.25, 1.0]) / np.sqrt(1 + 0.25 + 0.0625)
    np.testing.assert_allclose(n[1, 1], expect, atol=1e-12)
    # a surface rising to the right faces left (n_x < 0); rising toward the top faces down (n_y < 0)
    assert n[1, 1, 0] < 0 and n[1, 1, 1] < 0
    # n_z is floored at 1e-3 instead of becoming 0 at a vertical wall
    wall = INF.gradient_to_normals(np.array([[1e9]]), np.array([[0.0]]))
    assert wall[0, 0, 2] == pytest.approx(1e-3, rel=1e-9)
    np.testing.assert_allclose(np.linalg.norm(wall, axis=-1), 1.0)


def test_poisson_of_a_disc_is_the_paraboloid():
    mask, dx, dy, r2 = disc(60, 22.0)
    h = INF.solve_poisson(mask)
    # the discrete solution of -Δh = 4 is R_eff² - r²: a constant minus r² (the discrete
    # Laplacian of r² is exactly 4); the boundary's jaggies perturb it by a harmonic function
    inner = mask & (r2 < 12.0**2)
    resid = h[inner] + r2[inner]
    assert resid.std() < 0.01 * resid.mean()
    assert 22.0**2 < resid.mean() < 23.5**2


def test_multigrid_solver_matches_the_direct_solve():
    mask, *_ = disc(220, 100.0)
    A, index, rows, cols, _ = INF._laplacian(mask)
    assert rows.size > INF.DIRECT_LIMIT
    b = np.full(rows.size, 4.0)
    x_direct = spla.spsolve(A.tocsc(), b)
    x_mg, iterations = INF._multigrid_solve(mask, np.where(mask, 4.0, 0.0))
    x_cg = x_mg[rows, cols]
    assert iterations < 30
    assert np.abs(x_cg - x_direct).max() < 1e-6 * x_direct.max()
    np.testing.assert_allclose(INF.solve_poisson(mask)[rows, cols], x_cg)


def test_difference_operators_match_numpy():
    rng = np.random.default_rng(4)
    mask, *_ = disc(30, 12.0)
    _, index, rows, cols, _ = INF._laplacian(mask)
    Dx, Dy = RF.difference_operators(index, rows, cols)
    v = rng.normal(size=rows.size)
    img = np.zeros(mask.shape)
    img[rows, cols] = v
    gx, gy = INF.height_gradient(img, mask)  # the plain NumPy central differences
    np.testing.assert_allclose(Dx @ v, gx[rows, cols], atol=1e-14)
    np.testing.assert_allclose(Dy @ v, gy[rows, cols], atol=1e-14)


@pytest.mark.parametrize("radius", [25.0, 60.0, 120.0])
def test_a_disc_inflates_to_the_sphere(radius):
    n = int(2 * radius + 12)
    mask, dx, dy, r2 = disc(n, radius)
    res = estimate_normals(np.full((n, n, 3), 0.5, np.float32), mask,
                           lighting=Lighting(ambient=[0.1] * 3, direction=[0, 0, 1], intensity=0.5),
                           refine=False)
    err = angular_error(res.inflated, sphere_normals(dx, dy, r2, radius, mask), mask)
    assert err.mean() < 2.0
    assert np.median(err) < 1.0
    # the inflated normals lie in the image plane at the outline (within the pixel grid's reach)
    ring = mask & (r2 > (radius - 1.5) ** 2)
    assert np.abs(res.inflated[ring][:, 2]).mean() < 0.3


def test_flat_profile_is_flatter_with_the_same_outline():
    mask, dx, dy, r2 = disc(80, 30.0)
    photo = np.full((80, 80, 3), 0.5, np.float32)
    light = Lighting(ambient=[0.1] * 3, direction=[0, 0, 1], intensity=0.5)
    rnd = estimate_normals(photo, mask, lighting=light, refine=False, profile="round")
    flat = estimate_normals(photo, mask, lighting=light, refine=False, profile="flat")
    centre = mask & (r2 < 15.0**2)
    edge = mask & (r2 > 28.5**2)
    assert flat.inflated[centre][:, 2].mean() > rnd.inflated[centre][:, 2].mean()
    assert flat.inflated[edge][:, 2].mean() < 0.45
    with pytest.raises(InputError, match="profile must be one of round, flat"):
        estimate_normals(photo, mask, lighting=light, profile="pointy")


def test_a_ridge_curve_raises_a_sharp_crest():
    mask, dx, dy, r2 = disc(90, 40.0)
    photo = np.full((90, 90, 3), 0.5, np.float32)
    light = Lighting(ambient=[0.1] * 3, direction=[0, 0, 1], intensity=0.5)
    cx = 45 - 0.3
    ridge = Curve(points=[[cx, 20.0], [cx, 70.0]], kind="ridge", height=1.3)
    free = estimate_normals(photo, mask, lighting=light, refine=False)
    held = estimate_normals(photo, mask, lighting=light, refine=False, curves=[ridge])
    row, col = 45, 45
    # the curve is held at 1.3 times the free surface's mean height along it
    np.testing.assert_allclose(held.height[20:71, 45], 1.3 * free.height[20:71, 45].mean(), rtol=1e-4)
    # the crest is sharp: the slopes on both sides point away from it
    assert held.rgbn.normals[row, col - 2, 0] < -0.12 and held.rgbn.normals[row, col + 2, 0] > 0.12
    assert abs(free.rgbn.normals[row, col - 2, 0]) < 0.06
    fixed = Curve(points=[[cx, 30.0], [cx, 60.0]], kind="height", height=10.0)
    low = estimate_normals(photo, mask, lighting=light, refine=False, curves=[fixed])
    assert low.height[45, 45] == pytest.approx(10.0, abs=1e-6)
    with pytest.raises(InputError, match=r"curves\[0\]: lies outside the mask"):
        estimate_normals(photo, mask, lighting=light, curves=[Curve(points=[[1, 1], [3, 2]])])
    with pytest.raises(InputError, match="give its height in pixels"):
        Curve(points=[[1, 1]], kind="height")


# -- shading refinement -------------------------------------------------------------------


def test_energy_gradient_matches_finite_differences():
    rng = np.random.default_rng(7)
    mask, *_ = disc(24, 9.0)
    L, index, rows, cols, _ = INF._laplacian(mask)
    Dx, Dy = RF.difference_operators(index, rows, cols)
    n = rows.size
    d = np.array([0.3, 0.4, 0.8])
    data = {"g0x": rng.normal(0, 0.5, n), "g0y": rng.normal(0, 0.5, n), "Y": rng.uniform(0.1, 0.9, n),
            "w": rng.uniform(0.5, 1.0, n), "A": np.full(n, 0.05), "G": 0.8, "d": d / np.linalg.norm(d)}
    settings = RefineSettings(prior=0.3, smooth=1.5, tau=0.05, darker=0.3)  # one-sided loss
    x = rng.normal(0, 0.3, n)
    E, g = RF.energy_and_gradient(x, (Dx, Dy, L), data, settings)
    for k in rng.choice(n, 8, replace=False):
        e = np.zeros(n)
        e[k] = 1e-6
        fd = (RF.energy_and_gradient(x + e, (Dx, Dy, L), data, settings)[0]
              - RF.energy_and_gradient(x - e, (Dx, Dy, L), data, settings)[0]) / 2e-6
        assert fd == pytest.approx(g[k], rel=1e-4, abs=1e-9)


def render_bumpy(n=120, radius=50.0, light=None):
    """A flattened ball with a bump, Lambertian, under a known light (float64 truth)."""
    mask, dx, dy, r2 = disc(n, radius)
    z = 0.75 * np.sqrt(np.maximum(radius**2 - r2, 0.0))
    z += 10.0 * np.exp(-((dx - 15) ** 2 + (dy + 10) ** 2) / (2 * 9.0**2))
    z[~mask] = 0
    # analytic gradient of the true height
    with np.errstate(divide="ignore", invalid="ignore"):
        base = np.where(mask, -0.75 / np.sqrt(np.maximum(radius**2 - r2, 1e-9)), 0.0)
    bump = 10.0 * np.exp(-((dx - 15) ** 2 + (dy + 10) ** 2) / (2 * 9.0**2)) / 9.0**2
    gx = base * dx - bump * (dx - 15)
    gy = base * dy - bump * (dy + 10)
    truth = INF.gradient_to_normals(gx, gy, mask)
    light = light or Lighting(ambient=[0.05] * 3, direction=[-0.5, 0.4, 0.75], intensity=0.8)
    albedo = np.zeros((n, n, 3), np.float32)
    albedo[mask] = [0.8, 0.6, 0.4]
    photo = shade(albedo, truth.astype(np.float32), light)
    return photo, mask, truth, albedo, light


@pytest.mark.slow
def test_refinement_moves_toward_the_true_normals():
    photo, mask, truth, albedo, light = render_bumpy()
    res = estimate_normals(photo, mask, lighting=light, settings=RefineSettings(prior=0.02, scales=(0.5, 2.0)))
    before = angular_error(res.inflated, truth, mask).mean()
    after = angular_error(res.rgbn.normals, truth, mask).mean()
    assert after < 0.7 * before, (before, after)
    rep = res.report["refinement"]
    assert rep["ran"] and rep["data_rms_after"] < rep["data_rms_before"]
    assert rep["height_scale"] == pytest.approx(0.75, abs=0.12)
    # the albedo comes back where the light reaches (ratio of photo and shading)
    lit = mask & ((truth * light.direction).sum(-1) > 0.3)
    ratio = res.rgbn.albedo[lit] / albedo[lit]
    ratio /= np.median(ratio)
    assert np.median(np.abs(ratio - 1.0)) < 0.05
    assert res.rgbn.albedo.max() <= 1.0 and res.rgbn.albedo.min() >= 0.0
    # shade + residue gives the photo back
    recon = shade(res.rgbn.albedo, res.rgbn.normals, res.lighting) + res.residue
    np.testing.assert_allclose(recon[mask], photo[mask], atol=1e-5)


@pytest.mark.slow
def test_default_refinement_corrects_a_bump_on_the_ball():
    """A ball of the silhouette's own height with a bump: the default step (no scale search)."""
    n, radius = 120, 50.0
    mask, dx, dy, r2 = disc(n, radius)
    with np.errstate(divide="ignore", invalid="ignore"):
        base = np.where(mask, -1.0 / np.sqrt(np.maximum(radius**2 - r2, 1e-9)), 0.0)
    bump = 12.0 * np.exp(-((dx - 12) ** 2 + (dy + 8) ** 2) / (2 * 8.0**2)) / 8.0**2
    truth = INF.gradient_to_normals(base * dx - bump * (dx - 12), base * dy - bump * (dy + 8), mask)
    light = Lighting(ambient=[0.05] * 3, direction=[-0.5, 0.4, 0.75], intensity=0.8)
    albedo = np.repeat(np.where(mask[..., None], 0.7, 0.0), 3, axis=2).astype(np.float32)
    photo = shade(albedo, truth.astype(np.float32), light)
    res = estimate_normals(photo, mask, lighting=light)
    assert res.report["refinement"]["height_scale"] == pytest.approx(1.0, abs=0.02)  # the ball's own
    before = angular_error(res.inflated, truth, mask).mean()
    after = angular_error(res.rgbn.normals, truth, mask).mean()
    assert after < 0.97 * before, (before, after)  # the default is cautious (see benchmarks/README.md, "One photo, no normal map")


@pytest.mark.slow
def test_default_finds_the_height_of_a_flatter_painted_object():
    """A dome 0.7 times as high as the round inflation, painted with dark stripes."""
    n, radius = 140, 60.0
    mask, dx, dy, r2 = disc(n, radius)
    with np.errstate(divide="ignore", invalid="ignore"):
        base = np.where(mask, -0.7 / np.sqrt(np.maximum(radius**2 - r2, 1e-9)), 0.0)
    truth = INF.gradient_to_normals(base * dx, base * dy, mask)
    light = Lighting(ambient=[0.03] * 3, direction=[-0.2, 0.45, 0.87], intensity=0.9)
    stripes = np.sin((dx + 0.6 * dy) / 6.0) > 0.4
    albedo = np.where(mask[..., None], np.where(stripes[..., None], [0.3, 0.3, 0.3], [0.8, 0.8, 0.75]),
                      0.0).astype(np.float32)
    photo = shade(albedo, truth.astype(np.float32), light)
    res = estimate_normals(photo, mask, lighting=light)
    before = angular_error(res.inflated, truth, mask).mean()
    after = angular_error(res.rgbn.normals, truth, mask).mean()
    assert res.report["refinement"]["height_scale"] == pytest.approx(0.7, abs=0.08)
    assert after < 0.3 * before, (before, after)
    # the search never goes above the inflation's own height, and can be switched off
    kept = estimate_normals(photo, mask, lighting=light, settings=RefineSettings(scales=None))
    assert kept.report["refinement"]["height_scale"] == 1.0
    assert angular_error(kept.rgbn.normals, truth, mask).mean() < before


def test_light_from_strokes_on_the_inflated_surface():
    n, radius = 100, 42.0
    mask, dx, dy, r2 = disc(n, radius)
    truth = sphere_normals(dx, dy, r2, radius, mask).astype(np.float32)
    light = Lighting(ambient=[0.05] * 3, direction=[0.4, 0.3, 0.87], intensity=0.7)
    albedo = np.repeat(np.where(mask[..., None], 0.7, 0.0), 3, axis=2).astype(np.float32)
    photo = shade(albedo, truth, light)
    cx, cy = n / 2 - 0.3, n / 2 + 0.2
    strokes = LightStrokes(midtone=[np.array([[cx - 25, cy], [cx, cy + 20], [cx + 20, cy + 5]])],
                           brush_radius=3.0)
    res = estimate_normals(photo, mask, light_strokes=strokes)
    assert res.report["light_source"] == "strokes"
    angle = np.degrees(np.arccos(np.clip(res.lighting.direction @ light.direction, -1, 1)))
    assert angle < 3.0
    assert angular_error(res.rgbn.normals, truth, mask).mean() < 3.0
    auto = estimate_normals(photo, mask)
    assert auto.report["light_source"] == "auto"
    assert np.degrees(np.arccos(np.clip(auto.lighting.direction @ light.direction, -1, 1))) < 3.0
    off = LightStrokes(midtone=[np.array([[2.0, 2.0], [6.0, 2.0]])], brush_radius=1.0)
    with pytest.raises(LightingError, match="no midtone stroke touches the mask"):
        estimate_normals(photo, mask, light_strokes=off)


def test_auto_light_masks_find_a_glossy_peak():
    n, radius = 90, 38.0
    mask, dx, dy, r2 = disc(n, radius)
    truth = sphere_normals(dx, dy, r2, radius, mask).astype(np.float32)
    light = Lighting(ambient=[0.02] * 3, direction=[0.3, 0.3, 0.9], intensity=0.5, specular=0.6,
                     shininess=60.0)
    photo = shade(np.repeat(np.where(mask[..., None], 0.6, 0.0), 3, axis=2).astype(np.float32), truth, light)
    grey = photo.mean(-1)
    hl, mid = auto_light_masks(grey, mask, np.zeros_like(mask))
    peak = np.unravel_index(np.argmax(np.where(mask, grey, -1)), grey.shape)
    assert hl[peak] and hl.sum() < 0.1 * mask.sum()
    assert mid.sum() > 0.2 * mask.sum() and not (mid & hl).any() and not (mid & ~mask).any()
    matte = shade(np.repeat(np.where(mask[..., None], 0.6, 0.0), 3, axis=2).astype(np.float32), truth,
                  Lighting(ambient=[0.02] * 3, direction=[0.3, 0.3, 0.9], intensity=0.5))
    hl2, _ = auto_light_masks(matte.mean(-1), mask, np.zeros_like(mask))
    assert not hl2.any()


# -- bad input -----------------------------------------------------------------------------


def test_bad_inputs_get_one_clear_error():
    photo = np.full((40, 50, 3), 0.3, np.float32)
    mask = np.zeros((40, 50), bool)
    with pytest.raises(InputError, match="mask: is empty"):
        estimate_normals(photo, mask)
    with pytest.raises(InputError, match="mask: covers the whole picture"):
        estimate_normals(photo, ~mask)
    with pytest.raises(InputError, match=r"mask: is 40x50 \(width x height\) but shaded is 50x40"):
        estimate_normals(photo, np.ones((50, 40), bool))
    mask[10:20, 10:20] = True
    with pytest.raises(InputError, match="shaded: is black everywhere inside the mask"):
        estimate_normals(np.zeros_like(photo), mask)
    with pytest.raises(InputError, match="holds only 4 pixels"):
        estimate_normals(photo, np.pad(np.ones((2, 2), bool), ((0, 38), (0, 48))))
    with pytest.raises(InputError, match="height_scale must be a finite number > 0"):
        estimate_normals(photo, mask, height_scale=0)


def test_albedo_where_one_channel_has_no_ambient_light():
    """A shadowed pixel under a light with no ambient red: no division warning, albedo capped."""
    n, radius = 60, 24.0
    mask, dx, dy, r2 = disc(n, radius)
    truth = sphere_normals(dx, dy, r2, radius, mask).astype(np.float32)
    light = Lighting(ambient=[0.0, 0.5, 0.5], direction=[0.9, 0.0, 0.436], intensity=0.8)
    albedo = np.where(mask[..., None], np.float32(0.6), np.float32(0.0)) * np.ones(3, np.float32)
    photo = shade(albedo, truth, light)
    res = estimate_normals(photo, mask, lighting=light, refine=False)  # warnings are errors here
    assert np.isfinite(res.rgbn.albedo).all()
    assert res.rgbn.albedo.max() <= 1.0
