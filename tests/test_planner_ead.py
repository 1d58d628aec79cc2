"""EAD planner against independent answers: closed-form single-signal arrival, the four
strategies, limits, and the conservative fallback on bad V2I input."""

import math
import subprocess
import sys

import numpy as np
import pytest

from ecoheat_core.planner.ead import EadParams, EadPlanner, PlannedIntersection
from ecoheat_core.traffic.corridor import load_corridor
from ecoheat_core.types import SignalPlan, V2IFrame
from tests.factories import spat, v2i_frame

V_LIM = 17.88


def _planner(pos_m, plan, trip_end_m=None, **kw):
    return EadPlanner([PlannedIntersection(id="A", position_m=pos_m, plan=plan)],
                      speed_limit_mps=V_LIM, trip_end_m=trip_end_m or pos_m + 400.0,
                      use_queues=False, **kw)


def _frame(t, plan, pos_m, *, age_s=0.0, state=None, ttc=None):
    return v2i_frame(t, [spat(t, plan, intersection_id="A", position_m=pos_m, age_s=age_s,
                              state=state, time_to_change_s=ttc)])


def _arrival(preview, x0, pos_m):
    v = np.asarray(preview.v_mps)
    x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * preview.dt_s)])
    i = int(np.searchsorted(x, pos_m))
    # linear interpolation of the crossing time
    f = (pos_m - x[i - 1]) / max(x[i] - x[i - 1], 1e-9)
    return preview.t0_s + (i - 1 + f) * preview.dt_s, v, x


def test_single_signal_slow_down_matches_closed_form():
    # Red now; green starts at t = 45 s. From 500 m at 15 m/s the car would arrive in the red;
    # the best arrival is the green start plus the buffer, with one constant comfortable
    # deceleration to v_c then cruise: D = v_c T + (v0 - v_c)^2 / (2 b).
    plan = SignalPlan(cycle_s=100.0, green_s=30.0, yellow_s=3.0, offset_s=45.0)
    p = EadParams()
    pl = _planner(500.0, plan)
    pv = pl.plan(0.0, 0.0, 15.0, _frame(0.0, plan, 500.0))
    assert pv.valid and pv.strategy == "slow_down"
    T = 45.0 + p.buffer_s
    b, v0, D = p.decel_comf_mps2, 15.0, 500.0
    u = b * T - math.sqrt(b * b * T * T - 2 * b * (v0 * T - D))
    v_c = v0 - u
    t_arr, v, _ = _arrival(pv, 0.0, 500.0)
    assert t_arr == pytest.approx(T, abs=1.5)
    assert v[: int(T) - 2].min() == pytest.approx(v_c, abs=0.4)
    assert pv.intersections[0].window.start_s == pytest.approx(45.0)


def test_cruise_at_the_eco_speed_when_the_green_allows():
    # A long green: the advice cruises at the car's energy-best speed, not at the limit.
    plan = SignalPlan(cycle_s=120.0, green_s=80.0, yellow_s=4.0, offset_s=0.0)
    p = EadParams(eco_speed_mps=15.0)  # a cruise preference below the limit
    pv = _planner(400.0, plan, params=p).plan(10.0, 0.0, V_LIM, _frame(10.0, plan, 400.0))
    assert pv.valid and pv.strategy == "cruise"
    v = np.asarray(pv.v_mps)
    assert v[6:25] == pytest.approx(p.eco_speed_mps, abs=1e-6)
    assert np.all(np.diff(v[:6]) <= 1e-9)  # eased down to it, never sped up


def test_cruise_faster_when_only_that_makes_the_green():
    # The green ends at 28 s: at the eco speed the car would arrive at ~27 s, too close to the
    # end of the green for a driver who is not exact; cruising (near) the limit makes it with
    # the late margin to the window's end.
    plan = SignalPlan(cycle_s=100.0, green_s=28.0, yellow_s=3.0, offset_s=0.0)
    p = EadParams(eco_speed_mps=15.0)  # a cruise preference below the limit
    pl = _planner(400.0, plan, params=p)
    pv = pl.plan(0.0, 0.0, V_LIM, _frame(0.0, plan, 400.0))
    assert pv.valid and pv.strategy in ("cruise", "speed_up")
    t_arr, v, _ = _arrival(pv, 0.0, 400.0)
    assert 400.0 / p.eco_speed_mps > 28.0 + 1.0 - p.buffer_s - p.late_margin_s  # eco is too late
    assert t_arr <= 28.0 + 1.0 - p.buffer_s - p.late_margin_s + 0.5
    assert v[:10].min() > p.eco_speed_mps + 1.0


