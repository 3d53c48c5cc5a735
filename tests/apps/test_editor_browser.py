"""The sketch editor in a real browser: Debian's Chromium driven by Playwright.

The server runs in-process (uvicorn on a free port, in a thread). The tests
draw with the mouse on the canvas the way a user does, then check what the
page shows and what the server computed. No browser is ever downloaded: the
tests skip when /usr/bin/chromium is absent (install it with
``apt-get install chromium``; ``.ci/run`` does).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from rgbnwarp.compose.outline import REACH

from _browser import (
    BROWSER,
    SHOTS,
    Editor,
    decode,
    drag_light_widget,
    draw,
    draw_demo,
    expose_to_sketch,
    fetch_view,
    open_page,
    polygon_mask,
    state,
    to_screen,
    wait_for_result,
)
# The fixtures and helpers are _browser.py's (the fixtures every module's through conftest.py);
# these names stay importable from here, where browser test modules imported them before.
from _browser import ARGS, CHROMIUM, blank_page, browser, demo_curves, demo_dir, editor, page  # noqa: F401

pytestmark = BROWSER


# -- the stroke model, run in the browser -------------------------------------------------------


MODEL_CHECKS = r"""
async () => {
  const M = await import('/static/model.js');
  const V = await import('/static/view.js');
  const out = {};
  let s = M.emptyState();
  s = M.applyStroke(s, 'roi', [[10, 10], [50, 10], [50, 10.1], [50, 50], [10, 50]]);
  out.roiPoints = s.steps[0].roi.length;                        // the repeated point is dropped
  s = M.applyStroke(s, 'target', [[50, 10], [70, 30], [50, 50]]);
  out.openTarget = s.steps[0].target_closed;
  const closed = M.applyStroke(s, 'target', [[20, 20], [40, 20], [40, 40], [20, 40], [21, 21]], { closeDistance: 3 });
  out.closedTarget = closed.steps[0].target_closed;
  const file = M.toSketch(closed);
  const t = file.steps[0].target;
  out.closedWrittenRepeated = t[0][0] === t[t.length - 1][0] && t[0][1] === t[t.length - 1][1];
  out.closedRoundTrip = M.fromSketch(file).steps[0].target_closed;
  let k = M.applyStroke(s, 'skeleton', [[20, 30], [30, 30]]);
  out.pendingNotInFile = M.toSketch(k).steps[0].skeletons.length;
  k = M.applyStroke(k, 'skeleton', [[20, 30], [35, 30]]);
  out.pairInFile = M.toSketch(k).steps[0].skeletons.length;
  const sp = M.applyStroke(s, 'split', [[51.5, 30]], { snap: 3 });
  out.splitSnapped = sp.steps[0].split_points[0];
  s = M.applyStroke(s, 'highlight', [[30, 20], [32, 22]]);
  s = M.applyStroke(s, 'midtone', [[15, 40]]);
  out.light = [s.light.highlight.length, s.light.midtone.length];
  out.eraseFar = M.eraseAt(s, [200, 200], 3) === s;
  out.eraseTarget = M.eraseAt(s, [69, 30], 3).steps[0].target;
  out.eraseMidtone = M.eraseAt(s, [15.5, 40.5], 3).light.midtone.length;
  const bent = M.dragTarget(s, [70, 30], [5, 0], 10);
  out.bentPeak = bent.steps[0].target[1];
  out.bentEnds = [bent.steps[0].target[0], bent.steps[0].target[2]];
  const partial = M.applyStroke(s, 'target', [[50, 10], [60, 20], [70, 30]]);
  out.completed = M.completeTargetForPreview(partial, 2).steps[0].target;
  out.completeKeepsFinished = M.completeTargetForPreview(s, 2) === s;
  let h = M.createHistory(M.emptyState());
  const s1 = M.applyStroke(h.present, 'roi', [[0, 0], [9, 0], [9, 9]]);
  h = M.commit(h, s1);
  const s2 = M.applyStroke(h.present, 'target', [[9, 0], [12, 4], [9, 9]]);
  h = M.commit(h, s2);
  h = M.undo(h);
  out.undoOne = h.present === s1;
  h = M.redo(h);
  out.redoOne = h.present === s2;
  h = M.undo(M.undo(h));
  out.undoneAll = M.isEmpty(h.present) && !M.canUndo(h);
  h = M.commit(h, s1);
  out.commitClearsRedo = !M.canRedo(h);
  const steps = M.addStep(s);
  out.addStep = [steps.steps.length, steps.active];
  out.fileSkipsEmptyStep = M.toSketch(steps).steps.length;
  const view = V.fitView(100, 50, 220, 120, 10);
  const p = V.screenToImage(view, ...V.imageToScreen(view, 12.25, 7.5));
  out.viewRoundTrip = p;
  const z = V.zoomAt(view, 40, 30, 2);
  out.zoomKeepsPoint = [V.screenToImage(view, 40, 30), V.screenToImage(z, 40, 30)];
  out.pixelCentre = V.imageToScreen({ scale: 4, tx: 0, ty: 0 }, 0, 0);
  out.discUp = V.discToDirection(0, -1);  // top of the widget = light from above (y up)
  out.discBack = V.directionToDisc([0.6, 0.0, 0.8]);
  out.sphereWhite = [V.sphereShade(0, null), V.sphereShade(1, null)];
  out.sphereWarm = V.sphereShade(0.5, [1.2, 1.0, 0.7]);
  out.sphereClipped = V.sphereShade(1, [1.5, 1.0, 1.0]);
  return out;
}
"""


def test_stroke_model_and_view_math(page):
    out = page.evaluate(MODEL_CHECKS)
    assert out["roiPoints"] == 4
    assert out["openTarget"] is False and out["closedTarget"] is True
    assert out["closedWrittenRepeated"] and out["closedRoundTrip"]
    assert out["pendingNotInFile"] == 0 and out["pairInFile"] == 1
    assert out["splitSnapped"] == [50, 30]
    assert out["light"] == [1, 1]
    assert out["eraseFar"] is True and out["eraseTarget"] is None and out["eraseMidtone"] == 0
    assert out["bentPeak"] == [75, 30] and out["bentEnds"] == [[50, 10], [50, 50]]
    assert out["completed"] == [[50, 10], [60, 20], [70, 30], [50, 30]] and out["completeKeepsFinished"]
    assert out["undoOne"] and out["redoOne"] and out["undoneAll"] and out["commitClearsRedo"]
    assert out["addStep"] == [2, 1] and out["fileSkipsEmptyStep"] == 1
    np.testing.assert_allclose(out["viewRoundTrip"], [12.25, 7.5])
    np.testing.assert_allclose(out["zoomKeepsPoint"][0], out["zoomKeepsPoint"][1])
    assert out["pixelCentre"] == [2, 2]
    np.testing.assert_allclose(out["discUp"], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(out["discBack"], [0.6, 0.0])
    # the light widget's sphere: grey for a white light, tinted by a coloured one's direct light
    assert out["sphereWhite"] == [[40, 40, 40], [240, 240, 240]]
    assert out["sphereWarm"] == [160, 140, 110] and out["sphereClipped"] == [255, 240, 240]


# -- the whole use: draw, preview, apply, undo/redo, save, and the CLI agrees ------------------------


def test_draw_preview_apply_undo_save_and_the_cli_agrees(page, editor, demo_dir, tmp_path):
    expose_to_sketch(page)
    original = decode((demo_dir / "input_shaded.png").read_bytes())

    step, light = draw_demo(page, light=False)
    s = state(page)
    assert len(s["steps"][0]["roi"]) > 20 and len(s["steps"][0]["target"]) > 20
    assert s["steps"][0]["target_closed"] is False
    wait_for_result(page, "preview")  # a colour-only preview: there are no light strokes yet
    notes = page.locator("#problems").inner_text()
    assert "draw a midtone stroke" in notes

    draw(page, "h", light.highlight[0])
    for stroke in light.midtone:
        draw(page, "m", stroke)
    wait_for_result(page, "preview")
    ed = page.evaluate("({report: window.rgbnwarpEditor.result.report, lighting: window.rgbnwarpEditor.lighting})")
    assert ed["report"]["mode"] == "relit"
    assert ed["lighting"] is not None and ed["lighting"]["intensity"] > 0
    assert "intensity" in page.locator("#light-table").inner_text()
    assert page.locator("#problems").inner_text().strip() == "none"

    # undo the last midtone stroke, then redo it (one step per stroke)
    page.locator("#canvas").focus()
    page.keyboard.press("Control+z")
    assert len(state(page)["light"]["midtone"]) == len(light.midtone) - 1
    page.keyboard.press("Control+Shift+z")
    assert len(state(page)["light"]["midtone"]) == len(light.midtone)
    page.locator("#btn-undo").click()
    page.locator("#btn-redo").click()
    assert len(state(page)["light"]["midtone"]) == len(light.midtone)

    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor.png"))

    with page.expect_download() as dl:
        page.locator("#btn-export").click()
    exported = tmp_path / "exported_result.png"
    dl.value.save_as(exported)
    result = decode(exported.read_bytes())
    assert result.shape == original.shape

    # changed inside the ROI, untouched (bit for bit) away from the ROI and L: beyond the
    # object's near field, which the soft outline carries and refills (compose.outline.REACH)
    sk = json.loads(json.dumps(state(page)))
    roi, target = np.array(sk["steps"][0]["roi"]), np.array(sk["steps"][0]["target"])
    h, w = original.shape[:2]
    inside = polygon_mask((h, w), roi)
    touched = polygon_mask((h, w), roi, np.vstack([target, target[::-1][:1]]))
    reach = 2 * (math.ceil(REACH) + 1) + 1
    touched = cv2.dilate(touched.astype(np.uint8), np.ones((reach, reach), np.uint8)) > 0
    diff = np.abs(result.astype(int) - original.astype(int)).max(axis=2)
    assert (diff[inside] > 2).mean() > 0.2
    assert diff[~touched].max() == 0

    # Save writes the sketch file the editor was started with and says where; nothing downloads
    page.locator("#canvas").focus()
    page.keyboard.press("Control+s")
    saved = tmp_path / "saved.json"
    page.wait_for_function("document.querySelector('#save-state').textContent.startsWith('saved to ')")
    assert page.locator("#save-state").inner_text() == f"saved to {saved.resolve()}"
    assert f"saved to {saved.resolve()}" in page.locator("#problems").inner_text()
    # Download is a copy of the same text (and is not called saved)
    with page.expect_download() as dl:
        page.locator("#btn-download").click()
    copy = tmp_path / "downloaded_sketch.json"
    dl.value.save_as(copy)
    assert copy.read_text() == saved.read_text()

    out = tmp_path / "cli"
    proc = subprocess.run(
        [sys.executable, "-m", "rgbnwarp", "warp", "--albedo", str(demo_dir / "input_albedo.png"),
         "--normals", str(demo_dir / "input_normals.png"), "--shaded", str(demo_dir / "input_shaded.png"),
         "--mask", str(demo_dir / "input_mask.png"), "--sketch", str(saved), "--out", str(out)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    cli = decode((out / "result.png").read_bytes())
    assert np.array_equal(cli, result)


def test_every_view_and_problems_in_words(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")

    shown = {}
    for view in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "uncovered", "grid", "jacobian"):
        page.locator(f'#views input[value="{view}"]').check()
        page.wait_for_function("v => window.rgbnwarpEditor.result.views.has(v) && window.rgbnwarpEditor.drawn === v",
                               arg=view)
        shown[view] = page.locator("#canvas").screenshot()
        if SHOTS and view in ("grid", "jacobian"):
            (SHOTS / f"editor-{view}.png").write_bytes(shown[view])
    assert len({bytes(v) for v in shown.values()}) == len(shown), "every view looks different"

    # a target curve far from the ROI replaces L: the problem is shown in words
    draw(page, "l", [[20, 20], [40, 30], [60, 20]])
    page.wait_for_function("() => !window.rgbnwarpEditor.inFlight && window.rgbnwarpEditor.problems.length > 0",
                           timeout=120_000)
    text = page.locator("#problems").inner_text()
    assert "steps[0]" in text and "target" in text


@pytest.fixture
def sphere_editor(tmp_path):
    """An editor on a full RGBN image (albedo and normals everywhere): a lit glossy sphere."""
    from rgbnwarp.apps.server import EditorSession
    from rgbnwarp.light import Lighting, shade

    h, w = 160, 200
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (xx - 100) / 70, -(yy - 80) / 70
    rr = u**2 + v**2
    n = np.dstack([u, v, np.sqrt(np.clip(1 - rr, 0, None))])
    n[rr >= 1] = [0, 0, 1]  # the backdrop faces the viewer
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    albedo = np.dstack([0.7 - 0.2 * (xx / w), 0.5 + 0.0 * xx, 0.3 + 0.3 * (yy / h)])
    lighting = Lighting(ambient=[0.1, 0.1, 0.1], direction=[0.5, 0.5, 0.707], intensity=0.8,
                        specular=0.4, shininess=40.0)
    shaded = shade(albedo.astype(np.float32), n.astype(np.float32), lighting)
    for name, arr in (("albedo", albedo), ("normals", n), ("shaded", shaded)):
        np.save(tmp_path / f"{name}.npy", arr.astype(np.float32))
    session = EditorSession()
    session.open_files(tmp_path / "shaded.npy", tmp_path / "albedo.npy", tmp_path / "normals.npy")
    ed = Editor(session)
    yield ed, lighting
    ed.stop()


def test_preview_follows_the_pen_while_L_is_drawn(page, editor):
    step, _ = draw_demo(page, target=False)
    page.keyboard.press("l")
    pts = to_screen(page, step.target)
    page.mouse.move(*pts[0])
    page.mouse.down()
    for p in pts[1: 2 * len(pts) // 3]:
        page.mouse.move(*p)
    # the pen is still down, two thirds along L: a preview of the partial curve arrives
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; return e.gesture && e.result "
                           "&& JSON.parse(e.result.sketchText).steps[0].target.length > 5; }", timeout=120_000)
    assert page.evaluate("window.rgbnwarpEditor.gesture.kind") == "draw"
    assert page.evaluate("window.rgbnwarpEditor.history.present.steps[0].target") is None
    for p in pts[2 * len(pts) // 3:]:
        page.mouse.move(*p)
    page.mouse.up()
    target = np.array(state(page)["steps"][0]["target"])
    assert len(target) > 20

    # bend L: drag its middle 12 screen pixels to the right; the ends stay where they were
    page.keyboard.press("g")
    mid = len(target) // 2
    grab = to_screen(page, target[mid:mid + 1])[0]
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(grab[0] + 12, grab[1], steps=4)
    page.mouse.up()
    bent = np.array(state(page)["steps"][0]["target"])
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")
    assert bent[mid, 0] - target[mid, 0] == pytest.approx(12 / scale, abs=0.05)
    np.testing.assert_array_equal(bent[[0, -1]], target[[0, -1]])
    page.keyboard.press("Control+z")
    np.testing.assert_array_equal(np.array(state(page)["steps"][0]["target"]), target)


def click(page, tool_key, point):
    page.locator("#canvas").focus()
    page.keyboard.press(tool_key)
    page.mouse.click(*to_screen(page, [point])[0])


def test_skeleton_split_erase_zoom_and_pan(page, editor):
    expose_to_sketch(page)
    step, _ = draw_demo(page, light=False)
    sk = step.skeletons[0]
    draw(page, "k", sk.source)
    assert state(page)["steps"][0]["pending_source"] is not None
    draw(page, "k", sk.target)
    s = state(page)["steps"][0]
    assert len(s["skeletons"]) == 1 and s["pending_source"] is None
    wait_for_result(page, "preview")
    assert page.evaluate("window.rgbnwarpEditor.problems") == []

    near_roi = step.roi[len(step.roi) // 2] + [0.6, 0.4]
    click(page, "p", near_roi)
    split = np.array(state(page)["steps"][0]["split_points"])
    assert split.shape == (1, 2)
    roi = np.array(state(page)["steps"][0]["roi"])
    dist = np.min([np.hypot(*(split[0] - q)) for q in roi])
    assert dist < 1.0  # snapped onto the drawn ROI

    click(page, "e", sk.target.mean(axis=0))
    assert state(page)["steps"][0]["skeletons"] == []
    page.keyboard.press("Control+z")
    assert len(state(page)["steps"][0]["skeletons"]) == 1

    before = page.evaluate("window.rgbnwarpEditor.view")
    centre = to_screen(page, [[160, 120]])[0]
    page.mouse.move(*centre)
    page.mouse.wheel(0, -300)
    page.wait_for_function("s => window.rgbnwarpEditor.view.scale > s", arg=before["scale"])
    after = page.evaluate("window.rgbnwarpEditor.view")
    np.testing.assert_allclose(to_screen(page, [[160, 120]])[0], centre, atol=1.0)  # zoom about the pointer
    page.keyboard.down(" ")
    page.mouse.move(*centre)
    page.mouse.down()
    page.mouse.move(centre[0] + 50, centre[1] + 20, steps=3)
    page.mouse.up()
    page.keyboard.up(" ")
    moved = page.evaluate("window.rgbnwarpEditor.view")
    assert moved["tx"] == pytest.approx(after["tx"] + 50) and moved["ty"] == pytest.approx(after["ty"] + 20)
    assert len(state(page)["steps"][0]["skeletons"]) == 1  # panning drew nothing
    page.keyboard.press("0")
    assert page.evaluate("window.rgbnwarpEditor.view.scale") == pytest.approx(before["scale"])


def test_light_widget_relights_the_whole_picture(browser, sphere_editor):
    ed, lighting = sphere_editor
    context, pg, _ = open_page(browser, ed.url)
    expose_to_sketch(pg)
    hv = lighting.half_vector
    peak = np.array([100 + 70 * hv[0], 80 - 70 * hv[1]])
    draw(pg, "h", [peak - [2, 1], peak + [2, 1]])
    draw(pg, "m", [[70, 60], [80, 50], [95, 45]])
    draw(pg, "m", [[60, 90], [65, 70]])
    wait_for_result(pg, "preview")  # no step yet: the estimate alone
    est = pg.evaluate("window.rgbnwarpEditor.lighting")
    np.testing.assert_allclose(est["direction"], lighting.direction, atol=0.05)

    drag_light_widget(pg, 0.2, 0.5)
    pg.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && e.result "
                         "&& e.result.report.mode === 'global' && !e.dirty; }", timeout=120_000)
    d = pg.evaluate("window.rgbnwarpEditor.lighting.direction")
    assert d[0] < -0.3  # the new light comes from the left
    assert pg.locator("#relight-global").is_checked()
    # the left of the sphere is now brighter than its right
    pic = decode(fetch_view(pg, "result"))
    grey = pic.mean(axis=2)
    hgt, wid = grey.shape
    assert grey[hgt // 2, int(wid * 0.3)] > grey[hgt // 2, int(wid * 0.7)] + 20
    if SHOTS:
        pg.screenshot(path=str(SHOTS / "editor-relight.png"))
    context.close()


def test_open_demo_scene_from_the_page(blank_page):
    pg = blank_page
    pg.locator("#btn-demo-sketch").click()
    pg.wait_for_function("window.rgbnwarpEditor.session !== null", timeout=120_000)
    assert pg.evaluate("window.rgbnwarpEditor.session.name") == "demo scene"
    assert len(state(pg)["steps"][0]["roi"]) > 10
    expose_to_sketch(pg)
    wait_for_result(pg, "preview")


def test_drop_pictures_on_the_page(blank_page, demo_dir):
    pg = blank_page
    pg.keyboard.press("Escape")
    files = {name: list((demo_dir / f"input_{name}.png").read_bytes())
             for name in ("shaded", "albedo", "normals", "mask")}
    pg.evaluate("""files => {
        const dt = new DataTransfer();
        for (const [name, bytes] of Object.entries(files))
          dt.items.add(new File([new Uint8Array(bytes)], `input_${name}.png`, { type: 'image/png' }));
        window.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
    }""", files)
    pg.wait_for_function("window.rgbnwarpEditor.session !== null", timeout=60_000)
    info = pg.evaluate("window.rgbnwarpEditor.session")
    assert (info["width"], info["height"], info["has_normals"]) == (320, 240, True)
    assert info["name"] == "input_shaded.png"


def test_open_pictures_with_the_file_picker(blank_page, demo_dir):
    pg = blank_page
    for slot in ("shaded", "albedo", "normals", "mask"):
        pg.set_input_files(f'#open-form input[name="{slot}"]', str(demo_dir / f"input_{slot}.png"))
    pg.locator("#btn-open-files").click()
    pg.wait_for_function("window.rgbnwarpEditor.session !== null", timeout=60_000)
    assert not pg.locator("#open-dialog").evaluate("d => d.open")
    info = pg.evaluate("window.rgbnwarpEditor.session")
    assert (info["width"], info["height"], info["global_relight"]) == (320, 240, False)


def test_file_picker_errors_are_shown_in_the_dialog(blank_page, tmp_path):
    pg = blank_page
    bad = tmp_path / "holiday.png"
    bad.write_bytes(b"this is not a picture")
    pg.set_input_files('#open-form input[name="shaded"]', str(bad))
    pg.locator("#btn-open-files").click()
    pg.wait_for_function("document.querySelector('#open-error').textContent.length > 0")
    assert "holiday.png" in pg.locator("#open-error").inner_text()
    assert pg.evaluate("window.rgbnwarpEditor.session") is None


def test_load_a_sketch_file_and_add_a_second_step(page, editor, demo_dir):
    from rgbnwarp import sketch as S

    expose_to_sketch(page)
    page.set_input_files("#sketch-file", str(demo_dir / "sketch.json"))
    page.wait_for_function("window.rgbnwarpEditor.history.present.steps[0].roi !== null")
    loaded = page.evaluate("window.__toSketch(window.rgbnwarpEditor.history.present)")
    assert S.loads(json.dumps(loaded)) == S.load(demo_dir / "sketch.json")
    assert page.locator("#fixed").input_value() == "contains"  # the demo fixes the arc near a point
    wait_for_result(page, "preview")

    page.locator("#btn-add-step").click()
    assert page.locator("#steps li").count() == 2
    assert page.evaluate("window.rgbnwarpEditor.history.present.active") == 1
    # a second step: push the top of the (already bulged) ball down a little
    roi = [[100, 60], [180, 60], [180, 20], [100, 20]]
    draw(page, "r", roi + roi[:1])
    draw(page, "l", [[180, 60], [140, 48], [100, 60]])
    wait_for_result(page, "preview")
    assert page.evaluate("window.rgbnwarpEditor.problems") == []
    report = page.evaluate("window.rgbnwarpEditor.result.report")
    assert report["field_step"] == [2, 2]  # both steps ran
    page.locator("#steps li").first.click()
    assert page.evaluate("window.rgbnwarpEditor.history.present.active") == 0
    page.locator("#btn-del-step").click()
    assert page.locator("#steps li").count() == 1
    assert page.evaluate("window.rgbnwarpEditor.history.present.steps[0].roi[0]") == [100, 60]
