"""Line framing of the TCP protocol: one JSON object per line, UTF-8.

`encode` adds `"jsonrpc": "2.0"` and the newline; `decode` turns one line
into a message or raises `WireError` with the JSON-RPC code to answer with
(-32700 for bytes that are not JSON, including numbers too long to convert
and nesting too deep to parse; -32600 for JSON that is not a request object,
is nested deeper than `MAX_DEPTH` or has an id that is not a string, a
number in range or null: those are answered with id null). `LineBuffer`
splits a byte stream into lines and refuses lines longer than a limit
without losing the lines after it. Used by the refbox
server and by the client SDK.

orjson does the work (a round's messages are most of a lockstep game's
cost in Python); whatever orjson refuses or would write differently goes
through the stdlib's `json`, so every answer, and every error, is the one
the stdlib gives (tests/test_wire.py compares the two on random input).
`dumps` writes any JSON value the same way (the refbox's report line).
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson

from sim_ctrl.protocol import messages as msg

DEFAULT_MAX_LINE_BYTES = 64 * 1024
"""Longest line the refbox accepts (64 KiB; issue: configurable)."""
MAX_DEPTH = 32
"""Deepest nesting of arrays and objects accepted in a message: no request
needs more than 3, and deep values cost recursion wherever they are used."""


class WireError(Exception):
    def __init__(self, code: int, message: str, request_id: Any = None):
        super().__init__(message)
        self.code = code
        self.message = message
        self.request_id = request_id


def encode(message: dict[str, Any]) -> bytes:
    """One line of strict JSON.

    orjson writes it; what orjson would write differently from the stdlib's
    `json.dumps` (NaN and infinities, which it writes as null; integers
    beyond 64 bits and non-string keys, which it refuses; non-ASCII text,
    which it does not escape) goes through the stdlib encoder, so the bytes
    are those of `json.dumps(..., separators=(",", ":"), allow_nan=False)`
    but for the spelling of some floats (0.00001 for 1e-05: the same number).

    Raises:
        ValueError: the message holds NaN or an infinity (not JSON).
    """
    if isinstance(message, dict) and "jsonrpc" not in message:
        body = _orjson_as_stdlib(message)
        if body is not None:
            # The version spliced in front: the same bytes as encoding a copy
            # with "jsonrpc" first, without the copy.
            return _VERSION_BYTES + body[1:] + b"\n" if len(body) > 2 else _EMPTY
    return _stdlib_encode(message)


def dumps(value: Any) -> str:
    """`json.dumps(value, separators=(",", ":"))` (but for the spelling of some
    floats, as `encode`), written by orjson where it writes the same: a game's
    report (190 KB) in 0.5 ms instead of 10."""
    body = _orjson_as_stdlib(value)
    if body is not None:
        return body.decode("ascii")
    return json.dumps(value, separators=(",", ":"))


def _orjson_as_stdlib(value: Any) -> bytes | None:
    """`value` as orjson writes it when those are the stdlib's compact bytes (but
    for the spelling of some floats); None where the stdlib must decide: what
    orjson refuses (integers beyond 64 bits, non-string keys), non-ASCII text
    (which it does not escape), and NaN or an infinity, which it writes as null:
    a null is a None only where the value holds no such float (a game's report
    has hundreds of nulls: the stdlib took 10 ms to write one, the check 0.5 ms)."""
    try:
        body = orjson.dumps(value)
    except TypeError:
        return None
    if body.isascii() and (b"null" not in body or _finite(value)):
        return body
    return None


def _finite(value: Any) -> bool:
    """Whether no float in `value` (dicts, lists and tuples, walked without
    recursion) is NaN or an infinity."""
    stack: list[Any] = [(value,)]
    while stack:
        container = stack.pop()
        for item in container.values() if isinstance(container, dict) else container:
            cls = type(item)
            if cls is float:
                if not _isfinite(item):
                    return False
            elif cls in _LEAVES:
                continue
            elif isinstance(item, dict | list | tuple):
                stack.append(item)
            elif isinstance(item, float) and not _isfinite(item):
                return False
    return True


_isfinite = math.isfinite
_LEAVES = frozenset({str, int, bool, type(None)})


def _stdlib_encode(message: dict[str, Any]) -> bytes:
    if not isinstance(message, dict) or "jsonrpc" in message:
        line = _ENCODER.encode({"jsonrpc": "2.0", **message})
    else:
        body = _ENCODER.encode(message)
        line = _VERSION + body[1:] if len(body) > 2 else _VERSION[:-1] + "}"
    return (line + "\n").encode()


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
"""One encoder for every message: `json.dumps` with options builds a new one per call."""
_VERSION = '{"jsonrpc":"2.0",'
_VERSION_BYTES = _VERSION.encode()
_EMPTY = b'{"jsonrpc":"2.0"}\n'
_DIGITS = bytes(ord("0") if chr(b).isdigit() and b < 128 else b for b in range(256))
"""Every ASCII digit to "0": a run of digits becomes a run of zeros (`bytes.translate`
and `in` find one ten times faster than a regular expression)."""
_LONG_RUN = b"0" * 19


def decode(line: bytes) -> dict[str, Any]:
    """Parse one line (without its newline).

    Raises:
        WireError: not UTF-8 JSON (-32700) or not an object (-32600).
    """
    try:
        # orjson reads an integer beyond 64 bits as a float: such lines (and any
        # with a number of 19 digits or more) are the stdlib's to read.
        long_number = _LONG_RUN in line.translate(_DIGITS)
        message = _stdlib_decode(line) if long_number else orjson.loads(line)
    except orjson.JSONDecodeError:
        # What orjson refuses the stdlib may read (NaN, Infinity, lone
        # surrogates), or it says how the line is broken: either way the
        # answer is the stdlib's.
        message = _stdlib_decode(line)
    if not isinstance(message, dict):
        raise WireError(
            msg.INVALID_REQUEST, "a message is a JSON object (batches are not supported)"
        )
    # Each level of nesting needs a bracket, so a line with few brackets is shallow.
    if line.count(b"[") + line.count(b"{") > MAX_DEPTH and _depth(message) > MAX_DEPTH:
        raise WireError(msg.INVALID_REQUEST, f"a message may nest at most {MAX_DEPTH} levels")
    if not msg.valid_id(message.get("id")):
        raise WireError(
            msg.INVALID_REQUEST,
            f"id must be a string of at most {msg.MAX_ID_LENGTH} characters, "
            "a number of magnitude at most 2**53 or null",
        )
    version = message.get("jsonrpc", "2.0")
    if version != "2.0":
        raise WireError(msg.INVALID_REQUEST, 'jsonrpc must be "2.0"', message.get("id"))
    message.pop("jsonrpc", None)
    return message


def decode_lines(data: bytes) -> list[dict[str, Any]]:
    """Every line of `data`, whole lines each ending with a newline, decoded:
    exactly `[decode(line.rstrip(b"\r")) for line in data.split(b"\n")[:-1]]`,
    messages or the first line's WireError, with less work per line for what
    the refbox writes (no carriage return, no number of 19 digits or more,
    ids in range, version "2.0"): the client SDK reads a lockstep round, four
    or five lines, with one call.
    """
    lines = data.split(b"\n")
    lines.pop()
    if b"\r" not in data and _LONG_RUN not in data.translate(_DIGITS):
        loads = orjson.loads
        try:
            messages = [loads(line) for line in lines]
        except orjson.JSONDecodeError:
            pass  # the stdlib's answer, below
        else:
            deep = data.count(b"[") + data.count(b"{") > MAX_DEPTH
            valid_id = msg.valid_id
            for message, line in zip(messages, lines, strict=True):
                if (
                    type(message) is not dict
                    or (deep and line.count(b"[") + line.count(b"{") > MAX_DEPTH)
                    or ("id" in message and not valid_id(message["id"]))
                    or message.pop("jsonrpc", "2.0") != "2.0"
                ):
                    break  # decode says what is wrong, below
            else:
                return messages
    return [decode(line.rstrip(b"\r")) for line in lines]


def _stdlib_decode(line: bytes) -> Any:
    try:
        return json.loads(line.decode("utf-8"))
    except RecursionError as error:
        raise WireError(msg.PARSE_ERROR, "invalid JSON: nested too deeply") from error
    except (UnicodeDecodeError, ValueError) as error:
        # ValueError covers JSONDecodeError and integers of more than 4300 digits.
        raise WireError(msg.PARSE_ERROR, f"invalid JSON: {str(error)[:200]}") from error


def _depth(value: Any) -> int:
    """Nesting depth of arrays and objects (a scalar is 0), without recursion."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, level = stack.pop()
        children = item.values() if isinstance(item, dict) else item
        if isinstance(item, dict | list):
            deepest = max(deepest, level)
            if level > MAX_DEPTH:
                return level
            stack.extend((child, level + 1) for child in children)
    return deepest


