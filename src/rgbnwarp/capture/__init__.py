"""RGBN from photographs: photometric stereo (``rgbnwarp capture``).

A folder of photos of one object, fixed camera, one distant light per photo,
becomes an RGBN image (albedo, normals, a shaded photo, a mask) that
``rgbnwarp warp`` and ``rgbnwarp edit`` open.

Call chain::

    capture_files(inputs, lights=..., out=...)            the CLI's way in (files)
      inputs.resolve_inputs   DiLiGenT folder | manifest | photos + light file
      photometric_stereo(images, lights, intensities, mask)     the array API
        estimate.check_lights        >= 3 lights, not coplanar
        inputs.read_stack            stream photos -> (P, K, 3) float32 stack of masked pixels
          sphere.SphereCalibrator    (optional) one light per photo from a mirror sphere
        estimate.estimate_robust     order statistics + Cauchy IRLS (_kernels.robust_ps)
          or estimate.estimate_ls    plain least squares (baseline)
        estimate.integrability       curl of the gradient field
      write_capture(capture, out)    albedo/normals/shaded/mask .png, lights.json,
                                     report.json, preview.png (atomically)

Public: :func:`photometric_stereo`, :class:`Capture`, :func:`capture_files`,
:func:`write_capture`, :class:`RobustOptions`, :func:`resolve_inputs`,
:func:`read_light_rows`, :class:`SphereCircle`, :func:`circle_from_mask`,
:func:`sphere_light`, :func:`integrability`.

Conventions
-----------
Normals and light directions in the OpenGL frame: x right, y up, z toward the
viewer; lights point from the surface to the light; view ``(0, 0, 1)``
(orthographic, distant lights). Pixel ``(x, y)`` = (column, row). Colour is
linear inside; 8/16-bit photos are sRGB unless ``colorspace="linear"``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import io as buffers
from .._shared.atomic import check_output_folder, publish_files
from ..errors import InputError
from . import _kernels
from .estimate import RobustOptions, check_lights, estimate_ls, estimate_robust, integrability
from .inputs import (DEFAULT_MEMORY_LIMIT, CaptureInputs, decode_photo, read_light_rows,
                     read_manifest, read_stack, resolve_inputs)
from .sphere import SphereCalibrator, SphereCircle, circle_from_mask, sphere_light
import cv2
from .inputs import _check_rows
from ..io.inputs import output_names, owned_names

__all__ = ["photometric_stereo", "Capture", "capture_files", "write_capture", "RobustOptions",
           "resolve_inputs", "read_light_rows", "read_manifest", "CaptureInputs", "SphereCircle",
           "circle_from_mask", "sphere_light", "integrability", "OUTPUT_FILES", "OWNED_FILES",
           "owned_files", "default_stem"]

#: Files ``write_capture`` writes (plus ``.npy`` copies with ``float_arrays``).
OUTPUT_FILES = ("albedo.png", "normals.png", "shaded.png", "mask.png", "lights.json",
                "report.json", "preview.png")
#: Every name a capture may leave in its folder (``float_arrays`` adds the arrays).
OWNED_FILES = frozenset(OUTPUT_FILES) | {f"{n}.npy" for n in ("albedo", "normals", "shaded", "residual")}


@dataclass
class Capture:
    """What photometric stereo made of the photos.

    Unpacks as ``rgbn, report = photometric_stereo(...)``.

    Attributes
    ----------
    rgbn : RGBNImage
        Albedo (linear, per channel, in the units of the photos divided by the
        light intensities), unit normals, the shaded photo, the mask of solved
        pixels.
    report : dict
        JSON-ready statistics (see :func:`photometric_stereo`).
    directions : (K, 3) float64 array
        The light directions used (given or calibrated).
    intensities : (K, 3) float64 array
    labels : list of str
        Photo names.
    residual : (H, W) float32 array
        Per-pixel RMS inlier residual over the grey albedo (NaN outside the mask).
    outlier_fraction : (H, W) float32 array
        Per-pixel fraction of observations rejected (shadow, saturated, highlight).
    """

    rgbn: buffers.RGBNImage
    report: dict
    directions: np.ndarray
    intensities: np.ndarray
    labels: list = field(default_factory=list)
    residual: np.ndarray | None = None
    outlier_fraction: np.ndarray | None = None

    def __iter__(self):
        return iter((self.rgbn, self.report))


def _as_mask(mask, label="mask"):
    if mask is None:
        return None
    if isinstance(mask, (str, os.PathLike)):
        return buffers.read_mask(mask)
    m = np.asarray(mask)
    if m.ndim != 2:
        raise InputError(f"{label}: expected an (H, W) array, got shape {m.shape}")
    return m.astype(bool)


def _rows(name, value, count, labels):
    arr = np.asarray(value, dtype=np.float64)
    if name == "intensities" and arr.ndim == 1:
        arr = np.repeat(arr[:, None], 3, axis=1)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (K, 3), got {arr.shape}")
    if len(arr) != count:
        raise InputError(f"{name} has {len(arr)} rows but there are {count} photos; give one row "
                         "per photo, in the same order")

    return _check_rows(arr, labels, "directions" if name == "lights" else "intensities")


def _nothing_solved(bad, labels):
    """Why no pixel got a normal (all saturated, or all dark), naming the worst photos."""
    P, K = bad.shape
    sat = (bad == _kernels.SATURATED).mean(axis=0)
    dark = (bad == _kernels.DARK).mean(axis=0)
    over = sat.sum() >= dark.sum()
    frac = sat if over else dark
    worst = np.argsort(-frac, kind="stable")[:3]
    named = ", ".join(f"{labels[k]} ({100 * frac[k]:.0f}%)" for k in worst)
    n_full = int((frac >= 0.999).sum())
    what = "saturated (the top code)" if over else "black (code 0)"
    fix = ("the photos are over-exposed: retake them with a shorter exposure, or give a mask of "
           "the pixels that are not saturated" if over else
           "the photos are too dark: retake them with a longer exposure, or give a mask of the "
           "lit object")
    return (f"no pixel could be solved: every one of the {P:,} mask pixels has fewer than 3 "
            f"usable observations of the {K} photos; {n_full} of the photos are {what} at "
            f"nearly every pixel, the most: {named}; {fix}")


def photometric_stereo(images, lights, intensities=None, mask=None, *, method="robust",
                       options=None, shaded=None, colorspace=None, quantization="round",
                       sphere=None, labels=None, light_rows=None,
                       memory_limit=DEFAULT_MEMORY_LIMIT, max_pixels=None, progress=None):
    """Normals and albedo from photos under known (or mirror-sphere-calibrated) lights.

    Parameters
    ----------
    images : sequence of paths or (H, W[, 3]) arrays
        The photos, one per light; files are decoded one at a time (only the
        masked pixels are kept, as float32). Float arrays are linear values;
        uint8/uint16 arrays are stored codes, decoded like files.
    lights : (K, 3) float array or None
        Unit directions toward each photo's light. None with ``sphere``.
    intensities : (K, 3) or (K,) float array, optional
        Light intensity per photo (and channel); default all 1.
    mask : (H, W) bool array or path, optional
        The object's pixels; default every pixel (minus the sphere).
    method : {"robust", "ls"}
        Robust estimator (:mod:`rgbnwarp.capture.estimate`) or plain least squares.
    options : RobustOptions, optional
    shaded : int, optional
        Index of the photo that becomes the shaded picture; default the one
        whose light is closest to the view direction (most frontal).
    colorspace : {"srgb", "linear", None}
        Encoding of 8/16-bit photo files (None: sRGB).
    quantization : {"round", "floor"}
        How a stored code relates to the true value: rounded (cameras, most
        software) or truncated (bit-shifted data such as the 8-bit DiLiGenT
        crops, where code c means [c, c + 1)): ``"floor"`` decodes c as c + ½.
    sphere : SphereCircle, optional
        Calibrate every photo's light from the mirror sphere in this circle
        (``lights`` must be None); the sphere's disk is left out of the mask.
    labels, light_rows : list of str, optional
        Names of the photos and of their light rows, for messages and the report.
    memory_limit : int
        Bytes of the in-memory photo stack; above it the stack is a temporary
        memory-mapped file (estimation then reads it in chunks).
    max_pixels : int, optional
        Pixel limit of the readers.
    progress : callable(str), optional
        Called with short progress messages.

    Returns
    -------
    Capture
        ``rgbn, report = photometric_stereo(...)`` unpacks it. ``report`` holds
        the photo and pixel counts, the observations classified (inliers,
        shadowed, saturated, bright outliers) and the outlier fraction,
        per-pixel residual statistics, the integrability check, the light
        set's condition number and the times.

    Raises
    ------
    InputError
        Fewer than 3 lights, coplanar lights, a light list of the wrong length,
        NaN directions, photos of different sizes, an all-black photo, a mask of
        the wrong size.

    Conventions
    -----------
    Lights and normals in the OpenGL frame (x right, y up, z toward the viewer),
    lights from the surface toward the light, orthographic view ``(0, 0, 1)``.
    """
    t0 = time.perf_counter()
    req = _request(list(images), lights, intensities, mask, method, quantization, shaded, sphere,
                   labels, light_rows)
    images, K, labels = req.images, req.K, req.labels
    if sphere is not None:
        req.mask = _without_sphere(req.mask, sphere, images[0], colorspace, max_pixels, labels[0])
    if progress:
        progress(f"reading {K} photos")
    stack = read_stack(images, req.intensities, req.mask, labels=labels, colorspace=colorspace,
                       quantization=quantization,
                       shaded_index=-1 if req.shaded_index is None else req.shaded_index,
                       memory_limit=memory_limit, max_pixels=max_pixels, progress=progress,
                       on_photo=req.calibrator)
    t_read = time.perf_counter()
    try:
        solve = _solve(stack, req, method, options, progress, colorspace, max_pixels)
    finally:
        stack.close()
    t_est = solve.t_est
    maps = _maps(solve, K, labels)
    rgbn = buffers.RGBNImage(maps.albedo, maps.normals, solve.shaded_img, mask=maps.final_mask,
                             saturated=solve.shaded_sat, encoding=solve.encoding)
    report = _report(req, solve, maps, method, quantization, stack.on_disk)
    report["seconds"] = {"read": t_read - t0, "estimate": t_est - t_read,
                         "total": time.perf_counter() - t0}
    if req.calibrator is not None:
        report["sphere"] = req.calibrator.report()
    return Capture(rgbn, report, np.asarray(req.directions, float), req.intensities, list(labels),
                   maps.residual, maps.outlier_map)


@dataclass
class _Request:
    """A capture's checked arguments, and the lights once the sphere has calibrated them."""

    images: list
    K: int
    labels: list
    light_rows: list
    directions: np.ndarray | None  # (K, 3); None until the mirror sphere gives them
    intensities: np.ndarray  # (K, 3)
    mask: np.ndarray | None
    calibrator: SphereCalibrator | None
    shaded_index: int | None


