"""Which limits the planner can plan with: each limit's range and the ratios between them.

One check (``limits_problem``) for every set of limits: a user's (``types.Limits``) and the
ones the planner derives itself (a synchronized move's straight line, ``sync.line_limits``).
"""

from __future__ import annotations

import math

from controller.trajectory.shapes import JERK_RATIO_MAX, planned_jmax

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


def limits_problem(vmax: float, amax: float, jmax: float, dmax: float) -> str | None:
    """Why the planner cannot plan with these limits (positive floats; jmax may be inf), in
    the user's terms, or None: each limit may be fine alone and the set still mean a
    zero-length or endless plan."""
    lo, hi = LIMIT_RANGE
    if not (lo <= vmax <= hi and lo <= amax <= hi and lo <= jmax and lo <= dmax <= hi):
        for name, value, top in (("vmax", vmax, hi), ("amax", amax, hi),
                                 ("jmax", jmax, math.inf), ("dmax", dmax, hi)):  # fmt: skip
            if not lo <= value <= top:
                return (f"{name} {value!r} is outside {lo:g}..{hi:g} (what the planner can "
                        "represent)")  # fmt: skip
    jmax = planned_jmax(vmax, amax, jmax)
    t_unit = amax / jmax  # the time to reach amax at full jerk
    p_unit = amax * t_unit * t_unit  # the distance covered meanwhile, roughly
    if not (math.isfinite(p_unit) and p_unit > 0.0 and t_unit > 0.0):
        return (f"amax {amax!r} and jmax {jmax!r} are too far apart to plan with "
                f"(amax/jmax = {t_unit:.3g} s)")  # fmt: skip
    lo, hi = DMAX_RATIO_RANGE
    if not lo <= dmax / amax <= hi:
        return (f"dmax {dmax!r} is {dmax / amax:.3g} times amax {amax!r}; the planner takes "
                f"dmax/amax within {lo:g}..{hi:g}")  # fmt: skip
    lo = VMAX_RATIO_RANGE[0]
    ratio = (vmax / amax) * (jmax / amax)  # in this order: no overflow on the way
    if not lo <= ratio:
        return (f"vmax {vmax!r} is out of proportion to amax {amax!r} and jmax {jmax!r}: "
                f"vmax*jmax/amax^2 = {ratio:.3g}, the planner takes {lo:g} or more")  # fmt: skip
    return None
