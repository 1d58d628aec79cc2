"""Identified HVAC models used by the controllers: the paper's vent temperature regression and the
blower airflow map. Both are fitted from measurements (``ecoheat sysid``) and stored as data."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

from ecoheat_core.lookup import interp_held
from ecoheat_core.params import PARAMS_DIR, ParamError

TAIN_MODEL_PATH = PARAMS_DIR / "tain_model.json"
TSP_MIN_PRIUS_C = 15.0  # lowest setpoint of the Prius HVAC (the paper's underline T_sp)


@dataclass(frozen=True, kw_only=True)
class TainModel:
    """``T_ain = a1 T_sp + a2 (T_sp - 15) T_cl + a3 T_sp^2 + a4`` (all in C)."""

    a1: float
    a2: float
    a3: float
    a4: float
    rmse_fit_c: float = float("nan")
    rmse_holdout_c: float = float("nan")

    def t_ain_c(self, tsp_c: float, coolant_c: float) -> float:
        return (self.a1 * tsp_c + self.a2 * (tsp_c - TSP_MIN_PRIUS_C) * coolant_c
                + self.a3 * tsp_c * tsp_c + self.a4)

    def dt_ain_dtsp(self, tsp_c: float, coolant_c: float) -> float:
        return self.a1 + self.a2 * coolant_c + 2.0 * self.a3 * tsp_c


@dataclass(frozen=True, kw_only=True)
class BlowerMap:
    """Monotonic PWM (%) to air mass flow (kg/s) table, piecewise linear, with its exact inverse."""

    w_bl_pct: tuple[float, ...]
    m_bl_kgps: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.w_bl_pct) != len(self.m_bl_kgps) or len(self.w_bl_pct) < 2:
            raise ParamError("BlowerMap: w_bl_pct and m_bl_kgps need equal length >= 2")
        for seq, name in ((self.w_bl_pct, "w_bl_pct"), (self.m_bl_kgps, "m_bl_kgps")):
            if any(not math.isfinite(x) for x in seq) or any(b <= a for a, b in zip(seq, seq[1:])):
                raise ParamError(f"BlowerMap.{name}: must be finite and strictly increasing")

    def flow_kgps(self, w_bl_pct: float) -> float:
        return interp_held(w_bl_pct, self.w_bl_pct, self.m_bl_kgps)

    def pwm_pct(self, m_bl_kgps: float) -> float:
        return interp_held(m_bl_kgps, self.m_bl_kgps, self.w_bl_pct)


@dataclass(frozen=True, kw_only=True)
class HvacModels:
    tain: TainModel
    blower: BlowerMap
    source: str = ""


def save_hvac_models(models: HvacModels, path: Path = TAIN_MODEL_PATH, extra: dict | None = None) -> None:
    doc = {"tain": asdict(models.tain),
           "blower": {"w_bl_pct": list(models.blower.w_bl_pct),
                      "m_bl_kgps": list(models.blower.m_bl_kgps)},
           "source": models.source}
    if extra:
        doc["identification"] = extra
    path.write_text(json.dumps(doc, indent=2) + "\n")


def load_hvac_models(path: Path = TAIN_MODEL_PATH) -> HvacModels:
    try:
        doc = json.loads(Path(path).read_text())
        tain = TainModel(**doc["tain"])
        blower = BlowerMap(w_bl_pct=tuple(doc["blower"]["w_bl_pct"]),
                           m_bl_kgps=tuple(doc["blower"]["m_bl_kgps"]))
    except FileNotFoundError:
        raise ParamError(f"{path}: identified HVAC model not found (run `ecoheat sysid`)") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ParamError(f"{path}: malformed identified HVAC model ({exc})") from None
    for k in ("a1", "a2", "a3", "a4"):
        if not math.isfinite(getattr(tain, k)):
            raise ParamError(f"{path}: tain.{k} is not finite")
    return HvacModels(tain=tain, blower=blower, source=str(doc.get("source", "")))
