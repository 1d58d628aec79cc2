"""Frames <-> boundary records. Pure: time comes in as data (the frame's timestamp or a
``t_s`` argument); nothing here reads a clock or opens a bus.

Stack side: ``VehicleStateDecoder`` (frames -> ``VehicleState``) and ``encode_hvac_command``.
Car side (simulated car, or a gateway): ``VehicleStateEncoder`` / ``encode_vehicle_state`` and
``HvacCommandDecoder`` / ``decode_hvac_command``.

Every received frame goes through the same checks, in this order; the first failure names the
reason it is dropped (see ``DROP_REASONS``): not a data frame, unknown ID (ignored, counted
apart), DLC, checksum, counter, range (a value outside its signal's range, or an enumerated
signal's code missing from its value table).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache

import can
import cantools

from ecoheat_core.heating import registry as heating_registry
from ecoheat_core.types import HvacCommand, VehicleState
from ecoheat_core.units import kph_to_mps, mps_to_kph

from .dbc import CHECKSUM_BYTE, COUNTER_MODULO, frame_checksum, frame_specs, load_dbc

# Frames may skip at most this many counter steps (MAX_COUNTER_DELTA - 1 lost frames) and still
# count as in sequence; a repeat (delta 0) or a bigger jump is dropped (then resynchronised).
MAX_COUNTER_DELTA = 3

# Drop reasons in check order. "unknown_id" is not a drop: such frames are ignored and counted.
DROP_REASONS = ("not_data", "dlc", "checksum", "counter", "range")
OK = "ok"
UNKNOWN_ID = "unknown_id"

_TIME_EPS_S = 1e-9  # float slack on tick times (0.1 k is not exact in binary)
_PCT_PER_FRACTION = 100.0  # SOC is a percentage on the bus and a 0..1 fraction in the core


def _ident(x: float) -> float:
    return float(x)


@dataclass(frozen=True, slots=True)
class SignalMap:
    """One VehicleState field: where it lives on the bus and how to convert (bus -> SI, SI -> bus)."""

    message: str
    signal: str
    to_si: Callable[[float], float] = _ident
    to_bus: Callable[[float], float] = _ident


# The one table of bus signals behind VehicleState (field name -> frame signal).
STATE_SIGNALS: dict[str, SignalMap] = {
    "speed_mps": SignalMap("EH_Powertrain", "VehicleSpeed", kph_to_mps, mps_to_kph),
    "engine_speed_rpm": SignalMap("EH_Powertrain", "EngineSpeed"),
    "engine_on": SignalMap("EH_Powertrain", "EngineRunning", bool, lambda b: 1.0 if b else 0.0),
    "maf_gps": SignalMap("EH_Powertrain", "MassAirFlow"),
    "lambda_ratio": SignalMap("EH_Energy", "Lambda"),
    "soc": SignalMap("EH_Energy", "Soc", lambda p: p / _PCT_PER_FRACTION, lambda f: f * _PCT_PER_FRACTION),
    "position_m": SignalMap("EH_Odometer", "TripDistance"),
    "coolant_c": SignalMap("EH_Thermal", "CoolantTemp"),
    "ambient_c": SignalMap("EH_Thermal", "AmbientTemp"),
    "t_ain_c": SignalMap("EH_Thermal", "VentTemp"),
    "cabin_c": SignalMap("EH_Cabin", "CabinTemp"),
    "tsp_c": SignalMap("EH_HvacStatus", "SetpointInForce"),
    "w_bl_pct": SignalMap("EH_HvacStatus", "BlowerInForce"),
}
# Informational signals that are not part of VehicleState (reported in DecodedState.extras).
EXTRA_SIGNALS: dict[str, SignalMap] = {
    "cabin_dash_c": SignalMap("EH_Cabin", "CabinTempDash"),
    "cabin_roof_c": SignalMap("EH_Cabin", "CabinTempRoof"),
    "hvac_override_active": SignalMap("EH_HvacStatus", "OverrideActive", bool, lambda b: 1.0 if b else 0.0),
    "hvac_watchdog_tripped": SignalMap("EH_HvacStatus", "WatchdogTripped", bool, lambda b: 1.0 if b else 0.0),
}
STATE_FRAMES: tuple[str, ...] = tuple(dict.fromkeys(m.message for m in STATE_SIGNALS.values()))
COMMAND_FRAME = "EH_HvacCommand"
# HeatingMode codes: heating_registry.STRATEGIES[name].can_code (load_dbc checks the DBC's VAL_
# table equals them, so a code that passes the frame checks always names a mode)


class CanEncodeError(ValueError):
    """A value cannot be put on the bus (NaN, or a command outside the frame's range)."""


class CanDecodeError(ValueError):
    """A frame was rejected; ``reason`` is one of DROP_REASONS or "unknown_id"."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@lru_cache(maxsize=1)
def default_db() -> cantools.database.can.Database:
    """The packaged DBC, loaded once."""
    return load_dbc()


# --------------------------------------------------------------------------------------------
# frame checking shared by both decoders


@dataclass(slots=True)
class DecoderStats:
    """Counts of every frame fed: ``fed == accepted + unknown_id + sum(dropped.values())``."""

    fed: int = 0
    accepted: int = 0
    unknown_id: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))
    accepted_by_frame: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "fed": self.fed,
            "accepted": self.accepted,
            "unknown_id": self.unknown_id,
            "dropped": dict(self.dropped),
            "accepted_by_frame": dict(self.accepted_by_frame),
        }


class _FrameChecker:
    """DLC / checksum / counter / range checks for a set of frames of one DBC."""

    def __init__(self, db, frame_names: Iterable[str], timeouts_s: Mapping[str, float],
                 max_counter_delta: int = MAX_COUNTER_DELTA):
        self._db = db
        self._frames: dict[int, tuple] = {}
        for name in frame_names:
            msg = db.get_message_by_name(name)
            limits = tuple(
                (s.name, s.minimum - 0.5 * abs(s.scale), s.maximum + 0.5 * abs(s.scale))
                for s in msg.signals
                if s.name not in ("Counter", "Checksum") and s.minimum is not None and s.maximum is not None
            )
            enums = tuple((s.name, frozenset(int(k) for k in s.choices)) for s in msg.signals if s.choices)
            self._frames[msg.frame_id] = (name, msg, msg.length, limits, enums, timeouts_s[name])
        self._max_delta = max_counter_delta
        self._last_counter: dict[int, int] = {}
        self._last_good_t: dict[int, float] = {}  # last frame with a good checksum (for resync)
        self.stats = DecoderStats()
        self.stats.accepted_by_frame = dict.fromkeys(frame_names, 0)

    def check(self, msg: can.Message, t_s: float) -> tuple[str, str | None, dict | None]:
        """(outcome, frame name, decoded physical values). Updates counters and stats."""
        st = self.stats
        st.fed += 1
        if msg.is_error_frame:
            st.dropped["not_data"] += 1
            return "not_data", None, None
        entry = None if msg.is_extended_id else self._frames.get(msg.arbitration_id)
        if entry is None:
            st.unknown_id += 1
            return UNKNOWN_ID, None, None
        name, cmsg, length, limits, enums, timeout_s = entry
        if msg.is_remote_frame:
            st.dropped["not_data"] += 1
            return "not_data", name, None
        data = msg.data
        if msg.dlc != length or len(data) != length:
            st.dropped["dlc"] += 1
            return "dlc", name, None
        fid = msg.arbitration_id
        if frame_checksum(fid, data) != data[CHECKSUM_BYTE]:
            st.dropped["checksum"] += 1
            return "checksum", name, None
        counter = (data[6] >> 4) & 0x0F  # Counter: bits 52..55 (COUNTER_START_BIT, checked by load_dbc)
        last = self._last_counter.get(fid)
        last_t = self._last_good_t.get(fid)
        self._last_counter[fid] = counter
        self._last_good_t[fid] = t_s
        if last is not None and last_t is not None and (t_s - last_t) <= timeout_s:
            delta = (counter - last) % COUNTER_MODULO
            if not 1 <= delta <= self._max_delta:
                st.dropped["counter"] += 1
                return "counter", name, None
        values = cmsg.decode(data, decode_choices=False, scaling=True)
        for sig, lo, hi in limits:
            v = values[sig]
            if not lo <= v <= hi:
                st.dropped["range"] += 1
                return "range", name, None
        for sig, codes in enums:
            if values[sig] not in codes:  # a code the value table does not name
                st.dropped["range"] += 1
                return "range", name, None
        st.accepted += 1
        st.accepted_by_frame[name] += 1
        return OK, name, values


def _timeouts(db, names: Iterable[str], overrides: Mapping[str, float] | None) -> dict[str, float]:
    specs = frame_specs(db)
    out = {n: specs[n].timeout_s for n in names}
    for k, v in (overrides or {}).items():
        if k not in out:
            raise KeyError(f"timeout override for unknown frame {k!r} (known: {sorted(out)})")
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"timeout for {k} must be > 0 s, got {v!r}")
        out[k] = float(v)
    return out


# --------------------------------------------------------------------------------------------
# stack side: frames -> VehicleState


@dataclass(frozen=True, kw_only=True, slots=True)
class DecodedState:
    """A VehicleState plus why it is invalid: ``stale`` lists the fields older than their
    timeout (or never received); ``corrupt`` the frames whose latest arrival failed a check
    (frame name -> drop reason); ``extras`` holds informational signals (see EXTRA_SIGNALS)."""

    state: VehicleState
    stale: tuple[str, ...]
    extras: dict
    reason: str = ""
    corrupt: dict = field(default_factory=dict)


class VehicleStateDecoder:
    """Consumes vehicle frames, keeps the latest value of each signal and its arrival time.

    ``feed(msg, t_s=None)`` with ``t_s`` the reception time in s (default ``msg.timestamp``);
    ``state(t_s)`` / ``snapshot(t_s)`` build the record at time ``t_s``: ``valid=False`` if any
    field is older than its frame's timeout (DBC ``EhTimeoutMs``, overridable per frame with
    ``timeouts_s={"EH_Thermal": 2.0}``), or if the latest arrival of a state frame failed a check
    (DLC, checksum, counter, range: the sender or the path is faulty now, so the values it sent
    before are not trusted either) until a good frame of it arrives. Silence is seen at the
    timeout; a corrupt frame at once. Never-received floats are NaN (and the state invalid).
    """

    def __init__(self, db=None, *, timeouts_s: Mapping[str, float] | None = None,
                 max_counter_delta: int = MAX_COUNTER_DELTA):
        self._db = db if db is not None else default_db()
        self.timeouts_s = _timeouts(self._db, STATE_FRAMES, timeouts_s)
        self._checker = _FrameChecker(self._db, STATE_FRAMES, self.timeouts_s, max_counter_delta)
        # frame name -> [(key, signal, to_si)] for state fields and extras
        self._routes: dict[str, list[tuple[str, str, Callable]]] = {n: [] for n in STATE_FRAMES}
        for key, m in (*STATE_SIGNALS.items(), *EXTRA_SIGNALS.items()):
            self._routes[m.message].append((key, m.signal, m.to_si))
        self._values: dict[str, float | bool] = {}
        self._frame_t: dict[str, float] = {}
        self._corrupt: dict[str, str] = {}  # frame -> reason its latest arrival was dropped

    @property
    def stats(self) -> DecoderStats:
        return self._checker.stats

    def feed(self, msg: can.Message, t_s: float | None = None) -> str:
        """Check and absorb one frame. Returns "ok", "unknown_id" or the drop reason. Never raises
        on frame content."""
        t = msg.timestamp if t_s is None else t_s
        outcome, name, values = self._checker.check(msg, t)
        if outcome == OK:
            for key, sig, to_si in self._routes[name]:
                self._values[key] = to_si(values[sig])
            self._frame_t[name] = t
            self._corrupt.pop(name, None)
        elif name is not None and outcome in DROP_REASONS and outcome != "not_data":
            self._corrupt[name] = outcome
        return outcome

    def feed_many(self, msgs: Iterable[can.Message]) -> int:
        """Feed frames with their own timestamps; returns how many were accepted."""
        n = 0
        for m in msgs:
            n += self.feed(m) == OK
        return n

    def stale_signals(self, t_s: float) -> tuple[str, ...]:
        """VehicleState fields older than their timeout at ``t_s`` (or never received)."""
        out = []
        for key, m in STATE_SIGNALS.items():
            ft = self._frame_t.get(m.message)
            if ft is None or t_s - ft > self.timeouts_s[m.message] + _TIME_EPS_S:
                out.append(key)
        return tuple(out)

    def snapshot(self, t_s: float) -> DecodedState:
        stale = self.stale_signals(t_s)
        corrupt = dict(self._corrupt)
        v = self._values
        nan = math.nan
        state = VehicleState(
            t_s=float(t_s),
            speed_mps=v.get("speed_mps", nan),
            engine_speed_rpm=v.get("engine_speed_rpm", nan),
            engine_on=bool(v.get("engine_on", False)),
            maf_gps=v.get("maf_gps", nan),
            lambda_ratio=v.get("lambda_ratio", nan),
            coolant_c=v.get("coolant_c", nan),
            cabin_c=v.get("cabin_c", nan),
            t_ain_c=v.get("t_ain_c", nan),
            ambient_c=v.get("ambient_c", nan),
            soc=v.get("soc", nan),
            tsp_c=v.get("tsp_c", nan),
            w_bl_pct=v.get("w_bl_pct", nan),
            position_m=v.get("position_m", nan),
            valid=not stale and not corrupt,
        )
        extras = {k: v[k] for k in EXTRA_SIGNALS if k in v}
        why = []
        if stale:
            why.append(f"stale CAN signals: {', '.join(stale)}")
        if corrupt:
            why.append("corrupt CAN frames: " + ", ".join(f"{n} ({r})" for n, r in sorted(corrupt.items())))
        return DecodedState(state=state, stale=stale, extras=extras, reason="; ".join(why),
                            corrupt=corrupt)

    def state(self, t_s: float) -> VehicleState:
        return self.snapshot(t_s).state


# --------------------------------------------------------------------------------------------
# car side: VehicleState -> frames


def _finish(cmsg, phys: dict, counter: int, t_s: float) -> can.Message:
    phys["Counter"] = counter % COUNTER_MODULO
    phys["Checksum"] = 0
    data = bytearray(cmsg.encode(phys, scaling=True, padding=False, strict=True))
    data[CHECKSUM_BYTE] = frame_checksum(cmsg.frame_id, data)
    return can.Message(arbitration_id=cmsg.frame_id, data=data, is_extended_id=False,
                       timestamp=float(t_s), dlc=len(data))


class VehicleStateEncoder:
    """Builds the car's frames from a VehicleState, keeping one rolling counter per frame.

    Values outside a signal's range are clipped to it (a sensor saturates; e.g. lambda during
    fuel cut); NaN raises ``CanEncodeError``. ``extras`` may carry EXTRA_SIGNALS keys (cabin
    thermocouples default to ``cabin_c``, flags to False)."""

    def __init__(self, db=None):
        self._db = db if db is not None else default_db()
        self._msgs = {n: self._db.get_message_by_name(n) for n in STATE_FRAMES}
        self._plan: dict[str, list[tuple[str, str, Callable, float, float]]] = {n: [] for n in STATE_FRAMES}
        for key, m in (*STATE_SIGNALS.items(), *EXTRA_SIGNALS.items()):
            sig = self._msgs[m.message].get_signal_by_name(m.signal)
            self._plan[m.message].append((key, m.signal, m.to_bus, float(sig.minimum), float(sig.maximum)))
        self.counters = dict.fromkeys(STATE_FRAMES, 0)

    def encode(self, state: VehicleState, *, frames: Iterable[str] | None = None,
               extras: Mapping[str, float | bool] | None = None) -> list[can.Message]:
        """Frames for ``state`` (all state frames unless ``frames`` names a subset), stamped
        ``state.t_s``. Each frame's counter advances by one."""
        src = {k: getattr(state, k) for k in STATE_SIGNALS}
        src.update(cabin_dash_c=state.cabin_c, cabin_roof_c=state.cabin_c,
                   hvac_override_active=False, hvac_watchdog_tripped=False)
        if extras:
            unknown = set(extras) - set(EXTRA_SIGNALS)
            if unknown:
                raise CanEncodeError(f"unknown extra signals {sorted(unknown)}")
            src.update(extras)
        out = []
        for name in (STATE_FRAMES if frames is None else frames):
            phys = {}
            for key, sig, to_bus, lo, hi in self._plan[name]:
                x = to_bus(src[key])
                if math.isnan(x):
                    raise CanEncodeError(f"{key} is NaN (frame {name})")
                phys[sig] = min(max(x, lo), hi)
            out.append(_finish(self._msgs[name], phys, self.counters[name], state.t_s))
            self.counters[name] = (self.counters[name] + 1) % COUNTER_MODULO
        return out


