"""The fixed-period scheduler: absolute deadlines, lateness statistics, no catch-up bursts.

Each cycle runs at ``deadline`` (``deadline += period`` on the clock, never sleep(period)).
A cycle that starts more than a period late is counted as missed and the deadlines skip
ahead: nothing is made up with a burst of frames. The garbage collector is kept out of the
cycle (frozen, then collected in slack time), and SCHED_FIFO is used where permitted.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
import threading
from collections.abc import Callable

import numpy as np
import numpy.ma

from controller.clock import Clock

log = logging.getLogger(__name__)

HISTORY = 65_536  # cycles kept for percentiles (a minute at 1 kHz)
REFRESH_CYCLES = 256  # reported percentiles are at most this many cycles old
RECENT_CYCLES = 4096  # "recent" figures: the last few seconds
RT_PRIORITY = 50
SWITCH_DIVISOR = 40  # GIL switch interval = period / this


class CycleStats:
    """Cycles, missed deadlines and lateness/work percentiles over the recent history."""

    def __init__(self) -> None:
        self.cycles = 0
        self.missed = 0
        self._lateness_ns = np.zeros(HISTORY, dtype=np.int64)
        self._work_ns = np.zeros(HISTORY, dtype=np.int64)
        self._peer_ns = np.zeros(HISTORY, dtype=np.int64)
        self._deadline_ns = np.zeros(HISTORY, dtype=np.int64)
        self._missed_then = np.zeros(HISTORY, dtype=np.int64)
        self._cache: dict[str, tuple[tuple[str, int], dict[str, float]]] = {}

    def record(self, lateness_ns: int, work_ns: int, peer_ns: int = 0,
               deadline_ns: int = 0) -> None:  # fmt: skip
        i = self.cycles % HISTORY
        self._lateness_ns[i] = lateness_ns
        self._work_ns[i] = work_ns
        self._peer_ns[i] = peer_ns
        self._deadline_ns[i] = deadline_ns
        self._missed_then[i] = self.missed
        self.cycles += 1

    def at(self, t_ns: int) -> tuple[int, int] | None:
        """(cycles, missed deadlines) as they stood once the cycle due at ``t_ns`` had run:
        the figures of a command that ended then, however long ago its report is taken (None
        if that is older than the history)."""
        n = min(self.cycles, HISTORY)
        first = self.cycles - n
        lo, hi = 0, n  # the cycles first + [0, lo) were due at or before t_ns
        while lo < hi:
            mid = (lo + hi) // 2
            if self._deadline_ns[(first + mid) % HISTORY] <= t_ns:
                lo = mid + 1
            else:
                hi = mid
        if lo == 0:
            return None if first else (0, 0)
        return first + lo, int(self._missed_then[(first + lo - 1) % HISTORY])

    def _recent(self, arr: np.ndarray) -> np.ndarray:
        return arr[: min(self.cycles, HISTORY)]

    def since(self, first_cycle: int) -> dict[str, dict[str, float]]:
        """Lateness, work and peer percentiles of the cycles from ``first_cycle`` on (as far
        as the history reaches): the figures of one phase of a run."""
        n = min(self.cycles - first_cycle, HISTORY, self.cycles)
        idx = np.arange(self.cycles - n, self.cycles) % HISTORY
        return {"lateness_us": _percentiles(self._lateness_ns[idx]),
                "work_us": _percentiles(self._work_ns[idx]),
                "peer_us": _percentiles(self._peer_ns[idx])}  # fmt: skip

    def _cached(self, name: str, compute: Callable[[], dict[str, float]]) -> dict[str, float]:
        # Percentiles of the whole history cost about a millisecond, holding the GIL the loop
        # needs: computed at most once per REFRESH_CYCLES, however often status is asked for.
        key = (name, self.cycles // REFRESH_CYCLES)
        hit = self._cache.get(name)
        if hit is None or hit[0] != key:
            hit = (key, compute())
            self._cache[name] = hit
        return hit[1]

    def lateness_us(self) -> dict[str, float]:
        return self._cached("lateness", lambda: _percentiles(self._recent(self._lateness_ns)))

    def recent_lateness_us(self) -> dict[str, float]:
        """Lateness over the last RECENT_CYCLES cycles only (what the loop does now)."""
        return self._cached(
            "recent", lambda: self.since(self.cycles - RECENT_CYCLES)["lateness_us"]
        )

    def work_us(self) -> dict[str, float]:
        """The controller's own work per cycle (without an embedded drive's)."""
        return self._cached("work", lambda: _percentiles(self._recent(self._work_ns)))

    def peer_us(self) -> dict[str, float]:
        """Work per cycle of the embedded virtual drive, run from the cycle (0 without it)."""
        return self._cached("peer", lambda: _percentiles(self._recent(self._peer_ns)))


def _percentiles(samples_ns: np.ndarray) -> dict[str, float]:
    if samples_ns.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    p50, p99 = np.percentile(samples_ns, [50, 99])
    return {"p50": round(p50 / 1e3, 1), "p99": round(p99 / 1e3, 1),
            "max": round(float(samples_ns.max()) / 1e3, 1)}  # fmt: skip


def enable_realtime(mode: str, priority: int = RT_PRIORITY) -> str:
    """Apply SCHED_FIFO to the calling thread per ``mode`` ("auto" | "on" | "off").

    Returns what happened, for the log and for `motion check`.
    """
    if mode == "off":
        return "realtime off (config)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as err:
        if mode == "on":
            raise PermissionError(f'loop.realtime = "on" but SCHED_FIFO failed: {err}') from err
        return f"realtime unavailable ({err.__class__.__name__}); running at normal priority"
    return f"realtime SCHED_FIFO priority {priority}"


class Loop:
    """Calls ``cycle(now_ns)`` every ``period_ns`` on ``clock`` until ``stop()``.

    ``cycle`` may return the nanoseconds it spent on a peer's behalf (the embedded drive),
    which are recorded apart from the controller's own work.
    """

    def __init__(self, period_ns: int, clock: Clock, cycle: Callable[[int], int | None],
                 realtime: str = "off") -> None:  # fmt: skip
        self.period_ns = period_ns
        self.clock = clock
        self.cycle = cycle
        self.realtime = realtime
        self.realtime_status = "not started"
        self.stats = CycleStats()
        self._stop = threading.Event()
        self._collected = False
        self._slack = threading.Event()
        self._slack_wanted = False

    def wait_for_slack(self, timeout_s: float) -> bool:
        """Block until the cycle now running (or the next) has finished its work.

        Another thread of this interpreter that starts its work here (a snapshot, a command)
        runs while the loop sleeps, instead of holding the interpreter when the loop wakes.
        False if no cycle finished within ``timeout_s`` (the loop is not running)."""
        self._slack.clear()
        self._slack_wanted = True
        return self._slack.wait(timeout_s)

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles until stop() or ``until()`` is true (checked after each cycle)."""
        self.realtime_status = enable_realtime(self.realtime)
        log.info("control loop: period %.3f ms, %s", self.period_ns / 1e6, self.realtime_status)
        # Other threads of this interpreter (the CLI, a compile-heavy import) may hold the GIL
        # for a whole switch interval; keep that well below the period.
        switch_s = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_s, self.period_ns / 1e9 / SWITCH_DIVISOR))
        gc_was_enabled = gc.isenabled()
        if not self._collected:  # a full collection once (tests call run() cycle by cycle)
            gc.collect()
            self._collected = True
        gc.freeze()  # what exists now is never scanned again
        gc.disable()
        period = self.period_ns
        clock = self.clock
        stats = self.stats
        deadline = clock.now_ns() + period
        try:
            while not self._stop.is_set():
                clock.sleep_until(deadline)
                start = clock.now_ns()
                late = start - deadline
                if late >= period:
                    skipped = late // period
                    stats.missed += skipped
                    deadline += skipped * period
                    late -= skipped * period
                peer = self.cycle(deadline) or 0
                work = clock.now_ns() - start - peer
                stats.record(late, work, peer, deadline)
                if self._slack_wanted:  # one attribute test a cycle; the event only when asked
                    self._slack_wanted = False
                    self._slack.set()
                if until is not None and until():
                    break
                deadline += period
                # Collect young garbage only when the cycle left most of its period free.
                if stats.cycles % 256 == 0 and clock.now_ns() < deadline - period // 2:
                    gc.collect(0)
        finally:
            sys.setswitchinterval(switch_s)
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
