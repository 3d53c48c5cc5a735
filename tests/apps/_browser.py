"""What the browser tests share: Debian's Chromium driven by Playwright, an editor server in a
thread, the page they open on it, and helpers that draw on the canvas as a hand does.

No browser is ever downloaded: the tests skip when /usr/bin/chromium is absent (install it
with ``apt-get install chromium``; ``.ci/run`` does). The fixtures here are every browser test
module's through tests/apps/conftest.py; the helpers are imported by name
(``from _browser import draw, state``).
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# Set RGBNWARP_SCREENSHOTS to a folder (e.g. docs/) to keep screenshots of the editor.
SHOTS = Path(os.environ["RGBNWARP_SCREENSHOTS"]) if os.environ.get("RGBNWARP_SCREENSHOTS") else None

#: The marks of every browser test module (``pytestmark = BROWSER``).
BROWSER = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium "
                       "(apt-get install chromium); no browser is downloaded"),
]

#: The editor page has started and holds a session.
READY = "window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null"

#: The page's sketch as the file it would save (after :func:`expose_to_sketch`).
CURRENT = "JSON.stringify(window.__toSketch(window.rgbnwarpEditor.history.present))"


# -- fixtures (conftest.py makes them every browser test module's) ---------------------------


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    """The demo's files (``rgbnwarp demo --out DIR``): input buffers, its sketch, its outputs."""
    from rgbnwarp.apps.demo import run_demo

    out = tmp_path_factory.mktemp("demo")
    run_demo(out)
    return out


class Editor:
    """A running editor server (in a thread) and its URL; the page's live preview is the
    server's (``preview="server"``, what most tests check) or the GPU's (``preview="gpu"``:
    tests/apps/test_editor_browser_gpu.py), or the page's own choice (None: no preview
    parameter in the URL)."""

    def __init__(self, session, preview="server"):
        import uvicorn

        from rgbnwarp.apps.server import bind, create_app

        self.session = session
        self.app = create_app(session)
        self.sock = bind("127.0.0.1", 0)
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        while not self.server.started:
            time.sleep(0.02)
        self.base = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.url = f"{self.base}/?token={self.app.state.token}" + ("&preview=server" if preview == "server" else "")

    def stop(self):
        self.server.should_exit = True
        self.thread.join(20)
        self.sock.close()
        self.session.close()


def demo_session(demo_dir, **options):
    """An EditorSession opened on the demo's input buffers (``options``: EditorSession's)."""
    from rgbnwarp.apps.server import EditorSession

    session = EditorSession(**options)
    session.open_files(demo_dir / "input_shaded.png", demo_dir / "input_albedo.png",
                       demo_dir / "input_normals.png", demo_dir / "input_mask.png")
    return session


@pytest.fixture
def editor(demo_dir, tmp_path):
    """The editor opened on the demo's input buffers, saving its sketch to tmp_path/saved.json."""
    ed = Editor(demo_session(demo_dir, sketch_path=tmp_path / "saved.json"))
    yield ed
    ed.stop()


def open_page(browser, url, *, viewport=(1360, 820), ready=READY, timeout=None, init_script=None,
              **options):
    """``(context, page, errors)``: a new browser context (``options``: ``new_context``'s) with
    a page at ``url``, once the JavaScript expression ``ready`` holds (None: not waited for);
    ``errors`` collects the page's uncaught JavaScript errors. Content-security policy is
    bypassed: Playwright evaluates strings; the page never does."""
    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]},
                                  bypass_csp=True, **options)
    if init_script is not None:
        context.add_init_script(init_script)
    pg = context.new_page()
    errors = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(url)
    if ready is not None:
        pg.wait_for_function(ready, timeout=timeout)
    return context, pg, errors


@pytest.fixture
def page(browser, editor):
    context, pg, errors = open_page(browser, editor.url, accept_downloads=True)
    yield pg
    context.close()
    assert errors == [], f"JavaScript errors on the page: {errors}"


@pytest.fixture
def blank_page(browser):
    """A page on an editor started with nothing open (it shows the Open dialog)."""
    from rgbnwarp.apps.server import EditorSession

    ed = Editor(EditorSession())
    context, pg, _ = open_page(browser, ed.url, viewport=(1200, 800), ready=None)
    pg.wait_for_selector("#open-dialog[open]")
    yield pg
    context.close()
    ed.stop()


