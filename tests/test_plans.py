"""Every plan the axis accepts stays inside its limits over the whole path (issue 23, items 2
and 6): a move whose path would leave the soft limits is refused and changes nothing;
limits lowered below the current state first brake the axis into them at its own limits,
never a fault. The pure rule (controller/plans.py) is drawn at random; the two breaks of the
issue are rerun on the virtual drive and read off the frames."""

from __future__ import annotations

import numpy as np
import pytest

from controller import plans
from controller.axis import AxisState
from controller.clock import SimClock
from controller.config import AxisConfig
from controller.errors import InputError
from controller.session import Session
from controller.trajectory import State, Trajectory, plan_move
from tests.conftest import make_config
from tests.test_axis import Recorder, _session

CFG = AxisConfig()  # vmax 100, amax = dmax 1000, jmax 10000, soft limits +-1000 mm
REL = 1e-6


def _within_axis_limits(traj: Trajectory, cfg: AxisConfig, start: State) -> None:
    """Velocity, acceleration and jerk within the axis's own limits everywhere (sampled,
    and every piece's jerk), the path within the soft limits or no further out than start."""
    lim = cfg.limits
    ts = np.linspace(0.0, traj.duration, 4001)
    _p, v, a, _j = traj.sample(ts)
    assert np.max(np.abs(v)) <= lim.vmax * (1 + REL) + 1e-9
    speeding = a * v > 0
    assert np.all(np.abs(a[speeding]) <= lim.amax * (1 + REL) + 1e-9)
    assert np.all(np.abs(a[~speeding]) <= lim.decel * (1 + REL) + 1e-9)
    assert max((abs(seg.jerk) for seg in traj.segments), default=0.0) <= lim.jmax * (1 + REL)
    low, high = traj.extent()
    lo, hi = cfg.soft_limits
    assert min(lo, start.p) - 1e-6 <= low and high <= max(hi, start.p) + 1e-6


def test_extent_is_where_the_path_turns() -> None:
    traj = plan_move(State(0.0, -40.0), 60.0, CFG.limits)  # moving away: brakes, reverses
    low, high = traj.extent()
    ts = np.linspace(0.0, traj.duration, 200_001)
    p = traj.sample(ts)[0]
    assert low == pytest.approx(p.min(), abs=1e-6) and low < -0.5
    assert high == pytest.approx(60.0)


def test_random_commands_from_moving_states_are_inside_or_refused() -> None:
    """From states on plans of the axis, with per-command limits lowered at random (down to
    1e-3 of the axis's): accepted plans keep the axis limits and the soft limits; the rest
    are refused naming where the path would go."""
    rng = np.random.default_rng(23)
    accepted = refused = braked = 0
    for _ in range(300):
        base = plan_move(State(float(rng.uniform(-900, 900))), float(rng.uniform(-990, 990)),
                         CFG.limits)  # fmt: skip
        start = State(*base.at(float(rng.uniform(0.0, base.duration)))[:3])
        lowered = {n: getattr(CFG, n) * 10 ** float(rng.uniform(-3, 0))
                   for n in ("vmax", "amax", "dmax", "jmax") if rng.random() < 0.5}  # fmt: skip
        limits = CFG.capped_limits(**lowered)
        target = float(rng.uniform(-1000, 1000))
        try:
            traj = plans.move(start, target, limits, CFG)
        except InputError as err:
            assert "path reaches" in str(err) and "nothing changed" in str(err)
            refused += 1
            continue
        accepted += 1
        braked += plans.outside(start, limits)
        _within_axis_limits(traj, CFG, start)
        assert traj.end[0] == pytest.approx(target, abs=1e-6)
    assert accepted > 100 and refused > 10 and braked > 10, (accepted, refused, braked)


def test_a_jog_slower_than_the_axis_moves_brakes_into_its_speed() -> None:
    start = State(0.0, 100.0, 0.0)
    traj = plans.jog(start, 20.0, CFG.limits, CFG)
    _within_axis_limits(traj, CFG, start)
    t_in = traj.time_at_velocity(20.0)
    assert t_in is not None and t_in < 0.2  # at the axis's own dmax and jmax, not slower


def test_outside_the_soft_limits_only_the_way_back_is_accepted() -> None:
    out = State(-1005.0)
    with pytest.raises(InputError, match="only motion back inside"):
        plans.jog(out, -10.0, CFG.limits, CFG)
    _within_axis_limits(plans.jog(out, 10.0, CFG.limits, CFG), CFG, out)
    _within_axis_limits(plans.move(out, -990.0, CFG.limits, CFG), CFG, out)


