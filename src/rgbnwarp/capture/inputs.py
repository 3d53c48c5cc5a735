"""The inputs of a capture: which photos, under which lights, and the photos' pixels.

Three ways to name a capture (:func:`resolve_inputs`):

- a **DiLiGenT-layout folder**: ``filenames.txt`` (one photo name a line),
  ``light_directions.txt`` (``x y z`` a line, row k for line k),
  ``light_intensities.txt`` (``r g b`` a line, optional) and ``mask.png``
  (optional); names listed but missing are skipped with a warning (DiLiGenT
  subsets ship a few photos with the full light files);
- a **manifest**, JSON or CSV: one entry per photo with its file, light
  direction and (optional) intensity, paths relative to the manifest;
- **photos** (files, or a folder of pictures) with a light file giving one
  direction per photo in order.

Light files (:func:`read_light_rows`): plain text with 3 numbers a row
(spaces or commas, ``#`` comments), a JSON list of triples, or the
``lights.json`` that ``rgbnwarp capture`` writes (so calibrated lights can be
reused). Intensity files: 1 number (grey) or 3 (RGB) a row.

:func:`read_stack` then streams the photos one at a time into a float32
observation stack of the masked pixels only, divided by the light intensities.

Conventions
-----------
Light directions point from the surface to the light in the normal frame
(x right, y up, z toward the viewer); they are normalised on reading.
Colour is decoded to linear light (8/16-bit files are sRGB unless
``colorspace="linear"``; ``.npy``/``.exr`` are linear).
"""

from __future__ import annotations

import csv
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import io as buffers
from ..errors import ImageFileError, InputError, RGBNWarpWarning
from . import _kernels
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from .._shared.jsonsafe import JSONTextError, loads, read_text

__all__ = ["CaptureInputs", "resolve_inputs", "read_light_rows", "read_manifest",
           "PhotoStack", "read_stack", "DEFAULT_MEMORY_LIMIT"]

DEFAULT_MEMORY_LIMIT = 2 * 2**30
"""Largest in-memory observation stack (bytes); a larger one lives in a temporary file."""

_PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy")
# Pictures in a photo folder that are not photos (outputs, masks, ground truth).
_NOT_PHOTOS = ("mask", "normal", "albedo", "shaded", "preview")


@dataclass
class CaptureInputs:
    """The photos of a capture and what is known about their lights.

    Attributes
    ----------
    photos : list of Path
    directions : (K, 3) float64 array or None
        Unit light directions, row k for ``photos[k]``; None when the lights are
        to be calibrated (mirror sphere).
    intensities : (K, 3) float64 array or None
        Per-channel light intensities; None: all 1.
    mask : Path or None
    colorspace : {"srgb", "linear", None}
        From the manifest (None: decided by the caller).
    rows : list of str
        Where each photo's light came from (``"light_directions.txt row 3"``),
        for messages and ``lights.json``.
    source : str
        What named the capture (folder, manifest or photo list), for messages.
    """

    photos: list
    directions: np.ndarray | None
    intensities: np.ndarray | None = None
    mask: Path | None = None
    colorspace: str | None = None
    rows: list = field(default_factory=list)
    source: str = ""


# -- light files ------------------------------------------------------------------------


def _read_text(path, what):
    return read_text(path, what)


def _json(text, path):
    try:
        return loads(text)
    except JSONTextError as exc:
        raise InputError(f"{path}: {exc}") from None


def _numbers(text_rows, path, width, what):
    """Parse rows of numbers; error naming the file and row on a bad one."""
    out = []
    for lineno, line in text_rows:
        parts = [p for p in line.replace(",", " ").split() if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{path} row {lineno}: {line.strip()!r} is not {what} "
                             f"({' or '.join(map(str, width))} numbers)") from None
        if len(vals) not in width:
            raise InputError(f"{path} row {lineno}: has {len(vals)} numbers; expected "
                             f"{' or '.join(map(str, width))} ({what})")
        out.append((lineno, vals))
    return out


