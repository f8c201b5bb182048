"""Bring-up held against an axis's EDS or DCF (``[axis.cia402] eds``), offline, for `motion check`:
the mode it would run in, the cyclic layout it would map, and every object it would set (present,
writable, of the size written, taking the value); every problem at once, and what the drive lacks
that is optional (``notes``). Bring-up itself plans from the same file.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from controller.config import AxisConfig, Config
from controller.drive.cia402_settings import of as settings_of
from controller.drive.dictionary import Dictionary, DictionaryError
from controller.drive.layout import (
    PDO_NUMBERS,
    Layout,
    LayoutError,
    Role,
    plan_layout,
    role_object,
)
from controller.drive.profile import StartupError
from controller.drive.startup import (
    FACTOR_GROUP,
    absent_note,
    choose_mode,
    dictionary_of,
    factor_text,
    writes_of,
)


@dataclass
class EdsReport:
    source: str
    mode: int | None = None
    layout: Layout | None = None
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def check_axis(axis: AxisConfig, config: Config) -> EdsReport | None:
    """What bring-up would do to the axis's drive, by its file (None: it names none)."""
    if settings_of(axis).eds is None:
        return None
    try:
        od = dictionary_of(axis, config.base_dir)
    except DictionaryError as err:
        return EdsReport(str(settings_of(axis).eds), problems=[f"axis.cia402.eds: {err}"])
    report = EdsReport(od.source)
    supported = _default(od, 0x6502, 0)
    try:
        report.mode = choose_mode(settings_of(axis).mode, supported)
    except StartupError as err:
        report.problems.append(str(err))
        return report
    try:
        report.layout = plan_layout(report.mode, config.loop.tpdo2_every,
                                    lambda role: _why_not(od, role, report.mode or 0),
                                    lambda receive, n: _capacity(od, receive, n))  # fmt: skip
    except LayoutError as err:
        report.problems.append(f"{od.source}: {err}")
    factors = {name: _default(od, i, s) for name, i, s in FACTOR_GROUP}
    if any(v not in (None, 1) for v in factors.values()):
        report.notes.append(f"the drive scales positions by its factor group "
                            f"({factor_text(factors)}): axis.counts_per_unit counts in its "
                            "position units")  # fmt: skip
    for p in writes_of(axis, config.loop, config.bus, report.mode):
        where = f"{od.source}: 0x{p.index:04X}:{p.sub:02X}"
        info = od.info(p.index, p.sub)
        if info is None:
            if p.required:
                report.problems.append(f"{where} does not exist, and bring-up sets it "
                                       f"({p.what})")  # fmt: skip
            else:
                report.notes.append(absent_note(axis.node_id, p))
            continue
        if info.writable is False:
            report.problems.append(f"{where} ({info.name}) is read-only, and bring-up sets it "
                                   f"({p.what})")  # fmt: skip
        if info.size is not None and info.size != p.size:
            report.problems.append(f"{where} ({info.name}) is {info.size} bytes; bring-up "
                                   f"writes {p.size} ({p.what})")  # fmt: skip
        if (info.low is not None and p.value < info.low) or (
            info.high is not None and p.value > info.high
        ):
            report.problems.append(f"{where} ({info.name}) takes {info.low}..{info.high}; "
                                   f"bring-up writes {p.value} ({p.what})")  # fmt: skip
    return report


def _why_not(od: Dictionary, role: Role, mode: int) -> str | None:
    index, sub, bits, _ = role_object(role, mode)
    return od.why_not_mappable(index, sub, bits, role.received)


def _capacity(od: Dictionary, receive: bool, number: int) -> int | None:
    if number not in PDO_NUMBERS:
        return None
    comm = (0x1400 if receive else 0x1800) + number - 1
    if not od.has(comm, 1):
        return None
    return od.map_capacity(comm + 0x200)


def _default(od: Dictionary, index: int, sub: int) -> int | None:
    """An object's value as the file gives it (DCF ParameterValue, else DefaultValue)."""
    return od.defaults.get((index, sub))
