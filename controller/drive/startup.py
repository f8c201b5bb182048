"""Bringing up one CiA 402 drive in CiA 301's order, as steps the cycle runs (generators that
yield once per cycle): identify it, then configure it, then start it.

1. ``identify``: NMT pre-operational (SDO only, PDOs off, mapping may change); read 0x1000
   (it must be a CiA 402 device), 0x1018 (vendor, product, revision, serial: ``axis.expect``
   may pin them) and 0x6064 (where the motor is). Nothing is written.
2. ``configure``: the PDO communication and mapping objects from the DBC (``pdo_mapping =
   "dbc"``; ``"drive"`` writes nothing and only compares), read back; the PDOs the DBC does
   not use switched off; then the parameters (0x6060 CSP, 0x60C2 / 0x1006 the period, 0x1017
   the drive's heartbeat, 0x1016 watching the master's, 0x6065, 0x607D, ``sdo_writes``);
   then NMT start.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator

import can

from controller.config import AxisConfig, BusConfig, LoopConfig, interpolation_period
from controller.drive.nmt import NmtCommand, nmt_frame
from controller.drive.pdo import INVALID, pdo_layouts
from controller.drive.profile import Identity, StartupError, Steps
from controller.drive.scaling import Scaling
from controller.drive.sdo import SdoClient, Transfer
from controller.drive.wire import Wire
from controller.faults import FaultKind

log = logging.getLogger(__name__)

CIA402 = 402  # 0x1000 bits 0..15: the device profile
IDENTITY_SUBS = {"vendor_id": 1, "product_code": 2, "revision": 3, "serial": 4}
MISSING = (0x0602_0000, 0x0609_0011)  # aborts meaning "no such object / sub-index"
HEARTBEAT_CONSUMER_FACTOR = 3  # a drive declares the master lost after this many periods


class DriveStartup:
    """The start-up of the drive at ``cfg.node_id``; frames go to ``outbox``, SDO through
    ``sdo``, time from ``now_ns()``."""

    def __init__(self, cfg: AxisConfig, loop: LoopConfig, bus: BusConfig, wire: Wire,
                 sdo: SdoClient, outbox: Callable[[can.Message], None],
                 now_ns: Callable[[], int]) -> None:  # fmt: skip
        self.cfg, self.loop, self.bus = cfg, loop, bus
        self.node = cfg.node_id
        self.wire, self.sdo, self.send, self.now_ns = wire, sdo, outbox, now_ns
        self.round_trips = 0

    # -- SDO, one transfer per step ----------------------------------------------------------

    def _transfer(self, transfer: Transfer) -> Generator[None, None, Transfer]:
        assert transfer.request is not None
        self.send(transfer.request)
        self.round_trips += 1
        while not transfer.done:
            yield
        return transfer

    def read(self, index: int, sub: int, signed: bool = False,
             optional: bool = False) -> Generator[None, None, int | None]:  # fmt: skip
        t = yield from self._transfer(self.sdo.read(self.node, index, sub, self.now_ns(), signed))
        if t.error:
            if optional and t.abort_code in MISSING:
                return None
            raise StartupError(_kind(t), t.error)
        return t.result

    def write(self, index: int, sub: int, value: int, size: int,
              optional: bool = False) -> Steps:  # fmt: skip
        t = yield from self._transfer(
            self.sdo.write(self.node, index, sub, value, size, self.now_ns())
        )
        if t.error and not (optional and t.abort_code in MISSING):
            raise StartupError(_kind(t), t.error)

    # -- 1. identify -------------------------------------------------------------------------

    def identify(self) -> Generator[None, None, Identity]:
        self.send(nmt_frame(self.wire, NmtCommand.PRE_OPERATIONAL, self.node))
        device: dict[str, int | None] = {}
        device_type = yield from self.read(0x1000, 0)
        assert device_type is not None
        device["device_type"] = device_type
        if device_type & 0xFFFF != CIA402:
            raise StartupError(FaultKind.STARTUP, f"node {self.node} is not a CiA 402 drive "
                               f"(0x1000 device type 0x{device_type:08X}, profile "
                               f"{device_type & 0xFFFF})")  # fmt: skip
        for name, sub in IDENTITY_SUBS.items():
            device[name] = yield from self.read(0x1018, sub, optional=sub > 1)
        for name, want in self.cfg.expect:
            got = device[name]
            if got != want:
                shown = "none" if got is None else f"0x{got:08X}"
                raise StartupError(FaultKind.STARTUP, f"node {self.node} is not the drive "
                                   f"axis.expect names: {name} is {shown}, expected "
                                   f"0x{want:08X}")  # fmt: skip
        position = yield from self.read(0x6064, 0, signed=True)
        assert position is not None
        device["statusword"] = yield from self.read(0x6041, 0)  # its power state: a FAULT?
        return Identity(position, device)

    # -- 2. configure ------------------------------------------------------------------------

    def configure(self, scaling: Scaling) -> Steps:
        if self.cfg.pdo_mapping == "dbc":
            for index, sub, value, size in pdo_writes(self.cfg, self.loop):
                yield from self.write(index, sub, value, size)
        yield from self._verify_mapping()
        yield from self._switch_off_unused_pdos()
        for index, sub, value, size in parameters(self.cfg, self.loop, self.bus, scaling):
            yield from self.write(index, sub, value, size)
        self.send(nmt_frame(self.wire, NmtCommand.START, self.node))

    def _verify_mapping(self) -> Steps:
        """Read the PDO objects back; any difference from the DBC refuses the drive."""
        for layout in pdo_layouts().values():
            expected = layout.expected(self.node, _transmission_type(self.loop, layout.name))
            for (index, sub), want in expected.items():
                got = yield from self.read(index, sub)
                if index == layout.comm_index and sub == 1:
                    assert got is not None
                    got &= ~0x4000_0000  # bit 30 (RTR not allowed) is the drive's choice
                if got != want:
                    what = (
                        "as the DBC maps it"
                        if self.cfg.pdo_mapping == "dbc"
                        else ('the DBC\'s mapping (axis.pdo_mapping = "drive": nothing written)')
                    )
                    raise StartupError(FaultKind.STARTUP, f"node {self.node} {layout.name}: "
                                       f"0x{index:04X}:{sub:02X} is "
                                       f"{'none' if got is None else hex(got)}, not {hex(want)} "
                                       f"{what}")  # fmt: skip

    def _switch_off_unused_pdos(self) -> Steps:
        """The CiA 402 predefined PDOs the DBC does not use would keep sending (or taking)
        frames: made invalid, if the drive has them."""
        used = {(layout.receive, layout.number) for layout in pdo_layouts().values()}
        for receive in (True, False):
            for number in range(1, 5):
                if (receive, number) in used:
                    continue
                comm = (0x1400 if receive else 0x1800) + number - 1
                cob = yield from self.read(comm, 1, optional=True)
                if cob is not None and not cob & INVALID:
                    yield from self.write(comm, 1, cob | INVALID, 4)


def _transmission_type(loop: LoopConfig, name: str) -> int | None:
    return loop.tpdo2_every if name == "TPDO2" else None


def pdo_writes(cfg: AxisConfig, loop: LoopConfig) -> list[tuple[int, int, int, int]]:
    """(index, subindex, value, size) that map the DBC's PDOs on the axis's node."""
    writes = []
    for layout in pdo_layouts().values():
        writes += layout.writes(cfg.node_id, _transmission_type(loop, layout.name))
    return writes


def parameters(cfg: AxisConfig, loop: LoopConfig, bus: BusConfig,
               scaling: Scaling) -> list[tuple[int, int, int, int]]:  # fmt: skip
    """(index, subindex, value, size) of the drive's parameters."""
    value, index = interpolation_period(loop.period_ms)
    lo, hi = soft_limit_counts(cfg, scaling)
    fe_window = max(1, round(cfg.following_error * cfg.counts_per_unit * 2))
    consumer_ms = HEARTBEAT_CONSUMER_FACTOR * bus.master_heartbeat_ms
    return [
        (0x6060, 0, 8, 1),  # modes of operation: cyclic synchronous position
        (0x60C2, 2, index, 1),
        (0x60C2, 1, value, 1),
        (0x1006, 0, round(loop.period_ms * 1000), 4),
        (0x1017, 0, cfg.heartbeat_ms, 2),
        (0x1016, 1, bus.master_node_id << 16 | consumer_ms, 4),  # watch the master
        (0x6065, 0, fe_window, 4),  # the drive's own window: twice ours, a backstop
        (0x607D, 1, lo, 4),
        (0x607D, 2, hi, 4),
        *((i, s, v, n) for i, s, n, v in cfg.sdo_writes),
    ]


def soft_limit_counts(cfg: AxisConfig, scaling: Scaling) -> tuple[int, int]:
    """The soft limits as the drive's software position limits (0x607D:01, :02), in counts."""
    lo, hi = sorted(scaling.position_counts(x) for x in cfg.soft_limits)
    return lo, hi


def writes_of(cfg: AxisConfig, loop: LoopConfig, bus: BusConfig) -> list[tuple[int, int, int, int]]:
    """Everything bring-up writes to the axis's drive: (index, subindex, value, size)."""
    scaling = Scaling(cfg.counts_per_unit, cfg.invert, cfg.offset)
    pdos = pdo_writes(cfg, loop) if cfg.pdo_mapping == "dbc" else []
    return pdos + parameters(cfg, loop, bus, scaling)


def _kind(t: Transfer) -> FaultKind:
    return FaultKind.STARTUP_NO_REPLY if t.timed_out else FaultKind.STARTUP
