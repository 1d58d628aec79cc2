"""Sweeps: grids as data (errors name the TOML line), the local and the dask executor give the
same rows, a killed sweep resumes with every task exactly once, failures are rows, and the
Parquet schema."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from ecoheat_core.experiments.tasks import TRIPS
from ecoheat_core.sweep.grid import GridError, parse_grid
from ecoheat_core.sweep.run import done_keys, read_rows, run_sweep
from tests.conftest import ROOT

SIX = """
[sweep]
name = "six"
trip = "profile:city"

[axes]
seed = [0, 1]
ambient_c = [-8.0]
heating = ["constant", "eco", "eco-predictive"]
"""

# the columns every row has (docs/scaling.md, "Results"), with their Arrow types
SCHEMA = {"key": "string", "trip": "string", "status": "string", "wall_s": "double",
          "seed": "int64", "ambient_c": "double", "heating": "string", "driving": "string",
          "penetration": "double", "cold_start": "bool", "e_eq_mj": "double",
          "fuel_g": "double", "e_dahe_mj": "double", "distance_m": "double"}
TIMING = ("wall_s",)  # the row fields that differ from run to run


@pytest.mark.parametrize("text,needle", [
    ("[axes]\nspeed = [1]\n", ":2: unknown axis 'speed'"),
    ("[axes]\nseed = []\n", ":2: axis 'seed' is empty"),
    ("[axes]\nseed = [0]\nambient_c = [-80.0]\n", ":3: ambient_c = -80.0: outside -40..45 C"),
    ("[axes]\nseed = [0, 0]\n", ":2: axis 'seed' repeats a value"),
    ("[axes]\nseed = [0]\nseed = [1]\n", "line 3"),
    ("[axes]\nheating = [\"warm\"]\n", ":2: heating = 'warm': unknown heating mode"),
    ("[sweep]\ntrip = \"moon\"\n[axes]\nseed = [0]\n", ":2: trip 'moon'"),
    ("[axes]\nseed = { start = 0, stop = 4, step = 0 }\n", ":2: seed: range step = 0"),
    ("[axes]\nseed = { start = 0, stop = 2.5 }\n", ":2: seed: range stop = 2.5: an integer"),
    ("[axes]\nseed = { start = \"a\", stop = 2 }\n", ":2: seed: range start = 'a': an integer"),
    ("[axes]\nseed = { start = 0, stop = 4, step = 1.5 }\n", ":2: seed: range step = 1.5"),
    ("[axes]\nseed = { start = 0, stop = true }\n", ":2: seed: range stop = True"),
    ("[sweep]\ntrip = \"file:missing.csv\"\n[axes]\nseed = [0]\n",
     ":2: trip 'file:missing.csv': no such file"),
    ("[sweep]\ntrip = \"profile:moon\"\n[axes]\nseed = [0]\n",
     ":2: trip 'profile:moon': unknown built-in profile"),
    ("[axes]\nseed = [0]\ncases = [{ trip = \"profile:moon\" }]\n", ":3: trip 'profile:moon'"),
    ("[sweep]\nname = \"m\"\nmetrics = [\"e_eq_mj\", \"joy\"]\n[axes]\nseed = [0]\n",
     ":3: metric 'joy' unknown"),
    ("[sweep]\nmetrics = \"e_eq_mj\"\n[axes]\nseed = [0]\n", ":2: metrics is a list"),
    ("[sweep]\nmetrics = [\"fuel_g\", \"fuel_g\"]\n[axes]\nseed = [0]\n", ":2: metrics repeats"),
])
def test_bad_grids_name_the_line(text, needle):
    with pytest.raises(GridError) as e:
        parse_grid(text, path=Path("g.toml"))
    assert needle in str(e.value)


def test_good_ranges_trip_sources_and_metrics_parse(tmp_path):
    g = parse_grid("[axes]\nseed = { start = 6, stop = 0, step = -3 }\n")
    assert g.axes["seed"] == [6, 3] and g.metrics == ()
    f = tmp_path / "trip.csv"
    f.write_text("t_s,v_mps\n0,0\n10,5\n20,0\n")
    grid = tmp_path / "g.toml"
    grid.write_text('[sweep]\ntrip = "file:trip.csv"\nmetrics = ["fuel_g", "plant_truth_fuel_g", '
                    '"wall_s"]\n[axes]\nseed = [0]\n')
    from ecoheat_core.sweep.grid import load_grid

    g = load_grid(grid)  # a file relative to the grid's folder
    assert g.trip == f"file:{f.resolve()}" and g.metrics == ("fuel_g", "plant_truth_fuel_g", "wall_s")
    for trip in ("profile:city", "profile:city-family-12", f"profile:{f}"):
        assert parse_grid(f'[sweep]\ntrip = "{trip}"\n[axes]\nseed = [0]\n').trip == trip


def test_dependencies_come_first_and_the_eco_trip_is_added():
    text = '[sweep]\ntrip = "eco-trajectory"\n[axes]\nseed = [0, 1]\nheating = ["constant", "eco"]\n'
    with pytest.raises(GridError, match="trip 'eco-trajectory': one of corridor, profile"):
        parse_grid(text)  # the loop's own trips know no eco-trajectory: the experiments declare it
    g = parse_grid(text, trips=TRIPS)
    tasks = g.tasks()
    deps = [t for t in tasks if t.depends_on is None]
    assert len(tasks) == 6 and len(deps) == 2  # one eco corridor trip per seed
    first = {t.key for t in tasks[:2]}
    assert all(t.depends_on in first for t in tasks[2:])


def test_a_failing_task_is_a_row_and_the_sweep_goes_on(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,v_mps\n0,0\n1,-1\n")
    g = parse_grid(f'[sweep]\ntrip = "file:{bad}"\n[axes]\nseed = [0, 1]\n')
    r = run_sweep(g, tmp_path / "out", workers=1, figures=False)
    assert r.failed == 2 and len(r.rows) == 2
    assert all(x["status"] == "failed" and "negative speed" in x["error"] for x in r.rows)


def test_metrics_are_the_summary_tables_columns_and_no_metrics_changes_nothing(tmp_path):
    import json
    import statistics

    from ecoheat_core.sweep.run import summarize, summary_table

    f = tmp_path / "short.csv"
    f.write_text("t_s,v_mps\n0,0\n10,5\n20,5\n30,0\n")
    axes = f'[axes]\nseed = [0, 1]\nheating = ["constant", "eco"]\n'
    plain = parse_grid(f'[sweep]\nname = "m"\ntrip = "file:{f}"\n' + axes)
    g = parse_grid(f'[sweep]\nname = "m"\ntrip = "file:{f}"\nmetrics = ["e_eq_mj", "stops"]\n'
                   + axes)
    r = run_sweep(g, tmp_path / "out", workers=1, figures=False)
    assert r.failed == 0 and r.ran == 4
    mg = {x["heating"]: x for x in r.summary["metric_groups"]}
    assert r.summary["metrics"] == ["e_eq_mj", "stops"] and set(mg) == {"constant", "eco"}
    for h, x in mg.items():
        vals = [row["e_eq_mj"] for row in r.rows if row["heating"] == h]
        assert x["n"] == 2 and x["e_eq_mj_mean"] == pytest.approx(statistics.mean(vals))
        lo, hi = x["e_eq_mj_ci95"]
        assert min(vals) <= lo <= hi <= max(vals)
        assert x["stops_mean"] == 1.0
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "## metrics" in md and "| heating | n | e_eq_mj | stops |" in md
    assert json.loads((tmp_path / "out" / "summary.json").read_text()) == r.summary
    assert json.loads((tmp_path / "out" / "grid.json").read_text())["metrics"] == ["e_eq_mj", "stops"]
    # without metrics: the summary and its table as before (no metric keys, no second table)
    base = summarize(plain, r.rows)
    assert base == {k: v for k, v in r.summary.items() if k not in ("metrics", "metric_groups")}
    assert "metrics" not in summary_table(base) and summary_table(r.summary).startswith(
        summary_table(base) + "\n\n## metrics")


@pytest.mark.slow
def test_a_rerun_skips_what_this_code_made_and_recomputes_after_a_code_change(tmp_path, monkeypatch):
    """Resuming trusts a row only if the code that made it is the code running now (every row
    carries the package's fingerprint): unchanged code skips it, changed code runs it again."""
    import ecoheat_core.sweep.tasks as T

    f = tmp_path / "short.csv"
    f.write_text("t_s,v_mps\n0,0\n10,5\n20,5\n30,0\n")
    g = parse_grid(f'[sweep]\ntrip = "file:{f}"\n[axes]\nseed = [0, 1]\n')
    out = tmp_path / "out"
    first = run_sweep(g, out, workers=1, figures=False)
    assert first.ran == 2 and first.failed == 0
    assert {r["code"] for r in read_rows(out)} == {T.code_fingerprint()}
    again = run_sweep(g, out, workers=1, figures=False)
    assert again.ran == 0 and again.skipped == 2
    assert done_keys(out, code="0123456789abcdef") == set()
    monkeypatch.setattr(T, "code_fingerprint", lambda: "0123456789abcdef")  # the code changed
    changed = run_sweep(g, out, workers=1, figures=False)
    assert changed.ran == 2 and changed.skipped == 0


@pytest.mark.slow
def test_local_and_dask_give_the_same_rows_and_the_schema(tmp_path):
    g = parse_grid(SIX)
    a = run_sweep(g, tmp_path / "local", executor="local", workers=2, figures=False)
    b = run_sweep(g, tmp_path / "dask", executor="dask", workers=2, figures=False)
    assert a.failed == b.failed == 0 and a.ran == b.ran == 6
    # whole rows, but for the task's own wall time (the one timing field; rows name no host)
    ka = {x["key"]: {k: v for k, v in x.items() if k not in TIMING} for x in a.rows}
    kb = {x["key"]: {k: v for k, v in x.items() if k not in TIMING} for x in b.rows}
    assert set(a.rows[0]) - set(ka[a.rows[0]["key"]]) == set(TIMING)
    assert ka == kb
    table = pq.read_table(tmp_path / "local" / "results.parquet")
    types = {f.name: str(f.type) for f in table.schema}
    for col, t in SCHEMA.items():
        assert types.get(col) == t, col
    assert table.num_rows == 6
    assert b.timing["cluster_start_s"] > 0


@pytest.mark.slow
def test_a_killed_sweep_resumes_with_every_task_exactly_once(tmp_path):
    # 12 trips of 200 s (a 40 s stop in the middle): quick to run, long enough to be killed mid-way
    trip = tmp_path / "trip.csv"
    trip.write_text("t_s,v_mps\n0,0\n20,12\n70,12\n80,0\n120,0\n130,12\n190,12\n200,0\n")
    grid = tmp_path / "g.toml"
    grid.write_text(SIX.replace("seed = [0, 1]", "seed = [0, 1, 2, 3]")
                    .replace('trip = "profile:city"', f'trip = "file:{trip}"'))
    out = tmp_path / "out"
    code = textwrap.dedent(f"""
        from ecoheat_core.sweep.grid import load_grid
        from ecoheat_core.sweep.run import run_sweep
        run_sweep(load_grid({str(grid)!r}), {str(out)!r}, workers=1, figures=False)
    """)
    env = {**os.environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'server'}"}
    p = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True)
    t0 = time.time()
    while len(done_keys(out)) < 3 and time.time() - t0 < 120:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    before = done_keys(out)
    assert 3 <= len(before) < 12
    from ecoheat_core.sweep.grid import load_grid

    r = run_sweep(load_grid(grid), out, workers=1, figures=False)
    assert r.skipped == len(before) and r.ran == 12 - len(before)
    keys = [x["key"] for x in read_rows(out)]
    assert len(keys) == len(set(keys)) == 12


