"""Is the baseline a plausible human? The EU RDE trip-dynamics indicators of one trip.

Regulation (EU) 2017/1151, Annex IIIa, Appendix 7a (as amended by Regulation (EU) 2018/1832;
the bounds are tabulated e.g. in Sci. Rep. 11:7960, 2021, Table 4), from the speed at 1 Hz:

- ``a_i = (v_{i+1} - v_{i-1}) / (2 * 3.6)`` m/s^2 (v in km/h), ``(v*a)_i = v_i a_i / 3.6``;
- ``v*a_pos[95]``: the 95th percentile of ``(v*a)_i`` over the samples with ``a_i > 0.1`` m/s^2;
- ``RPA = sum(dt (v*a)_pos,i) / sum(d_i)`` m/s^2 (relative positive acceleration);
- for the mean speed ``v`` (km/h) of the trip, a trip is *too dynamic* when
  ``v*a_pos[95] > 0.136 v + 14.44`` (v <= 74.6 km/h; ``0.0742 v + 18.966`` above) and *too timid*
  when ``RPA < -0.0016 v + 0.1755`` (v <= 94.05 km/h; 0.025 above).

The regulation applies these per speed category to at least 16 km of driving. Applying them to
one 3.5 km corridor trip is an adaptation of ours: a short trip's indicators scatter more.

Beside them, the figures a reader checks a human against: stops and braking episodes per km,
the share of moving time over the limit, the top speed, and mpg-e (E_eq in US gallons of
gasoline equivalent, 33.705 kWh each: the EPA's figure).
"""

from __future__ import annotations

import numpy as np

from ecoheat_core.units import mps_to_mph  # noqa: F401 - the one conversions module

A_POS_MPS2 = 0.1  # the regulation's threshold of a positive acceleration
BRAKE_MPS2 = -1.0  # a braking episode: deceleration beyond this ...
BRAKE_MIN_S = 1.0  # ... for at least this long, while moving
MOVING_MPS = 1.0
OVER_LIMIT_MPS = 0.5  # a sample counts as over the limit above limit + this (speedometer slack)
KWH_PER_GALLON = 33.705  # EPA: the energy of one US gallon of gasoline, for MPGe
STOP_MPS, REARM_MPS = 0.5, 3.0  # a stop (loop.corridor.count_stops' hysteresis)


def dynamic_bound(v_mean_kmh: float) -> float:
    """The upper bound of v*a_pos[95], m^2/s^3."""
    return 0.136 * v_mean_kmh + 14.44 if v_mean_kmh <= 74.6 else 0.0742 * v_mean_kmh + 18.966


def timid_bound(v_mean_kmh: float) -> float:
    """The lower bound of RPA, m/s^2."""
    return -0.0016 * v_mean_kmh + 0.1755 if v_mean_kmh <= 94.05 else 0.025


def indicators(v_mps, *, v_limit_mps: float, e_eq_j: float | None = None) -> dict:
    """The indicators of a speed trace at 1 Hz (``v_mps``), its limit, and (``e_eq_j``) mpg-e."""
    v = np.asarray(v_mps, float)
    if v.size < 3:
        raise ValueError("RDE indicators need at least 3 samples at 1 Hz")
    vk = v * 3.6
    a = np.zeros_like(v)
    a[1:-1] = (vk[2:] - vk[:-2]) / (2.0 * 3.6)
    va = vk * a / 3.6
    pos = a > A_POS_MPS2
    dist_m = float(np.sum(v))  # 1 s samples
    v_mean_kmh = float(vk.mean())
    va95 = float(np.percentile(va[pos], 95)) if pos.any() else 0.0
    rpa = float(np.sum(va[pos]) / dist_m) if dist_m > 0 else 0.0
    moving = v > MOVING_MPS
    over = float(np.mean(v[moving] > v_limit_mps + OVER_LIMIT_MPS)) if moving.any() else 0.0
    out = {"v_mean_kmh": v_mean_kmh, "va_pos95_m2ps3": va95, "rpa_mps2": rpa,
           "va_pos95_bound": dynamic_bound(v_mean_kmh), "rpa_bound": timid_bound(v_mean_kmh),
           "stops_per_km": _stops(v) / (dist_m / 1e3) if dist_m > 0 else float("nan"),
           "braking_per_km": _brakings(v, a) / (dist_m / 1e3) if dist_m > 0 else float("nan"),
           "over_limit_share": over, "v_max_mps": float(v.max())}
    out["too_dynamic"] = bool(va95 > out["va_pos95_bound"])
    out["too_timid"] = bool(rpa < out["rpa_bound"])
    out["inside"] = not (out["too_dynamic"] or out["too_timid"])
    if e_eq_j is not None and e_eq_j > 0:
        out["mpg_e"] = (dist_m / 1609.344) / (e_eq_j / (KWH_PER_GALLON * 3.6e6))
    return out


def _stops(v: np.ndarray) -> int:
    n, armed = 0, False
    for x in v:
        if armed and x < STOP_MPS:
            n, armed = n + 1, False
        elif x > REARM_MPS:
            armed = True
    return n


def _brakings(v: np.ndarray, a: np.ndarray) -> int:
    """Braking episodes: runs of deceleration beyond BRAKE_MPS2 lasting BRAKE_MIN_S or more,
    while moving."""
    n, run = 0, 0
    for x, ai in zip(v, a):
        if x > MOVING_MPS and ai < BRAKE_MPS2:
            run += 1
            if run == int(BRAKE_MIN_S):
                n += 1
        else:
            run = 0
    return n
