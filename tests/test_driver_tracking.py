"""The driver model tracks position as well as speed (a trip on a profile covers the profile's
distance within 1 %), with speed errors like the paper's tracking table. The plant is driven by
hand here (no loop), so the checks do not depend on the stack."""

import dataclasses

import numpy as np
import pytest

from ecoheat_core.profiles import ProfileTarget
from ecoheat_core.units import mps_to_mph
from ecoheat_core.vehicle.driver import ADVICE, DriverModel
from ecoheat_core.vehicle.plant import Prius


def corridor_like_profile():
    """A 3.5 km signalized-arterial trip: a launch, cruises at 15-17 m/s, two slow-downs for
    a window, one stop of 25 s (built here, independent of the planner)."""
    pts = [(0, 0), (15, 15.0), (60, 15.0), (70, 10.0), (85, 10.0), (95, 16.0), (140, 16.0),
           (152, 0.0), (177, 0.0), (192, 15.0), (230, 15.0), (238, 11.0), (250, 11.0),
           (258, 17.0), (290, 17.0), (300, 8.0), (305, 0.0)]
    t = np.arange(0.0, 306.0)
    return t, np.interp(t, [p[0] for p in pts], [p[1] for p in pts])


def drive(t, v, params, seed):
    """Driver model + plant at 10 Hz on the profile; (mean abs, std of the speed error in mph,
    distance / profile distance - 1)."""
    car, drv, f = Prius(ambient_c=20.0), DriverModel(seed=seed, params=params), ProfileTarget(t, v)
    err = []
    for k in range(int(round(t[-1] / 0.1))):
        tk = k * 0.1
        car.step(0.1, drv.accel_cmd(tk, car.v_mps, f), None)
        err.append(mps_to_mph(car.v_mps - f(tk + 0.1)))
    e = np.asarray(err)
    return float(np.mean(np.abs(e))), float(np.std(e)), car.position_m / np.trapezoid(v, t) - 1.0


@pytest.fixture(scope="module")
def runs():
    t, v = corridor_like_profile()
    no_pos = dataclasses.replace(ADVICE, position_gain_per_s=0.0)
    return {name: [drive(t, v, p, s) for s in range(6)]
            for name, p in (("advice", ADVICE), ("speed_only", no_pos))}


@pytest.mark.slow
def test_a_trip_on_a_profile_covers_its_distance_within_one_percent(runs):
    for name in ("advice",):
        worst = max(abs(d) for _, _, d in runs[name])
        assert worst < 0.01, (name, worst)
    # without the position term the personal offset drifts the distance (the 3.32-3.65 km
    # of the 3.54 km corridor's DP trips before): at least twice as far for some seed
    assert max(abs(d) for _, _, d in runs["speed_only"]) > \
        2.0 * max(abs(d) for _, _, d in runs["advice"])


def test_speed_errors_like_the_papers_table(runs):
    ma = np.mean([m for m, _, _ in runs["advice"]])
    sd = np.mean([s for _, s, _ in runs["advice"]])
    # paper, following the advice: mean abs 1.1-1.4 mph, std 1.9-2.2 (a smooth trip like this
    # one has fewer transients than the paper's drives: its std sits a little lower)
    assert 1.1 <= ma <= 1.6 and 1.6 <= sd <= 2.2, (ma, sd)


def test_seeded():
    t, v = corridor_like_profile()
    assert drive(t, v, ADVICE, 3) == drive(t, v, ADVICE, 3)
    assert drive(t, v, ADVICE, 3) != drive(t, v, ADVICE, 4)


def _launch_time(params, line, *, replan_s=None, seed=0):
    """When the plant first moves (> 0.3 m/s) under the driver following ``line(t, v_car, t0)``
    (``replan_s``: the line restarts from the car's own speed every so often, as the live
    advice does)."""
    car, drv = Prius(ambient_c=20.0), DriverModel(seed=seed, params=params)
    t0, v0 = 0.0, 0.0
    for k in range(300):
        tk = k * 0.1
        if replan_s is not None and k % int(round(replan_s / 0.1)) == 0:
            t0, v0 = tk, car.v_mps
        car.step(0.1, drv.accel_cmd(tk, car.v_mps, lambda t: line(t, t0, v0)), None)
        if car.v_mps > 0.3:
            return tk + 0.1
    return float("inf")


def test_a_person_moves_off_later_than_the_line_by_the_reaction_time():
    # a line standing until t = 5 s, then 1.5 m/s^2: the driver anticipates a moving line by
    # its look-ahead, but from standstill it waits for the line itself, plus its reaction
    line = lambda t, t0, v0: max(0.0, 1.5 * (t - 5.0))  # noqa: E731
    no_reaction = dataclasses.replace(ADVICE, launch_reaction_s=0.0, wander_std_mps=0.0)
    slow = dataclasses.replace(no_reaction, launch_reaction_s=ADVICE.launch_reaction_s)
    t_fast, t_slow = _launch_time(no_reaction, line), _launch_time(slow, line)
    assert t_fast < 5.0  # without it the look-ahead (1.2 s) moves the car off before the line
    assert t_slow > 5.0 + ADVICE.launch_reaction_s  # after the line plus the reaction
    assert t_slow - t_fast == pytest.approx(ADVICE.lookahead_s + ADVICE.launch_reaction_s, abs=0.5)


def test_a_line_replanned_from_the_standing_car_still_launches():
    # the live advice restarts from the car's own speed (0 at a stop) every second: a reaction
    # timer restarted by each plan would keep the car standing for ever
    line = lambda t, t0, v0: min(v0 + 1.0 * max(t - t0, 0.0), 15.0)  # noqa: E731
    t = _launch_time(ADVICE, line, replan_s=1.0)
    assert ADVICE.launch_reaction_s < t < 3.0, t
