"""The editor's server-side state: the open RGBN image, uploads, previews and results.

One :class:`EditorSession` serves one browser page. It holds the pictures the
user named on the command line (or uploaded, or the demo scene), turns the
sketch the page sends into results through :func:`rgbnwarp.warp.warp`, and
keeps the last few results so that the page can switch views and export them.
The sketch file, the page's autosaved work and the check of two tabs' changes
are :class:`~rgbnwarp.apps.server.sketch_work.SketchWork`'s, a part of the session.

Files: the session reads only the paths given to it by the person who started
the editor (the command line) and files it wrote itself in its own temporary
folder (uploads, the demo scene). Nothing the page sends is ever used as a
path: uploads are stored under names the session chooses.

Conventions: pixel coordinates ``(x, y)`` = (column, row), y down, pixel
``[r, c]`` centred at ``(x=c, y=r)``. The preview works on a copy reduced by
``s = small / full`` per axis; a point maps as ``x' = (x + 0.5) s - 0.5``, which
keeps pixel areas (not pixel centres) aligned.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import tempfile
import threading
import time
import warnings
from collections import OrderedDict
from pathlib import Path
import cv2
import numpy as np
from ... import io as buffers
from ... import sketch as sketch_mod
from ...errors import InputError, LightingError, RGBNWarpError, RGBNWarpWarning, SketchError
from ...io.inputs import find_inputs  # noqa: F401 - the one resolver, re-exported (rgbnwarp.io.inputs)
from . import checks
from . import views as V
from .sketch_work import (  # noqa: F401 - WorkConflict and the rest re-exported
    MAX_CURRENT_BYTES, OPENED, SketchWork, WorkConflict, sketch_file_problem)
# (imports of the other parts of the former module)
from .rendering import NotFound, _painted_mask, _serial_kernels, pipeline_report, reduce_rgbn, render_view, scale_sketch, unit_direction, unwarped
import io
import zipfile
from .jobs import JobTable
from .. import demo
from ..demo import demo_sketch, render_scene
from ... import light as SH, warp as pipeline
from ...constraints import build_constraints
from ...errors import CurveError
from ...io.result import save_result
from ...light import confidence_warnings
from ...normals import estimate_normals
from ...warp.options import strokes_give_light, WarpOptions
from ...warp.run import estimate_light, premultiplied, warp


__all__ = ['EditorSession', 'Result', 'VIEW_NAMES', 'EXPORT_NAMES', 'UPLOAD_SLOTS', 'find_inputs', 'sketch_file_problem', 'WorkConflict', 'page_words']


#: Views the page can show of a result.
VIEW_NAMES = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
              "uncovered", "grid", "jacobian")


#: Buffers exported as files (the same names as ``rgbnwarp warp`` writes).
EXPORT_NAMES = ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                "uncovered")


UPLOAD_SLOTS = ("shaded", "albedo", "normals", "mask")


DEFAULT_MAX_UPLOAD_BYTES = 64 * 1024 * 1024


DEFAULT_PREVIEW_SIDE = 256


# Coarse-grid step of the field in the preview (pixels of the reduced picture);
# the full-resolution Apply uses the pipeline's default, like the CLI.
PREVIEW_FIELD_STEP = 2


# Previews of at most this many pixels run their compiled kernels on one thread (see
# _serial_kernels); larger ones (a --preview-size of 1000 and more) use every core.
SERIAL_PREVIEW_PIXELS = 512 * 512


# Results are kept per client (one browser tab each): its newest full-resolution
# result and its newest previews, for the most recently active tabs. One tab's
# work never pushes out another's (up to _KEEP_CLIENTS tabs).
_KEEP_PREVIEWS = 2


_KEEP_FULL = 1


_KEEP_CLIENTS = 4


DEFAULT_CLIENT = "default"


_COORD = re.compile(r"\((-?\d+(?:\.\d+)?), (-?\d+(?:\.\d+)?)\)")


_LENGTH = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)( px)\b")


_COUNT = re.compile(r"(?<![\w.])(\d+) pixels\b")


# library words (parameters of rgbnwarp.constraints) -> what to do on the page
_PAGE_WORDS = (
    (re.compile(r", or raise snap_distance\b"), ", or drag that end onto the ROI (Handles, G)"),
    (re.compile(r"\(snap_distance (\S+ px)\)"), r"(snapping distance \1)"),
    (re.compile(r"; raise spacing \(now [^)]*\) and fixed_spacing \(now [^)]*\) or lower density"),
     "; draw a smaller ROI and shorter curves, or split the deformation into more steps (+ step)"),
    (re.compile(r"\bsnap_distance\b"), "the snapping distance"),
)


def _decimals(text):
    return len(text.split(".", 1)[1]) if "." in text else 0


def page_words(text, scale=(1.0, 1.0)):
    """A library message as the page shows it: in full-picture pixels, and what to do on the page.

    A preview runs on a copy reduced by ``scale = (sx, sy)``: its messages'
    positions ``(x, y)`` are mapped back (``x = (x' + 0.5) / sx - 0.5``, the
    inverse of :func:`scale_sketch`), lengths ``N px`` are divided by the mean
    factor and counts ``N pixels`` by the area factor (then "about"). Words
    naming the library's parameters become what to do on the page.
    """
    sx, sy = float(scale[0]), float(scale[1])
    if (sx, sy) != (1.0, 1.0):
        mean = 0.5 * (sx + sy)

        def coord(m):
            x = (float(m.group(1)) + 0.5) / sx - 0.5
            y = (float(m.group(2)) + 0.5) / sy - 0.5
            return f"({x:.1f}, {y:.1f})"

        def length(m):
            return f"{float(m.group(1)) / mean:.{max(1, _decimals(m.group(1)))}f}{m.group(2)}"

        def count(m):
            return f"about {round(int(m.group(1)) / (sx * sy))} pixels"

        text = _COORD.sub(coord, text)
        text = _LENGTH.sub(length, text)
        text = _COUNT.sub(count, text)
    for pattern, words in _PAGE_WORDS:
        text = pattern.sub(words, text)
    return text


@dataclasses.dataclass
class Result:
    """One computed warp kept for viewing and export."""

    id: str
    kind: str                 # "preview" or "full"
    scale: tuple              # (sx, sy) of the picture it was computed on
    rgbn: object              # the RGBNImage it was computed from
    warp: object              # rgbnwarp.warp.WarpResult
    sketch: object            # the Sketch (full-resolution coordinates)
    run_sketch: object        # the Sketch in the coordinates of ``rgbn``
    field_step: object        # the field_step passed to the pipeline (None: its default)
    lighting: object          # rgbnwarp.light.Lighting used (the new one in global mode) or None
    report: dict
    notes: list = dataclasses.field(default_factory=list)
    pictures: dict = dataclasses.field(default_factory=dict)  # view name -> PNG bytes
    arrays: dict = dataclasses.field(default_factory=dict)    # view name -> (H, W, 3) uint8 picture
    inverse_map: object = None  # (H, W, 2) composed W, computed for the grid / det views


class EditorSession(SketchWork):
    """State of one editor page.

    Parameters
    ----------
    sketch_path : str or Path, optional
        The sketch file the user named: loaded at start when it exists, and
        where "Save" writes (atomically). Without it, saving only downloads.
    max_upload_bytes : int
        Largest accepted upload, per file.
    max_pixels : int, optional
        Pixel limit for every picture (see :mod:`rgbnwarp.io`).
    preview_side : int
        Longer side of the reduced picture the live preview uses.
    """

    def __init__(self, *, sketch_path=None, max_upload_bytes=DEFAULT_MAX_UPLOAD_BYTES,
                 max_pixels=None, preview_side=DEFAULT_PREVIEW_SIDE, options=None):
        self._init_work(sketch_path)  # the sketch file and the page's work (.sketch_work)
        # the warp options every preview and Apply start from (the page's controls change
        # relight and the new light); curve lengths in full-resolution pixels (_curve_options)
        self.options = WarpOptions.build(options)
        self.max_upload_bytes = int(max_upload_bytes)
        self.max_pixels = max_pixels
        self.preview_side = int(preview_side)
        self.rgbn = None
        self.small = None
        self.small_scale = (1.0, 1.0)
        self.name = ""
        self._lock = threading.RLock()
        self._results = {}                  # result id -> Result
        self._clients = OrderedDict()       # client id -> [result ids], least recently active first
        self._serial = 0
        self.warming = False                # the compiled kernels are being loaded
        self._picture_folder = None         # where pictures named by the user live (autosave goes there)
        self.normals_y = "up"               # y axis of the open normal map: exports follow it
        self._light_cache = {}
        self._split_cache = (None, None)    # (Lighting, split_residue of the preview copy under it)
        self._workdir = Path(tempfile.mkdtemp(prefix="rgbnwarp-edit-"))
        self._uploads = {}

        self.jobs = JobTable()              # Apply runs (progress, cancel): rgbnwarp.apps.server.jobs

    # -- lifetime ------------------------------------------------------------------

    def warm_up(self):
        """Run the pipeline once on a tiny demo scene, so that the compiled kernels are loaded
        before the first preview is asked for (the server calls this in a background thread;
        a preview asked for meanwhile waits for it, as it would wait for the compiler)."""
        shape = (48, 64)
        rgbn, _ = render_scene(shape)
        self.warming = True
        try:
            with self._lock, warnings.catch_warnings():
                warnings.simplefilter("ignore", RGBNWarpWarning)
                warp(rgbn, demo_sketch(shape))
        finally:
            self.warming = False

    def close(self):
        """Delete the session's temporary folder (uploads, demo scene)."""
        shutil.rmtree(self._workdir, ignore_errors=True)

    # -- opening pictures ------------------------------------------------------------

    def open_files(self, shaded, albedo=None, normals=None, mask=None, *, colorspace=None,
                   normals_y="up", name=None):
        """Open an RGBN image (or a plain picture) from files named by the user."""
        rgbn = buffers.load_rgbn(albedo, normals, shaded, mask, colorspace=colorspace,
                                 normals_y=normals_y, max_pixels=self.max_pixels)
        info = self.open_rgbn(rgbn, name or Path(shaded).name)
        self.normals_y = normals_y
        folder = Path(shaded).resolve().parent
        # pictures the session wrote itself (uploads, the demo) have no folder of the user's
        self._picture_folder = None if folder.is_relative_to(self._workdir.resolve()) else folder
        return self.info()

    def open_rgbn(self, rgbn, name):
        """Open an RGBNImage that is already in memory (the library's way in)."""
        with self._lock:
            self.rgbn = rgbn
            self.small, self.small_scale = reduce_rgbn(rgbn, self.preview_side)
            self.name = name
            self._results.clear()
            self._clients.clear()
            self._light_cache.clear()
            self._split_cache = (None, None)
            self.normals_y = "up"  # open_files sets the file's
            self._picture_folder = None
            self._forget_work()
        return self.info()

    def open_demo(self):
        """Run the bundled demo (:func:`rgbnwarp.apps.demo.run_demo`) into the session folder and
        open the scene's input buffers, as ``rgbnwarp edit FOLDER`` would open its output.

        The demo's own sketch is returned as ``demo_sketch`` (the page may load it).
        """
        folder = self._workdir / "demo"
        _, written = demo.run_demo(folder)
        info = self.open_files(written["input_shaded.png"], written["input_albedo.png"],
                               written["input_normals.png"], written["input_mask.png"],
                               name="demo scene")
        info["demo_sketch"] = self.sketch_to_json(sketch_mod.load(written["sketch.json"]))
        return info

    def store_upload(self, slot, filename, chunks):
        """Store an uploaded file under a name chosen here; refuse it past the size limit.

        Parameters
        ----------
        slot : one of UPLOAD_SLOTS
        filename : str
            The client's file name; only its suffix is used (it picks the reader).
        chunks : iterable of bytes

        Raises
        ------
        InputError
            Unknown slot or file type.
        UploadTooLarge
            When the data exceeds ``max_upload_bytes``.
        """
        if slot not in UPLOAD_SLOTS:
            raise InputError(f"upload: unknown slot {slot!r}; use one of {', '.join(UPLOAD_SLOTS)}")
        suffix = Path(str(filename)).suffix.lower()
        if suffix not in buffers.IMAGE_SUFFIXES:
            raise InputError(f"{slot} upload {filename!r}: unsupported file type; use one of "
                             + ", ".join(buffers.IMAGE_SUFFIXES))
        folder = self._workdir / "uploads"
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{slot}{suffix}"
        total = 0
        with open(path, "wb") as fh:
            for chunk in chunks:
                total += len(chunk)
                if total > self.max_upload_bytes:
                    fh.close()
                    path.unlink()
                    raise UploadTooLarge(slot, self.max_upload_bytes)
                fh.write(chunk)
        old = self._uploads.get(slot)  # (path, client name): replace an earlier upload
        if old is not None and old[0] != path and old[0].exists():
            old[0].unlink()
        self._uploads[slot] = (path, str(filename))
        return {"slot": slot, "bytes": total}

    def reset_uploads(self):
        for path, _ in self._uploads.values():
            if path.exists():
                path.unlink()
        self._uploads.clear()

    def open_uploads(self, colorspace=None, normals_y="up"):
        """Open the uploaded files as an RGBN image (or a plain picture)."""
        up = {slot: self._uploads[slot][0] for slot in self._uploads}
        if "shaded" not in up:
            raise InputError("upload the shaded picture first (albedo and normals are optional together)")
        if ("albedo" in up) != ("normals" in up):
            missing = "normals" if "albedo" in up else "albedo"
            raise InputError(f"albedo and normals go together: upload the {missing} too, or neither "
                             "for a colour-only warp")
        name = self._uploads["shaded"][1]
        try:
            return self.open_files(up["shaded"], up.get("albedo"), up.get("normals"), up.get("mask"),
                                   colorspace=colorspace or None, normals_y=normals_y or "up",
                                   name=Path(name).name)
        except RGBNWarpError as exc:
            # Error messages name the stored file; say which upload it was.
            text = str(exc)
            for slot, (path, original) in self._uploads.items():
                text = text.replace(str(path), original)
            raise type(exc)(text) if not isinstance(exc, SketchError) else exc from None

    def info(self):
        """What the page needs to know about the open picture (or ``{"open": False}``)."""
        # Without the lock: the kernels' warm-up holds it, and the page asks while it runs.
        rgbn, small = self.rgbn, self.small
        if rgbn is None:
            return {"open": False, "max_upload_bytes": self.max_upload_bytes,
                    "problems": self.initial_problems, "warming": self.warming,
                    "revision": self.revision, "writer": self.writer}
        h, w = rgbn.shape
        sh, sw = small.shape
        autosave = self.autosave_path
        return {
            "open": True, "name": self.name, "width": w, "height": h,
            "has_normals": bool(rgbn.has_normals),
            # pipeline.warp(light=...) needs albedo and normals everywhere; with a mask the
            # editor relights the known pixels only (see compute)
            "global_relight": bool(rgbn.has_normals and rgbn.mask.all()),
            "depth": self.options.depth,  # the depth model the page's menu starts with
            "encoding": rgbn.encoding.to_dict(),
            "preview_size": [sw, sh],
            "sketch": self.initial_sketch,
            "sketch_path": str(self.sketch_path.resolve()) if self.sketch_path else None,
            "current": self.current,
            "revision": self.revision,
            "writer": self.writer,
            "autosave_path": str(autosave) if autosave is not None else None,
            "restored_from": self.restored_from,
            "warming": self.warming,
            "fixed_choices": list(sketch_mod.FIXED_CHOICES),
            "max_upload_bytes": self.max_upload_bytes,
            "problems": list(self.initial_problems),
        }

    def require_open(self):
        if self.rgbn is None:
            raise InputError("no picture is open; open pictures or the demo scene first")
        return self.rgbn

    def original_png(self, layer="original"):
        """PNG of an input layer: original (shaded), albedo, normals, mask."""
        rgbn = self.require_open()
        if layer == "original":
            pic = V.srgb8(rgbn.shaded)
        elif layer == "albedo" and rgbn.has_normals:
            pic = V.srgb8(rgbn.albedo)
        elif layer == "normals" and rgbn.has_normals:
            pic = V.normals8(rgbn.normals)
        elif layer == "mask":
            pic = V.mask8(rgbn.mask)
        else:
            raise NotFound("layer", layer)
        return V.png_bytes(pic)

    # -- no normal map: estimate one (rgbnwarp.normals) --------------------------------

    def estimate_normals(self, silhouette=None, sketch=None, *, profile="round", refine=True, mask_png=None):
        """Replace the open picture's albedo and normals by ones estimated from a silhouette.

        Parameters
        ----------
        silhouette : (N, 2) list of pixel (x, y), optional
            Closed outline of the object, full-resolution pixels; default: the
            open picture's mask (which must then mark the object, not everything).
        mask_png : str, optional
            The silhouette painted on the page (the editor's silhouette brush): a
            base64 PNG of the picture's size, object where it is opaque and bright
            (alpha and grey above one half). Instead of ``silhouette``.
        sketch : dict, optional
            A sketch (JSON object form) whose light strokes give the light;
            without strokes, pixels are chosen by brightness.
        profile, refine
            As in :func:`rgbnwarp.normals.estimate_normals`.

        Returns
        -------
        dict
            :meth:`info` of the new RGBN image, plus ``normals_report``.
        """
        rgbn = self.require_open()
        h, w = rgbn.shape
        if mask_png is not None and silhouette is not None:
            raise InputError("give the silhouette as an outline or as a painted mask (mask_png), not both")
        if mask_png is not None:
            mask = _painted_mask(mask_png, w, h, self.max_pixels)
        elif silhouette is not None:
            pts = np.asarray(silhouette, dtype=np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.isfinite(pts).all():
                raise InputError("silhouette: needs at least 3 finite (x, y) points of the object's outline")
            mask = np.zeros((h, w), np.uint8)
            cv2.fillPoly(mask, [np.rint(pts).astype(np.int32).reshape(-1, 1, 2)], 1)
            mask = mask.astype(bool)
        else:
            mask = rgbn.mask
        strokes = self.sketch_from_json(sketch).light if sketch is not None else None
        res = estimate_normals(rgbn.shaded, mask, light_strokes=strokes, saturated=rgbn.saturated,
                               profile=profile, refine=bool(refine), encoding=rgbn.encoding)
        base = (self.name or "picture").removesuffix(" (estimated normals)")  # estimating again
        info = self.open_rgbn(res.rgbn, f"{base} (estimated normals)")
        report = dict(res.report)
        report["lighting"] = {k: v for k, v in report["lighting"].items() if k != "diagnostics"}
        info["normals_report"] = report
        return info

    # -- computing -----------------------------------------------------------------------

    def light_plan(self, sk, light_direction=None):
        """Whether a sketch relights the open picture, and under which new light: the
        pipeline's rule (:func:`rgbnwarp.warp.options.strokes_give_light`: relit with a
        midtone stroke on a picture with normals, colour-only otherwise), shared by the
        previews, Apply and the GPU plan.

        Parameters
        ----------
        sk : rgbnwarp.sketch.Sketch
        light_direction : (3,) float sequence, optional
            The new light asked for; without it the sketch's ``new_light`` (the light
            widget's) where the picture has normals.

        Returns
        -------
        (relight, estimate, light_direction or None, notes, warnings)
            ``estimate`` the strokes' :class:`~rgbnwarp.light.Lighting` (None when not
            relit); ``warnings`` the estimate's confidence warnings, or why there is none
            (a stroke the estimator cannot use colour-warps the sketch instead).

        Raises
        ------
        InputError
            A new light without strokes that give the light.
        """
        rgbn = self.rgbn
        notes, warnings = [], []
        relight = rgbn.has_normals and strokes_give_light(sk.light)
        if rgbn.has_normals and not relight:
            notes.append("colour-only warp: draw a midtone stroke (M), and a highlight stroke (H) "
                         "for the gloss, to relight the result")
        estimate = None
        if relight:  # preview, Apply and the GPU share one estimate (the pipeline's call, cached)
            try:
                estimate = self.estimated_lighting(sk.light)
                warnings += confidence_warnings(estimate)  # the stroke to redraw, when unsure
            except LightingError as exc:  # a stroke it cannot use must not stop the preview
                relight = False
                warnings.append(f"light not estimated, colours warped only: "
                                f"{' '.join(str(exc).split())}")
        if light_direction is None and sk.new_light is not None:
            # the light the page's widget set, as `rgbnwarp warp --sketch` uses it
            if rgbn.has_normals:
                light_direction = [float(v) for v in sk.new_light]
            else:
                notes.append("the sketch's new light is not used: this picture has no albedo and "
                             "normals to relight")
        if light_direction is not None and not relight:
            raise InputError("relighting under a new light needs the estimated light: draw "
                             "a midtone stroke (and a highlight stroke) first")
        return relight, estimate, light_direction, notes, warnings

    def estimated_lighting(self, light):
        """Light and material estimated from ``light`` strokes on the full picture (cached).

        The preview passes this estimate to the pipeline instead of estimating
        again on the reduced copy, and Apply reuses it, so their numbers are the
        ones ``rgbnwarp warp`` gets: it is the same call
        :func:`rgbnwarp.warp.warp` makes (stroke pixels, the known pixels'
        mask, saturated pixels flagged), and its cost is the strokes', not the
        picture's.
        """
        rgbn = self.require_open()
        # keyed by the strokes' exact values (their canonical text costs a validation and
        # says no more)
        key = (float(light.brush_radius),) + tuple(
            (kind, np.asarray(s, dtype=np.float64).tobytes()) for kind in ("highlight", "midtone")
            for s in getattr(light, kind))
        if key not in self._light_cache:
            try:
                # what rgbnwarp warp calls; its warnings are the problem list's (compute), once
                # per preview, not once per estimate
                est = estimate_light(rgbn, light, self.options, warn=False)
            except LightingError as exc:
                est = exc  # kept too: every preview with these strokes would try again
            self._light_cache = {key: est}  # one entry: strokes change, old estimates are stale
        est = self._light_cache[key]
        if isinstance(est, LightingError):
            raise est.with_traceback(None)
        return est

    def compute(self, sketch_obj, *, kind="preview", view="result", light_direction=None,
                client=DEFAULT_CLIENT, image_format="png", depth=None, progress=None):
        """Run the pipeline on the preview copy (kind="preview") or the full picture ("full").

        Every message (errors, warnings, notes) is in the page's words
        (:func:`page_words`): full-picture pixels, what to do on the page.
        See :meth:`_compute` for the parameters (``depth`` too); ``progress`` is passed on to
        :func:`rgbnwarp.warp.warp` (an exception it raises stops the run).
        """
        scale = self.small_scale if kind == "preview" else (1.0, 1.0)
        try:
            res, data = self._compute(sketch_obj, kind=kind, view=view, light_direction=light_direction,
                                      client=client, image_format=image_format, depth=depth,
                                      progress=progress)
        except SketchError as exc:
            problems = self._full_picture_problems(sketch_obj, exc) if kind == "preview" else None
            raise type(exc)([page_words(p, scale) for p in exc.problems] if problems is None
                            else [page_words(p) for p in problems], exc.source) from None
        except (InputError, LightingError) as exc:
            words = page_words(str(exc), scale)
            if words == str(exc):
                raise
            raise type(exc)(words) from None
        report = res.report
        report["warnings"] = [page_words(w, scale) for w in report.get("warnings", [])]
        report["notes"] = [page_words(n, scale) for n in report.get("notes") or []]
        res.notes[:] = [page_words(n, scale) for n in res.notes]
        return res, data

    def _full_picture_problems(self, sketch_obj, exc):
        """The curve problems of the full picture's steps when a preview's curves failed (its words
        exactly, as Apply would say them: the curves cost milliseconds), or None."""
        if not isinstance(exc, CurveError) or self.rgbn is None:
            return None
        try:
            sk = self.sketch_from_json(sketch_obj)
            for i, step in enumerate(sk.steps):
                build_constraints(step, self.rgbn.shape, step_index=i, **self.options.curve_options)
        except CurveError as full:
            return list(full.problems)
        except RGBNWarpError:
            return None
        return None

    def _compute(self, sketch_obj, *, kind="preview", view="result", light_direction=None,
                 client=DEFAULT_CLIENT, image_format="png", depth=None, progress=None):
        """Run the pipeline on the preview copy (kind="preview") or the full picture ("full").

        Parameters
        ----------
        sketch_obj : dict
            The sketch file's JSON object, full-resolution pixel coordinates.
        kind : {"preview", "full"}
            "full" calls :func:`rgbnwarp.warp.warp` as ``rgbnwarp warp`` does
            with this sketch, with the light the pipeline would estimate from its
            strokes (the preview's estimate: :meth:`estimated_lighting` caches it).
        view : str
            The view whose PNG is returned with the result.
        light_direction : (3,) floats, optional
            Global mode: relight the whole picture under this direction (normal
            frame: x right, y up, z toward the viewer), passed on as
            ``light=(azimuth, elevation)``; default: the sketch's ``new_light``
            (what the page's light widget sets), as ``rgbnwarp warp`` uses it.
            On a picture with a mask (albedo and normals known only inside it),
            the pipeline relights the known pixels and the others keep their light.
        client : str
            The page (browser tab) asking: each keeps its own results.
        image_format : {"png", "raw"}
            How ``view`` comes back: PNG bytes, or (``"raw"``, what the page's
            live preview asks for: no encoding and no decoding) the 8-bit sRGB
            picture itself.
        depth : {"keep", "scale"}, optional
            The depth model (:attr:`rgbnwarp.warp.WarpOptions.depth`, the page's menu);
            default the session's options'.

        Returns
        -------
        (Result, png bytes of ``view``) or (Result, (H, W, 3) uint8 picture of ``view``)

        Notes
        -----
        Without a midtone stroke there is no light to relight with
        (:func:`rgbnwarp.warp.strokes_give_light`, the rule of ``rgbnwarp warp``);
        the editor then warps the colours only (``relight=False``, the CLI's
        ``--no-relight``) and says so in ``Result.notes``; the same when the light
        cannot be estimated from the strokes (e.g. a midtone stroke off the mask),
        with the estimator's words as a warning, so that the warp still shows.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        with self._lock:
            rgbn = self.require_open()
            sk = self.sketch_from_json(sketch_obj)

            base = self.options if depth is None else self.options.replace(depth=depth)  # checked

            relight, estimate, light_direction, notes, more = self.light_plan(sk, light_direction)
            extra_warnings = checks.sketch_warnings(sk) + more
            light = unit_direction(light_direction) if light_direction is not None else None
            if kind == "preview":
                work, scale = self.small, self.small_scale
                run_sketch = scale_sketch(sk, scale) if scale != (1.0, 1.0) else sk
                lighting = estimate
                options = {"field_step": PREVIEW_FIELD_STEP}
                if relight:
                    # the preview copy's residue split under this light, kept while the light is
                    options["initial_split"] = self._preview_split(estimate)
            else:
                work, scale, run_sketch, lighting, options = rgbn, (1.0, 1.0), sk, estimate, {}
            if run_sketch.new_light is not None:  # passed as light= above (or left out, said so)
                run_sketch = dataclasses.replace(run_sketch, new_light=None)
            with warnings.catch_warnings(record=True) as caught, _serial_kernels(kind == "preview" and self._small_preview()):
                warnings.simplefilter("always", RGBNWarpWarning)
                if sk.steps or light is not None:
                    curves = _curve_options(self.options.curve_options, scale)
                    try:
                        out = pipeline.warp(work, run_sketch, base, lighting=lighting,
                                            relight=relight, light=light, curve_options=curves,
                                            progress=progress, **options)
                    except LightingError as exc:
                        if not relight or light is not None:
                            raise
                        relight = False  # as for the preview: the warp still shows, colour-only
                        extra_warnings.append(f"light not estimated, colours warped only: "
                                              f"{' '.join(str(exc).split())}")
                        options.pop("initial_split", None)
                        out = pipeline.warp(work, run_sketch, base, relight=False,
                                            curve_options=curves, progress=progress, **options)
                else:
                    out = unwarped(work, estimate if relight else None)
                    notes.append("no warping step yet: draw the ROI (R) and the target curve L (L)")
            if light is not None and not work.mask.all():
                notes.append("new light: the pixels inside the mask are relit, the others keep their light")
            self._serial += 1
            rid = f"{kind[0]}{self._serial}"
            report = pipeline_report(out)
            report["warnings"] = extra_warnings + [" ".join(str(w.message).split()) for w in caught
                                                   if issubclass(w.category, RGBNWarpWarning)]
            if kind == "full":
                fold = self._fold_news(client, sk, out)
                if fold:
                    report["warnings"].insert(0, fold)
            res = Result(rid, kind, scale, work, out, sk, run_sketch, options.get("field_step"),
                         out.new_lighting or out.lighting, report, notes)
            self._keep(client, res)
            view = view if view in VIEW_NAMES else "result"
            data = self.view_picture(rid, view) if image_format == "raw" else self.view_png(rid, view)
            report["server_ms"] = 1000.0 * (time.perf_counter() - t0)
            # the server process's CPU time meanwhile (every thread): what the request cost, on a
            # machine where the wall time also holds the waits for a core
            report["server_cpu_ms"] = 1000.0 * (time.process_time() - c0)
            return res, data

    def _small_preview(self):
        """Whether the preview copy is small enough for its kernels to run on one thread."""
        h, w = self.small.shape
        return h * w <= SERIAL_PREVIEW_PIXELS

    def _preview_split(self, lighting):
        """:func:`rgbnwarp.light.split_residue` of the preview copy under ``lighting`` (cached:
        it depends on the picture and the light only, and every preview needs it)."""
        cached, split = self._split_cache
        if cached is not lighting:
            small = self.small
            with _serial_kernels(self._small_preview()):
                # (of the premultiplied picture a warp of a picture with an alpha channel reads)

                shaded, albedo = premultiplied(small)
                split = SH.split_residue(shaded, albedo, small.normals, lighting, small.mask)
            self._split_cache = (lighting, split)
        return split

    def _fold_news(self, client, sk, out):
        """A warning when the full result folds but this page's last preview of the same sketch did not.

        With every length of the curve processing relative to the drawing, the
        preview's constraints are Apply's, scaled, so this should not happen; when
        it does (a fold thinner than the reduced copy's pixels), the user must
        hear of it rather than trust the preview.
        """
        folded = int(out.report.get("folded_pixels") or 0)
        if folded == 0:
            return None
        text = sketch_mod.dumps(sk)
        for rid in reversed(self._clients.get(str(client or DEFAULT_CLIENT)[:64], [])):
            prev = self._results[rid]
            if prev.kind == "preview" and sketch_mod.dumps(prev.sketch) == text:
                if int(prev.warp.report.get("folded_pixels") or 0) == 0:
                    return (f"the full-resolution result folds ({folded} pixels with det(DW) <= 0) where "
                            "the preview did not: look at the det(DW) view and redraw L or the skeletons "
                            "there")
                return None
        return None

    def _keep(self, client, res):
        """Store a result for ``client``; drop that client's older ones (and forgotten clients')."""
        client = str(client or DEFAULT_CLIENT)[:64]
        ids = self._clients.pop(client, [])
        ids.append(res.id)
        self._results[res.id] = res
        for kind, keep in (("preview", _KEEP_PREVIEWS), ("full", _KEEP_FULL)):
            mine = [r for r in ids if self._results[r].kind == kind]
            for old in mine[:-keep]:
                ids.remove(old)
                del self._results[old]
        self._clients[client] = ids  # most recently active last
        while len(self._clients) > _KEEP_CLIENTS:
            _, gone = self._clients.popitem(last=False)
            for r in gone:
                self._results.pop(r, None)

    def get_result(self, rid):
        res = self._results.get(rid)
        if res is None:
            raise NotFound("result", rid)
        return res

    def view_picture(self, rid, view):
        """The (H, W, 3) uint8 sRGB picture of one view of a kept result (kept with a preview)."""
        # Under the session's lock: the grid and det(DW) views run the pipeline, and
        # every pipeline call of a session runs one at a time.
        with self._lock:
            res = self.get_result(rid)
            if view not in VIEW_NAMES:
                raise NotFound("view", view)
            picture = res.arrays.get(view)
            if picture is None:
                with _serial_kernels(res.kind == "preview" and self._small_preview()):
                    picture = render_view(res, view)
                if res.kind == "preview":  # small; a full-resolution one is kept as PNG only
                    res.arrays[view] = picture
            return picture

    def view_png(self, rid, view):
        """PNG bytes of one view of a kept result."""
        with self._lock:
            res = self.get_result(rid)
            if view not in res.pictures:
                res.pictures[view] = V.png_bytes(self.view_picture(rid, view), fast=res.kind == "preview")
            return res.pictures[view]

    def export(self, rid, name):
        """(bytes, file name, media type) of one exported picture, or of a zip of them all.

        The files are written by :func:`rgbnwarp.io.result.save_result`, the
        function ``rgbnwarp warp`` writes its outputs with, so an export and the
        command's output folder hold the same files. ``name`` is one of
        :data:`EXPORT_NAMES`, or ``"all"`` for a zip with every picture,
        ``report.json`` and the sketch.
        """
        with self._lock:
            res = self.get_result(rid)
        if name != "all" and name not in EXPORT_NAMES:
            raise NotFound("export", name)
        if res.kind != "full":
            raise InputError("export needs the full-resolution result: press Apply first")
        folder = Path(tempfile.mkdtemp(dir=self._workdir, prefix="export-"))
        try:
            written = save_result(res.warp, folder / "out", normals_y=self.normals_y,
                                  extra={"sketch.json": lambda p: sketch_mod.save(res.sketch, p)})
            if name != "all":
                path = written.get(f"{name}.png")
                if path is None:
                    raise InputError(f"this result has no {name} (a colour-only warp has no "
                                     "warped albedo, normals or residue)")
                return Path(path).read_bytes(), f"{name}.png", "image/png"

            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
                for fname, path in sorted(written.items()):
                    zf.write(path, Path(path).name)
            return buf.getvalue(), "rgbnwarp-result.zip", "application/zip"
        finally:
            shutil.rmtree(folder, ignore_errors=True)


class UploadTooLarge(InputError):
    """An upload exceeded the size limit."""

    def __init__(self, slot, limit):
        size = f"{limit / 2**20:.0f} MiB" if limit >= 2**20 else f"{limit} bytes"
        super().__init__(f"{slot} upload is larger than the limit of {size}; start the editor "
                         "with a larger --max-upload-mb, or open the files from the command line")


def _curve_options(options, scale):
    """The curve options for a picture scaled by ``(sx, sy)``: pixel lengths scale, ``density`` does not.

    With every length relative to the drawing (the default), the preview's
    constraints are then Apply's, scaled.
    """
    factor = 0.5 * (scale[0] + scale[1])
    return {k: (v if k == "density" else v * factor) for k, v in options.items()}
