"""A virtual CiA 402 drive (CSP and IP) that speaks CANopen on any python-can bus, as a real one
does.

It boots pre-operational with the CiA 402 predefined PDO mapping (``sim.od``), so a master
must map the PDOs it wants; it serves its dictionary over SDO (expedited and segmented, with
CiA 301's aborts, never answering a received abort), in any NMT state but STOPPED; it runs
the power state machine from the controlword (the table in ``controller.drive.cia402``,
shared with the master); synchronous RPDOs take effect at the next SYNC (with or without a
counter byte), event-driven ones at once; TPDOs go out as their transmission type says. It
protects itself: a SYNC watchdog (EMCY 0x8250), a heartbeat consumer watching the master
(0x1016, EMCY 0x8130), a following-error window (0x8611) and software limits. No EMCY is
sent while STOPPED. Interpolated position mode (7) takes its target from 0x60C1:01 while
controlword bit 4 is set (statusword bit 12). ``left_powered`` boots it as an earlier run
left it (the DBC's mapping, watching the master, operational, switched off). Faults are
injected for tests and rehearsals.

Time comes from ``now_ns`` arguments, so it runs on a wall clock or on simulated time.
"""

from __future__ import annotations

import logging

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
from controller.drive.wire import Frame
from sim import od as od_mod
from sim.homing import SUPPORTED as HOMING_METHODS
from sim.homing import HomingRun, on_limit_switch
from sim.od import Entry, Pdo
from sim.servo import Servo

log = logging.getLogger(__name__)

FAULTS = ("heartbeat_loss", "feedback_loss", "stall", "emcy", "freeze", "clear")
INT32 = (-(2**31), 2**31 - 1)
_SETPOINT_OBJECTS = ((0x607A, 0), (0x60B1, 0), (0x60C1, 1))
_LIVE_POWER = (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE)
CSP, IP, HOMING = 8, 7, 6  # modes of operation (0x6060)
IP_ENABLE = 0x10  # controlword bit 4 in IP mode: interpolation on
# Statusword bits: 11 internal limit active; in homing mode 12 attained, 13 homing error; in
# IP mode 12 interpolation active.
STATUS_INTERNAL_LIMIT = 0x0800
STATUS_IP_ACTIVE = 0x1000
STATUS_HOMING_ATTAINED = 0x1000
STATUS_HOMING_ERROR = 0x2000
LIMIT_SWITCH_EMCY = 0xFF01  # a limit switch hit outside homing (manufacturer-specific)


