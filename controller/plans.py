"""The plans an axis accepts: inside its configured limits from wherever it is, and inside its
soft limits over the whole path, not only at the target.

A command may lower the limits (``--dmax 10``). From a state those lower limits cannot hold
(moving faster than the new vmax, accelerating harder than the new amax, or so hard that the
new jerk cannot end it below the new vmax), the planner alone would brake at the command's
jerk and run far past the axis's own limits; here the axis is first brought within them at
its configured limits (a braking phase, as Ruckig does from states outside its limits), and
the command's limits hold from there on. Then the whole path is checked against the soft
limits: a move that would leave them (a moving start with a low dmax) is refused, naming
where it would go, and nothing changes. Outside the soft limits (enabled out there), a path
may only come back: never further out than where it starts.

Units: user units and seconds, as the axis config.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence

from controller.config import AxisConfig
from controller.errors import InputError
from controller.guard import POSITION_SLACK_COUNTS
from controller.trajectory import (
    Limits,
    PlanningError,
    State,
    Trajectory,
    line_limits,
    line_start,
    plan_move,
    plan_sync,
    plan_velocity,
    sync_mode,
)

REL_TOLERANCE = 1e-9  # a start this close to a limit is inside it (the planner's rounding)


def check_target(cfg: AxisConfig, target: float) -> None:
    """An absolute target must lie inside the soft limits (InputError naming them)."""
    lo, hi = cfg.soft_limits
    if not lo <= target <= hi:
        raise InputError(f"target {target:.10g} {cfg.unit} is outside the soft limits "
                         f"[{lo:g}, {hi:g}] of axis {cfg.name}")  # fmt: skip


def check_distance(cfg: AxisConfig, distance: float) -> None:
    """A relative move no longer than the soft limits' span: reachable from somewhere."""
    if abs(distance) > cfg.soft_limits[1] - cfg.soft_limits[0]:
        raise InputError(f"relative move {distance:g} {cfg.unit} cannot be reached from "
                         f"anywhere within the soft limits of axis {cfg.name}")  # fmt: skip


def check_jog(cfg: AxisConfig, velocity: float, limits: Limits) -> None:
    """A jog no faster than the limits' vmax, whose own limits the planner can use."""
    if abs(velocity) > limits.vmax:
        raise InputError(f"jog velocity {velocity:g} {cfg.unit}/s exceeds vmax "
                         f"{limits.vmax:g} {cfg.unit}/s")  # fmt: skip
    if velocity != 0.0:
        _jog_limits(velocity, limits)


def _jog_limits(velocity: float, limits: Limits) -> Limits:
    return Limits(vmax=abs(velocity), amax=limits.amax, jmax=limits.jmax, dmax=limits.decel)


def move(start: State, target: float, limits: Limits, cfg: AxisConfig,
         period_s: float | None = None) -> Trajectory:  # fmt: skip
    """The move from ``start`` to ``target`` under ``limits`` (the axis's own, or lower),
    braked into them first if it must be; InputError if its path leaves the soft limits.
    ``period_s``: it lasts a whole number of loop periods (``whole_cycles``)."""
    traj = within(start, limits, cfg,
                  lambda s, at_least: plan_move(s, target, limits, minimum_duration=at_least),
                  period_s)  # fmt: skip
    check_path(traj, start, cfg, f"move to {target:.10g} {cfg.unit}")
    return traj


def jog(start: State, velocity: float, limits: Limits, cfg: AxisConfig) -> Trajectory:
    """A jog at ``velocity``: a move to the soft limit it heads for, under ``limits`` with
    vmax = |velocity|. Refused (InputError) outside the soft limits, heading further out."""
    lo, hi = cfg.soft_limits
    edge = hi if velocity > 0 else lo
    if (edge - start.p) * velocity < 0.0:
        raise InputError(f"axis {cfg.name} is at {start.p:.6g} {cfg.unit}, outside its soft "
                         f"limits [{lo:g}, {hi:g}] {cfg.unit}: only motion back inside is "
                         "accepted")  # fmt: skip
    jog_limits = _jog_limits(velocity, limits)
    traj = within(start, jog_limits, cfg, lambda s, _: plan_move(s, edge, jog_limits))
    check_path(traj, start, cfg, f"jog at {velocity:g} {cfg.unit}/s")
    return traj


