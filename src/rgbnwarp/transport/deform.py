"""Transport colours and normals through an inverse warp (paper section 6).

A warp is given as an *inverse map*: for every output pixel, the (x, y)
position in the input to read, ``W(x) = x + F(x)``. Colours are read there by
bilinear interpolation. Normals cannot simply be copied: the surface they
describe is deformed by the warp. They are turned into height gradients
``g = ∇z``, read at ``W(x)``, and multiplied by the 2×2 Jacobian of the warp,
``g*(x) = g(W(x)) · DW(x)`` (row vector times matrix), which is the chain rule
for the warped height ``z ∘ W``; then they are turned back into unit normals.

Conventions
-----------
- Pixel coordinates ``(x, y)`` = (column, row), y down; pixel ``[r, c]`` is
  centred at ``(x=c, y=r)``. ``inverse_map[r, c] = (x, y)``.
- ``dw[r, c, i, j] = ∂W_i/∂x_j`` with ``x_0 = x`` (column) and ``x_1 = y``
  (row): the Jacobian of W itself (``I + DF``). Everywhere else in rgbnwarp
  ``jacobian`` means DF, the Jacobian of the displacement; DW is always ``dw``.
- Normals in the OpenGL frame (x right, y up, z toward the viewer). Because
  rows go down and the frame's y goes up, the height gradient with respect to
  pixel axes is ``g = (∂z/∂x, ∂z/∂row) = (−n_x/n_z, +n_y/n_z)``; the conversion
  lives in one place (``rgbnwarp.transport._kernels.normal_to_gradient`` /
  ``gradient_to_normal``) and the functions here call it.

Why normals, not gradients, are interpolated
--------------------------------------------
Between two pixels the bilinear reconstruction could act on either the unit
normals or their gradients. Near a silhouette the gradient grows without bound
(``n_z → 0``); blending a grazing pixel's slope (say 50) with its neighbour's
(say 2) gives 26, a normal tilted almost as far as the grazing one, and the
result depends on wherever the n_z clamp happens to sit. Blending the unit
vectors and renormalising stays between the two directions and never depends
on the clamp. Away from silhouettes (small slopes) both agree to first order.
So ``warp_normals`` interpolates the normals, then applies the gradient rule
to the interpolated normal (in a form that needs no n_z clamp, see there).
"""

from __future__ import annotations

import warnings

import numpy as np

from . import _kernels as K
from ..errors import InputError, RGBNWarpWarning
from ._window import _box, _refuse_bad
from .depth import kernel_args

__all__ = [
    "MIN_NZ",
    "normals_to_gradients",
    "gradients_to_normals",
    "identity_map",
    "map_dw",
    "warp_colors",
    "warp_masked",
    "warp_normals",
    "fold_count",
]

MIN_NZ = 0.02
"""Smallest n_z used when converting normals to gradients (about 88.9° from the
view axis; slope at most ≈ 50). Normals below it keep their azimuth and get
n_z = MIN_NZ."""


def _normals_array(normals, name="normals"):
    n = np.asarray(normals)
    if n.ndim != 3 or n.shape[2] != 3:
        raise InputError(f"{name} must have shape (H, W, 3), got {n.shape}")
    return np.ascontiguousarray(n, dtype=np.float32)


def _map_array(inverse_map):
    m = np.asarray(inverse_map)
    if m.ndim != 3 or m.shape[2] != 2:
        raise InputError(f"inverse_map must have shape (H, W, 2) of (x, y) source positions, "
                         f"got {m.shape}")
    return np.ascontiguousarray(m, dtype=np.float64)


def _where(region, shape):
    """uint8 mask of the output pixels to compute (all when region is None)."""
    if region is None:
        return np.ones(shape, np.uint8)
    region = np.asarray(region, dtype=bool)
    if region.shape != tuple(shape):
        raise InputError(f"region has shape {region.shape} but the inverse map is {tuple(shape)}")
    return region.view(np.uint8)


