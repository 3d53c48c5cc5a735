"""The sketch editor: a local web server and the page it serves (``rgbnwarp edit``).

The page (``static/``: HTML, CSS and JavaScript modules, no build step, nothing
fetched from elsewhere) draws the sketch on a canvas; the server
(:mod:`rgbnwarp.server.app`, FastAPI + uvicorn) runs the pipeline on it and
sends back pictures. :func:`serve` binds the socket first, so that the URL with
its real port and access token can be printed before the server starts.
"""

from __future__ import annotations

import ipaddress
import secrets
import socket
import sys

from . import app as app_module
from .app import TOKEN_HEADER, create_app
from .session import EditorSession

__all__ = ["EditorSession", "create_app", "serve", "bind", "is_loopback", "TOKEN_HEADER"]


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: any free port).

    The socket is made with ``proto=IPPROTO_TCP``: asyncio turns Nagle's
    algorithm off (``TCP_NODELAY``) only on connections whose socket says so,
    and with Nagle on, an answer smaller than one segment waits for the
    client's delayed ACK of its headers (about 40 ms a preview).
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def url_for(sock: socket.socket, host: str, token: str) -> str:
    port = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    if host in ("0.0.0.0", "::"):
        shown = "127.0.0.1"
    return f"http://{shown}:{port}/?token={token}"


def _warm_up(session, err):
    try:
        session.warm_up()
    except Exception as exc:  # pragma: no cover - only costs the first preview its compile time
        print(f"rgbnwarp: note: warming up the pipeline failed ({exc}); the first preview will be slow",
              file=err, flush=True)


def serve(session: EditorSession, *, host="127.0.0.1", port=0, open_browser=True, token=None,
          out=None, err=None):
    """Run the editor until interrupted; print its URL as the first line of ``out``.

    Parameters
    ----------
    session : EditorSession
    host : str
        Interface to bind; anything but loopback prints a warning on ``err``,
        since the pictures are then reachable by whoever can reach this host
        and learns the token.
    port : int
        0 picks a free port.
    open_browser : bool
        Open the URL in the default browser.
    token : str, optional
        Access token (random when None).
    """
    import uvicorn

    out = out or sys.stdout
    err = err or sys.stderr
    token = token or secrets.token_urlsafe(24)
    sock = bind(host, port)
    url = url_for(sock, host, token)
    print(url, file=out, flush=True)
    if not is_loopback(host):
        print(f"rgbnwarp: warning: the editor listens on {host}, not only on this machine; anyone who "
              "can reach it and sees the URL can read your pictures (use --host 127.0.0.1 to keep it local)",
              file=err, flush=True)
    import threading

    hosts = app_module.LOCAL_HOSTS | {str(host).strip("[]").lower()}
    app = create_app(session, token, allowed_hosts=None if host in ("", "0.0.0.0", "::") else hosts)
    threading.Thread(target=_warm_up, args=(session, err), daemon=True).start()
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off")
    server = uvicorn.Server(config)
    if open_browser:
        import webbrowser

        threading.Timer(0.5, webbrowser.open, args=(url,)).start()
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        session.close()
    return 0
