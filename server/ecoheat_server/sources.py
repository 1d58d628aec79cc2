"""Input sources of the tick loop: where each tick's ``TickInput`` comes from.

A source is asked once per tick: ``read(k, t_s, last) -> TickInput | None`` (``None`` = the run is
over), where ``last`` is the stack's previous ``TickOutput`` (the advice and HVAC command in force,
which the simulated car and driver react to). Optional hooks: ``apply(out, t_s)`` right after the
stack's step (live: send the HVAC command over CAN), ``close(t_s)`` at the end of the run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ecoheat_core.types import SignalPlan, Spat, TickInput, TickOutput, V2IFrame, VehicleState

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
    driving: str = "eco"  # eco (the EAD planner advises) | normal (no advice: the human model or the profile)
    seed: int = 0
    speedup: float = 1.0  # wall-clock pacing; ignored by headless replay
    soc0: float | None = None  # None: the plant's calibrated initial state
    cabin0_c: float | None = None
    can_sim: bool = False  # sim: the stack sees the car through the CAN codec (CanSimBridge)
    can_interface: str = "socketcan"  # live mode: python-can interface ("virtual" for tests)
    can_channel: str = "can0"
    v2i_feed: str | None = None  # live mode: UDP HOST:PORT of the V2I feed (JSON V2IFrame datagrams)


SCENARIOS = ("default", "corridor")
DRIVING_MODES = ("normal", "eco")
CORRIDOR_MAX_TRIP_S = 900.0  # give up a corridor trip after this (the car would be stuck)


@dataclass(frozen=True, kw_only=True)
class Signal:
    """One signalized stop line on the route and its fixed-time plan (the MAP/SPaT content)."""

    id: str
    position_m: float
    plan: SignalPlan


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """What a run drives: a time-indexed target profile (``None``: the live planner advises),
    the signals on the route, when the run ends (time and/or distance)."""

    name: str
    profile: tuple | None  # (t_s, v_mps) arrays
    signals: tuple[Signal, ...] = ()
    end_s: float | None = None
    end_position_m: float | None = None
    planner_factory: object = None  # () -> planner with plan(t, x, v, v2i) (driving "eco")
    traffic: object = None  # corridor_source.CorridorTraffic: SUMO in the loop (sim mode)


def load_scenario(params: RunParams) -> Scenario:
    """The scenario of a run. ``default``: the built-in city trip profile, no signals (driving
    ``baseline`` only). ``corridor``: the signalized SUMO corridor with its seeded rush-hour
    traffic in the loop (``ecoheat_server.corridor_source``; trip clock 0 at the ego's seeded
    departure); ``ead`` is advised live by the queue-aware EAD planner from SUMO's V2I frames,
    ``baseline`` is driven by SUMO's human driver model (the preview holds the current speed,
    strategy ``none``)."""
    if params.scenario not in SCENARIOS:
        raise SourceUnavailable(f"unknown scenario {params.scenario!r} "
                                f"(known: {', '.join(SCENARIOS)})")
    if params.driving not in DRIVING_MODES:
        raise SourceUnavailable(f"unknown driving {params.driving!r} "
                                f"(known: {', '.join(DRIVING_MODES)})")
    if params.scenario == "default":  # the built-in trip's profile is the advice (driving ignored)
        try:
            from ecoheat_core.sim import default_profile
        except ImportError as exc:
            raise SourceUnavailable(f"the sim module is not available: {exc}") from None
        t, v = default_profile()
        return Scenario(name="default", profile=(t, v), end_s=float(t[-1]))
    try:
        from ecoheat_core.traffic.corridor import build_network, load_corridor

        from ecoheat_server import corridor_source as cs
    except ImportError as exc:
        raise SourceUnavailable(f"scenario 'corridor' needs the SUMO corridor and the EAD "
                                f"planner: {exc}") from None
    corr = load_corridor()
    files = build_network(corr)
    traffic = cs.CorridorTraffic(
        corridor=corr, files=files, seed=params.seed,
        depart_s=cs.trip_depart_s(params.seed, corr.params.cycle_s),
        penetration=getattr(params, "penetration", cs.DEFAULT_PENETRATION))
    signals = tuple(Signal(id=i.id, position_m=float(i.position_m), plan=i.plan)
                    for i in cs.trip_intersections(traffic))  # plans on the trip clock
    factory = (lambda: cs.make_planner(traffic)) if params.driving == "eco" \
        else cs.HeldSpeedPlanner
    return Scenario(name="corridor", profile=None, signals=signals, end_s=cs.MAX_TRIP_S,
                    end_position_m=float(corr.length_m), planner_factory=factory,
                    traffic=traffic)


def spat_frame(t_s: float, signals: tuple[Signal, ...]) -> V2IFrame:
    """The SPaT broadcast of fixed-time signals at ``t_s``: state and time to change of each."""
    from ecoheat_core.traffic.sumo_sim import signal_plan_state

    spat = []
    for sig in signals:
        state, ttc = signal_plan_state(sig.plan, t_s)
        spat.append(Spat(t_s=t_s, intersection_id=sig.id, position_m=sig.position_m,
                         state=state, time_to_change_s=ttc, plan=sig.plan))
    return V2IFrame(t_s=t_s, spat=tuple(spat))


class SimSource:
    """Closed loop: simulated Prius + driver model following the advice in force.

    Tick k=0 reads the initial sensors; each later tick first advances the plant by ``dt_s`` with
    the driver's pedal (tracking the previous tick's preview) and the HVAC command in force."""

    def __init__(self, params: RunParams, *, dt_s: float, end_s: float | None = None,
                 end_position_m: float | None = None, signals: tuple[Signal, ...] = ()) -> None:
        try:
            from ecoheat_core.vehicle.driver import DriverModel
            from ecoheat_core.vehicle.plant import Prius
        except ImportError as exc:
            raise SourceUnavailable(f"sim mode needs the vehicle plant: {exc}") from None
        self.params = params
        self.dt_s = dt_s
        self.end_s = end_s
        self.end_position_m = end_position_m
        self.signals = signals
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

    def attach_can_log(self, path) -> None:
        """Record the stack side of the simulated bus (Rx vehicle frames, Tx HVAC commands) to
        an ASC/BLF file, like a logger on the car's bus would."""
        if self.bridge is not None and self.bridge.stack.log is None:
            from ecoheat_server.can import CanLogWriter

            self.bridge.stack.log = CanLogWriter(path)

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self.end_s is not None and t_s > self.end_s + 1e-9:
            return None
        if self.end_position_m is not None and self.plant.sensors().position_m >= self.end_position_m:
            return None  # arrived
        if k > 0 and last is not None:
            v_now = self.plant.sensors().speed_mps
            accel = self.driver.accel_cmd(self._t_s, v_now, last.preview.speed_at)
            self.plant.step(self.dt_s, accel, self._hvac_in_force(t_s, last))
        self._t_s = t_s
        v2i = spat_frame(t_s, self.signals) if self.signals else None
        return TickInput(t_s=t_s, vehicle=self._sensed(t_s), v2i=v2i)

    def _hvac_in_force(self, t_s: float, last: TickOutput) -> object:
        """The HVAC command the car applies: the stack's, or (``--can-sim``) the one received
        over CAN, or the car's own setting without an override."""
        if self.bridge is None:
            return last.hvac
        ov = self.bridge.car_override(t_s)
        return ov.command if ov.active else self._own_hvac.command(self.plant.sensors())

    def _sensed(self, t_s: float) -> VehicleState:
        """The plant's sensors at tick time ``t_s`` as the stack sees them (through the CAN
        codec with ``--can-sim``)."""
        state = self.plant.sensors()
        # the plant keeps its own clock; the tick clock is authoritative for the stack
        if abs(state.t_s - t_s) > 1e-6:
            state = dataclasses.replace(state, t_s=t_s)
        if self.bridge is not None:
            state = self.bridge.exchange(state).state  # encoded, sent, decoded (valid if fresh)
        return state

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
    setting is in force. V2I comes from a UDP feed (``v2i_feed``, ``ecoheat_server.v2i_feed``)
    when one is configured; a tick without news carries ``v2i=None`` (the planner keeps the last
    SPaT and judges its age)."""

    def __init__(self, params: RunParams, *, link=None, v2i_feed=None) -> None:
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
        if v2i_feed is None and params.v2i_feed:
            from ecoheat_server.v2i_feed import UdpV2IFeed, V2IFeedError

            try:
                v2i_feed = UdpV2IFeed(params.v2i_feed)
            except V2IFeedError as exc:
                link.close()
                raise SourceUnavailable(str(exc)) from None
        self.v2i_feed = v2i_feed

    def attach_can_log(self, path) -> None:
        """Log the drive's bus traffic the stack sees and sends (ASC/BLF by suffix)."""
        if self.link.log is None:
            from ecoheat_server.can import CanLogWriter

            self.link.log = CanLogWriter(path)

    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        snap = self.link.poll(t_s)
        v2i = self.v2i_feed.poll(t_s) if self.v2i_feed is not None else None
        return TickInput(t_s=t_s, vehicle=snap.state, v2i=v2i)

    def apply(self, out: TickOutput, t_s: float) -> None:
        ok = self.link.send_command(out.hvac, t_s, override=out.hvac.valid)
        self.commands_sent += ok
        self.send_failures += not ok

    def close(self, t_s: float) -> None:
        try:
            self.link.release(t_s)  # hand the HVAC back to the car
        finally:
            self.link.close()
            if self.v2i_feed is not None:
                self.v2i_feed.close()
