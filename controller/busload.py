"""Worst-case CAN bus load of the control cycle, with bit stuffing, and what to do about it.

The periodic frames come from each drive profile (``cyclic_load``); for CiA 402: one SYNC
and the master's heartbeat for all drives, per axis RPDO1 (setpoint), TPDO1 (status,
position), TPDO2 (velocity, following error) every ``loop.tpdo2_every`` cycles and the drive's
heartbeat at its rate. What is not periodic (a controlword change, EMCY, SDO at start-up) is
left out. Above 100% the cycle cannot fit on the wire: start-up refuses, naming what to
change. python-can's ``virtual`` bus has no bandwidth, so there it only warns.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from controller.config import Config
from controller.drive.registry import profile_class
from controller.errors import InputError

log = logging.getLogger(__name__)

WARN_PERCENT = 70.0
LIMIT_PERCENT = 100.0


def frame_bits(data_bytes: int) -> int:
    """Worst-case bits of a standard (11-bit id) data frame on the wire, stuff bits included.

    44 fixed bits + 8 per data byte; of those, the 34 + 8n bits from SOF to the end of the CRC
    are stuffed, worst case one stuff bit per 4 bits after the first; plus 3 bits of
    interframe space. 8 bytes: 135 bits.
    """
    stuffed = 34 + 8 * data_bytes
    return 44 + 8 * data_bytes + (stuffed - 1) // 4 + 3


@dataclass(frozen=True)
class BusLoad:
    bits_per_cycle: float
    percent: float
    frames: tuple[tuple[str, float, int], ...]  # (frame, per cycle, bits each)

    @property
    def verdict(self) -> str | None:
        """None when comfortable; else a sentence naming what to change."""
        if self.percent <= WARN_PERCENT:
            return None
        level = "exceeds the bus" if self.percent > LIMIT_PERCENT else "is above 70%"
        return (f"bus load {self.percent:.0f}% {level}: lengthen loop.period_ms, raise "
                "bus.bitrate, send TPDO2 less often (loop.tpdo2_every) or put fewer axes "
                "on this bus")  # fmt: skip


def bus_load(cfg: Config) -> BusLoad:
    counts: dict[str, float] = {}
    lengths: dict[str, int] = {}
    for name in dict.fromkeys(a.profile for a in cfg.axes):
        profile = profile_class(name)
        frames = profile.bus_protocol.cyclic_load(cfg, cfg.axes)
        for axis in cfg.axes:
            if axis.profile == name:
                frames += profile.cyclic_load(axis, cfg)
        for frame, per_cycle, data_bytes in frames:
            counts[frame] = counts.get(frame, 0.0) + per_cycle
            lengths[frame] = data_bytes
    table = tuple((frame, counts[frame], frame_bits(lengths[frame])) for frame in counts)
    bits = sum(count * each for _, count, each in table)
    percent = 100.0 * bits / (cfg.bus.bitrate * cfg.loop.period_ms / 1000.0)
    return BusLoad(bits, percent, table)


def check_bus_load(cfg: Config) -> BusLoad:
    """Refuse (InputError) a configuration whose cycle does not fit on a real bus."""
    load = bus_load(cfg)
    if load.verdict is not None:
        if load.percent > LIMIT_PERCENT and cfg.bus.interface != "virtual":
            raise InputError(load.verdict)
        log.warning("%s%s", load.verdict, " (virtual bus: no bandwidth limit, going on)"
                    if load.percent > LIMIT_PERCENT else "")  # fmt: skip
    return load
