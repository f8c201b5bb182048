"""`motion enable`, `motion disable`, `motion reset`: the drives' power state, through motiond.

`reset` clears faults (the fault-reset edge, retried) and enables again; `disable` first
stops a moving axis under control.
"""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import require_service
from controller.cli.status import format_status

COMMANDS = {
    "enable": "enable the drive(s), holding where they stand",
    "disable": "stop under control, then switch the drive(s) off",
    "reset": "clear faults and enable again",
}


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    for name, text in COMMANDS.items():
        p = subparsers.add_parser(name, help=text)
        p.add_argument("--axis", help="only this axis (default: every axis)")
        p.set_defaults(func=_do_power, op=name)


def _do_power(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    with require_service(cfg, args.op) as client:
        print(format_status(client.call(args.op, axis=args.axis)))
    return 0
