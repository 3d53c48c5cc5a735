"""The sketch editor: a local web server and the page it serves (``rgbnwarp edit``).

The page (``static/``: HTML, CSS and JavaScript modules, no build step, nothing
fetched from elsewhere) draws the sketch on a canvas; the server
(:mod:`rgbnwarp.apps.server.app`, FastAPI + uvicorn) runs the pipeline on it and
sends back pictures. :func:`serve` binds the socket first, so that the URL with
its real port and access token can be printed before the server starts.
"""

from __future__ import annotations

import ipaddress
import secrets
import socket
import sys

from .app import LOCAL_HOSTS, TOKEN_HEADER, create_app, normal_host
from .session import EditorSession
import threading
import webbrowser
import uvicorn
from ._http import server_config as config
from ...errors import InputError

__all__ = ["EditorSession", "create_app", "serve", "bind", "is_loopback", "TOKEN_HEADER",
           "allowed_hosts_for", "server_config"]


def server_config(app, **changes):
    """The uvicorn configuration of an editor server (:func:`rgbnwarp.apps.server._http.server_config`:
    request-head timeout, keep-alive, connection and head-size limits)."""
    return config(app, **changes)


def is_loopback(host: str) -> bool:
    """Whether ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_ANY = ("", "0.0.0.0", "::")


def _interface_addresses():
    """The addresses of this machine's network interfaces (best effort; Linux reads them all,
    elsewhere the host name's addresses and the one outgoing traffic would use)."""
    found = set()
    try:
        name = socket.gethostname()
        found |= {info[4][0] for info in socket.getaddrinfo(name, None)}
    except OSError:
        pass
    for family, probe in ((socket.AF_INET, "192.0.2.1"), (socket.AF_INET6, "2001:db8::1")):
        try:  # a UDP "connection" sends nothing; it picks the interface of the default route
            with socket.socket(family, socket.SOCK_DGRAM) as s:
                s.connect((probe, 9))
                found.add(s.getsockname()[0])
        except OSError:
            pass
    try:
        import fcntl
        import struct

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _, ifname in socket.if_nameindex():
                try:
                    req = struct.pack("256s", ifname.encode()[:15])
                    found.add(socket.inet_ntoa(fcntl.ioctl(s.fileno(), 0x8915, req)[20:24]))  # SIOCGIFADDR
                except OSError:
                    continue
    except (ImportError, OSError, AttributeError):
        pass
    try:
        with open("/proc/net/if_inet6", encoding="ascii") as fh:
            for line in fh:
                raw = line.split()[0]
                found.add(str(ipaddress.IPv6Address(int(raw, 16))))
    except (OSError, ValueError, IndexError):
        pass
    return found


def allowed_hosts_for(host: str, extra=()) -> frozenset:
    """The names a request's ``Host`` header may carry for an editor bound to ``host``.

    Loopback names always (``localhost``, ``127.0.0.1``, ``::1``); the bound address
    itself; for a server bound to every interface (``0.0.0.0``, ``::``) this machine's
    host names and the addresses of its interfaces; and ``extra`` (``rgbnwarp edit
    --allow-host NAME``, for a DNS name of this machine that is none of those). Any
    other name is refused (a web page that rebinds its own DNS name to this machine
    cannot reach the editor), however the server is bound.

    Raises
    ------
    InputError
        For an ``extra`` entry that is not a host name or address.
    """
    names = set(LOCAL_HOSTS)
    bound = normal_host(host) if host not in _ANY else None
    if bound is not None:
        names.add(bound)
    elif host in _ANY:
        for name in (socket.gethostname(), socket.getfqdn()):
            if normal_host(name):
                names.add(normal_host(name))
        names |= {normal_host(a.split("%")[0]) for a in _interface_addresses()} - {None}
    for item in extra or ():
        name = normal_host(item)
        if name is None:
            raise InputError(f"allow_hosts: {str(item)[:80]!r} is not a host name or address")
        names.add(name)
    return frozenset(names)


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
          out=None, err=None, allow_hosts=()):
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
    allow_hosts : sequence of str
        More names the ``Host`` header may carry (:func:`allowed_hosts_for`).
    """
    out = out or sys.stdout
    err = err or sys.stderr
    token = token or secrets.token_urlsafe(24)
    hosts = allowed_hosts_for(host, allow_hosts)  # a bad name is refused before the socket is bound
    sock = bind(host, port)
    url = url_for(sock, host, token)
    print(url, file=out, flush=True)
    if not is_loopback(host):
        print(f"rgbnwarp: warning: the editor listens on {host}, not only on this machine; anyone who "
              "can reach it and sees the URL can read your pictures (use --host 127.0.0.1 to keep it local)",
              file=err, flush=True)

    app = create_app(session, token, allowed_hosts=hosts)
    threading.Thread(target=_warm_up, args=(session, err), daemon=True).start()
    server = uvicorn.Server(server_config(app))
    if open_browser:
        threading.Timer(0.5, webbrowser.open, args=(url,)).start()
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
        session.close()
    return 0
