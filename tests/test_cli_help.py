"""`--help` of the top command and of every command and sub-command, derived from the typer app
(not listed by hand): exit 0, every option name in the text, no leftover argparse escapes."""

from __future__ import annotations

import subprocess
import sys
import typing

import pytest
import typer

from ecoheat_server import cli
from ecoheat_server.commands import common
from tests.conftest import ROOT


def _walk(app, path=()):
    """(command path, typer callback) of the app, its commands and its sub-apps' commands."""
    cb = app.registered_callback.callback if app.registered_callback else None
    yield path, cb
    for info in app.registered_commands:
        yield (*path, info.name or info.callback.__name__.replace("_", "-")), info.callback
    for group in app.registered_groups:
        yield from _walk(group.typer_instance, (*path, group.name))


COMMANDS = list(_walk(cli.app))


def _choice_paths():
    """A command whose argument is a choice (``experiment NAME``): one path per choice."""
    for path, cb in COMMANDS:
        for p in common.command_params(cb) if cb else ():
            t = p.type_descriptor.annotation
            if isinstance(p, typer.core.TyperArgument) and typing.get_origin(t) is typing.Literal:
                for choice in typing.get_args(t):
                    yield (*path, choice), cb


def _ids(items):
    return [" ".join(path) or "ecoheat" for path, _ in items]


def test_the_app_has_every_command_module():
    names = [path[0] for path, _ in COMMANDS if len(path) == 1]
    assert names == list(cli.COMMANDS)
    assert len(COMMANDS) == 1 + len(cli.COMMANDS)


@pytest.mark.parametrize("path,callback", COMMANDS + list(_choice_paths()),
                         ids=_ids(COMMANDS + list(_choice_paths())))
def test_help_exits_0_and_lists_every_option(path, callback, capsys):
    assert cli.main([*path, "--help"]) == 0
    cap = capsys.readouterr()
    out = cap.out
    assert out.startswith("Usage: ecoheat" + "".join(f" {w}" for w in path[:1])), out[:200]
    assert "-h, --help" in out
    assert "%%" not in out and "Traceback" not in cap.err and cap.err == ""
    for p in common.command_params(callback) if callback else ():
        if isinstance(p, typer.core.TyperArgument):
            assert (p.metavar or p.name.upper()) in out
            continue
        for name in p.opts + p.secondary_opts:
            assert name in out, f"{' '.join(path)} --help lacks {name}"
    if not path:  # the top command lists its commands
        for name in cli.COMMANDS:
            assert f"\n  {name} " in out


def test_short_help_flag_is_the_same(capsys):
    assert cli.main(["simulate", "-h"]) == 0
    short = capsys.readouterr().out
    assert cli.main(["simulate", "--help"]) == 0
    assert capsys.readouterr().out == short


def test_experiment_help_from_the_console_command():
    """`ecoheat experiment --help` crashed on a `%` in the help texts (argparse formatting)."""
    r = subprocess.run([sys.executable, "-m", "ecoheat_server.cli", "experiment", "--help"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env={"PYTHONPATH": f"{ROOT}:{ROOT / 'server'}", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert "14.5 %" in r.stdout and "--profile" in r.stdout and "eco-heating" in r.stdout
