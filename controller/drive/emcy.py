"""EMCY: standard CiA 301 / 402 emergency error codes as readable text."""

from __future__ import annotations

# Exact codes first; then the code's class (high byte, then high nibble) as a fallback.
EMCY_TEXT: dict[int, str] = {
    0x0000: "error reset or no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at outputs",
    0x3210: "DC-link over-voltage",
    0x3220: "DC-link under-voltage",
    0x4210: "excess temperature device",
    0x4310: "drive over-temperature",
    0x5530: "EEPROM / data storage fault",
    0x6100: "internal software error",
    0x7300: "sensor (position encoder) fault",
    0x7500: "communication error",
    0x8110: "CAN overrun (objects lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus off",
    0x8250: "RPDO timeout (no setpoint or SYNC)",
    0x8400: "velocity speed control error",
    0x8611: "following error",
    0x8612: "reference limit (software position limit)",
    0xFF00: "manufacturer specific",
}
_CLASS_TEXT: dict[int, str] = {
    0x10: "generic error", 0x20: "current", 0x30: "voltage", 0x40: "temperature",
    0x50: "device hardware", 0x60: "device software", 0x70: "additional modules",
    0x80: "monitoring", 0x90: "external error", 0xF0: "additional functions",
    0xFF: "device specific",
}  # fmt: skip


def emcy_text(code: int) -> str:
    """A readable message for an EMCY error code, e.g. 0x4310 -> 'drive over-temperature'."""
    if code in EMCY_TEXT:
        return EMCY_TEXT[code]
    for key in (code >> 8, (code >> 8) & 0xF0):
        if key in _CLASS_TEXT:
            return f"{_CLASS_TEXT[key]} error 0x{code:04X}"
    return f"unknown error 0x{code:04X}"
