"""Bringing up one CiA 402 drive in CiA 301's order, planned from the drive's own dictionary, as
steps the cycle runs (generators that yield once per cycle): identify it, then configure it.

1. ``identify``: NMT pre-operational (SDO only, PDOs off, mapping may change); read 0x1000
   (it must be a CiA 402 device), 0x1018 (``[axis.cia402] expect`` may pin the identity), 0x6064
   (where the motor is), 0x6041, 0x6502 (the modes it has) and the factor group (0x608F,
   0x6091, 0x6092). Nothing is written.
2. ``configure``: what the drive has is learnt from its EDS (``[axis.cia402] eds``) when given,
   else by reading (``dictionary.py``); the mode from its ``mode`` and 0x6502 (CSP where listed,
   else interpolated position); the cyclic layout from what the drive can map (``layout.py``).
   Then every object is read first and written only if it exists and differs: the PDOs
   (``pdo_mapping = "dbc"``; ``"drive"`` only verifies), the PDOs the layout does not use
   switched off, 0x6060 (confirmed by 0x6061), 0x60C2 / 0x1006 the period, 0x1017, 0x1016 (the
   drive watching the master's heartbeat), 0x6065, 0x607D and ``sdo_writes``; optional objects
   the drive lacks are skipped, and said (``notes``). Then NMT start.

A bring-up that fails says which step, object and value, and ``restore`` puts back the PDOs
it changed and releases the heartbeat consumer, so a failed start leaves nothing half done.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path

import can

from controller.config import AxisConfig, BusConfig, LoopConfig
from controller.drive.cia402_settings import interpolation_period
from controller.drive.cia402_settings import of as settings_of
from controller.drive.dictionary import Dictionary, DictionaryError
from controller.drive.layout import (
    CSP,
    IP,
    PDO_NUMBERS,
    Layout,
    LayoutError,
    Pdo,
    Role,
    default_layout,
    plan_layout,
    role_object,
)
from controller.drive.nmt import NmtCommand, nmt_frame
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
INVALID = 0x8000_0000  # COB-ID bit 31: the PDO does not exist (CiA 301)
RTR_NOT_ALLOWED = 0x4000_0000  # COB-ID bit 30: the drive's choice
MODE_BITS = {CSP: 1 << 7, IP: 1 << 6}  # 0x6502
MODE_NAMES = {1: "profile position", 2: "velocity", 3: "profile velocity", 4: "profile torque",
              6: "homing", 7: "interpolated position", 8: "cyclic synchronous position",
              9: "cyclic synchronous velocity", 10: "cyclic synchronous torque"}  # fmt: skip
MODE_CONFIRM_NS = 1_000_000_000  # 0x6061 must show the mode written within this
FACTOR_GROUP = (("encoder increments", 0x608F, 1), ("motor revolutions", 0x608F, 2),
                ("gear motor revolutions", 0x6091, 1), ("gear shaft revolutions", 0x6091, 2),
                ("feed", 0x6092, 1), ("feed shaft revolutions", 0x6092, 2))  # fmt: skip


@dataclass(frozen=True)
class Param:
    """One object bring-up sets: read first, written only if present and different."""

    index: int
    sub: int
    value: int
    size: int
    what: str
    required: bool = True
    signed: bool = False


@dataclass
class _PdoWas:
    """A PDO's configuration as bring-up found it (to compare with, and to put back)."""

    cob_id: int | None
    trans: int | None
    entries: list[int] = field(default_factory=list)


def supported_modes_text(bits: int) -> str:
    """The modes 0x6502 lists, by name."""
    names = [MODE_NAMES.get(m, f"mode {m}") for m in range(1, 33) if bits & (1 << (m - 1))]
    return ", ".join(names) or "none"


def choose_mode(wanted: str, supported: int | None) -> int:
    """The mode to run in: ``axis.mode`` against 0x6502 (None: the drive does not list its
    modes, the config is taken at its word; auto is CSP then)."""
    if supported is None:
        return IP if wanted == "ip" else CSP
    for name, mode in (("csp", CSP), ("ip", IP)):
        if wanted in (name, "auto") and supported & MODE_BITS[mode]:
            return mode
    asked = {"auto": "cyclic synchronous or interpolated position", "csp": MODE_NAMES[CSP],
             "ip": MODE_NAMES[IP]}[wanted]  # fmt: skip
    raise StartupError(FaultKind.STARTUP, f"the drive offers no {asked} mode (axis.mode = "
                       f"{wanted!r}); 0x6502 = 0x{supported:08X} lists "
                       f"{supported_modes_text(supported)}")  # fmt: skip


