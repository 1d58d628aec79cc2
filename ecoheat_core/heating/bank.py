"""The heat-banking MPC (``eco-bank``, issue 31): the predictive MPC plus a coarse layer that sees
the planner's next long stop and prices the engine forced on for heat there.

The predictive QP (``mpc.EcoHeatingMPC(mode="predictive")``, unchanged) plans the next 30 s. Over
it, once per tick, a coarse layer looks ``preview.BANK_LOOKAHEAD_S`` ahead for the next stop of
at least ``BANK_MIN_STOP_S`` (its start: the preview's first standstill sample; its end: the
planner's departure window, else the preview's first moving sample after it:
``EcoHeatingMPC.stop_end_s``) and predicts, by the identified coolant model only, the fuel the
engine forced on for heat would burn there with the baseline's heat:

    T_a     = the QP's coolant forecast at the stop's start (held beyond the QP's horizon)
    drain   = k_h P_targ(T_a) + loss (T_a - T_amb)                  K/s, the stop's coolant drain
    t_on    = (T_a - T_on)^+ / drain                               s until the forced start
    share   = min(1, drain / h_idle)                               the forced engine's duty cycle
    idle_g  = (D - t_on)^+ share * fuel_idle_gps                   g, D = the stop's length

``fuel_idle_gps`` is the marginal fuel rate of the engine running at a standstill, identified on
the car from its own signals (MAF / (lambda AFR) while the engine runs below 0.3 m/s; a prior of
0.44 g/s, the engine forced on for heat at its 7 kW load, until it has been seen). Where
``idle_g`` exceeds ``min_idle_fuel_g`` the layer uses the HVAC's two levers:
- **bank** while moving in the ``BANK_LEAD_S`` before the stop: raise the heat request (setpoint
  ``preheat_tsp_c``, blower at least ``preheat_w_bl_pct``) so that the cabin stores heat (one-sided
  comfort: a warmer cabin passes) and the coolant reaches the engine-on threshold, if at all,
  while the engine runs anyway or is cheapest to run;
- **hold** at the stop: once the coolant is within ``hold_coolant_margin_c`` of the identified
  engine-on threshold, the setpoint just below the cabin air (the car's HVAC asks for engine heat
  only while the cabin is below its setpoint), blower at its minimum, for as long as the cabin
  stays ``hold_cabin_margin_c`` above the comfort floor.
Elsewhere the command is the predictive QP's. A stop with non-finite times in the preview is
ignored and counted (``bad_preview_count``), never a fallback of the controller. The layer reads
only the car's signals and the identified models (never the plant).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ecoheat_core.checks import finite
from ecoheat_core.energy import AFR_STOICH
from ecoheat_core.energy import CP_AIR_J_PER_KGK
from ecoheat_core.heating.mpc import EcoHeatingMPC, MpcSettings
from ecoheat_core.preview import BANK_LEAD_S, BANK_LOOKAHEAD_S, BANK_MIN_STOP_S
from ecoheat_core.types import HvacCommand, SpeedPreview, VehicleState

MOVING_MPS = 0.5  # a preview sample above this is moving
STANDSTILL_MPS = 0.3  # the car at a standstill (the trip meter's threshold)


@dataclass(frozen=True, kw_only=True)
class BankSettings:
    lookahead_s: float = BANK_LOOKAHEAD_S
    min_stop_s: float = BANK_MIN_STOP_S
    lead_s: float = BANK_LEAD_S
    preheat_tsp_c: float = 24.0  # the MPC's highest setpoint (the paper's range)
    # at least the baseline's blower (not more: on the car a higher flow of lukewarm air warms
    # the cabin less, measured on city-family-0 at -8 C: at 70 % the cabin fell 1 C while
    # "banking"; the identified T_ain model has no flow term, so the QP cannot see it)
    preheat_w_bl_pct: float = 40.0
    preheat_cabin_max_c: float = 25.0  # no pre-heat above this cabin air (the QP's soft top)
    hold_coolant_margin_c: float = 1.0  # hold once the coolant is this close to T_on
    # ... while the cabin stays this far above the floor: the QP's own floor margin
    # (MpcSettings.floor_margin_c, for the cabin model's error)
    hold_cabin_margin_c: float = 0.5
    hold_below_cabin_k: float = 0.3  # the held setpoint, below the cabin air
    cold_below_on_k: float = 3.0  # the layer stands aside below T_on - this (a cold engine)
    # the engine forced on for heat at a standstill (7 kW at 1,000 rpm on the default plant):
    # (7 + 1.5 kW friction) / 0.45 indicated / 43 MJ/kg; replaced by the measured rate once seen
    idle_fuel_prior_gps: float = 0.44
    min_idle_fuel_g: float = 0.5  # a stop whose predicted forced idle costs less is left alone


class BankingMPC(EcoHeatingMPC):
    """``eco-bank``: the predictive MPC with the stop-banking layer (module docstring)."""

    def __init__(self, *, bank: BankSettings | None = None, **kw) -> None:
        kw["mode"] = "predictive"
        if kw.get("settings") is None:
            # the heat the layer gives ahead (pre-heat) is held back later, as a debt is repaid
            kw["settings"] = MpcSettings(repay_surplus=True)
        super().__init__(**kw)
        self.name = "eco-bank"
        self.bank = bank or BankSettings()
        self.bank_state = ""  # "", "bank" or "hold": what the layer did this tick
        self.predicted_idle_g = 0.0
        self.bank_count = 0  # ticks banked
        self.hold_count = 0  # ticks held
        self.layer_cpu_ms_log: list[float] = []  # the layer's thread-CPU time per tick (bench)

    def reset(self) -> None:
        super().reset()
        self._idle_fuel_g = 0.0
        self._idle_s = 0.0

    # ------------------------------------------------------------------ the car's idle fuel
    def idle_fuel_gps(self) -> float:
        """The marginal fuel rate of the engine running at a standstill, from the car's MAF and
        lambda (the prior until 5 s of it have been seen)."""
        if self._idle_s < 5.0:
            return self.bank.idle_fuel_prior_gps
        return self._idle_fuel_g / self._idle_s

    def _observe(self, state: VehicleState) -> None:
        if (state.engine_on and finite(state.maf_gps, state.lambda_ratio, state.speed_mps)
                and state.speed_mps < STANDSTILL_MPS and state.lambda_ratio > 0.0):
            self._idle_fuel_g += state.maf_gps / (state.lambda_ratio * AFR_STOICH) * self.s.dt_s
            self._idle_s += self.s.dt_s

    # ------------------------------------------------------------------ the next long stop
    def next_stop(self, state: VehicleState, preview: SpeedPreview | None):
        """(start, end) of the next standstill of at least ``min_stop_s`` within the look-ahead,
        or None. The stop the car is in counts from now. Non-finite preview samples or stop
        times: ignored and counted, None."""
        if preview is None or not preview.valid or not preview.v_mps:
            return None
        if not (finite(preview.t0_s, preview.dt_s) and preview.dt_s > 0):
            self.bad_preview_count += 1
            return None
        t_now, b = state.t_s, self.bank
        vv = np.asarray(preview.v_mps, dtype=float)
        ts = preview.t0_s + preview.dt_s * np.arange(vv.size)
        ahead = (ts >= t_now - 1e-9) & (ts <= t_now + b.lookahead_s)
        if not np.all(np.isfinite(vv[ahead])):
            self.bad_preview_count += 1
            return None
        start = t_now if state.speed_mps < STANDSTILL_MPS else None
        while True:
            if start is None:
                nxt = np.flatnonzero(ahead & (ts > t_now) & (vv <= MOVING_MPS))
                if nxt.size == 0:
                    return None
                start = float(ts[nxt[0]])
            end = self.stop_end_s(state, preview, start)
            if end is None:  # no departure seen: the stop lasts beyond the preview
                end = float(ts[-1]) + preview.dt_s
            if end - start >= b.min_stop_s:
                return start, float(end)
            # a short stop: look on past it
            ahead = ahead & (ts >= end)
            start = None

    def predict_idle_fuel_g(self, state: VehicleState, stop) -> float:
        """The fuel of the engine forced on for heat at ``stop`` with the baseline's heat, by
        the identified coolant model (module docstring)."""
        cm = self.coolant_model
        t_a, t_b = stop
        fc = self.coolant_forecast_c
        k = int(round(max(t_a - state.t_s, 0.0) / self.s.dt_s))
        t_cl = float(state.coolant_c) if fc is None else float(fc[min(k, len(fc) - 1)])
        tamb = float(state.ambient_c)
        drain = (cm.heater_k_per_j * max(self.p_targ_w(t_cl, tamb), 0.0)
                 + cm.loss_per_s * max(t_cl - tamb, 0.0))
        if not drain > 0.0:
            return 0.0
        h_idle = float(cm.heat_when_on_k_per_s(np.zeros(1), np.zeros(1))[0])
        share = 1.0 if not h_idle > drain else drain / h_idle
        t_on = max(t_cl - cm.engine_on_threshold_c, 0.0) / drain
        return max((t_b - t_a) - t_on, 0.0) * share * self.idle_fuel_gps()

    # ------------------------------------------------------------------ the tick
    def _command(self, state: VehicleState, preview: SpeedPreview | None) -> HvacCommand:
        cmd = super()._command(state, preview)
        self.bank_state = ""
        if not cmd.valid or self.fallback:
            return cmd
        c0 = time.thread_time()
        try:
            return self._layer(state, preview, cmd)
        finally:
            self.layer_cpu_ms_log.append((time.thread_time() - c0) * 1e3)

    def _layer(self, state: VehicleState, preview: SpeedPreview | None,
               cmd: HvacCommand) -> HvacCommand:
        """The coarse layer over the QP's command (module docstring)."""
        self._observe(state)
        cmd = replace(cmd, mode="eco-bank")
        b, cm = self.bank, self.coolant_model
        stop = self.next_stop(state, preview)
        self.predicted_idle_g = 0.0 if stop is None else self.predict_idle_fuel_g(state, stop)
        if stop is None or self.predicted_idle_g < b.min_idle_fuel_g:
            return cmd
        t_a = stop[0]
        floor = self.cabin_floor_c()
        moving = state.speed_mps >= STANDSTILL_MPS
        # a cold engine (coolant well below the engine-on threshold: a cold start's warm-up)
        # runs for heat whatever the HVAC does: neither lever applies. Banking there made the
        # QP hold the surplus back against its hard cabin floor, and OSQP reached its
        # iteration cap (108 fallbacks on the suite's cold starts at -8 C)
        warm = state.coolant_c >= cm.engine_on_threshold_c - b.cold_below_on_k
        if not warm:
            return cmd
        if moving and t_a - b.lead_s <= state.t_s < t_a and state.cabin_c < b.preheat_cabin_max_c:
            self.bank_state = "bank"
            self.bank_count += 1
            return self._override(state, cmd, max(cmd.tsp_c, b.preheat_tsp_c),
                                  max(cmd.w_bl_pct, b.preheat_w_bl_pct))
        near_on = state.coolant_c <= cm.engine_on_threshold_c + b.hold_coolant_margin_c
        if not moving and near_on and state.cabin_c > floor + b.hold_cabin_margin_c:
            self.bank_state = "hold"
            self.hold_count += 1
            tsp = max(self.s.tsp_min_c, state.cabin_c - b.hold_below_cabin_k)
            return self._override(state, cmd, tsp, self.s.w_bl_min_pct)
        return cmd

    def _override(self, state: VehicleState, cmd: HvacCommand, tsp_c: float,
                  w_bl_pct: float) -> HvacCommand:
        """The layer's command instead of the QP's; the heat debt (the QP's trip-level parity)
        corrected by the difference, by the identified models, so that heat given ahead is
        held back later and heat held back at a stop is repaid."""
        tcl, tamb = float(state.coolant_c), float(state.ambient_c)
        m = self.models.blower.flow_kgps(w_bl_pct)
        p_cmd = CP_AIR_J_PER_KGK * (self.models.tain.t_ain_c(tsp_c, tcl) - tamb) * m
        if finite(p_cmd, self.p_dahp_pred_w):
            self._energy_debt_j += (self.p_dahp_pred_w - p_cmd) * self.s.dt_s
        return replace(cmd, tsp_c=tsp_c, w_bl_pct=w_bl_pct)

    def diagnostics(self) -> dict:
        d = super().diagnostics()
        d.update(bank_state=self.bank_state, predicted_idle_g=float(self.predicted_idle_g),
                 idle_fuel_gps=float(self.idle_fuel_gps()))
        return d

