"""Queue-aware eco-arrival/eco-departure (EAD) planner over all intersections ahead.

Decision per intersection (UCR EAD / GlidePath tree, made queue-aware by the green windows):
with the entry state (t0, x0, v0) of the segment up to stop line i,

* t_eco: arrival cruising at the car's energy-best speed (``eco_speed_mps``, reached at
  comfortable rates); t_cruise: the same at the posted speed;
* t_min: arrival accelerating at ``accel_max`` to the limit;  t_max: decelerating at the
  comfortable rate to the crawl speed;
* the first queue-aware window that intersects [t_min, t_max] (shrunk by ``buffer_s``) gives the
  target arrival t*: the one closest to t_eco, but at least ``late_margin_s`` before the
  window's end where the car can make that (the driver is not exact: an arrival planned at the
  last second of a green is a stop). t* = t_eco -> cruise at the eco speed; earlier, between
  eco speed and limit -> cruise
  at the speed that makes it; earlier than t_cruise -> speed_up; later -> slow_down; no such
  window -> stop at the stop line and leave when the next window opens.

The queue estimate is uncertain (``ShockwaveQueueEstimator.predict_std_m``): a green is taken
as open unless even the optimistic queue (``queue_sigma`` standard deviations shorter) blocks
it, and the car plans to arrive after the pessimistic queue (as many longer) has gone where
that still leaves a window, so it neither gives up a green on a doubtful forecast nor runs up
to a queue that is still discharging.

The profile is shaped by a forward simulation of a jerk-limited speed tracker (0.2 s steps),
sampled at 1 s: accel, decel, jerk and speed limits hold by construction. Bad input (no frame,
SPaT missing/stale/contradictory, NaN state) gives a conservative profile that prepares to stop
at the next stop line, flagged ``valid=False`` with the reason. ``plan`` never raises.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from ecoheat_core.params import bounded
from ecoheat_core.planner.queue import QueueParams, ShockwaveQueueEstimator, move_off_s
from ecoheat_core.planner.windows import green_windows
from ecoheat_core.preview import PLANNER_HORIZON_S, PLANNER_MIN_HORIZON_S
from ecoheat_core.types import (
    GreenWindow,
    IntersectionPlan,
    QueueEstimate,
    SignalPlan,
    Spat,
    SpeedPreview,
    V2IFrame,
)

STANDING_MPS = 0.3  # below this a car stands (as the driver model's launch reaction has it)
DISCHARGE_SPEED_MPS = 5.0  # typical speed of a discharging queue, to time leaving its tail


@dataclass(frozen=True, kw_only=True, slots=True)
class EadParams:
    # Peer defaults (REFERENCE s.2): accel 2.0 m/s^2, crawl 8 mph; comfort rates are the
    # advisory's normal driving, max rates its limits.
    accel_max_mps2: float = bounded(2.0, lo=0.3, hi=4.0)
    accel_comf_mps2: float = bounded(1.0, lo=0.2, hi=4.0)
    decel_max_mps2: float = bounded(3.0, lo=0.5, hi=6.0)
    decel_comf_mps2: float = bounded(1.5, lo=0.2, hi=6.0)
    jerk_max_mps3: float = bounded(2.5, lo=0.5, hi=20.0)
    crawl_mps: float = bounded(3.58, lo=0.5, hi=10.0, doc="8 mph")
    buffer_s: float = bounded(1.0, lo=0.0, hi=6.0, doc="arrival margin inside a window")
    cruise_tol_s: float = bounded(0.5, lo=0.0, hi=5.0)
    stale_s: float = bounded(2.0, lo=0.1, hi=10.0)
    spat_tol_s: float = bounded(1.5, lo=0.1, hi=10.0, doc="allowed SPaT vs plan disagreement")
    horizon_s: float = bounded(PLANNER_HORIZON_S, lo=30.0, hi=1200.0)
    min_horizon_s: float = bounded(PLANNER_MIN_HORIZON_S, lo=10.0, hi=300.0)
    dt_s: float = bounded(1.0, lo=0.1, hi=5.0)
    sim_dt_s: float = bounded(0.2, lo=0.02, hi=1.0)
    stop_margin_m: float = bounded(1.0, lo=0.0, hi=10.0)
    approach_range_m: float = bounded(250.0, lo=50.0, hi=2000.0, doc="crawl allowed within")
    far_floor_frac: float = bounded(0.5, lo=0.1, hi=1.0, doc="min speed share farther out")
    # The car's steady-speed energy (the plant at 20 C with the advice-following driver, J/m of
    # SOC-corrected E_eq, scripts/identify_planner_energy.py): 1127 at 2 m/s, 792 at 4, 699 at
    # 6, 652 at 10, 641 at 12, 676 at 15, 761 at the 17.9 m/s limit; standing 1295 W.
    # The cruise-speed preference, capped at the road's limit: the one setting by which the
    # planner trades trip time for energy (the energy-time front, docs/eco-driving.md). The
    # default cruises at the limit: a driver accepts a trip no more than 3 % over the human's
    # (issue 30), and on the corridor's 30 seeds every slower cruise took longer than that
    # (15 m/s, the signals' progression speed and the default before: +10.3 %; 17 m/s: +5.2 %;
    # the limit: +4.0 %, 2026-12-25).
    eco_speed_mps: float = bounded(40.0, lo=3.0, hi=40.0,
                                   doc="cruise speed the advice aims for (capped at the limit)")
    late_margin_s: float = bounded(5.0, lo=0.0, hi=20.0,
                                   doc="an arrival chosen late keeps this to the window's end")
    queue_sigma: float = bounded(1.0, lo=0.0, hi=3.0,
                                 doc="queue uncertainty (std) allowed for in the windows")
    min_window_s: float = bounded(3.0, lo=0.5, hi=30.0, doc="shortest useful window")
    # The planner's energy estimate of a plan, to choose between cruise speeds (identified on
    # the car, fuel-equivalent, by scripts/identify_planner_energy.py): steady cruise
    # e(v) = c0 + c2 v^2 + time_w / v J/m (457 + 0.63 v^2 + 1295 / v fits the table above
    # within 4 %), standing costs time_w (what the car draws per second whatever its speed: the
    # 12 V and HVAC loads, charged back through the engine), speeding up costs accel_cost x the
    # kinetic energy gained, slowing down earns regen_credit x the kinetic energy lost: a stop
    # and go costs 0.50 x its kinetic energy on the car (the hybrid brakes into its battery),
    # so regen_credit = 2.5 - 0.5 (it was 1.0: a stop priced at three times its cost).
    energy_c0_jpm: float = bounded(457.0, lo=0.0, hi=5000.0)
    energy_c2_jpm: float = bounded(0.63, lo=0.0, hi=20.0, doc="J/m per (m/s)^2")
    mass_kg: float = bounded(1550.0, lo=500.0, hi=5000.0)
    accel_cost: float = bounded(2.5, lo=1.0, hi=10.0, doc="fuel J per kinetic J gained")
    regen_credit: float = bounded(2.0, lo=0.0, hi=5.0, doc="fuel J per kinetic J braked away")
    time_w: float = bounded(1295.0, lo=0.0, hi=10000.0,
                            doc="drawn per second whatever the speed, standing or moving")
    switch_margin_j: float = bounded(30e3, lo=0.0, hi=1e6,
                                     doc="a new cruise speed must save this much to be taken")
    # Standing in a queue (issue 30, item 4): a car slower than queue_standing_mps more than
    # queue_front_m short of the stop line stands behind a car (a queue); it moves when the
    # discharge wave reaches it (``planner.queue.move_off_s``), and the plan stands until then.
    queue_standing_mps: float = bounded(1.0, lo=0.1, hi=3.0, doc="slower than this: standing")
    queue_front_m: float = bounded(5.0, lo=1.0, hi=20.0,
                                   doc="standing farther than this from the line: in a queue")
    queue_blocked_s: float = bounded(3.0, lo=1.0, hi=20.0, doc="standing this long while the "
                                     "advice had the car moving: a car ahead holds it")
    # The windows count the cars ahead of the ego (the platoon that joins the queue before the
    # wave reaches its tail, ``predict(kind="ahead")``); off: the standing queue at green start
    # only (docs/eco-driving.md, "The planner's known losses": measured both ways)
    count_platoon: bool = False
    # The person at the wheel, as identified: the ADVICE preset of the driver model
    # (``ecoheat_core.vehicle.driver.DriverParams``, its wander fitted by
    # scripts/fit_driver_tracking.py to the paper's tracking table). The planner may not import
    # the plant's driver (the import contract in pyproject.toml), so the values are repeated
    # here; tests/test_planner_losses.py checks them against ADVICE.
    launch_reaction_s: float = bounded(0.7, lo=0.0, hi=5.0, doc="DriverParams.launch_reaction_s: "
                                       "standing, the foot leaves the brake this long after the "
                                       "line moves off")
    person_accel_max_mps2: float = bounded(2.0, lo=0.3, hi=4.0, doc="DriverParams.accel_max_mps2:"
                                           " the hardest the person speeds up")
    person_decel_max_mps2: float = bounded(3.5, lo=0.5, hi=8.0, doc="DriverParams.decel_max_mps2:"
                                           " the hardest the person brakes for the line")
    person_lag_s: float = bounded(0.6, lo=0.0, hi=3.0, doc="DriverParams.pedal_time_constant_s: "
                                  "the person's first-order lag behind a change of the line")


@dataclass(frozen=True, kw_only=True, slots=True)
class PlannedIntersection:
    """Map data the car has for one signal: id, stop line and the published fixed-time plan."""

    id: str
    position_m: float
    plan: SignalPlan | None = None


def time_to_cover(d_m: float, v0: float, v1: float, rate: float) -> float:
    """Time (s) to cover ``d_m`` changing speed from v0 to v1 at ``rate`` (m/s^2, > 0), then
    holding v1. Infinite if the car stops before covering it."""
    if d_m <= 0:
        return 0.0
    dv = v1 - v0
    t1 = abs(dv) / rate if rate > 0 else 0.0
    d1 = 0.5 * (v0 + v1) * t1
    if d1 >= d_m:
        a = rate if dv > 0 else -rate
        disc = v0 * v0 + 2 * a * d_m
        if disc < 0:
            return math.inf
        return (math.sqrt(disc) - v0) / a if a != 0 else d_m / v0
    if v1 <= 1e-9:
        return math.inf
    return t1 + (d_m - d1) / v1


def speed_for_arrival(d_m: float, T_s: float, v0: float, up: float, down: float,
                      v_lo: float, v_hi: float) -> float:
    """Speed v_c in [v_lo, v_hi] such that changing to it (at ``up``/``down``) then holding it
    covers ``d_m`` in ``T_s``. Bisection: the arrival time falls as v_c rises."""
    def t_of(vc):
        return time_to_cover(d_m, v0, vc, up if vc > v0 else down)
    lo, hi = v_lo, v_hi
    if t_of(hi) >= T_s:
        return hi
    if t_of(lo) <= T_s:
        return lo
    for _ in range(28):
        mid = 0.5 * (lo + hi)
        if t_of(mid) > T_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass
class _Seg:
    x_m: float  # stop line
    v_c: float
    stop: bool
    t_dep: float
    fast: bool
    stop_x_m: float | None = None  # where to stand (queue tail) if not at the stop line


@dataclass(frozen=True, slots=True)
class _Reach:
    """Arrival times at the next stop line from a segment's entry state (absolute s)."""

    d_m: float  # distance to the stop line
    t_cruise: float  # at the limit, reached at comfortable rates
    t_eco: float  # at the reference cruise speed v_ref, reached at comfortable rates
    v_ref: float  # the cruise speed this plan aims for (the eco speed, or faster)
    t_min: float  # at max acceleration to the limit
    t_max: float  # at comfortable deceleration to the speed floor
    v_floor: float  # the lowest speed planned on this segment short of a stop


