"""The ODrive profile (CAN Simple) against its virtual ODrive, and every frame either of them
sends held against ODrive's own published DBC (tests/data/odrive-cansimple.dbc, see
SOURCES.md): what a real ODrive would read, and what it would send.

Where the published DBC and the firmware differ, the firmware is followed: the DBC has no
Estop (0x002), and gives Get_Motor_Error 32 bits where the firmware sends 64.
"""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from controller.axis import AxisState
from controller.clock import SimClock
from controller.config import ConfigError
from controller.direct import LocalClient
from controller.drive import odrive_wire as w
from controller.machine import Machine
from controller.session import Session
from tests.conftest import make_multi_config
from tests.test_axis import Recorder

DATA = Path(__file__).parent / "data"
THEIRS = cantools.database.load_file(str(DATA / "odrive-cansimple.dbc"), strict=False)
NODE = 3
TURNS_PER_MM = 0.1
ODRIVE = {"name": "y", "profile": "odrive", "counts_per_unit": TURNS_PER_MM, "vmax": 50.0,
          "amax": 500.0, "jmax": 5000.0, "soft_limits": [-200.0, 200.0],
          "odrive": {"node_id": NODE}}  # fmt: skip
CIA402 = {"name": "x", "cia402": {"node_id": 1}}


def _session(*axes: dict, rec: Recorder | None = None, **sections: dict) -> Session:
    return Session(make_multi_config(*axes, **sections), clock=SimClock(), trace=rec,
                   enable=False)  # fmt: skip


def _theirs(msg: can.Message) -> tuple[str, dict] | None:
    """The frame as ODrive's DBC reads it (its nodes 0..7), or None where it has no such
    message."""
    try:
        m = THEIRS.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        return None
    return m.name.split("_", 1)[1], m.decode(bytes(msg.data), decode_choices=False)


def test_every_frame_both_ways_reads_as_odrives_published_dbc_says() -> None:
    rec = Recorder()
    with _session(ODRIVE, rec=rec) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert c.move(42.5).ok
        c.call("disable")
    ours = [f for f in rec.frames if w.node_of(f.arbitration_id) == NODE]
    assert ours and not [f for f in rec.frames if f.arbitration_id == 0x080]  # no SYNC
    names: dict[str, list[dict]] = {}
    for f in ours:
        decoded = _theirs(f)
        assert decoded is not None, f"0x{f.arbitration_id:03X} is not in ODrive's DBC"
        names.setdefault(decoded[0], []).append(decoded[1])
    assert {"Heartbeat", "Get_Encoder_Estimates", "Set_Input_Pos", "Set_Axis_State",
            "Set_Limits", "Set_Controller_Mode"} <= set(names)  # fmt: skip
    # What we sent, as the drive reads it: the setpoints in turns, ending on the target.
    positions = [d["Input_Pos"] for d in names["Set_Input_Pos"]]
    assert positions[-1] == pytest.approx(42.5 * TURNS_PER_MM, abs=1e-6)
    steps = np.abs(np.diff(positions))
    assert steps.max() <= 50.0 * TURNS_PER_MM * 0.002 * 1.001  # vmax per cycle
    assert max(abs(d["Vel_FF"]) for d in names["Set_Input_Pos"]) == pytest.approx(
        50.0 * TURNS_PER_MM, abs=2e-3)  # fmt: skip
    assert [d["Axis_Requested_State"] for d in names["Set_Axis_State"]] == [8, 1]
    assert names["Set_Controller_Mode"][0] == {"Control_Mode": 3, "Input_Mode": 1}
    assert names["Set_Limits"][0]["Velocity_Limit"] == pytest.approx(1.5 * 50 * TURNS_PER_MM)
    # What the virtual ODrive sent, as the controller's counterpart reads it.
    states = {d["Axis_State"] for d in names["Heartbeat"]}
    assert states == {1, 8} and all(d["Axis_Error"] == 0 for d in names["Heartbeat"])
    last = names["Get_Encoder_Estimates"][-1]
    assert last["Pos_Estimate"] == pytest.approx(4.25, abs=1e-4)
    assert "Axis0_Estop" not in {m.name for m in THEIRS.messages}  # (ours has it: 0x002)