@pytest.mark.slow
def test_cli_bad_grid_and_unreachable_scheduler_exit_2(tmp_path, capsys):
    from ecoheat_server.cli import main

    bad = tmp_path / "g.toml"
    bad.write_text("[axes]\nseed = [0]\nheating = [\"warm\"]\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert f"{bad}:3:" in capsys.readouterr().err
    for text in ("[axes]\nseed = { start = 0, stop = 3, step = 0 }\n",
                 '[sweep]\ntrip = "profile:moon"\n[axes]\nseed = [0]\n'):
        bad.write_text(text)  # exit 2 naming the line, not a traceback nor trips that fail
        assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
        assert f"{bad}:2:" in capsys.readouterr().err
    good = tmp_path / "ok.toml"
    good.write_text("[axes]\nseed = [0]\n")
    assert main(["sweep", str(good), "--out", str(tmp_path / "o"), "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "tcp://127.0.0.1:9" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # checked before anything is written


@pytest.mark.parametrize("write, needle", [
    (lambda d: "[axes]\nseed = { start = 0, stop = 1000000000 }\n",
     ":2: the range of seed expands to 1000000000 tasks, more than the 100000"),
    (lambda d: "[axes]\nseed = { start = 0, stop = 1000 }\nambient_c = "
               + str([float(x % 80 - 39) + x / 1e4 for x in range(200)]) + "\n",
     ":3: the grid expands to 200000 tasks"),
    (lambda d: b"\x80\xffTOML\x00", "not UTF-8 text (byte 0)"),
    (lambda d: "# " + "x" * (1 << 20) + "\n[axes]\nseed = [0]\n", "more than the 1048576 bytes"),
    (lambda d: "# " + "x" * (70 << 10) + "\n[axes]\nseed = [0]\n", ":1: line longer than 65536"),
    (lambda d: '[sweep]\ntrip = "file:../../etc/passwd"\n[axes]\nseed = [0]\n',
     ":2: trip 'file:../../etc/passwd': "),
    (lambda d: '[sweep]\ntrip = "file:/etc/passwd"\n[axes]\nseed = [0]\n',
     "outside the grid's folder"),
    (lambda d: f'[sweep]\ntrip = "file:{d.parent.parent}/out.csv"\n[axes]\nseed = [0]\n',
     "outside the grid's folder"),
    (lambda d: f'[sweep]\ntrip = "profile:{d.parent.parent}/out.csv"\n[axes]\nseed = [0]\n',
     "outside the grid's folder"),
    (lambda d: f'[sweep]\ntrip = "profile:"\n[axes]\nprofile = ["{d.parent.parent}/out.csv"]\n',
     "outside the grid's folder"),
    (lambda d: '[sweep]\ntrip = "file:link.csv"\n[axes]\nseed = [0]\n', "outside the grid's"),
])
def test_grid_files_are_bounded_and_their_paths_confined_to_their_folder(tmp_path, write,
                                                                        needle):
    from ecoheat_core.sweep.grid import load_grid

    d = tmp_path / "grids"
    d.mkdir()
    (tmp_path / "out.csv").write_text("t_s,v_mps\n0,0\n10,5\n20,0\n")
    (d / "link.csv").symlink_to(tmp_path / "out.csv")  # a symlink out of the folder
    (d / "in.csv").write_text("t_s,v_mps\n0,0\n10,5\n20,0\n")
    g = d / "g.toml"
    text = write(g)
    g.write_bytes(text if isinstance(text, bytes) else text.encode())
    t0 = time.perf_counter()
    with pytest.raises(GridError) as e:
        load_grid(g)
    assert needle in str(e.value) and str(g) in str(e.value)
    assert time.perf_counter() - t0 < 1.0  # was: MemoryError (10^9 seeds)
    g.write_text('[sweep]\ntrip = "file:in.csv"\n[axes]\nseed = [0]\n')
    assert load_grid(g).trip == f"file:{(d / 'in.csv').resolve()}"  # beside it: fine