def read_light_rows(path, *, kind="directions"):
    """Read a light-direction or light-intensity file.

    Parameters
    ----------
    path : str or Path
        Text (3 numbers a row for directions; 1 or 3 for intensities), JSON list
        of rows, or a ``lights.json`` written by ``rgbnwarp capture``.
    kind : {"directions", "intensities"}

    Returns
    -------
    values : (K, 3) float64 array
        Directions normalised to unit length; intensities repeated to RGB.
    rows : list of str
        ``"FILE row N"`` for each row, for messages.

    Raises
    ------
    InputError
        Unreadable file, a row that is not numbers, NaN/inf, a zero direction,
        a negative or zero intensity (naming the row).
    """
    path = Path(path)
    text = _read_text(path, "light file")
    width = (3,) if kind == "directions" else (1, 3)
    what = "a light direction x y z" if kind == "directions" else "a light intensity"
    if path.suffix.lower() == ".json":
        data = _json(text, path)
        if isinstance(data, dict) and isinstance(data.get("lights"), list):
            key = "direction" if kind == "directions" else "intensity"
            try:
                data = [entry[key] if isinstance(entry, dict) else entry for entry in data["lights"]]
            except KeyError:
                raise InputError(f"{path}: an entry of 'lights' has no '{key}'") from None
        if not isinstance(data, list):
            raise InputError(f"{path}: expected a JSON list of rows (or a lights.json with 'lights')")
        rows = []
        for i, item in enumerate(data, start=1):
            item = [item] if isinstance(item, (int, float)) and not isinstance(item, bool) else item
            if not isinstance(item, list) or not all(isinstance(v, (int, float))
                                                     and not isinstance(v, bool) for v in item):
                raise InputError(f"{path} row {i}: {_short(item)} is not {what}")
            rows.append((i, " ".join(repr(float(v)) for v in item)))
    else:
        rows = []
        for i, line in enumerate(text.splitlines(), start=1):
            line = line.split("#", 1)[0]
            if line.strip():
                rows.append((i, line))
    parsed = _numbers(rows, path, width, what)
    if not parsed:
        raise InputError(f"{path}: holds no rows; expected one {what} per photo")
    labels = [f"{path.name} row {n}" for n, _ in parsed]
    values = np.array([v * 3 if len(v) == 1 else v for _, v in parsed], dtype=np.float64)
    return _check_rows(values, labels, kind), labels


def _check_rows(values, labels, kind):
    """Finite, non-zero directions (normalised) or positive intensities; error names the row."""
    bad = ~np.isfinite(values).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{labels[i]}: {_fmt(values[i])} is not finite; every light needs a "
                         "finite " + ("direction" if kind == "directions" else "intensity"))
    if kind == "directions":
        norm = np.linalg.norm(values, axis=1)
        if (norm < 1e-6).any():
            i = int(np.argmax(norm < 1e-6))
            raise InputError(f"{labels[i]}: direction {_fmt(values[i])} has zero length; give the "
                             "unit vector from the surface toward the light")
        return values / norm[:, None]
    if (values <= 0).any():
        i = int(np.argmax((values <= 0).any(axis=1)))
        raise InputError(f"{labels[i]}: intensity {_fmt(values[i])} must be positive in every "
                         "channel")
    return values


def _short(value):
    text = repr(value)
    return text if len(text) <= 80 else text[:60] + "..." + text[-10:]


def _fmt(row):
    return "(" + ", ".join(f"{v:g}" for v in row) + ")"


def _expect_rows(values, labels, path, count, what_photos):
    if values is not None and len(values) != count:
        raise InputError(f"{path}: has {len(values)} rows but there are {count} photos "
                         f"({what_photos}); give one row per photo, in the same order")


# -- manifests --------------------------------------------------------------------------


