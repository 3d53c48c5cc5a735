"""Composition, seam mask and uncovered-region fill (rgbnwarp.compose, paper section 7)."""

from __future__ import annotations

import numpy as np
import pytest

import naive
from rgbnwarp import compose as C
from rgbnwarp.errors import InputError


def test_paste_leaves_everything_outside_the_region_bit_identical(rng):
    base = rng.random((20, 30, 3)).astype(np.float32)
    patch = rng.random((5, 6, 3)).astype(np.float32)
    region = rng.random((5, 6)) > 0.5
    out = C.paste(base, patch, region, origin=(10, 4))
    view = out[4:9, 10:16]
    np.testing.assert_array_equal(view[region], patch[region])
    untouched = np.ones((20, 30), bool)
    untouched[4:9, 10:16] = ~region
    assert out[untouched].tobytes() == base[untouched].tobytes()
    with pytest.raises(InputError, match=r"window 6x5 at \(x=27, y=4\) does not fit inside the 30x20"):
        C.paste(base, patch, region, origin=(27, 4))


def test_compose_relit_adds_the_residue_and_falls_back_to_the_colour_warp(rng):
    original = rng.random((8, 8, 3)).astype(np.float32)
    relit = rng.random((4, 4, 3)).astype(np.float32)
    residue = (rng.random((4, 4, 3)) - 0.5).astype(np.float32) * 0.1
    fallback = rng.random((4, 4, 3)).astype(np.float32)
    region = np.ones((4, 4), bool)
    region[0, 0] = False
    known = np.ones((4, 4), bool)
    known[3, 3] = False
    out = C.compose_relit(original, relit, residue, region, known=known, fallback=fallback,
                          origin=(2, 2))
    np.testing.assert_array_equal(out[4, 4], relit[2, 2] + residue[2, 2])
    np.testing.assert_array_equal(out[5, 5], fallback[3, 3])
    np.testing.assert_array_equal(out[2, 2], original[2, 2])
    with pytest.raises(InputError, match=r"1 pixels of the target region read unknown albedo/normals; "
                                         r"pass fallback="):
        C.compose_relit(original, relit, residue, region, known=known, origin=(2, 2))


def test_seam_mask_is_one_on_the_curve_and_falls_off_over_the_width():
    line = np.array([[2.0, 10.0], [37.0, 10.0]])
    alpha = C.seam_mask((21, 40), [line], width=4.0)
    assert alpha.dtype == np.float32
    np.testing.assert_allclose(alpha[10, 5:35], 1.0)
    np.testing.assert_allclose(alpha[12, 5:35], 0.5, atol=1e-3)
    np.testing.assert_allclose(alpha[11, 20], 0.75, atol=1e-3)
    assert np.all(alpha[15:] == 0) and np.all(alpha[:6] == 0)
    outside = np.zeros((21, 40), bool)
    outside[20, 39] = True
    alpha = C.seam_mask((21, 40), [], outside=outside, width=2.0)
    assert alpha[20, 39] == 1.0 and alpha[20, 38] == pytest.approx(0.5, abs=1e-3)
    assert C.seam_mask((5, 5), []).max() == 0.0
    with pytest.raises(InputError, match=r"seam width must be a positive number of pixels, got 0"):
        C.seam_mask((5, 5), [line], width=0)


@pytest.mark.parametrize("method", ["telea", "ns"])
def test_fill_uncovered_changes_only_gamma_and_continues_the_surroundings(method):
    y, x = np.mgrid[0:40, 0:60].astype(np.float32)
    ramp = np.stack([x / 60, y / 40, 0.3 + 0 * x], axis=-1).astype(np.float32)
    image = ramp.copy()
    gamma = np.zeros((40, 60), bool)
    gamma[15:25, 20:32] = True
    image[gamma] = 5.0  # the ghost of the object that moved away
    out = C.fill_uncovered(image, gamma, method)
    assert out[~gamma].tobytes() == image[~gamma].tobytes()
    assert np.abs(out[gamma] - ramp[gamma]).max() < 0.08
    np.testing.assert_allclose(out[gamma][:, 2], 0.3, atol=1e-4)


def test_fill_none_and_bad_method():
    image = np.ones((5, 5, 3), np.float32)
    gamma = np.zeros((5, 5), bool)
    gamma[2, 2] = True
    image[2, 2] = 0.0
    np.testing.assert_array_equal(C.fill_uncovered(image, gamma, "none"), image)
    with pytest.raises(InputError, match=r"fill method must be one of telea, ns, none, got 'blur'"):
        C.fill_uncovered(image, gamma, "blur")
    with pytest.raises(InputError, match=r"uncovered mask has shape \(4, 4\)"):
        C.fill_uncovered(image, np.zeros((4, 4), bool))


# -- the pipeline's fused relit step -----------------------------------------------------


