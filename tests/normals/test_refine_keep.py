"""Which result the shading refinement keeps: never one its own data term rates worse than the
silhouette's normals (normals/refine.py, ``RefineSettings.keep``)."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.light import Lighting, shade
from rgbnwarp.normals import RefineSettings, angular_error, estimate_normals
from rgbnwarp.normals import inflate as INF
from rgbnwarp.normals import refine as RF


def disc(n, radius):
    c = (n / 2 - 0.3, n / 2 + 0.2)
    yy, xx = np.mgrid[:n, :n].astype(np.float64)
    return (xx - c[0]) ** 2 + (yy - c[1]) ** 2 < radius * radius


LIGHT = Lighting(ambient=[0.05] * 3, direction=[-0.4, 0.3, 0.87], intensity=0.8)


def test_a_photo_the_silhouette_explains_keeps_the_silhouettes_normals():
    """Rendered from the inflated normals themselves: every other candidate fits worse (the scale
    search's bounded minimiser stops at 0.9996, not 1), so the inflated normals come back bit for bit."""
    mask = disc(100, 40.0)
    grey = np.repeat(np.where(mask[..., None], 0.5, 0.0), 3, axis=2).astype(np.float32)
    n0 = estimate_normals(grey, mask, lighting=LIGHT, refine=False).inflated
    albedo = np.repeat(np.where(mask[..., None], 0.7, 0.0), 3, axis=2).astype(np.float32)
    photo = shade(albedo, n0, LIGHT)
    res = estimate_normals(photo, mask, lighting=LIGHT)
    rep = res.report["refinement"]
    assert rep["ran"] and rep["kept"] == "inflated"
    assert rep["height_scale"] == 1.0 and rep["mean_change_deg"] == 0.0
    assert np.array_equal(res.rgbn.normals, res.inflated)
    assert rep["data_error_after"] == rep["data_error_before"] < 1e-6
    assert min(rep["data_error_trail"][1:]) > rep["data_error_before"]
    # the last iterate (the old behaviour) moves away from the exact normals
    last = estimate_normals(photo, mask, lighting=LIGHT, settings=RefineSettings(keep="last"))
    assert last.report["refinement"]["kept"] == "refined"
    assert np.abs(last.rgbn.normals - n0).max() > 1e-5


@pytest.mark.parametrize("keep", ["data", "rms", "last"])
def test_the_kept_candidate_is_the_best_by_its_rule(keep):
    rng = np.random.default_rng(3)
    mask = disc(40, 15.0)
    h = INF.solve_poisson(mask)
    z, dz = INF.profile_height(h, 0.5, 1.0, float(h.max()))
    hx, hy = INF.height_gradient(h, mask)
    gx, gy = dz * hx, dz * hy
    n = INF.gradient_to_normals(0.7 * gx, 0.7 * gy, mask)  # a flatter truth, with paint
    d = np.array(LIGHT.direction)
    Y = 0.05 + 0.8 * np.maximum((n * d).sum(-1), 0.0) * np.where(rng.random(mask.shape) < 0.2, 0.5, 1.0)
    delta, info = RF.refine_height(mask, gx, gy, Y, mask.astype(float), 0.05, 0.8, d,
                                   RefineSettings(keep=keep))
    errors, rms = info["data_error_trail"], info["data_rms_trail"]
    assert len(errors) == len(rms) == info["iterations"] + 2
    if keep == "data":
        assert info["data_error_after"] == min(errors)
    elif keep == "rms":
        assert info["data_rms_after"] == min(rms)
    else:
        assert info["data_error_after"] == errors[-1]
    assert info["data_error_refined"] == errors[-1] and info["data_rms_refined"] == rms[-1]
    if info["kept"] == "inflated":
        assert not delta.any() and info["height_scale"] == 1.0


def test_data_error_is_the_energys_data_term():
    """``sqrt(2 E_data)``: the energy with the prior and the smoothness switched off, to 1e-12."""
    rng = np.random.default_rng(5)
    mask = disc(30, 11.0)
    L, index, rows, cols, _ = INF._laplacian(mask)
    Dx, Dy = RF.difference_operators(index, rows, cols)
    k = rows.size
    data = {"g0x": rng.normal(0, 0.4, k), "g0y": rng.normal(0, 0.4, k), "Y": rng.uniform(0.1, 0.9, k),
            "w": rng.uniform(0.5, 1.0, k), "A": np.full(k, 0.05), "G": 0.8,
            "d": np.asarray(LIGHT.direction, float)}
    x = rng.normal(0, 0.2, k)
    s = RefineSettings(prior=0.0, smooth=0.0, darker=0.3)
    e_data = RF.energy_and_gradient(x, (Dx, Dy, L), data, s)[0]
    assert RF._data_error(x, (Dx, Dy, L), data, s) == pytest.approx(np.sqrt(2 * e_data), rel=1e-12)


def test_demo_ball_reports_a_shading_error_that_goes_down():
    """The demo's textured ball: the refinement's shading error never rises (it rose 0.199 ->
    0.209 when the symmetric RMS was printed); with keep="rms" the true sphere's inflation is kept."""
    rgbn, _ = render_scene()
    kw = dict(saturated=rgbn.saturated, light_strokes=demo_sketch().light)
    res = estimate_normals(rgbn.shaded, rgbn.mask, **kw)
    rep = res.report["refinement"]
    assert rep["data_error_after"] <= rep["data_error_before"]
    assert rep["data_error_after"] == min(rep["data_error_trail"])
    by_rms = estimate_normals(rgbn.shaded, rgbn.mask, settings=RefineSettings(keep="rms"), **kw)
    rrep = by_rms.report["refinement"]
    assert rrep["data_rms_after"] <= rrep["data_rms_before"]
    assert angular_error(by_rms.rgbn.normals, rgbn.normals, rgbn.mask).mean() < 1.0  # 0.44 deg


def test_unknown_keep_rule_is_refused():
    with pytest.raises(InputError, match=r"keep must be one of 'data', 'rms', 'last', got 'best'"):
        RefineSettings(keep="best")
