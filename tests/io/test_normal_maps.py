"""Game-engine normal maps: OpenGL (y up) and DirectX (y down) maps in and out, the y flip on a
known shape, outputs in the input's convention, and the engine-style file names."""

from __future__ import annotations

import json

import numpy as np
import pytest

import capture_scenes as CS
from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene

SHAPE = (96, 128)


def ball():
    rgbn, _ = render_scene(SHAPE)
    ys, xs = np.nonzero(rgbn.mask)
    top = (ys.min() + 2, int(round(xs[ys == ys.min()].mean())))  # the ball's top: n_y > 0
    bottom = (ys.max() - 2, int(round(xs[ys == ys.max()].mean())))
    return rgbn, top, bottom


def green(path, at):
    """The stored green code at (row, col), as a fraction of the top code."""
    raw, kind, _ = B.read_raw(path, None)
    return raw[at][1] / B.CODE_TOP[kind]


@pytest.mark.parametrize("suffix", [".png", ".tif", ".npy"])
def test_each_convention_round_trips_and_flips_y_on_a_sphere(tmp_path, suffix):
    rgbn, top, bottom = ball()
    n = rgbn.normals
    assert n[top][1] > 0.9 and n[bottom][1] < -0.9  # the sphere's own frame: y up at the top
    for y in ("up", "down"):
        path = tmp_path / f"{y}{suffix}"
        B.write_normals(path, n, normals_y=y)
        back, known, _ = B.read_normals(path, normals_y=y)
        np.testing.assert_array_equal(known, rgbn.mask)
        np.testing.assert_allclose(back[known], n[known], atol=6e-5 if suffix != ".npy" else 1e-7)  # 16-bit steps are 3e-5
        # read in the other convention, y is flipped and nothing else changes
        other, _, _ = B.read_normals(path, normals_y="down" if y == "up" else "up")
        np.testing.assert_allclose(other[known] * [1, -1, 1], back[known], atol=1e-7)
    if suffix != ".npy":
        # OpenGL: green is light at the top of a sphere; DirectX: dark there
        assert green(tmp_path / f"up{suffix}", top) > 0.95 and green(tmp_path / f"up{suffix}", bottom) < 0.05
        assert green(tmp_path / f"down{suffix}", top) < 0.05 and green(tmp_path / f"down{suffix}", bottom) > 0.95
        up = B.read_raw(tmp_path / f"up{suffix}", None)[0].astype(int)
        down = B.read_raw(tmp_path / f"down{suffix}", None)[0].astype(int)
        inside = rgbn.mask
        np.testing.assert_array_equal(up[inside][:, [0, 2]], down[inside][:, [0, 2]])
        assert np.abs(up[inside][:, 1] + down[inside][:, 1] - 65535).max() <= 1


@pytest.fixture(scope="module")
def two_folders(tmp_path_factory):
    """The ball with an OpenGL and a DirectX normal map (otherwise the same files)."""
    root = tmp_path_factory.mktemp("maps")
    rgbn, _ = render_scene(SHAPE)
    out = {}
    for y in ("up", "down"):
        folder = root / y
        B.save_rgbn(rgbn, folder, encoding=B.ImageEncoding("uint8", "srgb", 3, ".png"))
        B.write_normals(folder / "normals.png", rgbn.normals, normals_y=y)
        S.save(demo_sketch(SHAPE), folder / "sketch.json")
        out[y] = folder
    return out