def read_manifest(path):
    """Read a capture manifest (JSON or CSV).

    Parameters
    ----------
    path : str or Path
        JSON: ``{"photos": [{"file": "a.png", "direction": [x, y, z],
        "intensity": 1.0 or [r, g, b]}, ...], "mask": "mask.png",
        "colorspace": "linear"}`` (or just the list of photos). CSV: a header
        row with ``file``, ``x``, ``y``, ``z`` and optionally ``intensity`` or
        ``r``, ``g``, ``b``. Paths are relative to the manifest's folder.

    Returns
    -------
    CaptureInputs
    """
    path = Path(path)
    base = path.parent
    suffix = path.suffix.lower()
    text = _read_text(path, "manifest")
    mask = colorspace = None
    entries = []
    if suffix == ".json":
        data = _json(text, path)
        if isinstance(data, dict):
            mask = data.get("mask")
            colorspace = data.get("colorspace")
            data = data.get("photos")
        if not isinstance(data, list):
            raise InputError(f"{path}: expected a list of photos, or an object with 'photos'")
        for i, item in enumerate(data, start=1):
            if not isinstance(item, dict) or "file" not in item:
                raise InputError(f"{path} photo {i}: expected an object with 'file' and 'direction'")
            entries.append((f"{path.name} photo {i}", item.get("file"), item.get("direction"),
                            item.get("intensity", 1.0)))
    elif suffix == ".csv":
        reader = csv.DictReader(text.splitlines())
        cols = {c.strip().lower(): c for c in (reader.fieldnames or [])}
        need = [c for c in ("file", "x", "y", "z") if c not in cols]
        if need:
            raise InputError(f"{path}: the header row lacks the column(s) {', '.join(need)}; "
                             "expected file,x,y,z[,intensity | ,r,g,b]")
        for i, row in enumerate(reader, start=2):
            def get(name, _row=row):
                return (_row.get(cols[name]) or "").strip() if name in cols else ""
            try:
                direction = [float(get(c)) for c in ("x", "y", "z")]
                if all(c in cols for c in "rgb"):
                    inten = [float(get(c)) for c in "rgb"]
                elif "intensity" in cols and get("intensity"):
                    inten = float(get("intensity"))
                else:
                    inten = 1.0
            except ValueError:
                raise InputError(f"{path} row {i}: the direction or intensity is not a number") from None
            entries.append((f"{path.name} row {i}", get("file"), direction, inten))
    else:
        raise InputError(f"{path}: a manifest must be .json or .csv")
    if not entries:
        raise InputError(f"{path}: lists no photos")
    photos, dirs, ints, labels = [], [], [], []
    for label, file, direction, inten in entries:
        if not file or not isinstance(file, str):
            raise InputError(f"{label}: has no 'file'")
        if (not isinstance(direction, list) or len(direction) != 3
                or not all(isinstance(v, (int, float)) for v in direction)):
            raise InputError(f"{label}: 'direction' must be 3 numbers [x, y, z], got {_short(direction)}")
        if isinstance(inten, (int, float)):
            inten = [inten] * 3
        if (not isinstance(inten, list) or len(inten) != 3
                or not all(isinstance(v, (int, float)) for v in inten)):
            raise InputError(f"{label}: 'intensity' must be a number or 3 numbers [r, g, b]")
        photos.append(base / file)
        dirs.append([float(v) for v in direction])
        ints.append([float(v) for v in inten])
        labels.append(label)
    directions = _check_rows(np.array(dirs), labels, "directions")
    intensities = _check_rows(np.array(ints), labels, "intensities")
    if colorspace not in (None, "srgb", "linear"):
        raise InputError(f"{path}: 'colorspace' must be 'srgb' or 'linear', got {colorspace!r}")
    return CaptureInputs(photos, directions, intensities, base / mask if mask else None,
                         colorspace, labels, str(path))


# -- resolving what the user named -------------------------------------------------------


def _photo_files(folder):
    found = sorted(p for p in Path(folder).iterdir()
                   if p.is_file() and p.suffix.lower() in _PHOTO_SUFFIXES
                   and not p.name.startswith(".")
                   and not any(p.stem.lower().startswith(s) for s in _NOT_PHOTOS))
    if not found:
        raise InputError(f"{folder}: holds no photos ({', '.join(_PHOTO_SUFFIXES)})")
    return found


def _photo_names(names_file):
    """The photo names of a DiLiGenT ``filenames.txt``, one a line."""
    names = []
    for i, line in enumerate(_read_text(names_file, "photo list").splitlines(), start=1):
        name = line.strip()
        if not name:
            continue
        if "\x00" in name or name in (".", ".."):
            raise InputError(f"{names_file} line {i}: {_short(name)} is not the name of a photo "
                             "in this folder")
        names.append(name)
    return names


