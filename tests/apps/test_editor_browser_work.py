"""The editor in Chromium: work is never lost, what is shown is true, direct manipulation.

Each test drives the page with the mouse and keyboard the way a user does (see
tests/apps/_browser.py for the fixtures and drawing helpers, reused here).
They skip when /usr/bin/chromium is absent; nothing is downloaded.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _browser import (
    BROWSER,
    CURRENT,
    SHOTS,
    demo_curves,
    distance_to_loop,
    drag_light_widget,
    draw,
    draw_demo,
    expose_to_sketch,
    open_page,
    state,
    to_screen,
    wait_for_result,
)

pytestmark = BROWSER


def new_page(browser, editor, **options):
    _, pg, errors = open_page(browser, editor.url, accept_downloads=True, **options)
    expose_to_sketch(pg)
    return pg, errors


def wait_autosaved(page):
    page.wait_for_function(f"window.rgbnwarpEditor.autosavedText === {CURRENT}", timeout=30_000)


def drop_files(page, files):
    """Drop files (name -> bytes) on the page, as a drag from the file manager does."""
    page.evaluate("""files => {
        const dt = new DataTransfer();
        for (const [name, bytes] of Object.entries(files))
          dt.items.add(new File([new Uint8Array(bytes)], name, { type: 'image/png' }));
        window.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
    }""", {k: list(v) for k, v in files.items()})


# -- work is never lost -----------------------------------------------------------------------------


def test_reload_keeps_the_work_and_after_save_the_saved_file(page, editor, tmp_path):
    expose_to_sketch(page)
    draw_demo(page, light=False)
    before = state(page)
    wait_autosaved(page)
    auto = json.loads((tmp_path / "saved.autosave.json").read_text())
    np.testing.assert_allclose(auto["steps"][0]["roi"], before["steps"][0]["roi"])
    assert page.locator("#save-state").inner_text().startswith("not saved")
    page.on("dialog", lambda d: d.accept())  # "leave the page?": yes
    page.reload()
    page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null")
    assert state(page)["steps"] == before["steps"]  # not the start-up sketch (none)
    assert page.locator("#save-state").inner_text().startswith("not saved")

    # after Save the reloaded page shows the saved file, and says it is saved
    expose_to_sketch(page)
    page.locator("#canvas").focus()
    page.keyboard.press("Control+s")  # writes the file (no download: that is not a save)
    page.wait_for_function("document.querySelector('#save-state').textContent.startsWith('saved to ')")
    saved = json.loads((tmp_path / "saved.json").read_text())
    wait_autosaved(page)
    page.reload()
    page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null")
    expose_to_sketch(page)
    assert json.loads(page.evaluate(CURRENT))["steps"][0]["roi"] == saved["steps"][0]["roi"]
    assert page.locator("#save-state").inner_text() == f"saved in {(tmp_path / 'saved.json').resolve()}"


def test_leaving_with_unsaved_changes_asks_first(browser, editor):
    pg, errors = new_page(browser, editor)
    draw(pg, "r", [[100, 100], [150, 100], [150, 150], [100, 150], [100, 100]])
    with pg.expect_event("dialog") as info:
        pg.close(run_before_unload=True)
    assert info.value.type == "beforeunload"
    info.value.dismiss()  # stay
    assert not pg.is_closed()
    assert state(pg)["steps"][0]["roi"] is not None
    pg.context.close()
    assert errors == []


def test_dropping_a_picture_asks_before_replacing_the_session(page, editor, demo_dir):
    expose_to_sketch(page)
    draw_demo(page, light=False)
    drawn = state(page)
    shaded = {"holiday.png": (demo_dir / "input_shaded.png").read_bytes()}
    drop_files(page, shaded)
    page.wait_for_selector("#replace-dialog[open]")
    text = page.locator("#replace-text").inner_text()
    assert "holiday.png (shaded)" in text and "colour-only" in text and "1 step" in text
    page.locator("#btn-replace-cancel").click()
    assert not page.locator("#replace-dialog").evaluate("d => d.open")
    assert state(page) == drawn and page.evaluate("window.rgbnwarpEditor.session.has_normals")

    drop_files(page, shaded)
    page.wait_for_selector("#replace-dialog[open]")
    page.locator("#btn-replace-ok").click()
    page.wait_for_function("window.rgbnwarpEditor.session.name === 'holiday.png'", timeout=60_000)
    assert page.evaluate("window.rgbnwarpEditor.session.has_normals") is False
    assert state(page)["steps"][0]["roi"] is None


def test_two_tabs_keep_their_own_results(browser, editor, tmp_path):
    a, errors_a = new_page(browser, editor)
    draw_demo(a)
    a.locator("#btn-apply").click()
    wait_for_result(a, "full")
    b, errors_b = new_page(browser, editor)
    step, _ = demo_curves()
    for k in range(3):  # the other tab previews several sketches
        draw(b, "l", step.target + [0, 0.5 * (k + 1)])
        wait_for_result(b, "preview")
    # the first tab still has its full-resolution result: other views and export work
    a.locator('#views input[value="grid"]').check()
    a.wait_for_function("window.rgbnwarpEditor.drawn === 'grid'", timeout=60_000)
    assert a.evaluate("window.rgbnwarpEditor.problems") == []
    assert a.locator("#view-source").inner_text() == "full resolution"
    with a.expect_download() as dl:
        a.locator("#btn-export").click()
    assert dl.value.suggested_filename == "result.png"
    a.context.close()
    b.context.close()
    assert errors_a == [] and errors_b == []


def test_another_tabs_change_is_offered_and_never_silently_overwritten(browser, editor):
    a, errors_a = new_page(browser, editor)
    b, errors_b = new_page(browser, editor)
    step, light = demo_curves()
    draw_demo(a, light=False)
    wait_autosaved(a)
    mine = editor.session.current["sketch"]
    # the other tab hears of it (it polls, and on focus) and offers both ways
    b.wait_for_selector("#conflict:not([hidden])", timeout=30_000)
    assert "Another tab (or window) changed this work" in b.locator("#conflict-text").inner_text()
    # its own change meanwhile is not written over A's
    draw(b, "m", light.midtone[0])
    own = state(b)
    b.wait_for_timeout(600)
    assert editor.session.current["sketch"] == mine
    assert b.locator("#save-state").inner_text() == "not saved: another tab changed the work"
    assert b.locator("#btn-save").is_disabled()
    if SHOTS:
        b.screenshot(path=str(SHOTS / "editor-two-tabs.png"))
    # load the other's version: one step of this tab's history, Undo brings its own back
    b.locator("#btn-conflict-load").click()
    assert b.locator("#conflict").is_hidden()
    b.wait_for_function("s => JSON.stringify(window.rgbnwarpEditor.history.present.steps) === s",
                        arg=json.dumps(state(a)["steps"], separators=(",", ":")), timeout=30_000)
    assert state(b)["steps"] == state(a)["steps"]  # the work as it is now, not as first heard of
    b.locator("#canvas").focus()
    b.keyboard.press("Control+z")
    assert state(b) == own
    b.keyboard.press("Control+Shift+z")
    assert state(b)["steps"] == state(a)["steps"]
    # B goes on from A's version; now A is told, and keeps its own knowingly
    draw(b, "h", light.highlight[0])
    wait_autosaved(b)
    assert len(editor.session.current["sketch"]["light"]["highlight"]) == 1
    a.wait_for_selector("#conflict:not([hidden])", timeout=30_000)
    a.locator("#btn-conflict-keep").click()
    a.wait_for_function("() => !window.rgbnwarpEditor.conflict && "
                        f"window.rgbnwarpEditor.autosavedText === {CURRENT}", timeout=30_000)
    assert "light" not in editor.session.current["sketch"]
    b.wait_for_selector("#conflict:not([hidden])", timeout=30_000)
    for pg in (a, b):
        pg.context.close()
    assert errors_a == [] and errors_b == []


def test_the_undo_history_survives_a_reload(page, editor):
    expose_to_sketch(page)
    step, light = demo_curves()
    draw_demo(page, light=False)
    draw(page, "h", light.highlight[0])
    wait_autosaved(page)
    before = state(page)
    depth = page.evaluate("window.rgbnwarpEditor.history.past.length")
    assert depth == 3
    page.on("dialog", lambda d: d.accept())
    page.reload()
    page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null")
    expose_to_sketch(page)
    assert state(page) == before
    assert page.evaluate("window.rgbnwarpEditor.history.past.length") == depth
    page.locator("#canvas").focus()
    for _ in range(depth):
        page.keyboard.press("Control+z")
    assert state(page)["steps"][0]["roi"] is None and state(page)["light"]["highlight"] == []
    for _ in range(depth):
        page.keyboard.press("Control+Shift+z")
    assert state(page) == before


# -- what is shown is true ----------------------------------------------------------------------


def test_canvas_shows_the_original_when_the_sketch_is_empty_or_invalid(page, editor):
    expose_to_sketch(page)
    draw_demo(page, light=False)
    wait_for_result(page, "preview")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")
    page.locator("#canvas").focus()
    page.keyboard.press("Control+z")
    page.keyboard.press("Control+z")  # back to an empty sketch
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'original'")
    assert page.locator("#view-source").inner_text() == "original: nothing to warp yet"
    assert "nothing to warp" in page.locator("#report").inner_text()
    page.keyboard.press("Control+Shift+z")
    page.keyboard.press("Control+Shift+z")
    wait_for_result(page, "preview")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")

    # a rejected sketch: the original, not the last result, with the problem marked on the canvas
    draw(page, "l", [[20, 20], [40, 30], [60, 20]])
    page.wait_for_function("() => !window.rgbnwarpEditor.inFlight && window.rgbnwarpEditor.problems.length > 0",
                           timeout=120_000)
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'original'")
    assert page.locator("#view-source").inner_text() == "original: the sketch has problems (see Problems)"
    markers = page.evaluate("window.rgbnwarpEditor.markers")
    assert "the start of L" in page.locator("#problems").inner_text() and "[1]" in page.locator("#problems").inner_text()
    assert markers[0]["point"] == [20, 20]  # the problem's place: L's start
    # the hold-to-compare key shows the original too
    page.keyboard.press("Control+z")
    wait_for_result(page, "preview")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")
    page.keyboard.down("\\")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'original'")
    page.keyboard.up("\\")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")


def test_reversed_skeleton_is_flagged_by_name_and_drawn_with_arrows(page, editor):
    expose_to_sketch(page)
    step, _ = draw_demo(page, light=False)
    sk = step.skeletons[0]
    draw(page, "k", sk.source)
    draw(page, "k", sk.target[::-1])  # drawn from the source's end back to its start
    wait_for_result(page, "preview")
    text = page.locator("#problems").inner_text()
    assert "steps[0].skeletons[0]: the target is drawn in the opposite direction to its source" in text
    assert page.evaluate("window.rgbnwarpEditor.markers.length") >= 1
    if SHOTS:
        page.locator("#canvas").screenshot(path=str(SHOTS / "editor-skeleton-reversed.png"))


# -- direct manipulation -------------------------------------------------------------------------


def grab_handles(page):
    """Take the grab tool (G on the canvas): the first step's handles, and those inside L."""
    page.locator("#canvas").focus()
    page.keyboard.press("g")
    handles = page.evaluate("""async () => { const M = await import('/static/model.js'); const e = window.rgbnwarpEditor;
        return M.handles(e.history.present.steps[0], 60 / e.view.scale); }""")
    return handles, [h for h in handles if h["kind"] == "target" and h["end"] is None]


