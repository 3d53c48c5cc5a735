"""The soft new outline along L: sub-pixel coverage and the warped layer beyond L.

A binary composite (Λ's pixel centres replaced, the rest kept) draws every new outline as
a pixel staircase, where a photo's own edges are one or two pixels soft. The composite is a
layer instead: the warped picture covers all of Λ and reaches ``rim`` pixels beyond L, where
its coverage falls from 1 to 0 with the exact area each pixel has inside the region Λ grown
by ``rim`` along L. Where W reads across the object's old outline, the warped colours hold
the object's own soft rim, so the rim is carried over rather than cut at L; the picture under
the layer (the original, or Γ's fill) shows through beyond it:

    composite = coverage · layer + (1 − coverage) · under        (linear light)

Inside Λ the coverage is 1 (the layer alone, as before), and beyond the band it is 0 (the
under picture, bit for bit). The fixed arc needs no band: the field is C¹ with F = 0 there.

Public: :func:`outline_coverage`, :func:`half_plane_coverage`, :func:`carry_weight`,
:func:`outline_band` (the band a step's layer reaches, sparse), :func:`near_field`,
:class:`OutlineLayer`, :data:`RIM`, :data:`REACH`.

Conventions: pixel (x, y) = (column, row), y down, the centre of pixel ``[r, c]`` at
(x=c, y=r), its footprint the unit square around it; polylines (N, 2) float (x, y); a
window's ``origin`` (x0, y0) is its top-left pixel.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from . import _kernels as K
import numba
from .._shared import parallel as _parallel

__all__ = ["RIM", "REACH", "outline_coverage", "half_plane_coverage", "carry_weight",
           "outline_band", "near_field", "uncovered_area", "OutlineBand", "OutlineLayer"]

RIM = 2.0
"""Pixels the warped layer reaches beyond L by default: the photo's own edge is 1-2 px soft
and half of it lies beyond the old outline, more where the ROI was drawn a little inside it
(chosen in ``benchmarks/outline.py``: 1.0, 1.5, 2.0, 2.5 and 3.0 px were measured)."""

REACH = 5.0
"""Pixels beyond L that the layer's smooth shading (a contact shadow) reaches by default;
the object's old near field, as wide, is refilled as part of Γ."""

CARRY_SIGMA = 1.0
"""Gaussian sigma (px) of the local means whose ratio is carried beyond the coverage."""


def half_plane_coverage(t, ax, ay):
    """Area of the unit pixel square that a half-plane covers.

    Parameters
    ----------
    t : float array
        Signed distance from the pixel centre to the half-plane's edge, positive when the
        centre is inside.
    ax, ay : float arrays
        Absolute components of the edge's unit normal.

    Returns
    -------
    float64 array in [0, 1], like ``t``.

    Notes
    -----
    Exact: the square's area projected on the normal is a box of width ``max(ax, ay)``
    convolved with one of width ``min(ax, ay)`` (a trapezoid), and the coverage is its
    integral up to ``t`` -- quadratic over the two ramps, linear between.
    """
    t = np.asarray(t, dtype=np.float64)
    a = np.maximum(np.asarray(ax, np.float64), np.asarray(ay, np.float64))
    b = np.minimum(np.asarray(ax, np.float64), np.asarray(ay, np.float64))
    a = np.maximum(a, 1e-12)  # (a unit normal has max(|nx|, |ny|) >= 0.707)
    lo, mid = 0.5 * (a + b), 0.5 * (a - b)
    thin = b < 1e-9  # an axis-aligned edge: the linear ramp alone
    bb = np.where(thin, 1.0, b)
    first = (t + lo) ** 2 / (2.0 * a * bb)
    middle = 0.5 * b / a + (t + mid) / a
    last = 1.0 - (lo - t) ** 2 / (2.0 * a * bb)
    out = np.where(t <= -mid, first, np.where(t < mid, middle, last))
    out = np.where(thin, t / a + 0.5, out)
    out = np.where(t <= -lo, 0.0, np.where(t >= lo, 1.0, out))
    return np.clip(out, 0.0, 1.0)


