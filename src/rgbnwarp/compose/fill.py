"""Γ = Ω − Λ, what the deformed object no longer covers, filled to look like its surroundings.

Methods (:data:`FILL_METHODS`):

- ``membrane`` (the default): in linear light, the background's low frequencies continued
  across Γ by a membrane -- Laplace's equation with the background around Γ as data,
  solved coarse to fine on a pyramid (:func:`membrane`), so gradients and shading carry
  on -- times the background's own fine texture, copied in overlapping patches from the
  ring of background around Γ (ratios to its local mean, blended in the log domain so that
  their contrast is kept), so Γ is as grainy as what surrounds it, with the background's
  own colour structure rather than independent noise per channel. A product of
  non-negative factors: never below 0.
- ``telea``, ``ns``: OpenCV's inpainting (Telea's fast marching, Navier–Stokes) with a
  Gaussian grain matched to the ring's, clipped at 0.
- ``none``: Γ is left as it is.

Only background feeds a fill: Γ itself, the deformed object (``exclude``, Λ) and, where
enough background is left without them, the pixels to ``avoid`` (the object's known
pixels outside Λ) are no source. Each fill reads a window of Γ's bounding box padded by
:func:`fill_margin`, so a picture cropped to hold that window fills to the same bits.

Conventions: arrays ``[row, col, channel]``, linear float32 pictures.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .._shared.box import mask_box
from ..errors import InputError
from . import _kernels as K
from scipy.spatial import cKDTree

__all__ = ["FILL_METHODS", "DEFAULT_FILL", "fill_uncovered", "fill_margin", "membrane"]

# The default, membrane, measured against known backgrounds (benchmarks/outline.py, table 2):
# the lowest error of the methods on every background and the only one whose grain and chroma
# grain are within 1.5x the surroundings'; its error is at most 0.8 of a flat fill's once the
# grain is taken off, and pixel by pixel under what the true background with another draw of its
# grain scores. (One list for the command line too: rgbnwarp._shared.choices.)
from .._shared.choices import DEFAULT_FILL, FILL_METHODS  # noqa: E402

#: Side of the texture patches copied from the ring (px) and the scale below which the
#: background counts as texture (the Gaussian sigma of its local mean): coarser structure
#: is the membrane's.
PATCH = 12
SIGMA = 3.0
#: Gauss-Seidel sweeps per pyramid level, and at the coarsest level.
SWEEPS = 8
COARSE_SWEEPS = 32
#: Multigrid V-cycles after the first coarse-to-fine pass.
CYCLES = 2


def fill_margin(method=DEFAULT_FILL, radius=5.0) -> int:
    """Pixels around Γ's bounding box that :func:`fill_uncovered` reads (and only those):
    a picture cropped to hold that box padded by this margin fills to the same bits."""
    if method == "membrane":
        return 2 * PATCH + 4
    return int(np.ceil(radius)) + 10


def fill_uncovered(image, uncovered, method=DEFAULT_FILL, *, radius=5.0, out=None, exclude=None,
                   avoid=None, noise=True, seed=0, also=()):
    """Fill Γ (what the object no longer covers) from the background around it.

    Parameters
    ----------
    image : (H, W, C) or (H, W) float32 array
        Linear picture; only pixels of ``uncovered`` change.
    uncovered : (H, W) bool array
        Γ = Ω − Λ.
    method : {"membrane", "telea", "ns", "none"}
        See the module's text.
    radius : float
        Neighbourhood radius of OpenCV's inpainting in pixels (``telea``, ``ns``).
    out : array, optional
        ``image`` itself (a float32 array) to fill in place, without copying the picture.
    exclude : (H, W) bool array, optional
        Pixels that must not feed the fill: the deformed object (Λ). Γ takes the
        background's colour only, not the object's (a halo otherwise).
    avoid : (H, W) bool array, optional
        Pixels that should not feed the fill either when enough background is left without
        them: the object's known pixels outside Λ (the mask says what is object).
    noise : bool
        Give Γ the background's fine texture (``membrane``: copied from the ring; ``telea``,
        ``ns``: zero-mean Gaussian grain with the ring's standard deviation after a 5x5 blur
        is taken off, seeded by ``seed``).
    seed : int
        Seeds the choice of texture patches (or the grain).
    also : sequence of (H, W, C) float32 arrays
        More pictures of the same size filled in place the same way, each as its own
        call would fill it (its own values, the same patches or grain): Γ's window, its
        sources and the texture's layout are made once for all.

    Returns
    -------
    (H, W, C) float32 array (``out`` when given); outside Γ every pixel is ``image``'s, bit
    for bit; inside it, never negative and never NaN.
    """
    if method not in FILL_METHODS:
        raise InputError(f"fill method must be one of {', '.join(FILL_METHODS)}, got {method!r}")
    img = np.asarray(image, dtype=np.float32)
    mask = np.asarray(uncovered, dtype=bool)
    if mask.shape != img.shape[:2]:
        raise InputError(f"uncovered mask has shape {mask.shape} but the image is {img.shape[:2]}")
    masks = {}
    for name, m in (("exclude", exclude), ("avoid", avoid)):
        if m is not None:
            m = np.asarray(m, dtype=bool)
            if m.shape != mask.shape:
                raise InputError(f"{name} mask has shape {m.shape} but the image is {img.shape[:2]}")
        masks[name] = m
    if out is None:
        out = img.copy()
    elif out is not image or img is not image:
        raise InputError("fill_uncovered(out=...) must be the image itself, a float32 array "
                         "(in-place fill)")
    also = list(also)
    for k, other in enumerate(also):
        if not (isinstance(other, np.ndarray) and other.dtype == np.float32 and other.shape[:2] == mask.shape
                and other.flags.writeable):
            raise InputError(f"fill_uncovered(also=...)[{k}] must be a writable float32 array of "
                             f"size {mask.shape[0]}x{mask.shape[1]} (filled in place), got "
                             f"{getattr(other, 'dtype', type(other).__name__)} {np.shape(other)}")
    if method == "none" or not mask.any():
        return out
    if method == "membrane":
        plan = _MembranePlan(mask, masks["exclude"], masks["avoid"], img.shape[:2], noise, seed)
        plan.fill([out, *also])
        return out
    plan = _FillPlan(mask, masks["exclude"], masks["avoid"], radius, img.shape[:2])
    for target in (out, *also):
        plan.fill(target, cv2.INPAINT_TELEA if method == "telea" else cv2.INPAINT_NS, noise, seed)
    return out


def _window(mask, pad, shape):
    bx0, by0, bx1, by1 = mask_box(mask)
    r0, r1 = max(by0 - pad, 0), min(by1 + pad, shape[0])
    c0, c1 = max(bx0 - pad, 0), min(bx1 + pad, shape[1])
    return slice(r0, r1), slice(c0, c1)


def _sources(m, exclude, avoid, window):
    """Window pixels that may feed Γ's fill: neither Γ nor the excluded object, nor (when
    at least as much background as Γ is left, and 64 px) the pixels to avoid."""
    source = ~m
    if exclude is not None:
        source &= ~exclude[window]
    if avoid is not None:
        without = source & ~avoid[window]
        if np.count_nonzero(without) >= max(64, np.count_nonzero(m)):
            source = without
    if not source.any():  # nothing to take the fill from: all but Γ feeds it
        source = ~m
    return source


# -- membrane ---------------------------------------------------------------------------------


def membrane(values, kind, *, sweeps=SWEEPS, coarse_sweeps=COARSE_SWEEPS, cycles=CYCLES):
    """Solve Laplace's equation on the free pixels of ``values``, coarse to fine, in place.

    Parameters
    ----------
    values : (h, w, C) float64 array
        The data at the fixed pixels; the free ones are overwritten with the solution.
    kind : (h, w) uint8 array
        0: not part of the problem (a boundary with no data: the membrane meets it at a
        right angle), 1: fixed (data), 2: free.
    sweeps, coarse_sweeps : int
        Red-black Gauss-Seidel sweeps at each level and at the coarsest one.
    cycles : int
        Multigrid V-cycles after the first coarse-to-fine pass.

    Returns
    -------
    ``values``.

    Notes
    -----
    A first guess from a pyramid of the data (2x2 cells averaged level by level: a cell
    holding a fixed pixel is fixed with their mean, else free when it holds a free one; the
    coarsest level's free cells start at the data's mean, each finer level from the coarser
    one bilinearly, relaxed), then ``cycles`` multigrid V-cycles of the correction scheme (the
    residual summed onto twice the spacing, its correction solved there and added back
    bilinearly, relaxed before and after): the coarse levels carry the low frequencies that
    relaxation alone would take thousands of sweeps to spread. Within 1e-3 of the data's
    range of the discrete harmonic solution (a sparse direct solve, tests/compose/test_fill.py);
    never outside the data's range (the maximum principle).
    """
    kind = np.ascontiguousarray(kind, dtype=np.uint8)
    if not (kind == 2).any():
        return values
    levels = [(values, kind)]
    while min(levels[-1][1].shape) > 2 and (levels[-1][1] == 2).any():
        levels.append(_coarser(*levels[-1]))
    cu, ck = levels[-1]
    free = ck == 2
    if free.any():
        fixed = ck == 1
        cu[free] = cu[fixed].mean(axis=0) if fixed.any() else 0.0
        _relax(cu, ck, np.zeros_like(cu), coarse_sweeps)
    for fu, fk in reversed(levels[:-1]):
        if (fk == 2).any():
            _finer(cu, ck, fk.shape, fk, fu)
            _relax(fu, fk, np.zeros_like(fu), sweeps)
        cu, ck = fu, fk
    if cycles:
        hierarchy = _hierarchy(kind)
        for _ in range(int(cycles)):
            _vcycle(values, np.zeros_like(values), hierarchy, sweeps, coarse_sweeps)
    return values


def _hierarchy(kind):
    """The correction problem's levels, finest first: (kind, rows, cols, n_even) each; a
    coarse cell is fixed (a correction of 0) when it holds a fixed pixel, else free when it
    holds a free one (``rgbnwarp.compose._kernels.restrict_kernel``'s rule)."""
    levels = [(kind, *_lists(kind))]
    while min(kind.shape) > 2 and levels[-1][1].size >= 16:
        H, W = (kind.shape[0] + 1) // 2, (kind.shape[1] + 1) // 2
        ck = np.empty((H, W), np.uint8)
        K.restrict_kernel(np.zeros(kind.shape + (1,)), kind, np.empty((H, W, 1)), ck)
        kind = ck
        levels.append((kind, *_lists(kind)))
    return levels


def _vcycle(u, b, levels, sweeps, coarse_sweeps, depth=0):
    """One V-cycle of ``n u − Σ u = b`` on the free pixels (the correction scheme)."""
    kind, rows, cols, n_even = levels[depth]
    if depth == len(levels) - 1:
        K.membrane_sweeps_kernel(u, kind, b, rows, cols, n_even, int(coarse_sweeps))
        return
    pre = max(int(sweeps) // 2, 1)
    K.membrane_sweeps_kernel(u, kind, b, rows, cols, n_even, pre)
    res = np.zeros_like(u)
    K.membrane_residual_kernel(u, kind, b, rows, cols, res)
    ck = levels[depth + 1][0]
    cb = np.empty(ck.shape + (u.shape[2],))
    K.restrict_kernel(res, kind, cb, np.empty(ck.shape, np.uint8))
    ce = np.zeros_like(cb)
    _vcycle(ce, cb, levels, sweeps, coarse_sweeps, depth + 1)
    K.prolong_add_kernel(ce, ck, u, kind)
    K.membrane_sweeps_kernel(u, kind, b, rows, cols, n_even, pre)


def _lists(kind):
    """The free pixels' rows and columns, those with r + c even first, and their count."""
    rows, cols = np.nonzero(kind == 2)
    even = (rows + cols) % 2 == 0
    order = np.concatenate([np.flatnonzero(even), np.flatnonzero(~even)])
    return rows[order].astype(np.int64), cols[order].astype(np.int64), int(even.sum())


def _relax(u, kind, b, sweeps):
    """Red-black Gauss-Seidel sweeps over the free pixels (the kernel's lists)."""
    rows, cols, n_even = _lists(kind)
    K.membrane_sweeps_kernel(u, kind, b, rows, cols, n_even, int(sweeps))


def _coarser(u, kind):
    """The next pyramid level (``rgbnwarp.compose._kernels.coarsen_kernel``)."""
    H, W = (kind.shape[0] + 1) // 2, (kind.shape[1] + 1) // 2
    cu = np.empty((H, W, u.shape[2]))
    ck = np.empty((H, W), np.uint8)
    K.coarsen_kernel(u, kind, cu, ck)
    return cu, ck


def _finer(cu, ck, shape, kind, u):
    """The coarse solution at the finer level's free pixels, written into ``u``
    (``rgbnwarp.compose._kernels.refine_kernel``)."""
    K.refine_kernel(cu, ck, u, kind)


def _hann(p):
    u = (np.arange(p) + 0.5) / p
    return np.sin(np.pi * u) ** 2  # two of them shifted by p/2 sum to 1


class _MembranePlan:
    """What the membrane fill derives from Γ and its sources alone (not from a picture): the
    window, the pixel kinds, the ring the texture comes from and where each patch goes."""

    def __init__(self, mask, exclude, avoid, shape, noise, seed):
        self.window = _window(mask, fill_margin("membrane"), shape)
        m = self.m = mask[self.window]
        source = self.source = _sources(m, exclude, avoid, self.window)
        # the membrane's data: the background within 2 patches of Γ (the rest of the window
        # would only take part in the coarse levels' means, and is farther than relevant)
        reach = 2 * PATCH + 1
        near = cv2.dilate(m.astype(np.uint8), np.ones((reach, reach), np.uint8)) > 0
        self.kind = np.where(m, 2, np.where(source & near, 1, 0)).astype(np.uint8)
        self.gamma = np.nonzero(m)
        self.patches = None
        self.moments = None
        if noise:
            self._layout(seed)

    def _layout(self, seed):
        """Where each texture patch goes (on a grid every p/2 over Γ) and where it comes from
        (a random one of the ring's patches nearest to it: local texture, not one repeated)."""
        m, p, half = self.m, PATCH, PATCH // 2
        # patch centres whose whole patch is background 2 px in from its edge (where the local
        # mean is the background's own); a patch spans rows cy - p/2 .. cy + p/2 - 1
        inner = cv2.erode(self.source.astype(np.uint8), np.ones((5, 5), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)
        ok = cv2.erode(inner, np.ones((p, p), np.uint8), anchor=(half, half),
                       borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        ok[1::2] = False  # every other row and column: as good a choice, a quarter of the cost
        ok[:, 1::2] = False
        vy, vx = np.nonzero(ok)
        if not vy.size:
            return
        gy, gx = self.gamma
        # centres every p/2 from Γ's first row and column: each pixel of Γ lies in two
        # patches along each axis; keep those that meet Γ (a box sum of an integral image)
        ty = np.arange(gy.min(), gy.max() + half + 1, half)
        tx = np.arange(gx.min(), gx.max() + half + 1, half)
        h, w = m.shape
        cover = np.zeros((h + 2 * p, w + 2 * p), np.int64)  # padded by p: patches overhang
        cover[p:p + h, p:p + w] = m
        ii = np.pad(cover.cumsum(0).cumsum(1), ((1, 0), (1, 0)))
        TY, TX = np.meshgrid(ty, tx, indexing="ij")
        a0, b0 = TY + half, TX + half
        hits = ii[a0 + p, b0 + p] - ii[a0, b0 + p] - ii[a0 + p, b0] + ii[a0, b0]
        keep = hits > 0
        phase = ((TY - ty[0]) // half % 2) * 2 + (TX - tx[0]) // half % 2
        TY, TX, phase = TY[keep], TX[keep], phase[keep]
        tree = cKDTree(np.stack([vy, vx], axis=1))
        targets = np.stack([TY, TX], axis=1)
        dmin, _ = tree.query(targets)
        rng = np.random.default_rng(seed)
        src = np.empty((len(targets), 2), np.int64)
        for k, cand in enumerate(tree.query_ball_point(targets, dmin + p)):
            cand = sorted(cand)  # (the tree's order is not a promise; the seed's draw is)
            c = cand[rng.integers(len(cand))]
            src[k] = vy[c], vx[c]
        du, dv = np.meshgrid(np.arange(p) - half, np.arange(p) - half, indexing="ij")
        # source pixels (P, p, p) and target pixels in the padded frame, by phase: patches of
        # one phase do not overlap, so each phase adds in one vectorised step
        self.src_rc = (src[:, 0, None, None] + du, src[:, 1, None, None] + dv)
        self.dst_rc = (TY[:, None, None] + du + p, TX[:, None, None] + dv + p)
        self.phases = [np.flatnonzero(phase == f) for f in range(4)]
        win = np.outer(_hann(p), _hann(p))
        w2 = np.zeros((h + 2 * p, w + 2 * p))
        for sel in self.phases:
            w2[self.dst_rc[0][sel], self.dst_rc[1][sel]] += win * win
        self.win = win
        # overlapping patches averaged would lose contrast: their sum is divided by the root
        # of the summed squared weights instead, which keeps the variance of independent ones
        self.norm = 1.0 / np.sqrt(np.maximum(w2[p:p + h, p:p + w][gy, gx], 1e-12))
        self.patches = len(targets)

    def fill(self, pictures):
        """Fill Γ in each of ``pictures`` (float32) in place: their channels side by side, one
        membrane for all (every operation is per channel: each as it would be alone)."""
        views = [p[self.window] for p in pictures]
        views = [v[:, :, None] if v.ndim == 2 else v for v in views]
        sub = views[0] if len(views) == 1 else np.concatenate(views, axis=2)
        self._fill(sub)
        if len(views) > 1:
            k = 0
            for v in views:
                v[...] = sub[:, :, k:k + v.shape[2]]
                k += v.shape[2]

    def _fill(self, sub):
        """Fill Γ in ``sub`` ((h, w, C) float32, the window) in place."""
        source = self.source
        v = np.where(np.isfinite(sub), np.maximum(sub, np.float32(0)), np.float32(0))
        v[~source] = 0.0  # (nothing but the background feeds the fill)
        # the background's low frequencies (its local linear fit: a plain local mean beside
        # Γ would be pulled toward the far side of a gradient), the membrane's data
        low = self._local_linear(v)
        u = np.zeros(v.shape, np.float64)
        data = self.kind == 1
        u[data] = low[data]
        membrane(u, self.kind)
        gy, gx = self.gamma
        fill = u[gy, gx]
        if self.patches:
            # the ratios' reference: the plane (unbiased on a gradient), held above half the
            # local mean (a plane through a near-black background can touch 0 beside a
            # pixel that is not)
            ref = np.maximum(low, 0.5 * self._local_mean(v))
            fill = fill * np.exp(self._texture(v, ref))
        fill = np.clip(np.nan_to_num(fill, nan=0.0, posinf=0.0), 0.0, np.finfo(np.float32).max)
        if source.any():
            # never brighter than the brightest background that feeds it (a dark patch's
            # ratios over a brighter membrane can overshoot on a coarse, strong grain)
            fill = np.minimum(fill, v[source].max(axis=0))
        sub[gy, gx] = fill.astype(np.float32)

    def _local_linear(self, v):
        """At each pixel, the value of the least-squares plane through the background around
        it (Gaussian weights of sigma :data:`SIGMA` over the sources: first-order normalised
        convolution); the weighted mean where the plane is not determined."""
        if self.moments is None:
            r = int(np.ceil(3 * SIGMA))
            d = np.arange(-r, r + 1, dtype=np.float64)
            g = np.exp(-0.5 * (d / SIGMA) ** 2)
            self.kernels = (g, g * d, g * d * d)
            s = self.source.astype(np.float64)
            sep = lambda a, kx, ky: cv2.sepFilter2D(a, -1, kx, ky, borderType=cv2.BORDER_CONSTANT)  # noqa: E731
            g0, g1, g2 = self.kernels
            m0, mx, my = sep(s, g0, g0), sep(s, g1, g0), sep(s, g0, g1)
            mxx, mxy, myy = sep(s, g2, g0), sep(s, g1, g1), sep(s, g0, g2)
            # a = the first row of the inverse of [[m0 mx my] [mx mxx mxy] [my mxy myy]]
            c0 = mxx * myy - mxy * mxy
            c1 = my * mxy - mx * myy
            c2 = mx * mxy - my * mxx
            det = m0 * c0 + mx * c1 + my * c2
            ok = det > 1e-6 * np.maximum(m0, 1e-12) ** 3
            self.moments = (np.where(ok, c0, 1.0) / np.where(ok, det, 1.0),
                            np.where(ok, c1 / np.where(ok, det, 1.0), 0.0),
                            np.where(ok, c2 / np.where(ok, det, 1.0), 0.0),
                            np.where(ok, 0.0, 1.0 / np.maximum(m0, 1e-12)), ok)
        a0, a1, a2, mean_w, ok = self.moments
        g0, g1, g2 = self.kernels
        out = np.empty(v.shape, np.float64)
        for k in range(v.shape[2]):
            vk = np.ascontiguousarray(v[:, :, k], dtype=np.float64)
            f0 = cv2.sepFilter2D(vk, -1, g0, g0, borderType=cv2.BORDER_CONSTANT)
            fx = cv2.sepFilter2D(vk, -1, g1, g0, borderType=cv2.BORDER_CONSTANT)
            fy = cv2.sepFilter2D(vk, -1, g0, g1, borderType=cv2.BORDER_CONSTANT)
            out[:, :, k] = np.where(ok, a0 * f0 + a1 * fx + a2 * fy, f0 * mean_w)
        # (a plane may dip below the data's range where the background ends: clip to it)
        return np.clip(out, 0.0, None)

    def _local_mean(self, v):
        """The background's Gaussian-weighted mean around each pixel (sigma :data:`SIGMA`; never
        below a share of a pixel's own value: the ratios to it stay bounded)."""
        num = cv2.GaussianBlur(v, (0, 0), SIGMA)
        if num.ndim == 2:
            num = num[:, :, None]
        den = cv2.GaussianBlur(self.source.astype(np.float32), (0, 0), SIGMA)
        return num / np.maximum(den, np.float32(1e-12))[:, :, None]

    def _texture(self, v, low):
        """The ring's log-ratios to its local mean, copied patch by patch over Γ: (n, C)."""
        p = PATCH
        sr, sc = self.src_rc
        vs = v[sr, sc].astype(np.float64)  # (P, p, p, C)
        ls = low[sr, sc].astype(np.float64)
        eps = 0.1 * ls.reshape(-1, ls.shape[-1]).mean(axis=0) + 1e-7  # near-black stays finite
        logr = np.log((vs + eps) / (ls + eps))
        flat = logr.reshape(-1, logr.shape[-1])
        mean = flat.mean(axis=0)
        h, w = self.m.shape
        acc = np.zeros((h + 2 * p, w + 2 * p, v.shape[2]))
        weighted = self.win[None, :, :, None] * (logr - mean)
        dr, dc = self.dst_rc
        for sel in self.phases:
            acc[dr[sel], dc[sel]] += weighted[sel]
        gy, gx = self.gamma
        out = acc[gy + p, gx + p] * self.norm[:, None]
        # the blend keeps the patches' layout and contrast; their values are then mapped,
        # rank for rank, onto the copied pixels' own (per channel): the fill's grain has the
        # ring's distribution exactly, its mean and its levels (a quantised dark background's
        # zeros and ones) included
        q = (np.arange(out.shape[0]) + 0.5) / out.shape[0]
        for k in range(out.shape[1]):
            ref = np.sort(flat[:, k])
            order = np.argsort(out[:, k], kind="stable")
            out[order, k] = ref[np.minimum((q * ref.size).astype(np.int64), ref.size - 1)]
        return out


# -- OpenCV inpainting ---------------------------------------------------------------------------


class _FillPlan:
    """What :func:`fill_uncovered` (``telea``, ``ns``) derives from Γ and the exclusion alone
    (not from a picture): the window, the inpainting mask, the source pixels, the object's
    nearest background pixel and the grain's ring; :meth:`fill` fills one picture with it."""

    def __init__(self, mask, exclude, avoid, radius, shape):
        self.window = _window(mask, fill_margin("telea", radius), shape)
        self.radius = float(radius)
        m = self.m = mask[self.window]
        source = _sources(m, exclude, avoid, self.window)
        hole = ~source
        sub_mask = hole.astype(np.uint8) * 255
        self.source = source
        self.nearest = None
        if source.any() and (hole & ~m).any():
            # The object must not feed Γ, but inpainting all of it costs what Λ's size does (150 ms
            # on a 0.3-Mpx case): give its pixels the colour of the nearest background pixel instead
            # (one exact distance transform) and inpaint Γ alone, from background colours only.
            from scipy.ndimage import distance_transform_edt

            iy, ix = distance_transform_edt(hole, return_distances=False, return_indices=True)
            obj = hole & ~m
            w8 = source.astype(np.float32)
            self.nearest = (obj, iy[obj], ix[obj], w8, np.maximum(cv2.blur(w8, (7, 7)), 1e-6))
            sub_mask = m.astype(np.uint8) * 255
        self.sub_mask = sub_mask
        self.ring = None
        # the background's fine texture: what a 5x5 blur takes off it, in a ring around Γ
        near = cv2.dilate(m.astype(np.uint8), np.ones((17, 17), np.uint8)) > 0
        ring = near & source
        ring_in = cv2.erode(source.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        ring &= ring_in
        if ring.sum() >= 16:
            self.ring = ring

    def fill(self, out, flag, noise, seed):
        """Fill Γ in ``out`` (a float32 picture) in place."""
        m, source = self.m, self.source
        flat = out.ndim == 2
        sub = out[self.window]
        if flat:
            sub = sub[:, :, None]
        filled = np.empty_like(sub)
        feed = sub
        if self.nearest is not None:
            # (smoothed over the background alone, so that Γ's fill is as smooth as Telea's own and
            # the grain added below is the background's, not twice it)
            obj, iy, ix, w8, den = self.nearest
            smooth = np.stack([cv2.blur(np.ascontiguousarray(sub[:, :, k]) * w8, (7, 7))
                               for k in range(sub.shape[2])], axis=2) / den[:, :, None]
            feed = sub.copy()
            feed[obj] = smooth[iy, ix]
        for k in range(sub.shape[2]):
            # 16-bit codes over the window's value range: OpenCV 5's Telea gives garbage on
            # float32 input, and 1/65535 of the range is far below anything visible.
            chan = feed[:, :, k]
            lo = float(chan[source].min()) if source.any() else 0.0
            hi = float(chan[source].max()) if source.any() else 1.0
            scale = (hi - lo) / 65535.0 if hi > lo else 1.0
            codes = np.rint(np.clip((chan - lo) / scale, 0, 65535)).astype(np.uint16)
            res = cv2.inpaint(codes, self.sub_mask, self.radius, flag)
            filled[:, :, k] = res.astype(np.float32) * np.float32(scale) + np.float32(lo)
        if noise and self.ring is not None:
            rng = np.random.default_rng(seed)
            for k in range(sub.shape[2]):
                chan = np.where(source, sub[:, :, k], filled[:, :, k]).astype(np.float32)
                fine = chan - cv2.blur(chan, (5, 5))
                # a 5x5 box mean removes 1/25 of white noise's variance: undo that
                sd = float(np.std(fine[self.ring])) * math.sqrt(25.0 / 24.0)
                grain = rng.standard_normal(int(m.sum())).astype(np.float32) * np.float32(sd)
                filled[:, :, k][m] += grain
        # (grain on a dark background would go below black; none brighter than the brightest
        # background that feeds the fill)
        np.maximum(filled, 0.0, out=filled)
        if source.any():
            np.minimum(filled, sub[source].max(axis=0), out=filled)
        np.nan_to_num(filled, copy=False, nan=0.0)
        view = out[self.window]
        view[m] = (filled[:, :, 0] if flat else filled)[m]
