"""The library facade over a running session: move, jog, stop, wait, report and shut down.

Direct mode (`motion move` without a service) and motiond's loop process both drive the axes
through this, so there is one lifecycle: every way out of ``with Machine(session)`` (the end,
an error, a signal turned into an exception, a lost pipe, a time-out) stops what moves under
control and leaves every drive switched off, confirmed by its statusword. Commands are
checked here, before anything is queued: a refused command changes nothing.

>>> from controller.clock import SimClock
>>> from controller.config import parse
>>> cfg = parse({"bus": {"channel": "doctest"}, "loop": {"realtime": "off"}})
>>> with Session(cfg, clock=SimClock(), enable=False) as session, Machine(session) as m:
...     m.start()
...     m.enable()
...     m.wait(m.move("x", 10.0))
'done'
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from controller import plans
from controller.axis import Axis, AxisState, group_outcome
from controller.config import AxisConfig
from controller.errors import CommunicationError, DriveFault, MotionError
from controller.session import Session, merge_reports
from controller.trajectory import Limits, State, sync_mode

log = logging.getLogger(__name__)

START_TIMEOUT_S = 10.0  # the drives must answer and be identified within this
ENABLE_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 30.0  # a controlled stop from full speed takes far less
OFF_TIMEOUT_S = 10.0  # switching off: a fault's quick stop may take QUICK_STOP_TIMEOUT_NS


@dataclass
class Ticket:
    """A command the machine took: what waiting for it and reporting on it need."""

    kind: str  # "move", "move_sync", "jog", "stop", "home"
    seq: int
    axes: tuple[str, ...]
    targets: dict[str, float | None]
    planned_s: float | None
    faults_before: dict[str, int]
    cycles0: int = 0
    missed0: int = 0
    given_ns: int = 0  # on the loop's clock
    extra: dict[str, Any] = field(default_factory=dict)

    def as_given(self) -> dict:
        """The dict the service's operations keep for ``wait`` (worker -> server)."""
        given: dict[str, Any] = {"seq": self.seq, "kind": self.kind,
                                 "planned_duration_s": self.planned_s,
                                 "cycles0": self.cycles0, "missed0": self.missed0,
                                 "given_ns": self.given_ns}  # fmt: skip
        if len(self.axes) == 1 and self.kind != "move_sync":
            (name,) = self.axes
            given.update(axis=name, target=self.targets[name],
                         faults_before=self.faults_before[name])  # fmt: skip
        else:
            given.update(axes=list(self.axes), targets=self.targets, kind="move",
                         faults_before=self.faults_before, sync=self.extra.get("sync"))  # fmt: skip
        if "method" in self.extra:
            given["method"] = self.extra["method"]
        return given


