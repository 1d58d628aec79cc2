"""Live mode over CAN (python-can virtual bus): the simulated Prius plays the car behind a
``CanVehicleLink``; the runtime's ``LiveSource`` reads it and sends the stack's HVAC commands back."""

from __future__ import annotations

import dataclasses
import json
import math
import time
import uuid

import can

import pytest

from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.params import params_from_header
from ecoheat_core.loop.ticklog import read_ticklog
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.plant import Prius
from ecoheat_server.can import CanVehicleLink
from ecoheat_server.runtime import make_stack
from ecoheat_server.sources import LiveSettings, LiveSource, RunParams, SourceUnavailable
from ecoheat_server.v2i_feed import V2ISender
from tests.factories import spat, v2i_datagram, v2i_frame


class TwoDegreesWarmer(ConstantHeating):
    """A controller whose command differs from the car's own setting, to see it arrive."""

    def command(self, state, preview=None):
        return HvacCommand(t_s=state.t_s, tsp_c=25.0, w_bl_pct=55.0, mode="eco")


def drive(n_ticks: int, *, stack_alive=lambda k: True, heating=None, publish=None):
    """The car and the stack over a virtual CAN bus for ``n_ticks``; ``publish(car, state, k)``
    replaces the car's ``car.publish(state)`` (fault injection: silence, a stale counter, a bad
    CRC). Returns ``[(input, output)]``, the car's overrides, the plant."""
    channel = f"ecoheat-test-{uuid.uuid4().hex[:8]}"
    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=channel)
    car = CanVehicleLink.open("virtual", channel)
    plant = Prius(ambient_c=-5.0)
    src = LiveSource(params, live)
    stack, _ = make_stack(params)
    if heating is not None:
        stack.heating = heating
    own = HvacCommand(t_s=0.0, tsp_c=23.0, w_bl_pct=40.0)  # the car's own HVAC setting
    outs, overrides, last = [], [], None
    try:
        for k in range(n_ticks):
            t = round(k * 0.1, 10)
            ov = car.poll(t)
            overrides.append(ov)
            if k > 0:
                plant.step(0.1, 0.5, ov.command if ov.active else own)
            state = dataclasses.replace(plant.sensors(), t_s=t)
            if publish is None:
                car.publish(state)
            else:
                publish(car, state, k)
            if stack_alive(k):
                inp = src.read(k, t, last)
                last = stack.step(inp)
                src.apply(last, t)
                outs.append((inp, last))
    finally:
        src.close(n_ticks * 0.1)
        car.close()
    return outs, overrides, plant


def test_live_source_reads_the_car_and_its_commands_reach_the_car():
    outs, overrides, plant = drive(30, heating=TwoDegreesWarmer())
    inp, out = outs[-1]
    assert inp.vehicle.valid and out.valid
    assert inp.vehicle.speed_mps == pytest.approx(plant.sensors().speed_mps, abs=0.1)
    assert inp.vehicle.coolant_c == pytest.approx(plant.sensors().coolant_c, abs=1.0)
    assert overrides[-1].active and overrides[-1].command.tsp_c == pytest.approx(25.0, abs=0.1)
    assert plant.sensors().tsp_c == pytest.approx(25.0, abs=0.1)  # the car applied it


def test_without_car_frames_the_stack_falls_back_and_releases_the_override():
    channel = f"ecoheat-test-{uuid.uuid4().hex[:8]}"
    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=channel)
    car = CanVehicleLink.open("virtual", channel)  # listens, never publishes
    src = LiveSource(params, live)
    stack, _ = make_stack(params)
    try:
        for k in range(3):
            inp = src.read(k, k * 0.1, None)
            out = stack.step(inp)
            src.apply(out, k * 0.1)
        assert not inp.vehicle.valid and math.isnan(inp.vehicle.speed_mps)
        assert not out.valid and out.hvac.mode == "fallback"
        ov = car.poll(0.25)
        assert not ov.active and ov.reason == "released by the stack"
    finally:
        src.close(0.3)
        car.close()


def test_a_stalled_stack_lets_the_car_watchdog_release_the_override():
    outs, overrides, plant = drive(40, stack_alive=lambda k: k < 20, heating=TwoDegreesWarmer())
    assert overrides[19].active
    assert not overrides[-1].active and overrides[-1].watchdog_tripped
    assert plant.sensors().tsp_c == pytest.approx(23.0, abs=0.1)  # back to the car's own


