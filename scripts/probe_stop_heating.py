"""What avoiding the heat-forced idling costs in comfort: an oracle probe, not a controller.

A rule-based heater schedule that knows the trip's stops in advance (the profile's own, which no
controller has) keeps the car's heat request off at every stop of at least ``--min-stop-s``:
setpoint just below the cabin air (the HVAC asks the hybrid system for heat only while the cabin
is below the setpoint, ``vehicle.plant.Prius._heater_demand``), blower at ``w_stop``. Optionally
it heats at the most the actuators give (24 C, 70 %) for ``pre`` s before and ``post`` s after
each such stop, to repay the heat held back. Elsewhere it is constant heating (23 C, 40 %).

Each schedule is driven through the shared loop (``loop.run.simulate_profile``: the driver model,
the plant) beside constant heating on the same trip and ambient, and judged with the
experiment's own figures and parity rule (``experiments.eco_heating.trip_metrics``,
``heating.comfort.parity``). It prints, per trip, schedule: the E_eq saving, the heat-forced
idle fuel (and the share avoided), the heat and comfort gaps, and the minutes below 18 C.

Usage: python scripts/probe_stop_heating.py [--trips 0,1,2] [--ambients -8,-11]
(about 3 s per trip on one core; docs/eco-heating.md quotes its output).
"""

from __future__ import annotations

import argparse

import numpy as np

from ecoheat_core.experiments.eco_heating import trip_metrics
from ecoheat_core.profiles import find_stops
from ecoheat_core.heating.comfort import parity
from ecoheat_core.loop.run import simulate_profile
from ecoheat_core.profiles import city_family
from ecoheat_core.types import HvacCommand

SCHEDULES = (  # (blower at the stop %, pre-heat s, repay s)
    (10.0, 0.0, 0.0), (40.0, 0.0, 0.0), (10.0, 60.0, 60.0), (40.0, 60.0, 60.0),
    (40.0, 120.0, 120.0))


class StopHold:
    """The oracle schedule (see the module's docstring). ``stops``: (start, end) times, s."""

    def __init__(self, stops, *, min_stop_s: float, w_stop: float, pre_s: float,
                 post_s: float) -> None:
        self.stops = [(a, b) for a, b in stops if b - a >= min_stop_s]
        self.w_stop, self.pre_s, self.post_s = w_stop, pre_s, post_s

    def command(self, state, preview=None) -> HvacCommand:
        t = state.t_s
        for a, b in self.stops:
            if a - 3.0 <= t < b + 1.0 and state.speed_mps < 0.5:
                # just below the cabin air: the request is off (the plant's floor is 18 C)
                return HvacCommand(t_s=t, tsp_c=max(18.1, state.cabin_c - 0.2),
                                   w_bl_pct=self.w_stop, mode="constant")
            if a - self.pre_s <= t < a or b <= t < b + self.post_s:
                return HvacCommand(t_s=t, tsp_c=24.0, w_bl_pct=70.0, mode="constant")
        return HvacCommand(t_s=t, tsp_c=23.0, w_bl_pct=40.0, mode="constant")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trips", default="0,1,2", help="city family trip numbers")
    ap.add_argument("--ambients", default="-8,-11", help="ambient temperatures, C")
    ap.add_argument("--min-stop-s", type=float, default=20.0)
    a = ap.parse_args()
    for idx in (int(s) for s in a.trips.split(",")):
        prof = city_family(idx)
        t, v = np.asarray(prof.t_s, float), np.asarray(prof.v_mps, float)
        stops = [(t[i], t[j]) for i, j in find_stops(t, v)]
        for amb in (float(s) for s in a.ambients.split(",")):
            c = trip_metrics(simulate_profile(t, v, ambient_c=amb).run, comfort_from_s=100.0)
            for w, pre, post in SCHEDULES:
                ctl = StopHold(stops, min_stop_s=a.min_stop_s, w_stop=w, pre_s=pre, post_s=post)
                e = trip_metrics(simulate_profile(t, v, ambient_c=amb, heating=ctl).run,
                                 comfort_from_s=100.0)
                par = parity(e, c)
                ci, ei = c["heat_idle_fuel_g"], e["heat_idle_fuel_g"]
                avoided = (ci - ei) / ci * 100.0 if ci > 0 else float("nan")
                saving = (c["e_eq_mj"] - e["e_eq_mj"]) / c["e_eq_mj"] * 100.0
                print(f"city-family-{idx} {amb:+g} C  stop blower {w:g} %, pre {pre:g} s, "
                      f"repay {post:g} s: saving {saving:+.2f} %, idle fuel {ci:.1f} -> "
                      f"{ei:.1f} g ({avoided:.0f} % avoided), E_DAHE {par['heat_gap_pct']:+.1f} %, "
                      f"PMV {par['pmv_gap']:+.2f}, cabin {par['cabin_gap_c']:+.2f} C, below 18 C "
                      f"{c['comfort']['minutes_below_floor']:.1f} -> "
                      f"{e['comfort']['minutes_below_floor']:.1f} min, parity "
                      f"{'yes' if par['parity_ok'] else 'no'}", flush=True)


if __name__ == "__main__":
    main()