def _request(images, lights, intensities, mask, method, quantization, shaded, sphere, labels,
             light_rows):
    """Check the arguments of :func:`photometric_stereo` (InputError naming the one to fix)."""
    K = len(images)
    if method not in ("robust", "ls"):
        raise InputError(f"method must be 'robust' or 'ls', got {method!r}")
    if quantization not in ("round", "floor"):
        raise InputError(f"quantization must be 'round' or 'floor', got {quantization!r}")
    labels = labels or [str(p) if isinstance(p, (str, os.PathLike)) else f"images[{k}]"
                        for k, p in enumerate(images)]
    light_rows = light_rows or [f"lights[{k}]" for k in range(K)]
    if (lights is None) == (sphere is None):
        raise InputError("give the light directions (lights=) or a mirror sphere to calibrate "
                         "them from (sphere=), exactly one of the two")
    if K < 3:
        raise InputError(f"only {K} photo(s); photometric stereo needs at least 3 under lights "
                         "from different directions")
    directions = None
    if lights is not None:
        directions = _rows("lights", lights, K, light_rows)
        check_lights(directions, light_rows)
    inten = np.ones((K, 3)) if intensities is None else _rows("intensities", intensities, K,
                                                              light_rows)
    m = _as_mask(mask)
    calibrator = None
    if sphere is not None:
        calibrator = SphereCalibrator(sphere, labels)
    if shaded is not None and not (isinstance(shaded, (int, np.integer)) and 0 <= shaded < K):
        raise InputError(f"shaded must be a photo index in [0, {K - 1}], got {shaded!r}")
    shaded_index = shaded
    if shaded_index is None and directions is not None:
        shaded_index = int(np.argmax(directions[:, 2]))
    return _Request(images, K, labels, light_rows, directions, inten, m, calibrator, shaded_index)


