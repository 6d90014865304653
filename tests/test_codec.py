"""Messages and codec: validation, round trips, and strict rejection of malformed datagrams."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import (
    MAX_DATAGRAM,
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Bye,
    Command,
    DecodeError,
    DropReason,
    EncodeError,
    Hello,
    HelloAck,
    InvalidMessage,
    Mode,
    State,
    StateFlags,
    decode,
    encode,
    new_session_id,
)
from protocol import messages as m


def seeded(examples: int) -> settings:
    """Hypothesis settings for a deterministic run: fixed seed, no example database, no deadline."""
    return settings(
        max_examples=examples,
        derandomize=True,
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow],
    )


# ---------------------------------------------------------------- strategies of valid messages


def reals(cap: float, lo: float | None = None) -> st.SearchStrategy[float]:
    low = -cap if lo is None else lo
    return st.floats(low, cap, allow_nan=False, allow_infinity=False)


def vec3(cap: float) -> st.SearchStrategy[tuple[float, float, float]]:
    return st.tuples(reals(cap), reals(cap), reals(cap))


sessions = st.integers(0, m.SESSION_LIMIT - 1)
seqs = st.integers(0, m.SEQ_LIMIT - 1)
times = reals(m.TIME_MAX, 0.0)
dts = st.floats(m.DT_MIN, m.DT_MAX)
modes = st.sampled_from(list(Mode))
# Printable text: str.isprintable() excludes the "Other" and "Separator" categories except the ASCII space.
printable = st.one_of(st.characters(exclude_categories=("C", "Z")), st.just(" "))


def text(max_size: int, min_size: int = 0) -> st.SearchStrategy[str]:
    return st.text(printable, min_size=min_size, max_size=max_size)


hellos = st.builds(
    Hello,
    session=sessions,
    mode=modes,
    dt=dts,
    pos0=vec3(m.POS_CAP),
    vel0=vec3(m.VEL_CAP),
    yaw0=reals(m.ANGLE_CAP),
    params=st.dictionaries(text(16, 1), reals(m.PARAM_CAP), max_size=8),
)
hello_acks = st.builds(
    HelloAck,
    session=sessions,
    model_name=text(60),
    guid=text(40),
    fmi_version=text(8),
    variables=st.lists(text(12, 1), max_size=10, unique=True).map(tuple),
    mode=modes,
    dt=dts,
)
commands = st.builds(Command, session=sessions, seq=seqs, t=times, a=vec3(m.ACC_CAP), yaw=reals(m.ANGLE_CAP))
states = st.builds(
    State,
    session=sessions,
    seq=seqs,
    t=times,
    pos=vec3(m.POS_CAP),
    vel=vec3(m.VEL_CAP),
    att=vec3(m.ANGLE_CAP),
    rates=vec3(m.RATE_CAP),
    thrust=reals(m.THRUST_MAX, 0.0),
    flags=st.sampled_from([0, int(StateFlags.FAILSAFE)]),
)
byes = st.builds(Bye, session=sessions, reason=text(m.MAX_TEXT_LEN))
messages = st.one_of(hellos, hello_acks, commands, states, byes)

# ---------------------------------------------------------------- valid examples

SESSION = 0x1234_5678_9ABC_DEF0
STATE = State(SESSION, 7, 0.035, (1.0, -2.0, 3.0), (0.1, 0.2, -0.3), (0.01, -0.02, 0.5), (0.0, 0.1, 0.0), 9.81)
COMMAND = Command(SESSION, 7, 0.035, (0.5, 0.0, -1.0), 0.25)
HELLO = Hello(SESSION, Mode.LOCKSTEP, 0.005, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, {"mass": 1.2, "g": 9.81})


def body_of(msg: object) -> dict:
    """The wire map of a valid message, for tests to corrupt."""
    return msgpack.unpackb(encode(msg))


def with_fields(msg: object, **changes: object) -> bytes:
    body = body_of(msg)
    body.update(changes)
    return msgpack.packb(body)


def without_field(msg: object, name: str) -> bytes:
    body = body_of(msg)
    del body[name]
    return msgpack.packb(body)


# ---------------------------------------------------------------- round trips


@seeded(400)
@given(messages)
def test_every_valid_message_round_trips_exactly(msg: object) -> None:
    data = encode(msg)
    back = decode(data)
    assert type(back) is type(msg)
    assert back == msg
    assert hash(back) == hash(msg)
    assert encode(back) == data  # the encoding is canonical
    assert len(data) <= MAX_DATAGRAM


@pytest.mark.parametrize("msg", [STATE, COMMAND, HELLO, Bye(SESSION, "done")], ids=lambda msg: msg.TYPE_CODE)
def test_datagram_carries_version_and_type_code(msg: object) -> None:
    body = body_of(msg)
    assert body["v"] == PROTOCOL_VERSION
    assert body["type"] == msg.TYPE_CODE
    assert body["session"] == SESSION


def test_hello_params_go_on_the_wire_as_a_map_and_compare_in_any_order() -> None:
    assert body_of(HELLO)["params"] == {"mass": 1.2, "g": 9.81}
    reordered = Hello(SESSION, "lockstep", 0.005, [0, 0, 1], [0, 0, 0], 0, [("mass", 1.2), ("g", 9.81)])
    assert reordered == HELLO
    assert dict(reordered.params) == {"g": 9.81, "mass": 1.2}


def test_largest_valid_hello_ack_fits_a_datagram() -> None:
    names = tuple(f"var{i:05d}" for i in range(m.MAX_VARIABLES))
    ack = HelloAck(SESSION, "q" * m.MAX_TEXT_LEN, "{guid}", "2.0", names, "realtime", 0.005)
    assert decode(encode(ack)) == ack


def test_datagram_over_the_cap_is_not_encoded() -> None:
    names = tuple(f"{i:02d}" + "v" * (m.MAX_NAME_LEN - 2) for i in range(m.MAX_VARIABLES))
    ack = HelloAck(SESSION, "model", "guid", "2.0", names, "lockstep", 0.005)  # valid, but 4 kB encoded
    with pytest.raises(EncodeError, match="exceeds 1400"):
        encode(ack)


def test_encode_rejects_what_is_not_a_message() -> None:
    with pytest.raises(EncodeError):
        encode({"v": 1, "type": "STATE"})


# ---------------------------------------------------------------- construction and validation


def test_ints_are_accepted_as_floats_and_stored_as_floats() -> None:
    cmd = Command(SESSION, 3, 1, [1, 2, 3], 0)
    assert cmd == Command(SESSION, 3, 1.0, (1.0, 2.0, 3.0), 0.0)
    assert type(cmd.t) is float and type(cmd.yaw) is float
    assert type(cmd.a) is tuple and all(type(x) is float for x in cmd.a)


def test_numpy_scalars_are_accepted_and_stored_as_python_numbers() -> None:
    cmd = Command(SESSION, np.int64(3), np.float64(0.5), tuple(np.array([1.0, 2.0, 3.0])), 0.0)
    assert type(cmd.seq) is int and type(cmd.t) is float
    assert all(type(x) is float for x in cmd.a)


@pytest.mark.parametrize(
    ("build", "reason"),
    [
        (lambda: Command(SESSION, True, 0.0, (0.0, 0.0, 0.0), 0.0), DropReason.WRONG_TYPE),
        (lambda: Command(SESSION, 0, False, (0.0, 0.0, 0.0), 0.0), DropReason.WRONG_TYPE),
        (lambda: Command(SESSION, -1, 0.0, (0.0, 0.0, 0.0), 0.0), DropReason.INT_RANGE),
        (lambda: Command(SESSION, 0, 0.0, (0.0, 0.0), 0.0), DropReason.WRONG_LENGTH),
        (lambda: Command(SESSION, 0, 0.0, (0.0, math.nan, 0.0), 0.0), DropReason.NAN),
        (lambda: Command(SESSION, 0, 0.0, (0.0, 0.0, 0.0), math.inf), DropReason.INF),
        (lambda: Command(SESSION, 0, 0.0, (0.0, 0.0, 1001.0), 0.0), DropReason.MAGNITUDE),
        (lambda: Command(SESSION, 0, -0.001, (0.0, 0.0, 0.0), 0.0), DropReason.MAGNITUDE),
        (lambda: State(SESSION, 0, 0.0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, -1.0), DropReason.MAGNITUDE),
        (lambda: State(SESSION, 0, 0.0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 1.0, 2), DropReason.BAD_VALUE),
        (lambda: Hello(SESSION, "fast", 0.005, (0.0,) * 3, (0.0,) * 3, 0.0), DropReason.BAD_VALUE),
        (lambda: Hello(SESSION, "lockstep", 0.0, (0.0,) * 3, (0.0,) * 3, 0.0), DropReason.MAGNITUDE),
        (lambda: Hello(SESSION, "lockstep", 0.005, (0.0,) * 3, (0.0,) * 3, 0.0, {"": 1.0}), DropReason.BAD_VALUE),
        (
            lambda: Hello(SESSION, "lockstep", 0.005, (0,) * 3, (0,) * 3, 0, [("g", 1.0), ("g", 2.0)]),
            DropReason.BAD_VALUE,
        ),
        (
            lambda: Hello(SESSION, "lockstep", 0.005, (0,) * 3, (0,) * 3, 0, {f"p{i}": 1.0 for i in range(33)}),
            DropReason.WRONG_LENGTH,
        ),
        (lambda: HelloAck(SESSION, "m", "g", "2.0", ("x", "x"), "lockstep", 0.005), DropReason.BAD_VALUE),
        (lambda: HelloAck(SESSION, "m\n", "g", "2.0", ("x",), "lockstep", 0.005), DropReason.BAD_VALUE),
        (lambda: Bye(SESSION, "r" * (m.MAX_TEXT_LEN + 1)), DropReason.WRONG_LENGTH),
        (lambda: Bye(m.SESSION_LIMIT, ""), DropReason.INT_RANGE),
    ],
)
def test_invalid_construction_raises_with_its_reason(build, reason: DropReason) -> None:
    with pytest.raises(InvalidMessage) as info:
        build()
    assert info.value.reason is reason
    assert isinstance(info.value, ValueError)


def test_messages_are_frozen_and_replace_revalidates() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        STATE.seq = 8  # type: ignore[misc]
    assert dataclasses.replace(STATE, seq=8).seq == 8
    with pytest.raises(InvalidMessage):
        dataclasses.replace(STATE, thrust=math.nan)


def test_failsafe_flag_is_bit_zero_and_tests_as_a_flag() -> None:
    failsafe = dataclasses.replace(STATE, flags=StateFlags.FAILSAFE)
    assert decode(encode(failsafe)).flags & StateFlags.FAILSAFE
    assert not STATE.flags & StateFlags.FAILSAFE


def test_session_ids_are_random_64_bit() -> None:
    ids = {new_session_id() for _ in range(64)}
    assert len(ids) == 64
    assert all(0 <= i < 2**64 for i in ids)
    assert max(ids) >= 2**56  # 64 draws below 2**56 has probability 2**-512


# ---------------------------------------------------------------- malformed datagrams


def raw_map(msg: object, drop: str, *raw_pairs: bytes) -> bytes:
    """The wire map of `msg` without field `drop`, plus key/value pairs written as raw msgpack bytes."""
    body = body_of(msg)
    body.pop(drop)
    data = msgpack.packb(body)
    assert 0x80 <= data[0] + len(raw_pairs) <= 0x8F  # a fixmap: its entry count is in the first byte
    return bytes([data[0] + len(raw_pairs)]) + data[1:] + b"".join(raw_pairs)


def as_map16(data: bytes) -> bytes:
    """The same fixmap datagram with its entry count in a (non-canonical but valid) map16 header."""
    assert 0x80 <= data[0] <= 0x8F
    return b"\xde" + (data[0] - 0x80).to_bytes(2, "big") + data[1:]


def nested(msg: object, name: str, depth: int) -> bytes:
    """`msg` with field `name` replaced by `depth` nested arrays (msgpack itself stops at 1024 levels)."""
    return raw_map(msg, name, msgpack.packb(name) + b"\x91" * depth + b"\xc0")


MALFORMED = [
    ("oversize", b"\x80" + b"\x00" * MAX_DATAGRAM, DropReason.OVERSIZE),
    ("empty", b"", DropReason.TRUNCATED),
    ("truncated by one byte", encode(STATE)[:-1], DropReason.TRUNCATED),
    ("truncated to half", encode(STATE)[: len(encode(STATE)) // 2], DropReason.TRUNCATED),
    ("not msgpack (0xc1)", b"\xc1\x00\x01", DropReason.NOT_MSGPACK),
    ("trailing bytes", encode(STATE) + b"\x00", DropReason.TRAILING_BYTES),
    ("two messages in one datagram", encode(COMMAND) + encode(COMMAND), DropReason.TRAILING_BYTES),
    ("top level array", msgpack.packb([1, "STATE", SESSION]), DropReason.NOT_A_MAP),
    ("top level int", msgpack.packb(5), DropReason.NOT_A_MAP),
    ("unknown message type", with_fields(STATE, type="PING"), DropReason.UNKNOWN_TYPE),
    ("type code not a string", with_fields(STATE, type=4), DropReason.UNKNOWN_TYPE),
    ("type code missing", without_field(STATE, "type"), DropReason.UNKNOWN_TYPE),
    ("wrong version", with_fields(STATE, v=2), DropReason.UNKNOWN_VERSION),
    ("version as bool", with_fields(STATE, v=True), DropReason.UNKNOWN_VERSION),
    ("version as float", with_fields(STATE, v=1.0), DropReason.UNKNOWN_VERSION),
    ("version missing", without_field(STATE, "v"), DropReason.UNKNOWN_VERSION),
    ("missing field", without_field(STATE, "thrust"), DropReason.MISSING_FIELD),
    ("missing session", without_field(COMMAND, "session"), DropReason.MISSING_FIELD),
    ("extra field", with_fields(STATE, battery=0.9), DropReason.EXTRA_FIELD),
    ("field of another type", with_fields(COMMAND, thrust=1.0), DropReason.EXTRA_FIELD),
    ("binary key instead of string", msgpack.packb({**body_of(COMMAND), b"yaw": 0.0}), DropReason.EXTRA_FIELD),
    ("string for int", with_fields(STATE, seq="7"), DropReason.WRONG_TYPE),
    ("bool for int", with_fields(STATE, seq=True), DropReason.WRONG_TYPE),
    ("string for float", with_fields(STATE, t="0.5"), DropReason.WRONG_TYPE),
    ("nil for float", with_fields(STATE, thrust=None), DropReason.WRONG_TYPE),
    ("bin for string", with_fields(Bye(SESSION, "x"), reason=b"x"), DropReason.WRONG_TYPE),
    ("map for vector", with_fields(STATE, pos={"x": 1.0}), DropReason.WRONG_TYPE),
    ("float for vector", with_fields(STATE, pos=1.0), DropReason.WRONG_TYPE),
    ("array for params map", with_fields(HELLO, params=[["mass", 1.2]]), DropReason.WRONG_TYPE),
    ("vector too short", with_fields(STATE, pos=[1.0, 2.0]), DropReason.WRONG_LENGTH),
    ("vector too long", with_fields(COMMAND, a=[0.0, 0.0, 0.0, 0.0]), DropReason.WRONG_LENGTH),
    ("oversized array", with_fields(STATE, pos=[0.0] * 100), DropReason.TOO_LARGE),
    ("oversized map", with_fields(HELLO, params={f"p{i}": 1.0 for i in range(40)}), DropReason.TOO_LARGE),
    ("oversized string", with_fields(Bye(SESSION), reason="x" * 1000), DropReason.TOO_LARGE),
    ("array header claiming 2**32 - 1", raw_map(STATE, "pos", b"\xa3pos\xdd\xff\xff\xff\xff"), DropReason.TOO_LARGE),
    ("string too long for its field", with_fields(Bye(SESSION), reason="x" * 300), DropReason.WRONG_LENGTH),
    ("NaN", with_fields(STATE, t=math.nan), DropReason.NAN),
    ("NaN in a vector", with_fields(COMMAND, a=[0.0, math.nan, 0.0]), DropReason.NAN),
    ("Inf", with_fields(STATE, thrust=math.inf), DropReason.INF),
    ("-Inf in a vector", with_fields(STATE, vel=[0.0, 0.0, -math.inf]), DropReason.INF),
    ("position beyond cap", with_fields(STATE, pos=[1e7, 0.0, 0.0]), DropReason.MAGNITUDE),
    ("acceleration beyond cap", with_fields(COMMAND, a=[0.0, 0.0, -1e4]), DropReason.MAGNITUDE),
    ("negative time", with_fields(COMMAND, t=-1.0), DropReason.MAGNITUDE),
    ("negative thrust", with_fields(STATE, thrust=-0.5), DropReason.MAGNITUDE),
    ("huge integer seq", with_fields(STATE, seq=2**64 - 1), DropReason.INT_RANGE),
    ("seq at 2**63", with_fields(COMMAND, seq=2**63), DropReason.INT_RANGE),
    ("negative seq", with_fields(COMMAND, seq=-1), DropReason.INT_RANGE),
    ("huge integer for float", with_fields(COMMAND, t=2**60), DropReason.INT_RANGE),
    ("negative session", with_fields(COMMAND, session=-5), DropReason.INT_RANGE),
    ("unknown flag bit", with_fields(STATE, flags=4), DropReason.BAD_VALUE),
    ("unknown mode", with_fields(HELLO, mode="turbo"), DropReason.BAD_VALUE),
    ("control character in text", with_fields(Bye(SESSION), reason="a\x00b"), DropReason.BAD_VALUE),
    ("ext type", with_fields(STATE, t=msgpack.ExtType(5, b"\x00" * 8)), DropReason.EXT_TYPE),
    ("timestamp ext", with_fields(STATE, t=msgpack.Timestamp(1, 0)), DropReason.EXT_TYPE),
    ("empty ext", raw_map(STATE, "t", b"\xa1t\xc7\x00\x05"), DropReason.EXT_TYPE),
    ("nesting in a vector", with_fields(STATE, pos=[[[1.0]], 2.0, 3.0]), DropReason.TOO_DEEP),
    ("nesting in a scalar field", with_fields(STATE, t=[[0.5]]), DropReason.TOO_DEEP),
    ("nesting in params", with_fields(HELLO, params={"mass": [1.2]}), DropReason.TOO_DEEP),
    ("deep nesting, 100 levels", nested(STATE, "pos", 100), DropReason.TOO_DEEP),
    ("deep nesting, 1300 levels", nested(Bye(SESSION), "reason", 1300), DropReason.TOO_DEEP),
    ("integer map key", msgpack.packb({**body_of(STATE), 1: 2}), DropReason.BAD_KEY),
    ("duplicate key", raw_map(STATE, "t", b"\xa1t\xcb" + bytes(8), b"\xa1t\xcb" + bytes(8)), DropReason.DUPLICATE_KEY),
    ("duplicate key under a map16 header", as_map16(raw_map(STATE, "t", b"\xa1t\xcb" + bytes(8),
                                                            b"\xa1t\xcb" + bytes(8))), DropReason.DUPLICATE_KEY),
    ("duplicate parameter name", raw_map(HELLO, "params", msgpack.packb("params") + b"\x82"
                                         + 2 * (msgpack.packb("mass") + msgpack.packb(1.5))), DropReason.DUPLICATE_KEY),
    ("invalid UTF-8", with_fields(Bye(SESSION), reason="ab")[:-2] + b"\xff\xfe", DropReason.BAD_UTF8),
]


def test_malformed_cases_cover_every_decoding_reason() -> None:
    filtering = {DropReason.WRONG_SESSION, DropReason.WRONG_PEER, DropReason.STALE}
    filtering |= {DropReason.DUPLICATE, DropReason.UNEXPECTED, DropReason.SEQ_JUMP}
    # the signature's reasons are tests/test_auth.py's
    filtering |= {DropReason.UNSIGNED, DropReason.BAD_TAG, DropReason.REPLAY, DropReason.STALE_STAMP}
    assert {reason for _, _, reason in MALFORMED} == set(DropReason) - filtering


@pytest.mark.parametrize(("data", "reason"), [case[1:] for case in MALFORMED], ids=[case[0] for case in MALFORMED])
def test_malformed_datagram_is_rejected_with_its_reason(data: bytes, reason: DropReason) -> None:
    with pytest.raises(DecodeError) as info:
        decode(data)
    assert info.value.reason is reason


def test_duplicate_key_case_really_repeats_a_key() -> None:
    data = MALFORMED[[case[0] for case in MALFORMED].index("duplicate key")][1]
    pairs = msgpack.unpackb(data, object_pairs_hook=list)
    assert [key for key, _ in pairs].count("t") == 2
    assert msgpack.unpackb(as_map16(data), object_pairs_hook=list) == pairs


@pytest.mark.parametrize("msg", [STATE, COMMAND, HELLO, Bye(SESSION)], ids=lambda msg: msg.TYPE_CODE)
def test_wrong_session_is_rejected_and_right_session_accepted(msg: object) -> None:
    data = encode(msg)
    assert decode(data, session=SESSION) == msg
    with pytest.raises(DecodeError) as info:
        decode(data, session=SESSION + 1)
    assert info.value.reason is DropReason.WRONG_SESSION


def test_int_on_the_wire_for_a_float_is_accepted_as_float() -> None:
    state = decode(with_fields(STATE, t=2, pos=[1, 2, 3]))
    assert state.t == 2.0 and type(state.t) is float
    assert state.pos == (1.0, 2.0, 3.0)


# ---------------------------------------------------------------- fuzzing: nothing but DecodeError escapes


def decode_or_reason(data: bytes) -> object:
    try:
        return decode(data)
    except DecodeError as exc:
        assert isinstance(exc.reason, DropReason)
        return exc.reason


@seeded(1500)
@given(st.binary(max_size=MAX_DATAGRAM + 16))
def test_random_bytes_raise_only_decode_error(data: bytes) -> None:
    result = decode_or_reason(data)
    if isinstance(result, MESSAGE_TYPES):
        assert decode(encode(result)) == result


@seeded(1500)
@given(messages, st.data())
def test_mutated_datagrams_raise_only_decode_error(msg: object, data: st.DataObject) -> None:
    datagram = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 4), label="mutations")):
        kind = data.draw(st.sampled_from(["flip", "set", "insert", "delete", "truncate"]), label="kind")
        at = data.draw(st.integers(0, max(len(datagram) - 1, 0)), label="at")
        byte = data.draw(st.integers(0, 255), label="byte")
        if kind == "flip" and datagram:
            datagram[at] ^= 1 << (byte % 8)
        elif kind == "set" and datagram:
            datagram[at] = byte
        elif kind == "insert":
            datagram.insert(at, byte)
        elif kind == "delete" and datagram:
            del datagram[at]
        elif kind == "truncate":
            del datagram[at:]
    result = decode_or_reason(bytes(datagram))
    if isinstance(result, MESSAGE_TYPES):
        assert decode(encode(result)) == result


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=12)
    | st.binary(max_size=12)
    | st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=8)),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=6), children, max_size=5),
    max_leaves=12,
)


@seeded(1500)
@given(messages, st.data())
def test_fields_replaced_by_arbitrary_values_raise_only_decode_error(msg: object, data: st.DataObject) -> None:
    body = body_of(msg)
    key = data.draw(st.sampled_from([*sorted(body), "extra"]), label="key")
    if data.draw(st.booleans(), label="delete"):
        body.pop(key, None)
    else:
        body[key] = data.draw(msgpack_values, label="value")
    result = decode_or_reason(msgpack.packb(body))
    if isinstance(result, MESSAGE_TYPES):
        assert decode(encode(result)) == result
