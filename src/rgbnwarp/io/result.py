"""A warp's outputs into a folder, all or nothing (:func:`save_result`)."""

from __future__ import annotations

from dataclasses import field
import numpy as np
from ..errors import InputError
# (imports of the other parts of the former module)
from ..warp.result import WarpResult, WindowedResult
import json
import os
from ._codec import _LOCK
from .. import io as B
from .._shared import atomic as _atomic
from .._shared.atomic import atomic_write_text


OUTPUT_NAMES = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                "uncovered")


#: Names that earlier versions wrote and this one does not (the seam mask was ``alpha``):
#: a folder an earlier version wrote is still this writer's to replace, whole.
LEGACY_NAMES = frozenset(["alpha.png", "alpha.npy"])

#: Every file name :func:`save_result` may write (without ``extra``; ``layers.ora`` is the
#: OpenRaster file ``--layers`` and ``batch --layers`` add), and :data:`LEGACY_NAMES`; an
#: output folder holding anything else is somebody else's and is refused rather than replaced.
OUTPUT_NAMES = frozenset(
    [f"{n}.png" for n in ("result", "color_warp", "seam", "uncovered", "warped_albedo",
                          "warped_normals", "residue")]
    + [f"{n}.npy" for n in ("result", "color_warp", "seam", "uncovered", "warped_albedo",
                            "warped_normals", "residue", "coverage")]
    + ["report.json", "layers.ora"]) | LEGACY_NAMES


def _windowed_bands(res, name, encode):
    """``bands(r0, r1)``: the stored codes of rows r0:r1 of a WindowedResult's field, made
    from the input's picture outside the box (computed band by band where it is not stored)
    and the box's values, for :func:`rgbnwarp.io.write_png_bands`: no full-size array."""
    outside, box, window = res.parts(name)
    bx0, by0, bx1, by1 = box
    w = res._state.shape[1]

    def bands(r0, r1):
        if outside is None:
            probe = encode(window[:1, :1])
            codes = np.zeros((r1 - r0, w) + probe.shape[2:], probe.dtype)
        elif callable(outside):
            codes = encode(outside(r0, r1))
        else:
            codes = encode(outside[r0:r1])
        y0, y1 = max(r0, by0), min(r1, by1)
        if y0 < y1:
            codes[y0 - r0:y1 - r0, bx0:bx1] = encode(window[y0 - by0:y1 - by0])
        return codes

    return bands


#: The outputs that carry the picture's alpha as a fourth channel (RGBA files) when it has one.
RGBA_OUTPUTS = ("result", "color_warp", "warped_albedo")


def _with_alpha(res, name, encode):
    """``bands(r0, r1)`` of an RGBA output: rows of field ``name`` (straight) with the warped
    alpha beside them, encoded together (the alpha stored linear); from the full arrays, or
    from a WindowedResult's input and box without a picture-sized array."""
    def rows(field, r0, r1):
        if not (isinstance(res, WindowedResult) and res._state is not None and res.pending(field)):
            return np.asarray(getattr(res, field))[r0:r1]
        outside, (bx0, by0, bx1, by1), window = res.parts(field)
        vals = np.array(outside(r0, r1) if callable(outside) else outside[r0:r1], np.float32)
        y0, y1 = max(r0, by0), min(r1, by1)
        if y0 < y1:
            vals[y0 - r0:y1 - r0, bx0:bx1] = window[y0 - by0:y1 - by0]
        return vals

    def bands(r0, r1):
        return encode(np.concatenate([rows(name, r0, r1), rows("opacity", r0, r1)[:, :, None]],
                                     axis=2))
    return bands


def _locked(lock, fn, path):
    with lock:
        return fn(path)


def save_result(res: WarpResult, out, *, float_arrays=False, normals_y="up", extra=None,
                protect=(), png_compression=None, threads=None, label="out="):
    """Write a WarpResult's pictures and ``report.json`` into the folder ``out``.

    All files are first written into a staging folder, which takes the folder's place
    only when every one of them succeeded (:func:`rgbnwarp._shared.atomic.publish_files`: one
    directory operation, so an error or a kill leaves the earlier outputs or the new ones,
    never a mix); the folder then holds exactly this run's files. A folder that holds anything else
    (files not in :data:`OUTPUT_NAMES` or ``extra``, or one of ``protect``) is
    refused before anything is written.

    Parameters
    ----------
    res : WarpResult
    out : str or Path
        Output folder (created when missing).
    float_arrays : bool
        Also write float32 ``.npy`` arrays of every output.
    normals_y : {"up", "down"}
        Frame of the written normal maps, ``warped_normals.png`` and ``.npy`` (``"down"``:
        DirectX); give the input's, so that the output follows its convention.
    extra : dict, optional
        ``{file name: callable(path)}`` for more files to write the same way
        (the demo's picture, for example).
    protect : sequence of paths
        The run's inputs: refused if the folder's files are one of them (hard
        links included), since replacing them would lose the input.
    png_compression : int, optional
        PNG zlib level, 0 (fastest) to 9 (smallest); default OpenCV's speed
        setting (level 1).
    threads : int, optional
        Files written at the same time (default: one per core, at most 4).
    label : str
        How the folder is named in messages (``out=``; ``frame folder`` in a batch).

    Returns
    -------
    dict
        ``{name: Path}`` of every file written.

    Notes
    -----
    ``result``, ``color_warp`` and ``warped_albedo`` use the shaded input's
    encoding and bit depth (float inputs give 16-bit sRGB PNGs);
    ``warped_normals`` is a 16-bit ``(n + 1) / 2`` map (black = unknown);
    ``residue.png`` stores ``0.5 + R`` as 16-bit linear; ``seam`` and
    ``uncovered`` are 8-bit masks. A picture with an alpha channel (``res.opacity``) gives
    RGBA ``result``, ``color_warp`` and ``warped_albedo`` files, PNG and ``.npy``
    (straight colour, the alpha stored linear; docs/rgba.md).

    A :class:`WindowedResult`'s PNGs are written a band of rows at a time
    (:func:`rgbnwarp.io.write_png_bands`) from the input's picture and the box's
    values, so writing holds no picture-sized array; the codes are those of the full
    arrays, to the bit.
    """
    B.png_params(png_compression)  # refused before anything is written
    jobs = _png_jobs(res, normals_y, png_compression)
    if float_arrays:
        jobs.update(_array_jobs(res, normals_y))

    for name, fn in (extra or {}).items():
        # a caller's job may run compiled kernels too: one at a time (see rgbnwarp.io._codec)
        jobs[name] = (lambda f: lambda p: _locked(_LOCK, f, p))(fn)
    jobs["report.json"] = lambda p: atomic_write_text(p, json.dumps(res.report, indent=2) + "\n")
    if threads is None:
        threads = min(4, os.cpu_count() or 1)
    return _atomic.publish_files(out, jobs, OUTPUT_NAMES | set(jobs), protect=protect,
                                 threads=threads, label=label)


