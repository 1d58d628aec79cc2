"""A person following an on-screen speed advisory (the paper's red dot and blue line).

The driver looks ``lookahead_s`` ahead on the planned line (anticipation), closes the speed error
with a proportional gain plus the line's slope as feed-forward, pushes the pedals through a
first-order lag, keeps to comfortable accelerations, and wanders around the target by a personal
speed offset (an Ornstein-Uhlenbeck process, seeded) that fades out near standstill so that the
driver really stops.

Position as well as speed: a time-indexed line (a profile: the recorded eco-trajectory, the DP
optimum, a drive cycle) says where the car should be as well as how fast, so the driver also
closes the gap to where the line would have taken it (``position_gain_per_s``, capped at
``position_corr_max_mps``, faded near standstill like the wander). The gap is the integral of
(target speed - own speed) since the start, which the driver model keeps itself; a caller that
knows the reference position (the corridor's SUMO car) passes the gap instead
(``position_error_m``). Without it a trip on a profile covers a distance that wanders with the
personal offset (3.32-3.65 km for the 3.54 km corridor's DP trip); with it, within 1 %. A line
that is replanned from the car's own state every second (the live EAD advice) carries no
position to keep: its driver is built with ``position_gain_per_s=0``.

From standstill the driver does not anticipate: the foot leaves the brake ``launch_reaction_s``
(0.7 s) after the line itself moves off, not when the look-ahead point does. 0.7 s is the
perception-response time of a driver who expects the event (M. Green, "How long does it take to
stop?", Transportation Human Factors 2(3), 2000: about 0.7-0.75 s when fully aware); before it,
the driver's anticipation moved the car off 1 s ahead of the line at every launch.

The person preset ``ADVICE`` is calibrated to the paper's tracking-error table (mean absolute /
standard deviation of the speed error, mph: following the advice 1.1-1.4 / 1.9-2.2, driving
normally 1.5-1.9 / 2.4-3.3). The paper's protocol (one person following the recorded eco and
normal corridor trajectories, docs/eco-driving.md) is where the table applies; with the launch
reaction fixed by its source, ``ADVICE``'s wander (1.0 m/s) is the one value fitted to it (1.25
before). It is the person of both corridor arms (loop/corridor.py): the livelier ``NORMAL``
preset, once stacked on SUMO's own human car in the normal arm, is gone (issue 26).
``tests/test_driver_tracking.py`` checks it.
"""

from __future__ import annotations

import dataclasses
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
    wander_std_mps: float = bounded(1.0, lo=0.0, hi=5.0, doc="std of the personal speed offset")
    wander_time_constant_s: float = bounded(10.0, lo=0.5, hi=120.0)
    wander_full_speed_mps: float = bounded(6.0, lo=0.1, hi=30.0, doc="offset scales up to full here")
    wander_smoothing_s: float = bounded(3.0, lo=0.0, hi=30.0,
                                        doc="a person's offset drifts smoothly: lag on the OU")
    position_gain_per_s: float = bounded(0.1, lo=0.0, hi=2.0,
                                         doc="gap to the line's position -> speed correction")
    position_corr_max_mps: float = bounded(2.0, lo=0.0, hi=10.0)
    launch_reaction_s: float = bounded(
        0.7, lo=0.0, hi=5.0, doc="standing, the foot leaves the brake this long after the line moves off")


ADVICE = DriverParams()  # following the advice (the paper's advice-following drives)
# The EPA tests' dynamometer driver, who must follow the schedule within the procedure's speed
# tolerance (40 CFR 86.115, cited from memory: within 2 mph of the highest / lowest point of the
# trace within 1 s of the given time; excursions beyond it allowed for less than 2 s each). The
# advice follower above, with its personal wander, is outside that tolerance on the UDDS 10 % of
# the time (1.34 mph mean absolute error, 7.1 mph worst, 14 s in one excursion, seed 0) and would
# void the test. This is the same driver model without the personal wander or the launch
# reaction, closing the speed error faster (gain 2 /s) on a shorter look-ahead (0.5 s): on the
# UDDS 0.32 mph mean absolute error, 2.2 mph worst, no excursion beyond the band of 2 s or more
# (experiments.validate.trace_tolerance).
DYNO = dataclasses.replace(ADVICE, wander_std_mps=0.0, gain_per_s=2.0, lookahead_s=0.5,
                           launch_reaction_s=0.0)
