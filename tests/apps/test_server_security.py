"""The editor server's defences (issue 26; docs/security.md).

The token is checked before a byte of a request's body is read; bodies are counted while
they arrive and refused past their limit; the Host header is parsed strictly and checked
however the server is bound; state-changing requests must come from the editor's own
page (Origin); a painted mask is refused from its PNG header; previews and Apply run off
the event loop; half-open requests are timed out. In-process (TestClient, or the ASGI
application called directly) where that shows it, and on a real uvicorn server on a free
port for the timeouts, the blocking and the memory.
"""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import subprocess
import sys
import threading
import time
import warnings

import cv2
import numpy as np
import pytest
from test_server import TOKEN, H, a_sketch, files, lit_sketch, session  # noqa: F401 - fixtures by name

from rgbnwarp.apps.server import allowed_hosts_for, bind, create_app, server_config
from rgbnwarp.apps.server import app as app_mod
from rgbnwarp.apps.server import session as session_mod

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
    from fastapi.testclient import TestClient


@pytest.fixture
def client(session):  # noqa: F811
    return TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1")


@pytest.fixture
def opened(client, files):  # noqa: F811
    client.app.state.session.open_files(files["shaded"], files["albedo"], files["normals"])
    return client


# -- the token before the body ------------------------------------------------------------------


STATE_CHANGING = [("POST", "/api/preview"), ("POST", "/api/apply"), ("POST", "/api/sketch/save"),
                  ("PUT", "/api/sketch/current"), ("POST", "/api/sketch/parse"),
                  ("POST", "/api/normals/estimate"), ("PUT", "/api/upload/shaded?filename=a.png"),
                  ("POST", "/api/open/upload")]


@pytest.mark.parametrize("method,path", STATE_CHANGING)
def test_a_broken_body_without_token_gets_401_not_422(client, method, path):
    r = client.request(method, path, content=b"{", headers={"Content-Type": "application/json"})
    assert r.status_code == 401 and "missing access token" in r.json()["error"]
    r = client.request(method, path, content=b"{", headers={"X-RGBNWarp-Token": "guess"})
    assert r.status_code == 403 and "wrong access token" in r.json()["error"]
    assert r.headers["connection"] == "close"  # the unread body never reaches another request


def asgi_request(app, method, path, headers, chunks, *, endless=False):
    """Call the ASGI application directly: (status, JSON answer, number of body messages it
    pulled). ``chunks`` are the body's messages; ``endless`` repeats the last one forever."""
    pulled = 0
    sent = []

    async def receive():
        nonlocal pulled
        pulled += 1
        if pulled <= len(chunks) or endless:
            last = pulled >= len(chunks) and not endless
            return {"type": "http.request", "body": chunks[min(pulled, len(chunks)) - 1], "more_body": not last}
        await asyncio.sleep(3600)  # never reached: the answer comes first

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method,
             "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"",
             "root_path": "", "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()],
             "client": ("127.0.0.1", 1234), "server": ("127.0.0.1", 80)}
    asyncio.run(app(scope, receive, send))
    status = next(m["status"] for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return status, json.loads(body), pulled


def test_no_token_is_refused_before_any_body_is_read(session):  # noqa: F811
    app = create_app(session, TOKEN)
    for headers, status in (({"host": "127.0.0.1"}, 401), ({"host": "127.0.0.1", "x-rgbnwarp-token": "no"}, 403),
                            ({"host": "evil.example"}, 403)):
        code, answer, pulled = asgi_request(app, "POST", "/api/preview", headers, [b"x" * 65536], endless=True)
        assert code == status and pulled == 0, answer


def test_a_body_past_the_limit_is_refused_while_it_arrives(session):  # noqa: F811
    app = create_app(session, TOKEN, max_request_bytes=10_000)
    headers = {"host": "127.0.0.1", "x-rgbnwarp-token": TOKEN, "content-type": "application/json"}
    # no Content-Length (chunked): counted as it comes, refused at the first chunk past 10 kB
    code, answer, pulled = asgi_request(app, "POST", "/api/preview", headers, [b" " * 1000], endless=True)
    assert code == 413 and "larger than the limit" in answer["error"]
    assert pulled == 11  # 11 kB read of an endless body, then nothing more
    # a declared length over the limit: refused from the header, nothing read
    code, answer, pulled = asgi_request(app, "POST", "/api/preview", {**headers, "content-length": "20000"},
                                        [b" " * 1000], endless=True)
    assert code == 413 and pulled == 0
    # uploads have the session's own limit (50 000 bytes in this fixture), named by slot
    code, answer, pulled = asgi_request(app, "PUT", "/api/upload/albedo", headers, [b"u" * 4096], endless=True)
    assert code == 413 and "albedo upload is larger than the limit of 50000 bytes" in answer["error"]
    assert pulled == 13


def test_within_the_limit_the_api_still_answers(opened):
    r = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H)
    assert r.status_code == 200 and r.json()["kind"] == "preview"


