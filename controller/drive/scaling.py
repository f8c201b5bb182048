"""Unit scaling between user units and the drive's own unit: int32 counts (never wrapped), or
an unrounded float for a drive that takes one."""

from __future__ import annotations

from dataclasses import dataclass, field

from controller.errors import InputError

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


@dataclass(frozen=True, slots=True)
class Scaling:
    """user = offset + sign * counts / counts_per_unit, with sign = -1 when inverted."""

    counts_per_unit: float
    invert: bool = False
    offset: float = 0.0

    _k: float = field(init=False, repr=False, compare=False)  # counts per unit, with sign

    def __post_init__(self) -> None:
        k = -self.counts_per_unit if self.invert else self.counts_per_unit
        object.__setattr__(self, "_k", k)

    def position_counts(self, position: float) -> int:
        """A user position as int32 counts; InputError if it cannot be represented."""
        counts = _int32((position - self.offset) * self._k)
        if counts is None:
            raise InputError(f"position {position!r} is outside the drive's int32 count range")
        return counts

    def velocity_counts(self, velocity: float) -> int:
        counts = _int32(velocity * self._k)
        if counts is None:
            raise InputError(f"velocity {velocity!r} is outside the drive's int32 count range")
        return counts

    def position_units(self, position: float) -> float:
        """A user position in the drive's own unit, unrounded (a drive that takes floats:
        ODrive's turns)."""
        return (position - self.offset) * self._k

    def velocity_units(self, velocity: float) -> float:
        return velocity * self._k

    def position(self, counts: float) -> float:
        return self.offset + counts / self._k

    def velocity(self, counts_per_s: float) -> float:
        return counts_per_s / self._k

    def distance(self, counts: float) -> float:
        """A count difference (e.g. following error) as a user-unit magnitude with sign."""
        return counts / self._k


def _int32(counts: float) -> int | None:
    """``counts`` rounded, or None if it is not finite or does not fit an int32."""
    try:
        rounded = round(counts)
    except (ValueError, OverflowError):  # NaN, infinity
        return None
    return rounded if INT32_MIN <= rounded <= INT32_MAX else None
