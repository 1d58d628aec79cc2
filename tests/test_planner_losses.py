"""The planner's known losses (issue 30, items 3 and 4) on hand-built scenarios, against answers
worked out by hand: the measured discharge wave (a car standing d m back moves off 1.2 s +
d / 4.69 m/s after the green start, docs/eco-driving.md), saturation flow (1700 veh/h per lane,
2 s lost time, 7.3 m per queued car), and the person's identified limits (the ADVICE preset)."""

import math
from dataclasses import dataclass

import numpy as np
import pytest

from ecoheat_core.planner.ead import EadParams, EadPlanner, PlannedIntersection
from ecoheat_core.planner.queue import QueueParams, ShockwaveQueueEstimator
from ecoheat_core.types import DetectorEvent, QueueEstimate, SignalPlan
from ecoheat_core.vehicle.driver import ADVICE
from tests.factories import spat, v2i_frame

V_LIM = 17.88
WAVE_START_S, WAVE_MPS = 1.2, 4.69  # measured on SUMO's cars (docs/eco-driving.md)
Q_SAT_VPS, LOST_S, SPACING_M = 1700.0 / 3600.0, 2.0, 7.3
REACTION_S = 0.7  # the person's launch reaction (M. Green 2000; DriverParams)


def test_the_planners_person_is_the_identified_advice_follower():
    # The planner may not import the plant's driver: its copy of the person's limits must be
    # the ADVICE preset's, or the plan asks for what the person cannot do.
    p = EadParams()
    assert p.launch_reaction_s == ADVICE.launch_reaction_s
    assert p.person_accel_max_mps2 == ADVICE.accel_max_mps2
    assert p.person_decel_max_mps2 == ADVICE.decel_max_mps2
    assert p.person_lag_s == ADVICE.pedal_time_constant_s
    assert p.accel_max_mps2 <= ADVICE.accel_max_mps2 and p.decel_max_mps2 <= ADVICE.decel_max_mps2


def _planner(plan, pos_m=500.0, estimator=None):
    return EadPlanner([PlannedIntersection(id="A", position_m=pos_m, plan=plan)],
                      speed_limit_mps=V_LIM, trip_end_m=pos_m + 400.0, estimator=estimator)


def _frame(t, plan, pos_m=500.0):
    return v2i_frame(t, [spat(t, plan, intersection_id="A", position_m=pos_m)])


class _QueueStub:
    """A 50 m standing queue now and at every green start (no uncertainty)."""

    def __init__(self, plan, queue_m=50.0):
        self.p, self.plan, self.q = QueueParams(), plan, queue_m

    def update(self, frame):
        pass

    def current_queue_m(self, iid):
        return self.q

    def advance_m(self, iid):
        return 120.0

    def predict(self, iid, n, kind="green", until_s=None):
        _, t_g, _ = self.plan.cycle_times(n)
        end = t_g + LOST_S + self.q / SPACING_M / Q_SAT_VPS
        return QueueEstimate(intersection_id=iid, t_s=0.0, queue_length_m=self.q,
                             discharge_end_s=end)

    def predict_std_m(self, iid, n, queue_m=None):
        return 0.0

    def current_cycle(self, iid):
        return 0


def test_a_car_standing_in_a_queue_moves_when_the_discharge_wave_reaches_it():
    # Red until 20 s; the car stands 47 m short of the line, at the estimated queue's tail: the
    # preview flags the wait at once. The advice has it creep up and it does not move: after
    # 3 s a car ahead holds it. The wave reaches the car in front of it (one 7.3 m spacing
    # nearer) at 20 + 1.2 + 39.7 / 4.69 = 29.7 s: until then the plan stands (the line moves
    # the person's reaction sooner), and the screen's instruction is "wait", not "speed up".
    from ecoheat_server.advice import plan_instruction

    plan = SignalPlan(cycle_s=100.0, green_s=40.0, yellow_s=4.0, offset_s=20.0)
    t_move = 20.0 + WAVE_START_S + (47.0 - SPACING_M) / WAVE_MPS
    pl = _planner(plan, estimator=_QueueStub(plan))  # a 50 m queue estimated
    for t in (-4.0, -3.0, -2.0, -1.0):
        pv = pl.plan(t, 453.0, 0.0, _frame(t, plan))
        assert pv.queue_wait and pv.move_off_s == pytest.approx(t_move, abs=0.05)
    for t in (0.0, 10.0, 24.0):
        pv = pl.plan(t, 453.0, 0.0, _frame(t, plan))
        assert pv.valid and pv.queue_wait
        assert pv.move_off_s == pytest.approx(t_move, abs=0.05)
        ts = pv.t0_s + pv.dt_s * np.arange(len(pv.v_mps))
        v = np.asarray(pv.v_mps)
        assert np.all(v[ts <= t_move - REACTION_S - 0.5] < 0.05)
        assert v[ts >= t_move + 2.0][0] > 0.5
        ins = plan_instruction(t, 0.0, list(zip(ts, v)))
        assert ins.kind == ("wait" if t_move - REACTION_S - t > 10.0 else "speed_up")


