"""The paper's experiments as grids: each is a named grid (sweep/grids/NAME.toml) run by the
sweep's machinery, its CLI flags axis overrides, its result the one ``aggregate`` of the rows,
whether run by ``ecoheat experiment`` or ``ecoheat sweep``.

Fast tests use short profile trips (the machinery is under test); the corridor ones are slow."""

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ecoheat_core.experiments import combined, eco_driving as ed
from ecoheat_core.profiles import city_profile, write_profile
from ecoheat_core.experiments.tasks import TRIPS
from ecoheat_core.sweep import grid as grid_mod
from ecoheat_core.sweep.grid import GridError

# the experiments' grids, parsed with the experiments' trip catalog (as they and `ecoheat sweep` do)
load_grid = functools.partial(grid_mod.load_grid, trips=TRIPS)
parse_grid = functools.partial(grid_mod.parse_grid, trips=TRIPS)
from ecoheat_core.sweep.run import SweepError, read_rows, run_experiment, run_sweep
from ecoheat_core.sweep.tasks import record_of

from tests.conftest import strip_volatile as _strip


# ------------------------------------------------------------------ the grids and the flags
def test_named_grids_hold_the_experiments_settings():
    g = load_grid("eco-driving")
    assert g.experiment == "eco-driving"
    # the driving alone (docs/eco-driving.md): 20 C, constant heating, 30 % penetration, 30 seeds
    assert g.axes["seed"] == list(range(30))
    assert (g.single("ambient_c"), g.single("heating"), g.single("penetration")) == \
        (20.0, "constant", 0.3)
    assert (ed.AMBIENT_C, ed.HEATING) == (20.0, "constant")
    assert set(g.axes["driving"]) == {"normal", "eco", "optimal", "optimal_unconstrained",
                                      "optimal_equal_time", "eco_followed", "normal_followed", "aa_eco_in_normal",
                                      "aa_normal_in_eco", "normal_wiedemann", "normal_w99",
                                      "normal_krauss", "normal_idm", "eco_cruise_12.5",
                                      "eco_cruise_15", "eco_cruise_16", "eco_cruise_17"}
    c = load_grid("combined")
    assert c.axes["seed"] == list(range(10)) and c.single("ambient_c") == -8.0
    assert {(s["driving"], s["heating"]) for s in c.settings()} == {
        ("normal", "constant"), ("eco", "constant"), ("eco", "eco"), ("eco", "eco-predictive"),
        ("eco", "eco-bank")}


def test_eco_driving_flags_become_axis_overrides_and_the_dp_waits_for_its_eco_trip():
    g = ed.grid(runs=2, seed=3, penetration=0.5, soak_min=30.0)
    tasks = g.tasks()
    # 2 seeds x (normal, eco, three DP optima, two followed trajectories, the two A/A trips, four
    # sensitivity rows, four more settings of the energy-time front)
    assert len(tasks) == 34
    by_key = {t.key: t for t in tasks}
    for t in tasks:
        s = t.as_dict()
        assert s["seed"] in (3, 4) and s["penetration"] == 0.5 and s["soak_min"] == 30.0
        assert s["ambient_c"] == 20.0 and s["heating"] == "constant"
        if s["driving"] == "optimal_equal_time":  # at the human's time: the normal trip's
            assert by_key[t.depends_on].as_dict() == {**s, "driving": "normal"}
        elif s["driving"].startswith("optimal"):
            dep = by_key[t.depends_on].as_dict()
            # the eco trip of the same seed and settings, not of other defaults
            assert dep == {**s, "driving": "eco"}
        elif s["driving"].endswith("_followed"):  # the trip whose trace it follows
            assert by_key[t.depends_on].as_dict() == {**s, "driving": s["driving"].split("_")[0]}
        elif s["driving"].startswith("aa_"):  # the A/A: the trip whose brain it records
            assert by_key[t.depends_on].as_dict() == {**s, "driving": s["driving"].split("_")[1]}
        else:
            assert t.depends_on is None
    with pytest.raises(ValueError, match="runs"):
        ed.grid(runs=0)
    with pytest.raises(GridError, match="soak_min"):
        ed.grid(soak_min=-1.0)


