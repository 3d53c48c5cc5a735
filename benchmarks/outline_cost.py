"""What the soft outline costs: its stage, Γ's fill and the whole warp, against a peer tree.

For each case it times ``warp()`` with the light estimated inside the call (what ``rgbnwarp
warp`` does) and the library's default fill (``membrane``), and the median of each of the
report's stages ``outline`` (the band's geometry, its transport's take-out and its blend) and
``fill`` over the same runs (wall clock), and the call's CPU time (``time.process_time``, all
threads: on a loaded machine a call longer than the scheduler's slice waits many slices, so
its wall time grows with the load while its CPU time does not), and the CPU time of Γ's fill
alone, ``membrane`` (the default) and ``telea``, on the inputs the warp hands it:

- **Shell**: benchmarks/pipeline.py's largest case (556k px, a closed L growing the ball);
- **Shell, global**: the same with a new light (``light=(-30, 40)``: the known pixels and, on
  this branch, the soft band beyond L relit under it);
- **squeeze**: the demo ball squeezed to 0.8 of its width with the ROI 6 px outside it (a Γ of
  a few thousand pixels, the old near field refilled).

``--peer DIR`` (a checkout's root, e.g. main's) runs the same cases with that tree's
``src/`` in separate processes, alternating with this tree's, ``--rounds`` times each; the
table shows each tree's median over its rounds' medians. Figures are wall-clock medians of
``--repeat`` runs after one warm-up: on a shared machine, compare only rows of one run.

Run:  .venv/bin/python benchmarks/outline_cost.py [--peer DIR] [--repeat N] [--rounds N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
STAGES = ("outline", "fill")


def _cases():
    import numpy as np

    sys.path.insert(0, str(HERE))
    import pipeline as BP  # benchmarks/pipeline.py: the Shell case

    from rgbnwarp.apps.demo import render_scene
    from rgbnwarp.sketch import Sketch, Step

    name, n, nh, px = BP.CASES[-1]
    shape = BP.scaled_shape(px)
    rgbn, _ = BP.render_scene(shape)
    sketch, opts = BP.case_sketch(shape, n, nh)
    yield "Shell", rgbn, sketch, {"curve_options": opts}
    yield "Shell, global", rgbn, sketch, {"curve_options": opts, "light": (-30.0, 40.0)}
    demo, _ = render_scene()
    base = BP.demo_sketch()
    cx, cy, r = 140.0, 122.0, 88.0  # the demo ball (rgbnwarp.apps.demo)
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    roi = np.stack([cx + (r + 6) * np.cos(t), cy + (r + 6) * np.sin(t)], axis=1)
    L = np.stack([cx + 0.8 * (r + 6) * np.cos(t), cy + (r + 6) * np.sin(t)], axis=1)
    yield "squeeze", demo, Sketch(steps=[Step(roi=roi, target=np.vstack([L, L[:1]]))],
                                  light=base.light), {}


def fill_cpu(rgbn, sketch, kw, repeat):
    """CPU time (median, s) of Γ's fill alone, ``membrane`` and ``telea``, on the inputs the
    warp gives it (the colour warp and the relit result, filled together)."""
    from rgbnwarp import compose as C
    from rgbnwarp.warp.run import warp

    seen, fill = {}, C.fill_uncovered

    def spy(image, gamma, method, **k):
        seen.update(image=image.copy(), gamma=gamma.copy(), k=k,
                    also=[a.copy() for a in k.get("also", ())])
        return fill(image, gamma, method, **k)

    C.fill_uncovered = spy
    try:
        warp(rgbn, sketch, **kw)
    finally:
        C.fill_uncovered = fill
    out = {}
    for method in ("membrane", "telea"):
        times = []
        for _ in range(repeat + 1):
            img, also = seen["image"].copy(), [a.copy() for a in seen["also"]]
            c0 = time.process_time()
            fill(img, seen["gamma"], method, **dict(seen["k"], out=img, also=also))
            times.append(time.process_time() - c0)
        out[method] = statistics.median(times[1:])
    return out


def measure(repeat):
    """This process's tree: {case: (warp s, {stage: s}, Γ px, band px, warp CPU s, {fill: CPU
    s})}, medians of ``repeat`` after a warm-up."""
    from rgbnwarp.warp.run import warp

    out = {}
    for name, rgbn, sketch, kw in _cases():
        warp(rgbn, sketch, **kw)
        times, cpu, stages = [], [], {s: [] for s in STAGES}
        for _ in range(repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            res = warp(rgbn, sketch, **kw)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            for s in STAGES:
                stages[s].append(res.report["seconds"].get(s, 0.0))
        out[name] = (statistics.median(times), {s: statistics.median(v) for s, v in stages.items()},
                     res.report["steps"][0]["uncovered_pixels"], res.report["steps"][0]["outline_pixels"],
                     statistics.median(cpu), fill_cpu(rgbn, sketch, kw, repeat))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--peer", type=Path, help="another checkout's root, timed in the same run")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds per tree")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        sys.path.insert(0, args.child)
        import rgbnwarp  # (first: benchmarks/pipeline.py puts this tree's src/ on the path)

        if Path(rgbnwarp.__file__).resolve().parents[1] != Path(args.child).resolve():
            sys.exit(f"rgbnwarp came from {rgbnwarp.__file__}, not {args.child}")
        print(json.dumps(measure(args.repeat)))
        return
    trees = {"this": HERE.parent / "src"}
    if args.peer is not None:
        trees["peer"] = args.peer.resolve() / "src"
    runs = {k: [] for k in trees}
    env = {**os.environ, "PYTHONPATH": ""}
    print(f"load average before: {os.getloadavg()[0]:.1f}")
    for _ in range(args.rounds):
        for k, src in trees.items():
            cmd = [sys.executable, __file__, "--child", str(src), "--repeat", str(args.repeat)]
            got = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            runs[k].append(json.loads(got.stdout.strip().splitlines()[-1]))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    print(f"\n| case | tree | Γ px | band px | warp() ms | warp() CPU ms | outline ms | fill ms "
          f"| fill alone CPU ms: membrane | telea |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for case in runs["this"][0]:
        for k in trees:
            rows = [r[case] for r in runs[k]]
            med = lambda v: 1e3 * statistics.median(v)  # noqa: E731
            print(f"| {case} | {k if k == 'this' else args.peer} | {rows[0][2]} | {rows[0][3]} | "
                  f"{med([r[0] for r in rows]):.1f} | {med([r[4] for r in rows]):.1f} | "
                  f"{med([r[1]['outline'] for r in rows]):.1f} | "
                  f"{med([r[1]['fill'] for r in rows]):.1f} | "
                  f"{med([r[5]['membrane'] for r in rows]):.1f} | {med([r[5]['telea'] for r in rows]):.1f} |")


if __name__ == "__main__":
    main()
