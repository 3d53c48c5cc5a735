"""OpenRaster (``.ora``) files: a warp's layers out for painters, an RGBN image's layers in.

An OpenRaster file (https://www.openraster.org/, the baseline file layout and layer stack)
is a Zip archive holding

- ``mimetype`` first, stored uncompressed, the bytes ``image/openraster``;
- ``stack.xml``: the canvas size and the layer stack, **first child on top**;
- ``data/*.png``: one PNG per layer, at its offset (``x``, ``y``) on the canvas;
- ``mergedimage.png``: the visible layers composited (8-bit RGBA here);
- ``Thumbnails/thumbnail.png``: the same, at most 256 px on its longer side (8-bit).

:func:`save_layers` writes a :class:`~rgbnwarp.warp.WarpResult` as such a file (see
:func:`result_layers` for the stack), atomically, one band of rows at a time per layer.
:func:`layer_sources` reads the stack of a file made elsewhere (Krita, GIMP) and returns
one :class:`OraLayer` per raster layer: an input every reader of
:mod:`rgbnwarp.io` accepts where it accepts a path (``load_rgbn(albedo=layer, ...)``),
decoded like a PNG file of the same codes; :mod:`rgbnwarp.io.inputs` picks the layers named
albedo, normals, shaded and mask.

Conventions: every layer is written as an RGBA PNG with its own (straight, not
premultiplied) alpha, in the bit depth and colour encoding of the warp's input (float
inputs give 16-bit sRGB, as :func:`rgbnwarp.io.result.save_result` writes them); a layer read
back is placed on a transparent canvas of the file's size, and a fully transparent pixel
reads as zero (black colour, unknown normal, outside the mask).
"""

from __future__ import annotations

import os
import shutil
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import ImageFileError, InputError
from .._shared.limits import _check_pixels
import queue
import tempfile
import threading
import cv2
from ._formats import Header
from .colour import ImageEncoding
from .. import io as B
from .._shared.atomic import atomic_path
from ..warp.result import WindowedResult

__all__ = ["MIMETYPE", "THUMBNAIL_SIDE", "Layer", "OraImage", "StackLayer", "OraLayer",
           "write_ora", "read_stack", "layer_sources", "result_layers", "save_layers",
           "LAYER_NAMES"]

MIMETYPE = b"image/openraster"
THUMBNAIL_SIDE = 256
"""Longest side of ``Thumbnails/thumbnail.png`` (the specification's limit)."""

_MAX_STACK_BYTES = 4 << 20  # a stack.xml larger than this is not a layer list
_MAX_LAYERS = 4096
_BAND = 64  # rows per band when writing

#: Names of the layers :func:`result_layers` writes, top to bottom (``color_warp`` and
#: ``warped_normals`` only for a relit warp).
LAYER_NAMES = {"seam": "seam", "uncovered": "uncovered", "result": "result",
               "color_warp": "colour-only warp", "warped_normals": "warped normals",
               "original": "original"}


# -- writing -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layer:
    """One layer to write.

    Attributes
    ----------
    name : str
        The name editors show.
    rows : callable
        ``rows(r0, r1)`` returns rows r0:r1 of the layer as stored RGBA codes,
        ``(r1 - r0, W, 4)`` uint8 or uint16 (straight alpha), the same dtype for every
        call and every layer of a file.
    visible : bool
        ``visibility="visible"`` (else ``"hidden"``).
    selected : bool
        Marked ``selected="true"`` (Krita opens with that layer active).
    """

    name: str
    rows: object
    visible: bool = True
    selected: bool = False


