"""Γ's fill (rgbnwarp.compose.fill, issue 25 item 3): the membrane against the exact harmonic
solution and its kernels against their NumPy twins, Γ's statistics against a known
background, no negative or non-finite value in any output, and the contact shadow moving with
the object."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import naive
import outline_scenes as OS
from rgbnwarp import compose as C
from rgbnwarp.compose import _kernels as K
from rgbnwarp.compose.fill import membrane
from rgbnwarp.io.image import RGBNImage
from rgbnwarp.warp.run import warp


def _problem(rng, h=37, w=45):
    kind = np.ones((h, w), np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    kind[((xx - 20) / 13.0) ** 2 + ((yy - 17) / 10.0) ** 2 < 1] = 2
    kind[((xx - 22) / 5.0) ** 2 + ((yy - 18) / 4.0) ** 2 < 1] = 0  # an object inside Γ
    kind[:, -3:] = 0
    u = np.where((kind == 1)[..., None], rng.random((h, w, 2)), 0.0)
    return u, kind


def test_membrane_kernels_equal_their_numpy_twins(rng):
    u, kind = _problem(rng)
    u[kind == 2] = rng.random((int((kind == 2).sum()), 2))
    b = rng.standard_normal(u.shape) * 0.01
    rows, cols = np.nonzero(kind == 2)
    even = (rows + cols) % 2 == 0
    order = np.concatenate([np.flatnonzero(even), np.flatnonzero(~even)])
    rows, cols = rows[order].astype(np.int64), cols[order].astype(np.int64)
    got = u.copy()
    K.membrane_sweeps_kernel(got, kind, b, rows, cols, int(even.sum()), 7)
    np.testing.assert_allclose(got, naive.membrane_sweeps(u, kind, b, 7), rtol=0, atol=1e-14)
    res = np.zeros_like(u)
    K.membrane_residual_kernel(u, kind, b, rows, cols, res)
    np.testing.assert_allclose(res, naive.membrane_residual(u, kind, b), rtol=0, atol=1e-14)
    H, W = 19, 23
    cb, ck = np.empty((H, W, 2)), np.empty((H, W), np.uint8)
    K.restrict_kernel(res, kind, cb, ck)
    wb, wk = naive.restrict(res, kind)
    np.testing.assert_array_equal(ck, wk)
    np.testing.assert_allclose(cb[ck == 2], wb[wk == 2], rtol=0, atol=1e-14)
    ce = rng.standard_normal((H, W, 2))
    fine = u.copy()
    K.prolong_add_kernel(ce, ck, fine, kind)
    np.testing.assert_allclose(fine, naive.prolong_add(ce, ck, u, kind), rtol=0, atol=1e-14)
    cu, ck = np.empty((H, W, 2)), np.empty((H, W), np.uint8)
    K.coarsen_kernel(u, kind, cu, ck)
    wu, wk = naive.coarsen(u, kind)
    np.testing.assert_array_equal(ck, wk)
    np.testing.assert_allclose(cu[ck == 1], wu[wk == 1], rtol=0, atol=1e-15)
    cu[ck != 1] = rng.random((int((ck != 1).sum()), 2))
    fine = u.copy()
    K.refine_kernel(cu, ck, fine, kind)
    np.testing.assert_allclose(fine, naive.refine(cu, ck, u, kind), rtol=0, atol=1e-14)


def test_the_pyramid_membrane_is_the_harmonic_solution(rng):
    """A pyramid guess and two multigrid V-cycles: within 1e-3 of the data's range of the
    exact discrete harmonic fill (a sparse direct solve), never outside the data's range."""
    u, kind = _problem(rng, 61, 83)
    # smooth data, as the fill gives it (the background's local mean)
    u = np.stack([cv2.GaussianBlur(u[..., k], (0, 0), 3.0) for k in range(2)], axis=-1)
    u[kind != 1] = 0.0
    want = naive.harmonic_fill(u, kind)
    got = membrane(u.copy(), kind)
    free = kind == 2
    assert np.abs(got[free] - want[free]).max() < 1e-3 * (u[kind == 1].max() - u[kind == 1].min())
    lo, hi = u[kind == 1].min(axis=0), u[kind == 1].max(axis=0)
    assert np.all(got[free] >= lo - 1e-12) and np.all(got[free] <= hi + 1e-12)
    # a linear ramp is harmonic: reproduced (with data all round; a side without data
    # meets the membrane at a right angle, which a ramp does not)
    kind = np.where(kind == 0, 1, kind).astype(np.uint8)
    yy, xx = np.mgrid[0:61, 0:83].astype(np.float64)
    ramp = np.stack([0.2 + 0.01 * xx, 0.5 - 0.004 * yy], axis=-1)
    out = membrane(np.where((kind == 1)[..., None], ramp, 0.0), kind)
    np.testing.assert_allclose(out[free], ramp[free], atol=2e-4)


