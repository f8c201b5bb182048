"""The simulated motor: a position loop with velocity feed-forward on an inertia with friction.

All in counts and seconds. The drive interpolates linearly between the last two setpoints
over each SYNC period (as CSP drives do) and integrates in substeps for stability.
"""

from __future__ import annotations

import math

from controller.config import SimulatorConfig

SUBSTEPS = 8


class Servo:
    def __init__(self, cfg: SimulatorConfig, position: float = 0.0) -> None:
        self.cfg = cfg
        self.position = position  # counts
        self.velocity = 0.0  # counts/s
        self.stalled = False
        self._omega = 2.0 * math.pi * cfg.velocity_bandwidth_hz

    def follow(self, ref_from: float, ref_to: float, velocity_ff: float, dt_s: float) -> None:
        """One SYNC period following the interpolated reference with velocity feed-forward."""
        h = dt_s / SUBSTEPS
        cfg = self.cfg
        for k in range(1, SUBSTEPS + 1):
            ref = ref_from + (ref_to - ref_from) * (k / SUBSTEPS)
            v_cmd = cfg.kv * velocity_ff + cfg.kp * (ref - self.position)
            self._integrate(self._omega * (v_cmd - self.velocity), h)

    def brake(self, decel: float, dt_s: float) -> None:
        """The drive's own stop ramp (quick stop, fault reaction): velocity to zero at decel."""
        h = dt_s / SUBSTEPS
        for _ in range(SUBSTEPS):
            step = min(abs(self.velocity), decel * h)
            self._integrate(-math.copysign(step / h, self.velocity) if step else 0.0, h)

    def hold(self, target: float, dt_s: float) -> None:
        self.follow(target, target, 0.0, dt_s)

    def _integrate(self, accel: float, h: float) -> None:
        if self.stalled:  # the load blocks the motor
            self.velocity = 0.0
            return
        accel -= self.cfg.friction * self.velocity
        limit = self.cfg.accel_limit
        accel = max(-limit, min(limit, accel))
        self.velocity += accel * h
        self.position += self.velocity * h
