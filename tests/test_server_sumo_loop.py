"""The corridor sim with SUMO in the loop (ecoheat_server.corridor_source): background traffic,
the ego in SUMO following the advice, the Prius plant following the SUMO ego, V2I from SUMO.
Real SUMO (libsumo), seeded; a whole trip is ~3 s of wall time."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ecoheat_core.loop import corridor as cs
from ecoheat_core.loop.corridor import CorridorSource
from ecoheat_server.can.source import CanSimSource
from ecoheat_server.runtime import FreeClock, Runtime, make_source, make_stack
from ecoheat_server.sources import LiveSettings, RunParams

pytestmark = pytest.mark.slow  # SUMO / browser runs: `make test-fast` skips them


class Recorder:
    """Sink keeping every tick's input and output; optionally runs ``hook(k)`` on each tick."""

    def __init__(self, hook=None):
        self.inputs, self.outputs, self.hook = [], [], hook

    def tick(self, k, inp, out, extra):
        self.inputs.append(inp)
        self.outputs.append(out)
        if self.hook is not None:
            self.hook(k)

    def close(self, reason):
        pass


def build(driving="eco", seed=0, hook=None, max_ticks=None, **kw):
    params = RunParams(scenario="corridor", driving=driving, seed=seed, **kw)
    stack, scen = make_stack(params)
    src = make_source(params, scenario=scen)
    rec = Recorder(hook)
    rt = Runtime(params=params, stack=stack, source=src, clock=FreeClock(), log_path=None,
                 sinks=(rec,), max_ticks=max_ticks)
    return rt, stack, scen, src, rec


@pytest.fixture(scope="module")
def ead():
    rt, stack, scen, src, rec = build("eco", seed=0)
    est = stack.preview_source.planner.estimator
    queues = []
    rec.hook = lambda k: queues.append(max(est.current_queue_m(s.id) for s in scen.signals))
    rt.run()
    return rt, stack, scen, src, rec, queues


def test_ead_trip_with_traffic_arrives(ead):
    rt, _, scen, src, rec, _ = ead
    assert rt.state == "finished" and rt.error is None
    assert src.arrived  # SUMO took the ego off at the corridor's end
    assert rec.inputs[-1].vehicle.position_m > scen.end_position_m - 30.0
    assert all(o.valid for o in rec.outputs)
    assert not cs._SUMO_LOCK.locked()  # SUMO closed at the end of the run


def test_sumo_v2i_reaches_the_queue_aware_planner(ead):
    _, stack, scen, _, rec, queues = ead
    full = [i.v2i for i in rec.inputs if i.v2i is not None and i.v2i.detectors]
    assert len(full) == pytest.approx(rec.inputs[-1].t_s, abs=2)  # one frame a second
    assert all(i.v2i.t_s == i.t_s for i in rec.inputs if i.v2i and i.v2i.detectors)  # on time
    assert np.mean([len(f.bsms) > 0 for f in full]) > 0.9  # connected background traffic
    assert sum(e.count for f in full for e in f.detectors) > 500  # cars over the loops
    assert {s.intersection_id for s in full[0].spat} == {s.id for s in scen.signals}
    est = stack.preview_source.planner.estimator
    # the estimator matched connected cars with loop counts: both kinds of message arrived
    p_hat = est.penetration_estimate(scen.signals[0].id)
    assert 0.05 < p_hat < 0.8
    assert max(queues) > 15.0  # it saw real queues (none without traffic in the loop)
    strategies = {o.preview.strategy for o in rec.outputs}
    assert strategies & {"cruise", "slow_down", "speed_up", "stop"} and "none" not in strategies


def _state_at(inp, sig_id):
    s = next(s for s in inp.v2i.spat if s.intersection_id == sig_id)
    return s.state, s.time_to_change_s - (inp.t_s - s.t_s)


def test_car_never_passes_a_stop_line_on_red(ead):
    _, _, scen, _, rec, _ = ead
    x = np.array([i.vehicle.position_m for i in rec.inputs])
    for sig in scen.signals:
        j = int(np.argmax(x >= sig.position_m))
        assert x[j] >= sig.position_m, f"{sig.id} never reached"
        state, _ = _state_at(rec.inputs[j], sig.id)  # SUMO's signal as broadcast
        assert state != "red", (sig.id, rec.inputs[j].t_s)


def test_plant_stays_with_the_sumo_car(ead):
    _, _, _, src, rec, _ = ead
    d = np.abs(src.drift_m)
    assert len(d) > 500
    assert np.percentile(d, 50) < 2.0 and d.max() < 10.0, (np.percentile(d, 50), d.max())


