"""Where the embedded virtual drives' motors stood when the last command ended, kept between
commands: a motor does not forget where it is, so `motion move 50` then `motion move 10
--relative` ends at 60.

One small JSON file per bus channel, in ``$MOTION_STATE_DIR`` (else
``$XDG_STATE_HOME/motion``, else ``~/.local/state/motion``): ``{"<node>": counts}`` and, for
drives that were homed, ``"origins": {"<node>": counts}`` (where the homed frame's 0 is in
the frame of the switches; a real drive keeps its homed position while powered). A missing
or unreadable file means drives that start fresh at 0 (and the log says so); a file that
cannot be written is logged, never fatal.
"""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

log = logging.getLogger(__name__)


def state_dir() -> Path:
    explicit = os.environ.get("MOTION_STATE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "motion"


def state_path(channel: str) -> Path:
    return state_dir() / f"virtual-drives-{re.sub(r'[^A-Za-z0-9_.-]', '_', channel)}.json"


def load(channel: str) -> dict[str, int]:
    """drive (``runner.state_key``) -> position counts where the drives stood; empty when
    they start fresh."""
    path = state_path(channel)
    try:
        raw = json.loads(path.read_text())
        positions = {str(key): int(counts) for key, counts in raw.items() if key != "origins"}
    except FileNotFoundError:
        log.warning("virtual drives start fresh at 0 counts (no saved state in %s)", path)
        return {}
    except (OSError, ValueError, TypeError, AttributeError) as err:
        log.warning("virtual drives start fresh at 0 counts (%s unreadable: %s)", path, err)
        return {}
    return positions


def load_origins(channel: str) -> dict[str, float]:
    """drive -> the homed frame's origin, for the drives that were homed (see the module)."""
    try:
        raw = json.loads(state_path(channel).read_text())
        return {str(key): float(o) for key, o in raw.get("origins", {}).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


def save(channel: str, positions: dict[str, int], origins: dict[str, float] | None = None) -> None:
    path = state_path(channel)
    data: dict = {str(n): c for n, c in sorted(positions.items())}
    if origins:
        data["origins"] = {str(n): o for n, o in sorted(origins.items()) if o}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(path)  # atomic: a crash mid-write leaves the old state
    except OSError as err:
        log.warning("could not save the virtual drives' positions to %s: %s", path, err)
