"""``ecoheat serve``: the advisory server (tick loop + REST + tablet stream + tablet page)."""

from __future__ import annotations

import errno
import logging
import socket
import sys
from pathlib import Path
from typing import Annotated, Literal

import typer

from ecoheat_core.heating.registry import HEATING_MODES, STRATEGIES
from ecoheat_core.loop.params import (
    LiveSettings,
    RunParams,
    SourceUnavailable,
    params_from_header,
)
from ecoheat_core.loop.run import profile_params
from ecoheat_core.loop.scenarios import DRIVING_MODES, NAMED_SCENARIOS, SCENARIOS
from ecoheat_core.loop.ticklog import TickLogError, read_ticklog, sidecar
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError
from ecoheat_server.runtime import make_source, make_stack
from ecoheat_server.settings import Settings

log = logging.getLogger("ecoheat_server.commands.serve")  # the same name under python -m

NAME = "serve"
SHORT_HELP = "run the advisory server and tablet page"
HELP = ("The advisory server: tick loop, REST API, tablet stream and tablet page (docs/server.md). "
        "Settings not given as options come from the environment (ECOHEAT_HOST, ECOHEAT_PORT, "
        "ECOHEAT_RUNS_DIR, ECOHEAT_TOKEN, ...) or a .env file.")
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")

Mode = Literal["sim", "replay", "live"]
Heating = Literal[HEATING_MODES]
Driving = Literal[tuple(DRIVING_MODES)]
Scenario = Literal[NAMED_SCENARIOS]


def _listing(names, describe) -> str:
    """``name: description; ...`` for a help text."""
    return "; ".join(f"{n}: {describe(n)}" for n in names)


def command(
    host: Annotated[str | None, typer.Option(
        "--host", show_default=False,
        help="bind address [default: 127.0.0.1, or ECOHEAT_HOST]")] = None,
    port: Annotated[int | None, typer.Option(
        "--port", show_default=False, help="TCP port [default: 8000, or ECOHEAT_PORT]")] = None,
    mode: Annotated[Mode | None, typer.Option(
        "--mode", show_default=False,
        help="sim (default), replay (needs --replay LOG), live (the car over CAN)")] = None,
    speedup: common.config_option(LiveSettings, "speedup") = 1.0,
    ambient_c: common.config_option(RunParams, "ambient_c") = -5.0,
    heating: Annotated[Heating, typer.Option(
        "--heating", help="cabin heating: " + _listing(
            HEATING_MODES, lambda n: STRATEGIES[n].description))] = "eco",
    driving: Annotated[Driving, typer.Option(
        "--driving", help="driving: " + _listing(DRIVING_MODES, DRIVING_MODES.get))] = "eco",
    seed: common.config_option(RunParams, "seed") = 0,
    eco_cruise_mps: common.config_option(
        RunParams, "eco_cruise_mps", optional=True, show_default=False) = None,
    cold_start: common.ColdStart = False,
    soak_min: common.SoakMin = None,
    scenario: Annotated[Scenario | None, typer.Option(
        "--scenario", show_default=False, help="scenario: " + _listing(
            NAMED_SCENARIOS, lambda n: SCENARIOS[n][1]) + " [default: corridor]")] = None,
    profile: Annotated[str | None, typer.Option(
        "--profile", metavar=common.PROFILE_METAVAR, show_default=False,
        help="sim: drive this target profile (" + common.PROFILE_HELP + ") with the driver "
             "model instead of a scenario")] = None,
    replay: Annotated[str | None, typer.Option(
        "--replay", metavar="LOG", help="serve a recorded tick log")] = None,
    can_sim: Annotated[bool, typer.Option(
        "--can-sim/--no-can-sim",
        help="sim: the car's signals reach the stack through the CAN codec on a virtual bus "
             "(logged to a .blf next to the tick log); --no-can-sim hands them over "
             "directly")] = True,
    can_interface: common.config_option(LiveSettings, "can_interface") = "socketcan",
    can_channel: common.config_option(LiveSettings, "can_channel") = "can0",
    v2i_feed: common.config_option(
        LiveSettings, "v2i_feed", metavar="HOST:PORT",
        help="live mode: receive V2I (SPaT, BSMs, loop events) as JSON datagrams on this UDP "
             "address") = None,
    v2i_allow: Annotated[list[str] | None, typer.Option(
        "--v2i-allow", metavar="CIDR", show_default=False,
        help="live mode: read V2I datagrams only from this sender network (repeatable) "
             "[default: loopback only, or ECOHEAT_V2I_ALLOW]")] = None,
    v2i_key_file: Annotated[str | None, typer.Option(
        "--v2i-key-file", metavar="FILE", show_default=False,
        help="live mode: the V2I datagrams' shared HMAC-SHA256 key, read from this file (or "
             "ECOHEAT_V2I_KEY; never on the command line)")] = None,
    log: Annotated[str | None, typer.Option(
        "--log", metavar="PATH", show_default=False,
        help="tick log path [default: RUNS_DIR/<time>-<mode>.jsonl]")] = None,
    runs_dir: Annotated[str | None, typer.Option(
        "--runs-dir", metavar="DIR", show_default=False,
        help="directory of tick logs [default: runs, or ECOHEAT_RUNS_DIR]")] = None,
    rerun: Annotated[bool, typer.Option(
        "--rerun/--no-rerun",
        help="write the Rerun recording (.rrd) that each run writes next to its tick log")] = True,
    rerun_save: Annotated[str | None, typer.Option(
        "--rerun-save", metavar="FILE.rrd", show_default=False,
        help="the first run's Rerun recording goes here [default: next to its tick log]")] = None,
    rerun_connect: Annotated[str | None, typer.Option(
        "--rerun-connect", metavar="HOST:PORT", help="stream the Rerun recording to a viewer")] = None,
    no_start: Annotated[bool, typer.Option(
        "--no-start", help="do not start the run at launch (start it with POST /api/session)")] = False,
) -> int:
    return common.invoke(run, dict(locals()))


