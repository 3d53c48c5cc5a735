"""Bad input at the command line: one line, exit 2, no traceback, nothing lost."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from rgbnwarp.apps import animate as A
from rgbnwarp._shared.atomic import atomic_write_text
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def sketch_and_picture(tmp_path):
    import cv2

    picture = tmp_path / "shaded.png"
    cv2.imwrite(str(picture), np.full((60, 80, 3), 128, np.uint8))
    path = tmp_path / "sketch.json"
    path.write_text(json.dumps({
        "format": "rgbnwarp.sketch", "version": 1,
        "steps": [{"roi": [[20, 15], [60, 15], [60, 45], [20, 45]],
                   "target": [[60, 20], [70, 30], [60, 40]]}],
    }))
    return path, picture


def test_sketch_show_refuses_to_overwrite_its_backdrop(sketch_and_picture, capsys):
    sketch, picture = sketch_and_picture
    before = _digest(picture)
    assert main(["sketch", "show", str(sketch), "--image", str(picture), "-o", str(picture)]) == 2
    assert "is also an input of this command" in capsys.readouterr().err
    assert _digest(picture) == before


def test_from_svg_refuses_to_overwrite_the_drawing(tmp_path, capsys):
    svg = tmp_path / "drawing.svg"
    svg.write_text('<svg xmlns="http://www.w3.org/2000/svg" width="80" height="60">'
                   '<path id="roi" d="M 20 15 L 60 15 L 60 45 L 20 45 Z"/>'
                   '<path id="target" d="M 60 20 L 70 30 L 60 40"/></svg>')
    before = _digest(svg)
    assert main(["sketch", "from-svg", str(svg), "-o", str(svg)]) == 2
    assert "would be overwritten" in capsys.readouterr().err
    assert _digest(svg) == before


@pytest.mark.parametrize("name", ["folder", "overlay.xyz"])
def test_sketch_show_needs_a_picture_file_name(sketch_and_picture, tmp_path, capsys, name):
    sketch, picture = sketch_and_picture
    target = tmp_path / name
    if name == "folder":
        target.mkdir()
    assert main(["sketch", "show", str(sketch), "--image", str(picture), "-o", str(target)]) == 2
    assert "name it .png, .jpg or .tif" in capsys.readouterr().err


def test_atomic_write_into_a_folder_or_under_a_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="is a folder, not a file name"):
        atomic_write_text(tmp_path, "x")
    blocker = tmp_path / "file"
    blocker.write_text("keep")
    with pytest.raises(InputError, match="cannot write into the folder"):
        atomic_write_text(blocker / "out.txt", "x")
    assert blocker.read_text() == "keep"


@pytest.mark.parametrize("light", ["nan,45", "inf,45", "30,95", "30"])
def test_bad_light_is_refused_before_any_work(light, capsys):
    assert main(["warp", "--shaded", "missing.png", "--sketch", "missing.json", "--out", "o",
                 "--light", light]) == 2
    assert capsys.readouterr().err.startswith(f"rgbnwarp: error: --light '{light}'")


def test_demo_refuses_an_empty_output_folder(capsys):
    assert main(["demo", "--out", ""]) == 2
    assert "give the folder to write the demo into" in capsys.readouterr().err


@pytest.mark.subprocess
def test_usage_errors_are_one_line():
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "warp", "--fill", "foo"],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rgbnwarp: error: argument --fill")
    assert "rgbnwarp warp --help" in lines[0]


def test_warnings_are_printed_on_one_line(capsys):
    from rgbnwarp.apps import cli
    from rgbnwarp.errors import RGBNWarpWarning

    cli._show_warning(RGBNWarpWarning("two\n  lines"), RGBNWarpWarning, "x.py", 1)
    assert capsys.readouterr().err == "rgbnwarp: warning: two lines\n"


def test_animation_that_would_not_fit_in_memory_is_refused():
    rgbn, _ = render_scene((48, 64))
    sketch = demo_sketch((48, 64))
    frames = A.MAX_FRAMES_BYTES // (48 * 64 * 3 * 4) + 1
    with pytest.raises(InputError, match=r"would take .* GiB of memory; use at most \d+ frames"):
        A.animate(rgbn, sketch, frames)


def test_sketch_check_says_when_a_sketch_has_only_light_strokes(tmp_path, capsys):
    path = tmp_path / "light.json"
    path.write_text(json.dumps({"format": "rgbnwarp.sketch", "version": 1, "steps": [],
                                "light": {"highlight": [], "midtone": [[[10, 10], [20, 12]]]}}))
    assert main(["sketch", "check", str(path)]) == 0
    assert "no warping steps" in capsys.readouterr().out