def sync(starts: Sequence[State], targets: Sequence[float], limits: Sequence[Limits],
         cfgs: Sequence[AxisConfig], mode: str,
         period_s: float | None = None) -> list[Trajectory]:  # fmt: skip
    """A coordinated move (plan_sync): refused if an axis moves beyond its command's limits
    (braking one first would break the synchronization) or a path leaves the soft limits.
    ``period_s``: it lasts a whole number of loop periods, every axis ending in one cycle."""
    for start, lim, cfg in zip(starts, limits, cfgs, strict=True):
        if outside(start, lim):
            raise InputError(f"axis {cfg.name} moves at {start.v:.6g} {cfg.unit}/s, "
                             f"{start.a:.6g} {cfg.unit}/s^2: beyond the limits of this "
                             "coordinated move; stop it first, or keep its limits")  # fmt: skip
    trajs = plan_sync(list(starts), list(targets), list(limits), mode)
    if period_s is not None and trajs:
        total_s = whole_cycles(trajs[0].duration, period_s)
        if total_s > trajs[0].duration:
            with contextlib.suppress(PlanningError):  # else the least time (see whole_cycles)
                trajs = plan_sync(list(starts), list(targets), list(limits), mode, total_s)
    for traj, start, target, cfg in zip(trajs, starts, targets, cfgs, strict=True):
        check_path(traj, start, cfg, f"coordinated move to {target:.10g} {cfg.unit}")
    return trajs


def scaled(limits: Limits, k: float, own: Limits) -> Limits:
    """``limits`` under a feed override ``k`` (> 0): velocity by k, acceleration by k^2, jerk
    by k^3, so the same path runs k times as fast; above 1, never beyond the axis's ``own``."""
    return Limits(vmax=min(limits.vmax * k, own.vmax), amax=min(limits.amax * k**2, own.amax),
                  dmax=min(limits.decel * k**2, own.decel),
                  jmax=min(limits.jmax * k**3, own.jmax))  # fmt: skip


def line(starts: Sequence[State], targets: Sequence[float], limits: Sequence[Limits],
         cfgs: Sequence[AxisConfig], mode: str = "phase") -> list[Trajectory]:  # fmt: skip
    """The rest of a coordinated move from where its axes are now, under new ``limits``: on
    its straight line (``mode="phase"``, the axes on it), braked along the line at the axes'
    own limits first if the new ones cannot hold from here, so it never leaves the line;
    else time-synchronized. InputError if it cannot be planned."""
    starts, targets = list(starts), list(targets)
    u = line_start(starts, targets) if mode == "phase" else None
    own = line_limits(starts, targets, [c.limits for c in cfgs])
    new = line_limits(starts, targets, list(limits))
    if u is None or own is None or new is None or not outside(State(0.0, *u), new):
        return sync(starts, targets, limits, cfgs, sync_mode(starts, mode, targets, list(limits)))
    brakes = _along(starts, targets, _brake_into(State(0.0, *u), new, own))
    ends = [State(*b.end[:2]) for b in brakes]
    rest = sync(ends, targets, limits, cfgs, "phase")
    return [b.then(r) for b, r in zip(brakes, rest, strict=True)]


def line_stop(starts: Sequence[State], targets: Sequence[float],
              cfgs: Sequence[AxisConfig]) -> list[Trajectory]:  # fmt: skip
    """A coordinated move's axes brought to rest on its line, at their own limits: the
    shortest stop that keeps the path (it ends before the targets, which the move itself
    reaches at lower or equal limits). Each axis alone where they are not on one line."""
    starts, targets = list(starts), list(targets)
    u = line_start(starts, targets)
    own = line_limits(starts, targets, [c.limits for c in cfgs])
    if u is None or own is None:
        return [plan_velocity(s, 0.0, c.limits) for s, c in zip(starts, cfgs, strict=True)]
    return _along(starts, targets, plan_velocity(State(0.0, *u), 0.0, own))


def _along(starts: list[State], targets: list[float], u: Trajectory) -> list[Trajectory]:
    """The normalized profile ``u`` (0 here, 1 at the targets) as each axis's trajectory."""
    u_p, u_v, u_a = u.end
    return [u.scaled((s.p, s.v, s.a), t - s.p, (s.p + u_p * (t - s.p), u_v * (t - s.p),
                                                 u_a * (t - s.p)))
            for s, t in zip(starts, targets, strict=True)]  # fmt: skip


