"""One folder (or .ora file) in: warp, animate, estimate-light, batch and edit find the pictures
by name, flags override, ambiguity is an error; --layers on every command that warps."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.io.openraster import Layer, write_ora

SHAPE = (96, 128)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The small demo scene as a capture-style folder (sketch.json beside) and the same
    pictures under engine names (rock.png, rock_albedo.png, rock_n.png, rock_mask.png)."""
    root = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene(SHAPE)
    plain = root / "plain"
    files = B.save_rgbn(rgbn, plain, encoding=B.ImageEncoding("uint8", "srgb", 3, ".png"))
    S.save(demo_sketch(SHAPE), plain / "sketch.json")
    engine = root / "engine"
    engine.mkdir()
    for slot, name in (("shaded", "rock"), ("albedo", "rock_albedo"), ("normals", "rock_n"),
                       ("mask", "rock_mask")):
        (engine / f"{name}.png").write_bytes(files[slot].read_bytes())
    (engine / "rock_sketch.json").write_bytes((plain / "sketch.json").read_bytes())
    # the same codes as an .ora with layers named as the slots (8-bit RGBA)
    layers = []
    for slot in ("shaded", "albedo", "normals", "mask"):
        raw = cv2.imread(str(files[slot]), cv2.IMREAD_UNCHANGED)
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB) if raw.ndim == 3 else np.dstack([raw] * 3)
        top = np.iinfo(rgb.dtype).max
        rgba = np.dstack([rgb, np.full(rgb.shape[:2], top, rgb.dtype)])
        layers.append(Layer(slot.capitalize(), (lambda a: lambda r0, r1: a[r0:r1])(rgba)))
    ora = write_ora(root / "art.ora", SHAPE, layers)
    (root / "art.sketch.json").write_bytes((plain / "sketch.json").read_bytes())
    return {"plain": plain, "engine": engine, "ora": ora, "files": files,
            "sketch": plain / "sketch.json"}


def named(scene, *extra):
    f = scene["files"]
    return ["--albedo", str(f["albedo"]), "--normals", str(f["normals"]), "--shaded", str(f["shaded"]),
            "--mask", str(f["mask"]), "--sketch", str(scene["sketch"]), *extra]


def same_outputs(a: Path, b: Path, names=("result.png", "color_warp.png", "warped_normals.png",
                                          "seam.png", "uncovered.png")):
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ra, rb = (json.loads((p / "report.json").read_text()) for p in (a, b))
    for key in ("mode", "n_values", "n_hermite", "lighting", "folded_pixels"):
        assert ra.get(key) == rb.get(key), key