def test_the_encoder_estimate_at_its_own_rate_is_enough_and_its_loss_is_found() -> None:
    with _session(ODRIVE) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        ax = s.axis("y")
        assert ax.supervisor.feedback_cycles == 15  # 3 periods of 10 ms at 2 ms
        s.run_until(lambda: False, 0.5)  # 10 ms between estimates: no fault
        assert not ax.faults and ax.state is AxisState.READY
        s.sim.inject("y", "feedback_loss")  # type: ignore[union-attr]
        t0 = s.clock.now_ns()
        assert s.run_until(lambda: bool(ax.faults), 1.0)
        assert ax.faults[0].kind.value == "feedback_lost"
        assert 0.02 <= (s.clock.now_ns() - t0) / 1e9 <= 0.05
        assert "encoder estimate" in ax.faults[0].message and ax.status()["stale"]


def test_a_drive_error_stops_the_axis_and_reset_clears_it() -> None:
    with _session(ODRIVE) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        given = c.call("move", axis="y", target=150.0)
        ax = s.axis("y")
        assert s.run_until(lambda: ax.cmd.p > 20.0, 5.0)
        s.sim.inject("y", "emcy")  # type: ignore[union-attr]
        done = c.wait(given, timeout_s=10.0)
        assert done["outcome"] == "fault"
        assert "ODrive axis error 0x00000040: MOTOR_FAILED" in done["fault"]["message"]
        status = c.status().axis("y")
        assert status.axis_state == "FAULT" and status.state == "IDLE"
        s.sim.inject("y", "clear")  # type: ignore[union-attr]
        c.call("reset")
        assert c.status().axis("y").axis_state == "READY"
        assert c.move(0.0).ok


def test_the_drives_watchdog_ends_closed_loop_when_the_controller_goes_quiet() -> None:
    with _session(ODRIVE) as s, Machine(s) as m:
        m.start()
        LocalClient(s, m).call("enable")
        drive = s.sim.drives["y"]  # type: ignore[union-attr]
        assert drive.state == w.CLOSED_LOOP
        quiet = s.clock.now_ns() + 600_000_000  # the controller gone: nothing for 600 ms
        drive.tick(quiet)
        assert drive.state == w.IDLE and drive.error & w.WATCHDOG_TIMER_EXPIRED


def test_homing_sets_where_it_stands_and_other_methods_are_refused() -> None:
    axis = {**ODRIVE, "homing": {"method": 37, "offset": 5.0}}
    with _session(axis) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        assert c.move(30.0).ok
        (report,) = c.call("home", axis="y")["axes"]
        assert report["outcome"] == "done" and report["homed"]
        assert s.axis("y").position == pytest.approx(5.0, abs=1e-3)
        assert s.sim.drives["y"].position_counts == round(0.5 * 8192)  # type: ignore[union-attr]
        (refused,) = c.call("home", axis="y", method=19)["axes"]
        assert refused["outcome"] == "refused" and "it lists 37" in refused["refused_why"]
        assert c.move(10.0).ok  # from the homed frame


def test_a_mixed_bus_moves_cia402_and_odrive_axes_on_one_straight_line() -> None:
    rec = Recorder()
    with _session(CIA402, ODRIVE, rec=rec) as s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        done = c.move({"x": 10.0, "y": 20.0})
        assert done.ok and done.raw["report"]["sync"] == "phase"
    x = [
        (f.timestamp, int.from_bytes(f.data[:4], "little", signed=True) / 1000.0)
        for f in rec.frames
        if f.arbitration_id == 0x201
    ]
    y = [
        (f.timestamp, w.codec("Set_Input_Pos").unpack(f.data)[0] / TURNS_PER_MM)
        for f in rec.frames
        if f.arbitration_id == w.frame_id(NODE, 12)
    ]
    xs = {round(t, 6): p for t, p in x}
    pairs = [(xs[round(t, 6)], p) for t, p in y if round(t, 6) in xs]
    assert len(pairs) > 100
    for px, py in pairs:  # one line: y = 2 x, cycle by cycle
        assert py == pytest.approx(2.0 * px, abs=2e-3)
    moving_x = [t for t, p in x if 0.0 < p < 10.0]
    moving_y = [t for t, p in y if 0.0 < p < 20.0 - 1e-6]
    assert moving_x[0] == pytest.approx(moving_y[0]) and moving_x[-1] == pytest.approx(
        moving_y[-1]
    )  # fmt: skip  (start and arrive in the same cycles)