def outline_coverage(curve, inside, *, rim=RIM, closed=False, origin=(0, 0)):
    """Coverage of a window's pixels by the warped layer: Λ, and ``rim`` px beyond L.

    Parameters
    ----------
    curve : (N, 2) float array
        L in pixel (x, y), the new outline (N >= 2).
    inside : (h, w) bool array
        Λ in the window (pixel centres inside the target region).
    rim : float
        How far beyond L the layer reaches (px, >= 0); 0: no band, the binary Λ.
    closed : bool
        L closes on itself (a full-object deformation).
    origin : (x0, y0)
        The window's top-left pixel in the picture.

    Returns
    -------
    (h, w) float32 array in [0, 1]
        1 on Λ; outside it, at distance ``d`` from L, the area of the pixel inside the
        half-plane ``rim - d`` deep along the direction to the nearest point of L
        (:func:`half_plane_coverage`): for ``rim >= sqrt(2)/2`` the exact area coverage of
        Λ grown by ``rim`` along a straight stretch of L, and within 0.01 of it along
        curves of radius >= 3 px (tests/compose/test_outline.py); 0 farther than ``rim + 0.71``.

    Conventions: pixel (x, y) = (column, row); the footprint of pixel ``[r, c]`` is the
    unit square centred on (x0 + c, y0 + r).
    """
    inside = np.asarray(inside, dtype=bool)
    if inside.ndim != 2:
        raise InputError(f"inside must be an (h, w) mask, got shape {inside.shape}")
    pts = np.ascontiguousarray(curve, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise InputError(f"curve must be an (N, 2) array of N >= 2 finite (x, y) points, got "
                         f"shape {pts.shape}")
    if not (isinstance(rim, (int, float, np.integer, np.floating)) and math.isfinite(rim)
            and rim >= 0):
        raise InputError(f"rim must be a number of pixels >= 0, got {rim!r}")
    cov = inside.astype(np.float32)
    if rim == 0 or not inside.size:
        return cov
    dist, ax, ay = polyline_distance(pts, inside.shape, origin=origin, reach=rim + 1.0,
                                     closed=closed)
    out = ~inside & np.isfinite(dist)
    cov[out] = half_plane_coverage(rim - dist[out], ax[out], ay[out]).astype(np.float32)
    return cov


def polyline_distance(curve, shape, *, origin=(0, 0), reach, closed=False):
    """Distance of a window's pixel centres to a polyline, where it is at most ``reach``.

    Returns
    -------
    dist, ax, ay : (h, w) float64 arrays
        The distance (inf beyond ``reach`` of every segment) and the absolute components of
        the unit vector from the nearest point of the polyline to the centre.
    """
    h, w = int(shape[0]), int(shape[1])
    dist = np.full((h, w), np.inf)
    ax = np.zeros((h, w))
    ay = np.zeros((h, w))
    pts = np.ascontiguousarray(curve, dtype=np.float64)
    K.polyline_distance_kernel(pts, bool(closed), int(origin[0]), int(origin[1]), float(reach),
                               dist, ax, ay)
    dist[dist > reach] = np.inf
    return dist, ax, ay


def carry_weight(dist, rim, reach):
    """How much of the layer's smooth shading (its ratio to the picture under it) is carried
    beyond the coverage: 1 − d / ``reach`` beyond L, less the coverage's share.

    Parameters
    ----------
    dist : float array
        Distance of pixel centres outside Λ to L (px).
    rim : float
        The coverage's rim (:func:`outline_coverage`).
    reach : float
        Where the carry ends (px beyond L); 0: none.

    Returns
    -------
    float32 array in [0, 1] like ``dist``: 0 where the coverage is 1 and beyond ``reach``.
    """
    d = np.asarray(dist, dtype=np.float64)
    if not reach > 0:
        return np.zeros(d.shape, np.float32)
    t = np.clip((reach - d) / (0.5 * reach), 0.0, 1.0)  # 1 up to reach / 2, 0 from reach on
    return (t * t * (3.0 - 2.0 * t)).astype(np.float32)


class OutlineBand:
    """The band beyond L that a step's warped layer reaches (:func:`outline_band`).

    Attributes
    ----------
    rows, cols : (n,) int64 arrays
        Its pixels in the picture, in row order (``np.nonzero``'s).
    alpha : (n,) float32 array
        Their coverage (:func:`outline_coverage`'s values).
    carry : (n,) float32 array
        How much of the layer's smooth shading reaches them (:func:`carry_weight`).
    box : (x0, y0, x1, y1)
        The pixels' bounding box (half-open).
    """

    def __init__(self, rows, cols, alpha, carry):
        self.rows, self.cols, self.alpha, self.carry = rows, cols, alpha, carry
        self.box = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)

    def __len__(self):
        return int(self.rows.size)


