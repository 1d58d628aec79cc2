"""The ecoheat vehicle-bus database (``ecoheat.dbc``) and its end-to-end protection.

Every frame carries a 4-bit rolling ``Counter`` and an 8-bit ``Checksum`` in byte 7:
CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final XOR 0xFF, no reflection) computed over
``[id & 0xFF, id >> 8, byte0, ..., byte6]``. Including the ID bytes (like an AUTOSAR E2E
"data ID") means a payload copied onto the wrong ID fails the check.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cantools

from ecoheat_core.heating.registry import STRATEGIES

DBC_RESOURCE = "ecoheat.dbc"
CHECKSUM_BYTE = 7  # byte index of the CRC; bytes 0..6 are covered
COUNTER_START_BIT = 52  # 4-bit rolling counter = high nibble of byte 6
COUNTER_MODULO = 16

# Messages and signals the stack depends on; a DBC lacking any of them is refused.
REQUIRED_SIGNALS: dict[str, tuple[str, ...]] = {
    "EH_Powertrain": ("VehicleSpeed", "EngineSpeed", "MassAirFlow", "EngineRunning"),
    "EH_Energy": ("Lambda", "Soc"),
    "EH_Odometer": ("TripDistance",),
    "EH_Thermal": ("CoolantTemp", "AmbientTemp", "VentTemp"),
    "EH_Cabin": ("CabinTemp",),
    "EH_HvacStatus": ("SetpointInForce", "BlowerInForce", "OverrideActive", "WatchdogTripped"),
    "EH_HvacCommand": ("SetpointCmd", "BlowerPwmCmd", "OverrideRequest", "HeatingMode", "CommandValid"),
}


class DbcMismatchError(ValueError):
    """The DBC does not describe the frames this code expects (names the first mismatch)."""


def value_tables() -> dict[tuple[str, str], dict[int, str]]:
    """Enumerated signals and the value table (code -> name) their DBC ``VAL_`` line must state:
    the vocabulary's registry is the source, the DBC has to agree with it."""
    return {("EH_HvacCommand", "HeatingMode"): {s.can_code: s.name for s in STRATEGIES.values()}}


def check_value_tables(db: cantools.database.can.Database, where: str = "DBC",
                       tables: dict[tuple[str, str], dict[int, str]] | None = None) -> None:
    """Raise ``DbcMismatchError`` unless every enumerated signal's codes fit it (its declared
    range) and its ``VAL_`` table equals the registry's (``tables``, default ``value_tables()``)."""
    for (msg_name, sig_name), want in (value_tables() if tables is None else tables).items():
        sig = db.get_message_by_name(msg_name).get_signal_by_name(sig_name)
        lo, hi = sig.minimum, sig.maximum
        for code, name in sorted(want.items()):
            if lo is None or hi is None or not lo <= code <= hi or code >= 1 << sig.length:
                raise DbcMismatchError(f"{where}: code {code} ({name!r}) does not fit {msg_name}.{sig_name} "
                                       f"(range {lo}..{hi}, {sig.length} bits): widen the signal")
        got = {int(k): str(v) for k, v in (sig.choices or {}).items()}
        if got != want:
            diff = "; ".join(
                f"{c}: DBC {got.get(c)!r}, registry {want.get(c)!r}"
                for c in sorted(set(got) | set(want)) if got.get(c) != want.get(c))
            raise DbcMismatchError(f"{where}: VAL_ table of {msg_name}.{sig_name} differs from the "
                                   f"registry ({diff})")


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850 of ``data`` (init 0xFF, xorout 0xFF). Check value of b"123456789" is 0x4B."""
    table = _CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ 0xFF


def frame_checksum(arbitration_id: int, data: bytes | bytearray) -> int:
    """Checksum byte for a frame: CRC over the two ID bytes and payload bytes 0..6."""
    table = _CRC8_TABLE
    crc = table[0xFF ^ (arbitration_id & 0xFF)]
    crc = table[crc ^ ((arbitration_id >> 8) & 0xFF)]
    for b in data[:CHECKSUM_BYTE]:
        crc = table[crc ^ b]
    return crc ^ 0xFF


@dataclass(frozen=True, kw_only=True, slots=True)
class FrameSpec:
    """Timing of one frame as stated in the DBC (GenMsgCycleTime, EhTimeoutMs)."""

    name: str
    frame_id: int
    length: int
    cycle_s: float
    timeout_s: float


def default_dbc_path() -> Path:
    return Path(str(resources.files(__package__).joinpath(DBC_RESOURCE)))


def load_dbc(path: str | Path | None = None) -> cantools.database.can.Database:
    """Load and check the bus database (default: the packaged ``ecoheat.dbc``).

    Raises ``DbcMismatchError`` naming the missing message/signal or the value table that differs
    from its registry (``check_value_tables``), or ``FileNotFoundError``."""
    path = Path(path) if path is not None else default_dbc_path()
    if not path.is_file():
        raise FileNotFoundError(f"DBC file not found: {path}")
    try:
        db = cantools.database.load_file(str(path))
    except Exception as exc:  # cantools raises several parser error types
        raise DbcMismatchError(f"{path}: not a readable DBC: {exc}") from exc
    for msg_name, signals in REQUIRED_SIGNALS.items():
        try:
            msg = db.get_message_by_name(msg_name)
        except KeyError:
            raise DbcMismatchError(f"{path}: message {msg_name!r} missing") from None
        names = {s.name for s in msg.signals}
        for sig in (*signals, "Counter", "Checksum"):
            if sig not in names:
                raise DbcMismatchError(f"{path}: signal {msg_name}.{sig} missing")
        if msg.length != 8 or msg.is_extended_frame:
            raise DbcMismatchError(f"{path}: {msg_name} must be a standard-ID frame with DLC 8")
        chk = msg.get_signal_by_name("Checksum")
        cnt = msg.get_signal_by_name("Counter")
        if (chk.start != 8 * CHECKSUM_BYTE or chk.length != 8 or cnt.start != COUNTER_START_BIT
                or cnt.length != 4 or chk.byte_order != "little_endian" or cnt.byte_order != "little_endian"):
            raise DbcMismatchError(f"{path}: {msg_name} Counter/Checksum layout differs from the spec")
    check_value_tables(db, str(path))
    return db


def frame_specs(db: cantools.database.can.Database) -> dict[str, FrameSpec]:
    """Cycle time and timeout of every message, from the DBC attributes."""
    out = {}
    for msg in db.messages:
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        cycle_ms = msg.cycle_time if msg.cycle_time is not None else 100
        timeout_ms = attrs["EhTimeoutMs"].value if "EhTimeoutMs" in attrs else 5 * cycle_ms
        out[msg.name] = FrameSpec(
            name=msg.name,
            frame_id=msg.frame_id,
            length=msg.length,
            cycle_s=cycle_ms / 1000.0,
            timeout_s=timeout_ms / 1000.0,
        )
    return out
