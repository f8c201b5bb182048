"""The drive-profile seam holds a profile unlike CiA 402: no SYNC, ids node << 5 | command,
float32 signals, its own axis states (the shape of ODrive's CAN Simple protocol).

The profile and its drive below are written against the seam only (``drive/profile.py``);
the axis, the runtime, the loop and the session are the product's own, unchanged. If any of
them assumed SYNC, COB-ID offsets, integer setpoints or CiA 402 states, these moves would
not run.
"""

from __future__ import annotations

import contextlib
import itertools
import struct
import tomllib
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass

import can
import pytest

from controller.axis import AxisState
from controller.clock import SimClock
from controller.config import AxisConfig, Config, ConfigError, parse
from controller.direct import LocalClient
from controller.drive import registry
from controller.drive.profile import (
    BusProtocol,
    CyclicFrame,
    DriveProtocol,
    FastHandler,
    Feedback,
    Identity,
    Power,
    Received,
    Steps,
)
from controller.drive.scaling import Scaling
from controller.machine import Machine
from controller.session import Session
from controller.validate import integer, table

HEARTBEAT, SET_AXIS_STATE, ENCODER, SET_INPUT_POS, CLEAR_ERRORS = 0x01, 0x07, 0x09, 0x0C, 0x18
IDLE, CLOSED_LOOP = 1, 8
STATE_NAMES = {IDLE: "IDLE", CLOSED_LOOP: "CLOSED_LOOP_CONTROL"}
_HEARTBEAT = struct.Struct("<IBxxx")  # axis error, axis state
_FLOATS = struct.Struct("<ff")  # encoder estimates: position (turns), velocity (turns/s)
_INPUT_POS = struct.Struct("<fhh")  # position (turns), velocity ff (0.001 turns/s), torque ff


def frame_id(node: int, command: int) -> int:
    return node << 5 | command


def frame(node: int, command: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id(node, command), data=data, is_extended_id=False)


class FloatFeedback(Feedback):
    feedback_frame = "encoder estimate"
    following_state = "CLOSED_LOOP_CONTROL"


class FloatBus(BusProtocol):
    """Nothing is shared on the bus: no SYNC, no master heartbeat."""

    def __init__(self, cfg: Config, axes: tuple[AxisConfig, ...]) -> None:
        super().__init__(cfg, axes)
        self.drives: dict[int, FloatDrive] = {}

    def leading_frames(self, now_ns: int) -> list[can.Message]:
        return []

    def trailing_frames(self, now_ns: int) -> list[can.Message]:
        return []

    def receive(self, msg: can.Message, now_ns: int) -> Received:
        drive = self.drives.get(msg.arbitration_id >> 5)
        if drive is None or msg.arbitration_id & 0x1F != HEARTBEAT or msg.is_extended_id:
            return Received.FOREIGN
        if len(msg.data) != _HEARTBEAT.size:
            return Received.MALFORMED
        drive.on_heartbeat(*_HEARTBEAT.unpack(msg.data), now_ns)
        return Received.HANDLED


