"""Where a trip's energy goes (``experiments.breakdown``): against closed forms on hand-made
traces (a steady cruise's road load, a stop's kinetic energy, a queue and a stop line told
apart) and, on a real corridor trip, against the trip ledger's own E_eq."""

import numpy as np
import pytest

from ecoheat_core import energy
from ecoheat_core.experiments.breakdown import energy_breakdown

M_KG, ROAD = 1500.0, (120.0, 1.0, 0.4)  # a car's mass and an A, B, C road load


def _trace(t, v, *, fuel_gps=0.5, soc=None, v_target=None):
    t = np.asarray(t, float)
    v = np.asarray(v, float)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    return {"t_s": t, "v_mps": v, "position_m": x,
            "soc": np.full(t.size, 0.6) if soc is None else np.asarray(soc, float),
            "fuel_rate_gps": np.full(t.size, fuel_gps),
            "v_target_mps": v if v_target is None else np.asarray(v_target, float)}


def test_a_steady_cruise_costs_its_road_load_and_nothing_else():
    t = np.arange(0.0, 100.01, 0.1)
    v = np.full(t.size, 15.0)
    b = energy_breakdown(_trace(t, v), mass_kg=M_KG, road_load_n=ROAD, eta=0.4)
    # closed form over 100 s at 15 m/s
    assert b["wheel_aero_mj"] == pytest.approx(0.4 * 15.0 ** 3 * 100.0 * 1e-6)
    assert b["wheel_rolling_mj"] == pytest.approx((120.0 + 15.0) * 15.0 * 100.0 * 1e-6)
    assert b["wheel_braked_mj"] == 0.0 and b["accel_work_mj"] == 0.0
    assert b["standing_at_line_s"] == 0.0 and b["standing_in_queue_s"] == 0.0
    # E_eq: 0.5 g/s of fuel for 100 s at its LHV, no charge drawn
    assert b["e_eq_mj"] == pytest.approx(50.0 * 1e-3 * energy.LHV_J_PER_KG * 1e-6)
    assert b["e_eq_moving_mj"] == pytest.approx(b["e_eq_mj"])


def test_a_stop_brakes_away_its_kinetic_energy_less_the_road_load_on_the_way():
    """Braking from 15 m/s to a standstill: what the brakes take plus the road load's work on
    the way is the kinetic energy the car had (energy conservation)."""
    t = np.arange(0.0, 10.01, 0.01)
    v = np.clip(15.0 - 1.5 * t, 0.0, None)
    b = energy_breakdown(_trace(t, v), mass_kg=M_KG, road_load_n=ROAD, eta=0.4)
    ke_mj = 0.5 * M_KG * 15.0 ** 2 * 1e-6
    assert b["wheel_braked_mj"] + b["wheel_aero_mj"] + b["wheel_rolling_mj"] == \
        pytest.approx(ke_mj, rel=2e-3)
    assert b["accel_work_mj"] == 0.0


def test_the_person_s_tracking_is_the_speeding_up_beyond_the_line_followed():
    """A driver who overshoots a steady line by 1 m/s and comes back, twice: the extra work of
    speeding up is twice 1/2 m ((v+1)^2 - v^2)."""
    t = np.arange(0.0, 60.0, 1.0)
    target = np.full(t.size, 12.0)
    v = target.copy()
    v[[10, 40]] = 13.0
    b = energy_breakdown(_trace(t, v, v_target=target), mass_kg=M_KG, road_load_n=ROAD, eta=0.4)
    assert b["tracking_excess_accel_mj"] == pytest.approx(2 * 0.5 * M_KG * (13.0 ** 2 - 12.0 ** 2)
                                                          * 1e-6)
    assert b["accel_work_target_mj"] == 0.0


def test_standing_in_a_queue_is_told_from_standing_at_the_line_and_the_parts_add_up():
    """Drive 100 m, stand 20 s at 70 m short of a line (in a queue), creep on to 2 m short of
    it, stand 10 s (first in line), go; the battery gives charge while standing."""
    t = np.arange(0.0, 60.0, 0.5)
    v = np.zeros(t.size)
    v[(t >= 0) & (t < 10)] = 10.0          # 100 m
    v[(t >= 30) & (t < 36.5)] = 10.0       # 65 m more: 165 m... then stand
    v[t >= 46.5] = 10.0
    soc = 0.6 - 1e-4 * np.cumsum(v < 0.3)  # charge drawn only while standing
    tr = _trace(t, v, soc=soc)
    x = tr["position_m"]
    stand1 = float(x[np.searchsorted(t, 20.0)])
    stand2 = float(x[np.searchsorted(t, 40.0)])
    b = energy_breakdown(tr, mass_kg=M_KG, road_load_n=ROAD, eta=0.4,
                         stop_lines_m=(stand1 + 70.0, stand2 + 2.0))
    # the first standstill is 70 m before the line at stand1 + 70: a queue; the second 2 m short
    # of its own line: at the line. (Each lasts its standing steps at 0.5 s.)
    assert b["standing_in_queue_s"] == pytest.approx(np.sum((t > 10) & (t <= 30)) * 0.5, abs=1.0)
    assert b["standing_at_line_s"] == pytest.approx(np.sum((t > 36.5) & (t <= 46.5)) * 0.5, abs=1.0)
    parts = b["e_eq_moving_mj"] + b["e_eq_standing_at_line_mj"] + b["e_eq_standing_in_queue_mj"]
    assert parts == pytest.approx(b["e_eq_mj"])
    # the whole: the ledger's formula on the trip's fuel and its start and end charge
    fuel_j = 0.5 * 1e-3 * energy.LHV_J_PER_KG * float(t[-1] - t[0])
    assert b["e_eq_mj"] == pytest.approx(energy.e_eq_j(fuel_j, soc[0], soc[-1], eta=0.4) * 1e-6)


@pytest.mark.slow
def test_a_corridor_trip_s_breakdown_adds_up_to_its_ledger():
    """The parts of a real eco trip's E_eq add up to the trip ledger's E_eq (a second method:
    the ledger integrates its own fuel and charge), and the wheel side is physically sized."""
    from ecoheat_core.experiments.breakdown import plant_breakdown
    from ecoheat_core.loop.corridor import trip_intersections
    from ecoheat_core.sweep.trips import corridor_params, run_keyed

    run = run_keyed(corridor_params("eco", 1, ambient_c=20.0), record_trace=True)
    lines = tuple(float(i.position_m) for i in trip_intersections(run.source.traffic))
    b = plant_breakdown(run, stop_lines_m=lines)
    assert b["e_eq_mj"] == pytest.approx(float(run.summary["e_eq_mj"]), rel=0.01)
    # 3.5 km against a Prius's road load: 0.4-1.2 MJ at the wheel, aero and rolling
    assert 0.4 < b["wheel_aero_mj"] + b["wheel_rolling_mj"] < 1.2
