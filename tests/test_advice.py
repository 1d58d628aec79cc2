"""The driver's one instruction (ecoheat_server.advice): plan_instruction against hand-computed
plans, the 2 s hold of InstructionFilter (a stop included), and a whole simulated drive whose
every frame's instruction agrees with that frame's preview's next 10 s, read off the preview
here (not by plan_instruction), allowing the 2 s hold."""

from __future__ import annotations

import math

import pytest

from ecoheat_server.advice import (BAND_MPS, HOLD_S, LOOKAHEAD_S, STOPPED_MPS, Instruction,
                                   InstructionFilter, plan_instruction)


def plan(vs, t0=0.0):
    return [(t0 + i, float(v)) for i, v in enumerate(vs)]


def test_brake_to_zero_is_stop_with_the_integrated_distance():
    # 10 m/s falling 2 m/s per second: standstill at t = 5 s; area = 1/2 * 10 m/s * 5 s = 25 m
    ins = plan_instruction(0.0, 10.0, plan([10, 8, 6, 4, 2, 0] + [0] * 10))
    assert ins.kind == "stop"
    assert ins.distance_m == pytest.approx(25.0, abs=1e-9)
    assert ins.as_dict() == {"kind": "stop", "target_mps": None, "distance_m": 25.0}


def test_stop_distance_with_a_cruise_before_the_brake():
    # 12 m/s held 3 s (36 m), then 12 -> 0 over 4 s (1/2 * 12 * 4 = 24 m): 60 m, at t0 = 100 s
    ins = plan_instruction(100.0, 12.0, plan([12, 12, 12, 12, 9, 6, 3, 0, 0, 0, 0, 0], t0=100.0))
    assert ins.kind == "stop" and ins.distance_m == pytest.approx(60.0)


def test_stop_beyond_ten_seconds_is_not_a_stop():
    # the standstill at t = 14 s lies outside the 10 s look-ahead: 14 - 0.? -> slow down to v(10)
    vs = [14 - i for i in range(15)] + [0] * 5  # v(10) = 4 m/s
    ins = plan_instruction(0.0, 14.0, plan(vs))
    assert ins.kind == "slow_down" and ins.target_mps == pytest.approx(4.0)


def test_ramp_up_is_speed_up_to_the_ten_second_value():
    # 8 m/s + 1 m/s per second: the plan's speed at +10 s is 18 m/s
    ins = plan_instruction(50.0, 8.0, plan([8 + i for i in range(31)], t0=50.0))
    assert ins == Instruction("speed_up", target_mps=18.0)


def test_launch_from_rest_is_speed_up():
    ins = plan_instruction(0.0, 0.0, plan([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]))
    assert ins.kind == "speed_up" and ins.target_mps == pytest.approx(10.0)


def test_flat_is_hold_at_the_advised_speed():
    ins = plan_instruction(0.0, 15.3, plan([15.0] * 31))
    assert ins == Instruction("hold", target_mps=15.0)
    # inside the band (0.9 m/s) a small difference is still "hold", not "slow down"
    assert plan_instruction(0.0, 9.4, plan([8.9] * 31)).kind == "hold"  # 21 mph advised, ~20 driven


def test_slow_down_names_its_target():
    ins = plan_instruction(0.0, 20.0, plan([20 - i for i in range(31)]))
    assert ins == Instruction("slow_down", target_mps=10.0)


def test_standing_with_the_plan_at_rest_is_wait_and_no_plan_is_none():
    assert plan_instruction(0.0, 0.0, plan([0.0] * 31)).kind == "wait"
    assert plan_instruction(0.0, 10.0, plan([10.0] * 31), valid=False).kind == "none"
    assert plan_instruction(0.0, 10.0, plan([10.0])).kind == "none"
    assert plan_instruction(0.0, math.nan, plan([10.0] * 31)).kind == "none"
    assert plan_instruction(0.0, 10.0, [(0.0, None), (1.0, None)]).kind == "none"


def test_filter_shows_a_new_kind_only_after_two_seconds():
    f = InstructionFilter()
    hold = Instruction("hold", target_mps=10.0)
    up = Instruction("speed_up", target_mps=15.0)
    assert f.update(0.0, hold) == hold
    # speed_up asked from t = 1.0: still "hold" until t = 3.0
    for t in (1.0, 1.5, 2.0, 2.9):
        assert f.update(t, up).kind == "hold", t
    assert f.update(1.0 + HOLD_S, up) == up
    # a break resets the candidate's clock
    down = Instruction("slow_down", target_mps=5.0)
    assert f.update(4.0, down).kind == "speed_up"
    assert f.update(5.0, up).kind == "speed_up"  # back to the shown kind: candidate dropped
    assert f.update(5.5, down).kind == "speed_up"
    assert f.update(7.0, down).kind == "speed_up"  # 1.5 s since 5.5
    assert f.update(7.5, down) == down
    # the shown kind's numbers follow the plan
    assert f.update(7.6, Instruction("slow_down", target_mps=4.0)).target_mps == 4.0


def test_filter_holds_a_stop_two_seconds_like_any_kind_and_resets():
    f = InstructionFilter()
    hold = Instruction("hold", target_mps=10.0)
    stop = Instruction("stop", distance_m=40.0)
    f.update(0.0, hold)
    for k in range(1, 20):  # 10 Hz: the stop asked from t = 0.1 s, not shown before t = 2.1 s
        assert f.update(0.1 * k, stop) == hold, 0.1 * k
    assert f.update(0.1 + HOLD_S, Instruction("stop", distance_m=20.0)) == \
        Instruction("stop", distance_m=20.0)
    f.reset()
    assert f.shown is None
    assert f.update(0.0, Instruction("wait")).kind == "wait"


