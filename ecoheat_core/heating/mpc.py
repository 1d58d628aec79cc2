"""Eco-heating MPC (SAE 2021-01-0435), solved with OSQP 1.x at 1 Hz.

Paper mode::

    min_{m_bl, T_sp}  sum_i (P_DAHP(i|k) - beta(v(i|k)) * P_targ)^2      i = 0..N-1, dt = 1 s
    P_DAHP = c_p (T_ain(T_sp, T_cl) - T_amb) m_bl,  T_cl(i|k) = T_cl(k) (held over the horizon)
    18 C <= T_sp <= 24 C,  m_bl(10 %) <= m_bl <= m_bl(70 %)  (blower map, monotonic)

Nonlinearity (T_ain x m_bl): exact change of variables. The QP is posed in (m_bl, P) instead of
(m_bl, T_sp). With the coolant given, ``d(T_sp) = T_ain - T_amb`` is a scalar function of T_sp whose
range over [18, 24] C is [d_lo, d_hi], so ``T_sp in [18, 24]`` <=> ``d_lo m <= P / c_p <= d_hi m``:
two constraints linear in (m, P) (m > 0). The cost is quadratic in P. After the solve,
``T_sp = d^-1(P / (c_p m))`` inverts exactly (closed form, also for a3 != 0). So the QP *is* the
nonlinear problem, not an approximation of it; the bench checks this against scipy.

The paper's cost is degenerate (any (m, T_sp) with the same P is optimal), so a small tie-break
pulls the flow to ``m_base * sqrt(beta)``: the requested change in power is split evenly (in log
terms) between blower flow and vent temperature; with beta = 1 the baseline inputs come out
exactly. Optional move smoothing (on by default, weights below): the car's occupants hear and feel
blower steps, and it lets the preview act ahead of a speed change.

Predictive mode (beyond the paper): coolant and cabin temperatures become predicted states, from an
*estimated* model (``coolant_model.py``: engine-on logic and heat balance identified from
VehicleState logs; the cabin driven by the vent air's enthalpy c_p m (T_ain - T_cab), linearized
at the last cabin forecast). Cost: track P_targ (beta = 1 unless asked), keep the heat delivered
over the horizon equal to the baseline's plus the trip's heat debt (energy-parity term on an
auxiliary e = sum_i P_i, so heat is shifted, not dropped, and what was held back is repaid),
soft keep coolant >= engine-on threshold + margin (with a reserve for the rest of a stop whose
expected length comes from the planner's preview: its departure window, else the first moving
sample of a longer preview). The cabin air has an absolute floor (``comfort.json``'s 18 C plus a
model margin), hard: capped by what the most heat can reach, so the QP is always feasible.
Only the coolant-dependent T_sp bounds of future steps are linearized: they use the previous
solution's coolant forecast (shifted); the applied first move uses the measured coolant, so it is
exact.

The QP is built once per controller; each tick updates q, l, u and the values of A (fixed sparsity).
Any failure (solver status, including the iteration cap; NaN, stale or invalid input, exception)
returns the constant baseline command (``constant.baseline_command``) flagged
``mode="fallback", valid=False`` with a reason; never raises.

Deterministic: the compute budget is OSQP's iteration cap (``MpcSettings.max_iter``), never the
wall clock, so a replay on any machine gives the same commands. Wall time is only measured
(``solve_ms``, ``overrun_count`` against ``time_budget_ms``) for the logs and the bench.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.optimize import minimize

from ecoheat_core.checks import finite
from ecoheat_core.energy import CP_AIR_J_PER_KGK
from ecoheat_core.heating.beta import BetaTable, load_beta_table
from ecoheat_core.heating.comfort import default_params
from ecoheat_core.heating.constant import (
    BASELINE_TSP_C,
    BASELINE_W_BL_PCT,
    baseline_command,
)
from ecoheat_core.heating.coolant_model import load_coolant_model
from ecoheat_core.heating.models import HvacModels, TainModel, load_hvac_models
from ecoheat_core.preview import MPC_HORIZON_N
from ecoheat_core.types import HvacCommand, SpeedPreview, VehicleState

INF = np.inf


@dataclass(frozen=True, kw_only=True)
class MpcSettings:
    """Tunables (weights are on normalized units: P / p_scale_w, m / m_scale_kgps)."""

    horizon_n: int = MPC_HORIZON_N  # the paper's N_p = 30 s
    dt_s: float = 1.0  # the paper's sampling time
    tsp_min_c: float = 18.0  # the paper's limits
    tsp_max_c: float = 24.0
    w_bl_min_pct: float = 10.0
    w_bl_max_pct: float = 70.0
    p_scale_w: float = 1000.0  # normalization of P (kW order)
    m_scale_kgps: float = 0.1  # normalization of the flow
    w_flow_tiebreak: float = 1e-3  # small: only picks among (m, T_sp) with equal P
    w_move_power: float = 0.3  # smoothing of P moves (per step, normalized)
    w_move_flow: float = 0.3  # smoothing of flow moves (blower noise)
    # predictive mode
    # highest setpoint of the predictive mode. BASELINE_TSP_C (23) would never make a heat
    # request that constant heating would not make at the same cabin temperature (the car's
    # climate control asks for engine heat from setpoint vs cabin), but it costs the heat parity:
    # the suite at 23 C had 25 of 69 pairs at parity against 49 of 69 at 24 C, so 24 C is kept
    tsp_max_predictive_c: float = 24.0
    coolant_margin_c: float = 3.0  # above the estimated engine-on threshold
    w_coolant_slack: float = 20.0  # per C^2 below threshold + margin (heat parity comes first)
    stop_reserve_s: float = 60.0  # preview ends at a standstill and no departure is known: keep
    # heat for this much more stop (a departure from the planner's preview replaces it)
    stop_reserve_max_s: float = 240.0  # a predicted stop longer than this is held at this
    w_energy_parity: float = 5.0  # on (sum_i (P_i - P_targ) / p_scale - debt)^2: a uniform
    # horizon deficit costs ~15x the per-step tracking, so heat is shifted in time, not dropped
    cabin_floor_c: float | None = None  # absolute cabin-air floor; None: comfort.json's floor_c
    floor_margin_c: float = 0.5  # the cabin model aims this far above the floor (model error)
    floor_reach_backoff_c: float = 0.5  # below what the most heat reaches: strictly feasible
    # ... growing to this where the floor is out of reach (a cold cabin after a cold start): with
    # 0.5 C there OSQP's iteration cap was reached for ~21 s of each 540 s cold-start city trip
    # at -2 C (coolant ~20 C, where the identified T_ain regression is nearly flat in T_sp; the
    # flagged baseline then); with 1.0 C, none
    floor_reach_backoff_cold_c: float = 1.0
    comfort_hi_c: float = 25.0  # above: soft (constant heating itself overheats mild days)
    w_cabin_slack: float = 2.0  # per C^2 above comfort_hi_c
    predictive_use_beta: bool = False
    repay_energy_debt: bool = True  # predictive: owe the cabin the heat held back (E_DAHE parity)
    debt_repay_share: float = 1.0  # at most this share of the horizon's baseline heat per plan
    repay_surplus: bool = False  # also hold back heat delivered ahead of the baseline (eco-bank)
    # solver
    eps: float = 1e-5  # paper mode (60 variables): tight, for the 1 % reference agreement
    eps_predictive: float = 1e-4  # predictive mode (210 variables): cheaper; states are soft
    # The compute budget, deterministic: OSQP's iteration cap (no wall-clock limit anywhere; the
    # cap reached is a solver status, hence the flagged baseline, the same on every machine).
    # 4000, from the measured counts (iterations_log; check_termination = 5, warm start):
    # closed loop on the bench's eco-heating trip, 11 ambients x 424 solves per mode: max 210
    # (paper) / 235 (predictive), p99 105 / 125; stress test of random coolant, ambient and
    # preview jumps every tick (test_bounds_never_violated, 30 seeds x 120 solves): paper max
    # 1890, p99.9 1261; predictive (10 seeds) max 830. 4000 is ~2x that worst case and ~17x the
    # closed-loop one, and its cost stays inside the old 50 ms wall budget: 1.7 us (paper) and
    # 5.4 us (predictive) of CPU per iteration on the 2-core Xeon dev box -> <= ~7 / ~22 ms.
    max_iter: int = 4000
    # wall time above this is only counted (overrun_count), never acted on
    time_budget_ms: float = 50.0
    stale_after_s: float = 2.0  # t_s older than this vs the last state: stale


@dataclass(frozen=True, kw_only=True)
class _Problem:
    """One tick's QP data (q and A's values; l and u are the controller's, updated in place) and
    what turning its solution into a command needs."""

    tcl0: float  # measured coolant, C
    tamb: float  # ambient, C
    p_targ: float  # the baseline's P_DAHP at this coolant / ambient, W
    beta: np.ndarray  # beta per step
    q: np.ndarray
    a_vals: np.ndarray  # A's values in CSC order


class TspInverter:
    """``d(T_sp) = T_ain(T_sp, T_cl) - T_amb`` on [lo, hi]: its range and its exact inverse."""

    def __init__(self, tain: TainModel, lo_c: float, hi_c: float) -> None:
        self.tain, self.lo, self.hi = tain, lo_c, hi_c

    def coeffs(self, coolant_c, ambient_c: float):
        """``d = a T_sp^2 + b T_sp + c``: (a, b, c), from ``TainModel.tsp_poly`` (scalar or array
        coolant)."""
        a, b, c = self.tain.tsp_poly(coolant_c)
        return a, b, c - ambient_c

    def d_range(self, coolant_c, ambient_c: float):
        """(min, max) of d over [lo, hi]; floats for a scalar coolant, arrays for an array."""
        a, b, c = self.coeffs(coolant_c, ambient_c)
        a, b, c = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(c, float))
        lo, hi = self.lo, self.hi
        v_lo, v_hi = a * lo * lo + b * lo + c, a * hi * hi + b * hi + c
        d_min, d_max = np.minimum(v_lo, v_hi), np.maximum(v_lo, v_hi)
        curved = np.abs(a) > 1e-12
        if np.any(curved):  # the vertex, where inside (lo, hi)
            with np.errstate(divide="ignore", invalid="ignore"):
                xv = np.where(curved, -b / (2 * np.where(curved, a, 1.0)), lo)
            inside = curved & (lo < xv) & (xv < hi)
            v_v = a * xv * xv + b * xv + c
            d_min = np.where(inside, np.minimum(d_min, v_v), d_min)
            d_max = np.where(inside, np.maximum(d_max, v_v), d_max)
        if d_min.ndim == 0:
            return float(d_min), float(d_max)
        return d_min, d_max

    def tsp_for(self, d: float, coolant_c: float, ambient_c: float) -> float:
        """T_sp in [lo, hi] with d(T_sp) = d (the nearest feasible one if d is out of range)."""
        a, b, c = self.coeffs(coolant_c, ambient_c)
        if abs(a) < 1e-12:
            if abs(b) < 1e-12:
                return min(max(BASELINE_TSP_C, self.lo), self.hi)
            x = (d - c) / b
        else:
            disc = b * b - 4 * a * (c - d)
            if disc < 0:
                x = -b / (2 * a)
            else:
                r = math.sqrt(disc)
                roots = [(-b + r) / (2 * a), (-b - r) / (2 * a)]
                x = min(roots, key=lambda z: max(self.lo - z, z - self.hi, 0.0))
        return min(max(x, self.lo), self.hi)


class EcoHeatingMPC:
    """Eco-heating MPC; ``command`` at 1 Hz. See the module docstring for the formulation."""

    def __init__(self, *, mode: str = "paper", models: HvacModels | None = None,
                 beta: BetaTable | None = None, settings: MpcSettings | None = None,
                 coolant_model=None) -> None:
        if mode not in ("paper", "predictive"):
            raise ValueError(f"EcoHeatingMPC: unknown mode {mode!r} (paper | predictive)")
        self.mode = mode
        self.models = models if models is not None else load_hvac_models()
        self.beta_table = beta if beta is not None else load_beta_table()
        self.s = settings or MpcSettings()
        if mode == "predictive":
            if coolant_model is None:
                coolant_model = load_coolant_model()
        self.coolant_model = coolant_model
        s = self.s
        self.n = s.horizon_n
        bl = self.models.blower
        self.m_min = bl.flow_kgps(s.w_bl_min_pct)
        self.m_max = bl.flow_kgps(s.w_bl_max_pct)
        self.m_base = bl.flow_kgps(BASELINE_W_BL_PCT)
        tsp_hi = s.tsp_max_c if mode == "paper" else min(s.tsp_max_c, s.tsp_max_predictive_c)
        self.inv = TspInverter(self.models.tain, s.tsp_min_c, tsp_hi)
        self.name = "eco" if mode == "paper" else "eco-predictive"
        # diagnostics (read by loggers after each command)
        self.beta = float("nan")
        self.p_dahp_targ_w = float("nan")
        self.p_dahp_pred_w = float("nan")
        self.solve_ms = float("nan")
        self.overrun_count = 0  # solves over time_budget_ms of wall time: counted, never acted on
        self.iterations = 0
        self.status = ""
        self.fallback = False
        self.fallback_count = 0
        self.fallback_reasons: dict[str, int] = {}
        self.reason = ""
        self.coolant_forecast_c: np.ndarray | None = None
        self.cabin_forecast_c: np.ndarray | None = None
        self.solve_ms_log: list[float] = []
        self.solve_cpu_ms_log: list[float] = []  # CPU time: excludes preemption on a busy machine
        self.solve_cpu_ms = float("nan")
        self.iterations_log: list[int] = []
        self.bad_preview_count = 0  # previews with non-finite speeds or stop times (ignored)
        self.stop_reserve_used_s = 0.0
        self._last_t_s: float | None = None
        self._build()
        self.reset()

    # ------------------------------------------------------------------ QP structure
    def _build(self) -> None:
        """Index layout, constant Hessian, A sparsity; then the OSQP setup (once)."""
        s, n = self.s, self.n
        pred = self.mode == "predictive"
        blocks = ["m", "p"] + (["tcl", "tcab", "scl", "shi"] if pred else [])
        self.ix = {b: np.arange(k * n, (k + 1) * n) for k, b in enumerate(blocks)}
        nx = n * len(blocks)
        if pred:  # one more variable: the horizon's heat, e = sum_i p_i (keeps P's Hessian banded)
            self.ie = nx
            nx += 1
        self.nx = nx
        # Hessian (upper triangle, 1/2 x'Px): constant
        dmat = sp.diags([np.ones(n), -np.ones(n - 1)], [0, -1], shape=(n, n), format="csc")
        dtd = (dmat.T @ dmat).tocsc()
        eye = sp.eye(n, format="csc")
        hp = 2.0 * (eye + s.w_move_power * dtd)
        hm = 2.0 * (s.w_flow_tiebreak * eye + s.w_move_flow * dtd)
        parts = [hm, hp]
        if pred:
            z = sp.csc_matrix((n, n))
            parts += [z, z, 2.0 * s.w_coolant_slack * eye, 2.0 * s.w_cabin_slack * eye,
                      sp.csc_matrix([[2.0 * s.w_energy_parity]])]
        self.P = sp.triu(sp.block_diag(parts, format="csc"), format="csc")
        # A: triplets in a fixed order, values filled per step through _a_values()
        rows, cols = [], []
        self._arow = 0

        def add(rr, cc):
            rows.extend(rr)
            cols.extend(cc)

        def new_rows(k):
            r = np.arange(self._arow, self._arow + k)
            self._arow += k
            return r

        im, ipw = self.ix["m"], self.ix["p"]
        self.r_mbox = new_rows(n)
        add(self.r_mbox, im)
        self.r_lo = new_rows(n)
        add(self.r_lo, im)
        add(self.r_lo, ipw)
        self.r_hi = new_rows(n)
        add(self.r_hi, im)
        add(self.r_hi, ipw)
        if pred:
            itc, itb = self.ix["tcl"], self.ix["tcab"]
            self.r_cl = new_rows(n)  # coolant dynamics (equality)
            add(self.r_cl, itc)
            add(self.r_cl[1:], itc[:-1])
            add(self.r_cl, ipw)
            self.r_cb = new_rows(n)  # cabin dynamics (equality), vent enthalpy linearized
            add(self.r_cb, itb)
            add(self.r_cb[1:], itb[:-1])
            add(self.r_cb, ipw)
            add(self.r_cb, im)
            self.r_clmin = new_rows(n)  # coolant >= threshold + margin (soft)
            add(self.r_clmin, itc)
            add(self.r_clmin, self.ix["scl"])
            self.r_cblo = new_rows(n)  # cabin >= the absolute floor (hard, feasible by design)
            add(self.r_cblo, itb)
            self.r_cbhi = new_rows(n)  # cabin <= comfort_hi (soft)
            add(self.r_cbhi, itb)
            add(self.r_cbhi, self.ix["shi"])
            self.r_slack = new_rows(2 * n)
            add(self.r_slack, np.r_[self.ix["scl"], self.ix["shi"]])
            self.r_esum = new_rows(1)  # e - sum_i p_i = 0
            add(np.repeat(self.r_esum, n + 1), np.r_[ipw, self.ie])
        self.nrows = self._arow
        self._rows, self._cols = np.asarray(rows), np.asarray(cols)
        tag = np.arange(1, len(rows) + 1, dtype=float)
        a_tag = sp.csc_matrix((tag, (self._rows, self._cols)), shape=(self.nrows, nx))
        self._perm = a_tag.data.astype(int) - 1  # CSC data position -> triplet index
        self._a_shape = (self.nrows, nx)
        if pred:
            self._a_pred_values = self._predictive_a_constant()
            self._cabin_rise_k = np.full(n, 20.0)  # T_cab - T_amb per step (set every tick)
        vals = self._a_values(np.full(n, 1.0), np.full(n, 2.0))
        self.A = sp.csc_matrix((vals[self._perm], a_tag.indices, a_tag.indptr), shape=self._a_shape)
        self.l = np.full(self.nrows, -INF)
        self.u = np.full(self.nrows, INF)
        self.q = np.zeros(nx)
        self.solver = osqp.OSQP()
        eps = s.eps if not pred else s.eps_predictive
        # no time_limit (OSQP's default: none): the budget is max_iter only. rho adaptation pinned
        # to OSQP 1.x's iteration-based default (every 50 iterations), never the time-based mode
        self.solver.setup(self.P, self.q, self.A, self.l, self.u, verbose=False, warm_starting=True,
                          polishing=False, eps_abs=eps, eps_rel=eps, max_iter=s.max_iter,
                          check_termination=5, adaptive_rho=1, adaptive_rho_interval=50)

    def _a_values(self, d_lo: np.ndarray, d_hi: np.ndarray) -> np.ndarray:
        """A's triplet values in build order, for per-step vent-temperature rise ranges (K)."""
        s, n = self.s, self.n
        c = CP_AIR_J_PER_KGK * s.m_scale_kgps / s.p_scale_w  # P/p_scale per (m/m_scale * K)
        v = [np.ones(n), -c * d_lo, np.ones(n), -c * d_hi, np.ones(n)]
        if self.mode == "predictive":
            v += self._a_pred_values[:6]
            # cabin row: Q_vent = P - c_p m (T_cab - T_amb), T_cab from the last forecast
            cm = self.coolant_model
            v.append(s.dt_s * cm.cabin_k_per_j * CP_AIR_J_PER_KGK * s.m_scale_kgps
                     * np.asarray(self._cabin_rise_k, dtype=float) * np.ones(n))
            v += self._a_pred_values[6:]
        return np.concatenate(v)

    def _predictive_a_constant(self) -> list:
        """The predictive rows' A values (they do not change from tick to tick)."""
        s, n, cm = self.s, self.n, self.coolant_model
        dt = s.dt_s
        return [np.ones(n), -(1.0 - cm.loss_per_s * dt) * np.ones(n - 1),
                dt * cm.heater_k_per_j * s.p_scale_w * np.ones(n),
                np.ones(n), -(1.0 - cm.cabin_loss_per_s * dt) * np.ones(n - 1),
                -dt * cm.cabin_k_per_j * s.p_scale_w * np.ones(n),
                np.ones(n), np.ones(n),  # coolant floor: tcl + scl
                np.ones(n),  # cabin floor: tcab
                np.ones(n), -np.ones(n),  # cabin upper: tcab - shi
                np.ones(2 * n),  # slacks >= 0
                np.r_[-np.ones(n), 1.0]]  # e - sum p = 0

    def reset(self) -> None:
        """Forget the receding state (start of a trip)."""
        self._prev_m = self.m_base
        self._prev_p = None  # previous P / P_targ (None: 1)
        self._energy_debt_j = 0.0
        self.energy_debt_mj = 0.0
        self._last_t_s = None
        self._last_x = None
        self.coolant_forecast_c = None
        self.cabin_forecast_c = None

    def diagnostics(self) -> dict:
        """The last tick's figures, JSON-ready (for TickOutput.diagnostics / logging)."""
        d = {"mode": self.name, "beta": self.beta, "p_dahp_targ_w": self.p_dahp_targ_w,
             "p_dahp_pred_w": self.p_dahp_pred_w, "solve_ms": self.solve_ms,
             "solve_cpu_ms": self.solve_cpu_ms, "overrun_count": self.overrun_count,
             "iterations": self.iterations, "status": self.status, "fallback": self.fallback,
             "fallback_count": self.fallback_count, "reason": self.reason}
        d["bad_preview_count"] = self.bad_preview_count
        if self.mode == "predictive":
            d["energy_debt_mj"] = self.energy_debt_mj
            d["stop_reserve_s"] = self.stop_reserve_used_s
            if self.coolant_forecast_c is not None:
                d["coolant_forecast_end_c"] = float(self.coolant_forecast_c[-1])
                d["coolant_forecast_min_c"] = float(np.min(self.coolant_forecast_c))
        return {k: (float(v) if isinstance(v, (np.floating,)) else v) for k, v in d.items()}

    # ------------------------------------------------------------------ helpers
    def p_targ_w(self, coolant_c: float, ambient_c: float) -> float:
        """What the constant baseline (23 C, 40 %) delivers at this coolant/ambient, W."""
        t_ain = self.models.tain.t_ain_c(BASELINE_TSP_C, coolant_c)
        return CP_AIR_J_PER_KGK * (t_ain - ambient_c) * self.m_base

    def _baseline(self, t_s: float, reason: str) -> HvacCommand:
        self.fallback = True
        self.fallback_count += 1
        self.reason = reason
        key = reason.split(" (")[0][:60]
        self.fallback_reasons[key] = self.fallback_reasons.get(key, 0) + 1
        self._prev_m = self.m_base
        self._prev_p = None
        self._last_x = None
        self.coolant_forecast_c = None
        self.cabin_forecast_c = None
        return baseline_command(t_s, reason)

    def _speeds(self, state: VehicleState, preview: SpeedPreview | None) -> np.ndarray:
        """Planned speed at t_k + i dt, i = 0..N (N+1 values); current speed held without preview."""
        ts = state.t_s + self.s.dt_s * np.arange(self.n + 1)
        if preview is None or not preview.valid or not preview.v_mps:
            return np.full(self.n + 1, max(state.speed_mps, 0.0))
        v = np.array([preview.speed_at(t) for t in ts])
        if not np.all(np.isfinite(v)):
            self.bad_preview_count += 1
            return np.full(self.n + 1, max(state.speed_mps, 0.0))
        v[0] = state.speed_mps  # the measurement wins for the present
        return np.maximum(v, 0.0)

    def _solve_qp(self):
        """One OSQP solve (separate so tests can inject a failure)."""
        return self.solver.solve(raise_error=False)

    # ------------------------------------------------------------------ the tick
    def command(self, state: VehicleState, preview: SpeedPreview | None = None) -> HvacCommand:
        """HVAC inputs for the next second. Never raises: failures give the flagged baseline."""
        try:
            return self._command(state, preview)
        except Exception as exc:  # noqa: BLE001 - the tick must survive anything
            return self._baseline(getattr(state, "t_s", 0.0), f"internal error: {exc!r}")

    def _command(self, state: VehicleState, preview: SpeedPreview | None) -> HvacCommand:
        """One tick: check the input, build the QP, solve it, check the solution, apply it."""
        self.fallback = False
        self.reason = ""
        why = self._check_state(state)
        if why:
            return self._baseline(state.t_s, why)
        prob = self._build_problem(state, preview)
        res = self._solve(prob)
        x, why = self._check_solution(res)
        if why:
            return self._baseline(state.t_s, why)
        return self._apply(state, prob, x)

    def _check_state(self, state: VehicleState) -> str:
        """Why the state cannot be used ("" if it can); records the latest t_s seen."""
        s = self.s
        if not state.valid:
            return "vehicle state invalid"
        needed = [state.t_s, state.speed_mps, state.coolant_c, state.ambient_c]
        if self.mode == "predictive":
            needed.append(state.cabin_c)
        if not finite(*needed):
            return "non-finite input"
        if self._last_t_s is not None and state.t_s < self._last_t_s - s.stale_after_s:
            return (f"stale state (t_s {state.t_s:.1f} < last {self._last_t_s:.1f} - "
                    f"{s.stale_after_s:.1f})")
        self._last_t_s = state.t_s if self._last_t_s is None else max(self._last_t_s, state.t_s)
        return ""

    def _build_problem(self, state: VehicleState, preview: SpeedPreview | None) -> _Problem:
        """This tick's QP data from the state and the preview: q, l, u (in place) and A's values."""
        s, n = self.s, self.n
        tcl0, tamb = float(state.coolant_c), float(state.ambient_c)
        v = self._speeds(state, preview)
        p_targ = self.p_targ_w(tcl0, tamb)
        beta = np.asarray(self.beta_table.beta_at(v[:n]), dtype=float)
        if self.mode == "predictive" and not s.predictive_use_beta:
            beta = np.ones(n)
        tgt = beta * p_targ / s.p_scale_w  # normalized target power per step
        m_ref = np.clip(self.m_base * np.sqrt(beta), self.m_min, self.m_max) / s.m_scale_kgps
        # smoothing acts on the fraction of the baseline power, so that a drift of P_targ with the
        # coolant is followed at once (beta = 1 then stays exactly the baseline)
        ratio_prev = 1.0 if self._prev_p is None else self._prev_p
        pprev = ratio_prev * p_targ / s.p_scale_w
        mprev = self._prev_m / s.m_scale_kgps
        im, ipw = self.ix["m"], self.ix["p"]
        q = np.zeros(self.nx)
        q[ipw] = -2.0 * tgt
        q[ipw[0]] += -2.0 * s.w_move_power * pprev
        q[im] = -2.0 * s.w_flow_tiebreak * m_ref
        q[im[0]] += -2.0 * s.w_move_flow * mprev
        l, u = self.l, self.u
        l[self.r_mbox] = self.m_min / s.m_scale_kgps
        u[self.r_mbox] = self.m_max / s.m_scale_kgps
        l[self.r_lo], u[self.r_lo] = 0.0, INF
        l[self.r_hi], u[self.r_hi] = -INF, 0.0
        # coolant per step for the T_sp bounds: measured (paper), forecast (predictive)
        tcl_steps = np.full(n, tcl0)
        if self.mode == "predictive":
            tcl_steps, d_lo, d_hi = self._predictive_rows(state, preview, v, tgt, q, l, u)
        else:
            d_lo, d_hi = self.inv.d_range(tcl_steps, tamb)
        a_vals = self._a_values(d_lo, d_hi)[self._perm]
        self._problem = dict(tgt=tgt.copy(), m_ref=m_ref.copy(), pprev=pprev, mprev=mprev,
                             tcl=tcl_steps.copy(), tamb=tamb)
        return _Problem(tcl0=tcl0, tamb=tamb, p_targ=p_targ, beta=beta, q=q, a_vals=a_vals)

    def _warm_start_x(self, prob: _Problem) -> np.ndarray:
        s, n = self.s, self.n
        if self._last_x is None:  # cold start from the baseline inputs
            x0 = np.zeros(self.nx)
            x0[self.ix["m"]], x0[self.ix["p"]] = self.m_base / s.m_scale_kgps, prob.p_targ / s.p_scale_w
            if self.mode == "predictive":
                x0[self.ie] = float(np.sum(x0[self.ix["p"]]))
            return x0
        # receding: the last plan shifted by one step (last step repeated)
        x0 = self._last_x.copy()
        for idx in self.ix.values():
            x0[idx[:-1]] = self._last_x[idx[1:]]
        if self.mode == "predictive":  # temperature deviations re-referenced to the new now
            for b in ("tcl", "tcab"):
                last = self._last_x[self.ix[b]]
                x0[self.ix[b]] = last[np.r_[1:n, n - 1]] - last[0]
            x0[self.ie] = float(np.sum(x0[self.ix["p"]]))
        return x0

    def _solve(self, prob: _Problem):
        """Update OSQP with the problem, warm start, solve (bounded by max_iter only). Wall and
        thread-CPU time of update + solve are measured and logged, never used for a decision."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        self.solver.update(q=prob.q, l=self.l, u=self.u, Ax=prob.a_vals)
        self.solver.warm_start(x=self._warm_start_x(prob))
        res = self._solve_qp()
        self.solve_ms = (time.perf_counter() - t0) * 1e3
        self.solve_cpu_ms = (time.thread_time() - c0) * 1e3
        if self.solve_ms > self.s.time_budget_ms:
            self.overrun_count += 1
        self.solve_cpu_ms_log.append(self.solve_cpu_ms)
        self.iterations = int(res.info.iter)
        self.status = str(res.info.status)
        self.solve_ms_log.append(self.solve_ms)
        self.iterations_log.append(self.iterations)
        return res

    def _check_solution(self, res) -> tuple[np.ndarray | None, str]:
        """(x, "") for a usable solution, else (None, why)."""
        ok = res.info.status_val in (osqp.SolverStatus.OSQP_SOLVED,
                                     osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
        if not ok:
            return None, f"solver status {res.info.status}"
        x = np.asarray(res.x, dtype=float)
        if x.shape != (self.nx,) or not np.all(np.isfinite(x)):
            return None, "solver returned non-finite solution"
        return x, ""

    def _apply(self, state: VehicleState, prob: _Problem, x: np.ndarray) -> HvacCommand:
        """The plan's first move as the command; the receding state and diagnostics it implies."""
        s = self.s
        im, ipw = self.ix["m"], self.ix["p"]
        tcl0, tamb, p_targ = prob.tcl0, prob.tamb, prob.p_targ
        m0 = min(max(x[im[0]] * s.m_scale_kgps, self.m_min), self.m_max)
        p0 = x[ipw[0]] * s.p_scale_w
        tsp = self.inv.tsp_for(p0 / (CP_AIR_J_PER_KGK * m0), tcl0, tamb)
        w_bl = min(max(self.models.blower.pwm_pct(m0), s.w_bl_min_pct), s.w_bl_max_pct)
        t_ain = self.models.tain.t_ain_c(tsp, tcl0)
        # diagnostics
        self.beta = float(prob.beta[0])
        self.p_dahp_targ_w = p_targ
        self.p_dahp_pred_w = CP_AIR_J_PER_KGK * (t_ain - tamb) * m0
        self.plan_p_w = x[ipw] * s.p_scale_w
        self.plan_m_kgps = x[im] * s.m_scale_kgps
        if self.mode == "predictive":
            self.coolant_forecast_c = tcl0 + np.r_[0.0, x[self.ix["tcl"]]]
            self.cabin_forecast_c = state.cabin_c + np.r_[0.0, x[self.ix["tcab"]]]
        # receding state for the next tick
        self._prev_m = m0
        self._prev_p = self.p_dahp_pred_w / p_targ if abs(p_targ) > 1e-6 else 1.0
        self._energy_debt_j += (p_targ - self.p_dahp_pred_w) * s.dt_s  # by the identified model
        self._last_x = x
        return HvacCommand(t_s=state.t_s, tsp_c=tsp, w_bl_pct=w_bl,
                           mode="eco" if self.mode == "paper" else "eco-predictive")

    def stop_end_s(self, state: VehicleState, preview: SpeedPreview | None,
                   t_end_s: float) -> float | None:
        """Expected end of the standstill that the horizon ends in, from the planner's preview:
        the departure window (``IntersectionPlan.window.start_s``) of the next stop, else the
        first moving sample of a preview longer than the horizon. None when neither is known.
        Non-finite windows or times are ignored and counted (``bad_preview_count``)."""
        if preview is None or not preview.valid:
            return None
        best = None
        for ip in preview.intersections:
            w = getattr(ip, "window", None)
            if w is None:
                continue
            start = getattr(w, "start_s", math.nan)
            if not finite(start):
                self.bad_preview_count += 1
                continue
            if start > t_end_s and (best is None or ip.strategy == "stop"):
                best = float(start)
                if ip.strategy == "stop":
                    break
        if best is not None:
            return best
        if not (finite(preview.t0_s, preview.dt_s) and preview.dt_s > 0):
            return None
        k0 = int(math.ceil((t_end_s - preview.t0_s) / preview.dt_s))
        vv = preview.v_mps
        for k in range(max(k0, 0), len(vv)):
            x = vv[k]
            if not finite(x):
                self.bad_preview_count += 1
                return None
            if x > 0.5:
                return preview.t0_s + k * preview.dt_s
        return None

    def cabin_floor_c(self) -> float:
        if self.s.cabin_floor_c is not None:
            return float(self.s.cabin_floor_c)

        return default_params().floor_c

    def _predictive_rows(self, state, preview, v, tgt, q, l, u):
        """Fill the predictive-mode rows; return the coolant per step used for the T_sp bounds
        and the bounds' range (d_lo, d_hi)."""
        s, n, cm = self.s, self.n, self.coolant_model
        dt = s.dt_s
        tcl0, tamb, tcab0 = float(state.coolant_c), float(state.ambient_c), float(state.cabin_c)
        heat = cm.engine_heat_k_per_s(v, dt, soc=float(state.soc) if finite(state.soc) else 0.6,
                                      on0=bool(state.engine_on))[:n]  # predicted engine heat into the coolant, K/s
        # coolant-dependent terms beyond the linear ones (thermostat knee) from the last forecast
        if self.coolant_forecast_c is not None and len(self.coolant_forecast_c) == n + 1:
            guess = np.r_[self.coolant_forecast_c[1:], self.coolant_forecast_c[-1]][:n]
            guess = np.r_[tcl0, guess[1:]]
        else:
            guess = np.full(n, tcl0)
        d_lo, d_hi = self.inv.d_range(guess, tamb)
        extra = -cm.knee_loss_k_per_s(guess)
        # states are deviations from the measurement now (y = T - T(k)): well scaled for OSQP
        a_cl = 1.0 - cm.loss_per_s * dt
        rhs = dt * (heat + extra + cm.loss_per_s * tamb) - tcl0 * np.r_[1.0, np.full(n - 1, 1.0 - a_cl)]
        rhs[0] += a_cl * tcl0
        l[self.r_cl] = rhs
        u[self.r_cl] = rhs
        a_cb = 1.0 - cm.cabin_loss_per_s * dt
        drive_c = dt * (cm.cabin_loss_per_s * tamb + cm.cabin_offset_k_per_s)
        if self.cabin_forecast_c is not None and len(self.cabin_forecast_c) == n + 1:
            cab_guess = np.r_[tcab0, self.cabin_forecast_c[2:]]
        else:
            cab_guess = np.full(n, tcab0)
        self._cabin_rise_k = cab_guess - tamb
        rhs_c = drive_c * np.ones(n)
        rhs_c -= tcab0 * np.r_[1.0, np.full(n - 1, 1.0 - a_cb)]
        rhs_c[0] += a_cb * tcab0
        l[self.r_cb] = rhs_c
        u[self.r_cb] = rhs_c
        l[self.r_clmin] = cm.engine_on_threshold_c + s.coolant_margin_c - tcl0
        self.stop_reserve_used_s = 0.0
        warming_up = tcl0 < cm.engine_on_threshold_c  # below it already (a cold start): the
        # engine runs for heat whatever the heater draws, so the coolant floor protects nothing
        if warming_up:
            l[self.r_clmin] = -INF
        elif v[-1] < 0.5:  # the preview ends stopped: the stop goes on beyond it, keep a reserve
            t_end = state.t_s + n * dt
            end = self.stop_end_s(state, preview, t_end)
            reserve_s = s.stop_reserve_s if end is None else end - t_end
            reserve_s = min(max(reserve_s, 0.0), s.stop_reserve_max_s)
            self.stop_reserve_used_s = reserve_s
            p_min = CP_AIR_J_PER_KGK * self.inv.d_range(tcl0, tamb)[0] * self.m_min
            drain = cm.heater_k_per_j * max(p_min, 0.0) + cm.loss_per_s * max(tcl0 - tamb, 0.0)
            l[self.r_clmin[-1]] += reserve_s * drain
        u[self.r_clmin] = INF
        # the absolute cabin floor, hard: what the cabin model says the most heat can reach
        # caps it, so the QP stays feasible (a cold cabin is then heated as hard as it can be)
        # the most vent enthalpy (m, P) allows: max over m of c_p m (d_hi - rise), at the
        # largest flow if the hottest vent air is above the cabin, else at the smallest
        gain = d_hi - self._cabin_rise_k
        q_max = CP_AIR_J_PER_KGK * gain * np.where(gain > 0.0, self.m_max, self.m_min)
        reach = np.empty(n)
        t = tcab0
        for i in range(n):
            t = a_cb * t + drive_c + dt * cm.cabin_k_per_j * q_max[i]
            reach[i] = t
        f_c = self.cabin_floor_c()
        # the back-off grows from floor_reach_backoff_c (the floor within reach) to
        # floor_reach_backoff_cold_c (the reach at or below the floor), linearly in between
        out_of_reach = np.clip((f_c + s.floor_margin_c - reach) / max(s.floor_margin_c, 1e-9), 0.0, 1.0)
        backoff = s.floor_reach_backoff_c + (s.floor_reach_backoff_cold_c - s.floor_reach_backoff_c) * out_of_reach
        floor = np.minimum(f_c + s.floor_margin_c, reach - backoff)
        l[self.r_cblo], u[self.r_cblo] = floor - tcab0, INF
        l[self.r_cbhi], u[self.r_cbhi] = -INF, max(s.comfort_hi_c, tcab0 + 0.5) - tcab0
        l[self.r_slack], u[self.r_slack] = 0.0, INF
        l[self.r_esum], u[self.r_esum] = 0.0, 0.0
        # energy parity: w_E (e - sum(tgt) - debt)^2 with e = sum_i p_i -> q_e = -2 w_E (...),
        # debt = heat owed to the cabin so far vs the baseline (trip-level E_DAHE parity), capped
        # at what the horizon can repay
        debt = 0.0
        p_targ = self.p_targ_w(tcl0, tamb)
        if s.repay_energy_debt:
            cap = s.debt_repay_share * n * p_targ / s.p_scale_w
            # a surplus (heat given ahead: eco-bank's pre-heat) is held back as a debt is repaid
            floor = -cap if s.repay_surplus else 0.0
            debt = min(max(self._energy_debt_j / (s.p_scale_w * dt), floor), cap)
        self.energy_debt_mj = self._energy_debt_j * 1e-6
        q[self.ie] = -2.0 * s.w_energy_parity * (float(np.sum(tgt)) + debt)
        return guess, d_lo, d_hi


