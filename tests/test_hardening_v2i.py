"""The V2I UDP feed as untrusted input: senders allow-listed, values checked, work per tick
bounded, every rejection counted by reason, and the tick never raises."""

from __future__ import annotations

import json
import os
import random
import socket
import time

import pytest

from ecoheat_core.types import Bsm, SignalPlan
from ecoheat_server.v2i_feed import (MAX_BSMS_PER_POLL, MAX_DATAGRAMS_PER_POLL, UdpV2IFeed,
                                     V2IFeedError, sign)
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


def test_work_per_tick_is_bounded(feed):
    """2,400 BSMs in one tick (one poll took 56 ms): at most MAX_BSMS_PER_POLL decoded, the rest
    counted; a flood of datagrams: MAX_DATAGRAMS_PER_POLL parsed, the excess dropped."""
    f, tx = feed
    f.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)  # the kernel keeps them all
    _send_all(tx, f.addr, [_frame(bsms=[_bsm(100 * j + i) for i in range(240)]) for j in range(10)])
    t0 = time.perf_counter()
    got = f.poll(1.0)
    dt = time.perf_counter() - t0
    assert got is not None and len(got.bsms) == MAX_BSMS_PER_POLL
    r = f.stats()["rejected"]  # BSMs cut, or whole datagrams beyond the byte budget
    assert r["bsm_over_budget"] + 240 * r["over_budget"] == 2400 - MAX_BSMS_PER_POLL
    assert dt < 0.25, dt  # ~5-9 ms on an idle machine (was ~40 ms for 2,400 BSMs); loose: shared CI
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
    assert dt < 0.25, dt  # ~5-9 ms on an idle machine (was ~40 ms for 2,400 BSMs); loose: shared CI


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


def test_hmac_authentication(monkeypatch):
    key = os.urandom(16)
    f = UdpV2IFeed("127.0.0.1:0", key=key)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = _frame([_spat()])
        _send_all(tx, f.addr, [good, sign(good, b"other key"), good + b"\n" + b"0" * 64])
        assert f.poll(1.0) is None and f.stats()["rejected"]["auth"] == 3
        _send_all(tx, f.addr, [sign(good, key)])
        assert f.poll(2.0).spat[0].intersection_id == "I1"
        assert f.stats()["authenticated"] is True
    finally:
        tx.close()
        f.close()


def test_intersections_held_are_capped(feed):
    f, tx = feed
    _send_all(tx, f.addr, [_frame([_spat(intersection_id=f"I{j}-{i}") for i in range(40)])
                           for j in range(3)])
    got = f.poll(1.0)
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