# -- drawing helpers ----------------------------------------------------------------------------


def to_screen(page, points):
    """Image pixel (x, y) -> page coordinates, through the editor's own view transform
    (``page``: the page, or a frame holding the editor: its coordinates are the page's)."""
    box = page.locator("#canvas").bounding_box()
    v = page.evaluate("window.rgbnwarpEditor.view")
    pts = np.asarray(points, dtype=float)
    return np.stack([box["x"] + v["tx"] + (pts[:, 0] + 0.5) * v["scale"],
                     box["y"] + v["ty"] + (pts[:, 1] + 0.5) * v["scale"]], axis=1)


def mouse_through(page, pts):
    """Press the mouse at page point ``pts[0]``, move it through the others, release."""
    page.mouse.move(*pts[0])
    page.mouse.down()
    for p in pts[1:]:
        page.mouse.move(*p)
    page.mouse.up()


def draw(page, tool_key, points, spacing=6.0, *, frame=None):
    """Press the tool's key and drag the mouse through ``points`` (image pixels) on the editor
    of ``page`` (or of ``frame``, a frame of ``page`` holding it), one mouse event every
    ``spacing`` screen px along each segment (every point of ``points`` is one: the curve drawn
    is the polyline itself). Chromium delivers one move a frame (17-35 ms each here): 6 px, a
    hand at 360 px/s, draws the demo in half the time 3 px took."""
    editor = page if frame is None else frame
    editor.locator("#canvas").focus()
    page.keyboard.press(tool_key)
    pts = to_screen(editor, points)
    # resample so that consecutive mouse events are a few screen pixels apart, like a hand
    dense = [pts[0]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.hypot(*(b - a)) / spacing))
        dense += [a + (b - a) * k / n for k in range(1, n + 1)]
    mouse_through(page, dense)


def drag_light_widget(page, fx, fy):
    """Drag the light widget from its centre to the fraction (fx, fy) of its box."""
    box = page.locator("#light-widget").bounding_box()
    page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * fx, box["y"] + box["height"] * fy, steps=4)
    page.mouse.up()


def state(page):
    return page.evaluate("window.rgbnwarpEditor.history.present")


def wait_for_result(page, kind):
    """Wait until the page shows a result of ``kind`` computed from the current sketch."""
    page.wait_for_function(
        """kind => { const e = window.rgbnwarpEditor;
             return !e.inFlight && e.result && e.result.kind === kind &&
                    e.result.sketchText === JSON.stringify(window.__toSketch(e.history.present)); }""",
        arg=kind, timeout=120_000)


def expose_to_sketch(page):
    page.evaluate("import('/static/model.js').then(m => { window.__toSketch = m.toSketch; })")
    page.wait_for_function("typeof window.__toSketch === 'function'")


def fetch_view(page, view):
    """PNG bytes of one view of the page's current result, fetched by the page itself."""
    return bytes(page.evaluate("""async view => { const e = window.rgbnwarpEditor;
        const token = new URLSearchParams(location.search).get('token');
        const r = await fetch(`/api/view/${e.result.id}/${view}.png`, {headers: {'X-RGBNWarp-Token': token}});
        return Array.from(new Uint8Array(await r.arrayBuffer())); }""", view))


def decode(data):
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def polygon_mask(shape, *polylines):
    mask = np.zeros(shape, np.uint8)
    for pl in polylines:
        cv2.fillPoly(mask, [np.rint(np.asarray(pl) * 16).astype(np.int32)], 1, shift=4)
    return mask.astype(bool)


def distance_to_loop(p, loop):
    """Distance from point ``p`` (2,) to the closed polyline ``loop`` ((N, 2))."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-12), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


def demo_curves():
    from rgbnwarp.apps.demo import demo_sketch

    sk = demo_sketch()
    return sk.steps[0], sk.light


def draw_demo(page, *, target=True, light=True):
    """Draw the demo sketch's ROI (closed by hand), L and light strokes with the mouse."""
    step, strokes = demo_curves()
    draw(page, "r", np.vstack([step.roi, step.roi[:1]]))
    if target:
        draw(page, "l", step.target)
    if light:
        draw(page, "h", strokes.highlight[0])
        for stroke in strokes.midtone:
            draw(page, "m", stroke)
    return step, strokes
