"""Many frames, one deformation: ``rgbnwarp batch`` on Dask's distributed scheduler.

A *manifest* lists the frames (CSV or JSON, see :func:`read_manifest`). Each
frame is one Dask task that loads its buffers, runs
:func:`rgbnwarp.warp.warp` and writes the same files as ``rgbnwarp warp``
into ``OUT/NAME/``. The scheduling, retries and worker management are
``dask.distributed``'s: a :class:`distributed.LocalCluster` of N worker
processes by default, or an existing cluster (``scheduler="tcp://HOST:PORT"``).

Guarantees
----------
- **Atomic frames.** A frame's files are written into a hidden staging folder
  beside the final one, which takes ``OUT/NAME``'s place only when every file is
  written (:func:`rgbnwarp.io.result.save_result`, one directory operation), so
  ``OUT/NAME`` holds a complete frame, the earlier one or none, even when a worker
  is killed. :func:`frame_is_complete` (what ``--resume`` checks) also reads the
  frame's ``report.json`` and checks every picture is a whole PNG of the report's size.
- **One batch per output folder.** A batch holds ``OUT``'s lock
  (:func:`rgbnwarp._shared.atomic.output_lock`) from start to end: a second batch into the
  same folder is refused at once, naming the first one's pid. Before any frame runs,
  what an interrupted batch left (staging folders, a frame killed mid-publish) is
  recovered or removed.
- **Failures stay local.** A frame whose inputs are bad (unreadable picture,
  wrong sizes, bad sketch, nothing to relight with) is reported with its name,
  its manifest row and the error message, and the other frames still finish.
- **Lost workers.** When a worker dies mid-frame, the scheduler runs the
  frame again on another worker (``distributed.scheduler.allowed-failures``
  times); a frame rewritten after a retry replaces the earlier copy whole.

Workers must see the manifest's files under the same paths (paths are made
absolute on the submitting machine) and have rgbnwarp installed.
"""

from __future__ import annotations

import contextlib
import csv
import glob
import logging
import os
import re
import shutil
import sys
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from .._shared import atomic as _atomic
from .._shared.recent import Recent
from ..errors import InputError, LightingError, RGBNWarpError, SketchError
from ..warp.options import WarpOptions
import threading
from distributed import as_completed, Client, LocalCluster
from tqdm import tqdm
from .. import sketch as S
from .._shared.atomic import check_output_folder
from .._shared.jsonsafe import JSONTextError, loads as json_loads
from ..errors import RGBNWarpWarning
from ..io import _formats
from ..io.inputs import resolve_inputs
from ..io.openraster import save_layers
from ..io.result import OUTPUT_NAMES, save_result
from ..io.rgbn import load_rgbn
from ..light import confidence_warnings, Lighting
from ..warp.run import estimate_light, warp

__all__ = [
    "COLUMNS",
    "REQUIRED_COLUMNS",
    "Frame",
    "FrameOptions",
    "FrameOutcome",
    "BatchReport",
    "read_manifest",
    "frame_is_complete",
    "process_frame",
    "dask_client",
    "run_batch",
]

COLUMNS = ("albedo", "normals", "shaded", "sketch", "mask", "name", "folder")
"""Manifest columns (the first four are required, or come from ``folder``; ``sketch`` may
come from ``sketch=``)."""

REQUIRED_COLUMNS = ("albedo", "normals", "shaded", "sketch")

CONNECT_TIMEOUT = "10s"
"""How long ``scheduler=`` waits for the scheduler to answer."""

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")


@dataclass(frozen=True)
class Frame:
    """One manifest entry, with absolute paths.

    Attributes
    ----------
    index : int
        Position in the manifest (0-based).
    name : str
        Output folder name (``OUT/NAME``).
    albedo, normals, shaded, sketch : str or OraLayer
        Absolute paths of the inputs (or layers of an ``.ora`` file, found in a
        ``folder``: :class:`rgbnwarp.io.openraster.OraLayer`).
    mask : str, OraLayer or None
        The mask, if any.
    where : str
        Where the entry is in the manifest, for messages (``row 3``, ``frames[2]``).
    normals_y : {"up", "down"} or None
        What the row's folder says of its normal map (``report.json``), if anything.
    problem : str or None
        Why the row's ``folder`` gives no inputs (missing, no shaded picture, ...): the
        frame fails with this message and the others run.
    """

    index: int
    name: str
    albedo: str
    normals: str
    shaded: str
    sketch: str
    mask: str | None = None
    where: str = ""
    normals_y: str | None = None
    problem: str | None = None


