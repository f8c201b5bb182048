"""End to end on simulated time: controller against the virtual drive over `virtual` frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controller.axis import AxisState
from controller.clock import SimClock
from controller.drive.cia402 import PowerState
from controller.drive.wire import Wire
from controller.errors import DriveFault, InputError
from controller.session import Session
from controller.trajectory import State, plan_move
from tests.conftest import make_config


class Recorder:
    """A can.Listener that keeps every frame the controller sent or received."""

    def __init__(self) -> None:
        self.frames: list = []

    def on_message_received(self, msg) -> None:
        self.frames.append(msg)

    def decoded(self, name: str) -> list[dict]:
        wire = Wire([1])
        out = []
        for m in self.frames:
            d = wire.decode(m)
            if d is not None and d[0] == name:
                out.append(d[2])
        return out


def _session(recorder=None, **axis) -> Session:
    s = Session(make_config(**axis), clock=SimClock(), trace=recorder)
    assert s.run_until(s.ready, 5.0), s.axis().faults
    return s


def _settle(s: Session, seconds: float = 0.2) -> None:
    s.run_until(lambda: False, seconds)


def test_move_streams_the_trajectory_and_keeps_the_limits() -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        expected = plan_move(State(0.0), 100.0, ax.limits)
        first = len(rec.decoded("RPDO1"))
        ax.move(100.0)
        assert s.run_until(lambda: ax.moves_done == 1, 30.0)
        _settle(s)
        targets = np.array([f["TargetPosition"] for f in rec.decoded("RPDO1")[first:]]) / 1000.0
        dt = s.cfg.loop.period_ms / 1000.0
        v = np.diff(targets) / dt
        a = np.diff(v) / dt
        assert targets[-1] == pytest.approx(100.0, abs=1e-3)
        assert np.max(np.abs(v)) <= ax.limits.vmax * 1.001 + 1e-3 / dt
        assert np.max(np.abs(a)) <= ax.limits.amax * 1.05 + 2e-3 / dt**2
        # Frame by frame the setpoints are the planned profile, one period apart (to 1 count).
        # (The first setpoints round to 0 counts, so align on the best start cycle.)
        first_moving = int(np.argmax(targets > 0.0))
        errors = []
        for start in range(max(0, first_moving - 20), first_moving + 1):
            ts = (np.arange(len(targets) - start) + 1) * dt
            errors.append(np.max(np.abs(targets[start:] - expected.sample(ts)[0])))
        assert min(errors) <= 0.5e-3 + 1e-9
        assert ax.position == pytest.approx(100.0, abs=0.01)
        assert ax.max_following_error < ax.cfg.following_error
        assert not ax.faults and s.loop.stats.missed == 0


def test_enabling_never_jumps() -> None:
    rec = Recorder()
    cfg = make_config()
    with Session(cfg, clock=SimClock(), trace=rec) as s:
        drive = s.sim.drives["x"]
        drive.servo.position = 12_345.0  # the motor is somewhere, not at zero
        assert s.run_until(s.ready, 5.0)
        _settle(s, 0.1)
        targets = [f["TargetPosition"] for f in rec.decoded("RPDO1")]
        assert targets and all(t == 12_345 for t in targets)
        assert s.axis().position == pytest.approx(12.345)


def test_replanning_mid_move_is_continuous() -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(100.0)
        s.run_until(lambda: False, 0.4)
        ax.move(20.0)  # reverse while moving fast
        assert s.run_until(lambda: ax.moves_done >= 1 and ax.state == AxisState.READY, 30.0)
        targets = np.array([f["TargetPosition"] for f in rec.decoded("RPDO1")]) / 1000.0
        dt = s.cfg.loop.period_ms / 1000.0
        a = np.diff(targets, 2) / dt**2
        assert np.max(np.abs(a)) <= ax.limits.amax * 1.05 + 2e-3 / dt**2
        assert targets.max() > 20.5 and targets[-1] == pytest.approx(20.0, abs=1e-3)


def test_stop_and_quick_stop() -> None:
    with _session() as s:
        ax = s.axis()
        ax.move(500.0)
        s.run_until(lambda: False, 0.5)
        ax.stop()
        assert s.run_until(lambda: ax.state == AxisState.READY, 5.0)
        stopped_at = ax.cmd.p
        assert 10.0 < stopped_at < 500.0 and ax.cmd.v == 0.0
        ax.move(0.0)
        s.run_until(lambda: False, 0.3)
        ax.stop(quick=True)
        assert s.run_until(lambda: ax.drive.view.state == PowerState.QUICK_STOP_ACTIVE, 1.0)
        _settle(s, 0.5)
        assert abs(s.sim.drives["x"].servo.velocity) < 1.0


def test_jog_stops_at_the_soft_limit() -> None:
    with _session(soft_limits=[-5.0, 5.0]) as s:
        ax = s.axis()
        ax.jog(50.0)
        assert s.run_until(lambda: ax.state == AxisState.READY and ax.moves_done == 1, 10.0)
        assert ax.cmd.p == pytest.approx(5.0)
        with pytest.raises(InputError, match="soft limits"):
            ax.move(6.0)
        with pytest.raises(InputError, match="exceeds vmax"):
            ax.jog(1e6)


@pytest.mark.parametrize(
    ("fault", "code", "within_s"),
    [
        ("heartbeat_loss", "heartbeat_lost", 0.3 + 0.1),  # 3 heartbeat periods (+ one beat)
        ("feedback_loss", "feedback_lost", 3 * 0.002 + 0.002),  # 3 cycles
        ("emcy", "emcy", 0.002 * 2),
        ("stall", "following_error", 0.2),
    ],
)
def test_every_supervision_path_trips_reports_and_recovers(fault, code, within_s) -> None:
    with _session() as s:
        ax = s.axis()
        ax.move(300.0)
        s.run_until(lambda: False, 0.3)
        t0 = s.clock.now_ns()
        s.sim.inject("x", fault)
        assert s.run_until(lambda: bool(ax.faults), 2.0)
        elapsed = (s.clock.now_ns() - t0) / 1e9
        assert ax.faults[0].code == code
        assert elapsed <= within_s, elapsed
        if fault == "emcy":
            assert "0x4310" in ax.faults[0].message and "over-temperature" in ax.faults[0].message
        if fault == "stall":
            assert "following error" in ax.faults[0].message
        with pytest.raises(DriveFault):
            ax.move(0.0)  # nothing moves until the fault is cleared
        s.sim.inject("x", "clear")
        _settle(s, 0.5)
        ax.reset()
        assert s.run_until(lambda: ax.state == AxisState.READY and not ax.faults, 5.0), ax.faults
        ax.move(ax.cmd.p + 1.0)
        assert s.run_until(lambda: ax.state == AxisState.READY and ax.moves_done >= 1, 5.0)


def test_garbage_frames_are_counted_not_fatal() -> None:
    import can

    with _session() as s:
        ax = s.axis()
        ax.move(50.0)
        rng = np.random.default_rng(1)
        for _ in range(300):
            s.sim_bus.send(can.Message(arbitration_id=int(rng.choice([0x181, 0x281, 0x701, 0x123])),
                                       data=bytes(rng.integers(0, 256, rng.integers(0, 9))),
                                       is_extended_id=False))  # fmt: skip
            s.run_until(lambda: False, 0.002)
        assert s.runtime.malformed_frames > 0
        assert s.run_until(lambda: ax.moves_done == 1 or bool(ax.faults), 10.0)


def test_tpdo2_every_is_written_to_the_drive() -> None:
    """loop.tpdo2_every reaches the drive as TPDO2's transmission type (0x1801:02, every N
    SYNCs), not only the embedded simulator's constructor."""
    rec = Recorder()
    cfg = make_config()
    cfg = type(cfg)(cfg.bus, type(cfg.loop)(cfg.loop.period_ms, "off", 4), cfg.service,
                    cfg.axes, cfg.simulator, cfg.source)  # fmt: skip
    with Session(cfg, clock=SimClock(), trace=rec) as s:
        assert s.run_until(s.ready, 5.0)
        writes = [f for f in rec.decoded("SDO_Request") if f["SDO_Command"] == 0x2F
                  and (f["SDO_Index"], f["SDO_Subindex"]) == (0x1801, 2)]  # fmt: skip
        assert [f["SDO_Data"] for f in writes] == [4]  # the transmission type, once
        assert s.sim.drives["x"].od[(0x1801, 2)].value == 4  # type: ignore[union-attr]
        first = len(rec.frames)
        s.run_until(lambda: False, 0.2)
        names = [rec_name for rec_name in _names(rec.frames[first:])]
        assert names.count("TPDO1") == pytest.approx(4 * names.count("TPDO2"), abs=4)


