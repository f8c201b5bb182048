"""The seam between an axis and the protocol its drive speaks: a drive profile.

An axis thinks in user units and asks its drive for power in three words (``Power``). The
profile owns the rest: what bring-up reads and writes, which frames go out each cycle and
which come back, how a power request becomes the drive's own command, how a fault is reset,
what a quick stop is. CiA 402 cyclic synchronous position (``cia402_csp``) is the first
profile; the registry (``registry.py``) names them for ``axis.protocol``. Nothing here assumes
SYNC, COB-ID offsets or integer signals: the next profile (ODrive CAN Simple: id = node << 5 |
command, float32 signals, no SYNC) must fit behind the same two classes.

- ``BusProtocol``: what a profile needs once per bus for all its drives (CiA 402: SYNC, the
  master's heartbeat, the SDO client): its frames at the start and at the end of a cycle, and
  the received frames no drive's fast path took.
- ``DriveProtocol``: one drive: bring-up steps, power, setpoints out, feedback in.

"Counts" below are the drive's own position unit (``Scaling`` converts): int32 counts for CiA
402, whatever another profile's drive uses.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from enum import Enum
from typing import TYPE_CHECKING, Any, ClassVar

import can

from controller.faults import FaultKind

if TYPE_CHECKING:
    from controller.config import AxisConfig, Config
    from controller.drive.scaling import Scaling
    from controller.trace.frames import FrameTable
    from controller.trace.series import BusSeries

STEP_TIMEOUT_NS = 1_000_000_000  # each bring-up step must be confirmed within this
Steps = Generator[None, None, None]  # a sequence the cycle steps, one yield per cycle
# A feedback frame the runtime unpacks straight into a drive's Feedback, every cycle:
# (data length, unpack(data) -> values, apply(*values, now_ns)).
FastHandler = tuple[int, Callable[[bytes | bytearray], tuple], Callable[..., None]]
# Per-cycle load of the cyclic frames: (frame name, frames per cycle, data bytes each).
CyclicFrame = tuple[str, float, int]


def is_data_frame(msg: can.Message, length: int) -> bool:
    """An 11-bit data frame of ``length`` bytes: what a fast path may unpack as it is (the
    rest goes to ``BusProtocol.receive``, which names what is wrong)."""
    return (len(msg.data) == length and not msg.is_extended_id and not msg.is_remote_frame
            and not msg.is_error_frame)  # fmt: skip


class Power(Enum):
    """What the axis asks of the drive's power stage; the profile makes it the drive's own
    command, by the path the drive's state needs."""

    OFF = "OFF"  # no torque
    ENABLE = "ENABLE"  # up to following setpoints
    QUICK_STOP = "QUICK_STOP"  # the drive's own fastest stop (it may stay powered, standing)


class Received(Enum):
    HANDLED = "HANDLED"
    MALFORMED = "MALFORMED"  # a known id with the wrong length or content
    FOREIGN = "FOREIGN"  # not this profile's


