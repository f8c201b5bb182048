"""Homing (CiA 402 mode 6) against the virtual drive's switches and index pulse.

The virtual drive knows where its switches are in its power-up ("physical") frame; after a
homing, the drive reports positions in the homed frame, where the home point reads the
configured offset. So each test can say exactly where home must be.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from controller.axis import AxisState
from controller.clock import SimClock
from controller.config import Config
from controller.direct import LocalClient
from controller.drive.cia402 import PowerState, decode_statusword
from controller.drive.wire import Wire
from controller.errors import DriveFault, InputError
from controller.faults import FaultKind
from controller.machine import Machine
from controller.session import Session
from tests.conftest import make_multi_config
from tests.test_axis import Recorder
from tests.test_service import Service

CPU = 1000.0  # counts per mm
SWITCH = 20_000  # the home switch, physical counts (20 mm above the power-up position)
LIMITS = (-150_000, 150_000)  # the limit switches
INDEX = 4096
HOMING = {"speed_search": 50.0, "speed_zero": 5.0, "acceleration": 500.0, "offset": 7.5,
          "timeout_s": 30.0}  # fmt: skip
SIMULATOR = {"home_switch": SWITCH, "negative_limit": LIMITS[0], "positive_limit": LIMITS[1],
             "index_pulse_counts": INDEX}  # fmt: skip


def _config(*axes: dict, **simulator: int) -> Config:
    tables = [{"name": "xyz"[i], "node_id": i + 1, "soft_limits": [-140.0, 140.0],
               **a, "homing": {**HOMING, **a.get("homing", {})}}
              for i, a in enumerate(axes or ({},))]  # fmt: skip
    return make_multi_config(*tables, simulator={**SIMULATOR, **simulator})


def _home_point(method: int, start: int, switch: int) -> int:
    """Where the method's home is, physically, from ``start``."""
    lo, hi = LIMITS
    return {
        1: math.floor(lo / INDEX) * INDEX + INDEX,  # the first index pulse above the limit
        2: math.ceil(hi / INDEX) * INDEX - INDEX,
        17: lo, 18: hi,
        19: switch, 20: switch, 21: switch, 22: switch,
        33: math.ceil(start / INDEX) * INDEX - INDEX,  # the next pulse below / above
        34: math.floor(start / INDEX) * INDEX + INDEX,
        35: start, 37: start,
    }[method]  # fmt: skip


def _run_homing(s: Session, m: Machine, name: str = "x", method: int | None = None) -> str:
    result = LocalClient(s, m).call("home", axis=name, method=method)
    ((report,),) = [result["axes"]]
    return report["outcome"]


@pytest.mark.parametrize("switch", [SWITCH, -SWITCH], ids=["switch_above", "switch_below"])
@pytest.mark.parametrize("method", [1, 2, 17, 18, 19, 20, 21, 22, 33, 34, 35, 37])
def test_every_method_homes_at_its_switch_or_index_plus_the_offset(method, switch) -> None:
    cfg = _config({"homing": {"method": method}}, home_switch=switch)
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        drive = s.sim.drives["x"]  # type: ignore[union-attr]
        start = round(drive.physical_position)
        assert _run_homing(s, m) == "done", s.axis().faults
        ax = s.axis()
        assert ax.homed and ax.state is AxisState.READY and ax.status()["homed"]
        home = _home_point(method, start, switch)
        # The drive reads the home point as the offset: its frame moved by exactly that.
        assert drive.origin == home - round(HOMING["offset"] * CPU)
        # And the controller takes it from there: moving to the offset ends on the switch.
        c.follow(m.move("x", HOMING["offset"]))["outcome"]
        s.run_until(lambda: False, 0.2)
        assert abs(drive.physical_position - home) <= 1.0