def test_a_car_the_green_does_not_serve_is_not_held_for_it():
    # A 20 s green serves (20 - 2) s x 1700/h = 8.5 cars per lane, 62 m of queue: a car 47 m
    # back passes in it (held until the wave reaches the car in front), one 100 m back does not
    # (it waits for the next green and creeps up meanwhile: no hold on a wave that would strand
    # it at the green's end).
    plan = SignalPlan(cycle_s=100.0, green_s=20.0, yellow_s=4.0, offset_s=20.0)
    served_m = (20.0 - LOST_S) * Q_SAT_VPS * SPACING_M
    assert 47.0 < served_m < 100.0
    near = _planner(plan, estimator=_QueueStub(plan, 120.0)).plan(0.0, 453.0, 0.0,
                                                                  _frame(0.0, plan))
    far = _planner(plan, estimator=_QueueStub(plan, 120.0)).plan(0.0, 400.0, 0.0,
                                                                 _frame(0.0, plan))
    assert near.queue_wait and near.move_off_s == pytest.approx(
        20.0 + WAVE_START_S + (47.0 - SPACING_M) / WAVE_MPS, abs=0.05)
    assert not far.queue_wait and far.move_off_s is None


@pytest.mark.parametrize("x_m,v_mps", [(497.0, 0.0), (453.0, 4.0), (0.0, 0.0)])
def test_no_queue_wait_at_the_line_when_moving_or_far_from_the_signal(x_m, v_mps):
    # First at the line (3 m short), rolling at 4 m/s, or standing 500 m away: nothing to
    # wait for behind.
    plan = SignalPlan(cycle_s=100.0, green_s=40.0, yellow_s=4.0, offset_s=20.0)
    pv = _planner(plan, estimator=_QueueStub(plan)).plan(0.0, x_m, v_mps, _frame(0.0, plan))
    assert pv.valid and not pv.queue_wait and pv.move_off_s is None


def test_a_car_standing_where_no_queue_is_estimated_waits_for_none():
    # The trip's start, 150 m before the line: no queue estimated (the real estimator, no
    # data), so the car is not told to wait for a discharge wave; with a queue estimated to
    # reach it (145 m: within a jam spacing of it), it is, and it may move when the wave
    # reaches the car in front of the estimated tail 5 m ahead of it.
    plan = SignalPlan(cycle_s=100.0, green_s=60.0, yellow_s=4.0, offset_s=20.0)
    assert not _planner(plan).plan(0.0, 350.0, 0.0, _frame(0.0, plan)).queue_wait
    pv = _planner(plan, estimator=_QueueStub(plan, 145.0)).plan(0.0, 350.0, 0.0,
                                                                _frame(0.0, plan))
    assert pv.queue_wait and pv.move_off_s == pytest.approx(
        20.0 + WAVE_START_S + (145.0 - SPACING_M) / WAVE_MPS, abs=0.05)
    # a queue estimated at 100 m does not reach a car 150 m back: it creeps up to it first
    far = _planner(plan, estimator=_QueueStub(plan, 100.0)).plan(0.0, 350.0, 0.0,
                                                                 _frame(0.0, plan))
    assert not far.queue_wait


