"""The command line's answers to a first-time user's review (notes/review-report.md): bad input
gets one line that names the input and the fix, exit status 2, before any work, and loses
nothing. The CLI is called in-process on a small scene."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene

SHAPE = (120, 160)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The demo's scene at 160x120 written as a folder (shaded, albedo, normals, mask, sketch)."""
    folder = tmp_path_factory.mktemp("scene")
    rgbn, _ = render_scene(SHAPE)
    B.save_rgbn(rgbn, folder)
    S.save(demo_sketch(SHAPE), folder / "sketch.json")
    return folder


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _one_line_error(capsys):
    """The one line a refused command printed on stderr (no traceback)."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("rgbnwarp: error: ")
    return lines[0]


# -- 1. --layers that cannot be written is refused before any work --------------------------


@pytest.fixture
def blocked(tmp_path):
    """A .ora path whose folder cannot be made: it lies under a file."""
    blocker = tmp_path / "a-file"
    blocker.write_text("keep")
    return blocker / "l.ora"


def test_warp_layers_unwritable_is_refused_before_the_outputs(scene, tmp_path, blocked, capsys):
    before = _snapshot(scene)
    out = tmp_path / "out"
    assert main(["warp", str(scene), "--out", str(out), "--layers", str(blocked)]) == 2
    line = _one_line_error(capsys)
    assert f"--layers {blocked}: cannot write into the folder" in line and "choose another" in line
    assert not out.exists()
    assert _snapshot(scene) == before
    assert (tmp_path / "a-file").read_text() == "keep"


def test_animate_layers_unwritable_is_refused_before_the_frames(scene, tmp_path, blocked, capsys):
    gif = tmp_path / "an.gif"
    assert main(["animate", str(scene), "--frames", "2", "-o", str(gif), "--layers", str(blocked)]) == 2
    assert f"--layers {blocked}: cannot write" in _one_line_error(capsys)
    assert not gif.exists()


def test_animate_output_unwritable_is_refused_before_the_frames(scene, tmp_path, blocked, capsys):
    gif = blocked.with_name("an.gif")
    assert main(["animate", str(scene), "--frames", "2", "-o", str(gif)]) == 2
    assert f"-o {gif}: cannot write into the folder" in _one_line_error(capsys)


def test_demo_layers_unwritable_is_refused_before_the_demo(tmp_path, blocked, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--layers", str(blocked)]) == 2
    assert f"--layers {blocked}: cannot write" in _one_line_error(capsys)
    assert not out.exists()


def test_demo_out_unwritable_is_refused_before_the_demo(tmp_path, blocked, capsys, monkeypatch):
    from rgbnwarp.apps import demo

    def no_work(*args, **kwargs):
        raise AssertionError("the demo ran before its --out was checked")

    monkeypatch.setattr(demo, "run_demo", no_work)
    out = blocked.with_name("demo")
    assert main(["demo", "--out", str(out)]) == 2
    assert f"--out {out}: cannot create the output folder" in _one_line_error(capsys)


def test_warp_layers_outside_out_are_written_with_the_folder_or_not_at_all(scene, tmp_path, capsys,
                                                                           monkeypatch):
    from rgbnwarp.io import result as R

    def full_disk(*args, **kwargs):
        raise R.InputError("out=x: cannot write (disk full)")

    from rgbnwarp.io import openraster as O

    layers = tmp_path / "elsewhere" / "l.ora"
    out = tmp_path / "out"
    for module, name in ((R, "save_result"), (O, "save_layers")):
        with monkeypatch.context() as m:
            m.setattr(module, name, full_disk)
            assert main(["warp", str(scene), "--out", str(out), "--layers", str(layers)]) == 2
            assert "disk full" in _one_line_error(capsys)
        assert not out.exists() and not (tmp_path / "elsewhere").exists(), name
    assert main(["warp", str(scene), "--out", str(out), "--layers", str(layers)]) == 0
    assert layers.is_file() and (out / "result.png").is_file()
    assert [p.name for p in layers.parent.iterdir()] == ["l.ora"]  # no staging file left


# -- 2. an empty mask is blamed on the mask, in every mode -----------------------------------


@pytest.mark.parametrize("extra", [[], ["--no-relight"]])
def test_an_all_black_mask_is_refused_naming_the_mask(scene, tmp_path, capsys, extra):
    black = tmp_path / "black.png"
    cv2.imwrite(str(black), np.zeros(SHAPE, np.uint8))
    out = tmp_path / "out"
    assert main(["warp", str(scene), "--mask", str(black), "--out", str(out), *extra]) == 2
    line = _one_line_error(capsys)
    assert f"mask '{black}': the mask is empty (no pixel is white)" in line
    assert "give the object's mask" in line and "sketch" not in line
    assert not out.exists()


def test_zero_normals_inside_a_mask_file_say_mask_once(scene, tmp_path, capsys):
    """'inside the mask mask ...' was a doubled word."""
    normals, _, _ = B.read_normals(scene / "normals.png")
    normals[5:15, 5:15] = 0.0  # unknown normals on the backdrop ...
    B.write_normals(tmp_path / "normals.png", normals)
    white = tmp_path / "white.png"  # ... inside a mask that claims every pixel
    cv2.imwrite(str(white), np.full(SHAPE, 255, np.uint8))
    assert main(["warp", str(scene), "--normals", str(tmp_path / "normals.png"), "--mask", str(white),
                 "--out", str(tmp_path / "out")]) == 2
    line = _one_line_error(capsys)
    assert f"inside the mask '{white}'" in line and "mask mask" not in line


# -- 3. a folder holding one picture ---------------------------------------------------------


def _sprite_folder(tmp_path, picture, sketch_name, extra=()):
    folder = tmp_path / "art"
    folder.mkdir()
    rgbn, _ = render_scene(SHAPE)
    rgba = np.concatenate([rgbn.shaded, rgbn.mask[:, :, None].astype(np.float32)], axis=2)
    B.write_image(folder / picture, rgba, B.ImageEncoding("uint8", "srgb", 4, ".png"))
    S.save(S.Sketch(steps=demo_sketch(SHAPE).steps), folder / sketch_name)
    for name in extra:
        B.write_image(folder / name, rgbn.shaded, B.ImageEncoding("uint8", "srgb", 3, ".png"))
    return folder


@pytest.mark.parametrize("sketch_name", ["hero_sketch.json", "sketch.json"])
def test_a_folder_with_one_picture_warps_it(tmp_path, capsys, sketch_name):
    folder = _sprite_folder(tmp_path, "hero.png", sketch_name)
    out = tmp_path / "out"
    assert main(["warp", str(folder), "--out", str(out)]) == 0, capsys.readouterr().err
    assert "(color mode)" in capsys.readouterr().out
    stored = cv2.imread(str(out / "result.png"), cv2.IMREAD_UNCHANGED)
    assert stored.shape == (*SHAPE, 4)  # the sprite's alpha carried through


def test_stem_beside_its_sketch_is_the_shaded_picture_and_named_tiers_still_win(tmp_path):
    from rgbnwarp.io.inputs import resolve_inputs

    folder = _sprite_folder(tmp_path, "hero.png", "hero_sketch.json", extra=["backdrop.png"])
    found = resolve_inputs(folder)
    assert found.shaded.name == "hero.png" and found.sketch.name == "hero_sketch.json"
    B.write_image(folder / "photo.png", np.zeros((*SHAPE, 3), np.float32))
    assert resolve_inputs(folder).shaded.name == "photo.png"  # a second-tier name wins


def test_two_unnamed_pictures_are_still_refused_with_the_rules(tmp_path, capsys):
    folder = _sprite_folder(tmp_path, "hero.png", "sketch.json", extra=["other.png"])
    assert main(["warp", str(folder), "--out", str(tmp_path / "out")]) == 2
    line = _one_line_error(capsys)
    assert "holds no shaded picture" in line and "STEM_sketch.json" in line
    assert "the folder's only picture" in line and "--shaded PATH" in line


# -- 4. argument errors come before any compile ----------------------------------------------


@pytest.fixture
def compile_calls(monkeypatch):
    """The compile plans main() prepares (none is started: the command runs without it)."""
    from rgbnwarp._shared import compiling

    calls = []
    monkeypatch.setattr(compiling, "prepare", lambda name, **kw: calls.append(name))
    return calls


@pytest.mark.parametrize("extra, said", [
    (["--light", "30"], "--light '30': expected AZIMUTH,ELEVATION"),
    (["--light", "30,100"], "--light '30,100': "),
    (["--light", "30,40", "--light-color", "red"], "--light-color 'red': expected R,G,B"),
    (["--memory-limit", "lots"], "--memory-limit must be a size"),
    (["--png-compression", "12"], "--png-compression"),
    (["--layers", "x.png"], "--layers x.png: an OpenRaster file's name ends in .ora"),
    (["--fit-light-color", "always", "--method", "paper"], "--fit-light-color always needs --method joint"),
])
def test_warp_argument_errors_come_before_the_compile(scene, tmp_path, capsys, compile_calls,
                                                      extra, said):
    assert main(["warp", str(scene), "--out", str(tmp_path / "out"), *extra]) == 2
    assert said in _one_line_error(capsys)
    assert compile_calls == []
    assert not (tmp_path / "out").exists()


def test_other_commands_check_their_arguments_before_the_compile(scene, tmp_path, capsys,
                                                                 compile_calls):
    assert main(["animate", str(scene), "--frames", "1", "-o", str(tmp_path / "a.gif")]) == 2
    assert "--frames 1: need at least 2 frames" in _one_line_error(capsys)
    assert main(["animate", str(scene), "-o", str(tmp_path / "a.avi")]) == 2
    assert "unsupported animation format" in _one_line_error(capsys)
    assert main(["edit", str(scene), "--port", "70000", "--no-browser"]) == 2
    assert "--port 70000 is not a port number" in _one_line_error(capsys)
    assert main(["warp", str(tmp_path / "nosuch"), "--out", str(tmp_path / "out")]) == 2
    assert "no such folder or file" in _one_line_error(capsys)
    assert compile_calls == []
    # a good command does prepare its compile (so the lists above could have filled)
    assert main(["warp", str(scene), "--out", str(tmp_path / "out"), "--no-relight"]) == 0
    assert compile_calls == ["warp"]


# -- 5. --memory-limit: the input as named, one figure, the --tile that fits ----------------


def test_memory_refusal_names_the_folder_and_asks_for_the_figure_it_needs(scene, tmp_path, capsys):
    import re

    from rgbnwarp.warp.memory import parse_size
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import check_warp_memory

    assert main(["warp", str(scene), "--out", str(tmp_path / "out"), "--memory-limit", "10M"]) == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"rgbnwarp: error: {scene} (160x120): a 160x120 warp needs about ")
    assert "--shaded" not in line
    needs = re.search(r"needs about ([\d.]+) GB", line).group(1)
    asked = re.search(r"raise --memory-limit to at least ([\d.]+) GB", line).group(1)
    assert needs == asked
    # the figure asked for is enough, and is not far above what is needed
    sketch = S.load(scene / "sketch.json")
    check_warp_memory(SHAPE, sketch, WarpOptions(memory_limit=f"{asked}e9"))
    assert parse_size(f"{float(asked) - 0.01}e9") < check_warp_memory(
        SHAPE, sketch, WarpOptions(memory_limit="off"))["total"]
    assert not (tmp_path / "out").exists()


def test_memory_refusal_gives_the_tile_that_fits(tmp_path, capsys):
    import re

    from rgbnwarp.warp.memory import MemoryLimitError
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import check_warp_memory

    shape = (3000, 4000)  # only its header is read: the warp is refused before decoding
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), np.zeros((*shape, 3), np.uint8))
    sketch = S.Sketch(steps=demo_sketch(shape).steps)
    S.save(sketch, tmp_path / "big.json")

    def total(tile):
        return check_warp_memory(shape, sketch, WarpOptions(memory_limit="off", tile=tile),
                                 relit=False)["total"]

    assert total(512) < total(1024) < total(None)
    limit = (total(512) + total(1024)) // 2  # only the smaller tile fits
    argv = ["warp", "--shaded", str(big), "--sketch", str(tmp_path / "big.json"),
            "--out", str(tmp_path / "out"), "--memory-limit", str(limit)]
    assert main(argv) == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"rgbnwarp: error: --shaded {big} (4000x3000): ")
    tile = int(re.search(r"pass --tile (\d+) \(about", line).group(1))
    assert tile == 512
    check_warp_memory(shape, sketch, WarpOptions(memory_limit=limit, tile=tile), relit=False)
    with pytest.raises(MemoryLimitError):
        check_warp_memory(shape, sketch, WarpOptions(memory_limit=limit, tile=1024), relit=False)


# -- 6. 'sketch check --image' runs the stroke checks 'warp' runs ----------------------------


@pytest.fixture
def stroke_off_the_picture(scene, tmp_path):
    data = json.loads((scene / "sketch.json").read_text())
    data["light"]["midtone"][0] = [[166.0, 126.0], [170.0, 128.0]]  # just beyond the 160x120 picture
    path = tmp_path / "off.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("command", [["sketch", "check"], ["sketch", "show"], ["warp"]])
def test_a_stroke_off_the_picture_is_refused_by_check_show_and_warp_alike(
        scene, tmp_path, capsys, stroke_off_the_picture, command):
    args = [*command, str(stroke_off_the_picture), "--image", str(scene / "shaded.png")]
    if command == ["sketch", "show"]:
        args += ["-o", str(tmp_path / "overlay.png")]
    if command == ["warp"]:
        args = ["warp", str(scene), "--sketch", str(stroke_off_the_picture), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    line = _one_line_error(capsys)
    assert f"{stroke_off_the_picture}: light.midtone[0]: covers no pixel of the 160x120 image" in line
    assert not (tmp_path / "overlay.png").exists() and not (tmp_path / "out").exists()


def test_sketch_check_passes_the_good_sketch(scene, capsys):
    assert main(["sketch", "check", str(scene / "sketch.json"), "--image", str(scene / "shaded.png")]) == 0
    assert "steps[0]" in capsys.readouterr().out


# -- 7. smaller defects ----------------------------------------------------------------------


def test_edit_on_a_port_in_use_says_one_line(scene, capsys):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        assert main(["edit", str(scene), "--port", str(port), "--no-browser"]) == 2
    line = _one_line_error(capsys)  # no "Save writes ..." before it
    assert f"edit: cannot listen on 127.0.0.1:{port}" in line and "choose another --port" in line


def test_edit_names_the_line_and_column_of_a_broken_sketch(scene, tmp_path, capsys):
    typo = tmp_path / "typo.json"
    typo.write_text('{"format": "rgbnwarp.sketch", "version": 1,\n "steps": [{"roi": [[1, 2],, ]}]}')
    before = typo.read_bytes()
    assert main(["edit", str(scene), "--sketch", str(typo), "--no-browser"]) == 2
    line = _one_line_error(capsys)
    assert f"--sketch {typo}: not valid JSON" in line and "line 2, column" in line
    assert "edit: --sketch" not in line and "fix the sketch file" in line
    assert main(["warp", str(scene), "--sketch", str(typo), "--out", str(tmp_path / "o")]) == 2
    assert "line 2, column" in _one_line_error(capsys)  # what warp says of it too
    assert typo.read_bytes() == before


def test_batch_row_with_a_missing_folder_fails_alone(scene, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["warp", str(scene), "--out", str(out / "good")]) == 0  # done already: --resume
    manifest = tmp_path / "man.csv"
    manifest.write_text(f"folder,name\n{scene},good\n{tmp_path / 'nosuch'},bad\n")
    capsys.readouterr()
    assert main(["batch", str(manifest), "--out", str(out), "--resume", "--no-progress"]) == 2
    line = _one_line_error(capsys)
    assert "batch: 1 of 2 frame(s) failed: bad (row 3): " in line
    assert f"{tmp_path / 'nosuch'}: no such folder or file" in line
    assert "The other frames are in" in line
    assert (out / "good" / "result.png").is_file() and not (out / "bad").exists()


def test_batch_manifest_mistakes_still_stop_the_batch(scene, tmp_path, capsys):
    manifest = tmp_path / "man.csv"
    manifest.write_text(f"folder,name\n{scene},a\n{scene},a\n")
    assert main(["batch", str(manifest), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "name 'a' repeats row 2" in _one_line_error(capsys)


def test_a_layers_file_rgbnwarp_wrote_says_how_to_reopen_it(scene, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["warp", str(scene), "--out", str(out), "--layers", str(out / "layers.ora")]) == 0
    capsys.readouterr()
    for args in ([str(out / "layers.ora")], ["--shaded", str(out / "layers.ora"),
                                              "--sketch", str(scene / "sketch.json")]):
        assert main(["warp", *args, "--sketch", str(scene / "sketch.json"),
                     "--out", str(tmp_path / "again")]) == 2
        line = _one_line_error(capsys)
        assert "is a layers file rgbnwarp wrote" in line
        assert "rename one layer to 'shaded'" in line and "--shaded PATH" in line


def test_the_demo_prints_a_rerun_command_that_runs_as_shown(tmp_path, monkeypatch):
    import sys

    from rgbnwarp.apps.cli_checks import this_command

    fake = tmp_path / "venv" / "bin" / "rgbnwarp"
    fake.parent.mkdir(parents=True)
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.setattr(sys, "argv", [str(fake), "demo"])
    monkeypatch.setenv("PATH", "/nonexistent")
    assert this_command() == str(fake)  # not on PATH: the path it was started by
    monkeypatch.setenv("PATH", str(fake.parent))
    assert this_command() == "rgbnwarp"
    monkeypatch.setattr(sys, "argv", ["-c"])
    assert this_command() == f"{sys.executable} -m rgbnwarp"


def _subcommands(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


@pytest.mark.parametrize("name", ["warp", "demo", "edit", "capture", "batch", "animate",
                                  "estimate-light", "sketch"])
def test_every_main_command_help_shows_an_example(name, capsys):
    with pytest.raises(SystemExit) as done:
        main([name, "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "example" in text and f"\n  rgbnwarp {name} " in text


def test_help_texts_are_wrapped_and_say_each_default_once():
    from rgbnwarp.apps.cli import build_parser

    def walk(parser, path):
        yield path, parser
        for sub_name, sub in _subcommands(parser).items():
            yield from walk(sub, f"{path} {sub_name}")

    for path, parser in walk(build_parser(), "rgbnwarp"):
        for line in (parser.description or "").splitlines() + (parser.epilog or "").splitlines():
            assert len(line) <= 100, f"{path}: an unwrapped line: {line!r}"
        if parser.description:
            assert not parser.description[0].islower(), f"{path}: {parser.description[:30]!r}"
        formatter = parser._get_formatter()
        for action in parser._actions:
            if action.help:
                text = formatter._expand_help(action)
                assert text.count("(default") <= 1 and "(default: [])" not in text, f"{path}: {text}"


def test_a_misspelt_command_or_choice_gets_a_suggestion(capsys):
    with pytest.raises(SystemExit) as done:
        main(["wrap"])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'wrap'" in err and "did you mean 'warp'?" in err
    with pytest.raises(SystemExit):
        main(["warp", "x", "--out", "o", "--fill", "membrne"])
    assert "did you mean 'membrane'?" in capsys.readouterr().err


def test_a_misspelt_sketch_key_is_one_problem_with_a_suggestion(scene, tmp_path, capsys):
    data = json.loads((scene / "sketch.json").read_text())
    data["steps"][0]["traget"] = data["steps"][0].pop("target")
    path = tmp_path / "typo.json"
    path.write_text(json.dumps(data))
    assert main(["sketch", "check", str(path)]) == 2
    line = _one_line_error(capsys)
    assert "steps[0]: unknown key 'traget'; allowed keys are " in line
    assert "(did you mean 'target'?)" in line
    assert "missing key 'target'" not in line  # one problem, not the same typo twice
