"""The wire format and the master's protocol services against the virtual drive over `virtual`."""

from __future__ import annotations

import re
from pathlib import Path

import can
import pytest

from controller.drive import sdo
from controller.drive.cia402 import (
    ENABLE_PATH,
    STATUS_BITS,
    TRANSITIONS,
    Command,
    PowerState,
    decode_statusword,
)
from controller.drive.emcy import emcy_text
from controller.drive.scaling import Scaling
from controller.drive.wire import MalformedFrame, Wire, database
from controller.errors import InputError
from sim.drive import VirtualDrive

DESIGN = Path(__file__).resolve().parents[2] / "shared" / "DESIGN.md"

TABLE = {  # DESIGN.md "Wire format": COB-ID, bytes, signals
    "NMT": (0x000, 2, ["NMT_Command", "NMT_Node"]),
    "SYNC": (0x080, 0, []),
    "EMCY": (0x081, 8, ["ErrorCode", "ErrorRegister", "ManufacturerData"]),
    "TPDO1": (0x181, 6, ["Statusword", "PositionActual"]),
    "TPDO2": (0x281, 8, ["VelocityActual", "FollowingErrorActual"]),
    "RPDO1": (0x201, 8, ["TargetPosition", "VelocityOffset"]),
    "RPDO2": (0x301, 2, ["Controlword"]),
    "SDO_Request": (0x601, 8, ["SDO_Command", "SDO_Index", "SDO_Subindex", "SDO_Data"]),
    "SDO_Response": (0x581, 8, ["SDO_Command", "SDO_Index", "SDO_Subindex", "SDO_Data"]),
    "Heartbeat": (0x701, 1, ["NMT_State"]),
}


def test_dbc_matches_the_design_table() -> None:
    db = database()
    assert {m.name for m in db.messages} == set(TABLE)
    for name, (cob, length, signals) in TABLE.items():
        m = db.get_message_by_name(name)
        assert (m.frame_id, m.length, [s.name for s in m.signals]) == (cob, length, signals)
        assert all(s.byte_order == "little_endian" for s in m.signals)
    if DESIGN.is_file():  # the table in DESIGN.md itself, where shared/ is beside the repo
        text = DESIGN.read_text()
        for name, (cob, length, _) in TABLE.items():
            assert re.search(rf"\| {name} \| 0x{cob:03X} \| {length} \|", text), name


@pytest.mark.parametrize("node", [1, 5, 127])
def test_every_signal_round_trips_at_its_limits(node: int) -> None:
    wire = Wire([node])
    for m in database().messages:
        for pick in (0, 1):
            values = {s.name: (s.minimum if pick == 0 else s.maximum) for s in m.signals}
            values = {k: int(v) for k, v in values.items()}
            msg = wire.encode(m.name, node, **values)
            name, got_node, got = wire.decode(msg)  # type: ignore[misc]
            assert name == m.name and got == values
            assert got_node == (0 if m.name in ("NMT", "SYNC") else node)
            if m.name not in ("NMT", "SYNC"):
                assert msg.arbitration_id == m.frame_id + node - 1


def test_malformed_and_foreign_frames() -> None:
    wire = Wire([1])
    with pytest.raises(MalformedFrame):
        wire.decode(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
    assert wire.decode(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)) is None
    assert (
        wire.decode(can.Message(arbitration_id=0x181, data=bytes(6), is_extended_id=True)) is None
    )


def test_statusword_and_transition_table() -> None:
    for state, bits in STATUS_BITS.items():
        assert decode_statusword(bits) == state
        assert decode_statusword(bits | 0x0600) == state  # remote, target reached
    # The enable path walks the table up to OPERATION_ENABLED from SWITCH_ON_DISABLED.
    state = PowerState.SWITCH_ON_DISABLED
    for _ in range(3):
        state = TRANSITIONS[(state, ENABLE_PATH[state])]
    assert state == PowerState.OPERATION_ENABLED
    assert TRANSITIONS[(state, Command.QUICK_STOP)] == PowerState.QUICK_STOP_ACTIVE


