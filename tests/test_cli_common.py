"""What every `ecoheat` command shares: one-line user errors (exit 2), the same `--profile`
choices and errors, progress bars only on a terminal and never with `--quiet`, `--log-level`."""

from __future__ import annotations

import json
import logging
import sys

import pytest

from ecoheat_core.profiles import BUILTIN_PROFILES
from ecoheat_server.cli import main
from ecoheat_server.commands import common

GOOD = "t_s,v_mps\n0,0\n1,1\n2,2\n3,3\n4,3\n5,2\n6,1\n7,0\n8,0\n"


def _one_error_line(capsys) -> str:
    cap = capsys.readouterr()
    assert cap.err.count("\n") == 1 and cap.err.startswith("ecoheat: error: "), cap.err
    assert "Traceback" not in cap.err
    return cap.err


@pytest.mark.parametrize("argv, needle", [
    ([], "Missing command"),
    (["bogus"], "No such command"),
    (["simulate", "--nope"], "No such option: --nope"),
    (["simulate", "--heating", "warm"], "'warm' is not one of"),
    (["simulate", "--seed", "abc"], "--seed"),
    (["serve", "--mode", "x"], "--mode"),
    (["experiment"], "Missing argument 'NAME'"),
    (["experiment", "nope"], "'nope' is not one of"),
    (["replay"], "Missing argument 'LOG'"),
    (["--log-level", "loud", "bench"], "--log-level"),
    (["bench", "--only", "plant,nope"], "unknown section(s) nope"),
])
def test_usage_errors_are_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    assert needle in _one_error_line(capsys)


def test_profile_choices_are_the_same_on_every_command():
    from ecoheat_server.commands import experiment, serve, simulate

    for mod in (simulate, experiment, serve):
        (p,) = [p for p in common.command_params(mod.command) if p.name == "profile"]
        assert p.opts == ["--profile"] and p.metavar == "FILE.csv|" + "|".join(BUILTIN_PROFILES)
    for name in BUILTIN_PROFILES:
        assert len(common.load_profile(name).t_s) > 2


@pytest.mark.parametrize("spec, needle", [
    ("no-such-trip", "unknown profile 'no-such-trip'"),
    ("{tmp}/missing.csv", "file not found"),
    ("{tmp}/bad.csv", ":3: negative speed"),
])
def test_profile_errors_are_the_same_one_liners(tmp_path, capsys, spec, needle):
    (tmp_path / "bad.csv").write_text("t_s,v_mps\n0,0\n1,-2\n")
    spec = spec.format(tmp=tmp_path)
    assert main(["simulate", "--profile", spec]) == 2
    err_sim = _one_error_line(capsys)
    assert main(["experiment", "eco-heating", "--profile", spec]) == 2
    err_exp = _one_error_line(capsys)
    assert main(["serve", "--no-rerun", "--profile", spec]) == 2
    err_serve = _one_error_line(capsys)
    assert err_sim == err_exp == err_serve and needle in err_sim


def test_serve_drives_a_profile_as_simulate_does(tmp_path):
    """`serve --profile udds` runs the profile scenario on the built-in UDDS (the same samples
    simulate drives); with --scenario or outside sim mode it is refused."""
    from ecoheat_server.commands import serve
    from ecoheat_server.errors import CliError

    def args(argv):
        return common.parse_args(serve.command, argv)

    app, _ = serve.build(args(["--profile", "udds", "--no-rerun", "--no-start",
                               "--runs-dir", str(tmp_path)]))
    params = app.state.session.params
    udds = common.load_profile("udds")
    assert params.scenario == "profile" and params.profile == "udds"
    assert params.profile_v_mps == tuple(float(v) for v in udds.v_mps)
    assert max(params.profile_t_s) > 1300  # the UDDS is 1,369 s long (EPA schedule)
    for argv, needle in ((["--profile", "udds", "--scenario", "corridor"], "--scenario"),
                         (["--profile", "udds", "--mode", "live"], "--mode sim")):
        with pytest.raises(CliError, match=needle):
            serve.build(args(argv + ["--no-rerun", "--runs-dir", str(tmp_path)]))


def test_progress_only_on_a_terminal_and_not_quiet(monkeypatch):
    class Tty:
        def isatty(self):
            return True

    assert common.progress_on() is False  # pytest's captured stderr is no terminal
    monkeypatch.setattr(sys, "stderr", Tty())
    assert common.progress_on() is True
    assert common.progress_on(quiet=True) is False


