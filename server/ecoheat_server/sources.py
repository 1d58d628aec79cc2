"""Input sources of the tick loop: where each tick's ``TickInput`` comes from.

A source is asked once per tick: ``read(k, t_s, last) -> TickInput | None`` (``None`` = the run is
over), where ``last`` is the stack's previous ``TickOutput`` (the advice and HVAC command in force,
which the simulated car and driver react to). Optional hooks: ``apply(out, t_s)`` right after the
stack's step (live: send the HVAC command over CAN), ``close(t_s)`` at the end of the run.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecoheat_core.heating.registry import HEATING_MODES  # one registry of heating modes
from ecoheat_core.types import TickInput, TickOutput, VehicleState

from ecoheat_server.ticklog import TickLog


class SourceUnavailable(RuntimeError):
    """The mode cannot run here (missing adapter or module); the message says what is needed."""


@dataclass(frozen=True, kw_only=True)
class RunParams:
    """Everything that defines a run (written into the tick log header)."""

    mode: str = "sim"  # sim | replay | live
    scenario: str = "default"
    ambient_c: float = -5.0
    heating: str = "constant"  # constant | eco | eco-predictive
    driving: str = "baseline"  # baseline (follow the nominal profile) | ead (eco-approach planner)
    seed: int = 0
    speedup: float = 1.0  # wall-clock pacing; ignored by headless replay
    soc0: float | None = None  # None: the plant's calibrated initial state
    cabin0_c: float | None = None
    can_sim: bool = False  # sim: the stack sees the car through the CAN codec (CanSimBridge)
    can_interface: str = "socketcan"  # live mode: python-can interface ("virtual" for tests)
    can_channel: str = "can0"


SCENARIOS = ("default",)
DRIVING_MODES = ("baseline", "ead")


def load_profile(scenario: str):
    """(t_s, v_mps) arrays of a scenario's nominal speed profile."""
    if scenario != "default":
        raise SourceUnavailable(f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})")
    try:
        from ecoheat_core.sim import default_profile
    except ImportError as exc:
        raise SourceUnavailable(f"the sim module is not available: {exc}") from None
    return default_profile()


class SimSource:
    """Closed loop: simulated Prius + driver model following the advice in force.

    Tick k=0 reads the initial sensors; each later tick first advances the plant by ``dt_s`` with
    the driver's pedal (tracking the previous tick's preview) and the HVAC command in force."""

    def __init__(self, params: RunParams, *, dt_s: float, end_s: float | None = None) -> None:
        try:
            from ecoheat_core.vehicle.driver import DriverModel
            from ecoheat_core.vehicle.plant import Prius
        except ImportError as exc:
            raise SourceUnavailable(f"sim mode needs the vehicle plant: {exc}") from None
        self.params = params
        self.dt_s = dt_s
        self.end_s = end_s
        self.plant = Prius(ambient_c=params.ambient_c, soc0=params.soc0, cabin0_c=params.cabin0_c)
        self.driver = DriverModel(seed=params.seed)
        self._t_s = 0.0
        self.bridge = None
        if params.can_sim:
            try:
                from ecoheat_server.can import CanSimBridge
            except ImportError:
                raise SourceUnavailable("--can-sim needs the CAN adapter (ecoheat_server.can)") \
                    from None
            from ecoheat_core.heating.constant import ConstantHeating

            self.bridge = CanSimBridge()
            self._own_hvac = ConstantHeating()  # the car's own HVAC setting, without override

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self.end_s is not None and t_s > self.end_s + 1e-9:
            return None
        if k > 0 and last is not None:
            v_now = self.plant.sensors().speed_mps
            accel = self.driver.accel_cmd(self._t_s, v_now, last.preview.speed_at)
            if self.bridge is None:
                hvac = last.hvac
            else:  # what the car applies: the command received over CAN, or its own setting
                ov = self.bridge.car_override(t_s)
                hvac = ov.command if ov.active else self._own_hvac.command(self.plant.sensors())
            self.plant.step(self.dt_s, accel, hvac)
        self._t_s = t_s
        state = self.plant.sensors()
        # the plant keeps its own clock; the tick clock is authoritative for the stack
        if abs(state.t_s - t_s) > 1e-6:
            state = _replace_t(state, t_s)
        if self.bridge is not None:
            state = self.bridge.exchange(state).state  # encoded, sent, decoded (valid if fresh)
        return TickInput(t_s=t_s, vehicle=state, v2i=None)

    def apply(self, out: TickOutput, t_s: float) -> None:
        if self.bridge is not None:
            self.bridge.stack.send_command(out.hvac, t_s, override=out.hvac.valid)

    def close(self, t_s: float) -> None:
        if self.bridge is not None:
            self.bridge.close()


class ReplaySource:
    """The recorded inputs of a tick log, tick by tick."""

    def __init__(self, log: TickLog) -> None:
        self.log = log
        self._i = 0

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self._i >= len(self.log.ticks):
            return None
        rec = self.log.ticks[self._i]
        self._i += 1
        return rec.input


class LiveSource:
    """The car: vehicle signals from CAN (``ecoheat_server.can.CanStackLink``), HVAC commands back
    over CAN after every step. A stale or never-received signal gives ``valid=False`` (the stack
    then falls back); an invalid HVAC command releases the override, so the car's own HVAC
    setting is in force. No V2I feed yet (``v2i=None``)."""

    def __init__(self, params: RunParams, *, link=None) -> None:
        try:
            from ecoheat_server.can import CanBusError, CanStackLink
        except ImportError:
            raise SourceUnavailable(
                "live mode needs the CAN adapter (ecoheat_server.can, the CAN issue), which is "
                "not installed in this build; use --mode sim or --replay LOG") from None
        if link is None:
            try:
                link = CanStackLink.open(params.can_interface, params.can_channel)
            except CanBusError as exc:
                raise SourceUnavailable(f"live mode: {exc}") from None
        self.link = link
        self.commands_sent = 0
        self.send_failures = 0

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        snap = self.link.poll(t_s)
        return TickInput(t_s=t_s, vehicle=snap.state, v2i=None)

    def apply(self, out: TickOutput, t_s: float) -> None:
        ok = self.link.send_command(out.hvac, t_s, override=out.hvac.valid)
        self.commands_sent += ok
        self.send_failures += not ok

    def close(self, t_s: float) -> None:
        try:
            self.link.release(t_s)  # hand the HVAC back to the car
        finally:
            self.link.close()
