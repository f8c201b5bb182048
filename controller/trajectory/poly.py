"""The one constant-jerk polynomial every part evaluates (seed eqs. 5.7-5.9 and 5.11-5.13).

Plain arithmetic, so the same expression serves floats (planning, the cycle's ``at``) and
numpy arrays (``sample``), in nested (Horner) form for the fewest operations and roundings.
It is typed for floats: the compiled planner (native.py) then works on unboxed floats;
arrays go through this same function interpreted (``Trajectory.sample`` takes it from the
pure-Python module, which a compiled copy leaves in place).
"""

from __future__ import annotations

from typing import Final

# An acceleration within this of zero, relative to the acceleration limit, is rounding left
# by a piece planned to end at a = 0: taken as 0, or a long cruise would integrate it.
A_DUST: Final = 1e-12


def evaluate(p: float, v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    """(p, v, a) after ``t`` at constant jerk ``j`` from (p, v, a)."""
    return (
        p + t * (v + t * (a / 2.0 + t * j / 6.0)),
        v + t * (a + t * j / 2.0),
        a + t * j,
    )


def apex_speed(v: float, a: float, j: float, d: float) -> float:
    """The speed where a piece from (v, a) at jerk ``j``, ``d`` long, brings a to 0 inside
    it, else its start speed ``v``: along a piece |v| peaks at its ends or there."""
    if j != 0.0 and 0.0 < -a / j < d:
        return v - 0.5 * a * a / j
    return v
