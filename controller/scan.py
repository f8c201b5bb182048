"""What is on the bus: every CANopen node and every ODrive, read-only (`motion scan`).

It listens for heartbeats and boot-ups (an ODrive is known by its own heartbeat, command 1
of its id range), asks every node id 1..127 for its device type
(0x1000) all at once, then reads the identity (0x1018) and name (0x1008, segmented) of those
that answered, and of CiA 402 drives the modes they offer (0x6502) and their factor group
(0x608F, 0x6091, 0x6092: a drive that scales its positions). It only reads: no node is
started, mapped or enabled. An SDO request is never sent to an id that falls in an ODrive's
range (0x600 + n is ODrive node 48..51's command space: a probe there would be a command).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import can

from controller.config import Config
from controller.drive import odrive_wire
from controller.drive.nmt import nmt_state_name
from controller.drive.sdo import SdoClient, Transfer
from controller.drive.startup import CIA402, FACTOR_GROUP
from controller.drive.wire import MalformedFrame, Wire

NODE_IDS = range(1, 128)
PROBE_TIMEOUT_NS = 200_000_000
LISTEN_S = 0.3  # heartbeats and boot-ups are collected this long first
READS = (("vendor_id", 0x1018, 1), ("product_code", 0x1018, 2), ("revision", 0x1018, 3),
         ("serial", 0x1018, 4), ("name", 0x1008, 0))  # fmt: skip


@dataclass
class Node:
    node_id: int
    nmt_state: str | None = None
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    name: str | None = None
    supported_modes: int | None = None  # 0x6502 of a CiA 402 drive
    factor_group: dict[str, int] | None = None  # what of 0x608F / 0x6091 / 0x6092 it has
    profile: str = "cia402"  # "odrive": found by its heartbeat (node 0..63)
    axis_state: str | None = None  # an ODrive's, from its heartbeat
    axis_error: str | None = None

    @property
    def scales(self) -> bool:
        """Its factor group is not 1:1: its positions are not encoder increments."""
        return any(v != 1 for v in (self.factor_group or {}).values())

    def as_dict(self) -> dict:
        return asdict(self)


def scan(bus: can.BusABC, exclude: frozenset[int] = frozenset(),
         clock: Callable[[], int] = time.monotonic_ns,
         odrives: frozenset[int] = frozenset()) -> list[Node]:  # fmt: skip
    """Every node that answers on ``bus`` (``exclude``: CANopen ids that are not drives, e.g.
    the master's own; ``odrives``: ODrive nodes known to be there, from the config), CANopen
    nodes by node id, then ODrives."""
    heard: dict[int, Node] = {}  # ODrives, by their heartbeats
    wire = Wire(list(NODE_IDS))
    sdo = SdoClient(wire, timeout_ns=PROBE_TIMEOUT_NS)
    nodes: dict[int, Node] = {}

    def pump(transfers: dict[int, Transfer], limit_s: float) -> None:
        """Receive (and send what the client queues) until every transfer is done."""
        end = clock() + round(limit_s * 1e9)
        while clock() < end and not (transfers and all(t.done for t in transfers.values())):
            for queued in sdo.outgoing:
                bus.send(queued)
            sdo.outgoing.clear()
            msg = bus.recv(0.002)
            if msg is not None:  # ODrives are heard before any probe (its replies would pass)
                _take(msg, wire, sdo, nodes, heard if not transfers else None)
            sdo.poll(clock())

    def ask(node_ids: list[int], index: int, sub: int) -> dict[int, Transfer]:
        if not node_ids:
            return {}
        asked = {}
        for n in node_ids:
            t = asked[n] = sdo.read(n, index, sub, clock())
            assert t.request is not None
            bus.send(t.request)
        pump(asked, 2 * PROBE_TIMEOUT_NS / 1e9)
        return {n: t for n, t in asked.items() if t.done and t.error is None}

    pump({}, LISTEN_S)
    for o in {*odrives, *heard}:  # no SDO request into an ODrive's command space
        exclude = exclude | {n for n in NODE_IDS if 0x580 + n in odrive_wire.node_ids(o)
                             or 0x600 + n in odrive_wire.node_ids(o)}  # fmt: skip
    ids = [n for n in NODE_IDS if n not in exclude]
    for n, t in ask(ids, 0x1000, 0).items():
        nodes.setdefault(n, Node(n)).device_type = t.result
    found = [n for n, node in nodes.items() if node.device_type is not None]
    for name, index, sub in READS:
        for n, t in ask(found, index, sub).items():
            text = t.data.rstrip(b"\0").decode(errors="replace")
            setattr(nodes[n], name, text if name == "name" else t.result)
    drives = [n for n in found if (nodes[n].device_type or 0) & 0xFFFF == CIA402]
    for n, t in ask(drives, 0x6502, 0).items():
        nodes[n].supported_modes = t.result
    for what, index, sub in FACTOR_GROUP:
        for n, t in ask(drives, index, sub).items():
            if t.result is not None:
                nodes[n].factor_group = {**(nodes[n].factor_group or {}), what: t.result}
    return [nodes[n] for n in sorted(nodes)] + [heard[o] for o in sorted(heard)]


def _take(msg: can.Message, wire: Wire, sdo: SdoClient, nodes: dict[int, Node],
          heard: dict[int, Node] | None) -> None:  # fmt: skip
    if heard is not None and _odrive_heartbeat(msg, heard):
        return
    try:
        decoded = wire.decode(msg)
    except MalformedFrame:
        return
    if decoded is None:
        return
    name, node, sig = decoded
    if name == "SDO_Response":
        sdo.on_response(node, sig)
    elif name == "Heartbeat":
        state = sig["NMT_State"]
        # A boot-up (0x00) is followed by PRE-OPERATIONAL.
        nodes.setdefault(node, Node(node)).nmt_state = (
            "PRE_OPERATIONAL" if state == 0 else nmt_state_name(state)
        )


_ODRIVE_HEARTBEAT = odrive_wire.codec("Heartbeat")


def _odrive_heartbeat(msg: can.Message, heard: dict[int, Node]) -> bool:
    """An ODrive's heartbeat (its command 1, 8 bytes, a known axis state): noted. While the
    scan listens, CANopen nodes send 1-byte heartbeats and no PDOs, so the shape tells."""
    beat = _ODRIVE_HEARTBEAT.command
    if (msg.is_extended_id or msg.is_remote_frame or len(msg.data) != 8
            or odrive_wire.command_of(msg.arbitration_id) != beat):  # fmt: skip
        return False
    error, state, motor, encoder, controller = _ODRIVE_HEARTBEAT.unpack(msg.data)
    # Its flag bytes are 0 or 1 (the controller's bit 7: trajectory done): a CANopen PDO
    # that happens to land on such an id rarely looks like that.
    if (state not in odrive_wire.STATE_NAMES or motor > 1 or encoder > 1
            or controller & 0x7F > 1):  # fmt: skip
        return False
    node = odrive_wire.node_of(msg.arbitration_id)
    heard[node] = Node(node, profile="odrive", axis_state=odrive_wire.state_name(state),
                       axis_error=odrive_wire.error_text(error), name="ODrive")  # fmt: skip
    return True


def configured_odrives(cfg: Config) -> frozenset[int]:
    """The ODrive nodes the config names (their ids get no SDO probe, heard or not)."""
    return frozenset(a.node_id for a in cfg.axes if a.profile == "odrive")
