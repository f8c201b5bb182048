"""The least-time move of one axis (step 1): from any state, within the limits, to a target
position (at rest, or arriving at a given velocity and acceleration).

A move from a state inside the limits to rest at the target has one of two forms:

    cruise:    transition to (+-vmax, 0), cruise at +-vmax, transition to rest
    no cruise: push at full jerk (and then at the acceleration limit) for a time tau in the
               direction of the target, then the least-time transition to rest

With tau = 0 the move is a plain stop; the distance grows with tau until the stop would have
to pass vmax, which is where the cruise form takes over. So the distance fixes the form, the
direction and tau, found by a bracketed root search. Pushing toward the target from a state
moving away from it is how the axis first brakes and reverses.

A start outside the limits (|a| above its limit, or a speed that will pass vmax whatever the
axis does) first brakes at full jerk until it is back inside, without reversing.

Planning happens in normalized units (jmax = amax = 1) so the numerics do not depend on
whether the user works in metres or in drive counts.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import replace
from typing import Final

from controller.trajectory.poly import apex_speed, evaluate
from controller.trajectory.roots import (
    first_quadratic_root,
    quadratic_root_pair,
)
from controller.trajectory.shapes import (
    Moving,
    Pieces,
    as_pieces,
    direct_velocity,
    duration,
    extent_slope,
    integrate,
    moving_in_times,
    planned_jmax,
    rest_transition,
    run_piece,
    same_speed,
    stop_velocity,
    transition,
    transition_extent,
)
from controller.trajectory.types import Limits, PlanningError, State

# Segments shorter than this (normalized time) are rounding noise, not motion.
_MIN_PIECE: Final = 1e-13
# The end is exact to this, relative to the positions (see _illinois).
END_TOL: Final = 1e-10
_FLAT_MISS: Final = 1e-6  # of the move: a plain transition missing by less is the move (direction)
POSITION_ULPS: Final = 64  # or by less than this many units in the last place of the positions
ROOT_ITERATIONS: Final = 200
# A landing's distance error within this many ulps of the move's positions is rounding.
_NOISE_ULPS: Final = 8.0
# A move arriving moving: the push is scanned at this many points for its first landing.
LANDING_SCAN: Final = 48
# Arriving accelerating, for each shape of the last transition: this many, besides the
# shape's breaks and the middle between each two (``PushMiss.where_defined``). On 12,600
# random plans and the campaign's 120,000, 48, 8 and 4 gave the same plans, 1 missed a
# landing (a pair of crossings between breaks that the middle did not see): 8 keeps a margin.
SHAPED_SCAN: Final = 8
# A start state this many times beyond the limits is not a state the axis can be in.
_MAX_START_RATIO: Final = 1e9


class Normalized:
    """Scales between user units and the planner's units where jmax = amax = 1."""

    __slots__ = ("a", "dmax", "j", "p", "t", "v", "vmax")

    def __init__(self, limits: Limits) -> None:
        # (each limit read once: Limits is an interpreted class, each read a lookup by name)
        amax, jmax = limits.amax, limits.jmax
        self.t = amax / jmax  # time to reach amax at full jerk
        self.a = amax
        self.v = amax * self.t
        self.p = self.v * self.t
        self.j = jmax
        self.vmax = limits.vmax / self.v
        self.dmax = limits.decel / amax

    @property
    def holds(self) -> tuple[float, float]:
        """The accelerations a hold keeps, in user units: amax and dmax."""
        return (self.a, self.a * self.dmax)

    def to_user(self, pieces: Pieces) -> Pieces:
        """``pieces`` in user units, rounding noise dropped and pieces of one jerk joined."""
        out: Pieces = []
        for t, j in pieces:
            if t <= _MIN_PIECE:
                continue
            if out and out[-1][1] == j * self.j:
                out[-1] = (out[-1][0] + t * self.t, j * self.j)
            else:
                out.append((t * self.t, j * self.j))
        return out


def _truncate(pieces: Pieces, tau: float) -> Pieces:
    """The first ``tau`` seconds of ``pieces``."""
    out = []
    for t, j in pieces:
        if tau <= 0.0:
            break
        out.append((min(t, tau), j))
        tau -= t
    return out


