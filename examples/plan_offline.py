"""Plan a move offline, no bus: its duration, peaks and samples as numpy arrays.

python examples/plan_offline.py
"""

import numpy as np

from controller.trajectory import Limits, State, plan_move

limits = Limits(vmax=100.0, amax=1000.0, jmax=10_000.0)  # mm/s, mm/s^2, mm/s^3
# From 0 mm while moving away at 40 mm/s: it brakes, reverses and arrives at rest at 60 mm.
traj = plan_move(State(p=0.0, v=-40.0), 60.0, limits)
t = np.linspace(0.0, traj.duration, 1001)
p, v, a, j = traj.sample(t)
print(f"duration {traj.duration:.4f} s, {len(traj.segments)} segments")
print(f"peak velocity {np.abs(v).max():.3f} mm/s, peak acceleration {np.abs(a).max():.1f} mm/s^2")
print(f"ends at {traj.at(traj.duration)[0]:.6f} mm")
