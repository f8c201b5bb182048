"""The control loop at 1 kHz with one axis moving, beside a plain ``time.sleep(period)`` loop.

    python bench/bench_loop.py [--seconds 60] [--period-ms 1] [--load] [--guard]

All run in this process, one after the other, for the same time. The baseline wakes with
``time.sleep(period)``; its lateness is each wake's delay past the time it asked for (its
drift against absolute deadlines is worse still, and reported apart). A second baseline is
the bus alone: the same loop and clock, each cycle only python-can's `virtual` sends and
receives of the controller's frames (SYNC and RPDO1 out, TPDO1 and TPDO2 back, drained until
empty), so the work it shows is the bus's share of ours.
Ours runs the whole controller (SYNC + RPDO1 out, the embedded virtual drive answering,
supervision, trajectory) on back-and-forth moves. ``--load`` keeps the other core busy with a
spinning process for the whole run. Reports lateness p50/p99/max, missed deadlines, work per
cycle, CPU as % of one core, and the ratio of the p99s; first, the setpoint guard's cost per
axis-cycle (``--guard``: only that).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import sys
import threading
import time

import can
import numpy as np

from controller.clock import MonotonicClock
from controller.config import parse
from controller.drive.wire import Wire
from controller.guard import SetpointGuard
from controller.loop import Loop
from controller.session import Session, open_bus
from controller.trajectory import State, plan_move


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def plain_sleep_loop(period_s: float, seconds: float) -> dict:
    period_ns = round(period_s * 1e9)
    n = round(seconds / period_s)
    late = np.empty(n, dtype=np.int64)
    cpu0, t0 = _cpu_s(), time.monotonic()
    first = time.monotonic_ns()
    missed = 0
    for i in range(n):
        asked = time.monotonic_ns() + period_ns
        time.sleep(period_s)
        late[i] = time.monotonic_ns() - asked
        if late[i] >= period_ns:
            missed += 1
    wall = time.monotonic() - t0
    drift_ms = (time.monotonic_ns() - first - n * period_ns) / 1e6
    return {"lateness_us": _pct(late), "missed": missed, "cycles": n, "drift_ms": drift_ms,
            "cpu_pct": 100 * (_cpu_s() - cpu0) / wall}  # fmt: skip


def bus_only_loop(period_ms: float, seconds: float) -> dict:
    """The loop with nothing in its cycle but the controller's frames on the virtual bus."""
    cfg = parse({"bus": {"channel": "bench-bus-only"}, "loop": {"period_ms": period_ms}})
    wire = Wire([1])
    sync, rpdo1 = wire.encode("SYNC"), wire.encoder("RPDO1", 1)
    tpdo1, tpdo2 = wire.encoder("TPDO1", 1), wire.encoder("TPDO2", 1)
    ours, drive = open_bus(cfg), open_bus(cfg)

    def cycle(now_ns: int) -> int:
        ours.send(sync, timeout=0)
        ours.send(rpdo1(now_ns % 1000, 7), timeout=0)
        t0 = time.perf_counter_ns()  # the drive's part, kept out of the work as for ours
        while drive.recv(0.0) is not None:
            pass
        drive.send(tpdo1(0x1237, 5), timeout=0)
        drive.send(tpdo2(7, 0), timeout=0)
        peer_ns = time.perf_counter_ns() - t0
        while ours.recv(0.0) is not None:
            pass
        return peer_ns

    loop = Loop(cfg.loop.period_ns, MonotonicClock(), cycle, cfg.loop.realtime)
    thread = threading.Thread(target=loop.run, name="bus-only-loop")
    cpu0, t0 = _cpu_s(), time.monotonic()
    thread.start()
    time.sleep(seconds)
    loop.stop()
    thread.join()
    wall = time.monotonic() - t0
    for bus in (ours, drive):
        bus.shutdown()
    window = loop.stats.since(0)
    return {"lateness_us": window["lateness_us"], "work_us": window["work_us"],
            "missed": loop.stats.missed, "cycles": loop.stats.cycles,
            "cpu_pct": 100 * (_cpu_s() - cpu0) / wall}  # fmt: skip


class BusTimer:
    """Times the controller's calls into python-can, per cycle, to take them out of its work
    (a third run: the wrapping itself costs about a microsecond a cycle)."""

    def __init__(self, session: Session) -> None:
        self.bus_ns = 0
        self.own_ns: list[int] = []
        self.io_ns: list[int] = []
        bus, loop = session.bus, session.loop
        send, recv, cycle = bus.send, bus.recv, loop.cycle

        def timed_send(msg: can.Message, timeout: float | None = None) -> None:
            t0 = time.perf_counter_ns()
            try:
                send(msg, timeout)
            finally:
                self.bus_ns += time.perf_counter_ns() - t0

        def timed_recv(timeout: float | None = None) -> can.Message | None:
            t0 = time.perf_counter_ns()
            try:
                return recv(timeout)
            finally:
                self.bus_ns += time.perf_counter_ns() - t0

        def timed_cycle(now_ns: int) -> int:
            self.bus_ns = 0
            t0 = time.perf_counter_ns()
            peer_ns = cycle(now_ns) or 0
            self.own_ns.append(time.perf_counter_ns() - t0 - peer_ns - self.bus_ns)
            self.io_ns.append(self.bus_ns)
            return peer_ns

        bus.send, bus.recv, loop.cycle = timed_send, timed_recv, timed_cycle  # type: ignore[method-assign]


