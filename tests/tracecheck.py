"""What really went on the bus, read back from frames (a recorder's, or a can.Logger file read
with python-can and decoded with the DBC through cantools): the checks the safety tests make."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import can

from controller.drive.cia402 import PowerState, decode_statusword
from controller.drive.wire import Wire


def read(path: str | Path) -> list[can.Message]:
    return list(can.LogReader(str(path)))


def _decoded(frames: Iterable[can.Message], nodes: list[int]):
    wire = Wire(nodes)
    for msg in frames:
        if msg.is_error_frame:
            continue
        try:
            d = wire.decode(msg)
        except ValueError:
            continue
        if d is not None:
            yield d


def controlwords(frames: Iterable[can.Message], node: int = 1) -> list[int]:
    """Every controlword sent to ``node``, in order."""
    return [sig["Controlword"] for name, n, sig in _decoded(frames, [node])
            if name == "RPDO2" and n == node]  # fmt: skip


def max_setpoint_step(frames: Iterable[can.Message], node: int = 1) -> tuple[int, int]:
    """(setpoints sent, the largest step between consecutive ones the drive followed): both
    sent while its last statusword said OPERATION_ENABLED (in any other state a drive ignores
    the setpoint, and the controller's follows the motor)."""
    state = PowerState.UNKNOWN
    last: int | None = None
    sent = worst = 0
    for name, n, sig in _decoded(frames, [node]):
        if n != node:
            continue
        if name == "TPDO1":
            state = decode_statusword(sig["Statusword"])
        elif name == "RPDO1":
            sent += 1
            target = sig["TargetPosition"]
            if state is PowerState.OPERATION_ENABLED:
                if last is not None:
                    worst = max(worst, abs(target - last))
                last = target
            else:
                last = None
    return sent, worst
