"""SDO (CiA 301): the command bytes, abort codes, and a non-blocking client.

The client keeps one transfer in flight per node; the control loop polls it every cycle, so
start-up never blocks the cycle. Expedited transfers carry up to 4 bytes in ``SDO_Data``;
longer ones (a device name) go in 7-byte segments. On a protocol error or a time-out the
client aborts the transfer, telling the server why.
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

# Every SDO abort code of CiA 301 (7.2.4.3.17), in its words.
ABORT_TEXT: dict[int, str] = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x05040002: "invalid block size (block mode only)",
    0x05040003: "invalid sequence number (block mode only)",
    0x05040004: "CRC error (block mode only)",
    0x05040005: "out of memory",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed the PDO length",
    0x06040043: "general parameter incompatibility",
    0x06040047: "general internal incompatibility in the device",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06070012: "data type does not match, length of service parameter too high",
    0x06070013: "data type does not match, length of service parameter too low",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter (download only)",
    0x06090031: "value of parameter written too high (download only)",
    0x06090032: "value of parameter written too low (download only)",
    0x06090036: "maximum value is less than minimum value",
    0x060A0023: "resource not available: SDO connection",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred or stored to the application because of local control",
    0x08000022: "data cannot be transferred or stored to the application because of the present "
    "device state",
    0x08000023: "object dictionary dynamic generation fails or no object dictionary is present",
    0x08000024: "no data available",
}


def abort_text(code: int) -> str:
    return ABORT_TEXT.get(code, "an abort code CiA 301 does not define (the vendor's own)")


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
    """One transfer, expedited or segmented; ``done`` once answered, aborted or timed out.
    A read's ``result`` is its value as an integer; ``data`` holds the bytes read."""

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
    data: bytes = b""
    request: can.Message | None = field(default=None, repr=False)
    segments: bytes | None = field(default=None, repr=False)  # a download's bytes still to go
    segmented: bool = False  # past the initiation: what comes now are segments
    toggle: int = 0

    def describe(self) -> str:
        what = "write" if self.write else "read"
        return f"SDO {what} 0x{self.index:04X}:{self.subindex:02X} on node {self.node}"


# Abort codes the client sends (CiA 301).
ABORT_TIMEOUT = 0x0504_0000
ABORT_TOGGLE = 0x0503_0000
ABORT_COMMAND = 0x0504_0001


