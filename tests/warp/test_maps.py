"""rgbnwarp.warp.inverse_map: the composed W of a sketch, and its DW."""
import numpy as np

from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.sketch import Sketch
from rgbnwarp.transport import map_dw
from rgbnwarp.warp import inverse_map, warp


def test_no_step_is_the_identity():
    wmap, dw = inverse_map(Sketch(steps=[]), (5, 7), jacobian=True)
    ys, xs = np.mgrid[0:5, 0:7]
    assert np.array_equal(wmap[..., 0], xs) and np.array_equal(wmap[..., 1], ys)
    assert np.allclose(dw, np.eye(2), atol=0)


def test_the_map_is_where_the_warp_reads():
    """A picture linear in (x, y) comes out of the colour-only warp as that function of W
    (bilinear interpolation reproduces linear functions): x and y in the right channels, every
    step composed."""
    scene, _ = render_scene()
    sketch = demo_sketch()
    h, w = scene.shape
    wmap, dw = inverse_map(sketch, (h, w), jacobian=True)
    assert wmap.shape == (h, w, 2) and np.array_equal(dw, map_dw(wmap))
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    moved = np.hypot(wmap[..., 0] - xs, wmap[..., 1] - ys)
    assert moved.max() > 2.0  # the demo's step moves the object by pixels
    ramp = np.stack([xs / w, ys / h, 0.25 + 0.5 * xs / w - 0.25 * ys / h], axis=-1).astype(np.float32)
    res = warp(ramp, sketch, relight=False, fill="none")
    want = np.stack([wmap[..., 0] / w, wmap[..., 1] / h,
                     0.25 + 0.5 * wmap[..., 0] / w - 0.25 * wmap[..., 1] / h], axis=-1)
    # Λ itself (coverage 1): the soft band beyond L blends layers by their coverage
    inside = (moved > 0.5) & (np.asarray(res.coverage) >= 1.0)
    assert inside.sum() > 1000
    assert np.abs(res.color_warp[inside] - want[inside]).max() < 1e-5
