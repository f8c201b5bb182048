"""The building block of every profile: the least-time jerk-limited speed transition.

A transition takes (v0, a0) to (v_target, a = 0) with |j| <= jmax (seed 5.4 / 5.4.1 for the
ideal S-curve, 5.5 with a linear, constant-acceleration period). In the frame of its direction
``s`` it raises the acceleration to a peak, may hold it at the limit, and brings it back to 0:
jerk +J, 0, -J. A start acceleration above the limit is first brought down at full jerk.

Which acceleration limit applies: ``amax`` while the transition speeds the axis up, ``dmax``
while it slows it down. A transition that passes through v = 0 does both: it slows down
under ``dmax`` and, from v = 0 on, speeds up under ``amax`` (``_through_zero``).

All functions here are pure float math in whatever consistent units the caller uses.
"""

from __future__ import annotations

import math
from typing import Final

from controller.trajectory.poly import A_DUST, evaluate
from controller.trajectory.roots import quadratic_root_pair

Pieces = list[tuple[float, float]]  # (duration, jerk) per constant-jerk piece
_EPS: Final = 2.0**-52  # a float's relative rounding


# vmax * jmax / amax**2 beyond which a jerk limit is no limit (types.VMAX_RATIO_RANGE).
JERK_RATIO_MAX: Final = 1e12


def planned_jmax(vmax: float, amax: float, jmax: float) -> float:
    """The jerk the planner plans with: ``jmax``, or lower where vmax*jmax/amax^2 would
    pass JERK_RATIO_MAX (the jerk phases then last less than a duration can resolve)."""
    return min(jmax, JERK_RATIO_MAX * amax * (amax / vmax))


def stop_velocity(v0: float, a0: float, jmax: float) -> float:
    """The velocity reached when the acceleration a0 is brought to 0 at full jerk."""
    return v0 + a0 * abs(a0) / (2.0 * jmax)


def _push_from(v0: float, a0: float, s: float, v_stop: float) -> float:
    """Where the push in direction ``s`` begins, in its frame: at v0, or where an opposing
    acceleration has been brought to 0."""
    return s * (v_stop if s * a0 < 0.0 else v0)


def peak_limit(
    v0: float, a0: float, v_target: float, s: float, amax: float, dmax: float, v_stop: float
) -> float:
    """The acceleration limit for pushing in direction ``s`` from (v0, a0) toward v_target."""
    # Velocities where the push at the limit can begin and where it ends, in the frame of s.
    u_from = _push_from(v0, a0, s, v_stop)
    u_to = s * v_target
    if u_from >= 0.0:
        return amax  # speeding up all the way
    if u_to <= 0.0:
        return dmax  # slowing down all the way
    return min(amax, dmax)  # through v = 0 (with amax != dmax, _through_zero takes it)


# Speeds this many units in the last place apart are one speed: a state sampled off a plan
# carries that much rounding, and told apart they cost a dip of sqrt(dv / jmax) each way
# (a replan an instant before a moving end went far out and back for one ulp). The callers
# snap a target speed to the start's own (``same_speed``); the transitions then take an
# exactly equal one as the plain ramp (``_fall``, the straight ramp in ``moving_times``).
_SPEED_ULPS: Final = 32.0


def same_speed(v: float, w: float, scale: float = 0.0) -> bool:
    """Whether ``v`` and ``w`` are one speed to rounding (of themselves, or of the speeds
    ``scale`` the state they came from was computed with)."""
    return abs(v - w) <= _SPEED_ULPS * _EPS * max(max(abs(v), abs(w)), scale)


def direct_velocity(v0: float, a0: float, a1: float, jmax: float) -> float:
    """The velocity reached going straight from acceleration a0 to a1 at full jerk."""
    return v0 + (a0 + a1) * abs(a1 - a0) / (2.0 * jmax)


def _fall(a0: float, jmax: float) -> Pieces:
    """The acceleration brought to 0 at full jerk: the transition to the stop velocity
    exactly (computed from v0 and the stop velocity, the speed change is lost in rounding)."""
    return [(abs(a0) / jmax, -math.copysign(jmax, a0))] if a0 != 0.0 else []


def _dispatch(
    v0: float, a0: float, v_target: float, jmax: float, amax: float, dmax: float, v_stop: float
) -> tuple[float, float]:
    """The direction ``s`` of the transition and its one acceleration limit, or 0.0 for the
    limit where it passes through v = 0 under two (``_through_zero``)."""
    s = 1.0 if v_target >= v_stop else -1.0
    if amax != dmax and _push_from(v0, a0, s, v_stop) < 0.0 < s * v_target:
        return s, 0.0
    return s, peak_limit(v0, a0, v_target, s, amax, dmax, v_stop)


