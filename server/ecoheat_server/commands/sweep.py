"""``ecoheat sweep GRID``: an experiment grid (TOML, or a named grid) as a task graph of trips
through the product's loop, on a process pool or dask.distributed; results as Parquet."""

from __future__ import annotations

import importlib
import json
from typing import Annotated

import typer

from ecoheat_core.experiments.tasks import TRIPS
from ecoheat_core.sweep.grid import GridError, load_grid
from ecoheat_core.sweep.run import EXECUTORS, SweepError, run_sweep, summary_table
from ecoheat_server.commands import common
from ecoheat_server.commands.experiment import EXPERIMENTS
from ecoheat_server.errors import CliError

NAME = "sweep"
SHORT_HELP = "run an experiment grid (TOML) locally or on dask; results as Parquet"
HELP = ("Run an experiment grid: every combination of the grid's axes is one trip through the "
        "product's loop; tasks that need another's result (the DP optimum, the eco-trajectory "
        "trips) wait for it. One Parquet row per trip in OUT/results.parquet, a summary table "
        "and figures with confidence intervals; a rerun skips what is done. A grid that names an "
        "experiment (the named grids eco-driving, combined, eco-heating) also writes that "
        "experiment's OUT/result.json, the JSON of `ecoheat experiment`, and its figures. "
        "Named grids: eco-driving, combined, eco-heating, penetration. docs/scaling.md has the "
        "format.")


def command(
    grid: Annotated[str, typer.Argument(metavar="GRID", show_default=False,
                                        help="a grid TOML file, or a named grid")],
    out: Annotated[str, typer.Option("--out", metavar="DIR", help="results folder")] = "sweep-out",
    executor: Annotated[str, typer.Option(
        "--executor", help="local (a process pool) or dask (dask.distributed)")] = "local",
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", metavar="tcp://HOST:8786",
        help="an existing dask scheduler (default: a LocalCluster of processes)")] = None,
    workers: Annotated[int | None, typer.Option(
        "--workers", metavar="N", help="worker processes [default: one per core]")] = None,
    keep_logs: Annotated[bool, typer.Option(
        "--keep-logs", help="keep every trip's tick log under OUT/ticks/ (replayable)")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print the summary as JSON")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def run(args) -> int:
    if args.executor not in EXECUTORS:
        raise CliError(f"--executor {args.executor!r}: one of {', '.join(EXECUTORS)}")
    if args.workers is not None and args.workers < 1:
        raise CliError("--workers must be >= 1")
    try:
        grid = load_grid(args.grid, TRIPS)
    except GridError as exc:
        raise CliError(str(exc)) from None
    spec = experiment_spec(grid.experiment) if grid.experiment else None
    try:
        res = run_sweep(grid, args.out, executor=args.executor, scheduler=args.scheduler,
                        workers=args.workers, keep_logs=args.keep_logs,
                        progress=common.progress_on(args.quiet), experiment=spec)
    except (SweepError, GridError) as exc:
        raise CliError(str(exc)) from None
    except (ValueError, RuntimeError) as exc:  # the experiment's aggregation
        raise CliError(f"experiment {grid.experiment}: {exc}") from None
    if args.json_out:
        print(json.dumps({**res.summary, "ran": res.ran, "skipped": res.skipped,
                          "wall_s": res.wall_s, **res.timing}, default=str))
    else:
        print(summary_table(res.summary))
        print(f"\n{res.ran} trip(s) run, {res.skipped} already done, {res.failed} failed, "
              f"{res.wall_s:.1f} s; {args.out}/results.parquet")
        if res.result is not None:
            print(f"experiment {grid.experiment}: {args.out}/result.json")
    return 0


def experiment_spec(name: str):
    """The spec (``EXPERIMENT``) of the experiment a grid names, from ``experiment``'s table."""
    return importlib.import_module(EXPERIMENTS[name][0]).EXPERIMENT
