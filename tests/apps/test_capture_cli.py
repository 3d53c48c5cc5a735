"""`rgbnwarp capture`: the folder it writes opens in `edit` and warps with `warp`; bad inputs."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

import capture_scenes as S
from rgbnwarp import io as B
from rgbnwarp import sketch as SK
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    """The demo's glossy ball photographed under 16 lights: a DiLiGenT-layout folder (16-bit linear)."""
    folder = tmp_path_factory.mktemp("photos") / "ball"
    rgbn, _ = render_scene()
    lights = S.lights_ring(16, elevations=(40.0, 60.0, 80.0))
    inten = np.tile([[1.0, 0.95, 1.05]], (16, 1))
    photos = S.render(rgbn.normals, rgbn.albedo, lights, specular=0.4, shininess=80, noise=0.001)
    photos = photos * inten[:, None, None, :].astype(np.float32) / 1.05
    S.write_diligent(folder, photos, lights, inten * 1.0 / 1.05, rgbn.mask)
    SK.save(demo_sketch(), folder.parent / "sketch.json")
    return folder


@pytest.mark.slow
def test_capture_then_warp_and_edit_the_folder(capture_dir, tmp_path, capsys):
    out = tmp_path / "cap"
    assert main(["capture", str(capture_dir), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "wrote 7 files" in captured.out and "integrability" in captured.out
    assert "rgbnwarp: reading 16 photos" in captured.err
    report = json.loads((out / "report.json").read_text())
    rgbn_true, _ = render_scene()
    got = B.load_rgbn(out / "albedo.png", out / "normals.png", out / "shaded.png", out / "mask.png")
    inner = got.mask & rgbn_true.mask
    assert S.angles(got.normals, rgbn_true.normals, inner).mean() < 1.0
    assert report["lights"]["source"] == "given" and report["photos"] == 16

    # rgbnwarp warp takes the files as they are (default encodings), with the demo's sketch
    sketch = capture_dir.parent / "sketch.json"
    warped = tmp_path / "warped"
    rc = main(["warp", "--albedo", str(out / "albedo.png"), "--normals", str(out / "normals.png"),
               "--shaded", str(out / "shaded.png"), "--mask", str(out / "mask.png"),
               "--sketch", str(sketch), "--out", str(warped)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    result = B.read_image(warped / "result.png")[0]
    assert result.shape[:2] == got.shape
    warp_report = json.loads((warped / "report.json").read_text())
    assert warp_report["mode"] == "relit"

    # rgbnwarp edit FOLDER finds the buffers by name and runs a preview through its session
    from rgbnwarp.apps.server import EditorSession
    from rgbnwarp.apps.server.session import find_inputs

    found = find_inputs(out)
    assert {k: (v.name if v else None) for k, v in found.items()} == {
        "shaded": "shaded.png", "albedo": "albedo.png", "normals": "normals.png",
        "mask": "mask.png", "sketch": None}
    session = EditorSession()
    try:
        info = session.open_files(found["shaded"], found["albedo"], found["normals"], found["mask"])
        assert info["open"] and info["has_normals"] and (info["width"], info["height"]) == (320, 240)
        res = session.compute(json.loads(sketch.read_text()), kind="preview")
        assert res is not None
    finally:
        session.close()


def test_capture_help_and_method_ls(capture_dir, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["capture", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "light_directions.txt" in text and "--sphere" in text and "--quantization" in text
    assert main(["capture", str(capture_dir), "--out", str(tmp_path / "ls"), "--method", "ls",
                 "--float", "--shaded", "003.png"]) == 0
    report = json.loads((tmp_path / "ls" / "report.json").read_text())
    assert report["method"] == "ls" and report["shaded_photo"]["photo"] == "003.png"
    assert (tmp_path / "ls" / "normals.npy").is_file()


def test_capture_with_a_sphere_mask(tmp_path, capsys):
    z, n, albedo = S.bumps()
    lights = S.lights_ring(12)
    h, w = n.shape[:2]
    big_n = np.zeros((h, w + 70, 3))
    big_n[..., 2] = 1.0
    big_n[:, :w] = n
    big_a = np.zeros((h, w + 70, 3))
    big_a[:, :w] = albedo
    circle = (w + 35.0, h / 2, 30.0)
    photos = S.render(big_n, big_a, lights)
    for k, l in enumerate(lights):
        photos[k][:, w:] = S.mirror_sphere((h, w + 70), circle, l)[:, w:, None]
    folder = tmp_path / "photos"
    folder.mkdir()
    for k, img in enumerate(photos):
        B.write_image(folder / f"p{k:02d}.png", img, B.ImageEncoding("uint16", "linear", 3, ".png"))
    yy, xx = np.mgrid[0:h, 0:w + 70]
    B.write_mask(tmp_path / "sphere.png", (xx - circle[0]) ** 2 + (yy - circle[1]) ** 2 <= 30 ** 2)
    obj = np.zeros((h, w + 70), bool)
    obj[:, :w] = True
    B.write_mask(tmp_path / "object.png", obj)
    assert main(["capture", str(folder), "--sphere-mask", str(tmp_path / "sphere.png"),
                 "--mask", str(tmp_path / "object.png"), "--colorspace", "linear",
                 "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    lj = json.loads((tmp_path / "out" / "lights.json").read_text())
    got = np.array([e["direction"] for e in lj["lights"]])
    err = np.degrees(np.arccos(np.clip((got * lights).sum(axis=1), -1, 1)))
    assert err.max() <= 1.0, err
    # the calibrated lights.json is a light file for the next capture of the same rig
    assert main(["capture", *[str(p) for p in sorted(folder.iterdir())], "--lights",
                 str(tmp_path / "out" / "lights.json"), "--mask", str(tmp_path / "object.png"),
                 "--colorspace", "linear", "--out", str(tmp_path / "again")]) == 0
    capsys.readouterr()


def bad_cases(src, tmp):
    """(name, argv, pattern the one error line must match) for every bad input of the issue."""
    cases = []

    def variant(name, edit):
        folder = tmp / f"bad_{len(cases)}"
        shutil.copytree(src, folder)
        edit(folder)
        return folder

    def shrink(folder):
        img = B.read_image(folder / "004.png", colorspace="linear")[0]
        B.write_image(folder / "004.png", img[:-2], B.ImageEncoding("uint16", "linear", 3, ".png"))
    cases.append(("different sizes", [str(variant("size", shrink))],
                  r"004\.png: is 320x238 but 001\.png is 320x240; every photo .* same size"))

    def black(folder):
        img = B.read_image(folder / "007.png", colorspace="linear")[0]
        B.write_image(folder / "007.png", img * 0, B.ImageEncoding("uint16", "linear", 3, ".png"))
    cases.append(("all black", [str(variant("black", black))], r"007\.png: is all black"))

    def rows(folder):
        lines = (folder / "light_directions.txt").read_text().splitlines()
        (folder / "light_directions.txt").write_text("\n".join(lines[:-1]) + "\n")
    cases.append(("row count", [str(variant("rows", rows))],
                  r"light_directions\.txt: has 15 rows but there are 16 photos"))

    def nan(folder):
        lines = (folder / "light_directions.txt").read_text().splitlines()
        lines[4] = "0.1 nan 0.9"
        (folder / "light_directions.txt").write_text("\n".join(lines) + "\n")
    cases.append(("NaN direction", [str(variant("nan", nan))],
                  r"light_directions\.txt row 5: \(0\.1, nan, 0\.9\) is not finite"))

    def coplanar(folder):
        L = np.loadtxt(folder / "light_directions.txt")
        L[:, 2] = 0.3 * L[:, 0]  # every direction in the plane z = 0.3 x
        np.savetxt(folder / "light_directions.txt", L)
    cases.append(("coplanar", [str(variant("coplanar", coplanar))], r"coplanar"))

    def intens(folder):
        lines = (folder / "light_intensities.txt").read_text().splitlines()
        lines[2] = "1 -1 1"
        (folder / "light_intensities.txt").write_text("\n".join(lines) + "\n")
    cases.append(("negative intensity", [str(variant("int", intens))],
                  r"light_intensities\.txt row 3: intensity .* must be positive"))

    two = [str(src / "001.png"), str(src / "002.png")]
    (tmp / "two.txt").write_text("0 0 1\n0.5 0 0.8\n")
    cases.append(("two lights", [*two, "--lights", str(tmp / "two.txt")],
                  r"2 photo\(s\); photometric stereo needs at least 3"))
    (tmp / "three.txt").write_text("0 0 1\n0.5 0 0.8\n")
    three = [*two, str(src / "003.png")]
    cases.append(("list row count", [*three, "--lights", str(tmp / "three.txt")],
                  r"three\.txt: has 2 rows but there are 3 photos"))
    cases.append(("no lights", three, r"no light directions; give a light file \(--lights, one"))
    cases.append(("missing photo", [str(src / "001.png"), str(tmp / "nope.png"), str(src / "003.png"),
                                    "--lights", str(tmp / "three.txt")], r"nope\.png: no such file"))
    cases.append(("bad sphere", [*three, "--sphere", "1,2"], r"expected CX,CY,R"))
    (tmp / "m.json").write_text(json.dumps({"photos": [{"file": "a.png", "direction": [0, 0]}]}))
    cases.append(("manifest", [str(tmp / "m.json")], r"m\.json photo 1: 'direction' must be 3 numbers"))
    cases.append(("bands", [str(src), "--dark", "0.6", "--bright", "0.5"], r"dark \+ bright"))
    return cases


def test_bad_inputs_exit_2_with_one_line_naming_the_input_and_no_output(capture_dir, tmp_path,
                                                                        capsys):
    for name, argv, pattern in bad_cases(capture_dir, tmp_path):
        out = tmp_path / "out"
        assert main(["capture", *argv, "--out", str(out)]) == 2, name
        err = capsys.readouterr().err
        lines = [ln for ln in err.strip().splitlines() if ln.startswith("rgbnwarp: error")]
        assert len(lines) == 1, (name, err)
        assert re.search(pattern, lines[0]), (name, lines[0])
        assert "Traceback" not in err
        assert not out.exists(), name
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")], name


def test_capture_never_writes_over_its_inputs(tmp_path, capsys):
    # the DiLiGenT layout's own folder holds mask.png: writing the capture there would replace it
    import cv2

    src = tmp_path / "scene"
    src.mkdir()
    rng = np.random.default_rng(0)
    for k in range(4):
        cv2.imwrite(str(src / f"{k + 1:03d}.png"), rng.integers(20, 200, (16, 16, 3), dtype=np.uint8))
    (src / "filenames.txt").write_text("".join(f"{k + 1:03d}.png\n" for k in range(4)))
    (src / "light_directions.txt").write_text("0 0 1\n0.5 0 0.866\n0 0.5 0.866\n-0.5 0 0.866\n")
    cv2.imwrite(str(src / "mask.png"), np.full((16, 16), 255, np.uint8))
    before = {p.name: p.read_bytes() for p in src.iterdir()}
    assert main(["capture", str(src), "--out", str(src)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err
    assert {p.name: p.read_bytes() for p in src.iterdir()} == before
    # a hard link of an input inside an output folder is protected too
    out = tmp_path / "out"
    out.mkdir()
    (out / "mask.png").hardlink_to(src / "mask.png")
    assert main(["capture", str(src), "--out", str(out)]) == 2
    assert (src / "mask.png").read_bytes() == before["mask.png"]
    shutil.rmtree(out)