def test_a_directx_map_in_gives_a_directx_map_out(two_folders, tmp_path, capsys):
    _, top, _ = ball()
    for y in ("up", "down"):
        assert main(["warp", str(two_folders[y]), "--normals-y", y, "--float", "--out",
                     str(tmp_path / y)]) == 0
    capsys.readouterr()
    up, down = tmp_path / "up", tmp_path / "down"
    # the same warp: the pictures agree (the maps' codes decode to the same vectors, to float
    # rounding), the normal maps are each in their input's frame
    a, b = (B.read_image(p / "result.png")[0] for p in (up, down))
    assert np.abs(a - b).max() < 2e-3
    assert green(up / "warped_normals.png", top) > 0.9 and green(down / "warped_normals.png", top) < 0.1
    nu, ku, _ = B.read_normals(up / "warped_normals.png", normals_y="up")
    nd, kd, _ = B.read_normals(down / "warped_normals.png", normals_y="down")
    np.testing.assert_array_equal(ku, kd)
    np.testing.assert_allclose(nu[ku], nd[kd], atol=2e-3)
    fu, fd = np.load(up / "warped_normals.npy"), np.load(down / "warped_normals.npy")
    np.testing.assert_allclose(fd * [1, -1, 1], fu, atol=2e-3)
    np.testing.assert_allclose(B.read_normals(down / "warped_normals.npy", normals_y="down")[0][kd],
                               nd[kd], atol=1e-4)


def test_layers_and_editor_exports_follow_the_input(two_folders, tmp_path, capsys):
    import zipfile

    import cv2

    _, top, _ = ball()
    assert main(["warp", str(two_folders["down"]), "--normals-y", "down", "--out", str(tmp_path / "o"),
                 "--layers", str(tmp_path / "l.ora")]) == 0
    capsys.readouterr()
    with zipfile.ZipFile(tmp_path / "l.ora") as zf:
        n = cv2.imdecode(np.frombuffer(zf.read("data/004.png"), np.uint8), cv2.IMREAD_UNCHANGED)
        assert b'name="warped normals" src="data/004.png"' in zf.read("stack.xml")
    assert n[top][1] / 255 < 0.1  # BGRA: green is channel 1 either way

    from rgbnwarp.apps.server import EditorSession

    folder = two_folders["down"]
    s = EditorSession()
    try:
        s.open_files(folder / "shaded.png", folder / "albedo.png", folder / "normals.png",
                     folder / "mask.png", normals_y="down")
        res, _ = s.compute(json.loads((folder / "sketch.json").read_text()), kind="full")
        data, name, _ = s.export(res.id, "warped_normals")
        (tmp_path / name).write_bytes(data)
        assert green(tmp_path / name, top) < 0.1
    finally:
        s.close()


def test_a_folders_report_gives_its_maps_convention_and_a_flag_overrides_it(two_folders, tmp_path,
                                                                             capsys):
    folder = two_folders["down"]
    (folder / "report.json").write_text(json.dumps({"normals_y": "down"}))
    try:
        assert main(["warp", str(folder), "--out", str(tmp_path / "auto")]) == 0
        assert main(["warp", str(folder), "--normals-y", "down", "--out", str(tmp_path / "given")]) == 0
        assert (tmp_path / "auto" / "warped_normals.png").read_bytes() == \
            (tmp_path / "given" / "warped_normals.png").read_bytes()
        assert main(["warp", str(folder), "--normals-y", "up", "--out", str(tmp_path / "wrong")]) == 0
        assert (tmp_path / "wrong" / "result.png").read_bytes() != \
            (tmp_path / "auto" / "result.png").read_bytes()
    finally:
        (folder / "report.json").unlink()
    capsys.readouterr()


