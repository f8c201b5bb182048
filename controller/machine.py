"""The library facade over a running session: commands in, and the guaranteed way out.

Direct mode (`motion move` without a service) and motiond's loop process both drive the axes
through this, so there is one lifecycle: every way out of ``with Machine(session)`` (the end,
an error, a signal turned into an exception, a lost pipe, a time-out) stops what moves under
control and leaves every drive switched off, confirmed by its statusword. Commands are
checked here, before anything is queued: a refused command changes nothing. What became of a
command, waiting for it and its report are the operations' (``service/operations.py``), the
same over motiond's pipe and in this process (``controller.direct``).

>>> from controller.clock import SimClock
>>> from controller.config import parse
>>> from controller.direct import LocalClient
>>> cfg = parse({"bus": {"channel": "doctest"}, "loop": {"realtime": "off"}})
>>> with Session(cfg, clock=SimClock(), enable=False) as session, Machine(session) as m:
...     m.start()
...     client = LocalClient(session, m)
...     _ = client.call("enable")
...     client.wait(client.call("move", target=10.0))["outcome"]
'done'
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from types import TracebackType

from controller import feed, plans, program
from controller.axis import Axis, AxisState
from controller.command import Command, fault_error, fault_record
from controller.config import AxisConfig
from controller.errors import CommunicationError, DriveFault, MotionError
from controller.session import Session
from controller.trajectory import Limits, State, sync_mode

log = logging.getLogger(__name__)

START_TIMEOUT_S = 10.0  # the drives must answer and be identified within this
OFF_TIMEOUT_S = 10.0  # switching off: a fault's quick stop may take QUICK_STOP_TIMEOUT_NS


class Machine:
    def __init__(self, session: Session) -> None:
        self.session = session
        self.runtime = session.runtime
        self._resume_at = 1.0  # the override a resume returns to: the last above 0

    # -- bring-up ------------------------------------------------------------------------------

    def start(self, timeout_s: float = START_TIMEOUT_S) -> None:
        """Run the loop and wait until every drive has answered (identified, or up if the
        session enables by itself); a drive that faults on the way raises here."""
        self.session.start()
        if not self.session.wait_for(self.session.ready, timeout_s):
            raise CommunicationError(
                f"the drives did not answer within {timeout_s:g} s (check node ids, bitrate, "
                "wiring and drive power)"
            )
        for axis in self.runtime.axes.values():
            raise_fault(axis)

    def enable(self, names: list[str] | None = None) -> None:
        """Enable the axes (all by default), holding where they stand (the operations wait
        for them to come up); every axis is checked first: a refusal changes nothing."""
        axes = self._axes(names)
        for a in axes:
            if a.state is AxisState.FAULT:
                raise DriveFault(f"axis {a.name} is in fault: {a.faults[-1].message}; "
                                 "run `motion reset`")  # fmt: skip
            a.check_live("enable")
        for a in axes:
            a.enable()

    def disable(self, names: list[str] | None = None) -> list[str]:
        """Stop under control where moving, then switch off (confirmed in the snapshots)."""
        axes = self._axes(names)
        for a in axes:
            a.disable()
        return [a.name for a in axes]

    def _axes(self, names: list[str] | None) -> list[Axis]:
        if names is None:
            return list(self.runtime.axes.values())
        return [self.session.axis(n) for n in names]

    # -- commands ------------------------------------------------------------------------------

    def target_of(self, name: str, target: float, relative: bool) -> float:
        """The absolute target of a move (``relative``: from the commanded position, or from
        the drive's when not enabled), checked against the soft limits."""
        a = self.session.axis(name)
        if relative:
            here = a.cmd.p if a.state in _COMMANDING else a.position
            if here is None:
                raise CommunicationError(f"axis {name}: the drive's position is not known")
            target = here + target
        a.check_target(target)
        return target

    def check_move(self, name: str, target: float, overrides: Mapping | None = None,
                   relative: bool = False) -> tuple[float, Limits, float]:  # fmt: skip
        """(absolute target, limits, planned duration) of a move, or why it is refused:
        planned from where the axis is commanded, or stands when not enabled."""
        a = self.session.axis(name)
        limits = a.cfg.capped_limits(**(overrides or {}))
        target = self.target_of(name, target, relative)
        period_s = self.session.cfg.loop.period_ms / 1e3
        return target, limits, plans.move(self._start(a), target, limits, a.cfg, period_s).duration

    def check_jog(self, name: str, velocity: float, overrides: Mapping | None = None) -> Limits:
        """The limits of a jog, or why it is refused (it runs to the soft limit at most)."""
        a = self.session.axis(name)
        limits = a.cfg.capped_limits(**(overrides or {}))
        if velocity != 0.0 and abs(velocity) <= limits.vmax:
            plans.jog(self._start(a), velocity, limits, a.cfg)
        return limits

    def _start(self, a: Axis) -> State:
        """Where a plan for ``a`` starts: its commanded state, or where it stands."""
        if a.state in _COMMANDING:
            return a.cmd
        if a.position is None:
            raise CommunicationError(f"axis {a.name}: the drive's position is not known")
        return State(a.position)

    def move(self, name: str, target: float, overrides: Mapping | None = None,
             relative: bool = False) -> Command:  # fmt: skip
        a = self.session.axis(name)
        target, limits, planned_s = self.check_move(name, target, overrides, relative)
        return self._command("move", (a,), {a.name: target}, planned_s,
                             lambda: a.move(target, limits))  # fmt: skip

    def move_sync(self, targets: Mapping[str, float], overrides: Mapping | None = None,
                  relative: bool = False, sync: str = "phase") -> Command:  # fmt: skip
        """A coordinated move (plan_sync): the axes start and arrive together, on a straight
        line from rest (``sync="phase"``; ``"time"``: each axis its own profile)."""
        axes = [self.session.axis(n) for n in targets]
        checked = {a.name: self.check_move(a.name, targets[a.name], overrides, relative)
                   for a in axes}  # fmt: skip
        absolute = {n: c[0] for n, c in checked.items()}
        limits = {n: c[1] for n, c in checked.items()}
        starts = [self._start(a) for a in axes]
        mode = sync_mode(
            starts, sync, [absolute[a.name] for a in axes], [limits[a.name] for a in axes]
        )
        planned = plans.sync(starts, [absolute[a.name] for a in axes],
                             [limits[a.name] for a in axes], [a.cfg for a in axes],
                             mode, self.session.cfg.loop.period_ms / 1e3)  # fmt: skip
        return self._command("move", tuple(axes), dict(absolute), planned[0].duration,
                             lambda: self.runtime.move_sync(absolute, limits, mode).seq,
                             sync=mode)  # fmt: skip

    def jog(self, name: str, velocity: float, overrides: Mapping | None = None,
            for_s: float | None = None) -> Command:  # fmt: skip
        """A jog, until stopped or at the soft limit; ``for_s``: the axis itself stops it
        after that long (the ticket then ends "done" when it stands)."""
        a = self.session.axis(name)
        limits = self.check_jog(name, velocity, overrides)
        return self._command("jog", (a,), {a.name: None}, for_s,
                             lambda: a.jog(velocity, limits, for_s))  # fmt: skip

    def move_chain(self, name: str, steps: list) -> Command:
        """A program's run of moves that blend (``program.chain``): one command through all
        their targets, from where the axis stands."""
        a = self.session.axis(name)
        start = self._start(a)
        traj, _passed = program.chain(steps, a.cfg, start.p)
        end = traj.at(traj.duration)[0]
        return self._command("move", (a,), {a.name: end}, traj.duration,
                             lambda: a.move_chain(steps))  # fmt: skip

    # -- the feed override (feed.py) -------------------------------------------------------------

    def override(self, percent: float) -> dict:
        """Set the feed override (0..150 %): every running move is replanned in the next
        cycle, and every move after it planned under it; 0 pauses."""
        k = feed.override_of(percent)
        if k > 0.0:
            self._resume_at = k
        self.runtime.set_feed(k)
        return feed.status(k)

    def pause(self) -> dict:
        """Bring every move under the feed to rest on its path, and hold it there."""
        if self.runtime.feed > 0.0:
            self._resume_at = self.runtime.feed
        self.runtime.set_feed(0.0)
        return feed.status(0.0)

    def resume(self) -> dict:
        """Go on from a pause at the override before it."""
        self.runtime.set_feed(self._resume_at)
        return feed.status(self._resume_at)

    def move_path(self, steps: list) -> Command:
        """A program's coordinated steps with blended corners (``program.path``): one command
        along the whole path, from where the axes stand."""
        axes = [self.session.axis(n) for n in steps[0].targets]
        plan, path = program.path(steps, self.session.cfg, {a.name: self._start(a) for a in axes})
        return self._command("move", tuple(axes), dict(zip(plan.names, plan.waypoints[-1],
                                                           strict=True)),
                             path.trajs[0].duration, lambda: self.runtime.move_path(steps).seq,
                             sync="phase")  # fmt: skip

    def home(self, name: str, method: int | None = None) -> Command:
        """Start homing one axis (the drive's own method)."""
        a = self.session.axis(name)
        return self._command("home", (a,), {a.name: None}, None, lambda: a.home(method),
                             method=a.cfg.homing.method if method is None else method)  # fmt: skip

    def reset(self, names: list[str] | None = None, enable: bool = True) -> list[Command]:
        """Clear the axes' faults (all by default) and enable them again; every axis is
        checked first (a silent drive refuses the reset, and nothing changes)."""
        axes = self._axes(names)
        for a in axes:
            a.check_live("reset")
        return [self._command("reset", (a,), {a.name: None}, None, _resetter(a, enable))
                for a in axes]  # fmt: skip

    def stop(self, names: list[str] | None = None, quick: bool = False,
             only: int | None = None) -> list[Command]:  # fmt: skip
        """Stop the axes (all by default); ``only``: only where command ``only`` is still in
        charge (see ``Axis.stop``)."""
        return [self._command("stop", (a,), {a.name: None}, None, _stopper(a, quick, only))
                for a in self._axes(names)]  # fmt: skip

    def _command(self, kind: str, axes: tuple[Axis, ...], targets: dict[str, float | None],
                 planned_s: float | None, give: Callable[[], int], *, sync: str | None = None,
                 method: int | None = None) -> Command:  # fmt: skip
        faults_before = {a.name: a.fault_count for a in axes}
        stats = self.session.loop.stats
        cycles0, missed0 = stats.cycles, stats.missed
        given_ns = self.session.clock.now_ns()
        seq = give()
        return Command(kind, seq, tuple(a.name for a in axes), targets, planned_s,
                       faults_before, cycles0, missed0, given_ns, sync, method)  # fmt: skip

    # -- the way out ---------------------------------------------------------------------------

    def shutdown(self, timeout_s: float = OFF_TIMEOUT_S) -> None:
        """Stop what moves under control, then switch every drive off, confirmed by its
        statusword. A Ctrl-C meanwhile does not cut it short (it is raised afterwards); if
        the loop is dead, the drives are told to stop and switch off directly."""
        interrupted: BaseException | None = None
        for _ in range(3):
            try:
                self._switch_everything_off(timeout_s)
                break
            except KeyboardInterrupt as err:  # the steps are idempotent: once more
                interrupted = err
        if interrupted is not None:
            raise interrupted

    def _switch_everything_off(self, timeout_s: float) -> None:
        axes = self._axes(None)
        if self.session.running():
            for a in axes:
                a.disable()  # stops under control first if moving
            if self.session.wait_for(lambda: all(_off(a) for a in axes), timeout_s):
                for a in axes:
                    a.release()
                if not self.session.wait_for(lambda: all(a.released for a in axes), 2.0):
                    log.warning("drives not released within 2 s")
                failed = [a for a in axes if a.release_error]
                if failed:  # off, but each will fault when our heartbeat stops: said
                    raise CommunicationError("; ".join(
                        f"axis {a.name}: switched off, but its release failed ({a.release_error})"
                        "; it will raise a heartbeat fault now that the controller is gone"
                        for a in failed))  # fmt: skip
                silent = [a for a in axes if a.off_unconfirmed]
                if silent:  # told to switch off; nobody can say they did
                    raise CommunicationError("; ".join(
                        f"axis {a.name}: drive node {a.node} is silent: told to switch off "
                        f"({a.drive.describe_power()}), not confirmed"
                        for a in silent))  # fmt: skip
                return
            log.error(
                "drives not confirmed off within %g s: %s",
                timeout_s,
                ", ".join(f"{a.name} {a.feedback.state_name}" for a in axes if not _off(a)),
            )
            self.session.loop.stop()
            self.session.join()
        self.runtime.switch_off_directly()

    def __enter__(self) -> Machine:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        try:
            self.shutdown()
        except MotionError as err:  # the error that brought us here matters more
            if exc is None:
                raise
            log.error("shutdown: %s", err)


_COMMANDING = (AxisState.READY, AxisState.MOVING, AxisState.STOPPING)


def _stopper(axis: Axis, quick: bool, only: int | None = None) -> Callable[[], int]:
    return lambda: axis.stop(quick, only)


def _resetter(axis: Axis, enable: bool) -> Callable[[], int]:
    return lambda: axis.reset(enable)


def _off(a: Axis) -> bool:
    return a.switched_off


def homing_groups(axes: list[AxisConfig]) -> list[list[str]]:
    """Axis names grouped by ``homing.sequence``, lowest first."""
    numbers = sorted({a.homing.sequence for a in axes})
    return [[a.name for a in axes if a.homing.sequence == n] for n in numbers]


def raise_fault(axis: Axis, since: int = 0) -> None:
    """Raise the faults the axis raised after fault count ``since`` as one exception: the
    message names the first (the cause) and the last; exit 4 if any of them is a
    communication fault, else 3."""
    new = min(axis.fault_count - since, len(axis.faults))
    if not axis.faults or new <= 0:
        return
    raise fault_error(axis.name, fault_record(axis.faults[-new:]))