def test_cases_axis_and_depends_on():
    g = parse_grid('[sweep]\ndepends_on = { driving = "eco", heating = "constant" }\n'
                   '[axes]\nseed = [0, 1]\ncases = [{ driving = "normal", heating = "constant" },'
                   ' { driving = "eco", heating = "constant" }, { driving = "eco", heating = "eco" }]\n')
    tasks = g.tasks()
    assert len(tasks) == 6
    roots = {t.key: t for t in tasks if t.depends_on is None}
    assert sorted((t.get("driving"), t.get("heating"), t.get("seed")) for t in roots.values()) == \
        [("eco", "constant", 0), ("eco", "constant", 1)]
    for t in tasks:
        if t.depends_on:
            assert roots[t.depends_on].get("seed") == t.get("seed")
    for text, needle in [
        ('[axes]\ncases = [{ speed = 1 }]\n', "unknown axis 'speed'"),
        ('[axes]\ncases = [{ heating = "eco" }, { heating = "eco" }]\n', "repeats a case"),
        ('[axes]\nheating = ["eco"]\ncases = [{ heating = "eco" }]\n', "both by the cases"),
        ('[sweep]\nexperiment = "moon"\n[axes]\nseed = [0]\n', ":2: experiment 'moon'"),
    ]:
        with pytest.raises(GridError, match=needle):
            parse_grid(text, path=Path("g.toml"))


def test_an_experiment_grid_needs_its_spec(tmp_path):
    with pytest.raises(SweepError, match="names experiment"):
        run_sweep(load_grid("eco-driving"), tmp_path)
    with pytest.raises(SweepError, match="names experiment"):
        run_sweep(parse_grid("[axes]\nseed = [0]\n"), tmp_path, experiment=ed.EXPERIMENT)


# ------------------------------------------------------------------ eco-driving's aggregation
def _ed_row(seed, driving, e, dist=3540.0, status="ok", error=None, windows="truth-queue windows",
            time_s=300.0):
    rec = None
    if status == "ok":
        row = {"driving": driving, "seed": seed, "e_eq_mj": e, "distance_m": dist,
               "travel_time_s": time_s, "stops": 1, "v_max_mps": 17.0,
               "speed_error_mean_abs_mph": 1.0, "speed_error_std_mph": 0.5}
        fig = {"t_s": [0.0, 1.0], "v_mps": [0.0, 1.0]}
        if driving.startswith("optimal"):
            row["windows"] = windows
        else:
            fig["x_m"] = [0.0, 0.5]
        if driving == "eco":
            fig.update(signals=[], length_m=3540.0)
        rec = json.dumps({"row": row, "figure": fig})
    return {"key": f"{seed}{driving}", "seed": seed, "driving": driving, "status": status,
            "error": error, "record": rec}


