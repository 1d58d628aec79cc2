"""Parameter records of the simulated Prius (the plant). Loaded strictly from ``prius2017.toml``."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ecoheat_core.params import PARAMS_DIR, ParamError, bounded, from_mapping, load_toml

DEFAULT_VEHICLE_FILE = PARAMS_DIR / "prius2017.toml"


@dataclass(frozen=True, kw_only=True)
class BodyParams:
    """The car's mass and its road load as the EPA's road-load curve F = A + B v + C v^2 (the
    coastdown's target coefficients, SI: N, N/(m/s), N/(m/s)^2), the C term's aerodynamic part
    scaled with the air's density over the curve's reference density (``aero_density_scaling``:
    1 on the road; 0 on a chassis dynamometer, which applies the set curve whatever the cell's
    air)."""

    mass_kg: float = bounded(lo=500, hi=5000)  # test mass (the EPA's equivalent test weight)
    rotating_mass_factor: float = bounded(lo=1.0, hi=1.3)
    road_load_a_n: float = bounded(lo=20.0, hi=1000.0)
    road_load_b_n_per_mps: float = bounded(lo=-20.0, hi=50.0)
    road_load_c_n_per_mps2: float = bounded(lo=0.1, hi=2.0)
    road_load_reference_air_density_kgpm3: float = bounded(lo=1.0, hi=1.35)
    aero_density_scaling: float = bounded(lo=0.0, hi=1.0)
    wheel_radius_m: float = bounded(lo=0.2, hi=0.6)
    air_pressure_pa: float = bounded(lo=60000, hi=110000)


@dataclass(frozen=True, kw_only=True)
class PowertrainParams:
    planetary_ring_sun_ratio: float = bounded(lo=1.5, hi=4.0)
    final_drive_ratio: float = bounded(lo=2.0, hi=6.0)
    mg2_reduction_ratio: float = bounded(lo=1.0, hi=5.0)
    driveline_efficiency: float = bounded(lo=0.8, hi=1.0)
    engine_max_power_w: float = bounded(lo=10e3, hi=300e3)
    engine_max_torque_nm: float = bounded(lo=50, hi=600)
    engine_idle_speed_rpm: float = bounded(lo=500, hi=2000)
    engine_max_speed_rpm: float = bounded(lo=3000, hi=9000)
    engine_ool_torque_fraction: float = bounded(lo=0.5, hi=1.0)
    engine_indicated_efficiency: float = bounded(lo=0.2, hi=0.6)
    engine_friction_torque_nm: float = bounded(lo=0, hi=50)
    engine_friction_torque_nm_per_radps: float = bounded(lo=0, hi=0.5)
    engine_cold_friction_per_k: float = bounded(lo=0, hi=0.05)
    engine_start_energy_j: float = bounded(lo=0, hi=50e3)
    # motor/generator + inverter efficiency against the machine's mechanical power as a share of
    # its rated power (each machine at its own rating; the same map both ways)
    mg_efficiency_load_fraction: tuple = bounded(lo=0.0, hi=1.0)
    mg_efficiency_map: tuple = bounded(lo=0.5, hi=0.99)
    mg2_max_power_w: float = bounded(lo=5e3, hi=300e3)
    mg2_max_torque_nm: float = bounded(lo=20, hi=1000)
    mg1_max_power_w: float = bounded(lo=5e3, hi=300e3)
    battery_capacity_wh: float = bounded(lo=100, hi=100e3)
    battery_ocv_v: float = bounded(lo=50, hi=1000)
    battery_resistance_ohm: float = bounded(lo=0.0, hi=5.0)
    battery_charge_efficiency: float = bounded(lo=0.5, hi=1.0)
    battery_power_limit_w: float = bounded(lo=1e3, hi=300e3)
    aux_power_w: float = bounded(lo=0, hi=5000)
    lambda_nominal: float = bounded(lo=0.7, hi=1.3)
    lambda_full_load: float = bounded(lo=0.7, hi=1.3)
    afr_stoich: float = bounded(lo=10, hi=20)
    fuel_lhv_j_per_kg: float = bounded(lo=30e6, hi=50e6)
    fuel_density_kg_per_l: float = bounded(lo=0.6, hi=0.9)

    def __post_init__(self) -> None:
        xs, ys = self.mg_efficiency_load_fraction, self.mg_efficiency_map
        if len(xs) != len(ys) or len(xs) < 2:
            raise ParamError("PowertrainParams.mg_efficiency_load_fraction and mg_efficiency_map need equal length >= 2")
        if any(b <= a for a, b in zip(xs, xs[1:])):
            raise ParamError("PowertrainParams.mg_efficiency_load_fraction must be strictly increasing")

    @property
    def mg_efficiency_peak(self) -> float:
        """The map's best efficiency (the machines' limits are reckoned at it)."""
        return max(self.mg_efficiency_map)


@dataclass(frozen=True, kw_only=True)
class SupervisorParams:
    engine_on_power_w: float = bounded(lo=0, hi=100e3)
    engine_off_power_w: float = bounded(lo=0, hi=100e3)
    engine_min_on_time_s: float = bounded(lo=0, hi=120)
    engine_min_run_power_w: float = bounded(lo=0, hi=50e3)
    # the brake load of the engine forced on for heat at a standstill (the surplus charges the
    # battery): split from the driving minimum above so that sweeping one leaves the other alone
    heat_idle_power_w: float = bounded(lo=0, hi=20e3)
    ev_max_speed_mps: float = bounded(lo=0, hi=60)
    soc_target: float = bounded(lo=0.1, hi=0.9)
    soc_min: float = bounded(lo=0.05, hi=0.9)
    soc_max: float = bounded(lo=0.1, hi=0.95)
    soc_charge_gain_w: float = bounded(lo=0, hi=1e6)
    regen_fade_speed_mps: float = bounded(lo=0, hi=10)
    heat_on_coolant_c: float = bounded(lo=0, hi=100)
    heat_off_coolant_c: float = bounded(lo=0, hi=110)
    heat_demand_deadband_k: float = bounded(lo=0, hi=10)
    warmup_coolant_c: float = bounded(lo=0, hi=100)

    def __post_init__(self) -> None:
        if self.engine_off_power_w > self.engine_on_power_w:
            raise ParamError("SupervisorParams.engine_off_power_w must not exceed engine_on_power_w")
        if self.heat_off_coolant_c <= self.heat_on_coolant_c:
            raise ParamError("SupervisorParams.heat_off_coolant_c must exceed heat_on_coolant_c")
        if not self.soc_min < self.soc_target < self.soc_max:
            raise ParamError("SupervisorParams.soc_target must lie between soc_min and soc_max")


@dataclass(frozen=True, kw_only=True)
class ThermalParams:
    coolant_heat_capacity_j_per_k: float = bounded(lo=5e3, hi=500e3)
    coolant_share_of_fuel: float = bounded(lo=0, hi=0.8)
    thermostat_open_c: float = bounded(lo=50, hi=110)
    ehr_exhaust_share: float = bounded(lo=0, hi=0.8)
    ehr_valve_open_coolant_c: float = bounded(lo=20, hi=110)
    thermostat_full_c: float = bounded(lo=50, hi=120)
    radiator_ua_w_per_k: float = bounded(lo=0, hi=10e3)
    engine_loss_ua_w_per_k: float = bounded(lo=0, hi=500)
    engine_loss_ua_w_per_k_per_mps: float = bounded(lo=0, hi=50)
    heater_core_ua_w_per_k: float = bounded(lo=10, hi=2000)
    blend_full_hot_tsp_c: float = bounded(lo=16, hi=40)
    blend_exponent: float = bounded(lo=0.2, hi=3.0)
    blend_time_constant_s: float = bounded(lo=0.1, hi=60)
    cabin_air_heat_capacity_j_per_k: float = bounded(lo=1e3, hi=500e3)
    cabin_interior_heat_capacity_j_per_k: float = bounded(lo=1e3, hi=1e6)
    cabin_air_interior_ua_w_per_k: float = bounded(lo=1, hi=2000)
    cabin_shell_ua_w_per_k: float = bounded(lo=1, hi=1000)
    cabin_shell_ua_w_per_k_per_mps: float = bounded(lo=0, hi=50)
    occupant_heat_w: float = bounded(lo=0, hi=1000)
    blower_pwm_pct: tuple = bounded(lo=0, hi=100)
    blower_flow_kgps: tuple = bounded(lo=0, hi=1.0)
    blower_ram_gain_per_mps: float = bounded(lo=0, hi=0.05)
    blower_max_power_w: float = bounded(lo=0, hi=2000)

    def __post_init__(self) -> None:
        if len(self.blower_pwm_pct) != len(self.blower_flow_kgps) or len(self.blower_pwm_pct) < 2:
            raise ParamError("ThermalParams.blower_pwm_pct and blower_flow_kgps need equal length >= 2")
        for name in ("blower_pwm_pct", "blower_flow_kgps"):
            seq = getattr(self, name)
            if any(b <= a for a, b in zip(seq, seq[1:])):
                raise ParamError(f"ThermalParams.{name} must be strictly increasing")
        if self.thermostat_full_c <= self.thermostat_open_c:
            raise ParamError("ThermalParams.thermostat_full_c must exceed thermostat_open_c")


@dataclass(frozen=True, kw_only=True)
class InitialParams:
    soc: float = bounded(lo=0.1, hi=0.95)
    coolant_c: float = bounded(lo=-40, hi=110)
    cabin_c: float = bounded(lo=-40, hi=50)


@dataclass(frozen=True, kw_only=True)
class VehicleParams:
    body: BodyParams
    powertrain: PowertrainParams
    supervisor: SupervisorParams
    thermal: ThermalParams
    initial: InitialParams


_SECTIONS = {"body": BodyParams, "powertrain": PowertrainParams, "supervisor": SupervisorParams,
             "thermal": ThermalParams, "initial": InitialParams}


def load_vehicle_variant(name: str, overrides: dict | None = None) -> VehicleParams:
    """The plant with a variant's values over the default's: ``params/<name>.toml`` holds only the
    keys that differ (e.g. ``prius2016_two_nimh``, the car of the EPA's tests); ``overrides``
    ({section: {key: value}}) go over both."""
    path = PARAMS_DIR / f"{name}.toml"
    if not (isinstance(name, str) and re.fullmatch(r"[a-z0-9][a-z0-9_-]*", name)) or not path.is_file():
        known = sorted(f.stem for f in PARAMS_DIR.glob("*.toml") if f != DEFAULT_VEHICLE_FILE)
        raise ParamError(f"unknown vehicle variant {name!r}; known: {', '.join(known)}")
    merged = {sec: dict(kv) for sec, kv in load_toml(path).items()}
    for sec, kv in (overrides or {}).items():
        merged.setdefault(sec, {}).update(kv)
    return load_vehicle_params(overrides=merged)


def load_vehicle_params(path: str | Path = DEFAULT_VEHICLE_FILE, overrides: dict | None = None) -> VehicleParams:
    """Load the plant parameters; ``overrides`` = {section: {key: value}} for experiments/tests."""
    data = load_toml(path)
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ParamError(f"{path}: unknown section [{unknown[0]}]")
    parts = {}
    for name, cls in _SECTIONS.items():
        if name not in data:
            raise ParamError(f"{path}: missing section [{name}]")
        section = dict(data[name])
        if overrides and name in overrides:
            section.update(overrides[name])
        parts[name] = from_mapping(cls, section, source=str(path))
    if overrides:
        bad = sorted(set(overrides) - set(_SECTIONS))
        if bad:
            raise ParamError(f"overrides: unknown section [{bad[0]}]")
    return VehicleParams(**parts)
