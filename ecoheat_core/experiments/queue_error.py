"""Queue-estimator experiment: its error against SUMO's ground truth by penetration rate.

The corridor runs once in SUMO (background traffic only, seeded) with every eastbound vehicle
logged; the V2I frames are then replayed at each penetration (the connected sets are nested:
``sumo_sim.frame_at_penetration``) into a fresh ``ShockwaveQueueEstimator``. Scores, after a
300 s warm-up:

* ``queue_now_*``: the standing queue now, every second;
* ``cycle_max_*``: the cycle's maximum queue, as forecast at green start;
* ``green_start_*``: the standing queue at green start, as forecast ``GREEN_LEAD_S`` before
  (what the green windows use), with its bias.

MAE in m, the relative error ``*_rel_pct`` (issue 11: the mean absolute error over the samples
with a true queue of at least one vehicle, ``ONE_CAR_M``, divided by the mean true queue of those
samples) and the mean absolute relative error ``*_mare_pct`` (over true queues of at least 15 m);
samples where both queues are under one car (7 m) are skipped.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
from tqdm import tqdm

from ecoheat_core.experiments.trips import check_seed_range
from ecoheat_core.planner.queue import QueueParams, ShockwaveQueueEstimator
from ecoheat_core.stats import pair_statistics
from ecoheat_core.traffic.corridor import (
    build_network,
    load_corridor,
    planner_intersections,
)
from ecoheat_core.traffic.sumo_sim import CorridorSim, frame_at_penetration

PENETRATIONS = (0.1, 0.25, 0.5, 1.0)
GREEN_LEAD_S = 30.0  # lead time of the green-start forecast
WARM_S = 300.0       # scoring starts after this (SUMO time)
MIN_QUEUE_M = 7.0    # samples where both queues are shorter (about one car) are skipped
REL_MIN_M = 15.0     # relative errors over true queues of at least this
ONE_CAR_M = 5.0      # a true queue of at least one vehicle (one stopped car: ~5 m behind the line)


def _record(corr, files, *, seed: int, duration_s: float, progress: bool):
    """One SUMO run with all vehicles as probes: the 1 Hz frames with their raw probe rows,
    and the ground-truth queue log."""
    sim = CorridorSim(corr, seed=seed, end_s=duration_s, files=files, penetration=1.0,
                      record_probes=True)
    bar = None
    if progress:
        bar = tqdm(total=int(duration_s), desc="queue-error SUMO", unit="s")
    frames = []
    sim.start()
    try:
        while sim.t_s < duration_s - 1e-6:
            sim.step()
            if abs(sim.t_s - round(sim.t_s)) < 1e-6:
                row0 = len(sim.probes.rows)
                f = sim.v2i_frame()
                frames.append((f, sim.probes.rows[row0:]))
                if bar is not None:
                    bar.update(1)
    finally:
        sim.close()
        if bar is not None:
            bar.close()
    return frames, np.asarray(sim.truth.t_s), np.asarray(sim.truth.queue_m)


def _mean(x, scale=1.0):
    return round(scale * float(np.mean(x)), 2) if x else float("nan")


def _rel(pairs) -> float:
    """MAE over the samples with a true queue of at least one car / their mean true queue, %."""
    err, true, _ = _rel_sums(pairs)
    return round(100.0 * err / true, 1) if true > 0.0 else float("nan")


def _rel_sums(pairs) -> tuple[float, float, int]:
    """The sums behind ``_rel``: (absolute error, true queue, samples) over the samples with a
    true queue of at least one car (a multi-seed run pools them)."""
    e = [(abs(est - tru), tru) for est, tru in pairs if tru >= ONE_CAR_M]
    return float(sum(a for a, _ in e)), float(sum(b for _, b in e)), len(e)


def _score(frames, t_truth, q_truth, inters, pen: float, params: QueueParams) -> dict:
    """Replay the frames at penetration ``pen`` into a fresh estimator and score it."""
    est = ShockwaveQueueEstimator(inters, params)
    forecasts = {}  # (k, n) -> forecast of the cycle's max queue at green start
    green_fc = {}   # (k, n) -> forecast of the standing queue at green start, GREEN_LEAD_S ahead
    now_err, now_rel, now_pairs = [], [], []
    for i, (f, rows) in enumerate(frames):
        est.update(frame_at_penetration(f, rows, pen))
        for k, it in enumerate(inters):
            n = est.current_cycle(it.id)
            if n is None:
                continue
            _, t_g, _ = it.plan.cycle_times(n)
            if f.t_s >= t_g and (k, n) not in forecasts and f.t_s - t_g < 1.5:
                forecasts[(k, n)] = est.predict(it.id, n, kind="max").queue_length_m
            if 0.0 <= t_g - f.t_s - GREEN_LEAD_S < 1.0 and (k, n) not in green_fc:
                green_fc[(k, n)] = est.predict(it.id, n, kind="green").queue_length_m
            if f.t_s >= WARM_S:
                L_true = float(q_truth[i, k])
                L_est = est.current_queue_m(it.id)
                if max(L_true, L_est) >= MIN_QUEUE_M:
                    now_err.append(abs(L_est - L_true))
                    now_pairs.append((L_est, L_true))
                    if L_true >= REL_MIN_M:
                        now_rel.append(abs(L_est - L_true) / L_true)

    errs, rels, max_pairs = [], [], []
    for (k, n), L_est in forecasts.items():
        t_r, t_g, t_ge = inters[k].plan.cycle_times(n)
        if t_r < WARM_S or t_ge + 5 > t_truth[-1]:
            continue
        m = (t_truth >= t_r) & (t_truth <= t_ge)
        L_true = float(q_truth[m, k].max()) if m.any() else 0.0
        if max(L_true, L_est) < MIN_QUEUE_M:
            continue
        errs.append(abs(L_est - L_true))
        max_pairs.append((L_est, L_true))
        if L_true >= REL_MIN_M:
            rels.append(abs(L_est - L_true) / L_true)

    g_err, g_rel, g_bias, g_pairs = [], [], [], []
    for (k, n), L_est in green_fc.items():
        t_r, t_g, t_ge = inters[k].plan.cycle_times(n)
        if t_r < WARM_S or t_g + 1 > t_truth[-1]:
            continue
        L_true = float(q_truth[int(np.searchsorted(t_truth, t_g)), k])
        if max(L_true, L_est) < MIN_QUEUE_M:
            continue
        g_err.append(abs(L_est - L_true))
        g_bias.append(L_est - L_true)
        g_pairs.append((L_est, L_true))
        if L_true >= REL_MIN_M:
            g_rel.append(abs(L_est - L_true) / L_true)

    rel_err, rel_true, rel_n = _rel_sums(now_pairs)
    return {
        "queue_now_rel_abs_err_sum_m": rel_err, "queue_now_rel_true_sum_m": rel_true,
        "queue_now_rel_samples": rel_n,
        "queue_now_mae_m": _mean(now_err), "queue_now_rel_pct": _rel(now_pairs),
        "queue_now_mare_pct": _mean(now_rel, 100.0), "queue_now_samples": len(now_err),
        "cycle_max_mae_m": _mean(errs), "cycle_max_rel_pct": _rel(max_pairs),
        "cycle_max_mare_pct": _mean(rels, 100.0), "cycles": len(errs),
        "green_start_mae_m": _mean(g_err), "green_start_rel_pct": _rel(g_pairs),
        "green_start_mare_pct": _mean(g_rel, 100.0),
        "green_start_bias_m": _mean(g_bias), "green_start_cycles": len(g_err)}


def run(*, seed: int = 0, progress: bool = False, penetrations=PENETRATIONS,
        duration_s: float = 1500.0, corridor=None, params: QueueParams | None = None) -> dict:
    """Scores per penetration, keyed ``"10%"``, ``"25%"``, ... (see the module docstring).
    Deterministic in ``seed``; ``params`` default to the corridor's lane count."""
    corr = corridor or load_corridor()
    files = build_network(corr)
    inters = planner_intersections(corr, files)
    frames, t_truth, q_truth = _record(corr, files, seed=seed, duration_s=duration_s,
                                       progress=progress)
    qp = params or QueueParams(lanes=corr.params.main_lanes)
    return {f"{round(pen * 100)}%": _score(frames, t_truth, q_truth, inters, pen, qp)
            for pen in penetrations}


