"""Run a grid: a task graph on a process pool (``local``) or on dask.distributed (``dask``: a
LocalCluster of processes, or an existing scheduler), results as Parquet, one row per trip.

- Each finished task writes ``OUT/rows/KEY.parquet`` at once (by rename: no half-written file), so
  a sweep killed at any point reruns only what is missing (and what failed); a corridor eco trip also writes the
  payload its dependents need (``OUT/payload/KEY.json``).
- A failing task is a row with ``status = "failed"`` and its reason; the sweep goes on.
- A task whose worker dies is retried once, then recorded as failed ("its worker died, twice").
  ``local``: the pool is replaced and every task it held is retried alone in a pool of one.
  ``dask``: the scheduler counts a death against every task the dead worker held (running, or
  assigned to it and waiting); the LocalCluster's scheduler is started with
  ``distributed.scheduler.allowed-failures = 1``, so a task's second such death is dask's
  ``KilledWorker``, recorded as failed with its reason (and its dependents with it). An external
  scheduler (``scheduler=``) applies its own ``allowed-failures`` (dask's default: 3, so four
  attempts); start it with ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1`` for one retry.
- At the end: ``OUT/results.parquet`` (every row), ``OUT/summary.json`` and ``summary.md`` (the
  savings against the grid's baseline, mean and 95 % CI over seeds), and figures (saving vs
  penetration and vs ambient) as 300 dpi PNG and SVG.
- An experiment's grid run with its spec (``experiment=``, the ``EXPERIMENT`` of the
  experiment's module) also gives that experiment's result: ``spec.aggregate`` over the rows,
  written as ``OUT/result.json`` (the JSON ``ecoheat experiment`` prints), and its figures.
  ``run_experiment`` is how the experiments' ``run()`` use it.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import tempfile
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from ecoheat_core.stats import pair_statistics
from ecoheat_core.sweep.grid import AXES, Grid, Task, parse_grid
from ecoheat_core.sweep import tasks
from ecoheat_core.sweep.tasks import load_payload, run_task, save_payload

EXECUTORS = ("local", "dask")


def column_types() -> dict:
    """The Parquet columns' fixed types (docs/scaling.md, "Results"), whatever the values."""
    s, f, i, b = pa.string(), pa.float64(), pa.int64(), pa.bool_()
    return {"key": s, "trip": s, "depends_on": s, "status": s, "error": s, "traceback": s,
            "tick_log": s, "record": s, "code": s, "wall_s": f, "seed": i, "ambient_c": f, "heating": s,
            "driving": s, "penetration": f, "cold_start": b, "soak_min": f, "profile": s,
            "trip_seed": i, "extend_stop_s": f}


class SweepError(RuntimeError):
    """The sweep cannot run (e.g. the scheduler cannot be reached); the message says why."""


# ---------------------------------------------------------------- rows on disk
def _row_path(out: Path, key: str) -> Path:
    return out / "rows" / f"{key}.parquet"


def write_row(out: Path, row: dict) -> None:
    d = out / "rows"
    d.mkdir(parents=True, exist_ok=True)
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
             for k, v in row.items()}
    tmp = d / f".{row['key']}.parquet.tmp"
    pq.write_table(pa.Table.from_pylist([clean]), tmp)
    tmp.replace(_row_path(out, row["key"]))


def done_keys(out: Path, code: str | None = None) -> set[str]:
    """The keys of the tasks done: a row with ``status = "ok"`` made by this code (its ``code``
    fingerprint, ``tasks.code_fingerprint``; ``code`` to compare with another). A failed task's
    row, or one the code has changed since, is replaced when a rerun runs the task again."""
    want = code or tasks.code_fingerprint()
    d = out / "rows"
    if not d.is_dir():
        return set()
    keys = set()
    for p in d.glob("*.parquet"):
        if "code" not in pq.read_schema(p).names:  # a row from before rows carried it
            continue
        row = pq.read_table(p, columns=["status", "code"]).to_pylist()[0]
        if row["status"] == "ok" and row["code"] == want:
            keys.add(p.stem)
    return keys


def read_rows(out: Path) -> list[dict]:
    rows = []
    for p in sorted((out / "rows").glob("*.parquet")):
        rows.extend(pq.read_table(p).to_pylist())
    return rows