class MoveSolver:
    """The least-time move over distance ``d`` from (v0, a0), in normalized units."""

    __slots__ = ("a", "a_end", "brake", "d", "dmax", "p_scale", "stop_d", "v", "v_end", "vmax")

    def __init__(self, v0: float, a0: float, d: float, vmax: float, dmax: float,
                 p_scale: float = 0.0, v_end: float = 0.0,
                 a_end: float = 0.0) -> None:  # fmt: skip
        """``p_scale``: the size of the start and target positions (the end's precision is
        relative to them); ``v_end`` and ``a_end``: the state at the target."""
        self.vmax, self.dmax = vmax, dmax
        self.p_scale = p_scale
        # An end speed within the rounding of the speeds a plan runs at (vmax) of where the
        # start's acceleration alone takes it is that speed: a replan an instant before a
        # moving end is the plan's own last ramp, not a dip of sqrt(rounding) and back.
        # (A move to rest stays one: the exact rest, and the quicker solve.)
        own = stop_velocity(v0, a0, 1.0) if a_end == 0.0 else direct_velocity(v0, a0, a_end, 1.0)
        moving = v_end != 0.0 or a_end != 0.0
        self.v_end = own if moving and same_speed(v_end, own, vmax) else v_end
        self.a_end = a_end
        self.brake = self._brake(v0, a0)
        self.stop_d = math.nan  # the plain stop's distance, once direction() has measured it
        p, self.v, self.a = integrate(self.brake, 0.0, v0, a0)
        self.d = d - p
        if self.brake and moving and self._direct_lands(v0, a0, d):
            # A start whose stop would pass vmax, but that arrives moving before it
            # must stop (the last ramp of a plan to a moving end): no brake.
            self.brake, self.v, self.a, self.d = [], v0, a0, d

    def _direct_lands(self, v0: float, a0: float, d: float) -> bool:
        """Whether the plain transition from (v0, a0) to the end state lands on the target
        (to the end's tolerance) without passing vmax."""
        pieces = transition(v0, a0, self.v_end, 1.0, 1.0, self.dmax, self.a_end)
        miss = integrate(pieces, 0.0, v0, a0)[0] - d
        if abs(miss) > END_TOL * max(abs(d), self.p_scale):
            return False
        return peak_speed(pieces, v0, a0) <= max(self.vmax, abs(v0)) * (1.0 + 1e-12)

    def _brake(self, v: float, a: float) -> Pieces:
        """Full-jerk pieces that bring a state outside the limits back inside."""
        pieces: Pieces = []
        a_limit = 1.0 if a * v >= 0.0 else self.dmax  # speeding up, or slowing down
        if abs(a) > a_limit:
            pieces.append(((abs(a) - a_limit) / 1.0, -math.copysign(1.0, a)))
            _p, v, a = integrate(pieces, 0.0, v, a)
        v_stop = stop_velocity(v, a, 1.0)
        if abs(v_stop) > self.vmax:
            # Slow to where a full-jerk release would end exactly at vmax; keep the direction.
            pieces += transition(v, a, math.copysign(self.vmax, v_stop), 1.0, 1.0, self.dmax)[:-1]
        return pieces

    def to_end(self, v: float, a: float) -> Pieces:
        """The least-time transition to the end state (rest, for a plain move)."""
        return transition(v, a, self.v_end, 1.0, 1.0, self.dmax, self.a_end)

    def _to_end_distance(self, v: float, a: float) -> float:
        if a == 0.0 and self.v_end == 0.0 and self.a_end == 0.0:  # a stop from a cruise
            return math.copysign(rest_transition(abs(v), 1.0, self.dmax)[0], v)
        return transition_extent(v, a, self.v_end, 1.0, 1.0, self.dmax, self.a_end)[0]

    def cruise_time(self, vp: float) -> tuple[float, float]:
        """How long ``cruise_move(vp)`` takes (after the brake), its cruise allowed to be
        shorter than 0 so that the time is continuous in vp, and the time's slope in |vp|
        (a root search's function).

        The slope in closed form: raising the speed shortens the cruise and lengthens each
        transition, which nets -(peak1 / 2 + peak2 / 2 + cruise) / |vp| (``extent_slope``,
        and a transition's time grows by 1 / peak per unit of speed). The transition to a
        resting end is measured run backwards (from the end velocity to vp, amax and dmax
        swapped: the same time and distance), so that its peak is the one next to the
        cruise; to a moving end it is built (``shapes.to_moving_in``).
        """
        d1, t1, peak1 = transition_extent(self.v, self.a, vp, 1.0, 1.0, self.dmax)
        if self.a_end == 0.0:
            d2, t2, peak2 = transition_extent(self.v_end, 0.0, vp, 1.0, self.dmax, 1.0)
        else:  # the transition to the moving end itself: its first piece rises to its peak
            end = self.to_end(vp, 0.0)
            d2, t2, peak2 = integrate(end, 0.0, vp, 0.0)[0], duration(end), end[0][0]
        cruise = (self.d - d1 - d2) / vp
        return t1 + t2 + cruise, -(0.5 * (peak1 + peak2) + cruise) / abs(vp)

    def cruise_length(self, vp: float) -> float:
        """How long ``cruise_move(vp)`` cruises (below 0: the transitions alone overshoot)."""
        dist = transition_extent(self.v, self.a, vp, 1.0, 1.0, self.dmax)[0]
        return (self.d - dist - self._to_end_distance(vp, 0.0)) / vp if vp != 0.0 else 0.0

    def cruise_move(self, vp: float, rounding: bool = False) -> Pieces | None:
        """Transition to (vp, 0), cruise, transition to the end; None if the cruise would be
        shorter than 0 (``rounding``: it can be only by rounding, take it as 0)."""
        cruise = self.cruise_length(vp)
        if cruise < 0.0:
            if not rounding:
                return None
            cruise = 0.0
        first = transition(self.v, self.a, vp, 1.0, 1.0, self.dmax)
        return [*self.brake, *first, (cruise, 0.0), *self.to_end(vp, 0.0)]

    def _end_shaped(self, v: float, a: float, shape: float) -> Pieces | None:
        """The transition to the end state: the least-time one (``shape`` 0), or the one that
        first pushes up (+1, +2) or down (-1, -2) with a peak above 0 (1) or below it (2);
        None if that one cannot reach the end state (see ``shapes.moving_times``: with an end
        acceleration another one may land a move sooner)."""
        if shape == 0.0:
            return self.to_end(v, a)
        return as_pieces(self._shaped_times(v, a, shape))

    def _shaped_times(self, v: float, a: float, shape: float) -> Moving:
        """``_end_shaped`` of a ``shape`` != 0, as unboxed times (``shapes.Moving``)."""
        return moving_in_times(v, a, self.v_end, self.a_end, 1.0, 1.0, self.dmax,
                               math.copysign(1.0, shape), abs(shape) == 2.0)  # fmt: skip

    def pushed(self, push: Pieces, tau: float, shape: float = 0.0) -> Pieces:
        """Pushing for ``tau`` then the transition to the end (of ``shape``, which the
        caller has found to reach it): how far it ends from the target is ``PushMiss.at``."""
        head = _truncate(push, tau)
        _p, v, a = integrate(head, 0.0, self.v, self.a)
        tail = self._end_shaped(v, a, shape)
        assert tail is not None
        return head + tail

    def direction(self) -> float:
        """+1 or -1: the way to push; 0 when the plain transition to the end velocity lands on
        the target."""
        self.stop_d = stop_d = self._to_end_distance(self.v, self.a)
        error = stop_d - self.d
        # A plain transition that lands within the end's tolerance of the target (and within
        # a millionth of the move: a tiny move meant is still made) is the move: near it the
        # distance is flat (it changes with the cube of the push), so a push found there
        # would land no better and take longer.
        size = max(abs(self.d), abs(stop_d))
        # What the positions can say; a plain transition that does not move at all (at
        # rest) carries no rounding: the move is the target's distance, however small.
        rounding = POSITION_ULPS * 2.0**-52 * self.p_scale if stop_d != 0.0 else 0.0
        if abs(error) <= min(END_TOL * max(size, self.p_scale),
                             max(_FLAT_MISS * size, rounding)):  # fmt: skip
            return 0.0
        return 1.0 if error < 0.0 else -1.0

    def solve(self) -> Pieces:
        sign = self.direction()
        if sign == 0.0:
            return [*self.brake, *self.to_end(self.v, self.a)]
        if self.v_end != 0.0 or self.a_end != 0.0:
            return self._solve_to_velocity(sign)
        cruise = self.cruise_move(sign * self.vmax)
        if cruise is not None:
            return cruise
        peaked = self._peaked_move(sign)
        if peaked is not None:
            return peaked
        push = self._push(sign)
        f, total = PushMiss(self, push), duration(push)
        scale = max(abs(self.d), self.p_scale)
        tau, _f = _illinois(f, 0.0, f.at(0.0), total, f.at(total), scale)
        return [*self.brake, *self.pushed(push, tau)]

    def _peaked_move(self, sign: float) -> Pieces | None:
        """The move that peaks at a speed below vmax, where it turns from the transition to
        that speed straight into the stop: the peak speed solved by Newton's method on the
        distance (closed-form slope, ``extent_slope``), kept inside a shrinking bracket. A
        last cruise, shorter than rounding, takes up what is left, so the move ends on
        the target by construction. None where the peak form cannot land on the target:
        an axis already slowing toward the target, whose stop undershoots but whose
        slowest peak overshoots (the push takes that case)."""
        v_stop = stop_velocity(self.v, self.a, 1.0)
        # To the positions' rounding, and to 1e-12 of a move far below it (a move of a few
        # ulps of its position is still a move, and its time as exact).
        tol = min(1e-15 * max(abs(self.d), self.p_scale), 1e-12 * abs(self.d))

        def miss(speed: float) -> tuple[float, float]:
            """(distance missed, its slope) peaking at ``speed`` in direction ``sign``."""
            d1, _t, peak1 = transition_extent(self.v, self.a, sign * speed, 1.0, 1.0, self.dmax)
            d2, peak2 = rest_transition(speed, 1.0, self.dmax)
            f = sign * d1 + d2 - sign * self.d
            if peak1 <= 0.0 or peak2 <= 0.0:
                return f, math.inf
            return f, extent_slope(speed, peak1, 1.0) + extent_slope(speed, peak2, 1.0)

        lo, hi = max(0.0, sign * v_stop), self.vmax
        if sign * self.a >= 0.0 or sign * v_stop <= 0.0:
            # The slowest peak is the plain stop (direction() measured it short of the target).
            f_lo = sign * (self.stop_d - self.d)
        else:
            f_lo = miss(lo)[0]
            if f_lo > tol:
                return None
        # A first guess as for a move from rest over what the slowest peak leaves: a peak
        # speed u from rest and back covers 2 u**1.5, or u (1 + u) once amax = 1 is held.
        rest = abs(f_lo)
        extra = (
            (0.5 * rest) ** (2.0 / 3.0)
            if rest <= 2.0
            else 0.5 * (math.sqrt(1.0 + 4.0 * rest) - 1.0)
        )
        speed = solve_bracketed(miss, lo, hi, tol, min(lo + extra, hi), below_at_lo=True)
        return self.cruise_move(sign * speed, rounding=True)

    def _push(self, sign: float) -> Pieces:
        """Push at full jerk (then at the limit) in direction ``sign``, up to where the
        transition to the end would pass vmax: the transition to vmax without its last
        piece, the one that takes the push back. (Right after a brake, the transition can
        be a lone release toward vmax: all push.)"""
        push = transition(self.v, self.a, sign * self.vmax, 1.0, 1.0, self.dmax)
        if push and push[-1][1] * sign < 0.0:
            push = push[:-1]
        return push

    def _push_on(self, sign: float) -> Pieces:
        """The push for a target with an acceleration of its own: on past where a stop
        would pass vmax (the move ends before it stops), at full jerk to the limit and held
        there until the speed reaches vmax. A landing whose transition to the end would
        pass vmax is refused (``_landings``)."""
        push = self._push(sign)
        _p, v, a = integrate(push, 0.0, self.v, self.a)
        limit = 1.0 if sign * v >= 0.0 else min(1.0, self.dmax)
        if sign * a < limit:
            ramp = limit - sign * a
            # Where the speed would reach vmax on the ramp: s v + s a t + t**2 / 2 = vmax.
            room = self.vmax - sign * v
            reach = first_quadratic_root(0.5, sign * a, -room, ramp) if room > 0.0 else 0.0
            if reach is not None:
                return [*push, (reach, sign)]
            push = [*push, (ramp, sign)]
            _p, v, a = integrate(push[-1:], 0.0, v, a)
        hold = (self.vmax - sign * v) / limit
        return [*push, (max(0.0, hold), 0.0)]

    def _solve_to_velocity(self, sign: float) -> Pieces:
        """Arriving moving, the distance is not monotone in the push: several pushes (in
        either direction) may land on the target. The least time of the cruise forms and of
        the landing pushes in each direction (with an end acceleration, followed by each
        shape of the transition to the end)."""
        candidates = []
        # A peak below 0 (shape +-2) needs the end acceleration against the shape's sign.
        shapes = (0.0,) if self.a_end == 0.0 else (1.0, -1.0, 2.0 if self.a_end < 0.0 else -2.0)
        for s in (sign, -sign):
            cruise = self.cruise_move(s * self.vmax)
            if cruise is not None:
                candidates.append(cruise)
            push = self._push(s) if self.a_end == 0.0 else self._push_on(s)
            if self.a_end != 0.0 and self._out_of_reach(push):
                continue
            candidates += [[*self.brake, *landing] for landing in self._landings(push, shapes)]
        if not candidates:  # no cruise fits and no scanned push landed (rare)
            raise PlanningError("no profile reaches the target at the target velocity and "
                                "acceleration")  # fmt: skip
        best, best_s = candidates[0], duration(candidates[0])
        for pieces in candidates:  # (min(key=) calls duration boxed, compiled)
            took_s = duration(pieces)
            if took_s < best_s:
                best, best_s = pieces, took_s
        return best

    def _out_of_reach(self, push: Pieces, lo: float = 0.0, hi: float = math.inf) -> bool:
        """Whether no landing of ``push`` (pushed for lo..hi) followed by any shape of the
        transition to the moving end (``shapes.moving_times``) can reach the target. Toward
        the target (the sign of d), the push gets at most as far as its farthest point that
        way, and the transition after it runs at most at U: its speed passes the higher of its ends
        only where its acceleration turns from that way to the other, which happens at
        most once, on its first ramp (then at its start's speed plus a0**2 / 2) or on its
        last (the end's speed plus a_end**2 / 2), a0 and a_end counted only if they push
        that way and against it respectively; nor can a landing pass the speed bound V
        ``_landings`` holds it to. Its first ramp lasts at most 2 A (A the larger
        acceleration limit: from at most A to at most A) and covers at most U times that;
        its last, at most A + |a_end|, runs no faster than the end's speed plus A**2 / 2
        (the most its acceleration, linear from at most A to a_end, can take off on the
        way); its hold, at an acceleration of at least low (the lower limit) for h, runs
        between two speeds up to U that differ by low h, so it covers at most
        U**2 / (2 low) that way. A push away from the target, after which the axis moves
        away, reaches no farther than its start's own speed carries it; and most moves
        long enough to cruise need no scan of the pushes either way."""
        sigma = 1.0 if self.d > 0.0 else -1.0
        toward, ran, v_push, a_push = self._push_extent(push, sigma, lo, hi)
        a_end = sigma * self.a_end
        start = v_push + 0.5 * a_push * a_push  # (a_push >= 0: a pushing toward)
        end = sigma * self.v_end + (0.5 * a_end * a_end if a_end < 0.0 else 0.0)
        speed = max(0.0, min(self._speed_bound(), max(start, end)))
        a_top, a_low = max(1.0, self.dmax), min(1.0, self.dmax)
        last = max(0.0, min(speed, sigma * self.v_end + 0.5 * a_top * a_top))
        reach = (toward + speed * 2.0 * a_top + last * (a_top + abs(self.a_end))
                 + speed * speed / (2.0 * a_low))  # fmt: skip
        slack = END_TOL * max(10.0 * max(abs(self.d), self.p_scale), ran)
        return reach + slack < abs(self.d)

    def _push_extent(self, push: Pieces, sigma: float, lo: float = 0.0,
                     hi: float = math.inf) -> tuple[float, float, float, float]:  # fmt: skip
        """How far ``push``, pushed for lo..hi, gets from its start in direction ``sigma``
        and either way, and the highest speed and acceleration it has that way (the
        acceleration >= 0): its positions at its pieces' ends (and lo and hi) and where one
        turns (v = 0 inside it), its speeds at those ends and where a passes 0 inside one
        (an empty window: -inf that way, the start's speed and acceleration)."""
        p, v, a = 0.0, self.v, self.a
        toward, ran = -math.inf, 0.0
        v_top, a_top = -math.inf, 0.0
        t_start = 0.0
        for t, j in push:
            s0, s1 = max(lo, t_start), min(hi, t_start + t)
            if s0 <= s1:  # the part of this piece inside the window, from its state at s0
                p0, v0, a0 = (p, v, a) if s0 == t_start else evaluate(p, v, a, j, s0 - t_start)
                span = s1 - s0
                turn1, turn2 = quadratic_root_pair(0.5 * j, a0, v0)
                if 0.0 < turn1 < span:  # (False for NaN)
                    toward, ran = _farther(toward, ran, sigma * evaluate(p0, v0, a0, j, turn1)[0])
                if 0.0 < turn2 < span:
                    toward, ran = _farther(toward, ran, sigma * evaluate(p0, v0, a0, j, turn2)[0])
                p1, v1, a1 = evaluate(p0, v0, a0, j, span)
                toward, ran = _farther(toward, ran, sigma * p0)
                toward, ran = _farther(toward, ran, sigma * p1)
                v_top = max(
                    max(v_top, sigma * v0), max(sigma * v1, sigma * apex_speed(v0, a0, j, span))
                )
                a_top = max(a_top, max(sigma * a0, sigma * a1))
            p, v, a = evaluate(p, v, a, j, t)
            t_start += t
        if v_top == -math.inf:  # (an empty window, or no push: the start alone)
            v_top, a_top = sigma * self.v, max(0.0, sigma * self.a)
        return toward, ran, v_top, a_top

    def _landing_window(self, push: Pieces, cuts: list[float]) -> tuple[float, float]:
        """The push times from and to which a landing of ``push`` can reach the target: the
        intervals between ``cuts`` (ascending, from 0 to the push's end) that cannot
        (``_out_of_reach`` of each) left out at either end."""
        first, last = 0, len(cuts) - 1
        while first < last and self._out_of_reach(push, cuts[first], cuts[first + 1]):
            first += 1
        while last > first and self._out_of_reach(push, cuts[last - 1], cuts[last]):
            last -= 1
        return cuts[first], cuts[last]

    def _speed_bound(self) -> float:
        """The highest speed a landing may pass: vmax, or where a start beyond it (braked
        back inside) is and reaches anyway."""
        top = max(max(self.vmax, abs(self.v)), abs(stop_velocity(self.v, self.a, 1.0)))
        return top * (1.0 + 1e-12)

    def _shape_breaks(self, push: Pieces, s: float) -> list[float]:
        """Push times where a shape of sign ``s`` of the transition to the end state can
        appear or vanish (``shapes.moving_times``): where the squared peak it needs, X = s
        (v_end - v) + (a**2 + a_end**2) / 2 (a quadratic in the push time on each piece),
        passes 0, a_end**2 or a**2, and where a passes 0 or a_end (where the peak's least,
        the larger of the two accelerations, changes sign or which one it is)."""
        breaks: list[float] = []
        t_start, v, a, a_end = 0.0, self.v, self.a, self.a_end
        for t, j in push:
            c0 = s * (self.v_end - v) + 0.5 * (a * a + a_end * a_end)
            c1, c2 = a * j - s * a, 0.5 * (j * j - s * j)
            _add_roots(breaks, t_start, t, c2, c1, c0)
            _add_roots(breaks, t_start, t, c2, c1, c0 - a_end * a_end)
            # X = a**2: s (v_end - v) + (a_end**2 - a**2) / 2 = 0.
            at_a = s * (self.v_end - v) + 0.5 * (a_end * a_end - a * a)
            _add_roots(breaks, t_start, t, -0.5 * (s * j + j * j), -s * a - a * j, at_a)
            if j != 0.0:
                _add_roots(breaks, t_start, t, 0.0, j, a)  # a passes 0,
                _add_roots(breaks, t_start, t, 0.0, j, a - a_end)  # and a_end
            _p, v, a = evaluate(0.0, v, a, j, t)
            t_start += t
        return breaks

    def _landings(self, push: Pieces, shapes: tuple[float, ...] = (0.0,)) -> list[Pieces]:
        """The pieces of every push that, followed by the transition to the end (of each of
        ``shapes``), lands on the target: each sign change of the distance error over the
        push, scanned, then solved (``PushMiss``). (The shortest push is the sooner one when
        the end is at a = 0; with an end acceleration a longer push can land sooner.)"""
        scan = PushMiss(self, push)
        # (the breaks of each sign of shape, computed once for the shapes of that sign)
        up: list[float] = []
        down: list[float] = []
        if shapes != (0.0,):
            up = _cuts(self._shape_breaks(push, 1.0), scan.total)
            down = _cuts(self._shape_breaks(push, -1.0), scan.total)
            # (where landings can be, on the intervals of every break)
            scan.t_from, scan.t_to = self._landing_window(push, _merged(up, down))
        for shape in shapes:
            scan.scan(shape, up if shape > 0.0 else down)
        return scan.landings