# the presets a run can name (RunParams.driver)
DRIVER_PRESETS = {"advice": ADVICE, "dyno": DYNO}


LAUNCH_STANDING_MPS = 0.3  # below this the car counts as standing for the launch reaction


class DriverModel:
    def __init__(self, *, seed: int = 0, params: DriverParams | None = None) -> None:
        self.p = params or DriverParams()
        self._rng = random.Random(seed)
        self._wander_mps = 0.0
        self._ou_mps = 0.0
        self._pedal_mps2 = 0.0
        self._last_t_s: float | None = None
        self._gap_m = 0.0  # where the line would have taken the car - where it is (m)
        self._last_slip: float | None = None  # target - own speed at the last call
        self._launch_at_s: float | None = None  # when the line moved off while the car stood

    @property
    def position_gap_m(self) -> float:
        """The driver's own account of how far it is behind the line (m; < 0: ahead)."""
        return self._gap_m

    def accel_cmd(self, t_s: float, v_mps: float, target: Callable[[float], float], *,
                  position_error_m: float | None = None) -> float:
        """Pedal request (m/s^2) at time ``t_s`` given the advised speed ``target(t)``, m/s.
        ``position_error_m``: reference position - own position, if the caller knows it (else
        the driver integrates target minus own speed)."""
        p = self.p
        dt = 0.1 if self._last_t_s is None else max(t_s - self._last_t_s, 1e-3)
        first = self._last_t_s is None
        self._last_t_s = t_s
        # personal offset: exact discretisation of the OU process
        phi = math.exp(-dt / p.wander_time_constant_s)
        if p.wander_smoothing_s > 0.0:  # OU through a first-order lag, its std kept
            tau, lag = p.wander_time_constant_s, p.wander_smoothing_s
            sd = p.wander_std_mps * math.sqrt((tau + lag) / tau)
            self._ou_mps = phi * self._ou_mps + sd * math.sqrt(1 - phi * phi) * self._rng.gauss(0, 1)
            self._wander_mps += (self._ou_mps - self._wander_mps) * (1.0 - math.exp(-dt / lag))
        else:
            self._wander_mps = phi * self._wander_mps + p.wander_std_mps * math.sqrt(1 - phi * phi) * self._rng.gauss(0, 1)
        v_now = target(t_s)
        slip = (v_now if math.isfinite(v_now) else v_mps) - v_mps
        if not first and self._last_slip is not None:
            self._gap_m += 0.5 * (slip + self._last_slip) * dt  # trapezoid, like the plant
        self._last_slip = slip
        t_aim = t_s + p.lookahead_s
        v_line = target(t_aim)
        v_aim = max(v_line, 0.0)
        slope = (target(t_aim + 1.0) - v_line) / 1.0
        scale = min(v_aim / p.wander_full_speed_mps, 1.0)
        gap = self._gap_m if position_error_m is None else position_error_m
        corr = min(max(p.position_gain_per_s * gap, -p.position_corr_max_mps), p.position_corr_max_mps)
        v_want = max(v_aim + scale * (self._wander_mps + corr), 0.0)
        a_want = p.gain_per_s * (v_want - v_mps) + p.feedforward * slope
        hold = v_aim <= 0.0 and v_mps < 0.5
        if v_mps < LAUNCH_STANDING_MPS and p.launch_reaction_s > 0.0:
            # standing, the person does not anticipate a launch: the foot leaves the brake
            # launch_reaction_s after the line itself moves off (not the look-ahead point)
            if v_aim <= LAUNCH_STANDING_MPS:
                self._launch_at_s = None
            elif self._launch_at_s is None and v_now > LAUNCH_STANDING_MPS:
                self._launch_at_s = t_s
            hold = hold or self._launch_at_s is None or t_s - self._launch_at_s < p.launch_reaction_s
        else:
            self._launch_at_s = None
        if hold:
            a_want = -1.0  # hold the brake at a stop
        a_want = min(max(a_want, -p.decel_max_mps2), p.accel_max_mps2)
        self._pedal_mps2 += (a_want - self._pedal_mps2) * min(dt / p.pedal_time_constant_s, 1.0)
        return self._pedal_mps2

    def brake_to(self, accel_mps2: float) -> None:
        """The foot went to the brake harder than the driver's own pedal (a car ahead, a red
        light): the pedal state follows what was applied, so the driver eases off from there."""
        self._pedal_mps2 = min(self._pedal_mps2, float(accel_mps2))
