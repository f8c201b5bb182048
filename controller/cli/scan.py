"""`motion scan [--json]`: every CANopen node on the configured bus, read-only."""

from __future__ import annotations

import argparse
import json

from controller import config as config_mod
from controller.buslock import BusLock
from controller.cli.common import service_client
from controller.drive.startup import factor_text, supported_modes_text
from controller.errors import CommunicationError
from controller.scan import Node, configured_odrives, scan
from controller.session import open_bus
from sim.runner import SimRunner


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scan", help="list every node on the bus (read-only)")
    p.add_argument("--json", action="store_true", help="print the nodes as JSON")
    p.set_defaults(func=_do_scan)


def _do_scan(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    client = service_client(cfg)
    if client is not None:  # motiond owns the bus: it scans (read-only, beside its loop)
        with client:
            client.wait_up_to(60.0)
            nodes = [Node(**n) for n in client.call("scan")["nodes"]]
    else:
        nodes = _scan_direct(cfg)
    if args.json:
        print(json.dumps({"nodes": [n.as_dict() for n in nodes]}, indent=2))
    else:
        for n in nodes:
            if n.profile == "odrive":
                print(f"odrive {n.node_id:2d}  {n.axis_state:<16} axis error {n.axis_error}")
                continue
            ident = ("" if n.vendor_id is None else
                     f"vendor 0x{n.vendor_id:08X} product 0x{n.product_code or 0:08X} "
                     f"revision 0x{n.revision or 0:08X} serial 0x{n.serial or 0:08X}")  # fmt: skip
            kind = "" if n.device_type is None else f"device type 0x{n.device_type:08X}"
            print(
                f"node {n.node_id:3d}  {n.nmt_state or '?':<16} {kind}  {ident}  "
                f"{n.name or ''}".rstrip()
            )
            if n.supported_modes is not None:
                print(f"          modes: {supported_modes_text(n.supported_modes)}")
            if n.factor_group:
                print(f"          factor group: {factor_text(dict(n.factor_group))}"
                      + (" (not 1:1: its positions are in its own units, set "
                         "counts_per_unit for them)" if n.scales else ""))  # fmt: skip
    if not nodes:
        raise CommunicationError(f"no node answered on {cfg.bus.interface}:{cfg.bus.channel} "
                                 "(check the bitrate, the wiring, the termination and the "
                                 "drives' power)")  # fmt: skip
    return 0


def _scan_direct(cfg: config_mod.Config) -> list[Node]:
    lock = BusLock(cfg, "motion scan")  # SDO replies would mix with a running controller's
    bus = open_bus(cfg)
    sim_bus = runner = None
    try:
        if cfg.simulator.enabled:  # the embedded virtual drives are what is on this bus
            sim_bus = open_bus(cfg)
            runner = SimRunner(sim_bus, cfg)
            runner.start()
        return scan(bus, exclude=frozenset({cfg.bus.master_node_id}),
                    odrives=configured_odrives(cfg))  # fmt: skip
    finally:
        if runner is not None:
            runner.stop()
        for b in (bus, sim_bus):
            if b is not None:
                b.shutdown()
        lock.release()