class VirtualDrive:
    """One simulated drive on ``bus`` answering as node ``node_id``."""

    def __init__(self, bus: can.BusABC, node_id: int = 1, cfg: SimulatorConfig | None = None,
                 *, start_position: int = 0, premapped: bool | None = None) -> None:  # fmt: skip
        self.bus = bus
        self.node = node_id
        self.cfg = cfg or SimulatorConfig()
        self.left_powered = self.cfg.left_powered
        self.premapped = self.cfg.premapped if premapped is None else premapped
        self.premapped = self.premapped or self.left_powered
        self.od = od_mod.dictionary(node_id, self.premapped, self.cfg.drive_modes)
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
        self._fresh_setpoint = False  # a setpoint came since the last SYNC
        self._pending: list[tuple[Pdo, tuple]] = []  # synchronous RPDOs, applied at SYNC
        self._last_sync_ns: int | None = None
        self._physics_ns: int | None = None  # the motor's physics ran up to here
        self._last_heartbeat_ns: int | None = None
        self._master_heard_ns: int | None = None  # the heartbeat consumer's last beat
        self._fe_since_ns: int | None = None
        self._booted = False
        self._period_s: float | None = None  # see period_s
        self._segment: dict | None = None  # a segmented SDO transfer under way
        # Homing: the switches are in the power-up frame ("physical" counts); homing moves the
        # frame the drive reports in: physical = reported + origin.
        self.origin = 0.0
        self._on_limit = False  # on a limit switch at the last SYNC
        self._homing: HomingRun | None = None
        self._homing_attained = False
        self._homing_error = False
        self._compile()

    # -- the dictionary and its PDOs ---------------------------------------------------------

    def _compile(self) -> None:
        """Work out the PDOs (and the SYNC period) once per change of the dictionary: frames
        of every cycle then go straight to their handlers."""
        self._period_s = None
        self._rpdos = {p.cob_id: p for p in od_mod.compile_pdos(self.od, tpdo=False)}
        self._tpdos = od_mod.compile_pdos(self.od, tpdo=True)
        self._sync_id = self.od[(0x1005, 0)].value & 0x7FF
        self._sdo_id = 0x600 + self.node
        self._nmt_id = 0x000
        self._heartbeat_watch = self.od[(0x1016, 1)].value

    @property
    def period_s(self) -> float:
        """The SYNC period the master configured (0x1006, else 0x60C2)."""
        if self._period_s is None:
            us = self.od[(0x1006, 0)].value
            if us:
                self._period_s = us / 1e6
            else:
                value, index = self.od[(0x60C2, 1)].value, self.od[(0x60C2, 2)].value
                self._period_s = value * 10.0**index if value else 0.002
        return self._period_s

    # -- frames in ---------------------------------------------------------------------------

    def handle(self, msg: can.Message, now_ns: int) -> None:
        """React to one received frame; malformed or foreign frames are counted, never fatal."""
        if msg.is_error_frame or msg.is_extended_id:
            self.unknown += 1
            return
        cob, data = msg.arbitration_id, msg.data
        if msg.is_remote_frame:
            self.unknown += 1
        elif cob == self._sync_id:
            if len(data) <= 1:  # with or without the counter byte (0x1019)
                self._on_sync(now_ns)
            else:
                self.malformed += 1
        elif cob in self._rpdos:
            self._on_rpdo(self._rpdos[cob], data, now_ns)
        elif cob == self._nmt_id:
            if len(data) == 2:
                if data[1] in (0, self.node):
                    self._on_nmt(data[0], now_ns)
            else:
                self.malformed += 1
        elif self._heartbeat_watch and cob == 0x700 + (self._heartbeat_watch >> 16):
            self._master_heard_ns = now_ns
        elif cob == self._sdo_id:
            if len(data) != 8:
                self.malformed += 1
            elif self.nmt != NmtState.STOPPED:
                self._on_sdo(bytes(data), now_ns)
        else:
            self.unknown += 1

    def _on_rpdo(self, pdo: Pdo, data: bytes | bytearray, now_ns: int) -> None:
        if len(data) != pdo.layout.size:
            self.malformed += 1
            return
        if self.nmt != NmtState.OPERATIONAL:
            return
        values = pdo.layout.unpack(data)
        if pdo.synchronous:
            self._pending.append((pdo, values))  # latched by the next SYNC
        else:
            self._apply(pdo, values, now_ns)

    def _apply(self, pdo: Pdo, values: tuple, now_ns: int) -> None:
        for key, entry, value in zip(pdo.keys, pdo.entries, values, strict=True):
            entry.value = value
            if key == (0x6040, 0):
                self._on_controlword(value, now_ns)
            elif key in _SETPOINT_OBJECTS:
                self._fresh_setpoint = True

    # -- time --------------------------------------------------------------------------------

    def tick(self, now_ns: int) -> None:
        """Time-driven duties: boot-up, heartbeat (producer and consumer), SYNC watchdog,
        event-driven TPDOs."""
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
            self._send(0x700 + self.node, bytes([int(self.nmt)]))
        if self.state in _LIVE_POWER:
            if (
                self._last_sync_ns is not None
                and now_ns - self._last_sync_ns > self.cfg.watchdog_periods * self.period_s * 1e9
            ):
                self._fault(0x8250, "no SYNC: setpoint watchdog")
            consumer_ms = self._heartbeat_watch & 0xFFFF
            if (consumer_ms and self._master_heard_ns is not None
                    and now_ns - self._master_heard_ns > consumer_ms * 1e6):  # fmt: skip
                self._fault(0x8130, "heartbeat of the master lost")
        if self.nmt == NmtState.OPERATIONAL:
            self._send_event_tpdos(now_ns)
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

    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self.bus.send(Frame.standard(cob_id, data), timeout=0)
        except can.CanError as err:
            log.warning("virtual drive %d: send failed: %s", self.node, err)

    # -- NMT ---------------------------------------------------------------------------------

    def _boot(self, now_ns: int) -> None:
        if self.left_powered:  # found as an earlier run left it: no boot-up, no reset
            self.left_powered = False
            self._left_as_configured(now_ns)
            return
        self.nmt = NmtState.BOOT_UP
        self._send(0x700 + self.node, bytes([int(NmtState.BOOT_UP)]))
        self.nmt = NmtState.PRE_OPERATIONAL
        self.state = PowerState.SWITCH_ON_DISABLED
        self._last_heartbeat_ns = now_ns

    def _left_as_configured(self, now_ns: int) -> None:
        """As a master with the default config left it: mapped (premapped), in CSP at the
        loop's usual period, its heartbeat on and watching the master (who is gone, so no
        watch runs until it is heard), its windows and limits set, operational, switched off
        (READY_TO_SWITCH_ON)."""
        od = self.od
        od[(0x6060, 0)].value = CSP
        od[(0x1006, 0)].value = 2000
        od[(0x1017, 0)].value = 100
        od[(0x1016, 1)].value = 127 << 16 | 300
        od[(0x6065, 0)].value = 2000  # and what the default config sets: twice 1 mm
        od[(0x607D, 1)].value, od[(0x607D, 2)].value = -1_000_000, 1_000_000  # +-1000 mm
        self._compile()
        self.nmt = NmtState.OPERATIONAL
        self.state = PowerState.READY_TO_SWITCH_ON
        self._last_heartbeat_ns = now_ns

    def _on_nmt(self, command: int, now_ns: int) -> None:
        if command == NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt = NmtState.STOPPED  # first: a stopped node sends no EMCY (CiA 301)
            if self.state in _LIVE_POWER:
                self._fault(0x8130, "stopped by NMT while enabled")
        elif command == NmtCommand.PRE_OPERATIONAL:
            self.nmt = NmtState.PRE_OPERATIONAL
            self._pending.clear()
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            # Reset node restores the whole dictionary, reset communication only 0x1000-0x1FFF;
            # either way the drive reboots with its power stage off (the motor stays put).
            defaults = od_mod.dictionary(self.node, self.premapped, self.cfg.drive_modes)
            for key, entry in defaults.items():
                if command == NmtCommand.RESET_NODE or key[0] < 0x2000:
                    self.od[key] = entry
            self._compile()
            self.state = PowerState.NOT_READY_TO_SWITCH_ON
            self.controlword = 0
            self._pending.clear()
            self._segment = None
            self._master_heard_ns = None
            self._last_heartbeat_ns = None
            self._boot(now_ns)

    # -- CiA 402 -----------------------------------------------------------------------------

    def _on_controlword(self, controlword: int, now_ns: int) -> None:
        rising_reset = bool(controlword & 0x80 and not self.controlword & 0x80)
        rising_start = bool(controlword & 0x10 and not self.controlword & 0x10)
        self.controlword = controlword
        self.od[(0x6040, 0)].value = controlword
        if self.state == PowerState.FAULT:
            if rising_reset and not self._fault_persists():
                self.state = PowerState.SWITCH_ON_DISABLED
                self.fault_code = None
                self.od[(0x1001, 0)].value = 0
                self._emcy(0, 0)
            return
        command = command_of(controlword)
        if command is None:
            return
        new = TRANSITIONS.get((self.state, command))
        if new is None:
            self._on_homing_bit(controlword, rising_start)
            return
        if new == PowerState.OPERATION_ENABLED:
            # Enabling takes over the present position: the motor must not jump.
            self._target = self._prev_target = self.servo.position
            self.od[(0x607A, 0)].value = round(self.servo.position)
            self._velocity_ff = 0.0
            self._fresh_setpoint = False
            self._last_sync_ns = now_ns
        self.state = new
        if new != PowerState.OPERATION_ENABLED:
            self._homing = None  # leaving operation ends a homing under way (not attained)
        self._refresh_live()

    def _on_homing_bit(self, controlword: int, rising: bool) -> None:
        """Bit 4 in homing mode: its rising edge starts the homing, clearing it halts one."""
        if self.od[(0x6060, 0)].value != HOMING or self.state != PowerState.OPERATION_ENABLED:
            return
        if rising:
            method = self.od[(0x6098, 0)].value
            self._homing_attained = self._homing_error = False
            if method not in HOMING_METHODS:
                self._homing, self._homing_error = None, True
                return
            self._homing = HomingRun(self.cfg, method, self.od[(0x6099, 1)].value,
                                     self.od[(0x6099, 2)].value, self.od[(0x609A, 0)].value,
                                     self.physical_position)  # fmt: skip
        elif not controlword & 0x10 and self._homing is not None:
            self._homing.halt()

    def _onto_limit_switch(self) -> bool:
        """Whether the motor came onto a limit switch since the last SYNC (standing on one,
        say after a reset, or leaving it, is allowed: the way off must stay open)."""
        on = on_limit_switch(self.cfg, self.physical_position)
        entered = on and not self._on_limit
        self._on_limit = on
        return entered

    @property
    def physical_position(self) -> float:
        return self.servo.position + self.origin

    def _finish_homing(self, run: HomingRun) -> None:
        self._homing = None
        if run.halted:
            log.info("virtual drive %d: homing halted", self.node)
            return
        if run.error is not None or run.home is None:
            log.info("virtual drive %d: homing error: %s", self.node, run.error)
            self._homing_error = True
            return
        new_origin = run.home - self.od[(0x607C, 0)].value  # home reads as the home offset
        shift = self.origin - new_origin
        self.servo.position += shift
        self._target += shift
        self._prev_target += shift
        self.origin = new_origin
        self._homing_attained = True
        log.info("virtual drive %d: homed by method %d at %d (physical)", self.node, run.method,
                 round(run.home))  # fmt: skip

    def _fault_persists(self) -> bool:
        return "emcy" in self.faults

    def _fault(self, code: int, why: str) -> None:
        if self.state == PowerState.FAULT:
            return
        log.info("virtual drive %d faults: 0x%04X %s", self.node, code, why)
        self.state = PowerState.FAULT
        self._homing = None
        self.fault_code = code
        register = 0x01 | (0x08 if code == 0x4310 else 0) | (0x10 if code >> 8 == 0x81 else 0)
        self.od[(0x1001, 0)].value = register
        self._emcy(code, register)

    def _emcy(self, code: int, register: int) -> None:
        if self.nmt != NmtState.STOPPED:  # a stopped node sends nothing but heartbeats
            self._send(0x080 + self.node, code.to_bytes(2, "little") + bytes([register]) + bytes(5))

    def statusword(self) -> int:
        word = STATUS_BITS.get(self.state, 0) | STATUS_REMOTE
        if on_limit_switch(self.cfg, self.physical_position):
            word |= STATUS_INTERNAL_LIMIT
        if self.state == PowerState.OPERATION_ENABLED and self.od[(0x6060, 0)].value == HOMING:
            running = self._homing is not None and not self._homing.done
            if not running:
                word |= STATUS_TARGET_REACHED
            if self._homing_attained:
                word |= STATUS_HOMING_ATTAINED
            if self._homing_error:
                word |= STATUS_HOMING_ERROR
        elif self.state == PowerState.OPERATION_ENABLED:
            if abs(self._target - self.servo.position) <= self.od[(0x6065, 0)].value:
                word |= STATUS_TARGET_REACHED
            if self._fe_since_ns is not None:
                word |= STATUS_FOLLOWING_ERROR
            if self._interpolating():
                word |= STATUS_IP_ACTIVE
        return word

    def _interpolating(self) -> bool:
        """In IP mode with the interpolation on (controlword bit 4)."""
        return self.od[(0x6060, 0)].value == IP and bool(self.controlword & IP_ENABLE)

    def _cyclic(self) -> bool:
        """Following cyclic setpoints: CSP, or IP with the interpolation on."""
        return self.od[(0x6060, 0)].value == CSP or self._interpolating()

    # -- SYNC: the cyclic exchange -------------------------------------------------------------

    def _on_sync(self, now_ns: int) -> None:
        if self.nmt != NmtState.OPERATIONAL:
            return
        self.syncs += 1
        self._last_sync_ns = now_ns
        self._physics_ns = now_ns
        if self._pending:
            for pdo, values in self._pending:
                self._apply(pdo, values, now_ns)
            self._pending.clear()
        self._step_physics(self.period_s, setpoint=True)
        if self.state == PowerState.OPERATION_ENABLED and self._cyclic():
            self._check_following_error(now_ns)
            if self._onto_limit_switch():
                self._fault(LIMIT_SWITCH_EMCY, "limit switch hit")
        else:
            self._on_limit = on_limit_switch(self.cfg, self.physical_position)
        self._refresh_live()
        if "feedback_loss" in self.faults:
            return
        for pdo in self._tpdos:
            if pdo.transmission_type == 0 or pdo.synchronous is False:
                continue
            pdo.syncs += 1
            if pdo.syncs >= pdo.transmission_type:
                pdo.syncs = 0
                self._send_tpdo(pdo, now_ns)

    def _send_tpdo(self, pdo: Pdo, now_ns: int) -> None:
        data = pdo.layout.pack(*[e.value for e in pdo.entries])
        pdo.last_data, pdo.sent_ns = data, now_ns
        self._send(pdo.cob_id, data)

    def _send_event_tpdos(self, now_ns: int) -> None:
        """Event-driven TPDOs (254/255): on a change of what they carry, or by the event timer."""
        if "feedback_loss" in self.faults:
            return
        refreshed = False
        for pdo in self._tpdos:
            if pdo.synchronous:
                continue
            if not refreshed:
                self._refresh_live()
                refreshed = True
            data = pdo.layout.pack(*[e.value for e in pdo.entries])
            timer_due = pdo.event_ms and now_ns - pdo.sent_ns >= pdo.event_ms * 1e6
            if data != pdo.last_data or timer_due:
                self._send_tpdo(pdo, now_ns)

    def _refresh_live(self) -> None:
        """The objects that mirror the live state, as they are now (what TPDOs carry, and what
        an SDO upload reads in any NMT state)."""
        od = self.od
        od[(0x6064, 0)].value = self.position_counts
        od[(0x606C, 0)].value = _clamp32(round(self.servo.velocity))
        od[(0x6041, 0)].value = self.statusword()
        od[(0x6061, 0)].value = od[(0x6060, 0)].value
        od[(0x60F4, 0)].value = _clamp32(round(self._target - self.servo.position))

    def _step_physics(self, dt: float, setpoint: bool) -> None:
        """One period of the motor; ``setpoint``: a SYNC latched the setpoint objects."""
        cyclic = self._cyclic()
        if self.state == PowerState.OPERATION_ENABLED and cyclic and "freeze" in self.faults:
            self._prev_target = self._target = self.servo.position  # takes nothing, reports
            self._fresh_setpoint = False  # no error: a drive in another mode would do so
        elif self.state == PowerState.OPERATION_ENABLED and cyclic:
            self._prev_target = self._target
            if setpoint and self._fresh_setpoint:
                lo, hi = self.od[(0x607D, 1)].value, self.od[(0x607D, 2)].value
                source = (0x60C1, 1) if self._interpolating() else (0x607A, 0)
                self._target = float(min(max(self.od[source].value, lo), hi))
                self._velocity_ff = float(self.od[(0x60B1, 0)].value)
                self._fresh_setpoint = False
            else:  # no new setpoint: hold the last one (real drives extrapolate or hold)
                self._velocity_ff = 0.0
            self.servo.follow(self._prev_target, self._target, self._velocity_ff, dt)
        elif self.state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT):
            self.servo.brake(self.cfg.quick_stop_decel, dt)
            self._target = self._prev_target = self.servo.position
        elif self.state == PowerState.OPERATION_ENABLED and self._homing is not None:
            run = self._homing
            self._prev_target = self._target
            self._target = run.step(self.physical_position, dt) - self.origin
            self.servo.follow(self._prev_target, self._target, run.velocity, dt)
            if run.done:
                self._finish_homing(run)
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

    def _on_sdo(self, data: bytes, now_ns: int) -> None:
        cmd = data[0]
        ccs = cmd >> 5
        if cmd == sdo.ABORT:  # CiA 301: an abort is never answered
            self._segment = None
            return
        if ccs in (0, 3):  # a download or upload segment
            self._on_segment(cmd, data)
            return
        index, sub = int.from_bytes(data[1:3], "little"), data[3]
        self._segment = None
        entry = self.od.get((index, sub))
        if ccs not in (1, 2):
            return self._abort(index, sub, 0x05040001)
        if entry is None:
            exists = any(i == index for i, _ in self.od)
            return self._abort(index, sub, 0x06090011 if exists else 0x06020000)
        if ccs == 2:  # initiate upload
            self._refresh_live()
            if entry.text is not None:
                text = entry.text
                if len(text) <= 4:
                    return self._reply(
                        0x43 | (4 - len(text)) << 2, index, sub, text.ljust(4, b"\0")
                    )
                self._segment = {"upload": True, "data": text, "toggle": 0}
                return self._reply(0x41, index, sub, len(text).to_bytes(4, "little"))
            size_cmd = {1: 0x4F, 2: 0x4B, 4: 0x43}[entry.size]
            raw = sdo.to_u32(entry.value, entry.size) if entry.signed else entry.value
            return self._reply(size_cmd, index, sub, raw.to_bytes(4, "little"))
        # initiate download
        if not entry.writable:
            return self._abort(index, sub, od_mod.READ_ONLY)
        if cmd & 0x02:  # expedited
            n = 4 - ((cmd >> 2) & 0x03) if cmd & 0x01 else entry.size
            self._download(index, sub, entry, data[4 : 4 + n], now_ns)
        else:
            self._segment = {"upload": False, "index": index, "sub": sub, "data": b"",
                             "toggle": 0}  # fmt: skip
            self._reply(0x60, index, sub, bytes(4))

    def _download(self, index: int, sub: int, entry: Entry, raw: bytes, now_ns: int) -> None:
        if len(raw) != entry.size:
            return self._abort(index, sub, 0x06070010)
        value = int.from_bytes(raw, "little", signed=entry.signed)
        if (entry.lo is not None and value < entry.lo) or (
            entry.hi is not None and value > entry.hi
        ):
            return self._abort(index, sub, 0x06090030)
        if index == 0x6060 and self.state == PowerState.OPERATION_ENABLED and value != entry.value:
            return self._abort(index, sub, od_mod.DEVICE_STATE)
        if od_mod.is_pdo_object(index):
            refusal = od_mod.pdo_write_refusal(self.od, index, sub, value,
                                               self.nmt == NmtState.OPERATIONAL)  # fmt: skip
            if refusal is not None:
                return self._abort(index, sub, refusal)
        entry.value = value
        self._compile()
        if index == 0x6040:
            self._on_controlword(value, self._last_sync_ns or now_ns)
        self._reply(0x60, index, sub, bytes(4))

    def _on_segment(self, cmd: int, data: bytes) -> None:
        seg = self._segment
        toggle = (cmd >> 4) & 1
        if seg is None or toggle != seg["toggle"]:
            self._segment = None
            return self._abort(0, 0, 0x05030000 if seg is not None else 0x05040001)
        seg["toggle"] ^= 1
        if seg["upload"]:
            if cmd & 0xEF != 0x60:
                return self._abort(0, 0, 0x05040001)
            chunk, seg["data"] = seg["data"][:7], seg["data"][7:]
            last = not seg["data"]
            reply = toggle << 4 | (7 - len(chunk)) << 1 | int(last)
            if last:
                self._segment = None
            self._send(0x580 + self.node, bytes([reply]) + chunk.ljust(7, b"\0"))
            return
        n = 7 - ((cmd >> 1) & 0x07)
        seg["data"] += data[1 : 1 + n]
        self._send(0x580 + self.node, bytes([0x20 | toggle << 4]) + bytes(7))
        if cmd & 0x01:  # the last segment
            self._segment = None
            index, sub = seg["index"], seg["sub"]
            entry = self.od[(index, sub)]
            if entry.text is not None:
                entry.text = seg["data"]
                entry.size = len(entry.text)
            else:
                self._abort(index, sub, 0x06070010)

    def _reply(self, command: int, index: int, sub: int, payload: bytes) -> None:
        self._send(
            0x580 + self.node,
            bytes([command]) + index.to_bytes(2, "little") + bytes([sub]) + payload[:4],
        )

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._reply(sdo.ABORT, index, sub, code.to_bytes(4, "little"))

    # -- fault injection -----------------------------------------------------------------------

    def inject(self, fault: str) -> None:
        """Rehearse a failure: heartbeat_loss, feedback_loss, stall, emcy, freeze (the drive
        takes no setpoint and says nothing of it, as one left in another mode), or clear
        them all."""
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