# ---------------------------------------------------------------------- reference solve
def paper_cost(mpc: EcoHeatingMPC, m_kgps: np.ndarray, tsp_c: np.ndarray,
               prob: dict | None = None) -> tuple[float, np.ndarray]:
    """The paper-mode objective in the original variables (m_bl, T_sp) and its gradient.

    Same weights and normalization as the QP, so costs compare one to one."""
    s = mpc.s
    pr = prob if prob is not None else mpc._problem
    tm = mpc.models.tain
    tcl, tamb = pr["tcl"], pr["tamb"]
    g = tm.predict(tsp_c, tcl) - tamb
    dg = tm.dt_ain_dtsp(tsp_c, tcl)
    k = CP_AIR_J_PER_KGK * s.m_scale_kgps / s.p_scale_w
    mn = m_kgps / s.m_scale_kgps
    p = k * g * mn
    e = p - pr["tgt"]
    dp = np.diff(np.r_[pr["pprev"], p])
    dm = np.diff(np.r_[pr["mprev"], mn])
    J = (e @ e + s.w_flow_tiebreak * np.sum((mn - pr["m_ref"]) ** 2)
         + s.w_move_power * dp @ dp + s.w_move_flow * dm @ dm)
    # gradient wrt p and mn
    gp = 2 * e + 2 * s.w_move_power * (dp - np.r_[dp[1:], 0.0])
    gm = 2 * s.w_flow_tiebreak * (mn - pr["m_ref"]) + 2 * s.w_move_flow * (dm - np.r_[dm[1:], 0.0])
    grad_m = (gm + gp * k * g) / s.m_scale_kgps
    grad_t = gp * k * dg * mn
    return float(J), np.r_[grad_m, grad_t]


