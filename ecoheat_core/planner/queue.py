"""Shockwave-profile (SPM-family) queue estimation per intersection from V2I data only.

Per eastbound approach and signal cycle (red start t_r, green start t_g):

* queuing wave: the queue tail ``(N0 + A(t)) * spacing`` from the advance-loop arrivals A (per
  lane, measured so far this cycle, a cyclic arrival profile beyond: platoons from the upstream
  signal are in it); for uniform arrivals this is the classic ``w1 = q_a / (k_j - k_a)``;
* discharge wave ``w2``: it reaches L m back ``wave_start_s + L / wave_mps`` after green start,
  both measured on SUMO's cars (below; the triangular fundamental diagram's
  ``q_m / (k_j - q_m / v_f)`` = 4.3 m/s after 2 s reached a 100 m tail 3 s late);
* maximum queue where the two meet (``L_max = |w1||w2| R / (|w2| - |w1|)`` for uniform arrivals);
* probe correction (p: connected cars crossing the advance loop / loop counts): the queue
  reaches at least the rear of the farthest stopped connected car (BSM); behind it stand the
  unconnected cars that arrived since it stopped, on average (1 - p) q_a (t - t_stop) (at most
  (1 - p)/p); the model's excess beyond that counts with the weight (1 - p)^k of its k cars all
  being unconnected; no stopped probe where the model sees a queue of N cars lowers it by
  (1 - p)^N;
* the standing queue now (``current_queue_m``, where the planner stands a stop), from the
  loop counts per lane: each lane's counted cars stand at its tail (in green only once they
  have had time to reach it, ``stop_lag_s + (adv - L) / approach_mps``, measured), the busiest
  lane is the queue, and it stands until the discharge wave (``wave_start_s + L / wave_mps``,
  measured on SUMO's cars) reaches its tail or anything seen standing farther back this cycle
  (a probe, a loop held occupied in red); no stopped probe among the cars behind the wave
  drops it when that is likelier than not given ``counted_prior`` (the errors count in metres,
  so the median);
* the standing queue at green start (what the planner's windows use): arrivals too late to have
  stopped by then are left out, and in the current cycle the connected cars on the approach are
  counted per lane (the busiest lane), blended with the model by p (``_green_queue``); its
  uncertainty is ``predict_std_m``;
* lower bounds from observation: the farthest stopped probe, and an advance loop that stays
  occupied during red (the queue has reached it, Liu et al. 2009 breakpoint idea);
* discharge end ``t_g + L_max k_j / q_m + lost time`` (the last queued car passes the stop bar);
  what cannot discharge before green end carries over as the next cycle's initial queue.

Parameters are per-lane traffic constants (*estimates*: SUMO's vehicles in this corridor show a
saturation headway of ~2.1 s, i.e. ~1700 veh/h/lane, and 7.3 m jam spacing). The discharge wave
and the loop-to-tail lag were measured on SUMO's cars (seeds 0-5, background traffic): a car
standing d m back at green start moves off 1.2 s + d / 4.69 m/s after it (3,033 cars); a car
crossing the advance loop stands at a tail L m back 3.38 s + (120 - L) / 18.45 m/s later
(5,402 cars, residual std 1.0 s). ``counted_prior`` was chosen on the estimator's own error
against SUMO's true queue (0.5-0.95 tried; docs/eco-driving.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ecoheat_core.params import bounded
from ecoheat_core.types import QueueEstimate, SignalPlan, V2IFrame

STOPPED_MPS = 1.4  # a probe slower than this has joined the queue (same threshold as truth)
ADVANCE_M = 120.0  # advance loop distance before the stop bar until the first loop event says


@dataclass(frozen=True, kw_only=True, slots=True)
class QueueParams:
    jam_spacing_m: float = bounded(7.3, lo=4.0, hi=15.0, doc="car length + standstill gap")
    car_length_m: float = bounded(5.0, lo=2.0, hi=15.0, doc="a stopped probe's rear is this far "
                                  "behind its position")
    sat_flow_vphpl: float = bounded(1700.0, lo=800.0, hi=2600.0, doc="saturation flow per lane")
    free_speed_mps: float = bounded(17.88, lo=5.0, hi=40.0)
    lost_time_s: float = bounded(2.0, lo=0.0, hi=6.0, doc="start-up lost time")
    wave_mps: float = bounded(4.69, lo=1.0, hi=15.0, doc="discharge wave speed, measured: a car "
                              "standing d m back moves off ~ start + d / wave after green start")
    wave_start_s: float = bounded(1.2, lo=0.0, hi=6.0, doc="the first car's start-up delay")
    approach_mps: float = bounded(18.45, lo=3.0, hi=40.0, doc="a car crossing the advance "
                                  "loop stands at a tail L m from the stop bar stop_lag + "
                                  "(adv - L) / approach s later (measured)")
    stop_lag_s: float = bounded(3.38, lo=0.0, hi=15.0)
    counted_prior: float = bounded(0.9, lo=0.5, hi=0.99, doc="belief that a standing queue "
                                   "built from loop counts stands, before the probes are heard")
    lanes: float = bounded(2, lo=1, hi=4)
    arrival_tau_s: float = bounded(120.0, lo=10.0, hi=900.0, doc="EMA time constant of q_a")
    approach_m: float = bounded(400.0, lo=50.0, hi=2000.0, doc="probe range upstream of stop bar")
    profile_gain: float = bounded(0.15, lo=0.01, hi=1.0, doc="per-cycle EMA gain of the profile")
    advance_occupied_s: float = bounded(6.0, lo=1.0, hi=30.0)
    route_start_m: float = bounded(0.0, lo=-1e6, hi=1e6, doc="no probes before it (the first "
                                   "approach starts here)")

    @property
    def k_jam(self) -> float:
        return 1.0 / self.jam_spacing_m

    @property
    def q_sat_vps(self) -> float:
        return self.sat_flow_vphpl / 3600.0

    def w1_from_arrivals(self, q_lane_vps: float) -> float:
        ka = q_lane_vps / self.free_speed_mps
        return q_lane_vps / max(self.k_jam - ka, 1e-3)




def move_off_s(plan: SignalPlan, p: QueueParams, t_s: float, d_m: float) -> float | None:
    """When a car standing ``d_m`` behind the stop line at ``t_s`` moves off: the discharge
    wave reaches it ``wave_start_s + d / wave_mps`` after the green start (measured on SUMO's
    cars), in the green in force at ``t_s`` or the next one. None if that green does not serve
    it: the cars ahead of it (``d / jam_spacing`` per lane) do not all pass the line before the
    green ends (after the lost time, at saturation flow), so it waits for a later green, where
    it will have moved up. A time before ``t_s``: the wave should have reached it already."""
    n = plan.cycle_index(t_s)
    _, t_g, t_ge = plan.cycle_times(n)
    if t_s >= t_ge:  # yellow: the next green
        _, t_g, t_ge = plan.cycle_times(n + 1)
    d = max(d_m, 0.0)
    if t_g + p.lost_time_s + d / p.jam_spacing_m / p.q_sat_vps > t_ge:
        return None
    return t_g + p.wave_start_s + d / p.wave_mps


@dataclass
class _Approach:
    iid: str
    stop_m: float
    plan: SignalPlan | None = None
    q_lane_vps: float | None = None  # EMA arrival rate per lane
    profile: np.ndarray | None = None  # cyclic arrival profile, veh/s per lane per 1 s bin
    profile_raw: np.ndarray | None = None
    profile_n: np.ndarray | None = None
    arr_since_red: float = 0.0
    arr_log: list = field(default_factory=list)  # (t, loop id, cars) counted since red start
    cur_obs_m: float = 0.0
    n0_corr: float = 0.0  # probe correction of the initial queue, veh per lane
    standing_m: float = 0.0  # the standing queue now by the loop counts (``_standing_now``), m
    now_corr_m: float = 0.0  # its probe correction, m
    cv_cross: float = 0.0
    det_cross: float = 0.0
    last_x: dict = field(default_factory=dict)
    stopped_since: dict = field(default_factory=dict)  # probe id -> when it joined the queue
    cur_obs_t: float = 0.0  # when the farthest stopped probe now joined the queue
    cycle: int | None = None
    q0_m: float = 0.0  # initial (carried-over) queue of the current cycle
    max_obs_m: float = 0.0
    adv_runs: dict = field(default_factory=dict)
    adv_bound_m: float = 0.0
    last_t: float | None = None
    adv_x: float | None = None
    probes: list = field(default_factory=list)  # (x, v, lane) of the probes on the approach now


class ShockwaveQueueEstimator:
    """Feed it every V2I frame (1 Hz); ask ``estimate(iid, t_s)`` or ``predict(iid, n)``."""

    def __init__(self, intersections, params: QueueParams | None = None):
        """``intersections``: items with ``id`` and ``position_m`` (stop line x, m)."""
        self.p = params or QueueParams()
        self._a = {it.id: _Approach(iid=it.id, stop_m=float(it.position_m)) for it in intersections}
        self._order = [it.id for it in intersections]
        self._prev_stop = {}
        prev = -1e9
        for it in intersections:
            self._prev_stop[it.id] = prev
            prev = float(it.position_m)

    # -- update ------------------------------------------------------------------------------
    def update(self, frame: V2IFrame) -> None:
        p = self.p
        t = frame.t_s
        for sp in frame.spat:
            a = self._a.get(sp.intersection_id)
            if a is not None and sp.plan is not None:
                a.plan = sp.plan
        counts: dict[str, int] = {}
        adv_occ: dict[str, list] = {}
        for ev in frame.detectors:
            if ev.kind == "advance" and ev.intersection_id in self._a:
                counts[ev.intersection_id] = counts.get(ev.intersection_id, 0) + max(ev.count, 0)
                if ev.count > 0:
                    self._a[ev.intersection_id].arr_log.append((t, ev.detector_id, ev.count))
                adv_occ.setdefault(ev.intersection_id, []).append((ev.detector_id, ev.occupied))
                self._a[ev.intersection_id].adv_x = ev.position_m
        for iid, a in self._a.items():
            if a.plan is None:
                continue
            dt = 1.0 if a.last_t is None else max(t - a.last_t, 1e-3)
            a.last_t = t
            n = a.plan.cycle_index(t)
            if a.cycle is None:
                a.cycle = n
            elif n != a.cycle:
                self._roll(a, n)
            if iid in counts:
                q = counts[iid] / dt / p.lanes
                C = int(round(a.plan.cycle_s))
                if a.q_lane_vps is None:
                    a.q_lane_vps = q
                    a.profile = np.full(C, 0.0)
                    a.profile_raw = np.full(C, 0.0)
                    a.profile_n = np.zeros(C)
                else:
                    g = min(dt / p.arrival_tau_s, 1.0)
                    a.q_lane_vps += g * (q - a.q_lane_vps)
                b = int((t - a.plan.offset_s) % a.plan.cycle_s) % C
                # Per-bin EMA over cycles, bias-corrected (it starts at zero), so the profile
                # is unbiased from the first cycle and smooth later.
                a.profile_raw[b] += p.profile_gain * (q - a.profile_raw[b])
                a.profile_n[b] += 1
                a.profile[b] = a.profile_raw[b] / (1.0 - (1.0 - p.profile_gain) ** a.profile_n[b])
                a.arr_since_red += q * dt
                a.det_cross += counts[iid]
            t_r, t_g, _ = a.plan.cycle_times(a.cycle)
            in_red = t_r <= t < t_g
            # A loop occupied second after second during red means a car stands on it: the
            # queue has reached the advance detector (per lane: dense moving traffic on two
            # lanes would otherwise look like a standing car).
            for did, occ in adv_occ.get(iid, ()):
                run = a.adv_runs.get(did, 0.0) + dt if (in_red and occ) else 0.0
                a.adv_runs[did] = run
                if run >= p.advance_occupied_s and a.adv_x is not None:
                    a.adv_bound_m = max(a.adv_bound_m, a.stop_m - a.adv_x)
        # Probes: the farthest stopped connected car per approach (now and over the cycle),
        # and connected cars crossing the advance loop (to estimate the penetration rate).
        lo_of = {iid: self._approach_start(iid) for iid in self._a}
        for a in self._a.values():
            a.cur_obs_m = 0.0
            a.probes = []
        for b in frame.bsms:
            for iid in self._order:
                a = self._a[iid]
                if lo_of[iid] <= b.position_m <= a.stop_m + 1.0:
                    break
            else:
                continue
            if a.plan is None or a.cycle is None:
                continue
            d = max(a.stop_m - b.position_m, 0.0)
            prev_x = a.last_x.get(b.vehicle_id)
            if prev_x is not None and a.adv_x is not None and prev_x < a.adv_x <= b.position_m:
                a.cv_cross += 1.0
            a.last_x[b.vehicle_id] = b.position_m
            a.probes.append((b.position_m, b.speed_mps, b.lane))
            if b.speed_mps < STOPPED_MPS:
                since = a.stopped_since.setdefault(b.vehicle_id, t)
                rear = d + p.car_length_m  # a queue ends at the rear of its last car
                if rear > a.cur_obs_m:
                    a.cur_obs_m, a.cur_obs_t = rear, since
                a.max_obs_m = max(a.max_obs_m, rear)
            else:
                a.stopped_since.pop(b.vehicle_id, None)
        for a in self._a.values():
            if a.plan is not None and a.cycle is not None:
                # Keep the probe corrections current: the model tail now vs what probes show
                # (per lane for the cycle model, the busiest lane for the standing queue now).
                n0 = a.q0_m / p.jam_spacing_m
                model = self._model_tail_now(a, n0)
                a.n0_corr = self._probe_correction(a, model, model) / p.jam_spacing_m
                # the standing queue: only the cars behind the discharge wave stand to be seen
                a.standing_m = standing = self._standing_now(a, n0)
                a.now_corr_m = self._probe_correction(a, standing,
                                                      max(standing - self._wave_m(a), 0.0),
                                                      prior=p.counted_prior)

    def _approach_start(self, iid: str) -> float:
        """Where the probe range of an approach begins (past the upstream stop line, at most
        ``approach_m`` back, not before the route's start)."""
        p = self.p
        return max(self._prev_stop[iid] + 10.0, self._a[iid].stop_m - p.approach_m,
                   p.route_start_m)

    def penetration_estimate(self, iid: str) -> float:
        """Connected share seen at the advance loop: probes crossing it / loop counts."""
        a = self._a[iid]
        if a.det_cross < 20.0:
            return 0.0
        return min(a.cv_cross / a.det_cross, 1.0)

    def advance_m(self, iid: str) -> float:
        """How far before the stop bar of ``iid`` its advance loop lies (m)."""
        return self._advance_m(self._a[iid])

    @staticmethod
    def _advance_m(a: _Approach) -> float:
        """How far before the stop bar the approach's advance loop lies."""
        return (a.stop_m - a.adv_x) if a.adv_x is not None else ADVANCE_M

    def _wave_m(self, a: _Approach) -> float:
        """How far back from the stop bar the current cycle's discharge has come (0 in red)."""
        p = self.p
        _, t_g, _ = a.plan.cycle_times(a.cycle)
        return max(p.wave_mps * (a.last_t - t_g - p.wave_start_s), 0.0)

    def _standing_now(self, a: _Approach, n0: float) -> float:
        """Standing queue now (m) in the busiest lane: the carried-over queue plus the cars each
        advance loop counted since red start that have had time to reach the tail and stop
        (the last few seconds' are still rolling towards it). It stands until the discharge
        wave (measured speed and start-up delay) reaches it or anything seen this cycle
        farther back (a probe standing there, a loop held occupied in red)."""
        p = self.p
        adv = self._advance_m(a)
        _, t_g, _ = a.plan.cycle_times(a.cycle)
        green = a.last_t >= t_g
        lanes: dict = {}
        for _ in range(2 if green else 1):  # the lag depends on where the tail is
            tail = n0 + max(lanes.values(), default=0.0)
            lag = (max(adv - tail * p.jam_spacing_m, 0.0) / p.approach_mps
                   + p.stop_lag_s) if green else -1.0
            lanes = {}
            for tc, did, c in a.arr_log:
                if tc <= a.last_t - lag:
                    lanes[did] = lanes.get(did, 0.0) + c
        tail = max((n0 + max(lanes.values(), default=0.0)) * p.jam_spacing_m, a.max_obs_m,
                   a.adv_bound_m)
        wave = self._wave_m(a)
        return 0.0 if 0.0 < wave >= tail else tail

    def _model_tail_now(self, a: _Approach, n0: float) -> float:
        """Stopped queue length now by the model: arrivals since red start stack up until the
        discharge wave reaches the tail, then nothing is standing any more."""
        tail = (n0 + a.arr_since_red) * self.p.jam_spacing_m
        return 0.0 if 0.0 < self._wave_m(a) >= tail else tail

    def _probe_correction(self, a: _Approach, model: float, unseen_m: float,
                          prior: float | None = None) -> float:
        """Metres to add to (or remove from) the model's tail now, ``model``, so that it agrees
        with the probes, weighted by how many probes there are (p_hat). ``unseen_m``: the part
        of ``model`` that would stand as cars a stopped probe could show. ``prior``: none, the
        model's tail is scaled by the chance that no probe is among those cars (the cycle
        model's correction); given, the belief that the tail stands, and a probe-less tail is
        kept or dropped by which is likelier (the median, since the errors count in metres)."""
        p = self.p
        ph = self.penetration_estimate(a.iid)
        if a.cur_obs_m > 0.0:
            # Behind the last stopped probe stand the unconnected cars that arrived since it
            # stopped: Poisson arrivals thinned by p, so, given none of them is connected, on
            # average (1 - p) q_a (t - t_stop) of them; at most the (1 - p) / p of a long queue.
            waited = max(a.last_t - a.cur_obs_t, 0.0) if a.last_t is not None else 0.0
            behind = min((1.0 - ph) * (a.q_lane_vps or 0.0) * waited, (1.0 - ph) / max(ph, 0.05))
            seen = a.cur_obs_m + min(p.jam_spacing_m * behind, p.approach_m)
            if model > seen:
                # The model puts k cars behind the farthest stopped probe: with none of them
                # connected, which is as likely as (1 - p)^k. So the model's excess over what
                # the probes show counts with that weight (it used to count with 1 - p: at 25 %
                # a carried-over queue the model over-counted by 60 m stayed 45 m too long).
                k = (model - a.cur_obs_m) / p.jam_spacing_m
                target = seen + (model - seen) * (1.0 - ph) ** k
            else:
                target = max(a.cur_obs_m, (1.0 - ph) * model + ph * seen)
                target = max(a.cur_obs_m, min(target, seen)) if model < a.cur_obs_m else target
        else:
            # No stopped probe: with many probes that is evidence of no queue.
            x = (1.0 - ph) ** max(unseen_m / p.jam_spacing_m, 0.0)  # P(no probe | queue)
            if prior is None:
                target = model * x
            else:
                target = model if prior * x >= 1.0 - prior else 0.0  # P(queue | none) >= 0.5
        return target - model if model > 0.0 or target > 0.0 else 0.0

    def current_queue_m(self, iid: str) -> float:
        """Estimated standing queue now (m from the stop bar), probe-corrected."""
        a = self._a[iid]
        if a.plan is None or a.cycle is None or a.last_t is None:
            return 0.0
        return max(a.standing_m + a.now_corr_m, 0.0)  # both as of the last update

    def _roll(self, a: _Approach, n: int) -> None:
        """Close cycle ``a.cycle`` and open ``n`` with the carried-over queue."""
        L, t_end = self._lmax(a, a.cycle, a.q0_m, True)
        _, _, t_ge = a.plan.cycle_times(a.cycle)
        left_veh_lane = max(0.0, t_end - t_ge) * self.p.q_sat_vps
        a.q0_m = left_veh_lane * self.p.jam_spacing_m
        a.cycle = n
        a.arr_since_red = 0.0
        a.arr_log = []
        a.n0_corr = 0.0
        a.now_corr_m = 0.0
        a.max_obs_m = 0.0
        a.adv_bound_m = 0.0
        a.adv_runs = {}
        a.last_x = {k: v for k, v in a.last_x.items() if v < a.stop_m}
        a.stopped_since = {k: v for k, v in a.stopped_since.items() if k in a.last_x}

    # -- model -------------------------------------------------------------------------------
    def _lmax(self, a: _Approach, n: int, q0_m: float, observed: bool,
              until_s: float | None = None) -> tuple[float, float]:
        """Maximum (stopped) queue of cycle n and the time its last car passes the stop bar.

        Horizontal shockwave construction with a measured arrival profile: the tail is
        ``(N0 + A(t)) * spacing`` (A: cumulative arrivals per lane since red start, measured up
        to now and from the cyclic profile beyond), the measured discharge wave
        ``wave_mps (t - t_g - wave_start_s)``; where
        they meet is the maximum queue. A stopped probe farther back than the model's tail
        raises N0 (the residual was under-counted).

        ``until_s``: also the queue of the cars that cross the advance loop no later than
        ``until_s`` (the cars ahead of a car that crosses it then), by the same construction:
        they join it until the wave meets its tail (``self._ahead``, like ``self._green``)."""
        p = self.p
        plan = a.plan
        C = int(round(plan.cycle_s))
        t_r, t_g, t_ge = plan.cycle_times(n)
        span = int(math.ceil(t_ge - t_r + 0.5 * plan.cycle_s))
        ts = t_r + np.arange(1, span + 1, dtype=float)
        bins = np.floor((ts - plan.offset_s) % plan.cycle_s).astype(int) % C
        arr = a.profile[bins].copy() if a.profile is not None else np.zeros(span)
        n0 = q0_m / p.jam_spacing_m
        now = a.last_t if a.last_t is not None else t_r
        if observed and a.cycle == n and now > t_r:
            k = min(int(now - t_r), span)
            arr[:k] = 0.0
            arr[0] = a.arr_since_red  # measured arrivals so far this cycle, per lane
            n0 += a.n0_corr
            obs = max(a.max_obs_m, a.adv_bound_m)
            model_tail = (n0 + a.arr_since_red) * p.jam_spacing_m
            if obs > model_tail:
                n0 += (obs - model_tail) / p.jam_spacing_m
        tail = (n0 + np.cumsum(arr)) * p.jam_spacing_m
        wave = p.wave_mps * np.maximum(ts - t_g - p.wave_start_s, 0.0)
        met = np.nonzero((ts > t_g) & (wave >= tail))[0]
        L = float(tail[met[0]]) if met.size else float(tail[-1])
        L = min(max(L, 0.0), p.approach_m)
        t_end = self._clear_s(t_g, L)
        Lg = min(self._green_queue(a, n0, arr, ts, t_g, now, observed and a.cycle == n), L)
        self._green = (Lg, self._clear_s(t_g, Lg))
        if until_s is not None:
            # a car counted at the loop joins the tail the measured lag later (loop to tail:
            # ``stop_lag_s + (adv - L) / approach_mps``, as in the green-start forecast)
            lag = p.stop_lag_s + max(self._advance_m(a) - Lg, 0.0) / p.approach_mps
            tail_a = (n0 + np.cumsum(np.where(ts <= until_s, arr, 0.0))) * p.jam_spacing_m
            tail_a = np.interp(ts - lag, ts, tail_a, left=n0 * p.jam_spacing_m)
            met_a = np.nonzero((ts > t_g) & (wave >= tail_a))[0]
            La = min(max(float(tail_a[met_a[0]] if met_a.size else tail_a[-1]), Lg), L)
            self._ahead = (La, self._clear_s(t_g, La))
        return L, t_end

    def _clear_s(self, t_g: float, L: float) -> float:
        """When the last car of a queue ``L`` m long at green start ``t_g`` passes the stop bar:
        after the lost time, at saturation flow."""
        p = self.p
        return t_g + ((p.lost_time_s + (L / p.jam_spacing_m) / p.q_sat_vps) if L > 0.5 else 0.0)

    def _green_queue(self, a: _Approach, n0: float, arr: np.ndarray, ts: np.ndarray, t_g: float,
                     now: float, observed: bool) -> float:
        """Standing queue at green start (m): the cars a car arriving in this green waits for.

        The model: a car counted at the advance loop stands in the queue only after it has
        driven to the tail and stopped, so arrivals later than ``t_g`` minus that lag (loop to
        tail, ``stop_lag_s + (adv - L) / approach_mps``) are still rolling at green start
        (counting them biased the forecast high). In the current cycle the probes add a count:
        per lane, the connected cars standing or reaching the lane's tail before that, scaled
        up by the estimated penetration p, in the busiest lane (a queue is as long as its
        longest lane, which the per-lane mean of the model misses), plus the model's arrivals
        beyond the probes' reach; the two are blended by p, so the forecast sharpens as more
        cars are connected (at 100 % it counts the cars)."""
        p = self.p
        adv = self._advance_m(a)
        Lg = 0.0
        for _ in range(2):  # the lag depends on where the tail is
            t_cut = t_g - max(adv - Lg, 0.0) / p.approach_mps - p.stop_lag_s
            Lg = max((n0 + float(np.sum(arr[ts <= t_cut]))) * p.jam_spacing_m, 0.0)
        if not observed:
            return Lg
        ph = self.penetration_estimate(a.iid)
        if ph <= 0.0:
            return Lg
        t_cut = t_g - max(adv - Lg, 0.0) / p.approach_mps - p.stop_lag_s
        lo = self._approach_start(a.iid)
        # the probes see the cars that reach the stop line zone until t_cov; the model's
        # arrivals (per lane, at the loop) beyond that
        t_cov = max(min(t_cut, now + max(a.stop_m - adv - lo, 0.0) / p.free_speed_mps), now)
        beyond = float(np.sum(arr[(ts > t_cov) & (ts <= t_cut)]))
        lanes: dict = {}
        for x, v, ln in a.probes:
            lanes.setdefault(ln, []).append((x, v))
        worst = 0.0
        for cars in lanes.values():
            cars.sort(key=lambda c: -c[0])
            k = 0
            for x, v in cars:  # front to back: the tail each one joins is k cars long
                d = a.stop_m - x - k * p.jam_spacing_m / max(ph, 0.05)
                if v < STOPPED_MPS or d <= 0.0 or now + d / max(v, 3.0) <= t_cov:
                    k += 1
            worst = max(worst, k / max(ph, 0.05))
        probe_m = (worst + beyond) * p.jam_spacing_m
        return ph * probe_m + (1.0 - ph) * Lg

    def predict(self, iid: str, n: int, *, kind: str = "green",
                until_s: float | None = None) -> QueueEstimate:
        """Queue of cycle ``n`` of ``iid``: ``kind="green"`` the standing queue at green start
        and the time its last car passes the stop bar (what green windows need); ``"max"`` the
        cycle's maximum queue and its discharge end; ``"ahead"`` the queue of the cars that
        cross the advance loop no later than ``until_s`` (when a car that crosses it then can
        pass the stop line: the standing queue at green start and the platoon that joins it
        before the discharge wave reaches its tail; at least the green-start queue). Cycles
        after the current one propagate the carried-over queue with the arrival profile."""
        a = self._a[iid]
        if a.plan is None or a.cycle is None:
            return QueueEstimate(intersection_id=iid, t_s=a.last_t or 0.0, queue_length_m=0.0,
                                 discharge_end_s=float("nan"), valid=False)
        if n < a.cycle:
            n = a.cycle
        ahead = until_s if kind == "ahead" else None
        L, t_end = self._lmax(a, a.cycle, a.q0_m, True, ahead if n == a.cycle else None)
        green = self._green
        q0 = a.q0_m
        for m in range(a.cycle + 1, n + 1):
            _, _, t_ge = a.plan.cycle_times(m - 1)
            q0 = max(0.0, t_end - t_ge) * self.p.q_sat_vps * self.p.jam_spacing_m
            L, t_end = self._lmax(a, m, q0, False, ahead if m == n else None)
            green = self._green
        if kind == "green":
            L, t_end = green
        elif kind == "ahead":
            L, t_end = self._ahead if ahead is not None else green
        return QueueEstimate(intersection_id=iid, t_s=a.last_t or 0.0, queue_length_m=L,
                             discharge_end_s=t_end, valid=a.q_lane_vps is not None)

    def predict_std_m(self, iid: str, n: int, queue_m: float | None = None) -> float:
        """Uncertainty (one standard deviation, m) of ``predict(iid, n)``'s standing queue at
        green start: the unconnected cars among its N cars are counted by the model, not seen,
        so roughly sqrt((1 - p) (N + 1)) cars, and a forecast for a later cycle carries the
        carried-over queue's error on: times sqrt(1 + cycles ahead). ``queue_m``: the forecast
        if already known. (Against SUMO's truth the green-start error at 30 % is about 17 m.)"""
        a = self._a[iid]
        if a.plan is None or a.cycle is None:
            return 0.0
        if queue_m is None:
            queue_m = self.predict(iid, n).queue_length_m
        ph = self.penetration_estimate(iid)
        ahead = max(n - a.cycle, 0)
        cars = max(queue_m, 0.0) / self.p.jam_spacing_m
        return self.p.jam_spacing_m * math.sqrt((1.0 - ph) * (cars + 1.0) * (1.0 + ahead))

    def estimate(self, iid: str, t_s: float) -> QueueEstimate:
        a = self._a[iid]
        if a.plan is None:
            return self.predict(iid, 0)
        return self.predict(iid, a.plan.cycle_index(t_s))

    def current_cycle(self, iid: str) -> int | None:
        return self._a[iid].cycle

