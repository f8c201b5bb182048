"""Which object travels in which PDO (a layout) for one CiA 402 drive, worked out from what it
can map, and the codec of its cyclic frames built from that.

The DBC (``dbc/cia402_csp.dbc``) is the default layout and the documented one: RPDO1 target
and velocity offset, RPDO2 the controlword (sent when it changes), TPDO1 statusword and
position actual, TPDO2 velocity actual and following error. A drive that lacks an optional
object (0x60B1, 0x606C, 0x60F4) or cannot map it goes without it; one whose PDOs cannot take
the DBC's layout (fewer PDOs, fewer entries per PDO) gets the objects packed into the PDOs it
has, within each one's entry count and 8 bytes, the required ones first. In interpolated
position mode the target is 0x60C1:01 instead of 0x607A.

>>> lay = default_layout(CSP)
>>> [(p.name, [r.value for r in p.roles]) for p in lay.pdos][:2]
[('RPDO1', ['target', 'velocity offset']), ('RPDO2', ['controlword'])]
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import Enum
from functools import cache

from controller.drive.pdo import comm_index, map_index, pdo_layouts

CSP, IP = 8, 7  # modes of operation (0x6060)
MAX_PDO_BITS = 64
PDO_NUMBERS = (1, 2, 3, 4)  # the predefined connection set's PDOs


class Role(Enum):
    """What an object in a cyclic frame is for."""

    TARGET = "target"
    VELOCITY_OFFSET = "velocity offset"
    CONTROLWORD = "controlword"
    STATUSWORD = "statusword"
    POSITION = "position actual"
    VELOCITY = "velocity actual"
    FOLLOWING_ERROR = "following error actual"

    @property
    def received(self) -> bool:
        """The drive receives it (an RPDO); else it sends it (a TPDO)."""
        return self in _RECEIVED

    @property
    def optional(self) -> bool:
        return self in _OPTIONAL


_RECEIVED = frozenset({Role.TARGET, Role.VELOCITY_OFFSET, Role.CONTROLWORD})
_OPTIONAL = frozenset({Role.VELOCITY_OFFSET, Role.VELOCITY, Role.FOLLOWING_ERROR})
# In the order they are packed: the required ones first.
ROLES = (Role.TARGET, Role.CONTROLWORD, Role.STATUSWORD, Role.POSITION, Role.VELOCITY_OFFSET,
         Role.VELOCITY, Role.FOLLOWING_ERROR)  # fmt: skip

# (index, subindex, bits, signed) of each role's object.
_OBJECTS = {
    Role.VELOCITY_OFFSET: (0x60B1, 0, 32, True),
    Role.CONTROLWORD: (0x6040, 0, 16, False),
    Role.STATUSWORD: (0x6041, 0, 16, False),
    Role.POSITION: (0x6064, 0, 32, True),
    Role.VELOCITY: (0x606C, 0, 32, True),
    Role.FOLLOWING_ERROR: (0x60F4, 0, 32, True),
}
_TARGETS = {CSP: (0x607A, 0, 32, True), IP: (0x60C1, 1, 32, True)}
_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I",
          (32, True): "i"}  # fmt: skip
SYNCHRONOUS = 1  # transmission type: every SYNC (setpoints are latched there)
ON_CHANGE = 255  # an RPDO with the controlword alone acts at once, and goes out on change


def role_object(role: Role, mode: int) -> tuple[int, int, int, bool]:
    """(index, subindex, bits, signed) of ``role``'s object in ``mode``."""
    return _TARGETS[mode] if role is Role.TARGET else _OBJECTS[role]


class LayoutError(Exception):
    """The drive's PDOs cannot carry what the cycle needs."""


@dataclass(frozen=True)
class Pdo:
    """One PDO of a layout: what it carries, in order."""

    receive: bool  # an RPDO: the drive receives it
    number: int  # 1-based
    roles: tuple[Role, ...]
    objects: tuple[tuple[int, int, int, bool], ...]  # (index, subindex, bits, signed) each
    transmission_type: int

    @property
    def name(self) -> str:
        return f"{'R' if self.receive else 'T'}PDO{self.number}"

    @property
    def comm_index(self) -> int:
        return comm_index(self.receive, self.number)

    @property
    def map_index(self) -> int:
        return map_index(self.receive, self.number)

    def cob_id(self, node: int) -> int:
        """Its COB-ID in CiA 301's predefined connection set (the DBC's for node 1)."""
        return (0x100 if self.receive else 0x80) + 0x100 * self.number + node

    @property
    def entries(self) -> tuple[int, ...]:
        """The mapping entries: index << 16 | subindex << 8 | bits."""
        return tuple(i << 16 | s << 8 | bits for i, s, bits, _ in self.objects)

    @property
    def length(self) -> int:
        return sum(bits for _, _, bits, _ in self.objects) // 8

    @property
    def layout(self) -> struct.Struct:
        return struct.Struct("<" + "".join(_CODES[(b, s)] for _, _, b, s in self.objects))

    def describe(self) -> str:
        carried = ", ".join(
            f"0x{i:04X}:{s:02X} {r.value}"
            for (i, s, _, _), r in zip(self.objects, self.roles, strict=True)
        )
        return (f"{self.name} ({self.length} bytes, transmission type "
                f"{self.transmission_type}): {carried}")  # fmt: skip


