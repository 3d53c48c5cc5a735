"""The compiled encoder of rgbnwarp._codec against its plain NumPy twin (same codes, to the bit)."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp import buffers as B
from rgbnwarp._codec import encode_codes


def naive_codes(values, dtype, top, srgb):
    """Clip to [0, 1] (NaN -> 0), sRGB-encode in float64 rounded to float32, scale, round half to even."""
    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    v = np.clip(v, 0.0, 1.0)
    if srgb:
        v = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1.0 / 2.4) - 0.055)
        v = v.astype(np.float32).astype(np.float64)
    return np.rint(v * top).astype(dtype)


@pytest.mark.parametrize("dtype, top", [(np.uint8, 255.0), (np.uint16, 65535.0)])
@pytest.mark.parametrize("srgb", [True, False])
def test_encoder_gives_the_twins_codes(dtype, top, srgb, rng):
    # every code's neighbourhood: values just below, at and above each rounding boundary
    codes = np.arange(int(top) + 1, dtype=np.float64) / top
    lin = B.srgb_to_linear(codes).astype(np.float64) if srgb else codes
    probes = np.concatenate([lin, np.nextafter(lin.astype(np.float32), 0), np.nextafter(lin.astype(np.float32), 2),
                             rng.uniform(-0.2, 1.2, 200_000), [np.nan, np.inf, -np.inf, 0.0031308, 1.0, 0.0]])
    values = probes.astype(np.float32).reshape(-1, 1, 1)
    got = encode_codes(values, dtype, top, srgb)
    assert got.dtype == dtype and got.shape == values.shape
    np.testing.assert_array_equal(got, naive_codes(values, dtype, top, srgb))


def test_codes_round_trip_through_the_decoder():
    for dtype, top in (("uint8", 255.0), ("uint16", 65535.0)):
        lut = B._decode_lut(dtype, "srgb")
        back = encode_codes(lut, np.dtype(dtype), top, True)
        np.testing.assert_array_equal(back, np.arange(int(top) + 1))


def test_written_pictures_use_it(tmp_path, rng):
    img = rng.uniform(0, 1, (37, 53, 3)).astype(np.float32)
    B.write_image(tmp_path / "a.png", img, B.ImageEncoding("uint16", "srgb", 3, ".png"))
    stored = B.read_image(tmp_path / "a.png")[0]
    np.testing.assert_allclose(stored, img, atol=2e-4)
    rgba = np.concatenate([img, rng.uniform(0, 1, (37, 53, 1)).astype(np.float32)], axis=2)
    enc = B._encode(rgba, B.ImageEncoding("uint8", "srgb", 4, ".png"))
    np.testing.assert_array_equal(enc[:, :, 3], naive_codes(rgba[:, :, 3], np.uint8, 255.0, False))
    np.testing.assert_array_equal(enc[:, :, :3], naive_codes(rgba[:, :, :3], np.uint8, 255.0, True))
    np.testing.assert_array_equal(B.linear_to_srgb8(img), naive_codes(img, np.uint8, 255.0, True))


def naive_normal_codes(normals, dtype, top, flip_y):
    """The NumPy formulation write_normals used: rint((clip(n, -1, 1) + 1) * 0.5 * top), 0 where
    the vector is zero."""
    n = np.array(normals, dtype=np.float32)
    if flip_y:
        n[:, :, 1] *= -1.0
    zero = ~(n != 0).any(axis=2)
    stored = np.rint((np.clip(n, -1.0, 1.0) + 1.0) * 0.5 * top).astype(dtype)
    stored[zero] = 0
    return stored


@pytest.mark.parametrize("dtype, top", [(np.uint8, 255.0), (np.uint16, 65535.0)])
@pytest.mark.parametrize("flip_y", [False, True])
def test_normal_encoder_gives_the_twins_codes(dtype, top, flip_y, rng):
    from rgbnwarp._codec import encode_normal_codes

    n = rng.normal(size=(97, 61, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[::7, ::5] = 0.0  # unknown
    n[3, 4] = (1.5, -1.2, 0.0)  # beyond [-1, 1]: clipped
    n[5, 6] = (-0.0, 0.0, 1.0)
    np.testing.assert_array_equal(encode_normal_codes(n, np.dtype(dtype), top, flip_y),
                                  naive_normal_codes(n, dtype, top, flip_y))