def test_a_move_whose_path_leaves_the_soft_limits_is_refused_on_the_bus() -> None:
    """The issue's break: cruising at vmax toward the soft limit, a move to -990 with dmax 10
    would run to -1400 mm. Refused; the move under way goes on to its own target; every
    setpoint on the wire stays inside."""
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        seq = ax.move(-999.0)
        assert s.run_until(lambda: ax.cmd.p < -900.0, 20.0)
        with pytest.raises(InputError, match=r"path reaches -1[34]\d\d"):
            ax.move(-990.0, ax.cfg.capped_limits(dmax=10.0))
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 10.0)
        targets = [f["TargetPosition"] for f in rec.decoded("RPDO1")]
        assert min(targets) >= -999_000 and not ax.faults


def test_lowered_jerk_while_accelerating_brakes_at_the_axis_limits() -> None:
    """The issue's other break: `move -900 --jmax 100` while accelerating at 500+ mm/s^2.
    Planned with the command's jerk alone it peaked at 1,262 mm/s; now it brakes into the
    new limits first: no setpoint refused, no fault, it arrives."""
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(500.0)
        assert s.run_until(lambda: ax.cmd.a > 500.0, 5.0)
        seq = ax.move(-900.0, ax.cfg.capped_limits(jmax=100.0))
        assert s.run_until(lambda: ax.outcome(seq, 0) is not None, 120.0)
        assert ax.outcome(seq, 0) == "done" and not ax.faults and ax.state is AxisState.READY
        targets = np.array([f["TargetPosition"] for f in rec.decoded("RPDO1")], dtype=float)
        v = np.diff(targets) / 0.002 / 1000.0
        assert np.max(np.abs(v)) <= 100.0 + 1.0  # counts rounding over one period
        assert ax.cmd.p == pytest.approx(-900.0)


def test_coordinated_moves_refuse_an_axis_beyond_their_limits() -> None:
    cfgs = [AxisConfig(name="x"), AxisConfig(name="y", node_id=2)]
    starts = [State(0.0, 80.0), State(0.0)]
    slow = [c.capped_limits(vmax=10.0) for c in cfgs]
    with pytest.raises(InputError, match="axis x moves at 80"):
        plans.sync(starts, [10.0, 10.0], slow, cfgs, "time")
    with pytest.raises(InputError, match="path reaches"):
        plans.sync([State(990.0, 100.0), State(0.0)], [995.0, 5.0],
                   [c.capped_limits(dmax=50.0) for c in cfgs], cfgs, "time")  # fmt: skip


def test_enabling_outside_the_soft_limits_holds_where_it_stands() -> None:
    """The issue's lurch: standing at -1005 mm, enabling wrote 0x607D = the soft limits, the
    drive clamped its target to -1000 and ran there at twice vmax. Now 0x607D is widened to
    take the motor in, nothing moves, and only the way back is accepted."""
    rec = Recorder()
    cfg = make_config()
    with Session(cfg, clock=SimClock(), trace=rec) as s:
        motor = s.sim.drives["x"]  # type: ignore[union-attr]
        motor.servo.position = -1_005_000.0  # counts: 5 mm beyond the soft limit
        assert s.run_until(s.ready, 5.0)
        ax = s.axis()
        s.run_until(lambda: False, 0.5)
        assert ax.state is AxisState.READY and not ax.faults
        assert motor.servo.position == pytest.approx(-1_005_000.0, abs=2.0)
        assert {f["TargetPosition"] for f in rec.decoded("RPDO1")} == {-1_005_000}
        written = [(f["SDO_Subindex"], f["SDO_Data"]) for f in rec.decoded("SDO_Request")
                   if f["SDO_Index"] == 0x607D and f["SDO_Command"] == 0x23]  # fmt: skip
        assert written[-1] == (1, -1_005_000 & 0xFFFF_FFFF)
        with pytest.raises(InputError, match="only motion back inside"):
            ax.jog(-10.0)
        with pytest.raises(InputError, match="outside the soft limits"):
            ax.move(-1010.0)
        seq = ax.move(-990.0)
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 5.0)
        assert ax.position == pytest.approx(-990.0, abs=0.01)
