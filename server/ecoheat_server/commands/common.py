"""What the ``ecoheat`` sub-commands share: the typer app's conventions and one-line errors,
logging (``--log-level``, uvicorn's too), the ``--profile`` option, the options of the run
configuration (``config_option``: a ``RunParams`` / ``LiveSettings`` field's type, range and doc),
progress bars.

Errors: a ``CliError`` (a user error) or a usage error (unknown option, bad choice, missing
argument) prints one line ``ecoheat: error: ...`` on stderr, no traceback, exit 2. Typer's own
API only (typer >= 0.26 vendors click: nothing here imports ``click``)."""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sys
import types
import typing

import typer
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from ecoheat_core.loop.contracts import Sink
from ecoheat_core.loop.params import (
    RunParams,
    bounds,
    check_field,
    describe,
    field_type,
)
from ecoheat_core.profiles import (
    BUILTIN_PROFILES,
    ProfileError,
    profile_by_name_or_path,
)
from ecoheat_server.errors import CliError

PROG = "ecoheat"
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "show_default": True,
                    "max_content_width": 100}

# ---------------------------------------------------------------- the app and its errors


def new_app(**kw) -> typer.Typer:
    """A typer app with the project's conventions: plain (click-style) help, which never wraps an
    option name away nor reads help texts as markup; no shell-completion options; tracebacks of
    real bugs left as Python prints them."""
    kw.setdefault("context_settings", CONTEXT_SETTINGS)
    return typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                       rich_markup_mode=None, **kw)


def _one_line(text: str) -> str:
    return " ".join(str(text).replace("Value error, ", "").split())