class FloatDrive(DriveProtocol):
    bus_protocol = FloatBus

    def __init__(self, cfg: AxisConfig, config: Config, bus: BusProtocol, scaling: Scaling,
                 now_ns: Callable[[], int]) -> None:  # fmt: skip
        super().__init__(cfg, config, bus, scaling, now_ns)
        assert isinstance(bus, FloatBus)
        bus.drives[cfg.node_id] = self
        self.node = cfg.node_id
        self.fb = FloatFeedback()
        self.axis_state: int | None = None
        self.axis_error = 0
        self.requested_state: int | None = None
        self._pending: list[can.Message] = []
        self._setpoint: tuple[float, float] | None = None

    @classmethod
    def cyclic_load(cls, cfg: AxisConfig, config: Config) -> list[CyclicFrame]:
        return [("Set_Input_Pos", 1.0, 8), ("Encoder_Estimates", 1.0, 8)]

    @property
    def feedback(self) -> Feedback:
        return self.fb

    def on_heartbeat(self, error: int, state: int, now_ns: int) -> None:
        self.axis_error, self.axis_state = error, state
        fb = self.fb
        fb.last_heartbeat_ns = now_ns
        fb.following = state == CLOSED_LOOP and not error
        fb.powered = state == CLOSED_LOOP
        fb.faulted = bool(error)
        fb.state_name = STATE_NAMES.get(state, f"STATE_{state}")

    def on_encoder(self, position_turns: float, velocity_turns: float, now_ns: int) -> None:
        self.fb.position_counts = position_turns
        self.fb.velocity_counts = velocity_turns
        if self._setpoint is not None and self.fb.following:
            self.fb.following_error_counts = self._setpoint[0] - position_turns
        self.fb.last_feedback_ns = now_ns

    def identify(self) -> Generator[None, None, Identity]:
        while self.fb.position_counts is None or self.axis_state is None:
            yield
        return Identity(self.fb.position_counts, {"axis_state": self.axis_state})

    def configure(self) -> Steps:
        self.configured = True
        yield

    def request(self, power: Power) -> None:
        self.power = power
        want = CLOSED_LOOP if power is Power.ENABLE else IDLE  # no ramp of its own: idle
        if want != self.requested_state:
            self.requested_state = want
            self._pending.append(frame(self.node, SET_AXIS_STATE, struct.pack("<I", want)))

    def reset_fault(self) -> Steps:
        self.power = Power.OFF
        self._pending.append(frame(self.node, CLEAR_ERRORS, b""))
        while self.axis_error:
            yield

    @property
    def setpoint(self) -> tuple[float, float] | None:
        return self._setpoint

    def command(self, position: float, velocity: float) -> None:
        k = self.scaling.counts_per_unit
        self._setpoint = ((position - self.scaling.offset) * k, velocity * k)

    def hold(self) -> None:
        if self._setpoint is not None:
            self._setpoint = (self._setpoint[0], 0.0)

    def track_actual(self) -> None:
        if self.fb.position_counts is not None and self.configured:
            self._setpoint = (self.fb.position_counts, 0.0)

    def frames(self) -> list[can.Message]:
        out, self._pending = self._pending, []
        if self._setpoint is not None and self.configured:
            pos, vel = self._setpoint
            out.insert(0, frame(self.node, SET_INPUT_POS, _INPUT_POS.pack(pos, round(vel), 0)))
        return out

    def fast_feedback(self) -> dict[int, FastHandler]:
        return {frame_id(self.node, ENCODER): (_FLOATS.size, _FLOATS.unpack, self.on_encoder)}

    def switch_off_directly(self, send: Callable[[can.Message], bool]) -> str | None:
        if not self.fb.powered:
            return None
        send(frame(self.node, SET_AXIS_STATE, struct.pack("<I", IDLE)))
        return "axis state IDLE"


class FloatMotor:
    """The drive on the other end: follows Set_Input_Pos exactly in closed loop, sends its
    encoder estimate every time it is polled and its heartbeat every 100 ms."""

    def __init__(self, bus: can.BusABC, node: int) -> None:
        self.bus, self.node = bus, node
        self.state, self.error = IDLE, 0
        self.position = 0.0
        self.next_heartbeat_ns = 0
        self.received: list[tuple[int, bytes]] = []

    def poll(self, now_ns: int) -> None:
        while (msg := self.bus.recv(0.0)) is not None:
            if msg.arbitration_id >> 5 != self.node:
                continue
            command = msg.arbitration_id & 0x1F
            self.received.append((command, bytes(msg.data)))
            if command == SET_AXIS_STATE:
                (state,) = struct.unpack("<I", msg.data)
                self.state = state if not self.error else IDLE
            elif command == SET_INPUT_POS and self.state == CLOSED_LOOP:
                self.position = _INPUT_POS.unpack(msg.data)[0]
            elif command == CLEAR_ERRORS:
                self.error = 0
        self.bus.send(frame(self.node, ENCODER, _FLOATS.pack(self.position, 0.0)))
        if now_ns >= self.next_heartbeat_ns:
            self.next_heartbeat_ns = now_ns + 100_000_000
            self.bus.send(frame(self.node, HEARTBEAT, _HEARTBEAT.pack(self.error, self.state)))

    def trip(self, error: int) -> None:
        self.error, self.state = error, IDLE
        self.next_heartbeat_ns = 0  # say so at once


