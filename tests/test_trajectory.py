"""The trajectory generator against Ruckig, the seed's equations, and dense checks."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.trajectory import (
    Limits,
    PlanningError,
    State,
    line_limits,
    plan_move,
    plan_sync,
    plan_velocity,
    shapes,
    sync_mode,
)
from controller.trajectory.shapes import duration, stop_velocity, transition
from tests.trajectory_oracle import Oracle, check_profile

CASES_PER_FAMILY = 25_000  # four families below: 100,000 oracle comparisons in all
_ORDER = ("vmax", "amax", "jmax", "dmax")  # the tuples below list the limits in this order


def _random_limits(rng: np.random.Generator, asymmetric: bool = False) -> Limits:
    vmax, amax, jmax, dmax = 10.0 ** rng.uniform(-1.5, 1.5, 4)
    return Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax if asymmetric else None)


def _inside_start(rng: np.random.Generator, lim: Limits, forward_only: bool = False) -> State:
    """A start strictly inside the limits: |a| below both limits, stop speed below vmax."""
    while True:
        v0 = rng.uniform(0.0 if forward_only else -1.0, 1.0) * lim.vmax
        a0 = rng.uniform(-1.0, 1.0) * min(lim.amax, lim.decel) * 0.999
        v_stop = stop_velocity(v0, a0, lim.jmax)
        if abs(v_stop) < lim.vmax * 0.999 and (not forward_only or v_stop >= 0.0):
            return State(rng.normal() * 10.0, v0, a0)


def _distance(rng: np.random.Generator) -> float:
    return float(rng.normal() * 10.0 ** rng.uniform(-4, 2.5))


def test_matches_ruckig_from_states_inside_the_limits() -> None:
    rng = np.random.default_rng(20261212)
    oracle = Oracle()
    worst = 0.0
    for _ in range(CASES_PER_FAMILY):
        lim = _random_limits(rng)
        start = _inside_start(rng, lim)
        target = start.p + _distance(rng)
        ours = plan_move(start, target, lim).duration
        theirs = oracle.move([(start.p, start.v, start.a)], [target], [lim])
        worst = max(worst, abs(ours - theirs) / theirs)
    assert worst <= 1e-6


def test_never_slower_than_ruckig_from_states_outside_the_limits() -> None:
    rng = np.random.default_rng(7)
    oracle = Oracle()
    unsolved = 0
    for _ in range(CASES_PER_FAMILY):
        lim = _random_limits(rng)
        # Up to 3x over the velocity limit and 2x over the acceleration limit.
        start = State(0.0, rng.uniform(-3, 3) * lim.vmax, rng.uniform(-2, 2) * lim.amax)
        target = _distance(rng)
        theirs = oracle.move([(start.p, start.v, start.a)], [target], [lim])
        # (Braking from 2 amax at a jerk of 0.03 can take years: planned, as Ruckig does.)
        ours = plan_move(start, target, lim).duration
        if math.isnan(theirs):
            unsolved += 1  # Ruckig has no answer for some extreme starts; we always do
            continue
        assert ours <= theirs * (1 + 1e-6), (start, target, lim)
    assert unsolved < CASES_PER_FAMILY // 10  # measured: about 4% at these extremes


def test_asymmetric_limits_match_ruckig_per_direction_limits() -> None:
    """Moves ahead of the stopping point: accelerate with amax, brake with dmax, as Ruckig."""
    rng = np.random.default_rng(11)
    oracle = Oracle()
    compared = 0
    while compared < CASES_PER_FAMILY:
        lim = _random_limits(rng, asymmetric=True)
        start = _inside_start(rng, lim, forward_only=True)
        stop_at = plan_velocity(start, 0.0, lim).end[0]
        target = stop_at + abs(_distance(rng))
        ours = plan_move(start, target, lim).duration
        theirs = oracle.move([(start.p, start.v, start.a)], [target], [lim])
        assert abs(ours - theirs) <= 1e-6 * theirs, (start, target, lim)
        compared += 1


def test_velocity_mode_and_sync_match_ruckig() -> None:
    rng = np.random.default_rng(5)
    one = Oracle()
    three = Oracle(3)
    unsolved = 0
    for i in range(CASES_PER_FAMILY):
        lim = _random_limits(rng)
        if i % 2:
            start = _inside_start(rng, lim)
            v1 = rng.uniform(-1, 1) * lim.vmax
            ours = plan_velocity(start, v1, lim).duration
            theirs = one.velocity(start.v, start.a, v1, lim)
            assert abs(ours - theirs) <= 1e-6 * max(theirs, 1e-9), (start, v1, lim)
        else:
            limits = [_random_limits(rng) for _ in range(3)]
            starts = [State(rng.normal()) for _ in range(3)]
            targets = [s.p + _distance(rng) for s in starts]
            trajs = plan_sync(starts, targets, limits, sync="time")
            theirs = three.move([(s.p, 0.0, 0.0) for s in starts], targets, limits)
            durations = [t.duration for t in trajs]
            assert max(durations) - min(durations) <= 1e-9 * max(durations)
            if math.isnan(theirs):
                unsolved += 1  # Ruckig's own synchronization sometimes gives up
                continue
            assert abs(durations[0] - theirs) <= 1e-6 * theirs
    assert unsolved < CASES_PER_FAMILY // 100


limit_values = st.floats(1e-2, 1e2)


@settings(max_examples=300, deadline=None)
@given(
    vmax=limit_values,
    amax=limit_values,
    jmax=limit_values,
    dmax=limit_values,
    v_frac=st.floats(-1, 1),
    a_frac=st.floats(-1, 1),
    distance=st.floats(-1e3, 1e3),
)
def test_every_profile_keeps_the_limits_and_ends_exactly(
    vmax: float,
    amax: float,
    jmax: float,
    dmax: float,
    v_frac: float,
    a_frac: float,
    distance: float,
) -> None:
    lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax)
    start = State(3.0, v_frac * vmax, a_frac * min(amax, dmax))
    v_stop = abs(stop_velocity(start.v, start.a, jmax))
    # Starts that overshoot vmax by more than 100x (profiles of ~1e9 s) lose the 1e-9 end
    # exactness to rounding: a known limitation, noted for the next session.
    assume(v_stop <= 100 * vmax)
    traj = plan_move(start, 3.0 + distance, lim)
    check_profile(traj, lim, target=3.0 + distance, vmax_seen=v_stop)


@settings(max_examples=200, deadline=None)
@given(
    v_frac=st.floats(-3, 3),
    a_frac=st.floats(-3, 3),
    distance=st.floats(-100, 100),
)
def test_outside_start_brakes_without_reversing(v_frac: float, a_frac: float, distance: float):
    lim = Limits(vmax=1.0, amax=2.0, jmax=5.0)
    start = State(0.0, v_frac, a_frac)
    traj = plan_move(start, distance, lim)
    ts = np.linspace(0, traj.duration, 3001)
    v = traj.sample(ts)[1]
    assert abs(traj.at(traj.duration)[0] - distance) <= 1e-9 * max(1, abs(distance))
    if abs(stop_velocity(start.v, start.a, lim.jmax)) > lim.vmax:
        # Braking back to vmax keeps the sign: the axis is never reversed to obey the limit.
        first_inside = np.argmax(np.abs(v) <= lim.vmax * (1 + 1e-9))
        assert np.all(np.sign(v[:first_inside]) == np.sign(start.v or start.a))
    # Once back inside after the unavoidable overshoot, the velocity stays inside.
    peak = int(np.argmax(np.abs(v)))
    inside = np.nonzero(np.abs(v[peak:]) <= lim.vmax * (1 + 1e-9))[0]
    if inside.size:
        assert np.all(np.abs(v[peak + inside[0] :]) <= lim.vmax * (1 + 1e-6))


@pytest.mark.parametrize(
    ("limits", "start", "target"),
    [  # found by a 20,000-move campaign: the push right after the brake was dropped
        ((0.010545594597267166, 0.5189835846753451, 0.03319096903805938, 0.10475799214356442),
         (3.0, -0.008609116633936662, 0.08437737775124828), 3.3339586927593854),
        ((0.03308020310150464, 5.958083099919831, 0.04963248157428443, 0.19885982333941804),
         (3.0, 0.022651974442866818, -0.17030795147062364), 1.7459082434764848),
        ((0.7126874015601703, 39.55311391210969, 0.07271495594145083, 0.930250896792766),
         (3.0, -0.5878626535784002, 0.4500470823413554), 8.862650760015438),
    ],
)  # fmt: skip
def test_a_start_that_must_brake_then_move_a_little_ends_on_target(limits, start, target):
    """A start that will pass vmax brakes to where releasing ends at vmax; when what is left
    is too short for a cruise, the release itself is the push (it used to be dropped, and the
    move ended short of the target)."""
    lim, state = Limits(**dict(zip(_ORDER, limits, strict=False))), State(*start)
    traj = plan_move(state, target, lim)
    check_profile(traj, lim, target=target, vmax_seen=abs(stop_velocity(state.v, state.a,
                                                                         lim.jmax)))  # fmt: skip


def test_moves_from_random_states_keep_the_limits_and_end_on_target() -> None:
    """A seeded campaign beside the hypothesis test: asymmetric limits, starts inside and
    outside them (stop speeds up to 100 vmax), distances over six decades."""
    rng = np.random.default_rng(7)
    for _ in range(3_000):
        vmax, amax, jmax, dmax = 10.0 ** rng.uniform(-2, 2, 4)
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax)
        state = State(3.0, rng.uniform(-1, 1) * vmax, rng.uniform(-1, 1) * min(amax, dmax))
        v_stop = abs(stop_velocity(state.v, state.a, jmax))
        if v_stop > 100 * vmax:
            continue
        target = 3.0 + float(rng.normal() * 10.0 ** rng.uniform(-3, 3))
        check_profile(plan_move(state, target, lim), lim, target=target, vmax_seen=v_stop,
                      points=401)  # fmt: skip


def test_replanning_from_sampled_states_gives_the_remaining_time() -> None:
    """The principle of optimality: from any state on a least-time plan, the least time left is
    the plan's remaining time. Half the cases have dmax != amax (reversals under both limits)."""
    rng = np.random.default_rng(3)
    for i in range(800):
        lim = _random_limits(rng, asymmetric=i % 2 == 1)
        start = _inside_start(rng, lim)
        target = start.p + _distance(rng)
        traj = plan_move(start, target, lim)
        for t in rng.uniform(0, traj.duration, 5):
            p, v, a, _ = traj.at(t)
            # Near the end a jerk-limited approach covers d ~ j t^3 / 6, so a position error
            # dp (rounding of the sample itself, or added noise) costs ~ (6 dp / j)^(1/3).
            for dp in (4e-16 * max(1.0, abs(p)), 1e-13 * max(1.0, abs(p))):
                state = State(p + dp, v * (1 + dp / max(1.0, abs(p))), a)
                rest = plan_move(state, target, lim).duration
                bound = 4 * (6 * dp / lim.jmax) ** (1 / 3) + 1e-6 * traj.duration
                assert abs(rest - (traj.duration - t)) <= bound