def relit_scene(rng, shape=(40, 50)):
    """Buffers known on a disc, with a real shading model, and a lighting."""
    from rgbnwarp import shading as SH

    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (x - 24.0) / 16.0, -(y - 20.0) / 16.0
    known = u * u + v * v < 1.0
    nz = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, 1.0))
    normals = np.where(known[..., None], np.stack([u, v, nz], axis=-1), 0.0).astype(np.float32)
    normals[known & (nz == 0)] = [1.0, 0.0, 0.0]
    albedo = np.where(known[..., None], rng.uniform(0.2, 0.9, (h, w, 3)), 0.0).astype(np.float32)
    lighting = SH.Lighting(ambient=[0.05, 0.06, 0.07], direction=[0.3, 0.5, 0.81], intensity=0.9,
                           specular=0.4, shininess=25.0)
    shaded = (SH.shade(albedo, normals, lighting) + rng.normal(0, 0.01, (h, w, 3))).astype(np.float32)
    residue = np.where(known[..., None], SH.residue(shaded, albedo, normals, lighting), 0.0)
    src = C.RelitBuffers(shaded, (shaded + 0.01).astype(np.float32), albedo,
                         residue.astype(np.float32), normals, known)
    return src, lighting


def step_inputs(rng, shape=(22, 30)):
    F = rng.normal(0.0, 2.0, size=shape + (2,))
    F[0, :2] = [[-60.0, 0.0], [0.0, 70.0]]  # reads beyond the picture
    J = rng.normal(0.0, 0.2, size=shape + (2, 2))
    J[2, 2:5, 1, 1] = -1.6  # folds
    region = rng.random(shape) > 0.25
    region[0, :2] = True
    region[2, 2:5] = True
    return F, J, region


@pytest.mark.parametrize("prev_is_color", [True, False])
def test_fused_relit_step_equals_the_separate_functions(rng, prev_is_color):
    """warp_relit_step + relight_step give the bits the pipeline got from warp_colors,
    warp_masked, warp_normals, shade, compose_relit and paste one after the other."""
    from rgbnwarp import deform as D
    from rgbnwarp import shading as SH

    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    dst = src.copy()
    outside, min_det, n_folded = C.warp_relit_step(src, dst, F, J, region, origin=origin,
                                                   prev_is_color=prev_is_color)
    C.relight_step(dst, region, lighting, origin=origin)

    m = D.identity_map(region.shape, origin=origin) + F
    jac = J + np.eye(2)
    color_w, out_w = D.warp_colors(src.color, m, region=region)
    prev_w = color_w if prev_is_color else D.warp_colors(src.result, m, region=region)[0]
    material = np.concatenate([src.albedo, src.residue], axis=2)
    material_w, known_w = D.warp_masked(material, src.known, m, region=region)
    normals_w = D.warp_normals(src.normals, m, jac, known=src.known, region=region)
    known_w &= (normals_w != 0).any(axis=2)
    relit_w = SH.shade(material_w[:, :, :3], normals_w, lighting)
    want = src.copy()
    C.compose_relit(want.result, relit_w, material_w[:, :, 3:], region, known=known_w,
                    fallback=prev_w, origin=origin, out=want.result)
    C.paste(want.color, color_w, region, origin=origin, out=want.color)
    C.paste(want.albedo, np.ascontiguousarray(material_w[:, :, :3]), region, origin=origin,
            out=want.albedo)
    C.paste(want.residue, np.ascontiguousarray(material_w[:, :, 3:]), region, origin=origin,
            out=want.residue)
    C.paste(want.normals, normals_w, region, origin=origin, out=want.normals)
    C.paste(want.known, known_w, region, origin=origin, out=want.known)
    for name in ("color", "result", "albedo", "residue", "normals", "known"):
        assert getattr(dst, name).tobytes() == getattr(want, name).tobytes(), name
    np.testing.assert_array_equal(outside, out_w & region)
    assert outside[0, :2].all()
    assert (min_det, n_folded) == D.fold_count(jac, region, warn=False) and n_folded >= 3
    # the state outside the window, and in it off Λ, is the source's
    off = np.ones(src.known.shape, bool)
    off[9:31, 12:42][region] = False
    assert dst.result[off].tobytes() == src.result[off].tobytes()
    # unknown pixels of Λ got the warped previous result, known ones the model plus residue
    sub = dst.known[9:31, 12:42] & region
    assert sub.sum() > 100 and (region & ~dst.known[9:31, 12:42]).sum() > 20


