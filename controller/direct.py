"""Direct mode: the control loop in this process, and the very operations motiond serves
(``service/operations.py``) answering the very requests, over an in-process link instead of
motiond's pipe. The CLI talks to a ``DirectClient`` exactly as it talks to motiond's
``Client``: same requests, same replies, same errors; a library (or a test) talks to a
``LocalClient`` over a session it opened itself.

>>> from controller.clock import SimClock
>>> from controller.config import parse
>>> from controller.machine import Machine
>>> from controller.session import Session
>>> cfg = parse({"bus": {"channel": "doctest-direct"}, "loop": {"realtime": "off"}})
>>> with Session(cfg, clock=SimClock(), enable=False) as s, Machine(s) as m:
...     m.start()
...     client = LocalClient(s, m)
...     _ = client.call("enable")
...     client.wait(client.call("move", target=5.0))["report"]["reached"]
True
"""

from __future__ import annotations

import asyncio
import signal
import threading
from collections.abc import Callable
from types import TracebackType
from typing import Any

import can

from controller.command import Command, Snapshot
from controller.config import Config
from controller.errors import CommunicationError, MotionError
from controller.machine import Machine
from controller.results import Calls
from controller.service import api
from controller.service.operations import Operations
from controller.service.worker import SNAPSHOT_S, Worker
from controller.session import Session

# Signals whose handler (if a Python one) runs once a request has let go of the event loop.
DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class LocalLink:
    """The operations' link to a loop in this process: the worker's calls made directly,
    snapshots taken when asked for (at most every SNAPSHOT_S). On simulated time, waiting
    for the next snapshot runs the loop's cycles meanwhile, here."""

    def __init__(self, session: Session, machine: Machine) -> None:
        self.session = session
        self.cfg = session.cfg
        self.worker = Worker(session, machine)
        self._snapshot: Snapshot | None = None
        self._taken_ns = 0

    @property
    def snapshot(self) -> Snapshot:
        now = self.session.clock.now_ns()
        if self._snapshot is None or now - self._taken_ns >= SNAPSHOT_S * 1e9:
            self._snapshot = self.worker.snapshot()
            self._taken_ns = now
        return self._snapshot

    def check(self) -> None:
        if self.session.error is not None:
            raise CommunicationError(f"control loop died: {self.session.error}")
        if not self.session.running():
            raise CommunicationError("the control loop is not running")

    def alive(self) -> bool:
        return self.session.error is None and self.session.running()

    def now_s(self) -> float:
        return self.session.clock.now_ns() / 1e9

    async def call(self, name: str, timeout_s: float = 0.0, **kwargs: Any) -> Any:
        self.check()
        return self.worker.call(name, kwargs)

    async def next_snapshot(self) -> Snapshot:
        if self.session.simulated:
            self.session.run_until(lambda: False, SNAPSHOT_S)
            await asyncio.sleep(0)  # let other requests' tasks (a program) take their turn
        else:
            await asyncio.sleep(SNAPSHOT_S)
        self._snapshot = None
        return self.snapshot


class LocalClient(Calls):
    """Requests to the operations over a ``LocalLink``, with the replies (or errors) a client
    of motiond gets: ``call(op, **fields)``."""

    direct = True

    def __init__(self, session: Session, machine: Machine) -> None:
        self.session = session
        self.machine = machine
        self.ops = Operations(LocalLink(session, machine))
        self._loop = asyncio.new_event_loop()

    def call(self, op: str, **fields: Any) -> Any:
        """The result of request ``op`` (fields as the API takes them; None ones left out),
        or the MotionError an error reply would carry."""
        obj = {"op": op, **{k: v for k, v in fields.items() if v is not None}}
        try:
            req = api.parse_request(obj)
            if req.op == "subscribe":
                raise api.ApiError("bad_request", "subscribe needs motiond")
            return self._run(req)
        except api.ApiError as err:
            raise api.motion_error(err.code, err.message) from None
        except (MotionError, KeyboardInterrupt):
            raise
        except Exception as err:  # as motiond would answer: an internal error, said
            raise MotionError(f"internal error: {type(err).__name__}: {err}") from err

    def _run(self, req: api.Request) -> Any:
        """Run one request on this client's event loop. A signal the caller handles by raising
        (Ctrl-C, the CLI's SIGTERM and SIGHUP) must not raise inside the event loop, where it
        can lose the wake-up of the very task it would end and leave the loop waiting
        forever: while the request runs it cancels it instead, and the caller's handler runs
        once the loop has let go."""
        caught: list[int] = []
        task: asyncio.Task | None = None

        def deferred(signum: int, _frame: object) -> None:
            caught.append(signum)
            if task is not None:
                self._loop.call_soon_threadsafe(task.cancel)

        previous: dict[int, Callable[[int, Any], Any]] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in DEFERRED_SIGNALS:
                handler = signal.getsignal(signum)
                if callable(handler):
                    previous[signum] = handler
                    signal.signal(signum, deferred)
        try:
            task = self._loop.create_task(self.ops.run(req))
            if caught:  # it came before there was a task to cancel
                task.cancel()
            try:
                return self._loop.run_until_complete(task)
            except asyncio.CancelledError:
                if not caught:
                    raise
                return None
        finally:
            for number, handler in previous.items():
                signal.signal(number, handler)
            if caught:
                previous[caught[0]](caught[0], None)  # the caller's reaction, now

    def wait_up_to(self, seconds: float) -> None:
        """(motiond's client sets its socket's time-out; here nothing waits on a socket)"""

    def wait(self, given: dict, timeout_s: float | None = None) -> dict:
        """``call("wait", seq=...)`` for a command ``call`` gave."""
        return self.call("wait", seq=given["seq"], timeout_s=timeout_s)

    def follow(self, cmd: Command, timeout_s: float | None = None) -> dict:
        """Wait for a command given to the machine directly (the library's way): as `wait`
        answers it, its outcome and report."""
        self.ops.commands[cmd.seq] = cmd
        return self.call("wait", seq=cmd.seq, timeout_s=timeout_s)

    def close(self) -> None:
        """(A program still running in the background is cancelled: its task ends here.)"""
        pending = asyncio.all_tasks(self._loop)
        for task in pending:
            task.cancel()
        if pending:
            self._loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
        self._loop.close()


class DirectClient(LocalClient):
    """Direct mode for the CLI: this process opens the bus (and the embedded simulator),
    brings the drives up to the point where their positions are known (nothing written),
    serves requests as motiond would, and on the way out, whichever it is, stops what moves
    and switches every drive off (``Machine``)."""

    def __init__(self, cfg: Config, trace: can.Listener | None = None) -> None:
        self._session = Session(cfg, trace=trace, enable=False)
        try:
            self._machine = Machine(self._session)
            self._machine.start()
        except BaseException:
            self._shut(None)
            raise
        super().__init__(self._session, self._machine)

    def __enter__(self) -> DirectClient:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self._shut(exc)

    def _shut(self, exc: BaseException | None) -> None:
        try:
            self._machine.__exit__(type(exc) if exc else None, exc, None)
        finally:
            self._session.close()
            if hasattr(self, "_loop"):
                self.close()
