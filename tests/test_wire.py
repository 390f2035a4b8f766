"""Line framing of the refbox protocol (`sim_ctrl.protocol.wire`): encode,
decode with its JSON-RPC error codes, and `LineBuffer` splitting a byte
stream into lines, refusing over-long ones without losing the next line;
orjson and the stdlib's json give the same answers on random input.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_ctrl.protocol import messages as msg
from sim_ctrl.protocol import wire
from sim_ctrl.protocol.wire import DEFAULT_MAX_LINE_BYTES, LineBuffer, WireError, decode, encode


# ---- encode / decode -------------------------------------------------------------
def test_encode_is_one_compact_json_line_with_the_version() -> None:
    data = encode(msg.request("sync", {"until": 3.5}, 7))
    assert data.endswith(b"\n")
    assert data.count(b"\n") == 1
    assert b" " not in data
    assert json.loads(data) == {
        "jsonrpc": "2.0",
        "method": "sync",
        "params": {"until": 3.5},
        "id": 7,
    }


@pytest.mark.parametrize(
    "message",
    [{}, {"id": 1, "result": {}}, {"jsonrpc": "1.0", "method": "x"}, {"method": "é", "params": []}],
)
def test_encode_gives_the_bytes_of_json_dumps_with_the_version_first(
    message: dict[str, object],
) -> None:
    reference = json.dumps({"jsonrpc": "2.0", **message}, separators=(",", ":"), allow_nan=False)
    assert encode(message) == (reference + "\n").encode()


def test_encode_refuses_nan() -> None:
    with pytest.raises(ValueError):
        encode(msg.notification("step", {"game_time": float("nan")}))


@pytest.mark.parametrize(
    "params",
    [
        {"a": None, "b": [1, {"c": float("nan")}]},
        {"a": None, "b": (2.5, float("-inf"))},
        {"nested": [[None], [[float("inf")]]]},
    ],
)
def test_encode_refuses_nan_and_infinities_next_to_a_null(params: dict[str, object]) -> None:
    # orjson writes both as null: a null in its output is checked, not trusted.
    with pytest.raises(ValueError):
        encode(msg.notification("report", params))


def test_encode_writes_nulls_as_the_stdlib_does() -> None:
    message = msg.notification("report", {"a": None, "b": [None, 1.5, {"c": None}], "d": (None,)})
    assert encode(message) == wire._stdlib_encode(message)


@pytest.mark.parametrize(
    "value",
    [
        {"a": None, "b": [1, 2.5, "x"], "c": {"d": True}},
        {"nan": float("nan"), "b": None},
        {"é": "ü", "n": None},
        {"big": 2**70},
        [1, None, float("inf")],
    ],
)
def test_dumps_writes_what_json_dumps_writes(value: object) -> None:
    assert wire.dumps(value) == json.dumps(value, separators=(",", ":"))


def test_encode_keeps_non_ascii_text_valid_utf8() -> None:
    data = encode(msg.notification("beacon", {"robot": "Ünïcødé ✓"}))
    assert decode(data.rstrip(b"\n"))["params"]["robot"] == "Ünïcødé ✓"


def test_decode_round_trips_and_drops_the_version() -> None:
    message = {"id": "a", "error": {"code": msg.FORBIDDEN, "message": "no"}}
    assert decode(encode(message).rstrip(b"\n")) == message


def test_decode_accepts_a_message_without_jsonrpc() -> None:
    assert decode(b'{"method": "sync"}') == {"method": "sync"}


@pytest.mark.parametrize(
    "line",
    [b"not json", b'{"method": "sync"', b"\xff\xfe{}", b'{"robot": "\xc3"}', b""],
    ids=["text", "truncated", "not-utf8", "broken-utf8-in-string", "empty"],
)
def test_decode_refuses_what_is_not_utf8_json_with_a_parse_error(line: bytes) -> None:
    with pytest.raises(WireError) as caught:
        decode(line)
    assert caught.value.code == msg.PARSE_ERROR == -32700
    assert caught.value.request_id is None


@pytest.mark.parametrize(
    "line", [b"[1, 2]", b'[{"method": "sync"}]', b"42", b'"sync"', b"null", b"true"]
)
def test_decode_refuses_json_that_is_not_an_object_as_invalid_request(line: bytes) -> None:
    with pytest.raises(WireError) as caught:
        decode(line)
    assert caught.value.code == msg.INVALID_REQUEST == -32600


def test_decode_refuses_another_jsonrpc_version_and_keeps_the_id() -> None:
    with pytest.raises(WireError) as caught:
        decode(b'{"jsonrpc": "1.0", "method": "sync", "id": 9}')
    assert caught.value.code == msg.INVALID_REQUEST
    assert caught.value.request_id == 9
    assert "2.0" in caught.value.message


# ---- LineBuffer ------------------------------------------------------------------
def test_lines_split_across_chunks_are_joined() -> None:
    buffer = LineBuffer()
    assert buffer.feed(b'{"a":') == []
    assert buffer.feed(b" 1}\n{") == [b'{"a": 1}']
    assert buffer.feed(b'"b": 2}\n{"c": 3}\n') == [b'{"b": 2}', b'{"c": 3}']


def test_a_stream_fed_byte_by_byte_gives_the_same_lines() -> None:
    stream = b"one\ntwo\r\nthree\n"
    buffer = LineBuffer()
    lines = [line for byte in stream for line in buffer.feed(bytes([byte]))]
    assert lines == [b"one", b"two", b"three"]


def test_crlf_is_stripped_and_blank_lines_are_skipped() -> None:
    buffer = LineBuffer()
    assert buffer.feed(b"a\r\n\n\r\n   \n\t\r\nb\n") == [b"a", b"b"]


def test_a_partial_line_waits_for_its_newline() -> None:
    buffer = LineBuffer()
    assert buffer.feed(b"no newline yet") == []
    assert buffer.feed(b"\n") == [b"no newline yet"]


def test_default_limit_is_64_kib() -> None:
    assert LineBuffer().max_line_bytes == DEFAULT_MAX_LINE_BYTES == 64 * 1024


def test_a_line_at_the_limit_is_accepted() -> None:
    buffer = LineBuffer(max_line_bytes=10)
    assert buffer.feed(b"x" * 10 + b"\n") == [b"x" * 10]


def test_a_too_long_line_in_one_chunk_gives_one_error_and_the_next_line_survives() -> None:
    buffer = LineBuffer(max_line_bytes=10)
    out = buffer.feed(b"x" * 11 + b"\nnext\n")
    assert len(out) == 2
    error, line = out
    assert isinstance(error, WireError)
    assert error.code == msg.INVALID_REQUEST
    assert "10 bytes" in error.message
    assert line == b"next"


def test_a_too_long_line_without_newline_errors_once_then_resumes_after_it() -> None:
    buffer = LineBuffer(max_line_bytes=10)
    first = buffer.feed(b"y" * 50)
    assert len(first) == 1 and isinstance(first[0], WireError)
    assert buffer.feed(b"y" * 50) == []  # still the same refused line: no second error
    assert buffer.feed(b"yyy\nok\n") == [b"ok"]


def test_a_huge_line_in_many_chunks_gives_exactly_one_error_and_bounded_memory() -> None:
    limit = 1024
    buffer = LineBuffer(max_line_bytes=limit)
    out: list[bytes | WireError] = buffer.feed(b"before\n")
    for _ in range(1000):  # ~4 MiB of one line
        out += buffer.feed(b"z" * 4096)
        assert len(buffer._buffer) <= limit + 4096
    out += buffer.feed(b"zzz\n" + b'{"after": true}\n')
    errors = [item for item in out if isinstance(item, WireError)]
    assert len(errors) == 1
    assert [item for item in out if not isinstance(item, WireError)] == [
        b"before",
        b'{"after": true}',
    ]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=12).map(lambda b: b.replace(b"\n", b"")), max_size=6))
def test_whole_lines_at_once_split_as_byte_by_byte(lines: list[bytes]) -> None:
    data = b"".join(line + b"\n" for line in lines)
    whole, trickle = LineBuffer(max_line_bytes=8), LineBuffer(max_line_bytes=8)
    at_once = whole.feed(memoryview(data))
    by_byte = [item for i in range(len(data)) for item in trickle.feed(data[i : i + 1])]
    assert [str(item) if isinstance(item, WireError) else item for item in at_once] == [
        str(item) if isinstance(item, WireError) else item for item in by_byte
    ]


def test_two_too_long_lines_in_a_row_give_two_errors() -> None:
    buffer = LineBuffer(max_line_bytes=4)
    out = buffer.feed(b"aaaaaa\n")
    out += buffer.feed(b"bbbbbb")
    out += buffer.feed(b"\nok\n")
    assert [type(item) for item in out] == [WireError, WireError, bytes]
    assert out[-1] == b"ok"


# ---- orjson and the stdlib agree -------------------------------------------------
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=10,
)


def _stdlib_answer(line: bytes) -> tuple[str, object]:
    try:
        return ("message", wire._stdlib_decode(line))
    except WireError as error:
        return ("error", error.code)


@settings(max_examples=1000, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    st.dictionaries(st.text(max_size=6), json_values, max_size=4).map(
        lambda d: json.dumps(d).encode()
    )
    | st.binary(max_size=60)
    | st.from_regex(rb"\A\{\"n\": ?-?[0-9]{1,25}(\.[0-9]{1,25})?([eE][-+]?[0-9]{1,3})?\}\Z")
    | st.text(max_size=40).map(lambda t: t.encode("utf-8", "surrogatepass"))
)
def test_decode_reads_what_the_stdlib_reads_and_refuses_what_it_refuses(line: bytes) -> None:
    kind, expected = _stdlib_answer(line)
    try:
        message: object = decode(line)
    except WireError as error:
        # decode may refuse what parses (not an object, a bad id): never the reverse.
        assert kind == "message" or error.code == expected
        return
    assert kind == "message"
    assert isinstance(expected, dict)
    expected.pop("jsonrpc", None)
    assert json.dumps(message) == json.dumps(expected)  # NaN == NaN here, and types match


@settings(max_examples=1000, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.dictionaries(st.text(max_size=6), json_values, max_size=4))
def test_encode_writes_what_the_stdlib_writes(message: dict[str, object]) -> None:
    try:
        reference = wire._stdlib_encode(message)
    except ValueError:
        with pytest.raises(ValueError):
            encode(message)
        return
    data = encode(message)
    assert data.endswith(b"\n") and data.count(b"\n") == 1
    assert json.dumps(json.loads(data)) == json.dumps(json.loads(reference))


# ---- decode_lines: a round at once, the answers of decode line by line -------------
def _line_by_line(data: bytes) -> tuple[str, object]:
    try:
        return ("messages", [decode(line.rstrip(b"\r")) for line in data.split(b"\n")[:-1]])
    except WireError as error:
        return ("error", (error.code, error.message, error.request_id))


def _at_once(data: bytes) -> tuple[str, object]:
    try:
        return ("messages", wire.decode_lines(data))
    except WireError as error:
        return ("error", (error.code, error.message, error.request_id))


message_lines = (
    st.fixed_dictionaries(
        {
            "method": st.sampled_from(["step", "game_state"]),
            "params": st.dictionaries(st.text(max_size=4), json_values, max_size=3),
        },
        optional={
            "id": st.none()
            | st.integers(-(2**60), 2**60)
            | st.text(max_size=300)
            | st.floats(allow_nan=True),
            "jsonrpc": st.sampled_from(["2.0", "1.0", 2.0]),
        },
    ).map(lambda d: json.dumps(d).encode())
    | st.integers(30, 40).map(lambda depth: b"[" * depth + b"]" * depth)
    | st.integers(30, 40).map(lambda depth: b'{"a":' * depth + b"1" + b"}" * depth)
    | st.binary(max_size=30).map(lambda b: b.replace(b"\n", b""))
    | st.sampled_from([b"", b" ", b'{"method":"x"}\r', b'{"n":12345678901234567890}', b"[1]"])
)


@settings(max_examples=1000, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(message_lines, min_size=1, max_size=6))
def test_decode_lines_answers_what_decode_answers_line_by_line(lines: list[bytes]) -> None:
    data = b"\n".join(lines) + b"\n"
    assert json.dumps(_at_once(data)) == json.dumps(_line_by_line(data))


def test_decode_lines_reads_a_round_as_the_refbox_writes_it() -> None:
    messages = [
        msg.result(3, {"id": 14}),
        msg.notification("game_state", {"game_time": 12.5, "phase": "PRODUCTION"}),
        msg.notification("step", {"game_time": 12.5}),
    ]
    assert wire.decode_lines(b"".join(encode(m) for m in messages)) == messages
