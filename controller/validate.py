"""Validating configuration values, one rule each: every message names the key and the value.

The config (``config.py``) and each drive profile's own settings table use these, so a key
of either is refused the same way.

>>> number("axis.vmax", -3, positive=True)
Traceback (most recent call last):
    ...
controller.validate.ConfigError: axis.vmax must be > 0, got -3
"""

from __future__ import annotations

import math
from typing import Any


class ConfigError(ValueError):
    """The configuration is invalid; the message names the key and the value."""


def finite(value: Any) -> float | None:
    """``value`` as a finite float, or None if it is not a number (a bool is not) or not
    finite: the one test of "a number" that the config, the API and the CLI share."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number_ = float(value)
    except OverflowError:  # an int too large for a float
        return None
    return number_ if math.isfinite(number_) else None


def number(key: str, value: Any, *, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} must be a number, got {value!r}")
    got = finite(value)
    if got is None:
        raise ConfigError(f"{key} must be finite, got {value!r}")
    if positive and got <= 0:
        raise ConfigError(f"{key} must be > 0, got {value!r}")
    if minimum is not None and got < minimum:
        raise ConfigError(f"{key} must be >= {minimum:g}, got {value!r}")
    return got


def integer(key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{key} must be in {lo}..{hi}, got {value!r}")
    return value


def string(key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{key} must be a non-empty string, got {value!r}")
    return value


def boolean(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


def choice(key: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"{key} must be one of {', '.join(map(repr, choices))}, got {value!r}")
    return value


def table(key: str, value: Any, known: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"[{key}] must be a table, got {value!r}")
    unknown = sorted(set(value) - known)
    if unknown:
        raise ConfigError(f"unknown key {key}.{unknown[0]} (known: {', '.join(sorted(known))})")
    return value