def dictionary_of(cfg: AxisConfig, base: Path | None = None) -> Dictionary:
    """The drive's dictionary as far as it is known before talking to it: its file, if
    ``[axis.cia402] eds`` names one (DictionaryError if it cannot be read), else empty (learnt)."""
    eds = settings_of(cfg).eds
    if eds is None:
        return Dictionary()
    path = Path(eds) if base is None or Path(eds).is_absolute() else base / eds
    return Dictionary.from_file(path, cfg.node_id)


class DriveStartup:
    """The start-up of the drive at ``cfg.node_id``; frames go to ``outbox``, SDO through
    ``sdo``, time from ``now_ns()``."""

    def __init__(self, cfg: AxisConfig, loop: LoopConfig, bus: BusConfig, wire: Wire,
                 sdo: SdoClient, outbox: Callable[[can.Message], None],
                 now_ns: Callable[[], int],
                 dictionary: Dictionary | None = None) -> None:  # fmt: skip
        self.cfg, self.loop, self.bus = cfg, loop, bus
        self.settings = settings_of(cfg)
        self.node = cfg.node_id
        self.wire, self.sdo, self.send, self.now_ns = wire, sdo, outbox, now_ns
        self.dictionary = dictionary if dictionary is not None else Dictionary()
        self.round_trips = 0
        self.writes = 0  # SDO downloads made (a drive configured already needs none)
        self.notes: list[str] = []  # what an optional object's absence means, for the user
        self.supported_modes: int | None = None
        self.layout: Layout = default_layout(CSP, loop.tpdo2_every)
        self.mode = CSP
        self.consumer_written = False  # 0x1016:01 was set: release() takes it back
        self._changed_pdos: dict[tuple[bool, int], _PdoWas] = {}

    # -- SDO, one transfer per step ----------------------------------------------------------

    def _transfer(self, transfer: Transfer) -> Generator[None, None, Transfer]:
        assert transfer.request is not None
        self.send(transfer.request)
        self.round_trips += 1
        while not transfer.done:
            yield
        return transfer

    def read(self, index: int, sub: int, signed: bool = False, optional: bool = False,
             what: str = "") -> Generator[None, None, int | None]:  # fmt: skip
        """The object's value; None if ``optional`` and the drive has no such object (an
        abort 0x06020000 / 0x06090011, learnt into the dictionary)."""
        t = yield from self._transfer(self.sdo.read(self.node, index, sub, self.now_ns(), signed))
        if t.error:
            if optional and t.abort_code in MISSING:
                self.dictionary.learn(index, sub, None)
                return None
            raise StartupError(_kind(t), _named(t.error, what))
        if self.dictionary.has(index, sub) is None:
            self.dictionary.learn(index, sub, len(t.data))
        return t.result

    def write(self, index: int, sub: int, value: int, size: int, optional: bool = False,
              what: str = "") -> Steps:  # fmt: skip
        t = yield from self._transfer(
            self.sdo.write(self.node, index, sub, value, size, self.now_ns())
        )
        self.writes += 1
        if t.error and not (optional and t.abort_code in MISSING):
            raise StartupError(_kind(t), _named(t.error, what or f"writing {value} ({value:#x})"))

    def _current(self, p: Param) -> Generator[None, None, tuple[bool, int | None]]:
        """(present, its value) in one read; a write-only object is present, value None."""
        if self.dictionary.has(p.index, p.sub) is False:
            return False, None
        t = yield from self._transfer(self.sdo.read(self.node, p.index, p.sub, self.now_ns(),
                                                    p.signed))  # fmt: skip
        if t.abort_code in MISSING:
            self.dictionary.learn(p.index, p.sub, None)
            return False, None
        if t.abort_code == WRITE_ONLY:
            return True, None
        if t.error:
            raise StartupError(_kind(t), _named(t.error, p.what))
        return True, t.result

    def _has(self, index: int, sub: int) -> Generator[None, None, bool]:
        """Whether the drive has the object: from its file, or read to see."""
        known = self.dictionary.has(index, sub)
        if known is not None:
            return known
        value = yield from self.read(index, sub, optional=True)
        return value is not None

    # -- 1. identify -------------------------------------------------------------------------

    def identify(self) -> Generator[None, None, Identity]:
        self.send(nmt_frame(self.wire, NmtCommand.PRE_OPERATIONAL, self.node))
        device: dict[str, int | None] = {}
        try:
            device_type = yield from self.read(0x1000, 0, what="the device type")
        except StartupError as err:
            if err.kind is not FaultKind.STARTUP_NO_REPLY:
                raise
            raise StartupError(err.kind, f"{err}: no drive answers as node {self.node}; check "
                               f"its power, its node id, the bitrate ({self.bus.bitrate}), the "
                               "wiring and the termination (`motion scan` lists the nodes that "
                               "answer)") from None  # fmt: skip
        assert device_type is not None
        device["device_type"] = device_type
        if device_type & 0xFFFF != CIA402:
            raise StartupError(FaultKind.STARTUP, f"node {self.node} is not a CiA 402 drive "
                               f"(0x1000 device type 0x{device_type:08X}, profile "
                               f"{device_type & 0xFFFF})")  # fmt: skip
        for name, sub in IDENTITY_SUBS.items():
            device[name] = yield from self.read(0x1018, sub, optional=sub > 1)
        for name, want in self.settings.expect:
            got = device[name]
            if got != want:
                shown = "none" if got is None else f"0x{got:08X}"
                raise StartupError(FaultKind.STARTUP, f"node {self.node} is not the drive "
                                   f"axis.cia402.expect names: {name} is {shown}, expected "
                                   f"0x{want:08X}")  # fmt: skip
        position = yield from self.read(0x6064, 0, signed=True, what="the position actual")
        assert position is not None
        device["statusword"] = yield from self.read(0x6041, 0)  # its power state: a FAULT?
        self.supported_modes = yield from self.read(0x6502, 0, optional=True)
        device["supported_modes"] = self.supported_modes
        factors = yield from self.factor_group()
        device.update({f"factor {k}": v for k, v in factors.items()})
        if any(v not in (None, 1) for v in factors.values()):
            self.notes.append(f"node {self.node} scales positions by its factor group "
                              f"({factor_text(factors)}): axis.counts_per_unit counts in the "
                              "drive's position units, not encoder increments")  # fmt: skip
        return Identity(position, device)

    def factor_group(self) -> Generator[None, None, dict[str, int | None]]:
        """0x608F / 0x6091 / 0x6092 as the drive has them (None: absent)."""
        out: dict[str, int | None] = {}
        for name, index, sub in FACTOR_GROUP:
            if self.dictionary.has(index, sub) is False:
                out[name] = None
                continue
            out[name] = yield from self.read(index, sub, optional=True)
        return out

    # -- 2. configure ------------------------------------------------------------------------

    def configure(self, scaling: Scaling) -> Steps:
        self.mode = choose_mode(self.settings.mode, self.supported_modes)
        self.layout = yield from self._plan_layout()
        for note in self._layout_notes():
            self.notes.append(note)
        yield from self._configure_pdos()
        yield from self._set_mode()
        for p in parameters(self.cfg, self.loop, self.bus, scaling, self.mode):
            yield from self._set(p)
        self.notes = list(dict.fromkeys(self.notes))  # one per finding
        for note in self.notes:
            log.warning("axis %s: %s", self.cfg.name, note)
        self.send(nmt_frame(self.wire, NmtCommand.START, self.node))

    def _plan_layout(self) -> Generator[None, None, Layout]:
        """The layout the drive can carry: what it has and can map, and its PDO sizes."""
        why: dict[Role, str | None] = {}
        for role in (Role.TARGET, Role.CONTROLWORD, Role.STATUSWORD, Role.POSITION,
                     Role.VELOCITY_OFFSET, Role.VELOCITY, Role.FOLLOWING_ERROR):  # fmt: skip
            index, sub, bits, _ = role_object(role, self.mode)
            reason = self.dictionary.why_not_mappable(index, sub, bits, role.received)
            if reason is None and self.dictionary.has(index, sub) is None:
                present = yield from self._has(index, sub)
                reason = None if present else f"the drive has no 0x{index:04X}:{sub:02X}"
            why[role] = reason
        dbc = default_layout(self.mode, self.loop.tpdo2_every)
        caps: dict[tuple[bool, int], int | None] = {}
        fits = True
        for p in dbc.pdos:  # enough for the DBC's layout? (a read or two each, learnt)
            needed = len([r for r in p.roles if why[r] is None])
            got = yield from self._capacity(p.receive, p.number, needed)
            caps[(p.receive, p.number)] = got
            fits = fits and (got or 0) >= needed
        if not fits:  # it must be packed: every PDO's size, exactly
            for receive in (True, False):
                for n in PDO_NUMBERS:
                    caps[(receive, n)] = yield from self._capacity(receive, n, None)
        try:
            return plan_layout(self.mode, self.loop.tpdo2_every, why.get,
                               lambda r, n: caps.get((r, n)))  # fmt: skip
        except LayoutError as err:
            raise StartupError(FaultKind.STARTUP, f"node {self.node}: {err}") from None

    def _capacity(self, receive: bool, number: int,
                  needed: int | None) -> Generator[None, None, int | None]:  # fmt: skip
        """How many entries PDO ``number``'s mapping takes (None: no such PDO); with
        ``needed``, only whether it takes that many (then ``needed`` or the exact count)."""
        comm = (0x1400 if receive else 0x1800) + number - 1
        mapping = comm + 0x200
        known = self.dictionary.map_capacity(mapping)
        if known is not None:
            return known if self.dictionary.has(comm, 1) else None
        if not (yield from self._has(comm, 1)):
            return None
        if needed is not None and needed > 0 and (yield from self._has(mapping, needed)):
            return needed
        count = 0
        for sub in range(1, 9):
            if not (yield from self._has(mapping, sub)):
                break
            count = sub
        return count

    def _layout_notes(self) -> list[str]:
        notes = []
        for role, why in self.layout.missing:
            if role is Role.VELOCITY_OFFSET:
                notes.append(f"node {self.node} takes no velocity offset ({why}): setpoints "
                             "carry position only")  # fmt: skip
            else:
                notes.append(f"node {self.node} sends no {role.value} ({why})")
        if self.layout.mode == IP:
            notes.append(f"node {self.node} runs in interpolated position mode (0x6502 lists "
                         "no cyclic synchronous position)" if self.settings.mode == "auto"
                         else f"node {self.node} runs in interpolated position mode")  # fmt: skip
        return notes

    # -- the PDOs ------------------------------------------------------------------------------

    def _configure_pdos(self) -> Steps:
        """Each PDO of the layout as it must be (read first; rewritten only if it differs),
        the others switched off; with ``pdo_mapping = "drive"`` only compared."""
        used = {(p.receive, p.number): p for p in self.layout.pdos}
        for p in self.layout.pdos:
            was = yield from self._read_pdo(p.receive, p.number, len(p.entries))
            if _matches(was, p, self.node):
                continue
            if self.settings.pdo_mapping == "drive":
                raise StartupError(FaultKind.STARTUP, f"node {self.node} {p.name} is "
                                   f"{_pdo_text(was)}, not {p.describe()} (axis.cia402."
                                   "pdo_mapping = \"drive\": nothing written)")  # fmt: skip
            self._changed_pdos[(p.receive, p.number)] = was
            yield from self._write_pdo(p)
        for receive in (True, False):
            for n in PDO_NUMBERS:
                if (receive, n) in used:
                    continue
                comm = (0x1400 if receive else 0x1800) + n - 1
                if self.dictionary.has(comm, 1) is False:
                    continue
                cob = yield from self.read(comm, 1, optional=True)
                if cob is not None and not cob & INVALID:
                    name = f"{'R' if receive else 'T'}PDO{n}"
                    yield from self.write(comm, 1, cob | INVALID, 4,
                                          what=f"switching off {name}, which the layout does "
                                               "not use")  # fmt: skip

    def _read_pdo(self, receive: bool, number: int,
                  entries: int) -> Generator[None, None, _PdoWas]:  # fmt: skip
        comm = (0x1400 if receive else 0x1800) + number - 1
        name = f"{'R' if receive else 'T'}PDO{number}"
        cob = yield from self.read(comm, 1, what=f"{name}'s COB-ID")
        trans = yield from self.read(comm, 2, optional=True)
        count = yield from self.read(comm + 0x200, 0, what=f"{name}'s mapping count")
        mapped = []
        for sub in range(1, (count or 0) + 1):
            e = yield from self.read(comm + 0x200, sub, what=f"{name}'s mapping entry {sub}")
            mapped.append(e or 0)
        return _PdoWas(cob, trans, mapped)

    def _write_pdo(self, p: Pdo) -> Steps:
        """CiA 301's order: invalid, mapping cleared, the entries, their count, the
        transmission type, valid again."""
        cob = p.cob_id(self.node)
        what = f"configuring {p.name} as {p.describe()}"
        yield from self.write(p.comm_index, 1, cob | INVALID, 4, what=f"{what}: invalid first")
        yield from self.write(p.map_index, 0, 0, 1, what=f"{what}: mapping cleared")
        for k, (entry, role) in enumerate(zip(p.entries, p.roles, strict=True), 1):
            yield from self.write(
                p.map_index, k, entry, 4, what=f"mapping 0x{entry:08X} ({role.value}) into {p.name}"
            )
        yield from self.write(p.map_index, 0, len(p.entries), 1,
                              what=f"{what}: {len(p.entries)} entries")  # fmt: skip
        yield from self.write(p.comm_index, 2, p.transmission_type, 1,
                              what=f"{what}: transmission type")  # fmt: skip
        yield from self.write(p.comm_index, 1, cob, 4, what=f"{what}: valid again")

    def restore(self) -> Steps:
        """After a failed bring-up: the PDOs it changed put back as it found them, and the
        drive's watch on the master's heartbeat taken back (best effort: the drive may be
        what failed)."""
        for (receive, number), was in self._changed_pdos.items():
            comm = (0x1400 if receive else 0x1800) + number - 1
            steps = [(comm, 1, INVALID | (was.cob_id or 0), 4), (comm + 0x200, 0, 0, 1),
                     *((comm + 0x200, k, e, 4) for k, e in enumerate(was.entries, 1)),
                     (comm + 0x200, 0, len(was.entries), 1)]  # fmt: skip
            if was.trans is not None:
                steps.append((comm, 2, was.trans, 1))
            if was.cob_id is not None:
                steps.append((comm, 1, was.cob_id, 4))
            for index, sub, value, size in steps:
                try:
                    yield from self.write(index, sub, value, size)
                except StartupError:
                    break  # the next PDO may still go back
        self._changed_pdos.clear()
        if self.consumer_written:
            yield from self.release()

    def release(self) -> Steps:
        """0x1016:01 = 0: the drive stops watching the master's heartbeat (once)."""
        if not self.consumer_written:
            return
        self.consumer_written = False
        yield from self.write(0x1016, 1, 0, 4, what="releasing the heartbeat consumer")

    # -- parameters ------------------------------------------------------------------------------

    def _set_mode(self) -> Steps:
        """0x6060, then (bounded) until 0x6061 shows it: a drive that keeps its old mode
        would take the setpoints as something else."""
        what = f"modes of operation = {self.mode} ({MODE_NAMES[self.mode]})"
        yield from self._set(Param(0x6060, 0, self.mode, 1, what, signed=True))
        deadline = self.now_ns() + MODE_CONFIRM_NS
        while True:
            shown = yield from self.read(0x6061, 0, signed=True, what="the mode display")
            if shown == self.mode:
                return
            if self.now_ns() > deadline:
                raise StartupError(FaultKind.STARTUP, f"node {self.node} shows mode {shown} "
                                   f"(0x6061) after 0x6060 = {self.mode} "
                                   f"({MODE_NAMES[self.mode]}): the drive did not take the "
                                   "mode")  # fmt: skip

    def _set(self, p: Param) -> Steps:
        present, current = yield from self._current(p)
        if not present:
            if p.required:
                raise StartupError(FaultKind.STARTUP, f"node {self.node} has no "
                                   f"0x{p.index:04X}:{p.sub:02X} ({p.what})")  # fmt: skip
            self.notes.append(absent_note(self.node, p))
            return
        if current == p.value:
            return
        yield from self.write(p.index, p.sub, p.value, p.size, what=p.what)
        if (p.index, p.sub) == (0x1016, 1):
            self.consumer_written = True