def _scratch(k, w):
    """Each pool thread's ``k`` strip arrays of ``w`` columns (the strip kernels')."""
    return np.empty((numba.config.NUMBA_NUM_THREADS, k, K.STRIP, w))


def _curve_box(pts, pad, shape):
    """The box of a polyline's points padded by ``pad`` px, in an (H, W) picture, or None."""
    h, w = shape
    x0 = max(int(math.floor(pts[:, 0].min())) - pad, 0)
    y0 = max(int(math.floor(pts[:, 1].min())) - pad, 0)
    x1 = min(int(math.ceil(pts[:, 0].max())) + pad + 1, w)
    y1 = min(int(math.ceil(pts[:, 1].max())) + pad + 1, h)
    return None if x1 <= x0 or y1 <= y0 else (x0, y0, x1, y1)


def outline_band(curve, region, *, rim=RIM, reach=REACH, closed=False):
    """The pixels beyond L that a step's warped layer reaches, with their coverage and carry.

    Parameters
    ----------
    curve : (N, 2) float array
        L in pixel (x, y), the new outline (N >= 2).
    region : (H, W) bool array
        Λ in the picture.
    rim : float
        The coverage's rim (px, :func:`outline_coverage`); 0: no band.
    reach : float
        Where the carry of the layer's smooth shading ends (px beyond L, :func:`carry_weight`).
    closed : bool
        L closes on itself.

    Returns
    -------
    OutlineBand or None
        The pixels outside Λ whose coverage or carry is above 0 -- the values of
        :func:`outline_coverage` and :func:`carry_weight` there, bit for bit -- or None
        when there are none.

    Notes
    -----
    One compiled pass (``compose._kernels.band_pixels_kernel``) over L's box padded by the
    farther of the two reaches, a strip of rows at a time: the work is the band's and a
    comparison per pixel of the box, with no box-sized array.

    Conventions: pixel (x, y) = (column, row), y down.
    """
    if not rim > 0:
        return None
    pts = np.ascontiguousarray(curve, dtype=np.float64)
    region = np.asarray(region, dtype=bool)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
        raise InputError(f"curve must be an (N, 2) array of N >= 2 finite (x, y) points, got "
                         f"shape {pts.shape}")
    pad = int(math.ceil(max(rim + 1.0, reach))) + 1
    box = _curve_box(pts, pad, region.shape)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    region = np.ascontiguousarray(region)
    # (sized for the box, touched only as far as the band goes)
    rows, cols = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
    alpha, carry = np.empty(h * w, np.float32), np.empty(h * w, np.float32)
    n = K.band_pixels_kernel(pts, bool(closed), x0, y0, h, w, region, float(rim), float(reach),
                             float(pad), rows, cols, alpha, carry, _scratch(3, w))
    if not n:
        return None
    return OutlineBand(rows[:n] + y0, cols[:n] + x0, alpha[:n].copy(), carry[:n].copy())


