"""Photo-sized pictures through the CLI (issue 19), against OpenCV reading and writing the same files.

For a W x H RGBN picture (default 6000 x 4000, 24 Mpx; made by upscaling the demo scene, so
the ball fills most of the frame), each case runs ``python -m rgbnwarp warp`` in a fresh
process and measures its wall time and peak RSS (``os.wait4``'s ``ru_maxrss`` of that one
child):

- small ROI: the demo's sketch shrunk to a ~100 px region on the ball (light strokes as drawn
  on the full-size ball);
- large ROI: the demo's sketch over the whole ball (Λ of several megapixels), untiled and
  with ``--tile 1024`` (the pictures must be the same: checked).

The peer, in the same run and also in a fresh process: ``cv2.imread`` of the four inputs and
``cv2.imwrite`` of the seven PNGs the warp writes (the arrays read back from its output), at
OpenCV's default settings. The targets of issue 19: small ROI end to end <= 3x the peer and
<= 1.5 GB peak RSS; large ROI tiled <= 2 GB peak RSS, same pictures as untiled.

    PYTHONPATH=src python benchmarks/scale.py [--width 6000 --height 4000] [--repeat 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

OUTPUTS = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
           "uncovered")


def make_inputs(folder: Path, width, height):
    """The demo scene rendered small and upscaled (stored codes) to width x height PNGs."""
    from rgbnwarp.io.rgbn import save_rgbn
    from rgbnwarp.apps.demo import render_scene

    small = (240 * 2, 320 * 2)
    rgbn, _ = render_scene(small)
    paths = save_rgbn(rgbn, folder / "small")
    out = {}
    for name, p in paths.items():
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        interp = cv2.INTER_NEAREST if name == "mask" else cv2.INTER_LINEAR
        big = cv2.resize(img, (width, height), interpolation=interp)
        out[name] = folder / f"{name}.png"
        cv2.imwrite(str(out[name]), big)
        del img, big
    return out, small


def sketches(folder: Path, small, width, height):
    """(small-ROI sketch path, large-ROI sketch path): the demo's, scaled to the big picture."""
    from rgbnwarp.apps.demo import demo_sketch
    from rgbnwarp.sketch import save

    big = demo_sketch((height, width))
    roi = big.steps[0].roi
    c = roi.mean(axis=0)
    span = (roi.max(axis=0) - roi.min(axis=0)).max()

    def scaled(f):
        def move(p):
            return c + (np.asarray(p, float) - c) * f

        st = big.steps[0]
        step = dataclasses.replace(
            st, roi=move(st.roi), target=move(st.target),
            skeletons=[dataclasses.replace(s, source=move(s.source), target=move(s.target))
                       for s in st.skeletons],
            split_points=move(st.split_points) if len(st.split_points) else st.split_points)
        return dataclasses.replace(big, steps=[step])  # light strokes as drawn on the ball

    # the curves shrunk around the ROI's centre to about 100 px across, and grown to span
    # most of the picture's height
    save(scaled(100.0 / span), folder / "small.json")
    save(scaled(0.8 * min(width, height) / span), folder / "large.json")
    return folder / "small.json", folder / "large.json"


def run_child(cmd, env=None):
    """(seconds, peak RSS bytes, stdout) of one fresh process (its own ``ru_maxrss``)."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        dt = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode:
            raise SystemExit(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n"
                             f"{err.read().decode()}")
        return dt, usage.ru_maxrss * 1024, out.read().decode()


PEER = r"""
import sys, cv2, numpy as np
inputs, outputs, tmp = sys.argv[1].split(","), sys.argv[2].split(","), sys.argv[3]
arrays = [np.load(p) for p in outputs]  # the warp's own outputs, as cv2 gives them
import time
t = time.perf_counter()
for p in inputs:
    cv2.imread(p, cv2.IMREAD_UNCHANGED)
for i, a in enumerate(arrays):
    cv2.imwrite(f"{tmp}/peer{i}.png", a)
