"""Opens the bus (and the embedded simulator), builds the runtime and runs its loop.

Direct-mode CLI commands and the service use this; tests use it with a SimClock.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from types import TracebackType

import can

from controller import feed
from controller.axis import Axis, AxisState
from controller.busload import check_bus_load
from controller.buslock import BusLock
from controller.clock import Clock, MonotonicClock, SimClock
from controller.config import Config
from controller.errors import CommunicationError, InputError
from controller.loop import Loop
from controller.runtime import Runtime
from sim import state as sim_state
from sim.runner import SimRunner

log = logging.getLogger(__name__)


def open_bus(cfg: Config) -> can.BusABC:
    """The configured python-can bus: virtual, socketcan, pcan, ... by config alone."""
    kwargs: dict = {"interface": cfg.bus.interface, "channel": cfg.bus.channel}
    if cfg.bus.interface == "virtual":
        kwargs["receive_own_messages"] = False
    else:
        kwargs["bitrate"] = cfg.bus.bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as err:
        raise CommunicationError(
            f"cannot open CAN bus {cfg.bus.interface}:{cfg.bus.channel}: {err}{_hint(cfg, err)}"
        ) from err


def _hint(cfg: Config, err: Exception) -> str:
    """What to do about a bus that does not open, where the cause is a known one."""
    text = str(err)
    if cfg.bus.interface == "socketcan" and ("Errno 97" in text or "Address family" in text):
        return (
            "; this kernel has no SocketCAN (load it: modprobe can can_raw; a container "
            'or virtual machine may not have it at all: bus.interface = "virtual" runs '
            "on the embedded simulator)"
        )
    if cfg.bus.interface == "socketcan" and ("No such device" in text or "Errno 19" in text):
        return (
            f"; there is no interface {cfg.bus.channel!r} (ip link show; bring it up: "
            f"ip link set {cfg.bus.channel} up type can bitrate {cfg.bus.bitrate})"
        )
    return ""


class Session:
    """Bus + embedded simulator + runtime + loop, as one context manager."""

    def __init__(self, cfg: Config, clock: Clock | None = None,
                 trace: can.Listener | None = None, owner: str = "motion",
                 enable: bool = True) -> None:  # fmt: skip
        """``enable``: bring the drives up enabled; else each stops once its position is read
        (nothing written to it) until ``Axis.enable()``."""
        self.cfg = cfg
        self.clock = clock or MonotonicClock()
        self.sim_bus: can.BusABC | None = None
        self.sim: SimRunner | None = None
        self._keep_positions = False
        self._thread: threading.Thread | None = None
        self.bus_load = check_bus_load(cfg)  # a cycle that cannot fit on the wire: refused
        # Simulated time drives no real bus (tests): only real-time sessions take the lock.
        self.lock = None if isinstance(self.clock, SimClock) else BusLock(cfg, owner)
        try:
            self.bus = open_bus(cfg)
        except BaseException:
            self.close()
            raise
        try:
            if cfg.simulator.enabled:  # the config guarantees a virtual bus
                self.sim_bus = open_bus(cfg)
                # In real time the motors keep their positions between commands (a file);
                # simulated time (tests) always starts them fresh.
                self._keep_positions = not isinstance(self.clock, SimClock)
                positions = sim_state.load(cfg.bus.channel) if self._keep_positions else {}
                origins = sim_state.load_origins(cfg.bus.channel) if self._keep_positions else {}
                self.sim = SimRunner(self.sim_bus, cfg, positions, origins)
            self.runtime = Runtime(cfg, self.bus, trace, enable)
            if isinstance(self.clock, SimClock):  # a trace of simulated time shows its cycle
                sim_clock = self.clock
                start_s = time.time()
                self.runtime.trace_time = lambda: start_s + sim_clock.now_ns() / 1e9
                self.runtime.trace_receive_time = self.runtime.trace_time
            if self.sim is not None:
                if isinstance(self.clock, SimClock):
                    self.clock.peers.append(self.sim.poll)  # also ticks while nobody cycles
                else:
                    # The embedded drive answers from the loop's own thread, right after the
                    # SYNC went out: a thread of its own could be descheduled for whole
                    # cycles on a busy or virtualized machine, which no real drive would be.
                    self.runtime.after_send = self.sim.poll
            # Simulated time never needs (and tests must not get) realtime priority.
            realtime = "off" if isinstance(self.clock, SimClock) else cfg.loop.realtime
            self.loop = Loop(cfg.loop.period_ns, self.clock, self.runtime.cycle, realtime)
        except BaseException:
            self.close()
            raise
        self.error: BaseException | None = None

    def axis(self, name: str | None = None) -> Axis:
        if name is None:
            return next(iter(self.runtime.axes.values()))
        try:
            return self.runtime.axes[name]
        except KeyError:
            raise InputError(f"no axis named {name!r}") from None

    # -- running the loop ------------------------------------------------------------------------

    @property
    def simulated(self) -> bool:
        return isinstance(self.clock, SimClock)

    def start(self) -> None:
        """Run the loop in a thread (real time). On simulated time the loop runs in the
        caller's thread instead, inside ``wait_for``."""
        if self.simulated or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name="control-loop", daemon=True)
        self._thread.start()

    def running(self) -> bool:
        """Whether cycles run (or, on simulated time, can be run)."""
        if self.simulated:
            return self.error is None and not self.loop.stopping
        return self._thread is not None and self._thread.is_alive() and not self.loop.stopping

    def join(self, timeout_s: float = 2.0) -> None:
        """Wait for the loop thread to end (after ``loop.stop()``)."""
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    def wait_for(self, done, timeout_s: float) -> bool:
        """Until ``done()`` or ``timeout_s``: run the cycles here on simulated time, wait for
        the loop thread in real time. False on timeout."""
        if self.simulated:
            return self.run_until(done, timeout_s)
        return self.wait(done, timeout_s)

    def _run(self) -> None:
        try:
            self.loop.run()
        except BaseException as err:  # reported by the caller, never lost
            log.exception("control loop died")
            self.error = err

    def run_until(self, done, timeout_s: float) -> bool:
        """Run cycles in this thread until ``done()``; False on timeout (loop time)."""
        end = self.clock.now_ns() + round(timeout_s * 1e9)
        self.loop.run(until=lambda: done() or self.clock.now_ns() >= end)  # one cycle at least
        return bool(done())

    def wait(self, done, timeout_s: float, poll_s: float = 0.01) -> bool:
        """Wait in the caller's thread while the loop thread runs (real time)."""
        end = time.monotonic() + timeout_s
        while not done():
            if self.error is not None:
                raise CommunicationError(f"control loop died: {self.error}")
            if time.monotonic() > end:
                return False
            time.sleep(poll_s)
        return True

    def ready(self) -> bool:
        return all(a.state != AxisState.STARTING for a in self.runtime.axes.values())

    def status(self) -> dict:
        """Every axis and the loop, as `motion status --json` prints it (docs/architecture.md)."""
        stats = self.loop.stats
        return {
            "axes": [a.status() for a in self.runtime.axes.values()],
            "feed": feed.status(self.runtime.feed),
            "loop": {
                "period_ms": self.cfg.loop.period_ms,
                "cycles": stats.cycles,
                "missed_deadlines": stats.missed,
                "lateness_us": stats.lateness_us(),
                "recent_lateness_us": stats.recent_lateness_us(),  # the last ~4096 cycles
                "work_us": stats.work_us(),
                "realtime": self.loop.realtime_status,
                "receive_errors": self.runtime.receive_errors,
                "pid": os.getpid(),  # the control loop's process (motiond runs it apart)
            },
            "bus": {
                "interface": self.cfg.bus.interface,
                "channel": self.cfg.bus.channel,
                "malformed_frames": self.runtime.malformed_frames,
                "foreign_frames": self.runtime.foreign_frames,
                "send_errors": self.runtime.send_errors,
                "receive_errors": self.runtime.receive_errors,
            },
            "simulator": self.sim is not None,
        }

    def report(self, axis: Axis, target: float | None, planned_s: float | None,
               cycles0: int = 0, missed0: int = 0, seq: int = 0,
               given_ns: int | None = None) -> dict:  # fmt: skip
        """The report of command ``seq`` on ``axis`` (`motion move --json`): where it ended (from
        the command ledger: where the axis was commanded when it ended, not now), whether the drive
        reached ``target`` (its position within the position window when the move was done; None for
        a jog), how far off it is if not, how long it ran."""
        stats = self.loop.stats
        ended = axis.ended(seq) if seq else None
        final = axis.cmd.p if ended is None else ended[1]
        end_ns = self.clock.now_ns() if ended is None else ended[2]
        # The loop's figures while the command ran, not up to this report.
        cycles, missed = (None if ended is None else stats.at(end_ns)) or (
            stats.cycles,
            stats.missed,
        )
        half_count = 0.5 / axis.cfg.counts_per_unit
        arrival = axis.ledger.arrival(seq) if seq else None
        actual = axis.position if arrival is None or arrival[0] is None else arrival[0]
        planned_there = (ended is not None and ended[0] == "done" and target is not None
                         and abs(final - target) <= half_count)  # fmt: skip
        reached = planned_there and arrival is not None and arrival[1]
        off_by = None
        if target is not None and not reached and actual is not None:
            off_by = actual - target
        return {
            "axis": axis.name,
            "target": target,
            "final_position": final,
            "actual_position": actual,
            "reached": reached,
            "off_by": off_by,
            "position_window": axis.cfg.window,
            "ran_s": None if given_ns is None else round((end_ns - given_ns) / 1e9, 6),
            "planned_duration_s": planned_s,
            "cycles": cycles - cycles0,
            "missed_deadlines": missed - missed0,
            "lateness_us": stats.lateness_us(),
            "work_us": stats.work_us(),
            "embedded_drive_work_us": stats.peer_us(),
            "max_following_error": axis.max_following_error,
            "malformed_frames": self.runtime.malformed_frames,
            "faults": [f.as_dict() for f in axis.faults],
            "realtime": self.loop.realtime_status,
        }

    def close(self) -> None:
        """Stop the loop and release the bus; safe to call twice."""
        if getattr(self, "loop", None) is not None and self._thread is not None:
            self.loop.stop()
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.sim is not None:
            self.sim.stop()
            if self._keep_positions:
                sim_state.save(self.cfg.bus.channel, self.sim.positions(), self.sim.origins())
            self.sim = None
        for bus in (self.sim_bus, getattr(self, "bus", None)):
            if bus is not None:
                with contextlib.suppress(can.CanError):
                    bus.shutdown()
        self.sim_bus = None
        if self.lock is not None:
            self.lock.release()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()


def merge_reports(reports: list[dict]) -> dict:
    """One report for a coordinated move: per-axis values become maps by axis name; what the
    loop measured is the same for all."""
    per_axis = ("target", "final_position", "actual_position", "max_following_error", "reached",
                "off_by")  # fmt: skip
    merged = dict(reports[0])
    merged.pop("axis", None)
    merged["axes"] = [r["axis"] for r in reports]
    for key in per_axis:
        merged[key] = {r["axis"]: r[key] for r in reports}
    merged["reached_axes"] = merged["reached"]  # "reached" itself: all of them (the caller)
    merged["reached"] = all(r["reached"] for r in reports)
    merged["faults"] = [{**f, "axis": r["axis"]} for r in reports for f in r["faults"]]
    return merged