def test_eco_driving_aggregate_savings_failures_and_infeasible_optima():
    g = ed.grid(runs=3).with_axes(driving=["normal", "eco", "optimal", "optimal_unconstrained",
                                           "optimal_equal_time", "eco_followed", "normal_followed"])
    rows = [_ed_row(0, "normal", 10.0), _ed_row(0, "eco", 8.0), _ed_row(0, "optimal", 7.0),
            _ed_row(0, "optimal_unconstrained", 6.0), _ed_row(0, "optimal_equal_time", 8.5),
            _ed_row(1, "optimal_equal_time", 7.5, windows="signal-only windows"),
            _ed_row(1, "normal", 10.0, dist=3500.0), _ed_row(1, "eco", 9.0),
            _ed_row(1, "optimal", None, status="failed",
                    error="DpInfeasible: no feasible DP trajectory for the eco trip (infeasible)"),
            _ed_row(1, "optimal_unconstrained", 5.0),
            _ed_row(2, "normal", 10.0), _ed_row(2, "eco", None, status="failed",
                                                 error="TripFailed: SUMO stopped"),
            _ed_row(0, "eco_followed", 8.5), _ed_row(0, "normal_followed", 9.5),
            _ed_row(1, "eco_followed", 9.0), _ed_row(1, "normal_followed", 9.0)]
    r = ed.aggregate(g, rows, {"workers": 2, "wall_s": 1.0})
    # seed 2's eco trip failed: the seed is left out, with its reason
    assert r["failed"] == [{"seed": 2, "error": "TripFailed: SUMO stopped"}]
    assert r["pairs"] == 2
    assert r["saving_pct_mean"] == pytest.approx((20.0 + 10.0) / 2)
    # per km: seed 1's normal trip was 3500 m, its eco trip 3540 m
    per_km_1 = 100.0 * (1 - (9.0 / 3540.0) / (10.0 / 3500.0))
    assert r["saving_per_km_pct_mean"] == pytest.approx((20.0 + per_km_1) / 2)
    # the drivable optimum is known for seed 0 only (seed 1's was infeasible)
    assert r["optimal_saving_pct"] == pytest.approx(30.0)
    assert r["share_of_optimal"] == pytest.approx(20.0 / 30.0)
    assert r["unconstrained_saving_pct"] == pytest.approx((40.0 + 50.0) / 2)
    assert r["dp_windows"] == ["truth-queue windows", "infeasible"]
    # at the human's time: 15 and 25 % over normal; the eco trips save 20 and 10 %
    assert r["optimal_saving_equal_time_pct"] == pytest.approx(20.0)
    assert r["share_of_optimum_equal_time"] == pytest.approx(15.0 / 20.0)
    assert r["dp_windows_equal_time"] == ["truth-queue windows", "signal-only windows"]
    assert r["trip_time_s"]["optimal_equal_time"]["mean"] == 300.0
    assert [x["driving"] for x in r["runs"]] == ["normal", "eco", "optimal",
                                                 "optimal_unconstrained", "optimal_equal_time",
                                                 "eco_followed", "normal_followed", "normal", "eco",
                                                 "optimal_unconstrained", "optimal_equal_time",
                                                 "eco_followed", "normal_followed"]
    # the paper's protocol: the followed eco trajectory against the followed normal one
    pp = r["paper_protocol"]
    assert pp["pairs"] == 2
    assert pp["saving_pct_mean"] == pytest.approx((100.0 * (1 - 8.5 / 9.5) + 0.0) / 2)
    assert pp["worst_pair_saving_pct"] == pytest.approx(0.0, abs=1e-12)
    assert r["figure_data"]["seed"] == 0 and set(r["figure_data"]) >= {"normal", "eco", "optimal"}
    assert (r["ambient_c"], r["heating"], r["penetration"]) == (20.0, "constant", 0.3)


