"""Measure the detection time of every row of the fault table (simulated time, 2 ms cycle).

    python bench/faults_table.py

The same scenarios as tests/test_faults.py, printed as the README's "Reliability" table.
"""

from __future__ import annotations

import sys
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.test_faults import Run  # the scenarios, not a second copy of them


def _measure(fault: str) -> tuple[str, float, str]:
    run = Run()
    run.ax.move(500.0)
    run.run(0.5)
    stuck = None
    t0 = run.s.clock.now_ns()
    if fault == "send":
        stuck = can.Bus(interface="virtual", channel=run.s.cfg.bus.channel, rx_queue_size=1)
    else:
        run.s.sim.inject("x", fault)  # type: ignore[union-attr]
    c = run.until_fault()
    # Detection is counted from the last good sign of life (or from the limit crossing).
    if fault == "heartbeat_loss":
        since = c.last_heartbeat_ns or t0
    elif fault == "feedback_loss":
        since = c.last_feedback_ns or t0
    elif fault == "stall":
        limit = run.ax.cfg.following_error * run.ax.cfg.counts_per_unit
        since = next(k.t_ns for k in run.cycles if abs(k.following_error_counts) > limit)
    elif fault == "send":
        since = next(k.t_ns for k in run.cycles if k.send_errors > 0)
    else:
        since = t0
    message = run.ax.faults[0].message
    if stuck is not None:
        stuck.shutdown()
    run.recover()
    run.close()
    return fault, (c.t_ns - since) / 1e6, message


def main() -> None:
    print("| fault | detected after | reported as |")
    print("|---|---|---|")
    for fault in ("heartbeat_loss", "feedback_loss", "stall", "emcy", "send"):
        name, ms, message = _measure(fault)
        print(f"| {name} | {ms:.0f} ms | {message} |")


if __name__ == "__main__":
    main()
