"""Input sources of the loop: where each tick's ``TickInput`` comes from.

The contract is ``loop.contracts.Source``. ``SimSource`` is the simulated car (plant + driver
model): the stack sees the plant's sensors, and the car applies the stack's HVAC command. The
server's ``--can-sim`` path wraps it (``ecoheat_server.can.source.CanSimSource``: the signals and
the command through the CAN codec on a virtual bus); ``ReplaySource`` is a recorded log.
"""

from __future__ import annotations

import dataclasses
from operator import itemgetter

from ecoheat_core.loop.contracts import GroundTruth, Source
from ecoheat_core.loop.params import RunParams, SourceUnavailable
from ecoheat_core.loop.route import Signal, spat_frame
from ecoheat_core.types import TickInput, TickOutput, VehicleState
from ecoheat_core.vehicle.driver import DRIVER_PRESETS, DriverModel
from ecoheat_core.vehicle.params import load_vehicle_params
from ecoheat_core.vehicle.plant import Prius, parked_soak

# the plant's per-step row kept by ``record_trace`` (ground truth for evaluation and figures)
TRACE_COLUMNS = ("t_s", "v_mps", "v_target_mps", "accel_mps2", "position_m", "engine_on",
                 "heat_forced", "heat_request", "engine_speed_rpm", "engine_power_w",
                 "mg1_speed_rpm", "mg2_speed_rpm", "fuel_rate_gps", "maf_gps", "lambda_ratio",
                 "soc", "p_batt_w", "coolant_c", "cabin_c", "t_ain_c", "tsp_c", "w_bl_pct",
                 "m_bl_kgps", "p_dahp_w", "q_coolant_in_w", "q_heater_w", "hvac_valid")


def initial_temperatures(params: RunParams, vehicle_params=None) -> tuple[float | None, float | None]:
    """(coolant, cabin) at the start of a simulated trip: warm (the plant's calibrated initial
    state, or the values given), cold (``cold_start``: everything at ambient) or after a partial
    soak (``soak_min``: parked from the warm state, ``vehicle.plant.parked_soak``)."""
    if params.cold_start and params.soak_min is not None:
        raise ValueError("cold_start and soak_min exclude each other (a cold start is a full soak)")
    if params.cold_start:
        return params.ambient_c, params.ambient_c
    if params.soak_min is not None:
        vp = vehicle_params or load_vehicle_params()
        warm_coolant = vp.initial.coolant_c if params.coolant0_c is None else params.coolant0_c
        warm_cabin = vp.initial.cabin_c if params.cabin0_c is None else params.cabin0_c
        return parked_soak(params.ambient_c, params.soak_min, coolant_c=warm_coolant,
                           cabin_c=warm_cabin, params=vp)
    return params.coolant0_c, params.cabin0_c


class SimSource(Source):
    """Closed loop: simulated Prius + driver model following the advice in force.

    Tick k=0 reads the initial sensors; each later tick first advances the plant by ``dt_s`` with
    the driver's pedal (tracking the previous tick's preview) and the HVAC command in force.
    ``record_trace``: keep the plant's per-step rows (``trace``: column -> list), the ground
    truth an evaluation may use (never the stack)."""

    def __init__(self, params: RunParams, *, dt_s: float, end_s: float | None = None,
                 end_position_m: float | None = None, signals: tuple[Signal, ...] = (),
                 vehicle_params=None, record_trace: bool = False) -> None:
        self.params = params
        self.dt_s = dt_s
        self.end_s = end_s
        self.end_position_m = end_position_m
        self.signals = signals
        try:
            coolant0, cabin0 = initial_temperatures(params, vehicle_params)
            self.plant = Prius(ambient_c=params.ambient_c, soc0=params.soc0,
                               coolant0_c=coolant0, cabin0_c=cabin0, params=vehicle_params)
        except ValueError as exc:
            raise SourceUnavailable(f"sim: {exc}") from None
        self._initial = self.plant.sensors()

        preset = DRIVER_PRESETS.get(params.driver or "advice")
        if preset is None:
            raise SourceUnavailable(f"unknown driver {params.driver!r} (known: {', '.join(DRIVER_PRESETS)})")
        self.driver = DriverModel(seed=params.seed, params=preset)
        self._t_s = 0.0
        self._rows: list[dict] | None = [] if record_trace else None

    @property
    def trace(self) -> dict[str, list] | None:
        """The plant's per-step rows by column (``TRACE_COLUMNS``), if recorded."""
        if self._rows is None:
            return None
        return {c: list(map(itemgetter(c), self._rows)) for c in TRACE_COLUMNS}

    def initial_state(self) -> dict:
        """The car's state at the start of the trip (written into the tick log's header)."""
        v = self._initial
        return {"coolant_c": v.coolant_c, "cabin_c": v.cabin_c, "soc": v.soc,
                "ambient_c": v.ambient_c, "speed_mps": v.speed_mps,
                "start": "cold" if self.params.cold_start else
                ("soak" if self.params.soak_min is not None else "warm")}

    def _arrived(self) -> bool:
        return self.end_position_m is not None and self.plant.position_m >= self.end_position_m

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self.end_s is not None and t_s > self.end_s + 1e-9:
            return None
        if self._arrived():
            return None
        if k > 0 and last is not None:
            target = last.preview.speed_at
            accel = self.driver.accel_cmd(self._t_s, self.plant.v_mps, target)
            self._step_plant(accel, last.hvac, target)
        self._t_s = t_s
        v2i = spat_frame(t_s, self.signals) if self.signals else None
        return TickInput(t_s=t_s, vehicle=self._sensed(t_s), v2i=v2i)

    def _step_plant(self, accel_mps2: float, hvac, target=None) -> None:
        cmd_valid = bool(getattr(hvac, "valid", True))
        row = self.plant.step(self.dt_s, accel_mps2, hvac, row=self._rows is not None)
        if row is not None:
            row["v_target_mps"] = target(row["t_s"]) if target is not None else float("nan")
            row["hvac_valid"] = cmd_valid
            self._rows.append(row)

    def _sensed(self, t_s: float) -> VehicleState:
        """The plant's sensors at tick time ``t_s`` as the stack sees them."""
        state = self.plant.sensors()
        # the plant keeps its own clock; the tick clock is authoritative for the stack
        if abs(state.t_s - t_s) > 1e-6:
            state = dataclasses.replace(state, t_s=t_s)
        return state

    def truth(self) -> GroundTruth:
        """Plant-side figures of the run (evaluation only): the energy ledger, the final stored
        energies, the HVAC commands the plant rejected, the trace if recorded."""
        car = self.plant
        return GroundTruth(
            ledger=vars(car.ledger).copy(), hvac_rejected=car.hvac_rejected,
            final={"kinetic_j": car.kinetic_energy_j(), "coolant_j": car.coolant_energy_j(),
                   "cabin_j": car.cabin_energy_j()},
            trace=self.trace)


class ReplaySource(Source):
    """The recorded inputs of a tick log (``TickLog``, or any object with ``.ticks`` of records
    with ``.input``), tick by tick."""

    def __init__(self, log) -> None:
        self.log = log
        self._i = 0

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self._i >= len(self.log.ticks):
            return None
        rec = self.log.ticks[self._i]
        self._i += 1
        return rec.input