@dataclass(frozen=True)
class FrameOptions:
    """How a batch reads, warps and writes every frame.

    Attributes
    ----------
    warp : rgbnwarp.warp.WarpOptions
        The warp options (the same as ``rgbnwarp warp``'s).
    colorspace : {"srgb", "linear", None}
        Encoding of 8/16-bit pictures (None: by file type, see
        :func:`rgbnwarp.io.load_rgbn`).
    normals_y : {"up", "down"} or None
        Frame of the normal maps (and of the written ``warped_normals``); None: what a
        frame's folder says (:attr:`Frame.normals_y`), else ``"up"``.
    float_arrays : bool
        Also write float32 ``.npy`` outputs.
    layers : bool
        Also write each frame's ``layers.ora`` (:func:`rgbnwarp.io.openraster.save_layers`).
    lighting : str or None
        Path of a light and material JSON (``rgbnwarp estimate-light --json``)
        used for every frame instead of each frame's strokes.
    """

    warp: WarpOptions = field(default_factory=WarpOptions)
    colorspace: str | None = None
    normals_y: str | None = None
    float_arrays: bool = False
    lighting: str | None = None
    layers: bool = False


@dataclass
class FrameOutcome:
    """What happened to one frame.

    Attributes
    ----------
    name, index, where : see :class:`Frame`.
    status : {"done", "skipped", "failed"}
        ``skipped``: already complete and ``resume`` was given.
    seconds : float
        Wall time of the frame's task (load, warp, write).
    message : str
        The error for a failed frame (one line), else empty.
    warnings : list of str
        Warnings the frame raised (fold-overs, clamped normals, ...).
    details : dict
        For done frames: ``mode``, ``n_values``, ``n_hermite``,
        ``folded_pixels``, ``min_det`` from the frame's report.
    worker : str
        Address of the worker that ran it (empty when unknown).
    """

    name: str
    index: int
    status: str
    seconds: float = 0.0
    message: str = ""
    warnings: list = field(default_factory=list)
    details: dict = field(default_factory=dict)
    worker: str = ""
    where: str = ""


@dataclass
class BatchReport:
    """The outcome of a batch, one :class:`FrameOutcome` per manifest entry, in manifest order."""

    frames: list
    out: Path
    seconds: float
    workers: int

    @property
    def failed(self):
        """Outcomes of the frames that failed."""
        return [f for f in self.frames if f.status == "failed"]

    def count(self, status) -> int:
        """Number of frames with this status."""
        return sum(f.status == status for f in self.frames)

    def table(self) -> str:
        """Plain-text summary table, one line per frame, then totals."""
        rows = [("frame", "status", "seconds", "samples", "folded px", "note")]
        for f in self.frames:
            d = f.details
            note = f.message or "; ".join(f.warnings)
            if len(note) > 90:
                note = note[:87] + "..."
            rows.append((f.name, f.status, f"{f.seconds:.2f}" if f.status == "done" else "",
                         str(d.get("n_values", "")), str(d.get("folded_pixels", "")), note))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1] for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 4)
        lines.append(f"{self.count('done')} done, {self.count('skipped')} skipped, "
                     f"{self.count('failed')} failed of {len(self.frames)} frames in "
                     f"{self.seconds:.1f} s ({self.workers} worker(s)); outputs in {self.out}/")
        return "\n".join(line.rstrip() for line in lines)


# -- the manifest ----------------------------------------------------------------------


def _clean(value):
    if value is None:
        return ""
    if not isinstance(value, str):
        raise TypeError
    return value.strip()


