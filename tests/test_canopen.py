"""Interop with an independent CANopen stack, the ``canopen`` library, both ways, on the
`virtual` bus in real time: canopen's master drives our virtual drive (SDO, PDO read and
remap, the CiA 402 state machine, the mode of operation), and our controller brings up,
remaps, verifies, enables and moves a canopen LocalNode that holds a CiA 402 dictionary with
the predefined mapping (the virtual drive's EDS)."""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError

from controller.config import parse
from controller.direct import LocalClient
from controller.machine import Machine
from controller.session import Session
from sim import od as od_mod
from sim.eds import eds_text
from sim.runner import SimRunner
from tests.foreign_drive import ForeignDrive

ROOT = Path(__file__).resolve().parents[1]
EDS = ROOT / "sim" / "virtual_drive.eds"
_channels = itertools.count()


def test_the_checked_in_eds_is_the_virtual_drives_own() -> None:
    assert EDS.read_text() == eds_text(), "run: python -m sim.eds > sim/virtual_drive.eds"
    od = canopen.import_od(str(EDS), node_id=3)
    ours = od_mod.dictionary(3)
    for (index, sub), entry in ours.items():
        top = od[index]
        obj = top if isinstance(top, canopen.objectdictionary.ODVariable) else top[sub]
        if entry.text is None:  # strings have no fixed length
            assert len(obj) == 8 * entry.size, (hex(index), sub)
        assert obj.writable == entry.writable, (hex(index), sub)
        if entry.text is None and (index, sub) != (0x1018, 4):
            assert obj.default == entry.value, (hex(index), sub)


@pytest.fixture
def virtual_drive():
    """Our virtual drive alone on a fresh channel (real time), and canopen's network there."""
    channel = f"canopen-{next(_channels)}"
    cfg = parse({"bus": {"channel": channel}, "loop": {"realtime": "off"}})
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    runner = SimRunner(bus, cfg)
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    node = canopen.BaseNode402(1, str(EDS))
    network.add_node(node)
    runner.start()
    try:
        yield node, network, runner.drives["x"]
    finally:
        network.disconnect()
        runner.stop()
        bus.shutdown()


def test_canopen_reads_remaps_and_drives_the_virtual_drive(virtual_drive) -> None:
    node, network, drive = virtual_drive
    node.nmt.state = "PRE-OPERATIONAL"
    assert node.sdo[0x1000].raw == od_mod.DEVICE_TYPE
    assert node.sdo[0x1008].raw == od_mod.DEVICE_NAME.decode()  # a segmented upload
    assert node.sdo[0x1018][1].raw == od_mod.VENDOR_ID
    with pytest.raises(SdoAbortedError) as err:
        node.sdo.upload(0x2345, 0)
    assert err.value.code == 0x06020000
    assert node.sdo[0x1000].raw == od_mod.DEVICE_TYPE  # the abort left nothing behind
    # The CiA 402 predefined mapping, read by canopen.
    node.tpdo.read()
    node.rpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041]
    assert [v.index for v in node.rpdo[1].map] == [0x6040]
    assert [v.index for v in node.rpdo[2].map] == [0x6040, 0x6060]
    # Remapped and saved by canopen (its own order of CiA 301 writes), read back.
    tpdo = node.tpdo[3]
    tpdo.clear()
    tpdo.add_variable(0x6041)
    tpdo.add_variable(0x6064)
    tpdo.add_variable(0x6061)
    tpdo.trans_type = 1
    tpdo.enabled = True
    # canopen takes an event-driven TPDO received twice for a periodic one and then waits
    # for the next: make the one with 0x6061 synchronous, as a master running SYNC would.
    node.tpdo[2].trans_type = 1
    node.tpdo.save()
    node.tpdo.read()
    assert [v.index for v in node.tpdo[3].map] == [0x6041, 0x6064, 0x6061]
    assert node.tpdo[3].trans_type == 1
    with pytest.raises(SdoAbortedError) as err:  # 9 bytes do not fit a PDO
        node.sdo[0x1A03][0].raw = 0
        for k, (index, bits) in enumerate(((0x6064, 32), (0x606C, 32), (0x6060, 8)), 1):
            node.sdo[0x1A03][k].raw = index << 16 | bits
        node.sdo[0x1A03][0].raw = 3
    assert err.value.code == od_mod.DEVICE_STATE  # the PDO is valid: its mapping is fixed
    node.nmt.state = "OPERATIONAL"
    with pytest.raises(SdoAbortedError) as err:
        node.sdo[0x1A00][0].raw = 0
    assert err.value.code == od_mod.DEVICE_STATE  # no remapping while operational
    # The CiA 402 state machine and the mode of operation, through canopen's profile.
    node.nmt.state = "PRE-OPERATIONAL"
    node.setup_402_state_machine()
    node.nmt.state = "OPERATIONAL"
    network.sync.start(0.01)
    try:
        node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
        assert node.op_mode == "CYCLIC SYNCHRONOUS POSITION"
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED" and drive.state.value == "OPERATION_ENABLED"
        node.state = "SWITCH ON DISABLED"
        assert drive.state.value == "SWITCH_ON_DISABLED"
    finally:
        network.sync.stop()


