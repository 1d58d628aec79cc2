"""Thermal comfort of the occupants, defined once: ISO 7730 PMV/PPD (pythermalcomfort), the
per-trip comfort figures, and heat/comfort parity of an eco trip against constant heating.

Used by the experiments (evaluation, after the trip) and by the tablet's HVAC panel (the server's
frame, at a low rate). Never on the MPC's per-second path: pythermalcomfort compiles with numba
(seconds at the first import), so it is imported lazily, and the server loads it off the tick
thread (``ComfortMeter``).

Inputs of the index (``ComfortParams``, data in ``params/comfort.json``, strictly loaded):
- air temperature: the cabin air;
- mean radiant temperature: for evaluation the plant's interior node (seats, trim; supplied by
  the caller); on the controller side, where no car signal carries it, the controller's own cabin
  estimate (``MrtEstimate``: the measured cabin air through a first-order lag, the interior's
  response to the air);
- relative air speed: still cabin air plus the vent jets, ``v = v_still + Q / A_jet`` with the
  volume flow Q of the blower (identified blower map on the controller side, the plant's flow for
  evaluation), then ISO 7730's activity correction (pythermalcomfort ``v_relative``);
- winter clothing 1.0 clo, a seated driver 1.2 met, humidity fixed (fresh-air mode; PMV moves by
  < 0.1 between 15 and 45 % RH at 20 C).

Per trip (``trip_comfort``), after the warm-up (``warmup_end_s``): time-mean PMV and PPD, time-mean
cabin air, minutes with the cabin air below the floor (18 C, about PMV -1 in winter clothing).
Parity (``parity``): E_DAHE within +-3 % (mean delivered power where the trips differ in length),
time-mean PMV within 0.1 (or cabin air within 0.5 C), and no more minutes below the floor.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecoheat_core.heating.models import load_hvac_models
from ecoheat_core.params import PARAMS_DIR, ParamError, bounded, from_mapping, load_json

COMFORT_PATH = PARAMS_DIR / "comfort.json"
RHO_AIR_KGPM3 = 1.2  # cabin air near 20 C (volume flow of the blower's mass flow)


@dataclass(frozen=True, kw_only=True)
class ComfortParams:
    """The comfort index's inputs and the comfort limits. Out-of-range values are refused with
    the key named (at load, and when built directly)."""

    clo: float = bounded(1.0, lo=0.3, hi=2.0, doc="clothing insulation, clo (winter: ~1.0)")
    met: float = bounded(1.2, lo=0.8, hi=2.0, doc="metabolic rate, met (seated driving: ~1.2)")
    rh_pct: float = bounded(30.0, lo=5.0, hi=95.0, doc="cabin relative humidity, %")
    still_air_mps: float = bounded(0.1, lo=0.0, hi=0.5, doc="air speed with the blower off")
    jet_area_m2: float = bounded(0.5, lo=0.05, hi=2.0,
                                 doc="cross-section of the vent jets at the occupants, m^2")
    floor_c: float = bounded(18.0, lo=12.0, hi=22.0,
                             doc="absolute cabin-air floor (about PMV -1 in winter clothing)")
    mrt_lag_s: float = bounded(900.0, lo=30.0, hi=7200.0,
                               doc="controller side: time constant of the interior (MRT) "
                                   "behind the cabin air, s")
    warm_start_warmup_s: float = bounded(100.0, lo=0.0, hi=1800.0,
                                         doc="warm start: comfort counted from this time on")
    eval_period_s: float = bounded(5.0, lo=0.1, hi=60.0,
                                   doc="server: the comfort index is recomputed this often")
    # parity thresholds (defined once, here)
    parity_e_dahe_pct: float = bounded(3.0, lo=0.0, hi=50.0)
    parity_pmv: float = bounded(0.1, lo=0.0, hi=2.0)
    parity_cabin_c: float = bounded(0.5, lo=0.0, hi=5.0)
    # the floor's allowance: degree-minutes below floor_c beyond the baseline's own, per 10 min
    # of trip. 0.5 K min per 10 min is a time-mean shortfall of 0.05 K; at ISO 7730's PMV
    # sensitivity to air temperature near the floor (about 0.1-0.15 per K at 1.0 clo, 1.2 met)
    # that moves the trip's mean PMV by < 0.01, a tenth of the PMV parity band above
    parity_floor_kmin_per_10min: float = bounded(0.5, lo=0.0, hi=10.0)
    note: str = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
            v = getattr(self, f.name)
            if lo is None and hi is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParamError(f"ComfortParams.{f.name}: value {v!r} is not a finite number")
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise ParamError(f"ComfortParams.{f.name}: value {v!r} outside {lo}..{hi}")


def load_comfort_params(path: str | Path = COMFORT_PATH) -> ComfortParams:
    """Strict load: unknown keys, wrong types, out-of-range values refused with the key named."""
    doc = load_json(path, "comfort parameters", "restore params/comfort.json")
    if not isinstance(doc, dict):
        raise ParamError(f"{path}: expected an object")
    return from_mapping(ComfortParams, doc, source=str(path))


def save_comfort_params(p: ComfortParams, path: str | Path = COMFORT_PATH) -> None:
    Path(path).write_text(json.dumps(dataclasses.asdict(p), indent=2) + "\n")


_DEFAULT: ComfortParams | None = None


def default_params() -> ComfortParams:
    """The file's parameters (loaded once)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_comfort_params()
    return _DEFAULT