def read_manifest(path, *, sketch=None) -> list:
    """Read a batch manifest.

    Parameters
    ----------
    path : str or Path
        ``.csv``: a header row naming the columns, then one frame per row
        (blank rows and rows starting with ``#`` are skipped). ``.json``: a
        list of frame objects, or ``{"frames": [...], ...}`` whose other keys
        (any column, e.g. one ``"sketch"``) are defaults for every frame.
        Columns: ``albedo``, ``normals``, ``shaded``, ``sketch`` (required),
        ``mask``, ``name`` and ``folder`` (optional): a folder (or ``.ora`` file)
        whose pictures and ``sketch.json`` are found by name
        (:func:`rgbnwarp.io.inputs.resolve_inputs`) gives the columns the row leaves
        empty. Relative paths are relative to the manifest's folder.
    sketch : str or Path, optional
        One sketch for every frame (relative to the current folder); frames
        may then leave ``sketch`` out, and a frame's own ``sketch`` wins.

    Returns
    -------
    list of Frame
        In manifest order. ``name`` defaults to the folder's name, else the
        shaded file's stem (characters other than letters, digits, ``.``, ``_``, ``-``
        become ``_``). A row whose ``folder`` gives no inputs (missing, no shaded
        picture, ...) is a frame with ``problem`` set: it fails alone, like a row
        naming a missing file.

    Raises
    ------
    InputError
        For an unreadable manifest, an unknown or missing column, an empty
        required cell, a bad or repeated name; the message names the manifest
        and the row.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise InputError(f"manifest {path}: expected a .csv or .json file, got '{path.suffix}'")
    if path.exists() and not path.is_file():
        raise InputError(f"manifest {path}: is not a regular file; give the manifest file")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"manifest {path}: no such file; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"manifest {path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    entries = _csv_entries(path, text) if suffix == ".csv" else _json_entries(path, text)
    base = path.resolve().parent
    default_sketch = str(Path(sketch).resolve()) if sketch else None

    def resolve(value):
        return str((base / os.path.expanduser(value)).resolve())

    frames, problems, seen = [], [], {}
    for index, (where, entry) in enumerate(entries):
        unknown = sorted(set(entry) - set(COLUMNS))
        if unknown:
            problems.append(f"{where}: unknown column(s) {', '.join(unknown)} (known: {', '.join(COLUMNS)})")
            continue
        try:
            cells = {k: _clean(entry.get(k)) for k in COLUMNS}
        except TypeError:
            problems.append(f"{where}: every value must be a text (a path or a name)")
            continue
        paths = {k: resolve(cells[k]) if cells[k] else None
                 for k in ("albedo", "normals", "shaded", "sketch", "mask")}
        normals_y = problem = None
        if cells["folder"]:
            try:
                found = resolve_inputs(resolve(cells["folder"]), **paths)
            except InputError as exc:
                # the frame's own inputs (like a missing file in a row): that frame fails, the
                # others run (the manifest's own mistakes, below, stop the batch)
                problem = " ".join(str(exc).split())
            else:
                # .ora layers stay OraLayer objects (they travel to the workers as they are)
                paths = {k: (v if v is None or hasattr(v, "read_stored") else str(v))
                         for k, v in found.as_dict().items()}
                normals_y = found.normals_y
        missing = [k for k in REQUIRED_COLUMNS if not paths[k] and not (k == "sketch" and default_sketch)]
        if missing and problem is None:
            hint = " (or give one sketch for all with sketch=)" if "sketch" in missing else ""
            held = " (its folder holds none)" if cells["folder"] else ""
            problems.append(f"{where}: missing {', '.join(missing)}{held}{hint}")
            continue
        name = cells["name"]
        if name:
            if not _NAME_RE.match(name):
                problems.append(f"{where}: name {name!r} must start with a letter or digit and hold only "
                                "letters, digits, '.', '_', '-' (it becomes a folder name)")
                continue
        else:
            stem = Path(cells["folder"]).stem if cells["folder"] else Path(cells["shaded"]).stem
            name = re.sub(r"[^A-Za-z0-9._-]", "_", stem).lstrip("._-") or f"frame{index}"
            name = name[:200]
        if name in seen:
            problems.append(f"{where}: name {name!r} repeats {seen[name]}; give each frame a distinct "
                            "'name'")
            continue
        seen[name] = where
        frames.append(Frame(
            index=index, name=name, albedo=paths["albedo"], normals=paths["normals"],
            shaded=paths["shaded"], sketch=paths["sketch"] or default_sketch,
            mask=paths["mask"], where=where, normals_y=normals_y, problem=problem))
    if problems:
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise InputError(f"manifest {path}: " + "; ".join(problems[:5]) + more)
    if not frames:
        raise InputError(f"manifest {path}: lists no frames; add one row per frame")
    return frames


def _csv_entries(path, text):
    # comment lines become blank lines (which csv skips), so rows keep their line numbers
    lines = ["" if ln.lstrip().startswith("#") else ln for ln in text.splitlines()]
    if not any(ln.strip() for ln in lines):
        raise InputError(f"manifest {path}: is empty; write a header row ({', '.join(COLUMNS)}) and "
                         "one row per frame")
    entries, header = [], None
    try:
        reader = csv.reader(lines)
        for cells in reader:
            if not any(c.strip() for c in cells):
                continue
            if header is None:
                header = [h.strip() for h in cells]
                if len(set(header)) != len(header):
                    raise InputError(f"manifest {path}: the header names a column twice: "
                                     f"{', '.join(header)}")
                continue
            where = f"row {reader.line_num}"  # line number in the file (the header is a row too)
            if len(cells) > len(header):
                raise InputError(f"manifest {path}: {where} has more cells than the header "
                                 f"({len(header)}); quote paths that contain commas")
            entries.append((where, {h: v for h, v in zip(header, cells) if h}))
    except csv.Error as exc:
        raise InputError(f"manifest {path}: not valid CSV ({exc})") from None
    return entries


def _json_entries(path, text):
    try:
        data = json_loads(text)
    except JSONTextError as exc:
        raise InputError(f"manifest {path}: {exc}") from None
    defaults = {}
    if isinstance(data, dict):
        if not isinstance(data.get("frames"), list):
            raise InputError(f"manifest {path}: a JSON object manifest needs a 'frames' list")
        defaults = {k: v for k, v in data.items() if k != "frames"}
        if "name" in defaults:
            raise InputError(f"manifest {path}: 'name' cannot be a default for every frame")
        data = data["frames"]
    if not isinstance(data, list):
        raise InputError(f"manifest {path}: expected a list of frames or {{\"frames\": [...]}}")
    entries = []
    for k, item in enumerate(data):
        if not isinstance(item, dict):
            raise InputError(f"manifest {path}: frames[{k}] must be an object with the columns "
                             f"{', '.join(COLUMNS)}")
        entries.append((f"frames[{k}]", {**defaults, **item}))
    return entries


# -- one frame (runs on a worker) ------------------------------------------------------


_CORE_FILES = ("result.png", "color_warp.png", "seam.png", "uncovered.png")
_RGBN_FILES = ("warped_albedo.png", "warped_normals.png", "residue.png")


def frame_is_complete(folder) -> bool:
    """Whether ``folder`` holds a finished frame.

    It must hold a ``report.json`` that reads as a JSON object and every picture
    that such a run writes (``result.png``, ``color_warp.png``, ``seam.png``,
    ``uncovered.png``, and for relit or relighted frames ``warped_albedo.png``,
    ``warped_normals.png``, ``residue.png``), each a whole PNG file (its chunks and
    checksums intact, up to its end marker) of the size the report gives.
    """
    folder = Path(folder)
    try:
        if (folder / "report.json").stat().st_size > 16 << 20:
            return False
        report = json_loads((folder / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, JSONTextError):
        return False
    if not isinstance(report, dict):
        return False
    image = report.get("image") if isinstance(report.get("image"), dict) else {}
    size = (image.get("height"), image.get("width"))
    names = _CORE_FILES + (_RGBN_FILES if report.get("mode") != "color" else ())
    for name in names:
        path = folder / name
        try:
            if path.is_symlink() or not path.is_file():
                return False
            data = path.read_bytes()
            src = _formats.Source(data)
            if _formats.sniff(data[:8]) != ".png":
                return False
            header = _formats.read_header(src, ".png")
            _formats.check_structure(data, header)
        except (OSError, _formats.FormatError):
            return False
        if None not in size and (header.height, header.width) != size:
            return False
    return True


def _publish(res, dest: Path, options: FrameOptions, normals_y="up"):
    """Write the frame's outputs into ``dest`` all or nothing (staged beside it, then put in
    its place in one step: :func:`rgbnwarp.io.result.save_result`), with ``layers.ora`` when
    the batch asks for layers."""
    extra = None
    if options.layers:
        extra = {"layers.ora": lambda p: save_layers(res, p, normals_y=normals_y)}
    save_result(res, dest, float_arrays=options.float_arrays, normals_y=normals_y,
                extra=extra, label="frame folder")


def process_frame(frame: Frame, out, options: FrameOptions = FrameOptions()) -> FrameOutcome:
    """Load, warp and write one frame; the task each worker runs.

    Errors caused by the frame's inputs (:class:`~rgbnwarp.errors.RGBNWarpError`,
    and operating-system errors while reading or writing) are returned as a
    failed :class:`FrameOutcome`, not raised, so the batch goes on; anything
    else (a bug, memory exhaustion) propagates to the scheduler.

    Parameters
    ----------
    frame : Frame
    out : str or Path
        The batch's output folder; the frame goes to ``out / frame.name``.
    options : FrameOptions

    Returns
    -------
    FrameOutcome
    """
    t0 = time.perf_counter()
    worker = _worker_address()
    outcome = FrameOutcome(frame.name, frame.index, "done", worker=worker, where=frame.where)
    if frame.problem:
        outcome.status, outcome.message = "failed", frame.problem
        return outcome
    normals_y = _normals_y(frame, options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rgbn = load_rgbn(frame.albedo, frame.normals, frame.shaded, frame.mask,
                             colorspace=options.colorspace, normals_y=normals_y)
            drawing = S.load(frame.sketch)
            lighting = Lighting.load(options.lighting) if options.lighting else None
            try:
                if lighting is None and options.warp.relight and rgbn.has_normals:
                    lighting = _cached_lighting(frame, options, rgbn, drawing)
                    _warn_unsure(lighting)  # every frame that uses the (cached) estimate says so
                res = warp(rgbn, drawing, options.warp, lighting=lighting)
            except SketchError as exc:  # curve errors: say which sketch file
                if exc.source is None:
                    raise type(exc)(exc.problems, frame.sketch) from None
                raise
            except LightingError as exc:
                raise LightingError(f"{frame.sketch}: {exc}") from None
            _publish(res, Path(out) / frame.name, options, normals_y)
        except RGBNWarpError as exc:
            outcome.status, outcome.message = "failed", " ".join(str(exc).split())
        except OSError as exc:
            outcome.status = "failed"
            outcome.message = f"{exc.filename or out}: {exc.strerror or exc}"
        else:
            rep = res.report
            outcome.details = {k: rep.get(k) for k in ("mode", "n_values", "n_hermite", "folded_pixels",
                                                       "min_det")}
    outcome.warnings = [" ".join(str(w.message).split()) for w in caught]
    outcome.seconds = time.perf_counter() - t0
    return outcome


def _normals_y(frame, options):
    """The y axis of a frame's normal map: the batch's option, else its folder's, else up."""
    return options.normals_y or getattr(frame, "normals_y", None) or "up"


