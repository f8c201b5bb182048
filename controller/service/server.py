"""motiond's Unix-socket server: peers checked, lines framed and bounded, every request answered.

One asyncio event loop serves every client; the control loop runs in its own process. A client
is refused unless SO_PEERCRED says it is root, the service's own user, or a member of one of
``service.allowed_groups``. No request can crash the service: anything unexpected becomes an
"internal" error reply, and the client keeps its connection.

``stop`` and ``status`` always get through: connections are limited in all and per user
(uid), idle ones are dropped, and past the limits a connection may still ask for a stop or the
status and wait for a command (each line at once; anything else closes it). A client that
does not read its replies is cut off at once (its descriptor closed, not left to a flush that
never ends). A jog ends with the connection that started it (a move does not): when the
client hangs up, the jog is stopped under control if it still runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import logging
import os
import pwd
import resource
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path

from controller.command import Snapshot
from controller.config import Config
from controller.errors import CommunicationError
from controller.service import api
from controller.service.link import LoopLink
from controller.service.operations import Operations

log = logging.getLogger(__name__)

MAX_CLIENTS = 512  # connections served in full, in all
MAX_CLIENTS_PER_UID = 64  # ... and per user: one user's idle connections cannot lock out stop
RESERVED_CLIENTS = 64  # past the limits: connections that may send RESERVED_OPS requests
RESERVED_OPS = frozenset({"stop", "quickstop", "status"})  # and a wait for a command
RESERVED_LINE_TIMEOUT_S = 2.0  # such a connection must send each request at once
IDLE_TIMEOUT_S = 60.0  # a client that sends no complete line for this long is dropped
WRITE_TIMEOUT_S = 5.0  # a client that does not read its replies is dropped
LISTEN_BACKLOG = 1024  # quick clients connecting at once wait in it (the kernel caps it)
FD_HEADROOM = 64  # descriptors kept for the service itself (bus, pipe, logs, trace)
STATUS_EVERY_S = 1.0  # systemd STATUS= refresh
SOCKET_MODE = 0o660
LOG_EVERY_S = 10.0  # an error the event loop reports again and again is logged this often


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a Unix socket."""
    creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", creds)
    return pid, uid, gid


def _group_exists(name: str) -> bool:
    try:
        grp.getgrnam(name)
    except KeyError:
        return False
    return True


def peer_refusal(uid: int, gid: int, allowed_groups: tuple[str, ...]) -> str | None:
    """Why this peer may not use the service, or None if it may."""
    if uid == 0 or uid == os.geteuid():
        return None
    try:
        user = pwd.getpwuid(uid).pw_name
        groups = set(os.getgrouplist(user, gid))
    except KeyError:
        user, groups = f"uid {uid}", {gid}
    allowed_gids = set()
    for name in allowed_groups:
        with contextlib.suppress(KeyError):
            allowed_gids.add(grp.getgrnam(name).gr_gid)
    if groups & allowed_gids:
        return None
    return (f"user {user} (uid {uid}) is not in any allowed group "
            f"({', '.join(allowed_groups) or 'none configured'})")  # fmt: skip


def claim_socket_path(path: Path) -> None:
    """Make ``path`` ours: refuse if a live service answers there, remove a stale socket."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() and not path.is_symlink():
        return
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        path.unlink()  # left over from a service that died: ours now
        return
    finally:
        probe.close()
    raise CommunicationError(f"another motiond is already serving on {path}")


def raise_descriptor_limit() -> int:
    """The soft limit of open descriptors raised to the hard one; returns it."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != hard:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
    return soft


