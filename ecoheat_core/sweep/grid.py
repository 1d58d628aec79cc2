"""Experiment grids as data: a TOML file names the trip source, the axes and their values; the
grid expands into tasks, each one trip through the product's loop, some depending on another's
result (the DP optimum and the eco-heating trip on the eco trajectory need the eco trip first).

    [sweep]
    name = "heating-vs-ambient"
    trip = "corridor"            # corridor | eco-trajectory | profile:NAME | file:PATH.csv
    baseline = { heating = "constant" }   # what a saving is measured against (optional)
    metrics = ["e_eq_mj", "fuel_g"]       # row columns the summary reports too (optional)

    [axes]
    seed = { start = 0, stop = 10 }      # or a list: [0, 1, 2]
    ambient_c = [-11.0, -5.0, 0.0, 7.0]
    heating = ["constant", "eco", "eco-predictive"]
    driving = ["eco"]                    # corridor: eco | normal | optimal (the DP optimum)

Axes: ``seed``, ``ambient_c``, ``heating``, ``driving``, ``penetration``, ``cold_start``,
``soak_min``, ``profile`` (built-in names or a profile file for ``trip = "profile:"`` grids),
``trip_seed`` (the eco-trajectory's corridor seed where it is not the driver's ``seed``),
``extend_stop_s`` (the eco-heating profile: the third stop made this much longer; eco-trajectory
trips default to 60 s). Values are checked against their registries and ranges (the axes that are
run parameters against ``loop.params.RunParams``'s fields: their types, ranges and defaults are
declared there, once; ``trip_seed`` is a seed as ``seed`` is); errors name the TOML line, as do a range whose start, stop or step is not an integer or whose step is 0, a
``file:`` trip whose file does not exist, a ``profile:NAME`` that names no built-in nor a file,
and a metric that is no row column (``known_metrics``).

Bounds (a grid is untrusted input; beyond one it is refused with ``GridError``, before anything
is expanded or run): a file of at most ``MAX_GRID_BYTES`` = 1 MiB of UTF-8 text, lines of at
most ``MAX_GRID_LINE_BYTES`` = 64 KiB, at most ``MAX_GRID_TASKS`` = 100,000 tasks (the product of
the axes' lengths, a range's length counted before it is expanded; the named grids have at most
~500). A ``file:`` trip or a profile file that a grid file names is confined to that file's
folder (``..``, an absolute path or a symlink that leaves it is refused); paths given by a
command's flags (``with_axes``) are the user's own. ``driving = "optimal"`` is the eco trip's
drivable DP optimum, ``"optimal_unconstrained"`` the unconstrained one
(``experiments.trips.dp_optimum``, ``unconstrained_benchmark``), ``"optimal_equal_time"`` the
drivable one at the normal trip's time; ``"eco_followed"`` / ``"normal_followed"`` the eco / normal
trip's speed trace driven again as a fixed profile by the advice-following person (the paper's
protocol: the driver follows a recorded trajectory on the tablet).

``cases = [{ driving = "normal", heating = "constant" }, ...]`` is an axis whose values each set
several axes at once (the combined experiment's four cases rather than the full product).
``[sweep] depends_on = { driving = "eco", heating = "constant" }``: every other task needs the
result of the task with those settings and the rest alike (combined: the comfort warm-up of eco +
constant heating). ``[sweep] beta = { v_mph = [...], beta = [...] }``: a beta table the profile
trips carry. ``[sweep] experiment = "eco-driving"``: the grid is that experiment's; the sweep then
also writes its ``result.json`` (``ecoheat sweep``; docs/scaling.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.heating.registry import HEATING_MODES
from ecoheat_core.loop.params import RunParams, check_field, default
from ecoheat_core.loop.summary import SUMMARY_ORDER, plant_truth
from ecoheat_core.params import ParamError
from ecoheat_core.profiles import BUILTIN_PROFILES, is_profile_name
from ecoheat_core.sweep.trips import LOOP_TRIPS, LoopTrips

# the axes that are run parameters (``RunParams``' fields: type, range and default from there)
PARAM_AXES = ("seed", "ambient_c", "heating", "driving", "penetration", "cold_start", "soak_min",
              "profile")
# the grid's own axes: the eco-trajectory's corridor seed, the eco-heating profile's longer stop
GRID_AXES = {"trip_seed": None, "extend_stop_s": None}
AXES = (*PARAM_AXES, *GRID_AXES)
# axes a task's key leaves out while they hold their default (the keys of grids written before
# them stay valid): the grid's own
KEY_OPTIONAL = tuple(GRID_AXES)
EXTEND_STOP_MAX_S = 3600.0
MAX_GRID_BYTES = 1 << 20
MAX_GRID_LINE_BYTES = 64 << 10
MAX_GRID_TASKS = 100_000
DEFAULTS = {**{a: default(RunParams, a) for a in PARAM_AXES}, **GRID_AXES}


class GridError(ValueError):
    """A grid that cannot run: the message names the TOML line."""


@dataclass(frozen=True)
class Task:
    """One trip of a grid: its settings (the axes' values), a stable key, and the key of the
    task whose result it needs (``None``: independent)."""

    settings: tuple  # sorted (axis, value) pairs
    trip: str
    key: str
    depends_on: str | None = None
    beta: tuple | None = None  # (v_mph, beta): the grid's beta table, else the calibrated file's

    def get(self, axis: str):
        return dict(self.settings).get(axis, DEFAULTS[axis])

    def as_dict(self) -> dict:
        return {a: self.get(a) for a in AXES}


@dataclass
class Grid:
    name: str
    trip: str
    axes: dict
    baseline: dict = field(default_factory=dict)
    path: Path | None = None
    metrics: tuple = ()
    experiment: str | None = None
    depends_on: dict = field(default_factory=dict)
    beta: dict | None = None  # {"v_mph": [...], "beta": [...], "calibration": {...}}
    trips: LoopTrips = LOOP_TRIPS  # what its trips are (``sweep.trips``): parsed and run with it

    def settings(self) -> list[dict]:
        """Every combination of the axes' values (a ``cases`` value sets several axes)."""
        names = list(self.axes)
        out = []
        for values in itertools.product(*(self.axes[n] for n in names)):
            s = {}
            for n, v in zip(names, values):
                s.update(v if n == "cases" else {n: v})
            out.append(s)
        return out

    def tasks(self) -> list[Task]:
        """Every task, dependencies first (a dependency may be added although no axis value
        asks for it: the trip catalog's ``dependency``, e.g. the eco trip of a DP optimum).
        With ``depends_on``, every other task needs the one of those settings instead, which
        brings its own dependency (and passes its payload on)."""
        out: dict[str, Task] = {}
        for s in self.settings():
            t = self._task(s, s.pop("trip", self.trip), out)
            if t.key in out and out[t.key].depends_on is None and t.depends_on is None:
                continue
            out[t.key] = t
        depth: dict[str, int] = {}

        def depth_of(k: str) -> int:  # a chain's tasks after their dependency (dask's order)
            if k not in depth:
                d = out[k].depends_on
                depth[k] = 0 if d is None else 1 + depth_of(d)
            return depth[k]

        return sorted(out.values(), key=lambda t: (depth_of(t.key), t.key))

    def _task(self, s: dict, trip: str, out: dict) -> Task:
        dep = None
        if self.depends_on and any(s.get(a, DEFAULTS[a]) != v for a, v in self.depends_on.items()):
            if self.trips.derived(s.get("driving")):
                raise GridError(f"{self.name}: a task has one dependency: depends_on cannot be "
                                "combined with the DP optima or the followed trajectories")
            d = self._task({**s, **self.depends_on}, trip, out)
        else:
            need = self.trips.dependency(s, trip, DEFAULTS)
            d = None if need is None else make_task(need[0], need[1], experiment=self.experiment)
        if d is not None:
            out.setdefault(d.key, d)
            dep = d.key
        return make_task(s, trip, depends_on=dep, experiment=self.experiment, beta=self.beta)

    def with_axes(self, **axes) -> "Grid":
        """This grid with some axes replaced (the experiments' CLI flags: ``--runs``/``--seed``
        -> ``seed``, ``--penetration``, ``--cold-start``, ``--soak-min``), values checked as a
        TOML's are."""
        new = dict(self.axes)
        for name, vals in axes.items():
            if name == "cases":
                new[name] = _check_cases(list(vals), self.name, self.path, self.trips)
                for a in {a for c in new[name] for a in c}:
                    new.pop(a, None)  # the cases set it
                continue
            if name not in AXES:
                raise GridError(f"{self.name}: unknown axis {name!r} (known: {', '.join(AXES)})")
            vals = list(vals) if isinstance(vals, (list, tuple, range)) else [vals]
            if not vals:
                raise GridError(f"{self.name}: axis {name!r} is empty")
            _check_count(len(vals), self.name, f"axis {name!r}")
            new[name] = [_check_value(name, v, self.name, self.trips) for v in vals]
        _check_count(math.prod(len(v) for v in new.values()), self.name)
        return dataclasses.replace(self, axes=new)

    def single(self, axis: str):
        """The one value of ``axis`` over the grid's tasks (an experiment that takes one),
        else ``GridError``."""
        vals = {repr(s.get(axis, DEFAULTS[axis])): s.get(axis, DEFAULTS[axis])
                for s in self.settings()}
        if len(vals) != 1:
            raise GridError(f"{self.name}: the {self.experiment or 'grid'} takes one value of "
                            f"{axis}, not {sorted(vals)}")
        return next(iter(vals.values()))


def make_task(settings: dict, trip: str, depends_on: str | None = None,
              experiment: str | None = None, beta: dict | None = None) -> Task:
    full = {a: settings.get(a, DEFAULTS[a]) for a in AXES}
    doc = {"trip": trip, **{a: v for a, v in full.items()
                            if not (a in KEY_OPTIONAL and v is None)}}
    if experiment:  # an experiment's row carries its record: not a plain sweep's row
        doc["experiment"] = experiment
    bt = None
    if beta is not None and trip != "corridor":  # profile trips carry it (their parameters)
        bt = (tuple(float(x) for x in beta["v_mph"]), tuple(float(x) for x in beta["beta"]))
        doc["beta"] = [list(bt[0]), list(bt[1])]
    blob = json.dumps(doc, sort_keys=True)
    key = hashlib.sha1(blob.encode()).hexdigest()[:16]
    return Task(settings=tuple(sorted(full.items())), trip=trip, key=key, depends_on=depends_on,
                beta=bt)


def _line_of(text: str, needle: str) -> int:
    for i, line in enumerate(text.splitlines(), start=1):
        if line.strip().startswith(needle):
            return i
    return 0


def _check_value(axis: str, v, where: str, trips: LoopTrips = LOOP_TRIPS,
                 folder: Path | None = None):
    def bad(msg):
        raise GridError(f"{where}: {axis} = {v!r}: {msg}")

    if axis in ("seed", "ambient_c", "penetration", "cold_start", "soak_min", "trip_seed"):
        if axis == "soak_min" and v is None:
            bad("a number of minutes")  # TOML has no null: only a with_axes caller gives None
        try:  # a trip_seed is a seed
            v = check_field(RunParams, "seed" if axis == "trip_seed" else axis, v)
        except ValueError as exc:
            bad(str(exc))
    elif axis == "heating":
        if v not in HEATING_MODES:
            bad(f"unknown heating mode (known: {', '.join(HEATING_MODES)})")
    elif axis == "driving":
        if v not in trips.drivings:
            bad(f"unknown driving mode (known: {', '.join(trips.drivings)})")
    elif axis == "extend_stop_s":
        if isinstance(v, bool) or not isinstance(v, (int, float)) \
                or not 0.0 <= v <= EXTEND_STOP_MAX_S:
            bad(f"seconds within 0..{EXTEND_STOP_MAX_S:.0f}")
        v = float(v)
    elif axis == "profile":
        why = _profile_problem(v, folder)
        if why:
            bad(why)
    return v


def _profile_problem(v, folder: Path | None = None) -> str | None:
    """Why ``v`` names no profile (``profiles.profile_by_name_or_path``: a built-in, a
    ``city-family-N``, a CSV file, within ``folder`` when given), else ``None``."""
    if is_profile_name(v):
        return None
    if isinstance(v, str) and Path(v).is_file():
        return _outside(Path(v), folder)
    return (f"unknown built-in profile (known: {', '.join(BUILTIN_PROFILES)}, city-family-N) "
            "and no such file")


def _outside(p: Path, folder: Path | None) -> str | None:
    """Why the file ``p`` (as given) is not within ``folder`` (the grid file's; ``None``: no
    confinement), else ``None``."""
    if folder is None:
        return None
    real, root = p.resolve(), folder.resolve()
    if real != root and root not in real.parents:
        return f"outside the grid's folder {root} (a grid names files beside it only)"
    return None


def parse_grid(text: str, *, path: Path | None = None, trips: LoopTrips = LOOP_TRIPS) -> Grid:
    """The grid of a TOML text, its values checked (``GridError`` naming the line); ``trips``:
    what its trips may be (the loop's own, or ``experiments.tasks.TRIPS``)."""
    where0 = str(path) if path else "grid"
    folder = path.parent if path is not None else None  # a grid file's paths stay beside it
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"{where0}: {exc}") from None
    unknown = sorted(set(doc) - {"sweep", "axes"})
    if unknown:
        raise GridError(f"{where0}:{_line_of(text, '[' + unknown[0])}: unknown table [{unknown[0]}]")
    sw = doc.get("sweep") or {}
    known_sw = {"name", "trip", "baseline", "metrics", "experiment", "depends_on", "beta"}
    for k in sw:
        if k not in known_sw:
            raise GridError(f"{where0}:{_line_of(text, k)}: unknown key {k!r} in [sweep]")
    trip = _check_trip(sw.get("trip", "corridor"), f"{where0}:{_line_of(text, 'trip')}", path,
                       trips, folder)
    kind = trip.split(":", 1)[0]
    axes_doc = doc.get("axes")
    if not isinstance(axes_doc, dict) or not axes_doc:
        raise GridError(f"{where0}: a grid needs an [axes] table with at least one axis")
    axes = {}
    for name, vals in axes_doc.items():
        where = f"{where0}:{_line_of(text, name)}"
        if name == "cases":
            axes[name] = _check_cases(vals, where, path, trips, folder)
            continue
        if name not in AXES:
            raise GridError(f"{where}: unknown axis {name!r} (known: {', '.join(AXES)})")
        if isinstance(vals, dict):
            vals = _range(name, vals, where)
        if not isinstance(vals, list):
            vals = [vals]
        if not vals:
            raise GridError(f"{where}: axis {name!r} is empty")
        _check_count(math.prod(len(v) for v in axes.values()) * len(vals), where)
        checked = [_check_value(name, v, where, trips, folder) for v in vals]
        if len(set(map(repr, checked))) != len(checked):
            raise GridError(f"{where}: axis {name!r} repeats a value")
        axes[name] = checked
    _check_count(math.prod(len(v) for v in axes.values()), where0)
    if kind == "profile" and trip != "profile:" and "profile" in axes:
        raise GridError(f"{where0}: give the profile either in trip or as an axis, not both")
    in_cases = {a for c in axes.get("cases", ()) for a in c}
    if in_cases & set(axes):
        raise GridError(f"{where0}:{_line_of(text, 'cases')}: {sorted(in_cases & set(axes))[0]} "
                        "is set both by the cases and as an axis")
    baseline = sw.get("baseline") or {}
    for k, v in baseline.items():
        if k not in AXES:
            raise GridError(f"{where0}:{_line_of(text, 'baseline')}: baseline axis {k!r} unknown")
        _check_value(k, v, f"{where0}:{_line_of(text, 'baseline')}", trips, folder)
    depends_on = sw.get("depends_on") or {}
    for k, v in depends_on.items():
        where = f"{where0}:{_line_of(text, 'depends_on')}"
        if k not in AXES:
            raise GridError(f"{where}: depends_on axis {k!r} unknown")
        _check_value(k, v, where, trips, folder)
    beta = sw.get("beta")
    if beta is not None:
        _check_beta(beta, f"{where0}:{_line_of(text, 'beta')}")
    experiment = sw.get("experiment")
    if experiment is not None and experiment not in trips.experiments:
        raise GridError(f"{where0}:{_line_of(text, 'experiment')}: experiment {experiment!r}: "
                        f"one of {', '.join(trips.experiments) or 'none: the loop trips only'}")
    metrics = _check_metrics(sw.get("metrics", []), f"{where0}:{_line_of(text, 'metrics')}")
    return Grid(name=str(sw.get("name") or (path.stem if path else "sweep")), trip=trip,
                axes=axes, baseline=dict(baseline), path=path, metrics=metrics,
                experiment=experiment, depends_on=dict(depends_on), beta=beta, trips=trips)


