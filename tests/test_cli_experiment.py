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
