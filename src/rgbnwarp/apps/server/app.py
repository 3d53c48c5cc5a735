"""The editor's web application (FastAPI): the page, its files, and the API it calls.

Security model (docs/security.md): the server binds to 127.0.0.1 unless told
otherwise, and every ``/api`` call must carry the session's random access token
(header ``X-RGBNWarp-Token``, or ``?token=`` in the URL). Before the application
sees a request, :class:`_Guard` refuses one whose ``Host`` header names none of the
allowed names (DNS rebinding), a state-changing one (POST, PUT, PATCH, DELETE) whose
``Origin`` is not the editor's own, an ``/api`` one without the right token (401/403,
before a byte of its body is read), and one whose declared body is over its limit
(413); it then counts the body as it is read, refusing it (413) the moment it passes
the limit (:data:`MAX_REQUEST_BYTES`, or the upload limit for uploads) and timing it
out (408) when it stops arriving. The page and its static files carry no data and
need no token. Static files are served from a fixed list of the package's files, so
a path from the client never reaches the file system; uploads are stored under names
the server chooses (see :class:`~rgbnwarp.apps.server.session.EditorSession`). Previews,
Apply and every other computation run in worker threads, never on the event loop's
thread, so that one slow request never holds up the others.

API (JSON unless said otherwise; errors are ``{"error": text, "problems": [...]}``
with status 422 for a problem the user can fix, 401/403 for a missing/wrong
token or a refused Host/Origin, 404 for unknown things, 408 for a body that stopped
arriving, 413 for oversized bodies and uploads):

``GET /api/session``                      what is open (size, name, sketch from --sketch, the current work)
``PUT /api/sketch/current``               ``{sketch, state, saved_text, seq, base}``: the page's work (autosaved);
                                          409 ``{revision, writer}`` when another tab changed it since ``base``
``GET /api/image/{layer}.png``            input layer: original, albedo, normals, mask
``POST /api/open/demo``                   open the bundled demo scene
``POST /api/upload/reset``                forget earlier uploads
``PUT /api/upload/{slot}?filename=N``     raw file body; slot: shaded, albedo, normals, mask
``POST /api/open/upload``                 ``{colorspace, normals_y}``: open the uploads
``POST /api/sketch/parse``                sketch file text -> ``{sketch, problems}``
``POST /api/sketch/save``                 ``{sketch, base?, download?}`` -> canonical ``{text, filename, path}``
                                          (path: the file written; null when there is none, or with
                                          ``download``: nothing written, the page downloads the text)
``GET /api/sketch/revision``              ``{revision, writer}``: the work's revision (another tab's change)
``POST /api/jobs/apply``                  Apply's body -> ``{id, state, stage, fraction, ...}``: Apply in a thread
``GET /api/jobs/{id}``                    its progress; once done its ``answer`` (what ``/api/apply`` returns)
``POST /api/jobs/{id}/cancel``            stop it at the pipeline's next stage
``GET /api/sketch/current``               ``{seq, sketch}``: the page's last sketch (``rgbnwarp.apps.notebook``)
``POST /api/preview`` / ``/api/apply``    ``{sketch, view, light_direction?, image_format?}`` -> result
``GET /api/view/{result}/{view}.png``     one view of a kept result
``POST /api/normals/estimate``            ``{mask_png | silhouette, sketch?, profile?, refine?}``: no normal
                                          map -> estimated normals and albedo become the open RGBN image

A result is JSON with the view's PNG (base64); with ``"image_format": "raw"``
(the page's live preview: nothing to encode or decode) it is one binary frame
(``application/octet-stream``): a little-endian uint32 N, N bytes of UTF-8 JSON
(the same object without ``png``, plus ``width`` and ``height``; its report also
``server_clock``: [received, answered], Unix ms), then the
picture's ``height * width * 4`` bytes of 8-bit sRGB RGBA, rows top to bottom.

Results are kept per page: the page sends a random client id of its own (header
``X-RGBNWarp-Client``) with previews and Apply, so that two tabs never push out
each other's results.
``GET /api/export/{result}/{name}``       PNG of a buffer, or ``all``: a zip
``/api/gpu/...``                          the GPU live preview's plan and buffers (:mod:`.coefficients`)
"""

