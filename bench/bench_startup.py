"""Start-up: from the command to OPERATION_ENABLED, for 1 and 4 axes on the virtual bus, for a
fresh drive (the CiA 402 predefined mapping: PDOs to map, parameters to set) and for a drive
an earlier run configured (``simulator.left_powered``: bring-up reads, finds it as it must
be, and writes only the heartbeat consumer), with the SDO round trips and writes it takes.

    python bench/bench_startup.py [--runs 5]

Real time (the monotonic clock, the loop at 2 ms, the embedded virtual drives answering
within the cycle), medians of ``--runs``. The floor beside it: one SDO round trip per
cycle, the most a master that sends one request per cycle and node can do.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

from controller.config import Config, parse
from controller.session import Session


def _cfg(n_axes: int, run: int, configured: bool) -> Config:
    axes = [{"name": f"a{i}", "node_id": i + 1} for i in range(n_axes)]
    return parse({"bus": {"channel": f"bench-startup-{n_axes}-{run}-{configured}"},
                  "loop": {"realtime": "off", "period_ms": 2.0},
                  "simulator": {"left_powered": configured}, "axis": axes})  # fmt: skip


def run(n_axes: int, runs: int, configured: bool) -> dict:
    wall, trips, writes = [], 0, 0
    for k in range(runs):
        t0 = time.monotonic()
        with Session(_cfg(n_axes, k, configured)) as s:
            axes = s.runtime.axes.values()
            s.start()
            assert s.wait(lambda axes=axes: all(a.state.value == "READY" for a in axes), 20.0)
            wall.append(time.monotonic() - t0)
            trips = max(a.drive.startup.round_trips for a in axes)  # type: ignore[attr-defined]
            writes = max(a.drive.startup.writes for a in axes)  # type: ignore[attr-defined]
    return {"wall_s": statistics.median(wall), "round_trips": trips, "writes": writes,
            "floor_s": trips * 0.002}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # 4 axes at 2 ms warn of the bus load
    print(
        "| axes | drive | command -> OPERATION_ENABLED (median) | SDO round trips per drive "
        "| of them writes | floor: one round trip per 2 ms cycle |"
    )
    print("|---|---|---|---|---|---|")
    for n in (1, 4):
        for configured in (False, True):
            r = run(n, args.runs, configured)
            kind = "configured by an earlier run" if configured else "fresh"
            print(f"| {n} | {kind} | {r['wall_s'] * 1e3:.0f} ms | {r['round_trips']} | "
                  f"{r['writes']} | {r['floor_s'] * 1e3:.0f} ms |")  # fmt: skip


if __name__ == "__main__":
    main()
