"""A trace decoded as CiA 402 (CSP or IP): per axis the setpoints, the statusword and position,
the drive's following error, heartbeats, EMCY, controlwords and NMT; for the bus, the SYNC
times. The cyclic frames are read in the layout the trace's own bring-up mapped (its SDO
downloads), else the one ``[axis.cia402] eds`` gives, else the DBC's; the rest from the DBC.
Columns are unpacked with numpy dtypes, so a 60 s three-axis trace decodes in milliseconds.
"""

from __future__ import annotations

import numpy as np
from cantools.database.can import Message

from controller.config import AxisConfig, Config
from controller.drive.cia402 import STATUS_PATTERNS, PowerState
from controller.drive.cia402_settings import of as settings_of
from controller.drive.emcy import emcy_text
from controller.drive.layout import CSP, IP, PDO_NUMBERS, Layout, Role, default_layout, role_object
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


def decode(table: FrameTable, cfg: Config, axes: tuple[AxisConfig, ...]) -> BusSeries:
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

    def pick_pdo(pdo: TracePdo) -> tuple[np.ndarray, np.ndarray]:
        nonlocal known, malformed
        good, bad = table.select(pdo.cob_id, pdo.length)
        known += good.size
        malformed += bad.size
        return good, table.fields(good, pdo.dtype) if good.size else np.zeros(0)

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
        req_rows, req = pick("SDO_Request", node)
        res_rows, res = pick("SDO_Response", node)
        pdos, ip = trace_layout(_sdo_values(req_rows, req, res_rows, res), axis, cfg)
        status: tuple[np.ndarray, np.ndarray] | None = None  # (rows, statuswords)
        for pdo in pdos:
            rows, f = pick_pdo(pdo)
            if not rows.size:
                continue
            roles = pdo.roles
            if Role.TARGET in roles:
                s.setpoint_t, s.setpoint_index = table.t_s[rows], rows
                s.setpoint_counts = f[Role.TARGET.name].astype(float)
                if Role.VELOCITY_OFFSET in roles:
                    s.setpoint_velocity = f[Role.VELOCITY_OFFSET.name].astype(float)
            if Role.CONTROLWORD in roles:
                words = f[Role.CONTROLWORD.name].astype(np.int64)
                for k in np.flatnonzero(np.diff(words, prepend=-1) != 0):
                    s.events.append(Event(float(table.t_s[rows[k]]), "controlword",
                                          f"controlword 0x{int(words[k]):02X}"))  # fmt: skip
            if Role.STATUSWORD in roles:
                status = (rows, f[Role.STATUSWORD.name].astype(np.int64))
            if Role.POSITION in roles:
                s.actual_t, s.actual_index = table.t_s[rows], rows
                s.actual_counts = f[Role.POSITION.name].astype(float)
            if Role.FOLLOWING_ERROR in roles:
                s.drive_error_t, s.drive_error_index = table.t_s[rows], rows
                s.drive_error_counts = f[Role.FOLLOWING_ERROR.name].astype(float)
            if Role.VELOCITY in roles:
                s.actual_velocity = f[Role.VELOCITY.name].astype(float)
        if status is not None and s.actual_index.size:
            srows, words = status
            state = power_states(words)
            follow = state == order.index(PowerState.OPERATION_ENABLED)
            if ip:  # interpolated position: following once the interpolation is active
                follow &= (words & IP_ACTIVE) != 0
            last = np.searchsorted(srows, s.actual_index, side="right") - 1
            s.following = np.where(last >= 0, follow[np.maximum(last, 0)], False)
            # Enabled in another mode (homing: the drive's own motion, and the re-referencing
            # at its end) is not following the setpoints.
            s.following &= _in_cyclic_mode(_mode_changes(req_rows, req, res_rows, res),
                                           s.actual_index)  # fmt: skip
            changes = np.flatnonzero(np.diff(state, prepend=-1) != 0)
            s.states = [(float(table.t_s[srows[k]]), order[state[k]].value) for k in changes]
            s.events += [Event(t, "state", name) for t, name in s.states]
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
        s.events += [Event(float(table.t_s[r]), "nmt", _nmt_text(int(n["NMT_Command"]), node))
                     for r, n in zip(nmt_rows, nmt, strict=True)
                     if n["NMT_Node"] == node]  # fmt: skip
        starts = [float(table.t_s[r]) for r, n in zip(nmt_rows, nmt, strict=True)
                  if n["NMT_Node"] in (0, node)
                  and n["NMT_Command"] == NmtCommand.START]  # fmt: skip
        s.heartbeat_due_t = starts[0] if starts else None
        s.events.sort(key=lambda e: e.t_s)
        series[axis.name] = s
    return BusSeries(table.t_s[sync], sync, series, known, malformed, bus_events)


IP_ACTIVE = 0x1000  # statusword bit 12 in interpolated position mode
_ROLE_OF = {role_object(r, m)[:2]: r for m in (CSP, IP) for r in Role}
_DOWNLOADS = {0x23: 4, 0x2B: 2, 0x2F: 1}  # expedited SDO download command -> bytes
_UPLOADS = {0x43: 4, 0x47: 3, 0x4B: 2, 0x4F: 1, 0x42: 4}  # expedited upload reply -> bytes


