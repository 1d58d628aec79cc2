"""``ecoheat replay LOG``: a recorded tick log through the same stack, headless, deterministic."""

from __future__ import annotations

import json
import math
from typing import Annotated

import typer

from ecoheat_core.checks import finite
from ecoheat_core.loop.params import SourceUnavailable, params_from_header
from ecoheat_core.loop.run import replay_ticklog
from ecoheat_core.loop.summary import SUMMARY_ORDER
from ecoheat_core.loop.ticklog import TickLogError, read_ticklog
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError
from ecoheat_server.sinks import RerunSink, SinkUnavailable

NAME = "replay"
SHORT_HELP = "replay a tick log through the stack (headless)"
HELP = ("Run a recorded tick log through the same stack, headless and deterministic, and compare "
        "the outputs with the recorded ones. Exit 0: identical (within --tolerance); 1: the "
        "outputs differ; 2: the log cannot be replayed (missing, corrupt, wrong header, beyond a "
        "bound, times out of order, or ticks missing without --allow-gaps).")


def command(
    log: Annotated[str, typer.Argument(
        metavar="LOG", show_default=False,
        help="tick log (JSON lines, .gz too) written by a previous run")],
    out: Annotated[str | None, typer.Option(
        "--out", metavar="PATH", help="write the replay's own tick log here")] = None,
    tolerance: Annotated[float, typer.Option(
        "--tolerance", help="largest allowed |difference| between recorded and replayed "
                            "outputs (a finite number >= 0)")] = 1e-9,
    allow_gaps: Annotated[bool, typer.Option(
        "--allow-gaps", help="replay a log that lacks ticks (a damaged gzip block, a jump in "
                             "the tick numbers): the ticks present are replayed and the ones "
                             "lost reported; without it such a log exits 2 naming the gap")] = False,
    json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
    rerun: Annotated[str | None, typer.Option(
        "--rerun-save", "--rerun", metavar="PATH.rrd",
        help="write a Rerun recording of the replay")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def check_header(path, header: dict):
    """The recorded run parameters, or ``CliError`` naming the header field of the wrong type
    (``params.*`` strictly; ``tick_hz``, a positive number, is the reader's own check)."""
    try:
        return params_from_header(header)
    except SourceUnavailable as exc:
        raise CliError(f"{path}: cannot rebuild the recorded stack: {exc}") from None


def run(args) -> int:
    tol = args.tolerance
    if isinstance(tol, bool) or not finite(tol) or tol < 0:
        raise CliError(f"--tolerance {tol}: must be a finite number >= 0")
    try:
        log = read_ticklog(args.log)
    except TickLogError as exc:
        raise CliError(str(exc)) from None
    check_header(args.log, log.header)  # a header of wrong types is a user error (2), not "differs"
    allow_gaps = getattr(args, "allow_gaps", False)
    if log.lost and not allow_gaps:
        raise CliError(f"{args.log}: {log.lost_summary()}; --allow-gaps replays the ticks "
                       "present")
    sinks = ()
    if getattr(args, "rerun", None):
        try:
            sinks = (RerunSink(args.rerun),)
        except SinkUnavailable as exc:
            raise CliError(f"--rerun: {exc}") from None
    with common.progress_bar(common.progress_on(getattr(args, "quiet", False)),
                             total=len(log.ticks), unit="tick", desc="replay") as bar:
        if bar is not None:
            sinks = (*sinks, common.ProgressSink(bar))
        try:
            result = replay_ticklog(log, out_path=args.out, sinks=sinks)
        except SourceUnavailable as exc:
            raise CliError(f"{args.log}: cannot rebuild the recorded stack: {exc}") from None
    d = result.as_dict()
    summary = result.summary  # the loop's own summary: the same keys and figures as simulate
    d["lost"] = [{"first_k": x.first_k, "last_k": x.last_k, "reason": x.reason} for x in log.lost]
    if args.json:
        print(json.dumps({**summary, "replay": d}, allow_nan=True))
    else:
        if summary:
            print("trip (from the recorded signals): " + ", ".join(
                f"{k}={summary[k]:.4g}" if isinstance(summary[k], float) else f"{k}={summary[k]}"
                for k in SUMMARY_ORDER if k in summary))
        print(f"replayed {d['ticks']} ticks of {args.log} (mode {log.header.get('mode')}, "
              f"params {json.dumps(log.header.get('params'))})")
        same = "identical" if d["max_abs_diff"] == 0 else f"max |diff| {d['max_abs_diff']:.3g} at {d['where']}"
        print(f"outputs vs recorded: {same}")
        if log.lost:
            print(f"ticks lost ({_lost_count(log)}): {log.lost_summary(limit=10)}")
        if d["out_path"]:
            print(f"replay tick log: {d['out_path']}")
        for sink in sinks:
            if not hasattr(sink, "recorder"):
                continue
            print(f"Rerun recording: {args.rerun} ({sink.recorder.rows} rows)"
                  + (f"; error: {sink.error}" if sink.error else ""))
    if result.runtime.error:
        raise CliError(f"replay failed after {d['ticks']} ticks: {result.runtime.error}")
    if log.error:
        raise CliError(f"{args.log}: {log.error} (the {d['ticks']} ticks before the fault were "
                       f"replayed)")
    if not (result.max_diff <= tol) or math.isnan(result.max_diff):
        print(f"ecoheat: replay differs from the recording beyond tolerance {args.tolerance}")
        return 1
    return 0


def _lost_count(log) -> str:
    n = [x.count for x in log.lost]
    return f"{sum(c for c in n if c is not None)}" + (" and the rest of the log" if None in n else "")
