"""Feed override: what a move still has to run, replanned live when the override changes.

The override k (0..1.5, `motion override PCT`) scales every move's limits as it is planned:
velocity by k, acceleration by k^2, jerk by k^3 (``plans.scaled``), so a path runs k times
as fast and stays the same path. A change replans the rest of every running move, outside
the loop, from where its axes will be commanded a few cycles on, for that cycle
(``Runtime.set_feed``): a move or a program's blended moves to the same
targets (``Legs``), a coordinated move along its line (``Line``), a path with blended
corners from its next straight part on (``PathRest``). Where the new limits cannot
hold from the state the axes are in (slowing from full speed), they are first braked into
them at the axes' own limits, so nothing passes a configured limit during the change. A
replan that would take an axis past the targets it still has (too near one to stop there
in time under the new limits: ``not_past``) is not taken: the move goes on as
planned, a path until a later segment where it can. At 0
the axes come to rest on the path at their own limits (a pause) and hold there, the move still
in charge, until a higher override resumes it from there.

Jogs, stops and homing are not fed: they run at their own limits whatever the override.
A stop of a coordinated move is planned here all the same, as 0 at the axes' own limits, so
that it too comes to rest on the path (``Runtime._stop_on_path``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from controller import blend, plans, program
from controller.config import AxisConfig
from controller.errors import InputError
from controller.guard import POSITION_SLACK_COUNTS
from controller.trajectory import Limits, PlanningError, State, Trajectory, plan_velocity

log = logging.getLogger(__name__)

MAX_OVERRIDE = 1.5


def override_of(percent: object) -> float:
    """The override (a fraction) of ``percent`` (0..150, as users give it); InputError."""
    ok = isinstance(percent, int | float) and not isinstance(percent, bool)
    if not ok or not 0.0 <= percent <= MAX_OVERRIDE * 100:  # type: ignore[operator]
        raise InputError(f"the override must be 0..{MAX_OVERRIDE * 100:g} %, got {percent!r}")
    return float(percent) / 100.0  # type: ignore[arg-type]


def status(k: float) -> dict:
    """The override as status shows it."""
    return {"override_pct": round(k * 100.0, 6), "paused": k == 0.0}


class Remainder(Protocol):
    """The rest of a running move, for its axes in order."""

    def axes(self) -> list[str]:
        """Its axes' names, in the order ``replan`` takes and gives them."""
        ...

    def replan(self, starts: list[State], k: float, elapsed_s: float) -> list[Trajectory]:
        """From the axes' commanded ``starts``, ``elapsed_s`` into what they run, under
        override ``k`` (0: to rest on the path). PlanningError or InputError if it cannot be
        planned; NotNow if not in this cycle."""
        ...

    def copy(self) -> Remainder:
        """A copy to replan ahead of time (``replan`` advances the remainder it is called
        on), put in its place once its axes take the plan it gave."""
        ...


class NotNow(Exception):
    """A remainder that cannot be replanned in this cycle (a path inside a blend, where it
    is on no straight line, or on a segment too near its end to slow down in time): tried
    again every cycle until it can."""


class PastTargets(PlanningError):
    """A replan that would take an axis past the targets it still has (``not_past``)."""


def not_past(trajs: list[Trajectory], starts: list[State], targets: list[list[float]],
             cfgs: list[AxisConfig]) -> list[Trajectory]:  # fmt: skip
    """``trajs``, a replan, unless it takes an axis beyond the span of where it is and the
    targets it still has (``targets``, per axis): PastTargets then. Slowed down on the way,
    the new limits may not stop an axis in time: a move to 20 mm at full speed, slowed to
    50 % at 10 mm, ran on to 30.2 mm and came back; a path overshot its corner by 10.5 mm
    where it may cut 0.5. (A PlanningError: the move goes on as planned, on target.)"""
    for traj, start, goal, cfg in zip(trajs, starts, targets, cfgs, strict=True):
        lo, hi = min(start.p, *goal), max(start.p, *goal)
        slack = POSITION_SLACK_COUNTS / cfg.counts_per_unit
        low, high = traj.extent()
        if low < lo - slack or high > hi + slack:
            worst = low if low < lo - slack else high
            raise PastTargets(
                f"slowed here, axis {cfg.name} cannot stop in time: it would run to "
                f"{worst:.6g} {cfg.unit}, past {lo if worst < lo else hi:.6g} {cfg.unit}"
            )
    return trajs


@dataclass
class Legs:
    """One axis's move, or a program's moves that blend (``program.plan_legs``): the legs
    not yet passed, and where the first of them starts."""

    cfg: AxisConfig
    origin: float
    legs: list[program.Leg]

    def axes(self) -> list[str]:
        return [self.cfg.name]

    def replan(self, starts: list[State], k: float, elapsed_s: float) -> list[Trajectory]:
        (start,) = starts
        # A leg's target is passed once the axis is at or beyond it, seen from where the
        # leg starts (between rest points a chain moves one way only).
        while len(self.legs) > 1:
            leg = self.legs[0]
            heading = leg.target - self.origin
            if heading != 0.0 and (start.p - leg.target) * heading < 0.0:
                break
            self.origin = leg.target
            self.legs.pop(0)
        if k == 0.0:
            return [plan_velocity(start, 0.0, self.cfg.limits)]
        return not_past([program.plan_legs(self.legs, self.cfg, start, k)[0]], starts,
                        [[leg.target for leg in self.legs]], [self.cfg])  # fmt: skip

    def copy(self) -> Legs:
        return Legs(self.cfg, self.origin, list(self.legs))


