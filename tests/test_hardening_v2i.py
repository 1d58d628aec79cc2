"""The V2I UDP feed as untrusted input: senders allow-listed, signed datagrams fresh (no replay,
no stale send time, no sequence going back), junk unable to use the tick's budget up, the
kernel's drops counted, values checked, work per tick bounded, every rejection counted by
reason, and the tick never raises. Real sockets on loopback throughout."""

from __future__ import annotations

import hmac
import json
import random
import socket
import subprocess
import sys
import threading
import time

import pytest

from ecoheat_core.types import Bsm, SignalPlan
from ecoheat_server.v2i_feed import (MAX_BSMS_PER_POLL, MAX_DATAGRAMS_PER_POLL, UdpV2IFeed,
                                     V2IFeedError, V2ISender, sign)
from tests.factories import spat, v2i_datagram, v2i_frame


def _spat(**kw) -> dict:
    d = {"t_s": 0.0, "intersection_id": "I1", "position_m": 300.0, "state": "red",
         "time_to_change_s": 20.0,
         "plan": {"cycle_s": 90.0, "green_s": 40.0, "yellow_s": 4.0, "offset_s": 0.0}}
    plan = {k[5:]: kw.pop(k) for k in list(kw) if k.startswith("plan_")}
    d.update(kw)
    d["plan"].update(plan)
    return d


def _frame(spat=(), bsms=(), detectors=()) -> bytes:
    return json.dumps({"t_s": 1.0, "spat": list(spat), "bsms": list(bsms),
                       "detectors": list(detectors)}).encode()


def _bsm(i: int, **kw) -> dict:
    return {"t_s": 0.0, "vehicle_id": f"v{i}", "position_m": 10.0 * i, "speed_mps": 5.0,
            "lane": 0, **kw}


@pytest.fixture()
def feed():
    f = UdpV2IFeed("127.0.0.1:0")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield f, tx
    tx.close()
    f.close()


def _send_all(tx, addr, datagrams, settle_s=0.05):
    for d in datagrams:
        tx.sendto(d, addr)
    time.sleep(settle_s)


@pytest.mark.parametrize("payload, word", [
    (_frame([_spat(time_to_change_s=float("nan"))]), "not a number"),  # NaN literal
    (_frame([_spat(time_to_change_s=float("-inf"))]), "not a number"),
    (_frame([_spat(time_to_change_s=-1.0)]), "time_to_change_s"),
    (_frame([_spat(plan_cycle_s=0.0)]), "cycle_s"),
    (_frame([_spat(plan_cycle_s=-90.0)]), "cycle_s"),
    (_frame([_spat(plan_green_s=-1.0)]), "green_s"),
    (_frame([_spat(plan_green_s=80.0, plan_yellow_s=20.0)]), "longer than the cycle"),
    (_frame([_spat(time_to_change_s=200.0)]), "longer than the plan's cycle"),
    (_frame([_spat(position_m=1e300)]), "position_m"),
    (b'{"t_s": 1e999, "spat": [], "bsms": [], "detectors": []}', "t_s"),  # inf by overflow
    (_frame([_spat(intersection_id="")]), "intersection_id"),
    (_frame(bsms=[_bsm(1, speed_mps=-3.0)]), "speed_mps"),
    (_frame(bsms=[_bsm(1, lane=-1)]), "lane"),
])
def test_bad_values_are_rejected_counted_and_flagged(feed, payload, word):
    f, tx = feed
    _send_all(tx, f.addr, [payload])
    assert f.poll(1.0) is None  # nothing valid arrived: the stack holds its last SPaT
    st = f.stats()
    assert st["rejected"]["value"] == 1 and st["dropped"] == 1 and st["received"] == 0
    assert word in st["last_error"]
    _send_all(tx, f.addr, [_frame([_spat()])])  # a good frame still gets through
    got = f.poll(2.0)
    assert got is not None and got.spat[0].time_to_change_s == 20.0


def test_schema_and_garbage_are_counted_by_reason_and_never_raise(feed):
    f, tx = feed
    rng = random.Random(7)
    garbage = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))) for _ in range(40)]
    garbage += [b"[]", b"null", b'{"t_s": "x"}', b'{"t_s": 1.0, "spat": [{"x": 1}]}',
                b"[" * 10000 + b"]" * 10000, _frame([_spat(state="purple")])]
    for i in range(0, len(garbage), 20):
        _send_all(tx, f.addr, garbage[i:i + 20], settle_s=0.02)
        assert f.poll(1.0) is None
    r = f.stats()["rejected"]
    assert r["not_json"] + r["schema"] + r["value"] == len(garbage) == f.stats()["dropped"]
    assert r["schema"] >= 5


