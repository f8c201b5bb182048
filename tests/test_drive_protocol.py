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
from controller.drive.nmt import NmtCommand, NmtState, nmt_frame
from controller.drive.node import DriveView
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
    """A master-side bus and a virtual drive on the same `virtual` channel, the drive mapped as
    the DBC says (a fresh one has the CiA 402 predefined mapping: tests/test_canopen.py)."""

    def __init__(self, channel: str) -> None:
        self.master = can.Bus(interface="virtual", channel=channel)
        self.drive_bus = can.Bus(interface="virtual", channel=channel)
        self.drive = VirtualDrive(self.drive_bus, 1, premapped=True)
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


def _transfer(pair: Pair, client: sdo.SdoClient, t: sdo.Transfer) -> list[tuple]:
    """Run one transfer to its end: the request, then what the client queues (segments,
    aborts); returns every frame the master sent."""
    sent = [t.request]
    frames = [t.request]
    while frames and not t.done:
        replies = []
        for msg in frames:
            replies += pair.exchange(msg)
        for name, node, sig in replies:
            if name == "SDO_Response":
                client.on_response(node, sig)
        frames, client.outgoing = client.outgoing, []
        sent += frames
    sent += client.outgoing
    return [pair.wire.decode(m) for m in sent]


def test_segmented_upload_and_the_aborts_the_client_sends(pair: Pair) -> None:
    pair.master.recv(0)
    client = sdo.SdoClient(pair.wire)
    t = client.read(1, 0x1008, 0, 0)
    sent = _transfer(pair, client, t)
    assert t.error is None and t.data == b"virtual CiA 402 drive"
    assert [s["SDO_Command"] for _, _, s in sent] == [
        0x40,
        0x60,
        0x70,
        0x60,
    ]  # 21 bytes: 3 segments
    # A segmented download to a read-only object: the drive refuses it at the initiation.
    t = client.write_bytes(1, 0x1008, 0, b"a new name for it", 0)
    _transfer(pair, client, t)
    assert t.abort_code == 0x06010002 and "read-only" in (t.error or "")
    # The drive never answers an abort, so a client that sent one can go on at once.
    t = client.read(1, 0x1000, 0, 0)
    _transfer(pair, client, t)
    assert t.result == 0x00020192
    # A reply that makes no sense: the client aborts the transfer and tells the drive why.
    t = client.read(1, 0x6041, 0, 0)
    client.on_response(1, {"SDO_Command": 0x20, "SDO_Index": 0x6041, "SDO_Subindex": 0,
                           "SDO_Data": 0})  # fmt: skip
    assert t.done and "unexpected reply" in (t.error or "")
    (abort,) = client.outgoing
    assert pair.wire.decode(abort)[2] == {"SDO_Command": 0x80, "SDO_Index": 0x6041,
                                          "SDO_Subindex": 0, "SDO_Data": 0x05040001}  # fmt: skip
    client.outgoing.clear()
    # A time-out: named, and aborted on the bus too.
    t = client.read(1, 0x6041, 0, now_ns=0)
    client.poll(10**9)
    assert t.timed_out and "no reply within 500 ms" in (t.error or "")
    assert pair.wire.decode(client.outgoing[0])[2]["SDO_Data"] == 0x05040000


def _sync(pair: Pair) -> dict[str, dict]:
    """One SYNC: the drive's answers by message name."""
    pair.now += 2_000_000
    return {name: sig for name, _node, sig in pair.exchange(pair.wire.encode("SYNC"))}


def _state_after(pair: Pair, controlword: int) -> PowerState:
    pair.exchange(pair.wire.encode("RPDO2", 1, Controlword=controlword))
    return decode_statusword(_sync(pair)["TPDO1"]["Statusword"])


