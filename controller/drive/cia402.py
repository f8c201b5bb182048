"""The CiA 402 power state machine, shared by the master (controller) and the simulated drive.

States are an Enum; the statusword decodes by (mask, value); controlword commands and the
transitions they cause are one explicit table, so master and drive cannot disagree.
"""

from __future__ import annotations

from enum import Enum, IntEnum
from functools import lru_cache


class PowerState(Enum):
    NOT_READY_TO_SWITCH_ON = "NOT_READY_TO_SWITCH_ON"
    SWITCH_ON_DISABLED = "SWITCH_ON_DISABLED"
    READY_TO_SWITCH_ON = "READY_TO_SWITCH_ON"
    SWITCHED_ON = "SWITCHED_ON"
    OPERATION_ENABLED = "OPERATION_ENABLED"
    QUICK_STOP_ACTIVE = "QUICK_STOP_ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT_REACTION_ACTIVE"
    FAULT = "FAULT"
    UNKNOWN = "UNKNOWN"


# (mask, value, state), checked in order (docs/architecture.md "Contracts": wire format).
STATUS_PATTERNS: tuple[tuple[int, int, PowerState], ...] = (
    (0x4F, 0x00, PowerState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, PowerState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, PowerState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, PowerState.SWITCHED_ON),
    (0x6F, 0x27, PowerState.OPERATION_ENABLED),
    (0x6F, 0x07, PowerState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, PowerState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, PowerState.FAULT),
)

# The statusword bits a drive sets for each state (bit 4 voltage enabled, bit 9 remote).
STATUS_BITS: dict[PowerState, int] = {
    PowerState.NOT_READY_TO_SWITCH_ON: 0x0000,
    PowerState.SWITCH_ON_DISABLED: 0x0040,
    PowerState.READY_TO_SWITCH_ON: 0x0031,
    PowerState.SWITCHED_ON: 0x0033,
    PowerState.OPERATION_ENABLED: 0x0037,
    PowerState.QUICK_STOP_ACTIVE: 0x0017,
    PowerState.FAULT_REACTION_ACTIVE: 0x001F,
    PowerState.FAULT: 0x0008,
}
STATUS_REMOTE = 0x0200
STATUS_TARGET_REACHED = 0x0400
STATUS_FOLLOWING_ERROR = 0x2000


@lru_cache(maxsize=256)  # decoded every cycle; a drive shows a handful of words
def decode_statusword(statusword: int) -> PowerState:
    for mask, value, state in STATUS_PATTERNS:
        if statusword & mask == value:
            return state
    return PowerState.UNKNOWN


class Command(IntEnum):
    """Controlword values (bits 0-3 and 7)."""

    DISABLE_VOLTAGE = 0x00
    QUICK_STOP = 0x02
    SHUTDOWN = 0x06
    SWITCH_ON = 0x07  # also "disable operation" from OPERATION_ENABLED
    ENABLE_OPERATION = 0x0F
    FAULT_RESET = 0x80  # acts on the rising edge of bit 7


def command_of(controlword: int) -> Command | None:
    """Which command a controlword means (CiA 402 table, bit 7 handled by the caller)."""
    low = controlword & 0x0F
    if not low & 0x02:
        return Command.DISABLE_VOLTAGE
    if not low & 0x04:
        return Command.QUICK_STOP
    if low & 0x0F == 0x06 or low & 0x0F == 0x0E:
        return Command.SHUTDOWN
    if low == 0x07:
        return Command.SWITCH_ON
    if low == 0x0F:
        return Command.ENABLE_OPERATION
    return None


S = PowerState
C = Command
TRANSITIONS: dict[tuple[PowerState, Command], PowerState] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 2
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,  # 3
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.SWITCHED_ON,  # 3, then 4 next cycle
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 4
    (S.OPERATION_ENABLED, C.SWITCH_ON): S.SWITCHED_ON,  # 5 disable operation
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 6
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 7
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 7
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,  # 8
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 9
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 10
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,  # 10
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,  # 11
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,  # 12
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): S.OPERATION_ENABLED,  # 16
}
del S, C

# The master's way up to OPERATION_ENABLED: the command to send in each state.
ENABLE_PATH: dict[PowerState, Command] = {
    PowerState.SWITCH_ON_DISABLED: Command.SHUTDOWN,
    PowerState.READY_TO_SWITCH_ON: Command.SWITCH_ON,
    PowerState.SWITCHED_ON: Command.ENABLE_OPERATION,
    PowerState.QUICK_STOP_ACTIVE: Command.ENABLE_OPERATION,
}

# Drive states in which the motor may have torque: only these need switching off.
POWERED = frozenset(
    {PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE}
)
# Controlwords that leave a drive without torque.
SWITCHED_OFF = (int(Command.SHUTDOWN), int(Command.DISABLE_VOLTAGE), int(Command.QUICK_STOP))
