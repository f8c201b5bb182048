"""The CiA 402 profile's own settings (``[axis.cia402]``), validated by the profile: what only a
CiA 402 drive has. Every message names the key and the value.

>>> parse("axis.x.cia402", {"node_id": 3, "mode": "ip"}).node_id
3
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from controller.schema import keys, setting, settings_of
from controller.validate import ConfigError, boolean, choice, integer, string, table

if TYPE_CHECKING:
    from controller.config import AxisConfig, LoopConfig

IDENTITY = {"vendor_id": 1, "product_code": 2, "revision": 3, "serial": 4}  # 0x1018 sub
MODES = ("auto", "csp", "ip")
PDO_MAPPINGS = ("dbc", "drive")
_SDO_FIELDS = ("index", "subindex", "size", "value")
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1
HOMING_METHODS = (*range(-128, 0), *range(1, 38))  # CiA 402 (negative: the vendor's)


@dataclass(frozen=True)
class Cia402Settings:
    node_id: int = setting(1, "the drive's node id, 1..127, unique on the bus", shown="its place")
    eds: str | None = setting(
        None,
        "its EDS or DCF file (relative to the config file): "
        "bring-up plans from it, `motion check` holds it against it",
        shown="(none: learnt over SDO)",
    )
    pdo_mapping: str = setting(
        "dbc", "`dbc`: map the PDO layout; `drive`: only verify the drive's own mapping, write none"
    )
    expect: tuple[tuple[str, int], ...] = setting(
        (),
        "the identity (0x1018) it must have: "
        "`{vendor_id = .., product_code = .., "
        "revision = .., serial = ..}`",
        shown="(any)",
    )
    sdo_writes: tuple[tuple[int, int, int, int], ...] = setting(
        (),
        "extra start-up SDO writes: `[[index, subindex, size, value], ...]` or inline "
        "tables with those keys",
        shown="[]",
    )
    mode: str = setting(
        "auto",
        "`auto`: cyclic synchronous position where the drive lists it "
        "(0x6502), else interpolated position; `csp` or `ip` pin it",
    )
    heartbeat_consumer: bool = setting(
        True, "set 0x1016 so the drive watches the controller's heartbeat (and stops when it ends)"
    )


def of(axis: Any) -> Cia402Settings:
    """An axis config's CiA 402 settings (the defaults, at its node id, where it has none)."""
    return settings_of(axis, Cia402Settings)


def parse(key: str, raw: Any) -> Cia402Settings:
    """The settings of one CiA 402 axis from its table (``key`` names it in messages)."""
    t = table(key, raw, keys(Cia402Settings))
    d = Cia402Settings()
    raw_writes = t.get("sdo_writes", [])
    if not isinstance(raw_writes, list):
        raise ConfigError(f"{key}.sdo_writes must be a list of [index, subindex, size, value], "
                          f"got {raw_writes!r}")  # fmt: skip
    return Cia402Settings(
        node_id=integer(f"{key}.node_id", t.get("node_id", d.node_id), 1, 127),
        eds=None if t.get("eds") is None else string(f"{key}.eds", t.get("eds")),
        pdo_mapping=choice(f"{key}.pdo_mapping", t.get("pdo_mapping", d.pdo_mapping), PDO_MAPPINGS),
        expect=_expect(f"{key}.expect", t.get("expect", {})),
        sdo_writes=tuple(_sdo_write(f"{key}.sdo_writes[{j}]", w) for j, w in enumerate(raw_writes)),
        mode=choice(f"{key}.mode", t.get("mode", d.mode), MODES),
        heartbeat_consumer=boolean(
            f"{key}.heartbeat_consumer", t.get("heartbeat_consumer", d.heartbeat_consumer)
        ),
    )


def _expect(key: str, value: Any) -> tuple[tuple[str, int], ...]:
    """The identity a drive must report (0x1018): vendor_id, product_code, revision, serial."""
    t = table(key, value, set(IDENTITY))
    return tuple((name, integer(f"{key}.{name}", t[name], 0, 2**32 - 1)) for name in IDENTITY
                 if name in t)  # fmt: skip


