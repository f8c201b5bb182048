"""The virtual drive's homing (CiA 402 mode 6): its own search for a switch or an index pulse.

Positions here are physical: counts in the drive's power-up frame, where the switches are
(``SimulatorConfig``): a home switch active at and above ``home_switch``, limit switches
active at and beyond ``negative_limit`` / ``positive_limit``, an index pulse at every multiple
of ``index_pulse_counts``. A method is a list of phases, each a direction, a speed and what
ends it (a switch becoming active or inactive, the next index pulse); a phase whose ending
already holds when it starts is skipped. The last phase's event is home: its position is
exact (a drive latches its encoder at the switch edge or the index pulse), however fast the
motor crossed it. The reference moves at the phase's speed with the configured acceleration,
brakes to a stop after each event, and the servo follows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from controller.config import SimulatorConfig

SEARCH, ZERO = "search", "zero"


class Signal(Enum):
    HOME = "home switch"
    NEGATIVE_LIMIT = "negative limit switch"
    POSITIVE_LIMIT = "positive limit switch"
    INDEX = "index pulse"


@dataclass(frozen=True)
class Phase:
    direction: int  # +1 / -1
    speed: str  # SEARCH or ZERO
    signal: Signal
    active: bool = True  # ends when the signal becomes this (an index pulse: when passed)


_P, _N = 1, -1
# CiA 402 homing methods: 1/2 limit switch then index, 17/18 limit switch, 19-22 home switch
# (19/20 with the switch active on the positive side, here every home switch is; 21/22 the
# mirror: approached from the other side), 33/34 index pulse, 35/37 the current position.
METHODS: dict[int, tuple[Phase, ...]] = {
    1: (Phase(_N, SEARCH, Signal.NEGATIVE_LIMIT), Phase(_P, ZERO, Signal.NEGATIVE_LIMIT, False),
        Phase(_P, ZERO, Signal.INDEX)),
    2: (Phase(_P, SEARCH, Signal.POSITIVE_LIMIT), Phase(_N, ZERO, Signal.POSITIVE_LIMIT, False),
        Phase(_N, ZERO, Signal.INDEX)),
    17: (Phase(_N, SEARCH, Signal.NEGATIVE_LIMIT), Phase(_P, ZERO, Signal.NEGATIVE_LIMIT, False)),
    18: (Phase(_P, SEARCH, Signal.POSITIVE_LIMIT), Phase(_N, ZERO, Signal.POSITIVE_LIMIT, False)),
    # The home switch's falling edge, found moving down from above it.
    19: (Phase(_P, SEARCH, Signal.HOME), Phase(_N, ZERO, Signal.HOME, False)),
    # Its rising edge, found moving up from below it.
    20: (Phase(_P, SEARCH, Signal.HOME), Phase(_N, SEARCH, Signal.HOME, False),
         Phase(_P, ZERO, Signal.HOME)),
    # The same edges, the first search going down.
    21: (Phase(_N, SEARCH, Signal.HOME, False), Phase(_P, ZERO, Signal.HOME)),
    22: (Phase(_N, SEARCH, Signal.HOME, False), Phase(_P, SEARCH, Signal.HOME),
         Phase(_N, ZERO, Signal.HOME, False)),
    33: (Phase(_N, ZERO, Signal.INDEX),),
    34: (Phase(_P, ZERO, Signal.INDEX),),
    35: (),
    37: (),
}  # fmt: skip
SUPPORTED = tuple(sorted(METHODS))


def signal_active(cfg: SimulatorConfig, signal: Signal, position: float) -> bool:
    if signal is Signal.HOME:
        return position >= cfg.home_switch
    if signal is Signal.NEGATIVE_LIMIT:
        return position <= cfg.negative_limit
    if signal is Signal.POSITIVE_LIMIT:
        return position >= cfg.positive_limit
    return False  # the index pulse is an event, not a level


def on_limit_switch(cfg: SimulatorConfig, position: float) -> bool:
    return position <= cfg.negative_limit or position >= cfg.positive_limit


class HomingRun:
    """One homing from ``position`` (physical counts): call ``step`` once per period."""

    def __init__(self, cfg: SimulatorConfig, method: int, speed_search: float,
                 speed_zero: float, acceleration: float, position: float) -> None:  # fmt: skip
        self.cfg = cfg
        self.method = method
        self.phases = list(METHODS[method])
        self.speeds = {SEARCH: float(speed_search), ZERO: float(speed_zero)}
        self.acceleration = float(acceleration)
        self.reference = float(position)
        self.velocity = 0.0  # of the reference, counts/s
        self.home: float | None = float(position) if not self.phases else None
        self.error: str | None = None
        self.halted = False  # controlword bit 4 cleared: stopped, neither attained nor an error
        self.done = not self.phases
        self._braking = False
        self._phase_start = float(position)
        self._index_at: float | None = None
        if self.phases and (min(self.speeds.values()) <= 0.0 or self.acceleration <= 0.0):
            self.error = "speed or acceleration is 0"
            self.done = True
        self._begin(position)

    def _begin(self, position: float) -> None:
        """Start the next phase (skipping those whose ending already holds)."""
        while self.phases:
            phase = self.phases[0]
            if phase.signal is Signal.INDEX:
                n = self.cfg.index_pulse_counts
                k = (
                    math.floor(position / n) + 1
                    if phase.direction > 0
                    else math.ceil(position / n) - 1
                )
                self._index_at = float(k * n)
                break
            if signal_active(self.cfg, phase.signal, position) != phase.active:
                break
            self.phases.pop(0)  # already so: e.g. a home-switch method started on the switch
            if not self.phases:  # the start itself is the last event: home is here
                self.home = position
        self._phase_start = position

    def step(self, position: float, dt: float) -> float:
        """The reference for the next period, from the motor's ``position`` (physical)."""
        if self.done:
            return self.reference
        if not self._braking and self.phases:
            phase = self.phases[0]
            self._accelerate(phase.direction * self.speeds[phase.speed], dt)
            event = self._event(phase, position)
            if event is not None:
                self.phases.pop(0)
                if not self.phases and not self.halted:
                    self.home = event
                self._braking = True
            elif abs(position - self._phase_start) > self.cfg.homing_travel_counts:
                self.error = (f"{phase.signal.value} not found within "
                              f"{self.cfg.homing_travel_counts} counts")  # fmt: skip
                self._braking = True
            elif (
                phase.signal is not Signal.NEGATIVE_LIMIT
                and phase.signal is not (Signal.POSITIVE_LIMIT)
                and on_limit_switch(self.cfg, position)
            ):
                self.error = f"limit switch hit looking for the {phase.signal.value}"
                self._braking = True
        if self._braking:
            self._accelerate(0.0, dt)
            if self.velocity == 0.0:
                self._braking = False
                if self.error is not None or self.halted or not self.phases:
                    self.done = True
                else:
                    self._begin(position)
        self.reference += self.velocity * dt
        return self.reference

    def halt(self) -> None:
        """Brake to a stop (controlword bit 4 cleared during the homing)."""
        if not self.done:
            self.halted = True
            self.phases.clear()
            self._braking = True

    def _accelerate(self, toward: float, dt: float) -> None:
        dv = self.acceleration * dt
        self.velocity = toward if abs(toward - self.velocity) <= dv else (
            self.velocity + math.copysign(dv, toward - self.velocity))  # fmt: skip

    def _event(self, phase: Phase, position: float) -> float | None:
        """Where the phase's event happened, if it has by ``position``."""
        if phase.signal is Signal.INDEX:
            assert self._index_at is not None
            passed = (position - self._index_at) * phase.direction >= 0.0
            return self._index_at if passed else None
        if signal_active(self.cfg, phase.signal, position) != phase.active:
            return None
        edges = {Signal.HOME: self.cfg.home_switch, Signal.NEGATIVE_LIMIT: self.cfg.negative_limit,
                 Signal.POSITIVE_LIMIT: self.cfg.positive_limit}  # fmt: skip
        return float(edges[phase.signal])