def _sdo_values(req_rows: np.ndarray, req: np.ndarray, res_rows: np.ndarray,
                res: np.ndarray) -> dict[tuple[int, int], int]:  # fmt: skip
    """What the trace's SDO traffic says each object held, in the order it went by: the
    values written (expedited downloads) and the values read back (expedited upload replies;
    bring-up reads first and writes only what differs, so both are needed)."""
    events = [(int(r), f, _DOWNLOADS) for r, f in zip(req_rows, req, strict=True)]
    events += [(int(r), f, _UPLOADS) for r, f in zip(res_rows, res, strict=True)]
    values: dict[tuple[int, int], int] = {}
    for _row, f, sizes in sorted(events, key=lambda e: e[0]):
        size = sizes.get(int(f["SDO_Command"]))
        if size is not None:
            value = int(f["SDO_Data"]) & ((1 << (8 * size)) - 1)
            values[(int(f["SDO_Index"]), int(f["SDO_Subindex"]))] = value
    return values


def _mode_changes(req_rows: np.ndarray, req: np.ndarray, res_rows: np.ndarray,
                  res: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(rows, modes): each mode the SDO traffic set (0x6060 downloads) or read back (0x6061
    uploads), in the order it went by."""
    found = [(int(r), int(f["SDO_Data"]) & 0xFF)
             for rows, frames, command, index in ((req_rows, req, 0x2F, 0x6060),
                                                  (res_rows, res, 0x4F, 0x6061))
             for r, f in zip(rows, frames, strict=True)
             if int(f["SDO_Command"]) == command and int(f["SDO_Index"]) == index]  # fmt: skip
    found.sort()
    return (np.array([r for r, _ in found], dtype=np.int64),
            np.array([m for _, m in found], dtype=np.int64))  # fmt: skip


def _in_cyclic_mode(changes: tuple[np.ndarray, np.ndarray], index: np.ndarray) -> np.ndarray:
    """Whether the drive was in a cyclic position mode (CSP or IP) when each frame at
    ``index`` went by; before the trace shows any mode, it is taken to be."""
    rows, modes = changes
    last = np.searchsorted(rows, index) - 1
    known = last >= 0
    out = np.ones(index.shape, dtype=bool)
    out[known] = np.isin(modes[last[known]], (CSP, IP))
    return out


class TracePdo:
    """One PDO as the trace shows it mapped: its id, length, and the roles it carries."""

    def __init__(self, cob_id: int, objects: list[tuple[int, int, int, bool]]) -> None:
        self.cob_id = cob_id
        self.length = sum(bits for _, _, bits, _ in objects) // 8
        names, formats, offsets, roles = [], [], [], []
        offset = 0
        for index, sub, bits, signed in objects:
            role = _ROLE_OF.get((index, sub))
            if role is not None and bits in (8, 16, 32):
                names.append(role.name)
                formats.append(f"<{'i' if signed else 'u'}{bits // 8}")
                offsets.append(offset)
                roles.append(role)
            offset += bits // 8
        self.roles = tuple(roles)
        self.dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                               "itemsize": max(self.length, 1)})  # fmt: skip


def trace_layout(objects: dict[tuple[int, int], int], axis: AxisConfig,
                 cfg: Config) -> tuple[list[TracePdo], bool]:  # fmt: skip
    """The PDOs of ``axis``'s drive as the trace's own bring-up found and mapped them (``objects``:
    what its SDO traffic read and wrote), else as its EDS (``[axis.cia402] eds``) plans them, else
    the DBC's; and whether it ran in interpolated position mode (0x6060 = 7, or the target mapped
    from 0x60C1)."""
    ip = objects.get((0x6060, 0)) == IP
    mapped = [(receive, n) for receive in (True, False) for n in PDO_NUMBERS
              if ((0x1600 if receive else 0x1A00) + n - 1, 0) in objects]  # fmt: skip
    if mapped:
        pdos = []
        for receive, n in mapped:
            comm = (0x1400 if receive else 0x1800) + n - 1
            predefined = (0x100 if receive else 0x80) + 0x100 * n + axis.node_id
            cob = objects.get((comm, 1), predefined)
            count = objects[(comm + 0x200, 0)]
            if cob is None or cob & 0x8000_0000 or not count:
                continue
            entries = [objects.get((comm + 0x200, k), 0) for k in range(1, count + 1)]
            pdos.append(TracePdo(cob & 0x7FF, [_entry(e) for e in entries]))
        ip = ip or any(Role.TARGET in p.roles and _target_is_ip(objects) for p in pdos)
        return pdos, ip
    layout = _layout_of(axis, cfg, IP if ip else None)
    return ([TracePdo(p.cob_id(axis.node_id), list(p.objects)) for p in layout.pdos],
            layout.mode == IP)  # fmt: skip


def _entry(e: int) -> tuple[int, int, int, bool]:
    index, sub, bits = e >> 16, (e >> 8) & 0xFF, e & 0xFF
    role = _ROLE_OF.get((index, sub))
    signed = role is not None and role not in (Role.CONTROLWORD, Role.STATUSWORD)
    return index, sub, bits, signed


def _target_is_ip(objects: dict[tuple[int, int], int]) -> bool:
    return any(v >> 16 == 0x60C1 for (i, s), v in objects.items() if 0x1600 <= i < 0x1800 and s)


def _layout_of(axis: AxisConfig, cfg: Config, mode: int | None) -> Layout:
    """The layout ``[axis.cia402] eds`` gives (as `motion check` plans it), else the DBC's."""
    from controller.drive import eds

    if settings_of(axis).eds is not None:
        report = eds.check_axis(axis, cfg)
        if report is not None and report.layout is not None:
            return report.layout
    return default_layout(mode or CSP, cfg.loop.tpdo2_every)


def _nmt_text(command: int, node: int) -> str:
    try:
        what = NmtCommand(command).name.lower().replace("_", " ")
    except ValueError:
        what = f"command 0x{command:02X}"
    return f"NMT {what} {'all nodes' if node == 0 else f'node {node}'}"