def test_eco_driving_front_places_each_setting_against_the_human_and_checks_the_targets():
    """The energy-time front from hand-made rows: per setting the saving over the same seeds'
    human trips and the trip time over theirs; a setting is accepted only within 3 % of the
    human's mean time, and the slowest considered within 12 %."""
    g = ed.grid(runs=2).with_axes(driving=["normal", "eco", "eco_cruise_12.5", "eco_cruise_17"])
    rows = []
    for seed in (0, 1):
        rows += [_ed_row(seed, "normal", 10.0, time_s=300.0),
                 _ed_row(seed, "eco", 9.0 - seed, time_s=312.0),          # +4 %: too slow
                 _ed_row(seed, "eco_cruise_12.5", 8.0, time_s=330.0),     # +10 %
                 _ed_row(seed, "eco_cruise_17", 9.5, time_s=306.0)]       # +2 %
    r = ed.aggregate(g, rows, {})
    pts = {p["setting"]: p for p in r["front"]}
    # slowest first; the default cruises at the corridor's limit
    assert [p["eco_cruise_mps"] for p in r["front"]] == [12.5, 17.0, 17.88]
    assert pts["eco"]["default"] and not pts["eco_cruise_12.5"]["default"]
    assert pts["eco"]["saving_pct_mean"] == pytest.approx((10.0 + 20.0) / 2)
    assert pts["eco_cruise_12.5"]["saving_pct_mean"] == pytest.approx(20.0)
    assert pts["eco_cruise_17"]["time_over_human_pct"] == pytest.approx(2.0)
    assert pts["eco"]["trip_time_diff_s_mean"] == pytest.approx(12.0)
    assert r["front_human"]["trip_time_s_mean"] == pytest.approx(300.0)
    t = r["front_targets"]
    assert t["settings_within_time"] == ["eco_cruise_17"]
    assert not t["default_within_time"] and t["default_time_over_human_pct"] == pytest.approx(4.0)
    assert t["slowest_setting_within_12pct"] == "eco_cruise_12.5"
    assert t["slowest_saving_pct"] == pytest.approx(20.0) and t["slowest_saving_ge_18pct"]
    assert t["default_saving_ge_12pct"] and t["default_worst_pair_ge_0"]
    assert not t["default_share_ge_0_8"]  # no optimum at equal time in this grid


# ------------------------------------------------------------------ the machinery, end to end
def _profiles(tmp_path):
    normal = city_profile([(14.0, 40.0, 30.0), (15.0, 30.0, 5.0)])
    eco = city_profile([(12.0, 50.0, 20.0), (12.0, 40.0, 5.0)], accel_mps2=0.8, decel_mps2=0.8)
    paths = {}
    for name, p in (("normal", normal), ("eco", eco)):
        paths[name] = tmp_path / f"{name}.csv"
        write_profile(paths[name], p.t_s, p.v_mps)
    return paths


def _grid_toml(paths) -> str:
    cases = ", ".join(f'{{ driving = "{d}", heating = "{h}", profile = "{paths[d]}" }}'
                      for d, h in combined.CASES.values())
    return (f'[sweep]\nname = "combined"\nexperiment = "combined"\ntrip = "profile:"\n'
            f'depends_on = {{ driving = "eco", heating = "constant", profile = "{paths["eco"]}" }}\n'
            f'[axes]\nseed = [0]\ncases = [{cases}]\nambient_c = [-8.0]\npenetration = [0.3]\n'
            f'cold_start = [false]\n')


