"""Runs virtual drives on one bus: stepped deterministically or in a real-time thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import can

from controller.config import Config
from controller.drive.registry import simulator_class
from controller.errors import InputError


def state_key(profile: str, node: int) -> str:
    """A virtual drive's name in the state file: its node id for CiA 402 (as the file has
    always said), profile:node for the others (node ids are per profile)."""
    return str(node) if profile == "cia402" else f"{profile}:{node}"


class SimRunner:
    """The virtual drives of every configured axis whose profile has one (the registry's
    ``simulator``; CiA 402's is ``sim.drive.VirtualDrive``), sharing ``bus``.

    ``poll(now_ns)`` handles what is waiting and runs the drives' timers (simulated time);
    ``start()`` does the same from a thread on the monotonic clock (real time).
    """

    def __init__(
        self,
        bus: can.BusABC,
        cfg: Config,
        positions: dict[str, int] | None = None,
        origins: dict[str, float] | None = None,
    ) -> None:
        """``positions``: state key -> counts where each motor stands (0 when not given);
        ``origins``: state key -> the homed frame of a drive that was homed."""
        self.bus = bus
        positions = positions or {}
        self.drives = {}
        self._keys: dict[str, str] = {}
        for axis in cfg.axes:  # each profile's own virtual drive, where it has one
            drive_class = simulator_class(axis.profile)
            if drive_class is not None:
                key = state_key(axis.profile, axis.node_id)
                self._keys[axis.name] = key
                self.drives[axis.name] = drive_class(
                    bus, axis.node_id, cfg.simulator,
                    start_position=positions.get(key, 0))  # fmt: skip
                self.drives[axis.name].origin = (origins or {}).get(key, 0.0)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.clock: Callable[[], int] = time.monotonic_ns

    def positions(self) -> dict[str, int]:
        """state key (``state_key``) -> counts where each motor stands now."""
        return {self._keys[name]: d.position_counts for name, d in self.drives.items()}

    def origins(self) -> dict[str, float]:
        """state key -> the homed frame's origin (0.0: never homed)."""
        return {self._keys[name]: d.origin for name, d in self.drives.items()}

    def poll(self, now_ns: int) -> None:
        for drive in self.drives.values():
            drive.tick(now_ns)
        while (msg := self.bus.recv(0.0)) is not None:
            for drive in self.drives.values():
                drive.handle(msg, now_ns)
        for drive in self.drives.values():
            drive.tick(now_ns)

    def inject(self, axis: str, fault: str) -> None:
        drive = self.drives.get(axis)
        if drive is None:
            raise InputError(f"axis {axis!r} has no embedded virtual drive (it simulates CiA "
                             "402 drives only)")  # fmt: skip
        drive.inject(fault)

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="virtual-drive", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            # Block on the bus (wakes the moment a SYNC arrives), but wake for heartbeats too.
            msg = self.bus.recv(0.005)
            now = self.clock()
            for drive in self.drives.values():
                if msg is not None:
                    drive.handle(msg, now)
                drive.tick(now)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
