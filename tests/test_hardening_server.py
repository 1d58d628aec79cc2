"""The server against hostile clients: a websocket connection-rate limit that turns a storm away
fast while a healthy tablet keeps its frames; a Host allow-list against DNS rebinding; 422 (not
500) for non-finite numbers in a body; security headers on every response; /docs from local
assets."""

from __future__ import annotations

import re
import time
import warnings

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient
    from starlette.testclient import WebSocketDenialResponse

from ecoheat_server.app import CSP, DOCS_CSP, create_app
from ecoheat_server.broadcast import ConnectLimiter
from ecoheat_server.deps import allowed_host, split_host
from ecoheat_server.settings import Settings
from tests.factories import (
    AUTH,
    BASE,
    TOKEN,
    WS_URL,
    app_client,
    client_of,
    real_server,
    server_settings,
)


class Overrides:
    """A Settings with some fields replaced (the fields the app reads with getattr, before and
    after they exist on Settings)."""

    def __init__(self, base, **kw) -> None:
        self._base = base
        self.__dict__.update(kw)

    def __getattr__(self, name):
        return getattr(self._base, name)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with app_client(tmp_path_factory.mktemp("runs"), autostart=True, token=TOKEN) as c:
        yield c


# ------------------------------------------------------------------ websocket churn
def test_limiter_is_a_token_bucket():
    now = [0.0]
    lim = ConnectLimiter(2.0, 5, clock=lambda: now[0])
    assert [lim.take() for _ in range(7)] == [True] * 5 + [False] * 2
    assert lim.retry_after_s() == pytest.approx(0.5)
    now[0] = 1.0  # 2 tokens back
    assert [lim.take() for _ in range(3)] == [True, True, False]
    now[0] = 100.0  # never more than the burst
    assert sum(lim.take() for _ in range(10)) == 5


@pytest.mark.slow
def test_default_rate_and_burst_come_from_the_settings(client):
    lim = client.app.state.ws_limiter
    assert (lim.rate, lim.burst) == (20.0, 40.0)


@pytest.mark.slow
def test_a_connect_storm_is_refused_fast_and_a_healthy_tablet_keeps_its_frames(tmp_path):
    app = create_app(server_settings(tmp_path, token=TOKEN))
    frozen = [0.0]  # the storm comes within one instant: only the burst gets in
    app.state.ws_limiter = ConnectLimiter(20.0, 5, clock=lambda: frozen[0])
    with client_of(app) as c, c.websocket_connect(WS_URL) as healthy:
        before = healthy.receive_json()["seq"]
        accepted = refused = 0
        slowest_refusal = 0.0
        for _ in range(60):
            t0 = time.perf_counter()
            try:
                with c.websocket_connect(WS_URL):
                    accepted += 1
            except WebSocketDenialResponse as exc:
                slowest_refusal = max(slowest_refusal, time.perf_counter() - t0)
                assert exc.status_code == 429 and "retry-after" in exc.headers
                refused += 1
        assert (accepted, refused) == (4, 56)  # the healthy one took the first token
        assert slowest_refusal < 1.0, slowest_refusal  # a few ms idle; loose for a loaded machine
        seqs = [healthy.receive_json()["seq"] for _ in range(5)]
        assert seqs[0] >= before and seqs == sorted(set(seqs))  # still streaming, in order
        st = c.get("/api/status").json()
        assert st["refused"]["ws_rate"] == 56 and st["clients"] == 1
        frozen[0] = 10.0  # later on the bucket is full again
        with c.websocket_connect(WS_URL) as ws:
            assert ws.receive_json()["type"] == "advisory"


@pytest.mark.slow
def test_the_client_cap_still_holds(tmp_path):
    settings = Overrides(server_settings(tmp_path, token=TOKEN), max_clients=1)
    with client_of(create_app(settings)) as c, c.websocket_connect(WS_URL) as ws:
        ws.receive_json()
        with pytest.raises(WebSocketDenialResponse) as exc:
            with c.websocket_connect(WS_URL):
                pass
        assert exc.value.status_code == 503
        assert c.get("/api/status").json()["refused"]["ws_full"] == 1


