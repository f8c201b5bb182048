"""One controller per CAN bus: an exclusive lock that motiond and direct-mode commands share.

Two masters streaming setpoints to one drive would fight each other, so whoever opens the bus
(the service, or `motion move` in direct mode) first takes ``flock`` on a lock file named after
the bus. The lock lives in ``$MOTION_LOCK_DIR``, else ``/run/lock``, else the temp directory,
and goes away with the process that holds it, even on SIGKILL.

The file is readable and writable by its owner and group only (``LOCK_MODE``): anyone who can
open a file can flock it, so a world-readable lock would let any user keep motiond from
starting by holding a shared lock on it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import tempfile
from pathlib import Path

from controller.config import Config
from controller.errors import CommunicationError


def lock_dir() -> Path:
    env = os.environ.get("MOTION_LOCK_DIR")
    if env:
        return Path(env)
    run_lock = Path("/run/lock")
    if run_lock.is_dir() and os.access(run_lock, os.W_OK):
        return run_lock
    return Path(tempfile.gettempdir())


def lock_path(cfg: Config) -> Path:
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{cfg.bus.interface}-{cfg.bus.channel}")
    return lock_dir() / f"motion-{name}.lock"


LOCK_MODE = 0o660


class BusLock:
    """Held while the bus is ours; ``owner`` says who we are in the lock file."""

    def __init__(self, cfg: Config, owner: str) -> None:
        self.path = lock_path(cfg)
        self._fd: int | None = None
        writable = True
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, LOCK_MODE)
            if os.fstat(fd).st_uid == os.geteuid():  # ours: whatever the umask or an older
                os.fchmod(fd, LOCK_MODE)  # version left, not open to others
        except PermissionError:
            # Left by another user (root, mode 0644): a read-only descriptor locks as well.
            writable = False
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
            except OSError as err:
                raise CommunicationError(
                    f"cannot take the bus lock {self.path}: {err.strerror}; remove the file "
                    "(another user left it) or set $MOTION_LOCK_DIR"
                ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise CommunicationError(
                f"bus {cfg.bus.interface}:{cfg.bus.channel} is in use by {holder} "
                f"(lock {self.path}); only one controller may drive a bus: with motiond "
                "running, `motion` is its client (service.socket must name motiond's socket)"
            ) from None
        if writable:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{owner} (pid {os.getpid()})\n".encode(), 0)
        self._fd = fd
        self._writable = writable

    def release(self) -> None:
        """Give the bus back; safe to call twice."""
        if self._fd is not None:
            if self._writable:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, 0)
            os.close(self._fd)
            self._fd = None
