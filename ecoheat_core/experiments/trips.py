"""The experiments' trips: each one is a run of the product's loop (``loop.run.run_trip``) named
by its parameters, with its tick log kept on request so that any reported trip replays."""

from __future__ import annotations

import bisect
import dataclasses
from pathlib import Path

import numpy as np

from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.run import TripRun, profile_params, run_trip  # noqa: F401

TICK_LOG_SUFFIX = ".jsonl.gz"


def trip_key(params: RunParams) -> str:
    """A short, file-safe name of a trip (its full key is the parameters in its log header)."""
    parts = [params.scenario]
    if params.scenario == "corridor":
        parts.append(params.driving)
    elif params.profile:
        parts.append(Path(params.profile).stem)
    parts += [params.heating, f"{params.ambient_c:+g}C", f"seed{params.seed}"]
    return "-".join(p.replace("/", "_") for p in parts)


def run_keyed(params: RunParams, *, out_dir: str | Path | None = None, key: str | None = None,
              record_trace: bool = False) -> TripRun:
    """One trip through the loop; with ``out_dir`` its tick log is ``out_dir/ticks/KEY.jsonl.gz``
    (the summary's ``tick_log``)."""
    log = None
    if out_dir is not None:
        log = Path(out_dir) / "ticks" / f"{key or trip_key(params)}{TICK_LOG_SUFFIX}"
    return run_trip(params, log_path=log, record_trace=record_trace)


def corridor_params(driving: str, seed: int, *, ambient_c: float = -5.0,
                    heating: str = "constant", penetration: float = RunParams.penetration,
                    cold_start: bool = False, soak_min: float | None = None) -> RunParams:
    return RunParams(scenario="corridor", driving=driving, seed=seed, ambient_c=ambient_c,
                     heating=heating, penetration=penetration, cold_start=cold_start,
                     soak_min=soak_min)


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
    from ecoheat_core.types import QueueEstimate

    truth = source.truth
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


def with_(params: RunParams, **changes) -> RunParams:
    return dataclasses.replace(params, **changes)


def eco_trajectory_profile(seed: int = 0) -> tuple[tuple[np.ndarray, np.ndarray], str]:
    """The corridor eco-trajectory: the plant's speed on the eco corridor trip of ``seed``
    through the loop, at 1 s. Returns ((t_s, v_mps), source)."""
    trip = run_keyed(corridor_params("eco", seed), record_trace=True)
    t, v, _ = trace_1hz(trip.trace)
    return (t, v), f"corridor eco-trajectory (seed {seed})"


def pool_map(fn, items, workers: int, *, progress: bool = False, desc: str = "",
             unit: str = "trip"):
    """``fn`` over ``items`` in ``workers`` processes (one SUMO per process: libsumo runs one
    simulation per process), results in order; serial when ``workers`` is 1. ``progress``: a
    tqdm bar of the items done."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc, unit=unit)
    try:
        return _map(fn, items, workers, bar)
    finally:
        if bar is not None:
            bar.close()


def _map(fn, items, workers: int, bar):
    if workers <= 1 or len(items) <= 1:
        out = []
        for it in items:
            out.append(fn(it))
            if bar is not None:
                bar.update(1)
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    results = [None] * len(items)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(fn, it): i for i, it in enumerate(items)}
        for f in as_completed(futs):
            results[futs[f]] = f.result()
            if bar is not None:
                bar.update(1)
    return results
