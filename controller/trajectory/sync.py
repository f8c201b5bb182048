"""Multi-axis synchronization: every axis starts together and arrives together, each within
its own limits; phase-synchronized (one normalized profile, a straight path) where the start
allows, else time-synchronized (each axis stretched to the slowest).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Final

# (inputs checked once, here: plan_checked_move plans without checking them again)
from controller.trajectory.planner import (
    LeastMove,
    check_limits,
    check_state,
    plan_checked_move,
)
from controller.trajectory.profile import Trajectory
from controller.trajectory.ranges import limits_problem
from controller.trajectory.shapes import stop_velocity
from controller.trajectory.solver import POSITION_ULPS
from controller.trajectory.types import Limits, PlanningError, State, check_number

SYNC_MODES = ("phase", "time")


# Start velocities and accelerations along the line to within this (relative): a replan
# from a state on a straight-line move is on it to rounding.
_ON_LINE: Final = 1e-12


def sync_mode(starts: Sequence[State], sync: object = "phase",
              targets: Sequence[float] | None = None,
              limits: Limits | Sequence[Limits] | None = None) -> str:  # fmt: skip
    """The synchronization ``plan_sync`` gives these starts: "phase" (one normalized profile,
    a straight line) needs every axis at rest, or (given the ``targets``) moving along the
    line to them, and (given the ``limits``) a start the line's own limits can take;
    otherwise "time" (each axis its own profile, all arriving together)."""
    if _check_sync(sync) != "phase":
        return "time"
    states = [check_state(s) for s in starts]
    if targets is not None and len(targets) == len(states):
        ends = list(targets)
        start = line_start(states, ends)
        if start is None:
            return "time"
        if limits is not None:
            per_axis = _per_axis(limits, len(states))
            return "phase" if _line(states, ends, per_axis, start, (0.0, 0.0))[0] else "time"
        return "phase"
    return "phase" if _at_rest(states) else "time"


def _per_axis(limits: object, n: int) -> list[Limits]:
    per_axis = [limits] * n if isinstance(limits, Limits) else limits
    if not isinstance(per_axis, (list, tuple)) or len(per_axis) != n:
        raise PlanningError(f"{n} axes need one Limits or {n} of them, got {limits!r}")
    return [check_limits(lim) for lim in per_axis]


def line_limits(starts: list[State], targets: list[float], limits: list[Limits]) -> Limits | None:
    """The normalized profile's limits: the tightest of the axes' limits divided by their
    |d_i| (None when no axis moves). A PlanningError where the planner cannot plan with
    them (``ranges.limits_problem``: moves far smaller or larger than their limits)."""
    vmax = amax = dmax = jmax = math.inf
    if not len(starts) == len(targets) == len(limits):
        raise PlanningError(f"{len(starts)} starts, {len(targets)} targets and {len(limits)} "
                            "limits: one of each per axis")  # fmt: skip
    for i in range(len(starts)):  # (an index, see _longest)
        t, lim = targets[i], limits[i]
        p = starts[i].p
        if t != p:
            m = abs(t - p)
            vmax, amax = min(vmax, lim.vmax / m), min(amax, lim.amax / m)
            dmax, jmax = min(dmax, lim.decel / m), min(jmax, lim.jmax / m)
    if vmax == math.inf:  # no axis moves
        return None
    problem = limits_problem(vmax, amax, jmax, dmax)
    if problem is not None:
        raise PlanningError(f"the straight line's limits: {problem}")
    return Limits.checked(vmax, amax, jmax, dmax)


def _line(states: list[State], ends: list[float], limits: list[Limits],
          u_start: tuple[float, float],
          u_end: tuple[float, float]) -> tuple[bool, Limits | None]:  # fmt: skip
    """Whether the axes can move in phase from the line's start ``u_start`` to its end
    ``u_end`` (its limits plannable, the start and the end inside them, see
    ``_phase_limits``), and the line's limits (None: no axis moves)."""
    try:
        u = line_limits(states, ends, limits)
    except PlanningError:
        return False, None
    if u is None:
        return True, None
    in_phase = (_phase_limits(u, u_start) and abs(u_end[0]) <= u.vmax
                and abs(u_end[1]) <= min(u.amax, u.decel))  # fmt: skip
    return in_phase, u


def _phase_limits(u: Limits, u_start: tuple[float, float]) -> bool:
    """Whether the line (under ``u``, its ``line_limits``) can start where the axes are: u's
    start inside u's limits. Each axis may be inside its own while u is not (the line
    brakes at the jerk of the tightest axis, which may let another pass its vmax): then
    each axis keeps its own profile (time synchronization), inside its own limits."""
    u_v, u_a = u_start
    speeding_up = u_v * u_a > 0.0
    a_limit = u.amax if speeding_up else u.decel
    slack = 1.0 + 1e-9
    return (abs(u_a) <= a_limit * slack and abs(u_v) <= u.vmax * slack
            and abs(stop_velocity(u_v, u_a, u.jmax)) <= u.vmax * slack)  # fmt: skip