def test_duplicate_keys_in_a_request_are_refused_by_name(opened):
    body = '{"sketch": ' + json.dumps(lit_sketch()) + ', "view": "result", "view": "seam"}'
    r = opened.post("/api/preview", content=body, headers={**H, "Content-Type": "application/json"})
    assert r.status_code == 422 and "the key 'view' appears twice" in r.json()["error"]


# -- Host and Origin ------------------------------------------------------------------------------


@pytest.mark.parametrize("host", ["[::1]evil.example", "[::1]evil.example:80", "localhost@evil.example",
                                  "127.0.0.1:80:80", "evil.example", "localhost.evil.example", "",
                                  "127.0.0.1 evil", "[::1", "[fe80::1%eth0]"])
def test_hosts_that_only_start_like_ours_are_refused(client, host):
    r = client.get("/api/session", headers={**H, "host": host})
    assert r.status_code == 403 and "Host header" in r.json()["error"]


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.1:8000", "localhost:1", "LocalHost", "[::1]:9",
                                  "[0:0:0:0:0:0:0:1]"])
def test_our_own_names_pass(client, host):
    assert client.get("/api/session", headers={**H, "host": host}).status_code == 200


def test_two_host_headers_are_refused(session):  # noqa: F811
    app = create_app(session, TOKEN)
    scope_headers = {"x-rgbnwarp-token": TOKEN}
    code, _, _ = asgi_request(app, "GET", "/api/session", {"host": "127.0.0.1", **scope_headers}, [b""])
    assert code == 200

    pulled = []

    async def receive():
        pulled.append(1)
        return {"type": "http.request", "body": b"", "more_body": False}

    sent = []

    async def send(message):
        sent.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET",
             "scheme": "http", "path": "/api/session", "raw_path": b"/api/session", "query_string": b"",
             "root_path": "", "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80),
             "headers": [(b"host", b"127.0.0.1"), (b"host", b"evil.example"), (b"x-rgbnwarp-token", TOKEN.encode())]}
    asyncio.run(app(scope, receive, send))
    assert sent[0]["status"] == 403


def test_an_editor_bound_to_every_interface_still_checks_the_host(session):  # noqa: F811
    hosts = allowed_hosts_for("0.0.0.0")
    assert {"localhost", "127.0.0.1", "::1", socket.gethostname().lower()} <= hosts
    assert "evil.example" not in hosts
    c = TestClient(create_app(session, TOKEN, allowed_hosts=hosts), base_url="http://127.0.0.1")
    assert c.get("/api/session", headers={**H, "host": "evil.example:8000"}).status_code == 403
    assert c.get("/api/session", headers={**H, "host": f"{socket.gethostname()}:8000"}).status_code == 200
    # a specific address: it and loopback, plus the names given with --allow-host
    assert allowed_hosts_for("192.0.2.7", ["Box.lan"]) == {"localhost", "127.0.0.1", "::1", "192.0.2.7",
                                                           "box.lan"}
    with pytest.raises(app_mod.InputError, match=r"allow_hosts: 'a b' is not a host name or address"):
        allowed_hosts_for("127.0.0.1", ["a b"])
    with pytest.raises(app_mod.InputError, match="allowed_hosts: give the set of host names"):
        create_app(session, TOKEN, allowed_hosts=None)


def test_state_changing_requests_come_from_the_editors_own_page(opened):
    url = "/api/sketch/current"
    record = {"sketch": a_sketch(), "state": None}
    for origin in ("http://evil.example", "null", "http://127.0.0.1:9999", "https://127.0.0.1"):
        r = opened.put(url, json=record, headers={**H, "origin": origin})
        assert r.status_code == 403 and "only from its own page" in r.json()["error"], origin
    r = opened.put(url, json=record, headers={**H, "sec-fetch-site": "cross-site"})
    assert r.status_code == 403
    r = opened.put(url, json=record, headers={**H, "origin": "http://127.0.0.1", "sec-fetch-site": "same-origin"})
    assert r.status_code == 200
    assert opened.put(url, json=record, headers=H).status_code == 200  # no Origin: not a browser
    # reading is not refused by Origin (the token guards it; CORS keeps the answer from the page)
    assert opened.get("/api/session", headers={**H, "origin": "http://evil.example"}).status_code == 200


