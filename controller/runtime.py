"""One control cycle for all axes on one bus: send, receive, supervise, plan the next setpoint.

Order within a cycle (DESIGN.md "The cycle"): SYNC and the setpoints computed in the previous
cycle go out first, so the send instant is tight; then received frames are applied; then
each axis supervises and evaluates its trajectory for the next cycle.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import can

from controller.axis import Axis, QueuedCommand, group_outcome, new_command_seq
from controller.config import Config
from controller.drive.cia402 import Command
from controller.drive.sdo import SdoClient
from controller.drive.wire import MalformedFrame, Wire, is_data_frame
from controller.errors import InputError
from controller.faults import Fault, FaultKind
from controller.trajectory import Limits, plan_sync

log = logging.getLogger(__name__)

SEND_RETRIES = 1  # per frame, within the cycle
SEND_FAIL_CYCLES = 3  # consecutive failing cycles before the bus is declared lost


@dataclass
class MoveGroup:
    """The axes of one coordinated move: they start together, arrive together, and if one
    faults the others stop under control."""

    seq: int
    faults_before: dict[str, int]


class Runtime:
    def __init__(self, cfg: Config, bus: can.BusABC, trace: can.Listener | None = None,
                 enable: bool = True) -> None:  # fmt: skip
        """``enable``: the axes come up enabled; else they stop DISABLED once their position
        is read, until each is enabled."""
        self.cfg = cfg
        self.bus = bus
        self.trace = trace
        self.wire = Wire([a.node_id for a in cfg.axes])
        self.sdo = SdoClient(self.wire)
        # One command queue for every axis, drained at one point of the cycle: commands to
        # several axes apply in the order given, a coordinated move in a single cycle.
        self.commands: queue.SimpleQueue[QueuedCommand] = queue.SimpleQueue()
        self.axes = {a.name: Axis(a, cfg.loop, self.wire, self.sdo, self.commands, enable, cfg.bus)
                     for a in cfg.axes}  # fmt: skip
        self.groups: list[MoveGroup] = []
        self._by_node = {a.node: a for a in self.axes.values()}
        # The feedback PDOs, every cycle from every axis, go straight into the drive's view
        # (the general decode builds a dict per frame): id -> (length, unpack, apply).
        self._feedback: dict[int, tuple[int, Callable, Callable]] = {}
        self._feedback_names: dict[int, tuple[str, Axis]] = {}  # for what a bad one is
        for a in self.axes.values():
            for name, apply in (("TPDO1", a.view.on_tpdo1), ("TPDO2", a.view.on_tpdo2)):
                length, unpack = self.wire.unpacker(name, a.node)
                cob_id = self.wire.cob_id(name, a.node)
                self._feedback[cob_id] = (length, unpack, apply)
                self._feedback_names[cob_id] = (name, a)
        self._sync = self.wire.encode("SYNC")
        # The master's own heartbeat, which the drives watch (0x1016): NMT state operational.
        self._heartbeat = self.wire.heartbeat(cfg.bus.master_node_id, 0x05)
        self._heartbeat_ns = cfg.bus.master_heartbeat_ms * 1_000_000
        self._next_heartbeat_ns = 0
        self._channel = cfg.bus.channel
        self.malformed_frames = 0
        self.foreign_frames = 0
        self.send_errors = 0
        self.receive_errors = 0
        self._failing_cycles = 0
        self.on_cycle: Callable[[int], None] | None = None  # e.g. the systemd watchdog
        # Runs between sending and receiving: the embedded drive answers the SYNC here.
        self.after_send: Callable[[int], None] | None = None

    def cycle(self, now_ns: int) -> int:
        """One cycle; returns the nanoseconds spent in ``after_send`` (the embedded drive)."""
        ok = self._send(self._sync)
        for axis in self.axes.values():
            for msg in axis.frames():
                ok = self._send(msg) and ok
        if self.sdo.outgoing:  # SDO segments and aborts queued by the last cycle's replies
            for msg in self.sdo.outgoing:
                ok = self._send(msg) and ok
            self.sdo.outgoing.clear()
        if now_ns >= self._next_heartbeat_ns:
            self._next_heartbeat_ns = now_ns + self._heartbeat_ns
            ok = self._send(self._heartbeat) and ok
        self._failing_cycles = 0 if ok else self._failing_cycles + 1
        peer_ns = 0
        if self.after_send is not None:
            t0 = time.perf_counter_ns()
            self.after_send(now_ns)
            peer_ns = time.perf_counter_ns() - t0
        self._drain(now_ns)
        self.sdo.poll(now_ns)
        while not self.commands.empty():
            command = self.commands.get_nowait()
            try:
                command()
            except Exception:  # commands refuse themselves; this is the last line
                log.exception("a command failed in the cycle")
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
        and arrive together. Checked here (soft limits, enabled), planned in the cycle from
        each axis's commanded state."""
        members = []
        for name, target in targets.items():
            axis = self.axes.get(name)
            if axis is None:
                raise InputError(f"no axis named {name!r} (configured: {', '.join(self.axes)})")
            axis.check_target(target)
            axis.check_can_move()
            members.append(axis)
        group = MoveGroup(new_command_seq(), {a.name: a.fault_count for a in members})

        def plan() -> list:
            return plan_sync([a.cmd for a in members], [targets[a.name] for a in members],
                             [limits[a.name] for a in members], sync)  # fmt: skip

        plan()  # refused here, at once, if it cannot be planned

        def apply() -> None:
            try:
                busy = [a.name for a in members if not a.can_start()]
                if busy:
                    why = f"axis {busy[0]} is {self.axes[busy[0]].state.value}"
                    for a in members:  # all or none: a coordinated move never starts in part
                        a.refuse(group.seq, why)
                    return
                trajs = plan()
            except Exception as err:
                log.exception("coordinated move %d failed", group.seq)
                for a in members:
                    a.refuse(group.seq, f"{type(err).__name__}: {err}")
                return
            for a, traj in zip(members, trajs, strict=True):
                a.start_trajectory(traj, group.seq)
            self.groups.append(group)

        self.commands.put(apply)
        return group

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
        """The last resort when the loop cannot run (it died, or would not confirm): tell
        every drive that may have torque to quick-stop, and any other whose last word enabled
        it to shut down, straight on the bus."""
        for axis in self.axes.values():
            if axis.powered:
                word = Command.QUICK_STOP
            elif axis.sent_controlword == Command.ENABLE_OPERATION:
                word = Command.SHUTDOWN
            else:
                continue
            log.warning("axis %s: controlword 0x%02X sent directly", axis.name, word)
            axis.controlword = int(word)
            if self._send(self.wire.encode("RPDO2", axis.node, Controlword=int(word))):
                axis.sent_controlword = int(word)

    def _send(self, msg: can.Message) -> bool:
        for _ in range(1 + SEND_RETRIES):
            try:
                self.bus.send(msg, timeout=0)
            except can.CanError as err:
                self.send_errors += 1
                if self.send_errors == 1 or self.send_errors % 1000 == 0:
                    log.warning("CAN send failed (%d so far): %s", self.send_errors, err)
                continue
            if self.trace is not None:  # as sent: Tx, on our channel, at the real time
                msg.timestamp = time.time()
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
                trace.on_message_received(msg)
            fast = feedback.get(msg.arbitration_id)
            if fast is not None and is_data_frame(msg, fast[0]):
                fast[2](*fast[1](msg.data), now_ns)
                continue
            try:
                decoded = self.wire.decode(msg)
            except MalformedFrame:
                self.malformed_frames += 1
                if fast is not None:  # feedback of the wrong shape: say what it means
                    name, owner = self._feedback_names[msg.arbitration_id]
                    owner.view.bad_feedback = (
                        f"{name} from node {owner.node} is {len(msg.data)} bytes, the DBC maps "
                        f"{fast[0]}: the drive's PDO mapping differs"
                    )
                continue
            if decoded is None:
                self.foreign_frames += 1
                continue
            name, node, sig = decoded
            if name == "SDO_Response":
                self.sdo.on_response(node, sig)
                continue
            axis = self._by_node.get(node)
            if axis is not None:
                axis.view.on_frame(name, sig, now_ns)