FLOAT_PROFILE = registry.Profile(drive=f"{__name__}:FloatDrive",
                                 settings=f"{__name__}:parse_settings")  # fmt: skip


@pytest.fixture
def float_profile(monkeypatch: pytest.MonkeyPatch, tmp_path_factory) -> None:
    """Installed as a third party's package would be: a distribution on the path whose entry
    point in ``motion.drive_profiles`` names its Profile; nothing in controller/ knows it."""
    site = tmp_path_factory.mktemp("site")
    info = site / "float_demo-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: float-demo\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{registry.ENTRY_POINT_GROUP}]\nfloat_demo = {__name__}:FLOAT_PROFILE\n"
    )
    monkeypatch.syspath_prepend(str(site))
    assert "float_demo" not in registry.PROFILES and "float_demo" in registry.known()


def _config(text: str) -> Config:
    head = '[bus]\ninterface = "virtual"\nchannel = "seam"\n[loop]\nperiod_ms = 2\n'
    return parse(tomllib.loads(head + text), "seam.toml")


FLOAT_AXIS = """
[[axis]]
name = "y"
profile = "float_demo"
counts_per_unit = 0.1  # turns per mm
vmax = 50
amax = 500
jmax = 5000
soft_limits = [-100, 100]

[axis.float_demo]
node_id = 2
"""


@dataclass(frozen=True)
class FloatSettings:
    node_id: int  # 0..63, as ODrive's (id = node << 5 | command)


def parse_settings(key: str, raw: dict) -> FloatSettings:
    """The float profile's own settings table, validated by it (the config knows no key of
    it; it passes the axis's place as node_id when the table gives none)."""
    t = table(key, raw, {"node_id"})
    return FloatSettings(node_id=integer(f"{key}.node_id", t["node_id"], 0, 63))


@contextlib.contextmanager
def _session(cfg: Config, motor_node: int = 2) -> Iterator[tuple[Session, FloatMotor, list]]:
    """A session on simulated time with the float32 motor answering in its cycle, and every
    frame the controller sent or received in ``sent``."""
    s = Session(cfg, clock=SimClock())
    motor_bus = can.Bus(interface="virtual", channel=cfg.bus.channel, receive_own_messages=False)
    motor = FloatMotor(motor_bus, motor_node)
    sent: list[can.Message] = []
    previous = s.runtime.after_send

    def after_send(now_ns: int) -> None:
        if previous is not None:
            previous(now_ns)
        motor.poll(now_ns)

    s.runtime.after_send = after_send
    s.runtime.trace = type("Rec", (can.Listener,), {"on_message_received":
                                                    lambda self, m: sent.append(m)})()  # fmt: skip
    try:
        yield s, motor, sent
    finally:
        s.close()
        motor_bus.shutdown()


def test_unknown_profile_is_refused_naming_the_known_ones() -> None:
    with pytest.raises(
        ConfigError,
        match=r"axis\[x\]\.profile: no drive profile 'ethercat' \("
        r"known: cia402",
    ):
        _config('[simulator]\nenabled = false\n[[axis]]\nname = "x"\nprofile = "ethercat"\n')


def test_a_profile_validates_its_own_settings(float_profile) -> None:
    """The float profile's table is its own: the config knows nothing of its keys."""
    with pytest.raises(ConfigError, match=r"axis\[y\]\.float_demo\.node_id must be in 0\.\.63"):
        _config('[[axis]]\nname = "x"\n' + FLOAT_AXIS.replace("node_id = 2", "node_id = 64"))
    with pytest.raises(ConfigError, match=r"unknown key axis\[y\]\.float_demo\.turbo"):
        _config('[[axis]]\nname = "x"\n' + FLOAT_AXIS + "turbo = true\n")
    with pytest.raises(ConfigError, match=r"axis\[y\]\.sdo_writes .* belongs in"):
        _config(
            '[[axis]]\nname = "x"\n'
            + FLOAT_AXIS.replace("[axis.float_demo]", "sdo_writes = []\n[axis.float_demo]")
        )