@pytest.mark.slow
def test_combined_on_profiles_is_the_same_through_experiment_and_sweep(tmp_path, capsys):
    """The combined experiment's grid on two short profiles: ``combined.run`` and ``ecoheat
    sweep`` on the same grid as TOML give the same result; its savings are those of the rows'
    own E_eq; a rerun resumes with nothing to run."""
    from ecoheat_server.cli import main

    paths = _profiles(tmp_path)
    a = combined.run(runs=1, trips=paths, out_dir=tmp_path / "exp", workers=2)
    assert a["failed"] == [] and len(a["runs"]) == 1
    grid = tmp_path / "combined.toml"
    grid.write_text(_grid_toml(paths))
    assert main(["sweep", str(grid), "--out", str(tmp_path / "sw"), "--workers", "2", "-q"]) == 0
    assert "result.json" in capsys.readouterr().out
    b = json.loads((tmp_path / "sw" / "result.json").read_text())
    a_json = json.loads((tmp_path / "exp" / "result.json").read_text())
    # the same trips, the same record: the same result; the tick logs are where each run put them
    assert _strip(a_json)["saving_pct"] == _strip(b)["saving_pct"]
    for case in combined.CASES:
        a_json["runs"][0][case].pop("tick_log")
        b["runs"][0][case].pop("tick_log")
    assert _strip(a_json) == _strip(b)
    # the saving from the Parquet rows' own E_eq (the loop's summary, not the records)
    rows = {(r["driving"], r["heating"]): r for r in read_rows(tmp_path / "sw")}
    e_n, e_ee = rows[("normal", "constant")]["e_eq_mj"], rows[("eco", "eco")]["e_eq_mj"]
    assert b["saving_pct"] == pytest.approx(100.0 * (e_n - e_ee) / e_n, rel=1e-12)
    assert b["config"]["scenario"] == "given" and b["config"]["ambients_c"] == [-8.0]
    # the Parquet columns keep their documented types (docs/scaling.md), null or not
    import pyarrow.parquet as pq

    types = {f.name: str(f.type) for f in pq.read_table(tmp_path / "sw" / "results.parquet").schema}
    for col, typ in {"record": "string", "trip_seed": "int64", "extend_stop_s": "double",
                     "soak_min": "double", "cold_start": "bool", "profile": "string",
                     "depends_on": "string", "e_eq_mj": "double", "seed": "int64"}.items():
        assert types[col] == typ, col
    # every dependent case got the warm start's comfort window from eco + constant heating
    for r in rows.values():
        assert record_of(r)["comfort_from_s"] == 100.0
    # a rerun resumes: nothing to run, the same result
    again = run_sweep(load_grid(grid), tmp_path / "sw", workers=1, figures=False,
                      experiment=combined.EXPERIMENT)
    assert again.ran == 0 and again.skipped == len(combined.CASES)
    assert _strip(again.result) == _strip(json.loads((tmp_path / "sw" / "result.json").read_text()))


@pytest.mark.slow
def test_combined_on_profiles_dask_gives_the_local_result(tmp_path):
    """The same experiment grid on a dask LocalCluster of 2 (the payloads travel as futures)."""
    paths = _profiles(tmp_path)
    g = combined.grid(runs=2, trips=paths)
    a = run_sweep(g, tmp_path / "local", workers=2, figures=False, experiment=combined.EXPERIMENT)
    b = run_sweep(g, tmp_path / "dask", executor="dask", workers=2, figures=False,
                  experiment=combined.EXPERIMENT)
    assert a.failed == b.failed == 0 and a.ran == b.ran == 2 * len(combined.CASES)

    def no_logs(r):
        return _strip({**r, "runs": [{k: ({**v, "tick_log": None} if isinstance(v, dict) else v)
                                      for k, v in x.items()} for x in r["runs"]]})
    assert no_logs(a.result) == no_logs(b.result)


@pytest.mark.slow
def test_a_failed_case_fails_its_seed_and_a_rerun_retries_it(tmp_path):
    paths = _profiles(tmp_path)
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,v_mps\n0,0\n1,-1\n")
    g = combined.grid(runs=1, trips={"normal": bad, "eco": paths["eco"]})
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="every run failed.*negative speed"):
        run_experiment(g, combined.EXPERIMENT, out_dir=out, workers=1)
    failed = [r for r in read_rows(out) if r["status"] != "ok"]
    assert len(failed) == 1 and failed[0]["driving"] == "normal"
    # the profile is fixed in place; the rerun retries the failed task only
    write_profile(bad, *np.loadtxt(paths["normal"], delimiter=",", skiprows=1).T)
    r = run_sweep(g, out, workers=1, figures=False, experiment=combined.EXPERIMENT)
    assert r.ran == 1 and r.skipped == len(combined.CASES) - 1 and r.failed == 0
    assert r.result["failed"] == [] and math.isfinite(r.result["saving_pct"])


