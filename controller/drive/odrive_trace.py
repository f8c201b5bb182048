"""A trace decoded as ODrive CAN Simple: per axis the Set_Input_Pos stream (turns, velocity
feed-forward), the encoder estimates, the heartbeats (axis state and error), and the
commands that change the drive's state. No SYNC: a feedback answers the last setpoint sent
before it. Columns are unpacked with numpy, as the CiA 402 decode does."""

from __future__ import annotations

import numpy as np

from controller.config import AxisConfig, Config
from controller.drive import odrive_wire as w
from controller.drive.odrive_settings import FLOAT32_EPSILON, of
from controller.trace.frames import FrameTable
from controller.trace.series import AxisSeries, BusSeries, Event

_EMPTY = np.zeros(0, dtype=np.int64)


def _dtype(codec: w.Codec) -> np.dtype:
    names = [f"f{i}" for i in range(len(codec.layout.format) - 1)]
    formats = ["<" + c for c in codec.layout.format[1:]]
    return np.dtype({"names": names, "formats": formats})


def decode(table: FrameTable, cfg: Config, axes: tuple[AxisConfig, ...]) -> BusSeries:
    known = 0
    malformed = 0

    def pick(node: int, name: str) -> tuple[np.ndarray, np.ndarray]:
        nonlocal known, malformed
        codec = w.codec(name)
        good, bad = table.select(w.frame_id(node, codec.command), codec.length)
        known += good.size
        malformed += bad.size
        if not good.size or not codec.length:
            return good, np.zeros(0)
        return good, table.fields(good, _dtype(codec))

    series: dict[str, AxisSeries] = {}
    for axis in axes:
        node = of(axis).node_id
        s = AxisSeries(axis.name, node)
        rows, f = pick(node, "Set_Input_Pos")
        if rows.size:
            s.setpoint_t, s.setpoint_index = table.t_s[rows], rows
            s.setpoint_counts = f["f0"].astype(float)
            s.setpoint_velocity = f["f1"].astype(float) * 0.001
            s.position_step = max(float(np.max(np.abs(s.setpoint_counts))), 1.0) * FLOAT32_EPSILON
            s.velocity_step = 0.001
        rows, f = pick(node, "Get_Encoder_Estimates")
        if rows.size:
            s.actual_t, s.actual_index = table.t_s[rows], rows
            s.actual_counts = f["f0"].astype(float)
        rows, f = pick(node, "Heartbeat")
        if rows.size:
            s.heartbeat_t = table.t_s[rows]
            error, state = f["f0"].astype(np.int64), f["f1"].astype(np.int64)
            following = (state == w.CLOSED_LOOP) & (error == 0)
            s.state_index, s.state_following = rows, following
            if s.actual_index.size:
                last = np.searchsorted(rows, s.actual_index, side="right") - 1
                s.following = np.where(last >= 0, following[np.maximum(last, 0)], False)
            change = np.flatnonzero((np.diff(state, prepend=-1) != 0)
                                    | (np.diff(error, prepend=-1) != 0))  # fmt: skip
            for k in change:
                t = float(table.t_s[rows[k]])
                name = w.state_name(int(state[k]))
                if not s.states or s.states[-1][1] != name:
                    s.states.append((t, name))
                    s.events.append(Event(t, "state", name))
                if error[k]:
                    s.events.append(Event(t, "error", f"axis error {w.error_text(int(error[k]))}",
                                          True))  # fmt: skip
        for name in ("Set_Axis_State", "Clear_Errors", "Estop", "Set_Linear_Count"):
            rows, f = pick(node, name)
            for j, row in enumerate(rows):
                what = name if name != "Set_Axis_State" else (
                    f"Set_Axis_State {w.state_name(int(f['f0'][j]))}")  # fmt: skip
                s.events.append(Event(float(table.t_s[row]), "command", what))
        for name in ("Set_Limits", "Set_Controller_Mode"):
            known += pick(node, name)[0].size
        s.events.sort(key=lambda e: e.t_s)
        series[axis.name] = s
    return BusSeries(np.zeros(0), _EMPTY, series, known, malformed, [])
