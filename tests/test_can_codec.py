"""CAN codec: DBC content, round trip within scaling resolution, timeouts, rejection reasons."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import can
import pytest

from ecoheat_core.types import HvacCommand
from ecoheat_server.can.codec import (
    STATE_FRAMES,
    STATE_SIGNALS,
    CanDecodeError,
    CanEncodeError,
    HvacCommandDecoder,
    VehicleStateDecoder,
    VehicleStateEncoder,
    decode_hvac_command,
    default_db,
    encode_hvac_command,
    encode_vehicle_state,
)
from ecoheat_server.can.dbc import DbcMismatchError, crc8_j1850, frame_checksum, frame_specs, load_dbc
from tests.factories import vehicle_state

STATE = vehicle_state(
    10.0, speed_mps=13.41, engine_speed_rpm=1523.3, engine_on=True, maf_gps=8.217,
    lambda_ratio=0.9873, coolant_c=84.567, cabin_c=19.123, t_ain_c=45.678, ambient_c=-6.789,
    soc=0.5678, tsp_c=23.0, w_bl_pct=40.04, position_m=1234.567,
)
# Worst-case quantisation error per field (half a raw step, in SI units)
RESOLUTION = {
    "speed_mps": 0.005 / 3.6, "engine_speed_rpm": 0.125, "maf_gps": 0.005, "lambda_ratio": 0.00005,
    "soc": 0.00005, "position_m": 0.005, "coolant_c": 0.005, "ambient_c": 0.005, "t_ain_c": 0.005,
    "cabin_c": 0.005, "tsp_c": 0.005, "w_bl_pct": 0.005,
}


def _fed(decoder, msgs, t_s=None):
    return [decoder.feed(m, t_s) for m in msgs]


def test_crc_check_value_and_id_coverage():
    assert crc8_j1850(b"123456789") == 0x4B  # published CRC-8/SAE-J1850 check value
    data = bytes(range(8))
    assert frame_checksum(0x1A0, data) != frame_checksum(0x1A4, data)  # ID is covered
    assert frame_checksum(0x1A0, data) == frame_checksum(0x1A0, data[:7] + b"\xff")  # byte 7 not


def test_dbc_timing_and_our_own_ids():
    specs = frame_specs(default_db())
    assert set(STATE_FRAMES) | {"EH_HvacCommand"} == set(specs)
    for s in specs.values():
        assert s.length == 8 and s.timeout_s >= 3 * s.cycle_s  # a timeout spans several cycles
    assert specs["EH_Thermal"].cycle_s == 0.5 and specs["EH_Powertrain"].cycle_s == 0.1


def test_round_trip_within_resolution():
    dec = VehicleStateDecoder()
    assert _fed(dec, encode_vehicle_state(STATE, 0)) == ["ok"] * len(STATE_FRAMES)
    out = dec.snapshot(10.05)
    assert out.state.valid and out.stale == () and out.reason == ""
    for key, tol in RESOLUTION.items():
        assert abs(getattr(out.state, key) - getattr(STATE, key)) <= tol + 1e-12, key
    assert out.state.engine_on is True
    assert set(RESOLUTION) | {"engine_on"} == set(STATE_SIGNALS)  # every field checked


def test_encoder_clips_to_range_and_refuses_nan():
    fuel_cut = dataclasses.replace(STATE, lambda_ratio=math.inf, speed_mps=-0.2)
    dec = VehicleStateDecoder()
    _fed(dec, encode_vehicle_state(fuel_cut, 0))
    st = dec.state(10.0)
    assert st.valid and st.lambda_ratio == pytest.approx(4.0) and st.speed_mps == 0.0
    with pytest.raises(CanEncodeError, match="coolant_c"):
        encode_vehicle_state(dataclasses.replace(STATE, coolant_c=math.nan))


def test_never_received_is_invalid_with_nan():
    out = VehicleStateDecoder().snapshot(0.0)
    assert not out.state.valid and set(out.stale) == set(STATE_SIGNALS)
    assert math.isnan(out.state.coolant_c)


def test_timeouts_mark_stale_per_frame():
    dec = VehicleStateDecoder()
    enc = VehicleStateEncoder()
    _fed(dec, enc.encode(STATE))  # all frames at t = 10.0
    # 100 ms frames keep coming, the 500 ms thermal/cabin frames stop
    fast = [n for n in STATE_FRAMES if n not in ("EH_Thermal", "EH_Cabin")]
    for k in range(1, 16):
        t = 10.0 + 0.1 * k
        _fed(dec, enc.encode(dataclasses.replace(STATE, t_s=t), frames=fast))
    assert dec.snapshot(11.5).state.valid  # 1.5 s old thermal = exactly its timeout: still fresh
    out = dec.snapshot(11.51)
    assert not out.state.valid
    assert set(out.stale) == {"coolant_c", "ambient_c", "t_ain_c", "cabin_c"}
    assert "coolant_c" in out.reason
    # the fast frames go stale 0.5 s after they stop
    assert set(dec.snapshot(2.01 + 11.5).stale) == set(STATE_SIGNALS)


def test_timeout_override_and_bad_override():
    dec = VehicleStateDecoder(timeouts_s={"EH_Thermal": 5.0})
    assert dec.timeouts_s["EH_Thermal"] == 5.0
    with pytest.raises(KeyError, match="EH_Nope"):
        VehicleStateDecoder(timeouts_s={"EH_Nope": 1.0})
    with pytest.raises(ValueError):
        VehicleStateDecoder(timeouts_s={"EH_Thermal": -1.0})


def _powertrain(counter=0, t=0.0, **kw):
    st = dataclasses.replace(STATE, t_s=t, **kw)
    enc = VehicleStateEncoder()
    enc.counters["EH_Powertrain"] = counter
    return enc.encode(st, frames=["EH_Powertrain"])[0]


def test_checksum_dlc_range_rejections_counted():
    dec = VehicleStateDecoder()
    good = _powertrain(0)
    bad_crc = can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data[:7]) + bytes([good.data[7] ^ 1]),
                          is_extended_id=False)
    flipped = bytearray(good.data)
    flipped[0] ^= 0x04  # corrupted payload, checksum now wrong
    short = can.Message(arbitration_id=good.arbitration_id, data=good.data[:6], is_extended_id=False)
    # speed raw 0xFFFF = 655.35 km/h > 250 km/h, with a correct checksum and counter
    over = bytearray(good.data)
    over[0:2] = b"\xff\xff"
    over[6] = (over[6] & 0x0F) | (1 << 4)
    over[7] = frame_checksum(good.arbitration_id, over)
    msgs = [bad_crc, can.Message(arbitration_id=good.arbitration_id, data=flipped, is_extended_id=False), short,
            can.Message(arbitration_id=good.arbitration_id, data=over, is_extended_id=False),
            can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=True),
            can.Message(arbitration_id=good.arbitration_id, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(is_error_frame=True)]
    assert _fed(dec, msgs, 0.0) == ["checksum", "checksum", "dlc", "range", "unknown_id", "unknown_id",
                                     "not_data", "not_data"]
    s = dec.stats
    assert s.fed == 8 and s.accepted == 0 and s.unknown_id == 2
    assert s.dropped == {"not_data": 2, "dlc": 1, "checksum": 2, "counter": 0, "range": 1}
    assert math.isnan(dec.state(0.0).speed_mps)  # nothing dropped leaked into the state


def test_counter_repeat_and_jump_rejected_then_resync():
    dec = VehicleStateDecoder()
    seq = [0, 1, 1, 3, 4, 12, 13, 14, 15, 0]  # repeat at 2, skip-1 at 3 ok, jump at 12, resync
    outs = [dec.feed(_powertrain(c, t=0.1 * i, speed_mps=float(i))) for i, c in enumerate(seq)]
    assert outs == ["ok", "ok", "counter", "ok", "ok", "counter", "ok", "ok", "ok", "ok"]
    assert dec.stats.dropped["counter"] == 2
    assert dec.state(0.9).speed_mps == pytest.approx(9.0, abs=0.01)


def test_counter_resync_after_timeout():
    dec = VehicleStateDecoder()
    assert dec.feed(_powertrain(5, t=0.0)) == "ok"
    assert dec.feed(_powertrain(5, t=0.2)) == "counter"  # frozen counter within the timeout
    assert dec.feed(_powertrain(11, t=1.0)) == "ok"  # after a gap > 500 ms any counter resyncs


def test_hvac_command_round_trip_and_range():
    cmd = HvacCommand(t_s=3.0, tsp_c=21.37, w_bl_pct=55.55, mode="eco-predictive", valid=True)
    got = decode_hvac_command(encode_hvac_command(cmd, 7))
    assert got.override and got.counter == 7
    assert got.command.mode == "eco-predictive" and got.command.valid and got.command.t_s == 3.0
    assert abs(got.command.tsp_c - 21.37) <= 0.005 and abs(got.command.w_bl_pct - 55.55) <= 0.005
    fb = decode_hvac_command(encode_hvac_command(dataclasses.replace(cmd, valid=False, mode="fallback"), 0,
                                                 override=False))
    assert not fb.override and not fb.command.valid and fb.command.mode == "fallback"
    for bad in (dict(tsp_c=40.0), dict(w_bl_pct=-1.0), dict(tsp_c=math.nan)):
        with pytest.raises(CanEncodeError):
            encode_hvac_command(dataclasses.replace(cmd, **bad), 0)
    m = encode_hvac_command(cmd, 1)
    m.data[1] ^= 0x10
    with pytest.raises(CanDecodeError) as ei:
        decode_hvac_command(m)
    assert ei.value.reason == "checksum"


def test_hvac_command_decoder_sequence():
    dec = HvacCommandDecoder()
    cmd = HvacCommand(t_s=0.0, tsp_c=22.0, w_bl_pct=30.0)
    assert dec.feed(encode_hvac_command(cmd, 0)) == "ok"
    assert dec.feed(encode_hvac_command(dataclasses.replace(cmd, t_s=0.1, tsp_c=24.0), 0)) == "counter"
    assert dec.latest.command.tsp_c == pytest.approx(22.0)
    assert dec.feed(_powertrain(0)) == "unknown_id"


def test_dbc_mismatch_is_refused(tmp_path: Path):
    text = (Path(load_dbc.__code__.co_filename).parent / "ecoheat.dbc").read_text()
    broken = tmp_path / "broken.dbc"
    broken.write_text(text.replace("SG_ CoolantTemp", "SG_ CoolantTmp"))
    with pytest.raises(DbcMismatchError, match="EH_Thermal.CoolantTemp"):
        load_dbc(broken)
    moved = tmp_path / "moved.dbc"  # counter moved off bits 52..55 of the thermal frame
    head, thermal = text.split("BO_ 704 EH_Thermal", 1)
    thermal, tail = thermal.split("BO_ 708", 1)
    moved.write_text(head + "BO_ 704 EH_Thermal" + thermal.replace("Counter : 52|4", "Counter : 48|4") + "BO_ 708" + tail)
    assert moved.read_text() != text
    with pytest.raises(DbcMismatchError, match="EH_Thermal Counter/Checksum"):
        load_dbc(moved)
    with pytest.raises(FileNotFoundError):
        load_dbc(tmp_path / "missing.dbc")
    junk = tmp_path / "junk.dbc"
    junk.write_text("this is not a dbc {")
    with pytest.raises(DbcMismatchError):
        load_dbc(junk)