@dataclass
class Line:
    """A coordinated move's rest: its axes' targets and the move's limits."""

    cfgs: list[AxisConfig]
    targets: list[float]
    limits: list[Limits]
    mode: str

    def axes(self) -> list[str]:
        return [c.name for c in self.cfgs]

    def replan(self, starts: list[State], k: float, elapsed_s: float) -> list[Trajectory]:
        if k == 0.0:
            return plans.line_stop(starts, self.targets, self.cfgs)
        scaled = [plans.scaled(lim, k, c.limits) for lim, c in zip(self.limits, self.cfgs,
                                                                     strict=True)]  # fmt: skip
        return not_past(plans.line(starts, self.targets, scaled, self.cfgs, self.mode),
                        starts, [[t] for t in self.targets], self.cfgs)  # fmt: skip

    def copy(self) -> Line:
        return self  # (replan changes nothing of it)


@dataclass
class PathRest:
    """A program's coordinated steps with blended corners (``blend.py``): replanned where
    the path is straight (the segment it is on, and what follows), never inside a blend."""

    cfgs: list[AxisConfig]
    plan: program.PathPlan
    path: blend.Path | None  # as it runs now; None while a pause's stop runs or holds
    first: int = 0  # the plan's segment the running path (or the stop) is on
    not_before: int = 0  # the plan's segment a replan waits for (too near a waypoint)

    def axes(self) -> list[str]:
        return self.plan.names

    def replan(self, starts: list[State], k: float, elapsed_s: float) -> list[Trajectory]:
        first = self.first
        if self.path is not None:
            on = self.path.segment_at(elapsed_s)
            if on is None:
                raise NotNow
            first += on
        if k == 0.0:  # on the segment's line, short of its waypoint
            trajs = plans.line_stop(starts, self.plan.waypoints[first], self.cfgs)
            self.path, self.first = None, first
            return trajs
        if first < self.not_before:
            raise NotNow
        limits = [[plans.scaled(lim, k, c.limits) for lim, c in zip(row, self.cfgs, strict=True)]
                  for row in self.plan.limits[first:]]  # fmt: skip
        # Too near the waypoint ahead to slow down before it: from the next segment on. The
        # segment it is on, alone, says so first (a line; the path a search of every corner).
        ahead = self.plan.waypoints[first]
        targets = [[w[i] for w in self.plan.waypoints[first:]] for i in range(len(self.cfgs))]
        try:
            not_past(plans.line(starts, ahead, limits[0], self.cfgs), starts,
                     [[w] for w in ahead], self.cfgs)  # fmt: skip
            path = blend.plan_path(starts, self.plan.waypoints[first:], limits, self.cfgs,
                                   self.plan.tolerances[first:])  # fmt: skip
            not_past(path.trajs, starts, targets, self.cfgs)
        except PastTargets:
            self.not_before = first + 1
            raise NotNow from None
        self.path, self.first = path, first
        return path.trajs

    def copy(self) -> PathRest:
        return PathRest(self.cfgs, self.plan, self.path, self.first, self.not_before)


# A command's motion from its axes' start states: per axis its trajectory, and what it has
# to run under a later override (None: not fed, a jog).
MotionPlan = Callable[[list[State]], tuple[list[Trajectory], "Remainder | None"]]


class Prepared:
    """A command's motion planned as the command is queued (what cannot be planned is
    refused then, to its caller), kept for the cycle that starts it: ``at`` gives that
    very plan where the axes are commanded where they were then and the override is the
    same, and plans again, inside the cycle, only where they are not (the axes were
    still moving when it was queued). Planned only inside the cycle, a long plan held the
    loop past its deadlines: a program's path of 100 blended corners took 63 ms of one
    2 ms cycle, 30 deadlines missed, the SYNC a drive watches stopped for as long."""

    def __init__(self, plan: MotionPlan, starts: list[State], k: float, what: str) -> None:
        self._plan, self._what = plan, what
        self._starts, self._k = starts, k
        self._made = self._fed(starts, k)

    def at(self, starts: list[State], k: float) -> tuple[list[Trajectory], Remainder | None]:
        """The motion from ``starts`` under the override ``k``."""
        if starts == self._starts and k == self._k:
            return self._made
        return self._fed(starts, k)

    def _fed(self, starts: list[State], k: float) -> tuple[list[Trajectory], Remainder | None]:
        trajs, rest = self._plan(starts)
        if rest is not None and k != 1.0:
            trajs = replanned(rest, starts, k, self._what) or trajs
        return trajs, rest


def replanned(rem: Remainder, starts: list[State], k: float, what: str,
              elapsed_s: float = 0.0) -> list[Trajectory] | None:  # fmt: skip
    """``rem`` replanned under ``k``, or None (logged) if it cannot be: it then goes on as
    it was planned. NotNow passes through."""
    try:
        return rem.replan(starts, k, elapsed_s)
    except (PlanningError, InputError) as err:
        log.warning("%s: the override %g %% is not applied to it: %s", what, k * 100, err)
        return None
