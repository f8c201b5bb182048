"""The ODrive profile (CAN Simple, firmware 0.5.x; 0.6.x where it differs): the second drive
family, on the same seam as CiA 402 (``profile.py``).

No SYNC and no master heartbeat: each cycle the axis streams Set_Input_Pos (position in
float32 turns, velocity feed-forward), which also feeds the drive's watchdog. The drive sends
its heartbeat (axis error, axis state) every 100 ms and its encoder estimate at its own rate
(``feedback_ms``, 10 ms by default), so supervision allows a feedback period longer than the
loop's. Bring-up writes the limits and the controller mode; enabling is Set_Axis_State
CLOSED_LOOP_CONTROL, confirmed by the heartbeat, with the setpoint at the current estimate;
every way out is IDLE. Errors are cleared only by a reset. Homing sets where the axis stands
as the reference (Set_Linear_Count on 0.5.x, Set_Absolute_Position on 0.6.x).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

import can

from controller.config import AxisConfig, Config
from controller.drive import odrive_wire as w
from controller.drive.odrive_settings import VEL_FF_MAX, of, velocity_limit
from controller.drive.profile import (
    BusProtocol,
    CyclicFrame,
    DriveProtocol,
    FastHandler,
    Feedback,
    Identity,
    Power,
    Received,
    StartupError,
    Steps,
    is_data_frame,
    wait_until,
)
from controller.drive.scaling import Scaling
from controller.errors import InputError
from controller.faults import FaultKind

if TYPE_CHECKING:
    from controller.trace.frames import FrameTable
    from controller.trace.series import BusSeries

log = logging.getLogger(__name__)

IDENTIFY_TIMEOUT_NS = 1_000_000_000
HOMED_TOLERANCE_TURNS = 1e-4
_HEARTBEAT = w.codec("Heartbeat")
_ESTIMATES = w.codec("Get_Encoder_Estimates")
_INPUT_POS = w.codec("Set_Input_Pos")
_SET_STATE = w.codec("Set_Axis_State")
_ERROR_REPLIES = {w.codec("Get_Motor_Error").command: "motor",
                  w.codec("Get_Encoder_Error").command: "encoder",
                  w.codec("Get_Controller_Error").command: "controller"}  # fmt: skip
# What the drive's frames are, from the master's side: taken, whoever sent them.
_KNOWN = {c.command: c for c in w.codecs().values()}


class OdriveFeedback(Feedback):
    feedback_frame = "encoder estimate (Get_Encoder_Estimates)"
    following_state = "CLOSED_LOOP_CONTROL"
    report_prefix = "ODrive axis error"
    report_digits = 8
    power_in_heartbeat = True

    def __init__(self) -> None:
        super().__init__()
        self.axis_state: int | None = None
        self.axis_error = 0
        self.error_names = w.AXIS_ERRORS  # the firmware's names of its error bits

    def describe_state(self) -> str:
        return f"{self.state_name}, axis error {w.error_text(self.axis_error, self.error_names)}"


class OdriveBus(BusProtocol):
    """Nothing is shared on the bus; the drives' heartbeats and error replies come here."""

    def __init__(self, cfg: Config, axes: tuple[AxisConfig, ...]) -> None:
        super().__init__(cfg, axes)
        self.drives: dict[int, OdriveDrive] = {}

    def leading_frames(self, now_ns: int) -> list[can.Message]:
        return []

    def trailing_frames(self, now_ns: int) -> list[can.Message]:
        return []

    def receive(self, msg: can.Message, now_ns: int) -> Received:
        if msg.is_extended_id or msg.is_error_frame:
            return Received.FOREIGN
        drive = self.drives.get(w.node_of(msg.arbitration_id))
        command = w.command_of(msg.arbitration_id)
        if drive is None or command not in _KNOWN:
            return Received.FOREIGN
        if msg.is_remote_frame:  # a request (another master's): nothing for us
            return Received.HANDLED
        codec = _KNOWN[command]
        if command == _HEARTBEAT.command:
            if not is_data_frame(msg, codec.length):
                return Received.MALFORMED
            error, state, *_flags = _HEARTBEAT.unpack(msg.data)
            drive.on_heartbeat(error, state, now_ns)
        elif command in _ERROR_REPLIES:
            if not is_data_frame(msg, codec.length):
                return Received.MALFORMED
            drive.on_error_reply(_ERROR_REPLIES[command], codec.unpack(msg.data)[0])
        elif len(msg.data) != codec.length:
            return Received.MALFORMED
        return Received.HANDLED  # a command frame on the bus (ours, or another master's)

    @classmethod
    def decode_trace(cls, table: FrameTable, cfg: Config,
                     axes: tuple[AxisConfig, ...]) -> BusSeries:  # fmt: skip
        from controller.drive.odrive_trace import decode

        return decode(table, cfg, axes)


