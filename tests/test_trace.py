"""`motion trace`: traces the controller recorded on the simulator, and hand-built ones with a
fault at a known time, read back and checked as a user runs it (`main([...])`)."""

from __future__ import annotations

import itertools
import json
import struct
import tomllib
from pathlib import Path

import can
import pytest

from controller.cli.main import main
from controller.clock import SimClock
from controller.config import Config, parse
from controller.direct import LocalClient
from controller.machine import Machine
from controller.session import Session

_channels = itertools.count()
START_S = 1.0
PERIOD_S = 0.002
CPU = 1000.0  # counts per mm
AXIS = """
[[axis]]
name = "{name}"
node_id = {node}
counts_per_unit = 1000.0
vmax = 100.0
amax = 1000.0
jmax = 10000.0
following_error = 1.0
soft_limits = [-500.0, 500.0]
"""


def _config(tmp_path: Path, axes: int = 1) -> tuple[Path, Config]:
    text = (f'[bus]\ninterface = "virtual"\nchannel = "trace{next(_channels)}"\n'
            '[loop]\nperiod_ms = 2.0\nrealtime = "off"\n'
            + "".join(AXIS.format(name="xyz"[i], node=i + 1) for i in range(axes)))  # fmt: skip
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path, parse(tomllib.loads(text), str(path))


def _trace(path: Path, config: Path, *extra: str, capsys) -> tuple[int, dict]:
    code = main(["--config", str(config), "trace", str(path), "--json", *extra])
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip() else {}


def _record(cfg: Config, trace: Path, act) -> None:
    """Run ``act(session, machine)`` on simulated time with every frame written to ``trace``
    (the trace's first frame goes out at simulated time START_S)."""
    logger = can.Logger(str(trace))
    try:
        clock = SimClock(start_ns=round(START_S * 1e9))
        with Session(cfg, clock=clock, trace=logger) as s, Machine(s) as m:
            assert s.run_until(s.ready, 5.0)
            act(s, m)
    finally:
        logger.stop()


def _kinds(report: dict) -> set[str]:
    return {v["kind"] for v in report["violations"]}


# -- traces of the controller on the simulator ---------------------------------------------------


def test_a_clean_move_is_within_every_limit(tmp_path: Path, capsys) -> None:
    config, cfg = _config(tmp_path)
    trace = tmp_path / "move.blf"
    _record(cfg, trace, lambda s, m: LocalClient(s, m).follow(m.move("x", 50.0)))
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 0 and r["ok"] and r["violations"] == []
    (x,) = r["axes"]
    stream = x["setpoint_stream"]
    assert stream["velocity"]["max"] == pytest.approx(100.0, rel=1e-3)  # it cruised at vmax
    assert stream["acceleration"]["max_speeding_up"] == pytest.approx(1000.0, rel=0.02)
    assert stream["jerk"]["max"] <= 10000.0 + stream["jerk"]["quantization"]
    assert r["sync"]["period_median_ms"] == pytest.approx(2.0, abs=1e-3)
    assert x["following_error"]["drive"]["max"] < 1.0
    assert x["last_position"] == pytest.approx(50.0, abs=2e-3)
    assert [st["state"] for st in x["states"]][-1] == "READY_TO_SWITCH_ON"  # switched off
    assert "OPERATION_ENABLED" in [st["state"] for st in x["states"]]
    assert 0 < r["bus_load_percent"] < 100


def test_a_homing_that_re_references_the_axis_is_not_motion(tmp_path: Path, capsys) -> None:
    """Homing (mode 6) is the drive's own motion, and at its end the position jumps to the
    home offset; neither is the setpoint stream. A move, then a homing that makes where the
    axis stands read 7.5, then a move from there: within every limit."""
    config, cfg = _config(tmp_path)
    cfg = parse({**tomllib.loads(config.read_text()),
                 "axis": [{**tomllib.loads(config.read_text())["axis"][0],
                           "homing": {"method": 37, "offset": 7.5}}]}, str(config))  # fmt: skip
    trace = tmp_path / "home.asc"
    homed: list[float] = []

    def act(s: Session, m: Machine) -> None:
        c = LocalClient(s, m)
        c.follow(m.move("x", 50.0))
        assert c.call("home", axis="x")["axes"][0]["outcome"] == "done"
        homed.append(s.axis("x").position)
        c.follow(m.move("x", 20.0))

    _record(cfg, trace, act)
    assert homed[0] == pytest.approx(7.5, abs=1e-3)  # re-referenced: 42.5 mm in one step
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 0 and r["violations"] == [], r["violations"]
    (x,) = r["axes"]
    assert x["setpoint_stream"]["velocity"]["max"] == pytest.approx(100.0, rel=1e-3)
    assert x["last_position"] == pytest.approx(20.0, abs=2e-3)


