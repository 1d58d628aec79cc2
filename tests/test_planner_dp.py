"""DP benchmark: never worse than the planner on the same windows and trip time; respects the
windows; closed-form free-road check."""

import numpy as np
import pytest

from ecoheat_core.experiments.dp import optimal_profile, profile_energy_j
from ecoheat_core.planner.ead import EadPlanner, PlannedIntersection
from ecoheat_core.planner.windows import green_windows
from ecoheat_core.types import SignalPlan
from tests.factories import spat, v2i_frame

V_LIM = 17.88


def _planner_trip(plan, pos_m, length_m, v0):
    """Open-loop planner profile with a 1 Hz receding replan (no traffic)."""
    pl = EadPlanner([PlannedIntersection(id="A", position_m=pos_m, plan=plan)],
                    speed_limit_mps=V_LIM, trip_end_m=length_m, use_queues=False)
    t, x, v = 0.0, 0.0, v0
    ts, vs = [0.0], [v0]
    while x < length_m and t < 600:
        ahead = [spat(t, plan, intersection_id="A", position_m=pos_m)] if x < pos_m else []
        pv = pl.plan(t, x, v, v2i_frame(t, ahead))
        assert pv.valid, pv.reason
        v_next = pv.v_mps[1]
        x += 0.5 * (v + v_next)
        v, t = v_next, t + 1.0
        ts.append(t)
        vs.append(v)
    return np.asarray(ts), np.asarray(vs)


@pytest.mark.slow
def test_dp_never_worse_than_planner_single_signal():
    plan = SignalPlan(cycle_s=90.0, green_s=40.0, yellow_s=3.0, offset_s=50.0)  # red until 50 s
    pos, length = 600.0, 1000.0
    t, v = _planner_trip(plan, pos, length, 15.0)
    wins = [(pos, [(w.start_s, w.end_s) for w in green_windows("A", pos, plan, 0.0, 600.0)])]
    dp = optimal_profile(length, 15.0, wins, float(t[-1]), ds_m=10.0)
    assert dp.feasible
    e_plan = profile_energy_j(t, v)
    assert dp.energy_j <= e_plan
    # the DP trace crosses the stop line inside a window
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dp.v_mps[1:] + dp.v_mps[:-1]))])
    t_cross = float(np.interp(pos, x, dp.t_s))
    assert any(a - 1.5 <= t_cross <= b + 1.5 for a, b in wins[0][1])
    assert dp.travel_time_s <= t[-1] + 1e-6


@pytest.mark.slow
def test_dp_free_road_uses_the_time_and_stays_in_limits():
    # No signals: the optimum covers the distance within the allowed time, within the limits.
    dp = optimal_profile(800.0, 10.0, [], 70.0, ds_m=10.0)
    assert dp.feasible and dp.travel_time_s <= 70.0 + 1e-6
    assert dp.v_mps.max() <= V_LIM + 1e-9 and dp.v_mps.min() >= 0.0
    # more time never costs more energy
    dp2 = optimal_profile(800.0, 10.0, [], 90.0, ds_m=10.0)
    assert dp2.energy_j <= dp.energy_j + 1e-6


def test_dp_infeasible_when_no_window_fits():
    wins = [(500.0, [(100.0, 110.0)])]
    dp = optimal_profile(800.0, 15.0, wins, 60.0, ds_m=20.0)
    assert not dp.feasible and dp.reason


def _glides_then_pulses(t, v, stop_lines):
    """Speed-ups that follow a slow-down with neither a stop line nor a standstill between:
    the pulse after a glide (an independent check of the drivable rule, on the 1 s trace)."""
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    a = np.diff(v) / np.diff(t)
    braked_at, bad = None, 0
    for k, ak in enumerate(a):
        if v[k] < 0.3 or (braked_at is not None and any(braked_at < s <= x[k + 1] for s in stop_lines)):
            braked_at = None
        if ak < -0.05:
            braked_at = x[k] if braked_at is None else braked_at
        elif ak > 0.05 and braked_at is not None:
            bad += 1
    return bad


@pytest.mark.slow
def test_drivable_optimum_has_no_pulse_and_glide():
    from ecoheat_core.experiments.dp import drivability, drivable_profile

    # A free road with time to spare: the unconstrained optimum pulses and glides.
    u = optimal_profile(1500.0, 0.0, [], 125.0, ds_m=20.0, dt_bin_s=1.0)
    d = drivable_profile(1500.0, 0.0, [], 125.0, dt_bin_s=1.0)
    assert u.feasible and d.feasible
    assert drivability(u.t_s, u.v_mps)["quick_reversals"] > 5
    assert drivability(d.t_s, d.v_mps)["quick_reversals"] == 0
    assert _glides_then_pulses(d.t_s, d.v_mps, []) == 0
    assert _glides_then_pulses(u.t_s, u.v_mps, []) > 5
    # the rule only removes trajectories: never cheaper, and on time
    assert d.energy_j >= u.energy_j - 1e-6 and d.travel_time_s <= 125.0 + 1e-6


