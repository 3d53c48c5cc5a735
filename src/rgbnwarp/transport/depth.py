"""The depth model of the normal transport: how the height changes with the warp.

The paper's rule (section 6, ``keep``) carries the height: ``z*(x) = z(W(x))``, so the slopes
are ``g* = g(W) · DW``. A part grown uniformly by k (``DW = I / k``) keeps its height while its
outline grows: it flattens; a shrunk part steepens. ``scale`` lets the height above the part's
base follow the local stretch instead. With the base ``b = P + m`` (a plane P and a membrane m,
below) and the relief ``ρ = z − b``,

    z*(x) = P(x) + m(W(x)) + s(x) · ρ(W(x)),      s = det(DW)^(-1/2)

(for a uniform growth by k, ``s = k``: the part is the same shape, k times bigger, and keeps
its shading). Its gradient, with ``p = ∇P`` and g = ∇z read at W,

    ∇z* = p + (s · (g − p) − (s − 1) ∇m) · DW + ρ · ∇s,     ∇s = −s ∇det(DW) / (2 det(DW)),

takes s from a low-passed stretch (:class:`Stretch`: ``log s`` smoothed by a Gaussian of
σ = :data:`STRETCH_SIGMA` · √area(Ω) on one lattice over the step's window, from DF alone, and
read with its analytic gradient; exact where the stretch is uniform, and without the cone the
exact ``∇s`` draws at a skeleton's end) and the height itself (integrated from the step's source normals with
:func:`rgbnwarp.light.height_from_normals`, the project's one integrator). The compiled rule is
``transport._kernels.warp_normal_scale``, in the homogeneous form of the paper's rule: the
normal times ``n_z / s``, which needs no division by ``n_z``, so silhouettes (``n_z = 0``) stay
silhouettes and the relief term vanishes there instead of growing without bound.

Choices (docs/depth.md gives the measurements):

- **The base plane** P is fitted (least squares) to the height along the boundary of Ω ∩ known:
  at each border pixel (a known pixel of the ROI with a 4-neighbour outside the ROI or
  unknown), its height carried half a pixel outward to the digital boundary along its own
  slope, times 1 + sin²(tilt): linearly where the border faces the viewer, as a vertical
  tangent rises (``z = 2 δ ∂z/∂δ``: twice the linear step) where it is grazing, which is the
  foot of a silhouette. For a full-object edit the boundary is the object's outline (its base:
  a grown object rises from it), for an open L the ROI's boundary, where the part joins what
  does not move. At a silhouette the surface rises by about √(R·1 px) within the last pixel (R
  the rim's radius of curvature): the border pixels' own heights would put the base that much
  too high. A plane so that a tilted flat surface stays (nearly) flat under any warp. Fewer
  than three border pixels, or all on one line: a constant, their mean.
- **The membrane** m is the harmonic function over Ω ∩ known that takes, on the border pixels
  along the fixed arc, what the plane misses there, and 0 at a silhouette. It makes the relief
  0 where the part joins what does not move, so that the scaled height meets it with C¹
  continuity (there s = 1 and W = x, but ∇s ≠ 0: a relief left there would be a crease), and
  W carries it as the paper carries the height. With a fixed arc it also takes the plane's
  miss where the moving arc cuts through the surface (border pixels whose missing neighbours
  are known: the surface goes on beyond the ROI), smoothed along the cut
  (:data:`CUT_PASSES`): left in the relief, that miss is scaled by s where s peaks, at L, a
  cliff that shaded the band along L dark. A closed L has no membrane (m = 0), so a uniform
  growth stays exact.
- **Where the relief comes from**: the height over Ω's bounding box padded by
  :data:`HEIGHT_MARGIN` pixels (what W reads: Λ maps onto Ω), read at W from Ω's known pixels
  only; the same box for a tiled and an untiled step, so both give the same bits. A read
  outside it, or with less than half its bilinear weight on those pixels, has no relief; with
  a fixed arc, a read on the known surface beyond the cut (the band beyond L) takes its
  normal as read (s = 1, no relief, DW = I): that surface is not the part, the edit does not
  deform it, and the field reaches it extrapolated. A read straddling the cut goes between
  the two continuously: relief 0 at its corners beyond the cut, s_eff = 1 + a (s − 1) and
  DW_eff = I + a (DW − I), a the part's share of its weight (a switch at a = ½ drew
  one-pixel streaks along L, where a flips around ½ from pixel to pixel).
- **Folds**: det(DW) is taken at least :data:`MIN_DET` (s at most 10) before the low-pass, so
  a fold gives finite normals (it is reported and warned about as in ``keep``).

Public: :data:`DEPTH_MODES`, :data:`MIN_DET`, :data:`HEIGHT_MARGIN`, :data:`RELIEF_PIXELS`,
:data:`STRETCH_SIGMA`, :data:`CUT_PASSES`, :class:`SourceHeight`, :class:`Stretch`, :func:`source_height`,
:func:`height_box`.

Conventions: pixel (x, y) = (column, row), y down; heights in pixels toward the viewer;
``∂z/∂x = −n_x/n_z``, ``∂z/∂row = +n_y/n_z`` (normals in the OpenGL frame, y up).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .._shared.recent import Recent
from ..errors import InputError
import dataclasses
import cv2
from scipy.spatial import cKDTree
from . import _kernels as K
from .._shared import parallel as _parallel
from .._shared.box import mask_box
from ..light import height_from_normals
from ..light.shadows import MAX_SLOPE, solve_grid_laplacian

__all__ = ["DEPTH_MODES", "MIN_DET", "HEIGHT_MARGIN", "RELIEF_PIXELS", "STRETCH_SIGMA", "CUT_PASSES", "SourceHeight",
           "Stretch", "source_height", "height_box"]

# ``keep``: the paper's rule, the height carried (``z ∘ W``). ``scale`` (the pipeline's
# default): the height above the region's base scaled by det(DW)^(-1/2), the local linear
# stretch. (One list for the command line too: rgbnwarp._shared.choices.)
from .._shared.choices import DEPTH_MODES  # noqa: E402

MIN_DET = 1e-2
"""Smallest det(DW) the scale model uses (where the warp folds, det ≤ 0): s ≤ 10."""

RELIEF_PIXELS = 1 << 15
"""Largest grid (box pixels) the relief is integrated on at full resolution; a larger box is
integrated on a grid downsampled to about this many pixels (:func:`rgbnwarp.light.height_from_normals`'s
``work_pixels``) and upsampled (the integration's cost grows faster than the box). Downsampling
blurs the silhouette's last pixels: by 2, the pushed-out dome's error went from 0.0020 to
0.0033 (benchmarks/depth_truth.py, radius 80)."""

RELIEF_SOLVER = "multigrid"
"""How the relief's least squares is solved (:func:`rgbnwarp.light.height_from_normals`'s
``solver``): multigrid-preconditioned CG to a relative residual of 1e-8, which gives the
sparse factorisation's heights within about 1e-4 px in a fraction of its time
(benchmarks/README.md, 2026-12-24, depth2)."""

STRETCH_SIGMA = 0.025
"""σ of the Gaussian that low-passes ``log s`` (:class:`Stretch`), as a fraction of √area(Ω).
det(DW) has a sharp extremum at each skeleton end (on the demo it falls from 1.05 to 0.63
between two samples 3.7 px apart): ρ ∇s swings there and the exact model drew a cone (9.3°
between neighbouring normals, keep 0.9°). The larger σ, the flatter the cone (0.02: 4.2°,
0.025: 3.4°, 0.04: 2.0°) but the further from the exact model where it is the truth: the
pushed dome's error is 0.00298 at 0.025 and 0.00304 at 0.03, over the 0.003 every mode keeps
on its own truth (benchmarks/README.md, 2026-12-24, pinch2)."""

STRETCH_NODES = 1 << 16
"""Most lattice nodes a :class:`Stretch` evaluates the field at: its spacing is σ/2, or wider
where the window would need more (a tiny Ω in a wide window)."""

HEIGHT_MARGIN = 2
"""Pixels around Ω's bounding box over which the relief is integrated (W's reads overshoot
the ROI by a fraction of a pixel at its boundary)."""


@dataclass(frozen=True)
class SourceHeight:
    """What the scale depth model reads at W(x): the relief of a step's source over a box.

    Attributes
    ----------
    relief : (h, w) float64 C-contiguous array
        ``ρ = z − P − m`` at the box's pixels (0 where not known), pixels toward the viewer.
    bend : (h, w, 2) float64 C-contiguous array
        ``∇m`` (d/dx, d/drow): the gradient of the membrane part of the base (0 where not
        known).
    known : (h, w) uint8 C-contiguous array
        1 where the relief is known: Ω ∩ the source's known normals; 2 (an open L only) on the
        surface beyond its cut, the known pixels outside Ω, which is not the part: a read
        there has no relief and s = 1 (its slopes carried); 0 elsewhere.
    origin : (int, int)
        (x0, y0): the picture pixel of the box's top-left pixel.
    base : (3,) float64 array
        The base plane ``P(x, y) = base[0] + base[1] x + base[2] y`` (picture pixels).
    n_border : int
        Border pixels the base was fitted to.
    stretch : Stretch or None
        The step's low-passed stretch (:meth:`with_stretch`), where the transport reads s and
        ∇s; None until the step's field is known.
    """

    relief: np.ndarray
    bend: np.ndarray
    known: np.ndarray
    origin: tuple
    base: np.ndarray
    n_border: int
    stretch: "Stretch | None" = None  # the step's Stretch (with_stretch); the kernels read s and ∇s there

    def with_stretch(self, field, window, region):
        """This relief with the :class:`Stretch` of ``field`` over ``window`` for Ω = ``region``."""
        return dataclasses.replace(self, stretch=Stretch(field, window, int(np.count_nonzero(region))))

    def to_dict(self):
        """JSON-ready summary (the base plane, the box, the border's size, the stretch's σ)."""
        h, w = self.relief.shape
        return {**({} if self.stretch is None else {"stretch_sigma_px": self.stretch.sigma}),"base": [float(v) for v in self.base], "n_border": int(self.n_border),
                "box": {"x": int(self.origin[0]), "y": int(self.origin[1]), "width": w, "height": h},
                "max_relief_px": float(np.abs(self.relief).max()) if self.relief.size else 0.0}


def height_box(source_region, shape):
    """The box (x0, y0, x1, y1) over which a step's relief is integrated: Ω's bounding box
    padded by :data:`HEIGHT_MARGIN`, inside the picture of ``shape``; None when Ω is empty."""
    region = np.asarray(source_region, dtype=bool)
    if not region.any():
        return None
    x0, y0, x1, y1 = mask_box(region)
    h, w = int(shape[0]), int(shape[1])
    m = HEIGHT_MARGIN
    return max(x0 - m, 0), max(y0 - m, 0), min(x1 + m, w), min(y1 + m, h)


def _border(region, known):
    """The border of ``region & known``: pixels with a 4-neighbour outside it (the box's
    outside counts), the step (sx, sy) from each to the digital boundary, half a pixel
    along the mean of the directions toward the missing neighbours (1/2 across a straight
    edge, 0.35 px across a diagonal staircase), and the cut: the border pixels whose every
    missing neighbour is known (outside the ROI on the same surface, not beyond a silhouette
    or the box)."""
    inner = np.pad(region & known, 1)
    seen = np.pad(known, 1)
    core = inner[1:-1, 1:-1]
    sx = np.zeros(core.shape)
    sy = np.zeros(core.shape)
    count = np.zeros(core.shape)
    edge = np.zeros(core.shape, bool)  # a missing neighbour is not known (or beyond the box)
    for (nb, nk), dx, dy in (((inner[1:-1, :-2], seen[1:-1, :-2]), -1, 0),
                             ((inner[1:-1, 2:], seen[1:-1, 2:]), 1, 0),
                             ((inner[:-2, 1:-1], seen[:-2, 1:-1]), 0, -1),
                             ((inner[2:, 1:-1], seen[2:, 1:-1]), 0, 1)):
        missing = core & ~nb
        sx += dx * missing
        sy += dy * missing
        count += missing
        edge |= missing & ~nk
    border = count > 0
    scale = 0.5 / np.maximum(count, 1.0)
    return border, sx * scale, sy * scale, border & ~edge


def _boundary_heights(z, normals, border, sx, sy):
    """The height at the region's boundary beyond each border pixel: its own height carried
    out by the step (sx, sy) along its own slope (clamped like the integrator's), times
    1 + sin² of its tilt: a border facing the viewer continues linearly; a steep one is taken
    for the foot of a silhouette, which rises as a vertical tangent does (``z = 2 δ ∂z/∂δ``
    at a distance δ: twice the linear step)."""
    rows, cols = np.nonzero(border)
    n = np.asarray(normals[rows, cols], np.float64)
    nz = np.maximum(n[:, 2], 1.0 / np.sqrt(1.0 + MAX_SLOPE ** 2))
    gx, gy = -n[:, 0] / nz, n[:, 1] / nz
    slope = np.hypot(gx, gy)
    shrink = np.where(slope > MAX_SLOPE, MAX_SLOPE / np.maximum(slope, 1e-300), 1.0)
    tilt2 = slope ** 2 / (1.0 + slope ** 2)  # sin² of the tilt
    ox, oy = sx[rows, cols], sy[rows, cols]
    return rows, cols, z[rows, cols] + (1.0 + tilt2) * shrink * (gx * ox + gy * oy), ox, oy


def _fit_base(rows, cols, zb, ox, oy, origin):
    """Least-squares plane (b0, bx, by) through the boundary heights ``zb`` at the border
    pixels carried out by (ox, oy) (picture pixels); a constant when the border is too small
    or on one line."""
    if rows.size == 0:
        return np.zeros(3)
    x = cols + ox + float(origin[0])
    y = rows + oy + float(origin[1])
    if rows.size >= 3:
        xc, yc = x.mean(), y.mean()
        A = np.stack([np.ones_like(x), x - xc, y - yc], axis=1)
        sv = np.linalg.svd(A[:, 1:], compute_uv=False)
        # both directions spanned (a border along one line fixes no slope across it)
        if sv[-1] > 0.05 * sv[0]:
            c, *_ = np.linalg.lstsq(A, zb, rcond=None)
            return np.array([c[0] - c[1] * xc - c[2] * yc, c[1], c[2]])
    return np.array([float(zb.mean()), 0.0, 0.0])


def _membrane(values, border, domain):
    """The harmonic function on ``domain`` taking ``values`` on its ``border`` pixels (a
    membrane stretched over them: 4 m = the sum of the 4-neighbours inside); 0 off the domain.

    Up to :data:`MEMBRANE_PIXELS` unknowns solved by multigrid-preconditioned CG
    (:func:`rgbnwarp.light.shadows.solve_grid_laplacian`, the border's values as Dirichlet
    data) to a relative residual of :data:`MEMBRANE_TOL` (until 2026-12-24 a sparse direct
    solve: the same membrane to ~1e-12); beyond, the solution on a grid coarsened by 2 (again
    until it fits), upsampled bilinearly, with the border's own values kept (the membrane only
    carries what the base plane misses along the fixed arc: a smooth correction; its error is
    a fraction of a pixel of relief)."""
    out = np.zeros(domain.shape)
    out[border] = values[border]
    inner = domain & ~border
    n = int(np.count_nonzero(inner))
    if n == 0 or not np.any(out):
        return out
    if n > MEMBRANE_PIXELS:
        return _coarse_membrane(out, border, domain, inner)
    h, w = domain.shape
    wx = np.zeros((h, w))
    wy = np.zeros((h, w))
    wx[:, :-1] = inner[:, :-1] & inner[:, 1:]
    wy[:-1] = inner[:-1] & inner[1:]
    # an inner pixel's 4 neighbours are in the domain: those not inner are border pixels
    fixed = np.pad(np.where(inner, 0.0, out), 1)
    near = fixed[1:-1, :-2] + fixed[1:-1, 2:] + fixed[:-2, 1:-1] + fixed[2:, 1:-1]
    ipad = np.pad(inner, 1).astype(np.float64)
    ground = 4.0 - (ipad[1:-1, :-2] + ipad[1:-1, 2:] + ipad[:-2, 1:-1] + ipad[2:, 1:-1])
    m, _ = solve_grid_laplacian(wx, wy, np.where(inner, ground, 0.0), np.where(inner, near, 0.0),
                                tol=MEMBRANE_TOL)
    out[inner] = m[inner]
    return out


#: Unknowns up to which the membrane is solved at full size.
MEMBRANE_PIXELS = 1 << 12

#: Relative residual at which the membrane's solve stops.
MEMBRANE_TOL = 1e-12


def _coarse_membrane(out, border, domain, inner):
    """:func:`_membrane` on a grid coarsened by 2 (block means of the border values), upsampled,
    the border's own values kept."""
    h, w = domain.shape
    ch, cw = -(-h // 2), -(-w // 2)
    pad = ((0, 2 * ch - h), (0, 2 * cw - w))

    def blocks(a):
        return np.pad(a, pad).reshape(ch, 2, cw, 2)

    bsum = blocks(np.where(border, out, 0.0)).sum((1, 3))
    bcnt = blocks(border.astype(np.float64)).sum((1, 3))
    cdom = blocks(domain).any((1, 3))
    cborder = cdom & (bcnt > 0)
    coarse = _membrane(np.where(cborder, bsum / np.maximum(bcnt, 1.0), 0.0), cborder, cdom)
    # upsampled from the domain's coarse cells only (normalised: the zeros beyond do not pull)
    up = lambda a: cv2.resize(a, (2 * cw, 2 * ch), interpolation=cv2.INTER_LINEAR)[:h, :w]  # noqa: E731
    weight = up(cdom.astype(np.float64))
    full = up(np.where(cdom, coarse, 0.0)) / np.maximum(weight, 1e-12)
    return np.where(border, out, np.where(inner, full, 0.0))


def _gradient(m, domain):
    """(h, w, 2) central differences (d/dx, d/drow) of ``m`` inside ``domain`` (one-sided at
    its edge, 0 where a pixel has no neighbour in it along an axis)."""
    g = np.zeros(m.shape + (2,))
    if not m.any():  # no membrane (a closed L, or the plane meets the fixed arc): no bend
        return g
    pad = np.pad(m, 1)
    dpad = np.pad(domain, 1)
    for axis, (a, b) in enumerate((((1, 0), (1, 2)), ((0, 1), (2, 1)))):
        lo = dpad[a[0]:a[0] + m.shape[0], a[1]:a[1] + m.shape[1]]
        hi = dpad[b[0]:b[0] + m.shape[0], b[1]:b[1] + m.shape[1]]
        vlo = pad[a[0]:a[0] + m.shape[0], a[1]:a[1] + m.shape[1]]
        vhi = pad[b[0]:b[0] + m.shape[0], b[1]:b[1] + m.shape[1]]
        both = lo & hi
        g[..., axis] = np.where(both, 0.5 * (vhi - vlo),
                                np.where(hi, vhi - m, np.where(lo, m - vlo, 0.0)))
    g[~domain] = 0.0
    return g


_RECENT = Recent(8)  # digest of a step's source over the relief's box (and fixed arc) -> its parts


def source_height(normals, known, source_region, *, origin=(0, 0), fixed=None):
    """The relief a scale-depth step reads: the height of its source normals over a box,
    above the base that spans the boundary of Ω ∩ known.

    Parameters
    ----------
    normals : (h, w, 3) float array
        The step's source normals over the box (OpenGL frame), used where ``known``.
    known : (h, w) bool array
        Where they are known.
    source_region : (h, w) bool array
        Ω (the ROI's pixels) over the same box.
    origin : (x0, y0)
        The picture pixel of the box's top-left pixel (:func:`height_box`).
    fixed : (K, 2) float array, optional
        The step's fixed arc (picture pixels (x, y), densely sampled: the processed curve
        ``curves.fixed_arc``); None for a closed L. The relief is made 0 along it (the
        membrane), so that the scaled height joins what does not move with C¹ continuity,
        and (smoothed) where the moving arc cuts through the surface (known pixels beyond Ω),
        so that s does not scale the plane's miss there into a cliff at L.

    Returns
    -------
    SourceHeight
        Its ``known`` is Ω ∩ known: the relief is read from the ROI's pixels only.

    Notes
    -----
    The height is :func:`rgbnwarp.light.height_from_normals` over the box (least squares,
    free boundary, slopes clamped at its ``MAX_SLOPE``); the base is a plane fitted to the
    height along the boundary of Ω ∩ known plus a membrane through what the plane misses
    there (see the module docstring for why). The last few results are remembered (the
    editor's previews ask for the same relief while L is dragged).

    Conventions: pixel (x, y) = (column, row), y down; heights in pixels toward the viewer.
    """
    n = np.asarray(normals)
    kn = np.asarray(known)
    reg = np.asarray(source_region)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"normals must have shape (h, w, 3), got {n.shape}")
    if kn.shape != n.shape[:2] or kn.dtype != np.bool_:
        raise InputError(f"known must be a bool array of shape {n.shape[:2]}, got {kn.dtype} {kn.shape}")
    if reg.shape != n.shape[:2] or reg.dtype != np.bool_:
        raise InputError(f"source_region must be a bool array of shape {n.shape[:2]}, got "
                         f"{reg.dtype} {reg.shape}")
    origin = (int(origin[0]), int(origin[1]))
    arc = None if fixed is None else np.asarray(fixed, np.float64).reshape(-1, 2)
    digest = hashlib.blake2b(digest_size=20)
    for part in (np.asarray(n.shape, np.int64), np.asarray(origin, np.int64),
                 np.array([RELIEF_PIXELS], np.int64), np.frombuffer(RELIEF_SOLVER.encode(), np.uint8),
                 np.ascontiguousarray(kn),
                 np.ascontiguousarray(reg), np.ascontiguousarray(n, np.float32)):
        digest.update(part.tobytes())
    # the height above the plane depends on the ROI, the membrane on the fixed arc too (L's
    # feet): a drag of L integrates nothing again
    key = digest.digest()
    above = _RECENT.get(key, lambda: _above_plane(n, kn, reg, origin))
    digest.update(b"fixed arc" + (b"" if arc is None else np.ascontiguousarray(arc).tobytes()))
    return _RECENT.get(digest.digest(), lambda: _source_height(above, origin, arc))


