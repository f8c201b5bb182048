"""Worst-case CAN bus load of one control cycle, with bit stuffing."""

from __future__ import annotations

from controller.config import Config


def frame_bits(data_bytes: int) -> int:
    """Worst-case bits of a standard (11-bit id) data frame, stuff bits included.

    44 fixed bits + 8 per data byte; of those, the 34 + 8n bits from SOF to CRC are subject
    to stuffing, worst case one stuff bit per 4 bits after the first; 3 bits interframe space.
    """
    stuffed = 34 + 8 * data_bytes
    return 44 + 8 * data_bytes + (stuffed - 1) // 4 + 3


def bus_load(cfg: Config) -> float:
    """Percent of the bitrate used each cycle: SYNC, RPDO1, TPDO1, TPDO2 (at its rate)."""
    per_axis = frame_bits(8) + frame_bits(6) + frame_bits(8) / cfg.loop.tpdo2_every
    bits = frame_bits(0) + per_axis * len(cfg.axes)
    return 100.0 * bits / (cfg.bus.bitrate * cfg.loop.period_ms / 1000.0)