def transition(
    v0: float,
    a0: float,
    v_target: float,
    jmax: float,
    amax: float,
    dmax: float,
    a_target: float = 0.0,
) -> Pieces:
    """The least-time pieces from (v0, a0) to (v_target, a_target) (a target speed within
    rounding of where the acceleration alone takes the axis is that speed)."""
    if a_target != 0.0:
        pieces = to_moving_in(v0, a0, v_target, a_target, jmax, amax, dmax)
        assert pieces is not None  # the least-time shape always reaches it
        return pieces
    v_stop = stop_velocity(v0, a0, jmax)
    if v_target == v_stop:
        return _fall(a0, jmax)
    s, alim = _dispatch(v0, a0, v_target, jmax, amax, dmax, v_stop)
    if alim == 0.0:
        return _through_zero(v0, a0, v_target, s, jmax, amax, dmax)
    return _single_limit(v0, a0, v_target, s, jmax, alim)


def transition_extent(
    v0: float,
    a0: float,
    v_target: float,
    jmax: float,
    amax: float,
    dmax: float,
    a_target: float = 0.0,
) -> tuple[float, float, float]:
    """The distance and the duration of ``transition``, and the acceleration its last piece
    brings to 0 (its peak; see ``extent_slope``; for ``a_target`` != 0 the last piece's
    length times jmax), without building its pieces: the planner's root searches ask for
    them many times per plan."""
    v_stop = stop_velocity(v0, a0, jmax)
    if a_target == 0.0 and v_target == v_stop:
        t = abs(a0) / jmax
        return evaluate(0.0, v0, a0, -math.copysign(jmax, a0), t)[0], t, abs(a0)
    if a_target != 0.0:  # (the unboxed times of to_moving_in: no list of pieces)
        t1, j1, hold, t2, j2 = moving_in_times(v0, a0, v_target, a_target, jmax, amax, dmax)
        p, v, a = evaluate(0.0, v0, a0, j1, t1)
        t_total, last = t1, t1
        if not math.isnan(hold):
            p, v, a = evaluate(p, v, a, 0.0, hold)
            t_total, last = t_total + hold, hold
        if not math.isnan(t2):
            p, v, a = evaluate(p, v, a, j2, t2)
            t_total, last = t_total + t2, t2
        return p, t_total, last * jmax
    s, alim = _dispatch(v0, a0, v_target, jmax, amax, dmax, v_stop)
    if alim == 0.0:
        p, v, a, t_total, last = 0.0, v0, a0, 0.0, 0.0
        for t, j in transition(v0, a0, v_target, jmax, amax, dmax, a_target):
            p, v, a = evaluate(p, v, a, j, t)
            t_total += t
            last = t
        return p, t_total, last * jmax
    first, first_jerk, hold, fall = _single_limit_times(s * a0, s * (v_target - v0), jmax, alim)
    j = s * jmax
    p, v, a = evaluate(0.0, v0, a0, first_jerk * j, first)
    if hold > 0.0:
        p, v, a = evaluate(p, v, a, 0.0, hold)
    return evaluate(p, v, a, -j, fall)[0], first + hold + fall, fall * jmax


def rest_transition(speed: float, jmax: float, alim: float) -> tuple[float, float]:
    """(distance, peak acceleration) of the least-time transition between rest and
    ``speed`` (>= 0) under the limit ``alim``, either way (symmetric: a stop is a start run
    backwards): peak sqrt(jmax speed) or the limit, taking peak / jmax + speed / peak at
    the mean speed speed / 2."""
    peak = min(math.sqrt(jmax * speed), alim)
    if peak == 0.0:
        return 0.0, 0.0
    return 0.5 * speed * (peak / jmax + speed / peak), peak


def extent_slope(speed: float, peak: float, jmax: float) -> float:
    """How fast a transition's distance grows with its end speed (``speed``, in the frame of
    its direction), given its ``peak`` from ``transition_extent``; for a transition from
    rest, also with its start speed. Only the last rise-hold-fall depends on the end speed:
    a higher end raises its peak (no hold) or lengthens its hold, which gives, either way,
    (speed + peak**2 / (2 jmax)) / peak."""
    return (speed + peak * peak / (2.0 * jmax)) / peak


