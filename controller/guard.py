"""The last line before the wire: every setpoint is checked against the axis's configured limits,
whatever produced it (docs/architecture.md "A control cycle").

The guard knows nothing of the planner. It keeps the last setpoint it passed, (p, v, a) one
period ago, and accepts the next only if the two are joined by a motion within the limits:

- |v| <= vmax; |a| <= amax while speeding up (a v > 0), <= dmax otherwise;
- |a1 - a0| <= jmax T (the jerk over the period);
- v1 - v0 = (a0 + a1) T / 2 within jmax T^2 / 4, and p1 - p0 = (v0 + v1) T / 2 within
  jmax T^3 / 12: the trapezoid rule's error bounds for any motion whose jerk stays within
  jmax, so a position or velocity that jumps while the rest looks fine is caught too;
- the position within the soft limits (or, outside them, not moving further out).

Each bound has a small slack for float rounding (a fraction of a count in position). Every
comparison is written so that NaN fails it. Units: user units and seconds, as the axis config.
"""

from __future__ import annotations

from controller.trajectory import Limits

REL_SLACK = 1e-6  # of each limit: rounding in the planner's and the sampling's arithmetic
POSITION_SLACK_COUNTS = 1e-3  # absolute position rounding, in counts


class SetpointGuard:
    """Checks consecutive setpoints (p, v, a) sampled every ``period_s``."""

    __slots__ = ("_amax", "_da", "_dmax", "_dp", "_dv", "_half_t", "_hi", "_lo", "_vmax",
                 "last", "limits", "period_s", "soft_limits", "unit")  # fmt: skip

    def __init__(self, limits: Limits, soft_limits: tuple[float, float], period_s: float,
                 counts_per_unit: float, unit: str = "") -> None:  # fmt: skip
        self.limits = limits
        self.soft_limits = soft_limits
        self.period_s = period_s
        self.unit = unit
        k = 1.0 + REL_SLACK
        t = period_s
        p_slack = POSITION_SLACK_COUNTS / counts_per_unit
        self._vmax = limits.vmax * k
        self._amax = limits.amax * k
        self._dmax = limits.decel * k
        # Rounding scales with the accelerations a plan can reach, not with an amax set huge
        # to mean "none" (planner.reachable: at most twice sqrt(jmax * 2 vmax) from rest).
        a_scale = min(
            max(limits.amax, limits.decel), 4.0 * (2.0 * limits.jmax * limits.vmax) ** 0.5
        )
        self._da = limits.jmax * t * k + REL_SLACK * a_scale
        self._dv = limits.jmax * t * t / 4.0 * k + REL_SLACK * limits.vmax * t
        self._dp = limits.jmax * t**3 / 12.0 * k + p_slack
        self._half_t = 0.5 * t
        self._lo = soft_limits[0] - p_slack
        self._hi = soft_limits[1] + p_slack
        self.last = (0.0, 0.0, 0.0)

    def reset(self, p: float, v: float = 0.0, a: float = 0.0) -> None:
        """Take (p, v, a) as the last setpoint: where a new stream starts (enabling, a hold
        the drive keeps on its own)."""
        self.last = (p, v, a)

    def check(self, p: float, v: float, a: float) -> str | None:
        """None if (p, v, a) may follow the last setpoint (it becomes the last one), else what
        is wrong with it, naming the figure and its limit."""
        p0, v0, a0 = self.last
        if (
            abs(v) <= self._vmax
            and abs(a) <= (self._amax if a * v > 0.0 else self._dmax)
            and abs(a - a0) <= self._da
            and abs(v - v0 - (a0 + a) * self._half_t) <= self._dv
            and abs(p - p0 - (v0 + v) * self._half_t) <= self._dp
            and self._lo <= p <= self._hi
        ):
            self.last = (p, v, a)
            return None
        why = self._violation(p, v, a)
        if why is None:  # outside the soft limits but not moving further out
            self.last = (p, v, a)
        return why

    def _violation(self, p: float, v: float, a: float) -> str | None:
        """The first rule (p, v, a) breaks, as a sentence (off the hot path)."""
        p0, v0, a0 = self.last
        lim, t, u = self.limits, self.period_s, self.unit
        if not all(x == x and abs(x) != float("inf") for x in (p, v, a)):
            return f"setpoint ({p!r}, {v!r}, {a!r}) is not finite"
        if not abs(v) <= self._vmax:
            return f"velocity {v:.6g} {u}/s exceeds vmax {lim.vmax:g} {u}/s"
        speeding = a * v > 0.0
        if not abs(a) <= (self._amax if speeding else self._dmax):
            name, value = ("amax", lim.amax) if speeding else ("dmax", lim.decel)
            return f"acceleration {a:.6g} {u}/s^2 exceeds {name} {value:g} {u}/s^2"
        if not abs(a - a0) <= self._da:
            return (f"jerk {(a - a0) / t:.6g} {u}/s^3 over one period exceeds jmax "
                    f"{lim.jmax:g} {u}/s^3")  # fmt: skip
        if not abs(v - v0 - (a0 + a) * self._half_t) <= self._dv:
            return (f"velocity step {v - v0:.6g} {u}/s in one period does not follow from "
                    f"the acceleration ({a0:.6g} -> {a:.6g} {u}/s^2) within jmax")  # fmt: skip
        if not abs(p - p0 - (v0 + v) * self._half_t) <= self._dp:
            return (f"position step {p - p0:.6g} {u} in one period does not follow from the "
                    f"velocity ({v0:.6g} -> {v:.6g} {u}/s) within jmax")  # fmt: skip
        lo, hi = self.soft_limits
        slack = self._hi - hi
        if max(lo - p, p - hi) > max(lo - p0, p0 - hi, 0.0) + slack:
            return f"position {p:.6g} {u} is outside the soft limits [{lo:g}, {hi:g}] {u}"
        return None
