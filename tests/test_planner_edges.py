"""Cases an audit against Ruckig 0.19 found refused or detouring (issue 25), each as it was
reported, and the families they came from, seeded."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.trajectory import Limits, PlanningError, State, plan_move
from tests.trajectory_oracle import Oracle, check_profile


def _ends_at(traj, target: float, v_end: float, a_end: float = 0.0) -> None:
    p, v, a, _ = traj.at(traj.duration)
    assert p == pytest.approx(target, rel=1e-12, abs=1e-15)
    assert v == pytest.approx(v_end, rel=1e-9) and a == pytest.approx(a_end, abs=1e-9)


def test_the_critical_distance_of_a_move_to_a_moving_target_plans() -> None:
    """There the longest push lands exactly and the cruise at vmax is 0 s long (-5e-15 by
    rounding): both were missed and the move refused; a target 1e-9 away planned."""
    start = State(-0.05240152304792404, -0.017203336332551025, 0.014161722881087482)
    lim = Limits(vmax=0.3620352350660536, amax=0.01480929060944019, jmax=0.053509867437347675)
    target, v_end = -8.883708809700323, -0.061150892804639846
    traj = plan_move(start, target, lim, target_velocity=v_end)
    assert traj.duration == pytest.approx(44.5468191417754, rel=1e-9)  # Ruckig's
    _ends_at(traj, target, v_end)
    check_profile(traj, lim)


@pytest.mark.parametrize("distance", [1.053763145609282e-13, 1e-12, 1e-11, 1e-10])
def test_tiny_moves_from_rest_to_a_small_target_velocity_plan(distance: float) -> None:
    """Back a little, then forward to the speed: the landing search stopped at a miss its
    own tolerance took (relative to the plain transition's overshoot) and the landing check
    refused (relative to the move): refused for every distance up to 1e-10."""
    lim = Limits(vmax=1129882.37, amax=3403.08, jmax=8808.48)
    v_end = 0.00040818649648122955
    traj = plan_move(State(), distance, lim, target_velocity=v_end)
    theirs = Oracle().move([(0.0, 0.0, 0.0)], [distance], [lim], target_velocities=[v_end])
    assert traj.duration == pytest.approx(theirs, rel=1e-6)
    p, v, _, _ = traj.at(traj.duration)
    assert abs(p - distance) <= 1e-10 * distance and v == pytest.approx(v_end, rel=1e-9)


def test_a_replan_an_instant_before_a_moving_end_is_the_plans_own_last_ramp() -> None:
    """The issue's worst: 2.68e-9 s left, planned as 2,112.79 s (the end speed one ulp off
    the start's own took a dip and the long way round)."""
    start = State(-42559367.18135522, 23662.222492892484, 33.413623793814345)
    lim = Limits(vmax=36471.52511724333, amax=45.036564870561385, jmax=12.475793640021488)
    target, v_end, a_end = -42559367.18129186, 23662.22249298195, 33.41362376040989
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
    assert traj.duration == pytest.approx(2.677541427633809e-09, rel=1e-6, abs=0.0)  # Ruckig's


def test_the_last_ramp_of_a_plan_whose_stop_would_pass_vmax_is_not_braked() -> None:
    """Arriving accelerating toward vmax, the state a moment before the end would pass
    vmax if it stopped: it was first braked as a start outside the limits, and took
    0.0336 s where 8.2e-10 s was left."""
    start = State(-0.0023759631174959076, -0.0003200957497410627, -0.08226900632696305)
    lim = Limits(vmax=0.00041798131115644484, amax=0.10644498783564696, jmax=17.141631984807606)
    target, v_end, a_end = -0.002375963117757597, -0.00032009581699880444, -0.08226899231308824
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
    assert traj.duration == pytest.approx(8.175344501588952e-10, rel=1e-3, abs=0.0)


def test_replans_near_the_end_of_plans_arriving_moving_take_what_is_left() -> None:
    """The family: plans to a target velocity (and acceleration, half of them), replanned
    from their own state 1e-13..1e-3 of their duration before the end; what is left may
    grow by no more than 1e-6 of the plan (369 of 521 detoured, median 0.75x)."""
    rng = np.random.default_rng(25)
    detours = planned = 0
    while planned < 200:
        amax = 10.0 ** rng.uniform(-3, 3)
        jmax = amax / 10.0 ** rng.uniform(-3, 3)
        vmax = 10.0 ** rng.uniform(-6, 9) * amax * amax / jmax
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax)
        v_end = rng.uniform(-1, 1) * vmax * 0.999
        a_end = rng.uniform(-1, 1) * amax * 0.999 if rng.random() < 0.5 else 0.0
        scale = vmax * vmax / amax + amax**3 / jmax**2
        target = rng.uniform(-1, 1) * scale * 10.0 ** rng.uniform(-2, 2)
        start = State(rng.uniform(-10, 10) * scale, rng.uniform(-0.5, 0.5) * vmax)
        target += start.p
        try:
            traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
        except PlanningError:  # a target state beyond vmax's reach (checked, refused)
            continue
        planned += 1
        left_s = traj.duration * 10.0 ** rng.uniform(-13, -3)
        p, v, a, _ = traj.at(traj.duration - left_s)
        again = plan_move(State(p, v, a), target, lim, target_velocity=v_end,
                          target_acceleration=a_end)  # fmt: skip
        detours += again.duration - left_s > 1e-6 * traj.duration
    assert detours == 0


