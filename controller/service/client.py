"""The client side of motiond's socket API, used by the `motion` CLI."""

from __future__ import annotations

import itertools
import json
import socket
from collections.abc import Iterator
from types import TracebackType
from typing import Any

from controller.errors import CommunicationError
from controller.results import Calls, Status
from controller.service import api

CONNECT_TIMEOUT_S = 2.0


class Client(Calls):
    """One connection to motiond; ``call`` sends a request and returns its result (direct
    mode's ``controller.direct.DirectClient`` answers the same requests the same way)."""

    direct = False

    def __init__(self, path: str, timeout_s: float = 30.0) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        self.sock.settimeout(CONNECT_TIMEOUT_S)
        try:
            self.sock.connect(path)
        except BaseException:
            self.sock.close()
            raise
        self.sock.settimeout(timeout_s)
        self._file = self.sock.makefile("rb")
        self._ids = itertools.count(1)

    def wait_up_to(self, seconds: float) -> None:
        """How long a reply may take from now on (a long command: homing)."""
        self.sock.settimeout(seconds)

    @classmethod
    def if_running(cls, path: str) -> Client | None:
        """A connection if a service listens on ``path``; None if there is none."""
        try:
            return cls(path)
        except (FileNotFoundError, ConnectionRefusedError):
            return None  # no service (or a stale socket): direct mode
        except PermissionError as err:
            raise CommunicationError(
                f"motiond is running ({path}) but this user may not connect: {err.strerror}; "
                "ask to be added to one of its allowed groups"
            ) from None
        except OSError as err:
            raise CommunicationError(f"cannot connect to motiond at {path}: {err}") from None

    def _read(self) -> dict:
        try:
            line = self._file.readline(api.MAX_LINE_BYTES * 16)
        except TimeoutError:
            raise CommunicationError(f"motiond ({self.path}) did not answer in time") from None
        except OSError as err:
            raise CommunicationError(f"lost the connection to motiond: {err}") from None
        if not line:
            raise CommunicationError("motiond closed the connection")
        return json.loads(line)

    def call(self, op: str, **fields: Any) -> Any:
        """Send one request; the result, or the error reply raised as a MotionError."""
        rid = next(self._ids)
        request = {"id": rid, "op": op, **{k: v for k, v in fields.items() if v is not None}}
        try:
            self.sock.sendall((json.dumps(request) + "\n").encode())
        except OSError as err:
            # The service may have refused us and hung up before we spoke: its reply says why.
            try:
                reply = self._read()
            except CommunicationError:
                raise CommunicationError(f"lost the connection to motiond: {err}") from None
        else:
            reply = self._reply(rid)
        if reply.get("ok"):
            return reply.get("result")
        error = reply.get("error") or {}
        raise api.motion_error(error.get("code", "internal"), error.get("message", str(reply)))

    def _reply(self, rid: int) -> dict:
        """The reply to request ``rid``: replies to earlier requests (one whose wait was cut
        short by Ctrl-C) and events are passed over. A reply without an id is the service
        refusing the connection or the line: it is ours too."""
        while True:
            msg = self._read()
            if "event" in msg:
                continue
            if msg.get("id") == rid or msg.get("id") is None:
                return msg

    def events(self, interval_s: float = 0.1) -> Iterator[dict]:
        """Subscribe and yield status snapshots until the connection closes."""
        self.call("subscribe", interval_s=interval_s)
        while True:
            msg = self._read()
            if "event" in msg:
                yield msg["result"]

    def status_events(self, interval_s: float = 0.1) -> Iterator[Status]:
        """``events``, typed."""
        for status in self.events(interval_s):
            yield Status.from_reply(status)

    def close(self) -> None:
        self._file.close()
        self.sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()
