"""Curve smoothing of paper section 5.1: cubic B-spline subdivision and the reverse-subdivision
filter of Samavati & Bartels, applied :data:`LEVELS` times to a supersampled curve.

Conventions: points are (x, y) = (column, row) pixels; closed curves without a repeated point.
"""

from __future__ import annotations

import math

import numpy as np

from .._shared.polyline import (_raw_curve, _closed_points,
    _dedup, _sub_arc, _unit, arc_length, point_at, resample, signed_area)
from ..sketch.lengths import SUPERSAMPLE
from scipy.linalg.lapack import dpbsv

# Fewest coarse points kept after the reduction (smaller curves are
# supersampled more finely instead, so that a tiny loop does not collapse).
_MIN_COARSE_CLOSED = 8
_MIN_COARSE_OPEN = 4  # intervals

# Normal matrix PᵀP of one cubic subdivision step (P: fine = P @ coarse) is the
# symmetric 5-band stencil below (row 2j of P is (1/8, 3/4, 1/8), row 2j+1 is
# (1/2, 1/2)); derived once here so that no sparse matrix is built per call.
_NORMAL_DIAG, _NORMAL_OFF1, _NORMAL_OFF2 = 35 / 32, 7 / 16, 1 / 64


#: Levels of reverse subdivision (each halves the point count).
LEVELS = 4


def _extend(points, closed, pad):
    """Pad a sequence for a symmetric filter: periodic, or odd reflection at the ends.

    Odd reflection (p_{-i} = 2 p_0 - p_i) keeps the end points: a symmetric
    filter that sums to one maps p_0 to itself.
    """
    if closed:
        return np.concatenate([points[-pad:], points, points[:pad]])
    head = 2 * points[0] - points[pad:0:-1]
    tail = 2 * points[-1] - points[-2:-pad - 2:-1]
    return np.concatenate([head, points, tail])


