"""The drive profiles by name: ``axis.protocol`` -> (module, class), imported only when used.

Like python-can's interface table: the config checks a name against this table without
importing anything, and a profile's module loads when an axis that speaks it starts.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controller.drive.profile import DriveProtocol

PROFILES: dict[str, tuple[str, str]] = {
    "cia402": ("controller.drive.cia402_csp", "Cia402Drive"),  # CiA 402 cyclic sync. position
}
DEFAULT_PROFILE = "cia402"


def profile_class(name: str) -> type[DriveProtocol]:
    """The drive profile registered as ``name`` (KeyError naming the known ones)."""
    try:
        module_name, class_name = PROFILES[name]
    except KeyError:
        known = ", ".join(sorted(PROFILES))
        raise KeyError(f"no drive profile {name!r} (known: {known})") from None
    cls: type[DriveProtocol] = getattr(importlib.import_module(module_name), class_name)
    return cls
