"""The low-passed stretch's own cost (transport.Stretch: build, then read over the window) on
benchmarks/pipeline.py's Shell case (2026-12-24, helper pinch2).

    python benchmarks/depth_stretch_cost.py [LABEL [VALUES.npy]]
"""
import sys, time, numpy as np, warnings
warnings.simplefilter("ignore")
sys.path.insert(0, "benchmarks")
import pipeline as B
from rgbnwarp import constraints as CV
from rgbnwarp.field import HBRBFField
from rgbnwarp.transport import Stretch
shape = B.scaled_shape(556_000)
sketch, opts = B.case_sketch(shape, 155, 0)
cons = CV.build_constraints(sketch.steps[0], shape)
fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed if len(cons.fixed) else None)
ys, xs = np.nonzero(cons.source_region)  # (Ω's box: about the step's window)
win = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
area = int(cons.source_region.sum())
t = []
for _ in range(5):
    t0 = time.perf_counter(); st = Stretch(fld, win, area); t1 = time.perf_counter()
    a = st.sample(win[:2], (win[3] - win[1], win[2] - win[0])); t2 = time.perf_counter()
    t.append((t1 - t0, t2 - t1))
print(sys.argv[1] if len(sys.argv) > 1 else "this", "window", win, "sigma %.2f" % st.sigma, "build %.1f ms, sample %.1f ms" % tuple(1e3 * np.median(np.array(t), 0)))
if len(sys.argv) > 2:  # the values, to compare two versions bit for bit
    np.save(sys.argv[2], a)