def _diligent(folder, lights, intensities):
    folder = Path(folder)
    names_file = folder / "filenames.txt"
    names = _photo_names(names_file)
    if not names:
        raise InputError(f"{names_file}: lists no photos")
    dir_file = Path(lights) if lights else folder / "light_directions.txt"
    if not dir_file.is_file():
        raise InputError(f"{folder}: has filenames.txt but no light_directions.txt; give the "
                         "lights with lights=")
    directions, labels = read_light_rows(dir_file, kind="directions")
    _expect_rows(directions, labels, dir_file, len(names), f"{names_file.name} lists {len(names)}")
    int_file = Path(intensities) if intensities else folder / "light_intensities.txt"
    inten = None
    if int_file.is_file():
        inten, _ = read_light_rows(int_file, kind="intensities")
        _expect_rows(inten, None, int_file, len(names), f"{names_file.name} lists {len(names)}")
    elif intensities:
        raise InputError(f"{int_file}: no such intensity file; check the path")
    present = [i for i, n in enumerate(names) if (folder / n).is_file()]
    if len(present) < len(names):
        missing = [names[i] for i in range(len(names)) if i not in set(present)]
        warnings.warn(f"{folder}: {len(missing)} of the {len(names)} photos in filenames.txt are "
                      f"missing ({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}); "
                      f"using the {len(present)} present", RGBNWarpWarning, stacklevel=3)
    mask = folder / "mask.png"
    return CaptureInputs([folder / names[i] for i in present], directions[present],
                         None if inten is None else inten[present],
                         mask if mask.is_file() else None, "linear",
                         [labels[i] for i in present], str(folder))


def resolve_inputs(inputs, *, lights=None, intensities=None, mask=None, calibrate=False):
    """Turn what the user named into a :class:`CaptureInputs`.

    Parameters
    ----------
    inputs : list of str or Path
        One DiLiGenT-layout folder, one manifest (``.json``/``.csv``), one folder
        of photos, or photo files.
    lights : str or Path, optional
        Light-direction file (one row per photo, in order); required for plain
        photos unless ``calibrate``; overrides a DiLiGenT folder's own.
    intensities : str or Path, optional
        Light-intensity file (one row per photo).
    mask : str or Path, optional
        Object mask (overrides the folder's or manifest's).
    calibrate : bool
        The lights will be calibrated from a mirror sphere: ``lights`` must not
        be given.

    Returns
    -------
    CaptureInputs
        The DiLiGenT layout reports ``colorspace="linear"`` (its photos are raw
        camera values); others None unless the manifest says.
    """
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise InputError("no photos given: name a folder, a manifest, or the photo files")
    if calibrate and lights:
        raise InputError("give the light directions (lights=) or calibrate them from a mirror "
                         "sphere, not both")
    for p in inputs:
        if not p.exists():
            raise InputError(f"{p}: no such file or folder; check the path")
    first = inputs[0]
    if len(inputs) == 1 and first.is_dir() and (first / "filenames.txt").is_file():
        if calibrate:
            ci = _diligent_photos_only(first)
        else:
            ci = _diligent(first, lights, intensities)
    elif len(inputs) == 1 and first.is_file() and first.suffix.lower() in (".json", ".csv"):
        if lights:
            raise InputError(f"{first}: a manifest carries its own light directions; drop lights=")
        ci = read_manifest(first)
        if calibrate:
            ci.directions = None
    else:
        photos = []
        for p in inputs:
            if p.is_dir():
                if len(inputs) > 1:
                    raise InputError(f"{p}: is a folder; give either one folder or photo files")
                photos.extend(_photo_files(p))
            else:
                photos.append(p)
        label = str(first) if first.is_dir() else f"{len(photos)} photos"
        if not lights and not calibrate:
            raise InputError(f"{label}: no light directions; give a light file (lights=, one "
                             "x y z row per photo) or a mirror sphere to calibrate them from")
        directions, labels = (None, [f"photo {i + 1}" for i in range(len(photos))])
        if lights:
            directions, labels = read_light_rows(lights, kind="directions")
            _expect_rows(directions, labels, lights, len(photos), label)
        inten = None
        if intensities:
            inten, _ = read_light_rows(intensities, kind="intensities")
            _expect_rows(inten, None, intensities, len(photos), label)
        ci = CaptureInputs(photos, directions, inten, None, None, labels, label)
    if intensities and ci.intensities is None:
        inten, _ = read_light_rows(intensities, kind="intensities")
        _expect_rows(inten, None, intensities, len(ci.photos), ci.source)
        ci.intensities = inten
    if mask:
        ci.mask = Path(mask)
    if len(ci.photos) < 3:
        raise InputError(f"{ci.source}: has {len(ci.photos)} photo(s); photometric stereo needs "
                         "at least 3 under lights from different directions")
    return ci


