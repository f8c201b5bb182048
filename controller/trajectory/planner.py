"""Time-optimal planning of one axis, the public entry points: point-to-point moves (the least
time, ``solver.py``; or a given time, by a slower cruise or lowered limits, skipping the
durations no move can take) and speed changes. Multi-axis synchronization is ``sync.py``.

Every public function checks its inputs itself, so a wrong value is a PlanningError naming
it, compiled or not.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Final, NamedTuple

from controller.trajectory.profile import Trajectory
from controller.trajectory.shapes import (
    Pieces,
    duration,
    integrate,
    stop_velocity,
    transition,
)
from controller.trajectory.solver import (
    END_TOL,
    LANDING_SCAN,
    ROOT_ITERATIONS,
    MoveSolver,
    Normalized,
    Region,
    bisect_edge,
    normalized,
    peak_speed,
    solve_bracketed,
    solver_for,
)
from controller.trajectory.types import Limits, PlanningError, State, check_number

# The longest plan accepted: any a float can represent (as Ruckig). A move of years is the
# user's to ask for; only a duration that overflowed (inf, NaN) is no plan.
MAX_DURATION_S: Final = sys.float_info.max


def check_state(start: object) -> State:
    if isinstance(start, State):
        return start
    if isinstance(start, (tuple, list)) and 1 <= len(start) <= 3:
        return State(*start)
    raise PlanningError(f"start must be a State(p, v, a), got {start!r}")


def check_limits(limits: object) -> Limits:
    if not isinstance(limits, Limits):
        raise PlanningError(f"limits must be a Limits, got {limits!r}")
    return limits


def bounded(traj: Trajectory, limits: Limits, start: State) -> Trajectory:
    """``traj`` if a machine can run it: a duration within MAX_DURATION_S, and no segment
    beyond a limit (see ``_beyond``)."""
    if not traj.duration <= MAX_DURATION_S:  # also NaN
        raise PlanningError(
            f"the plan would take {traj.duration:.3g} s, longer than a number can say: "
            "the limits are too low for this move"
        )
    why = _beyond(traj, limits, start)
    if why is not None:
        raise PlanningError(f"internal: the plan would pass a limit ({why}); refused, nothing "
                            "was sent (a bug: please report it with the command)")  # fmt: skip
    return traj


# A plan may pass a limit by this much (relative) and be rounding, not a planning error.
_LIMIT_SLACK: Final = 1e-7


def _beyond(traj: Trajectory, limits: Limits, start: State) -> str | None:
    """Which limit a segment of ``traj`` passes, or None: the last check before a plan is
    returned, whatever produced it (amax speeding up, dmax slowing down; a start beyond a
    limit may only come back toward it: its own acceleration, and the speed braking it at
    full jerk reaches, are the bound)."""
    v_top, up_top, down_top, j_top = traj.peaks()
    slack = 1.0 + _LIMIT_SLACK
    v0, a0 = start.v, start.a
    vmax, amax, decel, jmax = limits.vmax, limits.amax, limits.decel, limits.jmax
    braked = abs(stop_velocity(v0, a0, jmax))
    v_lim = max(max(vmax, abs(v0)), braked) * slack
    if j_top > jmax * slack:
        return f"jerk {j_top:.6g} beyond jmax {jmax:.6g}"
    if up_top > max(amax, abs(a0)) * slack:
        return f"acceleration {up_top:.6g} speeding up, beyond amax {amax:.6g}"
    if down_top > max(decel, abs(a0)) * slack:
        return f"acceleration {down_top:.6g} slowing down, beyond dmax {decel:.6g}"
    if v_top > v_lim:
        return f"velocity {v_top:.6g} beyond vmax {vmax:.6g}"
    return None


def _check_target_state(v_end: float, a_end: float, limits: Limits) -> None:
    """A target state a move can arrive in: its velocity within vmax, its acceleration
    within the limits (the lower of amax and dmax: which one binds depends on how the axis
    arrives), and not one that can only be reached through a speed above vmax (arriving
    with a slowing the axis, it came from a faster speed: at least v + a**2 / 2 jmax)."""
    vmax = limits.vmax
    if abs(v_end) > vmax:
        raise PlanningError(f"target_velocity {v_end!r} exceeds vmax {vmax!r}")
    if a_end == 0.0:
        return
    a_limit = min(limits.amax, limits.decel)
    if abs(a_end) > a_limit:
        raise PlanningError(f"target_acceleration {a_end!r} exceeds {a_limit!r} (the lower "
                            "of amax and dmax)")  # fmt: skip
    before = v_end - a_end * abs(a_end) / (2.0 * limits.jmax)
    if abs(before) > vmax:
        raise PlanningError(f"target_velocity {v_end!r} with target_acceleration {a_end!r} "
                            f"can only be reached from {before:.6g}, beyond vmax "
                            f"{vmax!r}")  # fmt: skip


# The public functions take any object and check it themselves (a PlanningError naming the
# bad value): the compiled planner (native.py) would otherwise refuse a wrong type with a
# bare TypeError before the check could name it.


def plan_move(start: object, target: object, limits: object, target_velocity: object = 0.0,
              target_acceleration: object = 0.0,
              minimum_duration: object = None) -> Trajectory:  # fmt: skip
    """The least-time trajectory from ``start`` to the state (``target``,
    ``target_velocity``, ``target_acceleration``); after the end it goes on at that velocity
    and acceleration. ``minimum_duration``: take at least this long (by a slower cruise;
    with a = 0 at the target only).

    >>> lim = Limits(vmax=2.0, amax=1.0, jmax=1.0)
    >>> traj = plan_move(State(0.0), 10.0, lim)
    >>> round(traj.duration, 6)
    8.0
    >>> fly = plan_move(State(0.0), 10.0, lim, target_velocity=1.0)
    >>> round(fly.at(fly.duration)[1], 9), round(fly.at(fly.duration)[0], 9)
    (1.0, 10.0)
    """
    wanted = None
    if minimum_duration is not None:
        wanted = check_number("minimum_duration", minimum_duration)
        if wanted < 0.0:
            raise PlanningError(f"minimum_duration {wanted!r} must be >= 0 s")
    return plan_checked_move(
        check_state(start),
        check_number("target", target),
        check_limits(limits),
        check_number("target_velocity", target_velocity),
        check_number("target_acceleration", target_acceleration),
        wanted,
    )


def plan_checked_move(start: State, target: float, limits: Limits, v_end: float, a_end: float,
                      wanted: float | None) -> Trajectory:  # fmt: skip
    """``plan_move`` of inputs its caller has checked (``wanted``: the minimum duration)."""
    move = LeastMove(start, target, limits, v_end, a_end)
    traj = move.trajectory()
    if wanted is None or wanted <= traj.duration:
        return traj
    return move.slowed_to(wanted)


class LeastMove:
    """The least-time move of one axis to a target state (inputs checked by the caller, the
    target state here), solved once: its ``duration``, then its Trajectory, or the same move
    slowed to take longer, from that one solve (a synchronized move solves every axis, and
    builds and checks a Trajectory only of the one it keeps)."""

    __slots__ = ("a_end", "duration", "limits", "n", "pieces", "solver", "start", "target",
                 "v_end")  # fmt: skip

    def __init__(self, start: State, target: float, limits: Limits, v_end: float,
                 a_end: float) -> None:  # fmt: skip
        _check_target_state(v_end, a_end, limits)
        self.start, self.target, self.limits = start, target, limits
        self.v_end, self.a_end = v_end, a_end
        self.n: Normalized | None = None
        self.solver: MoveSolver | None = None
        self.pieces: Pieces = []
        self.duration = 0.0  # s, summed as the Trajectory sums it
        if target == start.p and start.v == v_end == 0.0 and start.a == a_end == 0.0:
            return  # already there, at rest
        self.n, self.solver = solver_for(start, target, limits, v_end, a_end)
        self.pieces = self.n.to_user(self.solver.solve())
        for t, _j in self.pieces:
            self.duration += t

    def trajectory(self) -> Trajectory:
        """The least-time move, checked (``bounded``)."""
        s, n = self.start, self.n
        if n is None:
            return Trajectory((s.p, 0.0, 0.0), [], end_p=self.target, end_v=0.0)
        return bounded(Trajectory((s.p, s.v, s.a), self.pieces, end_p=self.target,
                                  end_v=self.v_end, a_scale=n.a, end_a=self.a_end,
                                  holds=n.holds), self.limits, s)  # fmt: skip

    def slowed_to(self, total_s: float) -> Trajectory:
        """The move taking ``total_s`` (>= ``duration``), see ``stretched``."""
        return stretched(self.start, self.target, self.limits, total_s, self.v_end,
                         self.a_end, self.n, self.solver)  # fmt: skip


def plan_velocity(start: object, velocity: object, limits: object) -> Trajectory:
    """The least-time speed transition from ``start`` to ``velocity`` with a = 0 (jog, stop).

    >>> traj = plan_velocity(State(), 1.0, Limits(vmax=2.0, amax=1.0, jmax=1.0))
    >>> round(traj.duration, 6), traj.at(10.0)[1]
    (2.0, 1.0)
    """
    return _plan_velocity(check_state(start), check_number("velocity", velocity),
                          check_limits(limits))  # fmt: skip


def _plan_velocity(start: State, velocity: float, limits: Limits) -> Trajectory:
    if abs(velocity) > limits.vmax:
        raise PlanningError(f"velocity {velocity!r} exceeds vmax {limits.vmax!r}")
    n = normalized(start, limits)
    pieces = transition(start.v / n.v, start.a / n.a, velocity / n.v, 1.0, 1.0, n.dmax)
    return bounded(
        Trajectory(
            (start.p, start.v, start.a),
            n.to_user(pieces),
            end_v=velocity,
            a_scale=n.a,
            holds=n.holds,
        ),
        limits,
        start,
    )


def stretched(start: State, target: float, limits: Limits, total_s: float,
              v_end: float = 0.0, a_end: float = 0.0, n: Normalized | None = None,
              solver: MoveSolver | None = None) -> Trajectory:  # fmt: skip
    """A move to ``target`` that takes ``total_s`` (>= its least time), by a slower cruise.

    Lowering the cruise speed lengthens the move continuously. Where no cruise speed gives
    exactly ``total_s`` (a move that is nearly a plain stop), the axis arrives early and rests.
    A move that must arrive moving cannot rest: it is planned under lowered limits instead
    (``_slowed``), or arriving accelerating as four full-jerk pieces (``_four_jerks``), and
    where no move takes exactly that long (some lengths are blocked: a
    move arriving moving that is slower than its least time must go another way, out and
    back, which takes far longer), it takes the least time above ``total_s`` that one can
    (``_next_feasible``), as Ruckig does. ``n`` and ``solver``: this move's, if the caller
    has them (``LeastMove``).
    """
    if n is None or solver is None:
        n, solver = solver_for(start, target, limits, v_end, a_end)
    origin = (start.p, start.v, start.a)
    want = total_s / n.t
    best = _by_cruise(solver, want)
    if best is None:
        if v_end != 0.0 or a_end != 0.0:
            slowed = _slowed(start, target, limits, total_s, v_end, a_end)
            if slowed is not None:
                return slowed
            best = _four_jerks(solver, want) if a_end != 0.0 else None
            if best is None:
                best = _held_four(solver, want)
            if best is None:
                best = _next_feasible(solver, want)
            if best is None:
                raise PlanningError(f"no move takes {total_s:.6g} s or longer and arrives at "
                                    f"{v_end:g}/s, {a_end:g}/s^2")  # fmt: skip
        else:
            best = solver.solve()
            best.append((want - duration(best), 0.0))
    return bounded(Trajectory(origin, n.to_user(best), end_p=target, end_v=v_end, a_scale=n.a,
                               end_a=a_end, holds=n.holds), limits, start)  # fmt: skip


class _Fit:
    """How a move of a fixed duration (``_four_jerks``, ``_held_four``) is solved for two
    of its lengths: the scales and tolerances of its end velocity and position, and the
    bounds its accelerations and speed keep (the lower of amax and dmax, conservatively)."""

    def __init__(self, solver: MoveSolver, total: float) -> None:
        self.v_scale = max(max(solver.vmax, abs(solver.v)), abs(solver.v_end))
        self.p_scale = max(abs(solver.d), self.v_scale * total)
        self.tol_p = END_TOL * max(abs(solver.d), solver.p_scale)
        self.tol_v = 1e-10 * self.v_scale
        self.a_bound = min(1.0, solver.dmax) * (1.0 + 1e-12)
        self.v_bound = max(solver.vmax, abs(solver.v)) * (1.0 + 1e-12)

    def roots(self, miss: Callable[[float, float], tuple[float, float]],
              points: list[tuple[float, float]], x_top: float,
              y_top: float) -> list[tuple[float, float]]:  # fmt: skip
        """The roots of ``miss`` (end velocity and position missed) that Newton's method
        finds from the best of ``points``, best first."""
        grid = []
        for x, y in points:
            f_v, f_p = miss(x, y)
            grid.append((abs(f_v) / self.v_scale + abs(f_p) / self.p_scale, x, y))
        grid.sort()
        out = []
        for _, x, y in grid[:_FOUR_JERK_SEEDS]:
            found = _newton_2d(miss, x, y, x_top, y_top, self.tol_v, self.tol_p)
            if found is not None:
                out.append(found)
        return out


# The grid over a four-jerk profile's two free lengths (``_four_jerks``), and how many of
# its best points Newton's method starts from.
_FOUR_JERK_GRID: Final = 24
_FOUR_JERK_SEEDS: Final = 4


def _four_jerks(solver: MoveSolver, want: float) -> Pieces | None:
    """Four full-jerk pieces (+s, -s, +s, -s), no hold, that take exactly ``want``
    (normalized, brake included) and arrive at the end state within the limits, or None.
    Arriving accelerating, durations between two cruise forms of no cruise at all can be
    taken neither by a cruise (its junction is at a = 0) nor by lowered limits, yet by
    this shape (Ruckig's four-piece profile). With the duration T fixed, the end
    acceleration makes the last two lengths linear in the first two (t3 = (T + e) / 2 -
    t1, t4 = (T - e) / 2 - t2, e = s (a_end - a)): the end velocity and position are two
    equations in (t1, t2), solved by Newton's method from the best points of a grid over
    the lengths that are >= 0 (a window of them can be narrow: a scan of junction states
    found it too coarsely)."""
    total = want - duration(solver.brake)
    fit = _Fit(solver, total)
    for s in (1.0, -1.0):
        e = s * (solver.a_end - solver.a)
        t1_top, t2_top = 0.5 * (total + e), 0.5 * (total - e)
        if t1_top < 0.0 or t2_top < 0.0:
            continue

        def pieces(t1: float, t2: float, s: float = s, t1_top: float = t1_top,
                   t2_top: float = t2_top) -> Pieces:  # fmt: skip
            return [(t1, s), (t2, -s), (t1_top - t1, s), (t2_top - t2, -s)]

        def miss(t1: float, t2: float) -> tuple[float, float]:
            p, v, _a = integrate(pieces(t1, t2), 0.0, solver.v, solver.a)
            return v - solver.v_end, p - solver.d

        points = [
            (t1_top * i / _FOUR_JERK_GRID, t2_top * k / _FOUR_JERK_GRID)
            for i in range(_FOUR_JERK_GRID + 1)
            for k in range(_FOUR_JERK_GRID + 1)
        ]
        for found in fit.roots(miss, points, t1_top, t2_top):
            out = pieces(*found)
            a1 = solver.a + s * found[0]
            a2 = a1 - s * found[1]
            a3 = a2 + s * (t1_top - found[0])
            if (max(max(abs(a1), abs(a2)), abs(a3)) <= fit.a_bound
                    and peak_speed(out, solver.v, solver.a) <= fit.v_bound):  # fmt: skip
                return [*solver.brake, *out]
    return None


# Four full-jerk pieces of which one holds its acceleration (jerk in units of s; 0 the hold,
# at an acceleration that is no limit): Ruckig's seven-phase profiles with three phases 0
# long. Neighbours differ (two equal would be one piece).
_HELD_PATTERNS = (
    (0.0, 1.0, -1.0, 1.0), (1.0, 0.0, 1.0, -1.0), (1.0, 0.0, -1.0, 1.0),
    (1.0, -1.0, 0.0, 1.0), (1.0, -1.0, 0.0, -1.0), (1.0, -1.0, 1.0, 0.0),
)  # fmt: skip


def _held_four(solver: MoveSolver, want: float) -> Pieces | None:
    """Four full-jerk pieces, one a hold (``_HELD_PATTERNS``, either sign), that take exactly
    ``want`` (normalized, brake included) and arrive at the end state within the limits,
    or None: a minimum duration that neither a cruise, lowered limits nor four ramps take,
    where Ruckig holds an acceleration at a level of its own (a campaign case: down past
    -8.7, back up to it, 80 s there, up to 0). As in ``_four_jerks``: the duration and the
    end acceleration fix two lengths linearly from the other two, and the end velocity and
    position are solved by Newton's method from the best points of a grid."""
    total = want - duration(solver.brake)
    fit = _Fit(solver, total)
    gain = solver.a_end - solver.a
    for pattern in _HELD_PATTERNS:
        for s in (1.0, -1.0):
            k = [s * x for x in pattern]
            # Two lengths (i, j) with jerks that differ follow from the other two (f, g):
            # x_i + x_j = total - x_f - x_g and k_i x_i + k_j x_j = gain - k_f x_f - k_g x_g.
            i, j = (2, 3) if k[2] != k[3] else (1, 3)
            f, g = [n for n in range(4) if n != i and n != j]

            def pieces(x_f: float, x_g: float, k: list[float] = k, i: int = i, j: int = j,
                       f: int = f, g: int = g) -> Pieces:  # fmt: skip
                rest = total - x_f - x_g
                x_j = (gain - k[f] * x_f - k[g] * x_g - k[i] * rest) / (k[j] - k[i])
                x = [0.0, 0.0, 0.0, 0.0]
                x[f], x[g], x[i], x[j] = x_f, x_g, rest - x_j, x_j
                return [(x[n], k[n]) for n in range(4)]

            def miss(x_f: float, x_g: float) -> tuple[float, float]:
                p, v, _a = integrate(pieces(x_f, x_g), 0.0, solver.v, solver.a)
                return v - solver.v_end, p - solver.d

            points = []
            for m in range(_FOUR_JERK_GRID + 1):
                for n in range(_FOUR_JERK_GRID + 1 - m):
                    x_f, x_g = total * m / _FOUR_JERK_GRID, total * n / _FOUR_JERK_GRID
                    if min(t for t, _j in pieces(x_f, x_g)) >= 0.0:
                        points.append((x_f, x_g))
            for found in fit.roots(miss, points, total, total):
                out = pieces(*found)
                if min(t for t, _j in out) < -1e-12 * total:
                    continue
                out = [(max(0.0, t), jerk) for t, jerk in out]
                a, top = solver.a, 0.0
                for t, jerk in out[:-1]:
                    a += jerk * t
                    top = max(top, abs(a))
                if top <= fit.a_bound and peak_speed(out, solver.v, solver.a) <= fit.v_bound:
                    return [*solver.brake, *out]
    return None


def _newton_2d(miss: Callable[[float, float], tuple[float, float]], x: float, y: float,
               x_top: float, y_top: float, tol_f: float,
               tol_g: float) -> tuple[float, float] | None:  # fmt: skip
    """A root (x, y) in [0, x_top] x [0, y_top] of ``miss`` = (f, g), within (tol_f,
    tol_g), by Newton's method with a difference Jacobian, kept in the box; or None."""
    for _ in range(40):
        f, g = miss(x, y)
        if abs(f) <= tol_f and abs(g) <= tol_g:
            return x, y
        hx = 1e-7 * max(x_top, 1e-300)
        hy = 1e-7 * max(y_top, 1e-300)
        xs = x - hx if x + hx > x_top else x + hx
        ys = y - hy if y + hy > y_top else y + hy
        f_x, g_x = miss(xs, y)
        f_y, g_y = miss(x, ys)
        j11, j21 = (f_x - f) / (xs - x), (g_x - g) / (xs - x)
        j12, j22 = (f_y - f) / (ys - y), (g_y - g) / (ys - y)
        det = j11 * j22 - j12 * j21
        if det == 0.0 or not math.isfinite(det):
            return None
        dx = (f * j22 - g * j12) / det
        dy = (g * j11 - f * j21) / det
        x = min(max(x - dx, 0.0), x_top)
        y = min(max(y - dy, 0.0), y_top)
    return None


def _by_cruise(solver: MoveSolver, want: float) -> Pieces | None:
    """The cruise form that takes exactly ``want`` (normalized), or None: toward the target
    first; arriving moving, a cruise the other way (out and back) may be the one."""
    sign = solver.direction()
    for s in (sign, -sign) if sign != 0.0 else ():
        speed = _cruise_speed(solver, s, want - duration(solver.brake))
        if speed is not None:
            pieces = solver.cruise_move(s * speed)
            if pieces is not None and abs(duration(pieces) - want) <= 1e-9 * want:
                return pieces
    return None


# How a move arriving moving is slowed (``_slowed``): each limit's factor for a lowering k.
_LOWERINGS: tuple[Callable[[Limits, float], Limits], ...] = (
    lambda lim, k: replace(lim, amax=lim.amax * k, dmax=lim.decel * k),
    lambda lim, k: replace(lim, jmax=lim.jmax * k, dmax=lim.decel),
)


def _slowed(start: State, target: float, limits: Limits, total_s: float, v_end: float,
            a_end: float) -> Trajectory | None:  # fmt: skip
    """The least-time move under limits lowered (acceleration, else jerk) by the factor that
    makes it take ``total_s``, or None where none does. Within lowered limits it is within
    the axis's own; lowering them can only lengthen the least time, so the factor is found
    by bisection, halved from 1 until the move is slow enough. Where the time jumps past
    ``total_s`` at some factor (a lowered limit closes the way the move went), that
    lowering cannot give it."""

    def plan(lowering: Callable[[Limits, float], Limits], k: float) -> Trajectory | None:
        try:
            return plan_checked_move(start, target, lowering(limits, k), v_end, a_end, None)
        except PlanningError:  # lowered too far: a limit set or a plan out of range
            return None

    for lowering in _LOWERINGS:
        hi, lo = 1.0, 0.5
        slow = plan(lowering, lo)
        while slow is not None and slow.duration < total_s and lo > 1e-12:
            hi, lo = lo, 0.5 * lo
            slow = plan(lowering, lo)
        if slow is None or slow.duration < total_s:
            continue
        for _ in range(ROOT_ITERATIONS):
            if abs(slow.duration - total_s) <= 1e-10 * total_s or hi - lo <= 4e-16 * hi:
                break
            mid = 0.5 * (lo + hi)
            trial = plan(lowering, mid)
            if trial is None:
                break
            if trial.duration >= total_s:
                lo, slow = mid, trial
            else:
                hi = mid
        if abs(slow.duration - total_s) <= 1e-9 * total_s:
            return slow
    return None


def _next_feasible(solver: MoveSolver, want: float) -> Pieces | None:
    """The quickest cruise form (either way) that takes at least ``want`` (normalized,
    brake included), or None. Over each interval of speeds that can cruise the time is
    continuous, so the least above ``want`` that is not exactly it is at an interval's end
    (``_cruising_speeds``)."""
    after_brake = want - duration(solver.brake)
    took = []
    for s in (1.0, -1.0):
        for c in _cruising_speeds(solver, s):
            if c.ends_interval:
                took.append((solver.cruise_time(s * c.speed)[0], s * c.speed))
    slower = [(t, vp) for t, vp in took if t >= after_brake]
    if not slower:
        return None
    return solver.cruise_move(min(slower)[1], rounding=True)


class CruiseSpeed(NamedTuple):
    """A speed at which a move's cruise form can cruise (cruise length >= 0). The speeds that
    can form intervals; where one ends (``ends_interval``) the move's time jumps, and the
    durations between are blocked: no move of this form takes them."""

    speed: float  # > 0, normalized
    ends_interval: bool


class _CruiseFits(Region):
    """The speeds (> 0) at which ``solver``'s cruise form in direction ``sign`` fits
    (cruise >= 0)."""

    __slots__ = ("sign", "solver")

    def __init__(self, solver: MoveSolver, sign: float) -> None:
        self.solver, self.sign = solver, sign

    def inside(self, t: float) -> bool:  # t: the speed
        return self.solver.cruise_length(self.sign * t) >= 0.0


def _cruising_speeds(solver: MoveSolver, sign: float) -> list[CruiseSpeed]:
    """Speeds (> 0, from vmax down over 12 decades, and the start's and the end's own) at
    which ``solver``'s cruise form in direction ``sign`` can be (cruise >= 0), each with
    whether it ends an interval of such speeds: vmax, or where the cruise is 0 (found by
    bisection between scanned speeds; a root of the time in between lies next to one)."""

    fits = _CruiseFits(solver, sign)
    scan = [solver.vmax * 10.0 ** (-12.0 * k / LANDING_SCAN) for k in range(LANDING_SCAN + 1)]
    # Near the start's and the end's own speeds the transitions are short: the speeds that
    # can cruise may be only a narrow window around them, between two scanned speeds.
    own = (solver.v, stop_velocity(solver.v, solver.a, 1.0), solver.v_end)
    scan += [sign * v for v in own if 0.0 < sign * v < solver.vmax]
    scan.sort(reverse=True)
    lengths = [solver.cruise_length(sign * u) for u in scan]
    scanned = [(u, length >= 0.0) for u, length in zip(scan, lengths, strict=True)]
    scanned += [(u, True) for u in _hidden_windows(solver, sign, scan, lengths)]
    scanned.sort(reverse=True)
    out = [CruiseSpeed(scanned[0][0], True)] if scanned[0][1] else []
    for (u_a, fit_a), (u_b, fit_b) in itertools.pairwise(scanned):
        if fit_a != fit_b:
            out.append(CruiseSpeed(bisect_edge(fits, *((u_a, u_b) if fit_a else (u_b, u_a))),
                                   True))  # fmt: skip
        if fit_b:
            out.append(CruiseSpeed(u_b, False))
    return out


def _hidden_windows(solver: MoveSolver, sign: float, scan: list[float],
                    lengths: list[float]) -> list[float]:  # fmt: skip
    """Speeds that can cruise between two speeds of ``scan`` (descending; ``lengths``: the
    cruise length at each) that cannot: where
    the cruise length rises from one toward the other and falls again, it peaks in between
    (its slope, by a difference, changes sign), and a window of speeds that can cruise may
    lie around that peak, narrower than the step (one 0.06 of 5 wide, arriving
    decelerating, made a minimum duration 3.7 times too slow). The peak is searched by
    golden section, and its speed kept where it can cruise."""

    def length(speed: float) -> float:
        return solver.cruise_length(sign * speed)

    found = []
    # (each speed: whether it can cruise, and whether the length rises with the speed)
    up = [(u, lu >= 0.0, length(u * (1.0 + 1e-7)) > lu)
          for u, lu in zip(scan, lengths, strict=True)]  # fmt: skip
    for (u_hi, fit_hi, rise_hi), (u_lo, fit_lo, rise_lo) in itertools.pairwise(up):
        if not fit_hi and not fit_lo and rise_lo and not rise_hi:
            top = _longest_cruise(length, u_lo, u_hi)
            if top is not None:
                found.append(top)
    return found


def _longest_cruise(length: Callable[[float], float], lo: float, hi: float) -> float | None:
    """A speed in (lo, hi) where ``length`` (the cruise length) is >= 0, searched by golden
    section toward its peak between them, or None."""
    ratio = 0.5 * (math.sqrt(5.0) - 1.0)
    c, d = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    f_c, f_d = length(c), length(d)
    for _ in range(ROOT_ITERATIONS):
        if f_c >= 0.0:
            return c
        if f_d >= 0.0:
            return d
        if hi - lo <= 1e-13 * hi:
            break
        if f_c > f_d:
            hi, d, f_d = d, c, f_c
            c = hi - ratio * (hi - lo)
            f_c = length(c)
        else:
            lo, c, f_c = c, d, f_d
            d = lo + ratio * (hi - lo)
            f_d = length(d)
    return None


def _cruise_speed(solver: MoveSolver, sign: float, want: float) -> float | None:
    """The cruise speed (> 0, in direction ``sign``) at which ``solver``'s cruise form takes
    ``want``, or None if none does. Mostly the time falls as the speed rises: halve the speed
    from vmax until the move is slow enough, then solve between the two. Arriving moving it
    need not (a slower cruise can mean shorter transitions), nor can every speed cruise: then
    a scan of the speeds, for a pair that both cruise and take more and less than ``want``."""

    def miss(speed: float) -> tuple[float, float]:
        took, slope = solver.cruise_time(sign * speed)
        return took - want, slope

    fits = _CruiseFits(solver, sign)
    hi = solver.vmax
    f_hi = miss(hi)[0]
    if f_hi >= 0.0:
        if fits.inside(hi):
            return hi
    else:
        # The mean speed over the move: from rest, cruising at it takes longer than want
        # (the transitions are slower than it), so it is a low end at once, mostly.
        lo = min(hi, abs(solver.d) / want) if solver.d != 0.0 else hi
        while miss(lo)[0] < 0.0 and lo >= 1e-12 * solver.vmax:
            hi, lo = lo, 0.5 * lo
        if lo >= 1e-12 * solver.vmax:
            speed = solve_bracketed(miss, lo, hi, 1e-13 * want, lo, below_at_lo=False)
            if fits.inside(speed):
                return speed
    scanned = [(c.speed, miss(c.speed)[0]) for c in _cruising_speeds(solver, sign)]
    for (u_hi, f_a), (u_lo, f_b) in itertools.pairwise(scanned):
        if (f_a < 0.0) != (f_b < 0.0):
            speed = solve_bracketed(miss, u_lo, u_hi, 1e-13 * want, u_lo, below_at_lo=f_b < 0.0)
            if fits.inside(speed):
                return speed
    return None
