"""Trajectory speed, side by side with Ruckig's Python binding on the same inputs (one run).

    python bench/bench_trajectory.py [N]

Reports medians and p99 in microseconds, and ratios against Ruckig measured in this run.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from ruckig import InputParameter, Ruckig, Synchronization
from ruckig import Trajectory as RuckigTrajectory

from controller.trajectory import Limits, State, plan_move, plan_sync


def _times(fn, inputs) -> np.ndarray:
    out = np.empty(len(inputs))
    for i, x in enumerate(inputs):
        t0 = time.perf_counter_ns()
        fn(x)
        out[i] = (time.perf_counter_ns() - t0) / 1e3
    return out


def _paired(ours, theirs, inputs, block: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Both timed on the same inputs, in alternating blocks of ``block`` calls: this
    machine's speed drifts by 2x over seconds, which timing all of one and then all of the
    other would put into the ratio. Each block starts with an untimed call, so each runs
    warm, as in a loop of its own (one call of each in turn would time both with the
    other's code in the cache)."""
    a, b = np.empty(len(inputs)), np.empty(len(inputs))
    for lo in range(0, len(inputs), block):
        chunk = inputs[lo : lo + block]
        for fn, out in ((ours, a), (theirs, b)):
            fn(chunk[0])
            out[lo : lo + len(chunk)] = _times(fn, chunk)
    return a, b


def main(n: int = 20_000) -> None:
    rng = np.random.default_rng(0)
    lim = Limits(vmax=1.0, amax=2.0, jmax=10.0)
    cases = [(float(rng.uniform(-0.9, 0.9)), float(rng.uniform(-1, 1)), float(rng.normal() * 3))
             for _ in range(n)]  # fmt: skip
    otg, inp, out = Ruckig(1), InputParameter(1), RuckigTrajectory(1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0], [2.0], [10.0]
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]

    def ruckig_plan(c) -> None:
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [c[0]], [c[1]]
        inp.target_position = [c[2]]
        otg.calculate(inp, out)

    ours, theirs = _paired(lambda c: plan_move(State(0.0, c[0], c[1]), c[2], lim), ruckig_plan,
                           cases)  # fmt: skip
    traj = plan_move(State(), 3.0, lim)
    otg.calculate(_rest_to(inp, 3.0), out)  # the same move, for at_time
    ts = list(rng.uniform(0, traj.duration, n))
    at_ours, at_theirs = _paired(traj.at, out.at_time, ts)
    grid = np.linspace(0, traj.duration, 10_000)
    sample = _times(lambda _: traj.sample(grid), range(200))
    rows = [("plan_move", ours, theirs), ("at(t)", at_ours, at_theirs)]
    rows += _sync_rows(rng, n // 5)
    rows.append(_accelerating_row(rng, n // 5))
    print("| operation | ours median | ours p99 | Ruckig median | Ruckig p99 | ratio (median) "
          "| ratio (p99) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, a, b in rows:
        print(f"| {name} | {np.median(a):.1f} us | {np.percentile(a, 99):.1f} us | "
              f"{np.median(b):.2f} us | {np.percentile(b, 99):.2f} us | "
              f"{np.median(a) / np.median(b):.1f}x | "
              f"{np.percentile(a, 99) / np.percentile(b, 99):.1f}x |")  # fmt: skip
    print(
        f"| sample(10,000 points) | {np.median(sample):.0f} us | "
        f"{np.percentile(sample, 99):.0f} us | | | | |"
    )


def _rest_to(inp: InputParameter, target: float) -> InputParameter:
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position = [target]
    return inp


def _accelerating_row(rng: np.random.Generator, n: int) -> tuple[str, np.ndarray, np.ndarray]:
    """plan_move to a moving, accelerating target state (the library's rare path: every
    transition shape after each push that can reach is scanned) against Ruckig on the same
    inputs."""
    lim = Limits(vmax=1.0, amax=2.0, jmax=10.0)
    cases = [
        tuple(float(x) for x in (rng.uniform(-0.9, 0.9), rng.uniform(-1, 1), rng.normal() * 3,
                                 rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)))
        for _ in range(n)
    ]  # fmt: skip
    otg, inp, out = Ruckig(1), InputParameter(1), RuckigTrajectory(1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0], [2.0], [10.0]

    def ruckig_plan(c) -> None:
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [c[0]], [c[1]]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [c[2]], [c[3]], [c[4]]
        otg.calculate(inp, out)

    def ours(c) -> None:
        plan_move(State(0.0, c[0], c[1]), c[2], lim, target_velocity=c[3], target_acceleration=c[4])

    return "plan_move to (p, v, a != 0)", *_paired(ours, ruckig_plan, cases)


def _sync_rows(rng: np.random.Generator, n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """plan_sync for 3 axes against Ruckig's 3-DoF calculate: phase from rest (a straight
    line), time from moving starts (the faster axes stretched)."""
    lim = Limits(vmax=1.0, amax=2.0, jmax=10.0)
    otg, inp, out = Ruckig(3), InputParameter(3), RuckigTrajectory(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1.0] * 3, [2.0] * 3, [10.0] * 3
    rows = []
    for name, sync, moving in (("phase", Synchronization.Phase, False),
                               ("time", Synchronization.Time, True)):  # fmt: skip
        cases = []
        for _ in range(n):
            v = rng.uniform(-0.9, 0.9, 3) if moving else np.zeros(3)
            a = rng.uniform(-1, 1, 3) if moving else np.zeros(3)
            targets = [float(x) for x in rng.normal(size=3) * 3]
            cases.append(
                ([State(0.0, float(vi), float(ai)) for vi, ai in zip(v, a, strict=True)], targets)
            )
        inp.synchronization = sync

        def ruckig_sync(c) -> None:
            inp.current_position = [0.0] * 3
            inp.current_velocity = [s.v for s in c[0]]
            inp.current_acceleration = [s.a for s in c[0]]
            inp.target_position = c[1]
            otg.calculate(inp, out)

        label = f"plan_sync, 3 axes, {name}" + (" (moving starts)" if moving else " (from rest)")
        rows.append((label, *_paired(lambda c, mode=name: plan_sync(c[0], c[1], lim, mode),
                                     ruckig_sync, cases)))  # fmt: skip
    return rows


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20_000)
