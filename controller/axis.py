"""One axis at run time: bring-up, the active trajectory, commands, supervision, fault reaction.

Called once per cycle by the runtime (``update``), after the received frames were applied to
``view``. Commands from other threads are queued and applied inside the cycle, so planning
always starts from the commanded state of the last setpoint: no discontinuity, ever.

Time names: ``*_ns`` on the loop's clock; ``traj_t`` is trajectory time in seconds.
"""

from __future__ import annotations

import itertools
import logging
import queue
from collections.abc import Callable, Generator
from dataclasses import dataclass
from enum import Enum

import can

from controller.config import AxisConfig, LoopConfig
from controller.drive.cia402 import ENABLE_PATH, Command, PowerState
from controller.drive.nmt import NmtCommand, nmt_frame, nmt_state_name
from controller.drive.node import DriveView
from controller.drive.scaling import Scaling
from controller.drive.sdo import SdoClient, Transfer
from controller.drive.wire import Wire
from controller.errors import DriveFault, InputError
from controller.trajectory import Limits, State, Trajectory, plan_move, plan_velocity

log = logging.getLogger(__name__)

STEP_TIMEOUT_NS = 1_000_000_000  # each start-up step must be confirmed within this
RESET_TRIES = 5
FEEDBACK_CYCLES = 3  # cycles without TPDO1 before feedback counts as lost

# Every command that decides the motion (move, jog, stop, disable, a fault) gets a number when
# it is given; waiters compare it with what the axis applied and finished (see ``outcome``).
_command_seq = itertools.count(1)


QueuedCommand = Callable[[], None]  # applied inside the cycle


def new_command_seq() -> int:
    return next(_command_seq)


class AxisState(Enum):
    STARTING = "STARTING"  # NMT, SDO configuration, enabling
    READY = "READY"  # enabled, holding position
    MOVING = "MOVING"
    STOPPING = "STOPPING"
    FAULT = "FAULT"
    DISABLED = "DISABLED"


# Enabled and supervised. Module constants: tested every cycle, and an Enum member's
# attribute lookup costs more than the identity tests of a tuple.
ENABLED_STATES = (AxisState.READY, AxisState.MOVING, AxisState.STOPPING)
_NOT_COMMANDING = (AxisState.STARTING, AxisState.DISABLED)
_FAULT = AxisState.FAULT
_OPERATION_ENABLED = PowerState.OPERATION_ENABLED


@dataclass(frozen=True)
class Fault:
    code: str  # heartbeat_lost, feedback_lost, following_error, drive_fault, emcy, bus, startup
    message: str
    communication: bool = False  # exit code 4 rather than 3

    def as_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message}


def command_outcome(seq: int, faults_before: int, progress: dict[str, int]) -> str | None:
    """What became of command ``seq``: "done", "superseded", "refused", "fault", or None while
    it waits for its cycle or runs. ``faults_before``: the axis's fault_count when it was given;
    ``progress``: ``Axis.progress()`` now."""
    if progress["fault_count"] > faults_before:
        return "fault"
    if progress["finished_seq"] == seq:
        return "done"
    if progress["applied_seq"] < seq or progress["active_seq"] == seq:
        return None
    return "refused" if progress["refused_seq"] == seq else "superseded"


def group_outcome(outcomes: list[str | None]) -> str | None:
    """The outcome of a coordinated move from its axes' outcomes: a fault anywhere is the
    move's fault; it is done when every axis is."""
    if "fault" in outcomes:
        return "fault"
    if any(o is None for o in outcomes):
        return None
    if all(o == "done" for o in outcomes):
        return "done"
    return "refused" if "refused" in outcomes else "superseded"


class StartupError(Exception):
    pass


def _interpolation_period(period_ms: float) -> tuple[int, int]:
    """0x60C2 (value, index): the period as value * 10^index seconds, value in 1..255."""
    for index in (-3, -4, -5):
        value = period_ms * 10 ** (-3 - index)
        if abs(value - round(value)) < 1e-9 and 1 <= round(value) <= 255:
            return round(value), index
    raise InputError(f"loop.period_ms {period_ms!r} cannot be written to 0x60C2")


