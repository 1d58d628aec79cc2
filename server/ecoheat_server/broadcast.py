"""Fan-out of frames to websocket clients: one latest-frame slot per client, one sender task per
client, a send timeout. A slow tablet skips frames (its slot is overwritten); a stalled one is
dropped after ``send_timeout_s``; neither delays the others nor the tick loop.

Eager sends: the fan-out callback itself sends the frame to every idle client whose send
completes without waiting (the transport takes it: the normal case), so a frame goes out in the
event-loop iteration that receives it, not one or two iterations later through a task wake-up;
when the event loop is saturated (a connection storm) this is what keeps a healthy tablet's
frames on time. A send that would wait (a slow client's transport is paused) is handed,
unfinished and with nothing written yet, to that client's sender task, which finishes it under
the send timeout.

``publish`` may be called from any thread (the tick thread): it serialises the frame once and
hands it to the event loop with ``call_soon_threadsafe``; it never blocks.
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import json
import time
from collections.abc import Awaitable, Callable

SEND_TIMEOUT_S = 1.0  # a tablet that cannot take one frame in 1 s (10 frame periods) is dropped
WS_CONNECTS_PER_S = 20.0  # defaults of Settings.ws_connects_per_s / ws_connect_burst
WS_CONNECT_BURST = 40


def call_first_threadsafe(loop: asyncio.AbstractEventLoop, fn, *args) -> None:
    """``loop.call_soon_threadsafe(fn, *args)``, but ahead of the callbacks already waiting:
    under a connection storm the ready queue holds hundreds of handshake steps (an iteration
    of the loop can take 100s of ms), and a frame must not wait behind them. On an event loop
    without asyncio's ready deque (not the stdlib's), the ordinary call."""
    ready = getattr(loop, "_ready", None)
    wake = getattr(loop, "_write_to_self", None)
    if not (isinstance(ready, collections.deque) and callable(wake)) or loop.is_closed():
        loop.call_soon_threadsafe(fn, *args)
        return
    ready.appendleft(asyncio.Handle(fn, args, loop))  # atomic (GIL); popped next by the loop
    wake()


def encode_frame(frame: dict) -> str:
    """The one wire form of a frame (compact JSON; NaN refused: ``JSON.parse`` cannot read it)."""
    return json.dumps(frame, separators=(",", ":"), allow_nan=False)


class ConnectLimiter:
    """Token bucket of websocket connections: ``burst`` at once, then ``rate_per_s`` sustained.
    ``take()`` is O(1) and never waits: a connection it refuses is turned away before the
    websocket handshake completes, so a storm of connects costs the event loop (and through the
    GIL the tick thread) only that refusal."""

    def __init__(self, rate_per_s: float = WS_CONNECTS_PER_S, burst: int = WS_CONNECT_BURST, *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (rate_per_s > 0 and burst >= 1):
            raise ValueError("rate_per_s must be > 0 and burst >= 1")
        self.rate = float(rate_per_s)
        self.burst = float(burst)
        self._clock = clock
        self._tokens = self.burst
        self._t = clock()

    def take(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._t) * self.rate)
        self._t = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def retry_after_s(self) -> float:
        return max(0.0, (1.0 - self._tokens) / self.rate)


class ClientSlot:
    """Latest-frame queue of one client (size 1: a newer frame replaces an unsent one)."""

    def __init__(self, client_id: int, send: Callable[[str], Awaitable[None]]) -> None:
        self.id = client_id
        self.send = send
        self.latest: str | None = None
        self.latest_t: float = 0.0  # perf_counter when the latest frame reached the event loop
        self.event = asyncio.Event()
        self.sent = 0
        self.dropped = 0  # frames overwritten before they could be sent
        self.closed_reason: str | None = None
        self.busy = False  # the sender task is inside a send
        self.pending = None  # (coroutine, awaited) of an eager send that has to wait
        self.failed = False

    def offer(self, payload: str, t: float = 0.0) -> None:
        if self.latest is not None:
            self.dropped += 1
        self.latest, self.latest_t = payload, t
        self.event.set()


async def _finish(coro, awaited) -> None:
    """Run a coroutine that was stepped by hand and suspended on ``awaited`` to its end (the
    coroutine reads the future's outcome itself when resumed). Cancelled: the coroutine is
    closed."""
    try:
        while True:
            try:
                if awaited is None:
                    await asyncio.sleep(0)
                else:
                    await asyncio.wait((awaited,))
            except asyncio.CancelledError:
                coro.close()
                raise
            awaited = coro.send(None)
    except StopIteration:
        return


class Broadcaster:
    def __init__(self, *, send_timeout_s: float = SEND_TIMEOUT_S, eager: bool = True) -> None:
        self.send_timeout_s = send_timeout_s
        self.eager = eager
        self._inbox: collections.deque[str] = collections.deque()
        self._drain_scheduled = False
        self.loop: asyncio.AbstractEventLoop | None = None
        self.clients: dict[int, ClientSlot] = {}
        self._ids = itertools.count(1)
        self.published = 0
        self.last_payload: str | None = None  # a new client gets it at once
        self.timeouts = 0  # clients dropped for a send timeout
        # event-loop side delay of each delivered frame: fan-out -> send() returned, s
        self.send_delay_s: collections.deque[float] = collections.deque(maxlen=5000)

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    # -- producer side (any thread)
    def publish(self, frame: dict) -> None:
        if self.loop is None or self.loop.is_closed():
            return
        self.publish_payload(encode_frame(frame))

    def publish_payload(self, payload: str) -> None:
        """A frame already serialised (``encode_frame``; the tick loop's process sends these)."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        self._inbox.append(payload)  # frames keep their order; one drain call takes them all
        if not self._drain_scheduled:
            self._drain_scheduled = True
            try:
                call_first_threadsafe(loop, self._drain)
            except RuntimeError:  # loop closed between the check and the call (shutdown)
                self._drain_scheduled = False

    def _drain(self) -> None:
        self._drain_scheduled = False
        while self._inbox:
            self._fanout(self._inbox.popleft())

    def _fanout(self, payload: str) -> None:
        self.published += 1
        self.last_payload = payload
        t = time.perf_counter()
        for slot in list(self.clients.values()):
            if self.eager and not slot.busy and slot.latest is None and slot.pending is None \
                    and not slot.failed:
                self._send_now(slot, payload, t)
            else:
                slot.offer(payload, t)

    def _send_now(self, slot: ClientSlot, payload: str, t: float) -> None:
        coro = slot.send(payload)
        try:
            awaited = coro.send(None)
        except StopIteration:  # sent
            slot.sent += 1
            self.send_delay_s.append(time.perf_counter() - t)
            return
        except Exception as exc:  # client went away: its sender task ends the connection
            slot.failed = True
            slot.closed_reason = f"send failed: {type(exc).__name__}"
            slot.event.set()
            return
        slot.pending = (coro, awaited, t)  # the sender task finishes it, under the timeout
        slot.event.set()

    # -- consumer side (event loop)
    def add(self, send: Callable[[str], Awaitable[None]]) -> ClientSlot:
        slot = ClientSlot(next(self._ids), send)
        self.clients[slot.id] = slot
        if self.last_payload is not None:
            slot.offer(self.last_payload)
        return slot

    def remove(self, slot: ClientSlot) -> None:
        self.clients.pop(slot.id, None)

    async def sender(self, slot: ClientSlot) -> str:
        """Send the latest frame whenever there is one; returns why it stopped."""
        while True:
            await slot.event.wait()
            slot.event.clear()
            if slot.failed:
                return slot.closed_reason or "send failed"
            pending, slot.pending = slot.pending, None
            if pending is not None:
                coro, awaited, t_offer = pending
                job = _finish(coro, awaited)
            else:
                payload, t_offer, slot.latest = slot.latest, slot.latest_t, None
                if payload is None:
                    continue
                job = slot.send(payload)
            slot.busy = True
            try:
                async with asyncio.timeout(self.send_timeout_s):  # no extra task per frame
                    await job
            except TimeoutError:
                self.timeouts += 1
                slot.closed_reason = "send timeout"
                return "send timeout"
            except Exception as exc:  # client went away
                slot.closed_reason = f"send failed: {type(exc).__name__}"
                return slot.closed_reason
            finally:
                slot.busy = False
            slot.sent += 1
            if slot.latest is not None:
                slot.event.set()  # a frame came while this one was being sent
            if t_offer:
                self.send_delay_s.append(time.perf_counter() - t_offer)

    def stats(self) -> dict:
        d = sorted(self.send_delay_s)
        q = (lambda p: round(1e3 * d[min(len(d) - 1, int(p * len(d)))], 3)) if d else (lambda p: None)
        return {"clients": len(self.clients), "frames_published": self.published,
                "send_delay_ms_p50": q(0.5), "send_delay_ms_p99": q(0.99),
                "clients_dropped_for_timeout": self.timeouts,
                "frames_skipped": sum(s.dropped for s in self.clients.values())}