from __future__ import annotations

import asyncio
import base64
import hmac
import ipaddress
import json
import re
import secrets
import struct
import time
from pathlib import Path

import numpy as np

from fastapi import APIRouter, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.datastructures import Headers, QueryParams
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from ..._shared.jsonsafe import JSONTextError
from ..._shared.jsonsafe import loads as json_loads
from ...errors import InputError, RGBNWarpError, SketchError
from .session import VIEW_NAMES, EditorSession, UploadTooLarge, WorkConflict
from .rendering import NotFound
from .coefficients import add_routes

__all__ = ["create_app", "STATIC_DIR", "TOKEN_HEADER", "LOCAL_HOSTS", "MAX_REQUEST_BYTES",
           "BODY_IDLE_TIMEOUT", "RequestTooLarge", "RequestTimedOut"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
TOKEN_HEADER = "X-RGBNWarp-Token"
CLIENT_HEADER = "X-RGBNWarp-Client"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml"}
_CSP = ("default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
        "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors {ancestors}")


class _Refused(Exception):
    def __init__(self, status, message, problems=()):
        super().__init__(message)
        self.status = status
        self.problems = list(problems)


#: Largest request body of every API call but an upload (bytes; uploads have the session's
#: ``max_upload_bytes``). Twice the largest current-sketch record the page may store
#: (:data:`rgbnwarp.apps.server.sketch_work.MAX_CURRENT_BYTES`): sketches, the page's state and a
#: painted silhouette (a base64 PNG) fit many times over.
MAX_REQUEST_BYTES = 32 * 1024 * 1024
#: Seconds a request body may pause before the request is answered 408 and the
#: connection closed (the request head has its own limit: :mod:`rgbnwarp.apps.server._http`).
BODY_IDLE_TIMEOUT = 30.0


class RequestTooLarge(InputError):
    """A request body exceeded :data:`MAX_REQUEST_BYTES` (HTTP 413)."""

    def __init__(self, limit):
        super().__init__(f"the request is larger than the limit of {limit / 2**20:.0f} MiB; a "
                         "sketch, the page's state and a painted silhouette fit well below it")


class RequestTimedOut(InputError):
    """A request body stopped arriving (HTTP 408)."""

    def __init__(self, seconds):
        super().__init__(f"the request's body stopped arriving for {seconds:g} s; send it again")


def _error(status, message, problems=(), *, close=False):
    headers = {"Cache-Control": "no-store"}
    if close:  # a refused body is not read: the connection cannot carry another request
        headers["Connection"] = "close"
    return JSONResponse({"error": message, "problems": list(problems)}, status_code=status,
                        headers=headers)


LOCAL_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})
"""Host names a request to a loopback editor may carry (DNS-rebinding defence, like Jupyter's)."""

_STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_HOST_RE = re.compile(r"(?:\[(?P<v6>[0-9a-f:.]+)\]|(?P<name>[a-z0-9](?:[a-z0-9.-]{0,252}[a-z0-9])?))"
                      r"(?::(?P<port>[0-9]{1,5}))?")


def normal_host(name: str) -> str | None:
    """``name`` (a host name or address, IPv6 with or without brackets) as the allow-list
    compares it: lower case, IPv6 in its compressed form; None when it is not one."""
    name = str(name).strip().lower()
    if name.startswith("[") and name.endswith("]"):
        name = name[1:-1]
    if ":" in name:
        try:
            return ipaddress.IPv6Address(name).compressed
        except ValueError:
            return None
    return name if re.fullmatch(r"[a-z0-9](?:[a-z0-9.-]{0,252}[a-z0-9])?", name) else None


