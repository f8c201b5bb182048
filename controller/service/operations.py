"""What each request does: the one implementation of every command's wait, outcome, settle,
roll-up and report, for motiond (over the pipe to its loop process) and for direct mode (over
the in-process link, ``controller.direct``) alike.

Commands go to the loop (which applies them inside the cycle); status and waiting are served
from its snapshots, so any number of clients may ask and wait at once without costing the
loop anything. What became of a command is ``command.outcome`` of a snapshot; its report is
the loop's (``report``), taken once it is decided.
"""

from __future__ import annotations

import asyncio
import itertools
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from controller import program as program_mod
from controller.command import Command, Snapshot, fault_error, fault_of, outcome
from controller.config import Config
from controller.errors import CommunicationError, DriveFault, InputError, MotionError
from controller.ledger import command_outcome
from controller.machine import homing_groups
from controller.service.api import Request
from controller.trajectory import LIMIT_NAMES

STATE_TIMEOUT_S = 10.0  # enable / reset / disable must be confirmed within this
STOP_TIMEOUT_S = 30.0  # a controlled stop from full speed takes far less
MAX_WAIT_S = 3600.0
KEPT_COMMANDS = 1024  # remembered for `wait`
SCAN_TIMEOUT_S = 30.0


_program_ids = itertools.count(1)


@dataclass
class ProgramRun:
    """A program under way: where it is, what became of its steps."""

    number: int
    program: program_mod.Program
    repeat: int
    repetition: int = 0
    step: int = 0
    outcome: str | None = None  # once ended: done, or the outcome of the step it ended in
    error: str | None = None
    reports: list[dict] = field(default_factory=list)
    running: Command | None = None
    task: Any = None
    planned_s: list[float | None] = field(default_factory=list)  # per run (program.predict)
    run_index: int = 0  # the run of steps under way
    run_started_s: float = 0.0

    def public(self, now_s: float, override: float) -> dict:
        return {**self.brief(now_s, override), "reports": self.reports}

    def brief(self, now_s: float, override: float) -> dict:
        """Where it is, for status: step, repetition, and the time left."""
        left_s = self.time_left_s(now_s, override)
        return {"program": self.number, "done": self.outcome is not None,
                "outcome": self.outcome, "error": self.error, "step": self.step,
                "of": len(self.program.steps), "repetition": self.repetition,
                "repeat": self.repeat, "time_left_s": left_s}  # fmt: skip

    def time_left_s(self, now_s: float, override: float) -> float | None:
        """As planned at 100 %, over the override (None while paused, or once done); a
        homing's time is the drive's own and not counted."""
        if self.outcome is not None or override == 0.0:
            return None
        known = [p or 0.0 for p in self.planned_s]
        this = max(0.0, known[self.run_index] - (now_s - self.run_started_s)) if known else 0.0
        rest = sum(known[self.run_index + 1 :]) + sum(known) * (self.repeat - self.repetition)
        return round((this + rest) / override, 3)


class Link(Protocol):
    """The way to a control loop: motiond's pipe (``link.LoopLink``) or this process's
    (``direct.LocalLink``)."""

    cfg: Config

    @property
    def snapshot(self) -> Snapshot | None: ...

    def check(self) -> None: ...

    def alive(self) -> bool: ...

    def now_s(self) -> float: ...

    async def call(self, name: str, timeout_s: float = ..., **kwargs: Any) -> Any: ...

    async def next_snapshot(self) -> Snapshot: ...


