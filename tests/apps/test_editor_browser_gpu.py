"""The editor's GPU live preview (static/gpu.js, issue 28) in Chromium, against Apply.

Chromium's WebGL2 here is SwiftShader (software, with float render targets). Each test opens a
picture, loads a sketch into the page, waits until the GPU has drawn it (with the server's exact
fill of Γ once the sketch rests), reads the GPU's picture back at a known scale and compares it
with the server's Apply (``EditorSession.compute(kind="full")``, the CLI's ``rgbnwarp warp``)
resampled to that scale: 8-bit sRGB codes over the deformed region (every display pixel that
Λ ∪ Γ of a step touches, and the soft outline's band within ``REACH`` + 1 px beyond each L),
within 2/255 on average and 8/255 at the 99th percentile; the band alone within 1/255 on
average (the hard-edged Λ the GPU drew before the band missed it by 1.6-8 codes). Under a new
light the frame compared is the one after the drag rests, with the new light's cast shadows
(which the server computes then; the live frames before it have none).

These sessions use the ``keep`` depth model (``WarpOptions(depth="keep")``, the paper's rule);
the default ``scale`` model is compared the same way in tests/apps/test_editor_browser_gpu_depth.py.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import _browser
from _browser import BROWSER, Editor, expose_to_sketch

pytestmark = BROWSER

NO_WEBGL2 = """
(() => { const get = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, ...rest) {
    return kind === 'webgl2' ? null : get.call(this, kind, ...rest); }; })();
"""

# the page drew the current sketch on the GPU with everything it waits for (Γ's exact fill)
GPU_DRAWN = """() => { const e = window.rgbnwarpEditor, G = e.gpu, g = G && G.g;
  if (!g || !g.plan || G.busy() || e.drawn !== 'gpu') return false;
  if (g.plan.pageText !== JSON.stringify(window.__toSketch(e.history.present))) return false;
  const st = g.plan.step;
  if (st && st.gamma && !(g.fill && g.fill.text === g.plan.sketchText)) return false;
  const shadow = `${g.plan.sketchText}|${JSON.stringify(g.light)}`;
  return !(g.plan.mode === 'global' && g.plan.unshadow && !(g.shadow && g.shadow.key === shadow)); }"""


GPU_STATE = """() => { const e = window.rgbnwarpEditor, G = e.gpu, g = G && G.g;
  if (!g) return {gpu: !!G};
  const p = g.plan, st = p && p.step;
  return {drawn: e.drawn, busy: G.busy(), inFlight: !!g.inFlight, loading: !!g.loading,
          prefixLoading: !!g.prefixLoading, fillLoading: !!g.fillLoading, visLoading: !!g.visLoading,
          shadowLoading: !!g.shadowLoading, plan: !!p,
          planIsPage: !!p && p.pageText === JSON.stringify(window.__toSketch(e.history.present)),
          gamma: !!(st && st.gamma), fill: !!(g.fill && p && g.fill.text === p.sketchText),
          fillFailures: g.fillFailures || 0, mode: p && p.mode, errors: g.errors.slice(-8)}; }"""


def wait_gpu_drawn(page, timeout=90_000):
    """Wait until the GPU has drawn the page's current sketch (GPU_DRAWN); on a timeout, fail
    with what the page's GPU state says (which of GPU_DRAWN's conditions never held)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(GPU_DRAWN, timeout=timeout)
    except PlaywrightTimeout:
        pytest.fail(f"the GPU preview never drew the current sketch: {page.evaluate(GPU_STATE)}")


def _disc(cx, cy, rx, ry, n=64, a0=0.0):
    t = np.radians(a0 + np.arange(n) * 360.0 / n)
    return np.stack([cx + rx * np.cos(t), cy + ry * np.sin(t)], axis=1)


def _arc(cx, cy, radius, a0, a1, n):
    t = np.radians(np.linspace(a0, a1, n))
    return np.stack([cx + radius * np.cos(t), cy + radius * np.sin(t)], axis=1)


def ball(shape):
    """(cx, cy, r, s) of the demo scene's ball at ``shape``."""
    from rgbnwarp.apps import demo

    h, w = shape
    sy, sx = h / demo.SHAPE[0], w / demo.SHAPE[1]
    s = min(sx, sy)
    return demo._CENTRE[0] * sx, demo._CENTRE[1] * sy, demo._RADIUS * s, s


