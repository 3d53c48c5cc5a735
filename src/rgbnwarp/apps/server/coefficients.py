"""The GPU live preview's server half (issue 28): what the page's WebGL2 shaders need.

The page (``static/gpu.js``) evaluates the warping field, transports the buffers and relights
them at the displayed resolution; the server does what is small but hard to port to a shader:
the curve processing and the field's fit of the step being edited (a few ms), the light's
estimate, and the buffers, handed over once per picture (and once per light, per sketch
prefix).

Routes (mounted by :func:`add_routes` on the session's ``/api`` router, so with its token):

``GET  /api/gpu/buffers?factor=F``   the picture's buffers reduced by F (a power of two), binary
``POST /api/gpu/plan``               ``{sketch, light_direction?}`` -> JSON: the last step's field
                                     coefficients, Λ's and Ω's polygons, the light
``POST /api/gpu/state``              ``{sketch, light_direction?, factor}`` -> binary: the state after
                                     every step but the last, over the box those steps changed
``POST /api/gpu/fill``               ``{sketch, light_direction?, factor}`` -> binary: the last step's
                                     Γ filled as the pipeline fills it (compose.fill_uncovered)
``POST /api/gpu/unshadow``           ``{sketch, factor}``: global mode, the estimated light's visibility
``POST /api/gpu/shadow``             ``{sketch, light_direction}``: the new light's cast shadows
``POST /api/gpu/relief``             ``{sketch, light_direction?, factor, depth?}`` -> binary: the last
                                     step's relief under the scale depth model (its source height)

A binary answer is one frame: a little-endian uint32 N, N bytes of UTF-8 JSON padded with spaces
to a multiple of 8 bytes with the four (the header:
``width``/``height`` of the picture, ``factor``, ``box`` = [x0, y0, x1, y1] in reduced texels,
``textures`` = [{"name", "offset"}] of (rows, cols, 4) float16 arrays in the box), then the
arrays' bytes.

Conventions: pixel (x, y) = (column, row), y down (README "Conventions"). The picture reduced
by ``f`` has ``ceil(H / f) x ceil(W / f)`` texels; texel ``[j, i]`` is the mean of the picture's
pixels ``[j f : (j + 1) f, i f : (i + 1) f]`` (fewer at the right and bottom edges), so its
centre is at pixel ``x = (i + 0.5) f - 0.5``. Albedo and normals are averaged over the known
pixels of a texel only (normals renormalised); a texel is known when more than half of its
pixels are.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import warnings

import numpy as np
from starlette.requests import Request  # (at module level: FastAPI resolves the routes' annotations here)

from ... import sketch as sketch_mod
from ...errors import CurveError, InputError, LightingError, RGBNWarpWarning
import base64
import dataclasses
import hashlib
import math
import cv2
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response
from . import checks
from .rendering import scale_sketch, unit_direction
from .session import _curve_options
from ... import compose as C, constraints as CV, light as SH, transport as D, warp as pipeline
from ..._shared.box import mask_box
from ...field import HBRBFField
from ...io.image import RGBNImage
from ...light.shadows import WORK_PIXELS
from ...warp.result import WindowedResult

__all__ = ["block_mean", "reduce_buffers", "plan", "prefix_state", "gamma_fill", "unshadow_map",
           "step_relief", "relief_map", "add_routes", "MAX_FACTOR"]

#: Largest reduction the page may ask for (a picture 64 times wider than the screen).
MAX_FACTOR = 64
# Lattice spacing (picture pixels) of the server's det(DW) check of the edited step: the
# fold warning of the live frame (Apply reports the exact count).
_FOLD_LATTICE = 16


def _factor(value):
    try:
        f = int(value)
    except (TypeError, ValueError):
        f = 0
    if f < 1 or f > MAX_FACTOR or f & (f - 1):
        raise InputError(f"factor={value!r}: must be a power of two from 1 to {MAX_FACTOR} "
                         "(the picture's reduction for the GPU preview)")
    return f


def block_mean(a, f, weight=None):
    """Means of ``f x f`` blocks of an image, the last row and column of blocks partial.

    Parameters
    ----------
    a : (H, W) or (H, W, C) float array
    f : int
        Block side (pixels).
    weight : (H, W) bool or float array, optional
        Weights of the pixels (a mean over the known pixels only); a block without weight
        gets 0.

    Returns
    -------
    (ceil(H / f), ceil(W / f)[, C]) float32 array
    """
    a = np.asarray(a, dtype=np.float32)
    flat = a.ndim == 2
    if flat:
        a = a[:, :, None]
    h, w, c = a.shape
    hb, wb = -(-h // f), -(-w // f)
    wgt = None if weight is None else np.asarray(weight, np.float32)
    if f == 1:
        out = a if wgt is None else np.where(wgt[:, :, None] > 0, a, np.float32(0))
        out = np.ascontiguousarray(out, dtype=np.float32)
        return out[:, :, 0] if flat else out
    # OpenCV's area resize by a whole factor is the block mean; the picture is padded to whole
    # blocks with weight 0, and the means divided by the blocks' weights

    wp = np.zeros((hb * f, wb * f), np.float32)
    wp[:h, :w] = 1.0 if wgt is None else wgt
    ap = np.zeros((hb * f, wb * f, c), np.float32)
    ap[:h, :w] = a if wgt is None else a * wgt[:, :, None]
    sums = np.dstack([cv2.resize(ap[:, :, k], (wb, hb), interpolation=cv2.INTER_AREA) for k in range(c)])
    counts = cv2.resize(wp, (wb, hb), interpolation=cv2.INTER_AREA)
    out = np.where(counts[:, :, None] > 1e-12, sums / np.maximum(counts, 1e-12)[:, :, None], 0.0)
    out = out.astype(np.float32)
    return out[:, :, 0] if flat else out


def reduce_buffers(shaded, albedo, normals, mask, f):
    """The picture's buffers as the GPU samples them, reduced by ``f``.

    Parameters
    ----------
    shaded : (H, W, 3) float array
        Linear colour.
    albedo, normals : (H, W, 3) float arrays or None
        None for a plain picture (nothing known).
    mask : (H, W) bool array
        Where albedo and normals are known.
    f : int
        The reduction (1: the picture itself).

    Returns
    -------
    dict of (h, w, 4) float32 arrays
        ``colour`` = (shaded RGB, known), ``albedo`` = (RGB, 0), ``normals`` = (unit xyz, 0);
        known where more than half of a texel's pixels are and its mean normal is not zero.
    """
    colour = block_mean(shaded, f)
    hb, wb = colour.shape[:2]
    out = {"colour": np.zeros((hb, wb, 4), np.float32), "albedo": np.zeros((hb, wb, 4), np.float32),
           "normals": np.zeros((hb, wb, 4), np.float32)}
    out["colour"][:, :, :3] = colour
    if albedo is None or normals is None:
        return out
    m = np.asarray(mask, bool)
    known = block_mean(m.astype(np.float32), f) > 0.5
    n = block_mean(normals, f, weight=m)
    norm = np.linalg.norm(n, axis=2)
    known &= norm > 1e-3
    n = np.where(known[:, :, None], n / np.maximum(norm, 1e-12)[:, :, None], 0.0)
    out["normals"][:, :, :3] = n
    out["albedo"][:, :, :3] = np.where(known[:, :, None], block_mean(albedo, f, weight=m), 0.0)
    out["colour"][:, :, 3] = known
    return out


def frame(header, arrays):
    """One binary answer: uint32 N, N bytes of JSON ``header`` (with the arrays' offsets added
    as ``textures``), then each (h, w, 4) array as float16."""
    blobs, textures, offset = [], [], 0
    for name, arr in arrays.items():
        data = np.ascontiguousarray(arr, dtype="<f2").tobytes()
        textures.append({"name": name, "offset": offset, "bytes": len(data)})
        blobs.append(data)
        offset += len(data)
    head = json.dumps({**header, "textures": textures}, allow_nan=False).encode("utf-8")
    head += b" " * (-(4 + len(head)) % 8)  # the arrays start 8-byte aligned (typed array views)
    return b"".join([struct.pack("<I", len(head)), head, *blobs])


# -- the light, as session.compute decides it ----------------------------------------------

def _light_of(session, sk, light_direction):
    """(relight, estimate, new direction or None, notes, warnings) for a sketch, as
    :meth:`EditorSession.light_plan` decides them for the previews and Apply."""
    relight, estimate, direction, notes, extra = session.light_plan(sk, light_direction)
    new_dir = np.array(unit_direction(direction)) if direction is not None else None
    return relight, estimate, new_dir, notes, extra


def _params(lighting):
    """Lighting.params() as JSON numbers (the lobe's threshold is null for 'no lobe', inf)."""
    p = lighting.params()
    return [float(v) if np.isfinite(v) else None for v in p]


def _light_key(lighting):
    return lighting.params().tobytes().hex()[:48] if lighting is not None else None


class _Cache:
    """What the GPU routes keep per session: the old light's visibility and gain (global mode),
    the last prefix result, keyed by what they are computed from."""

    def __init__(self):
        self.lock = threading.Lock()
        self.unshadow = (None, None)  # (light key, (visibility, gain))
        self.prefix = (None, None)    # (key, WarpResult)


def _cache(session):
    """The session's GPU cache (made on first use; it goes with the session)."""
    c = getattr(session, "_gpu_cache", None)
    if c is None:
        c = session._gpu_cache = _Cache()
    return c


def _unshadow(session, lighting):
    """(visibility of the estimated light, direct gain) of the open picture: what global
    mode takes the old light's shadows and smooth gain out of the split with (pipeline.warp);
    computed once per light."""
    cache = _cache(session)
    key = (id(session.rgbn), _light_key(lighting))
    with cache.lock:
        if cache.unshadow[0] == key:
            return cache.unshadow[1]
    rgbn = session.rgbn
    shaded = np.ascontiguousarray(rgbn.shaded, np.float32)
    albedo = np.ascontiguousarray(rgbn.albedo, np.float32)
    normals = np.ascontiguousarray(rgbn.normals, np.float32)
    seen = SH.visibility(normals, rgbn.mask, lighting.direction)
    gain = SH.direct_gain(shaded, albedo, normals, lighting, mask=rgbn.mask, visibility=seen,
                          saturated=rgbn.saturated)
    with cache.lock:
        cache.unshadow = (key, (seen, gain))
    return seen, gain


# -- the plan of a live frame ----------------------------------------------------------------

def plan(session, sketch_obj, light_direction=None, depth=None):
    """What the GPU needs to draw the result of a sketch: the last step's field, regions and light.

    Parameters
    ----------
    session : EditorSession
    sketch_obj : dict
        The sketch file's JSON object (full-resolution pixels).
    light_direction : (3,) floats, optional
        Global mode's new light (normal frame, toward the light), as in
        :meth:`EditorSession.compute`; default the sketch's ``new_light``.
    depth : {"keep", "scale"}, optional
        The depth model (:attr:`rgbnwarp.warp.WarpOptions.depth`); default the session's.
        Under ``scale`` a relit step's plan has ``step.depth`` (:func:`_depth_plan`: the
        step's low-passed stretch and the key of its relief, which :func:`relief_map` sends).

    Returns
    -------
    dict (JSON-ready)
        ``gpu`` (true: the GPU draws it); ``mode`` ("relit", "color", "global" or "none"); ``lighting`` (the 17 numbers of
        :meth:`rgbnwarp.light.Lighting.params`) and ``lighting_dict``; in global mode
        ``new_lighting``, ``carry`` (:func:`rgbnwarp.light.light_change_carry`), ``gain``
        (:func:`rgbnwarp.light.direct_gain`, or null) and ``unshadow`` (whether the split
        takes the old light's shadows out: the page then reads ``/api/gpu/unshadow``);
        ``step`` (the last step, or null): ``index``, ``norm`` = (cx, cy, 1/scale), ``values``
        = rows (ux, uy, w0, w1), ``hermite`` = rows (ux, uy, a0, a1, B00, B01, B10, B11)
        (B = 3 beta, see :mod:`rgbnwarp.field._kernels`), ``poly`` (2 x 3), ``lambda`` (Λ's
        boundary polygon), ``omega`` (the ROI's, Ω), ``window`` (Λ's box), ``outline`` (the
        soft outline's L, rim, reach and box: :func:`_outline_plan`), ``min_det`` and
        ``folded_nodes`` on a 16-px lattice; ``prefix_key`` (what the state before the last
        step is computed from: null for a one-step sketch); ``notes``, ``warnings``,
        ``server_ms``.

    Raises
    ------
    SketchError, CurveError, FieldError, InputError
        As a preview of the same sketch would (the page shows them as problems).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    h, w = rgbn.shape
    relight, estimate, new_dir, notes, extra = _light_of(session, sk, light_direction)
    scale = relight and _depth(session, depth) == "scale"
    extra = checks.sketch_warnings(sk) + extra
    out = {"gpu": True, "mode": "relit" if relight else "color", "width": w, "height": h,
           "lighting": _params(estimate) if relight else None,
           "lighting_dict": None, "step": None, "prefix_key": None, "new_lighting": None,
           "carry": [1.0, 1.0], "gain": None, "unshadow": False, "light_key": _light_key(estimate)}
    if relight:
        d = estimate.to_dict()
        d.pop("diagnostics", None)
        out["lighting_dict"] = d
    if new_dir is not None:
        _plan_new_light(session, rgbn, estimate, new_dir, out, notes)
    caught = []
    if sk.steps:
        caught = _plan_last_step(session, rgbn.shape, sk, relight, scale, out, notes, extra)
    elif new_dir is None:
        out["mode"] = "none"
        notes.append("no warping step yet: draw the ROI (R) and the target curve L (L)")
    out["notes"] = notes
    out["warnings"] = extra + [" ".join(str(c.message).split()) for c in caught
                               if issubclass(c.category, RGBNWarpWarning)]
    out["server_ms"] = 1000.0 * (time.perf_counter() - t0)
    out["server_cpu_ms"] = 1000.0 * (time.process_time() - c0)
    return out


def _plan_new_light(session, rgbn, estimate, new_dir, out, notes):
    """Global mode's part of :func:`plan`: the new light, what carries over, the unshadowing gain."""
    new = dataclasses.replace(estimate, direction=new_dir, diagnostics=None)
    carry = SH.light_change_carry(estimate, new)
    out.update(mode="global", new_lighting=_params(new), carry=[float(v) for v in carry])
    nd = new.to_dict()
    nd.pop("diagnostics", None)
    out["lighting_dict"] = nd
    if tuple(carry) != (1.0, 1.0):  # the light changes: pipeline.warp's unshadowed split
        _, gain = _unshadow(session, estimate)
        out.update(gain=[float(v) for v in gain], unshadow=True)
    if not rgbn.mask.all():
        notes.append("new light: the pixels inside the mask are relit, the others keep their light")


def _plan_last_step(session, shape, sk, relight, scale, out, notes, extra):
    """The last step's part of :func:`plan` (``out["step"]``, ``out["prefix_key"]``); returns
    the warnings caught while its constraints and field were made."""
    index = len(sk.steps) - 1
    step = sk.steps[index]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RGBNWarpWarning)
        cons = CV.build_constraints(step, shape, step_index=index, **session.options.curve_options)
        window = _region_box(cons.target_region, cons.curves.target_boundary)
        if window is None:
            raise CurveError([f"steps[{index}]: the target region holds no pixel centre; draw a "
                              "larger target curve"])
        fld = HBRBFField.fit(cons.points, cons.displacements,
                             cons.fixed if len(cons.fixed) else None)
    x0, y0, x1, y1 = window
    herm = fld._herm
    out["step"] = {
        "index": index,
        "closed": bool(cons.curves.closed),
        "norm": [float(v) for v in fld._norm],
        "values": fld._vals[:, :4].tolist(),
        "hermite": np.concatenate([herm[:, :4], herm[:, 6:10]], axis=1).tolist(),
        "poly": fld._poly.tolist(),
        "lambda": cons.curves.target_boundary.tolist(),  # (exact: rasterize_polygon's)
        "omega": cons.curves.roi.tolist(),
        "window": [int(x0), int(y0), int(x1), int(y1)],
        # Γ's box (None when the step uncovers nothing): where the page fills
        "gamma": _gamma_box(session, cons),
        "n_values": int(cons.n_values),
        "n_hermite": int(cons.n_hermite),
        "outline": _outline_plan(session, cons, shape),
        **_fold_check(fld, cons.target_region, (x0, y0, x1, y1)),
    }
    if index:
        prefix = sketch_mod.Sketch(list(sk.steps[:index]), sk.light)
        out["prefix_key"] = json.dumps([sketch_mod.dumps(prefix), relight, out["unshadow"]])
    if scale:
        out["step"]["depth"] = _depth_plan(session, cons, fld, out["prefix_key"])
    notes += list(getattr(cons, "notes", []))
    if out["step"]["folded_nodes"]:
        extra.append(f"the warp folds over near {out['step']['folded_nodes']} points of a "
                     f"{_FOLD_LATTICE}-px lattice of the target region (smallest det(DW) = "
                     f"{out['step']['min_det']:.3g}); redraw the target curve closer to the "
                     "source or add a skeleton so the deformation stays one-to-one")
    return caught


