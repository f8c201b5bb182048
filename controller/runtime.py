"""One control cycle for all axes on one bus: send, receive, supervise, plan the next setpoint.

Order within a cycle (DESIGN.md "The cycle"): SYNC and the setpoints computed in the previous
cycle go out first, so the send instant is tight; then received frames are applied; then
each axis supervises and evaluates its trajectory for the next cycle.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import can

from controller.axis import Axis, AxisState, Fault
from controller.config import Config
from controller.drive.sdo import SdoClient
from controller.drive.wire import MalformedFrame, Wire

log = logging.getLogger(__name__)

SEND_RETRIES = 1  # per frame, within the cycle
SEND_FAIL_CYCLES = 3  # consecutive failing cycles before the bus is declared lost


class Runtime:
    def __init__(self, cfg: Config, bus: can.BusABC, trace: can.Listener | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.trace = trace
        self.wire = Wire([a.node_id for a in cfg.axes])
        self.sdo = SdoClient(self.wire)
        self.axes = {a.name: Axis(a, cfg.loop, self.wire, self.sdo) for a in cfg.axes}
        self._by_node = {a.node: a for a in self.axes.values()}
        self._sync = self.wire.encode("SYNC")
        self.malformed_frames = 0
        self.foreign_frames = 0
        self.send_errors = 0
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
        self._failing_cycles = 0 if ok else self._failing_cycles + 1
        peer_ns = 0
        if self.after_send is not None:
            t0 = time.perf_counter_ns()
            self.after_send(now_ns)
            peer_ns = time.perf_counter_ns() - t0
        self._drain(now_ns)
        self.sdo.poll(now_ns)
        for axis in self.axes.values():
            axis.update(now_ns)
        if self._failing_cycles >= SEND_FAIL_CYCLES:
            for axis in self.axes.values():
                if axis.state != AxisState.FAULT:
                    axis.fault(Fault("bus", f"CAN send failing for {self._failing_cycles} "
                                      "cycles", communication=True))  # fmt: skip
        if self.on_cycle is not None:
            self.on_cycle(now_ns)
        return peer_ns

    def _send(self, msg: can.Message) -> bool:
        for _ in range(1 + SEND_RETRIES):
            try:
                self.bus.send(msg, timeout=0)
            except can.CanError as err:
                self.send_errors += 1
                log.debug("send failed: %s", err)
                continue
            if self.trace is not None:
                msg.timestamp = time.time()
                self.trace.on_message_received(msg)
            return True
        return False

    def _drain(self, now_ns: int) -> None:
        while True:
            try:
                msg = self.bus.recv(0.0)
            except can.CanError as err:
                log.debug("receive failed: %s", err)
                return
            if msg is None:
                return
            if self.trace is not None:
                self.trace.on_message_received(msg)
            try:
                decoded = self.wire.decode(msg)
            except MalformedFrame:
                self.malformed_frames += 1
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