def reference_solve(mpc: EcoHeatingMPC, snapshot: tuple[dict, np.ndarray] | None = None) -> dict:
    """Solve the last paper-mode problem (or a ``(problem, x)`` snapshot of one) as the nonlinear
    program it is (scipy L-BFGS-B over (m_bl, T_sp) boxes, analytic gradient, several starts);
    compare with the QP's solution."""
    if mpc.mode != "paper" or (snapshot is None and mpc._last_x is None):
        raise ValueError("reference_solve: needs a paper-mode MPC after a successful command")
    n, s = mpc.n, mpc.s
    pr, x = snapshot if snapshot is not None else (mpc._problem, mpc._last_x)
    m_qp = np.clip(x[mpc.ix["m"]] * s.m_scale_kgps, mpc.m_min, mpc.m_max)
    p_qp = x[mpc.ix["p"]] * s.p_scale_w
    t_qp = np.array([mpc.inv.tsp_for(p / (CP_AIR_J_PER_KGK * m), tc, pr["tamb"])
                     for p, m, tc in zip(p_qp, m_qp, pr["tcl"])])
    j_qp, _ = paper_cost(mpc, m_qp, t_qp, pr)
    bounds = [(mpc.m_min, mpc.m_max)] * n + [(s.tsp_min_c, s.tsp_max_c)] * n
    fun = lambda z: paper_cost(mpc, z[:n], z[n:], pr)  # noqa: E731
    t0 = time.perf_counter()
    best = None
    starts = ((mpc.m_base, BASELINE_TSP_C), (mpc.m_max, s.tsp_max_c), (mpc.m_min, s.tsp_min_c))
    for m0, t0_c in starts:
        r = minimize(fun, np.r_[np.full(n, m0), np.full(n, t0_c)], jac=True, method="L-BFGS-B",
                     bounds=bounds, options=dict(maxiter=5000, ftol=1e-13, gtol=1e-9))
        if best is None or r.fun < best.fun:
            best = r
    ref_ms = (time.perf_counter() - t0) * 1e3 / len(starts)  # per start
    return {"j_qp": j_qp, "j_ref": float(best.fun), "ref_ms": ref_ms}
