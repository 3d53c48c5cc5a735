"""Files of the single-photo normals stage: the curves file in, the RGBN folder out.

The output folder holds what ``rgbnwarp warp`` and ``rgbnwarp edit FOLDER``
read: ``shaded.png``, ``albedo.png``, ``normals.png`` (``(n + 1) / 2``, 16-bit),
``mask.png``, plus ``lighting.json`` (for ``warp --lighting``),
``inflated_normals.png`` (the silhouette's normals, before refinement),
``residue.png`` (what the model does not explain, shown as ``0.5 + R``) and
``report.json``.

The curves file (JSON)::

    {"format": "rgbnwarp.normals-curves", "version": 1,
     "curves": [{"kind": "ridge", "points": [[x, y], ...]},
                {"kind": "crease", "points": [[x, y], ...], "height": 0.7},
                {"kind": "height", "points": [[x, y], ...], "height": 40}]}

Conventions: points are pixel ``(x, y)`` = (column, row), y down.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import io as B
from .._shared.atomic import atomic_write_text, publish_files
from ..errors import InputError
from .estimate import CURVE_KINDS, Curve
from .._shared.box import mask_box
from .._shared.jsonsafe import JSONTextError, loads, read_text
from ..io.inputs import output_names, owned_names
from ..warp.memory import available_memory

__all__ = ["load_curves", "save_normals_result", "check_normals_memory", "CURVES_FORMAT",
           "OUTPUT_FILES", "OWNED_FILES", "owned_files"]

CURVES_FORMAT = "rgbnwarp.normals-curves"

#: Files :func:`save_normals_result` writes (PNG names; ``float_arrays`` adds .npy copies).
OUTPUT_FILES = ("shaded.png", "albedo.png", "normals.png", "mask.png", "inflated_normals.png",
                "residue.png", "lighting.json", "report.json")

#: Every file a normals run may leave in its folder (the ``.npy`` copies of ``float_arrays``);
#: a folder holding any other file is refused (it is replaced whole).
OWNED_FILES = frozenset(OUTPUT_FILES) | {"albedo.npy", "normals.npy", "residue.npy"}

def owned_files(names="rgbnwarp", stem=None):
    """Every name a normals run with these file names may leave in its folder (:data:`OWNED_FILES`
    and the engine-style names of :func:`rgbnwarp.io.inputs.output_names`)."""
    return owned_names(OWNED_FILES, names, stem)


# Peak memory of a normals run, measured with /usr/bin/time on rendered spheres (photos of
# 0.25 to 9 Mpx, boxes of 0.2 to 4 Mpx): the interpreter and kernels, the photo's decoded
# buffers (per photo pixel) and the inflation, lighting and refinement on the mask's box
# (per box pixel).
_BASE_BYTES = 260 << 20
_PHOTO_BYTES = 48
_BOX_BYTES = 300


def check_normals_memory(shape, mask, *, label="mask", available=None):
    """Refuse a normals run that will not fit in memory, before the photo is decoded.

    Parameters
    ----------
    shape : (H, W)
        The photo's size (from its header).
    mask : (H, W) bool array
        The object's silhouette (its bounding box sets the work).
    label : str
        How the mask is named in the message.
    available : int, optional
        Bytes available (default: :func:`rgbnwarp.warp.available_memory`).

    Returns
    -------
    int
        The estimate, in bytes.

    Raises
    ------
    InputError
        With the estimate, what is available, and how to make it fit.
    """
    box = mask_box(np.asarray(mask, bool))
    bw, bh = (box[2] - box[0], box[3] - box[1]) if box is not None else (0, 0)
    need = _BASE_BYTES + _PHOTO_BYTES * int(shape[0]) * int(shape[1]) + _BOX_BYTES * bh * bw
    free = available_memory() if available is None else available
    if free and need > free:
        scale = max(0.05, ((free - _BASE_BYTES) / max(need - _BASE_BYTES, 1)) ** 0.5)
        raise InputError(f"{label}: the object's box is {bw}x{bh} pixels in a {shape[1]}x{shape[0]} "
                         f"photo; estimating its normals needs about {need / 1e9:.1f} GB but "
                         f"{free / 1e9:.1f} GB are available: scale the photo and the mask down "
                         f"to about {100 * scale:.0f}% (or free memory)")
    return need


def _with_alpha(rgbn):
    """The shaded picture, straight RGBA when it has an alpha channel."""
    alpha = getattr(rgbn, "alpha", None)
    if alpha is None:
        return rgbn.shaded
    return np.concatenate([rgbn.shaded, np.asarray(alpha, np.float32)[:, :, None]], axis=2)


def load_curves(path):
    """Read a curves file (see the module docstring) into a list of :class:`Curve`.

    Raises
    ------
    InputError
        Unreadable file, wrong format or version, a bad curve (named by index).
    """
    text = read_text(path, "curves file")
    try:
        data = loads(text)
    except JSONTextError as exc:
        raise InputError(f"{path}: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != CURVES_FORMAT:
        raise InputError(f"{path}: is not a curves file (needs \"format\": \"{CURVES_FORMAT}\")")
    if data.get("version") != 1:
        raise InputError(f"{path}: curves file version {data.get('version')!r} is not supported (1 is)")
    items = data.get("curves")
    if not isinstance(items, list):
        raise InputError(f"{path}: \"curves\" must be a list of {{kind, points[, height]}} objects")
    out = []
    for index, item in enumerate(items):
        where = f"{path}: curves[{index}]"
        if not isinstance(item, dict):
            raise InputError(f"{where}: must be an object with kind and points")
        unknown = sorted(set(item) - {"kind", "points", "height"})
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; known: kind, points, height")
        if item.get("kind", "ridge") not in CURVE_KINDS:
            raise InputError(f"{where}.kind: must be one of {', '.join(CURVE_KINDS)}, got {item.get('kind')!r}")
        try:
            pts = np.asarray(item.get("points"), dtype=np.float64)
            out.append(Curve(points=pts, kind=item.get("kind", "ridge"), height=item.get("height")))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: {exc}") from None
    return out


def save_normals_result(result, folder, *, encoding=None, float_arrays=False, normals_y="up",
                        names="rgbnwarp", stem=None, protect=(), label="out="):
    """Write a :class:`NormalsResult` as an RGBN folder, all or nothing.

    A photo with an alpha channel (``result.rgbn.alpha``) gives an RGBA ``shaded.png`` (straight
    colour, linear alpha), so that a warp of the folder writes RGBA outputs (docs/rgba.md).

    The files are staged and the folder replaced in one step
    (:func:`rgbnwarp._shared.atomic.publish_files`): an error or a kill leaves the earlier
    folder or the new one. A folder holding files other than :data:`OWNED_FILES` (or this
    run's own names), or one of ``protect``, is refused before anything is written.

    Parameters
    ----------
    result : NormalsResult
    folder : str or Path
        Created if needed; an earlier normals run's folder is replaced whole.
    encoding : ImageEncoding, optional
        The photo's encoding (default: ``result.rgbn.encoding``). ``shaded.png`` and
        ``albedo.png`` are written sRGB-encoded whatever the photo's colour space, as
        ``rgbnwarp capture`` writes them, so that every command reads the folder without
        ``colorspace``: 8-bit for an 8-bit sRGB photo, 16-bit otherwise (a linear photo's
        codes read back exactly). ``report.json`` records the photo's encoding
        (``"photo_encoding"``).
    float_arrays : bool
        Also write float32 ``.npy`` copies of albedo, normals and residue.
    normals_y : {"up", "down"}
        ``"down"`` writes DirectX normal maps (``.png`` and ``.npy``); the report records it
        (``"normals_y"``), and ``rgbnwarp edit/warp FOLDER`` read the maps that way.
    names, stem : str
        File names of the four buffers (:func:`rgbnwarp.io.inputs.output_names`):
        ``"rgbnwarp"`` (default), or ``"stem_normal"`` / ``"stem_n"`` with ``stem``
        (``STEM.png``, ``STEM_albedo.png``, ``STEM_normal.png`` or ``STEM_n.png``,
        ``STEM_mask.png``).
    protect : sequence of paths
        The run's inputs (the photo, the mask, ...): never replaced.
    label : str
        How the folder is named in messages.

    Returns
    -------
    dict
        File name -> Path written.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: exists and is not a folder; give a folder for the outputs")
    enc = encoding or result.rgbn.encoding
    # always sRGB, as capture writes: every command opens the folder as it is (a linear photo's
    # 8-bit codes come back exactly from 16-bit sRGB; an 8-bit sRGB photo keeps its own codes)
    png = B.ImageEncoding("uint8" if (enc.dtype, enc.colorspace) == ("uint8", "srgb") else "uint16",
                          "srgb", 3, ".png")

    alpha = getattr(result.rgbn, "alpha", None)
    # a sprite's alpha goes on with its shaded picture: `warp FOLDER` gives RGBA out (docs/rgba.md)
    png_shaded = png if alpha is None else B.ImageEncoding(png.dtype, png.colorspace, 4, ".png")
    B.colour._check_normals_y(normals_y)
    n = output_names(names, stem)
    rgbn = result.rgbn
    report = dict(result.report, normals_y=normals_y, names=names, alpha=alpha is not None,
                  photo_encoding={"dtype": enc.dtype, "colorspace": enc.colorspace})
    jobs = {
        f"{n['shaded']}.png": lambda p: B.write_image(p, _with_alpha(rgbn), png_shaded),
        f"{n['albedo']}.png": lambda p: B.write_image(p, rgbn.albedo, png),
        f"{n['normals']}.png": lambda p: B.write_normals(p, rgbn.normals, normals_y=normals_y),
        f"{n['mask']}.png": lambda p: B.write_mask(p, rgbn.mask),
        "inflated_normals.png": lambda p: B.write_normals(p, result.inflated, normals_y=normals_y),
        "residue.png": lambda p: B.write_image(p, np.clip(result.residue + 0.5, 0.0, 1.0),
                                               B.ImageEncoding("uint8", "linear", 3, ".png")),
        "lighting.json": lambda p: result.lighting.save(p),
        "report.json": lambda p: atomic_write_text(p, json.dumps(report, indent=2) + "\n"),
    }
    if float_arrays:
        for name, arr in ((n["albedo"], rgbn.albedo), ("residue", result.residue)):
            jobs[f"{name}.npy"] = (lambda a: lambda p: B.write_image(p, np.asarray(a, np.float32)))(arr)
        # in the frame of the PNG map, so that both copies read back the same with one normals_y
        jobs[f"{n['normals']}.npy"] = lambda p: B.write_normals(p, rgbn.normals, normals_y=normals_y)
    return publish_files(folder, jobs, OWNED_FILES, protect=protect, label=label)
