"""End to end on the wall clock: the control loop in its own thread at 1 kHz, as `motion move`
runs it, against the embedded virtual drive, every frame recorded from the bus.

Trajectory time advances one period per cycle, so even where this machine pauses the process
the k-th setpoint of a move is the plan at k periods: the stream is checked frame by frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.axis import AxisState
from controller.clock import MonotonicClock
from controller.config import parse
from controller.session import Session
from controller.trajectory import State, plan_move
from tests.test_axis import Recorder

START_COUNTS = 3_000  # where the motor stands before enabling (3 mm)


def _session(rec: Recorder) -> Session:
    cfg = parse({"bus": {"channel": "test-realtime"},
                 "loop": {"period_ms": 1.0, "realtime": "off"},
                 "axis": [{"name": "x"}],
                 # A paused VM must not trip the drive's SYNC watchdog in a test of the stream.
                 "simulator": {"watchdog_periods": 1000}})  # fmt: skip
    s = Session(cfg, clock=MonotonicClock(), trace=rec)
    s.sim.drives["x"].servo.position = float(START_COUNTS)  # type: ignore[union-attr]
    return s


def _targets_mm(rec: Recorder) -> np.ndarray:
    return np.array([f["TargetPosition"] for f in rec.decoded("RPDO1")], dtype=float) / 1000.0


def test_move_replan_and_stop_in_real_time() -> None:
    rec = Recorder()
    with _session(rec) as s:
        s.start()
        assert s.wait(s.ready, 10.0), s.axis().faults
        ax = s.axis()
        s.wait(lambda: False, 0.1)
        held = _targets_mm(rec)
        assert len(held) > 0 and np.all(held == START_COUNTS / 1000.0)  # enabling never jumps

        first = len(held)
        plan = plan_move(State(START_COUNTS / 1000.0), 40.0, ax.limits)
        ax.move(40.0)
        assert s.wait(lambda: ax.cmd.p > 25.0, 5.0)
        ax.move(10.0)  # reverse while moving at speed
        assert s.wait(lambda: ax.state == AxisState.READY and ax.moves_done >= 1, 10.0)
        ax.move(-30.0)
        assert s.wait(lambda: ax.cmd.v < -50.0, 5.0)
        ax.stop()
        assert s.wait(lambda: ax.state == AxisState.READY, 5.0)
        stopped_at = ax.cmd.p
        s.wait(lambda: False, 0.2)

        targets = _targets_mm(rec)
        dt = s.cfg.loop.period_ns / 1e9
        # Frame by frame, the first move is its plan one period apart (to half a count),
        # up to where it was replanned.
        moved = targets[first:]
        start = int(np.argmax(moved != moved[0]))  # the first to move by a count (~7 ms in)
        replanned = int(np.argmax(moved > 25.0))
        errors = [
            np.max(np.abs(moved[k:replanned] - plan.sample((np.arange(replanned - k) + 1) * dt)[0]))
            for k in range(max(0, start - 20), start + 1)
        ]
        assert min(errors) <= 0.5e-3 + 1e-9
        # Limits hold through the replanning and the stop; no jump anywhere.
        v = np.diff(targets) / dt
        a = np.diff(v) / dt
        assert np.max(np.abs(v)) <= ax.limits.vmax * 1.001 + 1e-3 / dt
        assert np.max(np.abs(a)) <= ax.limits.amax * 1.05 + 2e-3 / dt**2
        assert moved.max() > 25.0 and -30.0 < stopped_at < 10.0
        assert targets[-1] == pytest.approx(stopped_at, abs=1e-3)
        assert ax.position == pytest.approx(stopped_at, abs=0.01)
        assert not ax.faults