def peak_speed(pieces: Pieces, v: float, a: float) -> float:
    """The highest |v| along ``pieces`` from (v, a): at their ends, or where a piece's
    acceleration passes 0."""
    top = abs(v)
    for t, j in pieces:
        top = max(top, abs(apex_speed(v, a, j, t)))
        _p, v, a = evaluate(0.0, v, a, j, t)
        top = max(top, abs(v))
    return top


def _farther(toward: float, ran: float, x: float) -> tuple[float, float]:
    """The farthest a push gets one way and either way (``toward``, ``ran``), with a point
    ``x`` that way of it."""
    return max(toward, x), max(ran, abs(x))


def _cuts(breaks: list[float], total: float) -> list[float]:
    """0, the ``breaks`` inside (0, total) ascending, once each, and ``total``."""
    cuts = [0.0]
    for b in sorted(breaks):  # (no set: hashing floats is no cheaper than the sort)
        if cuts[-1] < b < total:
            cuts.append(b)
    cuts.append(total)
    return cuts


def _merged(cuts: list[float], more: list[float]) -> list[float]:
    """Two ``_cuts`` of one push as one: ascending, each time once."""
    out: list[float] = []
    i, k = 0, 0
    while i < len(cuts) or k < len(more):
        if k == len(more) or (i < len(cuts) and cuts[i] <= more[k]):
            t = cuts[i]
            i += 1
        else:
            t = more[k]
            k += 1
        if not out or out[-1] < t:
            out.append(t)
    return out