def outside(state: State, limits: Limits) -> bool:
    """Whether ``limits`` cannot hold from ``state``: |v| above vmax, |a| above amax (speeding
    up) or dmax, or an acceleration that, brought to 0 at full jerk, ends above vmax."""
    v, a = state.v, state.a
    k = 1.0 + REL_TOLERANCE
    a_limit = limits.amax if a * v > 0.0 else limits.decel
    settled = _settled(v, a, limits.jmax)
    return abs(v) > limits.vmax * k or abs(a) > a_limit * k or abs(settled) > limits.vmax * k


def _settled(v: float, a: float, jmax: float) -> float:
    """The velocity where ``a`` is brought to 0 at full jerk."""
    return v + a * abs(a) / (2.0 * jmax)


def _brake_into(state: State, limits: Limits, own: Limits) -> Trajectory:
    """From a state ``limits`` cannot hold, into them at the ``own`` (larger) limits: a = 0,
    |v| within the new vmax, as close to where the own jerk would settle it."""
    settled = _settled(state.v, state.a, own.jmax)
    return plan_velocity(state, max(-limits.vmax, min(limits.vmax, settled)), own)


def within(start: State, limits: Limits, cfg: AxisConfig,
           plan: Callable[[State, float | None], Trajectory],
           period_s: float | None = None) -> Trajectory:  # fmt: skip
    """``plan(start, None)``, or, from a start ``limits`` cannot hold, a braking phase at the
    axis's own limits into them (a = 0, |v| within the new vmax) and then ``plan`` from
    there. ``period_s``: the whole lasts a whole number of periods (``plan``'s second
    argument: how long its part must take at least)."""
    brake: Trajectory | None = None
    if outside(start, limits):
        brake = _brake_into(start, limits, cfg.limits)
        p, v_end, _ = brake.end
        start = State(p, v_end, 0.0)
    traj = plan(start, None)
    if period_s is not None:
        lead_s = 0.0 if brake is None else brake.duration
        total_s = whole_cycles(lead_s + traj.duration, period_s)
        if total_s - lead_s > traj.duration:
            with contextlib.suppress(PlanningError):  # else the least time (see whole_cycles)
                slower = plan(start, total_s - lead_s)
                (lo, hi), (slow_lo, slow_hi) = traj.extent(), slower.extent()
                slack = POSITION_SLACK_COUNTS / cfg.counts_per_unit
                if lo - slack <= slow_lo and slow_hi <= hi + slack:  # no further than it goes
                    traj = slower
    return traj if brake is None else brake.then(traj)


def whole_cycles(duration_s: float, period_s: float) -> float:
    """``duration_s`` rounded up to a whole number of loop periods, so that a move's last
    setpoint is its target exactly, at a cycle, and the axes of a coordinated move end in
    the same cycle (Ruckig's discrete durations). Where the planner cannot take exactly
    that long, the least time stands: the target is then commanded in the first cycle
    after the profile's end."""
    cycles = math.ceil(duration_s / period_s - 1e-9)
    return max(cycles, 0) * period_s


def check_path(traj: Trajectory, start: State, cfg: AxisConfig, what: str) -> None:
    """InputError if ``traj`` passes outside the soft limits (from outside them: further out
    than ``start``), naming how far it would go."""
    lo, hi = cfg.soft_limits
    slack = POSITION_SLACK_COUNTS / cfg.counts_per_unit
    low, high = traj.extent()
    allowed_lo, allowed_hi = min(lo, start.p) - slack, max(hi, start.p) + slack
    if allowed_lo <= low and high <= allowed_hi:
        return
    worst = low if low < allowed_lo else high
    moving = (f"; moving at {start.v:.6g} {cfg.unit}/s, it cannot slow down sooner under "
              "these limits" if start.v != 0.0 else "")  # fmt: skip
    raise InputError(f"axis {cfg.name}: {what} refused: its path reaches {worst:.6g} "
                     f"{cfg.unit}, outside the soft limits [{lo:g}, {hi:g}] {cfg.unit}"
                     f"{moving}; nothing changed")  # fmt: skip
