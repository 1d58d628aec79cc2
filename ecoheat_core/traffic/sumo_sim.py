"""Run the corridor in SUMO through libsumo and turn it into what a connected car receives.

One libsumo simulation per process at a time: ``CorridorSim`` starts it, and ``close()`` ends it
(a closed libsumo can be started again in the same process, which is how several trips run in
one experiment). The V2I frame (SPaT, BSMs of the connected share, loop events) is the only thing
handed to the planner; SUMO's ground-truth queues are recorded separately for evaluation.

Axis: the network is straight along x, so x is the position along the eastbound route.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field

from ecoheat_core.traffic.corridor import (
    HUMAN_MODELS,
    Corridor,
    NetworkFiles,
    build_network,
    main_edge_eb,
    write_routes,
)
from ecoheat_core.types import Bsm, DetectorEvent, Spat, V2IFrame

# Ground-truth queue: the rear of the farthest car slower than 5 km/h in a chain of cars less
# than 25 m apart from the stop line back (common queue-measurement thresholds).
QUEUE_SPEED_MPS = 1.4
QUEUE_GAP_M = 25.0
EGO_ID = "ego"
LEADER_RANGE_M = 250.0  # the human brain looks this far ahead for a leader
FREE_GAP_M = 1.0e4  # the follow speed on a free road (no leader within reach)


def connected_u(vehicle_id: str, seed: int) -> float:
    """A per-vehicle uniform number in [0, 1) (deterministic in id and seed). A vehicle is
    connected at penetration p when u < p, so the connected sets are nested across p."""
    h = hashlib.blake2b(f"{seed}:{vehicle_id}".encode(), digest_size=8).digest()
    return int.from_bytes(h, "little") / 2.0**64


def _state_class(ch: str) -> str:
    if ch in "Gg":
        return "green"
    if ch in "yY":
        return "yellow"
    return "red"


@dataclass
class TruthLog:
    """SUMO ground truth for evaluation only (never given to the planner)."""

    t_s: list = field(default_factory=list)
    queue_m: list = field(default_factory=list)  # per sample: tuple of per-intersection queues


@dataclass
class RawProbeLog:
    """All eastbound vehicles at 1 Hz with their connected-draw, to rebuild BSMs at any
    penetration offline from one simulation."""

    rows: list = field(default_factory=list)  # (t_s, vid, x_m, v_mps, lane, u)


def remove_stale_demand(directory) -> int:
    """Remove the demand files of processes that no longer run (``demand-<pid>.rou.xml``)."""
    n = 0
    for f in directory.glob("demand-*.rou.xml"):
        pid = f.name[len("demand-"):-len(".rou.xml")]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            f.unlink(missing_ok=True)
            n += 1
        except PermissionError:  # another user's live process
            pass
    return n


class CorridorSim:
    """A running SUMO simulation of the corridor.

    ``ego`` is ``None`` (background only), ``"shadow"`` (a car without dawdling, its speed
    commanded by the caller through ``command_ego_speed``) or a human model of
    ``traffic.corridor.HUMAN_MODELS`` (a car of that model; commanded or not, its model's own
    choice is ``ego_model_speed``)."""

    def __init__(self, corr: Corridor, *, seed: int, end_s: float, step_s: float = 0.5,
                 penetration: float = 0.3, ego: str | None = None, ego_depart_s: float = 300.0,
                 files: NetworkFiles | None = None, record_probes: bool = False):
        if not 0.0 <= penetration <= 1.0 or not math.isfinite(penetration):
            raise ValueError(f"penetration must be in [0, 1], got {penetration!r}")

        if ego is not None and ego != "shadow" and ego not in HUMAN_MODELS:
            raise ValueError(f"ego must be None, 'shadow' or a human model "
                             f"({', '.join(HUMAN_MODELS)}), got {ego!r}")

        self.corr = corr
        self.files = files or build_network(corr)
        self.seed = int(seed)
        self.end_s = float(end_s)
        self.step_s = float(step_s)
        self.penetration = float(penetration)
        self.ego = ego
        self.ego_depart_s = float(ego_depart_s)
        self.record_probes = record_probes
        self.truth = TruthLog()
        self.probes = RawProbeLog()
        self._det_acc: dict[str, list] = {}
        self._det_prev: dict[str, tuple] = {}
        self._u: dict[str, float] = {}
        self._len: dict[str, float] = {}
        self._started = False
        self.ego_trace: list[tuple[float, float, float]] = []  # (t_s abs, x_m, v_mps)
        self.ego_arrived_s: float | None = None
        self.ego_departed_s: float | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        # lazy: libsumo (SUMO's native library: loaded only for a corridor run)
        import libsumo as traci

        # lazy: sumolib (SUMO's tools: only for building the network)
        from sumolib import checkBinary

        # Demand is rewritten every start (cheap) so an edited demand file always takes effect;
        # it is this process's own file, removed at close (and by later starts if we died).
        remove_stale_demand(self.files.directory)
        rou = self.files.directory / f"demand-{os.getpid()}.rou.xml"
        write_routes(self.corr, rou, begin_s=0.0, end_s=self.end_s)
        self._rou = rou
        cmd = [checkBinary("sumo"), "-n", str(self.files.net), "-r", str(rou),
               "-a", str(self.files.additional), "--seed", str(self.seed),
               "--step-length", str(self.step_s), "--step-method.ballistic", "true",
               "--no-warnings", "true", "--no-step-log", "true", "--duration-log.disable", "true",
               "--time-to-teleport", "300", "--end", str(self.end_s),
               "--default.speeddev", "0.1"]
        traci.start(cmd)
        self._traci = traci
        self._started = True
        for tls_id, _ in self.files.ego_links:
            traci.trafficlight.setProgram(tls_id, "coord")
        self._phases = {}
        for tls_id, idx in self.files.ego_links:
            logic = [lg for lg in traci.trafficlight.getAllProgramLogics(tls_id)
                     if lg.programID == "coord"][0]
            self._phases[tls_id] = [(p.duration, _state_class(p.state[idx])) for p in logic.phases]
        self._eb_edges = [main_edge_eb(k) for k in range(1, len(self.corr.intersections) + 2)]
        self._stop_x = self.files.stop_line_m
        if self.ego is not None:
            traci.route.add("ego_route", self._eb_edges)
            vt = "ego_" + self.ego  # defined in the demand file (traffic.corridor.ego_vtypes)
            traci.vehicle.add(EGO_ID, "ego_route", typeID=vt, depart=f"{self.ego_depart_s:.1f}",
                              departLane="best", departSpeed="max", departPos="0")

    def close(self) -> None:
        if self._started:
            self._traci.close()
            self._started = False
        rou = getattr(self, "_rou", None)
        if rou is not None:
            rou.unlink(missing_ok=True)
            self._rou = None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    # -- stepping ----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._traci.simulation.getTime()

    def step(self) -> None:
        tr = self._traci
        tr.simulationStep()
        for did, *_ in self.files.detectors:
            acc = self._det_acc.setdefault(did, [0, False])
            ids = tr.inductionloop.getLastStepVehicleIDs(did)
            if ids:
                # Count entries (a slow car stays on the loop for several steps).
                prev = self._det_prev.get(did, ())
                acc[0] += sum(1 for v in ids if v not in prev)
                acc[1] = True
            self._det_prev[did] = ids
        if self.ego is not None and self.ego_arrived_s is None:
            if EGO_ID in tr.vehicle.getIDList():
                if self.ego_departed_s is None:
                    self.ego_departed_s = self.t_s - self.step_s
                x = tr.vehicle.getPosition(EGO_ID)[0]
                self.ego_trace.append((self.t_s, x, tr.vehicle.getSpeed(EGO_ID)))
            elif self.ego_departed_s is not None:
                self.ego_arrived_s = self.t_s

    def ego_state(self) -> tuple[float, float] | None:
        """(x_m, speed_mps) of the ego if it is driving, else None."""
        if self.ego_departed_s is None or self.ego_arrived_s is not None or not self.ego_trace:
            return None
        _, x, v = self.ego_trace[-1]
        return x, v

    def ego_model_speed(self, v_desired_mps: float) -> float | None:
        """The speed the ego's own car-following model (its vType's ``carFollowModel``) would
        choose for the next step in the situation the ego is in, whatever speed it is commanded
        to: the least of its desired speed (``v_desired_mps``: the limit times its speed
        factor), its acceleration limit, the model's follow speed behind the car ahead (within
        ``LEADER_RANGE_M``; for Wiedemann and IDM this also gives their free-road
        acceleration) and, at a red or at a yellow it can stop for within its comfortable
        deceleration, the model's stop speed for the stop line. SUMO's own functions
        (``getFollowSpeed``, ``getStopSpeed``) compute each with the ego's own model and state;
        the least of them is taken, as ``MSVehicle::planMove`` does. Krauss's dawdling is applied later in SUMO's
        step and is not part of it. ``None`` when the ego is not driving."""
        if self.ego_state() is None:
            return None
        veh = self._traci.vehicle
        v = float(veh.getSpeed(EGO_ID))
        decel = float(veh.getDecel(EGO_ID))
        cands = [float(v_desired_mps), v + float(veh.getAccel(EGO_ID)) * self.step_s,
                 float(veh.getFollowSpeed(EGO_ID, v, FREE_GAP_M, v_desired_mps, decel))]
        lead = veh.getLeader(EGO_ID, LEADER_RANGE_M)
        if lead and lead[0]:
            lid, gap = lead
            cands.append(float(veh.getFollowSpeed(EGO_ID, v, max(float(gap), 0.0),
                                                  float(veh.getSpeed(lid)),
                                                  float(veh.getDecel(lid)), lid)))
        tls = veh.getNextTLS(EGO_ID)
        if tls:
            _, _, dist, state = tls[0]
            dist = max(float(dist), 0.0)
            must_stop = state in "rRu" or (state in "yY" and v * v <= 2.0 * decel * dist)
            if must_stop:
                cands.append(float(veh.getStopSpeed(EGO_ID, v, dist)))
        return max(min(cands), 0.0)

    def ego_speed_factor(self) -> float:
        """The speed factor SUMO drew for the ego from its type's distribution."""
        return float(self._traci.vehicle.getSpeedFactor(EGO_ID))

    def command_ego_speed(self, v_mps: float) -> None:
        """Ask SUMO to drive the ego at ``v_mps``; SUMO still keeps it behind other cars and
        stops it at red (speed mode default)."""
        if self.ego_state() is not None:
            self._traci.vehicle.setSpeed(EGO_ID, max(0.0, float(v_mps)))

    # -- V2I ---------------------------------------------------------------------------------
    def _u_of(self, vid: str) -> float:
        u = self._u.get(vid)
        if u is None:
            u = self._u[vid] = connected_u(vid, self.seed)
        return u

    def spat(self) -> tuple[Spat, ...]:
        tr = self._traci
        now = self.t_s
        out = []
        for k, (tls_id, idx) in enumerate(self.files.ego_links):
            phases = self._phases[tls_id]
            i = tr.trafficlight.getPhase(tls_id)
            st = phases[i][1]
            ttc = tr.trafficlight.getNextSwitch(tls_id) - now
            j = (i + 1) % len(phases)
            while phases[j][1] == st and j != i:
                ttc += phases[j][0]
                j = (j + 1) % len(phases)
            out.append(Spat(t_s=now, intersection_id=tls_id, position_m=self._stop_x[k],
                            state=st, time_to_change_s=ttc, plan=self.corr.signal_plan(k)))
        return tuple(out)

    def v2i_frame(self) -> V2IFrame:
        """Everything the infrastructure broadcasts now; also records ground truth and the raw
        probe log. Call at 1 Hz (detector counts accumulate between calls)."""
        tr = self._traci
        now = self.t_s
        bsms = []
        lanes_veh = {}
        for e in self._eb_edges:
            for vid in tr.edge.getLastStepVehicleIDs(e):
                if vid == EGO_ID:
                    continue
                x = tr.vehicle.getPosition(vid)[0]
                v = tr.vehicle.getSpeed(vid)
                ln = tr.vehicle.getLaneIndex(vid)
                u = self._u_of(vid)
                if vid not in self._len:
                    self._len[vid] = tr.vehicle.getLength(vid)
                lanes_veh.setdefault((e, ln), []).append((x, v, self._len[vid]))
                if self.record_probes:
                    self.probes.rows.append((now, vid, x, v, ln, u))
                if u < self.penetration:
                    bsms.append(Bsm(t_s=now, vehicle_id=vid, position_m=x, speed_mps=v, lane=ln))
        # Ground truth queue on each eastbound approach (for evaluation only).
        q = []
        nl = int(self.corr.params.main_lanes)
        for k, xs in enumerate(self._stop_x, start=1):
            best = 0.0
            for ln in range(nl):
                vs = sorted(lanes_veh.get((main_edge_eb(k), ln), []), key=lambda r: -r[0])
                front = xs
                qlen = 0.0
                for x, v, L in vs:
                    # Walk back through the chain of close cars; the queue ends at its last
                    # stopped car (cars already discharging at the front do not end it).
                    if front - x > QUEUE_GAP_M:
                        break
                    front = x - L
                    if v <= QUEUE_SPEED_MPS:
                        qlen = xs - front
                best = max(best, qlen)
            q.append(best)
        self.truth.t_s.append(now)
        self.truth.queue_m.append(tuple(q))
        dets = []
        for did, iid, kind, x in self.files.detectors:
            cnt, occ = self._det_acc.get(did, [0, False])
            dets.append(DetectorEvent(t_s=now, detector_id=did, intersection_id=iid, kind=kind,
                                      position_m=x, occupied=bool(occ), count=int(cnt)))
        self._det_acc = {}
        return V2IFrame(t_s=now, spat=self.spat(), bsms=tuple(bsms), detectors=tuple(dets))


def frame_at_penetration(frame: V2IFrame, probes_at_t: list, penetration: float) -> V2IFrame:
    """Rebuild ``frame`` with BSMs from the raw probe rows at another penetration."""
    bsms = tuple(Bsm(t_s=t, vehicle_id=vid, position_m=x, speed_mps=v, lane=ln)
                 for (t, vid, x, v, ln, u) in probes_at_t if u < penetration)
    return V2IFrame(t_s=frame.t_s, spat=frame.spat, bsms=bsms, detectors=frame.detectors)


