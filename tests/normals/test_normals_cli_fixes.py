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


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo's ball saved as a photo (8-bit sRGB) and a mask, with the demo's sketch."""
    folder = tmp_path_factory.mktemp("scene")
    rgbn, lighting = render_scene()
    B.write_image(folder / "photo.png", rgbn.shaded, rgbn.encoding)
    B.write_mask(folder / "mask.png", rgbn.mask)
    S.save(demo_sketch(), folder / "sketch.json")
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
