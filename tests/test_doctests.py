"""The examples in the docstrings run as written (a docstring's example that no longer works
is a wrong document)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import controller

MODULES = sorted(m.name for m in pkgutil.walk_packages(controller.__path__, "controller.")
                 if "._native" not in m.name)  # fmt: skip


@pytest.mark.parametrize("name", MODULES)
def test_the_docstring_examples_run(name: str) -> None:
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"
