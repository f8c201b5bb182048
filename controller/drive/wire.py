"""Frames on the wire, from the DBC (the single source of truth): encode and decode by name.

Node n uses node 1's frames with the COB-ID offset by n - 1; NMT and SYNC are broadcast.
Messages are looked up once. On the hot path, a message whose signals are all byte-aligned
little-endian integers of 8, 16 or 32 bits (every PDO) is packed by a ``struct.Struct``
compiled from the DBC's own layout at load time; the rest go through cantools.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

from controller.config import ConfigError

BROADCAST = ("NMT", "SYNC")
PER_NODE = ("EMCY", "TPDO1", "TPDO2", "RPDO1", "RPDO2", "SDO_Request", "SDO_Response", "Heartbeat")
# The frames of every cycle pass their signals by position, in this order: checked against the
# DBC's layout when their fast encoder or unpacker is made.
CYCLIC_SIGNALS = {
    "RPDO1": ("TargetPosition", "VelocityOffset"),
    "TPDO1": ("Statusword", "PositionActual"),
    "TPDO2": ("VelocityActual", "FollowingErrorActual"),
}


def dbc_path() -> Path:
    """The DBC shipped with the package (a link to ``dbc/cia402_csp.dbc`` in the source tree)."""
    return Path(str(resources.files("controller") / "data" / "cia402_csp.dbc"))


def load_dbc(path: Path) -> Database:
    """A DBC the package ships (strictly checked); ConfigError if it is missing or broken."""
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError:
        raise ConfigError(f"the wire format {path} is missing: the installation is "
                          "incomplete (reinstall the package)") from None  # fmt: skip
    except Exception as err:  # whatever cantools says of a broken file
        raise ConfigError(f"the wire format {path} cannot be read: {err}") from None
    assert isinstance(db, Database)
    return db


@cache
def database() -> Database:
    return load_dbc(dbc_path())


def frame_length(name: str) -> int:
    """The data length of frame ``name`` in the DBC."""
    return int(database().get_message_by_name(name).length)


class MalformedFrame(ValueError):
    """A frame with a known id but the wrong length or content."""


_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                 (32, False): "I", (32, True): "i"}  # fmt: skip


def compile_layout(message: Message) -> struct.Struct | None:
    """A struct for ``message`` if its signals tile its bytes as plain integers, else None."""
    codes, offset = [], 0
    for sig in sorted(message.signals, key=lambda s: s.start):
        code = _STRUCT_CODES.get((sig.length, sig.is_signed))
        if (code is None or sig.byte_order != "little_endian" or sig.start != offset
                or sig.scale != 1 or sig.offset != 0):  # fmt: skip
            return None
        codes.append(code)
        offset += sig.length
    if offset != 8 * message.length:
        return None
    return struct.Struct("<" + "".join(codes))


class Frame(can.Message):
    """A can.Message that is built and copied fast. python-can's virtual bus deep-copies every
    frame for every receiver, and the generic deepcopy was most of a send's cost (12.6 us a
    frame here; 2.7 us this way). Every backend takes it as the can.Message it is."""

    __slots__ = ()

    @classmethod
    def standard(cls, arbitration_id: int, data: bytes) -> Frame:
        """A data frame with an 11-bit id, as can.Message(arbitration_id=..., data=...,
        is_extended_id=False) builds it, without the keyword handling (hot path)."""
        frame = cls.__new__(cls)
        frame.timestamp = 0.0
        frame.arbitration_id = arbitration_id
        frame.is_extended_id = frame.is_remote_frame = frame.is_error_frame = False
        frame.channel = None
        frame.data = bytearray(data)
        frame.dlc = len(data)
        frame.is_fd = frame.bitrate_switch = frame.error_state_indicator = False
        frame.is_rx = True
        return frame

    def __deepcopy__(self, memo: dict[int, Any] | None) -> Frame:
        frame = Frame.__new__(Frame)
        frame.timestamp = self.timestamp
        frame.arbitration_id = self.arbitration_id
        frame.is_extended_id = self.is_extended_id
        frame.is_remote_frame = self.is_remote_frame
        frame.is_error_frame = self.is_error_frame
        frame.channel = self.channel
        frame.dlc = self.dlc
        frame.data = bytearray(self.data)
        frame.is_fd = self.is_fd
        frame.is_rx = self.is_rx
        frame.bitrate_switch = self.bitrate_switch
        frame.error_state_indicator = self.error_state_indicator
        return frame


@dataclass(frozen=True)
class _Frame:
    """One message for one node, worked out once: what encode and decode need, flat."""

    name: str
    node: int  # 0 for broadcast frames
    arbitration_id: int
    length: int
    message: Message
    layout: struct.Struct | None
    names: tuple[str, ...]  # signal order in the layout


class Wire:
    """Encoder/decoder for every frame of the given node ids."""

    def __init__(self, node_ids: list[int] | tuple[int, ...] = (1,)) -> None:
        db = database()
        self.messages: dict[str, Message] = {name: db.get_message_by_name(name)
                                             for name in (*BROADCAST, *PER_NODE)}  # fmt: skip
        self._frames: dict[tuple[str, int], _Frame] = {}
        # arbitration id -> frame, for every frame we may receive or send
        self._by_id: dict[int, _Frame] = {}
        for name in BROADCAST:
            self._add(name, 0)
        for node in node_ids:
            if not 1 <= node <= 127:
                raise ValueError(f"node id must be in 1..127, got {node!r}")
            for name in PER_NODE:
                self._add(name, node)

    def _add(self, name: str, node: int) -> None:
        m = self.messages[name]
        signals = sorted(m.signals, key=lambda s: s.start)
        frame = _Frame(name, node, self.cob_id(name, node), m.length, m,
                       compile_layout(m) if signals else None,
                       tuple(s.name for s in signals))  # fmt: skip
        self._frames[(name, node)] = frame
        self._by_id[frame.arbitration_id] = frame

    def cob_id(self, name: str, node: int) -> int:
        base = self.messages[name].frame_id
        return base if name in BROADCAST else base + node - 1

    def encode(self, name: str, node: int = 1, **signals: int) -> can.Message:
        """The frame ``name`` for ``node``; signals not given are 0. Out-of-range values raise."""
        frame = self._frames.get((name, 0 if name in BROADCAST else node))
        if frame is None:
            raise ValueError(f"no frame {name!r} for node {node!r} on this wire")
        if frame.layout is not None:
            try:
                data = frame.layout.pack(*[signals.get(n, 0) for n in frame.names])
            except struct.error as err:
                raise ValueError(f"{name}: {err} ({signals})") from err
        elif frame.names:
            data = frame.message.encode(signals, scaling=False, padding=True, strict=True)
        else:
            data = b""
        return Frame.standard(frame.arbitration_id, data)

    def heartbeat(self, node: int, nmt_state: int) -> can.Message:
        """A heartbeat of ``node`` (the master's own too, which is not one of the drives)."""
        message = self.messages["Heartbeat"]
        data = message.encode({"NMT_State": nmt_state}, scaling=False, strict=True)
        return Frame.standard(message.frame_id + node - 1, data)

    def encoder(self, name: str, node: int = 1) -> Callable[..., can.Message]:
        """A fast encoder of frame ``name`` taking its signal values in layout order
        (CYCLIC_SIGNALS; for the frames sent every cycle, ``encode`` is the general one)."""
        frame, layout = self._fixed_layout(name, node)
        pack, arbitration_id = layout.pack, frame.arbitration_id

        def encode(*values: int) -> can.Message:
            return Frame.standard(arbitration_id, pack(*values))

        return encode

    def unpacker(self, name: str, node: int = 1) -> tuple[int, Callable]:
        """(length, unpack) for frame ``name``: ``unpack(data)`` gives its signal values in
        layout order (CYCLIC_SIGNALS; for the frames received every cycle, ``decode`` is the
        general one)."""
        frame, layout = self._fixed_layout(name, node)
        return frame.length, layout.unpack

    def _fixed_layout(self, name: str, node: int) -> tuple[_Frame, struct.Struct]:
        frame = self._frames[(name, 0 if name in BROADCAST else node)]
        if frame.layout is None:
            raise ValueError(f"{name} has no fixed integer layout")
        expected = CYCLIC_SIGNALS.get(name)
        if expected is not None and frame.names != expected:
            raise ValueError(f"{name}: the DBC lays out {frame.names}, expected {expected}")
        return frame, frame.layout

    def decode(self, msg: can.Message) -> tuple[str, int, dict[str, Any]] | None:
        """(message name, node id, signals), or None for an id that is not ours.

        Raises MalformedFrame for a known id with the wrong length or frame type.
        """
        frame = self._by_id.get(msg.arbitration_id)
        if frame is None or msg.is_extended_id or msg.is_error_frame:
            return None
        data = msg.data
        if len(data) != frame.length or msg.is_remote_frame:
            raise MalformedFrame(
                f"{frame.name} (0x{msg.arbitration_id:03X}) with {len(data)} bytes, "
                f"expected {frame.length}"
            )
        if frame.layout is not None:
            return (
                frame.name,
                frame.node,
                dict(zip(frame.names, frame.layout.unpack(data), strict=True)),
            )
        if not frame.names:
            return frame.name, frame.node, {}
        signals = frame.message.decode(bytes(data), decode_choices=False, scaling=False)
        return frame.name, frame.node, dict(signals)  # type: ignore[arg-type]
