"""ODrive CAN Simple frames, from the project's own DBC (``dbc/odrive_cansimple.dbc``, written
from ODrive's protocol documentation): id = node << 5 | command, every value little-endian.

Each message is packed by a ``struct.Struct`` compiled from the DBC's layout at load time
(integers of 8 to 64 bits, float32; a signal's scale is applied here), so the cycle never
goes through cantools. The axis states and error bits are ODrive's, with their names.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

import can
from cantools.database.can import Database, Message

from controller.drive.wire import load_dbc
from controller.validate import ConfigError

NODES = range(64)  # 6 bits of node id
COMMAND_BITS = 5

# Axis states (Axis_State, Axis_Requested_State).
UNDEFINED, IDLE, CLOSED_LOOP = 0, 1, 8
STATE_NAMES = {0: "UNDEFINED", 1: "IDLE", 2: "STARTUP_SEQUENCE", 3: "FULL_CALIBRATION_SEQUENCE",
               4: "MOTOR_CALIBRATION", 6: "ENCODER_INDEX_SEARCH",
               7: "ENCODER_OFFSET_CALIBRATION", 8: "CLOSED_LOOP_CONTROL", 9: "LOCKIN_SPIN",
               10: "ENCODER_DIR_FIND", 11: "HOMING", 12: "ENCODER_HALL_POLARITY_CALIBRATION",
               13: "ENCODER_HALL_PHASE_CALIBRATION"}  # fmt: skip
POSITION_CONTROL = 3
INPUT_MODES = {"passthrough": 1, "pos_filter": 3}
# Axis_Error bits (firmware 0.5.x), as ODrive names them.
AXIS_ERRORS = {0x1: "INVALID_STATE", 0x40: "MOTOR_FAILED", 0x80: "SENSORLESS_ESTIMATOR_FAILED",
               0x100: "ENCODER_FAILED", 0x200: "CONTROLLER_FAILED",
               0x800: "WATCHDOG_TIMER_EXPIRED", 0x1000: "MIN_ENDSTOP_PRESSED",
               0x2000: "MAX_ENDSTOP_PRESSED", 0x4000: "ESTOP_REQUESTED",
               0x20000: "HOMING_WITHOUT_ENDSTOP", 0x40000: "OVER_TEMP",
               0x80000: "UNKNOWN_POSITION"}  # fmt: skip
WATCHDOG_TIMER_EXPIRED, ESTOP_REQUESTED = 0x800, 0x4000
MOTOR_FAILED, CONTROLLER_FAILED, ENCODER_FAILED = 0x40, 0x200, 0x100


def error_names(error: int, names: dict[int, str] = AXIS_ERRORS) -> str:
    """An error word's bits by name (``MOTOR_FAILED | WATCHDOG_TIMER_EXPIRED``)."""
    parts = [name for bit, name in sorted(names.items()) if error & bit]
    unknown = error & ~sum(names)
    if unknown:
        parts.append(f"0x{unknown:X}")
    return " | ".join(parts) or "none"


def error_text(error: int, names: dict[int, str] = AXIS_ERRORS) -> str:
    """An error word with its names (``0x840 MOTOR_FAILED | WATCHDOG_TIMER_EXPIRED``)."""
    if not error:
        return "none"
    return f"0x{error:X} {error_names(error, names)}" if names else f"0x{error:X}"


def axis_error_names(firmware: str) -> dict[int, str]:
    """The names of the Axis_Error bits: 0.5.x's; 0.6.x has another error set (shown as a
    number: see ODrive's documentation of that firmware)."""
    return AXIS_ERRORS if firmware == "0.5" else {}


def state_name(state: int | None) -> str:
    return "UNKNOWN" if state is None else STATE_NAMES.get(state, f"STATE_{state}")


def dbc_path() -> Path:
    return Path(str(resources.files("controller") / "data" / "odrive_cansimple.dbc"))


@cache
def database() -> Database:
    return load_dbc(dbc_path())


_CODES = {(8, False, False): "B", (8, True, False): "b", (16, False, False): "H",
          (16, True, False): "h", (32, False, False): "I", (32, True, False): "i",
          (64, False, False): "Q", (32, True, True): "f"}  # fmt: skip


@dataclass(frozen=True)
class Codec:
    """One message: its command id, its layout, and each signal's scale."""

    name: str
    command: int
    length: int
    layout: struct.Struct
    scales: tuple[float, ...]

    def pack(self, *values: float) -> bytes:
        raw = [v if s == 1.0 else round(v / s) for v, s in zip(values, self.scales, strict=True)]
        return self.layout.pack(*raw)

    def unpack(self, data: bytes | bytearray) -> tuple:
        raw = self.layout.unpack(data)
        return tuple(v if s == 1.0 else v * s for v, s in zip(raw, self.scales, strict=True))

    def frame(self, node: int, *values: float) -> can.Message:
        return can.Message(arbitration_id=frame_id(node, self.command),
                           data=self.pack(*values) if self.length else b"",
                           is_extended_id=False)  # fmt: skip


def _codec(message: Message) -> Codec:
    codes, scales, offset = [], [], 0
    for sig in sorted(message.signals, key=lambda s: s.start):
        code = _CODES.get((sig.length, bool(sig.is_signed or sig.is_float), bool(sig.is_float)))
        if code is None or sig.byte_order != "little_endian" or sig.start != offset:
            raise ConfigError(f"{dbc_path()}: {message.name}.{sig.name} is not a byte-aligned "
                              "little-endian integer or float32")  # fmt: skip
        codes.append(code)
        scales.append(float(sig.scale))
        offset += sig.length
    if message.length and offset != 8 * message.length:
        raise ConfigError(f"{dbc_path()}: {message.name}'s signals do not fill its bytes")
    return Codec(message.name, message.frame_id, message.length,
                 struct.Struct("<" + "".join(codes)), tuple(scales))  # fmt: skip


@cache
def codecs() -> dict[str, Codec]:
    return {m.name: _codec(m) for m in database().messages}


def codec(name: str) -> Codec:
    return codecs()[name]


def frame_id(node: int, command: int) -> int:
    return node << COMMAND_BITS | command


def node_of(arbitration_id: int) -> int:
    return arbitration_id >> COMMAND_BITS


def command_of(arbitration_id: int) -> int:
    return arbitration_id & ((1 << COMMAND_BITS) - 1)


def node_ids(node: int) -> set[int]:
    """Every id node ``node`` may use: its 32 commands."""
    return {frame_id(node, c) for c in range(1 << COMMAND_BITS)}
