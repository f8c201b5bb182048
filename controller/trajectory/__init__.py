"""Constant-jerk S-curve trajectories: pure math, no I/O, no clocks.

The planner runs compiled (mypyc) where setup.py could build it from these very sources,
else as the pure-Python source: ``IMPLEMENTATION`` says which (``native.py``).

>>> from controller.trajectory import Limits, State, plan_move
>>> traj = plan_move(State(p=0.0), 100.0, Limits(vmax=50.0, amax=200.0, jmax=2000.0))
>>> p, v, a, j = traj.at(traj.duration)
>>> round(p, 9), v
(100.0, 0.0)
"""

import functools
from collections.abc import Callable
from typing import Any

from controller.trajectory.native import compiled_modules
from controller.trajectory.planner import bounded, plan_move, plan_velocity
from controller.trajectory.profile import Segment, Trajectory
from controller.trajectory.sync import SYNC_MODES, line_limits, line_start, plan_sync, sync_mode
from controller.trajectory.types import LIMIT_NAMES, Limits, PlanningError, State


def _documented(compiled: Callable[..., Any], source: Callable[..., Any]) -> Callable[..., Any]:
    """``compiled`` under the name, docstring and signature of ``source``, its pure-Python
    original: mypyc drops them, and help() is how a user reads the API (about 0.2 us a
    call, 3% of a plan_move)."""

    @functools.wraps(source)
    def call(*args: Any, **kwargs: Any) -> Any:
        return compiled(*args, **kwargs)

    return call


_compiled, IMPLEMENTATION = compiled_modules()
if _compiled is not None:
    _planner, _sync, _profile = _compiled["planner"], _compiled["sync"], _compiled["profile"]
    plan_move = _documented(_planner.plan_move, plan_move)
    plan_sync = _documented(_sync.plan_sync, plan_sync)
    plan_velocity = _documented(_planner.plan_velocity, plan_velocity)
    sync_mode = _documented(_sync.sync_mode, sync_mode)
    bounded = _documented(_planner.bounded, bounded)
    line_limits = _documented(_sync.line_limits, line_limits)
    line_start = _documented(_sync.line_start, line_start)
    # The classes take their docstrings (their methods' stay in the source: a compiled
    # method's __doc__ cannot be set, and at() runs every cycle).
    _profile.Segment.__doc__, _profile.Trajectory.__doc__ = Segment.__doc__, Trajectory.__doc__
    Segment = _profile.Segment  # type: ignore[misc]
    Trajectory = _profile.Trajectory  # type: ignore[misc]

__all__ = [
    "IMPLEMENTATION",
    "LIMIT_NAMES",
    "SYNC_MODES",
    "Limits",
    "PlanningError",
    "Segment",
    "State",
    "Trajectory",
    "bounded",
    "line_limits",
    "line_start",
    "plan_move",
    "plan_sync",
    "plan_velocity",
    "sync_mode",
]