# ---------------------------------------------------------------------- the index
def air_speed_mps(m_bl_kgps, p: ComfortParams | None = None):
    """Air speed at the occupants from the blower's mass flow (before the activity correction)."""
    p = p or default_params()
    q = np.maximum(np.asarray(m_bl_kgps, dtype=float), 0.0) / RHO_AIR_KGPM3
    return p.still_air_mps + q / p.jet_area_m2


def pmv_ppd(air_c, mrt_c, m_bl_kgps, p: ComfortParams | None = None):
    """ISO 7730 PMV and PPD (pythermalcomfort ``pmv_ppd_iso``), arrays broadcast. Outside the
    standard's applicability range (e.g. a cabin below 10 C) the formula is extrapolated, not
    refused: ``iso_range_mask`` says which samples are inside it."""
    # lazy: pythermalcomfort (about 4 s to import; the server's tick thread must not wait)
    from pythermalcomfort.environment import v_relative
    from pythermalcomfort.models import pmv_ppd_iso

    p = p or default_params()
    tdb, tr = np.broadcast_arrays(np.asarray(air_c, float), np.asarray(mrt_c, float))
    vr = v_relative(np.broadcast_to(air_speed_mps(m_bl_kgps, p), tdb.shape), p.met)
    r = pmv_ppd_iso(tdb=tdb, tr=tr, vr=vr, rh=p.rh_pct, met=p.met, clo=p.clo,
                    limit_inputs=False, round_output=False)
    return np.asarray(r.pmv, float), np.asarray(r.ppd, float)


def iso_range_mask(air_c, mrt_c) -> np.ndarray:
    """Samples inside ISO 7730's applicability range for air and radiant temperature."""
    a, r = np.broadcast_arrays(np.asarray(air_c, float), np.asarray(mrt_c, float))
    return (a >= 10.0) & (a <= 30.0) & (r >= 10.0) & (r <= 40.0)


# ---------------------------------------------------------------------- per trip
def warmup_end_s(cold_start: bool, constant_t_s=None, constant_cabin_c=None,
                 p: ComfortParams | None = None) -> float | None:
    """When comfort starts to count: a warm start after ``warm_start_warmup_s`` (the paper's
    100 s); a cold start once constant heating's cabin air first reaches the floor (None if it
    never does: the whole trip is warm-up)."""
    p = p or default_params()
    if not cold_start:
        return p.warm_start_warmup_s
    t = np.asarray(constant_t_s, float)
    c = np.asarray(constant_cabin_c, float)
    hit = np.nonzero(c >= p.floor_c)[0]
    return float(t[hit[0]]) if hit.size else None