# Kernel send buffer of every accepted connection (inherited from the listening socket on Linux).
# Loopback/LAN autotuning would let a stalled tablet swallow up to 4 MB (minutes of frames) before
# a send blocks; 16 KiB (the kernel doubles it) keeps a slow tablet at most a few frames behind
# and makes the send timeout drop a stalled one within seconds.
SNDBUF_BYTES = 16 * 1024


def listen_socket(host: str, port: int, sndbuf_bytes: int = SNDBUF_BYTES) -> socket.socket:
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise CliError(f"cannot resolve --host {host!r}: {exc.strerror}") from None
    fam, _, _, _, addr = infos[0]
    s = socket.socket(fam, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, sndbuf_bytes)
    try:
        s.bind(addr)
    except OSError as exc:
        s.close()
        why = "in use" if exc.errno == errno.EADDRINUSE else exc.strerror
        raise CliError(f"cannot listen on {host}:{port}: {why}") from None
    s.listen(128)
    s.set_inheritable(True)
    return s


MAX_KEY_FILE_BYTES = 4096


def read_key_file(path: str) -> str:
    """The V2I HMAC key from a file (its text, surrounding whitespace stripped)."""
    try:
        p = Path(path)
        if p.stat().st_size > MAX_KEY_FILE_BYTES:
            raise CliError(f"--v2i-key-file {path}: larger than {MAX_KEY_FILE_BYTES} bytes")
        key = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise CliError(f"--v2i-key-file {path}: cannot read it ({exc})") from None
    if not key:
        raise CliError(f"--v2i-key-file {path}: empty")
    return key


