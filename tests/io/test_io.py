"""RGBN buffers: files, encodings, normals, masks, limits (rgbnwarp.io)."""

from __future__ import annotations

import importlib.util
import struct
import zlib

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp.errors import ImageFileError, InputError, RGBNWarpWarning

HAVE_EXR = importlib.util.find_spec("OpenEXR") is not None


# -- sRGB ------------------------------------------------------------------------------


def test_srgb_formulas_are_the_iec_ones():
    assert abs(B.srgb_to_linear(0.5) - 0.21404114) < 1e-7
    assert abs(B.srgb_to_linear(0.04045) - 0.04045 / 12.92) < 1e-9
    assert abs(B.linear_to_srgb(0.0031308) - 0.0031308 * 12.92) < 1e-8
    assert abs(B.linear_to_srgb(0.21404114) - 0.5) < 1e-6
    v = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(B.linear_to_srgb(B.srgb_to_linear(v)), v, atol=1e-6)


# -- colour files ---------------------------------------------------------------------------


def test_png8_is_read_as_rgb_and_srgb_decoded(tmp_path):
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[0, 0] = [0, 0, 255]  # red in OpenCV's BGR order
    bgr[1, 2] = [128, 128, 128]
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), bgr)
    img, enc = B.read_image(path)
    assert enc == B.ImageEncoding("uint8", "srgb", 3, ".png")
    np.testing.assert_array_equal(img[0, 0], [1.0, 0.0, 0.0])
    np.testing.assert_allclose(img[1, 2], B.srgb_to_linear(128 / 255), atol=1e-7)
    lin, enc = B.read_image(path, colorspace="linear")
    assert enc.colorspace == "linear"
    np.testing.assert_allclose(lin[1, 2], 128 / 255, atol=1e-7)


@pytest.mark.parametrize("dtype,suffix", [("uint8", ".png"), ("uint16", ".png"), ("uint16", ".tif"),
                                          ("uint8", ".tiff")])
@pytest.mark.parametrize("space", ["srgb", "linear"])
def test_integer_round_trip_keeps_every_code(tmp_path, rng, dtype, suffix, space):
    top = 255 if dtype == "uint8" else 65535
    codes = rng.integers(0, top + 1, size=(7, 9, 3)).astype(dtype)
    path = tmp_path / f"in{suffix}"
    cv2.imwrite(str(path), codes[:, :, ::-1])
    img, enc = B.read_image(path, colorspace=space)
    assert (enc.dtype, enc.colorspace) == (dtype, space)
    out = tmp_path / f"out{suffix}"
    B.write_image(out, img, enc)
    np.testing.assert_array_equal(cv2.imread(str(out), cv2.IMREAD_UNCHANGED)[:, :, ::-1], codes)


def test_jpeg_and_float_tiff(tmp_path, rng):
    img = np.full((16, 16, 3), 0.25, np.float32)
    B.write_image(tmp_path / "a.jpg", img)
    back, enc = B.read_image(tmp_path / "a.jpg")
    assert enc.dtype == "uint8" and enc.colorspace == "srgb"
    np.testing.assert_allclose(back, 0.25, atol=0.01)
    f = rng.random((5, 6, 3)).astype(np.float32) * 3
    cv2.imwrite(str(tmp_path / "f.tif"), f[:, :, ::-1])
    back, enc = B.read_image(tmp_path / "f.tif")
    assert enc.dtype == "float32" and enc.colorspace == "linear"
    np.testing.assert_array_equal(back, f)


def test_npy_round_trip_and_grey(tmp_path, rng):
    f = rng.random((5, 6, 3)).astype(np.float32)
    B.write_image(tmp_path / "a.npy", f)
    back, enc = B.read_image(tmp_path / "a.npy")
    np.testing.assert_array_equal(back, f)
    assert enc.is_float and enc.suffix == ".npy"
    np.save(tmp_path / "g.npy", f[..., 0].astype(np.float64))
    back, enc = B.read_image(tmp_path / "g.npy")
    assert back.shape == (5, 6, 1) and enc.channels == 1


