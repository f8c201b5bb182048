"""The fault table (docs/safety.md "Reliability"): one test per row, each with its reaction
and its detection time measured cycle by cycle on simulated time, and the recovery after it."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import can
import pytest

from controller.axis import AxisState
from controller.clock import SimClock
from controller.drive.cia402 import PowerState
from controller.errors import DriveFault
from controller.session import Session
from tests.conftest import make_config

PERIOD_NS = 2_000_000
HEARTBEAT_NS = 100_000_000


@dataclass
class Cycle:
    t_ns: int
    state: AxisState
    faults: int
    setpoint: tuple[int, int] | None  # the RPDO1 computed this cycle (sent at the next)
    cmd_v: float
    cmd_a: float
    following_error_counts: int
    last_tpdo1_ns: int | None
    last_heartbeat_ns: int | None
    send_errors: int
    power: PowerState  # the drive's, by its statusword
    controlword: int


class Run:
    """A session on simulated time that records every cycle."""

    def __init__(self, **axis: object) -> None:
        self.s = Session(make_config(**axis), clock=SimClock())
        assert self.s.run_until(self.s.ready, 5.0)
        self.ax = self.s.axis()
        self.cycles: list[Cycle] = []
        self.s.runtime.on_cycle = self._record

    def _record(self, now_ns: int) -> None:
        a, v = self.ax, self.ax.drive.view
        self.cycles.append(Cycle(now_ns, a.state, a.fault_count, a.setpoint, a.cmd.v, a.cmd.a,
                                 v.following_error_counts, v.last_feedback_ns,
                                 v.last_heartbeat_ns, self.s.runtime.send_errors, v.state,
                                 a.drive.controlword))  # fmt: skip

    def run(self, seconds: float) -> None:
        self.s.run_until(lambda: False, seconds)

    def until_fault(self, timeout_s: float = 2.0) -> Cycle:
        assert self.s.run_until(lambda: bool(self.ax.faults), timeout_s), "no fault detected"
        return next(c for c in self.cycles if c.faults > 0)

    def after(self, t_ns: int) -> list[Cycle]:
        return [c for c in self.cycles if c.t_ns > t_ns]

    def recover(self) -> None:
        """`motion reset` (and enable) brings it back without restarting anything."""
        with pytest.raises(DriveFault):
            self.ax.move(0.0)  # nothing moves until the fault is cleared
        self.s.sim.inject("x", "clear")  # type: ignore[union-attr]
        self.run(0.3)
        self.ax.reset()
        assert self.s.run_until(lambda: self.ax.state == AxisState.READY, 5.0), self.ax.faults
        self.ax.move(self.ax.cmd.p + 1.0)
        done = self.ax.moves_done
        assert self.s.run_until(lambda: self.ax.moves_done > done, 5.0)

    def close(self) -> None:
        self.s.close()


@pytest.fixture
def run():
    r = Run()
    r.ax.move(500.0)  # 5 s at 100 mm/s: the faults come in the middle of it
    r.run(0.5)
    yield r
    r.close()


def _no_motion_setpoints(run: Run, cycles: list[Cycle]) -> None:
    """After a communication fault the controller commands no motion: the velocity
    feed-forward is zero and the position setpoint holds, then follows the drive as it
    stops on its own quick-stop ramp (never further along the move)."""
    assert cycles, "no cycles after the fault"
    for c in cycles:
        assert c.setpoint is not None and c.setpoint[1] == 0, c
    targets = [c.setpoint[0] for c in cycles if c.setpoint is not None]
    v_counts = run.ax.limits.vmax * run.ax.cfg.counts_per_unit
    ramp_counts = v_counts**2 / (2 * run.s.cfg.simulator.quick_stop_decel)
    assert max(targets) - min(targets) <= 1.1 * ramp_counts


def test_heartbeat_stops(run: Run) -> None:
    run.s.sim.inject("x", "heartbeat_loss")  # type: ignore[union-attr]
    c = run.until_fault()
    assert (
        run.ax.faults[0].code == "heartbeat_lost" and "heartbeat lost" in run.ax.faults[0].message
    )
    assert c.last_heartbeat_ns is not None
    assert c.t_ns - c.last_heartbeat_ns <= 3 * HEARTBEAT_NS  # 3 heartbeat periods
    run.run(0.5)
    after = run.after(c.t_ns)
    _no_motion_setpoints(run, after)
    # The drive stops on its own ramp (it may not hear us); once it stands, it is switched
    # off ("disable voltage" from quick stop) and stays supervised.
    assert any(k.power == PowerState.QUICK_STOP_ACTIVE for k in after)
    assert after[-1].power == PowerState.SWITCH_ON_DISABLED and after[-1].controlword == 0x00
    assert run.ax.state == AxisState.FAULT and not run.ax.powered
    run.recover()


def test_feedback_stops(run: Run) -> None:
    run.s.sim.inject("x", "feedback_loss")  # type: ignore[union-attr]
    c = run.until_fault()
    assert run.ax.faults[0].code == "feedback_lost"
    assert c.last_tpdo1_ns is not None
    assert c.t_ns - c.last_tpdo1_ns <= 3 * PERIOD_NS  # 3 cycles
    run.run(0.5)
    _no_motion_setpoints(run, run.after(c.t_ns))
    run.recover()


def test_following_error_over_the_limit(run: Run) -> None:
    limit_counts = run.ax.cfg.following_error * run.ax.cfg.counts_per_unit
    run.s.sim.inject("x", "stall")  # type: ignore[union-attr]
    c = run.until_fault()
    over = next(k for k in run.cycles if abs(k.following_error_counts) > limit_counts)
    assert c.t_ns - over.t_ns <= PERIOD_NS  # within 1 cycle after the limit
    fault = run.ax.faults[0]
    assert fault.code == "following_error"
    size = float(fault.message.split("following error ")[1].split()[0])
    assert size > run.ax.cfg.following_error  # names the error size
    # A controlled stop: the commanded speed falls to zero under the deceleration limit.
    run.run(1.0)
    after = run.after(c.t_ns)
    speeds = [abs(k.cmd_v) for k in after]
    assert speeds[-1] == 0.0
    assert all(b <= a + 1e-9 for a, b in itertools.pairwise(speeds))
    assert max(abs(k.cmd_a) for k in after) <= run.ax.limits.decel * (1 + 1e-9)
    run.recover()


def test_drive_emcy_and_fault_state(run: Run) -> None:
    run.s.sim.inject("x", "emcy")  # type: ignore[union-attr]
    injected_ns = run.s.clock.now_ns()
    c = run.until_fault()
    assert c.t_ns - injected_ns <= PERIOD_NS  # 1 cycle
    fault = run.ax.faults[0]
    assert fault.code == "emcy" and "0x4310" in fault.message
    assert "over-temperature" in fault.message
    run.recover()


def test_can_send_fails(run: Run) -> None:
    # A receiver whose queue is full and never read: python-can's virtual bus then fails
    # every send (as a real controller's full transmit buffer would).
    stuck = can.Bus(interface="virtual", channel=run.s.cfg.bus.channel, rx_queue_size=1)
    try:
        first = len(run.cycles)
        c = run.until_fault()
        failing = next(k for k in run.cycles[first:] if k.send_errors > 0)
        assert run.ax.faults[0].code == "bus" and run.ax.faults[0].communication
        assert c.t_ns - failing.t_ns <= 3 * PERIOD_NS  # bounded retry, then fault: 3 cycles
        run.run(0.2)
        ts = [k.t_ns for k in run.cycles[first:]]
        assert {b - a for a, b in itertools.pairwise(ts)} == {PERIOD_NS}  # period kept
    finally:
        stuck.shutdown()
    run.recover()


def test_controller_killed_mid_move_the_drive_watchdog_stops_it(run: Run) -> None:
    drive = run.s.sim.drives["x"]  # type: ignore[union-attr]
    assert abs(drive.servo.velocity) > 50_000  # counts/s: moving at speed
    clock = run.s.clock
    assert isinstance(clock, SimClock)
    watchdog_s = run.s.cfg.simulator.watchdog_periods * PERIOD_NS / 1e9
    clock.advance(watchdog_s + 0.01)  # nobody cycles: no SYNC, no setpoint
    assert drive.state == PowerState.FAULT and drive.fault_code == 0x8250
    clock.advance(0.2)  # the drive's own quick-stop ramp
    assert drive.servo.velocity == pytest.approx(0.0, abs=1.0)
    # The controller comes back: it reports the drive's fault and recovers on reset.
    run.run(0.1)
    assert run.ax.faults and "0x8250" in run.ax.faults[0].message
    run.recover()
