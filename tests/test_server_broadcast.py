"""Broadcaster: latest-frame slot per client; a stalled client is dropped after the send timeout
and never holds back the others; publish works from another thread."""

from __future__ import annotations

import asyncio
import json
import threading

from ecoheat_server.broadcast import Broadcaster


def run(coro):
    return asyncio.run(coro)


def test_stalled_client_is_dropped_and_others_get_every_frame():
    async def main():
        b = Broadcaster(send_timeout_s=0.2)
        b.bind(asyncio.get_running_loop())
        got = {"a": [], "b": []}

        def fast(name):
            async def send(payload):
                got[name].append(json.loads(payload)["seq"])
            return send

        async def stalled(payload):
            await asyncio.Event().wait()  # a tablet whose TCP window never opens

        slots = [b.add(fast("a")), b.add(fast("b")), b.add(stalled)]
        tasks = [asyncio.create_task(b.sender(s)) for s in slots]

        def producer():  # the tick thread
            for i in range(10):
                b.publish({"seq": i})
                threading.Event().wait(0.05)

        await asyncio.to_thread(producer)
        await asyncio.sleep(0.05)
        assert tasks[2].done() and tasks[2].result() == "send timeout"
        assert b.timeouts == 1
        for t in tasks[:2]:
            t.cancel()
        return got

    got = run(main())
    assert got["a"] == list(range(10)) and got["b"] == list(range(10))


def test_slow_client_skips_to_the_latest_frame():
    async def main():
        b = Broadcaster(send_timeout_s=5.0)
        b.bind(asyncio.get_running_loop())
        seen = []

        async def slow(payload):
            seen.append(json.loads(payload)["seq"])
            await asyncio.sleep(0.05)

        slot = b.add(slow)
        task = asyncio.create_task(b.sender(slot))
        for i in range(20):  # a burst faster than the client can take
            b._fanout(json.dumps({"seq": i}))
            if i == 0:
                await asyncio.sleep(0.01)  # frame 0 is being sent while the rest arrive
        await asyncio.sleep(0.2)
        task.cancel()
        return seen, slot.dropped

    seen, dropped = run(main())
    assert seen == [0, 19]
    assert dropped == 18


def test_new_client_gets_the_last_frame_at_once_and_nan_is_refused():
    async def main():
        b = Broadcaster()
        b.bind(asyncio.get_running_loop())
        b.publish({"seq": 7})
        await asyncio.sleep(0)
        slot = b.add(lambda p: asyncio.sleep(0))
        try:
            b.publish({"seq": float("nan")})
        except ValueError:
            nan_refused = True
        else:
            nan_refused = False
        return slot.latest, nan_refused

    latest, nan_refused = run(main())
    assert json.loads(latest) == {"seq": 7}
    assert nan_refused  # frames are built NaN-free (JSON.parse in the browser refuses NaN)