@pytest.mark.skipif(not HAVE_EXR, reason="the OpenEXR package is not installed")
def test_exr_round_trip(tmp_path, rng):
    f = (rng.random((5, 6, 3)) * 4).astype(np.float32)
    B.write_image(tmp_path / "a.exr", f)
    back, enc = B.read_image(tmp_path / "a.exr")
    np.testing.assert_array_equal(back, f)
    assert enc.dtype == "float32" and enc.suffix == ".exr"
    n = f / np.linalg.norm(f, axis=-1, keepdims=True)
    B.write_normals(tmp_path / "n.exr", n)
    back, known, _ = B.read_normals(tmp_path / "n.exr")
    np.testing.assert_allclose(back, n, atol=1e-6)
    assert known.all()


def test_exr_without_the_package_says_what_to_install(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "OpenEXR":
            raise ImportError("no OpenEXR")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    (tmp_path / "a.exr").write_bytes(b"v/1\x01")
    with pytest.raises(ImageFileError, match=r"a\.exr: reading or writing OpenEXR needs the "
                                             r"'OpenEXR' Python package.*pip install OpenEXR"):
        B.read_image(tmp_path / "a.exr")


def test_write_in_input_encoding_clips_and_float_png_becomes_16_bit(tmp_path):
    img = np.array([[[1.5, -0.2, 0.5]]], np.float32)
    B.write_image(tmp_path / "a.png", img, B.ImageEncoding("uint16", "linear", 3, ".png"))
    stored = cv2.imread(str(tmp_path / "a.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    assert stored.dtype == np.uint16 and stored.tolist() == [[[65535, 0, 32768]]]
    B.write_image(tmp_path / "b.png", img, B.LINEAR_FLOAT)
    back, enc = B.read_image(tmp_path / "b.png")
    assert enc == B.ImageEncoding("uint16", "srgb", 3, ".png")
    np.testing.assert_allclose(back[0, 0, 2], 0.5, atol=1e-4)


# -- normals -------------------------------------------------------------------------------------


def unit_normals(rng, shape=(6, 7)):
    n = rng.normal(size=shape + (3,))
    n[..., 2] = np.abs(n[..., 2])
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def test_png_normals_store_n_plus_one_over_two(tmp_path, rng):
    n = unit_normals(rng)
    n[0, 0] = 0.0  # unknown -> black
    B.write_normals(tmp_path / "n.png", n)
    stored = cv2.imread(str(tmp_path / "n.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    assert stored.dtype == np.uint16 and stored[0, 0].tolist() == [0, 0, 0]
    np.testing.assert_allclose(stored[1, 1] / 65535.0, (n[1, 1] + 1) / 2, atol=1e-5)
    back, known, _ = B.read_normals(tmp_path / "n.png")
    assert not known[0, 0] and known.sum() == n.shape[0] * n.shape[1] - 1
    np.testing.assert_allclose(back[known], n[known], atol=5e-5)
    np.testing.assert_allclose(np.linalg.norm(back[known], axis=-1), 1.0, atol=1e-6)


def test_directx_normals_flip_y(tmp_path, rng):
    n = unit_normals(rng)
    B.write_normals(tmp_path / "dx.png", n, normals_y="down",
                    encoding=B.ImageEncoding("uint8", "linear", 3, ".png"))
    stored = cv2.imread(str(tmp_path / "dx.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    np.testing.assert_allclose(stored[..., 1] / 255.0, (1 - n[..., 1]) / 2, atol=1 / 255)
    up, _, _ = B.read_normals(tmp_path / "dx.png")
    down, _, _ = B.read_normals(tmp_path / "dx.png", normals_y="down")
    np.testing.assert_allclose(down, n, atol=0.01)
    np.testing.assert_allclose(up[..., 1], -down[..., 1], atol=1e-6)


def test_a_colour_picture_read_as_normals_warns(tmp_path):
    grey = np.full((8, 8, 3), 140, np.uint8)
    cv2.imwrite(str(tmp_path / "photo.png"), grey)
    with pytest.warns(RGBNWarpWarning, match=r"photo\.png: 100% of the normals are far from unit"):
        B.read_normals(tmp_path / "photo.png")


def test_diligent_png_normals_match_the_float_copy(data_dir):
    png, known, _ = B.read_normals(data_dir / "ball" / "Normal_gt.png")
    npy, known2, _ = B.read_normals(data_dir / "ball" / "normal_gt.npy")
    both = known & known2
    assert both.sum() > 15000
    cos = np.clip(np.sum(png[both] * npy[both], axis=-1), -1, 1)
    assert np.degrees(np.arccos(cos)).mean() < 0.5


# -- load_rgbn -----------------------------------------------------------------------------------------


def write_rgbn(tmp_path, rng, shape=(6, 7)):
    albedo = rng.random(shape + (3,)).astype(np.float32)
    n = unit_normals(rng, shape)
    shaded = (rng.random(shape + (3,)) * 0.9).astype(np.float32)
    np.save(tmp_path / "albedo.npy", albedo)
    B.write_normals(tmp_path / "normals.png", n)
    B.write_image(tmp_path / "shaded.png", shaded)
    return albedo, n, shaded


def test_load_rgbn_from_files(tmp_path, rng):
    albedo, n, shaded = write_rgbn(tmp_path, rng)
    r = B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "normals.png", tmp_path / "shaded.png")
    assert r.shape == (6, 7) and r.mask.all() and r.has_normals
    np.testing.assert_array_equal(r.albedo, albedo)
    np.testing.assert_allclose(r.normals, n, atol=5e-5)
    np.testing.assert_allclose(r.shaded, shaded, atol=0.005)
    assert r.encoding.dtype == "uint8" and r.encoding.colorspace == "srgb"
    plain = B.load_rgbn(None, None, tmp_path / "shaded.png")
    assert not plain.has_normals and plain.albedo is None


def test_mask_limits_the_known_region(tmp_path, rng):
    _, n, _ = write_rgbn(tmp_path, rng)
    n[:, :3] = 0.0
    B.write_normals(tmp_path / "normals.png", n)
    mask = np.zeros((6, 7), np.uint8)
    mask[:, 3:] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    r = B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "normals.png", tmp_path / "shaded.png",
                    tmp_path / "mask.png")
    assert r.mask.sum() == 6 * 4
    assert np.all(r.albedo[:, :3] == 0) and np.all(r.normals[:, :3] == 0)
    with pytest.raises(InputError, match=r"normals '.*normals\.png': 18 pixels have zero normals "
                                         r"and no mask was given .*give a mask"):
        B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "normals.png", tmp_path / "shaded.png")
    mask[:, 2] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    with pytest.raises(InputError, match=r"6 pixels have zero normals inside the mask "
                                         r"'.*mask\.png' \(first at x=2, y=0\)"):
        B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "normals.png", tmp_path / "shaded.png",
                    tmp_path / "mask.png")


def test_nan_normals_inside_the_mask_are_refused(rng):
    n = unit_normals(rng, (4, 4))
    n[1, 2] = np.nan
    with pytest.raises(InputError, match=r"1 pixels have NaN or infinite normals .*x=2, y=1"):
        B.RGBNImage(np.ones((4, 4, 3)), n, np.ones((4, 4, 3)) * 0.5)


def test_decoded_normals_are_validated_once_and_unknown_ones_in_the_mask_refused(tmp_path):
    """load_rgbn keeps read_normals' unit vectors as decoded (renormalised once, in the
    decoding pass; not a second time in RGBNImage) and still refuses a mask that holds a
    pixel the normal map does not know."""
    from rgbnwarp.apps.demo import render_scene

    rgbn, _ = render_scene((60, 80))
    paths = B.save_rgbn(rgbn, tmp_path)
    n, known, _ = B.read_normals(paths["normals"])
    img = B.load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], paths["mask"])
    m = img.mask
    assert m.any() and not m.all()
    assert img.normals[m].tobytes() == n[m].tobytes()  # the decoder's bits
    np.testing.assert_allclose(np.linalg.norm(img.normals[m].astype(np.float64), axis=1), 1.0,
                               atol=1e-6)
    assert not img.normals[~m].any()
    white = tmp_path / "white.png"
    cv2.imwrite(str(white), np.full(m.shape, 255, np.uint8))
    bad = int(np.count_nonzero(~known))
    with pytest.raises(InputError, match=rf"^normals '.*normals\.png': {bad} pixels have zero "
                                         r"normals inside the mask '.*white\.png'"):
        B.load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], white)


