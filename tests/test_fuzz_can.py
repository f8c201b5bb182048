"""Random frames on the bus during a move (seeded): nothing crashes, no setpoint changes,
every frame is counted. The full campaign (100,000 frames) is bench/fuzz_can.py."""

from __future__ import annotations

import can
import numpy as np
from hypothesis import given, seed, settings
from hypothesis import strategies as st

from controller.clock import SimClock
from controller.drive.wire import BROADCAST, PER_NODE, MalformedFrame, Wire, database
from controller.session import Session
from sim.drive import VirtualDrive
from tests.conftest import make_config

SEED = 20261213
FRAMES = 10_000


def protocol_frames(node_ids: list[int]) -> set[tuple[int, int]]:
    """(COB-ID, length) of every well-formed frame of our protocol: random frames that match
    one exactly would impersonate the master or a drive, which no receiver can tell apart."""
    wire, db = Wire(node_ids), database()
    out = set()
    for name in (*BROADCAST, *PER_NODE):
        length = db.get_message_by_name(name).length
        for node in node_ids:
            out.add((wire.cob_id(name, node), length))
    return out


def random_frames(rng: np.random.Generator, n: int, exclude: set[tuple[int, int]]) -> list:
    frames = []
    while len(frames) < n:
        extended = rng.random() < 0.1
        arbitration_id = int(rng.integers(0, 2**29 if extended else 2**11))
        dlc = int(rng.integers(0, 9))
        remote = rng.random() < 0.02
        if not extended and not remote and (arbitration_id, dlc) in exclude:
            continue
        data = b"" if remote else bytes(rng.integers(0, 256, dlc, dtype=np.uint8))
        frames.append(can.Message(arbitration_id=arbitration_id, data=data, dlc=dlc,
                                  is_extended_id=extended, is_remote_frame=remote))  # fmt: skip
    return frames


def setpoint_stream(fuzz: list | None) -> tuple[list[tuple[int, int]], Session]:
    """The RPDO1 setpoints of one 100 mm move, with ``fuzz`` frames spread over it."""
    cfg = make_config()
    session = Session(cfg, clock=SimClock())
    assert session.run_until(session.ready, 5.0)
    fuzzer = can.Bus(interface="virtual", channel=cfg.bus.channel)
    axis = session.axis()
    stream: list[tuple[int, int]] = []
    session.runtime.on_cycle = lambda _now: stream.append(axis.setpoint)  # type: ignore[arg-type]
    axis.move(100.0)
    pending = list(fuzz or [])
    per_cycle = len(pending) // 500 + 1
    while axis.moves_done == 0 or pending:
        for msg in pending[:per_cycle]:
            fuzzer.send(msg)
        del pending[:per_cycle]
        session.run_until(lambda: True, 1.0)  # one cycle
        assert not axis.faults, axis.faults
        assert len(stream) < 5000
    session.run_until(lambda: False, 0.1)
    fuzzer.shutdown()
    return stream, session


def test_random_frames_during_a_move() -> None:
    rng = np.random.default_rng(SEED)
    fuzz = random_frames(rng, FRAMES, protocol_frames([1]))
    clean, s0 = setpoint_stream(None)
    s0.close()
    fuzzed, s1 = setpoint_stream(fuzz)
    try:
        n = min(len(clean), len(fuzzed))
        assert fuzzed[:n] == clean[:n]  # not one setpoint differs
        assert fuzzed[n:] == [clean[-1]] * (len(fuzzed) - n)  # then it holds at the target
        bus = s1.status()["bus"]
        assert bus["malformed_frames"] + bus["foreign_frames"] == FRAMES  # every one counted
        assert bus["malformed_frames"] > 0 and bus["foreign_frames"] > 0
        drive = s1.sim.drives["x"]  # type: ignore[union-attr]
        assert drive.malformed + drive.unknown >= FRAMES  # the drive ignored them as well
    finally:
        s1.close()


@seed(SEED)
@settings(max_examples=3000, deadline=None, database=None)
@given(arbitration_id=st.integers(0, 2**29 - 1), extended=st.booleans(), remote=st.booleans(),
       error=st.booleans(), data=st.binary(max_size=8))  # fmt: skip
def test_any_frame_is_decoded_refused_or_ignored(arbitration_id, extended, remote, error, data):
    """Whatever arrives, each receiver either takes it, counts it as malformed, or ignores it
    as foreign: no other outcome, never an exception out of it."""
    if not extended:
        arbitration_id &= 0x7FF
    msg = can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                      is_remote_frame=remote, is_error_frame=error,
                      data=b"" if remote else data, dlc=len(data))  # fmt: skip
    wire = Wire([1])
    try:
        decoded = wire.decode(msg)
    except MalformedFrame:
        decoded = "malformed"
    if decoded not in (None, "malformed"):
        name, node, signals = decoded  # type: ignore[misc]
        assert wire.cob_id(name, node or 1) == arbitration_id and not extended
        assert set(signals) == {s.name for s in database().get_message_by_name(name).signals}
    bus = can.Bus(interface="virtual", channel=f"fuzz-one-{arbitration_id}")
    try:
        drive = VirtualDrive(bus, 1, premapped=True)  # mapped as the controller maps it
        counted = drive.malformed + drive.unknown
        drive.handle(msg, 0)
        # A SYNC carrying a counter byte (0x1019) is one to the drive; our DBC's SYNC has none.
        sync_with_counter = (arbitration_id, len(data)) == (0x080, 1) and not (
            extended or remote or error
        )
        if decoded in (None, "malformed") and not sync_with_counter:
            assert drive.malformed + drive.unknown == counted + 1
    finally:
        bus.shutdown()