class _StubEstimator:
    """A queue estimator that forecasts a fixed standing queue at every green start, with a
    given uncertainty."""

    def __init__(self, queue_m, std_m):
        from ecoheat_core.planner.queue import QueueParams
        self.p, self.q, self.sd = QueueParams(), queue_m, std_m
        self.plan = None

    def update(self, frame):
        pass

    def current_queue_m(self, iid):
        return 0.0

    def advance_m(self, iid):
        return 120.0

    def predict(self, iid, n, kind="green", until_s=None):
        from ecoheat_core.types import QueueEstimate
        _, t_g, _ = self.plan.cycle_times(n)
        end = t_g + self.p.lost_time_s + self.q / self.p.jam_spacing_m / self.p.q_sat_vps
        return QueueEstimate(intersection_id=iid, t_s=0.0, queue_length_m=self.q,
                             discharge_end_s=end)

    def predict_std_m(self, iid, n, queue_m=None):
        return self.sd


def _queue_planner(plan, queue_m, std_m):
    est = _StubEstimator(queue_m, std_m)
    est.plan = plan
    return EadPlanner([PlannedIntersection(id="A", position_m=600.0, plan=plan)],
                      speed_limit_mps=V_LIM, trip_end_m=1000.0, estimator=est)


def test_a_doubtful_carried_over_queue_does_not_close_the_green():
    # Green 40-70 s. A forecast queue of 100 m discharges by ~73 s (blocks the green); with
    # +-40 m of uncertainty the optimistic queue (60 m) leaves it open: the green is kept (the
    # car does not plan a stop on a doubtful forecast), from the optimistic discharge on.
    plan = SignalPlan(cycle_s=100.0, green_s=30.0, yellow_s=3.0, offset_s=40.0)
    sure = _queue_planner(plan, 100.0, 0.0)
    doubt = _queue_planner(plan, 100.0, 40.0)
    f = _frame(0.0, plan, 600.0)
    assert sure.plan(0.0, 0.0, 12.0, f).intersections[0].strategy == "stop"
    ip = doubt.plan(0.0, 0.0, 12.0, f).intersections[0]
    assert ip.strategy != "stop" and 60.0 < ip.window.start_s < 70.0


def test_an_uncertain_queue_delays_the_planned_arrival():
    # Green 40-100 s, a 30 m queue: with uncertainty the window opens later (after the
    # pessimistic queue has gone), so the car does not run up to a discharging queue.
    plan = SignalPlan(cycle_s=120.0, green_s=60.0, yellow_s=3.0, offset_s=40.0)
    f = _frame(0.0, plan, 600.0)
    w0 = _queue_planner(plan, 30.0, 0.0).plan(0.0, 0.0, 12.0, f).intersections[0].window
    w1 = _queue_planner(plan, 30.0, 15.0).plan(0.0, 0.0, 12.0, f).intersections[0].window
    q = EadParams().queue_sigma * 15.0 / 7.3 / (1700.0 / 3600.0)
    assert w1.start_s == pytest.approx(w0.start_s + q, abs=0.05)


def test_speed_up_when_only_the_earliest_arrival_makes_the_green():
    # From 8 m/s, 300 m out: comfortable acceleration arrives at ~19.5 s, max acceleration at
    # ~18.1 s; the green ends at 18.8 s (window end = green end + 1 s of yellow - 1 s buffer).
    plan = SignalPlan(cycle_s=60.0, green_s=30.0, yellow_s=3.0, offset_s=(18.8 - 30.0) % 60.0)
    pl = _planner(300.0, plan)
    pv = pl.plan(0.0, 0.0, 8.0, _frame(0.0, plan, 300.0))
    assert pv.valid and pv.strategy == "speed_up"
    t_arr, v, _ = _arrival(pv, 0.0, 300.0)
    assert t_arr <= 18.8 + 0.5
    assert max(np.diff(v)) > EadParams().accel_comf_mps2 + 0.2  # it used more than comfort


def test_stop_when_no_window_is_reachable():
    plan = SignalPlan(cycle_s=100.0, green_s=30.0, yellow_s=3.0, offset_s=50.0)  # red until 50 s
    pv = _planner(60.0, plan).plan(0.0, 0.0, 15.0, _frame(0.0, plan, 60.0))
    assert pv.valid and pv.strategy == "stop"
    v = np.asarray(pv.v_mps)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))])
    assert v[40] == 0.0 and x[40] <= 60.0  # standing before the line during the red
    assert v[60] > 0.0  # and leaves once the green opens