def _diligent_photos_only(folder):
    names = _photo_names(folder / "filenames.txt")
    photos = [folder / n for n in names if (folder / n).is_file()]
    mask = folder / "mask.png"
    return CaptureInputs(photos, None, None, mask if mask.is_file() else None, "linear",
                         [f"{p.name}" for p in photos], str(folder))


# -- the photo stack --------------------------------------------------------------------


@dataclass
class PhotoStack:
    """The masked pixels of every photo, intensity-normalised, as one array.

    Attributes
    ----------
    obs : (P, K, 3) float32 array (possibly a disk-backed memory map)
        Linear value of masked pixel p in photo k, divided by the light intensity.
    bad : (P, K) uint8 array
        0 usable, 1 saturated, 2 dark (code 0 in a channel; see ``_kernels``).
    mask : (H, W) bool array
        The pixels in the stack (row-major order of ``np.nonzero``).
    shaded : (H, W, 3) float32 array
        The full photo chosen as the shaded picture (linear, not normalised).
    shaded_saturated : (H, W) bool array
    encoding : ImageEncoding
        The first photo's.
    on_disk : bool
        Whether ``obs`` is a temporary memory-mapped file.
    """

    obs: np.ndarray
    bad: np.ndarray
    mask: np.ndarray
    shaded: np.ndarray
    shaded_saturated: np.ndarray
    encoding: buffers.ImageEncoding
    on_disk: bool = False
    _tmp: object = None

    def close(self):
        """Drop the temporary file of a disk-backed stack."""
        if self._tmp is not None:
            self.obs = None
            self._tmp.cleanup()
            self._tmp = None


def _lut(kind, colorspace, quantization):
    top = buffers.CODE_TOP[kind]
    codes = np.arange(int(top) + 1, dtype=np.float64)
    if quantization == "floor":
        # the stored code is the floor of the true value (e.g. 16-bit data shifted to
        # 8 bits): the unbiased estimate is the middle of the code's interval
        codes[1:-1] += 0.5
    codes /= top
    return buffers.srgb_to_linear(codes) if colorspace == "srgb" else codes.astype(np.float32)


def _read_photo_raw(source, max_pixels=None, label=None):
    """A photo as stored: ((H, W, 3) codes or floats, kind, suffix); grey repeated, alpha dropped."""
    if isinstance(source, (str, os.PathLike)):
        raw, kind, suffix = buffers.read_raw(source, max_pixels)
        if kind == "bool":
            raise ImageFileError(f"{source}: is a bool array, not a photo")
    else:
        raw = np.asarray(source)
        if raw.ndim not in (2, 3) or not (raw.dtype.kind == "f" or raw.dtype in (np.uint8, np.uint16)):
            raise InputError(f"{label or 'image'}: expected an (H, W) or (H, W, 3) array of "
                             f"linear floats or uint8/uint16 codes, got {raw.dtype} {raw.shape}")
        suffix = ""
        if raw.dtype.kind == "f":
            kind, raw = "float32", raw.astype(np.float32, copy=False)
        else:
            kind = str(raw.dtype)
    if raw.ndim == 2:
        raw = raw[:, :, None]
    if raw.shape[2] == 4:
        raw = raw[:, :, :3]
    if raw.shape[2] == 1:
        raw = np.repeat(raw, 3, axis=2)
    if raw.shape[2] != 3:
        raise ImageFileError(f"{label or source}: has {raw.shape[2]} channels; photos must be "
                             "RGB or grey")
    if kind not in buffers.CODE_TOP and not np.isfinite(raw).all():
        raise ImageFileError(f"{label or source}: holds NaN or infinite values")
    return np.ascontiguousarray(raw), kind, suffix


