"""The run configuration, written once: ``RunParams``, everything that defines a run and so a
trip's key (written into the tick log header; a trip is reproducible from it, ``ecoheat replay``
rebuilds the stack from it), and ``LiveSettings``, how a server session runs it (pacing, the CAN
bus and V2I feed of live mode), which is no part of the trip.

Both are validated pydantic dataclasses: a field's type, range (``ge``/``gt``/``le``), unit
(``json_schema_extra={"unit": ...}``) and doc (its attribute docstring) are declared here and
nowhere else. The CLI's options (``ecoheat_server.commands.common.config_option``), the REST
``SessionRequest`` (``ecoheat_server.api.session``) and the sweep grid's axes
(``ecoheat_core.sweep.grid``) read them from here (``field_type``, ``bounds``, ``check_field``,
``describe``, ``default``).
Names (heating modes, scenarios, ...) are validated against their registries when the run is
built (``loop.run``)."""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Annotated, Any, NamedTuple

import annotated_types
from pydantic import ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.dataclasses import dataclass

from ecoheat_core.planner.ead import EadParams
from ecoheat_core.types import HVAC_TSP_RANGE_C, HVAC_W_BL_RANGE_PCT
from ecoheat_core.vehicle.plant import AMBIENT_RANGE_C, SOAK_MAX_MIN

SEED_MAX = 2**31 - 1  # SUMO's and numpy's seeds are 32-bit signed integers
SPEEDUP_MAX = 100.0  # the server's pacing: faster than this the frames no longer keep up
SPEEDUP_MIN = 0.01  # slower, a tick takes > 10 s of wall time; 1e-300 overflowed the clock
# the configuration's own pydantic config: attribute docstrings are the field descriptions (the
# server's OpenAPI schema, the CLI's help); an unknown keyword is refused by name
_CONFIG = ConfigDict(use_attribute_docstrings=True, extra="forbid")
# the planner's own range of its cruise-speed preference (``EadParams.eco_speed_mps``)
_CRUISE = {f.name: f.metadata for f in dataclasses.fields(EadParams)}["eco_speed_mps"]


class SourceUnavailable(RuntimeError):
    """The run cannot be set up here (unknown name, missing adapter or module); the message
    says what is needed."""


def _quantity(unit: str, **bounds) -> Any:
    """A bounded, finite number field in ``unit`` (``ge``/``gt``/``le``/``lt``)."""
    return Field(allow_inf_nan=False, json_schema_extra={"unit": unit}, **bounds)