def test_dragging_a_handle_on_L_updates_the_preview(page, editor):
    expose_to_sketch(page)
    step, _ = draw_demo(page)
    wait_for_result(page, "preview")
    handles, on_l = grab_handles(page)
    assert len(on_l) >= 3 and any(h["kind"] == "roi" for h in handles)
    grab = to_screen(page, [on_l[len(on_l) // 2]["point"]])[0]
    target = np.array(state(page)["steps"][0]["target"])
    before = page.evaluate("window.rgbnwarpEditor.result.sketchText")
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(grab[0] + 15, grab[1], steps=5)
    # the pen is still down: a preview of the dragged L arrives
    page.wait_for_function("b => { const e = window.rgbnwarpEditor; return e.gesture && e.result.sketchText !== b "
                           "&& !e.inFlight; }", arg=before, timeout=120_000)
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor-handles.png"))
    page.mouse.up()
    moved = np.array(state(page)["steps"][0]["target"])
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")
    assert np.max(moved[:, 0] - target[:, 0]) == pytest.approx(15 / scale, abs=0.3)
    np.testing.assert_array_equal(moved[[0, -1]], target[[0, -1]])  # the ends stay on the ROI
    wait_for_result(page, "preview")

    # L's end: dragged off the ROI, it snaps back onto it (12 screen pixels)
    roi = np.array(state(page)["steps"][0]["roi"])
    end = to_screen(page, [moved[-1]])[0]
    k = int(np.argmin(np.hypot(*(roi - moved[-1]).T)))
    aim = to_screen(page, [roi[(k + 5) % len(roi)]])[0] + [5, 3]  # near the ROI, a little off it
    page.mouse.move(*end)
    page.mouse.down()
    page.mouse.move(*aim, steps=4)
    page.mouse.up()
    tip = np.array(state(page)["steps"][0]["target"][-1])
    assert distance_to_loop(tip, roi) < 0.05 and not np.allclose(tip, moved[-1])


def test_a_fast_drag_ends_on_a_preview_of_the_last_move_each_move_timed_once(page, editor):
    """Moves taken from pointerrawupdate while a preview is in flight: none lost, none counted twice."""
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    _, on_l = grab_handles(page)
    grab = to_screen(page, [on_l[len(on_l) // 2]["point"]])[0]
    page.mouse.move(*grab)
    page.mouse.down()
    timed = page.evaluate("window.rgbnwarpEditor.latencies.length + window.rgbnwarpEditor.moves.length")
    for k in range(1, 25):  # as fast as the driver goes: most moves come while a preview is in flight
        page.mouse.move(grab[0] + 0.5 * k, grab[1] + 0.25 * k)
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && !e.dirty "
                           "&& e.moves.length === 0; }", timeout=120_000)
    # still dragging: the preview on screen is the one of the last position
    assert page.evaluate(f"window.rgbnwarpEditor.result.sketchText === JSON.stringify(window.__toSketch("
                         "window.rgbnwarpEditor.draft))")
    e = page.evaluate("""() => { const e = window.rgbnwarpEditor;
        return { n: e.latencies.length, split: e.breakdown.slice(-24), last: e.latencies.slice(-24) }; }""")
    # each move timed at most once (the browser may merge moves that come within one frame)
    assert 0 < e["n"] - timed <= 24
    for b, total in zip(e["split"][-(e["n"] - timed):], e["last"][-(e["n"] - timed):]):
        assert b["total"] == pytest.approx(total)
        assert min(b["dispatch"], b["queue"], b["request"], b["body"], b["decode"], b["paint"]) >= 0
        assert b["request"] >= b["server"] > 0
    page.mouse.up()
    wait_for_result(page, "preview")
    assert page.evaluate(f"window.rgbnwarpEditor.result.sketchText === {CURRENT}")


def test_skeleton_sources_have_handles_that_bend_with_the_fall_off(page, editor):
    expose_to_sketch(page)
    draw_demo(page, light=False)
    # a limb turned about its upper end (the joint): source and target start together
    draw(page, "k", [[188, 85], [188, 125], [188, 165]])
    draw(page, "k", [[188, 85], [200, 124], [214, 162]])
    wait_for_result(page, "preview")
    page.locator("#canvas").focus()
    page.keyboard.press("g")
    handles = page.evaluate("""async () => { const M = await import('/static/model.js'); const e = window.rgbnwarpEditor;
        return M.handles(e.history.present.steps[0], 60 / e.view.scale); }""")
    ends = [h for h in handles if h["kind"] == "source" and h["end"] == "end"]
    assert len(ends) == 1 and any(h["kind"] == "source" and h["end"] is None for h in handles)
    source = np.array(state(page)["steps"][0]["skeletons"][0]["source"])
    target = np.array(state(page)["steps"][0]["skeletons"][0]["target"])
    before = page.evaluate("window.rgbnwarpEditor.result.sketchText")
    grab = to_screen(page, [ends[0]["point"]])[0]
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(grab[0] - 12, grab[1], steps=4)
    page.wait_for_function("b => { const e = window.rgbnwarpEditor; return e.gesture && e.result.sketchText !== b "
                           "&& !e.inFlight; }", arg=before, timeout=120_000)
    if SHOTS:
        page.locator("#canvas").screenshot(path=str(SHOTS / "editor-skeleton-handles.png"))
    page.mouse.up()
    moved = np.array(state(page)["steps"][0]["skeletons"][0]["source"])
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")
    shift = source[:, 0] - moved[:, 0]
    assert shift[-1] == pytest.approx(12 / scale, abs=0.05)  # the end follows the pen
    np.testing.assert_array_equal(moved[0], source[0])  # the far end stays
    # the bend: the shift falls off along the curve, smoothly, from the dragged end to nothing
    assert np.all(np.diff(shift) >= -0.011)
    assert np.sum((shift > 0.05 * shift[-1]) & (shift < 0.95 * shift[-1])) >= 3
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["skeletons"][0]["target"]), target)
    wait_for_result(page, "preview")


def test_brush_radius_is_in_screen_pixels_at_any_zoom(page, editor):
    expose_to_sketch(page)
    _, strokes = demo_curves()
    page.locator("#brush").fill("8")
    page.locator("#brush").press("Tab")
    fitted = page.evaluate("window.rgbnwarpEditor.view.scale")
    draw(page, "h", strokes.highlight[0])
    radius = state(page)["light"]["brush_radius"]
    assert radius == pytest.approx(8 / fitted, abs=0.006)
    assert f"= {radius:g} image px" in page.locator("#brush-image").inner_text()
    page.keyboard.press("+")
    page.keyboard.press("+")  # zoomed in 1.25² times: the same brush is fewer image pixels
    zoomed = page.evaluate("window.rgbnwarpEditor.view.scale")
    assert zoomed == pytest.approx(1.5625 * fitted)
    draw(page, "m", strokes.midtone[0])
    assert state(page)["light"]["brush_radius"] == pytest.approx(8 / zoomed, abs=0.006)
    # the tolerances are screen pixels too: the eraser takes a stroke 6 screen px away at this zoom
    page.keyboard.press("0")
    mid = np.asarray(strokes.midtone[0], float)
    off = mid[len(mid) // 2] + [0, 6 / fitted]
    draw(page, "e", [off])
    assert state(page)["light"]["midtone"] == []


def test_zoom_is_shown_the_view_refits_on_resize_and_exposure_brightens(page, editor):
    zoom = page.locator("#zoom").inner_text()
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")
    assert zoom == f"{round(100 * scale)} %"
    page.set_viewport_size({"width": 1000, "height": 700})
    page.wait_for_function("s => window.rgbnwarpEditor.view.scale < s", arg=scale)
    assert page.locator("#zoom").inner_text() != zoom
    dark = page.locator("#canvas").screenshot()
    page.locator("#exposure").fill("2")
    page.wait_for_function("document.querySelector('#exposure-value').textContent === '2.0 EV'")
    page.wait_for_timeout(100)
    bright = page.locator("#canvas").screenshot()
    import cv2

    a = cv2.imdecode(np.frombuffer(dark, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
    b = cv2.imdecode(np.frombuffer(bright, np.uint8), cv2.IMREAD_GRAYSCALE).astype(float)
    assert b.mean() > a.mean() + 10


def test_new_light_keeps_a_full_result_full_and_works_on_masked_pictures(page, editor):
    """On the demo (albedo and normals inside a mask only): after Apply, dragging the light
    shows previews while the pen moves and the full resolution again when it is released."""
    expose_to_sketch(page)
    draw_demo(page)
    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    drag_light_widget(page, 0.2, 0.45)
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && !e.dirty && e.result "
                           "&& e.result.kind === 'full' && e.result.report.mode === 'global'; }", timeout=120_000)
    assert page.evaluate("window.rgbnwarpEditor.lighting.direction")[0] < -0.3
    assert "inside the mask are relit" in page.locator("#problems").inner_text()
    assert page.locator("#view-source").inner_text() == "full resolution"
    # unticking goes back to the estimated light, still at full resolution
    page.locator("#relight-global").uncheck()
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && e.result.kind === 'full' "
                           "&& e.result.report.mode === 'relit'; }", timeout=120_000)
