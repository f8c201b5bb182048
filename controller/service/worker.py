"""The control-loop process of motiond: the bus, the drives and the loop, away from the clients.

CPython runs one thread at a time per interpreter (the GIL). Were the socket server in the
loop's process, fifty clients asking for status would hold the interpreter for whole cycles
and the loop would miss its deadlines; so the service runs the loop here, in a process of its
own, and the server in the parent. They speak over a pipe:

 parent -> worker   ("call", id, name, kwargs)          a command (move, stop, ...)
 worker -> parent   ("reply", id, ok, result | [code, message])
                    ("snapshot", {...})                 every SNAPSHOT_S: status + progress
                    ("ready", None)                     the drives answered
                    ("fatal", [code, message])          the worker cannot go on

Status requests are served in the parent from the latest snapshot, so their cost never
reaches the loop. SIGINT/SIGTERM are the parent's to handle: it asks for an orderly
``shutdown``. Whatever ends the worker (shutdown, the parent gone, a failed pipe send, the
start-up timeout, an error), ``Machine`` stops the axes and switches the drives off.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

import can

from controller.axis import Axis
from controller.command import AxisSnapshot, Command, Snapshot, fault_record
from controller.config import Config
from controller.errors import CommunicationError, InputError, MotionError
from controller.loop import RT_PRIORITY, enable_realtime
from controller.machine import Machine
from controller.service.api import error_code_of
from controller.session import Session, merge_reports
from controller.trajectory import PlanningError
from sim.drive import FAULTS

log = logging.getLogger("motiond.loop")

SNAPSHOT_S = 0.01
# Snapshots are built right after a cycle, in the loop's slack (Loop.wait_for_slack), so this
# thread does not hold the interpreter when the loop wakes; without a running loop it goes on
# after this long. Commands are handled at once: they are rare, and a client waits for them.
SLACK_WAIT_S = 0.005
START_TIMEOUT_S = 15.0


class Worker:
    def __init__(self, session: Session, machine: Machine, conn: Connection | None = None) -> None:
        self.session = session
        self.machine = machine
        self.conn = conn
        self.running = True
        self._scans: dict[int, list[dict] | str | None] = {}  # `motion scan` under way

    # -- the pipe --------------------------------------------------------------------------------

    def serve(self) -> None:
        """Serve the pipe until shutdown, the parent's end, or a failure; the caller's
        ``with Machine`` then stops the axes and switches the drives off, whichever it was."""
        # Every thread that takes this interpreter's GIL must run at realtime priority too,
        # or a busy machine preempts it while it holds the GIL and the loop waits behind it
        # (priority inversion). This one's work is bounded: snapshots and commands.
        conn = self.conn
        assert conn is not None, "a worker without a pipe is called directly"
        if self.session.cfg.loop.realtime != "off":
            log.info("pipe thread: %s", enable_realtime("auto", RT_PRIORITY - 1))
        next_snapshot = 0.0
        ready = False
        start_end = time.monotonic() + START_TIMEOUT_S
        while self.running:
            if self.session.error is not None:
                self._send("fatal", ["communication", f"control loop died: {self.session.error}"])
                break
            if not ready:
                if self.session.ready():
                    ready = True
                    self._send("ready", None)
                elif time.monotonic() > start_end:
                    self._send("fatal", ["communication", "the drives did not come up within "
                                         f"{START_TIMEOUT_S:g} s"])  # fmt: skip
                    break
            now = time.monotonic()
            if now >= next_snapshot:
                next_snapshot = now + SNAPSHOT_S
                self.session.loop.wait_for_slack(SLACK_WAIT_S)
                self._send("snapshot", self.snapshot())
            try:
                if conn.poll(max(0.0, next_snapshot - time.monotonic())):
                    self._handle(conn.recv())
            except (EOFError, OSError):
                log.warning("the service went away: stopping the axes")
                break

    def _send(self, kind: str, payload: Any) -> None:
        assert self.conn is not None
        try:
            self.conn.send((kind, payload))
        except (OSError, ValueError) as err:
            log.warning("the service's pipe failed (%s): stopping the axes", err)
            self.running = False

    def _handle(self, msg: Any) -> None:
        kind, rid, name, kwargs = msg
        try:
            if kind != "call":
                raise InputError(f"unknown worker message {kind!r}")
            result = self.call(name, kwargs)
        except MotionError as err:
            self._send("reply", (rid, False, [error_code_of(err), str(err)]))
            return
        self._send("reply", (rid, True, result))

    def call(self, name: str, kwargs: dict[str, Any]) -> Any:
        """Do call ``name``; every failure is a MotionError whose class says its code (the
        pipe sends it on as a reply; the in-process link raises it as it is)."""
        handler = getattr(self, f"do_{name}", None)
        try:
            if handler is None:
                raise InputError(f"unknown worker call {name!r}")
            return handler(**kwargs)
        except MotionError:
            raise
        except (PlanningError, ValueError, KeyError) as err:
            raise InputError(str(err)) from err
        except Exception as err:  # reported to the client, logged, never fatal to the loop
            log.exception("worker call %s failed", name)
            raise MotionError(f"internal error: {type(err).__name__}: {err}") from err

    def snapshot(self) -> Snapshot:
        s = self.session
        axes = {}
        for a in s.runtime.axes.values():
            axes[a.name] = AxisSnapshot(a.name, a.state.value, a.feedback.state_name,
                                        a.powered, a.moving, a.progress(),
                                        fault_record(a.faults))  # fmt: skip
        stats = s.loop.stats
        return Snapshot(s.clock.now_ns(), stats.cycles, stats.missed, axes, s.status())

    # -- calls -----------------------------------------------------------------------------------

    def _axes(self, axis: str | None) -> list[Axis]:
        if axis is not None:
            return [self.session.axis(axis)]
        return list(self.session.runtime.axes.values())

    def _names(self, axis: str | None) -> list[str]:
        return [a.name for a in self._axes(axis)]

    def do_move(self, axis: str | None, target: float, relative: bool = False,
                limits: dict | None = None, dry_run: bool = False) -> Command | dict:  # fmt: skip
        """A move; ``dry_run``: only checked and planned (from where the axis is commanded,
        or stands), nothing queued: what direct mode asks before it enables anything."""
        name = self.session.axis(axis).name
        if dry_run:
            target_abs, _limits, planned = self.machine.check_move(name, target, limits, relative)
            return {"axis": name, "target": target_abs, "planned_duration_s": planned}
        return self.machine.move(name, target, limits, relative)

    def do_move_sync(self, targets: dict[str, float], relative: bool = False,
                     limits: dict | None = None, sync: str = "phase",
                     dry_run: bool = False) -> Command | dict:  # fmt: skip
        """A coordinated move of several axes (plan_sync): they start and arrive together."""
        if dry_run:
            checked = {n: self.machine.check_move(n, t, limits, relative)
                       for n, t in targets.items()}  # fmt: skip
            return {"axes": list(checked), "targets": {n: c[0] for n, c in checked.items()}}
        return self.machine.move_sync(targets, limits, relative, sync)

    def do_jog(self, axis: str | None, velocity: float, limits: dict | None = None,
               for_s: float | None = None, dry_run: bool = False) -> Command | dict:  # fmt: skip
        name = self.session.axis(axis).name
        if dry_run:
            self.machine.check_jog(name, velocity, limits)
            return {"axis": name}
        return self.machine.jog(name, velocity, limits, for_s)

    def do_move_chain(self, axis: str, steps: list) -> Command:
        """A program's moves that blend, as one command (``program.chain``)."""
        return self.machine.move_chain(self.session.axis(axis).name, steps)

    def do_move_path(self, steps: list) -> Command:
        """A program's coordinated steps with blended corners, as one command."""
        return self.machine.move_path(steps)

    def do_override(self, percent: float) -> dict:
        return self.machine.override(percent)

    def do_pause(self) -> dict:
        return self.machine.pause()

    def do_resume(self) -> dict:
        return self.machine.resume()

    def do_home(self, axes: list[str], method: int | None = None) -> list[Command]:
        """Start homing these axes together (the service orders the groups)."""
        return [self.machine.home(self.session.axis(n).name, method) for n in axes]

    def do_stop(self, axis: str | None, quick: bool = False,
                only: int | None = None) -> list[Command]:  # fmt: skip
        return self.machine.stop(self._names(axis), quick, only)

    def do_enable(self, axis: str | None) -> None:
        self.machine.enable(self._names(axis))

    def do_disable(self, axis: str | None) -> list[str]:
        """Stop under control where moving, then switch off (confirmed in the snapshots)."""
        return self.machine.disable(self._names(axis))

    def do_reset(self, axis: str | None, enable: bool = True) -> list[Command]:
        return self.machine.reset(self._names(axis), enable)

    def do_report(self, cmd: Command) -> dict:
        """The report of command ``cmd`` (`motion move --json`), its axes merged."""
        s = self.session
        reports = [s.report(s.axis(n), cmd.targets.get(n), cmd.planned_s, cmd.cycles0,
                            cmd.missed0, cmd.seq, cmd.given_ns) for n in cmd.axes]  # fmt: skip
        if not cmd.coordinated:
            return reports[0]
        merged = merge_reports(reports)
        merged["sync"] = cmd.sync
        return merged

    def do_scan_start(self) -> int:
        """Start `motion scan` on this bus (read-only SDO probes, on a second handle of it,
        from a thread: the pipe goes on answering meanwhile); its number for scan_result."""
        from controller.scan import configured_odrives, scan
        from controller.session import open_bus

        token = len(self._scans) + 1
        self._scans[token] = None

        def run() -> None:
            bus = open_bus(self.session.cfg)
            try:
                cfg = self.session.cfg
                found = scan(bus, exclude=frozenset({cfg.bus.master_node_id}),
                             odrives=configured_odrives(cfg))  # fmt: skip
                self._scans[token] = [n.as_dict() for n in found]
            except Exception as err:  # reported to the client as the scan's result
                log.exception("scan failed")
                self._scans[token] = f"{type(err).__name__}: {err}"
            finally:
                bus.shutdown()

        threading.Thread(target=run, name="scan", daemon=True).start()
        return token

    def do_scan_result(self, token: int) -> list[dict] | None:
        """The nodes scan ``token`` found, or None while it runs."""
        result = self._scans.get(token)
        if isinstance(result, str):
            raise CommunicationError(f"scan failed: {result}")
        return result

    def do_home_report(self, cmd: Command, outcome: str) -> dict:
        a = self.session.axis(cmd.axes[0])
        ended = a.ended(cmd.seq)
        end_ns = self.session.clock.now_ns() if ended is None else ended[2]
        return {"axis": a.name, "seq": cmd.seq, "method": cmd.method, "outcome": outcome,
                "homed": a.homed,
                "position": a.position, "offset": a.cfg.homing.offset, "unit": a.cfg.unit,
                "duration_s": round((end_ns - cmd.given_ns) / 1e9, 6),
                "faults": [f.as_dict() for f in a.faults],
                "fault": fault_record(a.faults) if outcome == "fault" else None,
                "refused_why": a.refused_why if outcome == "refused" else None}  # fmt: skip

    def do_inject(self, axis: str | None, fault: str) -> dict:
        sim = self.session.sim
        if sim is None:
            raise InputError("inject needs the embedded simulator (simulator.enabled = true); "
                             "a real drive cannot be told to fail")  # fmt: skip
        if fault not in FAULTS:
            raise InputError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        name = self.session.axis(axis).name
        # Applied in the cycle like every command: the drive changes between two cycles.
        self.session.runtime.commands.put(lambda: sim.inject(name, fault))
        return {"axis": name, "injected": fault}

    def do_shutdown(self) -> dict:
        """Stop what moves under control, switch every drive off (so none faults when the
        SYNCs stop); the worker exits after replying."""
        unconfirmed = None
        try:
            self.machine.shutdown()
        except CommunicationError as err:  # a silent drive: told to switch off, unconfirmed
            unconfirmed = str(err)
        self.running = False
        axes = self.session.runtime.axes.values()
        return {"axes": {a.name: {"state": a.state.value, "position": a.cmd.p} for a in axes},
                "unconfirmed": unconfirmed}  # fmt: skip


