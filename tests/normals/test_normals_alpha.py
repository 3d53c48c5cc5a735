"""A sprite's alpha in `estimate_normals`: the default mask, carried to the result."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp.errors import InputError
from rgbnwarp.light import Lighting, shade
from rgbnwarp.normals import estimate_normals

LIGHT = Lighting(ambient=[0.05] * 3, direction=[-0.4, 0.3, 0.87], intensity=0.8)


def sprite(n=80, radius=30.0):
    yy, xx = np.mgrid[:n, :n].astype(np.float64)
    r2 = (xx - n / 2) ** 2 + (yy - n / 2) ** 2
    mask = r2 < radius * radius
    nz = np.sqrt(np.maximum(0.0, 1 - r2 / radius**2))
    normals = np.where(mask[..., None], np.stack([(xx - n / 2) / radius, -(yy - n / 2) / radius, nz], -1), 0.0)
    albedo = np.repeat(np.where(mask[..., None], 0.7, 0.0), 3, axis=2).astype(np.float32)
    photo = shade(albedo, normals.astype(np.float32), LIGHT)
    alpha = np.where(mask, 1.0, 0.0).astype(np.float32)
    alpha[mask & (r2 > (radius - 1.5) ** 2)] = 0.4  # a soft rim
    photo[~mask] = [1.0, 0.0, 1.0]  # colour under full transparency has no effect
    return np.concatenate([photo, alpha[..., None]], axis=2), mask, alpha


def test_the_alpha_is_the_default_mask_and_is_carried():
    rgba, mask, alpha = sprite()
    res = estimate_normals(rgba, lighting=LIGHT)
    assert np.array_equal(res.rgbn.mask, alpha > 0)
    assert np.array_equal(res.rgbn.alpha, alpha) and res.rgbn.shaded.shape == mask.shape + (3,)
    # the same as the opaque photo with the mask given
    opaque = estimate_normals(np.ascontiguousarray(rgba[..., :3]), alpha > 0, lighting=LIGHT)
    assert opaque.rgbn.alpha is None
    np.testing.assert_array_equal(res.rgbn.normals, opaque.rgbn.normals)
    np.testing.assert_allclose(res.rgbn.albedo, opaque.rgbn.albedo, atol=0)


def test_a_given_mask_wins_over_the_alpha():
    rgba, mask, alpha = sprite()
    res = estimate_normals(rgba, alpha >= 1.0, lighting=LIGHT, refine=False)
    assert np.array_equal(res.rgbn.mask, alpha >= 1.0) and np.array_equal(res.rgbn.alpha, alpha)


def test_no_mask_and_no_alpha_is_refused():
    rgba, _, _ = sprite()
    with pytest.raises(InputError, match=r"^mask: not given, and shaded has no alpha channel to take it "
                                         r"from; give the object's silhouette"):
        estimate_normals(np.ascontiguousarray(rgba[..., :3]), lighting=LIGHT)


def test_an_alpha_outside_0_1_is_refused():
    rgba, _, _ = sprite()
    rgba[0, 0, 3] = 1.5
    with pytest.raises(InputError, match=r"^shaded: its alpha channel must hold finite values in \[0, 1\]"):
        estimate_normals(rgba, lighting=LIGHT)
