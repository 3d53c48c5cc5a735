"""The sketch editor inside a notebook: the ``rgbnwarp edit`` page in a frame, its sketch back in Python.

::

    ed = Editor(rgbn)          EditorSession.open_rgbn (the buffers as they are, no files)
                               + the editor's server (server.create_app, uvicorn) in a daemon thread
    ed                         _repr_html_: an IPython.display.IFrame of ed.url (the page + its token)
    ed.sketch                  GET /api/sketch/current (the page sends its sketch after each change)
                               -> sketch.loads -> sketch.validate against the picture -> Sketch
    ed.close()                 stops the server, removes the session's temporary folder; also at
                               interpreter exit (a kernel restart or shutdown), or ``with Editor(...)``
    Editor.close_all()         every editor still open (a cell run twice leaves the first one open)

Why a frame of the existing editor and not a widget library (anywidget, ipywidgets):
the page, its server and their tests stay the one editor, and nothing beyond
IPython is needed; the price is that the browser showing the notebook must
reach the kernel's machine at ``127.0.0.1:<port>`` (a local Jupyter or VS Code;
for a remote kernel forward that port as well, e.g. ``Editor(rgbn, port=8765)``
and ``ssh -L 8765:127.0.0.1:8765``).

Public: :class:`Editor`, :data:`LOCAL_FRAME_ANCESTORS`.

Conventions: sketches in image pixels ``(x, y)`` = (column, row), y down, as
everywhere in rgbnwarp (:mod:`rgbnwarp.sketch`).
"""

from __future__ import annotations

import atexit
import html
import json
import threading
import time
import urllib.error
import urllib.request
import weakref

from ..errors import InputError
import uvicorn
from .server import bind, create_app, server_config
from .server.session import EditorSession
from .. import sketch as S
from ..warp.options import WarpOptions
from ..warp.run import as_rgbn, as_sketch

__all__ = ["Editor", "LOCAL_FRAME_ANCESTORS"]

#: Pages that may show the editor in a frame (CSP ``frame-ancestors``): notebooks served from
#: this machine (Jupyter, VS Code's webviews). The page does nothing without its token.
LOCAL_FRAME_ANCESTORS = ("'self' http://localhost:* http://127.0.0.1:* "
                         "https://localhost:* https://127.0.0.1:* vscode-webview: vscode-file:")

_START_SECONDS = 60.0


