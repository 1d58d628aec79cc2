"""``/ws/advisory``: the tablet stream (read-only). Frames: docs/wire-format.md."""

from __future__ import annotations

import json
from urllib.parse import urlsplit

import anyio

from fastapi import APIRouter, WebSocket

from ecoheat_server.deps import WsBroadcasterDep, WsSettingsDep

router = APIRouter(tags=["tablet"])

CLOSE_POLICY = 1008  # malformed / unexpected client message
CLOSE_UNSUPPORTED = 1003  # binary message
CLOSE_TOO_BIG = 1009
CLOSE_TRY_LATER = 1013  # server full
CLOSE_TOO_SLOW = 4000  # the client did not take a frame within the send timeout


async def _receive(ws: WebSocket, max_bytes: int) -> tuple[int, str] | None:
    """Read client messages until something is wrong; ``None`` = the client disconnected.
    Tablets are read-only: the only accepted message is ``{"type": "ping"}`` (ignored)."""
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return None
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
    """A browser page from another site (its Origin differs from our Host) must not read the
    stream; non-browser clients send no Origin."""
    origin = ws.headers.get("origin")
    if not origin:
        return False
    host = ws.headers.get("host", "")
    return urlsplit(origin).netloc.lower() != host.lower()


@router.websocket("/ws/advisory")
async def advisory(ws: WebSocket, broadcaster: WsBroadcasterDep, settings: WsSettingsDep) -> None:
    await ws.accept()
    if cross_origin(ws):
        await ws.close(CLOSE_POLICY, "cross-origin page: open the tablet page from this server")
        return
    if len(broadcaster.clients) >= settings.max_clients:
        await ws.close(CLOSE_TRY_LATER, "too many clients")
        return
    slot = broadcaster.add(ws.send_text)
    outcome: dict[str, object] = {}

    async def send_loop() -> None:
        outcome["send"] = await broadcaster.sender(slot)
        tg.cancel_scope.cancel()

    async def receive_loop() -> None:
        outcome["receive"] = await _receive(ws, settings.ws_max_message_bytes)
        tg.cancel_scope.cancel()

    try:  # anyio task group: cancellation from the server (shutdown) reaches both loops
        async with anyio.create_task_group() as tg:
            tg.start_soon(send_loop)
            tg.start_soon(receive_loop)
    finally:
        broadcaster.remove(slot)
    if "receive" in outcome:
        close = outcome["receive"]  # None: the client disconnected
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
