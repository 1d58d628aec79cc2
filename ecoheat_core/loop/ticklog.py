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

Crash safety. The writer flushes every ``flush_every`` = 10 ticks (1 s of drive at 10 Hz,
whatever the speedup): the JSON lines go to the OS; a gzip log is sync-flushed
(``Z_SYNC_FLUSH``), so everything before the flush is a readable deflate stream. A ``kill -9``
at any moment therefore loses at most the last 10 ticks (the page cache survives the process).
fsync policy: every ``fsync_every`` = 100 ticks (10 s of drive) the file is ``os.fsync``-ed in a
background thread on a duplicate of its descriptor, at most one in flight (a slow disk makes the
writer skip an fsync, never wait: the tick thread never blocks on the disk); and synchronously
at ``close``. A power loss or OS crash may lose up to the last ~10 s of drive (more if the disk
cannot keep up).
"""

from __future__ import annotations

import dataclasses
import gzip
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


def _open_write(path: Path):
    """(text stream, underlying binary file): the caller flushes the first, fsyncs the second."""
    raw = path.open("wb")
    if path.suffix == ".gz":
        # level 1: most of the size gain at a fraction of level 6's CPU (the loop's hot path)
        gz = gzip.GzipFile(filename=path.name, mode="wb", compresslevel=1, fileobj=raw)
        return io.TextIOWrapper(gz, encoding="utf-8"), raw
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
            self._f.flush()  # TextIOWrapper -> GzipFile.flush (Z_SYNC_FLUSH) -> the raw file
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
        if self._f.buffer is not self._raw:
            self._f.close()  # gzip: writes its trailer (the raw file, its fileobj, stays open)
        else:
            self._f.flush()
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


@dataclass
class TickLog:
    path: Path
    header: dict
    ticks: list[TickRecord]
    end: dict | None = None
    error: str | None = None  # set when the log is truncated or corrupt after the header

    @property
    def complete(self) -> bool:
        return self.error is None and self.end is not None


class _GzipLines(io.RawIOBase):
    """Decompressed bytes of a gzip file that may have been cut off (a killed run): everything
    up to the last complete deflate block is returned, then EOF; no exception at the cut."""

    def __init__(self, raw) -> None:
        self._raw = raw
        self._z = zlib.decompressobj(16 + zlib.MAX_WBITS)
        self._buf = b""
        self._eof = False

    def readable(self) -> bool:
        return True

    def readinto(self, b) -> int:
        while not self._buf and not self._eof:
            chunk = self._raw.read(1 << 16)
            if not chunk:
                self._eof = True
                self._buf = self._z.flush()
                break
            try:
                self._buf = self._z.decompress(chunk)
            except zlib.error:
                self._eof = True  # corrupt past here: what came before stands
        n = min(len(b), len(self._buf))
        b[:n] = self._buf[:n]
        self._buf = self._buf[n:]
        return n

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_read(path: Path):
    raw = path.open("rb")
    if raw.read(2) == b"\x1f\x8b":
        raw.seek(0)
        return io.TextIOWrapper(io.BufferedReader(_GzipLines(raw)), encoding="utf-8")
    raw.seek(0)
    return io.TextIOWrapper(raw, encoding="utf-8")


def read_ticklog(path: str | Path) -> TickLog:
    """Read a tick log. Raises ``TickLogError`` when nothing usable can be read (missing file, bad
    header); otherwise returns the ticks read so far with ``error`` naming a later fault."""
    path = Path(path)
    if not path.exists():
        raise TickLogError(f"{path}: tick log not found")
    if path.is_dir():
        raise TickLogError(f"{path}: is a directory, not a tick log")
    try:
        fh = _open_read(path)
    except OSError as exc:
        raise TickLogError(f"{path}: cannot open: {exc.strerror}") from None
    with fh:
        try:
            first = fh.readline()
        except UnicodeDecodeError:
            raise TickLogError(f"{path}: not a tick log (binary data)") from None
        if not first.strip():
            raise TickLogError(f"{path}: empty file, not a tick log")
        try:
            header = json.loads(first)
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
        log = TickLog(path=path, header=header, ticks=[])
        lineno = 1
        try:
            for line in fh:
                lineno += 1
                if log.end is not None:
                    if line.strip():
                        log.error = f"line {lineno}: data after the end record"
                        break
                    continue
                if not line.endswith("\n"):
                    log.error = (f"truncated: line {lineno} is incomplete "
                                 f"(run killed while writing?)")
                    break
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError as exc:
                    log.error = f"corrupt: line {lineno} is not JSON ({exc.msg})"
                    break
                kind = rec.get("kind") if isinstance(rec, dict) else None
                if kind == "end":
                    log.end = rec
                    continue
                if kind != "tick":
                    log.error = f"corrupt: line {lineno} has unknown record kind {kind!r}"
                    break
                try:
                    inp = from_jsonable(TickInput, rec.get("input"), "input")
                    out = from_jsonable(TickOutput, rec.get("output"), "output")
                    k = rec.get("k")
                    if not isinstance(k, int) or isinstance(k, bool):
                        raise TickLogError("k: expected an integer")
                except (TickLogError, TypeError) as exc:
                    log.error = f"corrupt: line {lineno}: {exc}"
                    break
                log.ticks.append(TickRecord(k=k, input=inp, output=out,
                                            extra=rec.get("extra") or {}))
        except UnicodeDecodeError:
            log.error = f"corrupt: binary data after line {lineno}"
        if log.error is None and log.end is None:
            log.error = f"truncated: no end record after {len(log.ticks)} ticks (run killed?)"
    return log


def recover_ticklog(path: str | Path) -> dict:
    """Repair a tick log that a crash cut, in place: the header and the ticks read before the
    fault are kept verbatim, an end record ``{"reason": "recovered: <fault>"}`` is appended, and
    the rest (a half-written line, garbage) is dropped; a gzip log stays gzip. Returns a report
    ``{"path", "ticks", "error", "repaired"}``; a complete log is left as it is. Raises
    ``TickLogError`` when the file is not a tick log at all."""
    path = Path(path)
    log = read_ticklog(path)
    report = {"path": str(path), "ticks": len(log.ticks), "error": log.error, "repaired": False}
    if log.complete:
        return report
    keep = 1 + len(log.ticks) + (log.end is not None)  # header, ticks (and a read end record)
    with path.open("rb") as fh:
        gz = fh.read(2) == b"\x1f\x8b"
    tmp = path.with_name(path.name + ".recovering")
    with _open_read(path) as src:
        raw = tmp.open("wb")
        out = io.TextIOWrapper(gzip.GzipFile(filename=path.name, mode="wb", compresslevel=1,
                                             fileobj=raw) if gz else raw, encoding="utf-8")
        for _ in range(keep):
            out.write(src.readline())
        if log.end is None:
            out.write(json.dumps({"kind": "end", "ticks": len(log.ticks),
                                  "reason": f"recovered: {log.error}"}, separators=(",", ":"))
                      + "\n")
        out.flush()
        if gz:
            out.close()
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
