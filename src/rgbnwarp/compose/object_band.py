"""The soft outline where the band beyond L lies over the object: its buffers blended.

Beyond L the warped layer is composited over the picture under it with a sub-pixel coverage
(:mod:`rgbnwarp.compose.outline`). Where the mask says the picture under the band is object,
the relit result is not a picture but the relighting of buffers (albedo, normals, residue
split) that later steps transport and a new light relights again; a blended result pixel
alone would not survive either. So there the buffers themselves are blended by the
coverage (paper section 7: the composite of Λ over the surface it joins), and the split is
made from the blended result, so that relighting the blended buffers under the step's light
gives the blended result back and a new light shades the soft edge from blended normals:

    albedo, residue = a · layer + (1 − a) · under                       (linear light)
    n = normalise(a · n_layer + (1 − a) · n_under)                      (OpenGL frame)
    result = a · result_layer + (1 − a) · result_under                  (as colour-only)
    split = split_residue(result, albedo, n, light)                     (relights to result)

Public: :func:`blend_object_band`, :func:`record_layer_buffers`.

Conventions: normals in the OpenGL frame (x right, y up, z to the viewer), unit length where
known; colour linear float32; pixel (x, y) = (column, row); a box's ``origin`` is its
top-left pixel (x0, y0).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .. import light as SH

__all__ = ["BUFFERS", "record_layer_buffers", "blend_buffers", "blend_object_band",
           "object_band_pixels"]

BUFFERS = ("albedo", "residue", "normals", "known")
"""The warped buffers of the layer kept at the band's pixels (besides colour and result)."""


def record_layer_buffers(layer, at, values):
    """Keep the layer's warped buffers at band pixels ``at`` (indices into the layer, or a
    slice), ``values`` a dict of :data:`BUFFERS` ((n, 3) float32, known (n,) bool), before
    the state is put back (:func:`rgbnwarp.warp.band_take`); allocated on the first
    call (NaN / False)."""
    if getattr(layer, "object_buffers", None) is None:
        n = len(layer)
        layer.object_buffers = {name: np.full((n, 3), np.nan, np.float32) for name in BUFFERS[:3]}
        layer.object_buffers["known"] = np.zeros(n, bool)
    for name in BUFFERS:
        layer.object_buffers[name][at] = values[name]


def blend_buffers(alpha, layer, under):
    """Blend two sets of a pixel's buffers by the layer's coverage.

    Parameters
    ----------
    alpha : (n,) float array in [0, 1]
        The layer's coverage.
    layer, under : dict of (n, 3) float32 arrays
        ``albedo``, ``residue``, ``normals`` (unit, OpenGL frame) of the layer and of the
        picture under it.

    Returns
    -------
    dict of (n, 3) float32 arrays: albedo and residue blended linearly, the normals blended
    and renormalised (unit length; where the two are opposite enough for the blend to vanish,
    the normal with the larger weight).
    """
    a = np.asarray(alpha, np.float64).reshape(-1, 1)
    if np.any(~(a >= 0.0) | (a > 1.0)):
        raise InputError("blend_buffers: alpha must lie in [0, 1]")
    out = {}
    for name in ("albedo", "residue"):
        out[name] = (a * layer[name] + (1.0 - a) * under[name]).astype(np.float32)
    nl = np.asarray(layer["normals"], np.float64)
    nu = np.asarray(under["normals"], np.float64)
    n = a * nl + (1.0 - a) * nu
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    weak = norm[:, 0] < 1e-6
    if np.any(weak):
        n[weak] = np.where(a[weak] >= 0.5, nl[weak], nu[weak])
        norm[weak] = np.linalg.norm(n[weak], axis=1, keepdims=True)
    out["normals"] = (n / np.maximum(norm, 1e-12)).astype(np.float32)
    return out


def blend_object_band(layer, buf, split, lighting, box_origin=(0, 0)):
    """Blend the layer's buffers into ``buf`` where the band lies over the object, in place.

    Parameters
    ----------
    layer : rgbnwarp.compose.OutlineLayer
        The step's band, its coverage ``alpha``, ``result`` and the buffers kept by
        :func:`record_layer_buffers`.
    buf : rgbnwarp.transport buffers
        The state over a box at ``box_origin`` (x0, y0): ``result`` must already hold the
        blended relit result at the band's pixels (``a · layer + (1 − a) · under``, what
        ``OutlineLayer.blend_relit`` writes there).
    split : (h, w, 12) float32 array or None
        The state's residue split over the same box, written in place; None where the state
        does not hold it (the values are returned).
    lighting : rgbnwarp.light.Lighting
        The step's light (the one the result was relit under).

    Returns
    -------
    (where, split_values) : (n,) bool array, (m, 12) float32 array
        The band's pixels blended (the layer covers some of them, and both the layer and
        the picture under it are known object) and the split written there.
    """
    ys = layer.rows - int(box_origin[1])
    xs = layer.cols - int(box_origin[0])
    where = object_band_pixels(layer, buf.known[ys, xs])
    at = np.flatnonzero(where)
    if not at.size:
        return where, np.empty((0, SH.SPLIT_CHANNELS), np.float32)
    py, px = ys[at], xs[at]
    under = {name: getattr(buf, name)[py, px] for name in ("albedo", "residue", "normals")}
    mine = {name: layer.object_buffers[name][at] for name in ("albedo", "residue", "normals")}
    blended = blend_buffers(layer.alpha[at], mine, under)
    for name, values in blended.items():
        getattr(buf, name)[py, px] = values
    result = buf.result[py, px]
    # the split that relights the blended buffers to the blended result under this light
    values = SH.split_residue(result[:, None], blended["albedo"][:, None],
                              blended["normals"][:, None], lighting)[:, 0]
    if split is not None:
        split[py, px] = values
    return where, values


def object_band_pixels(layer, under_known):
    """(n,) bool: the band's pixels the layer covers where both it and the picture under it
    are known object (``under_known``: the state's known mask at the band's pixels)."""
    buffers = getattr(layer, "object_buffers", None)
    if buffers is None:
        return np.zeros(len(layer), bool)
    return np.asarray(under_known, bool) & buffers["known"] & (layer.alpha > 0)
