"""The editor in Chromium with the keyboard and for assistive technology; and what it says while
nothing is open, while Apply runs, and after an autosave was restored.

Enter and Space activate the focused control (Enter applies only on the canvas); the canvas has a
role and a label; focus is visible; busy and problems are live regions; every text's contrast is
at least 4.5:1 (computed in the browser from the page's own colours); there is a heading. With
nothing open Apply, Save, Export and Estimate are disabled; Apply shows progress, is disabled
while it runs and can be cancelled; the restored-autosave note stays until seen.
Fixtures and drawing helpers are tests/apps/_browser.py's; nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import time

import pytest
from _browser import (
    BROWSER,
    SHOTS,
    Editor,
    demo_session,
    draw,
    draw_demo,
    expose_to_sketch,
    open_page,
    state,
    wait_for_result,
)

pytestmark = BROWSER

CONTRAST = r"""
() => {
  const lin = (v) => { v /= 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; };
  const lum = (c) => 0.2126 * lin(c[0]) + 0.7152 * lin(c[1]) + 0.0722 * lin(c[2]);
  const parse = (s) => {
    const m = /rgba?\(([^)]+)\)/.exec(s);
    if (!m) return null;
    const p = m[1].split(/[\s,\/]+/).filter(Boolean).map(Number);
    return [p[0], p[1], p[2], p.length > 3 ? p[3] : 1];
  };
  const over = (top, under) => [0, 1, 2].map((i) => top[i] * top[3] + under[i] * (1 - top[3])).concat([1]);
  const background = (el) => {
    const chain = [];
    for (let e = el; e; e = e.parentElement) chain.push(e);
    let bg = [255, 255, 255, 1];
    for (const e of chain.reverse()) { const c = parse(getComputedStyle(e).backgroundColor); if (c && c[3] > 0) bg = over(c, bg); }
    return bg;
  };
  const visible = (el) => {
    const st = getComputedStyle(el);
    return el.getClientRects().length > 0 && st.visibility !== "hidden" && st.display !== "none";
  };
  const inactive = (el) => !!el.closest("button:disabled, input:disabled, select:disabled, label:has(input:disabled)");
  const out = [];
  for (const el of document.querySelectorAll("body *")) {
    const text = [...el.childNodes].filter((n) => n.nodeType === 3).map((n) => n.textContent).join("").trim();
    const field = el instanceof HTMLInputElement && ["number", "text"].includes(el.type);
    if ((!text && !field) || !visible(el) || inactive(el) || el.closest("[hidden]")) continue;
    const fg = parse(getComputedStyle(el).color), bg = background(el);
    const c = over(fg, bg);
    const a = lum(c), b = lum(bg);
    out.push({ text: (text || el.id).slice(0, 40), id: el.id, cls: el.className, ratio: (Math.max(a, b) + 0.05) / (Math.min(a, b) + 0.05),
               fg: getComputedStyle(el).color, bg: bg.slice(0, 3).map(Math.round).join(",") });
  }
  return out;
}
"""


def low_contrast(page):
    rows = page.evaluate(CONTRAST)
    assert len(rows) > 30
    return [r for r in rows if r["ratio"] < 4.5]


def test_every_text_has_a_contrast_of_at_least_4_5(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    draw(page, "l", [[20, 20], [40, 30], [60, 20]])  # an error and the hints in the problem list
    page.wait_for_function("() => !window.rgbnwarpEditor.inFlight && window.rgbnwarpEditor.problems.length > 0",
                           timeout=120_000)
    assert low_contrast(page) == []
    page.keyboard.press("Control+z")
    wait_for_result(page, "preview")
    # the banners, the progress line and the warnings too
    page.evaluate("""() => { for (const id of ['#conflict', '#notice', '#apply-progress', '#btn-cancel-apply'])
        document.querySelector(id).hidden = false;
        document.querySelector('#conflict-text').textContent = 'Another tab changed this work.';
        document.querySelector('#notice-text').textContent = 'Restored the unsaved work.';
        document.querySelector('#apply-stage').textContent = 'field: step 1/1 (0.4 s)';
        const ul = document.querySelector('#problems');
        for (const cls of ['warning', 'error', 'hint', 'muted']) { const li = document.createElement('li');
          li.className = cls; li.textContent = cls + ': words'; ul.append(li); } }""")
    assert low_contrast(page) == []
    page.keyboard.press("o")
    page.wait_for_selector("#open-dialog[open]")
    page.evaluate("document.querySelector('#open-error').textContent = 'choose at least the shaded picture'")
    assert low_contrast(page) == []


def test_roles_labels_heading_and_live_regions(page, editor):
    canvas = page.locator("#canvas")
    assert canvas.get_attribute("role") == "application"
    assert "sketch" in canvas.get_attribute("aria-roledescription")
    assert "Delete removes the selected curve" in canvas.get_attribute("aria-label")
    assert canvas.get_attribute("tabindex") == "0"
    assert page.locator("h1").inner_text() == "rgbnwarp editor"
    assert page.locator("#busy").get_attribute("role") == "status"
    assert page.locator("#busy").get_attribute("aria-live") == "polite"
    assert page.locator("#problems").get_attribute("aria-live") == "polite"
    assert page.locator("#tools").get_attribute("role") == "group"
    assert page.locator("#light-widget").get_attribute("aria-label").startswith("new light direction")
    # the live region follows the problems
    expose_to_sketch(page)
    draw(page, "r", [[100, 100], [150, 100], [150, 150], [100, 150], [100, 100]])
    assert "draw the target curve L" in page.locator("#problems").inner_text()


def test_focus_is_visible_on_controls_and_on_the_canvas(page, editor):
    page.locator("body").click(position={"x": 5, "y": 5})
    page.keyboard.press("Tab")
    focused = page.evaluate("""() => { const e = document.activeElement, st = getComputedStyle(e);
        return { tag: e.tagName, visible: e.matches(':focus-visible'), style: st.outlineStyle, width: parseFloat(st.outlineWidth) }; }""")
    assert focused["tag"] == "BUTTON" and focused["visible"]
    assert focused["style"] != "none" and focused["width"] >= 2
    for _ in range(40):  # on to the canvas with Tab
        if page.evaluate("document.activeElement.id") == "canvas":
            break
        page.keyboard.press("Tab")
    ring = page.evaluate("() => { const st = getComputedStyle(document.activeElement); return [st.outlineStyle, parseFloat(st.outlineWidth)]; }")
    assert page.evaluate("document.activeElement.id") == "canvas"
    assert ring[0] != "none" and ring[1] >= 2


def test_enter_and_space_activate_the_focused_control_enter_applies_on_the_canvas(page, editor):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    page.locator("#btn-add-step").focus()
    page.keyboard.press("Enter")  # the button is clicked: a step is added, nothing is applied
    assert len(state(page)["steps"]) == 2
    page.locator("#btn-add-step").focus()
    page.keyboard.press(" ")
    assert len(state(page)["steps"]) == 3
    assert page.evaluate("window.rgbnwarpEditor.applyJob") is None
    page.locator("#btn-del-step").focus()
    page.keyboard.press("Enter")
    page.keyboard.press(" ")
    assert len(state(page)["steps"]) == 1
    curves = page.locator("#show-curves")
    curves.focus()
    page.keyboard.press(" ")
    assert not curves.is_checked()
    page.keyboard.press(" ")
    assert curves.is_checked()
    page.locator("#brush").fill("3")
    page.locator("#brush").press("Enter")  # the value is taken, nothing applied
    page.wait_for_function("() => { const e = window.rgbnwarpEditor; "
                           "return e.history.present.light.brush_radius === Math.round(300 / e.view.scale) / 100; }")
    assert page.evaluate("window.rgbnwarpEditor.applyJob") is None
    # Enter on the canvas applies
    page.locator("#canvas").focus()
    page.keyboard.press("Enter")
    wait_for_result(page, "full")


def test_nothing_open_disables_apply_save_export_and_estimate(blank_page):
    page = blank_page
    page.locator("#btn-open-cancel").click()
    for sel in ("#btn-apply", "#btn-save", "#btn-export", "#btn-export-all", "#btn-estimate", "#btn-load"):
        assert page.locator(sel).is_disabled(), sel
    page.keyboard.press("o")
    page.locator("#btn-demo").click()
    page.wait_for_function("window.rgbnwarpEditor.session !== null", timeout=60_000)
    for sel in ("#btn-apply", "#btn-save", "#btn-export", "#btn-estimate"):
        assert page.locator(sel).is_enabled(), sel
    # the demo has no sketch file: Save says it downloads
    assert page.locator("#btn-save").inner_text() == "Download sketch"


# -- Apply: progress, cancel, disabled while it runs ---------------------------------------------------


@pytest.fixture
def slow_stages(monkeypatch):
    """Every pipeline stage starts 0.25 s late (the server runs in this process): Apply takes a while."""
    from rgbnwarp import warp as pipeline

    real = pipeline.run._Clock.start
    slow = {"on": False}

    def start(self, stage, detail=""):
        if slow["on"]:
            time.sleep(0.25)
        return real(self, stage, detail)

    monkeypatch.setattr(pipeline.run._Clock, "start", start)
    return slow


def test_apply_shows_progress_is_disabled_while_it_runs_and_can_be_cancelled(page, editor, slow_stages):
    expose_to_sketch(page)
    draw_demo(page)
    wait_for_result(page, "preview")
    page.wait_for_function("window.rgbnwarpEditor.drawn === 'result'")
    preview = page.evaluate("window.rgbnwarpEditor.result.id")
    slow_stages["on"] = True
    page.locator("#btn-apply").click()
    page.wait_for_selector("#apply-progress:not([hidden])")
    assert page.locator("#btn-apply").is_disabled()
    assert page.locator("#btn-apply").get_attribute("aria-busy") == "true"
    page.wait_for_function("() => { const j = window.rgbnwarpEditor.applyJob; return j && j.id && j.fraction > 0; }",
                           timeout=60_000)
    stage = page.locator("#apply-stage").inner_text()
    assert "step 1/1" in stage and " s)" in stage
    assert page.locator("#busy").inner_text().startswith("Apply: ")
    page.locator("#btn-apply").click(force=True)  # disabled: a second click starts nothing
    if SHOTS:
        page.screenshot(path=str(SHOTS / "editor-apply-progress.png"))
    page.locator("#btn-cancel-apply").click()
    page.wait_for_function("() => { const j = window.rgbnwarpEditor.applyJob; return j && j.state === 'cancelled'; }",
                           timeout=60_000)
    page.wait_for_selector("#apply-progress", state="hidden")
    assert page.locator("#btn-apply").is_enabled()
    assert page.evaluate("window.rgbnwarpEditor.result.id") == preview  # the canvas keeps the preview
    assert "Apply cancelled" in page.locator("#problems").inner_text()
    slow_stages["on"] = False
    page.locator("#btn-apply").click()
    wait_for_result(page, "full")
    assert page.locator("#apply-progress").is_hidden()


# -- the restored autosave is said until seen ----------------------------------------------------------


def test_the_restored_autosave_note_stays_until_seen(browser, demo_dir, tmp_path):
    from rgbnwarp import sketch as S

    sketch = tmp_path / "mine.json"
    S.save(S.load(demo_dir / "sketch.json"), sketch)
    auto = tmp_path / "mine.autosave.json"
    doc = json.loads(sketch.read_text())
    doc["steps"][0]["target"] = [[p[0], p[1] + 1.0] for p in doc["steps"][0]["target"]]
    auto.write_text(json.dumps(doc))
    t = time.time()
    os.utime(sketch, (t - 100, t - 100))
    session = demo_session(demo_dir, sketch_path=sketch)
    session.load_initial_sketch()
    session.restore_autosave()
    ed = Editor(session)
    try:
        context, page, _ = open_page(browser, ed.url)
        expose_to_sketch(page)
        note = page.locator("#notice")
        assert note.is_visible() and str(auto) in note.inner_text()
        wait_for_result(page, "preview")  # the first preview does not take it away
        page.wait_for_timeout(300)
        assert note.is_visible()
        page.locator("#btn-notice-ok").click()
        assert note.is_hidden()
        page.reload()  # seen in this tab: not again
        page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null")
        assert page.locator("#notice").is_hidden()
        context.close()
    finally:
        ed.stop()
