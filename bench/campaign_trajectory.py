"""A large seeded campaign of the planner against Ruckig (the suite runs a smaller one).

The worst cases printed are the slowest against Ruckig if any is slower, else the largest
differences either way.

    python bench/campaign_trajectory.py [--cases 1000000] [--seed 1] [--processes 2]

Families, each drawn over limit ratios from 1e-6 to 1e9 (vmax*jmax/amax^2 and amax/jmax
spanning those, one limit sometimes set huge to mean "none"): a move from a state strictly
inside the limits (symmetric, and per-direction asymmetric where the move does not reverse);
the same arriving at a target velocity (and acceleration); a replan from a state sampled on
a plan; arriving moving with a minimum duration of 1 to 3 times the least (Ruckig's own
minimum_duration: that time, or where none can take it the least above it); no jerk limit
(jmax inf, or vmax*jmax/amax^2 from 1e12 to 1e18; to rest or moving); a replan of a plan
arriving moving (half of them accelerating) from its own state 1e-13..1e-3 of its duration
before the end ("detour" where what is left grows by more than 1e-6 of the plan); tiny
moves from rest at a position far out (1e-15..1e-9 of it: a few ulps up); asymmetric limits
arriving accelerating, and a minimum duration arriving accelerating. Plans of
any length are planned (none is refused for its duration). Every trajectory must end at its
target state as its own segments integrate (1e-9 relative), keep its limits (1e-9, sampled
densely), and take Ruckig's time to 1e-6 (where Ruckig finds one that ends at the target
state, and, where ours is slower, keeps the limits; never slower), or to what the inputs'
rounding means in time where that is more (``rounding_s``). Reports counts per family and
the worst cases.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.trajectory import Limits, PlanningError, State, plan_move
from controller.trajectory.shapes import stop_velocity
from tests.trajectory_oracle import Oracle

FAMILIES = (
    "inside",
    "asymmetric",
    "target_velocity",
    "target_acceleration",
    "replan",
    "minimum_duration",
    "no_jerk_limit",
    "replan_near_end",
    "tiny_at_offset",
    "asymmetric_accelerating",
    "minimum_duration_accelerating",
)


def _limits(rng: np.random.Generator, asymmetric: bool, jerk_free: bool = False) -> Limits:
    amax = 10.0 ** rng.uniform(-3, 3)
    jmax = amax / 10.0 ** rng.uniform(-3, 3)  # amax/jmax: the time to reach amax
    vmax = 10.0 ** rng.uniform(-6, 9) * amax * amax / jmax  # vmax*jmax/amax^2 1e-6..1e9
    if jerk_free:  # no jerk limit, or one so high that vmax*jmax/amax^2 is 1e12..1e18
        jmax = math.inf if rng.random() < 0.5 else 10.0 ** rng.uniform(12, 18) * amax**2 / vmax
    if rng.random() < 0.05:
        amax = 1e12 * amax  # "no limit"
    dmax = amax * 10.0 ** rng.uniform(-1.5, 1.5) if asymmetric else None
    return Limits(vmax=vmax, amax=amax, jmax=jmax, dmax=dmax)


def _start(rng: np.random.Generator, lim: Limits) -> State | None:
    a_cap = min(lim.amax, lim.decel, 4.0 * math.sqrt(2.0 * lim.jmax * lim.vmax))
    v0 = rng.uniform(-1, 1) * lim.vmax
    a0 = rng.uniform(-1, 1) * a_cap * 0.999
    if abs(stop_velocity(v0, a0, lim.jmax)) >= 0.999 * lim.vmax:
        return None
    return State(rng.uniform(-10, 10), v0, a0)  # the position: scaled to the move


def _end_ok(traj, target: float, vt: float, lim: Limits, at: float = 0.0) -> bool:
    if not traj.segments:  # already there
        p, v, a, _ = traj.at(0.0)
    else:
        s = traj.segments[-1]
        t = s.duration
        p = s.p + t * (s.v + t * (s.a / 2 + t * s.jerk / 6))
        v = s.v + t * (s.a + t * s.jerk / 2)
        a = s.a + t * s.jerk
    scale = max(1.0, abs(target), *(abs(x.p) for x in traj.segments))
    return (abs(p - target) <= 1e-9 * scale and abs(v - vt) <= 1e-9 * lim.vmax
            and abs(a - at) <= 1e-9 * lim.amax)  # fmt: skip


def _limits_ok(traj, lim: Limits) -> bool:
    _p, v, a, j = traj.sample(np.linspace(0.0, traj.duration, 2001))
    speeding = a * v > 0
    return bool(np.max(np.abs(v)) <= lim.vmax * (1 + 1e-9)
                and np.all(np.abs(a[speeding]) <= lim.amax * (1 + 1e-9))
                and np.all(np.abs(a[~speeding]) <= lim.decel * (1 + 1e-9) + 1e-12 * lim.amax)
                and np.max(np.abs(j)) <= lim.jmax * (1 + 1e-9))  # fmt: skip


def _oracle_within(oracle: Oracle, lim: Limits) -> bool:
    """Whether Ruckig's last trajectory keeps vmax and the acceleration limits (1e-6, at
    2,001 points): asked where ours is slower, since at extreme ratios Ruckig's can pass
    vmax (by 2.5% with jmax = inf in one case)."""
    for t in np.linspace(0.0, oracle.out.duration, 2001):
        _, v, a = oracle.out.at_time(float(t))
        if abs(v[0]) > lim.vmax * (1 + 1e-6) or abs(a[0]) > max(lim.amax, lim.decel) * (1 + 1e-6):
            return False
    return True


def run(args: tuple[int, int, int]) -> dict:
    seed, family_index, cases = args
    family = FAMILIES[family_index]
    rng = np.random.default_rng([seed, family_index])
    oracle = Oracle()
    out = {"family": family, "cases": 0, "refused": 0, "end": 0, "limits": 0, "slower": 0,
           "faster": 0, "detour": 0, "oracle_none": 0, "oracle_inexact": 0, "reverses": 0,
           "worst": [], "why": {}, "detours": []}  # fmt: skip
    asymmetric = family in ("asymmetric", "asymmetric_accelerating")
    with_duration = family in ("minimum_duration", "minimum_duration_accelerating")
    while out["cases"] < cases:
        try:
            lim = _limits(rng, asymmetric, family == "no_jerk_limit")
        except PlanningError:
            continue
        start = _start(rng, lim)
        if start is None:
            continue
        # Distances from a hundredth of the shapes' own scale to 100 times it, positions of
        # the same size (a move far below the positions' rounding means nothing).
        scale = (lim.vmax * lim.vmax / lim.amax + lim.amax**3 / lim.jmax**2) * 10.0 ** rng.uniform(
            -2, 2
        )
        start = State(start.p * scale, start.v, start.a)
        target = start.p + rng.uniform(-1, 1) * scale
        if family == "tiny_at_offset":  # from rest, 1e-15..1e-9 of a position far out
            start = State(math.copysign(10.0 ** rng.uniform(0, 8), start.p) * scale)
            target = start.p * (1.0 + math.copysign(10.0 ** rng.uniform(-15, -9), target))
        accelerating = family in ("target_acceleration", "asymmetric_accelerating",
                                  "minimum_duration_accelerating")  # fmt: skip
        moving = accelerating or family in ("target_velocity", "minimum_duration")
        if family == "no_jerk_limit":
            moving = rng.random() < 0.5
        if family == "replan_near_end":
            moving, accelerating = True, rng.random() < 0.5
        vt = rng.uniform(-1, 1) * lim.vmax * 0.999 if moving else 0.0
        at = 0.0
        if accelerating or with_duration:
            if lim.decel != lim.amax and not asymmetric:
                lim = Limits(vmax=lim.vmax, amax=lim.amax, jmax=lim.jmax)  # Ruckig's: one per sign
            at_limit = min(lim.amax, lim.decel)  # (the one a moving end may have)
            at = rng.uniform(-1, 1) * at_limit * 0.999 if accelerating else 0.0
            if abs(vt - at * abs(at) / (2.0 * lim.jmax)) > 0.999 * lim.vmax:
                continue  # reachable only through a speed above vmax: refused
        forward = target >= start.p
        way = 1.0 if forward else -1.0
        if asymmetric and (start.v * way < 0 or stop_velocity(start.v, start.a, lim.jmax) * way < 0
                           or vt * way < 0):  # fmt: skip
            continue  # a reversal: Ruckig's per-sign limits are not ours
        out["cases"] += 1
        wanted = None
        try:
            traj = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at)
            if family == "replan":
                p, v, a, _ = traj.at(rng.uniform(0, traj.duration))
                start = State(p, v, a)
                traj = plan_move(start, target, lim)
            if family == "replan_near_end":
                # Replanned an instant before the end (1e-13..1e-3 of the plan): what is
                # left is the plan's own tail, no detour.
                base_s = traj.duration
                left_s = base_s * 10.0 ** rng.uniform(-13, -3)
                p, v, a, _ = traj.at(base_s - left_s)
                start = State(p, v, a)
                traj = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at)
                if traj.duration - left_s > 1e-6 * base_s:
                    out["detour"] += 1
                    out["detours"].append((traj.duration / left_s, repr(start), target, vt, at,
                                           repr(lim), left_s))  # fmt: skip
            if with_duration:
                wanted = traj.duration * rng.uniform(1.0, 3.0)
                traj = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at,
                                 minimum_duration=wanted)  # fmt: skip
                if traj.duration < wanted * (1.0 - 1e-9):
                    out["end"] += 1  # shorter than asked: counted as a wrong end
        except PlanningError as err:
            out["refused"] += 1
            why = " ".join(str(err).split()[:3])
            out["why"][why] = out["why"].get(why, 0) + 1
            continue
        if not _end_ok(traj, target, vt, lim, at):
            out["end"] += 1
        if not _limits_ok(traj, lim):
            out["limits"] += 1
        if asymmetric:
            v = traj.sample(np.linspace(0.0, traj.duration, 501))[1]
            if np.any(v * (1 if forward else -1) < -1e-12 * lim.vmax):
                out["reverses"] += 1  # it overshoots and comes back: per-sign limits differ
                continue
        expected = oracle.move([(start.p, start.v, start.a)], [target], [lim], [forward],
                               target_velocities=[vt], target_accelerations=[at],
                               minimum_duration=wanted)  # fmt: skip
        if math.isnan(expected):
            out["oracle_none"] += 1
            continue
        p_end, v_end, a_end = oracle.end_states()[0]
        if (
            # (to the move: a tiny move's oracle at 1e-9 of its position could end anywhere)
            abs(p_end - target) > max(1e-9 * abs(target - start.p), 2.0 * math.ulp(target))
            or abs(v_end - vt) > 1e-9 * lim.vmax
            or abs(a_end - at) > 1e-9 * lim.amax
        ):
            out["oracle_inexact"] += 1  # Ruckig ends off the target: its time is no oracle
            continue
        rel = traj.duration / expected - 1.0 if expected > 0.0 else traj.duration
        beyond = abs(traj.duration - expected) > max(1e-6 * expected,
                                                     rounding_s(start, vt, at, lim))  # fmt: skip
        if beyond and rel > 0.0 and traj.duration - expected <= _ulp_s(start, target, vt, at, lim):
            out["oracle_inexact"] += 1  # Ruckig's is quicker by an ulp of the positions
            continue
        if beyond and rel > 0.0 and not _oracle_within(oracle, lim):
            out["oracle_inexact"] += 1  # Ruckig's is quicker by passing a limit: no oracle
            continue
        if beyond and rel > 0.0:
            out["slower"] += 1
        elif beyond:
            out["faster"] += 1
        if beyond:
            out["worst"].append((rel, repr(start), target, vt, at, repr(lim), wanted))
    slowest = sorted((w for w in out["worst"] if w[0] > 0), key=lambda w: -w[0])[:3]
    out["worst"] = slowest or sorted(out["worst"], key=lambda w: -abs(w[0]))[:3]
    return out


def rounding_s(start: State, vt: float, at: float, lim: Limits) -> float:
    """The time the inputs' last bits stand for: a ramp between two accelerations (or a
    speed change) each known to an ulp cannot be timed better than their rounding over
    the jerk (the acceleration). A replan an instant before a moving end is such a ramp,
    between accelerations 1e-12 of themselves apart: its length is known to 1e-5."""
    a_top = max(abs(start.a), abs(at))
    v_top = max(abs(start.v), abs(vt))
    return 8.0 * sys.float_info.epsilon * (a_top / lim.jmax + v_top / lim.amax)


def _ulp_s(start: State, target: float, vt: float, at: float, lim: Limits) -> float:
    """The time an ulp of the target stands for: how much sooner the move ends one ulp
    short of it. Ruckig's end counts as on the target within two ulps of its position,
    and at a far offset a tiny move is a few ulps long: Ruckig's can stop most of an ulp
    short, on a position that rounds onto the target (its profile's own distance shows
    it), and be quicker by that much."""
    short = target - math.copysign(math.ulp(target), target - start.p)
    took = plan_move(start, target, lim, target_velocity=vt, target_acceleration=at).duration
    return took - plan_move(start, short, lim, target_velocity=vt,
                            target_acceleration=at).duration  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--family", choices=FAMILIES, help="only this family")
    args = ap.parse_args()
    per = args.cases // len(FAMILIES)
    jobs = [
        (args.seed * 1000 + k, i, per // 10)
        for i in range(len(FAMILIES))
        for k in range(10)
        if args.family in (None, FAMILIES[i])
    ]
    with multiprocessing.Pool(args.processes) as pool:
        results = pool.map(run, jobs)
    print("| family | cases | refused | end off | limit passed | slower than Ruckig | faster | "
          "detour | Ruckig found none | Ruckig off its target |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for family in FAMILIES:
        rs = [r for r in results if r["family"] == family]
        if not rs:
            continue
        keys = (
            "cases",
            "refused",
            "end",
            "limits",
            "slower",
            "faster",
            "detour",
            "oracle_none",
            "oracle_inexact",
        )
        total = {k: sum(r[k] for r in rs) for k in keys}
        print(f"| {family} | {total['cases']} | {total['refused']} | {total['end']} | "
              f"{total['limits']} | {total['slower']} | {total['faster']} | {total['detour']} | "
              f"{total['oracle_none']} | {total['oracle_inexact']} |")  # fmt: skip
        whys: dict[str, int] = {}
        for r in rs:
            for k, n in r["why"].items():
                whys[k] = whys.get(k, 0) + n
        if whys:
            print(f"    refused: {whys}")
        for r in rs:
            for w in r["worst"][:1]:
                print(f"    worst: {w}")
            for w in r["detours"][:1]:
                print(f"    detour (x the time left): {w}")


if __name__ == "__main__":
    main()