def trip_comfort(t_s, air_c, mrt_c, m_bl_kgps, *, t_from_s: float | None,
                 p: ComfortParams | None = None, period_s: float = 1.0) -> dict:
    """Comfort figures of one trip from ``t_from_s`` on, sampled every ``period_s`` (the trace
    is at 10 Hz; PMV is evaluated at 1 Hz by default)."""
    p = p or default_params()
    t = np.asarray(t_s, float)
    out = {"from_s": t_from_s, "pmv_mean": None, "ppd_mean": None, "cabin_c_mean": None,
           "mrt_c_mean": None, "minutes_below_floor": None, "kmin_below_floor": None,
           "floor_c": p.floor_c,
           "pmv_outside_iso_share": None, "samples": 0}
    if t_from_s is None or t.size < 2:
        return out
    dt = float(np.median(np.diff(t)))
    stride = max(int(round(period_s / dt)), 1)
    sel = np.nonzero(t >= t_from_s)[0][::stride]
    if sel.size == 0:
        return out
    a = np.asarray(air_c, float)
    r = np.asarray(mrt_c, float)
    m = np.asarray(m_bl_kgps, float)
    pmv, ppd = pmv_ppd(a[sel], r[sel], m[sel], p)
    after = t >= t_from_s  # minutes below the floor from every sample, not the subsample
    out.update(pmv_mean=float(np.mean(pmv)), ppd_mean=float(np.mean(ppd)),
               cabin_c_mean=float(np.mean(a[after])), mrt_c_mean=float(np.mean(r[after])),
               minutes_below_floor=float(np.count_nonzero(a[after] < p.floor_c) * dt / 60.0),
               kmin_below_floor=float(np.sum(np.maximum(p.floor_c - a[after], 0.0)) * dt / 60.0),
               pmv_outside_iso_share=float(1.0 - np.mean(iso_range_mask(a[sel], r[sel]))),
               samples=int(sel.size))
    return out


# ---------------------------------------------------------------------- parity
def parity(eco: dict, constant: dict, *, unequal_length: bool = False,
           p: ComfortParams | None = None) -> dict:
    """Is an eco trip at heat and comfort parity with constant heating on the same trip and
    seed? ``eco`` / ``constant``: ``e_dahe_mj``, ``duration_s`` and the ``comfort`` figures of
    ``trip_comfort``. ``unequal_length``: compare the mean delivered power (E_DAHE / trip time)
    instead of E_DAHE (trips of different length, as in the combined experiment).

    Returns ``parity_ok``, the ``failed`` conditions (names with the figures), and the gaps."""
    p = p or default_params()
    failed = []
    if unequal_length:
        e = eco["e_dahe_mj"] / eco["duration_s"]
        c = constant["e_dahe_mj"] / constant["duration_s"]
        what = "mean delivered power"
    else:
        e, c = eco["e_dahe_mj"], constant["e_dahe_mj"]
        what = "E_DAHE"
    heat_gap = (e - c) / c * 100.0 if c > 0 else math.nan
    if not (abs(heat_gap) <= p.parity_e_dahe_pct):
        failed.append(f"heat: {what} {heat_gap:+.1f} % (limit +-{p.parity_e_dahe_pct:g} %)")
    ce, cc = eco.get("comfort") or {}, constant.get("comfort") or {}
    pmv_gap = cab_gap = below_extra = None
    if ce.get("pmv_mean") is None or cc.get("pmv_mean") is None:
        failed.append("comfort: no comfort figures (the warm-up never ended)")
    else:
        pmv_gap = ce["pmv_mean"] - cc["pmv_mean"]
        cab_gap = ce["cabin_c_mean"] - cc["cabin_c_mean"]
        # one-sided: a warmer cabin is at least as comfortable (the heat it costs is bounded by
        # the E_DAHE band above)
        if not (pmv_gap >= -p.parity_pmv or cab_gap >= -p.parity_cabin_c):
            failed.append(f"comfort: PMV {pmv_gap:+.2f} (limit -{p.parity_pmv:g}) and cabin air "
                          f"{cab_gap:+.2f} C (limit -{p.parity_cabin_c:g} C)")
        if ce.get("kmin_below_floor") is not None and cc.get("kmin_below_floor") is not None:
            below_extra = ce["kmin_below_floor"] - cc["kmin_below_floor"]
            allowed = p.parity_floor_kmin_per_10min * float(eco.get("duration_s", 0.0)) / 600.0
            if below_extra > allowed + 1e-9:
                failed.append(f"floor: {below_extra:+.2f} K min more below {p.floor_c:g} C "
                              f"(allowed {allowed:.2f})")
    return {"parity_ok": not failed, "failed": failed, "heat_gap_pct": heat_gap,
            "heat_basis": what, "pmv_gap": pmv_gap, "cabin_gap_c": cab_gap,
            "kmin_below_floor_extra": below_extra}