# ------------------------------------------------------------------ the corridor (slow)
# ------------------------------------------------------------------ a worker that dies
class _DyingSpec:
    """A spec whose record kills its worker process on seed 0's trip: once (a marker file), or
    always; every death is a line of the marker (``deaths``)."""

    name = "dying"

    def __init__(self, folder: str, always: bool) -> None:
        self.folder, self.always = folder, always

    def record(self, task, run, info, payload):
        import os

        mark = Path(self.folder) / f"{task.key}.died"
        if task.get("seed") == 0 and (self.always or not mark.exists()):
            with mark.open("a") as f:
                f.write("died\n")
            os._exit(3)  # the worker dies mid-task
        return {"e_eq_mj": run.summary["e_eq_mj"]}

    def payload(self, task, run, record):
        return None

    def aggregate(self, grid, rows, meta):
        return {"ok": sorted(r["seed"] for r in rows if r["status"] == "ok"),
                "failed": sorted(r["seed"] for r in rows if r["status"] != "ok")}

    def deaths(self) -> int:
        return sum(len(f.read_text().splitlines()) for f in Path(self.folder).glob("*.died"))


def _dying_sweep(tmp_path, always: bool, **kw):
    import dataclasses

    trip = tmp_path / "short.csv"
    p = city_profile([(10.0, 5.0, 2.0)])
    write_profile(trip, p.t_s, p.v_mps)
    g = dataclasses.replace(parse_grid(f'[sweep]\ntrip = "file:{trip}"\n[axes]\nseed = [0, 1]\n'),
                            experiment="dying")
    spec = _DyingSpec(str(tmp_path), always)
    r = run_sweep(g, tmp_path / "out", figures=False, experiment=spec, **kw)
    # one retry: seed 0's trip is tried twice when its worker dies every time, else once more
    assert spec.deaths() == (2 if always else 1)
    if always:  # seed 0's worker died on the retry too: recorded, with the reason
        assert r.result == {"ok": [1], "failed": [0]}
        assert "its worker died, twice" in next(x["error"] for x in r.rows if x["seed"] == 0)
    else:  # seed 0's first worker died; the retry ran it
        assert r.result == {"ok": [0, 1], "failed": []}
        assert all(math.isfinite(record_of(x)["e_eq_mj"]) for x in r.rows)
    return r


@pytest.mark.slow
@pytest.mark.parametrize("always", [False, True])
def test_a_dying_worker_is_retried_once_then_recorded(tmp_path, always):
    # seed 1's task shared the dead pool: it runs again (alone, in a fresh pool), and it is fine
    _dying_sweep(tmp_path, always, workers=1)


@pytest.mark.slow
@pytest.mark.parametrize("always", [False, True])
def test_a_dying_dask_worker_is_retried_once_then_recorded(tmp_path, always):
    """The LocalCluster's scheduler allows one death per task (dask's default: three), and
    dask's ``KilledWorker`` becomes a failed row with its reason."""
    r = _dying_sweep(tmp_path, always, executor="dask", workers=2)
    if always:
        assert "KilledWorker" in next(x["error"] for x in r.rows if x["seed"] == 0)


