"""Adversarial inputs (issue 18): every case of the hardening pass, kept as a test.

Each test feeds one kind of hostile or careless input and checks the promise of
DESIGN.md: a one-line error naming the input and the fix (exit status 2, HTTP
422), nothing lost, nothing half-written, no silent wrong result, no hang.
Everything is written under pytest's tmp_path.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pytest

from rgbnwarp import buffers as B
from rgbnwarp import sketch as S
from rgbnwarp.cli import main
from rgbnwarp.demo import demo_sketch, render_scene
from rgbnwarp.errors import ImageFileError, InputError, SketchError

SHAPE = (64, 64)


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tree(folder):
    """{relative path: digest} of every file under ``folder``."""
    return {str(p.relative_to(folder)): _digest(p) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo scene as files (albedo, normals, shaded, mask, sketch) in one folder."""
    root = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene(SHAPE)
    B.write_image(root / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_image(root / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(root / "normals.png", rgbn.normals)
    B.write_mask(root / "mask.png", rgbn.mask)
    S.save(demo_sketch(SHAPE), root / "sketch.json")
    return root


def warp_args(folder, out, *extra, shaded=None):
    return ["warp", "--albedo", str(folder / "albedo.png"), "--normals", str(folder / "normals.png"),
            "--shaded", str(shaded or folder / "shaded.png"), "--mask", str(folder / "mask.png"),
            "--sketch", str(folder / "sketch.json"), "--out", str(out), *extra]


def _one_line_error(capsys, *words):
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("rgbnwarp: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# -- data loss: outputs never replace inputs; output folders all or none ----------------


def test_warp_out_dot_beside_its_inputs_is_refused(scene, tmp_path, capsys, monkeypatch):
    work = tmp_path / "w"
    work.mkdir()
    for p in scene.iterdir():
        (work / p.name).write_bytes(p.read_bytes())
    before = _tree(work)
    monkeypatch.chdir(work)
    assert main(warp_args(work, ".")) == 2
    _one_line_error(capsys, "did not write", "choose a new or empty folder")
    assert _tree(work) == before


@pytest.mark.parametrize("link", ["same", "hardlink"])
def test_warp_refuses_an_output_that_is_its_own_input(scene, tmp_path, capsys, link):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    capsys.readouterr()
    shaded = out / "result.png"
    if link == "hardlink":
        shaded = tmp_path / "linked.png"
        os.link(out / "result.png", shaded)
    before = _tree(out)
    assert main(warp_args(scene, out, shaded=shaded)) == 2
    _one_line_error(capsys, "is an input of this command")
    assert _tree(out) == before


def test_output_folder_holds_exactly_one_runs_files(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    assert (out / "warped_albedo.png").exists()
    assert main(warp_args(scene, out, "--no-relight")) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "color"
    names = sorted(p.name for p in out.iterdir())
    assert names == ["alpha.png", "color_warp.png", "report.json", "result.png", "uncovered.png"]


def test_output_folder_is_replaced_all_or_none(scene, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(warp_args(scene, out)) == 0
    (out / "alpha.png").unlink()
    (out / "alpha.png").mkdir()
    before = _tree(out)
    assert main(warp_args(scene, out, "--no-relight")) == 2
    _one_line_error(capsys, "alpha.png (a folder)")
    assert _tree(out) == before and (out / "alpha.png").is_dir()


def test_empty_out_is_refused(scene, capsys):
    assert main(warp_args(scene, "")) == 2
    _one_line_error(capsys, "--out ''")


def test_write_failure_names_the_output_not_a_staging_folder(tmp_path):
    from rgbnwarp._atomic import publish_files

    def fails(path):
        raise ImageFileError(f"{path}: cannot write (No space left on device)")

    out = tmp_path / "o"
    with pytest.raises(ImageFileError) as info:
        publish_files(out, {"a.png": lambda p: p.write_bytes(b"x"), "b.png": fails}, {"a.png", "b.png"})
    assert ".part" not in str(info.value) and str(out) in str(info.value)
    assert not out.exists()  # created for this run, removed again
