"""The safety chain (docs/architecture.md "Contracts"): no setpoint the limits forbid reaches
the bus, faults end with the drive switched off and still supervised, commands cannot kill the loop,
and every way out of a command leaves the drives off, read off the frames themselves."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller import axis as axis_mod
from controller import feed as feed_mod
from controller.axis import AxisState
from controller.clock import SimClock
from controller.direct import LocalClient
from controller.drive.cia402 import POWERED, PowerState
from controller.errors import DriveFault
from controller.faults import FaultKind
from controller.guard import SetpointGuard
from controller.machine import Machine
from controller.session import Session
from controller.trajectory import Limits, State, Trajectory, plan_move, plan_velocity
from tests.conftest import make_multi_config
from tests.test_axis import Recorder, _session
from tests.tracecheck import controlwords, max_setpoint_step

LIMITS = Limits(vmax=100.0, amax=1000.0, jmax=10_000.0, dmax=500.0)
SOFT = (-1000.0, 1000.0)
COUNTS_PER_MM = 1000.0


def _guard(period_s: float = 0.002) -> SetpointGuard:
    return SetpointGuard(LIMITS, SOFT, period_s, COUNTS_PER_MM, "mm")


def _stream(traj: Trajectory, period_s: float, t0: float = 0.0) -> list[tuple[float, float, float]]:
    n = math.ceil(traj.duration / period_s) + 3
    return [traj.at(t0 + k * period_s)[:3] for k in range(1, n)]


# -- the guard alone -------------------------------------------------------------------------


@pytest.mark.parametrize("period_s", [0.001, 0.002, 0.01])
def test_the_guard_passes_every_setpoint_of_planned_motion(period_s: float) -> None:
    """Moves from rest and from motion, reversals under amax and dmax, stops, replans: every
    sampled setpoint passes (the guard is a net for what the planner must never do)."""
    rng = np.random.default_rng(12)
    guard = _guard(period_s)
    state = State(0.0)
    for _ in range(60):
        target = float(rng.uniform(*SOFT))
        traj = plan_move(state, target, LIMITS)
        cut = float(rng.uniform(0.0, traj.duration))  # replan mid-way, as a new command does
        for p, v, a in _stream(traj, period_s):
            assert guard.check(p, v, a) is None, (p, v, a)
        p, v, a, _ = traj.at(cut)
        guard.reset(p, v, a)
        stop = plan_velocity(State(p, v, a), 0.0, LIMITS)
        for sp in _stream(stop, period_s):
            assert guard.check(*sp) is None
        state = State(*stop.end)
        guard.reset(*stop.end)


@pytest.mark.parametrize(
    ("last", "nxt", "named"),
    [
        ((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), "position step 10"),  # the 10 mm step in a cycle
        ((0.0, 0.0, 0.0), (0.05, 50.0, 0.0), "velocity step"),
        ((0.0, 99.0, 0.0), (0.21, 101.0, 0.0), "exceeds vmax 100"),
        ((0.0, 10.0, 999.0), (0.02, 12.0, 1001.0), "exceeds amax 1000"),
        ((0.0, 10.0, -499.0), (0.02, 9.0, -501.0), "exceeds dmax 500"),  # slowing: dmax
        ((0.0, 0.0, 0.0), (0.0, 0.0, 100.0), "jerk"),
        ((0.0, 0.0, 0.0), (float("nan"), 0.0, 0.0), "not finite"),
        ((0.0, 0.0, 0.0), (0.0, float("inf"), 0.0), "not finite"),
        ((1000.0, 0.0, 0.0), (1000.01, 5.0, 0.0), "velocity step"),
        ((999.9999, 0.1, 0.0), (1000.0001, 0.1, 0.0), "soft limits"),
    ],
)
def test_the_guard_refuses_a_setpoint_naming_the_figure(last, nxt, named) -> None:
    guard = _guard()
    guard.reset(*last)
    why = guard.check(*nxt)
    assert why is not None and named in why, why
    assert guard.last == last  # a refused setpoint is never taken as the last good one


def test_outside_the_soft_limits_the_guard_lets_the_axis_come_back_only() -> None:
    guard = _guard()
    guard.reset(1005.0)  # enabled out there (the setpoint follows the drive when enabling)
    assert guard.check(1005.0, 0.0, 0.0) is None  # holding
    traj = plan_move(State(1005.0), 990.0, LIMITS)
    for sp in _stream(traj, 0.002):
        assert guard.check(*sp) is None  # on the way back in
    guard.reset(1005.0)
    away = plan_move(State(1005.0), 1010.0, LIMITS)
    assert any(guard.check(*sp) is not None for sp in _stream(away, 0.002))


# -- the guard in the cycle ------------------------------------------------------------------


def _controlwords(rec: Recorder) -> list[int]:
    return controlwords(rec.frames)


def _max_step_counts(rec: Recorder) -> int:
    """The largest step between consecutive setpoints the drive followed (sent while its
    statusword said OPERATION_ENABLED; in any other state it ignores them)."""
    return max_setpoint_step(rec.frames)[1]


VMAX_STEP_COUNTS = 100.0 * COUNTS_PER_MM * 0.002 + 1  # vmax x period, plus rounding


def test_a_broken_trajectory_never_reaches_the_bus() -> None:
    """A trajectory that jumps 10 mm in one cycle (as `--dmax 1e-12` once planned): the
    setpoint is refused, the axis faults naming the figure, stops from its last good
    setpoint and is switched off."""
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        s.run_until(lambda: False, 0.1)
        ax.move(50.0)
        assert s.run_until(lambda: ax.cmd.v == 100.0 and ax.cmd.a == 0.0, 2.0)  # cruising
        here = ax.cmd
        # Its end is pinned 10 mm beyond where its segment goes.
        broken = Trajectory((here.p, here.v, 0.0), [(0.001, 0.0)], end_p=here.p + 10.0,
                            end_v=here.v)  # fmt: skip
        s.runtime.commands.put(lambda: ax.start_trajectory(broken, axis_mod.new_command_seq()))
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        fault = ax.faults[0]
        assert fault.kind is FaultKind.SETPOINT_REFUSED and "position step" in fault.message
        assert s.run_until(lambda: not ax.powered and not ax.moving, 2.0)
        s.run_until(lambda: False, 0.1)
        assert _max_step_counts(rec) <= VMAX_STEP_COUNTS
        assert _controlwords(rec)[-1] == 0x06  # shut down once stopped, never left at 0x0F
        assert ax.drive.view.state == PowerState.READY_TO_SWITCH_ON
        assert ax.state == AxisState.FAULT and ax.cmd.v == 0.0


def test_when_the_stop_itself_is_refused_the_drive_quick_stops(monkeypatch) -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(200.0)
        assert s.run_until(lambda: ax.cmd.v == 100.0 and ax.cmd.a == 0.0, 2.0)  # cruising

        def broken_stop(start, velocity, limits):  # jumps too: nothing better is possible
            return Trajectory((start.p, start.v, start.a), [(0.0005, 0.0)], end_p=start.p + 5.0)

        monkeypatch.setattr(axis_mod, "plan_velocity", broken_stop)
        here = ax.cmd
        broken = Trajectory((here.p, here.v, 0.0), [(1.0, -1e5)])  # a jerk of 1e5 mm/s^3
        s.runtime.commands.put(lambda: ax.start_trajectory(broken, axis_mod.new_command_seq()))
        assert s.run_until(lambda: len(ax.faults) >= 2, 1.0)
        assert "jerk" in ax.faults[0].message and "position step" in ax.faults[1].message
        assert s.run_until(lambda: not ax.powered, 3.0)
        words = _controlwords(rec)
        assert words[-2:] == [0x02, 0x00]  # the drive's quick stop, then disable voltage
        assert _max_step_counts(rec) <= VMAX_STEP_COUNTS
        assert abs(s.sim.drives["x"].servo.velocity) < 1.0  # type: ignore[union-attr]


# -- supervised whenever powered -------------------------------------------------------------


def test_after_a_faults_stop_the_drive_is_off_and_still_supervised() -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(300.0)
        s.run_until(lambda: False, 0.3)
        s.sim.inject("x", "stall")  # type: ignore[union-attr]
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        assert ax.faults[0].kind is FaultKind.FOLLOWING_ERROR
        assert s.run_until(lambda: not ax.powered and ax.drive.controlword == 0x06, 2.0)
        s.run_until(lambda: False, 0.01)
        # Off: shut down after the stop, or in FAULT if the drive's own window tripped too.
        assert _controlwords(rec)[-1] == 0x06
        assert ax.drive.view.state in (PowerState.READY_TO_SWITCH_ON, PowerState.FAULT)
        s.sim.inject("x", "heartbeat_loss")  # type: ignore[union-attr]
        kinds = lambda: [f.kind for f in ax.faults]  # noqa: E731
        assert s.run_until(lambda: FaultKind.HEARTBEAT_LOST in kinds(), 1.0)
        s.sim.inject("x", "feedback_loss")  # type: ignore[union-attr]
        assert s.run_until(lambda: FaultKind.FEEDBACK_LOST in kinds(), 0.1)
        assert ax.status()["axis_state"] == "FAULT"
        assert _controlwords(rec)[-1] != 0x0F


def test_quick_stop_is_disabled_only_once_the_drive_is_off_and_stays_supervised() -> None:
    with _session() as s:
        ax = s.axis()
        seen: list[tuple[AxisState, PowerState]] = []
        s.runtime.on_cycle = lambda _now: seen.append((ax.state, ax.drive.view.state))
        ax.move(500.0)
        s.run_until(lambda: False, 0.5)
        seq = ax.stop(quick=True)
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 5.0)
        states = [a for a, _ in seen]
        assert AxisState.QUICK_STOP in states and states[-1] is AxisState.DISABLED
        assert PowerState.QUICK_STOP_ACTIVE in [d for _, d in seen]
        # Never DISABLED while the drive may have torque.
        assert all(d not in POWERED for a, d in seen if a is AxisState.DISABLED)
        assert ax.drive.view.state == PowerState.SWITCH_ON_DISABLED and ax.drive.controlword == 0x00
        with pytest.raises(DriveFault, match="not enabled"):
            ax.move(0.0)
        s.sim.inject("x", "feedback_loss")  # type: ignore[union-attr]
        assert s.run_until(lambda: bool(ax.faults), 0.1)
        assert ax.faults[0].kind is FaultKind.FEEDBACK_LOST
        s.sim.inject("x", "clear")  # type: ignore[union-attr]
        assert s.run_until(lambda: not ax.feedback.stale, 0.1)  # its feedback is back
        ax.reset()
        assert s.run_until(lambda: ax.state == AxisState.READY, 5.0), ax.faults
        ax.move(ax.cmd.p - 10.0)
        assert s.run_until(lambda: ax.state == AxisState.READY and ax.moves_done == 1, 5.0)


def test_disable_stops_under_control_first_then_confirms() -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(500.0)
        s.run_until(lambda: False, 0.5)
        seq = ax.disable()
        assert s.run_until(lambda: ax.state == AxisState.STOPPING, 0.1)
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 5.0)
        assert (
            ax.state == AxisState.DISABLED and ax.drive.view.state == PowerState.READY_TO_SWITCH_ON
        )
        assert _max_step_counts(rec) <= VMAX_STEP_COUNTS
        targets = [f["TargetPosition"] for f in rec.decoded("RPDO1")]
        v = np.diff(targets) / 0.002 / COUNTS_PER_MM
        assert np.max(np.abs(np.diff(v))) / 0.002 <= 1000.0 * 1.05 + 2.0 / 0.002**2 / 1000
        ax.enable()
        assert s.run_until(lambda: ax.state == AxisState.READY, 5.0)


# -- commands cannot kill the loop -----------------------------------------------------------


def test_a_command_that_fails_in_the_cycle_is_refused_and_the_loop_goes_on(monkeypatch) -> None:
    with _session() as s:
        ax = s.axis()
        real = feed_mod.Prepared.at
        armed = []  # once the command is queued: what its cycle runs of it fails

        def fails_in_the_cycle(self, *args, **kwargs):
            if armed:
                raise ZeroDivisionError("float division by zero")
            return real(self, *args, **kwargs)

        monkeypatch.setattr(feed_mod.Prepared, "at", fails_in_the_cycle)
        seq = ax.move(10.0)
        armed.append(True)
        s.run_until(lambda: ax.outcome(seq, 0) is not None, 1.0)
        assert ax.outcome(seq, 0) == "refused" and "ZeroDivisionError" in ax.refused_why
        assert ax.state == AxisState.READY and not ax.faults
        armed.clear()
        seq = ax.move(10.0)
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 5.0)


def test_an_error_inside_one_axis_cycle_faults_that_axis_only() -> None:
    cfg = make_multi_config({"name": "x", "node_id": 1}, {"name": "y", "node_id": 2})
    with Session(cfg, clock=SimClock()) as s:
        assert s.run_until(s.ready, 5.0)
        x, y = s.axis("x"), s.axis("y")
        x.move(100.0)
        seq_y = y.move(50.0)
        s.run_until(lambda: False, 0.2)

        class Buggy:  # a trajectory whose evaluation fails: a bug inside x's cycle
            duration = 1.0

            def at(self, _t: float) -> tuple:
                raise RuntimeError("a bug")

        s.runtime.commands.put(lambda: setattr(x, "traj", Buggy()))
        assert s.run_until(lambda: bool(x.faults), 0.1)
        assert x.faults[0].kind is FaultKind.INTERNAL and "a bug" in x.faults[0].message
        assert s.run_until(lambda: y.outcome(seq_y, 0) == "done", 5.0)  # y went on
        assert s.run_until(lambda: not x.powered, 6.0)  # x: the drive's quick stop, then off
        assert x.drive.controlword == 0x00 and not y.faults


# -- the facade ------------------------------------------------------------------------------


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_every_way_out_of_the_machine_switches_the_drives_off(error: BaseException) -> None:
    rec = Recorder()
    cfg = make_multi_config({"name": "x", "node_id": 1}, {"name": "y", "node_id": 2})
    session = Session(cfg, clock=SimClock(), trace=rec, enable=False)
    with pytest.raises(type(error)), session, Machine(session) as m:
        m.start()
        c = LocalClient(session, m)
        c.call("enable")
        m.move_sync({"x": 300.0, "y": -200.0})
        session.run_until(lambda: False, 0.5)
        assert all(a.moving for a in session.runtime.axes.values())
        raise error
    for a in session.runtime.axes.values():
        assert not a.powered and not a.moving
    for node in (1, 2):  # both drives shut down after a controlled stop
        assert controlwords(rec.frames, node)[-1] == 0x06
        assert max_setpoint_step(rec.frames, node)[1] <= VMAX_STEP_COUNTS


def test_an_orderly_exit_stops_the_drives_watching_the_master() -> None:
    # Else a real drive's heartbeat consumer (0x1016) times out once this process is gone,
    # and it faults: the next command would find it in FAULT.
    cfg = make_multi_config({"name": "x", "node_id": 1}, {"name": "y", "node_id": 2})
    session = Session(cfg, clock=SimClock(), enable=False)
    with session, Machine(session) as m:
        m.start()
        c = LocalClient(session, m)
        c.call("enable")
        c.follow(m.move_sync({"x": 10.0, "y": -10.0}))["outcome"]
        assert session.sim is not None
        drives = list(session.sim.drives.values())
        assert all(d.od[(0x1016, 1)].value == 127 << 16 | 300 for d in drives)
    assert all(d.od[(0x1016, 1)].value == 0 for d in drives)
    assert all(not a.powered and a.released for a in session.runtime.axes.values())


def test_with_the_loop_dead_the_drives_are_told_directly() -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(300.0)
        s.run_until(lambda: False, 0.3)
        s.runtime.switch_off_directly()  # what Machine does when no cycle can run any more
        assert _controlwords(rec)[-1] == 0x02  # the drive stops on its own quick-stop ramp
        s.sim.poll(s.clock.now_ns())  # type: ignore[union-attr]
        assert s.sim.drives["x"].state == PowerState.QUICK_STOP_ACTIVE  # type: ignore[union-attr]


def test_a_drive_found_in_fault_is_reset_over_sdo_and_left_off() -> None:
    # Direct mode's `motion reset`: the drive faulted while no controller ran (the fault
    # persists in it), so it must be cleared before anything is configured.
    session = Session(make_multi_config({"name": "x"}), clock=SimClock(), enable=False)
    with session, Machine(session) as m:
        assert session.sim is not None
        session.sim.poll(session.clock.now_ns())  # it boots
        session.sim.drives["x"]._fault(0x8611, "left over")
        m.start()
        ax = session.axis("x")
        assert ax.state is AxisState.DISABLED and ax.feedback.faulted  # seen at identify
        with pytest.raises(DriveFault, match="is in FAULT; run `motion reset`"):
            LocalClient(session, m).call("enable")
        ax.reset(enable=False)
        assert session.run_until(lambda: not ax.busy, 2.0)
        assert ax.state is AxisState.DISABLED and not ax.faults
        assert session.sim.drives["x"].state is PowerState.SWITCH_ON_DISABLED
        LocalClient(session, m).call("enable")  # and now it comes up
        assert ax.state is AxisState.READY
