"""`motion stop [--quick] [--axis A]`: stop (every axis by default) and wait until it stands."""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import require_service
from controller.command import fault_error


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("stop", help="jerk-limited stop (--quick: the drive's quick stop)")
    p.add_argument("--quick", action="store_true", help="the drive's quick stop (disables)")
    p.add_argument("--axis", help="only this axis (default: every axis)")
    p.set_defaults(func=_do_stop)


def _do_stop(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    with require_service(cfg, "stop") as client:
        stops = client.call("stop", axis=args.axis, quick=args.quick or None)["stops"]
        for s in stops:
            r = client.call("wait", seq=s["seq"], timeout_s=60.0)
            ax = r["axis"]
            print(f"{ax['name']}: stopped at {ax['commanded_position']:.6g} "
                  f"{ax.get('unit', '')} ({ax['state']})")  # fmt: skip
            if r["outcome"] == "fault" and r.get("fault"):
                raise fault_error(ax["name"], r["fault"])
    return 0
