"""The building block of every profile: the least-time jerk-limited speed transition.

A transition takes (v0, a0) to (v_target, a = 0) with |j| <= jmax (seed 5.4 / 5.4.1 for the
ideal S-curve, 5.5 with a linear, constant-acceleration period). In the frame of its direction
``s`` it raises the acceleration to a peak, may hold it at the limit, and brings it back to 0:
jerk +J, 0, -J. A start acceleration above the limit is first brought down at full jerk.

Which acceleration limit applies: ``amax`` while the transition speeds the axis up, ``dmax``
while it slows it down. A transition that passes through v = 0 does both; it uses the smaller
of the two, which keeps both limits at the cost of a little time in that rare case.

All functions here are pure float math in whatever consistent units the caller uses.
"""

from __future__ import annotations

import math

Pieces = list[tuple[float, float]]  # (duration, jerk) per constant-jerk piece


def stop_velocity(v0: float, a0: float, jmax: float) -> float:
    """The velocity reached when the acceleration a0 is brought to 0 at full jerk."""
    return v0 + a0 * abs(a0) / (2.0 * jmax)


def peak_limit(
    v0: float, a0: float, v_target: float, s: float, amax: float, dmax: float, v_stop: float
) -> float:
    """The acceleration limit for pushing in direction ``s`` from (v0, a0) toward v_target."""
    # Velocities where the push at the limit can begin and where it ends, in the frame of s.
    u_from = s * (v_stop if s * a0 < 0.0 else v0)
    u_to = s * v_target
    if u_from >= 0.0:
        return amax  # speeding up all the way
    if u_to <= 0.0:
        return dmax  # slowing down all the way
    return min(amax, dmax)  # through v = 0: both apply


def transition(
    v0: float, a0: float, v_target: float, jmax: float, amax: float, dmax: float
) -> Pieces:
    """The least-time pieces from (v0, a0) to (v_target, 0)."""
    v_stop = stop_velocity(v0, a0, jmax)
    s = 1.0 if v_target >= v_stop else -1.0
    a0s = s * a0
    dv = s * (v_target - v0)
    alim = peak_limit(v0, a0, v_target, s, amax, dmax, v_stop)
    j = s * jmax
    if a0s > alim:
        # Already accelerating harder than allowed: down to the limit first, at full jerk.
        hold = max(0.0, (dv - a0s * a0s / (2.0 * jmax)) / alim)
        return [((a0s - alim) / jmax, -j), (hold, 0.0), (alim / jmax, -j)]
    peak_sq = jmax * dv + 0.5 * a0s * a0s
    peak = math.sqrt(peak_sq) if peak_sq > 0.0 else 0.0
    if peak <= alim:
        # Ideal S-curve: concave then convex, no linear period (seed 5.4.1).
        return [(max(0.0, (peak - a0s) / jmax), j), (peak / jmax, -j)]
    hold = (dv - (2.0 * alim * alim - a0s * a0s) / (2.0 * jmax)) / alim
    return [((alim - a0s) / jmax, j), (max(0.0, hold), 0.0), (alim / jmax, -j)]


def integrate(pieces: Pieces, p: float, v: float, a: float) -> tuple[float, float, float]:
    """The state after running ``pieces`` from (p, v, a), in normalized units (amax = 1)."""
    for t, j in pieces:
        p += t * (v + t * (a / 2.0 + t * j / 6.0))
        v += t * (a + t * j / 2.0)
        a_end = a + t * j
        a = 0.0 if abs(a_end) <= 1e-12 else a_end  # rounding dust (amax = 1), see profile.advance
    return p, v, a


def duration(pieces: Pieces) -> float:
    """Total time of ``pieces``."""
    return sum(t for t, _ in pieces)
