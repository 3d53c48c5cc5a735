"""The fused warp step (rgbnwarp.transport.step, paper section 6) against the separate
transport functions and the NumPy twin."""

from __future__ import annotations

import numpy as np
import pytest

import naive
import rgbnwarp.transport.step  # noqa: F401 (private names under test)
from rgbnwarp import compose as C
from rgbnwarp import transport as T
from rgbnwarp.errors import InputError


def relit_scene(rng, shape=(40, 50)):
    """Buffers known on a disc, with a real shading model, and a lighting."""
    from rgbnwarp import light as SH

    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (x - 24.0) / 16.0, -(y - 20.0) / 16.0
    known = u * u + v * v < 1.0
    nz = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, 1.0))
    normals = np.where(known[..., None], np.stack([u, v, nz], axis=-1), 0.0).astype(np.float32)
    normals[known & (nz == 0)] = [1.0, 0.0, 0.0]
    albedo = np.where(known[..., None], rng.uniform(0.2, 0.9, (h, w, 3)), 0.0).astype(np.float32)
    lighting = SH.Lighting(ambient=[0.05, 0.06, 0.07], direction=[0.3, 0.5, 0.81], intensity=0.9,
                           specular=0.4, shininess=25.0)
    shaded = (SH.shade(albedo, normals, lighting) + rng.normal(0, 0.01, (h, w, 3))).astype(np.float32)
    residue = np.where(known[..., None], SH.residue(shaded, albedo, normals, lighting), 0.0)
    src = T.RelitBuffers(shaded, (shaded + 0.01).astype(np.float32), albedo,
                         residue.astype(np.float32), normals, known)
    return src, lighting


def step_inputs(rng, shape=(22, 30)):
    F = rng.normal(0.0, 2.0, size=shape + (2,))
    F[0, :2] = [[-60.0, 0.0], [0.0, 70.0]]  # reads beyond the picture
    J = rng.normal(0.0, 0.2, size=shape + (2, 2))
    J[2, 2:5, 1, 1] = -1.6  # folds
    region = rng.random(shape) > 0.25
    region[0, :2] = True
    region[2, 2:5] = True
    return F, J, region


@pytest.mark.parametrize("prev_is_color", [True, False])
def test_fused_relit_step_equals_the_separate_functions(rng, prev_is_color):
    """warp_relit_step gives the bits of warp_colors, warp_masked, warp_normals and paste
    one after the other (the warped previous result in ``result``, for the relight to replace)."""
    D = T

    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    dst = src.copy()
    outside, min_det, n_folded = T.warp_relit_step(src, dst, F, J, region, origin=origin,
                                                   prev_is_color=prev_is_color)

    m = D.identity_map(region.shape, origin=origin) + F
    jac = J + np.eye(2)
    color_w, out_w = D.warp_colors(src.color, m, region=region)
    prev_w = color_w if prev_is_color else D.warp_colors(src.result, m, region=region)[0]
    material = np.concatenate([src.albedo, src.residue], axis=2)
    material_w, known_w = D.warp_masked(material, src.known, m, region=region)
    normals_w = D.warp_normals(src.normals, m, jac, known=src.known, region=region)
    known_w &= (normals_w != 0).any(axis=2)
    want = src.copy()
    C.paste(want.result, prev_w, region, origin=origin, out=want.result)
    C.paste(want.color, color_w, region, origin=origin, out=want.color)
    C.paste(want.albedo, np.ascontiguousarray(material_w[:, :, :3]), region, origin=origin,
            out=want.albedo)
    C.paste(want.residue, np.ascontiguousarray(material_w[:, :, 3:]), region, origin=origin,
            out=want.residue)
    C.paste(want.normals, normals_w, region, origin=origin, out=want.normals)
    C.paste(want.known, known_w, region, origin=origin, out=want.known)
    for name in ("color", "result", "albedo", "residue", "normals", "known"):
        assert getattr(dst, name).tobytes() == getattr(want, name).tobytes(), name
    np.testing.assert_array_equal(outside, out_w & region)
    assert outside[0, :2].all()
    assert (min_det, n_folded) == D.fold_count(jac, region, warn=False) and n_folded >= 3
    # the state outside the window, and in it off Λ, is the source's
    off = np.ones(src.known.shape, bool)
    off[9:31, 12:42][region] = False
    assert dst.result[off].tobytes() == src.result[off].tobytes()
    # both known and unknown pixels of Λ are exercised
    sub = dst.known[9:31, 12:42] & region
    assert sub.sum() > 100 and (region & ~dst.known[9:31, 12:42]).sum() > 20


