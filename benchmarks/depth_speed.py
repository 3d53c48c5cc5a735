"""Time of the whole ``warp()`` call (light estimated from the strokes, as ``rgbnwarp warp``
does) in keep and scale depth mode, for this tree and a peer tree measured in the same run.

Each tree runs in its own worker process (its own ``src`` first on the path, its kernels
compiled before timing); the driver asks the workers in turn (peer keep, this keep, peer
scale, this scale, repeated), so load changes hit all four alike. Before each call the
remembered heights and reliefs are forgotten: every call integrates, as a new picture does.
The cases are benchmarks/pipeline.py's (the demo scene at a Table 1 row's size and samples).

    python benchmarks/depth_speed.py --peer DIR [--cases Shell,Helmet] [--repeat 7] [--load 1]

``--peer DIR``: a checkout to compare with (for example ``git worktree add /tmp/base main``
or ``git archive <commit> | tar -x -C DIR``); without it only this tree is timed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

WORKER = r"""
import json, os, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
src, bench = sys.argv[1], sys.argv[2]
sys.path[:0] = [src, bench]
import rgbnwarp  # this tree's, before pipeline.py puts benchmarks/../src first
assert os.path.dirname(rgbnwarp.__file__) == os.path.join(src, "rgbnwarp"), rgbnwarp.__file__
import pipeline as B
from rgbnwarp.warp import WarpOptions, warp
import rgbnwarp.light.shadows as S
import rgbnwarp.transport.depth as TD
cases = {}
for name, ns, nh, px in B.CASES:
    shape = B.scaled_shape(px)
    rgbn, _ = B.render_scene(shape)
    sketch, opts = B.case_sketch(shape, ns, nh)
    cases[name.split()[0]] = (rgbn, sketch, opts)
def once(case, depth):
    rgbn, sketch, opts = cases[case]
    S._HEIGHTS._items.clear(); TD._RECENT._items.clear()
    t = time.perf_counter()
    r = warp(rgbn, sketch, fill="telea", curve_options=opts, options=WarpOptions(depth=depth))
    dt = time.perf_counter() - t
    return dt, r.report["seconds"].get("height", 0.0)
for line in sys.stdin:
    case, depth = line.split()
    if depth == "warm":
        once(case, "keep"); once(case, "scale"); print(json.dumps([0, 0]), flush=True); continue
    print(json.dumps(once(case, depth)), flush=True)
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--peer", help="a checkout to time beside this one (its src/ is used)")
    ap.add_argument("--cases", default="Shell,Helmet")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--load", type=int, default=0, help="busy cores in the background")
    a = ap.parse_args(argv)
    sys.path.insert(0, str(HERE))
    from _common import busy_cores

    trees = ([("peer", Path(a.peer))] if a.peer else []) + [("this", HERE.parent)]
    workers = {}
    for label, root in trees:
        workers[label] = subprocess.Popen([sys.executable, "-c", WORKER, str(root / "src"), str(HERE)],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(label, case, depth):
        w = workers[label]
        w.stdin.write(f"{case} {depth}\n")
        w.stdin.flush()
        return json.loads(w.stdout.readline())

    cases = a.cases.split(",")
    for case in cases:
        for label, _ in trees:
            ask(label, case, "warm")
    print(f"depth_speed: {os.cpu_count()} CPUs, median of {a.repeat}, {a.load} busy core(s); "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"| {'case':8} | {'tree':4} | {'keep ms':>8} | {'scale ms':>8} | {'scale/keep':>10} | "
          f"{'height ms':>9} |")
    print("|----------|------|----------|----------|------------|-----------|")
    with busy_cores(a.load):
        for case in cases:
            times = {(label, d): [] for label, _ in trees for d in ("keep", "scale")}
            for _ in range(a.repeat):
                for d in ("keep", "scale"):
                    for label, _ in trees:
                        times[(label, d)].append(ask(label, case, d))
            for label, _ in trees:
                k = statistics.median(t for t, _ in times[(label, "keep")])
                s = statistics.median(t for t, _ in times[(label, "scale")])
                hgt = statistics.median(h for _, h in times[(label, "scale")])
                print(f"| {case:8} | {label:4} | {1e3 * k:8.1f} | {1e3 * s:8.1f} | {s / k:9.2f}x | "
                      f"{1e3 * hgt:9.1f} |")
    for w in workers.values():
        w.stdin.close()
        w.wait()
    print(f"after: load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
