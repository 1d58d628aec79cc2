"""Frozen records that cross module boundaries. SI units in every name; time is data (``t_s``).

Every output record carries ``valid``: derived from the freshness of its inputs. A consumer that
receives ``valid=False`` falls back to its safe behaviour (baseline heating, conservative advice).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

SignalState = Literal["green", "yellow", "red"]
Strategy = Literal["cruise", "speed_up", "slow_down", "stop", "none"]
HeatingMode = Literal["constant", "eco", "eco-predictive", "fallback"]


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
    Green starts at ``offset_s + n * cycle_s`` (absolute simulation time)."""

    cycle_s: float
    green_s: float
    yellow_s: float
    offset_s: float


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