def run_app(app: typer.Typer, argv: list[str] | None, prog_name: str = PROG) -> int:
    """Run ``app`` on ``argv`` and return the exit code: the command's return value (0 when
    ``None``); 2 on a user error (one line on stderr); 130 on Ctrl-C."""
    try:
        rv = app(args=list(sys.argv[1:] if argv is None else argv), prog_name=prog_name,
                 standalone_mode=False)
    except CliError as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except typer.TyperException as exc:  # usage errors (unknown option, bad value, ...)
        ctx = getattr(exc, "ctx", None)
        hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        print(f"{PROG}: error: {_one_line(exc.format_message())}{hint}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2) or 2)
    except typer.Abort:
        return 130
    except KeyboardInterrupt:
        return 130
    return int(rv or 0)


def invoke(run, params: dict) -> int:
    """Call a command's ``run(args)`` with the typer callback's parameters as its namespace."""
    try:
        return int(run(types.SimpleNamespace(**params)) or 0)
    except BrokenPipeError:  # output piped into `head` and closed
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


# ---------------------------------------------------------------- logging
LOG_LEVELS = ("debug", "info", "warning", "error", "critical")
LogLevel = typing.Literal[LOG_LEVELS]
LOG_LEVEL_ENV = "ECOHEAT_LOG_LEVEL"
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class _StderrHandler(logging.StreamHandler):
    """Writes to the ``sys.stderr`` of the moment (tests swap it), never a stale stream."""

    _ecoheat = True

    def __init__(self) -> None:
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:
        pass


def configure_logging(level: str = "warning") -> None:
    """One handler on the root logger (stderr), replaced on each call; the level for all,
    the handler's too: a library that sets its own loggers lower (dask's ``distributed`` logs
    its cluster's start and stop at INFO) does not print below the CLI's level."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_ecoheat", False):
            root.removeHandler(h)
    handler = _StderrHandler()
    handler.setLevel(level.upper())
    handler.setFormatter(logging.Formatter(LOG_FORMAT, datefmt="%H:%M:%S"))
    root.addHandler(handler)
    root.setLevel(level.upper())
    logging.captureWarnings(True)


def level_from_env(default: str = "warning") -> str:
    """``ECOHEAT_LOG_LEVEL`` when it names a level, else ``default`` (for entry points without
    the ``--log-level`` option)."""
    level = os.environ.get(LOG_LEVEL_ENV, "").strip().lower()
    return level if level in LOG_LEVELS else default


def current_level() -> str:
    """The root logger's level name, lower case (``warning`` unless ``--log-level`` said)."""
    return logging.getLevelName(logging.getLogger().getEffectiveLevel()).lower()


def uvicorn_log_config(level: str | None = None) -> dict:
    """uvicorn's ``log_config``: its loggers at our level, through our root handler (no handlers
    of their own, so the format and the stream are the CLI's)."""
    lvl = (level or current_level()).upper()
    loggers = {name: {"level": lvl, "handlers": [], "propagate": True}
               for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi")}
    return {"version": 1, "disable_existing_loggers": False, "loggers": loggers}


# ---------------------------------------------------------------- --profile
PROFILE_METAVAR = "FILE.csv|" + "|".join(BUILTIN_PROFILES)
PROFILE_HELP = "a t_s,v_mps CSV file or the name of a built-in trip"


def load_profile(spec: str):
    """The ``--profile`` of any command: a built-in trip by name or a ``t_s,v_mps`` CSV file.
    ``CliError`` with one line naming the file and line."""
    try:
        return profile_by_name_or_path(spec)
    except ProfileError as exc:  # names the file and line, or the unknown name and the choices
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"--profile {spec}: {exc}") from None


# ---------------------------------------------------------------- the run configuration's options
def config_option(model: type, name: str, *decls: str, help: str | None = None,
                  note: str = "", optional: bool = False, **kw):
    """The type of an option that sets ``model``'s field ``name`` (``RunParams``,
    ``LiveSettings``): the field's validated type (typer checks its range, finiteness and type
    with it, and names the option on an error) annotated with ``typer.Option(*decls, ...)``
    (default ``--name-with-dashes``); the help is the field's doc (or ``help``), then ``note``;
    ``optional``: the option may be left out (``None``) where the field may not."""
    text = (help if help is not None else describe(model, name)) + (f"; {note}" if note else "")
    b = bounds(model, name)
    return typing.Annotated[field_type(model, name, optional=optional), typer.Option(
        *(decls or ("--" + name.replace("_", "-"),)),
        help=text + (f" (within {b.text()})" if b is not None else ""), **kw)]


def check_option(model: type, name: str, value, flag: str):
    """``value`` of the option ``flag`` checked as ``model``'s field ``name`` (for a ``run(args)``
    called without the typer command); ``None`` stays ``None``. ``CliError`` naming the flag."""
    if value is None:
        return None
    try:
        return check_field(model, name, value)
    except ValueError as exc:
        raise CliError(f"{flag} {value}: {exc}") from None


def command_params(command) -> list:
    """The parameters typer builds from a command's signature (``TyperOption`` /
    ``TyperArgument``: ``name``, ``opts``, ``secondary_opts``, ``metavar``, ``type_descriptor``
    whose ``validation_annotation`` carries a range), as ``ecoheat`` parses them."""
    app = new_app()
    app.command()(command)
    return list(typer.main.get_command(app).params)


def parse_args(command, argv: list[str]) -> types.SimpleNamespace:
    """The namespace a command's ``run(args)`` gets from the command line ``argv``, parsed by typer
    as ``ecoheat`` parses it (for callers that build a command without running it: tests)."""
    got: dict = {}

    @functools.wraps(command)
    def capture(**kw) -> None:
        got.update(kw)

    app = new_app()
    app.command()(capture)
    app(args=list(argv), prog_name=PROG, standalone_mode=False)
    return types.SimpleNamespace(**got)


# ---------------------------------------------------------------- --cold-start / --soak-min
COLD_START_HELP = ("start cold: coolant, engine and cabin at ambient (a car parked overnight); "
                   "default: warm (the plant's calibrated warm state)")
SOAK_MIN_HELP = ("start after M minutes parked from the warm state (Newton cooling of the coolant "
                 "through the block loss, docs/calibration.md); 0 = warm")
ColdStart = typing.Annotated[bool, typer.Option("--cold-start", help=COLD_START_HELP)]


SoakMin = config_option(RunParams, "soak_min", "--soak-min", metavar="M", show_default=False,
                        help=SOAK_MIN_HELP)


def start_conditions(cold_start: bool = False, soak_min: float | None = None) -> dict:
    """The run parameters of ``--cold-start`` / ``--soak-min`` (``RunParams.cold_start``,
    ``RunParams.soak_min``); ``CliError`` naming the flag on a bad value."""
    if soak_min is not None and cold_start:
        raise CliError("--cold-start and --soak-min exclude each other (a cold start is a "
                       "full soak)")
    return {"cold_start": bool(cold_start),
            "soak_min": check_option(RunParams, "soak_min", soak_min, "--soak-min")}


# ---------------------------------------------------------------- progress
QUIET_HELP = "no progress bar (there is none either when stderr is not a terminal)"


def progress_on(quiet: bool = False) -> bool:
    """A progress bar only on a terminal, and not with ``--quiet``."""
    try:
        return not quiet and sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def progress_bar(enabled: bool, **kw):
    """A tqdm bar on stderr (``None`` when not ``enabled``); log records and what the block
    prints to stdout go above the bar instead of through it."""
    if not enabled:
        yield None
        return
    kw.setdefault("dynamic_ncols", True)
    kw.setdefault("leave", False)
    with logging_redirect_tqdm(), tqdm(file=sys.stderr, **kw) as bar:
        yield bar


class _AboveTheBar:
    """A text stream whose lines go to ``tqdm.write`` on stderr (above any bar)."""

    def __init__(self) -> None:
        self._buf = ""

    def write(self, s: str) -> int:
        self._buf += s
        *lines, self._buf = self._buf.split("\n")
        for line in lines:
            tqdm.write(line, file=sys.stderr)
        return len(s)

    def flush(self) -> None:
        if self._buf:
            self.write("\n")

    def isatty(self) -> bool:
        return False


@contextlib.contextmanager
def chatter_to_stderr(enabled: bool):
    """While ``enabled``: the progress lines that library code prints to stdout go to stderr
    (above the bar), so stdout keeps only the command's result (``--json`` stays parseable)."""
    if not enabled:
        yield
        return
    stream = _AboveTheBar()
    with contextlib.redirect_stdout(stream):
        yield
    stream.flush()


class ProgressSink(Sink):
    """A tick-loop sink (``tick``/``close``) moving a bar by one unit per ``ticks_per_unit``."""

    def __init__(self, bar, ticks_per_unit: int = 1) -> None:
        self.bar = bar
        self.per = max(int(ticks_per_unit), 1)
        self._units = 0

    def tick(self, k, inp, out, extra) -> None:
        units = (k + 1) // self.per
        if units > self._units:
            self.bar.update(units - self._units)
            self._units = units

    def close(self, reason) -> None:
        self.bar.refresh()
