"""The virtual drive's EDS (CiA 306), written from its own dictionary, so that tools that read
EDS files (the ``canopen`` library, ``axis.eds``) see the drive as it is.

    python -m sim.eds > sim/virtual_drive.eds

The checked-in file is tested against what this writes (tests/test_canopen.py).
"""

from __future__ import annotations

import sys
from collections import defaultdict

from sim import od as od_mod

NAMES = {
    0x1000: "Device type", 0x1001: "Error register", 0x1005: "COB-ID SYNC message",
    0x1006: "Communication cycle period",
    0x1008: "Manufacturer device name", 0x1016: "Consumer heartbeat time",
    0x1017: "Producer heartbeat time", 0x1018: "Identity object",
    0x1019: "Synchronous counter overflow value", 0x6040: "Controlword",
    0x6041: "Statusword", 0x6060: "Modes of operation", 0x6061: "Modes of operation display",
    0x6064: "Position actual value", 0x6065: "Following error window",
    0x6066: "Following error time out", 0x606C: "Velocity actual value",
    0x607A: "Target position", 0x607D: "Software position limit", 0x60B1: "Velocity offset",
    0x60C1: "Interpolation data record", 0x60C2: "Interpolation time period",
    0x60F4: "Following error actual value",
    0x60FF: "Target velocity", 0x6502: "Supported drive modes", 0x607C: "Home offset",
    0x6098: "Homing method", 0x6099: "Homing speeds", 0x609A: "Homing acceleration",
    0x60E3: "Supported homing methods",
}  # fmt: skip
SUB_NAMES = {
    0x1016: {1: "Consumer heartbeat time 1"},
    0x1018: {1: "Vendor-ID", 2: "Product code", 3: "Revision number", 4: "Serial number"},
    0x607D: {1: "Min position limit", 2: "Max position limit"},
    0x60C1: {1: "Interpolation data record setpoint 1"},
    0x60C2: {1: "Interpolation time period value", 2: "Interpolation time index"},
    0x6099: {1: "Speed during search for switch", 2: "Speed during search for zero"},
}
_TYPES = {(1, False): 0x0005, (2, False): 0x0006, (4, False): 0x0007, (1, True): 0x0002,
          (2, True): 0x0003, (4, True): 0x0004}  # fmt: skip
_VISIBLE_STRING = 0x0009


def _name(index: int, sub: int | None = None) -> str:
    if 0x1400 <= index <= 0x1BFF:
        kind = {0x14: "RPDO", 0x16: "RPDO", 0x18: "TPDO", 0x1A: "TPDO"}[index >> 8]
        what = "communication parameter" if not index & 0x200 else "mapping parameter"
        base = f"{kind}{(index & 0x1FF) + 1} {what}"
        if sub is None:
            return base
        if index & 0x200:
            return f"{base} object {sub}"
        return {1: "COB-ID", 2: "Transmission type", 3: "Inhibit time", 5: "Event timer"}[sub]
    if sub is None:
        return NAMES[index]
    return SUB_NAMES.get(index, {}).get(sub, f"{NAMES[index]} {sub}")


def _default(index: int, sub: int, entry: od_mod.Entry, node: int) -> str:
    if entry.text is not None:
        return entry.text.decode()
    if (0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF) and sub == 1:
        return f"$NODEID+0x{entry.value - node:X}"  # a COB-ID
    if (index, sub) == (0x1018, 4):
        return "0"  # each drive's own serial number
    return f"0x{entry.value:X}" if not entry.signed else str(entry.value)


def eds_text(node: int = 1) -> str:
    od = od_mod.dictionary(node)
    by_index: dict[int, dict[int, od_mod.Entry]] = defaultdict(dict)
    for (index, sub), entry in sorted(od.items()):
        by_index[index][sub] = entry
    mandatory = [i for i in by_index if i in (0x1000, 0x1001, 0x1018)]
    optional = [i for i in by_index if i not in mandatory]
    lines = [
        "[FileInfo]", "FileName=virtual_drive.eds", "FileVersion=1", "FileRevision=0",
        "EDSVersion=4.0", "Description=The virtual CiA 402 drive of motion-controller (sim/)",
        "CreatedBy=python -m sim.eds", "",
        "[DeviceInfo]", "VendorName=motion-controller", f"VendorNumber=0x{od_mod.VENDOR_ID:X}",
        "ProductName=virtual CiA 402 drive", f"ProductNumber=0x{od_mod.PRODUCT_CODE:X}",
        f"RevisionNumber=0x{od_mod.REVISION:X}", "BaudRate_1000=1", "SimpleBootUpSlave=1",
        "Granularity=8", "NrOfRXPDO=4", "NrOfTXPDO=4", "LSS_Supported=0", "",
        "[MandatoryObjects]", f"SupportedObjects={len(mandatory)}",
        *(f"{k + 1}=0x{i:04X}" for k, i in enumerate(mandatory)), "",
        "[OptionalObjects]", f"SupportedObjects={len(optional)}",
        *(f"{k + 1}=0x{i:04X}" for k, i in enumerate(optional)), "",
    ]  # fmt: skip
    for index, subs in by_index.items():
        if list(subs) == [0]:
            lines += [f"[{index:04X}]", f"ParameterName={_name(index)}", "ObjectType=0x7",
                      *_variable(index, 0, subs[0], node), ""]  # fmt: skip
            continue
        lines += [f"[{index:04X}]", f"ParameterName={_name(index)}", "ObjectType=0x9",
                  f"SubNumber={len(subs)}", ""]  # fmt: skip
        for sub, entry in subs.items():
            name = "Highest sub-index supported" if sub == 0 else _name(index, sub)
            lines += [f"[{index:04X}sub{sub:X}]", f"ParameterName={name}", "ObjectType=0x7",
                      *_variable(index, sub, entry, node), ""]  # fmt: skip
    return "\n".join(lines)


def _variable(index: int, sub: int, entry: od_mod.Entry, node: int) -> list[str]:
    data_type = _VISIBLE_STRING if entry.text is not None else _TYPES[(entry.size, entry.signed)]
    out = [f"DataType=0x{data_type:04X}", f"AccessType={entry.access}",
           f"DefaultValue={_default(index, sub, entry, node)}",
           f"PDOMapping={int(entry.mappable)}"]  # fmt: skip
    if entry.lo is not None:
        out.append(f"LowLimit={entry.lo}")
    if entry.hi is not None:
        out.append(f"HighLimit={entry.hi}")
    return out


if __name__ == "__main__":
    sys.stdout.write(eds_text())
