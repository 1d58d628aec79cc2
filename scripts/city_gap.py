"""Where the energy of an EPA test goes on the plant: the energy ledger of a hot-start UDDS and a
HWFET (24 C, HVAC off, the dynamometer driver), per km; with ``--epa`` the EPA tests' figures
(``validate.epa_tests``) of the same plant, so that a candidate cause of the city gap is measured
as one ``--set`` (e.g. ``--set powertrain.aux_power_w=600``).

    .venv/bin/python scripts/city_gap.py [--variant NAME] [--set section.key=JSON ...] [--epa]

Nothing is written: the figures are printed (docs/calibration.md, "The city gap").
"""

from __future__ import annotations

import argparse
import json

from ecoheat_core.experiments import validate as V
from ecoheat_core.loop.run import run_trip
from ecoheat_core.profiles import profile_by_name_or_path
from ecoheat_core.vehicle.params import load_vehicle_params, load_vehicle_variant


def _overrides(pairs) -> dict:
    out: dict = {}
    for p in pairs or ():
        key, val = p.split("=", 1)
        sec, name = key.split(".", 1)
        out.setdefault(sec, {})[name] = json.loads(val)
    return out


def plant(variant: str | None, overrides: dict | None):
    return load_vehicle_variant(variant, overrides) if variant else load_vehicle_params(overrides=overrides)


def ledger(cycle: str, vp, *, ambient_c: float = V.WARM_AMBIENT_C) -> dict:
    """The energy ledger of one warm run of ``cycle`` (kJ per km) and its engine figures."""
    prof = profile_by_name_or_path(cycle)
    rp = V.profile_params(prof.t_s, prof.v_mps, ambient_c=ambient_c, heating="constant", seed=0,
                          label=prof.name, constant_tsp_c=15.0, constant_w_bl_pct=0.0, driver=V.DYNO_DRIVER)
    r = run_trip(rp, vehicle_params=vp, record_trace=True)
    led = r.truth["ledger"]
    km = r.trace["position_m"][-1] / 1000.0
    per_km = {k: v / 1e3 / km for k, v in led.items()}
    tr = r.trace
    brake = sum(-p for p in _wheel_power(tr, vp) if p < 0) * V.TICK_S / 1e3 / km
    per_km["_braking_at_wheels_kj"] = brake
    per_km["_engine_eff"] = led["engine_brake_j"] / led["fuel_j"] if led["fuel_j"] else float("nan")
    per_km["_engine_on_share"] = sum(tr["engine_on"]) / len(tr["engine_on"])
    per_km["_km"] = km
    return per_km


def _wheel_power(tr, vp):
    import numpy as np

    v = np.asarray(tr["v_mps"])
    a = np.asarray(tr["accel_mps2"])
    return vp.body.mass_kg * vp.body.rotating_mass_factor * a * v  # inertial power (its negative part: braking)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--variant", default=None)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--epa", action="store_true", help="also run validate.epa_tests on the plant")
    a = ap.parse_args(argv)
    vp = plant(a.variant, _overrides(a.set))
    keys = ("fuel_j", "engine_brake_j", "wheel_traction_j", "aero_j", "rolling_j", "friction_brake_j",
            "driveline_loss_j", "mg_loss_j", "battery_loss_j", "aux_j", "start_j")
    for cyc in ("udds", "hwfet"):
        L = ledger(cyc, vp)
        print(cyc, f"{L['_km']:.2f} km", " ".join(f"{k[:-2]}={L[k]:.0f}" for k in keys),
              f"braking={L['_braking_at_wheels_kj']:.0f} kJ/km engine_eff={L['_engine_eff']:.3f}"
              f" engine_on={100 * L['_engine_on_share']:.0f} %")
    if a.epa:
        f = V.epa_tests(vehicle_params=vp)
        u = f["uncorrected"]
        print("epa", {k: round(f[k], 2) for k in ("ftp_mpg", "hwfet_mpg", "cold_ftp_mpg", "cold_warm_fuel_ratio")},
              "uncorrected", {k: round(v, 2) for k, v in u.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
