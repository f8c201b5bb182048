"""The service's wire API: JSON lines, one request object per line, validated field by field.

Request  ``{"id": <str|int|null>, "op": "<op>", ...fields}``
Reply    ``{"id": .., "ok": true, "result": ..}`` or
         ``{"id": .., "ok": false, "error": {"code": "<code>", "message": "<text>"}}``
Event    ``{"event": "status", "result": {..}}`` (after ``subscribe``)

Everything here is pure (no I/O), so it can be fuzzed on its own. ``parse_request`` either
returns a ``Request`` whose fields have the declared types, or raises ``ApiError``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

from controller.drive.cia402_settings import HOMING_METHODS
from controller.errors import CommunicationError, DriveFault, InputError, MotionError

MAX_LINE_BYTES = 64 * 1024
MAX_ID_CHARS = 128
MAX_NAME_CHARS = 64

# Error codes in replies, and the CLI exit code each maps to (docs/architecture.md "Contracts").
EXIT_CODES = {
    "bad_request": 2,  # not JSON, not an object, wrong field or type
    "unknown_op": 2,
    "too_large": 2,
    "invalid_input": 2,  # well-formed but refused: soft limits, unknown axis, limits too high
    "forbidden": 2,
    "drive_fault": 3,
    "timeout": 3,
    "communication": 4,
    "internal": 1,
}


class ApiError(Exception):
    """A request refused with ``code`` and a message naming the problem."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def error_code_of(err: BaseException) -> str:
    if isinstance(err, ApiError):
        return err.code
    if isinstance(err, InputError):
        return "invalid_input"
    if isinstance(err, DriveFault):
        return "drive_fault"
    if isinstance(err, CommunicationError):
        return "communication"
    return "internal"


def motion_error(code: str, message: str) -> MotionError:
    """The CLI-side exception for an error reply (carries the exit code)."""
    err = {2: InputError, 3: DriveFault, 4: CommunicationError}.get(EXIT_CODES.get(code, 1))
    return err(message) if err is not None else MotionError(message)


# -- field types -----------------------------------------------------------------------------


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError("a number")
    try:
        number = float(value)
    except OverflowError:
        raise TypeError("a finite number") from None
    if not math.isfinite(number):
        raise TypeError("a finite number")
    return number


def _positive(value: Any) -> float:
    number = _number(value)
    if number <= 0:
        raise TypeError("a number > 0")
    return number


def _name(value: Any) -> str:
    if not isinstance(value, str) or not 0 < len(value) <= MAX_NAME_CHARS:
        raise TypeError(f"a string of 1..{MAX_NAME_CHARS} characters")
    return value


def _boolean(value: Any) -> bool:
    if not isinstance(value, bool):
        raise TypeError("true or false")
    return value


def _targets(value: Any) -> dict[str, float]:
    if not isinstance(value, dict) or not 0 < len(value) <= 64:
        raise TypeError("an object of axis name -> target (1..64 axes)")
    return {_name(k): _number(v) for k, v in value.items()}


def _program(value: Any) -> dict:
    """A motion program (``program.py`` checks its steps, naming the one that is wrong)."""
    if not isinstance(value, dict):
        raise TypeError('an object with a list of steps ("step": [...])')
    return value