def _gamma_case(background, sx=0.8, margin=8.0):
    h, w = background.shape[:2]
    centre, r = (w / 2, h / 2), min(h, w) / 4
    src, truth, sketch, _ = OS.edit(background, centre, r, sx, 1.0, margin=margin)
    return src, truth, sketch


def _stats(res, src, truth):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from outline import gamma_stats

    return gamma_stats(res, src.shaded, src.mask, truth.shaded)


@pytest.mark.parametrize("texture, error_ratio", [(0.03, 0.5), (0.08, 0.85)])
def test_gamma_looks_like_a_known_background(texture, error_ratio):
    """An ellipsoid over a rendered backdrop (a lit plane, its gradient and its grain),
    squeezed to 0.8 of its width: Γ's error against the true background at most
    ``error_ratio`` of a flat fill's (0.8 and under where the gradient outweighs the grain:
    benchmarks/outline.py, table 2), its grain and its chroma grain within 1.5x the
    surrounding background's; OpenCV's inpainting (telea) has chroma grain ten times it. With
    the grain taken off both pictures, at most 0.8 of a flat fill's; pixel by pixel, no worse
    than the true background's structure with another draw of its grain."""
    src, truth, sketch = _gamma_case(OS.backdrop((160, 200), texture=texture))
    res = warp(src, sketch, lighting=OS.LIGHT)
    s = _stats(res, src, truth)
    assert s["gamma_px"] > 1500
    assert s["error_ratio"] <= error_ratio
    assert s["structure_ratio"] <= 0.8  # the background's structure, its grain taken off
    # no fill as grainy as its surroundings does better pixel by pixel than the true
    # background's structure with another draw of its grain: the fill is at that floor or under
    from outline import ideal_ratio

    ideal = ideal_ratio(truth.shaded, OS.backdrop((160, 200), seed=4, texture=texture), res, src.shaded, src.mask)
    assert s["error_ratio"] <= ideal, (s, ideal)
    assert 1 / 1.5 <= s["noise_ratio"] <= 1.5 and 1 / 1.5 <= s["chroma_ratio"] <= 1.5, s
    old = _stats(warp(src, sketch, lighting=OS.LIGHT, fill="telea"), src, truth)
    assert old["chroma_ratio"] > 10