@dataclass(frozen=True)
class Layout:
    mode: int
    pdos: tuple[Pdo, ...]
    missing: tuple[tuple[Role, str], ...] = ()  # optional roles left out, and why

    def pdo_of(self, role: Role) -> Pdo | None:
        return next((p for p in self.pdos if role in p.roles), None)

    def has(self, role: Role) -> bool:
        return self.pdo_of(role) is not None

    @property
    def rpdos(self) -> tuple[Pdo, ...]:
        return tuple(p for p in self.pdos if p.receive)

    @property
    def tpdos(self) -> tuple[Pdo, ...]:
        return tuple(p for p in self.pdos if not p.receive)

    def describe(self) -> list[str]:
        lines = [p.describe() for p in self.pdos]
        lines += [f"without {role.value}: {why}" for role, why in self.missing]
        return lines


_SIGNAL_ROLES = {"TargetPosition": Role.TARGET, "VelocityOffset": Role.VELOCITY_OFFSET,
                 "Controlword": Role.CONTROLWORD, "Statusword": Role.STATUSWORD,
                 "PositionActual": Role.POSITION, "VelocityActual": Role.VELOCITY,
                 "FollowingErrorActual": Role.FOLLOWING_ERROR}  # fmt: skip


@cache
def _dbc_roles() -> tuple[tuple[bool, int, tuple[Role, ...], int], ...]:
    """The DBC's PDOs: (receive, number, roles, transmission type), each role from its signal's
    object (the DBC's ``CANopenObject``, checked against the role's)."""
    from controller.drive.wire import database

    out = []
    for name, pdo in pdo_layouts().items():
        msg = database().get_message_by_name(name)
        signals = sorted(msg.signals, key=lambda s: s.start)
        roles = tuple(_SIGNAL_ROLES[s.name] for s in signals)
        for role, (index, sub, bits) in zip(roles, pdo.objects(), strict=True):
            expected = role_object(role, CSP)
            if (index, sub, bits) != expected[:3]:
                raise ValueError(f"DBC: {name} maps 0x{index:04X}:{sub:02X} as {role.value}")
        out.append((pdo.receive, pdo.number, roles, pdo.transmission_type))
    return tuple(out)


def default_layout(mode: int, tpdo2_every: int = 1) -> Layout:
    """The DBC's layout, with the target object of ``mode``."""
    pdos = []
    for receive, number, roles, trans in _dbc_roles():
        if not receive and number == 2:
            trans = tpdo2_every
        pdos.append(Pdo(receive, number, roles, tuple(role_object(r, mode) for r in roles),
                        trans))  # fmt: skip
    return Layout(mode, tuple(pdos))


def plan_layout(mode: int, tpdo2_every: int, why_not: Callable[[Role], str | None],
                capacity: Callable[[bool, int], int | None]) -> Layout:  # fmt: skip
    """The layout for a drive: ``why_not(role)`` says why it cannot carry a role's object
    (absent, not mappable) or None; ``capacity(receive, number)`` is how many entries that
    PDO's mapping takes, None if the drive has no such PDO. The DBC's layout where it fits
    (less what the drive lacks), else the roles packed into the PDOs the drive has."""
    missing = []
    for role in ROLES:
        why = why_not(role)
        if why is None:
            continue
        if not role.optional:
            index, sub, _, _ = role_object(role, mode)
            raise LayoutError(f"the drive cannot carry 0x{index:04X}:{sub:02X} ({role.value}) "
                              f"in a PDO: {why}")  # fmt: skip
        missing.append((role, why))
    gone = {role for role, _ in missing}
    dbc = default_layout(mode, tpdo2_every)
    kept = []
    for p in dbc.pdos:
        roles = tuple(r for r in p.roles if r not in gone)
        if roles:
            kept.append(replace(p, roles=roles, objects=tuple(role_object(r, mode) for r in roles)))
    if all((capacity(p.receive, p.number) or 0) >= len(p.roles) for p in kept):
        return Layout(mode, tuple(kept), tuple(missing))
    pdos, unplaced = _pack(mode, tpdo2_every, [r for r in ROLES if r not in gone], capacity)
    missing += [(r, "no room left in the drive's PDOs") for r in unplaced]
    return Layout(mode, pdos, tuple(missing))