# -- the painted mask: header first -----------------------------------------------------------------


def png_header(width, height):
    """The first bytes of a PNG declaring width x height (signature and IHDR, then nothing)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + b"\0\0\0\0"


def test_a_painted_mask_is_refused_from_its_header(opened, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("decoded before its size was checked")

    monkeypatch.setattr(session_mod.cv2, "imdecode", never)
    for (w, h), words in (((31000, 31000), "declares 31000x31000 pixels, over the limit"),
                          ((65, 48), "is 65x48 but the picture is 64x48")):
        body = {"mask_png": base64.b64encode(png_header(w, h)).decode()}
        r = opened.post("/api/normals/estimate", json=body, headers=H)
        assert r.status_code == 422 and words in r.json()["error"], r.text
    r = opened.post("/api/normals/estimate", json={"mask_png": base64.b64encode(b"GIF89a" + b"\0" * 30).decode()},
                    headers=H)
    assert r.status_code == 422 and "is not a PNG picture" in r.json()["error"]


def test_a_painted_mask_of_the_right_size_still_opens(opened):
    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 18, 255, -1)
    ok, data = cv2.imencode(".png", mask)
    r = opened.post("/api/normals/estimate", json={"mask_png": base64.b64encode(data.tobytes()).decode()},
                    headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["has_normals"] is True


# -- a real server: blocking, timeouts, memory ----------------------------------------------------------


class Live:
    """A real uvicorn server (the editor's configuration) on a free loopback port, in a thread."""

    def __init__(self, session, *, head_timeout=None, **app_options):  # noqa: F811
        import uvicorn

        self.app = create_app(session, TOKEN, **app_options)
        self.sock = bind("127.0.0.1", 0)
        self.port = self.sock.getsockname()[1]
        self.server = uvicorn.Server(server_config(self.app, head_timeout=head_timeout))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        while not self.server.started:
            time.sleep(0.02)

    def connect(self):
        s = socket.create_connection(("127.0.0.1", self.port))
        s.settimeout(60)  # a safety net: the server answers or closes long before
        return s

    def request(self, method, path, body=b"", headers=()):
        s = self.connect()
        head = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", f"X-RGBNWarp-Token: {TOKEN}",
                f"Content-Length: {len(body)}", "Connection: close", *headers]
        s.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + body)
        return read_all(s)

    def stop(self):
        self.server.should_exit = True
        self.thread.join(20)
        self.sock.close()


def read_all(s):
    chunks = []
    while True:
        try:
            data = s.recv(65536)
        except ConnectionResetError:
            break
        if not data:
            break
        chunks.append(data)
    s.close()
    return b"".join(chunks)


def status_of(answer):
    return int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/1.1 ") else None


@pytest.fixture
def live(session, files):  # noqa: F811
    session.open_files(files["shaded"], files["albedo"], files["normals"])
    servers = []

    def start(**options):
        servers.append(Live(session, **options))
        return servers[-1]

    yield start
    for srv in servers:
        srv.stop()


def test_a_slow_preview_does_not_hold_up_other_requests(live, monkeypatch):
    srv = live()
    session = srv.app.state.session
    started, release = threading.Event(), threading.Event()
    real = session.compute

    def slow(*args, **kwargs):  # a preview of many steps: seconds of work
        started.set()
        release.wait(60)
        return real(*args, **kwargs)

    monkeypatch.setattr(session, "compute", slow)
    answers = {}
    body = json.dumps({"sketch": lit_sketch()}).encode()
    worker = threading.Thread(target=lambda: answers.setdefault("preview", srv.request("POST", "/api/preview", body)))
    worker.start()
    try:
        assert started.wait(60)
        # the preview is computing (in its worker thread); the event loop answers meanwhile
        other = srv.request("GET", "/api/session")
        assert status_of(other) == 200 and not release.is_set() and "preview" not in answers
    finally:
        release.set()
        worker.join(60)
    assert status_of(answers["preview"]) == 200