def test_nmt_start_stop_pre_operational_and_reset(pair: Pair) -> None:
    pair.master.recv(0)  # boot-up
    heartbeat = {"NMT_State": None}

    def command(cmd: NmtCommand) -> dict[str, dict]:
        answers = {n: s for n, _, s in pair.exchange(nmt_frame(pair.wire, cmd, 1))}
        pair.now += 200_000_000
        pair.drive.tick(pair.now)
        for name, _, sig in pair.exchange(pair.wire.encode("SYNC")):
            answers[name] = sig
        heartbeat.update(answers.get("Heartbeat", {}))
        return answers

    t = sdo.SdoClient(pair.wire).write(1, 0x1017, 0, 100, 2, 0)
    pair.exchange(t.request)
    assert "TPDO1" not in command(NmtCommand.PRE_OPERATIONAL)  # no PDOs before start
    assert heartbeat["NMT_State"] == NmtState.PRE_OPERATIONAL
    assert "TPDO1" in command(NmtCommand.START)
    assert heartbeat["NMT_State"] == NmtState.OPERATIONAL
    answers = command(NmtCommand.STOP)
    assert "TPDO1" not in answers and heartbeat["NMT_State"] == NmtState.STOPPED
    assert pair.exchange(sdo.SdoClient(pair.wire).read(1, 0x6041, 0, 0).request) == []
    answers = command(NmtCommand.RESET_NODE)  # boots again, dictionary back to defaults
    assert answers["Heartbeat"] == {"NMT_State": int(NmtState.BOOT_UP)}
    assert pair.drive.od[(0x1017, 0)].value == 0
    with pytest.raises(ValueError, match=r"0\.\.127"):
        nmt_frame(pair.wire, NmtCommand.START, 128)


# CiA 402 power state machine, written out from the standard (not from our shared table):
# (from state, controlword, to state, transition number).
SOD, RTSO, SO, OE, QSA = (PowerState.SWITCH_ON_DISABLED, PowerState.READY_TO_SWITCH_ON,
                          PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED,
                          PowerState.QUICK_STOP_ACTIVE)  # fmt: skip
STANDARD = [
    (SOD, 0x06, RTSO, 2), (RTSO, 0x07, SO, 3), (SO, 0x0F, OE, 4), (OE, 0x07, SO, 5),
    (SO, 0x06, RTSO, 6), (RTSO, 0x00, SOD, 7), (RTSO, 0x02, SOD, 7), (OE, 0x06, RTSO, 8),
    (OE, 0x00, SOD, 9), (SO, 0x00, SOD, 10), (SO, 0x02, SOD, 10), (OE, 0x02, QSA, 11),
    (QSA, 0x00, SOD, 12), (QSA, 0x0F, OE, 16),
    (SOD, 0x0F, SOD, None), (SOD, 0x07, SOD, None), (OE, 0x0F, OE, None),  # no transition
]  # fmt: skip
PATH = {SOD: [], RTSO: [0x06], SO: [0x06, 0x07], OE: [0x06, 0x07, 0x0F],
        QSA: [0x06, 0x07, 0x0F, 0x02]}  # fmt: skip


@pytest.mark.parametrize(("start", "controlword", "end", "number"), STANDARD)
def test_every_power_state_transition_over_the_wire(pair, start, controlword, end, number):
    pair.exchange(pair.wire.encode("NMT", NMT_Command=1, NMT_Node=1))
    state = decode_statusword(_sync(pair)["TPDO1"]["Statusword"])
    for word in PATH[start]:
        state = _state_after(pair, word)
    assert state == start
    assert _state_after(pair, controlword) == end, f"transition {number}"