@pytest.mark.data
def test_gamma_looks_like_a_photographed_background(data_dir):
    """The same object over real photographed backgrounds (DiLiGenT ball_full16's table and
    its edge, the mean of its 12 photos): error at most 0.8 of a flat fill's (0.85 on the
    cloth, whose grain outweighs its gradient), at most 0.8 with the grain taken off, grain
    and chroma grain within 1.5x."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from outline import photo_backgrounds

    backgrounds = photo_backgrounds(data_dir)
    for name in ("photo: table", "photo: table edge", "photo: cloth"):
        src, truth, sketch = _gamma_case(backgrounds[name])
        s = _stats(warp(src, sketch, lighting=OS.LIGHT), src, truth)
        # the cloth's grain outweighs its gradient: 0.82 pixel by pixel (benchmarks/outline.py)
        assert s["error_ratio"] <= (0.85 if name == "photo: cloth" else 0.8), (name, s)
        assert s["structure_ratio"] <= 0.8, (name, s)
        assert 1 / 1.5 <= s["noise_ratio"] <= 1.5 and 1 / 1.5 <= s["chroma_ratio"] <= 1.5, (name, s)


def _shell(shape, centre, ra, rb, d0, d1):
    from rgbnwarp.compose.outline import polyline_distance

    dist = polyline_distance(OS.ellipse(centre, ra, rb, 2048), shape, reach=d1 + 1, closed=True)[0]
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    out = ((xx - centre[0]) / ra) ** 2 + ((yy - centre[1]) / rb) ** 2 > 1
    return out & (dist >= d0) & (dist < d1)


@pytest.mark.parametrize("margin", [8.0, 0.0])
def test_the_contact_shadow_moves_with_the_object(margin):
    """An object with its own soft contact shadow, squeezed to 0.8 of its width, the ROI
    8 px out (the shadow inside it) or on the outline (the shadow beyond it): next to the new
    outline the result is about as dark as the truth (within 20 % of the shadow's depth there:
    the warp squeezes the shadow's profile with the object, the truth does not), and where
    the old outline was no shadow is left (within 10 % of the background)."""
    shape = (160, 200)
    bg = np.full(shape + (3,), 0.3, np.float32) * np.array([0.95, 1.0, 1.08], np.float32)
    centre, r = (100.0, 80.0), 40.0
    src, truth, sketch, _ = OS.edit(bg, centre, r, 0.8, 1.0, margin=margin)
    res = warp(src, sketch, lighting=OS.LIGHT)
    near = _shell(shape, centre, 0.8 * r, r, 0.5, 2.5)
    lum = lambda a: np.asarray(a, np.float64)[..., 1]  # noqa: E731
    depth = bg[0, 0, 1] - lum(truth.shaded)[near].mean()
    assert depth > 0.05  # there is a shadow to move
    assert abs(lum(res.result)[near].mean() - lum(truth.shaded)[near].mean()) < 0.2 * depth
    old = _shell(shape, centre, r, r, 0.5, 2.5) & (np.abs(np.mgrid[0:160, 0:200][1] - centre[0]) > 0.9 * r)
    assert abs(lum(res.result)[old].mean() - bg[0, 0, 1]) < 0.1 * bg[0, 0, 1]
    # (before, with the hard composite: the shadow stayed at the old outline)
    hard = warp(src, sketch, lighting=OS.LIGHT, outline=0.0, fill="telea")
    if margin == 0.0:
        assert bg[0, 0, 1] - lum(hard.result)[old].mean() > 0.5 * depth


# -- never a value below 0, never NaN --------------------------------------------------------

LIGHT_OUTPUTS = ("result", "color_warp", "warped_albedo", "seam", "coverage")


def _check_outputs(res):
    for name in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "coverage", "residue_split"):
        a = getattr(res, name)
        if a is None:
            continue
        a = np.asarray(a)
        assert np.all(np.isfinite(a)), name
        if name in LIGHT_OUTPUTS:
            assert a.min() >= 0, (name, float(a.min()))
        elif name == "residue_split":
            assert a[..., :9].min() >= 0, name  # the ratios (e is a signed ulp correction)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sx=st.floats(0.6, 1.3), sy=st.floats(0.7, 1.25), margin=st.floats(-2.0, 10.0),
       level=st.sampled_from([0.0, 0.0008, 0.02, 0.4]), texture=st.floats(0.0, 0.6),
       quantise=st.booleans(), fill=st.sampled_from(["membrane", "telea", "ns", "none"]),
       relit=st.booleans(), seed=st.integers(0, 50))
@example(sx=1.125, sy=0.71875, margin=9.0, level=0.4, texture=0.5, quantise=False, fill="membrane",
         relit=False, seed=2)  # a dark patch's texture over a brighter membrane overshot the picture
def test_no_output_is_ever_negative_or_nan(sx, sy, margin, level, texture, quantise, fill, relit, seed):
    """Squeezes and stretches over black, near-black (8-bit codes 0 and 1) and bright,
    grainy backdrops: no array of the result holds a negative value where it holds light or a
    mask, and none holds a NaN or an infinity."""
    shape = (72, 88)
    bg = OS.backdrop(shape, seed=seed, level=max(level, 1e-9), texture=texture) if level else \
        np.zeros(shape + (3,), np.float32)
    bg = np.clip(bg, 0, None)
    if quantise:
        bg = np.floor(bg * 255) / 255
    centre, r = (44.0, 36.0), 18.0
    src, _, sketch, _ = OS.edit(bg.astype(np.float32), centre, r, sx, sy, margin=margin)
    if quantise:
        src = RGBNImage(src.albedo, src.normals, np.floor(src.shaded * 255).astype(np.float32) / 255,
                        mask=src.mask)
    res = warp(src if relit else src.shaded, sketch, fill=fill,
               **({"lighting": OS.LIGHT} if relit else {}))
    _check_outputs(res)
    # nothing comes out brighter than the picture held (colour only: no relighting)
    top = float(np.asarray(src.shaded).max())
    assert np.asarray(res.color_warp).max() <= 1.02 * top + 1e-6


@pytest.mark.slow
def test_no_negative_value_in_any_output_on_real_photos(data_dir):
    """DiLiGenT pot1 squeezed (issue 25: 802 negative pixels of result.npy before), cat and
    ball too, every fill: every output array, the files written included."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from outline import diligent, squeeze_sketch

    from rgbnwarp.io.result import save_result

    for obj, photo, rgbn, strokes in diligent(data_dir, [("pot1", "020"), ("cat", "001"), ("ball", "044")]):
        sketch = squeeze_sketch(rgbn.mask, strokes)
        for fill in ("membrane", "telea"):
            res = warp(rgbn, sketch, fill=fill)
            _check_outputs(res)
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            written = save_result(res, Path(tmp) / "out", float_arrays=True)
            for name, path in written.items():
                if name.endswith(".npy"):
                    a = np.load(path)
                    assert np.all(np.isfinite(a)), name
                    if name[:-4] in LIGHT_OUTPUTS + ("uncovered",):
                        assert a.min() >= 0, name


# -- the fill's own contract ---------------------------------------------------------------


def test_membrane_fill_changes_only_gamma_and_keeps_a_black_background_black():
    h, w = 60, 80
    image = np.zeros((h, w, 3), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    old = (xx - 40) ** 2 + (yy - 30) ** 2 < 20 ** 2
    new = (xx - 40) ** 2 + (yy - 30) ** 2 < 12 ** 2
    image[old] = 0.7
    gamma = old & ~new
    out = C.fill_uncovered(image, gamma, "membrane", exclude=new)
    assert out[~gamma].tobytes() == image[~gamma].tobytes()
    assert np.all(out[gamma] == 0.0)  # nothing but black around it: black
    grey = (0.2 + 0.01 * np.random.default_rng(1).standard_normal((h, w))).astype(np.float32)
    g = C.fill_uncovered(grey, gamma, "membrane", exclude=new)
    assert g.shape == (h, w) and abs(g[gamma].mean() - 0.2) < 0.005 and g.min() >= 0


def test_the_mask_keeps_the_object_out_of_the_fill():
    """avoid=: pixels the mask calls object (outside Λ) feed nothing while enough background
    is left; when nothing else is left they do."""
    h, w = 60, 80
    image = np.full((h, w, 3), 0.1, np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    gamma = (np.abs(xx - 40) < 6) & (np.abs(yy - 30) < 12)
    handle = (np.abs(xx - 49) < 3) & (np.abs(yy - 30) < 20)  # the object's other part, beside Γ
    image[handle] = 0.9
    plain = C.fill_uncovered(image, gamma, "membrane")
    masked = C.fill_uncovered(image, gamma, "membrane", avoid=handle)
    assert plain[gamma].mean() > 0.15  # the bright part bleeds in
    assert abs(masked[gamma].mean() - 0.1) < 0.002
    everything = np.ones((h, w), bool)
    assert C.fill_uncovered(image, gamma, "membrane", avoid=everything)[gamma].mean() > 0.15
