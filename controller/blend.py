"""Coordinated paths through waypoints, their corners blended within a path tolerance (as
LinuxCNC's G64 P): the straight segments of a program's coordinated moves, run as one motion.

Each segment is its own straight-line move (``plans.line``: every axis on one normalized
profile), to rest at its waypoint. A corner is blended by starting the next segment before the
one into the corner has ended and adding the two (superposition): outside the overlap only one
segment moves, so the path is exactly the programmed straight line there; inside it, the path
cuts the corner. Each overlap is the longest that keeps the path within ``tolerance`` of the
programmed segments and every axis within the limits of both segments (found by bisection on
the overlap, then the whole path is checked segment by segment, exactly, as every plan is).
The sum of constant-jerk pieces is constant-jerk, so the path is an ordinary trajectory per
axis. A tolerance of 0 is an exact stop at the corner.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller import plans
from controller.config import AxisConfig
from controller.trajectory import Limits, PlanningError, State, Trajectory, bounded

# Overlaps are searched on a grid of _GRID candidates, refined _GRIDS times (to 1/_GRID**_GRIDS
# of the room); samples per candidate for the limit and tolerance check.
_GRID = 16
_GRIDS = 2
_SAMPLES = 32
_SLACK = 1e-9  # relative: rounding in a limit check on samples


@dataclass
class Path:
    """A planned path: per axis one trajectory; its segments' start times and corner
    overlaps (seconds from the path's start), for a replan that starts on a straight part."""

    trajs: list[Trajectory]
    waypoints: list[list[float]]  # per segment, per axis: where it ends
    starts_s: list[float]
    durations: list[float]  # per segment
    overlaps_s: list[float]  # per corner (between segment k and k+1)

    def segment_at(self, t: float) -> int | None:
        """The segment moving alone at ``t`` (a straight part), or None inside a blend."""
        for k, start in enumerate(self.starts_s):
            end = start + self.durations[k]
            if t < start or t > end:
                continue
            before = self.overlaps_s[k - 1] if k > 0 else 0.0
            after = self.overlaps_s[k] if k < len(self.overlaps_s) else 0.0
            if start + before <= t <= end - after:
                return k
        return None


def plan_path(starts: Sequence[State], waypoints: Sequence[Sequence[float]],
              limits: Sequence[Sequence[Limits]], cfgs: Sequence[AxisConfig],
              tolerances: Sequence[float]) -> Path:  # fmt: skip
    """The path from ``starts`` through ``waypoints`` (per segment, per axis), each segment
    under its ``limits`` (per segment, per axis), corner k blended within ``tolerances[k]``
    (user units; 0: an exact stop). InputError if a segment cannot be planned or leaves the
    soft limits."""
    n = len(waypoints)
    if n == 0 or len(limits) != n or len(tolerances) != n - 1:
        raise PlanningError("a path needs one set of limits per waypoint, one tolerance per corner")
    segments: list[list[Trajectory]] = []
    where = list(starts)
    for k in range(n):
        segments.append(plans.line(where, list(waypoints[k]), list(limits[k]), cfgs))
        where = [State(p) for p in waypoints[k]]
    durations = [seg[0].duration for seg in segments]
    overlaps = []
    used = 0.0  # the part of the segment already overlapped at its start
    for k in range(n - 1):
        room = max(0.0, min(durations[k] - used, durations[k + 1]))
        both = [min_limits(a, b) for a, b in zip(limits[k], limits[k + 1], strict=True)]
        corner = _Corner(segments[k], segments[k + 1], np.array(waypoints[k], dtype=float), both)
        overlaps.append(_longest(corner, room, tolerances[k]))
        used = overlaps[-1]
    for _ in range(8):  # the exact check; a rare peak between samples: shorter overlaps
        path = _compose(segments, durations, overlaps, waypoints, starts, cfgs)
        try:
            for traj, start, cfg in zip(path.trajs, starts, cfgs, strict=True):
                bounded(traj, cfg.limits, start)
                plans.check_path(traj, start, cfg, "the blended path")
            return path
        except PlanningError:
            overlaps = [0.7 * o for o in overlaps]
    return _compose(segments, durations, [0.0] * (n - 1), waypoints, starts, cfgs)


def min_limits(a: Limits, b: Limits) -> Limits:
    return Limits(vmax=min(a.vmax, b.vmax), amax=min(a.amax, b.amax),
                  dmax=min(a.decel, b.decel), jmax=min(a.jmax, b.jmax))  # fmt: skip


@dataclass
class _Corner:
    into: list[Trajectory]  # per axis
    out: list[Trajectory]
    corner: np.ndarray
    limits: list[Limits]


def _longest(c: _Corner, room_s: float, tolerance: float) -> float:
    """The longest overlap up to ``room_s`` within ``tolerance`` and the limits: a grid of
    candidates at once, then a finer grid below the first that fails."""
    if tolerance <= 0.0 or room_s <= 0.0:
        return 0.0
    lo, hi = 0.0, room_s
    for _ in range(_GRIDS):
        candidates = lo + (hi - lo) * np.arange(1, _GRID + 1) / _GRID
        fits = _fits(c, candidates, tolerance)
        if fits.all():
            return float(candidates[-1])
        first_bad = int(np.argmin(fits))
        lo, hi = (
            (float(candidates[first_bad - 1]) if first_bad else lo),
            float(candidates[first_bad]),
        )
    return lo


def _fits(c: _Corner, overlaps_s: np.ndarray, tolerance: float) -> np.ndarray:
    """For each overlap: whether the two segments added stay within both segments' limits
    and pass the corner within ``tolerance`` (sampled: the path passes at most as far from
    the corner as the nearest sample, so the tolerance holds)."""
    end = c.into[0].duration
    frac = np.linspace(0.0, 1.0, _SAMPLES)
    tau = overlaps_s[:, None] * frac[None, :]  # time in the next segment
    t = (end - overlaps_s)[:, None] + tau  # time in the segment into the corner
    ok = np.ones(len(overlaps_s), dtype=bool)
    d2 = np.zeros_like(t)
    for i, (a, b, lim) in enumerate(zip(c.into, c.out, c.limits, strict=True)):
        sa, sb = a.sample(t.ravel()), b.sample(tau.ravel())
        p, v, acc, jerk = (sa[k].reshape(t.shape) + sb[k].reshape(t.shape) for k in range(4))
        a_lim = np.where(acc * v > 0.0, lim.amax, lim.decel) * (1 + _SLACK)
        ok &= (np.abs(v) <= lim.vmax * (1 + _SLACK)).all(axis=1)
        ok &= (np.abs(acc) <= a_lim).all(axis=1)
        ok &= (np.abs(jerk) <= lim.jmax * (1 + _SLACK)).all(axis=1)
        d2 += (p - 2.0 * c.corner[i]) ** 2  # from the corner (b starts at it)
    return ok & (np.sqrt(d2.min(axis=1)) <= tolerance)


def _compose(segments: list[list[Trajectory]], durations: list[float], overlaps: list[float],
             waypoints: Sequence[Sequence[float]], starts: Sequence[State],
             cfgs: Sequence[AxisConfig]) -> Path:  # fmt: skip
    """Each axis's sum of its segments, segment k starting ``overlaps[k-1]`` before k-1 ends."""
    starts_s = [0.0]
    for k in range(1, len(segments)):
        starts_s.append(starts_s[-1] + durations[k - 1] - overlaps[k - 1])
    trajs = []
    for i, (start, cfg) in enumerate(zip(starts, cfgs, strict=True)):
        edges: list[tuple[float, float]] = []  # (time, jerk change)
        for k, seg in enumerate(segments):
            t = starts_s[k]
            previous = 0.0
            for piece in seg[i].segments:
                edges.append((t, piece.jerk - previous))
                previous = piece.jerk
                t += piece.duration
            edges.append((t, -previous))
        edges.sort()
        pieces, jerk, t = [], 0.0, 0.0
        for when, change in edges:
            if when > t:
                pieces.append((when - t, jerk))
                t = when
            jerk += change
        trajs.append(Trajectory((start.p, start.v, start.a), pieces, end_p=waypoints[-1][i],
                                end_v=0.0, a_scale=cfg.limits.amax))  # fmt: skip
    return Path(trajs, [list(w) for w in waypoints], starts_s, durations, overlaps)
