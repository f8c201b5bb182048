"""`motion trace` on a long run: read and check a 60 s, 1 kHz, three-axis trace.

    python bench/bench_trace.py [--seconds 60] [--formats blf,asc,log]

The trace is recorded first: the controller on simulated time, three axes moving back and
forth at 1 kHz against the embedded virtual drives, every frame through `can.Logger`. Then,
per format, the time python-can's own reader takes to iterate the file (the baseline: the
floor for any tool that reads it with python-can) beside the time of the whole check
(read, decode, check; medians of 3). Target: the check under 5 s for 60 s at 1 kHz.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time
from pathlib import Path

import can

from controller.clock import SimClock
from controller.config import Config, parse
from controller.direct import LocalClient
from controller.machine import Machine
from controller.session import Session
from controller.trace.analysis import analyse


def _cfg() -> Config:
    axes = [{"name": n, "node_id": i + 1} for i, n in enumerate("xyz")]
    return parse({"bus": {"channel": "bench-trace", "bitrate": 1_000_000},
                  "loop": {"realtime": "off", "period_ms": 1.0}, "axis": axes})  # fmt: skip


def record(path: Path, seconds: float) -> int:
    cfg = _cfg()
    logger = can.Logger(str(path))
    clock = SimClock()
    try:
        with Session(cfg, clock=clock, trace=logger) as s, Machine(s) as m:
            assert s.run_until(s.ready, 5.0)
            client = LocalClient(s, m)
            end_ns = clock.now_ns() + round(seconds * 1e9)
            k = 0
            while clock.now_ns() < end_ns:
                sign = 1 if k % 2 == 0 else -1
                targets = {"x": 40.0 * sign, "y": -25.0 * sign, "z": 10.0 * sign}
                client.wait(client.call("move", targets=targets))
                k += 1
            return s.loop.stats.cycles
    finally:
        logger.stop()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--formats", default="blf,asc,log")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    cfg = _cfg()
    with tempfile.TemporaryDirectory() as tmp:
        print("| format | frames | size | python-can reader alone (baseline) | motion trace "
              "check | ratio | verdict |")  # fmt: skip
        print("|---|---|---|---|---|---|---|")
        for suffix in args.formats.split(","):
            path = Path(tmp) / f"run.{suffix}"
            record(path, args.seconds)
            reads, checks = [], []
            for _ in range(3):
                t0 = time.perf_counter()
                frames = sum(1 for _ in can.LogReader(str(path)))
                reads.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                report = analyse(path, cfg)
                checks.append(time.perf_counter() - t0)
            read_s, check_s = statistics.median(reads), statistics.median(checks)
            print(f"| .{suffix} | {frames} | {path.stat().st_size / 1e6:.1f} MB | {read_s:.2f} s "
                  f"| {check_s:.2f} s | {check_s / read_s:.2f} | "
                  f"{'ok' if report.summary['ok'] else 'violations'} |")  # fmt: skip


if __name__ == "__main__":
    main()