def _check_trip(trip, where: str, path: Path | None = None,
                trips: LoopTrips = LOOP_TRIPS, folder: Path | None = None) -> str:
    kind = trip.split(":", 1)[0] if isinstance(trip, str) else None
    if kind not in trips.kinds or (kind in ("profile", "file") and ":" not in trip):
        names = [{"profile": "profile:NAME", "file": "file:PATH.csv"}.get(k, k) for k in trips.kinds]
        raise GridError(f"{where}: trip {trip!r}: one of {', '.join(names)}")
    arg = trip.split(":", 1)[1] if ":" in trip else ""
    if kind == "file":
        p = Path(arg)
        if not p.is_absolute() and path is not None:
            p = (path.parent / p).resolve()
            trip = f"file:{p}"
        if not p.is_file():
            raise GridError(f"{where}: trip {'file:' + arg!r}: no such file ({p})")
        why = _outside(p, folder)
        if why:
            raise GridError(f"{where}: trip {'file:' + arg!r}: {why}")
    elif kind == "profile" and arg:
        why = _profile_problem(arg, folder)
        if why:
            raise GridError(f"{where}: trip {trip!r}: {why}")
    return trip


def _range(axis: str, r: dict, where: str) -> list[int]:
    """The values of a range axis ``{ start = A, stop = B, step = C }`` (integers, as Python's
    ``range``; ``start`` 0 and ``step`` 1 by default)."""
    if set(r) - {"start", "stop", "step"} or "stop" not in r:
        raise GridError(f"{where}: {axis}: a range is {{ start = A, stop = B }} (and step = C)")
    ends = {"start": r.get("start", 0), "stop": r["stop"], "step": r.get("step", 1)}
    for k, v in ends.items():
        if isinstance(v, bool) or not isinstance(v, int):
            raise GridError(f"{where}: {axis}: range {k} = {v!r}: an integer (a list takes "
                            "other values)")
    if ends["step"] == 0:
        raise GridError(f"{where}: {axis}: range step = 0: a step is a non-zero integer")
    r = range(ends["start"], ends["stop"], ends["step"])
    _check_count(len(r), where, f"the range of {axis}")
    return list(r)


