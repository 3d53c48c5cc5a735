"""The GPU preview's server half (rgbnwarp.apps.server.coefficients): reductions, the plan, the frames.

What the page's shaders compute from these is checked against Apply in the browser
(tests/apps/test_editor_browser_gpu.py); here, that the numbers they get are the pipeline's.
"""

from __future__ import annotations

import json
import struct
import warnings

import numpy as np
import pytest

from rgbnwarp import sketch as S
from rgbnwarp.errors import InputError, SketchError
from rgbnwarp.apps.server import EditorSession
from rgbnwarp.apps.server import coefficients as G

with warnings.catch_warnings():
    # Starlette prefers httpx2 and says so when it finds httpx (as tests/apps/test_server.py)
    warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
    from fastapi.testclient import TestClient

SHAPE = (120, 160)


def dent_sketch():
    """A short arc of a circular ROI around the demo's ball pushed in: Γ between them."""
    from test_editor_browser_gpu import sketch_for

    return json.loads(S.dumps(sketch_for("hermite", SHAPE)))


def naive_block_mean(a, f, weight=None):
    a = np.asarray(a, np.float64)
    flat = a.ndim == 2
    if flat:
        a = a[:, :, None]
    h, w = a.shape[:2]
    wgt = np.ones((h, w)) if weight is None else np.asarray(weight, np.float64)
    out = np.zeros((-(-h // f), -(-w // f), a.shape[2]))
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            ww = wgt[i * f:(i + 1) * f, j * f:(j + 1) * f]
            if ww.sum() > 0:
                out[i, j] = (a[i * f:(i + 1) * f, j * f:(j + 1) * f] * ww[:, :, None]).sum((0, 1)) / ww.sum()
    return out[:, :, 0] if flat else out


@pytest.mark.parametrize("shape", [(7, 9), (16, 16), (33, 20)])
@pytest.mark.parametrize("f", [1, 2, 4, 8])
def test_block_mean_is_the_mean_of_each_block_partial_ones_included(shape, f):
    rng = np.random.default_rng(1)
    a = rng.random(shape + (3,)).astype(np.float32)
    m = rng.random(shape) > 0.4
    np.testing.assert_allclose(G.block_mean(a, f), naive_block_mean(a, f), atol=2e-6)
    np.testing.assert_allclose(G.block_mean(a, f, weight=m), naive_block_mean(a, f, m), atol=2e-6)
    np.testing.assert_allclose(G.block_mean(a[:, :, 0], f), naive_block_mean(a[:, :, 0], f), atol=2e-6)


def test_reduced_buffers_average_albedo_and_normals_over_known_pixels():
    from rgbnwarp.apps.demo import render_scene

    rgbn, _ = render_scene(SHAPE)
    b = G.reduce_buffers(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, 4)
    known = b["colour"][:, :, 3] > 0.5
    np.testing.assert_array_equal(known, naive_block_mean(rgbn.mask.astype(float), 4) > 0.5)
    np.testing.assert_allclose(b["colour"][:, :, :3], naive_block_mean(rgbn.shaded, 4), atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(b["normals"][known, :3], axis=1), 1.0, atol=1e-5)
    assert not b["normals"][~known].any() and not b["albedo"][~known].any()
    ref = naive_block_mean(rgbn.albedo, 4, rgbn.mask)
    np.testing.assert_allclose(b["albedo"][known, :3], ref[known], atol=2e-6)
    plain = G.reduce_buffers(rgbn.shaded, None, None, rgbn.mask, 2)
    assert not plain["colour"][:, :, 3].any()


def test_a_frame_holds_the_header_and_float16_arrays_aligned():
    arr = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4) / 7
    data = G.frame({"kind": "x", "box": [0, 0, 3, 2]}, {"a": arr, "b": 2 * arr})
    (n,) = struct.unpack("<I", data[:4])
    assert (4 + n) % 8 == 0
    head = json.loads(data[4:4 + n])
    assert head["kind"] == "x" and [t["name"] for t in head["textures"]] == ["a", "b"]
    for t, ref in zip(head["textures"], (arr, 2 * arr)):
        got = np.frombuffer(data, "<f2", count=t["bytes"] // 2, offset=4 + n + t["offset"]).reshape(2, 3, 4)
        np.testing.assert_allclose(got, ref, rtol=1e-3)


# -- the plan ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def session():
    from rgbnwarp.apps.demo import render_scene

    from rgbnwarp.warp.options import WarpOptions

    s = EditorSession(options=WarpOptions(depth="keep"))  # the shaders' depth model
    s.open_rgbn(render_scene(SHAPE)[0], "demo")
    yield s
    s.close()


def demo_obj():
    from rgbnwarp.apps.demo import demo_sketch

    return json.loads(S.dumps(demo_sketch(SHAPE)))


def shader_field(step, q):
    """F, DF at pixel points q (N, 2) from the plan's numbers, by the lattice shader's formulas
    (static/gpu.js FS_LATTICE), in float64."""
    cx, cy, inv = step["norm"]
    u = (np.asarray(q, float) - [cx, cy]) * inv
    poly = np.asarray(step["poly"])
    F = u @ poly[:, :2].T + poly[:, 2]
    J = np.broadcast_to(poly[:, :2], (len(u), 2, 2)).copy()
    for ux, uy, w0, w1 in step["values"]:
        d = u - [ux, uy]
        r = np.hypot(d[:, 0], d[:, 1])
        F += np.stack([w0 * r**3, w1 * r**3], 1)
        g = 3 * r[:, None] * d
        J += np.stack([w0 * g, w1 * g], 1)
    for ux, uy, a0, a1, b00, b01, b10, b11 in step["hermite"]:
        d = u - [ux, uy]
        r2 = (d**2).sum(1) + 1e-300
        r = np.sqrt(r2)
        bd0, bd1 = b00 * d[:, 0] + b01 * d[:, 1], b10 * d[:, 0] + b11 * d[:, 1]
        F += np.stack([r * (a0 * r2 - bd0), r * (a1 * r2 - bd1)], 1)
        s0, s1 = (3 * a0 * r2 - bd0) / r, (3 * a1 * r2 - bd1) / r
        J[:, 0] += s0[:, None] * d - r[:, None] * [b00, b01]
        J[:, 1] += s1[:, None] * d - r[:, None] * [b10, b11]
    return F, J * inv


def test_the_plans_coefficients_are_the_fields(session):
    from rgbnwarp import constraints as CV
    from rgbnwarp.field import HBRBFField

    obj = demo_obj()
    p = G.plan(session, obj)
    assert p["mode"] == "relit" and p["step"]["index"] == 0 and p["prefix_key"] is None
    sk = session.sketch_from_json(obj)
    cons = CV.build_constraints(sk.steps[0], SHAPE)
    fld = HBRBFField.fit(cons.points, cons.displacements, cons.fixed)
    q = np.random.default_rng(0).uniform([0, 0], [SHAPE[1], SHAPE[0]], (300, 2))
    F, J = shader_field(p["step"], q)
    Fe, Je = fld.evaluate(q)
    np.testing.assert_allclose(F, Fe, atol=1e-9)
    np.testing.assert_allclose(J, Je, atol=1e-9)
    np.testing.assert_array_equal(p["step"]["lambda"], cons.curves.target_boundary)
    from rgbnwarp.constraints import rasterize_polygon

    np.testing.assert_array_equal(rasterize_polygon(np.asarray(p["step"]["omega"]), SHAPE), cons.source_region)
    x0, y0, x1, y1 = p["step"]["window"]
    ys, xs = np.nonzero(cons.target_region)
    assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    assert p["step"]["gamma"] is None and not cons.uncovered.any()
    assert p["lighting"] == list(session.estimated_lighting(sk.light).params())
    # the preview's own mode and light
    res, _ = session.compute(obj, kind="preview")
    assert res.report["mode"] == p["mode"]


def test_a_new_light_in_the_plan_is_global_modes(session):
    from rgbnwarp import light as SH

    obj = demo_obj()
    d = [-0.3, 0.5, 0.81]
    p = G.plan(session, obj, d)
    est = session.estimated_lighting(session.sketch_from_json(obj).light)
    import dataclasses

    new = dataclasses.replace(est, direction=np.array(d) / np.linalg.norm(d))
    assert p["mode"] == "global" and p["unshadow"]
    np.testing.assert_allclose(p["new_lighting"][:13], new.params()[:13], rtol=1e-12)
    assert tuple(p["carry"]) == SH.light_change_carry(est, new)
    seen = SH.visibility(session.rgbn.normals, session.rgbn.mask, est.direction)
    gain = SH.direct_gain(session.rgbn.shaded, session.rgbn.albedo, session.rgbn.normals, est,
                          mask=session.rgbn.mask, visibility=seen, saturated=session.rgbn.saturated)
    assert tuple(p["gain"]) == tuple(gain)


def test_the_sketchs_new_light_is_the_plans_without_a_light_direction(session):
    obj = demo_obj()
    d = [-0.3, 0.5, 0.81]
    given = G.plan(session, obj, d)
    from_sketch = G.plan(session, dict(obj, new_light={"direction": d}))
    assert from_sketch["mode"] == "global"
    assert from_sketch["new_lighting"] == given["new_lighting"] and from_sketch["carry"] == given["carry"]


# -- the scale depth model ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def scale_session():
    from rgbnwarp.apps.demo import render_scene

    s = EditorSession()  # the default depth model, scale
    s.open_rgbn(render_scene(SHAPE)[0], "demo")
    yield s
    s.close()


def pipeline_heights(monkeypatch, session, obj):
    """Apply's result of ``obj`` and the relief of each of its steps (transport.SourceHeight with
    its Stretch) as the pipeline computed them (warp.step._step_height, watched)."""
    import rgbnwarp.warp.step as WS

    seen = []
    real = WS._step_height

    def watch(state, geo):
        out = real(state, geo)
        seen.append(out)
        return out

    monkeypatch.setattr(WS, "_step_height", watch)
    res, _ = session.compute(obj, kind="full")
    monkeypatch.undo()
    return res, seen


def plan_stretch(depth, points):
    """(1/s, d log s/dx, d log s/drow) at pixel points (N, 2) from the plan's lattice, by the
    shader's Catmull-Rom (static/gpu.js stretchAt), in float64."""
    import base64

    nx, ny = depth["size"]
    lat = np.frombuffer(base64.b64decode(depth["lattice"]), "<f4").reshape(ny, nx).astype(np.float64)
    h = depth["spacing"]
    u = np.asarray(points, float) / h
    i = np.floor(u)
    f = u - i
    o = i.astype(int) - (np.asarray(depth["node0"]) + 1)

    def value(t):
        return 0.5 * np.stack([-t**3 + 2 * t**2 - t, 3 * t**3 - 5 * t**2 + 2, -3 * t**3 + 4 * t**2 + t, t**3 - t**2], 1)

    def slope(t):
        return 0.5 * np.stack([-3 * t**2 + 4 * t - 1, 9 * t**2 - 10 * t, -9 * t**2 + 8 * t + 1, 3 * t**2 - 2 * t], 1)

    wx, dx, wy, dy = value(f[:, 0]), slope(f[:, 0]), value(f[:, 1]), slope(f[:, 1])
    taps = lat[o[:, 1, None, None] + np.arange(4)[None, :, None], o[:, 0, None, None] + np.arange(4)[None, None, :]]
    v = np.einsum("na,nb,nab->n", wy, wx, taps)
    gx = np.einsum("na,nb,nab->n", wy, dx, taps) / h
    gy = np.einsum("na,nb,nab->n", dy, wx, taps) / h
    return np.stack([np.exp(-v), gx, gy], 1)


def relief_texture(data):
    (n,) = struct.unpack("<I", data[:4])
    head = json.loads(data[4:4 + n])
    x0, y0, x1, y1 = head["box"]
    tex = None
    if x1 > x0:
        tex = {t["name"]: np.frombuffer(data, "<f2", count=t["bytes"] // 2, offset=4 + n + t["offset"])
               .reshape(y1 - y0, x1 - x0, 4).astype(np.float64) for t in head["textures"]}
    return head, tex


def test_under_the_scale_depth_model_the_plans_stretch_is_the_pipelines(monkeypatch, scale_session):
    """The plan's stretch lattice is the one Apply's step builds (over the pipeline's window, with
    the soft outline's band), and the shader's spline through it gives Stretch.sample's values."""
    obj = demo_obj()
    p = G.plan(scale_session, obj)
    assert p["gpu"] is True and p["mode"] == "relit"
    depth = p["step"]["depth"]
    res, heights = pipeline_heights(monkeypatch, scale_session, obj)
    assert res.warp.report["steps"][0]["depth"]["stretch_sigma_px"] == pytest.approx(depth["sigma"], rel=1e-12)
    stretch = heights[0].stretch
    lattice, node0, spacing = stretch.nodes()
    assert (list(node0), spacing) == (depth["node0"], depth["spacing"])
    assert depth["size"] == [lattice.shape[1], lattice.shape[0]]
    x0, y0, x1, y1 = stretch.window
    rng = np.random.default_rng(3)
    q = np.stack([rng.integers(x0, x1, 400), rng.integers(y0, y1, 400)], 1)
    ref = np.stack([stretch.sample((int(x), int(y)), (1, 1))[0, 0] for x, y in q])
    got = plan_stretch(depth, q)
    # (the lattice travels as float32)
    np.testing.assert_allclose(got[:, 0], ref[:, 0], rtol=1e-6)
    np.testing.assert_allclose(got[:, 1:], ref[:, 1:], atol=1e-6 / spacing)
    assert np.abs(ref[:, 1:]).max() > 1e-3  # (the stretch does vary over the window)
    # keep, and a colour-only step, carry no depth
    assert "depth" not in G.plan(scale_session, obj, depth="keep")["step"]
    assert "depth" not in G.plan(scale_session, dict(obj, light=None))["step"]
    with pytest.raises(InputError, match="depth: 'keep' or 'scale', got 'flat'"):
        G.plan(scale_session, obj, depth="flat")


@pytest.mark.parametrize("f", [1, 2])
def test_the_relief_frame_is_the_pipelines(monkeypatch, scale_session, f):
    """The relief frame holds the SourceHeight Apply's step reads (relief, the membrane's
    gradient, known; the base plane), at f = 1 to float16, and at f = 2 as the block means
    over the known pixels (the normals' rule); its key is the plan's."""
    obj = demo_obj()
    _, heights = pipeline_heights(monkeypatch, scale_session, obj)
    hp = heights[0]
    head, frames = relief_texture(G.relief_map(scale_session, obj, None, f))
    tex, beyond = frames["relief"], frames["beyond"]
    assert head["key"] == G.plan(scale_session, obj)["step"]["depth"]["relief_key"]
    np.testing.assert_array_equal(head["base"], hp.base)
    x0, y0 = hp.origin
    hz, wz = hp.relief.shape
    tx0, ty0, tx1, ty1 = head["box"]
    # one texel of unknown around the relief's box
    assert (tx0, ty0) == (x0 // f - 1, y0 // f - 1) and (tx1, ty1) == (-(-(x0 + wz) // f) + 1, -(-(y0 + hz) // f) + 1)
    assert not tex[[0, -1], :, 3].any() and not tex[:, [0, -1], 3].any()
    big = np.zeros(((ty1 - ty0) * f, (tx1 - tx0) * f, 3))
    kn = np.zeros(big.shape[:2], bool)
    oy, ox = y0 - ty0 * f, x0 - tx0 * f
    big[oy:oy + hz, ox:ox + wz, 0] = hp.relief
    big[oy:oy + hz, ox:ox + wz, 1:] = hp.bend
    kn[oy:oy + hz, ox:ox + wz] = hp.known == 1
    cut = np.zeros(kn.shape)  # (code 2: the surface beyond the open L's cut)
    cut[oy:oy + hz, ox:ox + wz] = hp.known == 2
    known = naive_block_mean(kn.astype(float), f) > 0.5
    np.testing.assert_array_equal(tex[:, :, 3], known)
    ref = naive_block_mean(big, f, kn)
    np.testing.assert_allclose(tex[known, :3], ref[known], rtol=1e-3, atol=1e-5)
    assert not tex[~known].any()
    assert np.abs(ref[known, 0]).max() > 1.0  # (a relief of pixels, not zeros)
    there = ~known & (naive_block_mean(cut, f) > 0.5)
    assert there.sum() > 100  # (the demo's L is open: a surface beyond its cut)
    np.testing.assert_array_equal(beyond[:, :, 0], there)
    assert not beyond[:, :, 1:].any()


def test_the_relief_of_a_later_step_is_read_from_the_steps_before(monkeypatch, scale_session):
    """The second step's relief is integrated from the first step's warped normals (its Ω overlaps
    what the first moved), as in Apply; the key follows the prefix."""
    from rgbnwarp.apps.demo import demo_sketch

    sk = demo_sketch(SHAPE)
    st = sk.steps[0]
    centre = st.roi.mean(axis=0)
    small = S.Step(centre + (st.roi - centre) * 0.5, centre + (st.roi - centre) * 0.6, [], [], "auto")
    obj = json.loads(S.dumps(S.Sketch([st, small], sk.light)))
    _, heights = pipeline_heights(monkeypatch, scale_session, obj)
    hp = heights[1]
    mine, _ = G.step_relief(scale_session, obj)
    np.testing.assert_array_equal(mine.relief, hp.relief)
    np.testing.assert_array_equal(mine.bend, hp.bend)
    np.testing.assert_array_equal(mine.base, hp.base)
    # not the picture's own normals' relief
    alone = json.loads(S.dumps(S.Sketch([small], sk.light)))
    assert not np.array_equal(G.step_relief(scale_session, alone)[0].relief, hp.relief)
    p = G.plan(scale_session, obj)
    head, _ = relief_texture(G.relief_map(scale_session, obj, None, 1))
    assert head["key"] == p["step"]["depth"]["relief_key"]
    assert head["key"] != G.plan(scale_session, alone)["step"]["depth"]["relief_key"]


def test_the_relief_needs_a_relit_step(scale_session):
    with pytest.raises(InputError, match="the relief is read by a relit step only"):
        G.relief_map(scale_session, dict(demo_obj(), light=None), None, 1)
    with pytest.raises(InputError, match="the relief of the last step needs a sketch with a step"):
        G.relief_map(scale_session, dict(demo_obj(), steps=[]), None, 1)
    with pytest.raises(InputError, match=r"factor='3': must be a power of two"):
        G.relief_map(scale_session, demo_obj(), None, "3")


def test_plan_errors_name_the_input(session):
    obj = demo_obj()
    no_light = dict(obj, light=None)
    with pytest.raises(InputError, match="relighting under a new light needs the estimated light"):
        G.plan(session, no_light, [0, 0, 1])
    with pytest.raises(SketchError):
        G.plan(session, {"steps": [{"roi": [[0, 0]], "target": [[1, 1]]}]})
    with pytest.raises(InputError, match=r"factor='3': must be a power of two from 1 to 64"):
        G.picture_frame(session, "3")
    with pytest.raises(InputError, match="needs a sketch of two steps or more"):
        G.prefix_state(session, obj, None, 1)


def test_the_gamma_fill_is_the_pipelines(session):
    """A dent (L inside the ROI) uncovers Γ: the fill frame at f = 1 is Apply's result there
    (Telea's fill with its grain, from the background only)."""
    from rgbnwarp import constraints as CV

    obj = dent_sketch()
    cons = CV.build_constraints(session.sketch_from_json(obj).steps[0], SHAPE)
    assert cons.uncovered.sum() > 50
    data = G.gamma_fill(session, obj, None, 1)
    (n,) = struct.unpack("<I", data[:4])
    head = json.loads(data[4:4 + n])
    x0, y0, x1, y1 = head["box"]
    tex = np.frombuffer(data, "<f2", offset=4 + n).reshape(y1 - y0, x1 - x0, 4).astype(np.float32)
    res, _ = session.compute(obj, kind="full")
    g = cons.uncovered[y0:y1, x0:x1]
    filled = tex[:, :, 3] > 0
    # Γ off the object (and the object's old near field beyond Ω: the soft outline's, pipeline)
    assert filled[g & ~session.rgbn.mask[y0:y1, x0:x1]].all() and filled.sum() >= g.sum()
    # the fill as Apply has it where the soft outline's layer (compose.outline, beyond L) does
    # not cover it: the GPU draws no such layer (docs/editor-gpu.md, Limits)
    bare = filled & (res.warp.coverage[y0:y1, x0:x1] == 0)
    assert bare.sum() > 0.3 * filled.sum()
    from rgbnwarp.io.colour import linear_to_srgb8

    diff = np.abs(linear_to_srgb8(tex[:, :, :3]).astype(int)
                  - linear_to_srgb8(res.warp.result[y0:y1, x0:x1]).astype(int)).max(axis=2)[bare]
    # the 8-bit codes the page shows: the browser test's bounds (the fill reads a Γ grown by
    # the near field as the pipeline's does; Telea's march over it is not the pipeline's bit for bit)
    assert diff.mean() <= 2.0 and np.percentile(diff, 99) <= 8.0, (diff.mean(), np.percentile(diff, 99))
    assert list(G.plan(session, obj)["step"]["gamma"]) == [x0, y0, x1, y1]


def test_the_state_before_the_last_step_is_the_pipelines(session):
    from rgbnwarp import warp as pipeline
    from rgbnwarp.apps.demo import demo_sketch

    sk = demo_sketch(SHAPE)
    st = sk.steps[0]
    centre = st.roi.mean(axis=0)
    small = S.Step(centre + (st.roi - centre) * 0.5 - [20, 0], centre + (st.roi - centre) * 0.55 - [20, 0], [], [], "auto")
    two = S.Sketch([st, small], sk.light)
    obj = json.loads(S.dumps(two))
    assert G.plan(session, obj)["prefix_key"] is not None
    data = G.prefix_state(session, obj, None, 2)
    (n,) = struct.unpack("<I", data[:4])
    head = json.loads(data[4:4 + n])
    x0, y0, x1, y1 = head["box"]
    arrays = {t["name"]: np.frombuffer(data, "<f2", count=t["bytes"] // 2, offset=4 + n + t["offset"])
              .reshape(y1 - y0, x1 - x0, 4).astype(np.float32) for t in head["textures"]}
    ref = pipeline.warp(session.rgbn, S.Sketch([st], sk.light), lighting=session.estimated_lighting(sk.light),
                        depth="keep")
    colour = G.block_mean(ref.color_warp, 2)[y0:y1, x0:x1]
    np.testing.assert_allclose(arrays["colour"][:, :, :3], colour, rtol=2e-3, atol=1e-4)
    known = arrays["colour"][:, :, 3] > 0.5
    np.testing.assert_array_equal(known, (G.block_mean(ref.known.astype(np.float32), 2) > 0.5)[y0:y1, x0:x1])
    # albedo, normals and split multiplied by known (the page's textures)
    assert not arrays["albedo"][~known].any() and not arrays["split0"][~known].any()
    split = G.block_mean(ref.residue_split, 2, weight=ref.known)[y0:y1, x0:x1]
    np.testing.assert_allclose(arrays["split1"][known, :3], split[known, 3:6], rtol=2e-3, atol=1e-4)
    np.testing.assert_allclose(arrays["split2"][known, 3], split[known, 11], rtol=2e-3, atol=1e-4)


def test_the_routes_answer_with_the_token(session):
    from rgbnwarp.apps.server import create_app

    app = create_app(session, token="t")
    with TestClient(app, base_url="http://127.0.0.1") as client:
        assert client.post("/api/gpu/plan", json={"sketch": demo_obj()}).status_code == 401
        h = {"X-RGBNWarp-Token": "t"}
        r = client.post("/api/gpu/plan", json={"sketch": demo_obj()}, headers=h)
        assert r.status_code == 200 and r.json()["step"]["n_values"] > 10
        r = client.get("/api/gpu/buffers?factor=5", headers=h)
        assert r.status_code == 422 and "power of two" in r.json()["error"]
        r = client.get("/api/gpu/buffers?factor=2", headers=h)
        (n,) = struct.unpack("<I", r.content[:4])
        head = json.loads(r.content[4:4 + n])
        assert head["box"] == [0, 0, 80, 60] and head["factor"] == 2
        r = client.post("/api/gpu/relief", json={"sketch": demo_obj(), "factor": 2, "depth": "scale"}, headers=h)
        assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
        (n,) = struct.unpack("<I", r.content[:4])
        assert json.loads(r.content[4:4 + n])["kind"] == "relief"
        assert client.post("/api/gpu/relief", json={"sketch": demo_obj(), "factor": 2}).status_code == 401
        r = client.post("/api/gpu/plan", json={"sketch": demo_obj(), "light_direction": [1, 2]}, headers=h)
        assert r.status_code == 422 and "light_direction" in r.json()["error"]
        # read as every route of the app reads JSON: a key given twice is refused
        r = client.post("/api/gpu/plan", content=b'{"sketch": {}, "sketch": {}}',
                        headers={**h, "Content-Type": "application/json"})
        assert r.status_code == 422 and "not readable JSON" in r.json()["error"]
