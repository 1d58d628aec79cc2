"""``ecoheat corridor``: the cached SUMO corridor (built on first use): where its files are."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from ecoheat_core.traffic.corridor import build_network, load_corridor
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError

NAME = "corridor"
SHORT_HELP = "build (if needed) the SUMO corridor and print where its files are"
HELP = ("Build the signalized SUMO corridor if it is not cached yet, and print its files: the "
        "network, the signal programs and detectors, and corridor.sumocfg, which opens it in "
        "sumo-gui in one step (`sumo-gui -c $(ecoheat corridor --sumocfg)`).")


def command(
    sumocfg: Annotated[bool, typer.Option("--sumocfg", help="print only the .sumocfg path")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="print the paths as JSON")] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def run(args) -> int:
    try:
        files = build_network(load_corridor())
    except (ImportError, RuntimeError, ValueError, OSError) as exc:
        raise CliError(f"cannot build the corridor: {exc}") from None
    if args.sumocfg:
        print(files.sumocfg)
        return 0
    paths = {"sumocfg": str(files.sumocfg), "net": str(files.net),
             "additional": str(files.additional), "directory": str(files.directory)}
    if args.json_out:
        print(json.dumps(paths))
    else:
        for k, v in paths.items():
            print(f"{k:10s} {v}")
    return 0
