"""Unit scaling between user units and drive counts (int32, never wrapped)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from controller.errors import InputError

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


@dataclass(frozen=True, slots=True)
class Scaling:
    """user = offset + sign * counts / counts_per_unit, with sign = -1 when inverted."""

    counts_per_unit: float
    invert: bool = False
    offset: float = 0.0

    @property
    def _k(self) -> float:
        return -self.counts_per_unit if self.invert else self.counts_per_unit

    def position_counts(self, position: float) -> int:
        """A user position as int32 counts; InputError if it cannot be represented."""
        counts = (position - self.offset) * self._k
        if not math.isfinite(counts) or not INT32_MIN <= round(counts) <= INT32_MAX:
            raise InputError(f"position {position!r} is outside the drive's int32 count range")
        return round(counts)

    def velocity_counts(self, velocity: float) -> int:
        counts = velocity * self._k
        if not math.isfinite(counts) or not INT32_MIN <= round(counts) <= INT32_MAX:
            raise InputError(f"velocity {velocity!r} is outside the drive's int32 count range")
        return round(counts)

    def position(self, counts: int) -> float:
        return self.offset + counts / self._k

    def velocity(self, counts_per_s: int) -> float:
        return counts_per_s / self._k

    def distance(self, counts: int) -> float:
        """A count difference (e.g. following error) as a user-unit magnitude with sign."""
        return counts / self._k
