"""First-run (cold kernel cache) and warm times of the commands a new user runs first.

    python benchmarks/cold_start.py [--repeat 3] [--cases version,help,demo,...] [--data DIR]

Each case runs in a fresh process (``benchmarks/_cold_child.py``) with ``NUMBA_CACHE_DIR`` set
to a new empty folder ("cold": every kernel the command needs is compiled, as on a fresh
install), then again with the folder the cold run filled ("warm": the kernels are loaded from
Numba's on-disk cache). Wall and CPU seconds (user + system of the child) are medians of
``--repeat`` such pairs; on a shared machine the CPU seconds are the steadier figure ("command":
the command's own process, "helper": the compile helper rgbnwarp._shared.compiling.prepare started
beside it; their sum is the "CPU s" column). With ``NUMBA_CACHE_DIR`` set Numba reads and
writes that folder only, never the package's ``__pycache__``: a cold run compiles everything
whatever the checkout's own cache holds. The second
table lists what was compiled (outermost compiles: a kernel calling another non-inlined kernel
includes that one's compile), one row per kernel with the number of type specialisations.

Cases: ``version`` (``rgbnwarp --version``), ``help`` (``rgbnwarp --help``), ``demo``
(``rgbnwarp demo``), ``warp`` (``rgbnwarp warp`` on the demo's input files), ``capture``
(``rgbnwarp capture`` on DiLiGenT's cat, 96 photos), ``light`` (a global light change from
Python: ``rgbnwarp.warp(scene, Sketch([], strokes), light=(150, 40))`` on the demo scene, the
light estimated from its strokes), ``edit`` (``rgbnwarp edit --demo``: from the start of the
process to the answer of the first ``/api/preview``). ``warp-16`` is ``rgbnwarp warp FOLDER`` on
the demo scene written as 16-bit PNGs (a capture folder's depth); ``warp-large`` and
``warp-global-large`` run ``warp`` (without and with ``--light 150,40``) on the demo scene
rendered at 1280x960 (``render_scene((960, 1280))`` and its sketch scaled with it), the shaded
photo and the normals 16-bit, the albedo 8-bit, so that the parallel kernels of a real photo and
both depths' codecs are compiled. ``--keep`` leaves the cache folders.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import format_table  # noqa: E402

CHILD = str(HERE / "_cold_child.py")

LIGHT_CODE = """
import rgbnwarp
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.sketch import Sketch
scene, _ = render_scene()
res = rgbnwarp.warp(scene, Sketch([], demo_sketch().light), light=(150.0, 40.0))
assert res.result.shape == scene.shaded.shape
"""

CASES = ("version", "help", "demo", "warp", "warp-16", "warp-global", "capture", "light", "edit",
         "warp-large", "warp-global-large")
PLANNED = {"demo": ("demo",), "warp": ("warp", "warp-16"), "warp-global": ("warp-global",),
           "capture": ("capture",), "edit": ("edit",), "warp-large": ("warp-large",),
           "warp-global-large": ("warp-global-large",)}
"""The plans --record-plans writes into rgbnwarp._shared.kernel_plans, each from the cold runs of
its cases, in this order (the command line picks a plan by the command and, for ``warp``, by
the input picture's size: rgbnwarp.apps.cli_commands._plan_name,
rgbnwarp._shared.compiling.choose)."""

LARGE_SHAPE = (960, 1280)
"""(height, width) of the large cases' scene: above rgbnwarp._shared.parallel.SERIAL_PIXELS."""

FOLDERS = {"warp-16": ("demo-16", None), "warp-large": ("demo-large", LARGE_SHAPE),
           "warp-global-large": ("demo-large", LARGE_SHAPE)}
"""case -> (its input folder's name under the run's root, the scene's shape; None: the demo's)."""


