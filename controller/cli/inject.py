"""`motion inject FAULT`: rehearse a failure on the embedded simulator (through motiond)."""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import require_service
from sim.drive import FAULTS


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("inject", help="make the embedded virtual drive fail, to rehearse")
    p.add_argument("fault", choices=FAULTS, help="what fails ('clear' ends every injection)")
    p.add_argument("--axis", help="axis (default: the first)")
    p.set_defaults(func=_do_inject)


def _do_inject(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    with require_service(cfg, "inject") as client:
        r = client.call("inject", axis=args.axis, fault=args.fault)
    print(f"{r['axis']}: injected {r['injected']}")
    return 0
