"""The tick loop with the real plant: sim runs write complete tick logs, replay reproduces them
exactly, faults in logs and unavailable modes give clear errors."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from ecoheat_server.errors import CliError
from ecoheat_server.commands import common, replay as replay_cmd, serve as serve_cmd
from ecoheat_server.runtime import (FreeClock, PacedClock, Runtime, build_frame, make_source,
                                    make_stack, replay_ticklog)
from ecoheat_server.sources import LiveSettings, RunParams, SourceUnavailable
from ecoheat_core.loop.ticklog import read_ticklog, sidecar

N_TICKS = 400  # 40 s of the default trip: launch, cruise


def replay_args(*argv):
    """``ecoheat replay``'s namespace, as typer parses ``argv`` (a tolerance of 1e-9)."""
    return common.parse_args(replay_cmd.command, [*argv, "--tolerance", "1e-9"])


def sim_run(path, ticks=N_TICKS, **kw):
    params = RunParams(**kw)
    stack, scen = make_stack(params)
    frames = []
    rt = Runtime(params=params, stack=stack, source=make_source(params, scenario=scen),
                 clock=FreeClock(), log_path=path, on_frame=frames.append, max_ticks=ticks,
                 frame_hz=0)
    rt.run()
    return rt, frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("runs") / "sim.jsonl"
    rt, frames = sim_run(path, seed=3, ambient_c=-8.0)
    return path, rt, frames


@pytest.mark.slow
def test_sim_run_logs_every_tick_and_frames_look_ahead_30_s(recorded):
    path, rt, frames = recorded
    assert rt.state == "finished" and rt.error is None and rt.ticks == N_TICKS
    log = read_ticklog(path)
    assert log.complete and len(log.ticks) == N_TICKS
    assert log.header["mode"] == "sim" and log.header["params"]["seed"] == 3
    assert [r.k for r in log.ticks] == list(range(N_TICKS))
    assert len(frames) == N_TICKS and [f["seq"] for f in frames] == list(range(1, N_TICKS + 1))
    for f in frames:
        assert f["preview"][-1]["t_s"] - f["t_s"] >= 30.0
        assert f["preview"][0]["t_s"] == f["t_s"]
        json.dumps(f, allow_nan=False)
    # closed loop: the simulated driver follows the advice off the line
    assert frames[0]["speed_mps"] == 0.0 and max(f["speed_mps"] for f in frames) > 5.0
    assert all(f["hvac"]["mode"] == "constant" and f["valid"] for f in frames)
    assert frames[-1]["trip"]["fuel_j"] > 0 and frames[-1]["trip"]["distance_m"] > 50.0
    assert frames[-1]["ambient_c"] == -8.0


@pytest.mark.slow
def test_replay_reproduces_the_recorded_outputs_exactly(recorded, tmp_path):
    path, _, _ = recorded
    result = replay_ticklog(read_ticklog(path), out_path=tmp_path / "again.jsonl")
    assert result.ticks == N_TICKS and result.max_diff == 0.0, result.where
    again = read_ticklog(tmp_path / "again.jsonl")
    assert again.complete and again.header["mode"] == "replay"
    assert replay_ticklog(again).max_diff == 0.0  # a replay log replays too


@pytest.mark.slow
def test_replay_detects_a_changed_output(recorded, tmp_path):
    path, _, _ = recorded
    lines = path.read_text().splitlines()
    rec = json.loads(lines[50])
    rec["output"]["hvac"]["tsp_c"] += 1.5
    lines[50] = json.dumps(rec)
    bad = tmp_path / "edited.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    result = replay_ticklog(read_ticklog(bad))
    assert result.max_diff == pytest.approx(1.5) and "hvac.tsp_c" in result.where
    args = replay_args(str(bad), "--json")
    assert replay_cmd.run(args) == 1