def test_progress_sink_counts_units():
    class Bar:
        n = 0
        refreshed = False

        def update(self, k):
            self.n += k

        def refresh(self):
            self.refreshed = True

    bar = Bar()
    sink = common.ProgressSink(bar, ticks_per_unit=10)
    for k in range(95):
        sink.tick(k, None, None, {})
    sink.close("finished")
    assert bar.n == 9 and bar.refreshed


@pytest.fixture
def terminal(monkeypatch):
    """Commands believe stderr is a terminal (the bar goes to the captured stderr)."""
    monkeypatch.setattr(common, "progress_on", lambda quiet=False: not quiet)


def test_simulate_and_replay_draw_a_bar_on_stderr_and_keep_stdout_clean(tmp_path, capsys,
                                                                       terminal):
    f = tmp_path / "p.csv"
    f.write_text(GOOD)
    out = tmp_path / "o"
    assert main(["simulate", "--profile", str(f), "--json", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["duration_s"] == pytest.approx(8.0)
    assert "simulate" in cap.err and "/8" in cap.err
    log = out / "ticks.jsonl.gz"
    assert main(["replay", str(log), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["replay"]["max_abs_diff"] == 0.0 and "replay" in cap.err
    assert main(["replay", str(log), "--json", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_experiment_progress_lines_go_to_stderr(tmp_path, monkeypatch, capsys, terminal):
    """Experiments print their progress to stdout; on a terminal it moves to stderr, so
    `--json` output stays one JSON object."""
    from ecoheat_server.commands import experiment

    (tmp_path / "fake_experiment.py").write_text(
        "def run(*, seed=0, progress=False, **kw):\n"
        "    if progress:\n"
        "        print('pair 1 of 1 done')\n"
        "    return {'saving_pct': 1.5, 'seed': seed}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(experiment.EXPERIMENTS, "queue-error", ("fake_experiment", "fake"))
    assert main(["experiment", "queue-error", "--json", "--seed", "3"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out) == {"saving_pct": 1.5, "seed": 3}
    assert "pair 1 of 1 done" in cap.err
    assert main(["experiment", "queue-error", "--json", "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert "pair" not in cap.out + cap.err


@pytest.fixture
def restore_logging():
    yield
    common.configure_logging("warning")


def test_log_level_option_and_env(capsys, monkeypatch, restore_logging):
    log = logging.getLogger("ecoheat_server.test")
    assert main(["--log-level", "info", "bench", "--only", "nope"]) == 2
    assert logging.getLogger().level == logging.INFO and common.current_level() == "info"
    capsys.readouterr()
    log.info("hello from the test")
    err = capsys.readouterr().err
    assert "INFO ecoheat_server.test: hello from the test" in err
    monkeypatch.setenv("ECOHEAT_LOG_LEVEL", "error")
    assert main(["bench", "--only", "nope"]) == 2
    assert common.current_level() == "error"
    assert main(["--log-level", "DEBUG", "bench", "--only", "nope"]) == 2  # option over env
    assert common.current_level() == "debug"
    assert common.level_from_env() == "error"
    monkeypatch.setenv("ECOHEAT_LOG_LEVEL", "loud")
    assert common.level_from_env() == "warning"
    # one handler of ours however often main runs
    main(["bench", "--only", "nope"])
    ours = [h for h in logging.getLogger().handlers if getattr(h, "_ecoheat", False)]
    assert len(ours) == 1


def test_a_library_logging_below_the_cli_level_stays_quiet(capsys, monkeypatch, restore_logging):
    """dask's `distributed` sets its own loggers to INFO: at the default level (warning) its
    cluster start-up must not reach stderr; with --log-level info it does."""
    monkeypatch.delenv("ECOHEAT_LOG_LEVEL", raising=False)
    lib = logging.getLogger("distributed.test_lib")
    monkeypatch.setattr(lib, "level", logging.INFO)
    main(["bench", "--only", "nope"])
    capsys.readouterr()
    lib.info("Scheduler at: tcp://127.0.0.1:1")
    lib.warning("a warning")
    err = capsys.readouterr().err
    assert "Scheduler at" not in err and "a warning" in err
    main(["--log-level", "info", "bench", "--only", "nope"])
    capsys.readouterr()
    lib.info("Scheduler at: tcp://127.0.0.1:1")
    assert "Scheduler at" in capsys.readouterr().err