def test_emcy_texts() -> None:
    for code, word in [
        (0x8130, "heartbeat"),
        (0x8250, "RPDO"),
        (0x8611, "following"),
        (0x4310, "over-temperature"),
        (0x3210, "over-voltage"),
        (0x7300, "sensor"),
        (0x5530, "EEPROM"),
        (0x6100, "software"),
    ]:
        assert word in emcy_text(code)
    assert "0x4399" in emcy_text(0x4399) and "temperature" in emcy_text(0x4399)


def test_scaling_rejects_what_int32_cannot_hold() -> None:
    s = Scaling(1000.0, invert=True, offset=5.0)
    assert s.position(s.position_counts(12.345)) == pytest.approx(12.345)
    assert s.position_counts(6.0) == -1000
    with pytest.raises(InputError, match="int32"):
        s.position_counts(3e6)


class Pair:
    """A master-side bus and a virtual drive on the same `virtual` channel."""

    def __init__(self, channel: str) -> None:
        self.master = can.Bus(interface="virtual", channel=channel)
        self.drive_bus = can.Bus(interface="virtual", channel=channel)
        self.drive = VirtualDrive(self.drive_bus, 1)
        self.wire = Wire([1])
        self.now = 0
        self.drive.tick(self.now)

    def exchange(self, msg: can.Message) -> list[tuple]:
        self.master.send(msg)
        while (m := self.drive_bus.recv(0)) is not None:
            self.drive.handle(m, self.now)
        out = []
        while (m := self.master.recv(0)) is not None:
            out.append(self.wire.decode(m))
        return out

    def close(self) -> None:
        self.master.shutdown()
        self.drive_bus.shutdown()


@pytest.fixture
def pair(request):
    p = Pair(f"proto-{request.node.name}")
    yield p
    p.close()


def test_boot_up_heartbeat_and_nmt(pair: Pair) -> None:
    boot = pair.master.recv(0)
    assert pair.wire.decode(boot) == ("Heartbeat", 1, {"NMT_State": 0})
    client = sdo.SdoClient(pair.wire)
    t = client.write(1, 0x1017, 0, 50, 2, 0)
    pair.exchange(t.request)
    pair.exchange(pair.wire.encode("NMT", NMT_Command=1, NMT_Node=1))
    pair.now = 60_000_000
    pair.drive.tick(pair.now)
    assert pair.wire.decode(pair.master.recv(0)) == ("Heartbeat", 1, {"NMT_State": 5})


def test_sdo_success_and_aborts(pair: Pair) -> None:
    pair.master.recv(0)
    client = sdo.SdoClient(pair.wire)
    cases = [  # one transfer in flight at a time, as on a real bus
        (lambda: client.write(1, 0x6060, 0, 8, 1, 0), None),
        (lambda: client.write(1, 0x607D, 1, -5000, 4, 0), None),
        (lambda: client.write(1, 0x2000, 0, 1, 4, 0), "object does not exist"),
        (lambda: client.write(1, 0x607D, 7, 1, 4, 0), "sub-index does not exist"),
        (lambda: client.write(1, 0x6060, 0, 8, 2, 0), "length of service parameter"),
        (lambda: client.write(1, 0x6064, 0, 8, 4, 0), "read-only"),
        (lambda: client.read(1, 0x607D, 1, 0, signed=True), None),
    ]
    t = None
    for start, error in cases:
        t = start()
        for name, node, sig in pair.exchange(t.request):
            if name == "SDO_Response":
                client.on_response(node, sig)
        assert t.done
        if error is None:
            assert t.error is None, t.error
        else:
            assert t.error is not None and error in t.error
    assert t is not None and t.result == -5000
    late = client.read(1, 0x6041, 0, now_ns=0)
    client.poll(10**9)
    assert late.done and "no reply" in (late.error or "")
