"""The editor's GPU live preview under the ``scale`` depth model (the pipeline's default), in
Chromium, against Apply.

The page evaluates transport.depth's rule per screen pixel: the step's low-passed stretch from
its lattice (sent with the plan), the relief and the base membrane's gradient at W (sent once per
Ω, fixed arc and prefix: ``/api/gpu/relief``), the base plane's slopes. The agreement is measured
as tests/apps/test_editor_browser_gpu.py measures the ``keep`` model's (its helpers: 8-bit sRGB
codes over Λ ∪ Γ and the soft band along L, GPU read back against Apply resampled to the
display scale), with the same tolerances: 2/255 on average, 8/255 at the 99th percentile.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_editor_browser import (  # noqa: F401 - fixtures are used by name
    BROWSER,
    browser,
)
from test_editor_browser_gpu import (  # noqa: F401 - fixtures are used by name
    assert_band_agrees,
    compare,
    glossy,
    glossy_sketch,
    gpu_editor,
    gpu_picture,
    load_sketch,
    open_page,
    set_light,
    sketch_for,
    wait_gpu_drawn,
)

pytestmark = BROWSER


def _scale_step(page, res):
    """The plan's depth part and the pipeline's report of the last step (both under scale)."""
    plan = page.evaluate("window.rgbnwarpEditor.gpu.g.plan")
    assert plan["step"]["depth"] is not None and plan["step"]["depth"]["spacing"] > 0
    assert res.warp.report["steps"][-1]["depth"] is not None  # Apply used the scale model
    return plan


@pytest.mark.parametrize("kind", ["demo", "closed", "hermite", "two_steps"])
def test_gpu_preview_under_the_scale_depth_model_equals_apply_at_display_scale(browser, gpu_editor, kind):
    from rgbnwarp.apps.demo import render_scene

    shape = (480, 640)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn, depth="scale")
    context, page = open_page(browser, ed)
    assert page.locator("#depth").input_value() == "scale"
    load_sketch(page, sketch_for(kind, shape))
    band = {}
    mean, p99, res = compare(page, ed.session, shape, 1.0, stats=band)
    assert page.evaluate("window.rgbnwarpEditor.result.kind") == "gpu"
    assert res.warp.report["mode"] == "relit"
    _scale_step(page, res)
    assert mean <= 2.0 and p99 <= 8.0, (kind, mean, p99)
    assert_band_agrees(band, kind)
    assert page.errors == []
    context.close()


def test_the_scale_frame_is_not_the_keep_frame_and_the_depth_menu_switches_them(browser, gpu_editor):
    """The GPU's scale frame differs from its keep frame where the part grew (so the agreement
    above is the depth model's, not the paper's rule's), and the depth menu redraws on the GPU."""
    from rgbnwarp.apps.demo import render_scene

    shape = (240, 320)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn, depth="scale")
    context, page = open_page(browser, ed)
    load_sketch(page, sketch_for("demo", shape))
    scale, _ = gpu_picture(page, shape, 1.0)
    assert page.evaluate("window.rgbnwarpEditor.gpu.g.plan.step.depth") is not None
    page.select_option("#depth", "keep")
    page.wait_for_function("() => { const p = window.rgbnwarpEditor.gpu.g.plan; return p && p.step && !p.step.depth; }",
                           timeout=120_000)
    keep, _ = gpu_picture(page, shape, 1.0)
    assert page.evaluate("window.rgbnwarpEditor.result.kind") == "gpu"
    moved = np.abs(scale.astype(int) - keep.astype(int)).max(axis=2)
    assert np.count_nonzero(moved > 8) > 200, np.count_nonzero(moved > 8)
    page.select_option("#depth", "scale")
    page.wait_for_function("() => { const p = window.rgbnwarpEditor.gpu.g.plan; return p && p.step && !!p.step.depth; }",
                           timeout=120_000)
    again, _ = gpu_picture(page, shape, 1.0)
    assert np.abs(again.astype(int) - scale.astype(int)).max() <= 1
    assert page.errors == []
    context.close()


def test_gpu_preview_under_the_scale_depth_model_of_a_glossy_scene_under_a_new_light(browser, gpu_editor):
    shape = (320, 400)
    rgbn, lighting, geometry = glossy(shape)
    ed = gpu_editor(rgbn, depth="scale")
    context, page = open_page(browser, ed)
    load_sketch(page, glossy_sketch(lighting, geometry))
    wait_gpu_drawn(page)
    set_light(page, [-0.55, 0.25, 0.80])
    band = {}
    mean, p99, res = compare(page, ed.session, shape, 1.0, stats=band)
    plan = _scale_step(page, res)
    assert plan["mode"] == "global" and res.warp.report["mode"] == "global"
    assert mean <= 2.0 and p99 <= 8.0, (mean, p99)
    assert_band_agrees(band)
    assert page.errors == []
    context.close()


def test_a_drag_of_l_alone_asks_for_the_relief_once(browser, gpu_editor):
    """The relief depends on Ω, the fixed arc and the steps before: a change of L's bulge that
    keeps its ends reuses it (only the plan, with the new stretch, is asked for)."""
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import render_scene

    shape = (240, 320)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn, depth="scale")
    context, page = open_page(browser, ed)
    asked = []
    page.on("request", lambda r: asked.append(r.url) if "/api/gpu/relief" in r.url else None)
    sk = sketch_for("demo", shape)
    load_sketch(page, sk)
    first, _ = gpu_picture(page, shape, 1.0)
    key = page.evaluate("window.rgbnwarpEditor.gpu.g.relief.key")
    step = sk.steps[0]
    target = np.array(step.target, float)
    t = np.linspace(0.0, 1.0, len(target))
    bump = np.sin(np.pi * t) ** 2  # (0 at L's ends: they stay where they are)
    centre = target.mean(axis=0)
    target = target + 0.06 * (target - centre) * bump[:, None]
    moved = S.Sketch([S.Step(roi=step.roi, target=target, fixed=step.fixed, skeletons=step.skeletons)], sk.light)
    before = page.evaluate("window.rgbnwarpEditor.gpu.g.plan.sketchText")
    load_sketch(page, moved)
    page.wait_for_function("t => window.rgbnwarpEditor.gpu.g.plan.sketchText !== t", arg=before, timeout=120_000)
    second, _ = gpu_picture(page, shape, 1.0)
    assert page.evaluate("window.rgbnwarpEditor.gpu.g.relief.key") == key
    assert len(asked) == 1, asked
    assert np.abs(second.astype(int) - first.astype(int)).max() > 8  # (the picture did change)
    assert page.errors == []
    context.close()


@pytest.mark.slow
def test_gpu_preview_under_the_scale_depth_model_equals_apply_at_2560x1920(browser, gpu_editor):
    from rgbnwarp.apps.demo import render_scene

    shape = (1920, 2560)
    rgbn, _ = render_scene(shape)
    ed = gpu_editor(rgbn, depth="scale")
    context, page = open_page(browser, ed)
    load_sketch(page, sketch_for("demo", shape))
    band = {}
    mean, p99, res = compare(page, ed.session, shape, 0.4, stats=band)  # 1024 x 768, as a window shows it
    assert page.evaluate("window.rgbnwarpEditor.gpu.g.buffers.factor") == 2
    _scale_step(page, res)
    assert mean <= 2.0 and p99 <= 8.0, (mean, p99)
    assert_band_agrees(band)
    assert page.errors == []
    context.close()
