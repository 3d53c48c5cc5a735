"""The compiled encoder of rgbnwarp.io._codec against its plain NumPy twin (same codes, to the bit)."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp.io._codec import encode_codes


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
        lut = B.colour._decode_lut(dtype, "srgb")
        back = encode_codes(lut, np.dtype(dtype), top, True)
        np.testing.assert_array_equal(back, np.arange(int(top) + 1))


def test_written_pictures_use_it(tmp_path, rng):
    img = rng.uniform(0, 1, (37, 53, 3)).astype(np.float32)
    B.write_image(tmp_path / "a.png", img, B.ImageEncoding("uint16", "srgb", 3, ".png"))
    stored = B.read_image(tmp_path / "a.png")[0]
    np.testing.assert_allclose(stored, img, atol=2e-4)
    rgba = np.concatenate([img, rng.uniform(0, 1, (37, 53, 1)).astype(np.float32)], axis=2)
    enc = B.files._encode(rgba, B.ImageEncoding("uint8", "srgb", 4, ".png"))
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
    from rgbnwarp.io._codec import encode_normal_codes

    n = rng.normal(size=(97, 61, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[::7, ::5] = 0.0  # unknown
    n[3, 4] = (1.5, -1.2, 0.0)  # beyond [-1, 1]: clipped
    n[5, 6] = (-0.0, 0.0, 1.0)
    np.testing.assert_array_equal(encode_normal_codes(n, np.dtype(dtype), top, flip_y),
                                  naive_normal_codes(n, dtype, top, flip_y))


# -- decoding: the compiled passes against the NumPy formulations they replaced ---------------


def naive_read_normals(raw, top, flip_y):
    if top is not None:
        stored_zero = ~raw.any(axis=2)
        n = raw.astype(np.float32) * np.float32(2.0 / top) - np.float32(1.0)
    else:
        n = raw.astype(np.float32)
        stored_zero = ~(n != 0).any(axis=2)
    if flip_y:
        n[:, :, 1] *= -1.0
    norm = np.sqrt(np.einsum("...i,...i->...", n, n, dtype=np.float64))
    known = np.isfinite(norm) & (norm > 0) & ~stored_zero
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(known[:, :, None], n / norm[:, :, None], 0.0).astype(np.float32)
    far = int((np.abs(norm[known] - 1.0) > 0.2).sum())
    return n, known, far


@pytest.mark.parametrize("dtype, top", [(np.uint8, 255), (np.uint16, 65535), (np.float32, None)])
@pytest.mark.parametrize("flip_y", [False, True])
def test_normal_decoder_gives_the_numpy_values(dtype, top, flip_y, rng):
    from rgbnwarp.io._codec import decode_normals

    n = rng.normal(size=(83, 59, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n[::5, ::3] *= 0.5  # far from unit
    if top is None:
        raw = n.astype(np.float32)
        raw[1, 2] = np.nan
        raw[2, 3] = 0.0
        raw[3, 4] = (0.0, 0.0, 1e-8)  # tiny but a direction
        raw[4, 5] = (0.0, np.inf, 0.0)
        raw[5, 6] = (1e-30, 0.0, 1e-30)
    else:
        raw = np.rint((n + 1) / 2 * top).astype(dtype)
        raw[2, 3] = 0
    got = decode_normals(raw, top, flip_y)
    want = naive_read_normals(raw, top, flip_y)
    assert got[0].tobytes() == want[0].tobytes()
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2] == want[2]


def test_renormalise_gives_the_numpy_values_and_counts_the_bad(rng):
    from rgbnwarp.io._codec import renormalise

    n = rng.normal(size=(40, 30, 3)).astype(np.float32)
    mask = rng.random((40, 30)) < 0.7
    want = n.copy()
    norm = np.sqrt(np.einsum("...i,...i->...", want, want, dtype=np.float64))
    want[mask] = (want[mask] / norm[mask][:, None]).astype(np.float32)
    got = n.copy()
    assert renormalise(got, mask) == 0
    assert got.tobytes() == want.tobytes()
    got[0, 0] = 0.0
    mask[0, 0] = True
    assert renormalise(got, mask) == 1
    got[1, 1] = (3e-21, 0.0, 4e-21)  # tiny, finite and not zero: a direction like any other
    mask[1, 1] = True
    assert renormalise(got, mask) == 1 and np.allclose(got[1, 1], (0.6, 0.0, 0.8))


@pytest.mark.parametrize("dtype, top", [(np.uint8, 255), (np.uint16, 65535)])
@pytest.mark.parametrize("channels", [1, 3, 4])
def test_colour_decoder_gives_the_table_values_and_saturation(dtype, top, channels, rng):
    from rgbnwarp.io._codec import decode_colour

    raw = rng.integers(0, top + 1, size=(37, 41, channels)).astype(dtype)
    raw[0, 0] = top
    lut = B.colour._decode_lut(np.dtype(dtype).name, "srgb")
    image, sat = decode_colour(raw, lut, top)
    want = lut[raw]
    if channels == 4:
        want[:, :, 3] = raw[:, :, 3] / np.float32(top)
    assert image.tobytes() == want.tobytes()
    colour = raw[:, :, :3] if channels == 4 else raw
    np.testing.assert_array_equal(sat, (colour >= top).any(axis=2))


# -- the table encoder (large pictures) gives the formula's codes --------------------------------


def _table_codes(values, dtype, top, srgb):
    from rgbnwarp.io import _codec

    bucket, thresholds = _codec._tables(top)
    src = np.ascontiguousarray(values, dtype=np.float32)
    out = np.empty(src.shape, dtype=dtype)
    _codec._encode_srgb_table(src.view(np.int32), out, float(top), bucket, thresholds)
    return out


@pytest.mark.parametrize("dtype, top", [(np.uint8, 255.0), (np.uint16, 65535.0)])
def test_table_encoder_gives_the_formulas_codes(dtype, top, rng, monkeypatch):
    from rgbnwarp.io import _codec

    monkeypatch.setattr(_codec, "_TABLE_MIN", 0)
    _, thresholds = _codec._tables(top)
    # (encode_codes takes the table for 8-bit codes; 16-bit ones are checked through it here)
    if top > 255:
        monkeypatch.setattr(_codec, "encode_codes", _table_codes)
    # every code's first value and its neighbours (2 float32 steps either side)
    bits = thresholds[1:-1, None] + np.arange(-2, 3)[None, :]
    edges = np.clip(bits, 0, 0x3F800000).astype(np.int32).view(np.float32).ravel()
    # exhaustively around the formula's junction (0.0031308), where the two pieces meet
    j = np.float32(0.0031308).view(np.int32)
    junction = np.arange(j - 200_000, j + 200_000, dtype=np.int32).view(np.float32)
    special = np.array([0.0, -0.0, 1.0, 1.5, -1.0, np.inf, -np.inf, np.nan, -np.nan, 1e-45,
                        np.nextafter(np.float32(1), np.float32(0))], np.float32)
    values = np.concatenate([edges, junction, special, rng.random(200_000).astype(np.float32),
                             (rng.random(100_000) ** 6).astype(np.float32)])
    got = _codec.encode_codes(values, dtype, top, True)
    np.testing.assert_array_equal(got, naive_codes(values, dtype, top, True))


def test_load_rgbn_keeps_its_own_buffers_and_copies_the_callers(tmp_path):
    from rgbnwarp.apps.demo import render_scene

    rgbn, _ = render_scene((60, 80))
    albedo = rgbn.albedo.copy()
    albedo[~rgbn.mask] = 0.7  # outside the mask: the image zeroes its own copy, not this
    img = B.load_rgbn(albedo, rgbn.normals.copy(), rgbn.shaded.copy(), rgbn.mask)
    assert img.albedo is not albedo and (albedo[~rgbn.mask] == 0.7).all()
    assert (img.albedo[~rgbn.mask] == 0).all()
    paths = B.save_rgbn(rgbn, tmp_path)
    again = B.load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], paths["mask"])
    assert again.albedo.flags.c_contiguous and again.albedo.dtype == np.float32
    assert not B.image._OWNED