def test_a_half_sent_request_head_is_timed_out(live):
    srv = live(head_timeout=0.5)
    s = srv.connect()
    s.sendall(b"GET /api/session HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finished
    assert read_all(s) == b""  # closed by the server, nothing answered
    s = srv.connect()  # one byte at a time does not keep it open either
    trickle = b"GET /api/session HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Padding: " + b"a" * 200
    try:
        for ch in trickle:  # 20 s of bytes, unless the server closes the connection first
            s.send(bytes([ch]))
            time.sleep(0.1)
        closed = read_all(s) == b""
    except (BrokenPipeError, ConnectionResetError):
        closed = True
        s.close()
    assert closed
    s = srv.connect()  # an idle connection that never sends anything
    assert read_all(s) == b""
    # a whole request is answered, and the connection kept for the next one
    answer = srv.request("GET", "/api/session")
    assert status_of(answer) == 200


def test_a_body_that_stops_arriving_gets_408(live):
    srv = live(body_timeout=0.5)
    s = srv.connect()
    s.sendall(f"POST /api/preview HTTP/1.1\r\nHost: 127.0.0.1\r\nX-RGBNWarp-Token: {TOKEN}\r\n"
              "Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{\"sketch\": ".encode())
    answer = read_all(s)
    assert status_of(answer) == 408 and b"stopped arriving" in answer


def rss_bytes():
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    pytest.skip("no /proc/self/status")


@pytest.mark.parametrize("token", [None, TOKEN])
def test_a_huge_body_costs_the_server_no_memory(live, token):
    srv = live()
    before = rss_bytes()
    s = srv.connect()
    head = ["POST /api/apply HTTP/1.1", "Host: 127.0.0.1", "Content-Type: application/json"]
    if token:  # with the token, chunked (no length): refused once past the limit, while arriving
        head += [f"X-RGBNWarp-Token: {token}", "Transfer-Encoding: chunked"]
    else:
        head += ["Content-Length: 1500000000"]
    s.sendall(("\r\n".join(head) + "\r\n\r\n").encode())
    chunk = b" " * (1 << 20)
    framed = (b"%x\r\n" % len(chunk)) + chunk + b"\r\n" if token else chunk
    sent = 0
    try:
        for _ in range(200):  # up to 200 MB, until the server closes the connection
            s.sendall(framed)
            sent += len(chunk)
    except (BrokenPipeError, ConnectionResetError):
        pass
    answer = read_all(s)
    assert status_of(answer) == (413 if token else 401), answer[:200]
    grown = rss_bytes() - before
    assert grown < 48 * 2**20 + app_mod.MAX_REQUEST_BYTES * (1 if token else 0), (sent, grown)


# -- the command line ---------------------------------------------------------------------------------


@pytest.mark.subprocess
def test_edit_refuses_a_bad_allow_host_in_one_line(files):  # noqa: F811
    proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", "--shaded",
                           str(files["shaded"]), "--allow-host", "bad name"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == "rgbnwarp: error: --allow-host: 'bad name' is not a host name or address"


@pytest.mark.subprocess
def test_edit_on_every_interface_still_refuses_other_hosts(files):  # noqa: F811
    proc = subprocess.Popen([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", "--host", "0.0.0.0",
                             "--shaded", str(files["shaded"])], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stdout.readline().strip()
        base, token = line.split("/?token=")
        port = int(base.rsplit(":", 1)[1])

        def ask(host):
            for _ in range(300):
                try:
                    s = socket.create_connection(("127.0.0.1", port), timeout=60)
                    break
                except OSError:
                    time.sleep(0.1)
            s.sendall(f"GET /api/session?token={token} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
            return status_of(read_all(s))

        assert ask(f"127.0.0.1:{port}") == 200
        assert ask(f"{socket.gethostname()}:{port}") == 200
        assert ask("evil.example") == 403
        assert ask("[::1]evil.example") == 403
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=60)
    assert "warning: the editor listens on 0.0.0.0" in err


def test_websocket_requests_are_closed(session):  # noqa: F811
    app = create_app(session, TOKEN)
    sent = []

    async def receive():
        return {"type": "websocket.connect"}

    async def send(message):
        sent.append(message)

    scope = {"type": "websocket", "path": "/api/session", "headers": [(b"host", b"evil.example")],
             "query_string": b""}
    asyncio.run(app(scope, receive, send))
    assert sent == [{"type": "websocket.close", "code": 1008}]