WRITE_ONLY = 0x0601_0001  # the read of a write-only object: it is there, just not readable


def absent_note(node: int, p: Param) -> str:
    """What it means that the drive lacks an optional object bring-up would set."""
    if p.index == 0x1016:
        return (f"node {node} has no heartbeat consumer (0x1016): it will not notice that the "
                "controller is gone; what stops it then is its own SYNC or RPDO time-out, if "
                "it has one")  # fmt: skip
    if p.index == 0x607D:
        return f"node {node} has no software position limits (0x607D): only ours hold"
    return f"node {node} has no 0x{p.index:04X}:{p.sub:02X} ({p.what}): not set"


def factor_text(factors: dict[str, int | None]) -> str:
    return ", ".join(f"{k} {v}" for k, v in factors.items() if v is not None)


def _matches(was: _PdoWas, p: Pdo, node: int) -> bool:
    if was.cob_id is None or was.cob_id & INVALID:
        return False
    return ((was.cob_id & ~RTR_NOT_ALLOWED) == p.cob_id(node) and was.trans == p.transmission_type
            and was.entries == list(p.entries))  # fmt: skip


def _pdo_text(was: _PdoWas) -> str:
    cob = "none" if was.cob_id is None else f"0x{was.cob_id:08X}"
    return f"COB-ID {cob}, transmission type {was.trans}, entries " + (
        ", ".join(f"0x{e:08X}" for e in was.entries) or "none")  # fmt: skip


