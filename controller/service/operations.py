"""What each service request does, in the server's process, through the link to the loop.

Commands go to the control-loop process (which applies them inside the cycle); status and
waiting are served from its snapshots, so any number of clients may ask and wait at once
without costing the loop anything.
"""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from controller.axis import command_outcome, group_outcome
from controller.errors import CommunicationError, DriveFault, InputError
from controller.machine import homing_groups
from controller.service.api import Request
from controller.service.link import LoopLink
from controller.session import merge_reports

STATE_TIMEOUT_S = 10.0  # enable / reset / disable must be confirmed within this
STOP_TIMEOUT_S = 30.0
MAX_WAIT_S = 3600.0
KEPT_COMMANDS = 1024  # remembered for `wait`
LIMITS = ("vmax", "amax", "dmax", "jmax")


class Operations:
    def __init__(self, link: LoopLink) -> None:
        self.link = link
        self.commands: OrderedDict[int, dict] = OrderedDict()

    async def run(self, req: Request) -> Any:
        return await getattr(self, f"op_{req.op}")(req)

    # -- helpers ---------------------------------------------------------------------------------

    def _snapshot(self) -> dict:
        self.link.check()
        assert self.link.snapshot is not None
        return self.link.snapshot

    def _axis_name(self, name: str | None) -> str:
        axes = self._snapshot()["status"]["axes"]
        if name is None:
            return axes[0]["name"]
        if not any(a["name"] == name for a in axes):
            known = ", ".join(a["name"] for a in axes)
            raise InputError(f"no axis named {name!r} (configured: {known})")
        return name

    def _names(self, req: Request) -> list[str]:
        if req.get("axis") is not None:
            return [self._axis_name(req.get("axis"))]
        return [a["name"] for a in self._snapshot()["status"]["axes"]]

    def _remember(self, given: dict) -> dict:
        self.commands[given["seq"]] = given
        while len(self.commands) > KEPT_COMMANDS:
            self.commands.popitem(last=False)
        keys = ("axis", "axes", "seq", "kind", "target", "targets", "planned_duration_s", "sync")
        return {k: given[k] for k in keys if k in given}

    async def _until(self, done: Callable[[dict], bool], timeout_s: float) -> bool:
        """Wait (snapshot by snapshot) until ``done(snapshot)``; False on timeout."""
        end = time.monotonic() + timeout_s
        while not done(self._snapshot()):
            if time.monotonic() >= end:
                return False
            await asyncio.wait_for(self.link.next_snapshot(), max(0.001, end - time.monotonic())
                                   + 1.0)  # fmt: skip
        return True

    async def _fresh(self) -> None:
        """Let a snapshot taken after the last call arrive (it shows what the call did)."""
        await self.link.next_snapshot()
        await self.link.next_snapshot()

    # -- motion ----------------------------------------------------------------------------------

    async def op_move(self, req: Request) -> dict:
        targets = req.get("targets")
        limits = {n: req.get(n) for n in LIMITS}
        if targets is not None and len(targets) > 1:
            names = [self._axis_name(n) for n in targets]
            given = await self.link.call("move_sync", targets=dict(zip(names, targets.values(),
                                                                        strict=True)),
                                         relative=req.get("relative", False),
                                         limits=limits, sync=req.get("sync", "phase"))  # fmt: skip
            return self._remember(given)
        if targets is not None:
            ((axis, target),) = targets.items()
        else:
            axis, target = req.get("axis"), req.get("target")
        given = await self.link.call("move", axis=self._axis_name(axis), target=target,
                                     relative=req.get("relative", False),
                                     limits=limits)  # fmt: skip
        return self._remember(given)

    async def op_jog(self, req: Request) -> dict:
        """A jog; ``for_s``: the axis itself stops it after that long (loop time)."""
        given = await self.link.call("jog", axis=self._axis_name(req.get("axis")),
                                     velocity=req.get("velocity"), for_s=req.get("for_s"),
                                     limits={n: req.get(n) for n in LIMITS})  # fmt: skip
        return self._remember(given)

    async def end_jog(self, seq: int) -> None:
        """The client that started jog ``seq`` hung up: stop the jog under control, if it
        is still what its axis does (a jog ends with its owner; a move does not)."""
        given = self.commands.get(seq)
        if given is None or not self.link.alive():
            return
        progress = self._snapshot()["axes"].get(given["axis"])
        if progress is None or command_outcome(given["seq"], given["faults_before"],
                                               progress) is not None:  # fmt: skip
            return
        await self.link.call("stop", axis=given["axis"], only=given["seq"])

    async def op_home(self, req: Request) -> dict:
        """Home the axes (all by default) in homing.sequence order, each group together;
        stops at the first group that does not end "done"."""
        names = self._names(req)
        cfg = self.link.cfg
        reports = []
        for group in homing_groups([cfg.axis(n) for n in names]):
            given = await self.link.call("home", axes=group, method=req.get("method"))
            for g in given:
                self._remember(g)
            for g in given:
                limit = cfg.axis(g["axis"]).homing.timeout_s + STOP_TIMEOUT_S
                outcome = await self._wait_one(g, limit)
                reports.append(await self.link.call("home_report", given=g, outcome=outcome))
            if any(r["outcome"] != "done" for r in reports):
                break
        outcomes = [r["outcome"] for r in reports]
        return {"outcome": group_outcome(outcomes) or "timeout", "axes": reports}

    async def _wait_one(self, given: dict, timeout_s: float) -> str:
        """The outcome of one single-axis command, once decided and the axis stands."""
        seq, name, before = given["seq"], given["axis"], given["faults_before"]

        def decided(s: dict) -> bool:
            outcome = command_outcome(seq, before, s["axes"][name])
            return outcome is not None and not s["axes"][name]["moving"]

        if not await self._until(decided, timeout_s):
            return "timeout"
        outcome = command_outcome(seq, before, self._snapshot()["axes"][name])
        assert outcome is not None
        return outcome

    async def op_stop(self, req: Request, quick: bool | None = None) -> dict:
        quick = req.get("quick", False) if quick is None else quick
        axis = req.get("axis")
        given = await self.link.call("stop", axis=None if axis is None else self._axis_name(axis),
                                     quick=quick)  # fmt: skip
        return {"stops": [self._remember(g) for g in given]}

    async def op_quickstop(self, req: Request) -> dict:
        return await self.op_stop(req, quick=True)

    async def op_wait(self, req: Request) -> dict:
        """Wait for command ``seq`` (or, without it, for the axes to stand still)."""
        timeout_s = min(req.get("timeout_s", MAX_WAIT_S), MAX_WAIT_S)
        seq = req.get("seq")
        if seq is None:
            names = self._names(req)
            done = await self._until(lambda s: not any(s["axes"][n]["moving"] for n in names),
                                     timeout_s)  # fmt: skip
            return {"done": done, "status": self._snapshot()["status"]}
        cmd = self.commands.get(seq)
        if cmd is None:
            raise InputError(f"no command {seq} to wait for (unknown or too old)")
        return await self._wait_command(cmd, timeout_s)

    async def _wait_command(self, cmd: dict, timeout_s: float) -> dict:
        """Wait for one command: a single-axis one, or a coordinated move of several axes."""
        seq, single = cmd["seq"], "axes" not in cmd
        names = [cmd["axis"]] if single else cmd["axes"]
        faults_before = {names[0]: cmd["faults_before"]} if single else cmd["faults_before"]
        targets = {names[0]: cmd["target"]} if single else cmd["targets"]

        def outcomes(s: dict) -> dict[str, str | None]:
            return {n: command_outcome(seq, faults_before[n], s["axes"][n]) for n in names}

        def decided(s: dict) -> bool:
            outcome = group_outcome(list(outcomes(s).values()))
            # After a fault, every axis is still stopping under control: wait until they stand.
            return outcome is not None and (
                outcome != "fault" or not any(s["axes"][n]["moving"] for n in names)
            )

        done = await self._until(decided, timeout_s)
        snap = self._snapshot()
        outcome = group_outcome(list(outcomes(snap).values()))
        result: dict[str, Any] = {"done": done, "outcome": outcome}
        if single:
            result["axis"] = _axis_status(snap, names[0])
        else:
            result["axes"] = [_axis_status(snap, n) for n in names]
        if not done:
            return result
        reports = [await self.link.call("report", axis=n, target=targets[n],
                                        planned_s=cmd["planned_duration_s"],
                                        cycles0=cmd["cycles0"], missed0=cmd["missed0"],
                                        seq=seq, given_ns=cmd.get("given_ns"))
                   for n in names]  # fmt: skip
        result["report"] = reports[0] if single else merge_reports(reports)
        result["report"]["outcome"] = outcome
        if not single:
            result["report"]["reached"] = all(r["reached"] for r in reports)
            result["report"]["sync"] = cmd.get("sync")
        if outcome == "fault":
            snap = self._snapshot()
            faulted = [{**snap["axes"][n]["fault"], "axis": n} for n, o in outcomes(snap).items()
                       if o == "fault" and snap["axes"][n]["fault"] is not None]  # fmt: skip
            if faulted:
                result["fault"] = faulted[0]
        return result

    # -- power -----------------------------------------------------------------------------------

    async def op_enable(self, req: Request) -> dict:
        names = self._names(req)
        await self.link.call("enable", axis=req.get("axis") and names[0])
        await self._settle(names, "enable")
        return self._snapshot()["status"]

    async def op_disable(self, req: Request) -> dict:
        names = self._names(req)
        axis = req.get("axis") and names[0]
        # A moving axis is stopped under control first, never dropped; then switched off
        # until its statusword confirms it.
        await self.link.call("disable", axis=axis)
        await self._fresh()
        await self._until(lambda s: all(s["axes"][n]["state"] in ("DISABLED", "FAULT")
                                        and not s["axes"][n]["powered"]
                                        for n in names), STOP_TIMEOUT_S)  # fmt: skip
        return self._snapshot()["status"]

    async def op_reset(self, req: Request) -> dict:
        """Clear faults and enable again; answered once every reset has ended (a reset the
        drive's silence refuses, at once or when its turn comes, changes nothing)."""
        names = self._names(req)
        given = await self.link.call("reset", axis=req.get("axis") and names[0])
        for g in given:
            self._remember(g)
        for g in given:
            outcome = await self._wait_one(g, STATE_TIMEOUT_S + STOP_TIMEOUT_S)
            axis = self._snapshot()["axes"][g["axis"]]
            if outcome == "refused":
                raise CommunicationError(f"axis {g['axis']}: {axis['refused_why']}")
            if outcome == "fault" and axis["fault"] is not None:
                err = CommunicationError if axis["fault"]["communication"] else DriveFault
                raise err(f"reset axis {g['axis']}: {axis['fault']['message']}")
            if outcome != "done":
                raise DriveFault(f"reset axis {g['axis']}: {outcome} (now {axis['state']})")
        return self._snapshot()["status"]

    async def _settle(self, names: list[str], what: str) -> None:
        """Wait for the axes to come up (READY) after enable/reset; raise why not."""
        await self._fresh()
        await self._until(lambda s: all(s["axes"][n]["state"] != "STARTING" for n in names),
                          STATE_TIMEOUT_S)  # fmt: skip
        snap = self._snapshot()
        for n in names:
            a = snap["axes"][n]
            if a["state"] == "FAULT" and a["fault"] is not None:
                err = CommunicationError if a["fault"]["communication"] else DriveFault
                raise err(f"{what} axis {n}: {a['fault']['message']}")
            if a["state"] not in ("READY", "MOVING"):
                raise DriveFault(f"{what} axis {n}: still {a['state']}")

    # -- status and rehearsal --------------------------------------------------------------------

    async def op_status(self, req: Request) -> dict:
        return self._snapshot()["status"]

    async def op_inject(self, req: Request) -> dict:
        return await self.link.call("inject", axis=self._axis_name(req.get("axis")),
                                    fault=req.get("fault"))  # fmt: skip


def _axis_status(snapshot: dict, name: str) -> dict:
    return next(a for a in snapshot["status"]["axes"] if a["name"] == name)
