"""One axis at run time: bring-up, the active trajectory, commands, supervision, fault reaction.

Called once per cycle by the runtime (``update``), after the received frames were applied to
``view``. Commands from other threads are queued and applied inside the cycle, so planning
always starts from the commanded state of the last setpoint: no discontinuity, ever. Every
setpoint passes the ``SetpointGuard`` before it is encoded.

Sequences that span cycles (bring-up, enabling, a fault's stop, disabling, a reset) are
generators in ``_task``, stepped once per cycle; at most one runs at a time.

Time names: ``*_ns`` on the loop's clock; ``traj_t`` is trajectory time in seconds.
"""

from __future__ import annotations

import itertools
import logging
import queue
from collections.abc import Callable, Generator
from enum import Enum

import can

from controller.config import AxisConfig, BusConfig, LoopConfig
from controller.drive.cia402 import ENABLE_PATH, Command, PowerState
from controller.drive.nmt import nmt_state_name
from controller.drive.node import DriveView
from controller.drive.scaling import Scaling
from controller.drive.sdo import SdoClient
from controller.drive.startup import DriveStartup, Identity, StartupError
from controller.drive.wire import Wire
from controller.errors import DriveFault, InputError
from controller.faults import Fault, FaultKind
from controller.guard import SetpointGuard
from controller.trajectory import Limits, PlanningError, State, Trajectory, plan_move, plan_velocity

log = logging.getLogger(__name__)

STEP_TIMEOUT_NS = 1_000_000_000  # each start-up step must be confirmed within this
RESET_TRIES = 5
LEDGER_SIZE = 256  # commands whose ending is remembered (for `wait`)
FEEDBACK_CYCLES = 3  # cycles without TPDO1 before feedback counts as lost
QUICK_STOP_TIMEOUT_NS = 5_000_000_000  # the drive's own ramp must reach standstill within this
STANDSTILL_CYCLES = 10  # consecutive cycles that show standstill before switching off
STANDSTILL_FRACTION = 0.01  # of vmax: what counts as standing still

# Every command that decides the motion (move, jog, stop, disable, a fault) gets a number when
# it is given; waiters compare it with what the axis applied and finished (see ``outcome``).
_command_seq = itertools.count(1)


QueuedCommand = Callable[[], None]  # applied inside the cycle


def new_command_seq() -> int:
    return next(_command_seq)


class AxisState(Enum):
    STARTING = "STARTING"  # bring-up: SDO configuration, NMT start, enabling
    READY = "READY"  # enabled, holding position
    MOVING = "MOVING"
    STOPPING = "STOPPING"  # a jerk-limited stop
    QUICK_STOP = "QUICK_STOP"  # the drive's own quick-stop ramp
    DISABLING = "DISABLING"  # switching the drive off, until its statusword confirms it
    DISABLED = "DISABLED"  # the drive has no torque (confirmed); position known
    FAULT = "FAULT"  # a fault was raised; its reaction stops and switches the drive off


# Enabled and commanding. Module constants: tested every cycle, and an Enum member's
# attribute lookup costs more than the identity tests of a tuple.
ENABLED_STATES = (AxisState.READY, AxisState.MOVING, AxisState.STOPPING)
_FAULT = AxisState.FAULT
_OPERATION_ENABLED = PowerState.OPERATION_ENABLED
_ENABLE_OPERATION = int(Command.ENABLE_OPERATION)
# Drive states in which the motor may have torque: only these need switching off.
POWERED = (
    PowerState.OPERATION_ENABLED,
    PowerState.QUICK_STOP_ACTIVE,
    PowerState.FAULT_REACTION_ACTIVE,
)

# Controlwords that leave a drive without torque.
_SWITCHED_OFF = (int(Command.SHUTDOWN), int(Command.DISABLE_VOLTAGE), int(Command.QUICK_STOP))

# Fault reactions, in escalating order.
_NO_REACTION, _CONTROLLED_STOP, _QUICK_STOP = 0, 1, 2


