"""`motion check`: validate the configuration and print what would run, with the bus load."""

from __future__ import annotations

import argparse
import json

from controller import config as config_mod
from controller.busload import bus_load


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("check", help="validate the config and print the bus load")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_do_check)


def _do_check(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    load = bus_load(cfg)
    info = {
        "config": cfg.source,
        "bus": {
            "interface": cfg.bus.interface,
            "channel": cfg.bus.channel,
            "bitrate": cfg.bus.bitrate,
        },
        "loop": {"period_ms": cfg.loop.period_ms, "realtime": cfg.loop.realtime},
        "simulator": cfg.simulator.enabled,
        "axes": [
            {
                "name": a.name,
                "node_id": a.node_id,
                "unit": a.unit,
                "vmax": a.vmax,
                "amax": a.amax,
                "dmax": a.dmax,
                "jmax": a.jmax,
                "soft_limits": list(a.soft_limits),
            }
            for a in cfg.axes
        ],
        "bus_load_percent": round(load, 1),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"config: {cfg.source} (valid)")
    print(f"bus: {cfg.bus.interface}:{cfg.bus.channel} at {cfg.bus.bitrate} bit/s; "
          f"loop {cfg.loop.period_ms:g} ms, realtime {cfg.loop.realtime}; "
          f"embedded simulator {'on' if cfg.simulator.enabled else 'off'}")  # fmt: skip
    for a in cfg.axes:
        print(
            f"axis {a.name}: node {a.node_id}, {a.counts_per_unit:g} counts/{a.unit}, "
            f"vmax {a.vmax:g} amax {a.amax:g} dmax {a.dmax:g} jmax {a.jmax:g}, "
            f"soft limits [{a.soft_limits[0]:g}, {a.soft_limits[1]:g}] {a.unit}"
        )
    print(f"bus load: {load:.1f}% of {cfg.bus.bitrate} bit/s (worst case, with bit stuffing)")
    if load > 70:
        print(
            "warning: bus load above 70%: lengthen loop.period_ms, raise bus.bitrate or "
            "send TPDO2 less often (loop.tpdo2_every)"
        )
    return 0
