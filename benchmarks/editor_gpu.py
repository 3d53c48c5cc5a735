"""The editor's live preview on the GPU (static/gpu.js) against the server's reduced preview, in Chromium.

    python benchmarks/editor_gpu.py [--sizes 640x480,2560x1920] [--load 1] [--moves 60]

For each picture size a real editor server (``rgbnwarp.apps.server.latency``'s: its own process, the
demo scene) is driven by Debian's Chromium (its WebGL2 is SwiftShader: the GPU is emulated on the
CPU) in a 1280x800 window, twice in the same run: the page as it is (the GPU preview) and the
page with WebGL2 taken away (``getContext('webgl2')`` answers null, so the page falls back on the
server's 256-px preview). In each:

- **drag**: L's middle handle dragged with the mouse, a move every ``--interval`` ms (as a hand
  does); for each move, the time from the pointer event to the start of the frame after the first
  painted frame that shows it (the page's own ``ed.latencies``, as ``rgbnwarp.apps.server.latency``
  measures), its median and p90, the page's split of it (``ed.breakdown``), and the updates per
  second: distinct pictures painted during the drag over its duration;
- **light**: the light widget dragged the same way (global relighting), updates per second;
- **CPU per update**: the CPU time the server and Chromium's processes used during the drag
  (``/proc``, user + system), over the pictures painted: what a machine's free cores bound the
  updates per second by, whatever else runs on it (the wall times above do not say that).

The GPU page runs twice: as it is (every frame at the displayed resolution) and with
``?gpu_res=auto`` (a drag whose frames take more than 24 ms is drawn at half resolution until it
rests).

The server's session uses the ``keep`` depth model unless ``--depth scale`` (the pipeline's
default) is given; the GPU draws both (until 2026-12-24 a relit step under ``scale`` was the
server's preview).

``--load N`` keeps N cores busy meanwhile (``python -c 'while True: pass'``), as the latency
tool does. Prints one table per size; never asserts. Timings on a shared machine scatter with
the other work on it: compare the two columns of one run, not runs with each other.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from rgbnwarp.apps.server import latency as LT  # noqa: E402

KINDS = ("gpu", "gpu-auto", "server")
NAMES = {"gpu": "GPU preview", "gpu-auto": "GPU, half resolution while slow (?gpu_res=auto)",
         "server": "server preview (no WebGL2)"}

NO_WEBGL2 = """
(() => { const get = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, ...rest) {
    return kind === 'webgl2' ? null : get.call(this, kind, ...rest); }; })();
"""

# a rAF sampler: every frame, what the page shows (its result's identity and the GPU's frames)
SAMPLER = """
() => { const e = window.rgbnwarpEditor; window.__frames = []; let last = null, lastGpu = -1;
  const tick = () => { const g = e.gpu ? e.gpu.g.frames.length : 0;
    if (e.result !== last || g !== lastGpu) { window.__frames.push(performance.now()); last = e.result; lastGpu = g; }
    window.__sampling = requestAnimationFrame(tick); };
  window.__sampling = requestAnimationFrame(tick); }