def test_live_without_a_can_bus_is_a_clear_error():
    with pytest.raises(SourceUnavailable, match="cannot open CAN bus"):
        LiveSource(RunParams(mode="live"), LiveSettings(can_interface="socketcan",
                                                        can_channel=f"nocan{uuid.uuid4().hex[:6]}"))


def test_runtime_in_live_mode_sends_after_each_step_and_releases_at_the_end(tmp_path):
    from ecoheat_server.runtime import FreeClock, Runtime
    from ecoheat_core.loop.ticklog import read_ticklog

    channel = f"ecoheat-test-{uuid.uuid4().hex[:8]}"
    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=channel)
    car = CanVehicleLink.open("virtual", channel)
    try:
        stack, _ = make_stack(params)
        src = LiveSource(params, live)
        car.publish(Prius(ambient_c=-5.0).sensors())  # one set of frames at t = 0, then silence
        rt = Runtime(params=params, stack=stack, source=src, clock=FreeClock(),
                     log_path=tmp_path / "live.jsonl", max_ticks=20)
        rt.run()
        assert rt.state == "finished" and rt.error is None
        assert src.commands_sent == 20
        ticks = read_ticklog(tmp_path / "live.jsonl").ticks
        assert ticks[0].input.vehicle.valid and ticks[0].output.valid
        assert not ticks[-1].input.vehicle.valid  # frames went stale: the stack fell back
        assert ticks[-1].output.hvac.mode == "fallback"
        ov = car.poll(2.0)
        assert not ov.active and ov.reason == "released by the stack"
    finally:
        car.close()


def test_sim_through_the_can_codec_runs_closed_loop(tmp_path):
    from ecoheat_server.runtime import FreeClock, Runtime, make_source
    from ecoheat_core.loop.ticklog import read_ticklog

    params = RunParams(can_sim=True, seed=2)
    stack, scen = make_stack(params)
    src = make_source(params, scenario=scen)
    stack.heating = TwoDegreesWarmer()
    rt = Runtime(params=params, stack=stack, source=src, clock=FreeClock(),
                 log_path=tmp_path / "cansim.jsonl", max_ticks=120)
    rt.run()
    assert rt.state == "finished", rt.error
    ticks = read_ticklog(tmp_path / "cansim.jsonl").ticks
    assert all(t.input.vehicle.valid for t in ticks)
    assert max(t.input.vehicle.speed_mps for t in ticks) > 3.0  # the driver followed the advice
    assert ticks[-1].input.vehicle.tsp_c == pytest.approx(25.0, abs=0.1)  # command reached the car
    assert src.inner.plant.sensors().tsp_c == pytest.approx(25.0, abs=0.1)


def test_live_v2i_feed_over_udp_is_merged_restamped_and_survives_garbage():
    import json
    import socket

    from ecoheat_server.v2i_feed import UdpV2IFeed

    feed = UdpV2IFeed("127.0.0.1:0")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert feed.poll(0.0) is None  # nothing yet
        frame = v2i_frame(12345.0, [spat(12345.0, state="red", time_to_change_s=20.0)])
        tx.sendto(v2i_datagram(frame), feed.addr)
        tx.sendto(b"{not json", feed.addr)
        tx.sendto(json.dumps({"t_s": 1.0, "spat": [], "bsms": [], "detectors": [], "extra": 1}).encode(), feed.addr)
        import time
        time.sleep(0.05)
        got = feed.poll(7.0)
        assert got is not None and got.t_s == 7.0
        assert got.spat[0].intersection_id == "I1" and got.spat[0].t_s == 7.0  # restamped to the car's clock
        assert got.spat[0].time_to_change_s == 20.0
        assert feed.stats()["received"] == 1 and feed.stats()["dropped"] == 2
    finally:
        tx.close()
        feed.close()


