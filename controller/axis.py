"""One axis at run time: the active trajectory, commands, and the reaction to faults.

Called once per cycle by the runtime (``update``), after the received frames were applied to
the drive's feedback. The drive itself is behind its profile (``drive/profile.py``): the axis
asks it for power and hands it setpoints in user units; supervision (``supervision.py``) and
the command ledger (``ledger.py``) are parts of their own. Commands from other threads are
queued and applied inside the cycle, so planning always starts from the commanded state of the
last setpoint: no discontinuity, ever. Every setpoint passes the ``SetpointGuard`` first.

Sequences that span cycles (bring-up, enabling, a fault's stop, disabling, a reset) are
generators in ``_task``, stepped once per cycle; at most one runs at a time.

Time names: ``*_ns`` on the loop's clock; ``traj_t`` is trajectory time in seconds.
"""

from __future__ import annotations

import logging
import math
import queue
from collections.abc import Callable, Generator
from enum import Enum

import can

from controller import feed, plans, program
from controller.config import AxisConfig, Config
from controller.drive.profile import (
    STEP_TIMEOUT_NS,
    BusProtocol,
    Identity,
    Power,
    StartupError,
    wait_until,
)
from controller.drive.registry import profile_class
from controller.drive.scaling import Scaling
from controller.errors import CommunicationError, DriveFault, InputError
from controller.faults import Fault, FaultKind
from controller.guard import SetpointGuard
from controller.ledger import CommandLedger, command_outcome, group_outcome, new_command_seq
from controller.supervision import FEEDBACK_CYCLES, Supervisor
from controller.trajectory import Limits, PlanningError, State, Trajectory, plan_velocity

__all__ = ["Axis", "AxisState", "QueuedCommand", "command_outcome", "group_outcome",
           "new_command_seq"]  # fmt: skip

log = logging.getLogger(__name__)

MAX_JOG_S = 1e6  # a timed jog (about 11 days): longer is a typo, not a plan
QUICK_STOP_TIMEOUT_NS = 5_000_000_000  # the drive's own ramp must reach standstill within this
STANDSTILL_CYCLES = 10  # consecutive cycles that show standstill before switching off
STANDSTILL_FRACTION = 0.01  # of vmax: what counts as standing still

QueuedCommand = Callable[[], None]  # applied inside the cycle


class AxisState(Enum):
    STARTING = "STARTING"  # bring-up: configuration, start of cyclic operation, enabling
    READY = "READY"  # enabled, holding position
    MOVING = "MOVING"
    STOPPING = "STOPPING"  # a jerk-limited stop
    QUICK_STOP = "QUICK_STOP"  # the drive's own quick-stop ramp
    DISABLING = "DISABLING"  # switching the drive off, until it confirms it
    DISABLED = "DISABLED"  # the drive has no torque (confirmed); position known
    HOMING = "HOMING"  # the drive's own homing (CiA 402 mode 6); the setpoint tracks it
    FAULT = "FAULT"  # a fault was raised; its reaction stops and switches the drive off


# Enabled and commanding. Module constants: tested every cycle, and an Enum member's
# attribute lookup costs more than the identity tests of a tuple.
ENABLED_STATES = (AxisState.READY, AxisState.MOVING, AxisState.STOPPING)
_FAULT = AxisState.FAULT
_HOMING = AxisState.HOMING
_ENABLE = Power.ENABLE

# Fault reactions, in escalating order.
_NO_REACTION, _CONTROLLED_STOP, _QUICK_STOP = 0, 1, 2