# ---------------------------------------------------------------------- controller side
class MrtEstimate:
    """The controller's own estimate of the mean radiant temperature: the measured cabin air
    through a first-order lag (the interior's response to the air), started at the first air
    reading (a warm start's interior is at the air's temperature, a cold start's too)."""

    def __init__(self, lag_s: float) -> None:
        self.lag_s = float(lag_s)
        self.value_c: float | None = None
        self._t_s: float | None = None

    def update(self, t_s: float, air_c: float) -> float | None:
        if not (math.isfinite(t_s) and math.isfinite(air_c)):
            return self.value_c
        if self.value_c is None or self._t_s is None or t_s < self._t_s:
            self.value_c, self._t_s = float(air_c), float(t_s)
            return self.value_c
        a = 1.0 - math.exp(-(t_s - self._t_s) / self.lag_s)
        self.value_c += a * (air_c - self.value_c)
        self._t_s = float(t_s)
        return self.value_c


class ComfortMeter:
    """Controller-side comfort for the tablet: cabin air measured, MRT estimated
    (``MrtEstimate``), air speed from the blower PWM by the identified blower map. ``update``
    is cheap every tick (the MRT lag); the index itself is recomputed every ``eval_period_s``
    of data time, and only once pythermalcomfort has been loaded in a background thread (until
    then ``pmv`` is None and ``status`` "loading")."""

    _backend_ready = threading.Event()
    _backend_error: str | None = None
    _backend_lock = threading.Lock()
    _backend_started = False

    def __init__(self, p: ComfortParams | None = None, blower=None, *, background: bool = True):
        self.p = p or default_params()
        if blower is None:
            blower = load_hvac_models().blower
        self.blower = blower
        self.mrt = MrtEstimate(self.p.mrt_lag_s)
        self._next_s: float | None = None
        self.last: dict = {"pmv": None, "ppd": None, "mrt_c": None, "air_speed_mps": None,
                           "status": "loading"}
        if background:
            self.load_backend_async()
        else:
            self._load_backend()

    @classmethod
    def _load_backend(cls) -> None:
        try:
            pmv_ppd(20.0, 20.0, 0.07, ComfortParams())  # import + first (compiled) call
        except Exception as exc:  # noqa: BLE001 - reported in the status, never raised
            cls._backend_error = f"{type(exc).__name__}: {exc}"
        cls._backend_ready.set()

    @classmethod
    def load_backend_async(cls) -> None:
        with cls._backend_lock:
            if cls._backend_started:
                return
            cls._backend_started = True
        threading.Thread(target=cls._load_backend, name="ecoheat-comfort-load",
                         daemon=True).start()

    def reset(self) -> None:
        self.mrt = MrtEstimate(self.p.mrt_lag_s)
        self._next_s = None

    def update(self, t_s: float, cabin_c: float, w_bl_pct: float) -> dict:
        """The latest comfort figures (recomputed when due); never raises."""
        try:
            if self._next_s is not None and t_s < self._next_s - self.p.eval_period_s:
                self.reset()  # time went backwards: a new run
            mrt = self.mrt.update(t_s, cabin_c)
            if not self._backend_ready.is_set():
                return self.last
            if self._backend_error is not None:
                self.last = {**self.last, "status": f"unavailable: {self._backend_error}"}
                return self.last
            if self._next_s is not None and t_s < self._next_s:
                return self.last
            self._next_s = t_s + self.p.eval_period_s
            if mrt is None or not (math.isfinite(cabin_c) and math.isfinite(w_bl_pct)):
                self.last = {"pmv": None, "ppd": None, "mrt_c": mrt, "air_speed_mps": None,
                             "status": "no data"}
                return self.last
            m = self.blower.flow_kgps(w_bl_pct)
            pmv, ppd = pmv_ppd(cabin_c, mrt, m, self.p)
            self.last = {"pmv": float(pmv), "ppd": float(ppd), "mrt_c": float(mrt),
                         "air_speed_mps": float(air_speed_mps(m, self.p)), "t_s": float(t_s),
                         "status": "ok"}
        except Exception as exc:  # noqa: BLE001 - a display figure must never cost the tick
            self.last = {**self.last, "status": f"error: {type(exc).__name__}"}
        return self.last