def _single_limit_duration(v0: float, a0: float, vt: float, jmax: float, amax: float,
                           dmax: float) -> float:  # fmt: skip
    """The earlier transition: one limit, min(amax, dmax), for all of a pass through v = 0."""
    v_stop = stop_velocity(v0, a0, jmax)
    s = 1.0 if vt >= v_stop else -1.0
    alim = shapes.peak_limit(v0, a0, vt, s, amax, dmax, v_stop)
    return duration(shapes._single_limit(v0, a0, vt, s, jmax, alim))


def test_transition_through_zero_uses_each_limit_where_it_applies() -> None:
    # By hand: from -1 to +1 at rest, jmax 1, dmax 0.5 (slowing), amax 1 (speeding up): rise
    # to 0.5 (0.5 s), hold to v = 0 (1.75 s), rise to 1 (0.5 s), hold (0.125 s), fall (1 s).
    assert duration(transition(-1.0, 0.0, 1.0, 1.0, 1.0, 0.5)) == pytest.approx(3.875)
    assert _single_limit_duration(-1.0, 0.0, 1.0, 1.0, 1.0, 0.5) == pytest.approx(4.5)
    rng = np.random.default_rng(17)
    faster = 0
    for _ in range(20_000):
        amax, dmax, jmax = 10.0 ** rng.uniform(-1, 1, 3)
        v0, vt = rng.uniform(-3, 3, 2)
        a0 = rng.uniform(-1, 1) * (amax if v0 * rng.uniform(-1, 1) > 0 else dmax)
        if abs(a0) > (amax if v0 * a0 > 0 else dmax):
            continue
        if v0 * a0 < 0 and a0 * a0 - 2 * jmax * abs(v0) > amax * amax:
            continue  # it will pass v = 0 pushing harder than amax, whatever it does
        pieces = transition(v0, a0, vt, jmax, amax, dmax)
        # Ends at (vt, 0); jerk, and the acceleration limit that applies, held all the way.
        v, a = v0, a0
        for t, j in pieces:
            assert t >= 0.0 and abs(j) <= jmax
            for x in np.linspace(0.0, t, 9):
                vx, ax = v + x * (a + x * j / 2), a + x * j
                limit = amax if vx * ax > 0.0 else dmax
                assert abs(ax) <= limit * (1 + 1e-9) + 1e-12, (v0, a0, vt, jmax, amax, dmax)
            v, a = v + t * (a + t * j / 2), a + t * j
        assert v == pytest.approx(vt, abs=1e-9 * max(1.0, abs(vt))) and abs(a) <= 1e-9
        old = _single_limit_duration(v0, a0, vt, jmax, amax, dmax)
        assert duration(pieces) <= old * (1 + 1e-12) + 1e-15
        faster += duration(pieces) < old * (1 - 1e-9)
        # Run backwards in time, speeding up and slowing down swap: from rest to rest, the same
        # least time with amax and dmax swapped. dmax < amax and amax < dmax are solved apart,
        # so each checks the other.
        forth = duration(transition(v0, 0.0, vt, jmax, amax, dmax))
        assert forth == pytest.approx(duration(transition(vt, 0.0, v0, jmax, dmax, amax)))
    assert faster > 5_000  # the passes through v = 0 with amax != dmax