def _host_name(header: str) -> str | None:
    """The host of a ``Host`` header without its port (IPv6 without brackets, compressed), or
    None when the header is not one host name or address and an optional port: anything
    after the name (``[::1]evil.example``, ``localhost@evil``, a second colon) is refused."""
    m = _HOST_RE.fullmatch(str(header).strip().lower())
    if m is None:
        return None
    return normal_host(m.group("v6")) if m.group("v6") is not None else m.group("name")


class _Guard:
    """ASGI middleware run before the application sees a request (see the module docstring).

    Plain ASGI rather than ``@app.middleware("http")``: that form runs every request
    through extra tasks and streams, a few hundred microseconds each on a busy machine,
    and a live preview pays them at every pointer move.
    """

    def __init__(self, app, *, allowed, token, upload_limit, body_limit=MAX_REQUEST_BYTES,
                 body_timeout=BODY_IDLE_TIMEOUT):
        self.app, self.allowed, self.token = app, allowed, token.encode()
        self.upload_limit, self.body_limit, self.body_timeout = upload_limit, body_limit, body_timeout

    def refusal(self, scope, headers):
        """The response refusing this request before its body is read, or None."""
        hosts = headers.getlist("host")
        name = _host_name(hosts[0]) if len(hosts) == 1 else None
        if name is None or name not in self.allowed:
            # the allowed names are not listed: a rebinding page can read this answer
            given = repr(hosts[0][:60]) if hosts else "no host"
            return _error(403, f"this editor does not answer requests addressed to {given} "
                          "(Host header); open the URL the editor printed (rgbnwarp edit --allow-host NAME "
                          "adds a name of this machine)", close=True)
        if scope["method"] in _STATE_CHANGING:
            origin = headers.get("origin")
            site = headers.get("sec-fetch-site")
            if (origin is not None and origin.strip().lower() != "http://" + hosts[0].strip().lower()) \
                    or site in ("cross-site", "same-site"):
                return _error(403, "this editor accepts changes only from its own page (Origin "
                              f"{str(origin)[:80]!r}); open the URL the editor printed", close=True)
        path = scope["path"]
        if path == "/api" or path.startswith("/api/"):
            given = headers.get(TOKEN_HEADER)
            if not given:
                given = QueryParams(scope.get("query_string", b"")).get("token")
            if not given:
                return _error(401, "missing access token: open the URL the editor printed (it ends "
                              "in ?token=...)", close=True)
            if not hmac.compare_digest(given.encode(), self.token):
                return _error(403, "wrong access token: open the URL the editor printed at start",
                              close=True)
        declared = headers.get("content-length")
        limit, slot = self.limit(path)
        if declared and declared.isdigit() and int(declared) > limit:
            return self.too_large(slot, limit)
        return None

    def limit(self, path):
        """(byte limit, upload slot or None) of a request's body."""
        if path.startswith("/api/upload/"):
            return int(self.upload_limit()), path.rsplit("/", 1)[-1][:20] or "the"
        return self.body_limit, None

    @staticmethod
    def too_large(slot, limit):
        exc = UploadTooLarge(slot, limit) if slot is not None else RequestTooLarge(limit)
        return _error(413, str(exc), [str(exc)], close=True)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "websocket":  # the editor has none: refused before any check is needed
            await send({"type": "websocket.close", "code": 1008})
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        refused = self.refusal(scope, Headers(scope=scope))
        if refused is not None:
            await refused(scope, receive, send)
            return
        limit, slot = self.limit(scope["path"])
        total, done = 0, False
        timeout = self.body_timeout

        async def bounded():
            # the body counted as it arrives, refused once past the limit (nothing more is
            # read), and timed out when it stops; what follows the body is passed through
            nonlocal total, done
            if done:
                return await receive()
            try:
                async with asyncio.timeout(timeout):
                    message = await receive()
            except TimeoutError:
                raise RequestTimedOut(timeout) from None
            if message["type"] != "http.request":
                done = True
                return message
            total += len(message.get("body", b""))
            if total > limit:
                raise UploadTooLarge(slot, limit) if slot is not None else RequestTooLarge(limit)
            done = not message.get("more_body", False)
            return message

        await self.app(scope, bounded, send)


