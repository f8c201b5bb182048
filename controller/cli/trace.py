"""`motion trace FILE`: read a recorded trace back, check it against the axes' limits, plot it.

Any python-can log (ours from `--trace`, or a candump of another master on the same drives).
Exit 0 when the run stayed within every limit, 3 when not (each violation listed), 2 for a
file that cannot be read or holds no frames of the configured nodes.
"""

from __future__ import annotations

import argparse
import json
import sys

from controller import config as config_mod
from controller.cli.common import PLOT_SUFFIXES, output_path, positive_float
from controller.service.api import finite
from controller.trace.analysis import TraceReport, analyse

VIOLATIONS_SHOWN = 50  # in the text output; --json has them all


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("trace", help="check (and plot) a recorded CAN trace")
    p.add_argument("file", help="a python-can log: .asc, .blf, .log, .csv, .trc, ...")
    p.add_argument("--config", dest="trace_config", metavar="C",
                   help="the config the run used (default: as for every command)")  # fmt: skip
    p.add_argument("--axis", help="only this axis")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--plot", metavar="OUT", help="plot it to OUT.png or OUT.svg (matplotlib)")
    p.add_argument("--max-sync-gap-ms", type=positive_float, metavar="MS",
                   help="a longer SYNC gap is a violation (default: 5 loop periods)")  # fmt: skip
    p.set_defaults(func=_do_trace)


def _do_trace(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.trace_config or args.config)
    names = None if args.axis is None else [cfg.axis(args.axis).name]
    gap_s = None if args.max_sync_gap_ms is None else args.max_sync_gap_ms / 1e3
    if args.plot:
        output_path("--plot", args.plot, PLOT_SUFFIXES)
    report = analyse(args.file, cfg, names, gap_s)
    if args.plot:
        from controller.trace.plot import write_plot

        write_plot(report, cfg, args.plot)
        print(f"wrote plot to {args.plot}", file=sys.stderr)
    if args.json:  # strict JSON: a figure that is not a number (no samples) is null
        print(json.dumps(finite(report.summary), indent=2, allow_nan=False))
    else:
        _print(report)
    return 0 if report.summary["ok"] else 3


def _fmt(stats: dict | None, unit: str) -> str:
    if stats is None:
        return "-"
    return f"p50 {stats['p50']:.4g} / p99 {stats['p99']:.4g} / max {stats['max']:.4g} {unit}"


def _print(report: TraceReport) -> None:
    s = report.summary
    load = s["bus_load_percent"]
    print(f"{report.path}: {s['frames']} frames over {s['duration_s']:.3f} s, "
          f"bus load {'-' if load is None else f'{load:.1f}%'}, "
          f"{s['malformed_frames']} malformed")  # fmt: skip
    sync = s["sync"]
    if sync:
        print(f"SYNC: {sync['frames']} frames, period median {sync['period_median_ms']:.4g} ms "
              f"(configured {s['period_ms']:g}), deviation p99 "
              f"{sync['deviation_p99_ms']:.3g} ms, longest gap {sync['longest_gap_ms']:.3g} ms "
              f"at {sync['longest_gap_at_s']:.3f} s")  # fmt: skip
    for e in s["events"]:
        print(f"  {e['t_s']:9.3f} s  {e['text']}")
    for a in s["axes"]:
        u = a["unit"]
        print(f"axis {a['name']} (node {a['node']}): {a['setpoints']} setpoints, "
              f"{a['feedback']} feedback frames")  # fmt: skip
        st = a["setpoint_stream"]
        if st:
            acc = st["acceleration"]
            print(f"  setpoints: velocity max {st['velocity']['max']:.6g} (vmax "
                  f"{st['velocity']['limit']:g}) {u}/s; acceleration max "
                  f"{acc['max_speeding_up']:.6g} speeding up (amax {acc['amax']:g}), "
                  f"{acc['max_slowing_down']:.6g} slowing down (dmax {acc['dmax']:g}) {u}/s^2; "
                  f"jerk max {st['jerk']['max']:.6g} (jmax {st['jerk']['limit']:g}, "
                  f"quantization {st['jerk']['quantization']:.3g}) {u}/s^3")  # fmt: skip
        fe = a["following_error"]
        print(f"  following error: command - actual {_fmt(fe['command_minus_actual'], u)}; "
              f"the drive's {_fmt(fe['drive'], u)}")  # fmt: skip
        states = " -> ".join(f"{x['state']} ({x['t_s']:.3f} s)" for x in a["states"])
        print(f"  states: {states or '-'}")
        for e in a["events"]:
            print(f"  {e['t_s']:9.3f} s  {e['text']}")
    violations = s["violations"]
    if not violations:
        print("ok: within every limit")
        return
    print(f"{len(violations)} violations:")
    for v in violations[:VIOLATIONS_SHOWN]:
        print(f"  {v['t_s']:9.3f} s  {v['axis'] or 'bus'}: {v['kind']}: {v['message']}")
    if len(violations) > VIOLATIONS_SHOWN:
        print(f"  ... and {len(violations) - VIOLATIONS_SHOWN} more (--json lists them all)")
