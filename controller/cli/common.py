"""Argument helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import math

from controller.config import AxisConfig
from controller.errors import InputError
from controller.trajectory import Limits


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


def add_limit_options(parser: argparse.ArgumentParser) -> None:
    for name, what in (("vmax", "velocity"), ("amax", "acceleration"),
                       ("dmax", "deceleration"), ("jmax", "jerk")):  # fmt: skip
        parser.add_argument(
            f"--{name}", type=positive_float, help=f"max {what} (units/s^n; default: axis config)"
        )
    parser.add_argument("--axis", help="axis name (default: the first axis)")


def limits_from(args: argparse.Namespace, axis: AxisConfig, *, capped: bool) -> Limits:
    """The axis limits with any --vmax/--amax/--dmax/--jmax overrides.

    ``capped``: per-move limits may lower the axis limits, never raise them.
    """
    values = {}
    for name in ("vmax", "amax", "dmax", "jmax"):
        axis_value = getattr(axis, name)
        given = getattr(args, name, None)
        if given is None:
            values[name] = axis_value
        elif capped and given > axis_value:
            raise InputError(
                f"--{name} {given:g} exceeds the axis {axis.name!r} limit "
                f"{axis_value:g} {axis.unit}"
            )
        else:
            values[name] = given
    return Limits(values["vmax"], values["amax"], values["jmax"], values["dmax"])
