"""OpenRaster files: the layers a warp writes (checked against the specification's layout and
read back by an independent reader, pyora, and by a minimal reader written here from the
specification), and .ora files made elsewhere read as RGBN inputs."""

from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import ImageFileError, InputError
from rgbnwarp.io.inputs import resolve_inputs
from rgbnwarp.io.openraster import (Layer,
    OraLayer, layer_sources, read_stack, save_layers, write_ora)
from rgbnwarp.io.result import save_result
from rgbnwarp.warp.run import warp

SHAPE = (96, 128)


@pytest.fixture(scope="module", params=["uint8", "uint16"])
def warped(request, tmp_path_factory):
    """(result, folder of its inputs, folder of its outputs) of the demo scene, small, stored
    as 8- or 16-bit sRGB PNGs."""
    dtype = request.param
    folder = tmp_path_factory.mktemp(f"in{dtype}")
    scene, _ = render_scene(SHAPE)
    files = B.save_rgbn(scene, folder, encoding=B.ImageEncoding(dtype, "srgb", 3, ".png"))
    rgbn = B.load_rgbn(files["albedo"], files["normals"], files["shaded"], files["mask"])
    res = warp(rgbn, demo_sketch(SHAPE))
    out = tmp_path_factory.mktemp(f"out{dtype}")
    save_result(res, out)
    return res, folder, out


# -- a minimal reader written from the specification (not from rgbnwarp.io.openraster) --------


def spec_read(path):
    """{"w", "h", "layers": [(name, visible, RGBA array on the canvas)], "members"} of an .ora."""
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("stack.xml"))
        w, h = int(root.get("w")), int(root.get("h"))
        layers = []
        for elem in root.find("stack").iter("layer"):  # document order: top first
            raw = cv2.imdecode(np.frombuffer(zf.read(elem.get("src")), np.uint8), cv2.IMREAD_UNCHANGED)
            rgba = cv2.cvtColor(raw, cv2.COLOR_BGRA2RGBA)
            canvas = np.zeros((h, w, 4), rgba.dtype)
            x, y = int(elem.get("x", 0)), int(elem.get("y", 0))
            canvas[y:y + rgba.shape[0], x:x + rgba.shape[1]] = rgba
            layers.append((elem.get("name"), elem.get("visibility", "visible") == "visible", canvas))
        return {"w": w, "h": h, "layers": layers, "members": zf.infolist(), "zip": path}


