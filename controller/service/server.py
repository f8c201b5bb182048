"""motiond's Unix-socket server: peers checked, lines framed and bounded, every request answered.

One asyncio event loop serves every client; the control loop runs in its own thread. A client
is refused unless SO_PEERCRED says it is root, the service's own user, or a member of one of
``service.allowed_groups``. No request can crash the service: anything unexpected becomes an
"internal" error reply, and the client keeps its connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import logging
import os
import pwd
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path

from controller.config import Config
from controller.errors import CommunicationError
from controller.service import api
from controller.service.link import LoopLink
from controller.service.operations import Operations

log = logging.getLogger(__name__)

MAX_CLIENTS = 256
IDLE_TIMEOUT_S = 120.0  # a client that sends no complete line for this long is dropped
WRITE_TIMEOUT_S = 5.0  # a client that does not read its replies is dropped
STATUS_EVERY_S = 1.0  # systemd STATUS= refresh
SOCKET_MODE = 0o660


def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process at the other end of a Unix socket."""
    creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    pid, uid, gid = struct.unpack("3i", creds)
    return pid, uid, gid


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


class Server:
    def __init__(self, cfg: Config, link: LoopLink, socket_path: str) -> None:
        self.cfg = cfg
        self.link = link
        self.path = Path(socket_path)
        self.ops = Operations(link)
        self.clients = 0
        self.requests = 0
        self.errors = 0
        self._server: asyncio.AbstractServer | None = None
        self._stopping = asyncio.Event()
        self._encoded = b""
        self._encoded_for: dict | None = None

    # -- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        claim_socket_path(self.path)
        old_umask = os.umask(0o117)  # the socket is born 0660, never briefly wider
        try:
            self._server = await asyncio.start_unix_server(
                self._client, path=str(self.path), limit=api.MAX_LINE_BYTES + 1
            )
        finally:
            os.umask(old_umask)
        os.chmod(self.path, SOCKET_MODE)
        self._give_to_group()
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
        try:
            refusal = self._refusal(writer)
            if refusal is not None:
                log.warning("refused a client: %s", refusal)
                await self._write(writer, api.reply_error(None, "forbidden", refusal))
                return
            await self._serve_lines(reader, writer)
        except (TimeoutError, ConnectionError, asyncio.IncompleteReadError):
            log.debug("client dropped")  # it went away or stalled: nothing else changes
        except asyncio.CancelledError:
            # The service is stopping (asyncio cancels what still waits): the client is told
            # why, and the handler ends quietly instead of leaving a traceback in the log.
            with contextlib.suppress(Exception):
                writer.write(api.reply_error(None, "communication", "motiond is stopping"))
        except Exception:
            log.exception("client handler failed")
        finally:
            self.clients -= 1
            with contextlib.suppress(Exception):
                writer.close()

    def _refusal(self, writer: asyncio.StreamWriter) -> str | None:
        if self.clients > MAX_CLIENTS:
            return f"too many clients (limit {MAX_CLIENTS})"
        sock = writer.get_extra_info("socket")
        try:
            _pid, uid, gid = peer_credentials(sock)
        except OSError as err:
            return f"cannot read the peer's credentials: {err}"
        return peer_refusal(uid, gid, self.cfg.service.allowed_groups)

    async def _serve_lines(self, reader: asyncio.StreamReader,
                           writer: asyncio.StreamWriter) -> None:  # fmt: skip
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
            reply, subscribe = await self.handle(line)
            await self._write(writer, reply)
            if subscribe is not None:
                await self._stream_status(reader, writer, subscribe)
                return

    async def handle(self, line: bytes) -> tuple[bytes, float | None]:
        """The reply to one request line (and a subscription interval, if it subscribed)."""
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
            self._encoded = api.encode(snapshot["status"])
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
                await self._write(writer, api.event("status", snapshot["status"]))
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(asyncio.shield(closed), interval_s)
        finally:
            closed.cancel()

    @staticmethod
    async def _write(writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(data)
        await asyncio.wait_for(writer.drain(), WRITE_TIMEOUT_S)


async def _until_closed(reader: asyncio.StreamReader) -> None:
    """Resolves when the client hangs up; what it sends meanwhile is read and dropped."""
    while await reader.read(4096):
        pass
