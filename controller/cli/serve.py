"""`motion serve`: run motiond in the foreground (the same as the `motiond` command)."""

from __future__ import annotations

import argparse

from controller.service import main as service_main


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("serve", help="run the motiond service in the foreground")
    service_main.add_arguments(p)
    p.set_defaults(func=_do_serve)


def _do_serve(args: argparse.Namespace) -> int:
    return service_main.serve(args.config, args.socket, args.log_level, args.trace)
