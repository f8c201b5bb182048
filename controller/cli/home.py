"""`motion home [--axis A] [--method N] [--json]`: CiA 402 homing, by the drive itself.

Every axis by default, in `homing.sequence` order (equal numbers together, lower first).
Through motiond when it runs (the axes stay enabled and homed there); else direct mode, the
same requests in this process: the drives are brought up, homed and switched off again (the
drive keeps its homed position while powered; this controller's `homed` lasts as long as the
command). Exit 3 when a homing fails
or times out: the drive stopped and switched off, the message naming method, bits, position.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from controller import config as config_mod
from controller.cli.common import command_client
from controller.cli.move import Interrupted, _signals_interrupt
from controller.command import fault_error
from controller.drive.cia402_settings import HOMING_METHODS
from controller.errors import CommunicationError, DriveFault, InputError


def _method(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a homing method: {text!r}") from None
    if value not in HOMING_METHODS:
        raise argparse.ArgumentTypeError(f"{value} is not a CiA 402 homing method (1..37, or "
                                         "negative for the drive's own)")  # fmt: skip
    return value


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("home", help="home the axes (CiA 402 homing mode)")
    p.add_argument("--axis", help="only this axis (default: every axis, in homing.sequence)")
    p.add_argument("--method", type=_method, help="homing method (default: axis.homing.method)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--trace", metavar="FILE", help="record every frame via can.Logger "
                   "(direct mode; `motion trace FILE` reads it back)")  # fmt: skip
    p.set_defaults(func=_do_home)


def _do_home(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    names = [cfg.axis(args.axis).name] if args.axis else [a.name for a in cfg.axes]
    try:
        with _signals_interrupt(), command_client(cfg, names, args.trace) as client:
            if client.direct:  # brought up, homed, and switched off again
                client.call("enable")
            client.wait_up_to(sum(cfg.axis(n).homing.timeout_s for n in names) + 60.0)
            result = client.call("home", axis=args.axis, method=args.method)
    except Interrupted as err:
        print(f"error: interrupted ({signal.Signals(err.signum).name}): the homing was "
              "stopped, drives switched off", file=sys.stderr)  # fmt: skip
        raise SystemExit(128 + err.signum) from None
    _print(result, args.json)
    return _exit(result)


def _print(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for r in result["axes"]:
        where = "?" if r["position"] is None else f"{r['position']:.6g}"
        if r["outcome"] == "done":
            print(f"{r['axis']}: homed by method {r['method']} in {r['duration_s']:.3f} s, "
                  f"at {where} {r['unit']} (home = {r['offset']:g} {r['unit']})")  # fmt: skip
        else:
            print(f"{r['axis']}: homing by method {r['method']} {r['outcome']} after "
                  f"{r['duration_s']:.3f} s, at {where} {r['unit']}")  # fmt: skip


def _exit(result: dict) -> int:
    for r in result["axes"]:
        if r["outcome"] == "fault":
            raise fault_error(r["axis"], r.get("fault"), "home")
        if r["outcome"] == "refused":
            raise InputError(f"home axis {r['axis']}: {r.get('refused_why') or 'refused'}")
        if r["outcome"] == "timeout":
            raise CommunicationError(f"home axis {r['axis']}: no end within its timeout")
        if r["outcome"] != "done":
            raise DriveFault(f"home axis {r['axis']}: {r['outcome']}")
    return 0
