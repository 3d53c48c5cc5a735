"""Composition, seam mask and uncovered-region fill (rgbnwarp.compose, paper section 7)."""

from __future__ import annotations

import numpy as np
import pytest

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


@pytest.mark.parametrize("method", ["membrane", "telea", "ns"])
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
    with pytest.raises(InputError, match=r"fill method must be one of membrane, telea, ns, none, got 'blur'"):
        C.fill_uncovered(image, gamma, "blur")
    with pytest.raises(InputError, match=r"uncovered mask has shape \(4, 4\)"):
        C.fill_uncovered(image, np.zeros((4, 4), bool))


# -- the pipeline's fused relit step -----------------------------------------------------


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


@pytest.mark.parametrize("method", ["membrane", "telea", "ns"])
def test_fill_also_fills_each_picture_as_its_own_call(method):
    """also=: the colour warp and the relit result share Γ's geometry; each picture comes out
    bit for bit as its own call fills it (its own values, the same seeded grain), a grey
    (H, W) picture too; a bad extra picture is refused before anything is written."""
    rng = np.random.default_rng(11)
    h, w = 90, 120
    yy, xx = np.mgrid[0:h, 0:w]
    old = (xx - 60) ** 2 + (yy - 45) ** 2 < 35 ** 2
    new = (xx - 60) ** 2 + (yy - 45) ** 2 < 24 ** 2
    gamma = old & ~new
    pictures = [(0.3 + 0.05 * rng.standard_normal((h, w, 3))).astype(np.float32) for _ in range(2)]
    pictures.append((0.5 + 0.05 * rng.standard_normal((h, w))).astype(np.float32))
    for p in pictures:
        p[new] = 0.8
    want = [C.fill_uncovered(p, gamma, method, exclude=new, seed=3) for p in pictures]
    got = [p.copy() for p in pictures]
    C.fill_uncovered(got[0], gamma, method, out=got[0], exclude=new, seed=3, also=got[1:])
    for g, wnt in zip(got, want):
        assert g.tobytes() == wnt.tobytes()
    keep = pictures[0].copy()
    with pytest.raises(InputError, match=r"fill_uncovered\(also=\.\.\.\)\[0\] must be a writable float32 "
                                         r"array of size 90x120 \(filled in place\), got float64"):
        C.fill_uncovered(keep, gamma, method, out=keep, exclude=new, also=[np.zeros((h, w, 3))])
    assert keep.tobytes() == pictures[0].tobytes()
