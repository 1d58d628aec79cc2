"""Live V2I feed: SPaT, BSMs and loop detector events as JSON datagrams over UDP, the way an
on-board V2X unit or a roadside gateway would forward them to the stack.

One datagram is one ``V2IFrame`` in the tick log's JSON form (docs/wire-format.md, "V2I feed").
The feed is polled once per tick without blocking; every frame received since the last tick is
merged into one (latest SPaT per intersection, all BSMs and detector events). Times are restamped
to the receiving tick's clock (the sender's clock is not the car's): ``time_to_change_s`` keeps
its meaning. The tick never raises on what arrives.

Untrusted input (docs/server.md, "Hardening"):

* **senders**: only datagrams from an allow-list of source networks are read (``allow``; default
  loopback only, ``127.0.0.0/8`` and ``::1``; ``ECOHEAT_V2I_ALLOW`` = comma-separated CIDRs when
  no list is passed). The feed binds 127.0.0.1 unless told otherwise;
* **authentication** (optional): with a shared ``key`` (or ``ECOHEAT_V2I_KEY``) a datagram must
  be ``<json>`` + ``b"\\n"`` + the 64 hex digits of HMAC-SHA256(key, <json>);
* **schema**: the JSON must decode to a ``V2IFrame`` (no unknown or missing field, right types;
  ``NaN``/``Infinity`` literals refused), then every value is checked: finite numbers, positions
  within +-``MAX_POSITION_M``, speeds 0..``MAX_SPEED_MPS``, ``time_to_change_s`` in
  0..``MAX_TIME_TO_CHANGE_S``, a plan with 0 < cycle <= ``MAX_CYCLE_S``, green and yellow >= 0,
  green + yellow <= cycle, ``time_to_change_s`` <= cycle; ids 1..64 characters. One bad value
  drops the whole datagram;
* **work per tick**: at most ``MAX_DATAGRAMS_PER_POLL`` datagrams and ``MAX_BYTES_PER_POLL``
  bytes are parsed per tick, at most ``MAX_BSMS_PER_POLL`` BSMs and ``MAX_DETECTORS_PER_POLL``
  detector events decoded (the rest of a datagram's list is cut before decoding), at most
  ``MAX_INTERSECTIONS`` intersections held; beyond the datagram budget up to
  ``MAX_DISCARD_PER_POLL`` more are read and dropped unparsed (what remains waits in the
  socket, whose buffer the kernel bounds).

Every drop is counted by reason in ``stats()["rejected"]`` (shown by ``/api/status``):
``sender`` (not allowed), ``auth`` (HMAC missing or wrong), ``too_large``, ``not_json``,
``schema`` (fields or types), ``value`` (a value out of range or inconsistent),
``over_budget`` (datagrams beyond the per-tick budget), ``bsm_over_budget`` and
``detector_over_budget`` (items cut), ``intersection_over_budget`` (a new intersection beyond
the cap), ``internal`` (a bug: never raised into the tick).
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import ipaddress
import json
import math
import os
import socket
from collections.abc import Iterable

from ecoheat_core.checks import finite
from ecoheat_core.loop.ticklog import TickLogError, from_jsonable
from ecoheat_core.types import Bsm, DetectorEvent, Spat, V2IFrame

MAX_DATAGRAM_BYTES = 64 * 1024
MAX_DATAGRAMS_PER_POLL = 64  # a roadside unit sends a few per 100 ms tick
MAX_BYTES_PER_POLL = 256 * 1024  # JSON parsed per tick (~1-2 ms)
MAX_BSMS_PER_POLL = 256
MAX_DETECTORS_PER_POLL = 256
MAX_SPAT_PER_FRAME = 64
MAX_INTERSECTIONS = 64
MAX_DISCARD_PER_POLL = 1024  # read and dropped unparsed per tick beyond the budget (~2 us each)
MAX_POSITION_M = 1.0e6
MAX_SPEED_MPS = 90.0
MAX_TIME_TO_CHANGE_S = 3600.0
MAX_CYCLE_S = 600.0
MAX_ID_CHARS = 64
MAX_LANE = 16
MAX_COUNT = 1_000_000
DEFAULT_ALLOW = ("127.0.0.0/8", "::1/128")
ALLOW_ENV = "ECOHEAT_V2I_ALLOW"
KEY_ENV = "ECOHEAT_V2I_KEY"
REASONS = ("sender", "auth", "too_large", "not_json", "schema", "value", "over_budget",
           "bsm_over_budget", "detector_over_budget", "intersection_over_budget", "internal")
_HMAC_HEX = 64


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


def _no_constants(name: str):
    raise _Rejected("value", f"{name} is not a number (non-finite values are refused)")


def sign(payload: bytes, key: bytes) -> bytes:
    """A datagram for a feed with ``key``: the JSON, a newline, its HMAC-SHA256 in hex."""
    return payload + b"\n" + hmac.new(key, payload, hashlib.sha256).hexdigest().encode()


# ------------------------------------------------------------------------- the feed
class UdpV2IFeed:
    def __init__(self, addr: str = "127.0.0.1:47900", *, allow: Iterable[str] | str | None = None,
                 key: bytes | str | None = None,
                 max_datagrams: int = MAX_DATAGRAMS_PER_POLL,
                 max_bytes: int = MAX_BYTES_PER_POLL, max_bsms: int = MAX_BSMS_PER_POLL,
                 max_detectors: int = MAX_DETECTORS_PER_POLL) -> None:
        host, port = parse_addr(addr)
        self.allow = parse_allow(allow)
        if key is None:
            key = os.environ.get(KEY_ENV) or None
        self.key = key.encode() if isinstance(key, str) else key
        self.max_datagrams = int(max_datagrams)
        self.max_bytes = int(max_bytes)
        self.max_bsms = int(max_bsms)
        self.max_detectors = int(max_detectors)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise V2IFeedError(f"V2I feed: cannot listen on {host}:{port}: {exc.strerror}") from None
        self.sock.setblocking(False)
        self.addr = self.sock.getsockname()
        self.received = 0
        self.dropped = 0  # datagrams dropped, all reasons (items cut are in rejected only)
        self.rejected: dict[str, int] = dict.fromkeys(REASONS, 0)
        self.last_error = ""
        self._spat: dict[str, Spat] = {}
        self._allowed_cache: dict[str, bool] = {}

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

    def _decode(self, data: bytes, budget: dict) -> V2IFrame:
        if len(data) > MAX_DATAGRAM_BYTES:
            raise _Rejected("too_large", f"datagram of {len(data)} bytes > {MAX_DATAGRAM_BYTES}")
        if self.key is not None:
            body, sep, mac = data.rpartition(b"\n")
            good = hmac.new(self.key, body, hashlib.sha256).hexdigest().encode()
            if not sep or len(mac) != _HMAC_HEX or not hmac.compare_digest(mac, good):
                raise _Rejected("auth", "missing or wrong HMAC")
            data = body
        try:
            obj = json.loads(data.decode("utf-8"), parse_constant=_no_constants)
        except _Rejected:
            raise
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise _Rejected("not_json", f"{type(exc).__name__}: {exc}") from None
        if not isinstance(obj, dict):
            raise _Rejected("schema", "V2IFrame: expected an object")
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

    # -- the tick's poll
    def poll(self, t_s: float) -> V2IFrame | None:
        """The V2I news since the last poll, stamped ``t_s``; ``None`` when nothing arrived.
        Never raises; bounded work (module doc)."""
        bsms: list[Bsm] = []
        dets: list[DetectorEvent] = []
        got = False
        n_datagrams = n_bytes = n_recv = 0
        max_recv = self.max_datagrams + MAX_DISCARD_PER_POLL  # refused senders count here
        budget = {"bsms": self.max_bsms, "detectors": self.max_detectors}
        while n_datagrams < self.max_datagrams and n_bytes < self.max_bytes and n_recv < max_recv:
            try:
                data, src = self.sock.recvfrom(MAX_DATAGRAM_BYTES + 1)
            except BlockingIOError:
                break
            except OSError as exc:
                self.last_error = str(exc)
                break
            n_recv += 1
            if not self._sender_allowed(src[0]):
                self._reject("sender", f"datagram from {src[0]} (not in the allow-list)")
                continue  # not parsed: costs no budget but the recv
            n_datagrams += 1
            n_bytes += len(data)
            try:
                frame = self._decode(data, budget)
                new_ids = {s.intersection_id for s in frame.spat} - self._spat.keys()
                if len(self._spat) + len(new_ids) > MAX_INTERSECTIONS:
                    raise _Rejected("intersection_over_budget",
                                    f"more than {MAX_INTERSECTIONS} intersections")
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
        else:  # budget spent: drop (unparsed) what else is queued, up to a bound
            for _ in range(max_recv - n_recv):
                try:
                    self.sock.recv(MAX_DATAGRAM_BYTES + 1)
                except (BlockingIOError, OSError):
                    break
                self._reject("over_budget", f"more than {self.max_datagrams} datagrams or "
                                            f"{self.max_bytes} bytes in one tick")
        if not got:
            return None
        return V2IFrame(t_s=t_s, spat=tuple(self._spat.values()), bsms=tuple(bsms),
                        detectors=tuple(dets))

    def stats(self) -> dict:
        return {"received": self.received, "dropped": self.dropped,
                "rejected": dict(self.rejected), "last_error": self.last_error,
                "allow": [str(n) for n in self.allow], "authenticated": self.key is not None}

    def close(self) -> None:
        self.sock.close()
