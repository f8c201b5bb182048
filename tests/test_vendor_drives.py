"""CiA 402 drives as their vendors ship them (issue 24): emulated from public vendor files nobody
here wrote (tests/data/SOURCES.md) on the canopen library's LocalNode (tests/foreign_drive.py),
each brought up as shipped and moved twice while it stays powered; and drives that misbehave:
one that keeps its old mode, one whose position never follows, one that refuses a write in
the middle of bring-up. Judged by what the drive holds and did, not by what was sent."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import can
import canopen
import pytest

from controller.clock import SimClock
from controller.config import parse
from controller.direct import LocalClient
from controller.errors import CommunicationError, DriveFault, MotionError
from controller.machine import Machine
from controller.session import Session
from controller.trace.analysis import analyse
from controller.trajectory import State, plan_move
from sim.runner import SimRunner
from tests.foreign_drive import CSP, IP, VENDOR_FILES, ForeignDrive
from tests.test_axis import Recorder
from tests.test_service import ROOT, Service, workdir

_channels = itertools.count()
# canopen's node answers from a thread of its own in this process, not within the cycle: on
# a loaded machine (the suite runs a test file per core) that thread stalled for more than
# three 5 ms cycles once, and for more than three 10 ms cycles once (a fresh-clone CI run),
# which the controller rightly judged lost feedback. A drive is its own hardware; here it
# shares two cores with the suite, so the cycle is long enough for that thread's stalls.
PERIOD_MS = 20.0
PDO_OBJECTS = range(0x1400, 0x1C00)


class Bench:
    """A vendor drive on its own virtual channel, and configs for the controller there."""

    def __init__(self, vendor: str, **quirks: object) -> None:
        self.channel = f"vendor-{vendor}-{next(_channels)}"
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.05  # (its thread ends this soon at disconnect)
        self.network.connect(interface="virtual", channel=self.channel,
                             receive_own_messages=False)  # fmt: skip
        self.path = VENDOR_FILES[vendor]
        self.drive = ForeignDrive(self.network, 1, self.path, position=5_000, **quirks)

    def config(self, eds: bool = True, **axis: object):
        table = {"name": "x", "node_id": 1, "heartbeat_ms": 100, **axis}
        if eds:
            table["eds"] = str(self.path)
        return parse({"bus": {"channel": self.channel},
                      "loop": {"realtime": "off", "period_ms": PERIOD_MS},
                      "simulator": {"enabled": False}, "axis": [table]})  # fmt: skip

    def move(self, cfg, target: float, trace: Path | None = None) -> dict:
        """One direct-mode command: bring up, enable, move, report, switch off, release
        (``trace``: every frame into that file, through can.Logger)."""
        logger = None if trace is None else can.Logger(str(trace))
        try:
            return self._move(cfg, target, logger)
        finally:
            if logger is not None:
                logger.stop()

    def _move(self, cfg, target: float, logger) -> dict:
        with Session(cfg, enable=False, trace=logger) as session, Machine(session) as machine:
            machine.start()
            c = LocalClient(session, machine)
            c.call("enable")
            result = c.follow(machine.move("x", target), 30.0)
            if result["outcome"] != "done":
                fault = result.get("fault") or {"message": result["outcome"]}
                err = CommunicationError if fault.get("communication") else DriveFault
                raise err(f"axis x: {fault['message']}")
            report = result["report"]
            report["notes"] = list(session.axis("x").drive.notes)  # type: ignore[attr-defined]
            return report

    def close(self) -> None:
        self.drive.close()
        self.network.disconnect()


@pytest.fixture
def bench(request):
    b = Bench(request.param)
    yield b
    b.close()


@pytest.mark.parametrize(("bench", "mode"), [("elmo", CSP), ("schunk", IP), ("technosoft", IP)],
                         indirect=["bench"])  # fmt: skip
def test_a_vendor_drive_comes_up_as_shipped_and_moves_twice(bench: Bench, mode: int) -> None:
    drive = bench.drive
    first = bench.move(bench.config(), 20.0)
    assert first["reached"] and first["outcome"] == "done", first
    assert drive.mode == mode and drive.position == 20_000  # the drive is there
    assert drive.controlwords[-1] == 0x06 and drive.state == "RTSO"  # switched off after
    written_before = len(drive.writes)
    # The drive stays powered: the second command finds it configured, and changes only
    # what the first took back on its way out (the watch on the master's heartbeat).
    second = bench.move(bench.config(), -3.5)
    assert second["reached"], second
    assert drive.position == -3_500
    rewritten = {(i, s) for i, s, _ in drive.writes[written_before:]}
    assert not {key for key in rewritten if key[0] in PDO_OBJECTS}, rewritten
    # (0x6060 is write-only on the Technosoft drive: what cannot be read is written.)
    assert rewritten <= {(0x1016, 1), (0x6040, 0), (0x6060, 0)}, rewritten
    if mode == IP:
        assert 0x1F in drive.controlwords  # interpolation enabled by controlword bit 4
        assert any("interpolated position" in n for n in first["notes"])


@pytest.mark.parametrize("bench", ["technosoft"], indirect=True)
def test_without_its_file_the_drive_is_learnt_over_sdo(bench: Bench) -> None:
    """No axis.eds: what the drive has (no 0x60B1, no 0x1016, PDO mappings of 1 and 2
    entries) is read from it, and the layout packed to fit."""
    report = bench.move(bench.config(eds=False), 12.0)
    assert report["reached"] and bench.drive.position == 12_000
    assert any("no heartbeat consumer (0x1016)" in n for n in report["notes"])
    assert any("takes no velocity offset" in n for n in report["notes"])
    d = bench.drive  # TPDO1 takes one entry: the statusword alone, the position in TPDO2
    assert [d._u32(0x1A00, k) for k in range(3)] == [1, 0x60410010, 0]
    assert [d._u32(0x1A01, k) for k in range(3)] == [2, 0x60640020, 0x606C0020]


@pytest.mark.parametrize("bench", ["elmo"], indirect=True)
def test_a_drive_that_keeps_its_old_mode_is_refused_and_left_off(bench: Bench) -> None:
    bench.drive.ignore_mode = True
    with pytest.raises(DriveFault, match=r"shows mode 0 \(0x6061\) after 0x6060 = 8"):
        bench.move(bench.config(), 20.0)
    assert 0x0F not in bench.drive.controlwords and bench.drive.position == 5_000
    assert bench.drive._u32(0x1016, 1) == 0  # its watch on us released: it will not fault


@pytest.mark.parametrize("bench", ["elmo"], indirect=True)
def test_a_drive_whose_position_never_follows_is_not_done(bench: Bench) -> None:
    """The issue's frozen drive gave `"reached": true`. Our own following error (setpoint -
    position actual) faults it within the limit, and it stops under control."""
    bench.drive.frozen = True
    with pytest.raises(DriveFault, match=r"following error .* \(setpoint - position actual\)"):
        bench.move(bench.config(), 20.0)
    assert bench.drive.position == 5_000 and bench.drive.controlwords[-1] == 0x06


@pytest.mark.parametrize("bench", ["schunk"], indirect=True)
def test_a_write_refused_mid_bring_up_leaves_nothing_half_done(bench: Bench) -> None:
    drive = bench.drive
    drive.abort_on[(0x6065, 0)] = 0x0800_0022
    before = {k: drive._u32(*k) for k in ((0x1400, 1), (0x1600, 0), (0x1600, 1), (0x1600, 2))}
    with pytest.raises(MotionError) as err:
        bench.move(bench.config(), 20.0)
    text = str(err.value)
    assert "0x6065:00" in text and "0x08000022" in text and "following error window" in text
    assert "present device state" in text  # the abort code's meaning, from CiA 301
    after = {k: drive._u32(*k) for k in before}
    assert after == before  # the PDOs as it found them
    assert drive._u32(0x1016, 1) == 0 and 0x0F not in drive.controlwords


@pytest.mark.parametrize("bench", ["technosoft"], indirect=True)
def test_a_trace_reads_back_in_the_layout_its_bring_up_mapped(bench: Bench, tmp_path: Path):
    """`motion trace` of a drive whose PDOs are packed (statusword alone in TPDO1, position
    and velocity in TPDO2, IP target): read in that layout, from the trace's own SDO
    downloads, and within every limit."""
    trace = tmp_path / "packed.asc"
    cfg = bench.config(eds=False)
    bench.move(cfg, 15.0, trace)
    # (in real time: a SYNC gap of a pause of the loaded machine, 98 ms once, is the
    # realtime tests' to judge; every other check of the trace stands)
    report = analyse(trace, cfg, max_sync_gap_s=0.5).summary
    assert report["ok"], report["violations"]
    (axis,) = report["axes"]
    # at least one setpoint and one feedback per cycle of the move (more: enable and settle)
    cycles = plan_move(State(5.0), 15.0, cfg.axes[0].limits).duration / (PERIOD_MS / 1e3)
    assert axis["setpoints"] >= cycles and axis["feedback"] >= cycles, (axis, cycles)
    assert axis["last_position"] == pytest.approx(15.0)
    assert axis["following_error"]["command_minus_actual"]["max"] < 1.0


@pytest.mark.parametrize("bench", ["elmo"], indirect=True)
def test_a_trace_of_a_drive_that_did_not_follow_is_not_ok(bench: Bench, tmp_path: Path):
    """The issue's trace: command - actual 7.6 mm read "ok" because only the drive's own
    0x60F4 was held to the limit. Now command - actual is too."""
    bench.drive.frozen = True
    trace = tmp_path / "frozen.asc"
    with pytest.raises(DriveFault):
        bench.move(bench.config(), 20.0, trace)
    report = analyse(trace, bench.config()).summary
    kinds = {(v["kind"], v["message"].split(" ")[2]) for v in report["violations"]}
    assert not report["ok"] and ("following_error", "(command") in kinds, kinds


def test_our_own_virtual_drive_left_powered_comes_up_again_and_again(tmp_path: Path) -> None:
    """The project's virtual drive as `motion sim` runs it (one drive, many commands) and as a
    drive left powered by an earlier run: every command works, and the feedback it waits for
    is fresh (a TPDO from before configuration does not count)."""
    channel = f"left-powered-{next(_channels)}"
    cfg = parse({"bus": {"channel": channel}, "loop": {"realtime": "off"},
                 "simulator": {"enabled": False, "left_powered": True}})  # fmt: skip
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    runner = SimRunner(drive_bus, cfg)  # stays up between the commands
    clock = SimClock()
    clock.peers.append(runner.poll)
    try:
        for target in (10.0, -4.0, 7.5):
            rec = Recorder()
            with Session(cfg, clock=clock, trace=rec, enable=False) as s, Machine(s) as m:
                m.start()
                c = LocalClient(s, m)
                c.call("enable")
                result = c.follow(m.move("x", target), 30.0)
                assert result["outcome"] == "done" and result["report"]["reached"]
            nmt_start = next(i for i, msg in enumerate(rec.frames)
                             if msg.arbitration_id == 0 and msg.data[0] == 0x01)  # fmt: skip
            first_pdo = next(i for i, msg in enumerate(rec.frames)
                             if msg.arbitration_id in (0x201, 0x301) and not msg.is_rx)  # fmt: skip
            assert nmt_start < first_pdo  # NMT start before any PDO
        assert runner.drives["x"].position_counts == 7_500
    finally:
        drive_bus.shutdown()


def test_motiond_restarted_against_a_drive_left_powered_enables_and_moves() -> None:
    """The issue's `motiond` first `enable` after a restart: against a drive an earlier run
    left configured and operational, enable and move work, every time it starts."""
    d = workdir()
    text = (ROOT / "config.toml").read_text() + "\n"
    text = text.replace("[simulator]\n", "[simulator]\nleft_powered = true\n")
    assert "left_powered = true" in text
    try:
        for target in ("7", "-3"):
            svc = Service(d, config_text=text)  # enables (`motion enable`) once it is up
            try:
                r = svc.motion("move", target, "--json")
                assert r.returncode == 0, r.stderr
                assert json.loads(r.stdout)["reached"] is True
            finally:
                code, err = svc.stop()
            assert code == 0, err
    finally:
        shutil.rmtree(d, ignore_errors=True)
