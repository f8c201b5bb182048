"""`motion move TARGET` and `motion jog V`: through motiond when it runs, else direct mode; one
code path either way (``cli/common.command_client``).

Direct mode runs its own control loop on the bus (and refuses while another controller owns
it), serving the same requests as motiond (``controller.direct``): the drives are read before
anything is written, the command is checked (a dry run) before any is enabled, and every way
out (the end, an error, Ctrl-C, SIGTERM, SIGHUP) stops the axes under control and switches
the drives off. Ctrl-C is a controlled stop in both modes: it ends a jog (exit 0, with its
report), and cuts a move short (it prints where the axis stood, exit 130).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import time
from collections.abc import Iterator
from typing import Any

from controller import config as config_mod
from controller import plans
from controller.cli.common import (
    add_limit_options,
    command_client,
    finite_float,
    limits_from,
    positive_float,
)
from controller.command import fault_error
from controller.config import AxisConfig, Config
from controller.errors import DriveFault, InputError
from controller.trajectory import LIMIT_NAMES, Limits


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("move", help="move an axis to TARGET (or axes: x=10 y=-5) and wait")
    p.add_argument("target", nargs="+", metavar="TARGET",
                   help="target position (user units), or AXIS=TARGET for each axis of a "
                        "coordinated move (all start and arrive together)")  # fmt: skip
    p.add_argument("--relative", action="store_true", help="TARGET is relative to the position")
    p.add_argument("--sync", choices=("phase", "time"), default="phase",
                   help="coordinated moves: phase (a straight line, from rest or moving "
                        "along it; the default) or time (each axis its own profile, arriving "
                        "together)")  # fmt: skip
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
        for one in _per_axis(report):
            _print_report(one, unit, False)
        return
    actual, target, final = report["actual_position"], report["target"], report["final_position"]
    outcome = report.get("outcome", "done")
    off_by = report.get("off_by")
    if report.get("reached"):
        where = f"at {final:.6g} {unit}"
    elif target is None:  # a jog
        where = f"stopped at {final:.6g} {unit}" + ("" if outcome == "done" else f" ({outcome})")
    elif outcome == "done" and off_by is not None:  # planned there, the drive is not
        where = (f"NOT at the target {target:.6g} {unit}: the drive is {abs(off_by):.6g} {unit} "
                 f"off (position window {report.get('position_window', 0):g} {unit})")  # fmt: skip
    else:
        where = f"stopped at {final:.6g} {unit}, not at the target {target:.6g} ({outcome})"
    ran, planned = report.get("ran_s"), report.get("planned_duration_s")
    when = f"after {ran:.3f} s" if ran is not None else ""
    if planned:
        when += f" (planned {planned:.3f} s)"
    print(f"{report['axis']}: {where} (drive {'?' if actual is None else format(actual, '.6g')})"
          f" {when}, {report['cycles']} cycles, {report['missed_deadlines']} missed, lateness "
          f"p99 {report['lateness_us']['p99']} us, max following error "
          f"{report['max_following_error']:.4g} {unit}")  # fmt: skip


def missed_target(report: dict) -> str | None:
    """Why a move that ran to its end is not done: the drive is not at the target (its
    position outside the window when the move settled), or None."""
    if "axes" in report:
        misses = [missed_target(one) for one in _per_axis(report)]
        return "; ".join(m for m in misses if m) or None
    if report.get("target") is None or report.get("reached") or report.get("off_by") is None:
        return None
    return (f"axis {report['axis']}: the drive is {abs(report['off_by']):.6g} off the target "
            f"{report['target']:.6g} (position window {report.get('position_window', 0):g}) "
            "when the move ended: it did not get there")  # fmt: skip


def _per_axis(report: dict) -> list[dict]:
    """A coordinated move's report as one report per axis."""
    per_axis = ("target", "final_position", "actual_position", "max_following_error", "off_by")
    single = {k: v for k, v in report.items() if k != "axes"}
    return [{**single, "axis": n, **{k: report[k][n] for k in per_axis},
             "reached": report["reached_axes"][n]} for n in report["axes"]]  # fmt: skip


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


