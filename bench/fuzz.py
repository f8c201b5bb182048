"""The fuzzing campaigns at full count (the tests run them smaller).

    python bench/fuzz.py [--can 100000] [--api 10000]

CAN: random frames (any id, any DLC, garbage, extended and remote frames) during a move on
simulated time: the setpoint stream must equal a clean run's and every frame be counted.
API: hostile request lines (random JSON, raw bytes, truncated and mutated requests, NaN and
huge numbers) to a real motiond: every line answered, the service alive, nothing moved.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.test_fuzz_can import SEED, protocol_frames, random_frames, setpoint_stream
from tests.test_service import Service, fuzz_api, workdir


def can_campaign(n: int) -> str:
    t0 = time.monotonic()
    fuzz = random_frames(np.random.default_rng(SEED), n, protocol_frames([1]))
    clean, s0 = setpoint_stream(None)
    s0.close()
    fuzzed, s1 = setpoint_stream(fuzz)
    bus = s1.status()["bus"]
    s1.close()
    same = fuzzed[: len(clean)] == clean[: len(fuzzed)]
    counted = bus["malformed_frames"] + bus["foreign_frames"]
    return (f"CAN: {n} random frames during a move: setpoints identical to the clean run: "
            f"{same}; counted {counted} ({bus['malformed_frames']} malformed, "
            f"{bus['foreign_frames']} foreign); {time.monotonic() - t0:.0f} s")  # fmt: skip


def api_campaign(n: int) -> str:
    t0 = time.monotonic()
    d = workdir()
    service = Service(d)
    try:
        counts = fuzz_api(service, n)
    finally:
        code, _ = service.stop()
        shutil.rmtree(d, ignore_errors=True)
    return (f"API: {n} generated lines, {counts['sent']} hostile ones sent, {counts['errors']} "
            f"error replies, every one answered, nothing moved, motiond exit {code}; "
            f"{time.monotonic() - t0:.0f} s")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--can", type=int, default=100_000)
    ap.add_argument("--api", type=int, default=10_000)
    args = ap.parse_args()
    if args.can:
        print(can_campaign(args.can), flush=True)
    if args.api:
        print(api_campaign(args.api), flush=True)


if __name__ == "__main__":
    main()
