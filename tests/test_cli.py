"""The `motion` command line: real subprocesses, exit codes, output formats."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import can
import pytest

from controller.trajectory import IMPLEMENTATION

ROOT = Path(__file__).resolve().parents[1]


def motion(*args: str, cwd: Path = ROOT, env_extra: dict | None = None):
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run([sys.executable, "-m", "controller.cli.main", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, env=env)  # fmt: skip


def test_plan_outputs(tmp_path: Path) -> None:
    r = motion("plan", "10", "--vmax", "5", "--json")
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)
    assert plan["duration_s"] > 2.0 and plan["peak_velocity"] == pytest.approx(5.0)
    csv = tmp_path / "p.csv"
    png = tmp_path / "p.png"
    r = motion("plan", "10", "--from-velocity", "20", "--csv", str(csv), "--step", "0.01",
               "--plot", str(png))  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = csv.read_text().splitlines()
    assert rows[0] == "t,p,v,a,j" and float(rows[-1].split(",")[1]) == pytest.approx(10.0)
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "segment" in motion("plan", "3").stdout or "duration" in motion("plan", "3").stdout
    # A creep of 1e-7 units/s plans (about 3 years; refused past 1e7 s once).
    r = motion("plan", "10", "--vmax", "1e-7", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["duration_s"] == pytest.approx(1e8, rel=1e-3)


def test_real_move_on_the_embedded_simulator(tmp_path: Path) -> None:
    trace = tmp_path / "trace.asc"
    r = motion("move", "25", "--json", "--trace", str(trace))
    if r.returncode == 3 and "0x8250" in r.stderr:
        # A VM that pauses this process for > 200 ms trips the drive's SYNC watchdog, as it
        # would on a real drive; that was detected and reported. Once more, on a calm machine.
        r = motion("move", "25", "--json", "--trace", str(trace))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    for key in ("target", "final_position", "actual_position", "planned_duration_s", "cycles",
                "missed_deadlines", "lateness_us", "max_following_error", "faults"):  # fmt: skip
        assert key in report
    assert report["final_position"] == pytest.approx(25.0)
    assert report["actual_position"] == pytest.approx(25.0, abs=0.01)
    assert report["faults"] == []
    text = trace.read_text()
    assert " 201 " in text.replace("Rx", " ").replace("Tx", " ") or "201" in text
    assert "181" in text  # TPDO1 from the drive: both directions are recorded


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["move", "5000"], "outside the soft limits"),
        (["move", "nan"], "must be finite"),
        (["move", "inf"], "must be finite"),
        (["move", "abc"], "not a number"),
        (["move", "10", "--vmax", "1e9"], "exceeds the limit"),
        (["move", "10", "--vmax", "-1"], "must be > 0"),
        (["move", "10", "--axis", "q"], "no axis named"),
        (["jog", "1e6"], "exceeds vmax"),
        (["jog", "nan"], "must be finite"),
        (["jog", "5", "--for", "-1"], "must be > 0"),
        (["move", "10", "--jmax", "nan"], "must be finite"),
        (["move", "10", "--amax", "1e400"], "must be finite"),
        (["move", "5000", "--relative"], "cannot be reached"),
        (["move", "x=1", "x=2"], "twice"),
        (["move", "x=", "y=1"], "not a number"),
        (["move", "=1", "y=1"], "expected AXIS=TARGET"),
        (["move", "x=1", "--axis", "x"], "do not go together"),
        (["move", "10", "--trace", "/nonexistent/dir/t.asc"], "--trace"),
        (["plan", "1", "--jmax", "0"], "must be > 0"),
    ],
)
def test_bad_input_exits_2_and_sends_nothing(args, message, tmp_path: Path) -> None:
    trace = tmp_path / "t.asc"
    extra = ["--trace", str(trace)] if args[0] in ("move", "jog") and "--trace" not in args else []
    r = motion(*args, *extra)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert message in r.stderr
    assert not trace.exists() or "201" not in trace.read_text()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[loop]\nperiod_ms = 0\n", "loop.period_ms"),
        ("[loop]\nrealtime = 'maybe'\n", "loop.realtime"),
        ("[[axis]]\nvmax = -3\n", "axis[0].vmax"),
        ("[[axis]]\ncounts_per_unit = 'many'\n", "axis[0].counts_per_unit"),
        ("[[axis]]\nsoft_limits = [5, 1]\n", "soft_limits"),
        ("[[axis]]\nnode_id = 300\n", "axis[0].node_id"),
        ("[[axis]]\nname='a'\n[[axis]]\nname='a'\n", "unique"),
        ("[bus]\nbitrate = true\n", "bus.bitrate"),
        ("[nonsense]\n", "unknown section"),
        ("this is not toml", "not valid TOML"),
        ('[bus]\ninterface = ""\n', "bus.interface"),
        ("[loop]\ntpdo2_every = 0\n", "loop.tpdo2_every"),
        ("[loop]\nperiod_ms = nan\n", "loop.period_ms must be finite"),
        ('[[axis]]\nunit = ""\n', "axis[0].unit"),
        ('[[axis]]\ninvert = "yes"\n', "axis[0].invert"),
        ("[[axis]]\noffset = nan\n", "axis[0].offset must be finite"),
        ("[[axis]]\nheartbeat_ms = 0\n", "axis[0].heartbeat_ms"),
        ("[[axis]]\nfollowing_error = -1\n", "axis[0].following_error"),
        ("[[axis]]\njmax = inf\n", "axis[0].jmax must be finite"),
        ("[[axis]]\ndmax = 0\n", "axis[0].dmax"),
        ("[[axis]]\nspeed = 3\n", "unknown key axis[0].speed"),
        ("[[axis]]\nsdo_writes = [[1, 2]]\n", "axis[0].sdo_writes[0]"),
        ('[[axis]]\nnode_id = 1\n[[axis]]\nname = "y"\nnode_id = 1\n', "node_id must be unique"),
        ("[simulator]\nkp = -1\n", "simulator.kp"),
        ("[simulator]\nenabled = 1\n", "simulator.enabled"),
        ('[service]\nallowed_groups = "motion"\n', "service.allowed_groups"),
        ("[service]\nsocket = 3\n", "service.socket"),
        ("axis = 3\n", "[[axis]]"),
        # What bring-up could not write, refused at load (it once failed inside the cycle):
        ("[loop]\nperiod_ms = 0.333\n[[axis]]\n", "loop.period_ms 0.333 cannot be written"),
        ("[loop]\nperiod_ms = 0.2505\n[[axis]]\n", "loop.period_ms"),
        ("[[axis]]\nsdo_writes = [[0x2000, 0, 1, 300]]\n", "sdo_writes[0].value"),
        ("[[axis]]\nsdo_writes = [[0x2000, 0, 2, -40000]]\n", "sdo_writes[0].value"),
        ("[[axis]]\nsdo_writes = 5\n", "sdo_writes"),
        ("[bus]\nchannel = 'x'\n", "no [[axis]] table"),  # no silent built-in axis on node 1
        ("[bus]\ninterface = 'nonsense'\n[[axis]]\n", "not a python-can interface"),
        ("[bus]\ninterface = 'socketcan'\n[[axis]]\n", "simulator.enabled"),
        ("[[axis]]\ndmax = 1e-9\n", "axis[0] vmax/amax/dmax/jmax"),
        # Integers that reach the drive must fit its data types (issue 23, item 4):
        ("[[axis]]\ncounts_per_unit = 1e6\nvmax = 5000\n", "axis[0].vmax 5000 mm/s is 5e+09"),
        (
            "[[axis]]\ncounts_per_unit = 1e6\nfollowing_error = 3000\nsoft_limits = [-1, 1]\n",
            "0x6065",
        ),
        ("[[axis]]\n[axis.homing]\nspeed_search = 1e300\n", "0x6099:01 holds (4294967295)"),
        ("[[axis]]\n[axis.homing]\noffset = 1e7\n", "0x607C"),
        ("[[axis]]\ncounts_per_unit = 1e-300\n", "axis[0].counts_per_unit must be in"),
        ("[[axis]]\ncounts_per_unit = 1e-6\nvmax = 1e-3\n", "less than the drive can resolve"),
        ("[[axis]]\namax = 1e12\ndmax = 1.0\n", "axis[0] vmax/amax/dmax/jmax"),
    ],
)
def test_broken_config_exits_2_naming_the_key(text: str, message: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    r = motion("--config", str(path), "check")
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_config_search_order(tmp_path: Path) -> None:
    (tmp_path / "config.toml").write_text("[loop]\nperiod_ms = 1.0\n[[axis]]\n")
    r = motion("check", "--json", cwd=tmp_path, env_extra={"PYTHONPATH": str(ROOT)})
    assert json.loads(r.stdout)["loop"]["period_ms"] == 1.0
    assert json.loads(r.stdout)["planner"] == IMPLEMENTATION  # which planner runs (native.py)
    other = tmp_path / "env.toml"
    other.write_text("[loop]\nperiod_ms = 4.0\n[[axis]]\n")
    r = motion("check", "--json", cwd=tmp_path,
               env_extra={"PYTHONPATH": str(ROOT), "MOTION_CONFIG": str(other)})  # fmt: skip
    assert json.loads(r.stdout)["loop"]["period_ms"] == 4.0


def test_service_commands_without_a_service_exit_4(tmp_path: Path) -> None:
    config = tmp_path / "config.toml"
    config.write_text((ROOT / "config.toml").read_text().replace(
        "/run/motiond/motiond.sock", str(tmp_path / "none.sock")))  # fmt: skip
    for args in (["status"], ["stop"], ["enable"], ["inject", "emcy"]):
        r = motion("--config", str(config), *args)
        assert r.returncode == 4, (args, r.stderr)
        assert "needs motiond" in r.stderr
    # `reset` runs by itself: it clears what it finds (nothing here) and leaves them off.
    r = motion("--config", str(config), "reset", env_extra={"MOTION_STATE_DIR": str(tmp_path)})
    assert r.returncode == 0, r.stderr
    assert "DISABLED" in r.stdout and "fault" not in r.stdout


def test_sdo_writes_as_the_readme_shows_them(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[[axis]]\nsdo_writes = [[0x2000, 1, 2, -5], {index = 0x2001, value = 7}]\n")
    r = motion("--config", str(path), "check")
    assert r.returncode == 0, r.stderr
    from controller.config import load

    assert load(str(path)).axes[0].settings.sdo_writes == ((0x2000, 1, 2, -5), (0x2001, 0, 4, 7))


def test_the_readme_config_examples_load_as_shown() -> None:
    """Each ```toml block of the README is a config (or part of one) that loads as it reads."""
    from controller.config import parse

    blocks = re.findall(r"```toml\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert blocks
    profiles = set()
    for text in blocks:
        if "[[step]]" in text:  # a motion program: it parses, against two axes x and y
            from controller import program
            from tests.conftest import make_multi_config

            two = make_multi_config({"name": "x"}, {"name": "y", "cia402": {"node_id": 2}})
            prog = program.parse(tomllib.loads(text), two)
            assert len(prog.steps) == text.count("[[step]]")
            program.predict(prog, two, {"x": 0.0, "y": 0.0})  # and plans from the origin
            continue
        cfg = parse(tomllib.loads(text.replace("# ...", "")), "README.md")
        axis = cfg.axes[0]
        settings = axis.settings
        profiles.add(axis.profile)
        if axis.profile == "odrive":
            assert (settings.node_id, settings.firmware, settings.feedback_ms) == (3, "0.5", 10)
            assert axis.counts_per_unit == 0.1
            continue
        assert (settings.node_id, settings.mode, settings.expect) == (
            1,
            "auto",
            (("vendor_id", 0x9A),),
        )
        assert settings.sdo_writes == ((0x2000, 1, 2, -5), (0x2001, 0, 4, 7))
    assert profiles == {"cia402", "odrive"}


