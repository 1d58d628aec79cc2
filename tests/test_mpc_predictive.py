"""Predictive eco-heating: coolant model identification, forecast error, closed loop on a toy plant.

The toy plant below is a deliberately different, self-contained thermal model (its own engine
logic, fuel map, thermostat and HVAC), so the estimated model is tested against something it does
not contain by construction. Tests against the project's plant live in test_eco_heating_*.py.
"""

import math

import numpy as np
import pytest

from ecoheat_core.heating.beta import BetaTable
from ecoheat_core.heating.coolant_model import fit_coolant_model
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.energy import CP_AIR_J_PER_KGK
from ecoheat_core.heating.models import BlowerMap, HvacModels, TainModel
from ecoheat_core.heating.mpc import EcoHeatingMPC
from ecoheat_core.types import SpeedPreview
from tests.factories import parked_state, vehicle_state

TAIN = TainModel(a1=0.5, a2=0.08, a3=0.0, a4=-4.0)
BLOWER = BlowerMap(w_bl_pct=(10.0, 40.0, 70.0), m_bl_kgps=(0.03, 0.075, 0.12))
MODELS = HvacModels(tain=TAIN, blower=BLOWER)


def toy_profile(stop_s=110.0):
    """Cruise, a long stop, cruise, a short stop, cruise (1 s)."""
    seg = [(0, 0.0), (15, 13.0), (140, 13.0), (152, 0.0), (152 + stop_s, 0.0),
           (165 + stop_s, 12.0), (260 + stop_s, 12.0), (270 + stop_s, 0.0), (300 + stop_s, 0.0),
           (312 + stop_s, 13.0), (400 + stop_s, 13.0)]
    t = np.arange(0.0, seg[-1][0] + 1)
    return t, np.interp(t, [s[0] for s in seg], [s[1] for s in seg])


def toy_sim(t_s, v_mps, *, ambient_c, heating, coolant0_c=72.0, cabin0_c=14.0):
    """1 Hz toy HEV: returns VehicleState-level log plus heat-forced seconds and fuel (g)."""
    n = len(t_s)
    tcl, tcab = coolant0_c, cabin0_c
    forced = False
    log = {k: np.zeros(n) for k in ("t_s", "speed_mps", "engine_on", "coolant_c", "cabin_c",
                                    "t_ain_c", "w_bl_pct", "p_w", "forced")}
    fuel_g = 0.0
    tsp, w = 23.0, 40.0
    for k in range(n):
        v = v_mps[k]
        a = (v_mps[min(k + 1, n - 1)] - v) / 1.0
        p_road = 1500 * v * a + 0.5 * 1.2 * 0.6 * v ** 3 + 0.008 * 1500 * 9.81 * v
        if tcl < 63.0:
            forced = True
        elif tcl > 67.0:
            forced = False
        on = v > 9.0 or p_road > 9000.0 or forced
        st = vehicle_state(float(t_s[k]), speed_mps=float(v), engine_speed_rpm=1200.0 * on,
                           engine_on=bool(on), maf_gps=0.0, coolant_c=tcl, cabin_c=tcab,
                           t_ain_c=TAIN.t_ain_c(tsp, tcl), ambient_c=ambient_c, tsp_c=tsp,
                           w_bl_pct=w)
        lo = k + 31
        pv = SpeedPreview(t0_s=float(t_s[k]), dt_s=1.0,
                          v_mps=tuple(np.r_[v_mps[k:lo], np.full(max(0, lo - n), v_mps[-1])]))
        cmd = heating.command(st, pv)
        tsp, w = cmd.tsp_c, cmd.w_bl_pct
        m = BLOWER.flow_kgps(w)
        t_ain = 0.97 * TAIN.t_ain_c(tsp, tcl) + 0.03 * tcab  # not exactly the identified model
        p = CP_AIR_J_PER_KGK * (t_ain - ambient_c) * m
        # running at speed the engine also charges the battery (6 kW fuel): heat surplus while driving
        fuel_w = (4000.0 + max(p_road, 0.0) / 0.36 + 6000.0 * (v > 9.0)) if on else 0.0
        fuel_g += fuel_w / 43e3
        q_eng = 0.32 * fuel_w
        q_rad = 400.0 * max(tcl - 86.0, 0.0)
        tcl += (q_eng - q_rad - 12.0 * (tcl - ambient_c) - p) / 70e3
        tcab += (0.85 * p - 55.0 * (tcab - ambient_c) + 100.0) / 130e3
        for key, val in (("t_s", t_s[k]), ("speed_mps", v), ("engine_on", on),
                         ("coolant_c", st.coolant_c), ("cabin_c", st.cabin_c),
                         ("t_ain_c", t_ain), ("w_bl_pct", w), ("p_w", p),
                         ("forced", forced and not (v > 9.0 or p_road > 9000.0))):
            log[key][k] = val
    log["ambient_c"] = ambient_c
    return log, float(log["forced"].sum()), fuel_g