class EadPlanner:
    """Receding-horizon EAD planner. Call ``plan`` at 1 Hz (each V2I frame) or when SPaT or
    queues change; it keeps its own queue estimator fed by the frames it is given."""

    def __init__(self, intersections: Sequence, *, speed_limit_mps: float, trip_end_m: float,
                 params: EadParams | None = None, queue_params: QueueParams | None = None,
                 estimator: ShockwaveQueueEstimator | None = None, use_queues: bool = True):
        self.p = params or EadParams()
        self.inters = tuple(PlannedIntersection(id=i.id, position_m=float(i.position_m),
                                                plan=getattr(i, "plan", None))
                            for i in intersections)
        self.v_lim = float(speed_limit_mps)
        self.v_eco = min(self.p.eco_speed_mps, self.v_lim)
        # the advice asks for no more than the person can do (the ADVICE preset's limits)
        self.a_max = min(self.p.accel_max_mps2, self.p.person_accel_max_mps2)
        self.b_max = min(self.p.decel_max_mps2, self.p.person_decel_max_mps2)
        self.trip_end_m = float(trip_end_m)
        self.estimator = estimator or ShockwaveQueueEstimator(self.inters, queue_params)
        self.use_queues = use_queues
        self._last_frame_t: float | None = None
        self._prev_spat: dict[str, Spat] = {}
        # the cruise choice of the last plan: (speed, None) for the whole chain, or (speed,
        # id) for that speed up to intersection id and the eco speed after it
        self._choice: tuple | None = None
        # the glide of the last plan: (intersection id, window end, planned arrival) while it
        # slows down to pass the next stop line, else None (``_pick_window``)
        self._glide: tuple[str, float, float] | None = None
        # the queue wait (``_queue_wait``): the start of the last plan's preview if it was no
        # wait, how long the car has stood while advised to move, the signal it waits at
        self._last_pv: SpeedPreview | None = None
        self._stuck_s = 0.0
        self._waiting: str | None = None
        self._held = False  # the car is held where it stands (not only at the estimated tail)

    @classmethod
    def for_corridor(cls, corridor, intersections: Sequence, *, params: EadParams | None = None,
                     use_queues: bool = True) -> "EadPlanner":
        """The planner of a corridor (``traffic.corridor.Corridor``): its speed limit, its
        length as the trip end, and the queue estimator's parameters for its main lanes and
        free speed. ``intersections`` is the map data (stop lines and plans, e.g.
        ``planner_intersections(corridor, files)``), on whatever clock the caller plans in (SUMO
        time, or plans shifted to a trip clock)."""
        qp = QueueParams(lanes=corridor.params.main_lanes, free_speed_mps=corridor.speed_limit_mps)
        return cls(intersections, speed_limit_mps=corridor.speed_limit_mps,
                   trip_end_m=corridor.length_m, params=params, queue_params=qp,
                   use_queues=use_queues)

    # -- public ------------------------------------------------------------------------------
    def observe(self, v2i: V2IFrame | None) -> None:
        """Feed a frame to the queue estimator (once per frame time)."""
        if v2i is None or (self._last_frame_t is not None and v2i.t_s <= self._last_frame_t):
            return
        self._last_frame_t = v2i.t_s
        self.estimator.update(v2i)

    def plan(self, t_s: float, ego_position_m: float, ego_speed_mps: float,
             v2i: V2IFrame | None) -> SpeedPreview:
        """Speed preview from ``t_s`` (absolute s) at ``dt_s`` resolution; never raises."""
        try:
            return self._plan(float(t_s), float(ego_position_m), float(ego_speed_mps), v2i)
        except Exception as exc:  # the loop must go on: degrade, say why
            try:
                return self._conservative(float(t_s), float(ego_position_m),
                                          float(ego_speed_mps), f"planner error: {exc!r}")
            except Exception:
                return SpeedPreview(t0_s=0.0, dt_s=self.p.dt_s, v_mps=(0.0,), valid=False,
                                    reason=f"planner error: {exc!r}")

    # -- checks ------------------------------------------------------------------------------
    def _check_spat(self, t: float, ahead, v2i: V2IFrame | None) -> tuple[dict, str]:
        if v2i is None:
            return {}, "no V2I frame"
        by_id = {}
        for s in v2i.spat:
            by_id[s.intersection_id] = s
        reason = ""
        for it in ahead:
            s = by_id.get(it.id)
            if s is None:
                reason = reason or f"SPaT missing for {it.id}"
                continue
            if not (math.isfinite(s.t_s) and math.isfinite(s.time_to_change_s)) \
                    or s.time_to_change_s < 0 or s.state not in ("green", "yellow", "red"):
                reason = reason or f"SPaT of {it.id} malformed"
                continue
            if t - s.t_s > self.p.stale_s:
                reason = reason or f"SPaT of {it.id} stale ({t - s.t_s:.1f} s old)"
                continue
            if s.t_s - t > self.p.stale_s:
                reason = reason or f"SPaT of {it.id} from the future"
                continue
            plan = s.plan or it.plan
            if plan is not None:
                st, ttc = plan.state_at(s.t_s)
                elapsed = plan.elapsed_in_state(s.t_s)
                near_switch = min(ttc, elapsed) <= self.p.spat_tol_s
                if (st != s.state and not near_switch) or \
                        (st == s.state and abs(ttc - s.time_to_change_s) > self.p.spat_tol_s
                         and not near_switch):
                    reason = reason or (f"SPaT of {it.id} contradicts its plan "
                                        f"({s.state} {s.time_to_change_s:.1f} s vs {st} {ttc:.1f} s)")
            prev = self._prev_spat.get(it.id)
            if prev is not None and prev.state == s.state and s.t_s > prev.t_s:
                expect = prev.time_to_change_s - (s.t_s - prev.t_s)
                if expect > self.p.spat_tol_s and abs(expect - s.time_to_change_s) > self.p.spat_tol_s:
                    reason = reason or f"SPaT of {it.id} jumped ({expect:.1f} -> {s.time_to_change_s:.1f} s)"
        for s in by_id.values():
            self._prev_spat[s.intersection_id] = s
        return by_id, reason

    # -- planning ----------------------------------------------------------------------------
    def _windows(self, it: PlannedIntersection, s: Spat, t: float, t_to: float,
                 x_ego: float) -> list[GreenWindow]:
        plan = s.plan or it.plan
        if plan is None:
            # Only the current state is known: a green until it changes, or the next green
            # with an unknown length (assume a short one).
            if s.state == "green":
                return [GreenWindow(intersection_id=it.id, position_m=it.position_m,
                                    start_s=t, end_s=s.t_s + s.time_to_change_s)]
            if s.state == "red":
                st = s.t_s + s.time_to_change_s
                return [GreenWindow(intersection_id=it.id, position_m=it.position_m,
                                    start_s=st, end_s=st + 5.0)]
            return []
        if not self.use_queues:
            return green_windows(it.id, it.position_m, plan, t, t_to, None)
        cap_m = max(it.position_m - x_ego, 0.0)
        est = self.estimator
        qp = est.p
        cache: dict = {}
        # the cars ahead of the ego: those that cross the advance loop before it does (at the
        # eco speed; now if it is past the loop)
        t_loop = t + max(cap_m - est.advance_m(it.id), 0.0) / self.v_eco

        def q_of(n: int, k: float):
            """The queue of cycle n shifted by k standard deviations, discharge end to match:
            the standing queue at green start and the platoon that joins it before the
            discharge wave reaches its tail, of the cars ahead of the ego (``kind="ahead"``).
            Only the cars ahead of the ego delay it: a queue longer than the ego's distance
            to the stop line is cut there (the ego is part of that queue)."""
            if n not in cache:
                q = est.predict(it.id, n, kind="ahead", until_s=t_loop) \
                    if self.p.count_platoon else est.predict(it.id, n)
                cache[n] = (q, est.predict_std_m(it.id, n, q.queue_length_m))
            q, sd = cache[n]
            L = min(max(q.queue_length_m + k * sd, 0.0), cap_m)
            if L == q.queue_length_m and L <= cap_m:
                return q
            _, t_g, _ = plan.cycle_times(n)
            end = t_g + (qp.lost_time_s + L / qp.jam_spacing_m / qp.q_sat_vps if L > 0.5 else 0.0)
            return QueueEstimate(intersection_id=q.intersection_id, t_s=q.t_s,
                                 queue_length_m=L, valid=q.valid, discharge_end_s=end)

        k = self.p.queue_sigma
        wins = {k_: {round(w.end_s, 6): w for w in green_windows(
            it.id, it.position_m, plan, t, t_to, lambda n, k_=k_: q_of(n, k_))}
            for k_ in (-k, 0.0, k)}
        out = []
        for key, w in sorted(wins[-k].items()):  # the greens even the optimistic queue leaves
            for k_ in (k, 0.0):  # the latest start that still leaves a useful window
                ws = wins[k_].get(key)
                if ws is not None and ws.end_s - ws.start_s >= self.p.min_window_s:
                    w = ws
                    break
            out.append(w)
        return out

    def _plan(self, t: float, x: float, v: float, v2i: V2IFrame | None) -> SpeedPreview:
        """Check the input, decide per intersection ahead, shape the profile."""
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(v)) or v < -0.5:
            return self._conservative(t, x, v, "ego state not finite")
        v = max(v, 0.0)
        self.observe(v2i)
        ahead = [it for it in self.inters if it.position_m > x + 0.5]
        spat, reason = self._check_spat(t, ahead, v2i)
        if reason:
            return self._conservative(t, x, v, reason)
        t_move = self._queue_wait(t, x, v, ahead[0], spat[ahead[0].id]) if ahead else None
        if t_move is None or not self._held:
            segs, plans = self._decide(t, x, v, ahead, spat)
            v_out = self._synthesize(t, x, v, segs)
            self._last_pv = SpeedPreview(t0_s=t, dt_s=self.p.dt_s, v_mps=v_out[:4])
        else:
            # held in the queue: the plan stands until the discharge wave reaches the car in
            # front (the line moves the person's reaction sooner, so that the foot leaves the
            # brake then), and is made from there. At the estimated tail the stop plan already
            # stands there until the wave (``_queue_stop``) and may still creep up to it: the
            # estimate can be long (seed 1, I1: a hold froze the car 15 m short of the tail)
            t_go = max(t_move - self.p.launch_reaction_s, t)
            segs, plans = self._decide(t_go, x, 0.0, ahead, spat)
            hold = _Seg(x_m=x, v_c=0.0, stop=True, t_dep=t_go, fast=False,
                        stop_x_m=x + self.p.stop_margin_m)
            v_out = self._synthesize(t, x, v, [hold, *segs])
        return SpeedPreview(t0_s=t, dt_s=self.p.dt_s, v_mps=v_out,
                            strategy=plans[0].strategy if plans else "cruise",
                            intersections=tuple(plans), valid=True, reason="",
                            queue_wait=t_move is not None, move_off_s=t_move)

    def _queue_wait(self, t: float, x: float, v: float, it: PlannedIntersection,
                    s: Spat) -> float | None:
        """The car stands in the queue of the next signal: slower than ``queue_standing_mps``,
        more than ``queue_front_m`` short of its stop line, and either at the estimated queue's
        tail (within a jam spacing: behind it the stop plan creeps up to it first) or held
        where it is (``queue_blocked_s`` standing while the advice had it moving, as the car's
        own state shows, or still held from the last plan: ``_held``, and the plan holds it). If the green in force or the next
        one serves it (``planner.queue.move_off_s``): when the discharge wave reaches the car
        in front of it (``_car_ahead_m``; of the estimated tail if that is nearer the line),
        never before now. Else None (farther back it waits for a later green and creeps up in
        between, as the stop plan has it). A car standing at the trip's start, with no queue
        estimated, waits for none."""
        p = self.p
        d = it.position_m - x
        plan = s.plan or it.plan
        last, self._last_pv = self._last_pv, None
        if not self.use_queues or plan is None or v >= p.queue_standing_mps \
                or not p.queue_front_m < d <= self.estimator.p.approach_m:
            self._stuck_s, self._waiting, self._held = 0.0, None, False
            return None
        # the last advice had the line moving by now (a person's foot leaves the brake once it
        # does: the driver model's 0.3 m/s), and the car still stands
        asked = last is not None and last.speed_at(t) > STANDING_MPS
        self._stuck_s = self._stuck_s + p.dt_s if asked and v < STANDING_MPS else 0.0
        q_m = self.estimator.current_queue_m(it.id)
        self._held = self._stuck_s >= p.queue_blocked_s or self._waiting == it.id
        if self._held:
            d_front = d  # held where it stands: the car in front is right there
        elif q_m >= d - self.estimator.p.jam_spacing_m:
            d_front = min(d, q_m)
        else:
            self._waiting = None
            return None
        # the soonest it may go: the queue ahead as short as ``queue_sigma`` standard deviations
        # of the estimate allow (as the windows do; a gap ahead of the car moves earlier, and
        # going early costs a few seconds of the guard, going late the green)
        sd = self.estimator.predict_std_m(it.id, self.estimator.current_cycle(it.id) or 0, d_front)
        d_front = max(d_front - p.queue_sigma * sd, 0.0)
        # held only for a green that serves the car where it stands (else the hold would strand
        # it at the green's end, cycle after cycle, while the cars ahead move up)
        served = move_off_s(plan, self.estimator.p, t, d) is not None
        t_move = move_off_s(plan, self.estimator.p, t, self._car_ahead_m(d_front)) if served \
            else None
        self._waiting = None if t_move is None or not self._held else it.id
        return None if t_move is None else max(t_move, t)

    def _car_ahead_m(self, d_m: float) -> float:
        """Where the car in front of one standing ``d_m`` short of the line stands: one jam
        spacing nearer. The car may go when that one goes (the wave reaches it one spacing,
        1.6 s, later: on seeds 0-29 the advised car, held by the car ahead only, moved off 1.3 to
        2.8 s before the wave reached its own position, 4 of 4 times)."""
        return max(d_m - self.estimator.p.jam_spacing_m, 0.0)

    def _decide(self, t: float, x: float, v: float, ahead: list, spat: dict
                ) -> tuple[list[_Seg], list[IntersectionPlan]]:
        """The plan over all intersections ahead at the cheapest cruise speed that still makes
        the windows: the chain of decisions (``_chain``) for the eco speed, and for faster ones
        up to the limit, each scored by the planner's energy estimate (``_cost``); the eco speed
        unless a faster cruise saves a stop that costs more (a green missed downstream). Where
        the eco chain stops, the faster cruises are also tried up to that stop line only, the
        eco speed after it (hurrying for one green need not mean hurrying to the trip's end)."""
        t_to = t + self.p.horizon_s
        wins = [self._windows(it, spat[it.id], t, t_to, x) for it in ahead]
        scored = []
        cands = self._cruise_candidates()
        for v_ref in cands:
            segs, plans = self._chain(t, x, v, ahead, wins, v_ref)
            scored.append((self._cost(t, x, v, segs), (v_ref, None), segs, plans))
        # hurry up to: the eco chain's first stop, and the last plan's choice while its
        # intersection is ahead (else the choice would vanish once it has made up the time)
        ids = [it.id for it in ahead]
        ends = {next((i for i, sg in enumerate(scored[0][2]) if sg.stop), None)}
        if self._choice is not None and self._choice[1] in ids:
            ends.add(ids.index(self._choice[1]))
        for j in sorted(e for e in ends if e is not None and e + 1 < len(ahead)):
            for v_ref in cands[1:]:
                refs = [v_ref] * (j + 1) + [self.v_eco] * (len(ahead) - j - 1)
                segs, plans = self._chain(t, x, v, ahead, wins, refs)
                scored.append((self._cost(t, x, v, segs), (v_ref, ids[j]), segs, plans))
        best = min(scored, key=lambda c: c[0])
        # hysteresis: the cruise choice of the last plan is kept unless another one saves
        # ``switch_margin_j`` (a plan that changes its mind every second is not followed)
        prev = next((c for c in scored if c[1] == self._choice), None)
        if prev is not None and prev[0] <= best[0] + self.p.switch_margin_j:
            best = prev
        self._choice = best[1]
        self._glide = None
        if best[3] and best[3][0].strategy == "slow_down" and not best[2][0].stop:
            ip = best[3][0]
            self._glide = (ip.intersection_id, ip.window.end_s, best[2][0].t_dep)
        return best[2], best[3]

    def _cruise_candidates(self) -> tuple[float, ...]:
        lo, hi = self.v_eco, self.v_lim
        if hi - lo < 0.5:
            return (lo,)
        return (lo, 0.5 * (lo + hi), hi)

    def _chain(self, t: float, x: float, v: float, ahead: list, wins: list,
               v_ref: float | Sequence[float]) -> tuple[list[_Seg], list[IntersectionPlan]]:
        """One segment per intersection ahead, each starting from the previous one's exit
        (pass: its arrival time and speed; stop: its departure from rest), cruising at
        ``v_ref`` where the windows allow (one speed, or one per intersection ahead). Ends
        after a stop with no window to leave in."""
        segs: list[_Seg] = []
        plans: list[IntersectionPlan] = []
        t0, x0, v0 = t, x, v
        refs = [v_ref] * len(ahead) if isinstance(v_ref, (int, float)) else list(v_ref)
        for i, it in enumerate(ahead):
            r = self._reach(it.position_m - x0, t0, v0, refs[i])
            glide = self._glide if i == 0 and self._glide and self._glide[0] == it.id else None
            chosen = self._pick_window(wins[i], r, glide)
            if chosen is not None:
                seg, ip = self._pass_segment(it, r, t0, v0, *chosen)
                segs.append(seg)
                plans.append(ip)
                t0, x0, v0 = seg.t_dep, it.position_m, seg.v_c
            else:
                seg, ip, t_dep = self._stop_segment(it, r, wins[i], t0, x0, v0,
                                                    queue_aware=i == 0 and self.use_queues)
                segs.append(seg)
                plans.append(ip)
                if not math.isfinite(t_dep):
                    break
                t0, x0, v0 = t_dep, it.position_m, 0.0
        return segs, plans

    def _cost(self, t: float, x: float, v: float, segs: list[_Seg]) -> float:
        """The planner's estimate of a plan's energy (J) to the trip end: cruising at each
        segment's speed (``energy_c0_jpm + energy_c2_jpm v^2 + time_w / v`` per m), the kinetic
        energy of each speed change (``accel_cost`` up, ``regen_credit`` back down), standing at
        ``time_w``: so a plan that takes longer pays for its time. A plan that ends in a stop
        with no window to leave in costs the rest of the horizon standing plus a launch."""
        p = self.p
        half_m = 0.5 * p.mass_kg

        def e_cruise(vc: float, d: float) -> float:
            vc = max(vc, p.crawl_mps)
            return max(d, 0.0) * (p.energy_c0_jpm + p.energy_c2_jpm * vc * vc + p.time_w / vc)

        def change(v1: float, v2: float) -> float:
            dk = half_m * (v2 * v2 - v1 * v1)
            return dk * p.accel_cost if dk > 0 else dk * p.regen_credit

        cost, t0, x0, v0 = 0.0, t, x, v
        for sg in segs:
            cost += change(v0, sg.v_c) + e_cruise(sg.v_c, sg.x_m - x0)
            if sg.stop:
                cost += change(sg.v_c, 0.0)
                if not math.isfinite(sg.t_dep):
                    return (cost + p.time_w * p.horizon_s + change(0.0, self.v_eco) * 2.0
                            + e_cruise(self.v_eco, self.trip_end_m - sg.x_m))
                t_arr = t0 + max(sg.x_m - x0, 0.0) / max(sg.v_c, p.crawl_mps)
                cost += p.time_w * max(sg.t_dep - t_arr, 0.0)
                t0, x0, v0 = sg.t_dep, sg.x_m, 0.0
            else:
                t0, x0, v0 = sg.t_dep, sg.x_m, sg.v_c
        return cost + change(v0, self.v_eco) + e_cruise(self.v_eco, self.trip_end_m - x0)

    def _reach(self, D: float, t0: float, v0: float, v_ref: float | None = None) -> _Reach:
        """Arrival times at a stop line ``D`` m ahead from (t0, v0): cruising at the limit and
        at ``v_ref`` (the eco speed by default; each reached at comfortable rates), at the
        earliest (max acceleration) and at the latest (comfortable deceleration to the speed
        floor)."""
        p = self.p
        v_lim = self.v_lim  # the posted speed (reached at comfortable rates)
        t_cruise = t0 + time_to_cover(D, v0, v_lim, p.accel_comf_mps2 if v_lim > v0 else p.decel_comf_mps2)
        v_eco = self.v_eco if v_ref is None else v_ref
        t_eco = t0 + time_to_cover(D, v0, v_eco, p.accel_comf_mps2 if v_eco > v0 else p.decel_comf_mps2)
        t_min = t0 + time_to_cover(D, v0, self.v_lim, self.a_max)
        # Slow to the crawl speed only near the signal; farther out keep a floor, so the
        # car does not creep for minutes ahead of a far window (replanning catches up).
        v_floor = p.crawl_mps if D <= p.approach_range_m else max(p.crawl_mps, p.far_floor_frac * self.v_lim)
        t_max = t0 + time_to_cover(D, v0, v_floor,
                                   p.decel_comf_mps2 if v0 > v_floor else p.accel_comf_mps2)
        # the earliest the person makes: at the hardest rate, and a first-order lag behind the
        # line's speed change loses lag x dv of distance, lag x dv / v of time at the line's
        # speed v (never later than the latest arrival)
        v_end = min(self.v_lim, math.sqrt(max(v0 * v0 + 2.0 * self.a_max * max(D, 0.0), 0.0)))
        if v_end > v0 and v_end > 0.1:
            t_min = min(t_min + p.person_lag_s * (v_end - v0) / v_end, max(t_min, t_max))
        return _Reach(d_m=D, t_cruise=t_cruise, t_eco=t_eco, v_ref=v_eco, t_min=t_min,
                      t_max=t_max, v_floor=v_floor)

    def _pick_window(self, wins: list[GreenWindow], r: _Reach, glide: tuple | None = None
                     ) -> tuple[GreenWindow, float] | None:
        """The first window (shrunk by the buffer) that meets [t_min, t_max], and the arrival
        in it closest to cruising at the eco speed, but at least ``late_margin_s`` before the
        window's end where the car can make that.

        ``glide``: the last plan was slowing down to pass this line in the window ending at
        ``glide[1]``, at ``glide[2]``. The arrival is then no earlier than that: an estimate
        that opens the window sooner does not turn the glide into a speed-up before the line
        (the drivable benchmark's rule, ``experiments.dp``: no speed-up after a slow-down before
        a stop line; the queue behind a green that opened sooner by the estimate is still
        there for the car to meet)."""
        p = self.p
        for w in wins:
            lo_w, hi_w = w.start_s + p.buffer_s, w.end_s - p.buffer_s
            if hi_w < lo_w:
                lo_w = hi_w = 0.5 * (w.start_s + w.end_s)
            lo, hi = max(lo_w, r.t_min), min(hi_w, r.t_max)
            if lo <= hi:
                # the eco arrival, unless it is late for this window: then the latest that
                # keeps the margin (speeding up for it if need be)
                t_want = r.t_eco
                if glide is not None and abs(w.end_s - glide[1]) < 0.5:
                    t_want = max(t_want, glide[2])  # no sooner than the glide's arrival
                aim = min(t_want, hi_w - p.late_margin_s)
                return w, min(max(aim, lo), hi)
        return None

    def _pass_segment(self, it: PlannedIntersection, r: _Reach, t0: float, v0: float,
                      w: GreenWindow, t_star: float) -> tuple[_Seg, IntersectionPlan]:
        """Cruise, speed up or slow down to pass the stop line at ``t_star``."""
        p = self.p
        v_eco = r.v_ref
        if abs(t_star - r.t_eco) <= p.cruise_tol_s:
            strategy, v_c, fast = "cruise", v_eco, False
        elif t_star < r.t_eco and t_star >= r.t_cruise - p.cruise_tol_s:
            # faster than the eco speed, no faster than the limit: still a comfortable cruise
            strategy, fast = "cruise", False
            v_c = speed_for_arrival(r.d_m, t_star - t0, v0, p.accel_comf_mps2,
                                    p.decel_comf_mps2, v_eco, self.v_lim)
        elif t_star < r.t_cruise:
            strategy, fast = "speed_up", True
            v_c = speed_for_arrival(r.d_m, t_star - t0, v0, self.a_max,
                                    p.decel_comf_mps2, p.crawl_mps, self.v_lim)
        else:
            strategy, fast = "slow_down", False
            v_c = speed_for_arrival(r.d_m, t_star - t0, v0, p.accel_comf_mps2,
                                    p.decel_comf_mps2, r.v_floor, self.v_lim)
        return (_Seg(x_m=it.position_m, v_c=v_c, stop=False, t_dep=t_star, fast=fast),
                IntersectionPlan(intersection_id=it.id, position_m=it.position_m,
                                 strategy=strategy, window=w))

    def _stop_segment(self, it: PlannedIntersection, r: _Reach, wins: list[GreenWindow],
                      t0: float, x0: float, v0: float, *, queue_aware: bool
                      ) -> tuple[_Seg, IntersectionPlan, float]:
        """Stop: the soonest the car can stand at the line, then the first window after; the
        approach no faster than needed. Also returns the departure from the stop line (inf:
        no window to leave in)."""
        p = self.p
        D = r.d_m
        # the soonest the car can stand at the line at comfortable rates: crawling there (a car
        # near the line, or standing in the queue) or driving at the limit and braking (a far
        # line: crawling the whole way put the departure a cycle or more too late)
        t_crawl = t0 + time_to_cover(D, v0, p.crawl_mps, p.decel_comf_mps2) if v0 > 0.1 \
            else t0 + time_to_cover(D, v0, p.crawl_mps, p.accel_comf_mps2)
        t_ready = min(t_crawl, r.t_cruise + 0.5 * self.v_lim / p.decel_comf_mps2)
        w_dep = next((w for w in wins if w.end_s - p.buffer_s >= t_ready), None)
        t_dep = max(w_dep.start_s, t_ready) if w_dep is not None else math.inf
        # Approach no faster than needed to reach the line by t_dep: the stop is short
        # and the braking gentle (the last metres are the comfortable stop). Never faster
        # than the plan's cruise: with no window to leave in, speeding up to the limit only
        # to stand longer behind the queue (seeds 0 and 2, I4) costs and gains nothing.
        v_app = r.v_ref
        if math.isfinite(t_dep) and v0 > 0.1:
            v_app = speed_for_arrival(D, t_dep - t0, v0, p.accel_comf_mps2,
                                      p.decel_comf_mps2, r.v_floor, self.v_lim)
        stop_x, t_leave = it.position_m, t_dep
        if queue_aware:
            stop_x, t_leave, v_app = self._queue_stop(it, r, t0, x0, v0, t_ready, t_dep, v_app,
                                                      w_dep)
        return (_Seg(x_m=it.position_m, v_c=v_app, stop=True, t_dep=t_leave, fast=False,
                     stop_x_m=stop_x),
                IntersectionPlan(intersection_id=it.id, position_m=it.position_m,
                                 strategy="stop", window=w_dep),
                t_dep)

    def _queue_stop(self, it: PlannedIntersection, r: _Reach, t0: float, x0: float, v0: float,
                    t_ready: float, t_dep: float, v_app: float, w_dep: GreenWindow | None
                    ) -> tuple[float, float, float]:
        """Queue-aware stop at the next signal: stand behind the estimated standing queue
        rather than plan to the stop line and brake hard at its tail; leave it when the
        discharge wave of the departure window's green reaches the car (no later than the
        window). Returns (where to stand, when to leave, approach speed); no queue: the stop
        line, ``t_dep``, ``v_app``."""
        p = self.p
        q_m = min(self.estimator.current_queue_m(it.id), max(r.d_m - 5.0, 0.0))
        if q_m <= 1.0:
            return it.position_m, t_dep, v_app
        stop_x = it.position_m - q_m
        if not math.isfinite(t_dep):  # no window to leave in: stand behind the queue
            return stop_x, t_dep, v_app
        if it.plan is not None and w_dep is not None:  # (the plan: on the planner's clock)
            # the discharge wave of the departure window's green reaches the tail (measured,
            # ``move_off_s``); the person's reaction sooner
            n = it.plan.cycle_index(w_dep.end_s - p.buffer_s)
            t_wave = move_off_s(it.plan, self.estimator.p, it.plan.cycle_times(n)[0],
                                self._car_ahead_m(q_m))
            t_wave = t_dep if t_wave is None else t_wave - p.launch_reaction_s
            t_leave = max(t_ready, min(t_wave, t_dep))
        else:
            t_leave = max(t_ready, t_dep - q_m / DISCHARGE_SPEED_MPS)
        if v0 > 0.1:
            v_app = speed_for_arrival(max(stop_x - x0, 0.1), max(t_leave - t0, 0.1), v0,
                                      p.accel_comf_mps2, p.decel_comf_mps2, r.v_floor, self.v_lim)
        return stop_x, t_leave, v_app

    def _conservative(self, t: float, x: float, v: float, reason: str) -> SpeedPreview:
        """Prepare to stop at the next stop line that can still be made at max decel."""
        p = self.p
        if not math.isfinite(v):
            v = 0.0
        v = max(v, 0.0)
        segs = []
        plans = []
        if math.isfinite(x):
            for it in self.inters:
                d = it.position_m - x - p.stop_margin_m
                if d > 0 and v * v / (2 * p.decel_max_mps2) < d:
                    segs.append(_Seg(x_m=it.position_m, v_c=v, stop=True, t_dep=math.inf, fast=False))
                    plans.append(IntersectionPlan(intersection_id=it.id, position_m=it.position_m,
                                                  strategy="stop", window=None))
                    break
            v_out = self._synthesize(t if math.isfinite(t) else 0.0, x, v, segs, hold=v if not segs else None)
        else:
            # Position unknown: slow down to a stop at the comfortable rate.
            n = int(p.min_horizon_s / p.dt_s) + 1
            v_out = tuple(max(v - p.decel_comf_mps2 * p.dt_s * k, 0.0) for k in range(n))
        return SpeedPreview(t0_s=t if math.isfinite(t) else 0.0, dt_s=p.dt_s, v_mps=v_out,
                            strategy="stop" if segs else "none", intersections=tuple(plans),
                            valid=False, reason=reason)

    def _synthesize(self, t: float, x: float, v: float, segs: list[_Seg],
                    hold: float | None = None) -> tuple[float, ...]:
        """Jerk-limited forward simulation of the plan, sampled every ``dt_s``.

        Pass segments track their speed v_c until their stop line is passed; stop segments
        approach (never faster than a comfortable stop allows), brake to the line and wait
        until t_dep. After the last segment: the limit (or ``hold``)."""
        p = self.p
        h = p.sim_dt_s
        j_step = p.jerk_max_mps3 * h
        n_per = max(int(round(p.dt_s / h)), 1)
        v_lim = self.v_lim
        a = 0.0
        out = [v]
        k = 0
        braking = False
        t_end_step = None
        t_k = t
        steps_max = int(round(p.horizon_s / h))
        min_steps = int(round(p.min_horizon_s / h))
        for step in range(1, steps_max + 1):
            # Advance past finished segments.
            while k < len(segs):
                sg = segs[k]
                if sg.stop and t_k >= sg.t_dep:
                    k += 1
                    braking = False
                elif not sg.stop and x >= sg.x_m:
                    k += 1
                else:
                    break
            rate_up, rate_dn = p.accel_comf_mps2, p.decel_comf_mps2
            a_des = None
            if k < len(segs):
                sg = segs[k]
                if sg.stop:
                    d = (sg.x_m if sg.stop_x_m is None else sg.stop_x_m) - p.stop_margin_m - x
                    d_eff = max(d - 0.5 * v * p.decel_comf_mps2 / p.jerk_max_mps3, 0.05)
                    b_need = v * v / (2.0 * d_eff)
                    if d <= 0.3 and v < 0.3:
                        a_des, v_tgt = -self.b_max, 0.0
                    elif braking or b_need >= p.decel_comf_mps2:
                        braking = True
                        a_des = -min(b_need, self.b_max)
                    else:
                        base = hold if hold is not None else sg.v_c
                        v_tgt = min(base, math.sqrt(2.0 * p.decel_comf_mps2 * d_eff))
                else:
                    v_tgt = sg.v_c
                    if sg.fast:
                        rate_up = self.a_max
            else:
                v_tgt = self.v_eco if hold is None else hold
            if a_des is None:
                e = v_tgt - v
                lim = rate_up if e > 0 else rate_dn
                # (no faster than closes the gap in two steps: no dither around a cruise)
                a_des = math.copysign(min(lim, math.sqrt(2.0 * p.jerk_max_mps3 * abs(e)),
                                          abs(e) / (2.0 * h)), e)
            a += min(max(a_des - a, -j_step), j_step)
            a = min(max(a, -self.b_max), self.a_max)
            v_new = v + a * h
            if v_new <= 0.0:
                v_new, a = 0.0, max(a, 0.0) if a_des > 0 else 0.0
            elif v_new > v_lim:
                v_new, a = v_lim, 0.0
            x += 0.5 * (v + v_new) * h
            v = v_new
            t_k += h
            if step % n_per == 0:
                out.append(v)
            if t_end_step is None and x >= self.trip_end_m:
                t_end_step = step
            if t_end_step is not None and step >= max(min_steps, t_end_step + int(5 / h)):
                break
        return tuple(out)
