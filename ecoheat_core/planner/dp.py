"""Optimal benchmark: dynamic programming over distance x speed x time.

State at distance stage k (``ds_m`` apart): speed (grid ``dv_mps``) and arrival time (bins of
``dt_bin_s``; each bin keeps its best exact time, so times do not drift with rounding). A move
between stages is constant acceleration ``a = (v2^2 - v1^2) / (2 ds)`` within the limits; its
cost is the plant's fuel-equivalent power (``ecoheat_core.vehicle.quasistatic.fuel_power_w``,
trapezoid over the move) times its duration. At standstill the car may wait (idle power per
second). At each stop line the time must lie in one of that intersection's green windows (the
same queue-aware windows the planner uses, here with perfect hindsight of the recorded queue
estimates). The trip time is matched: arrival no later than ``t_max_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

EnergyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _default_energy() -> EnergyFn:
    from ecoheat_core.vehicle.quasistatic import fuel_power_w
    return fuel_power_w


@dataclass(frozen=True, kw_only=True)
class DpResult:
    feasible: bool
    energy_j: float          # in the DP's own (quasi-static) model
    travel_time_s: float
    t_s: np.ndarray          # 1 s grid from 0
    v_mps: np.ndarray
    reason: str = ""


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


def optimal_profile(length_m: float, v0_mps: float, windows, t_max_s: float, *,
                    mu_w: float | Sequence[float] = (3e3, 15e3, 50e3), **kw) -> DpResult:
    """Minimum-energy trip of ``length_m`` from speed ``v0_mps`` at t = 0, arriving by
    ``t_max_s``, crossing each stop line (``windows``: [(position_m, [(start_s, end_s), ...])])
    inside a window. Returns the optimal trace at 1 s (``feasible=False`` if none exists).

    Within one time bin, paths compete on energy + mu x exact time: comparing energy alone
    keeps the latest path of every bin and drifts the clock late stage by stage, which can
    make a tight trip time look infeasible. mu (W, about the power of a second of driving)
    is raised through ``mu_w`` until a trajectory is found; the first (lowest) that works is
    used. Keyword arguments go to the grid (see ``_optimal_profile``)."""
    mus = [mu_w] if isinstance(mu_w, (int, float)) else list(mu_w)
    res = None
    for mu in mus:
        res = _optimal_profile(length_m, v0_mps, windows, t_max_s, mu_w=float(mu), **kw)
        if res.feasible:
            return res
    return res


def _optimal_profile(length_m: float, v0_mps: float, windows: Sequence[tuple[float, Sequence[tuple[float, float]]]],
                    t_max_s: float, *, energy_fn: EnergyFn | None = None, v_lim_mps: float = 17.88,
                    a_max_mps2: float = 2.0, b_max_mps2: float = 3.0, ds_m: float = 10.0,
                    dv_mps: float = 0.5, dt_bin_s: float = 0.5, v_end_free: bool = True,
                    mu_w: float = 3000.0) -> DpResult:
    """One DP pass with a fixed in-bin time price ``mu_w`` (W)."""
    f = energy_fn or _default_energy()
    n_st = int(math.ceil(length_m / ds_m))
    ds = length_m / n_st
    vg = np.arange(0.0, v_lim_mps + 1e-9, dv_mps)
    nv = vg.size
    nt = int(math.ceil(t_max_s / dt_bin_s)) + 2
    INF = np.inf
    # Transition tables (independent of the stage: constant ds).
    vi, vj = np.meshgrid(vg, vg, indexing="ij")
    acc = (vj ** 2 - vi ** 2) / (2.0 * ds)
    with np.errstate(divide="ignore", invalid="ignore"):
        dur = np.where(vi + vj > 0, 2.0 * ds / (vi + vj), INF)
    ok = (acc <= a_max_mps2 + 1e-9) & (acc >= -b_max_mps2 - 1e-9) & np.isfinite(dur)
    p_i = np.asarray(f(vi, acc), float)
    p_j = np.asarray(f(vj, acc), float)
    cost = np.where(ok, 0.5 * (p_i + p_j) * np.where(np.isfinite(dur), dur, 0.0), INF)
    p_idle = float(np.asarray(f(np.zeros(1), np.zeros(1)), float)[0])
    pairs = [(i, j) for i in range(nv) for j in range(nv) if ok[i, j]]
    # Window mask per stage.
    masks: dict[int, list[tuple[float, float]]] = {}
    for pos, ws in windows:
        k = int(round(pos / ds))
        if 0 < k <= n_st:
            masks[k] = list(ws)
    J = np.full((nv, nt), INF)
    T = np.full((nv, nt), INF)
    i0 = int(np.argmin(np.abs(vg - v0_mps)))
    J[i0, 0] = 0.0
    T[i0, 0] = 0.0
    bins = np.arange(nt) * dt_bin_s
    pred_v = np.zeros((n_st + 1, nv, nt), dtype=np.int16)
    pred_b = np.zeros((n_st + 1, nv, nt), dtype=np.int32)
    wait_from = np.full((n_st + 1, nt), -1, dtype=np.int32)  # waited at v=0 since bin
    # Pairs grouped by target speed, as arrays (vectorised over pairs and time bins).
    pi = np.array([i for i, j in pairs], dtype=np.int64)
    pj = np.array([j for i, j in pairs], dtype=np.int64)
    order = np.argsort(pj, kind="stable")
    pi, pj = pi[order], pj[order]
    pd = dur[pi, pj]
    pc = cost[pi, pj]
    ps = np.floor(pd / dt_bin_s).astype(np.int64)
    groups = [(int(j), int(a), int(b)) for j, a, b in zip(*_groups(pj))]
    tb = np.arange(nt)
    rows = np.arange(pi.size)[:, None]
    for k in range(1, n_st + 1):
        Jsrc, Tsrc = J[pi], T[pi]
        tn = Tsrc + pd[:, None]
        c = Jsrc + pc[:, None]
        key = c + mu_w * tn
        with np.errstate(invalid="ignore"):
            bn = np.floor(tn / dt_bin_s + 1e-9)
        best_key = np.full((pi.size, nt), INF)
        best_src = np.zeros((pi.size, nt), dtype=np.int64)
        for o in (0, 1):
            src = tb[None, :] - (ps + o)[:, None]
            okk = src >= 0
            srcc = np.where(okk, src, 0)
            kk = np.where(okk & (bn[rows, srcc] == tb[None, :]), key[rows, srcc], INF)
            better = kk < best_key
            best_key = np.where(better, kk, best_key)
            best_src = np.where(better, srcc, best_src)
        J2 = np.full((nv, nt), INF)
        T2 = np.full((nv, nt), INF)
        K2 = np.full((nv, nt), INF)
        PV = np.zeros((nv, nt), dtype=np.int16)
        PB = np.zeros((nv, nt), dtype=np.int32)
        for j, a, b in groups:
            blk = best_key[a:b]
            m = np.argmin(blk, axis=0)
            kmin = blk[m, tb]
            fin = np.isfinite(kmin)
            if not fin.any():
                continue
            prow = a + m
            sb = best_src[prow, tb]
            K2[j] = kmin
            J2[j] = np.where(fin, c[prow, sb], INF)
            T2[j] = np.where(fin, tn[prow, sb], INF)
            PV[j] = np.where(fin, pi[prow], 0)
            PB[j] = np.where(fin, sb, 0)
        # Waiting at standstill from the best earlier stop: cost J(b') + P_idle (t_b - T(b')).
        with np.errstate(invalid="ignore"):
            base = np.where(np.isfinite(J2[0]), J2[0] - p_idle * T2[0], INF)
        pref = np.minimum.accumulate(base)
        arg = np.maximum.accumulate(np.where(base <= pref, tb, 0))
        wait_cost = np.full(nt, INF)
        wait_cost[1:] = pref[:-1] + p_idle * bins[1:]
        wait_arg = np.full(nt, -1)
        wait_arg[1:] = arg[:-1]
        take = (wait_cost + mu_w * bins) < K2[0]
        take &= np.isfinite(wait_cost)
        J2[0] = np.where(take, wait_cost, J2[0])
        T2[0] = np.where(take, bins, T2[0])
        wait_from[k] = np.where(take, wait_arg, -1)
        if k in masks:
            inside = np.zeros_like(T2, dtype=bool)
            for a0, a1 in masks[k]:
                inside |= (T2 >= a0) & (T2 <= a1)
            J2 = np.where(inside, J2, INF)
            T2 = np.where(inside, T2, INF)
        J, T = np.where(np.isfinite(J2), J2, INF), T2
        pred_v[k], pred_b[k] = PV, PB
    Tok = np.where(T <= t_max_s + 1e-9, J, INF)
    if not v_end_free:
        Tok[1:] = INF
    if not np.isfinite(Tok).any():
        return DpResult(feasible=False, energy_j=INF, travel_time_s=INF, t_s=np.zeros(0),
                        v_mps=np.zeros(0), reason="no feasible trajectory within the windows")
    j, b = np.unravel_index(int(np.argmin(Tok)), Tok.shape)
    energy = float(Tok[j, b])
    # Backtrack (stage, v index, bin), expanding waits.
    pts = []  # (t, v) points in reverse
    k = n_st
    while k > 0:
        while j == 0 and wait_from[k, b] >= 0:
            pts.append((bins[b], 0.0))
            b = int(wait_from[k, b])
        pts.append((None, vg[j]))
        i, bp = int(pred_v[k, j, b]), int(pred_b[k, j, b])
        j, b = i, bp
        k -= 1
    pts.append((0.0, vg[j]))
    pts.reverse()
    # Rebuild times from speeds (distance stages) and the recorded waits.
    t_list, v_list = [], []
    t = 0.0
    prev_v = pts[0][1]
    t_list.append(0.0)
    v_list.append(prev_v)
    for tw, v in pts[1:]:
        if tw is not None:  # waiting at standstill until tw
            t = max(t, tw)
            t_list.append(t)
            v_list.append(0.0)
            prev_v = 0.0
            continue
        t += 2.0 * ds / max(prev_v + v, 1e-9)
        t_list.append(t)
        v_list.append(v)
        prev_v = v
    tt = np.asarray(t_list)
    vv = np.asarray(v_list)
    grid = np.arange(0.0, math.floor(tt[-1]) + 1.0, 1.0)
    return DpResult(feasible=True, energy_j=energy, travel_time_s=float(tt[-1]), t_s=grid,
                    v_mps=np.interp(grid, tt, vv))
