"""`motion sim`: a standalone virtual drive (one per configured axis) on the configured bus."""

from __future__ import annotations

import argparse
import sys
import time

from controller import config as config_mod
from controller.cli.common import positive_float
from controller.session import open_bus
from sim.runner import SimRunner


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim", help="run virtual drives on the configured bus until Ctrl-C")
    p.add_argument("--for", dest="for_s", type=positive_float,
                   help="stop after this many seconds")  # fmt: skip
    p.set_defaults(func=_do_sim)


def _do_sim(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    if cfg.bus.interface == "virtual":
        print("warning: python-can's virtual bus reaches no other process: these drives answer "
              "nobody but themselves. On one machine, use the embedded simulator "
              "(simulator.enabled = true); for another process, a shared bus (socketcan on "
              "vcan0, or udp_multicast)", file=sys.stderr)  # fmt: skip
    bus = open_bus(cfg)
    runner = SimRunner(bus, cfg)
    nodes = ", ".join(f"{a.name}=node {a.node_id}" for a in cfg.axes)
    print(f"virtual drives on {cfg.bus.interface}:{cfg.bus.channel}: {nodes}", file=sys.stderr)
    runner.start()
    try:
        end = None if args.for_s is None else time.monotonic() + args.for_s
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        runner.stop()
        bus.shutdown()
    return 0
