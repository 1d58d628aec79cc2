"""Tick log: JSON lines, one header, one record per tick (inputs and outputs), one end record.

    {"kind": "header", "format": "ecoheat-ticklog", "format_version": 1, "ecoheat_version": ...,
     "mode": "sim", "tick_hz": 10.0, "params": {...}}
    {"kind": "tick", "k": 0, "input": <TickInput>, "output": <TickOutput>, "extra": {...}}
    ...
    {"kind": "end", "ticks": N, "reason": "finished"}

Records are the ``ecoheat_core.types`` dataclasses as plain JSON objects (field names as keys,
SI units). A path ending in ``.gz`` (``.jsonl.gz``, the default) is written gzip-compressed (a
corridor trip: ~15 MB of JSON, about a tenth of that compressed); otherwise plain JSON lines.
The reader recognises gzip by its magic bytes, whatever the name. A log without an end record
is *truncated* (the run was killed); a line that does not parse or does not match the types is
*corrupt*. ``read_ticklog`` keeps every tick read before a fault and reports the fault;
``replay`` uses them and then reports the error; ``recover_ticklog`` repairs a cut log in place.

Framing (a gzip log). Each flush (every ``flush_every`` = 10 ticks, 1 s of drive at 10 Hz) is
one gzip member of its own (RFC 1952: a file of members is one gzip file to ``gzip -d`` and
Python's ``gzip``), the header a member alone; each member carries the CRC-32 and the length of
its lines. The reader takes a member's ticks once its CRC has been checked; a member that fails
(a flipped byte: an inflate error, a CRC or length mismatch, a line that does not parse) is
dropped, the reader resumes at the next member (the next ``1f 8b 08`` that inflates and checks),
and the ticks lost are named with why (``TickLog.lost``: at most one member, ~1 s of drive, per
damaged spot). Logs written before (one gzip stream, ``Z_SYNC_FLUSH`` every 10 ticks) and plain
JSON lines read as before: the ticks before the first fault are kept.

Bounds (a tick log is untrusted input; beyond one the log is refused, ``TickLogError``, before
more is read): ``MAX_TICKLOG_BYTES`` = 16 GiB on the file and on its decompressed bytes alike (a
gzip bomb stops there), ``MAX_HEADER_BYTES`` = 64 MiB for the header line (it carries a
profile trip's profile: up to 864,000 samples), ``MAX_LINE_BYTES`` = 1 MiB for any other line
(a corridor tick is ~13 KB), ``MAX_TICKS`` = 864,000 (24 h at 10 Hz). The header's ``tick_hz``
must be a positive number; tick numbers must increase and the inputs' times be finite, >= 0 and
increasing (else refused); a jump in tick numbers is reported in ``TickLog.lost`` (``replay``
exits 2 naming it unless ``--allow-gaps``).

Crash safety. The writer flushes every ``flush_every`` = 10 ticks (1 s of drive at 10 Hz,
whatever the speedup): the JSON lines go to the OS (a gzip log: as one complete member). A
``kill -9`` at any moment therefore loses at most the last 10 ticks (the page cache survives the
process).
fsync policy: every ``fsync_every`` = 100 ticks (10 s of drive) the file is ``os.fsync``-ed in a
background thread on a duplicate of its descriptor, at most one in flight (a slow disk makes the
writer skip an fsync, never wait: the tick thread never blocks on the disk); and synchronously
at ``close``. A power loss or OS crash may lose up to the last ~10 s of drive (more if the disk
cannot keep up).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import threading
import types
import typing
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin, get_type_hints

from ecoheat_core import __version__ as CORE_VERSION
from ecoheat_core.heating import registry as heating_registry
from ecoheat_core.loop.contracts import Sink
from ecoheat_core.params import strict_fields
from ecoheat_core.types import HeatingMode, TickInput, TickOutput

FORMAT = "ecoheat-ticklog"
FORMAT_VERSION = 1
MAX_TICKLOG_BYTES = 16 << 30  # the file, and its decompressed bytes (a gzip bomb stops here)
MAX_HEADER_BYTES = 64 << 20  # the header line: a profile trip carries its profile
MAX_LINE_BYTES = 1 << 20  # any other line (a corridor tick: ~13 KB)
MAX_TICKS = 864_000  # 24 h at 10 Hz
MAX_MEMBER_BYTES = 16 << 20  # a gzip member's lines (the writer's: 10 ticks, ~30-130 KB)
GZIP_MAGIC = b"\x1f\x8b\x08"  # a gzip member's first bytes (ID1, ID2, CM = deflate)
_CHUNK = 1 << 16


class TickLogError(ValueError):
    """The log is missing, truncated or corrupt (message says which and where)."""


# ---------------------------------------------------------------- dataclass <-> JSON
_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_SCALARS = (float, int, str, bool, type(None))


def to_jsonable(obj: Any) -> Any:
    """Dataclasses -> dicts, tuples -> lists; floats kept (NaN/inf as JSON extensions).
    (On the loop's hot path: scalar types first, dataclass field names cached per class.)"""
    t = type(obj)
    if t in _SCALARS:
        return obj
    names = _FIELD_NAMES.get(t)
    if names is None and dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        names = _FIELD_NAMES[t] = tuple(f.name for f in dataclasses.fields(obj))
    if names is not None:
        return {n: to_jsonable(getattr(obj, n)) for n in names}
    if t is list or t is tuple or isinstance(obj, (list, tuple)):
        return [x if type(x) in _SCALARS else to_jsonable(x) for x in obj]
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return obj.item()
    return obj


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls, include_extras=True)  # keeps HeatingMode's Annotated
    return _HINTS[cls]


