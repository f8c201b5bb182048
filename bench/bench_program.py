"""How long does a 1,000-step motion program take to check and plan before anything moves?

    python bench/bench_program.py [--steps 1000] [--repeats 5]

Three programs of ``--steps`` steps each, parsed and planned whole (``program.parse`` and
``program.predict``, what `motion run` does before the bus is touched): one axis stepping
back and forth with every step buffered (exact stops), the same with every same-direction
join blended (``blend_low``: one chain), and a two-axis zigzag path with every corner
blended within 0.5 mm (``blend_tolerance``). The baseline, in the same run, is the planner
alone: one ``plan_move`` per step, from rest to rest, the least any program costs. Medians of
``--repeats`` runs; the target is under a second per program.
"""

from __future__ import annotations

import argparse
import statistics
import time

from controller import program
from controller.config import parse
from controller.trajectory import State, plan_move

CFG = parse({"axis": [{"name": "x"}, {"name": "y", "cia402": {"node_id": 2}}],
             "loop": {"realtime": "off"}})  # fmt: skip


def _programs(n: int) -> dict[str, dict]:
    # Forward in steps of 0.5 mm, back every 10th step: blends join same-direction moves.
    targets, p = [], 0.0
    for i in range(n):
        p += -4.0 if i % 10 == 9 else 0.5
        targets.append(round(p, 6))
    buffered = [{"move": {"x": t}} for t in targets]
    blended = [{"move": {"x": t}, "buffer": "blend_low"} for t in targets]
    path = [{"move": {"x": 2.0 * (i % 2), "y": 0.5 * i}, "blend_tolerance": 0.5}
            for i in range(n)]  # fmt: skip
    path[0].pop("blend_tolerance")
    blended[0].pop("buffer")
    return {"buffered, one axis": {"step": buffered}, "blended, one axis": {"step": blended},
            "path, corners blended": {"step": path}}  # fmt: skip


def _time(fn, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    limits = CFG.axis("x").limits
    start = {"x": 0.0, "y": 0.0}

    def baseline() -> None:
        p = 0.0
        for raw in _programs(args.steps)["buffered, one axis"]["step"]:
            plan_move(State(p), raw["move"]["x"], limits)
            p = raw["move"]["x"]

    base_s = _time(baseline, args.repeats)
    print(f"{args.steps} steps, median of {args.repeats}; baseline (plan_move per step): "
          f"{base_s * 1e3:.1f} ms")  # fmt: skip
    print("| program | check and plan | vs baseline | under 1 s |")
    print("|---|---|---|---|")
    for name, raw in _programs(args.steps).items():
        took_s = _time(lambda raw=raw: program.predict(program.parse(raw, CFG), CFG, start),
                       args.repeats)  # fmt: skip
        print(f"| {name} | {took_s * 1e3:.0f} ms | {took_s / base_s:.1f}x | "
              f"{'yes' if took_s < 1.0 else 'NO'} |")  # fmt: skip


if __name__ == "__main__":
    main()
