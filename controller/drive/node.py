"""What the master knows of one drive, from its frames: power state, feedback, heartbeat, EMCY."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from controller.drive.cia402 import PowerState, decode_statusword
from controller.drive.emcy import emcy_text


@dataclass
class Emergency:
    code: int
    register: int
    message: str
    at_ns: int


@dataclass
class DriveView:
    node: int
    statusword: int | None = None
    state: PowerState = PowerState.UNKNOWN
    position_counts: int | None = None
    velocity_counts: int = 0
    following_error_counts: int = 0
    nmt_state: int | None = None
    last_tpdo1_ns: int | None = None
    last_tpdo2_ns: int | None = None
    last_heartbeat_ns: int | None = None
    emergencies: list[Emergency] = field(default_factory=list)  # active ones, newest last
    emcy_count: int = 0  # every error EMCY ever received: a new one is never missed
    last_emergency: Emergency | None = None  # kept after an "error reset" EMCY
    booted: bool = False
    bad_feedback: str | None = None  # why the last feedback frame of the wrong shape was bad

    # The feedback PDOs arrive every cycle: the runtime unpacks them straight into these
    # (signals in the order of wire.CYCLIC_SIGNALS).
    def on_tpdo1(self, statusword: int, position_counts: int, now_ns: int) -> None:
        self.statusword = statusword
        self.state = decode_statusword(statusword)
        self.position_counts = position_counts
        self.last_tpdo1_ns = now_ns

    def on_tpdo2(self, velocity_counts: int, following_error_counts: int, now_ns: int) -> None:
        self.velocity_counts = velocity_counts
        self.following_error_counts = following_error_counts
        self.last_tpdo2_ns = now_ns

    def on_frame(self, name: str, sig: dict[str, Any], now_ns: int) -> None:
        if name == "TPDO1":
            self.on_tpdo1(sig["Statusword"], sig["PositionActual"], now_ns)
        elif name == "TPDO2":
            self.on_tpdo2(sig["VelocityActual"], sig["FollowingErrorActual"], now_ns)
        elif name == "Heartbeat":
            self.nmt_state = sig["NMT_State"]
            self.last_heartbeat_ns = now_ns
            if self.nmt_state == 0:
                self.booted = True
        elif name == "EMCY":
            code = sig["ErrorCode"]
            if code >> 8 == 0:
                self.emergencies.clear()  # 0x00xx: "error reset or no error" (CiA 301)
            else:
                self.emcy_count += 1
                self.last_emergency = Emergency(code, sig["ErrorRegister"], emcy_text(code), now_ns)
                self.emergencies.append(self.last_emergency)
                del self.emergencies[:-16]
