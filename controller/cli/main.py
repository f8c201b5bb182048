"""Entry point of `motion`: parse the subcommand, run it, map errors to exit codes."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import traceback
from collections.abc import Sequence

from controller.cli import (
    check,
    feed,
    home,
    inject,
    move,
    plan,
    power,
    run,
    scan,
    serve,
    sim,
    status,
    stop,
    trace,
)
from controller.config import ConfigError
from controller.errors import MotionError
from controller.trajectory import PlanningError

SUBCOMMANDS = (move, stop, home, run, feed, status, power, inject, plan, trace, check, scan, sim,
               serve)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motion", description="CAN-bus servo motion controller (CiA 402 CSP)."
    )
    parser.add_argument(
        "--config",
        help="config file (default: $MOTION_CONFIG, ./config.toml, "
        "/etc/motion/config.toml, built-in)",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(subparsers)
    for sub in subparsers.choices.values():  # `motion move 10 --config C` as well
        if "--config" not in sub._option_string_actions:
            sub.add_argument("--config", default=argparse.SUPPRESS,
                             help="config file (as before the command)")  # fmt: skip
    return parser


class _Said(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        return f"{record.levelname.lower()}: {record.getMessage()}"


def _log_to_stderr() -> None:
    """Warnings and errors as ``warning: ...`` lines; an axis fault is left to the error the
    command ends with (it names the same fault: once is enough)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Said())
    handler.addFilter(lambda record: not getattr(record, "fault", False))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command != "serve" and not logging.getLogger().handlers:  # motiond logs its own way
        _log_to_stderr()
    try:
        code = args.func(args)
        sys.stdout.flush()  # here, where a reader that went away is still caught
    except (PlanningError, ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except MotionError as err:
        if args.debug:
            traceback.print_exc()
        print(f"error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `motion status | head`: the reader has all it wanted
        # What is still buffered would fail again at exit: point stdout at /dev/null.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except Exception as err:  # the last line of defence: say what broke, exit 1
        if args.debug:
            traceback.print_exc()
        print(f"error: internal: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
