"""One task of a grid: one trip through the product's loop (``experiments.trips.run_keyed``),
turned into one flat result row. A task never raises: a failure is a row with its reason.

A corridor eco trip's result also carries a *payload* for the tasks that need it: its 1 Hz speed
trace (the eco trajectory) and the DP benchmark's green windows (SUMO's true queues, and the plain
signal windows), so that a dependent task runs anywhere without the SUMO run.

An experiment's grid (``Grid.experiment``) runs with that experiment's spec (``EXPERIMENT`` of
its module): in the worker, ``spec.record(task, run, info, payload) -> dict`` is the trip's record
(what its aggregation needs beyond the flat summary: the figures it reports per trip, small
traces), stored as JSON in the row's ``record`` column, and ``spec.payload(task, run, record)``
adds to the payload of a task others depend on; ``spec.aggregate(grid, rows, meta)`` turns the
rows into the experiment's result (``sweep.run``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
import traceback
from pathlib import Path

from ecoheat_core.sweep.grid import (AA_DRIVING, DERIVED_DRIVING, FOLLOWED_DRIVING,
                                     VARIANT_DRIVING, Task)

ROW_FIXED = ("key", "trip", "status", "error", "wall_s", "tick_log", "depends_on", "record", "code")
_CODE_SUFFIXES = (".py", ".toml", ".json", ".csv", ".dbc")


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """A hash of the package's code and data as this process has it (every ``.py``, parameter and
    data file under ``ecoheat_core/``, by relative path and content): a result row carries the
    fingerprint of the code that made it, so a rerun after a change recomputes instead of mixing
    rows of two plants (``run.done_keys``), and a cluster worker with other code shows up."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1()
    for f in sorted(root.rglob("*")):
        if f.suffix in _CODE_SUFFIXES and f.is_file() and "__pycache__" not in f.parts:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _params(task: Task, payload: dict | None) -> tuple:
    """The trip's ``RunParams`` and what was computed on the way (``info``: the DP optimum).
    Every trip starts at the SOC the plant's supervisor holds on the identified trip at its
    ambient (``energy.BatteryRate.soc_cs_at``), unless its parameters name one."""
    import dataclasses

    from ecoheat_core import energy

    params, info = _params_as_given(task, payload)
    if params.soc0 is None:
        soc = energy.battery_rate(params.vehicle).soc_cs_at(params.ambient_c)
        params = dataclasses.replace(params, soc0=round(soc, 4))
    return params, info


def _params_as_given(task: Task, payload: dict | None) -> tuple:
    from ecoheat_core.experiments.trips import corridor_params
    from ecoheat_core.loop.run import profile_params
    from ecoheat_core.profiles import profile_by_name_or_path

    s = task.as_dict()
    extra = {"cold_start": bool(s["cold_start"]), "soak_min": s["soak_min"]}
    kind, _, arg = task.trip.partition(":")
    if kind == "corridor" and s["driving"] in VARIANT_DRIVING:  # A/A, sensitivity rows
        import dataclasses

        arm, changes = VARIANT_DRIVING[s["driving"]]
        p = corridor_params(arm, int(s["seed"]), ambient_c=float(s["ambient_c"]),
                            heating=s["heating"], penetration=float(s["penetration"]))
        return dataclasses.replace(p, **changes, **extra), {"variant": s["driving"]}
    if kind == "corridor" and s["driving"] in AA_DRIVING:  # a recorded brain in the other arm
        import dataclasses

        rec_arm, arm = AA_DRIVING[s["driving"]]
        if not payload or "brain" not in payload:
            raise RuntimeError(f"{s['driving']} needs its {rec_arm} trip's recorded brain")
        b = payload["brain"]
        p = corridor_params(arm, int(s["seed"]), ambient_c=float(s["ambient_c"]),
                            heating=s["heating"], penetration=float(s["penetration"]))
        return dataclasses.replace(p, profile=f"{b['profile']}:{rec_arm}-seed{s['seed']}",
                                   profile_t_s=tuple(b["profile_t_s"]),
                                   profile_v_mps=tuple(b["profile_v_mps"]),
                                   **extra), {"variant": s["driving"]}
    if kind == "corridor" and s["driving"] not in DERIVED_DRIVING:
        p = corridor_params(s["driving"], int(s["seed"]), ambient_c=float(s["ambient_c"]),
                            heating=s["heating"], penetration=float(s["penetration"]))
        import dataclasses

        return dataclasses.replace(p, **extra), {}
    if kind == "corridor" and s["driving"] in FOLLOWED_DRIVING:  # a trip's trace, followed again
        if not payload or "t_s" not in payload:
            raise RuntimeError(f"{s['driving']} needs its {FOLLOWED_DRIVING[s['driving']]} trip's result")
        label = f"{s['driving'].replace('_', '-')}-seed{s['seed']}"
        return profile_params(payload["t_s"], payload["v_mps"], ambient_c=float(s["ambient_c"]),
                              heating=s["heating"], seed=int(s["seed"]), label=label,
                              **extra), {"followed": FOLLOWED_DRIVING[s["driving"]]}
    if kind == "corridor":  # a DP optimum of the eco trip, driven as a profile
        from ecoheat_core.experiments.trips import DpInfeasible, dp_optimum

        if not payload:
            raise RuntimeError("the DP optimum needs its eco trip's result")
        dp, note = dp_optimum(payload, drivable=s["driving"] == "optimal")
        if not dp.feasible or dp.t_s.size < 2:
            raise DpInfeasible(f"no feasible DP trajectory for the eco trip ({note})")
        label = f"dp-{s['driving'].replace('_', '-')}-seed{s['seed']}"
        return profile_params(dp.t_s, dp.v_mps, ambient_c=float(s["ambient_c"]),
                              heating=s["heating"], seed=int(s["seed"]), label=label,
                              **extra), {"dp": dp, "dp_note": note}
    from ecoheat_core.experiments.trips import THIRD_STOP_EXTRA_S, eco_heating_profile

    ext = s["extend_stop_s"]
    if kind == "eco-trajectory":  # the eco corridor trip's trace, its third stop extended
        if not payload or "t_s" not in payload:
            raise RuntimeError("the eco-trajectory trip needs its eco corridor trip's result")
        ts = s["seed"] if s["trip_seed"] is None else s["trip_seed"]
        (t, v), note = eco_heating_profile(payload["t_s"], payload["v_mps"],
                                           extra_s=THIRD_STOP_EXTRA_S if ext is None else ext)
        label, note = f"eco-trajectory-seed{ts}", f"corridor eco-trajectory (seed {ts}), {note}"
    else:
        spec = s["profile"] if kind == "profile" and not arg else arg
        prof = profile_by_name_or_path(spec)
        t, v, label, note = prof.t_s, prof.v_mps, str(spec), ""
        if ext is not None:  # the eco-heating profile of a given trip
            (t, v), note = eco_heating_profile(t, v, extra_s=ext)
    beta = None
    if task.beta is not None:
        from ecoheat_core.heating.beta import BetaTable

        beta = BetaTable(v_mph=task.beta[0], beta=task.beta[1])
    return profile_params(t, v, ambient_c=float(s["ambient_c"]), heating=s["heating"],
                          seed=int(s["seed"]), label=label, beta=beta, **extra), \
        {"profile_note": note, "profile": (t, v)}