# ------------------------------------------------------------------ DNS rebinding
def test_dns_rebinding_host_equal_to_origin_is_refused(client):
    evil = "evil.example:8000"
    with pytest.raises(WebSocketDenialResponse) as exc:  # was: the advisory stream
        with client.websocket_connect(f"ws://{evil}/ws/advisory",
                                      headers={"origin": f"http://{evil}"}):
            pass
    assert exc.value.status_code == 400 and "rebinding" in exc.value.json()["detail"]
    for method, path in (("GET", "/api/status"), ("GET", "/"), ("POST", "/api/session")):
        r = client.request(method, path, headers={"host": evil, "origin": f"http://{evil}", **AUTH},
                           json={"action": "stop"} if method == "POST" else None)
        assert r.status_code == 400, (method, path)
    assert client.get("/api/status").json()["run"]["state"] == "running"  # the POST never ran
    refused = client.get("/api/status").json()["refused"]
    assert refused["ws_host"] >= 1 and refused["http_host"] >= 3


@pytest.mark.parametrize("host, ok", [
    ("127.0.0.1:8000", True), ("localhost:8000", True), ("LOCALHOST:8000", True),
    ("[::1]:8000", True), ("localhost", True),
    ("localhost:8001", False), ("evil.example:8000", False), ("evil.example", False),
    ("127.0.0.1.evil.example:8000", False), ("localhost:8000@evil", False), ("", False),
    ("[::1", False), ("localhost:99999", False),
])
def test_host_allow_list_rules(host, ok):
    assert allowed_host(host, Settings()) is ok


def test_configured_names_and_the_bind_address_are_allowed():
    s = Overrides(Settings(), allowed_hosts=["127.0.0.1", "tablet.lan", "proxy.lan:8443"],
                  host="192.0.2.7")
    assert allowed_host("tablet.lan:8000", s) and allowed_host("192.0.2.7:8000", s)
    assert allowed_host("proxy.lan:8443", s) and not allowed_host("proxy.lan:8000", s)
    assert not allowed_host("localhost:8000", s)  # replaced, not added to
    assert allowed_host("anything.lan:12345", Overrides(s, allowed_hosts=["anything.lan"], port=0))
    assert split_host("[fd00::2]:80") == ("fd00::2", 80)


def test_state_changing_request_from_another_origin_is_refused(client):
    r = client.post("/api/session", json={"action": "stop"},
                    headers={**AUTH, "origin": "http://evil.example"})
    assert r.status_code == 403
    assert client.get("/api/status").json()["run"]["state"] == "running"


