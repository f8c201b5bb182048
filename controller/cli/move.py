"""`motion move TARGET` and `motion jog V`: direct mode, running their own control loop.

Ctrl-C during a move or jog is a controlled (jerk-limited) stop, never an abandoned axis.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import nullcontext

import can

from controller import config as config_mod
from controller.axis import Axis, AxisState
from controller.cli.common import add_limit_options, finite_float, limits_from, positive_float
from controller.errors import CommunicationError, DriveFault, InputError
from controller.session import Session
from controller.trajectory import plan_move

START_TIMEOUT_S = 10.0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("move", help="move an axis to TARGET and wait (direct mode)")
    p.add_argument("target", type=finite_float, help="target position (user units)")
    p.add_argument("--relative", action="store_true", help="TARGET is relative to the position")
    add_limit_options(p)
    _common(p)
    p.set_defaults(func=_do_move)
    j = subparsers.add_parser("jog", help="move at velocity V until Ctrl-C or --for SECONDS")
    j.add_argument("velocity", type=finite_float, help="velocity (user units/s, signed)")
    j.add_argument("--for", dest="for_s", type=positive_float, help="jog for this many seconds")
    add_limit_options(j)
    _common(j)
    j.set_defaults(func=_do_jog)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument(
        "--trace",
        metavar="FILE",
        help="record every frame (.asc, .blf, .log, .csv, ...) via can.Logger",
    )


def _trace(path: str | None):
    if not path:
        return nullcontext(None)
    try:
        return can.Logger(path)
    except (ValueError, OSError) as err:
        raise InputError(f"--trace {path!r}: {err}") from err


class _Progress:
    """A live progress line on a terminal (stderr), silent otherwise."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self._last = 0.0

    def show(self, axis: Axis, fraction: float | None) -> None:
        if not self.enabled or time.monotonic() - self._last < 0.1:
            return
        self._last = time.monotonic()
        pos = axis.position if axis.position is not None else float("nan")
        pct = "" if fraction is None else f" {100 * min(1.0, max(0.0, fraction)):5.1f}%"
        sys.stderr.write(f"\r{axis.name} {pos:12.4f} {axis.cfg.unit}  "
                         f"v {axis.cmd.v:10.4f} {axis.cfg.unit}/s{pct}   ")  # fmt: skip
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _start(session: Session) -> Axis:
    session.start()
    if not session.wait(session.ready, START_TIMEOUT_S):
        raise CommunicationError("the drive did not come up within "
                                 f"{START_TIMEOUT_S:.0f} s")  # fmt: skip
    return session.axis(session.cfg.axes[0].name)


def _raise_fault(axis: Axis) -> None:
    if axis.faults:
        f = axis.faults[-1]
        err = CommunicationError if f.communication else DriveFault
        raise err(f"axis {axis.name}: {f.message}")


def _report(session: Session, axis: Axis, target: float, planned_s: float) -> dict:
    stats = session.loop.stats
    return {
        "axis": axis.name,
        "target": target,
        "final_position": axis.cmd.p,
        "actual_position": axis.position,
        "planned_duration_s": planned_s,
        "cycles": stats.cycles,
        "missed_deadlines": stats.missed,
        "lateness_us": stats.lateness_us(),
        "work_us": stats.work_us(),
        "max_following_error": axis.max_following_error,
        "malformed_frames": session.runtime.malformed_frames,
        "faults": [f.as_dict() for f in axis.faults],
        "realtime": session.loop.realtime_status,
    }


def _finish(session: Session, axis: Axis) -> None:
    """Leave the drive disabled and quiet, so it does not fault when the SYNCs stop."""
    axis.disable()
    session.wait(lambda: axis.view.state.value != "OPERATION_ENABLED", 1.0)


def _run_motion(args: argparse.Namespace, start_motion, target_of, planned_of,
                precheck=None) -> int:  # fmt: skip
    cfg = config_mod.load(args.config)
    axis_cfg = cfg.axis(args.axis)
    limits = limits_from(args, axis_cfg, capped=True)
    if precheck is not None:
        precheck(axis_cfg, limits)  # bad input is refused before the bus is even opened
    cfg = config_mod.Config(cfg.bus, cfg.loop, cfg.service, (axis_cfg,), cfg.simulator, cfg.source)
    progress = _Progress(not args.json)
    with _trace(args.trace) as trace, Session(cfg, trace=trace) as session:
        axis = _start(session)
        _raise_fault(axis)
        target = target_of(axis)
        planned = planned_of(axis, target, limits)
        start_motion(axis, target, limits)
        deadline = None if getattr(args, "for_s", None) is None else time.monotonic() + args.for_s
        t0 = time.monotonic()
        try:
            session.wait(lambda: axis.state == AxisState.MOVING or bool(axis.faults), 1.0)
            while axis.state in (AxisState.MOVING, AxisState.STOPPING):
                if session.error is not None:
                    raise CommunicationError(f"control loop died: {session.error}")
                if deadline is not None and time.monotonic() >= deadline:
                    axis.stop()
                    deadline = None
                frac = (time.monotonic() - t0) / planned if planned else None
                progress.show(axis, frac)
                time.sleep(0.02)
        except KeyboardInterrupt:
            axis.stop()
            session.wait(lambda: axis.state != AxisState.STOPPING or bool(axis.faults), 30.0)
            progress.done()
            print("error: interrupted: axis stopped under control", file=sys.stderr)
            _finish(session, axis)
            return 130
        progress.done()
        session.wait(lambda: axis.view.following_error_counts == 0 or bool(axis.faults), 0.2)
        report = _report(session, axis, target, planned)
        _finish(session, axis)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{axis.name}: at {report['final_position']:.6g} {axis.cfg.unit} "
              f"(drive {report['actual_position']:.6g}) in {report['planned_duration_s']:.3f} s, "
              f"{report['cycles']} cycles, {report['missed_deadlines']} missed, lateness p99 "
              f"{report['lateness_us']['p99']} us, max following error "
              f"{report['max_following_error']:.4g} {axis.cfg.unit}")  # fmt: skip
    _raise_fault(axis)
    return 0


def _do_move(args: argparse.Namespace) -> int:
    def target_of(axis: Axis) -> float:
        return (axis.cmd.p + args.target) if args.relative else args.target

    def planned_of(axis: Axis, target: float, limits) -> float:
        axis.check_target(target)  # rejected before anything moves
        return plan_move(axis.cmd, target, limits).duration

    def precheck(axis_cfg, limits) -> None:
        lo, hi = axis_cfg.soft_limits
        if not args.relative and not lo <= args.target <= hi:
            raise InputError(f"target {args.target:g} {axis_cfg.unit} is outside the soft "
                             f"limits [{lo:g}, {hi:g}] of axis {axis_cfg.name}")  # fmt: skip

    return _run_motion(args, lambda ax, t, lim: ax.move(t, lim), target_of, planned_of, precheck)


def _do_jog(args: argparse.Namespace) -> int:
    def planned_of(axis: Axis, target: float, limits) -> float:
        return args.for_s or 0.0  # velocity already checked by precheck

    def precheck(axis_cfg, limits) -> None:
        if abs(args.velocity) > limits.vmax:
            raise InputError(f"jog velocity {args.velocity:g} exceeds vmax {limits.vmax:g} "
                             f"{axis_cfg.unit}/s")  # fmt: skip

    return _run_motion(args, lambda ax, t, lim: ax.jog(args.velocity, lim),
                       lambda ax: ax.cmd.p, planned_of, precheck)  # fmt: skip