def _check_limits(pv, p: EadParams):
    v = np.asarray(pv.v_mps)
    dt = pv.dt_s
    a = np.diff(v) / dt
    assert v.min() >= 0.0 and v.max() <= V_LIM + 1e-9
    assert a.max() <= p.accel_max_mps2 + 1e-6
    assert a.min() >= -p.decel_max_mps2 - 1e-6
    if a.size > 1:  # 1 s averages of a jerk-limited signal change by at most j * dt
        assert np.abs(np.diff(a)).max() / dt <= p.jerk_max_mps3 + 1e-6


def test_limits_never_exceeded_over_random_situations():
    rng = np.random.default_rng(12345)  # seed printed by the name: reproduce with it
    p = EadParams()
    for _ in range(150):
        plan = SignalPlan(cycle_s=float(rng.uniform(60, 150)), green_s=float(rng.uniform(15, 50)),
                          yellow_s=3.0, offset_s=float(rng.uniform(0, 150)))
        pos = float(rng.uniform(20, 800))
        v0 = float(rng.uniform(0, V_LIM))
        t = float(rng.uniform(0, 300))
        pl = _planner(pos, plan)
        pv = pl.plan(t, 0.0, v0, _frame(t, plan, pos))
        assert pv.horizon_s() >= 30.0
        # the first step starts from the measured speed; limits hold from there on
        _check_limits(pv, p)


@pytest.mark.parametrize("case", ["stale", "none", "contradict", "missing", "nan"])
def test_bad_spat_gives_flagged_conservative_stop(case):
    plan = SignalPlan(cycle_s=100.0, green_s=60.0, yellow_s=3.0, offset_s=0.0)
    pl = _planner(300.0, plan)
    t = 10.0  # plan says green for 50 s more
    frame = {"stale": _frame(t, plan, 300.0, age_s=3.0),
             "none": None,
             "contradict": _frame(t, plan, 300.0, state="red", ttc=20.0),
             "missing": V2IFrame(t_s=t),
             "nan": _frame(t, plan, 300.0, ttc=float("nan"))}[case]
    pv = pl.plan(t, 0.0, 15.0, frame)
    assert not pv.valid and pv.reason
    v = np.asarray(pv.v_mps)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]))])
    assert v[-1] == 0.0 and x[-1] <= 300.0  # prepared to stop at the next stop line
    _check_limits(pv, pl.p)


def test_phase_jump_is_flagged():
    # No plan known (neither in the map nor in the SPaT): only the countdown can be checked.
    pl = _planner(300.0, None)
    ok = v2i_frame(10.0, [spat(10.0, None, intersection_id="A", state="green",
                               time_to_change_s=50.0)])
    assert pl.plan(10.0, 0.0, 15.0, ok).valid
    # one second later the broadcast green suddenly has 20 s more
    bad = v2i_frame(11.0, [spat(11.0, None, intersection_id="A", state="green",
                                time_to_change_s=69.0)])
    pv = pl.plan(11.0, 15.0, 15.0, bad)
    assert not pv.valid and "jump" in pv.reason


def test_never_raises_on_garbage_state():
    plan = SignalPlan(cycle_s=100.0, green_s=60.0, yellow_s=3.0, offset_s=0.0)
    pl = _planner(300.0, plan)
    for x, v in ((float("nan"), 10.0), (0.0, float("inf")), (0.0, -5.0)):
        pv = pl.plan(10.0, x, v, _frame(10.0, plan, 300.0))
        assert not pv.valid and len(pv.v_mps) >= 1


def test_for_corridor_configures_the_planner_from_the_corridor():
    corr = load_corridor()
    inters = [PlannedIntersection(id=f"I{k}", position_m=it.position_m, plan=corr.signal_plan(k))
              for k, it in enumerate(corr.intersections)]
    p = EadParams(buffer_s=2.0)
    pl = EadPlanner.for_corridor(corr, inters, params=p, use_queues=False)
    assert pl.v_lim == corr.speed_limit_mps and pl.trip_end_m == corr.length_m
    assert pl.p is p and pl.use_queues is False
    assert [(i.id, i.position_m, i.plan) for i in pl.inters] == \
        [(i.id, i.position_m, i.plan) for i in inters]
    assert pl.estimator.p.lanes == corr.params.main_lanes
    assert pl.estimator.p.free_speed_mps == corr.speed_limit_mps
    assert EadPlanner.for_corridor(corr, inters).use_queues is True