@pytest.mark.parametrize(
    ("odrive", "extra", "message"),
    [
        ({"node_id": 4}, {}, "both use CAN id 0x08"),  # ODrive 4 is 0x080..0x09F: SYNC
        ({"node_id": 64}, {}, "axis[y].odrive.node_id must be in 0..63"),
        ({"node_id": 3}, {"vmax": 400.0}, "more than Set_Input_Pos's velocity feed-forward"),
        ({"node_id": 3}, {"soft_limits": [-1e8, 1e8]}, "float32 position resolves only"),
        ({"node_id": 3, "watchdog_ms": 5}, {}, "less than three loop periods"),
        ({"node_id": 3, "velocity_limit": 1.0}, {}, "below vmax"),
        ({"node_id": 3, "turbo": 1}, {}, "unknown key axis[y].odrive.turbo"),
    ],
)
def test_what_can_bus_cannot_carry_is_refused_before_anything_runs(odrive, extra, message):
    pattern = message.replace("[", r"\[").replace("]", r"\]")
    with (
        pytest.raises(ConfigError, match=pattern),
        _session(CIA402, {**ODRIVE, **extra, "odrive": odrive}),
    ):
        pass


def test_a_trace_of_an_odrive_run_is_decoded_and_checked(tmp_path: Path) -> None:
    from controller.trace.analysis import analyse

    trace = tmp_path / "odrive.asc"
    logger = can.Logger(str(trace))
    cfg = make_multi_config(ODRIVE)
    try:
        with Session(cfg, clock=SimClock(), trace=logger, enable=False) as s, Machine(s) as m:
            m.start()
            c = LocalClient(s, m)
            c.call("enable")
            assert c.move(42.5).ok
            c.call("move", axis="y", target=-40.0)
            assert s.run_until(lambda: s.axis("y").cmd.p < 30.0, 5.0)
            s.sim.inject("y", "emcy")  # type: ignore[union-attr]
            assert s.run_until(lambda: s.axis("y").state is AxisState.FAULT, 5.0)
    finally:
        logger.stop()
    report = analyse(trace, cfg)
    (y,) = report.summary["axes"]
    assert y["setpoints"] > 500 and y["feedback"] > 50
    stream = y["setpoint_stream"]
    assert stream["velocity"]["max"] == pytest.approx(50.0, rel=1e-3)
    kinds = {v["kind"] for v in report.summary["violations"]}
    assert kinds == {"emcy"}, report.summary["violations"]  # the drive's error, nothing else
    assert any("MOTOR_FAILED" in v["message"] for v in report.summary["violations"])
    assert [st["state"] for st in y["states"]][:2] == ["IDLE", "CLOSED_LOOP_CONTROL"]


def test_scan_lists_odrives_by_their_heartbeat_beside_canopen_nodes() -> None:
    from controller.cli.scan import _scan_direct

    nodes = _scan_direct(make_multi_config(CIA402, ODRIVE))
    kinds = [(n.profile, n.node_id) for n in nodes]
    assert ("cia402", 1) in kinds and ("odrive", NODE) in kinds and len(kinds) == 2
    odrive = next(n for n in nodes if n.profile == "odrive")
    assert odrive.axis_state == "IDLE" and odrive.axis_error == "none"


def test_motion_move_and_trace_on_an_odrive_axis_of_the_embedded_simulator(tmp_path):
    import json
    import os
    import subprocess
    import sys

    config = tmp_path / "config.toml"
    config.write_text(f"""
[bus]
channel = "odrive-cli-{tmp_path.name}"
[service]
socket = "{tmp_path / "none.sock"}"
[[axis]]
name = "y"
profile = "odrive"
counts_per_unit = 0.1   # turns per mm
vmax = 50.0
amax = 500.0
jmax = 5000.0
soft_limits = [-200.0, 200.0]
[axis.odrive]
node_id = 3
""")
    env = {**os.environ, "MOTION_STATE_DIR": str(tmp_path)}

    def motion(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "controller.cli.main", "--config",
                               str(config), *args], capture_output=True, text=True,
                              timeout=120, env=env)  # fmt: skip

    r = motion("move", "42.5", "--json", "--trace", str(tmp_path / "y.asc"))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["reached"] and report["actual_position"] == pytest.approx(42.5, abs=1e-3)
    r = motion("move", "-10", "--relative")  # the virtual ODrive kept where it stood
    assert r.returncode == 0 and "at 32.5 mm" in r.stdout, r.stdout + r.stderr
    r = motion("trace", str(tmp_path / "y.asc"))
    assert r.returncode == 0 and "ok: within every limit" in r.stdout, r.stdout + r.stderr