# ---------------------------------------------------------------- executors
@dataclass
class _Job:
    out: Path
    keep_logs: bool
    experiment: object = None  # the grid's experiment spec (picklable: a module-level object)
    trips: object = None  # the grid's trip catalog (``sweep.trips``; likewise)

    def __call__(self, task: Task, payload: dict | None) -> dict:
        return run_task(task, payload, out_dir=str(self.out), keep_logs=self.keep_logs,
                        experiment=self.experiment, trips=self.trips)


def _run_local(tasks: list[Task], job: _Job, workers: int, on_done) -> None:
    """A process pool (spawned: each worker its own SUMO), dependencies first. When a worker
    dies the pool is replaced, and every task it held is retried once on its own in a pool of
    one (so that a death is the task's): a task whose worker dies there too is recorded as
    failed."""
    def new_pool(n: int):
        return ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"))

    waiting = {t.key: t for t in tasks}
    deps_done = done_keys(job.out)
    running: dict = {}  # future -> (task, alone)
    suspects: list[Task] = []  # held by a pool whose worker died: retried alone
    pools = {"main": new_pool(workers), "alone": None}

    def submit(t: Task, alone: bool = False) -> None:
        payload = load_payload(job.out, t.depends_on) if t.depends_on else None
        running[pools["alone" if alone else "main"].submit(job, t, payload)] = (t, alone)

    def launch_ready() -> None:
        for key in list(waiting):
            t = waiting[key]
            if t.depends_on is None or t.depends_on in deps_done:
                del waiting[key]
                submit(t)
        if suspects and not any(alone for _, alone in running.values()):
            pools["alone"] = pools["alone"] or new_pool(1)
            submit(suspects.pop(0), alone=True)

    def finish(t: Task, res: dict) -> None:
        on_done(t, res)
        deps_done.add(t.key)

    try:
        launch_ready()
        while running:
            fin, _ = wait(running, return_when=FIRST_COMPLETED)
            main_broke = False
            for f in fin:
                t, alone = running.pop(f)
                try:
                    res = f.result()
                except BrokenProcessPool as exc:  # a worker died
                    if not alone:
                        main_broke = True
                        suspects.append(t)
                        continue
                    pools["alone"].shutdown(wait=False)
                    pools["alone"] = None
                    res = {"row": _failed_row(t, _worker_died(2, str(exc))), "payload": None}
                except Exception as exc:  # e.g. a result that does not pickle
                    res = {"row": _failed_row(t, f"{type(exc).__name__}: {exc}"), "payload": None}
                finish(t, res)
            if main_broke:  # a fresh pool; what the dead one held is retried alone
                for f, (t, alone) in list(running.items()):
                    if not alone:
                        del running[f]
                        suspects.append(t)
                pools["main"].shutdown(wait=False, cancel_futures=True)
                pools["main"] = new_pool(workers)
            launch_ready()
    finally:
        for pool in pools.values():
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
    for t in waiting.values():  # a dependency that never finished
        on_done(t, {"row": _failed_row(t, f"dependency {t.depends_on} did not finish"),
                    "payload": None})


# the LocalCluster's scheduler: a task whose worker dies is retried once (dask's default: 3 times)
LOCAL_CLUSTER_CONFIG = {"distributed.scheduler.allowed-failures": 1}