def test_closed_form_extents_agree_with_the_pieces_they_stand_for() -> None:
    """The root searches measure transitions without building them: distance, duration and
    peak as the pieces integrate, the slope of the distance as its finite difference, and
    the transition from or to rest in closed form."""
    rng = np.random.default_rng(20261215)
    checked = 0
    for _ in range(5_000):
        amax = 1.0
        dmax = float(rng.choice([1.0, 10.0 ** rng.uniform(-1, 1)]))
        v0, vt = (float(x) for x in rng.uniform(-3, 3, 2))
        a0 = float(rng.uniform(-1, 1)) * min(amax, dmax)
        pieces = transition(v0, a0, vt, 1.0, amax, dmax)
        p, v, a = 0.0, v0, a0
        for t, j in pieces:
            p, v, a = p + t * (v + t * (a / 2 + t * j / 6)), v + t * (a + t * j / 2), a + t * j
        dist, took, peak = shapes.transition_extent(v0, a0, vt, 1.0, amax, dmax)
        assert dist == pytest.approx(p, rel=1e-12, abs=1e-12)
        assert took == pytest.approx(duration(pieces), rel=1e-12, abs=1e-12)
        assert peak == pytest.approx(pieces[-1][0], rel=1e-12, abs=1e-12)  # jmax 1
        if peak > 1e-2:
            h = 1e-6
            above = shapes.transition_extent(v0, a0, vt + h, 1.0, amax, dmax)[0]
            below = shapes.transition_extent(v0, a0, vt - h, 1.0, amax, dmax)[0]
            s = 1.0 if vt >= stop_velocity(v0, a0, 1.0) else -1.0
            slope = shapes.extent_slope(s * vt, peak, 1.0)
            if abs(above - 2 * dist + below) < 1e-9:  # no shape change inside the difference
                assert slope == pytest.approx((above - below) / (2 * h), rel=1e-5, abs=1e-6)
                checked += 1
        speed = abs(vt)
        rest = shapes.rest_transition(speed, 1.0, dmax)
        stop = shapes.transition_extent(speed, 0.0, 0.0, 1.0, amax, dmax)
        assert rest[0] == pytest.approx(stop[0], rel=1e-12, abs=1e-15)
        assert rest[1] == pytest.approx(stop[2], rel=1e-12, abs=1e-15)
    assert checked > 3_000


def _jerk_signs(traj) -> str:
    return "".join("+" if s.jerk > 0 else "-" if s.jerk < 0 else "0" for s in traj.segments)


def test_shapes() -> None:
    lim = Limits(vmax=2.0, amax=1.0, jmax=1.0)
    # Full seven segments with a cruise: jerk +, 0, -, cruise, -, 0, +.
    assert _jerk_signs(plan_move(State(), 10.0, lim)) == "+0-0-0+"
    # No cruise: peak speed below vmax (the two - pieces merge into one).
    short = plan_move(State(), 5.0, lim)
    assert _jerk_signs(short) == "+0-0+"
    assert max(abs(short.sample(np.linspace(0, short.duration, 999))[1])) < 2.0
    # Ideal S-curve without a constant-acceleration phase: amax never reached.
    tiny = plan_move(State(), 0.5, lim)
    assert _jerk_signs(tiny) == "+-+"
    assert max(abs(tiny.sample(np.linspace(0, tiny.duration, 999))[2])) < 1.0
    # Start moving away from the target: reverse and come back.
    back = plan_move(State(0.0, -0.8, 0.0), 1.0, lim)
    v = back.sample(np.linspace(0, back.duration, 999))[1]
    assert v.min() < 0 < v.max()
    # Too fast to stop before the target: pass it, reverse, return.
    over = plan_move(State(0.0, 1.0, 0.0), 0.1, lim)
    assert over.sample(np.linspace(0, over.duration, 999))[0].max() > 0.1
    # Zero-length move at rest.
    zero = plan_move(State(5.0), 5.0, lim)
    assert zero.duration == 0.0 and zero.at(1.0) == (5.0, 0.0, 0.0, 0.0)


def test_seed_equations() -> None:
    """Durations from the seed's closed forms (5.22 speed transition; 5.5 linear period)."""
    j, a_s = 2.0, 1.5
    lim = Limits(vmax=100.0, amax=a_s, jmax=j)
    for a0, dv in [(0.0, 0.3), (0.4, 0.5), (-0.3, 0.2)]:
        expected = (-a0 + math.sqrt(2 * a0 * a0 + 4 * dv * j)) / j  # (5.22)
        assert plan_velocity(State(0, 0, a0), dv, lim).duration == pytest.approx(expected)
    dv = 5.0  # large: t1 = a_s/j at each end, linear period between (5.29-5.33)
    t1 = a_s / j
    linear = (dv - a_s * a_s / j) / a_s
    traj = plan_velocity(State(), dv, lim)
    assert traj.duration == pytest.approx(2 * t1 + linear)
    # (5.16): the distance of a full S rise equals that of the constant ramp.
    assert traj.end[0] == pytest.approx(dv * dv / 2 / (dv / traj.duration))


@pytest.mark.parametrize("distance", [1e-12, 1e-6, 1.0, 1e6, 1e9])
def test_extreme_distances(distance: float) -> None:
    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    traj = plan_move(State(1.0), 1.0 + distance, lim)
    check_profile(traj, lim, target=1.0 + distance)
    assert traj.duration > 0


def test_scale_free_counts_and_metres() -> None:
    """The same move in drive counts and in metres has the same duration and shape."""
    counts_per_m = 2e9
    metres = Limits(vmax=1e-3, amax=1e-2, jmax=1e-1)
    counts = Limits(vmax=1e-3 * counts_per_m, amax=1e-2 * counts_per_m, jmax=1e-1 * counts_per_m)
    start_m = State(0.1, 2e-4, -1e-3)
    a = plan_move(start_m, 0.1 + 3e-3, metres)
    b = plan_move(
        State(start_m.p * counts_per_m, start_m.v * counts_per_m, start_m.a * counts_per_m),
        (0.1 + 3e-3) * counts_per_m,
        counts,
    )
    assert a.duration == pytest.approx(b.duration, rel=1e-9)
    check_profile(a, metres, target=0.1 + 3e-3)
    check_profile(b, counts, target=(0.1 + 3e-3) * counts_per_m)


def test_sample_matches_at_and_extends_past_the_ends() -> None:
    traj = plan_move(State(1.0, 0.2, 0.1), 4.0, Limits(vmax=1.0, amax=2.0, jmax=3.0, dmax=1.0))
    ts = np.linspace(-1.0, traj.duration + 2.0, 777)
    sampled = traj.sample(ts)
    for k, t in enumerate(ts):
        assert sampled[:, k] == pytest.approx(traj.at(t), abs=1e-12)
    assert traj.at(-1.0) == (1.0, 0.2, 0.1, 0.0)
    assert traj.at(traj.duration + 5.0) == (pytest.approx(4.0), 0.0, 0.0, 0.0)
    jog = plan_velocity(State(0.0), 0.5, Limits(vmax=1.0, amax=1.0, jmax=1.0))
    p, v, a, _j = jog.at(jog.duration + 2.0)
    assert v == 0.5 and a == 0.0 and p == pytest.approx(jog.end[0] + 1.0)


def test_time_at_position_and_velocity() -> None:
    traj = plan_move(State(0.0, -0.5, 0.0), 2.0, Limits(vmax=1.0, amax=1.0, jmax=1.0))
    for p in [-0.1, 0.0, 0.7, 1.9, 2.0]:
        t = traj.time_at_position(p)
        assert t is not None and traj.at(t)[0] == pytest.approx(p, abs=1e-9)
        # The first crossing: no earlier sample is already past p on the way there.
        before = traj.sample(np.linspace(0, t, 200)[:-1])[0]
        assert np.all(before > p) if p < 0 else np.all(before < p + 1e-12) or p == 0.0
    assert traj.time_at_position(5.0) is None
    for v in [-0.5, -0.2, 0.0, 0.6]:
        t = traj.time_at_velocity(v)
        assert t is not None and traj.at(t)[1] == pytest.approx(v, abs=1e-9)
    assert traj.time_at_velocity(3.0) is None
    jog = plan_velocity(State(0.0), 1.0, Limits(vmax=1.0, amax=1.0, jmax=1.0))
    t = jog.time_at_position(10.0)
    assert t is not None and jog.at(t)[0] == pytest.approx(10.0)


