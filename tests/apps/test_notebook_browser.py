"""The editor in a notebook, in a real browser: rgbnwarp.apps.notebook.Editor started from Python, its
page framed by a notebook-like page of another origin, a sketch drawn (or loaded) there and read
back in Python as a Sketch.

The "notebook" is a page served from http://localhost:<port> holding exactly what the notebook
shows (``Editor._repr_html_``: an IPython IFrame of the editor at http://127.0.0.1:<port>), so the
editor's frame-ancestors policy is exercised as in Jupyter. Debian's Chromium, never a download;
skipped without it.
"""

from __future__ import annotations

import http.server
import json
import threading
import time

import numpy as np
import pytest

import _browser
from _browser import BROWSER, draw
from rgbnwarp import sketch as S
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.apps.notebook import Editor

pytestmark = BROWSER


class Notebook:
    """A page at http://localhost:<port> showing the given HTML (a notebook output cell)."""

    def __init__(self, cell_html):
        body = (f"<!doctype html><html><head><title>notebook</title></head><body>"
                f"<h1>In [1]:</h1>{cell_html}</body></html>").encode()

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "text/html; charset=utf-8")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self.server.serve_forever, daemon=True).start()
        self.url = f"http://localhost:{self.server.server_address[1]}/"

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture(scope="module")
def rgbn():
    return render_scene()[0]


@pytest.fixture
def framed(browser, rgbn):
    """(editor, page, frame): the editor started from Python, shown in a notebook page."""
    ed = Editor(rgbn)
    nb = Notebook(ed._repr_html_())
    context = browser.new_context(viewport={"width": 1400, "height": 900})  # CSP enforced
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(nb.url)
    frame = wait_for(lambda: next((f for f in page.frames if f.url.startswith(ed._base)), None))
    wait_for(lambda: frame.evaluate("() => !!(window.rgbnwarpEditor && window.rgbnwarpEditor.session)"))
    yield ed, page, frame
    context.close()
    nb.close()
    ed.close()
    assert errors == [], f"JavaScript errors on the page: {errors}"


def wait_for(predicate, what="the page", tries=600):
    """Poll ``predicate`` (every 0.05 s) until it returns something true; fail after ``tries``."""
    for _ in range(tries):
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"{what} did not get there")


def test_sketch_loaded_in_the_framed_page_comes_back_as_a_sketch(framed, tmp_path):
    ed, page, frame = framed
    want = demo_sketch()
    path = tmp_path / "sketch.json"
    S.save(want, path)
    frame.set_input_files("#sketch-file", str(path))  # the page's "Load" button
    got = wait_for(lambda: (sk := ed.sketch).steps and sk, "the loaded sketch")
    assert isinstance(got, S.Sketch)
    assert got == want  # bit for bit: every coordinate, the skeleton, the fixed point, the strokes


def test_sketch_drawn_in_the_framed_page_comes_back_and_warps(framed, rgbn):
    import rgbnwarp

    ed, page, frame = framed
    cx, cy, r = 140.0, 122.0, 88.0
    a = np.radians(np.linspace(-60, 60, 25))
    moving = np.stack([cx + (r + 3) * np.cos(a), cy + (r + 3) * np.sin(a)], axis=1)
    roi = np.vstack([moving, [[cx - 10, cy + 60], [cx - 20, cy], [cx - 10, cy - 60]], moving[:1]])
    bulge = r + 3 + 30 * np.cos(a * 1.5) ** 2
    target = np.stack([cx + bulge * np.cos(a), cy + bulge * np.sin(a)], axis=1)
    draw(page, "r", roi, frame=frame)
    draw(page, "l", target, frame=frame)
    draw(page, "h", [[160, 100], [170, 106]], frame=frame)
    draw(page, "m", [[100, 150], [90, 120], [100, 90]], frame=frame)
    got = wait_for(lambda: (sk := ed.sketch).light is not None and sk.light.midtone and sk,
                   "the drawn sketch")
    assert len(got.steps) == 1 and len(got.light.highlight) == 1 and len(got.light.midtone) == 1
    step = got.steps[0]
    # the curves are where the mouse went (screen -> image pixels through the page's view)
    scale = frame.evaluate("() => window.rgbnwarpEditor.view.scale")
    tol = 1.0 / scale + 0.5
    assert np.abs(step.roi.min(axis=0) - roi.min(axis=0)).max() <= tol
    assert np.abs(step.roi.max(axis=0) - roi.max(axis=0)).max() <= tol
    assert np.hypot(*(step.target[len(step.target) // 2] - target[len(target) // 2])) <= 6
    # the sketch is the page's own, exactly as it would save it
    saved = frame.evaluate("""async () => {
        const r = await fetch('/api/sketch/current', {headers: {'X-RGBNWarp-Token':
            new URLSearchParams(location.search).get('token')}});
        return (await r.json()).sketch; }""")
    assert got == S.loads(json.dumps(saved))
    res = rgbnwarp.warp(rgbn, got, field_step=4)
    assert res.report["mode"] == "relit" and res.report["steps"][0]["target_pixels"] > 1000
    # undo in the page: the midtone stroke goes, and Python sees it go
    frame.locator("#canvas").focus()
    page.keyboard.press("Control+z")
    back = wait_for(lambda: (sk := ed.sketch).light is not None and not sk.light.midtone and sk,
                    "the undone sketch")
    assert back.steps == got.steps
    assert back.light == S.LightStrokes(got.light.highlight, [], got.light.brush_radius)


def test_rgbnwarp_edit_page_refuses_to_be_framed(browser, rgbn):
    """The command-line editor keeps frame-ancestors 'none': a notebook cannot frame it."""
    from rgbnwarp.apps.server import EditorSession

    session = EditorSession()
    session.open_rgbn(rgbn, "demo")
    ed = _browser.Editor(session, preview=None)
    nb = Notebook(f"<iframe src='{ed.url}' width='100%' height='600'></iframe>")
    context = browser.new_context()
    try:
        page = context.new_page()
        page.goto(nb.url)
        page.wait_for_timeout(1500)  # time for the frame to load, if it were allowed to
        frames = [f for f in page.frames if f is not page.main_frame]
        assert frames and all(
            not f.evaluate("() => !!window.rgbnwarpEditor") for f in frames
        )
    finally:
        context.close()
        nb.close()
        ed.stop()
