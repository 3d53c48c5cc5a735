"""Colour and normal transport (rgbnwarp.transport, paper section 6)."""

from __future__ import annotations

import numpy as np
import pytest

import naive
from rgbnwarp import transport as D
from rgbnwarp.errors import InputError, RGBNWarpWarning

H, W = 48, 64


def angle_deg(a, b):
    cos = np.clip(np.sum(a * b, axis=-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)),
                  -1, 1)
    return np.degrees(np.arccos(cos))


def bump(x, y):
    """A smooth height field over pixel (x, row) and its analytic gradient (dz/dx, dz/drow)."""
    cx, cy, s = 30.0, 22.0, 9.0
    e = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
    z = 14.0 * e + 0.05 * x - 0.03 * y
    zx = -14.0 * e * (x - cx) / (s * s) + 0.05
    zy = -14.0 * e * (y - cy) / (s * s) - 0.03
    return z, zx, zy


def normals_of(zx, zy):
    """Unit normals (OpenGL, y up) of pixel-axis gradients, written out independently of deform."""
    n = np.stack([-zx, zy, np.ones_like(zx)], axis=-1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def grid():
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    return x, y


# -- the gradient convention -------------------------------------------------------


def test_sphere_normals_give_the_height_gradient_in_pixel_axes():
    # A sphere of radius R: z = sqrt(R² - (x-cx)² - (row-cy)²). In the OpenGL
    # frame its normal is ((x-cx), -(row-cy), z)/R (y up); the gradient in
    # pixel axes must be the analytic derivative of z.
    x, y = grid()
    cx, cy, r = 32.0, 24.0, 60.0
    z = np.sqrt(r * r - (x - cx) ** 2 - (y - cy) ** 2)
    n = np.stack([(x - cx), -(y - cy), z], axis=-1) / r
    g = D.normals_to_gradients(n.astype(np.float32))
    np.testing.assert_allclose(g[..., 0], -(x - cx) / z, atol=1e-5)
    np.testing.assert_allclose(g[..., 1], -(y - cy) / z, atol=1e-5)
    # top half of the picture (small rows) has n_y > 0 and z growing with the row
    assert n[5, 32, 1] > 0 and g[5, 32, 1] > 0


def test_gradients_round_trip_and_zero_normals(rng):
    n = rng.normal(size=(20, 30, 3)).astype(np.float32)
    n[..., 2] = np.abs(n[..., 2]) + 0.3
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[3, 4] = 0.0
    g = D.normals_to_gradients(n)
    assert np.all(g[3, 4] == 0.0)
    back = D.gradients_to_normals(g)
    ok = np.ones(n.shape[:2], bool)
    ok[3, 4] = False
    np.testing.assert_allclose(back[ok], n[ok], atol=2e-6)


def test_grazing_normals_are_clamped_keeping_their_azimuth():
    n = np.zeros((1, 3, 3), np.float32)
    n[0, 0] = [0.6, 0.8, 0.0]  # on the silhouette
    n[0, 1] = [-1.0, 0.0, -0.01]  # slightly back-facing
    n[0, 2] = [0.0, 0.0, -1.0]  # straight away: no azimuth
    g = D.normals_to_gradients(n, min_nz=0.05)
    assert np.all(np.isfinite(g))
    back = D.gradients_to_normals(g)
    np.testing.assert_allclose(back[0, 0, 2], 0.05, atol=1e-6)
    np.testing.assert_allclose(back[0, 0, :2] / np.linalg.norm(back[0, 0, :2]), [0.6, 0.8], atol=1e-6)
    np.testing.assert_allclose(back[0, 1], [-np.sqrt(1 - 0.05 ** 2), 0, 0.05], atol=1e-6)
    np.testing.assert_allclose(back[0, 2], [0, 0, 1], atol=1e-6)


# -- colours -----------------------------------------------------------------------------


def test_warp_colors_matches_the_numpy_twin(rng):
    img = rng.random((H, W, 3)).astype(np.float32)
    m = rng.uniform([-3, -3], [W + 2, H + 2], size=(30, 40, 2))
    out, outside = D.warp_colors(img, m)
    np.testing.assert_allclose(out, naive.bilinear_deform(img, m), atol=2e-6)
    expect = (m[..., 0] < -0.5) | (m[..., 0] > W - 0.5) | (m[..., 1] < -0.5) | (m[..., 1] > H - 0.5)
    np.testing.assert_array_equal(outside, expect)
    assert 0 < outside.sum() < outside.size


def test_warp_colors_exact_on_identity_and_integer_shift(rng):
    img = rng.random((H, W, 3)).astype(np.float32)
    out, outside = D.warp_colors(img, D.identity_map((H, W)))
    np.testing.assert_array_equal(out, img)
    assert not outside.any()
    out, _ = D.warp_colors(img, D.identity_map((10, 12), origin=(5, 7)) + [2.0, -1.0])
    np.testing.assert_array_equal(out, img[6:16, 7:19])
    flat, _ = D.warp_colors(img[..., 0], D.identity_map((H, W)))
    assert flat.shape == (H, W)


def test_warp_colors_sub_pixel_weights_are_exact():
    # cv2.remap would quantise the position to 1/32 px; the kernel must not.
    img = np.zeros((2, 2, 1), np.float32)
    img[:, 1] = 1.0
    m = np.array([[[0.013, 0.5]]])
    out, _ = D.warp_colors(img, m)
    assert abs(out[0, 0, 0] - 0.013) < 1e-7


def test_warp_colors_flags_non_finite_positions():
    img = np.ones((4, 4, 3), np.float32)
    m = np.array([[[np.nan, 1.0], [1.0, 1.0]]])
    _, outside = D.warp_colors(img, m)
    assert outside.tolist() == [[True, False]]


def test_warp_masked_ignores_unknown_pixels():
    img = np.zeros((4, 4, 3), np.float32)
    img[:, :2] = 0.8
    known = np.zeros((4, 4), bool)
    known[:, :2] = True
    m = np.array([[[1.25, 1.0], [1.75, 1.0], [2.5, 1.0]]])
    out, known_out = D.warp_masked(img, known, m)
    np.testing.assert_allclose(out[0, 0], 0.8, atol=1e-7)  # not darkened by the zeros
    assert known_out.tolist() == [[True, False, False]]
    assert np.all(out[0, 1:] == 0)


# -- normals under known inverse maps ----------------------------------------------


def analytic_normals():
    x, y = grid()
    _, zx, zy = bump(x, y)
    return normals_of(zx, zy)


def test_translation_leaves_normals_unchanged():
    n = analytic_normals()
    m = D.identity_map((H - 6, W - 8)) + [5.0, 3.0]
    out = D.warp_normals(n, m)
    np.testing.assert_allclose(out, n[3:H - 3, 5:W - 3], atol=1e-6)
    # a fractional translation of a constant field, analytic Jacobian = identity
    const = np.broadcast_to(np.array([0.3, -0.2, 0.933], np.float32) / 1.0, (H, W, 3)).copy()
    const /= np.linalg.norm(const, axis=-1, keepdims=True)
    jac = np.broadcast_to(np.eye(2), (H - 6, W - 8, 2, 2))
    out = D.warp_normals(const, m + 0.37, jac)
    np.testing.assert_allclose(out, const[3:H - 3, 5:W - 3], atol=1e-6)


def rotation_map(theta):
    """Inverse map of the picture rotated by theta counter-clockwise *on screen* about its centre."""
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    # on screen (y down) a counter-clockwise rotation is [[cos, sin], [-sin, cos]]
    rs = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
    x, y = grid()
    p = np.stack([x, y], axis=-1) - c
    src = p @ rs + c  # W(x) = c + Rsᵀ (x - c), row vectors: p @ Rs
    return src, np.broadcast_to(rs.T, (H, W, 2, 2))


@pytest.mark.parametrize("theta", [np.pi / 2, 0.4, -1.1])
def test_rotation_rotates_the_normals_xy_part_with_the_picture(theta):
    m, jac = rotation_map(theta)
    x, y = m[..., 0], m[..., 1]
    _, zx, zy = bump(x, y)
    n_src = normals_of(zx, zy)  # the normal the rotated pixel came from
    # y up: a counter-clockwise rotation on screen is the ordinary one in the frame
    c, s = np.cos(theta), np.sin(theta)
    expect = np.stack([c * n_src[..., 0] - s * n_src[..., 1], s * n_src[..., 0] + c * n_src[..., 1],
                       n_src[..., 2]], axis=-1)
    inside = (x > 1) & (x < W - 2) & (y > 1) & (y < H - 2)
    for dw in (jac, None):
        out = D.warp_normals(analytic_normals(), m, dw)
        err = angle_deg(out[inside], expect[inside])
        assert err.mean() < 0.3, err.mean()
    if np.isclose(theta, np.pi / 2):
        # a normal tilted to the right ends up tilted upwards
        right = np.zeros((H, W, 3), np.float32)
        right[...] = [0.6, 0.0, 0.8]
        out = D.warp_normals(right, m, jac)
        np.testing.assert_allclose(out[inside][0], [0.0, 0.6, 0.8], atol=1e-6)


@pytest.mark.parametrize("s", [2.0, 0.5, 1.7])
def test_uniform_magnification_divides_the_gradient(s):
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    x, y = grid()
    m = (np.stack([x, y], axis=-1) - c) / s + c
    jac = np.broadcast_to(np.eye(2) / s, (H, W, 2, 2))
    n = analytic_normals()
    _, zx, zy = bump(m[..., 0], m[..., 1])
    inside = (m[..., 0] > 1) & (m[..., 0] < W - 2) & (m[..., 1] > 1) & (m[..., 1] < H - 2)
    for dw in (jac, None):
        g = D.normals_to_gradients(D.warp_normals(n, m, dw))
        np.testing.assert_allclose(g[inside][:, 0], zx[inside] / s, atol=0.03)
        np.testing.assert_allclose(g[inside][:, 1], zy[inside] / s, atol=0.03)


def smooth_warp():
    """W(x) = x + a smooth displacement, with its analytic Jacobian."""
    x, y = grid()
    a, k = 3.0, 2 * np.pi / 50.0
    wx = x + a * np.sin(k * y) + 0.1 * (x - 32)
    wy = y + a * np.cos(k * x) * 0.8
    jac = np.empty((H, W, 2, 2))
    jac[..., 0, 0] = 1.1
    jac[..., 0, 1] = a * k * np.cos(k * y)
    jac[..., 1, 0] = -0.8 * a * k * np.sin(k * x)
    jac[..., 1, 1] = 1.0
    return np.stack([wx, wy], axis=-1), jac


def test_smooth_warp_of_a_height_field_matches_the_normals_of_z_composed_with_w():
    m, jac = smooth_warp()
    x, y = grid()

    def zw(xx, yy):  # z ∘ W evaluated as a function, differentiated numerically below
        a, k = 3.0, 2 * np.pi / 50.0
        return bump(xx + a * np.sin(k * yy) + 0.1 * (xx - 32), yy + 0.8 * a * np.cos(k * xx))[0]

    h = 1e-4
    gx = (zw(x + h, y) - zw(x - h, y)) / (2 * h)
    gy = (zw(x, y + h) - zw(x, y - h)) / (2 * h)
    expect = normals_of(gx, gy)
    inside = (m[..., 0] > 1) & (m[..., 0] < W - 2) & (m[..., 1] > 1) & (m[..., 1] < H - 2)
    inside[:2] = inside[-2:] = False
    inside[:, :2] = inside[:, -2:] = False
    for dw in (jac, None):
        err = angle_deg(D.warp_normals(analytic_normals(), m, dw)[inside], expect[inside])
        assert err.mean() < 0.5, err.mean()
        assert err.max() < 3.0
    # and the compiled kernel agrees with its NumPy twin
    fast = D.warp_normals(analytic_normals(), m, jac)
    _, outside = D.warp_colors(analytic_normals(), m)
    assert outside.any() and np.all(fast[outside] == 0)
    np.testing.assert_allclose(fast[~outside],
                               naive.warp_normals_deform(analytic_normals(), m, jac)[~outside],
                               atol=2e-6)


def test_normals_not_gradients_are_blended_near_silhouettes():
    grazing = np.array([0.998, 0.0, np.sqrt(1 - 0.998 ** 2)])
    frontal = np.array([0.3, 0.0, np.sqrt(1 - 0.09)])
    n = np.zeros((1, 2, 3), np.float32)
    n[0, 0], n[0, 1] = grazing, frontal
    m = np.array([[[0.5, 0.0]]])
    a = D.warp_normals(n, m, np.eye(2)[None, None])
    mid = (grazing + frontal) / np.linalg.norm(grazing + frontal)
    np.testing.assert_allclose(a[0, 0], mid, atol=1e-6)
    # blending the gradients instead would tilt the result far toward the grazing normal
    g = D.normals_to_gradients(n)
    via_gradients = D.gradients_to_normals(g.mean(axis=1, keepdims=True))
    assert np.degrees(np.arccos(np.dot(via_gradients[0, 0], mid))) > 20


def test_silhouette_normals_stay_on_the_silhouette_and_identity_is_exact(rng):
    n = rng.normal(size=(6, 7, 3)).astype(np.float32)
    n[..., 2] = np.abs(n[..., 2])
    n[0, :, 2] = 0.0  # grazing normals: n_z = 0 exactly
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    out = D.warp_normals(n, D.identity_map((6, 7)), np.broadcast_to(np.eye(2), (6, 7, 2, 2)))
    np.testing.assert_allclose(out, n, atol=2e-7)
    stretch = np.broadcast_to(np.array([[0.5, 0.0], [0.0, 1.0]]), (6, 7, 2, 2))
    out = D.warp_normals(n, D.identity_map((6, 7)), stretch)
    assert np.all(out[0, :, 2] == 0.0) and np.all(np.isfinite(out))


def test_warp_normals_unknown_where_the_source_is_unknown_or_outside():
    n = analytic_normals()
    n[:, :20] = 0.0
    m = D.identity_map((1, 4)) + [[[18.0, 5.0]]]
    m[0, 3, 0] = W + 3.0
    out = D.warp_normals(n, m)
    known = np.linalg.norm(out, axis=-1) > 0
    assert known.tolist() == [[False, False, True, False]]


# -- Jacobians and fold-overs --------------------------------------------------------


def test_map_dw_of_an_affine_map_is_its_matrix():
    a = np.array([[1.2, -0.3], [0.4, 0.9]])
    x, y = grid()
    m = np.stack([x, y], axis=-1) @ a.T + [3, 4]
    jac = D.map_dw(m)
    np.testing.assert_allclose(jac, np.broadcast_to(a, jac.shape), atol=1e-12)


def test_fold_count_counts_and_warns():
    jac = np.broadcast_to(np.eye(2), (10, 10, 2, 2)).copy()
    jac[2:4, 2:5, 0, 0] = -0.5
    region = np.ones((10, 10), bool)
    with pytest.warns(RGBNWarpWarning, match=r"folds over at 6 pixels"):
        min_det, n = D.fold_count(jac, region)
    assert (min_det, n) == (-0.5, 6)
    region[:, :3] = False
    assert D.fold_count(jac, region, warn=False) == (-0.5, 4)
    assert D.fold_count(jac, np.zeros((10, 10), bool)) == (float("inf"), 0)
    assert D.fold_count(np.broadcast_to(np.eye(2), (3, 3, 2, 2))) == (1.0, 0)


# -- errors ----------------------------------------------------------------------------------


def test_bad_shapes_are_refused():
    n = np.zeros((4, 4, 3), np.float32)
    with pytest.raises(InputError, match=r"inverse_map must have shape \(H, W, 2\)"):
        D.warp_colors(n, np.zeros((4, 4, 3)))
    with pytest.raises(InputError, match=r"normals must have shape \(H, W, 3\)"):
        D.warp_normals(n[..., :2], np.zeros((4, 4, 2)))
    with pytest.raises(InputError, match=r"dw must have shape \(4, 4, 2, 2\)"):
        D.warp_normals(n, np.zeros((4, 4, 2)), np.zeros((4, 4, 2)))
    with pytest.raises(InputError, match=r"min_nz must be in \(0, 1\)"):
        D.normals_to_gradients(n, min_nz=0.0)
    with pytest.raises(InputError, match=r"gradients must have shape \(H, W, 2\)"):
        D.gradients_to_normals(n)
    with pytest.raises(InputError, match=r"region has shape \(3, 3\)"):
        D.fold_count(np.zeros((4, 4, 2, 2)), np.ones((3, 3), bool))
    with pytest.raises(InputError, match=r"known mask has shape"):
        D.warp_masked(n, np.ones((3, 3), bool), np.zeros((2, 2, 2)))


def test_region_limits_the_computed_pixels(rng):
    img = rng.random((H, W, 3)).astype(np.float32)
    m = rng.uniform([0, 0], [W - 1, H - 1], size=(10, 12, 2))
    region = rng.random((10, 12)) > 0.4
    full, _ = D.warp_colors(img, m)
    part, outside = D.warp_colors(img, m, region=region)
    np.testing.assert_array_equal(part[region], full[region])
    assert np.all(part[~region] == 0) and not outside[~region].any()
    n = analytic_normals()
    np.testing.assert_array_equal(D.warp_normals(n, m, region=region)[region],
                                  D.warp_normals(n, m)[region])
    known = np.ones((H, W), bool)
    a, ka = D.warp_masked(img, known, m, region=region)
    assert ka[region].all() and not ka[~region].any()
    with pytest.raises(InputError, match=r"region has shape \(3, 3\) but the inverse map is \(10, 12\)"):
        D.warp_colors(img, m, region=np.ones((3, 3), bool))


# -- the pipeline's fused colour step ------------------------------------------------------


def step_field(rng, h, w, *, spread=3.0):
    """A window's F (some reads beyond the picture) and DF (some folds), as the field gives them."""
    F = rng.normal(0.0, spread, size=(h, w, 2))
    F[0, :3] = [[-40.0, 0.0], [0.0, 90.0], [np.inf, 0.0]]  # outside, and not finite
    J = rng.normal(0.0, 0.3, size=(h, w, 2, 2))
    J[1, 1:4, 0, 0] = -1.7  # det(I + DF) < 0: folds
    return F, J


def test_warp_step_colors_equals_warp_colors_then_paste(rng):
    src = rng.random((H, W, 3)).astype(np.float32)
    F, J = step_field(rng, 20, 25)
    region = rng.random((20, 25)) > 0.3
    region[0, :3] = True
    region[1, 1:4] = True
    origin = (30, 17)
    dst = src.copy()
    outside, min_det, n_folded = D.warp_step_colors(src, dst, F, J, region, origin=origin)
    # what the pipeline did before, one public function after the other
    m = D.identity_map(region.shape, origin=origin) + F
    want, want_out = D.warp_colors(src, m, region=region)
    ref = src.copy()
    ref[17:37, 30:55][region] = want[region]
    assert dst.tobytes() == ref.tobytes()
    np.testing.assert_array_equal(outside, want_out & region)
    assert outside[0, :3].all()
    jac = J + np.eye(2)
    assert (min_det, n_folded) == D.fold_count(jac, region, warn=False)
    assert n_folded >= 3
    # and the NumPy twin (finite reads only: the twin does not clamp non-finite positions)
    keep = region.copy()
    keep[0, 2] = False
    tw, tw_out, tw_min, tw_n = naive.warp_step_colors_deform(src, np.nan_to_num(F, posinf=0.0), J,
                                                             keep, origin)
    np.testing.assert_allclose(dst[17:37, 30:55][keep], tw[17:37, 30:55][keep], atol=1e-6)
    np.testing.assert_array_equal(outside & keep, tw_out)
    np.testing.assert_allclose(min_det, tw_min, rtol=1e-12)


def test_warp_step_colors_grey_picture_and_errors(rng):
    src = rng.random((H, W)).astype(np.float32)
    F, J = np.zeros((4, 5, 2)), np.zeros((4, 5, 2, 2))
    F[..., 0] = 0.5
    dst = np.zeros_like(src)
    region = np.ones((4, 5), bool)
    outside, min_det, n = D.warp_step_colors(src, dst, F, J, region, origin=(2, 3))
    np.testing.assert_allclose(dst[3:7, 2:7], 0.5 * (src[3:7, 2:7] + src[3:7, 3:8]), rtol=1e-6)
    assert dst[:3].max() == 0 and (min_det, n) == (1.0, 0) and not outside.any()
    with pytest.raises(InputError, match=r"src and dst must be different arrays"):
        D.warp_step_colors(src, src, F, J, region, origin=(2, 3))
    with pytest.raises(InputError, match=r"dst must be a writable C-contiguous float32 array"):
        D.warp_step_colors(src, dst.astype(np.float64), F, J, region)
    with pytest.raises(InputError, match=r"jacobian must have shape \(4, 5, 2, 2\)"):
        D.warp_step_colors(src, dst, F, J[:, :4], region)
    with pytest.raises(InputError, match=r"region must be a boolean \(H, W\) array"):
        D.warp_step_colors(src, dst, F, J, region.astype(np.uint8))
    with pytest.raises(InputError, match=r"window 5x4 at \(x=62, y=3\) does not fit inside the 64x48"):
        D.warp_step_colors(src, dst, F, J, region, origin=(62, 3))


def test_fold_warning_names_the_count():
    with pytest.warns(RGBNWarpWarning, match=r"folds over at 3 pixels .*smallest det\(DW\) = -0\.5"):
        D.fold_warning(-0.5, 3)
    D.fold_warning(0.2, 0)  # no fold, no warning (warnings are errors here)
