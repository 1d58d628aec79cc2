"""``ecoheat validate``: the plant against the car's EPA tests and the paper's cold cases."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from ecoheat_core.experiments import validate as v
from ecoheat_server.commands import common

NAME = "validate"
SHORT_HELP = "check the plant against the EPA tests and the paper's cases (exit 1 on a miss)"
HELP = ("Run the EPA tests of the simulated car (FTP-75 and HWFET at 24 C with the HVAC off, the "
        "cold FTP-75 at -6.7 C) and the paper's cold-weather cases over the seeded city-trip "
        "family x 3 driver seeds; print the plant's figures beside the EPA's and the share of "
        "trips on which each case holds. Exit 0 when every target holds, 1 when one does not. "
        "With --out, every run's tick log is kept and replays.")


def command(
    json_out: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    quick: Annotated[bool, typer.Option(
        "--quick", help="the EPA tests and 3 family trips x 1 seed (the test suite's subset)")] = False,
    out: Annotated[str | None, typer.Option(
        "--out", metavar="DIR", show_default=False,
        help="write every test run's and paper trip's tick log under DIR/ticks/ (each replays "
             "with `ecoheat replay`)")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def run(args) -> int:
    progress = common.progress_on(args.quiet)
    with common.chatter_to_stderr(progress):
        result = v.run(quick=args.quick, progress=progress, out_dir=args.out)
    if args.json_out:
        print(json.dumps(result))
    else:
        print(v.report(result))
    return v.exit_code(result)
