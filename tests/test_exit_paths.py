"""Every way a command or the service ends, and hostile-but-typed limits, read off the frame
trace each run records (can.Logger, read back with python-can and the DBC): the last
controlword sent is never 0x0F (enable operation), and no setpoint the drive followed
stepped further than vmax x period."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_service import Service, workdir
from tests.tracecheck import controlwords, max_setpoint_step, read

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.002
COUNTS_PER_MM = 1000.0
VMAX = 100.0


def _config(tmp_path: Path, **replace: str) -> Path:
    text = (ROOT / "config.toml").read_text()
    text = text.replace('channel = "motion0"', f'channel = "exit-{tmp_path.name}"')
    text = text.replace("/run/motiond/motiond.sock", str(tmp_path / "none.sock"))
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def _motion(config: Path, *args: str, **popen: object) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "controller.cli.main", "--config", str(config), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )  # type: ignore[call-overload]


def _wait_moving(trace: Path, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Until the trace shows a setpoint 2 mm along (the logger flushes in chunks)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        if trace.exists():
            for data in re.findall(r" 201#([0-9A-F]{16})", trace.read_text()):
                if abs(int.from_bytes(bytes.fromhex(data[:8]), "little", signed=True)) > 2000:
                    return
        time.sleep(0.02)
    raise AssertionError("the move never started")


def _check_trace(trace: Path, vmax: float = VMAX, controlled: bool = True) -> None:
    frames = read(trace)
    words = controlwords(frames)
    if controlled:
        assert words, "no controlword was sent"
    assert not words or words[-1] != 0x0F, [hex(w) for w in words[-5:]]
    _sent, step = max_setpoint_step(frames)
    assert step <= vmax * COUNTS_PER_MM * PERIOD_S + 1, step


# -- direct mode -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "code", "controlled"),
    [
        (["move", "20"], 0, True),  # the normal end
        (["jog", "-30", "--for", "0.3"], 0, True),
        (["move", "--relative", "1500"], 2, False),  # refused once the position is read
    ],
)
def test_a_command_that_ends_leaves_the_drive_off(args, code, controlled, tmp_path: Path):
    trace = tmp_path / "t.log"
    proc = _motion(_config(tmp_path), *args, "--trace", str(trace))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    _check_trace(trace, controlled=controlled)
    if not controlled:
        assert not controlwords(read(trace)) and "soft limits" in err  # nothing was enabled
        # Only read: no SDO download (client command specifier 1) reached the drive, and
        # the user is told the reason alone (no warning about a release nothing needed).
        downloads = [m for m in read(trace) if m.arbitration_id == 0x601 and m.data[0] >> 5 == 1]
        assert not downloads, downloads
        assert "release" not in err, err


def test_a_fault_after_enabling_leaves_the_drive_off(tmp_path: Path) -> None:
    config = _config(tmp_path, **{"following_error = 1.0": "following_error = 0.001"})
    trace = tmp_path / "t.log"
    proc = _motion(config, "move", "200", "--trace", str(trace))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 3 and "following error" in err, err
    _check_trace(trace)
    assert controlwords(read(trace))[-1] == 0x06  # stopped under control, then shut down


def test_no_drive_on_the_bus_exits_4_and_enables_nothing(tmp_path: Path) -> None:
    config = _config(tmp_path, **{"enabled = true": "enabled = false"})
    trace = tmp_path / "t.log"
    proc = _motion(config, "move", "20", "--trace", str(trace))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 4 and "no reply" in err, err
    assert not controlwords(read(trace))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_signal_mid_move_stops_under_control_and_leaves_the_drive_off(signum, tmp_path):
    trace = tmp_path / "t.log"
    proc = _motion(_config(tmp_path), "move", "500", "--json", "--trace", str(trace))
    _wait_moving(trace, proc)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err
    assert "stopped under control" in err
    report = json.loads(out)
    assert report["outcome"] == "interrupted" and 2.0 < report["final_position"] < 500.0
    _check_trace(trace)
    assert controlwords(read(trace))[-1] == 0x06


# -- hostile limits --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["move", "10", "--dmax", "1e-12"], "dmax"),  # once: a 10 mm step in one cycle
        (["move", "10", "--jmax", "1e-300"], "jmax"),
        (["move", "10", "--amax", "1e-300"], "amax"),  # once: exit 1, drive left enabled
        (["move", "10", "--vmax", "5e-324"], "vmax"),
        (["move", "10", "--vmax", "1e-300"], "vmax"),  # once: a move of 1e301 s
        (["move", "10", "--amax", "1e300"], "exceeds the limit"),
        (["move", "10", "--jmax", "5e-324", "--amax", "1e-300"], "amax 1e-300 is outside"),
        (["jog", "1e-300"], "vmax"),
        (["move", "x=1", "--dmax", "1e-12"], "dmax"),
    ],
)
def test_hostile_limits_exit_2_and_send_nothing(args, named, tmp_path: Path) -> None:
    trace = tmp_path / "t.log"
    proc = _motion(_config(tmp_path), *args, "--trace", str(trace))
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and named in err, (proc.returncode, err)
    assert not trace.exists() or not controlwords(read(trace))


@pytest.mark.parametrize(
    ("args", "vmax"),
    [
        (["move", "1", "--jmax", "100"], VMAX),  # vmax*jmax/amax^2 = 0.01
        (["move", "2", "--vmax", "30", "--dmax", "2"], 30.0),  # dmax/amax = 0.002
    ],
)
def test_lowered_limits_in_odd_ratios_move_within_them(args, vmax, tmp_path: Path) -> None:
    trace = tmp_path / "t.log"
    proc = _motion(_config(tmp_path), *args, "--json", "--trace", str(trace))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["actual_position"] == pytest.approx(float(args[1]), abs=0.01)
    _check_trace(trace, vmax=vmax)


def _three_axes(tmp_path: Path) -> Path:
    text = (ROOT / "config.toml").read_text()
    _head, axis = text.split("[[axis]]", 1)
    axis, _sim = axis.split("[simulator]", 1)
    more = "".join(
        "[[axis]]" + axis.replace('name = "x"', f'name = "{n}"').replace("node_id = 1",
                                                                           f"node_id = {i}")
        for i, n in ((2, "y"), (3, "z"))
    )  # fmt: skip
    config = _config(tmp_path)
    config.write_text(config.read_text().replace("[simulator]", more + "[simulator]", 1))
    return config


# -- reports ---------------------------------------------------------------------------------


def test_reports_of_single_and_coordinated_moves_plain_and_json(tmp_path: Path) -> None:
    config = _three_axes(tmp_path)
    for args in (["move", "3"], ["move", "x=1", "y=2", "z=3"]):
        proc = _motion(config, *args)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err  # a coordinated plain report once crashed (exit 1)
        lines = out.splitlines()
        assert len(lines) == len(args) - 1 and all(" at " in line for line in lines), out
        proc = _motion(config, *args, "--json")
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        report = json.loads(out)
        assert report["outcome"] == "done" and report["faults"] == []
    assert report["final_position"] == {"x": 1.0, "y": 2.0, "z": 3.0}


# -- the service -----------------------------------------------------------------------------


def test_the_service_refuses_hostile_limits_and_lives_on() -> None:
    d = workdir()
    svc = Service(d)
    try:
        with svc.client() as c:
            for op, fields in (("jog", {"velocity": 50.0, "amax": 1e-300}),
                               ("jog", {"velocity": 1e-300}),
                               ("move", {"target": 10.0, "dmax": 1e-12}),
                               ("move", {"target": 10.0, "vmax": 5e-324}),
                               ("move", {"targets": {"x": 1.0}, "jmax": 1e-300})):  # fmt: skip
                with pytest.raises(Exception, match=r"vmax|amax|dmax|jmax") as err:
                    c.call(op, **fields)
                assert getattr(err.value, "exit_code", None) == 2, err.value
            status = c.call("status")["axes"][0]
            assert status["axis_state"] == "READY" and not status["moving"]
            given = c.call("move", target=5.0)
            assert c.call("wait", seq=given["seq"], timeout_s=20.0)["outcome"] == "done"
    finally:
        code, err = svc.stop()
    assert code == 0, err


def test_the_loop_process_switches_off_when_the_service_dies(tmp_path: Path) -> None:
    """SIGKILL to the server process only: the loop process loses its pipe, stops the axis
    under control and shuts the drive down before it exits."""
    d = workdir()
    trace = tmp_path / "svc.log"
    svc = Service(d, trace=trace)
    try:
        with svc.client() as c:
            c.call("move", target=600.0)
            loop_pid = c.call("status")["loop"]["pid"]
        _wait_moving(trace, svc.proc)
        os.kill(svc.proc.pid, signal.SIGKILL)
        svc.proc.wait(timeout=10)
        end = time.monotonic() + 30.0
        while time.monotonic() < end and _alive(loop_pid):
            time.sleep(0.05)
        assert not _alive(loop_pid), "the loop process did not end"
    finally:
        svc.notify.close()
        shutil.rmtree(d, ignore_errors=True)
    _check_trace(trace)
    assert controlwords(read(trace))[-1] == 0x06


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (the killed parent never reaps it) has ended too.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_a_client_waiting_on_the_service_stops_its_move(signum) -> None:
    """Ctrl-C once crashed the client (`KeyError: 'stops'`: it read the interrupted wait's
    reply as the stop's); replies are matched to requests by id now."""
    d = workdir()
    svc = Service(d)
    try:
        proc = _motion(svc.config, "move", "600", "--json")
        with svc.client() as c:
            end = time.monotonic() + 20.0
            while not c.call("status")["axes"][0]["moving"]:
                assert time.monotonic() < end and proc.poll() is None, proc.communicate()
                time.sleep(0.02)
            proc.send_signal(signum)
            out, err = proc.communicate(timeout=30)
            assert proc.returncode == 128 + signum, err
            assert "stopped under control" in err and "internal" not in err
            report = json.loads(out)  # --json: the report, even when interrupted
            assert report["outcome"] == "interrupted" and report["target"] == 600.0
            axis = c.call("status")["axes"][0]
            assert not axis["moving"] and axis["axis_state"] == "READY"
            assert 0.0 < axis["commanded_position"] < 600.0
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert code == 0, err


def test_the_service_with_no_drive_exits_4_and_enables_nothing(tmp_path: Path) -> None:
    config = _config(tmp_path, **{"enabled = true": "enabled = false"})
    trace = tmp_path / "svc.log"
    proc = subprocess.run([sys.executable, "-m", "controller.service.main", "--config",
                           str(config), "--trace", str(trace)], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 4 and "no drive answers" in proc.stderr, proc.stderr
    assert not controlwords(read(trace))


def test_a_finished_moves_outcome_is_decided_when_it_ended() -> None:
    """`wait` on a move that finished reads "done" at its end position, whatever happened
    after (a later fault once made every earlier move read "fault", at the position now)."""
    d = workdir()
    svc = Service(d)
    try:
        with svc.client() as c:
            given = c.call("move", target=5.0)
            first = c.call("wait", seq=given["seq"], timeout_s=20.0)
            assert first["outcome"] == "done" and first["report"]["reached"] is True
            c.call("jog", velocity=20.0)
            c.call("inject", fault="emcy")
            end = time.monotonic() + 10
            while c.call("status")["axes"][0]["axis_state"] != "FAULT":
                assert time.monotonic() < end
                time.sleep(0.02)
            again = c.call("wait", seq=given["seq"], timeout_s=5.0)
            assert again["outcome"] == "done", again
            assert again["report"]["final_position"] == pytest.approx(5.0)
            assert again["report"]["reached"] is True
            c.call("inject", fault="clear")
            c.call("reset")
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert code == 0, err


def test_reports_say_what_happened(tmp_path: Path) -> None:
    config = _config(tmp_path)
    proc = _motion(config, "jog", "20", "--for", "0.3", "--json")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["target"] is None and report["reached"] is False  # a jog has no target
    assert report["ran_s"] > 0.3 and report["final_position"] == pytest.approx(
        report["actual_position"], abs=0.01)  # where the stop ended  # fmt: skip
    proc = _motion(config, "jog", "20", "--for", "0.3")
    out, _err = proc.communicate(timeout=60)
    assert "stopped at" in out and "after 0." in out and "in 0.000 s" not in out


def test_the_services_trace_rotates_at_its_configured_size(tmp_path: Path) -> None:
    d = workdir()
    trace = tmp_path / "svc.log"
    text = (
        (ROOT / "config.toml")
        .read_text()
        .replace(
            'allowed_groups = ["motion"]', 'allowed_groups = ["motion"]\ntrace_max_bytes = 100000'
        )
    )
    svc = Service(d, text, trace=trace)
    try:
        end = time.monotonic() + 30.0
        while len(list(tmp_path.glob("svc*.log"))) < 3:  # two rotations: ~3 s of cycles
            assert time.monotonic() < end, list(tmp_path.iterdir())
            time.sleep(0.05)
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert code == 0, err
    files = sorted(tmp_path.glob("svc*.log"))
    assert all(f.stat().st_size < 100_000 + 10_000 for f in files)  # rotated at the size
    assert all(read(f) for f in files)  # each a readable trace of its own


def test_sigterm_while_a_client_waits_tells_it_why_and_logs_no_traceback() -> None:
    d = workdir()
    svc = Service(d)
    try:
        proc = _motion(svc.config, "move", "900")  # waits on the service
        with svc.client() as c:
            end = time.monotonic() + 20.0
            while not c.call("status")["axes"][0]["moving"]:
                assert time.monotonic() < end and proc.poll() is None, proc.communicate()
                time.sleep(0.02)
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    _out, client_err = proc.communicate(timeout=30)
    assert code == 0, err
    assert "Traceback" not in err and "CancelledError" not in err, err[-2000:]
    assert proc.returncode == 4 and "motiond is stopping" in client_err, client_err


def test_motiond_leaves_the_drives_off_until_asked(tmp_path: Path) -> None:
    """By default motiond identifies the drives (position read, nothing written) and enables
    them only on `motion enable` (service.enable_at_start = true enables them at start)."""
    d = workdir()
    trace = tmp_path / "svc.log"
    svc = Service(d, trace=trace, enable=False)
    try:
        with svc.client() as c:
            axis = c.call("status")["axes"][0]
            assert axis["axis_state"] == "DISABLED" and axis["position"] == pytest.approx(0.0)
            with pytest.raises(Exception, match="DISABLED, not enabled"):
                c.call("move", target=5.0)
        r = svc.motion("enable")
        assert r.returncode == 0 and "READY" in r.stdout, r.stderr
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert code == 0, err
    words = controlwords(read(trace))
    assert 0x0F in words and words[-1] == 0x06  # enabled when asked, off at the end
    text = (
        (ROOT / "config.toml")
        .read_text()
        .replace(
            'allowed_groups = ["motion"]', 'allowed_groups = ["motion"]\nenable_at_start = true'
        )
    )
    d = workdir()
    svc = Service(d, text, enable=False)
    try:
        with svc.client() as c:
            assert c.call("status")["axes"][0]["axis_state"] == "READY"
    finally:
        code, err = svc.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert code == 0, err


def test_a_coordinated_move_is_a_straight_line_on_the_wire(tmp_path: Path) -> None:
    config = _three_axes(tmp_path)
    trace = tmp_path / "t.log"
    proc = _motion(config, "move", "x=30", "y=-20", "z=10", "--json", "--trace", str(trace))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    report = json.loads(out)
    assert report["sync"] == "phase" and report["reached"] is True
    # The setpoints of each cycle (between two SYNCs), in counts: on the segment to 2 counts.
    from controller.drive.wire import Wire

    wire, points, cycle = Wire([1, 2, 3]), [], {}
    for msg in read(trace):
        d = wire.decode(msg)
        if d is None:
            continue
        if d[0] == "SYNC" and len(cycle) == 3:
            points.append([cycle[n] for n in (1, 2, 3)])
        elif d[0] == "RPDO1":
            cycle[d[1]] = d[2]["TargetPosition"]
    p = np.array(points, dtype=float)
    direction = np.array([30_000.0, -20_000.0, 10_000.0])
    moving = p[np.linalg.norm(p, axis=1) > 0]
    assert len(moving) > 100
    along = moving @ direction / (direction @ direction)
    assert np.max(np.linalg.norm(moving - np.outer(along, direction), axis=1)) <= 2.0
    proc = _motion(config, "move", "x=0", "y=0", "z=0", "--sync", "time", "--json")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0 and json.loads(out)["sync"] == "time", err


def test_ctrl_c_at_any_instant_of_a_direct_request_never_hangs_it() -> None:
    """Ctrl-C lands wherever the main thread is, also inside the event loop that runs a
    direct-mode request. Raised there, it once lost the wake-up of the very task it ended
    (between the loop taking the task's handle and running it), and the next request waited
    forever. So it must never unwind through the event loop: hundreds of SIGINTs at random
    instants each end a request from outside the loop (or miss it), and then the client
    still answers."""
    import random
    import threading

    from controller.config import parse
    from controller.direct import LocalClient
    from controller.machine import Machine
    from controller.session import Session

    cfg = parse({"bus": {"channel": "ctrl-c-race"}, "loop": {"realtime": "off"}})
    rng = random.Random(7)
    done = threading.Event()
    hung = []

    stop = threading.Event()

    def interrupter() -> None:
        for _ in range(300):
            if stop.wait(rng.uniform(0.0002, 0.004)):
                break
            os.kill(os.getpid(), signal.SIGINT)
        done.set()

    with Session(cfg, enable=False) as s, Machine(s) as m:
        m.start()
        client = LocalClient(s, m)
        client.call("enable")
        given = client.call("jog", velocity=1.0)
        interrupts = 0
        thread = threading.Thread(target=interrupter)
        inside_the_loop = []

        armed = [False]  # inside a request: where Ctrl-C is under test

        def ctrl_c(_signum: int, _frame: object) -> None:
            """Python's own (KeyboardInterrupt) inside a request, once; between two (a loop's
            back edge, an except clause) it would unwind into pytest: dropped there."""
            if armed[0]:
                armed[0] = False
                raise KeyboardInterrupt

        previous = signal.signal(signal.SIGINT, ctrl_c)
        thread.start()
        try:
            while not done.is_set():
                try:
                    armed[0] = True
                    client.call("wait", seq=given["seq"], timeout_s=0.01)
                    armed[0] = False
                except KeyboardInterrupt as err:
                    interrupts += 1
                    tb, names = err.__traceback__, []
                    while tb is not None:
                        if f"{os.sep}asyncio{os.sep}" in tb.tb_frame.f_code.co_filename:
                            names.append(tb.tb_frame.f_code.co_name)
                        tb = tb.tb_next
                    if names:
                        inside_the_loop.append(names)
        finally:
            armed[0] = False
            stop.set()
            thread.join()
            signal.signal(signal.SIGINT, previous)
        assert not inside_the_loop, (f"{len(inside_the_loop)} of {interrupts} interrupts unwound "
                                     f"through the event loop ({inside_the_loop[0]})")  # fmt: skip

        def watchdog() -> None:  # frees a hung request (a signal wakes its loop) and says so
            if not finished.wait(10.0):
                hung.append(True)
                os.kill(os.getpid(), signal.SIGINT)

        finished = threading.Event()
        threading.Thread(target=watchdog, daemon=True).start()
        try:
            status = client.call("status")
        except KeyboardInterrupt:
            status = None
        finished.set()
        assert not hung and status is not None, "a request hung after Ctrl-C"
        assert interrupts > 50  # the signals did land inside requests
        stops = client.call("stop")["stops"]
        assert client.wait(stops[0], timeout_s=10.0)["outcome"] == "done"