@pytest.mark.parametrize(
    ("start", "target", "v_end", "a_end", "limits", "left_s"),
    [
        (State(562.1720021674203, -13.695439341533417, 0.008167834703613076), 562.172002147099,
         -13.695439341521304, 0.0081678347893719,
         Limits(vmax=18.392971506858913, amax=0.011458046152779396, jmax=0.057826141457202856),
         1.4831250853926349e-09),
        (State(-4.147047645068451e-05, 0.35167126944456184, 1.4418700399966013),
         -4.147047644863233e-05, 0.3516712694445704, 1.4418700400257596,
         Limits(vmax=2.142184719253379, amax=103.53207681500086, jmax=4975.570507805831),
         5.853671718798554e-15),
    ],
)  # fmt: skip
def test_a_landing_in_a_window_that_opens_at_a_break_off_by_its_rounding(
    start, target, v_end, a_end, limits, left_s
) -> None:
    """Replans of the campaign's near-the-end family (1e-9 and 6e-15 s left), where the
    last ramp's shape reaches the end state only on a window 1e-16 s wide next to a break
    (where it can appear), the break computed 1e-3 of the window off: a scan that takes
    the shape's reach as constant between breaks, judged at their middle, missed it and
    took 4,800 s and 0.05 s."""
    traj = plan_move(start, target, limits, target_velocity=v_end, target_acceleration=a_end)
    assert traj.duration == pytest.approx(left_s, rel=2e-3, abs=0.0)
    _ends_at(traj, target, v_end, a_end)


def test_a_landing_search_that_ends_where_its_shape_does_not_reach_is_no_landing() -> None:
    """A replan 0.35 s before the end of a plan at 1.3e9/s (the near-the-end family): the
    root search of one shape's landing ends on a time, next to the edge of where that shape
    reaches the end state, where it does not (its error is NaN). That is no landing (a
    rewrite of the check as "off by more than the tolerance" took NaN as on target and
    built the shape that is not there: AssertionError)."""
    start = State(5.741262952221374e16, 1330306263.3719888, 0.07495631482950726)
    lim = Limits(vmax=1362691489.928044, amax=0.9506084541849725, jmax=0.0311620529425867,
                 dmax=0.9506084541849725)  # fmt: skip
    target, v_end, a_end = 5.741262999385362e16, 1330306263.396605, 0.06390830803515368
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
    assert traj.duration == pytest.approx(0.3545339844813354, rel=1e-9)
    _ends_at(traj, target, v_end, a_end)
    check_profile(traj, lim)