class Excite:
    """Identification excitation: pseudo-random HVAC steps within the limits."""

    def __init__(self, seed):
        self.rng, self.tsp, self.w = np.random.default_rng(seed), 23.0, 40.0

    def command(self, state, preview=None):
        from ecoheat_core.types import HvacCommand
        if int(state.t_s) % 25 == 0:
            self.tsp, self.w = self.rng.uniform(18, 24), self.rng.uniform(10, 70)
        return HvacCommand(t_s=state.t_s, tsp_c=self.tsp, w_bl_pct=self.w)


@pytest.fixture(scope="module")
def coolant_model():
    logs = []
    for i, amb in enumerate((-11.0, -6.0, 0.0, 6.0)):
        for stop in (60.0, 140.0):
            t, v = toy_profile(stop)
            logs.append(toy_sim(t, v, ambient_c=amb, heating=Excite(i))[0])
            logs.append(toy_sim(t, v, ambient_c=amb, heating=ConstantHeating(),
                                coolant0_c=80.0)[0])
    return fit_coolant_model(logs, BLOWER, source="toy plant")


@pytest.mark.slow
def test_identified_model_is_physical(coolant_model):
    cm = coolant_model
    assert cm.loss_per_s > 0 and cm.heater_k_per_j > 0 and cm.cabin_k_per_j > 0
    assert 55.0 < cm.engine_on_threshold_c < 70.0  # toy plant: on < 63, off > 67
    assert cm.fit["engine_on_accuracy"] > 0.9
    # heater draw: toy plant takes P / 70 kJ/K
    assert cm.heater_k_per_j == pytest.approx(1 / 70e3, rel=0.3)


def test_coolant_forecast_error_over_30s(coolant_model):
    """Forecast T_cl over 30 s from the speed preview and the applied heater power."""
    t, v = toy_profile(120.0)
    log, _, _ = toy_sim(t, v, ambient_c=-8.0, heating=Excite(7))
    errs = []
    for k in range(0, len(t) - 31, 10):
        f = coolant_model.predict_coolant(log["coolant_c"][k], v[k:k + 31], log["p_w"][k:k + 30],
                                          -8.0)
        errs.append(f[-1] - log["coolant_c"][k + 30])
    errs = np.abs(errs)
    print(f"toy plant 30 s coolant forecast error: mean {errs.mean():.2f} K, max {errs.max():.2f} K")
    assert errs.mean() < 1.5 and errs.max() < 4.0


def run_pair(cm, ambient, stop_s=130.0):
    t, v = toy_profile(stop_s)
    beta = BetaTable.shaped(1.25)
    out = {}
    for name, ctl in (("constant", ConstantHeating()),
                      ("eco", EcoHeatingMPC(models=MODELS, beta=beta)),
                      ("pred", EcoHeatingMPC(mode="predictive", models=MODELS, beta=beta,
                                             coolant_model=cm))):
        log, forced_s, fuel = toy_sim(t, v, ambient_c=ambient, heating=ctl)
        out[name] = dict(forced_s=forced_s, fuel_g=fuel, e_mj=log["p_w"].sum() / 1e6,
                         cabin=float(np.mean(log["cabin_c"])), ctl=ctl)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("ambient", [-11.0, -5.0, 5.0])
def test_predictive_never_raises_heat_forced_time(coolant_model, ambient):
    r = run_pair(coolant_model, ambient)
    print(ambient, {k: {kk: vv for kk, vv in d.items() if kk != "ctl"} for k, d in r.items()})
    assert r["pred"]["forced_s"] <= r["constant"]["forced_s"]
    assert r["pred"]["ctl"].fallback_count == 0
    if r["constant"]["forced_s"] > 0:
        assert r["pred"]["forced_s"] < r["constant"]["forced_s"]
        assert r["pred"]["fuel_g"] < r["constant"]["fuel_g"]
    # the comfort price stays bounded (the trade-off is reported by the experiment)
    assert r["pred"]["e_mj"] > 0.7 * r["constant"]["e_mj"]
    assert r["pred"]["cabin"] > r["constant"]["cabin"] - 2.0


def test_predictive_fallback_on_nan_cabin(coolant_model):
    mpc = EcoHeatingMPC(mode="predictive", models=MODELS, beta=BetaTable.unity(),
                        coolant_model=coolant_model)
    st = parked_state(0.0, speed_mps=10.0, cabin_c=math.nan, ambient_c=-8.0)
    cmd = mpc.command(st, None)
    assert not cmd.valid and cmd.mode == "fallback" and mpc.fallback_count == 1
    from dataclasses import replace
    cmd = mpc.command(replace(st, t_s=1.0, cabin_c=15.0), None)
    assert cmd.valid and cmd.mode == "eco-predictive"
    assert 18.0 <= cmd.tsp_c <= 24.0 and 10.0 <= cmd.w_bl_pct <= 70.0
    assert mpc.coolant_forecast_c is not None and len(mpc.coolant_forecast_c) == 31
