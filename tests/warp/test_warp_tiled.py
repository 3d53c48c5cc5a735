"""Big pictures (rgbnwarp.warp): tiled = untiled through warp(), the memory guard, and
no whole-picture temporaries for a small ROI (issue 19)."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from rgbnwarp.io.image import RGBNImage
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import Sketch
from rgbnwarp.warp.memory import MemoryLimitError, check_memory, estimate_peak, parse_size
from rgbnwarp.io.result import save_result

OUTPUTS = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
           "uncovered", "known", "residue_split", "coverage")


@pytest.fixture(scope="module")
def scene():
    rgbn, lighting = render_scene((300, 400))
    return rgbn, lighting, demo_sketch((300, 400))


def _same(got, want):
    for name in OUTPUTS:
        a, b = getattr(got, name), getattr(want, name)
        if b is None:
            assert a is None, name
            continue
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert a.tobytes() == b.tobytes(), name


@pytest.mark.parametrize("field_step", [1, 4, 8])
def test_tiled_warp_gives_the_untiled_pictures_bit_for_bit(scene, field_step):
    rgbn, lighting, sketch = scene
    two = Sketch(steps=[sketch.steps[0], sketch.steps[0]], light=sketch.light)  # state carried
    want = warp(rgbn, two, lighting=lighting, field_step=field_step)
    got = warp(rgbn, two, lighting=lighting, field_step=field_step, tile=24)
    _same(got, want)
    win = got.report["steps"][0]["window"]
    assert max(win["width"], win["height"]) > 3 * 24  # many tiles, some without Λ
    for a, b in zip(got.report["steps"], want.report["steps"]):
        assert (a["min_det"], a["folded_pixels"], a["read_outside_pixels"]) == \
               (b["min_det"], b["folded_pixels"], b["read_outside_pixels"])
    # colour-only mode and global relighting stream the same way
    colour_want = warp(rgbn.shaded, two, field_step=field_step, fill="none")
    _same(warp(rgbn.shaded, two, field_step=field_step, fill="none", tile=24), colour_want)


def _shrink(sketch, shape):
    """The demo's step shrinking the ball's right side instead of bulging it: Γ not empty."""
    from rgbnwarp.sketch import Step

    st = sketch.steps[0]
    c = np.array([140.0, 122.0]) * (shape[1] / 320)
    moving = st.roi[:41]
    target = c + (moving - c) * np.array([0.8, 1.0])
    target[0], target[-1] = moving[0], moving[-1]
    return Sketch(steps=[Step(roi=st.roi, target=target, fixed=st.fixed)], light=sketch.light)


@pytest.mark.parametrize("field_step", [1, 8])
def test_a_one_step_tiled_warp_relights_block_by_block_and_gives_the_untiled_pictures(
        scene, field_step, monkeypatch):
    """One step, tiled: each block of rows is relit as soon as it is transported and the
    residue split is never held over the box; it is made again, to the bit, when read."""
    import rgbnwarp.warp as ST

    rgbn, lighting, sketch = scene
    monkeypatch.setattr(ST.tiled, "SPLIT_ROWS", 5)  # many blocks per tile
    for sk in (sketch, _shrink(sketch, rgbn.shape)):
        want = warp(rgbn, sk, lighting=lighting, field_step=field_step)
        got = warp(rgbn, sk, lighting=lighting, field_step=field_step, tile=40)
        assert got._state.split is None and got.pending("residue_split")
        _same(got, want)
        assert got.report["uncovered_pixels"] == want.report["uncovered_pixels"]
    assert want.report["uncovered_pixels"] > 1000  # the shrink uncovers Γ (neutral split there)
    # a kept initial split, and a state over the whole picture (a plain WarpResult whose
    # split is made when read)
    from rgbnwarp import light as SH
    from rgbnwarp import warp as P

    init = SH.split_residue(rgbn.shaded, rgbn.albedo, rgbn.normals, lighting, mask=rgbn.mask)
    _same(warp(rgbn, sketch, lighting=lighting, initial_split=init, tile=40), want_demo := warp(
        rgbn, sketch, lighting=lighting))
    grow = P.state._WarpState.ensure
    monkeypatch.setattr(P.state._WarpState, "ensure",
                        lambda self, need: grow(self, (0, 0, self.shape[1], self.shape[0])))
    full = warp(rgbn, sketch, lighting=lighting, tile=40)
    assert not isinstance(full, P.WindowedResult) and full._state.split is None
    _same(full, want_demo)


def test_a_one_step_tiled_warp_holds_no_split_over_its_box():
    """tracemalloc: the state of a one-step tiled warp is the box's buffers without the
    residue split (the untiled warp holds it, and the window's field)."""
    shape = (900, 1200)
    rgbn, lighting = render_scene(shape)
    sketch = demo_sketch(shape)
    peaks = {}
    for tile in (None, 64):
        tracemalloc.start()
        try:
            # (depth="keep": the scale model's relief over Ω's box is counted in transport/test_depth.py)
            res = warp(rgbn, sketch, lighting=lighting, tile=tile, memory_limit="off",
                       depth="keep")
            _, peaks[tile] = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    box = res.report["box"]["width"] * res.report["box"]["height"]
    # the box's state: 82 B/px (colour, result, albedo, residue, normals, known, the residue
    # the step reads, alpha, Γ, the coverage), the picture's masks (6 B per picture px, 24 per
    # box px here), one tile's field and transport and the soft outline's band: 113 B/px
    # measured (107 with outline=0; 175 with the split held)
    assert peaks[64] <= 120 * box, f"{peaks[64] / box:.0f} B per box pixel"
    assert peaks[64] < 0.6 * peaks[None]


def test_tiled_global_relight_is_the_untiled_one(scene):
    rgbn, lighting, sketch = scene
    want = warp(rgbn, sketch, lighting=lighting, light=(30, 50))
    _same(warp(rgbn, sketch, lighting=lighting, light=(30, 50), tile=33), want)


def test_bad_tile_is_refused_naming_the_parameter(scene):
    rgbn, lighting, sketch = scene
    for bad in (0, -3, 2.5, True):
        with pytest.raises(InputError, match=r"^tile=.*: must be a positive whole number or None$"):
            warp(rgbn, sketch, lighting=lighting, tile=bad)


# -- the memory guard ---------------------------------------------------------------------------


def test_memory_guard_refuses_in_one_line_with_what_fits_and_the_tile(scene):
    rgbn, lighting, sketch = scene
    shape = (4000, 6000)
    windows = [(3800, 5800)]
    need = estimate_peak(shape, windows, relit=True)["total"]
    tiled = estimate_peak(shape, windows, relit=True, tile=1024)["total"]
    assert tiled < need
    limit = (need + tiled) // 2
    size = r"[\d.]+ [GM]B"
    with pytest.raises(MemoryLimitError, match=rf"^a 6000x4000 warp needs about {size} \({size} "
                       rf"for the picture's buffers, {size} for the field and transport of the "
                       rf"largest window, {size} for the program\) but {size} are available \(memory_limit\); pass "
                       rf"tile=1024 \(about {size}, the same pictures\), or draw a smaller ROI$"):
        check_memory(shape, windows, relit=True, memory_limit=limit)
    assert check_memory(shape, windows, relit=True, tile=1024, memory_limit=limit)["total"] == tiled
    # too small even for the picture's own buffers: says what the picture needs
    with pytest.raises(MemoryLimitError, match=r"the picture alone needs [\d.]+ [GM]B: free memory or "
                       r"raise memory_limit to at least [\d.]+ [GM]B"):
        check_memory(shape, windows, relit=True, memory_limit="100M")
    # through warp(): refused before any work, message on one line, names parameters
    with pytest.raises(MemoryLimitError) as info:
        warp(rgbn, sketch, lighting=lighting, memory_limit=1000)
    assert "\n" not in str(info.value) and "memory_limit" in str(info.value)
    assert isinstance(info.value, InputError)
    # off
    assert warp(rgbn, sketch, lighting=lighting, memory_limit="off").result.shape == rgbn.shaded.shape


def test_memory_sizes_are_parsed_or_refused():
    assert parse_size("8G") == 8 << 30
    assert parse_size("750m") == 750 << 20
    assert parse_size(12345) == 12345
    assert parse_size("off") == 0
    for bad in ("eight", "-1G", "5X", float("nan"), True):
        with pytest.raises(InputError, match=r"^memory_limit must be a size such as '8G'"):
            parse_size(bad)


def test_the_estimate_bounds_what_a_warp_allocates(scene):
    rgbn, lighting, sketch = scene
    from rgbnwarp.warp.run import _guard_memory

    # (depth="keep": the scale model's own share is measured in transport/test_depth.py)
    est = _guard_memory(rgbn, sketch, True, None, "off", depth="keep")
    tracemalloc.start()
    try:
        warp(rgbn, sketch, lighting=lighting, memory_limit="off", depth="keep")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= est["total"] - (64 << 20)  # the estimate without its fixed base
    assert peak >= 0.5 * (est["total"] - (64 << 20))  # and not wildly above it


# -- no whole-picture temporaries for a small ROI ------------------------------------------------

# Bytes per picture pixel a relit warp with a small ROI may allocate (tracemalloc): the
# constraints' full-size masks (Λ and Γ, 1 B/px each, and their rasterising) and nothing else
# picture-sized -- the state, the residue and its split are the box's (about 3.5 B/px measured
# on 6 Mpx). Before issue 19 it was 126 B/px.
SMALL_ROI_BYTES_PER_PIXEL = 6
# save_result of that warp: the files are written a band of rows at a time from the input and
# the box (buffers.write_png_bands), so nothing picture-sized at all (2.2 B/px measured: the
# masks' full-size codes are the largest; was 37 B/px on top of the warp's full-size outputs).
SMALL_ROI_SAVE_BYTES_PER_PIXEL = 4


def _big_scene(h, w):
    small, lighting = render_scene((240, 320))
    albedo = np.zeros((h, w, 3), np.float32)
    normals = np.zeros((h, w, 3), np.float32)
    shaded = np.full((h, w, 3), 0.4, np.float32)
    mask = np.zeros((h, w), bool)
    albedo[:240, :320], normals[:240, :320] = small.albedo, small.normals
    shaded[:240, :320], mask[:240, :320] = small.shaded, small.mask
    return RGBNImage(albedo, normals, shaded, mask=mask), lighting, demo_sketch((240, 320))


@pytest.mark.slow
def test_small_roi_on_8_mpx_allocates_no_whole_picture_temporaries(tmp_path):
    from rgbnwarp.io.result import save_result

    h, w = 2000, 4000
    rgbn, lighting, sketch = _big_scene(h, w)
    tracemalloc.start()
    try:
        res = warp(rgbn, sketch, lighting=lighting, fill="telea")
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        save_result(res, tmp_path / "out")
        _, save_peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.report["steps"][0]["target_pixels"] < 40_000
    assert peak <= SMALL_ROI_BYTES_PER_PIXEL * h * w, f"{peak / (h * w):.1f} B/px"
    assert save_peak <= SMALL_ROI_SAVE_BYTES_PER_PIXEL * h * w, f"{save_peak / (h * w):.1f} B/px"
    box = res.report["box"]
    assert box["width"] * box["height"] < 0.05 * h * w
    assert res.pending("result")  # nothing was made full-size


def test_a_windowed_result_is_the_whole_picture_warp(tmp_path, monkeypatch):
    """A small ROI on a larger canvas: the result holds the box only, reads as the full
    arrays of the same warp with the state over the whole picture, and writes the same
    files."""
    import cv2

    from rgbnwarp import warp as P

    rgbn, lighting, sketch = _big_scene(600, 700)
    two = Sketch(steps=[sketch.steps[0], sketch.steps[0]], light=sketch.light)
    for kw in ({}, {"relight": False}, {"tile": 40}, {"fill": "ns"}):
        res = warp(rgbn, two, lighting=lighting, **kw)
        assert isinstance(res, P.WindowedResult)
        save_result(res, tmp_path / "lazy")
        with monkeypatch.context() as m:  # the state over the whole picture: plain arrays
            grow = P.state._WarpState.ensure
            m.setattr(P.state._WarpState, "ensure",
                      lambda self, need: grow(self, (0, 0, self.shape[1], self.shape[0])))
            full = warp(rgbn, two, lighting=lighting, **kw)
        assert not isinstance(full, P.WindowedResult)
        save_result(full, tmp_path / "full")
        _same(res, full)
        # outside the box: the input's own values (the residue: zero off the mask)
        b = res.report["box"]
        assert b["x"] + b["width"] < 700 or b["y"] + b["height"] < 600
        np.testing.assert_array_equal(res.result[590:, 690:], rgbn.shaded[590:, 690:])
        for f in sorted(p.name for p in (tmp_path / "full").iterdir() if p.suffix == ".png"):
            a = cv2.imread(str(tmp_path / "lazy" / f), cv2.IMREAD_UNCHANGED)
            want = cv2.imread(str(tmp_path / "full" / f), cv2.IMREAD_UNCHANGED)
            assert a.dtype == want.dtype and np.array_equal(a, want), f


def test_dataclasses_replace_works_on_box_held_results(tmp_path, monkeypatch):
    """dataclasses.replace on a WindowedResult (and a one-step tiled result over the whole
    picture, whose split is made when read) gives a result of the same class with every field
    as read, the changed one new."""
    import dataclasses

    from rgbnwarp import warp as P

    rgbn, lighting, sketch = _big_scene(600, 700)
    grow = P.state._WarpState.ensure
    for kw, whole, kind in (({}, False, P.WindowedResult), ({"tile": 40}, False, P.WindowedResult),
                            ({"tile": 40}, True, P.result._SplitOnRead)):
        with monkeypatch.context() as m:
            if whole:  # the state over the whole picture: the split is made when read
                m.setattr(P.state._WarpState, "ensure",
                          lambda self, need: grow(self, (0, 0, self.shape[1], self.shape[0])))
            res = warp(rgbn, sketch, lighting=lighting, **kw)
        assert type(res) is kind
        marked = res.result.copy()
        marked[0, 0] = 7.0
        new = dataclasses.replace(res, result=marked)
        assert type(new) is type(res)
        np.testing.assert_array_equal(new.result, marked)
        for name in ("color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                     "uncovered", "known", "residue_split"):
            np.testing.assert_array_equal(getattr(new, name), getattr(res, name), err_msg=name)
        assert new.report == res.report and new.lighting == res.lighting
        if isinstance(new, P.WindowedResult):
            assert not new.pending("result") and not new.pending("residue_split")
        save_result(new, tmp_path / f"out{len(kw)}{whole}")
        assert (tmp_path / f"out{len(kw)}{whole}" / "result.png").is_file()


def test_cli_refuses_what_will_not_fit_with_flags_and_exit_2(tmp_path, capsys):
    from rgbnwarp.io.rgbn import save_rgbn
    from rgbnwarp.apps.cli import main
    from rgbnwarp.sketch import save

    rgbn, _ = render_scene((120, 160))
    paths = save_rgbn(rgbn, tmp_path)
    save(demo_sketch((120, 160)), tmp_path / "sketch.json")
    argv = ["warp", "--albedo", str(paths["albedo"]), "--normals", str(paths["normals"]),
            "--shaded", str(paths["shaded"]), "--mask", str(paths["mask"]),
            "--sketch", str(tmp_path / "sketch.json"), "--out", str(tmp_path / "out")]
    assert main(argv + ["--memory-limit", "2M"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    # the shaded file is named (issue 26), then the estimate
    assert err.startswith(f"rgbnwarp: error: --shaded {paths['shaded']} (160x120): a 160x120 warp "
                          "needs about ")
    assert "(--memory-limit)" in err and "raise --memory-limit to at least" in err
    assert not (tmp_path / "out").exists()
    assert main(argv + ["--tile", "0"]) == 2
    assert capsys.readouterr().err.strip().endswith(
        "--tile 0: must be a positive whole number or None")
    assert main(argv + ["--png-compression", "10"]) == 2
    assert "--png-compression 10: must be an integer level from 0" in capsys.readouterr().err
    assert main(argv + ["--tile", "32", "--png-compression", "9"]) == 0
    assert (tmp_path / "out" / "result.png").is_file()


def test_cli_refuses_from_the_headers_before_decoding(tmp_path, capsys, monkeypatch):
    import rgbnwarp.io as B
    from rgbnwarp.io.rgbn import save_rgbn
    from rgbnwarp.apps.cli import main
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import check_warp_memory
    from rgbnwarp.sketch import save

    rgbn, _ = render_scene((120, 160))
    paths = save_rgbn(rgbn, tmp_path)
    save(demo_sketch((120, 160)), tmp_path / "sketch.json")
    argv = ["warp", "--albedo", str(paths["albedo"]), "--normals", str(paths["normals"]),
            "--shaded", str(paths["shaded"]), "--mask", str(paths["mask"]),
            "--sketch", str(tmp_path / "sketch.json"), "--out", str(tmp_path / "out")]

    def decoded(*a, **k):
        raise AssertionError("the files were decoded")

    monkeypatch.setattr(B.rgbn, "load_rgbn", decoded)
    assert main(argv + ["--memory-limit", "1M"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    # the shaded file is named (issue 26), then the estimate
    assert err.startswith(f"rgbnwarp: error: --shaded {paths['shaded']} (160x120): a 160x120 warp "
                          "needs about ") and "(--memory-limit)" in err
    assert not (tmp_path / "out").exists()
    # the estimate from the header holds the buffers' loading and the outputs' writing too
    sk = demo_sketch((120, 160))
    before = check_warp_memory((120, 160), sk, WarpOptions(memory_limit="off"))
    after = check_warp_memory((120, 160), sk, WarpOptions(memory_limit="off", relight=False))
    assert before["total"] > after["total"] > estimate_peak((120, 160), [], relit=False)["total"]


@pytest.mark.parametrize("relit", [True, False])
def test_a_later_steps_snapshot_grows_with_the_box(scene, relit):
    # a tile of a later step that reads beyond the box grows it while the step's snapshot of
    # the state before it exists: the grown snapshot is the old one inside the old box and the
    # original outside it, as the outputs are
    from rgbnwarp import warp as P
    from rgbnwarp import transport as D

    rgbn, lighting, _ = scene
    arrays = (rgbn.albedo, rgbn.normals, rgbn.mask) if relit else (None, None, None)
    state = P.state._WarpState(rgbn.shaded, *arrays, lighting if relit else None, None, relit)
    state.ensure((150, 100, 230, 180))
    state.step = 1
    state.snapshot()
    names = list(D.RelitBuffers.__dataclass_fields__) if relit else [None]

    def part(obj, name):
        return obj if name is None else getattr(obj, name)

    for name in names:  # what the steps before wrote, in the snapshot and in the outputs
        for obj, k in ((state.src if relit else state.src_color, 7), (state.buf if relit else state.color, 5)):
            a = part(obj, name)
            a[...] = (np.arange(a.size) % k).reshape(a.shape).astype(a.dtype)
    old_src = {n: part(state.src if relit else state.src_color, n).copy() for n in names}
    old_out = {n: part(state.buf if relit else state.color, n).copy() for n in names}
    grown = (120, 60, 260, 220)
    assert state.ensure(grown)
    _, fresh, _ = state.original(grown)
    inner = (slice(40, 120), slice(30, 110))  # the old box inside the grown one
    for name in names:
        for obj, old in ((state.src if relit else state.src_color, old_src),
                         (state.buf if relit else state.color, old_out)):
            want = part(fresh, name).copy()
            want[inner] = old[name]
            assert part(obj, name).tobytes() == want.tobytes(), name
