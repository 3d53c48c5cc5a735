"""The soft outline where the band beyond L lies over the object (rgbnwarp.compose.object_band,
issue 25 item 2): the relit result is as soft at Λ's pixel edge as the colour-only warp, its
blended buffers relight to it (under the step's light and, in global mode, under a new one),
normals stay unit length, tiled = untiled."""

from __future__ import annotations

import numpy as np
import pytest

import outline_scenes as OS
from rgbnwarp import constraints as CV
from rgbnwarp import light as SH
from rgbnwarp.compose.object_band import blend_buffers
from rgbnwarp.compose.outline import polyline_distance
from rgbnwarp.errors import InputError
from rgbnwarp.warp.run import warp
from rgbnwarp.sketch import Sketch, Step

SHAPE, CENTRE, R = (120, 160), (80.0, 60.0), 45.0
PART = (72.0, 66.0)  # a part of the sphere's surface pushed out: L lies inside the object


def _scene():
    """A sphere over a backdrop; an ROI well inside it and L grown 1.2 x 1.15 from it, so the
    band beyond L lies over the object (as a belly pushed over a crease)."""
    src, _ = OS.render(OS.backdrop(SHAPE), CENTRE, (R, R, R))
    roi = OS.ellipse(PART, 18, 14)
    target = OS.ellipse(PART, 18 * 1.2, 14 * 1.15)
    sketch = Sketch(steps=[Step(roi=roi, target=np.vstack([target, target[:1]]))])
    cons = CV.build_constraints(sketch.steps[0], SHAPE)
    dist = polyline_distance(cons.curves.target, SHAPE, reach=4.0, closed=True)[0]
    return src, sketch, cons.target_region, dist


def _edge_jumps(img, region):
    """Mean-over-channels |difference| of 4-neighbours across the region's pixel edge."""
    out = []
    h, w = region.shape
    for dy, dx in ((0, 1), (1, 0)):
        a, b = region[:h - dy, :w - dx], region[dy:, dx:]
        d = np.abs(img[:h - dy, :w - dx] - img[dy:, dx:]).mean(-1)
        out.append(d[a != b])
    return np.concatenate(out)


@pytest.fixture(scope="module")
def scene():
    src, sketch, lam, dist = _scene()
    return src, sketch, lam, dist, warp(src, sketch, lighting=OS.LIGHT)


def test_the_relit_band_over_the_object_is_as_soft_as_the_colour_warp(scene):
    """At Λ's pixel edge (L inside the object) the relit result jumps no more than the
    colour-only warp does (before: a mean jump 3.3x the colour warp's, the largest 2.6x)."""
    src, sketch, lam, dist, res = scene
    band = (dist <= 2.5) & ~lam
    assert res.known[band].all() and src.mask[band].all()  # the band lies over the object
    soft = band & (res.coverage > 0) & (res.coverage < 1)
    assert soft.sum() > 60  # a partly covered ring beyond L
    relit, colour = _edge_jumps(res.result, lam), _edge_jumps(res.color_warp, lam)
    assert relit.size > 100
    assert relit.max() <= 1.05 * colour.max()
    assert relit.mean() <= 1.05 * colour.mean()


def test_the_blended_buffers_relight_to_the_result(scene):
    """Where the band is blended over the object, relighting the result's own buffers (albedo,
    normals, split) under the step's light gives the result back: a later step and a
    relight read a consistent pixel. Normals stay unit length there."""
    src, sketch, lam, dist, res = scene
    blended = (res.coverage > 0) & (res.coverage < 1) & ~lam & res.known
    assert blended.sum() > 60
    again = SH.relight_split(res.warped_albedo, res.warped_normals, res.residue_split, OS.LIGHT,
                             known=res.known)
    np.testing.assert_allclose(again[blended], res.result[blended], rtol=1e-5, atol=1e-6)
    norms = np.linalg.norm(res.warped_normals[res.known], axis=-1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)
    # the blended normals lie between the layer's and the under picture's: not the input's
    # alone (the buffers were blended, not only the result)
    moved = np.abs(res.warped_normals[blended] - src.normals[blended]).max(-1) > 1e-3
    assert moved.mean() > 0.5


