"""The one constant-jerk polynomial every part evaluates (seed eqs. 5.7-5.9 and 5.11-5.13).

Plain arithmetic, so the same expression serves floats (planning, the cycle's ``at``) and
numpy arrays (``sample``), in nested (Horner) form for the fewest operations and roundings.
It is typed for floats: the compiled planner (native.py) then works on unboxed floats;
arrays go through this same function interpreted (``Trajectory.sample`` takes it from the
pure-Python module, which a compiled copy leaves in place).
"""

from __future__ import annotations

# An acceleration within this of zero, relative to the acceleration limit, is rounding left
# by a piece planned to end at a = 0: taken as 0, or a long cruise would integrate it.
A_DUST = 1e-12


def evaluate(p: float, v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    """(p, v, a) after ``t`` at constant jerk ``j`` from (p, v, a)."""
    return (
        p + t * (v + t * (a / 2.0 + t * j / 6.0)),
        v + t * (a + t * j / 2.0),
        a + t * j,
    )