def _outline_plan(session, cons, shape):
    """The soft outline beyond L for the page (:mod:`rgbnwarp.compose.outline`), None without
    one: ``target`` (L, pixel (x, y)), ``closed``, ``rim`` and ``reach`` (px), and ``box``,
    L's box padded as far as the band reaches (half-open, clipped to the picture), where
    the page evaluates the field and draws the band."""
    rim = float(session.options.outline)
    if not rim > 0:
        return None
    pts = cons.curves.target
    pad = int(math.ceil(max(rim + 1.0, C.REACH))) + 1  # (compose.outline.outline_band's)
    lo, hi = np.floor(pts.min(axis=0)).astype(int) - pad, np.ceil(pts.max(axis=0)).astype(int) + pad + 1
    box = [max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), shape[1]), min(int(hi[1]), shape[0])]
    return {"target": pts.tolist(), "closed": bool(cons.curves.closed), "rim": rim,
            "reach": float(C.REACH), "box": box}


def _gamma(session, cons):
    """Γ as the pipeline fills it: Ω − Λ and, with a soft outline, the object's old near field
    (:func:`rgbnwarp.compose.uncovered_area`)."""
    return C.uncovered_area(cons, soft=session.options.outline > 0)


def _gamma_box(session, cons):
    """The box of :func:`_gamma` (None when the step uncovers nothing)."""
    if session.options.outline > 0:
        return mask_box(_gamma(session, cons))
    return _region_box(cons.uncovered, cons.curves.roi)


