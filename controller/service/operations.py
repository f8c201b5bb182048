"""What each service request does to the running controller (the socket is server.py's job).

Requests run in the service's event-loop thread; they only queue commands to the axes (which
apply them inside the control cycle) and read their state, so the loop is never blocked.
Waiting is asynchronous: any number of clients may wait at once.
"""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from controller.axis import Axis, AxisState
from controller.drive.cia402 import PowerState
from controller.errors import CommunicationError, DriveFault, InputError
from controller.service.api import ApiError, Request
from controller.session import Session
from controller.trajectory import plan_move
from sim.drive import FAULTS

POLL_S = 0.005  # how often waiters look at the axes
STATE_TIMEOUT_S = 10.0  # enable / reset / disable must be confirmed within this
STOP_TIMEOUT_S = 30.0
MAX_WAIT_S = 3600.0
KEPT_MOVES = 1024  # commands remembered for `wait`


@dataclass(frozen=True)
class Command:
    """A motion command given through the service, remembered so a client can wait for it."""

    axis: str
    seq: int
    kind: str  # move, jog, stop
    target: float | None
    planned_duration_s: float | None
    faults_before: int
    cycles0: int
    missed0: int
    given_s: float


class Operations:
    def __init__(self, session: Session) -> None:
        self.session = session
        self.commands: OrderedDict[int, Command] = OrderedDict()

    async def run(self, req: Request) -> Any:
        handler = getattr(self, f"op_{req.op}", None)
        if handler is None:  # subscribe is the server's (it streams)
            raise ApiError("unknown_op", f"op {req.op!r} is not handled here")
        return await handler(req)

    # -- helpers ---------------------------------------------------------------------------------

    def _axis(self, req: Request) -> Axis:
        return self.session.axis(req.get("axis"))

    def _axes(self, req: Request) -> list[Axis]:
        """The named axis, or every axis when the request names none."""
        if req.get("axis") is not None:
            return [self._axis(req)]
        return list(self.session.runtime.axes.values())

    def _remember(self, axis: Axis, seq: int, kind: str, target: float | None,
                  planned_s: float | None, faults_before: int) -> Command:  # fmt: skip
        stats = self.session.loop.stats
        cmd = Command(axis.name, seq, kind, target, planned_s, faults_before, stats.cycles,
                      stats.missed, time.monotonic())  # fmt: skip
        self.commands[seq] = cmd
        while len(self.commands) > KEPT_MOVES:
            self.commands.popitem(last=False)
        return cmd

    def _given(self, cmd: Command) -> dict:
        return {"axis": cmd.axis, "seq": cmd.seq, "kind": cmd.kind, "target": cmd.target,
                "planned_duration_s": cmd.planned_duration_s}  # fmt: skip

    @staticmethod
    async def _until(done, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() >= end:
                return False
            await asyncio.sleep(POLL_S)
        return True

    def _check_alive(self) -> None:
        if self.session.error is not None:
            raise CommunicationError(f"control loop died: {self.session.error}")

    # -- motion ----------------------------------------------------------------------------------

    async def op_move(self, req: Request) -> dict:
        targets = req.get("targets")
        if targets is not None:
            if len(targets) != 1:
                raise InputError("coordinated moves of several axes are not available yet; "
                                 "move one axis at a time")  # fmt: skip
            ((name, target),) = targets.items()
            axis = self.session.axis(name)
        else:
            axis, target = self._axis(req), req.get("target")
        limits = axis.cfg.capped_limits(**{n: req.get(n) for n in ("vmax", "amax", "dmax",
                                                                     "jmax")})  # fmt: skip
        if req.get("relative", False):
            target = axis.cmd.p + target
        axis.check_target(target)  # before anything is queued: a refused move changes nothing
        planned_s = plan_move(axis.cmd, target, limits).duration
        faults_before = axis.fault_count
        seq = axis.move(target, limits)
        return self._given(self._remember(axis, seq, "move", target, planned_s, faults_before))

    async def op_jog(self, req: Request) -> dict:
        axis = self._axis(req)
        limits = axis.cfg.capped_limits(**{n: req.get(n) for n in ("vmax", "amax", "dmax",
                                                                     "jmax")})  # fmt: skip
        faults_before = axis.fault_count
        seq = axis.jog(req.get("velocity"), limits)
        return self._given(self._remember(axis, seq, "jog", None, None, faults_before))

    async def op_stop(self, req: Request, quick: bool | None = None) -> dict:
        quick = req.get("quick", False) if quick is None else quick
        given = []
        for axis in self._axes(req):
            faults_before = axis.fault_count
            seq = axis.stop(quick=quick)
            given.append(self._given(self._remember(axis, seq, "stop", None, None,
                                                    faults_before)))  # fmt: skip
        return {"stops": given}

    async def op_quickstop(self, req: Request) -> dict:
        return await self.op_stop(req, quick=True)

    async def op_wait(self, req: Request) -> dict:
        """Wait for command ``seq`` (or, without it, for the axes to stand still)."""
        timeout_s = min(req.get("timeout_s", MAX_WAIT_S), MAX_WAIT_S)
        seq = req.get("seq")
        if seq is None:
            axes = self._axes(req)
            done = await self._until(lambda: not any(a.moving for a in axes), timeout_s)
            self._check_alive()
            return {"done": done, "status": self.session.status()}
        cmd = self.commands.get(seq)
        if cmd is None:
            raise InputError(f"no command {seq} to wait for (unknown or too old)")
        axis = self.session.axis(cmd.axis)
        done = await self._until(lambda: axis.outcome(cmd.seq, cmd.faults_before) is not None
                                 or self.session.error is not None, timeout_s)  # fmt: skip
        self._check_alive()
        outcome = axis.outcome(cmd.seq, cmd.faults_before)
        result: dict[str, Any] = {"done": done, "outcome": outcome, "axis": axis.status()}
        if done:
            # Let the drive settle on the last setpoint (as direct mode does) before reporting.
            await self._until(lambda: axis.view.following_error_counts == 0, 0.2)
            result["report"] = self.session.report(axis, cmd.target if cmd.target is not None
                                                   else axis.cmd.p,
                                                   cmd.planned_duration_s or 0.0, cmd.cycles0,
                                                   cmd.missed0)  # fmt: skip
            if outcome == "fault" and axis.faults:
                f = axis.faults[-1]
                result["fault"] = {**f.as_dict(), "communication": f.communication}
        return result

    # -- power -----------------------------------------------------------------------------------

    async def op_enable(self, req: Request) -> dict:
        axes = self._axes(req)
        for axis in axes:
            if axis.state == AxisState.FAULT:
                raise DriveFault(f"axis {axis.name} is in fault: {axis.faults[-1].message}; "
                                 "run `motion reset`")  # fmt: skip
            axis.enable()
        await self._settle(axes, "enable")
        return self.session.status()

    async def op_disable(self, req: Request) -> dict:
        axes = self._axes(req)
        moving = [a for a in axes if a.moving and a.state != AxisState.FAULT]
        for axis in moving:  # a moving axis is stopped under control first, never dropped
            axis.stop()
        await self._until(lambda: not any(a.moving for a in moving), STOP_TIMEOUT_S)
        for axis in axes:
            axis.disable()
        await self._until(lambda: all(a.view.state != PowerState.OPERATION_ENABLED
                                      for a in axes), STATE_TIMEOUT_S)  # fmt: skip
        self._check_alive()
        return self.session.status()

    async def op_reset(self, req: Request) -> dict:
        axes = self._axes(req)
        for axis in axes:
            axis.reset()
        await asyncio.sleep(3 * self.session.cfg.loop.period_ms / 1e3)  # the reset's cycle
        await self._settle(axes, "reset")
        return self.session.status()

    async def _settle(self, axes: list[Axis], what: str) -> None:
        """Wait for the axes to come up (READY) after enable/reset; raise why not."""
        await asyncio.sleep(2 * self.session.cfg.loop.period_ms / 1e3)
        await self._until(lambda: all(a.state != AxisState.STARTING for a in axes),
                          STATE_TIMEOUT_S)  # fmt: skip
        self._check_alive()
        for axis in axes:
            if axis.state == AxisState.FAULT:
                f = axis.faults[-1]
                err = CommunicationError if f.communication else DriveFault
                raise err(f"{what} axis {axis.name}: {f.message}")
            if axis.state not in (AxisState.READY, AxisState.MOVING):
                raise DriveFault(f"{what} axis {axis.name}: still {axis.state.value}")

    # -- status and rehearsal --------------------------------------------------------------------

    async def op_status(self, req: Request) -> dict:
        return self.session.status()

    async def op_inject(self, req: Request) -> dict:
        sim = self.session.sim
        if sim is None:
            raise InputError("inject needs the embedded simulator (simulator.enabled = true); "
                             "a real drive cannot be told to fail")  # fmt: skip
        fault = req.get("fault")
        if fault not in FAULTS:
            raise InputError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        axis = self._axis(req)
        sim.inject(axis.name, fault)
        return {"axis": axis.name, "injected": fault}
