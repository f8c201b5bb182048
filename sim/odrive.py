"""A virtual ODrive axis (CAN Simple, firmware 0.5.x) on any python-can bus, as a real one
answers: its heartbeat every 100 ms (at once on a change of state or error), its encoder
estimate every ``odrive_encoder_rate_ms``, axis states IDLE and CLOSED_LOOP_CONTROL, errors
that latch until Clear_Errors (watchdog, estop, a motor failure), requests by RTR.

Its motor is the same position loop with velocity feed-forward as the CiA 402 drive's
(``servo.py``), in encoder counts (``ENCODER_CPR`` per turn); in passthrough each
Set_Input_Pos is the reference until the next. Any frame addressed to the axis feeds its
watchdog (as the firmware does); in IDLE the motor coasts to a stop.
"""

from __future__ import annotations

import logging

import can

from controller.config import SimulatorConfig
from controller.drive import odrive_wire as w
from sim.drive import FAULTS
from sim.servo import Servo

log = logging.getLogger(__name__)

ENCODER_CPR = 8192  # counts per turn: the encoder's resolution, and the state file's unit
HEARTBEAT_MS = 100
_CODECS = {c.command: c for c in w.codecs().values()}
_HEARTBEAT = w.codec("Heartbeat")
_ESTIMATES = w.codec("Get_Encoder_Estimates")
_SET_STATE = w.codec("Set_Axis_State").command
_INPUT_POS = w.codec("Set_Input_Pos").command
_ERRORS = {w.codec("Get_Motor_Error").command, w.codec("Get_Encoder_Error").command,
           w.codec("Get_Controller_Error").command}  # fmt: skip


