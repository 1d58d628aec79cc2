"""The simulated 2017 Prius at 10 Hz: longitudinal dynamics, power split, rule-based supervisory
engine logic (with the engine forced on for heat), engine/coolant thermal, HVAC and cabin.

Sign conventions: electrical bus power is positive when drawn from the battery; heat flows are
positive in the direction their name says (``q_heater_w`` from coolant to air).
Every energy flow is integrated in ``ledger`` so tests can close the balances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecoheat_core.types import HvacCommand, VehicleState
from ecoheat_core.units import RPM_TO_RADPS
from ecoheat_core.vehicle import components as comp
from ecoheat_core.vehicle.params import VehicleParams, load_vehicle_params

TSP_RANGE_C = (15.0, 32.0)  # the Prius HVAC accepts LO (15) .. HI (32)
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
    battery_chem_j: float = 0.0  # drawn from cell chemistry (positive = discharge)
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
    heat_request: bool = False


class Prius:
    """The plant. ``step`` advances by ``dt_s``; ``sensors`` is what CAN would show."""

    def __init__(self, *, ambient_c: float, soc0: float | None = None, coolant0_c: float | None = None,
                 cabin0_c: float | None = None, params: VehicleParams | None = None) -> None:
        if not math.isfinite(ambient_c) or not -40.0 <= ambient_c <= 45.0:
            raise ValueError(f"ambient_c={ambient_c!r} outside -40..45 C")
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
        if self.coolant_c < sp.heat_on_coolant_c:
            s.heat_request = True
        elif self.coolant_c > sp.heat_off_coolant_c:
            s.heat_request = False
        p_drive = max(p_ring_req_w, 0.0)
        p_charge = sp.soc_charge_gain_w * (sp.soc_target - self.soc)
        p_req = p_drive + p_charge
        other_reason = p_req > (sp.engine_off_power_w if s.engine_on else sp.engine_on_power_w) \
            or self.v_mps > sp.ev_max_speed_mps or self.soc < sp.soc_min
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
        heat_forced = s.heat_request and not other_reason
        if heat_forced and self.v_mps < 1.0 and p_ring_req_w <= 0.0:
            p_e = sp.heat_idle_charge_power_w if self.soc < sp.soc_max else 0.0
        elif p_ring_req_w > 0.0:
            p_e = max(p_req, sp.engine_min_run_power_w)
            if self.soc >= sp.soc_max:
                p_e = min(p_e, p_drive)
        else:
            p_e = max(p_charge, 0.0) if self.soc < sp.soc_max else 0.0
        return True, heat_forced, min(max(p_e, 0.0), self.p.powertrain.engine_max_power_w)

    def _draw_battery_energy(self, e_j: float) -> None:
        self.soc -= e_j / self._e_batt_j

    # ------------------------------------------------------------------ one step
    def step(self, dt_s: float, accel_cmd_mps2: float, hvac: HvacCommand | None = None) -> dict:
        """Advance the plant by ``dt_s`` under a longitudinal acceleration request (m/s^2; the
        driver's pedals) and an HVAC command. Returns one trace row (SI, units in names)."""
        p, pt, th, sp = self.p, self.p.powertrain, self.p.thermal, self.p.supervisor
        led = self.ledger
        if not math.isfinite(accel_cmd_mps2):
            accel_cmd_mps2 = -1.0  # a broken pedal signal: coast to a gentle stop
        self._apply_hvac(hvac)
        v0 = self.v_mps
        a_cmd = min(max(accel_cmd_mps2, -9.0), A_MAX_MPS2)
        if v0 <= 0.0 and a_cmd <= 0.0:
            a_cmd = 0.0
        # kinematics first: the average speed of the step carries every power of the step
        v1 = v0 + a_cmd * dt_s
        if v1 < 0.0:
            v1 = 0.0
            a_cmd = -v0 / dt_s
        v_avg = 0.5 * (v0 + v1)
        f_road = comp.road_load_force_n(v_avg, p.body, self.rho_kgpm3)
        f_trac = self._m_eff * a_cmd + f_road if v_avg > 0.0 else 0.0
        p_wheel = f_trac * v_avg  # tractive power at the wheels, W
        if p_wheel >= 0.0:
            p_ring_req = p_wheel / pt.driveline_efficiency
        else:
            p_ring_req = p_wheel * pt.driveline_efficiency  # braking: less reaches the ring
        # propulsion limit: engine + battery through the electric path
        p_ring_max = pt.engine_max_power_w * pt.mg_efficiency + pt.battery_power_limit_w * pt.mg_efficiency
        if p_ring_req > p_ring_max:
            scale = p_ring_max / p_ring_req
            p_ring_req = p_ring_max
            p_wheel *= scale
            f_trac = p_wheel / v_avg
            a_cmd = (f_trac - f_road) / self._m_eff
            v1 = max(v0 + a_cmd * dt_s, 0.0)
            v_avg = 0.5 * (v0 + v1)
        engine_on, heat_forced, p_e = self._supervise(dt_s, p_ring_req)
        # braking split: regeneration through MG2 (faded at low speed), friction for the rest
        p_friction = 0.0
        p_ring_wheels = p_ring_req  # ring power the wheels exchange (before the friction split)
        if p_ring_req < 0.0:
            fade = min(v_avg / sp.regen_fade_speed_mps, 1.0) if sp.regen_fade_speed_mps > 0 else 1.0
            p_regen_max = min(pt.mg2_max_power_w, pt.battery_power_limit_w / pt.mg_efficiency) * fade
            if self.soc >= SOC_HARD_MAX:
                p_regen_max = 0.0
            p_regen = max(p_ring_req, -p_regen_max)
            p_friction = (p_regen - p_ring_req)  # positive: dissipated by friction brakes at the ring
            p_ring_req = p_regen
        # power split kinematics
        w_ring = v_avg * self._ring_per_v
        if engine_on:
            if heat_forced and v_avg < 1.0:
                w_e = sp.heat_idle_speed_rpm * RPM_TO_RADPS
                eta_ind = sp.heat_idle_indicated_efficiency
                share = th.coolant_share_of_fuel_heat_mode
                heat_mode = True
            else:
                heat_mode = False
                w_e = comp.engine_speed_for_power_radps(p_e, pt)
                eta_ind = pt.engine_indicated_efficiency
                share = th.coolant_share_of_fuel
            p_e = min(p_e, pt.engine_max_torque_nm * w_e)
        else:
            w_e, eta_ind, share, heat_mode = 0.0, pt.engine_indicated_efficiency, 0.0, False
        t_e = p_e / w_e if w_e > 0.0 else 0.0
        w_mg1 = (1.0 + self._rho_pg) * w_e - self._rho_pg * w_ring
        p_mg1_mech = t_e / (1.0 + self._rho_pg) * w_mg1  # absorbed by MG1 (>0: generating)
        p_ring_engine = t_e * self._rho_pg / (1.0 + self._rho_pg) * w_ring
        p_mg2_mech = p_ring_req - p_ring_engine  # delivered by MG2 (>0: motoring)
        eta = pt.mg_efficiency
        p_el_mg1 = -p_mg1_mech * eta if p_mg1_mech >= 0.0 else -p_mg1_mech / eta
        p_el_mg2 = p_mg2_mech / eta if p_mg2_mech >= 0.0 else p_mg2_mech * eta
        p_blower = th.blower_max_power_w * (self.w_bl_pct / 100.0) ** 2
        p_aux = pt.aux_power_w + p_blower
        p_bus = p_el_mg1 + p_el_mg2 + p_aux
        # battery charge limit: excess generation is shed from the engine's charging load first
        if p_bus < -pt.battery_power_limit_w and p_e > 0.0:
            shed = min(-pt.battery_power_limit_w - p_bus, p_e * eta)  # bus power to shed
            p_e -= shed / eta
            t_e = p_e / w_e if w_e > 0.0 else 0.0
            p_mg1_mech = t_e / (1.0 + self._rho_pg) * w_mg1
            p_ring_engine = t_e * self._rho_pg / (1.0 + self._rho_pg) * w_ring
            p_mg2_mech = p_ring_req - p_ring_engine
            p_el_mg1 = -p_mg1_mech * eta if p_mg1_mech >= 0.0 else -p_mg1_mech / eta
            p_el_mg2 = p_mg2_mech / eta if p_mg2_mech >= 0.0 else p_mg2_mech * eta
            p_bus = p_el_mg1 + p_el_mg2 + p_aux
        if p_bus < -pt.battery_power_limit_w:  # still too much (regen): friction takes it
            excess = -pt.battery_power_limit_w - p_bus
            p_bus += excess
            p_el_mg2 += excess
            mech_new = p_el_mg2 * eta if p_el_mg2 >= 0.0 else p_el_mg2 / eta
            p_friction += mech_new - p_mg2_mech
            p_mg2_mech = mech_new
        p_mg_loss = abs(p_mg1_mech) - abs(p_el_mg1) if p_mg1_mech >= 0.0 else abs(p_el_mg1) - abs(p_mg1_mech)
        p_mg_loss += (p_el_mg2 - p_mg2_mech)
        # battery: open-circuit voltage + internal resistance
        voc, r = pt.battery_ocv_v, pt.battery_resistance_ohm
        disc = voc * voc - 4.0 * r * p_bus
        current = (voc - math.sqrt(max(disc, 0.0))) / (2.0 * r) if r > 0 else p_bus / voc
        p_chem = voc * current
        p_batt_loss = current * current * r
        self.soc -= p_chem * dt_s / self._e_batt_j
        # fuel
        if engine_on:
            p_fuel_burnt = comp.engine_fuel_power_w(p_e, w_e, self.coolant_c, pt, eta_ind)
            p_fric = p_fuel_burnt * eta_ind - p_e
            lam = pt.lambda_full_load if p_e > 0.9 * pt.engine_max_power_w else pt.lambda_nominal
            fuel_power = p_fuel_burnt / min(lam, 1.0)  # rich: part of the fuel leaves unburnt
            # friction heat ends in the coolant too; in heat mode the share already covers it
            q_cool = share * p_fuel_burnt + (0.0 if heat_mode else p_fric)
        else:
            p_fuel_burnt = fuel_power = q_cool = 0.0
            lam = pt.lambda_nominal
        fuel_gps = fuel_power / pt.fuel_lhv_j_per_kg * 1e3
        # thermal: HVAC, coolant, cabin (explicit Euler; all time constants >> dt)
        m_bl = comp.blower_flow_kgps(self.w_bl_pct, v_avg, th)
        b_target = comp.blend_target(self.tsp_c, th)
        self.blend += (b_target - self.blend) * min(dt_s / th.blend_time_constant_s, 1.0)
        eps = comp.heater_core_effectiveness(m_bl, th)
        cp = comp.CP_AIR_J_PER_KGK
        q_heater = self.blend * m_bl * cp * eps * (self.coolant_c - self.ambient_c)
        t_ain = self.ambient_c + (q_heater / (m_bl * cp) if m_bl > 1e-6 else 0.0)
        q_rad = th.radiator_ua_w_per_k * comp.thermostat_opening(self.coolant_c, th) * (self.coolant_c - self.ambient_c)
        q_block = (th.engine_loss_ua_w_per_k + th.engine_loss_ua_w_per_k_per_mps * v_avg) * (self.coolant_c - self.ambient_c)
        self.coolant_c += (q_cool - q_heater - q_rad - q_block) * dt_s / th.coolant_heat_capacity_j_per_k
        q_vent = m_bl * cp * (t_ain - self.cabin_air_c)
        q_ai = th.cabin_air_interior_ua_w_per_k * (self.cabin_air_c - self.cabin_interior_c)
        q_shell = (th.cabin_shell_ua_w_per_k + th.cabin_shell_ua_w_per_k_per_mps * v_avg) * (self.cabin_air_c - self.ambient_c)
        self.cabin_air_c += (q_vent - q_ai - q_shell + th.occupant_heat_w) * dt_s / th.cabin_air_heat_capacity_j_per_k
        self.cabin_interior_c += q_ai * dt_s / th.cabin_interior_heat_capacity_j_per_k
        p_dahp = cp * (t_ain - self.ambient_c) * m_bl
        # ledger
        led.fuel_j += fuel_power * dt_s
        led.engine_brake_j += p_e * dt_s
        led.coolant_in_j += q_cool * dt_s
        led.exhaust_j += (fuel_power - p_e - q_cool) * dt_s
        led.heater_j += q_heater * dt_s
        led.radiator_j += q_rad * dt_s
        led.block_loss_j += q_block * dt_s
        led.wheel_traction_j += p_wheel * dt_s
        led.aero_j += (f_road - (p.body.rolling_resistance * p.body.mass_kg * p.body.gravity_mps2 if v_avg > 0 else 0.0)) * v_avg * dt_s
        led.rolling_j += (p.body.rolling_resistance * p.body.mass_kg * p.body.gravity_mps2 if v_avg > 0 else 0.0) * v_avg * dt_s
        led.friction_brake_j += p_friction * dt_s
        led.driveline_loss_j += (p_ring_wheels - p_wheel) * dt_s
        led.mg_loss_j += p_mg_loss * dt_s
        led.battery_loss_j += p_batt_loss * dt_s
        led.battery_chem_j += p_chem * dt_s
        led.aux_j += p_aux * dt_s
        led.cabin_vent_in_j += q_vent * dt_s
        led.cabin_shell_loss_j += q_shell * dt_s
        led.occupant_j += th.occupant_heat_w * dt_s
        led.p_dahp_j += p_dahp * dt_s
        # state
        self.t_s += dt_s
        self.position_m += v_avg * dt_s
        self.v_mps = v1
        self.accel_mps2 = (v1 - v0) / dt_s
        self.engine_speed_radps = w_e
        self.fuel_gps = fuel_gps
        self.lambda_ratio = lam
        self.maf_gps = fuel_gps * lam * pt.afr_stoich
        self.heat_forced = heat_forced
        self.t_ain_c = t_ain
        self.m_bl_kgps = m_bl
        self.p_bus_w = p_bus
        return {
            "t_s": self.t_s, "v_mps": v1, "accel_mps2": self.accel_mps2, "position_m": self.position_m,
            "engine_on": engine_on, "heat_forced": heat_forced, "heat_request": self.sup.heat_request,
            "engine_speed_rpm": w_e / RPM_TO_RADPS, "engine_power_w": p_e,
            "mg1_speed_rpm": w_mg1 / RPM_TO_RADPS, "mg2_speed_rpm": w_ring * pt.mg2_reduction_ratio / RPM_TO_RADPS,
            "fuel_rate_gps": fuel_gps, "maf_gps": self.maf_gps, "lambda_ratio": lam,
            "soc": self.soc, "p_batt_w": p_bus, "coolant_c": self.coolant_c, "cabin_c": self.cabin_air_c,
            "t_ain_c": t_ain, "tsp_c": self.tsp_c, "w_bl_pct": self.w_bl_pct, "m_bl_kgps": m_bl,
            "p_dahp_w": p_dahp, "q_coolant_in_w": q_cool, "q_heater_w": q_heater,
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

    # ------------------------------------------------------------------ stored energies
    def kinetic_energy_j(self) -> float:
        return 0.5 * self._m_eff * self.v_mps * self.v_mps

    def coolant_energy_j(self) -> float:
        return self.p.thermal.coolant_heat_capacity_j_per_k * self.coolant_c

    def cabin_energy_j(self) -> float:
        th = self.p.thermal
        return th.cabin_air_heat_capacity_j_per_k * self.cabin_air_c + th.cabin_interior_heat_capacity_j_per_k * self.cabin_interior_c
