"""One corridor trip of the ego car in SUMO: normal (SUMO's human driver model, no advice) or
eco (the ego follows the EAD planner's preview, replanned at 1 Hz on each V2I frame; SUMO's car
following and signal logic still keep it from hitting cars or running reds)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ecoheat_core.planner.ead import EadPlanner, EadParams
from ecoheat_core.traffic.corridor import Corridor, build_network, load_corridor, planner_intersections
from ecoheat_core.traffic.queue import QueueParams, cycle_times
from ecoheat_core.traffic.sumo_sim import CorridorSim
from ecoheat_core.types import QueueEstimate

WARMUP_S = 360.0        # three cycles of background traffic before the ego departs
MAX_TRIP_S = 900.0      # give up after this (the ego would be stuck)
STEP_S = 0.5
STOP_BELOW_MPS = 0.5    # a stop: speed falls below this ...
REARM_ABOVE_MPS = 3.0   # ... after having been above this


def count_stops(v_mps: np.ndarray) -> int:
    stops, armed = 0, True
    for v in v_mps:
        if armed and v < STOP_BELOW_MPS:
            stops, armed = stops + 1, False
        elif v > REARM_ABOVE_MPS:
            armed = True
    return stops


def ego_depart_s(seed: int, cycle_s: float) -> float:
    """Seeded departure after the warm-up, uniform over one cycle (trips meet all phases)."""
    return WARMUP_S + float(np.random.default_rng(seed + 104729).uniform(0.0, cycle_s))


@dataclass
class TripResult:
    driving: str
    seed: int
    penetration: float
    t_s: np.ndarray          # 0 at departure, 1 s steps
    v_mps: np.ndarray
    x_m: np.ndarray
    travel_time_s: float
    stops: int
    depart_abs_s: float      # absolute simulation time of departure
    signals: list            # per intersection: id, position_m, cycle/green/yellow, offset (trip clock)
    windows_queue: dict = field(default_factory=dict)  # (iid, n) -> estimate at green start
    windows_truth: dict = field(default_factory=dict)  # (iid, n) -> SUMO truth at green start
    replan_ms: list = field(default_factory=list)  # only when run with a clock
    replans: int = 0
    invalid_plans: int = 0
    completed: bool = True
    strategies: list = field(default_factory=list)  # (t_s trip clock, first strategy)


def run_trip(driving: str, seed: int, *, penetration: float = 0.3, corridor: Corridor | None = None,
             files=None, params: EadParams | None = None, use_queues: bool = True,
             clock: Callable[[], float] | None = None) -> TripResult:
    """Drive one trip. ``driving``: "normal" or "eco". Deterministic in ``seed``.

    ``clock`` (e.g. ``time.perf_counter``, passed in by a benchmark) times each replan into
    ``replan_ms``; the core itself reads no wall clock."""
    if driving not in ("normal", "eco"):
        raise ValueError(f"driving must be 'normal' or 'eco', got {driving!r}")
    corr = corridor or load_corridor()
    files = files or build_network(corr)
    inters = planner_intersections(corr, files)
    dep = ego_depart_s(seed, corr.params.cycle_s)
    end_s = dep + MAX_TRIP_S
    qp = QueueParams(lanes=corr.params.main_lanes, free_speed_mps=corr.speed_limit_mps)
    planner = EadPlanner(inters, speed_limit_mps=corr.speed_limit_mps, trip_end_m=corr.length_m,
                         params=params, queue_params=qp, use_queues=use_queues)
    sim = CorridorSim(corr, seed=seed, end_s=end_s, step_s=STEP_S, penetration=penetration,
                      ego=driving, ego_depart_s=dep, files=files)
    wq: dict[tuple[str, int], QueueEstimate] = {}
    wt: dict[tuple[str, int], QueueEstimate] = {}
    replan_ms: list[float] = []
    strategies = []
    invalid = 0
    n_replans = 0
    preview = None
    sim.start()
    try:
        while sim.t_s < end_s - 1e-9:
            sim.step()
            now = sim.t_s
            if sim.ego_arrived_s is not None:
                break
            if abs(now - round(now)) < 1e-6:
                frame = sim.v2i_frame()
                planner.observe(frame)
                for k, it in enumerate(inters):
                    n = planner.estimator.current_cycle(it.id)
                    if n is None:
                        continue
                    _, t_g, _ = cycle_times(it.plan, n)
                    if 0.0 <= now - t_g < 1.0 + 1e-6 and (it.id, n) not in wq:
                        wq[(it.id, n)] = planner.estimator.predict(it.id, n)
                        # Ground truth at green start, for the DP's perfect-knowledge windows.
                        L = float(sim.truth.queue_m[-1][k])
                        qp_ = planner.estimator.p
                        end = t_g + (qp_.lost_time_s + L / qp_.jam_spacing_m / qp_.q_sat_vps
                                     if L > 0.5 else 0.0)
                        wt[(it.id, n)] = QueueEstimate(intersection_id=it.id, t_s=now,
                                                       queue_length_m=L, discharge_end_s=end)
                st = sim.ego_state()
                if driving == "eco" and st is not None:
                    c0 = clock() if clock is not None else 0.0
                    preview = planner.plan(now, st[0], st[1], frame)
                    if clock is not None:
                        replan_ms.append(1e3 * (clock() - c0))
                    invalid += 0 if preview.valid else 1
                    n_replans += 1
                    strategies.append((now - dep, preview.strategy))
            if driving == "eco" and preview is not None:
                sim.command_ego_speed(preview.speed_at(sim.t_s + STEP_S))
    finally:
        sim.close()
    tr = np.asarray(sim.ego_trace, dtype=float)
    completed = sim.ego_arrived_s is not None
    if tr.size == 0:
        raise RuntimeError(f"ego never departed (seed {seed})")
    t_abs = tr[:, 0]
    t0 = sim.ego_departed_s if sim.ego_departed_s is not None else t_abs[0]
    t_rel = t_abs - t0
    grid = np.arange(0.0, math.floor(t_rel[-1]) + 1.0, 1.0)
    v = np.interp(grid, t_rel, tr[:, 2])
    x = np.interp(grid, t_rel, tr[:, 1])
    signals = [{"id": it.id, "position_m": it.position_m, "cycle_s": it.plan.cycle_s,
                "green_s": it.plan.green_s, "yellow_s": it.plan.yellow_s,
                "offset_s": (it.plan.offset_s - t0) % it.plan.cycle_s} for it in inters]
    return TripResult(driving=driving, seed=seed, penetration=penetration, t_s=grid, v_mps=v,
                      x_m=x, travel_time_s=float(t_rel[-1]), stops=count_stops(v),
                      depart_abs_s=float(t0), signals=signals, windows_queue=wq, windows_truth=wt,
                      replan_ms=replan_ms, replans=n_replans, invalid_plans=invalid,
                      completed=completed,
                      strategies=strategies)


def trip_windows(result: TripResult, corridor: Corridor | None = None, files=None, *,
                 truth: bool = True, queues: bool = True):
    """The queue-aware green windows of the trip (trip clock), per intersection, by the
    planner's window rule from the signal plans and the queues at each green start: SUMO's
    ground truth (``truth=True``, the DP benchmark's perfect knowledge) or the estimates."""
    from ecoheat_core.planner.windows import green_windows
    corr = corridor or load_corridor()
    files = files or build_network(corr)
    inters = planner_intersections(corr, files)
    t0 = result.depart_abs_s
    out = []
    for it in inters:
        def q_of(n, _id=it.id):
            return (result.windows_truth if truth else result.windows_queue).get((_id, n))
        ws = green_windows(it.id, it.position_m, it.plan, t0, t0 + MAX_TRIP_S,
                           q_of if queues else None)
        out.append((it.position_m, [(w.start_s - t0, w.end_s - t0) for w in ws]))
    return out


__all__ = ["TripResult", "run_trip", "trip_windows", "count_stops"]
