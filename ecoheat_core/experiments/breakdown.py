"""Where a trip's energy goes (issue 30: a target the planner misses is explained per seed by the
eco trip against the optimum): from the plant's trace of a trip through the loop, evaluation
side (the plant's own mass and road-load coefficients, never the controllers').

- **E_eq by what the car is doing**, fuel-equivalent, MJ: the trip's E_eq tick by tick (the fuel
  burned, LHV ``energy.LHV_J_PER_KG``, plus the charge drawn from the battery at the plant's
  marginal rate ``eta``: ``energy.e_eq_j`` summed per step, so the parts add up to the trip's
  E_eq), split into *standing at a stop line* (within ``queue_gap_m`` of the next one: the car
  is first in line), *standing in a queue* (farther back: waiting for the cars ahead) and
  *moving*.
- **At the wheel while moving**, MJ: the road load's aerodynamic part (the C term of the
  coastdown curve, ``C v^3``) and its rolling part (``(A + B v) v``), the kinetic energy
  braked away (``max(0, -(m a + F_rl)) v``: regenerated or lost in the friction brakes) and the
  work of speeding up (the kinetic energy gained, at 1 s), that work again on the speed the driver was
  following (``v_target_mps``: the advice in force, or SUMO's human model's car), whose
  difference is what the person's tracking adds (``tracking_excess_accel_mj``).
"""

from __future__ import annotations

import numpy as np

from ecoheat_core import energy

STANDING_MPS = 0.3   # below this the car stands (the corridor's stop count uses the same)
TRACKING_DT_S = 1.0  # the resolution of the speeding-up work (``_accel_work_j``)
QUEUE_GAP_M = 8.0    # standing farther than this before the next stop line: in a queue
# (a car's length plus its standstill gap: SUMO's passenger car, 5 m + 2.5 m)


def _accel_work_j(t: np.ndarray, v: np.ndarray, mass_kg: float) -> float:
    """The work of speeding up along a speed trace, at 1 s (``TRACKING_DT_S``): the kinetic
    energy gained per second, summed. At the loop's 10 Hz the target the driver follows (the
    car-following speed of SUMO's ego) jitters by a few cm/s per tick, which a sum of gains
    counts as speeding up (3.6 MJ of target "work" against 0.9 MJ driven, eco seed 1); a person
    follows it at 1 s, at which it gives 0.87 MJ."""
    g = np.arange(float(t[0]), float(t[-1]) + 1e-9, TRACKING_DT_S)
    vg = np.interp(g, t, v)
    dke = 0.5 * mass_kg * np.diff(vg ** 2)
    return float(np.sum(np.clip(dke, 0.0, None)))


def energy_breakdown(trace: dict, *, mass_kg: float, road_load_n: tuple[float, float, float],
                     eta: float, e_batt_j: float = energy.E_BATT_J,
                     stop_lines_m: tuple[float, ...] = (),
                     queue_gap_m: float = QUEUE_GAP_M) -> dict:
    """The breakdown of one trip's trace (``loop.sources.TRACE_COLUMNS``; positions from the
    trip start, ``stop_lines_m`` on the same axis; none: every standstill is at a stop line, as
    the DP optima only stand there). ``road_load_n``: (A N, B N/(m/s), C N/(m/s)^2)."""
    t = np.asarray(trace["t_s"], float)
    v = np.clip(np.asarray(trace["v_mps"], float), 0.0, None)
    x = np.asarray(trace["position_m"], float)
    x = x - x[0]
    soc = np.asarray(trace["soc"], float)
    fuel = np.asarray(trace["fuel_rate_gps"], float)
    if t.size < 2:
        raise ValueError("a breakdown needs at least two trace rows")
    dt = np.diff(t)
    # E_eq of each step (the step ending at row i): its fuel and the charge it drew
    e_step = fuel[1:] * dt * 1e-3 * energy.LHV_J_PER_KG + e_batt_j * (soc[:-1] - soc[1:]) / eta
    vm = 0.5 * (v[1:] + v[:-1])
    xm = 0.5 * (x[1:] + x[:-1])
    standing = vm < STANDING_MPS
    lines = np.sort(np.asarray(stop_lines_m, float))
    if lines.size:
        i = np.searchsorted(lines, xm - 2.0)  # the next line ahead (2 m: over it, a little)
        gap = np.where(i < lines.size, lines[np.minimum(i, lines.size - 1)] - xm, np.inf)
        at_line = standing & (gap <= queue_gap_m)
    else:
        at_line = standing
    queue = standing & ~at_line
    a_n, b_n, c_n = road_load_n
    acc = np.diff(v) / dt
    f_rl = np.where(vm > 0.0, a_n + b_n * vm + c_n * vm * vm, 0.0)
    p_brake = np.clip(-(mass_kg * acc + f_rl) * vm, 0.0, None)
    vt = np.asarray(trace.get("v_target_mps", v), float)
    vt = np.where(np.isfinite(vt), np.clip(vt, 0.0, None), v)
    w_acc = _accel_work_j(t, v, mass_kg)
    w_acc_target = _accel_work_j(t, vt, mass_kg)
    mj = 1e-6
    return {
        "e_eq_mj": float(e_step.sum()) * mj,
        "e_eq_moving_mj": float(e_step[~standing].sum()) * mj,
        "e_eq_standing_at_line_mj": float(e_step[at_line].sum()) * mj,
        "e_eq_standing_in_queue_mj": float(e_step[queue].sum()) * mj,
        "standing_at_line_s": float(dt[at_line].sum()),
        "standing_in_queue_s": float(dt[queue].sum()),
        "wheel_aero_mj": float(np.sum(c_n * vm ** 3 * dt)) * mj,
        "wheel_rolling_mj": float(np.sum((a_n + b_n * vm) * vm * dt)) * mj,
        "wheel_braked_mj": float(np.sum(p_brake * dt)) * mj,
        "accel_work_mj": w_acc * mj,
        "accel_work_target_mj": w_acc_target * mj,
        "tracking_excess_accel_mj": (w_acc - w_acc_target) * mj,
    }


def plant_breakdown(run, stop_lines_m: tuple[float, ...] = ()) -> dict | None:
    """``energy_breakdown`` of a loop trip (``TripRun``) with its plant's own parameters; ``None``
    without a trace or plant."""
    plant = getattr(run.source, "plant", None)
    if run.trace is None or plant is None:
        return None
    body = plant.p.body  # the inertia of the wheels and the drivetrain with the car's mass
    return energy_breakdown(run.trace, mass_kg=float(body.mass_kg * body.rotating_mass_factor),
                            road_load_n=(float(body.road_load_a_n), float(body.road_load_b_n_per_mps),
                                         float(body.road_load_c_n_per_mps2)),
                            eta=float(run.summary["eta_batt"]), stop_lines_m=stop_lines_m)


BREAKDOWN_KEYS = ("e_eq_moving_mj", "e_eq_standing_at_line_mj", "e_eq_standing_in_queue_mj",
                  "standing_at_line_s", "standing_in_queue_s", "wheel_aero_mj",
                  "wheel_rolling_mj", "wheel_braked_mj", "accel_work_mj",
                  "tracking_excess_accel_mj")
