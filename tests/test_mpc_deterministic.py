"""The eco-heating MPC is deterministic: its budget is OSQP's iteration cap, never the wall clock,
so a replay on a slower machine gives the same commands; wall-time overruns are only counted."""

import math
import time

import pytest

from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.heating.coolant_model import load_coolant_model
from ecoheat_core.heating.constant import BASELINE_TSP_C, BASELINE_W_BL_PCT, baseline_command
from ecoheat_core.heating.models import BlowerMap, HvacModels, TainModel
from ecoheat_core.heating.mpc import EcoHeatingMPC, MpcSettings
from ecoheat_core.types import SpeedPreview
from tests.factories import vehicle_state

MODELS = HvacModels(tain=TainModel(a1=0.5, a2=0.08, a3=-0.004, a4=-4.0),
                    blower=BlowerMap(w_bl_pct=(10.0, 40.0, 70.0), m_bl_kgps=(0.03, 0.075, 0.12)))
DIAG_KEYS = ("beta", "p_dahp_targ_w", "p_dahp_pred_w", "iterations", "status", "fallback")


def state(t, v=10.0, coolant=80.0, ambient=-8.0, cabin=16.0, **kw):
    return vehicle_state(float(t), **{"speed_mps": v, "engine_on": v > 8.0, "coolant_c": coolant,
                                      "cabin_c": cabin, "t_ain_c": 50.0, "ambient_c": ambient, **kw})


def speed(t):
    """Stop and go: cruise, a 30 s stop, cruise, a 20 s stop, ..."""
    return 0.0 if (t % 90) >= 60 or 25 <= (t % 90) < 35 else 12.0


def preview(t):
    return SpeedPreview(t0_s=float(t), dt_s=1.0, v_mps=tuple(speed(t + i) for i in range(31)))


def inputs():
    """A trip's worth of 1 Hz inputs, with a NaN and a stale state among them (fallbacks)."""
    seq = []
    for k in range(150):
        st = state(k, v=speed(k), coolant=88.0 - 0.15 * k + 3.0 * math.sin(k / 7.0),
                   ambient=-10.0 + 0.05 * k, cabin=12.0 + 0.05 * k)
        if k == 40:
            st = state(k, coolant=math.nan)
        if k == 90:
            st = state(k - 10.0)  # older than the last one seen by more than stale_after_s
        seq.append((st, preview(k)))
    return seq


def make(mode, settings=None):
    if mode == "paper":
        return EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3, 0.5), settings=settings)
    return EcoHeatingMPC(mode="predictive", models=MODELS, beta=BetaTable.shaped(1.3, 0.5),
                         coolant_model=load_coolant_model(), settings=settings)


def run(mode, settings=None):
    mpc = make(mode, settings)
    out = []
    for st, pv in inputs():
        cmd = mpc.command(st, pv)
        d = mpc.diagnostics()
        out.append(((cmd.t_s, cmd.tsp_c, cmd.w_bl_pct, cmd.mode, cmd.valid, cmd.reason),
                    tuple(d[k] for k in DIAG_KEYS)))
    return mpc, out


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["paper", "predictive"])
def test_slow_machine_gives_identical_commands(monkeypatch, mode):
    fast_mpc, fast = run(mode)
    clock = {"t": 0.0}

    def slow_clock():  # every reading 10 s after the previous one: a very slow machine
        clock["t"] += 10.0
        return clock["t"]

    monkeypatch.setattr(time, "perf_counter", slow_clock)
    monkeypatch.setattr(time, "thread_time", slow_clock)
    slow_mpc, slow = run(mode)
    monkeypatch.undo()
    assert len(slow) == len(fast)
    for k, (a, b) in enumerate(zip(fast, slow)):
        assert a == b, f"tick {k}: {a} != {b}"
    # the run exercised the solver and both kinds of input fallback, and nothing else fell back
    assert sum(1 for (c, _d) in fast if c[4]) == len(fast) - 2
    assert fast_mpc.fallback_count == slow_mpc.fallback_count == 2
    # the slow machine's overruns are measured and counted (diagnostics), every solve
    n_solves = len(slow_mpc.solve_ms_log)
    assert n_solves == len(fast) - 2
    assert slow_mpc.overrun_count == n_solves
    assert slow_mpc.diagnostics()["overrun_count"] == n_solves
    assert min(slow_mpc.solve_ms_log) >= 1e4


@pytest.mark.parametrize("mode", ["paper", "predictive"])
def test_iteration_cap_is_honoured(mode):
    mpc, out = run(mode)
    cap = mpc.s.max_iter
    assert mpc.iterations_log and max(mpc.iterations_log) <= cap
    assert all(d[3] <= cap for (_c, d) in out)
    # the solver is set up with the cap and without any wall-clock limit (OSQP default: 1e10 s)
    assert mpc.solver.settings.max_iter == cap
    assert mpc.solver.settings.time_limit >= 1e9
    assert mpc.solver.settings.adaptive_rho == 1  # iteration-based rho updates, not time-based


def test_small_cap_reached_is_a_deterministic_fallback():
    s = MpcSettings(max_iter=10)  # a cold start needs far more (~200)
    runs = []
    for _ in range(2):
        mpc = make("paper", s)
        cmd = mpc.command(state(0.0), preview(0))
        assert mpc.iterations <= 10 and mpc.iterations_log == [mpc.iterations]
        assert not cmd.valid and cmd.mode == "fallback" and "maximum iterations" in cmd.reason
        assert (cmd.tsp_c, cmd.w_bl_pct) == (BASELINE_TSP_C, BASELINE_W_BL_PCT)
        runs.append((cmd, mpc.diagnostics()["iterations"], mpc.diagnostics()["status"]))
    assert runs[0] == runs[1]


def test_fallback_command_has_one_definition():
    from ecoheat_core.stack import fallback_hvac

    cmd = baseline_command(12.5, "why")
    assert (cmd.t_s, cmd.tsp_c, cmd.w_bl_pct, cmd.mode, cmd.valid, cmd.reason) == \
        (12.5, BASELINE_TSP_C, BASELINE_W_BL_PCT, "fallback", False, "why")
    assert fallback_hvac(12.5, "why") == cmd
    assert baseline_command(math.nan, "x").t_s == 0.0
    assert baseline_command("later", "x").t_s == 0.0  # type: ignore[arg-type]
    mpc = make("paper")
    assert mpc.command(state(3.0, valid=False)) == baseline_command(3.0, "vehicle state invalid")
