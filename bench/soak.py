"""Soak: random moves, replans, stops, jogs and injected faults for a long time.

    python bench/soak.py [--minutes 10] [--clock sim|real] [--seed 1]

sim: the controller against the virtual drive on simulated time, in this process; every
cycle's commanded state is checked against the limits.
real: the real motiond (real time, 2 ms cycle), driven through its socket by a client;
the setpoint stream is checked from its frame trace afterwards.

Reported: limit violations in the setpoint stream (target: none), faults injected and
detected (target: all), commands given and answered (target: all), and RSS growth after
warm-up (target: < 5 %).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from controller.axis import AxisState
from controller.clock import SimClock
from controller.config import parse
from controller.errors import MotionError
from controller.service.client import Client
from controller.session import Session

ROOT = Path(__file__).resolve().parents[1]
FAULTS = ("heartbeat_loss", "feedback_loss", "stall", "emcy")
EPS = 1e-9


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def growth(samples: list[int]) -> float:
    """RSS growth from the end of warm-up (the first tenth) to the end, in percent."""
    warm = samples[max(1, len(samples) // 10)]
    return 100.0 * (samples[-1] - warm) / warm


# -- simulated time ----------------------------------------------------------------------------


def soak_sim(minutes: float, rng: random.Random) -> dict:
    cfg = parse({"bus": {"channel": "soak"}, "loop": {"realtime": "off"}})
    s = Session(cfg, clock=SimClock())
    assert s.run_until(s.ready, 5.0)
    ax = s.axis()
    lim = ax.limits
    dt = cfg.loop.period_ms / 1e3
    stats = {"cycles": 0, "violations": 0, "commands": 0, "answered": 0, "injected": 0,
             "detected": 0}  # fmt: skip
    last = {"p": ax.cmd.p, "commanding": False}

    def check(_now: int) -> None:
        stats["cycles"] += 1
        commanding = ax.state in (AxisState.MOVING, AxisState.STOPPING, AxisState.READY)
        c = ax.cmd
        if commanding and last["commanding"]:
            bad = (
                abs(c.v) > lim.vmax * (1 + EPS)
                or abs(c.a) > max(lim.amax, lim.decel) * (1 + EPS)
                or abs(c.p - last["p"]) > lim.vmax * dt * (1 + 1e-6) + EPS
            )
            stats["violations"] += int(bad)  # fmt: skip
        last["p"], last["commanding"] = c.p, commanding

    s.runtime.on_cycle = check
    rss = [rss_kb(os.getpid())]
    end_s = minutes * 60.0
    t_s = 0.0
    lo, hi = cfg.axes[0].soft_limits
    while t_s < end_s:
        action = rng.choices(["move", "replan", "stop", "jog", "fault"], [5, 2, 1, 1, 1])[0]
        stats["commands"] += 1
        try:
            if ax.state == AxisState.FAULT or ax.state == AxisState.DISABLED:
                s.sim.inject("x", "clear")  # type: ignore[union-attr]
                s.run_until(lambda: False, 0.3)
                ax.reset()
                s.run_until(lambda: ax.state != AxisState.STARTING, 5.0)
            elif action in ("move", "replan"):
                scale = rng.uniform(0.2, 1.0)
                ax.move(rng.uniform(lo / 2, hi / 2), type(lim)(lim.vmax * scale, lim.amax,
                                                               lim.jmax, lim.dmax))  # fmt: skip
            elif action == "stop":
                ax.stop(quick=rng.random() < 0.2)
            elif action == "jog":
                ax.jog(rng.uniform(-lim.vmax, lim.vmax))
            else:
                fault = rng.choice(FAULTS)
                # In the middle of a long move (a stall at rest has no following error).
                ax.move(lo / 2 if ax.cmd.p > 0 else hi / 2)
                s.run_until(lambda: False, 0.3)
                before = ax.fault_count
                s.sim.inject("x", fault)  # type: ignore[union-attr]
                stats["injected"] += 1
                if s.run_until(lambda b=before: ax.fault_count > b, 1.0):
                    stats["detected"] += 1
            stats["answered"] += 1
        except MotionError:
            stats["answered"] += 1  # refused with a reason: an answer too
        wait_s = rng.uniform(0.05, 2.0) if action != "replan" else rng.uniform(0.01, 0.3)
        s.run_until(lambda: False, wait_s)
        t_s += wait_s
        if len(rss) < t_s / 10:
            rss.append(rss_kb(os.getpid()))
    rss.append(rss_kb(os.getpid()))
    s.close()
    stats["rss_growth_pct"] = round(growth(rss), 1)
    stats["rss_mb"] = round(rss[-1] / 1024, 1)
    return stats


# -- real time, through motiond ------------------------------------------------------------------


def soak_real(minutes: float, rng: random.Random) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="soak-"))
    sock, trace, config = tmp / "motiond.sock", tmp / "trace.log", tmp / "config.toml"
    text = (ROOT / "config.toml").read_text().replace("/run/motiond/motiond.sock", str(sock))
    config.write_text(text.replace('channel = "motion0"', f'channel = "soak{os.getpid()}"'))
    svc = subprocess.Popen([sys.executable, "-m", "controller.service.main", "--config",
                            str(config), "--trace", str(trace), "--log-level", "ERROR"],
                           cwd=ROOT)  # fmt: skip
    stats = {"commands": 0, "answered": 0, "injected": 0, "detected": 0}
    rss: list[int] = []
    end = time.monotonic() + 30
    while not sock.exists():
        assert time.monotonic() < end and svc.poll() is None, "motiond did not start"
        time.sleep(0.1)
    with Client(str(sock)) as c:
        c.call("enable")  # motiond leaves the drives off until asked
        loop_pid = c.call("status")["loop"]["pid"]
        t_end = time.monotonic() + minutes * 60.0
        next_rss = time.monotonic()
        while time.monotonic() < t_end:
            axis = c.call("status")["axes"][0]
            action = rng.choices(["move", "replan", "stop", "jog", "fault"], [5, 2, 1, 1, 1])[0]
            stats["commands"] += 1
            try:
                if axis["axis_state"] in ("FAULT", "DISABLED"):
                    c.call("inject", fault="clear")
                    time.sleep(0.3)
                    c.call("reset")
                elif action in ("move", "replan"):
                    c.call("move", target=rng.uniform(-500, 500),
                           vmax=rng.uniform(20, 100))  # fmt: skip
                elif action == "stop":
                    c.call("stop", quick=rng.random() < 0.2)
                elif action == "jog":
                    c.call("jog", velocity=rng.uniform(-100, 100))
                else:
                    # In the middle of a long move (a stall at rest has no following error).
                    far = -500.0 if (axis["commanded_position"] or 0.0) > 0 else 500.0
                    c.call("move", target=far)
                    time.sleep(0.3)
                    faults_before = len(c.call("status")["axes"][0]["faults"])
                    c.call("inject", fault=rng.choice(FAULTS))
                    stats["injected"] += 1
                    end = time.monotonic() + 1.0
                    while time.monotonic() < end:
                        if len(c.call("status")["axes"][0]["faults"]) > faults_before:
                            stats["detected"] += 1
                            break
                        time.sleep(0.01)
                stats["answered"] += 1
            except MotionError:
                stats["answered"] += 1  # an error reply is an answer
            time.sleep(rng.uniform(0.05, 2.0) if action != "replan" else rng.uniform(0.01, 0.3))
            if time.monotonic() >= next_rss:
                rss.append(rss_kb(svc.pid) + rss_kb(loop_pid))
                next_rss = time.monotonic() + 10.0
        status = c.call("status")
    svc.terminate()
    svc.wait(timeout=30)
    stats.update(check_trace(trace))
    stats["missed_deadlines"] = status["loop"]["missed_deadlines"]
    stats["lateness_p99_us"] = status["loop"]["lateness_us"]["p99"]
    stats["rss_growth_pct"] = round(growth(rss), 1)
    stats["rss_mb"] = round(rss[-1] / 1024, 1)
    return stats


def check_trace(trace: Path) -> dict:
    """Limit check of the setpoint stream as sent: velocity feed-forward within vmax, and no
    step larger than vmax * period (plus one count), except where the controller was not
    commanding motion (then the setpoint follows the drive)."""
    vmax_counts, period_s = 100.0 * 1000.0, 0.002
    setpoints = violations = 0
    prev = None
    for msg in can.LogReader(str(trace)):
        if msg.arbitration_id == 0x181 and len(msg.data) == 6:
            status_word = int.from_bytes(msg.data[:2], "little")
            enabled = status_word & 0x6F == 0x27
            if not enabled:
                prev = None  # not following setpoints: the next one may jump to the drive
            continue
        if msg.arbitration_id != 0x201 or len(msg.data) != 8:
            continue
        setpoints += 1
        target = int.from_bytes(msg.data[:4], "little", signed=True)
        velocity = int.from_bytes(msg.data[4:], "little", signed=True)
        bad = abs(velocity) > vmax_counts + 1
        if prev is not None and velocity != 0:
            bad |= abs(target - prev) > vmax_counts * period_s + 1
        violations += int(bad)
        prev = target
    return {"setpoints": setpoints, "violations": violations}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--clock", choices=["sim", "real"], default="sim")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    t0 = time.monotonic()
    result = soak_sim(args.minutes, rng) if args.clock == "sim" else soak_real(args.minutes, rng)
    result["wall_s"] = round(time.monotonic() - t0)
    print(json.dumps({"clock": args.clock, "minutes": args.minutes, **result}))


if __name__ == "__main__":
    main()
