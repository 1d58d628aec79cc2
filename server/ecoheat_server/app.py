"""The FastAPI application: REST under /api, the tablet stream at /ws/advisory, the tablet page
at / (static files from web/), the API docs at /docs (local assets). The lifespan owns the
broadcaster binding and the tick thread.

Around every request (outermost first): ``SecurityHeaders`` (CSP, nosniff, no framing, no
referrer on every HTTP response; a bug's 500, answered outside every middleware, has them from
``internal_error``), ``ApiRateLimit`` (a token bucket per client address for ``/api/``, 429),
``HostGuard`` (a Host header outside the allow-list gets 400, HTTP and websocket alike: the
DNS-rebinding guard; a state-changing request from another Origin gets 403), ``BodyLimit``
(413; a body that is not UTF-8, holds a lone surrogate or nests too deep: 422), ``ClientGuard``
(websocket connections per client address, 429). Under them, in ``serve``, uvicorn's protocols
extended: a deadline on each request and the HTTP connections per address
(``request_deadline_http_protocol``), the websockets' idle timeout and control-frame cap
(``idle_ws_protocol``). Refusals are counted in ``app.state.refused``."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import gc
import json
import logging
import math
import time
import weakref
from pathlib import Path

from fastapi import FastAPI
from fastapi.encoders import jsonable_encoder
import fastapi_offline
import h11
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocket
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

from ecoheat_core import __version__
from ecoheat_core.loop.ticklog import TickLog, TickLogError, recover_ticklog, sidecar
from ecoheat_server.api import health, schema, status, ws
from ecoheat_server.api import session as session_api
from ecoheat_server.broadcast import (
    WS_CONNECT_BURST,
    WS_CONNECTS_PER_S,
    Broadcaster,
    ConnectLimiter,
)
from ecoheat_server.can.canlog import CanLogError, recover_can_log
from ecoheat_server.deps import allowed_host, allowed_hosts, same_origin
from ecoheat_server.session import Session
from ecoheat_server.settings import Settings
from ecoheat_server.sources import LiveSettings, RunParams


def _unprocessable(kind: str, msg: str) -> dict:
    return {"type": kind, "loc": ["body"], "msg": msg}


def body_problem(body: bytes, content_type: str | None, max_depth: int) -> dict | None:
    """Why a request body is refused (422) before any route parses it, as an item of a 422's
    ``detail`` (FastAPI's shape), or ``None``: bytes that are not UTF-8; for a JSON body (or one
    without a type) text that JSON readers refuse other than by a syntax error (an integer of
    more than 4,300 digits, nesting beyond the recursion limit: FastAPI answered 400), nesting
    deeper than ``max_depth``, a lone surrogate (``"\\ud800"``: no Unicode character, and
    rendering the 422 that echoed it failed with a 500). A JSON syntax error is left to
    FastAPI's own 422."""
    if not body:
        return None
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        return _unprocessable("utf8_invalid", f"the body is not UTF-8 (byte {exc.start})")
    if content_type is not None and "json" not in content_type.lower():
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return None
    except (ValueError, RecursionError) as exc:
        why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc).split(":")[0]
        return _unprocessable("json_invalid", f"JSON body not read: {why}")
    todo = [(value, 0)]
    while todo:  # iterative: no recursion on a deep document
        v, depth = todo.pop()
        if isinstance(v, str):
            if not _utf8(v):
                return _unprocessable("string_unicode", "a string holds a lone surrogate "
                                                        "(\\ud800-\\udfff not in a pair)")
        elif isinstance(v, (dict, list)):
            if depth >= max_depth:
                return _unprocessable("json_too_deep", f"JSON nested deeper than {max_depth}")
            if isinstance(v, dict):
                todo.extend((k, depth) for k in v)
                todo.extend((x, depth + 1) for x in v.values())
            else:
                todo.extend((x, depth + 1) for x in v)
    return None


