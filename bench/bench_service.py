"""motiond under clients: command latency, status round trip, and the loop's lateness.

    python bench/bench_service.py [--clients 50] [--seconds 8] [--period-ms 1] [--moves 30]

The real motiond runs as a subprocess (recording every frame with --trace); clients are
separate processes on its Unix socket. Three phases, each with one client making moves:
no other client, 1 client polling status at 100 Hz, and N clients polling at 100 Hz.

- Command latency: from the moment a client sends `move` to the first RPDO1 with a new
  setpoint in the service's frame trace (both stamped with the wall clock; a new move shows
  first in the velocity feed-forward).
- Status round trip: as the polling clients time it.
- Loop lateness p99 over the phase's last seconds (status `recent_lateness_us`), and its
  growth against the first phase (target: no more than 20 %).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

from controller.service.client import Client

ROOT = Path(__file__).resolve().parents[1]


def status_client(path: str, seconds: float, rate_hz: float, out: mp.Queue) -> None:
    rtts, dropped = [], 0
    c = Client(path)
    end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < end:
        t0 = time.perf_counter_ns()
        try:
            c.call("status")
            rtts.append(time.perf_counter_ns() - t0)
        except Exception:  # no reply (or a broken connection): counted, then reconnect
            dropped += 1
            c.close()
            c = Client(path)
        next_t += 1.0 / rate_hz
        time.sleep(max(0.0, next_t - time.monotonic()))
    c.close()
    out.put((rtts, dropped))


def command_client(path: str, moves: int, out: mp.Queue) -> None:
    sends = []
    with Client(path) as c:
        for i in range(moves):
            target = 5.0 if i % 2 == 0 else 0.0
            t = time.time()
            given = c.call("move", target=target)
            sends.append(t)
            c.call("wait", seq=given["seq"], timeout_s=10.0)
            time.sleep(0.05)
    out.put(sends)


def _setpoints(trace: Path) -> tuple[np.ndarray, list[bytes]]:
    times, data = [], []
    for msg in can.LogReader(str(trace)):
        if msg.arbitration_id == 0x201:  # RPDO1: only the controller sends it
            times.append(msg.timestamp)
            data.append(bytes(msg.data))
    return np.array(times), data


def _latency_s(sends: list[float], times: np.ndarray, data: list[bytes]) -> list[float]:
    out = []
    for t in sends:
        i = int(np.searchsorted(times, t))
        if i == 0 or i >= len(times):
            continue
        before = data[i - 1]
        for j in range(i, min(len(times), i + 1000)):
            if data[j] != before:
                out.append(times[j] - t)
                break
    return out


def _us(values: list, scale: float) -> str:
    a = np.asarray(values, dtype=float) * scale
    return f"median {np.median(a):.0f} us, p99 {np.percentile(a, 99):.0f} us" if a.size else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--moves", type=int, default=30)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-service-"))
    sock, trace = tmp / "motiond.sock", tmp / "trace.log"
    config = tmp / "config.toml"
    config.write_text((ROOT / "config.toml").read_text()
                      .replace("/run/motiond/motiond.sock", str(sock))
                      .replace('channel = "motion0"', f'channel = "bench{os.getpid()}"')
                      .replace("period_ms = 2.0", f"period_ms = {args.period_ms}"))  # fmt: skip
    service = subprocess.Popen([sys.executable, "-m", "controller.service.main", "--config",
                                str(config), "--trace", str(trace), "--log-level", "WARNING"],
                               cwd=ROOT)  # fmt: skip
    ctx = mp.get_context("spawn")
    rows = []
    try:
        end = time.monotonic() + 30
        while not sock.exists():
            if time.monotonic() > end or service.poll() is not None:
                raise SystemExit("motiond did not start")
            time.sleep(0.1)
        with Client(str(sock)) as probe:
            probe.call("enable")  # motiond leaves the drives off until asked
            for name, pollers in (("moves only", 0), ("+ 1 client polling status at 100 Hz", 1),
                                  (f"+ {args.clients} clients polling status at 100 Hz",
                                   args.clients)):  # fmt: skip
                q: mp.Queue = ctx.Queue()
                procs = [ctx.Process(target=status_client, args=(str(sock), args.seconds, 100.0, q))
                         for _ in range(pollers)]  # fmt: skip
                for p in procs:
                    p.start()
                time.sleep(1.0 if procs else 0.0)  # the spawned clients import and connect
                missed0 = probe.call("status")["loop"]["missed_deadlines"]
                cq: mp.Queue = ctx.Queue()
                mover = ctx.Process(target=command_client, args=(str(sock), args.moves, cq))
                t_phase = time.monotonic()
                mover.start()
                sends = cq.get(timeout=300)
                mover.join()
                time.sleep(max(0.0, args.seconds - 1.5 - (time.monotonic() - t_phase)))
                loop = probe.call("status")["loop"]  # while the pollers still poll
                results = [q.get(timeout=300) for _ in procs]
                rtts = [r for rs, _ in results for r in rs]
                dropped = sum(d for _, d in results)
                for p in procs:
                    p.join()
                rows.append([name, sends, rtts, loop["recent_lateness_us"]["p99"],
                             loop["missed_deadlines"] - missed0, dropped])  # fmt: skip
                time.sleep(0.5)
            status = probe.call("status")
    finally:
        service.terminate()
        service.wait(timeout=30)
    times, data = _setpoints(trace)
    print(f"period {args.period_ms:g} ms, {args.moves} moves per phase, Python "
          f"{sys.version.split()[0]}, loop: {status['loop']['realtime']}")  # fmt: skip
    print("| phase (1 client moving) | move -> first new setpoint | status round trip "
          "| replies | dropped | loop lateness p99 | missed |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    base = rows[0][3]
    for name, sends, rtts, p99, missed, dropped in rows:
        growth = f" ({100 * (p99 / base - 1):+.0f} %)" if base else ""
        print(f"| {name} | {_us(_latency_s(sends, times, data), 1e6)} | {_us(rtts, 1e-3)} | "
              f"{len(rtts)} | {dropped} | {p99:.1f} us{growth} | {missed} |")  # fmt: skip


if __name__ == "__main__":
    main()