def test_scan_lists_the_embedded_drives_and_says_when_none_answers(tmp_path: Path) -> None:
    r = motion("scan", "--json")
    assert r.returncode == 0, r.stderr
    (node,) = json.loads(r.stdout)["nodes"]
    assert node["node_id"] == 1 and node["device_type"] == 0x00020192
    assert node["name"] == "virtual CiA 402 drive" and node["nmt_state"] == "PRE_OPERATIONAL"
    config = tmp_path / "c.toml"
    config.write_text("[bus]\nchannel = 'empty'\n[[axis]]\n[simulator]\nenabled = false\n")
    r = motion("--config", str(config), "scan")
    assert r.returncode == 4 and "no node answered" in r.stderr


@pytest.mark.parametrize(
    ("edit", "extra", "message"),
    [
        (None, "", None),  # the virtual drive's own EDS takes everything bring-up writes
        # An optional object it lacks is said, not refused (issue 24):
        (("[1016sub1]", "[1016sub9]"), "", "note: node 1 has no heartbeat consumer (0x1016)"),
        (("[6065]\nParameterName=Following error window\nObjectType=0x7\nDataType=0x0007\n"
          "AccessType=rw", "[6065]\nParameterName=Following error window\nObjectType=0x7\n"
          "DataType=0x0007\nAccessType=ro"), "", "0x6065:00 (Following error window) is "
                                                  "read-only"),
        (("LowLimit=-6", "LowLimit=-4"), "[loop]\nperiod_ms = 0.25\n", "takes -4..0; bring-up "
                                                                       "writes -5"),
        (("DataType=0x0007\nAccessType=rw\nDefaultValue=0x2710",
          "DataType=0x0006\nAccessType=rw\nDefaultValue=0x2710"), "", "is 2 bytes"),
    ],
)  # fmt: skip
def test_axis_eds_checks_what_bring_up_writes(edit, extra, message, tmp_path: Path) -> None:
    text = (ROOT / "sim" / "virtual_drive.eds").read_text()
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1], 1)
    (tmp_path / "drive.eds").write_text(text)
    config = tmp_path / "c.toml"
    config.write_text(f'{extra}[[axis]]\neds = "drive.eds"\n')  # relative to the config file
    r = motion("--config", str(config), "check")
    if message is None:
        assert r.returncode == 0, r.stderr
        assert "drive (drive.eds): mode 8 (cyclic synchronous position)" in r.stdout
    elif message.startswith("note:"):
        assert r.returncode == 0 and message in r.stdout, r.stdout + r.stderr
    else:  # every problem at once, each naming the file and the object
        assert r.returncode == 2 and "axis x: drive.eds: " in r.stderr, r.stderr
        assert message in r.stderr, r.stderr


