"""The standing-queue estimate on hand-made V2I frames: loop counts, probes and the discharge
wave against the shockwave picture worked out by hand (no SUMO)."""

from dataclasses import dataclass

import pytest

from ecoheat_core.planner.queue import QueueParams, ShockwaveQueueEstimator
from ecoheat_core.types import Bsm, DetectorEvent, SignalPlan
from tests.factories import spat, v2i_frame

STOP_M = 1000.0
ADV_M = 120.0
# cycle 0: red [44, 100), green [100, 140), yellow [140, 144)
PLAN = SignalPlan(cycle_s=100.0, green_s=40.0, yellow_s=4.0, offset_s=100.0)
P = QueueParams(lanes=2)


@dataclass
class _It:
    id: str
    position_m: float


def _frame(t, counts=(0, 0), probes=()):
    dets = tuple(DetectorEvent(t_s=t, detector_id=f"I1_advance_{ln}", intersection_id="I1",
                               kind="advance", position_m=STOP_M - ADV_M, occupied=False,
                               count=c) for ln, c in enumerate(counts))
    bsms = tuple(Bsm(t_s=t, vehicle_id=vid, position_m=x, speed_mps=v, lane=0)
                 for vid, x, v in probes)
    return v2i_frame(t, [spat(t, PLAN, position_m=STOP_M)], bsms=bsms, detectors=dets)


def _drive(est, t0, t1, counts=None, probes=None):
    """Feed 1 Hz frames for t0..t1 (inclusive); returns {t: standing queue estimate}."""
    out = {}
    for t in range(t0, t1 + 1):
        est.update(_frame(float(t), (counts or {}).get(t, (0, 0)),
                          probes(t) if probes else ()))
        out[t] = est.current_queue_m("I1")
    return out


def _red_queue(est):
    """Cycle 0's red: six cars cross lane 0's advance loop, two cross lane 1's."""
    counts = {t: (1, 1 if t < 52 else 0) for t in range(50, 56)}
    return _drive(est, 0, 99, counts)


def _clear_time_s(tail_m):
    """When the discharge wave (from the green start, after the start-up delay) reaches a
    tail ``tail_m`` back: the shockwave picture's t_g + delay + L / w."""
    return 100.0 + P.wave_start_s + tail_m / P.wave_mps


def test_the_counted_cars_stand_in_red_and_the_busiest_lane_is_the_queue():
    est = ShockwaveQueueEstimator([_It("I1", STOP_M)], P)
    q = _red_queue(est)
    assert q[40] == 0.0  # before any car
    # six cars in one lane, two in the other: the queue is the six (a per-lane mean says four)
    assert q[99] == pytest.approx(6 * P.jam_spacing_m)


def test_the_queue_stands_until_the_discharge_wave_reaches_its_tail():
    est = ShockwaveQueueEstimator([_It("I1", STOP_M)], P)
    _red_queue(est)
    tail = 6 * P.jam_spacing_m
    t_clear = _clear_time_s(tail)  # ~110.5 s
    q = _drive(est, 100, 130)
    assert q[int(t_clear)] == pytest.approx(tail)
    assert q[int(t_clear) + 1] == 0.0
    assert all(v == 0.0 for t, v in q.items() if t > t_clear)


def test_cars_joining_in_green_before_the_wave_extend_the_queue_and_its_clearance():
    est = ShockwaveQueueEstimator([_It("I1", STOP_M)], P)
    _red_queue(est)
    # three more cars over lane 0's loop at green start: they reach the tail (43.8 m back)
    # about stop_lag + (120 - 43.8) / approach = 7.5 s later, before the wave does (~9 s)
    q = _drive(est, 100, 130, {100: (1, 0), 101: (1, 0), 102: (1, 0)})
    tail = 9 * P.jam_spacing_m
    t_clear = _clear_time_s(tail)  # ~115.2 s, not 110.5
    assert q[int(t_clear)] == pytest.approx(tail)
    assert q[int(t_clear) + 1] == 0.0


def test_a_probe_standing_behind_the_counted_tail_holds_the_queue_until_the_wave_reaches_it():
    est = ShockwaveQueueEstimator([_It("I1", STOP_M)], P)
    _red_queue(est)
    rear = 80.0 + P.car_length_m  # the probe's front 80 m back (the loop missed cars behind)
    t_reach = _clear_time_s(rear)  # ~119.4 s

    def probe(t):
        return (("cv1", STOP_M - 80.0, 0.0 if t < t_reach else 3.0),)

    q = _drive(est, 60, 135, probes=probe)
    assert q[99] >= rear  # in red: at least to the probe's rear
    # the counted tail (43.8 m) has been reached at ~110.5 s, the probe's not yet
    assert q[115] >= rear
    assert q[int(t_reach) + 2] == 0.0  # the probe moved off; nothing stands behind it