def _without_sphere(m, sphere, first_image, colorspace, max_pixels, first_label):
    """The mask without the mirror sphere's disk (every pixel of the first photo without a mask)."""
    if m is None:
        first = decode_photo(first_image, colorspace=colorspace, max_pixels=max_pixels,
                             label=first_label)[0]
        m = np.ones(first.shape[:2], bool)
    yy, xx = np.mgrid[:m.shape[0], :m.shape[1]]
    disk = (xx - sphere.cx) ** 2 + (yy - sphere.cy) ** 2 <= (1.05 * sphere.r + 1) ** 2
    return m & ~disk


@dataclass
class _Solved:
    """What the estimation read off the photo stack (before it is closed)."""

    est: dict  # estimate_robust / estimate_ls: per masked pixel
    cond: float  # the light set's condition number
    opts: RobustOptions
    shaded_img: np.ndarray
    shaded_sat: np.ndarray
    bad: np.ndarray  # (P, K) observation classes
    encoding: object
    mask_in: np.ndarray
    t_est: float


def _solve(stack, req, method, options, progress, colorspace, max_pixels):
    """Normals and albedo of the stack's pixels, and the shaded picture (the photo most frontal
    unless chosen); the sphere's lights into ``req`` first."""
    if req.calibrator is not None:
        req.directions = req.calibrator.directions
        req.light_rows = [f"{lbl} (mirror sphere)" for lbl in req.labels]
    directions = req.directions
    cond = check_lights(directions, req.light_rows)
    if progress:
        progress(f"estimating normals and albedo ({method}) on {stack.bad.shape[0]:,} pixels")
    opts = options or RobustOptions()
    est = (estimate_robust(stack, directions, opts, progress) if method == "robust"
           else estimate_ls(stack, directions))
    t_est = time.perf_counter()
    if req.shaded_index is None:
        req.shaded_index = int(np.argmax(directions[:, 2]))
    if stack.shaded is not None:
        shaded_img, shaded_sat = stack.shaded, stack.shaded_saturated
    else:
        k = req.shaded_index
        shaded_img, shaded_sat, _, _ = decode_photo(req.images[k], colorspace=colorspace,
                                                    max_pixels=max_pixels, label=req.labels[k])
    return _Solved(est, cond, opts, shaded_img, shaded_sat, np.asarray(stack.bad), stack.encoding,
                   stack.mask, t_est)


