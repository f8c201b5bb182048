"""The socketcan path: the same controller and `motion sim` on vcan0, chosen by config alone.

These machines' kernel has no SocketCAN, so the test skips here with the reason; on a machine
with it: `sudo modprobe vcan && sudo ip link add vcan0 type vcan && sudo ip link set up vcan0`.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHANNEL = "vcan0"


def _why_no_vcan() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN socket family"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as err:
        return f"the kernel has no SocketCAN ({err.strerror})"
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        return f"no {CHANNEL} interface (ip link add {CHANNEL} type vcan; ip link set up {CHANNEL})"
    return None


@pytest.mark.skipif(_why_no_vcan() is not None, reason=str(_why_no_vcan()))
def test_move_against_motion_sim_on_vcan(tmp_path: Path) -> None:
    config = tmp_path / "config.toml"
    config.write_text(
        (ROOT / "config.toml")
        .read_text()
        .replace('interface = "virtual"', 'interface = "socketcan"')
        .replace('channel = "motion0"', f'channel = "{CHANNEL}"')
        .replace("enabled = true", "enabled = false")
    )
    cli = [sys.executable, "-m", "controller.cli.main", "--config", str(config)]
    drive = subprocess.Popen([*cli, "sim", "--for", "60"], cwd=ROOT, stderr=subprocess.PIPE)
    try:
        r = subprocess.run([*cli, "move", "5", "--json"], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)  # fmt: skip
        assert r.returncode == 0, r.stderr
        report = json.loads(r.stdout)
        assert report["final_position"] == pytest.approx(5.0)
        assert report["actual_position"] == pytest.approx(5.0, abs=0.01)
    finally:
        drive.terminate()
        drive.wait(timeout=10)
