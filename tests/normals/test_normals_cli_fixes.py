"""`rgbnwarp normals` from the command line: what the refinement reports, the folder's
colour encoding, and a sprite's alpha (review items 3, 5 and 7, 2026-12-25)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from demo_scenes import demo_photo_folder


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo's ball saved as a photo (8-bit sRGB) and a mask, with the demo's sketch."""
    folder = tmp_path_factory.mktemp("scene")
    rgbn, _ = demo_photo_folder(folder)
    return folder, rgbn


def test_printed_shading_error_does_not_rise(scene, tmp_path, capsys):
    """It printed 0.199 -> 0.209 for this ball and kept the result."""
    folder, _ = scene
    out = tmp_path / "est"
    rc = main(["normals", "--shaded", str(folder / "photo.png"), "--mask", str(folder / "mask.png"),
               "--sketch", str(folder / "sketch.json"), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    line = next(s for s in text.splitlines() if s.startswith("shading refinement:"))
    found = re.search(r"shading error (\d+\.\d+) -> (\d+\.\d+)", line)
    if found:
        assert float(found.group(2)) <= float(found.group(1)), line
    else:
        assert "not kept" in line and "silhouette's normals are written" in line
    rep = json.loads((out / "report.json").read_text())["refinement"]
    assert rep["data_error_after"] <= rep["data_error_before"]
    assert rep["data_error_after"] == min(rep["data_error_trail"])


def _light(capsys, args):
    rc = main(["estimate-light", *args, "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(captured.out)
    return np.asarray(data["direction"], float), data


def test_a_linear_photos_folder_opens_as_it_is(tmp_path, capsys):
    """`normals --colorspace linear` wrote shaded.png as the linear codes and `warp FOLDER` read
    them as sRGB (the review's cat: elevation 59.7 against 53.2). The folder's pictures are sRGB
    now, like capture's: the linear run's folder decodes to the photo and gives the light the
    sRGB run of the same scene gives."""
    rgbn, _ = render_scene(shape=(96, 128))
    sketch = demo_sketch(shape=(96, 128))
    S.save(sketch, tmp_path / "sketch.json")
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    linear = B.ImageEncoding("uint16", "linear", 3, ".png")
    B.write_image(tmp_path / "lin.png", rgbn.shaded, linear)
    B.write_image(tmp_path / "srgb.png", rgbn.shaded, B.ImageEncoding("uint16", "srgb", 3, ".png"))
    for name, extra in (("lin", ["--colorspace", "linear"]), ("srgb", [])):
        rc = main(["normals", "--shaded", str(tmp_path / f"{name}.png"), "--mask", str(tmp_path / "mask.png"),
                   "--sketch", str(tmp_path / "sketch.json"), "--out", str(tmp_path / f"n_{name}"), *extra])
        text = capsys.readouterr().out
        assert rc == 0, text
        assert f"next: rgbnwarp edit {tmp_path / f'n_{name}'}\n" in text + "\n"  # no --colorspace to add
    photo = B.read_image(tmp_path / "lin.png", colorspace="linear")[0]
    shaded, enc = B.read_image(tmp_path / "n_lin" / "shaded.png")  # as every command reads it
    assert enc.colorspace == "srgb" and enc.dtype == "uint16"
    assert np.abs(shaded - photo).max() < 2e-5  # 16-bit sRGB codes hold the linear ones
    report = json.loads((tmp_path / "n_lin" / "report.json").read_text())
    assert report["photo_encoding"] == {"dtype": "uint16", "colorspace": "linear"}
    # a command opening the folder as it is sees what the sRGB run's folder holds
    d_lin, lin = _light(capsys, [str(tmp_path / "n_lin"), "--sketch", str(tmp_path / "sketch.json")])
    d_srgb, srgb = _light(capsys, [str(tmp_path / "n_srgb"), "--sketch", str(tmp_path / "sketch.json")])
    angle = np.degrees(np.arccos(np.clip(d_lin @ d_srgb / np.linalg.norm(d_lin) / np.linalg.norm(d_srgb), -1, 1)))
    assert angle < 0.5, (d_lin, d_srgb)
    assert lin["specular"] == pytest.approx(srgb["specular"], abs=0.02)
    # and a warp of it, from the folder alone
    rc = main(["warp", str(tmp_path / "n_lin"), "--sketch", str(tmp_path / "sketch.json"),
               "--out", str(tmp_path / "w_lin"), "--float"])
    assert rc == 0, capsys.readouterr().err
    rc = main(["warp", str(tmp_path / "n_srgb"), "--sketch", str(tmp_path / "sketch.json"),
               "--out", str(tmp_path / "w_srgb"), "--float"])
    assert rc == 0, capsys.readouterr().err
    a, b = np.load(tmp_path / "w_lin" / "result.npy"), np.load(tmp_path / "w_srgb" / "result.npy")
    assert np.abs(a - b).mean() < 2e-3


@pytest.fixture(scope="module")
def sprite(tmp_path_factory):
    """The demo's ball as an 8-bit RGBA sprite: opaque on the ball, a half-transparent rim one
    pixel wide, magenta where it is fully transparent; and the demo's sketch."""
    import cv2

    folder = tmp_path_factory.mktemp("sprite")
    rgbn, _ = render_scene(shape=(96, 128))
    inner = cv2.erode(rgbn.mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    alpha = np.where(inner, 1.0, np.where(rgbn.mask, 0.5, 0.0)).astype(np.float32)
    colour = np.where(rgbn.mask[..., None], rgbn.shaded, np.float32([1.0, 0.0, 1.0]))
    rgba = np.concatenate([colour, alpha[..., None]], axis=2)
    B.write_image(folder / "picture.png", rgba, B.ImageEncoding("uint8", "srgb", 4, ".png"))
    S.save(demo_sketch(shape=(96, 128)), folder / "sketch.json")
    return folder, rgbn, alpha


def test_a_sprites_alpha_is_its_mask_and_goes_on_into_the_folder(sprite, tmp_path, capsys):
    """It asked for --mask, and with one wrote an opaque shaded.png, so the relit warp was RGB."""
    folder, rgbn, alpha = sprite
    out = tmp_path / "nrm"
    rc = main(["normals", "--shaded", str(folder / "picture.png"), "--sketch", str(folder / "sketch.json"),
               "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    shaded, enc = B.read_image(out / "shaded.png")
    assert enc.channels == 4 and shaded.shape == (96, 128, 4)
    stored = np.round(alpha * 255) / 255  # the picture's 8-bit alpha codes, written back as they were
    assert enc.dtype == "uint8" and np.abs(shaded[..., 3] - stored).max() < 1e-6
    mask = B.read_mask(out / "mask.png")
    assert np.array_equal(mask, alpha > 0)
    assert json.loads((out / "report.json").read_text())["alpha"] is True
    normals, known, _ = B.read_normals(out / "normals.png")
    assert np.array_equal(known, alpha > 0)
    # a warp of the folder, from the folder alone, is RGBA, transparent where the sprite is not
    rc = main(["warp", str(out), "--sketch", str(folder / "sketch.json"), "--out", str(tmp_path / "w")])
    assert rc == 0, capsys.readouterr().err
    result, renc = B.read_image(tmp_path / "w" / "result.png")
    assert renc.channels == 4
    far = np.zeros(alpha.shape, bool)
    far[:, :8] = True  # the left edge, far from the ball and from the sketch
    assert result[..., 3][far].max() == 0.0 and result[..., 3].max() == 1.0


def test_a_given_mask_still_keeps_the_sprites_alpha(sprite, tmp_path, capsys):
    folder, rgbn, alpha = sprite
    B.write_mask(tmp_path / "mask.png", alpha >= 1.0)  # the opaque part only
    out = tmp_path / "nrm"
    rc = main(["normals", "--shaded", str(folder / "picture.png"), "--mask", str(tmp_path / "mask.png"),
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    shaded, enc = B.read_image(out / "shaded.png")
    assert enc.channels == 4 and np.abs(shaded[..., 3] - np.round(alpha * 255) / 255).max() < 1e-6
    assert np.array_equal(B.read_mask(out / "mask.png"), alpha >= 1.0)


def test_no_mask_and_no_alpha_is_refused_before_anything_is_written(scene, tmp_path, capsys):
    folder, _ = scene
    out = tmp_path / "nrm"
    rc = main(["normals", "--shaded", str(folder / "photo.png"), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert re.search(r"photo\.png: has no alpha channel to take the object's silhouette from; give it "
                     r"with --mask M \(white on black\)", err), err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_an_opaque_rgba_pictures_alpha_is_no_silhouette(tmp_path, capsys):
    """Alpha 1 everywhere: the mask it gives covers the picture; the message names the alpha."""
    rgbn, _ = render_scene(shape=(48, 64))
    rgba = np.concatenate([rgbn.shaded, np.ones(rgbn.shape + (1,), np.float32)], axis=2)
    B.write_image(tmp_path / "opaque.png", rgba, B.ImageEncoding("uint8", "srgb", 4, ".png"))
    rc = main(["normals", "--shaded", str(tmp_path / "opaque.png"), "--out", str(tmp_path / "nrm")])
    err = capsys.readouterr().err
    assert rc == 2 and not (tmp_path / "nrm").exists()
    assert re.search(r"opaque\.png \(its alpha, the mask\): covers the whole picture, .*"
                     r"\(or give the silhouette with --mask M\)$", err.strip()), err
