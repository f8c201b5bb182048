"""Several axes on one bus: coordinated moves (plan_sync) and bus-load planning."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.axis import AxisState
from controller.busload import bus_load, check_bus_load, frame_bits
from controller.clock import SimClock
from controller.errors import InputError
from controller.session import Session
from tests.conftest import make_multi_config

ROOT = Path(__file__).resolve().parents[1]
AXES = [
    {"name": "x", "node_id": 1, "vmax": 100.0, "amax": 1000.0, "dmax": 1000.0, "jmax": 1e4},
    {"name": "y", "node_id": 2, "vmax": 50.0, "amax": 400.0, "dmax": 400.0, "jmax": 5e3},
    {"name": "z", "node_id": 3, "unit": "deg", "counts_per_unit": 100.0, "vmax": 360.0,
     "amax": 3600.0, "dmax": 3600.0, "jmax": 3.6e4, "soft_limits": [-720.0, 720.0]},
]  # fmt: skip


def _run(n_axes: int, targets: dict[str, float], inject: tuple[str, str, float] | None = None):
    """A coordinated move on simulated time; per cycle, every axis's commanded state."""
    cfg = make_multi_config(*AXES[:n_axes])
    with Session(cfg, clock=SimClock()) as s:
        assert s.run_until(s.ready, 5.0)
        axes = s.runtime.axes
        assert all(a.state == AxisState.READY for a in axes.values())
        limits = {n: axes[n].limits for n in targets}
        group = s.runtime.move_sync(targets, limits)
        history: list[dict] = []
        injected = False
        while s.runtime.group_outcome(group) is None or any(a.moving for a in axes.values()):
            s.run_until(lambda: True, 1.0)  # one cycle
            history.append({n: (a.cmd.p, a.cmd.v, a.cmd.a, a.state) for n, a in axes.items()})
            if inject and not injected and len(history) * cfg.loop.period_ms / 1e3 >= inject[2]:
                s.sim.inject(inject[0], inject[1])  # type: ignore[union-attr]
                injected = True
            assert len(history) < 20_000
        return s.runtime.group_outcome(group), history, cfg


@pytest.mark.parametrize("n_axes", [2, 3])
def test_coordinated_move_starts_and_arrives_together(n_axes: int) -> None:
    targets = {"x": 80.0, "y": -30.0, "z": 270.0}
    targets = {n: targets[n] for n in ["x", "y", "z"][:n_axes]}
    outcome, history, cfg = _run(n_axes, targets)
    assert outcome == "done"
    dt = cfg.loop.period_ms / 1e3
    starts, ends = [], []
    for axis in cfg.axes:
        p = np.array([h[axis.name][0] for h in history])
        v = np.array([h[axis.name][1] for h in history])
        a = np.array([h[axis.name][2] for h in history])
        moving = np.flatnonzero(np.abs(p - p[0]) > 0)
        starts.append(moving[0])
        ends.append(np.flatnonzero(np.abs(p - targets[axis.name]) > 1e-9)[-1])
        assert p[-1] == pytest.approx(targets[axis.name], abs=1e-9)
        assert np.abs(v).max() <= axis.vmax * (1 + 1e-9), axis.name  # each its own limits
        assert np.abs(a).max() <= axis.amax * (1 + 1e-9), axis.name
        assert np.abs(np.diff(a)).max() / dt <= axis.jmax * (1 + 1e-6), axis.name
    assert max(starts) == min(starts)  # the same cycle
    assert max(ends) - min(ends) <= 1  # within one cycle of each other


def test_a_fault_on_one_axis_stops_all_of_the_move() -> None:
    outcome, history, _ = _run(3, {"x": 400.0, "y": -150.0, "z": 700.0},
                                 inject=("y", "emcy", 1.0))  # fmt: skip
    assert outcome == "fault"
    last = history[-1]
    assert last["y"][3] == AxisState.FAULT
    for name in ("x", "z"):
        assert last[name][3] == AxisState.READY  # stopped under control, still enabled
        assert last[name][1] == 0.0
    assert last["x"][0] < 400.0 - 10 and last["z"][0] < 700.0 - 10  # short of the targets