# ------------------------------------------------------------------ 422, never 500
@pytest.mark.parametrize("body", [
    '{"action": "reset", "ambient_c": NaN}',
    '{"action": "reset", "ambient_c": Infinity}',
    '{"action": "reset", "ambient_c": -Infinity}',
    '{"action": "reset", "ambient_c": 1e999}',
    '{"action": "reset", "speedup": NaN}',
    '{"action": "reset", "seed": NaN}',
    '{"action": NaN}',
    '[NaN]',
    'NaN',
])
def test_non_finite_numbers_in_a_body_are_422(client, body):
    r = client.post("/api/session", content=body,
                    headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422, r.text  # was: 500
    assert r.json()["detail"]
    assert client.get("/api/status").json()["run"]["state"] == "running"


DEEP = 5000  # nested beyond Python's recursion limit, within the 16 KiB body limit
BAD_BODIES = {  # bytes -> what is wrong (each was a 500, or a 400 from FastAPI's parser)
    "lone high surrogate": b'{"action": "\\ud800"}',
    "lone low surrogate": b'{"action": "start", "scenario": "\\udfff"}',
    "surrogate in a key": b'{"\\udc00": 1, "action": "stop"}',
    "surrogate deep in a list": b'{"action": "stop", "x": [[["\\ud83d"]]]}',
    "reversed pair": b'{"action": "\\ude00\\ud83d"}',
    "invalid UTF-8": b'{"action": "\xff\xfe"}',
    "truncated UTF-8": b'{"action": "stop\xc3"}',
    "overlong UTF-8": b'{"action": "\xc0\xaf"}',
    "UTF-16 body": '{"action": "stop"}'.encode("utf-16"),
    "CESU surrogate bytes": b'{"action": "\xed\xa0\x80"}',
    "nested 33 deep": b'{"action": "stop", "x": ' + b"[" * 33 + b"]" * 33 + b"}",
    "nested 900 deep": b"[" * 900 + b"]" * 900,
    "nested beyond recursion": b"[" * DEEP + b"]" * DEEP,
    "objects beyond recursion": b'{"a":' * 2000 + b"1" + b"}" * 2000,
    "5000-digit integer": b'{"action": "reset", "seed": ' + b"9" * 5000 + b"}",
    "400-digit integer": b'{"action": "reset", "seed": ' + b"9" * 400 + b"}",
    "400-digit ambient": b'{"action": "reset", "ambient_c": -' + b"9" * 400 + b"}",
    "seed 2^31": b'{"action": "reset", "seed": 2147483648}',
    "float seed": b'{"action": "reset", "seed": 1.0}',
    "1e-300 speedup": b'{"action": "reset", "speedup": 1e-300}',
    "speedup below 0.01": b'{"action": "reset", "speedup": 0.009}',
    "speedup 0": b'{"action": "reset", "speedup": 0}',
    "speedup -1e308": b'{"action": "reset", "speedup": -1e308}',
    "tiny denormal speedup": b'{"action": "reset", "speedup": 5e-324}',
    "huge exponent": b'{"action": "reset", "ambient_c": 1e99999999}',
}


@pytest.fixture(scope="module")
def raw_client(tmp_path_factory):
    """A client that sees the 500 a bug would give (instead of the exception), no run started."""
    app = create_app(server_settings(tmp_path_factory.mktemp("runs"), token=TOKEN,
                                     api_burst=1000), autostart=False)
    with TestClient(app, base_url=BASE, raise_server_exceptions=False) as c:
        yield c


@pytest.mark.parametrize("name", BAD_BODIES)
@pytest.mark.parametrize("auth", [True, False], ids=["token", "no-token"])
def test_an_unreadable_or_out_of_range_body_is_422_with_the_headers(raw_client, name, auth):
    r = raw_client.post("/api/session", content=BAD_BODIES[name],
                        headers={**(AUTH if auth else {}), "content-type": "application/json"})
    expect = {422} if auth else {401, 422}  # no token: 401, unless the bytes are unreadable
    assert r.status_code in expect, (name, r.status_code, r.text[:200])
    assert r.headers["x-content-type-options"] == "nosniff" and r.headers["x-frame-options"]
    assert r.json()["detail"]
    assert raw_client.get("/api/status").json()["run"]["state"] in ("idle", "stopped")


def test_the_speedup_bound_is_the_run_configurations_at_both_ends(raw_client):
    r = raw_client.post("/api/session", json={"action": "stop", "speedup": 0.01}, headers=AUTH)
    assert r.status_code == 422 and "stop takes no run parameters" in r.text  # in range
    r = raw_client.post("/api/session", json={"action": "stop", "speedup": 0.0099}, headers=AUTH)
    assert r.status_code == 422 and "greater than or equal to 0.01" in r.text


def test_a_valid_surrogate_pair_is_not_refused_for_its_encoding(raw_client):
    r = raw_client.post("/api/session", content=b'{"action": "\\ud83d\\ude00"}',
                        headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["type"] == "literal_error"
    assert r.json()["detail"][0]["input"] == "\U0001f600"


def test_the_422_renders_whatever_it_echoes():
    from ecoheat_server.app import SafeJSONResponse

    body = SafeJSONResponse({"input": "\ud800", "ok": "\u00e9"}).body
    assert body == b'{"input":"\\ud800","ok":"\\u00e9"}'


def test_a_bug_is_a_500_with_the_security_headers(tmp_path):
    app = create_app(server_settings(tmp_path, token=TOKEN), autostart=False)

    @app.get("/api/boom")
    def boom() -> dict:
        raise RuntimeError("a bug")

    app.router.routes.insert(0, app.router.routes.pop())  # before the tablet page's mount at /

    with TestClient(app, base_url=BASE, raise_server_exceptions=False) as c:
        r = c.get("/api/boom")
    assert r.status_code == 500 and r.json() == {"detail": "internal server error"}
    assert r.headers["content-security-policy"] == CSP and r.headers["x-frame-options"] == "DENY"
    assert "a bug" not in r.text


# ------------------------------------------------------------------ headers and /docs
@pytest.mark.parametrize("method, path, code", [
    ("GET", "/", 200), ("GET", "/app.js", 200), ("GET", "/api/health", 200),
    ("GET", "/api/status", 200), ("GET", "/openapi.json", 200), ("GET", "/nope", 404),
    ("POST", "/api/session", 401), ("GET", "/docs", None),
])
def test_security_headers_on_every_response(client, method, path, code):
    r = client.request(method, path, json={} if method == "POST" else None)
    if code is not None:
        assert r.status_code == code
    h = r.headers
    assert h["content-security-policy"] == (DOCS_CSP if path == "/docs" and code is None
                                            and r.status_code == 200 else CSP)
    assert "script-src 'self';" in h["content-security-policy"]
    assert h["x-content-type-options"] == "nosniff"
    assert h["x-frame-options"] == "DENY" and "frame-ancestors 'none'" in CSP
    assert h["referrer-policy"] == "no-referrer"


def test_refusals_carry_the_headers_too(client):
    r = client.get("/api/health", headers={"host": "evil.example"})
    assert r.status_code == 400 and r.headers["x-frame-options"] == "DENY"
    r = client.post("/api/session", content=b"x" * 20000,
                    headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 413 and r.headers["x-content-type-options"] == "nosniff"


def test_csp_header_allows_what_the_tablet_page_loads(client):
    html = client.get("/").text
    meta = re.search(r'http-equiv="Content-Security-Policy"\s+content="([^"]+)"', html).group(1)
    header = dict(d.strip().split(" ", 1) for d in CSP.split(";"))
    for directive in meta.split(";"):  # the header is at least as permissive as the page needs
        name, _, value = directive.strip().partition(" ")
        assert header[name] == value, name
    for src in re.findall(r'(?:src|href)="([^"]+)"', html):
        assert not re.match(r"(https?:)?//", src)  # 'self' only


def test_docs_use_local_assets_only(client):
    r = client.get("/docs")
    if r.status_code == 404:  # the package with the assets is missing: off, and says why
        assert "fastapi-offline" in r.json()["detail"] and "CDN" in r.json()["detail"]
        return
    assert r.status_code == 200
    assert not re.search(r"https?://", r.text) and "cdn" not in r.text.lower()
    refs = re.findall(r'(?:src|href)="([^"]+)"', r.text)
    assert "/docs-assets/swagger-ui-bundle.js" in refs and "/docs-init.js" in refs
    for ref in refs:
        got = client.get(ref)
        assert got.status_code == 200 and len(got.content) > 100, ref
    init = client.get("/docs-init.js")
    assert "/openapi.json" in init.text and "validatorUrl: null" in init.text
    assert "<script>" not in r.text  # no inline script: script-src 'self' holds


def test_without_the_assets_package_docs_are_off_and_say_why(tmp_path, monkeypatch):
    import ecoheat_server.app as app_mod

    monkeypatch.setattr(app_mod, "_docs_assets", lambda: None)
    with app_client(tmp_path) as c:
        r = c.get("/docs")
        assert r.status_code == 404 and "no CDN" in r.json()["detail"]
        assert c.get("/openapi.json").status_code == 200
        assert c.get("/redoc").status_code == 404


# ------------------------------------------------------------------ per-address cap, idle timeout
def test_connections_per_address_are_capped_and_counted(tmp_path):
    with app_client(tmp_path, max_clients_per_addr=2) as c:
        with c.websocket_connect(WS_URL), c.websocket_connect(WS_URL):
            with pytest.raises(WebSocketDenialResponse) as exc:
                with c.websocket_connect(WS_URL):
                    pass
            assert exc.value.status_code == 429
            assert "Retry-After" in exc.value.headers or "retry-after" in exc.value.headers
        with c.websocket_connect(WS_URL):  # the address's slots are free again
            pass
        refused = c.get("/api/status").json()["refused"]
        assert refused["ws_per_addr"] == 1 and "ws_rate" not in refused


def test_per_address_cap_default_comes_from_the_settings():
    assert Settings().max_clients_per_addr == 8 and Settings().ws_idle_timeout_s == 20.0
    assert Settings(max_clients_per_addr=3).max_clients_per_addr == 3
    with pytest.raises(ValueError):
        Settings(max_clients_per_addr=0)


def test_a_websocket_that_answers_no_ping_is_closed_by_the_idle_timeout(tmp_path):
    """A client that completes the handshake and then neither reads nor answers the keepalive
    ping is closed (and counted ``ws_idle``). Bounded wait, no timing assert."""
    import socket

    with real_server(tmp_path, ws_idle_timeout_s=1.0) as (app, port):
        s = socket.create_connection(("127.0.0.1", port), timeout=15)
        s.sendall((f"GET /ws/advisory HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket"
                   f"\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                   f"Sec-WebSocket-Version: 13\r\n\r\n").encode())
        got = b""
        while b"\r\n\r\n" not in got:
            got += s.recv(1024)
        assert b" 101 " in got.split(b"\r\n", 1)[0]
        while True:  # read (a ping arrives) but never answer: the server gives up and closes
            chunk = s.recv(4096)
            if not chunk:
                break
        s.close()
        assert app.state.refused["ws_idle"] == 1


def test_a_connection_that_never_completes_a_request_is_closed(tmp_path):
    """Slowloris: a socket that sends half a request line and stops is closed after the
    request deadline (counted ``http_slow``); a websocket opened within it outlives it, and a
    normal request on another connection is served. Bounded waits, no timing assert."""
    import socket

    with real_server(tmp_path, ws_idle_timeout_s=30.0, request_timeout_s=0.5) as (app, port):
        ws = socket.create_connection(("127.0.0.1", port), timeout=15)
        ws.sendall((f"GET /ws/advisory HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket"
                    f"\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                    f"Sec-WebSocket-Version: 13\r\n\r\n").encode())
        got = b""
        while b"\r\n\r\n" not in got:
            got += ws.recv(1024)
        assert b" 101 " in got.split(b"\r\n", 1)[0]
        slow = socket.create_connection(("127.0.0.1", port), timeout=15)
        slow.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.")  # and nothing more
        assert slow.recv(1024) == b""  # closed by the server, with no response
        slow.close()
        assert app.state.refused["http_slow"] == 1
        ok = socket.create_connection(("127.0.0.1", port), timeout=15)
        ok.sendall(f"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
                   .encode())
        assert b" 200 " in ok.recv(1024).split(b"\r\n", 1)[0]
        ok.close()
        time.sleep(1.0)  # past the deadline: the websocket is the websocket protocol's now
        ws.setblocking(False)
        try:
            assert ws.recv(1) != b""  # data (a frame) or nothing yet, but not closed
        except BlockingIOError:
            pass
        ws.close()


# ------------------------------------------------------------------ the loop's process dies
def _wait_status(client, done, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        r = client.get("/api/status")
        assert r.status_code == 200, r.text
        st = r.json()
        if done(st["run"]) or time.monotonic() > deadline:
            return st
        time.sleep(0.1)


@pytest.mark.slow
def test_when_the_loops_process_dies_the_run_fails_and_the_server_answers(tmp_path):
    """``LoopWorker``: the tick loop's process killed (SIGKILL, as the OOM killer would) fails
    the run in ``/api/status`` with the exit code; the server keeps answering, and the next
    start spawns a new process that runs."""
    import os
    import signal

    app = create_app(server_settings(tmp_path, token=TOKEN), isolate=True)
    running = lambda run: run.get("state") == "running" and run.get("ticks", 0) > 0  # noqa: E731
    with client_of(app) as client:
        st = _wait_status(client, running, 120.0)  # spawn, imports, warm-up on a loaded box
        assert running(st["run"]), st["run"]
        worker = app.state.session._worker
        old_pid = worker.proc.pid
        os.kill(old_pid, signal.SIGKILL)
        st = _wait_status(client, lambda run: run.get("state") == "failed", 20.0)
        assert st["run"]["state"] == "failed"
        assert st["run"]["error"] == "the tick loop's process died (exit code -9)"
        for path in ("/api/health", "/api/status", "/"):
            assert client.get(path).status_code == 200, path
        r = client.post("/api/session", json={"action": "start"}, headers=AUTH)
        assert r.status_code == 200, r.text
        st = _wait_status(client, running, 120.0)
        assert running(st["run"]), st["run"]
        assert app.state.session._worker.proc.pid != old_pid


def test_the_first_request_deadline_never_keeps_a_connection_alive():
    """The deadline's timer sits in the loop's heap for request_timeout_s; it must not hold the
    HTTP protocol (and through it the transport, socket and h11 state) of a connection that is
    upgraded to a websocket (this protocol's connection_lost never runs then) or closed. Held,
    every churned connection lived 10 s, and the web process's full garbage collections took
    150-200 ms (docs/server.md, churn)."""
    import asyncio
    import collections
    import socket
    import weakref

    import uvicorn
    from uvicorn.server import ServerState

    from ecoheat_server.app import request_deadline_http_protocol

    proto_cls = request_deadline_http_protocol(collections.Counter(), timeout_s=60.0,
                                               max_per_addr=4)

    def holds(handle, obj) -> bool:
        cb = handle._callback
        return getattr(cb, "__self__", None) is obj or any(a is obj for a in handle._args)

    async def main():
        loop = asyncio.get_running_loop()
        config = uvicorn.Config(app=lambda scope, receive, send: None, lifespan="off")
        config.load()
        a, b = socket.socketpair()
        transport, proto = await loop.connect_accepted_socket(
            lambda: proto_cls(config=config, server_state=ServerState(), app_state={}), a)
        live = [h for h in loop._scheduled if not h.cancelled()]
        assert len(live) >= 1  # the deadline is armed while no request came
        assert not any(holds(h, proto) for h in loop._scheduled), \
            "a timer in the loop's heap holds the protocol"
        ref = weakref.ref(proto)
        transport.close()
        await asyncio.sleep(0)
        b.close()
        return ref

    ref = asyncio.run(main())
    import gc

    gc.collect()
    assert ref() is None
