"""What is on the bus: every CANopen node, read-only (`motion scan`).

It listens for heartbeats and boot-ups, asks every node id 1..127 for its device type
(0x1000) all at once, then reads the identity (0x1018) and name (0x1008, segmented) of those
that answered, and of CiA 402 drives the modes they offer (0x6502) and their factor group
(0x608F, 0x6091, 0x6092: a drive that scales its positions). It only reads: no node is
started, mapped or enabled.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import can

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

    @property
    def scales(self) -> bool:
        """Its factor group is not 1:1: its positions are not encoder increments."""
        return any(v != 1 for v in (self.factor_group or {}).values())

    def as_dict(self) -> dict:
        return asdict(self)


def scan(bus: can.BusABC, exclude: frozenset[int] = frozenset(),
         clock: Callable[[], int] = time.monotonic_ns) -> list[Node]:  # fmt: skip
    """Every node that answers on ``bus`` (``exclude``: ids that are not drives, e.g. the
    master's own), by node id."""
    ids = [n for n in NODE_IDS if n not in exclude]
    wire = Wire(ids)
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
            if msg is not None:
                _take(msg, wire, sdo, nodes)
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
    return [nodes[n] for n in sorted(nodes)]


def _take(msg: can.Message, wire: Wire, sdo: SdoClient, nodes: dict[int, Node]) -> None:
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