def _add_roots(out: list[float], t_start: float, t: float, c2: float, c1: float,
               c0: float) -> None:  # fmt: skip
    """The roots of c2 b^2 + c1 b + c0 inside a piece (0 < b < t) that starts at
    ``t_start``, appended to ``out`` as times from the push's start."""
    r1, r2 = quadratic_root_pair(c2, c1, c0)
    if 0.0 < r1 < t:  # (False for NaN)
        out.append(t_start + r1)
    if 0.0 < r2 < t:
        out.append(t_start + r2)


class Region(ABC):
    """A set of times (or speeds) by membership: what ``bisect_edge`` bisects. A native
    class, so that the compiled bisection calls it unboxed (a closure is a Python call
    with boxed floats)."""

    @abstractmethod
    def inside(self, t: float) -> bool:
        """Whether ``t`` is in the set."""


class _Piece:
    """One piece of a push, with the state at its start (from the push's start, p = 0): a
    native object, read without unboxing a tuple of boxed floats at every sample."""

    __slots__ = ("a", "j", "p", "t", "v")

    def __init__(self, t: float, j: float, p: float, v: float, a: float) -> None:
        self.t, self.j, self.p, self.v, self.a = t, j, p, v, a


class PushMiss(Region):
    """How far pushing for t along ``push``, then the transition of ``shape`` to the end,
    ends from the target (``at``; ``inside``: where that shape reaches the end state), and
    the landings found from samples fed in order of time (``add``, ``sample``; ``scan``
    feeds them for one shape): each sign change (or a sample on the target within
    rounding) between two defined neighbours, solved. One native object per push: the
    root searches call it unboxed, and the samples need no lists."""

    __slots__ = ("f_last", "landings", "pieces", "push", "scale", "shape", "solver",
                 "speed_bound", "t_from", "t_last", "t_to", "total", "touch")  # fmt: skip

    def __init__(self, solver: MoveSolver, push: Pieces) -> None:
        self.solver, self.push, self.shape = solver, push, 0.0
        # (each piece from the state at its start: ``pushed_to`` runs one piece, not all
        # before it, at each of some sixty samples a plan)
        self.pieces: list[_Piece] = []
        p, v, a = 0.0, solver.v, solver.a
        for t, j in push:
            self.pieces.append(_Piece(t, j, p, v, a))
            p, v, a = evaluate(p, v, a, j, t)
        self.total = duration(push)
        self.scale = max(abs(solver.d), solver.p_scale)
        # A sample on the target within rounding lands too, crossing or not: at the critical
        # distance the longest push lands exactly (and the cruise at vmax is 0 long).
        self.touch = END_TOL * self.scale
        self.speed_bound = solver._speed_bound()
        self.landings: list[Pieces] = []
        self.t_last, self.f_last = 0.0, math.nan
        # The push times a landing can be between (``MoveSolver._landing_window``).
        self.t_from, self.t_to = 0.0, math.inf

    def scan(self, shape: float, cuts: list[float]) -> None:
        """The landings of the push followed by ``shape`` (``cuts``: the ``_cuts`` of the
        push's ``MoveSolver._shape_breaks`` of its sign), added to ``landings``: to rest or
        a moving end at a = 0 (``shape`` 0) the first of a scan of the push, else each one
        where the shape reaches the end state (``where_defined``)."""
        self.shape, self.t_last, self.f_last = shape, 0.0, math.nan
        if shape != 0.0:
            self.where_defined(cuts)
            return
        found = len(self.landings)
        for k in range(LANDING_SCAN + 1):
            self.sample(self.total * k / LANDING_SCAN)
            if len(self.landings) > found:
                break  # the shortest push that lands

    def at(self, tau: float) -> float:
        """How far ``solver.pushed(push, tau, shape)`` ends from the target (its distance
        minus d; NaN where that shape cannot reach the end state; whether it passes vmax on
        the way is for the landing to check, so that the miss is continuous across that
        edge)."""
        solver = self.solver
        p, v, a = self.pushed_to(tau)
        if self.shape == 0.0:
            return p + solver._to_end_distance(v, a) - solver.d
        # the tail as _end_shaped's, run piece by piece as integrate runs them
        t1, j1, hold, t2, j2 = solver._shaped_times(v, a, self.shape)
        if j1 == 0.0:
            return math.nan
        p, v, a = run_piece(p, v, a, j1, t1)
        if not math.isnan(hold):
            p, v, a = run_piece(p, v, a, 0.0, hold)
        if not math.isnan(t2):
            p, v, a = run_piece(p, v, a, j2, t2)
        return p - solver.d

    def pushed_to(self, tau: float) -> tuple[float, float, float]:
        """(p, v, a) after pushing for ``tau`` (from the solver's start, p = 0)."""
        last = len(self.pieces) - 1
        if last < 0:
            return 0.0, self.solver.v, self.solver.a
        # Whole pieces off ``tau`` one by one (as ``MoveSolver.pushed`` truncates the push:
        # a landing is built from the very state its search found).
        k = 0
        piece = self.pieces[0]
        while k < last and not tau <= piece.t:  # (NaN: to the end, as min() takes it)
            tau -= piece.t
            k += 1
            piece = self.pieces[k]
        return evaluate(piece.p, piece.v, piece.a, piece.j, min(piece.t, tau))

    def inside(self, t: float) -> bool:
        return not math.isnan(self.at(t))

    def sample(self, t: float) -> float:
        """``at(t)``, added as the next sample."""
        f = self.at(t)
        self.add(t, f)
        return f

    def add(self, t: float, f: float) -> None:
        """The next sample (t, f(t)): a landing between it and the one before, where f
        crosses 0 or either lies on the target."""
        lo, f_lo = self.t_last, self.f_last
        self.t_last, self.f_last = t, f
        if math.isnan(f_lo) or math.isnan(f):
            return  # (no landing across a shape that cannot reach)
        if (f_lo < 0.0) != (f < 0.0) or abs(f_lo) <= self.touch or abs(f) <= self.touch:
            self._land(lo, f_lo, t, f)

    def _land(self, lo: float, f_lo: float, hi: float, f_hi: float) -> None:
        """The landing between ``lo`` and ``hi`` (the error there ``f_lo`` and ``f_hi``), if
        it lands and keeps vmax. The end is as exact as the positions the move passes
        through: a move that runs far out and back lands to the rounding of how far it ran
        (searched to the least of that, so that a tiny move near rest lands too)."""
        solver, scale = self.solver, self.scale
        ran_lo = abs(self.pushed_to(lo)[0])
        tol = END_TOL * max(max(10.0 * scale, ran_lo), 1e-300)
        # (the error's own rounding: the move's positions relative to its start)
        noise = _NOISE_ULPS * 2.0**-52 * max(abs(solver.d), ran_lo)
        tau, f = _illinois(self, lo, f_lo, hi, f_hi, scale, tol, noise)
        ran = abs(self.pushed_to(tau)[0])
        if not abs(f) <= END_TOL * max(max(10.0 * scale, ran), 1e-300):
            return  # (NaN too: the search ended where the shape does not reach)
        pieces = solver.pushed(self.push, tau, self.shape)
        if peak_speed(pieces, solver.v, solver.a) <= self.speed_bound:
            self.landings.append(pieces)  # (else it lands, but passes vmax on the way)

    def grid(self, lo: float, hi: float) -> None:
        """The ``SHAPED_SCAN`` grid's points strictly between ``lo`` and ``hi``, sampled
        (from the one before ``lo``, the rounding of its index aside)."""
        k = max(0, int(lo / self.total * SHAPED_SCAN) - 1) if self.total > 0.0 else 0
        while k <= SHAPED_SCAN:
            t = self.total * k / SHAPED_SCAN
            if t >= hi:
                break
            if lo < t:
                self.sample(t)
            k += 1

    def where_defined(self, cuts: list[float]) -> None:
        """Samples over the push where the shape reaches the end state. It does (f is not
        NaN) on whole intervals between the ``cuts`` (of ``MoveSolver._shape_breaks``: where
        its conditions on the state change), to the breaks' rounding (which, with a large
        speed and a small change of it, can be far more than the times' own). So each
        interval is tried at its ends and its middle: one where the middle reaches it is
        sampled at its ends (the last point before an edge, to rounding, see
        ``_last_defined``), its middle and the grid's points inside; one where only an end
        does, a window that opens at that break, from the end to its edge, with the grid's
        points inside. Elsewhere one NaN sample stands between the others (no landing
        across it). Intervals outside the landing window (``t_from``..``t_to``) are not
        sampled."""
        first = 0
        while first < len(cuts) - 1 and cuts[first + 1] <= self.t_from:
            first += 1
        f_hi = self.at(cuts[first])
        for i in range(first, len(cuts) - 1):
            lo, hi = cuts[i], cuts[i + 1]
            if lo >= self.t_to:
                return
            f_lo, f_hi = f_hi, self.at(hi)
            mid = 0.5 * (lo + hi)
            f_mid = self.at(mid)
            if not math.isnan(f_mid):
                t, f_t = _last_defined(self, mid, lo, f_lo)
                self.add(t, f_t)
                self.grid(lo, mid)
                self.add(mid, f_mid)
                self.grid(mid, hi)
                t, f_t = _last_defined(self, mid, hi, f_hi)
                self.add(t, f_t)
                continue
            if not math.isnan(f_lo):  # a window after the break at lo
                edge = _edge(self, lo, mid, near_good=True)
                self.add(lo, f_lo)
                self.grid(lo, edge)
                self.sample(edge)
            self.add(mid, f_mid)
            if not math.isnan(f_hi):  # a window before the break at hi
                edge = _edge(self, hi, mid, near_good=True)
                self.sample(edge)
                self.grid(edge, hi)
                self.add(hi, f_hi)