@dataclass
class _Maps:
    """The per-pixel results on the picture's grid."""

    final_mask: np.ndarray  # (H, W) the solved pixels
    normals: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    outlier_map: np.ndarray
    solved: np.ndarray  # (P,) of the masked pixels
    counts: np.ndarray  # (P, 4) inliers, shadowed, saturated, bright outliers
    outliers: np.ndarray  # (P,)


def _maps(solve, K, labels):
    """The masked pixels' estimates put on the picture's grid; InputError when none is solved."""
    est, mask_in = solve.est, solve.mask_in
    H, W = mask_in.shape
    solved = np.linalg.norm(est["normals"], axis=1) > 0.5
    if solved.size and not solved.any():
        raise InputError(_nothing_solved(solve.bad, labels))
    rows, cols = np.nonzero(mask_in)
    final_mask = np.zeros((H, W), bool)
    final_mask[rows[solved], cols[solved]] = True
    normals = np.zeros((H, W, 3), np.float32)
    albedo = np.zeros((H, W, 3), np.float32)
    normals[rows, cols] = est["normals"]
    albedo[rows, cols] = np.clip(est["albedo"], 0.0, None)
    normals[~final_mask] = 0.0
    albedo[~final_mask] = 0.0
    residual = np.full((H, W), np.nan, np.float32)
    residual[rows, cols] = est["residual"]
    counts = est["counts"].astype(np.int64)
    outliers = counts[:, 1] + counts[:, 2] + counts[:, 3]
    outlier_map = np.full((H, W), np.nan, np.float32)
    outlier_map[rows, cols] = outliers / K
    return _Maps(final_mask, normals, albedo, residual, outlier_map, solved, counts, outliers)