def sketch_for(kind, shape):
    """The sketches compared: the demo's (a bulge with a skeleton and a fixed arc of Hermite
    samples), a closed L (the whole ball squashed: Γ above and below), a dent on a short arc of a
    large ROI (a long fixed arc: Hermite-heavy, and a Γ), two steps."""
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch

    base = demo_sketch(shape)
    cx, cy, r, s = ball(shape)
    if kind == "demo":
        return base
    if kind == "closed":
        step = S.Step(roi=_disc(cx, cy, r + 3 * s, r + 3 * s), target=_disc(cx, cy, 1.12 * r, 0.84 * r, a0=3.0))
        return S.Sketch([step], base.light)
    if kind == "hermite":
        roi = _disc(cx, cy, r + 3 * s, r + 3 * s, n=96)
        dent = _arc(cx, cy, r + 3 * s, -28, 28, 15)
        k = np.cos(np.radians(np.linspace(-90, 90, 15))) ** 2
        dent = dent - np.outer(0.22 * r * k, [1.0, 0.0])
        return S.Sketch([S.Step(roi=roi, target=dent, fixed="longer")], base.light)
    if kind == "two_steps":
        second = S.Step(roi=_disc(cx - 0.1 * r, cy, 0.45 * r, 0.45 * r, n=48),
                        target=_disc(cx - 0.05 * r, cy - 0.05 * r, 0.5 * r, 0.38 * r, n=48))
        return S.Sketch([base.steps[0], second], base.light)
    raise ValueError(kind)


def glossy(shape):
    """A full RGBN image (albedo and normals everywhere): a glossy sphere on a flat backdrop,
    rendered by the model (the light strokes find its light)."""
    from rgbnwarp.io.image import RGBNImage
    from rgbnwarp.light import Lighting, shade

    h, w = shape
    cx, cy, r = 0.5 * w, 0.5 * h, 0.35 * min(h, w)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (xx - cx) / r, -(yy - cy) / r
    rr = u * u + v * v
    n = np.dstack([u, v, np.sqrt(np.clip(1 - rr, 0, None))])
    n[rr >= 1] = [0, 0, 1]
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    albedo = np.dstack([0.7 - 0.2 * (xx / w), 0.5 + 0.1 * np.sin(xx / 9.0), 0.3 + 0.3 * (yy / h)])
    lighting = Lighting(ambient=[0.1, 0.1, 0.1], direction=[0.5, 0.5, 0.707], intensity=0.8,
                        specular=0.4, shininess=40.0)
    shaded = shade(albedo.astype(np.float32), n.astype(np.float32), lighting)
    return RGBNImage(albedo.astype(np.float32), n.astype(np.float32), shaded), lighting, (cx, cy, r)


def glossy_sketch(lighting, geometry):
    from rgbnwarp import sketch as S

    cx, cy, r = geometry
    hv = lighting.half_vector
    peak = np.array([cx + r * hv[0], cy - r * hv[1]])
    light = S.LightStrokes([np.array([peak - [4, 2], peak + [4, 2]])],
                           [_arc(cx, cy, 0.6 * r, 150, 210, 9), _arc(cx, cy, 0.8 * r, 100, 150, 9)], 3.0)
    big = r + 4
    moving = _arc(cx, cy, big, -60, 60, 31)
    t = np.linspace(0, 1, 15)[1:-1, None]
    mid = np.array([cx - 0.1 * r, cy])
    fixed = (1 - t) ** 2 * moving[-1] + 2 * t * (1 - t) * mid + t ** 2 * moving[0]
    theta = np.radians(np.linspace(-60, 60, 31))
    bulge = big + 0.3 * r * np.cos(theta * 1.5) ** 2
    target = np.stack([cx + bulge * np.cos(theta), cy + bulge * np.sin(theta)], axis=1)
    return S.Sketch([S.Step(roi=np.concatenate([moving, fixed]), target=target)], light)


# -- the page ----------------------------------------------------------------------------------

@pytest.fixture
def gpu_editor():
    """Start an editor on an RGBNImage: ``open(rgbn) -> Editor`` (stopped at the end)."""
    from rgbnwarp.apps.server import EditorSession

    started = []

    def open_(rgbn, depth="keep"):
        from rgbnwarp.warp.options import WarpOptions

        session = EditorSession(options=WarpOptions(depth=depth))
        session.open_rgbn(rgbn, "picture")
        ed = Editor(session, preview="gpu")
        started.append(ed)
        return ed

    yield open_
    for ed in started:
        ed.stop()