def _dask_client(scheduler: str | None, workers: int) -> tuple:
    """``(client, cluster)``: a client of the scheduler at ``scheduler`` (``cluster`` None), or
    of a new LocalCluster of ``workers`` processes, one thread each; ``SweepError`` when neither
    can be had."""
    try:
        # lazy: dask (heavy: only for --executor dask)
        import dask

        # lazy: dask.distributed (heavy: only for --executor dask)
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise SweepError(f"--executor dask needs dask.distributed: {exc}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="3s"), None
        except Exception as exc:
            raise SweepError(f"cannot reach the dask scheduler at {scheduler}: "
                             f"{type(exc).__name__}: {exc}") from None
    cluster = None
    try:
        with dask.config.set(LOCAL_CLUSTER_CONFIG):  # read when the scheduler starts
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
        return Client(cluster), cluster
    except Exception as exc:
        if cluster is not None:
            cluster.close()
        raise SweepError(f"cannot start the dask cluster: {type(exc).__name__}: {exc}") from None


def _run_dask(tasks: list[Task], job: _Job, client, on_done) -> None:
    # lazy: dask.distributed (heavy: only for --executor dask)
    from distributed import KilledWorker, as_completed

    futures, by_key = {}, {}
    done = done_keys(job.out)
    for t in tasks:  # dependencies come first in the list
        if t.depends_on is not None and t.depends_on in by_key:
            fut = client.submit(_run_dependent, job, t, by_key[t.depends_on], key=f"t-{t.key}",
                                retries=1, pure=False)
        else:
            payload = load_payload(job.out, t.depends_on) if t.depends_on in done else None
            fut = client.submit(job, t, payload, key=f"t-{t.key}", retries=1, pure=False)
        futures[fut] = t
        by_key[t.key] = fut
    for fut in as_completed(list(futures)):
        t = futures[fut]
        try:
            res = fut.result()
        except KilledWorker as exc:  # its worker (or its dependency's) died, once too often
            why = _worker_died(exc.allowed_failures + 1, f"dask KilledWorker: {exc}")
            if exc.task != fut.key:
                why = f"dependency {t.depends_on} failed: {why}"
            res = {"row": _failed_row(t, why), "payload": None}
        except Exception as exc:  # retried once already
            res = {"row": _failed_row(t, f"{type(exc).__name__}: {exc}"), "payload": None}
        on_done(t, res)


def _worker_died(times: int, detail: str) -> str:
    """The reason of a task whose worker died ``times`` times (every executor's words)."""
    return f"its worker died, {'twice' if times == 2 else f'{times} times'}: {detail}"


def _run_dependent(job: _Job, task: Task, dep_result: dict) -> dict:
    return job(task, dep_result.get("payload"))


def _failed_row(t: Task, why: str) -> dict:
    return {"key": t.key, "trip": t.trip, "depends_on": t.depends_on, **t.as_dict(),
            "status": "failed", "error": why, "wall_s": 0.0, "tick_log": None, "record": None,
            "code": tasks.code_fingerprint()}


# ---------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    out: Path
    rows: list[dict]
    ran: int
    skipped: int
    failed: int
    wall_s: float
    timing: dict
    summary: dict
    result: dict | None = None  # the experiment's result (an experiment's grid)


BULKY_KEYS = ("figure_data", "traces")  # kept for the figures, not in result.json


def result_json(result: dict) -> str:
    """An experiment's result as ``result.json`` holds it (and ``ecoheat experiment --json``
    prints it): without the bulky figure data, non-finite numbers as null."""
    return json.dumps(jsonable({k: v for k, v in result.items() if k not in BULKY_KEYS}),
                      indent=2) + "\n"


def jsonable(x):
    """``x`` with numpy scalars as Python numbers and non-finite floats as ``None`` (JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if hasattr(x, "item"):
        return jsonable(x.item())
    return x


def run_sweep(grid: Grid, out: str | Path, *, executor: str = "local", scheduler: str | None = None,
              workers: int | None = None, keep_logs: bool = False, progress: bool = False,
              figures: bool = True, experiment=None) -> SweepResult:
    """Run ``grid`` into ``out`` (see the module docstring). ``experiment``: the spec of the
    experiment the grid names (required then, refused otherwise); its result comes back in
    ``SweepResult.result`` and goes to ``OUT/result.json``."""
    if (grid.experiment is None) != (experiment is None) or (
            experiment is not None and experiment.name != grid.experiment):
        raise SweepError(f"grid {grid.name!r} names experiment {grid.experiment!r}; "
                         f"given {getattr(experiment, 'name', None)!r}")
    if executor not in EXECUTORS:
        raise SweepError(f"unknown executor {executor!r} (known: {', '.join(EXECUTORS)})")
    if scheduler and executor != "dask":
        raise SweepError("--scheduler needs --executor dask")
    out = Path(out)
    all_tasks = grid.tasks()
    done = done_keys(out)
    todo = [t for t in all_tasks if t.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    timing = {"cluster_start_s": 0.0}
    w0 = time.perf_counter()
    client = cluster = None
    if todo and executor == "dask":  # before anything is written: an unreachable scheduler
        client, cluster = _dask_client(scheduler, workers)
        timing["cluster_start_s"] = time.perf_counter() - w0
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "grid.json").write_text(json.dumps(_grid_doc(grid), indent=2) + "\n")
        bar = None
        if progress:
            bar = tqdm(total=len(todo), desc=f"sweep {grid.name}", unit="trip")
        counts = {"ran": 0}

        def on_done(t: Task, res: dict) -> None:
            write_row(out, res["row"])
            if res.get("payload") is not None:
                save_payload(out, t.key, res["payload"])
            counts["ran"] += 1
            if bar is not None:
                bar.update(1)

        if todo:
            job = _Job(out=out, keep_logs=keep_logs, experiment=experiment, trips=grid.trips)
            if client is None:
                _run_local(todo, job, workers, on_done)
            else:
                _run_dask(todo, job, client, on_done)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    wall = time.perf_counter() - w0  # the cluster's start-up and shut-down included
    if bar is not None:
        bar.close()
    rows = read_rows(out)
    _write_results(out, rows)
    summary = summarize(grid, rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False,
                                                 default=str) + "\n")
    (out / "summary.md").write_text(summary_table(summary) + "\n")
    if figures:
        grid.trips.write_figures(summary, out)
    result = None
    if experiment is not None:
        keys = {t.key for t in all_tasks}  # the grid's own rows (OUT may hold others' too)
        result = experiment.aggregate(grid, [r for r in rows if r["key"] in keys],
                                      {"workers": workers, "wall_s": wall})
        (out / "result.json").write_text(result_json(result))
        if figures and hasattr(experiment, "write_figures"):
            experiment.write_figures(result, out)
    return SweepResult(out=out, rows=rows, ran=counts["ran"], skipped=len(all_tasks) - len(todo),
                       failed=sum(r["status"] != "ok" for r in rows), wall_s=wall, timing=timing,
                       summary=summary, result=result)


def _grid_doc(grid: Grid) -> dict:
    """The grid as run (``OUT/grid.json``); ``metrics`` only when the grid names some."""
    doc = {"name": grid.name, "trip": grid.trip, "axes": grid.axes, "baseline": grid.baseline,
           "experiment": grid.experiment, "depends_on": grid.depends_on}
    if grid.metrics:
        doc["metrics"] = list(grid.metrics)
    return doc


def run_experiment(grid: Grid, experiment, *, out_dir: str | Path | None = None,
                   workers: int | None = None, progress: bool = False,
                   figures: bool = False) -> dict:
    """An experiment's grid on the local executor, its result (what ``ecoheat sweep`` on that
    grid writes as ``result.json``). ``out_dir``: the sweep's folder there (rows, Parquet,
    every trip's tick log; a rerun resumes); else a temporary one, no tick logs."""
    if out_dir is not None:
        return run_sweep(grid, out_dir, workers=workers, keep_logs=True, progress=progress,
                         figures=figures, experiment=experiment).result
    with tempfile.TemporaryDirectory(prefix=f"ecoheat-{grid.name}-") as d:
        return run_sweep(grid, d, workers=workers, progress=progress, figures=False,
                         experiment=experiment).result


