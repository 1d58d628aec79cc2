"""A person following an on-screen speed advisory (the paper's red dot and blue line).

The driver looks ``lookahead_s`` ahead on the planned line (anticipation), closes the speed error
with a proportional gain plus the line's slope as feed-forward, pushes the pedals through a
first-order lag, keeps to comfortable accelerations, and wanders around the target by a personal
speed offset (an Ornstein-Uhlenbeck process, seeded) that fades out near standstill so that the
driver really stops. The defaults give tracking errors like the paper's table (mean absolute
1.1-1.9 mph, standard deviation 1.9-3.3 mph); ``tests/test_driver.py`` checks that.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Callable

from ecoheat_core.params import bounded


@dataclass(frozen=True, kw_only=True)
class DriverParams:
    lookahead_s: float = bounded(1.2, lo=0.0, hi=5.0, doc="how far ahead on the line the driver aims")
    gain_per_s: float = bounded(0.6, lo=0.05, hi=5.0, doc="speed error -> acceleration")
    feedforward: float = bounded(0.8, lo=0.0, hi=1.5, doc="share of the line's slope applied directly")
    pedal_time_constant_s: float = bounded(0.6, lo=0.05, hi=3.0)
    accel_max_mps2: float = bounded(2.0, lo=0.5, hi=4.0)
    decel_max_mps2: float = bounded(3.5, lo=0.5, hi=8.0)
    wander_std_mps: float = bounded(1.4, lo=0.0, hi=5.0, doc="std of the personal speed offset")
    wander_time_constant_s: float = bounded(10.0, lo=0.5, hi=120.0)
    wander_full_speed_mps: float = bounded(6.0, lo=0.1, hi=30.0, doc="offset scales up to full here")


class DriverModel:
    def __init__(self, *, seed: int = 0, params: DriverParams | None = None) -> None:
        self.p = params or DriverParams()
        self._rng = random.Random(seed)
        self._wander_mps = 0.0
        self._pedal_mps2 = 0.0
        self._last_t_s: float | None = None

    def accel_cmd(self, t_s: float, v_mps: float, target: Callable[[float], float]) -> float:
        """Pedal request (m/s^2) at time ``t_s`` given the advised speed ``target(t)``, m/s."""
        p = self.p
        dt = 0.1 if self._last_t_s is None else max(t_s - self._last_t_s, 1e-3)
        self._last_t_s = t_s
        # personal offset: exact discretisation of the OU process
        phi = math.exp(-dt / p.wander_time_constant_s)
        self._wander_mps = phi * self._wander_mps + p.wander_std_mps * math.sqrt(1 - phi * phi) * self._rng.gauss(0, 1)
        t_aim = t_s + p.lookahead_s
        v_aim = max(target(t_aim), 0.0)
        slope = (target(t_aim + 1.0) - target(t_aim)) / 1.0
        scale = min(v_aim / p.wander_full_speed_mps, 1.0)
        v_want = max(v_aim + scale * self._wander_mps, 0.0)
        a_want = p.gain_per_s * (v_want - v_mps) + p.feedforward * slope
        if v_aim <= 0.0 and v_mps < 0.5:
            a_want = -1.0  # hold the brake at a stop
        a_want = min(max(a_want, -p.decel_max_mps2), p.accel_max_mps2)
        self._pedal_mps2 += (a_want - self._pedal_mps2) * min(dt / p.pedal_time_constant_s, 1.0)
        return self._pedal_mps2
