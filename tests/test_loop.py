"""The fixed-period scheduler on its own: absolute deadlines, late cycles skipped, slack."""

from __future__ import annotations

import itertools
import threading
import time

from controller.clock import MonotonicClock, SimClock
from controller.loop import Loop, enable_realtime

PERIOD_NS = 1_000_000


def test_deadlines_are_absolute_and_a_late_cycle_is_skipped_not_made_up() -> None:
    clock = SimClock(start_ns=0)
    calls: list[tuple[int, int]] = []  # (deadline the cycle ran for, clock when it ran)

    def cycle(deadline_ns: int) -> None:
        calls.append((deadline_ns, clock.now_ns()))
        if len(calls) == 5:
            clock.t_ns += 3 * PERIOD_NS + PERIOD_NS // 2  # this cycle stalls 3.5 periods
        else:
            clock.t_ns += 100_000  # ordinary work

    loop = Loop(PERIOD_NS, clock, cycle)
    loop.run(until=lambda: len(calls) >= 10)
    deadlines = [d for d, _ in calls]
    assert all(d % PERIOD_NS == 0 for d in deadlines)  # on the grid, never drifting
    steps = [b - a for a, b in itertools.pairwise(deadlines)]
    assert steps == [PERIOD_NS] * 4 + [3 * PERIOD_NS] + [PERIOD_NS] * 4
    assert loop.stats.missed == 2  # the two deadlines that passed during the stall
    ran_at = [t for _, t in calls]
    gaps = [b - a for a, b in itertools.pairwise(ran_at)]
    assert min(gaps) >= PERIOD_NS // 2  # no burst of cycles to catch up
    assert loop.stats.cycles == 10
    lateness = loop.stats.lateness_us()
    assert lateness["max"] == PERIOD_NS / 2 / 1e3  # the one late cycle, half a period late
    assert lateness["p50"] == 0.0


def test_work_and_the_peers_share_are_recorded_apart() -> None:
    clock = SimClock(start_ns=0)

    def cycle(deadline_ns: int) -> int:
        clock.t_ns += 70_000  # 70 us in all, 30 us of them for the embedded drive
        return 30_000

    loop = Loop(PERIOD_NS, clock, cycle)
    loop.run(until=lambda: loop.stats.cycles >= 20)
    assert loop.stats.work_us()["p50"] == 40.0
    assert loop.stats.peer_us()["p50"] == 30.0


def test_wait_for_slack_returns_right_after_a_cycle() -> None:
    ends: list[int] = []
    loop = Loop(PERIOD_NS, MonotonicClock(), lambda _d: ends.append(time.monotonic_ns()))
    assert not loop.wait_for_slack(0.01)  # no loop running: gives up, never hangs
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    in_slack = 0
    try:
        for _ in range(20):
            before = len(ends)
            assert loop.wait_for_slack(1.0)
            woke = time.monotonic_ns()
            assert len(ends) > before  # a cycle finished since the call
            in_slack += woke - ends[-1] < PERIOD_NS  # within that cycle's slack
    finally:
        loop.stop()
        thread.join(2.0)
    assert not thread.is_alive()
    assert in_slack >= 15  # this machine may pause a thread for a few of them


def test_realtime_modes() -> None:
    assert enable_realtime("off") == "realtime off (config)"
    seen: list[str] = []
    # In a thread of its own: the policy applies to the calling thread, and the test
    # process must not stay realtime.
    thread = threading.Thread(target=lambda: seen.append(enable_realtime("auto")))
    thread.start()
    thread.join()
    assert seen[0].startswith(("realtime SCHED_FIFO", "realtime unavailable"))


def test_the_figures_of_a_cycle_long_ago_are_as_they_stood_then() -> None:
    """A command's report counts the cycles and missed deadlines while it ran, not up to
    when the report is taken (a fault's report once said 1.3 s and 3,251 cycles at 2 ms)."""
    from controller.loop import HISTORY, CycleStats

    stats = CycleStats()
    assert stats.at(5) == (0, 0)  # nothing run yet
    period = 2_000_000
    for k in range(HISTORY + 1000):  # the ring wraps: the first 1000 cycles are forgotten
        if k % 100 == 99:
            stats.missed += 1
        stats.record(0, 0, 0, deadline_ns=(k + 1) * period)
    assert stats.at(500 * period) is None  # older than the history
    assert stats.at((HISTORY + 1000) * period) == (stats.cycles, stats.missed)
    cycles, missed = stats.at(5000 * period + period // 2)  # type: ignore[misc]
    assert cycles == 5000 and missed == 50
