"""Motion programs (controller/program.py): validated whole before anything moves, each buffer
mode as PLCopen defines it read off the plan and off the frames, limits on every sample."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller import program
from controller.cli import run as run_cli
from controller.clock import SimClock
from controller.direct import LocalClient
from controller.errors import InputError
from controller.machine import Machine
from controller.session import Session
from tests.conftest import make_multi_config
from tests.test_axis import Recorder

ROOT = Path(__file__).resolve().parents[1]
CFG = make_multi_config({"name": "x"}, {"name": "y", "cia402": {"node_id": 2}})


def _steps(*steps: dict) -> program.Program:
    return program.parse({"step": list(steps)}, CFG)


@pytest.mark.parametrize(
    ("steps", "message"),
    [
        ([{"move": {"x": 1}, "speed": 3}], "step 1: unknown key 'speed'"),
        ([{"move": {"x": 1}, "dwell_s": 1}], "step 1: give exactly one of move"),
        ([{"move": {"x": 1}}, {"move": {"x": 2}, "buffer": "smooth"}], "step 2: buffer must be"),
        ([{"move": {"x": 1, "y": 1}, "buffer": "blend_low"}], "blend it with blend_tolerance"),
        ([{"move": {"x": 1}}, {"move": {"x": 2}, "blend_tolerance": 1}], "for a coordinated step"),
        (
            [{"move": {"x": 1}}, {"move": {"x": 2, "y": 1}, "blend_tolerance": 1}],
            "which must be a move of the same axes",
        ),
        (
            [{"move": {"x": 1, "y": 0}}, {"move": {"x": 2, "y": 1}, "blend_tolerance": -1}],
            "blend_tolerance must be >= 0",
        ),
        ([{"move": {"x": 5000}}], "step 1: target 5000 mm is outside the soft limits"),
        ([{"move": {"x": 1}, "vmax": 500}], "vmax 500 mm/s exceeds the limit 100"),
        ([{"move": {"x": 1}, "after_s": 1}], 'after_s is for buffer = "aborting"'),
        ([{"velocity": {"x": 10}}], "a velocity step needs for_s"),
        ([{"velocity": {"x": 10}, "for_s": 1, "distance": 5}], "or distance .how far., one"),
        ([{"velocity": {"x": 0}, "distance": 5}], "a velocity other than 0"),
        ([{"move": {"x": 1}, "for_s": 1}], "for_s is for a velocity step, not a move"),
        ([{"dwell_s": 1, "blend_tolerance": 1}], "blend_tolerance is not for a dwell step"),
        ([{"move": {"z": 1}}], "step 1: move: no axis named 'z'"),
        ([{"move": {"x": float("nan")}}], "step 1: move.x must be a finite number"),
        ([{"dwell_s": 1, "vmax": 3}], "step 1: vmax is not for a dwell step"),
        ([], "one or more [[step]] tables"),
    ],
)
def test_a_wrong_program_is_refused_naming_the_step_and_field(steps, message) -> None:
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        program.parse({"step": steps}, CFG)


def test_the_whole_path_is_checked_from_where_the_axes_stand_before_anything_moves() -> None:
    prog = _steps({"move": {"x": 600.0}, "relative": True}, {"move": {"x": 600.0},
                                                             "relative": True})  # fmt: skip
    program.predict(prog, CFG, {"x": -500.0, "y": 0.0})  # -500 -> 100 -> 700: inside
    with pytest.raises(InputError, match=r"step 2: .*its path reaches 1300 mm"):
        program.predict(prog, CFG, {"x": 100.0, "y": 0.0})  # 700 -> 1300: beyond 1000


def _velocity_at(traj, t: float) -> float:
    return traj.at(t)[1]


@pytest.mark.parametrize(
    ("mode", "vmax2", "expected"),
    [
        ("blend_low", 40.0, 40.0),  # the lower of 100 and 40
        ("blend_high", 40.0, 40.0),  # the higher, but never above what either step allows
        ("blend_previous", 40.0, 40.0),  # 100, capped by the next step's 40
        ("blend_next", 40.0, 40.0),
        ("blend_previous", 100.0, 60.0),  # the previous step's own vmax (60)
        ("blend_next", 100.0, 60.0),  # 100, capped by the previous step's 60
    ],
)
def test_a_blend_passes_the_target_at_the_velocity_its_mode_names(mode, vmax2, expected):
    first_vmax = 60.0 if expected == 60.0 else 100.0
    run = program.runs(
        _steps(
            {"move": {"x": 200.0}, "vmax": first_vmax},
            {"move": {"x": 500.0}, "buffer": mode, "vmax": vmax2},
        )
    )[0]
    assert len(run) == 2  # one chain
    traj, passed = program.chain(run, CFG.axis("x"), 0.0)
    assert traj.at(passed[0])[0] == pytest.approx(200.0, abs=1e-6)  # through the target
    assert _velocity_at(traj, passed[0]) == pytest.approx(expected, rel=1e-6)
    p, v, _a, _j = traj.at(traj.duration)
    assert p == pytest.approx(500.0, abs=1e-9) and v == 0.0
    _check_limits(traj, [(0.0, passed[0], first_vmax), (passed[0], traj.duration, vmax2)])


def _check_limits(traj, pieces) -> None:
    """Every sample within the axis's limits, and each step's vmax over its own span (a join
    may start a step faster than its vmax only when its predecessor's is higher)."""
    ts = np.linspace(0.0, traj.duration, 20001)
    _p, v, a, j = traj.sample(ts)
    assert np.abs(a).max() <= 1000.0 * (1 + 1e-9) and np.abs(j).max() <= 10000.0 * (1 + 1e-9)
    for t0, t1, vmax in pieces:
        inside = (ts > t0 + 1e-9) & (ts < t1 - 1e-9)
        assert np.abs(v[inside]).max() <= vmax * (1 + 1e-9) + 1e-9


def test_a_blend_into_a_reversal_is_a_join_at_rest() -> None:
    run = program.runs(_steps({"move": {"x": 200.0}}, {"move": {"x": 50.0},
                                                       "buffer": "blend_high"}))[0]  # fmt: skip
    traj, passed = program.chain(run, CFG.axis("x"), 0.0)
    assert _velocity_at(traj, passed[0]) == 0.0 and traj.at(passed[0])[0] == pytest.approx(200.0)


def test_a_blend_too_fast_to_stop_at_the_next_target_is_lowered_until_it_can() -> None:
    # 100 mm/s into a 2 mm step: no stop from 100 mm/s fits 2 mm at 1000 mm/s^2.
    run = program.runs(_steps({"move": {"x": 200.0}}, {"move": {"x": 202.0},
                                                       "buffer": "blend_next"}))[0]  # fmt: skip
    traj, passed = program.chain(run, CFG.axis("x"), 0.0)
    v = _velocity_at(traj, passed[0])
    assert 0.0 < v < 100.0
    ts = np.linspace(passed[0], traj.duration, 2001)
    assert traj.sample(ts)[0].max() <= 202.0 + 1e-9  # it never passes the last target


def _run(prog: dict, rec: Recorder | None = None) -> tuple[dict, Session]:
    s = Session(CFG, clock=SimClock(), trace=rec, enable=False)
    with s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        given = c.call("run", program=prog)
        while True:
            result = c.call("wait", program=given["program"], timeout_s=1.0)
            if result["done"]:
                return result, s


def _rpdo_x(rec: Recorder) -> np.ndarray:
    """(position, velocity offset) of every setpoint to node 1, in mm and mm/s."""
    rows = [(int.from_bytes(f.data[:4], "little", signed=True),
             int.from_bytes(f.data[4:8], "little", signed=True))
            for f in rec.frames if f.arbitration_id == 0x201]  # fmt: skip
    return np.array(rows, dtype=float) / 1000.0


def test_buffered_steps_arrive_at_rest_and_blended_ones_pass_without_stopping(capsys) -> None:
    rec = Recorder()
    result, _s = _run({"step": [{"move": {"x": 100.0}}, {"move": {"x": 200.0}},
                                {"move": {"x": 300.0}, "buffer": "blend_low"}]}, rec)  # fmt: skip
    assert result["outcome"] == "done", result
    assert [r["outcome"] for r in result["reports"]] == ["done", "done", "done"]
    # Steps 2 and 3 run as one command: 200 is passed on the way, the drive stops at 300.
    assert [r["passed_on_the_way"] for r in result["reports"]] == [False, True, False]
    run_cli._print(result, as_json=False)
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "step 2 move: done, passed on the way", lines
    assert lines[2] == "step 3 move (blended): done, drive at 300.0", lines
    sp = _rpdo_x(rec)
    stopped = np.flatnonzero((sp[:, 0] == 100.0) & (sp[:, 1] == 0.0))
    assert stopped.size >= 2  # at rest there (buffered), before the next step starts
    near_200 = np.flatnonzero(np.abs(sp[:, 0] - 200.0) < 1.0)
    assert near_200.size and np.all(sp[near_200, 1] > 50.0)  # passed at speed (blended)
    steps = np.abs(np.diff(sp[:, 0]))
    assert steps.max() <= 100.0 * 0.002 * 1.001  # never faster than vmax


def test_aborting_dwell_home_and_velocity_steps() -> None:
    result, s = _run({"step": [
        {"dwell_s": 0.3},
        {"velocity": {"x": 50.0}, "for_s": 2.0},
        {"move": {"x": -20.0}, "buffer": "aborting", "after_s": 0.2},
        {"home": ["x"], "method": 37},
        {"move": {"x": 5.0, "y": 10.0}},
        {"velocity": {"x": -20.0}, "distance": 15.0},
    ]})  # fmt: skip
    assert result["outcome"] == "done", result
    outcomes = {r["step"]: r["outcome"] for r in result["reports"]}
    assert outcomes == {1: "done", 2: "replaced by the next step", 3: "done", 4: "done",
                        5: "done", 6: "done"}  # fmt: skip
    dwell = next(r for r in result["reports"] if r["kind"] == "dwell")
    assert dwell["ran_s"] >= 0.3
    assert s.axis("x").homed and s.axis("x").position == pytest.approx(-10.0, abs=1e-3)
    sixth = next(r for r in result["reports"] if r["step"] == 6)["report"]
    assert sixth["planned_duration_s"] > 15.0 / 20.0  # 15 mm at 20 mm/s at most
    assert s.axis("y").position == pytest.approx(10.0, abs=1e-3)


def test_a_fault_ends_the_program_in_the_step_it_happened() -> None:
    s = Session(CFG, clock=SimClock(), enable=False)
    with s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        previous = s.runtime.on_cycle

        def stall_at_50(now_ns: int) -> None:  # in the cycle: the motor jams mid-step 1
            if previous is not None:
                previous(now_ns)
            if s.axis("x").cmd.p > 50.0 and "stall" not in s.sim.drives["x"].faults:  # type: ignore[union-attr]
                s.sim.inject("x", "stall")  # type: ignore[union-attr]

        s.runtime.on_cycle = stall_at_50
        given = c.call("run", program={"step": [{"move": {"x": 300.0}}, {"move": {"x": 0.0}}]})
        while not (result := c.call("wait", program=given["program"], timeout_s=1.0))["done"]:
            pass
    assert result["outcome"] == "fault" and result["step"] == 1
    assert [r["step"] for r in result["reports"]] == [1]  # step 2 never ran


def test_motion_run_in_direct_mode_and_a_bad_program_exits_2(tmp_path: Path) -> None:
    config = tmp_path / "config.toml"
    text = (ROOT / "config.toml").read_text()
    text = text.replace('channel = "motion0"', f'channel = "run-{tmp_path.name}"')
    # Ten times the shipped speeds (direct mode runs in real time), and a second axis y.
    for key, slow, fast in (
        ("vmax", "100.0", "1000.0"),
        ("amax", "1000.0", "10000.0"),
        ("dmax", "1000.0", "10000.0"),
        ("jmax", "10000.0", "100000.0"),
    ):
        text = text.replace(f"{key} = {slow} ", f"{key} = {fast} ")
    # At 1000 mm/s a cycle the loaded machine misses is 2 mm of travel: a following error of
    # 1 mm faulted the move (supervision is tested elsewhere; here the program is).
    text = text.replace("following_error = 1.0 ", "following_error = 20.0\nposition_window = 0.1 ")
    fast = ("vmax = 1000.0\namax = 10000.0\njmax = 100000.0\n"
            "following_error = 20.0\nposition_window = 0.1\n")  # fmt: skip
    config.write_text(text.replace("/run/motiond/motiond.sock", str(tmp_path / "none.sock"))
                      + f'\n[[axis]]\nname = "y"\n{fast}[axis.cia402]\nnode_id = 2\n')  # fmt: skip
    env = {**os.environ, "MOTION_STATE_DIR": str(tmp_path)}
    cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(config), "run"]
    # The README's pick-and-place program, recorded and checked by `motion trace`.
    readme = (ROOT / "README.md").read_text()
    pick = tmp_path / "pick.toml"
    block = next(b for b in re.findall(r"```toml\n(.*?)```", readme, re.S)
                 if b.startswith("# pick.toml"))  # fmt: skip
    pick.write_text(block.replace("vmax = 80.0", "vmax = 800.0"))  # ten times, as the axes
    trace = tmp_path / "pick.asc"
    r = subprocess.run([*cmd, str(pick), "--trace", str(trace), "--json"], capture_output=True,
                       text=True, timeout=120, env=env)  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["outcome"] == "done" and report["repetition"] == 2 and report["repeat"] == 2
    assert len(report["reports"]) == 14 and report["reports"][4]["blended"]  # step 5
    assert {r["outcome"] for r in report["reports"]} == {"done"}
    # (the trace's own checks; a SYNC gap the loaded machine's pauses make, 13.6 ms once
    # against the default 5 periods, is the realtime tests' to judge, not this one's)
    checked = subprocess.run([*cmd[:-1], "trace", str(trace), "--max-sync-gap-ms", "200"],
                             capture_output=True, text=True, timeout=120, env=env)  # fmt: skip
    assert checked.returncode == 0, checked.stdout + checked.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[[step]]\nmove = {x = 20.0}\n[[step]]\nmove = {x = 9000.0}\n")
    untouched = tmp_path / "untouched"
    r = subprocess.run([*cmd, str(bad)], capture_output=True, text=True, timeout=60,
                       env={**env, "MOTION_STATE_DIR": str(untouched)})  # fmt: skip
    assert r.returncode == 2 and "step 2: target 9000 mm is outside" in r.stderr, r.stderr
    assert not untouched.exists()  # refused before the bus (and its drives) were touched