def _write_results(out: Path, rows: list[dict]) -> None:
    if not rows:
        return
    cols = sorted({k for r in rows for k in r})
    table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows])
    for name, typ in column_types().items():
        if name in table.column_names and table.schema.field(name).type != typ:
            table = table.set_column(table.column_names.index(name), name,
                                     table[name].cast(typ))
    tmp = out / ".results.parquet.tmp"
    pq.write_table(table, tmp)
    tmp.replace(out / "results.parquet")


# ---------------------------------------------------------------- savings
COMPARED = ("heating", "driving")  # axes a baseline may fix
GROUP_AXES = ("trip", *(a for a in AXES if a != "seed"))  # a metric group: all but the seed


def summarize(grid: Grid, rows: list[dict]) -> dict:
    """Savings of every row against the baseline row of the same settings and seed (the
    baseline fixes one axis, e.g. ``heating = "constant"``), E_eq per trip and per km; means
    and 95 % bootstrap CIs over the seeds, per combination of the other axes. A grid's
    ``metrics`` add ``metric_groups``: each metric's mean and 95 % CI over the seeds per trip and
    combination of the other axes (``_metric_groups``)."""
    ok = [r for r in rows if r["status"] == "ok" and r.get("e_eq_mj") is not None]
    base = grid.baseline or _default_baseline(grid)
    out = {"name": grid.name, "baseline": base, "tasks": len(rows),
           "failed": [{"key": r["key"], "error": r["error"]} for r in rows if r["status"] != "ok"],
           "groups": []}
    if grid.metrics:
        out["metrics"] = list(grid.metrics)
        out["metric_groups"] = _metric_groups(grid.metrics, [r for r in rows if r["status"] == "ok"])
    if not base:
        return out
    axis, bval = next(iter(base.items()))
    others = [a for a in AXES if a not in ("seed", axis)]
    index = {(tuple(r.get(a) for a in others), r.get("seed")): r for r in ok if r.get(axis) == bval}
    groups: dict = {}
    for r in ok:
        if r.get(axis) == bval:
            continue
        b = index.get((tuple(r.get(a) for a in others), r.get("seed")))
        if b is None:
            continue
        g = tuple((a, r.get(a)) for a in (axis, *others))
        s = 100.0 * (1.0 - r["e_eq_mj"] / b["e_eq_mj"])
        s_km = 100.0 * (1.0 - (r["e_eq_mj"] / r["distance_m"]) / (b["e_eq_mj"] / b["distance_m"])) \
            if r.get("distance_m") and b.get("distance_m") else None
        groups.setdefault(g, {"saving": [], "saving_km": []})
        groups[g]["saving"].append(s)
        if s_km is not None:
            groups[g]["saving_km"].append(s_km)
    for g, v in sorted(groups.items(), key=lambda kv: repr(kv[0])):
        st = pair_statistics(v["saving"])
        row = {**dict(g), "pairs": st["n"], "saving_pct_mean": st["mean"], "saving_pct_std": st["std"],
               "saving_pct_ci95": st["ci95"], "worst_pair_saving_pct": st["worst"]}
        if v["saving_km"]:
            row["saving_per_km_pct_mean"] = float(sum(v["saving_km"]) / len(v["saving_km"]))
        out["groups"].append(row)
    return out