def test_the_controller_brings_up_and_moves_a_canopen_local_node() -> None:
    """Our controller against canopen's LocalNode holding the virtual drive's EDS (the
    foreign-drive emulator of tests/foreign_drive.py): read, remapped, verified, enabled,
    moved, switched off and released; canopen reads back what was written."""
    channel = f"canopen-local-{next(_channels)}"
    network = canopen.Network()
    network.connect(interface="virtual", channel=channel, receive_own_messages=False)
    local = ForeignDrive(network, 1, EDS, position=12_345)
    # A long period: canopen's node answers from a thread of its own, not within the cycle.
    cfg = parse({"bus": {"channel": channel}, "loop": {"realtime": "off", "period_ms": 10.0},
                 "simulator": {"enabled": False},
                 "axis": [{"name": "x", "node_id": 1, "heartbeat_ms": 200}]})  # fmt: skip
    try:
        with Session(cfg, enable=False) as session, Machine(session) as machine:
            machine.start()
            axis = session.axis("x")
            assert (
                axis.identity is not None and axis.identity.device["vendor_id"] == od_mod.VENDOR_ID
            )
            assert axis.position == pytest.approx(12.345)
            c = LocalClient(session, machine)
            c.call("enable")
            ticket = machine.move("x", 20.0)
            assert c.follow(ticket, 20.0)["outcome"] == "done"
            assert session.wait_for(lambda: local.position == 20_000, 2.0), local.position
            assert session.wait_for(lambda: axis.position == pytest.approx(20.0), 2.0)
            assert local.node.sdo[0x1016][1].raw == 127 << 16 | 300  # it watches our heartbeat
        # canopen reads back the mapping our controller wrote from the DBC.
        local.node.tpdo.read()
        local.node.rpdo.read()
        assert [v.index for v in local.node.tpdo[1].map] == [0x6041, 0x6064]
        assert [v.index for v in local.node.tpdo[2].map] == [0x606C, 0x60F4]
        assert [v.index for v in local.node.rpdo[1].map] == [0x607A, 0x60B1]
        assert [v.index for v in local.node.rpdo[2].map] == [0x6040]
        assert not local.node.tpdo[3].enabled and not local.node.rpdo[4].enabled
        assert local.node.sdo[0x1016][1].raw == 0  # released on the way out: no watch left
        assert local.controlwords[-1] == 0x06 and local.state == "RTSO"  # switched off
    finally:
        local.close()
        network.disconnect()


def test_scan_finds_every_node_and_only_reads() -> None:
    from controller.scan import scan

    channel = f"scan-{next(_channels)}"
    cfg = parse({"bus": {"channel": channel}, "loop": {"realtime": "off"},
                 "axis": [{"name": "x", "node_id": 3}, {"name": "y", "node_id": 17}]})  # fmt: skip
    drives_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    ours = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    listener = can.Bus(interface="virtual", channel=channel)
    runner = SimRunner(drives_bus, cfg)
    runner.start()
    try:
        nodes = scan(ours, exclude=frozenset({127}))
    finally:
        runner.stop()
    seen = []
    while (m := listener.recv(0)) is not None:
        seen.append(m)
    for b in (drives_bus, ours, listener):
        b.shutdown()
    assert [(n.node_id, n.nmt_state, n.vendor_id, n.name) for n in nodes] == [
        (3, "PRE_OPERATIONAL", od_mod.VENDOR_ID, "virtual CiA 402 drive"),
        (17, "PRE_OPERATIONAL", od_mod.VENDOR_ID, "virtual CiA 402 drive"),
    ]
    assert nodes[1].serial == 0x5EED_0000 + 17 and nodes[0].device_type == od_mod.DEVICE_TYPE
    requests = [m for m in seen if 0x600 < m.arbitration_id < 0x680]
    # Uploads and their segments only (and the aborts of the probes nobody answered).
    assert requests and all(m.data[0] in (0x40, 0x60, 0x70, 0x80) for m in requests)
    assert not [m for m in seen if m.arbitration_id == 0 or 0x200 <= m.arbitration_id < 0x580]
    assert runner.drives["x"].nmt.name == "PRE_OPERATIONAL"  # never started