def _check_sync(sync: object) -> str:
    if not isinstance(sync, str) or sync not in SYNC_MODES:
        raise PlanningError(f"sync must be one of {', '.join(SYNC_MODES)}, got {sync!r}")
    return sync


def line_start(states: list[State], targets: list[float]) -> tuple[float, float] | None:
    """The normalized profile's start (u_v, u_a), or None if phase synchronization cannot
    be: at rest (0, 0); moving along the line to the targets, v_i = d_i u_v and
    a_i = d_i u_a with d_i = target_i - p_i (an axis that does not move stands still)."""
    if _at_rest(states):
        return 0.0, 0.0
    d = _distances(states, targets)
    lead = _longest(d)
    if d[lead] == 0.0:
        return None
    u_v, u_a = states[lead].v / d[lead], states[lead].a / d[lead]
    v_scale = _largest([s.v for s in states])
    a_scale = _largest([s.a for s in states])
    for i in range(len(d)):
        s, di, target = states[i], d[i], targets[i]
        # d_i carries the rounding of the positions it is the difference of.
        rounding = POSITION_ULPS * 2.0**-52 * max(max(abs(s.p), abs(target)), abs(di))
        if (abs(s.v - di * u_v) > _ON_LINE * v_scale + rounding * abs(u_v)
                or abs(s.a - di * u_a) > _ON_LINE * a_scale + rounding * abs(u_a)):  # fmt: skip
            return None
    return u_v, u_a


# (Loops, not max() or all() over a generator or max() with a key, and indices rather than
# zip(strict=True): those are the generic, boxed builtins in the compiled copy; and
# isinstance takes a tuple of types, as ``list | tuple`` builds a union object each call.)
def _longest(d: list[float]) -> int:
    """The index of the largest |d_i| (the first of equals)."""
    lead = 0
    for i in range(1, len(d)):
        if abs(d[i]) > abs(d[lead]):
            lead = i
    return lead


def _distances(states: list[State], targets: list[float]) -> list[float]:
    """d_i = target_i - p_i, one per axis."""
    if len(states) != len(targets):
        raise PlanningError(f"{len(states)} start states but {len(targets)} targets")
    return [targets[i] - states[i].p for i in range(len(states))]


def _at_rest(states: list[State]) -> bool:
    for s in states:  # noqa: SIM110 (a loop, see above)
        if s.v != 0.0 or s.a != 0.0:
            return False
    return True


def _largest(values: list[float]) -> float:
    """The largest |value| (0 for none)."""
    top = 0.0
    for x in values:
        top = max(top, abs(x))
    return top


def plan_sync(
    starts: object,
    targets: object,
    limits: object,
    sync: object = "phase",
    minimum_duration: object = None,
    target_velocities: object = None,
    target_accelerations: object = None,
) -> list[Trajectory]:
    """Moves for several axes that start together and arrive together at the earliest time.

    ``limits`` is one Limits for all axes or one per axis; each axis keeps its own.
    ``sync="phase"`` (from rest, or moving along the line to the targets): every axis
    follows one normalized profile, so the path is the straight segment from start to
    target; ``"time"`` (and phase from a start moving off the line, see ``sync_mode``): the
    faster axes are stretched by a slower cruise. ``sync`` may also be one mode per axis, as
    Ruckig's per-DoF synchronization: ``"none"`` plans that axis alone, in its own least
    time; the others are synchronized together (in phase if all of them say "phase").
    ``minimum_duration``: the synchronized axes take at least this long (the line's profile,
    or every axis, stretched to it). ``target_velocities`` and ``target_accelerations``
    (one per axis, 0 by default): the state each axis arrives in, moving; in phase only
    where they lie along the line too (v_i = d_i u_v for one u_v), else in time.

    >>> lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    >>> x, y = plan_sync([State(0.0), State(0.0)], [3.0, 4.0], lim)
    >>> [round(p / x.at(1.0)[0], 9) for p in (x.at(1.0)[0], y.at(1.0)[0])]
    [1.0, 1.333333333]
    """
    # Checked here, element by element (typed arguments would let the compiled planner
    # refuse a wrong type with a bare TypeError, or take True for 1.0).
    if not isinstance(starts, (list, tuple)) or not isinstance(targets, (list, tuple)):
        raise PlanningError(f"starts and targets must be lists, got {starts!r} and {targets!r}")
    if len(starts) != len(targets):
        raise PlanningError(f"{len(starts)} start states but {len(targets)} targets")
    n = len(starts)
    per_axis = _per_axis(limits, n)
    states = [check_state(s) for s in starts]
    ends = [check_number("target", t) for t in targets]
    modes = _per_axis_sync(sync, n)
    v_ends = _per_axis_numbers("target_velocities", target_velocities, n)
    a_ends = _per_axis_numbers("target_accelerations", target_accelerations, n)
    wanted = 0.0
    if minimum_duration is not None:
        wanted = check_number("minimum_duration", minimum_duration)
        if wanted < 0.0:
            raise PlanningError(f"minimum_duration {wanted!r} must be >= 0 s")
    if isinstance(sync, str):  # one mode for every axis (the common case)
        return _synchronized(states, ends, per_axis, sync == "phase", wanted, v_ends, a_ends)
    result: list[Trajectory | None] = [None] * n
    together = [i for i in range(n) if modes[i] != "none"]
    for i in range(n):
        if modes[i] == "none":
            result[i] = plan_checked_move(states[i], ends[i], per_axis[i], v_ends[i],
                                          a_ends[i], None)  # fmt: skip
    if together:
        phase = all(modes[i] == "phase" for i in together)
        planned = _synchronized([states[i] for i in together], [ends[i] for i in together],
                                [per_axis[i] for i in together], phase, wanted,
                                [v_ends[i] for i in together],
                                [a_ends[i] for i in together])  # fmt: skip
        for i, traj in zip(together, planned, strict=True):
            result[i] = traj
    return [traj for traj in result if traj is not None]


