"""The signalized corridor: strict loading of its data file, and a reproducible SUMO build.

Geometry: a straight east-west arterial on the x axis, so a vehicle's x coordinate *is* its
position along the eastbound route (the ego's direction, ``position_m``). Side streets run
north-south at each intersection. The readable source is ``plymouth.toml``; this module writes
plain SUMO XML (nodes, edges) from it, runs SUMO's own ``netconvert``, then writes the fixed-time
coordinated signal programs and the loop detectors as an additional file built from the
generated connections. Everything lands in a cache directory keyed by a hash of the data file and
of this module's source, so an edit to either rebuilds the network.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ecoheat_core.params import ParamError, bounded, from_mapping
from ecoheat_core.types import SignalPlan

DEFAULT_CORRIDOR = Path(__file__).resolve().parent / "plymouth.toml"


@dataclass(frozen=True, kw_only=True, slots=True)
class CorridorParams:
    length_m: float = bounded(lo=500.0, hi=20000.0, doc="trip length along the eastbound route")
    speed_limit_mps: float = bounded(lo=5.0, hi=40.0)
    main_lanes: float = bounded(lo=1, hi=4)
    side_length_m: float = bounded(lo=50.0, hi=2000.0)
    side_speed_mps: float = bounded(lo=3.0, hi=30.0)
    cycle_s: float = bounded(lo=30.0, hi=240.0)
    yellow_s: float = bounded(lo=2.0, hi=8.0)
    all_red_s: float = bounded(lo=0.0, hi=6.0)
    progression_speed_mps: float = bounded(lo=3.0, hi=40.0)
    detector_advance_m: float = bounded(lo=20.0, hi=400.0)
    detector_stopbar_m: float = bounded(lo=0.5, hi=20.0)


@dataclass(frozen=True, kw_only=True, slots=True)
class IntersectionParams:
    id: str = bounded()
    position_m: float = bounded(lo=50.0, hi=20000.0, doc="stop-line node position on the x axis")
    main_green_s: float = bounded(lo=5.0, hi=200.0)
    side_lanes: float = bounded(lo=1, hi=3)
    offset_adjust_s: float = bounded(lo=-240.0, hi=240.0)


@dataclass(frozen=True, kw_only=True, slots=True)
class DemandParams:
    main_eb_vph: float = bounded(lo=0.0, hi=4000.0)
    main_wb_vph: float = bounded(lo=0.0, hi=4000.0)
    main_right_share: float = bounded(lo=0.0, hi=0.5)
    side_left_share: float = bounded(lo=0.0, hi=1.0)
    side_right_share: float = bounded(lo=0.0, hi=1.0)
    side_vph: tuple = bounded(lo=0.0, hi=2000.0, doc="per side approach, one per intersection")
    truck_share: float = bounded(lo=0.0, hi=0.5)


@dataclass(frozen=True, kw_only=True, slots=True)
class Intersection:
    """One signal as the planner knows it (static map data + the published fixed-time plan)."""

    id: str
    position_m: float  # stop line on the eastbound approach (x coordinate)
    plan: SignalPlan   # plan of the eastbound through movement


@dataclass(frozen=True, kw_only=True, slots=True)
class Corridor:
    params: CorridorParams
    demand: DemandParams
    intersections: tuple[IntersectionParams, ...]
    source: Path

    @property
    def length_m(self) -> float:
        return self.params.length_m

    @property
    def speed_limit_mps(self) -> float:
        return self.params.speed_limit_mps

    def node_x(self) -> list[float]:
        return [0.0] + [i.position_m for i in self.intersections] + [self.params.length_m]

    def side_green_s(self, k: int) -> float:
        p = self.params
        return p.cycle_s - self.intersections[k].main_green_s - 2 * (p.yellow_s + p.all_red_s)

    def main_offset_s(self, k: int) -> float:
        """Absolute time (mod cycle) at which the eastbound green starts at intersection k."""
        p = self.params
        x = self.intersections[k].position_m
        # Whole seconds so that phase switches fall on simulation steps.
        return float(round(x / p.progression_speed_mps + self.intersections[k].offset_adjust_s)
                     % p.cycle_s)

    def signal_plan(self, k: int) -> SignalPlan:
        p = self.params
        return SignalPlan(cycle_s=p.cycle_s, green_s=self.intersections[k].main_green_s,
                          yellow_s=p.yellow_s, offset_s=self.main_offset_s(k))


def load_corridor(path: str | Path = DEFAULT_CORRIDOR) -> Corridor:
    """Load and check a corridor/demand file. Raises ``ParamError`` naming the bad key."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ParamError(f"{path}: corridor file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"{path}: corridor file is not valid TOML ({exc})") from None
    for section in ("corridor", "intersection", "demand"):
        if section not in data:
            raise ParamError(f"{path}: missing section [{section}]")
    unknown = sorted(set(data) - {"corridor", "intersection", "demand"})
    if unknown:
        raise ParamError(f"{path}: unknown section [{unknown[0]}]")
    params = from_mapping(CorridorParams, data["corridor"], source=str(path))
    if not isinstance(data["intersection"], list) or not data["intersection"]:
        raise ParamError(f"{path}: [[intersection]] must be a non-empty list of tables")
    inters = tuple(from_mapping(IntersectionParams, d, source=f"{path} intersection {n}")
                   for n, d in enumerate(data["intersection"]))
    demand = from_mapping(DemandParams, data["demand"], source=str(path))
    xs = [i.position_m for i in inters]
    if any(b - a < 100.0 for a, b in zip([0.0] + xs, xs + [params.length_m])):
        raise ParamError(f"{path}: intersection positions must increase, at least 100 m apart "
                         f"and inside (0, length_m); got {xs}")
    if len({i.id for i in inters}) != len(inters):
        raise ParamError(f"{path}: duplicate intersection id")
    if len(demand.side_vph) != len(inters):
        raise ParamError(f"{path}: DemandParams.side_vph needs one value per intersection "
                         f"({len(inters)}), got {len(demand.side_vph)}")
    if demand.side_left_share + demand.side_right_share > 1.0:
        raise ParamError(f"{path}: DemandParams.side_left_share + side_right_share exceed 1")
    corr = Corridor(params=params, demand=demand, intersections=inters, source=path)
    for k in range(len(inters)):
        if corr.side_green_s(k) < 5.0:
            raise ParamError(f"{path}: intersection {inters[k].id}: main_green_s leaves less "
                             f"than 5 s of side-street green in the cycle")
    return corr