"""

SETTLED = ("() => { const e = window.rgbnwarpEditor; return e.result && !e.inFlight && !e.dirty "
           "&& e.moves.length === 0 && (!e.gpu || !e.gpu.busy()); }")


def _cpu_seconds(root):
    """CPU seconds (user + system) of the processes under ``root``, by kind: Chromium's GPU
    process (SwiftShader shades there), its renderer, the rest (browser, network, ...)."""
    rows = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as fh:
                    st = fh.read().rsplit(")", 1)[1].split()
                with open(f"/proc/{name}/cmdline", "rb") as fh:
                    args = fh.read().decode(errors="replace")
            except OSError:
                continue
            rows.append((int(name), int(st[1]), (int(st[11]) + int(st[12])) / os.sysconf("SC_CLK_TCK"), args))
    kids = {}
    for pid, ppid, _, _ in rows:
        kids.setdefault(ppid, []).append(pid)
    tree, stack = {root}, [root]
    while stack:
        for c in kids.get(stack.pop(), []):
            tree.add(c)
            stack.append(c)
    out = {"gpu": 0.0, "renderer": 0.0, "other": 0.0}
    for pid, _, cpu, args in rows:
        if pid in tree and "chromium" in args:  # (not the server, the busy loops, the driver)
            kind = "gpu" if "--type=gpu-process" in args else "renderer" if "--type=renderer" in args else "other"
            out[kind] += cpu
    return out


def _median_p90(values):
    v = sorted(values)
    if not v:
        return float("nan"), float("nan")
    return statistics.median(v), v[min(len(v) - 1, int(round(0.9 * (len(v) - 1))))]


def _proc_cpu(pid):
    """CPU seconds of one process (the editor's server)."""
    with open(f"/proc/{pid}/stat") as fh:
        st = fh.read().rsplit(")", 1)[1].split()
    return (int(st[11]) + int(st[12])) / os.sysconf("SC_CLK_TCK")


def _updates(frames, t0, t1):
    n = sum(1 for t in frames if t0 <= t <= t1)
    return n / max((t1 - t0) / 1000.0, 1e-9)


def _run_page(browser, url, sketch_text, kind, args):
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=True)
    gpu = kind != "server"
    if not gpu:
        ctx.add_init_script(NO_WEBGL2)
    page = ctx.new_page()
    page.goto(url + ("&gpu_res=auto" if kind == "gpu-auto" else ""))
    page.wait_for_function("window.rgbnwarpEditor && window.rgbnwarpEditor.session !== null", timeout=600_000)
    has_gpu = page.evaluate("!!window.rgbnwarpEditor.gpu")
    if gpu:
        page.wait_for_function("window.rgbnwarpEditor.gpu.ready()", timeout=600_000)
    page.set_input_files("#sketch-file", files=[{"name": "sketch.json", "mimeType": "application/json",
                                                 "buffer": sketch_text.encode()}])
    page.wait_for_function(SETTLED, timeout=600_000)
    out = {"gpu": has_gpu}
    # -- the drag of L's middle handle
    page.locator("#canvas").focus()
    page.keyboard.press("g")
    x, y = page.evaluate(LT._MID_HANDLE)
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(args.warmup):
        page.mouse.move(x + 0.5 * (k % 40), y)
        time.sleep(args.interval / 1000)
    page.wait_for_function(SETTLED, timeout=600_000)
    page.evaluate("() => { const e = window.rgbnwarpEditor; e.latencies.length = 0; e.breakdown.length = 0; }")
    page.evaluate(SAMPLER)
    t0 = page.evaluate("performance.now()")
    c0, s0 = _cpu_seconds(os.getpid()), _proc_cpu(args.server_pid)
    for k in range(args.moves):
        t = time.perf_counter()
        page.mouse.move(x + 0.5 * ((k + args.warmup) % 40), y)
        time.sleep(max(0.0, args.interval / 1000 - (time.perf_counter() - t)))
    t1 = page.evaluate("performance.now()")
    page.wait_for_function(SETTLED, timeout=600_000)
    c1, s1 = _cpu_seconds(os.getpid()), _proc_cpu(args.server_pid)
    frames = sum(1 for t in page.evaluate("window.__frames.slice()") if t >= t0)
    out["cpu"] = {k: 1000 * (c1[k] - c0[k]) / max(frames, 1) for k in c1}
    out["cpu"]["server"] = 1000 * (s1 - s0) / max(frames, 1)
    page.wait_for_timeout(100)
    out["latency"] = page.evaluate("window.rgbnwarpEditor.latencies.slice()")
    out["breakdown"] = page.evaluate("window.rgbnwarpEditor.breakdown.slice()")
    out["drag_ups"] = _updates(page.evaluate("window.__frames.slice()"), t0, t1)
    page.mouse.up()
    page.wait_for_function(SETTLED, timeout=600_000)
    # -- the light widget (global relighting)
    box = page.locator("#light-widget").bounding_box()
    cx, cy, r = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, 0.35 * box["width"]
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.wait_for_function(SETTLED, timeout=600_000)
    page.evaluate("cancelAnimationFrame(window.__sampling)")
    page.evaluate(SAMPLER)
    t0 = page.evaluate("performance.now()")
    for k in range(args.moves):
        t = time.perf_counter()
        a = 2 * math.pi * k / 40
        page.mouse.move(cx + r * math.cos(a), cy + r * math.sin(a))
        time.sleep(max(0.0, args.interval / 1000 - (time.perf_counter() - t)))
    t1 = page.evaluate("performance.now()")
    out["light_ups"] = _updates(page.evaluate("window.__frames.slice()"), t0, t1)
    page.mouse.up()
    out["errors"] = page.evaluate("window.rgbnwarpEditor.gpu ? window.rgbnwarpEditor.gpu.g.errors.slice() : []")
    out["half"] = page.evaluate("window.rgbnwarpEditor.gpu ? window.rgbnwarpEditor.gpu.g.frames.filter((f) => f.res < 1).length : 0")
    out["gpu_frames"] = page.evaluate("window.rgbnwarpEditor.gpu ? window.rgbnwarpEditor.gpu.g.frames.length : 0")
    ctx.close()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="640x480,2560x1920", help="picture sizes WxH, comma-separated")
    parser.add_argument("--load", type=int, default=1, help="busy cores in the background")
    parser.add_argument("--moves", type=int, default=60, help="timed pointer moves per drag")
    parser.add_argument("--warmup", type=int, default=10, help="untimed first moves")
    parser.add_argument("--interval", type=float, default=16.0, help="ms between pointer moves")
    parser.add_argument("--only", choices=KINDS, default=None, help="measure one of the three")
    parser.add_argument("--json", default=None, help="also write the raw figures to this file")
    parser.add_argument("--depth", choices=("keep", "scale"), default="keep",
                        help="the session's depth model (scale: the pipeline's default); the GPU draws both")
    args = parser.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from rgbnwarp.apps.server.session import DEFAULT_PREVIEW_SIDE

    raw = {}
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.lower().split("x"))
        proc, started = LT._spawn_server((h, w), DEFAULT_PREVIEW_SIDE, args.depth)
        args.server_pid = proc.pid
        url = f"http://127.0.0.1:{started['port']}/?token={started['token']}"
        text = json.dumps(LT._sketches((h, w), 1)[0])
        busy = LT._busy_cores(max(0, args.load))
        loads = [os.getloadavg()[0]]
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=LT.CHROMIUM, args=LT.CHROMIUM_ARGS)
                runs = {}
                for kind in KINDS:
                    if args.only in (None, kind):
                        runs[kind] = _run_page(browser, url, text, kind, args)
                browser.close()
            loads.append(os.getloadavg()[0])
        finally:
            for q in busy:
                q.kill()
                q.wait()
            proc.stdin.close()
            proc.wait(60)
            proc.stdout.close()
        raw[size] = runs
        print(f"\n{w}x{h}, window 1280x800, depth {args.depth}, {args.load} busy core(s), load average "
              f"{min(loads):.1f}-{max(loads):.1f}; ms unless said")
        cols = list(runs)
        print("| figure | " + " | ".join(NAMES[c] for c in cols) + " |")
        print("|---|" + "---|" * len(cols))

        def row(name, fn):
            print(f"| {name} | " + " | ".join(fn(runs[c]) for c in cols) + " |")

        row("pointer -> painted, median (p90)", lambda r: "%.1f (%.1f)" % _median_p90(r["latency"]))
        row("moves timed", lambda r: str(len(r["latency"])))
        row("updates/s while dragging", lambda r: "%.1f" % r["drag_ups"])
        row("light widget updates/s", lambda r: "%.1f" % r["light_ups"])
        row("GPU frames at half resolution", lambda r: f"{r['half']} of {r['gpu_frames']}" if r["gpu"] else "")
        for k, name in (("server", "server"), ("gpu", "Chromium GPU process"), ("renderer", "Chromium renderer"),
                        ("other", "Chromium, other")):
            row(f"CPU ms per update, {name}", lambda r, k=k: "%.1f" % r["cpu"][k])
        row("CPU ms per update, all", lambda r: "%.1f" % sum(r["cpu"].values()))
        names = sorted({k for r in runs.values() for b in r["breakdown"] for k in b if k != "total"})
        for k in names:
            row(f"  {k}", lambda r, k=k: "%.1f" % _median_p90([b[k] for b in r["breakdown"]
                                                               if isinstance(b.get(k), (int, float))])[0]
                if any(isinstance(b.get(k), (int, float)) for b in r["breakdown"]) else "")
        for c in cols:
            if runs[c]["errors"]:
                print(f"({c} errors: {runs[c]['errors']})")
    if args.json:
        Path(args.json).write_text(json.dumps(raw, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