_LIGHT_CACHE = Recent(8)  # (picture identity, strokes) -> Lighting, per worker process


def _cached_lighting(frame, options, rgbn, drawing):
    """The light estimated from ``drawing``'s strokes, once per picture and strokes.

    Frames that share their input files (an animation of one picture, sketches
    that differ in their steps only) reuse one estimate: the key is the input
    files' paths, sizes and modification times, the decoding options and the
    strokes' JSON. None when the sketch has no light strokes (``warp`` then
    says what is missing)."""
    strokes = drawing.light
    if strokes is None or not (strokes.highlight or strokes.midtone):
        return None
    S.validate(drawing, rgbn.shape)  # the sketch's own errors first, as warp() gives them
    files = []
    for path in (frame.albedo, frame.normals, frame.shaded, frame.mask):
        if path is None:
            files.append(None)
            continue
        st = os.stat(path)
        # str(): a layer of an .ora file is named with its file and layer
        files.append((os.path.realpath(path), str(path), st.st_size, st.st_mtime_ns))
    key = (tuple(files), options.colorspace, _normals_y(frame, options), options.warp.light_method,
           options.warp.specular_color, options.warp.fit_light_color, S.dumps(S.Sketch([], strokes)))
    return _LIGHT_CACHE.get(key, lambda: estimate_light(rgbn, strokes, options.warp, warn=False))