@pytest.mark.parametrize("position", [1.0, 1000.0, -3.7e6])
@pytest.mark.parametrize("ulps", [1, 10, 63, 127, 1000])
def test_a_move_of_a_few_ulps_of_its_position_is_a_move_not_a_step(position, ulps) -> None:
    """Under 64-128 ulps of the position a move from rest was planned as a stop, 0 s long:
    a step of that size in one cycle. Now as long as Ruckig's, to 1e-12."""
    lim = Limits(vmax=1.0, amax=1.0, jmax=1.0)
    target = position + ulps * math.ulp(position)
    traj = plan_move(State(position), target, lim)
    theirs = Oracle().move([(position, 0.0, 0.0)], [target], [lim])
    assert traj.duration == pytest.approx(theirs, rel=1e-12, abs=0.0) and traj.duration > 0.0
    assert traj.at(traj.duration)[0] == target


def test_a_tiny_move_far_out_takes_as_long_as_the_same_move_at_zero() -> None:
    """11 ulps at 4.7e18 (a campaign case of seed 13, 1.2% slower than Ruckig there): a
    move is the same move wherever it starts, so its time is Ruckig's for the same distance
    from 0. Ruckig's own plan at the offset is quicker because it stops 389 of the 11,264
    units short, on a position that rounds onto the target (an ulp there is 1,024): the
    campaign counts that as Ruckig off its target (``_ulp_s``)."""
    lim = Limits(vmax=797269.4273691581, amax=0.0058579870817376395, jmax=6.080217622050484e-06)
    start, target = 4.691719827242693e18, 4.691719827242704e18
    distance = target - start  # (exact: 11 ulps)
    far = plan_move(State(start), target, lim)
    near = plan_move(State(0.0), distance, lim)
    theirs = Oracle().move([(0.0, 0.0, 0.0)], [distance], [lim])
    assert far.duration == pytest.approx(near.duration, rel=1e-12, abs=0.0)
    assert far.duration == pytest.approx(theirs, rel=1e-12, abs=0.0)
    assert far.at(far.duration)[0] == target
    check_profile(far, lim)


def test_asymmetric_limits_arriving_accelerating_are_as_quick_as_ruckig() -> None:
    """dmax != amax with a target acceleration: the transition to the moving end ran under
    the lower of the two all the way (1,710 of 10,900 campaign cases slower, up to 2.3x);
    now amax where it speeds the axis up, dmax where it slows it down. Moves that keep
    their direction, as Ruckig's per-sign limits mean the same thing only then."""
    rng = np.random.default_rng(41)
    oracle = Oracle()
    compared = 0
    while compared < 150:
        amax = 10.0 ** rng.uniform(-2, 2)
        jmax = amax / 10.0 ** rng.uniform(-2, 2)
        vmax = 10.0 ** rng.uniform(-1, 3) * amax * amax / jmax
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=amax * 10.0 ** rng.uniform(-1, 1))
        low = min(lim.amax, lim.decel)
        start = State(0.0, rng.uniform(0.0, 0.9) * vmax, rng.uniform(-0.5, 0.5) * low)
        v_end, a_end = rng.uniform(0.0, 0.9) * vmax, rng.uniform(-0.9, 0.9) * low
        target = (vmax * vmax / low + amax**3 / jmax**2) * 10.0 ** rng.uniform(-1, 1)
        try:
            traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
        except PlanningError:  # a target state only reachable through a speed above vmax
            continue
        _, v, _, _ = traj.sample(np.linspace(0.0, traj.duration, 301))
        if np.any(v < -1e-12 * vmax):
            continue  # it reversed: per-sign limits differ from ours there
        check_profile(traj, lim)
        theirs = oracle.move([(0.0, start.v, start.a)], [target], [lim], [True],
                             target_velocities=[v_end], target_accelerations=[a_end])  # fmt: skip
        p_end, v_out, a_out = oracle.end_states()[0]
        if (
            math.isnan(theirs)
            or abs(p_end - target) > 1e-9 * target
            or abs(v_out - v_end) > 1e-9 * vmax
            or abs(a_out - a_end) > 1e-9 * amax
        ):
            continue  # Ruckig found none, or its own ends off the target state
        compared += 1
        assert traj.duration <= theirs * (1 + 1e-6), (start, target, lim, v_end, a_end)