@dataclass(frozen=True, kw_only=True, config=_CONFIG)
class RunParams:
    """A run's key. Each field's docstring is its description (the server's OpenAPI schema, the
    CLI's help)."""

    mode: str = "sim"
    """sim | replay | live"""
    scenario: str = "default"
    """the scenario (loop.scenarios.SCENARIOS)"""
    ambient_c: Annotated[float, _quantity("C", ge=AMBIENT_RANGE_C[0], le=AMBIENT_RANGE_C[1])] = -5.0
    """ambient temperature, C"""
    heating: str = "constant"
    """the heating strategy (heating.registry.HEATING_MODES)"""
    constant_tsp_c: Annotated[float | None, _quantity("C", ge=HVAC_TSP_RANGE_C[0],
                                                      le=HVAC_TSP_RANGE_C[1])] = None
    """constant heating at another setpoint than the baseline's 23 C (the EPA tests' HVAC off,
    the cold test's heater), C; heating "constant" only; null = the baseline's"""
    constant_w_bl_pct: Annotated[float | None, _quantity("%", ge=HVAC_W_BL_RANGE_PCT[0],
                                                         le=HVAC_W_BL_RANGE_PCT[1])] = None
    """constant heating at another blower setting than the baseline's 40 %, %; null = the
    baseline's"""
    driving: str = "eco"
    """the driving mode (loop.scenarios.DRIVING_MODES)"""
    seed: Annotated[int, Field(ge=0, le=SEED_MAX)] = 0
    """driver and traffic seed"""
    soc0: float | None = None
    """initial battery state of charge, 0-1; null = the plant's calibrated initial state"""
    cabin0_c: float | None = None
    """initial cabin temperature, C; null = the plant's default"""
    coolant0_c: float | None = None
    """initial coolant temperature, C; null = warm (the plant's default)"""
    cold_start: bool = False
    """coolant, engine and cabin start at ambient (overrides the above)"""
    soak_min: Annotated[float | None, _quantity("min", ge=0.0, le=SOAK_MAX_MIN)] = None
    """start after this long parked from warm (Newton cooling), min; a week is a cold start"""
    penetration: Annotated[float, _quantity("1", gt=0.0, le=1.0)] = 0.3
    """corridor: connected share of the background traffic, 0-1"""
    eco_cruise_mps: Annotated[float | None, _quantity("m/s", ge=_CRUISE["lo"],
                                                      le=_CRUISE["hi"])] = None
    """corridor, driving "eco": the planner's cruise-speed preference, the one setting by which
    it trades trip time for energy (the energy-time front of ``experiment eco-driving``), m/s,
    capped at the speed limit; null = the planner's default (``EadParams.eco_speed_mps``)"""
    human_model: str = "idm_city"
    """corridor: SUMO's car-following model that is the human brain of driving "normal" (and the
    type of the ego car in traffic): idm_city (IDM at Treiber & Kesting's city parameters: the
    baseline, inside the EU RDE bounds), or at SUMO's defaults wiedemann (VISSIM's urban
    default), w99, krauss, idm (docs/eco-driving.md)"""
    driver: str | None = None
    """sim, profile trips: the driver model's preset (vehicle.driver.DRIVER_PRESETS); null =
    the driver follows the advice"""
    vehicle: str | None = None
    """sim: a plant variant (params/<name>.toml over the default,
    vehicle.params.load_vehicle_variant); null = the default plant (the paper's car)"""
    profile: str | None = None
    """scenario "profile": the target profile's label"""
    profile_t_s: tuple[float, ...] | None = None
    """scenario "profile": the target profile's times, s (so that its log replays anywhere);
    corridor: a recorded intended speed that replaces the arm's brain (the A/A check)"""
    profile_v_mps: tuple[float, ...] | None = None
    """scenario "profile": the target profile's speeds, m/s"""
    heating_beta_v_mph: tuple[float, ...] | None = None
    """eco-heating: the speeds of a beta(v) table other than params/beta_table.json
    (recalibrated on a trip), mph"""
    heating_beta: tuple[float, ...] | None = None
    """eco-heating: that table's beta values"""
    can_sim: bool = False
    """sim: the stack sees the car through the CAN codec (server only)"""


@dataclass(frozen=True, kw_only=True, config=_CONFIG)
class LiveSettings:
    """How a server session runs its trip: the wall-clock pacing and live mode's car and V2I
    feed. Not the trip's key (a trip replays the same at any pacing, from any bus)."""

    speedup: Annotated[float, _quantity("x", ge=SPEEDUP_MIN, le=SPEEDUP_MAX)] = 1.0
    """sim/replay: time per wall time (1 = real time; live runs in real time)"""
    can_interface: str = "socketcan"
    """live mode: python-can interface ("virtual" for tests)"""
    can_channel: str = "can0"
    """live mode: CAN channel"""
    v2i_feed: str | None = None
    """live mode: UDP HOST:PORT of the V2I feed"""


CONFIG_MODELS = (RunParams, LiveSettings)


# ---------------------------------------------------------------- a field's declaration
class Bounds(NamedTuple):
    """A field's range: ``lo``/``hi`` (``None``: unbounded), each inclusive or not."""

    lo: float | None
    hi: float | None
    lo_inclusive: bool = True
    hi_inclusive: bool = True
    unit: str = ""

    def text(self) -> str:
        """``-40..45 C``, ``(0, 1]``: the range as the CLI's and the grid's messages give it."""
        unit = f" {self.unit}" if self.unit and self.unit != "1" else ""
        lo, hi = (str(x) if isinstance(x, int) else f"{x:g}" for x in (self.lo, self.hi))
        if self.lo_inclusive and self.hi_inclusive:
            return f"{lo}..{hi}{unit}"
        return f"{'[' if self.lo_inclusive else '('}{lo}, {hi}{']' if self.hi_inclusive else ')'}{unit}"


def _field(model: type, name: str):
    try:
        return model.__pydantic_fields__[name]
    except KeyError:
        raise KeyError(f"{model.__name__} has no field {name!r}") from None


