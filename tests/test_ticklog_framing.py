"""The tick log's framing and bounds (issue 29, items 4 and 5): gzip members of 10 ticks, each
checked by its CRC, so a flipped byte loses one member (1 s of drive) and the reader names the
ticks lost and why; logs written before (one gzip stream, plain JSON lines) read as before; every
bound refuses at once (``/dev/zero``, a gzip bomb, a line without end, too many ticks); tick
numbers and times out of order are refused, a jump in tick numbers is a gap."""

from __future__ import annotations

import gzip
import io
import json
import os
import time
import zlib

import pytest

from ecoheat_core.loop import ticklog
from ecoheat_core.loop.ticklog import (GZIP_MAGIC, TickLogError, TickLogWriter, read_ticklog,
                                       recover_ticklog)
from tests.test_server_ticklog import record


def _write(path, n=60, close=True):
    w = TickLogWriter(path, mode="sim", tick_hz=10.0, params={"seed": 3})
    for k in range(n):
        w.tick(k, *record(k))
    if close:
        w.close()
    return path


def _members(data: bytes) -> list[int]:
    """The members' offsets, read by inflating them one after another."""
    offs, off = [], 0
    while off < len(data):
        offs.append(off)
        z = zlib.decompressobj(16 + zlib.MAX_WBITS)
        z.decompress(data[off:])
        assert z.eof
        off = len(data) - len(z.unused_data)
    return offs


def test_a_gzip_log_is_members_of_10_ticks_that_gzip_reads_as_one_file(tmp_path):
    p = _write(tmp_path / "a.jsonl.gz", n=60)
    data = p.read_bytes()
    offs = _members(data)
    assert len(offs) == 1 + 6 + 1  # the header, 6 x 10 ticks, the end record
    with gzip.open(p, "rt") as fh:  # RFC 1952: members make one file to any gzip reader
        lines = fh.read().splitlines()
    assert len(lines) == 62 and json.loads(lines[0])["kind"] == "header"
    log = read_ticklog(p)
    assert log.complete and [r.k for r in log.ticks] == list(range(60))


