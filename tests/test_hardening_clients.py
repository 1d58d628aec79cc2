"""Slow and greedy clients against a real uvicorn on loopback (``serve``'s own socket and
configuration, real sockets, no mocks): a request's deadline covers its headers and its body, and
each kept-alive request; one address holds a bounded number of HTTP connections; the REST API has
a token bucket per address (429 with Retry-After); a websocket's control frames and ping
messages are capped per second. ``slow_client_figures`` measures it all against any server (the
tests here, and ``scripts/bench_faults.py --only slow`` against ``ecoheat serve``'s settings).

Client sockets bind distinct loopback addresses (127.0.0.2, ...): each scenario is its own
"client address", so the per-address limits of one do not touch another (nor the status
requests, from 127.0.0.1)."""

from __future__ import annotations

import json
import os
import select
import socket
import threading
import time
import urllib.request

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect as ws_connect

from tests.factories import TOKEN, real_server

pytestmark = pytest.mark.slow  # real uvicorn servers and sockets: ~9 s (make test-fast skips them)

SLACK_S = 0.5  # a close observed this late after its deadline still counts as on time (a loaded box)
WS_KEY = "dGhlIHNhbXBsZSBub25jZQ=="


def _connect(port: int, src: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind((src, 0))
    s.settimeout(10.0)
    s.connect(("127.0.0.1", port))
    return s


def _request(port: int, method: str = "GET", path: str = "/api/health", body: bytes = b"",
             headers: dict | None = None) -> bytes:
    head = [f"{method} {path} HTTP/1.1", f"Host: 127.0.0.1:{port}"]
    if body or method == "POST":
        head += [f"Content-Length: {len(body)}", "Content-Type: application/json"]
    head += [f"{k}: {v}" for k, v in (headers or {}).items()]
    return ("\r\n".join(head) + "\r\n\r\n").encode() + body


def _status(data: bytes) -> int | None:
    line = data.split(b"\r\n", 1)[0].split()
    return int(line[1]) if len(line) > 1 and line[1].isdigit() else None


def _read_response(s: socket.socket) -> bytes:
    """One whole response (headers and a Content-Length body) from a kept-alive connection."""
    got = b""
    while b"\r\n\r\n" not in got:
        chunk = s.recv(65536)
        if not chunk:
            return got
        got += chunk
    head, _, rest = got.partition(b"\r\n\r\n")
    length = next((int(v) for k, _, v in (ln.partition(b":") for ln in head.split(b"\r\n")[1:])
                   if k.strip().lower() == b"content-length"), 0)
    while len(rest) < length:
        rest += s.recv(65536)
    return got


def hold(s: socket.socket, t0: float, limit_s: float, drip: bytes = b"",
         every_s: float = 0.2) -> dict:
    """Keep ``s`` open, sending ``drip`` one byte every ``every_s`` (a trickle), until the server
    closes it or ``limit_s`` after ``t0``: when it closed (s after ``t0``; None: still open) and
    the status of any response it sent meanwhile."""
    got, i = b"", 0
    while time.monotonic() - t0 < limit_s:
        readable, _, _ = select.select([s], [], [], every_s)
        if readable:
            try:
                chunk = s.recv(65536)
            except OSError:
                chunk = b""
            if not chunk:
                return {"closed_after_s": round(time.monotonic() - t0, 3),
                        "response": _status(got)}
            got += chunk
        elif i < len(drip):
            try:
                s.sendall(drip[i:i + 1])
            except OSError:
                return {"closed_after_s": round(time.monotonic() - t0, 3),
                        "response": _status(got)}
            i += 1
    return {"closed_after_s": None, "response": _status(got)}


def _scenarios(port: int, deadline_s: float, keep_alive_s: float) -> dict:
    """Name -> (setup, drip, the deadline that must close it). ``setup(s, connecting,
    connected)`` sends what comes before the hold and returns two instants between which the
    server's deadline started."""
    body_head = _request(port, "POST", "/api/session").replace(b"Content-Length: 0",
                                                               b"Content-Length: 200")

    def fresh(data: bytes):  # the deadline counts from the accept: between connect's ends
        def setup(s, connecting: float, connected: float):
            s.sendall(data)
            return connecting, connected
        return setup

    def after_response(data: bytes):  # from the first response: between its request and its end
        def setup(s, connecting: float, connected: float):
            sent = time.monotonic()
            s.sendall(_request(port))
            first = _read_response(s)
            assert _status(first) == 200, first[:100]
            read = time.monotonic()
            s.sendall(data)
            return sent, read
        return setup

    return {
        "headers_stalled": (fresh(b"GET /api/health HTTP/1.1\r\nHost: 127.0."), b"", deadline_s),
        "headers_trickle": (fresh(b""), _request(port), deadline_s),
        "body_stalled": (fresh(body_head + b'{"action"'), b"", deadline_s),
        "body_trickle": (fresh(body_head), b'{"action": "stop"}' + b" " * 200, deadline_s),
        "keepalive_idle": (after_response(b""), b"", keep_alive_s),
        "keepalive_headers_trickle": (after_response(b""), _request(port), deadline_s),
        "keepalive_body_trickle": (after_response(body_head), b" " * 200, deadline_s),
    }


def slow_connections(port: int, deadline_s: float, keep_alive_s: float) -> dict:
    """Each slow scenario on its own connection (and address), all at once: when the server
    closed it against its deadline."""
    out: dict = {}

    def one(i: int, name: str, spec) -> None:
        setup, drip, due = spec
        connecting = time.monotonic()
        s = _connect(port, f"127.0.0.{10 + i}")
        try:
            lo, hi = setup(s, connecting, time.monotonic())
            r = hold(s, hi, due + 5.0, drip)  # closed_after_s: from the latest possible start
        finally:
            s.close()
        closed = r["closed_after_s"]
        out[name] = {**r, "deadline_s": due,
                     "within": closed is not None and closed <= due + SLACK_S,
                     "not_before": closed is not None and closed + (hi - lo) >= due - 0.01}

    threads = [threading.Thread(target=one, args=(i, name, spec))
               for i, (name, spec) in enumerate(_scenarios(port, deadline_s, keep_alive_s).items())]
    for th in threads:
        th.start()
    for th in threads:
        th.join(deadline_s + keep_alive_s + 30)
    return out


def _fds(pid: int | None) -> int | None:
    if pid is None:
        return None
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def slow_body_flood(port: int, n: int, deadline_s: float, server_pid: int | None = None,
                    src: str = "127.0.0.3", path: str = "/") -> dict:
    """``n`` connections from one address, each sending a POST's headers (to ``path``: the page,
    whose requests the REST rate limit does not count, so only the connection cap and the
    deadline act) and the start of its body, then nothing: how many were closed at once (the
    per-address cap: a 429, or a reset when the server closed with the request unread) and how
    many by the deadline, and when the last one closed; the server's open descriptors (before,
    at most) when its pid is known."""
    fds_before = _fds(server_pid)
    fds_max = [fds_before or 0]
    stop = threading.Event()

    fds_held: list[int | None] = [None]  # a second after the flood began: what it holds

    def sample() -> None:
        start = time.monotonic()
        while not stop.is_set():
            n_fds = _fds(server_pid)
            if n_fds is not None:
                fds_max[0] = max(fds_max[0], n_fds)
                if fds_held[0] is None and time.monotonic() - start >= 1.0:
                    fds_held[0] = n_fds
            time.sleep(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    head = _request(port, "POST", path).replace(b"Content-Length: 0",
                                                b"Content-Length: 200") + b'{"act'
    t0 = time.monotonic()
    socks, opened, first = [], {}, {}
    for _ in range(n):
        s = _connect(port, src)
        opened[s.fileno()] = time.monotonic()
        s.setblocking(False)
        try:
            s.send(head)
        except OSError:
            pass
        socks.append(s)
    opened_s = time.monotonic() - t0
    open_ = {s.fileno(): s for s in socks}
    at_once = at_deadline = late = saw_429 = 0
    last = 0.0
    while open_ and time.monotonic() - t0 < deadline_s + opened_s + 10.0:
        readable, _, _ = select.select(list(open_.values()), [], [], 0.2)
        for s in readable:
            try:
                chunk = s.recv(65536)
            except OSError:
                chunk = b""
            if chunk:
                first.setdefault(s.fileno(), chunk)
                continue
            now = time.monotonic()
            held = now - opened[s.fileno()]
            saw_429 += _status(first.get(s.fileno(), b"")) == 429
            if held < deadline_s - 0.05:
                at_once += 1
            elif held <= deadline_s + SLACK_S:
                at_deadline += 1
            else:
                late += 1
            last = max(last, now - t0)
            del open_[s.fileno()]
    stop.set()
    sampler.join(1)
    for s in socks:
        s.close()
    return {"connections": n, "opened_in_s": round(opened_s, 3),
            "closed_at_once": at_once, "of_which_429_seen": saw_429,
            "closed_at_deadline": at_deadline, "closed_late": late, "still_open": len(open_),
            "last_closed_after_s": round(last, 3), "deadline_s": deadline_s,
            "within": not open_ and late == 0,
            "server_fds_before": fds_before, "server_fds_max": fds_max[0] if fds_before else None,
            "server_fds_after_1s": fds_held[0]}


def wrong_token_posts(port: int, n: int = 300, src: str = "127.0.0.4") -> dict:
    """``n`` POSTs with a wrong token on one kept-alive connection, as fast as the server
    answers: the statuses, whether every 429 says Retry-After and every response carries the
    security headers."""
    s = _connect(port, src)
    codes: dict[int, int] = {}
    retry_after = headers_ok = 0
    t0 = time.monotonic()
    try:
        for _ in range(n):
            s.sendall(_request(port, "POST", "/api/session", b'{"action": "stop"}',
                               {"Authorization": "Bearer wrong-token-0123456789"}))
            r = _read_response(s)
            code = _status(r)
            codes[code] = codes.get(code, 0) + 1
            head = r.split(b"\r\n\r\n", 1)[0].lower()
            retry_after += code == 429 and b"\r\nretry-after: " in head
            headers_ok += b"\r\nx-content-type-options: nosniff" in head
    finally:
        s.close()
    return {"requests": n, "wall_s": round(time.monotonic() - t0, 2), "status": codes,
            "429_with_retry_after": retry_after, "with_security_headers": headers_ok}


def ping_flood(port: int, seconds: float = 3.0, app_level: bool = False) -> dict:
    """Websocket pings as fast as the socket takes them (protocol ping frames, or ``{"type":
    "ping"}`` messages): how many were sent before the server closed the connection, when, and
    the close code (``None`` when the close frame was lost: the server closed the socket with
    pings still unread, and the kernel answered them with a reset)."""
    sent = 0
    t0 = time.monotonic()
    code = reason = closed = None
    try:
        with ws_connect(f"ws://127.0.0.1:{port}/ws/advisory", open_timeout=10,
                        close_timeout=2) as ws:
            while time.monotonic() - t0 < seconds:
                if app_level:
                    ws.send('{"type": "ping"}')
                else:
                    ws.ping()
                sent += 1
            ws.recv(timeout=2)  # still open: a frame
    except ConnectionClosed as exc:
        closed = round(time.monotonic() - t0, 3)
        rcvd = exc.rcvd
        code, reason = (rcvd.code, rcvd.reason) if rcvd is not None else (None, None)
    except TimeoutError:
        pass
    return {"kind": "message" if app_level else "frame", "sent": sent, "close_code": code,
            "close_reason": reason, "closed_after_s": closed}


def status_of(port: int) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=10) as r:
        return json.load(r)


def slow_client_figures(port: int, *, deadline_s: float, keep_alive_s: float, flood: int,
                        server_pid: int | None = None) -> dict:
    """The figures of ``--only slow``: each slow scenario closed against its deadline, a flood of
    slow bodies from one address, wrong-token POSTs against the rate limit, ping floods; the
    server's ``refused`` counters after."""
    res = {"slow": slow_connections(port, deadline_s, keep_alive_s),
           "flood": slow_body_flood(port, flood, deadline_s, server_pid),
           "rate": wrong_token_posts(port),
           "ping_frames": ping_flood(port), "ping_messages": ping_flood(port, app_level=True)}
    res["refused"] = status_of(port)["refused"]
    return res


# ------------------------------------------------------------------ the tests
DEADLINE_S, KEEP_ALIVE_S = 1.5, 1.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with real_server(tmp_path_factory.mktemp("runs"), token=TOKEN, request_timeout_s=DEADLINE_S,
                     keep_alive_timeout_s=KEEP_ALIVE_S, max_connections_per_addr=16,
                     api_requests_per_s=2.0, api_burst=10, ws_control_per_s=5.0) as (app, port):
        yield app, port


def test_every_slow_connection_is_closed_within_its_deadline(server):
    app, port = server
    before = dict(app.state.refused)
    r = slow_connections(port, DEADLINE_S, KEEP_ALIVE_S)
    for name, fig in r.items():
        assert fig["within"] and fig["not_before"], (name, fig)
        assert fig["response"] is None, (name, fig)  # closed, no response
    got = {k: app.state.refused[k] - before.get(k, 0) for k in ("http_slow", "http_slow_body")}
    assert got == {"http_slow": 3, "http_slow_body": 3}, got  # keepalive_idle is uvicorn's


def test_the_deadline_is_on_receiving_the_request_not_on_answering_it(tmp_path):
    """A request received in time whose answer takes longer than the deadline is answered."""
    import asyncio

    def routes(app):
        @app.get("/api/slow-answer")
        async def slow_answer() -> dict:
            await asyncio.sleep(2 * 0.5)
            return {"ok": True}

        app.router.routes.insert(0, app.router.routes.pop())  # before the page's mount at /

    with real_server(tmp_path, request_timeout_s=0.5, routes=routes) as (app, port):
        s = _connect(port, "127.0.0.5")
        s.sendall(_request(port, path="/api/slow-answer"))
        assert _status(_read_response(s)) == 200
        s.sendall(_request(port, path="/api/slow-answer"))  # and the next kept-alive one
        assert _status(_read_response(s)) == 200
        s.close()
        assert app.state.refused["http_slow"] == 0


def test_one_address_holds_at_most_its_connections(server):
    app, port = server
    before = app.state.refused["http_per_addr"]
    r = slow_body_flood(port, 60, DEADLINE_S)
    assert r["within"] and r["still_open"] == 0, r
    assert (r["closed_at_once"], r["closed_at_deadline"]) == (60 - 16, 16), r
    assert app.state.refused["http_per_addr"] - before == 60 - 16
    ok = _connect(port, "127.0.0.6")  # another address is served meanwhile
    ok.sendall(_request(port))
    assert _status(_read_response(ok)) == 200
    ok.close()


def test_the_connection_beyond_the_cap_gets_a_429_with_the_headers(server):
    app, port = server
    held = [_connect(port, "127.0.0.8") for _ in range(16)]
    try:
        time.sleep(0.2)  # all 16 accepted
        extra = _connect(port, "127.0.0.8")  # sends nothing: it reads the 429 in full
        t0, got = time.monotonic(), b""
        while chunk := extra.recv(65536):
            got += chunk
        extra.close()
        assert time.monotonic() - t0 < 1.0
        head = got.split(b"\r\n\r\n", 1)[0].lower()
        assert _status(got) == 429 and b"\r\nretry-after: 5" in head, got
        assert b"\r\nx-content-type-options: nosniff" in head and b"frame-ancestors" in head
        assert b"too many connections" in got
    finally:
        for s in held:
            s.close()


def test_the_rest_api_has_a_token_bucket_per_address(server):
    app, port = server
    r = wrong_token_posts(port, n=30, src="127.0.0.7")
    assert r["status"].get(403, 0) >= 10 and r["status"].get(429, 0) >= 10, r
    assert r["429_with_retry_after"] == r["status"][429], r
    assert r["with_security_headers"] == 30, r
    page = _connect(port, "127.0.0.7")  # the tablet page is not the REST API: not limited
    page.sendall(_request(port, path="/"))
    assert _status(_read_response(page)) == 200
    page.close()
    assert app.state.refused["http_rate"] >= 10


@pytest.mark.parametrize("app_level", [False, True], ids=["ping-frames", "ping-messages"])
def test_a_websocket_ping_flood_is_closed(server, app_level):
    app, port = server
    before = app.state.refused["ws_control"]
    r = ping_flood(port, seconds=3.0, app_level=app_level)
    assert r["closed_after_s"] is not None and r["close_code"] in (1008, None), r
    assert r["sent"] < 1000, r  # closed after about a second's worth (5/s, as many at once)
    assert app.state.refused["ws_control"] == before + 1


def test_a_tablet_within_the_cap_keeps_its_stream(server):
    app, port = server
    with ws_connect(f"ws://127.0.0.1:{port}/ws/advisory", open_timeout=10) as ws:
        for _ in range(8):  # 4 a second of each, for 2 s: under the cap of 5
            ws.ping()
            ws.send('{"type": "ping"}')
            time.sleep(0.25)
        ws.send('{"type": "ping"}')
        with pytest.raises(TimeoutError):  # no run, so no frames; but not closed
            ws.recv(timeout=0.5)