@pytest.mark.slow
def test_drivable_optimum_keeps_windows_limits_and_speeds_up_only_past_a_stop_line():
    from ecoheat_core.experiments.dp import DrivableLimits, drivable_profile

    pos = 600.0
    wins = [(pos, [(40.0, 70.0), (130.0, 160.0)])]
    d = drivable_profile(1200.0, 0.0, wins, 110.0, dt_bin_s=1.0)
    assert d.feasible
    lim = DrivableLimits()
    a = np.diff(d.v_mps)  # 1 s samples of constant-acceleration stages
    assert d.v_mps.max() <= V_LIM + 1e-9 and d.v_mps.min() >= 0.0
    assert a.max() <= lim.a_max_mps2 + 1e-6 and a.min() >= -lim.b_max_mps2 - 1e-6
    x = np.concatenate([[0.0], np.cumsum(0.5 * (d.v_mps[1:] + d.v_mps[:-1]))])
    t_cross = float(np.interp(pos, x, d.t_s))
    assert any(a0 - 1.5 <= t_cross <= a1 + 1.5 for a0, a1 in wins[0][1])
    assert _glides_then_pulses(d.t_s, d.v_mps, [pos]) == 0


@pytest.mark.slow
def test_dp_benchmark_ends_as_fast_as_the_trip_it_bounds():
    # A trip that ends at speed (the corridor's do) is bounded by an optimum that ends at speed
    # too: braking to a stop at the end would leave no kinetic energy over and charge the
    # battery with it, a gain the trip itself never had.
    from ecoheat_core.experiments.trips import dp_optimum

    t = np.arange(0.0, 91.0)
    v = np.minimum(t * 1.5, 15.2)  # from rest, at 15.2 m/s at the end
    length = float(np.sum(0.5 * (v[1:] + v[:-1])))
    wins = [(600.0, [(0.0, 200.0)])]
    payload = {"t_s": t.tolist(), "v_mps": v.tolist(), "travel_time_s": float(t[-1]),
               "length_m": length, "v_lim_mps": V_LIM, "windows_truth": wins,
               "windows_signal": wins}
    for drivable in (True, False):
        dp, note = dp_optimum(payload, drivable=drivable)
        assert dp.feasible, note
        assert dp.v_mps[-1] >= 14.5  # the 1 s trace stops short of the end by < 1 s
        assert dp.travel_time_s <= t[-1] + 1e-6
    free = optimal_profile(length, 0.0, wins, float(t[-1]), ds_m=20.0, dt_bin_s=1.0)
    assert free.v_mps[-1] < 8.0  # left free, the optimum brakes at the end


# ------------------------------------------------------------------ the unconstrained benchmark
def _short_payload(length_m=600.0, t_trip_s=55.0, v_end=13.0, wins=None):
    """A trip payload (``trips.corridor_trip_payload``'s fields) of a short trip ending at speed."""
    t = np.arange(0.0, t_trip_s + 1.0)
    v = np.minimum(t * 1.0, v_end)
    wins = wins if wins is not None else [(0.6 * length_m, [(0.0, 1000.0)])]
    return {"t_s": t.tolist(), "v_mps": v.tolist(), "travel_time_s": float(t_trip_s),
            "length_m": float(length_m), "v_lim_mps": V_LIM, "windows_truth": wins,
            "windows_signal": wins}


def _judge(t, v):
    """A stand-in for the plant (MJ): the 1 s trace's quasi-static energy, plus 10 kJ for each
    quick speed reversal, which the person at the wheel cannot follow and the plant does not
    reward (driven through the plant, seed 1's unconstrained optimum of the DP needed 2.73 MJ
    against the drivable one's 2.55)."""
    from ecoheat_core.experiments.dp import drivability

    t, v = np.asarray(t, float), np.asarray(v, float)
    return profile_energy_j(t, v) * 1e-6 + 0.01 * drivability(t, v)["quick_reversals"]


def test_unconstrained_benchmark_is_never_worse_than_the_drivable_one():
    # The DP optimises in its own quasi-static model, which rewards the pulse-and-glide and the
    # dither between grid speeds; the plant does not. Judged by it, the unconstrained DP's
    # optimum is worse than the drivable one's although the drivable rule only removes
    # trajectories. The benchmark is the best of both, by the judge.
    from ecoheat_core.experiments.dp import drivability
    from ecoheat_core.experiments.trips import dp_optimum, unconstrained_benchmark

    pay = _short_payload()

    def judge(dp):
        return _judge(dp.t_s, dp.v_mps)

    unc, _ = dp_optimum(pay, drivable=False)
    drv, _ = dp_optimum(pay, drivable=True)
    assert unc.energy_j < drv.energy_j  # in the DP's own model the superset wins ...
    assert judge(unc) > judge(drv)  # ... judged otherwise it does not (the issue-30 paradox)
    best, note, cands = unconstrained_benchmark(pay, judge)
    assert judge(best) <= judge(drv)
    assert drivability(best.t_s, best.v_mps)["quick_reversals"] == 0  # it is the drivable trace
    assert note.endswith("plant-best: drivable DP")
    assert [c["name"] for c in cands if c["chosen"]] == ["drivable DP"]
    assert {c["name"]: c["e_eq_mj"] for c in cands} == \
        pytest.approx({"unconstrained DP": judge(unc), "drivable DP": judge(drv)})
    # judged by the DP's own model it keeps the pulse-and-glide: it takes the best, not a side
    best2, note2, _ = unconstrained_benchmark(pay, lambda dp: dp.energy_j)
    assert best2.energy_j == pytest.approx(unc.energy_j) and note2.endswith("unconstrained DP")
    assert drivability(best2.t_s, best2.v_mps)["quick_reversals"] > 0