def test_traces_mark_what_was_sent_and_on_which_channel(tmp_path: Path) -> None:
    for suffix in ("asc", "log"):
        trace = tmp_path / f"t.{suffix}"
        r = motion("move", "2", "--trace", str(trace))
        assert r.returncode == 0, r.stderr
        frames = list(can.LogReader(str(trace)))
        sent = [m for m in frames if m.arbitration_id == 0x201]  # RPDO1: ours
        received = [m for m in frames if m.arbitration_id == 0x181]  # TPDO1: the drive's
        assert sent and all(not m.is_rx for m in sent)
        assert received and all(m.is_rx for m in received)
        if suffix == "log":
            assert {m.channel for m in sent} == {m.channel for m in received} == {"motion0"}


def test_limit_messages_carry_their_units_and_motion_sim_says_what_virtual_means() -> None:
    r = motion("move", "3", "--jmax", "1e9")
    assert r.returncode == 2 and "jmax 1e+09 mm/s^3 exceeds the limit 10000 mm/s^3" in r.stderr
    r = motion("sim", "--for", "0.1")
    assert r.returncode == 0 and "reaches no other process" in r.stderr


def test_direct_mode_remembers_where_the_embedded_drive_stands(tmp_path: Path) -> None:
    env = {"MOTION_STATE_DIR": str(tmp_path / "state")}
    config = tmp_path / "c.toml"
    config.write_text((ROOT / "config.toml").read_text().replace('"motion0"', '"remember"'))
    r = motion("--config", str(config), "move", "50", env_extra=env)
    assert r.returncode == 0 and "start fresh at 0" in r.stderr, r.stderr
    r = motion("--config", str(config), "move", "10", "--relative", "--json", env_extra=env)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["final_position"] == pytest.approx(60.0)  # a motor does not forget
    assert "start fresh" not in r.stderr