def test_fused_relit_step_matches_the_numpy_twin(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    dst = src.copy()
    T.warp_relit_step(src, dst, F, J, region, origin=origin, prev_is_color=False)
    twin = naive.warp_relit_step_deform({n: getattr(src, n) for n in T.step._BUFFER_NAMES}, F, J,
                                        region, origin, None, prev_is_color=False)
    np.testing.assert_array_equal(dst.known, twin["known"])
    for name in ("color", "result", "albedo", "residue", "normals"):
        np.testing.assert_allclose(getattr(dst, name), twin[name], atol=2e-6, rtol=0, err_msg=name)


def _split_of(src, lighting):
    from rgbnwarp import light as SH

    return SH.split_residue(src.color, src.albedo, src.normals, lighting, src.known)


@pytest.mark.parametrize("prev_is_color", [True, False])
def test_fused_split_equals_the_separate_split_step(rng, prev_is_color):
    """The residue split carried in the step's pass has the bits of warp_split_step (known
    corners only, neutral where nothing known is read), and the other buffers are unchanged."""
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    split = _split_of(src, lighting)
    want = T.warp_split_step(split.copy(), src.known, F, region, origin=origin)
    plain, fused = src.copy(), src.copy()
    T.warp_relit_step(src, plain, F, J, region, origin=origin, prev_is_color=prev_is_color)
    got = split.copy()
    T.warp_relit_step(src, fused, F, J, region, origin=origin, prev_is_color=prev_is_color, split=got)
    assert got.tobytes() == want.tobytes()
    for name in T.step._BUFFER_NAMES:
        assert getattr(fused, name).tobytes() == getattr(plain, name).tobytes(), name
    # both transported and neutral pixels of Λ are exercised, and off Λ the split is untouched
    win = got[9:31, 12:42][region]
    neutral = (win == T.step.NEUTRAL_SPLIT).all(axis=1)
    assert neutral.sum() > 20 and (~neutral).sum() > 100
    off = np.ones(src.known.shape, bool)
    off[9:31, 12:42][region] = False
    assert got[off].tobytes() == split[off].tobytes()


def test_fused_split_matches_the_numpy_twin(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    origin = (12, 9)
    split = _split_of(src, lighting)
    twin = naive.warp_split_deform(split, src.known, F, region, origin)
    T.warp_relit_step(src, src.copy(), F, J, region, origin=origin, split=split)
    np.testing.assert_allclose(split, twin, atol=2e-6, rtol=0)


def test_fused_split_refuses_a_bad_split(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    with pytest.raises(InputError, match=r"split must be a writable C-contiguous float32 array of "
                                         r"shape \(40, 50, 12\) \(light.split_residue\), got float64"):
        T.warp_relit_step(src, src.copy(), F, J, region, split=np.ones((40, 50, 12)))
    with pytest.raises(InputError, match=r"got float32 \(40, 50, 3\)"):
        T.warp_relit_step(src, src.copy(), F, J, region, split=np.ones((40, 50, 3), np.float32))


def test_fused_relit_step_refuses_aliased_or_bad_buffers(rng):
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    with pytest.raises(InputError, match=r"dst.color shares memory with src.color"):
        T.warp_relit_step(src, src, F, J, region)
    bad = src.copy()
    bad.normals = bad.normals.astype(np.float64)
    with pytest.raises(InputError, match=r"dst.normals must be a C-contiguous float32 array of shape "
                                         r"\(40, 50, 3\) \(written in place\), got float64"):
        T.warp_relit_step(src, bad, F, J, region)
    with pytest.raises(InputError, match=r"window 30x22 at \(x=30, y=0\) does not fit inside the 50x40"):
        T.warp_relit_step(src, src.copy(), F, J, region, origin=(30, 0))
    with pytest.raises(InputError, match=r"window 30x22 at \(x=0, y=30\) does not fit"):
        T.warp_relit_step(src, src.copy(), F, J, region, origin=(0, 30))


def _corners_box(F, region, origin, shape):
    """NumPy twin of read_box: the bilinear corners _bilinear_corners gives, over Λ."""
    h, w = shape
    rr, cc = np.nonzero(region)
    x = origin[0] + cc + F[rr, cc, 0]
    y = origin[1] + rr + F[rr, cc, 1]
    xs, ys = np.clip(x, 0.0, w - 1.0), np.clip(y, 0.0, h - 1.0)
    xa = np.minimum(np.floor(xs).astype(int), max(w - 2, 0))
    ya = np.minimum(np.floor(ys).astype(int), max(h - 2, 0))
    xb, yb = np.minimum(xa + 1, w - 1), np.minimum(ya + 1, h - 1)
    return int(xa.min()), int(ya.min()), int(xb.max()) + 1, int(yb.max()) + 1


@pytest.mark.parametrize("relit", [True, False])
def test_a_step_on_a_box_of_the_picture_gives_the_whole_picture_bits(rng, relit):
    """Buffers covering only a box (read_box's, padded) at box_origin: the bits of the
    whole-picture step, pixel for pixel, the outside flags included."""
    from rgbnwarp.light import split_residue

    src, lighting = relit_scene(rng)
    F = rng.normal(0.0, 1.5, size=(12, 14, 2))
    J = rng.normal(0.0, 0.2, size=(12, 14, 2, 2))
    region = rng.random((12, 14)) > 0.2
    origin = (30, 26)  # near the bottom-right edge: clamped reads and outside flags
    F[-1, -1] = [15.0, 15.0]
    region[-1, -1] = True
    shape = src.color.shape[:2]
    reads = T.read_box(F, region, origin=origin, image_shape=shape)
    assert reads == _corners_box(F, region, origin, shape)
    # the boxes of blocks of rows, from the same pass: each block's own (None without Λ)
    region_b = region.copy()
    region_b[5:10] = False
    box, blocks = T.read_box(F, region_b, origin=origin, image_shape=shape, block_rows=5)
    assert box == _corners_box(F, region_b, origin, shape) and len(blocks) == 3
    assert blocks[1] is None
    for k in (0, 2):
        o = (origin[0], origin[1] + 5 * k)
        assert blocks[k] == _corners_box(F[5 * k:5 * k + 5], region_b[5 * k:5 * k + 5], o, shape)
    with pytest.raises(InputError, match=r"^block_rows=0: must be a positive number of rows$"):
        T.read_box(F, region, origin=origin, image_shape=shape, block_rows=0)
    x0, y0 = min(reads[0], origin[0]), min(reads[1], origin[1])
    x1, y1 = max(reads[2], origin[0] + 14), max(reads[3], origin[1] + 12)
    box = (slice(y0, y1), slice(x0, x1))
    kw = {"box_origin": (x0, y0), "image_shape": shape}
    if relit:
        split = np.ascontiguousarray(split_residue(src.color, src.albedo, src.normals, lighting,
                                                   mask=src.known), np.float32)
        dst, split_full = src.copy(), split.copy()
        want = T.warp_relit_step(src, dst, F, J, region, origin=origin, split=split_full)
        bsrc = T.RelitBuffers(*(getattr(src, n)[box] for n in ("color", "result", "albedo",
                                                                "residue", "normals", "known")))
        bdst = T.RelitBuffers(*(np.ascontiguousarray(getattr(src, n)[box]) for n in
                                ("color", "result", "albedo", "residue", "normals", "known")))
        bsplit = np.ascontiguousarray(split[box])
        got = T.warp_relit_step(bsrc, bdst, F, J, region, origin=origin, split=bsplit, **kw)
        for n in ("color", "result", "albedo", "residue", "normals", "known"):
            assert getattr(bdst, n).tobytes() == getattr(dst, n)[box].tobytes(), n
        assert bsplit.tobytes() == split_full[box].tobytes()
    else:
        dst = src.color.copy()
        want = T.warp_step_colors(src.color, dst, F, J, region, origin=origin)
        bdst = np.ascontiguousarray(src.color[box])
        got = T.warp_step_colors(src.color[box], bdst, F, J, region, origin=origin, **kw)
        assert bdst.tobytes() == dst[box].tobytes()
    assert want[0].any() and np.array_equal(got[0], want[0]) and got[1:] == want[1:]
    # a box that misses what W reads is refused, nothing read out of bounds
    small = (slice(origin[1], origin[1] + 12), slice(origin[0], origin[0] + 14))
    b = np.ascontiguousarray(src.color[small])
    with pytest.raises(InputError, match="reads outside the buffers' box"):
        T.warp_step_colors(src.color[small], b, F + 5.0, J, region, origin=origin,
                           box_origin=(origin[0], origin[1]), image_shape=shape)


@pytest.mark.parametrize("relit", [True, False])
def test_a_band_is_transported_in_the_same_pass_but_not_counted(rng, relit):
    """``band=``: the band's pixels get the bits of a step over Λ ∪ band (the split too),
    while ``outside``, ``min_det`` and ``n_folded`` are Λ's alone (the soft outline's band
    beyond L, compose.outline, rides in Λ's pass)."""
    src, lighting = relit_scene(rng)
    F, J, region = step_inputs(rng)
    band = ~region & (rng.random(region.shape) < 0.7)
    band[2, 2:5] = True  # (folds in the band are not counted)
    region[2, 2:5] = False
    band[0, :2], region[0, :2] = True, False  # (nor its reads beyond the picture)
    origin = (12, 9)
    both, alone = region | band, region
    if relit:
        split0 = _split_of(src, lighting)
        runs = {}
        for name, reg, kw in (("both", both, {}), ("alone", alone, {}), ("band", region, {"band": band})):
            dst, split = src.copy(), split0.copy()
            runs[name] = (T.warp_relit_step(src, dst, F, J, reg, origin=origin, split=split, **kw),
                          dst, split)
        for name in ("color", "result", "albedo", "residue", "normals", "known"):
            assert getattr(runs["band"][1], name).tobytes() == getattr(runs["both"][1], name).tobytes(), name
        assert runs["band"][2].tobytes() == runs["both"][2].tobytes()
    else:
        runs = {}
        for name, reg, kw in (("both", both, {}), ("alone", alone, {}), ("band", region, {"band": band})):
            dst = src.color.copy()
            runs[name] = (T.warp_step_colors(src.color, dst, F, J, reg, origin=origin, **kw), dst)
        assert runs["band"][1].tobytes() == runs["both"][1].tobytes()
    (o_b, md_b, nf_b), (o_a, md_a, nf_a) = runs["band"][0], runs["alone"][0]
    np.testing.assert_array_equal(o_b, o_a)
    assert (md_b, nf_b) == (md_a, nf_a) and nf_b < runs["both"][0][2]
    assert runs["both"][0][0][band].any() and not o_b[band].any()
    with pytest.raises(InputError, match=r"band must be a boolean \(H, W\) array like the region"):
        T.warp_step_colors(src.color, src.color.copy(), F, J, region, origin=origin,
                           band=band[:-1])


# -- the interpolation defect (transport.carry_defect) ---------------------------------------


@pytest.mark.parametrize("prev_is_color, gain", [(True, None), (False, None), (False, (0.9, 0.2))])
def test_carry_defect_matches_the_numpy_twin(rng, prev_is_color, gain):
    """defect_kernel against its float64 twin, over reads of every kind: known, unknown,
    beyond the picture and on pixel centres (F integer on one row); with a view gain (a
    changed light's unshadowed split) the relight's direct term carries it."""
    src, lighting = relit_scene(rng)
    F, _, region = step_inputs(rng)
    F[5] = np.round(F[5])  # reads on pixel centres: nothing added
    origin = (12, 9)
    split = np.ascontiguousarray(
        T.split_window(_split_of(src, lighting), src.known.astype(np.float32), F, region,
                       origin=origin))
    got = split.copy()
    T.carry_defect(src, F, region, got, lighting, prev_is_color=prev_is_color, origin=origin,
                   direct_gain=gain)
    twin = naive.carry_defect_deform({n: getattr(src, n) for n in T.step._BUFFER_NAMES}, F,
                                     region, split, lighting, origin, prev_is_color, direct_gain=gain)
    np.testing.assert_allclose(got, twin, atol=3e-6, rtol=0)
    if gain is not None:  # (the gain changes what is added)
        plain = split.copy()
        T.carry_defect(src, F, region, plain, lighting, prev_is_color=prev_is_color, origin=origin)
        assert np.abs(plain - got).max() > 1e-3
    moved = np.abs(got - split).max(axis=2) > 0
    assert moved.sum() > 100 and not moved[~region].any() and not moved[5].any()
    assert got[..., :9].tobytes() == split[..., :9].tobytes()  # (the additive part only)


def test_carry_defect_on_a_box_gives_the_bits_of_the_whole_picture(rng):
    """A source held over a box of the picture (box_origin, image_shape) gives the same bits."""
    src, lighting = relit_scene(rng)
    F, _, region = step_inputs(rng)
    F[0, :2] = 0.3  # (every read inside the box below)
    origin = (12, 9)
    split = np.ascontiguousarray(
        T.split_window(_split_of(src, lighting), src.known.astype(np.float32), F, region,
                       origin=origin))
    whole = split.copy()
    T.carry_defect(src, F, region, whole, lighting, origin=origin)
    reads = T.read_box(F, region, origin=origin, image_shape=src.known.shape)
    x0, y0, x1, y1 = reads
    box = T.RelitBuffers(*(np.ascontiguousarray(getattr(src, n)[y0:y1, x0:x1])
                           for n in T.step._BUFFER_NAMES))
    part = split.copy()
    T.carry_defect(box, F, region, part, lighting, origin=origin, box_origin=(x0, y0),
                   image_shape=src.known.shape)
    assert part.tobytes() == whole.tobytes()
    small = T.RelitBuffers(*(np.ascontiguousarray(getattr(src, n)[y0 + 1:y1, x0:x1])
                             for n in T.step._BUFFER_NAMES))
    with pytest.raises(InputError, match=r"W\(x\) reads outside the buffers' box"):
        T.carry_defect(small, F, region, split.copy(), lighting, origin=origin,
                       box_origin=(x0, y0 + 1), image_shape=src.known.shape)


def test_carry_defect_refuses_a_split_it_cannot_write(rng):
    src, lighting = relit_scene(rng)
    F, _, region = step_inputs(rng)
    with pytest.raises(InputError, match=r"must cover the region's window \(22, 30\)"):
        T.carry_defect(src, F, region, np.zeros((22, 29, 12), np.float32), lighting)
    with pytest.raises(InputError, match=r"split must be a writable C-contiguous float32 array"):
        T.carry_defect(src, F, region, np.zeros((22, 30, 12)), lighting)
