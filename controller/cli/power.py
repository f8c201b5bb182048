"""`motion enable`, `motion disable`, `motion reset`: the drives' power state, through motiond.

`reset` clears faults (the fault-reset edge, retried) and enables again; `disable` first
stops a moving axis under control. Without motiond, `reset` runs by itself (direct mode): it
clears a fault the drives were found in (over SDO, before anything is configured) and leaves
them switched off.
"""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import require_service, service_client
from controller.cli.status import format_status
from controller.config import Config
from controller.errors import CommunicationError
from controller.machine import Machine, raise_fault
from controller.session import Session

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
    names = [cfg.axis(axis).name] if axis else [a.name for a in cfg.axes]
    cfg = cfg.only(names)
    with Session(cfg, enable=False) as session, Machine(session) as machine:
        machine.start()
        axes = list(session.runtime.axes.values())
        for a in axes:
            a.reset(enable=False)
        done = session.wait_for(lambda: all(not a.busy for a in axes), 10.0)
        print(format_status(session.status()))
        for a in axes:
            raise_fault(a)
        if not done:
            raise CommunicationError("the reset was not confirmed within 10 s")
    return 0