def test_size_and_channel_mismatch_names_both_files(tmp_path, rng):
    write_rgbn(tmp_path, rng)
    np.save(tmp_path / "big.npy", np.zeros((8, 7, 3), np.float32))
    # found from the headers, before anything is decoded
    with pytest.raises(InputError, match=r"albedo '.*big\.npy' has shape 8x7 but shaded "
                                         r"'.*shaded\.png' has 6x7 \(rows x columns, from the "
                                         r"files' headers\)"):
        B.load_rgbn(tmp_path / "big.npy", tmp_path / "normals.png", tmp_path / "shaded.png")
    np.save(tmp_path / "grey.npy", np.zeros((6, 7), np.float32))
    with pytest.raises(InputError, match=r"albedo '.*grey\.npy' has shape 6x7x1 but shaded "
                                         r"'.*shaded\.png' has 6x7x3"):
        B.load_rgbn(tmp_path / "grey.npy", tmp_path / "normals.png", tmp_path / "shaded.png")
    cv2.imwrite(str(tmp_path / "m.png"), np.zeros((5, 7), np.uint8))
    with pytest.raises(InputError, match=r"mask '.*m\.png' is 7x5 but shaded '.*shaded\.png' is 7x6"):
        B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "normals.png", tmp_path / "shaded.png",
                    tmp_path / "m.png")
    cv2.imwrite(str(tmp_path / "grey.png"), np.zeros((6, 7), np.uint8))
    with pytest.raises(ImageFileError, match=r"grey\.png: a normal map needs 3 channels"):
        B.load_rgbn(tmp_path / "albedo.npy", tmp_path / "grey.png", tmp_path / "shaded.png")


