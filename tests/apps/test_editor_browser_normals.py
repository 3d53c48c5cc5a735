"""The editor's "no normal map: estimate one" panel in a real browser (issue 14).

A photo opened alone (colour-only), the object painted with the silhouette brush,
Estimate: the estimated normals, albedo and mask become the session's RGBN image,
the page keeps its light strokes, and the picture warps and relights.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _browser import (
    BROWSER,
    READY,
    SHOTS,
    Editor,
    demo_curves,
    draw,
    expose_to_sketch,
    mouse_through,
    open_page,
    state,
    to_screen,
    wait_for_result,
)

pytestmark = BROWSER

PAINTED = """() => { const c = window.rgbnwarpNormals.canvas; if (!c) return null;
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    const out = new Uint8Array(c.width * c.height);
    for (let i = 0; i < out.length; i++) out[i] = d[4 * i + 3] > 127 ? 1 : 0;
    return Array.from(out); }"""


@pytest.fixture
def photo_editor(demo_dir, tmp_path):
    """The editor on the demo's shaded picture alone: no normal map."""
    from rgbnwarp.apps.server import EditorSession

    session = EditorSession(sketch_path=tmp_path / "saved.json")
    session.open_files(demo_dir / "input_shaded.png")
    ed = Editor(session)
    yield ed
    ed.stop()


@pytest.fixture
def photo_page(browser, photo_editor):
    context, pg, errors = open_page(browser, photo_editor.url, ready=f"{READY} && window.rgbnwarpNormals")
    expose_to_sketch(pg)
    yield pg
    context.close()
    assert errors == [], f"JavaScript errors on the page: {errors}"


def painted(page, shape):
    return np.asarray(page.evaluate(PAINTED), np.uint8).reshape(shape).astype(bool)


def drag(page, points):
    mouse_through(page, to_screen(page, points))


def click_at(page, point):
    x, y = to_screen(page, [point])[0]
    page.mouse.click(x, y)