def photo_sketch(shape):
    """The demo's sketch and a second step that pulls the ball's left side in (the demo's step
    in mirror image, its target inside the ball): the background it uncovers is filled, which
    calls the membrane fill's kernels (the demo's bulge uncovers nothing)."""
    import numpy as np

    from rgbnwarp.apps.demo import _CENTRE, _RADIUS, SHAPE, demo_sketch
    from rgbnwarp.sketch import Sketch, Step

    sketch = demo_sketch(shape)
    s = min(shape[0] / SHAPE[0], shape[1] / SHAPE[1])
    cx, cy, r = _CENTRE[0] * shape[1] / SHAPE[1], _CENTRE[1] * shape[0] / SHAPE[0], _RADIUS * s
    bulge = sketch.steps[0]
    roi = bulge.roi.copy()
    roi[:, 0] = 2.0 * cx - roi[:, 0]
    theta = np.radians(np.linspace(-68.0, 68.0, 41))  # the demo's moving arc, point for point
    radius = r + 3.0 * s - 0.25 * r * np.cos(theta * 90.0 / 68.0) ** 2
    target = np.stack([cx - radius * np.cos(theta), cy + radius * np.sin(theta)], axis=1)
    pinch = Step(roi=roi, target=target, fixed=(float(cx + 0.3 * r), float(cy)))
    return Sketch(steps=[bulge, pinch], light=sketch.light)


def write_folder(folder, shape=None):
    """The demo scene (at ``shape``, :func:`photo_sketch` scaled with it) as an input folder of 16-bit
    PNGs (``shaded.png``, ``normals.png``, ``mask.png``, ``sketch.json``); a large one has an
    8-bit ``albedo.png`` (both depths' codecs compiled), a small one a 16-bit one."""
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import SHAPE, render_scene
    from rgbnwarp.io.colour import ImageEncoding
    from rgbnwarp.io.files import write_image
    from rgbnwarp.io.rgbn import save_rgbn

    shape = tuple(shape or SHAPE)
    scene, _ = render_scene(shape)
    deep = ImageEncoding("uint16", "srgb", 3, ".png")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_rgbn(scene, folder, encoding=deep)
    if shape != tuple(SHAPE):
        write_image(folder / "albedo.png", scene.albedo, ImageEncoding("uint8", "srgb", 3, ".png"))
    S.save(photo_sketch(shape), folder / "sketch.json")
    return folder


def _data(arg):
    for path in (arg, os.environ.get("RGBNWARP_DATA"), HERE.parent.parent / "shared" / "data"):
        if path and (Path(path) / "cat" / "filenames.txt").is_file():
            return Path(path)
    return None


def _command(case, work, data):
    """(child arguments, cwd) for one case."""
    cli = ["-m", "rgbnwarp"]
    if case == "version":
        return cli + ["--version"]
    if case == "help":
        return cli + ["--help"]
    if case == "demo":
        return cli + ["demo", "--out", str(work / "out")]
    if case in ("warp", "warp-global"):
        d = work.parent / "demo-inputs"
        return cli + ["warp", "--albedo", str(d / "input_albedo.png"), "--normals",
                      str(d / "input_normals.png"), "--shaded", str(d / "input_shaded.png"),
                      "--mask", str(d / "input_mask.png"), "--sketch", str(d / "sketch.json"),
                      "--out", str(work / "out")] + (["--light", "150,40"] if case == "warp-global" else [])
    if case in FOLDERS:
        return cli + ["warp", str(work.parent / FOLDERS[case][0]), "--out", str(work / "out")] + (
            ["--light", "150,40"] if case == "warp-global-large" else [])
    if case == "capture":
        return cli + ["capture", str(data / "cat"), "--out", str(work / "out")]
    if case == "light":
        return ["-c", LIGHT_CODE]
    if case == "edit":
        return cli + ["edit", "--demo", "--no-browser", "--sketch", str(work / "sketch.json")]
    raise ValueError(case)


