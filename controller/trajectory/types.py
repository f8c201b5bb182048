"""Input types of the trajectory generator: kinematic limits, a kinematic state, and its error."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from numbers import Real

from controller.trajectory.ranges import (  # noqa: F401 (the ranges, exported here too)
    DMAX_RATIO_RANGE,
    LIMIT_RANGE,
    VMAX_RATIO_RANGE,
    limits_problem,
)


class PlanningError(ValueError):
    """A trajectory cannot be planned from these inputs; the message names the bad value."""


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
            object.__setattr__(self, "vmax", vmax)
            object.__setattr__(self, "amax", amax)
            object.__setattr__(self, "jmax", jmax)
        problem = limits_problem(vmax, amax, jmax, dmax)
        if problem is not None:
            raise PlanningError(problem)
        object.__setattr__(self, "dmax", dmax)
        object.__setattr__(self, "decel", dmax)

    @classmethod
    def checked(cls, vmax: float, amax: float, jmax: float, dmax: float) -> Limits:
        """Limits of floats that ``ranges.limits_problem`` has passed (the planner's own,
        derived from checked ones), without checking them again."""
        out = object.__new__(cls)
        setattr_ = object.__setattr__  # (frozen: the dataclass's own way in)
        setattr_(out, "vmax", vmax)
        setattr_(out, "amax", amax)
        setattr_(out, "jmax", jmax)
        setattr_(out, "dmax", dmax)
        setattr_(out, "decel", dmax)
        return out


@dataclass(frozen=True, slots=True, init=False)
class State:
    """Position, velocity and acceleration of one axis at one instant."""

    p: float = 0.0
    v: float = 0.0
    a: float = 0.0

    def __init__(self, p: float = 0.0, v: float = 0.0, a: float = 0.0) -> None:
        # A State is made per plan and per cycle: the common case (finite floats; NaN
        # fails the comparisons too) without a call per field, set through the slots
        # themselves (a frozen dataclass's own __init__ and __post_init__ took 3x as long).
        if not (type(p) is float and type(v) is float and type(a) is float
                and -_INF < p < _INF and -_INF < v < _INF and -_INF < a < _INF):  # fmt: skip
            p = check_number("State.p", p)
            v = check_number("State.v", v)
            a = check_number("State.a", a)
        _SET_P(self, p)
        _SET_V(self, v)
        _SET_A(self, a)


_INF = math.inf
# (the slots' own setters: a frozen dataclass refuses plain assignment)
_SET_P, _SET_V, _SET_A = (vars(State)[name].__set__ for name in ("p", "v", "a"))
