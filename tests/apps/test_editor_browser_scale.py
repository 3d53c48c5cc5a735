"""The editor on a photo-sized picture: the preview shows what Apply gives, and Apply does not fold (issue 11).

The preview runs on a copy reduced to 256 px; with every length of the curve processing relative to
the drawing, its constraints are Apply's, scaled, so the two pictures agree in the deformed region.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from _browser import BROWSER, Editor, draw, expose_to_sketch, open_page, wait_for_result

pytestmark = [*BROWSER, pytest.mark.slow]

SHAPE = (1920, 2560)


@pytest.fixture
def big_editor():
    from rgbnwarp.apps.demo import render_scene
    from rgbnwarp.apps.server import EditorSession

    rgbn, _ = render_scene(SHAPE)
    session = EditorSession()
    session.open_rgbn(rgbn, "big demo")
    ed = Editor(session)
    yield ed
    ed.stop()


def test_preview_and_apply_agree_at_2560x1920_and_apply_does_not_fold(browser, big_editor):
    from rgbnwarp.apps.demo import demo_sketch

    context, page, _ = open_page(browser, big_editor.url)
    expose_to_sketch(page)

    sk = demo_sketch(SHAPE)
    step, light = sk.steps[0], sk.light
    draw(page, "r", np.vstack([step.roi, step.roi[:1]]))
    draw(page, "l", step.target)
    draw(page, "h", light.highlight[0])
    for stroke in light.midtone:
        draw(page, "m", stroke)
    wait_for_result(page, "preview")
    session = big_editor.session
    preview = session.get_result(page.evaluate("window.rgbnwarpEditor.result.id"))
    page.keyboard.press("Enter")
    wait_for_result(page, "full")
    full = session.get_result(page.evaluate("window.rgbnwarpEditor.result.id"))
    context.close()

    assert full.warp.report["mode"] == "relit" and full.warp.report["folded_pixels"] == 0
    assert preview.warp.report["folded_pixels"] == 0
    small = preview.warp.result
    h, w = small.shape[:2]
    reduced = cv2.resize(full.warp.result, (w, h), interpolation=cv2.INTER_AREA)
    # the deformed region of the preview, away from its edges (the seam and the silhouette)
    moved = np.abs(small - preview.rgbn.shaded).max(axis=2) > 0.02
    inner = cv2.erode(moved.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert inner.sum() > 500
    diff = np.abs(reduced - small).max(axis=2)[inner]
    assert float(np.mean(diff)) < 0.02 and float(np.percentile(diff, 95)) < 0.06, (
        float(np.mean(diff)), float(np.percentile(diff, 95)))
    # the same constraints, scaled: the sample counts match
    assert (preview.warp.report["n_values"], preview.warp.report["n_hermite"]) == (
        full.warp.report["n_values"], full.warp.report["n_hermite"])
