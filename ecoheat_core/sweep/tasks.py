"""One task of a grid: one trip through the product's loop, turned into one flat result row.
A task never raises: a failure is a row with its reason.

What the trip is, how it runs and what its dependents receive (its *payload*, e.g. a corridor
trip's 1 Hz speed trace and the DP benchmark's green windows, so that a dependent task runs
anywhere without the SUMO run) is the grid's trip catalog's (``sweep.trips``).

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
import time
import traceback
from pathlib import Path

from ecoheat_core.sweep.grid import Task
from ecoheat_core.sweep.trips import LOOP_TRIPS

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
             keep_logs: bool = False, experiment=None, trips=LOOP_TRIPS) -> dict:
    """Run one task; returns ``{"row": {...}, "payload": {...} | None}``, never raises.
    ``experiment``: the grid's experiment spec (its record goes into the row); ``trips``: the
    grid's trip catalog."""
    w0 = time.perf_counter()
    row = {"key": task.key, "trip": task.trip, "depends_on": task.depends_on, **task.as_dict(),
           "status": "ok", "error": None, "tick_log": None, "record": None, "code": code_fingerprint()}
    pay = None
    try:
        params, info = trips.params(task, payload)
        run = trips.run(task, params, out_dir=out_dir if keep_logs else None, key=task.key)
        row.update({k: v for k, v in _flat(run.summary).items() if k not in row or k == "tick_log"})
        pay = trips.payload(task, run)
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


