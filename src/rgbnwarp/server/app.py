"""The editor's web application (FastAPI): the page, its files, and the API it calls.

Security model: the server binds to 127.0.0.1 unless told otherwise, and every
``/api`` call must carry the session's random access token (header
``X-RGBNWarp-Token``, or ``?token=`` in the URL). The page and its static files
carry no data and need no token. Static files are served from a fixed list of
the package's files, so a path from the client never reaches the file system;
uploads are stored under names the server chooses (see
:class:`~rgbnwarp.server.session.EditorSession`).

API (JSON unless said otherwise; errors are ``{"error": text, "problems": [...]}``
with status 422 for a problem the user can fix, 401/403 for a missing/wrong
token, 404 for unknown things, 413 for oversized uploads):

``GET /api/session``                      what is open (size, name, sketch from --sketch, the current work)
``PUT /api/sketch/current``               ``{sketch, state, saved_text, seq}``: the page's work (autosaved)
``GET /api/image/{layer}.png``            input layer: original, albedo, normals, mask
``POST /api/open/demo``                   open the bundled demo scene
``POST /api/upload/reset``                forget earlier uploads
``PUT /api/upload/{slot}?filename=N``     raw file body; slot: shaded, albedo, normals, mask
``POST /api/open/upload``                 ``{colorspace, normals_y}``: open the uploads
``POST /api/sketch/parse``                sketch file text -> ``{sketch, problems}``
``POST /api/sketch/save``                 ``{sketch}`` -> canonical ``{text, filename, path}``
``GET /api/sketch/current``               ``{seq, sketch}``: the page's last sketch (``rgbnwarp.notebook``)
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

import base64
import hmac
import json
import secrets
import struct
import time
from pathlib import Path

import numpy as np

from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import InputError, RGBNWarpError, SketchError
from .session import VIEW_NAMES, EditorSession, NotFound, UploadTooLarge

__all__ = ["create_app", "STATIC_DIR", "TOKEN_HEADER"]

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


def _error(status, message, problems=()):
    return JSONResponse({"error": message, "problems": list(problems)}, status_code=status,
                        headers={"Cache-Control": "no-store"})


LOCAL_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})
"""Host names a request to a loopback editor may carry (DNS-rebinding defence, like Jupyter's)."""


def _host_name(header: str) -> str:
    """The host name of a Host header, without the port (IPv6 literals without brackets)."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:header.find("]")] if "]" in header else header
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


class _HostCheck:
    """ASGI middleware: 403 for a request whose ``Host`` header names none of ``allowed``.

    Plain ASGI rather than ``@app.middleware("http")``: that form runs every request
    through extra tasks and streams, a few hundred microseconds each on a busy machine,
    and a live preview pays them at every pointer move.
    """

    def __init__(self, app, allowed):
        self.app, self.allowed = app, allowed

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and _host_name(Headers(scope=scope).get("host", "")) not in self.allowed:
            response = _error(403, "this editor answers only requests addressed to "
                              + ", ".join(sorted(self.allowed))
                              + " (Host header); open the URL the editor printed")
            await response(scope, receive, send)
            return
        await self.app(scope, receive, send)


def create_app(session: EditorSession, token: str | None = None, *,
               allowed_hosts=LOCAL_HOSTS, frame_ancestors: str = "'none'") -> FastAPI:
    """The FastAPI application serving one editor session.

    Parameters
    ----------
    session : EditorSession
        The pictures and results this page works on.
    token : str, optional
        The access token every API call must carry; a random one when None
        (read it back from ``app.state.token``).
    allowed_hosts : set of str or None
        Host names the ``Host`` header may name (any port); other requests get
        403, so that a web page on a rebinding DNS name cannot talk to the
        editor. None accepts every host (an editor opened to the network).
    frame_ancestors : str
        The page's CSP ``frame-ancestors`` sources: who may show it in a frame
        (``'none'``: nobody; :class:`rgbnwarp.notebook.Editor` allows local
        notebook origins).
    """
    if any(c in frame_ancestors for c in ";,\r\n"):
        raise InputError(f"frame_ancestors must be CSP sources separated by spaces, got {frame_ancestors!r}")
    csp = _CSP.format(ancestors=frame_ancestors)
    token = token or secrets.token_urlsafe(24)
    app = FastAPI(title="rgbnwarp editor", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.token = token
    app.state.session = session
    # The page's files, fixed when the app is made: requests name one of them or get 404.
    static = {p.name: p for p in STATIC_DIR.iterdir() if p.is_file() and p.suffix in _TYPES}

    if allowed_hosts is not None:
        app.add_middleware(_HostCheck, allowed={h.lower() for h in allowed_hosts})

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
        status = 413 if isinstance(exc, UploadTooLarge) else 422
        problems = exc.problems if isinstance(exc, SketchError) else [str(exc)]
        return _error(status, " ".join(str(exc).split()), problems)

    @app.exception_handler(RequestValidationError)
    async def _bad_request(request, exc):
        return _error(422, "the request must be a JSON object (for a preview: {\"sketch\": <the "
                      "sketch file's object>})")

    @app.exception_handler(NotFound)
    async def _unknown(request, exc):
        return _error(404, f"not found: {exc.name}")

    @app.exception_handler(Exception)
    async def _bug(request, exc):
        # anything else is a bug of the editor: say so (500), with what it was, never as
        # "not found" or a user error
        return _error(500, f"internal error ({type(exc).__name__}: {' '.join(str(exc).split())[:160]}); "
                      "this is a bug of rgbnwarp, please report it with the steps that led to it")

    async def check_token(request: Request):  # async: a plain def would run in a worker thread
        given = request.headers.get(TOKEN_HEADER) or request.query_params.get("token")
        if not given:
            raise _Refused(401, "missing access token: open the URL the editor printed (it ends in ?token=...)")
        if not hmac.compare_digest(given.encode(), token.encode()):
            raise _Refused(403, "wrong access token: open the URL the editor printed at start")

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

    api = APIRouter(prefix="/api", dependencies=[Depends(check_token)])

    def png(data):
        return Response(data, media_type="image/png", headers={"Cache-Control": "no-store"})

    @api.get("/session")
    def get_session():
        return session.info()

    @api.get("/image/{layer}.png")
    def image(layer: str):
        return png(session.original_png(layer))

    @api.post("/open/demo")
    def open_demo():
        return session.open_demo()

    @api.post("/upload/reset")
    def upload_reset():
        session.reset_uploads()
        return {"ok": True}

    @api.put("/upload/{slot}")
    async def upload(slot: str, request: Request, filename: str = ""):
        limit = session.max_upload_bytes
        declared = request.headers.get("content-length")
        if declared and declared.isdigit() and int(declared) > limit:
            raise UploadTooLarge(slot, limit)
        chunks, total = [], 0
        async for chunk in request.stream():
            total += len(chunk)
            if total > limit:
                raise UploadTooLarge(slot, limit)
            chunks.append(chunk)
        return session.store_upload(slot, filename, chunks)

    @api.post("/open/upload")
    def open_upload(options: dict | None = None):
        options = options or {}
        return session.open_uploads(options.get("colorspace"), options.get("normals_y") or "up")

    @api.post("/sketch/parse")
    async def sketch_parse(request: Request):
        body = await request.body()
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise _Refused(422, "the sketch file is not UTF-8 text", ["the sketch file is not UTF-8 text"]) from None
        sk = session.parse_sketch(text)
        return {"sketch": session.sketch_to_json(sk), "problems": []}

    @api.put("/sketch/current")
    def sketch_current(body: dict):
        return session.set_current(body)

    @api.post("/sketch/save")
    def sketch_save(body: dict):
        sk = session.sketch_from_json(body.get("sketch"))
        text, written = session.save_sketch(sk)
        name = session.sketch_path.name if session.sketch_path else "sketch.json"
        return {"text": text, "filename": name, "path": written, "problems": []}

    @api.get("/sketch/current")
    def sketch_current_get():
        return session.page_sketch()

    def compute(body: dict, kind: str, client: str | None, received: float | None = None):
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
        res, data = session.compute(body.get("sketch"), kind=kind, view=view,
                                    light_direction=direction, client=client or "default",
                                    image_format=image_format)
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
            # its round trip with them (rgbnwarp.server.latency; the clocks are one machine's)
            answer["report"]["server_clock"] = [received, 1000.0 * time.time()]
        head = json.dumps(answer, default=str, allow_nan=False).encode("utf-8")
        rgba = np.empty((h, w, 4), np.uint8)
        rgba[:, :, :3] = data
        rgba[:, :, 3] = 255
        return Response(b"".join([struct.pack("<I", len(head)), head, rgba.data]),
                        media_type="application/octet-stream", headers={"Cache-Control": "no-store"})

    @api.post("/preview")
    async def preview(request: Request):
        received = 1000.0 * time.time()
        try:
            body = json.loads(await request.body())
        except (ValueError, UnicodeDecodeError):
            raise _Refused(422, "the request body is not readable JSON (numbers must be ordinary "
                           "numbers of pixels, brackets nested reasonably)") from None
        client = request.headers.get(CLIENT_HEADER)
        # A preview takes milliseconds: when nothing else computes, it runs right here on the
        # event loop's thread, which saves two thread switches (each a wait for a core on a
        # busy machine); else it waits for the session in a worker thread, as Apply does.
        if session.try_hold():
            try:
                return compute(body, "preview", client, received)
            finally:
                session.release()
        return await run_in_threadpool(compute, body, "preview", client, received)

    @api.post("/apply")
    def apply(body: dict, request: Request):
        return compute(body, "full", request.headers.get(CLIENT_HEADER))

    @api.get("/view/{rid}/{view}.png")
    def view_png(rid: str, view: str):
        return png(session.view_png(rid, view))

    @api.get("/export/{rid}/{name}")
    def export(rid: str, name: str):
        data, filename, media = session.export(rid, name)
        return Response(data, media_type=media, headers={
            "Content-Disposition": f'attachment; filename="{filename}"', "Cache-Control": "no-store"})

    # -- no normal map: estimate one from a silhouette (rgbnwarp.normals) -------------

    @api.post("/normals/estimate")
    def normals_estimate(body: dict):
        if not isinstance(body, dict):
            raise _Refused(422, "the request must be a JSON object (optional 'silhouette' or 'mask_png', "
                                "'sketch')")
        return session.estimate_normals(body.get("silhouette"), body.get("sketch"),
                                        profile=body.get("profile") or "round",
                                        refine=body.get("refine", True), mask_png=body.get("mask_png"))

    from .coefficients import add_routes  # the GPU preview's routes (/api/gpu/...)

    add_routes(api, session)
    app.include_router(api)
    return app
