"""Live V2I feed: SPaT, BSMs and loop detector events as JSON datagrams over UDP, the way an
on-board V2X unit or a roadside gateway would forward them to the stack.

One datagram is one ``V2IFrame`` in the tick log's JSON form (docs/wire-format.md, "V2I feed").
The feed is polled once per tick without blocking; every frame received since the last tick is
merged into one (latest SPaT per intersection, all BSMs and detector events). Times are restamped
to the receiving tick's clock (the sender's clock is not the car's): ``time_to_change_s`` keeps
its meaning. The tick never raises on what arrives.

Untrusted input (docs/server.md, "Hardening"; the threat model: anyone on the network can send
any datagram from any source address, but has no key):

* **senders**: only datagrams from an allow-list of source networks are read (``allow``; default
  loopback only, ``127.0.0.0/8`` and ``::1``; ``ECOHEAT_V2I_ALLOW`` = comma-separated CIDRs when
  no list is passed). The feed binds 127.0.0.1 unless told otherwise;
* **authentication and freshness** (with a shared ``key``, or ``ECOHEAT_V2I_KEY``): a datagram is
  ``v2i1 SENDER SEQ SENT_S`` + ``b"\\n"`` + ``<json>`` + ``b"\\n"`` + the 64 hex digits of
  HMAC-SHA256(key, everything before the last newline) (``V2ISender`` makes them). The HMAC is
  checked first (a datagram that fails costs one HMAC); then, per sender, the sequence must be
  newer than the newest accepted one (else ``replay``) and the send time, on the sender's clock,
  not more than ``window_s`` (default 2 s) behind the sender's newest: the newest send time
  accepted, or the sender's clock now as estimated from the smallest apparent delay seen (else
  ``stale``). Without a key there is no authentication and no freshness check (anyone can
  forge a sender, a sequence or a time); the datagram is the plain ``<json>``;
* **schema**: the JSON must decode to a ``V2IFrame`` (no unknown or missing field, in the frame
  and in every SPaT, plan, BSM and detector event; right types; ``NaN``/``Infinity`` literals
  refused), then every value is checked: finite numbers, positions within +-``MAX_POSITION_M``,
  speeds 0..``MAX_SPEED_MPS``, ``time_to_change_s`` in 0..``MAX_TIME_TO_CHANGE_S``, a plan with
  0 < cycle <= ``MAX_CYCLE_S``, green and yellow >= 0, green + yellow <= cycle,
  ``time_to_change_s`` <= cycle; ids 1..64 characters. One bad value drops the whole datagram;
* **work per tick**: the socket is read dry every tick, for at most ``max_poll_s`` (default
  ``MAX_POLL_S``); of what is read, at most ``MAX_DATAGRAMS_PER_POLL`` datagrams and
  ``MAX_BYTES_PER_POLL`` bytes are parsed, counting with a key only the authenticated fresh
  ones (junk without the key cannot use the budget up), at most ``MAX_BSMS_PER_POLL`` BSMs and
  ``MAX_DETECTORS_PER_POLL`` detector events decoded (the rest of a datagram's list is cut
  before decoding), at most ``MAX_INTERSECTIONS`` intersections and ``MAX_SENDERS`` senders
  held. The receive buffer asks for ``RCVBUF_BYTES`` (the kernel caps it at
  ``net.core.rmem_max`` unless the process may force it); what the kernel drops when it is
  full is counted (``SO_RXQ_OVFL``, Linux).

Every drop is counted by reason in ``stats()["rejected"]`` (shown by ``/api/status``):
``sender`` (not allowed), ``auth`` (HMAC missing or wrong), ``replay`` (a sequence seen or
older), ``stale`` (sent more than the window before the sender's newest), ``kernel`` (dropped by
the kernel: the receive buffer was full), ``too_large``, ``not_json``, ``schema`` (fields or
types; a signed datagram's header), ``value`` (a value out of range or inconsistent),
``over_budget`` (datagrams beyond the per-tick budget),
``bsm_over_budget`` and ``detector_over_budget`` (items cut), ``intersection_over_budget`` (a
new intersection beyond the cap), ``sender_over_budget`` (a new sender beyond the cap),
``internal`` (a bug: never raised into the tick).
"""