def open_page(browser, ed, *, webgl2=True, viewport=(1280, 800)):
    context, page, errors = _browser.open_page(browser, ed.url, viewport=viewport, timeout=120_000,
                                               init_script=None if webgl2 else NO_WEBGL2)
    expose_to_sketch(page)
    page.errors = errors
    return context, page


def load_sketch(page, sk):
    from rgbnwarp import sketch as S

    page.set_input_files("#sketch-file", files=[{"name": "sketch.json", "mimeType": "application/json",
                                                 "buffer": S.dumps(sk).encode()}])


def set_light(page, direction):
    """Drag the light widget to ``direction`` (unit, normal frame), as a user does: the sketch's
    new_light, one step of the history. Returns the direction the page holds (the widget's pixel)."""
    widget = page.locator("#light-widget")
    widget.scroll_into_view_if_needed()
    size = page.evaluate("[document.querySelector('#light-widget').width, document.querySelector('#light-widget').height]")
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    rad = size[0] / 2 - 4

    def point():  # (measured again at each move: the panel's text above it may change meanwhile)
        box = widget.bounding_box()
        return box["x"] + size[0] / 2 + d[0] * rad, box["y"] + size[1] / 2 - d[1] * rad

    page.mouse.move(*point())
    page.mouse.down()
    x, y = point()
    page.mouse.move(x + 0.3, y, steps=2)
    page.mouse.move(*point(), steps=2)
    page.mouse.up()
    page.wait_for_function("d => { const n = window.rgbnwarpEditor.history.present.new_light; "
                           "return !!n && n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0.999; }", arg=list(d))
    held = page.evaluate("window.rgbnwarpEditor.history.present.new_light")
    assert np.dot(held, d) > 0.999
    return held


def gpu_picture(page, shape, scale):
    """The GPU's picture of the current sketch, (round(H s), round(W s), 3) uint8, drawn with the
    view's pixel (0, 0) at the picture's corner: display pixel j covers picture pixels
    [j / s, (j + 1) / s) (a ``cv2.resize`` to that size lines up with it)."""
    wait_gpu_drawn(page)
    h, w = round(shape[0] * scale), round(shape[1] * scale)
    px = page.evaluate("""([s, w, h]) => { const p = window.rgbnwarpEditor.gpu.readPixels({scale: s, tx: 0, ty: 0}, w, h);
        return p ? Array.from(p) : null; }""", [scale, w, h])
    assert px is not None, page.evaluate("window.rgbnwarpEditor.gpu.g.errors")
    return np.asarray(px, np.uint8).reshape(h, w, 4)[:, :, :3], (h, w)


def resampled(a, size):
    h, w = size
    inter = cv2.INTER_AREA if w <= a.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(a, np.float32), (w, h), interpolation=inter)


BAND_MEAN, BAND_P99 = 1.0, 8.0  # 8-bit codes: the soft outline's band beyond the last step's L alone


def assert_band_agrees(stats, *why):
    """The band's own agreement (``compare``'s ``stats``) within BAND_MEAN and BAND_P99."""
    assert stats["band_mean"] <= BAND_MEAN and stats["band_p99"] <= BAND_P99, (*why, stats)


def compare(page, session, shape, scale, light=None, stats=None):
    """(mean, p99, result) of |GPU - Apply| in 8-bit codes over the deformed region: every
    display pixel that Λ ∪ Γ of a step touches, and the soft outline's band beyond each step's
    L (within ``REACH`` + 1 px of it). ``stats`` (a dict), when given, gets the band's own
    ``band_mean``, ``band_p99`` and ``band_pixels`` (the display pixels within that reach of
    the last step's L and outside its Λ)."""
    from rgbnwarp.io.colour import linear_to_srgb8

    gpu, size = gpu_picture(page, shape, scale)
    obj = page.evaluate("window.__toSketch(window.rgbnwarpEditor.history.present)")
    res, _ = session.compute(obj, kind="full", light_direction=light)
    apply = linear_to_srgb8(resampled(res.warp.result, size))
    diff = np.abs(gpu.astype(int) - apply.astype(int)).max(axis=2)
    region, band = deformed_region(session, obj, shape, size)
    assert region.sum() > 1000 and band.sum() > 200
    if stats is not None:
        stats.update(band_mean=float(diff[band].mean()), band_p99=float(np.percentile(diff[band], 99)),
                     band_pixels=int(band.sum()))
    d = diff[region]
    return float(d.mean()), float(np.percentile(d, 99)), res