def test_a_car_held_where_it_stands_while_advised_to_move_is_in_a_queue():
    # No queue estimated (the estimate missed it), but the car stands 150 m short of the line
    # while the advice has it moving: after 3 s of that a car ahead holds it, and it waits for
    # the wave to reach the car in front of it, 7.3 m nearer, at the soonest the estimate's
    # uncertainty allows: with no probe seen (p = 0) one standard deviation of N = 150 / 7.3
    # cars is 7.3 sqrt(N + 1) m (docs/eco-driving.md, predict_std_m).
    plan = SignalPlan(cycle_s=100.0, green_s=60.0, yellow_s=4.0, offset_s=20.0)
    pl = _planner(plan)
    pl.plan(-1.0, 340.0, 6.0, _frame(-1.0, plan))
    waits = [pl.plan(float(t), 350.0, 0.0, _frame(float(t), plan)).queue_wait
             for t in range(0, 6)]
    assert waits[:2] == [False, False] and all(waits[3:])
    pv = pl.plan(6.0, 350.0, 0.0, _frame(6.0, plan))
    sd = SPACING_M * math.sqrt(150.0 / SPACING_M + 1.0)
    assert pv.move_off_s == pytest.approx(
        20.0 + WAVE_START_S + (150.0 - sd - SPACING_M) / WAVE_MPS, abs=0.05)


def test_the_approach_to_a_queue_does_not_leave_its_tail_before_the_wave_reaches_it():
    # Red until 60 s, a 50 m queue at the 600 m line, the car at 12 m/s from 0 m. The wave
    # reaches the last queued car (one spacing in front of the tail at 550 m) at 60 + 1.2 +
    # 42.7 / 4.69 = 70.3 s, so the planned car stays behind it until the person's reaction
    # before that (it used to leave Q / 5 m/s before the window, ~8.5 s after the green start:
    # into the standing cars).
    plan = SignalPlan(cycle_s=100.0, green_s=30.0, yellow_s=3.0, offset_s=60.0)
    pl = _planner(plan, pos_m=600.0, estimator=_QueueStub(plan))
    pv = pl.plan(0.0, 0.0, 12.0, _frame(0.0, plan, 600.0))
    assert pv.valid and pv.intersections[0].strategy == "stop" and not pv.queue_wait
    v = np.asarray(pv.v_mps)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * pv.dt_s)])
    ts = pv.t0_s + pv.dt_s * np.arange(len(v))
    t_wave = 60.0 + WAVE_START_S + (50.0 - SPACING_M) / WAVE_MPS
    assert np.all(x[ts <= t_wave - REACTION_S - 0.5] <= 550.0 + 0.5)
    assert x[ts >= t_wave + 5.0][0] > 555.0  # and then it goes


def test_a_stop_with_no_window_is_not_approached_faster_than_the_eco_speed():
    # Every green is blocked by the queue (a 400 m queue at a 20 s green): the car stands
    # behind it whatever it does, so it must not speed up to the limit towards it.
    plan = SignalPlan(cycle_s=100.0, green_s=20.0, yellow_s=3.0, offset_s=30.0)
    pl = _planner(plan, pos_m=1000.0, estimator=_QueueStub(plan, queue_m=400.0))
    pv = pl.plan(0.0, 0.0, 12.0, _frame(0.0, plan, 1000.0))
    assert pv.intersections[0].strategy == "stop" and pv.intersections[0].window is None
    assert max(pv.v_mps) <= EadParams().eco_speed_mps + 1e-6


def test_the_earliest_arrival_allows_for_the_persons_lag():
    # From rest 200 m before a line: at 2 m/s^2 to the limit the line is reached at
    # 17.88 / 2 + (200 - 17.88^2 / 4) / 17.88 = 15.6 s; a person lagging 0.6 s behind the
    # line's speed change arrives 0.6 s later. An arrival between the two is not planned.
    pl = _planner(SignalPlan(cycle_s=100.0, green_s=40.0, yellow_s=4.0, offset_s=20.0),
                  pos_m=200.0)
    r = pl._reach(200.0, 0.0, 0.0)
    t_machine = V_LIM / 2.0 + (200.0 - V_LIM ** 2 / 4.0) / V_LIM
    assert r.t_min == pytest.approx(t_machine + 0.6, abs=0.01)


