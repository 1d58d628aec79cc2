"""Vehicle I/O over CAN: the ecoheat DBC (``ecoheat.dbc``), the codec, python-can bus adapters
with the car-side command watchdog, and ASC/BLF drive logs. See docs/can.md."""

from .bus import (
    CanBusError,
    CanSimBridge,
    CanStackLink,
    CanVehicleLink,
    HvacOverride,
    open_bus,
)
from .canlog import (
    CanLog,
    CanLogError,
    CanLogWriter,
    LogReplay,
    read_can_log,
    replay_can_log,
)
from .codec import (
    CanDecodeError,
    CanEncodeError,
    DecodedState,
    DecoderStats,
    HvacCommandDecoder,
    ReceivedCommand,
    VehicleStateDecoder,
    VehicleStateEncoder,
    decode_hvac_command,
    encode_hvac_command,
    encode_vehicle_state,
)
from .dbc import DbcMismatchError, load_dbc

__all__ = [
    "CanBusError", "CanSimBridge", "CanStackLink", "CanVehicleLink", "HvacOverride", "open_bus",
    "CanLog", "CanLogError", "CanLogWriter", "LogReplay", "read_can_log", "replay_can_log",
    "CanDecodeError", "CanEncodeError", "DecodedState", "DecoderStats", "HvacCommandDecoder",
    "ReceivedCommand", "VehicleStateDecoder", "VehicleStateEncoder", "decode_hvac_command",
    "encode_hvac_command", "encode_vehicle_state", "DbcMismatchError", "load_dbc",
]