# ----------------------------------------------------------------------------------------------
# Network build

@dataclass(frozen=True, kw_only=True, slots=True)
class NetworkFiles:
    net: Path
    additional: Path  # signal programs + loop detectors
    directory: Path
    stop_line_m: tuple[float, ...]  # actual eastbound stop-line x after netconvert
    detectors: tuple[tuple[str, str, str, float], ...]  # (det_id, intersection_id, kind, x)
    ego_links: tuple[tuple[str, int], ...]  # (tls id, link index of the eastbound through)
    sumocfg: Path | None = None  # corridor.sumocfg: opens the corridor in sumo / sumo-gui


def _node_id(k: int, n: int) -> str:
    return "W" if k == 0 else ("E" if k == n + 1 else f"I{k}")


def main_edge_eb(k: int) -> str:
    """Eastbound edge ending at node k (k = 1..n+1)."""
    return f"eb{k}"


def main_edge_wb(k: int) -> str:
    """Westbound edge starting at node k and ending at node k-1."""
    return f"wb{k}"


def _write_plain(corr: Corridor, d: Path) -> tuple[Path, Path]:
    p = corr.params
    n = len(corr.intersections)
    xs = corr.node_x()
    nodes = ['<nodes>']
    edges = ['<edges>']
    for k, x in enumerate(xs):
        typ = "traffic_light" if 0 < k <= n else "dead_end"
        nodes.append(f'  <node id="{_node_id(k, n)}" x="{x:.2f}" y="0.00" type="{typ}"/>')
    for k in range(1, n + 2):
        a, b = _node_id(k - 1, n), _node_id(k, n)
        edges.append(f'  <edge id="{main_edge_eb(k)}" from="{a}" to="{b}" numLanes="{int(p.main_lanes)}" '
                     f'speed="{p.speed_limit_mps:.2f}" priority="3"/>')
        edges.append(f'  <edge id="{main_edge_wb(k)}" from="{b}" to="{a}" numLanes="{int(p.main_lanes)}" '
                     f'speed="{p.speed_limit_mps:.2f}" priority="3"/>')
    for k, it in enumerate(corr.intersections, start=1):
        x = it.position_m
        for side, y in (("N", p.side_length_m), ("S", -p.side_length_m)):
            sid = f"I{k}{side}"
            nodes.append(f'  <node id="{sid}" x="{x:.2f}" y="{y:.2f}" type="dead_end"/>')
            nl = int(it.side_lanes)
            edges.append(f'  <edge id="{sid}_in" from="{sid}" to="I{k}" numLanes="{nl}" '
                         f'speed="{p.side_speed_mps:.2f}" priority="1"/>')
            edges.append(f'  <edge id="{sid}_out" from="I{k}" to="{sid}" numLanes="{nl}" '
                         f'speed="{p.side_speed_mps:.2f}" priority="1"/>')
    nodes.append('</nodes>')
    edges.append('</edges>')
    nod, edg = d / "corridor.nod.xml", d / "corridor.edg.xml"
    _atomic_write(nod, "\n".join(nodes) + "\n")
    _atomic_write(edg, "\n".join(edges) + "\n")
    return nod, edg