def _do_move(args: argparse.Namespace) -> int:
    parsed = parse_targets(args.target)
    if isinstance(parsed, dict):
        if args.axis is not None:
            raise InputError("--axis and AXIS=TARGET do not go together")
        if len(parsed) > 1:
            return _do_move_sync(args, parsed)
        ((args.axis, parsed),) = parsed.items()
    cfg, axis_cfg, _limits = _prepare(args)
    _check_before_the_bus(axis_cfg, parsed, args.relative)
    fields = {"axis": axis_cfg.name, "target": parsed, "relative": args.relative or None,
              **_limit_fields(args)}  # fmt: skip
    return _run(args, cfg, [axis_cfg.name], "move", fields, axis_cfg.unit)


def _do_move_sync(args: argparse.Namespace, targets: dict[str, float]) -> int:
    cfg = config_mod.load(args.config)
    axes = {name: cfg.axis(name) for name in targets}
    for name, a in axes.items():
        limits_from(args, a, capped=True)
        _check_before_the_bus(a, targets[name], args.relative)
    fields = {"targets": targets, "relative": args.relative or None, "sync": args.sync,
              **_limit_fields(args)}  # fmt: skip
    return _run(args, cfg, list(targets), "move", fields, next(iter(axes.values())).unit)


def _check_before_the_bus(axis_cfg: AxisConfig, target: float, relative: bool) -> None:
    """What can be refused before the drive is touched (exit 2, nothing sent): the rules the
    axis applies when it takes the command, those that need no drive."""
    if relative:
        plans.check_distance(axis_cfg, target)
    else:
        plans.check_target(axis_cfg, target)


def _do_jog(args: argparse.Namespace) -> int:
    cfg, axis_cfg, limits = _prepare(args)
    plans.check_jog(axis_cfg, args.velocity, limits)
    # --for is kept by the axis itself: it ends on time whatever becomes of this process.
    fields = {"axis": axis_cfg.name, "velocity": args.velocity, "for_s": args.for_s,
              **_limit_fields(args)}  # fmt: skip
    return _run(args, cfg, [axis_cfg.name], "jog", fields, axis_cfg.unit)


def _prepare(args: argparse.Namespace) -> tuple[Config, AxisConfig, Limits]:
    cfg = config_mod.load(args.config)
    axis_cfg = cfg.axis(args.axis)
    return cfg, axis_cfg, limits_from(args, axis_cfg, capped=True)


def _limit_fields(args: argparse.Namespace) -> dict:
    return {n: getattr(args, n) for n in LIMIT_NAMES}


# -- the one path ------------------------------------------------------------------------------


def _run(args: argparse.Namespace, cfg: Config, names: list[str], op: str, fields: dict,
         unit: str) -> int:  # fmt: skip
    """Give command ``op`` and follow it to its end, through motiond or in direct mode: in
    direct mode it is checked (a dry run) before anything is enabled, then the axes are."""
    with _signals_interrupt(), command_client(cfg, names, args.trace) as client:
        if client.direct:
            client.call(op, dry_run=True, **fields)  # refused here: nothing was written
            client.call("enable")
        given = client.call(op, **fields)
        _say_before(given, cfg, unit)
        code = _follow(client, args, unit, given)
        if code == 0 and given["kind"] == "jog" and args.for_s is None:
            _say_at_the_soft_limit(client.call("status"), cfg, given["axis"])
        return code


LONG_MOVE_S = 60.0  # a move planned longer than this is said before it starts


def _say_before(given: dict, cfg: Config, unit: str) -> None:
    """What a person would want to know before a command runs: that it does nothing (already
    there), or that it will take long at these limits."""
    planned = given.get("planned_duration_s")
    if given["kind"] == "move" and planned == 0.0:
        where = given.get("target")
        what = "every axis is" if where is None else f"axis {given['axis']} is"
        shown = "" if where is None else f" {where:.6g} {unit}"
        print(f"note: {what} already at the target{shown}: nothing to move", file=sys.stderr)
    elif planned is not None and planned > LONG_MOVE_S:
        print(f"note: this {given['kind']} takes {_duration_text(planned)} at these limits "
              "(Ctrl-C stops it under control)", file=sys.stderr)  # fmt: skip


