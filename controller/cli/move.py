"""`motion move TARGET` and `motion jog V`: through motiond when it runs, else direct mode.

Direct mode runs its own control loop on the bus (and refuses while another controller owns
it). Either way Ctrl-C during a move or jog is a controlled (jerk-limited) stop, never an
abandoned axis, and the output, `--json` report and exit codes are the same.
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
from controller.cli.common import (
    add_limit_options,
    finite_float,
    limits_from,
    positive_float,
    service_client,
)
from controller.config import AxisConfig, Config
from controller.drive.cia402 import PowerState
from controller.errors import CommunicationError, DriveFault, InputError
from controller.service.client import Client
from controller.session import Session, merge_reports
from controller.trajectory import Limits, plan_move

START_TIMEOUT_S = 10.0


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("move", help="move an axis to TARGET (or axes: x=10 y=-5) and wait")
    p.add_argument("target", nargs="+", metavar="TARGET",
                   help="target position (user units), or AXIS=TARGET for each axis of a "
                        "coordinated move (all start and arrive together)")  # fmt: skip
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
        help="record every frame (.asc, .blf, .log, .csv, ...) via can.Logger (direct mode)",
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

    def show(self, name: str, unit: str, position: float | None, velocity: float | None,
             fraction: float | None) -> None:  # fmt: skip
        if not self.enabled or time.monotonic() - self._last < 0.1:
            return
        self._last = time.monotonic()
        pos = float("nan") if position is None else position
        vel = float("nan") if velocity is None else velocity
        pct = "" if fraction is None else f" {100 * min(1.0, max(0.0, fraction)):5.1f}%"
        sys.stderr.write(f"\r{name} {pos:12.4f} {unit}  v {vel:10.4f} {unit}/s{pct}   ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _print_report(report: dict, unit: str, as_json: bool) -> None:
    if as_json:
        print(json.dumps(report, indent=2))
        return
    if "axes" in report:  # a coordinated move: one line per axis
        for name in report["axes"]:
            _print_report({**report, "axis": name,
                           **{k: report[k][name] for k in ("target", "final_position",
                                                           "actual_position",
                                                           "max_following_error")}},
                          unit, False)  # fmt: skip
        return
    actual = report["actual_position"]
    print(f"{report['axis']}: at {report['final_position']:.6g} {unit} "
          f"(drive {'?' if actual is None else format(actual, '.6g')}) in "
          f"{report['planned_duration_s']:.3f} s, {report['cycles']} cycles, "
          f"{report['missed_deadlines']} missed, lateness p99 {report['lateness_us']['p99']} us, "
          f"max following error {report['max_following_error']:.4g} {unit}")  # fmt: skip


def _fault_error(axis_name: str, fault: dict) -> Exception:
    err = CommunicationError if fault.get("communication") else DriveFault
    return err(f"axis {axis_name}: {fault['message']}")


# -- the two commands --------------------------------------------------------------------------


def parse_targets(words: list[str]) -> float | dict[str, float]:
    """``["12.5"]`` -> 12.5; ``["x=10", "y=-5"]`` -> {"x": 10.0, "y": -5.0}."""
    if len(words) == 1 and "=" not in words[0]:
        return _number("TARGET", words[0])
    targets: dict[str, float] = {}
    for word in words:
        name, sep, value = word.partition("=")
        if not sep or not name:
            raise InputError(
                f"expected AXIS=TARGET, got {word!r} (one plain TARGET moves one axis)"
            )
        if name in targets:
            raise InputError(f"axis {name!r} given twice")
        targets[name] = _number(f"target of {name}", value)
    return targets


def _number(what: str, text: str) -> float:
    try:
        return finite_float(text)
    except argparse.ArgumentTypeError as err:
        raise InputError(f"{what}: {err}") from None


def _check_soft_limits(axis_cfg: AxisConfig, target: float) -> None:
    lo, hi = axis_cfg.soft_limits
    if not lo <= target <= hi:  # refused before the bus or the service is touched
        raise InputError(f"target {target:g} {axis_cfg.unit} is outside the soft "
                         f"limits [{lo:g}, {hi:g}] of axis {axis_cfg.name}")  # fmt: skip


def _do_move(args: argparse.Namespace) -> int:
    parsed = parse_targets(args.target)
    if isinstance(parsed, dict):
        if args.axis is not None:
            raise InputError("--axis and AXIS=TARGET do not go together")
        if len(parsed) > 1:
            return _do_move_sync(args, parsed)
        ((args.axis, parsed),) = parsed.items()
    args.target = parsed
    cfg, axis_cfg, limits = _prepare(args)
    if not args.relative:
        _check_soft_limits(axis_cfg, args.target)
    elif abs(args.target) > axis_cfg.soft_limits[1] - axis_cfg.soft_limits[0]:
        raise InputError(
            f"relative move {args.target:g} {axis_cfg.unit} cannot be reached from anywhere "
            f"within the soft limits of axis {axis_cfg.name}"
        )
    client = service_client(cfg)
    if client is not None:
        with client:
            given = client.call("move", axis=axis_cfg.name, target=args.target,
                                relative=args.relative or None,
                                **_limit_fields(args))  # fmt: skip
            return _follow_via_service(client, args, axis_cfg.unit, given)

    def start(axis: Axis) -> tuple[float, float]:
        target = (axis.cmd.p + args.target) if args.relative else args.target
        axis.check_target(target)  # rejected before anything moves
        planned = plan_move(axis.cmd, target, limits).duration
        axis.move(target, limits)
        return target, planned

    return _run_direct(args, cfg, axis_cfg, start)


def _do_move_sync(args: argparse.Namespace, targets: dict[str, float]) -> int:
    cfg = config_mod.load(args.config)
    axes = {name: cfg.axis(name) for name in targets}
    limits = {name: limits_from(args, a, capped=True) for name, a in axes.items()}
    if not args.relative:
        for name, a in axes.items():
            _check_soft_limits(a, targets[name])
    client = service_client(cfg)
    if client is not None:
        with client:
            given = client.call("move", targets=targets, relative=args.relative or None,
                                **_limit_fields(args))  # fmt: skip
            return _follow_via_service(client, args, next(iter(axes.values())).unit, given)
    return _run_direct_sync(args, cfg, targets, limits)


def _do_jog(args: argparse.Namespace) -> int:
    cfg, axis_cfg, limits = _prepare(args)
    if abs(args.velocity) > limits.vmax:
        raise InputError(f"jog velocity {args.velocity:g} exceeds vmax {limits.vmax:g} "
                         f"{axis_cfg.unit}/s")  # fmt: skip
    client = service_client(cfg)
    if client is not None:
        with client:
            given = client.call("jog", axis=axis_cfg.name, velocity=args.velocity,
                                **_limit_fields(args))  # fmt: skip
            return _follow_via_service(client, args, axis_cfg.unit, given)

    def start(axis: Axis) -> tuple[float, float]:
        axis.jog(args.velocity, limits)
        return axis.cmd.p, args.for_s or 0.0

    return _run_direct(args, cfg, axis_cfg, start)


def _prepare(args: argparse.Namespace) -> tuple[Config, AxisConfig, Limits]:
    cfg = config_mod.load(args.config)
    axis_cfg = cfg.axis(args.axis)
    return cfg, axis_cfg, limits_from(args, axis_cfg, capped=True)


def _limit_fields(args: argparse.Namespace) -> dict:
    return {n: getattr(args, n) for n in ("vmax", "amax", "dmax", "jmax")}


# -- through the service -----------------------------------------------------------------------


def _follow_via_service(client: Client, args: argparse.Namespace, unit: str,
                        given: dict) -> int:  # fmt: skip
    """Wait for the command the service took (one axis, or a coordinated move), with
    progress; Ctrl-C stops the axes of it under control."""
    if args.trace:
        print("warning: --trace records frames in direct mode only; the service owns the bus",
              file=sys.stderr)  # fmt: skip
    progress = _Progress(not args.json)
    axis = given.get("axis")  # None for a coordinated move: a stop then stops every axis
    seq, planned = given["seq"], given.get("planned_duration_s")
    for_s = getattr(args, "for_s", None)
    t0 = time.monotonic()
    try:
        while True:
            if for_s is not None and time.monotonic() - t0 >= for_s:
                seq = client.call("stop", axis=axis)["stops"][0]["seq"]
                for_s = None
            r = client.call("wait", seq=seq, timeout_s=0.1)
            if r["done"]:
                break
            ax = r["axis"] if "axis" in r else r["axes"][0]
            frac = (time.monotonic() - t0) / planned if planned else None
            progress.show(ax["name"], unit, ax["position"], ax["velocity"], frac)
    except KeyboardInterrupt:
        for stop in client.call("stop", axis=axis)["stops"]:
            client.call("wait", seq=stop["seq"], timeout_s=30.0)
        progress.done()
        print("error: interrupted: stopped under control", file=sys.stderr)
        return 130
    progress.done()
    report = r["report"]
    if axis is not None and given.get("target") is not None:
        report["target"] = given["target"]
    _print_report(report, unit, args.json)
    if r["outcome"] == "fault":
        fault = r.get("fault") or {"message": "fault"}
        raise _fault_error(fault.get("axis", axis or "?"), fault)
    if r["outcome"] in ("superseded", "refused"):
        what = f"axis {axis}: the {given['kind']}" if axis else "the coordinated move"
        raise DriveFault(f"{what} was {r['outcome']} by another command")
    return 0


# -- direct mode -------------------------------------------------------------------------------


def _run_direct(args: argparse.Namespace, cfg: Config, axis_cfg: AxisConfig, start) -> int:
    cfg = Config(cfg.bus, cfg.loop, cfg.service, (axis_cfg,), cfg.simulator, cfg.source)
    progress = _Progress(not args.json)
    with _trace(args.trace) as trace, Session(cfg, trace=trace) as session:
        (axis,) = _bring_up(session, [axis_cfg.name])
        target, planned = start(axis)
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
                progress.show(axis.name, axis.cfg.unit, axis.position, axis.cmd.v, frac)
                time.sleep(0.02)
        except KeyboardInterrupt:
            return _interrupted(session, [axis], progress)
        progress.done()
        session.wait(lambda: axis.view.following_error_counts == 0 or bool(axis.faults), 0.2)
        report = session.report(axis, target, planned)
        _finish(session, [axis])
    _print_report(report, axis.cfg.unit, args.json)
    _raise_fault(axis)
    return 0


def _raise_fault(axis: Axis) -> None:
    if axis.faults:
        f = axis.faults[-1]
        raise _fault_error(axis.name, {"message": f.message, "communication": f.communication})


def _bring_up(session: Session, names: list[str]) -> list[Axis]:
    """Start the loop, wait for the drives to come up; a drive already in fault stops here."""
    session.start()
    if not session.wait(session.ready, START_TIMEOUT_S):
        raise CommunicationError(f"the drives did not come up within {START_TIMEOUT_S:.0f} s")
    axes = [session.axis(n) for n in names]
    for a in axes:
        _raise_fault(a)
    return axes


def _interrupted(session: Session, axes: list[Axis], progress: _Progress) -> int:
    """Ctrl-C: a controlled stop of the axes, never an abandoned axis; exit 130."""
    for a in axes:
        a.stop()
    session.wait(lambda: not any(a.moving for a in axes) or any(a.faults for a in axes), 30.0)
    progress.done()
    print("error: interrupted: stopped under control", file=sys.stderr)
    _finish(session, axes)
    return 130


def _finish(session: Session, axes: list[Axis]) -> None:
    """Leave the drives disabled and quiet, so they do not fault when the SYNCs stop."""
    for a in axes:
        a.disable()
    session.wait(lambda: all(a.view.state != PowerState.OPERATION_ENABLED for a in axes), 1.0)


# -- coordinated moves -------------------------------------------------------------------------


def _run_direct_sync(args: argparse.Namespace, cfg: Config, targets: dict[str, float],
                     limits: dict[str, Limits]) -> int:  # fmt: skip
    progress = _Progress(not args.json)
    with _trace(args.trace) as trace, Session(cfg, trace=trace) as session:
        axes = _bring_up(session, list(targets))
        if args.relative:
            targets = {a.name: a.cmd.p + targets[a.name] for a in axes}
        planned = max(plan_move(a.cmd, targets[a.name], limits[a.name]).duration for a in axes)
        group = session.runtime.move_sync(targets, limits)
        t0 = time.monotonic()
        try:
            while session.runtime.group_outcome(group) is None or any(a.moving for a in axes):
                if session.error is not None:
                    raise CommunicationError(f"control loop died: {session.error}")
                a = axes[0]
                progress.show(
                    a.name,
                    a.cfg.unit,
                    a.position,
                    a.cmd.v,
                    (time.monotonic() - t0) / planned if planned else None,
                )
                time.sleep(0.02)
        except KeyboardInterrupt:
            return _interrupted(session, axes, progress)
        progress.done()
        session.wait(lambda: all(a.view.following_error_counts == 0 for a in axes), 0.2)
        report = merge_reports([session.report(a, targets[a.name], planned) for a in axes])
        outcome = session.runtime.group_outcome(group)  # before disabling supersedes it
        _finish(session, axes)
    _print_report(report, axes[0].cfg.unit, args.json)
    for a in axes:
        _raise_fault(a)
    if outcome != "done":
        raise DriveFault(f"the coordinated move ended: {outcome}")
    return 0
