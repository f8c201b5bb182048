"""`motion plan TARGET`: plan a move offline (no bus) and show, export or plot it."""

from __future__ import annotations

import argparse
import csv
import json
import sys

import numpy as np

from controller import config as config_mod
from controller.cli.common import add_limit_options, finite_float, limits_from, positive_float
from controller.errors import InputError
from controller.trajectory import State, Trajectory, plan_move


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plan", help="plan a move offline and print, export or plot it")
    p.add_argument("target", type=finite_float, help="target position (user units)")
    add_limit_options(p)
    p.add_argument("--from", dest="from_p", type=finite_float, default=0.0, help="start position")
    p.add_argument("--from-velocity", type=finite_float, default=0.0, help="start velocity")
    p.add_argument("--from-acceleration", type=finite_float, default=0.0, help="start accel")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--csv", metavar="FILE", help="write t, p, v, a, j samples to FILE")
    p.add_argument("--step", type=positive_float, default=1e-3, help="CSV sample step, s")
    p.add_argument("--plot", metavar="FILE.png", help="plot p, v, a, j over time (matplotlib)")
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


def write_csv(traj: Trajectory, path: str, step_s: float) -> int:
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
    cfg = config_mod.load(args.config)
    axis = cfg.axis(args.axis)
    limits = limits_from(args, axis, capped=False)
    start = State(args.from_p, args.from_velocity, args.from_acceleration)
    traj = plan_move(start, args.target, limits)
    summary = _summary(traj, args.target)
    if args.csv:
        rows = write_csv(traj, args.csv, args.step)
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