def normals_to_gradients(normals, *, min_nz=MIN_NZ):
    """Height gradients of unit normals.

    Parameters
    ----------
    normals : (H, W, 3) float array
        Unit normals (OpenGL frame); zero vectors (unknown) give a zero gradient.
    min_nz : float
        Clamp for n_z: a normal with ``n_z < min_nz`` (a silhouette or a
        back-facing normal) is replaced by the one with the same azimuth and
        ``n_z = min_nz``, so the slope is at most ``sqrt(1 − min_nz²)/min_nz``.

    Returns
    -------
    (H, W, 2) float32 array
        ``g = (∂z/∂x, ∂z/∂row) = (−n_x/n_z, +n_y/n_z)``.

    Conventions: pixel axes (x = column, row down); normals y up.
    """
    n = _normals_array(normals)
    if not 0.0 < min_nz < 1.0:
        raise InputError(f"min_nz must be in (0, 1), got {min_nz}")
    out = np.empty(n.shape[:2] + (2,), np.float32)
    K.normals_to_gradients_kernel(n, float(min_nz), out)
    return out


def gradients_to_normals(g):
    """Unit normals of height gradients, the inverse of :func:`normals_to_gradients`.

    Parameters
    ----------
    g : (H, W, 2) float array
        ``(∂z/∂x, ∂z/∂row)``.

    Returns
    -------
    (H, W, 3) float32 array
        ``(−g_x, +g_y, 1) / sqrt(1 + |g|²)`` (OpenGL frame, y up).
    """
    g = np.asarray(g)
    if g.ndim != 3 or g.shape[2] != 2:
        raise InputError(f"gradients must have shape (H, W, 2), got {g.shape}")
    g = np.ascontiguousarray(g, dtype=np.float64)
    out = np.empty(g.shape[:2] + (3,), np.float32)
    K.gradients_to_normals_kernel(g, out)
    return out


def identity_map(shape, origin=(0, 0)):
    """Inverse map that reads every pixel from itself.

    Parameters
    ----------
    shape : (H, W)
        Size of the output window.
    origin : (x0, y0)
        Pixel of the window's top-left pixel centre.

    Returns
    -------
    (H, W, 2) float64 array of (x, y)
    """
    h, w = int(shape[0]), int(shape[1])
    out = np.empty((h, w, 2), np.float64)
    out[:, :, 0] = np.arange(w, dtype=np.float64)[None, :] + origin[0]
    out[:, :, 1] = np.arange(h, dtype=np.float64)[:, None] + origin[1]
    return out


def map_dw(inverse_map):
    """Jacobian of an inverse map by finite differences (central inside, one-sided at the edges).

    Parameters
    ----------
    inverse_map : (H, W, 2) float array of (x, y)

    Returns
    -------
    (H, W, 2, 2) float64 array
        ``J[..., i, j] = ∂W_i/∂x_j`` (j = 0: along columns, j = 1: along rows).
    """
    m = _map_array(inverse_map)
    h, w = m.shape[:2]
    jac = np.empty((h, w, 2, 2), np.float64)
    for i in range(2):
        comp = m[:, :, i]
        jac[:, :, i, 0] = np.gradient(comp, axis=1) if w > 1 else (1.0 if i == 0 else 0.0)
        jac[:, :, i, 1] = np.gradient(comp, axis=0) if h > 1 else (1.0 if i == 1 else 0.0)
    return jac


def warp_colors(image, inverse_map, *, region=None):
    """Bilinear colour transport: ``out(x) = image(W(x))``.

    A compiled loop with exact float64 weights (``cv2.remap`` quantises the
    sub-pixel position to 1/32 px, an error up to |∇I|/64 that shows in
    relighting).

    Parameters
    ----------
    image : (H, W) or (H, W, C) float array
    inverse_map : (Ho, Wo, 2) float array
        (x, y) source position per output pixel; the output has the map's size,
        so a window of the picture can be warped on its own.
    region : (Ho, Wo) bool array, optional
        Output pixels to compute; the others are left zero (and not outside).

    Returns
    -------
    warped : (Ho, Wo, C) float32 array (2-D in, 2-D out)
        Edge-clamped where the map reads outside the image.
    outside : (Ho, Wo) bool array
        Where W(x) lies beyond the image's half-pixel border or is not finite.

    Examples
    --------
    >>> import numpy as np
    >>> ramp = np.tile(np.arange(4, dtype=np.float32), (3, 1))   # value = column
    >>> W = identity_map((3, 4)) + (0.5, 0.0)                    # read half a pixel to the right
    >>> warped, outside = warp_colors(ramp, W)
    >>> warped[0].tolist(), outside[0].tolist()
    ([0.5, 1.5, 2.5, 3.0], [False, False, False, False])
    """
    img = np.asarray(image)
    flat = img.ndim == 2
    if flat:
        img = img[:, :, None]
    if img.ndim != 3:
        raise InputError(f"image must have shape (H, W) or (H, W, C), got {np.shape(image)}")
    img = np.ascontiguousarray(img, dtype=np.float32)
    m = _map_array(inverse_map)
    out = np.empty(m.shape[:2] + (img.shape[2],), np.float32)
    outside = np.empty(m.shape[:2], np.bool_)
    K.bilinear_kernel(img, m, _where(region, m.shape[:2]), out, outside)
    return (out[:, :, 0] if flat else out), outside


