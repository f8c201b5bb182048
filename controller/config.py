"""Configuration: find, load and validate ``config.toml``; every error names the key and value.

Search order: ``--config``, then ``$MOTION_CONFIG``, then ``./config.toml``, then
``/etc/motion/config.toml``, then the built-in default (one axis on the embedded simulator).
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller.drive import registry
from controller.drive.registry import DEFAULT_PROFILE
from controller.schema import keys, setting
from controller.trajectory import LIMIT_NAMES, Limits, PlanningError
from controller.validate import ConfigError
from controller.validate import boolean as _boolean
from controller.validate import integer as _integer
from controller.validate import number as _number
from controller.validate import string as _string
from controller.validate import table as _table

SYSTEM_CONFIG = Path("/etc/motion/config.toml")
COUNTS_PER_UNIT_RANGE = (1e-6, 1e12)  # beyond these a count means nothing a drive measures


@dataclass(frozen=True)
class BusConfig:
    interface: str = setting(
        "virtual",
        "python-can interface: `virtual` (the embedded "
        "simulator), `socketcan`, `pcan`, `kvaser`, ...",
    )
    channel: str = setting(
        "motion0",
        "the bus's channel: `can0` for socketcan; any name for "
        "virtual (commands on the same name share a bus)",
    )
    bitrate: int = setting(1_000_000, "the bus's bit rate (not used by `virtual`)", "bit/s")
    master_node_id: int = setting(
        127,
        "the controller's own node id: its heartbeat is 0x700 + this, and drives watch it (0x1016)",
    )
    master_heartbeat_ms: int = setting(
        100, "the controller's heartbeat period; a drive declares it lost after 3 periods", "ms"
    )


@dataclass(frozen=True)
class LoopConfig:
    period_ms: float = setting(
        2.0,
        "the control period: one SYNC and one setpoint per axis "
        "each; 0.25..100, and 0x60C2 must hold it (1..255 times a "
        "power of ten seconds)",
        "ms",
    )
    realtime: str = setting(
        "auto", "`SCHED_FIFO` for the loop thread: `auto` (where permitted), `on` (required), `off`"
    )
    tpdo2_every: int = setting(
        1, "the drive sends TPDO2 (velocity, following error) every N SYNCs (0x1801:02)"
    )

    @property
    def period_ns(self) -> int:
        return round(self.period_ms * 1e6)


@dataclass(frozen=True)
class ServiceConfig:
    socket: str = setting(
        "/run/motiond/motiond.sock", "motiond's Unix socket (the CLI finds motiond here)"
    )
    allowed_groups: tuple[str, ...] = setting(
        ("motion",), "groups whose members may connect (root and motiond's own user always may)"
    )
    trace_max_bytes: int = setting(
        50_000_000, "`motiond --trace` rotates its file at this size", "bytes"
    )
    enable_at_start: bool = setting(
        False, "motiond enables the drives once they answer (else `motion enable` does)"
    )


@dataclass(frozen=True)
class HomingConfig:
    """CiA 402 homing (mode 6) of one axis: the drive's own search, in user units."""

    method: int = setting(
        37,
        "the drive's homing method (CiA 402: 1..37, negative: the "
        "vendor's); 37: where it stands is home, no motion",
    )
    speed_search: float = setting(10.0, "speed looking for the switch (0x6099:01)", "unit/s")
    speed_zero: float = setting(1.0, "speed for the edge or the index pulse (0x6099:02)", "unit/s")
    acceleration: float = setting(100.0, "homing acceleration (0x609A)", "unit/s^2")
    offset: float = setting(0.0, "the position home reads once homed (0x607C)", "unit")
    timeout_s: float = setting(60.0, "a homing not done by then is stopped: a fault", "s")
    sequence: int = setting(0, "`motion home` homes lower numbers first, equal ones together")