def _atomic_write(path: Path, text: str) -> None:
    """Write by rename, so another process building the same cached net (CI beside a developer,
    parallel runs) never reads a half-written file."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_additional(corr: Corridor, net_path: Path, d: Path):
    # lazy: sumolib (SUMO's tools: only for building the network)
    import sumolib  # imported here: only the build needs it

    p = corr.params
    net = sumolib.net.readNet(str(net_path), withPrograms=False)
    out = ['<additional>']
    stop_x, dets, ego_links = [], [], []
    for k, it in enumerate(corr.intersections, start=1):
        tls_id = f"I{k}"
        node = net.getNode(tls_id)
        conns = []
        for c in node.getConnections():
            idx = c.getTLLinkIndex()
            if idx < 0:
                continue
            fe = c.getFrom().getID()
            conns.append((idx, fe, c.getTo().getID(), c.getDirection()))
        nlinks = max(i for i, *_ in conns) + 1
        main_s, side_s = ["r"] * nlinks, ["r"] * nlinks
        ego_idx = None
        for idx, fe, te, direc in conns:
            is_main = fe.startswith(("eb", "wb"))
            ch = "g" if direc in ("l", "L") else "G"
            (main_s if is_main else side_s)[idx] = ch
            if fe == main_edge_eb(k) and te == main_edge_eb(k + 1) and ego_idx is None:
                ego_idx = idx
        if ego_idx is None:
            raise RuntimeError(f"netconvert produced no eastbound through link at {tls_id}")
        ego_links.append((tls_id, ego_idx))
        ms, ss = "".join(main_s), "".join(side_s)
        my = "".join("y" if ch in "Gg" else "r" for ch in ms)
        sy = "".join("y" if ch in "Gg" else "r" for ch in ss)
        ar = "r" * nlinks
        # Phase 0 is the main green; SUMO starts the cycle at t = offset (checked against the
        # SPaT in the tests), so the offset is the eastbound green start.
        offset = corr.main_offset_s(k - 1)
        out.append(f'  <tlLogic id="{tls_id}" type="static" programID="coord" offset="{offset:.1f}">')
        for dur, st in ((it.main_green_s, ms), (p.yellow_s, my), (p.all_red_s, ar),
                        (corr.side_green_s(k - 1), ss), (p.yellow_s, sy), (p.all_red_s, ar)):
            if dur > 0:
                out.append(f'    <phase duration="{dur:.1f}" state="{st}"/>')
        out.append('  </tlLogic>')
        edge = net.getEdge(main_edge_eb(k))
        lane0 = edge.getLane(0)
        L = lane0.getLength()
        x_stop = lane0.getShape()[-1][0]
        stop_x.append(x_stop)
        for kind, dist in (("stopbar", p.detector_stopbar_m), ("advance", p.detector_advance_m)):
            pos = max(1.0, L - dist)
            for ln in range(edge.getLaneNumber()):
                did = f"{tls_id}_{kind}_{ln}"
                out.append(f'  <inductionLoop id="{did}" lane="{main_edge_eb(k)}_{ln}" '
                           f'pos="{pos:.2f}" period="3600" file="NUL"/>')
                dets.append((did, tls_id, kind, x_stop - (L - pos)))
    out.append('</additional>')
    add = d / "corridor.add.xml"
    _atomic_write(add, "\n".join(out) + "\n")
    return add, tuple(stop_x), tuple(dets), tuple(ego_links)


def _cache_root() -> Path:
    root = os.environ.get("ECOHEAT_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "ecoheat"


def build_network(corr: Corridor, cache_dir: Path | None = None) -> NetworkFiles:
    """Build (or reuse) the SUMO network for ``corr``. Keyed by a hash of the data file and of
    this generator, so stale nets are never reused."""
    # lazy: sumolib (SUMO's tools: only for building the network)
    from sumolib import checkBinary

    h = hashlib.sha256()
    h.update(Path(__file__).read_bytes())
    h.update(repr(dataclasses.astuple(corr.params)).encode())
    h.update(repr([dataclasses.astuple(i) for i in corr.intersections]).encode())
    d = (cache_dir or _cache_root()) / f"net-{h.hexdigest()[:16]}"
    d.mkdir(parents=True, exist_ok=True)
    net = d / "corridor.net.xml"
    if not net.exists():
        nod, edg = _write_plain(corr, d)
        tmp = d / f"corridor.net.{os.getpid()}.xml"
        cmd = [checkBinary("netconvert"), "--node-files", str(nod), "--edge-files", str(edg),
               "--output-file", str(tmp), "--no-turnarounds", "true", "--no-warnings", "true",
               "--tls.default-type", "static", "--junctions.corner-detail", "0",
               "--offset.disable-normalization", "true", "--seed", "1"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"netconvert failed: {res.stderr.strip()[:400]}")
        tmp.replace(net)
    add, stop_x, dets, ego_links = _write_additional(corr, net, d)
    cfg = _write_sumocfg(corr, d, net, add)
    return NetworkFiles(net=net, additional=add, directory=d, stop_line_m=stop_x,
                        detectors=dets, ego_links=ego_links, sumocfg=cfg)


SUMOCFG_DEMAND_S = 3600.0  # the demand file beside the sumocfg: one hour of the PM peak


def _write_sumocfg(corr: Corridor, d: Path, net: Path, add: Path) -> Path:
    """``corridor.sumocfg`` beside the cached network, so that ``sumo-gui -c corridor.sumocfg``
    opens the corridor in one step: the network, its signal programs and loop detectors, an
    hour of the seeded PM-peak demand (``demand.rou.xml``), the step the traffic was
    calibrated at (0.5 s, ballistic). The runs themselves write their own demand per start."""
    rou = d / "demand.rou.xml"
    if not rou.exists():
        tmp = rou.with_name(f"demand.{os.getpid()}.tmp.rou.xml")
        write_routes(corr, tmp, begin_s=0.0, end_s=SUMOCFG_DEMAND_S)
        os.replace(tmp, rou)
    cfg = d / "corridor.sumocfg"
    _atomic_write(cfg, f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- ecoheat corridor ({corr.source.name if corr.source else 'corridor'}): written by
     ecoheat_core.traffic.corridor.build_network (the command "ecoheat corridor" prints this path).
     The ego's signal programs are the "coord" programs of {add.name}
     (ecoheat selects them at start; in sumo-gui: right-click a signal > select program). -->
<configuration>
    <input>
        <net-file value="{net.name}"/>
        <route-files value="{rou.name}"/>
        <additional-files value="{add.name}"/>
    </input>
    <time>
        <begin value="0"/>
        <end value="{SUMOCFG_DEMAND_S:.0f}"/>
        <step-length value="0.5"/>
    </time>
    <processing>
        <step-method.ballistic value="true"/>
        <time-to-teleport value="300"/>
        <default.speeddev value="0.1"/>
    </processing>
    <random_number>
        <seed value="0"/>
    </random_number>
</configuration>
""")
    return cfg