def encode_vehicle_state(state: VehicleState, counter: int = 0, *, db=None,
                         extras: Mapping[str, float | bool] | None = None) -> list[can.Message]:
    """All vehicle frames for ``state`` with the given rolling counter (0..15) in each."""
    enc = VehicleStateEncoder(db)
    enc.counters = dict.fromkeys(STATE_FRAMES, counter % COUNTER_MODULO)
    return enc.encode(state, extras=extras)


# --------------------------------------------------------------------------------------------
# HVAC command frame (stack -> car)


def encode_hvac_command(cmd: HvacCommand, counter: int, *, db=None, override: bool = True) -> can.Message:
    """The EH_HvacCommand frame for ``cmd`` (stamped ``cmd.t_s``). ``override=False`` sends a
    release request (the car returns to its own HVAC setting).

    Raises ``CanEncodeError`` if tsp_c/w_bl_pct are NaN or outside the frame range (15..32 C,
    0..100 %): a command the car cannot take must not be silently changed."""
    db = db if db is not None else default_db()
    cmsg = db.get_message_by_name(COMMAND_FRAME)
    for key, sig in (("tsp_c", "SetpointCmd"), ("w_bl_pct", "BlowerPwmCmd")):
        x = getattr(cmd, key)
        s = cmsg.get_signal_by_name(sig)
        if not (math.isfinite(x) and s.minimum <= x <= s.maximum):
            raise CanEncodeError(f"HvacCommand.{key}={x!r} outside {s.minimum}..{s.maximum} {s.unit}")
    strategy = heating_registry.STRATEGIES.get(cmd.mode)
    if strategy is None:
        raise CanEncodeError(f"unknown heating mode {cmd.mode!r}")
    mode = strategy.can_code
    phys = {
        "SetpointCmd": cmd.tsp_c,
        "BlowerPwmCmd": cmd.w_bl_pct,
        "OverrideRequest": 1 if override else 0,
        "HeatingMode": mode,
        "CommandValid": 1 if cmd.valid else 0,
    }
    return _finish(cmsg, phys, counter, cmd.t_s)


