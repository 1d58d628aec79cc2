"""Drive logs: every frame the stack sees or sends, written as Vector ASC or BLF by python-can's
writers, with timestamps in the caller's time base (simulation time in sim, the runtime clock
live). Reading checks that the file is complete; on a fault the frames read before it are kept.

Crash safety (a ``kill -9`` at any moment loses at most ``FLUSH_EVERY_S`` = 1 s of drive):

* every ``FLUSH_EVERY_S`` of the frames' own time (drive time, whatever the speedup) the buffered
  frames are written out. BLF: as one compressed container in a single ``write`` call, then the
  file header is rewritten with the object count, size and start/stop times of what is on disk
  (python-can writes that header only when the log is closed, so a killed BLF used to be 0
  bytes or fail with ``struct.error``). ASC: the text buffer (1 MiB, far more than 1 s of
  frames, so it is never written out mid-line) is flushed, which leaves the file at a line end;
* every ``FSYNC_EVERY_S`` (10 s) of drive time the file is ``fsync``-ed in a background thread
  (at most one in flight; the caller never waits for the disk), and at ``close``. A kill -9
  keeps what was flushed (it is in the page cache); a power loss may lose up to the last
  10 s of drive (plus the kernel's write-back delay for what was never fsync-ed).

So after a kill a BLF is a complete, valid file (python-can's ``LogReader`` reads it; at worst
the header is one flush behind, which ``read_can_log`` reports and ``recover_can_log`` repairs);
an ASC lacks its ``End TriggerBlock`` line (``recover_can_log`` appends it).
"""

from __future__ import annotations

import io
import math
import os
import re
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.io import blf as _blf

from ecoheat_core.loop.ticklog import BackgroundFsync

from .codec import (
    OK,
    DecodedState,
    HvacCommandDecoder,
    ReceivedCommand,
    VehicleStateDecoder,
)

LOG_SUFFIXES = (".asc", ".blf")
FLUSH_EVERY_S = 1.0  # drive time between writes to the file: what a kill -9 can lose
FSYNC_EVERY_S = 10.0  # drive time between fsyncs (background): what a power loss can lose
_ASC_BUFFER_BYTES = 1 << 20  # > 1 s of frames: the buffer is only written out at a flush
# A frame line of an ASC file: "<time> <channel> <id>[x] Rx ..." or "<time> <channel> ErrorFrame".
# Counted independently of the reader, which silently skips lines it cannot parse.
_ASC_FRAME_LINE = re.compile(r"^\s*\d+\.\d+\s+\d+\s+(?:[0-9A-Fa-f]+x?|ErrorFrame)(?:\s|$)")
# BLF stores its start time as a calendar date; python-can writes zeros before 1990, so a log in
# simulation time (t from 0 s) is written with start 0 and offsets equal to the absolute times.
_BLF_MIN_EPOCH_S = 631152000.0


class CanLogError(ValueError):
    """A CAN log cannot be written or is truncated/corrupt. ``messages`` holds what was read
    before the fault (possibly empty)."""

    def __init__(self, path: str | Path, detail: str, messages: list[can.Message] | None = None):
        self.path = Path(path)
        self.messages = messages or []
        super().__init__(f"{path}: {detail} ({len(self.messages)} frames read before the fault)")


class DurableBLFWriter(can.BLFWriter):
    """python-can's BLF writer, with each container written by one ``write`` call and
    ``sync()``: write the buffered frames out and rewrite the header to match the file, so the
    file on disk is a complete BLF after every sync."""

    def _flush(self) -> None:
        if self.file.closed:
            return
        buffer = b"".join(self._buffer)
        if not buffer:
            return
        uncompressed = memoryview(buffer)[: self.max_container_size]
        tail = buffer[self.max_container_size:]
        self._buffer = [tail] if tail else []
        self._buffer_size = len(tail)
        if not self.compression_level:
            data, method = bytes(uncompressed), _blf.NO_COMPRESSION
        else:
            data, method = zlib.compress(uncompressed, self.compression_level), _blf.ZLIB_DEFLATE
        base = _blf.OBJ_HEADER_BASE_STRUCT
        obj_size = base.size + _blf.LOG_CONTAINER_STRUCT.size + len(data)
        blob = b"".join((base.pack(b"LOBJ", base.size, 1, obj_size, _blf.LOG_CONTAINER),
                         _blf.LOG_CONTAINER_STRUCT.pack(method, len(uncompressed)), data,
                         b"\x00" * (obj_size % 4)))
        self.file.write(blob)  # one container, one write: a kill cannot cut it in two
        self.uncompressed_size += base.size + _blf.LOG_CONTAINER_STRUCT.size + len(uncompressed)

    def sync(self) -> None:
        """Everything buffered to the file, and the header rewritten to describe it."""
        if self.file.closed:
            return
        while self._buffer_size > 0:
            self._flush()
        self.file.flush()
        end = self.file.tell()
        self.file.seek(0)
        self._write_header(end)  # 144 bytes, written by the seek below in one write
        self.file.seek(end)
        self.file.flush()