@dataclass(frozen=True)
class AxisConfig:
    name: str = setting(
        "x",
        "what commands call the axis (`--axis`, `x=10`); default x, y, "
        "z, a, b, c, u, v, w by place",
        shown="x, y, ...",
    )
    node_id: int = 1  # the drive's address on the bus (its profile's settings hold it)
    profile: str = setting(
        DEFAULT_PROFILE,
        "the drive profile it speaks; its own settings are the table `[axis.<profile>]`",
    )
    unit: str = setting("mm", "the user unit of every position, speed and limit of the axis")
    counts_per_unit: float = setting(
        1000.0, "drive position counts per unit (1e-6..1e12)", "counts/unit"
    )
    invert: bool = setting(False, "the drive counts the other way")
    offset: float = setting(0.0, "the position that drive count 0 reads", "unit")
    vmax: float = setting(100.0, "velocity limit", "unit/s")
    amax: float = setting(1000.0, "acceleration limit while speeding up", "unit/s^2")
    dmax: float = setting(
        1000.0, "acceleration limit while slowing down (default: amax)", "unit/s^2", shown="amax"
    )
    jmax: float = setting(10000.0, "jerk limit", "unit/s^3")
    soft_limits: tuple[float, float] = setting(
        (-1000.0, 1000.0), "[min, max]: every plan stays inside over its whole path", "unit"
    )
    following_error: float = setting(
        1.0,
        "the most the drive's position may lag the setpoints before the axis faults and stops",
        "unit",
    )
    position_window: float | None = setting(
        None,
        "a move is there once the drive's position stays this close to the target (0x6067)",
        "unit",
        shown="following_error / 10",
    )
    position_window_ms: float = setting(10.0, "... for this long (0x6068)", "ms")
    settle_s: float = setting(
        2.0,
        "how long a move may take to settle into the window after "
        "its plan ends (then: done, but not there)",
        "s",
    )
    heartbeat_ms: int = setting(100, "the drive's heartbeat period (0x1017); 3 missed: lost", "ms")
    homing: HomingConfig = field(default_factory=HomingConfig)  # [axis.homing]
    require_homing: bool = setting(False, "moves and jogs are refused until the axis is homed")
    # The profile's own settings ([axis.<profile>]), validated by the profile; None: its
    # defaults with this node_id.
    settings: Any = None

    @property
    def limits(self) -> Limits:
        return Limits(vmax=self.vmax, amax=self.amax, jmax=self.jmax, dmax=self.dmax)

    @property
    def window(self) -> float:
        """The position window in user units (see ``position_window``)."""
        return self.following_error / 10 if self.position_window is None else self.position_window

    def capped_limits(self, **overrides: float | None) -> Limits:
        """The axis limits with per-move ``vmax/amax/dmax/jmax`` overrides, which may lower
        them but never raise them (raises InputError naming the value)."""
        from controller.errors import InputError  # errors does not import config

        values = {}
        per = {"vmax": "/s", "amax": "/s^2", "dmax": "/s^2", "jmax": "/s^3"}
        for name in LIMIT_NAMES:
            axis_value = getattr(self, name)
            given = overrides.get(name)
            if given is not None and given > axis_value:
                raise InputError(
                    f"{name} {given:g} {self.unit}{per[name]} exceeds the limit "
                    f"{axis_value:g} {self.unit}{per[name]} of axis {self.name}"
                )
            values[name] = axis_value if given is None else given
        return Limits(**values)


@dataclass(frozen=True)
class SimulatorConfig:
    """The virtual drive's plant, in drive counts (so it serves any axis scaling)."""

    enabled: bool = setting(
        True,
        "run a virtual drive per axis in the controller's process "
        '(needs bus.interface = "virtual")',
    )
    kp: float = setting(300.0, "its position loop gain", "1/s")
    kv: float = setting(0.95, "the fraction of the velocity feed-forward it applies")
    velocity_bandwidth_hz: float = setting(150.0, "its velocity loop bandwidth", "Hz")
    accel_limit: float = setting(
        5e7, "the acceleration its motor can deliver (torque limit)", "counts/s^2"
    )
    friction: float = setting(2.0, "viscous friction", "1/s")
    quick_stop_decel: float = setting(2e6, "its own quick stop ramp", "counts/s^2")
    watchdog_periods: int = setting(
        100, "SYNC periods without a SYNC before it faults (EMCY 0x8250)"
    )
    premapped: bool = setting(
        False, "it boots with the DBC's PDO mapping instead of CiA 402's predefined one"
    )
    left_powered: bool = setting(
        False,
        "it is found as an earlier run left it: mapped, "
        "watching the master, operational, switched off",
    )
    drive_modes: tuple[str, ...] = setting(
        ("csp", "ip"), "the modes its 0x6502 lists (homing always)"
    )
    home_switch: int = setting(0, "its home switch is active at and above this position", "counts")
    negative_limit: int = setting(
        -1_100_000, "its negative limit switch (active at and below)", "counts"
    )
    positive_limit: int = setting(
        1_100_000, "its positive limit switch (active at and above)", "counts"
    )
    index_pulse_counts: int = setting(
        4096, "the encoder's index pulse every this many counts", "counts"
    )
    homing_travel_counts: int = setting(
        2_500_000, "a homing search this long without its switch is a homing error", "counts"
    )
    odrive_encoder_rate_ms: int = setting(
        10, "a virtual ODrive sends its encoder estimate this often", "ms"
    )
    odrive_watchdog_ms: int = setting(
        500,
        "a virtual ODrive's watchdog: closed loop ends in "
        "WATCHDOG_TIMER_EXPIRED after this long without a frame "
        "(0: off)",
        "ms",
    )


