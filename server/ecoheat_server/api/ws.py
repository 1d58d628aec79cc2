"""``/ws/advisory``: the tablet stream (read-only). Frames: docs/wire-format.md.

A connection is admitted before its handshake completes, or refused with an HTTP status
(counted in ``app.state.refused``, shown by ``/api/status``), checked in this order: a Host
outside the allow-list (400, by the app's host guard), the per-address cap (by the app's
``ClientGuard``), an Origin other than this host (403), the client cap full (503), the
connection-rate limit spent (429 with Retry-After; ``ConnectLimiter``, from
``ws_connects_per_s`` / ``ws_connect_burst``). docs/server.md lists them."""

from __future__ import annotations

import json
import math

import anyio
from fastapi import APIRouter, WebSocket
from fastapi.responses import JSONResponse

from ecoheat_server.broadcast import ConnectLimiter
from ecoheat_server.deps import WsBroadcasterDep, WsSettingsDep, same_origin

router = APIRouter(tags=["tablet"])

CLOSE_POLICY = 1008  # malformed / unexpected client message
CLOSE_UNSUPPORTED = 1003  # binary message
CLOSE_TOO_BIG = 1009
CLOSE_TRY_LATER = 1013  # server full
CLOSE_TOO_SLOW = 4000  # the client did not take a frame within the send timeout
TOO_MANY = "too many messages"  # the close reason of a ping flood (counted ws_control)


async def _receive(ws: WebSocket, max_bytes: int,
                   max_per_s: float | None = None) -> tuple[int, str] | None:
    """Read client messages until something is wrong; ``None`` = the client disconnected.
    Tablets are read-only: the only accepted message is ``{"type": "ping"}`` (ignored), at most
    ``max_per_s`` a second (a token bucket, as many at once; the protocol's own ping and pong
    frames have the same cap in ``app.idle_ws_protocol``)."""
    bucket = ConnectLimiter(max_per_s, max(1, math.ceil(max_per_s))) if max_per_s else None
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return None
        if bucket is not None and not bucket.take():
            return CLOSE_POLICY, f"{TOO_MANY} ({max_per_s:g} a second)"
        if msg.get("bytes") is not None:
            return CLOSE_UNSUPPORTED, "binary messages are not accepted (read-only stream)"
        text = msg.get("text") or ""
        if len(text.encode()) > max_bytes:
            return CLOSE_TOO_BIG, f"message larger than {max_bytes} bytes"
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, RecursionError):
            return CLOSE_POLICY, "malformed message: not JSON (the stream is read-only)"
        if not (isinstance(data, dict) and data == {"type": "ping"}):
            return CLOSE_POLICY, 'unexpected message: tablets are read-only (only {"type":"ping"})'


def cross_origin(ws: WebSocket) -> bool:
    """A browser page from another site must not read the stream: its Origin must be this very
    host (the Host header, which the host guard has already checked against the allow-list, so
    a DNS-rebound name never gets here). Non-browser clients send no Origin."""
    return not same_origin(ws.headers.get("origin"), ws.headers.get("host", ""))


async def deny(ws: WebSocket, status_code: int, close_code: int, reason: str,
               retry_after_s: float | None = None) -> None:
    """Refuse before the handshake completes: an HTTP response (``status_code``) where the server
    supports it (uvicorn, the test client), else a close before accept (HTTP 403)."""
    if "websocket.http.response" in ws.scope.get("extensions", {}):
        headers = {"Retry-After": str(max(1, math.ceil(retry_after_s)))} \
            if retry_after_s is not None else None
        await ws.send_denial_response(JSONResponse({"detail": reason}, status_code,
                                                   headers=headers))
    else:
        await ws.close(close_code, reason[:120])  # a close reason is at most 123 bytes


def admit(ws: WebSocket, broadcaster, settings, limiter) -> tuple | None:
    """Why a new connection is refused (deny's arguments), or None. The cheap checks first; a
    refused connection takes no token of the rate limit."""
    if cross_origin(ws):
        return "origin", (403, CLOSE_POLICY,
                          "cross-origin page: open the tablet page from this server")
    if len(broadcaster.clients) >= settings.max_clients:
        return "full", (503, CLOSE_TRY_LATER, "too many clients", 5.0)
    if limiter is not None and not limiter.take():
        return "rate", (429, CLOSE_TRY_LATER, "too many connections per second: try later",
                        limiter.retry_after_s())
    return None


@router.websocket("/ws/advisory")
async def advisory(ws: WebSocket, broadcaster: WsBroadcasterDep, settings: WsSettingsDep) -> None:
    state = ws.app.state
    refusal = admit(ws, broadcaster, settings, getattr(state, "ws_limiter", None))
    if refusal is not None:
        reason, args = refusal
        refused = getattr(state, "refused", None)
        if refused is not None:
            refused["ws_" + reason] += 1
        await deny(ws, *args)
        return
    await ws.accept()
    slot = broadcaster.add(ws.send_text)
    outcome: dict[str, object] = {}

    async def send_loop() -> None:
        outcome["send"] = await broadcaster.sender(slot)
        tg.cancel_scope.cancel()

    async def receive_loop() -> None:
        outcome["receive"] = await _receive(ws, settings.ws_max_message_bytes,
                                            settings.ws_control_per_s)
        tg.cancel_scope.cancel()

    try:  # anyio task group: cancellation from the server (shutdown) reaches both loops
        async with anyio.create_task_group() as tg:
            tg.start_soon(send_loop)
            tg.start_soon(receive_loop)
    finally:
        broadcaster.remove(slot)
    if "receive" in outcome:
        close = outcome["receive"]  # None: the client disconnected
        refused = getattr(state, "refused", None)
        if close is not None and close[1].startswith(TOO_MANY) and refused is not None:
            refused["ws_control"] += 1
    elif outcome.get("send") == "send timeout":
        close = CLOSE_TOO_SLOW, "too slow: frame not taken within the send timeout"
    else:
        close = None  # send failed: the client is gone
    if close is not None:
        with anyio.move_on_after(settings.send_timeout_s):  # a stalled client may not take it
            try:
                await ws.close(*close)
            except Exception:
                pass
