"""The simulated 2017 Prius at 10 Hz: longitudinal dynamics, power split, rule-based supervisory
engine logic (with the engine forced on for heat), engine/coolant thermal, HVAC and cabin.

Sign conventions: electrical bus power is positive when drawn from the battery; heat flows are
positive in the direction their name says (``q_heater_w`` from coolant to air).
Every energy flow is integrated in ``ledger`` so tests can close the balances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ecoheat_core.types import HVAC_TSP_RANGE_C, HvacCommand, VehicleState
from ecoheat_core.units import RPM_TO_RADPS
from ecoheat_core.vehicle import components as comp
from ecoheat_core.vehicle.params import VehicleParams, load_vehicle_params

# the ambients the plant's models are meant for (its thermal and engine maps: a winter in
# Minnesota to a summer in Arizona); the run configuration's range (``RunParams.ambient_c``)
AMBIENT_RANGE_C = (-40.0, 45.0)
TSP_RANGE_C = HVAC_TSP_RANGE_C  # the Prius HVAC accepts LO (15) .. HI (32)
A_MAX_MPS2 = 3.5  # traction limit of the drivetrain at low speed
SOC_HARD_MAX = 0.85  # no regeneration above this (friction brakes only)


@dataclass
class Ledger:
    """Time integrals of every energy flow, J."""

    fuel_j: float = 0.0  # fuel mass x LHV
    engine_brake_j: float = 0.0
    coolant_in_j: float = 0.0
    exhaust_j: float = 0.0
    heater_j: float = 0.0  # coolant -> vent air
    radiator_j: float = 0.0
    block_loss_j: float = 0.0
    wheel_traction_j: float = 0.0  # tractive work at the wheels (negative while braking)
    aero_j: float = 0.0
    rolling_j: float = 0.0
    friction_brake_j: float = 0.0
    driveline_loss_j: float = 0.0
    mg_loss_j: float = 0.0
    battery_loss_j: float = 0.0
    battery_chem_j: float = 0.0  # drawn from the stored charge (positive = discharge)
    aux_j: float = 0.0
    start_j: float = 0.0
    cabin_vent_in_j: float = 0.0  # vent air enthalpy into the cabin relative to cabin air
    cabin_shell_loss_j: float = 0.0
    occupant_j: float = 0.0
    p_dahp_j: float = 0.0  # E_DAHE by the plant's true vent temperature


@dataclass
class _Supervisor:
    engine_on: bool = False
    on_time_s: float = 0.0
    heat_request: bool = False  # the engine asked to run for heat (demand and a cold coolant)
    heat_demand: bool = False  # the HVAC asks for heat (blower on, setpoint above LO, cabin cold)
    warmed_up: bool = False  # the coolant has reached warmup_coolant_c in this trip


# ---------------------------------------------------------------------- one step's intermediate results
@dataclass(slots=True, kw_only=True)
class _Motion:
    """Kinematics of one step; the step's average speed carries every power of the step."""

    v0_mps: float
    v1_mps: float
    v_avg_mps: float
    f_road_n: float  # road load at the requested average speed (kept when the propulsion limit cuts in)
    p_wheel_w: float  # tractive power at the wheels (negative while braking)
    p_ring_w: float  # ring power the wheels exchange (before the friction split)


@dataclass(slots=True, kw_only=True)
class _EnginePoint:
    on: bool
    heat_forced: bool
    p_w: float  # brake power, torque-limited at w_radps (before the battery charge limit)
    w_radps: float


@dataclass(slots=True, kw_only=True)
class _Gearset:
    w_mg1_radps: float
    p_mg1_mech_w: float  # absorbed by MG1 (>0: generating)
    p_mg2_mech_w: float  # delivered by MG2 (>0: motoring)
    p_el_mg1_w: float  # bus power drawn by MG1
    p_el_mg2_w: float  # bus power drawn by MG2


@dataclass(slots=True, kw_only=True)
class _Electric:
    p_e_w: float  # engine brake power (after the battery charge limit)
    gear: _Gearset
    p_aux_w: float
    p_bus_w: float  # drawn from the battery
    p_friction_w: float  # friction brake power at the ring


@dataclass(slots=True, kw_only=True)
class _Fuel:
    fuel_power_w: float  # fuel flow x LHV (a rich mixture's unburnt part included)
    q_coolant_w: float
    lambda_ratio: float
    fuel_gps: float


@dataclass(slots=True, kw_only=True)
class _Heat:
    m_bl_kgps: float
    t_ain_c: float
    q_heater_w: float
    q_radiator_w: float
    q_block_w: float
    q_vent_w: float
    q_shell_w: float
    p_dahp_w: float


