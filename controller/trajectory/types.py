"""Input types of the trajectory generator: kinematic limits, a kinematic state, and its error."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from numbers import Real

from controller.trajectory.shapes import JERK_RATIO_MAX, planned_jmax


class PlanningError(ValueError):
    """A trajectory cannot be planned from these inputs; the message names the bad value."""


# The limit ratios the planner represents exactly (docs/trajectories.md; the property tests
# in tests/test_trajectory.py run them to their edges). The planner works in units where
# amax = jmax = 1; in those units vmax is vmax * jmax / amax**2 and dmax is dmax / amax.
LIMIT_RANGE = (1e-100, 1e100)  # each limit alone: its cube stays a normal float
# vmax * jmax / amax**2: below 1 amax is never reached; the planner brings such an amax
# down to what a plan can reach (solver.reachable), so "no limit" (1e12 and more) works.
# Above the upper end the jerk phases last under 1e-12 of the time to reach vmax, less than
# a duration can resolve: the planner plans with jmax brought down to that ratio
# (``shapes.planned_jmax``), the acceleration-limited profile to 1e-12, so jmax may be anything
# larger, math.inf meaning "no jerk limit".
VMAX_RATIO_RANGE = (1e-100, JERK_RATIO_MAX)
DMAX_RATIO_RANGE = (1e-6, 1e6)  # dmax / amax


def check_number(name: str, value: object, *, positive: bool = False) -> float:
    """Return ``value`` as a float, or raise PlanningError naming ``name``.

    Booleans are refused: ``True`` is an int to Python but never a meant speed.
    """
    if type(value) is float:  # the common case, without the slow check against numbers.Real
        if math.isfinite(value) and (value > 0.0 or not positive):
            return value
    elif isinstance(value, bool) or not isinstance(value, Real):
        raise PlanningError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    number = float(value)
    if not math.isfinite(number):
        raise PlanningError(f"{name} must be finite, got {number!r}")
    if positive and number <= 0.0:
        raise PlanningError(f"{name} must be > 0, got {number!r}")
    return number


# The limits by name, in the order every surface lists them (config, CLI, API, reports).
LIMIT_NAMES = ("vmax", "amax", "dmax", "jmax")


@dataclass(frozen=True, slots=True, kw_only=True)
class Limits:
    """Kinematic limits of one axis, all > 0 and finite, in user units and seconds;
    ``jmax`` may be ``math.inf``: no jerk limit, the acceleration-limited profile.

    ``amax`` bounds |a| while the axis speeds up, ``dmax`` while it slows down
    (``dmax`` defaults to ``amax``). Keyword-only: a positional order is too easy to get
    wrong among four numbers of one kind.

    >>> Limits(vmax=1.0, amax=2.0, jmax=10.0).dmax
    2.0
    """

    vmax: float
    amax: float
    jmax: float
    dmax: float | None = None
    # ``dmax`` as a plain float (never None after construction): a field, not a property,
    # because the planner reads it several times a plan.
    decel: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        vmax, amax, jmax = self.vmax, self.amax, self.jmax
        dmax = amax if self.dmax is None else self.dmax
        lo, hi = LIMIT_RANGE
        # The common case (floats within range, jmax up to inf) without a call per field.
        if not (type(vmax) is float and type(amax) is float and type(jmax) is float
                and type(dmax) is float and lo <= vmax <= hi and lo <= amax <= hi
                and lo <= dmax <= hi and lo <= jmax):  # fmt: skip
            vmax = check_number("vmax", vmax, positive=True)
            amax = check_number("amax", amax, positive=True)
            if jmax != math.inf:  # "no jerk limit" (see shapes.planned_jmax)
                jmax = check_number("jmax", jmax, positive=True)
            dmax = check_number("dmax", dmax, positive=True)
            for name, value in (("vmax", vmax), ("amax", amax), ("jmax", jmax), ("dmax", dmax)):
                if not lo <= value <= (math.inf if name == "jmax" else hi):
                    raise PlanningError(f"{name} {value!r} is outside {lo:g}..{hi:g} (what the "
                                        "planner can represent)")  # fmt: skip
            object.__setattr__(self, "vmax", vmax)
            object.__setattr__(self, "amax", amax)
            object.__setattr__(self, "jmax", jmax)
        object.__setattr__(self, "dmax", dmax)
        object.__setattr__(self, "decel", dmax)
        self._check_as_a_set()

    def _check_as_a_set(self) -> None:
        """Refuse limits whose ratios the planner cannot represent (PlanningError naming them):
        each limit may be fine alone and the set still mean a zero-length or endless plan."""
        vmax, amax, dmax = self.vmax, self.amax, self.decel
        jmax = planned_jmax(vmax, amax, self.jmax)
        t_unit = amax / jmax  # the time to reach amax at full jerk
        p_unit = amax * t_unit * t_unit  # the distance covered meanwhile, roughly
        if not (math.isfinite(p_unit) and p_unit > 0.0 and t_unit > 0.0):
            raise PlanningError(
                f"amax {amax!r} and jmax {jmax!r} are too far apart to plan with "
                f"(amax/jmax = {t_unit:.3g} s)"
            )
        lo, hi = DMAX_RATIO_RANGE
        if not lo <= dmax / amax <= hi:
            raise PlanningError(
                f"dmax {dmax!r} is {dmax / amax:.3g} times amax {amax!r}; the planner "
                f"takes dmax/amax within {lo:g}..{hi:g}"
            )
        lo = VMAX_RATIO_RANGE[0]
        ratio = (vmax / amax) * (jmax / amax)  # in this order: no overflow on the way
        if not lo <= ratio:
            raise PlanningError(
                f"vmax {vmax!r} is out of proportion to amax {amax!r} and jmax "
                f"{jmax!r}: vmax*jmax/amax^2 = {ratio:.3g}, the planner takes {lo:g} or more"
            )


@dataclass(frozen=True, slots=True)
class State:
    """Position, velocity and acceleration of one axis at one instant."""

    p: float = 0.0
    v: float = 0.0
    a: float = 0.0

    def __post_init__(self) -> None:
        p, v, a = self.p, self.v, self.a
        if (type(p) is float and type(v) is float and type(a) is float  # the common case,
                and math.isfinite(p) and math.isfinite(v) and math.isfinite(a)):  # fmt: skip
            return  # without a call per field (a State is made per plan and per cycle)
        for name in ("p", "v", "a"):
            object.__setattr__(self, name, check_number(f"State.{name}", getattr(self, name)))