def _single_limit_times(
    a0s: float, dv: float, jmax: float, alim: float
) -> tuple[float, float, float, float]:
    """The least-time transition under one acceleration limit ``alim``, in the frame of its
    direction (start push ``a0s``, speed change ``dv``): (first, its jerk sign, hold, fall).

    The first piece raises the push to its peak (or, from above the limit, brings it down
    to the limit), the hold keeps it there, the fall brings it to 0 at full jerk.
    """
    if a0s > alim:
        # Already accelerating harder than allowed: down to the limit first, at full jerk.
        hold = max(0.0, (dv - a0s * a0s / (2.0 * jmax)) / alim)
        return (a0s - alim) / jmax, -1.0, hold, alim / jmax
    peak_sq = jmax * dv + 0.5 * a0s * a0s
    # The direction s was chosen so that the peak is at least a0s; where v_target is within
    # rounding of the stop velocity, the square root can land an ulp below it, and a rise
    # clamped at 0 with a fall from the rounded peak would leave a != 0 at the end.
    peak = max(math.sqrt(peak_sq) if peak_sq > 0.0 else 0.0, a0s)
    if peak <= alim:
        # Ideal S-curve: concave then convex, no linear period (seed 5.4.1).
        return (peak - a0s) / jmax, 1.0, 0.0, peak / jmax
    hold = (dv - (2.0 * alim * alim - a0s * a0s) / (2.0 * jmax)) / alim
    return (alim - a0s) / jmax, 1.0, max(0.0, hold), alim / jmax


def _single_limit(
    v0: float, a0: float, v_target: float, s: float, jmax: float, alim: float
) -> Pieces:
    """The least-time transition in direction ``s`` under one acceleration limit ``alim``."""
    first, first_jerk, hold, fall = _single_limit_times(s * a0, s * (v_target - v0), jmax, alim)
    j = s * jmax
    if hold == 0.0 and first_jerk > 0.0:
        return [(first, j), (fall, -j)]
    return [(first, first_jerk * j), (hold, 0.0), (fall, -j)]


# A transition to a moving state as (t1, j1, hold, t2, j2): a first ramp of jerk j1, a hold,
# a second ramp of jerk j2 (a hold or a second ramp that is not there: NaN long; j1 = 0:
# no such transition). Unboxed numbers in the compiled copy, where pieces are a list of
# tuples: a plan arriving accelerating evaluates it some hundred times.
Moving = tuple[float, float, float, float, float]


def _unreachable() -> Moving:
    """The ``Moving`` of no transition (a function: a module-level tuple is a lookup and an
    unboxing each time in the compiled copy)."""
    return (math.nan, 0.0, math.nan, math.nan, 0.0)


def as_pieces(m: Moving) -> Pieces | None:
    """The pieces of ``m`` (see ``Moving``), or None where it cannot reach."""
    t1, j1, hold, t2, j2 = m
    if j1 == 0.0:
        return None
    out = [(t1, j1)]
    if not math.isnan(hold):
        out.append((hold, 0.0))
    if not math.isnan(t2):
        out.append((t2, j2))
    return out


def moving_times(v0: float, a0: float, v1: float, a1: float, jmax: float, alim: float,
                 shape: float = 0.0, low_peak: bool = False) -> Moving:  # fmt: skip
    """The least-time transition from (v0, a0) to (v1, a1) under one limit ``alim``
    (|a1| <= alim, checked by the caller), as a ``Moving``. With ``shape`` +1 or -1: the
    one that first pushes up (+1: rise to a peak, then fall to a1) or down (-1: the
    mirror), with the peak of the sign ``low_peak`` says; none (j1 = 0) where that one
    cannot reach the target state.

    Straight from a0 to a1 at full jerk the velocity would reach v_direct; above it the
    least-time transition rises first, below it it falls first. Without a hold the two
    ramps gain (2 P**2 - a0**2 - a1**2) / (2 jmax) of speed, which fixes the peak P up to
    its sign (held at the limit if it would pass it); a start above the limit comes down
    to it first. Where a0 and a1 push the same way, the reachable speeds jump at v_direct
    (just below it the push must dip through 0), and a peak of either sign may serve: a
    move may land sooner with a transition that is not the least-time one, so the planner
    tries them all.
    """
    least_time = shape == 0.0
    if least_time:
        v_direct = direct_velocity(v0, a0, a1, jmax)
        if v1 == v_direct:  # the straight ramp from a0 to a1 (see _SPEED_ULPS)
            return (abs(a1 - a0) / jmax, math.copysign(jmax, a1 - a0), math.nan, math.nan, 0.0)
        shape = 1.0 if v1 >= v_direct else -1.0
    j = shape * jmax
    alpha0, alpha1, dv = shape * a0, shape * a1, shape * (v1 - v0)
    peak_sq = jmax * dv + 0.5 * (alpha0 * alpha0 + alpha1 * alpha1)
    if peak_sq < 0.0 and not least_time:
        return _unreachable()  # no peak gives so little speed (least-time: only by rounding)
    root = math.sqrt(peak_sq) if peak_sq > 0.0 else 0.0
    # The peak is at least both ends; where both are below 0 a peak below 0 may serve too
    # (the same speed gain), and the lower one is the sooner.
    low = max(alpha0, alpha1)
    if least_time:  # its shape always reaches the target: off only by rounding at v_direct
        peak = -root if -root >= low else max(root, low)
    elif low_peak:
        if -root < low:
            return _unreachable()
        peak = -root
    elif root < low:
        return _unreachable()
    else:
        peak = root
    if peak <= alim:
        return ((peak - alpha0) / jmax, j, math.nan, (peak - alpha1) / jmax, -j)
    if alpha0 > alim:  # down to the limit first, at full jerk
        hold = (dv - (alpha0 * alpha0 - alpha1 * alpha1) / (2.0 * jmax)) / alim
        t1, j1 = (alpha0 - alim) / jmax, -j
    else:
        hold = (dv - (2.0 * alim * alim - alpha0 * alpha0 - alpha1 * alpha1) / (2.0 * jmax)) / alim
        t1, j1 = (alim - alpha0) / jmax, j
    if hold < 0.0 and not least_time:
        return _unreachable()  # the shape would need less than no time at the limit
    return (t1, j1, max(0.0, hold), (alim - alpha1) / jmax, -j)