def near_field(arc, target, source, region, *, reach=REACH, closed=False):
    """The object's old near field: pixels just outside its old outline that its layer
    carries beyond L, so that their old place is uncovered too (and refilled).

    Parameters
    ----------
    arc : (M, 2) float array or None
        The moving arc of the ROI (the whole ROI for a closed L), pixel (x, y).
    target : (N, 2) float array
        L, pixel (x, y).
    source, region : (H, W) bool arrays
        Ω and Λ (the pixels they cover are not the near field).
    reach : float
        How far from the arc (px).
    closed : bool
        The arc and L close on themselves.

    Returns
    -------
    (rows, cols) int64 arrays or None
        The pixels not covered, within ``reach`` of the arc and at least a pixel farther
        from L than from it (only where the outline moved in, past the pixel), in row
        order; None if none.

    Notes
    -----
    One compiled pass over the arc's box (``compose._kernels.near_field_kernel``), a strip
    of rows at a time; the distance to L only in strips that hold a candidate pixel.

    Conventions: pixel (x, y) = (column, row), y down.
    """
    if arc is None or not reach > 0:
        return None
    pts = np.ascontiguousarray(arc, dtype=np.float64)
    source, region = np.asarray(source, dtype=bool), np.asarray(region, dtype=bool)
    box = _curve_box(pts, int(math.ceil(reach)) + 1, region.shape)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    rows, cols = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
    # (a pixel farther from L than reach + 1 is a pixel 1 px farther from it than from the arc)
    n = K.near_field_kernel(pts, bool(closed), np.ascontiguousarray(target, dtype=np.float64),
                            bool(closed), x0, y0, h, w, np.ascontiguousarray(source),
                            np.ascontiguousarray(region), float(reach), float(reach) + 1.0, rows,
                            cols, _scratch(4, w))
    if not n:
        return None
    return rows[:n] + y0, cols[:n] + x0


