"""Identified HVAC models used by the controllers: the paper's vent temperature regression and the
blower airflow map. Both are fitted from measurements (``ecoheat sysid``) and stored as data."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ecoheat_core.lookup import interp_held
from ecoheat_core.params import PARAMS_DIR, ParamError
from ecoheat_core.types import HVAC_TSP_RANGE_C

TAIN_MODEL_PATH = PARAMS_DIR / "tain_model.json"
TSP_MIN_PRIUS_C = HVAC_TSP_RANGE_C[0]  # lowest setpoint of the Prius HVAC (the paper's underline T_sp)


@dataclass(frozen=True, kw_only=True)
class TainModel:
    """``T_ain = a1 T_sp + a2 (T_sp - 15) T_cl + a3 T_sp^2 + a4`` (all in C).

    The form is written once, in ``_factors`` (``features`` = the regressor columns, their
    product) and ``features_dtsp`` (the columns' derivative in T_sp, next to it): the fits
    (``identify.sysid``, ``identify.calibrate``), ``predict`` and the MPC's T_sp polynomial
    (``tsp_poly``) and linearization (``dt_ain_dtsp``) all derive from these."""

    a1: float
    a2: float
    a3: float
    a4: float
    rmse_fit_c: float = float("nan")
    rmse_holdout_c: float = float("nan")

    @staticmethod
    def _factors(tsp_c, coolant_c) -> tuple[np.ndarray, np.ndarray]:
        """The form, written once: feature j = u_j * w_j, ``u = [T_sp, T_sp - 15, T_sp, 1]``,
        ``w = [1, T_cl, T_sp, 1]`` (stacked on the last axis)."""
        tsp, tcl = np.broadcast_arrays(np.asarray(tsp_c, dtype=float),
                                       np.asarray(coolant_c, dtype=float))
        one = np.ones_like(tsp)
        return (np.stack([tsp, tsp - TSP_MIN_PRIUS_C, tsp, one], axis=-1),
                np.stack([one, tcl, tsp, one], axis=-1))

    @staticmethod
    def features(tsp_c, coolant_c) -> np.ndarray:
        """Regressor columns ``[T_sp, (T_sp - 15) T_cl, T_sp^2, 1]``: scalars or arrays (broadcast),
        the columns on the last axis (shape ``(..., 4)``); a design matrix for arrays of samples."""
        u, w = TainModel._factors(tsp_c, coolant_c)
        return u * w

    @staticmethod
    def features_dtsp(tsp_c, coolant_c) -> np.ndarray:
        """d/dT_sp of ``features`` (same shapes): ``[1, T_cl, 2 T_sp, 0]``."""
        tsp, tcl = np.broadcast_arrays(np.asarray(tsp_c, dtype=float),
                                       np.asarray(coolant_c, dtype=float))
        return np.stack([np.ones_like(tsp), tcl, 2.0 * tsp, np.zeros_like(tsp)], axis=-1)

    @property
    def coeffs(self) -> tuple[float, float, float, float]:
        return (self.a1, self.a2, self.a3, self.a4)

    @classmethod
    def from_coeffs(cls, a, **kw) -> "TainModel":
        """From a fitted coefficient vector (the order of ``features``' columns)."""
        return cls(a1=float(a[0]), a2=float(a[1]), a3=float(a[2]), a4=float(a[3]), **kw)

    def _dot(self, f: np.ndarray) -> np.ndarray:
        # explicit, fixed-order sum (not BLAS): the same bits on every machine
        return self.a1 * f[..., 0] + self.a2 * f[..., 1] + self.a3 * f[..., 2] + self.a4 * f[..., 3]

    def predict(self, tsp_c, coolant_c) -> np.ndarray:
        """T_ain (C), vectorized over ``features``' broadcast shape. Summed as sum_j (a_j u_j) w_j,
        left to right: the rounding of the formula as first written, so that recorded runs
        replay bit for bit."""
        u, w = self._factors(tsp_c, coolant_c)
        return (self.a1 * u[..., 0] * w[..., 0] + self.a2 * u[..., 1] * w[..., 1]
                + self.a3 * u[..., 2] * w[..., 2] + self.a4 * u[..., 3] * w[..., 3])

    def t_ain_c(self, tsp_c: float, coolant_c: float) -> float:
        return float(self.predict(tsp_c, coolant_c))

    def dt_ain_dtsp(self, tsp_c, coolant_c):
        """dT_ain/dT_sp; a float for scalar inputs, an array for arrays."""
        d = self._dot(self.features_dtsp(tsp_c, coolant_c))
        return float(d) if d.ndim == 0 else d

    def tsp_poly(self, coolant_c) -> tuple:
        """T_ain as a polynomial in T_sp at this coolant, ``(q2, q1, q0)`` with
        ``T_ain = q2 T_sp^2 + q1 T_sp + q0`` (the form is quadratic in T_sp). Taylor at T_sp = 0
        from ``predict`` and ``features_dtsp``; floats for a scalar coolant, else arrays. (The same
        bits as the coefficients first written by hand: a4 - 15 a2 T_cl, a1 + a2 T_cl, a3.)"""
        tcl = np.asarray(coolant_c, dtype=float)
        zero, one = np.zeros_like(tcl), np.ones_like(tcl)
        d0 = self.features_dtsp(zero, tcl)
        q0 = self.predict(zero, tcl)
        q1 = self._dot(d0)
        q2 = 0.5 * self._dot(self.features_dtsp(one, tcl) - d0)  # derivative is linear: exact
        if tcl.ndim == 0:
            return float(q2), float(q1), float(q0)
        return q2, q1, q0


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
