"""Expedited SDO (CiA 301): the command bytes, abort codes, and a non-blocking client.

The client keeps one transfer in flight per node; the control loop polls it every cycle, so
start-up never blocks the cycle. Values travel as an unsigned 32-bit field (``SDO_Data``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from controller.drive.wire import Wire

# Client command specifiers (byte 0 of the request) and server replies.
DOWNLOAD = {1: 0x2F, 2: 0x2B, 4: 0x23}  # expedited write of 1, 2 or 4 bytes
DOWNLOAD_OK = 0x60
UPLOAD = 0x40
UPLOAD_OK = {0x4F: 1, 0x4B: 2, 0x43: 4, 0x42: 4}  # size by reply; 0x42: size not indicated
ABORT = 0x80

ABORT_TEXT: dict[int, str] = {
    0x05040000: "SDO protocol timed out",
    0x05040001: "command specifier not valid or unknown",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter (download only)",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x08000000: "general error",
    0x08000022: "data cannot be transferred or stored because of the present device state",
}


def abort_text(code: int) -> str:
    return ABORT_TEXT.get(code, "unknown abort code")


def to_u32(value: int, size: int) -> int:
    """A signed or unsigned value of ``size`` bytes as the unsigned SDO data field."""
    bits = 8 * size
    if not -(1 << (bits - 1)) <= value < (1 << bits):
        raise ValueError(f"value {value} does not fit in {size} byte(s)")
    return value & ((1 << bits) - 1)


def from_u32(data: int, size: int, signed: bool) -> int:
    bits = 8 * size
    data &= (1 << bits) - 1
    if signed and data >= 1 << (bits - 1):
        data -= 1 << bits
    return data


class SdoError(Exception):
    """An SDO transfer failed: aborted by the drive or timed out."""


@dataclass
class Transfer:
    """One expedited transfer; ``done`` once answered, aborted or timed out."""

    node: int
    index: int
    subindex: int
    write: bool
    size: int
    value: int = 0
    signed: bool = False
    deadline_ns: int = 0
    done: bool = False
    timed_out: bool = False  # no reply at all (the drive may be absent), not a refusal
    abort_code: int | None = None  # the drive's reason, when it aborted
    error: str | None = None
    result: int | None = None
    request: can.Message | None = field(default=None, repr=False)

    def describe(self) -> str:
        what = "write" if self.write else "read"
        return f"SDO {what} 0x{self.index:04X}:{self.subindex:02X} on node {self.node}"


class SdoClient:
    """Expedited SDO client for several nodes; feed it responses, poll it for time-outs."""

    def __init__(self, wire: Wire, timeout_ns: int = 500_000_000) -> None:
        self.wire = wire
        self.timeout_ns = timeout_ns
        self.pending: dict[int, Transfer] = {}

    def write(self, node: int, index: int, subindex: int, value: int, size: int,
              now_ns: int) -> Transfer:  # fmt: skip
        if size not in DOWNLOAD:
            raise ValueError(f"expedited SDO writes 1, 2 or 4 bytes, not {size}")
        t = Transfer(node, index, subindex, True, size, value, deadline_ns=now_ns + self.timeout_ns)
        t.request = self.wire.encode("SDO_Request", node, SDO_Command=DOWNLOAD[size],
                                     SDO_Index=index, SDO_Subindex=subindex,
                                     SDO_Data=to_u32(value, size))  # fmt: skip
        return self._start(t)

    def read(self, node: int, index: int, subindex: int, now_ns: int,
             signed: bool = False) -> Transfer:  # fmt: skip
        t = Transfer(node, index, subindex, False, 4, signed=signed,
                     deadline_ns=now_ns + self.timeout_ns)  # fmt: skip
        t.request = self.wire.encode("SDO_Request", node, SDO_Command=UPLOAD, SDO_Index=index,
                                     SDO_Subindex=subindex, SDO_Data=0)  # fmt: skip
        return self._start(t)

    def _start(self, t: Transfer) -> Transfer:
        if t.node in self.pending:
            raise SdoError(f"{t.describe()}: another transfer is in flight")
        self.pending[t.node] = t
        return t

    def on_response(self, node: int, signals: dict[str, int]) -> None:
        t = self.pending.get(node)
        if t is None:
            return  # late or unsolicited: ignore
        if (signals["SDO_Index"], signals["SDO_Subindex"]) != (t.index, t.subindex):
            return
        cmd = signals["SDO_Command"]
        data = signals["SDO_Data"]
        if cmd == ABORT:
            t.abort_code = data
            t.error = f"{t.describe()} aborted: 0x{data:08X} {abort_text(data)}"
        elif t.write and cmd == DOWNLOAD_OK:
            t.result = t.value
        elif not t.write and cmd in UPLOAD_OK:
            t.result = from_u32(data, UPLOAD_OK[cmd], t.signed)
        else:
            t.error = f"{t.describe()}: unexpected reply 0x{cmd:02X}"
        t.done = True
        del self.pending[node]

    def cancel(self, node: int) -> None:
        """Forget the transfer in flight to ``node`` (its sequence was ended); a late reply
        is ignored."""
        self.pending.pop(node, None)

    def poll(self, now_ns: int) -> None:
        if not self.pending:  # every cycle, nearly always idle
            return
        for node, t in list(self.pending.items()):
            if now_ns >= t.deadline_ns:
                t.error = f"{t.describe()}: no reply within {self.timeout_ns / 1e6:.0f} ms"
                t.done = t.timed_out = True
                del self.pending[node]