def _warn_unsure(lighting):
    """The estimate's confidence warnings (a stroke to redraw) as RGBNWarpWarning."""
    for text in confidence_warnings(lighting):
        warnings.warn(text, RGBNWarpWarning, stacklevel=2)


def _worker_address():
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return ""


# -- the cluster -----------------------------------------------------------------------


def max_local_workers() -> int:
    """Most worker processes :func:`dask_client` starts on this machine: 4 per CPU core (at
    least 8); more only wait for the cores, each with its own memory (docs/limits.md)."""
    return max(8, 4 * (os.cpu_count() or 1))


@contextlib.contextmanager
def dask_client(workers=None, scheduler=None, *, processes=True):
    """A ``distributed.Client``: on an existing scheduler, or on a new LocalCluster.

    Parameters
    ----------
    workers : int, optional
        Worker processes of the local cluster (one thread each); default: the
        number of CPU cores (at most 8). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler
        (``tcp://HOST:PORT``); the client connects to it and leaves it running.
    processes : bool
        Local cluster only: worker processes (default; the pipeline's compiled
        loops hold the GIL) or threads of this process.

    Yields
    ------
    client : distributed.Client

    Raises
    ------
    InputError
        When the scheduler cannot be reached, or ``workers`` is not positive or more than
        :func:`max_local_workers`.
    """
    if scheduler:
        client = _connect(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    n = workers if workers is not None else min(os.cpu_count() or 1, 8)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"workers={workers}: must be a positive whole number")
    most = max_local_workers()
    if n > most:  # each is a process of its own: a million would never start
        raise InputError(f"workers={workers}: at most {most} worker processes on this machine (4 per "
                         f"CPU core, {os.cpu_count() or 1} cores); for more, start a Dask cluster "
                         "and give scheduler=")
    # One thread per worker; the pipeline's parallel (Numba) loops share the cores between
    # the workers instead of each starting one thread per core.
    numba_threads = str(max(1, (os.cpu_count() or 1) // n))
    kwargs = {"env": {"NUMBA_NUM_THREADS": numba_threads, "OPENBLAS_NUM_THREADS": "1"}} if processes else {}
    # silence_logs: the cluster's own chatter (shutdown, cancelled tasks on Ctrl-C, and the
    # ERROR lines and tracebacks of a worker that died and whose frame was retried) is not
    # the user's business; frame failures are reported by the batch itself, one line each.
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL + 1)  # a failed start is reported below, in one line
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=processes,
                               dashboard_address=":0", silence_logs=logging.CRITICAL, **kwargs)
    except Exception as exc:  # noqa: BLE001 - distributed raises many kinds here
        raise InputError(f"cannot start a local Dask cluster of {n} worker(s) "
                         f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]}); try fewer "
                         "workers=, or start one with 'dask scheduler' and give scheduler=") from None
    finally:
        quiet.setLevel(level)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