from __future__ import annotations

import dataclasses
import hmac
import ipaddress
import json
import logging
import math
import os
import re
import socket
import sys
import time
from collections.abc import Callable, Iterable

from ecoheat_core.checks import finite
from ecoheat_core.loop.ticklog import TickLogError, from_jsonable, to_jsonable
from ecoheat_core.types import Bsm, DetectorEvent, SignalPlan, Spat, V2IFrame

MAX_DATAGRAM_BYTES = 64 * 1024
MAX_DATAGRAMS_PER_POLL = 64  # a roadside unit sends a few per 100 ms tick
MAX_BYTES_PER_POLL = 256 * 1024  # JSON parsed per tick (~1-2 ms)
MAX_POLL_S = 0.020  # reading the socket dry: at most this per tick (8-20 us a junk datagram)
RCVBUF_BYTES = 4 * 1024 * 1024  # asked for; Linux doubles it, capped at net.core.rmem_max
MAX_BSMS_PER_POLL = 256
MAX_DETECTORS_PER_POLL = 256
MAX_SPAT_PER_FRAME = 64
MAX_INTERSECTIONS = 64
MAX_SENDERS = 256
MAX_POSITION_M = 1.0e6
MAX_SPEED_MPS = 90.0
MAX_TIME_TO_CHANGE_S = 3600.0
MAX_CYCLE_S = 600.0
MAX_ID_CHARS = 64
MAX_LANE = 16
MAX_COUNT = 1_000_000
WINDOW_S = 2.0  # a signed datagram sent more than this before its sender's newest: stale
CLOCK_DRIFT = 1e-3  # how fast a sender's clock offset estimate may grow (s/s): slow clocks
MAX_SEQ = 2**63 - 1
DEFAULT_ALLOW = ("127.0.0.0/8", "::1/128")
ALLOW_ENV = "ECOHEAT_V2I_ALLOW"
KEY_ENV = "ECOHEAT_V2I_KEY"
REASONS = ("sender", "auth", "replay", "stale", "kernel", "too_large", "not_json", "schema",
           "value", "over_budget", "bsm_over_budget", "detector_over_budget",
           "intersection_over_budget", "sender_over_budget", "internal")
MAGIC = b"v2i1"  # the signed datagram's header: format version 1
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux; Python's socket does not export it
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux, with CAP_NET_ADMIN
_HMAC_HEX = 64
_SENDER_ID = re.compile(rb"[A-Za-z0-9._:-]{1,64}")
_SEQ = re.compile(rb"[0-9]{1,19}")
_ANC_BYTES = socket.CMSG_SPACE(4)
log = logging.getLogger(__name__)


class V2IFeedError(RuntimeError):
    """The feed's socket cannot be opened, or its options are wrong (the message says why)."""


class _Rejected(ValueError):
    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(detail)


def parse_addr(addr: str) -> tuple[str, int]:
    host, _, port = addr.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise V2IFeedError(f"V2I feed address {addr!r}: expected HOST:PORT") from None
    if not 0 <= p < 65536:
        raise V2IFeedError(f"V2I feed address {addr!r}: port out of range")
    return host or "127.0.0.1", p


def parse_allow(allow: Iterable[str] | str | None) -> tuple:
    """CIDRs (or single addresses) -> networks; ``None``: ``ECOHEAT_V2I_ALLOW`` or loopback."""
    if allow is None:
        allow = os.environ.get(ALLOW_ENV) or DEFAULT_ALLOW
    if isinstance(allow, str):
        allow = [a for a in allow.replace(" ", ",").split(",") if a]
    nets = []
    for a in allow:
        try:
            nets.append(ipaddress.ip_network(str(a), strict=False))
        except ValueError:
            raise V2IFeedError(f"V2I allow-list: {a!r} is not an address or CIDR") from None
    return tuple(nets)


# ------------------------------------------------------------------------- value checks
def _number_in(x: float, where: str, lo: float = -math.inf, hi: float = math.inf) -> None:
    if not (finite(x) and lo <= x <= hi):
        raise _Rejected("value", f"{where} = {x!r}: not a finite number in [{lo:g}, {hi:g}]")