def test_live_source_hands_the_feed_to_the_stack():
    """A signed feed through the live source: the roadside unit's datagram reaches the stack,
    restamped to the car's clock; the same datagram again is refused (a replay)."""
    channel = f"ecoheat-test-{uuid.uuid4().hex[:8]}"
    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=channel, v2i_feed="127.0.0.1:0")
    src = LiveSource(params, live, v2i_key="a-key-for-the-live-test", v2i_window_s=1.0)
    rsu = V2ISender(src.v2i_feed.addr, "a-key-for-the-live-test", sender="rsu-7")
    try:
        frame = v2i_frame(0.0, [spat(0.0, intersection_id="I2", position_m=800.0, state="green",
                                     time_to_change_s=15.0)])
        sent = rsu.send(frame)
        time.sleep(0.05)
        inp = src.read(0, 3.0, None)
        assert inp.v2i is not None and inp.v2i.spat[0].intersection_id == "I2"
        assert inp.v2i.spat[0].t_s == 3.0
        rsu.sock.sendto(sent, rsu.addr)
        time.sleep(0.05)
        assert src.read(1, 3.1, None).v2i is None  # no news this tick: the replay refused
        st = src.v2i_feed.stats()
        assert st["rejected"]["replay"] == 1 and st["window_s"] == 1.0 and st["senders"] == 1
    finally:
        rsu.close()
        src.close(3.2)


def test_live_drive_is_logged_to_blf(tmp_path):
    from ecoheat_server.can import read_can_log

    channel = f"ecoheat-test-{uuid.uuid4().hex[:8]}"
    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=channel)
    car = CanVehicleLink.open("virtual", channel)
    src = LiveSource(params, live)
    src.attach_can_log(tmp_path / "live.blf")
    plant = Prius(ambient_c=-5.0)
    stack, _ = make_stack(params)
    try:
        last = None
        for k in range(20):
            t = round(k * 0.1, 10)
            car.publish(dataclasses.replace(plant.sensors(), t_s=t))
            last = stack.step(src.read(k, t, last))
            src.apply(last, t)
    finally:
        src.close(2.0)
        car.close()
    log = read_can_log(tmp_path / "live.blf")
    assert log.complete
    ids = {m.arbitration_id for m in log.messages}
    assert len(ids) >= 3  # vehicle frames received and HVAC commands sent
    assert any(not m.is_rx for m in log.messages)


# ---------------------------------------------------------------- CAN faults, end to end
FAULT_TICK = 50  # the fault starts here (5 s of good data before)


def faulty_publisher(fault: str, from_k: int = FAULT_TICK):
    """``drive``'s ``publish`` for a fault from tick ``from_k`` on: ``silence`` (no frames),
    ``stale_counter`` (each frame's last good copy sent again: its counter repeats),
    ``bad_crc`` (a data byte flipped, so the CRC-8 no longer matches)."""
    last: dict[int, can.Message] = {}

    def publish(car, state, k):
        if k < from_k:
            if fault == "stale_counter":  # keep the good frames, to repeat them
                for msg in car.encoder.encode(state, extras={
                        "hvac_override_active": car.override.active,
                        "hvac_watchdog_tripped": car.override.watchdog_tripped}):
                    last[msg.arbitration_id] = msg
                    car._send(msg, state.t_s)
                return
            return car.publish(state)
        if fault == "silence":
            return
        if fault == "stale_counter":
            for msg in last.values():
                car._send(msg, state.t_s)
            return
        for msg in car.encoder.encode(state):
            data = bytearray(msg.data)
            data[0] ^= 0x5A
            car._send(can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                                  is_extended_id=msg.is_extended_id), state.t_s)

    return publish


def fault_response(fault: str, n_ticks: int = 80) -> dict:
    """Drive with a CAN fault: ticks from its start to the first flagged fallback output, the
    tablet frame of that tick (``valid``/``reasons``), and whether the car's own HVAC is back."""
    from ecoheat_server.runtime import build_frame

    outs, overrides, _ = drive(n_ticks, publish=faulty_publisher(fault))
    first = next((k for k, (inp, out) in enumerate(outs)
                  if k >= FAULT_TICK and not out.valid), None)
    frame = None
    if first is not None:
        inp, out = outs[first]
        frame = build_frame(seq=1, mode="live", inp=inp, out=out, extra={}, tick_unix_s=0.0)
    return {"fault": fault, "fault_tick": FAULT_TICK,
            "ticks_to_fallback": None if first is None else first - FAULT_TICK,
            "valid_before": all(out.valid for _, out in outs[FAULT_TICK - 10:FAULT_TICK]),
            "tablet_valid": None if frame is None else frame["valid"],
            "tablet_reasons": None if frame is None else frame["reasons"],
            "hvac_fallback": None if first is None else outs[first][1].hvac.mode,
            "car_override_at_end": overrides[-1].active}