@pytest.mark.parametrize("member", [1, 3, 6])
def test_a_flipped_byte_loses_one_member_and_the_ticks_are_named(tmp_path, member):
    p = _write(tmp_path / "a.jsonl.gz", n=60)
    data = bytearray(p.read_bytes())
    offs = _members(bytes(data))
    data[(offs[member] + offs[member + 1]) // 2] ^= 0x04  # the middle of a tick member
    p.write_bytes(bytes(data))
    log = read_ticklog(p)
    first = 10 * (member - 1)
    assert [r.k for r in log.ticks] == [k for k in range(60) if not first <= k < first + 10]
    assert len(log.lost) == 1 and (log.lost[0].first_k, log.lost[0].last_k) == (first, first + 9)
    assert "damaged gzip block at byte" in log.lost[0].reason
    assert f"ticks {first}-{first + 9} lost" in log.lost_summary()
    assert log.end is not None and not log.complete and log.error is None


@pytest.mark.slow
def test_every_flipped_byte_loses_at_most_one_member(tmp_path):
    """Every 7th byte of a 30-tick log flipped in turn: never more than 10 ticks lost; the header's
    member refuses the log (it has nothing to replay without it), never silently."""
    p = _write(tmp_path / "a.jsonl.gz", n=30)
    data = p.read_bytes()
    header_end = _members(data)[1]
    q = tmp_path / "b.jsonl.gz"
    for pos in range(0, len(data), 7):
        b = bytearray(data)
        b[pos] ^= 0x10
        q.write_bytes(bytes(b))
        try:
            log = read_ticklog(q)
        except TickLogError as exc:
            assert pos < header_end, (pos, exc)
            continue
        assert len(log.ticks) >= 20, pos
        ks = [r.k for r in log.ticks]
        assert ks == sorted(ks)
        if len(log.ticks) < 30:
            assert log.lost and not log.complete, pos


def test_the_last_member_lost_is_named_from_the_end_record_or_as_the_rest(tmp_path):
    p = _write(tmp_path / "a.jsonl.gz", n=25)  # members: header, 10, 10, then 5 ticks + end
    data = bytearray(p.read_bytes())
    offs = _members(bytes(data))
    assert len(offs) == 4
    data[offs[3] + 20] ^= 0x01
    p.write_bytes(bytes(data))
    log = read_ticklog(p)
    assert len(log.ticks) == 20 and log.lost[0].first_k == 20 and log.lost[0].last_k is None
    assert "nothing readable after tick 19" in log.error


def test_a_killed_run_keeps_every_flushed_member(tmp_path):
    p = _write(tmp_path / "a.jsonl.gz", n=37, close=False)
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(p.read_bytes())
    log = read_ticklog(cut)
    assert len(log.ticks) == 30 and "truncated" in log.error and not log.lost
    cut.write_bytes(p.read_bytes()[:-25])  # a member cut short: the ticks before it stay
    log = read_ticklog(cut)
    assert len(log.ticks) in (20, 29) and "truncated" in log.error
    rep = recover_ticklog(cut)
    assert rep["repaired"] and read_ticklog(cut).end["reason"].startswith("recovered")
    assert len(_members(cut.read_bytes())) >= 3  # recovered in members too


def _old_gzip_log(path, n, cut=None):
    """A log as the writer wrote it before members: one gzip stream, Z_SYNC_FLUSH every 10."""
    plain = _write(path.with_suffix(".plain"), n=n)
    lines = plain.read_text().splitlines(keepends=True)
    raw = io.BytesIO()
    gz = gzip.GzipFile(filename=path.name, mode="wb", compresslevel=1, fileobj=raw)
    for i, line in enumerate(lines):
        gz.write(line.encode())
        if i % 10 == 0:
            gz.flush()
    gz.close()
    data = raw.getvalue()
    path.write_bytes(data if cut is None else data[:cut])
    return path


def test_logs_written_before_read_as_before(tmp_path):
    log = read_ticklog(_old_gzip_log(tmp_path / "old.jsonl.gz", 45))
    assert log.complete and len(log.ticks) == 45
    size = (tmp_path / "old.jsonl.gz").stat().st_size
    log = read_ticklog(_old_gzip_log(tmp_path / "cut.jsonl.gz", 45, cut=size * 2 // 3))
    assert 10 < len(log.ticks) < 45 and "truncated" in log.error
    log = read_ticklog(_write(tmp_path / "p.jsonl", n=12))
    assert log.complete and len(log.ticks) == 12


def test_dev_zero_and_random_bytes_are_refused_at_once():
    t0 = time.perf_counter()
    with pytest.raises(TickLogError, match="binary data"):
        read_ticklog("/dev/zero")
    assert time.perf_counter() - t0 < 0.5  # was: grew to 24 GB
    with pytest.raises(TickLogError):
        read_ticklog("/dev/urandom")


def _bomb(path, unit: bytes, total: int, header: str):
    """``total`` bytes of ``unit`` compressed, after a good header: in a member of its own
    (``"member"``), at the start of the same stream (``"stream"``, as logs were), or none."""
    line = json.dumps({"kind": "header", "format": "ecoheat-ticklog", "format_version": 1,
                       "mode": "sim", "tick_hz": 10.0, "params": {}}).encode() + b"\n"
    z = zlib.compressobj(9, zlib.DEFLATED, 31)
    head = zlib.compress(line, 1, 31) if header == "member" else b""
    first = z.compress(line) if header == "stream" else b""
    body = b"".join(z.compress(unit * (1 << 20)) for _ in range(total >> 20))
    path.write_bytes(head + first + body + z.flush())
    return path


@pytest.mark.slow  # each reads up to its bound: ~1 s a case
@pytest.mark.parametrize("unit, header, match", [
    (b"\0", "none", "binary data"),
    (b"\0", "stream", "longer than"),
    (b"x", "stream", "longer than"),
    (b"\n", "stream", None),  # a blank line: corrupt, the reading stops there
    (b"\0", "member", "a gzip block of more than"),
    (b"\n", "member", "a gzip block of more than"),
    (b"x", "member", "a gzip block of more than"),
])
def test_a_gzip_bomb_stops_at_a_bound(tmp_path, unit, header, match):
    p = _bomb(tmp_path / "bomb.jsonl.gz", unit, 200 << 20, header)  # 200 MB in ~0.2 MB
    assert p.stat().st_size < 1 << 20
    t0 = time.perf_counter()
    if match is None:
        log = read_ticklog(p)
        assert not log.ticks and log.error
    else:
        with pytest.raises(TickLogError, match=match):
            read_ticklog(p)
    assert time.perf_counter() - t0 < 1.0


def test_the_byte_and_tick_bounds(tmp_path, monkeypatch):
    p = _write(tmp_path / "a.jsonl.gz", n=30)
    monkeypatch.setattr(ticklog, "MAX_TICKS", 25)
    with pytest.raises(TickLogError, match="more than 25 ticks"):
        read_ticklog(p)
    monkeypatch.setattr(ticklog, "MAX_TICKS", 864_000)
    monkeypatch.setattr(ticklog, "MAX_TICKLOG_BYTES", p.stat().st_size - 1)
    with pytest.raises(TickLogError, match="bytes, more than"):
        read_ticklog(p)
    monkeypatch.setattr(ticklog, "MAX_TICKLOG_BYTES", 20_000)  # the file fits, not its JSON
    assert p.stat().st_size < 20_000
    with pytest.raises(TickLogError, match="decompressed"):
        read_ticklog(p)


def _plain_lines(tmp_path, n=12):
    return _write(tmp_path / "p.jsonl", n=n).read_text().splitlines()


def _edit(tmp_path, lines, i, fn):
    rec = json.loads(lines[i])
    fn(rec)
    out = list(lines)
    out[i] = json.dumps(rec)
    p = tmp_path / "e.jsonl"
    p.write_text("\n".join(out) + "\n")
    return p


@pytest.mark.parametrize("fn, match", [
    (lambda r: r.__setitem__("k", 3), "tick number 3 after 4"),
    (lambda r: r["input"].__setitem__("t_s", -0.5), "times must be finite and >= 0"),
    (lambda r: r["input"].__setitem__("t_s", 0.1), "does not increase"),
    (lambda r: r["input"].__setitem__("t_s", float("inf")), "finite"),
])
def test_tick_numbers_and_times_out_of_order_are_refused(tmp_path, fn, match):
    lines = _plain_lines(tmp_path)
    with pytest.raises(TickLogError, match=match):
        read_ticklog(_edit(tmp_path, lines, 6, fn))  # line 7: tick 5


@pytest.mark.parametrize("hz", [0, -10.0, "abc", None, True, float("nan")])
def test_a_tick_hz_that_is_not_a_positive_number_is_refused(tmp_path, hz):
    lines = _plain_lines(tmp_path)
    with pytest.raises(TickLogError, match="tick_hz must be a positive number"):
        read_ticklog(_edit(tmp_path, lines, 0, lambda h: h.__setitem__("tick_hz", hz)))


def test_a_jump_in_tick_numbers_is_a_gap(tmp_path):
    lines = _plain_lines(tmp_path)
    del lines[5:8]  # ticks 4, 5, 6
    p = tmp_path / "g.jsonl"
    p.write_text("\n".join(lines) + "\n")
    log = read_ticklog(p)
    assert [(x.first_k, x.last_k) for x in log.lost] == [(4, 6)]
    assert "tick numbers jump from 3 to 7" in log.lost[0].reason and not log.complete


def test_a_line_beyond_its_bound_is_refused(tmp_path, monkeypatch):
    lines = _plain_lines(tmp_path)
    monkeypatch.setattr(ticklog, "MAX_LINE_BYTES", max(map(len, lines[1:])) - 10)
    p = tmp_path / "p.jsonl"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TickLogError, match="longer than"):
        read_ticklog(p)


def test_a_damaged_block_resumes_at_the_next_member_even_past_a_false_magic(tmp_path):
    """A gzip magic inside the damaged member's bytes is tried and given up; the next real
    member is found."""
    p = _write(tmp_path / "a.jsonl.gz", n=40)
    data = bytearray(p.read_bytes())
    offs = _members(bytes(data))
    mid = (offs[2] + offs[3]) // 2
    data[mid:mid + 3] = GZIP_MAGIC
    p.write_bytes(bytes(data))
    log = read_ticklog(p)
    assert [(x.first_k, x.last_k) for x in log.lost] == [(10, 19)]
    assert len(log.ticks) == 30 and log.end is not None
    assert os.path.getsize(p) == len(data)
