"""The EAD planner's energy estimate of cruising (``EadParams.energy_c0_jpm``, ``energy_c2_jpm``,
``time_w``), measured on the car the way a test engineer would on a test track.

The loop drives a profile (speed up at 1 m/s^2, hold the speed, stop) with the advice-following
driver at 20 C (the eco-driving experiment's conditions: constant heating, which at 20 C draws no
engine heat), twice, with holds of two lengths; the difference of the two trips' SOC-corrected
E_eq over the difference of their distances is the energy per metre of the hold alone (launch
and stop cancel). Two trips with a stop of two lengths give what standing costs per second: what
the car draws whatever its speed (the 12 V and HVAC loads, charged back through the engine). The
fit is ``e(v) = c0 + c2 v^2 + time_w / v`` (J/m) with the measured ``time_w``: rolling and
drivetrain losses, aerodynamic drag, and the per-second draw, which dominates at a crawl.

A stop costs the planner ``(accel_cost - regen_credit) x`` the kinetic energy (the speed braked
away and gained again). Two trips at a cruise speed, one of them with a stop half-way (braking
and speeding up at the planner's comfortable rates, 1 s standing), give that ratio ``k`` on the
car: the hybrid brakes into its battery, so a stop costs far less than the kinetic energy's fuel.
Only the difference is identifiable this way (every speed change a plan makes is undone later);
``accel_cost`` keeps its value and ``regen_credit = accel_cost - k``.

``scripts/identify_planner_energy.py`` prints the table and the fit; the planner's defaults are
its figures. ``tests/test_planner_energy_model.py`` checks the defaults against the plant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecoheat_core.loop.run import simulate_profile
from ecoheat_core.planner.ead import EadParams

SPEEDS_MPS = (2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0, 13.0, 14.0, 15.0, 16.0, 17.9)
HOLD_M = (600.0, 1800.0)  # the two holds' lengths
STOPS_S = (20.0, 120.0)  # the two stops' lengths
AMBIENT_C = 20.0


def _trace(points) -> tuple[np.ndarray, np.ndarray]:
    """A 1 Hz speed trace through the (t, v) breakpoints, linear between them."""
    t = np.arange(0.0, points[-1][0], 1.0)
    return t, np.interp(t, [a for a, _ in points], [b for _, b in points])


def _hold_profile(v_mps: float, hold_m: float) -> tuple[np.ndarray, np.ndarray]:
    t_up = t_down = v_mps / 1.0  # at 1 m/s^2
    t_held = t_up + hold_m / v_mps
    t_end = t_held + t_down
    return _trace([(0.0, 0.0), (t_up, v_mps), (t_held, v_mps), (t_end, 0.0), (t_end + 10.0, 0.0)])


def _e_eq_j(t, v, seed: int) -> tuple[float, float]:
    s = simulate_profile(t, v, ambient_c=AMBIENT_C, seed=seed).summary
    return s["e_eq_mj"] * 1e6, s["distance_m"]


def steady_energy_per_m(v_mps: float, seed: int = 0) -> float:
    """The car's E_eq per metre cruising at ``v_mps`` (J/m), by the two-hold difference."""
    (e1, d1), (e2, d2) = (_e_eq_j(*_hold_profile(v_mps, h), seed) for h in HOLD_M)
    return (e2 - e1) / (d2 - d1)


def standing_power_w(seed: int = 0, v_mps: float = 10.0) -> float:
    """What standing costs per second (W of E_eq): two trips of two 500 m legs at ``v_mps`` with a
    stop of two lengths between them."""
    t1, v1 = _hold_profile(v_mps, 500.0)
    t1, v1 = t1[:-10], v1[:-10]  # a leg that ends standing
    out = []
    for stop in STOPS_S:
        t = np.concatenate([t1, t1[-1] + stop + t1 + 1.0])
        out.append(_e_eq_j(t, np.concatenate([v1, v1]), seed)[0])
    return (out[1] - out[0]) / (STOPS_S[1] - STOPS_S[0])


STOP_SPEEDS_MPS = (10.0, 15.0)


def stop_cost_ratio(v_mps: float, seed: int = 0, length_m: float = 2000.0) -> float:
    """The E_eq a stop adds to a cruise at ``v_mps``, over the kinetic energy braked away."""
    p = EadParams()
    up, down, v = p.accel_comf_mps2, p.decel_comf_mps2, v_mps
    out = []
    for stop in (False, True):
        pts, t, x = [(0.0, 0.0), (v / up, v)], v / up, 0.5 * v * v / up
        if stop:
            t += (0.5 * length_m - x - 0.5 * v * v / down) / v
            pts += [(t, v), (t + v / down, 0.0), (t + v / down + 1.0, 0.0), (t + v / down + 1.0 + v / up, v)]
            t, x = t + v / down + 1.0 + v / up, 0.5 * length_m + 0.5 * v * v / up
        t += (length_m - x) / v
        pts += [(t, v), (t + v / down, 0.0), (t + v / down + 10.0, 0.0)]
        out.append(_e_eq_j(*_trace(pts), seed)[0])
    return (out[1] - out[0]) / (0.5 * p.mass_kg * v * v)


@dataclass(frozen=True)
class PlannerEnergyFit:
    speeds_mps: tuple[float, ...]
    measured_jpm: tuple[float, ...]
    energy_c0_jpm: float
    energy_c2_jpm: float
    time_w: float
    stop_cost_ratio: float  # accel_cost - regen_credit
    regen_credit: float

    def jpm(self, v_mps: float) -> float:
        return self.energy_c0_jpm + self.energy_c2_jpm * v_mps ** 2 + self.time_w / v_mps


def identify(seeds: int = 3, speeds_mps=SPEEDS_MPS) -> PlannerEnergyFit:
    """Measure the table over ``seeds`` driver seeds, fit c0 and c2 with the standing draw, and
    the stop's cost ratio."""
    v = np.asarray(speeds_mps, float)
    e = np.array([np.mean([steady_energy_per_m(float(x), s) for s in range(seeds)]) for x in v])
    p_t = float(np.mean([standing_power_w(s) for s in range(seeds)]))
    A = np.stack([np.ones_like(v), v ** 2], axis=1)
    (c0, c2), *_ = np.linalg.lstsq(A, e - p_t / v, rcond=None)

    k = float(np.mean([stop_cost_ratio(x, s) for x in STOP_SPEEDS_MPS for s in range(seeds)]))
    return PlannerEnergyFit(tuple(float(x) for x in v), tuple(float(x) for x in e),
                            float(c0), float(c2), p_t, k, EadParams().accel_cost - k)
