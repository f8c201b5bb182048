"""Input types of the trajectory generator: kinematic limits, a kinematic state, and its error."""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real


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


@dataclass(frozen=True, slots=True)
class Limits:
    """Kinematic limits of one axis, all > 0 and finite, in user units and seconds.

    ``amax`` bounds |a| while the axis speeds up, ``dmax`` while it slows down
    (``dmax`` defaults to ``amax``).

    >>> Limits(vmax=1.0, amax=2.0, jmax=10.0).dmax
    2.0
    """

    vmax: float
    amax: float
    jmax: float
    dmax: float | None = None

    def __post_init__(self) -> None:
        for name in ("vmax", "amax", "jmax"):
            object.__setattr__(
                self, name, check_number(f"Limits.{name}", getattr(self, name), positive=True)
            )
        dmax = self.amax if self.dmax is None else self.dmax
        object.__setattr__(self, "dmax", check_number("Limits.dmax", dmax, positive=True))

    @property
    def decel(self) -> float:
        """``dmax`` as a plain float (never None after construction)."""
        assert self.dmax is not None
        return self.dmax


@dataclass(frozen=True, slots=True)
class State:
    """Position, velocity and acceleration of one axis at one instant."""

    p: float = 0.0
    v: float = 0.0
    a: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p", "v", "a"):
            object.__setattr__(self, name, check_number(f"State.{name}", getattr(self, name)))