def test_normals_command_writes_either_convention_under_engine_names(tmp_path, capsys):
    rgbn, top, _ = ball()
    B.write_image(tmp_path / "rock.png", rgbn.shaded, rgbn.encoding)
    B.write_mask(tmp_path / "rock_silhouette.png", rgbn.mask)
    outs = {}
    for y, names, normal in (("up", "stem_normal", "rock_normal.png"), ("down", "stem_n", "rock_n.png")):
        out = tmp_path / f"est_{y}"
        assert main(["normals", "--shaded", str(tmp_path / "rock.png"), "--mask",
                     str(tmp_path / "rock_silhouette.png"), "--no-refine", "--normals-y", y,
                     "--names", names, "--float", "--out", str(out)]) == 0
        text = capsys.readouterr().out
        assert normal in text and ("DirectX" if y == "down" else "OpenGL") in text
        assert {p.name for p in out.iterdir()} >= {"rock.png", "rock_albedo.png", normal,
                                                    "rock_mask.png", normal.replace(".png", ".npy")}
        report = json.loads((out / "report.json").read_text())
        assert report["normals_y"] == y and report["names"] == names
        assert (green(out / normal, top) > 0.9) == (y == "up")
        outs[y] = (out, normal)
    nu = B.read_normals(outs["up"][0] / outs["up"][1], normals_y="up")[0]
    nd = B.read_normals(outs["down"][0] / outs["down"][1], normals_y="down")[0]
    np.testing.assert_allclose(nu, nd, atol=6e-5)  # a 16-bit step where (n + 1) / 2 rounds a tie
    np.testing.assert_allclose(np.load(outs["down"][0] / "rock_n.npy") * [1, -1, 1],
                               np.load(outs["up"][0] / "rock_normal.npy"), atol=1e-6)
    # the folder opens as written: its names and its convention (the report) found
    from rgbnwarp.io.inputs import resolve_inputs

    found = resolve_inputs(outs["down"][0])
    assert (found.shaded.name, found.normals.name, found.normals_y) == ("rock.png", "rock_n.png", "down")
    # --stem only with an engine style; a stem read back as another buffer is refused
    assert main(["normals", "--shaded", str(tmp_path / "rock.png"), "--mask",
                 str(tmp_path / "rock_silhouette.png"), "--stem", "x", "--out", str(tmp_path / "e")]) == 2
    assert "--stem names engine-style files" in capsys.readouterr().err
    assert main(["normals", "--shaded", str(tmp_path / "rock.png"), "--mask",
                 str(tmp_path / "rock_silhouette.png"), "--names", "stem_n", "--stem", "mask",
                 "--out", str(tmp_path / "e")]) == 2
    assert "--stem 'mask': mask.png would be read back as the mask" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


@pytest.mark.slow
def test_capture_writes_either_convention_under_engine_names(tmp_path, capsys):
    rgbn, top, _ = ball()
    folder = tmp_path / "photos" / "pebble"
    lights = CS.lights_ring(12, elevations=(40.0, 60.0, 80.0))
    photos = CS.render(rgbn.normals, rgbn.albedo, lights, specular=0.0, shininess=10, noise=0.0)
    CS.write_diligent(folder, photos, lights, np.ones((12, 3)), rgbn.mask)
    got = {}
    for y, names, normal in (("up", "rgbnwarp", "normals.png"), ("down", "stem_normal", "pebble_normal.png")):
        out = tmp_path / f"cap_{y}"
        assert main(["capture", str(folder), "--out", str(out), "--normals-y", y, "--names", names,
                     "--float"]) == 0, capsys.readouterr().err
        capsys.readouterr()
        assert (out / normal).is_file() and (out / normal.replace(".png", ".npy")).is_file()
        assert json.loads((out / "report.json").read_text())["normals_y"] == y
        assert (green(out / normal, top) > 0.9) == (y == "up")
        got[y] = B.read_normals(out / normal, normals_y=y)[0]
        from rgbnwarp.io.inputs import resolve_inputs

        found = resolve_inputs(out)
        assert found.normals.name == normal and found.normals_y == y
        assert found.shaded.name == ("shaded.png" if names == "rgbnwarp" else "pebble.png")
    np.testing.assert_allclose(got["up"], got["down"], atol=6e-5)
    # a rerun with other names replaces the folder's buffers (both are a capture's)
    assert main(["capture", str(folder), "--out", str(tmp_path / "cap_up"), "--names", "stem_n"]) == 0
    names = {p.name for p in (tmp_path / "cap_up").iterdir()}
    assert "pebble_n.png" in names and "normals.png" not in names
    capsys.readouterr()
