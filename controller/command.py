"""What a command is once it is accepted (``Command``), what the control loop publishes of its
axes (``Snapshot``), and what became of a command (``outcome``): one record each, the same in
direct mode and through motiond, pure data and pure functions (no I/O, no clocks).

A command crosses the seam as it is (motiond's pipe pickles it), and the API's reply to it is
``Command.public()``. ``outcome`` is the one rule for when a command is decided and how its
axes roll up; the operations (``service/operations.py``) wait on it, snapshot by snapshot.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from controller.errors import CommunicationError, DriveFault, MotionError
from controller.ledger import command_outcome, group_outcome


@dataclass(frozen=True)
class Command:
    """A command the machine took: what waiting for it and reporting on it need."""

    kind: str  # "move", "jog", "stop", "home", "reset"
    seq: int
    axes: tuple[str, ...]
    targets: Mapping[str, float | None]
    planned_s: float | None
    faults_before: Mapping[str, int]  # each axis's fault count when it was given
    cycles0: int = 0  # the loop's figures then
    missed0: int = 0
    given_ns: int = 0  # on the loop's clock
    sync: str | None = None  # a coordinated move's synchronization
    method: int | None = None  # a homing's method

    @property
    def coordinated(self) -> bool:
        return len(self.axes) > 1 or self.sync is not None

    def public(self) -> dict[str, Any]:
        """What the API replies when it takes the command (and `wait` refers to by seq)."""
        out: dict[str, Any] = {"seq": self.seq, "kind": self.kind,
                               "planned_duration_s": self.planned_s}  # fmt: skip
        if self.coordinated:
            out.update(axes=list(self.axes), targets=dict(self.targets), sync=self.sync)
        else:
            (name,) = self.axes
            out.update(axis=name, target=self.targets[name])
        if self.method is not None:
            out["method"] = self.method
        return out


@dataclass(frozen=True)
class AxisSnapshot:
    """One axis as the loop last published it; one meaning per field."""

    name: str
    axis_state: str  # the controller's (AxisState)
    drive_state: str  # the drive's own (CiA 402: its power state, upper case)
    powered: bool  # the drive may have torque
    moving: bool
    progress: dict[str, Any]  # the command ledger's (ledger.CommandLedger.progress)
    fault: dict[str, Any] | None = None  # the last: code, message, communication

    @property
    def refused_why(self) -> str:
        return str(self.progress.get("refused_why", ""))


@dataclass(frozen=True)
class Snapshot:
    """What the loop publishes: every axis, and the status `motion status` prints."""

    t_ns: int  # the loop's clock
    cycles: int
    missed: int
    axes: Mapping[str, AxisSnapshot]
    status: dict[str, Any] = field(default_factory=dict)

    def axis_status(self, name: str) -> dict[str, Any]:
        return next(a for a in self.status["axes"] if a["name"] == name)


def fault_record(faults: list) -> dict[str, Any] | None:
    """What a snapshot says of an axis's faults (``Fault`` records, oldest first, since its
    last reset): the first, the cause, with the last one after it, and whether any is a
    communication fault (the drive may not hear us: exit 4 rather than 3)."""
    if not faults:
        return None
    first, last = faults[0], faults[-1]
    return {**first.as_dict(), "communication": any(f.communication for f in faults),
            "then": None if last.message == first.message else last.message}  # fmt: skip


def fault_text(fault: Mapping[str, Any]) -> str:
    """A fault record as a sentence: the cause, then the last one where they differ."""
    then = fault.get("then")
    return f"{fault['message']}; then {then}" if then else str(fault["message"])


def fault_error(axis: str, fault: Mapping[str, Any] | None, what: str = "") -> MotionError:
    """The one exception a fault record becomes, wherever it is reported: a communication fault
    is a ``CommunicationError`` (exit 4: the drive may not hear us), any other a ``DriveFault``
    (exit 3). ``what`` names the action that met it ("reset", "enable")."""
    where = f"{what} axis {axis}" if what else f"axis {axis}"
    if fault is None:
        return DriveFault(f"{where}: fault")
    err = CommunicationError if fault.get("communication") else DriveFault
    return err(f"{where}: {fault_text(fault)}")


def outcome(cmd: Command, snap: Snapshot) -> str | None:
    """What became of ``cmd`` by ``snap``: "done", "superseded", "refused", "fault", or None
    while it runs. Its axes roll up (a fault anywhere is the command's), and a fault is
    decided only once every axis of it stands (the others stop under control first)."""
    outcomes = [command_outcome(cmd.seq, cmd.faults_before[n], snap.axes[n].progress)
                for n in cmd.axes]  # fmt: skip
    result = group_outcome(outcomes)
    if result == "fault" and any(snap.axes[n].moving for n in cmd.axes):
        return None
    return result


def fault_of(cmd: Command, snap: Snapshot) -> dict | None:
    """The fault that ended ``cmd`` (the first of its axes that faulted), with its axis."""
    for n in cmd.axes:
        a = snap.axes[n]
        if a.fault is not None and command_outcome(cmd.seq, cmd.faults_before[n],
                                                   a.progress) == "fault":  # fmt: skip
            return {**a.fault, "axis": n}
    return None