class _RateLimitedErrors:
    """The event loop's exception handler: each kind of error (say, accept() failing at the
    descriptor limit) is logged once per LOG_EVERY_S with how often it came meanwhile."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def __call__(self, loop: asyncio.AbstractEventLoop, context: dict) -> None:
        key = str(context.get("message", "?"))
        self._count[key] = self._count.get(key, 0) + 1
        now = time.monotonic()
        if now - self._last.get(key, -LOG_EVERY_S) >= LOG_EVERY_S:
            self._last[key] = now
            n, self._count[key] = self._count[key], 0
            err = context.get("exception")
            log.error("%s%s (%d time(s) in %g s)", key, f": {err!r}" if err else "", n,
                      LOG_EVERY_S)  # fmt: skip


class Server:
    def __init__(self, cfg: Config, link: LoopLink, socket_path: str) -> None:
        self.cfg = cfg
        self.link = link
        self.path = Path(socket_path)
        self.ops = Operations(link)
        self.clients = 0  # open connections, every kind
        self.served = 0  # of them, served in full
        self.reserved = 0  # past the limits, for one RESERVED_OPS request
        self.per_uid: dict[int, int] = {}
        self.max_clients = MAX_CLIENTS
        self.requests = 0
        self.errors = 0
        self._server: asyncio.AbstractServer | None = None
        self._stopping = asyncio.Event()
        self._encoded = b""
        self._encoded_for: Snapshot | None = None

    # -- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        claim_socket_path(self.path)
        # Never run out of descriptors to accept with: the limits stay below what is there.
        room = raise_descriptor_limit() - FD_HEADROOM - RESERVED_CLIENTS
        self.max_clients = max(1, min(MAX_CLIENTS, room))
        asyncio.get_running_loop().set_exception_handler(_RateLimitedErrors())
        old_umask = os.umask(0o117)  # the socket is born 0660, never briefly wider
        try:
            self._server = await asyncio.start_unix_server(
                self._client,
                path=str(self.path),
                limit=api.MAX_LINE_BYTES + 1,
                backlog=LISTEN_BACKLOG,
            )
        finally:
            os.umask(old_umask)
        os.chmod(self.path, SOCKET_MODE)
        self._give_to_group()
        missing = [n for n in self.cfg.service.allowed_groups if not _group_exists(n)]
        if missing:
            log.warning("service.allowed_groups names %s, which no group on this machine has: "
                        "its members cannot be checked (create it, or correct the name)",
                        ", ".join(map(repr, missing)))  # fmt: skip
        log.info("serving on %s", self.path)

    def _give_to_group(self) -> None:
        """Root-run service: let the first allowed group that exists use the socket."""
        if os.geteuid() != 0:
            return  # under systemd the unit's Group= owns it already
        for name in self.cfg.service.allowed_groups:
            try:
                os.chown(self.path, -1, grp.getgrnam(name).gr_gid)
                return
            except (KeyError, OSError):
                continue

    def stop(self) -> None:
        self._stopping.set()

    async def serve_until_stopped(self, on_tick: Callable[[], None]) -> None:
        last_status = 0.0
        while not self._stopping.is_set():
            if self.link.error is not None:
                raise self.link.error  # the loop process is gone: systemd restarts us
            if time.monotonic() - last_status >= STATUS_EVERY_S:
                last_status = time.monotonic()
                on_tick()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), 0.1)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    # -- one client ------------------------------------------------------------------------------

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.clients += 1
        dropped = True  # unless it ends in order: then its descriptor is closed at once
        jogs: list[int] = []  # jogs this connection started: they end with it
        uid: int | None = None
        kind = ""
        try:
            uid, refusal = self._peer(writer)
            if refusal is not None:
                log.warning("refused a client: %s", refusal)
                await self._write(writer, api.reply_error(None, "forbidden", refusal))
                dropped = False
                return
            assert uid is not None
            if self.served >= self.max_clients or self.per_uid.get(uid, 0) >= MAX_CLIENTS_PER_UID:
                if self.reserved >= RESERVED_CLIENTS:
                    await self._write(writer, api.reply_error(
                        None, "communication", f"too many clients (limit {self.max_clients}, "
                        f"{MAX_CLIENTS_PER_UID} per user)"))  # fmt: skip
                    dropped = False
                    return
                kind = "reserved"
                self.reserved += 1
                await self._serve_reserved(reader, writer)
            else:
                kind = "served"
                self.served += 1
                self.per_uid[uid] = self.per_uid.get(uid, 0) + 1
                await self._serve_lines(reader, writer, jogs)
            dropped = False
        except (TimeoutError, ConnectionError, asyncio.IncompleteReadError):
            log.debug("client dropped")  # it went away or stalled: nothing else changes
        except asyncio.CancelledError:
            # The service is stopping (asyncio cancels what still waits): the client is told
            # why, and the handler ends quietly instead of leaving a traceback in the log.
            dropped = False
            with contextlib.suppress(Exception):
                writer.write(api.reply_error(None, "communication", "motiond is stopping"))
        except Exception:
            log.exception("client handler failed")
        finally:
            self.clients -= 1
            if kind == "reserved":
                self.reserved -= 1
            elif kind == "served" and uid is not None:
                self.served -= 1
                self.per_uid[uid] -= 1
                if not self.per_uid[uid]:
                    del self.per_uid[uid]
            with contextlib.suppress(Exception):
                if dropped:
                    writer.transport.abort()  # a flush to a client that does not read: never
                else:
                    writer.close()
            for seq in jogs:
                if not self._stopping.is_set():
                    with contextlib.suppress(Exception):
                        await self.ops.end_jog(seq)

    def _peer(self, writer: asyncio.StreamWriter) -> tuple[int | None, str | None]:
        """(uid, why it may not use the service or None)."""
        sock = writer.get_extra_info("socket")
        try:
            _pid, uid, gid = peer_credentials(sock)
        except OSError as err:
            return None, f"cannot read the peer's credentials: {err}"
        return uid, peer_refusal(uid, gid, self.cfg.service.allowed_groups)

    async def _serve_reserved(self, reader: asyncio.StreamReader,
                              writer: asyncio.StreamWriter) -> None:  # fmt: skip
        """Past the connection limits: stops, quick stops, status and waiting for them, each
        line sent at once; the first other request is refused and the connection closed."""
        while not self._stopping.is_set():
            try:
                line = await asyncio.wait_for(reader.readuntil(b"\n"), RESERVED_LINE_TIMEOUT_S)
            except asyncio.IncompleteReadError:
                return
            try:
                req = api.parse_request(api.decode_line(line))
                reserved = req.op in RESERVED_OPS or (req.op == "wait" and "seq" in req.fields)
            except api.ApiError:
                reserved = False
            if not reserved:
                await self._write(writer, api.reply_error(
                    api.request_id(_json_or_none(line)), "communication",
                    f"too many clients (limit {self.max_clients}, {MAX_CLIENTS_PER_UID} per "
                    f"user): past it only {', '.join(sorted(RESERVED_OPS))} and waiting for "
                    "a command are served"))  # fmt: skip
                return
            reply, _ = await self.handle(line)
            await self._write(writer, reply)

    async def _serve_lines(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                           jogs: list[int]) -> None:  # fmt: skip
        while not self._stopping.is_set():
            try:
                line = await asyncio.wait_for(reader.readuntil(b"\n"), IDLE_TIMEOUT_S)
            except asyncio.LimitOverrunError:
                # Too long to be a request: say so, and hang up (the stream cannot resync).
                await self._write(
                    writer,
                    api.reply_error(
                        None, "too_large", f"request line exceeds {api.MAX_LINE_BYTES} bytes"
                    ),
                )
                return
            except asyncio.IncompleteReadError:
                return  # closed, possibly mid-line: nothing to answer
            if not line.strip():
                continue
            self.requests += 1
            reply, subscribe = await self.handle(line, jogs)
            await self._write(writer, reply)
            if subscribe is not None:
                await self._stream_status(reader, writer, subscribe)
                return

    async def handle(self, line: bytes,
                     jogs: list[int] | None = None) -> tuple[bytes, float | None]:  # fmt: skip
        """The reply to one request line (and a subscription interval, if it subscribed);
        the number of a jog it started goes into ``jogs``."""
        rid = None
        try:
            obj = api.decode_line(line)
            rid = api.request_id(obj)
            req = api.parse_request(obj)
            if req.op == "subscribe":
                interval_s = max(0.02, req.get("interval_s", 0.1))
                return api.reply_ok(rid, {"interval_s": interval_s}), interval_s
            if req.op == "status":  # the hot request: one encoding per snapshot, for all
                return api.reply_ok_encoded(rid, self._status_json()), None
            result = await self.ops.run(req)
            if req.op == "jog" and jogs is not None:
                jogs.append(result["seq"])
            return api.reply_ok(rid, result), None
        except Exception as err:  # every failure is an error reply, never a crash
            self.errors += 1
            code = api.error_code_of(err)
            if code == "internal":
                log.exception("request failed")
                message = f"internal error: {type(err).__name__}: {err}"
            else:
                message = str(err)
            return api.reply_error(rid, code, message), None

    def _status_json(self) -> bytes:
        self.link.check()
        snapshot = self.link.snapshot
        assert snapshot is not None
        if self._encoded_for is not snapshot:
            self._encoded = api.encode(self.ops.status_of(snapshot))
            self._encoded_for = snapshot
        return self._encoded

    async def _stream_status(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                             interval_s: float) -> None:  # fmt: skip
        closed = asyncio.ensure_future(_until_closed(reader))
        try:
            while not closed.done() and not self._stopping.is_set():
                snapshot = self.link.snapshot
                if snapshot is None or not self.link.alive():
                    await self._write(
                        writer,
                        api.reply_error(None, "communication", "the control loop is not answering"),
                    )
                    return
                await self._write(writer, api.event("status", self.ops.status_of(snapshot)))
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(asyncio.shield(closed), interval_s)
        finally:
            closed.cancel()

    @staticmethod
    async def _write(writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(data)
        await asyncio.wait_for(writer.drain(), WRITE_TIMEOUT_S)


def _json_or_none(line: bytes) -> object:
    try:
        return api.decode_line(line)
    except api.ApiError:
        return None


async def _until_closed(reader: asyncio.StreamReader) -> None:
    """Resolves when the client hangs up; what it sends meanwhile is read and dropped."""
    while await reader.read(4096):
        pass
