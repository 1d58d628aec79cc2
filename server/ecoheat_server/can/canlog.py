"""Drive logs: every frame the stack sees or sends, written as Vector ASC or BLF by python-can's
writers, with timestamps in the caller's time base (simulation time in sim, the runtime clock
live). Reading checks that the file is complete; on a fault the frames read before it are kept.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from .codec import OK, DecodedState, HvacCommandDecoder, ReceivedCommand, VehicleStateDecoder

LOG_SUFFIXES = (".asc", ".blf")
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


def open_log_writer(path: str | Path) -> can.Listener:
    """An ASC or BLF writer chosen by suffix. Raises ``CanLogError`` for another suffix or a
    path that cannot be written (missing directory, permissions)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise CanLogError(path, f"unsupported CAN log type {suffix!r} (use {' or '.join(LOG_SUFFIXES)})")
    if not path.parent.is_dir():
        raise CanLogError(path, f"directory {path.parent} does not exist")
    try:
        return can.ASCWriter(str(path)) if suffix == ".asc" else can.BLFWriter(str(path))
    except OSError as exc:
        raise CanLogError(path, f"cannot write: {exc.strerror or exc}") from exc


class CanLogWriter:
    """Writes frames to an ASC/BLF file. ``log(msg, t_s, is_rx)`` stamps a copy with ``t_s``
    (the caller's time base) so replays see the same times the stack saw."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._writer = open_log_writer(self.path)
        self._is_blf = self.path.suffix.lower() == ".blf"
        self.count = 0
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

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.stop()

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
    frame_lines = sum(1 for line in text.splitlines() if _ASC_FRAME_LINE.match(line))
    try:
        for m in can.ASCReader(str(path), relative_timestamp=False):
            out.append(m)
    except Exception as exc:  # the reader raises ValueError/IndexError on mangled lines
        return f"corrupt at frame {len(out) + 1}: {type(exc).__name__}: {exc}"
    if frame_lines != len(out):
        return f"{frame_lines - len(out)} frame line(s) could not be parsed"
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