def test_motion_run_through_motiond_and_stop_ends_the_program_under_control(tmp_path) -> None:
    import shutil

    from tests.test_service import Service, workdir

    d = workdir()
    svc = Service(d)
    try:
        prog = tmp_path / "p.json"
        prog.write_text(json.dumps({"step": [{"move": {"x": 30.0}}, {"dwell_s": 0.1},
                                             {"move": {"x": 60.0}, "buffer": "blend_low"},
                                             {"move": {"x": 0.0}}]}))  # fmt: skip
        r = svc.motion("run", str(prog))
        assert r.returncode == 0, r.stderr
        assert "program: done" in r.stdout and "step 3 move: done" in r.stdout
        assert "step 1 of 4" in r.stderr  # progress
        with svc.client() as c:  # a long program, stopped: it ends in the step it was in
            given = c.call("run", program={"step": [{"move": {"x": 900.0}}, {"move": {"x": 0.0}}]})
            while (status := c.call("status"))["axes"][0]["commanded_position"] < 10.0:
                pass
            (running,) = status["programs"]
            assert running["program"] == given["program"] and (running["step"], running["of"]) == (
                1,
                2,
            )
            assert 9.0 < running["time_left_s"] < 20.0  # 900 mm out and back at 100 mm/s
            paused = svc.motion("pause")
            assert paused.returncode == 0 and "feed override 0 % (paused)" in paused.stdout
            while not c.call("status")["axes"][0]["paused"]:  # at rest on the path, held
                pass
            assert c.call("wait", program=given["program"], timeout_s=0.2)["done"] is False
            assert c.call("status")["programs"][0]["time_left_s"] is None  # paused: unknown
            shown = svc.motion("status").stdout
            assert (
                "feed override 0 % (paused" in shown and "program " in shown and "paused" in shown
            )
            bad = svc.motion("override", "200")
            assert bad.returncode == 2 and "the override must be 0..150 %" in bad.stderr
            assert svc.motion("override", "50").stdout.strip() == "feed override 50 %"
            assert c.call("status")["feed"] == {"override_pct": 50.0, "paused": False}
            c.call("stop")
            result = c.call("wait", program=given["program"], timeout_s=30.0)
        assert result["done"] and result["outcome"] == "superseded" and result["step"] == 1
    finally:
        svc.stop()
        shutil.rmtree(d, ignore_errors=True)