def test_coordinated_move_refused_outside_limits_changes_nothing() -> None:
    cfg = make_multi_config(*AXES[:2])
    with Session(cfg, clock=SimClock()) as s:
        assert s.run_until(s.ready, 5.0)
        before = {n: a.cmd.p for n, a in s.runtime.axes.items()}
        limits = {n: a.limits for n, a in s.runtime.axes.items()}
        with pytest.raises(InputError, match="soft limits"):
            s.runtime.move_sync({"x": 10.0, "y": 5000.0}, limits)
        with pytest.raises(InputError, match="no axis named"):
            s.runtime.move_sync({"x": 10.0, "w": 1.0}, limits)
        s.run_until(lambda: False, 0.2)
        assert {n: a.cmd.p for n, a in s.runtime.axes.items()} == before
        assert not any(a.moving for a in s.runtime.axes.values())


def test_bus_load_matches_a_hand_computation() -> None:
    # Worst-case frame lengths (standard id, stuffing over SOF..CRC, 3 bits interframe):
    # 0 bytes 55, 1 byte 65, 6 bytes 115, 8 bytes 135 bits.
    assert [frame_bits(n) for n in (0, 1, 6, 8)] == [55, 65, 115, 135]
    one = make_multi_config(AXES[0], loop={"period_ms": 1.0, "realtime": "off"})
    # SYNC 55 + RPDO1 135 + TPDO1 115 + TPDO2 135 + the drive's heartbeat 65 every 100
    # cycles, + the master's own heartbeat 65 every 100 cycles
    assert bus_load(one).bits_per_cycle == pytest.approx(441.3)
    assert bus_load(one).percent == pytest.approx(44.13)
    slow_tpdo2 = make_multi_config(AXES[0], loop={"period_ms": 1.0, "tpdo2_every": 5,
                                                 "realtime": "off"})  # fmt: skip
    assert bus_load(slow_tpdo2).bits_per_cycle == pytest.approx(441.3 - 135 * 0.8)
    three = make_multi_config(*AXES, loop={"period_ms": 1.0, "realtime": "off"})
    assert bus_load(three).percent == pytest.approx((55 + 0.65 + 3 * 385.65) / 10)
    assert "period" in (check_bus_load(three).verdict or "")  # virtual: warns, goes on
    real = make_multi_config(*AXES, loop={"period_ms": 1.0, "realtime": "off"},
                             bus={"interface": "socketcan", "channel": "can0"},
                             simulator={"enabled": False})  # fmt: skip
    with pytest.raises(InputError, match=r"loop\.period_ms.*bus\.bitrate.*tpdo2_every"):
        check_bus_load(real)


