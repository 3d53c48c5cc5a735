"""The editor's HTTP connections: uvicorn with limits on what a client may hold open.

uvicorn times out only idle keep-alive connections, after an answer; a client that
opens a connection and sends half a request head (or nothing) holds it, and a task,
forever. :class:`GuardedH11Protocol` closes a connection whose request head is not
complete :data:`HEAD_TIMEOUT` seconds after it began to wait for one (the connection
opened, or the previous answer went out); a body that stops arriving is timed out by
the application (:mod:`rgbnwarp.apps.server.app`, ``BODY_IDLE_TIMEOUT``), which knows when
it is reading one. :func:`server_config` is the one uvicorn configuration of every
editor server (``rgbnwarp edit``, :class:`rgbnwarp.apps.notebook.Editor`, the latency
measurement). See docs/security.md.
"""

from __future__ import annotations

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol
import uvicorn

__all__ = ["GuardedH11Protocol", "server_config", "HEAD_TIMEOUT", "KEEP_ALIVE_TIMEOUT",
           "MAX_CONNECTIONS", "MAX_HEAD_BYTES"]

#: Seconds a connection may take to send a whole request head (request line and headers).
HEAD_TIMEOUT = 10.0
#: Seconds an idle keep-alive connection stays open after an answer (uvicorn's own timer).
KEEP_ALIVE_TIMEOUT = 5
#: Connections (and requests in progress) at once; more are answered 503 (a page needs a few).
MAX_CONNECTIONS = 64
#: Largest request head (h11's incomplete-event limit); a larger one is answered 400.
MAX_HEAD_BYTES = 16 * 1024


class GuardedH11Protocol(H11Protocol):
    """uvicorn's h11 protocol, closing connections whose request head does not arrive in time.

    The timer runs while h11 waits for a request head (``their_state`` IDLE, a partial
    head included) and is not restarted by the bytes that trickle in, so a head sent one
    byte at a time is cut off too. ``head_timeout`` (seconds) may be set on a subclass.
    """

    head_timeout = HEAD_TIMEOUT

    def connection_made(self, transport):  # noqa: D102 - asyncio.Protocol
        self._head_timer = None
        super().connection_made(transport)
        self._watch_head()

    def data_received(self, data):  # noqa: D102
        super().data_received(data)
        self._watch_head()

    def on_response_complete(self):  # noqa: D102
        super().on_response_complete()
        self._watch_head()

    def connection_lost(self, exc):  # noqa: D102
        self._stop_head_timer()
        super().connection_lost(exc)

    def _stop_head_timer(self):
        if getattr(self, "_head_timer", None) is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _watch_head(self):
        waiting = self.conn.their_state is h11.IDLE and not self.transport.is_closing()
        if not waiting:
            self._stop_head_timer()
        elif self._head_timer is None:
            self._head_timer = self.loop.call_later(self.head_timeout, self._head_timed_out)

    def _head_timed_out(self):
        self._head_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            try:
                self.conn.send(h11.ConnectionClosed())
            except h11.LocalProtocolError:  # pragma: no cover - a state h11 refuses to close from
                pass
            self.transport.close()


def server_config(app, *, head_timeout=None, **changes):
    """The uvicorn configuration of an editor server serving ``app``.

    Parameters
    ----------
    app : ASGI application (:func:`rgbnwarp.apps.server.create_app`)
    head_timeout : float, optional
        Seconds for a request head (default :data:`HEAD_TIMEOUT`; tests pass less).
    **changes
        Other ``uvicorn.Config`` keywords.

    Returns
    -------
    uvicorn.Config
    """
    protocol = GuardedH11Protocol
    if head_timeout is not None:
        protocol = type("GuardedH11Protocol", (GuardedH11Protocol,), {"head_timeout": float(head_timeout)})
    options = dict(log_level="warning", access_log=False, lifespan="off", http=protocol,
                   timeout_keep_alive=KEEP_ALIVE_TIMEOUT, limit_concurrency=MAX_CONNECTIONS,
                   h11_max_incomplete_event_size=MAX_HEAD_BYTES)
    options.update(changes)
    return uvicorn.Config(app, **options)
