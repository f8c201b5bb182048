"""A trace decoded as CiA 402 CSP (the DBC's frames): per axis the RPDO1 setpoints, the TPDO1
statusword and position, the TPDO2 following error, heartbeats, EMCY, controlwords and NMT;
for the bus, the SYNC times. Columns are unpacked with numpy dtypes built from the DBC's own
layouts, so a 60 s three-axis trace decodes in milliseconds.
"""

from __future__ import annotations

import numpy as np
from cantools.database.can import Message

from controller.config import AxisConfig
from controller.drive.cia402 import STATUS_PATTERNS, PowerState
from controller.drive.emcy import emcy_text
from controller.drive.nmt import NmtCommand, nmt_state_name
from controller.drive.wire import Wire
from controller.trace.frames import FrameTable
from controller.trace.series import AxisSeries, BusSeries, Event


def _dtype(message: Message) -> np.dtype:
    """A packed little-endian structured dtype of ``message``'s byte-aligned integer signals
    of 8, 16, 32 or 64 bits (others, like EMCY's 40-bit manufacturer data, are left out)."""
    names, formats, offsets = [], [], []
    for sig in message.signals:
        if sig.byte_order != "little_endian" or sig.start % 8 or sig.length not in (8, 16, 32, 64):
            continue
        names.append(sig.name)
        formats.append(f"<{'i' if sig.is_signed else 'u'}{sig.length // 8}")
        offsets.append(sig.start // 8)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": message.length})  # fmt: skip


def power_states(statuswords: np.ndarray) -> np.ndarray:
    """The CiA 402 state of each statusword, as indices into ``list(PowerState)``."""
    order = list(PowerState)
    out = np.full(statuswords.shape, order.index(PowerState.UNKNOWN), dtype=np.int8)
    decided = np.zeros(statuswords.shape, dtype=bool)
    for mask, value, state in STATUS_PATTERNS:
        hit = ~decided & ((statuswords & mask) == value)
        out[hit] = order.index(state)
        decided |= hit
    return out


def decode(table: FrameTable, axes: tuple[AxisConfig, ...]) -> BusSeries:
    wire = Wire([a.node_id for a in axes])
    known = 0
    malformed = 0

    def pick(name: str, node: int = 1) -> tuple[np.ndarray, np.ndarray]:
        nonlocal known, malformed
        message = wire.messages[name]
        good, bad = table.select(wire.cob_id(name, node), message.length)
        known += good.size
        malformed += bad.size
        return good, table.fields(good, _dtype(message)) if good.size else np.zeros(0)

    sync_id = wire.cob_id("SYNC", 0)
    sync = np.flatnonzero(
        (table.can_id == sync_id) & ~table.extended & table.usable & (table.length <= 1)
    )  # fmt: skip  (a SYNC may carry a counter)
    known += sync.size
    malformed += int(np.count_nonzero((table.can_id == sync_id) & (table.length > 1)))
    nmt_rows, nmt = pick("NMT")
    bus_events = [Event(float(table.t_s[r]), "nmt", _nmt_text(int(f["NMT_Command"]), 0))
                  for r, f in zip(nmt_rows, nmt, strict=True) if f["NMT_Node"] == 0]  # fmt: skip
    order = list(PowerState)
    series: dict[str, AxisSeries] = {}
    for axis in axes:
        node = axis.node_id
        s = AxisSeries(axis.name, node)
        rows, f = pick("RPDO1", node)
        if rows.size:
            s.setpoint_t, s.setpoint_index = table.t_s[rows], rows
            s.setpoint_counts = f["TargetPosition"].astype(float)
            s.setpoint_velocity = f["VelocityOffset"].astype(float)
        rows, f = pick("TPDO1", node)
        if rows.size:
            s.actual_t, s.actual_index = table.t_s[rows], rows
            s.actual_counts = f["PositionActual"].astype(float)
            state = power_states(f["Statusword"].astype(np.int64))
            s.following = state == order.index(PowerState.OPERATION_ENABLED)
            changes = np.flatnonzero(np.diff(state, prepend=-1) != 0)
            s.states = [(float(s.actual_t[k]), order[state[k]].value) for k in changes]
            s.events += [Event(t, "state", name) for t, name in s.states]
        rows, f = pick("TPDO2", node)
        if rows.size:
            s.drive_error_t, s.drive_error_index = table.t_s[rows], rows
            s.drive_error_counts = f["FollowingErrorActual"].astype(float)
            s.actual_velocity = f["VelocityActual"].astype(float)
        rows, f = pick("Heartbeat", node)
        if rows.size:
            s.heartbeat_t = table.t_s[rows]
            hb = f["NMT_State"].astype(np.int64)
            for k in np.flatnonzero(np.diff(hb, prepend=-1) != 0):
                s.events.append(Event(float(s.heartbeat_t[k]), "heartbeat",
                                      f"heartbeat {nmt_state_name(int(hb[k]))}"))  # fmt: skip
        rows, f = pick("EMCY", node)
        for r, e in zip(rows, f, strict=True):
            code = int(e["ErrorCode"])
            text = f"EMCY 0x{code:04X} {emcy_text(code)}"
            s.events.append(Event(float(table.t_s[r]), "emcy", text, code >> 8 != 0))
        rows, f = pick("RPDO2", node)
        if rows.size:
            words = f["Controlword"].astype(np.int64)
            for k in np.flatnonzero(np.diff(words, prepend=-1) != 0):
                s.events.append(Event(float(table.t_s[rows[k]]), "controlword",
                                      f"controlword 0x{int(words[k]):02X}"))  # fmt: skip
        s.events += [Event(float(table.t_s[r]), "nmt", _nmt_text(int(n["NMT_Command"]), node))
                     for r, n in zip(nmt_rows, nmt, strict=True)
                     if n["NMT_Node"] == node]  # fmt: skip
        starts = [float(table.t_s[r]) for r, n in zip(nmt_rows, nmt, strict=True)
                  if n["NMT_Node"] in (0, node)
                  and n["NMT_Command"] == NmtCommand.START]  # fmt: skip
        s.heartbeat_due_t = starts[0] if starts else None
        s.events.sort(key=lambda e: e.t_s)
        series[axis.name] = s
    # SDO traffic is known too (decoded by nobody here, but not foreign).
    for axis in axes:
        for name in ("SDO_Request", "SDO_Response"):
            pick(name, axis.node_id)
    return BusSeries(table.t_s[sync], sync, series, known, malformed, bus_events)


def _nmt_text(command: int, node: int) -> str:
    try:
        what = NmtCommand(command).name.lower().replace("_", " ")
    except ValueError:
        what = f"command 0x{command:02X}"
    return f"NMT {what} {'all nodes' if node == 0 else f'node {node}'}"