def planner_intersections(corr: Corridor, files: NetworkFiles) -> tuple[Intersection, ...]:
    """Static map data the car receives (MAP message): stop lines and published plans."""
    return tuple(Intersection(id=it.id if it.id else f"I{k + 1}", position_m=files.stop_line_m[k],
                              plan=corr.signal_plan(k))
                 for k, it in enumerate(corr.intersections))


# ----------------------------------------------------------------------------------------------
# Demand

def write_routes(corr: Corridor, path: Path, *, begin_s: float, end_s: float) -> Path:
    """PM-peak flows as Poisson arrivals (``probability`` per second; SUMO's --seed draws them).

    Eastbound main traffic leaves by a right turn at each intersection with
    ``main_right_share``; side approaches split left/through/right. Routes are given by origin and
    destination edges; SUMO routes them on insertion."""
    dm = corr.demand
    n = len(corr.intersections)
    flows = []

    def add(fid: str, frm: str, to: str, vph: float):
        if vph <= 0:
            return
        prob = min(vph / 3600.0, 1.0)
        flows.append((fid, frm, to, prob))

    # Eastbound from the west end: exit right at intersection k (south), else to the east end.
    stay = 1.0
    for k in range(1, n + 1):
        add(f"eb_W_I{k}S", main_edge_eb(1), f"I{k}S_out", dm.main_eb_vph * stay * dm.main_right_share)
        stay *= 1.0 - dm.main_right_share
    add("eb_W_E", main_edge_eb(1), main_edge_eb(n + 1), dm.main_eb_vph * stay)
    stay = 1.0
    for k in range(n, 0, -1):
        add(f"wb_E_I{k}N", main_edge_wb(n + 1), f"I{k}N_out", dm.main_wb_vph * stay * dm.main_right_share)
        stay *= 1.0 - dm.main_right_share
    add("wb_E_W", main_edge_wb(n + 1), main_edge_wb(1), dm.main_wb_vph * stay)
    th = 1.0 - dm.side_left_share - dm.side_right_share
    for k in range(1, n + 1):
        q = float(dm.side_vph[k - 1])
        # From the north: right turn goes west, left turn goes east.
        add(f"I{k}N_E", f"I{k}N_in", main_edge_eb(n + 1), q * dm.side_left_share)
        add(f"I{k}N_W", f"I{k}N_in", main_edge_wb(1), q * dm.side_right_share)
        add(f"I{k}N_S", f"I{k}N_in", f"I{k}S_out", q * th)
        add(f"I{k}S_E", f"I{k}S_in", main_edge_eb(n + 1), q * dm.side_right_share)
        add(f"I{k}S_W", f"I{k}S_in", main_edge_wb(1), q * dm.side_left_share)
        add(f"I{k}S_N", f"I{k}S_in", f"I{k}N_out", q * th)
    lines = ['<routes>',
             '  <vType id="car" vClass="passenger" accel="2.0" decel="4.5" sigma="0.5" '
             'length="4.8" minGap="2.5" tau="1.4" speedDev="0.1"/>',
             '  <vType id="truck" vClass="truck" accel="1.3" decel="4.0" sigma="0.5" '
             'length="10.0" minGap="2.5" tau="1.6" speedDev="0.05"/>',
             f'  <vTypeDistribution id="mix" vTypes="car truck" '
             f'probabilities="{1 - dm.truck_share:.3f} {dm.truck_share:.3f}"/>',
             *ego_vtypes()]
    for fid, frm, to, prob in flows:
        lines.append(f'  <flow id={quoteattr(fid)} type="mix" begin="{begin_s:.0f}" end="{end_s:.0f}" '
                     f'probability="{prob:.5f}" from="{frm}" to="{to}" departLane="best" '
                     f'departSpeed="max"/>')
    lines.append('</routes>')
    # Flows must be sorted by begin time for SUMO; all share one begin, so file order is fine.
    path.write_text("\n".join(lines) + "\n")
    return path