def write_ora(path, shape, layers, *, png_compression=None):
    """Write layers as an OpenRaster file, atomically.

    Parameters
    ----------
    path : str or Path
        The ``.ora`` file (replaced only when the whole file is written).
    shape : (H, W)
        Canvas size; every layer covers the whole canvas (offset 0, 0).
    layers : sequence of Layer
        Top first, as in ``stack.xml``.
    png_compression : int, optional
        zlib level of the layer PNGs, 0-9 (default 1, fast); the PNG members are stored in
        the Zip uncompressed (they are deflated already), ``stack.xml`` deflated.

    Returns
    -------
    Path

    Notes
    -----
    ``mergedimage.png`` composites the visible layers bottom to top with ``svg:src-over``
    on their stored (encoded) values, as editors do, and is 8-bit RGBA;
    ``Thumbnails/thumbnail.png`` is it reduced by area averaging (premultiplied) to at
    most :data:`THUMBNAIL_SIDE` pixels on the longer side, never enlarged.
    """
    path = Path(path)
    if path.suffix.lower() != ".ora":
        raise InputError(f"layers={path}: an OpenRaster file's name ends in .ora; give e.g. "
                         f"{path.with_suffix('.ora').name}")
    h, w = int(shape[0]), int(shape[1])
    if not layers:
        raise InputError("layers: nothing to write (no layer)")
    params = B.png_params(png_compression)  # refused before anything is written
    level = 1 if not params else params[1]
    names = [f"data/{k:03d}.png" for k in range(len(layers))]

    with atomic_path(path) as tmp:
        try:
            with tempfile.TemporaryDirectory(prefix=f".{path.stem}.", suffix=".part",
                                             dir=tmp.parent) as parts, \
                    zipfile.ZipFile(tmp, "w") as zf:
                merged = _layer_pngs(Path(parts), h, w, layers, level)
                # the first member, uncompressed, no extra field (the specification's magic)
                info = zipfile.ZipInfo("mimetype", date_time=(2026, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_STORED
                zf.writestr(info, MIMETYPE)
                zf.writestr(_info("stack.xml", zipfile.ZIP_DEFLATED), _stack_xml(h, w, layers, names))
                for k, name in enumerate(names):
                    with open(Path(parts) / f"{k:03d}.png", "rb") as src, \
                            zf.open(_info(name, zipfile.ZIP_STORED), "w", force_zip64=True) as fh:
                        shutil.copyfileobj(src, fh, 1 << 20)
                with zf.open(_info("mergedimage.png", zipfile.ZIP_STORED), "w", force_zip64=True) as fh:
                    B.png._png_stream(fh, h, w, lambda r0, r1: merged[r0:r1], level, _BAND)
                thumb = _thumbnail(merged)
                with zf.open(_info("Thumbnails/thumbnail.png", zipfile.ZIP_STORED), "w") as fh:
                    B.png._png_stream(fh, thumb.shape[0], thumb.shape[1], lambda r0, r1: thumb[r0:r1],
                                  level, _BAND)
        except OSError as exc:
            raise ImageFileError(f"{path}: cannot write ({exc.strerror or exc}; the disk may be "
                                 "full, or the folder is not writable)") from None
    return path


def _info(name, compress_type):
    info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
    info.compress_type = compress_type
    info.external_attr = 0o644 << 16  # an ordinary file's mode for unzip tools
    return info


def _stack_xml(h, w, layers, names) -> bytes:
    lines = ["<?xml version='1.0' encoding='UTF-8'?>",
             f'<image version="0.0.5" w="{w}" h="{h}" xres="72" yres="72">',
             '  <stack composite-op="svg:src-over" opacity="1.0" visibility="visible" '
             'isolation="isolate">']
    for layer, src in zip(layers, names):
        selected = ' selected="true"' if layer.selected else ""
        lines.append(f'    <layer name={quoteattr(layer.name)} src="{src}" x="0" y="0" '
                     f'opacity="1.0" visibility="{"visible" if layer.visible else "hidden"}" '
                     f'composite-op="svg:src-over"{selected}/>')
    lines += ["  </stack>", "</image>", ""]
    return "\n".join(lines).encode("utf-8")


class _Stopped(Exception):
    """The band producer stopped early (its own error, or another layer's)."""


_STOP = object()


def _layer_pngs(folder, h, w, layers, level):
    """Write each layer's PNG into ``folder/NNN.png``, computing every band of every layer once,
    and return the 8-bit merged picture of the visible ones.

    The bands are made here, one after the other (the encoders are compiled and share the
    cores); each layer's PNG is deflated in a thread of its own (zlib releases the GIL), fed
    through a short queue, so memory stays a few bands per layer.
    """
    queues = [queue.Queue(maxsize=2) for _ in layers]
    errors = [None] * len(layers)

    def consume(k):
        def bands(r0, r1):
            item = queues[k].get()
            if item is _STOP:
                raise _Stopped
            return item

        try:
            with open(folder / f"{k:03d}.png", "wb") as fh:
                B.png._png_stream(fh, h, w, bands, level, _BAND)
        except _Stopped:
            return
        except BaseException as exc:  # noqa: BLE001 - raised by the caller below
            errors[k] = exc
            while queues[k].get() is not _STOP:  # keep the producer from blocking
                pass

    threads = [threading.Thread(target=consume, args=(k,), name=f"rgbnwarp-ora-{k}", daemon=True)
               for k in range(len(layers))]
    for t in threads:
        t.start()
    merged = np.zeros((h, w, 4), np.uint8)
    try:
        for r0 in range(0, h, _BAND):
            r1 = min(r0 + _BAND, h)
            codes = [np.asarray(layer.rows(r0, r1)) for layer in layers]
            for q, c in zip(queues, codes):
                q.put(c)
            merged[r0:r1] = _merge_band([c for c, ly in zip(codes, layers) if ly.visible], r1 - r0, w)
            if any(e is not None for e in errors):
                break
    finally:
        for q in queues:
            q.put(_STOP)
        for t in threads:
            t.join()
    for exc in errors:
        if exc is not None:
            raise exc
    return merged


def _merge_band(visible, n, w):
    """8-bit RGBA src-over composite of the visible layers' codes of one band (top first),
    straight alpha, on the stored (encoded) values as editors composite them."""
    colour = np.zeros((n, w, 3), np.float32)  # premultiplied
    alpha = np.zeros((n, w, 1), np.float32)
    for codes in reversed(visible):  # bottom to top
        top = np.float32(255.0 if codes.dtype == np.uint8 else 65535.0)
        a = codes[:, :, 3:4].astype(np.float32) / top
        colour = codes[:, :, :3].astype(np.float32) / top * a + colour * (1.0 - a)
        alpha = a + alpha * (1.0 - a)
    with np.errstate(invalid="ignore", divide="ignore"):
        straight = np.where(alpha > 0, colour / alpha, 0.0)
    out = np.empty((n, w, 4), np.uint8)
    out[:, :, :3] = np.rint(np.clip(straight, 0, 1) * 255)
    out[:, :, 3:] = np.rint(np.clip(alpha, 0, 1) * 255)
    return out


def _thumbnail(merged):
    h, w = merged.shape[:2]
    f = min(1.0, THUMBNAIL_SIDE / max(h, w))
    size = (max(1, round(w * f)), max(1, round(h * f)))
    if size == (w, h):
        return merged
    a = merged[:, :, 3:].astype(np.float32) / 255.0
    pre = np.concatenate([merged[:, :, :3].astype(np.float32) * a, a * 255.0], axis=2)
    small = cv2.resize(pre, size, interpolation=cv2.INTER_AREA)
    alpha = small[:, :, 3:] / 255.0
    with np.errstate(invalid="ignore", divide="ignore"):
        rgb = np.where(alpha > 0, small[:, :, :3] / alpha, 0.0)
    return np.rint(np.clip(np.concatenate([rgb, small[:, :, 3:]], axis=2), 0, 255)).astype(np.uint8)


# -- a warp's layers -----------------------------------------------------------------------


def _field_rows(res, name):
    """``rows(r0, r1)`` of a result's field (float or bool), without making a full copy of a
    :class:`~rgbnwarp.warp.WindowedResult`'s field that is still held as input + box."""
    if isinstance(res, WindowedResult) and res._state is not None and res.pending(name):
        outside, (x0, y0, x1, y1), window = res.parts(name)
        w = res._state.shape[1]

        def rows(r0, r1):
            if outside is None:
                base = np.zeros((r1 - r0, w) + window.shape[2:], window.dtype)
            elif callable(outside):
                base = np.array(outside(r0, r1))
            else:
                base = np.array(outside[r0:r1])  # a copy: the box is pasted into it
            ya, yb = max(r0, y0), min(r1, y1)
            if ya < yb:
                base[ya - r0:yb - r0, x0:x1] = window[ya - y0:yb - y0]
            return base

        return rows
    arr = np.asarray(getattr(res, name))
    return lambda r0, r1: arr[r0:r1]


def _with_alpha(codes, alpha):
    return np.concatenate([codes, alpha[:, :, None].astype(codes.dtype)], axis=2)


def result_layers(res, *, normals_y="up"):
    """The layers of a warp, top first: what :func:`save_layers` writes.

    ==================  ==========  ==========================================================
    layer               visibility  what
    ==================  ==========  ==========================================================
    seam                hidden      the seam mask: white, alpha = the mask (a selection)
    uncovered           hidden      Γ, what the object no longer covers: white, alpha = Γ
    result              visible     the relit result (selected: the active layer); a picture
                                    with an alpha channel keeps it on the colour layers
    colour-only warp    hidden      the colours warped without relighting (relit warps)
    warped normals      hidden      ``(n + 1) / 2``, transparent where unknown (relit warps)
    original            visible     the input picture, under the result
    ==================  ==========  ==========================================================

    Parameters
    ----------
    res : WarpResult
        With ``original`` (what :func:`rgbnwarp.warp.warp` returns).
    normals_y : {"up", "down"}
        Frame of the normals layer (``"down"``: DirectX), as of the input's map.

    Returns
    -------
    list of Layer
        Every layer in one bit depth: the input's (8 or 16 bits; float inputs 16).

    Notes
    -----
    The masks are white on transparent, the mask's value in the alpha channel, so one
    command turns each into a selection in Krita ("Select Opaque") and GIMP ("Alpha to
    Selection"), partial values included, and a shown mask tints only where it is.
    Conventions: colour layers keep the input's encoding (sRGB or linear codes, the
    same codes as ``result.png``); the normals layer is in the OpenGL frame unless
    ``normals_y="down"``.
    """
    if res.original is None:
        raise InputError("res: this WarpResult has no original picture (original=None); "
                         "the layers need it: use the result of rgbnwarp.warp.warp")
    B.colour._check_normals_y(normals_y)
    enc = res.encoding
    png = ImageEncoding(enc.dtype, enc.colorspace, 3, ".png") if not enc.is_float else enc
    depth = "uint8" if B.files._file_encoding(Path("layer.png"), png).dtype == "uint8" else "uint16"
    top = B.CODE_TOP[depth]
    dt = np.dtype(depth)
    where = Path("layer.png")

    def colour(name, src=None, src_alpha=None):
        rows = _field_rows(res, name) if src is None else (lambda r0, r1: src[r0:r1])
        # a picture with an alpha channel: the warped one on the warp's layers, the input's
        # on the original (straight colour, as OpenRaster stores it); else opaque
        if src is None and res.opacity is not None:
            alpha_rows = _field_rows(res, "opacity")
        elif src is not None and src_alpha is not None:
            alpha_rows = (lambda r0, r1: src_alpha[r0:r1])
        else:
            alpha_rows = None

        def coded(r0, r1):
            codes = B.image_codes(where, rows(r0, r1), png)
            if alpha_rows is None:
                return _with_alpha(codes, np.full(codes.shape[:2], top, dt))
            a = np.asarray(alpha_rows(r0, r1), dtype=np.float32)
            return _with_alpha(codes, np.rint(np.clip(a, 0, 1) * top).astype(dt))

        return coded

    def mask(name):
        rows = _field_rows(res, name)

        def coded(r0, r1):
            m = np.asarray(rows(r0, r1))
            a = (m.astype(dt) * dt.type(top) if m.dtype == np.bool_
                 else np.rint(np.clip(m.astype(np.float32), 0, 1) * top).astype(dt))
            return _with_alpha(np.full(m.shape[:2] + (3,), top, dt), a)

        return coded

    def normals():
        rows = _field_rows(res, "warped_normals")
        nenc = ImageEncoding(depth, "linear", 3, ".png")

        def coded(r0, r1):
            codes = B.normal_codes(where, rows(r0, r1), normals_y=normals_y, encoding=nenc)
            known = codes.any(axis=2)  # unknown normals are stored as zeros
            return _with_alpha(codes, known.astype(dt) * dt.type(top))

        return coded

    relit = res.warped_normals is not None
    layers = [Layer(LAYER_NAMES["seam"], mask("seam"), visible=False),
              Layer(LAYER_NAMES["uncovered"], mask("uncovered"), visible=False),
              Layer(LAYER_NAMES["result"], colour("result"), visible=True, selected=True)]
    if relit:
        layers += [Layer(LAYER_NAMES["color_warp"], colour("color_warp"), visible=False),
                   Layer(LAYER_NAMES["warped_normals"], normals(), visible=False)]
    original_alpha = getattr(res, "original_opacity", None)
    layers.append(Layer(LAYER_NAMES["original"],
                        colour(None, np.asarray(res.original),
                               None if original_alpha is None else np.asarray(original_alpha)),
                        visible=True))
    return layers


def save_layers(res, path, *, normals_y="up", png_compression=None):
    """Write a warp as an OpenRaster file (:func:`result_layers`), atomically.

    Parameters
    ----------
    res : WarpResult
    path : str or Path
        The ``.ora`` file.
    normals_y : {"up", "down"}
        Frame of the normals layer.
    png_compression : int, optional
        zlib level of the layer PNGs (0-9).

    Returns
    -------
    Path
    """
    layers = result_layers(res, normals_y=normals_y)
    return write_ora(path, np.asarray(res.original).shape[:2], layers,
                     png_compression=png_compression)


# -- reading -------------------------------------------------------------------------------


@dataclass(frozen=True)
class StackLayer:
    """A raster layer of a ``stack.xml``.

    Attributes
    ----------
    name : str
        Its ``name`` (the source file's stem when it has none).
    src : str
        Member of the archive (``data/...png``).
    x, y : int
        Offset on the canvas (parent stacks' offsets added).
    visible : bool
    index : int
        Position among the file's raster layers, top first.
    """

    name: str
    src: str
    x: int
    y: int
    visible: bool
    index: int


@dataclass(frozen=True)
class OraImage:
    """The canvas size and raster layers of an OpenRaster file (:func:`read_stack`)."""

    width: int
    height: int
    layers: tuple


def _open_zip(path):
    path = Path(path)
    if path.is_dir():
        raise ImageFileError(f"{path}: is a folder; give the .ora file")
    if not path.is_file():
        raise ImageFileError(f"{path}: no such file; check the path")
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ImageFileError(f"{path}: is not an OpenRaster file (not a readable Zip archive: "
                             f"{exc}); save it again from the editor as OpenRaster (.ora)") from None


def _member(zf, path, name, limit_bytes):
    try:
        info = zf.getinfo(name)
    except KeyError:
        raise ImageFileError(f"{path}: the archive has no {name}, which its stack.xml names; the "
                             "file is damaged: save it again") from None
    if info.file_size > limit_bytes:
        raise ImageFileError(f"{path}: {name} unpacks to {info.file_size:,} bytes, more than a "
                             f"picture within the pixel limit can need ({limit_bytes:,}); refused "
                             "(a guard against Zip bombs)")
    try:
        return zf.read(info)
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ImageFileError(f"{path}: {name} cannot be read ({exc}); the file is damaged: "
                             "save it again") from None


def read_stack(path, *, max_pixels=None):
    """The canvas size and the raster layers of an OpenRaster file.

    Parameters
    ----------
    path : str or Path
    max_pixels : int, optional
        Pixel limit of the canvas (see :mod:`rgbnwarp.io`).

    Returns
    -------
    OraImage
        Raster (PNG) layers in stack order, top first; nested stacks are walked (their
        offsets added), other elements (text, filters) skipped.

    Raises
    ------
    ImageFileError
        Not a Zip archive, a ``mimetype`` that is not OpenRaster's, a missing or
        malformed ``stack.xml``, a canvas over the pixel limit.
    """
    path = Path(path)
    with _open_zip(path) as zf:
        names = set(zf.namelist())
        if "mimetype" in names:
            kind = _member(zf, path, "mimetype", 1024).strip()
            if kind != MIMETYPE:
                raise ImageFileError(f"{path}: its mimetype says {kind[:60].decode('latin-1')!r}, "
                                     "not image/openraster: not an OpenRaster file")
        if "stack.xml" not in names:
            raise ImageFileError(f"{path}: has no stack.xml: not an OpenRaster file (save it again "
                                 "from the editor as OpenRaster)")
        xml = _member(zf, path, "stack.xml", _MAX_STACK_BYTES)
    if b"<!DOCTYPE" in xml or b"<!ENTITY" in xml:
        # entity declarations are the way to an XML bomb; OpenRaster has no use for them
        raise ImageFileError(f"{path}: its stack.xml declares a DOCTYPE or entities, which "
                             "OpenRaster does not use; refused")
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise ImageFileError(f"{path}: its stack.xml is not well-formed XML ({exc}); save the "
                             "file again") from None
    try:
        w, h = int(root.get("w", "")), int(root.get("h", ""))
    except ValueError:
        w = h = 0
    if root.tag != "image" or w <= 0 or h <= 0:
        raise ImageFileError(f"{path}: its stack.xml has no <image w=... h=...> with a positive "
                             "size; not an OpenRaster file")
    _check_pixels(path, h, w, B.max_pixels_limit(max_pixels))
    stack = root.find("stack")
    layers = []

    def offset(elem, name):
        try:
            return int(float(elem.get(name, "0")))
        except ValueError:
            raise ImageFileError(f"{path}: stack.xml has {name}={elem.get(name)!r}, not a number") from None

    def walk(elem, x0, y0):
        for child in elem:
            if len(layers) > _MAX_LAYERS:
                raise ImageFileError(f"{path}: more than {_MAX_LAYERS} layers; refused")
            if child.tag == "stack":
                walk(child, x0 + offset(child, "x"), y0 + offset(child, "y"))
            elif child.tag == "layer":
                src = child.get("src", "")
                if not src.lower().endswith(".png"):
                    continue  # vector (SVG) layers and others: not pictures of pixels
                name = child.get("name") or Path(src).stem
                layers.append(StackLayer(name, src, x0 + offset(child, "x"),
                                         y0 + offset(child, "y"),
                                         child.get("visibility", "visible") != "hidden",
                                         len(layers)))

    if stack is not None:
        walk(stack, offset(stack, "x"), offset(stack, "y"))
    return OraImage(w, h, tuple(layers))


class OraLayer(os.PathLike):
    """One raster layer of an OpenRaster file, as an input picture.

    The readers of :mod:`rgbnwarp.io` (``read_image``, ``read_normals``,
    ``read_mask``, ``load_rgbn``) take it where they take a path and decode its codes as
    they decode a PNG file's. As a path-like object (``os.fspath``) it stands for the
    ``.ora`` file that holds it, so checks on files (an output folder that would replace
    an input, the light cache's modification time) see that file; ``str()`` names the
    layer, ``art.ora[albedo]``, for messages.

    Parameters
    ----------
    ora : Path
        The ``.ora`` file.
    name : str
        The layer's name in it.
    index : int
        Its position among the raster layers, top first (:class:`StackLayer`).
    """

    __slots__ = ("ora", "name", "index")

    def __init__(self, ora, name, index):
        self.ora = Path(ora)
        self.name = str(name)
        self.index = int(index)

    def __fspath__(self):
        return os.fspath(self.ora)

    def __str__(self):
        return f"{self.ora}[{self.name}]"

    def __repr__(self):
        return f"OraLayer({str(self.ora)!r}, {self.name!r}, {self.index})"

    def __eq__(self, other):
        return isinstance(other, OraLayer) and (self.ora, self.name, self.index) == \
            (other.ora, other.name, other.index)

    def __hash__(self):
        return hash((self.ora, self.name, self.index))

    def __reduce__(self):  # frames of a batch travel to Dask workers
        return (OraLayer, (str(self.ora), self.name, self.index))

    def header(self, max_pixels=None):
        """What the file's ``stack.xml`` declares for this layer: a :class:`rgbnwarp.io._formats.Header`
        with the canvas size and four samples (RGBA), read without decoding any picture."""
        image = read_stack(self.ora, max_pixels=max_pixels)
        return Header(".png", image.height, image.width, 4, None, {})

    def read_stored(self, max_pixels=None):
        """The layer on the canvas as stored: ``(codes (H, W, 4) RGBA, dtype name, ".png")``.

        Outside the layer's own rectangle the canvas is transparent; a fully transparent
        pixel's colour is zero. What :func:`rgbnwarp.io.read_raw` returns for a file.
        """
        limit = B.max_pixels_limit(max_pixels)
        image = read_stack(self.ora, max_pixels=max_pixels)
        if not 0 <= self.index < len(image.layers) or image.layers[self.index].name != self.name:
            raise ImageFileError(f"{self}: the file no longer has this layer (was it saved "
                                 "again?); run the command again")
        layer = image.layers[self.index]
        with _open_zip(self.ora) as zf:
            # a PNG within the pixel limit: 8 bytes a pixel at most, plus the format's own
            data = _member(zf, self.ora, layer.src, 16 * limit + (1 << 20))
        if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
            raise ImageFileError(f"{self}: its data {layer.src} is not a PNG; save the file again")
        lw, lh = struct.unpack(">II", data[16:24])
        _check_pixels(self, lh, lw, limit)  # before decoding (decompression bombs)
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ImageFileError(f"{self}: its PNG {layer.src} cannot be decoded (damaged); save "
                                 "the file again")
        if raw.dtype not in (np.uint8, np.uint16):
            raise ImageFileError(f"{self}: pixel type {raw.dtype} is not supported")
        if raw.ndim == 2:
            raw = raw[:, :, None]
        top = B.CODE_TOP[str(raw.dtype)]
        if raw.shape[2] in (1, 2):  # grey (+ alpha)
            grey = np.repeat(raw[:, :, :1], 3, axis=2)
            alpha = raw[:, :, 1:2] if raw.shape[2] == 2 else np.full(raw.shape[:2] + (1,), top, raw.dtype)
            rgba = np.concatenate([grey, alpha], axis=2)
        elif raw.shape[2] == 3:
            rgba = np.concatenate([raw[:, :, ::-1], np.full(raw.shape[:2] + (1,), top, raw.dtype)], axis=2)
        else:
            rgba = raw[:, :, [2, 1, 0, 3]]
        canvas = np.zeros((image.height, image.width, 4), raw.dtype)
        x0, y0 = max(layer.x, 0), max(layer.y, 0)
        x1, y1 = min(layer.x + rgba.shape[1], image.width), min(layer.y + rgba.shape[0], image.height)
        if x0 < x1 and y0 < y1:
            canvas[y0:y1, x0:x1] = rgba[y0 - layer.y:y1 - layer.y, x0 - layer.x:x1 - layer.x]
        canvas[canvas[:, :, 3] == 0] = 0  # a transparent pixel has no colour
        return np.ascontiguousarray(canvas), str(raw.dtype), ".png"


def layer_sources(path, *, max_pixels=None):
    """Every raster layer of an OpenRaster file as an :class:`OraLayer`, top first.

    Parameters
    ----------
    path : str or Path
    max_pixels : int, optional

    Returns
    -------
    list of OraLayer
    """
    image = read_stack(path, max_pixels=max_pixels)
    return [OraLayer(Path(path), ly.name, ly.index) for ly in image.layers]