def _metric_groups(metrics: tuple, ok: list[dict]) -> list[dict]:
    """Per trip and combination of the axes but the seed: the rows' count and each metric's
    mean and 95 % bootstrap CI over the seeds (``METRIC_mean``, ``METRIC_ci95``; ``None`` where
    no row has a finite value)."""
    by: dict = {}
    for r in ok:
        by.setdefault(tuple((a, r.get(a)) for a in GROUP_AXES), []).append(r)
    out = []
    for g, rs in sorted(by.items(), key=lambda kv: repr(kv[0])):
        row = {**dict(g), "n": len(rs)}
        for m in metrics:
            vals = [r[m] for r in rs if isinstance(r.get(m), (int, float)) and math.isfinite(r[m])]
            st = pair_statistics(vals) if vals else {"mean": None, "ci95": None}
            row[f"{m}_mean"], row[f"{m}_ci95"] = st["mean"], st["ci95"]
        out.append(row)
    return out


def _default_baseline(grid: Grid) -> dict:
    if "heating" in grid.axes and "constant" in grid.axes["heating"] and len(grid.axes["heating"]) > 1:
        return {"heating": "constant"}
    if "driving" in grid.axes and "normal" in grid.axes["driving"] and len(grid.axes["driving"]) > 1:
        return {"driving": "normal"}
    return {}


def summary_table(summary: dict) -> str:
    """The summary as Markdown: the savings table, and with ``metrics`` each metric's table."""
    lines = _savings_table(summary)
    if summary.get("metrics"):
        lines += ["", *_metrics_table(summary)]
    return "\n".join(lines)


def _varying(groups: list[dict], axes) -> list[str]:
    return [a for a in axes if a != "seed" and len({repr(g.get(a)) for g in groups}) > 1]