def test_baseline_is_sumo_human_driving_with_no_advice():
    rt, _, _, src, rec = build("normal", seed=1, max_ticks=600)
    rt.run()
    assert rt.state == "finished" and rt.error is None
    assert not cs._SUMO_LOCK.locked()
    assert {o.preview.strategy for o in rec.outputs} == {"none"}
    assert all(o.valid for o in rec.outputs)
    for inp, out in zip(rec.inputs[::10], rec.outputs[::10]):  # plan ticks: speed held
        assert out.preview.v_mps == pytest.approx([inp.vehicle.speed_mps] * len(out.preview.v_mps))
    v = np.array([i.vehicle.speed_mps for i in rec.inputs])
    assert v.max() > 10.0 and rec.inputs[-1].vehicle.position_m > 300.0  # driving the corridor
    assert any(i.v2i is not None and i.v2i.bsms for i in rec.inputs)


def _wait(pred, timeout_s=60.0):
    t_end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < t_end, "timed out"
        time.sleep(0.02)


def test_stop_and_start_twice_in_one_process():
    """As POST /api/session stop/start does: each run in its own thread, SUMO closed at stop
    and started fresh (same seed -> the same traffic) by the next run."""
    seen = []
    for _ in range(3):
        rt, _, _, _, rec = build("eco", seed=3)
        rt.start()
        _wait(lambda: rt.ticks > 40 or not rt.alive)
        rt.stop()
        assert not rt.alive and rt.state == "stopped" and rt.error is None
        assert not cs._SUMO_LOCK.locked()
        inp = rec.inputs[40]
        seen.append((inp.vehicle.position_m, inp.vehicle.speed_mps,
                     tuple(b.position_m for b in rec.inputs[30].v2i.bsms)))
    assert seen[0] == seen[1] == seen[2]


def test_a_second_sumo_run_is_refused_clearly_while_one_runs():
    rt_a, _, _, src_a, _ = build("eco", seed=0)
    src_a.read(0, 0.0, None)  # SUMO runs for A
    try:
        rt_b, *_ = build("normal", seed=0)
        rt_b.run()
        assert rt_b.state == "failed" and "another SUMO simulation" in rt_b.error
    finally:
        src_a.close(0.0)
    assert not cs._SUMO_LOCK.locked()


def test_sumo_dying_ends_the_run_flagged_and_the_next_run_works():
    import libsumo

    def kill(k):
        if k == 50:
            libsumo.close()  # SUMO goes away under the source

    rt, *_ = build("eco", seed=0, hook=kill)
    rt.run()
    assert rt.state == "failed" and "SUMO failed" in rt.error, rt.error
    assert not cs._SUMO_LOCK.locked()
    rt2, *_, rec2 = build("eco", seed=0, max_ticks=30)
    rt2.run()
    assert rt2.state == "finished" and len(rec2.inputs) == 30


def test_can_sim_passes_the_corridor_car_through_the_can_codec():
    rt, _, _, src, rec = build("eco", seed=0, can_sim=True, max_ticks=150)
    rt.run()
    assert rt.state == "finished" and rt.error is None
    assert isinstance(src, CanSimSource) and isinstance(src.inner, CorridorSource)
    assert all(i.vehicle.valid for i in rec.inputs[5:])
    assert max(i.vehicle.speed_mps for i in rec.inputs) > 5.0  # decoded: the car drives
    assert rec.inputs[-1].vehicle.position_m > 50.0
    assert rec.inputs[-1].vehicle.speed_mps == pytest.approx(src.inner.plant.v_mps, abs=0.1)  # CAN lsb
    assert src.truth().extra["can"]["state_frames"]["fed"] >= 150  # every tick went over the bus


def test_session_stop_start_reset_runs_sumo_afresh_each_time(tmp_path):
    """The server's session (what POST /api/session start/stop/reset calls)."""
    from ecoheat_server.broadcast import Broadcaster
    from ecoheat_server.session import Session

    sess = Session(params=RunParams(scenario="corridor", driving="eco", seed=0),
                   live=LiveSettings(speedup=20.0), broadcaster=Broadcaster(), runs_dir=tmp_path)
    for action in ("start", "stop", "start", "reset", "stop"):
        if action == "stop":
            st = sess.stop()["run"]
            assert st["state"] == "stopped" and st["error"] is None, st
            assert not cs._SUMO_LOCK.locked()
            continue
        (sess.start if action == "start" else sess.reset)(driving="normal"
                                                          if action == "reset" else "eco")
        _wait(lambda: sess.runtime.ticks > 30 or not sess.runtime.alive)
        st = sess.status()["run"]
        assert st["state"] == "running" and st["error"] is None, st
        assert cs._SUMO_LOCK.locked()  # this run holds SUMO
    assert sess.params.driving == "normal"
