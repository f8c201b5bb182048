"""The README is the user's guide: what it says must be what the program does. Its Quick
start is two commands (CI runs the second), its configuration reference is the schema's own,
and its command table names every option the commands take."""

from __future__ import annotations

import re
from pathlib import Path

from controller.cli.main import build_parser
from controller.config_reference import markdown

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = README.index(f"\n## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start:end]


def test_the_quick_start_is_two_commands_and_ci_runs_the_second() -> None:
    blocks = re.findall(r"```sh\n(.*?)```", _section("Quick start"), re.S)
    assert len(blocks) == 1
    lines = blocks[0].strip().splitlines()
    assert len(lines) == 2 and lines[0].endswith("motion move 100")
    assert lines[1] in (ROOT / ".ci" / "run").read_text()


def test_the_configuration_reference_is_the_schemas() -> None:
    found = re.search(r"<!-- config-reference:start -->\n(.*?)<!-- config-reference:end -->",
                      README, re.S)  # fmt: skip
    assert found is not None
    assert found.group(1) == markdown(), "run: python -m controller.config_reference"


def test_every_option_of_every_command_is_in_the_command_table() -> None:
    table = _section("Commands")
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = []
    for name, parser in sub.choices.items():
        shown = "motiond" if name == "serve" else f"motion {name}"
        assert f"`{shown}" in table or f"/ `{name}`" in table or f"/ {name}" in table, name
        for action in parser._actions:
            for option in action.option_strings:
                if option.startswith("--") and option not in ("--help",) and option not in table:
                    missing.append(f"{name} {option}")
    assert not missing, missing
