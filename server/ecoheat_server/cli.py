"""The ``ecoheat`` console command. Thin: each sub-command lives in ``ecoheat_server.commands``."""

from __future__ import annotations

import argparse
import importlib
import sys

# Sub-command modules, in the order ``ecoheat --help`` lists them.
COMMANDS = ("serve", "simulate", "replay", "experiment", "sysid", "bench")


from ecoheat_server.errors import CliError  # noqa: F401 - re-exported for the commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ecoheat", description="Eco-driving and eco-heating advisory for a connected hybrid (SAE 2021-01-0435).")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"ecoheat_server.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CliError as exc:
        print(f"ecoheat: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and closed
        return 0


if __name__ == "__main__":
    sys.exit(main())
