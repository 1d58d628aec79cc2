"""Server settings (pydantic-settings): defaults, ``ECOHEAT_*`` environment, ``.env``, the CLI's
options over both, the token rule as one clear line that never shows the token, and uvicorn's
logging following ``--log-level``."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import pytest

from ecoheat_server.cli import main
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError
from ecoheat_server.settings import MIN_TOKEN_CHARS, Settings, SettingsError

FIELDS = ("host", "port", "token", "max_body_bytes", "send_timeout_s", "ws_max_message_bytes",
          "max_clients", "runs_dir", "web_dir", "allowed_hosts", "ws_connects_per_s",
          "ws_connect_burst", "max_clients_per_addr", "ws_idle_timeout_s", "request_timeout_s",
          "keep_alive_timeout_s", "max_connections_per_addr", "api_requests_per_s", "api_burst",
          "ws_control_per_s", "max_json_depth", "loop_process", "v2i_allow", "v2i_key",
          "v2i_window_s")


@pytest.fixture(autouse=True)
def clean_env(monkeypatch, tmp_path):
    """No ECOHEAT_* from the developer's shell, no .env of the working directory."""
    import os

    for k in list(os.environ):
        if k.startswith("ECOHEAT_"):
            monkeypatch.delenv(k)
    monkeypatch.chdir(tmp_path)


def test_defaults_and_field_descriptions():
    s = Settings.from_env()
    assert (s.host, s.port, s.token) == ("127.0.0.1", 8000, None)
    assert (s.max_body_bytes, s.send_timeout_s, s.ws_max_message_bytes, s.max_clients) == \
        (16 * 1024, 1.0, 1024, 200)
    assert s.runs_dir == Path("runs") and (s.web_dir / "index.html").is_file()
    assert s.allowed_hosts == ["127.0.0.1", "localhost", "::1"]
    assert (s.ws_connects_per_s, s.ws_connect_burst) == (20.0, 40)
    assert (s.request_timeout_s, s.keep_alive_timeout_s, s.max_connections_per_addr) == \
        (10.0, 5.0, 64)
    assert (s.api_requests_per_s, s.api_burst, s.ws_control_per_s, s.max_json_depth) == \
        (10.0, 40, 10.0, 32)
    assert s.v2i_window_s == 2.0
    assert tuple(Settings.model_fields) == FIELDS
    for name, f in Settings.model_fields.items():
        assert f.description, f"Settings.{name} has no description"
    assert Settings() == s  # the plain constructor reads the same sources


def test_environment_then_overrides(monkeypatch):
    monkeypatch.setenv("ECOHEAT_PORT", "9001")
    monkeypatch.setenv("ECOHEAT_RUNS_DIR", "/tmp/ecoheat-runs")
    monkeypatch.setenv("ECOHEAT_ALLOWED_HOSTS", "car.local, 10.0.0.5")
    monkeypatch.setenv("ECOHEAT_WS_CONNECTS_PER_S", "2.5")
    s = Settings.from_env()
    assert s.port == 9001 and s.runs_dir == Path("/tmp/ecoheat-runs")
    assert s.allowed_hosts == ["car.local", "10.0.0.5"] and s.ws_connects_per_s == 2.5
    assert Settings.from_env(port=8123, runs_dir=Path("r")).port == 8123
    monkeypatch.setenv("ECOHEAT_ALLOWED_HOSTS", '["a", "b"]')
    assert Settings.from_env().allowed_hosts == ["a", "b"]


def test_dotenv_file_below_the_environment(monkeypatch, tmp_path):
    (tmp_path / ".env").write_text("ECOHEAT_MAX_CLIENTS=5\nECOHEAT_HOST=0.0.0.0\n"
                                   "OTHER_TOOL=1\nECOHEAT_NOT_A_SETTING=2\n")
    s = Settings.from_env()
    assert s.max_clients == 5 and s.host == "0.0.0.0"
    monkeypatch.setenv("ECOHEAT_MAX_CLIENTS", "7")
    assert Settings.from_env().max_clients == 7


def test_token_rule(monkeypatch):
    secret = "short-secret"
    assert len(secret) < MIN_TOKEN_CHARS
    monkeypatch.setenv("ECOHEAT_TOKEN", secret)
    with pytest.raises(SettingsError) as exc:
        Settings.from_env()
    msg = str(exc.value)
    assert "ECOHEAT_TOKEN is shorter than 16 characters" in msg
    assert "\n" not in msg and secret not in msg
    with pytest.raises(ValueError) as exc:  # the constructor too, without the value either
        Settings(token=secret)
    assert secret not in str(exc.value)
    monkeypatch.setenv("ECOHEAT_TOKEN", "")
    assert Settings.from_env().token is None  # empty = unset
    good = "x" * MIN_TOKEN_CHARS
    monkeypatch.setenv("ECOHEAT_TOKEN", good)
    s = Settings.from_env()
    assert s.token == good and good not in repr(s)
    assert Settings.from_env(token=None).token is None


def test_bad_values_name_the_field():
    with pytest.raises(SettingsError, match=r"^settings: port \(ECOHEAT_PORT\): .*integer"):
        Settings.from_env(port="eighty")
    with pytest.raises(SettingsError, match="max_clients"):
        Settings.from_env(max_clients=0)
    with pytest.raises(SettingsError, match="send_timeout_s"):
        Settings.from_env(send_timeout_s=float("nan"))


def test_settings_are_frozen():
    s = Settings.from_env()
    with pytest.raises(Exception):
        s.port = 1


def test_serve_takes_settings_from_env_and_refuses_them_in_one_line(monkeypatch, capsys):
    monkeypatch.setenv("ECOHEAT_TOKEN", "tooshort")
    assert main(["serve", "--no-rerun"]) == 2
    err = capsys.readouterr().err
    assert err == "ecoheat: error: settings: token: ECOHEAT_TOKEN is shorter than 16 characters\n"
    monkeypatch.delenv("ECOHEAT_TOKEN")
    monkeypatch.setenv("ECOHEAT_PORT", "70000")
    assert main(["serve", "--no-rerun"]) == 2
    assert "--port 70000 out of range" in capsys.readouterr().err


def test_serve_options_override_the_environment(monkeypatch):
    from ecoheat_server.commands import serve

    monkeypatch.setenv("ECOHEAT_PORT", "70000")

    def args(argv):  # a speedup typer would refuse, so that build's own check comes next
        return SimpleNamespace(**{**vars(common.parse_args(serve.command, argv)), "speedup": 0.0})

    # the CLI's --port wins over ECOHEAT_PORT: the port check passes, the next one fails
    with pytest.raises(CliError, match="--speedup"):
        serve.build(args(["--port", "8123"]))
    with pytest.raises(CliError, match="--port 70000"):
        serve.build(args([]))


def test_uvicorn_logs_at_the_cli_level():
    from ecoheat_server.commands import common, serve

    config = serve.uvicorn_config(app=object(), settings=Settings.from_env(), level="info")
    assert config.log_level == "info" and config.host == "127.0.0.1" and config.port == 8000
    loggers = config.log_config["loggers"]
    assert loggers["uvicorn.error"] == {"level": "INFO", "handlers": [], "propagate": True}
    assert loggers["uvicorn.access"]["level"] == "INFO"
    assert logging.getLogger("uvicorn.error").propagate
    assert common.uvicorn_log_config("error")["loggers"]["uvicorn"]["level"] == "ERROR"