def bounds_of(metadata, unit: str = "") -> Bounds | None:
    """The range that constraint ``metadata`` (``Ge``/``Gt``/``Le``/``Lt``, as pydantic keeps a
    field's and typer an option's) declares; ``None``: none."""
    lo = hi = None
    lo_inc = hi_inc = True
    for m in metadata:
        if isinstance(m, annotated_types.Ge):
            lo = m.ge
        elif isinstance(m, annotated_types.Gt):
            lo, lo_inc = m.gt, False
        elif isinstance(m, annotated_types.Le):
            hi = m.le
        elif isinstance(m, annotated_types.Lt):
            hi, hi_inc = m.lt, False
    return None if lo is None and hi is None else Bounds(lo, hi, lo_inc, hi_inc, unit)


def bounds(model: type, name: str) -> Bounds | None:
    """The range declared on ``model``'s field ``name`` (``None``: none)."""
    f = _field(model, name)
    extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
    return bounds_of(f.metadata, str(extra.get("unit", "")))


def bounded_fields(model: type) -> dict[str, Bounds]:
    """Every field of ``model`` with a range, and the range."""
    return {n: b for n in model.__pydantic_fields__ if (b := bounds(model, n)) is not None}


def describe(model: type, name: str) -> str:
    """The field's doc (its attribute docstring), on one line."""
    return " ".join((_field(model, name).description or "").split())


def default(model: type, name: str):
    """The field's default."""
    return _field(model, name).default


def field_type(model: type, name: str, *, optional: bool = False):
    """The field's validated type: its annotation with its constraints (``Annotated[float,
    Ge(-40), Le(45), ...]``), for a validator of one value (the CLI's options, ``check_field``);
    ``optional``: ``None`` allowed too."""
    f = _field(model, name)
    t = f.annotation | None if optional else f.annotation
    return Annotated[t, *f.metadata] if f.metadata else t


@functools.cache
def _adapter(model: type, name: str) -> TypeAdapter:
    return TypeAdapter(field_type(model, name))


def check_field(model: type, name: str, value):
    """``value`` validated strictly (no bool for a number, no string for anything) as ``model``'s
    field ``name``: the value as the model holds it (an int for a float field becomes a float);
    ``ValueError`` naming the range otherwise."""
    try:
        return _adapter(model, name).validate_python(value, strict=True)
    except ValidationError as exc:
        b = bounds(model, name)
        why = exc.errors(include_url=False)[0]["msg"]
        raise ValueError(f"outside {b.text()}" if b is not None and _numeric(value) else why) \
            from None


def _numeric(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# ---------------------------------------------------------------- a recorded header
# Keys that tick logs written before ``LiveSettings`` (issue 28) carry in their header's params:
# how that session ran, not the trip. Reading such a header drops them.
LEGACY_LIVE_KEYS = ("speedup", "can_interface", "can_channel", "v2i_feed")


def params_from_header(header: dict, *, mode: str = "replay") -> RunParams:
    """Run parameters of a recorded log, strictly typed (a wrong type, a value out of range or an
    unknown key raises ``SourceUnavailable`` naming it). The live settings older logs carry in
    their params (``LEGACY_LIVE_KEYS``) are accepted and dropped."""
    p = header.get("params")
    if not isinstance(p, dict):
        raise SourceUnavailable("tick log header: params must be an object")
    p = {k: v for k, v in p.items() if k not in LEGACY_LIVE_KEYS}
    unknown = sorted(set(p) - set(RunParams.__pydantic_fields__))
    if unknown:
        raise SourceUnavailable(f"tick log header: params: unknown field {unknown[0]!r}")
    try:
        params = _header_adapter().validate_json(json.dumps(p), strict=True)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        where = ".".join(str(x) for x in ("params", *err["loc"]))
        raise SourceUnavailable(f"tick log header: {where}: {err['msg']}") from None
    return dataclasses.replace(params, mode=mode)


@functools.cache
def _header_adapter() -> TypeAdapter:
    return TypeAdapter(RunParams)


__all__ = ["Bounds", "CONFIG_MODELS", "LEGACY_LIVE_KEYS", "LiveSettings", "RunParams",
           "SourceUnavailable", "bounded_fields", "bounds", "bounds_of", "check_field", "default", "describe",
           "field_type", "params_from_header"]
