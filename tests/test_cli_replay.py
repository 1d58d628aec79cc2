"""`ecoheat replay LOG` exit codes end to end: 0 identical, 1 outputs differ, 2 a log that
cannot be replayed -- including a header whose fields have the wrong types (one line naming the
field, no traceback)."""

from __future__ import annotations

import gzip
import json
import time
import zlib

import pytest

from ecoheat_server.cli import main

GOOD = "t_s,v_mps\n0,0\n1,1\n2,2\n3,3\n4,3\n5,2\n6,1\n7,0\n8,0\n"


@pytest.fixture(scope="module")
def log_lines(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    (d / "p.csv").write_text(GOOD)
    assert main(["simulate", "--profile", str(d / "p.csv"), "--out", str(d / "o"), "--json"]) == 0
    return gzip.open(d / "o" / "ticks.jsonl.gz", "rt").read().splitlines()


def _write(tmp_path, lines, name="t.jsonl"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def test_a_recorded_trip_replays_identically(log_lines, tmp_path, capsys):
    capsys.readouterr()
    assert main(["replay", str(_write(tmp_path, log_lines)), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["replay"]["max_abs_diff"] == 0.0


def test_a_changed_output_exits_1(log_lines, tmp_path, capsys):
    lines = list(log_lines)
    rec = json.loads(lines[30])
    rec["output"]["hvac"]["tsp_c"] += 0.5
    lines[30] = json.dumps(rec)
    assert main(["replay", str(_write(tmp_path, lines))]) == 1
    assert "differs" in capsys.readouterr().out


@pytest.mark.parametrize("edit, field", [
    (lambda h: h["params"].__setitem__("seed", "x"), "params.seed"),
    (lambda h: h["params"].__setitem__("ambient_c", [1]), "params.ambient_c"),
    (lambda h: h.__setitem__("tick_hz", "abc"), "tick_hz"),
    (lambda h: h.__setitem__("tick_hz", 0), "tick_hz"),
    (lambda h: h.__setitem__("tick_hz", None), "tick_hz"),
    (lambda h: h.__setitem__("tick_hz", True), "tick_hz"),
])
def test_a_header_of_wrong_types_exits_2_naming_the_field(log_lines, tmp_path, capsys, edit,
                                                         field):
    header = json.loads(log_lines[0])
    edit(header)
    path = _write(tmp_path, [json.dumps(header), *log_lines[1:]])
    rrd = tmp_path / "r.rrd"
    capsys.readouterr()
    assert main(["replay", str(path), "--rerun-save", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ecoheat: error: ")
    assert field in err and str(path) in err and "Traceback" not in err
    assert not rrd.exists()  # refused before anything was written


def test_missing_log_is_a_user_error(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "none.jsonl")]) == 2
    err = capsys.readouterr().err
    assert "not found" in err and err.count("\n") == 1


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ecoheat: error: ") and "Traceback" not in err
    return err


@pytest.mark.parametrize("tol", ["nan", "inf", "-1", "-inf"])
def test_a_tolerance_that_is_not_a_finite_number_ge_0_exits_2(log_lines, tmp_path, capsys, tol):
    assert main(["replay", str(_write(tmp_path, log_lines)), "--tolerance", tol]) == 2
    assert "--tolerance" in _one_line(capsys)  # was: nan said "identical", then exited 1


def test_a_gap_exits_2_naming_it_unless_allow_gaps(log_lines, tmp_path, capsys):
    lines = [*log_lines[:11], *log_lines[14:]]  # ticks 10, 11, 12 removed
    path = _write(tmp_path, lines)
    capsys.readouterr()
    assert main(["replay", str(path)]) == 2
    err = _one_line(capsys)
    assert "ticks 10-12 lost" in err and "tick numbers jump from 9 to 13" in err
    assert "--allow-gaps" in err
    assert main(["replay", str(path), "--allow-gaps", "--json"]) in (0, 1)
    res = json.loads(capsys.readouterr().out.splitlines()[0])["replay"]
    assert res["ticks"] == len(lines) - 2 and res["lost"][0]["first_k"] == 10
    assert res["lost"][0]["last_k"] == 12


def test_a_flipped_byte_in_a_gzip_log_loses_one_member_and_replays_with_allow_gaps(
        log_lines, tmp_path, capsys):
    """The log in members of 10 ticks, as the writer frames it."""
    from tests.test_ticklog_framing import _members

    src = tmp_path / "src.jsonl.gz"
    members = [zlib.compress((log_lines[0] + "\n").encode(), 1, 31)]
    body = log_lines[1:]
    members += [zlib.compress("".join(x + "\n" for x in body[i:i + 10]).encode(), 1, 31)
                for i in range(0, len(body), 10)]
    data = bytearray(b"".join(members))
    offs = _members(bytes(data))
    data[(offs[3] + offs[4]) // 2] ^= 0x08  # ticks 20-29
    src.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["replay", str(src)]) == 2
    assert "ticks 20-29 lost (damaged gzip block at byte" in _one_line(capsys)
    assert main(["replay", str(src), "--allow-gaps"]) == 0
    out = capsys.readouterr().out
    assert "ticks lost (10): ticks 20-29 lost" in out and "identical" in out


@pytest.mark.parametrize("edit, needle", [
    (lambda r: r["input"].__setitem__("t_s", -1.0), "times must be finite and >= 0"),
    (lambda r: r["input"].__setitem__("t_s", 0.0), "does not increase"),
    (lambda r: r.__setitem__("k", 0), "tick numbers must increase"),
])
def test_times_and_tick_numbers_out_of_order_exit_2(log_lines, tmp_path, capsys, edit, needle):
    lines = list(log_lines)
    rec = json.loads(lines[5])
    edit(rec)
    lines[5] = json.dumps(rec)
    capsys.readouterr()
    assert main(["replay", str(_write(tmp_path, lines))]) == 2
    assert needle in _one_line(capsys)


def test_dev_zero_exits_2_at_once(capsys):
    t0 = time.perf_counter()
    assert main(["replay", "/dev/zero"]) == 2
    assert time.perf_counter() - t0 < 1.0  # was: 24 GB of RSS
    assert "binary data" in _one_line(capsys)


@pytest.mark.parametrize("edit, needle", [
    (lambda h: h.__setitem__("tick_hz", 0), "tick_hz must be a positive number"),
    (lambda h: h.__setitem__("tick_hz", "abc"), "tick_hz must be a positive number"),
    ("negative", "times must be finite and >= 0"),
    ("backwards", "does not increase"),
])
def test_serve_replay_refuses_a_bad_tick_hz_and_times_out_of_order(log_lines, tmp_path, edit,
                                                                  needle):
    from ecoheat_server.commands import common, serve
    from ecoheat_server.errors import CliError

    lines = list(log_lines)
    if callable(edit):
        header = json.loads(lines[0])
        edit(header)
        lines[0] = json.dumps(header)
    else:
        rec = json.loads(lines[4])
        rec["input"]["t_s"] = -2.0 if edit == "negative" else 0.0
        lines[4] = json.dumps(rec)
    path = _write(tmp_path, lines)
    args = common.parse_args(serve.command, ["--replay", str(path), "--no-rerun", "--no-start",
                                             "--runs-dir", str(tmp_path / "runs")])
    with pytest.raises(CliError, match=needle):
        serve.build(args)
