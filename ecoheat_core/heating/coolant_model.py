"""Estimated coolant/cabin heat-balance model for the predictive eco-heating MPC.

Identified from VehicleState-level logs of drives (speed, engine_on, coolant, cabin, vent air,
blower PWM, ambient), never from the plant's internals or parameters. Discrete, dt-step (Euler)::

    T_cl+ = T_cl + dt (h(v, a) - loss (T_cl - T_amb) - knee (T_cl - T_knee)^+ - k_hc P_DAHP)
    T_cab+ = T_cab + dt (k_cab Q_vent - loss_cab (T_cab - T_amb) + off_cab)
    Q_vent = c_p m_bl (T_ain - T_cab) = P_DAHP - c_p m_bl (T_cab - T_amb)   (vent enthalpy in)
    h(v, a) = on(v, a) (h0 + hv v + hv3 v^3 + hpa (v a)^+)        engine heat into coolant, K/s
    on_i = sigma(w . [1, on_i-1, v, v a, v^3/100, soc]) > 1/2      supervisory logic (estimated,
                                                                    logistic, rolled out from now)
    + heat-forced engine on below ``engine_on_threshold_c`` (estimated from unexplained starts)

P_DAHP (W) is computed from the logs as c_p (T_ain - T_amb) m_bl(W_bl) with the identified
blower map: in fresh-air mode the heater core takes this heat from the coolant (k_hc absorbs the
difference). All coefficients are least-squares fits of one-step differences; the fit statistics
are stored with them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from ecoheat_core.energy import CP_AIR_J_PER_KGK
from ecoheat_core.heating.models import BlowerMap
from ecoheat_core.params import PARAMS_DIR, ParamError, load_json

COOLANT_MODEL_PATH = PARAMS_DIR / "coolant_model.json"
PRIOR_ON_THRESHOLD_C = 62.0  # only if the logs show no heat-forced start (REFERENCE.md section 3)


@dataclass(frozen=True, kw_only=True)
class CoolantModel:
    loss_per_s: float  # coolant loss to ambient, 1/s
    heater_k_per_j: float  # coolant drop per J taken by the heater core, K/J
    heat_on_k_per_s: float  # engine-on heat, constant part, K/s
    heat_v_k_per_m: float  # per m/s of speed, K/m
    heat_v3_k_s2_per_m3: float  # per (m/s)^3 (aero load)
    heat_pa_k_s2_per_m2: float  # per m^2/s^3 of positive specific traction power v a
    knee_c: float  # thermostat knee
    knee_loss_per_s: float  # extra loss per K above the knee, 1/s
    on_logit_w: tuple  # logistic weights on [1, on_prev, v, v a, v^3 / 100, soc]
    engine_on_threshold_c: float  # heat-forced engine start below this coolant temperature
    engine_off_threshold_c: float  # heat-forced run ends above this
    cabin_k_per_j: float  # cabin air rise per J of vent enthalpy c_p m_bl (T_ain - T_cab), K/J
    cabin_loss_per_s: float  # cabin loss to ambient, 1/s
    cabin_offset_k_per_s: float  # cabin offset (solar, occupants, blower heat), K/s
    fit: dict = field(default_factory=dict, compare=False)

    def engine_on_pred(self, v_mps: np.ndarray, dt_s: float, *, soc: float = 0.6,
                       on0: bool = False) -> np.ndarray:
        """Engine on (normal supervisory logic, no heat request) at v[0..N-1] from v[0..N],
        rolled out from the engine state ``on0`` now, SOC held."""
        v = np.asarray(v_mps, dtype=float)
        a = np.diff(v) / dt_s
        w = np.asarray(self.on_logit_w, dtype=float)
        base = w[0] + w[2] * v[:-1] + w[3] * v[:-1] * a + w[4] * v[:-1] ** 3 / 100.0 + w[5] * soc
        out = np.zeros(len(a), dtype=bool)
        prev = bool(on0)
        for i in range(len(a)):
            prev = bool(base[i] + w[1] * prev > 0.0)
            out[i] = prev
        return out

    def heat_when_on_k_per_s(self, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return (self.heat_on_k_per_s + self.heat_v_k_per_m * v + self.heat_v3_k_s2_per_m3 * v ** 3
                + self.heat_pa_k_s2_per_m2 * np.maximum(v * a, 0.0))

    def engine_heat_k_per_s(self, v_mps: np.ndarray, dt_s: float, *, soc: float = 0.6,
                            on0: bool = False) -> np.ndarray:
        """Predicted engine heat into the coolant at steps 0..N-1 from the speed preview v[0..N]."""
        v = np.asarray(v_mps, dtype=float)
        a = np.diff(v) / dt_s
        on = self.engine_on_pred(v, dt_s, soc=soc, on0=on0)
        return np.where(on, self.heat_when_on_k_per_s(v[:-1], a), 0.0)

    def knee_loss_k_per_s(self, coolant_c: np.ndarray) -> np.ndarray:
        return self.knee_loss_per_s * np.maximum(np.asarray(coolant_c, dtype=float) - self.knee_c, 0.0)

    def predict_coolant(self, coolant0_c: float, v_mps: np.ndarray, p_dahp_w: np.ndarray,
                        ambient_c: float, dt_s: float = 1.0, *, forced: bool = True,
                        soc: float = 0.6, on0: bool = False) -> np.ndarray:
        """Coolant forecast T_cl[0..N] for a speed preview v[0..N] and heater power P[0..N-1];
        with ``forced`` the estimated heat-forced engine-on logic is simulated too."""
        v = np.asarray(v_mps, dtype=float)
        n = len(v) - 1
        a = np.diff(v) / dt_s
        on = self.engine_on_pred(v, dt_s, soc=soc, on0=on0)
        h_on = self.heat_when_on_k_per_s(v[:-1], a)
        out = np.empty(n + 1)
        out[0] = t = coolant0_c
        heat_forced = False
        for i in range(n):
            if forced:
                if t < self.engine_on_threshold_c:
                    heat_forced = True
                elif t > self.engine_off_threshold_c:
                    heat_forced = False
            h = h_on[i] if (on[i] or (forced and heat_forced)) else 0.0
            t = t + dt_s * (h - self.loss_per_s * (t - ambient_c)
                            - self.knee_loss_per_s * max(t - self.knee_c, 0.0)
                            - self.heater_k_per_j * p_dahp_w[i])
            out[i + 1] = t
        return out


def save_coolant_model(model: CoolantModel, path: Path = COOLANT_MODEL_PATH) -> None:
    Path(path).write_text(json.dumps(asdict(model), indent=2) + "\n")


def load_coolant_model(path: Path = COOLANT_MODEL_PATH) -> CoolantModel:
    """Strict load: unknown, missing or non-finite keys are refused with the key named."""
    doc = load_json(path, "coolant model", "run the coolant identification")
    names = {f.name for f in fields(CoolantModel)}
    unknown = sorted(set(doc) - names)
    if unknown:
        raise ParamError(f"{path}: unknown key {unknown[0]}")
    for n in sorted(names - {"fit"}):
        if n not in doc:
            raise ParamError(f"{path}: missing key {n}")
        vals = doc[n] if n == "on_logit_w" else [doc[n]]
        if n == "on_logit_w" and (not isinstance(vals, list) or len(vals) != 6):
            raise ParamError(f"{path}: on_logit_w must be a list of 6 numbers")
        if any(not isinstance(x, (int, float)) or not math.isfinite(x) for x in vals):
            raise ParamError(f"{path}: {n} is not finite")
    doc["on_logit_w"] = tuple(doc["on_logit_w"])
    return CoolantModel(**doc)


# ---------------------------------------------------------------------- identification
LOG_KEYS = ("t_s", "speed_mps", "engine_on", "coolant_c", "cabin_c", "t_ain_c", "w_bl_pct",
            "ambient_c", "soc")


def _prepare(log: dict, blower: BlowerMap) -> dict:
    """Resample one VehicleState-level log to 1 s; compute P_DAHP from measured signals."""
    t = np.asarray(log["t_s"], dtype=float)
    v = np.asarray(log.get("speed_mps", log.get("v_mps")), dtype=float)
    amb = np.broadcast_to(np.asarray(log["ambient_c"], dtype=float), t.shape)
    grid = np.arange(math.ceil(t[0]), math.floor(t[-1]) + 1e-9, 1.0)
    idx = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)  # sample-and-hold (sensor reading)
    out = {"t_s": grid, "v": v[idx], "amb": amb[idx]}
    out["soc"] = np.asarray(log.get("soc", np.full(len(t), 0.6)), dtype=float)[idx]
    for k in ("engine_on", "coolant_c", "cabin_c", "t_ain_c", "w_bl_pct"):
        out[k] = np.asarray(log[k], dtype=float)[idx]
    m = np.interp(out["w_bl_pct"], blower.w_bl_pct, blower.m_bl_kgps)
    out["p_w"] = CP_AIR_J_PER_KGK * (out["t_ain_c"] - out["amb"]) * m
    out["q_vent_w"] = CP_AIR_J_PER_KGK * (out["t_ain_c"] - out["cabin_c"]) * m
    return out


def fit_coolant_model(logs: list[dict], blower: BlowerMap, *, source: str = "") -> CoolantModel:
    """Least-squares identification from logs (dicts of arrays with ``LOG_KEYS``; ``ambient_c``
    may be a scalar). Returns the model with its fit statistics in ``fit``."""
    d = [_prepare(lg, blower) for lg in logs]
    # one-step samples
    cols = {k: [] for k in ("v", "a", "on", "tcl", "dtcl", "tcab", "dtcab", "p", "qv", "amb",
                            "on_next", "soc")}
    for x in d:
        v = x["v"]
        cols["v"].append(v[:-1])
        cols["a"].append(np.diff(v))
        cols["on"].append(x["engine_on"][:-1] > 0.5)
        cols["on_next"].append(x["engine_on"][1:] > 0.5)
        cols["tcl"].append(x["coolant_c"][:-1])
        cols["dtcl"].append(np.diff(x["coolant_c"]))
        cols["tcab"].append(x["cabin_c"][:-1])
        cols["dtcab"].append(np.diff(x["cabin_c"]))
        cols["p"].append(x["p_w"][:-1])
        cols["qv"].append(x["q_vent_w"][:-1])
        cols["amb"].append(x["amb"][:-1])
        cols["soc"].append(x["soc"][:-1])
    c = {k: np.concatenate(vv) for k, vv in cols.items()}
    v, a, on = c["v"], c["a"], c["on"].astype(float)
    pa = np.maximum(v * a, 0.0)
    # --- coolant heat balance: grid over the knee, linear LS for the rest
    best = None
    for knee in np.arange(70.0, 100.1, 2.5):
        kx = np.maximum(c["tcl"] - knee, 0.0)
        X = np.column_stack([on, on * v, on * v ** 3, on * pa, -(c["tcl"] - c["amb"]), -kx, -c["p"]])
        use = [0, 1, 2, 3, 4, 6] + ([5] if np.count_nonzero(kx) > 20 else [])
        th, *_ = np.linalg.lstsq(X[:, use], c["dtcl"], rcond=None)
        full = np.zeros(7)
        full[use] = th
        rmse = float(np.sqrt(np.mean((X @ full - c["dtcl"]) ** 2)))
        if best is None or rmse < best[0]:
            best = (rmse, knee, full)
    rmse_cl, knee, th = best
    # --- heat-forced threshold: coolant at engine starts while standing still (no traction need)
    onb, on_next = c["on"], c["on_next"]
    still = (v < 0.3) & (np.abs(a) < 0.05)
    starts = (~onb) & on_next & still
    stops = onb & ~on_next & still
    if np.count_nonzero(starts) >= 1:
        thr_on = float(np.median(c["tcl"][starts]))
        src = f"{int(np.count_nonzero(starts))} engine starts at standstill"
    else:
        thr_on, src = PRIOR_ON_THRESHOLD_C, "prior (no engine start at standstill in the logs)"
    thr_off = float(np.median(c["tcl"][stops])) if np.count_nonzero(stops) else thr_on + 3.0
    thr_off = max(thr_off, thr_on + 0.5)
    # --- supervisory logic (no heat request): logistic regression of on[k+1] on on[k] and the
    # preview/SOC features, trained where the coolant is clear of the heat request
    clear = c["tcl"] > thr_off + 1.0
    Xl = np.column_stack([np.ones_like(v), onb, v, v * a, v ** 3 / 100.0, c["soc"]])
    w_logit = _logit_fit(Xl[clear], on_next[clear])
    pred_on = (Xl @ w_logit) > 0.0
    acc = float(np.mean(pred_on[clear] == on_next[clear]))
    # --- cabin: driven by the vent air's enthalpy relative to the cabin air (a high flow of
    # lukewarm air carries the same P_DAHP as a low flow of hot air, but heats the cabin less)
    Xc = np.column_stack([c["qv"], -(c["tcab"] - c["amb"]), np.ones_like(v)])
    thc, *_ = np.linalg.lstsq(Xc, c["dtcab"], rcond=None)
    rmse_cab = float(np.sqrt(np.mean((Xc @ thc - c["dtcab"]) ** 2)))
    return CoolantModel(
        heat_on_k_per_s=float(th[0]), heat_v_k_per_m=float(th[1]),
        heat_v3_k_s2_per_m3=float(th[2]), heat_pa_k_s2_per_m2=float(th[3]),
        loss_per_s=float(th[4]), knee_c=float(knee), knee_loss_per_s=float(th[5]),
        heater_k_per_j=float(th[6]), on_logit_w=tuple(float(x) for x in w_logit),
        engine_on_threshold_c=thr_on,
        engine_off_threshold_c=thr_off, cabin_k_per_j=float(thc[0]),
        cabin_loss_per_s=float(thc[1]), cabin_offset_k_per_s=float(thc[2]),
        fit={"samples": int(len(v)), "logs": len(logs), "rmse_dcoolant_k_per_s": rmse_cl,
             "rmse_dcabin_k_per_s": rmse_cab, "engine_on_accuracy": acc,
             "threshold_source": src, "source": source})


def _logit_fit(X: np.ndarray, y: np.ndarray, l2: float = 1e-3, iters: int = 50) -> np.ndarray:
    """L2-regularized logistic regression by Newton steps (few features, many samples)."""
    w = np.zeros(X.shape[1])
    yf = y.astype(float)
    for _ in range(iters):
        z = np.clip(X @ w, -30, 30)
        p = 1.0 / (1.0 + np.exp(-z))
        g = X.T @ (p - yf) + l2 * w
        h = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(X.shape[1])
        step = np.linalg.solve(h, g)
        w -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    return w
