"""Frozen records that cross module boundaries. SI units in every name; time is data (``t_s``).

Every output record carries ``valid``: derived from the freshness of its inputs. A consumer that
receives ``valid=False`` falls back to its safe behaviour (baseline heating, conservative advice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

SignalState = Literal["green", "yellow", "red"]
Strategy = Literal["cruise", "speed_up", "slow_down", "stop", "none"]
# A name of ``ecoheat_core.heating.registry.STRATEGIES`` (``fallback`` included). Not spelled out
# here: the registry is the one list, and it cannot be imported here (its controllers import these
# records). The tick-log reader checks the name against the registry (``loop.ticklog``).
HeatingMode = Annotated[str, "ecoheat_core.heating.registry.STRATEGIES"]


@dataclass(frozen=True, kw_only=True, slots=True)
class VehicleState:
    """What a real car reports over CAN (and what the simulated car publishes). Nothing else:
    the controllers must not see the plant's internals."""

    t_s: float
    speed_mps: float
    engine_speed_rpm: float
    engine_on: bool
    maf_gps: float  # engine mass air flow, g/s
    lambda_ratio: float  # measured equivalence (air-fuel ratio / stoichiometric)
    coolant_c: float
    cabin_c: float
    t_ain_c: float  # vent (discharge) air temperature
    ambient_c: float
    soc: float  # battery state of charge, 0..1
    tsp_c: float  # HVAC setpoint in force
    w_bl_pct: float  # blower PWM in force, %
    position_m: float = 0.0  # distance travelled along the route
    valid: bool = True


# the inputs the Prius HVAC accepts: the setpoint LO (15 C) .. HI (32 C) of its climate panel,
# the blower's PWM 0..100 % (REFERENCE.md, the Prius and thermal values); the plant clamps to them
HVAC_TSP_RANGE_C = (15.0, 32.0)
HVAC_W_BL_RANGE_PCT = (0.0, 100.0)


@dataclass(frozen=True, kw_only=True, slots=True)
class HvacCommand:
    """Override of the HVAC inputs: cabin setpoint and blower PWM (fresh-air mode)."""

    t_s: float
    tsp_c: float
    w_bl_pct: float
    mode: HeatingMode = "constant"
    valid: bool = True
    reason: str = ""  # why a fallback was taken, empty otherwise


@dataclass(frozen=True, kw_only=True, slots=True)
class SignalPlan:
    """Fixed-time plan of the phase the corridor's through movement gets at one intersection.
    Green starts at ``offset_s + n * cycle_s`` (absolute simulation time).

    Two clocks of the same plan, both with half-open intervals (a state starts *at* its
    boundary): the *phase* (``state_at``, ``elapsed_in_state``) runs green ``[0, green_s)``,
    yellow ``[green_s, green_s + yellow_s)``, red ``[green_s + yellow_s, cycle_s)`` from each
    green start; a *cycle* n (``cycle_index``, ``cycle_times``) starts with its red, i.e. cycle n
    is red ``[t_r, t_g)``, green ``[t_g, t_g + green_s)``, yellow up to the next cycle's red.
    Any time, negative too, is allowed. With whole-second (dyadic) times and durations all of it
    is exact; otherwise a time within rounding of a boundary may fall on either side of it."""

    cycle_s: float
    green_s: float
    yellow_s: float
    offset_s: float

    @property
    def red_s(self) -> float:
        """Red time per cycle (what is neither green nor yellow)."""
        return self.cycle_s - self.green_s - self.yellow_s

    def cycle_index(self, t_s: float) -> int:
        """Index n of the cycle whose red started most recently at or before ``t_s``."""
        return math.floor((t_s - self.offset_s + self.red_s) / self.cycle_s)

    def cycle_times(self, n: int) -> tuple[float, float, float]:
        """(red start, green start, green end) of cycle n; red starts when the previous yellow
        ends, green ends where yellow starts."""
        t_g = self.offset_s + n * self.cycle_s
        return t_g - self.red_s, t_g, t_g + self.green_s

    def state_at(self, t_s: float) -> tuple[SignalState, float]:
        """State at absolute time ``t_s`` and the time (s) until it changes."""
        c = (t_s - self.offset_s) % self.cycle_s
        if c < self.green_s:
            return "green", self.green_s - c
        if c < self.green_s + self.yellow_s:
            return "yellow", self.green_s + self.yellow_s - c
        return "red", self.cycle_s - c

    def elapsed_in_state(self, t_s: float) -> float:
        """Time (s, >= 0) since the state in force at ``t_s`` began."""
        c = (t_s - self.offset_s) % self.cycle_s
        if c < self.green_s:
            return c
        if c < self.green_s + self.yellow_s:
            return c - self.green_s
        return c - self.green_s - self.yellow_s