def _check_count(n: int, where: str, what: str = "the grid") -> None:
    """``GridError`` when ``n`` tasks (``what`` expands to them) pass ``MAX_GRID_TASKS``."""
    if n > MAX_GRID_TASKS:
        raise GridError(f"{where}: {what} expands to {n} tasks, more than the {MAX_GRID_TASKS} "
                        "a grid may have")


def known_metrics() -> tuple[str, ...]:
    """The row columns a grid's ``metrics`` may name: the trip summary's keys
    (``loop.summary``), the plant's ground truth (``plant_truth_*``), the HVAC commands the
    plant rejected, and the task's own wall time."""
    truth = plant_truth({"engine_on": [], "heat_forced": [], "fuel_rate_gps": [],
                         "heat_request": []}, 1.0)
    return (*SUMMARY_ORDER, "invalid_samples", "hvac_rejected_commands",
            *(f"plant_truth_{k}" for k in truth), "wall_s")


def _check_metrics(metrics, where: str) -> tuple[str, ...]:
    known = known_metrics()
    if not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics):
        raise GridError(f"{where}: metrics is a list of row columns, e.g. [\"e_eq_mj\", \"fuel_g\"]")
    for m in metrics:
        if m not in known:
            raise GridError(f"{where}: metric {m!r} unknown (known: {', '.join(known)})")
    if len(set(metrics)) != len(metrics):
        raise GridError(f"{where}: metrics repeats a name")
    return tuple(metrics)