def build(args):
    """Validate the options and build the app (raises ``CliError`` on user errors). Returns
    ``(app, settings)``; the settings hold the address to listen on."""
    v2i_allow = list(args.v2i_allow) if args.v2i_allow else None
    key_file = args.v2i_key_file
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port),
                                   ("runs_dir", Path(args.runs_dir) if args.runs_dir else None),
                                   ("v2i_allow", v2i_allow),
                                   ("v2i_key", read_key_file(key_file) if key_file else None))
                 if v is not None}
    try:
        settings = Settings.from_env(**overrides)  # the CLI's options over ECOHEAT_* and .env
    except ValueError as exc:
        raise CliError(str(exc)) from None
    mode = args.mode or ("replay" if args.replay else "sim")
    if mode == "replay" and not args.replay:
        raise CliError("--mode replay needs --replay LOG")
    if args.replay and mode != "replay":
        raise CliError(f"--replay LOG cannot be used with --mode {mode}")
    if not (0 < settings.port < 65536):
        raise CliError(f"--port {settings.port} out of range (1..65535)")
    common.check_option(LiveSettings, "speedup", args.speedup, "--speedup")
    common.check_option(RunParams, "ambient_c", args.ambient_c, "--ambient-c")
    common.check_option(RunParams, "seed", args.seed, "--seed")
    common.check_option(RunParams, "eco_cruise_mps", args.eco_cruise_mps, "--eco-cruise-mps")
    start = common.start_conditions(args.cold_start, args.soak_min)
    if mode != "sim" and (start["cold_start"] or start["soak_min"] is not None):
        raise CliError("--cold-start/--soak-min apply to --mode sim (a replay starts where its "
                       "log did; a live car where it is)")
    replay_log = None
    if mode == "live" and args.speedup != 1.0:
        raise CliError("--speedup applies to sim and replay only (live runs in real time)")
    named, spec = args.scenario, args.profile
    trip: dict = {"scenario": named or "corridor"}
    if spec is not None:
        if mode != "sim":
            raise CliError("--profile applies to --mode sim")
        if named is not None:
            raise CliError("--profile and --scenario cannot be used together (a profile is "
                           "its own scenario)")
        prof = common.load_profile(spec)
        trip = {k: getattr(profile_params(prof.t_s, prof.v_mps, ambient_c=args.ambient_c,
                                          label=str(spec)), k)
                for k in ("scenario", "profile", "profile_t_s", "profile_v_mps")}
    params = RunParams(mode=mode, ambient_c=args.ambient_c, heating=args.heating,
                       driving=args.driving, seed=args.seed, can_sim=args.can_sim,
                       eco_cruise_mps=args.eco_cruise_mps, **trip, **start)
    live = LiveSettings(speedup=args.speedup, can_interface=args.can_interface,
                        can_channel=args.can_channel, v2i_feed=args.v2i_feed)
    try:
        if args.replay:
            replay_log = read_ticklog(args.replay)  # bounded; tick_hz, times, k checked
            if replay_log.lost:
                log.warning("%s: %s; serving the ticks present", args.replay,
                            replay_log.lost_summary())
            if replay_log.error:
                log.warning("%s: %s; serving the %d ticks read", args.replay, replay_log.error,
                            len(replay_log.ticks))
            if not replay_log.ticks:
                raise CliError(f"{args.replay}: no ticks to replay")
            make_stack(params_from_header(replay_log.header))
        else:
            _, scenario = make_stack(params)
            key = settings.v2i_key.get_secret_value() if settings.v2i_key is not None else None
            probe = make_source(params, live=live, scenario=scenario, v2i_allow=settings.v2i_allow,
                                v2i_key=key)  # live mode says what it needs here
            close = getattr(probe, "close", None)
            if close is not None:  # live: the bus opens; release it until the run starts
                close(0.0)
    except (TickLogError, SourceUnavailable, ValueError) as exc:
        raise CliError(str(exc)) from None
    runs_dir = Path(settings.runs_dir)
    if args.rerun:
        from ecoheat_server.rerun_log import (  # lazy: rerun-sdk
            RerunError,
            check_rrd_path,
        )

        try:  # the first run's .rrd goes next to its tick log: refuse an unusable place now
            runs_dir.mkdir(parents=True, exist_ok=True)
            check_rrd_path(Path(args.rerun_save) if args.rerun_save
                           else sidecar(args.log, ".rrd") if args.log
                           else runs_dir / "check.rrd")
        except (RerunError, OSError) as exc:
            raise CliError(f"--rerun: {exc}") from None
    from ecoheat_server.app import (  # after the checks: a bad input is refused before it loads
        create_app,  # lazy: fastapi loads for serve, not every command
    )

    app = create_app(settings, params=params, live=live, replay_log=replay_log,
                     autostart=not args.no_start, log_path=args.log, rerun=args.rerun,
                     rerun_connect=args.rerun_connect,
                     rerun_save=Path(args.rerun_save) if args.rerun_save else None)
    return app, settings


