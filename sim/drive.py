"""A virtual CiA 402 drive (CSP) that speaks the DBC's frames on any python-can bus.

It does what a real drive does: boots and sends heartbeats, serves its object dictionary over
expedited SDO, runs the power state machine from the controlword (the table in
``controller.drive.cia402``, shared with the master), latches RPDO1 on SYNC and answers with
TPDO1/TPDO2, and protects itself: SYNC watchdog (EMCY 0x8250), following-error window
(0x8611), software position limits. Faults are injected for tests and rehearsals.

Time comes from ``now_ns`` arguments, so it runs on a wall clock or on simulated time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import can

from controller.config import SimulatorConfig
from controller.drive import sdo
from controller.drive.cia402 import (
    STATUS_BITS,
    STATUS_FOLLOWING_ERROR,
    STATUS_REMOTE,
    STATUS_TARGET_REACHED,
    TRANSITIONS,
    PowerState,
    command_of,
)
from controller.drive.nmt import NmtCommand, NmtState
from controller.drive.wire import MalformedFrame, Wire, is_data_frame
from sim.servo import Servo

log = logging.getLogger(__name__)

FAULTS = ("heartbeat_loss", "feedback_loss", "stall", "emcy", "clear")
INT32 = (-(2**31), 2**31 - 1)


@dataclass
class Entry:
    """One object dictionary entry."""

    value: int
    size: int
    writable: bool = True
    signed: bool = False
    lo: int | None = None
    hi: int | None = None


def _object_dictionary() -> dict[tuple[int, int], Entry]:
    return {
        (0x1000, 0): Entry(0x00020192, 4, writable=False),  # device type: CiA 402 servo
        (0x1006, 0): Entry(0, 4),  # communication cycle period, us
        (0x1017, 0): Entry(0, 2),  # producer heartbeat time, ms
        (0x1800, 2): Entry(1, 1, lo=1, hi=240),  # TPDO1 transmission type: every N SYNCs
        (0x1801, 2): Entry(1, 1, lo=1, hi=240),  # TPDO2 transmission type: every N SYNCs
        (0x6040, 0): Entry(0, 2),  # controlword
        (0x6041, 0): Entry(0, 2, writable=False),  # statusword
        (0x6060, 0): Entry(0, 1, signed=True, lo=-128, hi=127),  # modes of operation
        (0x6061, 0): Entry(0, 1, writable=False, signed=True),  # modes of operation display
        (0x6064, 0): Entry(0, 4, writable=False, signed=True),  # position actual value
        (0x6065, 0): Entry(10_000, 4),  # following error window, counts
        (0x6066, 0): Entry(10, 2),  # following error time out, ms
        (0x606C, 0): Entry(0, 4, writable=False, signed=True),  # velocity actual value
        (0x607D, 1): Entry(INT32[0], 4, signed=True),  # min software position limit
        (0x607D, 2): Entry(INT32[1], 4, signed=True),  # max software position limit
        (0x60C2, 1): Entry(2, 1),  # interpolation time period value
        (0x60C2, 2): Entry(-3, 1, signed=True, lo=-6, hi=0),  # interpolation time index
        (0x60F4, 0): Entry(0, 4, writable=False, signed=True),  # following error actual
    }


class VirtualDrive:
    """One simulated drive on ``bus`` answering as node ``node_id``."""

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int = 1,
        cfg: SimulatorConfig | None = None,
        *,
        start_position: int = 0,
    ) -> None:
        self.bus = bus
        self.node = node_id
        self.cfg = cfg or SimulatorConfig()
        self.wire = Wire([node_id])
        self.od = _object_dictionary()
        self.servo = Servo(self.cfg, float(start_position))
        self.nmt = NmtState.BOOT_UP
        self.state = PowerState.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self.faults: set[str] = set()  # injected
        self.fault_code: int | None = None
        self.malformed = 0
        self.unknown = 0
        self.syncs = 0
        self._target = float(start_position)  # latched setpoint, counts
        self._prev_target = float(start_position)
        self._velocity_ff = 0.0
        self._pending: tuple[int, int] | None = None  # RPDO1 received since the last SYNC
        self._last_sync_ns: int | None = None
        self._physics_ns: int | None = None  # the motor's physics ran up to here
        self._last_heartbeat_ns: int | None = None
        self._fe_since_ns: int | None = None
        self._booted = False
        self._period_s: float | None = None  # see period_s
        # The frames of every cycle, signals by position (wire.CYCLIC_SIGNALS); received ones
        # go straight to their handlers: id -> (length, handler).
        self._encode_tpdo1 = self.wire.encoder("TPDO1", node_id)
        self._encode_tpdo2 = self.wire.encoder("TPDO2", node_id)
        length, self._unpack_rpdo1 = self.wire.unpacker("RPDO1", node_id)
        self._cyclic = {
            self.wire.cob_id("SYNC", 0): (0, lambda _data, now_ns: self._on_sync(now_ns)),
            self.wire.cob_id("RPDO1", node_id): (length, self._on_rpdo1),
        }

    # -- time and frames ---------------------------------------------------------------------

    @property
    def period_s(self) -> float:
        """The SYNC period the master configured (0x1006, else 0x60C2), worked out once per
        change of the dictionary: it is needed several times a cycle."""
        if self._period_s is None:
            us = self.od[(0x1006, 0)].value
            if us:
                self._period_s = us / 1e6
            else:
                value, index = self.od[(0x60C2, 1)].value, self.od[(0x60C2, 2)].value
                self._period_s = value * 10.0**index if value else 0.002
        return self._period_s

    def handle(self, msg: can.Message, now_ns: int) -> None:
        """React to one received frame; malformed or foreign frames are counted, never fatal."""
        fast = self._cyclic.get(msg.arbitration_id)
        if fast is not None and is_data_frame(msg, fast[0]):
            fast[1](msg.data, now_ns)
            return
        try:
            decoded = self.wire.decode(msg)
        except MalformedFrame as err:
            self.malformed += 1
            log.debug("node %d ignores %s", self.node, err)
            return
        if decoded is None:
            self.unknown += 1
            return
        name, _node, sig = decoded  # SYNC and RPDO1, well formed, took the fast path above
        if name == "NMT":
            if sig["NMT_Node"] in (0, self.node):
                self._on_nmt(sig["NMT_Command"], now_ns)
        elif self.nmt == NmtState.STOPPED:
            return  # a stopped node only listens to NMT
        elif name == "RPDO2" and self.nmt == NmtState.OPERATIONAL:
            self._on_controlword(sig["Controlword"], now_ns)
        elif name == "SDO_Request":
            self._on_sdo(sig)

    def _on_rpdo1(self, data: bytes | bytearray, now_ns: int) -> None:
        if self.nmt == NmtState.OPERATIONAL:  # latched by the next SYNC
            self._pending = self._unpack_rpdo1(data)

    def tick(self, now_ns: int) -> None:
        """Time-driven duties: boot-up, heartbeat, SYNC watchdog."""
        if not self._booted:
            self._booted = True
            self._boot(now_ns)
        hb_ms = self.od[(0x1017, 0)].value
        if (
            hb_ms
            and "heartbeat_loss" not in self.faults
            and (self._last_heartbeat_ns is None or now_ns - self._last_heartbeat_ns >= hb_ms * 1e6)
        ):
            self._last_heartbeat_ns = now_ns
            self._send("Heartbeat", NMT_State=int(self.nmt))
        if (
            self.state in (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE)
            and self._last_sync_ns is not None
            and now_ns - self._last_sync_ns > self.cfg.watchdog_periods * self.period_s * 1e9
        ):
            self._fault(0x8250, "no SYNC: setpoint watchdog")
        self._coast(now_ns)

    def _coast(self, now_ns: int) -> None:
        """Without SYNCs the motor still moves: run its physics on the drive's own clock,
        holding the last setpoint, or braking once the drive has faulted."""
        period_ns = round(self.period_s * 1e9)
        if self._physics_ns is None or now_ns - self._physics_ns < 2 * period_ns:
            return
        steps = min((now_ns - self._physics_ns) // period_ns - 1, 10_000)
        for _ in range(steps):
            self._step_physics(self.period_s, setpoint=False)
        self._physics_ns += steps * period_ns

    def _send(self, name: str, **signals: int) -> None:
        self._send_frame(self.wire.encode(name, self.node, **signals))

    def _send_frame(self, frame: can.Message) -> None:
        try:
            self.bus.send(frame, timeout=0)
        except can.CanError as err:
            log.warning("virtual drive %d: send failed: %s", self.node, err)

    # -- NMT ---------------------------------------------------------------------------------

    def _boot(self, now_ns: int) -> None:
        self.nmt = NmtState.BOOT_UP
        self._send("Heartbeat", NMT_State=int(NmtState.BOOT_UP))
        self.nmt = NmtState.PRE_OPERATIONAL
        self.state = PowerState.SWITCH_ON_DISABLED
        self._last_heartbeat_ns = now_ns

    def _on_nmt(self, command: int, now_ns: int) -> None:
        if command == NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt = NmtState.STOPPED
            if self.state == PowerState.OPERATION_ENABLED:
                self._fault(0x8130, "stopped by NMT while enabled")
        elif command == NmtCommand.PRE_OPERATIONAL:
            self.nmt = NmtState.PRE_OPERATIONAL
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            # Reset node restores the whole dictionary, reset communication only 0x1000-0x1FFF;
            # either way the drive reboots with its power stage off (the motor stays put).
            defaults = _object_dictionary()
            for key, entry in defaults.items():
                if command == NmtCommand.RESET_NODE or key[0] < 0x2000:
                    self.od[key] = entry
            self._period_s = None
            self.state = PowerState.NOT_READY_TO_SWITCH_ON
            self.controlword = 0
            self._pending = None
            self._last_heartbeat_ns = None
            self._boot(now_ns)

    # -- CiA 402 -----------------------------------------------------------------------------

    def _on_controlword(self, controlword: int, now_ns: int) -> None:
        rising_reset = bool(controlword & 0x80 and not self.controlword & 0x80)
        self.controlword = controlword
        self.od[(0x6040, 0)].value = controlword
        if self.state == PowerState.FAULT:
            if rising_reset and not self._fault_persists():
                self.state = PowerState.SWITCH_ON_DISABLED
                self.fault_code = None
                self._send("EMCY", ErrorCode=0, ErrorRegister=0, ManufacturerData=0)
            return
        command = command_of(controlword)
        if command is None:
            return
        new = TRANSITIONS.get((self.state, command))
        if new is None:
            return
        if new == PowerState.OPERATION_ENABLED:
            # Enabling takes over the present position: the motor must not jump.
            self._target = self._prev_target = self.servo.position
            self._velocity_ff = 0.0
            self._pending = None
            self._last_sync_ns = now_ns
        self.state = new

    def _fault_persists(self) -> bool:
        return "emcy" in self.faults

    def _fault(self, code: int, why: str) -> None:
        if self.state == PowerState.FAULT:
            return
        log.info("virtual drive %d faults: 0x%04X %s", self.node, code, why)
        self.state = PowerState.FAULT
        self.fault_code = code
        register = 0x01 | (0x08 if code == 0x4310 else 0) | (0x10 if code >> 8 == 0x81 else 0)
        self._send("EMCY", ErrorCode=code, ErrorRegister=register, ManufacturerData=0)

    def statusword(self) -> int:
        word = STATUS_BITS.get(self.state, 0) | STATUS_REMOTE
        if self.state == PowerState.OPERATION_ENABLED:
            if abs(self._target - self.servo.position) <= self.od[(0x6065, 0)].value:
                word |= STATUS_TARGET_REACHED
            if self._fe_since_ns is not None:
                word |= STATUS_FOLLOWING_ERROR
        return word

    # -- SYNC: the cyclic exchange -------------------------------------------------------------

    def _on_sync(self, now_ns: int) -> None:
        if self.nmt != NmtState.OPERATIONAL:
            return
        self.syncs += 1
        self._last_sync_ns = now_ns
        self._physics_ns = now_ns
        self._step_physics(self.period_s, setpoint=True)
        if self.state == PowerState.OPERATION_ENABLED and self.od[(0x6060, 0)].value == 8:
            self._check_following_error(now_ns)
        position, statusword = self.position_counts, self.statusword()
        self.od[(0x6064, 0)].value = position
        self.od[(0x606C, 0)].value = round(self.servo.velocity)
        self.od[(0x6041, 0)].value = statusword
        self.od[(0x6061, 0)].value = self.od[(0x6060, 0)].value
        if "feedback_loss" in self.faults:
            return
        self._send_frame(self._encode_tpdo1(statusword, position))
        if self.syncs % self.od[(0x1801, 2)].value == 0:  # written by the master
            velocity = _clamp32(round(self.servo.velocity))
            following_error = _clamp32(round(self._target - self.servo.position))
            self._send_frame(self._encode_tpdo2(velocity, following_error))

    def _step_physics(self, dt: float, setpoint: bool) -> None:
        """One period of the motor; ``setpoint``: a SYNC latched the pending RPDO1."""
        csp = self.od[(0x6060, 0)].value == 8
        if self.state == PowerState.OPERATION_ENABLED and csp:
            if setpoint and self._pending is not None:
                target, velocity = self._pending
                lo, hi = self.od[(0x607D, 1)].value, self.od[(0x607D, 2)].value
                self._prev_target = self._target
                self._target = float(min(max(target, lo), hi))
                self._velocity_ff = float(velocity)
                self._pending = None
            else:  # no new setpoint: hold the last one (real drives extrapolate or hold)
                self._prev_target = self._target
                self._velocity_ff = 0.0
            self.servo.follow(self._prev_target, self._target, self._velocity_ff, dt)
        elif self.state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT):
            self.servo.brake(self.cfg.quick_stop_decel, dt)
            self._target = self._prev_target = self.servo.position
        elif self.state == PowerState.OPERATION_ENABLED:
            self.servo.hold(self._target, dt)
        else:  # power stage off: the motor coasts to a stop on friction
            self.servo.brake(self.cfg.quick_stop_decel / 10.0, dt)
            self._target = self._prev_target = self.servo.position

    @property
    def position_counts(self) -> int:
        return _clamp32(round(self.servo.position))

    def _check_following_error(self, now_ns: int) -> None:
        window = self.od[(0x6065, 0)].value
        if abs(self._target - self.servo.position) <= window:
            self._fe_since_ns = None
            return
        if self._fe_since_ns is None:
            self._fe_since_ns = now_ns
        if now_ns - self._fe_since_ns >= self.od[(0x6066, 0)].value * 1e6:
            self._fault(0x8611, "following error window exceeded")

    # -- SDO server ----------------------------------------------------------------------------

    def _on_sdo(self, sig: dict[str, int]) -> None:
        index, sub, cmd, data = (
            sig["SDO_Index"],
            sig["SDO_Subindex"],
            sig["SDO_Command"],
            sig["SDO_Data"],
        )

        def reply(command: int, value: int = 0) -> None:
            self._send("SDO_Response", SDO_Command=command, SDO_Index=index, SDO_Subindex=sub,
                       SDO_Data=value)  # fmt: skip

        entry = self.od.get((index, sub))
        if entry is None:
            exists = any(i == index for i, _ in self.od)
            return reply(sdo.ABORT, 0x06090011 if exists else 0x06020000)
        if cmd == sdo.UPLOAD:
            self._refresh_live()
            size_cmd = {1: 0x4F, 2: 0x4B, 4: 0x43}[entry.size]
            return reply(size_cmd, sdo.to_u32(entry.value, entry.size) if entry.signed
                         else entry.value & 0xFFFFFFFF)  # fmt: skip
        size = {v: k for k, v in sdo.DOWNLOAD.items()}.get(cmd)
        if size is None:
            return reply(sdo.ABORT, 0x05040001)
        if not entry.writable:
            return reply(sdo.ABORT, 0x06010002)
        if size != entry.size:
            return reply(sdo.ABORT, 0x06070010)
        value = sdo.from_u32(data, size, entry.signed)
        if (entry.lo is not None and value < entry.lo) or (
            entry.hi is not None and value > entry.hi
        ):
            return reply(sdo.ABORT, 0x06090030)
        if index == 0x6060 and self.state == PowerState.OPERATION_ENABLED and value != entry.value:
            return reply(sdo.ABORT, 0x08000022)
        entry.value = value
        self._period_s = None
        if index == 0x6040:
            self._on_controlword(value, self._last_sync_ns or 0)
        return reply(sdo.DOWNLOAD_OK)

    def _refresh_live(self) -> None:
        """The objects that mirror the live state, as they are now (an SDO upload reads them
        in any NMT state, not only as of the last SYNC)."""
        self.od[(0x6064, 0)].value = self.position_counts
        self.od[(0x606C, 0)].value = _clamp32(round(self.servo.velocity))
        self.od[(0x6041, 0)].value = self.statusword()
        self.od[(0x6061, 0)].value = self.od[(0x6060, 0)].value
        self.od[(0x60F4, 0)].value = _clamp32(round(self._target - self.servo.position))

    # -- fault injection -----------------------------------------------------------------------

    def inject(self, fault: str) -> None:
        """Rehearse a failure: heartbeat_loss, feedback_loss, stall, emcy, or clear them all."""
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
            self._fault(0x4310, "over-temperature (injected)")


def _clamp32(value: int) -> int:
    return max(INT32[0], min(INT32[1], value))