def _report(req, solve, maps, method, quantization, on_disk):
    """The capture's report (without its times and the sphere's entry)."""
    K, labels, directions = req.K, req.labels, req.directions
    H, W = solve.mask_in.shape
    solved, counts, outliers, bad = maps.solved, maps.counts, maps.outliers, solve.bad
    P = solved.size
    res_ok = solve.est["residual"][solved]
    res_ok = res_ok[np.isfinite(res_ok)]
    total = P * K
    return {
        "format": "rgbnwarp.capture.report", "version": 1,
        "photos": K, "width": W, "height": H,
        "mask_pixels": int(P), "solved_pixels": int(solved.sum()),
        "unsolved_pixels": int(P - solved.sum()),
        "method": method, "options": solve.opts.to_dict() if method == "robust" else {},
        "colorspace": solve.encoding.colorspace, "quantization": quantization,
        "lights": {"source": "mirror sphere" if req.calibrator is not None else "given",
                   "condition_number": float(solve.cond)},
        "observations": {
            "total": int(total),
            "inliers": int(counts[:, 0].sum()),
            "shadowed": int(counts[:, 1].sum()),
            "saturated": int(counts[:, 2].sum()),
            "bright_outliers": int(counts[:, 3].sum()),
            "outlier_fraction": float(outliers.sum() / total) if total else 0.0,
            "pixels_with_saturation": int((bad == _kernels.SATURATED).any(axis=1).sum()),
            "definition": "per observation (pixel x photo): inliers have final weight >= 0.5; "
                          "shadowed = zero code, darker than the kept rank band, or grazing/"
                          "negative residual; saturated = top code; bright = brighter than the "
                          "band or down-weighted positive residual",
        },
        "residual": {
            "definition": "per pixel: RMS of the inlier residual g - rho n.l over the pixel's grey "
                          "albedo rho (intensity-normalised grey values g)",
            "mean": float(res_ok.mean()) if res_ok.size else None,
            "median": float(np.median(res_ok)) if res_ok.size else None,
            "p95": float(np.percentile(res_ok, 95)) if res_ok.size else None,
            "max": float(res_ok.max()) if res_ok.size else None,
        },
        "per_pixel_outlier_fraction": {
            "mean": float((outliers / K).mean()) if P else None,
            "median": float(np.median(outliers / K)) if P else None,
            "p95": float(np.percentile(outliers / K, 95)) if P else None,
        },
        "integrability": integrability(maps.normals, maps.final_mask),
        "shaded_photo": {"index": int(req.shaded_index), "photo": labels[req.shaded_index],
                         "direction": [float(v) for v in directions[req.shaded_index]]},
        "stack_on_disk": bool(on_disk),
    }


# -- files ------------------------------------------------------------------------------

_PNG16_SRGB = buffers.ImageEncoding("uint16", "srgb", 3, ".png")


def _albedo_scale(albedo, mask, albedo_scale):
    if albedo_scale in (None, "none"):
        return 1.0
    if albedo_scale == "auto":
        vals = albedo[mask].max(axis=1) if mask.any() else np.zeros(1)
        top = float(np.percentile(vals, 99.9)) if vals.size else 0.0
        return 1.0 / top if top > 0 else 1.0
    try:
        s = float(albedo_scale)
    except (TypeError, ValueError):
        s = float("nan")
    if not (np.isfinite(s) and s > 0):
        raise InputError(f"albedo_scale must be 'auto', 'none' or a positive number, got "
                         f"{albedo_scale!r}")
    return s


#: Relative residual shown white-hot in the preview's residual panel.
PREVIEW_RESIDUAL_TOP = 0.1


def _preview(cap, scale):
    """shaded | albedo | normals | residual (0 black .. PREVIEW_RESIDUAL_TOP of the albedo
    white-hot), 8-bit display values in [0, 1]."""
    rgbn = cap.rgbn
    m = rgbn.mask
    shaded = buffers.linear_to_srgb(np.clip(rgbn.shaded, 0, 1))
    alb = buffers.linear_to_srgb(np.clip(rgbn.albedo * scale, 0, 1))
    nrm = np.where(m[:, :, None], (rgbn.normals + 1.0) * 0.5, 0.0)
    res = np.nan_to_num(cap.residual, nan=0.0)
    top = PREVIEW_RESIDUAL_TOP
    heat = cv2.applyColorMap(np.uint8(np.clip(res / top, 0, 1) * 255), cv2.COLORMAP_INFERNO)
    heat = heat[:, :, ::-1].astype(np.float32) / 255.0
    heat[~m] = 0.0
    panels = [shaded, alb, nrm.astype(np.float32), heat]
    gap = np.ones((m.shape[0], 4, 3), np.float32)
    row = np.concatenate([x for p in panels for x in (p, gap)][:-1], axis=1)
    h = row.shape[0]
    if h > 400:
        f = 400.0 / h
        row = cv2.resize(row, (int(round(row.shape[1] * f)), 400), interpolation=cv2.INTER_AREA)
    return row


