"""What a drive profile makes of a trace: per axis, the setpoint stream, the feedback and the
events, in the drive's units, ready for the checks (profile-independent from here on).

Every series keeps each frame's ``index`` in the file beside its time: the order in which
frames went by decides which setpoint a feedback answers, even where timestamps tie.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_EMPTY_F = np.zeros(0)
_EMPTY_I = np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class Event:
    t_s: float
    kind: str  # "state", "emcy", "nmt", "heartbeat", "controlword"
    text: str
    error: bool = False  # a drive error report (EMCY other than "error reset")


@dataclass
class AxisSeries:
    name: str
    node: int
    setpoint_t: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    setpoint_index: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    setpoint_counts: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    setpoint_velocity: np.ndarray | None = None  # counts/s, if the stream carries it
    actual_t: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    actual_index: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    actual_counts: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    following: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    drive_error_t: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    drive_error_index: np.ndarray = field(default_factory=lambda: _EMPTY_I)
    drive_error_counts: np.ndarray = field(default_factory=lambda: _EMPTY_F)  # its own
    actual_velocity: np.ndarray = field(default_factory=lambda: _EMPTY_F)  # at drive_error_t
    heartbeat_t: np.ndarray = field(default_factory=lambda: _EMPTY_F)
    # From when the drive's heartbeat is due (CiA 402: its NMT start; a drive's producer time
    # is often set at bring-up); None: from the start of the trace.
    heartbeat_due_t: float | None = None
    states: list[tuple[float, str]] = field(default_factory=list)  # (t, state name) changes
    # What one step of the drive's position and velocity is (the quantization the checks
    # allow): one count and one count/s for integer drives, less for float ones.
    position_step: float = 1.0
    velocity_step: float = 1.0
    # Where the drive says whether it follows, if not with its position (ODrive: in its
    # heartbeat): the frames' indices and what each said. None: ``following`` is it.
    state_index: np.ndarray | None = None
    state_following: np.ndarray | None = None

    def follow_timeline(self) -> tuple[np.ndarray, np.ndarray]:
        """(frame indices, following) of the drive's reports of its state."""
        if self.state_index is not None and self.state_following is not None:
            return self.state_index, self.state_following
        return self.actual_index, self.following

    events: list[Event] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return int(self.setpoint_t.size + self.actual_t.size + self.heartbeat_t.size)


@dataclass
class BusSeries:
    cycle_t: np.ndarray  # the cycle's clock frames (CiA 402: SYNC), empty if it has none
    cycle_index: np.ndarray
    axes: dict[str, AxisSeries]
    known: int  # frames the profile decoded
    malformed: int  # frames with a known id and the wrong length
    events: list[Event] = field(default_factory=list)  # bus-wide (NMT to all nodes)