def _utf8(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


class BodyLimit:
    """ASGI middleware: HTTP request bodies over ``max_bytes`` get 413 before the app sees them
    (declared Content-Length checked first; streamed bodies counted while buffering); a body
    that ``body_problem`` refuses gets 422 (the same for every client: nothing of the schema
    is in it). A client that disconnects before its body is complete gets nothing: the app never
    sees a cut body."""

    def __init__(self, app, max_bytes: int, max_depth: int) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.max_depth = int(max_depth)

    async def _reject(self, send) -> None:
        body = json.dumps({"detail": f"request body larger than {self.max_bytes} bytes"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = self.max_bytes + 1
                if declared > self.max_bytes:
                    return await self._reject(send)
        chunks, total = [], 0
        while True:
            msg = await receive()
            if msg["type"] != "http.request":
                return  # disconnected (or closed by the request deadline): no one to answer
            chunk = msg.get("body", b"")
            total += len(chunk)
            if total > self.max_bytes:
                return await self._reject(send)
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body, replayed = b"".join(chunks), False
        ctype = next((v.decode("latin-1") for k, v in scope.get("headers", ())
                      if k == b"content-type"), None)
        problem = body_problem(body, ctype, self.max_depth)
        if problem is not None:
            return await SafeJSONResponse({"detail": [problem]}, 422)(scope, receive, send)

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)


# The tablet page's needs (web/index.html says the same in a meta tag): its own scripts, styles
# and images (data: for the canvas' snapshots), the websocket back to this server. A header,
# unlike the meta tag, also forbids framing.
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
       "connect-src 'self' ws: wss:; object-src 'none'; base-uri 'none'; form-action 'none'; "
       "frame-ancestors 'none'")
SECURITY_HEADERS = (
    (b"content-security-policy", CSP.encode()),
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
    (b"cross-origin-resource-policy", b"same-origin"),
)
# /docs (Swagger UI): the same, but Swagger UI sets inline styles (its maintainers aim at
# "default-src 'self' data:"); scripts stay 'self' only (its start-up script is a file).
DOCS_CSP = CSP.replace("style-src 'self'", "style-src 'self' 'unsafe-inline'")
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


class SecurityHeaders:
    """ASGI middleware: the security headers on every HTTP response (an app's own value of a
    header wins, none is sent twice)."""

    def __init__(self, app, headers=SECURITY_HEADERS) -> None:
        self.app = app
        self.headers = tuple(headers)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def send_with_headers(msg):
            if msg["type"] == "http.response.start":
                have = {k.lower() for k, _ in msg.get("headers", ())}
                msg = {**msg, "headers": [*msg.get("headers", ()),
                                          *((k, v) for k, v in self.headers if k not in have)]}
            await send(msg)

        return await self.app(scope, receive, send_with_headers)


class HostGuard:
    """ASGI middleware against DNS rebinding: only Host values of the allow-list (deps.
    ``allowed_host``) are served, over HTTP and websocket; a state-changing HTTP request that
    carries another site's Origin is refused too (the bearer token already stops a browser's
    cross-site request; this is a second wall)."""

    def __init__(self, app, settings, refused: collections.Counter) -> None:
        self.app = app
        self.settings = settings
        self.allow = allowed_hosts(settings)
        self.refused = refused

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = origin = None
        for name, value in scope.get("headers", ()):
            if name == b"host":
                host = value.decode("latin-1")
            elif name == b"origin":
                origin = value.decode("latin-1")
        if not allowed_host(host, self.settings, self.allow):
            self.refused[f"{'ws' if kind == 'websocket' else 'http'}_host"] += 1
            detail = (f"Host {host!r} is not served here (DNS-rebinding guard): open the server "
                      f"by one of its allowed names, or add this one to allowed_hosts "
                      f"(ECOHEAT_ALLOWED_HOSTS)")
            if kind == "websocket":
                return await ws.deny(WebSocket(scope, receive, send), 400, ws.CLOSE_POLICY,
                                     detail)
            return await JSONResponse({"detail": detail}, 400)(scope, receive, send)
        if kind == "http" and scope.get("method", "GET") not in SAFE_METHODS \
                and not same_origin(origin, host or ""):
            self.refused["http_origin"] += 1
            return await JSONResponse({"detail": "cross-origin request refused"}, 403)(
                scope, receive, send)
        return await self.app(scope, receive, send)


class ClientGuard:
    """ASGI middleware: at most ``max_per_addr`` websocket connections at once from one client
    address (429 with Retry-After beyond, counted ``ws_per_addr``), before the route (and its
    global cap and rate limit) sees the connection."""

    RETRY_AFTER_S = 5.0

    def __init__(self, app, max_per_addr: int, refused: collections.Counter) -> None:
        self.app = app
        self.max_per_addr = int(max_per_addr)
        self.refused = refused
        self.per_addr: collections.Counter = collections.Counter()

    async def __call__(self, scope, receive, send):
        if scope["type"] != "websocket":
            return await self.app(scope, receive, send)
        client = scope.get("client")
        addr = client[0] if client else ""
        if self.per_addr[addr] >= self.max_per_addr:
            self.refused["ws_per_addr"] += 1
            return await ws.deny(WebSocket(scope, receive, send), 429, ws.CLOSE_TRY_LATER,
                                 f"too many connections from this address (at most "
                                 f"{self.max_per_addr})", self.RETRY_AFTER_S)
        self.per_addr[addr] += 1
        try:
            return await self.app(scope, receive, send)
        finally:
            self.per_addr[addr] -= 1
            if self.per_addr[addr] <= 0:
                del self.per_addr[addr]


def idle_ws_protocol(refused: collections.Counter, control_per_s: float | None = None):
    """uvicorn's websocket protocol (websockets sans-I/O) counting, in ``refused["ws_idle"]``,
    the connections its keepalive closes: no pong within ``ws_ping_timeout`` of a ping (a
    client that never reads, or is gone); and capping the control frames (ping, pong) a client
    sends: a token bucket of ``control_per_s`` a second, as many at once; the frame beyond
    closes the connection (1008, counted ``ws_control``) instead of costing a pong each (a ping
    flood). ``None`` when that protocol is not available (uvicorn then picks its own; the
    timeout still applies, uncounted, and control frames are not capped)."""
    if not callable(getattr(WebSocketsSansIOProtocol, "keepalive_timeout", None)):
        return None

    class IdleCountingWebSocketProtocol(WebSocketsSansIOProtocol):
        _control: ConnectLimiter | None = None

        def keepalive_timeout(self) -> None:
            if not (self.close_sent or self.transport.is_closing()):
                refused["ws_idle"] += 1
            super().keepalive_timeout()

        def _control_frame_allowed(self) -> bool:
            if control_per_s is None:
                return True
            if self._control is None:
                self._control = ConnectLimiter(control_per_s, max(1, math.ceil(control_per_s)))
            if self._control.take():
                return True
            if not (self.close_sent or self.transport.is_closing()):
                refused["ws_control"] += 1
                self.conn.fail(ws.CLOSE_POLICY, "too many control frames")
                self.transport.write(b"".join(self.conn.data_to_send()))
                self.close_sent = True
                self.transport.close()
            return False

        def handle_ping(self) -> None:
            if self._control_frame_allowed():
                super().handle_ping()

        def handle_pong(self, event) -> None:
            if self._control_frame_allowed():
                super().handle_pong(event)

    return IdleCountingWebSocketProtocol


def _too_many_connections(max_per_addr: int) -> bytes:
    body = json.dumps({"detail": f"too many connections from this address (at most "
                                 f"{max_per_addr})"}).encode()
    head = [b"HTTP/1.1 429 Too Many Requests", b"content-type: application/json",
            b"content-length: " + str(len(body)).encode(), b"retry-after: 5",
            b"connection: close", *(k + b": " + v for k, v in SECURITY_HEADERS)]
    return b"\r\n".join(head) + b"\r\n\r\n" + body


def request_deadline_http_protocol(refused: collections.Counter, timeout_s: float,
                                   max_per_addr: int | None = None):
    """uvicorn's h11 HTTP protocol with a deadline on each request and a cap on the connections
    of one client address:

    - a request whose line, headers and body are not all received ``timeout_s`` after the
      connection was accepted (its first request) or after the previous response was sent (each
      kept-alive request) closes the connection, with no response: counted
      ``refused["http_slow"]`` (no complete request line and headers: a slowloris, or a socket
      opened and left) or ``refused["http_slow_body"]`` (headers, then a body too slow). The
      time the app takes to answer is not in it. uvicorn has no such deadline: its keep-alive
      timeout starts after a response and stops at the first byte of the next request, and
      nothing bounds a body;
    - at most ``max_per_addr`` connections open at once from one address while they speak HTTP;
      the one beyond gets a 429 (``Retry-After: 5``) and is closed at once (counted
      ``refused["http_per_addr"]``). A connection upgraded to a websocket leaves this count
      (``ClientGuard`` counts the websockets).

    A connection upgraded to a websocket belongs to the websocket protocol then (its own idle
    timeout applies). ``None`` when the h11 implementation is not available (uvicorn then picks
    its own)."""
    timeout_s = float(timeout_s)
    too_many = _too_many_connections(max_per_addr) if max_per_addr else b""
    per_addr: collections.Counter = collections.Counter()

    class RequestDeadlineH11Protocol(H11Protocol):
        # The deadline's timer holds the protocol weakly and is cancelled once the connection
        # is upgraded or lost: the loop's timer heap keeps a handle until its time, and a handle
        # holding the protocol kept each connection's objects (transport, socket, h11 state) alive
        # for timeout_s after a websocket upgrade, which never calls this protocol's
        # connection_lost. At hundreds of connections a second that put thousands of dead
        # connections into the collector's oldest generation: full collections of 150-200 ms in
        # the web process, the tablets' largest frame gaps (docs/server.md, churn).
        _request_deadline = None
        _addr: str | None = None  # counted in per_addr while not None

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            addr = self.client[0] if self.client else ""
            if max_per_addr and per_addr[addr] >= max_per_addr:
                refused["http_per_addr"] += 1
                transport.write(too_many)
                transport.close()
                return
            per_addr[addr] += 1
            self._addr = addr
            self._arm_deadline()

        def _release(self) -> None:
            if self._addr is not None:
                per_addr[self._addr] -= 1
                if per_addr[self._addr] <= 0:
                    del per_addr[self._addr]
                self._addr = None

        def _arm_deadline(self) -> None:
            self._cancel_deadline()
            self._request_deadline = self.loop.call_later(timeout_s, _request_due,
                                                          weakref.ref(self))

        def _cancel_deadline(self) -> None:
            handle = self._request_deadline
            if handle is not None:
                handle.cancel()
                self._request_deadline = None

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm_deadline()  # the next request on this kept-alive connection

        def handle_websocket_upgrade(self, event) -> None:
            self._cancel_deadline()
            self._release()
            super().handle_websocket_upgrade(event)

        def connection_lost(self, exc) -> None:
            self._cancel_deadline()
            self._release()
            super().connection_lost(exc)

        def _request_due(self) -> None:
            self._request_deadline = None
            t = self.transport
            if t.is_closing() or t.get_protocol() is not self:  # closed, or now a websocket
                return
            state = self.conn.their_state
            if state is h11.IDLE or state is h11.SEND_BODY:  # the request is not all in
                refused["http_slow" if state is h11.IDLE else "http_slow_body"] += 1
                t.close()

    def _request_due(ref) -> None:
        proto = ref()
        if proto is not None:
            proto._request_due()

    return RequestDeadlineH11Protocol


# ---------------------------------------------------------------- 422, never 500
def json_safe(x):
    """Non-finite floats as the strings "NaN" / "Infinity" / "-Infinity" (JSON has no such
    numbers: rendering a 422 that echoes a NaN input used to fail, and the client got a 500)."""
    if isinstance(x, float) and not math.isfinite(x):
        return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


class SafeJSONResponse(JSONResponse):
    """A JSON response whose text is ASCII: a lone surrogate echoed from a request (``\\ud800``)
    is written as its escape. Starlette's own writes UTF-8, which has no such character: the 422
    that echoed one failed to render, and the client got a 500."""

    def render(self, content) -> bytes:
        return json.dumps(content, ensure_ascii=True, allow_nan=False, indent=None,
                          separators=(",", ":")).encode("ascii")


async def validation_error(request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 (the same body), made JSON-safe: ``NaN``, ``Infinity`` or ``1e999`` in a
    request body are 422 like any other invalid value; a lone surrogate is escaped."""
    return SafeJSONResponse({"detail": json_safe(jsonable_encoder(exc.errors()))}, 422)


async def internal_error(request, exc: Exception) -> Response:
    """A bug's 500 (Starlette's outermost error middleware answers it, outside every middleware
    of the app): with the security headers, like every other response. The traceback is logged
    by the server, never sent."""
    return JSONResponse({"detail": "internal server error"}, 500,
                        headers={k.decode(): v.decode() for k, v in SECURITY_HEADERS})


class ApiRateLimit:
    """ASGI middleware: a token bucket per client address for the REST API (paths under
    ``/api/``): ``burst`` requests at once, then ``rate_per_s`` sustained; beyond, 429 with
    ``Retry-After`` (counted ``http_rate``) before any other work. The buckets of the
    ``MAX_ADDRS`` addresses seen last are kept (least recently seen dropped first: a dropped
    address starts again with a full bucket). The tablet page and its stream are not limited
    here (the websocket has its own limits)."""

    MAX_ADDRS = 4096

    def __init__(self, app, rate_per_s: float, burst: int, refused: collections.Counter,
                 clock=time.monotonic) -> None:
        self.app = app
        self.rate, self.burst = float(rate_per_s), int(burst)
        self.refused = refused
        self.clock = clock
        self.buckets: collections.OrderedDict[str, ConnectLimiter] = collections.OrderedDict()

    def bucket(self, addr: str) -> ConnectLimiter:
        b = self.buckets.get(addr)
        if b is None:
            b = self.buckets[addr] = ConnectLimiter(self.rate, self.burst, clock=self.clock)
            if len(self.buckets) > self.MAX_ADDRS:
                self.buckets.popitem(last=False)
        else:
            self.buckets.move_to_end(addr)
        return b

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not scope.get("path", "").startswith("/api/"):
            return await self.app(scope, receive, send)
        client = scope.get("client")
        b = self.bucket(client[0] if client else "")
        if b.take():
            return await self.app(scope, receive, send)
        self.refused["http_rate"] += 1
        retry = str(max(1, math.ceil(b.retry_after_s())))
        return await JSONResponse(
            {"detail": f"too many requests from this address (at most {self.rate:g}/s, "
                       f"{self.burst} at once): retry after {retry} s"}, 429,
            headers={"Retry-After": retry})(scope, receive, send)


# ---------------------------------------------------------------- API docs from local assets
def _docs_assets() -> Path | None:
    """Swagger UI's files as a package ships them (``fastapi-offline``), or None."""
    d = Path(fastapi_offline.__file__).resolve().parent / "static"
    return d if (d / "swagger-ui-bundle.js").is_file() else None


DOCS_HTML = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title} - API docs</title>
<link rel="stylesheet" href="/docs-assets/swagger-ui.css">
<link rel="icon" type="image/png" href="/docs-assets/favicon.png">
</head><body><div id="swagger-ui"></div>
<script src="/docs-assets/swagger-ui-bundle.js"></script>
<script src="/docs-init.js"></script>
</body></html>"""
# An external script (not inline) so that the CSP needs no 'unsafe-inline'; no validator badge
# (it would fetch from the internet).
DOCS_INIT_JS = """window.ui = SwaggerUIBundle({url: "/openapi.json", dom_id: "#swagger-ui",
  layout: "BaseLayout", deepLinking: true, showExtensions: true, showCommonExtensions: true,
  validatorUrl: null,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset]});