def controller_loop(period_ms: float, seconds: float, n_axes: int = 1,
                    split_bus: bool = False) -> dict:  # fmt: skip
    """The controller moving ``n_axes`` axes (coordinated back-and-forth moves); with
    ``split_bus``, its work split into python-can's calls and the rest."""
    axes = [{"name": f"a{i}", "node_id": i + 1} for i in range(n_axes)]
    cfg = parse({"bus": {"channel": f"bench-loop-{n_axes}"}, "loop": {"period_ms": period_ms},
                 "axis": axes, "simulator": {"watchdog_periods": 1000}})  # fmt: skip
    with Session(cfg, clock=MonotonicClock()) as s:
        timer = BusTimer(s) if split_bus else None
        s.start()
        assert s.wait(s.ready, 10.0), "drives did not come up"
        runtime = s.runtime
        limits = {n: a.limits for n, a in runtime.axes.items()}
        time.sleep(0.2)
        stats = s.loop.stats
        first_cycle, first_missed = stats.cycles, stats.missed
        cpu0, t0 = _cpu_s(), time.monotonic()
        target = 50.0
        moves = 0
        while time.monotonic() - t0 < seconds:
            if not any(a.moving for a in runtime.axes.values()):
                if n_axes == 1:
                    runtime.axes["a0"].move(target)
                else:
                    runtime.move_sync({n: target for n in runtime.axes}, limits)
                target = -target
                moves += 1
            for a in runtime.axes.values():
                if a.faults:
                    raise SystemExit(f"axis {a.name} faulted: {a.faults[-1].message}")
            time.sleep(0.01)
        wall = time.monotonic() - t0
        cpu = _cpu_s() - cpu0
        n = stats.cycles - first_cycle
        window = stats.since(first_cycle)
        result = {"lateness_us": window["lateness_us"], "work_us": window["work_us"],
                  "drive_us": window["peer_us"],
                  "missed": stats.missed - first_missed, "cycles": n, "moves": moves,
                  "cpu_pct": 100 * cpu / wall, "realtime": s.loop.realtime_status}  # fmt: skip
        if timer is not None:
            k = min(n, len(timer.own_ns))
            result["own_us"] = _pct(np.array(timer.own_ns[-k:]))
            result["bus_calls_us"] = _pct(np.array(timer.io_ns[-k:]))
        for a in runtime.axes.values():
            a.disable()
        time.sleep(0.05)
    return result


def guard_cost(period_ms: float, batches: int = 2000, batch: int = 100) -> dict:
    """The setpoint guard's cost per axis-cycle: ``SetpointGuard.check`` on the setpoints of
    real moves (back and forth, with stops), timed in batches, beside a baseline in the same
    run: a call of the same shape that checks nothing (the cost of calling at all)."""
    axis = parse({"bus": {"channel": "bench-guard"}}).axes[0]
    period_s = period_ms / 1e3
    guard = SetpointGuard(axis.limits, axis.soft_limits, period_s, axis.counts_per_unit)
    points: list[tuple[float, float, float]] = []
    state = State(0.0)
    for target in (300.0, -200.0, 5.0, 0.0):
        traj = plan_move(state, target, axis.limits)
        points += [traj.at(k * period_s)[:3] for k in range(1, int(traj.duration / period_s) + 2)]
        state = State(target)

    def nothing(p: float, v: float, a: float) -> None:
        return None

    def run(check) -> np.ndarray:
        out = np.empty(batches)
        k = 0
        for i in range(batches):
            chunk = [points[(k + j) % len(points)] for j in range(batch)]
            k += batch
            if check is guard.check:
                guard.reset(*points[(k - batch - 1) % len(points)])
            t0 = time.perf_counter_ns()
            for p, v, a in chunk:
                check(p, v, a)
            out[i] = (time.perf_counter_ns() - t0) / batch
        return out

    guard.reset(*points[0])
    refused = sum(guard.check(*sp) is not None for sp in points[1:])  # 0: all real setpoints
    base, ours = run(nothing), run(guard.check)
    return {"guard_ns": np.percentile(ours, [50, 99]), "call_ns": np.percentile(base, [50, 99]),
            "setpoints": len(points), "refused": refused}  # fmt: skip


def _pct(ns: np.ndarray) -> dict:
    p50, p99 = np.percentile(ns, [50, 99])
    return {"p50": round(p50 / 1e3, 1), "p99": round(p99 / 1e3, 1),
            "max": round(float(ns.max()) / 1e3, 1)}  # fmt: skip


