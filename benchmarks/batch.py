"""Throughput of ``rgbnwarp batch``: frames per second with 1 and 2 Dask workers, against a plain loop.

The frames are the demo scene (rendered by the package) at ``--size`` with the
shading and albedo varied per frame, written as 8-bit PNGs with one sketch for
all. Every configuration does the same work per frame: load the buffers, run
``rgbnwarp.warp.warp``, write the outputs of ``rgbnwarp warp``.

- *loop*: :func:`rgbnwarp.apps.batch.process_frame` called frame after frame in
  this process (no Dask);
- *batch, N workers*: :func:`rgbnwarp.apps.batch.run_batch` on a LocalCluster of N
  worker processes (one thread each) started beforehand; its start-up time is
  shown on its own row.

Each time is the median of ``--repeat`` runs after one warm-up run (which
loads the compiled kernels in the workers). "overhead" is the batch time
over the loop time, minus one, for one worker.

Run:  .venv/bin/python benchmarks/batch.py [--frames 16] [--size 96x128] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small solves: threads only contend

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "benchmarks"))

from _common import format_table, time_median  # noqa: E402

from rgbnwarp.apps import batch as BT  # noqa: E402
from rgbnwarp import io as B  # noqa: E402
from rgbnwarp import sketch as S  # noqa: E402
from rgbnwarp.apps.demo import demo_sketch, render_scene  # noqa: E402


def make_frames(root: Path, n, shape):
    rgbn, _ = render_scene(shape)
    S.save(demo_sketch(shape), root / "sketch.json")
    rows = ["name,albedo,normals,shaded,mask"]
    for i in range(n):
        f = root / f"f{i}"
        f.mkdir()
        gain = 0.7 + 0.3 * i / max(1, n - 1)
        B.write_image(f / "shaded.png", np.clip(rgbn.shaded * gain, 0, 1), rgbn.encoding)
        B.write_image(f / "albedo.png", rgbn.albedo * np.float32([1.0, 1.0 - 0.02 * i, 1.0]), rgbn.encoding)
        B.write_normals(f / "normals.png", rgbn.normals)
        B.write_mask(f / "mask.png", rgbn.mask)
        rows.append(f"frame{i},f{i}/albedo.png,f{i}/normals.png,f{i}/shaded.png,f{i}/mask.png")
    (root / "manifest.csv").write_text("\n".join(rows) + "\n")
    return BT.read_manifest(root / "manifest.csv", sketch=root / "sketch.json")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", default="96x128", help="HEIGHTxWIDTH of each frame")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    shape = tuple(int(v) for v in args.size.lower().split("x"))

    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory(prefix="rgbnwarp-bench-batch-") as tmp:
        root = Path(tmp)
        frames = make_frames(root, args.frames, shape)
        out = root / "out"

        def fresh():
            shutil.rmtree(out, ignore_errors=True)
            out.mkdir()

        def loop():
            fresh()
            for f in frames:
                res = BT.process_frame(f, out)
                assert res.status == "done", res.message

        t_loop, _ = time_median(loop, repeats=args.repeat)
        rows = [("loop (this process)", f"{t_loop:.3f}", f"{len(frames) / t_loop:.2f}", "")]
        for n in (1, 2):
            t0 = time.perf_counter()
            numba_threads = str(max(1, (os.cpu_count() or 1) // n))
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                              env={"NUMBA_NUM_THREADS": numba_threads,
                                   "OPENBLAS_NUM_THREADS": "1"}) as cluster, Client(cluster) as client:
                t_start = time.perf_counter() - t0

                def run():
                    fresh()
                    rep = BT.run_batch(frames, out, client=client, progress=False)
                    assert rep.count("done") == len(frames), rep.table()

                t_run, _ = time_median(run, repeats=args.repeat)
            over = f"{100 * (t_run / t_loop - 1):+.0f}%" if n == 1 else ""
            rows.append((f"batch, {n} worker(s)", f"{t_run:.3f}", f"{len(frames) / t_run:.2f}", over))
            rows.append((f"  cluster start-up, {n} worker(s)", f"{t_start:.3f}", "", ""))
    print(f"rgbnwarp batch: {len(frames)} frames of {shape[1]}x{shape[0]} px (demo scene), "
          f"median of {args.repeat} runs, {os.cpu_count()} CPU cores")
    print(format_table(["configuration", "seconds", "frames/s", "overhead vs loop"], rows))


if __name__ == "__main__":
    main()