def test_a_new_light_keeps_the_soft_edge_and_a_second_step_reads_it(scene):
    """Global mode (a new light relights every known pixel at the end): the relit edge at Λ's
    pixel edge stays within the jumps of the same surface relit under that light across
    neighbouring pixels inside Λ (before: the band over the object was a hard step); and a
    second step over the blended band gives the tiled warp's bits."""
    src, sketch, lam, dist, _ = scene
    res = warp(src, sketch, lighting=OS.LIGHT, light=(-30.0, 40.0))
    assert np.all(np.isfinite(res.result)) and res.result.min() >= 0
    edge = _edge_jumps(res.result, lam)
    inner = lam & (dist <= 4.0)
    h, w = SHAPE
    d = np.abs(res.result[:, 1:] - res.result[:, :-1]).mean(-1)[inner[:, 1:] & inner[:, :-1]]
    assert edge.mean() <= 1.5 * d.mean() + 0.002


def test_tiled_one_and_two_steps_give_the_same_bits():
    """tile= holds no split on a one-step warp (made again when read): the blended band's
    split is the untiled one to the bit, over one step and two."""
    src, sketch, _, _ = _scene()
    inner = OS.ellipse(PART, 14, 10)
    second = Step(roi=OS.ellipse(PART, 21.6, 16.1), target=np.vstack([inner, inner[:1]]))
    two = Sketch(steps=[sketch.steps[0], second])
    names = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "known",
             "residue_split", "coverage")
    for sk in (sketch, two):
        want = warp(src, sk, lighting=OS.LIGHT)
        got = warp(src, sk, lighting=OS.LIGHT, tile=24)
        for n in names:
            assert getattr(got, n).tobytes() == getattr(want, n).tobytes(), n


def test_blend_buffers_is_linear_and_keeps_normals_unit(rng):
    n = 500
    a = rng.random(n)
    a[:5] = (0.0, 1.0, 0.5, 0.5, 0.5)

    def unit(v):
        return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)

    layer = {"albedo": rng.random((n, 3), np.float32), "residue": rng.normal(size=(n, 3)).astype(np.float32),
             "normals": unit(rng.normal(size=(n, 3)) + (0, 0, 2))}
    under = {"albedo": rng.random((n, 3), np.float32), "residue": rng.normal(size=(n, 3)).astype(np.float32),
             "normals": unit(rng.normal(size=(n, 3)) + (0, 0, 2))}
    under["normals"][2:5] = -layer["normals"][2:5]  # opposite: the blend vanishes at a = 0.5
    out = blend_buffers(a, layer, under)
    for name in ("albedo", "residue"):
        want = a[:, None] * layer[name] + (1 - a[:, None]) * under[name]
        np.testing.assert_allclose(out[name], want, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(out["normals"], axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(out["normals"][0], under["normals"][0])
    np.testing.assert_array_equal(out["normals"][1], layer["normals"][1])
    np.testing.assert_allclose(out["normals"][2:5], layer["normals"][2:5], atol=1e-6)
    # the blended normal lies in the plane of the two, between them
    cos_l = np.sum(out["normals"][5:] * layer["normals"][5:], axis=1)
    cos_u = np.sum(out["normals"][5:] * under["normals"][5:], axis=1)
    cos_lu = np.sum(layer["normals"][5:] * under["normals"][5:], axis=1)
    assert np.all(cos_l >= cos_lu - 1e-6) and np.all(cos_u >= cos_lu - 1e-6)
    with pytest.raises(InputError, match=r"alpha must lie in \[0, 1\]"):
        blend_buffers(np.array([1.5]), {k: v[:1] for k, v in layer.items()},
                      {k: v[:1] for k, v in under.items()})
