"""The service's side of the pipe to the control-loop process (see worker.py for the protocol).

Runs in the server's asyncio event loop: replies resolve futures, snapshots replace the
latest one, and a dead or silent worker turns into a CommunicationError for every caller.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import multiprocessing as mp
import time
from collections.abc import Callable
from typing import Any

from controller.command import Snapshot
from controller.config import Config
from controller.errors import CommunicationError, MotionError
from controller.service import api
from controller.service.worker import worker_main

log = logging.getLogger(__name__)

CALL_TIMEOUT_S = 5.0
SHUTDOWN_TIMEOUT_S = 20.0
STALE_S = 1.0  # a snapshot older than this means the loop process is stuck


class LoopLink:
    def __init__(self, cfg: Config, log_level: str = "INFO", trace_path: str | None = None) -> None:
        self.cfg = cfg
        ctx = mp.get_context("spawn")  # a fresh interpreter: no threads or locks inherited
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=worker_main, args=(cfg, child, log_level, trace_path),
                                name="motiond-loop", daemon=True)  # fmt: skip
        self.proc.start()
        child.close()
        self.snapshot: Snapshot | None = None
        self.snapshot_at = 0.0
        self.error: MotionError | None = None
        self.on_snapshot: Callable[[Snapshot], None] | None = None
        self._ready: asyncio.Future | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None

    # -- receiving -------------------------------------------------------------------------------

    def attach(self) -> None:
        """Start receiving in the running event loop."""
        self._loop = asyncio.get_running_loop()
        self._ready = self._loop.create_future()
        self._loop.add_reader(self.conn.fileno(), self._on_readable)

    def _on_readable(self) -> None:
        try:
            while self.conn.poll():
                self._dispatch(*self.conn.recv())
        except (EOFError, OSError):
            self._fail(CommunicationError("the control-loop process ended"))

    def _dispatch(self, kind: str, payload: Any) -> None:
        if kind == "snapshot":
            self.snapshot = payload
            self.snapshot_at = time.monotonic()
            if self.on_snapshot is not None:
                self.on_snapshot(payload)
        elif kind == "reply":
            rid, ok, result = payload
            future = self._pending.pop(rid, None)
            if future is not None and not future.done():
                if ok:
                    future.set_result(result)
                else:
                    future.set_exception(api.motion_error(*result))
        elif kind == "ready":
            if self._ready is not None and not self._ready.done():
                self._ready.set_result(None)
        elif kind == "fatal":
            code, message = payload
            self._fail(api.motion_error(code, message))

    def _fail(self, err: MotionError) -> None:
        if self.error is None:
            log.error("control loop: %s", err)
            self.error = err
        if self._loop is not None:
            self._loop.remove_reader(self.conn.fileno())
        for future in [*self._pending.values(), self._ready]:
            if future is not None and not future.done():
                future.set_exception(err)
        self._pending.clear()

    # -- asking ----------------------------------------------------------------------------------

    async def wait_ready(self, timeout_s: float) -> None:
        assert self._ready is not None, "attach() first"
        try:
            await asyncio.wait_for(asyncio.shield(self._ready), timeout_s)
        except TimeoutError:
            raise CommunicationError(
                f"the control loop did not start within {timeout_s:g} s"
            ) from None

    def alive(self) -> bool:
        return self.error is None and time.monotonic() - self.snapshot_at < STALE_S

    def now_s(self) -> float:
        return time.monotonic()

    def check(self) -> None:
        if self.error is not None:
            raise self.error
        if not self.alive():
            raise CommunicationError("the control-loop process is not answering")

    async def call(self, name: str, timeout_s: float = CALL_TIMEOUT_S, **kwargs: Any) -> Any:
        self.check()
        assert self._loop is not None
        rid = next(self._ids)
        future = self._loop.create_future()
        self._pending[rid] = future
        try:
            self.conn.send(("call", rid, name, kwargs))
        except (OSError, ValueError) as err:
            self._pending.pop(rid, None)
            raise CommunicationError(f"control-loop process unreachable: {err}") from None
        try:
            return await asyncio.wait_for(future, timeout_s)
        except TimeoutError:
            self._pending.pop(rid, None)
            raise CommunicationError(f"the control loop did not answer {name!r} within "
                                     f"{timeout_s:g} s") from None  # fmt: skip

    async def next_snapshot(self) -> Snapshot:
        """Wait for a snapshot newer than the present one."""
        seen = self.snapshot_at
        while self.snapshot_at == seen:
            self.check()
            await asyncio.sleep(0.002)
        assert self.snapshot is not None
        return self.snapshot

    # -- ending ----------------------------------------------------------------------------------

    async def shutdown(self) -> dict | None:
        """Orderly end: the worker stops the axes and disables the drives, then exits."""
        result = None
        if self.error is None and self.proc.is_alive():
            try:
                result = await self.call("shutdown", timeout_s=SHUTDOWN_TIMEOUT_S)
            except CommunicationError as err:
                log.error("shutdown: %s", err)
        self.close()
        return result

    def close(self) -> None:
        if self._loop is not None and self.error is None:
            self._loop.remove_reader(self.conn.fileno())
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=2.0)
        self.conn.close()
