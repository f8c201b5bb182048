"""The ODrive profile's own settings (``[axis.odrive]``), validated by the profile, and its
check of the axis's generic settings against what CAN Simple can carry.

An ODrive axis counts in turns: its ``counts_per_unit`` is turns per user unit.

>>> parse("axis[y].odrive", {"node_id": 3}).feedback_ms
10
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from controller.schema import keys, setting, settings_of
from controller.validate import ConfigError, choice, integer, number, table

if TYPE_CHECKING:
    from controller.config import AxisConfig, LoopConfig

FIRMWARES = ("0.5", "0.6")
INPUT_MODES = ("passthrough", "pos_filter")
VEL_FF_MAX = 32.767  # turns/s: Set_Input_Pos carries it as int16 x 0.001
FLOAT32_EPSILON = 2.0**-23


@dataclass(frozen=True)
class OdriveSettings:
    node_id: int = setting(
        0,
        "the axis's CAN node id, 0..63 (`axis0.config.can.node_id`); it "
        "uses ids node << 5 .. node << 5 | 31",
        shown="its place",
    )
    firmware: str = setting(
        "0.5",
        "the firmware generation: `0.5` (0.5.x) or `0.6` (Pro, S1, "
        "Micro: another heartbeat and Set_Absolute_Position)",
    )
    velocity_limit: float | None = setting(
        None,
        "the drive's own velocity limit, written at bring-up (Set_Limits)",
        "turns/s",
        shown="1.5 x vmax",
    )
    current_limit: float = setting(10.0, "the drive's current limit, written at bring-up", "A")
    input_mode: str = setting(
        "passthrough",
        "`passthrough`: each setpoint as it comes; `pos_filter`: the drive's own filter on top",
    )
    feedback_ms: int = setting(
        10, "how often the drive sends its encoder estimate (`encoder_rate_ms`)", "ms"
    )
    watchdog_ms: int = setting(
        0,
        "the drive's watchdog timeout (`axis.config.watchdog_timeout`) "
        "if it is on: the loop must feed it well within it",
        "ms",
        shown="0 (off)",
    )
    encoder_cpr: int = setting(
        8192,
        "encoder counts per turn (0.5.x homing sets the encoder's linear count)",
        "counts/turn",
    )


def of(axis: Any) -> OdriveSettings:
    """An axis config's ODrive settings."""
    return settings_of(axis, OdriveSettings)


def parse(key: str, raw: Any) -> OdriveSettings:
    t = table(key, raw, keys(OdriveSettings))
    d = OdriveSettings()
    limit = t.get("velocity_limit")
    return OdriveSettings(
        node_id=integer(f"{key}.node_id", t.get("node_id", d.node_id), 0, 63),
        firmware=choice(f"{key}.firmware", t.get("firmware", d.firmware), FIRMWARES),
        velocity_limit=None
        if limit is None
        else number(f"{key}.velocity_limit", limit, positive=True),
        current_limit=number(
            f"{key}.current_limit", t.get("current_limit", d.current_limit), positive=True
        ),
        input_mode=choice(f"{key}.input_mode", t.get("input_mode", d.input_mode), INPUT_MODES),
        feedback_ms=integer(f"{key}.feedback_ms", t.get("feedback_ms", d.feedback_ms), 1, 1000),
        watchdog_ms=integer(f"{key}.watchdog_ms", t.get("watchdog_ms", d.watchdog_ms), 0, 60_000),
        encoder_cpr=integer(f"{key}.encoder_cpr", t.get("encoder_cpr", d.encoder_cpr), 1, 2**24),
    )


def velocity_limit(axis: AxisConfig) -> float:
    """The drive's own velocity limit (turns/s): set, or 1.5 x the axis's vmax."""
    own = of(axis).velocity_limit
    return own if own is not None else 1.5 * axis.vmax * axis.counts_per_unit


def check_axis(key: str, axis: AxisConfig, loop: LoopConfig) -> None:
    """What CAN Simple can carry: the velocity feed-forward (int16 x 0.001 turns/s), a
    position in float32 turns fine enough for the position window over the soft limits, a
    loop period that feeds the drive's watchdog, a drive velocity limit above vmax."""
    s = of(axis)
    k = axis.counts_per_unit
    if axis.vmax * k > VEL_FF_MAX:
        raise ConfigError(
            f"{key}.vmax {axis.vmax:g} {axis.unit}/s is {axis.vmax * k:.6g} "
            f"turns/s at counts_per_unit {k:g} turns/{axis.unit}: more than "
            f"Set_Input_Pos's velocity feed-forward holds ({VEL_FF_MAX} turns/s)"
        )
    far_turns = max(abs(b - axis.offset) for b in axis.soft_limits) * k
    resolution = far_turns * FLOAT32_EPSILON
    if resolution > axis.window * k / 10:
        raise ConfigError(
            f"{key}.soft_limits {list(axis.soft_limits)} reach {far_turns:.6g} "
            f"turns, where a float32 position resolves only {resolution:.3g} "
            f"turns, coarser than a tenth of the position window "
            f"({axis.window:g} {axis.unit}): narrow the soft limits or move "
            "the offset"
        )
    if s.watchdog_ms and loop.period_ms * 3 > s.watchdog_ms:
        raise ConfigError(
            f"{key}.odrive.watchdog_ms {s.watchdog_ms} is less than three "
            f"loop periods ({loop.period_ms:g} ms): the drive would trip"
        )
    if velocity_limit(axis) < axis.vmax * k:
        raise ConfigError(
            f"{key}.odrive.velocity_limit {velocity_limit(axis):g} turns/s is "
            f"below vmax ({axis.vmax * k:.6g} turns/s): the drive would clip "
            "the motion the controller plans"
        )
    if not math.isfinite(far_turns):
        raise ConfigError(f"{key}.soft_limits are not finite in turns")