class Machine:
    def __init__(self, session: Session) -> None:
        self.session = session
        self.runtime = session.runtime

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

    def enable(self, names: list[str] | None = None, timeout_s: float = ENABLE_TIMEOUT_S) -> None:
        """Enable the axes (all by default), holding where they stand; raise why not."""
        axes = self._axes(names)
        for a in axes:  # all checked before any is enabled: a refusal changes nothing
            if a.state is AxisState.FAULT:
                raise DriveFault(f"axis {a.name} is in fault: {a.faults[-1].message}; "
                                 "run `motion reset`")  # fmt: skip
            a.check_live("enable")
        for a in axes:
            a.enable()
        self.session.wait_for(lambda: all(a.state not in _COMING_UP for a in axes), timeout_s)
        for a in axes:
            raise_fault(a)
            if a.state not in (AxisState.READY, AxisState.MOVING):
                raise DriveFault(f"axis {a.name} did not come up: {a.state.value}")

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
        return target, limits, plans.move(self._start(a), target, limits, a.cfg).duration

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
             relative: bool = False) -> Ticket:  # fmt: skip
        a = self.session.axis(name)
        target, limits, planned_s = self.check_move(name, target, overrides, relative)
        return self._ticket("move", (a,), {a.name: target}, planned_s,
                            lambda: a.move(target, limits))  # fmt: skip

    def move_sync(self, targets: Mapping[str, float], overrides: Mapping | None = None,
                  relative: bool = False, sync: str = "phase") -> Ticket:  # fmt: skip
        """A coordinated move (plan_sync): the axes start and arrive together, on a straight
        line from rest (``sync="phase"``; ``"time"``: each axis its own profile)."""
        axes = [self.session.axis(n) for n in targets]
        checked = {a.name: self.check_move(a.name, targets[a.name], overrides, relative)
                   for a in axes}  # fmt: skip
        absolute = {n: c[0] for n, c in checked.items()}
        limits = {n: c[1] for n, c in checked.items()}
        starts = [self._start(a) for a in axes]
        mode = sync_mode(starts, sync, [absolute[a.name] for a in axes])
        planned = plans.sync(starts, [absolute[a.name] for a in axes],
                             [limits[a.name] for a in axes], [a.cfg for a in axes],
                             mode)  # fmt: skip
        ticket = self._ticket(
            "move_sync",
            tuple(axes),
            dict(absolute),
            planned[0].duration,
            lambda: self.runtime.move_sync(absolute, limits, mode).seq,
        )
        ticket.extra["sync"] = mode
        return ticket

    def jog(self, name: str, velocity: float, overrides: Mapping | None = None,
            for_s: float | None = None) -> Ticket:  # fmt: skip
        """A jog, until stopped or at the soft limit; ``for_s``: the axis itself stops it
        after that long (the ticket then ends "done" when it stands)."""
        a = self.session.axis(name)
        limits = self.check_jog(name, velocity, overrides)
        return self._ticket("jog", (a,), {a.name: None}, for_s,
                            lambda: a.jog(velocity, limits, for_s))  # fmt: skip

    def home(self, name: str, method: int | None = None) -> Ticket:
        """Start homing one axis (the drive's own method); wait on the ticket."""
        a = self.session.axis(name)
        ticket = self._ticket("home", (a,), {a.name: None}, None, lambda: a.home(method))
        ticket.extra["method"] = a.cfg.homing.method if method is None else method
        return ticket

    def home_all(self, names: list[str] | None = None, method: int | None = None,
                 timeout_s: float | None = None) -> list[tuple[Ticket, str]]:  # fmt: skip
        """Home the axes (all by default) in ``homing.sequence`` order: equal numbers
        together, lower first (as LinuxCNC's HOME_SEQUENCE). Stops at the first group that
        does not end "done"; returns (ticket, outcome) for each axis that homed or tried."""
        done: list[tuple[Ticket, str]] = []
        for group in homing_groups([a.cfg for a in self._axes(names)]):
            tickets = [self.home(n, method) for n in group]
            for t in tickets:
                limit = (
                    timeout_s
                    if timeout_s is not None
                    else (self.session.axis(t.axes[0]).cfg.homing.timeout_s + STOP_TIMEOUT_S)
                )
                done.append((t, self.wait(t, limit)))  # fmt: skip
            if any(o != "done" for _, o in done):
                break
        return done

    def home_report(self, ticket: Ticket, outcome: str) -> dict:
        a = self.session.axis(ticket.axes[0])
        ended = a.ended(ticket.seq)
        end_ns = self.session.clock.now_ns() if ended is None else ended[2]
        return {"axis": a.name, "method": ticket.extra.get("method"), "outcome": outcome,
                "homed": a.homed, "position": a.position,
                "offset": a.cfg.homing.offset, "unit": a.cfg.unit,
                "duration_s": round((end_ns - ticket.given_ns) / 1e9, 6),
                "faults": [f.as_dict() for f in a.faults]}  # fmt: skip

    def reset(self, names: list[str] | None = None, enable: bool = True) -> list[Ticket]:
        """Clear the axes' faults (all by default) and enable them again; every axis is
        checked first (a silent drive refuses the reset, and nothing changes)."""
        axes = self._axes(names)
        for a in axes:
            a.check_live("reset")
        return [self._ticket("reset", (a,), {a.name: None}, None, _resetter(a, enable))
                for a in axes]  # fmt: skip

    def stop(self, names: list[str] | None = None, quick: bool = False,
             only: int | None = None) -> list[Ticket]:  # fmt: skip
        """Stop the axes (all by default); ``only``: only where command ``only`` is still in
        charge (see ``Axis.stop``)."""
        return [self._ticket("stop", (a,), {a.name: None}, None, _stopper(a, quick, only))
                for a in self._axes(names)]  # fmt: skip

    def _ticket(self, kind: str, axes: tuple[Axis, ...], targets: dict[str, float | None],
                planned_s: float | None, give: Callable[[], int]) -> Ticket:  # fmt: skip
        faults_before = {a.name: a.fault_count for a in axes}
        stats = self.session.loop.stats
        cycles0, missed0 = stats.cycles, stats.missed
        given_ns = self.session.clock.now_ns()
        seq = give()
        return Ticket(kind, seq, tuple(a.name for a in axes), targets, planned_s,
                      faults_before, cycles0, missed0, given_ns)  # fmt: skip

    # -- waiting and reporting -----------------------------------------------------------------

    def outcome(self, ticket: Ticket) -> str | None:
        """ "done", "superseded", "refused", "fault", or None while it runs; a fault is
        decided only once every axis of the command stands."""
        axes = [self.session.axis(n) for n in ticket.axes]
        outcome = group_outcome([a.outcome(ticket.seq, ticket.faults_before[a.name])
                                 for a in axes])  # fmt: skip
        if outcome == "fault" and any(a.moving for a in axes):
            return None
        return outcome

    def wait(self, ticket: Ticket, timeout_s: float | None = None,
             on_progress: Callable[[Ticket], None] | None = None) -> str:  # fmt: skip
        """Wait for ``ticket``'s outcome (``on_progress`` is called while it runs); raise
        CommunicationError if the loop dies or ``timeout_s`` passes."""

        def decided() -> bool:
            if on_progress is not None:
                on_progress(ticket)
            return self.outcome(ticket) is not None

        limit = timeout_s if timeout_s is not None else _wait_bound(ticket)
        if not self.session.wait_for(decided, limit):
            raise CommunicationError(f"{ticket.kind} did not end within {limit:.0f} s")
        outcome = self.outcome(ticket)
        assert outcome is not None
        return outcome  # (a motion is done once its drive is there: Axis._settle)

    def report(self, ticket: Ticket, outcome: str | None = None) -> dict:
        """The report of ``ticket`` (`motion move --json`, DESIGN.md); several axes merged."""
        reports = []
        for name in ticket.axes:
            a = self.session.axis(name)
            reports.append(self.session.report(a, ticket.targets.get(name), ticket.planned_s,
                                               ticket.cycles0, ticket.missed0, ticket.seq,
                                               ticket.given_ns))  # fmt: skip
        report = reports[0] if len(reports) == 1 else merge_reports(reports)
        if len(reports) > 1:
            report["reached"] = all(r["reached"] for r in reports)
            report["sync"] = ticket.extra.get("sync")
        if outcome is not None:
            report["outcome"] = outcome
        return report

    def raise_outcome(self, ticket: Ticket, outcome: str) -> None:
        """Raise what a command that did not end "done" means (DriveFault or
        CommunicationError naming the axis and the reason)."""
        for name in ticket.axes:
            raise_fault(self.session.axis(name), since=ticket.faults_before[name])
        if outcome in ("superseded", "refused"):
            what = (f"axis {ticket.axes[0]}: the {ticket.kind}" if len(ticket.axes) == 1
                    else "the coordinated move")  # fmt: skip
            why = self.session.axis(ticket.axes[0]).refused_why
            detail = f" ({why})" if outcome == "refused" and why else ""
            raise DriveFault(f"{what} was {outcome}{detail}")

    # -- the way out ---------------------------------------------------------------------------

    def stop_all(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """A controlled stop of every moving axis; returns once they stand (or time out)."""
        axes = self._axes(None)
        for a in axes:
            if a.moving and a.state is not AxisState.FAULT:
                a.stop()
        self.session.wait_for(lambda: not any(a.moving for a in axes), timeout_s)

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


_COMING_UP = (AxisState.STARTING, AxisState.DISABLED)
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


def _wait_bound(ticket: Ticket) -> float:
    """How long a command may take before something is wrong: its plan and then some."""
    if ticket.kind == "jog" and ticket.planned_s is None:
        return 1e9  # until stopped
    return (ticket.planned_s or 0.0) * 1.5 + STOP_TIMEOUT_S


def raise_fault(axis: Axis, since: int = 0) -> None:
    """Raise the faults the axis raised after fault count ``since`` as one exception: the
    message names the first (the cause) and the last; exit 4 if any of them is a
    communication fault, else 3."""
    new = min(axis.fault_count - since, len(axis.faults))
    if not axis.faults or new <= 0:
        return
    recent = axis.faults[-new:]
    first, last = recent[0], recent[-1]
    then = f"; then {last.message}" if last is not first and last.message != first.message else ""
    err = CommunicationError if any(f.communication for f in recent) else DriveFault
    raise err(f"axis {axis.name}: {first.message}{then}")