def _motion(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "controller.cli.main", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def _config(tmp_path: Path, n_axes: int, extra: str = "") -> Path:
    base = (ROOT / "config.toml").read_text()
    head, axis_and_sim = base.split("[[axis]]", 1)
    axis_table, sim = axis_and_sim.split("[simulator]", 1)
    tables = []
    for spec in AXES[1:n_axes]:
        t = "[[axis]]" + axis_table
        t = t.replace('name = "x"', f'name = "{spec["name"]}"')
        t = t.replace("node_id = 1", f"node_id = {spec['node_id']}")
        tables.append(t)
    head = head.replace('channel = "motion0"', f'channel = "multi-{tmp_path.name}"')
    head = head.replace("/run/motiond/motiond.sock", str(tmp_path / "none.sock"))
    path = tmp_path / "config.toml"
    path.write_text(head + "[[axis]]" + axis_table + "".join(tables) + extra + "[simulator]"
                    + sim)  # fmt: skip
    return path


def test_cli_coordinated_move_and_check(tmp_path: Path) -> None:
    config = _config(tmp_path, 3)
    r = _motion("--config", str(config), "move", "x=10", "y=-5", "z=2", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["final_position"] == {"x": 10.0, "y": -5.0, "z": 2.0}
    for name, target in report["target"].items():
        assert report["actual_position"][name] == pytest.approx(target, abs=0.01)
    assert report["faults"] == []
    r = _motion("--config", str(config), "move", "x=10", "q=1")
    assert r.returncode == 2 and "no axis named 'q'" in r.stderr
    r = _motion("--config", str(config), "move", "x=10", "y=nan")
    assert r.returncode == 2 and "finite" in r.stderr
    r = _motion("--config", str(config), "move", "x=10", "x=2")
    assert r.returncode == 2 and "twice" in r.stderr
    real = config.read_text().replace('interface = "virtual"', 'interface = "socketcan"')
    real = real.replace("period_ms = 2.0", "period_ms = 1.0").replace(
        "enabled = true", "enabled = false"
    )
    (tmp_path / "real.toml").write_text(real)
    r = _motion("--config", str(tmp_path / "real.toml"), "check")
    assert r.returncode == 2 and "exceeds the bus" in r.stdout and "loop.period_ms" in r.stdout
    r = _motion("--config", str(tmp_path / "real.toml"), "move", "x=1", "y=1")
    assert r.returncode == 2 and "exceeds the bus" in r.stderr  # refused before opening can0


def test_coordinated_move_through_the_service(tmp_path: Path) -> None:
    from tests.test_service import Service, workdir

    text = _config(tmp_path, 2).read_text()
    text = text.replace(f'channel = "multi-{tmp_path.name}"', 'channel = "motion0"')
    text = text.replace(str(tmp_path / "none.sock"), "/run/motiond/motiond.sock")
    svc = Service(workdir(), text)
    try:
        r = svc.motion("move", "x=20", "y=-10", "--json")
        assert r.returncode == 0, r.stderr
        report = json.loads(r.stdout)
        assert report["final_position"] == {"x": 20.0, "y": -10.0}
        r = svc.motion("move", "7", "--axis", "y")  # one axis moves, the other holds
        assert r.returncode == 0, r.stderr
        with svc.client() as c:
            positions = {a["name"]: a["position"] for a in c.call("status")["axes"]}
            assert positions == pytest.approx({"x": 20.0, "y": 7.0}, abs=0.01)
            given = c.call("move", targets={"x": 300.0, "y": 200.0})
            c.call("inject", axis="x", fault="emcy")
            result = c.call("wait", seq=given["seq"], timeout_s=20.0)
            assert result["outcome"] == "fault" and "0x4310" in result["fault"]["message"], result
            states = {a["name"]: a["axis_state"] for a in c.call("status")["axes"]}
            assert states == {"x": "FAULT", "y": "READY"}  # y stopped under control
            with pytest.raises(Exception, match="soft limits"):
                c.call("move", targets={"y": 5000.0, "x": 1.0})
    finally:
        code, err = svc.stop()
    assert code == 0, err


def test_ctrl_c_stops_a_coordinated_move_on_its_line_and_reports_every_axis(tmp_path) -> None:
    """Ctrl-C in direct mode stops a coordinated move with its axes together, on its line
    (each stopping by itself left it, 1.5 mm on 400 x 200), and the report is the move's,
    of every axis (it was the first axis's stop's, naming x alone)."""
    import re
    import signal
    import time

    config = _config(tmp_path, 2)
    trace = tmp_path / "t.log"
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli.main", "--config",
                             str(config), "move", "x=400", "y=200", "--json", "--trace",
                             str(trace)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    end = time.monotonic() + 60.0
    moving = False
    while not moving and time.monotonic() < end:  # x's setpoint 20 mm along (0x201)
        assert proc.poll() is None, proc.communicate()
        if trace.exists():
            setpoints = re.findall(r" 201#([0-9A-F]{16})", trace.read_text())
            moving = any(int.from_bytes(bytes.fromhex(d[:8]), "little", signed=True) > 20_000
                         for d in setpoints)  # fmt: skip
        time.sleep(0.02)
    assert moving, "the move never started"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "stopped under control" in err, err
    report = json.loads(out)
    assert report["outcome"] == "interrupted"
    final = report["final_position"]
    assert set(final) == {"x", "y"} and 20.0 < final["x"] < 400.0
    assert final["y"] == pytest.approx(final["x"] / 2.0, abs=1e-6)