@dataclass(frozen=True, kw_only=True, slots=True)
class Spat:
    """Signal phase and timing for the ego's movement at one intersection, as broadcast over V2I."""

    t_s: float
    intersection_id: str
    position_m: float  # stop line position along the route
    state: SignalState
    time_to_change_s: float
    plan: SignalPlan | None = None


@dataclass(frozen=True, kw_only=True, slots=True)
class Bsm:
    """Basic safety message from a connected vehicle."""

    t_s: float
    vehicle_id: str
    position_m: float  # along the corridor route (same axis as the ego)
    speed_mps: float
    lane: int = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class DetectorEvent:
    """Loop detector actuation (vehicle passed or occupancy change)."""

    t_s: float
    detector_id: str
    intersection_id: str
    kind: Literal["stopbar", "advance"]
    position_m: float
    occupied: bool
    count: int = 0


@dataclass(frozen=True, kw_only=True, slots=True)
class QueueEstimate:
    intersection_id: str
    t_s: float
    queue_length_m: float
    discharge_end_s: float  # absolute time at which the queue will have discharged
    valid: bool = True


@dataclass(frozen=True, kw_only=True, slots=True)
class GreenWindow:
    """Interval in which the ego can pass one stop line (absolute times)."""

    intersection_id: str
    position_m: float
    start_s: float
    end_s: float


@dataclass(frozen=True, kw_only=True, slots=True)
class IntersectionPlan:
    intersection_id: str
    position_m: float
    strategy: Strategy
    window: GreenWindow | None


@dataclass(frozen=True, kw_only=True, slots=True)
class SpeedPreview:
    """Planned speed at ``dt_s`` resolution from ``t0_s`` on (``v_mps[0]`` is at ``t0_s``)."""

    t0_s: float
    dt_s: float
    v_mps: tuple[float, ...]
    strategy: Strategy = "none"
    intersections: tuple[IntersectionPlan, ...] = ()
    valid: bool = True
    reason: str = ""
    # The car stands in the queue of the next signal (behind a car, short of the stop line):
    # it moves when the queue's discharge wave reaches it, expected at ``move_off_s`` (absolute
    # s, on the preview's clock), not at the green start; until then the plan stands still.
    # What a screen says then: "queue ahead: wait for the car in front".
    queue_wait: bool = False
    move_off_s: float | None = None

    def horizon_s(self) -> float:
        return self.dt_s * max(len(self.v_mps) - 1, 0)

    def speed_at(self, t_s: float) -> float:
        """Linear interpolation; held at the ends."""
        if not self.v_mps:
            return 0.0
        x = (t_s - self.t0_s) / self.dt_s
        if x <= 0:
            return self.v_mps[0]
        i = int(x)
        if i >= len(self.v_mps) - 1:
            return self.v_mps[-1]
        f = x - i
        return self.v_mps[i] * (1 - f) + self.v_mps[i + 1] * f


@dataclass(frozen=True, kw_only=True, slots=True)
class V2IFrame:
    """All that the infrastructure told the car at one instant."""

    t_s: float
    spat: tuple[Spat, ...] = ()
    bsms: tuple[Bsm, ...] = ()
    detectors: tuple[DetectorEvent, ...] = ()


@dataclass(frozen=True, kw_only=True, slots=True)
class TickInput:
    t_s: float
    vehicle: VehicleState
    v2i: V2IFrame | None = None


@dataclass(frozen=True, kw_only=True, slots=True)
class TickOutput:
    t_s: float
    preview: SpeedPreview
    hvac: HvacCommand
    queues: tuple[QueueEstimate, ...] = ()
    diagnostics: dict = field(default_factory=dict)
    valid: bool = True