def deformed_region(session, obj, shape, size):
    """(region, band) at display ``size``: Λ ∪ Γ of every step and the band within ``REACH``
    + 1 px of each step's L; the band beyond the last step's L alone (outside its Λ)."""
    from rgbnwarp import constraints as CV
    from rgbnwarp.compose import REACH

    sk = session.sketch_from_json(obj)
    region = np.zeros(size, bool)
    k = size[1] / shape[1]
    band = None
    for i, step in enumerate(sk.steps):
        cons = CV.build_constraints(step, shape, step_index=i)
        lam = resampled(cons.target_region, size) > 0
        region |= lam | (resampled(cons.uncovered, size) > 0)
        on_l = np.ones(size, np.uint8)  # 0 on the step's L, at display scale
        pts = np.round(cons.curves.target * k).astype(np.int32)
        cv2.polylines(on_l, [pts], bool(cons.curves.closed), 0, 1)
        near = cv2.distanceTransform(on_l, cv2.DIST_L2, 3) <= (REACH + 1.0) * k
        region |= near
        band = near & ~lam
    return region, band


# -- the tests ---------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["demo", "closed", "hermite", "two_steps"])
def test_gpu_preview_equals_apply_at_display_scale(browser, gpu_editor, kind):
    from rgbnwarp.apps.demo import render_scene

    shape = (480, 640)
    rgbn, _ = render_scene(shape)  # albedo and normals on the ball only: a masked picture
    ed = gpu_editor(rgbn)
    context, page = open_page(browser, ed)
    load_sketch(page, sketch_for(kind, shape))
    band = {}
    mean, p99, res = compare(page, ed.session, shape, 1.0, stats=band)
    assert page.evaluate("window.rgbnwarpEditor.result.kind") == "gpu"
    assert res.warp.report["mode"] == "relit"
    if kind in ("closed", "hermite"):
        assert res.warp.report["uncovered_pixels"] > 500  # Γ is filled (the server's fill)
    if kind == "hermite":
        st = res.warp.report["steps"][0]
        assert 3 * st["n_hermite"] > st["n_values"]  # (3 unknowns a Hermite sample)
    assert mean <= 2.0 and p99 <= 8.0, (kind, mean, p99)
    # the soft outline's band alone: the hard-edged Λ the GPU drew before missed it by 1.6-8.0
    # codes on average (p99 6-64), the band drawn misses it by at most 0.3 (docs/editor-gpu.md)
    assert_band_agrees(band, kind)
    assert page.errors == []
    context.close()


def test_gpu_preview_of_a_glossy_scene_under_a_new_light(browser, gpu_editor):
    shape = (320, 400)
    rgbn, lighting, geometry = glossy(shape)
    ed = gpu_editor(rgbn)
    context, page = open_page(browser, ed)
    load_sketch(page, glossy_sketch(lighting, geometry))
    wait_gpu_drawn(page)
    set_light(page, [-0.55, 0.25, 0.80])
    band = {}
    mean, p99, res = compare(page, ed.session, shape, 1.0, stats=band)  # (Apply under the sketch's new_light)
    plan = page.evaluate("window.rgbnwarpEditor.gpu.g.plan")
    assert plan["mode"] == "global" and plan["unshadow"]
    assert res.warp.report["mode"] == "global"
    assert mean <= 2.0 and p99 <= 8.0, (mean, p99)
    assert_band_agrees(band)
    # the light dragged further is relit on the page alone (no plan from the server)
    from rgbnwarp.apps.server.coefficients import plan as server_plan

    sent = page.evaluate("window.rgbnwarpEditor.gpu.g.plan.times.start")
    further = set_light(page, [-0.65, 0.1, 0.75])
    page.wait_for_function("() => window.rgbnwarpEditor.gpu.g.plan.new_lighting[4] < 0.12")
    here = page.evaluate("window.rgbnwarpEditor.gpu.g.plan")
    assert here["times"]["start"] == sent
    there = server_plan(ed.session, page.evaluate("window.__toSketch(window.rgbnwarpEditor.history.present)"),
                        further)
    np.testing.assert_allclose(here["new_lighting"][:13], there["new_lighting"][:13], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(here["carry"], there["carry"], rtol=1e-12)
    assert page.errors == []
    context.close()


def test_gpu_preview_of_a_masked_picture_under_a_new_light(browser, gpu_editor):
    from rgbnwarp.apps.demo import render_scene

    shape = (480, 640)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn)
    context, page = open_page(browser, ed)
    load_sketch(page, sketch_for("demo", shape))
    wait_gpu_drawn(page)
    set_light(page, [0.2, 0.6, 0.77])
    band = {}
    mean, p99, _ = compare(page, ed.session, shape, 1.0, stats=band)
    assert mean <= 2.0 and p99 <= 8.0, (mean, p99)
    assert_band_agrees(band)
    # a light 4 degrees from the estimate: the old light's shadows come out (unshadow), and the
    # interpolation defect is carried under the old light against the unshadowed split's render
    # (gpu.js DEFECT 2), as Apply does: 0.10 codes (0.20-0.26 without it; own mode 0.10)
    d0 = np.array(page.evaluate("window.rgbnwarpEditor.lighting.direction"))
    ax = np.cross(d0, [0.0, 0.0, 1.0])
    ax /= np.linalg.norm(ax)
    t = np.radians(4.0)
    set_light(page, list(np.cos(t) * d0 + np.sin(t) * np.cross(ax, d0)))
    mean, p99, _ = compare(page, ed.session, shape, 1.0, stats=band)
    assert page.evaluate("window.rgbnwarpEditor.gpu.g.plan.unshadow") is True
    assert mean <= 0.15 and p99 <= 2.0, (mean, p99)
    assert_band_agrees(band)
    context.close()