@dataclass(frozen=True)
class Config:
    bus: BusConfig = field(default_factory=BusConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    axes: tuple[AxisConfig, ...] = (AxisConfig(),)
    simulator: SimulatorConfig = field(default_factory=SimulatorConfig)
    source: str = "built-in default"

    @property
    def base_dir(self) -> Path:
        """Where relative paths in the config (``axis.eds``) are found: beside its file."""
        if self.source in ("<dict>", "built-in default"):
            return Path.cwd()
        return Path(self.source).parent

    def only(self, names: list[str]) -> Config:
        """This config with only the axes ``names`` (a command that drives some of them)."""
        return Config(self.bus, self.loop, self.service, tuple(self.axis(n) for n in names),
                      self.simulator, self.source)  # fmt: skip

    def axis(self, name: str | None) -> AxisConfig:
        """The axis called ``name``, or the first axis when ``name`` is None."""
        if name is None:
            return self.axes[0]
        for axis in self.axes:
            if axis.name == name:
                return axis
        names = ", ".join(a.name for a in self.axes)
        raise ConfigError(f"no axis named {name!r} (configured: {names})")


def _bus(raw: Any) -> BusConfig:
    import can  # the registry of python-can's interfaces

    t = _table("bus", raw, keys(BusConfig))
    d = BusConfig()
    interface = _string("bus.interface", t.get("interface", d.interface))
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ConfigError(f"bus.interface {interface!r} is not a python-can interface "
                          f"(known: {known})")  # fmt: skip
    return BusConfig(
        interface=interface,
        channel=str(t.get("channel", d.channel)),
        bitrate=_integer("bus.bitrate", t.get("bitrate", d.bitrate), 10_000, 8_000_000),
        master_node_id=_integer("bus.master_node_id", t.get("master_node_id",
                                                            d.master_node_id), 1, 127),
        master_heartbeat_ms=_integer("bus.master_heartbeat_ms",
                                     t.get("master_heartbeat_ms", d.master_heartbeat_ms), 10,
                                     10_000),
    )  # fmt: skip


def _loop(raw: Any) -> LoopConfig:
    t = _table("loop", raw, keys(LoopConfig))
    d = LoopConfig()
    period = _number("loop.period_ms", t.get("period_ms", d.period_ms), positive=True)
    if not 0.25 <= period <= 100:
        raise ConfigError(f"loop.period_ms must be in 0.25..100, got {period!r}")
    realtime = t.get("realtime", d.realtime)
    if realtime not in ("auto", "on", "off"):
        raise ConfigError(f'loop.realtime must be "auto", "on" or "off", got {realtime!r}')
    every = _integer("loop.tpdo2_every", t.get("tpdo2_every", d.tpdo2_every), 1, 240)
    return LoopConfig(period_ms=period, realtime=realtime, tpdo2_every=every)


def _service(raw: Any) -> ServiceConfig:
    t = _table("service", raw, keys(ServiceConfig))
    d = ServiceConfig()
    groups = t.get("allowed_groups", list(d.allowed_groups))
    if not isinstance(groups, list) or not all(isinstance(g, str) and g for g in groups):
        raise ConfigError(f"service.allowed_groups must be a list of group names, got {groups!r}")
    return ServiceConfig(_string("service.socket", t.get("socket", d.socket)), tuple(groups),
                         _integer("service.trace_max_bytes",
                                  t.get("trace_max_bytes", d.trace_max_bytes), 100_000,
                                  2**40),
                         _boolean("service.enable_at_start",
                                  t.get("enable_at_start", d.enable_at_start)))  # fmt: skip


_AXIS_KEYS = keys(AxisConfig) | {"homing"}
# A CiA 402 axis's own keys, as older configs wrote them in the axis table itself: still
# read there, into [axis.cia402] (README "Configuration"); "protocol" is "profile" now.
_FLAT_CIA402 = {"node_id", "sdo_writes", "pdo_mapping", "expect", "eds", "mode"}


def _profile_settings(k: str, i: int, t: dict[str, Any]) -> tuple[str, Any]:
    """(profile name, its settings): the axis's [axis.<profile>] table validated by the
    profile itself."""
    if "protocol" in t and "profile" in t:
        raise ConfigError(f"{k}: give profile, not both profile and protocol (its old name)")
    name = t.get("profile", t.get("protocol", DEFAULT_PROFILE))
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{k}.profile must be a drive profile's name, got {name!r}")
    try:
        parse_settings = registry.settings_parser(name)
    except KeyError as err:
        raise ConfigError(f"{k}.profile: {err.args[0]}") from None
    own = t.get(name, {})
    if not isinstance(own, dict):
        raise ConfigError(f"[{k}.{name}] must be a table, got {own!r}")
    flat = {key: t[key] for key in _FLAT_CIA402 if key in t}
    if flat and name != "cia402":
        raise ConfigError(f"unknown key {k}.{sorted(flat)[0]} (for profile {name!r} it belongs "
                          f"in [{k}.{name}], if that profile has it)")  # fmt: skip
    both = sorted(set(flat) & set(own))
    if both:
        raise ConfigError(f"{k}.{both[0]} is given twice: in the axis table and in "
                          f"[{k}.{name}] (it belongs in the latter)")  # fmt: skip
    # Messages name the keys where the user wrote them: flat (the older layout) or in the table.
    where = k if flat and not own else f"{k}.{name}"
    own = {"node_id": i + 1, **flat, **own}  # an axis's node id defaults to its place
    return name, parse_settings(where, own)


def axis_key(i: int, raw: Any) -> str:
    """How messages name an axis's table: by the name it was given (``axis[x]``), else by its
    place (``axis[0]``, the first ``[[axis]]``)."""
    name = raw.get("name") if isinstance(raw, dict) else None
    return f"axis[{name}]" if isinstance(name, str) and name else f"axis[{i}]"


def _axis(i: int, raw: Any) -> AxisConfig:
    k = axis_key(i, raw)
    if not isinstance(raw, dict):
        raise ConfigError(f"[{k}] must be a table, got {raw!r}")
    profile_name = raw.get("profile", raw.get("protocol", DEFAULT_PROFILE))
    t = _table(k, raw, _AXIS_KEYS | _FLAT_CIA402 | {"protocol", str(profile_name)})
    d = AxisConfig()
    amax = _number(f"{k}.amax", t.get("amax", d.amax), positive=True)
    limits = t.get("soft_limits", list(d.soft_limits))
    if not isinstance(limits, list) or len(limits) != 2:
        raise ConfigError(f"{k}.soft_limits must be [min, max], got {limits!r}")
    lo = _number(f"{k}.soft_limits[0]", limits[0])
    hi = _number(f"{k}.soft_limits[1]", limits[1])
    if lo >= hi:
        raise ConfigError(f"{k}.soft_limits must have min < max, got {limits!r}")
    counts = _number(
        f"{k}.counts_per_unit", t.get("counts_per_unit", d.counts_per_unit), positive=True
    )
    if not COUNTS_PER_UNIT_RANGE[0] <= counts <= COUNTS_PER_UNIT_RANGE[1]:
        raise ConfigError(f"{k}.counts_per_unit must be in {COUNTS_PER_UNIT_RANGE[0]:g}.."
                          f"{COUNTS_PER_UNIT_RANGE[1]:g}, got {counts!r}")  # fmt: skip
    offset = _number(f"{k}.offset", t.get("offset", d.offset))
    profile, settings = _profile_settings(k, i, {key: v for key, v in t.items()})
    axis = AxisConfig(
        name=_string(f"{k}.name", t.get("name", "xyzabcuvw"[i] if i < 9 else f"axis{i}")),
        node_id=settings.node_id,
        profile=profile,
        settings=settings,
        unit=_string(f"{k}.unit", t.get("unit", d.unit)),
        counts_per_unit=counts,
        invert=_boolean(f"{k}.invert", t.get("invert", d.invert)),
        offset=offset,
        vmax=_number(f"{k}.vmax", t.get("vmax", d.vmax), positive=True),
        amax=amax,
        dmax=_number(f"{k}.dmax", t.get("dmax", amax), positive=True),
        jmax=_number(f"{k}.jmax", t.get("jmax", d.jmax), positive=True),
        soft_limits=(lo, hi),
        following_error=_number(
            f"{k}.following_error", t.get("following_error", d.following_error), positive=True
        ),
        heartbeat_ms=_integer(
            f"{k}.heartbeat_ms", t.get("heartbeat_ms", d.heartbeat_ms), 10, 10_000
        ),
        position_window=None if t.get("position_window") is None else _number(
            f"{k}.position_window", t.get("position_window"), positive=True),
        position_window_ms=_number(f"{k}.position_window_ms",
                                   t.get("position_window_ms", d.position_window_ms),
                                   minimum=0.0),
        settle_s=_number(f"{k}.settle_s", t.get("settle_s", d.settle_s), positive=True),
        homing=_homing(f"{k}.homing", t.get("homing", {})),
        require_homing=_boolean(f"{k}.require_homing",
                                t.get("require_homing", d.require_homing)),
    )  # fmt: skip
    try:
        axis.limits  # noqa: B018 (the planner must be able to use them as a set)
    except PlanningError as err:
        raise ConfigError(f"{k} vmax/amax/dmax/jmax: {err}") from None
    if axis.window > axis.following_error:
        raise ConfigError(f"{k}.position_window {axis.window:g} {axis.unit} is larger than "
                          f"following_error {axis.following_error:g} {axis.unit}: a drive "
                          "that far off has faulted before it could arrive")  # fmt: skip
    if axis.settle_s > 3600 or axis.position_window_ms > 60_000:
        raise ConfigError(f"{k}.settle_s must be <= 3600 and position_window_ms <= 60000, got "
                          f"{axis.settle_s:g} and {axis.position_window_ms:g}")  # fmt: skip
    return axis


def _homing(key: str, raw: Any) -> HomingConfig:
    d = HomingConfig()
    speeds = ("speed_search", "speed_zero", "acceleration", "timeout_s")
    t = _table(key, raw, keys(HomingConfig))
    method = _integer(f"{key}.method", t.get("method", d.method), -128, 127)  # its profile's
    return HomingConfig(
        method=method,
        offset=_number(f"{key}.offset", t.get("offset", d.offset)),
        sequence=_integer(f"{key}.sequence", t.get("sequence", d.sequence), 0, 1000),
        **{n: _number(f"{key}.{n}", t.get(n, getattr(d, n)), positive=True) for n in speeds},
    )


def _simulator(raw: Any) -> SimulatorConfig:
    d = SimulatorConfig()
    numbers = ("kp", "kv", "velocity_bandwidth_hz", "accel_limit", "friction", "quick_stop_decel")
    counts = (
        "home_switch",
        "negative_limit",
        "positive_limit",
        "index_pulse_counts",
        "homing_travel_counts",
    )
    t = _table("simulator", raw, keys(SimulatorConfig))
    modes = t.get("drive_modes", list(d.drive_modes))
    if (not isinstance(modes, list) or not modes
            or any(m not in ("csp", "ip") for m in modes)):  # fmt: skip
        raise ConfigError(f'simulator.drive_modes must be a list of "csp" and "ip", got {modes!r}')
    values: dict[str, Any] = {
        name: _number(f"simulator.{name}", t.get(name, getattr(d, name)),
                      positive=name not in ("kv", "friction"), minimum=0.0)
        for name in numbers
    }  # fmt: skip
    return SimulatorConfig(
        enabled=_boolean("simulator.enabled", t.get("enabled", d.enabled)),
        premapped=_boolean("simulator.premapped", t.get("premapped", d.premapped)),
        left_powered=_boolean("simulator.left_powered", t.get("left_powered", d.left_powered)),
        drive_modes=tuple(dict.fromkeys(modes)),
        watchdog_periods=_integer(
            "simulator.watchdog_periods", t.get("watchdog_periods", d.watchdog_periods), 2, 1000
        ),
        odrive_encoder_rate_ms=_integer(
            "simulator.odrive_encoder_rate_ms",
            t.get("odrive_encoder_rate_ms", d.odrive_encoder_rate_ms),
            1,
            1000,
        ),
        odrive_watchdog_ms=_integer(
            "simulator.odrive_watchdog_ms",
            t.get("odrive_watchdog_ms", d.odrive_watchdog_ms),
            0,
            60_000,
        ),
        **{
            n: _integer(f"simulator.{n}", t.get(n, getattr(d, n)), -(2**31), 2**31 - 1)
            for n in counts
        },
        **values,
    )


def parse(raw: dict[str, Any], source: str = "<dict>") -> Config:
    """Validate a parsed TOML document into a Config."""
    known = {"bus", "loop", "service", "axis", "simulator"}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(f"unknown section [{unknown[0]}] (known: {', '.join(sorted(known))})")
    bus = _bus(raw.get("bus", {}))
    loop = _loop(raw.get("loop", {}))
    service = _service(raw.get("service", {}))
    simulator = _simulator(raw.get("simulator", {}))
    if "axis" not in raw and source != "<dict>":
        raise ConfigError("no [[axis]] table: a config file must define its axes (the built-in "
                          "default has one, `x` on node 1; copy it from config.toml)")  # fmt: skip
    axes_raw = raw.get("axis", [{}])
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigError(f"[[axis]] must be one or more tables, got {axes_raw!r}")
    axes = tuple(_axis(i, a) for i, a in enumerate(axes_raw))
    names = [a.name for a in axes]
    dupes = sorted({v for v in names if names.count(v) > 1})
    if dupes:
        raise ConfigError(f"axis.name must be unique, {dupes[0]!r} is used twice")
    for profile in {a.profile for a in axes}:  # a node id is an address within its protocol
        ids = [a.node_id for a in axes if a.profile == profile]
        twice = sorted({v for v in ids if ids.count(v) > 1})
        if twice:
            raise ConfigError(f"axis.node_id must be unique, {twice[0]!r} is used twice "
                              f"(profile {profile})")  # fmt: skip
    for i, a in enumerate(axes):  # what its drive's own wire can hold, by its profile
        registry.axis_check(a.profile)(axis_key(i, axes_raw[i]), a, loop)
    for a in axes:
        if a.node_id == bus.master_node_id:
            raise ConfigError(
                f"axis {a.name!r} node_id {a.node_id} is bus.master_node_id, the "
                "controller's own (its heartbeat): give one of them another id"
            )
    cfg = Config(bus, loop, service, axes, simulator, source)
    # axis.eds is read where it is used (bring-up, `motion check`): a file that does not fit
    # never blocks a read-only command.
    if cfg.simulator.enabled and cfg.bus.interface != "virtual":
        raise ConfigError(
            f'simulator.enabled = true needs bus.interface = "virtual" (got '
            f"{cfg.bus.interface!r}); on a real bus set simulator.enabled = false (or run "
            "`motion sim` on the bus as a separate process)"
        )
    return cfg


def find(explicit: str | None = None) -> Path | None:
    """The config file to use, by the documented search order; None for the built-in default."""
    if explicit:
        return Path(explicit)
    env = os.environ.get("MOTION_CONFIG")
    if env:
        return Path(env)
    for candidate in (Path("config.toml"), SYSTEM_CONFIG):
        if candidate.is_file():
            return candidate
    return None


def load(explicit: str | None = None) -> Config:
    """Find and load the configuration; ConfigError names the file and the problem."""
    path = find(explicit)
    if path is None:
        return Config()
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read config file {str(path)!r}: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    try:
        return parse(raw, str(path))
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