class Operations:
    def __init__(self, link: Link) -> None:
        self.link = link
        self.commands: OrderedDict[int, Command] = OrderedDict()
        self.programs: OrderedDict[int, ProgramRun] = OrderedDict()

    async def run(self, req: Request) -> Any:
        return await getattr(self, f"op_{req.op}")(req)

    # -- helpers ---------------------------------------------------------------------------------

    def _snapshot(self) -> Snapshot:
        self.link.check()
        snap = self.link.snapshot
        assert snap is not None
        return snap

    def _axis_name(self, name: str | None) -> str:
        axes = self._snapshot().axes
        if name is None:
            return next(iter(axes))
        if name not in axes:
            raise InputError(f"no axis named {name!r} (configured: {', '.join(axes)})")
        return name

    def _names(self, req: Request) -> list[str]:
        if req.get("axis") is not None:
            return [self._axis_name(req.get("axis"))]
        return list(self._snapshot().axes)

    def _remember(self, cmd: Command) -> dict:
        self.commands[cmd.seq] = cmd
        while len(self.commands) > KEPT_COMMANDS:
            self.commands.popitem(last=False)
        return cmd.public()

    async def _until(self, done: Callable[[Snapshot], bool], timeout_s: float) -> bool:
        """Wait (snapshot by snapshot) until ``done(snapshot)``; False on timeout (the loop's
        time: on simulated time, the simulated one)."""
        end = self.link.now_s() + timeout_s
        while not done(self._snapshot()):
            if self.link.now_s() >= end:
                return False
            await self.link.next_snapshot()
        return True

    async def _fresh(self) -> None:
        """Let a snapshot taken after the last call arrive (it shows what the call did)."""
        await self.link.next_snapshot()
        await self.link.next_snapshot()

    # -- motion ----------------------------------------------------------------------------------

    async def op_move(self, req: Request) -> dict:
        """A move; ``dry_run``: checked and planned only (nothing queued)."""
        targets = req.get("targets")
        limits = {n: req.get(n) for n in LIMIT_NAMES}
        fields = {"relative": req.get("relative", False), "limits": limits}
        if req.get("dry_run"):
            fields["dry_run"] = True
        if targets is not None and len(targets) > 1:
            names = [self._axis_name(n) for n in targets]
            result = await self.link.call("move_sync",
                                          targets=dict(zip(names, targets.values(), strict=True)),
                                          sync=req.get("sync", "phase"), **fields)  # fmt: skip
        else:
            if targets is not None:
                ((axis, target),) = targets.items()
            else:
                axis, target = req.get("axis"), req.get("target")
            result = await self.link.call("move", axis=self._axis_name(axis), target=target,
                                          **fields)  # fmt: skip
        return result if isinstance(result, dict) else self._remember(result)

    async def op_jog(self, req: Request) -> dict:
        """A jog; ``for_s``: the axis itself stops it after that long (loop time)."""
        fields: dict[str, Any] = {"limits": {n: req.get(n) for n in LIMIT_NAMES}}
        if req.get("dry_run"):
            fields["dry_run"] = True
        result = await self.link.call("jog", axis=self._axis_name(req.get("axis")),
                                      velocity=req.get("velocity"), for_s=req.get("for_s"),
                                      **fields)  # fmt: skip
        return result if isinstance(result, dict) else self._remember(result)

    async def end_jog(self, seq: int) -> None:
        """The client that started jog ``seq`` hung up: stop the jog under control, if it
        is still what its axis does (a jog ends with its owner; a move does not)."""
        cmd = self.commands.get(seq)
        if cmd is None or not self.link.alive():
            return
        (name,) = cmd.axes
        progress = self._snapshot().axes[name].progress
        if command_outcome(seq, cmd.faults_before[name], progress) is not None:
            return
        await self.link.call("stop", axis=name, only=seq)

    async def op_home(self, req: Request) -> dict:
        """Home the axes (all by default) in homing.sequence order, each group together;
        stops at the first group that does not end "done"."""
        return await self._home(self._names(req), req.get("method"))

    async def _home(self, names: list[str], method: int | None) -> dict:
        cfg = self.link.cfg
        reports = []
        for group in homing_groups([cfg.axis(n) for n in names]):
            cmds: list[Command] = await self.link.call("home", axes=group,
                                                       method=method)  # fmt: skip
            for cmd in cmds:
                self._remember(cmd)
            for cmd in cmds:
                limit = cfg.axis(cmd.axes[0]).homing.timeout_s + STOP_TIMEOUT_S
                result = await self._decided(cmd, limit)
                reports.append(await self.link.call("home_report", cmd=cmd, outcome=result))
            if any(r["outcome"] != "done" for r in reports):
                break
        outcomes = [r["outcome"] for r in reports]
        first_bad = next((o for o in outcomes if o != "done"), None)
        return {"outcome": first_bad or "done", "axes": reports}

    async def _decided(self, cmd: Command, timeout_s: float) -> str:
        """``cmd``'s outcome once decided, or "timeout"."""
        if not await self._until(lambda s: outcome(cmd, s) is not None, timeout_s):
            return "timeout"
        result = outcome(cmd, self._snapshot())
        assert result is not None
        return result

    async def op_stop(self, req: Request, quick: bool | None = None) -> dict:
        quick = req.get("quick", False) if quick is None else quick
        axis = req.get("axis")
        cmds = await self.link.call("stop", axis=None if axis is None else self._axis_name(axis),
                                    quick=quick)  # fmt: skip
        return {"stops": [self._remember(c) for c in cmds]}

    async def op_quickstop(self, req: Request) -> dict:
        return await self.op_stop(req, quick=True)

    async def op_wait(self, req: Request) -> dict:
        """Wait for command ``seq`` (or program ``program``; or, without either, for the axes
        to stand still): its outcome, and once decided its report."""
        timeout_s = min(req.get("timeout_s", MAX_WAIT_S), MAX_WAIT_S)
        if req.get("program") is not None:
            return await self._wait_program(req.get("program"), timeout_s)
        seq = req.get("seq")
        if seq is None:
            names = self._names(req)
            done = await self._until(lambda s: not any(s.axes[n].moving for n in names),
                                     timeout_s)  # fmt: skip
            return {"done": done, "status": self._snapshot().status}
        cmd = self.commands.get(seq)
        if cmd is None:
            raise InputError(f"no command {seq} to wait for (unknown or too old)")
        decided = await self._until(lambda s: outcome(cmd, s) is not None, timeout_s)
        snap = self._snapshot()
        result: dict[str, Any] = {"done": decided, "outcome": outcome(cmd, snap)}
        if cmd.coordinated:
            result["axes"] = [snap.axis_status(n) for n in cmd.axes]
        else:
            result["axis"] = snap.axis_status(cmd.axes[0])
        if not decided:
            return result
        result["report"] = await self.link.call("report", cmd=cmd)
        result["report"]["outcome"] = result["outcome"]
        if result["outcome"] == "fault":
            fault = fault_of(cmd, self._snapshot())
            if fault is not None:
                result["fault"] = fault
        return result

    # -- power -----------------------------------------------------------------------------------

    async def op_enable(self, req: Request) -> dict:
        names = self._names(req)
        await self.link.call("enable", axis=req.get("axis") and names[0])
        await self._settle(names, "enable")
        return self._snapshot().status

    async def op_disable(self, req: Request) -> dict:
        names = self._names(req)
        # A moving axis is stopped under control first, never dropped; then switched off
        # until its statusword confirms it.
        await self.link.call("disable", axis=req.get("axis") and names[0])
        await self._fresh()
        await self._until(lambda s: all(s.axes[n].axis_state in ("DISABLED", "FAULT")
                                        and not s.axes[n].powered
                                        for n in names), STOP_TIMEOUT_S)  # fmt: skip
        return self._snapshot().status

    async def op_reset(self, req: Request) -> dict:
        """Clear faults and enable again (``enable`` false: leave the drives switched off);
        answered once every reset has ended (a reset the drive's silence refuses, at once or
        when its turn comes, changes nothing)."""
        names = self._names(req)
        cmds = await self.link.call("reset", axis=req.get("axis") and names[0],
                                    enable=req.get("enable", True))  # fmt: skip
        for cmd in cmds:
            self._remember(cmd)
        for cmd in cmds:
            result = await self._decided(cmd, STATE_TIMEOUT_S + STOP_TIMEOUT_S)
            name = cmd.axes[0]
            axis = self._snapshot().axes[name]
            if result == "refused":
                raise CommunicationError(f"axis {name}: {axis.refused_why}")
            if result == "fault" and axis.fault is not None:
                raise fault_error(name, axis.fault, "reset")
            if result != "done":
                raise DriveFault(f"reset axis {name}: {result} (now {axis.axis_state})")
        return self._snapshot().status

    async def _settle(self, names: list[str], what: str) -> None:
        """Wait for the axes to come up (READY) after enable; raise why not."""
        await self._fresh()
        await self._until(lambda s: all(s.axes[n].axis_state != "STARTING" for n in names),
                          STATE_TIMEOUT_S)  # fmt: skip
        snap = self._snapshot()
        for n in names:
            a = snap.axes[n]
            if a.axis_state == "FAULT" and a.fault is not None:
                raise fault_error(n, a.fault, what)
            if a.axis_state not in ("READY", "MOVING"):
                raise DriveFault(f"{what} axis {n}: still {a.axis_state}")

    # -- status and rehearsal --------------------------------------------------------------------

    async def op_status(self, req: Request) -> dict:
        return self.status_of(self._snapshot())

    def status_of(self, snap: Snapshot) -> dict:
        """A snapshot's status, and the programs under way (``ProgramRun.brief``)."""
        now_s, override = self.link.now_s(), _override(snap)
        programs = [run.brief(now_s, override) for run in self.programs.values()
                    if run.outcome is None]  # fmt: skip
        return {**snap.status, "programs": programs}

    async def op_scan(self, req: Request) -> dict:
        """Every CANopen node on the bus, read-only (as `motion scan` without motiond)."""
        token = await self.link.call("scan_start")
        end = self.link.now_s() + SCAN_TIMEOUT_S
        while (nodes := await self.link.call("scan_result", token=token)) is None:
            if self.link.now_s() > end:
                raise CommunicationError(f"the scan did not end within {SCAN_TIMEOUT_S:g} s")
            await self.link.next_snapshot()
        return {"nodes": nodes}

    async def op_inject(self, req: Request) -> dict:
        return await self.link.call("inject", axis=self._axis_name(req.get("axis")),
                                    fault=req.get("fault"))  # fmt: skip

    # -- the feed override (feed.py) ---------------------------------------------------------

    async def op_override(self, req: Request) -> dict:
        """Set the feed override, 0..150 % (0 pauses); applied in the next cycle."""
        return await self._feed(await self.link.call("override", percent=req.get("percent")))

    async def op_pause(self, req: Request) -> dict:
        return await self._feed(await self.link.call("pause"))

    async def op_resume(self, req: Request) -> dict:
        return await self._feed(await self.link.call("resume"))

    async def _feed(self, given: dict) -> dict:
        """Once the loop has taken the change (the snapshots say so)."""
        await self._until(lambda s: s.status["feed"] == given, STOP_TIMEOUT_S)
        return given

    # -- programs ----------------------------------------------------------------------------

    async def op_run(self, req: Request) -> dict:
        """Run a motion program (``program.py``): parsed and planned whole from where the axes
        stand before anything moves (a refusal names the step), then run in the background,
        step by step; ``wait`` with its number follows it."""
        cfg = self.link.cfg
        prog = program_mod.parse(req.get("program"), cfg)
        repeat = req.get("repeat") or prog.repeat
        snap = self._snapshot()
        start = {a["name"]: a["commanded_position"] for a in snap.status["axes"]}
        planned = program_mod.predict(prog, cfg, start)
        run = ProgramRun(next(_program_ids), prog, repeat, planned_s=planned)
        run.task = asyncio.ensure_future(self._run_program(run))
        self.programs[run.number] = run
        while len(self.programs) > KEPT_COMMANDS:
            self.programs.popitem(last=False)
        return {"program": run.number, "steps": len(prog.steps), "repeat": repeat}

    async def _run_program(self, run: ProgramRun) -> None:
        try:
            for repetition in range(1, run.repeat + 1):
                run.repetition = repetition
                for index, steps in enumerate(program_mod.runs(run.program)):
                    run.step, run.run_index = steps[0].index, index
                    run.run_started_s = self.link.now_s()
                    outcome = await self._run_steps(run, steps)
                    if outcome != "done":
                        run.outcome = outcome
                        return
            run.outcome = "done"
        except MotionError as err:
            run.outcome, run.error = "refused", str(err)
        except asyncio.CancelledError:
            run.outcome = "cancelled"
            raise

    async def _run_steps(self, run: ProgramRun, steps: list) -> str:
        """One run of steps (see ``program.runs``): its outcome, its steps' reports kept."""
        first = steps[0]
        started = self.link.now_s()
        if first.kind == "dwell":
            await self._dwell(first.dwell_s)
            run.reports.append({"step": first.index, "kind": "dwell", "outcome": "done",
                                "ran_s": round(self.link.now_s() - started, 6)})  # fmt: skip
            return "done"
        if first.kind == "home":
            homed = await self._home(list(first.axes), first.method)
            run.reports.append({"step": first.index, "kind": "home", **homed})
            return str(homed["outcome"])
        if first.buffer == "aborting" and run.running is not None:
            await self._dwell(first.after_s)  # then it replaces what runs
        cmd = await self._give(first, steps)
        self._remember(cmd)
        run.running = cmd
        if len(steps) == 1 and program_mod.is_replaced_next(run.program, first):
            run.reports.append({"step": first.index, "kind": first.kind,
                                "outcome": "replaced by the next step"})  # fmt: skip
            return "done"  # the next step replaces it while it runs
        result = await self._decided(cmd, MAX_WAIT_S)
        report = await self.link.call("report", cmd=cmd)
        for step in steps:
            # (one command for the run: its report is where the last step's drive stopped;
            # the steps before it are passed on the way, not stopped at)
            run.reports.append({"step": step.index, "kind": step.kind, "outcome": result,
                                "blended": step is not first,
                                "passed_on_the_way": step is not steps[-1],
                                "report": report})  # fmt: skip
        run.running = None
        return result

    async def _give(self, step: Any, steps: list) -> Command:
        """The command of a run's first step (a chain of blended moves: one command)."""
        limits = dict(step.limits)
        if step.kind == "velocity":
            ((axis, v),) = step.targets.items()
            return await self.link.call("jog", axis=axis, velocity=v, for_s=step.for_s,
                                        limits=limits)  # fmt: skip
        if len(step.targets) > 1 and len(steps) > 1:
            return await self.link.call("move_path", steps=steps)
        if len(step.targets) > 1:
            return await self.link.call("move_sync", targets=dict(step.targets),
                                        relative=step.relative, limits=limits)  # fmt: skip
        ((axis, target),) = step.targets.items()
        if len(steps) > 1:
            return await self.link.call("move_chain", axis=axis, steps=steps)
        return await self.link.call("move", axis=axis, target=target, relative=step.relative,
                                    limits=limits)  # fmt: skip

    async def _dwell(self, seconds: float) -> None:
        """Wait ``seconds`` of loop time, not counting time paused (the feed override at 0)."""
        left, then = seconds, self.link.now_s()
        while left > 0.0:
            snap = await self.link.next_snapshot()
            now = self.link.now_s()
            if not snap.status["feed"]["paused"]:
                left -= now - then
            then = now

    async def _wait_program(self, number: int, timeout_s: float) -> dict:
        run = self.programs.get(number)
        if run is None:
            raise InputError(f"no program {number} to wait for (unknown or too old)")
        end = self.link.now_s() + timeout_s
        while run.outcome is None and self.link.now_s() < end:
            await self.link.next_snapshot()
        return run.public(self.link.now_s(), _override(self._snapshot()))


def _override(snap: Snapshot) -> float:
    """The feed override (a fraction) a snapshot shows."""
    return float(snap.status["feed"]["override_pct"]) / 100.0