def warp_masked(image, known, inverse_map, *, region=None, box_origin=(0, 0), image_shape=None):
    """Bilinear transport of a buffer known only where ``known`` is True.

    Only known corners contribute (their weights renormalised), so that a
    masked albedo is not darkened by the zeros outside its mask.

    Parameters
    ----------
    image : (H, W, C) float array
    known : (H, W) bool array
    inverse_map : (Ho, Wo, 2) float array of (x, y)
    region : (Ho, Wo) bool array, optional
        Output pixels to compute; the others are zero and not known.
    box_origin, image_shape : (x, y) and (H, W), optional
        ``image`` and ``known`` cover only the box at ``box_origin`` of a picture of
        ``image_shape`` (the map is in the picture's pixels): the same bits as on the
        whole picture as long as the box holds every corner read (else InputError).

    Returns
    -------
    warped : (Ho, Wo, C) float32 array
        Zero where nothing known is read.
    known_out : (Ho, Wo) bool array
        Where the known corners carry at least half the bilinear weight (the
        bilinearly warped mask ≥ 0.5) and W(x) is inside the image.
    """
    img = np.asarray(image)
    if img.ndim != 3:
        raise InputError(f"image must have shape (H, W, C), got {img.shape}")
    img = np.ascontiguousarray(img, dtype=np.float32)
    kn = np.asarray(known)
    if kn.shape != img.shape[:2]:
        raise InputError(f"known mask has shape {kn.shape} but image is {img.shape[:2]}")
    kn = np.ascontiguousarray(kn, dtype=np.float32)
    m = _map_array(inverse_map)
    out = np.empty(m.shape[:2] + (img.shape[2],), np.float32)
    wsum = np.empty(m.shape[:2], np.float64)

    bx, by, H, W, _, _ = _box(box_origin, image_shape, img.shape[:2])
    bad = np.empty(m.shape[0], np.uint8)
    K.bilinear_known_kernel(img, kn, m, _where(region, m.shape[:2]), out, wsum, H, W, bx, by, bad)
    _refuse_bad(bad)
    known_out = wsum >= 0.5
    out[~known_out] = 0.0
    return out, known_out