# The audit's cases (issue 13): start, target, limits. Each must end exactly at rest as its
# own segments integrate, keep every limit, and take Ruckig's time (its acceleration limits
# mirrored for a move in the negative direction, where speeding up means a < 0).
EDGE_CASES = [
    # The start's stop velocity is within rounding of -vmax: ended 0.149 short, still moving.
    (State(-0.004574207423076216, -0.12120171661387841, -1.6085154571443165),
     -672.3561851626766,
     Limits(vmax=0.12994995842361287, amax=1.6085154571443185, jmax=147.87668380366384)),
    # The same with dmax: the last segment sped up at 0.291 against amax 0.186.
    (State(47.11365984754177, -0.1275177959462874, -0.18576776387812005), -20.953707616582108,
     Limits(vmax=0.1275290270152595, amax=0.1857677638782906, jmax=1536.3480618767962,
            dmax=0.92677614527962)),
    # A plain stop lands on the target to rounding: it was planned 5e-5 slower.
    (State(-46.62802437684485, -0.7952669571535218, 1.3193357590556265), -46.947604149620275,
     Limits(vmax=1.5905339143070447, amax=16.576186482781193, jmax=1.0943789563149564)),
    (State(), 1.0, Limits(vmax=1e8, amax=1.0, jmax=1.0)),
    (State(), 1e-16, Limits(vmax=1.0, amax=1.0, jmax=1.0)),
]  # fmt: skip


@pytest.mark.parametrize(("start", "target", "lim"), EDGE_CASES)
def test_the_audits_edge_cases_end_exactly_in_ruckigs_time(start, target, lim) -> None:
    traj = plan_move(start, target, lim)
    check_profile(traj, lim, target=target, points=200_001)
    forward = target >= start.p
    oracle = Oracle().move([(start.p, start.v, start.a)], [target], [lim], [forward])
    assert traj.duration == pytest.approx(oracle, rel=1e-6)


def _end_of(traj) -> tuple[float, float, float]:
    """The end state as the last segment itself integrates (not the pinned one)."""
    s = traj.segments[-1]
    t = s.duration
    return (s.p + t * (s.v + t * (s.a / 2 + t * s.jerk / 6)), s.v + t * (s.a + t * s.jerk / 2),
            s.a + t * s.jerk)  # fmt: skip


def _within_limits(traj, lim: Limits) -> None:
    _p, v, a, j = traj.sample(np.linspace(0.0, traj.duration, 4001))
    assert np.max(np.abs(v)) <= lim.vmax * (1 + 1e-9)
    assert np.max(np.abs(a)) <= max(lim.amax, lim.decel) * (1 + 1e-9)
    assert np.max(np.abs(j)) <= lim.jmax * (1 + 1e-9)


def test_arriving_moving_matches_ruckig_and_ends_exactly() -> None:
    rng = np.random.default_rng(7)
    oracle = Oracle()
    for _ in range(2000):
        lim = _random_limits(rng)
        start = _inside_start(rng, lim)
        start = State(rng.uniform(-5, 5), start.v, start.a)
        target = start.p + rng.uniform(-5, 5) * rng.choice([1.0, 0.1, 0.01])
        vt = rng.uniform(-1, 1) * lim.vmax * 0.999
        traj = plan_move(start, target, lim, target_velocity=vt)
        p, v, a = _end_of(traj)
        assert abs(p - target) <= 1e-9 * max(1.0, abs(target))
        assert abs(v - vt) <= 1e-9 * lim.vmax and abs(a) <= 1e-9 * lim.amax
        assert traj.at(traj.duration + 1.0)[:2] == (pytest.approx(target + vt), vt)
        _within_limits(traj, lim)
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim],
                               target_velocities=[vt])  # fmt: skip
        assert traj.duration == pytest.approx(expected, rel=1e-6)


def test_arriving_accelerating_matches_ruckig_and_ends_exactly() -> None:
    """A target state with an acceleration of its own: Ruckig's least time, the end state as
    the segments integrate, every limit held, and the end acceleration held after the end
    (as Ruckig does)."""
    rng = np.random.default_rng(8)
    oracle = Oracle()
    compared = stretched = 0
    for _ in range(600):
        lim = _random_limits(rng)
        lim = Limits(vmax=lim.vmax, amax=lim.amax, jmax=lim.jmax)  # Ruckig's limits: one per sign
        start = _inside_start(rng, lim)
        target = start.p + _distance(rng)
        at = rng.uniform(-1, 1) * lim.amax * 0.999
        vt = rng.uniform(-1, 1) * lim.vmax
        if abs(vt - at * abs(at) / (2 * lim.jmax)) > lim.vmax * 0.999:
            continue  # reachable only through a speed above vmax: refused (checked below)
        traj = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at)
        p, v, a = _end_of(traj)
        assert abs(p - target) <= 1e-9 * max(1.0, abs(target), abs(start.p))
        assert abs(v - vt) <= 1e-9 * lim.vmax and abs(a - at) <= 1e-9 * lim.amax
        after = traj.at(traj.duration + 1.0)
        assert after[1] == pytest.approx(vt + at) and after[2] == at
        _within_limits(traj, lim)
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim],
                               target_velocities=[vt], target_accelerations=[at])  # fmt: skip
        if not math.isnan(expected):
            assert traj.duration <= expected * (1 + 1e-6), (start, target, vt, at, lim)
            assert traj.duration == pytest.approx(expected, rel=1e-6)
            compared += 1
        # Stretched to a minimum duration (a slower cruise, else lowered limits), or where
        # no move takes exactly that long, the least time above it: as Ruckig's.
        want = traj.duration * rng.uniform(1.0, 3.0)
        slow = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at,
                         minimum_duration=want)  # fmt: skip
        p, v, a = _end_of(slow)
        assert abs(p - target) <= 1e-9 * max(1.0, abs(target), abs(start.p))
        assert abs(v - vt) <= 1e-9 * lim.vmax and abs(a - at) <= 1e-9 * lim.amax
        assert slow.duration >= want * (1 - 1e-9)
        _within_limits(slow, lim)
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim],
                               target_velocities=[vt], target_accelerations=[at],
                               minimum_duration=want)  # fmt: skip
        if not math.isnan(expected):
            assert slow.duration == pytest.approx(expected, rel=1e-6), (start, target, vt, at)
        stretched += 1
    assert compared > 300 and stretched > 300


# Moves arriving moving that run far out and back (a fast start away from a target almost
# where it is, to arrive fast the other way; one braking from beyond amax): each was refused,
# "no profile reaches the target", its landing judged against the target's distance and not
# against how far the move ran.
FAR_OUT_AND_BACK = [
    (State(0.004861145801457095, 320.8343069207108, -0.07517798782597918), 0.004717136280543793,
     -421.0083303959669,
     Limits(vmax=971.1724925542082, amax=0.1152123333120985, jmax=0.2689751884436843)),
    (State(0.08534091944714145, 0.18797623512291123, 1.220594828216246), 0.2944355509198259,
     -0.03938351203074923,
     Limits(vmax=0.32592588885525625, amax=1.0592007565130015, jmax=4.602861035211237)),
    (State(2.069732220393747, 329.62754779439393, 0.0043956132844500855), 2.069879768443895,
     103.65029573643986,
     Limits(vmax=481.88907248112497, amax=0.004819401737403577, jmax=0.003088309872263827,
            dmax=0.008354529914777215)),
]  # fmt: skip


@pytest.mark.parametrize(("start", "target", "vt", "lim"), FAR_OUT_AND_BACK)
def test_moves_that_run_far_out_and_back_arriving_moving_are_planned(start, target, vt, lim):
    traj = plan_move(start, target, lim, target_velocity=vt)
    p, v, a = _end_of(traj)
    ran = max(abs(s.p) for s in traj.segments)
    assert abs(p - target) <= 1e-9 * max(1.0, abs(target), ran)
    assert abs(v - vt) <= 1e-9 * max(lim.vmax, abs(start.v)) and abs(a) <= 1e-9 * lim.amax
    reach = max(lim.vmax, abs(stop_velocity(start.v, start.a, lim.jmax)))
    assert np.max(np.abs(traj.sample(np.linspace(0, traj.duration, 4001))[1])) <= reach * 1.000001
    if lim.decel == lim.amax:  # Ruckig limits per sign, not speeding up / slowing down
        expected = Oracle().move([(start.p, start.v, start.a)], [target], [lim],
                                 target_velocities=[vt])  # fmt: skip
        assert traj.duration <= expected * (1 + 1e-6)  # faster from beyond amax (#2)


