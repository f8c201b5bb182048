"""Wire and simulator cost per cycle, each beside a hand-written ``struct`` baseline (one run).

    python bench/bench_protocol.py [N]

1. Encode + decode of one cycle's frames for one axis: SYNC and RPDO1 out, TPDO1 and TPDO2 in
   (targets: <= 10 us together). Baseline: the same frames packed with ``struct`` directly.
2. The virtual drive's work per SYNC (target: <= 50 us): latch the setpoint, run the servo,
   send TPDO1 + TPDO2. Baseline: the least any drive model must do, packing and sending the
   two answer frames with ``struct``.
Medians and p99 in microseconds, and ratios against the baseline measured in the same run.
"""

from __future__ import annotations

import struct
import sys
import time

import can
import numpy as np

from controller.drive.wire import Wire
from sim.drive import VirtualDrive


def _times_us(fn, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn(i)
        out[i] = (time.perf_counter_ns() - t0) / 1e3
    return out


def _row(name: str, ours: np.ndarray, base: np.ndarray, target_us: float) -> str:
    m, b = float(np.median(ours)), float(np.median(base))
    ok = "ok" if m <= target_us else "OVER TARGET"
    return (
        f"{name:<28} median {m:7.2f} us  p99 {np.percentile(ours, 99):7.2f} us  | struct "
        f"baseline median {b:6.2f} us  ratio {m / b:5.1f}x  | target {target_us:g} us {ok}"
    )


def bench_codec(n: int) -> str:
    wire = Wire([1])
    tpdo1 = wire.encode("TPDO1", 1, Statusword=0x0237, PositionActual=123_456)
    tpdo2 = wire.encode("TPDO2", 1, VelocityActual=-5000, FollowingErrorActual=12)

    rpdo1 = wire.encoder("RPDO1", 1)  # as the axis does it every cycle

    def ours(i: int) -> None:
        wire.encode("SYNC")
        rpdo1(i, -i)
        wire.decode(tpdo1)
        wire.decode(tpdo2)

    def baseline(i: int) -> None:
        can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
        can.Message(arbitration_id=0x201, data=struct.pack("<ii", i, -i), is_extended_id=False)
        struct.unpack("<Hi", tpdo1.data)
        struct.unpack("<ii", tpdo2.data)

    ours(0), baseline(0)
    return _row("encode+decode per cycle", _times_us(ours, n), _times_us(baseline, n), 10.0)


def bench_drive(n: int) -> str:
    channel = "bench-protocol"
    bus = can.Bus(interface="virtual", channel=channel)  # alone on its channel: sends go nowhere
    drive = VirtualDrive(bus, 1, premapped=True)
    wire = Wire([1])
    now = [0]
    drive.tick(0)
    for name, sig in (("NMT", {"NMT_Command": 1, "NMT_Node": 1}),):
        drive.handle(wire.encode(name, **sig), 0)
    for word in (0x06, 0x07, 0x0F):
        drive.handle(wire.encode("RPDO2", 1, Controlword=word), 0)
    sync = wire.encode("SYNC")
    setpoints = [wire.encode("RPDO1", 1, TargetPosition=i, VelocityOffset=500) for i in range(n)]

    def ours(i: int) -> None:
        now[0] += 2_000_000
        drive.handle(setpoints[i], now[0])
        drive.handle(sync, now[0])

    def baseline(i: int) -> None:
        bus.send(can.Message(arbitration_id=0x181, data=struct.pack("<Hi", 0x0237, i),
                             is_extended_id=False))  # fmt: skip
        bus.send(can.Message(arbitration_id=0x281, data=struct.pack("<ii", 500, 1),
                             is_extended_id=False))  # fmt: skip

    ours_us = _times_us(ours, n)
    assert drive.state.value == "OPERATION_ENABLED", drive.state  # it really did the work
    row = _row("virtual drive per SYNC", ours_us, _times_us(baseline, n), 50.0)
    bus.shutdown()
    return row


def main(n: int = 20_000) -> None:
    print(f"{n} cycles each, Python {sys.version.split()[0]}")
    print(bench_codec(n))
    print(bench_drive(n))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20_000)