def _closed_normal_eigenvalues(m):
    """Eigenvalues of the circulant PᵀP for ``m`` coarse points (DFT of its stencil).

    They lie in [1/4, 2] (1/4 at the highest frequency), so the solve is well
    conditioned for every ``m``.
    """
    w = 2 * np.pi * np.arange(m // 2 + 1) / m
    return _NORMAL_DIAG + 2 * _NORMAL_OFF1 * np.cos(w) + 2 * _NORMAL_OFF2 * np.cos(2 * w)


def reverse_subdivide(points, closed=False):
    """One level of reverse subdivision: least-squares reversal of cubic B-spline subdivision.

    Finds the coarse polygon ``c`` whose cubic B-spline subdivision ``P c``
    is closest, in least squares, to the given fine polygon (Samavati &
    Bartels' reversal of subdivision by least-squares data fitting). It is
    solved exactly rather than with a truncated local filter: ``P (PᵀP)⁻¹ Pᵀ``
    is an orthogonal projection, so no frequency is amplified, whereas the
    7-tap local filter of Bartels & Samavati amplifies jitter of 4 to 24
    supersamples' period up to 3x over four levels. Reversing a subdivided polygon gives it back exactly.

    The normal equations ``PᵀP c = Pᵀ f`` are a 5-band stencil: circulant for
    a closed curve (solved by FFT, O(m log m)), banded symmetric positive
    definite for an open one (banded Cholesky, O(m)); nothing is assembled as
    a matrix.

    Parameters
    ----------
    points : (N, 2) float array
        Closed: N even. Open: N odd (the end points are kept exactly).

    Returns
    -------
    (N // 2, 2) (closed) or ((N + 1) // 2, 2) (open) float array
    """
    f = np.asarray(points, dtype=np.float64)
    n = len(f)
    if closed and n % 2:
        raise ValueError("closed reverse subdivision needs an even number of points")
    if not closed and n % 2 == 0:
        raise ValueError("open reverse subdivision needs an odd number of points")
    if closed:
        m = n // 2
        e, o = f[0::2], f[1::2]
        # (Pᵀf)_j = 3/4 f_2j + 1/8 (f_2j-2 + f_2j+2) + 1/2 (f_2j-1 + f_2j+1), indices mod n
        e_prev, o_prev = np.concatenate([e[-1:], e[:-1]]), np.concatenate([o[-1:], o[:-1]])  # np.roll(., 1)
        e_next = np.concatenate([e[1:], e[:1]])  # np.roll(., -1)
        rhs = 0.75 * e + 0.125 * (e_prev + e_next) + 0.5 * (o + o_prev)
        spec = np.fft.rfft(rhs, axis=0) / _closed_normal_eigenvalues(m)[:, None]
        return np.fft.irfft(spec, n=m, axis=0)

    m = (n + 1) // 2
    c = np.empty((m, 2))
    c[0], c[-1] = f[0], f[-1]
    if m > 2:
        # Remove the kept ends' contributions (column 0 of P is 1, 1/2, 1/8 on rows
        # 0, 1, 2; column m-1 likewise from the other end), then Pᵀ restricted to
        # the inner columns. Rows 0 and 2m-2 of g are then zero.
        g = f.copy()
        g[0] = 0.0
        g[-1] = 0.0
        g[1] -= 0.5 * f[0]
        g[2] -= 0.125 * f[0]
        g[-2] -= 0.5 * f[-1]
        g[-3] -= 0.125 * f[-1]
        e, o = g[0::2], g[1::2]
        rhs = 0.75 * e[1:-1] + 0.5 * (o[:-1] + o[1:]) + 0.125 * (e[:-2] + e[2:])
        q = m - 2
        ab = np.zeros((3, q))
        ab[0, 2:] = _NORMAL_OFF2
        ab[1, 1:] = _NORMAL_OFF1
        ab[2] = _NORMAL_DIAG
        # the end rows 0 and 2m-2 carry no inner column: one 1/64 term is missing there
        ab[2, 0] -= _NORMAL_OFF2
        ab[2, -1] -= _NORMAL_OFF2
        _, x, info = dpbsv(ab, rhs)  # LAPACK banded Cholesky (what solveh_banded wraps)
        if info != 0:  # pragma: no cover - PᵀP is positive definite for every m
            raise np.linalg.LinAlgError(f"reverse subdivision: banded solve failed (info={info})")
        c[1:-1] = x
    return c


def subdivide(points, closed=False):
    """One level of uniform cubic B-spline (Lane–Riesenfeld) subdivision.

    Open curves use odd reflection at the ends, so the end points stay.
    """
    c = np.asarray(points, dtype=np.float64)
    ext = _extend(c, closed, 1)
    prev, cur, nxt = ext[:-2], ext[1:-1], ext[2:]
    even = (prev + 6 * cur + nxt) / 8
    odd = (cur + nxt) / 2
    if closed:
        out = np.empty((2 * len(c), 2))
        out[0::2], out[1::2] = even, odd
        return out
    out = np.empty((2 * len(c) - 1, 2))
    out[0::2], out[1::2] = even, odd[:-1]
    out[0], out[-1] = c[0], c[-1]
    return out


def smooth(points, closed=False, *, levels=LEVELS, supersample=None, spacing=None):
    """Supersample, reduce ``levels`` times, rebuild, and resample uniformly.

    The curve is supersampled uniformly to at most ``supersample`` px
    (finer for very short curves, so that at least 8 coarse points remain on
    a closed curve and 4 intervals on an open one), reduced ``levels`` times
    with :func:`reverse_subdivide`, which keeps the overall shape and drops
    detail below about ``supersample * 2**levels`` px (hand jitter), then
    subdivided back ``levels`` times (no detail added) and resampled every
    ``spacing`` px.

    Parameters
    ----------
    points : (N, 2) float array
    closed : bool
    levels : int
    supersample : float, optional
        Default: :data:`SUPERSAMPLE` times the curve's size (the square root
        of its area when closed, a quarter of its length when open), so that
        smoothing does not depend on the picture's resolution.
    spacing : float, optional
        Spacing of the result; default ``supersample``.

    Returns
    -------
    (M, 2) float array
        Open curves keep their end points exactly; closed curves have no
        repeated last point.
    """
    raw = _raw_curve(points, closed)
    if supersample is None:
        size = math.sqrt(abs(signed_area(raw))) if closed else arc_length(raw)[-1] / 4
        supersample = SUPERSAMPLE * max(size, 1e-9)
    rebuilt = _rebuild(raw, closed, levels, supersample)
    return resample(rebuilt, supersample if spacing is None else spacing, closed)




def _rebuild(pts, closed, levels, supersample):
    """Supersample, reduce ``levels`` times and subdivide back (the core of :func:`smooth`).

    Returns
    -------
    (n, 2) float array (open: n + 1 points)
        ``rebuilt[k]`` is the smoothed image of the k-th supersample.
    """
    length = arc_length(pts, closed)[-1]
    block = 2 ** levels
    m = int(math.ceil(length / (supersample * block)))
    m = max(m, _MIN_COARSE_CLOSED if closed else _MIN_COARSE_OPEN)
    if closed:
        fine = point_at(pts, np.arange(m * block) * (length / (m * block)), closed=True)
    else:
        fine = point_at(pts, np.linspace(0.0, length, m * block + 1))
    return _reduce_and_rebuild(fine, closed, levels)


def _reduce_and_rebuild(fine, closed, levels=LEVELS):
    coarse = fine
    for _ in range(levels):
        coarse = reverse_subdivide(coarse, closed)
    rebuilt = coarse
    for _ in range(levels):
        rebuilt = subdivide(rebuilt, closed)
    return rebuilt


class _SmoothLoop:
    """A closed curve smoothed like :func:`smooth`, but supersampled from two anchor points.

    The supersamples start at the anchor P (raw arc position ``anchors[0]``)
    and fall on the anchor Q too: the arc P -> Q and the arc Q -> P are each
    sampled uniformly (at most ``supersample`` apart, together a multiple of
    ``2**LEVELS``). Two raw loops that agree between P and Q on
    one side and on the other are then sampled at the same points and
    smoothed identically, whatever their vertices, start or drawing
    direction; and P and Q have well-defined images (the supersamples 0 and
    ``n_pq``).

    Attributes
    ----------
    raw : (N, 2) float array
        The drawn loop (as :func:`_raw_curve` reads it), in its drawn orientation.
    dense : (M, 2) float array
        The smoothed loop resampled every ``supersample``, from P's image, in the raw orientation.
    anchor_positions : (2,) float array
        Arc positions of the images of P and Q on :attr:`dense` (the first is 0).
    """

    def __init__(self, raw, anchors, supersample):
        self.raw = raw
        self.supersample = supersample
        length = arc_length(raw, True)[-1]
        s0, s1 = float(anchors[0]) % length, float(anchors[1]) % length
        a = (s1 - s0) % length
        b = length - a
        block = 2**LEVELS
        na, nb = math.ceil(a / supersample - 1e-9), math.ceil(b / supersample - 1e-9)
        n = block * max(math.ceil((na + nb) / block), _MIN_COARSE_CLOSED)
        n_pq = int(np.clip(round(n * a / length), max(na, 1), n - max(nb, 1)))
        pos = np.concatenate([s0 + np.arange(n_pq) * (a / n_pq), s1 + np.arange(n - n_pq) * (b / (n - n_pq))])
        self.rebuilt = _reduce_and_rebuild(point_at(raw, pos, closed=True), True)
        self.dense = resample(self.rebuilt, supersample, closed=True)
        self._ring = np.vstack([self.dense, self.dense[:1]])
        self._cum_dense = arc_length(self._ring)
        # rebuilt[n_pq] on the resampled dense loop: dense vertex i sits at rebuilt arc
        # position i * (perimeter / n_dense); linear in between
        cr = arc_length(self.rebuilt, True)
        v = cr[n_pq] * (len(self.dense) / cr[-1])
        i = min(int(v), len(self.dense) - 1)
        q = self._cum_dense[i] + (v - i) * (self._cum_dense[i + 1] - self._cum_dense[i])
        self.anchor_positions = np.array([0.0, q])
        self.anchors = (s0, s1)

    def tangent(self, sigma):
        """Unit tangent (in the loop's orientation) of :attr:`dense` at arc position ``sigma``."""
        half = 2.0 * self.supersample
        return _unit(np.diff(self.at(np.array([sigma - half, sigma + half])), axis=0)[0])

    def at(self, sigma):
        """Points of :attr:`dense` at arc positions ``sigma`` (as :func:`point_at`, closed)."""
        cum, ring = self._cum_dense, self._ring
        sigma = np.mod(sigma, cum[-1])
        return np.column_stack([np.interp(sigma, cum, ring[:, 0]), np.interp(sigma, cum, ring[:, 1])])

    def sub_arc(self, s0, s1):
        """:func:`_sub_arc` of :attr:`dense` from ``s0`` forward to ``s1``."""
        return _sub_arc(self.dense, s0, s1, cum=self._cum_dense)
