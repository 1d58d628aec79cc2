"""The FastAPI application: REST under /api, the tablet stream at /ws/advisory, the tablet page
at / (static files from web/), the API docs at /docs (local assets). The lifespan owns the
broadcaster binding and the tick thread.

Around every request (outermost first): ``SecurityHeaders`` (CSP, nosniff, no framing, no
referrer on every HTTP response), ``HostGuard`` (a Host header outside the allow-list gets 400,
HTTP and websocket alike: the DNS-rebinding guard; a state-changing request from another
Origin gets 403), ``BodyLimit`` (413), ``ClientGuard`` (websocket connections per client
address, 429). Refusals are counted in ``app.state.refused``; so are the websockets that
uvicorn's keepalive closes for idleness (``idle_ws_protocol``, ``ws_idle``)."""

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
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.websockets import WebSocket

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


class BodyLimit:
    """ASGI middleware: HTTP request bodies over ``max_bytes`` get 413 before the app sees them
    (declared Content-Length checked first; streamed bodies counted while buffering)."""

    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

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
                break  # disconnect: let the app see it
            chunk = msg.get("body", b"")
            total += len(chunk)
            if total > self.max_bytes:
                return await self._reject(send)
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body, replayed = b"".join(chunks), False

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


def idle_ws_protocol(refused: collections.Counter):
    """uvicorn's websocket protocol (websockets sans-I/O) counting, in ``refused["ws_idle"]``,
    the connections its keepalive closes: no pong within ``ws_ping_timeout`` of a ping (a
    client that never reads, or is gone). ``None`` when that protocol is not available (uvicorn
    then picks its own; the timeout still applies, uncounted)."""
    try:
        # lazy: uvicorn (only when serving)
        from uvicorn.protocols.websockets.websockets_sansio_impl import (
            WebSocketsSansIOProtocol,
        )
    except ImportError:
        return None
    if not callable(getattr(WebSocketsSansIOProtocol, "keepalive_timeout", None)):
        return None

    class IdleCountingWebSocketProtocol(WebSocketsSansIOProtocol):
        def keepalive_timeout(self) -> None:
            if not (self.close_sent or self.transport.is_closing()):
                refused["ws_idle"] += 1
            super().keepalive_timeout()

    return IdleCountingWebSocketProtocol


HEADER_TIMEOUT_S = 10.0  # a connection must send a complete first request within this


def header_timeout_http_protocol(refused: collections.Counter, timeout_s: float | None = None):
    """uvicorn's h11 HTTP protocol with a deadline on the first request: a connection that has
    not sent a complete request line and headers ``timeout_s`` after it was accepted (a
    slowloris, or a socket opened and left) is closed and counted ``refused["http_slow"]``.
    uvicorn's own keep-alive timeout only starts after a first response. A connection upgraded
    to a websocket belongs to the websocket protocol by then (its own idle timeout applies).
    ``None`` when the h11 implementation is not available (uvicorn then picks its own)."""
    try:  # lazy: uvicorn's optional h11 implementation (only when serving)
        import h11
        from uvicorn.protocols.http.h11_impl import H11Protocol
    except ImportError:
        return None

    timeout_s = HEADER_TIMEOUT_S if timeout_s is None else float(timeout_s)

    class HeaderTimeoutH11Protocol(H11Protocol):
        # The deadline's timer holds the protocol weakly and is cancelled once the connection
        # is upgraded or lost: the loop's timer heap keeps a handle until its time, and a handle
        # holding the protocol kept each connection's objects (transport, socket, h11 state) alive
        # for timeout_s after a websocket upgrade, which never calls this protocol's
        # connection_lost. At hundreds of connections a second that put thousands of dead
        # connections into the collector's oldest generation: full collections of 150-200 ms in
        # the web process, the tablets' largest frame gaps (docs/server.md, churn).
        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._first_request_deadline = self.loop.call_later(
                timeout_s, _first_request_due, weakref.ref(self))

        def _cancel_deadline(self) -> None:
            handle = getattr(self, "_first_request_deadline", None)
            if handle is not None:
                handle.cancel()
                self._first_request_deadline = None

        def handle_websocket_upgrade(self, event) -> None:
            self._cancel_deadline()
            super().handle_websocket_upgrade(event)

        def connection_lost(self, exc) -> None:
            self._cancel_deadline()
            super().connection_lost(exc)

        def _first_request_due(self) -> None:
            t = self.transport
            if t.is_closing() or t.get_protocol() is not self:  # closed, or now a websocket
                return
            if self.cycle is None and self.conn.their_state is h11.IDLE \
                    and self.conn.their_http_version is None:  # not one request completed
                refused["http_slow"] += 1
                t.close()

    def _first_request_due(ref) -> None:
        proto = ref()
        if proto is not None:
            proto._first_request_due()

    return HeaderTimeoutH11Protocol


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


async def validation_error(request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 (the same body), made JSON-safe: ``NaN``, ``Infinity`` or ``1e999`` in a
    request body are 422 like any other invalid value."""
    return JSONResponse({"detail": json_safe(jsonable_encoder(exc.errors()))}, 422)


# ---------------------------------------------------------------- API docs from local assets
def _docs_assets() -> Path | None:
    """Swagger UI's files as a package ships them (``fastapi-offline``), or None."""
    try:  # lazy: an optional package, looked for once
        import fastapi_offline
    except ImportError:
        return None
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
    add_docs(app)
    if settings.web_dir.is_dir():
        app.mount("/", StaticFiles(directory=settings.web_dir, html=True), name="web")
    app.add_middleware(ClientGuard, max_per_addr=getattr(settings, "max_clients_per_addr", 8),
                       refused=refused)
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(HostGuard, settings=settings, refused=refused)
    app.add_middleware(SecurityHeaders)  # outermost: on every response, refusals included
    return app
