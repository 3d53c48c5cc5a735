"""Cast shadows (rgbnwarp.light.shadows), the old light's shadows out of the residue split, the
direct light's view gain, and global relighting with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rgbnwarp import light as SH
from rgbnwarp.io.image import RGBNImage
from rgbnwarp.errors import InputError
from rgbnwarp.light import Lighting, _shadow_kernels as K
from rgbnwarp.light.shadows import LIGHT_RADIUS_DEG
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import LightStrokes, Sketch

import naive


STROKES = LightStrokes(midtone=[[(20.0, 20.0), (40.0, 20.0)]])  # not read: the light is given


def direction(azimuth, elevation):
    a, e = math.radians(azimuth), math.radians(elevation)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def bump_scene(size=(120, 160), height=30.0, sigma=7.0, centre=(60.0, 90.0)):
    """A Gaussian bump on a flat plate: height z (pixel units, [row, col]) and its normals."""
    rows, cols = np.mgrid[0:size[0], 0:size[1]].astype(np.float64)
    z = height * np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma**2))
    dz_dx = np.gradient(z, axis=1)
    dz_drow = np.gradient(z, axis=0)
    n = np.stack([-dz_dx, dz_drow, np.ones_like(z)], axis=-1)  # dz/dx = -nx/nz, dz/drow = +ny/nz
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return z, n


def analytic_shadow(size, d, height=30.0, sigma=7.0, centre=(60.0, 90.0), step=0.05):
    """Whether the plate pixel (z = 0 there) sees the light: a fine march on the analytic bump."""
    flat = math.hypot(d[0], d[1])
    ux, uy, rise = d[0] / flat, -d[1] / flat, d[2] / flat
    rows, cols = np.mgrid[0:size[0], 0:size[1]].astype(np.float64)
    z0 = height * np.exp(-((rows - centre[0]) ** 2 + (cols - centre[1]) ** 2) / (2 * sigma**2))
    shadow = np.zeros(size, bool)
    for t in np.arange(step, 4 * sigma + math.hypot(*size), step):
        r, c = rows + t * uy, cols + t * ux
        zq = height * np.exp(-((r - centre[0]) ** 2 + (c - centre[1]) ** 2) / (2 * sigma**2))
        shadow |= zq > z0 + t * rise
        if z0.min() + t * rise > height:
            break
    return shadow


def test_height_from_normals_gives_back_the_surface():
    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    got = SH.height_from_normals(n, mask)
    want = z - z.mean()
    assert np.abs(got - want).max() < 0.5  # of a 30 px bump (central differences, no clamp)
    # two parts: each gets mean 0 of its own; nothing outside
    mask[:, 70:72] = False
    got = SH.height_from_normals(n, mask)
    assert got[~mask].max() == 0 and abs(got[:, :70].mean()) < 1e-9 and abs(got[:, 72:].mean()) < 1e-9


def test_a_known_cast_shadow_is_reproduced():
    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    d = direction(0.0, 25.0)  # from the right, low: the bump's shadow falls to its left
    want = analytic_shadow(z.shape, d)
    plate = z < 0.05  # the plate around the bump
    for height in (z, None):  # the exact surface, and the one integrated from the normals
        V = SH.visibility(n, mask, d, height=height)
        got = V < 0.5
        wrong = (got != want) & plate
        assert want[plate].sum() > 400
        assert wrong.sum() < 0.05 * want[plate].sum(), (wrong.sum(), want[plate].sum())
        assert V[60, 35:62].max() == 0.0 and V[60, 130:].min() == 1.0  # deep in the shadow; the lit side
        assert V[10, :].min() == 1.0  # beside the shadow


def test_the_light_facing_side_and_a_frontal_light_see_everything():
    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    dn = n @ direction(0.0, 25.0)
    V = SH.visibility(n, mask, direction(0.0, 25.0), height=z)
    # the bump's own light side is not shadowed by the surface it lies on (however steep)
    cols = np.arange(z.shape[1])[None, :].repeat(z.shape[0], 0)
    front = (cols >= 90) & (dn > math.sin(math.radians(3 * LIGHT_RADIUS_DEG)))
    assert front.sum() > 5000 and V[front].min() > 0.999
    np.testing.assert_array_equal(SH.visibility(n, mask, [0.0, 0.0, 1.0]), 1.0)


def test_horizon_kernel_matches_its_naive_twin(rng):
    z, n = bump_scene(size=(50, 70), height=15.0, sigma=5.0, centre=(25.0, 40.0))
    z = z + 0.5 * rng.standard_normal(z.shape)
    mask = np.ones(z.shape, bool)
    mask[5:12, 10:30] = False  # a hole: nothing there occludes
    mask[:, -3:] = False
    beta = math.radians(2.0)
    for d in (direction(0.0, 25.0), direction(130.0, 40.0), direction(-100.0, 10.0), direction(45.0, -20.0)):
        flat = math.hypot(d[0], d[1])
        elev = math.atan2(d[2], flat)
        got = np.empty(z.shape, np.float32)
        K.horizon_visibility_kernel(z, mask.view(np.uint8), float(z[mask].max()), d[0] / flat, -d[1] / flat,
                                    math.tan(elev), elev, beta, got)
        np.testing.assert_allclose(got, naive.horizon_visibility(z, mask, d, beta), atol=1e-6)


def test_large_pictures_work_on_a_downsampled_grid(monkeypatch):
    from rgbnwarp.light import shadows

    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    d = direction(0.0, 25.0)
    full = SH.visibility(n, mask, d)
    monkeypatch.setattr(shadows, "WORK_PIXELS", z.size // 4)  # a factor of 2
    small = SH.visibility(n, mask, d)
    plate = z < 0.05
    assert np.mean((small < 0.5) != (full < 0.5)) < 0.01
    assert np.abs(small - full)[plate].mean() < 0.02
    h = SH.height_from_normals(n, mask)
    np.testing.assert_allclose(h, z - z.mean(), atol=1.5)


def split_inputs(rng):
    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    albedo = np.clip(0.5 + 0.1 * rng.standard_normal(z.shape + (3,)), 0.05, 1).astype(np.float32)
    old = Lighting(ambient=[0.03, 0.03, 0.04], direction=direction(0.0, 25.0), intensity=0.9, specular=0.3,
                   shininess=30.0)
    V_old = SH.visibility(n, mask, old.direction, height=z)
    img = SH.relight_split(albedo, n, np.tile(SH.NEUTRAL_SPLIT, z.shape + (1,)), old, visibility=V_old)
    return z, n.astype(np.float32), mask, albedo, img, old, V_old


def test_unshadow_and_relight_match_their_naive_twins(rng):
    z, n, mask, albedo, img, old, V_old = split_inputs(rng)
    split = SH.split_residue(img * (1 + 0.05 * rng.standard_normal(img.shape)).astype(np.float32), albedo, n,
                             old, mask)
    for gain in (None, (0.9, -0.3)):
        got = SH.unshadow_split(split.copy(), V_old, normals=n, direct_gain=gain)
        np.testing.assert_allclose(got, naive.unshadow_split(split, V_old, n, gain), rtol=1e-6, atol=1e-7)
        for colour in (None, (1.2, 1.0, 0.7)):  # white, and a warm light (Lighting.color)
            new = Lighting(ambient=old.ambient, direction=direction(150.0, 40.0), intensity=0.9, specular=0.3,
                           shininess=30.0, color=colour)
            V_new = SH.visibility(n, mask, new.direction, height=z)
            for carry in ((1.0, 1.0), (0.3, 0.1)):
                np.testing.assert_allclose(
                    SH.relight_split(albedo, n, got, new, carry=carry, visibility=V_new, direct_gain=gain),
                    naive.relight_split(albedo, n, got, new, mask, carry, V_new, gain), atol=3e-6)
    # no visibility and no gain: the same bits as before they existed
    np.testing.assert_array_equal(SH.relight_split(albedo, n, split, old, visibility=None, direct_gain=None),
                                  SH.relight_split(albedo, n, split, old))


def test_the_old_cast_shadow_is_not_carried_and_the_new_one_is_made(rng):
    # rendered with the model times the true visibility: relighting to another light must give
    # that light's render (its own cast shadow, none of the old one's), also from the normals alone
    z, n, mask, albedo, img, old, V_old = split_inputs(rng)
    rgbn = RGBNImage(albedo, n, img, mask)
    new_dir = direction(150.0, 40.0)
    new = Lighting(ambient=old.ambient, direction=new_dir, intensity=0.9, specular=0.3, shininess=30.0)
    res = warp(rgbn, Sketch([], STROKES), lighting=old, light=new_dir, fill="none")
    V_new = SH.visibility(n, mask, new_dir)
    want = SH.relight_split(albedo, n, np.tile(SH.NEUTRAL_SPLIT, z.shape + (1,)), new, visibility=V_new)
    old_shadow = (V_old < 0.01) & (V_new > 0.99)
    new_shadow = (V_new < 0.01) & (n @ new_dir > 0.2)
    assert old_shadow.sum() > 300 and new_shadow.sum() > 100
    err = np.abs(res.result - want).max(-1)
    assert err[old_shadow].max() < 1e-4  # lit now: the old darkness is gone
    assert err[new_shadow].max() < 1e-4  # the new shadow is there
    assert err.mean() < 1e-4
    # without the shadow model the old shadow would stay dark at a small light change
    near = Lighting(ambient=old.ambient, direction=direction(20.0, 25.0), intensity=0.9)
    split = SH.split_residue(img, albedo, n, old, mask)
    plain = SH.relight_split(albedo, n, split, near, carry=SH.light_change_carry(old, near))
    moved = (V_old < 0.01) & (SH.visibility(n, mask, near.direction) > 0.99) & (n @ near.direction > 0.3)
    assert moved.sum() > 50
    res = warp(rgbn, Sketch([], STROKES), lighting=old, light=near.direction, fill="none")
    assert (res.result - plain).min(-1)[moved].mean() > 0.1


def test_same_light_gives_the_picture_back_exactly(rng):
    z, n, mask, albedo, img, old, V_old = split_inputs(rng)
    rgbn = RGBNImage(albedo, n, img, mask)
    res = warp(rgbn, Sketch([], STROKES), lighting=old, light=old.direction, fill="none")
    np.testing.assert_array_equal(res.result, img)
    assert res.report["direct_gain"] is None
    # a direction rounded on its way (1e-6 rad off: the editor's page) is the same light; one
    # moved by SAME_LIGHT_ANGLE's double is a new one, whose carry is below 1
    tilt = np.cross(old.direction, (0.0, 0.0, 1.0))
    tilt /= np.linalg.norm(tilt)
    for angle, same in ((1e-6, True), (2 * SH.SAME_LIGHT_ANGLE, False)):
        moved = np.cos(angle) * old.direction + np.sin(angle) * tilt
        carry = SH.light_change_carry(old, Lighting(ambient=old.ambient, direction=moved, intensity=1.0))
        assert (carry == (1.0, 1.0)) == same, (angle, carry)
    res = warp(rgbn, Sketch([], STROKES), lighting=old, light=np.cos(1e-6) * old.direction + np.sin(1e-6) * tilt,
               fill="none")
    assert res.report["direct_gain"] is None  # (not unshadowed: the same light)
    np.testing.assert_allclose(res.result, img, rtol=0, atol=2e-6)


def test_direct_gain_recovers_a_view_dependent_albedo_error(rng):
    z, n, mask, albedo, img, old, V_old = split_inputs(rng)
    c, q = 0.85, -0.4
    # the albedo buffer misses a factor c n_z^q of the direct light (the photo has it)
    photo = SH.relight_split(albedo, n, np.tile(SH.NEUTRAL_SPLIT, z.shape + (1,)), old, visibility=V_old,
                             direct_gain=(c, q))
    got = SH.direct_gain(photo, albedo, n, old, mask=mask, visibility=V_old)
    np.testing.assert_allclose(got, (c, q), atol=2e-3)
    np.testing.assert_allclose(SH.direct_gain(img, albedo, n, old, mask=mask, visibility=V_old), (1.0, 0.0),
                               atol=1e-6)
    # fewer than 50 usable pixels: no gain
    few = np.zeros_like(mask)
    few[0, :10] = True
    assert SH.direct_gain(photo, albedo, n, old, mask=few) == (1.0, 0.0)


def test_errors():
    z, n = bump_scene(size=(20, 30))
    mask = np.ones(z.shape, bool)
    with pytest.raises(InputError, match=r"direction: needs a non-zero 3-vector toward the light"):
        SH.visibility(n, mask, [0, 0, 0])
    with pytest.raises(InputError, match=r"mask: needs a bool array of shape \(20, 30\)"):
        SH.visibility(n, mask.astype(np.uint8), [0, 0, 1])
    with pytest.raises(InputError, match=r"height: needs shape \(20, 30\)"):
        SH.visibility(n, mask, [1, 0, 1], height=np.zeros((3, 3)))
    split = np.tile(SH.NEUTRAL_SPLIT, z.shape + (1,))
    light = Lighting(ambient=[0, 0, 0], direction=[0, 0, 1], intensity=1.0)
    albedo = np.full(z.shape + (3,), 0.5, np.float32)
    with pytest.raises(InputError, match=r"visibility: needs shape \(20, 30\)"):
        SH.relight_split(albedo, n, split, light, visibility=np.ones((2, 2)))
    with pytest.raises(InputError, match=r"visibility: needs floats in \[0, 1\]"):
        SH.relight_split(albedo, n, split, light, visibility=np.full(z.shape, 2.0))
    with pytest.raises(InputError, match=r"direct_gain: needs c > 0"):
        SH.relight_split(albedo, n, split, light, direct_gain=(0.0, 1.0))
    with pytest.raises(InputError, match=r"direct_gain needs the normals"):
        SH.unshadow_split(split.copy(), np.ones(z.shape), direct_gain=(1.0, 0.1))
    with pytest.raises(InputError, match=r"split: needs a writable C-contiguous float32"):
        SH.unshadow_split(split.astype(np.float64), np.ones(z.shape))


def test_pcg_kernel_matches_its_naive_twin(rng):
    import scipy.sparse as sp

    n = 300
    lap = sp.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    M = (lap + sp.diags(rng.uniform(0.01, 0.1, n))).tocsr()
    b = rng.standard_normal(n)
    x0 = rng.standard_normal(n)
    for steps in (0, 1, 7, 40):
        x = x0.copy()
        scratch = [np.empty(n) for _ in range(4)]
        K.pcg_csr_kernel(M.indptr.astype(np.int64), M.indices.astype(np.int64), M.data, b, x, steps, *scratch)
        np.testing.assert_allclose(x, naive.pcg(M, b, x0, steps), rtol=1e-9, atol=1e-9)


def test_the_two_grid_height_matches_the_direct_solve(monkeypatch):
    from rgbnwarp.light import shadows

    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    mask[:8, :20] = False
    direct = SH.height_from_normals(n, mask)
    monkeypatch.setattr(shadows, "DIRECT_PIXELS", z.size // 16)  # coarse grid 1/4, then CG
    two_grid = SH.height_from_normals(n, mask)
    assert np.abs(two_grid - direct)[mask].max() < 0.3  # of a 30 px bump
    V0 = SH.visibility(n, mask, direction(0.0, 25.0), height=direct)
    V1 = SH.visibility(n, mask, direction(0.0, 25.0), height=two_grid)
    assert np.mean((V0 < 0.5) != (V1 < 0.5)) < 0.003


def test_real_photo_relit_with_cast_shadows_beats_the_oracle_and_the_model(data_dir):
    # cat, photo 024 relit under photo 089's calibrated light (71 degrees away): the cat's head
    # and paw cast shadows on its body that the local model does not know
    import sys
    from pathlib import Path

    from rgbnwarp.sketch import load as load_sketch

    bench = Path(__file__).resolve().parents[2] / "benchmarks"
    sys.path.insert(0, str(bench))
    from light_diligent import load_photo

    albedo, normals, radiance, sat_j, _ = load_photo(data_dir / "cat", "024")
    _, _, photo_k, sat_k, light_k = load_photo(data_dir / "cat", "089")
    mask = np.linalg.norm(normals, axis=-1) > 0
    rgbn = RGBNImage(albedo.astype(np.float32), normals.astype(np.float32), radiance.astype(np.float32), mask,
                     saturated=sat_j)
    strokes = load_sketch(bench / "sketches" / "cat_024.json").light
    hl, mt = SH.stroke_pixels(strokes, rgbn.shape)
    est = SH.estimate_lighting(rgbn.albedo, rgbn.normals, rgbn.shaded, hl, mt, mask=mask, saturated=sat_j)
    res = warp(rgbn, Sketch([], strokes), lighting=est, light=light_k, fill="none")
    sel = np.repeat((mask & ~sat_j & ~sat_k)[..., None], 3, axis=2)

    def err(x):
        return float(np.abs(x - photo_k)[sel].sum() / np.abs(photo_k)[sel].sum())

    oracle = albedo * np.maximum(normals @ light_k, 0.0)[..., None]
    model = SH.shade(rgbn.albedo, rgbn.normals, res.new_lighting)
    assert err(res.result) < 0.95 * err(oracle) and err(res.result) < 0.95 * err(model)  # 0.90x, 0.91x
    assert res.result[mask].min() >= 0
    # the shadows it casts are in the photo: the predicted cast shadow is dark there
    seen = SH.visibility(rgbn.normals, mask, light_k)
    cast = mask & (seen < 0.01) & (normals @ light_k > 0.2) & ~sat_k
    assert cast.sum() > 200
    lit = mask & (seen > 0.99) & (normals @ light_k > 0.2) & ~sat_k
    assert np.median(photo_k[cast].mean(-1)) < 0.25 * np.median(photo_k[lit].mean(-1))
    np.testing.assert_array_equal(res.result[~mask], rgbn.shaded[~mask])


def test_the_surface_of_the_same_normals_is_integrated_once(monkeypatch):
    from rgbnwarp.light import shadows
    from rgbnwarp._shared.recent import Recent

    monkeypatch.setattr(shadows, "_HEIGHTS", Recent(4))  # (nothing remembered from other tests)
    monkeypatch.setattr(shadows, "_SEEN", Recent(8))

    z, n = bump_scene(size=(40, 50), height=10.0, sigma=4.0, centre=(20.0, 25.0))
    mask = np.ones(z.shape, bool)
    calls = []
    real = shadows._integrate
    monkeypatch.setattr(shadows, "_integrate", lambda *a: calls.append(1) or real(*a))
    first = SH.height_from_normals(n, mask)
    first[:] = 0.0  # the caller's copy: the remembered one is not changed
    again = SH.height_from_normals(n, mask)
    assert len(calls) == 1 and np.abs(again).max() > 1
    SH.visibility(n, mask, direction(0.0, 30.0))
    assert len(calls) == 1
    n2 = n.copy()
    n2[5, 5] = [0.0, 0.0, 1.0]  # another surface
    SH.height_from_normals(n2, mask)
    assert len(calls) == 2


def test_a_light_s_shadows_are_marched_once_per_surface_and_light(monkeypatch):
    """visibility() remembers its march per surface and light: the same call marches once and
    gives the same values; a new light, other normals, or another mask with the same normals
    march again, each equal to the march without the memory."""
    from rgbnwarp._shared.recent import Recent
    from rgbnwarp.light import shadows

    monkeypatch.setattr(shadows, "_SEEN", Recent(8))  # (nothing remembered from other tests)
    monkeypatch.setattr(shadows, "_HEIGHTS", Recent(4))
    z, n = bump_scene()
    mask = np.ones(z.shape, bool)
    marches = []
    real = shadows._march
    monkeypatch.setattr(shadows, "_march", lambda *a: marches.append(1) or real(*a))
    d = direction(200.0, 25.0)
    first = SH.visibility(n, mask, d)
    first[:] = 0.5  # the caller's copy: the remembered one is not changed
    again = SH.visibility(n, mask, d)
    assert len(marches) == 1 and again.min() == 0.0 and again.max() == 1.0
    np.testing.assert_array_equal(again, SH.visibility(n, mask, d, height=SH.height_from_normals(n, mask)))
    SH.visibility(n, mask, direction(20.0, 25.0))
    assert len(marches) == 3  # (the call with height= marches without the memory)
    holed = n.copy()
    holed[60, 80] = 0.0  # a known pixel without a normal: another surface
    got = SH.visibility(holed, mask, d)
    assert len(marches) == 4
    np.testing.assert_array_equal(got, SH.visibility(holed, mask, d, height=SH.height_from_normals(holed, mask)))
    unmasked = mask.copy()
    unmasked[60, 80] = False  # the same normals, another mask (the march reads it)
    got = SH.visibility(holed, unmasked, d)
    assert len(marches) == 6
    np.testing.assert_array_equal(got, SH.visibility(holed, unmasked, d,
                                                     height=SH.height_from_normals(holed, unmasked)))


@pytest.mark.skipif(__import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 Numba threads")
def test_the_pcg_kernel_does_not_depend_on_the_threads(rng):
    """The products run in parallel, the dot products in one order: the same bits on 1 thread."""
    import numba
    import scipy.sparse as sp

    n = 5000
    lap = sp.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    M = (lap + sp.diags(rng.uniform(0.01, 0.1, n))).tocsr()
    b, x0 = rng.standard_normal(n), rng.standard_normal(n)
    runs = []
    threads = numba.get_num_threads()
    for count in (1, 2):
        numba.set_num_threads(count)
        try:
            x = x0.copy()
            K.pcg_csr_kernel(M.indptr.astype(np.int64), M.indices.astype(np.int64), M.data, b, x, 30,
                             *[np.empty(n) for _ in range(4)])
        finally:
            numba.set_num_threads(threads)
        runs.append(x)
    assert len(runs) == 2 and np.array_equal(runs[0], runs[1])


def _mg_levels(wx0, wy0, g0):
    from rgbnwarp.light import shadows

    h, w = wx0.shape
    shapes = [(h, w)]
    while max(shapes[-1]) > shadows.MG_COARSE:
        shapes.append((-(-shapes[-1][0] // 2), -(-shapes[-1][1] // 2)))
    shapes = np.array(shapes, np.int64)
    pad = w + 1
    off = (pad + np.concatenate([[0], np.cumsum(shapes[:, 0] * shapes[:, 1])])).astype(np.int64)
    total = int(off[-1]) + pad
    wx, wy = np.zeros(total), np.zeros(total)
    wx[pad:pad + h * w] = wx0.ravel()
    wy[pad:pad + h * w] = wy0.ravel()
    g = np.zeros(total)
    g[pad:pad + h * w] = g0.ravel()
    dg, inv = np.zeros(total), np.zeros(total)
    K.mg_levels_kernel(shapes, off, wx, wy, g, dg, inv)
    return shapes, off, wx, wy, g, dg, inv


def test_the_multigrid_levels_are_the_galerkin_coarse_operators():
    rng = np.random.default_rng(3)
    h, w = 13, 10  # odd: the last coarse row aggregates one fine row
    m = rng.random((h, w)) > 0.2
    wx0 = np.zeros((h, w))
    wy0 = np.zeros((h, w))
    wx0[:, :-1] = m[:, :-1] & m[:, 1:]
    wy0[:-1] = m[:-1] & m[1:]
    g0 = np.where(rng.random((h, w)) > 0.7, rng.integers(1, 3, (h, w)), 0).astype(np.float64)  # Dirichlet
    shapes, off, wx, wy, g, dg, inv = _mg_levels(wx0, wy0, g0)
    fx, fy, fg = wx0, wy0, g0
    level0 = naive.coarse_laplacian_weights(fx, fy, fg, 1)  # factor 1: level 0's own diagonal
    np.testing.assert_array_equal(dg[off[0]:off[1]].reshape(h, w), level0[2])
    for k in range(1, len(shapes)):
        cx, cy, cd, cg = naive.coarse_laplacian_weights(fx, fy, fg)
        hc, wc = shapes[k]
        got = lambda a: a[off[k]:off[k + 1]].reshape(hc, wc)  # noqa: E731
        np.testing.assert_array_equal(got(wx), cx)
        np.testing.assert_array_equal(got(wy), cy)
        np.testing.assert_array_equal(got(dg), cd)
        np.testing.assert_array_equal(got(g), cg)
        np.testing.assert_array_equal(got(inv), np.where(cd > 0, 1.0 / np.where(cd > 0, cd, 1.0), 0.0))
        fx, fy, fg = cx, cy, cg
    assert shapes[-1].max() <= 4 and np.all(dg[:off[0]] == 0) and np.all(wx[off[-1]:] == 0)


def test_the_multigrid_height_is_the_least_squares_height():
    from rgbnwarp.light import shadows

    rng = np.random.default_rng(5)
    z, n = bump_scene(size=(37, 45), height=12.0, sigma=6.0, centre=(18.0, 22.0))
    n = n + 0.05 * rng.standard_normal(n.shape)  # not integrable: a real least squares
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[5, 5] = (0.99, 0.0, 0.01)  # steeper than MAX_SLOPE: clamped alike
    n[5, 5] /= np.linalg.norm(n[5, 5])
    mask = np.ones(z.shape, bool)
    mask[:6, :9] = False
    mask[20, :] = False  # two 4-connected parts, each of mean 0
    mask[30:33, 40:43] = False
    got, steps = shadows.integrate_multigrid(n, mask)
    want = naive.height_least_squares(n, mask, shadows.MAX_SLOPE)
    assert 0 < steps < shadows.MG_MAX_ITER
    np.testing.assert_allclose(got, want, atol=1e-6)  # heights up to 12 px
    assert np.all(got[~mask] == 0)
    assert shadows._relative_residual(n, mask, got) <= shadows.MG_TOL
    # the direct solve's heights (its 1e-8 ridge aside), and the public entry
    np.testing.assert_allclose(shadows._integrate(n, mask), want, atol=1e-4)
    public = SH.height_from_normals(n, mask, solver="multigrid")
    np.testing.assert_allclose(public, want, atol=1e-6)


def test_the_multigrid_solver_falls_back_to_the_direct_solve_when_cg_stops_short(monkeypatch):
    from rgbnwarp.light import shadows

    z, n = bump_scene(size=(40, 50), height=10.0, sigma=6.0, centre=(20.0, 25.0))
    mask = np.ones(z.shape, bool)
    monkeypatch.setattr(shadows, "MG_MAX_ITER", 1)  # stops far from MG_TOL
    monkeypatch.setattr(shadows, "_HEIGHTS", shadows.Recent(4))
    got = SH.height_from_normals(n, mask, solver="multigrid")
    np.testing.assert_array_equal(got, shadows._integrate(n, mask) * 1.0)


def test_the_multigrid_solves_a_dirichlet_problem():
    from rgbnwarp.light import shadows

    rng = np.random.default_rng(11)
    h, w = 23, 31
    wx = np.zeros((h, w))
    wy = np.zeros((h, w))
    wx[:, :-1] = rng.random((h, w - 1)) + 0.5  # any positive weights
    wy[:-1] = rng.random((h - 1, w)) + 0.5
    ground = np.where(rng.random((h, w)) > 0.8, 1.0, 0.0)
    ground[0, 0] = 1.0
    rhs = rng.standard_normal((h, w))
    z, steps = shadows.solve_grid_laplacian(wx, wy, ground, rhs, tol=1e-12)
    # the same operator assembled densely
    idx = np.arange(h * w).reshape(h, w)
    L = np.diag(ground.ravel())
    for a, b, wt in ((idx[:, :-1], idx[:, 1:], wx[:, :-1]), (idx[:-1], idx[1:], wy[:-1])):
        for i, j, v in zip(a.ravel(), b.ravel(), wt.ravel()):
            L[i, j] -= v
            L[j, i] -= v
            L[i, i] += v
            L[j, j] += v
    np.testing.assert_allclose(z.ravel(), np.linalg.solve(L, rhs.ravel()), rtol=0, atol=1e-9)
    assert 0 < steps < shadows.MG_MAX_ITER


def test_an_unknown_solver_is_refused():
    z, n = bump_scene(size=(20, 20))
    with pytest.raises(InputError, match=r"solver: needs 'direct' or 'multigrid', got 'lu'"):
        SH.height_from_normals(n, np.ones(z.shape, bool), solver="lu")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_compiled_work_grid_is_the_block_means_of_the_normals(dtype):
    from rgbnwarp.light import shadows

    rng = np.random.default_rng(8)
    n = rng.standard_normal((50, 41, 3)).astype(dtype)  # 50 x 41: the last blocks are partial
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    mask = rng.random((50, 41)) > 0.3
    mask[:, :2] = False
    n[10:13, 10:13] = (0.0, 0.0, 1.0)
    n[10:13, 13:16] = (0.0, 0.0, -1.0)  # opposite normals side by side: blocks with short means
    for work in (50 * 41 // 9, 50 * 41 // 16 + 1):  # factor 3 and 4 (over mask's box)
        fast, small, box, factor = shadows._work_grid(n, mask, work, compiled=True)
        want_n, want_m = naive.block_normals(np.where(mask[..., None], n, 0)[box].astype(np.float64),
                                             mask[box], factor)
        slow, slow_m, _, _ = shadows._work_grid(n, mask, work)
        assert factor in (3, 4)
        np.testing.assert_array_equal(small, want_m)
        np.testing.assert_allclose(fast, want_n, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(small, slow_m)
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
