"""Where a command's pictures come from: a folder or an OpenRaster file, found by name.

Every front end that takes an RGBN image (``rgbnwarp warp``, ``animate``, ``estimate-light``,
``edit``, the rows of a ``batch`` manifest) calls :func:`resolve_inputs`: given a folder (or an
``.ora`` file) and whatever the user named explicitly, it returns the shaded picture, the
albedo, the normal map, the mask and the sketch. Explicit files always win over the folder's.

Names (case-insensitive file stems or layer names; spaces and hyphens count as ``_``), in
tiers: a slot filled by a name of the first tier ignores the second tier's, and so on.

========  ======================================  ==================================================
slot      first tier (what rgbnwarp writes)       second tier (common names)
========  ======================================  ==================================================
shaded    ``shaded``, ``input_shaded``            ``image``, ``photo``, ``picture``, ``input``,
                                                  ``*_shaded``, and ``STEM`` itself when
                                                  ``STEM_albedo``/``STEM_n``/... are beside it;
                                                  then (third tier) ``STEM`` beside a sketch
                                                  ``STEM_sketch.json``; then (fourth) the
                                                  folder's only picture, when no name places it
albedo    ``albedo``, ``input_albedo``            ``albedo_ls``, ``basecolor``, ``base_color``,
                                                  ``*_albedo``, ``*_basecolor``, ``*_base_color``
normals   ``normals``, ``input_normals``          ``normal``, ``normal_gt`` (DiLiGenT),
                                                  ``normal_map``, ``normalmap``, ``nrm``,
                                                  ``*_normals``, ``*_normal``, ``*_n``, ``*_nrm``,
                                                  ``*_normal_map``, ``*_normalmap``
mask      ``mask``, ``input_mask``                ``silhouette``, ``*_mask``
sketch    ``sketch.json``                         ``*_sketch.json``, ``*.sketch.json``
========  ======================================  ==================================================

Pictures are any file :mod:`rgbnwarp.io` reads (``.png``, ``.jpg``, ``.tif``, ``.exr``,
``.npy``) and the raster layers of any ``.ora`` file in the folder; an ``.ora`` given itself
offers its layers only (and a sketch ``STEM.sketch.json`` or ``STEM_sketch.json`` beside it).
The outputs of the package's own commands are never taken for inputs: ``result``,
``color_warp``, ``residue``, ``residual``, ``alpha``, ``seam``, ``uncovered``, ``demo``,
``preview``, ``original`` and anything starting with ``warped_`` or ``inflated_``.

The same name in several formats (``albedo.png`` and ``albedo.npy``, as ``capture --float``
writes) is one buffer: the first of ``.png``, ``.jpg``, ``.jpeg``, ``.tif``, ``.tiff``,
``.exr``, ``.npy`` is read. Two different names for one slot (``rock_n.png`` and
``rock_normal.png``; ``shaded.png`` and ``input_shaded.png``; a file and an ``.ora`` layer)
are an error that names both and the parameter that decides.

A folder's ``report.json`` that records ``"normals_y"`` (``capture``/``normals`` write it)
gives the normal map's y axis when the caller does not (:attr:`InputFiles.normals_y`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
import re
from .headers import IMAGE_SUFFIXES

__all__ = ["SLOTS", "InputFiles", "resolve_inputs", "find_inputs", "candidate_slot", "NAME_STYLES",
           "output_names", "owned_names"]

SLOTS = ("shaded", "albedo", "normals", "mask")

_LABEL = {"shaded": "shaded picture", "albedo": "albedo", "normals": "normal map", "mask": "mask",
          "sketch": "sketch"}
_OWN = {"shaded": ("shaded", "input_shaded"), "albedo": ("albedo", "input_albedo"),
        "normals": ("normals", "input_normals"), "mask": ("mask", "input_mask")}
_COMMON = {"shaded": ("image", "photo", "picture", "input"),
           "albedo": ("albedo_ls", "basecolor", "base_color"),
           "normals": ("normal", "normal_gt", "normal_map", "normalmap", "nrm"),
           "mask": ("silhouette",)}
# longest first, so that the stem before the suffix is found whole
_ENDINGS = sorted([("_shaded", "shaded"), ("_albedo", "albedo"), ("_basecolor", "albedo"),
                   ("_base_color", "albedo"), ("_normals", "normals"), ("_normal", "normals"),
                   ("_n", "normals"), ("_nrm", "normals"), ("_normal_map", "normals"),
                   ("_normalmap", "normals"), ("_mask", "mask")], key=lambda e: -len(e[0]))
_OUTPUTS = frozenset(("result", "color_warp", "residue", "residual", "alpha", "seam", "uncovered",
                      "demo", "preview", "original", "report", "lights", "lighting"))
_OUTPUT_PREFIXES = ("warped_", "inflated_")
_ORDER = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".npy")


def _key(name: str) -> str:
    return "_".join(str(name).strip().lower().replace("-", " ").split())


def candidate_slot(name):
    """The slot a file stem or layer name fills: ``(slot, tier, stem)`` or None.

    ``tier`` is 0 for the names rgbnwarp writes, 1 for common names; ``stem`` is what a
    ``STEM_suffix`` name extends (None otherwise).
    """
    key = _key(name)
    if not key or key in _OUTPUTS or key.startswith(_OUTPUT_PREFIXES):
        return None
    for slot in SLOTS:
        if key in _OWN[slot]:
            return slot, 0, None
    for slot in SLOTS:
        if key in _COMMON[slot]:
            return slot, 1, None
    for ending, slot in _ENDINGS:
        if key.endswith(ending) and len(key) > len(ending):
            return slot, 1, key[: -len(ending)]
    return None


@dataclass
class InputFiles:
    """The inputs :func:`resolve_inputs` found.

    Attributes
    ----------
    shaded : Path or OraLayer
    albedo, normals, mask : Path, OraLayer or None
        ``albedo`` and ``normals`` are both given or both None (a plain picture).
    sketch : Path or None
    normals_y : {"up", "down"} or None
        What the folder's ``report.json`` says of its normal map (None: it says nothing).
    source : Path or None
        The folder or ``.ora`` file the inputs came from.
    found : dict
        ``{slot: "from the folder" | "given"}`` for the slots that are set.
    """

    shaded: object
    albedo: object = None
    normals: object = None
    mask: object = None
    sketch: Path | None = None
    normals_y: str | None = None
    source: Path | None = None
    found: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """``{"shaded", "albedo", "normals", "mask", "sketch"}`` -> path (or None)."""
        return {"shaded": self.shaded, "albedo": self.albedo, "normals": self.normals,
                "mask": self.mask, "sketch": self.sketch}

    def protect(self) -> list:
        """Every input file (for output checks: nothing may replace them)."""
        return [p for p in (self.shaded, self.albedo, self.normals, self.mask, self.sketch) if p]


def _describe(source):
    return str(source)


def _is_output(key):
    return key in _OUTPUTS or key.startswith(_OUTPUT_PREFIXES)


def _candidates(entries, sketch_stems=(), lone_picture=False):
    """``{slot: [(tier, key, container, source)]}`` of named sources ``(name, container,
    source)``. Shaded candidates beyond the names: the bare ``STEM`` of ``STEM_suffix``
    names (tier 1), ``STEM`` beside a sketch ``STEM_sketch.json`` (``sketch_stems``, tier 2)
    and, with ``lone_picture`` (a folder), the only picture there is, when no name places it
    (tier 3)."""
    found = {s: [] for s in SLOTS}
    stems, unnamed, pictures = set(), [], set()
    for name, container, source in entries:
        key = _key(name)
        if key and not _is_output(key):
            # one buffer: a loose file's formats share it, each layer is its own
            pictures.add((key, None) if container is None else (key, container, getattr(source, "index", 0)))
        hit = candidate_slot(name)
        if hit is None:
            unnamed.append((name, container, source))
            continue
        slot, tier, stem = hit
        found[slot].append((tier, key, container, source))
        if stem:
            stems.add((stem, container))
    lone = [u for u in unnamed if _key(u[0]) and not _is_output(_key(u[0]))]
    for name, container, source in lone:
        key = _key(name)
        if (key, container) in stems:
            found["shaded"].append((1, key, container, source))
        elif container is None and key in sketch_stems:
            found["shaded"].append((2, key, container, source))
        elif lone_picture and container is None and len(pictures) == 1:
            found["shaded"].append((3, key, container, source))
    return found


def _pick(slot, items, where):
    """The one source of a slot (or None); two different names in its best tier: an error."""
    if not items:
        return None
    best = min(t for t, *_ in items)
    items = [i for i in items if i[0] == best]
    groups = {}
    for _, key, container, source in items:
        # loose files of one name are one buffer in several formats; each layer is its own
        ident = (key, None) if container is None else (key, container, getattr(source, "index", 0))
        groups.setdefault(ident, []).append(source)
    if len(groups) > 1:
        shown = [str(_first(v)) for v in groups.values()]
        more = f" (and {len(shown) - 2} more)" if len(shown) > 2 else ""
        raise InputError(f"{where}: two candidates for the {_LABEL[slot]}: {shown[0]} and "
                         f"{shown[1]}{more}; choose one with {slot}=PATH (or rename the other)")
    return _first(next(iter(groups.values())))


def _first(sources):
    """Of one buffer's files, the first in :data:`_ORDER` (an .ora layer stands alone)."""
    def rank(s):
        suffix = Path(os.fspath(s)).suffix.lower()
        return _ORDER.index(suffix) if suffix in _ORDER else len(_ORDER)
    return sorted(sources, key=rank)[0]


