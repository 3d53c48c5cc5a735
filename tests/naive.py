"""Slow, plainly correct NumPy twins of the compiled kernels of rgbnwarp (each stage's ``_kernels.py``).

Each function here mirrors one kernel (or one public wrapper built on kernels)
with straightforward array code and no cleverness, so that the tests can
compare the fast path against something obviously right. Sections follow the
pipeline stages; keep each twin next to its siblings.
"""

from __future__ import annotations

import numpy as np  # noqa: F401  (used by the sections below)


# -- field: Hermite–Birkhoff RBF evaluation (paper section 5.2) ----------------


def field_evaluate(q, centres, gamma, hermite, alpha, beta, a, b):
    """F (N, 2) and J (N, 2, 2) of the HBRBF interpolant, straight from its formula.

    ``F_k(p) = sum_j gamma_jk psi(p - y_j) + sum_i [alpha_ik psi(p - x_i)
    - <beta_i[:, k], grad psi(p - x_i)>] + a[:, k] . p + b_k`` with psi = |v|^3,
    grad psi = 3|v| v, Hessian 3(|v| I + v v^T/|v|). Coordinates are whatever
    the coefficients were fitted in. ``centres`` (M, 2) value samples, ``gamma``
    (M, 2); ``hermite`` (K, 2), ``alpha`` (K, 2), ``beta`` (K, 2 [n], 2 [k]);
    ``a`` (2 [n], 2 [k]); ``b`` (2,).
    """
    q = np.asarray(q, dtype=np.float64)
    d = q[:, None, :] - centres[None, :, :]
    r = np.linalg.norm(d, axis=-1)
    F = np.einsum("nm,mk->nk", r**3, gamma) + q @ a + b
    J = np.einsum("nm,mk,nmj->nkj", 3 * r, gamma, d) + a.T[None]
    if len(hermite):
        d = q[:, None, :] - hermite[None, :, :]
        r = np.linalg.norm(d, axis=-1)
        grad = 3 * r[..., None] * d  # (N, K, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            outer = np.where(r[..., None, None] > 0, d[..., :, None] * d[..., None, :] / r[..., None, None], 0.0)
        hess = 3 * (r[..., None, None] * np.eye(2) + outer)  # (N, K, 2, 2)
        F += np.einsum("nm,mk->nk", r**3, alpha) - np.einsum("nmj,mjk->nk", grad, beta)
        J += np.einsum("nmj,mk->nkj", grad, alpha) - np.einsum("nmij,mik->nkj", hess, beta)
    return F, J


def field_from_kernel_tables(q, norm, vals, herm, poly):
    """The twin of ``_kernels.field_eval_points``: unpack its tables, call field_evaluate.

    Returns F (N, 2) and J (N, 2, 2) in pixel units for pixel positions q (N, 2).
    """
    cx, cy, inv_s = norm
    u = (np.asarray(q, dtype=np.float64) - [cx, cy]) * inv_s
    beta = herm[:, 6:10].reshape(-1, 2, 2).transpose(0, 2, 1) / 3.0  # [i, n, k]
    F, J = field_evaluate(
        u, vals[:, :2], vals[:, 2:4], herm[:, :2], herm[:, 2:4], beta, poly[:, :2].T, poly[:, 2]
    )
    return F, J * inv_s


