"""`rgbnwarp warp` and `rgbnwarp demo`: outputs, report, and every kind of bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene

REPO = Path(__file__).resolve().parents[2]
OUTPUTS = ["result.png", "color_warp.png", "warped_albedo.png", "warped_normals.png", "residue.png",
           "seam.png", "uncovered.png", "report.json"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """The demo scene written to files, 16-bit sRGB for the colour buffers."""
    folder = tmp_path_factory.mktemp("inputs")
    rgbn, lighting = render_scene()
    enc = B.ImageEncoding("uint16", "srgb", 3, ".png")
    B.save_rgbn(rgbn, folder, encoding=enc)
    sketch = demo_sketch()
    S.save(sketch, folder / "sketch.json")
    S.save(S.Sketch(steps=sketch.steps), folder / "nolight.json")
    lighting.save(folder / "lighting.json")
    return folder


def args_for(inputs, out, *extra):
    return ["warp", "--albedo", str(inputs / "albedo.png"), "--normals", str(inputs / "normals.png"),
            "--shaded", str(inputs / "shaded.png"), "--mask", str(inputs / "mask.png"),
            "--sketch", str(inputs / "sketch.json"), "--out", str(out), *extra]


def test_warp_writes_every_output_in_the_input_encoding(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(args_for(inputs, out, "--float")) == 0
    printed = capsys.readouterr().out
    assert f"to {out}/ (relit mode)" in printed and "light: azimuth" in printed
    names = {p.name for p in out.iterdir()}
    assert set(OUTPUTS) <= names
    assert {n.replace(".png", ".npy") for n in OUTPUTS if n.endswith(".png")} <= names
    stored = cv2.imread(str(out / "result.png"), cv2.IMREAD_UNCHANGED)
    assert stored.dtype == np.uint16 and stored.shape == (240, 320, 3)
    result, enc = B.read_image(out / "result.png")
    assert enc.colorspace == "srgb"
    exact = np.load(out / "result.npy")
    np.testing.assert_allclose(result, np.clip(exact, 0, 1), atol=2e-4)
    shaded, _ = B.read_image(inputs / "shaded.png")
    alpha = np.load(out / "seam.npy")
    assert alpha.max() == 1.0 and 0 < (alpha > 0).mean() < 0.05
    changed = np.abs(exact - shaded).max(axis=2) > 0
    assert 0 < changed.sum() < changed.size / 2
    normals, known, _ = B.read_normals(out / "warped_normals.png")
    np.testing.assert_allclose(normals[known], np.load(out / "warped_normals.npy")[known], atol=1e-4)
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "relit"
    assert {"ambient", "direction", "intensity", "specular", "shininess"} <= set(report["lighting"])
    step = report["steps"][0]
    for key in ("n_values", "n_hermite", "fit", "min_det", "folded_pixels"):
        assert key in step
    assert "max_value_residual_px" in step["fit"]
    assert report["min_det"] > 0 and report["folded_pixels"] == 0
    assert {"light", "field", "deform", "relight"} <= set(report["seconds"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_lighting_file_no_relight_and_new_light(inputs, tmp_path, capsys):
    assert main(args_for(inputs, tmp_path / "a", "--lighting", str(inputs / "lighting.json"),
                         "--fill", "ns")) == 0
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    expect = json.loads((inputs / "lighting.json").read_text())
    np.testing.assert_allclose(rep["lighting"]["direction"], expect["direction"])
    assert rep["fill"] == "ns"
    args = args_for(inputs, tmp_path / "b", "--no-relight")
    args[args.index("--sketch") + 1] = str(inputs / "nolight.json")
    assert main(args) == 0
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert rep["mode"] == "color" and rep["lighting"] is None
    assert not (tmp_path / "b" / "warped_normals.png").exists()
    plain = ["warp", "--shaded", str(inputs / "shaded.png"), "--sketch", str(inputs / "sketch.json"),
             "--out", str(tmp_path / "c")]
    assert main(plain) == 0
    assert json.loads((tmp_path / "c" / "report.json").read_text())["mode"] == "color"
    capsys.readouterr()


def bad_cases(inputs, tmp):
    """(name, argv, message regex) for every kind of bad input."""
    (tmp / "broken.png").write_bytes(b"garbage")
    (tmp / "bad.json").write_text('{"format": "rgbnwarp.sketch", "version": 7, "steps": []}')
    (tmp / "notjson.json").write_text("{")
    (tmp / "light_bad.json").write_text('{"ambient": [0, 0, 0]}')
    cv2.imwrite(str(tmp / "small.png"), np.zeros((100, 100, 3), np.uint8))
    cv2.imwrite(str(tmp / "grey_normals.png"), np.zeros((240, 320), np.uint8))
    holes = cv2.imread(str(inputs / "normals.png"), cv2.IMREAD_UNCHANGED)
    holes[120, 140] = 0
    cv2.imwrite(str(tmp / "holes.png"), holes)
    (tmp / "afile").write_text("x")

    def with_(key, value, *extra):
        argv = args_for(inputs, tmp / "out", *extra)
        if key:
            argv[argv.index(key) + 1] = str(value)
        return argv

    no_albedo = [a for a in args_for(inputs, tmp / "out")]
    i = no_albedo.index("--albedo")
    del no_albedo[i:i + 2]
    return [
        ("missing file", with_("--shaded", tmp / "nothere.png"), r"nothere\.png: no such file"),
        ("broken image", with_("--albedo", tmp / "broken.png"), r"broken\.png: cannot decode as PNG"),
        ("unsupported type", with_("--albedo", tmp / "afile"), r"unsupported file type"),
        ("size mismatch", with_("--albedo", tmp / "small.png"),
         r"albedo '.*small\.png' has shape 100x100(x3)? but shaded '.*shaded\.png' has 240x320"),
        ("normals channels", with_("--normals", tmp / "grey_normals.png"),
         r"grey_normals\.png: a normal map needs 3 channels"),
        ("zero normal in mask", with_("--normals", tmp / "holes.png"),
         r"1 pixels have zero normals inside the mask .*x=140, y=120"),
        ("bad sketch version", with_("--sketch", tmp / "bad.json"), r"bad\.json: .*version"),
        ("sketch not json", with_("--sketch", tmp / "notjson.json"), r"notjson\.json"),
        ("no light", with_("--sketch", inputs / "nolight.json"),
         r"relighting needs the light, and the sketch has no light strokes: draw a midtone stroke"),
        ("bad lighting file", with_("", None, "--lighting", str(tmp / "light_bad.json")),
         r"light_bad\.json: lighting is missing direction, intensity"),
        ("bad --light", with_("", None, "--light", "north"),
         r"--light 'north': expected AZIMUTH,ELEVATION in degrees"),
        ("albedo without normals", no_albedo, r"--albedo and --normals go together"),
        ("out is a file", with_("--out", tmp / "afile"), r"afile: exists and is not a folder"),
        ("pixel limit", with_("", None), r"over the limit of 1,000 pixels \(a guard against "
         r"decompression bombs\); raise it with the environment variable RGBNWARP_MAX_PIXELS$"),
    ]


def test_bad_inputs_exit_2_with_one_line_and_no_output(inputs, tmp_path, capsys, monkeypatch):
    cases = bad_cases(inputs, tmp_path)
    for name, argv, pattern in cases:
        if name == "pixel limit":
            monkeypatch.setenv("RGBNWARP_MAX_PIXELS", "1000")
        assert main(argv) == 2, name
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert lines[-1].startswith("rgbnwarp: error: "), (name, err)
        assert len([ln for ln in lines if ln.startswith("rgbnwarp: error")]) == 1, (name, err)
        import re
        assert re.search(pattern, lines[-1]), (name, lines[-1])
        assert "Traceback" not in err
        assert not (tmp_path / "out").exists(), name
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")], name
        monkeypatch.delenv("RGBNWARP_MAX_PIXELS", raising=False)


@pytest.mark.subprocess
def test_fresh_process_error_has_no_traceback(inputs, tmp_path):
    argv = args_for(inputs, tmp_path / "out")
    argv[argv.index("--sketch") + 1] = str(inputs / "nolight.json")
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", *argv], capture_output=True, text=True,
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(REPO / "src")})
    assert proc.returncode == 2
    assert proc.stderr.startswith("rgbnwarp: error: ")  # the message names the sketch (issue 18)
    assert "nolight.json: relighting needs the light" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.subprocess
def test_demo_from_a_fresh_process(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "demo", "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(REPO / "src")})
    assert proc.returncode == 0, proc.stderr
    assert f"side-by-side picture: {out / 'demo.png'}" in proc.stdout
    names = {p.name for p in out.iterdir()}
    assert set(OUTPUTS) <= names and "demo.png" in names and "sketch.json" in names
    picture = cv2.imread(str(out / "demo.png"))
    assert picture.shape == (240 + 28, 4 * 320, 3)
    # the four panels differ: the warp changed the picture, the relighting changed the warp
    panels = [picture[28:, k * 320:(k + 1) * 320].astype(int) for k in range(4)]
    assert np.abs(panels[1] - panels[0]).mean() > 1 and np.abs(panels[2] - panels[1]).mean() > 0.3
    # the written inputs run through `rgbnwarp warp` again
    again = ["warp", "--albedo", str(out / "input_albedo.png"), "--normals",
             str(out / "input_normals.png"), "--shaded", str(out / "input_shaded.png"), "--mask",
             str(out / "input_mask.png"), "--sketch", str(out / "sketch.json"), "--out",
             str(tmp_path / "again")]
    assert main(again) == 0
    a, _ = B.read_image(out / "result.png")
    b, _ = B.read_image(tmp_path / "again" / "result.png")
    assert np.abs(a - b).mean() < 2e-3


def test_progress_on_stderr_for_large_images(inputs, tmp_path, capsys, monkeypatch):
    import rgbnwarp.apps.cli_commands as cli

    monkeypatch.setattr(cli, "_PROGRESS_PIXELS", 1000)
    assert main(args_for(inputs, tmp_path / "out")) == 0
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert all(line.startswith("rgbnwarp: ") for line in lines), err
    for stage in ("light: estimating light and material", "fit: step 1/1: fitting the field",
                  "field: step 1/1: evaluating the field", "relight: step 1/1: relighting",
                  "writing the outputs"):
        assert any(stage in line for line in lines), (stage, err)
    monkeypatch.setattr(cli, "_PROGRESS_PIXELS", 10 ** 9)
    assert main(args_for(inputs, tmp_path / "out2")) == 0
    assert "rgbnwarp:" not in capsys.readouterr().err


def test_a_failure_while_writing_leaves_nothing(inputs, tmp_path, capsys, monkeypatch):
    from rgbnwarp.errors import ImageFileError

    def breaking(write):
        def broken(path, *args, **kw):  # the mask fails, whichever writer writes it
            if Path(path).name == "seam.png":
                raise ImageFileError(f"{path}: disk full")
            write(path, *args, **kw)
        return broken

    for name in ("write_stored", "write_png_bands"):
        monkeypatch.setattr(B, name, breaking(getattr(B, name)))
    assert main(args_for(inputs, tmp_path / "out")) == 2
    assert "disk full" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_the_demo_is_reproduced_by_the_warp_command_it_prints(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    command = next(line for line in printed.splitlines() if line.startswith("rerun it yourself: "))
    argv = command.split()[command.split().index("warp"):]  # after the program's path
    assert main(argv) == 0
    for name in ("result.png", "color_warp.png", "warped_normals.png", "residue.png"):
        assert (out / "again" / name).read_bytes() == (out / name).read_bytes(), name


def test_global_light_on_a_masked_picture_and_a_negative_azimuth_without_equals(inputs, tmp_path, capsys):
    """--light -30,40 (argparse would take '-30,40' for an option) relights the mask's region."""
    import json

    argv = [a for a in args_for(inputs, tmp_path / "out")] + ["--light", "-30,40"]
    assert main(argv) == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["mode"] == "global"
    d = report["new_lighting"]["direction"]
    assert abs(np.degrees(np.arctan2(d[1], d[0])) + 30) < 1e-6


def test_a_folder_an_earlier_version_wrote_is_replaced_and_a_strangers_is_refused(inputs, tmp_path, capsys):
    # earlier versions called the seam mask alpha: their folders are still ours to replace
    out = tmp_path / "out"
    assert main(args_for(inputs, out, "--float")) == 0
    (out / "seam.png").rename(out / "alpha.png")
    (out / "seam.npy").rename(out / "alpha.npy")
    assert main(args_for(inputs, out)) == 0
    names = {p.name for p in out.iterdir()}
    assert "seam.png" in names and not names & {"alpha.png", "alpha.npy"}
    capsys.readouterr()
    (out / "notes.txt").write_text("mine")
    assert main(args_for(inputs, out)) == 2
    err = capsys.readouterr().err
    assert "notes.txt" in err and "which this command did not write" in err
    assert (out / "notes.txt").read_text() == "mine"
