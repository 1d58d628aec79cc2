"""Bounded, validated input: profiles within stated limits, refused quickly beyond them."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

from ecoheat_core.profiles import (MAX_PROFILE_BYTES, MAX_PROFILE_LINE_BYTES, MAX_PROFILE_ROWS,
                                   ProfileError, read_profile, validate)


def _csv(path, n: int, dt: float = 0.1) -> None:
    k = np.arange(n)
    v = 10.0 + 5.0 * np.sin(k * dt / 30.0)
    body = "\n".join(f"{a:.1f},{b:.3f}" for a, b in zip(k * dt, v))
    path.write_text("t_s,v_mps\n" + body + "\n")


@pytest.mark.slow
def test_a_million_row_profile_is_refused_quickly_with_the_limit_named(tmp_path):
    path = tmp_path / "huge.csv"
    _csv(path, 1_000_000)
    assert path.stat().st_size < MAX_PROFILE_BYTES  # refused by its row count, not its size
    t0 = time.perf_counter()
    with pytest.raises(ProfileError, match=r"864000 samples allowed \(24 h at 10 Hz\)"):
        read_profile(path)
    assert time.perf_counter() - t0 < 2.0  # ~0.1 s idle; was: minutes, at GBs of memory


def test_a_gigabyte_file_is_refused_by_its_size_without_being_read(tmp_path):
    path = tmp_path / "sparse.csv"
    with path.open("wb") as fh:
        fh.write(b"t_s,v_mps\n0,0\n")
        fh.truncate(1 << 30)  # sparse: 1 GiB that reading would have to go through
    t0 = time.perf_counter()
    with pytest.raises(ProfileError, match="bytes, more than"):
        read_profile(path)
    assert time.perf_counter() - t0 < 0.1


def test_a_profile_of_more_than_a_day_is_refused(tmp_path):
    with pytest.raises(ProfileError, match=r"more than the 86400 s \(24 h\)"):
        validate([0.0, 2 * 86400.0], [0.0, 0.0])
    path = tmp_path / "long.csv"
    path.write_text("t_s,v_mps\n0,0\n1e9,0\n")
    with pytest.raises(ProfileError, match="24 h"):
        read_profile(path)


def test_a_profile_at_the_row_limit_is_read(tmp_path):
    n = MAX_PROFILE_ROWS
    t = np.arange(n) * 0.1
    p = validate(t, np.full(n, 10.0))
    assert p.t_s.size == n and p.duration_s == pytest.approx(86399.9)


@pytest.mark.parametrize("body, line, word", [
    ("0,1\n1,nan\n", 3, "finite"),
    ("0,1\n1,-2\n", 3, "negative"),
    ("-1,0\n1,2\n", 2, "negative time -1.0"),
    ("0,0\n-1,0\n", 3, "negative time"),
    ("0,1\n1,2\n1,2\n", 4, "does not increase"),
    ("0,0\n1,0\n2,9\n", 4, "impossible acceleration 9.00"),
    ("0,0\n1,61\n", 3, "above 60"),
])
def test_the_first_bad_line_is_named(tmp_path, body, line, word):
    path = tmp_path / "bad.csv"
    path.write_text("t_s,v_mps\n" + body)
    with pytest.raises(ProfileError, match=rf":{line}: .*{word}"):
        read_profile(path)


def test_unreadable_files_are_profile_errors(tmp_path):
    with pytest.raises(ProfileError, match="not found"):
        read_profile(tmp_path / "missing.csv")
    with pytest.raises(ProfileError, match="directory"):
        read_profile(tmp_path)
    (tmp_path / "bin.csv").write_bytes(b"t_s,v_mps\n\xff\xfe\n")
    with pytest.raises(ProfileError, match="cannot read"):
        read_profile(tmp_path / "bin.csv")
    assert os.path.exists(tmp_path / "bin.csv")


def _feed_fifo(path, head: bytes, unit: bytes, sent: dict) -> threading.Thread:
    """A pipe at ``path`` that writes ``head`` then ``unit`` over and over without end, until
    its reader closes it; ``sent["bytes"]`` counts what it could write."""
    os.mkfifo(path)
    chunk = unit * max(1, (64 << 10) // len(unit))

    def feed():
        with open(path, "wb", buffering=0) as fh:
            try:
                fh.write(head)  # blocking and unbuffered: each write goes in whole, or raises
                sent["bytes"] += len(head)
                while True:
                    fh.write(chunk)
                    sent["bytes"] += len(chunk)
            except BrokenPipeError:
                pass

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    return th


@pytest.mark.parametrize("case", ["rows", "bytes", "one_line"])
def test_an_endless_profile_is_refused_having_read_only_about_the_limit(tmp_path, case):
    """Streaming: a pipe that never ends (its size unknown: the size check cannot refuse it) is
    read only up to the first line past the row limit, or the first byte past the byte limit."""
    head, unit, match = {  # rows: 5 bytes a line, the row limit first; bytes: 200 a line
        "rows": (b"t_s,v_mps\n", b"0,10\n", r"lines or more, more than the header and the 864000 "),
        "bytes": (b"t_s,v_mps\n", b"0,10" + b" " * 195 + b"\n", f"more than the {MAX_PROFILE_BYTES} bytes"),
        "one_line": (b"t_s,v_mps\n0,", b"1" * 100, "line longer than 1024 bytes"),  # no end
    }[case]
    path = tmp_path / "endless.csv"
    sent = {"bytes": 0}
    feeder = _feed_fifo(path, head, unit, sent)
    with pytest.raises(ProfileError, match=match):
        read_profile(path)
    feeder.join(timeout=10)
    assert not feeder.is_alive()
    slack = 1 << 20  # the pipe's buffer, the reader's, the last chunk written
    limit = {"rows": len(head) + len(unit) * (MAX_PROFILE_ROWS + 1), "bytes": MAX_PROFILE_BYTES,
             "one_line": MAX_PROFILE_LINE_BYTES}[case]  # one line: refused at its length bound
    # read just past the limit, no further (before: the first 32 MiB whatever the rows); what
    # is held meanwhile is the samples parsed, 16 bytes each (<= 14 MB), or the one line
    assert limit < sent["bytes"] <= limit + slack