class SdoClient:
    """SDO client for several nodes, expedited and segmented, one transfer in flight per node:
    feed it responses, poll it for time-outs, and send what it queues in ``outgoing`` (the
    segments after the first request, and the aborts it sends on a protocol error or a
    time-out)."""

    def __init__(self, wire: Wire, timeout_ns: int = 500_000_000) -> None:
        self.wire = wire
        self.timeout_ns = timeout_ns
        self.pending: dict[int, Transfer] = {}
        self.outgoing: list[can.Message] = []

    def _frame(self, node: int, raw: bytes) -> can.Message:
        """An SDO request from its 8 bytes (the DBC's signals tile them)."""
        return self.wire.encode("SDO_Request", node, SDO_Command=raw[0],
                                SDO_Index=int.from_bytes(raw[1:3], "little"),
                                SDO_Subindex=raw[3],
                                SDO_Data=int.from_bytes(raw[4:8], "little"))  # fmt: skip

    def write(self, node: int, index: int, subindex: int, value: int, size: int,
              now_ns: int) -> Transfer:  # fmt: skip
        if size not in DOWNLOAD:
            raise ValueError(f"expedited SDO writes 1, 2 or 4 bytes, not {size}")
        t = Transfer(node, index, subindex, True, size, value, deadline_ns=now_ns + self.timeout_ns)
        t.request = self.wire.encode("SDO_Request", node, SDO_Command=DOWNLOAD[size],
                                     SDO_Index=index, SDO_Subindex=subindex,
                                     SDO_Data=to_u32(value, size))  # fmt: skip
        return self._start(t)

    def write_bytes(self, node: int, index: int, subindex: int, data: bytes,
                    now_ns: int) -> Transfer:  # fmt: skip
        """A segmented download of ``data`` (a string, an object over 4 bytes)."""
        t = Transfer(node, index, subindex, True, len(data), deadline_ns=now_ns + self.timeout_ns)
        t.segments = data
        head = bytes([0x21]) + index.to_bytes(2, "little") + bytes([subindex])
        t.request = self._frame(node, head + len(data).to_bytes(4, "little"))
        return self._start(t)

    def read(self, node: int, index: int, subindex: int, now_ns: int,
             signed: bool = False) -> Transfer:  # fmt: skip
        """An upload: the server answers expedited or segmented, as the object needs."""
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
        cmd = signals["SDO_Command"]
        raw = (
            bytes([cmd])
            + signals["SDO_Index"].to_bytes(2, "little")
            + bytes([signals["SDO_Subindex"]])
            + signals["SDO_Data"].to_bytes(4, "little")
        )
        scs = cmd >> 5
        if t.segmented:
            self._on_segment(t, cmd, raw)
            return
        if (signals["SDO_Index"], signals["SDO_Subindex"]) != (t.index, t.subindex):
            return  # another transfer's late reply
        data = signals["SDO_Data"]
        if cmd == ABORT:
            t.abort_code = data
            self._end(t, f"{t.describe()} aborted: 0x{data:08X} {abort_text(data)}")
        elif t.write and cmd == DOWNLOAD_OK:
            if t.segments is None:
                t.result = t.value
                self._end(t)
            else:
                self._next_download_segment(t)
        elif not t.write and scs == 2 and cmd & 0x02:  # expedited upload reply
            n = 4 - ((cmd >> 2) & 0x03) if cmd & 0x01 else 4
            t.data = raw[4 : 4 + n]
            t.result = from_u32(data, n, t.signed)
            self._end(t)
        elif not t.write and scs == 2:  # segmented upload: ask for the first segment
            t.size = data if cmd & 0x01 else 0
            t.segmented = True
            self.outgoing.append(self._frame(t.node, bytes([0x60]) + bytes(7)))
        else:
            self._fail(t, ABORT_COMMAND, f"unexpected reply 0x{cmd:02X}")

    def _on_segment(self, t: Transfer, cmd: int, raw: bytes) -> None:
        toggle = (cmd >> 4) & 1
        if cmd == ABORT:
            t.abort_code = int.from_bytes(raw[4:8], "little")
            self._end(t, f"{t.describe()} aborted: 0x{t.abort_code:08X} "
                         f"{abort_text(t.abort_code)}")  # fmt: skip
            return
        if toggle != t.toggle:
            self._fail(t, ABORT_TOGGLE, "toggle bit not alternated")
            return
        t.toggle ^= 1
        if t.write:
            if cmd >> 5 != 1:
                self._fail(t, ABORT_COMMAND, f"unexpected segment reply 0x{cmd:02X}")
            elif not t.segments:
                t.result = len(t.data)
                self._end(t)
            else:
                self._next_download_segment(t)
            return
        if cmd >> 5 != 0:
            self._fail(t, ABORT_COMMAND, f"unexpected segment 0x{cmd:02X}")
            return
        t.data += raw[1 : 8 - ((cmd >> 1) & 0x07)]
        if cmd & 0x01:  # the last segment
            t.result = int.from_bytes(t.data[:8], "little", signed=t.signed) if t.data else 0
            self._end(t)
        else:
            self.outgoing.append(self._frame(t.node, bytes([0x60 | t.toggle << 4]) + bytes(7)))

    def _next_download_segment(self, t: Transfer) -> None:
        assert t.segments is not None
        chunk, t.segments = t.segments[:7], t.segments[7:]
        t.data += chunk
        t.segmented = True
        last = not t.segments
        cmd = t.toggle << 4 | (7 - len(chunk)) << 1 | int(last)
        self.outgoing.append(self._frame(t.node, bytes([cmd]) + chunk.ljust(7, b"\0")))

    def _fail(self, t: Transfer, code: int, why: str) -> None:
        """A protocol error: the server is told (an abort), the transfer fails."""
        head = bytes([ABORT]) + t.index.to_bytes(2, "little") + bytes([t.subindex])
        self.outgoing.append(self._frame(t.node, head + code.to_bytes(4, "little")))
        self._end(t, f"{t.describe()}: {why} (aborted with 0x{code:08X})")

    def _end(self, t: Transfer, error: str | None = None) -> None:
        t.error = error
        t.done = True
        self.pending.pop(t.node, None)

    def cancel(self, node: int) -> None:
        """Forget the transfer in flight to ``node`` (its sequence was ended); a late reply
        is ignored."""
        self.pending.pop(node, None)

    def poll(self, now_ns: int) -> None:
        if not self.pending:  # every cycle, nearly always idle
            return
        for t in list(self.pending.values()):
            if now_ns >= t.deadline_ns:
                self._fail(t, ABORT_TIMEOUT, f"no reply within {self.timeout_ns / 1e6:.0f} ms")
                t.timed_out = True
                t.error = f"{t.describe()}: no reply within {self.timeout_ns / 1e6:.0f} ms"