class OutlineLayer:
    """The warped layer of one step beyond L: its band of pixels, their coverage and the
    warped values the transport leaves there.

    Parameters
    ----------
    rows, cols : (n,) int arrays
        The band's pixels in the picture, in row order (:class:`OutlineBand`).
    alpha : (n,) float32 array
        Their coverage (:func:`outline_coverage`).
    origin : (x0, y0)
        The top-left pixel of the field's window, which holds the band.
    shape : (h, w)
        The window's size.
    relit : bool
        Keep the relit result's values besides the colour warp's.
    carry : (n,) float32 array, optional
        How much of the layer's smooth shading is carried beyond its coverage
        (:func:`carry_weight`): the object's contact shadow, not the background's texture.

    Attributes
    ----------
    band : (h, w) bool array
        The band in the window.
    color, result : (n, 3) float32 arrays
        The layer's colour warp and (relit) result there, NaN until transported.
    buffers : dict or None
        Global mode (set to ``{}`` to ask for them): the layer's transported ``albedo``,
        ``normals``, residue ``split`` and ``known`` at the band, to relight it under the
        new light at the end (:meth:`relight`).
    opacity : (n, 1) float32 array or None
        The picture's own alpha carried there, for a picture with an alpha channel (the
        pipeline makes it; None otherwise).
    """

    def __init__(self, rows, cols, alpha, origin, shape, relit, carry=None):
        self.rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        self.cols = np.asarray(cols, dtype=np.int64).reshape(-1)
        self.origin = (int(origin[0]), int(origin[1]))
        n = self.rows.size
        self.alpha = np.asarray(alpha, dtype=np.float32).reshape(-1)
        self.carry = (np.zeros(n, np.float32) if carry is None
                      else np.asarray(carry, dtype=np.float32).reshape(-1))
        if self.alpha.shape != (n,) or self.carry.shape != (n,) or self.cols.shape != (n,):
            raise InputError(f"rows, cols, alpha and carry need one value per band pixel ({n}), "
                             f"got {self.cols.size}, {self.alpha.size} and {self.carry.size}")
        self.carry = np.maximum(self.carry - self.alpha, 0.0)  # (the coverage's share is taken)
        self.band = np.zeros((int(shape[0]), int(shape[1])), bool)
        self.band[self.rows - self.origin[1], self.cols - self.origin[0]] = True
        if n and not np.all(np.diff(self.rows * _KEY + self.cols) > 0):
            raise InputError("rows and cols must list the band's pixels once each, in row order")
        self._row_start = None
        self.color = np.full((n, 3), np.nan, np.float32)
        self.result = np.full((n, 3), np.nan, np.float32) if relit else None
        self.buffers = None
        self.under = self.written = None  # global mode: the relit picture's, at the blend
        self.opacity = None

    def __len__(self):
        return int(self.rows.size)

    def _rows(self):
        """The band's first row and each of its rows' first pixel (row order): (y0, (m + 1,)
        offsets)."""
        if self._row_start is None:
            y0 = int(self.rows[0]) if len(self) else 0
            y1 = int(self.rows[-1]) + 1 if len(self) else 0
            self._row_start = (y0, np.searchsorted(self.rows, np.arange(y0, y1 + 1)))
        return self._row_start

    def positions(self, rows, cols):
        """Where the pixels (``rows``, ``cols``, picture; all in the band) are in it."""
        key = self.rows * _KEY + self.cols
        return np.searchsorted(key, np.asarray(rows, np.int64) * _KEY + np.asarray(cols, np.int64))

    def release(self):
        """Drop the window-sized mask (a layer kept for a new light at the end keeps only
        its band's values)."""
        self.band = None

    def flat(self, box_origin, width):
        """The band's pixels as flat indices of a C-ordered box of ``width`` columns at
        ``box_origin`` (x, y)."""
        return (self.rows - int(box_origin[1])) * int(width) + (self.cols - int(box_origin[0]))

    def keep_hard(self, where):
        """No coverage and no carry at the band's pixels where ``where`` ((n,) bool) is True:
        there the picture under the layer stays as it is (the pipeline: where the mask says
        the under picture is object, which its own buffers relight)."""
        where = np.asarray(where, dtype=bool)
        self.alpha = np.where(where, np.float32(0.0), self.alpha)
        self.carry = np.where(where, np.float32(0.0), self.carry)

    def blend(self, picture, values, box_origin=(0, 0)):
        """Composite the layer over ``picture`` (a box of the picture at ``box_origin``) at
        the band's pixels, in place, in linear light::

            c = alpha · layer + (1 − alpha) · under
            c · (1 + carry · (m_l / m_u − 1))     where the layer is darker  (m_l < m_u)
            c + carry · (m_l − m_u)               where it is brighter

        ``m_l`` and ``m_u`` the local means of the layer and of the under picture (Gaussian,
        σ = :data:`CARRY_SIGMA` px, over the band): the layer's low frequencies -- a contact
        shadow, the darkening toward an outline -- reach ``carry`` beyond its coverage, while
        its fine texture (the background displaced by W) does not. Never negative when
        neither picture is, and a gain only ever darkens: over a black background the
        layer's light is added, not multiplied.
        """
        flat = self.flat(box_origin, picture.shape[1])
        rows = _pixel_rows(picture)
        self._blend_into(rows, flat, values, rows.take(flat, axis=0))

    def blend_relit(self, color, result, hard, box_origin=(0, 0)):
        """:meth:`blend` of the colour warp over ``color``, then :meth:`keep_hard` of ``hard``,
        then :meth:`blend` of the relit result over ``result``: the same bits, with the local
        means of both pictures gathered in one pass (:meth:`means` over their channels side
        by side; the relit blend's carried pixels are some of the colour one's)."""
        flat = self.flat(box_origin, color.shape[1])
        color_rows, result_rows = _pixel_rows(color), _pixel_rows(result)
        under_c, under_r = color_rows.take(flat, axis=0), result_rows.take(flat, axis=0)
        at = np.flatnonzero(self.carry > 0)
        means = None
        if at.size:
            means = self.means(np.concatenate([self.color, self.result], axis=1),
                               np.concatenate([under_c, under_r], axis=1), at)
        self._blend_into(color_rows, flat, self.color, under_c, at, None if means is None else
                         (means[0][:, :3], means[1][:, :3]))
        self.keep_hard(hard)
        if means is not None:
            still = self.carry[at] > 0
            at, means = at[still], (means[0][still, 3:], means[1][still, 3:])
        out = self._blend_into(result_rows, flat, self.result, under_r, at, means)
        if self.buffers is not None:
            self.under, self.written = under_r, out

    def _blend_into(self, rows, flat, values, under, at=None, means=None):
        """:meth:`composite` written into the picture's ``rows`` at ``flat`` in one compiled
        pass (``compose._kernels.blend_kernel``, the same bits); returns the values."""
        if at is None:
            at = np.flatnonzero(self.carry > 0)
        if means is None:
            means = self.means(values, under, at) if at.size else (np.zeros((0, values.shape[1]), np.float32),) * 2
        out = np.empty(values.shape, np.float32)
        K.blend_kernel(rows, flat, np.ascontiguousarray(values, np.float32),
                       np.ascontiguousarray(under, np.float32), self.alpha, self.carry, at,
                       np.ascontiguousarray(means[0], np.float32),
                       np.ascontiguousarray(means[1], np.float32), out)
        return out

    def composite(self, values, under, at=None, means=None):
        """The blended values ((n, C) float32) of the layer's ``values`` over ``under`` (both
        (n, C)), as :meth:`blend` writes them; ``at`` and ``means``: the carried pixels and
        their local means when already gathered."""
        a = self.alpha[:, None]
        out = a * values + (np.float32(1.0) - a) * under
        if at is None:
            at = np.flatnonzero(self.carry > 0)
        if at.size:
            mean_l, mean_u = self.means(values, under, at) if means is None else means
            c = self.carry[at, None]
            # darker (a shadow) as a gain, which keeps the grain under it and stays >= 0;
            # brighter (a rim light) as the added difference of the means, which is bounded
            # by the layer's own light (a gain over a black background would not be)
            dark = mean_l < mean_u
            gain = np.float32(1.0) + c * (mean_l / np.where(dark, mean_u, np.float32(1.0)) - np.float32(1.0))
            out[at] = np.where(dark, out[at] * gain, out[at] + c * (mean_l - mean_u))
        return out

    def means(self, values, under, at):
        """Gaussian means (sigma :data:`CARRY_SIGMA`, to 3 sigma) of the layer's ``values``
        and of the picture ``under`` it ((n, C) each) at the band's pixels ``at``
        (indices), over the band (normalised by the weight it holds;
        ``compose._kernels.band_means_kernel``: the band's work, not its box's). Each
        channel's means are its own (channels side by side give each one's bits)."""
        reach = int(np.ceil(3 * CARRY_SIGMA))
        d = np.arange(-reach, reach + 1, dtype=np.float64)
        g = np.exp(-0.5 * (d / CARRY_SIGMA) ** 2)
        y0, row_start = self._rows()
        vals = np.ascontiguousarray(np.nan_to_num(values, nan=0.0), dtype=np.float64)
        und = np.ascontiguousarray(under, dtype=np.float64)
        mean_l = np.empty((at.size, vals.shape[1]))
        mean_u = np.empty((at.size, vals.shape[1]))

        taps = len(g) * len(g)
        threads = numba.config.NUMBA_NUM_THREADS
        _parallel.run(K.band_means_kernel, row_start, self.cols, y0, self.rows[at], self.cols[at],
                      g, vals, und, mean_l, mean_u, np.empty((threads, taps), np.int64),
                      np.empty((threads, taps)), chunk=MEANS_CHUNK)
        return (np.maximum(mean_l, 0.0).astype(np.float32), np.maximum(mean_u, 0.0).astype(np.float32))


