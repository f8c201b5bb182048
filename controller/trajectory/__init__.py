"""Constant-jerk S-curve trajectories: pure math, no I/O, no clocks.

>>> from controller.trajectory import Limits, State, plan_move
>>> traj = plan_move(State(p=0.0), 100.0, Limits(vmax=50.0, amax=200.0, jmax=2000.0))
>>> p, v, a, j = traj.at(traj.duration)
>>> round(p, 9), v
(100.0, 0.0)
"""

from controller.trajectory.planner import (
    SYNC_MODES,
    plan_move,
    plan_sync,
    plan_velocity,
    sync_mode,
)
from controller.trajectory.profile import Segment, Trajectory
from controller.trajectory.types import Limits, PlanningError, State

__all__ = [
    "SYNC_MODES",
    "Limits",
    "PlanningError",
    "Segment",
    "State",
    "Trajectory",
    "plan_move",
    "plan_sync",
    "plan_velocity",
    "sync_mode",
]
