"""``--cold-start`` / ``--soak-min`` on simulate, experiment and serve: the start reaches the plant
(the tick log's header records it) and bad values exit 2 naming the flag."""

import gzip
import json

import pytest

from ecoheat_server.cli import main

PROFILE = "t_s,v_mps\n0,0\n1,1\n2,2\n3,3\n4,3\n5,2\n6,1\n7,0\n8,0\n"


def _header(path):
    with gzip.open(path, "rt") as fh:
        return json.loads(fh.readline())


def _simulate(tmp_path, capsys, *flags, ambient="-10"):
    f = tmp_path / "p.csv"
    f.write_text(PROFILE)
    out = tmp_path / ("out" + "".join(flags).replace("-", "_"))
    assert main(["simulate", "--profile", str(f), "--ambient-c", ambient, "--json",
                 "--out", str(out), *flags]) == 0
    s = json.loads(capsys.readouterr().out)
    return s, _header(out / "ticks.jsonl.gz")


def test_cold_start_reaches_the_plant_and_the_header(tmp_path, capsys):
    s, h = _simulate(tmp_path, capsys, "--cold-start")
    init = h["initial_state"]
    assert init["start"] == "cold" and h["params"]["cold_start"] is True
    # a car soaked at -10 C: coolant and cabin at ambient, and the summary says the same
    assert init["coolant_c"] == pytest.approx(-10.0) and init["cabin_c"] == pytest.approx(-10.0)
    assert s["initial_state"] == init
    assert s["coolant_c_min"] <= -9.0  # an 8 s trip cannot warm a cold block by a degree


def test_soak_lies_between_warm_and_cold_and_cools_with_time(tmp_path, capsys):
    _, warm = _simulate(tmp_path, capsys)
    _, short = _simulate(tmp_path, capsys, "--soak-min", "20")
    _, long = _simulate(tmp_path, capsys, "--soak-min", "240")
    _, week = _simulate(tmp_path, capsys, "--soak-min", "10080")
    c = [x["initial_state"]["coolant_c"] for x in (warm, short, long, week)]
    assert short["initial_state"]["start"] == "soak"
    assert c[0] > c[1] > c[2] > c[3]  # Newton cooling: monotonic towards ambient
    assert c[3] == pytest.approx(-10.0, abs=0.05)  # a week parked: at ambient
    assert c[1] > -10.0 + 0.5 * (c[0] + 10.0)  # 20 min is well under the block's time constant


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--soak-min", "-1"], "--soak-min"),
    (["simulate", "--soak-min", "nan"], "--soak-min"),
    (["simulate", "--soak-min", "1e9"], "--soak-min"),
    (["simulate", "--soak-min", "10", "--cold-start"], "exclude each other"),
    (["simulate", "--seed", "-1"], "--seed"),
    (["experiment", "eco-driving", "--runs", "0"], "--runs"),
    (["experiment", "eco-driving", "--seed", "-2"], "--seed"),
    (["experiment", "eco-driving", "--penetration", "0"], "--penetration"),
    (["experiment", "eco-driving", "--penetration", "1.5"], "--penetration"),
    (["experiment", "combined", "--penetration", "nan"], "--penetration"),
    (["experiment", "eco-heating", "--penetration", "0.5"], "--penetration"),
    (["experiment", "eco-driving", "--soak-min", "-5"], "--soak-min"),
    (["experiment", "eco-heating", "--soak-min", "30"], "--soak-min"),
    (["experiment", "queue-error", "--cold-start"], "queue-error"),
    (["experiment", "queue-error", "--runs", "0"], "--runs"),
    (["experiment", "queue-error", "--runs", "2", "--seed", "-1"], "--seed"),
    (["serve", "--soak-min", "-1"], "--soak-min"),
    (["serve", "--mode", "replay", "--replay", "x.jsonl", "--cold-start"], "--mode sim"),
])
def test_bad_start_and_experiment_flags_exit_2_naming_the_flag(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
