"""The eco-driving experiment through the product's loop: a seeded pair, its physics checked
against limits that do not come from the code, its tick logs replayed; the figure writer."""

import numpy as np
import pytest

from ecoheat_core import energy
from ecoheat_core.experiments import eco_driving as ed
from ecoheat_core.vehicle.params import load_vehicle_params
from ecoheat_core.loop.run import replay_ticklog
from ecoheat_core.loop.ticklog import read_ticklog

SPEED_LIMIT_MPS = 17.88  # 40 mph, the corridor's posted limit (traffic/plymouth.toml)
# the front's settings are the same mechanism (a corridor eco trip with another cruise
# preference): the slowest is driven here
DRIVINGS = tuple(d for d in ed.DRIVINGS if d not in ed.SENSITIVITY
                 and (d not in ed.FRONT or d == "eco_cruise_12.5"))


@pytest.fixture(scope="module")
def one_pair(tmp_path_factory):
    out = tmp_path_factory.mktemp("ed")
    # every trip of the grid but the sensitivity rows (other human models: corridor trips like
    # the normal one, tests/test_corridor_tracking.py drives one)
    # seed 3: every DP optimum is feasible (at the limit the eco trip of seed 1 is too quick for
    # the drivable DP within its windows)
    return ed.run(runs=1, seed=3, out_dir=out, drivings=DRIVINGS), out


@pytest.mark.slow
def test_pair_physics_and_every_trip_replays(one_pair):
    r, _ = one_pair
    rows = {x["driving"]: x for x in r["runs"]}
    assert set(rows) == set(DRIVINGS)
    # the driving alone: no heating load (20 C, the constant baseline hardly heats)
    assert r["ambient_c"] == 20.0 and r["heating"] == "constant"
    for d in ("normal", "eco"):
        x = rows[d]
        assert x["completed"]
        # the whole corridor is driven, and no faster than the limit allows on average
        assert x["distance_m"] == pytest.approx(3540.0, abs=40.0)
        assert x["travel_time_s"] > x["distance_m"] / SPEED_LIMIT_MPS
    # the cruise preference reaches the planner: at 12.5 m/s (28 mph) the car cruises slower
    # than the default at the limit, and takes longer
    slow = rows["eco_cruise_12.5"]
    assert slow["completed"] and slow["v_max_mps"] < rows["eco"]["v_max_mps"]
    assert slow["travel_time_s"] > rows["eco"]["travel_time_s"]
    for d in ("optimal", "optimal_unconstrained", "optimal_equal_time", "eco_followed",
              "normal_followed"):
        # driven as profiles: the route within 1 %
        assert rows[d]["distance_m"] == pytest.approx(3540.0, rel=0.01)
    # followed again as a fixed line, the eco trajectory shows the person's offset, which the
    # live advice absorbs (each plan starts from the car's own speed)
    assert rows["eco_followed"]["speed_error_mean_abs_mph"] > rows["eco"]["speed_error_mean_abs_mph"]
    assert r["paper_protocol"]["pairs"] == 1
    fd = r["figure_data"]
    # the advice keeps the limit (each plan starts from the car's own speed, then at most the
    # limit); the person wanders a little over it
    log = read_ticklog(rows["eco"]["tick_log"])
    assert max(max(t.output.preview.v_mps[1:]) for t in log.ticks) <= SPEED_LIMIT_MPS + 1e-9
    assert max(fd["eco"]["v_mps"]) <= SPEED_LIMIT_MPS + 4.0
    # the drivable optimum neither pulses and glides nor leaves the planner's limits
    assert rows["optimal"]["drivability"]["quick_reversals"] == 0
    assert max(fd["optimal"]["v_mps"]) <= SPEED_LIMIT_MPS + 1e-9
    # the unconstrained benchmark: the plant-best of the unconstrained DP's pulse-and-glide and
    # the drivable optimum (an unconstrained trajectory too), never worse than the drivable one
    unc = rows["optimal_unconstrained"]
    cands = {c["name"]: c["e_eq_mj"] for c in unc["candidates"]}
    assert set(cands) == {"unconstrained DP", "drivable DP"}
    assert cands["drivable DP"] == pytest.approx(rows["optimal"]["e_eq_mj"], abs=1e-9)
    assert unc["e_eq_mj"] == pytest.approx(min(cands.values()), abs=1e-9)
    assert unc["e_eq_mj"] <= rows["optimal"]["e_eq_mj"]
    # the drivable optimum at the human's arrival time arrives no later than the human
    assert rows["optimal_equal_time"]["travel_time_s"] <= rows["normal"]["travel_time_s"] + 1e-6
    assert rows["optimal_equal_time"]["drivability"]["quick_reversals"] == 0
    assert r["share_of_optimum_equal_time"] == pytest.approx(
        r["saving_pct_mean"] / r["optimal_saving_equal_time_pct"])
    # in the DP's own model the drivable rule only removes trajectories
    assert rows["optimal"]["dp_energy_mj"] >= rows["optimal_unconstrained"]["dp_energy_mj"] - 1e-9
    # the DP optima know everything in advance: they cannot need more energy than the planner
    assert rows["optimal"]["e_eq_mj"] < rows["eco"]["e_eq_mj"]
    assert r["share_of_optimal"] == pytest.approx(r["saving_pct_mean"] / r["optimal_saving_pct"])
    for k in ("unconstrained_saving_pct", "saving_pct_ci95", "worst_pair_saving_pct", "per_seed"):
        assert k in r
    # every reported trip replays to the same outputs and the same E_eq (the followed
    # trajectories are profile trips like the DP optima: those stand for them here)
    for x in (rows[d] for d in ("normal", "eco", "optimal", "optimal_unconstrained",
                                "optimal_equal_time")):
        res = replay_ticklog(read_ticklog(x["tick_log"]))
        assert res.max_diff == 0.0 and res.log_error is None
        assert res.summary["e_eq_mj"] == x["e_eq_raw_mj"]
    # the A/A check: each arm's recorded brain in the other arm reproduces its E_eq (issue 26:
    # within 1 %; one pipeline makes it exact) and its trip time
    aa = r["aa_check"]["per_seed"][0]
    assert abs(aa["aa_eco_in_normal_diff_pct"]) <= 1.0 and abs(aa["aa_normal_in_eco_diff_pct"]) <= 1.0
    assert r["aa_check"]["within_1pct"]
    # the baseline human is inside the EU RDE dynamics bounds (experiments.rde); the kinetic
    # energy left at the corridor's end is credited: 0.5 m v^2 at the identified rate
    assert r["rde"]["summary"]["normal"]["inside"] == 1
    for d in ("normal", "eco"):
        x = rows[d]
        m_kg = load_vehicle_params().body.mass_kg
        eta = energy.battery_rate(None).eta_at(20.0)
        assert x["kinetic_credit_mj"] == pytest.approx(0.5 * m_kg * x["v_end_mps"] ** 2 / eta * 1e-6)
        assert x["v_end_mps"] > 5.0  # the corridor's trips end at speed
        assert x["e_eq_mj"] == pytest.approx(x["e_eq_raw_mj"] - x["kinetic_credit_mj"])
        assert r["trip_time_s"][d]["mean"] == x["travel_time_s"]