# -- platoons: the queue of the cars ahead ------------------------------------------------
STOP_M, ADV_M = 1000.0, 120.0
# cycle 0: red [44, 100), green [100, 140); cycle 1: red [144, 200), green [200, 240)
PLAN = SignalPlan(cycle_s=100.0, green_s=40.0, yellow_s=4.0, offset_s=100.0)


@dataclass
class _It:
    id: str
    position_m: float


def _loop_frame(t, counts):
    dets = tuple(DetectorEvent(t_s=t, detector_id=f"I1_advance_{ln}", intersection_id="I1",
                               kind="advance", position_m=STOP_M - ADV_M, occupied=False,
                               count=c) for ln, c in enumerate(counts))
    return v2i_frame(t, [spat(t, PLAN, position_m=STOP_M)], detectors=dets)


def test_a_platoon_arriving_at_the_green_start_counts_for_the_cars_behind_it():
    # Cycle 0 teaches the arrival profile: 4 cars per lane in the red (50-53 s), a platoon of
    # 6 per lane at the loop at the green start (98-103 s). In cycle 1's red (148 s) the
    # standing queue at the green start is the 4 (the platoon still rolls then); a car crossing
    # the loop after the platoon (210 s) waits for all 10 per lane: the platoon joins the queue
    # before the wave reaches its tail (73 m: 200 + 1.2 + 73 / 4.69 = 216.8 s > 203 s), and the
    # last of them passes the line at 200 + 2 + 10 / (1700/3600) s. A car crossing before the
    # platoon (195 s) waits for the 4 only.
    est = ShockwaveQueueEstimator([_It("I1", STOP_M)], QueueParams(lanes=2))
    for t in range(44, 149):  # from cycle 0's red start: each profile bin learnt once
        c = (1, 1) if 50 <= t <= 53 or 98 <= t <= 103 else (0, 0)
        est.update(_loop_frame(float(t), c))
    green = est.predict("I1", 1)
    after = est.predict("I1", 1, kind="ahead", until_s=210.0)
    before = est.predict("I1", 1, kind="ahead", until_s=195.0)
    assert green.queue_length_m == pytest.approx(4 * SPACING_M, abs=0.5)
    assert after.queue_length_m == pytest.approx(10 * SPACING_M, abs=0.5)
    assert after.discharge_end_s == pytest.approx(200.0 + LOST_S + 10 / Q_SAT_VPS, abs=0.2)
    assert before.queue_length_m == pytest.approx(4 * SPACING_M, abs=0.5)
    assert before.discharge_end_s == pytest.approx(200.0 + LOST_S + 4 / Q_SAT_VPS, abs=0.2)
    assert math.isclose(green.discharge_end_s, before.discharge_end_s, abs_tol=0.2)


def test_with_the_platoon_counted_the_window_opens_after_the_cars_ahead():
    # The same approach, a car 1100 m before the line at 15 m/s at 148 s: it crosses the loop
    # at 148 + 980 / 15 = 213 s, after the platoon, so with the platoon counted its window
    # opens 2 s after the last of the 10 cars per lane has passed (200 + 2 + 10 / (1700/3600)
    # + 2 s); with the green-start queue alone, after 4 (no uncertainty allowed for here).
    starts = {}
    for count in (False, True):
        est = ShockwaveQueueEstimator([_It("I1", STOP_M)], QueueParams(lanes=2))
        for t in range(44, 149):
            est.update(_loop_frame(float(t), (1, 1) if 50 <= t <= 53 or 98 <= t <= 103
                                   else (0, 0)))
        pl = EadPlanner([PlannedIntersection(id="I1", position_m=STOP_M, plan=PLAN)],
                        speed_limit_mps=V_LIM, trip_end_m=STOP_M + 400.0, estimator=est,
                        params=EadParams(count_platoon=count, queue_sigma=0.0,
                                         eco_speed_mps=15.0))
        pv = pl.plan(148.0, STOP_M - 1100.0, 15.0, _loop_frame(148.0, (0, 0)))
        assert pv.valid
        starts[count] = pv.intersections[0].window.start_s
    assert starts[False] == pytest.approx(200.0 + LOST_S + 4 / Q_SAT_VPS + 2.0, abs=0.3)
    assert starts[True] == pytest.approx(200.0 + LOST_S + 10 / Q_SAT_VPS + 2.0, abs=0.3)