class Axis:
    def __init__(self, cfg: AxisConfig, loop_cfg: LoopConfig, wire: Wire, sdo: SdoClient,
                 commands: queue.SimpleQueue[QueuedCommand]) -> None:  # fmt: skip
        self.cfg = cfg
        self.name = cfg.name
        self.node = cfg.node_id
        self.loop_cfg = loop_cfg
        self.period_ns = loop_cfg.period_ns
        self._heartbeat_timeout_ns = 3 * cfg.heartbeat_ms * 1_000_000  # 2 missed, 3rd due
        self.wire = wire
        self.sdo = sdo
        self.scaling = Scaling(cfg.counts_per_unit, cfg.invert, cfg.offset)
        self.limits = cfg.limits
        self.view = DriveView(cfg.node_id)
        self._encode_rpdo1 = wire.encoder("RPDO1", self.node)
        self.state = AxisState.STARTING
        self.faults: list[Fault] = []
        # Commands from other threads, applied inside the cycle. The runtime shares one queue
        # among its axes and drains it, so commands to several axes keep their order.
        self.commands = commands
        self.outbox: list[can.Message] = []
        self.controlword = 0
        self._sent_controlword: int | None = None
        self.traj: Trajectory | None = None
        self.traj_start_ns = 0
        self._cmd = (0.0, 0.0, 0.0)  # commanded (p, v, a) at cmd_ns, user units: see cmd
        self.cmd_ns = 0
        self.setpoint: tuple[int, int] | None = None  # next RPDO1 (counts, counts/s)
        self.max_following_error = 0.0  # since the last motion command
        self.moves_done = 0
        self.fault_count = 0  # faults ever raised: a waiter's fault is never missed
        self.active_seq = 0  # the motion command in charge now
        self.finished_seq = 0  # the last motion command that ran to its end
        self.refused_seq = 0  # the last one that could not apply when its cycle came
        self.applied_seq = 0  # the highest one whose cycle came (applied or refused)
        self._publish()
        self.now_ns = 0
        self._enabled_ns: int | None = None
        self._seen_emcy = 0
        self._cycles_without_feedback = 0
        self._task: Generator[None, None, None] | None = self._bring_up()

    @property
    def cmd(self) -> State:
        """The commanded state at cmd_ns (user units). Kept as a tuple, replaced whole each
        cycle (a reader in another thread sees one cycle's values), and made a State only
        when read: it is written every cycle and read by commands and status."""
        p, v, a = self._cmd
        return State(p, v, a)

    # -- frames out ----------------------------------------------------------------------------

    def frames(self) -> list[can.Message]:
        """This cycle's frames after SYNC: RPDO1, RPDO2 on a controlword change, then others."""
        out = []
        if self.setpoint is not None:
            out.append(self._encode_rpdo1(*self.setpoint))  # wire.CYCLIC_SIGNALS order
        if self.controlword != self._sent_controlword and self.view.nmt_state is not None:
            out.append(self.wire.encode("RPDO2", self.node, Controlword=self.controlword))
            self._sent_controlword = self.controlword
        if self.outbox:  # start-up SDO and NMT frames; empty in normal cycles
            out += self.outbox
            self.outbox = []
        return out

    # -- the cycle -------------------------------------------------------------------------------

    def update(self, now_ns: int) -> None:
        self.now_ns = now_ns
        if self._task is not None:
            try:
                next(self._task)
            except StopIteration:
                self._task = None
            except StartupError as err:
                self._task = None
                self.fault(Fault("startup", str(err), communication="no reply" in str(err)))
        if self.state in ENABLED_STATES:
            self._supervise(now_ns)
        # Trajectory time advances one period per cycle: after a stall (a late, skipped cycle)
        # the profile resumes where it was instead of jumping the setpoint ahead.
        self._next_setpoint(self.cmd_ns + self.period_ns)

    def _next_setpoint(self, at_ns: int) -> None:
        """Evaluate the trajectory for the next setpoint, one period after the last one."""
        if self.state is _FAULT and self.view.state is not _OPERATION_ENABLED:
            self._track_actual()
            return
        if self.state in _NOT_COMMANDING or self._enabled_ns is None:
            self._track_actual()
            return
        traj = self.traj
        if traj is not None:
            traj_t = (at_ns - self.traj_start_ns) / 1e9
            p, v, a, _ = traj.at(traj_t)
            self._cmd = (p, v, a)
            if traj_t >= traj.duration:
                self.traj = None
                if self.state in (AxisState.MOVING, AxisState.STOPPING):
                    self.state = AxisState.READY
                    self.moves_done += 1
                    self.finished_seq = self.active_seq
                    self._publish()
        self.cmd_ns = at_ns
        p, v, _ = self._cmd
        self.setpoint = (self.scaling.position_counts(p), self.scaling.velocity_counts(v))

    def _track_actual(self) -> None:
        """Not commanding motion: the setpoint follows the drive, so enabling never jumps."""
        if self.view.position_counts is not None:
            self._cmd = (self.scaling.position(self.view.position_counts), 0.0, 0.0)
            self.cmd_ns = self.now_ns + self.period_ns
            self.setpoint = (self.view.position_counts, 0)
            self.traj = None

    # -- bring-up --------------------------------------------------------------------------------

    def _wait(self, done: Callable[[], bool], what: str) -> Generator[None, None, None]:
        deadline = self.now_ns + STEP_TIMEOUT_NS
        while not done():
            if self.now_ns > deadline:
                raise StartupError(f"axis {self.name}: {what}: no reply within 1 s")
            yield

    def _sdo_write(
        self, index: int, sub: int, value: int, size: int
    ) -> Generator[None, None, None]:
        t: Transfer = self.sdo.write(self.node, index, sub, value, size, self.now_ns)
        assert t.request is not None
        self.outbox.append(t.request)
        while not t.done:
            yield
        if t.error:
            raise StartupError(f"axis {self.name}: {t.error}")

    def _bring_up(self) -> Generator[None, None, None]:
        """NMT start, SDO configuration, then enable (DESIGN.md "Wire format")."""
        self.outbox.append(nmt_frame(self.wire, NmtCommand.START, self.node))
        value, index = _interpolation_period(self.loop_cfg.period_ms)
        sc = self.scaling
        lo, hi = sorted(sc.position_counts(x) for x in self.cfg.soft_limits)
        fe_window = max(1, round(self.cfg.following_error * self.cfg.counts_per_unit * 2))
        writes = [
            (0x6060, 0, 8, 1),  # modes of operation: cyclic synchronous position
            (0x60C2, 2, index, 1),
            (0x60C2, 1, value, 1),
            (0x1006, 0, round(self.loop_cfg.period_ms * 1000), 4),
            (0x1017, 0, self.cfg.heartbeat_ms, 2),
            (0x6065, 0, fe_window, 4),  # the drive's own window: twice ours, a backstop
            (0x607D, 1, lo, 4),
            (0x607D, 2, hi, 4),
            *((i, s, v, n) for i, s, n, v in self.cfg.sdo_writes),
        ]
        for idx, sub, val, size in writes:
            yield from self._sdo_write(idx, sub, val, size)
        yield from self._enable()

    def _enable(self) -> Generator[None, None, None]:
        yield from self._wait(lambda: self.view.position_counts is not None, "first TPDO1")
        self._track_actual()  # the setpoint starts where the motor is
        deadline = self.now_ns + 3 * STEP_TIMEOUT_NS
        while self.view.state != PowerState.OPERATION_ENABLED:
            if self.view.state == PowerState.FAULT:
                raise StartupError(f"axis {self.name}: drive in FAULT; run `motion reset`")
            command = ENABLE_PATH.get(self.view.state)
            if command is not None:
                self.controlword = int(command)
            if self.now_ns > deadline:
                raise StartupError(f"axis {self.name}: drive stuck in {self.view.state.value}: "
                                   "no reply within 3 s")  # fmt: skip
            self._track_actual()
            yield
        self._track_actual()
        self._enabled_ns = self.now_ns
        self._cycles_without_feedback = 0
        self._seen_emcy = self.view.emcy_count
        self.state = AxisState.READY
        log.info("axis %s: operation enabled at %.6f %s", self.name, self.cmd.p, self.cfg.unit)

    # -- supervision -----------------------------------------------------------------------------

    def _supervise(self, now_ns: int) -> None:
        v = self.view
        since = v.last_heartbeat_ns if v.last_heartbeat_ns is not None else self._enabled_ns or 0
        if now_ns - since >= self._heartbeat_timeout_ns:
            self.fault(Fault("heartbeat_lost", f"heartbeat lost: node {self.node} silent for "
                              f"{(now_ns - since) / 1e6:.0f} ms", communication=True))  # fmt: skip
            return
        # Counted in cycles, not time: a stall of this process is not lost feedback.
        self._cycles_without_feedback = (
            0 if v.last_tpdo1_ns == now_ns else self._cycles_without_feedback + 1
        )
        if self._cycles_without_feedback >= FEEDBACK_CYCLES:
            self.fault(Fault("feedback_lost", f"feedback lost: no TPDO1 from node {self.node} "
                              f"for {self._cycles_without_feedback} cycles",
                              communication=True))  # fmt: skip
            return
        if v.emcy_count > self._seen_emcy and v.last_emergency is not None:
            e = v.last_emergency
            self._seen_emcy = v.emcy_count
            self.fault(Fault("emcy", f"EMCY 0x{e.code:04X}: {e.message}"))
            return
        if v.state is not _OPERATION_ENABLED:
            what = "drive fault" if v.state == PowerState.FAULT else "drive left OPERATION_ENABLED"
            self.fault(Fault("drive_fault", f"{what} (now {v.state.value}, statusword "
                              f"0x{v.statusword or 0:04X})"))  # fmt: skip
            return
        fe = abs(self.scaling.distance(v.following_error_counts))
        self.max_following_error = max(self.max_following_error, fe)
        if fe > self.cfg.following_error:
            self.fault(
                Fault(
                    "following_error",
                    f"following error {fe:.6g} {self.cfg.unit} "
                    f"exceeds the limit {self.cfg.following_error:g} {self.cfg.unit}",
                )
            )

    def fault(self, fault: Fault) -> None:
        """Stop commanding motion, bring the axis to a controlled stop, report the cause."""
        log.warning("axis %s: %s", self.name, fault.message)
        self.fault_count += 1
        self.active_seq = new_command_seq()  # whatever was commanded is over
        self._publish()
        self.faults.append(fault)
        del self.faults[:-16]
        self.state = AxisState.FAULT
        if fault.communication:
            # The drive may not hear us: have it stop on its own ramp, and send it nothing
            # that still says "move" (no velocity feed-forward; the position holds).
            self.controlword = int(Command.QUICK_STOP)
            self.traj = None
            self._cmd = (self._cmd[0], 0.0, 0.0)
        elif self.view.state == PowerState.OPERATION_ENABLED:
            self.traj = plan_velocity(self.cmd, 0.0, self.limits)  # jerk-limited stop
            self.traj_start_ns = self.cmd_ns

    # -- commands (thread-safe: validated here, applied inside the cycle) ------------------------

    def check_can_move(self) -> None:
        if self.state == AxisState.FAULT:
            raise DriveFault(f"axis {self.name} is in fault: {self.faults[-1].message}; "
                             "run `motion reset`")  # fmt: skip
        if self.state not in ENABLED_STATES:
            raise DriveFault(f"axis {self.name} is {self.state.value}, not enabled")

    def check_target(self, target: float) -> None:
        lo, hi = self.cfg.soft_limits
        if not lo <= target <= hi:
            raise InputError(f"target {target:g} {self.cfg.unit} is outside the soft limits "
                             f"[{lo:g}, {hi:g}] of axis {self.name}")  # fmt: skip
        self.scaling.position_counts(target)

    def move(self, target: float, limits: Limits | None = None) -> int:
        """Queue a move to ``target``; returns its command number (see ``outcome``)."""
        self.check_target(target)
        self.check_can_move()
        return self._plan_motion(target, limits or self.limits)

    def jog(self, velocity: float, limits: Limits | None = None) -> int:
        """Move at ``velocity`` until stopped, stopping by itself at the soft limit."""
        lim = limits or self.limits
        if abs(velocity) > lim.vmax:
            raise InputError(
                f"jog velocity {velocity:g} exceeds vmax {lim.vmax:g} {self.cfg.unit}/s"
            )
        self.check_can_move()
        if velocity == 0.0:
            return self.stop()
        edge = self.cfg.soft_limits[1] if velocity > 0 else self.cfg.soft_limits[0]
        return self._plan_motion(edge, Limits(abs(velocity), lim.amax, lim.jmax, lim.dmax))

    def _plan_motion(self, target: float, limits: Limits) -> int:
        """Queue a move to ``target``, planned in the cycle from the commanded state."""
        seq = new_command_seq()

        def apply() -> None:
            if self.can_start():
                self.start_trajectory(plan_move(self.cmd, target, limits), seq)
            else:
                self.refuse(seq)

        self.commands.put(apply)
        return seq

    # Inside the cycle only (a command's apply, or the runtime for coordinated moves); each
    # change of the command numbers ends with _publish(), for the threads that read them.

    def can_start(self) -> bool:
        """Whether a motion command may start now."""
        return self.state in ENABLED_STATES

    def refuse(self, seq: int) -> None:
        self.refused_seq = seq
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def start_trajectory(self, traj: Trajectory, seq: int) -> None:
        """Follow ``traj`` from the next setpoint on (it starts at the commanded state)."""
        self.traj = traj
        self.traj_start_ns = self.cmd_ns
        self.state = AxisState.MOVING
        self.active_seq = seq
        self.max_following_error = 0.0
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def stop_now(self) -> int:
        """A jerk-limited stop, inside the cycle (e.g. another axis of the move faulted)."""
        seq = new_command_seq()
        self._apply_stop(seq, quick=False)
        return seq

    def stop(self, quick: bool = False) -> int:
        """Queue a jerk-limited stop (``quick``: the drive's quick stop, which disables)."""
        seq = new_command_seq()

        def apply() -> None:
            self._apply_stop(seq, quick)

        self.commands.put(apply)
        return seq

    def _apply_stop(self, seq: int, quick: bool) -> None:
        if quick and self.view.state == PowerState.OPERATION_ENABLED:
            self.controlword = int(Command.QUICK_STOP)
            self.state = AxisState.DISABLED
            self._enabled_ns = None
            self.traj = None
            self.active_seq = self.finished_seq = seq
        elif self.state in ENABLED_STATES:
            self.traj = plan_velocity(self.cmd, 0.0, self.limits)
            self.traj_start_ns = self.cmd_ns
            self.state = AxisState.STOPPING
            self.active_seq = seq
        else:  # nothing to stop
            self.active_seq = self.finished_seq = seq
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def disable(self) -> int:
        seq = new_command_seq()

        def apply() -> None:
            self.controlword = int(Command.SHUTDOWN)
            self.state = AxisState.DISABLED
            self._enabled_ns = None
            self._task = None
            self.traj = None
            self.active_seq = self.finished_seq = seq
            self.applied_seq = max(self.applied_seq, seq)
            self._publish()

        self.commands.put(apply)
        return seq

    def outcome(self, seq: int, faults_before: int) -> str | None:
        """What became of command ``seq`` (see ``command_outcome``)."""
        return command_outcome(seq, faults_before, self.progress())

    def progress(self) -> dict[str, int]:
        """The command numbers ``command_outcome`` needs (also sent across processes), as one
        consistent set: other threads read them while the cycle changes them."""
        return self._progress

    def _publish(self) -> None:
        """Called after every change of the command numbers: replaced in one assignment."""
        self._progress = {"fault_count": self.fault_count, "finished_seq": self.finished_seq,
                          "applied_seq": self.applied_seq, "active_seq": self.active_seq,
                          "refused_seq": self.refused_seq}  # fmt: skip

    def enable(self) -> None:
        def apply() -> None:
            if self.state in (AxisState.DISABLED, AxisState.STARTING) and self._task is None:
                self.state = AxisState.STARTING
                self._task = self._enable()

        self.commands.put(apply)

    def reset(self) -> None:
        """Clear faults: fault-reset edge on the drive (retried), then enable again."""

        def apply() -> None:
            self._task = self._reset()

        self.commands.put(apply)

    def _reset(self) -> Generator[None, None, None]:
        # A fault's jerk-limited stop runs to its end first: re-enabling takes over the
        # actual position, which mid-stop would cut the stop short.
        while self.traj is not None and self.view.state == PowerState.OPERATION_ENABLED:
            yield
        self.state = AxisState.STARTING
        self._enabled_ns = None
        for _ in range(RESET_TRIES):
            if self.view.state != PowerState.FAULT:
                break
            self.controlword = 0x00
            yield
            self.controlword = int(Command.FAULT_RESET)
            deadline = self.now_ns + STEP_TIMEOUT_NS // 5
            while self.view.state == PowerState.FAULT and self.now_ns < deadline:
                yield
        if self.view.state == PowerState.FAULT:
            raise StartupError(f"axis {self.name}: drive stays in FAULT after {RESET_TRIES} resets")
        self.faults.clear()
        self._seen_emcy = self.view.emcy_count
        yield from self._enable()

    # -- reporting -------------------------------------------------------------------------------

    @property
    def position(self) -> float | None:
        c = self.view.position_counts
        return None if c is None else self.scaling.position(c)

    @property
    def moving(self) -> bool:
        return self.traj is not None

    def status(self) -> dict:
        nmt, heard_ns = self.view.nmt_state, self.view.last_heartbeat_ns
        return {
            "name": self.name,
            "unit": self.cfg.unit,
            "state": self.view.state.value,
            "axis_state": self.state.value,
            "position": self.position,
            "commanded_position": self.cmd.p,
            "velocity": self.scaling.velocity(self.view.velocity_counts),
            "moving": self.moving,
            "faults": [f.as_dict() for f in self.faults],
            "nmt_state": None if nmt is None else nmt_state_name(nmt),
            "heartbeat_age_ms": None
            if heard_ns is None
            else round((self.now_ns - heard_ns) / 1e6, 1),
        }
