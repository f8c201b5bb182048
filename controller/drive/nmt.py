"""CANopen NMT: the commands the master sends and the states a heartbeat reports."""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import can

    from controller.drive.wire import Wire


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def nmt_state_name(value: int) -> str:
    try:
        return NmtState(value).name
    except ValueError:
        return f"UNKNOWN(0x{value:02X})"


def nmt_frame(wire: Wire, command: NmtCommand, node: int = 0) -> can.Message:
    """The NMT frame commanding ``node`` (0: every node on the bus) to start, stop, reset, ..."""
    if not 0 <= node <= 127:
        raise ValueError(f"NMT node id must be in 0..127, got {node!r}")
    return wire.encode("NMT", NMT_Command=int(command), NMT_Node=node)