def test_planner_does_not_depend_on_the_sumo_adapter():
    code = ("import sys, ecoheat_core.planner.ead, "
            "ecoheat_core.planner.windows; "
            "print(sorted(m for m in sys.modules if 'sumo' in m))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _two_frame(t, signals):
    return v2i_frame(t, [spat(t, plan, intersection_id=iid, position_m=pos)
                         for iid, pos, plan in signals])


def test_a_far_stop_waits_for_the_first_green_it_can_reach():
    # Greens at 40-70, 200-230, 360-390 s; the line 1500 m ahead. At the limit the car is there
    # after ~85 s (too late for the first green); it cannot be slower than half the limit that
    # far out, so it arrives by ~170 s and waits: the green it leaves in is the one at 200 s,
    # the first that starts after it can be at the line (not one a cycle later).
    plan = SignalPlan(cycle_s=160.0, green_s=30.0, yellow_s=3.0, offset_s=40.0)
    pv = _planner(1500.0, plan, trip_end_m=1900.0).plan(0.0, 0.0, 15.0, _frame(0.0, plan, 1500.0))
    ip = pv.intersections[0]
    assert pv.valid and ip.strategy == "stop"
    assert ip.window is not None and ip.window.start_s == pytest.approx(200.0, abs=1.0)


def test_it_hurries_for_one_green_and_cruises_at_the_eco_speed_after_it():
    # A (500 m) and C (3000 m) are green nearly all the time; B (1800 m) is green until 102 s,
    # then red until 210 s. At the limit from now the car is at B after ~101 s; at the eco speed
    # (15 m/s) to A and the limit after it, not before ~106 s. The cheapest plan drives at the
    # limit to B and then at the eco speed: no stop at B (a 100 s wait) and no limit cruise
    # after it.
    a = SignalPlan(cycle_s=100.0, green_s=95.0, yellow_s=3.0, offset_s=0.0)
    b = SignalPlan(cycle_s=200.0, green_s=92.0, yellow_s=3.0, offset_s=10.0)
    signals = (("A", 500.0, a), ("B", 1800.0, b), ("C", 3000.0, a))
    eco = EadParams(eco_speed_mps=15.0)  # a cruise preference below the limit
    pl = EadPlanner([PlannedIntersection(id=i, position_m=p, plan=s) for i, p, s in signals],
                    speed_limit_mps=V_LIM, trip_end_m=3400.0, use_queues=False, params=eco)
    pv = pl.plan(0.0, 0.0, 15.0, _two_frame(0.0, signals))
    assert pv.valid and pv.intersections[1].strategy != "stop"
    t_b, v, x = _arrival(pv, 0.0, 1800.0)
    assert t_b <= 103.0
    after = v[(x > 2100.0) & (x < 2900.0)]
    assert after.size and np.all(np.abs(after - eco.eco_speed_mps) < 0.3)


def test_a_glide_to_the_line_is_not_turned_into_a_speed_up_by_a_sooner_window():
    # Green 40-100 s, 600 m ahead at 15 m/s (the eco speed arrives at 40 s). A 60 m queue
    # opens the window ~20 s later: the car slows down to pass after it. A second later the
    # estimate says the queue has gone: a planner without memory would cruise again
    # (arriving at ~41 s), a speed-up after a slow-down before the line, the pulse the
    # drivable benchmark forbids (and the queue it slowed for may well still be there).
    plan = SignalPlan(cycle_s=120.0, green_s=60.0, yellow_s=3.0, offset_s=40.0)
    pl = _queue_planner(plan, 60.0, 0.0)
    pv0 = pl.plan(0.0, 0.0, 15.0, _frame(0.0, plan, 600.0))
    assert pv0.intersections[0].strategy == "slow_down"
    t0_arr, v0, _ = _arrival(pv0, 0.0, 600.0)
    assert t0_arr > 55.0
    x1, v1 = 0.5 * (v0[0] + v0[1]), float(v0[1])
    pl.estimator.q = 0.0  # the estimate clears
    pv1 = pl.plan(1.0, x1, v1, _frame(1.0, plan, 600.0))
    t1_arr, v, x = _arrival(pv1, x1, 600.0)
    assert pv1.intersections[0].strategy == "slow_down"
    assert t1_arr >= t0_arr - 1.0
    assert v[x < 600.0].max() <= v1 + 0.05  # no speed-up before the line
    # the same state and estimate, no glide before: the planner cruises (the memory decides)
    fresh = _queue_planner(plan, 0.0, 0.0)
    t_f, vf, xf = _arrival(fresh.plan(1.0, x1, v1, _frame(1.0, plan, 600.0)), x1, 600.0)
    assert t_f < t0_arr - 10.0 and vf[xf < 600.0].max() > v1 + 0.5