def _ident(s: str, where: str) -> None:
    if not (0 < len(s) <= MAX_ID_CHARS):
        raise _Rejected("value", f"{where}: an id of 1..{MAX_ID_CHARS} characters expected")


def check_spat(s: Spat, where: str = "spat") -> None:
    _number_in(s.t_s, f"{where}.t_s")
    _ident(s.intersection_id, f"{where}.intersection_id")
    _number_in(s.position_m, f"{where}.position_m", -MAX_POSITION_M, MAX_POSITION_M)
    _number_in(s.time_to_change_s, f"{where}.time_to_change_s", 0.0, MAX_TIME_TO_CHANGE_S)
    p = s.plan
    if p is not None:
        _number_in(p.cycle_s, f"{where}.plan.cycle_s", 0.0, MAX_CYCLE_S)
        if p.cycle_s <= 0.0:
            raise _Rejected("value", f"{where}.plan.cycle_s = {p.cycle_s!r}: must be > 0")
        _number_in(p.green_s, f"{where}.plan.green_s", 0.0, MAX_CYCLE_S)
        _number_in(p.yellow_s, f"{where}.plan.yellow_s", 0.0, MAX_CYCLE_S)
        _number_in(p.offset_s, f"{where}.plan.offset_s", -1e9, 1e9)
        if p.green_s + p.yellow_s > p.cycle_s:
            raise _Rejected("value", f"{where}.plan: green + yellow ({p.green_s + p.yellow_s:g} s)"
                                     f" longer than the cycle ({p.cycle_s:g} s)")
        if s.time_to_change_s > p.cycle_s:
            raise _Rejected("value", f"{where}.time_to_change_s = {s.time_to_change_s:g} s: "
                                     f"longer than the plan's cycle ({p.cycle_s:g} s)")


def check_bsm(b: Bsm, where: str = "bsm") -> None:
    _number_in(b.t_s, f"{where}.t_s")
    _ident(b.vehicle_id, f"{where}.vehicle_id")
    _number_in(b.position_m, f"{where}.position_m", -MAX_POSITION_M, MAX_POSITION_M)
    _number_in(b.speed_mps, f"{where}.speed_mps", 0.0, MAX_SPEED_MPS)
    if not 0 <= b.lane <= MAX_LANE:
        raise _Rejected("value", f"{where}.lane = {b.lane}: not in 0..{MAX_LANE}")


def check_detector(d: DetectorEvent, where: str = "detector") -> None:
    _number_in(d.t_s, f"{where}.t_s")
    _ident(d.detector_id, f"{where}.detector_id")
    _ident(d.intersection_id, f"{where}.intersection_id")
    _number_in(d.position_m, f"{where}.position_m", -MAX_POSITION_M, MAX_POSITION_M)
    if not 0 <= d.count <= MAX_COUNT:
        raise _Rejected("value", f"{where}.count = {d.count}: not in 0..{MAX_COUNT}")


def check_frame(f: V2IFrame) -> None:
    """Every value of a decoded frame in range and consistent (raises ``_Rejected``)."""
    _number_in(f.t_s, "t_s")
    if len(f.spat) > MAX_SPAT_PER_FRAME:
        raise _Rejected("value", f"{len(f.spat)} SPaT records, more than {MAX_SPAT_PER_FRAME}")
    for i, s in enumerate(f.spat):
        check_spat(s, f"spat[{i}]")
    for i, b in enumerate(f.bsms):
        check_bsm(b, f"bsms[{i}]")
    for i, d in enumerate(f.detectors):
        check_detector(d, f"detectors[{i}]")


_FIELDS = {cls: tuple(f.name for f in dataclasses.fields(cls))
           for cls in (V2IFrame, Spat, SignalPlan, Bsm, DetectorEvent)}
_ITEMS = (("spat", Spat), ("bsms", Bsm), ("detectors", DetectorEvent))


def _require(obj, cls: type, where: str) -> None:
    if isinstance(obj, dict):  # anything else: the strict decoding says what is wrong
        for name in _FIELDS[cls]:
            if name not in obj:
                raise _Rejected("schema", f"{where}: missing field {name!r} (the feed requires "
                                          f"every field)")