def _decode_raw(raw, kind, colorspace, quantization):
    """(linear image, saturated, dark) of a stored photo."""
    if kind in buffers.CODE_TOP:
        top = buffers.CODE_TOP[kind]
        image = _lut(kind, colorspace or "srgb", quantization)[raw]
        return image, (raw >= top).any(axis=2), (raw == 0).any(axis=2)
    image = raw.astype(np.float32, copy=False)
    return image, (image >= 1.0).any(axis=2), (image <= 0.0).any(axis=2)


def decode_photo(source, *, colorspace=None, quantization="round", max_pixels=None, label=None):
    """One photo as (linear (H, W, 3) float32, saturated (H, W), dark (H, W), encoding).

    ``source`` is a path or an array: linear floats (saturated where >= 1, dark
    where 0 in a channel) or uint8/uint16 stored codes (decoded like a file).
    Grey photos are repeated to RGB; alpha is dropped.
    """
    raw, kind, suffix = _read_photo_raw(source, max_pixels, label)
    image, saturated, dark = _decode_raw(raw, kind, colorspace, quantization)
    space = (colorspace or "srgb") if kind in buffers.CODE_TOP else "linear"
    return image, saturated, dark, buffers.ImageEncoding(kind, space, 3, suffix)


def photo_size(source, max_pixels=None):
    """(H, W) from a file header (None when the format has none) or an array."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not os.path.lexists(path):
            raise ImageFileError(f"{path}: no such photo; check the path")
        # the header only (a FIFO, a damaged or short file, a bomb: refused before decoding)
        return buffers.check_headers({str(path): path}, max_pixels=max_pixels)
    arr = np.asarray(source)
    return tuple(arr.shape[:2]) if arr.ndim >= 2 else None


def read_stack(photos, intensities, mask, *, labels=None, colorspace=None, quantization="round",
               shaded_index=0, memory_limit=DEFAULT_MEMORY_LIMIT, max_pixels=None, progress=None,
               on_photo=None):
    """Stream the photos into a :class:`PhotoStack` (one decoded photo in memory at a time).

    Parameters
    ----------
    photos : sequence of paths or (H, W[, 3]) arrays (linear floats or uint8/uint16 codes)
    intensities : (K, 3) float array or None
    mask : (H, W) bool array or None
        None: every pixel (after the first photo fixes the size).
    labels : list of str, optional
        Names of the photos for messages (default: the paths, or ``images[k]``).
    colorspace, quantization : str
        How 8/16-bit codes decode (see :func:`decode_photo`).
    shaded_index : int
        Which photo to keep whole as the shaded picture.
    memory_limit : int
        Bytes; a larger stack is a memory-mapped temporary file (processed in
        pixel chunks by the estimator), so memory stays bounded.
    progress : callable(str), optional
    on_photo : callable(k, image, saturated), optional
        Called with every decoded photo (the mirror-sphere calibration reads
        its highlight there, so the photos are decoded once).

    Raises
    ------
    InputError
        Photos of different sizes, an all-black photo (inside the mask), a mask
        of another size or with no pixels.
    """
    K = len(photos)
    labels = labels or [str(p) if isinstance(p, (str, os.PathLike)) else f"images[{k}]"
                        for k, p in enumerate(photos)]
    # Sizes from the file headers first: a wrong-sized photo fails before any decoding.
    first_size = None
    for k, p in enumerate(photos):
        size = photo_size(p, max_pixels)
        if size is None:
            continue
        if first_size is None:
            first_size = (size, labels[k])
        elif size != first_size[0]:
            raise InputError(_size_message(labels[k], size, first_size))
    obs = bad = None
    tmp = None
    shaded = shaded_sat = None
    enc = None
    ref = None
    try:
        for k, (raw, kind, suffix) in enumerate(_prefetch(photos, max_pixels, labels)):
            if ref is None:
                ref = (raw.shape[:2], labels[k], kind)
                enc = buffers.ImageEncoding(kind, (colorspace or "srgb") if kind in buffers.CODE_TOP
                                            else "linear", 3, suffix)
                if mask is None:
                    mask = np.ones(raw.shape[:2], bool)
                mask = np.asarray(mask, dtype=bool)
                if mask.shape != raw.shape[:2]:
                    raise InputError(f"the mask is {mask.shape[1]}x{mask.shape[0]} but {labels[k]} "
                                     f"is {raw.shape[1]}x{raw.shape[0]}; they must be the same "
                                     "size")
                if not mask.any():
                    raise InputError("the mask holds no pixels (it is all black)")
                idx = np.flatnonzero(mask)
                P = idx.size
                nbytes = P * K * 3 * 4
                if nbytes > memory_limit:
                    tmp = tempfile.TemporaryDirectory(prefix="rgbnwarp-capture-")
                    obs = np.lib.format.open_memmap(Path(tmp.name) / "stack.npy", mode="w+",
                                                    dtype=np.float32, shape=(P, K, 3))
                    if progress:
                        progress(f"the photo stack ({nbytes / 2**30:.1f} GiB) is over the memory "
                                 f"limit ({memory_limit / 2**30:.1f} GiB): keeping it in a "
                                 f"temporary file in {tempfile.gettempdir()}")
                else:
                    obs = np.empty((P, K, 3), np.float32)
                bad = np.zeros((P, K), np.uint8)
                luts = {}
            elif raw.shape[:2] != ref[0]:
                raise InputError(_size_message(labels[k], raw.shape[:2], ref))
            inv = (np.ones(3) if intensities is None
                   else 1.0 / np.asarray(intensities[k], np.float64)).astype(np.float32)
            flat = raw.reshape(-1, 3)
            if kind in buffers.CODE_TOP:
                if kind not in luts:
                    luts[kind] = _lut(kind, colorspace or "srgb", quantization)
                lit = _kernels.gather_codes(flat, idx, luts[kind], int(buffers.CODE_TOP[kind]), inv, k,
                                            obs, bad)
            else:
                lit = _kernels.gather_floats(flat, idx, inv, k, obs, bad)
            if not lit:
                raise InputError(f"{labels[k]}: is all black inside the mask (every value is 0); "
                                 "remove the photo or retake it with a longer exposure")
            if k == shaded_index or on_photo is not None:
                image, sat, _ = _decode_raw(raw, kind, colorspace, quantization)
                if k == shaded_index:
                    shaded, shaded_sat = image, sat
                if on_photo is not None:
                    on_photo(k, image, sat)
            if progress and (k + 1) % 16 == 0 and k + 1 < K:
                progress(f"read {k + 1}/{K} photos")
    except BaseException:
        if tmp is not None:
            obs = None
            tmp.cleanup()
        raise
    return PhotoStack(obs, bad, mask, shaded, shaded_sat, enc, tmp is not None, tmp)


def _prefetch(photos, max_pixels, labels, depth=2):
    """Yield the photos as stored, decoding up to ``depth`` ahead in a background thread.

    PNG/JPEG decoding in OpenCV releases the GIL, so on two cores the next photo is
    decoded while this one is gathered into the stack; at most ``depth + 1``
    decoded photos exist at a time (memory stays bounded).
    """
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="rgbnwarp-decode") as pool:
        pending = deque()
        nxt = 0
        try:
            while nxt < len(photos) and len(pending) < depth:
                pending.append(pool.submit(_read_photo_raw, photos[nxt], max_pixels, labels[nxt]))
                nxt += 1
            while pending:
                item = pending.popleft().result()
                if nxt < len(photos):
                    pending.append(pool.submit(_read_photo_raw, photos[nxt], max_pixels, labels[nxt]))
                    nxt += 1
                yield item
        finally:
            for f in pending:
                f.cancel()


def _size_message(label, size, ref):
    (h, w), (rh, rw) = size, ref[0]
    return (f"{label}: is {w}x{h} but {ref[1]} is {rw}x{rh}; every photo of a capture must have "
            "the same size (same camera, same framing)")
