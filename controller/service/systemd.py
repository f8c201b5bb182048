"""systemd notification (sd_notify): READY, STATUS and the watchdog, without libsystemd.

The protocol is one datagram per message to ``$NOTIFY_SOCKET`` (a path, or an abstract socket
name starting with "@"). Without ``$NOTIFY_SOCKET`` (not run by systemd) every call is a no-op.
The watchdog is fed from the control loop itself, so a stalled loop stops the pings and
systemd restarts the service after ``WatchdogSec``.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._sock: socket.socket | None = None
        address = env.get("NOTIFY_SOCKET", "")
        if address:
            if address.startswith("@"):
                address = "\0" + address[1:]
            try:
                sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                sock.connect(address)
                sock.setblocking(False)  # never stall the control loop on a full queue
                self._sock = sock
            except OSError as err:
                log.warning("cannot reach NOTIFY_SOCKET %r: %s", address, err)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        # Ping at half the watchdog interval, as sd_watchdog_enabled(3) recommends.
        self.watchdog_interval_ns = int(usec) * 1000 // 2 if usec.isdigit() and mine else 0
        self._last_ping_ns = 0

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, *lines: str) -> None:
        if self._sock is None:
            return
        try:
            self._sock.send("\n".join(lines).encode())
        except OSError as err:  # systemd busy or gone: never fatal
            log.debug("sd_notify failed: %s", err)

    def ready(self, status: str) -> None:
        self.notify("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        self.notify(f"STATUS={status}")

    def stopping(self, status: str) -> None:
        self.notify("STOPPING=1", f"STATUS={status}")

    def watchdog(self, now_ns: int) -> None:
        """Called every cycle; pings when half the watchdog interval has passed."""
        if self.watchdog_interval_ns and now_ns - self._last_ping_ns >= self.watchdog_interval_ns:
            self._last_ping_ns = now_ns
            self.notify("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