print(time.perf_counter() - t)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--width", type=int, default=6000)
    ap.add_argument("--height", type=int, default=4000)
    ap.add_argument("--repeat", type=int, default=1, help="runs per case (median shown)")
    ap.add_argument("--cases", default="small,large,tiled",
                    help="comma-separated: small, large, tiled (default all three; the "
                         "tiled = untiled check needs large and tiled)")
    ap.add_argument("--memory-limit", default=None,
                    help="passed to every warp (e.g. 8G: the 100-Mpx target)")
    args = ap.parse_args(argv)
    wanted = set(args.cases.split(","))
    if not wanted or wanted - {"small", "large", "tiled"}:
        ap.error("--cases: give small, large and/or tiled")
    w, h = args.width, args.height
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    # pictures over the decompression-bomb guard's default (50 Mpx) are let through
    env["RGBNWARP_MAX_PIXELS"] = str(max(w * h, int(env.get("RGBNWARP_MAX_PIXELS") or 0)))
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="rgbnwarp-scale-") as tmp:
        tmp = Path(tmp)
        inputs, small = make_inputs(tmp, w, h)
        small_sk, large_sk = sketches(tmp, small, w, h)
        base = [py, "-m", "rgbnwarp", "warp", "--albedo", inputs["albedo"], "--normals",
                inputs["normals"], "--shaded", inputs["shaded"], "--mask", inputs["mask"]]
        limit = [] if args.memory_limit is None else ["--memory-limit", args.memory_limit]
        cases = [(n, sk, e + limit) for key, n, sk, e in (
            ("small", "small ROI", small_sk, []), ("large", "large ROI", large_sk, []),
            ("tiled", "large ROI, --tile 1024", large_sk, ["--tile", "1024"])) if key in wanted]
        rows = []
        for name, sk, extra in cases:
            out = tmp / name.replace(" ", "_").replace(",", "")
            runs = []
            for _ in range(args.repeat):
                cmd = [str(a) for a in base + ["--sketch", sk, "--out", out, *extra]]
                runs.append(run_child(cmd, env))
            report = json.loads((out / "report.json").read_text())
            rows.append((name, out, statistics.median(r[0] for r in runs),
                         max(r[1] for r in runs), report))
        # the peer: read the same inputs, write the same seven PNGs (arrays as cv2 reads them)
        small_out = rows[0][1]  # the peer writes the first case's outputs
        arrays = []
        for o in OUTPUTS:
            a = cv2.imread(str(small_out / f"{o}.png"), cv2.IMREAD_UNCHANGED)
            np.save(tmp / f"{o}.npy", a)
            arrays.append(str(tmp / f"{o}.npy"))
            del a
        peer_runs = []
        for _ in range(args.repeat):
            peer_runs.append(run_child([py, "-c", PEER, ",".join(str(inputs[k]) for k in
                                        ("albedo", "normals", "shaded", "mask")),
                                        ",".join(arrays), str(tmp)]))
        t_peer = statistics.median(r[0] for r in peer_runs)
        t_peer_io = statistics.median(float(r[2].strip()) for r in peer_runs)
        same = None
        if {"large", "tiled"} <= wanted:
            a, b = (r[1] for r in rows if r[0].startswith("large ROI"))
            same = all(np.array_equal(cv2.imread(str(a / f"{o}.png"), cv2.IMREAD_UNCHANGED),
                                      cv2.imread(str(b / f"{o}.png"), cv2.IMREAD_UNCHANGED))
                       for o in OUTPUTS)

    print(f"rgbnwarp scale benchmark: {w}x{h} ({w * h / 1e6:.0f} Mpx) RGBN PNGs, "
          f"{os.cpu_count()} CPUs, median of {args.repeat}; load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"peer (cv2.imread of the 4 inputs + cv2.imwrite of the 7 outputs, fresh process): "
          f"{t_peer:.1f} s wall ({t_peer_io:.1f} s of I/O itself), peak RSS "
          f"{peer_runs[0][1] / 1e9:.2f} GB")
    head = (f"| {'case':24} | {'Λ px':>10} | {'window':>11} | {'CLI s':>7} | {'x peer':>6} | "
            f"{'peak RSS GB':>11} | {'warp() s':>8} | {'stages > 0.5 s':40} |")
    print(head)
    print("|" + "|".join("-" * len(c) for c in head.split("|")[1:-1]) + "|")
    for name, _, t, rss, rep in rows:
        st = rep["steps"][0]
        win = f"{st['window']['width']}x{st['window']['height']}"
        slow = ", ".join(f"{k} {v:.1f}" for k, v in rep["seconds"].items() if v > 0.5)
        print(f"| {name:24} | {st['target_pixels']:>10} | {win:>11} | {t:>7.1f} | "
              f"{t / t_peer:>5.1f}x | {rss / 1e9:>11.2f} | {rep['seconds_total']:>8.1f} | "
              f"{slow:40} |")
    if same is not None:
        print(f"tiled pictures identical to untiled: {'yes' if same else 'NO'}")
    if args.memory_limit is not None:
        print(f"every warp ran with --memory-limit {args.memory_limit}")


if __name__ == "__main__":
    main()
