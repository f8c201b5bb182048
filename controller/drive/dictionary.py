"""What bring-up knows of a CiA 402 drive's object dictionary: from its EDS or DCF
(``[axis.cia402] eds``, read with the ``canopen`` library's import) when given, else learnt
object by object over SDO (a read aborted with 0x06020000 or 0x06090011 means absent).

A file tells everything at once: what is there, its size, whether it can be written and be
mapped into a PDO, its limits, and how many entries each PDO mapping takes. Learnt over SDO,
only what was asked is known (existence and size); what is not known is taken as allowed,
and the drive's own aborts say otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ObjectInfo:
    name: str = ""
    size: int | None = None  # bytes
    writable: bool | None = None
    mappable: bool | None = None  # may go into a PDO
    low: int | None = None
    high: int | None = None


class DictionaryError(ValueError):
    """The file cannot be read as an EDS/DCF."""


class Dictionary:
    """Objects by (index, subindex): ObjectInfo where present, None where absent."""

    def __init__(self, objects: dict[tuple[int, int], ObjectInfo] | None = None,
                 source: str = "SDO") -> None:  # fmt: skip
        self.complete = objects is not None  # a file: what it does not list is absent
        self.objects: dict[tuple[int, int], ObjectInfo | None] = dict(objects or {})
        self.source = source
        self.defaults: dict[tuple[int, int], int] = {}  # a file's values (DCF, else default)

    @classmethod
    def from_file(cls, path: Path, node_id: int) -> Dictionary:
        try:
            import canopen  # optional: pip install 'motion-controller[eds]'
        except ImportError:
            raise DictionaryError(f"reading {path} needs the canopen package "
                                  "(pip install 'motion-controller[eds]')") from None  # fmt: skip
        try:
            od = canopen.import_od(str(path), node_id=node_id)
        except FileNotFoundError:
            raise DictionaryError(f"{path} does not exist") from None
        except Exception as err:  # whatever the parser says of a broken file
            raise DictionaryError(f"{path} is not a readable EDS/DCF: {err}") from None
        objects: dict[tuple[int, int], ObjectInfo] = {}
        defaults: dict[tuple[int, int], int] = {}
        for index in od:
            top = od[index]
            entries = ([(0, top)] if isinstance(top, canopen.objectdictionary.ODVariable)
                       else [(sub, top[sub]) for sub in top.subindices])  # fmt: skip
            for sub, obj in entries:
                objects[(index, sub)] = _info(obj)
                value = obj.value if obj.value is not None else obj.default
                if isinstance(value, int):
                    defaults[(index, sub)] = value
        made = cls(objects, source=path.name)
        made.defaults = defaults
        return made

    def has(self, index: int, sub: int) -> bool | None:
        """True or False where known, None where not (learn it over SDO)."""
        if (index, sub) in self.objects:
            return self.objects[(index, sub)] is not None
        return False if self.complete else None

    def info(self, index: int, sub: int) -> ObjectInfo | None:
        return self.objects.get((index, sub))

    def learn(self, index: int, sub: int, size: int | None) -> None:
        """What an SDO read told: present (its size in bytes, if the reply said) or absent."""
        self.objects[(index, sub)] = None if size is None else ObjectInfo(size=size or None)

    def map_capacity(self, map_index: int) -> int | None:
        """How many entries a PDO mapping object takes (from the file), or None if unknown."""
        if not self.complete:
            return None
        if self.has(map_index, 0) is not True:
            return 0
        return sum(1 for (i, s), o in self.objects.items() if i == map_index and s and o)

    def why_not_mappable(self, index: int, sub: int, bits: int, receive: bool) -> str | None:
        """Why the object cannot go into a PDO, or None (or not known to be refused)."""
        present = self.has(index, sub)
        if present is False:
            return f"the drive has no 0x{index:04X}:{sub:02X}" + (
                f" ({self.source})" if self.complete else "")  # fmt: skip
        info = self.info(index, sub)
        if info is None:
            return None
        if info.mappable is False:
            return f"0x{index:04X}:{sub:02X} ({info.name}) is not PDO-mappable ({self.source})"
        if info.size is not None and info.size * 8 != bits:
            return f"0x{index:04X}:{sub:02X} ({info.name}) is {info.size * 8} bits, not {bits}"
        if receive and info.writable is False:
            return f"0x{index:04X}:{sub:02X} ({info.name}) cannot be written ({self.source})"
        return None


def _info(obj: Any) -> ObjectInfo:
    try:
        bits = len(obj)
    except (TypeError, KeyError):  # a type with no fixed length (a string, a domain)
        bits = 0
    return ObjectInfo(name=obj.name, size=bits // 8 or None, writable=obj.writable,
                      mappable=bool(obj.pdo_mappable), low=obj.min, high=obj.max)  # fmt: skip