async def _read_json(request: Request, *, optional=False):
    """The request's body as a JSON object (keys given twice refused), or a 422."""
    body = await request.body()
    if optional and not body.strip():
        return {}
    try:
        obj = json_loads(body.decode("utf-8"))
    except UnicodeDecodeError:
        raise _Refused(422, "the request body is not UTF-8 JSON text") from None
    except JSONTextError as exc:
        raise _Refused(422, f"the request body is not readable JSON: {exc} (numbers must be ordinary "
                       "numbers of pixels, brackets nested reasonably)") from None
    if not isinstance(obj, dict):
        raise _Refused(422, "the request must be a JSON object (for a preview: {\"sketch\": <the "
                       "sketch file's object>})")
    return obj


def create_app(session: EditorSession, token: str | None = None, *,
               allowed_hosts=LOCAL_HOSTS, frame_ancestors: str = "'none'",
               max_request_bytes: int = MAX_REQUEST_BYTES,
               body_timeout: float = BODY_IDLE_TIMEOUT) -> FastAPI:
    """The FastAPI application serving one editor session.

    Parameters
    ----------
    session : EditorSession
        The pictures and results this page works on.
    token : str, optional
        The access token every API call must carry; a random one when None
        (read it back from ``app.state.token``).
    allowed_hosts : set of str
        Host names and addresses the ``Host`` header may name (any port); other
        requests get 403, so that a web page on a rebinding DNS name cannot talk
        to the editor. An editor opened to the network lists the machine's names
        and addresses (:func:`rgbnwarp.apps.server.allowed_hosts_for`); there is no
        "any host".
    frame_ancestors : str
        The page's CSP ``frame-ancestors`` sources: who may show it in a frame
        (``'none'``: nobody; :class:`rgbnwarp.apps.notebook.Editor` allows local
        notebook origins).
    max_request_bytes : int
        Largest body of an API call but an upload (uploads: the session's
        ``max_upload_bytes``); refused with 413 as soon as it is passed.
    body_timeout : float
        Seconds a request body may pause before it is refused with 408.
    """
    if any(c in frame_ancestors for c in ";,\r\n"):
        raise InputError(f"frame_ancestors must be CSP sources separated by spaces, got {frame_ancestors!r}")
    csp = _CSP.format(ancestors=frame_ancestors)
    token = token or secrets.token_urlsafe(24)
    app = FastAPI(title="rgbnwarp editor", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.token = token
    app.state.session = session

    if allowed_hosts is None or isinstance(allowed_hosts, str):
        raise InputError("allowed_hosts: give the set of host names and addresses requests may name "
                         "(rgbnwarp.apps.server.allowed_hosts_for(host) for a server bound to host)")
    allowed = {normal_host(h) for h in allowed_hosts} - {None}
    app.add_middleware(_Guard, allowed=frozenset(allowed), token=token,
                       upload_limit=lambda: session.max_upload_bytes,
                       body_limit=int(max_request_bytes), body_timeout=float(body_timeout))
    _add_error_handlers(app)
    _add_page_routes(app, csp)

    # the token of every /api call is checked by _Guard, before its body is read
    api = APIRouter(prefix="/api")
    _add_picture_routes(api, session)
    _add_sketch_routes(api, session)
    _add_compute_routes(api, session)
    _add_result_routes(api, session)
    _add_normals_route(api, session)

    add_routes(api, session, _read_json)
    app.include_router(api)
    return app


def _add_error_handlers(app):
    """Every error the application answers, as ``{"error", "problems"}`` with its status."""

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request, exc):
        # FastAPI answers a body it cannot parse (a 5000-digit integer, ...) with 400
        if exc.status_code == 400:
            return _error(422, "the request body is not readable JSON (numbers must be ordinary "
                          "numbers of pixels, brackets nested reasonably)")
        return _error(exc.status_code, str(exc.detail))

    @app.exception_handler(RecursionError)
    async def _too_deep(request, exc):
        return _error(422, "the request is nested too deeply (brackets inside brackets)")

    @app.exception_handler(OverflowError)
    async def _too_big(request, exc):
        return _error(422, "a number in the request is too large (coordinates and sizes are pixels)")

    @app.exception_handler(ValueError)
    async def _bad_value(request, exc):
        return _error(422, f"the request cannot be read ({' '.join(str(exc).split())[:160]})")

    @app.exception_handler(_Refused)
    async def _refused(request, exc):
        return _error(exc.status, str(exc), exc.problems)

    @app.exception_handler(RGBNWarpError)
    async def _user_error(request, exc):
        status = (413 if isinstance(exc, (UploadTooLarge, RequestTooLarge))
                  else 408 if isinstance(exc, RequestTimedOut) else 422)
        problems = exc.problems if isinstance(exc, SketchError) else [str(exc)]
        # the rest of a refused body is never read: the connection is closed after the answer
        return _error(status, " ".join(str(exc).split()), problems, close=status != 422)

    @app.exception_handler(ClientDisconnect)
    async def _gone(request, exc):
        return _error(400, "the client went away before its request was read", close=True)

    @app.exception_handler(RequestValidationError)
    async def _bad_request(request, exc):
        return _error(422, "the request must be a JSON object (for a preview: {\"sketch\": <the "
                      "sketch file's object>})")

    @app.exception_handler(WorkConflict)
    async def _conflict(request, exc):
        return JSONResponse({"error": str(exc), "problems": [], "revision": exc.revision,
                             "writer": exc.writer}, status_code=409, headers={"Cache-Control": "no-store"})

    @app.exception_handler(NotFound)
    async def _unknown(request, exc):
        return _error(404, f"not found: {exc.name}")

    @app.exception_handler(Exception)
    async def _bug(request, exc):
        # anything else is a bug of the editor: say so (500), with what it was, never as
        # "not found" or a user error
        return _error(500, f"internal error ({type(exc).__name__}: {' '.join(str(exc).split())[:160]}); "
                      "this is a bug of rgbnwarp, please report it with the steps that led to it")


