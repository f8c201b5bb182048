"""motiond's server under misuse (issue 23, items 5, 7 and 8): a jog ends with its owner and on
its own time, `stop` and `status` get through whatever other clients do, and nobody outside
the allowed groups can hold the bus lock. A real service, real sockets, a real CLI."""

from __future__ import annotations

import json
import os
import select
import shutil
import socket
import subprocess
import sys
import time

import pytest

from controller.buslock import LOCK_MODE, lock_path
from controller.config import load
from controller.service.server import MAX_CLIENTS_PER_UID
from tests.conftest import as_nobody
from tests.test_service import ROOT, Service, workdir


@pytest.fixture(scope="module")
def service():
    d = workdir()
    svc = Service(d)
    yield svc
    svc.stop()
    shutil.rmtree(d, ignore_errors=True)


def _axis(svc: Service) -> dict:
    with svc.client() as c:
        return c.call("status")["axes"][0]


def _until(done, timeout_s: float = 20.0) -> float:
    """Seconds until ``done()``; fails after ``timeout_s``."""
    t0 = time.monotonic()
    while not done():
        assert time.monotonic() - t0 < timeout_s, "timed out"
        time.sleep(0.02)
    return time.monotonic() - t0


def _request(sock: socket.socket, line: dict) -> dict:
    sock.sendall(json.dumps(line).encode() + b"\n")
    data = b""
    while not data.endswith(b"\n"):
        chunk = sock.recv(65536)
        assert chunk, "the service hung up"
        data += chunk
    return json.loads(data.splitlines()[0])


def _connect(svc: Service) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10.0)
    s.connect(str(svc.socket))
    return s


def test_a_jog_for_a_time_is_ended_by_the_service(service: Service) -> None:
    with service.client() as c:
        given = c.call("jog", velocity=20.0, for_s=0.5)
        result = c.call("wait", seq=given["seq"], timeout_s=20.0)  # nobody stops it but the axis
    assert result["outcome"] == "done", result
    report = result["report"]
    assert 0.5 <= report["ran_s"] < 1.5 and report["planned_duration_s"] == 0.5
    assert not _axis(service)["moving"]


def test_a_killed_jog_client_does_not_leave_the_axis_jogging(service: Service) -> None:
    """The issue's break: SIGKILL of `motion jog --for 2 -- -50` at 0.7 s kept the axis
    jogging until `motion stop`. Its connection's end now stops it under control."""
    cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(service.config),
           "jog", "--for", "2", "--", "-50"]  # fmt: skip
    start = _axis(service)["commanded_position"]
    jog = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _until(lambda: _axis(service)["commanded_position"] < start - 10.0)  # well under way
    jog.kill()
    jog.wait(timeout=10)
    killed_at = time.monotonic()
    _until(lambda: not _axis(service)["moving"], 10.0)
    assert time.monotonic() - killed_at < 1.7  # stopped at once, not at the end of its time
    assert _axis(service)["axis_state"] == "READY"


def test_a_move_outlives_the_connection_that_gave_it(service: Service) -> None:
    with _connect(service) as s:
        start = _axis(service)["position"]
        reply = _request(s, {"id": 1, "op": "move", "target": 10.0, "relative": True})
        assert reply["ok"], reply
    with service.client() as c:  # (the connection is gone; the move goes on)
        result = c.call("wait", seq=reply["result"]["seq"], timeout_s=20.0)
    assert result["outcome"] == "done"
    assert result["report"]["final_position"] == pytest.approx(start + 10.0, abs=1e-3)


def test_stop_and_status_get_through_a_flood_of_idle_connections(service: Service) -> None:
    """The issue's lockout: 256 idle connections made `motion stop` fail 'too many clients'
    for two minutes. Past the limits a connection may still ask for a stop or the status."""
    idle = [_served(service) for _ in range(MAX_CLIENTS_PER_UID)]
    try:
        assert _count_refused(service) == 1  # every place of this user taken
        with service.client() as c:  # past the limit: status and stop only
            assert c.call("status")["axes"][0]["name"] == "x"
        r = service.motion("stop")
        assert r.returncode == 0, r.stderr
        with _connect(service) as s:
            refused = _request(s, {"id": 7, "op": "move", "target": 1.0})
        assert not refused["ok"] and "too many clients" in refused["error"]["message"]
        assert refused["id"] == 7 and "stop" in refused["error"]["message"]
    finally:
        for s in idle:
            s.close()
    r = service.motion("move", "0")  # the places are free again
    assert r.returncode == 0, r.stderr


def test_a_subscriber_that_never_reads_is_cut_off(service: Service) -> None:
    """It was dropped but its descriptor never closed (the flush it waited for never came):
    now, once its replies back up for WRITE_TIMEOUT_S, the service closes its end, though
    the client never read a byte."""
    deaf = _connect(service)
    deaf.sendall(b'{"id": 1, "op": "subscribe", "interval_s": 0.02}\n')
    since = time.monotonic()

    def dropped() -> bool:  # systemd's STATUS= line counts the clients, every second
        return any(t > since + 2.0 and line.endswith("; 0 clients")
                   for t, line in list(service.notify.messages))  # fmt: skip

    _until(dropped, 60.0)
    poller = select.poll()  # still unread: the service's end is closed all the same
    poller.register(deaf, select.POLLRDHUP)
    assert poller.poll(5000), "the service kept the connection open"
    deaf.close()
    with service.client() as c:
        assert c.call("status")["axes"][0]["name"] == "x"


def _served(svc: Service) -> socket.socket:
    """A connection the service serves in full, then left idle. An earlier test's connection
    holds its place until the service has read its end (a few event-loop turns after the
    client closed it, longer on a loaded machine): until then this one may be one of those
    past the limit, so it is tried again."""
    for _ in range(500):
        s = _connect(svc)
        if _request(s, {"id": 1, "op": "wait", "timeout_s": 0.001})["ok"]:
            return s
        s.close()
        time.sleep(0.02)
    raise AssertionError("no connection was served in full for 10 s")


def _count_refused(svc: Service) -> int:
    """1 if a new connection is refused a move now (the limit is reached), else 0."""
    with _connect(svc) as s:
        reply = _request(s, {"id": 1, "op": "wait", "timeout_s": 0.001})
    return int(not reply["ok"])


def test_quick_clients_are_not_turned_away_by_the_backlog(service: Service) -> None:
    """200 clients connecting at once with non-blocking connects: none gets EAGAIN."""
    socks = []
    try:
        for _ in range(200):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.setblocking(False)
            s.connect(str(service.socket))  # raises BlockingIOError if the backlog is full
            socks.append(s)
    finally:
        for s in socks:
            s.close()


def test_nobody_outside_the_groups_can_hold_the_bus_lock(service: Service) -> None:
    if os.geteuid() != 0:
        pytest.skip("needs root to become another user")
    path = lock_path(load(str(service.config)))
    assert path.stat().st_mode & 0o777 == LOCK_MODE
    result = as_nobody(lambda: open(path).close())  # what a flock would need first
    assert result.startswith("PermissionError"), result