#: Border pixels within this distance (px) of the fixed arc (of its segments) are the fixed
#: border. A border pixel whose missing 4-neighbour lies across the arc has its centre within
#: 1 px of the ROI's polygon (Ω holds the pixels whose centre is inside it); the quarter pixel
#: more is slack for the processed arc's departure from the drawn polygon. A fixed-border
#: pixel left out keeps the plane's relief, a one-pixel spike of the relief (18 px beside
#: 0-6 px on the demo: a bright dot after relighting).
FIXED_PX = 1.25


def _distance_to_arc(points, arc):
    """(N,) distance from ``points`` (N, 2) to the polyline ``arc`` (K, 2): to its segments,
    not to its samples (a sample-only distance overshoots by up to a quarter of the spacing)."""
    k = min(4, len(arc))
    _, idx = cKDTree(arc).query(points, k=k)
    idx = np.asarray(idx).reshape(len(points), k)
    best = np.full(len(points), np.inf)
    for j in range(k):
        for a_i, b_i in ((idx[:, j] - 1, idx[:, j]), (idx[:, j], idx[:, j] + 1)):
            a_i = np.clip(a_i, 0, len(arc) - 1)
            b_i = np.clip(b_i, 0, len(arc) - 1)
            a, b = arc[a_i], arc[b_i]
            ab = b - a
            ll = np.einsum("ij,ij->i", ab, ab)
            t = np.clip(np.einsum("ij,ij->i", points - a, ab) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
            best = np.minimum(best, np.hypot(*(a + t[:, None] * ab - points).T))
    return best


def _above_plane(n, kn, reg, origin):
    """(height above the base plane, the plane, border rows, cols, boundary heights above the
    plane, border mask, Ω ∩ known, the cut) of a step's source: what does not depend on L."""
    z = height_from_normals(n, kn, work_pixels=RELIEF_PIXELS, solver=RELIEF_SOLVER)
    domain = reg & kn
    border, sx, sy, cut = _border(reg, kn)
    rows, cols, zb, ox, oy = _boundary_heights(z, n, border, sx, sy)
    base = _fit_base(rows, cols, zb, ox, oy, origin)
    h, w = kn.shape
    z -= base[0] + base[1] * origin[0] + base[2] * origin[1]
    z -= base[1] * np.arange(w)[None, :]
    z -= base[2] * np.arange(h)[:, None]
    zb = zb - (base[0] + base[1] * (cols + origin[0]) + base[2] * (rows + origin[1]))
    beyond = kn & ~reg
    for a in (z, border, domain, zb, cut, beyond):
        a.flags.writeable = False
    return z, base, rows, cols, zb, border, domain, cut, beyond


#: Passes of a 3x3 mean among a cut's border pixels that smooth its boundary heights: the
#: half-pixel step to the digital boundary alternates along a staircase (by up to half the
#: slope difference, ~1 px on the cat's crease), and s, up to 3 next to L, would draw that
#: jitter as dark and bright pixels along L. 6 passes are a Gaussian of σ = 2 px along the
#: cut; 2 left the streaks, 16 blurred the cut's own shape (benchmarks/README.md, crease).
CUT_PASSES = 6


def _cut_values(zb, rows, cols, cut):
    """(h, w): the boundary heights above the plane ``zb`` at the border pixels (rows, cols)
    that lie on the cut, smoothed along it (:data:`CUT_PASSES` normalised 3x3 means over
    the cut's pixels alone); 0 elsewhere."""
    h, w = cut.shape
    vals = np.zeros((h, w))
    on = cut[rows, cols]
    if not on.any():
        return vals
    vals[rows[on], cols[on]] = zb[on]
    wgt = cut.astype(np.float64)
    den = cv2.boxFilter(wgt, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    for _ in range(CUT_PASSES):
        num = cv2.boxFilter(vals, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
        vals = np.where(cut, num / np.maximum(den, 1.0), 0.0)
    return vals


def _known_codes(domain, beyond, cut):
    """The relief box's uint8 codes (:class:`SourceHeight`'s ``known``): 1 on Ω ∩ known, 2 on
    the known surface beyond Ω when the step has a cut (an open L), 0 elsewhere."""
    out = domain.astype(np.uint8)
    if cut:
        out[beyond] = 2
    return out


def _source_height(above, origin, arc):
    z, base, rows, cols, zb, border, domain, cut, beyond = above
    h, w = z.shape
    # what the plane misses along the fixed arc, and with a fixed arc also where the moving
    # arc cuts through the surface (0 at a silhouette), spread over Ω by a membrane that W
    # carries: the relief is 0 where the part meets surface that is not part of it. Left in
    # the relief, a cut's miss (the cat's belly: -15..+7 px) is scaled by s at L, where the
    # stretch peaks: a cliff that shades the band along L dark (benchmarks/README.md,
    # 2026-12-24, crease)
    miss = _cut_values(zb, rows, cols, cut) if arc is not None else np.zeros((h, w))
    if arc is not None and len(arc) and rows.size:
        d = _distance_to_arc(np.stack([cols, rows], 1).astype(np.float64), arc - origin)
        on = d <= FIXED_PX
        miss[rows[on], cols[on]] = zb[on]
    m = _membrane(miss, border, domain)
    relief = np.where(domain, z - m, 0.0)
    out = SourceHeight(np.ascontiguousarray(relief, np.float64),
                       np.ascontiguousarray(_gradient(m, domain), np.float64),
                       np.ascontiguousarray(_known_codes(domain, beyond, arc is not None)), origin, base,
                       int(rows.size))
    for a in (out.relief, out.bend, out.known):
        a.flags.writeable = False
    return out


def kernel_args(height, stretch, origin, shape):
    """The depth arguments of the transport kernels: (with_depth, stretch, relief, bend, known,
    x0, y0, px, py), stand-ins when ``height`` is None (keep: not read). ``stretch``:
    an explicit (h, w, 3) array of (√det, ∇log s) per window pixel, or None for
    ``height.stretch`` sampled over the window at ``origin``."""
    if height is None:
        return (False, _NO_STRETCH, _NO_RELIEF, _NO_BEND, _NO_KNOWN, 0, 0, 0.0, 0.0)
    if not isinstance(height, SourceHeight):
        raise InputError(f"height must be a rgbnwarp.transport.SourceHeight "
                         f"(rgbnwarp.transport.source_height), got {type(height).__name__}")
    if stretch is None:
        if height.stretch is None:
            raise InputError("height has no stretch: pass height.with_stretch(field, window, region) "
                             "or stretch= (the (h, w, 3) sqrt(det) and grad log s per window pixel)")
        st = height.stretch.sample(origin, shape)
    else:
        st = np.asarray(stretch)
        if st.shape != tuple(shape) + (3,):
            raise InputError(f"stretch must have shape {tuple(shape) + (3,)} (sqrt(det), d log s/dx, "
                             f"d log s/drow per window pixel), got {st.shape}")
    return (True, np.ascontiguousarray(st, dtype=np.float64), height.relief, height.bend,
            height.known, int(height.origin[0]), int(height.origin[1]), float(height.base[1]),
            float(height.base[2]))


_NO_STRETCH = np.zeros((1, 1, 3))
_NO_RELIEF = np.zeros((1, 1))
_NO_BEND = np.zeros((1, 1, 2))
_NO_KNOWN = np.zeros((1, 1), np.uint8)


def _catmull_rom(u):
    """Lattice index i and the 4 weights (value, d/du) of the Catmull-Rom spline at u (any
    shape): the taps i - 1 .. i + 2. C¹, exact on quadratics' values at the nodes."""
    i = np.floor(u)
    f = u - i
    f2, f3 = f * f, f * f * f
    w = ((-f3 + 2.0 * f2 - f) * 0.5, (3.0 * f3 - 5.0 * f2 + 2.0) * 0.5,
         (-3.0 * f3 + 4.0 * f2 + f) * 0.5, (f3 - f2) * 0.5)
    d = ((-3.0 * f2 + 4.0 * f - 1.0) * 0.5, (9.0 * f2 - 10.0 * f) * 0.5,
         (-9.0 * f2 + 8.0 * f + 1.0) * 0.5, (3.0 * f2 - 2.0 * f) * 0.5)
    return i.astype(np.int64), w, d


class Stretch:
    """The scale model's stretch, low-passed: ``log s = −½ log det(DW)`` smoothed by a Gaussian
    of σ = :data:`STRETCH_SIGMA` · √area(Ω), on one lattice over a step's window.

    det(DW) is evaluated exactly (``field.evaluate``, no second derivatives) at the nodes of a
    lattice of spacing σ/2 anchored at picture pixel (0, 0), over the window padded by the
    Gaussian's reach; the smoothed ``log s`` is read at each pixel by a Catmull-Rom spline
    with its analytic gradient, so s and ∇s are consistent and C¹. A pixel's values depend on
    its picture position only: a tile reads the bits the whole window does.

    Parameters
    ----------
    field : HBRBFField
        The step's field (``evaluate(q)`` gives DF at (N, 2) pixel positions).
    window : (x0, y0, x1, y1) ints
        The step's window (picture pixels, end exclusive).
    area : int
        Pixels of Ω (the step's source region), which sets σ.

    Conventions: pixel (x, y) = (column, row), y down; ∇ = (d/dx, d/drow).
    """

    def __init__(self, field, window, area):
        x0, y0, x1, y1 = (int(v) for v in window)
        if x1 <= x0 or y1 <= y0:
            raise InputError(f"window {window!r} is empty: pass (x0, y0, x1, y1) with x1 > x0, y1 > y0")
        self.sigma = STRETCH_SIGMA * float(np.sqrt(max(int(area), 1)))
        self.window = (x0, y0, x1, y1)
        reach = 4.0 * self.sigma  # the Gaussian's taps, and 2 nodes for the spline
        span = (x1 - x0 + 2 * reach) * (y1 - y0 + 2 * reach)
        self.spacing = hl = max(0.5 * self.sigma, float(np.sqrt(span / STRETCH_NODES)))
        k = int(np.ceil(reach / hl))
        taps = np.exp(-0.5 * (np.arange(-k, k + 1) * hl / self.sigma) ** 2)
        taps /= taps.sum()
        # nodes whose smoothed value a pixel of the window reads, and k more on each side
        i0, i1 = int(np.floor(x0 / hl)) - 1, int(np.floor((x1 - 1) / hl)) + 2
        j0, j1 = int(np.floor(y0 / hl)) - 1, int(np.floor((y1 - 1) / hl)) + 2
        xs = np.arange(i0 - k, i1 + k + 1) * hl
        ys = np.arange(j0 - k, j1 + k + 1) * hl
        q = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None]), -1)
        _, J = field.evaluate(q.reshape(-1, 2))
        det = (1.0 + J[:, 0, 0]) * (1.0 + J[:, 1, 1]) - J[:, 0, 1] * J[:, 1, 0]
        ls = (-0.5 * np.log(np.maximum(det, MIN_DET))).reshape(q.shape[:2])
        # separable, each output the same sum in the same order wherever it lies
        n = 2 * k + 1
        sx = sum(taps[m] * ls[:, m:ls.shape[1] - n + 1 + m] for m in range(n))
        self._lattice = np.ascontiguousarray(sum(taps[m] * sx[m:sx.shape[0] - n + 1 + m] for m in range(n)))
        self._node0 = (i0, j0)  # the lattice index of _lattice[0, 0], in x and in rows

    def nodes(self):
        """The smoothed lattice :meth:`sample` reads, for a reader of its own (the editor's GPU
        preview evaluates the same spline per screen pixel).

        Returns
        -------
        lattice : (ny, nx) float64 array (read-only view)
            The smoothed ``log s`` at the nodes: ``lattice[j, i]`` at picture pixel
            ``((i0 + i) h, (j0 + j) h)``.
        node0 : (int, int)
            (i0, j0), the lattice index of ``lattice[0, 0]``.
        spacing : float
            h, picture pixels between nodes.

        Notes
        -----
        At a pixel x the spline's taps are ``lattice[.., floor(x / h) - i0 - 1 + b]``, b in 0..3,
        weighted by :func:`_catmull_rom` of ``x / h`` (as along rows).
        """
        view = self._lattice.view()
        view.flags.writeable = False
        return view, self._node0, self.spacing

    def sample(self, origin, shape):
        """(h, w, 3) float64: (√det̃ = 1/s̃, ∂log s̃/∂x, ∂log s̃/∂row) at the picture pixels
        (x0 + c, y0 + r) of a window or tile with top-left pixel ``origin`` = (x0, y0)."""
        h, w = int(shape[0]), int(shape[1])
        x0, y0 = int(origin[0]), int(origin[1])
        if x0 < self.window[0] or y0 < self.window[1] or x0 + w > self.window[2] or y0 + h > self.window[3]:
            raise InputError(f"the pixels at origin {origin!r}, shape {shape!r} are outside the "
                             f"stretch's window {self.window}: sample within the step's window")
        hl = self.spacing
        ix, wx, dx = _catmull_rom((x0 + np.arange(w)) / hl)
        iy, wy, dy = _catmull_rom((y0 + np.arange(h)) / hl)
        ix -= self._node0[0] + 1
        iy -= self._node0[1] + 1

        out = np.empty((h, w, 3))
        _parallel.run(K.stretch_sample_kernel, self._lattice, ix, np.ascontiguousarray(np.stack(wx, 1)),
                      np.ascontiguousarray(np.stack(dx, 1)), iy, np.ascontiguousarray(np.stack(wy, 1)),
                      np.ascontiguousarray(np.stack(dy, 1)), float(hl), out)
        return out