def _ora_entries(path, max_pixels):
    from .openraster import layer_sources

    return [(layer.name, Path(path), layer) for layer in layer_sources(path, max_pixels=max_pixels)]


def _folder_entries(folder: Path, max_pixels):
    try:
        names = sorted(os.listdir(folder))
    except OSError as exc:
        raise InputError(f"{folder}: cannot list the folder ({exc.strerror or exc})") from None
    entries, sketches = [], []
    for name in names:
        if name.startswith("."):
            continue  # hidden files, the staging folders of interrupted runs
        path = folder / name
        if not path.is_file():
            continue
        suffix = path.suffix.lower()
        if suffix in IMAGE_SUFFIXES:
            entries.append((path.stem, None, path))
        elif suffix == ".ora":
            entries.extend(_ora_entries(path, max_pixels))
        elif suffix == ".json":
            stem = path.stem.lower()
            if stem == "sketch":
                sketches.append((0, path))
            elif stem.endswith(("_sketch", ".sketch")) and not stem.endswith(".autosave"):
                sketches.append((1, path))
    return entries, sketches


def _pick_sketch(sketches, where):
    if not sketches:
        return None
    best = min(t for t, _ in sketches)
    paths = [p for t, p in sketches if t == best]
    if len(paths) > 1:
        raise InputError(f"{where}: two candidates for the sketch: {paths[0]} and {paths[1]}; "
                         "choose one with sketch=PATH")
    return paths[0]


