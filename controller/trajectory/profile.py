"""A planned trajectory: a chain of constant-jerk segments and how to evaluate it.

Names: ``t`` is trajectory time in seconds (0 at the start of the profile); p, v, a, j are
position, velocity, acceleration and jerk in user units.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final, NamedTuple

import numpy as np

from controller.trajectory import poly as interpreted_poly  # for arrays, see poly.py
from controller.trajectory.poly import A_DUST, apex_speed, evaluate
from controller.trajectory.roots import first_cubic_root, first_quadratic_root, quadratic_roots
from controller.trajectory.shapes import same_speed

# The polynomial for numpy arrays: the same function, from the module a compiled copy of
# this one leaves interpreted (setup.py rewrites only dotted imports of the compiled ones).
_evaluate_arrays: Callable[..., Any] = interpreted_poly.evaluate

# Positions carry this relative rounding (a few ulp): a turning point within it of a queried
# position touches it.
_POSITION_ROUNDING: Final = 4 * 2.0**-52


class Segment(NamedTuple):
    """One constant-jerk piece: its duration, jerk and the state it starts from."""

    duration: float
    jerk: float
    p: float
    v: float
    a: float


class _Row:
    """One piece as ``at`` reads it every cycle: when it starts, the state it starts from,
    its jerk and duration (one object with its floats unboxed in the compiled copy, where a
    tuple row took seven allocations)."""

    __slots__ = ("a", "d", "j", "p", "t0", "v")

    def __init__(self, t0: float, p: float, v: float, a: float, j: float, d: float) -> None:
        self.t0 = t0
        self.p = p
        self.v = v
        self.a = a
        self.j = j
        self.d = d


class Trajectory:
    """Constant-jerk segments from ``start`` on; after the end it continues at constant velocity.

    >>> from controller.trajectory import Limits, State, plan_move
    >>> traj = plan_move(State(), 1.0, Limits(vmax=1.0, amax=1.0, jmax=1.0))
    >>> round(traj.at(traj.duration)[0], 12)
    1.0
    """

    __slots__ = ("_end", "_rows", "_segments", "duration")

    def __init__(
        self,
        start: tuple[float, float, float],
        pieces: Sequence[tuple[float, float]],
        end_p: float | None = None,
        end_v: float | None = None,
        a_scale: float = 0.0,
        end_a: float = 0.0,
        holds: tuple[float, ...] = (),
    ) -> None:
        """Chain ``pieces`` of (duration_s, jerk) from ``start`` = (p, v, a).

        ``end_p``, ``end_v`` and ``end_a`` pin the final state exactly (the planner's target);
        they differ from the integrated state only by rounding. ``a_scale`` is the
        acceleration limit, the scale of that rounding. After the end the trajectory goes on
        at ``end_a`` (constant velocity when it is 0, as every move to rest). ``holds``: the
        accelerations (> 0) a piece without jerk holds, the limits: an acceleration a ramp
        leaves within rounding of one is taken as it (a long hold would integrate the
        rounding of a ramp from a far larger acceleration).
        """
        a_dust = A_DUST * a_scale
        hold_top = 0.0
        for level in holds:  # (not max(holds): generic, boxed, in the compiled copy)
            hold_top = max(hold_top, level)
        hold_dust = A_DUST * hold_top  # a ramp from the largest leaves that
        p, v, a = start
        t = 0.0
        # Rows, not Segment records: building NamedTuples cost more than the rest of a plan
        # (``segments`` builds them on demand).
        rows: list[_Row] = []
        for duration, jerk in pieces:
            if duration <= 0.0:
                continue
            if jerk == 0.0 and a != 0.0 and holds:
                for level in holds:
                    if abs(abs(a) - level) <= hold_dust:
                        a = math.copysign(level, a)
            rows.append(_Row(t, p, v, a, jerk, duration))
            t += duration
            p, v, a = evaluate(p, v, a, jerk, duration)
            if -a_dust <= a <= a_dust:
                a = 0.0
        self.duration: float = t
        if end_p is not None:
            p = end_p
        if end_v is not None:
            v = end_v
        self._end = (p, v, end_a)
        self._rows: list[_Row] = rows
        self._segments: tuple[Segment, ...] | None = None

    @property
    def segments(self) -> tuple[Segment, ...]:
        """The constant-jerk pieces, each with the state it starts from."""
        if self._segments is None:
            self._segments = tuple(Segment(r.d, r.j, r.p, r.v, r.a) for r in self._rows)
        return self._segments

    @property
    def start(self) -> tuple[float, float, float]:
        """(p, v, a) at t = 0."""
        if self._rows:
            first = self._rows[0]
            return (first.p, first.v, first.a)
        return self._end

    @property
    def end(self) -> tuple[float, float, float]:
        """(p, v, a) at the end of the profile."""
        return self._end

    def then(self, after: Trajectory) -> Trajectory:
        """This trajectory and then ``after``, which starts where this one ends: one chain
        (the rows as they are, so neither is integrated again)."""
        chained = Trajectory(self._end, [])
        later = [_Row(self.duration + r.t0, r.p, r.v, r.a, r.j, r.d) for r in after._rows]
        chained._rows = [*self._rows, *later]
        chained.duration = self.duration + after.duration
        chained._end = after._end
        return chained

    def scaled(self, start: tuple[float, float, float], factor: float,
               end: tuple[float, float, float]) -> Trajectory:  # fmt: skip
        """This profile (from p = 0) times ``factor`` and shifted to ``start``'s position: one
        axis of a straight-line move whose normalized profile this is. ``start`` and
        ``end`` = (p, v, a) pin the first and the final state exactly (they differ from the
        scaled ones by rounding)."""
        out = Trajectory(end, [])
        p0 = start[0]
        rows = [_Row(r.t0, p0 + factor * r.p, factor * r.v, factor * r.a, factor * r.j, r.d)
                for r in self._rows]  # fmt: skip
        if rows:
            first = rows[0]
            rows[0] = _Row(0.0, p0, start[1], start[2], first.j, first.d)
        out._rows = rows
        out.duration = self.duration
        return out

    def peaks(self) -> tuple[float, float, float, float]:
        """The highest |v|, |a| while speeding up (a v > 0), |a| while slowing down, and
        |jerk| along the profile. a is linear in a piece and v quadratic: |a| peaks at the
        ends of the stretches between where v passes 0 (there it bounds both: just before,
        the axis slows; just after, it speeds up), |v| at the ends or where a passes 0. At
        rest the side is the way the axis goes next (or came from)."""
        v_top = up_top = down_top = j_top = 0.0
        for row in self._rows:  # (two-argument max: mypyc's unboxed one)
            v, a, j, d = row.v, row.a, row.j, row.d
            a_end = a + j * d
            v_end = v + d * (a + 0.5 * j * d)
            j_top = max(j_top, abs(j))
            v_top = max(max(v_top, abs(v)), abs(v_end))
            apex = apex_speed(v, a, j, d)  # where a passes 0 inside the piece, else v
            v_top = max(v_top, abs(apex))
            # A speed within the rounding of the speeds so far is 0: a hold that brakes to
            # v = 0 leaves dust, which the next piece would cross at once.
            v0 = 0.0 if same_speed(v, 0.0, v_top) else v
            v1 = 0.0 if same_speed(v_end, 0.0, v_top) else v_end
            # the piece's start: the side it moves off to; its end: the side it arrives from
            if (v0 if v0 != 0.0 else (a if a != 0.0 else j)) * a > 0.0:
                up_top = max(up_top, abs(a))
            else:
                down_top = max(down_top, abs(a))
            if (v1 if v1 != 0.0 else -(a_end if a_end != 0.0 else j)) * a_end > 0.0:
                up_top = max(up_top, abs(a_end))
            else:
                down_top = max(down_top, abs(a_end))
            if v0 * v1 > 0.0 and apex * v0 > 0.0:
                continue  # v keeps its sign: no crossing (most pieces; spares the roots)
            for t in quadratic_roots(0.5 * j, a, v0 - (v_end - v1)):  # (dust ends: at 0, d)
                if 1e-9 * d < t < (1.0 - 1e-9) * d:
                    both = abs(a + j * t)
                    up_top, down_top = max(up_top, both), max(down_top, both)
        return v_top, up_top, down_top, j_top

    def extent(self) -> tuple[float, float]:
        """The lowest and the highest position the profile passes, from its start to its
        end: each piece's ends and its turning points (where the velocity crosses 0)."""
        lo = hi = self._end[0]
        for row in self._rows:
            p, v, a, j, d = row.p, row.v, row.a, row.j, row.d
            lo, hi = min(lo, p), max(hi, p)
            for t in quadratic_roots(0.5 * j, a, v):
                if 0.0 < t < d:
                    q = evaluate(p, v, a, j, t)[0]
                    lo, hi = min(lo, q), max(hi, q)
        return lo, hi

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(p, v, a, j) at trajectory time ``t``; the start before 0, the end acceleration
        (0 but for a target state that has one) held after."""
        if t >= self.duration or not self._rows:
            p, v, a = self._end
            dt = t - self.duration if t > self.duration else 0.0
            p, v, a = evaluate(p, v, a, 0.0, dt)
            return (p, v, a, 0.0)
        rows = self._rows
        if t <= 0.0:
            first = rows[0]
            return (first.p, first.v, first.a, 0.0)
        lo, hi = 0, len(rows) - 1  # the last row that starts at or before t
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if rows[mid].t0 <= t:
                lo = mid
            else:
                hi = mid - 1
        row = rows[lo]
        p, v, a = evaluate(row.p, row.v, row.a, row.j, t - row.t0)
        return (p, v, a, row.j)

    def sample(self, ts: np.ndarray) -> np.ndarray:
        """Vectorized ``at``: an array of shape (4, len(ts)) holding p, v, a, j."""
        ts = np.asarray(ts, dtype=float)
        out = np.empty((4, ts.size))
        if not self._rows:
            p, v, _a = self._end
            out[0] = p + v * np.maximum(ts, 0.0)
            out[1] = v
            out[2:] = 0.0
            return out
        # Append the after-the-end state as one more jerk-free "segment" so one formula serves.
        t0 = np.array([*(r.t0 for r in self._rows), self.duration])
        p0, v0, a0, j0 = np.array([*((r.p, r.v, r.a, r.j) for r in self._rows),
                                   (*self._end, 0.0)]).T  # fmt: skip
        idx = np.searchsorted(t0, ts, side="right") - 1
        np.maximum(idx, 0, out=idx)  # before the start: the first segment at dt = 0
        dt = ts - t0[idx]
        np.maximum(dt, 0.0, out=dt)
        jerk = j0[idx]
        out[0], out[1], out[2] = _evaluate_arrays(p0[idx], v0[idx], a0[idx], jerk, dt)
        out[3] = jerk
        out[3][ts < 0.0] = 0.0
        return out

    def time_at_position(self, p: float, after: float = 0.0) -> float | None:
        """The first time at or after ``after`` that the profile is at position ``p`` (a cubic
        solve per segment; a turning point that only touches ``p`` counts), or None.

        Every crossing, one after the other: ``t = time_at_position(p)``, then
        ``time_at_position(p, after=t + dt)`` for the next.
        """
        if not math.isfinite(p) or not math.isfinite(after):
            return None
        after = max(after, 0.0)
        for row, seg in zip(self._rows, self.segments, strict=True):
            t0 = row.t0
            if t0 + seg.duration < after:
                continue
            touch = _POSITION_ROUNDING * max(abs(seg.p), abs(p))
            t = first_cubic_root(seg.jerk / 6.0, seg.a / 2.0, seg.v, seg.p - p,
                                       seg.duration, max(0.0, after - t0), touch)  # fmt: skip
            if t is not None:
                return t0 + t
        p_end, v_end, a_end = self._end
        start = max(after, self.duration)
        if a_end != 0.0:  # going on accelerating: a quadratic after the end
            later = [t for t in quadratic_roots(0.5 * a_end, v_end, p_end - p)
                     if t >= start - self.duration]  # fmt: skip
            return self.duration + later[0] if later else None
        if p_end + v_end * (start - self.duration) == p:
            return start
        if v_end != 0.0 and (p - p_end) / v_end >= start - self.duration:
            return self.duration + (p - p_end) / v_end
        return None

    def time_at_velocity(self, v: float) -> float | None:
        """The first time the profile reaches velocity ``v`` (a quadratic solve), or None."""
        if not math.isfinite(v):
            return None
        for row, seg in zip(self._rows, self.segments, strict=True):
            t0 = row.t0
            t = first_quadratic_root(seg.jerk / 2.0, seg.a, seg.v - v, seg.duration)
            if t is not None:
                return t0 + t
        _p, v_end, a_end = self._end
        if v_end == v:
            return self.duration
        if a_end != 0.0 and (v - v_end) / a_end > 0.0:
            return self.duration + (v - v_end) / a_end
        return None

    def __repr__(self) -> str:
        return f"Trajectory(duration={self.duration:.6g}s, segments={len(self.segments)})"