def uvicorn_config(app, settings, *, level: str | None = None):
    """uvicorn's configuration: our address, the CLI's log level and handler, websocket size cap,
    the websocket idle timeout (a keepalive ping every ``ws_idle_timeout_s / 2``; no pong within
    as long again closes the connection, counted ``refused["ws_idle"]``) and its control-frame cap
    (``ws_control_per_s``, ``refused["ws_control"]``), a deadline on each request
    (``request_timeout_s``, ``refused["http_slow"]`` / ``["http_slow_body"]``), the HTTP
    connections per address (``max_connections_per_addr``, ``refused["http_per_addr"]``) and
    the keep-alive timeout (``keep_alive_timeout_s``)."""
    import uvicorn  # lazy: the web server loads for serve, not every command

    from ecoheat_server.app import (  # lazy: as above
        idle_ws_protocol,
        request_deadline_http_protocol,
    )

    level = level or common.current_level()
    idle = float(settings.ws_idle_timeout_s)
    refused = getattr(getattr(app, "state", None), "refused", None)
    proto = idle_ws_protocol(refused, settings.ws_control_per_s) if refused is not None else None
    http = request_deadline_http_protocol(refused, settings.request_timeout_s,
                                          settings.max_connections_per_addr) \
        if refused is not None else None
    return uvicorn.Config(app, host=settings.host, port=settings.port, log_level=level,
                          log_config=common.uvicorn_log_config(level),
                          access_log=level == "debug" or level == "info",
                          ws_max_size=64 * 1024, lifespan="on", ws=proto or "auto",
                          http=http or "auto", timeout_keep_alive=settings.keep_alive_timeout_s,
                          ws_ping_interval=idle / 2, ws_ping_timeout=idle / 2)


def run(args) -> int:
    import uvicorn  # lazy: the web server loads for serve, not every command

    app, settings = build(args)
    host, port = settings.host, settings.port
    sock = listen_socket(host, port)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    print(f"ecoheat: tablet page at http://{shown}:{port}/  (API docs /docs, "
          f"stream /ws/advisory)", flush=True)
    if host not in LOCAL_HOSTS:
        log.warning("listening on %s: other machines can reach the (read-only) tablet stream; "
                    "requests must name an allowed Host (%s): add the name or address tablets "
                    "use to ECOHEAT_ALLOWED_HOSTS", host, ", ".join(settings.allowed_hosts))
    if settings.token is None:
        log.warning("session control disabled (set ECOHEAT_TOKEN to enable POST /api/session)")
    server = uvicorn.Server(uvicorn_config(app, settings))
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl-C after its graceful shutdown
        pass
    finally:
        sock.close()
    rt = app.state.session.runtime
    if rt is not None and rt.log_path is not None:
        print(f"ecoheat: stopped; tick log {rt.log_path} ({rt.ticks} ticks)", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m ecoheat_server.commands.serve [OPTIONS]``: serve alone (the same options)."""
    app = common.new_app(help=HELP)
    app.command(NAME, help=HELP)(command)
    common.configure_logging(common.level_from_env())
    return common.run_app(app, argv, prog_name="ecoheat serve")


if __name__ == "__main__":
    sys.exit(main())
