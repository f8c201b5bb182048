"""The examples the README's Python API points to run as a user runs them, each in a fresh
interpreter, and say what they promise."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_service import Service, workdir

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _run(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MOTION_STATE_DIR": str(cwd)}
    return subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def _config(tmp_path: Path) -> Path:
    path = tmp_path / "config.toml"
    path.write_text((ROOT / "config.toml").read_text()
                    .replace('channel = "motion0"', f'channel = "ex-{tmp_path.name}"')
                    .replace("/run/motiond/motiond.sock", str(tmp_path / "none.sock")))  # fmt: skip
    return path


def test_plan_offline(tmp_path: Path) -> None:
    r = _run("plan_offline.py", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "peak velocity 100.000 mm/s" in r.stdout and "ends at 60.000000 mm" in r.stdout


@pytest.mark.parametrize("name", ["move_in_process.py", "read_trace.py"])
def test_in_process_examples(name: str, tmp_path: Path) -> None:
    r = _run(name, str(_config(tmp_path)), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    if name == "move_in_process.py":
        assert r.stdout.count("done, drive at") == 2 and "(reached: True)" in r.stdout
        assert "drive at -10.0000" in r.stdout
    else:
        assert "within every limit: True" in r.stdout and " setpoints, " in r.stdout


def test_talk_to_motiond() -> None:
    d = workdir()
    svc = Service(d, enable=False)
    try:
        r = _run("talk_to_motiond.py", str(svc.config), cwd=d)
        assert r.returncode == 0, r.stderr
        assert "outcome: done at 12.5" in r.stdout
        assert "refused (exit code 2)" in r.stdout and "soft limits" in r.stdout
        assert r.stdout.count("position ") == 3
    finally:
        svc.stop()
        shutil.rmtree(d, ignore_errors=True)


def test_typed_calls_say_what_became_of_each_command() -> None:
    """The typed methods every client has (controller/results.py), on simulated time."""
    from controller.clock import SimClock
    from controller.direct import LocalClient
    from controller.machine import Machine
    from controller.session import Session
    from tests.conftest import make_config

    with Session(make_config(), clock=SimClock(), enable=False) as s, Machine(s) as m:
        m.start()
        client = LocalClient(s, m)
        client.call("enable")
        done = client.move(20.0)
        assert done.ok and done.report is not None
        assert done.report.reached and abs(done.report.actual_position - 20.0) < 1e-3
        assert done.report.cycles > 0 and done.fault is None
        jog = client.jog(-10.0, for_s=0.2)
        assert jog.outcome == "done" and jog.report is not None and jog.report.target is None
        status = client.status()
        x = status.axis("x")
        assert x.axis_state == "READY" and not x.moving and x.position is not None
        assert x.position < 20.0 and status.cycles > 0
        (stop,) = client.stop()
        assert stop.outcome == "done"
