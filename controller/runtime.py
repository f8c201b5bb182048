"""One control cycle for all axes on one bus: send, receive, supervise, plan the next setpoint.

Order within a cycle: each drive profile's leading frames (CiA 402: SYNC) and the setpoints
computed in the previous cycle go out first, so the send instant is tight; then the profiles'
trailing frames; then received frames are applied; then each axis supervises and evaluates
its trajectory for the next cycle. Nothing here knows which protocol a drive speaks.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import can

from controller import feed, plans, program
from controller.axis import Axis, QueuedCommand, group_outcome, new_command_seq
from controller.config import Config, ConfigError
from controller.drive.profile import BusProtocol, FastHandler, Received, is_data_frame
from controller.drive.registry import profile_class
from controller.errors import InputError
from controller.faults import Fault, FaultKind
from controller.trajectory import Limits, PlanningError, State, Trajectory

log = logging.getLogger(__name__)

SEND_RETRIES = 1  # per frame, within the cycle
SEND_FAIL_CYCLES = 3  # consecutive failing cycles before the bus is declared lost


@dataclass
class MoveGroup:
    """The axes of one coordinated move: they start together, arrive together, and if one
    faults the others stop under control."""

    seq: int
    faults_before: dict[str, int]


# A running move's replan under a new override is planned outside the loop, from where its
# axes will be this many cycles on at least (``Runtime.set_feed``), so that no cycle waits
# for it: a path of 100 blended corners takes some 50 ms to replan.
AHEAD_CYCLES = 3


@dataclass(eq=False)
class _Ahead:
    """A running move (``rest``, of ``members``) replanned ahead of time for the cycle that
    commands ``at_ns`` (``planned``: the remainder that replan advanced), from where the
    trajectories its axes ran then (``was``: each one and its start) put them at that time."""

    rest: feed.Remainder
    planned: feed.Remainder
    members: list[Axis]
    was: list[tuple[Trajectory | None, int]]  # (None: held at rest, a pause)
    trajs: list[Trajectory]
    at_ns: int

    def holds(self) -> bool:
        """Whether the axes are where it was planned from: the same move, along the same
        trajectories, commanded at its time (the states then are the very ones it took)."""
        return all(a.fed() is self.rest and a.traj is traj and a.traj_start_ns == start
                   and a.cmd_ns == self.at_ns
                   for a, (traj, start) in zip(self.members, self.was, strict=True))  # fmt: skip


class Runtime:
    def __init__(self, cfg: Config, bus: can.BusABC, trace: can.Listener | None = None,
                 enable: bool = True) -> None:  # fmt: skip
        """``enable``: the axes come up enabled; else they stop DISABLED once their position
        is read, until each is enabled."""
        self.cfg = cfg
        self.bus = bus
        self.trace = trace
        # One command queue for every axis, drained at one point of the cycle: commands to
        # several axes apply in the order given, a coordinated move in a single cycle.
        self.commands: queue.SimpleQueue[QueuedCommand] = queue.SimpleQueue()
        # Each drive profile's shared part, once for the axes that speak it.
        protocols: dict[str, BusProtocol] = {}
        for name in dict.fromkeys(a.profile for a in cfg.axes):
            axes = tuple(a for a in cfg.axes if a.profile == name)
            protocols[name] = profile_class(name).bus_protocol(cfg, axes)
        self.protocols = list(protocols.values())
        self.axes = {a.name: Axis(a, cfg, protocols[a.profile], self.commands, enable)
                     for a in cfg.axes}  # fmt: skip
        self.groups: list[MoveGroup] = []
        self.feed = 1.0  # the feed override (feed.py); set in the cycle (set_feed)
        self._feed_waiting: list[feed.Remainder] = []  # replans a blend put off (NotNow)
        self._feed_ahead: list[_Ahead] = []  # replans made ahead, waiting for their cycle
        # The cyclic feedback, every cycle from every axis, goes straight into the drive's
        # feedback (the general decode builds a dict per frame): id -> (length, unpack, apply).
        self._feedback: dict[int, FastHandler] = {}
        self._check_ids()
        self._build_feedback()
        for a in self.axes.values():
            a.drive.on_layout = self._build_feedback  # bring-up found its layout
            a.stop_group = self._stop_on_path
        self._channel = cfg.bus.channel
        self.malformed_frames = 0
        self.foreign_frames = 0
        self.send_errors = 0
        self.receive_errors = 0
        self._failing_cycles = 0
        self.on_cycle: Callable[[int], None] | None = None  # e.g. the systemd watchdog
        # Runs between sending and receiving: the embedded drive answers the SYNC here.
        self.after_send: Callable[[int], None] | None = None
        # The trace's clock (seconds): the wall clock, and the bus's own receive timestamps;
        # on simulated time, the simulated clock for every frame, so a trace shows the cycle.
        self.trace_time: Callable[[], float] = time.time
        self.trace_receive_time: Callable[[], float] | None = None

    def _check_ids(self) -> None:
        """No two parts on the bus may use one id: two axes (of one profile or two) or an axis
        and a profile's bus-wide frames. A mixed bus is where that happens (ODrive node 4
        uses 0x080..0x09F, CiA 402's SYNC and node 1's EMCY)."""
        owners: dict[int, str] = {}
        parts = [(f"the {type(p).__name__} frames", p.frame_ids()) for p in self.protocols]
        parts += [(f"axis {a.name} ({a.cfg.profile} node {a.cfg.node_id})", a.drive.frame_ids())
                  for a in self.axes.values()]  # fmt: skip
        for who, ids in parts:
            for frame_id in sorted(ids):
                other = owners.setdefault(frame_id, who)
                if other != who:
                    raise ConfigError(f"{other} and {who} both use CAN id 0x{frame_id:03X}: "
                                      "give one of them another node id")  # fmt: skip

    def _build_feedback(self) -> None:
        """The fast path's table, from every drive's cyclic feedback frames as they are now."""
        table: dict[int, FastHandler] = {}
        owners: dict[int, str] = {}
        for a in self.axes.values():
            for frame_id, handler in a.drive.fast_feedback().items():
                if frame_id in owners:
                    raise ConfigError(f"axes {owners[frame_id]} and {a.name} both receive "
                                      f"frame 0x{frame_id:03X}: check their node_id and "
                                      "protocol")  # fmt: skip
                owners[frame_id] = a.name
                table[frame_id] = handler
        self._feedback = table

    def cycle(self, now_ns: int) -> int:
        """One cycle; returns the nanoseconds spent in ``after_send`` (the embedded drive)."""
        ok = True
        for protocol in self.protocols:
            for msg in protocol.leading_frames(now_ns):
                ok = self._send(msg) and ok
        for axis in self.axes.values():
            for msg in axis.frames():
                ok = self._send(msg) and ok
        for protocol in self.protocols:
            for msg in protocol.trailing_frames(now_ns):
                ok = self._send(msg) and ok
        self._failing_cycles = 0 if ok else self._failing_cycles + 1
        peer_ns = 0
        if self.after_send is not None:
            t0 = time.perf_counter_ns()
            self.after_send(now_ns)
            peer_ns = time.perf_counter_ns() - t0
        self._drain(now_ns)
        for protocol in self.protocols:
            protocol.poll(now_ns)
        while not self.commands.empty():
            command = self.commands.get_nowait()
            try:
                command()
            except Exception:  # commands refuse themselves; this is the last line
                log.exception("a command failed in the cycle")
        if self._feed_ahead:
            self._take_ahead()
        if self._feed_waiting:
            self._feed_waiting = self._refeed(self._feed_waiting)
        for axis in self.axes.values():
            try:
                axis.update(now_ns)
            except Exception as err:  # a bug in the cycle stops this axis, not the loop
                log.exception("axis %s: cycle failed", axis.name)
                axis.fault(Fault(FaultKind.INTERNAL, f"internal error in the cycle: "
                                 f"{type(err).__name__}: {err}"))  # fmt: skip
        if self.groups:
            self._supervise_groups()
        if self._failing_cycles == SEND_FAIL_CYCLES:  # once per outage
            for axis in self.axes.values():
                axis.fault(Fault(FaultKind.BUS, f"CAN send failing for {self._failing_cycles} "
                                 "cycles"))  # fmt: skip
        if self.on_cycle is not None:
            self.on_cycle(now_ns)
        return peer_ns

    # -- coordinated moves ------------------------------------------------------------------

    def move_sync(self, targets: Mapping[str, float], limits: Mapping[str, Limits],
                  sync: str = "phase") -> MoveGroup:  # fmt: skip
        """Queue a move of several axes planned with plan_sync: all start in the same cycle
        and arrive together. Checked and planned here (soft limits, enabled) from each
        axis's commanded state, for the cycle that starts it (``feed.Prepared``)."""
        members = self._members(targets)
        for a in members:
            a.check_target(targets[a.name])

        def plan(starts: list[State]) -> tuple[list[Trajectory], feed.Remainder | None]:
            trajs = plans.sync(starts, [targets[a.name] for a in members],
                               [limits[a.name] for a in members], [a.cfg for a in members],
                               sync, self.cfg.loop.period_ms / 1e3)  # fmt: skip
            return trajs, feed.Line([a.cfg for a in members], [targets[a.name] for a in members],
                                    [limits[a.name] for a in members], sync)  # fmt: skip

        return self._queue_group(members, plan)

    def move_path(self, run: list) -> MoveGroup:
        """Queue a program's coordinated steps with blended corners (``program.path``): one
        motion of their axes, planned here from where they are commanded, for the cycle
        that starts it (``feed.Prepared``)."""
        members = self._members(run[0].targets)

        def plan(starts: list[State]) -> tuple[list[Trajectory], feed.Remainder | None]:
            steps, path = program.path(
                run, self.cfg, {a.name: s for a, s in zip(members, starts, strict=True)}
            )
            return path.trajs, feed.PathRest([a.cfg for a in members], steps, path)

        return self._queue_group(members, plan)

    def _members(self, names: Iterable[str]) -> list[Axis]:
        members = []
        for name in names:
            axis = self.axes.get(name)
            if axis is None:
                raise InputError(f"no axis named {name!r} (configured: {', '.join(self.axes)})")
            axis.check_can_move()
            members.append(axis)
        return members

    def _queue_group(self, members: list[Axis], plan: feed.MotionPlan) -> MoveGroup:
        """Queue a motion of several axes from their commanded states, under the feed
        override: planned here (refused at once if it cannot be) for the cycle that starts
        it (``feed.Prepared``); all start in that cycle, or none does."""
        group = MoveGroup(new_command_seq(), {a.name: a.fault_count for a in members})
        prepared = feed.Prepared(plan, [a.cmd for a in members], self.feed,
                                 f"coordinated move {group.seq}")  # fmt: skip

        def apply() -> None:
            try:
                busy = [a.name for a in members if not a.can_start()]
                if busy:
                    why = f"axis {busy[0]} is {self.axes[busy[0]].state.value}"
                    for a in members:  # all or none: a coordinated move never starts in part
                        a.refuse(group.seq, why)
                    return
                trajs, rest = prepared.at([a.cmd for a in members], self.feed)
            except Exception as err:
                log.exception("coordinated move %d failed", group.seq)
                for a in members:
                    a.refuse(group.seq, f"{type(err).__name__}: {err}")
                return
            for a, traj in zip(members, trajs, strict=True):
                a.start_trajectory(traj, group.seq, rest)
            self.groups.append(group)

        self.commands.put(apply)
        return group

    def _stop_on_path(self, axis: Axis, seq: int) -> bool:
        """A stop (or a switch-off) of ``axis`` while it runs a coordinated move (a line, or
        a path with blended corners): every axis of the move comes to rest on its path, at
        its own limits (as at the feed override's 0, ``feed.py``), each under a stop command
        of its own (``axis`` under ``seq``); one axis stopping alone would leave the path,
        and the others would go on. False (the axis stops by itself) where the move is not
        coordinated, or its stop cannot be planned in this cycle (inside a blend, where it
        is on no straight line)."""
        rest = axis.fed()
        if rest is None or len(rest.axes()) < 2:
            return False
        try:
            replanned = self._replan(rest, 0.0, "the stop of ")
        except feed.NotNow:
            return False
        if replanned is None:
            return False
        for a, traj in zip(*replanned, strict=True):
            a.stop_along(traj, seq if a is axis else new_command_seq())
        return True

    def _replan(self, rest: feed.Remainder, k: float,
                doing: str = "") -> tuple[list[Axis], list[Trajectory]] | None:  # fmt: skip
        """The axes of the running move ``rest`` and their trajectories replanned under
        override ``k`` from where they are commanded (``feed.replanned``: None, logged, if it
        cannot be; NotNow passes through); None too where one of its axes no longer runs it
        (it stops: a fault, and the group stops with it). ``doing``: what the log names."""
        members = [self.axes[name] for name in rest.axes()]
        if any(a.fed() is not rest for a in members):
            return None
        what = doing + "the move of " + ", ".join(a.name for a in members)
        lead = members[0]
        trajs = feed.replanned(rest, [a.cmd for a in members], k, what,
                               (lead.cmd_ns - lead.traj_start_ns) / 1e9)  # fmt: skip
        return None if trajs is None else (members, trajs)

    def set_feed(self, k: float) -> None:
        """Queue a feed override change (``feed.py``), for the next cycle: every running
        move under the feed is replanned under it, here, from where its axes will be a few
        cycles on (``_plan_ahead``), and takes that plan in that cycle; one that cannot be
        planned ahead so (the axes left that trajectory since, or it ends first), in the
        next cycle from where they are; one that cannot be replanned at all goes on as
        planned (logged); one that cannot be in that cycle (inside a blend), in the first
        that can. ``k`` is checked by the caller (``feed.override_of``)."""
        ahead = self._plan_ahead(k)

        def apply() -> None:
            self.feed = k
            for axis in self.axes.values():
                axis.feed = k
            self._feed_ahead = ahead  # (an earlier change's, not yet taken, is superseded)
            self._feed_waiting = self._refeed(None, skip=[a.rest for a in ahead])

        self.commands.put(apply)

    def _plan_ahead(self, k: float) -> list[_Ahead]:
        """The running moves under the feed replanned under ``k``, outside the loop, each
        for a cycle at least AHEAD_CYCLES on (the first after that where it is on a straight
        part), from the state its axes' trajectories give them then; those that cannot be
        are left to the cycle. Where planning them took so long that that cycle has come,
        planned again further ahead (twice the time taken), and at most three times."""
        groups: dict[int, tuple[feed.Remainder, list[Axis]]] = {}
        for axis in list(self.axes.values()):
            rest = axis.fed()
            if rest is not None and id(rest) not in groups:
                groups[id(rest)] = (rest, [self.axes[n] for n in rest.axes()])
        if not groups:
            return []
        period_ns = self.cfg.loop.period_ns
        lead_ns = AHEAD_CYCLES * period_ns
        for _attempt in range(3):
            now_ns = max(a.cmd_ns for a in self.axes.values())
            t0 = time.perf_counter_ns()
            ahead = [
                a
                for rest, members in groups.values()
                if (a := self._ahead(rest, members, k, now_ns + lead_ns)) is not None
            ]
            took_ns = time.perf_counter_ns() - t0
            if all(a.cmd_ns + period_ns < x.at_ns for x in ahead for a in x.members):
                return ahead  # (each ready a cycle before its own)
            lead_ns = (max(a.cmd_ns for a in self.axes.values()) - now_ns
                       + (2 * took_ns // period_ns + 1) * period_ns)  # fmt: skip
        return []

    def _ahead(self, rest: feed.Remainder, members: list[Axis], k: float,
               at_ns: int) -> _Ahead | None:  # fmt: skip
        """``rest`` replanned under ``k`` for the cycle commanding ``at_ns`` or the first
        after it where it can be (a path: on a straight part), on a copy, from where the
        axes' trajectories put them then (or where they are held, paused); None where a
        trajectory ends first, or it cannot be planned (the cycle tries, and says)."""
        was = [(a.traj, a.traj_start_ns) for a in members]
        held = [a.cmd for a in members]
        ends_ns = min((start + round(traj.duration * 1e9) for traj, start in was
                       if traj is not None), default=at_ns + 1)  # fmt: skip
        lead_start_ns = was[0][1]
        planned = rest.copy()  # (one for every cycle tried: what it waits for, it keeps)
        while at_ns < ends_ns:
            starts = [here if traj is None else State(*traj.at((at_ns - start) / 1e9)[:3])
                      for (traj, start), here in zip(was, held, strict=True)]  # fmt: skip
            try:
                trajs = planned.replan(starts, k, (at_ns - lead_start_ns) / 1e9)
            except feed.NotNow:
                at_ns += self.cfg.loop.period_ns
                continue
            except (PlanningError, InputError):
                return None
            return _Ahead(rest, planned, members, was, trajs, at_ns)
        return None

    def _take_ahead(self) -> None:
        """The replans made ahead whose cycle came: taken where the axes are where they
        were planned from, else replanned in this cycle (the loop ran late past theirs), or
        dropped (the move ended, or another command took over)."""
        due = [x for x in self._feed_ahead if all(a.cmd_ns >= x.at_ns for a in x.members)]
        if not due:
            return
        self._feed_ahead = [x for x in self._feed_ahead if x not in due]  # (by identity)
        late: list[feed.Remainder] = []
        for x in due:
            if x.holds():
                for a, traj in zip(x.members, x.trajs, strict=True):
                    a.follow(traj)
                    a.adopt(x.planned)
            elif all(a.fed() is x.rest for a in x.members):
                late.append(x.rest)
        self._feed_waiting += late  # (replanned with those waiting, next in this cycle)

    def _refeed(self, only: list[feed.Remainder] | None,
                skip: list[feed.Remainder] | None = None) -> list[feed.Remainder]:  # fmt: skip
        """Replan the running moves under the feed (``only`` these, if given; not those
        of ``skip``: planned ahead); returns those that cannot be in this cycle (NotNow),
        to try again in the next."""
        waiting: list[feed.Remainder] = []
        seen: set[int] = set()
        for axis in self.axes.values():
            rest = axis.fed()
            if rest is None or id(rest) in seen:
                continue
            seen.add(id(rest))
            if only is not None and not any(rest is r for r in only):
                continue
            if skip is not None and any(rest is r for r in skip):
                continue
            try:
                replanned = self._replan(rest, self.feed)
            except feed.NotNow:
                waiting.append(rest)
                continue
            if replanned is not None:
                for a, traj in zip(*replanned, strict=True):
                    a.follow(traj)
        return waiting

    def group_outcome(self, group: MoveGroup) -> str | None:
        return group_outcome(
            [self.axes[n].outcome(group.seq, fb) for n, fb in group.faults_before.items()]
        )

    def _supervise_groups(self) -> None:
        for group in list(self.groups):
            outcomes = {n: self.axes[n].outcome(group.seq, fb)
                        for n, fb in group.faults_before.items()}  # fmt: skip
            if "fault" in outcomes.values():
                for name, outcome in outcomes.items():
                    if outcome is None:
                        log.warning("axis %s: stopping, another axis of its move faulted", name)
                        self.axes[name].stop_now()
                self.groups.remove(group)
            elif all(o is not None for o in outcomes.values()):
                self.groups.remove(group)

    def switch_off_directly(self) -> None:
        """The last resort when the loop cannot run (it died, or would not confirm): every
        drive that may have torque, or was last told to enable, is told to stop or switch off
        straight on the bus, by its profile."""
        for axis in self.axes.values():
            sent = axis.drive.switch_off_directly(self._send)
            if sent is not None:
                log.warning("axis %s: %s sent directly", axis.name, sent)

    def _send(self, msg: can.Message) -> bool:
        for _ in range(1 + SEND_RETRIES):
            try:
                self.bus.send(msg, timeout=0)
            except can.CanError as err:
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 1000 == 0:
                    log.warning("CAN send failed (%d so far): %s", self.send_errors, err)
                continue
            if self.trace is not None:  # as sent: Tx, on our channel, when it went
                msg.timestamp = self.trace_time()
                msg.is_rx = False
                msg.channel = self._channel
                self.trace.on_message_received(msg)
            return True
        return False

    def _drain(self, now_ns: int) -> None:
        recv, trace, feedback = self.bus.recv, self.trace, self._feedback
        while True:
            try:
                msg = recv(0.0)
            except (can.CanError, OSError) as err:
                self.receive_errors += 1
                if self.receive_errors == 1 or self.receive_errors % 1000 == 0:
                    log.warning("CAN receive failed (%d so far): %s", self.receive_errors, err)
                return
            if msg is None:
                return
            if trace is not None:
                if self.trace_receive_time is not None:
                    msg.timestamp = self.trace_receive_time()
                trace.on_message_received(msg)
            fast = feedback.get(msg.arbitration_id)
            if fast is not None and is_data_frame(msg, fast[0]):
                fast[2](*fast[1](msg.data), now_ns)
                continue
            received = Received.FOREIGN
            for protocol in self.protocols:
                received = protocol.receive(msg, now_ns)
                if received is not Received.FOREIGN:
                    break
            if received is Received.MALFORMED:
                self.malformed_frames += 1
            elif received is Received.FOREIGN:
                self.foreign_frames += 1
