"""Paper-mode eco-heating MPC: baseline reproduction, limits, exactness, fallback."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.energy import p_dahp_w
from ecoheat_core.heating.models import BlowerMap, HvacModels, TainModel
from ecoheat_core.heating.mpc import EcoHeatingMPC, MpcSettings, reference_solve
from ecoheat_core.types import SpeedPreview
from tests.factories import vehicle_state

MODELS = HvacModels(tain=TainModel(a1=0.5, a2=0.08, a3=0.0, a4=-4.0),
                    blower=BlowerMap(w_bl_pct=(10.0, 40.0, 70.0), m_bl_kgps=(0.03, 0.075, 0.12)))


def state(t, v=10.0, coolant=80.0, ambient=-8.0, **kw):
    return vehicle_state(float(t), **{"speed_mps": v, "coolant_c": coolant, "t_ain_c": 50.0,
                                      "ambient_c": ambient, **kw})


def stop_go_preview(t, stop_from=30, stop_to=60, v=12.0):
    return SpeedPreview(t0_s=float(t), dt_s=1.0,
                        v_mps=tuple(0.0 if stop_from <= t + i < stop_to else v for i in range(31)))


def test_beta_one_reproduces_constant_baseline():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.unity())
    for t in range(40):
        cmd = mpc.command(state(t, v=12.0 if t < 20 else 0.0, coolant=85 - 0.3 * t,
                                ambient=-11 + 0.4 * t), stop_go_preview(t, 20, 60))
        assert cmd.valid and cmd.mode == "eco"
        assert cmd.tsp_c == pytest.approx(23.0, abs=0.02)
        assert cmd.w_bl_pct == pytest.approx(40.0, abs=0.05)
        assert mpc.p_dahp_pred_w == pytest.approx(mpc.p_dahp_targ_w, rel=1e-3)


def test_beta_shifts_heat_to_speed():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3, 0.5))
    p = []
    for t in range(80):
        v = 0.0 if 30 <= t < 60 else 12.0
        mpc.command(state(t, v=v), stop_go_preview(t))
        p.append(mpc.p_dahp_pred_w / mpc.p_dahp_targ_w)
    assert np.mean(p[10:25]) > 1.2  # beta(27 mph) = 1.3 reached at speed
    assert np.mean(p[40:58]) < 0.6  # beta(stop) = 0.5
    # smoothing acts ahead of the stop (preview): power already falling before t = 30
    assert p[29] < p[20]


def test_target_met_exactly_without_smoothing():
    """Without move smoothing the per-step cost is zero when beta*P_targ is reachable."""
    s = MpcSettings(w_move_power=0.0, w_move_flow=0.0)
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.2, 0.6), settings=s)
    for v in (0.0, 4.0, 12.0):
        cmd = mpc.command(state(0, v=v), None)
        b = mpc.beta
        assert mpc.p_dahp_pred_w == pytest.approx(b * mpc.p_dahp_targ_w, rel=1e-3)
        # P predicted by the identified model at the commanded inputs (exact inverse)
        m = MODELS.blower.flow_kgps(cmd.w_bl_pct)
        p = p_dahp_w(MODELS.tain.t_ain_c(cmd.tsp_c, 80.0), -8.0, m)
        assert p == pytest.approx(mpc.p_dahp_pred_w, rel=1e-3)
        mpc.reset()


@pytest.mark.parametrize("seed", range(3))
def test_bounds_never_violated(seed):
    rng = np.random.default_rng(seed)
    tain = TainModel(a1=0.5, a2=0.08, a3=float(rng.choice([0.0, -0.004, 0.004])), a4=-4.0)
    mpc = EcoHeatingMPC(models=HvacModels(tain=tain, blower=MODELS.blower),
                        beta=BetaTable.shaped(float(rng.uniform(1.05, 2.0)),
                                              float(rng.uniform(0.2, 0.95))))
    for t in range(120):
        v = rng.uniform(0, 20, 31) * (rng.random(31) > 0.3)
        cmd = mpc.command(state(t, v=float(v[0]), coolant=float(rng.uniform(35, 100)),
                                ambient=float(rng.uniform(-20, 12))),
                          SpeedPreview(t0_s=float(t), dt_s=1.0, v_mps=tuple(v)))
        assert cmd.valid, cmd.reason
        assert 18.0 <= cmd.tsp_c <= 24.0
        assert 10.0 <= cmd.w_bl_pct <= 70.0


@pytest.mark.slow
def test_qp_matches_reference_nonlinear_optimum():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3, 0.5))
    gaps = []
    for t in range(0, 70):
        mpc.command(state(t, v=0.0 if 30 <= t < 60 else 12.0, coolant=80 - 0.2 * t),
                    stop_go_preview(t))
        if t in (5, 27, 45):
            r = reference_solve(mpc)
            gaps.append((r["j_qp"] - r["j_ref"]) / max(r["j_ref"], 1e-9))
    assert max(gaps) < 0.01


def test_fallback_on_injected_solver_failure(monkeypatch):
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    assert mpc.command(state(0)).valid
    monkeypatch.setattr(mpc, "_solve_qp", lambda: (_ for _ in ()).throw(RuntimeError("boom")))
    cmd = mpc.command(state(1))
    assert not cmd.valid and cmd.mode == "fallback" and "boom" in cmd.reason
    assert (cmd.tsp_c, cmd.w_bl_pct) == (23.0, 40.0)
    bad = SimpleNamespace(info=SimpleNamespace(iter=4000, status="maximum iterations reached",
                                               status_val=-2), x=None)
    monkeypatch.setattr(mpc, "_solve_qp", lambda: bad)
    cmd = mpc.command(state(2))
    assert not cmd.valid and "solver status" in cmd.reason
    assert mpc.fallback_count == 2 and mpc.fallback
    monkeypatch.undo()
    cmd = mpc.command(state(3))
    assert cmd.valid and not mpc.fallback


@pytest.mark.parametrize("field", ["coolant_c", "ambient_c", "speed_mps", "t_s"])
def test_fallback_on_nan_input(field):
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    cmd = mpc.command(state(0, **{field: math.nan}))
    assert not cmd.valid and cmd.mode == "fallback" and cmd.reason
    assert (cmd.tsp_c, cmd.w_bl_pct) == (23.0, 40.0)
    assert mpc.fallback_count == 1


def test_fallback_on_invalid_and_stale_state():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    assert not mpc.command(state(0, valid=False)).valid
    assert mpc.command(state(10)).valid
    cmd = mpc.command(state(5))  # 5 s older than the last one seen
    assert not cmd.valid and "stale" in cmd.reason
    assert mpc.command(state(11)).valid
    assert mpc.fallback_count == 2


def test_bad_preview_degrades_without_fallback():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    pv = SpeedPreview(t0_s=0.0, dt_s=1.0, v_mps=(math.nan,) * 31)
    cmd = mpc.command(state(0, v=12.0), pv)
    assert cmd.valid and mpc.beta == pytest.approx(1.3)


def test_garbage_state_never_raises():
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    cmd = mpc.command(None, None)  # type: ignore[arg-type]
    assert not cmd.valid and cmd.mode == "fallback" and "internal error" in cmd.reason
    cmd = mpc.command(state(0, coolant_c="hot"), None)  # type: ignore[arg-type]
    assert not cmd.valid
    assert mpc.command(state(1)).valid


def test_time_limit_status_falls_back(monkeypatch):
    import osqp
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    real = mpc._solve_qp

    def slow():
        r = real()
        return SimpleNamespace(info=SimpleNamespace(
            iter=r.info.iter, status="run time limit reached",
            status_val=osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED), x=r.x)
    monkeypatch.setattr(mpc, "_solve_qp", slow)
    cmd = mpc.command(state(0))
    assert not cmd.valid and "time limit" in cmd.reason and mpc.fallback_count == 1


def test_diagnostics_json_ready():
    import json
    mpc = EcoHeatingMPC(models=MODELS, beta=BetaTable.shaped(1.3))
    mpc.command(state(0, v=12.0))
    d = mpc.diagnostics()
    json.dumps(d)
    assert d["beta"] == pytest.approx(1.3) and d["fallback"] is False and d["iterations"] > 0
    mpc.command(state(1, coolant_c=math.nan))
    d = mpc.diagnostics()
    assert d["fallback"] is True and d["fallback_count"] == 1 and d["reason"]
