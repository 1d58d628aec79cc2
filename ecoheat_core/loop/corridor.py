"""The corridor in the loop: SUMO traffic + the ego in SUMO + the simulated Prius, tick by tick.

``CorridorSource`` is the sim source of ``--scenario corridor``. It runs the SUMO corridor
(``ecoheat_core.traffic.sumo_sim.CorridorSim``, libsumo) with its seeded rush-hour background
traffic; the ego car lives in SUMO, so SUMO's car following and signal logic keep it behind queued
cars and at reds, ; it departs from rest (``CorridorTraffic.depart_speed``)
at the start of the corridor. The coupling, per 10 Hz tick ``t`` (trip clock,
``t = 0`` at the ego's scheduled departure ``depart_s`` in SUMO time):

- SUMO runs at its calibrated 0.5 s step (the traffic was calibrated at 0.5 s; Krauss dawdling
  depends on the step length). In ``apply`` after the stack's step at a tick on the 0.5 s grid,
  SUMO steps to ``t + 0.5``.
- One pipeline for both arms (issue 26): *the plant leads, SUMO's ego is its shadow*. The person
  at the wheel is the ``DriverModel`` with the ``ADVICE`` preset (fitted to the paper's tracking
  table), speed only (the intended speed is re-decided from the car's own state all the time, so
  it carries no position to catch up with), applied once and in the same place in both arms.
  The arms differ only in the *brain* that sets the intended speed:

  * ``driving="eco"``: the EAD planner's advice in force (the stack's preview).
  * ``driving="normal"``: a human car-following model in the same traffic. The ego in SUMO is a
    car of that model (``RunParams.human_model``: Wiedemann 74 by default, at SUMO's defaults);
    after each SUMO step its model's own choice of speed for the situation the shadow is in
    (``getSpeedWithoutTraCI``: the leader, the signal, the limit times the speed factor SUMO drew
    for that driver) is the human's intention. The person then drives the plant towards it.

  At each SUMO step the shadow is commanded to the plant's predicted speed at ``t + 0.5`` plus a
  position term (``SHADOW_GAIN_PER_S`` on the predicted gap), so that the background traffic
  reacts to the car where the plant is. SUMO's car following and signal logic still hold the
  shadow behind the car ahead and at a red; a guard (``_guard``) brakes the plant so that it stays
  at most ``GUARD_MARGIN_M`` ahead of its shadow (the driver's foot goes to the brake,
  ``DriverModel.brake_to``).

  The shadow is the same car in both arms: a car of the human model (one person drives both
  arms: advised or not, that person brakes for the car ahead and at a red as the human model
  does, which is what the guard on the shadow enforces), allowed to accelerate and brake as the
  plant does (``SHADOW_SPEED_MODE``), its speed factor raised so that it can follow the plant a
  little over the limit; the human's own speed factor (SUMO's draw) caps the human brain.

  A recorded intention (``RunParams.profile_t_s`` / ``profile_v_mps`` on a corridor trip)
  replaces the brain: the A/A check records each arm's intended speed (the advice in force, or
  the human's intention) and drives it again, open loop, through the same pipeline; it must
  reproduce the live arm's E_eq within 1 %.

  ``stats()`` reports the plant - SUMO position drift and the tracking error (plant speed minus
  the driver's reference: the advice in force for eco, SUMO's ego for normal).
- V2I, as the car receives it: at every whole second of SUMO time the ``V2IFrame`` (SPaT of the
  ego's movement, BSMs of the connected share, loop detector events of the last second), moved to
  the trip clock; it is delivered at the tick of its own time stamp. Between frames the tick
  carries the last SPaT only (same ``t_s``, so the planner's ``observe`` does not count it again,
  and the tablet's countdowns age correctly).

One libsumo simulation per process: SUMO starts at the first ``read`` (not in the constructor,
so a probe source costs nothing) and is closed by ``close``; a second source cannot start while
one holds SUMO. A SUMO error ends the run (the source closes SUMO and raises ``CorridorSimError``
with the SUMO time and the error, which the runtime shows as ``state="failed"``).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np

from ecoheat_core.loop.contracts import GroundTruth
from ecoheat_core.loop.params import RunParams, SourceUnavailable
from ecoheat_core.loop.sources import SimSource
from ecoheat_core.planner.ead import EadParams, EadPlanner
from ecoheat_core.preview import FALLBACK_PREVIEW_S
from ecoheat_core.traffic.corridor import HUMAN_MODELS, planner_intersections
from ecoheat_core.traffic.sumo_sim import EGO_ID, CorridorSim
from ecoheat_core.types import SignalPlan, SpeedPreview, TickInput, TickOutput, V2IFrame
from ecoheat_core.vehicle.driver import ADVICE, DriverModel

SUMO_STEP_S = 0.5  # the step the corridor's traffic was calibrated at
DEFAULT_PENETRATION = RunParams.penetration  # connected share of background traffic
MAX_TRIP_S = 900.0  # give up after this (the ego would be stuck)
SHADOW_GAIN_PER_S = 2.0  # eco: the shadow's command closes half the predicted gap per step
SHADOW_SPEED_FACTOR = 1.3  # eco: the shadow may follow a plant that drives a little over the limit
SHADOW_SPEED_MODE = 0b11001  # TraCI speed mode: bits 0, 3, 4 (not the type's accel/decel limits)
GUARD_MARGIN_M = 1.0  # eco: the plant never gets farther than this ahead of its shadow
GUARD_TIME_S = 1.2  # guard: gap -> allowed speed over SUMO's ego (critically damped with ...)
GUARD_REACT_S = 0.3  # ... this response: GUARD_TIME_S = 4 GUARD_REACT_S)
GUARD_DECEL_MAX_MPS2 = 6.0  # the hardest braking the guard asks for (SUMO's ego: 4.5)
EXTRAPOLATE_MAX_S = 2.0  # the SUMO ego's last acceleration is extrapolated this far at most
ARRIVAL_GRACE_S = 10.0  # after SUMO's ego left the network, the plant may drive on this long


WARMUP_S = 360.0  # three cycles of background traffic before the ego departs
STOP_BELOW_MPS = 0.5  # a stop: speed falls below this ...
REARM_ABOVE_MPS = 3.0  # ... after having been above this

_SUMO_LOCK = threading.Lock()  # libsumo is one simulation per process


def human_preview(t_s: float, v_now_mps: float, v_model_mps: float, v_cap_mps: float) -> SpeedPreview:
    """The human brain's decision as the person sees it: the speed its car-following model
    chose for the next SUMO step, and the acceleration that choice means, held for
    ``EXTRAPOLATE_MAX_S`` (a car-following model decides an acceleration: a person presses the
    pedal for it, and does not merely chase the next step's speed), within 0 and the driver's
    desired speed."""
    v1 = min(max(v_model_mps, 0.0), v_cap_mps)
    a = (v1 - max(v_now_mps, 0.0)) / SUMO_STEP_S
    v2 = min(max(v1 + a * EXTRAPOLATE_MAX_S, 0.0), v_cap_mps)
    return SpeedPreview(t0_s=float(t_s), dt_s=EXTRAPOLATE_MAX_S, v_mps=(v1, v2), strategy="none")


BRAIN_PROFILE = "previews"  # a recorded brain's label prefix (RunParams.profile)


def encode_brain(record: list) -> dict:
    """A live brain's decisions as run parameters (``profile``, ``profile_t_s``,
    ``profile_v_mps``), for the A/A check: every preview it gave when it came in force, each as
    its in-force time repeated over ``[t0, dt, v...]``."""
    ts, vs = [], []
    for t, pv in record:
        vals = (float(pv.t0_s), float(pv.dt_s), *map(float, pv.v_mps))
        ts += [round(float(t), 6)] * len(vals)
        vs += vals
    return {"profile": BRAIN_PROFILE, "profile_t_s": ts, "profile_v_mps": vs}


def decode_brain(params: RunParams):
    """The recorded brain a corridor trip's parameters carry (``encode_brain``), checked:
    (in-force times, previews)."""
    ts, vs = params.profile_t_s, params.profile_v_mps
    form = (params.profile or "").split(":")[0]
    if ts is None or vs is None or len(ts) != len(vs) or len(ts) < 3 or form != BRAIN_PROFILE:
        raise SourceUnavailable(f"corridor: a recorded brain needs profile '{BRAIN_PROFILE}' and "
                                "profile_t_s, profile_v_mps of one length (>= 3)")
    t, v = np.asarray(ts, float), np.asarray(vs, float)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise SourceUnavailable("corridor: a recorded brain's values must be finite")
    if np.any(np.diff(t) < 0):
        raise SourceUnavailable("corridor: recorded previews must come in force in order")
    starts = np.r_[0, np.nonzero(np.diff(t))[0] + 1]
    t_force, previews = [], []
    for a, b in zip(starts, np.r_[starts[1:], t.size]):
        if b - a < 3 or not v[a + 1] > 0 or np.any(v[a + 2:b] < 0):
            raise SourceUnavailable("corridor: a recorded preview needs t0, dt > 0 and speeds >= 0")
        t_force.append(float(t[a]))
        previews.append(SpeedPreview(t0_s=float(v[a]), dt_s=float(v[a + 1]),
                                     v_mps=tuple(float(x) for x in v[a + 2:b])))
    return np.asarray(t_force), previews


def count_stops(v_mps) -> int:
    """Stops of a speed trace (hysteresis: below 0.5 m/s after having been above 3 m/s); a trip
    that starts from rest does not count its standstill before the launch."""
    stops, armed = 0, False
    for v in v_mps:
        if armed and v < STOP_BELOW_MPS:
            stops, armed = stops + 1, False
        elif v > REARM_ABOVE_MPS:
            armed = True
    return stops


def ego_depart_s(seed: int, cycle_s: float) -> float:
    """Seeded departure after the warm-up, uniform over one cycle (trips meet all phases)."""
    return WARMUP_S + float(np.random.default_rng(seed + 104729).uniform(0.0, cycle_s))


class CorridorSimError(RuntimeError):
    """SUMO failed during a run (the message has the SUMO time and SUMO's error)."""


@dataclass(frozen=True, kw_only=True)
class CorridorTraffic:
    """What the corridor source needs: the corridor, its built network, the seed, the ego's
    departure in SUMO time (whole seconds: the trip clock's zero) and the connected share."""

    corridor: object
    files: object
    seed: int
    depart_s: float
    penetration: float = DEFAULT_PENETRATION
    depart_speed: str = "0"  # SUMO departSpeed of the ego: "0" from rest (the driver starts the
    #                           trip), "max" rolling in at the limit


def trip_depart_s(seed: int, cycle_s: float) -> float:
    """The ego's departure in SUMO time: the seeded departure after the warm-up, cut to a
    whole second so that the 1 Hz V2I frames and the 1 Hz plans fall on the same ticks."""
    return float(math.floor(ego_depart_s(seed, cycle_s)))


def shift_plan(plan: SignalPlan, t0_s: float) -> SignalPlan:
    """``plan`` on a clock whose zero is SUMO time ``t0_s``."""
    return dataclasses.replace(plan, offset_s=(plan.offset_s - t0_s) % plan.cycle_s)


def trip_intersections(traffic: CorridorTraffic) -> tuple:
    """The MAP data of the corridor (stop lines, published plans) on the trip clock."""
    return tuple(dataclasses.replace(i, plan=shift_plan(i.plan, traffic.depart_s))
                 for i in planner_intersections(traffic.corridor, traffic.files))


def make_planner(traffic: CorridorTraffic, *, eco_speed_mps: float | None = None):
    """The queue-aware EAD planner of the corridor, on the trip clock; ``eco_speed_mps``: its
    cruise-speed preference (``RunParams.eco_cruise_mps``; ``None``: the planner's default)."""
    params = None if eco_speed_mps is None else EadParams(eco_speed_mps=float(eco_speed_mps))
    return EadPlanner.for_corridor(traffic.corridor, trip_intersections(traffic), params=params)


class HeldSpeedPlanner:
    """No advice (driving ``baseline``): the preview is the current speed held, strategy
    ``none``; the human car-following model is the brain (``CorridorSource``)."""

    def plan(self, t_s: float, position_m: float, speed_mps: float, v2i) -> SpeedPreview:
        v = max(float(speed_mps), 0.0) if math.isfinite(speed_mps) else 0.0
        return SpeedPreview(t0_s=float(t_s), dt_s=1.0, v_mps=(v,) * (int(FALLBACK_PREVIEW_S) + 1),
                            strategy="none")


def shift_frame(frame: V2IFrame, t0_s: float, plans: dict) -> V2IFrame:
    """A V2I frame from SUMO time to the trip clock (``t - t0_s``); SPaT carries the trip-clock
    plan of its intersection (``plans``: id -> SignalPlan)."""
    rep = dataclasses.replace
    return V2IFrame(
        t_s=frame.t_s - t0_s,
        spat=tuple(rep(s, t_s=s.t_s - t0_s, plan=plans.get(s.intersection_id, s.plan))
                   for s in frame.spat),
        bsms=tuple(rep(b, t_s=b.t_s - t0_s) for b in frame.bsms),
        detectors=tuple(rep(d, t_s=d.t_s - t0_s) for d in frame.detectors))


class CorridorSource(SimSource):
    """Sim source of the corridor with SUMO in the loop (see the module docstring).

    ``params.driving``: ``"eco"`` (the SUMO ego is commanded to the advice in force) or
    ``"normal"`` (a human car-following model). The plant, driver model and HVAC in force are
    ``SimSource``'s; ``truth()`` adds SUMO's true queues."""

    def __init__(self, params: RunParams, traffic: CorridorTraffic, *, dt_s: float,
                 max_trip_s: float = MAX_TRIP_S, vehicle_params=None,
                 record_trace: bool = False) -> None:
        super().__init__(params, dt_s=dt_s, end_s=max_trip_s,
                         end_position_m=float(traffic.corridor.length_m),
                         vehicle_params=vehicle_params, record_trace=record_trace)
        if params.driving not in ("eco", "normal"):
            raise SourceUnavailable(f"corridor: unknown driving {params.driving!r}")
        try:
            # lazy: libsumo (SUMO's native library: loaded only for a corridor run)
            import libsumo  # noqa: F401
        except ImportError as exc:
            raise SourceUnavailable(f"scenario 'corridor' needs libsumo: {exc}") from None

        if params.human_model not in HUMAN_MODELS:
            raise SourceUnavailable(f"corridor: unknown human model {params.human_model!r} "
                                    f"(known: {', '.join(HUMAN_MODELS)})")
        self.eco = params.driving == "eco"
        # a brain's recorded decisions (the A/A check): ("previews", [SpeedPreview in force
        # from t]) or ("intention", (t, v) arrays); None: the arm's own brain, live
        self._carried = decode_brain(params) if params.profile_t_s is not None or \
            params.profile_v_mps is not None else None
        self.human_live = not self.eco and self._carried is None  # SUMO's model decides live
        self.brain_record: list = []  # the live brain's decisions, as decode_brain reads them
        self._now_s = 0.0  # the time of the driver's current decision (a recorded brain's clock)
        # one person in both arms: following an intended speed that is re-decided from the car's
        # own state all the time (speed only: no position of a line to keep)
        self.driver = DriverModel(seed=params.seed, params=dataclasses.replace(
            ADVICE, position_gain_per_s=0.0))
        self._human_preview: SpeedPreview | None = None  # the human brain's latest decision
        self.brain_speed_factor: float | None = None  # the human model's drawn speed factor
        self.traffic = traffic
        self.t0_s = float(traffic.depart_s)
        self._plans = {i.id: i.plan for i in trip_intersections(traffic)}
        self.sim = None
        self._locked = False
        self._frames: dict[float, V2IFrame] = {}  # trip-clock time -> frame to deliver then
        self._last_frame: V2IFrame | None = None
        self._ego: list[tuple[float, float, float]] = []  # (t trip clock, x_m, v_mps) from SUMO
        self._on_road = False  # the plant took the SUMO ego's state at its departure
        self.arrived = False  # the SUMO ego reached the end of its route
        self.arrived_t_s: float | None = None  # trip clock
        self.frames_delivered = 0
        self.max_drift_m = 0.0
        self.drift_m: list[float] = []  # plant - SUMO position at each SUMO step (m)
        self._queues = None  # sumo_sim.TruthLog once SUMO started
        self._accel = 0.0  # the pedal applied over the last plant step
        self._shadow_set = False
        self.guard_s = 0.0  # time the guard braked the plant (s)
        self._err = [0, 0.0, 0.0, 0.0]  # tracking error vs the driver's reference: n, sum, |.|, ^2

    # -- SUMO lifecycle -------------------------------------------------------------------------
    def _start(self) -> None:
        if not _SUMO_LOCK.acquire(blocking=False):
            raise CorridorSimError("another SUMO simulation is running in this process "
                                   "(libsumo runs one at a time): stop it first")
        self._locked = True
        tr = self.traffic
        self.sim = CorridorSim(tr.corridor, seed=tr.seed, end_s=self.t0_s + (self.end_s or 0.0)
                               + 10.0, step_s=SUMO_STEP_S, penetration=tr.penetration,
                               ego=self.params.human_model, ego_depart_s=self.t0_s,
                               files=tr.files)
        self.sim.start()
        self._queues = self.sim.truth  # SUMO's ground-truth queues (evaluation only), kept after close
        if tr.depart_speed != "max":  # CorridorSim adds the ego rolling: re-add it as asked
            # lazy: libsumo (SUMO's native library: loaded only for a corridor run)
            import libsumo

            vt = libsumo.vehicle.getTypeID(EGO_ID)
            libsumo.vehicle.remove(EGO_ID)
            libsumo.vehicle.add(EGO_ID, "ego_route", typeID=vt, depart=f"{self.t0_s:.1f}",
                                departLane="best", departSpeed=tr.depart_speed, departPos="0")
        # warm-up: background traffic only; the loop counts of the warm-up are dropped (the car
        # listens from its departure on), so the first frame holds one second of counts
        while self.sim.t_s < self.t0_s - 1.0 - 1e-9:
            self.sim.step()
        self.sim.v2i_frame()
        while self.sim.t_s < self.t0_s - 1e-9:
            self.sim.step()
        self._after_step()

    def _sumo(self, what: str, fn, *args):
        """Call into SUMO; an error closes SUMO and ends the run with a clear message."""
        try:
            return fn(*args)
        except CorridorSimError:
            self._close_sumo(quiet=True)
            raise
        except Exception as exc:
            t = None
            try:
                t = self.sim.t_s if self.sim is not None else None
            except Exception:
                pass
            self._close_sumo(quiet=True)
            when = f" at SUMO t={t:.1f} s" if t is not None else ""
            raise CorridorSimError(f"SUMO failed {what}{when}: {type(exc).__name__}: {exc}") \
                from None

    def _after_step(self) -> None:
        sim = self.sim
        t = sim.t_s - self.t0_s
        st = sim.ego_state()
        if st is not None:
            self._ego.append((t, st[0], st[1]))
            del self._ego[:-3]
        if st is not None and not self._shadow_set:
            # lazy: libsumo (SUMO's native library: loaded only for a corridor run)
            import libsumo

            self.brain_speed_factor = sim.ego_speed_factor()  # the human's, drawn by SUMO
            # the shadow may follow a plant driving a little over the limit, and may accelerate
            # and brake as the plant does: safe speed, right of way and the red kept
            libsumo.vehicle.setSpeedFactor(EGO_ID, SHADOW_SPEED_FACTOR)
            libsumo.vehicle.setSpeedMode(EGO_ID, SHADOW_SPEED_MODE)
            self._shadow_set = True
        elif st is not None and self.human_live:
            v_cap = float(self.traffic.corridor.speed_limit_mps) * self.brain_speed_factor
            v_model = sim.ego_model_speed(v_cap)
            if v_model is not None and math.isfinite(v_model):
                self._human_preview = human_preview(t, st[1], v_model, v_cap)
        if sim.ego_arrived_s is not None and self.arrived_t_s is None:
            self.arrived, self.arrived_t_s = True, t
        if abs(sim.t_s - round(sim.t_s)) < 1e-6:
            self._frames[round(t, 6)] = shift_frame(sim.v2i_frame(), self.t0_s, self._plans)

    def _close_sumo(self, quiet: bool = False) -> None:
        sim, self.sim = self.sim, None
        try:
            if sim is not None:
                sim.close()
        except Exception:
            if not quiet:  # after a SUMO error, closing may fail too: the first error counts
                raise
        finally:
            if self._locked:
                self._locked = False
                _SUMO_LOCK.release()

    # -- the plant's target: the SUMO car's motion ------------------------------------------------
    def _ego_speed_at(self, t: float) -> float:
        """SUMO ego speed at trip time ``t``: linear between SUMO steps, the last acceleration
        extrapolated (at most EXTRAPOLATE_MAX_S) beyond the last one."""
        e = self._ego
        if not e:
            return 0.0
        if len(e) >= 2:
            for (ta, _, va), (tb, _, vb) in zip(e[:-1], e[1:]):
                if ta <= t <= tb:
                    return va + (vb - va) * (t - ta) / (tb - ta)
            (ta, _, va), (tb, _, vb) = e[-2], e[-1]
            if t > tb:
                a = (vb - va) / (tb - ta)
                return max(vb + a * min(t - tb, EXTRAPOLATE_MAX_S), 0.0)
            return e[0][2]
        return e[-1][2]

    def _brain_preview(self, last: TickOutput) -> SpeedPreview | None:
        """The brain's preview in force: the planner's advice (eco), the human model's short
        preview (normal, ``human_preview``), or a recorded one (the A/A: the last to have come
        in force by now)."""
        if self._carried is not None:
            t_force, previews = self._carried
            i = int(np.searchsorted(t_force, self._now_s + 1e-6, side="right")) - 1
            return previews[i] if i >= 0 else None
        return last.preview if self.eco else self._human_preview

    def _ego_position_at(self, t: float) -> float:
        e = self._ego
        if len(e) >= 2:
            (ta, xa, va), (tb, xb, vb) = e[-2], e[-1]
            if ta <= t <= tb:  # ballistic step: the position is the integral of linear speed
                f = (t - ta) / (tb - ta)
                return xa + (t - ta) * (va + 0.5 * f * (vb - va))
        t_last, x_last, v_last = e[-1]
        return x_last + v_last * (t - t_last)

    def _guard(self, t: float) -> float:
        """The hardest the plant may accelerate at ``t`` so as not to pass SUMO's ego by more
        than ``GUARD_MARGIN_M`` (+inf if SUMO's ego is gone): the allowed speed is the ego's
        plus the gap over ``GUARD_TIME_S``, reached in ``GUARD_REACT_S``."""
        if not self._ego or self.arrived_t_s is not None:
            return math.inf
        gap = self._ego_position_at(t) + GUARD_MARGIN_M - self.plant.position_m
        v_allow = self._ego_speed_at(t + self.dt_s) + gap / GUARD_TIME_S
        return max((v_allow - self.plant.v_mps) / GUARD_REACT_S, -GUARD_DECEL_MAX_MPS2)

    def _drive(self, t: float, last: TickOutput):
        """The driver's pedal over the plant step from ``t``, and its reference speed."""
        self._now_s = t
        pv = self._brain_preview(last)
        if pv is None:  # no decision yet (the human's first comes after SUMO's first step)
            v_hold = self.plant.v_mps
            pv = SpeedPreview(t0_s=t, dt_s=1.0, v_mps=(v_hold,), strategy="none")
        elif self._carried is None and (not self.brain_record or self.brain_record[-1][1] is not pv):
            self.brain_record.append((t, pv))  # the brain's preview in force from t
        target = pv.speed_at
        accel = self.driver.accel_cmd(t, self.plant.v_mps, target)
        g = self._guard(t)
        if g < accel:
            accel = g
            self.driver.brake_to(g)
            self.guard_s += self.dt_s
        ref = target(t)
        if math.isfinite(ref):
            e = (self.plant.v_mps - ref) * 2.2369362920544
            self._err[0] += 1
            self._err[1] += e
            self._err[2] += abs(e)
            self._err[3] += e * e
        return accel, target

    def _command_shadow(self, t: float) -> None:
        """eco: SUMO's ego to the plant's predicted speed at ``t + 0.5`` plus the position term
        on the predicted gap (ballistic step: each m/s of command moves it 0.25 m)."""
        st = self.sim.ego_state()
        if st is None:
            return
        x_s, v_s = st
        h = SUMO_STEP_S
        v_p, x_p = self.plant.v_mps, self.plant.position_m
        v_pred = max(v_p + self._accel * h, 0.0)
        gap = x_p + 0.5 * h * (v_p + v_pred) - (x_s + 0.5 * h * (v_s + v_pred))
        self.sim.command_ego_speed(max(v_pred + SHADOW_GAIN_PER_S * gap, 0.0))

    # -- the source protocol --------------------------------------------------------------------
    def read(self, k: int, t_s: float, last: TickOutput | None) -> TickInput | None:
        if self.sim is None:
            if k > 0:
                return None  # SUMO was closed (error or end): the run is over
            self._sumo("to start", self._start)
        if t_s > self.end_s + 1e-9 or self.plant.position_m >= self.end_position_m:
            return None
        if self.arrived_t_s is not None and t_s > self.arrived_t_s + ARRIVAL_GRACE_S:
            return None  # the plant lags a little: it drives on to the end, but not for ever
        if not self._on_road and self._ego and self._ego[0][0] <= t_s + 1e-9:
            # The plant takes the SUMO ego's state once, at its departure (it may roll in at
            # the limit: depart_speed "max"), so that both start together.
            self.plant.position_m = float(self._ego_position_at(t_s))
            self.plant.v_mps = float(self._ego_speed_at(t_s))
            self._on_road = True
        if k > 0 and last is not None:
            if self._on_road:
                accel, target = self._drive(self._t_s, last)
            else:
                accel, target = -1.0, None  # waiting to be inserted: hold the brake
            self._accel = accel
            self._step_plant(accel, last.hvac, target)
        self._t_s = t_s
        frame = self._frames.pop(round(t_s, 6), None)
        if frame is not None:
            self._last_frame = frame
            self.frames_delivered += 1
            v2i = frame
        elif self._last_frame is not None:  # SPaT as last received (its t_s: already observed)
            v2i = V2IFrame(t_s=self._last_frame.t_s, spat=self._last_frame.spat)
        else:
            v2i = None
        return TickInput(t_s=t_s, vehicle=self._sensed(t_s), v2i=v2i)

    def apply(self, out: TickOutput, t_s: float) -> None:
        if self.sim is None:
            return
        n = t_s / SUMO_STEP_S
        if abs(n - round(n)) > 1e-6:
            return  # SUMO steps on its 0.5 s grid only
        if self._on_road:
            self._sumo("commanding the ego", self._command_shadow, t_s)
        self._sumo("stepping", self._step_sumo)
        if self._on_road and self._ego:
            d = self.plant.position_m - self._ego_position_at(t_s)
            self.drift_m.append(d)
            self.max_drift_m = max(self.max_drift_m, abs(d))

    def _step_sumo(self) -> None:
        self.sim.step()
        self._after_step()

    def close(self, t_s: float) -> None:
        self._close_sumo()

    def truth(self) -> GroundTruth:
        """The plant's ground truth and SUMO's true queues (kept after SUMO closed)."""
        return dataclasses.replace(super().truth(), queues=self._queues)

    def stats(self) -> dict:
        """Coupling figures: V2I frames delivered, plant - SUMO position drift (m: p50, p95,
        max of |drift|), the time the guard braked, and the tracking error (mph) of the plant's
        speed against the driver's reference (the advice in force, or SUMO's ego)."""
        d = sorted(abs(x) for x in self.drift_m)
        n, s1, sa, s2 = self._err
        mean = s1 / n if n else math.nan
        return {"frames": self.frames_delivered, "arrived": self.arrived,
                "coupling": "plant leads, SUMO shadow",
                "brain": "recorded" if self._carried is not None else (
                    "planner" if self.eco else self.params.human_model),
                "brain_speed_factor": self.brain_speed_factor,
                "drift_m_max": self.max_drift_m,
                "drift_m_p50": d[len(d) // 2] if d else None,
                "drift_m_p95": d[int(0.95 * (len(d) - 1))] if d else None,
                "guard_s": self.guard_s,
                "tracking_mean_abs_mph": sa / n if n else math.nan,
                "tracking_std_mph": math.sqrt(max(s2 / n - mean * mean, 0.0)) if n else math.nan}