def _last_defined(f: PushMiss, inside: float, end: float, f_end: float) -> tuple[float, float]:
    """(t, f(t)) at the point nearest ``end`` (an interval's end, ``f_end`` its value) on
    the way from ``inside`` where ``f`` is defined: ``end`` itself, or, where the edge there
    is off by rounding, the last defined point next to it (``_edge``)."""
    if not math.isnan(f_end):
        return end, f_end
    edge = _edge(f, inside, end, near_good=False)
    return edge, f.at(edge)


def _edge(f: PushMiss, good: float, bad: float, near_good: bool) -> float:
    """The last point from ``good`` (f defined) toward ``bad`` (NaN) where ``f`` is
    defined, known to lie near one of them (a break, to its rounding): that one's next
    number first, then points ever farther from it (a handful of ulps first), then bisected
    to the last bit, in a few evaluations where a bisection of the whole gap takes some
    fifty."""
    anchor, other = (good, bad) if near_good else (bad, good)
    # Mostly the edge is that one to the last bit (of 1,450 in 400 plans, 1,256): the next
    # number toward the other end is past it already.
    last = math.nextafter(anchor, other)
    if f.inside(last) != near_good:
        return anchor if near_good else last
    for k in (48, 32, 16, 8, 1):
        t = anchor + (other - anchor) * 2.0**-k
        if f.inside(t) != near_good:  # past the edge, seen from the anchor
            return bisect_edge(f, last, t) if near_good else bisect_edge(f, t, last)
        last = t
    return bisect_edge(f, last, other) if near_good else bisect_edge(f, other, last)


