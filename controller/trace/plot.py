"""The plot of a checked trace: per axis command and actual position, velocity and following
error against time, state changes and faults marked; and a histogram of the SYNC period."""

from __future__ import annotations

import numpy as np

from controller.config import Config
from controller.errors import InputError
from controller.trace.analysis import TraceReport
from controller.trace.check import followed

_MARKED = ("OPERATION_ENABLED", "FAULT", "QUICK_STOP_ACTIVE", "FAULT_REACTION_ACTIVE")


def _bound(series: list[np.ndarray], percentile: float) -> float | None:
    """A symmetric y-range: 1.2 x the given percentile of |y| over the series (None without
    finite data)."""
    values = [np.abs(y[np.isfinite(y)]) for y in series if y.size]
    values = [v for v in values if v.size]
    if not values:
        return None
    bound = 1.2 * float(np.percentile(np.concatenate(values), percentile))
    return bound if bound > 0.0 else None


def _scale_to_motion(p, lines: list[tuple[np.ndarray, np.ndarray]],
                     percentile: float = 99.5) -> float | None:  # fmt: skip
    """Set ``p``'s y-range to the motion of ``lines`` ((t, y) each): a spike beyond the
    ``percentile`` of the data (a re-referencing, a glitch) is clipped and marked."""
    bound = _bound([y for _, y in lines], percentile)
    if bound is None:
        return None
    p.set_ylim(-bound, bound)
    clipped = False
    for t, y in lines:
        over = np.isfinite(y) & (np.abs(y) > bound)
        if over.any():
            p.plot(t[over], np.sign(y[over]) * bound * 0.97, linestyle="none", marker="^",
                   markersize=4, color="purple",
                   label=None if clipped else "off scale (clipped)")  # fmt: skip
            clipped = True
    return bound


def _mark_states(plots: list, states: list[tuple[float, str]], t0: float, span: float) -> None:
    """Vertical lines where the drive enabled (green) or faulted / quick-stopped (red), each
    kind once in the legend; their names above the first plot, skipping any that would
    overlap the one before."""
    seen: set[str] = set()
    last_label = -np.inf
    for t, state in states:
        if state not in _MARKED:
            continue
        kind = "enabled" if state == "OPERATION_ENABLED" else "fault / quick stop"
        color = "green" if kind == "enabled" else "red"
        for p in plots:
            p.axvline(t - t0, color=color, linewidth=0.8, alpha=0.5,
                      label=kind if kind not in seen and p is plots[0] else None)  # fmt: skip
        seen.add(kind)
        if t - t0 - last_label > 0.06 * span:
            plots[0].annotate(state.replace("_", " ").lower(), (t - t0, 1.0),
                              xycoords=("data", "axes fraction"), fontsize=6, color=color,
                              va="bottom", ha="left", rotation=30)  # fmt: skip
            last_label = t - t0


def write_plot(report: TraceReport, cfg: Config, path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("--plot needs matplotlib: pip install 'motion-controller[plot]'") from None
    summary, bus = report.summary, report.bus
    t0 = float(report.table.t_s.min())
    span = max(float(report.table.t_s.max()) - t0, 1e-9)
    axes_cfg = [a for a in cfg.axes if a.name in bus.axes]
    rows = 3 * len(axes_cfg) + 1
    fig, plots = plt.subplots(rows, 1, figsize=(10, 2.3 * rows), squeeze=False)
    plots = plots[:, 0]
    violations = summary["violations"]
    for n, axis in enumerate(axes_cfg):
        s = bus.axes[axis.name]
        k = -axis.counts_per_unit if axis.invert else axis.counts_per_unit
        pos, vel, err = plots[3 * n : 3 * n + 3]
        velocities: list[tuple[np.ndarray, np.ndarray]] = []
        if s.setpoint_counts.size:
            cmd = axis.offset + s.setpoint_counts / k
            pos.plot(s.setpoint_t - t0, cmd, label="command", linewidth=1.2)
            if s.setpoint_counts.size > 1:  # the velocity of the setpoints the drive followed
                v = np.diff(s.setpoint_counts) / (cfg.loop.period_ms / 1e3) / k
                f = followed(s, s.setpoint_index)
                v[~(f[1:] & f[:-1])] = np.nan
                vel.plot(s.setpoint_t[1:] - t0, v, label="command (while followed)",
                         linewidth=1.0)  # fmt: skip
                velocities.append((s.setpoint_t[1:] - t0, v))
        if s.actual_counts.size:
            pos.plot(s.actual_t - t0, axis.offset + s.actual_counts / k, label="actual",
                     linewidth=1.0, linestyle="--")  # fmt: skip
        if s.actual_velocity.size:
            va = s.actual_velocity / k
            vel.plot(s.drive_error_t - t0, va, label="actual (0x606C)", linewidth=1.0,
                     linestyle="--")  # fmt: skip
            velocities.append((s.drive_error_t - t0, va))
        _scale_to_motion(vel, velocities)
        for level in (axis.vmax, -axis.vmax):  # the limit as a line, where it is in view
            lo, hi = vel.get_ylim()
            if lo <= level <= hi:
                vel.axhline(level, color="red", linewidth=0.8, linestyle=":",
                            label="vmax" if level > 0 else None)  # fmt: skip
        if s.drive_error_counts.size:
            e = s.drive_error_counts / k
            err.plot(s.drive_error_t - t0, e, label="drive's own (0x60F4)", linewidth=1.0)
            # The error at its own scale, its largest included: that is what it is plotted for.
            bound = _scale_to_motion(err, [(s.drive_error_t - t0, e)], percentile=100.0)
            limit = axis.following_error
            if bound is None or limit <= bound:
                for level in (limit, -limit):
                    err.axhline(level, color="red", linewidth=0.8, linestyle=":",
                                label="limit" if level > 0 else None)  # fmt: skip
            else:  # the limit far above the error: said, not drawn (it would flatten it)
                err.plot([], [], color="red", linestyle=":",
                         label=f"limit ±{limit:g} {axis.unit} (off scale)")  # fmt: skip
        pos.set_ylabel(f"{axis.name} ({axis.unit})")
        vel.set_ylabel(f"v ({axis.unit}/s)")
        err.set_ylabel(f"following error ({axis.unit})", fontsize=8)
        _mark_states([pos, vel, err], s.states, t0, span)
        marked = False
        for v in violations:
            if v["axis"] == axis.name:
                err.axvline(v["t_s"], color="orange", linewidth=1.0,
                            label=None if marked else "violation")  # fmt: skip
                marked = True
        if not s.drive_error_counts.size:
            err.plot([], [], label="(the drive reports none)", linestyle="none")
        for p in (pos, vel, err):
            p.grid(True, alpha=0.3)
            p.legend(loc="upper right", fontsize=7, framealpha=0.8)
            p.set_xlim(0.0, span)
        pos.set_title(f"axis {axis.name} (node {s.node})", fontsize=9, loc="left", pad=18)
    hist = plots[-1]
    if bus.cycle_t.size > 1:
        hist.hist(np.diff(bus.cycle_t) * 1e3, bins=80, log=True, label="SYNC periods")
        hist.axvline(cfg.loop.period_ms, color="green", linewidth=0.8,
                     label=f"configured {cfg.loop.period_ms:g} ms")  # fmt: skip
        hist.legend(loc="upper right", fontsize=7)
    hist.set_xlabel("SYNC period (ms)")
    hist.set_ylabel("SYNCs")
    for p in plots[:-1]:
        p.set_xlabel("time (s)")
    verdict = "ok: within every limit" if summary["ok"] else f"{len(violations)} violations"
    fig.suptitle(f"{report.path}: {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