def parameters(cfg: AxisConfig, loop: LoopConfig, bus: BusConfig, scaling: Scaling,
               mode: int = CSP) -> list[Param]:  # fmt: skip
    """What bring-up sets besides the PDOs and the mode, in order."""
    value, index = interpolation_period(loop.period_ms)
    lo, hi = soft_limit_counts(cfg, scaling)
    fe_window = max(1, round(cfg.following_error * cfg.counts_per_unit * 2))
    consumer_ms = HEARTBEAT_CONSUMER_FACTOR * bus.master_heartbeat_ms
    period = f"the interpolation period {loop.period_ms:g} ms"
    watch = f"watching the master's heartbeat (node {bus.master_node_id}, {consumer_ms} ms)"
    params = [
        Param(0x60C2, 2, index, 1, f"{period} (0x60C2 index)", required=False, signed=True),
        Param(0x60C2, 1, value, 1, f"{period} (0x60C2 value)", required=False),
        Param(0x1006, 0, round(loop.period_ms * 1000), 4,
              f"the communication cycle period {loop.period_ms:g} ms", required=False),
        Param(0x1017, 0, cfg.heartbeat_ms, 2, f"the drive's heartbeat every {cfg.heartbeat_ms} ms"),
        Param(0x1016, 1, bus.master_node_id << 16 | consumer_ms, 4, watch, required=False),
        Param(0x6065, 0, fe_window, 4,
              f"the following error window {fe_window} counts (twice ours, a backstop)",
              required=False),
        Param(0x607D, 1, lo, 4, f"the software position limit min {lo} counts",
              required=False, signed=True),
        Param(0x607D, 2, hi, 4, f"the software position limit max {hi} counts",
              required=False, signed=True),
        *(Param(i, s, v, n, f"axis.cia402.sdo_writes 0x{i:04X}:{s:02X} = {v}")
          for i, s, n, v in settings_of(cfg).sdo_writes),
    ]  # fmt: skip
    if not settings_of(cfg).heartbeat_consumer:  # axis.cia402.heartbeat_consumer = false
        params = [p for p in params if p.index != 0x1016]
    return params