def test_truncated_log_replays_the_prefix_then_reports(recorded, tmp_path, capsys):
    path, _, _ = recorded
    text = path.read_text()
    cut = tmp_path / "cut.jsonl"
    cut.write_text(text[: len(text) // 2])
    args = replay_args(str(cut))
    with pytest.raises(CliError, match=r"truncated.*ticks before the fault were replayed"):
        replay_cmd.run(args)
    assert "outputs vs recorded: identical" in capsys.readouterr().out


def test_missing_and_corrupt_logs_are_cli_errors(tmp_path):
    for content, word in ((None, "not found"), ("garbage\n", "not JSON")):
        p = tmp_path / "x.jsonl"
        if content is not None:
            p.write_text(content)
        args = replay_args(str(p))
        with pytest.raises(CliError, match=word):
            replay_cmd.run(args)


def test_bad_inputs_in_a_log_give_invalid_frames_not_a_crash(recorded):
    path, _, _ = recorded
    log = read_ticklog(path)
    rec = log.ticks[20]
    v = dataclasses.replace(rec.input.vehicle, speed_mps=math.nan, coolant_c=math.inf)
    inp = dataclasses.replace(rec.input, vehicle=v)
    stack, _ = make_stack(RunParams())
    out = stack.step(inp)
    frame = build_frame(seq=1, mode="replay", inp=inp, out=out, extra={}, tick_unix_s=0.0)
    json.dumps(frame, allow_nan=False)
    assert frame["speed_mps"] is None and frame["coolant_c"] is None
    assert frame["valid"] is False and frame["hvac"]["mode"] == "fallback"
    assert any("non-finite" in r for r in frame["reasons"])


def test_paced_run_in_its_thread_stops_on_request(tmp_path):
    params = RunParams()
    stack, scen = make_stack(params)
    rt = Runtime(params=params, stack=stack, source=make_source(params, scenario=scen),
                 clock=PacedClock(20.0), log_path=tmp_path / "p.jsonl")
    rt.start()
    import time
    while rt.ticks < 5:
        time.sleep(0.01)
    rt.stop()
    assert not rt.alive and rt.state == "stopped"
    log = read_ticklog(tmp_path / "p.jsonl")
    assert log.complete and log.end["reason"] == "stopped" and len(log.ticks) == rt.ticks


def test_unavailable_modes_say_what_they_need():
    with pytest.raises(SourceUnavailable, match="live mode: cannot open CAN bus"):
        make_source(RunParams(mode="live"), live=LiveSettings(can_channel="nocan-ecoheat-test"))
    with pytest.raises(SourceUnavailable, match="unknown driving"):
        make_stack(RunParams(driving="autopilot"))
    with pytest.raises(SourceUnavailable, match="unknown scenario"):
        make_stack(RunParams(scenario="nowhere"))


def serve_args(*argv):
    return common.parse_args(serve_cmd.command, list(argv))


@pytest.mark.parametrize("argv, word", [
    (("--mode", "live", "--can-channel", "nocan-ecoheat-test"), "cannot open CAN bus"),
    (("--mode", "live", "--speedup", "2"), "real time"),
    (("--mode", "replay"), "needs --replay"),
    (("--replay", "/nonexistent.jsonl"), "not found"),
    (("--port", "70000"), "port"),
])
def test_serve_refuses_bad_options_with_a_clear_error(argv, word):
    with pytest.raises(CliError, match=word):
        serve_cmd.build(serve_args(*argv))


def test_listen_socket_caps_the_send_buffer_and_reports_a_busy_port():
    import socket

    s = serve_cmd.listen_socket("127.0.0.1", 0)
    try:
        port = s.getsockname()[1]
        # Linux doubles the requested size; autotuning (up to MBs) is off for accepted sockets
        assert s.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) <= 4 * serve_cmd.SNDBUF_BYTES
        with pytest.raises(CliError, match="in use"):
            serve_cmd.listen_socket("127.0.0.1", port)
    finally:
        s.close()


def test_unwritable_log_fails_the_run_with_a_reason(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    params = RunParams()
    stack, scen = make_stack(params)
    rt = Runtime(params=params, stack=stack, source=make_source(params, scenario=scen),
                 clock=FreeClock(), log_path=blocker / "sub" / "log.jsonl", max_ticks=3)
    rt.run()
    assert rt.state == "failed" and rt.error and rt.ticks == 0


def test_replay_can_write_a_rerun_recording(recorded, tmp_path):
    path, _, _ = recorded
    rrd = tmp_path / "replay.rrd"
    args = replay_args(str(path), "--rerun", str(rrd))
    assert replay_cmd.run(args) == 0
    assert rrd.stat().st_size > 1000
    bad = replay_args(str(path), "--rerun", str(tmp_path / "nodir" / "x.rrd"))
    with pytest.raises(CliError, match="--rerun"):
        replay_cmd.run(bad)


def test_session_writes_rerun_and_can_logs_next_to_the_tick_log(tmp_path):
    import time

    from ecoheat_server.broadcast import Broadcaster
    from ecoheat_server.can import replay_can_log
    from ecoheat_server.session import Session

    sess = Session(params=RunParams(can_sim=True), live=LiveSettings(speedup=50.0),
                   broadcaster=Broadcaster(), runs_dir=tmp_path, rerun=True)
    sess.start()
    while sess.runtime.ticks < 20:
        time.sleep(0.01)
    sess.stop()
    log_path = sess.runtime.log_path
    assert read_ticklog(log_path).complete
    assert sidecar(log_path, ".rrd").stat().st_size > 1000
    assert sess.runtime.stats()["sink_errors"] == {}
    # the bus log holds what the stack received: the same signals as the tick log
    ticks = read_ticklog(log_path).ticks
    bus = replay_can_log(sidecar(log_path, ".blf"))
    assert bus.error is None and len(bus.states) >= len(ticks) - 1
    last_bus = bus.states[len(ticks) - 1].state
    assert last_bus.speed_mps == pytest.approx(ticks[-1].input.vehicle.speed_mps, abs=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("heating", ["eco", "eco-predictive"])
def test_eco_heating_runs_in_the_loop_when_the_mpc_is_in_the_build(tmp_path, heating):
    rt, frames = sim_run(tmp_path / "eco.jsonl", ticks=300, heating=heating, ambient_c=-8.0)
    assert rt.state == "finished", rt.error
    modes = {f["hvac"]["mode"] for f in frames}
    assert modes <= {heating, "eco", "eco-predictive", "fallback"} and modes & {"eco", "eco-predictive"}
    assert rt.stats()["last_heating_solve_ms"] is not None
    assert replay_ticklog(read_ticklog(tmp_path / "eco.jsonl")).max_diff == 0.0
