"""The command ledger of one axis: which motion command is in charge and how each one ended.

Every command that decides the motion (move, jog, stop, disable, a fault) gets a number when it
is given; waiters, in other threads or processes, compare it with what the axis applied and
finished. Outcomes are decided when a command ends, not when a waiter asks: a fault after a
move does not make that move a fault. Written inside the cycle only; ``progress`` is one
consistent snapshot for readers.
"""

from __future__ import annotations

import itertools

LEDGER_SIZE = 256  # commands whose ending is remembered (for `wait`)

_command_seq = itertools.count(1)


def new_command_seq() -> int:
    return next(_command_seq)


def command_outcome(seq: int, faults_before: int, progress: dict) -> str | None:
    """What became of command ``seq``: "done", "superseded", "refused", "fault", or None while
    it waits for its cycle or runs. ``faults_before``: the axis's fault_count when it was given;
    ``progress``: ``CommandLedger.progress`` now."""
    ended = progress.get("ended", {}).get(seq)
    if ended is not None:
        return ended[0]
    if progress["fault_count"] > faults_before:
        return "fault"
    if progress["finished_seq"] == seq:
        return "done"
    if progress["applied_seq"] < seq or progress["active_seq"] == seq:
        return None
    return "refused" if progress["refused_seq"] == seq else "superseded"


def group_outcome(outcomes: list[str | None]) -> str | None:
    """The outcome of a coordinated move from its axes' outcomes: a fault anywhere is the
    move's fault; it is done when every axis is."""
    if "fault" in outcomes:
        return "fault"
    if any(o is None for o in outcomes):
        return None
    if all(o == "done" for o in outcomes):
        return "done"
    return "refused" if "refused" in outcomes else "superseded"


class CommandLedger:
    def __init__(self) -> None:
        self.fault_count = 0  # faults ever raised: a waiter's fault is never missed
        self.active_seq = 0  # the motion command in charge now
        self.finished_seq = 0  # the last motion command that ran to its end
        self.refused_seq = 0  # the last one that could not apply when its cycle came
        self.refused_why = ""  # and why
        self.applied_seq = 0  # the highest one whose cycle came (applied or refused)
        self._ended: dict[int, tuple[str, float, int]] = {}  # seq -> (outcome, position, ns)
        # seq -> (the drive's position then, within the position window): a motion's arrival
        self._arrivals: dict[int, tuple[float | None, bool]] = {}
        self._publish()

    # Each public change publishes once, at its end: the cycle applies commands, and every
    # publication copies the ledger.

    def _end(self, seq: int, outcome: str, position: float, now_ns: int) -> None:
        """Record how command ``seq`` ended (the first word counts), with where the axis was
        commanded then."""
        if seq and seq not in self._ended:
            self._ended[seq] = (outcome, position, now_ns)
            while len(self._ended) > LEDGER_SIZE:
                del self._ended[next(iter(self._ended))]

    def start(self, seq: int, position: float, now_ns: int) -> None:
        """``seq``'s cycle came (applied) and it decides the motion from now on; the one
        before it is superseded."""
        if self.active_seq != seq:
            self._end(self.active_seq, "superseded", position, now_ns)
        self.active_seq = seq
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def finished(self, seq: int, position: float, now_ns: int,
                 arrival: tuple[float | None, bool] | None = None) -> None:  # fmt: skip
        """``seq`` ran to its end; ``arrival``: where the drive then was, and whether that is
        within the position window of ``position``."""
        self.finished_seq = seq
        self._end(seq, "done", position, now_ns)
        if arrival is not None and seq:
            self._arrivals[seq] = arrival
            while len(self._arrivals) > LEDGER_SIZE:
                del self._arrivals[next(iter(self._arrivals))]
        self._publish()

    def arrival(self, seq: int) -> tuple[float | None, bool] | None:
        """(the drive's position, within the window) when motion ``seq`` was done, or None."""
        return self._arrivals.get(seq)

    def refuse(self, seq: int, why: str, position: float, now_ns: int) -> None:
        self.refused_seq = seq
        self.refused_why = why
        self._end(seq, "refused", position, now_ns)
        self.applied_seq = max(self.applied_seq, seq)
        self._publish()

    def count_fault(self) -> None:
        self.fault_count += 1
        self._publish()

    def faulted(self, position: float, now_ns: int) -> None:
        """A fault (counted already) ends the command in charge: whatever was commanded is
        over."""
        self._end(self.active_seq, "fault", position, now_ns)
        self.active_seq = new_command_seq()
        self._publish()

    def ended(self, seq: int) -> tuple[str, float, int] | None:
        """(outcome, commanded position, when) of a command that has ended, or None."""
        return self._ended.get(seq)

    @property
    def progress(self) -> dict:
        """The command numbers ``command_outcome`` needs (also sent across processes), as one
        consistent set: other threads read them while the cycle changes them."""
        return self._progress

    def _publish(self) -> None:
        """After every change: replaced in one assignment."""
        self._progress = {"fault_count": self.fault_count, "finished_seq": self.finished_seq,
                          "applied_seq": self.applied_seq, "active_seq": self.active_seq,
                          "refused_seq": self.refused_seq, "refused_why": self.refused_why,
                          "ended": dict(self._ended)}  # fmt: skip
