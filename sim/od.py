"""The virtual drive's object dictionary: the objects of a CiA 402 servo (CiA 301 mandatory ones,
sub-index 0 on every record and array, four RPDOs and four TPDOs with their communication and
mapping objects), the CiA 301 rules for changing a PDO, and the PDOs compiled from it.

A fresh drive has the CiA 402 predefined mapping (RPDO1 = controlword, TPDO1 = statusword,
...): a master must map the PDOs it wants. ``premapped`` gives the DBC's mapping instead.
Sizes are in bytes; ``value`` is an int (a VISIBLE_STRING keeps its bytes in ``text``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from controller.drive.pdo import INVALID, pdo_layouts
from sim.homing import SUPPORTED as HOMING_METHODS

VENDOR_ID = 0x0000_05A1  # the identity the virtual drive reports (0x1018)
PRODUCT_CODE = 0x0000_0402
REVISION = 0x0001_0000
DEVICE_NAME = b"virtual CiA 402 drive"
DEVICE_TYPE = 0x0002_0192  # CiA 402, servo drive
# 0x6502: cyclic synchronous position (bit 7), interpolated position (bit 6), homing (bit 5)
MODE_BITS = {"csp": 0x80, "ip": 0x40}
HOMING_BIT = 0x20

# Abort codes of the PDO rules (CiA 301).
NOT_MAPPABLE = 0x0604_0041
MAPPING_TOO_LONG = 0x0604_0042
DEVICE_STATE = 0x0800_0022
READ_ONLY = 0x0601_0002
NO_OBJECT = 0x0602_0000
INVALID_VALUE = 0x0609_0030


@dataclass
class Entry:
    """One object dictionary entry."""

    value: int
    size: int
    access: str = "rw"  # "ro", "rw", "const"
    signed: bool = False
    lo: int | None = None
    hi: int | None = None
    mappable: bool = False
    text: bytes | None = None  # a VISIBLE_STRING's contents (value unused)

    @property
    def writable(self) -> bool:
        return self.access == "rw"


def _u8(v: int, **kw) -> Entry:
    return Entry(v, 1, **kw)


def _u16(v: int, **kw) -> Entry:
    return Entry(v, 2, **kw)


def _u32(v: int, **kw) -> Entry:
    return Entry(v, 4, **kw)


def _i8(v: int, **kw) -> Entry:
    return Entry(v, 1, signed=True, **kw)


def _i32(v: int, **kw) -> Entry:
    return Entry(v, 4, signed=True, **kw)


# CiA 402 predefined PDO mapping (RPDO n / TPDO n: COB-ID base, mapped objects).
PREDEFINED_RPDOS = (
    (0x200, (0x6040_0010,)),
    (0x300, (0x6040_0010, 0x6060_0008)),
    (0x400, (0x6040_0010, 0x607A_0020)),
    (0x500, (0x6040_0010, 0x60FF_0020)),
)
PREDEFINED_TPDOS = (
    (0x180, (0x6041_0010,)),
    (0x280, (0x6041_0010, 0x6061_0008)),
    (0x380, (0x6041_0010, 0x6064_0020)),
    (0x480, (0x6041_0010, 0x606C_0020)),
)


def supported_modes(modes: tuple[str, ...] = ("csp", "ip")) -> int:
    """0x6502 for a drive offering ``modes`` (and homing)."""
    bits = HOMING_BIT
    for m in modes:
        bits |= MODE_BITS[m]
    return bits


def dictionary(node: int, premapped: bool = False,
               modes: tuple[str, ...] = ("csp", "ip")) -> dict[tuple[int, int], Entry]:  # fmt: skip
    od: dict[tuple[int, int], Entry] = {
        (0x1000, 0): _u32(DEVICE_TYPE, access="const"),
        (0x1001, 0): _u8(0, access="ro", mappable=True),  # error register
        (0x1005, 0): _u32(0x80),  # COB-ID SYNC (it consumes SYNC: bit 30 clear)
        (0x1006, 0): _u32(0),  # communication cycle period, us
        (0x1008, 0): Entry(0, len(DEVICE_NAME), access="const", text=DEVICE_NAME),
        (0x1016, 0): _u8(1, access="ro"),  # consumer heartbeat: one producer watched
        (0x1016, 1): _u32(0),  # node << 16 | time ms (0: off)
        (0x1017, 0): _u16(0),  # producer heartbeat time, ms
        (0x1018, 0): _u8(4, access="ro"),
        (0x1018, 1): _u32(VENDOR_ID, access="ro"),
        (0x1018, 2): _u32(PRODUCT_CODE, access="ro"),
        (0x1018, 3): _u32(REVISION, access="ro"),
        (0x1018, 4): _u32(0x5EED_0000 + node, access="ro"),  # serial number
        (0x1019, 0): _u8(0, hi=240),  # SYNC counter overflow value (0: no counter)
        (0x6040, 0): _u16(0, mappable=True),  # controlword
        (0x6041, 0): _u16(0, access="ro", mappable=True),  # statusword
        (0x6060, 0): _i8(0, lo=-128, hi=127, mappable=True),  # modes of operation
        (0x6061, 0): _i8(0, access="ro", mappable=True),  # modes of operation display
        (0x6064, 0): _i32(0, access="ro", mappable=True),  # position actual value
        (0x6065, 0): _u32(10_000),  # following error window, counts
        (0x6066, 0): _u16(10),  # following error time out, ms
        (0x606C, 0): _i32(0, access="ro", mappable=True),  # velocity actual value
        (0x607A, 0): _i32(0, mappable=True),  # target position
        (0x607D, 0): _u8(2, access="ro"),
        (0x607D, 1): _i32(-(2**31)),  # min software position limit
        (0x607D, 2): _i32(2**31 - 1),  # max software position limit
        (0x60B1, 0): _i32(0, mappable=True),  # velocity offset
        (0x60C1, 0): _u8(1, access="ro"),
        (0x60C1, 1): _i32(0, mappable=True),  # interpolation data record: the IP target
        (0x60C2, 0): _u8(2, access="ro"),
        (0x60C2, 1): _u8(2),  # interpolation time period value
        (0x60C2, 2): _i8(-3, lo=-6, hi=0),  # interpolation time index
        (0x60F4, 0): _i32(0, access="ro", mappable=True),  # following error actual value
        (0x60FF, 0): _i32(0, mappable=True),  # target velocity
        (0x6502, 0): _u32(supported_modes(modes), access="ro"),  # supported drive modes
        (0x607C, 0): _i32(0),  # home offset, counts
        (0x6098, 0): _i8(0, lo=-128, hi=127),  # homing method
        (0x6099, 0): _u8(2, access="ro"),
        (0x6099, 1): _u32(10_000),  # homing speed searching for the switch, counts/s
        (0x6099, 2): _u32(1_000),  # homing speed searching for zero (edge, index), counts/s
        (0x609A, 0): _u32(100_000),  # homing acceleration, counts/s^2
        (0x60E3, 0): _u8(len(HOMING_METHODS), access="ro"),  # supported homing methods
        **{(0x60E3, k + 1): _i8(m, access="ro") for k, m in enumerate(HOMING_METHODS)},
    }
    for k, (base, entries) in enumerate(PREDEFINED_RPDOS):
        _pdo(od, 0x1400 + k, 0x1600 + k, base + node, 0xFF, entries, tpdo=False)
    for k, (base, entries) in enumerate(PREDEFINED_TPDOS):
        _pdo(od, 0x1800 + k, 0x1A00 + k, base + node, 0xFF, entries, tpdo=True)
    if premapped:  # as the master maps them from the DBC, the others switched off
        for k in (2, 3):
            for comm in (0x1400 + k, 0x1800 + k):
                od[(comm, 1)].value |= INVALID
        for layout in pdo_layouts().values():
            for index, sub, value, _size in layout.writes(node):
                od[(index, sub)].value = value
    return od


def _pdo(od: dict, comm: int, mapping: int, cob_id: int, trans: int, entries: tuple[int, ...],
         tpdo: bool) -> None:  # fmt: skip
    od[(comm, 0)] = _u8(5 if tpdo else 2, access="ro")
    od[(comm, 1)] = _u32(cob_id)
    od[(comm, 2)] = _u8(trans)
    if tpdo:
        od[(comm, 3)] = _u16(0)  # inhibit time, 100 us
        od[(comm, 5)] = _u16(0)  # event timer, ms
    od[(mapping, 0)] = _u8(len(entries), hi=8)
    for i in range(8):
        od[(mapping, i + 1)] = _u32(entries[i] if i < len(entries) else 0)


def is_pdo_object(index: int) -> bool:
    return 0x1400 <= index <= 0x1BFF


def pdo_write_refusal(od: dict, index: int, sub: int, value: int, operational: bool) -> int | None:
    """The abort code CiA 301 gives for this write to a PDO object, or None if it may go."""
    if operational:
        return DEVICE_STATE  # this drive changes its PDOs in PRE-OPERATIONAL only
    comm = index & ~0x200  # the mapping's communication object
    is_map = index & 0x200
    valid = not od[(comm, 1)].value & INVALID
    if not is_map:
        if sub == 1 and valid and not value & INVALID and value != od[(comm, 1)].value:
            return INVALID_VALUE  # a valid PDO's COB-ID changes only through invalid
        return None
    if valid:
        return DEVICE_STATE  # the mapping of an existing PDO is fixed
    if sub == 0:
        bits = 0
        for i in range(1, value + 1):
            bits += od[(index, i)].value & 0xFF
        return MAPPING_TOO_LONG if bits > 64 else None
    if od[(index, 0)].value != 0:
        return DEVICE_STATE  # entries change only while the count is 0
    if value == 0:
        return None
    target = od.get((value >> 16, (value >> 8) & 0xFF))
    if target is None:
        return NO_OBJECT
    if not target.mappable or target.size * 8 != value & 0xFF:
        return NOT_MAPPABLE
    return None


_CODES = {(1, False): "B", (1, True): "b", (2, False): "H", (2, True): "h",
          (4, False): "I", (4, True): "i"}  # fmt: skip


@dataclass
class Pdo:
    """One valid PDO, compiled: its frame id, layout and the entries it carries."""

    cob_id: int
    transmission_type: int
    layout: struct.Struct
    entries: list[Entry]
    keys: list[tuple[int, int]]
    event_ms: int = 0
    last_data: bytes | None = field(default=None, repr=False)
    syncs: int = 0
    sent_ns: int = 0

    @property
    def synchronous(self) -> bool:
        return self.transmission_type <= 240


def compile_pdos(od: dict, tpdo: bool) -> list[Pdo]:
    """The valid PDOs of one direction, as the dictionary maps them now."""
    out = []
    for k in range(4):
        comm, mapping = (0x1800 if tpdo else 0x1400) + k, (0x1A00 if tpdo else 0x1600) + k
        cob = od[(comm, 1)].value
        if cob & INVALID:
            continue
        keys = []
        for i in range(1, od[(mapping, 0)].value + 1):
            e = od[(mapping, i)].value
            keys.append((e >> 16, (e >> 8) & 0xFF))
        entries = [od[key] for key in keys]
        layout = struct.Struct("<" + "".join(_CODES[(e.size, e.signed)] for e in entries))
        event = od[(comm, 5)].value if tpdo else 0
        out.append(Pdo(cob & 0x7FF, od[(comm, 2)].value, layout, entries, keys, event))
    return out