def _add_page_routes(app, csp):
    """The page and its static files (no token: they carry no data)."""
    # The page's files, fixed when the app is made: requests name one of them or get 404.
    static = {p.name: p for p in STATIC_DIR.iterdir() if p.is_file() and p.suffix in _TYPES}

    @app.get("/", response_class=HTMLResponse)
    def index():
        return Response(static["index.html"].read_bytes(), media_type=_TYPES[".html"],
                        headers={"Content-Security-Policy": csp, "Cache-Control": "no-store",
                                 "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"})

    @app.get("/static/{name:path}")
    def static_file(name: str):
        path = static.get(name)
        if path is None:
            raise _Refused(404, "not found")
        return Response(path.read_bytes(), media_type=_TYPES[path.suffix],
                        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"})


def _png(data):
    return Response(data, media_type="image/png", headers={"Cache-Control": "no-store"})


def _add_picture_routes(api, session):
    """What is open, its input layers, and opening pictures (the demo, uploads)."""

    @api.get("/session")
    def get_session():
        return session.info()

    @api.get("/image/{layer}.png")
    def image(layer: str):
        return _png(session.original_png(layer))

    @api.post("/open/demo")
    def open_demo():
        return session.open_demo()

    @api.post("/upload/reset")
    def upload_reset():
        session.reset_uploads()
        return {"ok": True}

    @api.put("/upload/{slot}")
    async def upload(slot: str, request: Request, filename: str = ""):
        # the size limit is _Guard's, counted while the body arrives
        chunks = [chunk async for chunk in request.stream()]
        return await run_in_threadpool(session.store_upload, slot, filename, chunks)

    @api.post("/open/upload")
    async def open_upload(request: Request):
        options = await _read_json(request, optional=True)
        return await run_in_threadpool(session.open_uploads, options.get("colorspace"),
                                       options.get("normals_y") or "up")


def _add_sketch_routes(api, session):
    """Sketch files (parse, save) and the page's current work (autosave, revision)."""

    def parse_text(body):
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise _Refused(422, "the sketch file is not UTF-8 text", ["the sketch file is not UTF-8 text"]) from None
        sk = session.parse_sketch(text)
        return {"sketch": session.sketch_to_json(sk), "problems": []}

    @api.post("/sketch/parse")
    async def sketch_parse(request: Request):
        return await run_in_threadpool(parse_text, await request.body())

    def set_current(body, client):
        return session.set_current(body, client=client, base=body.get("base"))

    @api.put("/sketch/current")
    async def sketch_current(request: Request):
        return await run_in_threadpool(set_current, await _read_json(request),
                                       request.headers.get(CLIENT_HEADER))

    @api.get("/sketch/revision")
    def sketch_revision():
        return {"revision": session.revision, "writer": session.writer}

    def save(body, client):
        sk = session.sketch_from_json(body.get("sketch"))
        if body.get("download") is True:  # the canonical text only: the page downloads it
            text, written = session.sketch_text(sk), None
        else:
            text, written = session.save_sketch(sk, client=client, base=body.get("base"))
        name = session.sketch_path.name if session.sketch_path else "sketch.json"
        return {"text": text, "filename": name, "path": written, "problems": []}

    @api.post("/sketch/save")
    async def sketch_save(request: Request):
        return await run_in_threadpool(save, await _read_json(request), request.headers.get(CLIENT_HEADER))

    @api.get("/sketch/current")
    def sketch_current_get():
        return session.page_sketch()


def _compute(session, body, kind, client, received=None, progress=None):
    """A preview's or Apply's answer: JSON with the view's PNG, or the raw frame (module docstring)."""
    if not isinstance(body, dict):
        raise _Refused(422, "the request must be a JSON object with a 'sketch'")
    view = body.get("view") or "result"
    direction = body.get("light_direction")
    if direction is not None and not (
            isinstance(direction, list) and len(direction) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in direction)):
        raise _Refused(422, "light_direction: needs a list of three numbers [x, y, z] (normal "
                       f"frame: x right, y up, z toward the viewer), got {str(direction)[:40]}")
    image_format = body.get("image_format") or "png"
    if image_format not in ("png", "raw"):
        raise _Refused(422, f"image_format: 'png' or 'raw', got {str(image_format)[:20]!r}")
    depth = body.get("depth")
    if depth is not None and depth not in ("keep", "scale"):
        raise _Refused(422, f"depth: 'keep' or 'scale', got {str(depth)[:20]!r}")
    res, data = session.compute(body.get("sketch"), kind=kind, view=view,
                                light_direction=direction, client=client or "default",
                                image_format=image_format, depth=depth, progress=progress)
    lighting = res.lighting.to_dict() if res.lighting is not None else None
    if lighting is not None:
        lighting.pop("diagnostics", None)
    answer = {
        "result_id": res.id, "kind": kind, "view": view if view in VIEW_NAMES else "result",
        "scale": round(min(res.scale), 4),
        "report": res.report, "lighting": lighting, "problems": [],
        "notes": list(res.notes) + list(res.report.get("warnings", [])),
    }
    if image_format == "png":
        answer["png"] = base64.b64encode(data).decode("ascii")
        return answer
    h, w = data.shape[:2]
    answer.update(width=w, height=h)
    if received is not None:
        # when the request came in and when its answer was ready (Unix ms): the page splits
        # its round trip with them (rgbnwarp.apps.server.latency; the clocks are one machine's)
        answer["report"]["server_clock"] = [received, 1000.0 * time.time()]
    head = json.dumps(answer, default=str, allow_nan=False).encode("utf-8")
    rgba = np.empty((h, w, 4), np.uint8)
    rgba[:, :, :3] = data
    rgba[:, :, 3] = 255
    return Response(b"".join([struct.pack("<I", len(head)), head, rgba.data]),
                    media_type="application/octet-stream", headers={"Cache-Control": "no-store"})