def command_outcome(seq: int, faults_before: int, progress: dict) -> str | None:
    """What became of command ``seq``: "done", "superseded", "refused", "fault", or None while
    it waits for its cycle or runs. ``faults_before``: the axis's fault_count when it was given;
    ``progress``: ``Axis.progress()`` now."""
    ended = progress.get("ended", {}).get(seq)
    if ended is not None:
        return ended[0]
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


class Axis:
    def __init__(
        self,
        cfg: AxisConfig,
        loop_cfg: LoopConfig,
        wire: Wire,
        sdo: SdoClient,
        commands: queue.SimpleQueue[QueuedCommand],
        enable: bool = True,
        bus_cfg: BusConfig | None = None,
    ) -> None:
        """``enable``: bring the drive up to OPERATION_ENABLED by itself; else stop once its
        position is read (DISABLED, nothing written) until ``enable()``."""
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
        self.guard = SetpointGuard(self.limits, cfg.soft_limits, loop_cfg.period_ms / 1e3,
                                   cfg.counts_per_unit, cfg.unit)  # fmt: skip
        self._standstill_counts = max(
            1, round(STANDSTILL_FRACTION * cfg.vmax * cfg.counts_per_unit * self.period_ns / 1e9)
        )
        self.view = DriveView(cfg.node_id)
        self._encode_rpdo1 = wire.encoder("RPDO1", self.node)
        self.state = AxisState.STARTING
        self.faults: list[Fault] = []
        # Commands from other threads, applied inside the cycle. The runtime shares one queue
        # among its axes and drains it, so commands to several axes keep their order.
        self.commands = commands
        self.outbox: list[can.Message] = []
        self.controlword = 0
        self.sent_controlword: int | None = None  # the last one that went out (RPDO2)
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
        self.refused_why = ""  # and why
        self._ended: dict[int, tuple[str, float, int]] = {}  # the ledger: see _end
        self.applied_seq = 0  # the highest one whose cycle came (applied or refused)
        self._publish()
        self.now_ns = 0
        self._go = enable  # bring-up may go past reading the position
        self._configured = False  # SDO configuration written and NMT started
        self._enabled_ns: int | None = None  # when OPERATION_ENABLED was reached (commanding)
        self._watching = False  # heartbeat and feedback supervised (from NMT start on)
        self._watch_since_ns = 0
        self._heartbeat_lost = False
        self._feedback_lost = False
        self._seen_emcy = 0
        self._cycles_without_feedback = 0
        self._reaction = _NO_REACTION
        self._ramping = False  # the drive brakes on its own quick-stop ramp
        self.startup = DriveStartup(cfg, loop_cfg, bus_cfg or BusConfig(), wire, sdo,
                                    self._queue_frame, lambda: self.now_ns)  # fmt: skip
        self.identity: Identity | None = None
        self._task: Generator[None, None, None] | None = self._bring_up()

    def _queue_frame(self, frame: can.Message) -> None:
        """A start-up frame (SDO, NMT) for the next cycle, after the cyclic ones."""
        self.outbox.append(frame)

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
        if self.controlword != self.sent_controlword and self._configured:
            out.append(self.wire.encode("RPDO2", self.node, Controlword=self.controlword))
            self.sent_controlword = self.controlword
        if self.outbox:  # start-up SDO and NMT frames; empty in normal cycles
            out += self.outbox
            self.outbox = []
        return out

    # -- the cycle -------------------------------------------------------------------------------

    def update(self, now_ns: int) -> None:
        self.now_ns = now_ns
        if self._task is not None:
            self._step_task()
        if self._watching:
            self._supervise(now_ns)
        # Trajectory time advances one period per cycle: after a stall (a late, skipped cycle)
        # the profile resumes where it was instead of jumping the setpoint ahead.
        self._next_setpoint(self.cmd_ns + self.period_ns)

    def _step_task(self) -> None:
        task = self._task
        assert task is not None
        try:
            next(task)
        except StopIteration:
            if self._task is task:
                self._task = None
        except StartupError as err:
            if self._task is task:
                self._task = None
            self.fault(Fault(err.kind, str(err)))

    def _start_task(self, task: Generator[None, None, None]) -> None:
        """Make ``task`` the axis's sequence, ending the one before (and its SDO transfer)."""
        self.sdo.cancel(self.node)
        self._task = task

    def _next_setpoint(self, at_ns: int) -> None:
        """Evaluate the trajectory for the next setpoint, one period after the last one."""
        if (self.controlword != _ENABLE_OPERATION or self.view.state is not _OPERATION_ENABLED
                or self._enabled_ns is None):  # fmt: skip
            if self.view.state is _OPERATION_ENABLED and self.setpoint is not None:
                # Told to stop following, but it may follow still: hold the last setpoint.
                self.setpoint = (self.setpoint[0], 0)
                self.traj = None
            else:
                self._track_actual()  # the drive does not follow setpoints now
            return
        traj = self.traj
        if traj is not None:
            traj_t = (at_ns - self.traj_start_ns) / 1e9
            p, v, a, _ = traj.at(traj_t)
            why = self.guard.check(p, v, a)
            if why is not None:
                self._refuse_setpoint(why, at_ns)
                return
            self._cmd = (p, v, a)
            if traj_t >= traj.duration:
                self.traj = None
                # A move or stop ends here; a sequence's stop (disable, a fault) goes on.
                if self._task is None and self.state in (AxisState.MOVING, AxisState.STOPPING):
                    self.state = AxisState.READY
                    self.moves_done += 1
                    self.finished_seq = self.active_seq
                    self._end(self.active_seq, "done")
                    self._publish()
        self.cmd_ns = at_ns
        p, v, _ = self._cmd
        self.setpoint = (self.scaling.position_counts(p), self.scaling.velocity_counts(v))

    def _refuse_setpoint(self, why: str, at_ns: int) -> None:
        """A setpoint the guard refused never goes out: the axis faults and stops from the
        last good setpoint (this cycle's setpoint is the stop's first, if the guard takes
        it; else the drive's quick stop, holding the last good one)."""
        self.fault(Fault(FaultKind.SETPOINT_REFUSED, f"setpoint refused: {why}"))
        self._next_setpoint(at_ns)  # the stop's first setpoint, or a hold while it quick-stops

    def _track_actual(self) -> None:
        """Not commanding motion: the setpoint follows the drive, so enabling never jumps."""
        counts = self.view.position_counts
        if counts is not None:
            p = self.scaling.position(counts)
            self._cmd = (p, 0.0, 0.0)
            self.guard.reset(p)
            self.cmd_ns = self.now_ns + self.period_ns
            self.traj = None
            if self._configured:
                self.setpoint = (counts, 0)

    # -- bring-up --------------------------------------------------------------------------------

    def _wait(self, done: Callable[[], bool], what: str) -> Generator[None, None, None]:
        deadline = self.now_ns + STEP_TIMEOUT_NS
        while not done():
            if self.now_ns > deadline:
                why = f" ({self.view.bad_feedback})" if self.view.bad_feedback else ""
                raise StartupError(
                    FaultKind.STARTUP_NO_REPLY,
                    f"{what}: no reply within 1 s from node {self.node}{why}",
                )
            yield

    def _bring_up(self) -> Generator[None, None, None]:
        """Identify the drive and read where the motor is (nothing written); then, once
        allowed, configure it, NMT start, and the enable sequence (drive.startup)."""
        ident = yield from self.startup.identify()
        self.identity = ident
        if self.view.position_counts is None:
            self.view.position_counts = ident.position_counts
        if not self._go:
            self.state = AxisState.DISABLED
            log.info("axis %s: node %d at %.6f %s, not enabled", self.name, self.node,
                     self.scaling.position(ident.position_counts), self.cfg.unit)  # fmt: skip
            while not self._go:
                yield
        self.state = AxisState.STARTING
        yield from self.startup.configure(self.scaling)
        self._configured = True
        yield from self._wait(lambda: self.view.last_tpdo1_ns is not None, "first TPDO1")
        self._watching = True
        self._watch_since_ns = self.now_ns
        self._cycles_without_feedback = 0
        yield from self._enable()

    def _enable(self) -> Generator[None, None, None]:
        self._track_actual()  # the setpoint starts where the motor is
        deadline = self.now_ns + 3 * STEP_TIMEOUT_NS
        while self.view.state != PowerState.OPERATION_ENABLED:
            if self.view.state == PowerState.FAULT:
                raise StartupError(FaultKind.STARTUP, f"drive node {self.node} is in FAULT; "
                                   "run `motion reset`")  # fmt: skip
            command = ENABLE_PATH.get(self.view.state)
            if command is not None:
                self.controlword = int(command)
            if self.now_ns > deadline:
                raise StartupError(FaultKind.STARTUP_NO_REPLY, f"drive node {self.node} stuck "
                                   f"in {self.view.state.value}: no reply within 3 s")  # fmt: skip
            self._track_actual()
            yield
        self._track_actual()
        self._enabled_ns = self.now_ns
        self._seen_emcy = self.view.emcy_count
        self.state = AxisState.READY
        log.info("axis %s: operation enabled at %.6f %s", self.name, self.cmd.p, self.cfg.unit)

    # -- switching off ---------------------------------------------------------------------------

    def _quick_stop(self) -> Generator[None, None, None]:
        """The drive's quick stop: it brakes on its own ramp; wait for standstill (or give up
        after QUICK_STOP_TIMEOUT_NS, e.g. without feedback)."""
        self.controlword = int(Command.QUICK_STOP)
        self._enabled_ns = None
        self._ramping = True
        deadline = self.now_ns + QUICK_STOP_TIMEOUT_NS
        still, last = 0, self.view.position_counts
        try:
            while self.view.state in POWERED and self.now_ns < deadline:
                counts = self.view.position_counts
                fresh = self.view.last_tpdo1_ns == self.now_ns
                if fresh and counts is not None and last is not None:
                    moved = abs(counts - last) > self._standstill_counts
                    still = 0 if moved or self.view.state is _OPERATION_ENABLED else still + 1
                    if still >= STANDSTILL_CYCLES:
                        break
                last = counts if fresh else last
                yield
        finally:
            self._ramping = False

    def _power_down(self) -> Generator[None, None, None]:
        """Switch the drive off (no torque), confirmed by its statusword; from quick stop with
        'disable voltage' (CiA 402 transition 12), else with 'shutdown' (8)."""
        self._enabled_ns = None
        self.traj = None
        deadline = self.now_ns + STEP_TIMEOUT_NS
        while True:
            state = self.view.state
            if state not in POWERED:
                if self.controlword not in _SWITCHED_OFF:  # never leave a word that enables
                    self.controlword = int(Command.SHUTDOWN)
                return
            quick = state is PowerState.QUICK_STOP_ACTIVE
            self.controlword = int(Command.DISABLE_VOLTAGE if quick else Command.SHUTDOWN)
            if self.now_ns > deadline:
                self._record(Fault(FaultKind.DRIVE_FAULT, f"drive node {self.node} did not "
                                   f"switch off within 1 s (still {state.value})"))  # fmt: skip
                return
            yield

    def _controlled_stop(self) -> Generator[None, None, None]:
        """A jerk-limited stop from the commanded state, while the drive follows."""
        if self.traj is None and self._cmd[1] == 0.0 and self._cmd[2] == 0.0:
            return
        self.traj = plan_velocity(self.cmd, 0.0, self.limits)
        self.traj_start_ns = self.cmd_ns
        while self.traj is not None and self._enabled_ns is not None:
            yield

    # -- supervision -----------------------------------------------------------------------------

    def _supervise(self, now_ns: int) -> None:
        """Heartbeat, feedback and EMCY in every state from NMT start on (the drive may have
        power in any of them); power state and following error while commanding."""
        v = self.view
        since = v.last_heartbeat_ns if v.last_heartbeat_ns is not None else self._watch_since_ns
        if now_ns - since >= self._heartbeat_timeout_ns:
            if not self._heartbeat_lost:
                self._heartbeat_lost = True
                self.fault(Fault(FaultKind.HEARTBEAT_LOST, f"heartbeat lost: node {self.node} "
                                 f"silent for {(now_ns - since) / 1e6:.0f} ms"))  # fmt: skip
        else:
            self._heartbeat_lost = False
        # Counted in cycles, not time: a stall of this process is not lost feedback.
        if v.last_tpdo1_ns == now_ns:
            self._cycles_without_feedback = 0
            self._feedback_lost = False
        else:
            self._cycles_without_feedback += 1
            if self._cycles_without_feedback >= FEEDBACK_CYCLES and not self._feedback_lost:
                self._feedback_lost = True
                self.fault(
                    Fault(
                        FaultKind.FEEDBACK_LOST,
                        f"feedback lost: no TPDO1 from node "
                        f"{self.node} for {self._cycles_without_feedback} cycles"
                        + (f" ({v.bad_feedback})" if v.bad_feedback else ""),
                    )
                )
        if v.emcy_count > self._seen_emcy and v.last_emergency is not None:
            e = v.last_emergency
            self._seen_emcy = v.emcy_count
            self.fault(Fault(FaultKind.EMCY, f"EMCY 0x{e.code:04X}: {e.message}"))
        if self.state not in ENABLED_STATES:
            return
        if v.state is not _OPERATION_ENABLED:
            what = "drive fault" if v.state == PowerState.FAULT else "drive left OPERATION_ENABLED"
            self.fault(Fault(FaultKind.DRIVE_FAULT, f"{what} (now {v.state.value}, statusword "
                             f"0x{v.statusword or 0:04X})"))  # fmt: skip
            return
        fe = abs(self.scaling.distance(v.following_error_counts))
        self.max_following_error = max(self.max_following_error, fe)
        if fe > self.cfg.following_error:
            self.fault(Fault(FaultKind.FOLLOWING_ERROR,
                             f"following error {fe:.6g} {self.cfg.unit} exceeds the limit "
                             f"{self.cfg.following_error:g} {self.cfg.unit}"))  # fmt: skip

    def _record(self, fault: Fault) -> None:
        log.warning("axis %s: %s", self.name, fault.message)
        self.fault_count += 1
        self.faults.append(fault)
        del self.faults[:-16]

    def fault(self, fault: Fault) -> None:
        """Stop commanding motion, bring the axis to a stop, switch the drive off, report.

        The reaction escalates, never relaxes: a jerk-limited stop while the drive follows,
        the drive's own quick stop when it may not hear us (a communication fault) or when
        our stop itself was refused; then the drive is switched off, and stays supervised."""
        self._record(fault)
        self._end(self.active_seq, "fault")
        self.active_seq = new_command_seq()  # whatever was commanded is over
        self.state = AxisState.FAULT
        self._publish()
        escalate = (
            fault.kind.communication
            or fault.kind is FaultKind.INTERNAL
            or (fault.kind is FaultKind.SETPOINT_REFUSED and self._reaction >= _CONTROLLED_STOP)
        )
        level = _QUICK_STOP if escalate else _CONTROLLED_STOP
        if level <= self._reaction and self._task is not None:
            return  # the reaction under way already does what this fault needs
        self._reaction = max(level, self._reaction)
        self._start_task(self._fault_reaction(self._reaction == _QUICK_STOP))
        self._step_task()  # its first frames go out with the next SYNC

    def _fault_reaction(self, quick: bool) -> Generator[None, None, None]:
        if not quick and self._enabled_ns is not None and self.view.state is _OPERATION_ENABLED:
            try:
                yield from self._controlled_stop()
            except PlanningError as err:  # from a state the guard passed: should not happen
                log.error("axis %s: no controlled stop (%s): quick stop", self.name, err)
                quick = True
        if quick and self.view.state in POWERED:
            yield from self._quick_stop()
        yield from self._power_down()

    # -- commands (thread-safe: validated here, applied inside the cycle) ------------------------

    def _queue(self, seq: int, apply: Callable[[], None]) -> int:
        """Queue ``apply`` for the cycle; an error in it refuses command ``seq`` (with the
        reason) instead of reaching the loop."""

        def guarded() -> None:
            try:
                apply()
            except Exception as err:  # the command fails, never the cycle
                log.exception("axis %s: command %d failed", self.name, seq)
                self.refuse(seq, f"{type(err).__name__}: {err}")

        self.commands.put(guarded)
        return seq

    def check_can_move(self) -> None:
        if self.state == AxisState.FAULT:
            raise DriveFault(f"axis {self.name} is in fault: {self.faults[-1].message}; "
                             "run `motion reset`")  # fmt: skip
        if self.state not in ENABLED_STATES:
            hint = "; run `motion enable`" if self.state is AxisState.DISABLED else ""
            raise DriveFault(f"axis {self.name} is {self.state.value}, not enabled{hint}")

    def check_target(self, target: float) -> None:
        lo, hi = self.cfg.soft_limits
        if not lo <= target <= hi:
            raise InputError(f"target {target:.10g} {self.cfg.unit} is outside the soft "
                             f"limits [{lo:g}, {hi:g}] of axis {self.name}")  # fmt: skip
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
                f"jog velocity {velocity:g} {self.cfg.unit}/s exceeds vmax {lim.vmax:g} "
                f"{self.cfg.unit}/s"
            )
        self.check_can_move()
        if velocity == 0.0:
            return self.stop()
        edge = self.cfg.soft_limits[1] if velocity > 0 else self.cfg.soft_limits[0]
        return self._plan_motion(edge, Limits(abs(velocity), lim.amax, lim.jmax, lim.dmax))

    def _plan_motion(self, target: float, limits: Limits) -> int:
        """Queue a move to ``target``, planned in the cycle from the commanded state (planned
        here once too, so that limits or a target it cannot plan are refused at once)."""
        plan_move(self.cmd, target, limits)
        seq = new_command_seq()

        def apply() -> None:
            if self.can_start():
                self.start_trajectory(plan_move(self.cmd, target, limits), seq)
            else:
                self.refuse(seq, f"axis {self.name} is {self.state.value}")

        return self._queue(seq, apply)

    # Inside the cycle only (a command's apply, or the runtime for coordinated moves); each
    # change of the command numbers ends with _publish(), for the threads that read them.

    def can_start(self) -> bool:
        """Whether a motion command may start now."""
        return self.state in ENABLED_STATES and self._task is None

    def refuse(self, seq: int, why: str = "") -> None:
        self.refused_seq = seq
        self.refused_why = why
        self._end(seq, "refused")
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def start_trajectory(self, traj: Trajectory, seq: int) -> None:
        """Follow ``traj`` from the next setpoint on (it starts at the commanded state)."""
        self.traj = traj
        self.traj_start_ns = self.cmd_ns
        self.state = AxisState.MOVING
        self._take_charge(seq)
        self.max_following_error = 0.0
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def stop_now(self) -> int:
        """A jerk-limited stop, inside the cycle (e.g. another axis of the move faulted)."""
        seq = new_command_seq()
        self._apply_stop(seq, quick=False)
        return seq

    def stop(self, quick: bool = False) -> int:
        """Queue a jerk-limited stop (``quick``: the drive's quick stop, then switched off)."""
        seq = new_command_seq()
        return self._queue(seq, lambda: self._apply_stop(seq, quick))

    def _apply_stop(self, seq: int, quick: bool) -> None:
        if self.state in ENABLED_STATES and self._task is None:
            self._take_charge(seq)
            if quick:
                self.state = AxisState.QUICK_STOP
                self._start_task(self._switch_off(seq, quick=True))
            else:
                self.traj = plan_velocity(self.cmd, 0.0, self.limits)
                self.traj_start_ns = self.cmd_ns
                self.state = AxisState.STOPPING
        else:  # nothing to stop (or a sequence that stops by itself is under way)
            self._take_charge(seq)
            self.finished_seq = seq
            self._end(seq, "done")
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def _switch_off(self, seq: int, quick: bool = False) -> Generator[None, None, None]:
        """Stop (jerk-limited, or ``quick``: the drive's quick stop), then switch off."""
        if self._enabled_ns is not None and self.view.state is _OPERATION_ENABLED:
            if quick:
                yield from self._quick_stop()
            elif self.traj is not None or self._cmd[1] != 0.0:
                self.state = AxisState.STOPPING
                yield from self._controlled_stop()
        self.state = AxisState.DISABLING
        yield from self._power_down()
        self.state = AxisState.DISABLED
        self.finished_seq = seq
        self._end(seq, "done")
        self._publish()

    def disable(self) -> int:
        """Queue: stop under control if moving, then switch the drive off (confirmed)."""
        seq = new_command_seq()

        def apply() -> None:
            self._take_charge(seq)
            self.applied_seq = max(self.applied_seq, seq)
            if self.state is not _FAULT and (self.state is not AxisState.DISABLED
                                             or self.view.state in POWERED):  # fmt: skip
                self._go = False
                self._start_task(self._switch_off(seq))
            else:  # off already, or the fault's reaction switches it off by itself
                self.finished_seq = seq
                self._end(seq, "done")
            self._publish()

        return self._queue(seq, apply)

    def outcome(self, seq: int, faults_before: int) -> str | None:
        """What became of command ``seq`` (see ``command_outcome``)."""
        return command_outcome(seq, faults_before, self.progress())

    def progress(self) -> dict:
        """The command numbers ``command_outcome`` needs (also sent across processes), as one
        consistent set: other threads read them while the cycle changes them."""
        return self._progress

    def _publish(self) -> None:
        """Called after every change of the command numbers: replaced in one assignment."""
        self._progress = {"fault_count": self.fault_count, "finished_seq": self.finished_seq,
                          "applied_seq": self.applied_seq, "active_seq": self.active_seq,
                          "refused_seq": self.refused_seq, "refused_why": self.refused_why,
                          "ended": dict(self._ended)}  # fmt: skip

    # The command ledger: what became of each command, decided when it ended (not when a
    # waiter asks: a fault after a move does not make that move a fault).

    def _end(self, seq: int, outcome: str) -> None:
        """Record how command ``seq`` ended (the first word counts), with where the axis was
        commanded then."""
        if seq and seq not in self._ended:
            self._ended[seq] = (outcome, self._cmd[0], self.now_ns)
            while len(self._ended) > LEDGER_SIZE:
                del self._ended[next(iter(self._ended))]

    def _take_charge(self, seq: int) -> None:
        """``seq`` decides the motion from now on; the one before it is superseded."""
        if self.active_seq != seq:
            self._end(self.active_seq, "superseded")
        self.active_seq = seq

    def ended(self, seq: int) -> tuple[str, float, int] | None:
        """(outcome, commanded position, when) of a command that has ended, or None."""
        return self._ended.get(seq)

    def enable(self) -> None:
        def apply() -> None:
            if self.state is AxisState.DISABLED and self._task is None:
                self._go = True
                self._start_task(self._enable() if self._configured else self._bring_up())
                self.state = AxisState.STARTING
            elif self.state is AxisState.DISABLED:  # holding after reading the position
                self._go = True
                self.state = AxisState.STARTING

        self.commands.put(apply)

    def reset(self) -> None:
        """Clear faults: let the fault's reaction finish, fault-reset edge on the drive
        (retried), then enable again."""

        def apply() -> None:
            self._start_task(self._reset(self._task))

        self.commands.put(apply)

    def _reset(self, reaction: Generator[None, None, None] | None) -> Generator[None, None, None]:
        if reaction is not None:
            yield from reaction  # a fault's stop runs to its end first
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
            raise StartupError(FaultKind.STARTUP, f"drive node {self.node} stays in FAULT "
                               f"after {RESET_TRIES} resets")  # fmt: skip
        self.faults.clear()
        self._reaction = _NO_REACTION
        self._seen_emcy = self.view.emcy_count
        self._go = True
        if self._configured:
            yield from self._enable()
        else:
            yield from self._bring_up()

    # -- reporting -------------------------------------------------------------------------------

    @property
    def position(self) -> float | None:
        c = self.view.position_counts
        return None if c is None else self.scaling.position(c)

    @property
    def moving(self) -> bool:
        return self.traj is not None or self._ramping

    @property
    def powered(self) -> bool:
        """Whether the drive may have torque (by its last statusword)."""
        return self.view.state in POWERED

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
