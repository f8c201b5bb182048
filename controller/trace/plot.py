"""The plot of a checked trace: per axis command and actual position, velocity and following
error against time, state changes and faults marked; and a histogram of the SYNC period."""

from __future__ import annotations

import numpy as np

from controller.config import Config
from controller.errors import InputError
from controller.trace.analysis import TraceReport
from controller.trace.check import followed

_MARKED = ("OPERATION_ENABLED", "FAULT", "QUICK_STOP_ACTIVE", "FAULT_REACTION_ACTIVE")


def write_plot(report: TraceReport, cfg: Config, path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install 'motion-controller[plot]'") from None
    summary, bus = report.summary, report.bus
    t0 = float(report.table.t_s.min())
    axes_cfg = [a for a in cfg.axes if a.name in bus.axes]
    rows = 3 * len(axes_cfg) + 1
    fig, plots = plt.subplots(rows, 1, figsize=(10, 2.1 * rows), squeeze=False)
    plots = plots[:, 0]
    violations = summary["violations"]
    for n, axis in enumerate(axes_cfg):
        s = bus.axes[axis.name]
        k = -axis.counts_per_unit if axis.invert else axis.counts_per_unit
        pos, vel, err = plots[3 * n : 3 * n + 3]
        if s.setpoint_counts.size:
            cmd = axis.offset + s.setpoint_counts / k
            pos.plot(s.setpoint_t - t0, cmd, label="command", linewidth=1.2)
            if s.setpoint_counts.size > 1:  # the velocity of the setpoints the drive followed
                v = np.diff(s.setpoint_counts) / (cfg.loop.period_ms / 1e3) / k
                f = followed(s, s.setpoint_index)
                v[~(f[1:] & f[:-1])] = np.nan
                vel.plot(s.setpoint_t[1:] - t0, v, label="command (followed)", linewidth=1.0)
        if s.actual_counts.size:
            pos.plot(s.actual_t - t0, axis.offset + s.actual_counts / k, label="actual",
                     linewidth=1.0, linestyle="--")  # fmt: skip
        if s.actual_velocity.size:
            vel.plot(s.drive_error_t - t0, s.actual_velocity / k, label="actual",
                     linewidth=1.0, linestyle="--")  # fmt: skip
        if s.drive_error_counts.size:
            err.plot(s.drive_error_t - t0, s.drive_error_counts / k, label="drive (0x60F4)",
                     linewidth=1.0)  # fmt: skip
        for level in (axis.following_error, -axis.following_error):
            err.axhline(level, color="red", linewidth=0.8, linestyle=":")
        pos.set_ylabel(f"{axis.name} ({axis.unit})")
        vel.set_ylabel(f"v ({axis.unit}/s)")
        err.set_ylabel(f"error ({axis.unit})")
        for t, state in s.states:
            if state in _MARKED:
                color = "green" if state == "OPERATION_ENABLED" else "red"
                for p in (pos, vel, err):
                    p.axvline(t - t0, color=color, linewidth=0.8, alpha=0.6)
                pos.annotate(state, (t - t0, 1.0), xycoords=("data", "axes fraction"),
                             fontsize=7, color=color, va="top", rotation=90)  # fmt: skip
        for v in violations:
            if v["axis"] == axis.name:
                err.axvline(v["t_s"], color="orange", linewidth=1.0)
        for p in (pos, vel, err):
            p.grid(True, alpha=0.3)
            p.legend(loc="upper right", fontsize=7)
        pos.set_title(f"axis {axis.name} (node {s.node})", fontsize=9)
    hist = plots[-1]
    if bus.cycle_t.size > 1:
        hist.hist(np.diff(bus.cycle_t) * 1e3, bins=80, log=True)
        hist.axvline(cfg.loop.period_ms, color="green", linewidth=0.8)
    hist.set_xlabel("SYNC period (ms)")
    hist.set_ylabel("SYNCs")
    for p in plots[:-1]:
        p.set_xlabel("time (s)")
    verdict = "ok" if summary["ok"] else f"{len(violations)} violations"
    fig.suptitle(f"{report.path}: {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