def test_the_unconstrained_task_drives_the_best_candidate(monkeypatch):
    # The grid's unconstrained-optimum task drives a trajectory no worse than the drivable task's,
    # by the judge that scores its candidates (here ``_judge`` instead of a plant trip, so that
    # the test stays fast; on main the task drove the DP's pulse-and-glide regardless).
    from ecoheat_core.experiments import eco_driving as ed
    from ecoheat_core.experiments.tasks import TRIPS

    monkeypatch.setattr(type(TRIPS), "_plant_e_eq", lambda self, s, dp, d: _judge(dp.t_s, dp.v_mps),
                        raising=False)
    pay = _short_payload()
    tasks = {t.get("driving"): t for t in ed.grid(runs=1, seed=0).tasks()}
    e = {d: _judge(*(lambda p: (p.profile_t_s, p.profile_v_mps))(TRIPS.params(tasks[d], pay)[0]))
         for d in ("optimal", "optimal_unconstrained")}
    assert e["optimal_unconstrained"] <= e["optimal"]


def test_equal_time_optimum_keeps_the_normal_trips_time_end_speed_and_windows():
    # The drivable optimum at the human's arrival time: a task on the normal trip's payload (its
    # time, end speed and windows), not the eco trip's.
    from ecoheat_core.experiments import eco_driving as ed
    from ecoheat_core.experiments.tasks import TRIPS

    pos, wins = 600.0, [(600.0, [(40.0, 70.0), (130.0, 160.0)])]
    normal = _short_payload(length_m=1000.0, t_trip_s=85.0, v_end=14.2, wins=wins)
    task = next(t for t in ed.grid(runs=1, seed=0).tasks() if t.get("driving") == "optimal_equal_time")
    params, info = TRIPS.params(task, normal)
    dp = info["dp"]
    assert dp.feasible and dp.travel_time_s <= 85.0 + 1e-6
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dp.v_mps[1:] + dp.v_mps[:-1]) * np.diff(dp.t_s))])
    t_cross = float(np.interp(pos, x, dp.t_s))
    assert 40.0 - 1.5 <= t_cross <= 70.0 + 1.5  # the first green: the second is after 85 s
    # it ends at least as fast as the human (14.2 m/s, on the 0.5 m/s grid 14.0); the 1 s trace's
    # last sample is less than 1 s before the end, at most 2 m/s^2 x 1 s slower
    assert dp.v_mps[-1] >= 14.0 - 2.0
    assert params.profile_t_s == tuple(dp.t_s) and params.profile_v_mps == tuple(dp.v_mps)
    with pytest.raises(RuntimeError, match="normal trip"):
        TRIPS.params(task, {k: v for k, v in normal.items() if not k.startswith("windows")})


@pytest.mark.slow
def test_unconstrained_benchmark_on_a_recorded_eco_trip_in_the_plant():
    # Seed 1's eco trip (its payload as the eco-driving grid records it, windows after 1.25x its
    # time left out): driven through the plant, the unconstrained DP's optimum needed 2.73 MJ
    # against the drivable one's 2.55 (main at d9437d0). The benchmark is never worse.
    import json
    from pathlib import Path

    from ecoheat_core.experiments import eco_driving as ed
    from ecoheat_core.experiments.tasks import TRIPS
    from ecoheat_core.sweep.tasks import record_of, run_task

    pay = json.loads((Path(__file__).parent / "data" / "eco_payload_seed1.json").read_text())
    tasks = {t.get("driving"): t for t in ed.grid(runs=1, seed=1).tasks()}
    rows = {d: record_of(run_task(tasks[d], pay, trips=TRIPS, experiment=ed.EXPERIMENT)["row"])["row"]
            for d in ("optimal", "optimal_unconstrained")}
    unc, drv = rows["optimal_unconstrained"], rows["optimal"]
    assert unc["e_eq_mj"] <= drv["e_eq_mj"]
    cands = {c["name"]: c for c in unc.get("candidates", [])}
    # the DP's own unconstrained optimum is the worse one in the plant ...
    assert cands["unconstrained DP"]["e_eq_mj"] > drv["e_eq_mj"]
    # ... and the drivable candidate is the drivable row's own trip (the same E_eq)
    assert cands["drivable DP"]["e_eq_mj"] == pytest.approx(drv["e_eq_mj"], abs=1e-9)
    assert min(c["e_eq_mj"] for c in cands.values()) == pytest.approx(unc["e_eq_mj"], abs=1e-9)