@pytest.mark.parametrize("fault", ["silence", "stale_counter", "bad_crc"])
def test_can_faults_give_a_flagged_fallback_and_the_car_its_own_hvac(fault):
    r = fault_response(fault)
    assert r["valid_before"], r
    assert r["ticks_to_fallback"] is not None, r
    # a corrupt frame is seen at once (the decoder distrusts its frame until a good one comes);
    # silence only once the DBC's 500 ms frame timeout has passed (5 ticks), then at once
    assert r["ticks_to_fallback"] <= (2 if fault != "silence" else 5 + 2), r
    assert r["tablet_valid"] is False and r["tablet_reasons"], r
    assert r["car_override_at_end"] is False, r  # the override released: the car's own HVAC


# ---------------------------------------------------------------- serve --v2i-allow / key file
@pytest.mark.slow
def test_serve_v2i_allow_and_key_file_reach_the_feed(tmp_path, monkeypatch):
    """``serve --v2i-allow CIDR`` (repeatable), ``--v2i-key-file`` and the freshness window
    (``ECOHEAT_V2I_WINDOW_S``) reach the live feed in the loop's process; the key is in no
    status."""
    from ecoheat_server.commands import common, serve

    monkeypatch.setenv("ECOHEAT_V2I_WINDOW_S", "0.5")

    key = tmp_path / "v2i.key"
    key.write_text("a-shared-key-for-the-feed\n")
    args = common.parse_args(serve.command, [
        "--mode", "live", "--can-interface", "virtual", "--can-channel",
        f"ecoheat-test-{uuid.uuid4().hex[:8]}", "--v2i-feed", "127.0.0.1:0", "--no-rerun",
        "--runs-dir", str(tmp_path), "--no-start", "--v2i-key-file", str(key),
        "--v2i-allow", "10.1.0.0/16", "--v2i-allow", "192.0.2.7"])
    app, settings = serve.build(args)
    sess = app.state.session
    assert settings.v2i_allow == ["10.1.0.0/16", "192.0.2.7"]
    try:
        sess.start()
        feed = sess.runtime.source.v2i_feed
        st = feed.stats()
        assert st["allow"] == ["10.1.0.0/16", "192.0.2.7/32"] and st["authenticated"] is True
        assert st["window_s"] == 0.5
        assert "a-shared-key" not in repr(sess.status()) and "a-shared-key" not in repr(st)
    finally:
        sess.close()
    # the log says how the session ran the trip (which bus, which feed), never the key
    header = read_ticklog(sess.runtime.log_path).header
    assert header["live"]["can_interface"] == "virtual" and header["live"]["v2i_feed"] == "127.0.0.1:0"
    assert "a-shared-key" not in json.dumps(header)
    assert "can_interface" not in header["params"]  # not part of the trip's key
    assert params_from_header(header, mode="live").mode == "live"  # which still reads strictly


def test_serve_refuses_a_bad_v2i_cidr_a_missing_key_file_and_a_bad_window(tmp_path,
                                                                          monkeypatch):
    from ecoheat_server.commands import common, serve
    from ecoheat_server.errors import CliError

    args = common.parse_args(serve.command, ["--no-rerun", "--runs-dir", str(tmp_path),
                                             "--no-start", "--v2i-allow", "10.1.0.0/33"])
    with pytest.raises(CliError, match="v2i_allow"):
        serve.build(args)
    args.v2i_allow, args.v2i_key_file = None, str(tmp_path / "nope.key")
    with pytest.raises(CliError, match="v2i-key-file"):
        serve.build(args)
    args.v2i_key_file = None
    for bad in ("0", "nan", "-1", "1e9"):
        monkeypatch.setenv("ECOHEAT_V2I_WINDOW_S", bad)
        with pytest.raises(CliError, match="v2i_window_s"):
            serve.build(args)