def require_every_field(obj: dict) -> None:
    """The wire's schema is stricter than the tick log's reader (which fills defaults for old
    logs): every field of the frame and of each SPaT, plan, BSM and detector event present."""
    _require(obj, V2IFrame, "V2IFrame")
    for key, cls in _ITEMS:
        items = obj.get(key)
        for i, item in enumerate(items if isinstance(items, list) else ()):
            _require(item, cls, f"V2IFrame.{key}[{i}]")
            if cls is Spat and isinstance(item, dict) and item.get("plan") is not None:
                _require(item["plan"], SignalPlan, f"V2IFrame.spat[{i}].plan")


def _no_constants(name: str):
    raise _Rejected("value", f"{name} is not a number (non-finite values are refused)")


def frame_json(frame: V2IFrame) -> bytes:
    """``frame`` in the tick log's JSON form: an unsigned feed's datagram, a signed one's body."""
    return json.dumps(to_jsonable(frame), separators=(",", ":")).encode()


def _mac(key: bytes, body: bytes) -> bytes:
    return hmac.digest(key, body, "sha256").hex().encode()


def _check_sender(sender: str) -> None:
    if not _SENDER_ID.fullmatch(sender.encode()):
        raise V2IFeedError(f"V2I sender id {sender!r}: 1..64 of A-Z a-z 0-9 . _ : -")


def sign(payload: bytes, key: bytes | str, *, sender: str, seq: int, sent_s: float) -> bytes:
    """One signed datagram: the header ``v2i1 SENDER SEQ SENT_S``, a newline, the JSON
    ``payload``, a newline, the 64 hex digits of HMAC-SHA256(``key``, header + newline +
    payload). ``sent_s`` is written as Python's shortest round-trip ``repr`` of the float."""
    key = key.encode() if isinstance(key, str) else key
    _check_sender(sender)
    if not (isinstance(seq, int) and 0 <= seq <= MAX_SEQ) or not math.isfinite(sent_s):
        raise V2IFeedError(f"V2I sequence {seq!r} (0..2^63-1) or send time {sent_s!r} (finite)")
    body = b"%s %s %d %r\n" % (MAGIC, sender.encode(), seq, float(sent_s)) + payload
    return body + b"\n" + _mac(key, body)