def test_a_float32_profile_without_sync_moves_stops_and_switches_off(float_profile) -> None:
    cfg = _config("[simulator]\nenabled = false\n" + FLOAT_AXIS)
    with _session(cfg) as (s, motor, sent):
        ax = s.axis("y")
        assert s.run_until(lambda: ax.state is AxisState.READY, 5.0), ax.faults
        assert ax.status()["state"] == "CLOSED_LOOP_CONTROL"
        seq = ax.move(42.5)
        assert s.run_until(lambda: ax.outcome(seq, 0) is not None, 10.0)
        assert ax.outcome(seq, 0) == "done" and not ax.faults
        assert motor.position == pytest.approx(4.25, abs=1e-6)  # float32 turns, not counts
        assert ax.position == pytest.approx(42.5, abs=1e-5)
        ids = {m.arbitration_id for m in sent if not m.is_rx}
        assert 0x080 not in ids  # no SYNC: this protocol has none
        assert ids <= {frame_id(2, SET_INPUT_POS), frame_id(2, SET_AXIS_STATE)}
        steps = [_INPUT_POS.unpack(d)[0] for c, d in motor.received if c == SET_INPUT_POS]
        assert max(abs(b - a) for a, b in itertools.pairwise(steps)) <= (
            50 * 0.1 * 0.002 * 1.001  # never faster than vmax, in turns per cycle
        )
        off = ax.disable()
        assert s.run_until(lambda: ax.outcome(off, 0) == "done", 5.0)
        assert motor.state == IDLE and ax.state is AxisState.DISABLED and ax.switched_off


def test_a_fault_of_the_float32_drive_stops_the_axis_and_reset_clears_it(float_profile) -> None:
    cfg = _config("[simulator]\nenabled = false\n" + FLOAT_AXIS)
    with _session(cfg) as (s, motor, _sent):
        ax = s.axis("y")
        assert s.run_until(lambda: ax.state is AxisState.READY, 5.0)
        seq = ax.move(80.0)
        assert s.run_until(lambda: ax.moving, 1.0)
        motor.trip(0x800)
        assert s.run_until(lambda: ax.state is AxisState.FAULT, 1.0)
        assert ax.outcome(seq, 0) == "fault"
        assert "drive fault (now IDLE)" in ax.faults[-1].message
        assert s.run_until(lambda: ax.switched_off, 2.0)
        ax.reset()
        assert s.run_until(lambda: ax.state is AxisState.READY, 5.0), ax.faults
        assert not ax.faults and motor.state == CLOSED_LOOP


def test_cia402_and_float32_axes_share_a_bus_and_a_coordinated_move(float_profile) -> None:
    cfg = _config('[[axis]]\nname = "x"\nnode_id = 1\n' + FLOAT_AXIS)
    with _session(cfg) as (s, motor, sent):
        with Machine(s) as m:
            m.start()
            result = LocalClient(s, m).follow(m.move_sync({"x": 20.0, "y": -10.0}))
            assert result["outcome"] == "done"
            report = result["report"]
            assert report["reached"] is True, report
            assert report["actual_position"] == pytest.approx({"x": 20.0, "y": -10.0}, abs=1e-3)
            assert s.axis("x").status()["state"] == "OPERATION_ENABLED"
            assert s.axis("y").status()["state"] == "CLOSED_LOOP_CONTROL"
        assert motor.state == IDLE  # the machine switched both off on the way out
        assert s.axis("x").switched_off and s.axis("y").switched_off
        assert any(m.arbitration_id == 0x080 for m in sent)  # the CiA 402 axis has its SYNC