def _per_axis_sync(sync: object, n: int) -> list[str]:
    if isinstance(sync, str):
        return [_check_sync(sync)] * n
    if not isinstance(sync, (list, tuple)) or len(sync) != n:
        raise PlanningError(f"sync must be one of {', '.join(SYNC_MODES)} or {n} of them "
                            f"(or \"none\"), got {sync!r}")  # fmt: skip
    for mode in sync:
        if mode != "none":
            _check_sync(mode)
    return list(sync)


def _per_axis_numbers(name: str, values: object, n: int) -> list[float]:
    if values is None:
        return [0.0] * n
    if not isinstance(values, (list, tuple)) or len(values) != n:
        raise PlanningError(f"{name} must be a list of {n} numbers, got {values!r}")
    return [check_number(name, v) for v in values]


def _synchronized(states: list[State], ends: list[float], per_axis: list[Limits], phase: bool,
                  wanted: float, v_ends: list[float],
                  a_ends: list[float]) -> list[Trajectory]:  # fmt: skip
    """The axes that arrive together: in phase where the start, the end state and the line's
    limits allow it, else in time."""
    start = line_start(states, ends) if phase else None
    end = _line_end(states, ends, v_ends, a_ends) if start is not None else None
    if start is not None and end is not None:
        in_phase, u_limits = _line(states, ends, per_axis, start, end)
        if in_phase:
            return _phase_sync(states, ends, per_axis, u_limits, start, wanted, end)
    moves = [LeastMove(states[i], ends[i], per_axis[i], v_ends[i], a_ends[i])
             for i in range(len(states))]  # fmt: skip
    total_s = wanted
    for move in moves:
        total_s = max(total_s, move.duration)
    # Only the axes that set the time keep their least-time move: the others are slowed to
    # it from their own solve, and a Trajectory is built and checked once per axis.
    return [move.trajectory() if move.duration >= total_s * (1.0 - 1e-12)
            else move.slowed_to(total_s) for move in moves]  # fmt: skip


def _line_end(states: list[State], ends: list[float], v_ends: list[float],
              a_ends: list[float]) -> tuple[float, float] | None:  # fmt: skip
    """The normalized profile's end (u_v, u_a) when every axis arrives along the line
    (v_i = d_i u_v, a_i = d_i u_a), else None."""
    v_scale = _largest(v_ends)
    a_scale = _largest(a_ends)
    if v_scale == 0.0 and a_scale == 0.0:
        return 0.0, 0.0
    d = _distances(states, ends)
    lead = _longest(d)
    if d[lead] == 0.0:
        return None
    u = (v_ends[lead] / d[lead], a_ends[lead] / d[lead])
    for i in range(len(d)):
        di, v, a = d[i], v_ends[i], a_ends[i]
        if abs(v - di * u[0]) > _ON_LINE * v_scale or abs(a - di * u[1]) > _ON_LINE * a_scale:
            return None
    return u


def _phase_sync(starts: list[State], targets: list[float], limits: list[Limits],
                u_limits: Limits | None, u_start: tuple[float, float], wanted: float = 0.0,
                u_end: tuple[float, float] = (0.0, 0.0)) -> list[Trajectory]:  # fmt: skip
    """Straight-line moves: axis i at p_i + d_i u(t), with u going from 0 to 1 under the
    tightest of the axes' limits divided by their |d_i| (``u_limits``; speeding up is the
    same for u as for every axis, so amax and dmax map one to one), from u's own start (at
    rest, or moving along the line: ``u_start``, see ``line_start``)."""
    if u_limits is None:
        return [plan_checked_move(starts[i], targets[i], limits[i], 0.0, 0.0, None)
                for i in range(len(starts))]  # fmt: skip
    u_v, u_a = u_end
    line = plan_checked_move(State(0.0, *u_start), 1.0, u_limits, u_v, u_a, wanted)
    # Each axis's profile is the line's times d_i: its speed, acceleration (on the same side:
    # v a scales by d_i**2) and jerk are |d_i| times the line's, and its limits at least
    # |d_i| times the line's limits (their least over the axes). So the line's own check
    # (``bounded``, in plan_checked_move) is every axis's.
    out = []
    for i in range(len(starts)):
        s, di = starts[i], targets[i] - starts[i].p
        out.append(line.scaled((s.p, s.v, s.a), di, (targets[i], di * u_v, di * u_a)))
    return out