def open_log_writer(path: str | Path) -> can.Listener:
    """An ASC or BLF writer chosen by suffix (``DurableBLFWriter`` for BLF; ASC through a large
    text buffer so it is written out at line ends only). Raises ``CanLogError`` for another
    suffix or a path that cannot be written (missing directory, permissions)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise CanLogError(path, f"unsupported CAN log type {suffix!r} (use {' or '.join(LOG_SUFFIXES)})")
    if not path.parent.is_dir():
        raise CanLogError(path, f"directory {path.parent} does not exist")
    try:
        if suffix == ".asc":
            return can.ASCWriter(open(path, "w", encoding="ascii", errors="replace",
                                      buffering=_ASC_BUFFER_BYTES, newline="\n"))
        return DurableBLFWriter(open(path, "wb", buffering=_ASC_BUFFER_BYTES))
    except OSError as exc:
        raise CanLogError(path, f"cannot write: {exc.strerror or exc}") from exc


class CanLogWriter:
    """Writes frames to an ASC/BLF file. ``log(msg, t_s, is_rx)`` stamps a copy with ``t_s``
    (the caller's time base) so replays see the same times the stack saw. Frames reach the file
    every ``flush_every_s`` of that time and are fsync-ed every ``fsync_every_s`` (module doc)."""

    def __init__(self, path: str | Path, *, flush_every_s: float = FLUSH_EVERY_S,
                 fsync_every_s: float | None = FSYNC_EVERY_S):
        self.path = Path(path)
        self._writer = open_log_writer(self.path)
        self._is_blf = self.path.suffix.lower() == ".blf"
        self.flush_every_s = float(flush_every_s)
        self.fsync_every_s = fsync_every_s
        self._fsync = BackgroundFsync()
        self._last_flush_t: float | None = None
        self._last_fsync_t: float | None = None
        self.count = 0
        self.flushed = 0  # frames on disk (as of the last flush)
        self.errors = 0
        self.last_error = ""
        self.closed = False

    def log(self, msg: can.Message, t_s: float | None = None, is_rx: bool = True) -> None:
        """Write a copy of ``msg`` stamped ``t_s`` (default: its own timestamp). Never raises: a
        write failure is counted in ``errors`` / ``last_error`` (the drive goes on)."""
        if self.closed:
            return
        # channel=None: the writers log channel 1; a bus' channel *name* (e.g. a virtual channel
        # "ecoheat-sim-1234567") would otherwise be parsed into a BLF channel number and overflow.
        copy = can.Message(timestamp=msg.timestamp if t_s is None else float(t_s),
                           arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                           dlc=msg.dlc, data=msg.data, is_rx=is_rx, channel=None)
        if self._is_blf and self.count == 0 and copy.timestamp < _BLF_MIN_EPOCH_S:
            self._writer.start_timestamp = 0.0  # keep simulation times absolute (see above)
        try:
            self._writer.on_message_received(copy)
        except Exception as exc:  # struct.error / OSError (disk full) from the writer
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        self.count += 1
        t = copy.timestamp
        if self._last_flush_t is None:
            self._last_flush_t = self._last_fsync_t = t
            self.flush()  # the first frame (and a BLF's start time) on disk at once
        elif not (0.0 <= t - self._last_flush_t < self.flush_every_s):  # due, or time jumped
            self._last_flush_t = t
            self.flush()
            if self.fsync_every_s is not None and not (
                    0.0 <= t - self._last_fsync_t < self.fsync_every_s):
                self._last_fsync_t = t
                self._fsync.request(self._writer.file.fileno())

    def flush(self) -> None:
        """Write what is buffered to the file (BLF: a container and an updated header). Never
        raises (a failure is counted like a failed write)."""
        if self.closed:
            return
        try:
            if self._is_blf:
                self._writer.sync()
            else:
                self._writer.file.flush()
        except Exception as exc:
            self.errors += 1
            self.last_error = f"flush: {type(exc).__name__}: {exc}"
            return
        self.flushed = self.count

    def close(self) -> None:
        """Write the rest and the final header (BLF) or ``End TriggerBlock`` (ASC), close and
        fsync the file. Idempotent; never raises (counted)."""
        if not self.closed:
            self.closed = True
            try:
                self._fsync.wait()
                self._writer.stop()
                if self.fsync_every_s is not None:
                    BackgroundFsync.sync_path(self.path)
            except Exception as exc:
                self.errors += 1
                self.last_error = f"close: {type(exc).__name__}: {exc}"
                return
            self.flushed = self.count

    def __enter__(self) -> CanLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(kw_only=True, slots=True)
class CanLog:
    """Frames of a log in file order; ``error`` is None for a complete file."""

    path: Path
    messages: list[can.Message]
    error: str | None = None

    @property
    def complete(self) -> bool:
        return self.error is None


def _read_asc(path: Path, out: list[can.Message]) -> str | None:
    text = path.read_text(errors="replace")
    if "begin triggerblock" not in text[:4096].lower():
        return "not an ASC log (no 'Begin Triggerblock' header)"
    cut = None
    if not text.endswith("\n"):  # a writer killed mid-line: the part line is not a frame
        text = text[: text.rfind("\n") + 1]
        cut = "truncated: the last line is incomplete (the writer was killed?)"
    frame_lines = sum(1 for line in text.splitlines() if _ASC_FRAME_LINE.match(line))
    try:
        for m in can.ASCReader(io.StringIO(text), relative_timestamp=False):
            out.append(m)
    except Exception as exc:  # the reader raises ValueError/IndexError on mangled lines
        return f"corrupt at frame {len(out) + 1}: {type(exc).__name__}: {exc}"
    if frame_lines != len(out):
        return f"{frame_lines - len(out)} frame line(s) could not be parsed"
    if cut:
        return cut
    if "end triggerblock" not in text[-512:].lower():
        return "truncated (no 'End TriggerBlock': the writer did not close the file)"
    return None


def _read_blf(path: Path, out: list[can.Message]) -> str | None:
    try:
        reader = can.BLFReader(str(path))
    except Exception as exc:
        return f"not a BLF log: {exc}"
    size = os.path.getsize(path)
    try:
        for m in reader:  # absolute times: file start + offset
            out.append(m)
    except Exception as exc:  # zlib.error, struct.error, BLFParseError
        return f"corrupt at frame {len(out) + 1}: {type(exc).__name__}: {exc}"
    finally:
        reader.stop()
    if reader.file_size != size:
        return f"truncated: header says {reader.file_size} bytes, file has {size}"
    if reader.object_count != len(out):
        return f"header says {reader.object_count} frames, {len(out)} readable"
    return None


def read_can_log(path: str | Path, *, strict: bool = True) -> CanLog:
    """Read an ASC/BLF drive log. ``strict`` (default): a truncated/corrupt file raises
    ``CanLogError`` whose ``messages`` are the frames read before the fault; otherwise the
    returned ``CanLog`` carries them and ``error``."""
    path = Path(path)
    if not path.is_file():
        raise CanLogError(path, "no such file")
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise CanLogError(path, f"unsupported CAN log type {suffix!r}")
    msgs: list[can.Message] = []
    error = _read_asc(path, msgs) if suffix == ".asc" else _read_blf(path, msgs)
    if error and strict:
        raise CanLogError(path, error, msgs)
    return CanLog(path=path, messages=msgs, error=error)


def recover_can_log(path: str | Path) -> dict:
    """Repair a drive log that a crash cut, in place; returns a report ``{"path", "frames",
    "error", "repaired"}`` (``error``: what was wrong before, None for a complete file, which is
    left as it is). BLF: rewritten from the frames read, with a correct header. ASC: an
    incomplete last line dropped, ``End TriggerBlock`` appended. Raises ``CanLogError`` when the
    file is not a log at all."""
    path = Path(path)
    log = read_can_log(path, strict=False)
    report = {"path": str(path), "frames": len(log.messages), "error": log.error,
              "repaired": False}
    if log.error is None:
        return report
    if log.error.startswith(("not a BLF", "not an ASC")):
        raise CanLogError(path, log.error)
    if path.suffix.lower() == ".blf":
        tmp = path.with_name(path.stem + ".recovering.blf")
        with CanLogWriter(tmp) as w:
            for m in log.messages:
                w.log(m, m.timestamp, is_rx=m.is_rx)
        os.replace(tmp, path)
    else:
        text = path.read_text(errors="replace")
        text = text[: text.rfind("\n") + 1]
        if "end triggerblock" not in text[-512:].lower():
            text += "End TriggerBlock\n"
        tmp = path.with_name(path.stem + ".recovering.asc")
        tmp.write_text(text, encoding="ascii", errors="replace")
        BackgroundFsync.sync_path(tmp)
        os.replace(tmp, path)
    report["repaired"] = True
    return report


@dataclass(kw_only=True, slots=True)
class LogReplay:
    """Result of replaying a log through the decoders: one snapshot per tick, the commands the
    stack sent, and the decoders' counts."""

    states: list[DecodedState] = field(default_factory=list)
    commands: list[ReceivedCommand] = field(default_factory=list)
    state_stats: dict = field(default_factory=dict)
    command_stats: dict = field(default_factory=dict)
    error: str | None = None


def iter_ticks(messages: Iterable[can.Message], tick_s: float, decoder: VehicleStateDecoder,
               t0_s: float | None = None, t_end_s: float | None = None,
               ) -> Iterator[tuple[float, DecodedState, list[can.Message]]]:
    """Feed received frames into ``decoder`` in time order and yield ``(t_s, snapshot, tx)`` at
    every tick ``t0_s + k * tick_s`` (default t0: the first frame) up to the last frame, or on
    to ``t_end_s`` (a car that went silent shows up as stale); ``tx`` are the frames the stack
    sent (``is_rx=False``) in that tick."""
    if not (tick_s > 0 and math.isfinite(tick_s)):
        raise ValueError(f"tick_s must be > 0, got {tick_s!r}")
    it = iter(messages)
    pending = next(it, None)
    if pending is None:
        return
    t0 = pending.timestamp if t0_s is None else t0_s
    k = 0
    while pending is not None or (t_end_s is not None and t0 + k * tick_s <= t_end_s + 1e-9):
        t = t0 + k * tick_s
        tx = []
        while pending is not None and pending.timestamp <= t + 1e-9:
            if pending.is_rx:
                decoder.feed(pending)
            else:
                tx.append(pending)
            pending = next(it, None)
        yield t, decoder.snapshot(t), tx
        k += 1


def replay_can_log(path: str | Path, tick_s: float = 0.1, *, strict: bool = False,
                   decoder: VehicleStateDecoder | None = None, t0_s: float | None = None,
                   t_end_s: float | None = None) -> LogReplay:
    """Replay a drive log: received frames -> VehicleState snapshots every ``tick_s``; sent
    frames -> the commands. With ``strict=False`` a damaged log replays up to the fault and the
    result's ``error`` says what went wrong."""
    log = read_can_log(path, strict=strict)
    dec = decoder or VehicleStateDecoder()
    cmd_dec = HvacCommandDecoder()
    out = LogReplay(error=log.error)
    for _, snap, tx in iter_ticks(log.messages, tick_s, dec, t0_s, t_end_s):
        out.states.append(snap)
        for m in tx:
            if cmd_dec.feed(m) == OK:
                out.commands.append(cmd_dec.latest)
    out.state_stats = dec.stats.as_dict()
    out.command_stats = cmd_dec.stats.as_dict()
    return out
