"""Any python-can log (.asc, .blf, .log, .csv, .trc, ...) as one table of numpy arrays.

python-can's own readers parse the file (``can.LogReader`` picks one by the suffix); the
frames then become columns, so everything after this runs vectorized. Frames keep the
file's order (``index``): on a simulated clock many share a timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from controller.errors import InputError


class TraceError(InputError):
    """A trace that cannot be read, or holds nothing to check (exit 2)."""


@dataclass(frozen=True)
class FrameTable:
    t_s: np.ndarray  # float64, as recorded
    can_id: np.ndarray  # int64
    extended: np.ndarray  # bool
    length: np.ndarray  # int16: data bytes
    data: np.ndarray  # uint8, shape (n, 8); classic CAN (longer CAN FD frames are cut)
    usable: np.ndarray  # bool: a data frame (not remote, not an error frame)
    truncated: str | None = None  # why the file looks cut short (its writer never closed it)

    def __len__(self) -> int:
        return int(self.t_s.size)

    def select(self, can_id: int, length: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices of the 11-bit data frames with ``can_id`` and ``length`` bytes, indices of
        those with that id and another length: malformed)."""
        same_id = (self.can_id == can_id) & ~self.extended & self.usable
        good = same_id & (self.length == length)
        return np.flatnonzero(good), np.flatnonzero(same_id & ~good)

    def fields(self, rows: np.ndarray, dtype: np.dtype) -> np.ndarray:
        """The data of ``rows`` unpacked as the structured ``dtype`` (little-endian fields)."""
        raw = np.ascontiguousarray(self.data[rows, : dtype.itemsize])
        return raw.view(dtype).reshape(-1)


ASC_END = b"End TriggerBlock"  # python-can's ASCWriter (and Vector's) closes a log with it
BLF_HEADER = 144  # bytes; its file size field (at 16, u64) is written when the log closes


def truncation(path: Path) -> str | None:
    """Why the log at ``path`` looks cut short, or None: python-can's readers stop quietly at
    a partial last record, so a log whose writer was killed would read as complete. An .asc
    lacks its closing line, a .blf's header does not give its size, a line-based log (.log,
    .csv, .trc) ends mid-line."""
    size = path.stat().st_size
    with path.open("rb") as f:
        if path.suffix.lower() == ".blf":
            header = f.read(BLF_HEADER)
            written = int.from_bytes(header[16:24], "little") if len(header) >= 24 else 0
            if written != size:
                return f"the BLF header gives {written} bytes, the file has {size}"
            return None
        f.seek(max(0, size - 256))
        tail = f.read()
    if path.suffix.lower() == ".asc":
        lines = tail.rstrip().splitlines()
        if not lines or ASC_END not in lines[-1]:
            return "it does not end with 'End TriggerBlock'"
        return None
    if path.suffix.lower() in (".log", ".csv", ".trc") and not tail.endswith(b"\n"):
        return "its last line is cut off"
    return None


def read_frames(path: str | Path) -> FrameTable:
    """The frames of the log at ``path``; TraceError naming what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"trace {str(path)!r}: no such file")
    t, ids, ext, lengths, usable = [], [], [], [], []
    chunks: list[bytes] = []
    try:
        reader = can.LogReader(str(path))
    except Exception as err:  # an unknown suffix, a file python-can cannot open
        raise TraceError(f"trace {str(path)!r}: {err}") from None
    try:
        with reader:
            for msg in reader:
                t.append(msg.timestamp)
                ids.append(msg.arbitration_id)
                ext.append(msg.is_extended_id)
                data = bytes(msg.data)[:8]
                lengths.append(len(data))
                usable.append(not (msg.is_remote_frame or msg.is_error_frame))
                chunks.append(data.ljust(8, b"\0"))
    except Exception as err:  # a truncated or corrupt file: python-can's parsers raise
        raise TraceError(f"trace {str(path)!r} cannot be read past frame {len(t)}: "
                         f"{type(err).__name__}: {err}") from None  # fmt: skip
    if not t:
        raise TraceError(f"trace {str(path)!r} holds no frames")
    return FrameTable(
        truncated=truncation(path),
        t_s=np.asarray(t, dtype=float),
        can_id=np.asarray(ids, dtype=np.int64),
        extended=np.asarray(ext, dtype=bool),
        length=np.asarray(lengths, dtype=np.int16),
        data=np.frombuffer(b"".join(chunks), dtype=np.uint8).reshape(-1, 8),
        usable=np.asarray(usable, dtype=bool),
    )