def _duration_text(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _say_at_the_soft_limit(status: dict, cfg: Config, name: str) -> None:
    """A jog ends by itself only at a soft limit: say so (else it looks like it just stopped)."""
    axis = cfg.axis(name)
    here = next(a for a in status["axes"] if a["name"] == name)["commanded_position"]
    lo, hi = axis.soft_limits
    for edge, which in ((lo, "lower"), (hi, "upper")):
        if abs(here - edge) <= 1e-6 * (hi - lo):
            print(f"note: the jog stopped at the {which} soft limit {edge:g} {axis.unit} of "
                  f"axis {name}", file=sys.stderr)  # fmt: skip


def _follow(client: Any, args: argparse.Namespace, unit: str, given: dict) -> int:
    """Wait for the command taken (one axis, or a coordinated move), with progress; Ctrl-C
    stops its axes under control. Its report, and the exit code of how it ended."""
    progress = _Progress(not args.json)
    axis = given.get("axis")  # None for a coordinated move: a stop then stops every axis
    seq, planned = given["seq"], given.get("planned_duration_s")
    t0 = time.monotonic()
    try:
        while True:
            r = client.call("wait", seq=seq, timeout_s=0.1)
            if r["done"]:
                break
            ax = r["axis"] if "axis" in r else r["axes"][0]
            frac = (time.monotonic() - t0) / planned if planned else None
            progress.show(ax["name"], unit, ax["position"], ax["velocity"], frac)
    except KeyboardInterrupt as err:
        return _interrupted(client, args, unit, given, progress, err)
    progress.done()
    report = r["report"]
    if axis is not None and given.get("target") is not None:
        report["target"] = given["target"]
    _print_report(report, unit, args.json)
    if r["outcome"] == "fault":
        fault = r.get("fault")
        raise fault_error((fault or {}).get("axis", axis or "?"), fault)
    if r["outcome"] in ("superseded", "refused"):
        what = f"axis {axis}: the {given['kind']}" if axis else "the coordinated move"
        why = f" ({r['axis'].get('refused_why')})" if r["outcome"] == "refused" and axis else ""
        raise DriveFault(f"{what} was {r['outcome']} by another command{why}")
    missed = missed_target(report)
    if missed is not None:
        raise DriveFault(missed)
    return 0


def _interrupted(client: Any, args: argparse.Namespace, unit: str, given: dict,
                 progress: _Progress, err: KeyboardInterrupt) -> int:  # fmt: skip
    """Ctrl-C (or SIGTERM, SIGHUP): a controlled stop, reported from where the axis stood.
    It is how a jog ends (exit 0); a move cut short exits 128 + the signal's number."""
    stops = client.call("stop", axis=given.get("axis"))["stops"]
    stopped = [client.call("wait", seq=stop["seq"], timeout_s=30.0) for stop in stops]
    progress.done()
    jog = given["kind"] == "jog"
    if given.get("axis") is None:  # a coordinated move: its own report, of every axis
        moved = client.call("wait", seq=given["seq"], timeout_s=30.0)
        report = moved.get("report")
    else:
        report = stopped[0].get("report") if stopped else None
        if report is not None:
            report = {**report, "target": given.get("target")}
    if report is not None:
        _print_report({**report, "outcome": "done" if jog else "interrupted"}, unit, args.json)
    if jog:
        return 0
    signum = getattr(err, "signum", signal.SIGINT)
    print(f"error: interrupted ({signal.Signals(signum).name}): stopped under control",
          file=sys.stderr)  # fmt: skip
    return 128 + signum


class Interrupted(KeyboardInterrupt):
    """SIGINT, SIGTERM or SIGHUP during a command: a controlled stop follows."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP end a command as Ctrl-C does: stop, switch off (direct mode), exit
    128 + the signal's number. (The machine's shutdown is not cut short by a second one.)"""

    def handler(signum: int, _frame: object) -> None:
        raise Interrupted(signum)

    signums = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {n: signal.signal(n, handler) for n in signums}
    try:
        yield
    finally:
        for n, h in old.items():
            signal.signal(n, h)
