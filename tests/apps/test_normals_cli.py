"""`rgbnwarp normals`: end to end (the folder opens in the editor and warps), bad input, and DiLiGenT."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch
from demo_scenes import demo_photo_folder
from rgbnwarp.normals import angular_error, estimate_normals
from rgbnwarp.normals.io import OUTPUT_FILES, load_curves
from rgbnwarp.light import Lighting


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo's ball saved as a photo and a mask, with the demo's sketch."""
    folder = tmp_path_factory.mktemp("scene")
    rgbn, lighting = demo_photo_folder(folder)
    return folder, rgbn, lighting


@pytest.mark.slow
def test_normals_folder_opens_in_the_editor_and_warps(scene, tmp_path, capsys):
    folder, rgbn, _ = scene
    out = tmp_path / "est"
    rc = main(["normals", "--shaded", str(folder / "photo.png"), "--mask", str(folder / "mask.png"),
               "--sketch", str(folder / "sketch.json"), "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert sorted(p.name for p in out.iterdir()) == sorted(OUTPUT_FILES)
    assert "light (strokes)" in text and f"rgbnwarp edit {out}" in text
    normals, known, _ = B.read_normals(out / "normals.png")
    assert (known == rgbn.mask).all()
    assert angular_error(normals, rgbn.normals, rgbn.mask).mean() < 12.0
    report = json.loads((out / "report.json").read_text())
    assert report["light_source"] == "strokes" and report["refinement"]["ran"]
    Lighting.load(out / "lighting.json")

    # the editor finds the buffers by name and opens them
    from rgbnwarp.apps.server import EditorSession
    from rgbnwarp.apps.server.session import find_inputs

    found = find_inputs(out)
    assert {k: (v.name if v else None) for k, v in found.items()} == {
        "shaded": "shaded.png", "albedo": "albedo.png", "normals": "normals.png", "mask": "mask.png",
        "sketch": None}
    session = EditorSession(sketch_path=tmp_path / "sketch.json")
    try:
        info = session.open_files(found["shaded"], found["albedo"], found["normals"], found["mask"])
        assert info["global_relight"] is False
    finally:
        session.close()

    # and it warps, relit, close to the warp made with the true normals
    def warp(albedo, normals, dest):
        rc = main(["warp", "--albedo", str(albedo), "--normals", str(normals), "--shaded",
                   str(out / "shaded.png"), "--mask", str(out / "mask.png"), "--sketch",
                   str(folder / "sketch.json"), "--out", str(dest), "--float"])
        assert rc == 0, capsys.readouterr().err
        return np.load(dest / "result.npy")

    B.write_image(tmp_path / "true_albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(tmp_path / "true_normals.png", rgbn.normals)
    estimated = warp(out / "albedo.png", out / "normals.png", tmp_path / "w_est")
    truth = warp(tmp_path / "true_albedo.png", tmp_path / "true_normals.png", tmp_path / "w_true")
    from rgbnwarp.constraints import build_constraints

    region = build_constraints(demo_sketch().steps[0], rgbn.shape).target_region
    diff = np.abs(estimated - truth)[region].mean()
    assert diff < 0.03, diff


def test_no_refine_and_profile_options(scene, tmp_path, capsys):
    folder, rgbn, _ = scene
    out = tmp_path / "flat"
    rc = main(["normals", "--shaded", str(folder / "photo.png"), "--mask", str(folder / "mask.png"),
               "--no-refine", "--profile", "flat", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    a, _, _ = B.read_normals(out / "normals.png")
    b, _, _ = B.read_normals(out / "inflated_normals.png")
    np.testing.assert_array_equal(a, b)
    report = json.loads((out / "report.json").read_text())
    assert report["profile"]["exponent"] == 0.25 and report["light_source"] == "auto"


@pytest.mark.parametrize("case, message", [
    ("empty", "--mask .*: is empty"),
    ("full", "--mask .*: covers the whole picture"),
    ("size", r"--mask .*: is 30x20 but --shaded .* is 320x240"),
    ("outside", "no midtone stroke touches the mask"),
    ("curves", r"curves\[0\].kind: must be one of ridge, crease, height"),
])
def test_bad_input_exits_2_and_writes_nothing(scene, tmp_path, capsys, case, message):
    folder, rgbn, _ = scene
    mask = folder / "mask.png"
    extra = []
    if case in ("empty", "full", "size"):
        mask = tmp_path / "m.png"
        arr = {"empty": np.zeros(rgbn.shape, bool), "full": np.ones(rgbn.shape, bool),
               "size": np.ones((20, 30), bool)}[case]
        B.write_mask(mask, arr)
    elif case == "outside":
        sk = S.Sketch(steps=[], light=S.LightStrokes(midtone=[np.array([[5.0, 5.0], [30.0, 5.0]])]))
        S.save(sk, tmp_path / "off.json")
        extra = ["--sketch", str(tmp_path / "off.json")]
    else:
        (tmp_path / "c.json").write_text(json.dumps({"format": "rgbnwarp.normals-curves", "version": 1,
                                                     "curves": [{"kind": "bump", "points": [[1, 2]]}]}))
        extra = ["--curves", str(tmp_path / "c.json")]
    out = tmp_path / "out"
    rc = main(["normals", "--shaded", str(folder / "photo.png"), "--mask", str(mask), "--out", str(out)]
              + extra)
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rgbnwarp: error: ")
    import re

    assert re.search(message, lines[0]), lines[0]
    assert "Traceback" not in err
    assert not out.exists()


def test_curves_file(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"format": "rgbnwarp.normals-curves", "version": 1, "curves": [
        {"kind": "ridge", "points": [[1, 2], [3, 4]]}, {"kind": "height", "points": [[5, 5]], "height": 7}]}))
    curves = load_curves(path)
    assert [c.kind for c in curves] == ["ridge", "height"] and curves[1].height == 7.0
    path.write_text(json.dumps({"format": "rgbnwarp.normals-curves", "version": 2, "curves": []}))
    from rgbnwarp.errors import InputError

    with pytest.raises(InputError, match="version 2 is not supported"):
        load_curves(path)
    path.write_text(json.dumps({"format": "rgbnwarp.normals-curves", "version": 1,
                                "curves": [{"points": [[1, 2]], "width": 3}]}))
    with pytest.raises(InputError, match=r"curves\[0\]: unknown key\(s\) width"):
        load_curves(path)


# -- DiLiGenT --------------------------------------------------------------------------------


def _diligent(data_dir, obj, photo="008"):
    folder = data_dir / obj
    raw = cv2.imread(str(folder / f"{photo}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
    row = int(photo) - 1
    intensity = np.loadtxt(folder / "light_intensities.txt")[row]
    direction = np.loadtxt(folder / "light_directions.txt")[row]
    img = (raw / 255.0 / intensity).astype(np.float32)
    mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    return img, (raw >= 255).any(-1), mask, direction, np.load(folder / "normal_gt.npy")


@pytest.mark.data
@pytest.mark.slow
def test_diligent_ball_within_5_degrees(data_dir):
    img, sat, mask, direction, gt = _diligent(data_dir, "ball")
    calibrated = Lighting(ambient=[0, 0, 0], direction=direction, intensity=1.0)
    res = estimate_normals(img, mask, saturated=sat, lighting=calibrated)
    assert angular_error(res.inflated, gt, mask).mean() < 5.0
    assert angular_error(res.rgbn.normals, gt, mask).mean() < 5.0
