"""A CiA 402 drive as its vendor's EDS or DCF describes it, for tests against files nobody here
wrote: the ``canopen`` library's ``LocalNode`` (its SDO server, NMT slave and heartbeat
producer) loaded from the file, and the drive's own part written here from CiA 301 and
CiA 402, independent of the controller under test (it shares no code with it):

- the file's objects, data types, access, limits and default PDO mappings, as loaded;
- CiA 301 PDO rules with the abort codes CANopenNode gives: a PDO is remapped only while it
  is invalid (COB-ID bit 31) and its entry count is 0 (0x06010000); a mapped object must
  exist (0x06020000, 0x06090011) and be mappable (0x06040041); a mapping longer than 8 bytes
  or with more entries than the array holds is refused (0x06040042); a valid PDO's COB-ID
  cannot change, nor be enabled without a mapping (0x06090030); transmission types 241..251
  are refused (0x06090030);
- 0x6060 checked against 0x6502 (8 cyclic synchronous position, 7 interpolated position) and
  shown in 0x6061; the power state machine from the controlword (by SDO or PDO); synchronous
  RPDOs take effect at the next SYNC, synchronous TPDOs go out on SYNC (every n-th);
- the heartbeat consumer (0x1016) where the file has one: the master's heartbeat lost while
  powered is EMCY 0x8130 and FAULT;
- an ideal position loop: at each SYNC the position is the latched target (0x607A in CSP;
  0x60C1:01 in IP while controlword bit 4 is set, shown by statusword bit 12).

Values a device has but the files leave without a default are supplied: the device type
(0x00020192, a servo drive), the identity, the live objects (statusword, position, velocity,
following error, mode display), and 0 for any other integer object.

Quirks, to test the controller against drives that misbehave: ``ignore_mode`` (accepts 0x6060
and keeps its mode), ``frozen`` (the position never follows, and its own following error
0x60F4 says nothing: a frozen encoder), ``abort_on`` ((index, sub) -> abort code for writes).
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.sdo import SdoAbortedError

DATA = Path(__file__).resolve().parent / "data"
VENDOR_FILES = {"elmo": DATA / "elmo_gold.dcf", "schunk": DATA / "schunk.dcf",
                "technosoft": DATA / "technosoft_isd860.dcf"}  # fmt: skip

# CiA 402 power states (the statusword each shows) and the transitions a controlword causes.
SOD, RTSO, SO, OE, QS, FAULT = "SOD", "RTSO", "SO", "OE", "QS", "FAULT"
STATUS = {SOD: 0x0240, RTSO: 0x0221, SO: 0x0223, OE: 0x0227, QS: 0x0207, FAULT: 0x0208}
POWERED = (OE, QS)


def _command(word: int) -> str | None:
    """The command a controlword gives (CiA 402 table 49; bit 7 handled apart)."""
    if not word & 0x02:
        return "disable_voltage"
    if not word & 0x04:
        return "quick_stop"
    low = word & 0x0F
    if low in (0x06, 0x0E):
        return "shutdown"
    if low == 0x07:
        return "switch_on"  # also 'disable operation' from OE
    if low == 0x0F:
        return "enable_operation"
    return None


TRANSITIONS = {
    (SOD, "shutdown"): RTSO, (RTSO, "switch_on"): SO, (RTSO, "enable_operation"): SO,
    (SO, "enable_operation"): OE, (OE, "switch_on"): SO, (SO, "shutdown"): RTSO,
    (RTSO, "disable_voltage"): SOD, (RTSO, "quick_stop"): SOD, (OE, "shutdown"): RTSO,
    (OE, "disable_voltage"): SOD, (SO, "disable_voltage"): SOD, (SO, "quick_stop"): SOD,
    (OE, "quick_stop"): QS, (QS, "disable_voltage"): SOD, (QS, "enable_operation"): OE,
}  # fmt: skip

CSP, IP = 8, 7
PDO_INVALID = 0x8000_0000
UNSUPPORTED_ACCESS, NO_OBJECT, NO_SUB = 0x06010000, 0x06020000, 0x06090011
NOT_MAPPABLE, MAP_LENGTH, INVALID_VALUE = 0x06040041, 0x06040042, 0x06090030
DEVICE_STATE = 0x08000022
DEVICE_TYPE_SERVO = 0x0002_0192


class _Pdo:
    """One PDO as configured in the dictionary when the node started."""

    def __init__(self, cob_id: int, trans_type: int, entries: list[tuple[int, int, int]]):
        self.cob_id = cob_id
        self.trans_type = trans_type
        self.entries = entries  # (index, subindex, bits)
        self.syncs = 0


class ForeignDrive:
    """The drive of ``path`` as node ``node_id`` on ``network`` (see the module docstring)."""

    def __init__(self, network: canopen.Network, node_id: int, path: Path, position: int = 0,
                 *, ignore_mode: bool = False, frozen: bool = False,
                 abort_on: dict[tuple[int, int], int] | None = None) -> None:  # fmt: skip
        self.network = network
        self.node = canopen.LocalNode(node_id, str(path))
        self.od = self.node.object_dictionary
        self.id = node_id
        self.ignore_mode, self.frozen = ignore_mode, frozen
        self.abort_on = dict(abort_on or {})
        self.state = SOD
        self.mode = 0
        self.controlword = 0
        self.position = self.target = position
        self.fault_code: int | None = None
        self.controlwords: list[int] = []  # every controlword received, in order
        self.writes: list[tuple[int, int, int]] = []  # every SDO download taken
        self.emcy: list[int] = []
        self._lock = threading.RLock()
        self._rpdos: dict[int, _Pdo] = {}
        self._tpdos: list[_Pdo] = []
        self._pending: list[tuple[_Pdo, bytes]] = []
        self._started = False  # the PDOs of the last NMT start are in place
        self._master_heard: float | None = None
        self._master_watched: int | None = None
        self._stop = threading.Event()
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        network.add_node(self.node)
        self._sync_id = self._u32(0x1005, 0, 0x80) & 0x7FF if 0x1005 in self.od else 0x80
        network.subscribe(self._sync_id, self._on_sync)
        network.subscribe(0, self._on_nmt)
        self.node.nmt.state = "PRE-OPERATIONAL"
        network.send_message(0x700 + node_id, [0])  # boot-up
        self._watch = threading.Thread(target=self._watchdog, daemon=True)
        self._watch.start()

    def close(self) -> None:
        self._stop.set()
        self._watch.join()
        self.node.nmt.stop_heartbeat()
        self._unsubscribe()

    # -- the dictionary ----------------------------------------------------------------------

    def _obj(self, index: int, sub: int) -> ODVariable | None:
        if index not in self.od:
            return None
        top = self.od[index]
        if isinstance(top, ODVariable):
            return top if sub == 0 else None
        return top.get(sub)

    def _value(self, index: int, sub: int) -> int | None:
        """The current value of an integer object, or None if it has none."""
        try:
            data = self.node.get_data(index, sub)
        except SdoAbortedError:
            return None
        obj = self._obj(index, sub)
        assert obj is not None
        return int(obj.decode_raw(data))

    def _u32(self, index: int, sub: int, default: int = 0) -> int:
        value = self._value(index, sub)
        return default if value is None else value

    def _on_read(self, index: int, subindex: int, od: ODVariable) -> int | None:
        with self._lock:
            live = {
                (0x6041, 0): self.statusword(),
                (0x6061, 0): self.mode,
                (0x6064, 0): self.position,
                (0x606C, 0): 0,
                # (frozen: its encoder froze, so it sees no error of its own)
                (0x60F4, 0): self.target - self.position
                if self.state == OE and not self.frozen
                else 0,
                (0x6040, 0): self.controlword,
            }.get((index, subindex))
        if live is not None:
            return live
        missing = (od.default is None and od.value is None
                   and subindex not in self.node.data_store.get(index, {}))  # fmt: skip
        if missing and index == 0x1000:
            return DEVICE_TYPE_SERVO
        if missing and index == 0x1018:
            return {1: 0x5EED, 2: 0x1, 3: 0x1, 4: 0x1000 + self.id}.get(subindex, 0)
        if missing and od.data_type in canopen.objectdictionary.INTEGER_TYPES:
            return 0  # a device holds some value in every object it has
        return None

    # -- SDO writes ---------------------------------------------------------------------------

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        with self._lock:
            value = int(od.decode_raw(data))
            code = self.abort_on.get((index, subindex))
            if code is not None:
                raise SdoAbortedError(code)
            if 0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF:
                self._check_comm(index, subindex, value)
            elif 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
                self._check_mapping(index, subindex, value)
            elif (index, subindex) == (0x6060, 0):
                self._set_mode(value)
            elif (index, subindex) == (0x6040, 0):
                self._on_controlword(value)
            elif (index, subindex) == (0x1016, 1):
                self._master_watched = value if value & 0xFFFF else None
                self._master_heard = time.monotonic()
            self.writes.append((index, subindex, value))

    def _check_comm(self, index: int, sub: int, value: int) -> None:
        if sub == 1:
            current = self._u32(index, 1, PDO_INVALID)
            valid_now = not current & PDO_INVALID
            valid = not value & PDO_INVALID
            mapped = self._u32(index + 0x200, 0)  # the mapping object of this PDO
            if (value & 0x3FFF_F800 or (valid and valid_now and value & 0x7FF != current & 0x7FF)
                    or (valid and mapped == 0)):  # fmt: skip
                raise SdoAbortedError(INVALID_VALUE)
        elif sub == 2 and 241 <= value <= 251:
            raise SdoAbortedError(INVALID_VALUE)

    def _check_mapping(self, index: int, sub: int, value: int) -> None:
        comm = index - 0x200
        valid = not self._u32(comm, 1, PDO_INVALID) & PDO_INVALID
        count = self._u32(index, 0)
        if valid or (count != 0 and sub > 0):
            raise SdoAbortedError(UNSUPPORTED_ACCESS)
        entries_there = len([s for s in self.od[index].subindices if s > 0])
        if sub == 0:
            if value > entries_there:
                raise SdoAbortedError(MAP_LENGTH)
            bits = sum(self._u32(index, k) & 0xFF for k in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(MAP_LENGTH)
            if value and not bits:
                raise SdoAbortedError(INVALID_VALUE)
            return
        mapped = self._obj(value >> 16, (value >> 8) & 0xFF)
        if mapped is None:
            raise SdoAbortedError(NO_OBJECT if (value >> 16) not in self.od else NO_SUB)
        if not mapped.pdo_mappable or (value & 0xFF) != len(mapped):
            raise SdoAbortedError(NOT_MAPPABLE)

    def _set_mode(self, mode: int) -> None:
        supported = self._u32(0x6502, 0)
        if mode not in (CSP, IP) or not supported & (1 << (mode - 1)):
            raise SdoAbortedError(INVALID_VALUE)
        if self.state == OE and mode != self.mode:
            raise SdoAbortedError(DEVICE_STATE)
        if not self.ignore_mode:
            self.mode = mode

    # -- NMT, SYNC, PDOs -----------------------------------------------------------------------

    def _on_nmt(self, _can_id: int, data: bytes, _timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.id):
            return
        if data[0] == 0x01:  # start: the PDOs as configured now
            with self._lock:
                self._configure_pdos()
        elif data[0] in (0x02, 0x80):
            with self._lock:
                self._unsubscribe()
                if data[0] == 0x02 and self.state in POWERED:
                    self._fault(0x8130)

    def _configure_pdos(self) -> None:
        self._unsubscribe()
        self._rpdos, self._tpdos = {}, []
        for comm in range(0x1400, 0x1600):
            if comm not in self.od:
                continue
            pdo = self._pdo(comm)
            if pdo is not None:
                self._rpdos[pdo.cob_id] = pdo
                self.network.subscribe(pdo.cob_id, self._on_rpdo)
        for comm in range(0x1800, 0x1A00):
            if comm in self.od:
                pdo = self._pdo(comm)
                if pdo is not None:
                    self._tpdos.append(pdo)
        self._started = True

    def _pdo(self, comm: int) -> _Pdo | None:
        cob = self._u32(comm, 1, PDO_INVALID)
        if cob & PDO_INVALID:
            return None
        count = self._u32(comm + 0x200, 0)
        entries = []
        for k in range(1, count + 1):
            e = self._u32(comm + 0x200, k)
            entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        return _Pdo(cob & 0x7FF, self._u32(comm, 2, 255), entries)

    def _unsubscribe(self) -> None:
        for cob in self._rpdos:
            self.network.unsubscribe(cob, self._on_rpdo)
        self._rpdos = {}
        self._started = False

    def _on_rpdo(self, can_id: int, data: bytes, _timestamp: float) -> None:
        with self._lock:
            pdo = self._rpdos.get(can_id)
            if pdo is None or self.node.nmt.state != "OPERATIONAL":
                return
            if len(data) != sum(bits for _, _, bits in pdo.entries) // 8:
                self.emcy.append(0x8210)  # PDO not processed: length error
                return
            if pdo.trans_type <= 240:
                self._pending.append((pdo, bytes(data)))
            else:
                self._apply(pdo, bytes(data))

    def _apply(self, pdo: _Pdo, data: bytes) -> None:
        offset = 0
        for index, sub, bits in pdo.entries:
            raw = data[offset : offset + bits // 8]
            offset += bits // 8
            obj = self._obj(index, sub)
            assert obj is not None
            value = int(obj.decode_raw(raw))
            if (index, sub) == (0x6040, 0):
                self._on_controlword(value)
            else:
                self.node.data_store.setdefault(index, {})[sub] = raw
                if (index, sub) in ((0x607A, 0), (0x60C1, 1)):
                    self._latched = (index, sub, value)

    def _on_sync(self, _can_id: int, _data: bytes, _timestamp: float) -> None:
        with self._lock:
            if self.node.nmt.state != "OPERATIONAL" or not self._started:
                return
            for pdo, data in self._pending:
                self._apply(pdo, data)
            self._pending.clear()
            self._step()
            frames = []
            for pdo in self._tpdos:
                if pdo.trans_type == 0 or pdo.trans_type > 240:
                    continue
                pdo.syncs += 1
                if pdo.syncs >= pdo.trans_type:
                    pdo.syncs = 0
                    frames.append((pdo.cob_id, self._pack(pdo)))
        for cob, data in frames:
            self.network.send_message(cob, data)

    def _pack(self, pdo: _Pdo) -> bytes:
        out = b""
        for index, sub, bits in pdo.entries:
            out += self.node.get_data(index, sub)[: bits // 8]
        return out

    # -- the drive -------------------------------------------------------------------------------

    def statusword(self) -> int:
        word = STATUS[self.state]
        if self.state == OE and self.mode == IP and self.controlword & 0x10:
            word |= 0x1000  # interpolation active
        return word

    def _on_controlword(self, word: int) -> None:
        rising_reset = word & 0x80 and not self.controlword & 0x80
        self.controlword = word
        self.controlwords.append(word)
        if self.state == FAULT:
            if rising_reset:
                self.state, self.fault_code = SOD, None
            return
        new = TRANSITIONS.get((self.state, _command(word) or ""))
        if new is not None:
            if new == OE and self.state != QS:
                self.target = self.position  # enabling takes over the position
                self._latched = None
            self.state = new

    _latched: tuple[int, int, int] | None = None

    def _step(self) -> None:
        """One SYNC of an ideal position loop: the motor is where the latched target says."""
        if self.state != OE or self._latched is None:
            return
        index, _sub, value = self._latched
        if (index == 0x607A and self.mode == CSP) or (
            index == 0x60C1 and self.mode == IP and self.controlword & 0x10
        ):
            self.target = value
            if not self.frozen:
                self.position = value

    def _fault(self, code: int) -> None:
        self.state, self.fault_code = FAULT, code
        self.emcy.append(code)
        if self.node.nmt.state != "STOPPED":
            self.network.send_message(0x80 + self.id, struct.pack("<HB5x", code, 0x11))

    def _watchdog(self) -> None:
        """The heartbeat consumer: the master's heartbeat must come within its time."""
        self.network.subscribe(0x700 + 127, self._on_master_heartbeat)
        while not self._stop.wait(0.01):
            with self._lock:
                watched, heard = self._master_watched, self._master_heard
                if watched is None or heard is None or self.state not in POWERED:
                    continue
                if time.monotonic() - heard > (watched & 0xFFFF) / 1e3:
                    self._fault(0x8130)

    def _on_master_heartbeat(self, _can_id: int, _data: bytes, _timestamp: float) -> None:
        self._master_heard = time.monotonic()


def objects(path: Path) -> set[tuple[int, int]]:
    """Every (index, subindex) the file defines."""
    od = canopen.import_od(str(path), node_id=1)
    out = set()
    for index in od:
        top = od[index]
        if isinstance(top, ODRecord | ODArray):
            out |= {(index, s) for s in top.subindices}
        else:
            out.add((index, 0))
    return out
