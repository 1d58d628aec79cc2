"""``RunParams``: everything that defines a run, and so a trip's key. Written into the tick log
header; a trip is reproducible from it (``ecoheat replay`` rebuilds the stack from it)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


class SourceUnavailable(RuntimeError):
    """The run cannot be set up here (unknown name, missing adapter or module); the message
    says what is needed."""


@dataclass(frozen=True, kw_only=True)
class RunParams:
    """Names are validated against their registries when the run is built (``loop.run``). Each
    field's docstring is its description in the server's OpenAPI schema."""

    # pydantic (the server's schema) reads the attribute docstrings below as field descriptions
    __pydantic_config__ = {"use_attribute_docstrings": True}

    mode: str = "sim"
    """sim | replay | live"""
    scenario: str = "default"
    """the scenario (loop.scenarios.SCENARIOS)"""
    ambient_c: float = -5.0
    """ambient temperature, C"""
    heating: str = "constant"
    """the heating strategy (heating.registry.HEATING_MODES)"""
    constant_tsp_c: float | None = None
    """constant heating at another setpoint than the baseline's 23 C (the EPA tests' HVAC off,
    the cold test's heater), C; heating "constant" only; null = the baseline's"""
    constant_w_bl_pct: float | None = None
    """constant heating at another blower setting than the baseline's 40 %, %; null = the
    baseline's"""
    driving: str = "eco"
    """the driving mode (loop.scenarios.DRIVING_MODES)"""
    seed: int = 0
    """driver and traffic seed"""
    speedup: float = 1.0
    """wall-clock pacing of the server (1 = real time); ignored headless"""
    soc0: float | None = None
    """initial battery state of charge, 0-1; null = the plant's calibrated initial state"""
    cabin0_c: float | None = None
    """initial cabin temperature, C; null = the plant's default"""
    coolant0_c: float | None = None
    """initial coolant temperature, C; null = warm (the plant's default)"""
    cold_start: bool = False
    """coolant, engine and cabin start at ambient (overrides the above)"""
    soak_min: float | None = None
    """start after this long parked from warm (Newton cooling), min"""
    penetration: float = 0.3
    """corridor: connected share of the background traffic, 0-1"""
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
    can_interface: str = "socketcan"
    """live mode: python-can interface ("virtual" for tests)"""
    can_channel: str = "can0"
    """live mode: CAN channel"""
    v2i_feed: str | None = None
    """live mode: UDP HOST:PORT of the V2I feed"""


def params_from_header(header: dict, *, mode: str = "replay", speedup: float = 1.0) -> RunParams:
    """Run parameters of a recorded log, strictly typed (a wrong type or an unknown key raises
    ``SourceUnavailable`` naming it)."""
    from ecoheat_core.loop.ticklog import TickLogError, from_jsonable

    p = header.get("params")
    if not isinstance(p, dict):
        raise SourceUnavailable("tick log header: params must be an object")
    try:
        params = from_jsonable(RunParams, p, "params")
    except TickLogError as exc:
        raise SourceUnavailable(f"tick log header: {exc}") from None
    return dataclasses.replace(params, mode=mode, speedup=speedup)