def test_silhouette_brush_estimate_then_warp(photo_page, photo_editor, demo_dir):
    from rgbnwarp import io as B
    from rgbnwarp.normals import angular_error

    page, session = photo_page, photo_editor.session
    truth_mask = B.read_mask(demo_dir / "input_mask.png")
    truth_normals, _, _ = B.read_normals(demo_dir / "input_normals.png")
    h, w = truth_mask.shape
    assert "No normal map" in page.locator("#normals-hint").inner_text()
    assert not page.evaluate("window.rgbnwarpEditor.session.has_normals")

    # Estimate before painting says what to do
    page.locator("#btn-estimate").click()
    assert "paint the object with the silhouette brush first" in page.locator("#normals-status").inner_text()

    page.locator("#canvas").focus()
    page.keyboard.press("n")
    assert page.locator("#btn-silhouette").get_attribute("aria-pressed") == "true"
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")

    # the radius is in screen pixels: one dab paints a disc of radius r / zoom picture pixels
    page.locator("#sil-radius").fill("12")
    page.locator("#sil-radius").dispatch_event("change")
    page.locator("#canvas").focus()
    click_at(page, (10, 10))
    area = painted(page, (h, w)).sum()
    assert area == pytest.approx(np.pi * (12 / scale) ** 2, rel=0.25)
    # erase takes it away again
    page.locator('input[name="sil-mode"][value="erase"]').check()
    page.locator("#sil-radius").fill("30")
    page.locator("#sil-radius").dispatch_event("change")
    page.locator("#canvas").focus()
    click_at(page, (10, 10))
    assert painted(page, (h, w)).sum() == 0
    page.locator('input[name="sil-mode"][value="paint"]').check()

    # paint the object: rows across its disc with a brush of about 8 picture pixels
    radius_px = 8.0
    page.locator("#sil-radius").fill(str(round(radius_px * scale)))
    page.locator("#sil-radius").dispatch_event("change")
    page.locator("#canvas").focus()
    rows, cols = np.nonzero(truth_mask)
    cy, cx = rows.mean(), cols.mean()
    R = np.sqrt(truth_mask.sum() / np.pi)
    inner = R - radius_px
    for y in np.arange(cy - inner, cy + inner + 1, 6.0):
        half = np.sqrt(max(inner**2 - (y - cy) ** 2, 0.0))
        drag(page, [(cx - half, y), (cx, y), (cx + half, y)])
    # and its outline
    t = np.linspace(0, 2 * np.pi, 90)
    drag(page, np.stack([cx + inner * np.cos(t), cy + inner * np.sin(t)], 1))
    mask = painted(page, (h, w))
    iou = (mask & truth_mask).sum() / (mask | truth_mask).sum()
    assert iou > 0.92, iou
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor_silhouette.png"))

    # light strokes (they hand the pointer back to the sketch tools), then Estimate
    step, light = demo_curves()
    draw(page, "h", light.highlight[0])
    for stroke in light.midtone:
        draw(page, "m", stroke)
    assert page.locator("#btn-silhouette").get_attribute("aria-pressed") == "false"
    page.locator("#btn-estimate").click()
    page.wait_for_function("window.rgbnwarpEditor.session.has_normals && !window.rgbnwarpNormals.busy",
                           timeout=120_000)
    assert "estimated from" in page.locator("#normals-status").inner_text()
    report = page.evaluate("window.rgbnwarpNormals.report")
    assert report["light_source"] == "strokes" and report["refinement"]["ran"]

    # the server's RGBN image: the painted mask, normals near the true ones
    rgbn = session.rgbn
    assert rgbn.has_normals and "estimated normals" in session.name
    np.testing.assert_array_equal(rgbn.mask, mask)
    inside = cv2.erode(truth_mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert angular_error(rgbn.normals, truth_normals, inside).mean() < 10.0
    # the page kept its light strokes
    s = state(page)
    assert len(s["light"]["midtone"]) == len(light.midtone) and len(s["light"]["highlight"]) == 1

    # and it warps and relights like a picture opened with its normal map
    draw(page, "r", np.vstack([step.roi, step.roi[:1]]))
    draw(page, "l", step.target)
    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    assert page.evaluate("window.rgbnwarpEditor.result.report.mode") == "relit"
    page.locator('#views input[value="warped_normals"]').check()
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'warped_normals'", timeout=60_000)
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor_normals.png"))


def test_estimate_errors_reach_the_panel(photo_page):
    page = photo_page
    page.locator("#canvas").focus()
    page.keyboard.press("n")
    page.locator("#sil-radius").fill("6")
    page.locator("#sil-radius").dispatch_event("change")
    page.locator("#canvas").focus()
    # a single dab far too small to be an object: the estimator's one-line error is shown
    click_at(page, (5, 5))
    page.evaluate("""() => { const n = window.rgbnwarpNormals, g = n.canvas.getContext('2d');
        g.clearRect(0, 0, n.canvas.width, n.canvas.height); g.fillStyle = 'rgb(60,220,255)'; g.fillRect(3, 3, 3, 3); }""")
    page.locator("#btn-estimate").click()
    page.wait_for_function("!window.rgbnwarpNormals.busy && document.querySelector('#normals-status').textContent")
    text = page.locator("#normals-status").inner_text()
    assert "mask: holds only 9 pixels" in text
    assert page.locator("#normals-status").get_attribute("class").startswith("error")
    assert not page.evaluate("window.rgbnwarpEditor.session.has_normals")


def test_after_estimate_the_normals_view_shows_the_estimated_normals(photo_page, photo_editor, demo_dir):
    """Right after Estimate (nothing drawn, no light strokes) "normals" in View shows them."""
    from rgbnwarp import io as B

    page, session = photo_page, photo_editor.session
    truth_mask = B.read_mask(demo_dir / "input_mask.png")
    rows, cols = np.nonzero(truth_mask)
    cy, cx = rows.mean(), cols.mean()
    R = np.sqrt(truth_mask.sum() / np.pi)
    scale = page.evaluate("window.rgbnwarpEditor.view.scale")
    page.locator("#canvas").focus()
    page.keyboard.press("n")
    page.locator("#sil-radius").fill(str(round(10 * scale)))
    page.locator("#sil-radius").dispatch_event("change")
    page.locator("#canvas").focus()
    inner = R - 10
    for y in np.arange(cy - inner, cy + inner + 1, 8.0):
        half = np.sqrt(max(inner**2 - (y - cy) ** 2, 0.0))
        drag(page, [(cx - half, y), (cx + half, y)])
    page.locator("#btn-estimate").click()
    page.wait_for_function("window.rgbnwarpEditor.session.has_normals && !window.rgbnwarpNormals.busy",
                           timeout=120_000)
    status = page.locator("#normals-status").inner_text()
    assert '"normals" in View shows them' in status
    page.locator('#views input[value="warped_normals"]').check()
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'input normals'", timeout=60_000)
    assert page.locator("#view-source").inner_text() == "input normals: nothing to warp yet"
    # the canvas shows the estimated normals' colours, (n + 1) / 2, where the object is
    page.wait_for_timeout(200)
    shot = cv2.cvtColor(cv2.imdecode(np.frombuffer(page.locator("#picture").screenshot(), np.uint8),
                                     cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    v = page.evaluate("window.rgbnwarpEditor.view")
    dpr = shot.shape[1] / page.locator("#picture").bounding_box()["width"]
    n = session.rgbn.normals
    for dx, dy in ((0, 0), (0.5, 0), (-0.5, 0.2), (0.1, -0.5)):
        x, y = int(round(cx + dx * inner)), int(round(cy + dy * inner))
        sx = int((v["tx"] + (x + 0.5) * v["scale"]) * dpr)
        sy = int((v["ty"] + (y + 0.5) * v["scale"]) * dpr)
        want = np.rint((np.clip(n[y, x], -1, 1) + 1) * 127.5)
        np.testing.assert_allclose(shot[sy, sx].astype(float), want, atol=12)
    # the albedo view shows the estimated albedo, the original view the photo
    page.locator('#views input[value="warped_albedo"]').check()
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'input albedo'", timeout=60_000)
    page.locator('#views input[value="original"]').check()
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'original'")