def field_hessian(q, centres, gamma, hermite, alpha, beta):
    """(N, 2, 3) second derivatives (F_k,xx, F_k,xy, F_k,yy) of the HBRBF interpolant of
    :func:`field_evaluate` (same coefficients), straight from the derivatives of psi = |v|^3:
    Hessian 3(|v| I + v v^T/|v|), third derivative 3(delta_ij v_m + delta_im v_j + delta_jm v_i)/|v|
    - 3 v_i v_j v_m/|v|^3 (terms with a 1/|v| taken as 0 at v = 0)."""
    q = np.asarray(q, dtype=np.float64)
    eye = np.eye(2)
    H = np.zeros((q.shape[0], 2, 2, 2))  # [n, k, i, j]

    def psi2(d):
        r = np.linalg.norm(d, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            outer = np.where(r[..., None, None] > 0, d[..., :, None] * d[..., None, :] / r[..., None, None], 0.0)
        return 3 * (r[..., None, None] * eye + outer), r

    d = q[:, None, :] - centres[None, :, :]
    h2, _ = psi2(d)
    H += np.einsum("nmij,mk->nkij", h2, gamma)
    if len(hermite):
        d = q[:, None, :] - hermite[None, :, :]
        h2, r = psi2(d)
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = np.where(r > 0, 1.0 / r, 0.0)
        t3 = 3 * (np.einsum("ij,nsm->nsijm", eye, d) + np.einsum("im,nsj->nsijm", eye, d)
                  + np.einsum("jm,nsi->nsijm", eye, d)) * inv[..., None, None, None]
        t3 -= 3 * np.einsum("nsi,nsj,nsm->nsijm", d, d, d) * (inv ** 3)[..., None, None, None]
        H += np.einsum("nsij,sk->nkij", h2, alpha) - np.einsum("nsijm,smk->nkij", t3, beta)
    return np.stack([H[..., 0, 0], H[..., 0, 1], H[..., 1, 1]], axis=-1)


def field_hessian_from_kernel_tables(q, norm, vals, herm):
    """The twin of ``_kernels.field_hessian_points`` (with the field's own tables ``vals``,
    ``herm``): (N, 2, 3) in pixel units."""
    cx, cy, inv_s = norm
    u = (np.asarray(q, dtype=np.float64) - [cx, cy]) * inv_s
    beta = herm[:, 6:10].reshape(-1, 2, 2).transpose(0, 2, 1) / 3.0  # [i, n, k]
    return field_hessian(u, vals[:, :2], vals[:, 2:4], herm[:, :2], herm[:, 2:4], beta) * inv_s ** 2


def grid_errors(F, J, rows, cols, Fe, Je):
    """The twin of ``_kernels.grid_errors``: (|F - Fe|, largest |J - Je| entry) per pixel."""
    ef = np.sqrt(((F[rows, cols] - Fe) ** 2).sum(axis=1))
    ej = np.abs(J[rows, cols] - Je).reshape(-1, 4).max(axis=1)
    return ef, ej


def catmull_rom_upsample(G, step, shape):
    """Catmull–Rom upsampling of lattice values G (Hl, Wl, ...) to (H, W, ...).

    Node (l, m) of G is at pixel (row, col) = ((l - 1) * step, (m - 1) * step);
    each output pixel is the tensor-product cubic through its 4 x 4 neighbours.
    """
    H, W = shape

    def weights(t):
        return np.stack([(-t**3 + 2 * t**2 - t) / 2, (3 * t**3 - 5 * t**2 + 2) / 2,
                         (-3 * t**3 + 4 * t**2 + t) / 2, (t**3 - t**2) / 2], axis=-1)

    out = np.zeros((H, W) + G.shape[2:])
    for r in range(H):
        ly, fy = divmod(r, step)
        wy = weights(np.float64(fy) / step)
        for c in range(W):
            lx, fx = divmod(c, step)
            wx = weights(np.float64(fx) / step)
            patch = G[ly:ly + 4, lx:lx + 4]
            out[r, c] = np.tensordot(np.outer(wy, wx), patch, axes=([0, 1], [0, 1]))
    return out


# -- curves: the closed target's cyclic alignment (paper section 5.1) ----------


def shift_costs(roi, y, offsets):
    """(N,) cost of each start k: sum over samples j of |roi[(k + o_j) mod N] - y_j|^2 - |y_j|^2,
    one rolled copy of the ROI per sample (``constraints._kernels.shift_cost_kernel``)."""
    roi = np.asarray(roi, dtype=np.float64)
    sq = np.einsum("ij,ij->i", roi, roi)
    cost = np.zeros(len(roi))
    for o, yj in zip(offsets, y):
        cost += np.roll(sq, -o) - 2 * (np.roll(roi, -o, axis=0) @ yj)
    return cost


# -- deform: colour and normal transport (paper section 6) ---------------------


def bilinear_deform(image, inverse_map):
    """Edge-clamped bilinear sampling of (H, W, C) ``image`` at (x, y) ``inverse_map``."""
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    x = np.clip(inverse_map[..., 0], 0, w - 1)
    y = np.clip(inverse_map[..., 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(int), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(int), max(h - 2, 0))
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    return ((1 - fx) * (1 - fy) * img[y0, x0] + fx * (1 - fy) * img[y0, x1]
            + (1 - fx) * fy * img[y1, x0] + fx * fy * img[y1, x1])


def warp_normals_deform(normals, inverse_map, jacobian):
    """Bilinear normals at W(x), renormalised, to gradients (-nx/nz, ny/nz), times DW, back."""
    n = bilinear_deform(normals, inverse_map)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    g = np.stack([-n[..., 0] / n[..., 2], n[..., 1] / n[..., 2]], axis=-1)
    gs = np.einsum("...i,...ij->...j", g, jacobian)
    out = np.stack([-gs[..., 0], gs[..., 1], np.ones(gs.shape[:-1])], axis=-1)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def exact_stretch(jac, hessian):
    """The scale model's exact stretch, plainly: (q, t_x, t_y) with q = 1/s = sqrt(det(DW))
    (det at least MIN_DET) and t = grad log s = -grad det / (2 det) by the chain rule through
    the Hessian ``hessian`` (..., 2, 3) = (F_k,xx, F_k,xy, F_k,yy); ``jac`` (..., 2, 2) DW.
    (The pipeline low-passes log s instead: ``transport.Stretch``, :func:`smoothed_log_s`.)"""
    from rgbnwarp.transport.depth import MIN_DET

    a, b = jac[..., 0, 0], jac[..., 0, 1]
    c, d = jac[..., 1, 0], jac[..., 1, 1]
    H = hessian
    # d(DW_ij)/dx_m: DW_0j = d_j W_0, so d_m DW_0j = F0_{jm}
    f0 = np.stack([np.stack([H[..., 0, 0], H[..., 0, 1]], -1), np.stack([H[..., 0, 1], H[..., 0, 2]], -1)], -2)
    f1 = np.stack([np.stack([H[..., 1, 0], H[..., 1, 1]], -1), np.stack([H[..., 1, 1], H[..., 1, 2]], -1)], -2)
    det = a * d - b * c
    ddet = (f0[..., 0, :] * d[..., None] + a[..., None] * f1[..., 1, :]
            - f0[..., 1, :] * c[..., None] - b[..., None] * f1[..., 0, :])
    dc = np.maximum(det, MIN_DET)
    return np.concatenate([np.sqrt(dc)[..., None], -0.5 * ddet / dc[..., None]], -1)


def smoothed_log_s(field, points, sigma, step=0.5):
    """The low-passed log s at picture positions ``points`` (N, 2), plainly: the Gaussian
    (``sigma`` px) weighted mean of -1/2 log max(det(I + DF), MIN_DET) over a fine square
    lattice (spacing ``step`` px, to 4 sigma) around each point."""
    from rgbnwarp.transport.depth import MIN_DET

    k = int(np.ceil(4 * sigma / step))
    off = np.arange(-k, k + 1) * step
    ox, oy = np.meshgrid(off, off)
    wts = np.exp(-(ox ** 2 + oy ** 2) / (2 * sigma ** 2))
    out = np.empty(len(points))
    for i, (x, y) in enumerate(np.asarray(points, np.float64)):
        q = np.stack([x + ox.ravel(), y + oy.ravel()], 1)
        J = field.evaluate(q)[1]
        det = (1 + J[:, 0, 0]) * (1 + J[:, 1, 1]) - J[:, 0, 1] * J[:, 1, 0]
        out[i] = (wts.ravel() * -0.5 * np.log(np.maximum(det, MIN_DET))).sum() / wts.sum()
    return out


def stretch_sample(lattice, ix, wx, dx, iy, wy, dy, hl):
    """Twin of ``transport._kernels.stretch_sample_kernel``: the Catmull-Rom spline through
    ``lattice`` and its gradient at the pixels (rows iy, columns ix; 4 taps each, weights
    (h, 4) / (w, 4)), as (exp(-v), dv/dx, dv/drow) (h, w, 3), plainly."""
    v = np.zeros((len(iy), len(ix)))
    gx = np.zeros_like(v)
    gy = np.zeros_like(v)
    for a in range(4):
        for b in range(4):
            t = lattice[np.ix_(iy + a, ix + b)]
            v += wy[:, a, None] * wx[None, :, b] * t
            gx += wy[:, a, None] * dx[None, :, b] * t
            gy += dy[:, a, None] * wx[None, :, b] * t
    return np.stack([np.exp(-v), gx / hl, gy / hl], -1)


def scale_normals(n, jac, stretch, relief, base, bend=None, share=None):
    """The scale depth model's normals (``transport._kernels.warp_normal_scale``), plainly:
    with the stretch (q, t) = (1/s, grad log s) per pixel (``stretch`` (..., 3): the
    pipeline's low-passed ``transport.Stretch``, or :func:`exact_stretch`), grad s = s t,
    G = p + (s (g - p) - (s - 1) bend) DW + relief grad s with g = (-nx, ny)/nz, then
    (-G_x, G_y, 1) normalised. ``n`` (..., 3) unit normals at W (nz > 0), ``jac`` (..., 2, 2)
    DW, ``relief`` (...,) and ``bend`` (..., 2) (the base membrane's gradient, default 0)
    read at W, ``base`` (3,); ``share`` (...,) in [0, 1]: the part's share of the read
    (:func:`relief_at` with ``share=True``; 0 on the surface beyond an open L's cut, between
    where the read straddles it): s = 1 + share (s - 1), DW = I + share (DW - I). Float64."""
    s = 1.0 / stretch[..., 0]
    if share is not None:
        s = 1.0 + share * (s - 1.0)
        jac = np.eye(2) + share[..., None, None] * (jac - np.eye(2))
    grad_s = s[..., None] * stretch[..., 1:3]
    g = np.stack([-n[..., 0] / n[..., 2], n[..., 1] / n[..., 2]], -1)
    p = np.asarray(base[1:3], np.float64)
    bend = np.zeros(g.shape) if bend is None else bend
    inner = s[..., None] * (g - p) - (s[..., None] - 1.0) * bend
    G = p + np.einsum("...i,...ij->...j", inner, jac) + relief[..., None] * grad_s
    out = np.stack([-G[..., 0], G[..., 1], np.ones(G.shape[:-1])], -1)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def relief_at(relief, known, origin, m, shape, beyond=False, share=False):
    """The relief box (``SourceHeight``; ``relief`` (bh, bw) or (bh, bw, C)) read at W = m
    (..., 2) from its known corners (``known == 1``; bilinear, renormalised; 0 with less than
    half the weight or outside the picture or box). ``beyond``: instead, the (...,) bool of
    where such a read has at least half its weight on ``known == 2`` (the surface beyond an
    open L's cut). A read with weight on both codes whose sum is at least half (it straddles
    the cut) takes the relief as 0 at the ``known == 2`` corners, renormalised over both;
    ``share``: instead, the part's share of such a read (its ``known == 1`` weight over
    both, 0 on the surface beyond the cut alone; 1 for a read without ``known == 2`` weight)."""
    known = np.asarray(known)
    if share:
        w1 = _weight_at((known == 1).astype(np.float64), origin, m, shape)
        w2 = _weight_at((known == 2).astype(np.float64), origin, m, shape)
        straddle = (w2 > 0) & (w1 + w2 >= 0.5)  # (a read beyond the cut alone: share 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(straddle, w1 / (w1 + w2), 1.0)
    if beyond:
        inside = relief_at(np.ones(np.shape(known)), known, origin, m, shape) > 0
        far = relief_at(np.ones(np.shape(known)), (known == 2).astype(np.uint8), origin, m, shape) > 0
        return far & ~inside
    known_codes = known
    known = (known == 1).astype(np.float64)
    relief = np.asarray(relief, np.float64)
    if relief.ndim == 3:
        return np.stack([relief_at(relief[..., k], known_codes, origin, m, shape)
                         for k in range(relief.shape[2])], -1)
    h, w = shape
    rel = np.zeros(m.shape[:-1])
    box = np.zeros((h, w))
    kn = np.zeros((h, w))
    x0, y0 = origin
    bh, bw = relief.shape
    box[y0:y0 + bh, x0:x0 + bw] = relief
    kn[y0:y0 + bh, x0:x0 + bw] = known
    inbox = np.zeros((h, w))
    inbox[y0:y0 + bh, x0:x0 + bw] = 1.0
    num = bilinear_deform((box * kn)[..., None], m)[..., 0]
    wk = bilinear_deform(kn[..., None], m)[..., 0]
    # every corner must lie in the box
    x = np.clip(m[..., 0], 0, w - 1)
    y = np.clip(m[..., 1], 0, h - 1)
    xa = np.minimum(np.floor(x).astype(int), max(w - 2, 0))
    ya = np.minimum(np.floor(y).astype(int), max(h - 2, 0))
    corners_in = (xa >= x0) & (ya >= y0) & (np.minimum(xa + 1, w - 1) < x0 + bw) & (np.minimum(ya + 1, h - 1) < y0 + bh)
    ok = (wk >= 0.5) & corners_in & ~_outside(m, (h, w))
    w2 = _weight_at((np.asarray(known_codes) == 2).astype(np.float64), origin, m, shape)
    straddle = (w2 > 0) & (wk + w2 >= 0.5) & corners_in & ~_outside(m, (h, w))
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(straddle, num / (wk + w2), np.where(ok, num / wk, 0.0))
    return rel


def _weight_at(mask, origin, m, shape):
    """The bilinear weight at W = m (..., 2) of the box ``mask``'s pixels (the box at
    ``origin`` of an (h, w) picture; corners clamped as every read; 0 where a corner lies
    outside the box or W outside the picture)."""
    h, w = shape
    x0, y0 = origin
    bh, bw = mask.shape
    full = np.zeros((h, w))
    full[y0:y0 + bh, x0:x0 + bw] = mask
    wt = bilinear_deform(full[..., None], m)[..., 0]
    x = np.clip(m[..., 0], 0, w - 1)
    y = np.clip(m[..., 1], 0, h - 1)
    xa = np.minimum(np.floor(x).astype(int), max(w - 2, 0))
    ya = np.minimum(np.floor(y).astype(int), max(h - 2, 0))
    inside = ((xa >= x0) & (ya >= y0) & (np.minimum(xa + 1, w - 1) < x0 + bw)
              & (np.minimum(ya + 1, h - 1) < y0 + bh) & ~_outside(m, (h, w)))
    return np.where(inside, wt, 0.0)


def _window_map(F, J, origin):
    """W = identity + F and DW = I + J over a window whose top-left pixel is ``origin``."""
    h, w = F.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    m = np.stack([xx + origin[0] + F[..., 0], yy + origin[1] + F[..., 1]], axis=-1)
    return m, J + np.eye(2)


def _outside(m, shape):
    x, y = m[..., 0], m[..., 1]
    return ~((x >= -0.5) & (x <= shape[1] - 0.5) & (y >= -0.5) & (y <= shape[0] - 0.5))


def warp_step_colors_deform(src, F, J, region, origin):
    """Twin of ``_kernels.warp_step_color_kernel``: a copy of ``src`` with src∘W pasted on
    ``region``; returns (dst float64, outside, min det(DW), count det <= 0) over the region."""
    m, jac = _window_map(F, J, origin)
    h, w = region.shape
    dst = np.array(src, dtype=np.float64)
    x0, y0 = origin
    dst[y0:y0 + h, x0:x0 + w][region] = bilinear_deform(src, m)[region]
    det = np.linalg.det(jac)[region]
    return dst, _outside(m, src.shape[:2]) & region, det.min(), int((det <= 0).sum())


def warp_relit_step_deform(src, F, J, region, origin, lighting, prev_is_color, stretch=None,
                           height=None):
    """Twin of ``transport._kernels.warp_step_buffers_kernel`` (float64), relit when
    ``lighting`` is given (None: the kernel's own output, the warped previous result).

    ``src``: dict of color, result, albedo, residue, normals (H, W, 3), known (H, W).
    Colour and previous result sampled bilinearly at W; albedo, residue and normals from
    the known corners (their weight renormalised; known where it is >= 1/2 and W is inside);
    normals blended, normalised and carried by the gradient rule in homogeneous form
    (n_x J00 - n_y J10, -n_x J01 + n_y J11, n_z), normalised; relit by Blinn-Phong plus the
    residue where known, the warped previous result elsewhere. Returns the new dict.
    With ``stretch`` (h, w, 3) and ``height`` (a SourceHeight): the normals of the scale
    depth model (:func:`scale_normals`, the relief read by :func:`relief_at`).
    """
    m, jac = _window_map(F, J, origin)
    kn = np.asarray(src["known"], dtype=np.float64)[..., None]
    color_w = bilinear_deform(src["color"], m)
    prev_w = color_w if prev_is_color else bilinear_deform(src["result"], m)
    wsum = bilinear_deform(kn, m)[..., 0]
    ok = ~_outside(m, kn.shape[:2]) & (wsum >= 0.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        albedo_w = np.where(ok[..., None], bilinear_deform(src["albedo"] * kn, m) / wsum[..., None], 0)
        residue_w = np.where(ok[..., None], bilinear_deform(src["residue"] * kn, m) / wsum[..., None], 0)
        n = bilinear_deform(src["normals"] * kn, m)
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
        if height is None:
            a = np.stack([n[..., 0] * jac[..., 0, 0] - n[..., 1] * jac[..., 1, 0],
                          -n[..., 0] * jac[..., 0, 1] + n[..., 1] * jac[..., 1, 1], n[..., 2]], axis=-1)
            a = a / np.linalg.norm(a, axis=-1, keepdims=True)
        else:
            rel = relief_at(height.relief, height.known, height.origin, m, kn.shape[:2])
            bend = relief_at(height.bend, height.known, height.origin, m, kn.shape[:2])
            share = relief_at(None, height.known, height.origin, m, kn.shape[:2], share=True)
            a = scale_normals(n, jac, stretch, rel, height.base, bend, share=share)
    known_w = ok & np.isfinite(a).all(axis=-1)
    normals_w = np.where(known_w[..., None], a, 0.0)
    if lighting is None:
        result_w = prev_w
    else:
        L = lighting
        relit = blinn_phong_shade(albedo_w, normals_w, L.ambient, L.direction, L.intensity,
                                  L.specular, L.shininess, L.specular_color, L.color) + residue_w
        result_w = np.where(known_w[..., None], relit, prev_w)
    out = {k: np.array(v, dtype=np.float64 if k != "known" else bool) for k, v in src.items()}
    h, w = region.shape
    x0, y0 = origin
    for k, v in (("color", color_w), ("result", result_w), ("albedo", albedo_w),
                 ("residue", residue_w), ("normals", normals_w), ("known", known_w)):
        out[k][y0:y0 + h, x0:x0 + w][region] = v[region]
    return out


def warp_split_deform(split, known, F, region, origin):
    """Twin of the split part of ``transport._kernels.warp_step_buffers_kernel`` (with_split)
    and ``paste_split_kernel``: the (H, W, 12) split sampled at W from the known corners
    (weights renormalised; where they carry >= 1/2 and W is inside), the neutral split
    (ratios 1, additive 0) elsewhere, pasted on ``region``; float64."""
    m, _ = _window_map(F, np.zeros(F.shape[:2] + (2, 2)), origin)
    kn = np.asarray(known, dtype=np.float64)[..., None]
    wsum = bilinear_deform(kn, m)[..., 0]
    ok = ~_outside(m, kn.shape[:2]) & (wsum >= 0.5)
    neutral = np.array([1.0] * 9 + [0.0] * 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        warped = np.where(ok[..., None], bilinear_deform(split * kn, m) / wsum[..., None], neutral)
    out = np.array(split, dtype=np.float64)
    h, w = region.shape
    x0, y0 = origin
    out[y0:y0 + h, x0:x0 + w][region] = warped[region]
    return out


def carry_defect_deform(src, F, region, split, lighting, origin, prev_is_color=False, direct_gain=None):
    """Twin of ``transport._kernels.defect_kernel`` (float64; the whole picture as the box):
    ``split`` (h, w, 12) of the window at ``origin`` plus, in its additive part, the colour
    (or previous result) read bilinearly at W less the split relit (:func:`relight_split`)
    with the albedo and the unit normal read at W from the known corners; only at region
    pixels whose read is known (weight >= 1/2, W inside, normal not zero) and lies more than
    1e-6 px from a pixel centre; ``direct_gain`` as :func:`relight_split`'s. Returns the new split."""
    m, _ = _window_map(F, np.zeros(F.shape[:2] + (2, 2)), origin)
    frac = m - np.floor(m)
    centre = (np.minimum(frac, 1.0 - frac) < 1e-6).all(axis=-1)
    kn = np.asarray(src["known"], dtype=np.float64)[..., None]
    wsum = bilinear_deform(kn, m)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        albedo = bilinear_deform(src["albedo"] * kn, m) / wsum[..., None]
        n = bilinear_deform(src["normals"] * kn, m) / wsum[..., None]
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / norm
    at = (np.asarray(region) != 0) & ~centre & ~_outside(m, kn.shape[:2]) & (wsum >= 0.5)
    at &= norm[..., 0] > 1e-12
    colour = bilinear_deform(src["color"] if prev_is_color else src["result"], m)
    again = relight_split(np.where(at[..., None], albedo, 0.0), np.where(at[..., None], n, 0.0),
                          split, lighting, at, gain=direct_gain)
    out = np.array(split, dtype=np.float64)
    out[..., 9:12] += np.where(at[..., None], colour - again, 0.0)
    return out


# -- shading: Blinn–Phong model (paper section 4) ------------------------------


def blinn_phong_shade(albedo, normals, ambient, direction, intensity, specular, shininess, specular_color=None,
                      color=None):
    """rho a + rho i l max(d.n, 0) + k_s s i max(h.n, 0)^alpha, h = normalize(d + v), float64,
    l the light's colour (None: white); a zero normal gives rho a only."""
    rho = np.asarray(albedo, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    h = d + np.array([0.0, 0.0, 1.0])
    h = h / np.linalg.norm(h)
    s = np.ones(3) if specular_color is None else np.asarray(specular_color, dtype=np.float64)
    col = np.ones(3) if color is None else np.asarray(color, dtype=np.float64)
    known = np.any(n != 0, axis=-1)[..., None]
    diffuse = np.maximum(n @ d, 0.0)[..., None]
    lobe = np.maximum(n @ h, 0.0)[..., None] ** shininess
    out = rho * np.asarray(ambient) + known * (rho * intensity * col * diffuse + specular * intensity * s * lobe)
    return out


def residue_masked_shading(shaded, albedo, normals, mask, lighting):
    """Twin of the residue of ``_kernels.relit_init_kernel``: shaded - model where mask, 0
    elsewhere (float64)."""
    L = lighting
    model = blinn_phong_shade(albedo, normals, L.ambient, L.direction, L.intensity, L.specular,
                              L.shininess, L.specular_color, L.color)
    return np.where(np.asarray(mask)[..., None], np.asarray(shaded, np.float64) - model, 0.0)


# -- light estimation: the joint fit (paper section 4) --------------------------


def joint_fit_scipy(rho, n, I, cens, wts, d0, e1, e2, x0, lo, hi, fscale, specular, per_channel, colour=None):
    """Twin of ``_kernels.joint_lm_kernel``: the same bounded (soft-L1) least squares by
    SciPy's ``least_squares`` (trf, numerical Jacobian), the light's colour ``colour`` (3,)
    held on the direct term (None: white). Returns the fitted x (P,)."""
    import math

    from scipy.optimize import least_squares

    nK = (3 if per_channel else 1) if specular else 0

    def residuals(x):
        u = d0 + x[4] * e1 + x[5] * e2
        d = u / np.linalg.norm(u)
        col = np.ones(3) if colour is None else np.asarray(colour, float)
        r = rho * (x[None, 0:3] + x[3] * np.maximum(n @ d, 0.0)[:, None] * col[None, :]) - I
        if specular:
            h = (d + [0.0, 0.0, 1.0]) / np.linalg.norm(d + [0.0, 0.0, 1.0])
            lobe = np.maximum(n @ h, 0.0) ** math.exp(x[6 + nK])
            K = x[6:9] if nK == 3 else np.repeat(x[6], 3)
            r = r + lobe[:, None] * K[None, :]
        r = r * wts[:, None]
        r[cens] = np.minimum(r[cens], 0.0)
        return r.ravel()

    free = hi - lo > 1e-9
    def sub(z):
        x = x0.copy()
        x[free] = z
        return residuals(x)
    loss = "soft_l1" if fscale > 0 else "linear"
    res = least_squares(sub, x0[free], bounds=(lo[free], hi[free]), loss=loss,
                        f_scale=fscale if fscale > 0 else 1.0, xtol=1e-14, ftol=1e-14, gtol=1e-14,
                        max_nfev=2000)
    x = x0.copy()
    x[free] = res.x
    return x


def paint_stroke_mask(shape, pts, radius):
    """Pixels whose centre lies within ``radius`` of the polyline ``pts`` (N, 2), by brute force
    over the whole picture (twin of ``shading.stroke_pixels``)."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    best = np.full(shape, np.inf)
    pts = np.asarray(pts, float).reshape(-1, 2)
    segs = [(pts[0], pts[0])] if len(pts) == 1 else list(zip(pts[:-1], pts[1:]))
    for a, b in segs:
        ab = b - a
        l2 = float(ab @ ab)
        t = np.clip(((xx - a[0]) * ab[0] + (yy - a[1]) * ab[1]) / l2, 0, 1) if l2 > 0 else 0.0 * xx
        best = np.minimum(best, (xx - a[0] - t * ab[0]) ** 2 + (yy - a[1] - t * ab[1]) ** 2)
    return best <= radius * radius + 1e-9


# -- the residue split (paper section 7) ---------------------------------------


def model_terms(albedo, normals, lighting):
    """(ambient, direct, specular) terms of the Blinn-Phong model, float64 (H, W, 3) each; the
    direct term times the light's colour."""
    rho = np.asarray(albedo, np.float64)
    n = np.asarray(normals, np.float64)
    zero = ~(np.abs(n).sum(-1) > 0)
    dn = np.where(zero, 0.0, np.maximum(n @ lighting.light, 0.0))
    hn = n @ lighting.half_vector
    p = lighting.params()
    lobe = np.where(zero | ~(hn > p[13]), 0.0, np.maximum(hn, 0.0) ** lighting.shininess)
    col = np.ones(3) if lighting.color is None else np.asarray(lighting.color, np.float64)
    return rho * lighting.ambient, rho * dn[..., None] * col, lobe[..., None] * p[10:13]


def split_residue(shaded, albedo, normals, lighting, mask):
    """Twin of ``_kernels.split_residue_kernel``: deficit from the lobe, the direct light, the
    ambient in turn; a lobe's share of an excess as its ratio (at most 2); the rest additive."""
    A, D, S = model_terms(albedo, normals, lighting)
    I = np.asarray(shaded, np.float64)
    M = A + D + S
    ra, rd, rs = np.ones_like(I), np.ones_like(I), np.ones_like(I)
    rest = np.minimum(I - M, 0.0)
    for term, ratio in ((S, rs), (D, rd), (A, ra)):
        big = term > 1e-9
        take = np.where(big, np.maximum(rest, -term), 0.0)
        ratio[big] = ((term + take) / np.where(big, term, 1.0))[big]
        rest = rest - take
    excess = (I > M) & (S > 1e-9) & (M > 0)
    rs[excess] = np.minimum(1.0 + (I - M)[excess] / M[excess], 2.0)
    black = I <= 0
    for term, ratio in ((A, ra), (D, rd), (S, rs)):
        ratio[black & (term != 0)] = 0.0
    out = np.concatenate([ra, rd, rs, np.zeros_like(I)], axis=-1).astype(np.float32)
    value = out[..., 0:3].astype(np.float64) * A + out[..., 3:6] * D + out[..., 6:9] * S
    out[..., 9:12] = np.asarray(shaded, np.float32).astype(np.float64) - value
    out[~mask] = [1.0] * 9 + [0.0] * 3
    return out


def view_gain(normals, gain):
    """g = c max(n_z, 0.05)^q, (H, W, 1)."""
    nz = np.maximum(np.asarray(normals, np.float64)[..., 2], 0.05)
    return (gain[0] * nz ** gain[1])[..., None]


def relight_split(albedo, normals, split, lighting, known, carry=(1.0, 1.0), visibility=None, gain=None):
    """Twin of ``_kernels.relight_split_kernel`` (zeros where not known)."""
    A, D, S = model_terms(albedo, normals, lighting)
    if visibility is not None:
        V = np.asarray(visibility, np.float64)[..., None]
        D, S = D * V, S * V
    if gain is not None:
        D = D * view_gain(normals, gain)
    r = split[..., :9].astype(np.float64)
    r = 1.0 + carry[0] * (r - 1.0)
    value = r[..., 0:3] * A + r[..., 3:6] * D + r[..., 6:9] * S
    out = np.maximum(value + carry[1] * split[..., 9:12].astype(np.float64), 0.0).astype(np.float32)
    out[~known] = 0.0
    return out


def unshadow_split(split, visibility, normals=None, gain=None):
    """Twin of ``_kernels.unshadow_split_kernel`` (a new array)."""
    out = split.astype(np.float64).copy()
    V = np.asarray(visibility, np.float64)[..., None]
    r = out[..., 3:9]
    deficit = (V < 1.0) & (r < 1.0)
    measured = deficit & (V > 0) & (r < V)
    unknown = deficit & ~measured
    r = np.where(measured, r / np.where(V > 0, V, 1.0), r)
    r = np.where(unknown, 1.0, r)
    if gain is not None:
        known = np.abs(np.asarray(normals)).sum(-1) > 0
        g = np.where(known[..., None], view_gain(normals, gain), 1.0)
        r[..., 0:3] = np.where(unknown[..., 0:3], r[..., 0:3], r[..., 0:3] / g)
    out[..., 3:9] = r
    return out.astype(np.float32)


def horizon_visibility(z, mask, direction, beta):
    """Twin of ``_shadow_kernels.horizon_visibility_kernel``: every pixel marched at once, t = 1, 2, ...
    px toward the light, the steepest occluder with four known corners kept."""
    H, W = z.shape
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    flat = np.hypot(d[0], d[1])
    out = np.ones((H, W))
    if flat < 1e-9:
        return out.astype(np.float32)
    ux, uy = d[0] / flat, -d[1] / flat
    elev = np.arctan2(d[2], flat)
    rise = np.tan(elev)
    zmax = z[mask].max()
    rr, cc = np.nonzero(mask)
    z0 = z[rr, cc]
    best = np.full(rr.size, -np.inf)
    alive = np.ones(rr.size, bool)
    for t in range(1, H + W + 2):
        x = cc + t * ux
        y = rr + t * uy
        alive &= (x >= 0) & (y >= 0) & (x <= W - 1) & (y <= H - 1) & (z0 + t * rise <= zmax)
        if not alive.any():
            break
        xi = np.clip(np.floor(np.where(alive, x, 0)).astype(int), 0, max(W - 2, 0))
        yi = np.clip(np.floor(np.where(alive, y, 0)).astype(int), 0, max(H - 2, 0))
        x1, y1 = np.minimum(xi + 1, W - 1), np.minimum(yi + 1, H - 1)
        corners = mask[yi, xi] & mask[yi, x1] & mask[y1, xi] & mask[y1, x1]
        fx, fy = x - xi, y - yi
        zq = ((z[yi, xi] * (1 - fx) + z[yi, x1] * fx) * (1 - fy) + (z[y1, xi] * (1 - fx) + z[y1, x1] * fx) * fy)
        s = np.where(alive & corners, (zq - z0) / t, -np.inf)
        best = np.maximum(best, s)
    v = np.where(np.isfinite(best), np.clip(0.5 + (elev - np.arctan(np.where(np.isfinite(best), best, 0.0)))
                                            / (2 * beta), 0.0, 1.0), 1.0)
    out[rr, cc] = v
    return out.astype(np.float32)


def pcg(M, b, x, iterations):
    """Twin of ``_shadow_kernels.pcg_csr_kernel``: Jacobi-preconditioned CG, a fixed number of steps."""
    inv = 1.0 / M.diagonal()
    x = np.array(x, np.float64)
    r = b - M @ x
    z = inv * r
    p = z.copy()
    rz = float(r @ z)
    for _ in range(iterations):
        if rz <= 0:
            break
        q = M @ p
        alpha = rz / float(p @ q)
        x = x + alpha * p
        r = r - alpha * q
        z = inv * r
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x


def height_least_squares(n, m, max_slope):
    """Twin of ``_shadow_kernels.mg_pcg_kernel`` (through ``shadows.integrate_multigrid``): the heights
    whose 4-neighbour differences inside ``m`` best match the mean slope of each pair, by a dense
    least-squares solve (SciPy's lsqr on the edge equations), mean 0 over each 4-connected part."""
    import scipy.ndimage as ndi
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    nz = np.maximum(n[..., 2], 1.0 / np.sqrt(1.0 + max_slope ** 2))
    gx, gy = -n[..., 0] / nz, n[..., 1] / nz
    slope = np.hypot(gx, gy)
    shrink = np.where(slope > max_slope, max_slope / np.maximum(slope, 1e-300), 1.0)
    gx, gy = gx * shrink, gy * shrink
    index = -np.ones(m.shape, int)
    index[m] = np.arange(int(m.sum()))
    rows, cols, vals, b = [], [], [], []
    h, w = m.shape
    for r in range(h):
        for c in range(w):
            for dr, dc, g in ((0, 1, gx), (1, 0, gy)):
                r2, c2 = r + dr, c + dc
                if r2 < h and c2 < w and m[r, c] and m[r2, c2]:
                    e = len(b)
                    rows += [e, e]
                    cols += [index[r2, c2], index[r, c]]
                    vals += [1.0, -1.0]
                    b.append(0.5 * (g[r, c] + g[r2, c2]))
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(b), int(m.sum())))
    z = np.zeros(m.shape)
    z[m] = spla.lsqr(A, np.array(b), atol=1e-14, btol=1e-14, iter_lim=100000)[0]
    labels, count = ndi.label(m)  # 4-connected
    for k in range(1, count + 1):
        z[labels == k] -= z[labels == k].mean()
    return z


def block_normals(n, m, factor):
    """Twin of ``_shadow_kernels.block_normals_kernel``: block means of the masked normals (the far
    edges padded with unknown pixels), renormalised, kept where half the block is known and
    the mean is not ~0."""
    H, W = m.shape
    h, w = -(-H // factor), -(-W // factor)
    out = np.zeros((h, w, 3))
    small = np.zeros((h, w), bool)
    for i in range(h):
        for j in range(w):
            blk = (slice(i * factor, (i + 1) * factor), slice(j * factor, (j + 1) * factor))
            mean = (n[blk] * m[blk][..., None]).sum((0, 1)) / factor ** 2
            length = np.linalg.norm(mean)
            if m[blk].sum() / factor ** 2 >= 0.5 and length > 1e-6:
                small[i, j] = True
                out[i, j] = mean / length
    return out, small


def coarse_laplacian_weights(wx, wy, ground, factor=2):
    """Twin of ``_shadow_kernels.mg_levels_kernel``'s coarse level: the Galerkin operator P^T L P of
    the graph Laplacian with right/below edge weights ``wx``, ``wy`` (h, w) and weights to a
    fixed 0 ``ground`` under the factor x factor aggregation P, read back as its coarse
    right/below edge weights, diagonal and ground (row sums)."""
    import scipy.sparse as sp

    h, w = wx.shape
    idx = np.arange(h * w).reshape(h, w)
    i, j, v = [], [], []
    for a, b, wt in ((idx[:, :-1], idx[:, 1:], wx[:, :-1]), (idx[:-1], idx[1:], wy[:-1])):
        i += [a.ravel(), b.ravel()]
        j += [b.ravel(), a.ravel()]
        v += [wt.ravel(), wt.ravel()]
    W = sp.csr_matrix((np.concatenate(v), (np.concatenate(i), np.concatenate(j))), shape=(h * w, h * w))
    L = sp.diags(np.asarray(W.sum(1)).ravel() + ground.ravel()) - W
    hc, wc = -(-h // factor), -(-w // factor)
    agg = ((np.arange(h)[:, None] // factor) * wc + np.arange(w)[None, :] // factor).ravel()
    P = sp.csr_matrix((np.ones(h * w), (np.arange(h * w), agg)), shape=(h * w, hc * wc))
    C = (P.T @ L @ P).toarray()
    cidx = np.arange(hc * wc).reshape(hc, wc)
    cx = np.zeros((hc, wc))
    cy = np.zeros((hc, wc))
    cx[:, :-1] = -C[cidx[:, :-1].ravel(), cidx[:, 1:].ravel()].reshape(hc, wc - 1)
    if hc > 1:
        cy[:-1] = -C[cidx[:-1].ravel(), cidx[1:].ravel()].reshape(hc - 1, wc)
    return cx, cy, np.diag(C).reshape(hc, wc), C.sum(1).reshape(hc, wc)


def light_colour_fit(rho, dn, y, w, cens, lo, hi, scale):
    """Twin of ``_kernels.light_colour_kernel``: per channel, (a_c, i_c) minimising the soft-L1
    (scale > 0; least squares for scale <= 0) cost of r = w (rho_c (a_c + i_c dn) - y_c),
    one-sided where censored, over lo_c <= a_c <= hi_c, i_c >= 0, by SciPy's bounded
    L-BFGS-B from a few starts. Returns (a (3,), i (3,), cost (3,))."""
    from scipy.optimize import minimize

    a_out, i_out, c_out = np.zeros(3), np.zeros(3), np.zeros(3)
    for c in range(3):
        def cost(x, c=c):
            r = w * (rho[:, c] * (x[0] + x[1] * dn) - y[:, c])
            r = np.where(cens.astype(bool) & (r > 0), 0.0, r)
            if scale > 0:
                return float(2 * scale * scale * np.sum(np.sqrt(1 + (r / scale) ** 2) - 1))
            return float(np.sum(r * r))
        bounds = [(None if not np.isfinite(lo[c]) else lo[c], None if not np.isfinite(hi[c]) else hi[c]),
                  (0.0, None)]
        best = None
        for x0 in ([min(max(0.0, lo[c]), hi[c]), 1.0], [min(max(0.1, lo[c]), hi[c]), 0.5]):
            res = minimize(cost, x0, method="L-BFGS-B", bounds=bounds,
                           options={"ftol": 1e-15, "gtol": 1e-13, "maxiter": 5000})
            if best is None or res.fun < best.fun:
                best = res
        a_out[c], i_out[c], c_out[c] = best.x[0], best.x[1], best.fun
    return a_out, i_out, c_out


# -- compose: the soft outline and Γ's membrane fill (paper section 7) ---------------------


def polyline_distance(pts, closed, shape, origin, reach):
    """Twin of ``compose._kernels.polyline_distance_kernel``: for every pixel centre of the
    window, the distance to every segment (brute force), the smallest one (the first segment
    on ties) if within ``reach`` (else inf), and |components| of the unit vector from its
    nearest point to the centre (the segment's normal when on it; 0 where none is within
    ``reach``)."""
    pts = np.asarray(pts, np.float64)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    cx, cy = xx + origin[0], yy + origin[1]
    nseg = len(pts) if closed else len(pts) - 1
    best = np.full((h, w), np.inf)
    ax, ay = np.zeros((h, w)), np.zeros((h, w))
    for s in range(nseg):
        p, q = pts[s], pts[(s + 1) % len(pts)]
        e = q - p
        l2 = float(e @ e)
        t = np.clip(((cx - p[0]) * e[0] + (cy - p[1]) * e[1]) / l2, 0.0, 1.0) if l2 > 0 else 0.0 * cx
        dx, dy = cx - (p[0] + t * e[0]), cy - (p[1] + t * e[1])
        d = np.sqrt(dx * dx + dy * dy)
        # the kernel visits only pixels in the segment's box grown by reach (floor/ceil)
        lo_x, hi_x = np.floor(min(p[0], q[0]) - reach), np.ceil(max(p[0], q[0]) + reach)
        lo_y, hi_y = np.floor(min(p[1], q[1]) - reach), np.ceil(max(p[1], q[1]) + reach)
        seen = (cx >= lo_x) & (cx <= hi_x) & (cy >= lo_y) & (cy <= hi_y)
        win = seen & (d <= reach) & (d < best)
        best = np.where(win, d, best)
        on = d <= 1e-12
        nx = np.where(on, abs(e[1]) / np.sqrt(l2) if l2 > 0 else 1.0, np.abs(dx) / np.where(on, 1.0, d))
        ny = np.where(on, abs(e[0]) / np.sqrt(l2) if l2 > 0 else 0.0, np.abs(dy) / np.where(on, 1.0, d))
        ax, ay = np.where(win, nx, ax), np.where(win, ny, ay)
    return best, ax, ay


def clip_polygon(poly, a, b, c):
    """The part of a convex polygon (N, 2) where a x + b y <= c (Sutherland–Hodgman)."""
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp, fq = a * p[0] + b * p[1] - c, a * q[0] + b * q[1] - c
        if fp <= 0:
            out.append(p)
        if (fp < 0 < fq) or (fq < 0 < fp):
            t = fp / (fp - fq)
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 2))


def polygon_area(poly):
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def pixel_area_in_convex(polygon, x, y):
    """Exact area of the unit pixel square centred on (x, y) inside a convex polygon (counter-
    clockwise in (x, y) with y down or up: the sign is fixed here), by clipping the square
    with each edge's half-plane."""
    poly = np.asarray(polygon, np.float64)
    sq = np.array([[x - 0.5, y - 0.5], [x + 0.5, y - 0.5], [x + 0.5, y + 0.5], [x - 0.5, y + 0.5]])
    area2 = float(np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]))
    sign = 1.0 if area2 > 0 else -1.0
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        # inside: to the left of p->q for a positive (counter-clockwise) polygon, where
        # (q - p) x (z - p) >= 0, i.e. a x + b y <= a p_x + b p_y
        a, b = sign * (q[1] - p[1]), -sign * (q[0] - p[0])
        sq = clip_polygon(sq, a, b, a * p[0] + b * p[1])
        if not len(sq):
            return 0.0
    return polygon_area(sq)


def _neighbour_sums(u, kind):
    """Sum and count of each pixel's 4-neighbours that are part of the problem (kind != 0),
    added up, down, left, right."""
    h, w = kind.shape
    part = kind != 0
    s = np.zeros_like(u)
    n = np.zeros((h, w))
    for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = np.zeros((h, w), bool)
        vals = np.zeros_like(u)
        ys, yd = slice(max(-dr, 0), h - max(dr, 0)), slice(max(dr, 0), h - max(-dr, 0))
        xs, xd = slice(max(-dc, 0), w - max(dc, 0)), slice(max(dc, 0), w - max(-dc, 0))
        nb[ys, xs] = part[yd, xd]
        vals[ys, xs] = u[yd, xd]
        s = s + np.where(nb[..., None], vals, 0.0)
        n = n + nb
    return s, n


def membrane_sweeps(u, kind, b, sweeps):
    """Twin of ``compose._kernels.membrane_sweeps_kernel``: red-black Gauss-Seidel of
    ``n u - sum u = b``, each colour (r + c even, then odd) updated at once from the other
    (whose values it reads only)."""
    u = np.array(u, np.float64)
    h, w = kind.shape
    rr, cc = np.mgrid[0:h, 0:w]
    for _ in range(sweeps):
        for colour in range(2):
            upd = (kind == 2) & ((rr + cc) % 2 == colour)
            s, n = _neighbour_sums(u, kind)
            new = (s + b) / np.maximum(n, 1)[..., None]
            u = np.where((upd & (n > 0))[..., None], new, u)
    return u


def membrane_residual(u, kind, b):
    """Twin of ``compose._kernels.membrane_residual_kernel`` (0 off the free pixels)."""
    s, n = _neighbour_sums(u, kind)
    return np.where((kind == 2)[..., None], b - (n[..., None] * u - s), 0.0)


def _children(R, C, h, w):
    """The fine pixels (r, c) of coarse cell (R, C) inside an (h, w) level (the 2x2 block)."""
    return [(r, c) for r in (2 * R, 2 * R + 1) for c in (2 * C, 2 * C + 1) if r < h and c < w]


def restrict(res, kind):
    """Twin of ``compose._kernels.restrict_kernel`` (loops)."""
    h, w = kind.shape
    H, W = (h + 1) // 2, (w + 1) // 2
    cb, ck = np.zeros((H, W, res.shape[2])), np.zeros((H, W), np.uint8)
    for R in range(H):
        for C in range(W):
            cells = _children(R, C, h, w)
            for r, c in cells:
                if kind[r, c] == 2:
                    cb[R, C] += res[r, c]
            if any(kind[r, c] == 1 for r, c in cells):
                ck[R, C] = 1
            elif any(kind[r, c] == 2 for r, c in cells):
                ck[R, C] = 2
    return cb, ck


def _coarse_corners(ck, r, c):
    """The coarse cells (yy, xx) and bilinear weights of fine pixel (r, c)'s read at
    ((r + 0.5) / 2 - 0.5, (c + 0.5) / 2 - 0.5), keeping the cells inside ``ck`` whose kind is
    not 0 and whose weight is positive (the read of both ``refine`` and ``prolong_add``)."""
    H, W = ck.shape
    y, x = (r + 0.5) * 0.5 - 0.5, (c + 0.5) * 0.5 - 0.5
    y0, x0 = int(np.floor(y)), int(np.floor(x))
    return [(yy, xx, wy * wx)
            for yy, wy in ((y0, 1 - (y - y0)), (y0 + 1, y - y0))
            for xx, wx in ((x0, 1 - (x - x0)), (x0 + 1, x - x0))
            if 0 <= yy < H and 0 <= xx < W and ck[yy, xx] != 0 and wy * wx > 0]


def prolong_add(ce, ck, u, kind):
    """Twin of ``compose._kernels.prolong_add_kernel``: free pixels gain the coarse correction
    bilinearly (cell-centred) over the cells that are part of the problem (fixed ones adding
    0), renormalised; the holding cell's where none is."""
    u = np.array(u, np.float64)
    for r, c in zip(*np.nonzero(kind == 2)):
        acc, tot = np.zeros(u.shape[2]), 0.0
        for yy, xx, wgt in _coarse_corners(ck, r, c):
            tot += wgt
            if ck[yy, xx] == 2:
                acc += wgt * ce[yy, xx]
        if tot > 0:
            u[r, c] += acc / tot
        elif ck[r // 2, c // 2] == 2:
            u[r, c] += ce[r // 2, c // 2]
    return u


def coarsen(u, kind):
    """Twin of ``compose._kernels.coarsen_kernel`` (loops, the obvious way)."""
    h, w = kind.shape
    H, W = (h + 1) // 2, (w + 1) // 2
    cu, ck = np.zeros((H, W, u.shape[2])), np.zeros((H, W), np.uint8)
    for R in range(H):
        for C in range(W):
            cells = _children(R, C, h, w)
            fixed = [u[r, c] for r, c in cells if kind[r, c] == 1]
            if fixed:
                ck[R, C] = 1
                cu[R, C] = np.sum(fixed, axis=0) / len(fixed)
            elif any(kind[r, c] == 2 for r, c in cells):
                ck[R, C] = 2
    return cu, ck


def refine(cu, ck, u, kind):
    """Twin of ``compose._kernels.refine_kernel``: bilinear (cell-centred) over the coarse
    cells that are part of the problem, renormalised; the holding cell where none is."""
    u = np.array(u, np.float64)
    for r, c in zip(*np.nonzero(kind == 2)):
        acc, tot = np.zeros(u.shape[2]), 0.0
        for yy, xx, wgt in _coarse_corners(ck, r, c):
            acc += wgt * cu[yy, xx]
            tot += wgt
        u[r, c] = acc / tot if tot > 0 else cu[r // 2, c // 2]
    return u


def harmonic_fill(values, kind):
    """The exact discrete harmonic fill (a sparse direct solve): free pixels the mean of their
    4-neighbours that are part of the problem, fixed ones the data."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    h, w = kind.shape
    free = np.flatnonzero(kind.ravel() == 2)
    idx = -np.ones(h * w, np.int64)
    idx[free] = np.arange(free.size)
    rows, cols, vals = [], [], []
    rhs = np.zeros((free.size, values.shape[2]))
    flat = values.reshape(-1, values.shape[2])
    for k, p in enumerate(free):
        r, c = divmod(int(p), w)
        nbrs = [(r + dr, c + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))
                if 0 <= r + dr < h and 0 <= c + dc < w and kind[r + dr, c + dc] != 0]
        rows.append(k), cols.append(k), vals.append(float(len(nbrs)))
        for rr, cc in nbrs:
            q = rr * w + cc
            if kind[rr, cc] == 2:
                rows.append(k), cols.append(idx[q]), vals.append(-1.0)
            else:
                rhs[k] += flat[q]
    A = sp.csr_matrix((vals, (rows, cols)), shape=(free.size, free.size))
    out = np.array(values, np.float64)
    sol = spsolve(A.tocsc(), rhs)
    out.reshape(-1, values.shape[2])[free] = sol.reshape(free.size, -1)
    return out


def band_means(band_rows, band_cols, rows, cols, g, values, under):
    """Twin of ``compose._kernels.band_means_kernel``: each listed pixel's neighbourhood
    gathered from the band's pixels (``band_rows``, ``band_cols``: one per row of
    ``values``/``under``) by brute force and weighted plainly."""
    R = (len(g) - 1) // 2
    band_rows, band_cols = np.asarray(band_rows), np.asarray(band_cols)
    ml, mu = np.zeros((len(rows), values.shape[1])), np.zeros((len(rows), values.shape[1]))
    for i, (r, c) in enumerate(zip(rows, cols)):
        near = np.flatnonzero((np.abs(band_rows - r) <= R) & (np.abs(band_cols - c) <= R))
        wt = g[band_rows[near] - r + R] * g[band_cols[near] - c + R]
        ml[i] = (wt[:, None] * values[near]).sum(axis=0) / wt.sum()
        mu[i] = (wt[:, None] * under[near]).sum(axis=0) / wt.sum()
    return ml, mu


def band_pixels(pts, closed, box, region, rim, reach, pad):
    """Twin of ``compose._kernels.band_pixels_kernel``: the box's distances to L by
    :func:`polyline_distance` (brute force), the coverage by the public
    ``compose.outline.half_plane_coverage`` (itself checked against polygon clipping) and
    the carry's smoothstep written out; the pixels outside ``region`` within ``pad`` whose
    coverage or carry is above 0, in row order. Returns (rows, cols, alpha, carry), box
    indices."""
    from rgbnwarp.compose.outline import half_plane_coverage

    x0, y0, x1, y1 = box
    inside = np.asarray(region)[y0:y1, x0:x1]
    dist, ax, ay = polyline_distance(pts, closed, inside.shape, (x0, y0), pad)
    out = ~inside & (dist <= pad)
    alpha = np.where(out & (dist <= rim + 1.0),
                     half_plane_coverage(rim - np.minimum(dist, 1e9), ax, ay), 0.0).astype(np.float32)
    if reach > 0:
        q = np.clip((reach - dist) / (0.5 * reach), 0.0, 1.0)
        carry = np.where(out, q * q * (3.0 - 2.0 * q), 0.0).astype(np.float32)
    else:
        carry = np.zeros(inside.shape, np.float32)
    rr, cc = np.nonzero(out & ((alpha > 0) | (carry > 0)))
    return rr, cc, alpha[rr, cc], carry[rr, cc]


def near_field(arc, arc_closed, target, closed, box, source, region, reach, far):
    """Twin of ``compose._kernels.near_field_kernel``: brute-force distances to the arc and
    to L (:func:`polyline_distance`); the box pixels in neither ``source`` nor ``region``
    within ``reach`` of the arc and at least 1 px farther from L (taken as 1e9 beyond
    ``far``) than from it, in row order (box indices)."""
    x0, y0, x1, y1 = box
    free = ~(np.asarray(source)[y0:y1, x0:x1] | np.asarray(region)[y0:y1, x0:x1])
    d_arc = polyline_distance(arc, arc_closed, free.shape, (x0, y0), reach)[0]
    d_l = polyline_distance(target, closed, free.shape, (x0, y0), far)[0]
    d_l = np.where(d_l <= far, d_l, 1e9)
    return np.nonzero(free & (d_arc <= reach) & (d_l - np.where(d_arc <= reach, d_arc, 0.0) >= 1.0))


def outline_blend(values, under, alpha, carry, at, mean_l, mean_u):
    """Twin of ``compose._kernels.blend_kernel``: the soft outline's composite in float32
    NumPy arithmetic (the coverage blend, then the carried pixels' gain where the layer's
    local mean is darker, else the added difference of the means)."""
    one = np.float32(1.0)
    a = alpha[:, None]
    out = a * values + (one - a) * under
    c = carry[at, None]
    dark = mean_l < mean_u
    gain = one + c * (mean_l / np.where(dark, mean_u, one) - one)
    out[at] = np.where(dark, out[at] * gain, out[at] + c * (mean_l - mean_u))
    return out


# -- files: the compressed-data walks of rgbnwarp.io._codec (issue 26) ------------------------------


def jpeg_scan_status(data, start, end, n_mcus, blocks, tables, restart):
    """Twin of ``_codec.check_jpeg_scan``: is one sequential JPEG scan whole? 0 whole, else
    damaged. Unstuffs the scan into restart intervals of bits, decodes every symbol with a
    dictionary of the canonical Huffman codes, and checks every interval is used up exactly.

    ``blocks``: ``[(dc table id, ac table id)]`` of one MCU; ``tables``: ``{(class, id):
    (counts, values)}`` as in a DHT segment."""
    codes = {}
    for key, (counts, values) in tables.items():
        code, k, book = 0, 0, {}
        for length in range(1, 17):
            for _ in range(int(counts[length - 1])):
                book[(length, code)] = int(values[k])
                code += 1
                k += 1
            code <<= 1
        codes[key] = book
    # the intervals between restart markers, unstuffed, and the marker number after each
    intervals, cur, i = [], [], start
    data = bytes(data)
    while i < end:
        b = data[i]
        if b != 0xFF:
            cur.append(b)
            i += 1
            continue
        while i + 1 < end and data[i + 1] == 0xFF:  # fill bytes
            i += 1
        nb = data[i + 1] if i + 1 < end else None
        if nb == 0x00:  # a stuffed 0xFF
            cur.append(0xFF)
            i += 2
        elif nb is not None and 0xD0 <= nb <= 0xD7:
            intervals.append((cur, nb - 0xD0))
            cur, i = [], i + 2
        else:
            i += 1
    intervals.append((cur, None))
    per = restart if restart > 0 else n_mcus
    groups = [min(per, n_mcus - g) for g in range(0, n_mcus, per)]
    for g, count in enumerate(groups):
        if g >= len(intervals):
            return 2
        payload, marker = intervals[g]
        if g + 1 < len(groups) and marker != g % 8:
            return 4
        bits = "".join(f"{b:08b}" for b in payload)
        pos = 0

        def symbol(book):
            nonlocal pos
            for length in range(1, 17):
                if pos + length > len(bits):
                    raise EOFError
                value = book.get((length, int(bits[pos:pos + length], 2)))
                if value is not None:
                    pos += length
                    return value
            raise ValueError

        try:
            for _ in range(count):
                for dc, ac in blocks:
                    s = symbol(codes[(0, dc)])
                    if s > 16 or pos + s > len(bits):
                        raise ValueError if s > 16 else EOFError
                    pos += s
                    k = 1
                    while k < 64:
                        rs = symbol(codes[(1, ac)])
                        r, s = rs >> 4, rs & 15
                        if s:
                            k += r
                            if pos + s > len(bits):
                                raise EOFError
                            pos += s
                        elif r == 15:
                            k += 15
                        else:
                            break
                        k += 1
        except ValueError:
            return 1
        except EOFError:
            return 2
        if (len(bits) - pos) // 8:  # whole bytes left over
            return 3
    return 0


def lzw_decode(data, expected):
    """Twin of ``_codec.check_lzw``: decode a TIFF LZW strip with a table of byte strings;
    (0 whole or 1 damaged or 2 short, the decoded bytes). Stops at ``expected`` bytes as
    libtiff does."""
    bits = "".join(f"{b:08b}" for b in bytes(data))
    pos, width, table, prev, out = 0, 9, None, None, b""

    def reset():
        return {i: bytes([i]) for i in range(256)}, 258

    table, nxt = reset()
    while pos + width <= len(bits) and len(out) < expected:
        code = int(bits[pos:pos + width], 2)
        pos += width
        if code == 257:
            break
        if code == 256:
            (table, nxt), width, prev = reset(), 9, None
            continue
        if prev is None:
            if code > 255:
                return 1, len(out)
            out += table[code]
            prev = table[code]
            continue
        if code in table:
            entry = table[code]
        elif code == nxt:
            entry = prev + prev[:1]
        else:
            return 1, len(out)
        if nxt > 5118:
            return 1, len(out)
        table[nxt] = prev + entry[:1]
        nxt += 1
        if nxt >= (1 << width) - 1 and width < 12:
            width += 1
        out += entry
        prev = entry
    return (0 if len(out) >= expected else 2), len(out)


def packbits_decode(data, expected):
    """Twin of ``_codec.check_packbits``: decode a PackBits strip; 0 if it gives exactly
    ``expected`` bytes, else damaged."""
    data, out, i = bytes(data), bytearray(), 0
    while len(out) < expected:
        if i >= len(data):
            return 2
        n = data[i] if data[i] < 128 else data[i] - 256
        i += 1
        if n >= 0:
            if i + n + 1 > len(data):
                return 2
            out += data[i:i + n + 1]
            i += n + 1
        elif n != -128:
            if i >= len(data):
                return 2
            out += bytes([data[i]]) * (1 - n)
            i += 1
    return 0 if len(out) == expected else 3
