"""The page's work in the editor: the sketch file, the autosave, and two tabs' changes.

:class:`SketchWork` is the part of :class:`~rgbnwarp.apps.server.session.EditorSession`
that reads and writes sketches: the ``--sketch`` file read at start and written by Save,
the page's current work autosaved after every change and taken up again at the next
start, and the work's revision, which tells a page (browser tab) that another one
changed the work since it read it (:class:`WorkConflict`, HTTP 409). A file that is not
a sketch is never written over (:func:`sketch_file_problem`).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from ... import sketch as sketch_mod
from ..._shared.atomic import atomic_write_text
from ...errors import InputError, SketchError
from ..._shared.jsonsafe import JSONTextError, loads as json_loads

__all__ = ["SketchWork", "WorkConflict", "sketch_file_problem", "MAX_CURRENT_BYTES", "OPENED"]


#: Largest current-sketch record the page may store (JSON text, bytes).
MAX_CURRENT_BYTES = 16 * 1024 * 1024


#: Largest file Save or the autosave will read to tell whether it is a sketch (bytes).
_SKETCH_PROBE_BYTES = 64 * 1024 * 1024


def sketch_file_problem(path):
    """Why the editor must not write over ``path``, or None when it may.

    It may when nothing is there, when the file is empty, or when it holds a
    sketch (a JSON object with ``"format": "rgbnwarp.sketch"``, valid or not: a
    sketch with problems is still the user's sketch, and Save writes a better
    one). Anything else (notes, a picture, a sketch file's folder) is the user's
    and is never replaced.

    Returns
    -------
    str or None
        The reason, naming the path and the fix.
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return None
    if not path.is_file():
        return (f"{path}: is not a regular file (a folder, FIFO or device); the editor writes the "
                "sketch only to a sketch file (.json)")
    size = path.stat().st_size
    if size == 0:
        return None
    what = f"{path}: exists and is not a sketch file"
    fix = ("; the editor never replaces it. Download the sketch instead, or start the editor with "
           "--sketch naming a new .json file")
    if size > _SKETCH_PROBE_BYTES:
        return f"{what} (it is {size / 2**20:.0f} MiB)" + fix
    try:
        text = path.read_bytes().decode("utf-8")
        data = json_loads(text)
    except JSONTextError as exc:
        if text.lstrip().startswith("{") and sketch_mod.FORMAT in text:
            # a sketch with a typo: where it is, as 'warp' says it (not "download instead")
            return (f"{path}: {exc}; fix the sketch file there (Save never replaces a file it "
                    "cannot read), or start the editor with --sketch naming a new .json file")
        return f"{what} (it is not JSON text)" + fix
    except (UnicodeDecodeError, ValueError, RecursionError):
        return f"{what} (it is not JSON text)" + fix
    except OSError as exc:
        return f"{path}: cannot be read ({exc.strerror or exc}); the editor does not write over it"
    if not isinstance(data, dict) or data.get("format") != sketch_mod.FORMAT:
        return f"{what} (JSON without \"format\": \"{sketch_mod.FORMAT}\")" + fix
    return None


class WorkConflict(Exception):
    """Another page (browser tab) changed the work since this page read it (HTTP 409).

    Attributes
    ----------
    revision : int
        The work's revision now.
    writer : str
        Who made it (a page's client id, or ``"(opened pictures)"``).
    """

    def __init__(self, revision, writer):
        super().__init__("another tab changed this work since this page read it: load its version "
                         "or keep this tab's (the page asks)")
        self.revision, self.writer = revision, writer


#: The writer of a revision made by opening other pictures (not a page's change of the sketch).
OPENED = "(opened pictures)"


class SketchWork:
    """Sketch files and the page's current work, for :class:`~rgbnwarp.apps.server.session.EditorSession`.

    A mixin: the session calls :meth:`_init_work` when it is made and :meth:`_forget_work`
    when other pictures are opened; it provides ``rgbn`` (the open picture, or None),
    ``_picture_folder`` (where the pictures named by the user live, or None) and
    ``require_open()``.
    """

    def _init_work(self, sketch_path):
        self.sketch_path = Path(sketch_path) if sketch_path else None
        self.initial_sketch = None
        self.initial_problems = []
        # the page's work (current, revision, autosave): its own lock, so that an autosave or a
        # Save never waits for an Apply that holds the computing lock
        self._meta = threading.RLock()
        self._autosave_checked = None
        self.current = None                 # the page's work: {"sketch", "state", "saved_text"} (see set_current)
        self.restored_from = None           # the autosave file the current work was read from at start
        self._page_sketch = (-1, None)      # (seq, sketch JSON object) the page sent last
        # The work's revision: +1 at every change a page sends and when other pictures are
        # opened; with who made it, so that a page working on an older one is told (WorkConflict).
        self.revision = 0
        self.writer = None

    def _forget_work(self):
        """Other pictures were opened: the old work stays in its autosave file only."""
        self.current = None
        self._page_sketch = (-1, None)
        self.restored_from = None
        # a page still working on the old picture must hear of it before it writes again
        self.revision += 1
        self.writer = OPENED

    def load_initial_sketch(self):
        """Read the user-named sketch file when it exists (problems are kept for the page)."""
        self.initial_sketch, self.initial_problems = None, []
        if self.sketch_path is None or not self.sketch_path.is_file():
            return
        try:
            text = self.sketch_path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            self.initial_problems = [f"{self.sketch_path}: cannot read it ({exc})"]
            return
        try:
            self.initial_sketch = self.sketch_to_json(self.parse_sketch(text, source=str(self.sketch_path)))
        except SketchError as exc:
            self.initial_problems = list(exc.problems)

    # -- the page's current work, autosaved ------------------------------------------------

    @property
    def autosave_path(self):
        """Where the page's current sketch is autosaved: ``NAME.autosave.json`` beside the
        ``--sketch`` file, else ``sketch.autosave.json`` beside the pictures named on the
        command line; None (kept in memory only) for uploads and the demo."""
        if self.sketch_path is not None:
            return self.sketch_path.with_name(self.sketch_path.stem + ".autosave.json")
        if self._picture_folder is not None:
            return self._picture_folder / "sketch.autosave.json"
        return None

    def check_revision(self, client, base):
        """Raise :class:`WorkConflict` when ``client`` works on revision ``base`` but another page
        (or opening other pictures) made a newer one. ``base`` None: no check (Python callers)."""
        if base is None:
            return
        if isinstance(base, bool) or not isinstance(base, int):
            raise InputError(f"base: the revision the page works on must be an integer, got {base!r}")
        if base != self.revision and self.writer not in (None, client):
            raise WorkConflict(self.revision, self.writer)

    def set_current(self, record, *, client=None, base=None):
        """Keep the page's current work and autosave its sketch (atomically).

        Parameters
        ----------
        record : dict
            ``{"sketch": the sketch file object (may be unfinished), "state": the page's
            model state (opaque here), "saved_text": what the page last saved (opaque),
            "seq": the page's change counter (optional)}``. The page sends it after
            every change; a reloaded page gets it back from :meth:`info`, so no work
            is lost by reloading, and :meth:`page_sketch` gives the sketch to Python
            (:class:`rgbnwarp.apps.notebook.Editor`). A record older (by ``seq``) than one
            already kept is ignored: changes may arrive out of order.
        client : str, optional
            The page sending it (its client id).
        base : int, optional
            The revision the page's work started from (:attr:`revision` when it
            read the work or last wrote it).

        Returns
        -------
        dict
            ``{"autosaved": path or None, "revision": int}``.

        Raises
        ------
        WorkConflict
            When another page changed the work since revision ``base``: nothing is
            written (the page offers to load the other's version or keep its own,
            which it then sends with ``base`` = the new revision).
        InputError
            When the autosave file exists and is not a sketch (it is never replaced).
        """
        self.require_open()
        if not isinstance(record, dict) or not isinstance(record.get("sketch"), dict):
            raise InputError("current sketch: send {\"sketch\": <the sketch file's object>, \"state\": ...}")
        seq = record.get("seq")
        if seq is not None and (not isinstance(seq, int) or isinstance(seq, bool)):
            raise InputError(f"current sketch: seq must be an integer, got {seq!r}")
        text = json.dumps(record)
        if len(text) > MAX_CURRENT_BYTES:
            raise InputError(f"current sketch: larger than {MAX_CURRENT_BYTES // 2**20} MiB; save it to a file")
        path = self.autosave_path
        with self._meta:
            shown = str(path) if path is not None else None
            last = self._page_sketch[0]
            if seq is not None and seq < last and self.writer == client:
                return {"autosaved": shown, "revision": self.revision}
            self.check_revision(client, base)
            if path is not None and path != self._autosave_checked:
                problem = sketch_file_problem(path)
                if problem:
                    raise InputError(f"autosave: {problem}")
                self._autosave_checked = path
            if path is not None:
                atomic_write_text(path, json.dumps(record["sketch"], indent=1) + "\n")
            self._page_sketch = (seq if seq is not None else last + 1, record["sketch"])
            self.current = {k: record.get(k) for k in ("sketch", "state", "saved_text")}
            self.revision += 1
            self.writer = client
            return {"autosaved": shown, "revision": self.revision}

    def restore_autosave(self):
        """Take up the work autosaved by an earlier run when it is newer than the sketch file.

        Called at start (after the pictures and :meth:`load_initial_sketch`). The
        autosave holds the page's sketch even when unfinished (it is not checked
        here; the page shows its problems)."""
        path = self.autosave_path
        if path is None or not path.is_file() or self.rgbn is None:
            return
        if self.sketch_path is not None and self.sketch_path.is_file() \
                and self.sketch_path.stat().st_mtime >= path.stat().st_mtime:
            return
        try:
            obj = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return  # a broken autosave is not the user's file: start from the sketch
        if isinstance(obj, dict) and isinstance(obj.get("steps", []), list):
            self.current = {"sketch": obj, "state": None, "saved_text": None}
            self.restored_from = str(path)

    # -- sketches --------------------------------------------------------------------

    def parse_sketch(self, text, *, source=None):
        """Parse and validate sketch JSON text against the open picture's size.

        ``source`` (a file name) is prefixed to the error's message, not to its problems."""
        shape = self.rgbn.shape if self.rgbn is not None else None
        return sketch_mod.loads(text, source=source, shape=shape)  # one validation, with the size

    def sketch_from_json(self, obj):
        if not isinstance(obj, dict):
            raise SketchError(["sketch: must be a JSON object (the sketch file's form)"])
        return self.parse_sketch(json.dumps(obj))

    @staticmethod
    def sketch_to_json(sk):
        return json.loads(sketch_mod.dumps(sk))

    def page_sketch(self):
        """``{"seq", "sketch"}``: the page's last sketch; before the page sent one, the
        sketch it opened with (``seq`` -1; ``sketch`` None when there was none)."""
        seq, obj = self._page_sketch
        if obj is None:
            obj = self.initial_sketch
        return {"seq": seq, "sketch": obj}

    @staticmethod
    def sketch_text(sk):
        """The canonical sketch file text of ``sk`` (validated), nothing written."""
        return sketch_mod.dumps(sk)

    def save_sketch(self, sk, *, client=None, base=None):
        """Canonical text of ``sk``; written to the user-named sketch file when there is one.

        Returns
        -------
        (str, str or None)
            The text, and the path it was written to (None: no sketch file, the
            page offers the text as a download).

        Raises
        ------
        InputError
            When the sketch file exists and is not a sketch (:func:`sketch_file_problem`):
            it is never replaced.
        WorkConflict
            When another page changed the work since revision ``base``.
        """
        text = sketch_mod.dumps(sk)
        written = None
        with self._meta:
            self.check_revision(client, base)
            if self.sketch_path is not None:
                problem = sketch_file_problem(self.sketch_path)
                if problem:
                    raise InputError(f"Save: {problem}")
                atomic_write_text(self.sketch_path, text)
                written = str(self.sketch_path.resolve())
        return text, written