def _setpoints(rec: Recorder, cob_id: int) -> np.ndarray:
    counts = [int.from_bytes(f.data[:4], "little", signed=True)
              for f in rec.frames if f.arbitration_id == cob_id]  # fmt: skip
    return np.array(counts, dtype=float) / 1000.0


def _to_segment(points: np.ndarray, a: tuple, b: tuple) -> np.ndarray:
    a_, d = np.array(a, dtype=float), np.subtract(b, a, dtype=float)
    s = np.clip((points - a_) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - (a_ + s[:, None] * d), axis=1)


def test_a_coordinated_path_passes_each_corner_within_its_tolerance_straight_elsewhere(
    tmp_path: Path,
) -> None:
    import can

    from controller.trace.analysis import analyse

    square = [(100.0, 0.0), (100.0, 100.0), (0.0, 100.0)]
    steps = [
        {"move": {"x": 100.0, "y": 0.0}},
        {"move": {"x": 100.0, "y": 100.0}, "blend_tolerance": 2.0},
        {"move": {"x": 0.0, "y": 100.0}, "blend_tolerance": 0.5},
        {"move": {"x": 0.0, "y": 0.0}},
    ]  # fmt: skip  (buffered: an exact stop at (0, 100))
    rec, asc = Recorder(), tmp_path / "path.asc"
    logger = can.Logger(str(asc))

    class Both(can.Listener):  # the session takes one listener: the trace file and ``rec``
        def on_message_received(self, msg: can.Message) -> None:
            rec.on_message_received(msg)
            logger.on_message_received(msg)

    s = Session(CFG, clock=SimClock(), trace=Both(), enable=False)
    with s, Machine(s) as m:
        m.start()
        c = LocalClient(s, m)
        c.call("enable")
        given = c.call("run", program={"step": steps})
        while not (result := c.call("wait", program=given["program"], timeout_s=1.0))["done"]:
            pass
    logger.stop()
    assert result["outcome"] == "done", result
    assert [r["blended"] for r in result["reports"]] == [False, True, True, False]
    x, y = _setpoints(rec, 0x201), _setpoints(rec, 0x202)
    n = min(x.size, y.size)
    pts = np.column_stack([x[:n], y[:n]])
    near_1 = np.linalg.norm(pts - square[0], axis=1).min()
    near_2 = np.linalg.norm(pts - square[1], axis=1).min()
    assert 1.0 < near_1 <= 2.0 + 1e-3 and 0.2 < near_2 <= 0.5 + 1e-3  # cut, within tolerance
    to_path = np.min([_to_segment(pts, (0.0, 0.0), square[0]),
                      _to_segment(pts, square[0], square[1]),
                      _to_segment(pts, square[1], square[2]),
                      _to_segment(pts, square[2], (0.0, 0.0))], axis=0)  # fmt: skip
    off = to_path > 2e-3  # off the programmed lines (beyond the counts' rounding): in a blend
    zone = np.minimum(np.linalg.norm(pts - square[0], axis=1),
                      np.linalg.norm(pts - square[1], axis=1))  # fmt: skip
    assert off.any() and zone[off].max() < 10.0  # straight everywhere but near the corners
    speed = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1])) / 0.002
    at_corner = np.linalg.norm(pts[1:] - square[0], axis=1) < 3.0
    assert speed[at_corner].min() > 20.0  # it does not stop at a blended corner
    summary = analyse(asc, CFG).summary  # `motion trace`: every limit held on every axis
    assert summary["violations"] == [], summary["violations"]
