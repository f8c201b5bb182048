"""`motion run FILE [--repeat N] [--json] [--trace FILE]`: run a motion program (``program.py``),
through motiond when it runs, else in direct mode; step i of n shown as it goes."""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from controller import config as config_mod
from controller import program
from controller.cli.common import command_client
from controller.cli.move import _signals_interrupt
from controller.errors import DriveFault, InputError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run a motion program (TOML or JSON steps)")
    p.add_argument("file", help='the program: [[step]] tables (TOML) or {"step": [...]} (JSON)')
    p.add_argument("--repeat", type=int, metavar="N", help="run it N times (default: its own)")
    p.add_argument("--json", action="store_true", help="print the program's report as JSON")
    p.add_argument("--trace", metavar="FILE", help="record every CAN frame (direct mode)")
    p.set_defaults(func=_do_run)


def load(path: str) -> dict:
    """A program file as a document (TOML, or JSON by its suffix); InputError if unreadable."""
    try:
        text = Path(path).read_text()
    except OSError as err:
        raise InputError(f"cannot read the program {path!r}: {err.strerror}") from None
    try:
        raw = json.loads(text) if path.endswith(".json") else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as err:
        raise InputError(f"{path}: not valid {'JSON' if path.endswith('.json') else 'TOML'}: "
                         f"{err}") from None  # fmt: skip
    if not isinstance(raw, dict):
        raise InputError(f"{path}: a program is an object with a list of steps")
    return raw


def _do_run(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    raw = load(args.file)
    if args.repeat is not None and not 1 <= args.repeat <= program.MAX_REPEAT:
        raise InputError(f"--repeat must be in 1..{program.MAX_REPEAT}, got {args.repeat}")
    prog = program.parse(raw, cfg)  # refused here, before the bus is touched
    names = sorted({a for s in prog.steps for a in (*s.targets, *s.axes)})
    with _signals_interrupt(), command_client(cfg, names, args.trace) as client:
        if client.direct:
            client.call("enable")
        given = client.call("run", program=raw, repeat=args.repeat)
        try:
            result = _follow(client, given, args.json)
        except KeyboardInterrupt:
            for stop in client.call("stop")["stops"]:
                client.call("wait", seq=stop["seq"], timeout_s=30.0)
            result = client.call("wait", program=given["program"], timeout_s=5.0)
            _print(result, args.json)
            print("error: interrupted: the program's axes stopped under control",
                  file=sys.stderr)  # fmt: skip
            return 130
    _print(result, args.json)
    if result["outcome"] == "refused":
        raise InputError(f"program step {result['step']}: {result['error']}")
    if result["outcome"] != "done":
        raise DriveFault(f"program ended in step {result['step']}: {result['outcome']}")
    return 0


def _follow(client: Any, given: dict, as_json: bool) -> dict:
    shown = None
    while True:
        result = client.call("wait", program=given["program"], timeout_s=0.2)
        where = (result["repetition"], result["step"])
        if not as_json and where != shown and not result["done"]:
            shown = where
            rep = f" (run {where[0]} of {result['repeat']})" if result["repeat"] > 1 else ""
            print(f"step {where[1]} of {result['of']}{rep}", file=sys.stderr, flush=True)
        if result["done"]:
            return result


def _print(result: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(result, indent=2))
        return
    for r in result["reports"]:
        report = r.get("report") or {}
        where = report.get("actual_position")
        shown = "" if where is None else f", drive at {where}"
        if r.get("passed_on_the_way"):  # (the run's report is its last step's)
            shown = ", passed on the way"
        blended = " (blended)" if r.get("blended") else ""
        print(f"step {r['step']} {r['kind']}{blended}: {r['outcome']}{shown}")
    print(f"program: {result['outcome']}"
          + (f" ({result['error']})" if result.get("error") else ""))  # fmt: skip
