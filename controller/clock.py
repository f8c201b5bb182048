"""Clocks for the control loop: the monotonic wall clock, and simulated time for tests.

Names: ``*_ns`` are nanoseconds on the clock's own time line (monotonic, not calendar time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

# Sleep in the kernel until this close to the deadline, then yield-spin the rest: the kernel
# wakes late by tens of microseconds, and a spin that yields (sleep(0)) never starves other
# threads of the interpreter (the embedded simulator, a receive thread). The margin adapts to
# the oversleep this machine actually shows (SCHED_FIFO: ~20 us; normal priority: ~80 us), so
# the spin burns as little CPU as the precision allows; below 80 us the lateness p99 grew
# (GIL hand-over after the wake-up) for little CPU saved (bench/bench_loop.py).
SPIN_NS = 200_000
SPIN_MIN_NS, SPIN_MAX_NS = 80_000, 500_000
SPIN_WINDOW = 256  # sleeps per adaptation


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def sleep_until(self, deadline_ns: int) -> None: ...


class MonotonicClock:
    """Real time: ``time.monotonic_ns`` and a sleep that wakes early and finishes precisely."""

    def __init__(self, spin_ns: int = SPIN_NS) -> None:
        self.spin_ns = spin_ns  # the first margin; it adapts from there
        self._worst_oversleep_ns = 0
        self._sleeps = 0

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > self.spin_ns:
            wake_ns = deadline_ns - self.spin_ns
            time.sleep((remaining - self.spin_ns) / 1e9)
            self._adapt(time.monotonic_ns() - wake_ns)
        while time.monotonic_ns() < deadline_ns:
            time.sleep(0)  # releases the GIL

    def _adapt(self, oversleep_ns: int) -> None:
        """Spin margin = the worst oversleep of the last window, doubled, within bounds."""
        self._worst_oversleep_ns = max(self._worst_oversleep_ns, oversleep_ns)
        self._sleeps += 1
        if self._sleeps >= SPIN_WINDOW:
            self.spin_ns = min(SPIN_MAX_NS, max(SPIN_MIN_NS, 2 * self._worst_oversleep_ns))
            self._worst_oversleep_ns = self._sleeps = 0


class SimClock:
    """Simulated time: sleeping jumps to the deadline, so a 10 s move runs in a blink.

    ``peers`` (the embedded simulator's poll) run while the loop sleeps: once just after the
    loop's frames went out, as a drive answers a SYNC within microseconds, and once at the
    deadline for the peers' own timers.
    """

    def __init__(self, start_ns: int = 1_000_000_000, reply_ns: int = 50_000) -> None:
        self.t_ns = start_ns
        self.reply_ns = reply_ns
        self.peers: list[Callable[[int], None]] = []

    def now_ns(self) -> int:
        return self.t_ns

    def sleep_until(self, deadline_ns: int) -> None:
        if deadline_ns <= self.t_ns:
            return
        reply = min(deadline_ns, self.t_ns + self.reply_ns)
        for peer in self.peers:
            peer(reply)
        self.t_ns = deadline_ns
        for peer in self.peers:
            peer(deadline_ns)

    def advance(self, seconds: float) -> None:
        """Let simulated time pass with nobody cycling (e.g. a controller that died)."""
        end = self.t_ns + round(seconds * 1e9)
        step = 1_000_000
        while self.t_ns < end:
            self.sleep_until(min(end, self.t_ns + step))