def _pack(
    mode: int, tpdo2_every: int, roles: list[Role], capacity: Callable[[bool, int], int | None]
) -> tuple[tuple[Pdo, ...], list[Role]]:
    """First fit of ``roles`` (required first) into the drive's PDOs, numbers in order; the
    controlword keeps a PDO of its own where one is left over (sent only on change). Returns
    the PDOs and the optional roles that found no room."""
    out: list[Pdo] = []
    unplaced: list[Role] = []
    for receive in (True, False):
        numbers = [n for n in PDO_NUMBERS if (capacity(receive, n) or 0) > 0]
        slots: dict[int, list[Role]] = {n: [] for n in numbers}
        for role in (r for r in roles if r.received == receive):
            bits = role_object(role, mode)[2]
            for n in numbers:
                used = sum(role_object(r, mode)[2] for r in slots[n])
                cap = capacity(receive, n) or 0
                if len(slots[n]) < cap and used + bits <= MAX_PDO_BITS:
                    slots[n].append(role)
                    break
            else:
                if not role.optional:
                    index, sub, _, _ = role_object(role, mode)
                    raise LayoutError(f"the drive's {'R' if receive else 'T'}PDOs cannot take "
                                      f"0x{index:04X}:{sub:02X} ({role.value}) beside the "
                                      "others (too few PDOs, entries or bytes)")  # fmt: skip
                unplaced.append(role)
        if receive:
            _controlword_apart(slots, capacity)
        for n, taken in slots.items():
            if not taken:
                continue
            if receive:
                trans = ON_CHANGE if taken == [Role.CONTROLWORD] else SYNCHRONOUS
            else:
                trans = SYNCHRONOUS if Role.POSITION in taken else tpdo2_every
            out.append(Pdo(receive, n, tuple(taken), tuple(role_object(r, mode) for r in taken),
                           trans))  # fmt: skip
    return tuple(out), unplaced


def _controlword_apart(slots: dict[int, list[Role]],
                       capacity: Callable[[bool, int], int | None]) -> None:  # fmt: skip
    """Give the controlword a PDO of its own if one is free (it then goes out on change)."""
    home = next((n for n, rs in slots.items() if Role.CONTROLWORD in rs and len(rs) > 1), None)
    free = next((n for n, rs in slots.items() if not rs and (capacity(True, n) or 0) > 0), None)
    if home is not None and free is not None:
        slots[home].remove(Role.CONTROLWORD)
        slots[free].append(Role.CONTROLWORD)


class CyclicCodec:
    """The cyclic frames of one node in a layout: setpoints out (every cycle), the controlword
    (with the setpoint where they share a PDO, else on its own when it changes), feedback in
    (by COB-ID, unpacked straight into the values of each frame's roles)."""

    def __init__(self, layout: Layout, node: int) -> None:
        from controller.drive.wire import Frame  # wire imports the config; this module not

        self.layout = layout
        self.node = node
        self._frame = Frame.standard
        # Each setpoint RPDO: (COB-ID, pack, which of (target, velocity, controlword) in order)
        self._setpoint: list[tuple[int, Callable[..., bytes], tuple[int, ...]]] = []
        self._control: tuple[int, Callable[..., bytes]] | None = None
        picks = {Role.TARGET: 0, Role.VELOCITY_OFFSET: 1, Role.CONTROLWORD: 2}
        for p in layout.rpdos:
            if p.roles == (Role.CONTROLWORD,):
                self._control = (p.cob_id(node), p.layout.pack)
            else:
                self._setpoint.append((p.cob_id(node), p.layout.pack,
                                       tuple(picks[r] for r in p.roles)))  # fmt: skip
        self.controlword_rides = self._control is None  # goes out with every setpoint

    def setpoint_frames(self, target: int, velocity: int, controlword: int) -> list:
        values = (target, velocity, controlword)
        return [self._frame(cob, pack(*(values[i] for i in picks)))
                for cob, pack, picks in self._setpoint]  # fmt: skip

    def control_frame(self, controlword: int, setpoint: tuple[int, int] | None) -> list:
        """The frames that carry ``controlword`` now (with ``setpoint``, where it rides)."""
        if self._control is not None:
            cob, pack = self._control
            return [self._frame(cob, pack(controlword))]
        if setpoint is None:
            return []
        return self.setpoint_frames(setpoint[0], setpoint[1], controlword)

    def feedback(self, apply: Callable[[tuple[Role, ...]], Callable[..., None]]) -> dict:
        """COB-ID -> (length, unpack, apply(*values, now_ns)) for each TPDO; ``apply(roles)``
        gives the function taking that frame's values."""
        return {p.cob_id(self.node): (p.length, p.layout.unpack, apply(p.roles))
                for p in self.layout.tpdos}  # fmt: skip