SEED_STATS = ("queue_now_rel_pct", "queue_now_mae_m", "green_start_mae_m", "green_start_rel_pct",
              "green_start_bias_m", "cycle_max_rel_pct")  # summarised over seeds


def _one_seed(kw: dict) -> dict:
    return run(**kw)


def run_seeds(*, seed: int = 0, runs: int = 1, workers: int | None = None, progress: bool = False,
              penetrations=PENETRATIONS, duration_s: float = 1500.0) -> dict:
    """``run`` for seeds ``seed .. seed + runs - 1`` (one SUMO run each, in worker processes,
    one per core by default). Per penetration: each of ``SEED_STATS`` over the seeds (mean, std,
    95 % bootstrap CI, median, min, max); the standing queue's relative
    error also pooled over every seed's samples (``queue_now_rel_pct_pooled``); the green-start
    forecast's error at the highest penetration over that at the lowest, by seed and of the
    means (issue 11: at most 0.5). ``per_seed``: each seed's ``run`` result."""
    check_seed_range(runs, seed)
    build_network(load_corridor())  # once, before the workers read it
    seeds = list(range(seed, seed + runs))
    kws = [{"seed": s, "penetrations": penetrations, "duration_s": duration_s} for s in seeds]
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(seeds)))
    bar = None
    if progress:
        bar = tqdm(total=len(seeds), desc="queue-error seeds", unit="seed")
    results = []
    with ProcessPoolExecutor(n_workers, mp_context=get_context("spawn")) as pool:
        for r in pool.map(_one_seed, kws):
            results.append(r)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    by_pen = {}
    for pen_key in results[0]:
        stats = {}
        for metric in SEED_STATS:
            xs = np.array([r[pen_key][metric] for r in results], float)
            xs = xs[np.isfinite(xs)]
            if not xs.size:
                continue
            st = pair_statistics(xs)
            stats[metric] = {"mean": st["mean"], "std": st["std"], "ci95": st["ci95"],
                             "median": st["median"], "min": float(xs.min()), "max": float(xs.max())}
        err = sum(r[pen_key]["queue_now_rel_abs_err_sum_m"] for r in results)
        true = sum(r[pen_key]["queue_now_rel_true_sum_m"] for r in results)
        stats["queue_now_rel_pct_pooled"] = round(100.0 * err / true, 1) if true > 0 else float("nan")
        by_pen[pen_key] = stats
    lo, hi = next(iter(results[0])), list(results[0])[-1]
    ratio = [r[hi]["green_start_mae_m"] / r[lo]["green_start_mae_m"] for r in results
             if r[lo]["green_start_mae_m"] > 0]
    return {"seeds": seeds, "by_penetration": by_pen,
            "green_start_mae_ratio": {"of": f"{hi} / {lo}", "by_seed": [round(x, 3) for x in ratio],
                                      "seeds_at_most_half": int(sum(x <= 0.5 for x in ratio)),
                                      "of_means": round(float(np.mean([r[hi]["green_start_mae_m"] for r in results])
                                                              / np.mean([r[lo]["green_start_mae_m"] for r in results])), 3)},
            "per_seed": {str(s): r for s, r in zip(seeds, results)}}


def queue_error_by_penetration(penetrations=PENETRATIONS, **kw) -> dict:
    """``run`` with the penetrations first (the former ``traffic.queue`` signature)."""
    return run(penetrations=penetrations, **kw)
