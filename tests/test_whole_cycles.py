"""Whole-cycle durations (plans.whole_cycles): every move the loop runs lasts a whole number of
periods, its last setpoint is the target at a cycle, and a coordinated move's axes end in the
same cycle; the planner's minimum_duration for synchronized moves underneath."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import plans
from controller.clock import SimClock
from controller.machine import Machine
from controller.session import Session
from controller.trajectory import Limits, PlanningError, State, plan_move, plan_sync
from tests.conftest import make_multi_config

CFG = make_multi_config({"name": "x"}, {"name": "y", "cia402": {"node_id": 2}})
PERIOD_S = CFG.loop.period_ms / 1e3
LIM = Limits(vmax=100.0, amax=1000.0, jmax=10000.0)


def _cycles(duration_s: float) -> float:
    return duration_s / PERIOD_S


@pytest.mark.parametrize("target", [0.3, 7.0, 123.456, -500.0])
def test_a_move_lasts_whole_periods_and_ends_at_its_target(target: float) -> None:
    least = plan_move(State(0.0), target, LIM)
    whole = plans.move(State(0.0), target, LIM, CFG.axis("x"), PERIOD_S)
    n = _cycles(whole.duration)
    assert abs(n - round(n)) < 1e-6 and whole.duration >= least.duration
    assert whole.duration - least.duration < PERIOD_S
    p, v, a, _ = whole.at(round(n) * PERIOD_S)
    assert p == pytest.approx(target, abs=1e-9) and abs(v) < 1e-9 and abs(a) < 1e-6
    ts = np.linspace(0.0, whole.duration, 2001)
    _, vs, acc, _ = whole.sample(ts)
    assert np.abs(vs).max() <= LIM.vmax * (1 + 1e-9) and np.abs(acc).max() <= LIM.amax * (1 + 1e-9)


@pytest.mark.parametrize("mode", ["phase", "time"])
def test_plan_sync_takes_a_minimum_duration_and_keeps_its_line(mode: str) -> None:
    starts, targets = [State(0.0), State(0.0)], [30.0, 10.0]
    least = plan_sync(starts, targets, LIM, mode)
    slow = plan_sync(starts, targets, LIM, mode, least[0].duration + 0.37)
    assert [t.duration for t in slow] == pytest.approx([least[0].duration + 0.37] * 2)
    ts = np.linspace(0.0, slow[0].duration, 501)
    x, y = slow[0].sample(ts)[0], slow[1].sample(ts)[0]
    assert x[-1] == pytest.approx(30.0) and y[-1] == pytest.approx(10.0)
    if mode == "phase":
        np.testing.assert_allclose(y, x / 3.0, atol=1e-9)  # one line
    with pytest.raises(PlanningError, match="minimum_duration"):
        plan_sync(starts, targets, LIM, mode, math.inf)


def _ends(s: Session, cmd) -> dict[str, int]:
    """Run ``cmd`` to its end: the cycle (ns) at which each of its axes' trajectory ended."""
    assert s.run_until(lambda: all(s.axis(n).traj is not None for n in cmd.targets), 5.0)
    ended: dict[str, int] = {}

    def all_ended() -> bool:
        for name in cmd.targets:
            a = s.axis(name)
            if a.traj is None and name not in ended:
                ended[name] = a.cmd_ns
        return len(ended) == len(cmd.targets)

    assert s.run_until(all_ended, 30.0)
    return ended


def test_the_loop_runs_every_move_for_whole_periods_and_coordinated_axes_end_together() -> None:
    s = Session(CFG, clock=SimClock(), enable=False)
    with s, Machine(s) as m:
        m.start()
        m.enable()
        assert s.run_until(lambda: s.axis("x").state.value == "READY", 5.0)
        for give in (lambda: m.move("x", 12.345), lambda: m.move_sync({"x": 40.0, "y": -7.5})):
            cmd = give()
            assert cmd.planned_s is not None
            n = _cycles(cmd.planned_s)
            assert abs(n - round(n)) < 1e-6  # reported as it will run
            assert len(set(_ends(s, cmd).values())) == 1  # every axis of it in one cycle
            for name, target in cmd.targets.items():
                assert s.axis(name).cmd.p == target  # the last setpoint is the target itself