def test_a_transition_that_passes_rest_at_its_very_end_slows_under_dmax() -> None:
    """Arriving at -0.0014/s and speeding up at -0.0149/s², the last transition slows the
    axis under dmax and, as its acceleration turns, takes it 0.0003/s past rest: its speed
    does not keep one sign, and it ran under the lower limit all the way (1377.27 s, 4.7%
    slower than Ruckig; the worst of five in campaigns with seeds 11-14). Past rest its
    acceleration keeps within amax, so dmax serves (``shapes._within_both``)."""
    start = State(96955.57200877188, -2.571668580144752, -0.023424757900288258)
    lim = Limits(vmax=11.067886469849947, amax=0.02434009036086852, jmax=0.06613818510968426,
                 dmax=0.03348728389820396)  # fmt: skip
    target, v_end, a_end = 85715.99669278515, -0.0014437486924775238, -0.014864970754655146
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end)
    _ends_at(traj, target, v_end, a_end)
    check_profile(traj, lim)
    theirs = Oracle().move([(start.p, start.v, start.a)], [target], [lim], [False],
                           target_velocities=[v_end], target_accelerations=[a_end])  # fmt: skip
    assert traj.duration == pytest.approx(theirs, rel=1e-6)  # 1315.23 s, Ruckig's


# A start, limits, target state and minimum duration (s) arriving accelerating.
_WINDOW = (State(0.0, 0.4901783581494227, 0.0),
           Limits(vmax=0.5126491770652879, amax=552.9378648732048, jmax=817.3295462377248),
           -0.0025368687815449527, -0.009560120975647728, 22.007197865884766)  # fmt: skip
_NARROW = (State(-9.215485393704346e-07, -1.2265528671257417e-05, 0.0014420675427974578),
           Limits(vmax=2.2168097241704633e-05, amax=0.0022360951513639526,
                  jmax=0.0409266515954631),
           -9.116984254875116e-07, 1.0966711797596979e-05, 0.0008129853320133436)  # fmt: skip


@pytest.mark.parametrize(("case", "wanted"),
                         [(_WINDOW, 0.1), (_WINDOW, 0.105), (_WINDOW, 0.11),
                          (_NARROW, 0.0216212555206998)])  # fmt: skip
def test_minimum_durations_arriving_accelerating_take_exactly_that(case, wanted: float) -> None:
    """0.105 s was refused (0.1 and 0.11 planned): no cruise and no lowered limit takes
    it; four full-jerk pieces do (Ruckig: exactly 0.105 s). The campaign's case took the
    next feasible 0.122 s where Ruckig takes 0.0216 s (least 0.0194 s): the junction state
    of that shape lay between two speeds a scan of junctions tried."""
    start, lim, target, v_end, a_end = case
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end,
                     minimum_duration=wanted)  # fmt: skip
    assert traj.duration == pytest.approx(wanted, rel=1e-9)
    check_profile(traj, lim)
    last = traj.segments[-1]
    t = last.duration
    scale = max(abs(start.p), abs(target))
    assert last.p + t * (last.v + t * (last.a / 2 + t * last.jerk / 6)) == pytest.approx(
        target, abs=1e-10 * scale
    )
    assert last.v + t * (last.a + t * last.jerk / 2) == pytest.approx(v_end, abs=1e-11 * lim.vmax)
    assert last.a + t * last.jerk == pytest.approx(a_end, abs=1e-9 * lim.amax)


def test_a_minimum_duration_whose_cruise_lies_in_a_window_narrower_than_the_scan() -> None:
    """A campaign case (seed 7): arriving decelerating, the cruise speeds that can cruise
    at all are two windows, one 0.06 of vmax's 5 wide (normalized) between two scanned
    speeds that cannot, their cruise length falling toward both. Ruckig cruises in it and
    takes exactly the 0.2625 s asked; that window unseen, the next feasible was 0.961 s."""
    start = State(22.429643318746017, 0.12774617678705427, 0.07899605359056174)
    lim = Limits(vmax=0.15536140392415895, amax=0.4139474464381397, jmax=5.521323156535833)
    target, v_end, a_end = 22.45549579160794, 0.07154990473732205, -0.1674303023030833
    wanted = 0.2625075320598536
    traj = plan_move(start, target, lim, target_velocity=v_end, target_acceleration=a_end,
                     minimum_duration=wanted)  # fmt: skip
    assert traj.duration == pytest.approx(wanted, rel=1e-9)
    check_profile(traj, lim)
    _ends_at(traj, target, v_end, a_end)


