"""Markdown tables of an eco-heating result (``ecoheat experiment eco-heating --json > R.json``,
or ``DIR/result.json`` of ``--out DIR``) for docs/eco-heating.md: per trip set and temperature
group, each eco mode's pairs at parity and savings; the failed conditions counted.

    python scripts/eco_heating_tables.py R.json
"""

import json
import sys
from collections import Counter


def pct(x, n=2):
    return "n/a" if x is None else f"{x:+.{n}f} %"


def main(path: str) -> None:
    r = json.load(open(path))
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


if __name__ == "__main__":
    main(sys.argv[1])
