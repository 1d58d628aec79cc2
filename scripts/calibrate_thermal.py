#!/usr/bin/env python3
"""Calibration of the unpublished thermal parameters against *physical* targets only, never a
saving: the EPA tests of the car (``ecoheat_core.experiments.validate``: FTP and HWFET at 24 C
HVAC off, the cold FTP at -6.7 C with heater and defroster, the cold/warm fuel ratio) and the
paper's cold-weather cases on the seeded city family x 3 driver seeds (constant heating 23 C /
40 %, warm start: -8 C forced on for heat in the long stop, -11 C two heat-forced periods, +6 C
none, E_DAHE 1.6-2.1 MJ at -8 and -11 C, each on >= 90 % of the trips).

Swept (ranges: ../shared/REFERENCE.md section 3 and the parameter file's estimates): the heater
core's UA (sets the heater's draw on the coolant at a given blower flow), the engine block's
loss to ambient (with the 50 kJ/K heat capacity, how fast the coolant falls at a stop), the
coolant temperature at which the engine stops running for heat. Each point is screened on the
EPA tests and validate's quick subset (3 family trips x 1 seed); the points that pass are run on
the whole family x 3 seeds. The script prints every point, marks the ones meeting every target,
and says which targets no point meets (a conflict, reported, not dropped).

``--consistency`` adds, for the points run on the whole family, the 30 s coolant forecast error
of the identified coolant model (params/coolant_model.json, the controller side) against the
plant: a calibration that the identified model no longer describes needs that model re-identified
(the project's bound: p95 < 4 K, tests/test_eco_heating_sim.py).

    .venv/bin/python scripts/calibrate_thermal.py [--jobs 2] [--consistency]

Last run (2026-12-21; the tested car's NiMH pack; the engine running for heat as any running
engine; 32 points): every point meets the four EPA targets; the -11 C two-periods case leaves 2
points through the screen (heat off at 65 C, block 14 W/K, heater core 125 or 140 W/K), both of
which meet every target on the whole family. The one in use (125 W/K) has the larger margin on
the paper's cases (lowest share 97 % against 93 %) and the smaller coolant forecast error of the
controller side's model (p95 2.26 K against 2.64 K); the controller side was then re-identified
on it (``ecoheat sysid --calibrate``). No saving entered the choice. The chosen values live in
ecoheat_core/params/prius2017.toml (docs/calibration.md).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[1])]

HEATER_CORE_UA_W_PER_K = (125.0, 140.0, 155.0, 180.0)
BLOCK_UA_W_PER_K = (14.0, 17.0, 18.0, 20.0)
HEAT_OFF_COOLANT_C = (65.0, 67.0)
EPA_KEYS = ("ftp_mpg", "hwfet_mpg", "cold_ftp_mpg", "cold_warm_fuel_ratio")


def overrides(ua: float, block: float, off: float, ehr: tuple[float, float] | None = None) -> dict:
    th = {"heater_core_ua_w_per_k": ua, "engine_loss_ua_w_per_k": block}
    if ehr is not None:
        th.update(ehr_exhaust_share=ehr[0], ehr_valve_open_coolant_c=ehr[1])
    return {"thermal": th, "supervisor": {"heat_off_coolant_c": off}}


def _params(ov: dict):
    from ecoheat_core.vehicle.params import load_vehicle_params

    return load_vehicle_params(overrides=ov)


def screen(ov: dict) -> dict:
    from ecoheat_core.experiments import validate as V

    epa = V.epa_tests(vehicle_overrides=ov)
    cases = V.paper_cases(V.QUICK_TRIPS, V.QUICK_SEEDS, vehicle_params=_params(ov))
    return {"ov": ov, "epa": {k: epa[k] for k in EPA_KEYS}, "epa_met": epa["targets_met"],
            "quick_shares": cases["shares"]}


def full(ov: dict, consistency: bool) -> dict:
    from ecoheat_core.experiments import validate as V

    vp = _params(ov)
    r = V.run(vehicle_overrides=ov)
    out = {"ov": ov, "epa": {k: r[k] for k in EPA_KEYS}, "targets_met": r["targets_met"],
           "shares": r["paper_cases"]}
    if consistency:
        out["coolant_forecast_k"] = coolant_forecast_error(vp)
    return out


def coolant_forecast_error(vp) -> tuple[float, float]:
    """Mean and p95 |error| (K) of the identified coolant model's 30 s forecast on the plant
    (as tests/test_eco_heating_sim.py computes it)."""
    import numpy as np

    from ecoheat_core.experiments import eco_heating as eh
    from ecoheat_core.heating.coolant_model import _prepare
    from ecoheat_core.identify.calibrate import vehicle_log
    from ecoheat_core.loop.run import simulate_profile
    from ecoheat_core.profiles import default_profile_arrays, extend_third_stop

    models, _, cm, _ = eh.resolve_models()
    t, v = extend_third_stop(*default_profile_arrays())
    errs = []
    for amb in (-8.0, 3.0):
        res = simulate_profile(t, v, ambient_c=amb, heating="constant", seed=3, params=vp)
        lg = _prepare(vehicle_log(res, amb), models.blower)
        for k in range(0, len(lg["t_s"]) - 31, 5):
            f = cm.predict_coolant(lg["coolant_c"][k], lg["v"][k:k + 31], lg["p_w"][k:k + 30], amb,
                                   soc=lg["soc"][k], on0=bool(lg["engine_on"][k]))
            errs.append(f[-1] - lg["coolant_c"][k + 30])
    e = np.abs(errs)
    return float(e.mean()), float(np.percentile(e, 95))


def _label(ov: dict) -> str:
    th, sp = ov["thermal"], ov["supervisor"]
    ehr = (f" EHR={th['ehr_exhaust_share']:.2f}<{th['ehr_valve_open_coolant_c']:.0f}C"
           if "ehr_exhaust_share" in th else "")
    return (f"UA_hc={th['heater_core_ua_w_per_k']:.0f} UA_blk={th['engine_loss_ua_w_per_k']:.0f} "
            f"off={sp['heat_off_coolant_c']:.0f}{ehr}")


def _epa(e: dict) -> str:
    return (f"FTP {e['ftp_mpg']:.1f} HWFET {e['hwfet_mpg']:.1f} cold {e['cold_ftp_mpg']:.1f} "
            f"ratio {e['cold_warm_fuel_ratio']:.2f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--consistency", action="store_true")
    ap.add_argument("--ehr", type=float, nargs=2, metavar=("SHARE", "VALVE_C"),
                    help="sweep with the exhaust heat recirculator on: the share of the exhaust heat "
                         "into the coolant below the valve's temperature (off in the calibrated plant)")
    args = ap.parse_args()
    ehr = tuple(args.ehr) if args.ehr else None
    grid = [overrides(*x, ehr=ehr)
            for x in itertools.product(HEATER_CORE_UA_W_PER_K, BLOCK_UA_W_PER_K, HEAT_OFF_COOLANT_C)]
    with ProcessPoolExecutor(args.jobs) as ex:
        screened = list(ex.map(screen, grid))
        passing = []
        for s in screened:
            ok = s["epa_met"]["ftp_mpg"] and s["epa_met"]["hwfet_mpg"] and all(v == 1.0 for v in s["quick_shares"].values())
            print(f"{'screen ok' if ok else '         '}  {_label(s['ov'])}  {_epa(s['epa'])}  quick "
                  + " ".join(f"{k}={v:.2f}" for k, v in s["quick_shares"].items()), flush=True)
            if ok:
                passing.append(s["ov"])
        results = list(ex.map(full, passing, [args.consistency] * len(passing)))
    print("\nwhole family x 3 seeds:")
    met_by_any: dict[str, bool] = {}
    for r in results:
        tm = r["targets_met"]
        for k, v in tm.items():
            met_by_any[k] = met_by_any.get(k, False) or v
        cf = r.get("coolant_forecast_k")
        print(f"{'MEETS ALL' if all(tm.values()) else '         '}  {_label(r['ov'])}  {_epa(r['epa'])}  "
              + " ".join(f"{k}={v:.2f}" for k, v in r["shares"].items())
              + (f"  coolant forecast mean {cf[0]:.2f} K p95 {cf[1]:.2f} K" if cf else "")
              + ("" if all(tm.values()) else "  missed: " + ",".join(k for k, v in tm.items() if not v)), flush=True)
    never = [k for k, v in met_by_any.items() if not v]
    if never:
        print(f"\nno point meets: {', '.join(never)} (a conflict with the plant outside these parameters: "
              "docs/calibration.md)")
    vp = _params({})
    print(f"in use: UA_hc={vp.thermal.heater_core_ua_w_per_k:.0f} W/K UA_blk={vp.thermal.engine_loss_ua_w_per_k:.0f} W/K "
          f"C={vp.thermal.coolant_heat_capacity_j_per_k / 1e3:.0f} kJ/K off={vp.supervisor.heat_off_coolant_c:.0f} C")
    return 0


if __name__ == "__main__":
    sys.exit(main())
