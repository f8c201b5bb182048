"""`motion override PCT`, `motion pause`, `motion resume`: the feed override (``feed.py``) of
what motiond runs: every running move replanned on its path, 0 % a halt on the path."""

from __future__ import annotations

import argparse

from controller import config as config_mod
from controller.cli.common import finite_float, require_service
from controller.feed import MAX_OVERRIDE


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("override", help="set the feed override, 0..150 %% (through motiond)")
    p.add_argument("percent", type=finite_float,
                   help=f"0..{MAX_OVERRIDE * 100:g} (%%); 0 halts on the path")  # fmt: skip
    p.set_defaults(func=_do_feed, op="override")
    p = subparsers.add_parser("pause", help="halt every move on its path, holding it (motiond)")
    p.set_defaults(func=_do_feed, op="pause", percent=None)
    p = subparsers.add_parser("resume", help="go on after a pause at the override before it")
    p.set_defaults(func=_do_feed, op="resume", percent=None)


def _do_feed(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    with require_service(cfg, args.op) as client:
        r = client.call(args.op, percent=args.percent)
    print(f"feed override {r['override_pct']:g} %" + (" (paused)" if r["paused"] else ""))
    return 0