def test_fused_relit_step_matches_the_numpy_twin(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    dst = src.copy()
    C.warp_relit_step(src, dst, F, J, region, origin=origin, prev_is_color=False)
    C.relight_step(dst, region, lighting, origin=origin)
    twin = naive.warp_relit_step_deform({n: getattr(src, n) for n in C._BUFFER_NAMES}, F, J,
                                        region, origin, lighting, prev_is_color=False)
    np.testing.assert_array_equal(dst.known, twin["known"])
    for name in ("color", "result", "albedo", "residue", "normals"):
        np.testing.assert_allclose(getattr(dst, name), twin[name], atol=2e-6, rtol=0, err_msg=name)


def test_fused_relit_step_refuses_aliased_or_bad_buffers(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    with pytest.raises(InputError, match=r"dst.color shares memory with src.color"):
        C.warp_relit_step(src, src, F, J, region)
    bad = src.copy()
    bad.normals = bad.normals.astype(np.float64)
    with pytest.raises(InputError, match=r"dst.normals must be a C-contiguous float32 array of shape "
                                         r"\(40, 50, 3\) \(written in place\), got float64"):
        C.warp_relit_step(src, bad, F, J, region)
    with pytest.raises(InputError, match=r"window 30x22 at \(x=30, y=0\) does not fit inside the 50x40"):
        C.warp_relit_step(src, src.copy(), F, J, region, origin=(30, 0))
    with pytest.raises(InputError, match=r"window 30x22 at \(x=0, y=30\) does not fit"):
        C.relight_step(src.copy(), region, lighting, origin=(0, 30))


def test_fill_in_place_equals_the_copying_fill():
    y, x = np.mgrid[0:30, 0:40].astype(np.float32)
    image = np.stack([x / 40, y / 30, 0.2 + 0 * x], axis=-1).astype(np.float32)
    gamma = np.zeros((30, 40), bool)
    gamma[10:18, 12:20] = True
    image[gamma] = 3.0
    want = C.fill_uncovered(image, gamma, "telea")
    inplace = image.copy()
    out = C.fill_uncovered(inplace, gamma, "telea", out=inplace)
    assert out is inplace and inplace.tobytes() == want.tobytes()
    with pytest.raises(InputError, match=r"fill_uncovered\(out=\.\.\.\) must be the image itself"):
        C.fill_uncovered(image, gamma, "telea", out=image.copy())


@pytest.mark.parametrize("width", [0.7, 1.0, 2.0, 2.5, 4.0])
def test_seam_mask_equals_the_exact_distance_transform(rng, width):
    """The seeds-splat path gives OpenCV's exact distance transform's bits, sparse or dense."""
    import cv2

    for density in (0.002, 0.02, 0.3):
        outside = rng.random((37, 53)) < density
        lines = [rng.uniform([0, 0], [53, 37], size=(6, 2))]
        got = C.seam_mask((37, 53), lines, outside=outside, width=width)
        seeds = np.zeros((37, 53), np.uint8)
        fixed = np.rint(lines[0] * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(seeds, [fixed], False, 255, 1, cv2.LINE_8, 4)
        seeds[outside] = 255
        dist = cv2.distanceTransform(np.where(seeds > 0, 0, 255).astype(np.uint8), cv2.DIST_L2,
                                     cv2.DIST_MASK_PRECISE)
        want = np.clip(1.0 - dist / np.float32(width), 0.0, 1.0).astype(np.float32)
        assert got.tobytes() == want.tobytes(), density


def test_gamma_fill_takes_the_background_side_and_its_grain():
    """Thinning: Γ between the shrunk object and a noisy background gets the background's mean and
    standard deviation (within 10 %), not a bright band pulled from the object."""
    rng = np.random.default_rng(7)
    h, w = 120, 160
    image = (0.3 + 0.04 * rng.standard_normal((h, w, 3))).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    old = (xx - 80) ** 2 + (yy - 60) ** 2 < 45 ** 2  # the object before the warp
    new = (xx - 80) ** 2 + (yy - 60) ** 2 < 30 ** 2  # after (Λ)
    image[new] = 0.9  # the (relit) object
    gamma = old & ~new
    ring = ((xx - 80) ** 2 + (yy - 60) ** 2 >= 47 ** 2) & ((xx - 80) ** 2 + (yy - 60) ** 2 < 57 ** 2)
    want_mean, want_std = image[ring].mean(axis=0), image[ring].std(axis=0)
    out = C.fill_uncovered(image, gamma, "telea", exclude=new)
    got_mean, got_std = out[gamma].mean(axis=0), out[gamma].std(axis=0)
    np.testing.assert_allclose(got_mean, want_mean, rtol=0.10)
    np.testing.assert_allclose(got_std, want_std, rtol=0.10)
    np.testing.assert_array_equal(out[~gamma], image[~gamma])
    # without excluding the object, the fill is pulled toward it (the halo this prevents)
    halo = C.fill_uncovered(image, gamma, "telea", noise=False)
    assert halo[gamma].mean() > 1.2 * want_mean.mean()
    # seeded: the same call gives the same pixels
    np.testing.assert_array_equal(C.fill_uncovered(image, gamma, "telea", exclude=new), out)