def _mg_loss_w(g: _Gearset) -> float:
    """Conversion loss of both machines, W."""
    m1, e1 = g.p_mg1_mech_w, g.p_el_mg1_w
    loss = abs(m1) - abs(e1) if m1 >= 0.0 else abs(e1) - abs(m1)
    return loss + (g.p_el_mg2_w - g.p_mg2_mech_w)


class Prius:
    """The plant. ``step`` advances by ``dt_s``; ``sensors`` is what CAN would show."""

    def __init__(self, *, ambient_c: float, soc0: float | None = None, coolant0_c: float | None = None,
                 cabin0_c: float | None = None, params: VehicleParams | None = None) -> None:
        lo, hi = AMBIENT_RANGE_C
        if not math.isfinite(ambient_c) or not lo <= ambient_c <= hi:
            raise ValueError(f"ambient_c={ambient_c!r} outside {lo:g}..{hi:g} C")
        self.p = params or load_vehicle_params()
        init = self.p.initial
        self.ambient_c = float(ambient_c)
        self.rho_kgpm3 = comp.air_density_kgpm3(self.ambient_c, self.p.body.air_pressure_pa)
        self.t_s = 0.0
        self.v_mps = 0.0
        self.position_m = 0.0
        self.accel_mps2 = 0.0
        self.soc = init.soc if soc0 is None else float(soc0)
        self.coolant_c = init.coolant_c if coolant0_c is None else float(coolant0_c)
        self.cabin_air_c = init.cabin_c if cabin0_c is None else float(cabin0_c)
        self.cabin_interior_c = self.cabin_air_c
        self.blend = comp.blend_target(23.0, self.p.thermal)
        self.tsp_c = 23.0
        self.w_bl_pct = 40.0
        self.t_ain_c = self.ambient_c
        self.m_bl_kgps = 0.0
        self.engine_speed_radps = 0.0
        self.fuel_gps = 0.0
        self.maf_gps = 0.0
        self.lambda_ratio = self.p.powertrain.lambda_nominal
        self.heat_forced = False
        self.p_bus_w = 0.0
        self.sup = _Supervisor()
        self.ledger = Ledger()
        self.hvac_rejected = 0  # commands with NaN / non-finite values (previous kept)
        pt = self.p.powertrain
        self._m_eff = self.p.body.mass_kg * self.p.body.rotating_mass_factor
        self._e_batt_j = pt.battery_capacity_wh * 3600.0
        self._rho_pg = pt.planetary_ring_sun_ratio
        self._ring_per_v = pt.final_drive_ratio / self.p.body.wheel_radius_m  # ring rad/s per m/s

    # ------------------------------------------------------------------ HVAC input
    def _apply_hvac(self, hvac: HvacCommand | None) -> None:
        if hvac is None:
            return
        if not (math.isfinite(hvac.tsp_c) and math.isfinite(hvac.w_bl_pct)):
            self.hvac_rejected += 1
            return
        self.tsp_c = min(max(hvac.tsp_c, TSP_RANGE_C[0]), TSP_RANGE_C[1])
        self.w_bl_pct = min(max(hvac.w_bl_pct, 0.0), 100.0)

    # ------------------------------------------------------------------ supervisory logic
    def _supervise(self, dt_s: float, p_ring_req_w: float) -> tuple[bool, bool, float]:
        """Engine on/off and engine power request. Returns (engine_on, heat_forced, p_engine_w)."""
        s, sp = self.sup, self.p.supervisor
        # The engine runs for heat only while the HVAC asks for heat and the coolant is too cold
        # to give it (on below heat_on, until recovered above heat_off); see _heater_demand.
        if not self._heater_demand() or self.coolant_c > sp.heat_off_coolant_c:
            s.heat_request = False
        elif self.coolant_c < sp.heat_on_coolant_c:
            s.heat_request = True
        # Engine warm-up: a cold engine, once started, is kept running until its coolant has
        # reached warmup_coolant_c (engine and catalyst warm-up after a cold start, whatever the
        # HVAC asks). Sources: owners' observations, "once the ICE rotates it runs until the temp
        # gets to 130F" (54 C; PriusChat, https://priuschat.com/posts/2266960) and "the first
        # priority of the car is to keep the engine up to temp ... which is why it starts out
        # running" (GreenHybrid, http://www.greenhybrid.com/discuss/154396-post4.html). The
        # threshold is that observation, not calibrated.
        if self.coolant_c >= sp.warmup_coolant_c:
            s.warmed_up = True
        warming = s.engine_on and not s.warmed_up
        p_drive = max(p_ring_req_w, 0.0)
        p_charge = sp.soc_charge_gain_w * (sp.soc_target - self.soc)
        p_req = p_drive + p_charge
        power_reason = p_req > (sp.engine_off_power_w if s.engine_on else sp.engine_on_power_w) \
            or self.v_mps > sp.ev_max_speed_mps or self.soc < sp.soc_min
        other_reason = power_reason or warming
        want_on = other_reason or s.heat_request
        if s.engine_on:
            if not want_on and s.on_time_s >= sp.engine_min_on_time_s:
                s.engine_on = False
        elif want_on:
            s.engine_on = True
            s.on_time_s = 0.0
            self.ledger.start_j += self.p.powertrain.engine_start_energy_j
            self.ledger.battery_chem_j += self.p.powertrain.engine_start_energy_j
            self._draw_battery_energy(self.p.powertrain.engine_start_energy_j)
        if not s.engine_on:
            return False, False, 0.0
        s.on_time_s += dt_s
        heat_forced = s.heat_request and not power_reason  # (warm-up or not: it runs for heat too)
        if heat_forced and self.v_mps < 1.0 and p_ring_req_w <= 0.0:
            # forced on for heat at a standstill: loaded like any running engine, the surplus
            # charging the battery (the paper's -11 C pair: "during the engine idling period,
            # as expected, the battery is also being charged"), idling once the SOC is high
            p_e = sp.heat_idle_power_w if self.soc < sp.soc_max else 0.0
        elif p_ring_req_w > 0.0:
            p_e = max(p_req, sp.engine_min_run_power_w)
            if self.soc >= sp.soc_max:
                p_e = min(p_e, p_drive)
        else:
            p_e = max(p_charge, 0.0) if self.soc < sp.soc_max else 0.0
        return True, heat_forced, min(max(p_e, 0.0), self.p.powertrain.engine_max_power_w)

    def _heater_demand(self) -> bool:
        """Whether the HVAC asks the hybrid system for heat: the blower on, the setpoint above LO
        (the blend door open to the heater core), and the cabin below the setpoint (on below
        ``setpoint - heat_demand_deadband_k``, off once the cabin has reached the setpoint).

        Sources of the rule: the hybrid system's "power management control ECU constantly
        monitors the engine coolant temperature, SOC, HV battery temperature and electrical load
        conditions" and starts the engine when one of them fails its requirement (Toyota hybrid
        system description, as quoted at https://www.jupitercar.us/hybrid-car-service-new): the
        coolant temperature is judged against what the climate control asks; owners observe that
        "if you have the climate control on and set to a temperature above LO, then the ICE will
        come on to warm up" in cold weather, that a setpoint above the cabin's temperature or the
        defroster starts it, and that the engine does not start for heat with the climate control
        off (PriusChat, https://priuschat.com/posts/2266960 and
        https://priuschat.com/goto/post?id=2791924). The cabin criterion stands for the heating
        need an automatic climate control computes from setpoint and cabin temperature (recalled
        from Toyota's climate-control descriptions, not checked here: no heat is needed with the
        cabin at or above the setpoint); the deadband is an estimate."""
        s, sp = self.sup, self.p.supervisor
        if self.w_bl_pct <= 0.0 or self.tsp_c <= TSP_RANGE_C[0]:
            s.heat_demand = False
        elif self.cabin_air_c < self.tsp_c - sp.heat_demand_deadband_k:
            s.heat_demand = True
        elif self.cabin_air_c >= self.tsp_c:
            s.heat_demand = False
        return s.heat_demand

    def _draw_battery_energy(self, e_j: float) -> None:
        self.soc -= e_j / self._e_batt_j

    # ------------------------------------------------------------------ one step
    def step(self, dt_s: float, accel_cmd_mps2: float, hvac: HvacCommand | None = None, *,
             row: bool = True) -> dict | None:
        """Advance the plant by ``dt_s`` under a longitudinal acceleration request (m/s^2; the
        driver's pedals) and an HVAC command. Returns one trace row (SI, units in names), or
        None with ``row=False`` (a loop that keeps no trace).

        The order matters (each stage reads the state the previous ones left): kinematics first
        (the step's average speed carries every power of the step), then the supervisor (which
        may start the engine), the braking split, the power split, the battery, the fuel (at the
        coolant temperature of the step's start), the thermal network, the ledger, the state."""
        self._apply_hvac(hvac)
        mo = self._limit_propulsion(dt_s, self._motion(dt_s, self._accel_request(accel_cmd_mps2)))
        engine_on, heat_forced, p_e = self._supervise(dt_s, mo.p_ring_w)
        p_ring, p_friction = self._brake_split(mo.p_ring_w, mo.v_avg_mps)
        w_ring = mo.v_avg_mps * self._ring_per_v
        eng = self._engine_point(engine_on, heat_forced, p_e, mo.v_avg_mps)
        el = self._limit_charge(eng, w_ring, p_ring, self._electric(eng, eng.p_w, w_ring, p_ring, p_friction))
        p_chem, p_batt_loss = self._battery(dt_s, el.p_bus_w)
        fuel = self._fuel(eng, el.p_e_w)
        heat = self._thermal(dt_s, mo.v_avg_mps, fuel.q_coolant_w)
        self._book(dt_s, mo, el, p_chem, p_batt_loss, fuel, heat)
        self._commit(dt_s, mo, eng, el, fuel, heat)
        return self._row(eng, el, w_ring, fuel, heat) if row else None

    # ------------------------------------------------------------------ kinematics
    def _accel_request(self, accel_cmd_mps2: float) -> float:
        """The pedals' acceleration request, sanitised: finite, within the drivetrain's limits,
        and no rolling backwards from standstill."""
        if not math.isfinite(accel_cmd_mps2):
            accel_cmd_mps2 = -1.0  # a broken pedal signal: coast to a gentle stop
        a_cmd = min(max(accel_cmd_mps2, -9.0), A_MAX_MPS2)
        if self.v_mps <= 0.0 and a_cmd <= 0.0:
            a_cmd = 0.0
        return a_cmd

    def _motion(self, dt_s: float, a_cmd: float) -> _Motion:
        """Constant acceleration over the step (stopping at zero speed) and the wheel and ring
        power it takes at the step's average speed."""
        v0 = self.v_mps
        v1 = v0 + a_cmd * dt_s
        if v1 < 0.0:
            v1 = 0.0
            a_cmd = -v0 / dt_s
        v_avg = 0.5 * (v0 + v1)
        f_road = comp.road_load_force_n(v_avg, self.p.body, self.rho_kgpm3)
        f_trac = self._m_eff * a_cmd + f_road if v_avg > 0.0 else 0.0
        p_wheel = f_trac * v_avg
        return _Motion(v0_mps=v0, v1_mps=v1, v_avg_mps=v_avg, f_road_n=f_road, p_wheel_w=p_wheel,
                       p_ring_w=self._ring_power_w(p_wheel))

    def _ring_power_w(self, p_wheel_w: float) -> float:
        """Ring-gear power for a wheel power across the final drive (lossy both ways)."""
        eta = self.p.powertrain.driveline_efficiency
        if p_wheel_w >= 0.0:
            return p_wheel_w / eta
        return p_wheel_w * eta  # braking: less reaches the ring

    def _limit_propulsion(self, dt_s: float, mo: _Motion) -> _Motion:
        """Above what engine + battery can deliver to the ring (through the electric path), the
        wheel power is cut to it and the acceleration follows. The road load stays the one of the
        requested speed."""
        pt = self.p.powertrain
        eta = pt.mg_efficiency_peak
        p_ring_max = pt.engine_max_power_w * eta + pt.battery_power_limit_w * eta
        if not mo.p_ring_w > p_ring_max:
            return mo
        scale = p_ring_max / mo.p_ring_w
        p_wheel = mo.p_wheel_w * scale
        f_trac = p_wheel / mo.v_avg_mps
        a_cmd = (f_trac - mo.f_road_n) / self._m_eff
        v1 = max(mo.v0_mps + a_cmd * dt_s, 0.0)
        return replace(mo, v1_mps=v1, v_avg_mps=0.5 * (mo.v0_mps + v1), p_wheel_w=p_wheel, p_ring_w=p_ring_max)

    # ------------------------------------------------------------------ power split
    def _brake_split(self, p_ring_w: float, v_avg_mps: float) -> tuple[float, float]:
        """Braking split: regeneration through MG2 (faded at low speed, none with a full
        battery), friction brakes for the rest. Returns (ring power of the machines, friction
        brake power); traction passes through."""
        if not p_ring_w < 0.0:
            return p_ring_w, 0.0
        pt, sp = self.p.powertrain, self.p.supervisor
        fade = min(v_avg_mps / sp.regen_fade_speed_mps, 1.0) if sp.regen_fade_speed_mps > 0 else 1.0
        p_regen_max = min(pt.mg2_max_power_w, pt.battery_power_limit_w / pt.mg_efficiency_peak) * fade
        if self.soc >= SOC_HARD_MAX:
            p_regen_max = 0.0
        p_regen = max(p_ring_w, -p_regen_max)
        return p_regen, (p_regen - p_ring_w)  # friction: positive, dissipated at the ring

    def _engine_point(self, engine_on: bool, heat_forced: bool, p_e_w: float, v_avg_mps: float) -> _EnginePoint:
        """Engine speed for the requested power: the operating line, torque-limited. Running for heat is running: the same
        operating line and combustion (a retarded ignition is the catalyst's warm-up after a
        cold start, owners' reports at https://priuschat.com/posts/177585, not the heater's)."""
        pt = self.p.powertrain
        if not engine_on:
            return _EnginePoint(on=False, heat_forced=heat_forced, p_w=p_e_w, w_radps=0.0)
        w_e = comp.engine_speed_for_power_radps(p_e_w, pt)
        return _EnginePoint(on=True, heat_forced=heat_forced, p_w=min(p_e_w, pt.engine_max_torque_nm * w_e),
                            w_radps=w_e)

    def _gearset(self, p_e_w: float, w_e_radps: float, w_ring_radps: float, p_ring_w: float) -> _Gearset:
        """Planetary kinematics: MG1 reacts the engine torque, the ring gets its share of it and
        MG2 makes up the rest of the ring power; the machines' bus power."""
        rho, pt = self._rho_pg, self.p.powertrain
        t_e = p_e_w / w_e_radps if w_e_radps > 0.0 else 0.0
        w_mg1 = (1.0 + rho) * w_e_radps - rho * w_ring_radps
        p_mg1_mech = t_e / (1.0 + rho) * w_mg1
        p_ring_engine = t_e * rho / (1.0 + rho) * w_ring_radps
        p_mg2_mech = p_ring_w - p_ring_engine
        eta1 = comp.mg_efficiency(p_mg1_mech, pt.mg1_max_power_w, pt)
        eta2 = comp.mg_efficiency(p_mg2_mech, pt.mg2_max_power_w, pt)
        return _Gearset(w_mg1_radps=w_mg1, p_mg1_mech_w=p_mg1_mech, p_mg2_mech_w=p_mg2_mech,
                        p_el_mg1_w=comp.mg_electrical_power_w(-p_mg1_mech, eta1),
                        p_el_mg2_w=comp.mg_electrical_power_w(p_mg2_mech, eta2))

    def _aux_power_w(self) -> float:
        th = self.p.thermal
        p_blower = th.blower_max_power_w * (self.w_bl_pct / 100.0) ** 2
        return self.p.powertrain.aux_power_w + p_blower

    def _electric(self, eng: _EnginePoint, p_e_w: float, w_ring_radps: float, p_ring_w: float,
                  p_friction_w: float) -> _Electric:
        """The bus at engine power ``p_e_w``: both machines and the auxiliaries."""
        g = self._gearset(p_e_w, eng.w_radps, w_ring_radps, p_ring_w)
        p_aux = self._aux_power_w()
        return _Electric(p_e_w=p_e_w, gear=g, p_aux_w=p_aux, p_bus_w=g.p_el_mg1_w + g.p_el_mg2_w + p_aux,
                         p_friction_w=p_friction_w)

    def _limit_charge(self, eng: _EnginePoint, w_ring_radps: float, p_ring_w: float, el: _Electric) -> _Electric:
        """Battery charge limit: excess generation is shed from the engine's charging load first;
        what is still too much (regeneration) goes to the friction brakes."""
        pt = self.p.powertrain
        eta = comp.mg_efficiency(el.gear.p_mg1_mech_w, pt.mg1_max_power_w, pt)
        if el.p_bus_w < -pt.battery_power_limit_w and el.p_e_w > 0.0:
            shed = min(-pt.battery_power_limit_w - el.p_bus_w, el.p_e_w * eta)  # bus power to shed
            el = self._electric(eng, el.p_e_w - shed / eta, w_ring_radps, p_ring_w, el.p_friction_w)
        if el.p_bus_w < -pt.battery_power_limit_w:
            excess = -pt.battery_power_limit_w - el.p_bus_w
            eta = comp.mg_efficiency(el.gear.p_mg2_mech_w, pt.mg2_max_power_w, pt)
            p_el_mg2 = el.gear.p_el_mg2_w + excess
            mech_new = comp.mg_mechanical_power_w(p_el_mg2, eta)
            el = replace(el, p_bus_w=el.p_bus_w + excess,
                         p_friction_w=el.p_friction_w + (mech_new - el.gear.p_mg2_mech_w),
                         gear=replace(el.gear, p_el_mg2_w=p_el_mg2, p_mg2_mech_w=mech_new))
        return el

    # ------------------------------------------------------------------ battery and fuel
    def _battery(self, dt_s: float, p_bus_w: float) -> tuple[float, float]:
        """Open-circuit voltage + internal resistance, and a charge efficiency: draws the stored
        energy for the bus power from the SOC. Returns (stored power, loss: resistive and, while
        charging, the side reactions'), W."""
        pt = self.p.powertrain
        current = comp.battery_current_a(p_bus_w, pt.battery_ocv_v, pt.battery_resistance_ohm)
        p_chem = pt.battery_ocv_v * current
        p_stored = comp.battery_stored_power_w(p_chem, pt.battery_charge_efficiency)
        self._draw_battery_energy(p_stored * dt_s)
        return p_stored, current * current * pt.battery_resistance_ohm + (p_stored - p_chem)

    def _fuel(self, eng: _EnginePoint, p_e_w: float) -> _Fuel:
        """Willans fuel power at the engine's point, enrichment at full load, and the heat the
        coolant gets (friction heat included; plus the exhaust heat recirculator's while the
        coolant is cold)."""
        pt, th = self.p.powertrain, self.p.thermal
        if eng.on:
            p_fuel_burnt = comp.engine_fuel_power_w(p_e_w, eng.w_radps, self.coolant_c, pt)
            p_fric = p_fuel_burnt * pt.engine_indicated_efficiency - p_e_w
            lam = pt.lambda_full_load if p_e_w > 0.9 * pt.engine_max_power_w else pt.lambda_nominal
            fuel_power = p_fuel_burnt / min(lam, 1.0)  # rich: part of the fuel leaves unburnt
            q_cool = th.coolant_share_of_fuel * p_fuel_burnt + p_fric
            q_cool += comp.exhaust_heat_recovered_w(fuel_power - p_e_w - q_cool, self.coolant_c, th)
        else:
            fuel_power = q_cool = 0.0
            lam = pt.lambda_nominal
        return _Fuel(fuel_power_w=fuel_power, q_coolant_w=q_cool, lambda_ratio=lam,
                     fuel_gps=fuel_power / pt.fuel_lhv_j_per_kg * 1e3)

    # ------------------------------------------------------------------ thermal
    # (explicit Euler; all time constants >> dt)
    def _thermal(self, dt_s: float, v_avg_mps: float, q_coolant_w: float) -> _Heat:
        """HVAC air, coolant node, cabin nodes, in that order (the heater reads the coolant
        temperature of the step's start, the cabin the vent air of this step)."""
        m_bl, q_heater, t_ain = self._hvac_air(dt_s, v_avg_mps)
        q_rad, q_block = self._coolant_step(dt_s, v_avg_mps, q_coolant_w, q_heater)
        q_vent, q_shell = self._cabin_step(dt_s, v_avg_mps, m_bl, t_ain)
        p_dahp = comp.CP_AIR_J_PER_KGK * (t_ain - self.ambient_c) * m_bl
        return _Heat(m_bl_kgps=m_bl, t_ain_c=t_ain, q_heater_w=q_heater, q_radiator_w=q_rad, q_block_w=q_block,
                     q_vent_w=q_vent, q_shell_w=q_shell, p_dahp_w=p_dahp)

    def _hvac_air(self, dt_s: float, v_avg_mps: float) -> tuple[float, float, float]:
        """Blower flow, blend door (first order towards its setpoint target), heater core.
        Returns (air mass flow, heat from coolant to air, vent temperature)."""
        th, cp = self.p.thermal, comp.CP_AIR_J_PER_KGK
        m_bl = comp.blower_flow_kgps(self.w_bl_pct, v_avg_mps, th)
        b_target = comp.blend_target(self.tsp_c, th)
        self.blend += (b_target - self.blend) * min(dt_s / th.blend_time_constant_s, 1.0)
        eps = comp.heater_core_effectiveness(m_bl, th)
        q_heater = self.blend * m_bl * cp * eps * (self.coolant_c - self.ambient_c)
        t_ain = self.ambient_c + (q_heater / (m_bl * cp) if m_bl > 1e-6 else 0.0)
        return m_bl, q_heater, t_ain

    def _coolant_step(self, dt_s: float, v_avg_mps: float, q_coolant_w: float,
                      q_heater_w: float) -> tuple[float, float]:
        """Coolant node: engine heat in; heater, radiator (thermostat) and block losses out.
        Returns (radiator heat, block loss), W."""
        th = self.p.thermal
        d_amb = self.coolant_c - self.ambient_c
        q_rad = th.radiator_ua_w_per_k * comp.thermostat_opening(self.coolant_c, th) * d_amb
        q_block = (th.engine_loss_ua_w_per_k + th.engine_loss_ua_w_per_k_per_mps * v_avg_mps) * d_amb
        self.coolant_c += (q_coolant_w - q_heater_w - q_rad - q_block) * dt_s / th.coolant_heat_capacity_j_per_k
        return q_rad, q_block

    def _cabin_step(self, dt_s: float, v_avg_mps: float, m_bl_kgps: float, t_ain_c: float) -> tuple[float, float]:
        """Two-node cabin (air, interior): vent air and occupants in, shell loss out.
        Returns (vent enthalpy into the cabin, shell loss), W."""
        th, cp = self.p.thermal, comp.CP_AIR_J_PER_KGK
        q_vent = m_bl_kgps * cp * (t_ain_c - self.cabin_air_c)
        q_ai = th.cabin_air_interior_ua_w_per_k * (self.cabin_air_c - self.cabin_interior_c)
        q_shell = (th.cabin_shell_ua_w_per_k + th.cabin_shell_ua_w_per_k_per_mps * v_avg_mps) * (self.cabin_air_c - self.ambient_c)
        self.cabin_air_c += (q_vent - q_ai - q_shell + th.occupant_heat_w) * dt_s / th.cabin_air_heat_capacity_j_per_k
        self.cabin_interior_c += q_ai * dt_s / th.cabin_interior_heat_capacity_j_per_k
        return q_vent, q_shell

    # ------------------------------------------------------------------ ledger, state, trace row
    def _book(self, dt_s: float, mo: _Motion, el: _Electric, p_chem_w: float, p_batt_loss_w: float,
              fuel: _Fuel, heat: _Heat) -> None:
        led, th = self.ledger, self.p.thermal
        f_roll = comp.rolling_force_n(mo.v_avg_mps, self.p.body)
        led.fuel_j += fuel.fuel_power_w * dt_s
        led.engine_brake_j += el.p_e_w * dt_s
        led.coolant_in_j += fuel.q_coolant_w * dt_s
        led.exhaust_j += (fuel.fuel_power_w - el.p_e_w - fuel.q_coolant_w) * dt_s
        led.heater_j += heat.q_heater_w * dt_s
        led.radiator_j += heat.q_radiator_w * dt_s
        led.block_loss_j += heat.q_block_w * dt_s
        led.wheel_traction_j += mo.p_wheel_w * dt_s
        led.aero_j += (mo.f_road_n - f_roll) * mo.v_avg_mps * dt_s
        led.rolling_j += f_roll * mo.v_avg_mps * dt_s
        led.friction_brake_j += el.p_friction_w * dt_s
        led.driveline_loss_j += (mo.p_ring_w - mo.p_wheel_w) * dt_s
        led.mg_loss_j += _mg_loss_w(el.gear) * dt_s
        led.battery_loss_j += p_batt_loss_w * dt_s
        led.battery_chem_j += p_chem_w * dt_s
        led.aux_j += el.p_aux_w * dt_s
        led.cabin_vent_in_j += heat.q_vent_w * dt_s
        led.cabin_shell_loss_j += heat.q_shell_w * dt_s
        led.occupant_j += th.occupant_heat_w * dt_s
        led.p_dahp_j += heat.p_dahp_w * dt_s

    def _commit(self, dt_s: float, mo: _Motion, eng: _EnginePoint, el: _Electric, fuel: _Fuel, heat: _Heat) -> None:
        """The state the step leaves (the signals ``sensors`` reports)."""
        self.t_s += dt_s
        self.position_m += mo.v_avg_mps * dt_s
        self.v_mps = mo.v1_mps
        self.accel_mps2 = (mo.v1_mps - mo.v0_mps) / dt_s
        self.engine_speed_radps = eng.w_radps
        self.fuel_gps = fuel.fuel_gps
        self.lambda_ratio = fuel.lambda_ratio
        self.maf_gps = fuel.fuel_gps * fuel.lambda_ratio * self.p.powertrain.afr_stoich
        self.heat_forced = eng.heat_forced
        self.t_ain_c = heat.t_ain_c
        self.m_bl_kgps = heat.m_bl_kgps
        self.p_bus_w = el.p_bus_w

    def _row(self, eng: _EnginePoint, el: _Electric, w_ring_radps: float, fuel: _Fuel, heat: _Heat) -> dict:
        pt = self.p.powertrain
        return {
            "t_s": self.t_s, "v_mps": self.v_mps, "accel_mps2": self.accel_mps2, "position_m": self.position_m,
            "engine_on": eng.on, "heat_forced": eng.heat_forced, "heat_request": self.sup.heat_request,
            "engine_speed_rpm": eng.w_radps / RPM_TO_RADPS, "engine_power_w": el.p_e_w,
            "mg1_speed_rpm": el.gear.w_mg1_radps / RPM_TO_RADPS,
            "mg2_speed_rpm": w_ring_radps * pt.mg2_reduction_ratio / RPM_TO_RADPS,
            "fuel_rate_gps": fuel.fuel_gps, "maf_gps": self.maf_gps, "lambda_ratio": fuel.lambda_ratio,
            "soc": self.soc, "p_batt_w": el.p_bus_w, "coolant_c": self.coolant_c, "cabin_c": self.cabin_air_c,
            "t_ain_c": heat.t_ain_c, "tsp_c": self.tsp_c, "w_bl_pct": self.w_bl_pct, "m_bl_kgps": heat.m_bl_kgps,
            "p_dahp_w": heat.p_dahp_w, "q_coolant_in_w": fuel.q_coolant_w, "q_heater_w": heat.q_heater_w,
        }

    # ------------------------------------------------------------------ sensors
    def sensors(self, valid: bool = True) -> VehicleState:
        """The signals a real car reports (over CAN): no internal states beyond these."""
        return VehicleState(
            t_s=self.t_s, speed_mps=self.v_mps, engine_speed_rpm=self.engine_speed_radps / RPM_TO_RADPS,
            engine_on=self.sup.engine_on, maf_gps=self.maf_gps, lambda_ratio=self.lambda_ratio,
            coolant_c=self.coolant_c, cabin_c=self.cabin_air_c, t_ain_c=self.t_ain_c,
            ambient_c=self.ambient_c, soc=self.soc, tsp_c=self.tsp_c, w_bl_pct=self.w_bl_pct,
            position_m=self.position_m, valid=valid)

    def coast_accel_mps2(self) -> float:
        """The acceleration request of a car rolling in neutral at its present speed: zero
        tractive force, the road load alone decelerating the car (a coastdown)."""
        if self.v_mps <= 0.0:
            return 0.0
        return -comp.road_load_force_n(self.v_mps, self.p.body, self.rho_kgpm3) / self._m_eff

    # ------------------------------------------------------------------ stored energies
    def kinetic_energy_j(self) -> float:
        return 0.5 * self._m_eff * self.v_mps * self.v_mps

    def coolant_energy_j(self) -> float:
        return self.p.thermal.coolant_heat_capacity_j_per_k * self.coolant_c

    def cabin_energy_j(self) -> float:
        th = self.p.thermal
        return th.cabin_air_heat_capacity_j_per_k * self.cabin_air_c + th.cabin_interior_heat_capacity_j_per_k * self.cabin_interior_c