def _count(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 1_000_000:
        raise TypeError("an integer in 1..1000000")
    return value


def _method(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value not in HOMING_METHODS:
        raise TypeError("a CiA 402 homing method (1..37, or negative for the drive's own)")
    return value


LIMIT_FIELDS = {"vmax": _positive, "amax": _positive, "dmax": _positive, "jmax": _positive}


# op -> (required fields, optional fields), each field -> its checker
def _sync(value: Any) -> str:
    if value not in ("phase", "time"):
        raise TypeError('"phase" or "time"')
    return value


MOVE_FIELDS = {"axis": _name, "target": _number, "targets": _targets, "relative": _boolean,
               "sync": _sync}  # fmt: skip
OPS: dict[str, tuple[dict, dict]] = {
    "move": ({}, {**MOVE_FIELDS, "dry_run": _boolean, **LIMIT_FIELDS}),
    "jog": (
        {"velocity": _number},
        {"axis": _name, "for_s": _positive, "dry_run": _boolean, **LIMIT_FIELDS},
    ),
    "stop": ({}, {"axis": _name, "quick": _boolean}),
    "home": ({}, {"axis": _name, "method": _method}),
    "quickstop": ({}, {"axis": _name}),
    "enable": ({}, {"axis": _name}),
    "disable": ({}, {"axis": _name}),
    "reset": ({}, {"axis": _name, "enable": _boolean}),
    "status": ({}, {}),
    "scan": ({}, {}),
    "wait": ({}, {"axis": _name, "seq": _positive, "program": _count, "timeout_s": _positive}),
    "run": ({"program": _program}, {"repeat": _count}),
    "override": ({"percent": _number}, {}),
    "pause": ({}, {}),
    "resume": ({}, {}),
    "inject": ({"fault": _name}, {"axis": _name}),
    "subscribe": ({}, {"interval_s": _positive}),
}


@dataclass(frozen=True)
class Request:
    id: str | int | None
    op: str
    fields: dict[str, Any]

    def get(self, name: str, default: Any = None) -> Any:
        return self.fields.get(name, default)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number JSON allows")


def request_id(obj: Any) -> str | int | None:
    """The id to echo in the reply, or None if the request has no usable one."""
    if not isinstance(obj, dict):
        return None
    rid = obj.get("id")
    if isinstance(rid, bool) or not isinstance(rid, str | int | None):
        return None
    if isinstance(rid, str) and len(rid) > MAX_ID_CHARS:
        return None
    if isinstance(rid, int) and abs(rid) > 2**53:
        return None
    return rid


def decode_line(line: bytes) -> Any:
    """The JSON value of one request line (NaN and Infinity refused)."""
    if len(line) > MAX_LINE_BYTES:
        raise ApiError("too_large", f"request of {len(line)} bytes exceeds {MAX_LINE_BYTES}")
    try:
        return json.loads(line.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError as err:
        raise ApiError("bad_request", f"request is not UTF-8: {err.reason}") from None
    except (ValueError, RecursionError) as err:
        raise ApiError("bad_request", f"request is not valid JSON: {err}") from None


def parse_request(obj: Any) -> Request:
    """Validate one decoded request; raises ApiError naming the first problem found."""
    if not isinstance(obj, dict):
        raise ApiError("bad_request", f"request must be a JSON object, got {type(obj).__name__}")
    rid = obj.get("id")
    if rid is not None and request_id(obj) is None:
        raise ApiError("bad_request", f"id must be a string (<= {MAX_ID_CHARS} characters), "
                                      "an integer or null")  # fmt: skip
    op = obj.get("op")
    if not isinstance(op, str):
        raise ApiError("bad_request", 'missing "op" (a string)')
    if op not in OPS:
        raise ApiError("unknown_op", f"unknown op {op[:MAX_NAME_CHARS]!r} "
                                     f"(known: {', '.join(OPS)})")  # fmt: skip
    required, optional = OPS[op]
    fields: dict[str, Any] = {}
    for key, value in obj.items():
        if key in ("id", "op"):
            continue
        check = required.get(key) or optional.get(key)
        if check is None:
            raise ApiError("bad_request", f"unknown field {str(key)[:MAX_NAME_CHARS]!r} "
                                          f"for op {op!r}")  # fmt: skip
        try:
            fields[key] = check(value)
        except TypeError as err:
            raise ApiError("bad_request", f"{op}.{key} must be {err}, got "
                                          f"{_short(value)}") from None  # fmt: skip
    for key in required:
        if key not in fields:
            raise ApiError("bad_request", f"op {op!r} needs field {key!r}")
    if op == "move" and ("target" in fields) == ("targets" in fields):
        raise ApiError("bad_request", 'move needs either "target" or "targets"')
    if op == "wait" and "seq" in fields:
        fields["seq"] = int(fields["seq"])
    return Request(rid, op, fields)


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def reply_ok(rid: str | int | None, result: Any) -> bytes:
    return _line({"id": rid, "ok": True, "result": result})


def reply_error(rid: str | int | None, code: str, message: str) -> bytes:
    return _line({"id": rid, "ok": False, "error": {"code": code, "message": message}})


def event(name: str, result: Any) -> bytes:
    return _line({"event": name, "result": result})


def reply_ok_encoded(rid: str | int | None, result_json: bytes) -> bytes:
    """``reply_ok`` around a result already encoded by ``encode`` (shared by many replies)."""
    head = b'{"id": ' + json.dumps(rid).encode() + b', "ok": true, "result": '
    return head + result_json + b"}\n"


def encode(value: Any) -> bytes:
    """Strict JSON: NaN and infinity (a position before any feedback) become null."""
    try:
        return json.dumps(value, allow_nan=False).encode()
    except ValueError:
        return json.dumps(finite(value), allow_nan=False).encode()


def _line(obj: dict) -> bytes:
    return encode(obj) + b"\n"


def finite(value: Any) -> Any:
    """``value`` with every float that is not finite (NaN, infinity) made None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    return value