def _region_box(mask, polygon):
    """mask_box of a region rasterised from ``polygon`` (its pixels lie in the polygon's bounding
    box), looked for in that box only: a full-resolution mask is not scanned at every move."""
    h, w = mask.shape
    lo, hi = np.floor(polygon.min(axis=0)).astype(int), np.ceil(polygon.max(axis=0)).astype(int) + 1
    bx0, by0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
    bx1, by1 = min(int(hi[0]), w), min(int(hi[1]), h)
    if bx1 <= bx0 or by1 <= by0:
        return None
    box = mask_box(mask[by0:by1, bx0:bx1])
    if box is None:
        return None
    return [box[0] + bx0, box[1] + by0, box[2] + bx0, box[3] + by0]


def _fold_check(fld, region, window):
    """Smallest det(DW) and folded nodes of a lattice over Λ (float64, the CPU's kernel)."""
    x0, y0, x1, y1 = window
    ys = np.arange(y0, y1, _FOLD_LATTICE)
    xs = np.arange(x0, x1, _FOLD_LATTICE)
    gy, gx = np.meshgrid(ys, xs, indexing="ij")
    inside = region[gy, gx]
    if not inside.any():
        return {"min_det": None, "folded_nodes": 0}
    q = np.stack([gx[inside], gy[inside]], axis=1).astype(np.float64)
    J = fld.jacobian(q)
    det = (1.0 + J[:, 0, 0]) * (1.0 + J[:, 1, 1]) - J[:, 0, 1] * J[:, 1, 0]
    return {"min_det": float(det.min()), "folded_nodes": int(np.count_nonzero(det <= 0))}