def _flat(summary: dict) -> dict:
    out = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                if isinstance(v2, (int, float, bool, str)) or v2 is None:
                    out[f"{k}_{k2}"] = v2
        elif isinstance(v, (int, float, bool, str)) or v is None:
            out[k] = v
    return out


def run_task(task: Task, payload: dict | None = None, *, out_dir: str | None = None,
             keep_logs: bool = False, experiment=None) -> dict:
    """Run one task; returns ``{"row": {...}, "payload": {...} | None}``, never raises.
    ``experiment``: the grid's experiment spec (its record goes into the row)."""
    from ecoheat_core.experiments.trips import corridor_trip_payload, run_keyed

    w0 = time.perf_counter()
    row = {"key": task.key, "trip": task.trip, "depends_on": task.depends_on, **task.as_dict(),
           "status": "ok", "error": None, "tick_log": None, "record": None, "code": code_fingerprint()}
    pay = None
    try:
        params, info = _params(task, payload)
        run = run_keyed(params, out_dir=out_dir if keep_logs else None, key=task.key,
                        record_trace=True)
        row.update({k: v for k, v in _flat(run.summary).items() if k not in row or k == "tick_log"})
        if task.trip == "corridor" and task.get("driving") in ("eco", "normal"):
            pay = corridor_trip_payload(run, windows=task.get("driving") == "eco")
        if experiment is not None:
            record = experiment.record(task, run, info, payload)
            row["record"] = json.dumps(record, allow_nan=True, default=_json_default)
            extra = experiment.payload(task, run, record)
            if extra:  # with what it got itself: a chain's last task needs both
                pay = {**(payload or {}), **(pay or {}), **extra}
    except Exception as exc:  # a failing task is recorded, never stops the sweep
        row["status"] = "failed"
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=4)
    row["wall_s"] = time.perf_counter() - w0
    return {"row": row, "payload": pay}


def save_payload(out: Path, key: str, payload: dict | None) -> None:
    if payload is None:
        return
    d = out / "payload"
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / f".{key}.json.tmp"
    tmp.write_text(json.dumps(payload))
    tmp.replace(d / f"{key}.json")


def load_payload(out: Path, key: str) -> dict | None:
    p = out / "payload" / f"{key}.json"
    return json.loads(p.read_text()) if p.is_file() else None


def _json_default(x):
    """numpy scalars and arrays in a record (JSON has only Python's numbers and lists)."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, (set, frozenset)):
        return sorted(x)
    raise TypeError(f"not JSON serializable in a record: {type(x).__name__}")


def record_of(row: dict) -> dict | None:
    """A row's experiment record (``None`` when it has none)."""
    r = row.get("record")
    return json.loads(r) if r else None


def finite_or_none(x):
    return x if not isinstance(x, float) or math.isfinite(x) else None