def test_work_per_tick_is_bounded():
    """2,400 BSMs in one tick (one poll took 56 ms): at most MAX_BSMS_PER_POLL decoded, the rest
    counted; a flood of datagrams: MAX_DATAGRAMS_PER_POLL parsed, the excess dropped. (The
    poll's time bound, which also defers the rest to the next tick, is lifted here: its own
    test is ``test_the_socket_is_read_dry_up_to_a_time_bound``.)"""
    f = UdpV2IFeed("127.0.0.1:0", max_poll_s=1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _budgets(f, tx)
    finally:
        tx.close()
        f.close()


def _budgets(f, tx):
    _send_all(tx, f.addr, [_frame(bsms=[_bsm(100 * j + i) for i in range(240)]) for j in range(10)])
    t0 = time.perf_counter()
    got = f.poll(1.0)
    dt = time.perf_counter() - t0
    assert got is not None and len(got.bsms) == MAX_BSMS_PER_POLL
    r = f.stats()["rejected"]  # BSMs cut, or whole datagrams beyond the byte budget
    assert r["bsm_over_budget"] + 240 * r["over_budget"] == 2400 - MAX_BSMS_PER_POLL
    assert dt < 0.5, dt  # ~20-40 ms on a loaded 2-core machine; loose: shared CI
    small = _frame([_spat()])
    _send_all(tx, f.addr, [small] * 400, settle_s=0.1)
    t0 = time.perf_counter()
    got = f.poll(2.0)
    dt = time.perf_counter() - t0
    assert got is not None
    st = f.stats()
    assert st["received"] == 10 - r["over_budget"] + MAX_DATAGRAMS_PER_POLL
    assert st["rejected"]["over_budget"] - r["over_budget"] == 400 - MAX_DATAGRAMS_PER_POLL
    assert f.poll(3.0) is None  # the excess was dropped, not left for the next tick
    assert dt < 0.5, dt  # ~10 ms on a loaded 2-core machine; loose: shared CI


def _local_non_loopback() -> str | None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.254", 9))  # no packet is sent: picks the outgoing interface
        ip = s.getsockname()[0]
    except OSError:
        return None
    finally:
        s.close()
    return None if ip.startswith("127.") else ip


def test_senders_outside_the_allow_list_are_refused():
    ip = _local_non_loopback()
    if ip is None:
        pytest.skip("no non-loopback interface")
    frame = _frame([_spat()])
    for allow, accepted in ((None, False), ([f"{ip}/32"], True), (["10.0.0.0/8", "127.0.0.1"], False)):
        f = UdpV2IFeed("0.0.0.0:0", allow=allow)  # bound to every interface
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.bind((ip, 0))
        try:
            _send_all(tx, (ip, f.addr[1]), [frame])
            got = f.poll(1.0)
            assert (got is not None) == accepted, (allow, f.stats())
            assert f.stats()["rejected"]["sender"] == (0 if accepted else 1)
            # loopback senders: allowed by default only
            lo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            _send_all(lo, ("127.0.0.1", f.addr[1]), [frame])
            lo.close()
            assert (f.poll(2.0) is not None) == (allow is None or "127.0.0.1" in allow)
        finally:
            tx.close()
            f.close()


def test_allow_list_from_the_environment_and_bad_entries(monkeypatch):
    monkeypatch.setenv("ECOHEAT_V2I_ALLOW", "192.0.2.0/24, 10.1.2.3")
    f = UdpV2IFeed("127.0.0.1:0")
    assert f.stats()["allow"] == ["192.0.2.0/24", "10.1.2.3/32"]
    f.close()
    with pytest.raises(V2IFeedError, match="not an address"):
        UdpV2IFeed("127.0.0.1:0", allow=["nonsense"])


KEY = b"0123456789abcdef-test-key"


@pytest.fixture()
def signed():
    """A feed with a key, its sender (the roadside unit) and a socket for anyone else."""
    f = UdpV2IFeed("127.0.0.1:0", key=KEY)
    rsu = V2ISender(f.addr, KEY, sender="rsu-1")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield f, rsu, tx
    tx.close()
    rsu.close()
    f.close()


def _accepted(f, t_s: float = 1.0) -> int:
    before = f.received
    time.sleep(0.05)
    f.poll(t_s)
    return f.received - before


def test_hmac_authentication(signed):
    f, rsu, tx = signed
    good = _frame([_spat()])
    other = V2ISender(f.addr, b"other key", sender="rsu-1")
    forged = rsu.encode(good)[:-64] + b"0" * 64  # the header and JSON of a real one, no key
    _send_all(tx, f.addr, [good, other.encode(good), forged, good + b"\n" + b"0" * 64,
                           good + b"\n" + sign(b"", KEY, sender="x", seq=1, sent_s=1.0)[-64:]])
    other.close()
    assert f.poll(1.0) is None and f.stats()["rejected"]["auth"] == 5
    old = good + b"\n" + hmac.digest(KEY, good, "sha256").hex().encode()
    _send_all(tx, f.addr, [old])  # the format before sequence and time: authentic, refused
    assert f.poll(1.5) is None and f.stats()["rejected"]["schema"] == 1
    rsu.send(good)
    assert f.poll(2.0).spat[0].intersection_id == "I1"
    st = f.stats()
    assert st["authenticated"] is True and st["senders"] == 1 and st["received"] == 1


def test_a_replayed_datagram_is_refused(signed):
    """Sent 5 times: accepted once (issue 29: accepted 5 times, and again 400 s later)."""
    f, rsu, tx = signed
    d = rsu.send(_frame([_spat()]))
    _send_all(tx, f.addr, [d] * 4)
    assert _accepted(f) == 1 and f.stats()["rejected"]["replay"] == 4
    _send_all(tx, f.addr, [d])  # later again, from another socket: the sequence is spent
    assert _accepted(f, 2.0) == 0 and f.stats()["rejected"]["replay"] == 5
    rsu.send(_frame([_spat()]))  # the sender's next one goes through
    assert _accepted(f, 3.0) == 1


def test_a_sequence_going_back_is_refused_per_sender(signed):
    f, rsu, tx = signed
    frame = _frame([_spat()])
    for seq in (10, 9, 10, 11):
        rsu.send(frame, seq=seq)
        time.sleep(0.01)
    assert _accepted(f) == 2 and f.stats()["rejected"]["replay"] == 2  # 10, 11 taken
    with V2ISender(f.addr, KEY, sender="rsu-2") as rsu2:  # a sender of its own numbers
        rsu2.send(frame, seq=5)
        assert _accepted(f, 2.0) == 1 and f.stats()["senders"] == 2


def test_a_stale_send_time_is_refused():
    """More than the window (here 0.3 s) behind the sender's newest: its newest send time, or its
    clock now as estimated from the delays seen (a datagram held back, then released alone)."""
    f = UdpV2IFeed("127.0.0.1:0", key=KEY, window_s=0.3)
    rsu = V2ISender(f.addr, KEY, sender="rsu-1")
    try:
        t0 = time.time()
        frame = _frame([_spat()])
        rsu.send(frame, sent_s=t0)
        rsu.send(frame, sent_s=t0 - 0.5)  # newer sequence, sent 0.5 s before the newest
        rsu.send(frame, sent_s=t0 - 0.2)  # within the window: taken
        assert _accepted(f) == 2 and f.stats()["rejected"]["stale"] == 1
        time.sleep(0.6)
        rsu.send(frame, sent_s=t0 + 0.01)  # newest of all, but 0.6 s old on the sender's clock
        assert _accepted(f, 2.0) == 0 and f.stats()["rejected"]["stale"] == 2
        assert "window 0.3 s" in f.stats()["last_error"]
        rsu.send(frame)  # sent now
        assert _accepted(f, 3.0) == 1
    finally:
        rsu.close()
        f.close()


@pytest.mark.parametrize("obj, word", [
    ({"t_s": 0}, "'spat'"),  # issue 29: was accepted
    ({"t_s": 0, "spat": [], "bsms": []}, "'detectors'"),
    ({"t_s": 0, "spat": [{k: v for k, v in _spat().items() if k != "plan"}], "bsms": [],
      "detectors": []}, "'plan'"),
    ({"t_s": 0, "spat": [_spat()], "bsms": [], "detectors": []} | {"spat": [
        _spat() | {"plan": {"cycle_s": 90.0, "green_s": 40.0, "yellow_s": 4.0}}]}, "'offset_s'"),
    ({"t_s": 0, "spat": [], "bsms": [{k: v for k, v in _bsm(1).items() if k != "lane"}],
      "detectors": []}, "'lane'"),
    ({"t_s": 0, "spat": [], "bsms": [], "detectors": [
        {"t_s": 0.0, "detector_id": "d", "intersection_id": "I1", "kind": "advance",
         "position_m": 1.0, "occupied": True}]}, "'count'"),
])
@pytest.mark.parametrize("keyed", [False, True])
def test_every_field_of_each_message_kind_is_required(obj, word, keyed):
    f = UdpV2IFeed("127.0.0.1:0", key=KEY if keyed else None)
    rsu = V2ISender(f.addr, KEY if keyed else None)
    try:
        rsu.send(json.dumps(obj).encode())
        assert _accepted(f) == 0
        st = f.stats()
        assert st["rejected"]["schema"] == 1 == st["dropped"] and word in st["last_error"]
    finally:
        rsu.close()
        f.close()


def test_junk_does_not_use_the_budget_up(signed):
    """2,000 datagrams with a wrong HMAC (and replays of a real one) queued with 5 signed ones in
    one tick: each costs one HMAC, the 5 are taken (issue 29: 1 of 120 got through)."""
    f, rsu, tx = signed
    real = rsu.send(_frame([_spat()]))
    assert _accepted(f) == 1
    rng = random.Random(3)
    junk = [rng.randbytes(rng.randrange(1, 300)) for _ in range(50)] + [real] * 10
    for i in range(2000):
        tx.sendto(junk[i % len(junk)], f.addr)
        if i % 400 == 0:
            rsu.send(_frame([_spat()]))
    time.sleep(0.05)
    polls = []
    while f.received + f.dropped < 2006 and len(polls) < 100:  # ticks, each read to its bound
        t0 = time.perf_counter()
        f.poll(2.0)
        polls.append(time.perf_counter() - t0)
    r = f.stats()["rejected"]
    assert f.received == 6 and r["auth"] + r["replay"] == 2000 and r["over_budget"] == 0, r
    assert max(polls) < 0.25, polls  # ~8-20 us a datagram, 20 ms a poll at most; loose: CI


def test_the_socket_is_read_dry_up_to_a_time_bound():
    f = UdpV2IFeed("127.0.0.1:0", key=KEY, max_poll_s=0.002)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(3000):
            tx.sendto(b"junk", f.addr)
        time.sleep(0.05)
        polls = 0
        while f.stats()["rejected"]["auth"] < 3000 and polls < 1000:
            t0 = time.perf_counter()
            f.poll(1.0)
            assert time.perf_counter() - t0 < 0.1  # 2 ms, and one datagram past it; loose: CI
            polls += 1
        st = f.stats()  # more than one poll's bound
        assert st["rejected"]["auth"] == 3000 and polls > 1 and st["polls_cut"] == polls - 1
    finally:
        tx.close()
        f.close()


def kernel_drop_run(burst: int = 2000, rcvbuf: int = 4096) -> dict:
    """A burst of ``burst`` datagrams into a receive buffer asked at ``rcvbuf`` bytes, read by one
    poll, then one datagram more (the kernel's count rides on the next datagram) and a poll:
    the datagrams counted (read, or dropped by the kernel) against those sent."""
    f = UdpV2IFeed("127.0.0.1:0", rcvbuf=rcvbuf, max_poll_s=1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(burst):
            tx.sendto(b"{not json", f.addr)
        f.poll(1.0)
        tx.sendto(b"{not json", f.addr)
        time.sleep(0.02)
        f.poll(2.0)
        st = f.stats()
    finally:
        tx.close()
        f.close()
    r = st["rejected"]
    read = st["received"] + sum(r.values()) - r["kernel"]  # here all refused: not_json, budget
    return {"sent": burst + 1, "rcvbuf_bytes": st["rcvbuf_bytes"], "read": read,
            "kernel_drops": r["kernel"], "counted": read + r["kernel"], "dropped": st["dropped"],
            "counts_kernel_drops": st["counts_kernel_drops"]}


def test_kernel_drops_are_counted_as_their_own_reason():
    """A receive buffer too small for a burst: what the kernel drops is counted (``kernel``), so
    that every datagram sent is accounted for once the next one arrives."""
    r = kernel_drop_run(2000, rcvbuf=4096)
    if not r["counts_kernel_drops"]:
        pytest.skip("the kernel's drops are counted on Linux only")
    assert r["rcvbuf_bytes"] < 64 * 1024 and r["kernel_drops"] > 0, r
    assert r["counted"] == r["sent"] == r["dropped"], r


def replay_stale_run(n: int = 50, window_s: float = 2.0) -> dict:
    """``n`` signed datagrams taken (one a tick), then each sent again 5 times (replays), ``n``
    with a new sequence sent ``window_s`` + 1 s before the sender's newest (stale), ``n`` held
    back 400 s (new sequences, send times 400 s old) and ``n`` with a sequence going back: how
    many of each the feed refused, and under which reason."""
    f = UdpV2IFeed("127.0.0.1:0", key=KEY, window_s=window_s, max_poll_s=1.0)
    rsu = V2ISender(f.addr, KEY, sender="rsu-1")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = _frame([_spat()])
    out = {}
    try:
        taken = []
        for k in range(n):
            taken.append(rsu.send(frame))
            if k % 10 == 9:
                time.sleep(0.01)
                f.poll(k)
        sends = {"replayed": [d for d in taken for _ in range(5)],
                 "stale": [rsu.encode(frame, sent_s=time.time() - window_s - 1.0)
                           for _ in range(n)],
                 "held_400_s": [rsu.encode(frame, sent_s=time.time() - 400.0) for _ in range(n)],
                 "sequence_back": [rsu.encode(frame, seq=rsu.seq - 100 - k) for k in range(n)]}
        for name, batch in sends.items():
            before = dict(f.rejected), f.received
            for i in range(0, len(batch), 50):
                _send_all(tx, f.addr, batch[i:i + 50], settle_s=0.01)
                f.poll(1e3)
            refused = {r: c - before[0][r] for r, c in f.rejected.items() if c > before[0][r]}
            out[name] = {"sent": len(batch), "accepted": f.received - before[1],
                         "refused": refused,
                         "refused_pct": round(100.0 * sum(refused.values()) / len(batch), 2)}
        out["taken"] = n
        rsu.send(frame)  # the real sender's next one still goes through
        time.sleep(0.02)
        out["next_accepted"] = f.poll(2e3) is not None
    finally:
        tx.close()
        rsu.close()
        f.close()
    return out


def test_replayed_stale_and_backward_datagrams_are_all_refused():
    r = replay_stale_run(20)
    for name, want in (("replayed", "replay"), ("stale", "stale"), ("held_400_s", "stale"),
                       ("sequence_back", "replay")):
        assert r[name]["accepted"] == 0 and r[name]["refused"] == {want: r[name]["sent"]}, r
    assert r["next_accepted"], r


FLOOD = r"""
import random, socket, sys, time
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
captured = bytes.fromhex(sys.argv[5])
rng = random.Random(11)
head, _, _ = captured.partition(b" ")
junk = [rng.randbytes(rng.randrange(1, 400)) for _ in range(40)]
junk += [rng.randbytes(rng.randrange(20, 300)) + b"\n" + rng.randbytes(32).hex().encode()
         for _ in range(40)]  # the right shape, a wrong HMAC
junk += [captured[:-64] + rng.randbytes(32).hex().encode() for _ in range(10)]
junk += [b"v2i1 rsu-1 %d %r\n" % (2**62 + i, time.time()) + captured.split(b"\n")[1] + b"\n"
         + rng.randbytes(32).hex().encode() for i in range(10)]  # a sequence pushed ahead
junk += [captured] * 20  # replays of a real datagram
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
t0, n = time.perf_counter(), 0
while (el := time.perf_counter() - t0) < seconds:
    while n < int(el * rate):
        try:
            s.sendto(junk[n % len(junk)], (host, port))
        except OSError:
            pass
        n += 1
    time.sleep(0.002)
print(n)
"""


def flood_run(seconds: float = 3.0, junk_per_s: float = 5000.0, signed_per_s: float = 10.0,
              tick_s: float = 0.1, rcvbuf: int | None = None) -> dict:
    """Signed datagrams at ``signed_per_s`` from the roadside unit (a thread) while another
    process floods the feed with ``junk_per_s`` datagrams without the key (random bytes, wrong
    HMACs, a forged sequence pushed ahead, replays of a captured real datagram); the feed polled
    every ``tick_s`` as the tick loop does. Returns the signed ones sent and accepted, the junk
    sent, the rejections by reason and the poll times. ``rcvbuf``: the receive buffer asked
    (default the feed's)."""
    f = UdpV2IFeed("127.0.0.1:0", key=KEY, **({} if rcvbuf is None else {"rcvbuf": rcvbuf}))
    rsu = V2ISender(f.addr, KEY, sender="rsu-1")
    captured = rsu.send(_frame([_spat()]))
    time.sleep(0.02)
    f.poll(0.0)
    base = f.received
    flood = subprocess.Popen([sys.executable, "-c", FLOOD, *map(str, f.addr), str(junk_per_s),
                              str(seconds), captured.hex()], stdout=subprocess.PIPE, text=True)
    sent = [0]
    stop = threading.Event()

    def roadside():
        t0 = time.perf_counter()
        while not stop.is_set() and time.perf_counter() - t0 < seconds:
            rsu.send(_frame([_spat()]))
            sent[0] += 1
            stop.wait(max(0.0, t0 + sent[0] / signed_per_s - time.perf_counter()))

    time.sleep(0.2)  # the flood is on
    th = threading.Thread(target=roadside, daemon=True)
    th.start()
    polls, t0, after, cut = [], time.perf_counter(), 0, f.polls_cut
    try:  # ticks until both senders are done, then until a poll reads the socket dry
        while th.is_alive() or flood.poll() is None or after < 2 or cut != f.polls_cut:
            after += not th.is_alive() and flood.poll() is not None
            cut, t = f.polls_cut, time.perf_counter()
            f.poll(t - t0)
            polls.append(time.perf_counter() - t)
            if after > 100:
                break
            time.sleep(max(0.0, tick_s - (time.perf_counter() - t)))
        junk = int(flood.communicate(timeout=10)[0] or 0)
    finally:
        stop.set()
        if flood.poll() is None:
            flood.kill()
        th.join(5)
        rsu.close()
        f.close()
    st = f.stats()
    polls.sort()
    return {"seconds": seconds, "junk_per_s": junk_per_s, "junk_sent": junk,
            "signed_sent": sent[0], "signed_accepted": f.received - base,
            "signed_accepted_pct": round(100.0 * (f.received - base) / max(sent[0], 1), 2),
            "rejected": {r: n for r, n in st["rejected"].items() if n},
            "kernel_drops": st["rejected"]["kernel"], "rcvbuf_bytes": st["rcvbuf_bytes"],
            "polls": len(polls), "polls_cut": st["polls_cut"],
            "poll_ms_p50": round(1e3 * polls[len(polls) // 2], 2),
            "poll_ms_max": round(1e3 * polls[-1], 2)}


@pytest.mark.slow
def test_signed_datagrams_get_through_a_junk_flood():
    """10 signed datagrams a second under 5,000 junk a second for 3 s: >= 99 % accepted (issue
    29: 1 of 120, then 0 of 120)."""
    r = flood_run(seconds=3.0)
    assert r["junk_sent"] > 0.8 * 3.0 * 5000 and r["signed_sent"] >= 28, r
    assert r["signed_accepted_pct"] >= 99.0, r
    assert r["rejected"].get("auth", 0) + r["rejected"].get("replay", 0) \
        + r["kernel_drops"] == r["junk_sent"], r


def test_intersections_held_are_capped(feed):
    f, tx = feed
    _send_all(tx, f.addr, [_frame([_spat(intersection_id=f"I{j}-{i}") for i in range(40)])
                           for j in range(3)])
    got = f.poll(1.0)
    while f.received + f.dropped < 3:  # a poll past its time bound leaves the rest to the next
        f.poll(1.0)
    assert len(got.spat) == 40  # the first datagram's; the next two would pass the cap of 64
    assert f.stats()["rejected"]["intersection_over_budget"] == 2


def test_good_frames_round_trip_unchanged(feed):
    f, tx = feed
    plan = SignalPlan(cycle_s=90.0, green_s=40.0, yellow_s=4.0, offset_s=3.0)
    frame = v2i_frame(5.0, [spat(5.0, plan, state="green", time_to_change_s=12.0)],
                      bsms=(Bsm(t_s=5.0, vehicle_id="v1", position_m=120.0, speed_mps=8.0),))
    _send_all(tx, f.addr, [v2i_datagram(frame)])
    got = f.poll(9.0)
    assert got.spat[0].plan == plan and got.bsms[0].speed_mps == 8.0 and got.bsms[0].t_s == 9.0
    assert sum(f.stats()["rejected"].values()) == 0