def test_an_injected_stall_is_a_following_error_at_its_time(tmp_path: Path, capsys) -> None:
    config, cfg = _config(tmp_path)
    trace = tmp_path / "stall.asc"
    at: dict = {}

    def act(s: Session, m: Machine) -> None:
        ticket = m.move("x", 80.0)
        assert s.run_until(lambda: s.axis("x").cmd.p > 20.0, 5.0)
        at["t"] = s.clock.now_ns() / 1e9 - START_S  # the trace's own time
        assert s.sim is not None
        s.sim.inject("x", "stall")
        LocalClient(s, m).follow(ticket, 5.0)

    _record(cfg, trace, act)
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 3 and "following_error" in _kinds(r)
    fe = next(v for v in r["violations"] if v["kind"] == "following_error")
    assert at["t"] < fe["t_s"] < at["t"] + 0.1  # within 50 cycles of the stall
    assert fe["limit"] == 1.0 and fe["size"] > 1.0 and fe["unit"] == "mm"


def test_a_heartbeat_loss_is_caught_at_its_time(tmp_path: Path, capsys) -> None:
    config, cfg = _config(tmp_path)
    trace = tmp_path / "heartbeat.log"
    at: dict = {}

    def act(s: Session, m: Machine) -> None:
        s.run_until(lambda: False, 0.5)
        at["t"] = s.clock.now_ns() / 1e9 - START_S
        assert s.sim is not None
        s.sim.inject("x", "heartbeat_loss")
        s.run_until(lambda: False, 1.0)

    _record(cfg, trace, act)
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 3 and _kinds(r) == {"heartbeat_lost"}
    (lost,) = r["violations"]
    assert at["t"] - 0.1 <= lost["t_s"] <= at["t"]  # the last heartbeat before the silence
    assert lost["size"] > 0.3


def test_a_coordinated_move_gives_figures_for_every_axis(tmp_path: Path, capsys) -> None:
    config, cfg = _config(tmp_path, axes=2)
    trace = tmp_path / "xy.csv"
    _record(cfg, trace, lambda s, m: LocalClient(s, m).follow(m.move_sync({"x": 30.0, "y": -40.0})))
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 0, r["violations"]
    x, y = r["axes"]
    assert x["last_position"] == pytest.approx(30.0, abs=2e-3)
    assert y["last_position"] == pytest.approx(-40.0, abs=2e-3)
    # A straight line: y moves 4/3 as fast as x, and y is the one at vmax.
    vx, vy = x["setpoint_stream"]["velocity"]["max"], y["setpoint_stream"]["velocity"]["max"]
    assert vy == pytest.approx(100.0, rel=1e-3) and vx == pytest.approx(75.0, rel=2e-3)
    code, only_y = _trace(trace, config, "--axis", "y", capsys=capsys)
    assert code == 0 and [a["name"] for a in only_y["axes"]] == ["y"]