def warp_normals(normals, inverse_map, dw=None, *, known=None, region=None, stretch=None,
                 height=None, origin=(0, 0)):
    """Warp normals as height gradients: ``g*(x) = g(W(x)) · DW(x)`` (paper section 6).

    Parameters
    ----------
    normals : (H, W, 3) float array
        Unit normals, OpenGL frame; zero vectors are unknown.
    inverse_map : (Ho, Wo, 2) float array
        (x, y) source positions W(x).
    dw : (Ho, Wo, 2, 2) float array, optional
        ``J[..., i, j] = ∂W_i/∂x_j`` of W (not of F). When None it is taken by
        finite differences of ``inverse_map`` (:func:`map_dw`); the field
        gives it analytically, which is better.
    known : (H, W) bool array, optional
        Where the normals are known; default: where they are non-zero.
    region : (Ho, Wo) bool array, optional
        Output pixels to compute; the others are zero (unknown).
    stretch : (Ho, Wo, 3) float array, optional
        With ``height``: (√det, ∂log s/∂x, ∂log s/∂row) per output pixel, s the scale model's
        stretch; None: ``height.stretch`` (:class:`rgbnwarp.transport.Stretch`, the low-passed
        one) read at the output pixels.
    height : SourceHeight, optional
        The scale depth model (:mod:`rgbnwarp.transport.depth`): the height above the base
        follows det(DW)^(-1/2), with the relief of :func:`source_height` read at W(x).
        None: the paper's rule (``keep``).
    origin : (int, int)
        The picture pixel (x0, y0) of output pixel [0, 0] (where ``height.stretch`` is read).

    Returns
    -------
    (Ho, Wo, 3) float32 array
        Unit normals of the warped surface; zero where W(x) leaves the image
        or reads less than half known weight.

    Notes
    -----
    The unit normals of the known corners are blended bilinearly and
    renormalised (see the module docstring for why normals rather than
    gradients are blended). The gradient rule is then applied in homogeneous
    form: with ``g = (−n_x, n_y)/n_z``, the normal of ``g* = g · DW`` is
    ``(−g*_x, g*_y, 1)`` normalised, and multiplying it through by ``n_z``
    gives ``(n_x J00 − n_y J10, −n_x J01 + n_y J11, n_z)``. That is the same
    direction for every ``n_z > 0`` but needs no division, so no clamp: a
    silhouette normal (``n_z = 0``) stays on the silhouette, and the identity
    map returns the normals unchanged to float32 rounding.
    """
    n = _normals_array(normals)
    m = _map_array(inverse_map)
    if dw is None:
        jac = map_dw(m)
    else:
        jac = np.asarray(dw)
        if jac.shape != m.shape[:2] + (2, 2):
            raise InputError(f"dw must have shape {m.shape[:2] + (2, 2)} (that of the "
                             f"inverse map plus 2x2), got {jac.shape}")
        jac = np.ascontiguousarray(jac, dtype=np.float64)
    if known is None:
        kn = (n != 0).any(axis=2)
    else:
        kn = np.asarray(known, dtype=bool)
        if kn.shape != n.shape[:2]:
            raise InputError(f"known mask has shape {kn.shape} but normals are {n.shape[:2]}")

    depth = kernel_args(height, stretch, origin, m.shape[:2])
    out = np.empty(m.shape[:2] + (3,), np.float32)
    K.warp_normals_kernel(n, np.ascontiguousarray(kn, dtype=np.float32), m, jac,
                          _where(region, m.shape[:2]), 0.5, out, *depth)
    return out



def fold_warning(min_det, n_folded, *, stacklevel=3):
    """Emit the fold-over warning of :func:`fold_count` when ``n_folded`` > 0."""
    if n_folded:
        warnings.warn(f"the warp folds over at {n_folded} pixels of the target region "
                      f"(smallest det(DW) = {min_det:.3g}); redraw the target curve closer to the "
                      "source or add a skeleton so the deformation stays one-to-one",
                      RGBNWarpWarning, stacklevel=stacklevel)


def fold_count(dw, region=None, *, warn=True):
    """Smallest Jacobian determinant and number of folded pixels (det(DW) ≤ 0).

    Parameters
    ----------
    dw : (H, W, 2, 2) float array
        Jacobian of the inverse map W.
    region : (H, W) bool array, optional
        Pixels to look at (Λ); all when None.
    warn : bool
        Emit an :class:`~rgbnwarp.errors.RGBNWarpWarning` when pixels fold.

    Returns
    -------
    min_det : float
        Smallest det(DW) in the region (``inf`` for an empty region).
    n_folded : int
        Pixels of the region where det(DW) ≤ 0: there the warp folds the
        picture over itself (several output pixels read one place in reverse
        orientation) and relit normals flip.
    """
    jac = np.asarray(dw, dtype=np.float64)
    if jac.ndim != 4 or jac.shape[2:] != (2, 2):
        raise InputError(f"dw must have shape (H, W, 2, 2), got {jac.shape}")
    det = jac[..., 0, 0] * jac[..., 1, 1] - jac[..., 0, 1] * jac[..., 1, 0]
    if region is not None:
        region = np.asarray(region, dtype=bool)
        if region.shape != det.shape:
            raise InputError(f"region has shape {region.shape} but dw is {det.shape}")
        det = det[region]
    if det.size == 0:
        return float("inf"), 0
    min_det = float(np.min(det))
    n_folded = int(np.count_nonzero(det <= 0.0))
    if warn:
        fold_warning(min_det, n_folded)
    return min_det, n_folded
