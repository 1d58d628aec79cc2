"""Corridor data file, SUMO build, V2I extraction and the queue estimator (short seeded SUMO runs)."""

import re

import pytest

from ecoheat_core.params import ParamError
from ecoheat_core.traffic.corridor import DEFAULT_CORRIDOR, build_network, load_corridor
from ecoheat_core.traffic.sumo_sim import CorridorSim


def _write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace("cycle_s = 120.0", "cycle_s = 12.0"), "cycle_s"),
    (lambda s: s.replace("[demand]", "[demand]\nbogus_vph = 3.0"), "bogus_vph"),
    (lambda s: s.replace("main_eb_vph", "#main_eb_vph", 1), "main_eb_vph"),
    (lambda s: s.replace('position_m = 830.0', 'position_m = 320.0'), "positions"),
    (lambda s: s.replace("side_vph = [", "side_vph = [1.0, "), "side_vph"),
    (lambda s: s + "\n[[[broken", "TOML"),
    (lambda s: s.replace("[demand]", "[demandx]"), "demand"),
])
def test_corrupt_corridor_or_demand_refused(tmp_path, edit, message):
    text = edit(DEFAULT_CORRIDOR.read_text())
    with pytest.raises(ParamError, match=re.escape(message)):
        load_corridor(_write(tmp_path, text))


def test_missing_file_refused(tmp_path):
    with pytest.raises(ParamError, match="not found"):
        load_corridor(tmp_path / "nope.toml")


def test_corridor_numbers():
    c = load_corridor()
    assert c.length_m == pytest.approx(3540.0)
    xs = [i.position_m for i in c.intersections]
    assert len(xs) == 6
    gaps = [b - a for a, b in zip(xs, xs[1:])]
    assert max(gaps) - min(gaps) > 100.0  # irregular spacing


def test_spat_from_sumo_agrees_with_the_published_plan(tmp_path):
    c = load_corridor()
    files = build_network(c, cache_dir=tmp_path)
    sim = CorridorSim(c, seed=3, end_s=200.0, files=files)
    mismatches = checked = 0
    sim.start()
    try:
        while sim.t_s < 200.0:
            sim.step()
            if abs(sim.t_s - round(sim.t_s)) < 1e-9:
                frame = sim.v2i_frame()
                for s in frame.spat:
                    st, ttc = s.plan.state_at(s.t_s)
                    if min(ttc, s.plan.elapsed_in_state(s.t_s)) < 1.0:
                        continue  # within a step of a switch
                    checked += 1
                    mismatches += (st != s.state) or abs(ttc - s.time_to_change_s) > 0.6
                assert all(d.count >= 0 for d in frame.detectors)
    finally:
        sim.close()
    assert checked > 500 and mismatches == 0


@pytest.mark.slow
def test_queue_error_shrinks_with_penetration():
    from ecoheat_core.experiments.queue_error import run
    r = run(seed=0, penetrations=(0.1, 1.0), duration_s=900.0)
    assert r["100%"]["queue_now_samples"] > 200
    assert r["100%"]["queue_now_mae_m"] < r["10%"]["queue_now_mae_m"]
    assert r["100%"]["queue_now_rel_pct"] < r["10%"]["queue_now_rel_pct"]
    # the green-start forecast counts the connected cars on the approach: at 100 % at most
    # half the error at 10 % (issue 11)
    assert r["100%"]["green_start_mae_m"] <= 0.5 * r["10%"]["green_start_mae_m"], r


@pytest.mark.slow
def test_queue_error_over_seeds_pools_and_summarises_each_seeds_run():
    from ecoheat_core.experiments.queue_error import run, run_seeds
    r = run_seeds(seed=3, runs=2, workers=2, penetrations=(0.25, 1.0), duration_s=600.0)
    assert r["seeds"] == [3, 4] and set(r["per_seed"]) == {"3", "4"}
    # each seed's result is the single-seed run's (deterministic in the seed)
    assert r["per_seed"]["4"] == run(seed=4, penetrations=(0.25, 1.0), duration_s=600.0)
    for pen in ("25%", "100%"):
        st = r["by_penetration"][pen]["queue_now_rel_pct"]
        xs = [r["per_seed"][s][pen]["queue_now_rel_pct"] for s in ("3", "4")]
        assert st["mean"] == pytest.approx(sum(xs) / 2) and st["min"] <= st["mean"] <= st["max"]
        # pooled over both seeds' samples: between the two seeds' own ratios
        assert min(xs) - 0.1 <= r["by_penetration"][pen]["queue_now_rel_pct_pooled"] <= max(xs) + 0.1
    assert r["by_penetration"]["100%"]["queue_now_rel_pct_pooled"] < \
        r["by_penetration"]["25%"]["queue_now_rel_pct_pooled"]
    with pytest.raises(ValueError, match="runs"):
        run_seeds(runs=0)


@pytest.mark.slow
def test_the_sumocfg_opens_the_corridor_and_demand_files_do_not_pile_up(capsys, tmp_path):
    import os
    import subprocess

    from sumolib import checkBinary

    from ecoheat_core.traffic.corridor import build_network, load_corridor
    from ecoheat_core.traffic.sumo_sim import CorridorSim
    from ecoheat_server.cli import main

    assert main(["corridor", "--sumocfg"]) == 0
    cfg = capsys.readouterr().out.strip()
    r = subprocess.run([checkBinary("sumo"), "-c", cfg, "--end", "60", "--no-step-log", "true"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    corr = load_corridor()
    files = build_network(corr)
    dead = files.directory / "demand-999999999.rou.xml"  # a pid that cannot be alive
    dead.write_text("<routes/>")
    sim = CorridorSim(corr, seed=0, end_s=5.0, files=files)
    sim.start()
    sim.step()
    assert not dead.exists()
    own = files.directory / f"demand-{os.getpid()}.rou.xml"
    assert own.exists()
    sim.close()
    assert not own.exists()  # (other live processes keep theirs)