def owned_files(names="rgbnwarp", stem=None):
    """Every name a capture with these file names may leave in its folder (:data:`OWNED_FILES`
    and the engine-style names of :func:`rgbnwarp.io.inputs.output_names`)."""
    return owned_names(OWNED_FILES, names, stem)


def write_capture(cap, out, *, float_arrays=False, albedo_scale="auto", progress=None,
                  normals_y="up", names="rgbnwarp", stem=None):
    """Write a :class:`Capture` as a folder ``rgbnwarp edit FOLDER`` and ``rgbnwarp warp`` open.

    Parameters
    ----------
    cap : Capture
    out : str or Path
        Output folder. Every file is written into a staging folder and moved in only
        when all succeeded (:func:`rgbnwarp._shared.atomic.publish_files`): an error leaves the
        folder as it was.
    float_arrays : bool
        Also write ``albedo.npy``, ``normals.npy``, ``shaded.npy`` (float32) and
        ``residual.npy``.
    albedo_scale : "auto", "none" or float
        Factor applied to the albedo in the files: ``"auto"`` maps the 99.9th
        percentile of its largest channel to 1, so the 16-bit PNG keeps its
        precision; the light intensities in ``lights.json`` are divided by it,
        so ``shaded ≈ albedo_file × intensity_file × max(n·l, 0)`` still holds.
    normals_y : {"up", "down"}
        y axis of the written normal maps (``"down"``: DirectX), recorded in the report
        (``"normals_y"``), which ``rgbnwarp warp/edit FOLDER`` follow.
    names, stem : str
        File names of the four buffers (:func:`rgbnwarp.io.inputs.output_names`).

    Returns
    -------
    dict
        File name -> Path written.

    Notes
    -----
    ``albedo.png`` and ``shaded.png`` are 16-bit sRGB (the encoding every
    command reads by default), ``normals.png`` stores ``(n + 1) / 2`` in 16 bits,
    ``mask.png`` 0/255.
    """
    out = Path(out)
    buffers.colour._check_normals_y(normals_y)
    n = output_names(names, stem)
    rgbn = cap.rgbn
    scale = _albedo_scale(rgbn.albedo, rgbn.mask, albedo_scale)
    albedo = rgbn.albedo * np.float32(scale)
    files = {
        f"{n['albedo']}.png": lambda p: buffers.write_image(p, albedo, _PNG16_SRGB),
        f"{n['normals']}.png": lambda p: buffers.write_normals(p, rgbn.normals, normals_y=normals_y),
        f"{n['shaded']}.png": lambda p: buffers.write_image(p, rgbn.shaded, _PNG16_SRGB),
        f"{n['mask']}.png": lambda p: buffers.write_mask(p, rgbn.mask),
        "preview.png": lambda p: buffers.write_image(
            p, _preview(cap, scale), buffers.ImageEncoding("uint8", "linear", 3, ".png")),
    }
    if float_arrays:
        files.update({
            f"{n['albedo']}.npy": lambda p: buffers.write_image(p, albedo),
            f"{n['normals']}.npy": lambda p: buffers.write_normals(p, rgbn.normals,
                                                                    normals_y=normals_y),
            f"{n['shaded']}.npy": lambda p: buffers.write_image(p, rgbn.shaded),
            "residual.npy": lambda p: buffers.write_mask(p, cap.residual),
        })
    lights = {
        "format": "rgbnwarp.lights", "version": 1,
        "frame": "x right, y up, z toward the viewer; directions from the surface to the light",
        "albedo_scale": scale,
        "note": "shaded photo k ~ albedo.png * intensity_k * max(n . direction_k, 0) "
                "(linear, per channel)",
        "lights": [{"photo": lbl, "direction": [float(v) for v in d],
                    "intensity": [float(v) / scale for v in i]}
                   for lbl, d, i in zip(cap.labels, cap.directions, cap.intensities)],
    }
    report = dict(cap.report, albedo_scale=scale, normals_y=normals_y, names=names,
                  files=sorted([*files, "lights.json", "report.json"]))
    files["lights.json"] = lambda p: p.write_text(json.dumps(lights, indent=2) + "\n")
    files["report.json"] = lambda p: p.write_text(json.dumps(report, indent=2) + "\n")
    # staged and moved in all together, as every command's outputs (rgbnwarp._shared.atomic)
    written = publish_files(out, files, owned_files(names, stem), label="out=")
    if progress:
        progress(f"wrote {len(written)} files to {out}")
    return written


