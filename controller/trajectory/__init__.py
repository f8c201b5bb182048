"""Constant-jerk S-curve trajectories: pure math, no I/O, no clocks.

The planner runs compiled (mypyc) where setup.py could build it from these very sources,
else as the pure-Python source: ``IMPLEMENTATION`` says which (``native.py``).

>>> from controller.trajectory import Limits, State, plan_move
>>> traj = plan_move(State(p=0.0), 100.0, Limits(vmax=50.0, amax=200.0, jmax=2000.0))
>>> p, v, a, j = traj.at(traj.duration)
>>> round(p, 9), v
(100.0, 0.0)
"""

from controller.trajectory.native import compiled_modules
from controller.trajectory.planner import bounded, plan_move, plan_velocity
from controller.trajectory.profile import Segment, Trajectory
from controller.trajectory.sync import SYNC_MODES, line_limits, line_start, plan_sync, sync_mode
from controller.trajectory.types import LIMIT_NAMES, Limits, PlanningError, State

_compiled, IMPLEMENTATION = compiled_modules()
if _compiled is not None:
    # (mypyc drops docstrings: help() on these shows none; the sources beside them have them.
    # A documented Python wrapper would cost about 1 us a plan, 10%.)
    plan_move = _compiled["planner"].plan_move
    plan_sync = _compiled["sync"].plan_sync
    plan_velocity = _compiled["planner"].plan_velocity
    sync_mode = _compiled["sync"].sync_mode
    bounded = _compiled["planner"].bounded
    line_limits = _compiled["sync"].line_limits
    line_start = _compiled["sync"].line_start
    Segment = _compiled["profile"].Segment  # type: ignore[misc]
    Trajectory = _compiled["profile"].Trajectory  # type: ignore[misc]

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
