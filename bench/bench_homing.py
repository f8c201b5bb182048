"""How long each homing method takes on the virtual drive (simulated time), and the wall time
the simulation of it takes here.

    python bench/bench_homing.py

The machine: home switch 20 mm above the power-up position, limit switches at -150 / +150
mm, an index pulse every 4.096 mm; homing at 50 mm/s searching, 5 mm/s for the edge or the
pulse, 500 mm/s^2; the loop at 2 ms. The time is from `motion home` taking the command to
the axis enabled again in CSP at its homed position.
"""

from __future__ import annotations

import logging
import time

from controller.clock import SimClock
from controller.config import parse
from controller.direct import LocalClient
from controller.machine import Machine
from controller.session import Session

METHODS = (1, 2, 17, 18, 19, 20, 21, 22, 33, 34, 37)
WHAT = {1: "negative limit switch, then index", 2: "positive limit switch, then index",
        17: "negative limit switch", 18: "positive limit switch",
        19: "home switch edge, last approach down", 20: "home switch edge, last approach up",
        21: "home switch edge, slow all the way up", 22: "home switch edge, last approach down",
        33: "index pulse below", 34: "index pulse above", 37: "current position"}  # fmt: skip


def run(method: int) -> tuple[float, float]:
    cfg = parse({"bus": {"channel": f"bench-home-{method}"}, "loop": {"realtime": "off"},
                 "axis": [{"name": "x", "soft_limits": [-140.0, 140.0],
                           "homing": {"method": method, "speed_search": 50.0, "speed_zero": 5.0,
                                      "acceleration": 500.0}}],
                 "simulator": {"home_switch": 20_000, "negative_limit": -150_000,
                               "positive_limit": 150_000, "index_pulse_counts": 4096}})  # fmt: skip
    clock = SimClock()
    with Session(cfg, clock=clock, enable=False) as s, Machine(s) as m:
        m.start()
        client = LocalClient(s, m)
        client.call("enable")
        t0, w0 = clock.now_ns(), time.perf_counter()
        result = client.call("home")
        assert result["outcome"] == "done", s.axis().faults
        return (clock.now_ns() - t0) / 1e9, time.perf_counter() - w0


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    print("| method | homes on | homing time (simulated) | wall time to simulate it |")
    print("|---|---|---|---|")
    for method in METHODS:
        sim_s, wall_s = run(method)
        print(f"| {method} | {WHAT[method]} | {sim_s:.2f} s | {wall_s:.2f} s |")


if __name__ == "__main__":
    main()
