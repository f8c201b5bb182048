"""Frames on the wire, from the DBC (the single source of truth): encode and decode by name.

Node n uses node 1's frames with the COB-ID offset by n - 1; NMT and SYNC are broadcast.
Messages are looked up once; the hot path encodes and decodes without scaling or choices.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database, Message

BROADCAST = ("NMT", "SYNC")
PER_NODE = ("EMCY", "TPDO1", "TPDO2", "RPDO1", "RPDO2", "SDO_Request", "SDO_Response", "Heartbeat")


def dbc_path() -> Path:
    """The DBC shipped with the package (a link to ``dbc/cia402_csp.dbc`` in the source tree)."""
    return Path(str(resources.files("controller") / "data" / "cia402_csp.dbc"))


@cache
def database() -> Database:
    db = cantools.database.load_file(str(dbc_path()), strict=True)
    assert isinstance(db, Database)
    return db


class MalformedFrame(ValueError):
    """A frame with a known id but the wrong length or content."""


class Wire:
    """Encoder/decoder for every frame of the given node ids."""

    def __init__(self, node_ids: list[int] | tuple[int, ...] = (1,)) -> None:
        db = database()
        self.messages: dict[str, Message] = {name: db.get_message_by_name(name)
                                             for name in (*BROADCAST, *PER_NODE)}  # fmt: skip
        # arbitration id -> (message name, node id) for every frame we may receive or send
        self.by_id: dict[int, tuple[str, int]] = {}
        for name in BROADCAST:
            self.by_id[self.messages[name].frame_id] = (name, 0)
        for node in node_ids:
            if not 1 <= node <= 127:
                raise ValueError(f"node id must be in 1..127, got {node!r}")
            for name in PER_NODE:
                self.by_id[self.cob_id(name, node)] = (name, node)

    def cob_id(self, name: str, node: int) -> int:
        base = self.messages[name].frame_id
        return base if name in BROADCAST else base + node - 1

    def encode(self, name: str, node: int = 1, **signals: int) -> can.Message:
        message = self.messages[name]
        data = (
            message.encode(signals, scaling=False, padding=True, strict=False) if signals else b""
        )
        return can.Message(arbitration_id=self.cob_id(name, node), data=data,
                           is_extended_id=False)  # fmt: skip

    def decode(self, msg: can.Message) -> tuple[str, int, dict[str, Any]] | None:
        """(message name, node id, signals), or None for an id that is not ours.

        Raises MalformedFrame for a known id with the wrong length or frame type.
        """
        if msg.is_extended_id or msg.is_error_frame:
            return None
        entry = self.by_id.get(msg.arbitration_id)
        if entry is None:
            return None
        name, node = entry
        message = self.messages[name]
        if msg.is_remote_frame or len(msg.data) != message.length:
            raise MalformedFrame(
                f"{name} (0x{msg.arbitration_id:03X}) with {len(msg.data)} bytes, "
                f"expected {message.length}"
            )
        if not message.signals:
            return name, node, {}
        signals = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        return name, node, dict(signals)  # type: ignore[arg-type]