@pytest.mark.slow
def test_write_figures(tmp_path):
    t = np.arange(0, 50.0)
    fd = {"seed": 0, "signals": [{"id": "I1", "position_m": 300.0, "cycle_s": 60.0, "green_s": 30.0,
                                  "yellow_s": 3.0, "offset_s": 10.0}],
          "normal": {"t_s": t.tolist(), "v_mps": (10 + 0 * t).tolist(), "x_m": (10 * t).tolist()},
          "eco": {"t_s": t.tolist(), "v_mps": (9 + 0 * t).tolist(), "x_m": (9 * t).tolist()}}
    rows = [{"driving": d, "seed": s, "e_eq_mj": e, "travel_time_s": 1.0, "stops": 0}
            for s in (0, 1) for d, e in (("normal", 4.0 + s), ("eco", 3.5 + s), ("optimal", 3.0))]
    res = {"saving_pct_mean": 10.0, "saving_pct_std": 2.0, "optimal_saving_pct": 20.0,
           "unconstrained_saving_pct": 25.0, "runs": rows, "figure_data": fd}
    paths = ed.write_figures(res, tmp_path)
    # each figure as a PNG and an SVG (figures), none empty
    assert sorted(p.stem for p in paths if p.suffix == ".png") == \
        sorted(p.stem for p in paths if p.suffix == ".svg")
    assert paths and all(p.stat().st_size > 1000 for p in paths)


@pytest.mark.slow
def test_the_same_json_through_sweep_as_through_experiment(one_pair, tmp_path, capsys):
    """The experiment's named grid run by ``ecoheat sweep`` gives the JSON that ``experiment``
    (``ed.run``, the fixture's pair) gave, apart from wall times, worker counts and tick-log
    paths; and the drivable optimum has no pulse-and-glide and less energy than the eco trip.
    The sweep resumes a copy of the experiment's folder: the same grid file gives the same task
    keys, so every trip is found done (rerunning a trip gives the same figures: the replay
    tests), and the JSON comes from the sweep's own rows, Parquet and aggregation."""
    import json
    import shutil
    from pathlib import Path

    from ecoheat_core.experiments.tasks import TRIPS
    from ecoheat_core.sweep.grid import load_grid
    from ecoheat_core.sweep.run import result_json
    from ecoheat_server.cli import main

    from tests.conftest import strip_volatile

    def strip(x):
        return strip_volatile(x, extra=("tick_log",))

    r, out = one_pair
    import re

    text = (Path(load_grid("eco-driving", TRIPS).path).read_text()
            .replace("seed = { start = 0, stop = 30 }", "seed = [3]"))  # the fixture's seed
    text = re.sub(r"driving = \[[^\]]*\]", "driving = " + json.dumps(list(DRIVINGS)), text)
    grid = tmp_path / "ed.toml"
    grid.write_text(text)
    shutil.copytree(out, tmp_path / "sw")
    capsys.readouterr()
    assert main(["sweep", str(grid), "--out", str(tmp_path / "sw"), "-q", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["ran"] == 0 and printed["skipped"] == len(DRIVINGS)
    a = json.loads(result_json(r))  # as `experiment --json` prints it
    b = json.loads((tmp_path / "sw" / "result.json").read_text())
    assert a["failed"] == [] and a["pairs"] == 1
    assert strip(a) == strip(b)
    rows = {x["driving"]: x for x in b["runs"]}
    assert rows["optimal"]["drivability"]["quick_reversals"] == 0
    assert rows["optimal"]["e_eq_mj"] < rows["eco"]["e_eq_mj"]