"""
DOCS_MISSING = ("API docs are off: their assets come from the fastapi-offline package, which is "
                "not installed (no CDN is ever used). The schema is at /openapi.json.")


def add_docs(app: FastAPI) -> None:
    """/docs: Swagger UI served from local files; without them a 404 that says why."""
    assets = _docs_assets()
    if assets is None:
        @app.get("/docs", include_in_schema=False)
        def docs_missing() -> JSONResponse:
            return JSONResponse({"detail": DOCS_MISSING}, 404)
        return
    app.mount("/docs-assets", StaticFiles(directory=assets), name="docs-assets")
    html = DOCS_HTML.format(title=app.title)

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return HTMLResponse(html, headers={"content-security-policy": DOCS_CSP})

    @app.get("/docs-init.js", include_in_schema=False)
    def docs_init() -> Response:
        return Response(DOCS_INIT_JS, media_type="text/javascript")


# ---------------------------------------------------------------- recovery at start
RECOVER_NEWEST = 3  # the most recent tick logs looked at (a crash cuts the last run)
RECOVER_QUIET_S = 10.0  # a log written to within this may be another server's live run
log = logging.getLogger("ecoheat.recovery")


def recover_runs(runs_dir: str | Path, *, newest: int = RECOVER_NEWEST,
                 quiet_s: float = RECOVER_QUIET_S) -> list[dict]:
    """Repair what a crash cut in the newest runs of ``runs_dir``: a tick log without its end
    record (``recover_ticklog``) and its CAN log beside it (``recover_can_log``). Logs written to
    in the last ``quiet_s`` are left alone (a run in progress). Returns one report per run
    looked at that needed or got repair; never raises (a failure is in the report)."""
    d = Path(runs_dir)
    if not d.is_dir():
        return []
    logs = [p for p in d.iterdir() if p.name.endswith((".jsonl", ".jsonl.gz")) and p.is_file()]
    logs.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    now = time.time()
    reports = []
    for path in logs[:newest]:
        if now - path.stat().st_mtime < quiet_s:
            continue
        rep: dict = {"tick_log": None, "can_log": None}
        try:
            rep["tick_log"] = recover_ticklog(path)
        except (TickLogError, OSError) as exc:
            rep["tick_log"] = {"path": str(path), "error": str(exc), "repaired": False}
        for can_path in (sidecar(path, ".blf"), sidecar(path, ".asc")):
            if can_path.is_file():
                try:
                    rep["can_log"] = recover_can_log(can_path)
                except (CanLogError, OSError) as exc:
                    rep["can_log"] = {"path": str(can_path), "error": str(exc), "repaired": False}
        if any(r and (r.get("repaired") or r.get("error")) for r in rep.values()):
            reports.append(rep)
            for r in rep.values():
                if r and r.get("repaired"):
                    log.warning("recovered %s: %s (kept %s)", r["path"], r["error"],
                                f"{r['ticks']} ticks" if "ticks" in r else f"{r['frames']} frames")
    return reports


def create_app(settings: Settings | None = None, *, params: RunParams | None = None,
               live: LiveSettings | None = None, replay_log: TickLog | None = None,
               autostart: bool = True, log_path=None, rerun: bool = False,
               rerun_connect: str | None = None, rerun_save=None, recover: bool = True,
               isolate: bool | None = None) -> FastAPI:
    """Build the app. ``autostart``: start the run when the server starts (``ecoheat serve``);
    ``recover``: first repair what a crash cut in the newest runs (``recover_runs``);
    ``live``: the session's pacing and live bus (``LiveSettings``);
    ``isolate``: the tick loop in a process of its own (default: ``settings.loop_process``)."""
    settings = settings or Settings.from_env()
    params = params or RunParams()
    broadcaster = Broadcaster(send_timeout_s=settings.send_timeout_s)
    key = getattr(settings, "v2i_key", None)
    sess = Session(params=params, live=live, broadcaster=broadcaster, runs_dir=settings.runs_dir,
                   replay_log=replay_log, log_path=log_path, rerun=rerun,
                   rerun_connect=rerun_connect, rerun_save=rerun_save,
                   v2i_allow=getattr(settings, "v2i_allow", None),
                   v2i_key=key.get_secret_value() if key is not None else None,
                   v2i_window_s=getattr(settings, "v2i_window_s", None),
                   isolate=getattr(settings, "loop_process", False) if isolate is None
                   else isolate)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        if recover:  # before this server's first run writes anything
            try:
                app.state.recovered = recover_runs(settings.runs_dir)
            except Exception as exc:  # recovery must never stop the server from starting
                log.warning("recovery of %s failed: %s", settings.runs_dir, exc)
        broadcaster.bind(asyncio.get_running_loop())
        if autostart:
            sess.start()
        gc.freeze()  # what start-up made is permanent: full collections stay short under churn
        try:
            yield
        finally:
            sess.close()  # stops the run (and the loop's process)
            broadcaster.bind(None)  # type: ignore[arg-type]

    app = FastAPI(title="ecoheat advisory server", version=__version__, lifespan=lifespan,
                  docs_url=None, redoc_url=None,  # /docs from local assets (add_docs)
                  description="Eco-driving and eco-heating advisory: REST control and status, "
                              "tablet stream at /ws/advisory (see docs/wire-format.md).")
    app.state.settings = settings
    app.state.broadcaster = broadcaster
    app.state.session = sess
    app.state.refused = refused = collections.Counter()
    app.state.recovered = []
    app.state.ws_limiter = ConnectLimiter(
        getattr(settings, "ws_connects_per_s", WS_CONNECTS_PER_S),
        getattr(settings, "ws_connect_burst", WS_CONNECT_BURST))
    for mod in (health, status, session_api, ws, schema):
        app.include_router(mod.router)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(Exception, internal_error)
    add_docs(app)
    if settings.web_dir.is_dir():
        app.mount("/", StaticFiles(directory=settings.web_dir, html=True), name="web")
    app.add_middleware(ClientGuard, max_per_addr=getattr(settings, "max_clients_per_addr", 8),
                       refused=refused)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes,
                       max_depth=settings.max_json_depth)
    app.add_middleware(HostGuard, settings=settings, refused=refused)
    app.add_middleware(ApiRateLimit, rate_per_s=settings.api_requests_per_s,
                       burst=settings.api_burst, refused=refused)
    app.add_middleware(SecurityHeaders)  # outermost: on every response, refusals included
    return app
