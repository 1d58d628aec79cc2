"""An experiment's spec for the sweep (``sweep.tasks``, ``sweep.run``): the one base class.

In the worker, ``record(task, run, info, payload) -> dict`` is a trip's record (what the
aggregation needs beyond the flat summary) and ``payload(task, run, record)`` what a task that
depends on this one receives besides the trip catalog's own; after the sweep, ``aggregate(grid,
rows, meta)`` is the experiment's result and ``write_figures(result, out_dir)`` its figures (the
experiment module's own functions, given at construction). A spec is a module-level object, so
it pickles by reference to the workers.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ecoheat_core.heating.comfort import warmup_end_s


class ExperimentSpec:
    def __init__(self, name: str, *, aggregate: Callable[..., dict],
                 write_figures: Callable[..., list]) -> None:
        self.name = name
        self._aggregate = aggregate
        self._write_figures = write_figures

    def record(self, task, run, info: dict, payload: dict | None) -> dict:
        raise NotImplementedError

    def payload(self, task, run, record: dict) -> dict | None:
        return None

    def aggregate(self, grid, rows: list[dict], meta: dict) -> dict:
        return self._aggregate(grid, rows, meta)

    def write_figures(self, result: dict, out_dir) -> list:
        return self._write_figures(result, Path(out_dir))


class ComfortReferenced(ExperimentSpec):
    """An experiment whose trips count comfort from the reference trip's warm-up end: the
    reference (``is_reference``) finds it on its own trace, 100 s from a warm start, else once
    its cabin first reaches the floor (``heating.comfort.warmup_end_s``), and passes it on in
    its payload; every other trip of the seed depends on it (the grid's ``depends_on``)."""

    reference: str = "the reference trip"  # named in the error of a trip without it

    def is_reference(self, task) -> bool:
        raise NotImplementedError

    def cold(self, task) -> bool:
        raise NotImplementedError

    def comfort_from_s(self, task, run, payload: dict | None) -> float:
        if self.is_reference(task):
            return warmup_end_s(self.cold(task), run.trace["t_s"], run.trace["cabin_c"])
        if payload is None or "comfort_from_s" not in payload:
            raise RuntimeError(f"the trip needs {self.reference}'s warm-up end")
        return payload["comfort_from_s"]

    def payload(self, task, run, record: dict) -> dict | None:
        return {"comfort_from_s": record["comfort_from_s"]} if self.is_reference(task) else None