def _sdo_write(key: str, w: Any) -> tuple[int, int, int, int]:
    """One extra start-up SDO write, ``[index, subindex, size, value]`` or the same as an
    inline table; the value must fit its size (signed or unsigned)."""
    if isinstance(w, list) and len(w) == 4:
        w = dict(zip(_SDO_FIELDS, w, strict=True))
    if not isinstance(w, dict) or set(w) - set(_SDO_FIELDS):
        raise ConfigError(f"{key} must be [index, subindex, size, value] (or an inline table "
                          f"with those keys), got {w!r}")  # fmt: skip
    size = integer(f"{key}.size", w.get("size", 4), 1, 4)
    if size == 3:
        raise ConfigError(f"{key}.size must be 1, 2 or 4, got 3")
    bits = 8 * size
    return (
        integer(f"{key}.index", w.get("index"), 0x1000, 0xFFFF),
        integer(f"{key}.subindex", w.get("subindex", 0), 0, 255),
        size,
        integer(f"{key}.value", w.get("value"), -(2 ** (bits - 1)), 2**bits - 1),
    )


def check_axis(key: str, axis: AxisConfig, loop: LoopConfig) -> None:
    """What of an axis's generic settings reaches a CiA 402 drive, held against what the drive
    can hold: the period (0x60C2, 0x1006), every value that becomes an integer of counts (its
    data type), the homing method. Refused at load (exit 2) rather than mid-move or mid
    bring-up."""
    interpolation_period(loop.period_ms)
    if abs(loop.period_ms * 1000 - round(loop.period_ms * 1000)) > 1e-6:
        raise ConfigError(f"loop.period_ms {loop.period_ms!r} is not a whole number of "
                          "microseconds (0x1006 holds it in us)")  # fmt: skip
    counts, u, h = axis.counts_per_unit, axis.unit, axis.homing
    for bound in axis.soft_limits:
        if abs((bound - axis.offset) * counts) > INT32_MAX:
            raise ConfigError(f"{key}.soft_limits {list(axis.soft_limits)!r} do not fit in "
                              f"int32 counts at counts_per_unit {counts!r}")  # fmt: skip
    checks = (  # (key, value in user units, unit, counts it becomes, object, its type)
        ("vmax", axis.vmax, f"{u}/s", axis.vmax * counts, "0x60B1 velocity offset", INT32_MAX),
        ("following_error", axis.following_error, u, 2 * axis.following_error * counts,
         "0x6065 following error window (twice ours)", UINT32_MAX),
        ("homing.speed_search", h.speed_search, f"{u}/s", h.speed_search * counts,
         "0x6099:01", UINT32_MAX),
        ("homing.speed_zero", h.speed_zero, f"{u}/s", h.speed_zero * counts, "0x6099:02",
         UINT32_MAX),
        ("homing.acceleration", h.acceleration, f"{u}/s^2", h.acceleration * counts,
         "0x609A homing acceleration", UINT32_MAX),
        ("homing.offset", h.offset, u, abs(h.offset - axis.offset) * counts,
         "0x607C home offset", INT32_MAX),
    )  # fmt: skip
    for name, value, unit, in_counts, what, top in checks:
        if in_counts > top:
            raise ConfigError(f"{key}.{name} {value:.6g} {unit} is {in_counts:.3g} counts at "
                              f"counts_per_unit {counts:g}: more than {what} holds "
                              f"({top})")  # fmt: skip
    span_counts = (axis.soft_limits[1] - axis.soft_limits[0]) * counts
    if span_counts < 2:
        raise ConfigError(f"{key}.soft_limits {list(axis.soft_limits)} span {span_counts:.3g} "
                          f"counts at counts_per_unit {counts:g}: less than the drive can "
                          "resolve")  # fmt: skip
    if h.method not in HOMING_METHODS:
        raise ConfigError(f"{key}.homing.method must be a CiA 402 homing method (1..37, or "
                          f"negative for the drive's own), got {h.method!r}")  # fmt: skip


def interpolation_period(period_ms: float) -> tuple[int, int]:
    """0x60C2 (value, index): the period as value * 10^index seconds, value in 1..255.

    >>> interpolation_period(2.0), interpolation_period(0.25)
    ((2, -3), (25, -5))
    """
    for index in (-3, -4, -5, -6):
        value = period_ms * 10 ** (-3 - index)
        if abs(value - round(value)) < 1e-9 and 1 <= round(value) <= 255:
            return round(value), index
    raise ConfigError(
        f"loop.period_ms {period_ms!r} cannot be written to the drive: 0x60C2 holds the period "
        "as 1..255 times a power of ten seconds (e.g. 0.5, 1, 2, 2.5, 4)"
    )