def _decode(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin is Annotated:
        value = _decode(get_args(tp)[0], value, where)
        if tp == HeatingMode and value not in heating_registry.STRATEGIES:  # the registry's names
            raise TickLogError(f"{where}: {value!r} not one of {tuple(heating_registry.STRATEGIES)}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _decode(a, value, where)
            except TickLogError as exc:
                errors.append(str(exc))
        raise TickLogError(errors[0] if errors else f"{where}: unexpected null")
    if origin is Literal:
        if value not in get_args(tp):
            raise TickLogError(f"{where}: {value!r} not one of {get_args(tp)}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise TickLogError(f"{where}: expected a list")
        args = get_args(tp)
        item_tp = args[0] if args else Any
        if item_tp is float:  # the long arrays (speed previews): plain numbers without the walk
            return tuple(x if type(x) is float else float(x) if type(x) is int
                         else _decode(float, x, f"{where}[{i}]") for i, x in enumerate(value))
        return tuple(_decode(item_tp, x, f"{where}[{i}]") for i, x in enumerate(value))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise TickLogError(f"{where}: expected an object")
        return value
    if tp is Any:
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_jsonable(tp, value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TickLogError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TickLogError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise TickLogError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise TickLogError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_jsonable(cls: type, data: Any, where: str = "") -> Any:
    """Rebuild dataclass ``cls`` from ``to_jsonable`` output, strictly (unknown/missing keys and
    wrong types raise ``TickLogError`` naming the field)."""
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise TickLogError(f"{where}: expected an object")
    present, unknown, missing = strict_fields(cls, data)
    if unknown:
        raise TickLogError(f"{where}: unknown field {unknown!r}")
    if missing:
        raise TickLogError(f"{where}: missing field {missing!r}")
    hints = _hints(cls)
    return cls(**{name: _decode(hints[name], data[name], f"{where}.{name}") for name in present})


# ---------------------------------------------------------------- writing
class BackgroundFsync:
    """``os.fsync`` of a file off the calling thread, on a duplicate of its descriptor (so the
    file may be closed meanwhile); at most one in flight: ``request`` while one runs is skipped
    (counted), so a slow disk never makes the caller wait."""

    def __init__(self) -> None:
        self._thread: threading.Thread | None = None
        self.done = 0
        self.skipped = 0
        self.errors = 0

    def request(self, fileno: int) -> None:
        if self._thread is not None and self._thread.is_alive():
            self.skipped += 1
            return
        try:
            fd = os.dup(fileno)
        except OSError:
            self.errors += 1
            return
        self._thread = threading.Thread(target=self._run, args=(fd,), name="ecoheat-fsync",
                                        daemon=True)
        self._thread.start()

    def _run(self, fd: int) -> None:
        try:
            os.fsync(fd)
            self.done += 1
        except OSError:
            self.errors += 1
        finally:
            os.close(fd)

    def wait(self, timeout_s: float = 10.0) -> None:
        if self._thread is not None:
            self._thread.join(timeout_s)

    @staticmethod
    def sync_path(path: str | Path) -> None:
        """fsync a (closed) file by its path: Linux syncs the inode's data through any fd."""
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class GzipMembers:
    """A text stream written as gzip members: ``write`` holds the text, each ``flush`` writes
    what it holds as one member (its own CRC-32 and length: the reader checks each member and
    resumes after a damaged one) to the binary file, and flushes that."""

    # level 1: most of the size gain at a fraction of level 6's CPU (the loop's hot path)
    LEVEL = 1

    def __init__(self, raw) -> None:
        self._raw = raw
        self._parts: list[str] = []
        self.closed = False

    def write(self, text: str) -> None:
        self._parts.append(text)

    def flush(self) -> None:
        if self._parts:
            data = "".join(self._parts).encode("utf-8")
            self._parts.clear()
            self._raw.write(zlib.compress(data, self.LEVEL, 16 + zlib.MAX_WBITS))
        self._raw.flush()

    def close(self) -> None:
        if not self.closed:
            self.flush()
            self.closed = True


def _open_write(path: Path):
    """(text stream, underlying binary file): the caller flushes the first, fsyncs the second."""
    raw = path.open("wb")
    if path.suffix == ".gz":
        return GzipMembers(raw), raw
    return io.TextIOWrapper(raw, encoding="utf-8"), raw


class TickLogWriter(Sink):
    """Appends records; flushes every ``flush_every`` ticks and fsyncs every ``fsync_every``
    ticks in the background (module doc: what a kill or a power loss can lose). ``fsync_every``
    None: never fsync (tests of throughput, throwaway logs)."""

    def __init__(self, path: str | Path, *, mode: str, tick_hz: float, params: dict,
                 flush_every: int = 10, fsync_every: int | None = 100,
                 extra: dict | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f, self._raw = _open_write(self.path)
        self.ticks = 0
        self._memo: dict[str, tuple] = {}
        self._flush_every = max(1, flush_every)
        self._fsync_every = None if fsync_every is None else max(self._flush_every, fsync_every)
        self._fsync = BackgroundFsync()
        header = {"kind": "header", "format": FORMAT, "format_version": FORMAT_VERSION,
                  "ecoheat_version": CORE_VERSION, "mode": mode, "tick_hz": tick_hz,
                  "params": to_jsonable(params), **to_jsonable(extra or {})}
        self._write(header)
        self._f.flush()

    def _write(self, rec: dict) -> None:
        self._f.write(json.dumps(rec, separators=(",", ":")) + "\n")

    def tick(self, k: int, inp: TickInput, out: TickOutput, extra: dict | None = None) -> None:
        if self._f.closed:
            return
        rec = {"kind": "tick", "k": k, "input": self._input(inp), "output": self._output(out)}
        if extra:
            rec["extra"] = to_jsonable(extra)
        self._write(rec)
        self.ticks += 1
        if self.ticks % self._flush_every == 0:
            self._f.flush()  # a gzip member / TextIOWrapper -> the raw file
            if self._fsync_every is not None and self.ticks % self._fsync_every == 0:
                self._fsync.request(self._raw.fileno())

    def _memoized(self, key: str, v):
        memo = self._memo.get(key)
        if memo is None or memo[0] is not v:
            memo = self._memo[key] = (v, to_jsonable(v))
        return memo[1]

    def _input(self, inp: TickInput) -> dict:
        """``to_jsonable(inp)``; the SPaT held between V2I frames converted once per frame."""
        v2i = inp.v2i
        d = {"t_s": inp.t_s, "vehicle": to_jsonable(inp.vehicle), "v2i": None}
        if v2i is not None:
            d["v2i"] = {"t_s": v2i.t_s, "spat": self._memoized("spat", v2i.spat),
                        "bsms": to_jsonable(v2i.bsms), "detectors": to_jsonable(v2i.detectors)}
        return d

    def _output(self, out: TickOutput) -> dict:
        """``to_jsonable(out)``, with the plan held between planning instants (the same preview
        and HVAC objects) converted once per plan."""
        d = {}
        for name in _FIELD_NAMES.get(type(out)) or [f.name for f in dataclasses.fields(out)]:
            v = getattr(out, name)
            if name in ("preview", "hvac"):
                d[name] = self._memoized(name, v)
            else:
                d[name] = to_jsonable(v)
        return d

    def close(self, reason: str = "finished") -> None:
        if self._f.closed:
            return
        self._write({"kind": "end", "ticks": self.ticks, "reason": reason})
        self._f.flush()  # gzip: the last member, the end record in it
        self._raw.flush()
        self._fsync.wait()
        if self._fsync_every is not None:
            os.fsync(self._raw.fileno())
        self._f.close()
        self._raw.close()


# ---------------------------------------------------------------- reading
@dataclass
class TickRecord:
    k: int
    input: TickInput
    output: TickOutput
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Lost:
    """Ticks a log lacks: ``first_k`` to ``last_k`` (``None``: to the end of the log), and why
    (a damaged gzip member, or a jump in the tick numbers)."""

    first_k: int
    last_k: int | None
    reason: str

    @property
    def count(self) -> int | None:
        return None if self.last_k is None else self.last_k - self.first_k + 1

    def __str__(self) -> str:
        span = (f"ticks {self.first_k} on" if self.last_k is None
                else f"tick {self.first_k}" if self.last_k == self.first_k
                else f"ticks {self.first_k}-{self.last_k}")
        return f"{span} lost ({self.reason})"


@dataclass
class TickLog:
    path: Path
    header: dict
    ticks: list[TickRecord]
    end: dict | None = None
    error: str | None = None  # set when the log is truncated or corrupt after the header
    lost: list[Lost] = field(default_factory=list)  # gaps: damaged members, jumps in k

    @property
    def complete(self) -> bool:
        return self.error is None and self.end is not None and not self.lost

    def lost_summary(self, limit: int = 3) -> str:
        """The gaps in one line (the first ``limit`` named, then how many more)."""
        parts = [str(x) for x in self.lost[:limit]]
        if len(self.lost) > limit:
            parts.append(f"and {len(self.lost) - limit} more gaps")
        return "; ".join(parts)


class _Bounded:
    """A binary file read with a bound on the bytes read (``MAX_TICKLOG_BYTES``)."""

    def __init__(self, raw, path: Path) -> None:
        self.raw, self.path, self.total = raw, path, 0

    def read(self, n: int = _CHUNK) -> bytes:
        chunk = self.raw.read(n)
        self.total += len(chunk)
        if self.total > MAX_TICKLOG_BYTES:
            raise TickLogError(f"{self.path}: more than {MAX_TICKLOG_BYTES} bytes read: larger "
                               "than a tick log may be")
        return chunk

    def find_member(self, after: int) -> int | None:
        """The offset of the next gzip member's magic at or after ``after`` (the file left
        there), or ``None`` (none, or a file that cannot seek: a pipe)."""
        try:
            self.raw.seek(after)
        except (OSError, ValueError):
            return None
        off, tail = after, b""
        while chunk := self.read():
            data = tail + chunk
            i = data.find(GZIP_MAGIC)
            if i >= 0:
                at = off - len(tail) + i
                self.raw.seek(at)
                return at
            tail = data[-(len(GZIP_MAGIC) - 1):]
            off += len(chunk)
        return None


def _plain_events(raw: _Bounded):
    while chunk := raw.read():
        yield "data", chunk
    yield "eof", None


def _gzip_events(raw: _Bounded):
    """A gzip file's members as events: ``("data", bytes)`` (decompressed, at most ``_CHUNK`` at
    a time), ``("end", offset)`` (the member at ``offset`` ended and its CRC-32 and length
    checked), ``("bad", (offset, why, next))`` (the member at ``offset`` failed; inflating
    resumes at the member at ``next``, or stops: ``None``), ``("cut", offset)`` (the file ends
    inside the member at ``offset``, no member after it: a killed run), ``("eof", None)``."""
    start = off = 0  # the member's offset; the offset of ``pending``'s first byte
    pending = b""
    z = zlib.decompressobj(16 + zlib.MAX_WBITS)
    fed = more = False
    while True:
        why = None
        if not pending and not more:
            pending = raw.read()
            if not pending:
                if not fed:
                    yield "eof", None
                    return
                if raw.find_member(start + 1) is None:
                    yield "cut", start
                    yield "eof", None
                    return
                why = "the block does not end before the next one"
        if why is None:
            try:
                data = z.decompress(pending, _CHUNK)
            except zlib.error as exc:
                why = str(exc).split(": ", 1)[-1]
            else:
                fed, more = True, len(data) == _CHUNK
                rest = z.unused_data if z.eof else z.unconsumed_tail
                off += len(pending) - len(rest)
                pending = rest
                if data:
                    yield "data", data
                if z.eof:
                    yield "end", start
                    start, z, fed, more = off, zlib.decompressobj(16 + zlib.MAX_WBITS), False, False
                continue
        nxt = raw.find_member(start + 1)
        yield "bad", (start, why, nxt)
        if nxt is None:
            yield "eof", None
            return
        start = off = nxt
        pending, z, fed, more = b"", zlib.decompressobj(16 + zlib.MAX_WBITS), False, False


class _Stop(Exception):
    """A fault after the header: the log's ``error``; the ticks before it are kept."""


class _Reader:
    """Lines out of the events, records out of the lines, with the bounds and checks of the
    module doc. Until a gzip member has ended (a plain log, a gzip log of one stream, a new
    log's header member) lines are read as they come; after that (a log in members) each
    member's bytes are held until its CRC is checked, and a member that fails is dropped and
    counted lost."""

    def __init__(self, path: Path, keep_lines: bool = False) -> None:
        self.path = path
        self.log: TickLog | None = None
        self.lines: list[bytes] | None = [] if keep_lines else None
        self.buf = bytearray()
        self.lineno = 0
        self.inflated = 0
        self.framed = False  # a member has ended: the log is in members, each checked
        self.member = bytearray()  # a framed member's bytes until its check
        self.lost_why: str | None = None  # a member dropped since the last tick read
        self.last_k, self.last_t = -1, -math.inf

    def run(self, events) -> None:
        try:
            for kind, arg in events:
                if kind == "data":
                    self.inflated += len(arg)
                    if self.inflated > MAX_TICKLOG_BYTES:
                        raise TickLogError(f"{self.path}: more than {MAX_TICKLOG_BYTES} bytes "
                                           "decompressed: larger than a tick log may be")
                    if not self.framed:
                        self._feed(arg)
                    elif len(self.member) + len(arg) > MAX_MEMBER_BYTES:
                        raise TickLogError(f"{self.path}: a gzip block of more than "
                                           f"{MAX_MEMBER_BYTES} bytes decompressed, after line "
                                           f"{self.lineno}: larger than a tick log writes")
                    else:
                        self.member += arg
                elif kind == "end":
                    if self.framed:
                        self._feed(bytes(self.member))
                        self.member.clear()
                    self.framed = True
                elif kind == "bad":
                    self._bad(*arg)
                    if self.log is not None and not self.framed:
                        raise _Stop(f"corrupt: gzip data at byte {arg[0]} ({arg[1]}), after "
                                    f"line {self.lineno}")
                elif kind == "cut":  # a killed run: the unchecked rest, as it comes
                    self._feed(bytes(self.member))
                    self.member.clear()
                else:
                    self._eof()
                    return
        except _Stop as exc:
            self.log.error = str(exc)

    def _bad(self, offset: int, why: str, nxt: int | None) -> None:
        if self.log is None:
            raise TickLogError(f"{self.path}: corrupt gzip data at byte {offset} ({why}) "
                               "before the header was read: not a readable tick log")
        self.member.clear()
        self.buf.clear()
        if self.lost_why is None:
            self.lost_why = f"damaged gzip block at byte {offset}: {why}"

    def _feed(self, data: bytes) -> None:
        buf = self.buf
        buf += data
        if self.log is None and self.lineno == 0:
            self._sniff()
        start = 0
        while (i := buf.find(b"\n", start)) >= 0:
            self._bound(i + 1 - start)
            self._line(bytes(buf[start:i + 1]))
            start = i + 1
        del buf[:start]
        self._bound(len(buf))

    def _bound(self, n: int) -> None:
        limit = MAX_HEADER_BYTES if self.log is None else MAX_LINE_BYTES
        if n > limit:
            raise TickLogError(f"{self.path}: line {self.lineno + 1} is longer than {limit} "
                               "bytes: not a tick log line")

    def _sniff(self) -> None:
        """A file that does not begin as JSON is refused at its first bytes (``/dev/zero``)."""
        head = bytes(self.buf[:64]).lstrip(b" \t\r\n")
        if not head or head[:1] == b"{":
            return
        try:
            text = head.decode("utf-8")
        except UnicodeDecodeError:
            text = "\0"
        if any(c < " " and c not in "\t\r\n" for c in text):
            raise TickLogError(f"{self.path}: not a tick log (binary data)")
        raise TickLogError(f"{self.path}: line 1 is not JSON: not a tick log")

    def _header(self, line: bytes) -> None:
        path = self.path
        if not line.strip():
            raise TickLogError(f"{path}: empty file, not a tick log")
        try:
            header = json.loads(line)
        except UnicodeDecodeError:
            raise TickLogError(f"{path}: not a tick log (binary data)") from None
        except json.JSONDecodeError:
            raise TickLogError(f"{path}: line 1 is not JSON: not a tick log") from None
        if not isinstance(header, dict) or header.get("kind") != "header" \
                or header.get("format") != FORMAT:
            raise TickLogError(f"{path}: line 1 is not an {FORMAT} header")
        if header.get("format_version") != FORMAT_VERSION:
            raise TickLogError(f"{path}: format_version {header.get('format_version')!r} "
                               f"not supported (expected {FORMAT_VERSION})")
        for key in ("mode", "tick_hz", "params"):
            if key not in header:
                raise TickLogError(f"{path}: header lacks {key!r}")
        hz = header["tick_hz"]
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) \
                or hz <= 0:
            raise TickLogError(f"{path}: tick log header: tick_hz must be a positive number, "
                               f"got {hz!r}")
        self.log = TickLog(path=path, header=header, ticks=[])

    def _line(self, line: bytes) -> None:
        self.lineno += 1
        lineno = self.lineno
        if self.log is None:
            self._header(line)
            self._keep(line)
            return
        log = self.log
        if log.end is not None:
            if line.strip():
                raise _Stop(f"line {lineno}: data after the end record")
            return
        try:
            rec = json.loads(line)
        except UnicodeDecodeError:
            raise _Stop(f"corrupt: binary data at line {lineno}") from None
        except json.JSONDecodeError as exc:
            raise _Stop(f"corrupt: line {lineno} is not JSON ({exc.msg})") from None
        kind = rec.get("kind") if isinstance(rec, dict) else None
        if kind == "end":
            if self.lost_why is not None:  # the last ticks' member lost: the end counts them
                n = rec.get("ticks")
                if not isinstance(n, int) or isinstance(n, bool):
                    log.lost.append(Lost(self.last_k + 1, None, self.lost_why))
                elif n - 1 > self.last_k:
                    log.lost.append(Lost(self.last_k + 1, n - 1, self.lost_why))
                self.lost_why = None
            log.end = rec
            self._keep(line)
            return
        if kind != "tick":
            raise _Stop(f"corrupt: line {lineno} has unknown record kind {kind!r}")
        try:
            inp = from_jsonable(TickInput, rec.get("input"), "input")
            out = from_jsonable(TickOutput, rec.get("output"), "output")
            k = rec.get("k")
            if not isinstance(k, int) or isinstance(k, bool):
                raise TickLogError("k: expected an integer")
        except (TickLogError, TypeError) as exc:
            raise _Stop(f"corrupt: line {lineno}: {exc}") from None
        self._order(k, inp.t_s, lineno)
        log.ticks.append(TickRecord(k=k, input=inp, output=out, extra=rec.get("extra") or {}))
        self._keep(line)

    def _order(self, k: int, t: float, lineno: int) -> None:
        """Tick numbers increase (a jump is a gap, counted lost), times are finite, >= 0 and
        increase; at most ``MAX_TICKS`` ticks."""
        where = f"{self.path}: line {lineno}"
        if k <= self.last_k:
            raise TickLogError(f"{where}: tick number {k} after {self.last_k}: tick numbers "
                               "must increase")
        if not math.isfinite(t) or t < 0:
            raise TickLogError(f"{where}: tick {k}: time t_s = {t!r}: times must be finite "
                               "and >= 0")
        if t <= self.last_t:
            raise TickLogError(f"{where}: tick {k}: time t_s = {t!r} does not increase "
                               f"(the tick before: {self.last_t!r})")
        if len(self.log.ticks) >= MAX_TICKS:
            raise TickLogError(f"{self.path}: more than {MAX_TICKS} ticks (24 h at 10 Hz): "
                               "larger than a tick log may be")
        if k > self.last_k + 1:
            why = self.lost_why or f"tick numbers jump from {self.last_k} to {k}"
            self.log.lost.append(Lost(self.last_k + 1, k - 1, why))
        self.lost_why = None
        self.last_k, self.last_t = k, t

    def _keep(self, line: bytes) -> None:
        if self.lines is not None:
            self.lines.append(line)

    def _eof(self) -> None:
        if self.log is None:
            if self.buf:
                self._header(bytes(self.buf))  # refused: a header always ends its line
            raise TickLogError(f"{self.path}: empty file, not a tick log")
        log = self.log
        if self.lost_why is not None and log.end is None:
            log.lost.append(Lost(self.last_k + 1, None, self.lost_why))
            raise _Stop(f"corrupt: {self.lost_why}; nothing readable after tick {self.last_k}")
        if self.buf.strip():
            raise _Stop(f"truncated: line {self.lineno + 1} is incomplete "
                        f"(run killed while writing?)")
        if log.end is None:
            raise _Stop(f"truncated: no end record after {len(log.ticks)} ticks (run killed?)")


def _read(path: str | Path, keep_lines: bool = False) -> _Reader:
    path = Path(path)
    if not path.exists():
        raise TickLogError(f"{path}: tick log not found")
    if path.is_dir():
        raise TickLogError(f"{path}: is a directory, not a tick log")
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise TickLogError(f"{path}: cannot open: {exc.strerror}") from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size > MAX_TICKLOG_BYTES:
            raise TickLogError(f"{path}: {size} bytes, more than the {MAX_TICKLOG_BYTES} a "
                               "tick log may have")
        raw = _Bounded(fh, path)
        try:
            gz = fh.peek(2)[:2] == b"\x1f\x8b"
            reader = _Reader(path, keep_lines)
            reader.run(_gzip_events(raw) if gz else _plain_events(raw))
        except OSError as exc:
            raise TickLogError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return reader


def read_ticklog(path: str | Path) -> TickLog:
    """Read a tick log within the bounds (module doc). Raises ``TickLogError`` when nothing
    usable can be read (missing file, bad header, a bound passed, times or tick numbers out of
    order); otherwise returns the ticks read, with ``error`` naming a later fault (the ticks
    before it kept) and ``lost`` the gaps (a damaged gzip member dropped, a jump in k)."""
    return _read(path).log


def recover_ticklog(path: str | Path) -> dict:
    """Repair a tick log that a crash cut, in place: the header and the ticks read before the
    fault are kept verbatim, an end record ``{"reason": "recovered: <fault>"}`` is appended, and
    the rest (a half-written line, garbage) is dropped; a gzip log stays gzip (in members of 10
    ticks). Returns a report ``{"path", "ticks", "error", "repaired"}``; a complete log is left
    as it is. Raises ``TickLogError`` when the file is not a tick log at all."""
    path = Path(path)
    reader = _read(path, keep_lines=True)
    log = reader.log
    report = {"path": str(path), "ticks": len(log.ticks), "error": log.error, "repaired": False}
    if log.complete or (log.error is None and log.end is not None):
        return report
    with path.open("rb") as fh:
        gz = fh.read(2) == b"\x1f\x8b"
    tmp = path.with_name(path.name + ".recovering")
    raw = tmp.open("wb")
    out = GzipMembers(raw) if gz else io.TextIOWrapper(raw, encoding="utf-8")
    for i, line in enumerate(reader.lines):
        out.write(line.decode("utf-8"))
        if i % 10 == 0:  # the header alone, then 10 ticks a member
            out.flush()
    if log.end is None:
        out.write(json.dumps({"kind": "end", "ticks": len(log.ticks),
                              "reason": f"recovered: {log.error}"}, separators=(",", ":"))
                  + "\n")
    out.flush()
    raw.flush()
    os.fsync(raw.fileno())
    out.close()
    raw.close()
    os.replace(tmp, path)
    report["repaired"] = True
    return report


def max_abs_diff(a: Any, b: Any, path: str = "") -> tuple[float, str]:
    """Largest numeric difference between two jsonable trees and where; inf if shapes differ."""
    if type(a) is type(b) and type(a) in (dict, list) and a == b:
        return 0.0, ""  # equal trees (a replay's usual case), compared in C; NaN never equals
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return math.inf, f"{path}: keys differ"
        worst = (0.0, "")
        for key in a:
            d = max_abs_diff(a[key], b[key], f"{path}.{key}" if path else key)
            if d[0] > worst[0]:
                worst = d
        return worst
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return math.inf, f"{path}: lengths {len(a)} != {len(b)}"
        worst = (0.0, "")
        for i, (x, y) in enumerate(zip(a, b)):
            d = max_abs_diff(x, y, f"{path}[{i}]")
            if d[0] > worst[0]:
                worst = d
        return worst
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) \
            or not isinstance(b, (int, float)):
        return (0.0, "") if a == b else (math.inf, f"{path}: {a!r} != {b!r}")
    if math.isnan(a) and math.isnan(b):
        return 0.0, ""
    d = abs(a - b)
    return (d if not math.isnan(d) else math.inf), path


def sidecar(path: str | Path, suffix: str) -> Path:
    """The file beside a tick log that belongs to the same run (``.blf``, ``.rrd``):
    ``RUN.jsonl.gz`` and ``RUN.jsonl`` both give ``RUN<suffix>``."""
    p = Path(path)
    name = p.name
    for ext in (".jsonl.gz", ".jsonl"):
        if name.endswith(ext):
            return p.with_name(name[: -len(ext)] + suffix)
    return p.with_suffix(suffix)
