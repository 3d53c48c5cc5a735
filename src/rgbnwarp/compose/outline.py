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

Public: :func:`outline_coverage`, :func:`half_plane_coverage`, :class:`OutlineLayer`,
:data:`RIM`.

Conventions: pixel (x, y) = (column, row), y down, the centre of pixel ``[r, c]`` at
(x=c, y=r), its footprint the unit square around it; polylines (N, 2) float (x, y); a
window's ``origin`` (x0, y0) is its top-left pixel.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from . import _kernels as K

__all__ = ["RIM", "REACH", "outline_coverage", "half_plane_coverage", "carry_weight",
           "OutlineLayer"]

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
        curves of radius >= 3 px (tests/test_outline.py); 0 farther than ``rim + 0.71``.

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


class OutlineLayer:
    """The warped layer of one step beyond L: its band of pixels, their coverage and the
    warped values the transport leaves there (:func:`rgbnwarp.streaming.band_layer`).

    Parameters
    ----------
    band : (h, w) bool array
        Pixels of the field's window outside Λ that the layer reaches.
    alpha : (n,) float32 array
        Their coverage (:func:`outline_coverage`), in the order of ``np.nonzero(band)``.
    origin : (x0, y0)
        The window's top-left pixel.
    relit : bool
        Keep the relit result's values besides the colour warp's.
    carry : (n,) float32 array, optional
        How much of the layer's smooth shading is carried beyond its coverage
        (:func:`carry_weight`): the object's contact shadow, not the background's texture.

    Attributes
    ----------
    rows, cols : (n,) int arrays
        The band's pixels in the picture.
    color, result : (n, 3) float32 arrays
        The layer's colour warp and (relit) result there, NaN until transported.
    """

    def __init__(self, band, alpha, origin, relit, carry=None):
        self.band = np.asarray(band, dtype=bool)
        self.origin = (int(origin[0]), int(origin[1]))
        rr, cc = np.nonzero(self.band)
        self.alpha = np.asarray(alpha, dtype=np.float32).reshape(-1)
        self.carry = (np.zeros(rr.size, np.float32) if carry is None
                      else np.asarray(carry, dtype=np.float32).reshape(-1))
        if self.alpha.shape != rr.shape or self.carry.shape != rr.shape:
            raise InputError(f"alpha and carry need {rr.size} values (the band's pixels), got "
                             f"{self.alpha.size} and {self.carry.size}")
        self.carry = np.maximum(self.carry - self.alpha, 0.0)  # (the coverage's share is taken)
        self.rows, self.cols = rr + self.origin[1], cc + self.origin[0]
        self.index = np.full(self.band.shape, -1, np.int32)  # (a window-sized map: 4 B/px)
        self.index[rr, cc] = np.arange(rr.size, dtype=np.int32)
        self.color = np.full((rr.size, 3), np.nan, np.float32)
        self.result = np.full((rr.size, 3), np.nan, np.float32) if relit else None

    def __len__(self):
        return int(self.rows.size)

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
        ys, xs = self.rows - int(box_origin[1]), self.cols - int(box_origin[0])
        under = picture[ys, xs]
        a = self.alpha[:, None]
        out = a * values + (np.float32(1.0) - a) * under
        at = np.flatnonzero(self.carry > 0)
        if at.size:
            mean_l, mean_u = self._means(values, under, at)
            c = self.carry[at, None]
            # darker (a shadow) as a gain, which keeps the grain under it and stays >= 0;
            # brighter (a rim light) as the added difference of the means, which is bounded
            # by the layer's own light (a gain over a black background would not be)
            dark = mean_l < mean_u
            gain = np.float32(1.0) + c * (mean_l / np.where(dark, mean_u, np.float32(1.0)) - np.float32(1.0))
            out[at] = np.where(dark, out[at] * gain, out[at] + c * (mean_l - mean_u))
        picture[ys, xs] = out

    def _means(self, values, under, at):
        """Gaussian means (sigma :data:`CARRY_SIGMA`, to 3 sigma) of the layer and of the
        picture under it at the band's pixels ``at`` (indices), over the band (normalised by
        the weight it holds; ``compose._kernels.band_means_kernel``: the band's work, not its
        box's)."""
        from .. import _parallel

        reach = int(np.ceil(3 * CARRY_SIGMA))
        d = np.arange(-reach, reach + 1, dtype=np.float64)
        g = np.exp(-0.5 * (d / CARRY_SIGMA) ** 2)
        rr = (self.rows[at] - self.origin[1]).astype(np.int64)
        cc = (self.cols[at] - self.origin[0]).astype(np.int64)
        vals = np.ascontiguousarray(np.nan_to_num(values, nan=0.0), dtype=np.float64)
        und = np.ascontiguousarray(under, dtype=np.float64)
        mean_l = np.empty((at.size, vals.shape[1]))
        mean_u = np.empty((at.size, vals.shape[1]))
        _parallel.run(K.band_means_kernel, self.index, rr, cc, g, vals, und, mean_l, mean_u)
        return (np.maximum(mean_l, 0.0).astype(np.float32), np.maximum(mean_u, 0.0).astype(np.float32))
