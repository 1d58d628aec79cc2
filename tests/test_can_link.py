"""Car and stack ends of the link over a python-can virtual bus; drive logs; the watchdog."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import can
import pytest

from ecoheat_core.types import HvacCommand, VehicleState
from ecoheat_server.can.bus import CanBusError, CanStackLink, CanVehicleLink, open_bus
from ecoheat_server.can.canlog import CanLogError, CanLogWriter, read_can_log, replay_can_log
from tests.factories import vehicle_state

_chan = itertools.count()
OWN_TSP_C, OWN_WBL_PCT = 23.0, 40.0  # the simulated car's own HVAC setting


def _state(t: float, tsp: float = OWN_TSP_C, wbl: float = OWN_WBL_PCT) -> VehicleState:
    return vehicle_state(t, speed_mps=8.0 + 0.5 * t, engine_speed_rpm=1000.0 + 10 * t, engine_on=t > 1.0,
                         maf_gps=4.0, coolant_c=70.0 + t, cabin_c=15.0 + 0.1 * t, tsp_c=tsp, w_bl_pct=wbl,
                         position_m=10.0 * t)


@pytest.fixture
def links(tmp_path):
    ch = f"test{next(_chan)}"
    car = CanVehicleLink.open("virtual", ch)
    stack = CanStackLink.open("virtual", ch, log=tmp_path / "drive.asc")
    yield car, stack
    car.close()
    stack.close()


def _run(car, stack, t_end, cmd_until=math.inf, t0=0.1, dt=0.1):
    """Closed loop of the sim: car applies override, publishes; stack polls, commands."""
    seen = []
    n = round((t_end - t0) / dt) + 1
    for k in range(n):
        t = round(t0 + k * dt, 9)
        ov = car.poll(t)
        tsp, wbl = (ov.command.tsp_c, ov.command.w_bl_pct) if ov.active else (OWN_TSP_C, OWN_WBL_PCT)
        car.publish(_state(t, tsp, wbl))
        snap = stack.poll(t)
        if t <= cmd_until + 1e-9:
            stack.send_command(HvacCommand(t_s=t, tsp_c=20.0, w_bl_pct=65.0, mode="eco"), t)
        seen.append((t, ov, snap))
    return seen


def test_sim_loop_same_decode_path(links):
    car, stack = links
    seen = _run(car, stack, 3.0)
    t, ov, snap = seen[-1]
    assert snap.state.valid and snap.stale == ()
    want = _state(t)
    assert snap.state.speed_mps == pytest.approx(want.speed_mps, abs=0.003)
    assert snap.state.position_m == pytest.approx(want.position_m, abs=0.01)
    # thermal frames are on a 500 ms cycle: the stack holds the value sent at t = 2.6
    assert snap.state.coolant_c == pytest.approx(_state(2.6).coolant_c, abs=0.01)
    # the override is in force and the car reports so
    assert ov.active and ov.command.tsp_c == pytest.approx(20.0) and ov.command.w_bl_pct == pytest.approx(65.0)
    assert snap.state.tsp_c == pytest.approx(20.0) and snap.extras["hvac_override_active"] is True
    dec = stack.decoder.stats
    assert dec.dropped == dict.fromkeys(dec.dropped, 0) and dec.unknown_id == 0
    n_ticks = len(seen)
    assert dec.accepted_by_frame["EH_Powertrain"] == n_ticks
    assert dec.accepted_by_frame["EH_Thermal"] == math.ceil(n_ticks / 5)
    assert car.commands.stats.accepted == n_ticks - 1  # the last command is still in flight


def test_watchdog_releases_override_and_rearms(links):
    car, stack = links
    seen = _run(car, stack, 3.0, cmd_until=1.0)  # the stack stalls after t = 1.0
    by_t = {round(t, 1): (ov, snap) for t, ov, snap in seen}
    assert by_t[1.5][0].active  # last command received at 1.1: 400 ms old
    assert by_t[1.6][0].active  # exactly 500 ms: not yet more than the timeout
    ov, _ = by_t[1.7]
    assert not ov.active and ov.watchdog_tripped and "watchdog" in ov.reason
    # the car fell back to its own setting, and says so on the bus
    _, snap = by_t[1.8]
    assert snap.state.tsp_c == pytest.approx(OWN_TSP_C) and snap.extras["hvac_watchdog_tripped"] is True
    assert car.watchdog.trips == 1
    # the stack comes back: the next command re-engages the override
    stack.send_command(HvacCommand(t_s=3.1, tsp_c=19.0, w_bl_pct=30.0), 3.1)
    ov = car.poll(3.1)
    assert ov.active and not ov.watchdog_tripped and ov.command.tsp_c == pytest.approx(19.0)


def test_release_and_bad_command_not_sent(links):
    car, stack = links
    _run(car, stack, 0.5)
    assert car.poll(0.6).active
    assert stack.release(0.6)
    ov = car.poll(0.6)
    assert not ov.active and not ov.watchdog_tripped and ov.reason == "released by the stack"
    sent = stack.link_stats.sent
    assert not stack.send_command(HvacCommand(t_s=0.7, tsp_c=math.nan, w_bl_pct=40.0))
    assert stack.link_stats.encode_errors == 1 and stack.link_stats.sent == sent


def test_nan_plant_value_skips_frame_and_goes_stale(links):
    car, stack = links
    car.publish(_state(0.0))
    stack.poll(0.0)
    for k in range(1, 21):  # coolant becomes NaN: the thermal frame is not sent any more
        t = 0.1 * k
        car.publish(dataclasses.replace(_state(t), coolant_c=math.nan))
        snap = stack.poll(t)
    assert car.link_stats.encode_errors == 16  # due from 0.5 on, retried every tick 0.5..2.0
    assert not snap.state.valid and "coolant_c" in snap.stale and "speed_mps" not in snap.stale


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_log_write_read_and_replay_match_live(tmp_path, suffix):
    ch = f"test{next(_chan)}"
    path = tmp_path / f"drive{suffix}"
    with CanVehicleLink.open("virtual", ch) as car, CanStackLink.open("virtual", ch, log=path) as stack:
        live = _run(car, stack, 2.0)
        n_logged = stack.link_stats.sent + stack.link_stats.received
    log = read_can_log(path)
    assert log.complete and len(log.messages) == n_logged
    assert log.messages[0].timestamp == pytest.approx(0.1, abs=1e-6)  # simulation time kept
    assert sum(not m.is_rx for m in log.messages) == len(live)  # one command per tick
    rep = replay_can_log(path, tick_s=0.1)
    assert rep.error is None and len(rep.states) == len(live)
    for (t, _, snap), got in zip(live, rep.states):
        assert got.state.t_s == pytest.approx(t, abs=1e-6)
        assert got.state == dataclasses.replace(snap.state, t_s=got.state.t_s)
    assert len(rep.commands) == len(live) and rep.commands[-1].command.tsp_c == pytest.approx(20.0)


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_truncated_log_is_an_error_and_keeps_what_was_read(tmp_path, suffix):
    path = tmp_path / f"full{suffix}"
    with CanLogWriter(path) as w:
        for i in range(3000):
            w.log(can.Message(arbitration_id=0x1A0, data=bytes([i % 256] * 8), is_extended_id=False), 0.01 * i)
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(path.read_bytes()[: int(path.stat().st_size * 0.6)])
    with pytest.raises(CanLogError, match="truncated") as ei:
        read_can_log(cut)
    kept = ei.value.messages
    assert 0 < len(kept) < 3000
    assert [m.data[0] for m in kept] == [i % 256 for i in range(len(kept))]  # the good prefix, in order
    soft = read_can_log(cut, strict=False)
    assert not soft.complete and len(soft.messages) == len(kept)


def test_corrupt_logs(tmp_path):
    asc = tmp_path / "x.asc"
    with CanLogWriter(asc) as w:
        for i in range(100):
            w.log(can.Message(arbitration_id=0x1A0, data=bytes(8), is_extended_id=False), 0.1 * i)
    lines = asc.read_text().splitlines()
    lines[40] = lines[40][:30] + "zz zz"  # a mangled frame line
    asc.write_text("\n".join(lines) + "\n")
    with pytest.raises(CanLogError) as ei:
        read_can_log(asc)
    assert 0 < len(ei.value.messages) < 100
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"not a blf at all" * 20)
    with pytest.raises(CanLogError, match="not a BLF"):
        read_can_log(junk)
    with pytest.raises(CanLogError, match="no such file"):
        read_can_log(tmp_path / "missing.asc")


def test_log_writer_bad_paths(tmp_path: Path):
    with pytest.raises(CanLogError, match="does not exist"):
        CanLogWriter(tmp_path / "nope" / "drive.asc")
    with pytest.raises(CanLogError, match="unsupported"):
        CanLogWriter(tmp_path / "drive.csv")


def test_open_bus_errors_are_clear():
    with pytest.raises(CanBusError, match="socketcan"):
        open_bus("socketcan", "ecoheat_no_such_if0")
    with pytest.raises(CanBusError, match="no_such_interface"):
        open_bus("no_such_interface", "x")
    b = open_bus()  # virtual default works
    b.shutdown()


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
@pytest.mark.parametrize("t0", [0.0, 0.25, 1.7e9 + 0.1234])  # sim time and a live (epoch) clock
def test_log_timestamps_absolute(tmp_path, suffix, t0):
    path = tmp_path / f"t{suffix}"
    with CanLogWriter(path) as w:
        for k in range(5):
            w.log(can.Message(arbitration_id=0x1A0, data=bytes(8), is_extended_id=False), t0 + 0.1 * k)
    got = [m.timestamp for m in read_can_log(path).messages]
    # both formats store the start as a calendar time in ms; offsets from it are exact to 1 us
    assert got == pytest.approx([t0 + 0.1 * k for k in range(5)], abs=2e-6 if t0 < 1e6 else 1e-3)
    assert [b - a for a, b in zip(got, got[1:])] == pytest.approx([0.1] * 4, abs=2e-6)


def test_sim_bridge_closed_loop(tmp_path):
    from ecoheat_server.can.bus import CanSimBridge

    with CanSimBridge(log=tmp_path / "sim.blf") as br, CanSimBridge() as other:
        assert br.channel != other.channel  # private channels: no cross-talk between runs
        tsp = OWN_TSP_C
        for k in range(30):
            t = 0.1 * k
            ov = br.car_override(t)
            tsp = ov.command.tsp_c if ov.active else OWN_TSP_C
            snap = br.exchange(_state(t, tsp))
            br.send_command(HvacCommand(t_s=t, tsp_c=18.5, w_bl_pct=20.0), t)
        assert snap.state.valid and tsp == pytest.approx(18.5)
        s = br.summary()
        assert s["watchdog_trips"] == 0 and s["state_frames"]["accepted_by_frame"]["EH_Powertrain"] == 30
        assert other.stack.decoder.stats.fed == 0
    assert read_can_log(tmp_path / "sim.blf").complete


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_log_survives_any_channel_name(tmp_path, suffix):
    """A virtual channel name ending in many digits once overflowed the BLF channel field."""
    path = tmp_path / f"c{suffix}"
    with CanLogWriter(path) as w:
        for ch in ("ecoheat-sim-12345678", 7, None, "vcan0"):
            w.log(can.Message(arbitration_id=0x1A0, data=bytes(8), is_extended_id=False, channel=ch), 0.0)
    assert w.errors == 0 and w.count == 4
    assert len(read_can_log(path).messages) == 4
