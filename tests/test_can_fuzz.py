"""Property tests: random and fault-injected frames never crash the decoder and are counted
under the right reason. Hypothesis prints the failing example (its seed) on failure."""

from __future__ import annotations

import dataclasses

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecoheat_server.can.codec import STATE_FRAMES, VehicleStateDecoder, VehicleStateEncoder, default_db
from ecoheat_server.can.dbc import frame_checksum
from tests.factories import vehicle_state

DB = default_db()
STATE_IDS = {DB.get_message_by_name(n).frame_id for n in STATE_FRAMES}
OTHER_IDS = [0x000, 0x123, 0x3C0, 0x7FF, 0x1A1]  # 0x3C0 is the command frame: not a state frame
BASE = vehicle_state(0.0, soc=0.55, position_m=100.0)
# One out-of-range physical value per frame (first signal of each frame)
OUT_OF_RANGE = {"EH_Powertrain": ("VehicleSpeed", 300.0), "EH_Energy": ("Lambda", 5.0),
                "EH_Odometer": ("TripDistance", 4.2e7), "EH_Thermal": ("CoolantTemp", 200.0),
                "EH_Cabin": ("CabinTemp", 100.0), "EH_HvacStatus": ("SetpointInForce", 10.0)}


def _ref_crc8(data: bytes) -> int:
    """Bitwise CRC-8/SAE-J1850, written independently of the table-driven one under test."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


frame_st = st.builds(
    dict,
    fid=st.one_of(st.sampled_from(sorted(STATE_IDS) + OTHER_IDS), st.integers(0, 0x7FF)),
    data=st.binary(min_size=0, max_size=8),
    ext=st.booleans() | st.just(False),
    remote=st.sampled_from([False] * 9 + [True]),
    error=st.sampled_from([False] * 19 + [True]),
    fix_crc=st.booleans(),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(frame_st, min_size=1, max_size=80))
def test_random_frames_counted_by_reason(frames):
    dec = VehicleStateDecoder()
    expect = {"not_data": 0, "unknown_id": 0, "dlc": 0, "checksum": 0, "rest": 0}
    for i, f in enumerate(frames):
        data = bytearray(f["data"])
        if f["fix_crc"] and len(data) == 8:  # half the 8-byte frames get a valid checksum
            fid = f["fid"]
            data[7] = _ref_crc8(bytes([fid & 0xFF, fid >> 8]) + bytes(data[:7]))
        msg = can.Message(arbitration_id=f["fid"], data=data, is_extended_id=f["ext"],
                          is_remote_frame=f["remote"] and not f["error"], is_error_frame=f["error"],
                          dlc=len(data), timestamp=0.01 * i)
        if f["error"]:
            want = "not_data"
        elif f["ext"] or f["fid"] not in STATE_IDS:
            want = "unknown_id"
        elif f["remote"]:
            want = "not_data"
        elif len(data) != 8:
            want = "dlc"
        elif _ref_crc8(bytes([f["fid"] & 0xFF, f["fid"] >> 8]) + bytes(data[:7])) != data[7]:
            want = "checksum"
        else:
            want = "rest"
        got = dec.feed(msg)
        if want == "rest":  # well-formed: accepted, or dropped on what only the decoder knows
            assert got in ("ok", "counter", "range"), (i, f, got)
        else:
            assert got == want, (i, f, got)
        expect[want] += 1
        dec.snapshot(0.01 * i)  # building the state never raises either
    s = dec.stats
    assert s.fed == len(frames)
    assert s.unknown_id == expect["unknown_id"]
    assert s.dropped["not_data"] == expect["not_data"]
    assert s.dropped["dlc"] == expect["dlc"]
    assert s.dropped["checksum"] == expect["checksum"]
    assert s.accepted + s.dropped["counter"] + s.dropped["range"] == expect["rest"]


FAULTS = ("none", "none", "none", "crc", "dlc", "repeat", "range", "unknown")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(STATE_FRAMES), st.sampled_from(FAULTS), st.integers(0, 63),
                          st.floats(0.0, 30.0)), min_size=1, max_size=200))
def test_fault_injection_exact_counts(ops):
    dec = VehicleStateDecoder()
    enc = VehicleStateEncoder()
    expect = {"ok": 0, "checksum": 0, "dlc": 0, "counter": 0, "range": 0, "unknown_id": 0}
    last_seq: dict[str, can.Message] = {}  # last in-sequence frame per name (a repeat of it: delta 0)
    last_speed = None
    for i, (name, fault, bit, speed) in enumerate(ops):
        t = 0.001 * i  # all within every timeout: counter checks always apply
        state = dataclasses.replace(BASE, t_s=t, speed_mps=speed)
        if fault in ("none", "range"):
            msg = enc.encode(state, frames=[name])[0]  # advances the counter
            if fault == "range":
                cmsg = DB.get_message_by_name(name)
                vals = cmsg.decode(msg.data, decode_choices=False)
                sig, bad = OUT_OF_RANGE[name]
                vals[sig] = bad
                data = bytearray(cmsg.encode(vals, strict=False))
                data[7] = frame_checksum(cmsg.frame_id, data)
                msg = can.Message(arbitration_id=cmsg.frame_id, data=data, is_extended_id=False, timestamp=t)
                want = "range"
                last_seq[name] = msg
            else:
                want = "ok"
                if name == "EH_Powertrain":
                    last_speed = speed
                last_seq[name] = msg
        elif fault == "crc":
            msg = enc.encode(state, frames=[name])[0]
            enc.counters[name] = (enc.counters[name] - 1) % 16  # as if this frame was never sent
            msg.data[bit // 8] ^= 1 << (bit % 8)  # any single-bit error is caught by a CRC-8
            want = "checksum"
        elif fault == "dlc":
            msg = enc.encode(state, frames=[name])[0]
            enc.counters[name] = (enc.counters[name] - 1) % 16
            msg = can.Message(arbitration_id=msg.arbitration_id, data=msg.data[: bit % 8], is_extended_id=False,
                              timestamp=t)
            want = "dlc"
        elif fault == "repeat":
            if name not in last_seq:
                continue
            msg = last_seq[name]
            want = "counter"
            # the decoder resyncs on a bad counter: the next in-sequence frame follows the repeat
            enc.counters[name] = (msg.data[6] >> 4) + 1 & 0x0F
        else:
            msg = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False, timestamp=t)
            want = "unknown_id"
        got = dec.feed(msg, t)
        assert got == want, (i, name, fault)
        expect[want] += 1
    s = dec.stats
    assert s.accepted == expect["ok"] and s.unknown_id == expect["unknown_id"]
    for r in ("checksum", "dlc", "counter", "range"):
        assert s.dropped[r] == expect[r], r
    if last_speed is not None:
        assert abs(dec.snapshot(0.001 * len(ops)).state.speed_mps - last_speed) <= 0.01


def test_the_canfuzz_bench_counts_every_frame_under_the_reason_it_must_get():
    """``scripts/bench_faults.py --only canfuzz`` (100,000 frames) at a small size: through the
    stack's link, no exception, each frame's outcome the one it must get, the counts adding up."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench_faults.py"
    spec = importlib.util.spec_from_file_location("bench_faults", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    r = bench.canfuzz_figures(frames=4000, seed=5)
    assert r["exceptions"] == 0 and r["adds_up"] and r["outcome_mismatches"] == 0
    assert set(r["by_kind"]) == set(bench.FUZZ_KINDS)
    assert all(r["dropped"].values()) and r["accepted"] and r["unknown_id"]
    assert r["log"]["read_back"] == 4000 and r["log"]["complete"]
