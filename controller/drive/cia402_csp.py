"""The CiA 402 position profile: the first drive profile (see profile.py), in cyclic
synchronous position (CSP) or, where the drive has no CSP, interpolated position (IP) mode.

Every cycle SYNC, then each drive's setpoint PDO (target, velocity offset), and its
controlword when it changes (or with every setpoint where the drive's PDOs make them share
one); its statusword, position and more come back. Which object travels in which PDO is the
drive's layout (``layout.py``): the DBC's by default, else what the drive can map. The other
frames come from the DBC (``wire.py``). Bring-up is CiA 301's order, planned from the drive's
dictionary (``startup.py``); PDOs go out only once the drive is operational. The power state
machine is CiA 402's (``cia402.py``), a power request becoming the controlword the drive's
state needs; in IP mode controlword bit 4 enables the interpolation and statusword bit 12
shows it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from typing import TYPE_CHECKING

import can

from controller.drive.cia402 import (
    ENABLE_PATH,
    POWERED,
    SWITCHED_OFF,
    Command,
    PowerState,
    decode_statusword,
)
from controller.drive.dictionary import DictionaryError
from controller.drive.layout import IP, CyclicCodec, Layout, Role, default_layout
from controller.drive.nmt import nmt_state_name
from controller.drive.node import DriveView
from controller.drive.profile import (
    STEP_TIMEOUT_NS,
    BusProtocol,
    CyclicFrame,
    DriveProtocol,
    FastHandler,
    Identity,
    Power,
    Received,
    StartupError,
    Steps,
    wait_until,
)
from controller.drive.sdo import SdoClient
from controller.drive.startup import DriveStartup, dictionary_of, soft_limit_counts
from controller.drive.wire import MalformedFrame, Wire, frame_length
from controller.faults import FaultKind

if TYPE_CHECKING:
    from controller.config import AxisConfig, Config
    from controller.drive.scaling import Scaling
    from controller.trace.frames import FrameTable
    from controller.trace.series import BusSeries

log = logging.getLogger(__name__)

RESET_TRIES = 5
MASTER_OPERATIONAL = 0x05  # the NMT state the master's own heartbeat announces
CSP, HOMING = 8, 6  # modes of operation (0x6060)
HOMING_START = 0x10  # controlword bit 4 in homing mode: its rising edge starts the homing
IP_ENABLE = 0x10  # controlword bit 4 in interpolated position mode: interpolation on
# Statusword bits in homing mode (CiA 402): 10 target reached, 12 attained, 13 error.
HOMING_REACHED, HOMING_ATTAINED, HOMING_ERROR = 0x0400, 0x1000, 0x2000

FEEDBACK_FRAMES = frozenset({"TPDO1", "TPDO2"})
SETPOINT_FRAMES = frozenset({"RPDO1", "RPDO2"})
_OPERATION_ENABLED = PowerState.OPERATION_ENABLED
_QUICK_STOP_ACTIVE = PowerState.QUICK_STOP_ACTIVE
_NO_FRAMES: list[can.Message] = []


class Cia402Bus(BusProtocol):
    """SYNC, the master's heartbeat (which the drives watch, 0x1016) and the SDO client,
    once for all the CiA 402 drives on the bus."""

    def __init__(self, cfg: Config, axes: tuple[AxisConfig, ...]) -> None:
        super().__init__(cfg, axes)
        self.wire = Wire([a.node_id for a in axes])
        self.sdo = SdoClient(self.wire)
        self.drives: dict[int, Cia402Drive] = {}
        self._sync = [self.wire.encode("SYNC")]
        self._heartbeat = self.wire.heartbeat(cfg.bus.master_node_id, MASTER_OPERATIONAL)
        self._heartbeat_ns = cfg.bus.master_heartbeat_ms * 1_000_000
        self._next_heartbeat_ns = 0

    def frame_ids(self) -> set[int]:
        return {0x000, 0x080, 0x700 + self.cfg.bus.master_node_id}  # NMT, SYNC, our heartbeat

    @classmethod
    def cyclic_load(cls, cfg: Config, axes: tuple[AxisConfig, ...]) -> list[CyclicFrame]:
        return [("SYNC", 1.0, frame_length("SYNC")),
                ("Heartbeat", cfg.loop.period_ms / cfg.bus.master_heartbeat_ms,
                 frame_length("Heartbeat"))]  # fmt: skip

    @classmethod
    def decode_trace(cls, table: FrameTable, cfg: Config,
                     axes: tuple[AxisConfig, ...]) -> BusSeries:  # fmt: skip
        from controller.drive import cia402_trace

        return cia402_trace.decode(table, cfg, axes)

    def leading_frames(self, now_ns: int) -> list[can.Message]:
        return self._sync

    def trailing_frames(self, now_ns: int) -> list[can.Message]:
        due = now_ns >= self._next_heartbeat_ns
        if not self.sdo.outgoing and not due:
            return _NO_FRAMES
        out = list(self.sdo.outgoing)  # segments and aborts queued by the last replies
        self.sdo.outgoing.clear()
        if due:
            self._next_heartbeat_ns = now_ns + self._heartbeat_ns
            out.append(self._heartbeat)
        return out

    def receive(self, msg: can.Message, now_ns: int) -> Received:
        try:
            decoded = self.wire.decode(msg)
        except MalformedFrame:
            self._explain_bad_feedback(msg)
            return Received.MALFORMED
        if decoded is None:
            return Received.FOREIGN
        name, node, sig = decoded
        if name == "SDO_Response":
            self.sdo.on_response(node, sig)
            return Received.HANDLED
        drive = self.drives.get(node)
        if drive is None:
            return Received.FOREIGN
        if name in FEEDBACK_FRAMES:  # the drive's are the layout's, on the fast path only
            self._explain_bad_feedback(msg)
            return Received.MALFORMED
        if name in SETPOINT_FRAMES:  # a master's (another's, or ours read back): not ours
            return Received.HANDLED
        drive.view.on_frame(name, sig, now_ns)
        return Received.HANDLED

    def _explain_bad_feedback(self, msg: can.Message) -> None:
        """Feedback of the wrong shape: say what it means (the mapping differs)."""
        for drive in self.drives.values():
            for pdo in drive.layout.tpdos:
                if pdo.cob_id(drive.node) == msg.arbitration_id:
                    drive.view.bad_feedback = (
                        f"{pdo.name} from node {drive.node} is {len(msg.data)} bytes, the "
                        f"layout maps {pdo.length}: the drive's PDO mapping differs"
                    )

    def poll(self, now_ns: int) -> None:
        self.sdo.poll(now_ns)


class Cia402Drive(DriveProtocol):
    """One CiA 402 drive in cyclic synchronous position mode."""

    bus_protocol = Cia402Bus

    def __init__(self, cfg: AxisConfig, config: Config, bus: BusProtocol, scaling: Scaling,
                 now_ns: Callable[[], int]) -> None:  # fmt: skip
        super().__init__(cfg, config, bus, scaling, now_ns)
        assert isinstance(bus, Cia402Bus)
        self.node = cfg.node_id
        self.bus = bus
        bus.drives[self.node] = self
        self.wire = bus.wire
        self.view = DriveView(self.node)
        self.controlword = 0
        self.sent_controlword: int | None = None  # the last one that went out (RPDO2)
        self._mode = CSP  # what bring-up and homing last wrote to 0x6060
        self._limits_written: tuple[int, int] | None = None  # 0x607D:01, :02 as written
        self._homing_methods: tuple[int, ...] | None = None  # 0x60E3, once read
        self._setpoint: tuple[int, int] | None = None  # next setpoint (counts, counts/s)
        self.outbox: list[can.Message] = []  # bring-up frames (SDO, NMT) for the next cycle
        try:
            dictionary = dictionary_of(cfg, config.base_dir)
            self._dictionary_error: str | None = None
        except DictionaryError as err:  # said at bring-up, where it stops this drive only
            dictionary, self._dictionary_error = None, f"axis.cia402.eds: {err}"
        self.startup = DriveStartup(cfg, config.loop, config.bus, self.wire, bus.sdo,
                                    self.outbox.append, now_ns, dictionary)  # fmt: skip
        self.layout: Layout = default_layout(CSP, config.loop.tpdo2_every)
        self.codec = CyclicCodec(self.layout, self.node)
        self.operational = False  # NMT started and answering: its PDOs may go out

    @classmethod
    def cyclic_load(cls, cfg: AxisConfig, config: Config) -> list[CyclicFrame]:
        return [("RPDO1", 1.0, frame_length("RPDO1")),
                ("TPDO1", 1.0, frame_length("TPDO1")),
                ("TPDO2", 1.0 / config.loop.tpdo2_every, frame_length("TPDO2")),
                ("Heartbeat", config.loop.period_ms / cfg.heartbeat_ms,
                 frame_length("Heartbeat"))]  # fmt: skip

    @property
    def feedback(self) -> DriveView:
        return self.view

    # -- bring-up ------------------------------------------------------------------------------

    def identify(self) -> Generator[None, None, Identity]:
        ident = yield from self.startup.identify()
        word = ident.device.get("statusword")
        # A drive found in FAULT says so before anything is configured (`motion reset` can
        # clear it over SDO); any other state waits for its TPDO1.
        if (
            word is not None
            and self.view.statusword is None
            and decode_statusword(word) is (PowerState.FAULT)
        ):
            self.view.set_statusword(word)
        return ident

    def configure(self) -> Steps:
        """Planned from the drive's dictionary (startup.py); a failure puts back what it
        changed and releases the drive's watch on us before it is raised. Then NMT start,
        and the PDOs once fresh feedback shows the drive operational."""
        if self._dictionary_error is not None:
            raise StartupError(FaultKind.STARTUP, self._dictionary_error)
        self.operational = False
        try:
            yield from self.startup.configure(self.scaling)
        except StartupError:
            yield from self.startup.restore()
            raise
        self._mode = self.startup.mode
        self.view.ip = self._mode == IP
        self.layout = self.startup.layout
        self.codec = CyclicCodec(self.layout, self.node)
        if self.on_layout is not None:
            self.on_layout()
        self._limits_written = soft_limit_counts(self.cfg, self.scaling)
        self.sent_controlword = None
        yield  # NMT start goes out with this cycle's frames
        self.view.forget()  # nothing received before the start counts
        self.configured = True
        carrier = self.layout.pdo_of(Role.POSITION)
        frame = "position feedback" if carrier is None else carrier.name
        yield from wait_until(lambda: self.view.last_feedback_ns is not None, self.now_ns,
                              lambda: StartupError(FaultKind.STARTUP_NO_REPLY,
                                                   f"node {self.node} sends no {frame} within "
                                                   "1 s of NMT start"))  # fmt: skip
        self.operational = True

    # -- homing ------------------------------------------------------------------------------

    def home(self, method: int, speed_search: float, speed_zero: float, acceleration: float,
             offset: float, timeout_ns: int) -> Steps:  # fmt: skip
        """CiA 402 homing (the axis has held the method against ``homing_methods``): out of
        operation for the mode change (some drives refuse it while enabled), 0x6060 = 6
        confirmed by 0x6061, the parameters, enable, a rising edge of controlword bit 4, then
        statusword bit 12 (attained) with 10 (reached), or 13 (error)."""
        k = abs(self.scaling.counts_per_unit)
        yield from self._set_mode(HOMING)
        for index, sub, value, size in (
            (0x6098, 0, method, 1),
            (0x6099, 1, round(speed_search * k), 4),
            (0x6099, 2, round(speed_zero * k), 4),
            (0x609A, 0, round(acceleration * k), 4),
            (0x607C, 0, self.scaling.position_counts(offset), 4),
        ):
            yield from self.startup.write(index, sub, value, size)
        yield from self._until(lambda: self._power_up(), "OPERATION_ENABLED for homing")
        self.controlword = int(Command.ENABLE_OPERATION) | HOMING_START
        deadline = self.now_ns() + timeout_ns
        yield  # the edge goes out with the next cycle
        while True:
            word = self.view.statusword or 0
            if word & HOMING_ERROR or not self.view.following:
                why = "homing error (statusword bit 13)" if word & HOMING_ERROR else (
                    f"the drive left OPERATION_ENABLED ({self.view.state_name})")  # fmt: skip
                break
            if word & HOMING_ATTAINED and word & HOMING_REACHED:
                self.controlword = int(Command.ENABLE_OPERATION)
                return
            if self.now_ns() > deadline:
                why = f"not attained within {timeout_ns / 1e9:g} s"
                break
            yield
        self.controlword = int(Command.ENABLE_OPERATION)  # bit 4 cleared: the homing halts
        deadline = self.now_ns() + STEP_TIMEOUT_NS
        while (self.view.following and not (self.view.statusword or 0) & HOMING_REACHED
               and self.now_ns() < deadline):  # fmt: skip
            yield  # the drive brakes its own motion to a stop
        where = self.view.position_counts
        shown = "unknown" if where is None else f"{self.scaling.position(where):.6g}"
        raise StartupError(FaultKind.HOMING, f"homing method {method} failed: {why}; statusword "
                           f"0x{word:04X}, at {shown} {self.cfg.unit}")  # fmt: skip

    def prepare_enable(self) -> Steps:
        if self._mode != self.startup.mode:  # homing left the drive in mode 6
            yield from self._set_mode(self.startup.mode)
        yield from self._cover_position()

    def _cover_position(self) -> Steps:
        """0x607D must take in where the motor stands: a drive clamps its target to its
        software limits, so enabling outside them would pull the motor there at whatever
        speed its loop gives. Widened to include the position until an enable finds the
        motor inside again (the controller lets it only come back meanwhile)."""
        counts = self.view.position_counts
        if counts is None:
            return
        lo, hi = soft_limit_counts(self.cfg, self.scaling)
        want = (min(lo, round(counts)), max(hi, round(counts)))
        if want == self._limits_written:
            return
        for sub, value in ((1, want[0]), (2, want[1])):
            if self._limits_written is None or value != self._limits_written[sub - 1]:
                yield from self.startup.write(0x607D, sub, value, 4)
        self._limits_written = want
        if want != (lo, hi):
            log.warning("axis %s: at %.6g %s, outside its soft limits %s: 0x607D widened to "
                        "hold it there; only moves back inside are accepted", self.cfg.name,
                        self.scaling.position(counts), self.cfg.unit,
                        list(self.cfg.soft_limits))  # fmt: skip

    def _set_mode(self, mode: int) -> Steps:
        """Out of operation (disable operation, or the enable path up to SWITCHED_ON), the
        mode written and confirmed by 0x6061."""
        if self.view.state in (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE):
            self.controlword = int(Command.SWITCH_ON)  # 5: disable operation
            yield from self._until(lambda: not self.view.following, "SWITCHED_ON for a mode change")
        self._mode = mode
        yield from self.startup.write(0x6060, 0, mode, 1)
        shown = yield from self.startup.read(0x6061, 0, signed=True)
        if shown != mode:
            raise StartupError(FaultKind.HOMING, f"node {self.node} shows mode {shown} "
                               f"(0x6061) after 0x6060 = {mode}")  # fmt: skip

    def _power_up(self) -> bool:
        """One step of the enable path; True once it follows (OPERATION_ENABLED)."""
        self.request(Power.ENABLE)
        return self.view.following

    def homing_methods(self) -> Generator[None, None, tuple[int, ...] | None]:
        """0x60E3, read once (a drive's list does not change while it runs)."""
        if self._homing_methods is None:
            count = yield from self.startup.read(0x60E3, 0, optional=True)
            if count is None:
                return None  # the drive does not list them: it will say so itself
            methods = []
            for sub in range(1, count + 1):
                m = yield from self.startup.read(0x60E3, sub, signed=True)
                assert m is not None
                methods.append(m)
            self._homing_methods = tuple(methods)
        return self._homing_methods

    def _until(self, done: Callable[[], bool], what: str) -> Steps:
        return wait_until(done, self.now_ns, lambda: StartupError(
            FaultKind.HOMING, f"drive node {self.node}: {what}: no reply within 1 s (now "
            f"{self.view.state_name})"))  # fmt: skip

    def release(self) -> Steps:
        """0x1016:01 = 0: the drive stops watching the master's heartbeat, which ends with
        this process (a drive whose consumer times out raises EMCY 0x8130 and often faults,
        so the next command would find it in FAULT). Once, and only where bring-up set it;
        bring-up sets it again."""
        yield from self.startup.release()

    # -- power ---------------------------------------------------------------------------------

    def request(self, power: Power) -> None:
        self.power = power
        state = self.view.state
        if power is Power.ENABLE:
            command = ENABLE_PATH.get(state)
            if command is not None:
                self.controlword = int(command)
            elif state is _OPERATION_ENABLED:  # (in IP mode, interpolation on too)
                self.controlword = int(Command.ENABLE_OPERATION) | (
                    IP_ENABLE if self._mode == IP else 0)  # fmt: skip
        elif power is Power.QUICK_STOP:
            self.controlword = int(Command.QUICK_STOP)
        elif state in POWERED:  # off: from quick stop by 'disable voltage' (transition 12),
            quick = state is _QUICK_STOP_ACTIVE  # else by 'shutdown' (8)
            self.controlword = int(Command.DISABLE_VOLTAGE if quick else Command.SHUTDOWN)
        elif self.view.stale and self.view.powered:  # silent, may have torque: 'disable
            self.controlword = int(Command.DISABLE_VOLTAGE)  # voltage' is off from any state
        elif self.controlword not in SWITCHED_OFF:  # never leave a word that enables
            self.controlword = int(Command.SHUTDOWN)

    def describe_power(self) -> str:
        return f"controlword 0x{self.controlword:02X}"

    def reset_fault(self) -> Steps:
        """A rising edge of controlword bit 7, confirmed by the statusword; retried. Before
        the cyclic exchange runs (a drive found in FAULT at start-up), over SDO."""
        self.power = Power.OFF
        if not self.configured:
            yield from self._reset_fault_by_sdo()
            return
        for _ in range(RESET_TRIES):
            if self.view.state is not PowerState.FAULT:
                return
            self.controlword = int(Command.DISABLE_VOLTAGE)
            yield
            self.controlword = int(Command.FAULT_RESET)
            deadline = self.now_ns() + STEP_TIMEOUT_NS // 5
            while self.view.state is PowerState.FAULT and self.now_ns() < deadline:
                yield
        if self.view.state is PowerState.FAULT:
            raise StartupError(FaultKind.STARTUP, f"drive node {self.node} stays in FAULT "
                               f"after {RESET_TRIES} resets")  # fmt: skip

    def _reset_fault_by_sdo(self) -> Steps:
        for _ in range(RESET_TRIES):
            word = yield from self.startup.read(0x6041, 0)
            assert word is not None
            self.view.set_statusword(word)
            if self.view.state is not PowerState.FAULT:
                return
            yield from self.startup.write(0x6040, 0, int(Command.DISABLE_VOLTAGE), 2)
            yield from self.startup.write(0x6040, 0, int(Command.FAULT_RESET), 2)
        raise StartupError(FaultKind.STARTUP, f"drive node {self.node} stays in FAULT after "
                           f"{RESET_TRIES} resets")  # fmt: skip

    # -- setpoints and frames ------------------------------------------------------------------

    @property
    def setpoint(self) -> tuple[int, int] | None:
        return self._setpoint

    def command(self, position: float, velocity: float) -> None:
        sc = self.scaling
        self._setpoint = (sc.position_counts(position), sc.velocity_counts(velocity))

    def hold(self) -> None:
        if self._setpoint is not None:
            self._setpoint = (self._setpoint[0], 0)

    def track_actual(self) -> None:
        counts = self.view.position_counts
        if counts is not None and self.configured:
            self._setpoint = (round(counts), 0)

    def frames(self) -> list[can.Message]:
        """Bring-up frames (SDO, NMT: NMT start before any PDO), then, once operational, the
        setpoint and the controlword (on a change, unless it rides with the setpoint)."""
        out: list[can.Message] = []
        if self.outbox:  # empty in normal cycles
            out += self.outbox
            self.outbox.clear()
        if not self.operational:
            return out
        codec = self.codec
        if self._setpoint is not None:
            out += codec.setpoint_frames(self._setpoint[0], self._setpoint[1], self.controlword)
            if codec.controlword_rides:
                self.sent_controlword = self.controlword
        if self.controlword != self.sent_controlword and not codec.controlword_rides:
            out += codec.control_frame(self.controlword, self._setpoint)
            self.sent_controlword = self.controlword
        return out

    def frame_ids(self) -> set[int]:
        """Its CiA 301 predefined connection set: EMCY, four TPDOs and RPDOs, SDO, heartbeat."""
        n = self.node
        return {0x80 + n, *(base + n for base in range(0x180, 0x580, 0x80)), 0x580 + n,
                0x600 + n, 0x700 + n}  # fmt: skip

    def fast_feedback(self) -> dict[int, FastHandler]:
        return self.codec.feedback(self.view.handler)

    def switch_off_directly(self, send: Callable[[can.Message], bool]) -> str | None:
        if self.view.state in POWERED:
            word, self.power = Command.QUICK_STOP, Power.QUICK_STOP
        elif self.sent_controlword == Command.ENABLE_OPERATION:
            word, self.power = Command.SHUTDOWN, Power.OFF
        else:
            return None
        self.controlword = int(word)
        frames = self.codec.control_frame(int(word), self._setpoint)
        if frames and all(send(f) for f in frames):
            self.sent_controlword = int(word)
        return f"controlword 0x{int(word):02X}"

    def cancel(self) -> None:
        self.bus.sdo.cancel(self.node)

    @property
    def notes(self) -> list[str]:
        """What bring-up found the drive to lack, and what that means."""
        return self.startup.notes

    def status(self) -> dict:
        nmt = self.view.nmt_state
        return {"nmt_state": None if nmt is None else nmt_state_name(nmt)}
