"""What the master knows of one CiA 402 drive, from its frames: power state, feedback,
heartbeat, EMCY."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from controller.drive.cia402 import POWERED, PowerState, decode_statusword
from controller.drive.emcy import emcy_text
from controller.drive.layout import Role
from controller.drive.profile import Feedback

_OPERATION_ENABLED = PowerState.OPERATION_ENABLED
IP_ACTIVE = 0x1000  # statusword bit 12 in interpolated position mode: interpolation active


class DriveView(Feedback):
    following_state = "OPERATION_ENABLED"
    feedback_frame = "TPDO1"

    def __init__(self, node: int) -> None:
        super().__init__()
        self.node = node
        self.statusword: int | None = None
        self.state = PowerState.UNKNOWN
        self.nmt_state: int | None = None
        self.booted = False
        self.ip = False  # interpolated position: following needs statusword bit 12 too

    def describe_state(self) -> str:
        return f"{self.state_name}, statusword 0x{self.statusword or 0:04X}"

    # The feedback PDOs arrive every cycle: the runtime unpacks them straight into these
    # (signals in the order of wire.CYCLIC_SIGNALS).
    def on_tpdo1(self, statusword: int, position_counts: int, now_ns: int) -> None:
        if statusword != self.statusword:
            self.set_statusword(statusword)
        self.position_counts = position_counts
        self.last_feedback_ns = now_ns

    def mark_stale(self) -> None:
        super().mark_stale()
        self.state = PowerState.UNKNOWN
        self.statusword = None  # the next TPDO1 is decoded afresh, whatever it says

    def set_statusword(self, statusword: int) -> None:
        """A new statusword (TPDO1, or read over SDO): the power state it says."""
        self.stale = False
        self.statusword = statusword
        state = self.state = decode_statusword(statusword)
        self.following = state is _OPERATION_ENABLED and (not self.ip or bool(
            statusword & IP_ACTIVE))  # fmt: skip
        self.powered = state in POWERED
        self.faulted = state is PowerState.FAULT
        self.state_name = state.value

    def on_tpdo2(self, velocity_counts: int, following_error_counts: int, now_ns: int) -> None:
        self.velocity_counts = velocity_counts
        self.following_error_counts = following_error_counts

    def forget(self) -> None:
        """Cyclic operation starts afresh: nothing received before counts."""
        self.statusword = None
        self.last_feedback_ns = None
        self.state = PowerState.UNKNOWN
        self.state_name = self.state.value
        self.following = self.faulted = False

    def handler(self, roles: tuple[Role, ...]) -> Callable[..., None]:
        """The function taking one feedback frame's values (``roles`` in order) and the time:
        the DBC's two frames have their own; any other layout goes value by value."""
        if roles == (Role.STATUSWORD, Role.POSITION):
            return self.on_tpdo1
        if roles == (Role.VELOCITY, Role.FOLLOWING_ERROR):
            return self.on_tpdo2
        setters = tuple(_SETTERS[r] for r in roles)

        def apply(*values: int) -> None:
            now_ns = values[-1]
            for setter, value in zip(setters, values, strict=False):
                setter(self, value, now_ns)

        return apply

    def on_frame(self, name: str, sig: dict[str, Any], now_ns: int) -> None:
        if name == "TPDO1":
            self.on_tpdo1(sig["Statusword"], sig["PositionActual"], now_ns)
        elif name == "TPDO2":
            self.on_tpdo2(sig["VelocityActual"], sig["FollowingErrorActual"], now_ns)
        elif name == "Heartbeat":
            self.nmt_state = sig["NMT_State"]
            self.last_heartbeat_ns = now_ns
            if self.nmt_state == 0:  # a boot-up: the drive was powered up or reset,
                self.booted = True  # so its power stage is off, whatever it said before
                self.position_lost = True
                self.statusword = None  # the next TPDO1 is decoded afresh
                self.state = PowerState.NOT_READY_TO_SWITCH_ON  # where CiA 402 drives start
                self.state_name = self.state.value
                self.powered = self.following = self.faulted = False
        elif name == "EMCY":
            code = sig["ErrorCode"]
            if code >> 8 == 0:
                self.emergencies.clear()  # 0x00xx: "error reset or no error" (CiA 301)
            else:
                self.emergency(code, sig["ErrorRegister"], emcy_text(code), now_ns)
                if code >> 8 == 0x73:  # 0x73xx: a position sensor fault
                    self.position_lost = True


def _statusword(view: DriveView, value: int, _now_ns: int) -> None:
    if value != view.statusword:
        view.set_statusword(value)


def _position(view: DriveView, value: int, now_ns: int) -> None:
    view.position_counts = value
    view.last_feedback_ns = now_ns  # the position is what makes feedback fresh


def _velocity(view: DriveView, value: int, _now_ns: int) -> None:
    view.velocity_counts = value


def _following_error(view: DriveView, value: int, _now_ns: int) -> None:
    view.following_error_counts = value


_SETTERS: dict[Role, Callable[[DriveView, int, int], None]] = {
    Role.STATUSWORD: _statusword, Role.POSITION: _position, Role.VELOCITY: _velocity,
    Role.FOLLOWING_ERROR: _following_error}  # fmt: skip