def _first_preview(proc):
    """Wait for the editor's URL, ask for one preview of the demo sketch; the time it answered."""
    from urllib.parse import parse_qs, urlparse

    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch

    url = urlparse(proc.stdout.readline().strip())
    token = parse_qs(url.query)["token"][0]
    body = json.dumps({"sketch": json.loads(S.dumps(demo_sketch())), "view": "result",
                       "image_format": "raw"})
    conn = http.client.HTTPConnection(url.hostname, url.port, timeout=900)
    conn.request("POST", "/api/preview", body=body,
                 headers={"Content-Type": "application/json", "X-RGBNWarp-Token": token})
    resp = conn.getresponse()
    data = resp.read()
    done = time.perf_counter()
    conn.close()
    if resp.status != 200:
        raise SystemExit(f"edit: the first preview failed ({resp.status}): {data[:300]!r}")
    return done


def run_once(case, cache, work, data, env):
    """One fresh process: (wall s, CPU s of the child, its log)."""
    import threading

    work.mkdir(parents=True, exist_ok=True)
    log = work / "log.json"
    env = dict(env, NUMBA_CACHE_DIR=str(cache))
    argv = [sys.executable, CHILD, str(log), *_command(case, work, data)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, cwd=work, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err = []
    reader = threading.Thread(target=lambda: err.append(proc.stderr.read()), daemon=True)
    reader.start()
    if case == "edit":
        t1 = _first_preview(proc)
        proc.send_signal(2)  # SIGINT: the editor stops as on Ctrl-C, and the child writes its log
    proc.stdout.read()
    # os.wait4 rather than Popen.wait: it gives the child's own CPU time
    _, status, usage = os.wait4(proc.pid, 0)
    if case != "edit":
        t1 = time.perf_counter()
    proc.returncode = os.waitstatus_to_exitcode(status)
    reader.join()
    proc.stdout.close()
    proc.stderr.close()
    if proc.returncode != 0:
        raise SystemExit(f"{case}: the command failed (status {proc.returncode}):\n{err[0][-3000:]}")
    with open(log) as f:
        info = json.load(f)
    info["stderr"] = err[0]
    return t1 - t0, usage.ru_utime + usage.ru_stime, info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="cold/warm pairs per case (medians shown)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated: " + ", ".join(CASES))
    ap.add_argument("--data", help="DiLiGenT folder (default $RGBNWARP_DATA or ../shared/data)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folders")
    ap.add_argument("--json", metavar="FILE", help="also write every run's figures as JSON")
    ap.add_argument("--record-plans", metavar="FILE", help="write the kernels the cases "
                    f"{', '.join(sorted({c for cs in PLANNED.values() for c in cs}))} compiled (cold runs, "
                    "in order) as rgbnwarp's plans (src/rgbnwarp/_shared/kernel_plans.py)")
    ap.add_argument("--src", metavar="DIR", help="run the commands on the rgbnwarp package in DIR "
                    "(a checkout's src/, put first on PYTHONPATH) instead of the installed one: "
                    "another version measured in the same session")
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; choose from {', '.join(CASES)}")
    data = _data(args.data)
    if "capture" in cases and data is None:
        print("capture: DiLiGenT data not found (--data or RGBNWARP_DATA); skipped", file=sys.stderr)
        cases.remove("capture")
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if args.record_plans:  # every kernel compiled in the command's own process, where it is seen
        env["RGBNWARP_COMPILE_HELPER"] = "0"
    if args.src:
        env["PYTHONPATH"] = os.pathsep.join([str(Path(args.src).resolve())] + (
            [env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    root = Path(tempfile.mkdtemp(prefix="rgbnwarp-cold-"))
    if "warp" in cases or "warp-global" in cases:
        # the warp's inputs: the demo's input files, written once with a cache of their own
        from rgbnwarp.apps.demo import run_demo

        run_demo(root / "demo-inputs")
    for case in cases:
        if case in FOLDERS and not (root / FOLDERS[case][0]).exists():
            write_folder(root / FOLDERS[case][0], FOLDERS[case][1])
    runs = {c: {"cold": [], "warm": []} for c in cases}
    notes = {}
    try:
        for r in range(args.repeat):
            for case in cases:
                cache = root / f"cache-{case}-{r}"
                cache.mkdir()
                for kind in ("cold", "warm"):
                    load = os.getloadavg()[0]
                    wall, cpu, info = run_once(case, cache, root / f"{case}-{r}-{kind}", data, env)
                    info.update(wall=wall, cpu=cpu, load=load)
                    runs[case][kind].append(info)
                    lines = [ln for ln in info["stderr"].splitlines() if "compil" in ln]
                    notes.setdefault((case, kind), lines)
                    print(f"  {case:8s} {kind}: {wall:6.2f} s wall, {cpu:6.2f} s CPU, "
                          f"{sum(1 for e in info['compiles'] if e['depth'] == 0)} compiles, "
                          f"load {load:.1f}", file=sys.stderr, flush=True)
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
        else:
            print(f"kept {root}", file=sys.stderr)

    med = statistics.median
    rows = []
    for case in cases:
        cold, warm = runs[case]["cold"], runs[case]["warm"]
        top = [sum(e["cpu"] for e in i["compiles"] if e["depth"] == 0) for i in cold]
        rows.append([case, f"{med(i['wall'] for i in cold):.2f}", f"{med(i['cpu'] for i in cold):.2f}",
                     f"{med(i['wall'] for i in warm):.2f}", f"{med(i['cpu'] for i in warm):.2f}",
                     _cpu(cold, "own_cpu"), _cpu(cold, "helper_cpu"),
                     str(len([e for e in cold[0]["compiles"] if e["depth"] == 0])),
                     f"{med(top):.2f}", f"{med(i['load'] for i in cold + warm):.1f}",
                     " ".join(cold[0]["imported"]) or "-"])
    print(format_table(["case", "cold wall s", "cold CPU s", "warm wall s", "warm CPU s",
                        "cold CPU s: command", "cold CPU s: helper", "compiles", "compiling CPU s", "load avg", "heavy modules imported"], rows))
    print()
    krows = []
    for case in cases:
        per = {}
        for i in runs[case]["cold"]:
            for e in i["compiles"]:
                per.setdefault((e["kernel"], e["args"]), []).append(e)
        kernels = {}
        for (kernel, sig), es in per.items():
            k = kernels.setdefault(kernel, {"sigs": 0, "s": 0.0, "depth": es[0]["depth"],
                                            "parallel": es[0]["parallel"]})
            k["sigs"] += 1
            k["s"] += med(e["cpu"] for e in es)
            k["depth"] = min(k["depth"], min(e["depth"] for e in es))
        for kernel, k in sorted(kernels.items(), key=lambda kv: -kv[1]["s"]):
            krows.append([case, kernel.replace("rgbnwarp.", ""), str(k["sigs"]),
                          "yes" if k["parallel"] else "", "" if k["depth"] == 0 else "inside",
                          f"{k['s']:.2f}"])
    print(format_table(["case", "kernel compiled (cold)", "specialisations", "parallel",
                        "nested", "CPU s (sum)"], krows))
    recorded = _recorded_plans(args.src)
    outside = []
    for case in cases:
        name = next((n for n, cs in PLANNED.items() if case in cs), None)
        if name is None or recorded is None:
            continue
        if name not in recorded:  # an older package without a large picture's plan: the one it used
            name = name.removesuffix("-large")
        known = {(row[0], row[1], row[2]) for row in recorded.get(name, ())}
        for i in runs[case]["cold"]:
            for e in i["compiles"]:
                key = (e["module"], e["name"], e["spelled"])
                if e["depth"] == 0 and e["module"].startswith("rgbnwarp") and key not in known:
                    outside.append(f"  {case} (plan {name}): {e['module']}.{e['name']}{e['spelled']} "
                                   f"{e['cpu']:.2f} s")
    if recorded is not None:
        print()
        print("compiled in a cold run outside its plan (top-level rgbnwarp kernels):"
              + ("" if outside else " none"))
        for line in outside:
            print(line)
    shown = [(c, k, ln) for (c, k), lines in notes.items() for ln in lines[:3]]
    if shown:
        print()
        print("what the commands said on stderr about compiling:")
        for case, kind, line in shown:
            print(f"  {case} {kind}: {line}")
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1, default=str))
    if args.record_plans:
        write_plans(args.record_plans, {name: [runs[c] for c in from_cases if c in runs]
                                        for name, from_cases in PLANNED.items()
                                        if any(c in runs for c in from_cases)})


def _recorded_plans(src):
    """The plans of the package measured (``--src``'s, else the installed one's); None: none."""
    import runpy

    if src is None:
        from rgbnwarp._shared import kernel_plans

        return kernel_plans.PLANS
    for rel in ("rgbnwarp/_shared/kernel_plans.py", "rgbnwarp/_kernel_plans.py"):
        if (Path(src) / rel).is_file():
            return runpy.run_path(str(Path(src) / rel))["PLANS"]
    return None


def _cpu(infos, key):
    """Median of one CPU figure of the child's log ("-" where an older log has none)."""
    import statistics

    values = [i[key] for i in infos if i.get(key) is not None]
    return f"{statistics.median(values):.2f}" if values else "-"


def merge_order(order, run):
    """``order`` with the keys of ``run`` it lacks, each right after the key before it in
    ``run`` (at the start when it is the run's first)."""
    out = list(order)
    prev = None
    for key in run:
        if key not in out:
            out.insert(0 if prev is None else out.index(prev) + 1, key)
        prev = key
    return out


def write_plans(path, runs):
    """The plans module: per plan, the rgbnwarp kernels its cases' cold runs compiled at the top
    level (called from Python), in the order of their first compile, with the median CPU
    seconds; then any kernel a warm run called that the cold run compiled inside another (cost
    0). ``runs``: plan -> [runs of a case]. A later run's new kernel goes right after the kernel
    it followed in that run (:func:`merge_order`): the list stays in the order a command needs
    them. A kernel that only some of the plan's runs compiled is marked ``'some'``: the
    compile helper takes those last (rgbnwarp._shared.compiling)."""
    med = statistics.median
    lines = ['"""Which kernels each command compiles on its first run, in the order it needs them, with',
             "their argument types and the CPU seconds each took to compile (rgbnwarp._shared.compiling).",
             "",
             "Written by ``benchmarks/cold_start.py --record-plans`` (cold runs of the commands);",
             "``tests/_shared/test_compiling.py`` checks that every entry names a kernel the package has.",
             '"""', "", "PLANS = {"]
    for case, of_cases in runs.items():
        order, cost, runs_of = [], {}, []
        for info in (i for kinds in of_cases for i in kinds["cold"]):
            seen = []
            runs_of.append(seen)
            for e in sorted(info["compiles"], key=lambda e: e["start"]):
                if e["depth"] or not e["module"].startswith("rgbnwarp") or e["spelled"] is None:
                    continue
                key = (e["module"], e["name"], e["spelled"])
                seen.append(key)
                cost.setdefault(key, []).append(e["cpu"])
            order = merge_order(order, seen)
        for m, n, a in (c for kinds in of_cases for c in kinds["warm"][0]["called"]):
            if a is not None and (m, n, a) not in cost:
                order.append((m, n, a))
                cost[(m, n, a)] = [0.0]
        lines.append(f"    {case!r}: [")
        for key in order:
            some = 0 < sum(key in seen for seen in runs_of) < len(runs_of)
            lines.append(f"        ({key[0]!r}, {key[1]!r},")
            lines.append(f"         {key[2]!r}, {med(cost[key]):.2f}" + (", 'some'" if some else "") + "),")
        lines.append("    ],")
    lines.append("}")
    Path(path).write_text("\n".join(lines) + "\n")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