class V2ISender:
    """What a roadside unit runs to feed ``UdpV2IFeed``: each frame signed (with a ``key``) with
    this sender's id, the next sequence number and the send time on ``clock`` (default the wall
    clock, ``time.time``), sent as one UDP datagram to ``addr``. The sequence starts at the
    microseconds since the epoch, so a restarted sender goes on above its last run's numbers
    (as long as it sends fewer than 10^6 a second and its clock does not step back). Without a
    key the datagram is the plain JSON of an unsigned feed."""

    def __init__(self, addr: str | tuple[str, int], key: bytes | str | None = None, *,
                 sender: str = "rsu-1", clock: Callable[[], float] = time.time,
                 first_seq: int | None = None) -> None:
        self.addr = parse_addr(addr) if isinstance(addr, str) else (addr[0], int(addr[1]))
        self.key = key.encode() if isinstance(key, str) else key
        self.sender = sender
        self.clock = clock
        self.seq = (time.time_ns() // 1000 if first_seq is None else int(first_seq)) - 1
        _check_sender(sender)
        self.sock = socket.socket(socket.AF_INET6 if ":" in self.addr[0] else socket.AF_INET,
                                  socket.SOCK_DGRAM)

    def encode(self, frame: V2IFrame | bytes, *, seq: int | None = None,
               sent_s: float | None = None) -> bytes:
        """The datagram of ``frame`` (or of a JSON payload); ``seq`` / ``sent_s`` override the
        next sequence and the clock (a test's replay, a late or out-of-order datagram)."""
        payload = frame if isinstance(frame, bytes) else frame_json(frame)
        if self.key is None:
            return payload
        if seq is None:
            self.seq += 1
            seq = self.seq
        return sign(payload, self.key, sender=self.sender, seq=seq,
                    sent_s=self.clock() if sent_s is None else sent_s)

    def send(self, frame: V2IFrame | bytes, **kw) -> bytes:
        """Encode ``frame`` (``encode``'s options) and send it; returns the datagram sent."""
        data = self.encode(frame, **kw)
        self.sock.sendto(data, self.addr)
        return data

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "V2ISender":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclasses.dataclass(slots=True)
class _Header:
    sender: str
    seq: int
    sent_s: float


@dataclasses.dataclass(slots=True)
class _SenderState:
    seq: int  # the newest sequence accepted
    sent_s: float  # the newest send time accepted (sender's clock)
    offset_s: float  # receiver's clock - sender's clock, the smallest seen (as of at_s)
    at_s: float  # receiver's clock when offset_s was set


def _header(body: bytes) -> tuple[_Header, bytes]:
    line, sep, payload = body.partition(b"\n")
    parts = line.split(b" ")
    if not sep or len(parts) != 4 or parts[0] != MAGIC:
        raise _Rejected("schema", f"signed datagram: no '{MAGIC.decode()} SENDER SEQ SENT_S' "
                                  f"header line")
    _, sid, seq, sent = parts
    try:
        sent_s = float(sent)
    except ValueError:
        sent_s = math.nan
    if not (_SENDER_ID.fullmatch(sid) and _SEQ.fullmatch(seq) and int(seq) <= MAX_SEQ
            and math.isfinite(sent_s)):
        raise _Rejected("schema", "signed datagram: header's sender (1..64 of A-Z a-z 0-9 . _ "
                                  ": -), sequence (0..2^63-1) or send time (finite) malformed")
    return _Header(sid.decode(), int(seq), sent_s), payload


# ------------------------------------------------------------------------- the feed
class UdpV2IFeed:
    def __init__(self, addr: str = "127.0.0.1:47900", *, allow: Iterable[str] | str | None = None,
                 key: bytes | str | None = None, window_s: float | None = None,
                 max_datagrams: int = MAX_DATAGRAMS_PER_POLL,
                 max_bytes: int = MAX_BYTES_PER_POLL, max_bsms: int = MAX_BSMS_PER_POLL,
                 max_detectors: int = MAX_DETECTORS_PER_POLL, max_poll_s: float = MAX_POLL_S,
                 rcvbuf: int = RCVBUF_BYTES, clock: Callable[[], float] = time.monotonic) -> None:
        host, port = parse_addr(addr)
        self.allow = parse_allow(allow)
        if key is None:
            key = os.environ.get(KEY_ENV) or None
        self.key = key.encode() if isinstance(key, str) else key
        self.window_s = WINDOW_S if window_s is None else float(window_s)
        if not (math.isfinite(self.window_s) and self.window_s > 0):
            raise V2IFeedError(f"V2I freshness window {window_s!r}: a positive number of seconds")
        self.max_datagrams = int(max_datagrams)
        self.max_bytes = int(max_bytes)
        self.max_bsms = int(max_bsms)
        self.max_detectors = int(max_detectors)
        self.max_poll_s = float(max_poll_s)
        self.clock = clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise V2IFeedError(f"V2I feed: cannot listen on {host}:{port}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.rcvbuf_bytes = self._size_buffer(int(rcvbuf))
        try:  # every datagram then carries the kernel's count of drops (Linux)
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            self.counts_kernel_drops = sys.platform.startswith("linux")
        except OSError:
            self.counts_kernel_drops = False
        self.addr = self.sock.getsockname()
        self.received = 0
        self.polls_cut = 0  # polls that reached the time bound before the socket was dry
        self.dropped = 0  # datagrams dropped, all reasons (items cut are in rejected only)
        self.rejected: dict[str, int] = dict.fromkeys(REASONS, 0)
        self.last_error = ""
        self._spat: dict[str, Spat] = {}
        self._senders: dict[str, _SenderState] = {}
        self._allowed_cache: dict[str, bool] = {}
        self._kernel_drops = 0  # the kernel's count, as last reported

    def _size_buffer(self, want: int) -> int:
        """The receive buffer: forced when the process may (CAP_NET_ADMIN), else asked for
        (capped at net.core.rmem_max); returns what the kernel gives (Linux: twice the ask)."""
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, want)
                break
            except OSError:
                continue
        got = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        if got < want:  # a flood then fills it between two ticks: signed datagrams lost with it
            log.warning("V2I feed: receive buffer %d bytes, %d asked (capped by "
                        "net.core.rmem_max; raise it: sysctl -w net.core.rmem_max=%d)",
                        got, want, want)
        return got

    # -- one datagram
    def _sender_allowed(self, host: str) -> bool:
        ok = self._allowed_cache.get(host)
        if ok is None:
            try:
                ip = ipaddress.ip_address(host)
            except ValueError:
                ok = False
            else:
                ok = any(ip.version == n.version and ip in n for n in self.allow)
            if len(self._allowed_cache) < 4096:
                self._allowed_cache[host] = ok
        return ok

    def _reject(self, reason: str, detail: str, *, datagram: bool = True, n: int = 1) -> None:
        self.rejected[reason] += n
        if datagram:
            self.dropped += n
        self.last_error = f"{reason}: {detail}"

    def _kernel_count(self, ancdata) -> None:
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= 4:
                count = int.from_bytes(data[:4], sys.byteorder)
                new = (count - self._kernel_drops) % (1 << 32)
                if new and new < (1 << 31):  # the counter only grows (modulo 2^32)
                    self._kernel_drops = count
                    self._reject("kernel", f"{new} datagrams dropped by the kernel (receive "
                                           f"buffer of {self.rcvbuf_bytes} bytes full)", n=new)

    def _authenticate(self, data: bytes) -> tuple[_Header | None, bytes]:
        """The header and the JSON of a datagram; the HMAC first (``key`` mode)."""
        if len(data) > MAX_DATAGRAM_BYTES:
            raise _Rejected("too_large", f"datagram of {len(data)} bytes > {MAX_DATAGRAM_BYTES}")
        if self.key is None:
            return None, data
        body, sep, mac = data.rpartition(b"\n")
        if not sep or len(mac) != _HMAC_HEX or not hmac.compare_digest(mac, _mac(self.key, body)):
            raise _Rejected("auth", "missing or wrong HMAC")
        return _header(body)

    def _check_fresh(self, h: _Header, now: float) -> None:
        st = self._senders.get(h.sender)
        if st is None:
            if len(self._senders) >= MAX_SENDERS:
                raise _Rejected("sender_over_budget", f"more than {MAX_SENDERS} senders")
            return
        if h.seq <= st.seq:
            raise _Rejected("replay", f"sender {h.sender}: sequence {h.seq} not after {st.seq}")
        offset = st.offset_s + CLOCK_DRIFT * (now - st.at_s)
        newest = max(st.sent_s, now - offset)  # the sender's clock now, at the least
        if h.sent_s < newest - self.window_s:
            raise _Rejected("stale", f"sender {h.sender}: sent {newest - h.sent_s:.3f} s before "
                                     f"its newest (window {self.window_s:g} s)")

    def _remember(self, h: _Header, now: float) -> None:
        st = self._senders.get(h.sender)
        seen = now - h.sent_s
        if st is None:
            self._senders[h.sender] = _SenderState(h.seq, h.sent_s, seen, now)
            return
        st.offset_s = min(st.offset_s + CLOCK_DRIFT * (now - st.at_s), seen)
        st.at_s = now
        st.seq = h.seq
        st.sent_s = max(st.sent_s, h.sent_s)

    def _decode(self, data: bytes, budget: dict) -> V2IFrame:
        try:
            obj = json.loads(data.decode("utf-8"), parse_constant=_no_constants)
        except _Rejected:
            raise
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise _Rejected("not_json", f"{type(exc).__name__}: {exc}") from None
        if not isinstance(obj, dict):
            raise _Rejected("schema", "V2IFrame: expected an object")
        require_every_field(obj)
        for key, cap in (("bsms", "bsms"), ("detectors", "detectors")):
            items = obj.get(key)
            if isinstance(items, list) and len(items) > budget[cap]:  # cut before decoding
                cut = len(items) - budget[cap]
                self._reject(f"{key[:-1] if key == 'bsms' else 'detector'}_over_budget",
                             f"{cut} {key} beyond {getattr(self, 'max_' + key)} per tick",
                             datagram=False, n=cut)
                obj[key] = items[: budget[cap]]
        try:
            frame = from_jsonable(V2IFrame, obj, "V2IFrame")
        except (TickLogError, TypeError) as exc:
            raise _Rejected("schema", str(exc)) from None
        check_frame(frame)
        return frame

    def _admit(self, data: bytes, used: list[int], budget: dict, now: float) -> V2IFrame:
        """One datagram from an allowed sender through every check, in order of cost: size,
        HMAC, header, freshness, then the budget (``used``: datagrams and bytes so far), then
        the JSON, its schema and values."""
        header, payload = self._authenticate(data)
        if header is not None:
            self._check_fresh(header, now)
        if used[0] >= self.max_datagrams or used[1] >= self.max_bytes:
            raise _Rejected("over_budget", f"more than {self.max_datagrams} datagrams or "
                                           f"{self.max_bytes} bytes in one tick")
        used[0] += 1
        used[1] += len(payload)
        if header is not None:
            self._remember(header, now)  # its sequence is spent, whatever the JSON holds
        frame = self._decode(payload, budget)
        new_ids = {s.intersection_id for s in frame.spat} - self._spat.keys()
        if len(self._spat) + len(new_ids) > MAX_INTERSECTIONS:
            raise _Rejected("intersection_over_budget", f"more than {MAX_INTERSECTIONS} "
                                                        f"intersections")
        return frame

    # -- the tick's poll
    def poll(self, t_s: float) -> V2IFrame | None:
        """The V2I news since the last poll, stamped ``t_s``; ``None`` when nothing arrived.
        Never raises; bounded work (module doc)."""
        bsms: list[Bsm] = []
        dets: list[DetectorEvent] = []
        got = False
        used = [0, 0]  # datagrams, bytes parsed
        budget = {"bsms": self.max_bsms, "detectors": self.max_detectors}
        now = self.clock()
        deadline = time.perf_counter() + self.max_poll_s
        while True:
            if time.perf_counter() >= deadline:
                self.polls_cut += 1
                break
            try:
                data, anc, _, src = self.sock.recvmsg(MAX_DATAGRAM_BYTES + 1, _ANC_BYTES)
            except BlockingIOError:
                break
            except OSError as exc:
                self.last_error = str(exc)
                break
            if anc:
                self._kernel_count(anc)
            if not self._sender_allowed(src[0]):
                self._reject("sender", f"datagram from {src[0]} (not in the allow-list)")
                continue  # not parsed: costs no budget but the recv
            try:
                frame = self._admit(data, used, budget, now)
            except _Rejected as exc:
                self._reject(exc.reason, str(exc))
                continue
            except Exception as exc:  # a bug here must not stop the car's tick
                self._reject("internal", f"{type(exc).__name__}: {exc}")
                continue
            self.received += 1
            got = True
            for s in frame.spat:
                self._spat[s.intersection_id] = dataclasses.replace(s, t_s=t_s)
            bsms += [dataclasses.replace(b, t_s=t_s) for b in frame.bsms]
            dets += [dataclasses.replace(d, t_s=t_s) for d in frame.detectors]
            budget["bsms"] -= len(frame.bsms)
            budget["detectors"] -= len(frame.detectors)
        if not got:
            return None
        return V2IFrame(t_s=t_s, spat=tuple(self._spat.values()), bsms=tuple(bsms),
                        detectors=tuple(dets))

    def stats(self) -> dict:
        return {"received": self.received, "dropped": self.dropped,
                "rejected": dict(self.rejected), "last_error": self.last_error,
                "allow": [str(n) for n in self.allow], "authenticated": self.key is not None,
                "window_s": self.window_s, "senders": len(self._senders),
                "rcvbuf_bytes": self.rcvbuf_bytes, "polls_cut": self.polls_cut,
                "counts_kernel_drops": self.counts_kernel_drops}

    def close(self) -> None:
        self.sock.close()