def test_the_return_to_csp_never_jumps_on_the_wire() -> None:
    rec = Recorder()
    cfg = _config({"homing": {"method": 19}})
    with Session(cfg, clock=SimClock(), trace=rec, enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert _run_homing(s, m) == "done"
        c.follow(m.move("x", 30.0))["outcome"]
    wire = Wire([1])
    decoded = [d for d in map(_decode(wire), rec.frames) if d is not None]
    statuswords = [(k, sig["Statusword"], sig["PositionActual"])
                   for k, (name, _, sig) in enumerate(decoded) if name == "TPDO1"]  # fmt: skip
    attained = max(k for k, word, _ in statuswords if word & 0x1000)  # homing attained
    # After the homing: the drive out of operation for the mode change, then enabled again.
    back = next(k for (k, w, _), (_, w0, _) in zip(statuswords[1:], statuswords, strict=False)
                if k > attained and decode_statusword(w) is PowerState.OPERATION_ENABLED
                and decode_statusword(w0) is not PowerState.OPERATION_ENABLED)  # fmt: skip
    actual = next(p for k, _, p in reversed(statuswords) if k < back)
    targets = [sig["TargetPosition"] for name, _, sig in decoded[back:] if name == "RPDO1"]
    assert abs(targets[0] - actual) <= 1  # enabled where it stood, in the homed frame
    steps = [abs(b - a) for a, b in itertools.pairwise(targets)]
    assert max(steps) <= 100.0 * CPU * 0.002 * 1.001  # then within vmax per cycle
    assert targets[-1] == round(30.0 * CPU)


def _decode(wire: Wire):
    def decode(msg):
        try:
            return wire.decode(msg)
        except ValueError:
            return None

    return decode


def test_a_homing_error_and_a_timeout_fault_and_end_disabled() -> None:
    # The home switch beyond the limit switch: the search hits the limit first.
    cfg = _config({"homing": {"method": 19}}, home_switch=LIMITS[1] + 10_000)
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert _run_homing(s, m) == "fault"
        ax = s.axis()
        fault = ax.faults[0]
        assert fault.kind is FaultKind.HOMING and not ax.homed
        assert "homing method 19 failed" in fault.message and "statusword 0x" in fault.message
        assert "bit 13" in fault.message and " mm" in fault.message
        assert s.run_until(lambda: ax.switched_off, 2.0) and not ax.powered
    # No switch within the travel (and no limit switch to stop it): a homing error too.
    cfg = _config({"homing": {"method": 19}}, home_switch=5_000_000, negative_limit=-10**8,
                  positive_limit=10**8, homing_travel_counts=60_000)  # fmt: skip
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert _run_homing(s, m) == "fault"
        drive = s.sim.drives["x"]  # type: ignore[union-attr]
        assert 60_000 < drive.physical_position < 80_000  # it searched its travel, then stopped
        assert s.run_until(lambda: s.axis().switched_off, 2.0)
    # Too slow for its time-out: the drive halts its own motion, then it is switched off.
    cfg = _config({"homing": {"method": 19, "speed_search": 1.0, "timeout_s": 1.0}})
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert _run_homing(s, m) == "fault"
        ax = s.axis()
        assert "not attained within 1 s" in ax.faults[0].message
        assert s.run_until(lambda: ax.switched_off, 2.0)
        assert abs(s.sim.drives["x"].servo.velocity) < 1.0  # type: ignore[union-attr]


def test_a_method_the_drive_lacks_is_refused_before_anything_moves() -> None:
    cfg = _config({"homing": {"method": 3}})
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        drive = s.sim.drives["x"]  # type: ignore[union-attr]
        before = drive.physical_position
        assert _run_homing(s, m) == "refused"
        ax = s.axis()
        assert "homing method 3 is not one the drive of axis x has" in ax.refused_why
        assert "nothing moved" in ax.refused_why and not ax.faults
        assert drive.physical_position == before and drive.od[(0x6060, 0)].value == 8
        assert ax.state is AxisState.READY  # not in fault: the next homing is taken
        assert _run_homing(s, m, method=37) == "done" and ax.homed


def test_require_homing_refuses_moves_and_jogs_until_homed() -> None:
    cfg = _config({"require_homing": True, "homing": {"method": 37}})
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        for attempt in (lambda: m.move("x", 10.0), lambda: m.jog("x", 5.0),
                        lambda: m.move_sync({"x": 10.0})):  # fmt: skip
            with pytest.raises(InputError, match="axis x is not homed"):
                attempt()
        assert _run_homing(s, m) == "done"
        assert c.follow(m.move("x", 10.0))["outcome"] == "done"
        # A drive that reboots has lost its position and its power: no longer homed, and
        # the axis faults at its boot-up (it no longer follows), refused again.
        s.sim.drives["x"]._on_nmt(0x81, s.clock.now_ns())  # type: ignore[union-attr]
        assert s.run_until(lambda: not s.axis().homed, 1.0)
        with pytest.raises(DriveFault, match=r"in fault: drive left .* \(now NOT_READY"):
            m.move("x", 0.0)


def test_axes_home_in_sequence_and_together() -> None:
    cfg = _config({"homing": {"method": 34, "sequence": 1}},
                  {"homing": {"method": 33, "sequence": 0}},
                  {"homing": {"method": 19, "sequence": 1}})  # fmt: skip
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        result = c.call("home")
        assert [r["axis"] for r in result["axes"]] == ["y", "x", "z"]
        assert result["outcome"] == "done" and all(r["outcome"] == "done" for r in result["axes"])
        y, x, z = (c.ops.commands[r["seq"]] for r in result["axes"])
        y_end = s.axis("y").ended(y.seq)
        assert y_end is not None and x.given_ns >= y_end[2]  # y (0) first, then x and z
        assert x.given_ns == z.given_ns  # together
        assert all(s.axis(n).homed for n in "xyz")


def test_homing_through_the_service() -> None:
    text = (Path(__file__).parent.parent / "config.toml").read_text()
    text = text.replace("[simulator]", f"[axis.homing]\nmethod = 19\nspeed_search = 50.0\n"
                        f"speed_zero = 5.0\nacceleration = 500.0\noffset = 2.5\n\n[simulator]\n"
                        f"home_switch = {SWITCH}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        svc = Service(Path(tmp), text)
        try:
            r = svc.motion("home", "--json")
            assert r.returncode == 0, r.stderr
            result = json.loads(r.stdout)
            assert result["outcome"] == "done" and result["axes"][0]["homed"] is True
            status = json.loads(svc.motion("status", "--json").stdout)
            assert status["axes"][0]["homed"] is True
            assert status["axes"][0]["axis_state"] == "READY"  # the service keeps it enabled
            r = svc.motion("home", "--method", "99")
            assert r.returncode == 2 and "homing method" in r.stderr
            with svc.client() as c:
                assert c.call("home", method=37)["outcome"] == "done"
        finally:
            svc.stop()


def test_a_limit_switch_outside_homing_faults_the_drive() -> None:
    cfg = _config({"soft_limits": [-200.0, 200.0]})  # beyond the limit switches (150 mm)
    with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert c.follow(m.move("x", 180.0))["outcome"] == "fault"
        ax = s.axis()
        assert any("EMCY 0xFF01" in f.message for f in ax.faults)
        assert ax.drive.view.statusword & 0x0800  # type: ignore[attr-defined]  # bit 11
        assert ax.position is not None and 150.0 <= ax.position < 180.0
        # Standing on it, the way off stays open: reset, enable, move back.
        ax.reset()
        assert s.run_until(lambda: ax.state is AxisState.READY, 5.0), ax.faults
        assert c.follow(m.move("x", 0.0))["outcome"] == "done"


def _direct(tmp_path: Path, homing: str, simulator: str):
    """`motion ...` in direct mode (its own process) with the default config, this homing and
    these simulator keys, its state in ``tmp_path``."""
    config = tmp_path / "config.toml"
    config.write_text(
        (Path(__file__).parent.parent / "config.toml").read_text()
        .replace('channel = "motion0"', f'channel = "home-{tmp_path.name}"')
        .replace("[simulator]", f"[axis.homing]\n{homing}\n\n[simulator]\n{simulator}")
    )  # fmt: skip
    env = {**os.environ, "MOTION_STATE_DIR": str(tmp_path)}

    def motion(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "controller.cli.main", "--config",
                               str(config), *args], capture_output=True, text=True,
                              timeout=60, env=env)  # fmt: skip

    return motion


def test_motion_home_in_direct_mode_exits_3_on_a_homing_error(tmp_path: Path) -> None:
    motion = _direct(tmp_path, "method = 21\nspeed_search = 400.0\nacceleration = 4000.0",
                     "home_switch = -2000000\nnegative_limit = -150000")  # fmt: skip
    r = motion("home")
    assert r.returncode == 3, r.stderr
    assert "homing method 21 failed" in r.stderr and "limit switch" not in r.stdout
    assert "x: homing by method 21 fault" in r.stdout


def test_the_embedded_drive_keeps_its_homed_frame_between_direct_commands(tmp_path: Path) -> None:
    # A real drive keeps its homed position while powered; the embedded one, between the
    # commands of direct mode, keeps it in its state file beside where the motor stands.
    motion = _direct(tmp_path, "method = 19\nspeed_search = 50.0\nspeed_zero = 5.0\n"
                     "acceleration = 500.0\noffset = 3.0", f"home_switch = {SWITCH}")  # fmt: skip
    assert motion("home").returncode == 0
    r = motion("move", "3.0", "--json")  # the offset: home, in the homed frame
    assert r.returncode == 0, r.stderr
    (state,) = tmp_path.glob("virtual-drives-*.json")
    saved = json.loads(state.read_text())
    assert abs(saved["1"] + saved["origins"]["1"] - SWITCH) <= 1  # on the switch, physically
