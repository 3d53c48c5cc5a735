"""`rgbnwarp estimate-light`: summary, JSON output and one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rgbnwarp.apps.cli import main
from rgbnwarp.light import Lighting, shade

LIGHT = Lighting(ambient=[0.05, 0.04, 0.06], direction=[0.4, 0.3, 0.8], intensity=0.8, specular=0.5, shininess=40.0)


@pytest.fixture
def files(tmp_path):
    """A rendered sphere as .npy buffers, a mask and a sketch with light strokes."""
    import cv2

    size, radius = 120, 50.0
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    x, y = (xx - 60) / radius, -(yy - 60) / radius
    inside = x * x + y * y < 0.98
    n = np.stack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, None))], -1)
    n[~inside] = 0
    n = n.astype(np.float32)
    albedo = np.where(inside[..., None], 0.6, 0.0).astype(np.float32) * np.array([1.0, 0.9, 0.8], np.float32)
    shaded = shade(albedo, n, LIGHT)
    np.save(tmp_path / "albedo.npy", albedo)
    np.save(tmp_path / "normals.npy", n)
    np.save(tmp_path / "shaded.npy", shaded)
    cv2.imwrite(str(tmp_path / "mask.png"), inside.astype(np.uint8) * 255)
    # the highlight sits where n = h; draw the strokes there and on a lit band (pixel x, y)
    h = LIGHT.half_vector
    hx, hy = 60 + radius * h[0], 60 - radius * h[1]
    sketch = {
        "format": "rgbnwarp.sketch", "version": 1, "steps": [],
        "light": {"highlight": [[[hx - 3, hy], [hx + 3, hy]]],
                  "midtone": [[[40, 40], [45, 60], [50, 80]], [[60, 95], [80, 90]]],
                  "brush_radius": 3.0},
    }
    (tmp_path / "sketch.json").write_text(json.dumps(sketch))
    args = ["estimate-light", "--albedo", str(tmp_path / "albedo.npy"), "--normals", str(tmp_path / "normals.npy"),
            "--shaded", str(tmp_path / "shaded.npy"), "--mask", str(tmp_path / "mask.png"),
            "--sketch", str(tmp_path / "sketch.json")]
    return tmp_path, args


def angle(u, v):
    return float(np.degrees(np.arccos(np.clip(np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))


def test_summary(files, capsys):
    _, args = files
    assert main(args) == 0
    out = capsys.readouterr().out
    for word in ("light direction", "azimuth", "elevation", "intensity", "ambient (RGB)", "k_s", "alpha",
                 "residual RMS", "midtone pixels", "highlight pixels"):
        assert word in out


def test_json_is_what_warp_reads(files, capsys):
    _, args = files
    assert main(args + ["--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"ambient", "direction", "intensity", "specular", "shininess", "diagnostics"} <= set(data)
    est = Lighting.from_dict(data)
    assert angle(est.direction, LIGHT.direction) < 0.01
    assert est.intensity == pytest.approx(LIGHT.intensity, rel=1e-3)
    assert data["diagnostics"]["method"] == "joint"


def test_paper_method_option(files, capsys):
    _, args = files
    assert main(args + ["--json", "--method", "paper"]) == 0
    assert json.loads(capsys.readouterr().out)["diagnostics"]["method"] == "paper"


def _fails(args, capsys, match):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert match in err
    return err


def test_missing_sketch_file(files, capsys):
    tmp, args = files
    args[args.index("--sketch") + 1] = str(tmp / "nope.json")
    _fails(args, capsys, "nope.json")


def test_sketch_without_light_strokes(files, capsys):
    tmp, args = files
    (tmp / "nolight.json").write_text(json.dumps({
        "format": "rgbnwarp.sketch", "version": 1,
        "steps": [{"roi": [[10, 10], [50, 10], [50, 50], [10, 50]], "target": [[10, 30], [30, 20], [50, 30]]}]}))
    args2 = list(args)
    args2[args2.index("--sketch") + 1] = str(tmp / "nolight.json")
    _fails(args2, capsys, "has no light strokes")


def test_midtone_stroke_off_the_object(files, capsys):
    tmp, args = files
    (tmp / "sketch.json").write_text(json.dumps({
        "format": "rgbnwarp.sketch", "version": 1, "steps": [],
        "light": {"highlight": [], "midtone": [[[2, 2], [15, 2]]], "brush_radius": 2.0}}))
    _fails(args, capsys, "midtone stroke: lies off the object (none of its")


def test_buffers_of_different_sizes(files, capsys):
    tmp, args = files
    np.save(tmp / "small.npy", np.zeros((10, 10, 3), np.float32))
    args[args.index("--albedo") + 1] = str(tmp / "small.npy")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
