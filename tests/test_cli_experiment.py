"""`ecoheat experiment`: argument errors are one clear line and exit 2 (the experiments themselves
are tested in their own modules)."""

from ecoheat_server.cli import main


def test_bad_experiment_arguments_exit_2(tmp_path, capsys):
    bad = tmp_path / "p.csv"
    bad.write_text("t_s,v_mps\n0,0\n1,-2\n")
    assert main(["experiment", "eco-heating", "--profile", str(bad)]) == 2
    assert "negative speed" in capsys.readouterr().err
    assert main(["experiment", "eco-heating", "--runs", "3"]) == 2
    assert "no --runs" in capsys.readouterr().err
    assert main(["experiment", "eco-driving", "--runs", "0"]) == 2
    assert main(["experiment", "combined", "--profile", "city"]) == 2
    assert "eco-heating only" in capsys.readouterr().err
    # the bound table: eco-heating only, on its own trips
    assert main(["experiment", "eco-driving", "--bound"]) == 2
    assert "eco-heating only" in capsys.readouterr().err
    assert main(["experiment", "eco-heating", "--bound", "--profile", "city"]) == 2
    assert main(["experiment", "eco-heating", "--bound", "--cold-start"]) == 2
    # --workers: a count of processes, for the experiments that run a grid
    assert main(["experiment", "eco-driving", "--workers", "0"]) == 2
    assert "--workers 0 must be >= 1" in capsys.readouterr().err
    assert main(["experiment", "queue-error", "--workers", "2"]) == 2
    assert "eco-driving, combined and eco-heating" in capsys.readouterr().err


def test_a_grid_naming_an_unknown_experiment_exits_2(tmp_path, capsys):
    g = tmp_path / "g.toml"
    g.write_text('[sweep]\nexperiment = "moon"\n[axes]\nseed = [0]\n')
    assert main(["sweep", str(g), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{g}:2:" in err and "eco-driving" in err
