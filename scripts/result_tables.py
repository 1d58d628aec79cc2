"""Markdown tables of an experiment's result for the docs (``ecoheat experiment NAME --json > R.json``,
or ``DIR/result.json`` of ``--out DIR``):

- ``eco-driving`` (docs/eco-driving.md): the headline figures, the baseline's sensitivity rows,
  the RDE indicators per arm, the energy-time front and its targets, where the energy goes (per
  trip kind, and per seed the eco trip against the optimum at the human's time), the A/A check
  and the per-seed table;
- ``eco-heating`` (docs/eco-heating.md): per trip set and temperature group, each eco mode's
  pairs at parity and savings; the failed conditions counted.

    python scripts/result_tables.py eco-driving R.json
"""

import json
import sys
from collections import Counter


def f(x, n=1):
    return "n/a" if x is None else f"{x:.{n}f}"


def pct(x, n=2):
    return "n/a" if x is None else f"{x:+.{n}f} %"


def eco_driving(r: dict) -> None:
    tt = r["trip_time_s"]
    print("| | value |\n|---|---|")
    print(f"| pairs | {r['pairs']} (failed: {len(r['failed'])}) |")
    print(f"| normal / eco E_eq, mean (end's kinetic energy credited) | "
          f"{f(r['normal_e_eq_mj_mean'], 3)} / {f(r['eco_e_eq_mj_mean'], 3)} MJ |")
    ci = r["saving_pct_ci95"]
    print(f"| **saving**, mean +- std, 95 % CI, median, worst pair | **{f(r['saving_pct_mean'])} +- "
          f"{f(r['saving_pct_std'])} %**, [{f(ci[0])}, {f(ci[1])}], {f(r['saving_pct_median'])} %, "
          f"{f(r['worst_pair_saving_pct'])} %; {r['pairs_worse_than_normal']} pairs worse than normal |")
    ck = r["saving_per_km_pct_ci95"]
    print(f"| saving per km | {f(r['saving_per_km_pct_mean'])} %, [{f(ck[0])}, {f(ck[1])}] |")
    print(f"| **trip time**, normal / eco, mean +- std | **{f(tt['normal']['mean'])} +- "
          f"{f(tt['normal']['std'])} / {f(tt['eco']['mean'])} +- {f(tt['eco']['std'])} s** |")
    print(f"| stops per trip, normal / eco | {f(r['stops_mean']['normal'], 2)} / "
          f"{f(r['stops_mean']['eco'], 2)} |")
    print(f"| drivable DP optimum; share of it | {f(r['optimal_saving_pct'])} %; "
          f"{f(r['share_of_optimal'], 2)} |")
    print(f"| unconstrained DP optimum (plant-best of the DP's candidates) | "
          f"{f(r['unconstrained_saving_pct'])} % |")
    if "optimal_saving_equal_time_pct" in r:
        print(f"| drivable DP optimum at the normal trip's time; share of it; its trip time | "
              f"{f(r['optimal_saving_equal_time_pct'])} %; {f(r['share_of_optimum_equal_time'], 2)}; "
              f"{f(tt['optimal_equal_time']['mean'])} s |")
    pp = r.get("paper_protocol") or {}
    if pp:
        c = pp["saving_pct_ci95"]
        print(f"| the paper's protocol (both traces followed again by one person) | "
              f"{f(pp['saving_pct_mean'])} +- {f(pp['saving_pct_std'])} %, [{f(c[0])}, {f(c[1])}], "
              f"worst {f(pp['worst_pair_saving_pct'])} % |")
    aa = r["aa_check"]
    w = aa["worst_abs_diff_pct"]
    print(f"| A/A: worst abs E_eq difference, eco brain in the normal arm / human brain in the eco "
          f"arm | {f(w['aa_eco_in_normal'], 3)} % / {f(w['aa_normal_in_eco'], 3)} % over {aa['n']} "
          f"seeds (within 1 %: {aa['within_1pct']}) |")
    print(f"| trips outside J1711's 1 % band | {len(r['j1711_outside'])} of {len(r['runs'])} |")
    print()
    print("| human brain | saving, mean [CI] | worst pair | trip time, human / eco (s) | RDE inside | v*a_pos[95] / bound | RPA / bound | stops/km | braking/km | over the limit | mpg-e |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rs = r["rde"]["summary"]
    rows = [("normal", "idm_city (the baseline)", {"saving_pct_mean": r["saving_pct_mean"],
             "saving_pct_ci95": r["saving_pct_ci95"], "worst_pair_saving_pct": r["worst_pair_saving_pct"],
             "trip_time_s_mean": tt["normal"]["mean"], "eco_trip_time_s_mean": tt["eco"]["mean"]})]
    rows += [(d, d.replace("normal_", "") + " (SUMO's defaults)", v) for d, v in r["sensitivity"].items()]
    for d, name, v in rows:
        x = rs.get(d, {})
        c = v["saving_pct_ci95"]
        print(f"| {name} | {f(v['saving_pct_mean'])} % [{f(c[0])}, {f(c[1])}] | "
              f"{f(v['worst_pair_saving_pct'])} % | {f(v['trip_time_s_mean'], 0)} / "
              f"{f(v['eco_trip_time_s_mean'], 0)} | {x.get('inside')} of {x.get('n')} | "
              f"{f(x.get('va_pos95_m2ps3'))} / {f(x.get('va_pos95_bound'))} | "
              f"{f(x.get('rpa_mps2'), 3)} / {f(x.get('rpa_bound'), 3)} | "
              f"{f(x.get('stops_per_km'), 2)} | {f(x.get('braking_per_km'), 2)} | "
              f"{f(100 * x['over_limit_share'] if 'over_limit_share' in x else None)} % | "
              f"{f(x.get('mpg_e'))} |")
    x = rs["eco"]
    print(f"| (the eco arm) | | | | {x['inside']} of {x['n']} | {f(x['va_pos95_m2ps3'])} / "
          f"{f(x['va_pos95_bound'])} | {f(x['rpa_mps2'], 3)} / {f(x['rpa_bound'], 3)} | "
          f"{f(x['stops_per_km'], 2)} | {f(x['braking_per_km'], 2)} | "
          f"{f(100 * x['over_limit_share'])} % | {f(x['mpg_e'])} |")
    front_table(r)
    breakdown_table(r)
    breakdown_per_seed(r)
    print()
    print("| seed | saving % | time normal / eco (s) | stops normal / eco | drivable DP % | A/A eco in normal / human in eco (%) |")
    print("|---|---|---|---|---|---|")
    aas = {a["seed"]: a for a in aa["per_seed"]}
    for p in r["per_seed"]:
        a = aas.get(p["seed"], {})
        print(f"| {p['seed']} | {f(p['saving_pct'])} | {f(p['normal_time_s'], 0)} / "
              f"{f(p['eco_time_s'], 0)} | {p['normal_stops']} / {p['eco_stops']} | "
              f"{f(p.get('optimal_saving_pct'))} | {f(a.get('aa_eco_in_normal_diff_pct'), 2)} / "
              f"{f(a.get('aa_normal_in_eco_diff_pct'), 2)} |")


def front_table(r: dict) -> None:
    """The energy-time front: per cruise setting, saving and trip time against the human's."""
    if not r.get("front"):
        return
    print()
    print(f"| cruise preference | saving, mean [CI] | worst pair | trip time (s) | over the "
          f"human's {f(r['front_human']['trip_time_s_mean'], 0)} s: per pair [CI] | ratio of means | stops |")
    print("|---|---|---|---|---|---|---|")
    for p in r["front"]:
        c, d = p["saving_pct_ci95"], p["trip_time_diff_s_ci95"]
        name = f"{f(p['eco_cruise_mps'], 2)} m/s ({f(p['eco_cruise_mps'] * 2.23694, 0)} mph)" + \
            (" **default**" if p["default"] else "")
        print(f"| {name} | {f(p['saving_pct_mean'])} % [{f(c[0])}, {f(c[1])}] | "
              f"{f(p['worst_pair_saving_pct'])} % | {f(p['trip_time_s_mean'], 0)} | "
              f"{f(p['trip_time_diff_s_mean'], 1)} s [{f(d[0], 1)}, {f(d[1], 1)}] | "
              f"{pct(p['time_over_human_pct'], 1)} | {f(p['stops_mean'], 2)} |")
    print()
    print("| target (issue 30) | met |\n|---|---|")
    for k, v in r["front_targets"].items():
        print(f"| {k} | {f(v, 2) if isinstance(v, float) else v} |")


BREAKDOWN_ROWS = (("e_eq_moving_mj", "E_eq while moving (MJ)"),
                  ("e_eq_standing_at_line_mj", "E_eq standing at a stop line (MJ)"),
                  ("e_eq_standing_in_queue_mj", "E_eq standing in a queue (MJ)"),
                  ("standing_at_line_s", "standing at a stop line (s)"),
                  ("standing_in_queue_s", "standing in a queue (s)"),
                  ("wheel_aero_mj", "aerodynamic work at the wheel (MJ)"),
                  ("wheel_rolling_mj", "rolling work at the wheel (MJ)"),
                  ("wheel_braked_mj", "kinetic energy braked away (MJ)"),
                  ("accel_work_mj", "speeding-up work (MJ)"),
                  ("tracking_excess_accel_mj", "the person's tracking: speeding-up work beyond the line (MJ)"))


def breakdown_table(r: dict) -> None:
    """Where the energy goes: each part's mean per trip kind."""
    m = (r.get("energy_breakdown") or {}).get("mean") or {}
    if not m:
        return
    kinds = list(m)
    print()
    print("| part, mean per trip | " + " | ".join(kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    for k, name in BREAKDOWN_ROWS:
        print(f"| {name} | " + " | ".join(f(m[d][k], 3 if k.endswith("_mj") else 1)
                                          for d in kinds) + " |")


def breakdown_per_seed(r: dict, against: str = "optimal_equal_time") -> None:
    """Per seed, the eco trip against the optimum at the human's time: the savings, and the eco
    trip's parts less the optimum's (positive: the eco trip spends more there)."""
    per = (r.get("energy_breakdown") or {}).get("per_seed") or []
    key = f"eco_minus_{against}"
    if not any(key in p for p in per):
        return
    sav = {p["seed"]: p for p in r["per_seed"]}
    print()
    print(f"| seed | eco saving % | {against} saving % | eco - optimum: E_eq moving / standing "
          f"(MJ) | standing (s) | aero / rolling / braked (MJ) | speeding up / tracking (MJ) |")
    print("|---|---|---|---|---|---|---|")
    for p in per:
        d = p.get(key)
        if d is None:
            continue
        q = sav.get(p["seed"], {})
        print(f"| {p['seed']} | {f(q.get('saving_pct'))} | {f(q.get(f'{against}_saving_pct'))} | "
              f"{f(d['e_eq_moving_mj'], 3)} / "
              f"{f(d['e_eq_standing_at_line_mj'] + d['e_eq_standing_in_queue_mj'], 3)} | "
              f"{f(d['standing_at_line_s'] + d['standing_in_queue_s'], 0)} | "
              f"{f(d['wheel_aero_mj'], 3)} / {f(d['wheel_rolling_mj'], 3)} / "
              f"{f(d['wheel_braked_mj'], 3)} | {f(d['accel_work_mj'], 3)} / "
              f"{f(d['tracking_excess_accel_mj'], 3)} |")


def eco_heating(r: dict) -> None:
    modes = r["modes"]
    groups = {"le_m5": "<= -5 C", "m5_0": "-5..0 C", "gt_0": "> 0 C"}
    print("| set | group | pairs | eco: at parity | eco: saving at parity | eco: saving all pairs (dE_DAHE) "
          "| predictive: at parity | predictive: saving at parity | predictive: saving all pairs (dE_DAHE) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in sorted(modes["eco"]["sets"]):
        for g, label in groups.items():
            cells = []
            n = None
            for m in ("eco", "eco-predictive"):
                st = modes[m]["sets"][s]["groups"][g]
                n = st["n"]
                cells += [str(st["n_at_parity"]), pct(st["saving_pct_mean_at_parity"]),
                          f"{pct(st['saving_pct_mean_all_pairs'])} "
                          f"({pct(st['e_dahe_change_pct_mean_all_pairs'], 1)})"]
            if n:
                print(f"| {s} | {label} | {n} | " + " | ".join(cells) + " |")
    print()
    for m in ("eco", "eco-predictive"):
        a = modes[m]["all"]
        why = Counter(f.split(":")[0] for p in modes[m]["not_at_parity"] for f in p["failed"])
        print(f"- {m}: {a['n_at_parity']} of {a['n']} pairs at parity (failed: "
              f"{', '.join(f'{k} {v}' for k, v in sorted(why.items()))}); saving at parity "
              f"{pct(a['saving_pct_mean_at_parity'])}, over all pairs "
              f"{pct(a['saving_pct_mean_all_pairs'])} (dE_DAHE "
              f"{pct(a['e_dahe_change_pct_mean_all_pairs'], 1)}); heat-forced idle fuel avoided at "
              f"parity {pct(a['heat_idle_fuel_avoided_pct_at_parity'], 1)} of "
              f"{a['heat_idle_fuel_constant_g_at_parity']:.0f} g")
    t = r["targets"]
    print(f"- targets (the better mode, {t['better_mode']}): city family <= -5 C at parity "
          f"{pct(t['saving_city_family_le_m5_pct']['value'])} (target {t['saving_city_family_le_m5_pct']['target']} %), "
          f"heat-forced idle fuel avoided {pct(t['heat_idle_fuel_avoided_pct']['value'], 1)} "
          f"(target {t['heat_idle_fuel_avoided_pct']['target']} %); fallbacks {r['fallback_count_total']}")


TABLES = {"eco-driving": eco_driving, "eco-heating": eco_heating}


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in TABLES:
        print(f"usage: result_tables.py {{{'|'.join(TABLES)}}} RESULT.json", file=sys.stderr)
        return 2
    with open(argv[1]) as fh:
        TABLES[argv[0]](json.load(fh))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