class StartupError(Exception):
    """A bring-up or power step failed; ``kind`` says whether the drive answered at all."""

    def __init__(self, kind: FaultKind, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def wait_until(done: Callable[[], bool], now_ns: Callable[[], int],
               fail: Callable[[], StartupError],
               timeout_ns: int = STEP_TIMEOUT_NS) -> Steps:  # fmt: skip
    """Yield once per cycle until ``done()``; raise ``fail()`` after ``timeout_ns``."""
    deadline = now_ns() + timeout_ns
    while not done():
        if now_ns() > deadline:
            raise fail()
        yield


@dataclass
class Emergency:
    code: int
    register: int
    message: str
    at_ns: int


@dataclass
class Feedback:
    """What the master knows of one drive from its frames, in the drive's units. The profile
    keeps it current; the axis and its supervision read it."""

    position_counts: float | None = None  # (an int for drives that count in integers)
    velocity_counts: float = 0
    following_error_counts: float = 0  # as the drive reports it
    last_feedback_ns: int | None = None  # the cyclic position feedback, last received
    last_heartbeat_ns: int | None = None  # the drive's sign of life
    emergencies: list[Emergency] = field(default_factory=list)  # active ones, newest last
    emcy_count: int = 0  # every error report ever received: a new one is never missed
    last_emergency: Emergency | None = None  # kept after the drive clears it
    bad_feedback: str | None = None  # why the last feedback frame of the wrong shape was bad
    position_lost: bool = False  # the drive rebooted or its encoder failed (homing is gone)
    # The cyclic feedback stopped (supervision says when): what it said is no longer known.
    # A profile's fresh feedback clears it.
    stale: bool = False
    # The power stage, as the profile reads the drive's state: plain attributes (the cycle
    # tests them every time).
    following: bool = False  # it follows setpoints now
    powered: bool = False  # it may have torque
    faulted: bool = False
    state_name: str = "UNKNOWN"  # the drive's own name for its state, for status
    # The profile's names, for messages.
    following_state: ClassVar[str] = "the enabled state"
    feedback_frame: ClassVar[str] = "position feedback"
    report_prefix: ClassVar[str] = "EMCY"  # what the drive's own error reports are called
    # Its heartbeat says its power state (ODrive's axis state; CiA 402's says only NMT):
    # without position feedback it still confirms a switch-off.
    power_in_heartbeat: ClassVar[bool] = False
    report_digits: ClassVar[int] = 4  # hex digits of their code

    def describe_state(self) -> str:
        """The drive's state for a message, with what shows it."""
        return self.state_name

    def mark_stale(self) -> None:
        """The drive stopped reporting: its state is unknown and it follows nothing the
        controller could check. ``powered`` keeps its last value: a drive that was off
        cannot switch itself on, and one that was on may still have torque."""
        self.stale = True
        self.following = False
        self.state_name = "UNKNOWN"

    def emergency(self, code: int, register: int, message: str, now_ns: int) -> None:
        self.emcy_count += 1
        self.last_emergency = Emergency(code, register, message, now_ns)
        self.emergencies.append(self.last_emergency)
        del self.emergencies[:-16]


@dataclass
class Identity:
    """What bring-up learned of a drive before writing anything to it."""

    position_counts: float  # where the motor is
    device: dict[str, Any] = field(default_factory=dict)  # the profile's identification


class BusProtocol(ABC):
    """The part of a profile shared by all its drives on one bus."""

    def __init__(self, cfg: Config, axes: tuple[AxisConfig, ...]) -> None:
        self.cfg = cfg
        self.axes = axes

    @classmethod
    def cyclic_load(cls, cfg: Config, axes: tuple[AxisConfig, ...]) -> list[CyclicFrame]:
        """The periodic frames of the bus part itself (for the bus-load figure)."""
        return []

    @abstractmethod
    def leading_frames(self, now_ns: int) -> list[can.Message]:
        """First in the cycle, before any drive's (CiA 402: SYNC, the instant drives latch)."""

    @abstractmethod
    def trailing_frames(self, now_ns: int) -> list[can.Message]:
        """Last in the cycle, after the drives' (CiA 402: SDO segments, the heartbeat)."""

    @abstractmethod
    def receive(self, msg: can.Message, now_ns: int) -> Received:
        """A received frame no drive's fast path took."""

    @classmethod
    def decode_trace(cls, table: FrameTable, cfg: Config,
                     axes: tuple[AxisConfig, ...]) -> BusSeries:  # fmt: skip
        """A recorded trace of this profile's drives (``axes`` of ``cfg``) as series
        (`motion trace`)."""
        from controller.trace.frames import TraceError

        raise TraceError(f"{cls.__name__} cannot decode traces")

    def poll(self, now_ns: int) -> None:  # noqa: B027 (most profiles have nothing to time)
        """Once per cycle after receiving: time-outs of requests in flight."""

    def frame_ids(self) -> set[int]:
        """The ids the bus part itself uses (CiA 402: NMT, SYNC, the master's heartbeat)."""
        return set()


class DriveProtocol(ABC):
    """One drive on the bus, as its profile speaks to it."""

    bus_protocol: ClassVar[type[BusProtocol]]

    def __init__(self, cfg: AxisConfig, config: Config, bus: BusProtocol, scaling: Scaling,
                 now_ns: Callable[[], int]) -> None:  # fmt: skip
        self.cfg = cfg
        self.config = config
        self.scaling = scaling
        self.now_ns = now_ns
        self.power = Power.OFF  # the last request
        self.configured = False  # set up for cyclic operation (its setpoints may go out)
        # Called (by the profile) when its feedback frames change, say once bring-up has
        # worked out the drive's layout: the runtime then asks fast_feedback() again.
        self.on_layout: Callable[[], None] | None = None

    @classmethod
    @abstractmethod
    def cyclic_load(cls, cfg: AxisConfig, config: Config) -> list[CyclicFrame]:
        """The periodic frames to and from this drive (for the bus-load figure)."""

    @property
    @abstractmethod
    def feedback(self) -> Feedback: ...

    @property
    def feedback_period_ns(self) -> int | None:
        """How often the drive sends its position feedback, where it is not every cycle
        (it sends at its own rate): supervision allows it that long (None: every cycle)."""
        return None

    def frame_ids(self) -> set[int]:
        """Every 11-bit id this drive sends or receives (two axes sharing one is refused)."""
        return set(self.fast_feedback())

    # -- bring-up: sequences the cycle steps; StartupError on failure --------------------------

    @abstractmethod
    def identify(self) -> Generator[None, None, Identity]:
        """Who the drive is and where its motor is. Writes nothing that changes the drive."""

    @abstractmethod
    def configure(self) -> Steps:
        """Set the drive up for cyclic operation and start its cyclic exchange."""

    def homing_methods(self) -> Generator[None, None, tuple[int, ...] | None]:
        """The homing methods the drive lists (None: it does not say). Asked before a homing,
        so a method the drive lacks is refused with nothing changed."""
        return None
        yield  # a generator, like every sequence

    def home(self, method: int, speed_search: float, speed_zero: float, acceleration: float,
             offset: float, timeout_ns: int) -> Steps:  # fmt: skip
        """Home the drive by its own ``method`` (speeds and acceleration in user units, the
        home position reads ``offset``); StartupError(FaultKind.HOMING) if it cannot. The
        axis tracks the actual position meanwhile and enables again after."""
        raise StartupError(FaultKind.HOMING, f"{type(self).__name__} drives cannot home")
        yield  # a generator, like every sequence

    def prepare_enable(self) -> Steps:
        """Before the enable path: undo what a sequence left (CiA 402: homing's mode)."""
        yield from ()

    def release(self) -> Steps:
        """On an orderly exit, the drive switched off: undo what would fault it once the
        controller is gone (CiA 402: its watch on the master's heartbeat)."""
        yield from ()

    # -- power ---------------------------------------------------------------------------------

    @abstractmethod
    def request(self, power: Power) -> None:
        """Ask for ``power``; called every cycle while it matters (the path may take steps)."""

    def describe_power(self) -> str:
        """The last power command, for a message (CiA 402: the controlword)."""
        return f"power {self.power.value}"

    @abstractmethod
    def reset_fault(self) -> Steps:
        """Clear the drive's fault (StartupError if it stays faulted)."""

    # -- setpoints out --------------------------------------------------------------------------

    @property
    @abstractmethod
    def setpoint(self) -> tuple[float, float] | None:
        """The next setpoint in the drive's units, None before there is one."""

    @abstractmethod
    def command(self, position: float, velocity: float) -> None:
        """The next setpoint, in user units (InputError if the drive cannot represent it)."""

    @abstractmethod
    def hold(self) -> None:
        """Keep the last setpoint's position, at zero velocity."""

    @abstractmethod
    def track_actual(self) -> None:
        """The setpoint follows the drive's actual position (not commanding: no jump later)."""

    @abstractmethod
    def frames(self) -> list[can.Message]:
        """This cycle's frames to the drive (setpoint, power command, bring-up requests)."""

    @abstractmethod
    def fast_feedback(self) -> dict[int, FastHandler]:
        """The cyclic feedback frames by 11-bit id, unpacked straight into ``feedback`` (any
        other frame reaches ``BusProtocol.receive``)."""

    @abstractmethod
    def switch_off_directly(self, send: Callable[[can.Message], bool]) -> str | None:
        """The last resort when the cycle cannot run: ``send`` (True if it went out) the
        frame that takes the drive's torque away, if it may have torque or was last told to
        enable; returns what was sent, for the log, or None."""

    def cancel(self) -> None:  # noqa: B027 (a profile without requests has none to end)
        """End any request in flight (a sequence was replaced)."""

    def status(self) -> dict:
        """Protocol-specific status fields (CiA 402: the NMT state)."""
        return {}
