"""Shared fixtures: a controller session against the embedded virtual drive on simulated time."""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import tempfile

import pytest

from controller.clock import SimClock
from controller.config import Config, parse
from controller.session import Session

_channels = itertools.count()

# The embedded drives keep their positions between commands in a state file (sim/state.py):
# the suite keeps its own, fresh each run, for every command it starts.
os.environ["MOTION_STATE_DIR"] = tempfile.mkdtemp(prefix="motion-state-")
# The bus locks too (each test's bus has a name of its own): not one file per test left in
# /run/lock. Both go with the run.
os.environ["MOTION_LOCK_DIR"] = tempfile.mkdtemp(prefix="motion-locks-")
# A suite started in the background by a shell without job control inherits SIGINT ignored,
# and so does every command it starts (Python installs its Ctrl-C handler only where SIGINT
# is not ignored): `motion status --watch` would then never see the tests' Ctrl-C. The suite
# takes Ctrl-C back, for itself and its children, as from a terminal.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_sessionfinish(session, exitstatus) -> None:
    for name in ("MOTION_STATE_DIR", "MOTION_LOCK_DIR"):
        if os.environ.get(name):
            shutil.rmtree(os.environ[name], ignore_errors=True)


def make_config(**axis: object) -> Config:
    """The default config on a private virtual channel (tests run in parallel safely)."""
    return make_multi_config(axis)


def make_multi_config(*axes: dict, **sections: dict) -> Config:
    """The default config with these [[axis]] tables, on a private virtual channel."""
    raw: dict = {"bus": {"channel": f"test{next(_channels)}"}, "axis": list(axes),
                 "loop": {"realtime": "off"}}  # fmt: skip
    for name, table in sections.items():
        raw[name] = {**raw.get(name, {}), **table}
    return parse(raw)


@pytest.fixture
def session():
    clock = SimClock()
    with Session(make_config(), clock=clock) as s:
        assert s.run_until(s.ready, 5.0), s.axis().faults
        yield s


def as_nobody(action) -> str:
    """What ``action()`` returns (or the exception it raised, as "Type: message") when run
    in a forked child that has become the user nobody (needs root)."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: become nobody, act, report
        try:
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            try:
                result = action()
            except Exception as err:
                result = f"{type(err).__name__}: {err}"
            os.write(write, str(result).encode())
        finally:
            os._exit(0)
    os.close(write)
    os.waitpid(pid, 0)
    with os.fdopen(read) as f:
        return f.read()
