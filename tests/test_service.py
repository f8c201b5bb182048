"""motiond as systemd runs it: a real subprocess, a test NOTIFY_SOCKET, real Unix-socket clients."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from controller.service import api
from controller.service.client import Client
from tests.conftest import as_nobody

ROOT = Path(__file__).resolve().parents[1]
_channels = itertools.count()


class Notifications:
    """The systemd side of sd_notify: a datagram socket collecting what the service says."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        path.unlink(missing_ok=True)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            for line in data.decode().splitlines():
                self.messages.append((time.monotonic(), line))

    def wait_for(self, prefix: str, timeout_s: float = 20.0, after: float = 0.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for t, line in list(self.messages):
                if t >= after and line.startswith(prefix):
                    return line
            time.sleep(0.02)
        raise AssertionError(f"no {prefix!r} from the service; got {self.messages[-5:]}")

    def count(self, prefix: str, since: float) -> int:
        return sum(1 for t, line in list(self.messages) if t >= since and line.startswith(prefix))

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        self.sock.close()


class Service:
    """A running motiond with its own bus channel, socket directory and notify socket."""

    def __init__(self, workdir: Path, config_text: str | None = None,
                 trace: Path | None = None, enable: bool = True) -> None:  # fmt: skip
        """``enable``: `motion enable` once it is up (motiond leaves the drives off)."""
        self.dir = workdir
        self.socket = workdir / "motiond.sock"
        self.channel = f"svc{os.getpid()}-{next(_channels)}"
        self.config = workdir / "config.toml"
        self.config.write_text(
            (config_text or (ROOT / "config.toml").read_text())
            .replace("/run/motiond/motiond.sock", str(self.socket))
            .replace('channel = "motion0"', f'channel = "{self.channel}"')
        )
        self.notify = Notifications(workdir / "notify.sock")
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify.path), "WATCHDOG_USEC": "400000"}
        extra = ["--trace", str(trace)] if trace else []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "controller.service.main", "--config", str(self.config),
             *extra],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.ready = self.notify.wait_for("READY=1")
        if enable:
            with self.client() as c:
                c.call("enable")

    def client(self) -> Client:
        return Client(str(self.socket))

    def motion(self, *args: str, config: Path | None = None) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(config or self.config)]
        return subprocess.run([*cmd, *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=60)  # fmt: skip

    def stop(self) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=30)
        finally:
            self.notify.close()
        return self.proc.returncode, err


def workdir() -> Path:
    # World-traversable, so the unprivileged-user test reaches the socket's own permissions.
    d = Path(tempfile.mkdtemp(prefix="motiond-test-"))
    d.chmod(0o755)
    return d


@pytest.fixture(scope="module")
def service():
    d = workdir()
    svc = Service(d)
    yield svc
    svc.stop()
    shutil.rmtree(d, ignore_errors=True)


