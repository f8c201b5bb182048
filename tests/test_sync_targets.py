"""Synchronized moves to moving targets (plan_sync's target_velocities, target_accelerations,
minimum_duration and per-axis sync): all arrive together in the state asked, in phase (one
straight line) where the end state lies along the line too, each axis within its limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.trajectory import Limits, PlanningError, State, plan_move, plan_sync

LIM = Limits(vmax=10.0, amax=20.0, jmax=100.0)


def _inside(traj, lim: Limits = LIM) -> None:
    ts = np.linspace(0.0, traj.duration, 4001)
    _, v, a, j = traj.sample(ts)
    assert np.abs(v).max() <= lim.vmax * (1 + 1e-9)
    assert np.abs(a).max() <= max(lim.amax, lim.decel) * (1 + 1e-9)
    assert np.abs(j).max() <= lim.jmax * (1 + 1e-9)


def test_time_synchronized_axes_arrive_together_each_in_its_own_moving_state() -> None:
    starts = [State(0.0), State(1.0, -2.0), State(-4.0, 0.0, 5.0)]
    trajs = plan_sync(starts, [5.0, -3.0, 2.0], LIM, "time", target_velocities=[2.0, -1.0, 0.5],
                      target_accelerations=[0.0, 0.0, 1.0])  # fmt: skip
    assert len({round(t.duration, 9) for t in trajs}) == 1
    ends = [t.at(t.duration)[:3] for t in trajs]
    assert ends == [pytest.approx((5.0, 2.0, 0.0)), pytest.approx((-3.0, -1.0, 0.0)),
                    pytest.approx((2.0, 0.5, 1.0))]  # fmt: skip
    for t in trajs:
        _inside(t)


def test_phase_sync_to_an_end_state_along_the_line_stays_on_it() -> None:
    x, y = plan_sync([State(0.0), State(0.0)], [6.0, 3.0], LIM, "phase",
                     target_velocities=[2.0, 1.0])  # fmt: skip
    ts = np.linspace(0.0, x.duration, 400)
    np.testing.assert_allclose(y.sample(ts)[0], x.sample(ts)[0] / 2.0, atol=1e-12)
    assert x.at(x.duration)[:2] == pytest.approx((6.0, 2.0))
    assert y.at(y.duration)[:2] == pytest.approx((3.0, 1.0))
    _inside(x)
    _inside(y)
    # Off the line (y would arrive too fast for it): time synchronization, each its own state.
    x, y = plan_sync([State(0.0), State(0.0)], [6.0, 3.0], LIM, "phase",
                     target_velocities=[2.0, 3.0])  # fmt: skip
    assert x.duration == pytest.approx(y.duration)
    assert y.at(y.duration)[:2] == pytest.approx((3.0, 3.0))
    assert not np.allclose(y.sample(ts)[0], x.sample(ts)[0] / 2.0, atol=1e-3)


def test_an_axis_without_synchronization_takes_its_own_least_time() -> None:
    starts = [State(0.0)] * 3
    x, y, z = plan_sync(starts, [6.0, 3.0, 0.5], LIM, ["phase", "phase", "none"])
    assert x.duration == pytest.approx(y.duration)
    assert z.duration == pytest.approx(plan_move(State(0.0), 0.5, LIM).duration)
    assert z.duration < x.duration / 2


def test_a_minimum_duration_with_moving_targets() -> None:
    least = plan_sync([State(0.0), State(0.0)], [6.0, 3.0], LIM, target_velocities=[2.0, 1.0])
    slow = plan_sync([State(0.0), State(0.0)], [6.0, 3.0], LIM, target_velocities=[2.0, 1.0],
                     minimum_duration=least[0].duration + 0.5)  # fmt: skip
    assert [t.duration for t in slow] == pytest.approx([least[0].duration + 0.5] * 2)
    assert slow[0].at(slow[0].duration)[:2] == pytest.approx((6.0, 2.0))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"target_velocities": [1.0]}, "target_velocities must be a list of 2 numbers"),
        ({"target_velocities": [1.0, math.nan]}, "target_velocities must be finite"),
        ({"target_accelerations": "fast"}, "target_accelerations must be a list"),
        ({"sync": ["phase", "sideways"]}, "sync must be one of"),
        ({"sync": ["phase"]}, "or 2 of them"),
        ({"target_velocities": [11.0, 0.0]}, "target_velocity 11.0 exceeds vmax"),
    ],
)
def test_bad_per_axis_arguments_are_refused_naming_them(kwargs: dict, message: str) -> None:
    with pytest.raises(PlanningError, match=message):
        plan_sync([State(0.0), State(0.0)], [6.0, 3.0], LIM, **kwargs)