def to_moving_in(v0: float, a0: float, v1: float, a1: float, jmax: float, amax: float,
                 dmax: float, shape: float = 0.0,
                 low_peak: bool = False) -> Pieces | None:  # fmt: skip
    """``moving_in_times`` as pieces, None where that shape cannot reach the target state."""
    return as_pieces(moving_in_times(v0, a0, v1, a1, jmax, amax, dmax, shape, low_peak))


def moving_in_times(v0: float, a0: float, v1: float, a1: float, jmax: float, amax: float,
                    dmax: float, shape: float = 0.0,
                    low_peak: bool = False) -> Moving:  # fmt: skip
    """``moving_times`` under the limit of the side it runs on: amax where its peak speeds
    the axis up, dmax where it slows it down, where its acceleration keeps within both
    limits all the way (``_within_both``; it may not where the speed passes 0, though a last
    ramp that takes the axis a little past rest while its acceleration turns does); else,
    or where that one cannot serve, under the lower of the two."""
    low = min(amax, dmax)
    if amax != dmax and v0 != 0.0 and (v0 > 0.0) == (v1 > 0.0) and v1 != 0.0:
        s = shape if shape != 0.0 else (1.0 if v1 >= direct_velocity(v0, a0, a1, jmax) else -1.0)
        side = amax if s * v0 > 0.0 else dmax  # the peak pushes the way the axis goes: up
        if side > low:
            m = moving_times(v0, a0, v1, a1, jmax, side, shape, low_peak)
            pieces = as_pieces(m)
            if pieces is not None and _within_both(pieces, v0, a0, amax, dmax):
                return m
    return moving_times(v0, a0, v1, a1, jmax, low, shape, low_peak)


def _within_both(pieces: Pieces, v: float, a: float, amax: float, dmax: float) -> bool:
    """Whether along ``pieces`` from (v, a) the acceleration keeps within amax wherever it
    speeds the axis up (a v > 0) and within dmax wherever it slows it down: on each stretch
    between the points where v or a passes 0 (inside a piece) one of the two applies, and a,
    linear on a piece, is largest at a stretch's ends."""
    slack = 1.0 + 1e-12
    for t, j in pieces:
        cuts = [0.0, t]
        r1, r2 = quadratic_root_pair(0.5 * j, a, v)
        if 0.0 < r1 < t:  # (False for NaN)
            cuts.append(r1)
        if 0.0 < r2 < t:
            cuts.append(r2)
        if j != 0.0 and 0.0 < -a / j < t:
            cuts.append(-a / j)
        cuts.sort()
        for k in range(len(cuts) - 1):
            lo, hi = cuts[k], cuts[k + 1]
            mid = 0.5 * (lo + hi)
            _p, v_mid, a_mid = evaluate(0.0, v, a, j, mid)
            limit = amax if a_mid * v_mid > 0.0 else dmax
            if max(abs(a + j * lo), abs(a + j * hi)) > limit * slack:
                return False
        _p, v, a = evaluate(0.0, v, a, j, t)
    return True