# -- the scale depth model (transport.depth) --------------------------------------------------

def _step_window(session, cons):
    """Λ's window as the pipeline's step takes it (warp.step._step_geometry): Λ's box and the
    soft outline's band beyond L. The stretch's lattice spacing depends on it."""
    x0, y0, x1, y1 = _region_box(cons.target_region, cons.curves.target_boundary)
    band = C.outline_band(cons.curves.target, cons.target_region, rim=session.options.outline,
                          closed=bool(cons.curves.closed))
    if band is not None:
        bx0, by0, bx1, by1 = band.box
        x0, y0, x1, y1 = min(x0, bx0), min(y0, by0), max(x1, bx1), max(y1, by1)
    return int(x0), int(y0), int(x1), int(y1)


def _relief_key(cons, prefix_key):
    """What a step's relief (transport.source_height) is computed from: the state before the
    step (the prefix), Ω and the fixed arc."""
    digest = hashlib.blake2b(digest_size=12)
    digest.update(json.dumps(prefix_key).encode())
    digest.update(np.ascontiguousarray(cons.source_region).view(np.uint8).tobytes())
    arc = cons.curves.fixed_arc
    digest.update(b"" if arc is None else np.ascontiguousarray(arc, np.float64).tobytes())
    return digest.hexdigest()