def test_a_lock_file_left_by_root_does_not_stop_another_user() -> None:
    """A lock file root left behind (mode 0644) once made every other user's command an
    internal error: it is locked read-only now, and the command runs."""
    if os.geteuid() != 0:
        pytest.skip("needs root to leave the file and to fork a process as nobody")
    import tempfile

    from controller.buslock import BusLock
    from controller.config import parse
    from tests.conftest import as_nobody

    lock_dir = Path(tempfile.mkdtemp(prefix="motion-locks-"))  # nobody may reach it
    lock_dir.chmod(0o755)
    before = os.environ.get("MOTION_LOCK_DIR")
    os.environ["MOTION_LOCK_DIR"] = str(lock_dir)
    try:
        cfg = parse({"bus": {"channel": "left-by-root"}})
        BusLock(cfg, "root").release()  # the file stays, root's, 0644 after umask
        (lock_dir / "motion-virtual-left-by-root.lock").chmod(0o644)

        def take() -> str:
            BusLock(cfg, "nobody").release()
            return "locked"

        assert as_nobody(take) == "locked"
    finally:
        if before is None:
            del os.environ["MOTION_LOCK_DIR"]
        else:
            os.environ["MOTION_LOCK_DIR"] = before


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["plan", "60", "--csv", "{tmp}/p.csv", "--step", "1e-9"], "give --step 8e-07 or more"),
        (["plan", "10", "--csv", "/nonexistent/x.csv"], "'/nonexistent' does not exist"),
        (["plan", "10", "--plot", "/nonexistent/p.png"], "'/nonexistent' does not exist"),
        (["plan", "10", "--plot", "{tmp}/p.txt"], "give a .png, .svg or .pdf file"),
        (["plan", "10", "--csv", "{tmp}"], "is a directory"),
        (["plan", "10", "--step", "0.1"], "give --csv FILE too"),
        (["trace", "{tmp}/t.asc", "--plot", "/nonexistent/x.png"], "does not exist"),
    ],
)
def test_outputs_that_cannot_be_written_exit_2_before_any_work(args, message, tmp_path, capsys):
    """Checked before anything is computed or written: no half-written file, no memory
    exhausted by one option (a 1e-9 s step over 0.8 s once asked for 24 GB)."""
    from controller.cli.main import main

    (tmp_path / "t.asc").write_text("")
    code = main([a.replace("{tmp}", str(tmp_path)) for a in args])
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.asc"]  # nothing written