def soft_limit_counts(cfg: AxisConfig, scaling: Scaling) -> tuple[int, int]:
    """The soft limits as the drive's software position limits (0x607D:01, :02), in counts."""
    lo, hi = sorted(scaling.position_counts(x) for x in cfg.soft_limits)
    return lo, hi


def writes_of(cfg: AxisConfig, loop: LoopConfig, bus: BusConfig,
              mode: int = CSP) -> list[Param]:  # fmt: skip
    """Every object bring-up may set on the axis's drive besides the PDOs (``motion check``
    holds them against ``[axis.cia402] eds``)."""
    scaling = Scaling(cfg.counts_per_unit, cfg.invert, cfg.offset)
    return [Param(0x6060, 0, mode, 1, f"modes of operation = {mode}", signed=True),
            *parameters(cfg, loop, bus, scaling, mode)]  # fmt: skip


def _named(error: str, what: str) -> str:
    return f"{error} ({what})" if what else error


def _kind(t: Transfer) -> FaultKind:
    return FaultKind.STARTUP_NO_REPLY if t.timed_out else FaultKind.STARTUP


__all__ = ["DictionaryError", "DriveStartup", "Param", "choose_mode", "dictionary_of",
           "parameters", "soft_limit_counts", "writes_of"]  # fmt: skip