def _report_normals_y(folder: Path):
    """``"up"``/``"down"`` from a capture's or normals' report.json, else None."""
    try:
        data = json.loads((folder / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    value = data.get("normals_y") if isinstance(data, dict) else None
    return value if value in ("up", "down") else None


def _written_layers(entries):
    """The advice for an ``.ora`` that rgbnwarp's ``--layers`` wrote (its layers are outputs:
    ``result``, ``original``, ...), or None for any other file."""
    names = {_key(name) for name, _, _ in entries}
    if not {"result", "original"} <= names:
        return None
    return ("its layers are a warp's outputs (result, original, ...), not input names; to warp "
            "it again, rename one layer to 'shaded' in Krita or GIMP ('result' to go on from "
            "the warp, 'original' to start over) and save, or export that layer as a PNG and "
            "name it with shaded=PATH")


def _explicit(slot, value, max_pixels):
    """A value the caller named: a path, or an ``.ora`` file whose layer for ``slot`` is meant."""
    if value is None or hasattr(value, "read_stored") or not isinstance(value, (str, os.PathLike)):
        return value
    path = Path(value)
    if path.suffix.lower() != ".ora" or slot == "sketch":
        return value
    entries = _ora_entries(path, max_pixels)
    found = _candidates(entries)
    picked = _pick(slot, found[slot], str(path))
    if picked is None and slot == "shaded" and _written_layers(entries):
        raise InputError(f"{slot}={path}: is a layers file rgbnwarp wrote: {_written_layers(entries)}")
    if picked is None:
        raise InputError(f"{slot}={path}: has no layer for the {_LABEL[slot]} (name one "
                         f"{_OWN[slot][0]!r} in the editor's layer list)")
    return picked


def resolve_inputs(source=None, *, shaded=None, albedo=None, normals=None, mask=None,
                   sketch=None, max_pixels=None) -> InputFiles:
    """The shaded picture, albedo, normal map, mask and sketch of a folder or ``.ora`` file.

    Parameters
    ----------
    source : str or Path, optional
        A folder (or an ``.ora`` file) whose files are found by name (module docstring).
        None: only the files given below.
    shaded, albedo, normals, mask, sketch : str, Path or None
        Files named explicitly; each wins over the folder's (and stops its ambiguity
        check). An ``.ora`` file given for a picture means its layer for that slot.
    max_pixels : int, optional
        Pixel limit for the ``.ora`` canvases read to list their layers.

    Returns
    -------
    InputFiles

    Raises
    ------
    InputError
        ``source`` is neither a folder nor an ``.ora`` file; no shaded picture; two
        candidates for a slot (both named, and the parameter that decides); an albedo
        without a normal map or the other way round.
    """
    given = {"shaded": shaded, "albedo": albedo, "normals": normals, "mask": mask}
    given = {k: _explicit(k, v, max_pixels) for k, v in given.items()}
    out = InputFiles(shaded=given["shaded"], albedo=given["albedo"], normals=given["normals"],
                     mask=given["mask"], sketch=Path(sketch) if sketch else None)
    out.found = {k: "given" for k, v in given.items() if v is not None}
    if sketch:
        out.found["sketch"] = "given"
    if source is None:
        if out.shaded is None:
            raise InputError("shaded: give the shaded picture (shaded=PATH), or a folder that holds it")
        _check_pair(out, None)
        return out
    src = Path(source)
    where = str(src)
    if src.is_dir():
        entries, sketches = _folder_entries(src, max_pixels)
        out.normals_y = _report_normals_y(src)
    elif src.is_file() and src.suffix.lower() == ".ora":
        entries = _ora_entries(src, max_pixels)
        sketches = [(1, p) for p in (src.with_name(src.stem + ".sketch.json"),
                                      src.with_name(src.stem + "_sketch.json")) if p.is_file()]
    elif src.exists():
        raise InputError(f"{src}: is neither a folder nor an OpenRaster (.ora) file; give the folder "
                         "that holds the pictures, or name them with shaded=, albedo=, normals=")
    else:
        raise InputError(f"{src}: no such folder or file; check the path")
    out.source = src
    sketch_stems = {_key(p.stem[: -len("_sketch")] if p.stem.lower().endswith("_sketch") else
                         p.stem[: -len(".sketch")]) for t, p in sketches if t == 1}
    found = _candidates(entries, sketch_stems, lone_picture=src.is_dir()) if src.is_dir() \
        else _candidates(entries)
    for slot in SLOTS:
        if given[slot] is None:
            picked = _pick(slot, found[slot], where)
            if picked is not None:
                setattr(out, slot, picked)
                out.found[slot] = "from the folder"
    if out.sketch is None:
        out.sketch = _pick_sketch(sketches, where)
        if out.sketch is not None:
            out.found["sketch"] = "from the folder"
    if out.shaded is None:
        what = "layer" if src.suffix.lower() == ".ora" and not src.is_dir() else "picture"
        if what == "layer" and _written_layers(entries):
            raise InputError(f"{src}: is a layers file rgbnwarp wrote (--layers): "
                             f"{_written_layers(entries)}")
        raise InputError(f"{src}: holds no shaded {what} (named shaded, input_shaded, image, photo, "
                         "input or *_shaded, or STEM beside STEM_albedo/STEM_n"
                         + ("/STEM_sketch.json, or the folder's only picture" if what == "picture"
                            else "") + "); name it with shaded=PATH")
    _check_pair(out, src)
    return out


def _check_pair(out, src):
    if (out.albedo is None) == (out.normals is None):
        return
    have, missing = ("albedo", "normals") if out.albedo is not None else ("normals", "albedo")
    where = f"{src}: has" if src is not None else "given:"
    raise InputError(f"{where} the {_LABEL[have]} {getattr(out, have)} but no {_LABEL[missing]}; "
                     f"name it with {missing}=PATH (albedo and normals go together; for a colour-only "
                     "warp give the shaded picture alone)")


def find_inputs(folder):
    """The buffers of an RGBN image in ``folder`` (or an ``.ora`` file), by name.

    The dictionary form of :func:`resolve_inputs` (``rgbnwarp edit FOLDER`` used it first).

    Returns
    -------
    dict
        ``{"shaded": Path, "albedo": Path | None, "normals": Path | None,
        "mask": Path | None, "sketch": Path | None}`` (``.ora`` layers as
        :class:`~rgbnwarp.io.openraster.OraLayer`).
    """
    src = Path(folder)
    if not src.exists() or not (src.is_dir() or src.suffix.lower() == ".ora"):
        raise InputError(f"{src}: is not a folder; give a folder holding shaded.png, albedo.png "
                         "and normals.png (or an .ora file), or name the files with shaded=, "
                         "albedo=, normals=")
    return resolve_inputs(src).as_dict()


# -- names of written RGBN folders (capture, normals) ------------------------------------

#: File-name styles of the RGBN buffers ``capture`` and ``normals`` write.
NAME_STYLES = ("rgbnwarp", "stem_normal", "stem_n")


def output_names(style="rgbnwarp", stem=None) -> dict:
    """File stems (no suffix) of the four buffers of a written RGBN folder.

    Parameters
    ----------
    style : {"rgbnwarp", "stem_normal", "stem_n"}
        ``"rgbnwarp"``: ``shaded``, ``albedo``, ``normals``, ``mask``.
        ``"stem_normal"``: ``STEM``, ``STEM_albedo``, ``STEM_normal``, ``STEM_mask``.
        ``"stem_n"``: the same with ``STEM_n`` for the normal map (the ``_N`` of
        Unreal-style texture names). Every style reads back by :func:`resolve_inputs`.
    stem : str
        The picture's name, for the two engine styles.

    Returns
    -------
    dict
        ``{"shaded", "albedo", "normals", "mask"}`` -> file stem.
    """
    if style not in NAME_STYLES:
        raise InputError(f"names={style!r}: must be one of {', '.join(NAME_STYLES)}")
    if style == "rgbnwarp":
        return {slot: slot for slot in SLOTS}
    text = str(stem or "").strip()

    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,150}", text):
        raise InputError(f"stem={stem!r}: the files' common name must start with a letter or digit "
                         "and hold only letters, digits, '.', '_' and '-'")
    hit = candidate_slot(text)
    key = _key(text)
    if (hit is not None and hit[0] != "shaded") or key in _OUTPUTS or key.startswith(_OUTPUT_PREFIXES):
        raise InputError(f"stem={text!r}: {text}.png would be read back as "
                         f"{'the ' + _LABEL[hit[0]] if hit else 'an output'}, not the shaded picture; "
                         "choose another stem=")
    n = "_normal" if style == "stem_normal" else "_n"
    return {"shaded": text, "albedo": f"{text}_albedo", "normals": f"{text}{n}", "mask": f"{text}_mask"}


def owned_names(owned, style="rgbnwarp", stem=None) -> frozenset:
    """``owned`` (the names a kind of run may leave in its folder) with the ``.png`` and
    ``.npy`` names of :func:`output_names` added: what a run writing these names owns."""
    n = output_names(style, stem)
    return frozenset(owned) | {f"{n[s]}{x}" for s in n for x in (".png", ".npy")}
