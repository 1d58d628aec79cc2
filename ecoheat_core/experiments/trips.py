"""The experiments' trips: each one is a run of the product's loop (``loop.run.run_trip``) named
by its parameters, with its tick log kept on request so that any reported trip replays."""

from __future__ import annotations

import bisect
import dataclasses
from typing import Callable

import numpy as np

from ecoheat_core import energy
from ecoheat_core.experiments.dp import DpResult, drivable_profile, optimal_profile
from ecoheat_core.loop.corridor import MAX_TRIP_S, encode_brain, trip_intersections
from ecoheat_core.loop.params import RunParams
from ecoheat_core.planner.queue import QueueParams
from ecoheat_core.planner.windows import green_windows
from ecoheat_core.sweep.trips import corridor_params, run_keyed
from ecoheat_core.types import QueueEstimate


def trace_1hz(trace: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plant's trace at 1 s from its start: (t_s, v_mps, x_m), x from the trip start."""
    t = np.asarray(trace["t_s"], float)
    v = np.asarray(trace["v_mps"], float)
    x = np.asarray(trace["position_m"], float)
    t0 = t[0] - 0.1 if t.size else 0.0  # the first row is the end of the first step
    grid = np.arange(0.0, np.floor(t[-1] - t0) + 1.0, 1.0)
    return grid, np.interp(grid + t0, t, v, left=0.0), np.interp(grid + t0, t, x, left=x[0])


def truth_queue_of(source, plan, intersection_index: int, queue_params):
    """``q_of(n)`` for ``planner.windows.green_windows``: SUMO's ground-truth queue of the
    corridor source's trip at the green start of cycle n (trip-clock ``plan``), with the
    discharge end the planner's rule gives it (start-up lost time + queue at saturation flow)."""
    gt = source.truth()
    truth = gt.queues if gt is not None else None
    if truth is None or not truth.t_s:
        return lambda n: None
    t0 = float(source.t0_s)
    ts = truth.t_s

    def q_of(n: int):
        t_g = plan.cycle_times(n)[1]
        i = bisect.bisect_left(ts, t_g + t0 - 1e-6)
        if i >= len(ts):
            return None
        L = float(truth.queue_m[i][intersection_index])
        end = t_g + (queue_params.lost_time_s + L / queue_params.jam_spacing_m
                     / queue_params.q_sat_vps if L > 0.5 else 0.0)
        return QueueEstimate(intersection_id="", t_s=t_g, queue_length_m=L, discharge_end_s=end)
    return q_of


def end_state_credit(run) -> dict:
    """A trip's E_eq with the kinetic energy the car ends with credited at the plant's
    identified battery rate (docs/yardstick.md, "The end state"): ``e_eq_mj`` (credited),
    ``e_eq_raw_mj`` (the summary's), ``kinetic_credit_mj``, ``v_end_mps``. The mass is the
    plant's parameter (evaluation side)."""
    s = run.summary
    plant = getattr(run.source, "plant", None)
    m_kg = float(plant.p.body.mass_kg) if plant is not None else float("nan")
    v_end = float(s["v_end_mps"])
    ke_mj = energy.kinetic_credit_j(m_kg, v_end, 0.0, eta=float(s["eta_batt"])) * 1e-6 \
        if v_end > 0 else 0.0
    return {"e_eq_mj": float(s["e_eq_mj"]) - ke_mj, "e_eq_raw_mj": float(s["e_eq_mj"]),
            "kinetic_credit_mj": ke_mj, "v_end_mps": v_end}


def with_(params: RunParams, **changes) -> RunParams:
    return dataclasses.replace(params, **changes)


def eco_trajectory_profile(seed: int = 0) -> tuple[tuple[np.ndarray, np.ndarray], str]:
    """The corridor eco-trajectory: the plant's speed on the eco corridor trip of ``seed``
    through the loop, at 1 s. Returns ((t_s, v_mps), source)."""
    trip = run_keyed(corridor_params("eco", seed), record_trace=True)
    t, v, _ = trace_1hz(trip.trace)
    return (t, v), f"corridor eco-trajectory (seed {seed})"


# ------------------------------------------------- the eco trip's DP optimum and the statistics
# (here, below both the experiments and the sweep, so that each task of a grid and the
# experiments' aggregation use the one function)
DP_DS_M = 20.0     # DP distance step (m)
DP_DV_MPS = 0.5    # DP speed step (m/s) ...
DP_DV_CRUISE_MPS = 0.25  # ... and from DP_V_CRUISE_MPS up, where the cruise's zig-zag shows: the
DP_V_CRUISE_MPS = 12.0   # drivable optimum's plant E_eq 2.2-4.3 % lower (seeds 0, 1, 3) at about
# the same cost; 0.25 everywhere gave no lower E_eq at 2.4-3.2x the CPU (docs/eco-driving.md)
DP_BIN_S = 1.0     # DP time bin (s); 0.5 s changed the optimum by < 1 % (seed 4) at 2x the cost


class DpInfeasible(RuntimeError):
    """No DP trajectory fits the eco trip's windows and time (its note says what was tried)."""


def trip_windows(run, *, truth: bool = True, queues: bool = True):
    """The queue-aware green windows of a corridor trip (trip clock), per intersection, by the
    planner's window rule from the signal plans and SUMO's ground-truth queue at each green
    start (the DP benchmark's perfect knowledge); ``queues=False``: the plain signal windows."""
    src = run.source
    corr = src.traffic.corridor
    qp = QueueParams(lanes=corr.params.main_lanes, free_speed_mps=corr.speed_limit_mps)
    out = []
    for k, it in enumerate(trip_intersections(src.traffic)):
        q_of = truth_queue_of(src, it.plan, k, qp) if (queues and truth) else None
        ws = green_windows(it.id, it.position_m, it.plan, 0.0, MAX_TRIP_S, q_of)
        out.append((it.position_m, [(w.start_s, w.end_s) for w in ws]))
    return out


def corridor_trip_payload(run, *, windows: bool = True) -> dict | None:
    """What the tasks that need a corridor trip take from it (JSON-ready): its 1 Hz speed
    trace (the eco trajectory; the trace a followed-trajectory task drives), its time, the
    corridor's length and limit, and (``windows``: for the DP optima at the trip's time) the
    windows from SUMO's true queues and the plain signal windows."""
    src = run.source
    if getattr(src, "traffic", None) is None or run.trace is None:
        return None
    corr = src.traffic.corridor
    t, v, _ = trace_1hz(run.trace)
    out = {"t_s": t.tolist(), "v_mps": v.tolist(), "travel_time_s": float(run.summary["duration_s"]),
           "length_m": float(corr.length_m), "v_lim_mps": float(corr.speed_limit_mps)}
    record = getattr(src, "brain_record", None)
    if record:  # the live brain's decisions (the A/A check drives them in the other arm)

        out["brain"] = encode_brain(record)
    if windows:
        out["windows_truth"] = trip_windows(run, queues=True)
        out["windows_signal"] = trip_windows(run, queues=False)
    return out


def dp_optimum(eco: dict, *, drivable: bool = True):
    """The DP optimum of an eco trip from its payload (``corridor_trip_payload``): ``drivable``, the
    planner's limits and no pulse-and-glide (``experiments.dp.drivable_profile``); else
    unconstrained (``optimal_profile``). Truth-queue windows at the eco trip's time first. The
    window rule counts the whole standing queue, and a car that is itself in that queue can
    leave earlier, so the rule may leave no trajectory within the eco trip's time; then the plain
    signal windows are used, and if SUMO let the ego through a yellow that the grid cannot
    match, the time is relaxed by 5 % steps. Returns ``(DpResult, note)``; the note says which
    was used ("infeasible" if none).

    The optimum ends at least as fast as the eco trip (its trace's last speed, down to the DP's
    speed grid): the corridor trips end at speed, and one that brakes to a stop at the end
    has no kinetic energy left over and charges its battery with it, which the SOC term of
    E_eq credits at 1 / eta_sys (a 15 m/s end is ~0.4 MJ in this plant)."""
    solve = drivable_profile if drivable else optimal_profile
    v_end = float(eco["v_mps"][-1]) if eco.get("v_mps") else 0.0
    v_end_min = min(np.floor(max(v_end, 0.0) / DP_DV_MPS) * DP_DV_MPS, float(eco["v_lim_mps"]))
    res = None
    for queues, slack in ((True, 1.0), (False, 1.0), (False, 1.05), (False, 1.10)):
        wins = [(pos, [tuple(w) for w in ws])
                for pos, ws in eco["windows_truth" if queues else "windows_signal"]]
        res = solve(eco["length_m"], 0.0, wins, eco["travel_time_s"] * slack,
                    v_lim_mps=eco["v_lim_mps"], ds_m=DP_DS_M, dv_mps=DP_DV_MPS, dt_bin_s=DP_BIN_S,
                    v_end_min_mps=v_end_min, dv_cruise_mps=DP_DV_CRUISE_MPS,
                    v_cruise_from_mps=DP_V_CRUISE_MPS)
        if res.feasible:
            note = ("truth-queue windows" if queues else "signal-only windows") + \
                (f", trip time +{round(100 * (slack - 1))} %" if slack > 1 else "")
            return res, note
    return res, "infeasible"


def unconstrained_benchmark(eco: dict, score: Callable[[DpResult], float]):
    """The unconstrained benchmark of an eco trip (payload as ``dp_optimum``): the best by
    ``score`` (the plant's E_eq of the candidate driven as a profile, the end state credited:
    ``experiments.tasks``) of the trajectories the DP proposes for the unconstrained problem:
    the unconstrained DP's own optimum and the drivable one's. The drivable rule only removes
    trajectories (same limits, windows, time and end speed), so the drivable optimum is a
    trajectory of the unconstrained problem too, and the benchmark is never worse than it in the
    plant: E_eq(unconstrained) <= E_eq(drivable) by construction. The DP alone does not give
    that: it optimises in its quasi-static model, which rewards the pulse-and-glide and the
    dither between grid speeds that the plant, driven through the driver model, does not
    (docs/eco-driving.md, "The DP benchmark").

    A candidate counts only at the unconstrained DP's rung of the window ladder (``dp_optimum``'s
    note: a drivable optimum found only with signal-only windows or more time is no trajectory
    of the stricter problem). Returns ``(DpResult, note, candidates)``: the chosen trajectory,
    its note ("..., plant-best: <name>"), and per candidate its name, note, E_eq (MJ, ``None``
    if infeasible or not at the rung) and whether it was chosen."""
    cands = []
    rung = None
    for name, drivable in (("unconstrained DP", False), ("drivable DP", True)):
        dp, note = dp_optimum(eco, drivable=drivable)
        ok = dp.feasible and dp.t_s.size >= 2 and (rung is None or note == rung)
        rung = note if (ok and rung is None) else rung
        cands.append({"name": name, "note": note, "dp": dp, "e_eq_mj": score(dp) if ok else None})
    scored = [c for c in cands if c["e_eq_mj"] is not None]
    best = min(scored, key=lambda c: c["e_eq_mj"]) if scored else cands[0]
    table = [{"name": c["name"], "note": c["note"], "e_eq_mj": c["e_eq_mj"], "chosen": c is best}
             for c in cands]
    if not scored:
        return best["dp"], "infeasible", table
    return best["dp"], f"{best['note']}, plant-best: {best['name']}", table


def check_seed_range(runs: int | None, seed: int, penetration: float | None = None) -> None:
    """The experiments' common arguments: ``runs`` >= 1, ``seed`` >= 0, ``penetration`` in
    (0, 1]; ``ValueError`` naming the first one that is not."""
    if runs is not None and runs < 1:
        raise ValueError("runs must be >= 1")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    if penetration is not None and not 0.0 < penetration <= 1.0:
        raise ValueError("penetration must be in (0, 1]")
