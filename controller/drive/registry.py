"""The drive profiles by name: ``axis.profile`` -> where its drive, its settings and its
simulator are, each imported only when used.

Like python-can's interface table: the config checks a name against this table, a profile's
settings table (``[axis.<profile>]``) is validated by the profile itself (as python-can
passes a backend its own options), and its drive module loads when an axis that speaks it
starts. Profiles of other packages join through the entry-point group
``motion.drive_profiles`` (each entry a ``Profile``), or ``register`` at run time, so a third
party adds one without editing this tree.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controller.drive.profile import DriveProtocol

ENTRY_POINT_GROUP = "motion.drive_profiles"
DEFAULT_PROFILE = "cia402"


@dataclass(frozen=True)
class Profile:
    """Where a profile's parts are: "module:attribute" each."""

    drive: str  # its DriveProtocol class
    settings: str  # parse(key, table) -> its settings (with .node_id), raising ConfigError
    simulator: str | None = None  # its virtual drive, for the embedded simulator (or none)
    # check(key, axis, loop): the axis's generic settings against what its drive can hold
    # (integer ranges, the period), raising ConfigError; or none
    check: str | None = None


PROFILES: dict[str, Profile] = {
    "cia402": Profile(
        drive="controller.drive.cia402_csp:Cia402Drive",
        settings="controller.drive.cia402_settings:parse",
        simulator="sim.drive:VirtualDrive",
        check="controller.drive.cia402_settings:check_axis",
    ),
    "odrive": Profile(
        drive="controller.drive.odrive:OdriveDrive",
        settings="controller.drive.odrive_settings:parse",
        simulator="sim.odrive:VirtualOdrive",
        check="controller.drive.odrive_settings:check_axis",
    ),
}


def register(name: str, profile: Profile) -> None:
    """Add (or replace) a profile by ``name``."""
    PROFILES[name] = profile
    _load.cache_clear()


def known() -> dict[str, Profile]:
    """Every profile: this tree's, and those of the entry-point group."""
    found = dict(PROFILES)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in found:
            found[ep.name] = ep.load()
    return found


def profile(name: str) -> Profile:
    """The profile registered as ``name`` (KeyError naming the known ones)."""
    profiles = PROFILES if name in PROFILES else known()
    try:
        return profiles[name]
    except KeyError:
        known_names = ", ".join(sorted(profiles))
        raise KeyError(f"no drive profile {name!r} (known: {known_names})") from None


@cache
def _load(path: str) -> Any:
    module_name, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def profile_class(name: str) -> type[DriveProtocol]:
    """The drive class of profile ``name``."""
    cls: type[DriveProtocol] = _load(profile(name).drive)
    return cls


def settings_parser(name: str) -> Callable[[str, dict], Any]:
    """The function validating profile ``name``'s settings table."""
    parse: Callable[[str, dict], Any] = _load(profile(name).settings)
    return parse


def simulator_class(name: str) -> Any | None:
    """The virtual drive of profile ``name`` (None: it has none)."""
    path = profile(name).simulator
    return None if path is None else _load(path)


def axis_check(name: str) -> Callable[[str, Any, Any], None]:
    """Profile ``name``'s check of an axis's generic settings (a no-op where it has none)."""
    path = profile(name).check
    check: Callable[[str, Any, Any], None] = (lambda *_: None) if path is None else _load(path)
    return check
