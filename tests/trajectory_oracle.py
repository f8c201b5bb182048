"""Ruckig as the test oracle for durations, and helpers that check a profile densely."""

from __future__ import annotations

import math

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization
from ruckig import Trajectory as RuckigTrajectory

from controller.trajectory import Limits, Trajectory
from controller.trajectory.types import VMAX_RATIO_RANGE

_OK = (Result.Working, Result.Finished)


class Oracle:
    """Ruckig's least time for the same problem, with per-direction acceleration limits."""

    def __init__(self, dofs: int = 1) -> None:
        self.otg = Ruckig(dofs)
        self.inp = InputParameter(dofs)
        self.out = RuckigTrajectory(dofs)
        self.dofs = dofs

    def _limits(self, limits: list[Limits], forward: list[bool]) -> None:
        # Ruckig limits acceleration per sign; a forward move speeds up with a > 0.
        self.inp.max_velocity = [lim.vmax for lim in limits]
        # A jerk past vmax*jmax/amax^2 = 1e12 is "none" to both planners (shapes.planned_jmax);
        # Ruckig takes that as inf (its second-order profiles: a finite jerk of 1e19 there
        # crashed its process).
        self.inp.max_jerk = [
            math.inf if lim.vmax * lim.jmax > VMAX_RATIO_RANGE[1] * lim.amax**2 else lim.jmax
            for lim in limits
        ]
        self.inp.max_acceleration = [
            lim.amax if fwd else lim.decel for lim, fwd in zip(limits, forward, strict=True)
        ]
        self.inp.min_acceleration = [
            -(lim.decel if fwd else lim.amax) for lim, fwd in zip(limits, forward, strict=True)
        ]

    def move(
        self,
        starts: list[tuple[float, float, float]],
        targets: list[float],
        limits: list[Limits],
        forward: list[bool] | None = None,
        phase: bool = False,
        target_velocities: list[float] | None = None,
        minimum_duration: float | None = None,
        target_accelerations: list[float] | None = None,
    ) -> float:
        self.inp.control_interface = ControlInterface.Position
        self.inp.synchronization = Synchronization.Phase if phase else Synchronization.Time
        self.inp.current_position = [s[0] for s in starts]
        self.inp.current_velocity = [s[1] for s in starts]
        self.inp.current_acceleration = [s[2] for s in starts]
        self.inp.target_position = list(targets)
        self.inp.target_velocity = target_velocities or [0.0] * self.dofs
        self.inp.minimum_duration = minimum_duration
        self.inp.target_acceleration = target_accelerations or [0.0] * self.dofs
        self._limits(limits, forward or [True] * self.dofs)
        return self._calculate()

    def _calculate(self) -> float:
        """Ruckig's duration; NaN where Ruckig itself finds no solution."""
        try:
            result = self.otg.calculate(self.inp, self.out)
        except (RuckigError, ValueError):  # ValueError: a result code the binding lacks
            return math.nan
        return float(self.out.duration) if result in _OK else math.nan

    def end_states(self) -> list[tuple[float, float, float]]:
        """Where Ruckig's last trajectory ends: (p, v, a) per axis."""
        positions, velocities, accelerations = self.out.at_time(self.out.duration)
        return [(float(p), float(v), float(a))
                for p, v, a in zip(positions, velocities, accelerations, strict=True)]  # fmt: skip

    def end_positions(self) -> list[float]:
        """Where Ruckig's last trajectory ends (it plans to absolute tolerances: in tiny units
        it may end short of the target and so look faster)."""
        positions, _, _ = self.out.at_time(self.out.duration)
        return [float(p) for p in positions]

    def straight(self, starts: list[float], targets: list[float], points: int = 50) -> bool:
        """Whether Ruckig's last trajectory is the straight segment (a phase-synchronized
        one; where phase synchronization is not possible Ruckig falls back to time)."""
        d = np.array(targets) - starts
        length = float(np.linalg.norm(d))
        if length == 0.0:
            return True
        for t in np.linspace(0.0, self.out.duration, points):
            p = np.array(self.out.at_time(float(t))[0]) - starts
            if np.linalg.norm(p - d * (p @ d) / (d @ d)) > 1e-6 * length:
                return False
        return True

    def velocity(self, v0: float, a0: float, v1: float, limits: Limits) -> float:
        self.inp.control_interface = ControlInterface.Velocity
        self.inp.current_position = [0.0]
        self.inp.current_velocity = [v0]
        self.inp.current_acceleration = [a0]
        self.inp.target_velocity = [v1]
        self.inp.target_acceleration = [0.0]
        self._limits([limits], [True])
        return self._calculate()


def check_profile(
    traj: Trajectory,
    limits: Limits,
    *,
    target: float | None = None,
    points: int = 4001,
    vmax_seen: float | None = None,
) -> None:
    """Dense checks: limits (speeding up vs slowing down), continuity, end state."""
    rel = 1e-9
    ts = np.linspace(0.0, traj.duration, points)
    _p, v, a, j = traj.sample(ts)
    assert np.all(np.isfinite(traj.sample(ts)))
    assert np.max(np.abs(j)) <= limits.jmax * (1 + rel)
    # A start that will overshoot vmax whatever it does may reach ``vmax_seen`` (its stop speed).
    v_bound = max(limits.vmax, vmax_seen or 0.0)
    assert np.max(np.abs(v), initial=0.0) <= v_bound * (1 + 1e-9) + 1e-12 * limits.vmax
    speeding = a * v > 0.0
    assert np.all(np.abs(a[speeding]) <= limits.amax * (1 + rel))
    assert np.all(np.abs(a[~speeding]) <= limits.decel * (1 + rel) + 1e-12 * limits.amax)
    # Continuity at every segment boundary: each piece starts where the previous one ended.
    scale_p = max(1.0, *(abs(s.p) for s in traj.segments)) if traj.segments else 1.0
    for prev, nxt in zip(traj.segments, traj.segments[1:], strict=False):
        t = prev.duration
        end_p = prev.p + t * (prev.v + t * (prev.a / 2 + t * prev.jerk / 6))
        end_v = prev.v + t * (prev.a + t * prev.jerk / 2)
        end_a = prev.a + t * prev.jerk
        assert abs(end_p - nxt.p) <= 1e-9 * scale_p
        assert abs(end_v - nxt.v) <= 1e-9 * limits.vmax
        assert abs(end_a - nxt.a) <= 1e-9 * limits.amax
    if target is not None:
        p_end, v_end, a_end, _ = traj.at(traj.duration)
        assert abs(p_end - target) <= 1e-9 * max(1.0, abs(target))
        assert v_end == 0.0 and a_end == 0.0
        last = traj.segments[-1] if traj.segments else None
        if last is not None:
            t = last.duration
            integrated = last.p + t * (last.v + t * (last.a / 2 + t * last.jerk / 6))
            assert abs(integrated - target) <= 1e-9 * max(1.0, abs(target), scale_p)