def worker_main(cfg: Config, conn: Connection, log_level: str = "INFO",
                trace_path: str | None = None) -> None:  # fmt: skip
    """Entry point of the loop process (started by the service with multiprocessing)."""
    # The parent turns SIGINT/SIGTERM into an orderly shutdown; a signal to the whole
    # process group (Ctrl-C, systemd) must not cut the loop short here.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")
    trace = None
    try:
        # Rotated at service.trace_max_bytes: a service's trace must not fill the disk.
        trace = (can.SizedRotatingLogger(trace_path, max_bytes=cfg.service.trace_max_bytes)
                 if trace_path else None)  # fmt: skip
        # Every way out of this block stops the axes and switches the drives off: the end
        # of serve() (shutdown, a lost pipe, a failed send, the start-up timeout) or an error.
        # The drives are identified (position read, nothing written) and enabled only when
        # asked (`motion enable`), unless service.enable_at_start.
        enable = cfg.service.enable_at_start
        with Session(cfg, owner="motiond", trace=trace, enable=enable) as session, \
                Machine(session) as machine:  # fmt: skip
            session.start()
            Worker(session, machine, conn).serve()
    except MotionError as err:
        _send_fatal(conn, error_code_of(err), str(err))
    except Exception as err:
        log.exception("control-loop process failed")
        _send_fatal(conn, "internal", f"{type(err).__name__}: {err}")
    finally:
        if trace is not None:
            trace.stop()
        conn.close()


def _send_fatal(conn: Connection, code: str, message: str) -> None:
    with contextlib.suppress(OSError, ValueError):  # the parent may be gone already
        conn.send(("fatal", [code, message]))