SOAK_MAX_MIN = 7 * 24 * 60.0  # a week parked: cold to within rounding at any ambient


def parked_soak(ambient_c: float, minutes: float, *, coolant_c: float, cabin_c: float,
                params: VehicleParams | None = None) -> tuple[float, float]:
    """Coolant and cabin temperatures after ``minutes`` parked (engine off, no HVAC, no
    occupants, no air speed), from the plant's own parameters: Newton cooling of the coolant
    node through the block loss at standstill (``thermal.engine_loss_ua_w_per_k`` over
    ``coolant_heat_capacity_j_per_k``: a time constant of about 60 min with the calibrated
    50 kJ/K and 14 W/K; the radiator's thermostat is closed below its opening point), and the
    cabin's two nodes (air, interior) through the shell loss, integrated in 1 s steps (the air
    node's time constant is ~2 min)."""
    if not (minutes >= 0.0 and minutes <= SOAK_MAX_MIN):
        raise ValueError(f"soak of {minutes!r} min outside 0..{SOAK_MAX_MIN:.0f}")
    th = (params or load_vehicle_params()).thermal
    tau_s = th.coolant_heat_capacity_j_per_k / th.engine_loss_ua_w_per_k
    t_s = 60.0 * minutes
    coolant = ambient_c + (coolant_c - ambient_c) * math.exp(-t_s / tau_s)
    air = interior = float(cabin_c)
    for _ in range(int(t_s)):
        if abs(air - ambient_c) < 1e-6 and abs(interior - ambient_c) < 1e-6:
            break
        q_ai = th.cabin_air_interior_ua_w_per_k * (air - interior)
        q_shell = th.cabin_shell_ua_w_per_k * (air - ambient_c)
        air += (-q_ai - q_shell) / th.cabin_air_heat_capacity_j_per_k
        interior += q_ai / th.cabin_interior_heat_capacity_j_per_k
    return coolant, air
