"""`motion check`: validate the configuration and print what would run, with the bus load."""

from __future__ import annotations

import argparse
import json

from controller import config as config_mod
from controller import trajectory
from controller.busload import LIMIT_PERCENT, bus_load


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
        "planner": trajectory.IMPLEMENTATION,
        "axes": [
            {
                "name": a.name,
                "node_id": a.node_id,
                "protocol": a.protocol,
                "unit": a.unit,
                "vmax": a.vmax,
                "amax": a.amax,
                "dmax": a.dmax,
                "jmax": a.jmax,
                "soft_limits": list(a.soft_limits),
                "homing_method": a.homing.method,
                "require_homing": a.require_homing,
            }
            for a in cfg.axes
        ],
        "bus_load_percent": round(load.percent, 1),
        "bus_load_frames": [{"frame": f, "per_cycle": n, "bits": b} for f, n, b in load.frames],
        "bus_load_verdict": load.verdict,
    }
    refused = load.percent > LIMIT_PERCENT and cfg.bus.interface != "virtual"
    if args.json:
        print(json.dumps(info, indent=2))
        return 2 if refused else 0
    print(f"config: {cfg.source} (valid)")
    print(f"bus: {cfg.bus.interface}:{cfg.bus.channel} at {cfg.bus.bitrate} bit/s; "
          f"loop {cfg.loop.period_ms:g} ms, realtime {cfg.loop.realtime}; "
          f"embedded simulator {'on' if cfg.simulator.enabled else 'off'}; "
          f"planner {trajectory.IMPLEMENTATION}")  # fmt: skip
    for a in cfg.axes:
        print(
            f"axis {a.name}: node {a.node_id} ({a.protocol}), {a.counts_per_unit:g} "
            f"counts/{a.unit}, "
            f"vmax {a.vmax:g} amax {a.amax:g} dmax {a.dmax:g} jmax {a.jmax:g}, "
            f"soft limits [{a.soft_limits[0]:g}, {a.soft_limits[1]:g}] {a.unit}, homing "
            f"method {a.homing.method}{' (required)' if a.require_homing else ''}"
        )
    print(f"bus load: {load.percent:.1f}% of {cfg.bus.bitrate} bit/s at {cfg.loop.period_ms:g} ms "
          f"({load.bits_per_cycle:.0f} bits per cycle, worst case with bit stuffing: "
          + ", ".join(f"{n:g} x {f} {b}" for f, n, b in load.frames) + ")")  # fmt: skip
    if load.verdict is not None:
        where = ("; refused on a real bus" if cfg.bus.interface != "virtual"
                 else "; the virtual bus has no bandwidth limit, so it runs anyway")  # fmt: skip
        print(
            f"{'error' if refused else 'warning'}: {load.verdict}"
            f"{where if load.percent > LIMIT_PERCENT else ''}"
        )
    return 2 if refused else 0