def test_after_an_accelerating_end_positions_and_velocities_are_found_on_the_parabola() -> None:
    traj = plan_move(State(), 2.0, Limits(vmax=2.0, amax=1.0, jmax=1.0), target_velocity=0.5,
                     target_acceleration=0.25)  # fmt: skip
    end = traj.duration
    p, v, a, j = traj.at(end + 2.0)
    assert (p, v, a, j) == (pytest.approx(2.0 + 0.5 * 2 + 0.125 * 4), pytest.approx(1.0), 0.25, 0.0)
    assert traj.sample(np.array([end + 2.0]))[:, 0] == pytest.approx([p, v, a, 0.0])
    t = traj.time_at_position(p, after=end)
    assert t == pytest.approx(end + 2.0)
    assert traj.time_at_velocity(1.0) == pytest.approx(end + 2.0)


def test_minimum_duration_stretches_the_move_to_exactly_that() -> None:
    rng = np.random.default_rng(8)
    for _ in range(500):
        lim = _random_limits(rng)
        start = _inside_start(rng, lim)
        target = start.p + rng.uniform(-5, 5)
        fastest = plan_move(start, target, lim).duration
        wanted = fastest * rng.uniform(1.001, 3.0)
        traj = plan_move(start, target, lim, minimum_duration=wanted)
        assert traj.duration == pytest.approx(wanted, rel=1e-9)
        check_profile(traj, lim, target=target)
        assert plan_move(start, target, lim, minimum_duration=fastest / 2).duration == fastest


def test_minimum_duration_arriving_moving_takes_it_or_the_least_time_above_it() -> None:
    """Arriving moving the axis cannot wait at the end: a cruise speed (either way; a scan of
    the speeds where the time is not monotone in it), else limits lowered until the move
    takes that long, makes it take exactly that; where no move can (some lengths are
    blocked: slower than the least time, the move must go another way), the least time
    above it. Both as Ruckig's (it names the same blocked lengths)."""
    rng = np.random.default_rng(12)
    oracle = Oracle()
    exact = longer = 0
    for _ in range(600):
        lim = _random_limits(rng)
        lim = Limits(vmax=lim.vmax, amax=lim.amax, jmax=lim.jmax)
        start = _inside_start(rng, lim)
        target = start.p + _distance(rng)
        vt = rng.uniform(-1, 1) * lim.vmax * 0.999
        wanted = plan_move(start, target, lim, target_velocity=vt).duration * rng.uniform(1, 3)
        traj = plan_move(start, target, lim, target_velocity=vt, minimum_duration=wanted)
        p, v, a = _end_of(traj)
        assert abs(p - target) <= 1e-9 * max(1.0, abs(target), abs(start.p))
        assert abs(v - vt) <= 1e-9 * lim.vmax and abs(a) <= 1e-9 * lim.amax
        _within_limits(traj, lim)
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim],
                               target_velocities=[vt], minimum_duration=wanted)  # fmt: skip
        if not math.isnan(expected):  # Ruckig finds none for a few
            assert traj.duration == pytest.approx(expected, rel=1e-6), (start, target, vt, lim)
        if traj.duration == pytest.approx(wanted, rel=1e-9):
            exact += 1
        else:
            assert traj.duration > wanted
            longer += 1
    assert exact > 500 and longer >= 3, (exact, longer)


def test_minimum_duration_in_a_blocked_length_takes_the_next_one_ruckig_names() -> None:
    """Arriving moving, slower than the least time (1.69 s) no move takes 2.75 s: every
    slower cruise overshoots or undershoots. The least that can is 14.26 s, going back
    first, where Ruckig also goes."""
    start = (-10.430453940435484, 0.7291073453405593, 0.020922358850481604)
    target, vt = -9.161968745029691, 0.7427439581545735
    lim = Limits(vmax=0.8597940163744169, amax=0.2566230452424711, jmax=0.13178389517319916)
    fastest = plan_move(State(*start), target, lim, target_velocity=vt)
    traj = plan_move(State(*start), target, lim, target_velocity=vt, minimum_duration=2.75)
    expected = Oracle().move([start], [target], [lim], target_velocities=[vt],
                             minimum_duration=2.75)  # fmt: skip
    assert fastest.duration < 2.75 and traj.duration > 14.0
    assert traj.duration == pytest.approx(expected, rel=1e-6)
    p, v, _ = _end_of(traj)
    assert p == pytest.approx(target, abs=1e-9) and v == pytest.approx(vt, abs=1e-9)
    assert traj.sample(np.linspace(0.0, traj.duration, 101))[1].min() < 0.0  # back first


@pytest.mark.parametrize(("args", "message"), [
    ((math.nan,), r"State\.p must be finite, got nan"),
    ((0.0, math.inf), r"State\.v must be finite, got inf"),
    ((0.0, 0.0, -math.inf), r"State\.a must be finite, got -inf"),
    ((True,), r"State\.p must be a number, got True \(bool\)"),
    (("1",), r"State\.p must be a number, got '1' \(str\)"),
    ((0.0, None), r"State\.v must be a number, got None \(NoneType\)"),
])  # fmt: skip
def test_a_state_refuses_what_is_not_a_finite_number(args, message) -> None:
    with pytest.raises(PlanningError, match=message):
        State(*args)


def test_a_state_is_a_frozen_value() -> None:
    """Made per plan and per cycle by its own __init__ (the slots set directly): ints are
    taken as floats, and it stays a frozen dataclass (equal by value, hashable, pickled,
    replaced)."""
    state = State(1, 2.5)
    assert (state.p, state.v, state.a) == (1.0, 2.5, 0.0) and type(state.p) is float
    assert state == State(1.0, 2.5, 0.0) and hash(state) == hash(State(1.0, 2.5, 0.0))
    assert pickle.loads(pickle.dumps(state)) == state
    assert dataclasses.replace(state, a=-1.0) == State(1.0, 2.5, -1.0)
    assert State(v=3.0) == State(0.0, 3.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.p = 2.0  # type: ignore[misc]
    with pytest.raises(PlanningError, match=r"State\.v must be finite"):
        dataclasses.replace(state, v=math.nan)


def test_target_state_arguments_are_checked() -> None:
    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    with pytest.raises(PlanningError, match=r"target_velocity 2\.0 exceeds vmax 1\.0"):
        plan_move(State(), 1.0, lim, target_velocity=2.0)
    with pytest.raises(PlanningError, match=r"target_acceleration 1\.5 exceeds 1\.0"):
        plan_move(State(), 1.0, lim, target_acceleration=1.5)
    with pytest.raises(PlanningError, match=r"from 1\.125, beyond vmax 1\.0"):
        plan_move(State(), 1.0, lim, target_velocity=1.0, target_acceleration=-0.5)
    with pytest.raises(PlanningError, match="target_acceleration"):
        plan_move(State(), 1.0, lim, target_acceleration=math.nan)
    for bad in (math.nan, math.inf):
        with pytest.raises(PlanningError, match="target_velocity"):
            plan_move(State(), 1.0, lim, target_velocity=bad)
        with pytest.raises(PlanningError, match="minimum_duration"):
            plan_move(State(), 1.0, lim, minimum_duration=bad)
    with pytest.raises(PlanningError, match=r"minimum_duration -1\.0"):
        plan_move(State(), 1.0, lim, minimum_duration=-1.0)


@pytest.mark.parametrize(("huge", "value"), [("vmax", 1e9), ("amax", 1e12), ("amax", 1e40),
                                              ("jmax", 1e9)])  # fmt: skip
def test_one_limit_set_huge_means_none(huge: str, value: float) -> None:
    # The case first: amax 1e12 took 2.414 s and ended at (0.697, v 0.5).
    lim = Limits(vmax=1.0, amax=1e12, jmax=1.0)
    traj = plan_move(State(), 1.0, lim)
    assert traj.duration == pytest.approx(3.1748021039363987, rel=1e-9)
    check_profile(traj, lim, target=1.0)
    rng = np.random.default_rng(hash(huge) % 2**32)
    oracle = Oracle()
    checked = 0
    while checked < 150:
        values = dict(zip(("vmax", "amax", "jmax"), 10.0 ** rng.uniform(-1, 1, 3), strict=True))
        values[huge] = value
        lim = Limits(vmax=values["vmax"], amax=values["amax"], jmax=values["jmax"])
        v0 = rng.uniform(-1, 1) * min(lim.vmax, 10.0)
        a0 = rng.uniform(-1, 1) * min(lim.amax, 10.0)
        if abs(stop_velocity(v0, a0, lim.jmax)) >= lim.vmax:
            continue
        start, target = State(rng.uniform(-5, 5), v0, a0), rng.uniform(-5, 5)
        traj = plan_move(start, target, lim)
        check_profile(traj, lim, target=target, points=2001)
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim], [target >= start.p])
        if not math.isnan(expected):
            assert traj.duration == pytest.approx(expected, rel=1e-6)
        checked += 1