def bisect_edge(region: Region, good: float, bad: float) -> float:
    """The last point on the ``good`` side of where ``region`` ends, between ``good``
    (inside) and ``bad`` (not), by bisection to the last bit."""
    for _ in range(ROOT_ITERATIONS):
        mid = 0.5 * (good + bad)
        if mid in (good, bad):
            break
        if region.inside(mid):
            good = mid
        else:
            bad = mid
    return good


def _illinois(f: PushMiss, lo: float, f_lo: float, hi: float, f_hi: float, p_scale: float,
              tol_at_most: float = math.inf,
              noise: float = 0.0) -> tuple[float, float]:  # fmt: skip
    """A root of ``f.at`` on [lo, hi] (``f_lo``, ``f_hi``: its values there, which the
    caller has) and f there: regula falsi with the Illinois fix, safeguarded by bisection.

    The distance can be flat over part of the bracket (pushing along the stop's own first arc
    changes nothing), where regula falsi alone crawls; a bisection step follows two steps
    that together neither halved the bracket nor cut |f| to a quarter (regula falsi often
    closes in from one side, the bracket staying wide while |f| falls fast: a bisection
    after each step that failed to halve the bracket took 13.9 evaluations a search, after
    two such 9.6 on the bench's accelerating plans, this 6.7 on their slowest). The
    tolerance follows the scale of the problem, but never exceeds END_TOL of the positions
    ``p_scale``: with vmax high against amax**2/jmax f(hi) is huge, and a tolerance taken
    from it alone ended short moves short (nor ``tol_at_most``, the caller's); nor is it
    below ``noise``, the rounding of f itself, where further steps only wander.
    """
    tol = min(1e-15 * max(abs(f_lo), abs(f_hi)), END_TOL * max(p_scale, abs(f_lo)))
    tol = min(max(tol, noise), tol_at_most)
    if abs(f_lo) <= tol or (f_lo < 0.0) == (f_hi < 0.0):
        return (lo, f_lo) if abs(f_lo) <= abs(f_hi) else (hi, f_hi)
    side = 0
    bisect = False
    x, f_x = lo, f_lo
    width, before = hi - lo, math.inf
    # |f| now and two steps before: regula falsi often closes in from one side, the bracket
    # staying wide while |f| falls fast; only where neither shrinks is it crawling.
    err, err_last, err_before = min(abs(f_lo), abs(f_hi)), math.inf, math.inf
    for _ in range(ROOT_ITERATIONS):
        width, before = hi - lo, width
        err_last, err_before = err, err_last
        x = 0.5 * (lo + hi) if bisect else (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        if not lo < x < hi:
            x = 0.5 * (lo + hi)
        f_x = f.at(x)
        if abs(f_x) <= tol:
            return x, f_x
        if (f_x < 0.0) == (f_lo < 0.0):
            lo, f_lo = x, f_x
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = x, f_x
            if side == 1:
                f_lo *= 0.5
            side = 1
        if hi - lo <= 4e-16 * max(abs(lo), abs(hi)):
            break
        err = abs(f_x)
        bisect = hi - lo > 0.5 * before and err > 0.25 * err_before and not bisect
    return x, f_x


def solver_for(start: State, target: float, limits: Limits, v_end: float = 0.0,
            a_end: float = 0.0) -> tuple[Normalized, MoveSolver]:  # fmt: skip
    n = normalized(start, limits, a_end)
    p0 = start.p
    d = (target - p0) / n.p
    if not math.isfinite(d):
        raise PlanningError(f"target {target!r} is too far from {p0!r} for these limits")
    p_scale = max(abs(p0), abs(target)) / n.p
    return n, MoveSolver(start.v / n.v, start.a / n.a, d, n.vmax, n.dmax, p_scale,
                          v_end / n.v, a_end / n.a)  # fmt: skip


def normalized(start: State, limits: Limits, a_end: float = 0.0) -> Normalized:
    """The planner's units for ``limits`` (an acceleration limit that cannot bind brought
    down, see ``reachable``); refuses a start state far beyond them."""
    if abs(start.a) > _MAX_START_RATIO * max(limits.amax, limits.decel):
        raise PlanningError(f"start acceleration {start.a!r} is far beyond amax {limits.amax!r}")
    limits = reachable(limits, start, a_end)
    n = Normalized(limits)
    if abs(start.v) > _MAX_START_RATIO * max(limits.vmax, n.v):
        raise PlanningError(f"start velocity {start.v!r} is far beyond vmax {limits.vmax!r}")
    return n


def reachable(limits: Limits, start: State, a_end: float = 0.0) -> Limits:
    """``limits`` in numbers the planner can use, planning the same motion: a jmax that
    would pass vmax*jmax/amax^2 = 1e12 brought down to it (``shapes.planned_jmax``: the
    jerk phases then last less than a duration can resolve), and an amax or dmax far above
    any acceleration a plan from ``start`` (to a target acceleration ``a_end``) can reach
    ("no limit", say 1e12) brought down to a bound it never passes. A transition's peak
    acceleration is at most sqrt(jmax * dv + max(a0, a_end)**2), dv at most |v0| + vmax
    (+ a0**2 / 2 jmax); the bound doubles that.

    >>> round(reachable(Limits(vmax=1.0, amax=1e12, jmax=1.0), State()).amax, 6)
    2.828427
    >>> reachable(Limits(vmax=1.0, amax=1.0, jmax=math.inf), State()).jmax
    1000000000000.0
    """
    vmax, amax, decel, jmax_asked = limits.vmax, limits.amax, limits.decel, limits.jmax
    jmax = planned_jmax(vmax, amax, jmax_asked)
    if jmax != jmax_asked:
        limits = replace(limits, jmax=jmax)
    a0 = max(abs(start.a), abs(a_end))
    span = vmax + max(abs(start.v), vmax)
    bound = 2.0 * (math.sqrt(jmax * span) + a0)
    if amax <= bound and decel <= bound:
        return limits
    return replace(limits, amax=min(amax, bound), dmax=min(decel, bound))


def solve_bracketed(
    miss: Callable[[float], tuple[float, float]],
    lo: float,
    hi: float,
    tol: float,
    start: float,
    below_at_lo: bool,
) -> float:
    """A root of ``miss`` (value, slope) between ``lo`` and ``hi``, where its value changes
    sign (``below_at_lo``: it is below 0 at ``lo``), from ``start``: Newton's method kept
    inside the shrinking bracket, bisection where it would leave it or the slope is no
    help (0 or infinite)."""
    speed = start
    for _ in range(ROOT_ITERATIONS):
        f, slope = miss(speed)
        if abs(f) <= tol:
            break
        if (f < 0.0) == below_at_lo:
            lo = speed
        else:
            hi = speed
        if hi - lo <= 4e-16 * hi:
            break
        if slope == 0.0 or math.isinf(slope):
            speed = 0.5 * (lo + hi)
            continue
        step = speed - f / slope
        if abs(step - speed) <= 4e-16 * speed:
            break  # rounding: what is left is below what the values can say
        speed = step if lo < step < hi else 0.5 * (lo + hi)
    return speed