def _metrics_table(summary: dict) -> list[str]:
    groups, metrics = summary["metric_groups"], summary["metrics"]
    axes = _varying(groups, GROUP_AXES)
    lines = ["## metrics: mean (95 % CI) over seeds", "",
             "| " + " | ".join([*axes, "n", *metrics]) + " |",
             "|" + "---|" * (len(axes) + 1 + len(metrics))]
    for g in groups:
        cells = [str(g.get(a)) for a in axes] + [str(g["n"])]
        for m in metrics:
            mean, ci = g[f"{m}_mean"], g[f"{m}_ci95"]
            cells.append("-" if mean is None else f"{mean:.4g} ({ci[0]:.4g}..{ci[1]:.4g})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _savings_table(summary: dict) -> list[str]:
    groups = summary.get("groups") or []
    if not groups:
        return [f"# {summary['name']}", "",
                f"no pairs against a baseline ({summary.get('baseline')})"]
    axes = _varying(groups, AXES) or [next(iter(summary["baseline"]))]
    base = summary["baseline"]
    if isinstance(base, dict):
        base = ", ".join(f"{k} = {v}" for k, v in base.items())
    lines = [f"# {summary['name']}: saving vs {base}", "",
             "| " + " | ".join(axes) + " | pairs | saving % (mean) | 95 % CI | worst |",
             "|" + "---|" * (len(axes) + 4)]
    for g in groups:
        lo, hi = g["saving_pct_ci95"]
        lines.append("| " + " | ".join(str(g.get(a)) for a in axes)
                     + f" | {g['pairs']} | {g['saving_pct_mean']:.2f} | {lo:.2f}..{hi:.2f} | "
                       f"{g['worst_pair_saving_pct']:.2f} |")
    if summary.get("failed"):
        lines += ["", f"{len(summary['failed'])} task(s) failed (results.parquet: status, error)"]
    return lines


# ---------------------------------------------------------------- benchmark
def bench(n_trips: int = 24, workers: int = 2) -> dict:
    """``n_trips`` corridor trips (seeds x {normal, eco}) run serially, then on a dask
    LocalCluster of ``workers`` processes (its start-up included in the parallel wall time and
    reported apart). Overhead per task = (workers x parallel wall - start-up - the tasks' own wall
    times) / tasks: scheduling, serialization, Parquet. ``speedup_ceiling``: the speedup an
    executor that cost nothing would reach on this machine, ``workers`` x the serial trips' own
    mean wall / the parallel trips' own mean wall (a trip runs slower when every core is busy:
    shared caches, memory bandwidth, a VM's vCPUs)."""
    seeds = max(1, n_trips // 2)
    g = parse_grid(f'[sweep]\nname = "bench"\ntrip = "corridor"\n[axes]\n'
                   f'seed = {{ start = 100, stop = {100 + seeds} }}\ndriving = ["normal", "eco"]\n')
    with tempfile.TemporaryDirectory() as d:
        s = run_sweep(g, Path(d) / "serial", executor="local", workers=1, figures=False)
        p = run_sweep(g, Path(d) / "dask", executor="dask", workers=workers, figures=False)
    own = sum(r["wall_s"] for r in p.rows)
    own_serial = sum(r["wall_s"] for r in s.rows) / max(len(s.rows), 1)
    start = p.timing["cluster_start_s"]
    n = len(p.rows)
    ceiling = workers * own_serial / (own / n)
    speedup = s.wall_s / p.wall_s
    overhead = (workers * p.wall_s - start - own) / n
    out = {"trips": n, "workers": workers, "serial_wall_s": round(s.wall_s, 2),
           "parallel_wall_s": round(p.wall_s, 2), "speedup": round(speedup, 2),
           "cluster_start_s": round(start, 2), "trip_wall_s_mean": round(own / n, 3),
           "serial_trip_wall_s": round(s.wall_s / n, 3),
           "overhead_per_task_s": round(overhead, 3),
           "overhead_pct_of_trip": round(100.0 * overhead / (own / n), 1),
           "serial_trip_own_wall_s": round(own_serial, 3),
           "speedup_ceiling": round(ceiling, 2),
           "speedup_share_of_ceiling": round(speedup / ceiling, 3),
           "failed": s.failed + p.failed}
    out["estimate_3000_trips_s"] = {f"{k}x{c}": round(estimate_wall_s(out, 3000, k, c), 0)
                                    for k, c in ((1, 2), (1, 8), (4, 8), (10, 16))}
    return out


def estimate_wall_s(fig: dict, n_trips: int, machines: int, cores: int) -> float:
    """Wall time of an ``n_trips`` grid on ``machines`` x ``cores`` (one worker per core) from
    the bench's figures (docs/scaling.md): the cluster's start-up, then every core busy with
    trips of the mean trip's own wall time plus the executor's overhead per task. Assumes
    many more tasks than cores (a grid's dependency chains are short) and cores like this
    machine's."""
    per_task = fig["trip_wall_s_mean"] + max(fig["overhead_per_task_s"], 0.0)
    return fig["cluster_start_s"] + n_trips * per_task / (machines * cores)