MEANS_CHUNK = 256
"""Band pixels per dynamic chunk of the means kernel (a few microseconds of work each)."""

_KEY = 1 << 32  # (row, col) -> one sortable key


def _pixel_rows(picture):
    """An (H, W, C) C-contiguous picture as (H W, C): a view (blend writes through it)."""
    if not (isinstance(picture, np.ndarray) and picture.ndim == 3 and picture.flags.c_contiguous
            and picture.flags.writeable):
        raise InputError("the picture to blend over must be a writable C-contiguous (H, W, C) "
                         "array (blended in place)")
    return picture.reshape(-1, picture.shape[2])


def uncovered_area(cons, *, soft=True):
    """Γ of a step as the warp fills it: Ω − Λ and, with a soft outline, the object's old
    near field (the pixels :func:`near_field` gives: the layer beyond L carries them, so their
    old place is uncovered too).

    Parameters
    ----------
    cons : rgbnwarp.constraints.Constraints
        The step's constraints (regions and processed curves).
    soft : bool
        Whether the step has a soft outline band (``WarpOptions.outline > 0`` and a band in
        the picture).

    Returns
    -------
    (H, W) bool array
        ``cons.uncovered`` itself when nothing is added.
    """
    gamma = cons.uncovered
    if not soft:
        return gamma
    closed = bool(cons.curves.closed)
    arc = cons.curves.roi if closed else cons.curves.moving_arc
    near = near_field(arc, cons.curves.target, cons.source_region, cons.target_region,
                      closed=closed)
    if near is None:
        return gamma
    gamma = gamma.copy()
    gamma[near] = True
    return gamma
