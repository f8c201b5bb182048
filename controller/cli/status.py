"""`motion status [--json] [--watch]`: the axes and the loop, from motiond."""

from __future__ import annotations

import argparse
import json
import sys

from controller import config as config_mod
from controller.cli.common import finite_float, require_service

MIN_INTERVAL_S = 0.02  # what the service's subscription takes
MAX_INTERVAL_S = 3600.0
HEADER = f"{'axis':<6} {'drive (CiA 402)':<22} {'axis':<9} {'position':>16}  {'velocity':>12}"


def interval_s(text: str) -> float:
    """argparse type: a refresh interval the service takes (not silently another one)."""
    value = finite_float(text)
    if not MIN_INTERVAL_S <= value <= MAX_INTERVAL_S:
        raise argparse.ArgumentTypeError(f"must be {MIN_INTERVAL_S:g}..{MAX_INTERVAL_S:g} s, "
                                         f"got {text!r}")  # fmt: skip
    return value


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("status", help="show the axes and the loop (from motiond)")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    p.add_argument("--watch", action="store_true", help="live view until Ctrl-C")
    p.add_argument("--interval", type=interval_s, default=0.2, metavar="S",
                   help=f"--watch refresh in seconds ({MIN_INTERVAL_S:g}..{MAX_INTERVAL_S:g}, "
                        "default 0.2)")  # fmt: skip
    p.set_defaults(func=_do_status)


def format_status(status: dict) -> str:
    lines = []
    for a in status["axes"]:
        pos = "?" if a["position"] is None else f"{a['position']:.4f}"
        vel = "?" if a["velocity"] is None else f"{a['velocity']:.4f}"
        unit = a.get("unit", "")
        line = (
            f"{a['name']:<6} {a['state']:<22} {a.get('axis_state', ''):<9} "
            f"pos {pos:>12} {unit}  v {vel:>10} {unit}/s{'  homed' if a.get('homed') else ''}"
            f"{'  moving' if a['moving'] else ''}{'  paused' if a.get('paused') else ''}"
        )
        lines.append(line)
        lines += [f"       fault {f['code']}: {f['message']}" for f in a["faults"]]
    feed = status.get("feed", {"override_pct": 100.0, "paused": False})
    if feed["paused"] or feed["override_pct"] != 100.0:
        paused = " (paused: `motion resume` goes on)" if feed["paused"] else ""
        lines.append(f"feed override {feed['override_pct']:g} %{paused}")
    for p in status.get("programs", []):
        left = "" if p["time_left_s"] is None else f", {p['time_left_s']:.1f} s left"
        rep = f" (run {p['repetition']} of {p['repeat']})" if p["repeat"] > 1 else ""
        lines.append(f"program {p['program']}: step {p['step']} of {p['of']}{rep}{left}")
    loop = status["loop"]
    lat = loop["lateness_us"]
    lines.append(f"loop {loop['period_ms']:g} ms: {loop['cycles']} cycles, "
                 f"{loop['missed_deadlines']} missed, lateness p50/p99/max "
                 f"{lat['p50']}/{lat['p99']}/{lat['max']} us")  # fmt: skip
    return "\n".join(lines)


def _do_status(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    with require_service(cfg, "status") as client:
        if not args.watch:
            status = client.call("status")
            print(json.dumps(status, indent=2) if args.json else format_status(status))
            return 0
        tty = sys.stdout.isatty() and not args.json
        try:
            for status in client.events(args.interval):
                if args.json:
                    print(json.dumps(status), flush=True)
                elif tty:
                    sys.stdout.write(
                        f"\x1b[H\x1b[J{HEADER}\n{format_status(status)}\n"
                        f"(every {args.interval:g} s; Ctrl-C to quit)\n"
                    )
                    sys.stdout.flush()
                else:
                    print(format_status(status), flush=True)
        except KeyboardInterrupt:
            return 0
    return 0
