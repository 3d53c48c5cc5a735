"""The editor in Chromium: pins you can grab, and a canvas that tells the truth about the work.

Drag any point of the ROI or L; a short stroke never replaces a curve; pins hold points still or
carry them (and `rgbnwarp warp --sketch` gives Apply's result); Delete removes the selected
curve; Escape and Ctrl+Z during a drag put the canvas back; problem markers sit on the end they
name; the light chosen on the sphere is undoable, saved and used by the command line.
Fixtures and drawing helpers are tests/apps/_browser.py's; nothing is downloaded.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _browser import (
    BROWSER,
    CURRENT,
    SHOTS,
    decode,
    demo_curves,
    distance_to_loop,
    draw,
    draw_demo,
    expose_to_sketch,
    state,
    to_screen,
    wait_for_result,
)

pytestmark = BROWSER


def drag(page, a, b, steps=6):
    """Press at image point a, move to image point b, release (the mouse, as a hand)."""
    pa, pb = to_screen(page, [a, b])
    page.mouse.move(*pa)
    page.mouse.down()
    page.mouse.move(*pb, steps=steps)
    page.mouse.up()


def click_image(page, p):
    q = to_screen(page, [p])[0]
    page.mouse.click(*q)


def scale(page):
    return page.evaluate("window.rgbnwarpEditor.view.scale")


def picture(page):
    """What the picture canvas shows (under the curves), as an array."""
    import base64

    url = page.evaluate("document.querySelector('#picture').toDataURL('image/png')")
    return decode(base64.b64decode(url.split(",", 1)[1]))


# -- drag any point ---------------------------------------------------------------------------------


def test_any_point_of_the_roi_and_of_L_follows_the_pen(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    page.locator("#canvas").focus()
    page.keyboard.press("g")
    s0 = state(page)["steps"][0]
    roi0, L0 = np.array(s0["roi"]), np.array(s0["target"])
    L_first = L0
    # a point of the fixed (left) side of the ROI, between two of its vertices, away from L's feet
    k = int(np.argmin(roi0[:, 0]))
    grab = 0.5 * (roi0[k] + roi0[(k + 1) % len(roi0)])
    delta = np.array([-9.0, 4.0]) / scale(page)
    drag(page, grab, grab + delta)
    roi1 = np.array(state(page)["steps"][0]["roi"])
    # the grabbed point follows the pen exactly (a new vertex, or the vertex under the pen)
    assert np.min(np.hypot(*(roi1 - (grab + delta)).T)) < 1.6 / scale(page)  # the vertex under the pen (within 1.5 screen px), or the point itself
    assert len(roi1) in (len(roi0), len(roi0) + 1)
    # the fall-off reaches a quarter of the ROI's length along it, each way; beyond, nothing moves
    seg = np.hypot(*np.diff(np.vstack([roi0, roi0[:1]]), axis=0).T)
    perimeter, cum = seg.sum(), np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    along = np.abs(cum - (cum[k] + 0.5 * seg[k]))
    far = np.minimum(along, perimeter - along) > 0.251 * perimeter
    assert far.sum() > 10
    kept = {tuple(p) for p in roi1.tolist()}
    assert all(tuple(p) in kept for p in roi0[far].tolist())  # the far side of the ROI stays
    # L's feet go with the ROI where it moves them: L still starts and ends on it
    L_after = np.array(state(page)["steps"][0]["target"])
    for end in (L_after[0], L_after[-1]):
        assert distance_to_loop(end, roi1) < 0.05
    assert np.max(np.hypot(*(L_after[[0, -1]] - L0[[0, -1]]).T)) <= np.hypot(*delta) + 0.01
    L0 = L_after
    wait_for_result(page, "preview")

    # a point in the middle of L, not a handle: it follows, L's ends stay on the ROI
    mid = L0[len(L0) // 2] + 0.3 * (L0[len(L0) // 2 + 1] - L0[len(L0) // 2])
    d2 = np.array([11.0, -3.0]) / scale(page)
    drag(page, mid, mid + d2)
    L1 = np.array(state(page)["steps"][0]["target"])
    assert np.min(np.hypot(*(L1 - (mid + d2)).T)) < 1.6 / scale(page)  # the vertex under the pen (within 1.5 screen px), or the point itself
    np.testing.assert_array_equal(L1[[0, -1]], L0[[0, -1]])
    assert len(state(page)["steps"][0]["roi"]) == len(roi1)
    # one history step per drag
    page.keyboard.press("Control+z")
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["target"]), L0)
    page.keyboard.press("Control+z")
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["roi"]), roi0)
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["target"]), L_first)


def test_a_small_drag_in_L_mode_reshapes_L_and_never_replaces_it(page, editor):
    expose_to_sketch(page)
    draw_demo(page, light=False)
    wait_for_result(page, "preview")
    L0 = np.array(state(page)["steps"][0]["target"])
    on_l = L0[len(L0) // 2]
    # a 6-px drag that starts on L, with the L tool: L bends there (it is not a 4-point stub)
    page.locator("#canvas").focus()
    page.keyboard.press("l")
    drag(page, on_l, on_l + np.array([6.0, 0.0]) / scale(page), steps=3)
    L1 = np.array(state(page)["steps"][0]["target"])
    assert len(L1) >= len(L0) > 20
    np.testing.assert_array_equal(L1[[0, -1]], L0[[0, -1]])
    assert np.max(np.hypot(*(L1[: len(L0)] - L0[: len(L1)]).T)) > 0 or len(L1) == len(L0) + 1
    assert np.min(np.hypot(*(L1 - (on_l + [6.0 / scale(page), 0.0])).T)) < 1.6 / scale(page)  # the vertex under the pen (within 1.5 screen px), or the point itself
    # a 6-px stroke away from L does nothing but say why
    drag(page, [60.0, 60.0], np.array([60.0, 60.0]) + np.array([6.0, 0.0]) / scale(page), steps=3)
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["target"]), L1)
    assert "is not a new L" in page.locator("#problems").inner_text()
    wait_for_result(page, "preview")
    # a whole new L replaces it, as before
    step, _ = demo_curves()
    draw(page, "l", step.target + [0.0, 1.5])
    L2 = np.array(state(page)["steps"][0]["target"])
    assert np.hypot(*(L2[0] - (step.target[0] + [0, 1.5]))) < 0.5


# -- pins -------------------------------------------------------------------------------------------


def test_pins_hold_still_or_carry_and_the_cli_gives_applys_result(page, editor, demo_dir, tmp_path):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    page.locator("#canvas").focus()
    page.keyboard.press("i")
    outside = [20.0, 20.0]
    click_image(page, outside)  # outside the ROI: no pin, and the page says why
    assert state(page)["steps"][0]["pins"] == []
    assert "put it inside the ROI" in page.locator("#problems").inner_text()
    still, src = [200.0, 70.0], [205.0, 175.0]
    click_image(page, still)
    drag(page, src, np.array(src) + [4.0, -3.0])  # press and drag: a pin carried
    pins = state(page)["steps"][0]["pins"]
    assert len(pins) == 2
    assert pins[0]["source"] == pins[0]["target"] == pytest.approx(still, abs=0.5 / scale(page) + 0.01)
    np.testing.assert_allclose(np.subtract(pins[1]["target"], pins[1]["source"]), [4.0, -3.0], atol=0.02 + 1 / scale(page))
    wait_for_result(page, "preview")
    assert page.locator("#steps").inner_text().strip().endswith("2 pins")
    # a pin is grabbed again with Handles and moved on (its source stays)
    page.keyboard.press("g")
    drag(page, pins[0]["target"], np.array(pins[0]["target"]) + [0.0, 5.0])
    moved = state(page)["steps"][0]["pins"][0]
    assert moved["source"] == pins[0]["source"]
    np.testing.assert_allclose(np.subtract(moved["target"], moved["source"]), [0.0, 5.0], atol=0.02 + 1 / scale(page))
    wait_for_result(page, "preview")
    if SHOTS:
        page.locator("#canvas").screenshot(path=str(SHOTS / "editor-pins.png"))
    # the sketch file carries them; the command line's result is Apply's, to the bit
    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    page.keyboard.press("Control+s")
    page.wait_for_function("document.querySelector('#save-state').textContent.startsWith('saved to ')")
    saved = json.loads((tmp_path / "saved.json").read_text())
    assert len(saved["steps"][0]["pins"]) == 2
    with page.expect_download() as dl:
        page.locator("#btn-export").click()
    exported = tmp_path / "editor_result.png"
    dl.value.save_as(exported)
    out = tmp_path / "cli"
    proc = subprocess.run(
        [sys.executable, "-m", "rgbnwarp", "warp", "--albedo", str(demo_dir / "input_albedo.png"),
         "--normals", str(demo_dir / "input_normals.png"), "--shaded", str(demo_dir / "input_shaded.png"),
         "--mask", str(demo_dir / "input_mask.png"), "--sketch", str(tmp_path / "saved.json"), "--out", str(out)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert np.array_equal(decode((out / "result.png").read_bytes()), decode(exported.read_bytes()))
    # both counted the pins' two samples
    n_page = int(page.evaluate("window.rgbnwarpEditor.result.report.samples").split(",")[0])
    assert json.loads((out / "report.json").read_text())["n_values"] == n_page


def test_delete_removes_the_selected_curve_and_undo_brings_it_back(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    page.locator("#canvas").focus()
    n = len(state(page)["light"]["midtone"])
    page.keyboard.press("Delete")  # the last stroke drawn is the selected one
    assert len(state(page)["light"]["midtone"]) == n - 1
    page.keyboard.press("Control+z")
    assert len(state(page)["light"]["midtone"]) == n
    # select L with Handles (a click on it) and delete it
    page.keyboard.press("g")
    L = np.array(state(page)["steps"][0]["target"])
    click_image(page, L[len(L) // 3])
    assert page.evaluate("window.rgbnwarpEditor.selected.kind") == "target"
    page.keyboard.press("Delete")
    assert state(page)["steps"][0]["target"] is None and state(page)["steps"][0]["roi"] is not None
    assert page.evaluate("window.rgbnwarpEditor.selected") is None
    page.keyboard.press("Delete")  # nothing selected: nothing happens
    assert state(page)["steps"][0]["roi"] is not None
    page.keyboard.press("Control+z")
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["target"]), L)
    # a click on nothing selects nothing
    click_image(page, [10.0, 10.0])
    assert page.evaluate("window.rgbnwarpEditor.selected") is None


# -- Escape and Ctrl+Z during a drag ---------------------------------------------------------------


def start_drag_of_L(page):
    """Press on L's middle with Handles and drag 25 screen px; wait for the drag's preview."""
    page.locator("#canvas").focus()
    page.keyboard.press("g")
    L = np.array(state(page)["steps"][0]["target"])
    grab = to_screen(page, [L[len(L) // 2]])[0]
    before = page.evaluate("window.rgbnwarpEditor.result.sketchText")
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(grab[0] + 25, grab[1] - 5, steps=6)
    page.wait_for_function("b => { const e = window.rgbnwarpEditor; return e.gesture && e.result.sketchText !== b "
                           "&& !e.inFlight && e.drawn === 'result'; }", arg=before, timeout=120_000)


def test_escape_mid_drag_puts_the_canvas_back_to_the_sketchs_result(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")
    page.wait_for_timeout(200)
    shown = picture(page)
    start_drag_of_L(page)
    assert np.abs(picture(page).astype(int) - shown.astype(int)).max() > 40  # the drag's preview is on screen
    page.keyboard.press("Escape")
    page.mouse.up()
    assert page.evaluate("window.rgbnwarpEditor.gesture") is None
    page.wait_for_function(f"() => !window.rgbnwarpEditor.inFlight && window.rgbnwarpEditor.result.sketchText === {CURRENT}",
                           timeout=120_000)
    page.wait_for_timeout(400)  # a cancelled preview still in flight must not come back
    assert page.evaluate(f"window.rgbnwarpEditor.result.sketchText === {CURRENT}")
    assert np.array_equal(picture(page), shown)


def test_ctrl_z_during_a_drag_cancels_the_drag_only(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    drawn = state(page)
    depth = page.evaluate("window.rgbnwarpEditor.history.past.length")
    start_drag_of_L(page)
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+z")
    page.mouse.up()
    # the first Ctrl+Z cancelled the drag; the next two undid the two strokes drawn last, not three
    assert page.evaluate("window.rgbnwarpEditor.history.past.length") == depth - 2
    page.keyboard.press("Control+Shift+z")
    page.keyboard.press("Control+Shift+z")
    assert state(page) == drawn


# -- problem markers ----------------------------------------------------------------------------------


@pytest.mark.parametrize("reverse", [False, True])
def test_a_problem_marker_sits_on_the_end_of_L_it_names(page, editor, reverse):
    expose_to_sketch(page)
    step, _ = demo_curves()
    draw(page, "r", np.vstack([step.roi, step.roi[:1]]))
    L = np.array(step.target, float)
    centre = step.roi.mean(axis=0)
    L[-1] = centre + (L[-1] - centre) * 1.25  # the drawn last point, off the ROI
    off = L[-1].copy()
    draw(page, "l", L[::-1] if reverse else L)
    page.wait_for_function("() => !window.rgbnwarpEditor.inFlight && window.rgbnwarpEditor.problems.length > 0",
                           timeout=120_000)
    text = page.locator("#problems").inner_text()
    drawn = np.array(state(page)["steps"][0]["target"])
    name = "start" if reverse else "end"
    end = drawn[0] if reverse else drawn[-1]
    assert np.hypot(*(end - off)) < 1.0  # the drawn end, as the mouse put it
    assert f"the {name} of L ({end[0]:.1f}, {end[1]:.1f}) [1] is" in text, text  # [1]: its marker
    assert "snap_distance" not in text and "--" not in text
    markers = page.evaluate("window.rgbnwarpEditor.markers")
    np.testing.assert_allclose(markers[0]["point"], end, atol=0.06)


# -- the new light is part of the work ------------------------------------------------------------------


def test_the_light_from_the_sphere_is_undoable_saved_kept_and_used_by_the_cli(page, editor, demo_dir, tmp_path):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    box = page.locator("#light-widget").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.25, box["y"] + box["height"] * 0.35, steps=5)
    page.mouse.up()
    d = state(page)["new_light"]
    assert d is not None and d[0] < -0.3 and d[1] > 0.1
    assert page.locator("#relight-global").is_checked()
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && !e.dirty && e.result "
                           "&& e.result.report.mode === 'global'; }", timeout=120_000)
    # one history step: undo takes the light back (and the box), redo brings it
    page.locator("#canvas").focus()
    page.keyboard.press("Control+z")
    assert state(page)["new_light"] is None and not page.locator("#relight-global").is_checked()
    page.keyboard.press("Control+Shift+z")
    assert state(page)["new_light"] == d
    # saved in the sketch file
    page.keyboard.press("Control+s")
    page.wait_for_function("document.querySelector('#save-state').textContent.startsWith('saved to ')")
    saved = json.loads((tmp_path / "saved.json").read_text())
    np.testing.assert_allclose(saved["new_light"]["direction"], d)
    # kept on reload
    page.reload()
    page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null")
    expose_to_sketch(page)
    assert state(page)["new_light"] == d and page.locator("#relight-global").is_checked()
    # Apply's result is the command line's with that sketch (the light comes from the file)
    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    assert page.evaluate("window.rgbnwarpEditor.result.report.mode") == "global"
    with page.expect_download() as dl:
        page.locator("#btn-export").click()
    exported = tmp_path / "editor_result.png"
    dl.value.save_as(exported)
    out = tmp_path / "cli"
    base = [sys.executable, "-m", "rgbnwarp", "warp", "--albedo", str(demo_dir / "input_albedo.png"),
            "--normals", str(demo_dir / "input_normals.png"), "--shaded", str(demo_dir / "input_shaded.png"),
            "--mask", str(demo_dir / "input_mask.png"), "--sketch", str(tmp_path / "saved.json")]
    proc = subprocess.run(base + ["--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "(global mode)" in proc.stdout
    assert np.array_equal(decode((out / "result.png").read_bytes()), decode(exported.read_bytes()))
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor-new-light.png"))
    # unticking the box is one more step
    page.locator("#relight-global").uncheck()
    assert state(page)["new_light"] is None
    page.locator("#canvas").focus()
    page.keyboard.press("Control+z")
    assert state(page)["new_light"] == d
