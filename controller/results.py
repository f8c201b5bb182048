"""Typed views of the replies every client gets, direct mode's and motiond's alike: what a
program embedding the controller reads instead of dict keys. They are built from the replies
as the API sends them (``raw`` keeps the whole reply), so a field added later breaks nothing.

``Calls`` gives a client (anything with ``call(op, **fields)``) typed methods: ``move``,
``jog``, ``stop``, ``status``; a move or jog waits for its outcome.

>>> Status.from_reply({"axes": [{"name": "x", "unit": "mm", "state": "OPERATION_ENABLED",
...     "axis_state": "READY", "position": 1.5, "commanded_position": 1.5, "velocity": 0.0,
...     "homed": False, "stale": False, "moving": False, "faults": []}],
...     "loop": {"cycles": 10, "missed_deadlines": 0}}).axis("x").position
1.5
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Fault:
    code: str
    message: str


def _faults(raw: list[dict]) -> tuple[Fault, ...]:
    return tuple(Fault(f["code"], f["message"]) for f in raw)


@dataclass(frozen=True)
class AxisStatus:
    name: str
    unit: str
    state: str  # the drive's own (CiA 402) state; UNKNOWN when it is silent
    axis_state: str  # the controller's: DISABLED, READY, MOVING, STOPPING, HOMING, FAULT, ...
    position: float | None  # the drive's reported position, user units
    commanded_position: float
    velocity: float | None  # None while its figures are stale
    homed: bool
    stale: bool
    moving: bool
    faults: tuple[Fault, ...]
    raw: dict

    @classmethod
    def from_reply(cls, d: dict) -> AxisStatus:
        return cls(d["name"], d.get("unit", ""), d["state"], d["axis_state"], d["position"],
                   d["commanded_position"], d["velocity"], d["homed"], d["stale"], d["moving"],
                   _faults(d["faults"]), d)  # fmt: skip


@dataclass(frozen=True)
class Status:
    axes: tuple[AxisStatus, ...]
    cycles: int
    missed_deadlines: int
    raw: dict

    @classmethod
    def from_reply(cls, d: dict) -> Status:
        loop = d["loop"]
        return cls(tuple(AxisStatus.from_reply(a) for a in d["axes"]), loop["cycles"],
                   loop["missed_deadlines"], d)  # fmt: skip

    def axis(self, name: str) -> AxisStatus:
        return next(a for a in self.axes if a.name == name)


@dataclass(frozen=True)
class Report:
    """Where a command left its axis (one axis; a coordinated move's per-axis figures are
    maps by axis name in ``raw``)."""

    target: Any  # float, None for a jog, or {axis: target}
    final_position: Any  # where it was commanded when it ended
    actual_position: Any  # where the drive said it was
    reached: bool  # the drive's position is in the position window (all axes)
    off_by: Any
    ran_s: float | None
    planned_duration_s: float | None
    cycles: int
    missed_deadlines: int
    max_following_error: Any
    faults: tuple[Fault, ...]
    raw: dict

    @classmethod
    def from_reply(cls, d: dict) -> Report:
        return cls(d.get("target"), d["final_position"], d["actual_position"],
                   bool(d.get("reached")), d.get("off_by"), d.get("ran_s"),
                   d.get("planned_duration_s"), d["cycles"], d["missed_deadlines"],
                   d["max_following_error"], _faults(d["faults"]), d)  # fmt: skip


@dataclass(frozen=True)
class Outcome:
    """What became of a command: ``outcome`` is done, superseded, refused or fault."""

    seq: int
    outcome: str
    report: Report | None
    fault: Fault | None
    raw: dict

    @property
    def ok(self) -> bool:
        """Done, and (for a move) the drive is there."""
        return self.outcome == "done" and (self.report is None or self.report.target is None
                                           or self.report.reached)  # fmt: skip

    @classmethod
    def from_reply(cls, seq: int, d: dict) -> Outcome:
        fault = d.get("fault")
        report = d.get("report")
        return cls(seq, d["outcome"],
                   None if report is None else Report.from_reply(report),
                   None if fault is None else Fault(fault["code"], fault["message"]),
                   d)  # fmt: skip


class Calls:
    """Typed methods over ``call`` (mixed into every client, which brings its own ``call``:
    the request ``op`` with these fields, its result or the MotionError of its refusal)."""

    call: Callable[..., Any]

    def _until_decided(self, given: dict, timeout_s: float) -> Outcome:
        reply = self.call("wait", seq=given["seq"], timeout_s=timeout_s)
        return Outcome.from_reply(given["seq"], reply)

    def move(self, target: float | dict[str, float], axis: str | None = None, *,
             relative: bool = False, timeout_s: float = 3600.0,
             **limits: float) -> Outcome:  # fmt: skip
        """Move (``target`` a map of axis -> target: a coordinated move) and wait for it."""
        where = {"targets": target} if isinstance(target, dict) else {"target": target}
        given = self.call("move", axis=axis, relative=relative or None, **where, **limits)
        return self._until_decided(given, timeout_s)

    def jog(self, velocity: float, for_s: float, axis: str | None = None,
            **limits: float) -> Outcome:  # fmt: skip
        """Jog for ``for_s`` seconds (the axis keeps the time) and wait until it stands."""
        given = self.call("jog", velocity=velocity, for_s=for_s, axis=axis, **limits)
        return self._until_decided(given, for_s + 60.0)

    def stop(self, axis: str | None = None, quick: bool = False) -> list[Outcome]:
        """Stop (every axis by default) and wait until each stands."""
        stops = self.call("stop", axis=axis, quick=quick or None)["stops"]
        return [self._until_decided(s, 60.0) for s in stops]

    def status(self) -> Status:
        return Status.from_reply(self.call("status"))

    def override(self, percent: float) -> dict:
        """Set the feed override, 0..150 % (``feed.py``); once the loop has taken it."""
        return dict(self.call("override", percent=percent))

    def pause(self) -> dict:
        """Halt every move on its path and hold it (the override to 0)."""
        return dict(self.call("pause"))

    def resume(self) -> dict:
        """Go on after a pause, at the override before it."""
        return dict(self.call("resume"))