_ADDRESS_RE = re.compile(r"^tcp://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")

HANDSHAKE_TIMEOUT = 20.0
"""Seconds ``scheduler=`` waits in all for the connection and the scheduler's first answer."""


def _connect(scheduler):
    """A Client on ``scheduler``, or an InputError within :data:`HANDSHAKE_TIMEOUT` seconds.

    The connect timeout of ``distributed`` does not cover the handshake: a socket
    that accepts and never answers would hang the command, and a server of
    another protocol (an HTTP port) makes it read a garbage frame length. The
    connection is therefore made in a helper thread that is abandoned when it
    takes too long, and every failure becomes one line.
    """
    m = _ADDRESS_RE.match(str(scheduler))
    if not m or not 1 <= int(m.group(2)) <= 65535:
        scheme = str(scheduler).split("://", 1)[0] + "://" if "://" in str(scheduler) else ""
        why = (f"the {scheme} transport is not supported" if scheme and scheme != "tcp://"
               else "expected an address like tcp://HOST:PORT (port 1 to 65535)")
        raise InputError(f"scheduler={scheduler}: {why}; give the tcp:// address 'dask "
                         "scheduler' prints, or leave scheduler= out to run on a local cluster")
    box = {}

    def attempt():
        try:
            box["client"] = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except BaseException as exc:  # noqa: BLE001 - reported in the calling thread
            box["error"] = exc

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL + 1)
    try:
        thread = threading.Thread(target=attempt, name="rgbnwarp-connect", daemon=True)
        thread.start()
        thread.join(HANDSHAKE_TIMEOUT)
    finally:
        quiet.setLevel(level)
    hint = ("start one with 'dask scheduler' and 'dask worker', or leave scheduler= out to run "
            "on a local cluster")
    if "client" in box:
        return box["client"]
    if thread.is_alive():
        raise InputError(f"scheduler={scheduler}: accepted the connection but gave no Dask "
                         f"answer within {HANDSHAKE_TIMEOUT:g} s (is it a dask scheduler?); {hint}")
    exc = box.get("error")
    if isinstance(exc, (OSError, TimeoutError)):
        raise InputError(f"scheduler={scheduler}: cannot connect ({exc}); {hint}") from None
    if isinstance(exc, KeyboardInterrupt):
        raise exc
    raise InputError(f"scheduler={scheduler}: did not answer as a Dask scheduler "
                     f"({type(exc).__name__}: {' '.join(str(exc).split())[:160]}); {hint}") from None