def raw(svc: Service, payload: bytes, timeout_s: float = 10.0) -> list[dict]:
    """Send raw bytes on a fresh connection; the reply lines until the service stops talking."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(svc.socket))
        s.sendall(payload)
        s.shutdown(socket.SHUT_WR)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    return [json.loads(line) for line in data.splitlines()]


# -- systemd -----------------------------------------------------------------------------------


def test_ready_status_and_watchdog_from_the_loop(service: Service) -> None:
    assert service.ready == "READY=1"
    first = service.notify.wait_for("STATUS=x: ")  # with READY=1: the drive is not enabled
    assert "DISABLED at" in first, first
    status = service.notify.wait_for("STATUS=x: READY at")  # every second, once enabled
    assert "loop 2 ms" in status
    t0 = time.monotonic()
    time.sleep(1.0)
    assert service.notify.count("WATCHDOG=1", t0) >= 3  # every WATCHDOG_USEC / 2 = 200 ms
    # A stalled process, the server's or the control loop's, stops the pings (systemd would
    # restart the service); they come again once it runs.
    with service.client() as c:
        loop_pid = c.call("status")["loop"]["pid"]
    assert loop_pid != service.proc.pid  # the loop runs in a process of its own
    for pid in (service.proc.pid, loop_pid):
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(0.1)
            stalled = time.monotonic()
            time.sleep(0.6)
            assert service.notify.count("WATCHDOG=1", stalled) == 0, pid
        finally:
            os.kill(pid, signal.SIGCONT)
        service.notify.wait_for("WATCHDOG=1", 5.0, after=time.monotonic())
    # The drive saw no SYNC for 0.7 s: its own watchdog stopped it, and it stays stopped
    # until reset; nothing moves by itself.
    with service.client() as c:
        axis = c.call("status")["axes"][0]
        assert axis["state"] == "FAULT" and axis["moving"] is False
        assert any("0x8250" in f["message"] for f in axis["faults"]), axis["faults"]
        assert c.call("reset")["axes"][0]["state"] == "OPERATION_ENABLED"


def test_unit_file_verifies() -> None:
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = (ROOT / "systemd" / "motiond.service").read_text()
    for key in ("Type=notify", "WatchdogSec=", "RuntimeDirectory=", "User=", "Group=",
                "Restart=", "LimitRTPRIO=", "NoNewPrivileges=yes", "ProtectSystem="):  # fmt: skip
        assert key in unit, key
    motiond = shutil.which("motiond") or str(Path(sys.executable).parent / "motiond")
    with tempfile.TemporaryDirectory() as d:
        # verify needs ExecStart to exist: point it at this installation's motiond
        path = Path(d) / "motiond.service"
        path.write_text(unit.replace("/opt/motion/.venv/bin/motiond", motiond))
        r = subprocess.run([tool, "verify", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "motiond.service" not in r.stderr, r.stderr  # no warnings about our unit


# -- clients -----------------------------------------------------------------------------------


def test_status_matches_the_documented_shape(service: Service) -> None:
    with service.client() as c:
        status = c.call("status")
    (axis,) = status["axes"]
    assert set(axis) >= {"name", "state", "position", "velocity", "moving", "faults"}
    assert axis["state"] == "OPERATION_ENABLED" and axis["name"] == "x"
    assert set(status["loop"]) >= {"period_ms", "cycles", "missed_deadlines", "lateness_us"}
    assert set(status["loop"]["lateness_us"]) == {"p50", "p99", "max"}
    r = service.motion("status", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["axes"][0]["name"] == "x"
    r = service.motion("status")
    assert r.returncode == 0 and "OPERATION_ENABLED" in r.stdout
    # --watch: a live stream of snapshots (here as JSON lines) until interrupted
    cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(service.config),
           "status", "--watch", "--json", "--interval", "0.05"]  # fmt: skip
    watch = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        lines = [json.loads(watch.stdout.readline()) for _ in range(5)]  # type: ignore[union-attr]
    finally:
        watch.send_signal(signal.SIGINT)
        # Read what it wrote meanwhile: a full pipe nobody drains would block its exit (it
        # took more than 10 s once, on a loaded machine; a 4 s stall did not reproduce it).
        watch.communicate(timeout=10)
        assert watch.returncode == 0
    cycles = [line["loop"]["cycles"] for line in lines]
    assert cycles == sorted(cycles) and cycles[-1] > cycles[0]  # live, not one snapshot


def test_clients_move_wait_and_supersede(service: Service) -> None:
    r = service.motion("move", "12.5", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["final_position"] == pytest.approx(12.5)
    assert report["actual_position"] == pytest.approx(12.5, abs=0.01)
    assert report["faults"] == [] and report["cycles"] > 10
    with service.client() as a, service.client() as b, service.client() as watcher:
        first = a.call("move", target=200.0)
        second = b.call("move", target=-50.0)  # given later: it takes over, from where x is
        waits = [watcher.call("wait", seq=first["seq"], timeout_s=20.0),
                 b.call("wait", seq=second["seq"], timeout_s=20.0)]  # fmt: skip
        assert waits[0]["outcome"] == "superseded"
        assert waits[1]["outcome"] == "done"
        assert waits[1]["report"]["final_position"] == pytest.approx(-50.0)
        assert a.call("status")["axes"][0]["position"] == pytest.approx(-50.0, abs=0.01)
    r = service.motion("move", "5000")  # outside the soft limits: refused, nothing moves
    assert r.returncode == 2 and "soft limits" in r.stderr
    r = service.motion("stop")
    assert r.returncode == 0 and "stopped" in r.stdout
    with service.client() as c:
        start = c.call("status")["axes"][0]["commanded_position"]
    r = service.motion("jog", "20", "--for", "0.3", "--json")
    assert r.returncode == 0, r.stderr
    moved = json.loads(r.stdout)["final_position"] - start
    assert 20 * 0.3 * 0.5 < moved < 20 * 0.3 + 1.0  # ramps up, jogs, stops under control


def test_fault_then_reset_through_the_service(service: Service) -> None:
    with service.client() as c:
        given = c.call("move", target=300.0)
        c.call("inject", fault="emcy")
        result = c.call("wait", seq=given["seq"], timeout_s=10.0)
        assert result["outcome"] == "fault" and "0x4310" in result["fault"]["message"]
        assert c.call("status")["axes"][0]["state"] == "FAULT"
        with pytest.raises(Exception, match="stays in FAULT"):
            c.call("reset")  # the cause persists: the drive refuses
        c.call("inject", fault="clear")
        assert c.call("reset")["axes"][0]["state"] == "OPERATION_ENABLED"
    r = service.motion("move", "0")
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    ("fault", "exit_code", "reason"),
    [("heartbeat_loss", 4, "heartbeat lost"), ("feedback_loss", 4, "feedback lost"),
     ("stall", 3, "following error"), ("emcy", 3, "0x4310")],
)  # fmt: skip
def test_a_waiting_move_exits_with_the_fault_and_reset_recovers(
    service: Service, fault: str, exit_code: int, reason: str
):
    cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(service.config),
           "move", "800"]  # fmt: skip
    mover = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)  # fmt: skip
    with service.client() as c:
        assert c.call("wait", timeout_s=0.0001)["status"]["axes"][0] is not None
        end = time.monotonic() + 20
        while not c.call("status")["axes"][0]["moving"]:
            assert time.monotonic() < end, "the move did not start"
            time.sleep(0.05)
        c.call("inject", fault=fault)
        _, err = mover.communicate(timeout=30)
        assert mover.returncode == exit_code, err
        assert reason in err
        c.call("inject", fault="clear")
        end = time.monotonic() + 20  # the drive is heard again before the reset
        while c.call("status")["axes"][0]["stale"]:
            assert time.monotonic() < end, "the drive stayed silent after the injection ended"
            time.sleep(0.02)
    r = service.motion("reset")
    assert r.returncode == 0, r.stderr
    r = service.motion("move", "0")
    assert r.returncode == 0, r.stderr


def test_after_a_restart_nothing_moves_until_commanded(tmp_path: Path) -> None:
    d = workdir()
    first = Service(d)
    try:
        with first.client() as c:
            c.call("move", target=600.0)
            while c.call("status")["axes"][0]["commanded_position"] < 20.0:  # under way
                time.sleep(0.02)
        loop_pid = first.motion("status", "--json")
        pids = [first.proc.pid, json.loads(loop_pid.stdout)["loop"]["pid"]]
        for pid in pids:  # as systemd does to a service whose watchdog ran out
            os.kill(pid, signal.SIGKILL)
        first.proc.wait(timeout=10)
        first.notify.close()
        trace = tmp_path / "restart.log"
        second = Service(d, trace=trace)
        try:
            time.sleep(1.0)
            with second.client() as c:
                axis = c.call("status")["axes"][0]
            assert axis["axis_state"] == "READY" and axis["moving"] is False
        finally:
            code, err = second.stop()
        assert code == 0, err
        setpoints = [m for m in can.LogReader(str(trace)) if m.arbitration_id == 0x201]
        assert len(setpoints) > 300  # a second and more of cycles, every one of them held
        assert {bytes(m.data) for m in setpoints} == {bytes(setpoints[0].data)}
        assert int.from_bytes(setpoints[0].data[4:], "little", signed=True) == 0
    finally:
        shutil.rmtree(d, ignore_errors=True)


def test_direct_mode_refuses_while_the_service_owns_the_bus(service: Service) -> None:
    other = service.dir / "other.toml"
    other.write_text(
        service.config.read_text().replace(
            str(service.socket), str(service.dir / "nobody-here.sock")
        )
    )
    r = service.motion("move", "3", config=other)
    assert r.returncode == 4 and "in use by motiond" in r.stderr
    # A second service on the same socket (another bus) refuses before touching any drive.
    second = service.dir / "second.toml"
    second.write_text(service.config.read_text().replace(service.channel, "elsewhere"))
    r = subprocess.run([sys.executable, "-m", "controller.service.main", "--config", str(second)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert r.returncode == 4 and "already serving" in r.stderr
    assert "operation enabled" not in r.stderr


# -- hostile input -----------------------------------------------------------------------------

BAD_REQUESTS = [
    (b"not json\n", "bad_request"),
    (b"[1, 2]\n", "bad_request"),
    (b'{"op": "move", "target": NaN}\n', "bad_request"),
    (b'{"op": "move", "target": Infinity}\n', "bad_request"),
    (b'{"op": "move", "target": 1e999}\n', "bad_request"),
    (b'{"op": "move", "target": "10"}\n', "bad_request"),
    (b'{"op": "move", "target": true}\n', "bad_request"),
    (b'{"op": "move"}\n', "bad_request"),
    (b'{"op": "move", "target": 1, "targets": {"x": 1}}\n', "bad_request"),
    (b'{"op": "move", "target": 1, "speed": 3}\n', "bad_request"),
    (b'{"op": "move", "target": 5000}\n', "invalid_input"),
    (b'{"op": "move", "target": 5, "vmax": 1e6}\n', "invalid_input"),
    (b'{"op": "move", "target": 5, "vmax": -1}\n', "bad_request"),
    (b'{"op": "move", "target": 5, "axis": "q"}\n', "invalid_input"),
    (b'{"op": "jog", "velocity": 1e9}\n', "invalid_input"),
    (b'{"op": "launch"}\n', "unknown_op"),
    (b'{"op": 7}\n', "bad_request"),
    (b'{"id": [1], "op": "status"}\n', "bad_request"),
    (b'{"op": "wait", "seq": 999999999}\n', "invalid_input"),
    (b'{"op": "inject", "fault": "meltdown"}\n', "invalid_input"),
    (b"\xff\xfe\x00garbage\n", "bad_request"),
    (b"[" * 100_000 + b"\n", "too_large"),
]


def test_hostile_requests_get_error_replies_and_change_nothing(service: Service) -> None:
    with service.client() as c:
        before = c.call("status")["axes"][0]
    for payload, code in BAD_REQUESTS:
        replies = raw(service, payload)
        assert len(replies) == 1, (payload[:40], replies)
        assert replies[0]["ok"] is False, payload[:40]
        assert replies[0]["error"]["code"] == code, (payload[:40], replies[0])
    # Many requests on one connection, ids echoed; a deep JSON bomb within the size limit.
    lines = b"".join(b'{"id": %d, "op": "nope"}\n' % i for i in range(50))
    replies = raw(service, lines + b"[" * 30_000 + b"\n")
    assert [r["id"] for r in replies[:50]] == list(range(50))
    assert replies[-1]["error"]["code"] == "bad_request"
    # A client that never finishes its line holds only its own connection.
    slow = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    slow.connect(str(service.socket))
    slow.sendall(b'{"op": "move", "target": 3')
    with service.client() as c:
        after = c.call("status")["axes"][0]
    slow.close()
    assert after["axis_state"] == before["axis_state"] == "READY"
    assert after["commanded_position"] == before["commanded_position"]
    assert service.proc.poll() is None


def test_an_unprivileged_user_is_refused(service: Service) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to fork a process as nobody")
    assert service.socket.stat().st_mode & 0o777 == 0o660

    def try_service(path: str) -> str:
        def action() -> str:
            with Client(path, timeout_s=5.0) as c:
                c.call("move", target=1.0)
            return "accepted"

        return as_nobody(action)

    # The socket's mode keeps nobody out; were it opened to all, SO_PEERCRED still would.
    assert "PermissionError" in try_service(str(service.socket))
    os.chmod(service.socket, 0o666)
    try:
        assert "not in any allowed group" in try_service(str(service.socket))
    finally:
        os.chmod(service.socket, 0o660)
    with service.client() as c:
        assert c.call("status")["axes"][0]["moving"] is False  # nothing moved


def test_api_parse_table() -> None:
    assert api.parse_request({"id": "a", "op": "move", "target": 3}).fields == {"target": 3.0}
    assert api.parse_request({"op": "wait", "seq": 7}).fields == {"seq": 7}
    for obj, text in [({"op": "move", "target": 2**2000}, "finite"),
                      ({"op": "jog"}, "needs field 'velocity'"),
                      ({"op": "stop", "quick": 1}, "true or false"),
                      ({"op": "move", "target": 1, "axis": "x" * 100}, "1..64")]:  # fmt: skip
        with pytest.raises(api.ApiError, match=text):
            api.parse_request(obj)
    assert json.loads(api.reply_ok(1, {"p": float("nan")}))["result"] == {"p": None}


# -- shutdown ----------------------------------------------------------------------------------


def test_sigterm_stops_the_moving_axis_and_exits_0() -> None:
    d = workdir()
    svc = Service(d)
    try:
        with svc.client() as c:
            c.call("move", target=900.0)  # 9 s at 100 mm/s: still moving when SIGTERM comes
            while (where := c.call("status")["axes"][0])["commanded_position"] < 50.0:
                time.sleep(0.02)  # under way, at full speed
            assert where["moving"] is True
        code, err = svc.stop()
        assert code == 0, err
        assert "DISABLED" in err.splitlines()[-1]  # stopped, then disabled
        assert not svc.socket.exists()
        stopped_at = float(err.splitlines()[-1].split(" at ")[1].split()[0])
        # A jerk-limited stop from 100 mm/s (about 10 mm), not the target.
        assert where["commanded_position"] < stopped_at < 300.0
        assert any(line.startswith("STOPPING=1") for _, line in svc.notify.messages)
    finally:
        if svc.proc.poll() is None:
            svc.proc.kill()
        shutil.rmtree(d, ignore_errors=True)


# -- the API, fuzzed ---------------------------------------------------------------------------

API_FUZZ_EXAMPLES = 800  # bench/fuzz_api.py runs 10,000
MOTION_OPS = {
    "move",
    "jog",
    "stop",
    "quickstop",
    "enable",
    "disable",
    "reset",
    "inject",
    "home",
    "run",
    "override",
    "pause",
    "resume",
}

_json = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.text(max_size=20)
    | st.floats(allow_nan=False, allow_infinity=False),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12,
)  # fmt: skip
_field = st.sampled_from(
    [
        "id",
        "op",
        "axis",
        "target",
        "targets",
        "relative",
        "vmax",
        "velocity",
        "quick",
        "seq",
        "timeout_s",
        "fault",
        "interval_s",
        "x",
    ]
)
_op = st.sampled_from(sorted(api.OPS)) | st.text(max_size=12)
_request = st.fixed_dictionaries({"op": _op}, optional={"id": _json}).flatmap(
    lambda base: st.dictionaries(_field, _json, max_size=4).map(lambda extra: {**base, **extra})
)  # fmt: skip
_valid_lines = st.sampled_from(
    [
        b'{"id": 1, "op": "move", "target": 12.5}',
        b'{"op": "jog", "velocity": -3, "axis": "x"}',
        b'{"op": "wait", "seq": 3, "timeout_s": 0.01}',
    ]
)


@st.composite
def hostile_lines(draw) -> bytes:
    kind = draw(st.sampled_from(["json", "raw", "truncated", "mutated", "constant"]))
    if kind == "json":
        return json.dumps(draw(_request)).encode()
    if kind == "raw":
        return draw(st.binary(max_size=300))
    line = draw(_valid_lines)
    if kind == "truncated":
        return line[: draw(st.integers(0, len(line) - 1))]
    if kind == "constant":
        return line.replace(b"12.5", draw(st.sampled_from([b"NaN", b"Infinity", b"-Infinity",
                                                           b"1e400", b"9" * 5000])))  # fmt: skip
    data = bytearray(line)
    for _ in range(draw(st.integers(1, 4))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return bytes(data)


def _legitimate(line: bytes) -> bool:
    """A line that is a valid motion command (or a subscription) is not hostile: skipped."""
    try:
        req = api.parse_request(api.decode_line(line))
    except api.ApiError:
        return False
    return req.op in MOTION_OPS or req.op == "subscribe"


def fuzz_api(service: Service, examples: int, seed_value: int = 20261213) -> dict[str, int]:
    """Send ``examples`` hostile lines on one connection; every one must get an error reply
    (or, for a valid read-only request, a result); nothing may move. Returns the counts."""
    with service.client() as c:
        before = c.call("status")["axes"][0]
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(10.0)
    sock.connect(str(service.socket))
    replies = sock.makefile("rb")
    counts = {"sent": 0, "errors": 0}

    @seed(seed_value)
    @settings(max_examples=examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(hostile_lines())
    def one(line: bytes) -> None:
        line = line.replace(b"\n", b" ").replace(b"\r", b" ")
        if not line.strip() or _legitimate(line):
            return
        sock.sendall(line + b"\n")
        reply = json.loads(replies.readline())
        counts["sent"] += 1
        if reply["ok"]:  # only a valid read-only request may succeed (scan only reads)
            assert api.parse_request(api.decode_line(line)).op in ("status", "wait", "scan"), line
        else:
            counts["errors"] += 1
            assert reply["error"]["code"] in api.EXIT_CODES and reply["error"]["message"]

    try:
        one()
    finally:
        sock.close()
    assert service.proc.poll() is None  # the service lives on
    with service.client() as c:
        after = c.call("status")["axes"][0]
    assert after["axis_state"] == before["axis_state"] and after["moving"] is False
    assert after["commanded_position"] == before["commanded_position"]  # nothing moved
    return counts


def test_api_fuzz_every_request_answered_nothing_moves(service: Service) -> None:
    counts = fuzz_api(service, API_FUZZ_EXAMPLES)
    assert counts["sent"] > API_FUZZ_EXAMPLES // 2 and counts["errors"] > counts["sent"] // 2