def _depth_plan(session, cons, fld, prefix_key):
    """A relit step's scale depth model for the page (the plan's ``step.depth``).

    The low-passed stretch (:class:`rgbnwarp.transport.Stretch`, over the pipeline's window) as
    its smoothed lattice of ``log s`` (``lattice``: base64 of (ny, nx) little-endian float32,
    row-major; ``node0`` its index, ``spacing`` in picture pixels), which the page reads with
    the same Catmull-Rom spline and gradient per screen pixel; ``relief_key``: what the step's
    relief is computed from (the page asks :func:`relief_map` for it when the key changes: not
    while only L moves)."""
    stretch = D.Stretch(fld, _step_window(session, cons), int(np.count_nonzero(cons.source_region)))
    lattice, node0, spacing = stretch.nodes()
    ny, nx = lattice.shape
    return {"spacing": float(spacing), "node0": [int(node0[0]), int(node0[1])], "size": [int(nx), int(ny)],
            "lattice": base64.b64encode(np.ascontiguousarray(lattice, "<f4").tobytes()).decode("ascii"),
            "sigma": float(stretch.sigma), "relief_key": _relief_key(cons, prefix_key)}


def _source_normals(session, res, box):
    """(normals, known) over ``box`` as the last step reads them (warp.state.source_normals):
    the prefix's result ``res`` where its steps changed the state, the picture's elsewhere."""
    rgbn = session.rgbn
    x0, y0, x1, y1 = box
    normals = np.array(rgbn.normals[y0:y1, x0:x1], dtype=np.float32, order="C")
    known = np.array(rgbn.mask[y0:y1, x0:x1], dtype=bool, order="C")
    if res is None:
        return normals, known
    for name, dst in (("warped_normals", normals), ("known", known)):
        arr, b = _field_box(res, name)
        ix0, iy0, ix1, iy1 = max(x0, b[0]), max(y0, b[1]), min(x1, b[2]), min(y1, b[3])
        if ix1 > ix0 and iy1 > iy0:
            dst[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = arr[iy0 - b[1]:iy1 - b[1], ix0 - b[0]:ix1 - b[0]]
    return normals, known


def step_relief(session, sketch_obj, light_direction=None, depth=None):
    """The relief the last step of a sketch reads under the scale depth model
    (:func:`rgbnwarp.transport.source_height`, as warp.step._step_height computes it), with its
    constraints; (None, cons) when Ω is empty."""
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    if not sk.steps:
        raise InputError("the relief of the last step needs a sketch with a step")
    relight, estimate, new_dir, _, _ = _light_of(session, sk, light_direction)
    if not relight:
        raise InputError("the relief is read by a relit step only: draw a highlight and a midtone "
                         "stroke first (or open a picture with normals)")
    h, w = rgbn.shape
    index = len(sk.steps) - 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RGBNWarpWarning)
        cons = CV.build_constraints(sk.steps[index], (h, w), step_index=index,
                                    **session.options.curve_options)
    box = D.height_box(cons.source_region, (h, w))
    if box is None:
        return None, cons
    res = _prefix_result(session, sk, relight, estimate, new_dir, depth) if index else None
    normals, known = _source_normals(session, res, box)
    x0, y0, x1, y1 = box
    height = D.source_height(normals, known, np.ascontiguousarray(cons.source_region[y0:y1, x0:x1]),
                             origin=(x0, y0), fixed=cons.curves.fixed_arc)
    return height, cons