def one_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    errors = [ln for ln in err if ln.startswith("rgbnwarp: error: ")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


def test_warp_folder_equals_the_named_files(scene, tmp_path, capsys):
    assert main(["warp", *named(scene), "--out", str(tmp_path / "named")]) == 0
    for source in ("plain", "engine", "ora"):
        out = tmp_path / source
        assert main(["warp", str(scene[source]), "--out", str(out)]) == 0, capsys.readouterr().err
        same_outputs(out, tmp_path / "named")
    capsys.readouterr()


def test_flags_override_what_the_folder_gives(scene, tmp_path, capsys):
    rgbn, _ = render_scene(SHAPE)
    # a different mask (the outline eroded): the light is fitted from other pixels
    small = cv2.erode(rgbn.mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    B.write_mask(tmp_path / "half.png", small)
    lit = S.Sketch(steps=demo_sketch(SHAPE).steps, light=demo_sketch(SHAPE).light)
    S.save(lit, tmp_path / "other.json")
    assert main(["warp", str(scene["plain"]), "--mask", str(tmp_path / "half.png"),
                 "--sketch", str(tmp_path / "other.json"), "--out", str(tmp_path / "a")]) == 0
    f = scene["files"]
    assert main(["warp", "--albedo", str(f["albedo"]), "--normals", str(f["normals"]),
                 "--shaded", str(f["shaded"]), "--mask", str(tmp_path / "half.png"),
                 "--sketch", str(tmp_path / "other.json"), "--out", str(tmp_path / "b")]) == 0
    same_outputs(tmp_path / "a", tmp_path / "b")
    assert main(["warp", str(scene["plain"]), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "a" / "result.png").read_bytes() != (tmp_path / "c" / "result.png").read_bytes()
    capsys.readouterr()


def test_folder_errors_name_the_files_and_the_flag(scene, tmp_path, capsys):
    both = tmp_path / "both"
    both.mkdir()
    for p in scene["engine"].iterdir():
        (both / p.name).write_bytes(p.read_bytes())
    (both / "rock_normal.png").write_bytes((both / "rock_n.png").read_bytes())
    assert main(["warp", str(both), "--out", str(tmp_path / "o")]) == 2
    line = one_error(capsys)
    assert "two candidates for the normal map" in line and "rock_n.png" in line and \
        "rock_normal.png" in line and "choose one with --normals PATH" in line
    # the flag decides
    assert main(["warp", str(both), "--normals", str(both / "rock_normal.png"),
                 "--out", str(tmp_path / "o")]) == 0
    capsys.readouterr()
    nosketch = tmp_path / "nosketch"
    nosketch.mkdir()
    for name in ("shaded.png", "albedo.png", "normals.png"):
        (nosketch / name).write_bytes((scene["plain"] / name).read_bytes())
    assert main(["warp", str(nosketch), "--out", str(tmp_path / "p")]) == 2
    assert "holds no sketch.json; give the sketch with --sketch K" in one_error(capsys)
    assert main(["warp", "--out", str(tmp_path / "q")]) == 2
    assert "give a FOLDER, or the pictures with --shaded" in one_error(capsys)
    assert main(["warp", str(tmp_path / "nowhere"), "--out", str(tmp_path / "q")]) == 2
    assert "nowhere: no such folder or file" in one_error(capsys)
    for name in ("p", "q"):
        assert not (tmp_path / name).exists()


def test_warp_layers_beside_or_inside_the_output_folder(scene, tmp_path, capsys):
    out = tmp_path / "out"
    for _ in range(2):  # a rerun replaces the folder's layers.ora with the rest
        assert main(["warp", str(scene["plain"]), "--out", str(out), "--layers",
                     str(out / "layers.ora")]) == 0
    text = capsys.readouterr().out
    assert "layers.ora" in text.splitlines()[0] and f"layers: {out / 'layers.ora'}" in text
    with zipfile.ZipFile(out / "layers.ora") as zf:
        assert zf.namelist()[0] == "mimetype"
    assert main(["warp", str(scene["plain"]), "--out", str(tmp_path / "o2"),
                 "--layers", str(tmp_path / "beside.ora")]) == 0
    assert (tmp_path / "beside.ora").is_file() and not (tmp_path / "o2" / "beside.ora").exists()
    capsys.readouterr()
    # refused before the work: a name that is not .ora, or an input
    for target, message in ((tmp_path / "x.png", "an OpenRaster file's name ends in .ora"),
                            (scene["ora"], "is also an input of this command")):
        assert main(["warp", str(scene["ora"]), "--out", str(tmp_path / "o3"),
                     "--layers", str(target)]) == 2
        assert f"--layers {target}" in (line := one_error(capsys)) and message in line, line
    assert not (tmp_path / "o3").exists() and not (tmp_path / "x.png").exists()


def test_demo_writes_its_layers(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--layers", str(tmp_path / "demo.ora")]) == 0
    text = capsys.readouterr().out
    assert f"rgbnwarp warp {tmp_path / 'demo'} --out" in text and "demo.ora" not in text.splitlines()[0]
    with zipfile.ZipFile(tmp_path / "demo.ora") as zf:
        assert "mergedimage.png" in zf.namelist()
    # the command it prints reruns the demo from its folder
    assert main(["warp", str(tmp_path / "demo"), "--out", str(tmp_path / "again")]) == 0
    same_outputs(tmp_path / "again", tmp_path / "demo")
    capsys.readouterr()


def test_animate_and_estimate_light_take_a_folder(scene, tmp_path, capsys):
    assert main(["animate", str(scene["engine"]), "--frames", "2", "-o", str(tmp_path / "a.gif"),
                 "--layers", str(tmp_path / "last.ora")]) == 0
    assert (tmp_path / "a.gif").is_file()
    capsys.readouterr()
    assert main(["warp", str(scene["engine"]), "--out", str(tmp_path / "w")]) == 0
    with zipfile.ZipFile(tmp_path / "last.ora") as zf:  # the last frame is the warp
        root = zf.read("stack.xml").decode()
        result = cv2.imdecode(np.frombuffer(zf.read("data/002.png"), np.uint8), cv2.IMREAD_UNCHANGED)
    assert 'name="result"' in root
    np.testing.assert_array_equal(result[:, :, :3], cv2.imread(str(tmp_path / "w" / "result.png")))
    capsys.readouterr()
    assert main(["estimate-light", str(scene["ora"]), "--json"]) == 0
    from_ora = json.loads(capsys.readouterr().out)
    assert main(["estimate-light", *named(scene), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == from_ora
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "shaded.png").write_bytes((scene["plain"] / "shaded.png").read_bytes())
    (lone / "sketch.json").write_bytes(scene["sketch"].read_bytes())
    assert main(["estimate-light", str(lone)]) == 2
    assert "needs albedo and normals" in one_error(capsys)


def test_batch_manifest_rows_may_name_a_folder(scene, tmp_path):
    from rgbnwarp.apps import batch as BT

    (tmp_path / "other.json").write_bytes(scene["sketch"].read_bytes())
    manifest = tmp_path / "m.csv"
    manifest.write_text("folder,sketch,name\n"
                        f"{scene['plain']},,\n"
                        f"{scene['engine']},other.json,eng\n"
                        f"{scene['ora']},,\n")
    frames = BT.read_manifest(manifest)
    assert [f.name for f in frames] == ["plain", "eng", "art"]
    assert frames[0].shaded == str(scene["plain"] / "shaded.png")
    assert frames[0].sketch == str(scene["plain"] / "sketch.json")
    assert frames[1].normals == str(scene["engine"] / "rock_n.png")
    assert frames[1].sketch == str(tmp_path / "other.json")  # the row's cell wins
    assert str(frames[2].normals).endswith("art.ora[Normals]")
    # a frame runs as the warp of its folder, layers included
    outcome = BT.process_frame(frames[2], tmp_path / "out", BT.FrameOptions(layers=True))
    assert outcome.status == "done", outcome.message
    assert main(["warp", str(scene["plain"]), "--out", str(tmp_path / "ref")]) == 0
    same_outputs(tmp_path / "out" / "art", tmp_path / "ref")
    assert (tmp_path / "out" / "art" / "layers.ora").is_file()
    assert BT.frame_is_complete(tmp_path / "out" / "art")
    bad = tmp_path / "bad.csv"
    bad.write_text(f"folder\n{tmp_path / 'nowhere'}\n{scene['plain'] / 'sketch.json'}\n")
    # a row's folder that gives no inputs fails that frame alone (batch --help)
    nowhere, neither = BT.read_manifest(bad)
    assert nowhere.where == "row 2" and "nowhere: no such folder or file" in nowhere.problem
    assert neither.where == "row 3" and "is neither a folder nor an OpenRaster" in neither.problem
    empty = tmp_path / "only_shaded"
    empty.mkdir()
    (empty / "shaded.png").write_bytes((scene["plain"] / "shaded.png").read_bytes())
    (tmp_path / "e.csv").write_text(f"folder,sketch\n{empty},other.json\n")
    with pytest.raises(Exception, match=r"row 2: missing albedo, normals \(its folder holds none\)"):
        BT.read_manifest(tmp_path / "e.csv")


@pytest.mark.cluster
def test_batch_cli_with_folder_rows_and_layers(scene, tmp_path, capsys):
    manifest = tmp_path / "m.json"
    manifest.write_text(json.dumps({"frames": [{"folder": str(scene["plain"])},
                                               {"folder": str(scene["engine"]), "name": "eng"}]}))
    assert main(["batch", str(manifest), "--out", str(tmp_path / "out"), "--workers", "1",
                 "--layers", "--no-progress"]) == 0, capsys.readouterr().err
    for name in ("plain", "eng"):
        assert (tmp_path / "out" / name / "layers.ora").is_file()
    same_outputs(tmp_path / "out" / "plain", tmp_path / "out" / "eng")


def test_the_editor_session_opens_an_ora(scene):
    from rgbnwarp.io.inputs import resolve_inputs
    from rgbnwarp.apps.server import EditorSession

    found = resolve_inputs(scene["ora"])
    assert found.sketch.name == "art.sketch.json"
    s = EditorSession(sketch_path=found.sketch)
    try:
        info = s.open_files(found.shaded, found.albedo, found.normals, found.mask)
        assert info["name"] == "art.ora"
        assert s.rgbn.has_normals and s.rgbn.mask.sum() == B.read_mask(scene["files"]["mask"]).sum()
        assert s.autosave_path == scene["ora"].parent / "art.sketch.autosave.json"
    finally:
        s.close()


@pytest.mark.subprocess
def test_edit_command_takes_a_folder_with_overrides_and_an_ora(scene, tmp_path):
    def first_line(*args):
        proc = subprocess.Popen([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", *args],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()
        finally:
            proc.terminate()
            _, err = proc.communicate(timeout=30)
        return line + err

    assert "/?token=" in first_line(str(scene["ora"]))
    assert "/?token=" in first_line(str(scene["engine"]), "--mask", str(scene["files"]["mask"]))
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser",
                           str(scene["plain"]), "--demo"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not several" in proc.stderr