@pytest.mark.parametrize(
    ("start", "target", "v_end", "a_end", "limits", "wanted"),
    [
        (State(-974.3636660174343, 1.2847857780281196, -0.009197423608679797),
         -883.9186483655645, 0.033332303911254677, -0.008179618331940003,
         Limits(vmax=1.3886848049438811, amax=0.00986514255650908, jmax=3.101941822919464e-05),
         143.2609239197664),
        (State(198.802843315875, -10.526792326149206, 1.143553466555147), 175.30943883239104,
         2.9560099631006795, 3.7337947401058917,
         Limits(vmax=17.31390239350242, amax=3.785162313527675, jmax=2.096320591061904),
         5.524025015192083),
        (State(-88792356.82616377, 2094.9773612391114, 9.536946372104488), -88336727.72611246,
         328.60923593127, 0.0,
         Limits(vmax=3921.5824305337414, amax=160.6033730483708, jmax=0.17457568859935663),
         308.96604982966005),
    ],
)  # fmt: skip
def test_a_minimum_duration_that_holds_an_acceleration_of_its_own(
    start, target, v_end, a_end, limits, wanted
) -> None:
    """Seed-7 campaign cases that no cruise, lowered limits or four ramps take: Ruckig holds
    an acceleration at a level of its own (down past -8.7, back up to it, 80 s there, up
    to 0, with amax 160). Four pieces with one hold take them exactly; the next feasible
    took 1,200 s for 143, 5.81 for 5.52 and 333 for 309."""
    traj = plan_move(start, target, limits, target_velocity=v_end, target_acceleration=a_end,
                     minimum_duration=wanted)  # fmt: skip
    assert traj.duration == pytest.approx(wanted, rel=1e-9)
    check_profile(traj, limits)
    _ends_at(traj, target, v_end, a_end)


def test_a_push_judged_out_of_reach_has_no_landing_of_any_shape() -> None:
    """Arriving accelerating, a push direction whose every landing would have to cover the
    distance faster than its speed bound allows is not scanned (``_out_of_reach``). The
    bound must hold: on random moves (limits over decades, half asymmetric), no push it
    skips lands with any shape, and it does skip pushes of the longer moves, and many
    pushes away from the target of the shorter ones (after which the axis moves away:
    a bound at the speed limit kept them, and they doubled the time of a short move)."""
    from controller.trajectory.solver import solver_for

    rng = np.random.default_rng(31)
    skipped = short_away = short_away_skipped = 0
    for i in range(300):
        amax = 10.0 ** rng.uniform(-2, 2)
        jmax = amax / 10.0 ** rng.uniform(-2, 2)
        vmax = 10.0 ** rng.uniform(-3, 3) * amax * amax / jmax
        lim = Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=amax * 10.0 ** rng.uniform(-1, 1)
                     if i % 2 else None)  # fmt: skip
        a_lim = min(lim.amax, lim.decel)
        scale = vmax * vmax / amax + amax**3 / jmax**2
        start = State(0.0, rng.uniform(-1, 1) * vmax, rng.uniform(-1, 1) * a_lim)
        target = rng.normal() * scale * 10.0 ** rng.uniform(-2, 1)
        v_end, a_end = rng.uniform(-0.5, 0.5) * vmax, rng.uniform(-1, 1) * a_lim
        _, solver = solver_for(start, target, lim, v_end, a_end)
        if solver.direction() == 0.0:
            continue
        for s in (1.0, -1.0):
            push = solver._push_on(s)
            short_away += s != solver.direction() and abs(target) < scale
            if not solver._out_of_reach(push):
                continue
            skipped += 1
            short_away_skipped += s != solver.direction() and abs(target) < scale
            for shape in (1.0, -1.0, 2.0, -2.0):
                assert solver._landings(push, (shape,)) == [], (start, target, lim, s, shape)
    assert skipped > 50
    assert short_away_skipped > 0.3 * short_away  # (100 of 222; a bound at V skipped 17)
