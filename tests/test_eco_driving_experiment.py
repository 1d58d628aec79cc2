"""Closed-loop corridor trips (short, seeded) and the figure writer."""

import numpy as np

from ecoheat_core.experiments.eco_driving import corridor_trip, write_figures


def test_eco_and_normal_trips_complete_within_limits():
    eco = corridor_trip("eco", 1)
    normal = corridor_trip("normal", 1)
    for tr in (eco, normal):
        assert tr.completed and tr.travel_time_s > 3540.0 / 20.0
        assert tr.t_s[0] == 0.0 and np.all(np.diff(tr.t_s) == 1.0)
        assert len(tr.signals) == 6
    assert eco.v_mps.max() <= 17.88 + 0.3  # follows the advice, which keeps the limit
    assert eco.replans > 100 and eco.invalid_plans == 0


def test_write_figures(tmp_path):
    t = np.arange(0, 50.0)
    fd = {"seed": 0, "signals": [{"id": "I1", "position_m": 300.0, "cycle_s": 60.0, "green_s": 30.0,
                                  "yellow_s": 3.0, "offset_s": 10.0}],
          "normal": {"t_s": t.tolist(), "v_mps": (10 + 0 * t).tolist(), "x_m": (10 * t).tolist()},
          "eco": {"t_s": t.tolist(), "v_mps": (9 + 0 * t).tolist(), "x_m": (9 * t).tolist()}}
    rows = [{"driving": d, "seed": s, "e_eq_mj": e, "travel_time_s": 1.0, "stops": 0}
            for s in (0, 1) for d, e in (("normal", 4.0 + s), ("eco", 3.5 + s), ("optimal", 3.0))]
    res = {"saving_pct_mean": 10.0, "saving_pct_std": 2.0, "optimal_saving_pct": 20.0,
           "runs": rows, "figure_data": fd}
    paths = write_figures(res, tmp_path)
    assert len(paths) == 2 and all(p.stat().st_size > 1000 for p in paths)