def _describe_error(exc):
    """(status, message, problems) of an exception, as the error handlers answer it."""
    if isinstance(exc, _Refused):
        return exc.status, str(exc), exc.problems
    if isinstance(exc, RGBNWarpError):
        problems = exc.problems if isinstance(exc, SketchError) else [str(exc)]
        return (413 if isinstance(exc, UploadTooLarge) else 422), " ".join(str(exc).split()), problems
    if isinstance(exc, NotFound):
        return 404, f"not found: {exc.name}", []
    message = (f"internal error ({type(exc).__name__}: {' '.join(str(exc).split())[:160]}); "
               "this is a bug of rgbnwarp, please report it with the steps that led to it")
    return 500, message, [message]


def _add_compute_routes(api, session):
    """Previews, Apply, and Apply as a job with progress and cancel (rgbnwarp.apps.server.jobs)."""

    @api.post("/preview")
    async def preview(request: Request):
        received = 1000.0 * time.time()
        body = await _read_json(request)
        # In a worker thread, never on the event loop's: a preview of many steps (or of a
        # large --preview-size) takes seconds, and every other request would wait for it.
        return await run_in_threadpool(_compute, session, body, "preview",
                                       request.headers.get(CLIENT_HEADER), received)

    @api.post("/apply")
    async def apply(request: Request):
        body = await _read_json(request)
        return await run_in_threadpool(_compute, session, body, "full", request.headers.get(CLIENT_HEADER))

    def start_apply(body, client):
        session.require_open()
        job = session.jobs.start(lambda progress: _compute(session, body, "full", client, progress=progress),
                                 _describe_error)
        return job.status(with_answer=False)

    @api.post("/jobs/apply")
    async def apply_job(request: Request):
        body = await _read_json(request)
        return await run_in_threadpool(start_apply, body, request.headers.get(CLIENT_HEADER))

    def get_job(job_id):
        job = session.jobs.get(job_id)
        if job is None:
            raise NotFound("job", job_id)
        return job

    @api.get("/jobs/{job_id}")
    def job_status(job_id: str):
        return get_job(job_id).status()

    @api.post("/jobs/{job_id}/cancel")
    def job_cancel(job_id: str):
        job = get_job(job_id)
        job.cancel()
        return job.status(with_answer=False)


def _add_result_routes(api, session):
    """The kept results: one view's PNG, and their exports."""

    @api.get("/view/{rid}/{view}.png")
    def view_png(rid: str, view: str):
        return _png(session.view_png(rid, view))

    @api.get("/export/{rid}/{name}")
    def export(rid: str, name: str):
        data, filename, media = session.export(rid, name)
        return Response(data, media_type=media, headers={
            "Content-Disposition": f'attachment; filename="{filename}"', "Cache-Control": "no-store"})


def _add_normals_route(api, session):
    """No normal map: estimate one from a silhouette (rgbnwarp.normals)."""

    @api.post("/normals/estimate")
    async def normals_estimate(request: Request):
        body = await _read_json(request, optional=True)
        return await run_in_threadpool(
            lambda: session.estimate_normals(body.get("silhouette"), body.get("sketch"),
                                             profile=body.get("profile") or "round",
                                             refine=body.get("refine", True), mask_png=body.get("mask_png")))