def default_stem(inputs, shaded_name=None):
    """The common file name of engine-style outputs: one input folder's or manifest's name,
    else the shaded photo's (its file stem), else ``"capture"``."""
    if len(inputs) == 1 and (Path(inputs[0]).is_dir() or Path(inputs[0]).suffix.lower()
                             in (".json", ".csv")):
        return Path(inputs[0]).resolve().stem
    return Path(shaded_name).stem if shaded_name else "capture"


def capture_files(inputs, out, *, lights=None, intensities=None, mask=None, colorspace=None,
                  quantization="round", method="robust", options=None, shaded=None, sphere=None,
                  sphere_mask=None, float_arrays=False, albedo_scale="auto", max_pixels=None,
                  memory_limit=DEFAULT_MEMORY_LIMIT, progress=None, normals_y="up",
                  names="rgbnwarp", stem=None):
    """Photometric stereo from files to an output folder (what ``rgbnwarp capture`` runs).

    Parameters
    ----------
    inputs : list of str or Path
        A DiLiGenT-layout folder, a manifest, a folder of photos, or photo files
        (see :func:`rgbnwarp.capture.inputs.resolve_inputs`).
    out : str or Path
        Output folder (see :func:`write_capture`).
    lights, intensities, mask : str or Path, optional
        Light-direction file, light-intensity file, object mask.
    colorspace : {"srgb", "linear", None}
        None: linear for a DiLiGenT folder, the manifest's choice, else sRGB.
    shaded : str or int, optional
        The photo to use as the shaded picture: its file name or 1-based number.
    sphere : SphereCircle, optional
    sphere_mask : str or Path, optional
        Mask of the mirror sphere (its circle is measured from it).
    normals_y, names, stem :
        The written normal maps' y axis and the buffers' file names (:func:`write_capture`);
        ``stem`` defaults to the input folder's or manifest's name, else the shaded photo's.
    Other parameters as in :func:`photometric_stereo` and :func:`write_capture`.

    Returns
    -------
    (Capture, dict of written paths)

    Everything is read and checked before the first file is written: a bad
    input leaves no output.
    """
    if sphere is not None and sphere_mask is not None:
        raise InputError("give the sphere's circle or its mask, not both")
    if sphere_mask is not None:
        sphere = circle_from_mask(buffers.read_mask(sphere_mask), label=str(sphere_mask))
    ci = resolve_inputs(inputs, lights=lights, intensities=intensities, mask=mask,
                        calibrate=sphere is not None)
    space = colorspace or ci.colorspace
    photo_names = [p.name for p in ci.photos]
    shaded_index = None
    if shaded is not None:
        text = str(shaded)
        if text in photo_names:
            shaded_index = photo_names.index(text)
        elif text.isdigit() and 1 <= int(text) <= len(photo_names):
            shaded_index = int(text) - 1
        else:
            raise InputError(f"shaded photo {text!r}: not one of the {len(photo_names)} photos (give its "
                             "file name or its number, 1 to the count)")
    m = None
    if ci.mask is not None:
        m = buffers.read_mask(ci.mask, max_pixels=max_pixels)
    out = Path(out)
    for p in ci.photos:
        if out.exists() and p.resolve().parent == out.resolve():
            raise InputError(f"{out}: holds the input photos; write the capture to another folder")
    # before the work: an existing folder may hold only an earlier capture's files, none an input
    if names != "rgbnwarp" and stem is None:
        stem = default_stem(inputs, photo_names[shaded_index] if shaded_index is not None else None)
    owned = owned_files(names, stem)
    protect = [*ci.photos, *(x for x in (ci.mask, lights, intensities, sphere_mask) if x)]
    check_output_folder(out, owned, protect=protect, label="out=")
    cap = photometric_stereo([str(p) for p in ci.photos], ci.directions, ci.intensities, m,
                             method=method, options=options, shaded=shaded_index,
                             colorspace=space, quantization=quantization, sphere=sphere,
                             labels=photo_names, light_rows=ci.rows, memory_limit=memory_limit,
                             max_pixels=max_pixels, progress=progress)
    cap.report["inputs"] = {"source": ci.source, "mask": str(ci.mask) if ci.mask else None,
                            "colorspace": space or "srgb"}
    written = write_capture(cap, out, float_arrays=float_arrays, albedo_scale=albedo_scale,
                            progress=None, normals_y=normals_y, names=names, stem=stem)
    return cap, written