def test_time_at_position_finds_turning_points_and_every_crossing() -> None:
    # The case: a start moving away from the target turns at t = 0.2476 s; its
    # position there is touched, not crossed (Ruckig gives 0.2476169206761999).
    tr = plan_move(State(0.7831641372129781, -0.023231432573261906, -0.062102573730064),
                   440.2705461367238, Limits(vmax=0.026596529785543374, amax=261.1368744390895,
                                             jmax=1.2593858780676543))  # fmt: skip
    turn = tr.time_at_velocity(0.0)
    assert turn is not None and turn == pytest.approx(0.2476169206761999, abs=1e-12)
    assert tr.time_at_position(tr.at(turn)[0]) == pytest.approx(turn, abs=1e-9)
    # Every crossing of a position passed twice (out, back through it): with after=.
    rng = np.random.default_rng(13)
    found = 0
    for _ in range(300):
        lim = _random_limits(rng)
        start = State(0.0, rng.uniform(-1.0, -0.2) * lim.vmax, 0.0)
        traj = plan_move(start, rng.uniform(0.1, 2.0) * lim.vmax**2 / lim.amax, lim)
        t_turn = traj.time_at_velocity(0.0)
        assert t_turn is not None
        p_turn = traj.at(t_turn)[0]
        p = 0.5 * p_turn  # passed on the way out and on the way back
        first = traj.time_at_position(p)
        assert first is not None and first < t_turn
        second = traj.time_at_position(p, after=first + 1e-9 * traj.duration)
        assert second is not None and second > t_turn
        for t in (first, second):
            assert traj.at(t)[0] == pytest.approx(p, abs=1e-9 * max(1.0, abs(p_turn)))
        assert traj.time_at_position(p, after=second + 1e-9 * traj.duration) is None
        assert traj.time_at_position(p_turn) == pytest.approx(t_turn, rel=1e-6)
        found += 1
    assert found == 300


def test_sync_stretches_the_faster_axes() -> None:
    limits = [
        Limits(vmax=1.0, amax=1.0, jmax=1.0),
        Limits(vmax=2.0, amax=1.0, jmax=5.0),
        Limits(vmax=0.5, amax=3.0, jmax=9.0),
    ]
    starts = [State(0.0), State(1.0, 0.3, 0.0), State(-1.0)]
    targets = [5.0, 1.5, -1.0]  # the third does not move at all
    trajs = plan_sync(starts, targets, limits)
    durations = {round(t.duration, 9) for t in trajs}
    assert len(durations) == 1
    for traj, lim, target in zip(trajs, limits, targets, strict=True):
        check_profile(traj, lim, target=target)


BAD = [
    (lambda: Limits(vmax=float("nan"), amax=1, jmax=1), "vmax"),
    (lambda: Limits(vmax=1, amax=float("inf"), jmax=1), "amax"),
    (lambda: Limits(vmax=1, amax=1, jmax=0), "jmax"),
    (lambda: Limits(vmax=1, amax=1, jmax=1, dmax=-2), "dmax"),
    (lambda: Limits(vmax="1", amax=1, jmax=1), "vmax"),
    (lambda: Limits(vmax=True, amax=1, jmax=1), "vmax"),
    (lambda: State(float("nan")), "State.p"),
    (lambda: plan_move(State(), float("inf"), Limits(vmax=1, amax=1, jmax=1)), "target"),
    (lambda: plan_move(State(), None, Limits(vmax=1, amax=1, jmax=1)), "target"),
    (lambda: plan_move("here", 1.0, Limits(vmax=1, amax=1, jmax=1)), "start"),
    (lambda: plan_move(State(), 1.0, {"vmax": 1}), "limits"),
    (lambda: plan_velocity(State(), 2.0, Limits(vmax=1, amax=1, jmax=1)), "velocity"),
    (lambda: plan_velocity(State(), float("nan"), Limits(vmax=1, amax=1, jmax=1)), "velocity"),
    (lambda: plan_sync([State()], [1.0, 2.0], Limits(vmax=1, amax=1, jmax=1)), "targets"),
]


@pytest.mark.parametrize(("call", "name"), BAD)
def test_bad_input_names_the_value(call, name: str) -> None:
    with pytest.raises(PlanningError, match=name):
        call()


# -- hostile limits: refused, or planned within them -------------------------------------------

any_limit = st.floats(1e-300, 1e300).map(lambda x: x) | st.sampled_from([5e-324, 1e-300, 1e300])
log_magnitude = st.floats(-300.0, 300.0).map(lambda e: 10.0**e)


@settings(max_examples=1500, deadline=None, derandomize=True)
@given(
    vmax=log_magnitude | any_limit,
    amax=log_magnitude | any_limit,
    jmax=log_magnitude | any_limit,
    dmax=log_magnitude | any_limit,
    v_frac=st.floats(-1, 1),
    a_frac=st.floats(-1, 1),
    distance=st.floats(-30.0, 15.0),
    sign=st.sampled_from([-1.0, 1.0]),
    absolute=st.booleans(),
)
def test_hostile_limits_are_refused_or_planned_within_them(
    vmax, amax, jmax, dmax, v_frac, a_frac, distance, sign, absolute
) -> None:
    """Limits from 1e-300 to 1e300 in every ratio: either a PlanningError naming the value,
    or a finite plan within the limits that ends on the target. Never another exception."""
    try:
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax)
    except PlanningError as err:
        assert any(name in str(err) for name in ("vmax", "amax", "jmax", "dmax")), err
        return
    start = State(3.0, v_frac * vmax, a_frac * min(amax, dmax))
    v_stop = abs(stop_velocity(start.v, start.a, jmax))
    p_unit = amax * (amax / jmax) ** 2
    # A distance in the planner's own units (1e-30 .. 1e15 of amax^3/jmax^2), or any number.
    target = 3.0 + sign * (10.0**distance * p_unit if not absolute else 10.0 ** (20 * distance))
    # The end is checked to 1e-9 for moves inside the limits of at least 1e-25 of the unit
    # (below that they are rounding noise, planned as a stop).
    exact_end = not absolute and v_stop <= vmax and distance > -25.0
    # Arriving moving and accelerating: half the start's fractions (a state inside).
    v_t, a_t = 0.5 * v_frac * vmax, 0.5 * a_frac * min(amax, dmax)
    plans = ((lambda: plan_move(start, target, lim), target if exact_end else None),
             (lambda: plan_velocity(start, 0.0, lim), None),
             (lambda: plan_move(start, target, lim, target_velocity=v_t, target_acceleration=a_t),
              None))  # fmt: skip
    for plan, end in plans:
        try:
            traj = plan()
        except PlanningError as err:
            assert str(err)
            continue
        assert 0.0 <= traj.duration < math.inf
        check_profile(traj, lim, target=end, vmax_seen=v_stop, points=201)