def relief_map(session, sketch_obj, light_direction, factor, depth=None):
    """The last step's relief (:func:`step_relief`) reduced by ``factor``, as one frame: a
    texture ``relief`` = (ρ, ∂m/∂x, ∂m/∂row, 1) times known over the relief's box, one texel of
    unknown around it (block means over the known pixels, known where more than half are, as
    the normals), and ``beyond`` = (1, 0, 0, 0) at the texels not known whose pixels are more
    than half on the surface beyond an open L's cut (code 2 of ``known``: s = 1 there, as
    ``transport._kernels.height_at`` reads it); the header's ``base`` is the base plane (b0, bx, by), ``key`` the plan's
    ``relief_key``."""
    f = _factor(factor)
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    if len(sk.steps) > 1:
        prefix = sketch_mod.Sketch(list(sk.steps[:-1]), sk.light)
        relight, _, new_dir, _, _ = _light_of(session, sk, light_direction)
        unshadow = bool(new_dir is not None and _changes_light(session, sk, new_dir))
        prefix_key = json.dumps([sketch_mod.dumps(prefix), relight, unshadow])
    else:
        prefix_key = None
    height, cons = step_relief(session, sketch_obj, light_direction, depth)
    h, w = rgbn.shape
    header = {"kind": "relief", "width": w, "height": h, "factor": f, "box": [0, 0, 0, 0],
              "base": [0.0, 0.0, 0.0], "key": _relief_key(cons, prefix_key)}
    if height is None:
        return frame(header, {})
    x0, y0 = height.origin
    hz, wz = height.relief.shape
    tbox = (x0 // f - 1, y0 // f - 1, -(-(x0 + wz) // f) + 1, -(-(y0 + hz) // f) + 1)
    # the texels' pixels (some beyond the picture: unknown), the relief's box inside them
    ph, pw = (tbox[3] - tbox[1]) * f, (tbox[2] - tbox[0]) * f
    ox, oy = x0 - tbox[0] * f, y0 - tbox[1] * f
    vals = np.zeros((ph, pw, 3))
    kn = np.zeros((ph, pw), bool)
    vals[oy:oy + hz, ox:ox + wz, 0] = height.relief
    vals[oy:oy + hz, ox:ox + wz, 1:] = height.bend
    kn[oy:oy + hz, ox:ox + wz] = height.known == 1
    beyond = np.zeros((ph, pw), np.float32)  # (code 2: the surface beyond an open L's cut, s = 1)
    beyond[oy:oy + hz, ox:ox + wz] = height.known == 2
    k = block_mean(kn.astype(np.float32), f) > 0.5
    tex = np.zeros((tbox[3] - tbox[1], tbox[2] - tbox[0], 4), np.float32)
    tex[:, :, :3] = np.where(k[:, :, None], block_mean(vals, f, weight=kn), 0.0)
    tex[:, :, 3] = k
    cut = np.zeros_like(tex)
    cut[:, :, 0] = ~k & (block_mean(beyond, f) > 0.5)
    return frame({**header, "box": [int(v) for v in tbox], "base": [float(v) for v in height.base]},
                 {"relief": tex, "beyond": cut})


def _changes_light(session, sk, new_dir):
    """Whether global mode's new light changes the light (the plan's ``unshadow``)."""
    _, estimate, _, _, _ = _light_of(session, sk, None)
    return tuple(SH.light_change_carry(estimate, dataclasses.replace(estimate, direction=new_dir))) != (1.0, 1.0)


# -- buffers, the state before the last step, Γ's fill ---------------------------------------

def picture_frame(session, factor):
    """The open picture's buffers reduced by ``factor`` (:func:`reduce_buffers`) as one frame."""
    f = _factor(factor)
    rgbn = session.require_open()
    h, w = rgbn.shape
    bufs = reduce_buffers(rgbn.shaded, rgbn.albedo if rgbn.has_normals else None,
                          rgbn.normals if rgbn.has_normals else None, rgbn.mask, f)
    hb, wb = bufs["colour"].shape[:2]
    return frame({"kind": "buffers", "width": w, "height": h, "factor": f, "box": [0, 0, wb, hb],
                  "has_normals": bool(rgbn.has_normals)}, bufs)


def unshadow_map(session, sketch_obj, factor):
    """The estimated light's visibility over the picture reduced by ``factor`` (one frame: a
    texture ``visibility`` = (V, V, V, 1)) and the direct gain in the header."""
    f = _factor(factor)
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    relight, estimate, _, _, _ = _light_of(session, sk, None)
    if not relight:
        raise InputError("the old light's shadows need the estimated light: draw a highlight and "
                         "a midtone stroke first")
    seen, gain = _unshadow(session, estimate)
    v = block_mean(seen, f)
    tex = np.repeat(v[:, :, None], 4, axis=2)
    tex[:, :, 3] = 1.0
    h, w = rgbn.shape
    return frame({"kind": "unshadow", "width": w, "height": h, "factor": f,
                  "box": [0, 0, v.shape[1], v.shape[0]], "gain": [float(g) for g in gain],
                  "light_key": _light_key(estimate)}, {"visibility": tex})


def shadow_map(session, sketch_obj, light_direction):
    """Global mode's new light's cast shadows over the warped picture, as :func:`rgbnwarp.warp.warp`
    casts them: the visibility (:func:`rgbnwarp.light.visibility`) of the warped normals, computed on
    the picture reduced to the grid the visibility itself works on (at most
    :data:`rgbnwarp.light.shadows.WORK_PIXELS` pixels of the mask's box; the picture itself below
    that, where these are the pipeline's own). One frame: a texture ``visibility`` = (V, V, V, 1)
    at that reduction (``factor`` in the header). What the page relights with once a light drag
    rests; while it moves, its frames have no cast shadows of the new light."""
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    relight, estimate, new_dir, _, _ = _light_of(session, sk, light_direction)
    if new_dir is None:
        raise InputError("shadows: give light_direction, the new light (global relighting)")
    h, w = rgbn.shape
    changes = tuple(SH.light_change_carry(estimate, dataclasses.replace(estimate, direction=new_dir))) != (1.0, 1.0)
    box = mask_box(rgbn.mask)
    if not changes or box is None:
        return frame({"kind": "shadow", "width": w, "height": h, "factor": 1, "box": [0, 0, 0, 0]}, {})
    f = max(1, int(math.ceil(math.sqrt((box[2] - box[0]) * (box[3] - box[1]) / WORK_PIXELS))))
    if f == 1:
        small, run = rgbn, sk
    else:
        bufs = reduce_buffers(rgbn.shaded, rgbn.albedo, rgbn.normals, rgbn.mask, f)
        known = bufs["colour"][:, :, 3] > 0.5
        small = RGBNImage(bufs["albedo"][:, :, :3], bufs["normals"][:, :, :3], bufs["colour"][:, :, :3],
                          mask=known, encoding=rgbn.encoding)
        run = scale_sketch(sk, (1.0 / f, 1.0 / f))
    with session._lock, warnings.catch_warnings():
        warnings.simplefilter("ignore", RGBNWarpWarning)
        res = pipeline.warp(small, run, session.options, lighting=estimate, light=tuple(new_dir),
                            curve_options=_curve_options(session.options.curve_options, (1.0 / f, 1.0 / f)))
    # (the pipeline has just computed this: remembered by the surface and the light)
    seen = SH.visibility(res.warped_normals, res.known, new_dir)
    tex = np.repeat(seen[:, :, None], 4, axis=2).astype(np.float32)
    tex[:, :, 3] = 1.0
    return frame({"kind": "shadow", "width": w, "height": h, "factor": f,
                  "box": [0, 0, seen.shape[1], seen.shape[0]]}, {"visibility": tex})


def _prefix_result(session, sk, relight, estimate, new_dir, depth=None):
    """The pipeline's result of every step but the last (kept while the prefix stays).

    In global mode only whether the light changes matters to what the last step reads (the
    split without the old light's shadows; the known pixels are relit again at the end), so a
    light dragged over a sketch of several steps does not run the prefix again."""
    prefix = sketch_mod.Sketch(list(sk.steps[:-1]), sk.light)
    changes = new_dir is not None and tuple(SH.light_change_carry(
        estimate, dataclasses.replace(estimate, direction=new_dir))) != (1.0, 1.0)
    options = session.options.replace(depth=_depth(session, depth))
    key = (id(session.rgbn), json.dumps([sketch_mod.dumps(prefix), relight, changes, options.depth]))
    cache = _cache(session)
    with cache.lock:
        if cache.prefix[0] == key:
            return cache.prefix[1]
    with session._lock, warnings.catch_warnings():
        warnings.simplefilter("ignore", RGBNWarpWarning)  # the plan reports them
        res = pipeline.warp(session.rgbn, prefix, options, lighting=estimate, relight=relight,
                            light=tuple(new_dir) if changes else None,
                            curve_options=_curve_options(session.options.curve_options, (1.0, 1.0)))
    with cache.lock:
        cache.prefix = (key, res)
    return res


def _field_box(res, name):
    """(window array, (x0, y0, x1, y1)) of a result's field over the box its warp changed."""
    if isinstance(res, WindowedResult) and res._state is not None and res.pending(name):
        _, box, window = res.parts(name)
        return window, box
    arr = getattr(res, name)
    return arr, (0, 0, arr.shape[1], arr.shape[0])


def _aligned(box, f, shape):
    """The texels of reduction ``f`` whose pixels lie inside ``box`` (those at the picture's
    right and bottom edges included), as a texel box and the pixel box they cover."""
    h, w = shape
    x0, y0, x1, y1 = box
    tx0, ty0 = -(-x0 // f), -(-y0 // f)
    tx1 = -(-w // f) if x1 >= w else x1 // f
    ty1 = -(-h // f) if y1 >= h else y1 // f
    return (tx0, ty0, max(tx1, tx0), max(ty1, ty0)), (tx0 * f, ty0 * f, min(tx1 * f, w), min(ty1 * f, h))


def prefix_state(session, sketch_obj, light_direction, factor, depth=None):
    """The state after every step but the last, reduced by ``factor``, over the box those steps
    changed (outside it the state is the picture's own): textures ``colour`` (colour warp,
    known), ``result`` (RGB, 0), ``albedo``, ``normals`` and ``split0..2`` (the residue split's
    12 channels as (ra, e_r), (rd, e_g), (rs, e_b) per RGB), albedo, normals and split
    multiplied by known (0 where it is not: the page's textures, static/gpu.js)."""
    f = _factor(factor)
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    if len(sk.steps) < 2:
        raise InputError("the state before the last step needs a sketch of two steps or more")
    relight, estimate, new_dir, _, _ = _light_of(session, sk, light_direction)
    res = _prefix_result(session, sk, relight, estimate, new_dir, depth)
    h, w = rgbn.shape
    colour, box = _field_box(res, "color_warp")
    tbox, pbox = _aligned(box, f, (h, w))

    def crop(name):
        arr, b = _field_box(res, name)
        return arr[pbox[1] - b[1]:pbox[3] - b[1], pbox[0] - b[0]:pbox[2] - b[0]]

    known = crop("known")
    arrays = {}
    c = np.zeros((tbox[3] - tbox[1], tbox[2] - tbox[0], 4), np.float32)
    c[:, :, :3] = block_mean(crop("color_warp"), f)
    arrays["colour"] = c
    r = np.zeros_like(c)
    r[:, :, :3] = block_mean(crop("result"), f)
    arrays["result"] = r
    if relight:
        k = block_mean(known.astype(np.float32), f) > 0.5
        n = block_mean(crop("warped_normals"), f, weight=known)
        norm = np.linalg.norm(n, axis=2)
        k &= norm > 1e-3
        c[:, :, 3] = k
        a = np.zeros_like(c)
        a[:, :, :3] = np.where(k[:, :, None], block_mean(crop("warped_albedo"), f, weight=known), 0.0)
        nn = np.zeros_like(c)
        nn[:, :, :3] = np.where(k[:, :, None], n / np.maximum(norm, 1e-12)[:, :, None], 0.0)
        # (albedo, normals and split multiplied by known, as the page's textures hold them)
        split = np.where(k[:, :, None], block_mean(crop("residue_split"), f, weight=known), 0.0)
        arrays.update(albedo=a, normals=nn)
        for i in range(3):  # (ratio of term i per RGB, additive part of channel i)
            s = np.zeros_like(c)
            s[:, :, :3] = split[:, :, 3 * i:3 * i + 3]
            s[:, :, 3] = split[:, :, 9 + i]
            arrays[f"split{i}"] = s
    return frame({"kind": "state", "width": w, "height": h, "factor": f, "box": list(tbox),
                  "relit": bool(relight)}, arrays)


def gamma_fill(session, sketch_obj, light_direction, factor, depth=None):
    """The last step's Γ filled as :func:`rgbnwarp.warp.warp` fills it, reduced by
    ``factor`` over Γ's box: a texture ``fill`` = (mean filled colour over a texel's Γ pixels,
    the share of its pixels in Γ). Empty (``box`` of zero size) when the step uncovers nothing."""
    f = _factor(factor)
    rgbn = session.require_open()
    sk = session.sketch_from_json(sketch_obj)
    h, w = rgbn.shape
    header = {"kind": "fill", "width": w, "height": h, "factor": f, "box": [0, 0, 0, 0]}
    if not sk.steps:
        return frame(header, {})
    relight, estimate, new_dir, _, _ = _light_of(session, sk, light_direction)
    index = len(sk.steps) - 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RGBNWarpWarning)
        cons = CV.build_constraints(sk.steps[index], (h, w), step_index=index,
                                    **session.options.curve_options)
    gamma = _gamma(session, cons)
    if not gamma.any() or session.options.fill == "none":
        return frame(header, {})
    gx0, gy0, gx1, gy1 = mask_box(gamma)
    pad = C.fill_margin()
    win = (max(gx0 - pad, 0), max(gy0 - pad, 0), min(gx1 + pad, w), min(gy1 + pad, h))
    sl = (slice(win[1], win[3]), slice(win[0], win[2]))
    res = _prefix_result(session, sk, relight, estimate, new_dir, depth) if index else None

    def window(name, background):
        full = np.array(background[sl], dtype=np.float32 if background.dtype != bool else bool)
        if res is not None:
            arr, b = _field_box(res, name)
            ix0, iy0 = max(win[0], b[0]), max(win[1], b[1])
            ix1, iy1 = min(win[2], b[2]), min(win[3], b[3])
            if ix1 > ix0 and iy1 > iy0:
                full[iy0 - win[1]:iy1 - win[1], ix0 - win[0]:ix1 - win[0]] = \
                    arr[iy0 - b[1]:iy1 - b[1], ix0 - b[0]:ix1 - b[0]]
        return full

    picture = window("result" if relight else "color_warp", rgbn.shaded)
    g = np.array(gamma[sl])  # (a copy: cut down below)
    known = None
    if relight:
        # as pipeline._step_compose: what the mask says is object beyond Ω is not filled, and
        # the fill reads the background only
        known = np.ascontiguousarray(window("known", rgbn.mask))
        g &= ~(known & ~cons.source_region[sl])
    C.fill_uncovered(picture, g, session.options.fill, out=picture,
                     exclude=np.ascontiguousarray(cons.target_region[sl]), avoid=known, seed=index)
    tbox, pbox = _aligned((gx0, gy0, gx1, gy1), f, (h, w))
    # the texels that hold a pixel of Γ: grow the aligned box outward
    tbox = (gx0 // f, gy0 // f, -(-gx1 // f), -(-gy1 // f))
    pbox = (tbox[0] * f, tbox[1] * f, min(tbox[2] * f, w), min(tbox[3] * f, h))
    crop = (slice(pbox[1] - win[1], pbox[3] - win[1]), slice(pbox[0] - win[0], pbox[2] - win[0]))
    gc = g[crop]
    tex = np.zeros((tbox[3] - tbox[1], tbox[2] - tbox[0], 4), np.float32)
    tex[:, :, :3] = block_mean(picture[crop], f, weight=gc)
    tex[:, :, 3] = block_mean(gc.astype(np.float32), f)
    return frame({**header, "box": list(tbox)}, {"fill": tex})


# -- routes ------------------------------------------------------------------------------------

def _direction(body):
    d = body.get("light_direction")
    if d is not None and not (isinstance(d, list) and len(d) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in d)):
        raise InputError("light_direction: needs a list of three numbers [x, y, z] (normal frame: "
                         f"x right, y up, z toward the viewer), got {str(d)[:40]}")
    return d


def _depth(session, depth):
    """The depth model a request names (None: the session's), checked."""
    if depth is None:
        return session.options.depth
    if depth not in ("keep", "scale"):
        raise InputError(f"depth: 'keep' or 'scale', got {str(depth)[:20]!r}")
    return depth


def add_routes(api, session, read_json):
    """Mount the GPU preview's routes on the ``/api`` router of :func:`rgbnwarp.apps.server.create_app`.

    ``read_json``: the app's reader of a request's JSON object (its checks); every route's work
    runs in a worker thread, never on the event loop's."""
    def binary(data):
        return Response(data, media_type="application/octet-stream",
                        headers={"Cache-Control": "no-store"})

    @api.get("/gpu/buffers")
    def gpu_buffers(factor: str = "1"):
        return binary(picture_frame(session, factor))

    def plan_json(body):
        # (encoded here: FastAPI's own encoder walks every number of the lists first)
        return Response(json.dumps(plan(session, body.get("sketch"), _direction(body), body.get("depth")),
                                   allow_nan=False),
                        media_type="application/json", headers={"Cache-Control": "no-store"})

    @api.post("/gpu/plan")
    async def gpu_plan(request: Request):
        return await run_in_threadpool(plan_json, await read_json(request))

    async def step_buffer(request, make):
        """``make(session, sketch, direction, factor, depth)`` of the request's body, as binary."""
        body = await read_json(request)
        return binary(await run_in_threadpool(make, session, body.get("sketch"), _direction(body),
                                              body.get("factor"), body.get("depth")))

    @api.post("/gpu/state")
    async def gpu_state(request: Request):
        return await step_buffer(request, prefix_state)

    @api.post("/gpu/fill")
    async def gpu_fill(request: Request):
        return await step_buffer(request, gamma_fill)

    @api.post("/gpu/relief")
    async def gpu_relief(request: Request):
        return await step_buffer(request, relief_map)

    @api.post("/gpu/shadow")
    async def gpu_shadow(request: Request):
        body = await read_json(request)
        return binary(await run_in_threadpool(shadow_map, session, body.get("sketch"), _direction(body)))

    @api.post("/gpu/unshadow")
    async def gpu_unshadow(request: Request):
        body = await read_json(request)
        return binary(await run_in_threadpool(unshadow_map, session, body.get("sketch"), body.get("factor")))