def test_the_text_report_and_the_plot(tmp_path: Path, capsys) -> None:
    config, cfg = _config(tmp_path)
    trace = tmp_path / "move.asc"
    _record(cfg, trace, lambda s, m: LocalClient(s, m).follow(m.move("x", 10.0)))
    plot = tmp_path / "move.png"
    assert main(["--config", str(config), "trace", str(trace), "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "ok: within every limit" in out and "axis x (node 1)" in out
    assert "OPERATION_ENABLED" in out and "NMT start node 1" in out
    assert plot.stat().st_size > 10_000 and plot.read_bytes()[:4] == b"\x89PNG"
    assert main(["--config", str(config), "trace", str(trace), "--plot", "x.txt"]) == 2


# -- hand-built traces: one fault each, at a known time ------------------------------------------


def _frame(t: float, can_id: int, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=can_id, data=data, is_extended_id=False)


def _write(path: Path, frames: list[can.Message]) -> Path:
    with can.Logger(str(path)) as logger:
        for f in frames:
            logger.on_message_received(f)
    return path


def _stream(positions: list[int], *, sync_gap_at: int | None = None, gap_s: float = 0.0,
            enabled_from: int = 0,
            actual: list[int] | None = None) -> list[can.Message]:  # fmt: skip
    """A CiA 402 master's cycle for node 1: SYNC, RPDO1 (target, no velocity offset), the
    drive's TPDO1 (statusword, actual = the target latched at the SYNC). The drive follows
    (statusword 0x0237) from cycle ``enabled_from``, before it 0x0233 (switched on)."""
    frames, t = [], 100.0
    latched = positions[0]
    for k, target in enumerate(positions):
        if k == sync_gap_at:
            t += gap_s
        t += PERIOD_S
        frames.append(_frame(t, 0x080, b""))
        word = 0x0237 if k >= enabled_from else 0x0233
        position = actual[k] if actual is not None else latched
        frames.append(_frame(t + 1e-5, 0x181, struct.pack("<Hi", word, position)))
        frames.append(_frame(t + 2e-5, 0x201, struct.pack("<ii", target, 0)))
        latched = target
        if k % 50 == 0:
            frames.append(_frame(t + 3e-5, 0x701, b"\x05"))
    return frames


def _ramp(n: int, step: int = 100) -> list[int]:
    """Positions of a gentle move: acceleration and jerk well inside the limits."""
    out, p, v = [], 0, 0
    for k in range(n):
        v = min(v + 1, step) if k < n // 2 else max(v - 1, 0)
        p += v
        out.append(p)
    return out


def test_a_one_cycle_step_is_caught_at_its_time(tmp_path: Path, capsys) -> None:
    config, _ = _config(tmp_path)
    positions = [0] * 100 + [10_000] * 100  # 10 mm in one 2 ms cycle, vmax 100 mm/s
    trace = _write(tmp_path / "step.asc", _stream(positions))
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 3
    step = next(v for v in r["violations"] if v["kind"] == "velocity")
    assert step["t_s"] == pytest.approx(100 * PERIOD_S, abs=1e-4)
    assert step["size"] == pytest.approx(10.0 / PERIOD_S) and step["samples"] == 1


def test_a_20_ms_sync_gap_is_caught_at_its_time(tmp_path: Path, capsys) -> None:
    config, _ = _config(tmp_path)
    trace = _write(tmp_path / "gap.log", _stream(_ramp(300), sync_gap_at=150, gap_s=0.018))
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 3 and _kinds(r) == {"sync_gap"}
    (gap,) = r["violations"]
    assert gap["size"] == pytest.approx(20.0, abs=0.01)  # 2 ms + 18 ms
    assert gap["t_s"] == pytest.approx(149 * PERIOD_S, abs=1e-4)
    assert r["sync"]["longest_gap_ms"] == pytest.approx(20.0, abs=0.01)
    code, r = _trace(trace, config, "--max-sync-gap-ms", "25", capsys=capsys)
    assert code == 0


def test_a_jump_at_enable_is_caught_at_its_time(tmp_path: Path, capsys) -> None:
    config, _ = _config(tmp_path)
    actual = [0] * 200
    positions = [0] * 50 + [5000] * 150  # the master asks for 5 mm away from where it stands
    frames = _stream(positions, enabled_from=60, actual=actual[:60] + [5000] * 140)
    trace = _write(tmp_path / "enable.asc", frames)
    code, r = _trace(trace, config, capsys=capsys)
    assert code == 3
    jump = next(v for v in r["violations"] if v["kind"] == "setpoint_jump_at_enable")
    assert jump["t_s"] == pytest.approx(60 * PERIOD_S, abs=1e-4)
    assert jump["size"] == pytest.approx(5.0)
    assert "velocity" not in _kinds(r)  # the step came while the drive did not follow


def test_a_gentle_hand_built_run_is_clean_in_every_format(tmp_path: Path, capsys) -> None:
    config, _ = _config(tmp_path)
    for suffix in ("asc", "blf", "log", "csv", "trc"):
        trace = _write(tmp_path / f"gentle.{suffix}", _stream(_ramp(300)))
        code, r = _trace(trace, config, capsys=capsys)
        assert code == 0, (suffix, r.get("violations"))
        assert r["axes"][0]["setpoints"] == 300, suffix


# -- what cannot be read --------------------------------------------------------------------------


def _error(config: Path, trace: Path, capsys) -> tuple[int, str]:
    code = main(["--config", str(config), "trace", str(trace)])
    return code, capsys.readouterr().err


def test_an_empty_a_truncated_and_a_foreign_trace_exit_2(tmp_path: Path, capsys) -> None:
    config, _ = _config(tmp_path)
    empty = tmp_path / "empty.asc"
    empty.write_text("")
    code, err = _error(config, empty, capsys)
    assert code == 2 and "holds no frames" in err
    # Cut mid-frame: python-can's .log reader raises (exit 2, naming where); its .blf and
    # .asc readers stop quietly at the last whole frame: what is there is checked, and the
    # cut is a violation of its own (a truncated trace is not "within every limit").
    for suffix, expect in (("log", 2), ("blf", 3), ("asc", 3)):
        whole = _write(tmp_path / f"whole.{suffix}", _stream(_ramp(2000)))
        cut = tmp_path / f"cut.{suffix}"
        cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2 + 7])
        code, err = _error(config, cut, capsys)
        assert code == expect and "Traceback" not in err, (suffix, err)
        if expect == 2:
            assert f"cut.{suffix}" in err and "cannot be read past frame" in err
        else:
            code, r = _trace(cut, config, capsys=capsys)
            assert not r["ok"] and _kinds(r) == {"truncated"}, (suffix, r["violations"])
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(b"LOGG" + bytes(range(256)) * 4)
    code, err = _error(config, garbage, capsys)
    assert code == 2 and "garbage.blf" in err
    foreign = _write(tmp_path / "foreign.asc",
                     [_frame(1.0 + k * 0.01, 0x123, b"\x01\x02") for k in range(50)])  # fmt: skip
    code, err = _error(config, foreign, capsys)
    assert code == 2 and "none of them the cyclic frames of node 1" in err
    code, err = _error(config, tmp_path / "missing.asc", capsys)
    assert code == 2 and "no such file" in err
    odd = tmp_path / "trace.xyz"
    odd.write_text("1 2 3")
    code, err = _error(config, odd, capsys)
    assert code == 2 and "trace.xyz" in err