def test_fault_reset_needs_a_rising_edge_and_a_cleared_cause(pair: Pair) -> None:
    pair.exchange(pair.wire.encode("NMT", NMT_Command=1, NMT_Node=1))
    for word in PATH[OE]:
        _state_after(pair, word)
    pair.drive.inject("emcy")
    emcy = [s for n, _, s in pair.exchange(pair.wire.encode("SYNC")) if n == "EMCY"]
    assert emcy[0]["ErrorCode"] == 0x4310
    assert _state_after(pair, 0x80) == PowerState.FAULT  # the cause persists
    pair.drive.inject("clear")
    assert _state_after(pair, 0x80) == PowerState.FAULT  # bit 7 held: no edge
    assert _state_after(pair, 0x00) == PowerState.FAULT
    assert _state_after(pair, 0x80) == SOD  # transition 15 on the rising edge
    # The master's view: an error EMCY is counted, the "no error" EMCY clears the active list.
    view = DriveView(1)
    view.on_frame("EMCY", {"ErrorCode": 0x4310, "ErrorRegister": 9}, 1)
    view.on_frame("EMCY", {"ErrorCode": 0, "ErrorRegister": 0}, 2)
    assert view.emcy_count == 1 and view.emergencies == []
    assert view.last_emergency is not None and "temperature" in view.last_emergency.message


def test_frames_copy_like_can_messages() -> None:
    import copy

    msg = Wire([1]).encode("RPDO1", 1, TargetPosition=-7, VelocityOffset=9)
    msg.timestamp, msg.channel = 12.5, "motion0"
    dup = copy.deepcopy(msg)
    assert isinstance(dup, can.Message) and dup.equals(msg, timestamp_delta=0.0)
    assert dup.channel == msg.channel and dup.is_rx == msg.is_rx
    dup.data[0] ^= 0xFF
    assert dup.data != msg.data  # a copy, not a view


def test_fast_frames_have_every_field_of_a_can_message() -> None:
    import copy

    from controller.drive.wire import Frame

    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]
    built = Frame.standard(0x201, b"\x01\x02\x03")
    plain = can.Message(arbitration_id=0x201, data=b"\x01\x02\x03", is_extended_id=False)
    assert {s: getattr(built, s) for s in slots} == {s: getattr(plain, s) for s in slots}
    built.is_rx, built.channel, built.timestamp = False, 3, 1.5
    dup = copy.deepcopy(built)
    assert {s: getattr(dup, s) for s in slots} == {s: getattr(built, s) for s in slots}


def test_the_fast_paths_agree_with_the_general_codec() -> None:
    from controller.drive.wire import CYCLIC_SIGNALS

    wire = Wire([3])
    for name, names in CYCLIC_SIGNALS.items():
        values = (0x1237, -5) if name == "TPDO1" else (-7, 123_456)
        fast = wire.encoder(name, 3)(*values)
        general = wire.encode(name, 3, **dict(zip(names, values, strict=True)))
        assert fast.arbitration_id == general.arbitration_id and fast.data == general.data
        length, unpack = wire.unpacker(name, 3)
        decoded = wire.decode(general)
        assert decoded is not None and length == len(general.data)
        assert unpack(general.data) == tuple(decoded[2][n] for n in names) == values


def test_a_stopped_drive_sends_no_emcy_and_syncs_follow_0x1005(pair: Pair) -> None:
    """CiA 301: a node NMT-stopped while enabled faults silently (its EMCY waits); SYNC is
    what 0x1005 names."""
    pair.master.recv(0)  # boot-up
    for word in (0x06, 0x07, 0x0F):
        pair.exchange(pair.wire.encode("NMT", NMT_Command=1, NMT_Node=1))
        t = sdo.SdoClient(pair.wire).write(1, 0x6040, 0, word, 2, 0)
        pair.exchange(t.request)
    assert pair.drive.state is PowerState.OPERATION_ENABLED
    answers = pair.exchange(nmt_frame(pair.wire, NmtCommand.STOP, 1))
    assert pair.drive.state is PowerState.FAULT
    assert not [a for a in answers if a and a[0] == "EMCY"], answers
    assert pair.drive.od[(0x1005, 0)].value == 0x80
    t = sdo.SdoClient(pair.wire).write(1, 0x1005, 0, 0x81, 4, 0)
    pair.exchange(nmt_frame(pair.wire, NmtCommand.PRE_OPERATIONAL, 1))
    pair.exchange(t.request)
    assert pair.drive._sync_id == 0x81
