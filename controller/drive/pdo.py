"""The PDO configuration the DBC describes, as CiA 301 objects: what the master writes to a
drive's PDO communication and mapping objects, and what it reads back to compare.

The DBC stays the one source: each PDO signal carries its object (``CANopenObject``
attribute, "0xIIII:SS") and each PDO message its transmission type
(``CANopenTransmissionType``). RPDOs are the drive's receive PDOs (the master sends them).

>>> layout = pdo_layouts()["TPDO1"]
>>> hex(layout.comm_index), hex(layout.map_index), [hex(e) for e in layout.entries]
('0x1800', '0x1a00', ['0x60410010', '0x60640020'])
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

from controller.drive.wire import database

PDO_NAMES = ("RPDO1", "RPDO2", "TPDO1", "TPDO2")
INVALID = 0x8000_0000  # COB-ID bit 31: the PDO does not exist (CiA 301)


@dataclass(frozen=True)
class PdoLayout:
    name: str
    receive: bool  # an RPDO: the drive receives it
    number: int  # 1-based
    base_cob_id: int  # node 1's
    transmission_type: int
    entries: tuple[int, ...]  # mapping entries: index << 16 | subindex << 8 | bits

    @property
    def comm_index(self) -> int:
        return comm_index(self.receive, self.number)

    @property
    def map_index(self) -> int:
        return map_index(self.receive, self.number)

    def cob_id(self, node: int) -> int:
        return self.base_cob_id + node - 1

    def objects(self) -> list[tuple[int, int, int]]:
        """(index, subindex, bits) of each mapped object, in order."""
        return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in self.entries]

    def writes(
        self, node: int, transmission_type: int | None = None
    ) -> list[tuple[int, int, int, int]]:
        """The SDO writes (index, subindex, value, size) that set this PDO up on ``node``, in
        CiA 301's order: invalidate, clear the mapping, the entries, their count, the
        transmission type, valid again."""
        cob = self.cob_id(node)
        trans = self.transmission_type if transmission_type is None else transmission_type
        return [
            (self.comm_index, 1, cob | INVALID, 4),
            (self.map_index, 0, 0, 1),
            *((self.map_index, i + 1, e, 4) for i, e in enumerate(self.entries)),
            (self.map_index, 0, len(self.entries), 1),
            (self.comm_index, 2, trans, 1),
            (self.comm_index, 1, cob, 4),
        ]

    def expected(
        self, node: int, transmission_type: int | None = None
    ) -> dict[tuple[int, int], int]:
        """What reading the PDO's objects back must give: (index, subindex) -> value."""
        trans = self.transmission_type if transmission_type is None else transmission_type
        out = {(self.comm_index, 1): self.cob_id(node), (self.comm_index, 2): trans,
               (self.map_index, 0): len(self.entries)}  # fmt: skip
        out.update({(self.map_index, i + 1): e for i, e in enumerate(self.entries)})
        return out


def comm_index(receive: bool, number: int) -> int:
    """The communication parameter object of RPDO/TPDO ``number`` (CiA 301)."""
    return (0x1400 if receive else 0x1800) + number - 1


def map_index(receive: bool, number: int) -> int:
    """The mapping parameter object of RPDO/TPDO ``number`` (CiA 301)."""
    return (0x1600 if receive else 0x1A00) + number - 1


def parse_object(text: str) -> tuple[int, int]:
    """ "0x6041:00" -> (0x6041, 0)."""
    index, _, sub = text.partition(":")
    return int(index, 16), int(sub or "0", 16)


@cache
def pdo_layouts() -> dict[str, PdoLayout]:
    db = database()
    layouts = {}
    for name in PDO_NAMES:
        msg = db.get_message_by_name(name)
        assert msg.dbc is not None
        entries = []
        for sig in sorted(msg.signals, key=lambda s: s.start):
            assert sig.dbc is not None
            attr = sig.dbc.attributes.get("CANopenObject")
            if attr is None or not attr.value:
                raise ValueError(f"DBC: signal {name}.{sig.name} names no CANopenObject")
            index, sub = parse_object(str(attr.value))
            entries.append(index << 16 | sub << 8 | sig.length)
        trans = msg.dbc.attributes.get("CANopenTransmissionType")
        layouts[name] = PdoLayout(
            name,
            name.startswith("R"),
            int(name[-1]),
            msg.frame_id,
            255 if trans is None else int(trans.value),
            tuple(entries),
        )
    return layouts
