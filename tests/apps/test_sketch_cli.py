"""The ``rgbnwarp sketch`` commands: from-svg, check, show."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from rgbnwarp import sketch as sk
from rgbnwarp.apps.cli import main

DATA = Path(__file__).parents[1] / "data" / "sketch"


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _bad_sketch(tmp_path):
    doc = json.loads((DATA / "bulge.json").read_text())
    x, y = doc["steps"][0]["target"][0]
    r = np.hypot(x - 160, y - 120)
    doc["steps"][0]["target"][0] = [160 + (x - 160) * (r + 20) / r, 120 + (y - 120) * (r + 20) / r]  # 20 px out
    path = tmp_path / "far.json"
    path.write_text(json.dumps(doc))
    return path


def test_from_svg_writes_a_sketch(tmp_path, capsys):
    out = tmp_path / "s.json"
    code, text, _ = _run(capsys, "sketch", "from-svg", str(DATA / "transformed.svg"), "-o", str(out))
    assert code == 0 and "1 step(s), 3 light stroke(s)" in text
    s = sk.load(out)
    assert len(s.steps[0].split_points) == 2
    # --image gives the pixel size: the backdrop is 320x240 like the drawing's image element
    out2 = tmp_path / "s2.json"
    code, _, _ = _run(capsys, "sketch", "from-svg", str(DATA / "transformed.svg"), "-o", str(out2),
                      "--image", str(DATA / "backdrop.png"))
    assert code == 0 and sk.load(out2) == s


def test_from_svg_error_is_one_line_and_writes_nothing(tmp_path, capsys):
    svg = tmp_path / "d.svg"
    svg.write_text('<svg xmlns="http://www.w3.org/2000/svg" width="10" height="10"><path id="q" d="M0 0 L1 1"/></svg>')
    out = tmp_path / "s.json"
    code, _, err = _run(capsys, "sketch", "from-svg", str(svg), "-o", str(out))
    assert code == 2 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("rgbnwarp: error: ") and "found no paths named roi" in err
    assert list(tmp_path.iterdir()) == [svg]


def test_check_prints_a_summary(capsys):
    code, out, _ = _run(capsys, "sketch", "check", str(DATA / "bulge.json"), "--image", str(DATA / "backdrop.png"))
    assert code == 0
    assert "sketch: 1 step(s), image 320x240" in out
    assert "steps[0]: open L, fixed arc: auto" in out and "light: 1 highlight and 1 midtone" in out
    code, out, _ = _run(capsys, "sketch", "check", str(DATA / "bulge.json"), "--spacing", "4")
    assert code == 0 and "value samples" in out


def test_check_reports_bad_files(tmp_path, capsys):
    path = tmp_path / "v.json"
    path.write_text('{"format": "rgbnwarp.sketch", "version": 7, "steps": [], "x": 1}')
    code, _, err = _run(capsys, "sketch", "check", str(path))
    assert code == 2 and err.count("\n") == 1
    assert "v.json: 2 problems: sketch: unknown key 'x'" in err and "version: 7 is not supported" in err
    code, _, err = _run(capsys, "sketch", "check", str(_bad_sketch(tmp_path)))
    assert code == 2 and "steps[0].target: the start of L (" in err and err.count("\n") == 1


def test_show_writes_an_overlay(tmp_path, capsys):
    out = tmp_path / "overlay.png"
    code, text, _ = _run(capsys, "sketch", "show", str(DATA / "bulge.json"), "--image", str(DATA / "backdrop.png"),
                         "-o", str(out))
    assert code == 0 and "samples" in text
    img = cv2.imread(str(out))
    assert img.shape == (720, 960, 3)  # 320x240 upscaled 3x for legibility
    # the moving arc is drawn in red, the fixed arc in blue, L in green (BGR)
    assert ((img[:, :, 2] > 200) & (img[:, :, 1] < 90) & (img[:, :, 0] < 90)).sum() > 100
    assert ((img[:, :, 0] > 200) & (img[:, :, 1] < 150) & (img[:, :, 2] < 60)).sum() > 100
    assert ((img[:, :, 1] > 200) & (img[:, :, 0] < 110) & (img[:, :, 2] < 110)).sum() > 100
    # without --image: a dark canvas that holds the sketch
    out2 = tmp_path / "plain.png"
    assert _run(capsys, "sketch", "show", str(DATA / "bulge.json"), "-o", str(out2))[0] == 0
    assert cv2.imread(str(out2)) is not None


def test_show_errors_write_nothing(tmp_path, capsys):
    out = tmp_path / "overlay.png"
    bad = _bad_sketch(tmp_path)
    code, _, err = _run(capsys, "sketch", "show", str(bad), "--image", str(DATA / "backdrop.png"), "-o", str(out))
    assert code == 2 and not out.exists() and err.count("\n") == 1
    code, _, err = _run(capsys, "sketch", "show", str(DATA / "bulge.json"), "--step", "3", "-o", str(out))
    assert code == 2 and "--step 3: the sketch has steps 0 to 0" in err and not out.exists()
    light = tmp_path / "light.json"
    light.write_text(json.dumps({"format": "rgbnwarp.sketch", "version": 1, "steps": [],
                                 "light": {"highlight": [[[1, 1]]]}}))
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"format": "rgbnwarp.sketch", "version": 1, "steps": []}))
    code, _, err = _run(capsys, "sketch", "show", str(empty), "-o", str(out))
    assert code == 2 and "has no steps and no light strokes" in err and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.json", "far.json", "light.json"]
    # light strokes alone are drawn
    assert _run(capsys, "sketch", "show", str(light), "-o", str(out))[0] == 0 and out.exists()


def test_show_draws_the_light_strokes_and_reads_linear_photos(tmp_path, capsys):
    from rgbnwarp.io.colour import ImageEncoding
    from rgbnwarp.io.files import write_image

    sketch = json.loads((DATA / "bulge.json").read_text())
    h, w = cv2.imread(str(DATA / "backdrop.png")).shape[:2]
    sketch["light"] = {"highlight": [[[w * 0.3, h * 0.3], [w * 0.35, h * 0.3]]],
                       "midtone": [[[w * 0.6, h * 0.7], [w * 0.7, h * 0.75]]], "brush_radius": 3.0}
    path = tmp_path / "lit.json"
    path.write_text(json.dumps(sketch))
    dark = np.full((h, w, 3), 0.05, np.float32)  # a dim linear photo
    photo = tmp_path / "photo.png"
    write_image(photo, dark, ImageEncoding("uint8", "linear", 3, ".png"))
    shown = {}
    for space in ("srgb", "linear"):
        out = tmp_path / f"{space}.png"
        assert _run(capsys, "sketch", "show", str(path), "--image", str(photo), "--colorspace", space,
                    "-o", str(out))[0] == 0
        shown[space] = cv2.imread(str(out))
    img = shown["linear"]
    # read as linear the photo is shown brighter (0.05 linear is sRGB code ~63, not 13)
    assert np.median(img) > 2 * np.median(shown["srgb"])
    # the strokes: cyan (BGR 240, 200, 40) midtones, pale yellow highlights
    assert ((img[:, :, 0] > 200) & (img[:, :, 1] > 170) & (img[:, :, 2] < 80)).sum() > 50
    assert ((img[:, :, 0] > 170) & (img[:, :, 1] > 220) & (img[:, :, 2] > 220)).sum() > 50


def test_show_with_skeletons_closed_target(tmp_path, capsys):
    shutil.copy(DATA / "closed_arcs.svg", tmp_path / "c.svg")
    sketch = tmp_path / "c.json"
    assert _run(capsys, "sketch", "from-svg", str(tmp_path / "c.svg"), "-o", str(sketch))[0] == 0
    out = tmp_path / "c.png"
    code, _, _ = _run(capsys, "sketch", "show", str(sketch), "-o", str(out))
    assert code == 0 and np.asarray(cv2.imread(str(out))).mean() > 10


def test_sketch_without_subcommand_prints_help(capsys):
    code, out, _ = _run(capsys, "sketch")
    assert code == 0 and "from-svg" in out and "check" in out and "show" in out
