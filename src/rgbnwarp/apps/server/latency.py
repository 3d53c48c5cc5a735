"""Measure the editor's live-preview round trip: ``python -m rgbnwarp.apps.server.latency``.

A real server (uvicorn, in a thread, on a free loopback port) holds the demo
scene rendered at SIZE x SIZE (default 512 x 512). Each request is the one the
page sends while L is being drawn: the whole sketch with the target curve moved
a little further out every time (so nothing is served from a cache). Timed from
sending the request to having the whole answer (JSON with the preview PNG):

- ``http``: from a Python client over one keep-alive connection (with the
  server's CPU time for each request: on a loaded machine the wall times also
  hold the waits for a core, the CPU time does not);
- ``browser`` (``--browser``): from a page in Debian's Chromium, with the
  editor's own request and decoding code (``static/net.js``: fetch, the binary
  frame of JSON and RGBA pixels, an ImageBitmap of them);
- ``pointer -> painted frame`` (``--browser``): the editor page itself, L's
  middle handle dragged with the mouse (a move every ``--interval`` ms, as a
  hand does); for each pointer event, the time from the event to the start of
  the frame after the first painted frame whose preview includes it (the page
  keeps these times, ``window.rgbnwarpEditor.latencies``). This is what a user
  sees, with the one-request-in-flight queueing included. The rows below it split
  that time (medians of each part, so they need not add up): ``dispatch`` (event to
  the page's handler), ``queue`` (waiting for the preview in flight), ``request``
  (until the answer's headers: ``up`` to the server's handler, ``server_wall`` there,
  ``server`` of it in the session's computation, using ``server_cpu`` of CPU time,
  ``down`` back), ``body``, ``decode`` (JSON and bitmap), ``handle`` (the page's
  panels), ``to_draw`` (until the frame that draws it), ``paint`` (until the next
  frame starts).

The server runs in a process of its own, as ``rgbnwarp edit`` does: the
clients (the Python one, Playwright's driver) never share its interpreter.

``--load N`` (default 1) keeps N CPU cores busy (plain Python loops in other
processes) during the whole run, so that the figure holds on a machine that is
doing something else too. ``--width``/``--height`` give other picture sizes
(e.g. ``--width 6000 --height 4000``: 24 Mpx; the preview works on a reduced
copy). The first requests (compiling the kernels) are not counted. Prints one
table.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import statistics
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import cv2
import uvicorn
from playwright.sync_api import sync_playwright
from . import bind, create_app, server_config
from .session import DEFAULT_PREVIEW_SIDE, EditorSession, PREVIEW_FIELD_STEP
from ..demo import demo_sketch, render_scene
from ... import sketch as S
from ...io.image import RGBNImage
from ...warp.options import WarpOptions

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _scene(shape, max_rendered=2_000_000):
    """The demo scene at ``shape``; past ``max_rendered`` pixels it is rendered smaller and
    enlarged (float32, bilinear; normals renormalised), which keeps a 24 Mpx run near 2 GB."""
    h, w = shape
    if h * w <= max_rendered:
        return render_scene(shape)[0]
    f = (max_rendered / (h * w)) ** 0.5
    small = render_scene((max(8, round(h * f)), max(8, round(w * f))))[0]

    def up(a, inter=cv2.INTER_LINEAR):
        return cv2.resize(np.ascontiguousarray(a, dtype=np.float32), (w, h), interpolation=inter)

    normals = up(small.normals)
    mask = up(small.mask.astype(np.float32), cv2.INTER_NEAREST) > 0.5
    norm = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.where(mask[..., None], normals / np.maximum(norm, 1e-6), 0.0).astype(np.float32)
    return RGBNImage(up(small.albedo), normals, up(small.shaded), mask=mask, encoding=small.encoding)


def _sketches(shape, n):
    """``n`` demo sketches for a scene of ``shape`` (h, w), L bulging a little more each time."""
    base = demo_sketch(shape)
    step = base.steps[0]
    centre = step.roi.mean(axis=0)
    out = []
    for k in range(n):
        grow = 1.0 + 0.002 * (k % 25)
        target = centre + (step.target - centre) * grow
        st = S.Step(step.roi, target, step.skeletons, step.split_points, "auto")
        out.append(json.loads(S.dumps(S.Sketch([st], base.light))))
    return out


def _serve(shape, side, depth=None):
    """The child process: open the demo scene, serve it, print ``{port, token, preview}`` as one
    line and serve until stdin closes (the parent went away). ``depth``: the session's depth
    model (default the pipeline's)."""
    session = EditorSession(preview_side=side,
                            options=WarpOptions(depth=depth) if depth else None)
    session.open_rgbn(_scene(shape), f"demo {shape[1]}x{shape[0]}")
    server, thread, sock, token = _start(session)
    sh, sw = session.small.shape
    print(json.dumps({"port": sock.getsockname()[1], "token": token, "preview": [sw, sh]}), flush=True)
    sys.stdin.read()
    server.should_exit = True
    thread.join(20)
    sock.close()
    session.close()


def _spawn_server(shape, side, depth=None):
    proc = subprocess.Popen([sys.executable, "-m", "rgbnwarp.apps.server.latency", "--serve",
                             f"{shape[1]}x{shape[0]}", "--preview-size", str(side)]
                            + (["--depth", depth] if depth else []),
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line:
        proc.wait()
        proc.stdin.close()
        proc.stdout.close()
        raise SystemExit("the editor server of the measurement did not start (see above)")
    return proc, json.loads(line)


def _start(session):
    app = create_app(session)
    sock = bind("127.0.0.1", 0)
    server = uvicorn.Server(server_config(app))  # as rgbnwarp edit serves
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    return server, thread, sock, app.state.token


def _http_times(port, token, sketches, warmup):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
    rtt, server_ms, server_cpu = [], [], []
    for i, sk in enumerate(sketches):
        body = json.dumps({"sketch": sk, "view": "result", "image_format": "raw"})  # as the page asks
        t0 = time.perf_counter()
        conn.request("POST", "/api/preview", body=body,
                     headers={"Content-Type": "application/json", "X-RGBNWarp-Token": token})
        resp = conn.getresponse()
        data = resp.read()
        t1 = time.perf_counter()
        if resp.status != 200:
            raise SystemExit(f"preview failed ({resp.status}): {data[:300]!r}")
        if i >= warmup:
            (n,) = struct.unpack("<I", data[:4])
            report = json.loads(data[4:4 + n])["report"]
            rtt.append(1000 * (t1 - t0))
            server_ms.append(report["server_ms"])
            server_cpu.append(report["server_cpu_ms"])
    conn.close()
    return rtt, server_ms, server_cpu


_BROWSER_LOOP = """
async ([sketches, warmup]) => {
  const net = await import('/static/net.js');  // the page's own request and decoding code
  const rtt = [], server = [];
  for (let i = 0; i < sketches.length; i++) {
    const t0 = performance.now();
    const r = await net.api('/api/preview', { method: 'POST', json: { sketch: sketches[i], view: 'result', image_format: 'raw' } });
    const { data } = await net.readFrame(r);
    if (i >= warmup) { rtt.push(performance.now() - t0); server.push(data.report.server_ms); }
  }
  return [rtt, server];
}
"""


_MID_HANDLE = """
async () => {
  const M = await import('/static/model.js');
  const e = window.rgbnwarpEditor, step = e.history.present.steps[0];
  const on = M.handles(step, 60 / e.view.scale).filter((h) => h.kind === 'target' && !h.end);
  const p = on[Math.floor(on.length / 2)].point, r = document.querySelector('#canvas').getBoundingClientRect();
  return [r.left + e.view.tx + (p[0] + 0.5) * e.view.scale, r.top + e.view.ty + (p[1] + 0.5) * e.view.scale];
}
"""


def _browser_times(url, sketches, warmup, moves, interval_ms, sketch_text):
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        # bypass_csp: Playwright's waits evaluate strings; the page itself never does
        page = browser.new_page(viewport={"width": 1360, "height": 820}, bypass_csp=True)
        page.goto(url)
        page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null", timeout=600_000)
        rtt, server_ms = page.evaluate(_BROWSER_LOOP, [sketches, warmup])
        # the editor page itself: load the sketch, drag L's middle handle with the mouse
        page.set_input_files("#sketch-file", files=[{"name": "sketch.json", "mimeType": "application/json",
                                                     "buffer": sketch_text.encode()}])
        page.wait_for_function("() => { const e = window.rgbnwarpEditor; return e.history.present.steps[0].target "
                               "&& e.result && !e.inFlight; }", timeout=600_000)
        page.locator("#canvas").focus()
        page.keyboard.press("g")
        x, y = page.evaluate(_MID_HANDLE)
        page.mouse.move(x, y)
        page.mouse.down()
        for k in range(warmup + moves):
            t = time.perf_counter()
            page.mouse.move(x + 0.5 * (k % 40), y)  # out and back, half a screen pixel per move
            time.sleep(max(0.0, interval_ms / 1000 - (time.perf_counter() - t)))
        page.wait_for_function("() => { const e = window.rgbnwarpEditor; return !e.inFlight && !e.dirty "
                               "&& e.moves.length === 0; }", timeout=600_000)
        page.wait_for_timeout(100)
        painted = page.evaluate("window.rgbnwarpEditor.latencies.slice()")
        split = page.evaluate("window.rgbnwarpEditor.breakdown.slice()")
        page.mouse.up()
        browser.close()
    return rtt, server_ms, painted[warmup:], split[warmup:]


_PHASES = ("dispatch", "queue", "request", "up", "server_wall", "server", "server_cpu", "down", "body",
           "decode", "handle", "to_draw", "paint")
"""The page's split of a move's latency (``phases`` in static/main.js), in the order they happen;
``server`` is the part of ``request`` the server computed."""


def _busy_cores(n):
    """``n`` processes that keep one core busy each (the background load)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _row(name, values):
    v = sorted(values)
    p90 = v[min(len(v) - 1, int(round(0.9 * (len(v) - 1))))]
    return f"| {name:<22} | {statistics.median(v):8.1f} | {p90:8.1f} | {v[-1]:8.1f} | {len(v):5d} |"


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m rgbnwarp.apps.server.latency", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=512, help="side of the square demo scene (pixels)")
    parser.add_argument("--width", type=int, default=None, help="width of the scene (default: --size)")
    parser.add_argument("--height", type=int, default=None, help="height of the scene (default: --size)")
    parser.add_argument("--load", type=int, default=1, help="busy cores in the background during the run")
    parser.add_argument("--moves", type=int, default=60, help="timed pointer moves (--browser)")
    parser.add_argument("--interval", type=float, default=16.0, help="ms between pointer moves (--browser)")
    parser.add_argument("--repeat", type=int, default=30, help="timed requests per client")
    parser.add_argument("--warmup", type=int, default=3, help="untimed first requests")
    parser.add_argument("--preview-size", type=int, default=None,
                        help="longer side of the preview picture (default: the editor's)")
    parser.add_argument("--browser", action="store_true", help="also time from Chromium (Playwright)")
    parser.add_argument("--serve", metavar="WxH", help=argparse.SUPPRESS)  # the server's own process
    parser.add_argument("--depth", choices=("keep", "scale"), default=None, help=argparse.SUPPRESS)  # (its depth model)
    args = parser.parse_args(argv)

    side = args.preview_size or DEFAULT_PREVIEW_SIDE
    if args.serve:
        w, h = (int(v) for v in args.serve.split("x"))
        _serve((h, w), side, args.depth)
        return 0
    shape = (args.height or args.size, args.width or args.size)
    if args.browser and not Path(CHROMIUM).exists():
        raise SystemExit(f"--browser needs Debian's Chromium at {CHROMIUM}")
    proc, started = _spawn_server(shape, side)
    port, token = started["port"], started["token"]
    busy = _busy_cores(max(0, args.load))
    n = args.warmup + args.repeat
    loads = [os.getloadavg()[0]]
    try:
        rows = []
        rtt, srv, cpu = _http_times(port, token, _sketches(shape, n), args.warmup)
        rows += [_row("http round trip", rtt), _row("  of which server", srv), _row("  server CPU time", cpu)]
        if args.browser:
            text = json.dumps(_sketches(shape, 1)[0])
            S.loads(text)
            rtt, srv, painted, split = _browser_times(f"http://127.0.0.1:{port}/?token={token}",
                                                      _sketches(shape, n), args.warmup, args.moves,
                                                      args.interval, text)
            rows += [_row("browser round trip", rtt), _row("  of which server", srv),
                     _row("pointer -> painted frame", painted)]
            for name in _PHASES:
                values = [b[name] for b in split if isinstance(b.get(name), (int, float))]
                if values:
                    rows.append(_row(f"  {name}", values))
        loads.append(os.getloadavg()[0])
    finally:
        for p in busy:
            p.kill()
            p.wait()
        proc.stdin.close()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    sw, sh = started["preview"]
    print(f"preview latency, demo scene {shape[1]}x{shape[0]}, preview picture {sw}x{sh}, "
          f"field step {PREVIEW_FIELD_STEP}, {args.load} busy core(s) in the background, "
          f"load average {min(loads):.1f}-{max(loads):.1f} (ms)")
    print("| client                 |   median |      p90 |      max | count |")
    print("|------------------------|----------|----------|----------|-------|")
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