class VirtualOdrive:
    """One ODrive axis answering as node ``node_id`` (0..63)."""

    def __init__(self, bus: can.BusABC, node_id: int = 0, cfg: SimulatorConfig | None = None,
                 *, start_position: int = 0) -> None:  # fmt: skip
        self.bus = bus
        self.node = node_id
        self.cfg = cfg or SimulatorConfig()
        self.servo = Servo(self.cfg, float(start_position))
        self.state = w.IDLE
        self.error = 0
        self.motor_error = 0
        self.controller_error = 0
        self.control_mode = w.POSITION_CONTROL
        self.input_mode = 1
        self.velocity_limit = 2.0  # turns/s: the firmware's default
        self.current_limit = 10.0
        self.input_counts = float(start_position)
        self.vel_ff_counts = 0.0
        self.faults: set[str] = set()  # injected
        self.origin = 0.0  # (the CiA 402 drive's homed frame; this one re-counts instead)
        self.received: list[tuple[int, bytes]] = []  # (command, data), for the tests
        self.malformed = 0
        self._heard_ns: int | None = None  # the last frame addressed to it (its watchdog)
        self._physics_ns: int | None = None
        self._next_heartbeat_ns = 0
        self._next_estimate_ns = 0

    @property
    def position_counts(self) -> int:
        return round(self.servo.position)

    @property
    def position_turns(self) -> float:
        return self.servo.position / ENCODER_CPR

    # -- frames in ---------------------------------------------------------------------------

    def handle(self, msg: can.Message, now_ns: int) -> None:
        if msg.is_extended_id or msg.is_error_frame or w.node_of(msg.arbitration_id) != self.node:
            return
        command = w.command_of(msg.arbitration_id)
        codec = _CODECS.get(command)
        if codec is None:
            return
        self._advance(now_ns)
        self._heard_ns = now_ns
        if msg.is_remote_frame:
            if command in _ERRORS:  # the error word, then what the frame reserves
                value = {3: self.motor_error, 4: 0, 29: self.controller_error}[command]
                reply = _CODECS[command]
                self._send(command, reply.pack(value, *(0,) * (len(reply.scales) - 1)))
            return
        if len(msg.data) < codec.length:
            self.malformed += 1
            return
        self.received.append((command, bytes(msg.data)))
        if command == w.codec("Estop").command:
            self._trip(w.ESTOP_REQUESTED)
        elif command == w.codec("Clear_Errors").command:
            self.error = self.motor_error = self.controller_error = 0
            self._beat_now()
        elif command == _SET_STATE:
            requested = codec.unpack(msg.data[: codec.length])[0]
            if requested == w.CLOSED_LOOP and not self.error:
                self.input_counts = self.servo.position  # no jump: it holds where it is
                self.vel_ff_counts = 0.0
                self.state = w.CLOSED_LOOP
            elif requested == w.IDLE:
                self.state = w.IDLE
            elif requested == w.CLOSED_LOOP:
                self.error |= 0x1  # INVALID_STATE: closed loop refused with an error active
            self._beat_now()
        elif command == _INPUT_POS:
            if "freeze" in self.faults:
                return
            pos, vel, _torque = codec.unpack(msg.data[: codec.length])
            if self.state == w.CLOSED_LOOP:
                self.input_counts = pos * ENCODER_CPR
                self.vel_ff_counts = vel * ENCODER_CPR
        elif command == w.codec("Set_Limits").command:
            self.velocity_limit, self.current_limit = codec.unpack(msg.data[: codec.length])
        elif command == w.codec("Set_Controller_Mode").command:
            self.control_mode, self.input_mode = codec.unpack(msg.data[: codec.length])
        elif command == w.codec("Set_Linear_Count").command and self.state == w.IDLE:
            count = codec.unpack(msg.data[: codec.length])[0]
            self.servo.position = float(count)
            self.input_counts = float(count)

    # -- time --------------------------------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        self._advance(now_ns)
        watchdog_ms = self.cfg.odrive_watchdog_ms
        if (watchdog_ms and self.state == w.CLOSED_LOOP and self._heard_ns is not None
                and now_ns - self._heard_ns > watchdog_ms * 1_000_000):  # fmt: skip
            self._trip(w.WATCHDOG_TIMER_EXPIRED)
        if now_ns >= self._next_heartbeat_ns and "heartbeat_loss" not in self.faults:
            self._next_heartbeat_ns = now_ns + HEARTBEAT_MS * 1_000_000
            self._send(_HEARTBEAT.command, _HEARTBEAT.pack(
                self.error, self.state, int(bool(self.motor_error)), 0,
                int(bool(self.controller_error)) | 0x80))  # fmt: skip
        if now_ns >= self._next_estimate_ns and "feedback_loss" not in self.faults:
            self._next_estimate_ns = now_ns + self.cfg.odrive_encoder_rate_ms * 1_000_000
            self._send(
                _ESTIMATES.command,
                _ESTIMATES.pack(
                    self.servo.position / ENCODER_CPR, self.servo.velocity / ENCODER_CPR
                ),
            )

    def _advance(self, now_ns: int) -> None:
        """The motor's physics up to ``now_ns``, in steps of at most a millisecond."""
        if self._physics_ns is None:
            self._physics_ns = now_ns
            return
        while self._physics_ns < now_ns:
            dt_ns = min(1_000_000, now_ns - self._physics_ns)
            self._physics_ns += dt_ns
            dt = dt_ns / 1e9
            if self.state == w.CLOSED_LOOP:
                limit = self.velocity_limit * ENCODER_CPR
                target = self.input_counts
                # Passthrough: the last Set_Input_Pos is the reference until the next.
                self.servo.follow(target, target, max(-limit, min(limit, self.vel_ff_counts)),
                                  dt)  # fmt: skip
            else:  # IDLE: no torque, the motor coasts down
                self.servo.brake(self.cfg.quick_stop_decel / 10, dt)

    # -- faults ------------------------------------------------------------------------------

    def _trip(self, error: int) -> None:
        self.error |= error
        self.state = w.IDLE
        log.info("virtual ODrive %d: %s, IDLE", self.node, w.error_text(self.error))
        self._beat_now()

    def _beat_now(self) -> None:
        self._next_heartbeat_ns = 0  # said at the next tick

    def inject(self, fault: str) -> None:
        """heartbeat_loss, feedback_loss, stall, emcy (a motor failure: DRV_FAULT), freeze
        (it takes no setpoint and says nothing), or clear them all."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        if fault == "clear":
            self.faults.clear()
            self.servo.stalled = False
            return
        self.faults.add(fault)
        if fault == "stall":
            self.servo.stalled = True
        elif fault == "emcy":
            self.motor_error = 0x8  # DRV_FAULT
            self._trip(w.MOTOR_FAILED)

    def _send(self, command: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=w.frame_id(self.node, command), data=data,
                                      is_extended_id=False))  # fmt: skip
        except can.CanError as err:  # a full bus: the next period says it again
            log.debug("virtual ODrive %d: send failed: %s", self.node, err)