class LineBuffer:
    """Accumulates bytes and yields complete lines; over-long lines become errors."""

    def __init__(self, max_line_bytes: int = DEFAULT_MAX_LINE_BYTES):
        self.max_line_bytes = max_line_bytes
        self._buffer = bytearray()
        self._discarding = False

    def feed(self, data: bytes | memoryview) -> list[bytes | WireError]:
        """Add received bytes; return complete lines (or an error per refused line)."""
        out: list[bytes | WireError] = []
        if not self._buffer and not self._discarding and data[-1:] == b"\n":
            # Whole lines, nothing left over (a client's step answer): split at once.
            for line in bytes(data).split(b"\n")[:-1]:
                if len(line) > self.max_line_bytes:
                    out.append(self._too_long())
                    continue
                line = line.rstrip(b"\r")
                if line.strip():
                    out.append(line)
            return out
        self._buffer.extend(data)
        while True:
            newline = self._buffer.find(b"\n")
            if newline < 0:
                if len(self._buffer) > self.max_line_bytes and not self._discarding:
                    out.append(self._too_long())
                    self._discarding = True
                if self._discarding:
                    self._buffer.clear()
                return out
            line = bytes(self._buffer[:newline])
            del self._buffer[: newline + 1]
            if self._discarding:
                self._discarding = False  # the end of the refused line
                continue
            if len(line) > self.max_line_bytes:
                out.append(self._too_long())
                continue
            line = line.rstrip(b"\r")
            if line.strip():
                out.append(line)

    def _too_long(self) -> WireError:
        return WireError(
            msg.INVALID_REQUEST, f"line longer than {self.max_line_bytes} bytes refused"
        )