def test_a_stop_blip_in_the_plan_never_shows():
    """A replan's one-tick stop (the issue's "prepare to stop" for 1 s while the car crossed a
    green), and stops of up to 1.9 s, never reach the driver."""
    for blip_ticks in (1, 5, 10, 19):
        f = InstructionFilter()
        shown = []
        for k in range(100):  # 10 s at 10 Hz, the stop from tick 30
            t = round(0.1 * k, 1)
            planned = Instruction("stop", distance_m=30.0) if 30 <= k < 30 + blip_ticks else \
                Instruction("hold", target_mps=12.0)
            shown.append(f.update(t, planned).kind)
        assert set(shown) == {"hold"}, (blip_ticks, shown)


# ---------------------------------------------------------------- a whole drive
class _Frames:
    """A TickLoop sink building every tick's frame with one InstructionFilter for the run."""

    def __init__(self):
        from ecoheat_server.runtime import build_frame

        self.build = build_frame
        self.frames, self.seq, self.filter = [], 0, InstructionFilter()

    def tick(self, k, inp, out, extra):
        self.seq += 1
        self.frames.append(self.build(seq=self.seq, mode="sim", inp=inp, out=out, extra=extra,
                                      tick_unix_s=0.0, instruction_filter=self.filter))

    def close(self, reason):
        pass


@pytest.fixture(scope="module")
def drive_frames():
    """Every frame of a whole simulated corridor drive (eco driving, seed 2: it slows down and
    stands at a red light, at I1 and I4)."""
    from ecoheat_core.loop.params import RunParams
    from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack

    params = RunParams(scenario="corridor", driving="eco", heating="constant", ambient_c=-5.0,
                       seed=2)
    stack, scen = make_stack(params)
    sink = _Frames()
    TickLoop(params=params, stack=stack, source=make_sim_source(params, scen), sinks=(sink,)).run()
    return sink.frames


def preview_asks(f) -> dict:
    """What the frame's preview asks for in its next 10 s, read off its points (1 s apart, the
    first at now; straight lines between them): the kind, and the target (the preview's speed
    at +10 s; the advised speed for a hold) or the distance to the standstill (the area under
    the preview up to where it first falls to rest, found on the line through the two points
    around it)."""
    pts = [(p["t_s"] - f["t_s"], p["v_mps"]) for p in f["preview"]]
    v_now = f["speed_mps"]
    if not f["preview_valid"] or v_now is None or len(pts) <= LOOKAHEAD_S:
        return {"kind": "none"}
    assert all(abs(dt - i) < 1e-6 for i, (dt, _) in enumerate(pts)), pts[:12]
    vs = [v for _, v in pts[:int(LOOKAHEAD_S) + 1]]
    v10 = vs[-1]
    moving = v_now > STOPPED_MPS or vs[0] > STOPPED_MPS
    if moving:
        area = 0.0
        for i in range(len(vs) - 1):
            a, b = vs[i], vs[i + 1]
            if b <= STOPPED_MPS:  # rests inside this second: at the crossing of STOPPED_MPS
                x = (a - STOPPED_MPS) / (a - b) if a > b else 0.0
                return {"kind": "stop", "distance_m": area + x * (a + STOPPED_MPS) / 2}
            area += (a + b) / 2
        if v10 > v_now + BAND_MPS:
            return {"kind": "speed_up", "target_mps": v10}
        if v10 < v_now - BAND_MPS:
            return {"kind": "slow_down", "target_mps": v10}
        return {"kind": "hold", "target_mps": f["advised_mps"]}
    return {"kind": "wait"} if v10 <= STOPPED_MPS else {"kind": "speed_up", "target_mps": v10}


@pytest.mark.slow
def test_every_frame_instruction_agrees_with_the_preview_next_ten_seconds(drive_frames):
    frames = drive_frames
    assert frames[-1]["t_s"] > 300 and len(frames) > 3000  # the whole drive, not its start
    streak_kind, streak_since, shown_prev = None, None, None
    kinds_seen, lag_max, changes = set(), 0.0, 0
    for f in frames:
        want = preview_asks(f)
        if want["kind"] != streak_kind:
            streak_kind, streak_since = want["kind"], f["t_s"]
        shown = f["instruction"]
        assert set(shown) == {"kind", "target_mps", "distance_m"}
        kinds_seen.add(shown["kind"])
        where = (f["t_s"], shown, want)
        if shown_prev is not None and shown["kind"] != shown_prev:  # a change, a stop included,
            changes += 1  # only once the preview has asked for the new kind for 2 s
            assert f["t_s"] - streak_since >= HOLD_S - 1e-6, (where, streak_since)
        if shown["kind"] == want["kind"]:  # the numbers follow the preview
            if "target_mps" in want:
                assert shown["target_mps"] == pytest.approx(want["target_mps"], abs=0.011), where
            if "distance_m" in want:
                # the 0.5 s integration step of the product may stop up to half a second late
                assert shown["distance_m"] == pytest.approx(want["distance_m"], abs=0.2), where
        else:  # the preview's new kind has not yet held 2 s (a stop included): the previous stays
            lag = f["t_s"] - streak_since
            assert lag < HOLD_S - 1e-6, (where, streak_since)
            assert shown["kind"] == shown_prev, (where, shown_prev)
            lag_max = max(lag_max, lag)
        shown_prev = shown["kind"]
    assert {"slow_down", "stop", "speed_up", "hold"} <= kinds_seen, kinds_seen
    assert lag_max > 0.5 and changes > 10, (lag_max, changes)  # the hold was exercised