def _task_failure(exc):
    """One line for a frame's task that raised outside :func:`process_frame`'s own reports."""
    if type(exc).__name__ == "KilledWorker":
        return ("the worker process running it died each time it was tried (killed, or out of "
                "memory); run it alone with 'rgbnwarp warp' to see why")
    return f"{type(exc).__name__}: {' '.join(str(exc).split())[:300]}"


def _check_frame_folders(frames, out: Path, manifest=None):
    """Refuse, before any work, frame folders that hold or replace the batch's own inputs."""
    inputs = [p for f in frames for p in (f.albedo, f.normals, f.shaded, f.sketch, f.mask) if p]
    if manifest is not None:
        inputs.append(str(manifest))
    root = out.resolve()
    for f in frames:
        dest = root / f.name
        for p in inputs:
            rp = Path(p).resolve()
            if rp == dest or dest in rp.parents:
                raise InputError(f"out={out}: frame {f.name} ({f.where}) would be written to "
                                 f"{out / f.name}, which holds the input {p}; write the batch to "
                                 "another folder (e.g. out=results)")
        check_output_folder(out / f.name, OUTPUT_NAMES, protect=inputs,
                            label=f"out={out}: frame {f.name}'s folder")


def _clean_stale(out: Path, names):
    """Recover or remove what an interrupted run left for these frames: its staging folders
    (:func:`rgbnwarp._shared.atomic.recover`, and ``.NAME.*.part`` of earlier versions). Called
    holding the batch's lock on ``out``."""
    for name in names:
        _atomic.recover(out / name)
        for stale in out.glob(f".{glob.escape(name)}.*.part"):
            if stale.is_dir() and ".rgbnwarp" not in stale.name:
                shutil.rmtree(stale, ignore_errors=True)