def _names(frames) -> list[str]:
    wire = Wire([1])
    return [d[0] for d in (wire.decode(m) for m in frames) if d is not None]


def test_receive_errors_are_counted_and_shown() -> None:
    import can

    with _session() as s:
        recv = s.bus.recv
        failures = iter([True, True, False])

        def flaky(timeout=None):
            if next(failures, False):
                raise can.CanOperationError("receive failed (test)")
            return recv(timeout)

        s.bus.recv = flaky  # type: ignore[method-assign]
        s.run_until(lambda: False, 0.02)
        status = s.status()
        assert status["loop"]["receive_errors"] == 2 == status["bus"]["receive_errors"]
        assert not s.axis().faults  # two lost reads are not a lost drive


def test_interpolated_position_mode_on_a_drive_without_csp() -> None:
    """The embedded drive offering IP only (0x6502): the controller picks IP by itself,
    targets 0x60C1:01, enables the interpolation (controlword bit 4, statusword bit 12) and
    the move arrives."""
    rec = Recorder()
    cfg = make_config()
    cfg = dataclasses.replace(cfg, simulator=dataclasses.replace(cfg.simulator,
                                                                 drive_modes=("ip",)))  # fmt: skip
    with Session(cfg, clock=SimClock(), trace=rec) as s:
        assert s.run_until(s.ready, 5.0), s.axis().faults
        ax = s.axis()
        drive = s.sim.drives["x"]  # type: ignore[union-attr]
        assert drive.od[(0x6060, 0)].value == 7 and ax.drive.feedback.ip  # type: ignore[attr-defined]
        seq = ax.move(25.0)
        assert s.run_until(lambda: ax.outcome(seq, 0) == "done", 10.0), ax.faults
        assert drive.position_counts == pytest.approx(25_000, abs=2)
        assert 0x1F in [f["Controlword"] for f in rec.decoded("RPDO2")]
        assert s.report(ax, 25.0, None, seq=seq)["reached"]


def test_a_drive_that_takes_no_setpoint_faults_on_our_following_error() -> None:
    """`motion inject freeze`: the drive follows nothing and says nothing of it (0x60F4 stays
    0); our own following error (setpoint - position actual) faults the axis."""
    with _session() as s:
        ax = s.axis()
        s.sim.inject("x", "freeze")  # type: ignore[union-attr]
        seq = ax.move(50.0)
        assert s.run_until(lambda: ax.outcome(seq, 0) is not None, 5.0)
        assert ax.outcome(seq, 0) == "fault"
        assert "setpoint - position actual" in ax.faults[0].message
        assert abs(s.sim.drives["x"].position_counts) < 2  # type: ignore[union-attr]