def _check_beta(beta, where: str) -> None:
    if not isinstance(beta, dict) or set(beta) - {"v_mph", "beta", "calibration"}:
        raise GridError(f"{where}: beta is {{ v_mph = [...], beta = [...] }}")
    try:
        BetaTable(v_mph=tuple(beta.get("v_mph", ())), beta=tuple(beta.get("beta", ())))
    except (ParamError, TypeError) as exc:
        raise GridError(f"{where}: beta: {exc}") from None


def _check_cases(vals, where: str, path: Path | None = None,
                 trips: LoopTrips = LOOP_TRIPS, folder: Path | None = None) -> list[dict]:
    if not isinstance(vals, list) or not vals or not all(isinstance(c, dict) and c for c in vals):
        raise GridError(f"{where}: cases is a non-empty list of tables, e.g. "
                        '[{ driving = "eco", heating = "eco" }]')
    _check_count(len(vals), where, "cases")
    out = []
    for c in vals:
        for k in c:
            if k not in AXES and k != "trip":
                raise GridError(f"{where}: cases: unknown axis {k!r} (known: {', '.join(AXES)}; "
                                "and trip)")
        out.append({k: _check_trip(v, where, path, trips, folder) if k == "trip"
                    else _check_value(k, v, where, trips, folder) for k, v in sorted(c.items())})
    if len({json.dumps(c, sort_keys=True) for c in out}) != len(out):
        raise GridError(f"{where}: cases repeats a case")
    return out


