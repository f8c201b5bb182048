"""`motion plan TARGET`: plan a move offline (no bus) and show, export or plot it."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys

import numpy as np

from controller import config as config_mod
from controller import plans
from controller.cli.common import (
    PLOT_SUFFIXES,
    add_limit_options,
    finite_float,
    limits_from,
    output_path,
    positive_float,
)
from controller.errors import InputError
from controller.trajectory import State, Trajectory, plan_move

DEFAULT_STEP_S = 1e-3
MAX_CSV_SAMPLES = 1_000_000  # about 60 MB of CSV: more is a mistake, not a need


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plan", help="plan a move offline and print, export or plot it")
    p.add_argument("target", type=finite_float, help="target position (user units)")
    add_limit_options(p)
    p.add_argument("--from", dest="from_p", type=finite_float, default=0.0, help="start position")
    p.add_argument("--from-velocity", type=finite_float, default=0.0, help="start velocity")
    p.add_argument("--from-acceleration", type=finite_float, default=0.0, help="start accel")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--csv", metavar="FILE", help="write t, p, v, a, j samples to FILE")
    p.add_argument("--step", type=positive_float, metavar="S",
                   help=f"CSV sample step in seconds (default {DEFAULT_STEP_S:g}; at most "
                        f"{MAX_CSV_SAMPLES:,} samples)")  # fmt: skip
    p.add_argument(
        "--plot",
        metavar="FILE.png",
        help="plot p, v, a, j over time (.png, .svg or .pdf; matplotlib)",
    )
    p.set_defaults(func=_do_plan)


def _summary(traj: Trajectory, target: float) -> dict:
    # Exact peaks, not sampled ones: acceleration is piecewise linear (its extremes sit on
    # segment ends), velocity piecewise quadratic (on ends, or where a segment's a passes 0).
    ts, t0 = [0.0, traj.duration], 0.0
    for seg in traj.segments:
        ts.append(t0)
        if seg.jerk and 0.0 < -seg.a / seg.jerk < seg.duration:
            ts.append(t0 - seg.a / seg.jerk)
        t0 += seg.duration
    _p, v, a, _ = traj.sample(np.array(ts))
    return {
        "target": target,
        "duration_s": traj.duration,
        "peak_velocity": float(np.max(np.abs(v))),
        "peak_acceleration": float(np.max(np.abs(a))),
        "segments": [
            {"duration_s": s.duration, "jerk": s.jerk, "p": s.p, "v": s.v, "a": s.a}
            for s in traj.segments
        ],
    }


def _print_table(summary: dict, unit: str) -> None:
    print(
        f"move to {summary['target']:g} {unit}: {summary['duration_s']:.6f} s, "
        f"peak velocity {summary['peak_velocity']:.6g} {unit}/s, "
        f"peak acceleration {summary['peak_acceleration']:.6g} {unit}/s^2"
    )
    print(f"{'#':>2} {'duration s':>12} {'jerk':>12} {'p':>14} {'v':>12} {'a':>12}")
    for i, s in enumerate(summary["segments"]):
        print(
            f"{i:>2} {s['duration_s']:>12.6f} {s['jerk']:>12.5g} {s['p']:>14.6f} "
            f"{s['v']:>12.6g} {s['a']:>12.6g}"
        )


def csv_samples(traj: Trajectory, step_s: float) -> int:
    """How many rows a CSV at ``step_s`` has (InputError beyond MAX_CSV_SAMPLES)."""
    rows = math.floor(traj.duration / step_s) + 2
    if rows > MAX_CSV_SAMPLES:
        least = traj.duration / (MAX_CSV_SAMPLES - 2)
        raise InputError(f"--step {step_s:g} s gives {rows:.3g} samples over the plan's "
                         f"{traj.duration:.6g} s, more than {MAX_CSV_SAMPLES:,}: give --step "
                         f"{least:.2g} or more")  # fmt: skip
    return rows


def write_csv(traj: Trajectory, path: str, step_s: float) -> int:
    csv_samples(traj, step_s)
    ts = np.append(np.arange(0.0, traj.duration, step_s), traj.duration)  # the end included
    samples = traj.sample(ts)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "p", "v", "a", "j"])
        for k, t in enumerate(ts):
            w.writerow([f"{t:.9g}", *(f"{x:.12g}" for x in samples[:, k])])
    return len(ts)


def write_plot(traj: Trajectory, path: str, unit: str, title: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install 'motion-controller[plot]'") from None
    ts = np.linspace(0.0, traj.duration, 2000)
    samples = traj.sample(ts)
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 8))
    labels = [
        f"position ({unit})",
        f"velocity ({unit}/s)",
        f"accel ({unit}/s²)",
        f"jerk ({unit}/s³)",
    ]
    for ax, y, label in zip(axes, samples, labels, strict=True):
        ax.plot(ts, y, linewidth=1.5)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _do_plan(args: argparse.Namespace) -> int:
    if args.step is not None and not args.csv:
        raise InputError("--step is the CSV's sample step: give --csv FILE too")
    step_s = DEFAULT_STEP_S if args.step is None else args.step
    cfg = config_mod.load(args.config)
    axis = cfg.axis(args.axis)
    if args.csv:
        output_path("--csv", args.csv)
    if args.plot:
        output_path("--plot", args.plot, PLOT_SUFFIXES)
    limits = limits_from(args, axis, capped=False)
    start = State(args.from_p, args.from_velocity, args.from_acceleration)
    traj = plan_move(start, args.target, limits)
    if args.csv:
        csv_samples(traj, step_s)  # refused before anything is written
    summary = _summary(traj, args.target)
    try:
        plans.check_target(axis, args.target)
    except InputError as err:  # offline planning may go anywhere; a move may not
        print(f"note: {err}: `motion move {args.target:g}` would be refused",
              file=sys.stderr)  # fmt: skip
    if args.csv:
        rows = write_csv(traj, args.csv, step_s)
        print(f"wrote {rows} samples to {args.csv}", file=sys.stderr)
    if args.plot:
        title = (
            f"{args.from_p:g} -> {args.target:g} {axis.unit}  (vmax {limits.vmax:g}, "
            f"amax {limits.amax:g}, dmax {limits.decel:g}, jmax {limits.jmax:g})"
        )
        write_plot(traj, args.plot, axis.unit, title)
        print(f"wrote plot to {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_table(summary, axis.unit)
    return 0