def test_saturation_is_the_stored_top_code_in_any_channel(tmp_path):
    codes = np.full((2, 2, 3), 100, np.uint16)
    codes[0, 1, 2] = 65535
    codes[1, 1] = 65534
    cv2.imwrite(str(tmp_path / "s.png"), codes[:, :, ::-1])
    r = B.load_rgbn(None, None, tmp_path / "s.png", colorspace="linear")
    assert r.saturated.tolist() == [[False, True], [False, False]]


def test_argument_errors():
    with pytest.raises(InputError, match=r"colorspace must be 'srgb' or 'linear'"):
        B.load_rgbn(None, None, np.zeros((2, 2, 3)), colorspace="rec709")
    with pytest.raises(InputError, match=r"normals_y must be 'up' \(OpenGL maps\) or 'down'"):
        B.load_rgbn(None, None, np.zeros((2, 2, 3)), normals_y="left")
    with pytest.raises(InputError, match=r"albedo and normals go together"):
        B.load_rgbn(np.zeros((2, 2, 3)), None, np.zeros((2, 2, 3)))


# -- bad files and the pixel limit ----------------------------------------------------------------------


def test_bad_files(tmp_path):
    with pytest.raises(ImageFileError, match=r"nothere\.png: no such file"):
        B.read_image(tmp_path / "nothere.png")
    (tmp_path / "x.gif").write_bytes(b"GIF89a")
    with pytest.raises(ImageFileError, match=r"unsupported file type '\.gif'; use one of \.png"):
        B.read_image(tmp_path / "x.gif")
    (tmp_path / "broken.png").write_bytes(b"not a png at all")
    with pytest.raises(ImageFileError, match=r"broken\.png: cannot decode as PNG"):
        B.read_image(tmp_path / "broken.png")
    np.save(tmp_path / "int.npy", np.zeros((3, 3), np.int32))
    with pytest.raises(ImageFileError, match=r"int\.npy: \.npy array has dtype int32"):
        B.read_image(tmp_path / "int.npy")
    with pytest.raises(ImageFileError, match=r"a\.jpg: JPEG holds 8-bit values only"):
        B.write_stored(tmp_path / "a.jpg", np.zeros((2, 2, 3), np.uint16))
    assert not list(tmp_path.glob("*.part*"))


