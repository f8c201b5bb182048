"""`motion enable`, `motion disable`, `motion reset`: the drives' power state, through motiond.

`reset` clears faults (the fault-reset edge, retried) and enables again; `disable` first
stops a moving axis under control. Without motiond, `reset` runs by itself (direct mode): it
clears a fault the drives were found in (over SDO, before anything is configured) and leaves
them switched off.
"""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import command_client, require_service, service_client
from controller.cli.status import format_status
from controller.config import Config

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
    if args.op == "reset" and service_client(cfg) is None:
        return _reset_direct(cfg, args.axis)
    with require_service(cfg, args.op) as client:
        print(format_status(client.call(args.op, axis=args.axis)))
    return 0


def _reset_direct(cfg: Config, axis: str | None) -> int:
    """Without motiond: clear the fault a drive was found in (over SDO, nothing configured)
    and leave it switched off, by the same reset motiond does."""
    names = [cfg.axis(axis).name] if axis else [a.name for a in cfg.axes]
    with command_client(cfg, names) as client:
        print(format_status(client.call("reset", axis=axis, enable=False)))
    return 0