def _is_rgba(res):
    windowed = isinstance(res, WindowedResult) and res._state is not None
    return res.opacity is not None if not windowed else res._state.opacity is not None


def _png_jobs(res, normals_y, png_compression):
    """``{file name: job(path)}`` of the result's PNGs, each written a band of rows at a time
    (:func:`rgbnwarp.io.write_png_bands`) from the full arrays or, for a WindowedResult's fields
    still held as input + box, from the input's codes with the box's pasted in: the same bytes
    either way, no picture-sized copy."""
    enc = res.encoding
    png = B.ImageEncoding(enc.dtype, enc.colorspace, 3, ".png") if not enc.is_float else enc
    z = {} if png_compression is None else {"png_compression": png_compression}
    res_enc = B.ImageEncoding("uint16", "linear", 3, ".png")
    windowed = isinstance(res, WindowedResult) and res._state is not None
    has_buffers = res._state.relit if windowed else res.warped_albedo is not None
    codes = {"result": lambda p, a: B.image_codes(p, a, png),
             "color_warp": lambda p, a: B.image_codes(p, a, png),
             "seam": lambda p, a: B.mask_codes(a),
             "uncovered": lambda p, a: B.mask_codes(a)}
    if has_buffers:
        codes.update(warped_albedo=lambda p, a: B.image_codes(p, a, png),
                     warped_normals=lambda p, a: B.normal_codes(p, a, normals_y=normals_y),
                     residue=lambda p, a: B.image_codes(p, 0.5 + a, res_enc))
    rgba = _is_rgba(res)

    def png_job(name, encode):
        def job(path):
            if rgba and name in RGBA_OUTPUTS:
                shape = res._state.shape if windowed else np.shape(res.opacity)
                bands = _with_alpha(res, name, lambda a: encode(path, a))
            elif windowed and res.pending(name):
                shape = res._state.shape
                bands = _windowed_bands(res, name, lambda a: encode(path, a))
            else:
                arr = np.asarray(getattr(res, name))
                want = 2 if name in ("seam", "uncovered") else 3
                if arr.ndim != want or (want == 3 and arr.shape[2] != 3):
                    raise InputError(f"{name}: expected an array of shape (H, W{', 3' * (want == 3)}), "
                                     f"got {arr.shape}")
                shape = arr.shape[:2]
                bands = (lambda a: lambda r0, r1: encode(path, a[r0:r1]))(arr)
            B.write_png_bands(path, shape, bands, **z)
        return job

    return {f"{name}.png": png_job(name, fn) for name, fn in codes.items()}


def _array_jobs(res, normals_y):
    """``{file name: job(path)}`` of the float32 ``.npy`` arrays (straight RGBA where the PNGs
    are; the normals in the input's frame, like ``warped_normals.png``)."""
    arrays = {"result": res.result, "color_warp": res.color_warp,
              "seam": res.seam, "uncovered": res.uncovered.astype(np.float32)}
    if res.coverage is not None:  # the warped layers' coverage (the new outline's alpha)
        arrays["coverage"] = res.coverage
    if res.warped_albedo is not None:
        arrays.update(warped_albedo=res.warped_albedo, residue=res.residue,
                      warped_normals=res.warped_normals)
    if _is_rgba(res):
        for name in RGBA_OUTPUTS:
            if name in arrays:
                arrays[name] = np.concatenate([arrays[name], res.opacity[:, :, None]], axis=2)
    jobs = {f"{name}.npy": (lambda a: lambda p: B.write_image(p, np.asarray(a, np.float32)))(arr)
            for name, arr in arrays.items()}
    if "warped_normals" in arrays:
        jobs["warped_normals.npy"] = lambda p: B.write_normals(p, res.warped_normals, normals_y=normals_y)
    return jobs