def test_plan_says_when_a_move_there_would_be_refused(capsys) -> None:
    from controller.cli.main import main

    assert main(["plan", "5000"]) == 0
    err = capsys.readouterr().err
    assert "outside the soft limits [-1000, 1000] of axis x" in err and "would be refused" in err
    assert main(["plan", "500"]) == 0 and "refused" not in capsys.readouterr().err


def test_plan_reports_the_exact_peaks() -> None:
    """Once a sampled 998 where the plan's own segments reach 1000."""
    plan = json.loads(motion("plan", "100", "--json").stdout)
    assert plan["peak_acceleration"] == pytest.approx(1000.0, rel=1e-12)
    assert plan["peak_velocity"] == pytest.approx(100.0, rel=1e-12)
    r = motion("plan", "1", "--vmax", "1e-300")
    assert r.returncode == 2 and "vmax" in r.stderr and len(r.stderr) < 300


def test_a_reader_that_goes_away_is_not_an_error() -> None:
    """`motion plan 60 --json | head -1`: the reader closes the pipe; quiet, as a Unix tool
    killed by SIGPIPE (exit 141), not an internal error."""
    cmd = [sys.executable, "-m", "controller.cli.main", "plan", "60", "--json"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == "", err


def test_a_missing_wire_format_is_named(tmp_path: Path, monkeypatch, capsys) -> None:
    from controller.cli.main import main
    from controller.drive import wire

    wire.database.cache_clear()
    monkeypatch.setattr(wire, "dbc_path", lambda: tmp_path / "cia402_csp.dbc")
    try:
        assert main(["check"]) == 2
        assert "cia402_csp.dbc is missing" in capsys.readouterr().err
    finally:
        monkeypatch.undo()
        wire.database.cache_clear()


def test_config_may_follow_the_subcommand(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[loop]\nperiod_ms = 4.0\n[[axis]]\n")
    before = motion("--config", str(config), "check", "--json")
    after = motion("check", "--json", "--config", str(config))
    assert before.returncode == after.returncode == 0, after.stderr
    assert json.loads(after.stdout)["loop"]["period_ms"] == 4.0
    assert json.loads(before.stdout) == json.loads(after.stdout)
