"""Polynomial root finding on an interval: pure math for the trajectory look-ups."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable


def quadratic_roots(c2: float, c1: float, c0: float) -> list[float]:
    """Real roots of c2 t^2 + c1 t + c0, ascending, computed without cancellation."""
    r1, r2 = quadratic_root_pair(c2, c1, c0)
    if math.isnan(r1):
        return []
    return [r1] if math.isnan(r2) else [r1, r2]


def quadratic_root_pair(c2: float, c1: float, c0: float) -> tuple[float, float]:
    """``quadratic_roots`` as two numbers, NaN for a root that is not there (no list: the
    compiled copy returns them unboxed)."""
    if c2 == 0.0:
        return (math.nan, math.nan) if c1 == 0.0 else (-c0 / c1, math.nan)
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0.0:
        # A double root hidden by rounding still counts as a touch.
        if disc > -1e-12 * c1 * c1:
            return (-c1 / (2.0 * c2), math.nan)
        return (math.nan, math.nan)
    q = -0.5 * (c1 + math.copysign(math.sqrt(disc), c1))
    if q == 0.0:
        return (0.0, math.nan)
    r1, r2 = q / c2, c0 / q
    return (r1, r2) if r1 <= r2 else (r2, r1)


def first_quadratic_root(c2: float, c1: float, c0: float, t_max: float) -> float | None:
    """The least t in [0, t_max] with c2 t^2 + c1 t + c0 = 0, or None."""
    if c0 == 0.0:
        return 0.0
    for t in quadratic_roots(c2, c1, c0):
        if 0.0 <= t <= t_max:
            return t
    return None


def _bisect_monotone(f: Callable[[float], float], lo: float, hi: float, f_lo: float) -> float:
    """A root of ``f`` on [lo, hi] where f changes sign once; bisection to full precision."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        f_mid = f(mid)
        if f_mid == 0.0:
            return mid
        if (f_mid < 0.0) == (f_lo < 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def first_cubic_root(c3: float, c2: float, c1: float, c0: float, t_max: float,
                     t_min: float = 0.0, touch: float = 0.0) -> float | None:  # fmt: skip
    """The least t in [t_min, t_max] with c3 t^3 + c2 t^2 + c1 t + c0 = 0, or None.

    The interval is cut at the cubic's turning points, so each piece is monotone and holds
    at most one root; a root that only touches zero at a turning point is found there too,
    to within ``touch`` (the rounding of the values that make c0, e.g. positions) or the
    cubic's own rounding.
    """

    def f(t: float) -> float:
        return ((c3 * t + c2) * t + c1) * t + c0

    f_lo = f(t_min)
    if f_lo == 0.0:
        return t_min
    cuts = [t for t in quadratic_roots(3.0 * c3, 2.0 * c2, c1) if t_min < t < t_max]
    points = [t_min, *cuts, t_max]
    scale = abs(c0) + abs(c1) * t_max + abs(c2) * t_max**2 + abs(c3) * t_max**3
    tol = 1e-15 * scale + touch
    for lo, hi in itertools.pairwise(points):
        f_hi = f(hi)
        if abs(f_hi) <= tol:
            return hi
        if (f_lo < 0.0) != (f_hi < 0.0):
            return _bisect_monotone(f, lo, hi, f_lo)
        f_lo = f_hi
    return None
