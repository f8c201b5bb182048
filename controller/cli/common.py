"""Argument helpers shared by the subcommands, and the client every command talks to."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Iterator
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import can

from controller.busload import check_bus_load
from controller.config import AxisConfig, Config
from controller.errors import CommunicationError, InputError
from controller.service.client import Client
from controller.trajectory import LIMIT_NAMES, Limits


def finite_float(text: str) -> float:
    """argparse type: a finite number (NaN and infinity are refused with a clear message)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def output_path(option: str, path: str, suffixes: tuple[str, ...] | None = None) -> Path:
    """``path`` for ``option`` to write, checked before any work is done: its directory
    exists and is writable, its suffix is one of ``suffixes``; else InputError (exit 2)."""
    out = Path(path)
    if suffixes is not None and out.suffix.lower() not in suffixes:
        *most, last = suffixes
        kinds = f"{', '.join(most)} or {last}" if most else last
        raise InputError(f"{option} {path}: give a {kinds} file")
    where = out.parent if str(out.parent) else Path(".")
    if not where.is_dir():
        raise InputError(f"{option} {path}: the directory {str(where)!r} does not exist")
    if out.is_dir():
        raise InputError(f"{option} {path}: is a directory, not a file")
    if not os.access(where, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise InputError(f"{option} {path}: not writable by this user")
    return out


def add_limit_options(parser: argparse.ArgumentParser) -> None:
    for name, what, per in (("vmax", "velocity", "/s"), ("amax", "acceleration", "/s^2"),
                            ("dmax", "deceleration", "/s^2"),
                            ("jmax", "jerk", "/s^3")):  # fmt: skip
        parser.add_argument(f"--{name}", type=positive_float, metavar="V",
                            help=f"max {what}, in the axis's unit{per} (default: the "
                                 f"axis's {name})")  # fmt: skip
    parser.add_argument("--axis", help="axis name (default: the first axis)")


def limits_from(args: argparse.Namespace, axis: AxisConfig, *, capped: bool) -> Limits:
    """The axis limits with any --vmax/--amax/--dmax/--jmax.

    ``capped``: per-move limits may lower the axis limits, never raise them (offline
    planning is free to explore higher ones).
    """
    given = {n: getattr(args, n, None) for n in LIMIT_NAMES}
    if capped:
        return axis.capped_limits(**given)

    def pick(name: str, axis_value: float) -> float:
        value = given[name]
        return axis_value if value is None else value

    return Limits(**{n: pick(n, getattr(axis, n)) for n in LIMIT_NAMES})


def service_client(cfg: Config) -> Client | None:
    """A connection to motiond if it runs (the CLI is then its client), else None."""
    return Client.if_running(cfg.service.socket)


def open_trace(path: str | None):
    """A can.Logger writing every frame to ``path`` (its suffix picks the format), or none."""
    if not path:
        return nullcontext(None)
    output_path("--trace", path)
    try:
        return can.Logger(path)
    except (ValueError, OSError) as err:
        raise InputError(f"--trace {path!r}: {err}") from err


@contextlib.contextmanager
def command_client(cfg: Config, names: list[str], trace_path: str | None = None) -> Iterator[Any]:
    """The client a command talks to: motiond's if it runs (``--trace`` is then its own:
    said), else direct mode's, over a loop of this process for the axes ``names``; the same
    requests and replies either way."""
    client = service_client(cfg)
    if client is not None:
        if trace_path:
            print("warning: --trace records frames in direct mode only; the service owns the "
                  "bus (motiond --trace records them there)", file=sys.stderr)  # fmt: skip
        with client:
            yield client
        return
    from controller.direct import DirectClient  # the loop, the bus and the simulator

    check_bus_load(cfg)  # every configured drive may be on the bus, not just these
    with open_trace(trace_path) as trace, DirectClient(cfg.only(names), trace) as direct:
        yield direct


def require_service(cfg: Config, command: str) -> Client:
    client = service_client(cfg)
    if client is None:
        raise CommunicationError(
            f"`motion {command}` needs motiond, and none is serving on {cfg.service.socket} "
            "(start it with `motiond` or `systemctl start motiond`)"
        )
    return client