@pytest.mark.parametrize(
    ("limits", "name"),
    [
        ((1.0, 5e-324, 1.0), "amax"),  # ZeroDivisionError once
        ((5e-324, 1.0, 1.0), "vmax"),  # an infinite duration once
        ((100.0, 1000.0, 10000.0, 1e-12), "dmax"),  # a zero-length move with a 10 mm step
        ((100.0, 1000.0, 1e-300), "jmax"),
        ((1e-300, 1000.0, 10000.0), "vmax"),
    ],
)
def test_limits_the_planner_cannot_represent_are_refused_naming_the_value(limits, name) -> None:
    with pytest.raises(PlanningError, match=name):
        Limits(**dict(zip(_ORDER, limits, strict=False)))


def test_plans_of_any_length_a_float_can_say() -> None:
    """A 1 km move at 1e-6/s takes 1e9 s (it was refused past 1e7 s); 1e100 at 1e-100 takes
    1e200 s; each ends on its target, as Ruckig's (where Ruckig plans it at all)."""
    slow = Limits(vmax=1e-6, amax=1e-6, jmax=1e-6)
    traj = plan_move(State(), 1000.0, slow)
    assert traj.duration == pytest.approx(1e9 + 2.0, rel=1e-12)
    check_profile(traj, slow, target=1000.0)
    assert traj.duration == pytest.approx(Oracle().move([(0.0, 0.0, 0.0)], [1000.0], [slow]))
    glacial = Limits(vmax=1e-100, amax=1e-100, jmax=1e-100)
    traj = plan_move(State(), 1e100, glacial, minimum_duration=1e250)
    assert traj.duration == pytest.approx(1e250) and traj.at(traj.duration)[0] == 1e100


@pytest.mark.parametrize("jmax", [math.inf, 1e308, 1e15])
def test_no_jerk_limit_plans_the_acceleration_limited_profile(jmax: float) -> None:
    """jmax = inf (or any jmax with vmax*jmax/amax^2 past 1e12, refused before) is "no jerk
    limit": the second-order profile (accelerate, cruise, brake: 10 + 1 s), exact to 1e-12,
    as Ruckig's with max_jerk = inf; a reversal from a moving start too."""
    lim = Limits(vmax=1.0, amax=1.0, jmax=jmax, dmax=0.5)
    traj = plan_move(State(), 10.0, lim)
    assert traj.duration == pytest.approx(10.0 + 0.5 + 1.0, rel=1e-11)
    check_profile(traj, lim, target=10.0)
    lim = Limits(vmax=1.0, amax=1.0, jmax=jmax)
    start = State(0.3, 0.5, 0.7)
    traj = plan_move(start, -10.0, lim, target_velocity=0.3)
    theirs = Oracle().move([(0.3, 0.5, 0.7)], [-10.0], [lim], target_velocities=[0.3])
    assert traj.duration == pytest.approx(theirs, rel=1e-11)
    assert traj.at(traj.duration)[:2] == pytest.approx((-10.0, 0.3), rel=1e-12)
    assert max(abs(s.jerk) for s in traj.segments) <= jmax
    both = plan_sync([State(), State()], [10.0, 5.0], [lim, lim], sync="phase")
    assert both[0].duration == pytest.approx(11.0, rel=1e-11) == both[1].duration


def test_high_vmax_against_amax_squared_over_jmax_ends_on_target() -> None:
    """The root search's tolerance follows the distance, not the bracket's far end (it ended
    a 1.0 move at 0.9998 with vmax 1e6, amax 1, jmax 1, and at 0.0 with vmax 1e8)."""
    for vmax in (1e4, 1e6, 1e8):
        lim = Limits(vmax=vmax, amax=1.0, jmax=1.0)
        traj = plan_move(State(), 1.0, lim)
        assert traj.duration == pytest.approx(2.0 ** (5 / 3), rel=1e-9)  # Ruckig: 3.1748
        check_profile(traj, lim, target=1.0)


# -- phase synchronization: straight coordinated lines -----------------------------------------


def test_phase_sync_from_rest_is_a_straight_line_in_ruckigs_time() -> None:
    rng = np.random.default_rng(2026)
    for n_axes in (2, 3):
        oracle = Oracle(n_axes)
        worst, compared = 0.0, 0
        for _ in range(300):
            limits = [_random_limits(rng) for _ in range(n_axes)]
            starts = [State(float(rng.normal() * 5)) for _ in range(n_axes)]
            targets = [s.p + _distance(rng) for s in starts]
            if rng.random() < 0.2:
                targets[0] = starts[0].p  # an axis that does not move stays put
            trajs = plan_sync(starts, targets, limits)
            durations = {round(t.duration, 9) for t in trajs}
            assert len(durations) == 1
            theirs = oracle.move([(s.p, 0.0, 0.0) for s in starts], targets, limits, phase=True)
            if not math.isnan(theirs) and oracle.straight([s.p for s in starts], targets):
                worst = max(worst, abs(trajs[0].duration - theirs) / theirs)
                compared += 1
            elif not math.isnan(theirs):
                # Ruckig fell back to time synchronization (not a line): never slower.
                assert trajs[0].duration >= theirs * (1 - 1e-9)
            length = math.dist([s.p for s in starts], targets)
            ts = np.linspace(0.0, trajs[0].duration, 401)
            path = np.array([t.sample(ts)[0] for t in trajs]).T - [s.p for s in starts]
            d = np.array(targets) - [s.p for s in starts]
            along = path @ d / (d @ d)
            off = np.max(np.linalg.norm(path - np.outer(along, d), axis=1))
            assert off <= 1e-9 * max(length, 1e-300), off  # on the segment, to 1e-9
            for traj, lim, target in zip(trajs, limits, targets, strict=True):
                check_profile(traj, lim, target=target, points=401)
        assert worst <= 1e-6, worst
        assert compared > 100  # Ruckig finds a line for most of them


