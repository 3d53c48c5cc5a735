"""rgbnwarp.io.inputs: the one resolver of folder (and .ora) inputs, names, tiers, ambiguity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp.errors import InputError
from rgbnwarp.io.inputs import candidate_slot, find_inputs, output_names, resolve_inputs


def touch_png(path, value=0.5, shape=(4, 6)):
    B.write_image(path, np.full(shape + (3,), value, np.float32))
    return path


def folder_with(tmp_path, *names, sub="f"):
    folder = tmp_path / sub
    folder.mkdir()
    for name in names:
        if name.endswith(".json"):
            (folder / name).write_text("{}")
        else:
            touch_png(folder / name)
    return folder


def names_of(found):
    return {k: (Path(v).name if v is not None else None) for k, v in found.as_dict().items()}


@pytest.mark.parametrize("name, slot, tier", [
    ("shaded", "shaded", 0), ("input_shaded", "shaded", 0), ("Photo", "shaded", 1),
    ("rock_shaded", "shaded", 1), ("albedo", "albedo", 0), ("T_Rock_BaseColor", "albedo", 1),
    ("rock_albedo", "albedo", 1), ("normals", "normals", 0), ("Normal_gt", "normals", 1),
    ("rock_n", "normals", 1), ("T_Rock_N", "normals", 1), ("rock-normal", "normals", 1),
    ("rock normal map", "normals", 1), ("rock_nrm", "normals", 1), ("input_mask", "mask", 0),
    ("rock_mask", "mask", 1), ("silhouette", "mask", 1)])
def test_names_of_each_slot(name, slot, tier):
    assert candidate_slot(name)[:2] == (slot, tier)


@pytest.mark.parametrize("name", ["result", "color_warp", "warped_albedo", "warped_normals",
                                  "warped normals", "inflated_normals", "residue", "seam", "seam",
                                  "uncovered", "demo", "preview", "original", "001", "_n", "rock"])
def test_outputs_and_unknown_names_fill_no_slot(name):
    assert candidate_slot(name) is None


def test_the_demo_folder_with_its_outputs(tmp_path):
    folder = folder_with(tmp_path, "input_shaded.png", "input_albedo.png", "input_normals.png",
                         "input_mask.png", "sketch.json", "result.png", "warped_albedo.png",
                         "warped_normals.png", "color_warp.png", "seam.png", "demo.png")
    found = resolve_inputs(folder)
    assert names_of(found) == {"shaded": "input_shaded.png", "albedo": "input_albedo.png",
                               "normals": "input_normals.png", "mask": "input_mask.png",
                               "sketch": "sketch.json"}
    assert found.source == folder and found.normals_y is None
    assert find_inputs(folder) == found.as_dict()


def test_common_names_and_the_bare_stem_is_the_shaded_picture(tmp_path):
    folder = folder_with(tmp_path, "rock.png", "rock_albedo.png", "rock_n.png", "rock_mask.png",
                         "rock_sketch.json", "notes.png")
    assert names_of(resolve_inputs(folder)) == {
        "shaded": "rock.png", "albedo": "rock_albedo.png", "normals": "rock_n.png",
        "mask": "rock_mask.png", "sketch": "rock_sketch.json"}


def test_rgbnwarp_names_win_over_common_ones(tmp_path):
    folder = folder_with(tmp_path, "shaded.png", "photo.png", "albedo.png", "x_albedo.png",
                         "normals.png", "normal_gt.png", "mask.png")
    assert names_of(resolve_inputs(folder))["shaded"] == "shaded.png"
    assert names_of(resolve_inputs(folder))["normals"] == "normals.png"


def test_one_buffer_in_several_formats_is_one_candidate(tmp_path):
    folder = folder_with(tmp_path, "shaded.png", "albedo.png", "normals.png")
    np.save(folder / "albedo.npy", np.zeros((4, 6, 3), np.float32))
    np.save(folder / "normals.npy", np.zeros((4, 6, 3), np.float32))
    found = resolve_inputs(folder)
    assert names_of(found)["albedo"] == "albedo.png" and names_of(found)["normals"] == "normals.png"


@pytest.mark.parametrize("files, slot, flag", [
    (("rock.png", "rock_albedo.png", "rock_n.png", "rock_normal.png"), "normal map", "normals"),
    (("shaded.png", "input_shaded.png"), "shaded picture", "shaded"),
    (("shaded.png", "a_mask.png", "b_mask.png"), "mask", "mask"),
])
def test_two_candidates_are_an_error_naming_both_and_the_parameter(tmp_path, files, slot, flag):
    folder = folder_with(tmp_path, *files)
    with pytest.raises(InputError, match=rf"two candidates for the {slot}: .* and .*; choose one "
                                         rf"with {flag}=PATH"):
        resolve_inputs(folder)


def test_explicit_files_override_the_folder_and_settle_its_ambiguity(tmp_path):
    folder = folder_with(tmp_path, "rock.png", "rock_albedo.png", "rock_n.png", "rock_normal.png")
    other = touch_png(tmp_path / "mine.png")
    found = resolve_inputs(folder, normals=folder / "rock_normal.png", mask=other)
    assert names_of(found) == {"shaded": "rock.png", "albedo": "rock_albedo.png",
                               "normals": "rock_normal.png", "mask": "mine.png", "sketch": None}
    assert found.found == {"shaded": "from the folder", "albedo": "from the folder",
                           "normals": "given", "mask": "given"}
    sk = tmp_path / "k.json"
    assert resolve_inputs(folder, normals=folder / "rock_n.png", sketch=sk).sketch == sk


def test_folder_problems(tmp_path):
    with pytest.raises(InputError, match=r"missing: no such folder or file"):
        resolve_inputs(tmp_path / "missing")
    with pytest.raises(InputError, match=r"is neither a folder nor an OpenRaster"):
        resolve_inputs(touch_png(tmp_path / "a.png"))
    folder = folder_with(tmp_path, "albedo.png", "normals.png")
    with pytest.raises(InputError, match=r"holds no shaded picture .*name it with shaded=PATH"):
        resolve_inputs(folder)
    lone = folder_with(tmp_path, "shaded.png", "albedo.png", sub="lone")
    with pytest.raises(InputError, match=r"has the albedo .*albedo\.png but no normal map; name it "
                                         r"with normals=PATH"):
        resolve_inputs(lone)
    plain = folder_with(tmp_path, "shaded.png", sub="plain")
    assert names_of(resolve_inputs(plain))["albedo"] is None  # a plain picture: colour-only


def test_two_sketches_and_autosaves(tmp_path):
    folder = folder_with(tmp_path, "shaded.png", "sketch.autosave.json", "a_sketch.json",
                         "b.sketch.json")
    with pytest.raises(InputError, match=r"two candidates for the sketch: .*choose one with sketch=PATH"):
        resolve_inputs(folder)
    (folder / "sketch.json").write_text("{}")
    assert resolve_inputs(folder).sketch.name == "sketch.json"


def test_the_report_gives_the_normal_maps_y_axis(tmp_path):
    folder = folder_with(tmp_path, "shaded.png", "albedo.png", "normals.png")
    (folder / "report.json").write_text(json.dumps({"normals_y": "down"}))
    assert resolve_inputs(folder).normals_y == "down"
    (folder / "report.json").write_text("not json")
    assert resolve_inputs(folder).normals_y is None


def test_output_names_read_back_by_the_resolver(tmp_path):
    for style, normal in (("stem_normal", "rock_normal"), ("stem_n", "rock_n"),
                          ("rgbnwarp", "normals")):
        names = output_names(style, "rock")
        assert names["normals"] == normal
        folder = folder_with(tmp_path, *(f"{v}.png" for v in names.values()), sub=style)
        assert names_of(resolve_inputs(folder)) == {k: f"{v}.png" for k, v in names.items()} | \
            {"sketch": None}
    with pytest.raises(InputError, match=r"stem='mask': mask\.png would be read back as the mask"):
        output_names("stem_n", "mask")
    with pytest.raises(InputError, match=r"stem='result'.*an output"):
        output_names("stem_n", "result")
    with pytest.raises(InputError, match=r"stem='a b'"):
        output_names("stem_n", "a b")
    with pytest.raises(InputError, match=r"names='x'"):
        output_names("x", "rock")
