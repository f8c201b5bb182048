"""The figures of a decoded trace and its violations of the configured limits, per axis.

Times are seconds from the trace's first frame; figures are in the axis's user units.

- **Setpoints**: a CSP drive interpolates each one over the loop period T, so the stream's
  velocity is dp/T, its acceleration dv/T (the velocity offset the stream carries, else
  d2p/T2) and its jerk da/T. Only consecutive setpoints the drive followed count (its last
  statusword before them said OPERATION_ENABLED, in the cyclic mode: not homing) with no
  lapse in between. Each figure is held to its limit (amax while
  speeding up, dmax while slowing down) plus what count quantization can add through the
  differences (1 count, or 1 count/s, per rounded value) and 1e-6 of rounding.
- **Following error**: command minus actual, where the command is the setpoint the drive
  latched at the SYNC its feedback answers (the last one sent before that SYNC), or one of
  the few before it, whichever is nearest (a drive may lag a cycle or two; the controller
  holds it the same way); and the drive's own (0x60F4). The limit is checked on both: a
  drive that reports no error of its own while its position stands still fails it.
- **Enabling**: the setpoint latched when the drive starts following, against where it was
  the cycle before: more than a cycle's travel at vmax (or 2 counts) is a jump.
- **SYNC**: period median, deviation p99, gaps over ``max_sync_gap_s``; **heartbeat**: silence
  over 3 of its periods, from the drive's NMT start on (its producer time is set at
  bring-up); **EMCY**: every error report.

A violation is reported once per run of consecutive offending samples: its first time, its
worst size, how many samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from controller.busload import frame_bits
from controller.config import AxisConfig, Config
from controller.drive.scaling import Scaling
from controller.trace.frames import FrameTable
from controller.trace.series import AxisSeries, BusSeries

REL_SLACK = 1e-6
SYNC_GAP_PERIODS = 5  # a SYNC gap longer than this many periods is a violation by default
HEARTBEAT_PERIODS = 3  # silence longer than this many heartbeat periods: lost
DELAY_CYCLES = 3  # a drive's position may lag its latched setpoint by this many cycles


@dataclass(frozen=True)
class Violation:
    t_s: float
    axis: str | None
    kind: str  # velocity, acceleration, deceleration, jerk, soft_limit, following_error,
    # setpoint_jump_at_enable, sync_gap, heartbeat_lost, emcy, truncated
    size: float
    limit: float
    unit: str
    samples: int
    message: str


def _stats(values: np.ndarray) -> dict | None:
    if values.size == 0:
        return None
    a = np.abs(values)
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in ``mask``."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def followed(s: AxisSeries, index: np.ndarray) -> np.ndarray:
    """Whether the drive followed setpoints when the frames at ``index`` went by (its last
    report of its state before each said so)."""
    rows, flags = s.follow_timeline()
    last = np.searchsorted(rows, index) - 1
    out = np.zeros(index.shape, dtype=bool)
    ok = last >= 0
    out[ok] = flags[last[ok]]
    return out


class _AxisCheck:
    def __init__(self, s: AxisSeries, axis: AxisConfig, bus: BusSeries, period_s: float,
                 t0: float, t_end: float) -> None:  # fmt: skip
        self.s, self.axis, self.bus, self.T, self.t0, self.t_end = s, axis, bus, period_s, t0, t_end
        self.scaling = Scaling(axis.counts_per_unit, axis.invert, axis.offset)
        self.k = axis.counts_per_unit
        self.k_signed = -self.k if axis.invert else self.k
        self.unit = axis.unit
        self.violations: list[Violation] = []

    def _violate(self, kind: str, t: np.ndarray, size: np.ndarray, limit: float | np.ndarray,
                 unit: str, what: str) -> None:  # fmt: skip
        """One violation per run of consecutive samples where size > limit."""
        over = size > limit
        for a, b in _runs(over):
            worst = a + int(np.argmax(size[a:b]))
            lim = float(limit[worst]) if isinstance(limit, np.ndarray) else float(limit)
            self.violations.append(Violation(
                float(t[a] - self.t0), self.axis.name, kind, float(size[worst]), lim, unit,
                int(b - a), f"{what} {size[worst]:.6g} {unit} exceeds {lim:.6g} {unit}"
                f"{f' ({b - a} samples)' if b - a > 1 else ''}"))  # fmt: skip

    def latched(self) -> np.ndarray:
        """For each feedback sample, the index into the setpoints of the one the drive had
        latched (-1: none yet)."""
        s, bus = self.s, self.bus
        if bus.cycle_index.size:
            sync = np.searchsorted(bus.cycle_index, s.actual_index) - 1
            before = np.where(sync >= 0, bus.cycle_index[np.maximum(sync, 0)], -1)
        else:  # no SYNC in this profile: the last one sent
            before = s.actual_index
        return np.searchsorted(s.setpoint_index, before) - 1

    def setpoint_figures(self) -> dict:
        s, T, k = self.s, self.T, self.k
        p = s.setpoint_counts
        if p.size < 2:
            return {}
        follow = followed(s, s.setpoint_index)
        # Consecutive only if the drive followed all the way between them: no feedback in
        # between said otherwise (switched off, or in another mode, such as homing).
        rows, flags = s.follow_timeline()
        lapses = np.concatenate(([0], np.cumsum(~flags)))
        lapses_before = lapses[np.searchsorted(rows, s.setpoint_index)]
        pair = follow[1:] & follow[:-1] & (lapses_before[1:] == lapses_before[:-1])
        t = s.setpoint_t[1:]
        v = np.diff(p) / T  # counts/s
        # From the velocity the stream carries where its steps are finer than the positions'
        # (CiA 402: counts/s against counts); from the positions where they are not (ODrive's
        # float32 turns against its 0.001 turns/s feed-forward).
        use_offset = (
            s.setpoint_velocity is not None
            and bool(np.any(s.setpoint_velocity))
            and 2.0 * s.velocity_step / T**2 <= 4.0 * s.position_step / T**3
        )
        if use_offset:
            assert s.setpoint_velocity is not None
            vel, q_a, q_j = s.setpoint_velocity, s.velocity_step / T, 2.0 * s.velocity_step / T**2
        else:
            step = s.position_step
            vel, q_a, q_j = np.concatenate(([0.0], v)), 2.0 * step / T**2, 4.0 * step / T**3
        a = np.diff(vel) / T  # acceleration over each period, counts/s^2
        j = np.diff(a) / T
        lim = self.axis
        figures: dict = {}
        v_slack = s.position_step / T
        sel = pair
        self._violate("velocity", t[sel], np.abs(v[sel]) / k,
                      lim.vmax * (1 + REL_SLACK) + v_slack / k, f"{self.unit}/s",
                      "setpoint velocity")  # fmt: skip
        figures["velocity"] = {"max": float(np.max(np.abs(v[sel]), initial=0.0)) / k,
                               "limit": lim.vmax}  # fmt: skip
        a_pair = pair
        if not use_offset:  # from positions: three setpoints per acceleration
            a_pair = a_pair & np.concatenate(([False], pair[:-1]))
        v_mid = 0.5 * (vel[1:] + vel[:-1])
        speeding = a * v_mid > 0.0
        a_lim = np.where(speeding, lim.amax, lim.dmax) * (1 + REL_SLACK) + q_a / k
        ta = s.setpoint_t[1:]
        for kind, mask, what in (("acceleration", speeding, "speeding up"),
                                 ("deceleration", ~speeding, "slowing down")):  # fmt: skip
            m = a_pair & mask
            self._violate(kind, ta[m], np.abs(a[m]) / k, a_lim[m], f"{self.unit}/s^2",
                          f"setpoint acceleration ({what})")  # fmt: skip
        figures["acceleration"] = {
            "max_speeding_up": float(np.max(np.abs(a[a_pair & speeding]), initial=0.0)) / k,
            "max_slowing_down": float(np.max(np.abs(a[a_pair & ~speeding]), initial=0.0)) / k,
            "amax": lim.amax, "dmax": lim.dmax}  # fmt: skip
        j_pair = a_pair[1:] & a_pair[:-1]
        tj = s.setpoint_t[2:]
        self._violate("jerk", tj[j_pair], np.abs(j[j_pair]) / k,
                      lim.jmax * (1 + REL_SLACK) + q_j / k, f"{self.unit}/s^3",
                      "setpoint jerk")  # fmt: skip
        figures["jerk"] = {"max": float(np.max(np.abs(j[j_pair]), initial=0.0)) / k,
                           "limit": lim.jmax,
                           "quantization": q_j / k}  # fmt: skip
        user = self.scaling.offset + p[follow] / self.k_signed
        lo, hi = lim.soft_limits
        outside = np.maximum(lo - user, user - hi)
        self._violate("soft_limit", s.setpoint_t[follow], outside, s.position_step / k, self.unit,
                      "setpoint beyond the soft limits by")  # fmt: skip
        figures["quantization"] = {"velocity": v_slack / k, "acceleration": q_a / k}
        return figures

    def following_figures(self) -> dict:
        s, k = self.s, self.k
        out: dict = {"command_minus_actual": None, "drive": None}
        if s.actual_counts.size and s.setpoint_counts.size:
            latched = self.latched()
            ok = (latched >= 0) & s.following
            # As the controller holds it: the nearest of the setpoints latched over the last
            # few cycles (a drive may lag a cycle or two), against the position actual.
            err = np.full(int(ok.sum()), np.inf)
            for d in range(DELAY_CYCLES + 1):
                i = np.maximum(latched[ok] - d, 0)
                diff = (s.setpoint_counts[i] - s.actual_counts[ok]) / k
                err = np.where(np.abs(diff) < np.abs(err), diff, err)
            out["command_minus_actual"] = _stats(err)
            self._violate("following_error", s.actual_t[ok], np.abs(err),
                          self.axis.following_error, self.unit,
                          "following error (command - actual)")  # fmt: skip
            self._check_enables(latched)
        if s.drive_error_counts.size:
            follow = followed(s, s.drive_error_index)
            err = s.drive_error_counts[follow] / k
            out["drive"] = _stats(err)
            self._violate("following_error", s.drive_error_t[follow], np.abs(err),
                          self.axis.following_error, self.unit,
                          "following error (the drive's 0x60F4)")  # fmt: skip
        return out

    def _check_enables(self, latched: np.ndarray) -> None:
        s = self.s
        f = s.following
        starts = np.flatnonzero(f[1:] & ~f[:-1]) + 1
        slack = max(2.0 * s.position_step, self.axis.vmax * self.k * self.T)
        for i in starts:
            if latched[i] < 0:
                continue
            jump = abs(s.setpoint_counts[latched[i]] - s.actual_counts[i - 1])
            if jump > slack:
                size = jump / self.k
                self.violations.append(Violation(
                    float(s.actual_t[i] - self.t0), self.axis.name, "setpoint_jump_at_enable",
                    size, slack / self.k, self.unit, 1,
                    f"setpoint jump at enable: the drive was at "
                    f"{self.scaling.position(s.actual_counts[i - 1]):.6g} {self.unit}, "
                    f"its setpoint {self.scaling.position(s.setpoint_counts[latched[i]]):.6g} "
                    f"{self.unit} ({size:.6g} {self.unit} in one cycle)"))  # fmt: skip

    def heartbeat(self) -> dict:
        s = self.s
        period_s = self.axis.heartbeat_ms / 1e3
        if not s.heartbeat_t.size:
            return {"frames": 0, "longest_gap_s": None}
        due = self.t0 if s.heartbeat_due_t is None else s.heartbeat_due_t
        beats = s.heartbeat_t[s.heartbeat_t >= due]
        times = np.concatenate(([due], beats, [self.t_end]))
        gaps = np.diff(times)
        limit = HEARTBEAT_PERIODS * period_s
        for g in np.flatnonzero(gaps > limit):
            self.violations.append(Violation(
                float(times[g] - self.t0), self.axis.name, "heartbeat_lost", float(gaps[g]),
                limit, "s", 1, f"heartbeat lost: node {s.node} silent for "
                f"{gaps[g] * 1e3:.0f} ms{' (to the end of the trace)' if g == gaps.size - 1 else ''}"))  # noqa: E501  # fmt: skip
        return {"frames": int(s.heartbeat_t.size), "longest_gap_s": float(gaps.max())}

    def run(self) -> dict:
        s = self.s
        for e in s.events:
            if e.error:
                self.violations.append(Violation(e.t_s - self.t0, self.axis.name, "emcy",
                                                 0.0, 0.0, "", 1, e.text))  # fmt: skip
        return {
            "name": self.axis.name,
            "node": s.node,
            "unit": self.unit,
            "setpoints": int(s.setpoint_counts.size),
            "feedback": int(s.actual_counts.size),
            "first_position": None
            if not s.actual_counts.size
            else self.scaling.position(s.actual_counts[0]),
            "last_position": None
            if not s.actual_counts.size
            else self.scaling.position(s.actual_counts[-1]),
            "setpoint_stream": self.setpoint_figures(),
            "following_error": self.following_figures(),
            "heartbeat": self.heartbeat(),
            "states": [{"t_s": t - self.t0, "state": name} for t, name in s.states],
            "events": [
                {"t_s": e.t_s - self.t0, "kind": e.kind, "text": e.text}
                for e in s.events
                if e.kind != "state"
            ],
        }


def check(table: FrameTable, bus: BusSeries, cfg: Config, axes: tuple[AxisConfig, ...],
          max_sync_gap_s: float | None = None) -> dict:  # fmt: skip
    """The report of a decoded trace: ``{"ok", "duration_s", "frames", "bus_load_percent",
    "sync", "axes", "violations"}``."""
    T = cfg.loop.period_ms / 1e3
    t0, t_end = float(table.t_s.min()), float(table.t_s.max())
    duration = t_end - t0
    per_length = np.array([frame_bits(n) for n in range(9)])
    bits = float(
        per_length[np.clip(table.length, 0, 8)].sum() + 20 * np.count_nonzero(table.extended)
    )
    violations: list[Violation] = []
    sync: dict | None = None
    if bus.cycle_t.size >= 2:
        dt = np.diff(bus.cycle_t)
        gap_limit = max_sync_gap_s if max_sync_gap_s is not None else SYNC_GAP_PERIODS * T
        longest = int(np.argmax(dt))
        sync = {"frames": int(bus.cycle_t.size), "period_median_ms": float(np.median(dt)) * 1e3,
                "deviation_p99_ms": float(np.percentile(np.abs(dt - T), 99)) * 1e3,
                "longest_gap_ms": float(dt[longest]) * 1e3,
                "longest_gap_at_s": float(bus.cycle_t[longest] - t0),
                "gap_limit_ms": gap_limit * 1e3}  # fmt: skip
        for g in np.flatnonzero(dt > gap_limit):
            violations.append(Violation(float(bus.cycle_t[g] - t0), None, "sync_gap",
                                        float(dt[g]) * 1e3, gap_limit * 1e3, "ms", 1,
                                        f"SYNC gap of {dt[g] * 1e3:.1f} ms (limit "
                                        f"{gap_limit * 1e3:g} ms)"))  # fmt: skip
    reports = []
    for axis in axes:
        c = _AxisCheck(bus.axes[axis.name], axis, bus, T, t0, t_end)
        reports.append(c.run())
        violations += c.violations
    if table.truncated is not None:  # what is missing cannot be said to be within limits
        violations.append(Violation(duration, None, "truncated", 0.0, 0.0, "", 1,
                                    f"the trace is truncated ({table.truncated}): only its "
                                    f"first {len(table)} frames were checked"))  # fmt: skip
    violations.sort(key=lambda v: v.t_s)
    return {
        "ok": not violations,
        "duration_s": duration,
        "frames": int(table.t_s.size),
        "decoded_frames": bus.known,
        "malformed_frames": bus.malformed,
        "bus_load_percent": None if duration <= 0 else 100.0 * bits / (duration * cfg.bus.bitrate),
        "period_ms": cfg.loop.period_ms,
        "sync": sync,
        "events": [{"t_s": e.t_s - t0, "kind": e.kind, "text": e.text} for e in bus.events],
        "axes": reports,
        "violations": [asdict(v) for v in violations],
    }
