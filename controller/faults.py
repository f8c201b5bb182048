"""What can go wrong with an axis, as data: the fault kinds and the fault record.

A kind says whether the drive may not hear the controller any more (``communication``): the
reaction is then the drive's own quick stop, and the CLI exits 4 instead of 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class FaultKind(Enum):
    HEARTBEAT_LOST = "heartbeat_lost"
    FEEDBACK_LOST = "feedback_lost"
    BUS = "bus"  # CAN send failing
    STARTUP_NO_REPLY = "startup_no_reply"  # bring-up: the drive did not answer
    STARTUP = "startup"  # bring-up: the drive answered, and refused
    FOLLOWING_ERROR = "following_error"
    DRIVE_FAULT = "drive_fault"  # the drive left OPERATION_ENABLED by itself
    EMCY = "emcy"
    SETPOINT_REFUSED = "setpoint_refused"  # the guard stopped a setpoint outside the limits
    INTERNAL = "internal"  # an error inside the controller's own cycle
    HOMING = "homing"  # the drive's homing failed, timed out, or cannot be done

    @property
    def communication(self) -> bool:
        return self in _COMMUNICATION


_COMMUNICATION = frozenset(
    {FaultKind.HEARTBEAT_LOST, FaultKind.FEEDBACK_LOST, FaultKind.BUS, FaultKind.STARTUP_NO_REPLY}
)


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    message: str

    @property
    def code(self) -> str:
        return self.kind.value

    @property
    def communication(self) -> bool:
        return self.kind.communication

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}
