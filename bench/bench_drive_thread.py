"""Does the loop's precise wait starve the other threads of its interpreter? Measured on the wire.

    python bench/bench_drive_thread.py [--seconds 20] [--period-ms 1]

The virtual drive runs in a thread of its own (as a receive thread would), not from the
loop's cycle, while one axis moves back and forth. Every frame is recorded with its bus
timestamp; the drive's reply time is TPDO1's timestamp minus the SYNC's before it. The
baseline, in the same run, is the same controller whose clock only sleeps (plain
``time.sleep`` to each deadline, never spinning): there the drive has the interpreter to
itself whenever the loop waits. If our spin-wait starved the drive, its replies would come
later than the baseline's, or not before the next SYNC.
"""

from __future__ import annotations

import argparse
import sys
import time

import can
import numpy as np

from controller.clock import MonotonicClock
from controller.config import parse
from controller.drive.wire import Wire
from controller.session import Session


class SleepOnlyClock(MonotonicClock):
    """The baseline: wakes by ``time.sleep`` alone (late by the kernel's timer slack)."""

    def sleep_until(self, deadline_ns: int) -> None:
        remaining = deadline_ns - time.monotonic_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)


class Stamps(can.Listener):
    """Bus timestamps of the SYNCs sent and the TPDO1s received."""

    def __init__(self) -> None:
        wire = Wire([1])
        self.sync_id, self.tpdo1_id = wire.cob_id("SYNC", 1), wire.cob_id("TPDO1", 1)
        self.frames: list[tuple[int, float]] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id in (self.sync_id, self.tpdo1_id):
            self.frames.append((msg.arbitration_id, msg.timestamp))


def replies(stamps: Stamps) -> tuple[np.ndarray, int, int]:
    """(reply times in us, SYNCs answered only after the next SYNC or never, SYNCs)."""
    out, unanswered, syncs, last_sync = [], 0, 0, None
    # In time order: the trace holds a TPDO1 when the loop drains it, after the next SYNC.
    for cob_id, t in sorted(stamps.frames, key=lambda f: f[1]):
        if cob_id == stamps.sync_id:
            if last_sync is not None:
                unanswered += 1  # a second SYNC before the first one's TPDO1
            last_sync = t
            syncs += 1
        elif last_sync is not None:
            out.append((t - last_sync) * 1e6)
            last_sync = None
    return np.array(out), unanswered, syncs


def run(clock: MonotonicClock, period_ms: float, seconds: float) -> dict:
    cfg = parse({"bus": {"channel": f"bench-drive-thread-{type(clock).__name__}"},
                 "loop": {"period_ms": period_ms}, "axis": [{"name": "x"}],
                 "simulator": {"watchdog_periods": 1000}})  # fmt: skip
    stamps = Stamps()
    with Session(cfg, clock=clock, trace=stamps) as s:
        assert s.sim is not None
        s.runtime.after_send = None  # the drive answers from its own thread instead
        s.sim.start()
        s.start()
        assert s.wait(s.ready, 10.0), "the drive did not come up"
        ax = s.axis()
        time.sleep(0.2)
        stamps.frames.clear()
        first = s.loop.stats.cycles
        end, target = time.monotonic() + seconds, 50.0
        while time.monotonic() < end:
            if not ax.moving:
                ax.move(target)
                target = -target
            if ax.faults:
                raise SystemExit(f"faulted: {ax.faults[-1].message}")
            time.sleep(0.01)
        lateness = s.loop.stats.since(first)["lateness_us"]
    times, unanswered, syncs = replies(stamps)
    p50, p99 = np.percentile(times, [50, 99])
    return {"p50": p50, "p99": p99, "max": times.max(), "unanswered": unanswered,
            "syncs": syncs, "lateness_p99": lateness["p99"]}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--period-ms", type=float, default=1.0)
    args = ap.parse_args()
    clocks = (("sleep-only clock (baseline)", SleepOnlyClock()),
              ("ours: sleep, then yield-spin", MonotonicClock()))  # fmt: skip
    rows = [(name, run(clock, args.period_ms, args.seconds)) for name, clock in clocks]
    print(f"{args.seconds:g} s each at {1e3 / args.period_ms:g} Hz, virtual drive in its own "
          f"thread; Python {sys.version.split()[0]}")  # fmt: skip
    print("| loop clock | drive reply p50 | p99 | max | SYNCs not answered in time | "
          "loop lateness p99 |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, r in rows:
        print(f"| {name} | {r['p50']:.0f} us | {r['p99']:.0f} us | {r['max']:.0f} us | "
              f"{r['unanswered']} of {r['syncs']} | {r['lateness_p99']:.1f} us |")  # fmt: skip
    base, ours = rows[0][1], rows[1][1]
    print(f"reply p99 ours / baseline: {ours['p99'] / base['p99']:.2f}")


if __name__ == "__main__":
    main()
