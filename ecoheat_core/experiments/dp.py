"""Optimal benchmark: dynamic programming over distance x speed x time.

State at distance stage k (``ds_m`` apart): speed (grid ``dv_mps``) and arrival time (bins of
``dt_bin_s``; each bin keeps its best exact time, so times do not drift with rounding). A move
between stages is constant acceleration ``a = (v2^2 - v1^2) / (2 ds)`` within the limits; its
cost is the plant's fuel-equivalent power (``ecoheat_core.vehicle.quasistatic.fuel_power_w``,
trapezoid over the move) times its duration. At standstill the car may wait (idle power per
second). At each stop line the time must lie in one of that intersection's green windows (the
same queue-aware windows the planner uses, here with perfect hindsight of the recorded queue
estimates). The trip time is matched: arrival no later than ``t_max_s``; and the end speed,
with ``v_end_min_mps`` (the trip the benchmark bounds ends at speed).

Two benchmarks:

* **unconstrained** (``optimal_profile(...)``, ``hold_stages=0``): any sequence of moves within
  the speed and acceleration limits. In the quasi-static model of a power-split hybrid the
  optimum pulses and glides (accelerate, coast, accelerate, ...), down to a dither between two
  grid speeds at cruise: a speed oscillation that no advisory could ask of a driver.
* **drivable** (``drivable_profile(...)``, ``DrivableLimits``): the advisory's own limits: the
  speed limit, the planner's acceleration and deceleration limits, and no speed oscillation:
  between accelerating and braking (either way round) the car holds its speed for at least
  ``hold_stages`` stages (``hold_m``), unless it comes to a standstill in between (a stop). The
  direction of the last speed change and the stages held since are part of the DP's state
  (``_Classes``), so the rule is a constraint, not a penalty. Jerk is the driver's: each move is
  one constant acceleration within the limits, and the trace is driven by the driver model
  (pedal lag, feed-forward) like every other profile; ``drivability`` scores a trace
  (reversals per km, the share of time spent oscillating).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ecoheat_core.vehicle.quasistatic import fuel_power_w

EnergyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _default_energy() -> EnergyFn:
    return fuel_power_w


@dataclass(frozen=True, kw_only=True)
class DpResult:
    feasible: bool
    energy_j: float          # in the DP's own (quasi-static) model
    travel_time_s: float
    t_s: np.ndarray          # 1 s grid from 0
    v_mps: np.ndarray
    reason: str = ""


@dataclass(frozen=True, kw_only=True)
class DrivableLimits:
    """The limits of the drivable optimum: the planner's (``planner.ead.EadParams``: accel_max
    2.0 m/s^2, decel_max 3.0 m/s^2; the corridor's speed limit is passed separately) and a hold
    of at least ``hold_m`` between accelerating and braking (no pulse-and-glide)."""

    a_max_mps2: float = 2.0
    b_max_mps2: float = 3.0
    hold_m: float = 60.0

    def hold_stages(self, ds_m: float) -> int:
        return max(int(math.ceil(self.hold_m / ds_m - 1e-9)), 1)


def _groups(sorted_keys: np.ndarray):
    """(key, start, end) of the runs of equal values in a sorted array."""
    if sorted_keys.size == 0:
        return [], [], []
    cut = np.nonzero(np.diff(sorted_keys))[0] + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [sorted_keys.size]])
    return sorted_keys[starts], starts, ends


def profile_energy_j(t_s: np.ndarray, v_mps: np.ndarray, energy_fn: EnergyFn | None = None) -> float:
    """Energy of a speed trace in the same quasi-static model (trapezoid in time)."""
    f = energy_fn or _default_energy()
    t = np.asarray(t_s, float)
    v = np.asarray(v_mps, float)
    if t.size < 2:
        return 0.0
    a = np.gradient(v, t)
    p = np.asarray(f(v, a), float)
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)))


def drivability(t_s, v_mps, *, dead_mps2: float = 0.05, min_hold_s: float = 3.0) -> dict:
    """How oscillating a speed trace is: ``reversals_per_km`` (changes between accelerating and
    braking, each with |a| > ``dead_mps2``, not through a standstill) and ``quick_reversals``
    (those less than ``min_hold_s`` after the previous change: pulse-and-glide)."""
    t = np.asarray(t_s, float)
    v = np.asarray(v_mps, float)
    if t.size < 3:
        return {"reversals_per_km": 0.0, "quick_reversals": 0}
    a = np.diff(v) / np.diff(t)
    tm = 0.5 * (t[1:] + t[:-1])
    vm = 0.5 * (v[1:] + v[:-1])
    dist_km = float(np.sum(vm * np.diff(t))) / 1e3
    last_sign, last_t, rev, quick = 0, -math.inf, 0, 0
    for ai, ti, vi in zip(a, tm, vm):
        if vi < 0.3:
            last_sign = 0  # a stop resets
            continue
        s = 1 if ai > dead_mps2 else (-1 if ai < -dead_mps2 else 0)
        if s == 0:
            continue
        if last_sign and s != last_sign:
            rev += 1
            quick += (ti - last_t) < min_hold_s
        if s != last_sign:
            last_t = ti
        last_sign = s
    return {"reversals_per_km": rev / max(dist_km, 1e-9), "quick_reversals": int(quick)}


def optimal_profile(length_m: float, v0_mps: float, windows, t_max_s: float, *,
                    mu_w: float | Sequence[float] = (3e3, 15e3, 50e3), hold_stages: int = 0,
                    **kw) -> DpResult:
    """Minimum-energy trip of ``length_m`` from speed ``v0_mps`` at t = 0, arriving by
    ``t_max_s``, crossing each stop line (``windows``: [(position_m, [(start_s, end_s), ...])])
    inside a window. Returns the optimal trace at 1 s (``feasible=False`` if none exists).

    ``hold_stages`` > 0: the car holds its speed at least that many stages between accelerating
    and braking (the drivable benchmark, ``drivable_profile``); 0: unconstrained.

    Within one time bin, paths compete on energy + mu x exact time: comparing energy alone
    keeps the latest path of every bin and drifts the clock late stage by stage, which can
    make a tight trip time look infeasible. mu (W, about the power of a second of driving)
    is raised through ``mu_w`` until a trajectory is found; the first (lowest) that works is
    used. Keyword arguments go to the grid (see ``_optimal_profile``)."""
    mus = [mu_w] if isinstance(mu_w, (int, float)) else list(mu_w)
    res = None
    for mu in mus:
        res = _optimal_profile(length_m, v0_mps, windows, t_max_s, mu_w=float(mu),
                               hold_stages=int(hold_stages), **kw)
        if res.feasible:
            return res
    return res


def drivable_profile(length_m: float, v0_mps: float, windows, t_max_s: float, *,
                     limits: DrivableLimits | None = None, ds_m: float = 20.0, **kw) -> DpResult:
    """The drivable optimum (see the module docstring): ``optimal_profile`` with the planner's
    acceleration limits and the hold between accelerating and braking."""
    lim = limits or DrivableLimits()
    return optimal_profile(length_m, v0_mps, windows, t_max_s, a_max_mps2=lim.a_max_mps2,
                           b_max_mps2=lim.b_max_mps2, ds_m=ds_m,
                           hold_stages=lim.hold_stages(ds_m), **kw)


def _optimal_profile(length_m: float, v0_mps: float, windows: Sequence[tuple[float, Sequence[tuple[float, float]]]],
                     t_max_s: float, *, energy_fn: EnergyFn | None = None, v_lim_mps: float = 17.88,
                     a_max_mps2: float = 2.0, b_max_mps2: float = 3.0, ds_m: float = 10.0,
                     dv_mps: float = 0.5, dt_bin_s: float = 0.5, v_end_free: bool = True,
                     v_end_min_mps: float = 0.0, mu_w: float = 3000.0,
                     hold_stages: int = 0, dv_cruise_mps: float | None = None,
                     v_cruise_from_mps: float = 10.0) -> DpResult:
    """One DP pass with a fixed in-bin time price ``mu_w`` (W). ``v_end_min_mps``: the
    trip ends at least that fast (a benchmark of a trip that ends at speed must not brake
    to a stop at its end: see ``experiments.trips.dp_optimum``). ``dv_cruise_mps``: a finer
    speed step from ``v_cruise_from_mps`` up (the cruise speeds, where the grid's zig-zag shows)."""
    f = energy_fn or _default_energy()
    g = _make_grid(length_m, t_max_s, v_lim_mps, ds_m, dv_mps, dt_bin_s, dv_cruise_mps,
                   v_cruise_from_mps)
    mv = _make_moves(g, f, a_max_mps2, b_max_mps2)
    cl = _Classes.make(hold_stages)
    fw = _forward(g, mv, cl, _stage_windows(windows, g), v0_mps, mu_w)
    end = _best_end(fw, t_max_s, v_end_free, g.vg >= v_end_min_mps - 1e-9)
    if end is None:
        return DpResult(feasible=False, energy_j=np.inf, travel_time_s=np.inf, t_s=np.zeros(0),
                        v_mps=np.zeros(0), reason="no feasible trajectory within the windows")
    c, j, b, energy = end
    tt, vv = _retime(_backtrack(fw, g, c, j, b), g.ds_m)
    grid = np.arange(0.0, math.floor(tt[-1]) + 1.0, 1.0)
    return DpResult(feasible=True, energy_j=energy, travel_time_s=float(tt[-1]), t_s=grid,
                    v_mps=np.interp(grid, tt, vv))


# ---------------------------------------------------------------------- the grid and the moves
@dataclass(frozen=True)
class _Grid:
    n_st: int            # distance stages after the start
    ds_m: float          # stage length: the trip length / n_st
    vg: np.ndarray       # speed grid, m/s
    dt_bin_s: float
    bins: np.ndarray     # start time of each time bin, s


def _make_grid(length_m: float, t_max_s: float, v_lim_mps: float, ds_m: float, dv_mps: float,
               dt_bin_s: float, dv_cruise_mps: float | None = None,
               v_cruise_from_mps: float = 10.0) -> _Grid:
    n_st = int(math.ceil(length_m / ds_m))
    nt = int(math.ceil(t_max_s / dt_bin_s)) + 2
    vg = np.arange(0.0, v_lim_mps + 1e-9, dv_mps)
    if dv_cruise_mps:  # finer at cruise (the coarse grid's speeds stay in it)
        fine = np.arange(v_cruise_from_mps, v_lim_mps + 1e-9, dv_cruise_mps)
        vg = np.unique(np.round(np.concatenate([vg, fine]), 9))
    return _Grid(n_st=n_st, ds_m=length_m / n_st, vg=vg, dt_bin_s=dt_bin_s,
                 bins=np.arange(nt) * dt_bin_s)


@dataclass(frozen=True)
class _Moves:
    """A set of allowed moves between neighbouring stages (the same at every stage: constant
    ds), sorted by target speed."""
    src: np.ndarray        # speed index before the move
    dst: np.ndarray        # speed index after it (ascending)
    dur_s: np.ndarray
    cost_j: np.ndarray
    bin_steps: np.ndarray  # whole time bins in the move's duration
    groups: list           # (dst, start, end): the run of moves into each target speed
    p_idle_w: float        # power at standstill (waiting)

    def subset(self, keep: np.ndarray) -> "_Moves":
        src, dst = self.src[keep], self.dst[keep]  # still sorted by dst (stable filter)
        return _Moves(src=src, dst=dst, dur_s=self.dur_s[keep], cost_j=self.cost_j[keep],
                      bin_steps=self.bin_steps[keep],
                      groups=[(int(j), int(a), int(b)) for j, a, b in zip(*_groups(dst))],
                      p_idle_w=self.p_idle_w)


def _make_moves(g: _Grid, f: EnergyFn, a_max_mps2: float, b_max_mps2: float) -> _Moves:
    """Constant-acceleration moves within the limits; cost = trapezoid of the power x duration."""
    vi, vj = np.meshgrid(g.vg, g.vg, indexing="ij")
    acc = (vj ** 2 - vi ** 2) / (2.0 * g.ds_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        dur = np.where(vi + vj > 0, 2.0 * g.ds_m / (vi + vj), np.inf)
    ok = (acc <= a_max_mps2 + 1e-9) & (acc >= -b_max_mps2 - 1e-9) & np.isfinite(dur)
    p_i = np.asarray(f(vi, acc), float)
    p_j = np.asarray(f(vj, acc), float)
    cost = np.where(ok, 0.5 * (p_i + p_j) * np.where(np.isfinite(dur), dur, 0.0), np.inf)
    p_idle = float(np.asarray(f(np.zeros(1), np.zeros(1)), float)[0])
    src, dst = np.nonzero(ok)  # row-major: by source speed, then target speed
    order = np.argsort(dst, kind="stable")
    src, dst = src[order], dst[order]
    dur_m = dur[src, dst]
    return _Moves(src=src, dst=dst, dur_s=dur_m, cost_j=cost[src, dst],
                  bin_steps=np.floor(dur_m / g.dt_bin_s).astype(np.int64),
                  groups=[(int(j), int(a), int(b)) for j, a, b in zip(*_groups(dst))], p_idle_w=p_idle)


@dataclass(frozen=True)
class _Classes:
    """The DP's motion classes (the no-oscillation rule as state) and who may reach whom.

    ``free`` (class 0): the car may speed up or slow down next (the start, a standstill, past
    a stop line, or ``hold`` stages held after speeding up). ``up``: the last move sped up;
    ``held_k``: k stages held since (k < hold). ``braked``: it has slowed down since the last
    stop line or standstill: it may slow down further or hold, not speed up again before it
    passes a stop line or stops (a glide is never followed by a pulse). So between stop lines
    a trip accelerates, holds and brakes at most once each way round: no pulse-and-glide.
    ``rules``: (target class, moves "up" | "down" | "hold" | "all", source classes);
    ``line_reset``: the classes that become free at a stop line. Unconstrained (hold 0): one
    class, all moves."""

    n: int
    rules: tuple
    line_reset: tuple = ()

    @staticmethod
    def make(hold: int) -> "_Classes":
        if hold <= 0:
            return _Classes(n=1, rules=((0, "all", (0,)),))
        FREE, UP = 0, 1
        held = [2 + k for k in range(hold - 1)]  # held_1 .. held_{hold-1}
        BRAKED = 2 + hold - 1
        rules = [(UP, "up", (FREE, UP, *held)),
                 (BRAKED, "down", (FREE, BRAKED)),
                 (BRAKED, "hold", (BRAKED,)),
                 (FREE, "hold", (FREE, held[-1] if held else UP))]
        prev = UP
        for c in held:
            rules.append((c, "hold", (prev,)))
            prev = c
        return _Classes(n=BRAKED + 1, rules=tuple(rules), line_reset=(BRAKED,))


def _stage_windows(windows, g: _Grid) -> dict[int, list[tuple[float, float]]]:
    """The green windows of each stop line, by the stage nearest to it (the start excluded)."""
    masks: dict[int, list[tuple[float, float]]] = {}
    for pos, ws in windows:
        k = int(round(pos / g.ds_m))
        if 0 < k <= g.n_st:
            masks[k] = list(ws)
    return masks


# ---------------------------------------------------------------------- the forward pass
@dataclass(frozen=True)
class _Forward:
    J: np.ndarray          # energy at the last stage, (class, speed, time bin)
    T: np.ndarray          # exact arrival time at the last stage
    pred_c: np.ndarray     # (stage, class, speed, bin) -> class at the stage before
    pred_v: np.ndarray     # (stage, class, speed, bin) -> speed index at the stage before
    pred_b: np.ndarray     # (stage, class, speed, bin) -> time bin at the stage before
    wait_from: np.ndarray  # (stage, bin) -> at v = 0 (class free), waited since this bin (-1: no)


def _forward(g: _Grid, mv: _Moves, cl: _Classes, masks: dict[int, list[tuple[float, float]]],
             v0_mps: float, mu_w: float) -> _Forward:
    """Stage by stage, per class rule: the best source of the rule's classes per (speed, bin),
    then every move of the rule's kind from it (``_propagate``); then standstill (every class at
    v = 0 becomes free: a stop resets the no-oscillation rule), waiting and windows."""
    nv, nt, nc = g.vg.size, g.bins.size, cl.n
    sets = {"all": mv, "up": mv.subset(mv.dst > mv.src), "down": mv.subset(mv.dst < mv.src),
            "hold": mv.subset(mv.dst == mv.src)}
    J = np.full((nc, nv, nt), np.inf)
    T = np.full((nc, nv, nt), np.inf)
    i0 = int(np.argmin(np.abs(g.vg - v0_mps)))
    J[0, i0, 0] = 0.0
    T[0, i0, 0] = 0.0
    bdt = np.int16 if nt < 32000 else np.int32
    pred_c = np.zeros((g.n_st + 1, nc, nv, nt), dtype=np.int8)
    pred_v = np.zeros((g.n_st + 1, nc, nv, nt), dtype=np.int16)
    pred_b = np.zeros((g.n_st + 1, nc, nv, nt), dtype=bdt)
    wait_from = np.full((g.n_st + 1, nt), -1, dtype=np.int32)
    for k in range(1, g.n_st + 1):
        J2 = np.full((nc, nv, nt), np.inf)
        T2 = np.full((nc, nv, nt), np.inf)
        for target, kind, sources in cl.rules:
            if len(sources) == 1:
                Js, Ts, Cs = J[sources[0]], T[sources[0]], None
            else:
                Js, Ts, m = _merge(J, T, list(sources), mu_w)
                Cs = np.asarray(sources, dtype=np.int8)[m]
            if not np.isfinite(Js).any():
                continue
            Jt, Tt, PV, PB = _propagate(Js, Ts, sets[kind], g, mu_w)
            PC = np.full(PV.shape, sources[0], dtype=np.int8) if Cs is None else Cs[PV, PB]
            with np.errstate(invalid="ignore"):
                better = (Jt + mu_w * Tt) < (J2[target] + mu_w * T2[target])
            if not better.any():
                continue
            J2[target] = np.where(better, Jt, J2[target])
            T2[target] = np.where(better, Tt, T2[target])
            pred_v[k, target] = np.where(better, PV, pred_v[k, target])
            pred_b[k, target] = np.where(better, PB, pred_b[k, target])
            pred_c[k, target] = np.where(better, PC, pred_c[k, target])
        if nc > 1:  # standstill: every class becomes free
            _make_free(J2, T2, pred_c[k], pred_v[k], pred_b[k], range(1, nc), mu_w, rows=slice(0, 1))
        with np.errstate(invalid="ignore"):
            K0 = J2[0] + mu_w * T2[0]
        wait_from[k] = _wait_at_standstill(J2[0], T2[0], K0, mv.p_idle_w, g.bins, mu_w)
        if k in masks:
            for c in range(nc):
                J2[c], T2[c] = _inside_windows(J2[c], T2[c], masks[k])
            if cl.line_reset:  # past a stop line: braking no longer rules out speeding up
                _make_free(J2, T2, pred_c[k], pred_v[k], pred_b[k], cl.line_reset, mu_w,
                           rows=slice(1, None))
        J, T = np.where(np.isfinite(J2), J2, np.inf), T2
    return _Forward(J=J, T=T, pred_c=pred_c, pred_v=pred_v, pred_b=pred_b, wait_from=wait_from)


def _merge(J: np.ndarray, T: np.ndarray, classes: list, mu_w: float):
    """Per (speed, bin) the best of ``classes`` by key: (energy, time, index into classes)."""
    with np.errstate(invalid="ignore"):
        keys = J[classes] + mu_w * T[classes]
    m = np.argmin(keys, axis=0)
    return (np.take_along_axis(J[classes], m[None], 0)[0],
            np.take_along_axis(T[classes], m[None], 0)[0], m)


def _make_free(J2, T2, pc, pv, pb, classes, mu_w: float, rows) -> None:
    """Move the states of ``classes`` at the speeds ``rows`` (a slice) into class 0 (free),
    keeping the better by key, with their predecessors (in place)."""
    r = rows
    for c in classes:
        with np.errstate(invalid="ignore"):
            better = (J2[c, r] + mu_w * T2[c, r]) < (J2[0, r] + mu_w * T2[0, r])
        if better.any():
            J2[0, r] = np.where(better, J2[c, r], J2[0, r])
            T2[0, r] = np.where(better, T2[c, r], T2[0, r])
            pc[0, r] = np.where(better, pc[c, r], pc[0, r])
            pv[0, r] = np.where(better, pv[c, r], pv[0, r])
            pb[0, r] = np.where(better, pb[c, r], pb[0, r])
        J2[c, r], T2[c, r] = np.inf, np.inf


def _propagate(J: np.ndarray, T: np.ndarray, mv: _Moves, g: _Grid, mu_w: float):
    """Every move of ``mv`` from every (speed, bin) of (J, T): a move of duration d from bin s
    lands in bin s + floor(d / dt_bin) or the next one (the source time lies inside its bin);
    per move and arrival bin the source with the lowest key (energy + mu x exact time) is kept,
    then the best move into each target speed. Returns (energy, time, predecessor speed index,
    predecessor bin), each (speed, bin)."""
    nt = g.bins.size
    tb = np.arange(nt)
    rows = np.arange(mv.src.size)[:, None]
    tn = T[mv.src] + mv.dur_s[:, None]  # arrival time per (move, source bin)
    c = J[mv.src] + mv.cost_j[:, None]  # arrival energy
    key = c + mu_w * tn
    with np.errstate(invalid="ignore"):
        bn = np.floor(tn / g.dt_bin_s + 1e-9)
    best_key = np.full((mv.src.size, nt), np.inf)  # per (move, arrival bin)
    best_src = np.zeros((mv.src.size, nt), dtype=np.int64)
    for o in (0, 1):
        src = tb[None, :] - (mv.bin_steps + o)[:, None]
        okk = src >= 0
        srcc = np.where(okk, src, 0)
        kk = np.where(okk & (bn[rows, srcc] == tb[None, :]), key[rows, srcc], np.inf)
        better = kk < best_key
        best_key = np.where(better, kk, best_key)
        best_src = np.where(better, srcc, best_src)
    return _best_per_speed(c, tn, best_key, best_src, mv, g)


def _best_per_speed(c: np.ndarray, tn: np.ndarray, best_key: np.ndarray, best_src: np.ndarray, mv: _Moves,
                    g: _Grid):
    """Per target speed and arrival bin, the best of the moves into that speed. Returns (energy,
    time, predecessor speed index, predecessor bin), each (speed, bin)."""
    nv, nt = g.vg.size, g.bins.size
    tb = np.arange(nt)
    J2 = np.full((nv, nt), np.inf)
    T2 = np.full((nv, nt), np.inf)
    PV = np.zeros((nv, nt), dtype=np.int16)
    PB = np.zeros((nv, nt), dtype=np.int32)
    for j, a, b in mv.groups:
        blk = best_key[a:b]
        m = np.argmin(blk, axis=0)
        kmin = blk[m, tb]
        fin = np.isfinite(kmin)
        if not fin.any():
            continue
        prow = a + m
        sb = best_src[prow, tb]
        J2[j] = np.where(fin, c[prow, sb], np.inf)
        T2[j] = np.where(fin, tn[prow, sb], np.inf)
        PV[j] = np.where(fin, mv.src[prow], 0)
        PB[j] = np.where(fin, sb, 0)
    return J2, T2, PV, PB


def _wait_at_standstill(J2: np.ndarray, T2: np.ndarray, K2: np.ndarray, p_idle_w: float, bins: np.ndarray,
                        mu_w: float) -> np.ndarray:
    """Waiting at v = 0 from the best earlier stop: cost J(b') + P_idle (t_b - T(b')). Where that
    beats arriving in bin b, it replaces the speed-0 row of ``J2`` / ``T2`` (in place). Returns
    per bin the bin waited from (-1: no wait)."""
    tb = np.arange(bins.size)
    with np.errstate(invalid="ignore"):
        base = np.where(np.isfinite(J2[0]), J2[0] - p_idle_w * T2[0], np.inf)
    pref = np.minimum.accumulate(base)
    arg = np.maximum.accumulate(np.where(base <= pref, tb, 0))
    wait_cost = np.full(bins.size, np.inf)
    wait_cost[1:] = pref[:-1] + p_idle_w * bins[1:]
    wait_arg = np.full(bins.size, -1)
    wait_arg[1:] = arg[:-1]
    take = (wait_cost + mu_w * bins) < K2[0]
    take &= np.isfinite(wait_cost)
    J2[0] = np.where(take, wait_cost, J2[0])
    T2[0] = np.where(take, bins, T2[0])
    return np.where(take, wait_arg, -1)


def _inside_windows(J2: np.ndarray, T2: np.ndarray, ws: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Only the states whose time lies in one of the stop line's windows survive."""
    inside = np.zeros_like(T2, dtype=bool)
    for a0, a1 in ws:
        inside |= (T2 >= a0) & (T2 <= a1)
    return np.where(inside, J2, np.inf), np.where(inside, T2, np.inf)


# ---------------------------------------------------------------------- the optimal path
def _best_end(fw: _Forward, t_max_s: float, v_end_free: bool,
              speed_ok: np.ndarray) -> tuple[int, int, int, float] | None:
    """The cheapest final state on time (at standstill unless ``v_end_free``; at a speed
    where ``speed_ok``): (class, speed index, bin, energy), or None."""
    Tok = np.where(fw.T <= t_max_s + 1e-9, fw.J, np.inf)
    if not v_end_free:
        Tok[:, 1:] = np.inf
    Tok[:, ~speed_ok] = np.inf
    if not np.isfinite(Tok).any():
        return None
    c, j, b = np.unravel_index(int(np.argmin(Tok)), Tok.shape)
    return int(c), int(j), int(b), float(Tok[c, j, b])


def _backtrack(fw: _Forward, g: _Grid, c: int, j: int, b: int) -> list[tuple[float | None, float]]:
    """The optimal path from the start, one point per stage, with the waits expanded: (t, v),
    where t is the end of a wait at standstill, or None for a move (its time follows from the
    speeds)."""
    pts = []  # in reverse
    k = g.n_st
    while k > 0:
        while j == 0 and c == 0 and fw.wait_from[k, b] >= 0:
            pts.append((g.bins[b], 0.0))
            b = int(fw.wait_from[k, b])
        pts.append((None, g.vg[j]))
        c, j, b = int(fw.pred_c[k, c, j, b]), int(fw.pred_v[k, c, j, b]), int(fw.pred_b[k, c, j, b])
        k -= 1
    pts.append((0.0, g.vg[j]))
    pts.reverse()
    return pts


def _retime(pts: list[tuple[float | None, float]], ds_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Times from the speeds (constant acceleration over each stage) and the recorded waits."""
    t = 0.0
    prev_v = pts[0][1]
    t_list, v_list = [0.0], [prev_v]
    for tw, v in pts[1:]:
        if tw is not None:  # waiting at standstill until tw
            t = max(t, tw)
            t_list.append(t)
            v_list.append(0.0)
            prev_v = 0.0
            continue
        t += 2.0 * ds_m / max(prev_v + v, 1e-9)
        t_list.append(t)
        v_list.append(v)
        prev_v = v
    return np.asarray(t_list), np.asarray(v_list)