def test_without_webgl2_the_page_keeps_the_server_preview(browser, gpu_editor):
    from rgbnwarp.apps.demo import render_scene

    shape = (240, 320)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn)
    context, page = open_page(browser, ed, webgl2=False)
    assert page.evaluate("window.rgbnwarpEditor.gpu") is None
    assert page.locator("#gpu-picture").count() == 0
    load_sketch(page, sketch_for("demo", shape))
    page.wait_for_function("""() => { const e = window.rgbnwarpEditor; return !e.inFlight && e.result
        && e.result.kind === 'preview' && e.drawn === 'result'; }""", timeout=120_000)
    assert page.errors == []
    context.close()


def test_a_server_preview_answered_after_the_gpu_drew_does_not_replace_it(browser, gpu_editor):
    """A sketch loaded before the GPU's buffers came is previewed by the server; the buffers
    then come and the GPU draws it. The server's answer, held until after that, must not
    replace the GPU's picture: it did, and the page showed the server's reduced preview
    (``drawn == 'result'``) with nothing left to redraw it, the intermittent 300 s GPU_DRAWN
    timeout (a slow server preview of a heavy sketch, racing a quick plan)."""
    from rgbnwarp.apps.demo import render_scene

    shape = (240, 320)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn)
    held = {"buffers": [], "preview": []}
    context = browser.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=True)
    context.route("**/api/gpu/buffers*", lambda route: held["buffers"].append(route))
    context.route("**/api/preview", lambda route: held["preview"].append(route))
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(ed.url)
    page.wait_for_function(_browser.READY, timeout=120_000)
    expose_to_sketch(page)

    def until(what):  # (route handlers run while the page is waited on)
        for _ in range(2400):
            if held[what]:
                return
            page.wait_for_timeout(25)
        pytest.fail(f"the page never asked for /api/{what}")

    until("buffers")
    load_sketch(page, sketch_for("demo", shape))
    until("preview")  # the GPU is not ready: the server previews it
    for route in held["buffers"]:
        route.continue_()
    context.unroute("**/api/gpu/buffers*")
    wait_gpu_drawn(page)
    with page.expect_response("**/api/preview"):
        held["preview"][0].continue_()
    context.unroute("**/api/preview")
    page.wait_for_function("() => !window.rgbnwarpEditor.inFlight")
    page.evaluate("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")
    state = page.evaluate(GPU_STATE)
    assert state["drawn"] == "gpu", state
    assert page.evaluate("window.rgbnwarpEditor.result.kind") == "gpu"
    assert page.evaluate(GPU_DRAWN)
    assert errors == []
    context.close()


@pytest.mark.slow
def test_gpu_preview_equals_apply_at_2560x1920(browser, gpu_editor):
    from rgbnwarp.apps.demo import render_scene

    shape = (1920, 2560)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn)
    context, page = open_page(browser, ed)
    assert page.evaluate("window.rgbnwarpEditor.gpu !== null")
    load_sketch(page, sketch_for("demo", shape))
    band = {}
    mean, p99, _ = compare(page, ed.session, shape, 0.4, stats=band)  # 1024 x 768, as a window shows it
    assert page.evaluate("window.rgbnwarpEditor.gpu.g.buffers.factor") == 2
    assert mean <= 2.0 and p99 <= 8.0, (mean, p99)
    assert_band_agrees(band)
    context.close()
