"""An axis's EDS or DCF file (``axis.eds``), read with the ``canopen`` library's object
dictionary import: every object bring-up will write must exist there, be writable, have the
size written, and take the value (its LowLimit..HighLimit), or the config is refused at load.
"""

from __future__ import annotations

from pathlib import Path

from controller.config import AxisConfig, BusConfig, ConfigError, LoopConfig


def check_axis(key: str, path: Path, axis: AxisConfig, loop: LoopConfig, bus: BusConfig) -> None:
    """Raise ConfigError (naming ``key``, the file and the object) if bring-up would write
    something the drive's dictionary does not take."""
    try:
        import canopen  # optional: pip install 'motion-controller[eds]'
    except ImportError:
        raise ConfigError(f"{key} needs the canopen package to read {path} "
                          "(pip install 'motion-controller[eds]')") from None  # fmt: skip
    from controller.drive.startup import writes_of

    try:
        od = canopen.import_od(str(path), node_id=axis.node_id)
    except FileNotFoundError:
        raise ConfigError(f"{key}: {path} does not exist") from None
    except Exception as err:  # whatever the parser says of a broken file
        raise ConfigError(f"{key}: {path} is not a readable EDS/DCF: {err}") from None
    for index, sub, value, size in writes_of(axis, loop, bus):
        where = f"{key}: {path.name}: 0x{index:04X}:{sub:02X}"
        if index not in od:
            raise ConfigError(f"{where} does not exist, and bring-up writes it")
        top = od[index]
        obj = top if isinstance(top, canopen.objectdictionary.ODVariable) else top.get(sub)
        if obj is None:
            raise ConfigError(f"{where} does not exist, and bring-up writes it")
        if not obj.writable:
            raise ConfigError(f"{where} ({obj.name}) is read-only, and bring-up writes it")
        if len(obj) != 8 * size:
            raise ConfigError(f"{where} ({obj.name}) is {len(obj) // 8} bytes; bring-up "
                              f"writes {size}")  # fmt: skip
        if (obj.min is not None and value < obj.min) or (obj.max is not None and value > obj.max):
            raise ConfigError(f"{where} ({obj.name}) takes {obj.min}..{obj.max}; bring-up "
                              f"writes {value}")  # fmt: skip