def load_grid(path: str | Path, trips: LoopTrips = LOOP_TRIPS) -> Grid:
    """A grid file, or a named grid of ``sweep/grids/`` (see ``parse_grid``)."""
    path = Path(path)
    if path.is_file():
        return parse_grid(read_grid_text(path), path=path, trips=trips)
    named = Path(__file__).resolve().parent / "grids" / f"{path}.toml"
    if not path.suffix and named.is_file():
        return parse_grid(read_grid_text(named), path=named, trips=trips)
    raise GridError(f"{path}: no such grid file (named grids: "
                    f"{', '.join(sorted(p.stem for p in named.parent.glob('*.toml')))})")


def read_grid_text(path: Path) -> str:
    """A grid file's text within the bounds (module doc): at most ``MAX_GRID_BYTES`` read (a
    larger file is refused by its size, or at the first byte past the bound), UTF-8, lines of at
    most ``MAX_GRID_LINE_BYTES``; else ``GridError``."""
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            data = fh.read(MAX_GRID_BYTES + 1) if size <= MAX_GRID_BYTES else b""
    except OSError as exc:
        raise GridError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if size > MAX_GRID_BYTES or len(data) > MAX_GRID_BYTES:
        raise GridError(f"{path}: more than the {MAX_GRID_BYTES} bytes a grid may have")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise GridError(f"{path}: not UTF-8 text (byte {exc.start}): not a TOML grid") from None
    for i, line in enumerate(text.split("\n"), start=1):
        if len(line) > MAX_GRID_LINE_BYTES:
            raise GridError(f"{path}:{i}: line longer than {MAX_GRID_LINE_BYTES} characters")
    return text
