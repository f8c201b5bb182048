"""No motion without live feedback (issue 23, item 1): after a drive falls silent, nothing is
enabled or moved until its feedback and heartbeat are current again; a reset refused for
that changes nothing, then or later; status says the last figures are stale. Each claim is
read off the frames the controller sent, on simulated time."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest

from controller.axis import AxisState
from controller.errors import CommunicationError, DriveFault
from controller.faults import FaultKind
from tests.test_axis import Recorder, _session
from tests.test_service import Service, workdir
from tests.tracecheck import controlwords, read


def _since(rec: Recorder, start: int) -> Recorder:
    part = Recorder()
    part.frames = rec.frames[start:]
    return part


@pytest.mark.parametrize("fault", ["feedback_loss", "heartbeat_loss"])
def test_a_silent_drive_is_not_reset_enabled_or_moved(fault: str) -> None:
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        motor = s.sim.drives["x"]  # type: ignore[union-attr]
        given_ns, cycles0 = s.clock.now_ns(), s.loop.stats.cycles
        seq = ax.move(300.0)
        s.run_until(lambda: False, 0.5)
        s.sim.inject("x", fault)  # type: ignore[union-attr]
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        assert ax.faults[0].communication
        after_fault = len(rec.frames)
        s.run_until(lambda: False, 1.0)  # the reaction is under way
        for refused in (ax.reset, ax.enable):
            with pytest.raises(CommunicationError, match=r"refused: no (TPDO1|heartbeat)"):
                refused()
        with pytest.raises(DriveFault, match="in fault"):
            ax.move(50.0)
        s.run_until(lambda: False, 8.0)  # long after the reaction: still nothing
        assert ax.state is AxisState.FAULT
        words = controlwords(_since(rec, after_fault).frames)
        assert 0x0F not in words, words
        if fault == "feedback_loss":
            # Stale figures are said to be stale; the switch-off nobody can confirm is
            # 'disable voltage' (off from any state), after the drive's quick stop.
            status = ax.status()
            assert status["stale"] and status["state"] == "UNKNOWN"
            assert status["velocity"] is None and status["feedback_age_ms"] > 8000
            assert words[-1] == 0x00 and 0x02 in words
            assert ax.off_unconfirmed and ax.switched_off
        standing = motor.servo.position
        s.run_until(lambda: False, 1.0)
        assert motor.servo.position == pytest.approx(standing, abs=1.0)  # counts
        # The move's report counts the cycles it ran, not those until the report was taken.
        report = s.report(ax, 300.0, None, cycles0=cycles0, seq=seq, given_ns=given_ns)
        assert 0.5 < report["ran_s"] < 2.0
        assert abs(report["cycles"] * 0.002 - report["ran_s"]) <= 0.006, report


def test_once_the_drive_answers_again_reset_recovers() -> None:
    with _session() as s:
        ax = s.axis()
        s.sim.inject("x", "feedback_loss")  # type: ignore[union-attr]
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        s.sim.inject("x", "clear")  # type: ignore[union-attr]
        assert s.run_until(lambda: not ax.feedback.stale, 0.1)
        seq = ax.reset()
        assert s.run_until(lambda: ax.outcome(seq, ax.fault_count) == "done", 10.0), ax.faults
        assert ax.state is AxisState.READY and not ax.status()["stale"]
        ax.move(5.0)
        assert s.run_until(lambda: ax.moves_done == 1, 5.0)


def test_a_reset_whose_turn_finds_the_drive_silent_is_refused_and_changes_nothing() -> None:
    """Accepted while the drive answered, it waits for the fault's stop to end; by then the
    drive is silent: refused in the cycle, the axis stays in FAULT, nothing is enabled later."""
    rec = Recorder()
    with _session(rec) as s:
        ax = s.axis()
        ax.move(300.0)
        s.run_until(lambda: False, 0.5)
        s.sim.inject("x", "stall")  # type: ignore[union-attr]
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        assert ax.faults[0].kind is FaultKind.FOLLOWING_ERROR and ax.busy  # still stopping
        before = ax.fault_count
        seq = ax.reset()  # accepted: the drive still answers
        start = len(rec.frames)
        s.sim.inject("x", "feedback_loss")  # type: ignore[union-attr]
        assert s.run_until(lambda: ax.outcome(seq, before) is not None, 10.0)
        # The drive's silence is a new fault that ends the reset before it began.
        assert ax.outcome(seq, before) == "fault"
        assert ax.faults[-1].kind is FaultKind.FEEDBACK_LOST
        s.run_until(lambda: False, 3.0)
        assert ax.state is AxisState.FAULT
        assert 0x0F not in controlwords(_since(rec, start).frames)


def test_through_motiond_a_silent_drive_refuses_reset_and_sigterm_says_unconfirmed(
    tmp_path: Path,
) -> None:
    """The adversarial run of the issue, through the service, read off its trace: after
    `feedback_loss` mid-move, `motion reset` exits 4 and changes nothing, status says
    UNKNOWN and stale, and SIGTERM ends with 'disable voltage', said to be unconfirmed."""
    d = workdir()
    trace = tmp_path / "silent.asc"
    svc = Service(d, trace=trace)
    try:
        with svc.client() as c:
            c.call("move", target=500.0)
            _until(lambda: c.call("status")["axes"][0]["moving"])
            c.call("inject", fault="feedback_loss")
            _until(lambda: c.call("status")["axes"][0]["axis_state"] == "FAULT")
        r = svc.motion("reset")
        assert r.returncode == 4 and "refused: no TPDO1" in r.stderr, r.stderr
        axis = json.loads(svc.motion("status", "--json").stdout)["axes"][0]
        assert axis["state"] == "UNKNOWN" and axis["stale"] and axis["velocity"] is None
        code, err = svc.stop()
        assert code == 4 and "not confirmed" in err, err
    finally:
        if svc.proc.poll() is None:
            svc.proc.kill()
        shutil.rmtree(d, ignore_errors=True)
    frames = read(trace)
    feedback = [i for i, m in enumerate(frames) if m.arbitration_id == 0x181]
    words = controlwords(frames[feedback[-1] :])  # sent after the drive fell silent
    assert 0x0F not in words and words[-1] == 0x00, words


def _until(done, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)