def test_eco_heating_grid_is_the_suite_and_the_flags_override_it():
    from ecoheat_core.experiments import eco_heating as eh

    g = load_grid("eco-heating")
    assert g.experiment == "eco-heating" and g.single("seed") == 0
    assert g.axes["ambient_c"] == list(eh.SUITE_AMBIENTS_C)
    # the TOML is the suite the module describes: 10 corridor, 10 city, UDDS, 4 + 1 cold
    assert [c for c in g.axes["cases"]] == eh.suite_cases()
    assert [t.key for t in eh.grid().tasks()] == [t.key for t in g.tasks()]
    tasks = g.tasks()
    # four heating modes (constant, eco, eco-predictive, eco-bank), and the 10 eco corridor trips
    # of the trajectories
    assert len(tasks) == 26 * 6 * 4 + 10
    seen: set = set()
    for t in tasks:  # every chain in order (dask submits in this order)
        assert t.depends_on is None or t.depends_on in seen
        seen.add(t.key)
    by_key = {t.key: t for t in tasks}
    for t in tasks:
        if t.trip == "corridor":  # the eco-trajectory's source: warm, constant heating, -5 C
            assert t.depends_on is None and t.get("driving") == "eco"
            assert (t.get("ambient_c"), t.get("heating")) == (-5.0, "constant")
        elif t.get("heating") != "constant":  # the eco modes wait for constant heating's trip
            d = by_key[t.depends_on]
            assert d.get("heating") == "constant"
            assert {**d.as_dict(), "heating": t.get("heating")} == t.as_dict()
        elif t.trip == "eco-trajectory":
            assert by_key[t.depends_on].get("seed") == t.get("trip_seed")
    # --seed 3: corridor seeds 3..12, the driver's seed 3; --cold-start: the cold-start set
    g3 = eh.grid(seed=3, sets=("cold-start",), ambients=(-8.0,))
    assert {s["seed"] for s in g3.settings()} == {3}
    assert all(s["cold_start"] for s in g3.settings()) and len(g3.tasks()) == 5 * 4
    assert sorted(s["trip_seed"] for s in eh.suite_cases(("corridor",), seed=3)) == \
        list(range(3, 13))
    assert eh.trip_of({"trip": "eco-trajectory", "trip_seed": 4}) == \
        ("corridor", "eh-eco-trajectory-seed4")
    assert eh.trip_of({"trip": "profile:", "profile": "udds", "cold_start": True}) == \
        ("cold-start", "eh-udds-cold")


def test_a_grid_beta_reaches_the_eco_modes_trips(tmp_path):
    from ecoheat_core.experiments import eco_heating as eh
    from ecoheat_core.heating.beta import BetaTable
    from ecoheat_core.experiments.tasks import TRIPS

    beta = BetaTable(v_mph=(0.0, 30.0), beta=(1.0, 2.5), calibration={"note": "given"})
    g = eh.grid(profile="city", ambients=(-8.0,), beta=beta)
    plain = {t.key for t in eh.grid(profile="city", ambients=(-8.0,)).tasks()}
    tasks = g.tasks()
    assert not plain & {t.key for t in tasks}  # another beta: other trips
    for t in tasks:
        params, info = TRIPS.params(t, None)
        want = (0.0, 30.0), (1.0, 2.5)
        got = (params.heating_beta_v_mph, params.heating_beta)
        assert got == (want if t.get("heating") != "constant" else (None, None)), t.get("heating")
        # the given trip's third stop is 60 s longer than the built-in city trip's
        assert info["profile_note"] == "third stop extended"
    assert parse_grid('[sweep]\nbeta = { v_mph = [0.0, 30.0], beta = [1.0, 2.5] }\n'
                      '[axes]\nseed = [0]\n').beta["beta"] == [1.0, 2.5]
    with pytest.raises(GridError, match=":2: beta"):
        parse_grid('[sweep]\nbeta = { v_mph = [5.0, 30.0], beta = [1.0, 2.5] }\n[axes]\nseed = [0]\n',
                   path=Path("g.toml"))


@pytest.mark.slow
def test_bench_sweep_smoke():
    """``ecoheat bench --only sweep``'s function on 2 corridor trips (figures, not timings)."""
    from ecoheat_core.sweep.run import bench, estimate_wall_s

    r = bench(n_trips=2, workers=2)
    assert r["failed"] == 0 and r["trips"] == 2
    assert r["serial_wall_s"] > 0 and r["parallel_wall_s"] > r["cluster_start_s"] > 0
    assert r["speedup"] == pytest.approx(r["serial_wall_s"] / r["parallel_wall_s"], rel=0.02)
    # the estimate: start-up, then 3000 tasks spread over the cores
    per = r["trip_wall_s_mean"] + max(r["overhead_per_task_s"], 0.0)
    assert r["estimate_3000_trips_s"]["4x8"] == pytest.approx(
        r["cluster_start_s"] + 3000 * per / 32, abs=1.0)
    assert estimate_wall_s(r, 3000, 1, 2) > estimate_wall_s(r, 3000, 4, 8)