def _through_zero(
    v0: float, a0: float, v_target: float, s: float, jmax: float, amax: float, dmax: float
) -> Pieces:
    """A transition that slows down (under dmax), passes v = 0 and speeds up (under amax).

    In the frame of ``s`` (u = s v from below 0 to above it, alpha = s a pushing): the
    acceleration rises at full jerk, the limit that binds before v = 0 is dmax, after it
    amax. With a single limit (min of the two) the profile is feasible but slow; the fastest
    one follows the envelope of both:

    - dmax < amax: rise to dmax, hold it until v = 0, then speed up under amax from (0, dmax);
    - amax < dmax: rise (to dmax at most), come down to exactly amax at v = 0, then speed up
      under amax from (0, amax).

    Where the envelope does not bind (the rise crosses v = 0 below the lower limit, or the
    end is too near v = 0 to hold the limit there), one limit serves, as in ``_single_limit``.
    """
    u0, a0s, u_end = s * v0, s * a0, s * v_target
    j = s * jmax
    low, high = min(amax, dmax), max(amax, dmax)
    if a0s > dmax:  # braking harder than allowed: the single-limit path brings it down first
        return _single_limit(v0, a0, v_target, s, jmax, low)
    if dmax < amax:
        u_at_dmax = u0 + (dmax * dmax - a0s * a0s) / (2.0 * jmax)  # where the rise meets dmax
        unbounded = _single_limit(v0, a0, v_target, s, jmax, amax)
        if u_at_dmax >= 0.0 or _peak(unbounded, a0s, s) <= dmax:
            return unbounded  # dmax never binds before v = 0
        if u_end < dmax * dmax / (2.0 * jmax):
            return _single_limit(v0, a0, v_target, s, jmax, dmax)  # must ease off before 0
        head = [((dmax - a0s) / jmax, j), (-u_at_dmax / dmax, 0.0)]
        return head + _single_limit(0.0, s * dmax, v_target, s, jmax, amax)
    # amax < dmax: at v = 0 the push must be down to amax.
    bounded = _single_limit(v0, a0, v_target, s, jmax, dmax)
    if _peak(bounded, a0s, s) <= amax or (
        u_end <= amax * amax / (2.0 * jmax) and _falls_before_zero(bounded, u0, a0s, s)
    ):
        return bounded  # never above amax, or below it from before v = 0 on
    gain = -u0  # speed to gain before v = 0, arriving with alpha = amax
    peak_sq = jmax * gain + 0.5 * (a0s * a0s + amax * amax)
    if peak_sq < max(a0s, amax) ** 2 or u_end < amax * amax / (2.0 * jmax):
        return _single_limit(v0, a0, v_target, s, jmax, low)
    peak = min(math.sqrt(peak_sq), high)
    hold = (gain - (2.0 * peak * peak - a0s * a0s - amax * amax) / (2.0 * jmax)) / peak
    head = [((peak - a0s) / jmax, j), (max(0.0, hold), 0.0), ((peak - amax) / jmax, -j)]
    return head + _single_limit(0.0, s * amax, v_target, s, jmax, amax)


def _peak(pieces: Pieces, a0s: float, s: float) -> float:
    """The highest push (acceleration in the frame of s) along ``pieces``."""
    alpha, top = a0s, a0s
    for t, j in pieces:
        alpha += t * s * j
        top = max(top, alpha)
    return top


def _falls_before_zero(pieces: Pieces, u0: float, a0s: float, s: float) -> bool:
    """Whether the last piece of ``pieces`` (the fall to alpha = 0) starts before u = 0."""
    u, alpha = u0, a0s
    for t, j in pieces[:-1]:
        u += t * (alpha + 0.5 * t * s * j)
        alpha += t * s * j
    return u <= 0.0


def integrate(pieces: Pieces, p: float, v: float, a: float) -> tuple[float, float, float]:
    """The state after running ``pieces`` from (p, v, a), in normalized units (amax = 1)."""
    for t, j in pieces:
        p, v, a = run_piece(p, v, a, j, t)
    return p, v, a


def run_piece(p: float, v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    """One piece of ``integrate``: ``evaluate``, an acceleration of rounding dust taken as 0
    (amax = 1, see poly.A_DUST)."""
    p, v, a = evaluate(p, v, a, j, t)
    if abs(a) <= A_DUST:
        a = 0.0
    return p, v, a


def duration(pieces: Pieces) -> float:
    """Total time of ``pieces`` (a loop: sum() over a generator is boxed, compiled)."""
    total = 0.0
    for t, _j in pieces:
        total += t
    return total