def png_header(data):
    """(width, height, bit depth, colour type, interlace) from a PNG's IHDR."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", data[16:29])
    return w, h, depth, colour, interlace


def test_the_file_follows_the_openraster_layout(warped, tmp_path):
    res, _, _ = warped
    path = save_layers(res, tmp_path / "edit.ora")
    raw = path.read_bytes()
    # mimetype first, stored, no extra field: its bytes sit at fixed offsets of the file
    assert raw[:4] == b"PK\x03\x04" and raw[30:38] == b"mimetype" and raw[38:54] == b"image/openraster"
    with zipfile.ZipFile(path) as zf:
        first = zf.infolist()[0]
        assert (first.filename, first.compress_type, first.extra) == ("mimetype", zipfile.ZIP_STORED, b"")
        assert zf.read("mimetype") == b"image/openraster"
        assert zf.testzip() is None
        names = zf.namelist()
        root = ET.fromstring(zf.read("stack.xml"))
        assert root.tag == "image" and (int(root.get("w")), int(root.get("h"))) == (SHAPE[1], SHAPE[0])
        stack = [(e.get("name"), e.get("visibility"), e.get("src")) for e in root.find("stack")]
        assert [(n, v) for n, v, _ in stack] == [
            ("seam", "hidden"), ("uncovered", "hidden"), ("result", "visible"),
            ("colour-only warp", "hidden"), ("warped normals", "hidden"), ("original", "visible")]
        assert root.find("stack")[2].get("selected") == "true"
        depth = 8 if res.encoding.dtype == "uint8" else 16
        for _, _, src in stack:
            assert src.startswith("data/") and src in names
            assert png_header(zf.read(src)) == (SHAPE[1], SHAPE[0], depth, 6, 0)  # RGBA
        assert png_header(zf.read("mergedimage.png")) == (SHAPE[1], SHAPE[0], 8, 6, 0)
        tw, th, tdepth, _, tint = png_header(zf.read("Thumbnails/thumbnail.png"))
        assert max(tw, th) <= 256 and (tdepth, tint) == (8, 0)
        assert set(names) == {"mimetype", "stack.xml", "mergedimage.png", "Thumbnails/thumbnail.png",
                              *(s for _, _, s in stack)}  # every data file referenced


def test_layers_round_trip_the_pixels_of_the_outputs(warped, tmp_path):
    res, _, out = warped
    path = save_layers(res, tmp_path / "edit.ora")
    got = spec_read(path)
    layers = {name: arr for name, _, arr in got["layers"]}
    top = 255 if res.encoding.dtype == "uint8" else 65535

    def stored(name):
        return cv2.cvtColor(cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)

    # the colour layers hold the very codes of result.png and color_warp.png, opaque
    for layer, file in (("result", "result.png"), ("colour-only warp", "color_warp.png")):
        np.testing.assert_array_equal(layers[layer][:, :, :3], stored(file))
        assert (layers[layer][:, :, 3] == top).all()
    np.testing.assert_array_equal(layers["original"][:, :, :3],
                                  B.image_codes(Path("x.png"), res.original, res.encoding))
    # masks: white, the mask in alpha (the seam's soft values kept)
    for layer, field in (("seam", res.seam), ("uncovered", res.uncovered)):
        arr = layers[layer]
        assert (arr[:, :, :3] == top).all()
        np.testing.assert_array_equal(arr[:, :, 3], np.rint(np.clip(np.asarray(field, np.float64), 0, 1) * top))
    assert 0 < np.count_nonzero(layers["seam"][:, :, 3]) and \
        np.count_nonzero((layers["seam"][:, :, 3] > 0) & (layers["seam"][:, :, 3] < top)) > 0
    # normals: (n + 1) / 2 at the file's depth, transparent where unknown
    n = layers["warped normals"]
    codes = B.normal_codes(Path("n.png"), res.warped_normals,
                           encoding=B.ImageEncoding(str(n.dtype), "linear", 3, ".png"))
    np.testing.assert_array_equal(n[:, :, :3], codes)
    np.testing.assert_array_equal(n[:, :, 3] == top, np.linalg.norm(res.warped_normals, axis=2) > 0)
    # the merged image is what an editor shows: the result (over the original) in 8 bits
    with zipfile.ZipFile(path) as zf:
        merged = cv2.cvtColor(cv2.imdecode(np.frombuffer(zf.read("mergedimage.png"), np.uint8),
                                           cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
    expect = np.rint(layers["result"][:, :, :3].astype(np.float64) * 255 / top)
    np.testing.assert_array_equal(merged[:, :, :3], expect)
    assert (merged[:, :, 3] == 255).all()


def test_an_independent_reader_opens_it(warped, tmp_path):
    pyora = pytest.importorskip("pyora", reason="pyora (test dependency) is not installed")
    res, _, out = warped
    path = save_layers(res, tmp_path / "edit.ora")
    project = pyora.Project.load(str(path))
    assert project.dimensions == (SHAPE[1], SHAPE[0])
    children = project.children
    assert [(c.name, c.visible) for c in children] == [
        ("seam", False), ("uncovered", False), ("result", True), ("colour-only warp", False),
        ("warped normals", False), ("original", True)]
    mine = {name: arr for name, _, arr in spec_read(path)["layers"]}
    for child in children:
        arr = np.asarray(child.get_image_data(raw=True))  # Pillow: 8-bit RGBA
        assert arr.shape == (SHAPE[0], SHAPE[1], 4) and arr.dtype == np.uint8
        ref = mine[child.name]
        if ref.dtype == np.uint8:
            np.testing.assert_array_equal(arr, ref)
        else:  # Pillow keeps a 16-bit PNG's high byte
            np.testing.assert_array_equal(arr, (ref >> 8).astype(np.uint8))


def test_layers_of_a_colour_only_warp(tmp_path):
    scene, _ = render_scene(SHAPE)
    plain = B.RGBNImage(None, None, scene.shaded, encoding=scene.encoding)
    res = warp(plain, demo_sketch(SHAPE))
    names = [n for n, _, _ in spec_read(save_layers(res, tmp_path / "c.ora"))["layers"]]
    assert names == ["seam", "uncovered", "result", "original"]


def test_writing_is_atomic_and_checked(warped, tmp_path):
    res, _, _ = warped
    path = save_layers(res, tmp_path / "edit.ora")
    before = path.read_bytes()

    def broken(r0, r1):
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        write_ora(path, SHAPE, [Layer("x", broken)])
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["edit.ora"]
    with pytest.raises(InputError, match=r"layers=.*edit\.png: an OpenRaster file's name ends in \.ora"):
        save_layers(res, tmp_path / "edit.png")
    with pytest.raises(InputError, match=r"png_compression=12"):
        save_layers(res, tmp_path / "x.ora", png_compression=12)
    assert not (tmp_path / "x.ora").exists()


def test_thumbnail_is_reduced_to_256_keeping_the_aspect(tmp_path):
    h, w = 300, 700
    ramp = np.tile(np.linspace(0, 255, w).astype(np.uint8), (h, 1))
    rgba = np.dstack([ramp, ramp, ramp, np.full((h, w), 255, np.uint8)])
    path = write_ora(tmp_path / "t.ora", (h, w), [Layer("ramp", lambda r0, r1: rgba[r0:r1])])
    with zipfile.ZipFile(path) as zf:
        thumb = cv2.imdecode(np.frombuffer(zf.read("Thumbnails/thumbnail.png"), np.uint8),
                             cv2.IMREAD_UNCHANGED)
    assert thumb.shape[:2] == (110, 256)
    np.testing.assert_allclose(thumb[55, :, 0].astype(float), np.linspace(0, 255, 256), atol=2)


# -- .ora files as inputs ------------------------------------------------------------------


def write_with_pyora(path, layers, shape):
    """An .ora written by pyora (8-bit layers): {name: (RGBA uint8 array, (x, y))}."""
    pyora = pytest.importorskip("pyora", reason="pyora (test dependency) is not installed")
    from PIL import Image

    project = pyora.Project.new(shape[1], shape[0])
    for name, (arr, offset) in layers.items():
        project.add_layer(Image.fromarray(arr, "RGBA"), name, offsets=offset)
    project.save(str(path))
    return path


def rgba8(path):
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB if arr.ndim == 3 else cv2.COLOR_GRAY2RGB)
    return np.dstack([arr, np.full(arr.shape[:2], 255, np.uint8)])


def test_an_ora_made_elsewhere_is_an_rgbn_input(tmp_path):
    scene, _ = render_scene(SHAPE)
    files = B.save_rgbn(scene, tmp_path / "png", encoding=B.ImageEncoding("uint8", "srgb", 3, ".png"))
    # an 8-bit normal map (what Pillow, behind pyora, writes)
    B.write_normals(files["normals"], scene.normals, encoding=B.ImageEncoding("uint8", "linear", 3, ".png"))
    h, w = SHAPE
    # the mask painted white on a transparent layer smaller than the canvas, at an offset;
    # its transparent pixels store white colour (some editors keep it): coverage is alpha
    mask = B.read_mask(files["mask"])
    ys, xs = np.nonzero(mask)
    y0, x0 = ys.min() - 2, xs.min() - 3
    crop = mask[y0:ys.max() + 3, x0:xs.max() + 4]
    painted = np.dstack([np.full(crop.shape + (3,), 255, np.uint8), crop.astype(np.uint8) * 255])
    ora = write_with_pyora(tmp_path / "art.ora", {
        "Shaded": (rgba8(files["shaded"]), (0, 0)), "Albedo": (rgba8(files["albedo"]), (0, 0)),
        "normals": (rgba8(files["normals"]), (0, 0)), "mask": (painted, (int(x0), int(y0))),
        "sketch ideas": (np.zeros((h, w, 4), np.uint8), (0, 0))}, SHAPE)
    found = resolve_inputs(ora)
    assert {k: v.name for k, v in found.as_dict().items() if v is not None} == {
        "shaded": "Shaded", "albedo": "Albedo", "normals": "normals", "mask": "mask"}
    assert isinstance(found.normals, OraLayer) and str(found.normals).endswith("art.ora[normals]")
    got = B.load_rgbn(found.albedo, found.normals, found.shaded, found.mask)
    ref = B.load_rgbn(files["albedo"], files["normals"], files["shaded"], files["mask"])
    for name in ("albedo", "normals", "shaded", "mask", "saturated"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    assert (got.encoding.dtype, got.encoding.colorspace) == ("uint8", "srgb")
    # in a folder, beside loose files: its layers are candidates like the files
    (tmp_path / "art.sketch.json").write_text("{}")
    assert resolve_inputs(ora).sketch.name == "art.sketch.json"
    folder = tmp_path / "f"
    folder.mkdir()
    (folder / "art.ora").write_bytes(ora.read_bytes())
    assert {k: str(v).split("/")[-1] for k, v in resolve_inputs(folder).as_dict().items() if v} == {
        "shaded": "art.ora[Shaded]", "albedo": "art.ora[Albedo]", "normals": "art.ora[normals]",
        "mask": "art.ora[mask]"}
    B.write_image(folder / "albedo.png", ref.albedo)
    with pytest.raises(InputError, match=r"two candidates for the albedo: .*albedo\.png and "
                                         r".*art\.ora\[Albedo\]|two candidates for the albedo: "
                                         r".*art\.ora\[Albedo\] and .*albedo\.png"):
        resolve_inputs(folder)
    # an explicit .ora for one slot means its layer for that slot
    mixed = resolve_inputs(folder, albedo=ora)
    assert str(mixed.albedo).endswith("art.ora[Albedo]")


def test_our_own_layers_round_trip_8_and_16_bit(tmp_path):
    rng = np.random.default_rng(7)
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        codes = rng.integers(1, top, size=(20, 30, 3), endpoint=True).astype(dtype)
        full = np.dstack([codes, np.full((20, 30), top, dtype)])
        path = write_ora(tmp_path / f"{dtype.__name__}.ora", (20, 30),
                         [Layer("shaded", lambda r0, r1, a=full: a[r0:r1])])
        (layer,) = layer_sources(path)
        raw, kind, _ = layer.read_stored()
        assert kind == np.dtype(dtype).name
        np.testing.assert_array_equal(raw, full)
        image, enc = B.read_image(layer)
        np.testing.assert_array_equal(image[:, :, :3], B.srgb_to_linear(codes / top).astype(np.float32))


def ora_with(path, members, mimetype=b"image/openraster"):
    with zipfile.ZipFile(path, "w") as zf:
        if mimetype is not None:
            zf.writestr("mimetype", mimetype)
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def test_bad_ora_files_are_refused_with_a_reason(tmp_path, monkeypatch):
    png = cv2.imencode(".png", np.zeros((4, 4, 4), np.uint8))[1].tobytes()
    stack = b"<image w='4' h='4'><stack><layer name='shaded' src='data/a.png'/></stack></image>"
    (tmp_path / "text.ora").write_text("hello")
    cases = [
        (tmp_path / "text.ora", r"not a readable Zip archive"),
        (ora_with(tmp_path / "mime.ora", {"stack.xml": stack}, b"image/png"), r"not image/openraster"),
        (ora_with(tmp_path / "nostack.ora", {}), r"has no stack\.xml"),
        (ora_with(tmp_path / "bomb.ora", {"stack.xml": b"<!DOCTYPE x [<!ENTITY a 'aaaa'>]>" + stack}),
         r"declares a DOCTYPE or entities"),
        (ora_with(tmp_path / "badxml.ora", {"stack.xml": b"<image w='4'"}), r"not well-formed XML"),
        (ora_with(tmp_path / "nosize.ora", {"stack.xml": b"<image><stack/></image>"}), r"positive size"),
    ]
    for path, pattern in cases:
        with pytest.raises(ImageFileError, match=pattern):
            read_stack(path)
    missing = ora_with(tmp_path / "missing.ora", {"stack.xml": stack})
    (layer,) = layer_sources(missing)
    with pytest.raises(ImageFileError, match=r"has no data/a\.png, which its stack\.xml names"):
        B.read_image(layer)
    fine = ora_with(tmp_path / "fine.ora", {"stack.xml": stack, "data/a.png": png})
    monkeypatch.setenv("RGBNWARP_MAX_PIXELS", "10")
    with pytest.raises(ImageFileError, match=r"over the limit of 10 pixels"):
        layer_sources(fine)
    monkeypatch.delenv("RGBNWARP_MAX_PIXELS")
    big = ora_with(tmp_path / "big.ora", {"stack.xml": stack, "data/a.png": cv2.imencode(
        ".png", np.zeros((400, 400), np.uint8))[1].tobytes()})
    (layer,) = layer_sources(big)
    monkeypatch.setenv("RGBNWARP_MAX_PIXELS", "100")
    with pytest.raises(ImageFileError, match=r"big\.ora\[shaded\]: image is 400x400"):
        B.read_image(layer)
    monkeypatch.delenv("RGBNWARP_MAX_PIXELS")
    with pytest.raises(InputError, match=r"holds no shaded layer"):
        resolve_inputs(ora_with(tmp_path / "other.ora", {"stack.xml": stack.replace(b"shaded", b"x"),
                                                           "data/a.png": png}))


def test_a_transparent_mask_layer_reads_by_its_alpha(tmp_path):
    rgba = np.zeros((6, 8, 4), np.uint8)
    rgba[..., :3] = 255  # white everywhere, as stored by an editor
    rgba[2:4, 3:6, 3] = 255  # opaque only here
    rgba[0, 0, 3] = 100  # less than half opaque: outside
    path = write_ora(tmp_path / "m.ora", (6, 8), [Layer("mask", lambda r0, r1: rgba[r0:r1])])
    expect = np.zeros((6, 8), bool)
    expect[2:4, 3:6] = True
    np.testing.assert_array_equal(B.read_mask(layer_sources(path)[0]), expect)
    # the same for an RGBA PNG file
    cv2.imwrite(str(tmp_path / "m.png"), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    np.testing.assert_array_equal(B.read_mask(tmp_path / "m.png"), expect)


def test_a_failing_layer_writer_stops_the_others_and_leaves_nothing(tmp_path, monkeypatch):
    import rgbnwarp.io as buffers

    real = buffers.png._png_stream
    calls = {"n": 0}

    def flaky(fh, h, w, bands, level, band_rows):
        calls["n"] += 1
        if calls["n"] == 2:  # the second layer's writer: a full disk after one band
            bands(0, band_rows)
            raise OSError(28, "No space left on device")
        return real(fh, h, w, bands, level, band_rows)

    monkeypatch.setattr(buffers.png, "_png_stream", flaky)
    rgba = np.zeros((300, 40, 4), np.uint8)
    layers = [Layer(f"l{k}", lambda r0, r1: rgba[r0:r1], visible=False) for k in range(4)]
    with pytest.raises(ImageFileError, match=r"cannot write \(No space left on device"):
        write_ora(tmp_path / "full.ora", (300, 40), layers)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(buffers.png, "_png_stream", real)
    # no visible layer: the merged image is transparent
    path = write_ora(tmp_path / "hidden.ora", (300, 40), layers)
    with zipfile.ZipFile(path) as zf:
        merged = cv2.imdecode(np.frombuffer(zf.read("mergedimage.png"), np.uint8), cv2.IMREAD_UNCHANGED)
    assert merged.shape == (300, 40, 4) and not merged.any()