class OdriveDrive(DriveProtocol):
    bus_protocol = OdriveBus

    def __init__(self, cfg: AxisConfig, config: Config, bus: BusProtocol, scaling: Scaling,
                 now_ns: Callable[[], int]) -> None:  # fmt: skip
        super().__init__(cfg, config, bus, scaling, now_ns)
        assert isinstance(bus, OdriveBus)
        self.settings = of(cfg)
        self.node = self.settings.node_id
        bus.drives[self.node] = self
        self.fb = OdriveFeedback()
        self.fb.error_names = w.axis_error_names(self.settings.firmware)
        self.requested_state: int | None = None
        self._requested_ns = 0
        self._pending: list[can.Message] = []
        self._setpoint: tuple[float, float] | None = None  # turns, turns/s
        self.errors: dict[str, int] = {}  # the last error replies by part

    @classmethod
    def cyclic_load(cls, cfg: AxisConfig, config: Config) -> list[CyclicFrame]:
        s = of(cfg)
        per_cycle = config.loop.period_ms / s.feedback_ms
        beat = config.loop.period_ms / cfg.heartbeat_ms
        return [("Set_Input_Pos", 1.0, 8), ("Get_Encoder_Estimates", per_cycle, 8),
                ("Heartbeat", beat, 8)]  # fmt: skip

    @property
    def feedback(self) -> Feedback:
        return self.fb

    @property
    def feedback_period_ns(self) -> int:
        return self.settings.feedback_ms * 1_000_000

    # -- frames in -------------------------------------------------------------------------

    def on_heartbeat(self, error: int, state: int, now_ns: int) -> None:
        fb = self.fb
        if error and error != fb.axis_error:  # a new error: reported as the drive's own
            names = w.error_names(error, fb.error_names) if fb.error_names else "see its docs"
            fb.emergency(error, state, f"{names} (axis {w.state_name(state)})",
                         now_ns)  # fmt: skip
        fb.axis_error, fb.axis_state = error, state
        fb.last_heartbeat_ns = now_ns
        fb.powered = state == w.CLOSED_LOOP
        fb.following = state == w.CLOSED_LOOP and not error
        fb.faulted = bool(error)
        fb.state_name = w.state_name(state)

    def on_estimates(self, position_turns: float, velocity_turns: float, now_ns: int) -> None:
        fb = self.fb
        fb.position_counts = position_turns
        fb.velocity_counts = velocity_turns
        fb.last_feedback_ns = now_ns
        fb.stale = False
        if fb.axis_state is not None:
            fb.following = fb.axis_state == w.CLOSED_LOOP and not fb.axis_error
            fb.state_name = w.state_name(fb.axis_state)

    def on_error_reply(self, part: str, error: int) -> None:
        self.errors[part] = error

    def fast_feedback(self) -> dict[int, FastHandler]:
        return {w.frame_id(self.node, _ESTIMATES.command):
                (_ESTIMATES.length, _ESTIMATES.layout.unpack, self.on_estimates)}  # fmt: skip

    def frame_ids(self) -> set[int]:
        return w.node_ids(self.node)

    # -- bring-up ----------------------------------------------------------------------------

    def identify(self) -> Generator[None, None, Identity]:
        """Its heartbeat and an encoder estimate: nothing is sent to it."""
        yield from wait_until(
            lambda: self.fb.axis_state is not None and self.fb.position_counts is not None,
            self.now_ns, lambda: StartupError(FaultKind.STARTUP_NO_REPLY, (
                f"no {'heartbeat' if self.fb.axis_state is None else 'encoder estimate'} "
                f"from ODrive node {self.node} within 1 s: check its power, its "
                f"can.node_id, the baud rate ({self.config.bus.bitrate}) and the "
                "termination")), IDENTIFY_TIMEOUT_NS)  # fmt: skip
        assert self.fb.position_counts is not None
        return Identity(
            self.fb.position_counts,
            {
                "axis_state": w.state_name(self.fb.axis_state),
                "axis_error": w.error_text(self.fb.axis_error, self.fb.error_names),
                "firmware": self.settings.firmware,
            },
        )

    def configure(self) -> Steps:
        """The limits and the controller mode (CAN Simple has no read-back: the heartbeat
        says whether the drive took what follows)."""
        self._pending += [
            w.codec("Set_Limits").frame(self.node, velocity_limit(self.cfg),
                                        self.settings.current_limit),
            w.codec("Set_Controller_Mode").frame(self.node, w.POSITION_CONTROL,
                                                 w.INPUT_MODES[self.settings.input_mode]),
        ]  # fmt: skip
        self.configured = True
        yield
        yield from wait_until(lambda: self.fb.last_feedback_ns is not None, self.now_ns,
                              lambda: StartupError(FaultKind.STARTUP_NO_REPLY,
                                                   f"ODrive node {self.node} sends no encoder "
                                                   "estimate"))  # fmt: skip

    def homing_methods(self) -> Generator[None, None, tuple[int, ...] | None]:
        return (37,)  # where it stands is home: CAN Simple has no search of its own
        yield

    def home(self, method: int, speed_search: float, speed_zero: float, acceleration: float,
             offset: float, timeout_ns: int) -> Steps:  # fmt: skip
        """Where the axis stands reads ``offset``: in IDLE (0.5.x sets the encoder's linear
        count there), confirmed by the next estimates."""
        self.request(Power.OFF)
        not_idle = StartupError(FaultKind.HOMING, f"ODrive node {self.node} did not go IDLE "
                                "to set its reference")  # fmt: skip
        yield from wait_until(lambda: self.fb.axis_state == w.IDLE, self.now_ns,
                              lambda: not_idle)  # fmt: skip
        turns = self.scaling.position_units(offset)
        if self.settings.firmware == "0.5":
            count = round(turns * self.settings.encoder_cpr)
            self._pending.append(w.codec("Set_Linear_Count").frame(self.node, count, 0))
        else:  # 0.6.x: Set_Absolute_Position, float32 turns, in the same command slot
            data = w.codec("Get_Encoder_Estimates").layout.pack(turns, 0.0)[:4] + bytes(4)
            self._pending.append(can.Message(arbitration_id=w.frame_id(self.node, 0x19),
                                             data=data, is_extended_id=False))  # fmt: skip
        yield from wait_until(
            lambda: self.fb.position_counts is not None
            and abs(self.fb.position_counts - turns) <= HOMED_TOLERANCE_TURNS, self.now_ns,
            lambda: StartupError(FaultKind.HOMING, f"ODrive node {self.node} did not take "
                                 f"the reference {turns:.6g} turns (it reads "
                                 f"{self.fb.position_counts})"))  # fmt: skip

    # -- power -----------------------------------------------------------------------------

    def request(self, power: Power) -> None:
        """ENABLE: CLOSED_LOOP_CONTROL; OFF: IDLE; QUICK_STOP: hold where the estimate is,
        in closed loop (CAN Simple has no stop ramp of its own), then OFF. Re-sent every
        half second while the heartbeat shows another state."""
        self.power = power
        if power is Power.QUICK_STOP:
            if self.fb.position_counts is not None:
                self._setpoint = (self.fb.position_counts, 0.0)
            return
        want = w.CLOSED_LOOP if power is Power.ENABLE else w.IDLE
        now = self.now_ns()
        again = self.fb.axis_state != want and now - self._requested_ns > 500_000_000
        if want != self.requested_state or again:
            self.requested_state, self._requested_ns = want, now
            self._pending.append(_SET_STATE.frame(self.node, want, 0))

    def describe_power(self) -> str:
        return f"axis state request {w.state_name(self.requested_state)}"

    def reset_fault(self) -> Steps:
        """Clear_Errors, then the heartbeat must show no error (it stays IDLE)."""
        self.request(Power.OFF)
        self._pending.append(w.codec("Clear_Errors").frame(self.node))
        yield from wait_until(
            lambda: not self.fb.axis_error,
            self.now_ns,
            lambda: StartupError(
                FaultKind.STARTUP,
                (
                    f"ODrive node {self.node} keeps its error after "
                    f"Clear_Errors: {w.error_text(self.fb.axis_error, self.fb.error_names)}"
                ),
            ),
        )

    # -- setpoints -------------------------------------------------------------------------

    @property
    def setpoint(self) -> tuple[float, float] | None:
        return self._setpoint

    def command(self, position: float, velocity: float) -> None:
        turns = self.scaling.position_units(position)
        vel = self.scaling.velocity_units(velocity)
        if abs(vel) > VEL_FF_MAX:
            raise InputError(f"velocity {velocity:g} {self.cfg.unit}/s is {vel:.6g} turns/s, "
                             f"more than Set_Input_Pos carries ({VEL_FF_MAX})")  # fmt: skip
        self._setpoint = (turns, vel)

    def hold(self) -> None:
        if self._setpoint is not None:
            self._setpoint = (self._setpoint[0], 0.0)

    def track_actual(self) -> None:
        if self.fb.position_counts is not None:
            self._setpoint = (self.fb.position_counts, 0.0)

    def frames(self) -> list[can.Message]:
        out, self._pending = self._pending, []
        if self._setpoint is not None and self.configured:
            pos, vel = self._setpoint
            out.insert(0, _INPUT_POS.frame(self.node, pos, vel, 0.0))
        return out

    def switch_off_directly(self, send: Callable[[can.Message], bool]) -> str | None:
        if not self.fb.powered and self.power is not Power.ENABLE:
            return None
        send(_SET_STATE.frame(self.node, w.IDLE, 0))
        return "Set_Axis_State IDLE"

    def status(self) -> dict:
        return {
            "axis_error": w.error_text(self.fb.axis_error, self.fb.error_names),
            "firmware": self.settings.firmware,
        }
