"""Supervision of one drive, every cycle: is it alive, is it answering, does it report errors,
does it follow.

Heartbeat, feedback and error reports are watched in every state from the start of cyclic
operation on (the drive may have power in any of them); the power state and the following
error while the axis commands motion. Each finding is raised once per occurrence through
``raise_fault``; the axis decides the reaction.
"""

from __future__ import annotations

from collections.abc import Callable

from controller.config import AxisConfig
from controller.drive.profile import Feedback
from controller.drive.scaling import Scaling
from controller.faults import Fault, FaultKind

FEEDBACK_CYCLES = 3  # cycles (or feedback periods) without position feedback: it is lost
HEARTBEAT_PERIODS = 3  # heartbeat periods of silence before the drive counts as lost


class Supervisor:
    def __init__(self, cfg: AxisConfig, feedback: Feedback, scaling: Scaling,
                 raise_fault: Callable[[Fault], None], feedback_cycles: int = FEEDBACK_CYCLES,
                 ) -> None:  # fmt: skip
        """``feedback_cycles``: how many cycles without feedback mean it is lost (more than
        FEEDBACK_CYCLES for a drive that sends it at its own, slower, rate)."""
        self.cfg = cfg
        self.feedback = feedback
        self.scaling = scaling
        self.raise_fault = raise_fault
        self.node = cfg.node_id
        self._heartbeat_timeout_ns = HEARTBEAT_PERIODS * cfg.heartbeat_ms * 1_000_000
        self.watching = False
        self._since_ns = 0
        self._heartbeat_lost = False
        self._feedback_lost = False
        self._seen_emcy = 0
        self._cycles_without_feedback = 0
        self.feedback_cycles = feedback_cycles
        self.max_following_error = 0.0  # since the last motion command (user units)

    def watch(self, now_ns: int) -> None:
        """From now on (cyclic operation started): heartbeat and feedback are due."""
        self.watching = True
        self._since_ns = now_ns
        self._cycles_without_feedback = 0

    def rearm(self) -> None:
        """A reset: a loss that goes on is raised again (each finding is raised once per
        occurrence, and a reset begins a new one)."""
        self._heartbeat_lost = False
        self._feedback_lost = False

    def not_live(self, now_ns: int) -> str | None:
        """Why the drive's reports are not current, or None when they are: an axis may be
        enabled and given setpoints only while its feedback and heartbeat both are (counted
        in cycles and heartbeat periods, as ``check`` counts them)."""
        fb = self.feedback
        if (
            fb.last_feedback_ns is None
            or fb.stale
            or (self._cycles_without_feedback >= self.feedback_cycles)
        ):
            since = ("none received" if fb.last_feedback_ns is None
                     else f"none for {(now_ns - fb.last_feedback_ns) / 1e6:.0f} ms")  # fmt: skip
            return f"no {fb.feedback_frame} from node {self.node} ({since})"
        heard = fb.last_heartbeat_ns if fb.last_heartbeat_ns is not None else self._since_ns
        if now_ns - heard >= self._heartbeat_timeout_ns:
            return f"no heartbeat from node {self.node} (none for {(now_ns - heard) / 1e6:.0f} ms)"
        return None

    def heartbeat_live(self, now_ns: int) -> bool:
        heard = self.feedback.last_heartbeat_ns
        return heard is not None and now_ns - heard < self._heartbeat_timeout_ns

    def acknowledge_errors(self) -> None:
        """The drive's error reports so far are known (a reset or an enable cleared them)."""
        self._seen_emcy = self.feedback.emcy_count

    def check(self, now_ns: int) -> None:
        """Alive, answering, no new error report."""
        fb = self.feedback
        heard = fb.last_heartbeat_ns if fb.last_heartbeat_ns is not None else self._since_ns
        if now_ns - heard >= self._heartbeat_timeout_ns:
            if not self._heartbeat_lost:
                self._heartbeat_lost = True
                self.raise_fault(Fault(FaultKind.HEARTBEAT_LOST, f"heartbeat lost: node "
                                       f"{self.node} silent for {(now_ns - heard) / 1e6:.0f} "
                                       "ms"))  # fmt: skip
        else:
            self._heartbeat_lost = False
        # Counted in cycles, not time: a stall of this process is not lost feedback.
        if fb.last_feedback_ns == now_ns:
            self._cycles_without_feedback = 0
            self._feedback_lost = False
        else:
            self._cycles_without_feedback += 1
            if self._cycles_without_feedback >= self.feedback_cycles and not fb.stale:
                fb.mark_stale()  # what the last frame said is not known to hold any more
            if self._cycles_without_feedback >= self.feedback_cycles and not self._feedback_lost:
                self._feedback_lost = True
                why = f" ({fb.bad_feedback})" if fb.bad_feedback else ""
                self.raise_fault(Fault(FaultKind.FEEDBACK_LOST, f"feedback lost: no "
                                       f"{fb.feedback_frame} from node {self.node} for "
                                       f"{self._cycles_without_feedback} cycles{why}"))  # fmt: skip
        if fb.emcy_count > self._seen_emcy and fb.last_emergency is not None:
            e = fb.last_emergency
            self._seen_emcy = fb.emcy_count
            self.raise_fault(Fault(FaultKind.EMCY, f"{fb.report_prefix} "
                                   f"0x{e.code:0{fb.report_digits}X}: {e.message}"))  # fmt: skip

    def check_following(self, sent: tuple[float, ...], fresh: bool = True) -> None:
        """While commanding motion: the drive follows, within the following-error limit, by
        its own figure (0x60F4, where it sends it) and by ours: the position actual against
        the setpoints ``sent`` (newest first), the nearest of them, which allows the drive a
        delay of a cycle or more (a drive whose position does not follow grows it anyway)."""
        fb = self.feedback
        if not fb.following:
            what = "drive fault" if fb.faulted else f"drive left {fb.following_state}"
            self.raise_fault(Fault(FaultKind.DRIVE_FAULT,
                                   f"{what} (now {fb.describe_state()})"))  # fmt: skip
            return
        if not fresh:  # the position it said is not this cycle's
            return
        actual = fb.position_counts
        own = 0.0 if actual is None else min(abs(s - actual) for s in sent)
        theirs = abs(fb.following_error_counts)
        fe = abs(self.scaling.distance(max(own, theirs)))
        if fe > self.max_following_error:
            self.max_following_error = fe
        if fe > self.cfg.following_error:
            whose = ("setpoint - position actual" if own >= theirs
                     else "the drive's 0x60F4")  # fmt: skip
            self.raise_fault(Fault(FaultKind.FOLLOWING_ERROR,
                                   f"following error {fe:.6g} {self.cfg.unit} ({whose}) "
                                   f"exceeds the limit {self.cfg.following_error:g} "
                                   f"{self.cfg.unit}"))  # fmt: skip