class Editor:
    """The sketch editor on an RGBN image, shown in the notebook; ``.sketch`` is what was drawn.

    Parameters
    ----------
    rgbn : RGBNImage or (H, W, 3) float array
        The picture to draw on (a plain array: colour-only warping), kept in
        memory as it is: the editor's Apply runs :func:`rgbnwarp.warp.warp`
        on exactly these buffers.
    sketch : Sketch or path, optional
        The sketch the page opens with (validated against the picture).
    name : str
        Shown in the page's title.
    height : int
        Height of the frame in the notebook (pixels).
    port : int
        0 (default) picks a free port; a fixed port helps forwarding it.
    preview_side : int
        Longer side of the reduced picture of the live preview.
    frame_ancestors : str
        CSP sources allowed to frame the page (default :data:`LOCAL_FRAME_ANCESTORS`;
        add your notebook server's origin when it is not local).
    options : rgbnwarp.warp.WarpOptions, optional
        The warp options the previews and Apply start from (the page's controls change some).
    depth : {"keep", "scale"}, optional
        The depth model the page's menu starts with (over ``options``; docs/depth.md).

    Attributes
    ----------
    url : str
        The page's address with its access token (open it in a browser tab too).
    session : rgbnwarp.apps.server.EditorSession

    Examples
    --------
    >>> ed = Editor(rgbn)          # doctest: +SKIP
    >>> ed                         # the editor, in the notebook  # doctest: +SKIP
    >>> res = rgbnwarp.warp(rgbn, ed.sketch)  # doctest: +SKIP
    >>> ed.close()                 # doctest: +SKIP
    """

    _open: "weakref.WeakSet[Editor]"

    def __init__(self, rgbn, sketch=None, *, name="notebook", height=760, port=0,
                 preview_side=256, frame_ancestors=LOCAL_FRAME_ANCESTORS, options=None, depth=None):
        rgbn = as_rgbn(rgbn)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InputError(f"port must be a port number (0 to 65535; 0: any free port), got {port!r}")
        if isinstance(height, bool) or not isinstance(height, int) or height < 200:
            raise InputError(f"height must be a whole number of pixels, at least 200, got {height!r}")
        if sketch is not None:
            sketch = as_sketch(sketch)
            S.validate(sketch, rgbn.shape)
        self.height = height
        self._closed = False
        self._last = None
        opts = WarpOptions.build(options, **({} if depth is None else {"depth": depth}))  # checked
        self.session = EditorSession(preview_side=preview_side, options=opts)
        try:
            self.session.open_rgbn(rgbn, str(name))
            if sketch is not None:
                self.session.initial_sketch = self.session.sketch_to_json(sketch)
            try:
                self._sock = bind("127.0.0.1", port)
            except OSError as exc:
                raise InputError(f"port {port}: cannot listen on 127.0.0.1 ({exc.strerror}); choose "
                                 "another port, or 0 for any free one") from None
            self._app = create_app(self.session, frame_ancestors=frame_ancestors)
            self._server = uvicorn.Server(server_config(self._app))  # the editor's timeouts and limits
            self._thread = threading.Thread(target=self._run, name="rgbnwarp-editor", daemon=True)
            self._error = None
            self._thread.start()
            deadline = time.monotonic() + _START_SECONDS
            while not self._server.started:
                if not self._thread.is_alive() or time.monotonic() > deadline:
                    raise InputError(f"the editor's server did not start ({self._error or 'no answer'})")
                time.sleep(0.02)
        except BaseException:
            self._shutdown()
            raise
        port = self._sock.getsockname()[1]
        self._base = f"http://127.0.0.1:{port}"
        self.url = f"{self._base}/?token={self._app.state.token}"
        atexit.register(self.close)
        Editor._open.add(self)
        # load the compiled kernels while the page opens (as `rgbnwarp edit` does)
        threading.Thread(target=self._warm_up, name="rgbnwarp-editor-warm-up", daemon=True).start()

    # -- the server's thread -----------------------------------------------------------------

    def _run(self):
        try:
            self._server.run(sockets=[self._sock])
        except BaseException as exc:  # reported by __init__ when it happens at start
            self._error = f"{type(exc).__name__}: {exc}"

    def _warm_up(self):
        try:
            self.session.warm_up()
        except Exception:  # pragma: no cover - only costs the first preview its compile time
            pass

    # -- what users call -----------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called (the page no longer answers)."""
        return self._closed

    @property
    def sketch(self):
        """The sketch the page holds now, as a :class:`rgbnwarp.sketch.Sketch`.

        Fetched from the editor's server, which the page tells after each
        change (a stroke, undo, a loaded file). After :meth:`close`, the last
        one the page sent. Nothing drawn yet: an empty ``Sketch()``.

        Raises
        ------
        SketchError
            When the drawing is not a usable sketch yet (say, an ROI without a
            target curve), with the problems the page also lists.
        """
        obj = self._fetch() if not self._closed else self.session.page_sketch()
        data = obj.get("sketch")
        if not isinstance(data, dict) or not (data.get("steps") or data.get("light")):
            return S.Sketch()  # nothing drawn yet (a sketch file cannot be empty; this can)
        sk = S.loads(json.dumps(data), source="the editor's sketch")
        S.validate(sk, self.session.rgbn.shape, source="the editor's sketch")
        return sk

    def _fetch(self):
        req = urllib.request.Request(f"{self._base}/api/sketch/current",
                                     headers={"X-RGBNWarp-Token": self._app.state.token})
        try:
            with urllib.request.urlopen(req, timeout=30) as answer:
                return json.loads(answer.read().decode("utf-8"))
        except (urllib.error.URLError, OSError) as exc:
            raise InputError(f"the editor at {self._base} does not answer ({exc}); start a new "
                             "Editor") from None

    def close(self):
        """Stop the server and remove the session's temporary folder (idempotent)."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        Editor._open.discard(self)
        self._shutdown()

    @classmethod
    def close_all(cls):
        """Close every editor still open in this interpreter; returns how many were."""
        editors = list(cls._open)
        for ed in editors:
            ed.close()
        return len(editors)

    def _shutdown(self):
        server = getattr(self, "_server", None)
        thread = getattr(self, "_thread", None)
        if server is not None:
            server.should_exit = True
        if thread is not None and thread.is_alive():
            thread.join(10)
        sock = getattr(self, "_sock", None)
        if sock is not None:
            sock.close()
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"Editor({'closed' if self._closed else self.url})"

    def _repr_html_(self):
        if self._closed:
            return "<p><i>rgbnwarp editor: closed (start a new Editor to draw again)</i></p>"
        try:
            from IPython.display import IFrame
        except ImportError:  # pragma: no cover - notebooks always have IPython
            return (f"<iframe src='{html.escape(self.url)}' width='100%' height='{self.height}' "
                    "frameborder='0'></iframe>")
        return IFrame(self.url, width="100%", height=self.height)._repr_html_()


Editor._open = weakref.WeakSet()