def test_phase_sync_replanned_along_the_line_stays_on_it() -> None:
    """A coordinated move replanned from a state on a straight-line move (the axes moving
    along the line), to a new point on the same line: phase-synchronized again, still on
    the line, in Ruckig's phase-synchronized time."""
    rng = np.random.default_rng(2027)
    oracle = Oracle(3)
    compared = 0
    for _ in range(200):
        limits = [_random_limits(rng) for _ in range(3)]
        starts = [State(float(rng.normal() * 5)) for _ in range(3)]
        d = np.array([_distance(rng) for _ in range(3)])
        first = plan_sync(starts, [s.p + di for s, di in zip(starts, d, strict=True)], limits)
        t = rng.uniform(0.0, first[0].duration)
        moving = [State(*traj.at(t)[:3]) for traj in first]
        scale = rng.choice([-0.5, 0.3, 1.0, 2.0])  # back, short, the same end, beyond it
        targets = [s.p + scale * di for s, di in zip(starts, d, strict=True)]
        assert sync_mode(moving, "phase", targets) == "phase"
        trajs = plan_sync(moving, targets, limits)
        assert len({round(tr.duration, 9) for tr in trajs}) == 1
        ts = np.linspace(0.0, trajs[0].duration, 401)
        path = np.array([tr.sample(ts)[0] for tr in trajs]).T - [s.p for s in starts]
        off = np.max(np.linalg.norm(path - np.outer(path @ d / (d @ d), d), axis=1))
        assert off <= 1e-9 * float(np.linalg.norm(d)), off  # on the line, to 1e-9
        for traj, lim, target in zip(trajs, limits, targets, strict=True):
            check_profile(traj, lim, target=target, points=401)
        theirs = oracle.move([(s.p, s.v, s.a) for s in moving], targets, limits, phase=True)
        if not math.isnan(theirs) and oracle.straight([s.p for s in moving], targets):
            assert trajs[0].duration == pytest.approx(theirs, rel=1e-6)
            compared += 1
    assert compared > 40  # from a moving state Ruckig often keeps to time synchronization
    # Off the line (one axis moving across it): time synchronization.
    across = [State(0.0, 0.5), State(0.0, 0.0)]
    assert sync_mode(across, "phase", [0.0, 4.0]) == "time"


def test_phase_sync_needs_rest_and_time_sync_is_the_fallback() -> None:
    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    moving = [State(0.0, 0.5), State(0.0)]
    assert sync_mode(moving) == "time" and sync_mode([State(), State()]) == "phase"
    assert sync_mode([State(), State()], "time") == "time"
    with pytest.raises(PlanningError, match="sync"):
        sync_mode([State()], "diagonal")
    trajs = plan_sync(moving, [3.0, 4.0], lim)  # from a moving start: time synchronized
    assert len({round(t.duration, 9) for t in trajs}) == 1
    phase = plan_sync([State(), State()], [3.0, 4.0], lim)
    time_ = plan_sync([State(), State()], [3.0, 4.0], lim, sync="time")
    assert phase[0].duration >= time_[0].duration * (1 - 1e-9)  # the line never saves time


def test_phase_sync_whose_line_the_planner_cannot_represent_is_synchronized_in_time() -> None:
    """Moves 1e101 s long: each axis plans (any length a float can say), but the line's
    limits (each axis's over its distance) fall below what the planner represents. That was
    a PlanningError about a vmax the user never gave; the axes now go in time."""
    lim = Limits(vmax=1e-60, amax=1e-60, jmax=1e-60)
    starts, targets = [State(), State()], [1e41, 2e41]
    with pytest.raises(PlanningError, match="straight line's limits"):
        line_limits(starts, targets, [lim, lim])
    assert sync_mode(starts, "phase", targets, lim) == "time"
    trajs = plan_sync(starts, targets, lim, sync="phase")
    assert trajs[0].duration == pytest.approx(trajs[1].duration, rel=1e-12)
    assert trajs[1].duration > 1e101
    for traj, target in zip(trajs, targets, strict=True):
        assert traj.end == (target, 0.0, 0.0)


def test_phase_sync_from_a_start_the_line_cannot_take_keeps_each_axis_in_its_limits() -> None:
    """Each axis inside its own limits, moving along the line, but the line's own start beyond
    its limits (it would brake at the jerk of the tightest axis): the third axis reached 4.27
    times its vmax. Such a start is synchronized in time instead, every axis in its limits."""
    from controller.trajectory import sync_mode

    starts = [
        State(-0.0021141490297393846, -0.019340112797904426, -0.8649201485614055),
        State(0.0, -0.0127935344782136, -0.5721469081980197),
        State(0.10801200262478458, -0.003823925457365786, -0.17101193820497904),
    ]
    targets = [0.0954320549961909, 0.06452706545536893, 0.12729882978768348]
    limits = [Limits(vmax=1.114668780510143, amax=0.8935039695008307, jmax=2.600727610783968),
              Limits(vmax=0.2352891297848754, amax=3.569675151608499, jmax=24.648459158749617),
              Limits(vmax=0.007547183668784463, amax=0.1923399736168787,
                     jmax=4.094360236308482)]  # fmt: skip
    assert sync_mode(starts, "phase", targets) == "phase"  # on the line...
    assert sync_mode(starts, "phase", targets, limits) == "time"  # ...but not within it
    trajs = plan_sync(starts, targets, limits, sync="phase")
    ends = {round(t.duration, 9) for t in trajs}
    assert len(ends) == 1  # they still arrive together
    for traj, lim, target in zip(trajs, limits, targets, strict=True):
        check_profile(traj, lim, target=target)


def test_a_plan_beyond_a_limit_is_refused_before_it_is_returned() -> None:
    """The planner's last check, whatever produced the plan: a segment beyond a limit is a
    PlanningError naming it, never a trajectory."""
    from controller.trajectory.planner import bounded
    from controller.trajectory.profile import Trajectory

    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    good = plan_move(State(), 3.0, lim)
    assert bounded(good, lim, State()) is good
    too_fast = Trajectory((0.0, 0.0, 0.0), [(1.0, 1.0), (3.5, 0.0)])  # v reaches 4 at a = 1
    with pytest.raises(PlanningError, match="velocity 4 beyond vmax 1"):
        bounded(too_fast, lim, State())
    with pytest.raises(PlanningError, match="jerk 2 beyond jmax 1"):
        bounded(Trajectory((0.0, 0.0, 0.0), [(0.1, 2.0)]), lim, State())
    # A start beyond the limits may come back toward them: its own figures are the bound.
    braking = plan_move(State(0.0, 3.0, 0.0), 50.0, lim)
    assert braking.duration > 0.0
    # amax while speeding up, dmax while slowing down (either way of travel), both where
    # the axis passes v = 0: the check once took the larger of the two for every piece.
    lopsided = Limits(vmax=10.0, amax=1.0, jmax=10.0, dmax=3.0)
    speeding = Trajectory((0.0, 0.0, 0.0), [(0.2, 10.0), (1.0, 0.0), (0.2, -10.0)])  # a = 2
    with pytest.raises(PlanningError, match="speeding up, beyond amax 1"):
        bounded(speeding, lopsided, State())
    slowing = Trajectory((0.0, -5.0, 0.0), [(0.2, 10.0), (1.0, 0.0), (0.2, -10.0)])  # v < 0
    assert bounded(slowing, lopsided, State(0.0, -5.0)) is slowing
    backwards = Trajectory((0.0, -1.0, 0.0), [(0.2, 10.0), (1.0, 0.0), (0.2, -10.0)])  # past 0
    with pytest.raises(PlanningError, match="speeding up, beyond amax 1"):
        bounded(backwards, lopsided, State(0.0, -1.0))
    sharp = Limits(vmax=10.0, amax=3.0, jmax=10.0, dmax=1.0)
    with pytest.raises(PlanningError, match="slowing down, beyond dmax 1"):
        bounded(slowing, sharp, State(0.0, -5.0))
    assert bounded(speeding, sharp, State()) is speeding
    for start in (State(0.0, 2.0, -0.5), State(0.0, -3.0, 0.5), State(0.0, 0.0, 0.9)):
        for target in (-20.0, -1.0, 1.0, 20.0):  # the planner's own plans pass, reversing too
            plan_move(start, target, lopsided), plan_move(start, target, sharp)


@pytest.mark.parametrize(
    "bad", ["1", None, [1.0], 1j, b"1", True, __import__("decimal").Decimal(1)]
)
def test_plan_sync_refuses_a_target_of_the_wrong_type_naming_it(bad) -> None:
    with pytest.raises(PlanningError, match="target"):
        plan_sync([State(), State()], [1.0, bad], Limits(vmax=1.0, amax=1.0, jmax=1.0))