@dataclass(frozen=True, kw_only=True, slots=True)
class ReceivedCommand:
    """A command as the car received it: ``override=False`` is a release request."""

    command: HvacCommand
    override: bool
    counter: int


def _command_from_values(values: dict, t_s: float) -> ReceivedCommand:
    mode_raw = int(values["HeatingMode"])  # in the DBC's value table: the registry's (load_dbc)
    mode = next((s.name for s in heating_registry.STRATEGIES.values() if s.can_code == mode_raw), None)
    if mode is None:  # only with a database that did not come through load_dbc
        raise CanDecodeError("range", f"HeatingMode {mode_raw} is not in heating.registry")
    valid = bool(values["CommandValid"])
    cmd = HvacCommand(t_s=float(t_s), tsp_c=float(values["SetpointCmd"]), w_bl_pct=float(values["BlowerPwmCmd"]),
                      mode=mode, valid=valid, reason="" if valid else "stack on fallback")
    return ReceivedCommand(command=cmd, override=bool(values["OverrideRequest"]), counter=int(values["Counter"]))


def decode_hvac_command(msg: can.Message, *, db=None) -> ReceivedCommand:
    """Stateless decode of one EH_HvacCommand frame (no counter sequence check; use
    ``HvacCommandDecoder`` for that). Raises ``CanDecodeError`` with the reason."""
    db = db if db is not None else default_db()
    chk = _FrameChecker(db, (COMMAND_FRAME,), {COMMAND_FRAME: math.inf})
    outcome, _, values = chk.check(msg, msg.timestamp)
    if outcome != OK:
        raise CanDecodeError(outcome, f"frame 0x{msg.arbitration_id:X}")
    return _command_from_values(values, msg.timestamp)


class HvacCommandDecoder:
    """Car side: checks command frames (checksum, counter sequence, range) and keeps the latest."""

    def __init__(self, db=None, *, max_counter_delta: int = MAX_COUNTER_DELTA, timeout_s: float | None = None):
        self._db = db if db is not None else default_db()
        t_out = timeout_s if timeout_s is not None else frame_specs(self._db)[COMMAND_FRAME].timeout_s
        self._checker = _FrameChecker(self._db, (COMMAND_FRAME,), {COMMAND_FRAME: t_out}, max_counter_delta)
        self.latest: ReceivedCommand | None = None

    @property
    def stats(self) -> DecoderStats:
        return self._checker.stats

    def feed(self, msg: can.Message, t_s: float | None = None) -> str:
        """Returns "ok", "unknown_id" or the drop reason; never raises on frame content."""
        t = msg.timestamp if t_s is None else t_s
        outcome, _, values = self._checker.check(msg, t)
        if outcome == OK:
            self.latest = _command_from_values(values, t)
        return outcome
