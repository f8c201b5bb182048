"""Which planner runs: the mypyc-compiled copy that setup.py builds, or the pure-Python source.

The compiled copy (``controller.trajectory._native``) is the same source compiled to C, about
three times faster; it is used only when every module of it is a compiled extension and was
built from the very source file beside it (each copy carries its source's SHA-256), so an
edited source never runs stale. ``MOTION_PURE_PYTHON=1`` chooses the pure source.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import os
from pathlib import Path
from types import ModuleType

# The modules setup.py compiles (the same list there).
COMPILED = ("poly", "roots", "shapes", "ranges", "profile", "solver", "planner", "sync")
_HERE = Path(__file__).resolve().parent


def source_digest(name: str) -> str:
    """The SHA-256 of the pure-Python source of module ``name`` beside this file."""
    return hashlib.sha256((_HERE / f"{name}.py").read_bytes()).hexdigest()


def compiled_modules() -> tuple[dict[str, ModuleType] | None, str]:
    """The compiled modules by name and "compiled (mypyc)", or None and why the pure-Python
    source runs instead."""
    if os.environ.get("MOTION_PURE_PYTHON"):
        return None, "pure Python (MOTION_PURE_PYTHON is set)"
    try:
        modules = {
            n: importlib.import_module(f"controller.trajectory._native.{n}") for n in COMPILED
        }
    except ImportError:
        return None, "pure Python (no compiled planner built: see setup.py)"
    for name, module in modules.items():
        path = str(getattr(module, "__file__", ""))
        if not path.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)):
            return None, f"pure Python (the compiled {name} did not build)"
        if getattr(module, "SOURCE_SHA256", None) != source_digest(name):
            return None, f"pure Python (the compiled {name} is older than {name}.py: reinstall)"
    return modules, "compiled (mypyc)"