def png_header_only(width, height):
    """A PNG whose header claims width x height but which holds almost no data."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 10))


def test_pixel_limit_is_checked_on_the_header_before_decoding(tmp_path, monkeypatch):
    (tmp_path / "bomb.png").write_bytes(png_header_only(100000, 100000))
    with pytest.raises(ImageFileError, match=r"bomb\.png: image is 100000x100000 = 10,000,000,000 "
                                             r"pixels, over the limit of 50,000,000 pixels .*"
                                             r"max_pixels=\.\.\. or the environment variable "
                                             r"RGBNWARP_MAX_PIXELS"):
        B.read_image(tmp_path / "bomb.png")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 20, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "small.jpg"), np.zeros((10, 20, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "small.tif"), np.zeros((10, 20, 3), np.uint16))
    np.save(tmp_path / "small.npy", np.zeros((10, 20, 3), np.float32))
    for name in ("small.png", "small.jpg", "small.tif", "small.npy"):
        assert B.header_size(tmp_path / name, (tmp_path / name).suffix) in ((10, 20), None)
        with pytest.raises(ImageFileError, match=r"image is 20x10 = 200 pixels, over the limit of 199"):
            B.read_image(tmp_path / name, max_pixels=199)
        B.read_image(tmp_path / name, max_pixels=200)
    assert B.header_size(tmp_path / "small.jpg", ".jpg") == (10, 20)
    assert B.header_size(tmp_path / "small.tif", ".tif") == (10, 20)
    monkeypatch.setenv("RGBNWARP_MAX_PIXELS", "150")
    with pytest.raises(ImageFileError, match=r"over the limit of 150 pixels"):
        B.read_image(tmp_path / "small.png")
    monkeypatch.setenv("RGBNWARP_MAX_PIXELS", "lots")
    with pytest.raises(InputError, match=r"RGBNWARP_MAX_PIXELS='lots' must be a positive integer"):
        B.read_image(tmp_path / "small.png")
    with pytest.raises(InputError, match=r"max_pixels must be a positive integer, got -1"):
        B.read_image(tmp_path / "small.png", max_pixels=-1)


def test_a_folder_given_as_an_image_says_so(tmp_path):
    from rgbnwarp.io.files import read_image

    folder = tmp_path / "shots.png"
    folder.mkdir()
    with pytest.raises(ImageFileError, match=r"shots\.png: is a folder; give the image file inside it"):
        read_image(folder)


def test_save_rgbn_writes_what_load_rgbn_reads(tmp_path):
    from rgbnwarp.io.rgbn import load_rgbn, save_rgbn
    from rgbnwarp.apps.demo import render_scene

    scene, _ = render_scene((40, 56))
    paths = save_rgbn(scene, tmp_path / "scene", prefix="input_")
    assert sorted(p.name for p in paths.values()) == [
        "input_albedo.png", "input_mask.png", "input_normals.png", "input_shaded.png"]
    back = load_rgbn(paths["albedo"], paths["normals"], paths["shaded"], paths["mask"])
    assert back.shape == scene.shape
    assert (back.mask == scene.mask).all()
    np.testing.assert_allclose(back.shaded, scene.shaded, atol=2 / 255)
    inside = scene.mask
    assert np.degrees(np.arccos(np.clip((back.normals * scene.normals).sum(-1)[inside], -1, 1))).max() < 1.0


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("channels", [None, 1, 3, 4])
def test_png_written_in_bands_reads_back_the_same_codes(tmp_path, dtype, channels):
    import cv2

    from rgbnwarp.io.files import read_raw
    from rgbnwarp.io.png import write_png_bands

    rng = np.random.default_rng(7)
    top = np.iinfo(dtype).max
    shape = (37, 29) if channels is None else (37, 29, channels)
    codes = rng.integers(0, top + 1, size=shape, dtype=dtype)
    codes[5:9] = top  # runs the filter and the deflate see
    path = tmp_path / "bands.png"
    write_png_bands(path, codes.shape[:2], lambda r0, r1: codes[r0:r1], band_rows=8,
                    png_compression=6)
    got = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    want = codes
    if channels in (3, 4):
        got = cv2.cvtColor(got, cv2.COLOR_BGR2RGB if channels == 3 else cv2.COLOR_BGRA2RGBA)
    if channels == 1:
        want = codes[:, :, 0]
    assert got.dtype == dtype and np.array_equal(got, want)
    if channels == 3:  # and through the project's own reader (RGB order)
        raw, kind, _ = read_raw(path, None)
        assert kind == np.dtype(dtype).name and np.array_equal(raw, codes)
    assert [p.name for p in tmp_path.iterdir()] == ["bands.png"]  # atomic: no temporary left
    with pytest.raises(InputError, match="png_compression=10"):
        write_png_bands(tmp_path / "x.png", codes.shape[:2], lambda r0, r1: codes[r0:r1],
                        png_compression=10)
    assert not (tmp_path / "x.png").exists()