def axes_table(period_ms: float, seconds: float, counts: list[int]) -> None:
    rows = [(n, controller_loop(period_ms, seconds, n)) for n in counts]
    base_work = rows[0][1]["work_us"]["p50"]
    print(f"{seconds:g} s each at {1e3 / period_ms:g} Hz; {rows[0][1]['realtime']}")
    print(
        "| axes | lateness p50 | p99 | max | missed | work p50 / p99 | work p50 / 1-axis "
        "| embedded drives p99 | CPU |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for n, r in rows:
        lat, work = r["lateness_us"], r["work_us"]
        print(f"| {n} | {lat['p50']:.1f} us | {lat['p99']:.1f} us | {lat['max']:.0f} us | "
              f"{r['missed']} of {r['cycles']} | {work['p50']:.0f} / {work['p99']:.0f} us | "
              f"{work['p50'] / base_work:.1f}x | {r['drive_us']['p99']:.0f} us | "
              f"{r['cpu_pct']:.0f}% |")  # fmt: skip


def _spin(stop_at: float) -> None:
    os.nice(0)
    while time.monotonic() < stop_at:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--load", action="store_true", help="keep the other core busy")
    ap.add_argument("--axes", help="e.g. 1,2,4,8: the controller alone with that many axes, "
                    "one after the other (no plain-sleep baseline)")  # fmt: skip
    ap.add_argument("--guard", action="store_true", help="only the setpoint guard's cost")
    args = ap.parse_args()
    guard = guard_cost(args.period_ms)
    g, c = guard["guard_ns"], guard["call_ns"]
    print(f"setpoint guard per axis-cycle ({guard['setpoints']} setpoints of 4 moves, "
          f"{guard['refused']} refused): p50 {g[0] / 1e3:.2f} us, p99 {g[1] / 1e3:.2f} us; "
          f"an empty call of the same shape p50 {c[0] / 1e3:.2f} us; the checks themselves "
          f"{(g[0] - c[0]) / 1e3:.2f} us at p50 (target: the guard under 2 us)")  # fmt: skip
    if args.guard:
        return
    if args.axes:
        axes_table(args.period_ms, args.seconds, [int(n) for n in args.axes.split(",")])
        return
    load = None
    if args.load:
        load = multiprocessing.Process(
            target=_spin, args=(time.monotonic() + 2 * args.seconds + 30,)
        )
        load.start()
    try:
        base = plain_sleep_loop(args.period_ms / 1e3, args.seconds)
        bus_only = bus_only_loop(args.period_ms, args.seconds)
        ours = controller_loop(args.period_ms, args.seconds)
        split = controller_loop(args.period_ms, args.seconds / 3, split_bus=True)
    finally:
        if load is not None:
            load.terminate()
    print(f"{args.seconds:g} s each at {1e3 / args.period_ms:g} Hz"
          f"{', other core loaded' if args.load else ''}; Python {sys.version.split()[0]}; "
          f"ours: {ours['realtime']}, {ours['moves']} moves")  # fmt: skip
    print(
        "| loop | lateness p50 | p99 | max | missed | work p50 / p99 | embedded drive p99 "
        "| CPU (process) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = (("plain time.sleep(period)", base), ("the bus alone (virtual, same frames)", bus_only),
            ("controller (1 axis moving)", ours))  # fmt: skip
    for name, r in rows:
        lat = r["lateness_us"]
        work = f"{r['work_us']['p50']:.0f} / {r['work_us']['p99']:.0f} us" if "work_us" in r else ""
        drive = f"{r['drive_us']['p99']:.0f} us" if "drive_us" in r else ""
        cells = [
            f"{lat['p50']:.1f} us",
            f"{lat['p99']:.1f} us",
            f"{lat['max']:.0f} us",
            f"{r['missed']} of {r['cycles']}",
            work,
            drive,
            f"{r['cpu_pct']:.0f}%",
        ]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"plain sleep loop drift against absolute deadlines: {base['drift_ms']:.0f} ms")
    ratio = ours["lateness_us"]["p99"] / base["lateness_us"]["p99"]
    print(f"lateness p99 ratio ours / plain sleep: {ratio:.2f} (target <= 0.25)")
    own, calls = split["own_us"], split["bus_calls_us"]
    print(f"work split ({args.seconds / 3:g} s more, python-can's calls timed): the calls "
          f"p50 {calls['p50']:.0f} / p99 {calls['p99']:.0f} us, the controller's own "
          f"computation p50 {own['p50']:.0f} / p99 {own['p99']:.0f} us")  # fmt: skip
    ow, bw = ours["work_us"], bus_only["work_us"]
    print(
        f"work: the bus alone is {bw['p50'] / ow['p50']:.0%} of ours at p50, "
        f"{bw['p99'] / ow['p99']:.0%} at p99; the rest, the controller's own computation, "
        f"is {ow['p50'] - bw['p50']:.0f} us at p50"
    )


if __name__ == "__main__":
    main()
