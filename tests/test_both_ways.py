"""One command path (issue 29): every command run in direct mode and through motiond gives the
same output (numbers aside), the same `--json` keys and the same exit code."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import pytest

from tests.test_service import ROOT, Service, workdir

TWO_AXES = (
    (ROOT / "config.toml")
    .read_text()
    .replace("[simulator]", '[[axis]]\nname = "y"\nnode_id = 2\n\n[simulator]', 1)
)

COMMANDS = [
    (["move", "5", "--json"], 0),
    (["move", "2", "--relative", "--json"], 0),
    (["move", "x=3", "y=-2", "--json"], 0),
    (["move", "x=1", "y=1", "--sync", "time"], 0),
    (["jog", "10", "--for", "0.2", "--json"], 0),
    (["jog", "--axis", "y", "--for", "0.2", "--", "-5"], 0),
    (["home", "--json"], 0),
    (["scan", "--json"], 0),  # motiond scans beside its loop (it refused to before)
    (["move", "5000"], 2),  # beyond the soft limits: refused before the bus
    (["move", "10", "--vmax", "1e9"], 2),  # above the axis's own vmax
    (["move", "10", "--axis", "z"], 2),  # no such axis
]


@pytest.fixture(scope="module")
def both():
    d = workdir()
    svc = Service(d, config_text=TWO_AXES)
    direct = d / "direct.toml"  # the same axes, no service there, a bus of its own
    direct.write_text(svc.config.read_text().replace(str(svc.socket), str(d / "none.sock"))
                      .replace(svc.channel, svc.channel + "-direct"))  # fmt: skip
    yield svc, direct
    svc.stop()
    shutil.rmtree(d, ignore_errors=True)


def _run(config, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "controller.cli.main", "--config", str(config), *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60)


def _shape(text: str) -> str:
    """The output with every number made '#': what must be the same either way (the
    embedded simulator's own first word in direct mode aside: it is not the command's)."""
    lines = [
        ln for ln in text.splitlines() if not ln.startswith("warning: virtual drives start fresh")
    ]
    return re.sub(r"-?\d+(\.\d+)?(e[-+]?\d+)?", "#", "\n".join(lines))


def _keys(value: object) -> object:
    """The keys of a JSON value, nested (lists by their first element)."""
    if isinstance(value, dict):
        return {k: _keys(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_keys(value[0])] if value else []
    return None


@pytest.mark.parametrize(("args", "code"), COMMANDS, ids=[" ".join(a) for a, _ in COMMANDS])
def test_a_command_is_the_same_direct_and_through_motiond(both, args: list[str], code: int):
    svc, direct_config = both
    through = _run(svc.config, *args)
    direct = _run(direct_config, *args)
    assert through.returncode == direct.returncode == code, (through.stderr, direct.stderr)
    if "--json" in args and code == 0:
        assert _keys(json.loads(through.stdout)) == _keys(json.loads(direct.stdout))
    else:
        assert _shape(through.stdout) == _shape(direct.stdout)
    warning = "warning: --trace"  # the only difference allowed: said, not silent
    assert _shape(through.stderr.replace(warning, "")) == _shape(direct.stderr), (
        through.stderr, direct.stderr)  # fmt: skip