# The ego's types. The human brains are SUMO's car-following models at SUMO's documented
# defaults for a passenger car (sumo.dlr.de/docs/Definition_of_Vehicles,_Vehicle_Types,_and_Routes
# and .../Car-Following-Models: accel 2.6, decel 4.5 m/s^2, tau 1 s, minGap 2.5 m, Krauss sigma
# 0.5, the speed factor drawn per car from normc(1, 0.1, 0.2, 2)); only the length is the
# Prius's (4.54 m, rounded up). Wiedemann 74 is VISSIM's urban default (the paper's normal trips
# come from "an incorporated human driver model in VISSIM"), W99 VISSIM's freeway default.
# ``shadow`` is the car whose speed the plant sets (no dawdling, the plant's own speed factor is
# set on the vehicle): SUMO only keeps it behind the car ahead and at a red.
HUMAN_MODELS = {"wiedemann": "Wiedemann", "w99": "W99", "krauss": "Krauss", "idm": "IDM",
                "idm_city": "IDM"}
# Parameters other than SUMO's defaults, each a documented set: IDM for city traffic (M. Treiber,
# A. Kesting, Traffic Flow Dynamics, Springer 2013, Table 11.2: a = 1.0 m/s^2, b = 1.5 m/s^2,
# T = 1.0 s, s0 = 2 m, delta = 4; its desired speed v0 is here the road's limit times the
# driver's speed factor, as for the others)
HUMAN_MODEL_ATTRS = {"idm_city": 'accel="1.0" decel="1.5" tau="1.0" minGap="2.0" delta="4"'}
EGO_LENGTH_M = 4.6