def run_batch(manifest, out, *, workers=None, scheduler=None, client=None, resume=False,
              options: FrameOptions = FrameOptions(), sketch=None, progress=True,
              on_frame=None) -> BatchReport:
    """Warp every frame of a manifest, one Dask task per frame.

    Parameters
    ----------
    manifest : str, Path or list of Frame
        A manifest file (:func:`read_manifest`) or frames already read.
    out : str or Path
        Output folder; frame NAME goes to ``out/NAME/`` (the files of
        ``rgbnwarp warp``).
    workers, scheduler :
        Where to run: see :func:`dask_client`.
    client : distributed.Client, optional
        Use this client (and its cluster) instead.
    resume : bool
        Skip frames whose folder is already complete (:func:`frame_is_complete`);
        without it every frame is recomputed and replaced.
    options : FrameOptions
    sketch : str or Path, optional
        One sketch for all frames (see :func:`read_manifest`).
    progress : bool
        Show a progress bar on stderr.
    on_frame : callable, optional
        Called in this process with each :class:`FrameOutcome` as it arrives.

    Returns
    -------
    BatchReport
        Every frame's outcome; the caller decides what a failure means (the
        CLI exits with status 2).

    Raises
    ------
    InputError
        For a bad manifest, output folder or scheduler (before any frame runs).
    KeyboardInterrupt
        Passed on after the pending frames are cancelled; completed frames stay
        (run again with ``resume=True``).
    """
    t0 = time.perf_counter()
    frames = manifest if isinstance(manifest, list) else read_manifest(manifest, sketch=sketch)
    if not str(out).strip():
        raise InputError("out='': give the name of the output folder")
    out = Path(out)
    _atomic.check_name(out, "out=")
    if out.exists() and not out.is_dir():
        raise InputError(f"out={out}: exists and is not a folder; choose a folder name")
    _check_frame_folders(frames, out, None if isinstance(manifest, list) else manifest)
    n_workers = 0
    created = not out.exists()
    with contextlib.ExitStack() as stack:
        # one batch per output folder, from the first check to the last frame
        stack.enter_context(_atomic.output_lock(out, label="out="))
        if out.is_dir():
            _clean_stale(out, [f.name for f in frames])
            _check_frame_folders(frames, out, None if isinstance(manifest, list) else manifest)
        outcomes = {}
        todo = []
        for f in frames:
            if f.problem:  # its folder gave no inputs: reported with the others' outcomes
                outcomes[f.index] = FrameOutcome(f.name, f.index, "failed", message=f.problem,
                                                 where=f.where)
            elif resume and frame_is_complete(out / f.name):
                outcomes[f.index] = FrameOutcome(f.name, f.index, "skipped", message="", where=f.where)
            else:
                todo.append(f)
        if todo and client is None:
            client = stack.enter_context(dask_client(workers, scheduler))
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"out={out}: cannot create the folder ({exc.strerror})") from None
        bar = stack.enter_context(tqdm(total=len(frames), initial=len(frames) - len(todo),
                                       unit="frame", file=sys.stderr, disable=not progress,
                                       desc="rgbnwarp batch", dynamic_ncols=True))
        if on_frame is not None:
            for outcome in outcomes.values():
                on_frame(outcome)
        if todo:
            n_workers = _submit_all(client, todo, out, options, outcomes, bar, on_frame)
        _clean_stale(out, [f.name for f in frames])
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # every frame failed: leave no empty output folder behind
    ordered = [outcomes[f.index] for f in frames]
    return BatchReport(ordered, out, time.perf_counter() - t0, n_workers)


def _submit_all(client, todo, out, options, outcomes, bar, on_frame):
    """Submit one task per frame, collect the outcomes as they finish; return the worker count."""
    run_id = uuid.uuid4().hex[:8]
    futures = {}
    for f in todo:
        fut = client.submit(process_frame, f, str(out), options, pure=False,
                            key=f"rgbnwarp-frame-{f.index}-{run_id}")
        futures[fut.key] = (fut, f)
    seen_workers = set()
    try:
        for fut in as_completed([fu for fu, _ in futures.values()]):
            frame = futures[fut.key][1]
            if fut.status == "finished":
                outcome = fut.result()
            else:
                outcome = FrameOutcome(frame.name, frame.index, "failed", where=frame.where,
                                       message=_task_failure(fut.exception()))
            if outcome.worker:
                seen_workers.add(outcome.worker)
            outcomes[frame.index] = outcome
            fut.release()
            bar.update(1)
            if outcome.status == "failed":
                bar.write(f"rgbnwarp: frame {frame.name} ({frame.where}) failed: {outcome.message}",
                          file=sys.stderr)
            if on_frame is not None:
                on_frame(outcome)
    except BaseException:
        client.cancel([fu for fu, _ in futures.values()])
        raise
    try:
        return max(len(client.scheduler_info().get("workers", {})), len(seen_workers))
    except (OSError, TimeoutError):
        return len(seen_workers)
