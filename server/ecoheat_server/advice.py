"""The one instruction a driver reads at a glance, derived from the plan's next 10 s.

Kinds (targets in SI; the page converts to mph / km/h and ft / m):
- ``stop``: the plan comes to a standstill within the look-ahead; ``distance_m`` to where it stops;
- ``wait``: standing, and the plan stays at rest through the look-ahead;
- ``speed_up`` / ``slow_down``: the plan's speed at the end of the look-ahead differs from the
  current speed by more than ``BAND_MPS``; ``target_mps`` is that speed;
- ``hold``: otherwise, ``target_mps`` the advised speed now.
- ``none``: no valid plan (fallback advice): the page says to drive normally.

No flicker: a new instruction is shown only once the plan has asked for it for ``HOLD_S``
(data time) without a break; until then the previous one stays. So the display lags the plan by
at most ``HOLD_S``. This holds for every kind, a stop included: a stop the plan asks for for
less than ``HOLD_S`` (a blip of a replan) is never shown, and a real one appears ``HOLD_S`` after
the plan first asked for it, with at least ``LOOKAHEAD_S - HOLD_S`` of the plan's look-ahead
left (the advised speed and the chart follow the plan without a hold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecoheat_core.preview import (
    INSTRUCTION_LOOKAHEAD_S as LOOKAHEAD_S,  # the plan's next 10 s
)

HOLD_S = 2.0
BAND_MPS = 0.9  # ~2 mph: inside it the advice is "hold"
STOPPED_MPS = 0.3


@dataclass(frozen=True)
class Instruction:
    kind: str  # stop | wait | speed_up | slow_down | hold | none
    target_mps: float | None = None
    distance_m: float | None = None

    def as_dict(self) -> dict:
        r = lambda x, n: None if x is None or not math.isfinite(x) else round(x, n)  # noqa: E731
        return {"kind": self.kind, "target_mps": r(self.target_mps, 2),
                "distance_m": r(self.distance_m, 1)}


def _speed(points, t: float) -> float:
    """Linear interpolation of [(t_s, v_mps), ...] (held at the ends)."""
    if t <= points[0][0]:
        return points[0][1]
    for (ta, va), (tb, vb) in zip(points, points[1:]):
        if ta <= t <= tb:
            return va + (vb - va) * (t - ta) / (tb - ta) if tb > ta else vb
    return points[-1][1]


def plan_instruction(t_s: float, speed_mps: float, preview, valid: bool = True) -> Instruction:
    """What the plan asks for now (no hold): ``preview`` is [(t_s, v_mps), ...] from now on."""
    pts = [(t, v) for t, v in preview if t is not None and v is not None
           and math.isfinite(t) and math.isfinite(v)]
    if not valid or len(pts) < 2 or not math.isfinite(speed_mps):
        return Instruction("none")
    end = t_s + LOOKAHEAD_S
    # integrate the plan at 0.5 s until it stops or the look-ahead ends
    dist, t, dt = 0.0, t_s, 0.5
    v_prev = _speed(pts, t)
    moving_now = speed_mps > STOPPED_MPS or v_prev > STOPPED_MPS
    while t < end - 1e-9:
        v_next = _speed(pts, t + dt)
        dist += 0.5 * (v_prev + v_next) * dt
        t += dt
        if v_next <= STOPPED_MPS and moving_now:
            return Instruction("stop", distance_m=dist)
        v_prev = v_next
    if not moving_now:
        return Instruction("wait") if _speed(pts, end) <= STOPPED_MPS else \
            Instruction("speed_up", target_mps=_speed(pts, end))
    v_end = _speed(pts, end)
    if v_end > speed_mps + BAND_MPS:
        return Instruction("speed_up", target_mps=v_end)
    if v_end < speed_mps - BAND_MPS:
        return Instruction("slow_down", target_mps=v_end)
    return Instruction("hold", target_mps=_speed(pts, t_s))


class InstructionFilter:
    """The shown instruction: a new kind appears after it held ``HOLD_S`` in the plan (every
    kind, a stop too); the shown instruction's numbers follow the plan while its kind stays."""

    def __init__(self, hold_s: float = HOLD_S) -> None:
        self.hold_s = hold_s
        self.shown: Instruction | None = None
        self._cand: str | None = None
        self._cand_since: float | None = None

    def reset(self) -> None:
        self.__init__(self.hold_s)

    def update(self, t_s: float, planned: Instruction) -> Instruction:
        if self.shown is None or planned.kind == self.shown.kind:
            self.shown, self._cand, self._cand_since = planned, None, None
            return planned
        if planned.kind != self._cand or t_s < self._cand_since:  # (time going back: anew)
            self._cand, self._cand_since = planned.kind, t_s
        if t_s - self._cand_since >= self.hold_s - 1e-9:
            self.shown, self._cand, self._cand_since = planned, None, None
        return self.shown