class Axis:
    def __init__(self, cfg: AxisConfig, config: Config, bus: BusProtocol,
                 commands: queue.SimpleQueue[QueuedCommand],
                 enable: bool = True) -> None:  # fmt: skip
        """``bus``: the shared part of the axis's drive profile on this bus. ``enable``: bring
        the drive up to following setpoints by itself; else stop once its position is read
        (DISABLED, nothing written) until ``enable()``."""
        self.cfg = cfg
        self.name = cfg.name
        self.node = cfg.node_id
        self.period_ns = config.loop.period_ns
        self.scaling = Scaling(cfg.counts_per_unit, cfg.invert, cfg.offset)
        self.limits = cfg.limits
        self.guard = SetpointGuard(self.limits, cfg.soft_limits, config.loop.period_ms / 1e3,
                                   cfg.counts_per_unit, cfg.unit)  # fmt: skip
        self._standstill_counts = max(
            1, round(STANDSTILL_FRACTION * cfg.vmax * cfg.counts_per_unit * self.period_ns / 1e9)
        )
        self.now_ns = 0
        self.drive = profile_class(cfg.profile)(cfg, config, bus, self.scaling,
                                                 lambda: self.now_ns)  # fmt: skip
        self.feedback = self.drive.feedback
        self.ledger = CommandLedger()
        period_ns = self.drive.feedback_period_ns  # a drive that sends at its own rate
        cycles = (
            FEEDBACK_CYCLES
            if period_ns is None
            else max(
                FEEDBACK_CYCLES, math.ceil(FEEDBACK_CYCLES * period_ns / config.loop.period_ns)
            )
        )
        self.supervisor = Supervisor(cfg, self.feedback, self.scaling, self.fault, cycles)
        self.state = AxisState.STARTING
        self.faults: list[Fault] = []
        # Commands from other threads, applied inside the cycle. The runtime shares one queue
        # among its axes and drains it, so commands to several axes keep their order.
        self.commands = commands
        self.traj: Trajectory | None = None
        self.traj_start_ns = 0
        self._cmd = (0.0, 0.0, 0.0)  # commanded (p, v, a) at cmd_ns, user units: see cmd
        self.cmd_ns = 0
        self.moves_done = 0
        # A motion whose plan has ended waits here until the drive is there: (command, target,
        # deadline_ns, in the window since_ns or None), see _settle().
        self._arriving: tuple[int, float, int, int | None] | None = None
        self._window_counts = cfg.window * cfg.counts_per_unit
        self._window_ns = round(cfg.position_window_ms * 1e6)
        self._settle_ns = round(cfg.settle_s * 1e9)
        self._sent: tuple[float, ...] = (0, 0, 0, 0)  # the last setpoints (counts), newest: our
        # following error, which allows the drive a delay of a few cycles
        self._go = enable  # bring-up may go past reading the position
        self._enabled_ns: int | None = None  # when the drive followed (commanding since)
        self._reaction = _NO_REACTION
        self._ramping = False  # the drive brakes on its own quick-stop ramp
        self.identity: Identity | None = None
        self.released = False  # see release()
        self.release_error: str | None = None  # why the last release failed
        self.homed = False  # homed since this controller started, and the drive kept it
        self._stop_at_ns: int | None = None  # a timed jog ends here (loop time)
        self.feed = 1.0  # the feed override (feed.py), set by the runtime for every axis
        # The running move's rest, replanned when the override changes: (its command, it).
        self.remainder: tuple[int, feed.Remainder] | None = None
        # A stop of an axis of a coordinated move, which brings every axis of it to rest on
        # its path (the runtime's; True if it did); and the stop trajectory it gave this one.
        self.stop_group: Callable[[Axis, int], bool] | None = None
        self._path_stop: Trajectory | None = None
        self._task: Generator[None, None, None] | None = self._bring_up()

    @property
    def cmd(self) -> State:
        """The commanded state at cmd_ns (user units). Kept as a tuple, replaced whole each
        cycle (a reader in another thread sees one cycle's values), and made a State only
        when read: it is written every cycle and read by commands and status."""
        p, v, a = self._cmd
        return State(p, v, a)

    @property
    def setpoint(self) -> tuple[float, float] | None:
        """The next setpoint, in the drive's units."""
        return self.drive.setpoint

    def frames(self) -> list[can.Message]:
        """This cycle's frames to the drive."""
        return self.drive.frames()

    # -- the cycle -------------------------------------------------------------------------------

    def update(self, now_ns: int) -> None:
        self.now_ns = now_ns
        if self.homed and self.feedback.position_lost:
            self.homed = False
            log.warning("axis %s: the drive lost its position (rebooted, or an encoder fault): "
                        "no longer homed", self.name)  # fmt: skip
        if self._task is not None:
            self._step_task()
        if self._stop_at_ns is not None and now_ns >= self._stop_at_ns:
            self._end_timed_motion()
        if self._arriving is not None:
            self._settle()
        if self.supervisor.watching:
            self.supervisor.check(now_ns)
            if self.state in ENABLED_STATES:  # (a fault just found has changed it)
                # The position is held against the setpoints when the drive has just said
                # where it is (one that reports at its own, slower, rate is not judged on an
                # old position); its state, every cycle.
                self.supervisor.check_following(
                    self._sent, self.feedback.last_feedback_ns == now_ns
                )
        # Trajectory time advances one period per cycle: after a stall (a late, skipped cycle)
        # the profile resumes where it was instead of jumping the setpoint ahead.
        self._next_setpoint(self.cmd_ns + self.period_ns)

    def _end_timed_motion(self) -> None:
        """A jog's time is up: a jerk-limited stop ends it (its outcome "done" once it
        stands); anything that took over since has cleared the time."""
        self._stop_at_ns = None
        if self.state is AxisState.MOVING and self._task is None:
            self.traj = plan_velocity(self.cmd, 0.0, self.limits)
            self.traj_start_ns = self.cmd_ns
            self.state = AxisState.STOPPING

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
        """Make ``task`` the axis's sequence, ending the one before (and its requests)."""
        self.drive.cancel()
        self._task = task

    def _next_setpoint(self, at_ns: int) -> None:
        """Evaluate the trajectory for the next setpoint, one period after the last one."""
        fb = self.feedback
        if self.drive.power is not _ENABLE or not fb.following or self._enabled_ns is None:
            if fb.following and self.drive.setpoint is not None and self.state is not _HOMING:
                # Told to stop following, but it may follow still: hold the last setpoint.
                self.drive.hold()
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
                # A move or stop ends here (once the drive is there, _settle); a sequence's
                # stop (disable, a fault) goes on; a paused move (override 0) holds, in charge.
                paused = self.feed == 0.0 and self.fed() is not None
                if (self._task is None and not paused
                        and self.state in (AxisState.MOVING, AxisState.STOPPING)):  # fmt: skip
                    self.state = AxisState.READY
                    self._arriving = (self.ledger.active_seq, p, self.now_ns + self._settle_ns,
                                      None)  # fmt: skip
        self.cmd_ns = at_ns
        p, v, _ = self._cmd
        try:
            self.drive.command(p, v)
        except InputError as err:  # not representable on the wire: never sent; a stop
            self.fault(Fault(FaultKind.SETPOINT_REFUSED, f"setpoint refused: {err}"))
            return
        sent = self.drive.setpoint
        if sent is not None:
            s = self._sent
            self._sent = (sent[0], s[0], s[1], s[2])

    def _settle(self) -> None:
        """A motion whose plan has ended is done once the drive's position has stayed within
        the position window of its end for position_window_ms (CiA 402 0x6067 / 0x6068), or
        when settle_s runs out: then it is done but not there, and says how far off."""
        assert self._arriving is not None
        seq, target, deadline_ns, since_ns = self._arriving
        if self.ledger.active_seq != seq or self.state is not AxisState.READY:
            self._arriving = None  # another command, or a fault, took over
            return
        counts = self.feedback.position_counts
        actual = None if counts is None else self.scaling.position(counts)
        off_counts = None if actual is None else abs(actual - target) * self.cfg.counts_per_unit
        inside = (off_counts is not None and not self.feedback.stale
                  and off_counts <= self._window_counts)  # fmt: skip
        now = self.now_ns
        if inside and since_ns is None:
            self._arriving = (seq, target, deadline_ns, now)
            since_ns = now
        elif not inside:
            self._arriving = (seq, target, deadline_ns, None)
            since_ns = None
        if since_ns is not None and now - since_ns >= self._window_ns:
            reached = True
        elif now >= deadline_ns:
            reached = False
        else:
            return
        self._arriving = None
        self.moves_done += 1
        self.ledger.finished(seq, target, now, arrival=(actual, reached))

    def _refuse_setpoint(self, why: str, at_ns: int) -> None:
        """A setpoint the guard refused never goes out: the axis faults and stops from the
        last good setpoint (this cycle's setpoint is the stop's first, if the guard takes
        it; else the drive's quick stop, holding the last good one)."""
        self.fault(Fault(FaultKind.SETPOINT_REFUSED, f"setpoint refused: {why}"))
        self._next_setpoint(at_ns)  # the stop's first setpoint, or a hold while it quick-stops

    def _track_actual(self) -> None:
        """Not commanding motion: the setpoint follows the drive, so enabling never jumps."""
        counts = self.feedback.position_counts
        if counts is not None:
            p = self.scaling.position(counts)
            self._cmd = (p, 0.0, 0.0)
            self.guard.reset(p)
            self.cmd_ns = self.now_ns + self.period_ns
            self.traj = None
            self.drive.track_actual()
            self._sent = (counts, counts, counts, counts)  # a stream starts where it stands

    # -- bring-up --------------------------------------------------------------------------------

    def _bring_up(self) -> Generator[None, None, None]:
        """Identify the drive and read where the motor is (nothing written); then, once
        allowed, configure it, start its cyclic exchange and enable it."""
        ident = yield from self.drive.identify()
        self.identity = ident
        if self.feedback.position_counts is None:
            self.feedback.position_counts = ident.position_counts
        if not self._go:
            self.state = AxisState.DISABLED
            log.info("axis %s: node %d at %.6f %s, not enabled", self.name, self.node,
                     self.scaling.position(ident.position_counts), self.cfg.unit)  # fmt: skip
            while not self._go:
                yield
        self.state = AxisState.STARTING
        yield from self.drive.configure()
        feedback = self.drive.feedback

        def no_reply() -> StartupError:
            bad = f" ({feedback.bad_feedback})" if feedback.bad_feedback else ""
            return StartupError(FaultKind.STARTUP_NO_REPLY, f"first {feedback.feedback_frame}: "
                                f"no reply within 1 s from node {self.node}{bad}")  # fmt: skip

        yield from wait_until(lambda: feedback.last_feedback_ns is not None,
                              lambda: self.now_ns, no_reply)  # fmt: skip
        self.supervisor.watch(self.now_ns)
        yield from self._enable()

    def _enable(self) -> Generator[None, None, None]:
        self._track_actual()  # the setpoint starts where the motor is
        yield from self.drive.prepare_enable()
        deadline = self.now_ns + 3 * STEP_TIMEOUT_NS
        while True:
            silent = self.supervisor.not_live(self.now_ns)
            if silent is not None:  # no power without live feedback
                self.drive.request(Power.OFF)
                raise StartupError(FaultKind.FEEDBACK_LOST, f"drive node {self.node} not "
                                   f"enabled: {silent}")  # fmt: skip
            self.drive.request(Power.ENABLE)
            if self.feedback.following:
                break
            if self.feedback.faulted:
                raise StartupError(FaultKind.STARTUP, f"drive node {self.node} is in FAULT; "
                                   "run `motion reset`")  # fmt: skip
            if self.now_ns > deadline:
                raise StartupError(FaultKind.STARTUP_NO_REPLY, f"drive node {self.node} stuck "
                                   f"in {self.feedback.state_name}: no reply within "
                                   "3 s")  # fmt: skip
            self._track_actual()
            yield
        self._track_actual()
        self._enabled_ns = self.now_ns
        self.supervisor.acknowledge_errors()
        self.state = AxisState.READY
        log.info("axis %s: operation enabled at %.6f %s", self.name, self.cmd.p, self.cfg.unit)

    # -- switching off ---------------------------------------------------------------------------

    def _quick_stop(self) -> Generator[None, None, None]:
        """The drive's quick stop: it brakes on its own ramp; wait for standstill (or give up
        after QUICK_STOP_TIMEOUT_NS, e.g. without feedback)."""
        self.drive.request(Power.QUICK_STOP)
        self._enabled_ns = None
        self._ramping = True
        fb = self.feedback
        deadline = self.now_ns + QUICK_STOP_TIMEOUT_NS
        still, last = 0, fb.position_counts
        try:
            while fb.powered and self.now_ns < deadline:
                counts = fb.position_counts
                fresh = fb.last_feedback_ns == self.now_ns
                if fresh and counts is not None and last is not None:
                    moved = abs(counts - last) > self._standstill_counts
                    still = 0 if moved or fb.following else still + 1
                    if still >= STANDSTILL_CYCLES:
                        break
                last = counts if fresh else last
                yield
        finally:
            self._ramping = False

    def _power_down(self) -> Generator[None, None, None]:
        """Switch the drive off (no torque), confirmed by the drive."""
        self._enabled_ns = None
        self.traj = None
        deadline = self.now_ns + STEP_TIMEOUT_NS
        silent_cycles = 0
        while True:
            self.drive.request(Power.OFF)
            if not self.feedback.powered:
                return
            if self.silent:  # it cannot confirm: the command goes out, and is said
                silent_cycles += 1
                if silent_cycles > 2:
                    log.error("axis %s: drive node %d is silent: told to switch off (%s), not "
                              "confirmed", self.name, self.node,
                              self.drive.describe_power())  # fmt: skip
                    return
            elif self.now_ns > deadline:
                self._record(Fault(FaultKind.DRIVE_FAULT, f"drive node {self.node} did not "
                                   f"switch off within 1 s (still "
                                   f"{self.feedback.state_name})"))  # fmt: skip
                return
            yield

    def _controlled_stop(self) -> Generator[None, None, None]:
        """A jerk-limited stop from the commanded state, while the drive follows (or the
        stop on its coordinated move's path it is on, ``stop_along``)."""
        if self.traj is None and self._cmd[1] == 0.0 and self._cmd[2] == 0.0:
            return
        if not self._on_path_stop():  # (one on its coordinated move's path goes on)
            self.traj = plan_velocity(self.cmd, 0.0, self.limits)
            self.traj_start_ns = self.cmd_ns
        while self.traj is not None and self._enabled_ns is not None:
            yield

    # -- faults ----------------------------------------------------------------------------------

    def _record(self, fault: Fault) -> None:
        # The command it ends reports it too (``extra``: the CLI prints it only there).
        log.warning("axis %s: %s", self.name, fault.message, extra={"fault": True})
        self.ledger.count_fault()
        self.faults.append(fault)
        del self.faults[:-16]

    def fault(self, fault: Fault) -> None:
        """Stop commanding motion, bring the axis to a stop, switch the drive off, report.

        The reaction escalates, never relaxes: a jerk-limited stop while the drive follows,
        the drive's own quick stop when it may not hear us (a communication fault) or when
        our stop itself was refused; then the drive is switched off, and stays supervised."""
        self._record(fault)
        self.ledger.faulted(self._cmd[0], self.now_ns)
        self.state = AxisState.FAULT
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
        self._step_task()  # its first frames go out with the next cycle's

    def _fault_reaction(self, quick: bool) -> Generator[None, None, None]:
        if not quick and self._enabled_ns is not None and self.feedback.following:
            try:
                yield from self._controlled_stop()
            except PlanningError as err:  # from a state the guard passed: should not happen
                log.error("axis %s: no controlled stop (%s): quick stop", self.name, err)
                quick = True
        if quick and self.feedback.powered:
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
        if self.cfg.require_homing and not self.homed:
            raise InputError(f"axis {self.name} is not homed (axis.require_homing): run "
                             "`motion home` first")  # fmt: skip

    def check_target(self, target: float) -> None:
        plans.check_target(self.cfg, target)
        self.scaling.position_counts(target)

    def move(self, target: float, limits: Limits | None = None) -> int:
        """Queue a move to ``target``; returns its command number (see ``outcome``)."""
        self.check_target(target)
        self.check_can_move()
        lim = limits or self.limits
        return self._plan_motion(
            lambda start: plans.move(start, target, lim, self.cfg, self.period_ns / 1e9),
            rest=lambda start: feed.Legs(self.cfg, start.p, [program.Leg(target, lim)]),
        )

    def jog(self, velocity: float, limits: Limits | None = None,
            for_s: float | None = None) -> int:  # fmt: skip
        """Move at ``velocity`` until stopped, stopping by itself at the soft limit, and
        after ``for_s`` seconds (loop time, counted by the axis itself: a jog given through
        the service ends on time whatever becomes of its client)."""
        lim = limits or self.limits
        if for_s is not None and not 0.0 < for_s <= MAX_JOG_S:
            raise InputError(f"jog duration {for_s!r} s must be in 0..{MAX_JOG_S:g} s")
        plans.check_jog(self.cfg, velocity, lim)
        self.check_can_move()
        if velocity == 0.0:
            return self.stop()
        for_ns = None if for_s is None else round(for_s * 1e9)
        return self._plan_motion(lambda start: plans.jog(start, velocity, lim, self.cfg),
                                 for_ns)  # fmt: skip

    def move_chain(self, steps: list) -> int:
        """Queue a program's moves that blend (``program.chain``): one trajectory through
        their targets, planned from where the axis stands (it must be at rest)."""
        self.check_can_move()

        def plan(start: State) -> Trajectory:
            if start.v != 0.0 or start.a != 0.0:
                raise PlanningError("a blended run starts at rest; the axis is moving")
            return program.chain(steps, self.cfg, start.p)[0]

        return self._plan_motion(
            plan, rest=lambda start: feed.Legs(self.cfg, start.p,
                                               program.legs(steps, self.cfg, start.p)),
        )  # fmt: skip

    def _plan_motion(self, plan: Callable[[State], Trajectory], for_ns: int | None = None,
                     rest: Callable[[State], feed.Remainder] | None = None) -> int:  # fmt: skip
        """Queue the motion ``plan(start)`` gives from the commanded state, planned here
        (what it cannot plan is refused at once) for the cycle that starts it
        (``feed.Prepared``); ``for_ns``: it ends with a jerk-limited stop after this long;
        ``rest``: a move under the feed override, its remainder (``feed.py``) from its
        start."""
        prepared = feed.Prepared(
            lambda starts: ([plan(starts[0])], None if rest is None else rest(starts[0])),
            [self.cmd], self.feed, f"axis {self.name}")  # fmt: skip
        seq = new_command_seq()

        def apply() -> None:
            if self.can_start():
                (traj,), remainder = prepared.at([self.cmd], self.feed)
                self.start_trajectory(traj, seq, remainder)
                if for_ns is not None:
                    self._stop_at_ns = self.now_ns + for_ns
            else:
                self.refuse(seq, f"axis {self.name} is {self.state.value}")

        return self._queue(seq, apply)

    # Inside the cycle only (a command's apply, or the runtime for coordinated moves).

    def can_start(self) -> bool:
        """Whether a motion command may start now."""
        return self.state in ENABLED_STATES and self._task is None

    def refuse(self, seq: int, why: str = "") -> None:
        self.ledger.refuse(seq, why, self._cmd[0], self.now_ns)

    def _take_charge(self, seq: int) -> None:
        """Command ``seq``'s cycle came: it decides the motion from now on."""
        self.ledger.start(seq, self._cmd[0], self.now_ns)

    def _finished(self, seq: int) -> None:
        self.ledger.finished(seq, self._cmd[0], self.now_ns)

    def start_trajectory(self, traj: Trajectory, seq: int,
                         remainder: feed.Remainder | None = None) -> None:  # fmt: skip
        """Follow ``traj`` from the next setpoint on (it starts at the commanded state);
        ``remainder``: what the feed override replans (``feed.py``)."""
        self.remainder = None if remainder is None else (seq, remainder)
        self.traj = traj
        self.traj_start_ns = self.cmd_ns
        self.state = AxisState.MOVING
        self._stop_at_ns = None
        self._arriving = None
        self._take_charge(seq)
        self.supervisor.max_following_error = 0.0

    def fed(self) -> feed.Remainder | None:
        """The remainder of the move running now, if it is under the feed override."""
        rest = self.remainder
        if rest is None or rest[0] != self.ledger.active_seq:
            return None
        return rest[1] if self.state is AxisState.MOVING and self._task is None else None

    def follow(self, traj: Trajectory) -> None:
        """Go on along ``traj`` (the same move, replanned), from the commanded state."""
        self.traj = traj
        self.traj_start_ns = self.cmd_ns

    def adopt(self, rest: feed.Remainder) -> None:
        """The running move's remainder from now on: ``rest``, a copy of it replanned ahead
        (``Runtime.set_feed``), whose plan the axis now follows."""
        if self.remainder is not None:
            self.remainder = (self.remainder[0], rest)

    def stop_now(self) -> int:
        """A jerk-limited stop, inside the cycle (e.g. another axis of the move faulted)."""
        seq = new_command_seq()
        self._apply_stop(seq, quick=False)
        return seq

    def stop(self, quick: bool = False, only: int | None = None) -> int:
        """Queue a jerk-limited stop (``quick``: the drive's quick stop, then switched off);
        ``only``: stop only if command ``only`` is still the one in charge then (a client
        that hung up ends its own jog, not what another client started since)."""
        seq = new_command_seq()

        def apply() -> None:
            if only is None or self.ledger.active_seq == only:
                self._apply_stop(seq, quick)
            else:
                self._finished(seq)

        return self._queue(seq, apply)

    def _apply_stop(self, seq: int, quick: bool) -> None:
        if not quick and self.stop_group is not None and self.stop_group(self, seq):
            return  # its coordinated move stops on its path, this axis under ``seq``
        self._take_charge(seq)
        if self.state is AxisState.HOMING:  # the drive's own motion: its quick stop, then off
            self._start_task(self._switch_off(seq, quick=True))
        elif self.state in ENABLED_STATES and self._task is None:
            if quick:
                self.state = AxisState.QUICK_STOP
                self._start_task(self._switch_off(seq, quick=True))
            elif not self._on_path_stop():  # (one on its move's path goes on, this stop's)
                self.traj = plan_velocity(self.cmd, 0.0, self.limits)
                self.traj_start_ns = self.cmd_ns
                self.state = AxisState.STOPPING
        else:  # nothing to stop (or a sequence that stops by itself is under way)
            self._finished(seq)

    def _on_path_stop(self) -> bool:
        """Whether the axis is coming to rest on its coordinated move's path (``stop_along``)."""
        return self._path_stop is not None and self.traj is self._path_stop

    def stop_along(self, traj: Trajectory, seq: int) -> None:
        """Come to rest along ``traj`` (from the commanded state: its coordinated move's
        path, ``Runtime``), under stop command ``seq``."""
        self._take_charge(seq)
        self.traj = self._path_stop = traj
        self.traj_start_ns = self.cmd_ns
        self.state = AxisState.STOPPING

    def _switch_off(self, seq: int, quick: bool = False) -> Generator[None, None, None]:
        """Stop (jerk-limited, or ``quick``: the drive's quick stop), then switch off."""
        if self.state is AxisState.HOMING and self.feedback.powered:
            yield from self._quick_stop()  # the drive moves by itself: its own quick stop
        elif self._enabled_ns is not None and self.feedback.following:
            if quick:
                yield from self._quick_stop()
            elif self.traj is not None or self._cmd[1] != 0.0:
                self.state = AxisState.STOPPING
                yield from self._controlled_stop()
        self.state = AxisState.DISABLING
        yield from self._power_down()
        self.state = AxisState.DISABLED
        self._finished(seq)

    def disable(self) -> int:
        """Queue: stop under control if moving, then switch the drive off (confirmed)."""
        seq = new_command_seq()

        def apply() -> None:
            if self.stop_group is not None:  # a coordinated move stops on its path first
                self.stop_group(self, seq)
            self._take_charge(seq)
            if self.state is not _FAULT and (self.state is not AxisState.DISABLED
                                             or self.feedback.powered):  # fmt: skip
                self._go = False
                self._start_task(self._switch_off(seq))
            else:  # off already, or the fault's reaction switches it off by itself
                self._finished(seq)

        return self._queue(seq, apply)

    def home(self, method: int | None = None) -> int:
        """Queue a homing by the drive's own ``method`` (default: ``axis.homing.method``);
        returns its command number. The axis must be enabled and standing."""
        if self.state == AxisState.FAULT:
            raise DriveFault(f"axis {self.name} is in fault: {self.faults[-1].message}; "
                             "run `motion reset`")  # fmt: skip
        if self.state not in ENABLED_STATES:
            raise DriveFault(f"axis {self.name} is {self.state.value}, not enabled")
        if self.moving:
            raise DriveFault(f"axis {self.name} is moving: stop it before homing")
        method = self.cfg.homing.method if method is None else method
        seq = new_command_seq()

        def apply() -> None:
            if self.can_start() and not self.moving:
                self._take_charge(seq)
                self.state = AxisState.HOMING
                self._start_task(self._home(seq, method))
            else:
                self.refuse(seq, f"axis {self.name} is {self.state.value}")

        return self._queue(seq, apply)

    def _home(self, seq: int, method: int) -> Generator[None, None, None]:
        h = self.cfg.homing
        methods = yield from self.drive.homing_methods()
        if methods is not None and method not in methods:  # refused: nothing changed
            self.state = AxisState.READY
            self.refuse(seq, f"homing method {method} is not one the drive of axis "
                        f"{self.name} has (it lists {', '.join(map(str, methods))}); "
                        "nothing moved")  # fmt: skip
            return
        self._enabled_ns = None  # the drive moves by itself: the setpoint tracks it
        self.traj = None
        self.homed = False
        log.info("axis %s: homing by method %d", self.name, method)
        yield from self.drive.home(method, h.speed_search, h.speed_zero, h.acceleration,
                                   h.offset, round(h.timeout_s * 1e9))  # fmt: skip
        self.feedback.position_lost = False
        self.homed = True
        yield from self._enable()  # back to following setpoints, from where it stands now
        log.info("axis %s: homed, at %.6f %s", self.name, self.cmd.p, self.cfg.unit)
        self._finished(seq)

    def release(self) -> None:
        """Queue, for an orderly exit with the drive switched off: the profile's release
        (``released`` says when it is done; a drive that may have torque is not released)."""

        def apply() -> None:
            if not self.drive.configured:  # nothing written to it: nothing to take back
                self.released = True
            elif self._task is None and self.switched_off:
                self._start_task(self._release())
            else:
                log.warning("axis %s: not released (%s)", self.name, self.state.value)
                self.released = True

        self.released = False
        self.commands.put(apply)

    def _release(self) -> Generator[None, None, None]:
        try:
            yield from self.drive.release()
        except StartupError as err:  # the drive is off, but will fault once we are gone
            log.error("axis %s: release failed: %s", self.name, err)
            self.release_error = str(err)
        self.released = True

    def check_live(self, what: str) -> None:
        """Refuse ``what`` (CommunicationError, nothing changed) while a drive that runs its
        cyclic exchange is silent: nothing is powered without live feedback."""
        if self.drive.configured and self.supervisor.watching:
            why = self.supervisor.not_live(self.now_ns)
            if why is not None:
                raise CommunicationError(f"axis {self.name}: {what} refused: {why}; the drive "
                                         "is silent (check its power, wiring and the bus); "
                                         "nothing was changed")  # fmt: skip

    def enable(self) -> None:
        """Queue: enable the drive, holding where it stands (refused while it is silent)."""
        self.check_live("enable")

        def apply() -> None:
            if self.state is AxisState.DISABLED and self._task is None:
                self._go = True
                self._start_task(self._enable() if self.drive.configured else self._bring_up())
                self.state = AxisState.STARTING
            elif self.state is AxisState.DISABLED:  # holding after reading the position
                self._go = True
                self.state = AxisState.STARTING

        self.commands.put(apply)

    def reset(self, enable: bool = True) -> int:
        """Queue: clear faults (let a fault's reaction finish, reset the drive's fault), then
        enable again (``enable=False``: leave it switched off, DISABLED); returns its command
        number. Refused at once, and again when its turn comes, while the drive is silent:
        a refused reset changes nothing, then or later."""
        self.check_live("reset")
        seq = new_command_seq()

        def apply() -> None:
            reaction = self._task if self.state is AxisState.FAULT else None
            self._take_charge(seq)
            self._start_task(self._reset(seq, reaction, enable))

        return self._queue(seq, apply)

    def _reset(self, seq: int, reaction: Generator[None, None, None] | None,
               enable: bool) -> Generator[None, None, None]:  # fmt: skip
        if reaction is not None:
            yield from reaction  # a fault's stop runs to its end first
        if self.drive.configured and self.supervisor.watching:
            silent = self.supervisor.not_live(self.now_ns)
            if silent is not None:
                self.refuse(seq, f"reset refused: {silent}; nothing was changed")
                return
        self.supervisor.rearm()
        self.state = AxisState.STARTING
        self._enabled_ns = None
        yield from self.drive.reset_fault()
        self.faults.clear()
        self._reaction = _NO_REACTION
        self.supervisor.acknowledge_errors()
        self._go = enable
        if not enable:
            self.state = AxisState.DISABLED
        elif self.drive.configured:
            yield from self._enable()
        else:
            yield from self._bring_up()
        self._finished(seq)

    # -- the ledger, for waiters ---------------------------------------------------------------

    @property
    def fault_count(self) -> int:
        return self.ledger.fault_count

    @property
    def refused_why(self) -> str:
        return self.ledger.refused_why

    def outcome(self, seq: int, faults_before: int) -> str | None:
        """What became of command ``seq`` (see ``ledger.command_outcome``)."""
        return command_outcome(seq, faults_before, self.ledger.progress)

    def progress(self) -> dict:
        return self.ledger.progress

    def ended(self, seq: int) -> tuple[str, float, int] | None:
        return self.ledger.ended(seq)

    # -- reporting -------------------------------------------------------------------------------

    @property
    def max_following_error(self) -> float:
        return self.supervisor.max_following_error

    @property
    def position(self) -> float | None:
        c = self.feedback.position_counts
        return None if c is None else self.scaling.position(c)

    @property
    def moving(self) -> bool:
        return self.traj is not None or self._ramping or self.state is AxisState.HOMING

    @property
    def powered(self) -> bool:
        """Whether the drive may have torque (as it last reported)."""
        return self.feedback.powered

    @property
    def busy(self) -> bool:
        """A sequence (bring-up, enabling, a stop, a reset, homing) is under way."""
        return self._task is not None

    @property
    def switched_off(self) -> bool:
        """Off (or never on), and told to stay so; for a silent drive (``off_unconfirmed``),
        told to switch off with nobody to confirm it."""
        return ((not self.feedback.powered or self.silent) and self.drive.power is not _ENABLE
                and not self.moving)  # fmt: skip

    @property
    def silent(self) -> bool:
        """Nothing the drive says now can confirm its power state: its feedback is stale, and
        its heartbeat (where it carries the state, as ODrive's) is not current either."""
        fb = self.feedback
        return fb.stale and not (fb.power_in_heartbeat
                                 and self.supervisor.heartbeat_live(self.now_ns))  # fmt: skip

    @property
    def off_unconfirmed(self) -> bool:
        """Told to switch off, but the drive is silent: nobody can say it did."""
        return self.silent and self.feedback.powered

    def status(self) -> dict:
        fb = self.feedback
        heard_ns, fed_ns = fb.last_heartbeat_ns, fb.last_feedback_ns
        return {
            "name": self.name,
            "unit": self.cfg.unit,
            "profile": self.cfg.profile,
            "state": self.feedback.state_name,
            "axis_state": self.state.value,
            "homed": self.homed,
            "position": self.position,
            "commanded_position": self.cmd.p,
            # A silent drive's last figures are not where it is now: marked stale.
            "velocity": None if fb.stale else self.scaling.velocity(fb.velocity_counts),
            "stale": fb.stale,
            "feedback_age_ms": None if fed_ns is None else round((self.now_ns - fed_ns) / 1e6, 1),
            "moving": self.moving,
            "paused": self.feed == 0.0 and self.fed() is not None,
            "faults": [f.as_dict() for f in self.faults],
            **self.drive.status(),
            "heartbeat_age_ms": None
            if heard_ns is None
            else round((self.now_ns - heard_ns) / 1e6, 1),
        }