def ego_vtypes() -> list[str]:
    """The ego's vType lines (``ego_shadow`` and ``ego_<model>`` for each human model)."""
    out = [f'  <vType id="ego_shadow" vClass="passenger" carFollowModel="Krauss" sigma="0" '
           f'speedFactor="1" speedDev="0" length="{EGO_LENGTH_M}" maxSpeed="40"/>']
    for name, cfm in HUMAN_MODELS.items():
        extra = HUMAN_MODEL_ATTRS.get(name, "")
        out.append(f'  <vType id="ego_{name}" vClass="passenger" carFollowModel="{cfm}" '
                   f'length="{EGO_LENGTH_M}"{" " + extra if extra else ""}/>')
    return out


def eb_through_capacity_vph(corr: Corridor, k: int, sat_flow_vphpl: float = 1800.0) -> float:
    """Eastbound through capacity at intersection k (for the docs' v/c table)."""
    it = corr.intersections[k]
    return sat_flow_vphpl * corr.params.main_lanes * it.main_green_s / corr.params.cycle_s


def eb_arrival_vph(corr: Corridor, k: int) -> float:
    """Planned eastbound demand arriving at intersection k (main through + side turns in)."""
    dm = corr.demand
    q = dm.main_eb_vph * (1.0 - dm.main_right_share) ** k
    for j in range(k):  # side traffic turning east at upstream intersections (those stay east)
        q += float(dm.side_vph[j]) * (dm.side_left_share + dm.side_right_share)
    return q
