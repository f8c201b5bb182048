"""Read, decode and check a trace in one call: what `motion trace` and its tests use."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config import Config
from controller.drive.registry import profile_class
from controller.trace.check import check
from controller.trace.frames import FrameTable, TraceError, read_frames
from controller.trace.series import BusSeries


@dataclass
class TraceReport:
    path: str
    table: FrameTable
    bus: BusSeries
    summary: dict  # what --json prints


def analyse(path: str | Path, cfg: Config, axis_names: list[str] | None = None,
            max_sync_gap_s: float | None = None) -> TraceReport:  # fmt: skip
    """The trace at ``path`` checked against ``cfg``'s axes (or only ``axis_names``)."""
    table = read_frames(path)
    axes = tuple(a for a in cfg.axes if axis_names is None or a.name in axis_names)
    protocols = {a.profile for a in axes}
    if len(protocols) != 1:
        raise TraceError(f"the axes speak {', '.join(sorted(protocols))}: check them one "
                         "protocol at a time (--axis)")  # fmt: skip
    bus = profile_class(protocols.pop()).bus_protocol.decode_trace(table, cfg, axes)
    if not any(s.frames for s in bus.axes.values()):
        nodes = ", ".join(str(a.node_id) for a in axes)
        raise TraceError(f"trace {str(path)!r}: {len(table)} frames, none of them the cyclic "
                         f"frames of node {nodes} (the configured axes): wrong config, or "
                         "another bus?")  # fmt: skip
    summary = check(table, bus, cfg, axes, max_sync_gap_s)
    return TraceReport(str(path), table, bus, summary)
