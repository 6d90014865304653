"""Encoding and strict decoding of one message per datagram (DESIGN.md "Wire protocol").

A datagram is one msgpack map: the protocol version under "v", the type code under "type", and the
message's fields under their names (vectors as arrays, HELLO's params as a map). `decode` accepts only
what `encode` could have produced for a valid message: any other input raises `DecodeError`, whose
reason is one `DropReason`; no other exception leaves it for any input bytes.
"""

from __future__ import annotations

import functools
import itertools
import operator
import struct
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import msgpack

from protocol.errors import DecodeError, DropReason, EncodeError, InvalidMessage
from protocol.messages import (
    _KNOWN_FLAGS,
    ANGLE_CAP,
    MAX_PARAMS,
    MAX_TEXT_LEN,
    MAX_VARIABLES,
    MESSAGE_TYPES,
    POS_CAP,
    RATE_CAP,
    SEQ_LIMIT,
    SESSION_LIMIT,
    THRUST_MAX,
    TIME_MAX,
    VEL_CAP,
    Command,
    Hello,
    Message,
    State,
)

PROTOCOL_VERSION = 1
MAX_DATAGRAM = 1400  # bytes, the largest datagram sent or accepted
VERSION_KEY = "v"
TYPE_KEY = "type"


class _Spec:
    """What the codec needs of one message class: its code and its field names in order."""

    __slots__ = ("cls", "code", "names", "n_keys", "values")

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        self.code: str = cls.TYPE_CODE
        self.names = tuple(f.name for f in fields(cls))
        self.n_keys = len(self.names) + 2  # the fields, the version and the type code
        self.values = operator.itemgetter(*self.names)  # body -> tuple of field values, in order


_BY_CLASS = {cls: _Spec(cls) for cls in MESSAGE_TYPES}
_BY_CODE = {spec.code: spec for spec in _BY_CLASS.values()}


class _Hot:
    """The fixed layout of a COMMAND or a STATE datagram, the two messages of every lockstep tick, packed and
    unpacked with `struct` instead of through a map: what msgpack.packb makes of the message's map, byte for
    byte. The map header, version, type code and the key "session"; the session id; the key "seq"; seq; then
    each float field's key and its float64s (a vector's under an array header of 3); for a STATE, last, the key
    "flags" and the flags. The ints (session, seq, flags) have msgpack's variable width, the floats are float64
    always (msgpack packs every Python float so)."""

    __slots__ = ("head", "floats", "seps", "tail_key")

    def __init__(self, cls: type[Command] | type[State], float_fields: tuple[tuple[str, int], ...],
                 tail_key: str | None) -> None:
        spec = _BY_CLASS[cls]
        self.head = (bytes([0x80 | spec.n_keys]) + msgpack.packb(VERSION_KEY) + msgpack.packb(PROTOCOL_VERSION)
                     + msgpack.packb(TYPE_KEY) + msgpack.packb(spec.code) + msgpack.packb("session"))
        seps: list[bytes] = []
        for name, width in float_fields:  # width 1: a float, 3: a vector of three
            seps.append(msgpack.packb(name) + (b"\x93" if width == 3 else b"") + b"\xcb")
            seps += [b"\xcb"] * (width - 1)
        self.seps = tuple(seps)
        self.floats = struct.Struct(">" + "".join(f"{len(sep)}sd" for sep in seps))
        self.tail_key = None if tail_key is None else msgpack.packb(tail_key)


_SEQ_KEY = msgpack.packb("seq")
_HOT_COMMAND = _Hot(Command, (("t", 1), ("a", 3), ("yaw", 1)), None)
_HOT_STATE = _Hot(State, (("t", 1), ("pos", 3), ("vel", 3), ("att", 3), ("rates", 3), ("thrust", 1)), "flags")
_UINT8, _UINT16, _UINT32, _UINT64 = 0xCC, 0xCD, 0xCE, 0xCF  # msgpack unsigned int headers
_UINT_WIDTHS = {_UINT8: 1, _UINT16: 2, _UINT32: 4, _UINT64: 8}  # header -> bytes of the int after it


def _packed_uint(n: int) -> bytes:
    """msgpack's packing of an int in [0, 2**64): the narrowest form that holds it."""
    if n < 0x80:
        return bytes((n,))
    if n < 0x100:
        return bytes((_UINT8, n))
    if n < 0x10000:
        return b"\xcd" + n.to_bytes(2, "big")
    if n < 0x100000000:
        return b"\xce" + n.to_bytes(4, "big")
    return b"\xcf" + n.to_bytes(8, "big")


def _unpacked_uint(data: bytes, at: int) -> tuple[int, int]:
    """The non-negative int at `at` and the offset after it, in any of msgpack's widths; (-1, at) for anything
    else (a negative int, another type, the end of the data)."""
    if at >= len(data):
        return -1, at
    first = data[at]
    if first < 0x80:
        return first, at + 1
    width = _UINT_WIDTHS.get(first)
    if width is None or at + 1 + width > len(data):
        return -1, at
    return int.from_bytes(data[at + 1:at + 1 + width], "big"), at + 1 + width


_STATE_HEAD, _STATE_FLOATS, _STATE_TAIL = _HOT_STATE.head, _HOT_STATE.floats, _HOT_STATE.tail_key
_STATE_SEPS = _HOT_STATE.seps
_S0, _S1, _S2, _S3, _S4, _S5, _S6, _S7, _S8, _S9, _S10, _S11, _S12, _S13 = _STATE_SEPS
_COMMAND_HEAD, _COMMAND_FLOATS = _HOT_COMMAND.head, _HOT_COMMAND.floats
_COMMAND_SEPS = _HOT_COMMAND.seps
_C0, _C1, _C2, _C3, _C4 = _COMMAND_SEPS


_session_packed: tuple[int | None, bytes] = (None, b"")  # the last session packed, then the key "seq"


def _session_and_seq_key(session: int) -> bytes:
    """msgpack's packing of `session`, then the key "seq": the same for every COMMAND and STATE of a session,
    so the last one is kept (read once: a thread that replaces it meanwhile costs a packing, never a mix-up)."""
    global _session_packed
    kept = _session_packed
    if kept[0] != session:
        kept = _session_packed = (session, _packed_uint(session) + _SEQ_KEY)
    return kept[1]


def _encode_state(session: int, seq: int, t: float, px: float, py: float, pz: float, vx: float, vy: float,
                  vz: float, ax: float, ay: float, az: float, p: float, q: float, r: float, thrust: float,
                  flags: int) -> bytes:
    """A STATE's datagram in the hot layout, from values its message stores (checked already)."""
    return b"".join((_STATE_HEAD, _session_and_seq_key(session), _packed_uint(seq), _STATE_FLOATS.pack(
        _S0, t, _S1, px, _S2, py, _S3, pz, _S4, vx, _S5, vy, _S6, vz, _S7, ax, _S8, ay, _S9, az, _S10, p,
        _S11, q, _S12, r, _S13, thrust), _STATE_TAIL, bytes((flags,)) if flags < 0x80 else _packed_uint(flags)))


_STATE_OUTPUTS = 13  # encode_state's values: pos, vel, att, rates, thrust


def encode_state(session: int, seq: int, t: float, values: Sequence[float], flags: int = 0) -> bytes:
    """The datagram of State(session, seq, t, values[0:3], values[3:6], values[6:9], values[9:12], values[12],
    flags), byte for byte `encode` of that message, without building it: the plant's STATE of every step, from
    the FMU's 13 outputs (plant_fmu.plant.Plant.step_outputs). Raises InvalidMessage as that State would."""
    if len(values) != _STATE_OUTPUTS:  # State would refuse the vectors its slices of `values` make
        raise InvalidMessage(DropReason.WRONG_LENGTH, "values",
                             f"{len(values)} entries, expected {_STATE_OUTPUTS} (pos, vel, att, rates, thrust)")
    px, py, pz, vx, vy, vz, ax, ay, az, p, q, r, thrust = values
    if (type(t) is type(px) is type(py) is type(pz) is type(vx) is type(vy) is type(vz) is type(ax) is type(ay)
            is type(az) is type(p) is type(q) is type(r) is type(thrust) is float
            and type(session) is int and type(seq) is int and type(flags) is int
            and 0 <= session < SESSION_LIMIT and 0 <= seq < SEQ_LIMIT and flags >= 0 and not flags & ~_KNOWN_FLAGS
            and 0.0 <= t <= TIME_MAX and 0.0 <= thrust <= THRUST_MAX
            and -POS_CAP <= px <= POS_CAP and -POS_CAP <= py <= POS_CAP and -POS_CAP <= pz <= POS_CAP
            and -VEL_CAP <= vx <= VEL_CAP and -VEL_CAP <= vy <= VEL_CAP and -VEL_CAP <= vz <= VEL_CAP
            and -ANGLE_CAP <= ax <= ANGLE_CAP and -ANGLE_CAP <= ay <= ANGLE_CAP and -ANGLE_CAP <= az <= ANGLE_CAP
            and -RATE_CAP <= p <= RATE_CAP and -RATE_CAP <= q <= RATE_CAP and -RATE_CAP <= r <= RATE_CAP):
        # What State's checks would store as it is: pack it as `encode` packs that State
        return _encode_state(session, seq, t, px, py, pz, vx, vy, vz, ax, ay, az, p, q, r, thrust, flags)
    # Anything else the State's own checks take: raise its InvalidMessage, or encode what it stores
    return encode(State(session, seq, t, values[0:3], values[3:6], values[6:9], values[9:12], thrust, flags))


_STATE_SIZE, _COMMAND_SIZE = _STATE_FLOATS.size, _COMMAND_FLOATS.size


def _decode_hot(data: bytes, session: int | None) -> Message | None:
    """The COMMAND or STATE in `data` when it has exactly the hot layout and its message's constructor takes
    the values (the very checks the map's values would go through); None for anything else, which `decode` then
    takes the whole way, to accept it or to name the reason it drops it. So this path changes no outcome, only
    its cost."""
    if data.startswith(_STATE_HEAD):
        at, state = len(_STATE_HEAD), True
    elif data.startswith(_COMMAND_HEAD):
        at, state = len(_COMMAND_HEAD), False
    else:
        return None
    if session is None:
        sid, at = _unpacked_uint(data, at)
        if not data.startswith(_SEQ_KEY, at):
            return None
        at += len(_SEQ_KEY)
    else:  # the session expected, in its narrowest form (another width is taken the general way)
        if type(session) is not int or not 0 <= session < SESSION_LIMIT:
            return None  # no datagram can carry it: the general way drops it as from a wrong session
        prefix = _session_and_seq_key(session)
        if not data.startswith(prefix, at):
            return None
        sid, at = session, at + len(prefix)
    seq, at = _unpacked_uint(data, at)
    if state:
        end = at + _STATE_SIZE
        if not data.startswith(_STATE_TAIL, end):
            return None
        end += len(_STATE_TAIL)
        if end + 1 == len(data) and data[end] < 0x80:  # flags as msgpack packs every value State allows
            flags = data[end]
        else:
            flags, end = _unpacked_uint(data, end)
            if end != len(data):
                return None
        values = _STATE_FLOATS.unpack_from(data, at)
        if values[0::2] != _STATE_SEPS:
            return None
        try:  # the floats are values[1::2]: t, pos, vel, att, rates, thrust
            return State(sid, seq, values[1], values[3:8:2], values[9:14:2], values[15:20:2], values[21:26:2],
                         values[27], flags)
        except InvalidMessage:
            return None
    if at + _COMMAND_SIZE != len(data):
        return None
    values = _COMMAND_FLOATS.unpack_from(data, at)
    if values[0::2] != _COMMAND_SEPS:
        return None
    try:
        return Command(sid, seq, values[1], values[3:8:2], values[9])
    except InvalidMessage:
        return None


_SEQ_FORMS = ((None, 0), (_UINT8, 1), (_UINT16, 2), (_UINT32, 4), (_UINT64, 8))  # msgpack's forms of an int:
# its header byte (None: a positive fixint, the int itself) and the bytes of its big-endian value after it
_WIDE_LIMITS = (0x80, 0x100, 0x10000, 0x100000000)  # the first int of each form but the fixint
_EXACT_SEQ = 2**53  # seqs below this are exact in the float64 rows of encode_exchanges
_COMMAND_VALUES, _STATE_VALUES = 5, 14  # t, a, yaw; t, pos, vel, att, rates, thrust


def _hot_fields(tag: str, hot: _Hot, head: bytes, seq_form: tuple[int | None, int]) -> tuple[list, bytes]:
    """numpy record fields that lay out one hot message as `encode` packs it, and the bytes of a record of
    them with zeros where seq and the floats go: the bytes up to seq (constants, "c" fields), seq ("s"),
    then each separator and its big-endian float64 ("f" fields)."""
    header, width = seq_form
    fields_: list = [(f"c{tag}head", "u1", (len(head),))]
    template = [head]
    if header is not None:
        fields_.append((f"c{tag}seqh", "u1"))
        template.append(bytes((header,)))
    fields_.append((f"s{tag}seq", "u1" if header is None else f">u{width}"))
    template.append(bytes(max(1, width)))
    for i, sep in enumerate(hot.seps):
        fields_ += [(f"c{tag}sep{i}", "u1", (len(sep),)), (f"f{tag}{i}", ">f8")]
        template += [sep, bytes(8)]
    return fields_, b"".join(template)


@functools.lru_cache(maxsize=16)
def _exchange_record(session: int, command_form: tuple[int | None, int], state_form: tuple[int | None, int],
                     flags: int) -> tuple[Any, bytes]:
    """The numpy record dtype of one COMMAND/STATE pair of a session, for the given forms of their seqs, and one
    such record with every constant in place (the session, keys, headers, separators, the flags)."""
    import numpy as np

    packed = _packed_uint(session)
    command, command_bytes = _hot_fields("command", _HOT_COMMAND, _HOT_COMMAND.head + packed + _SEQ_KEY,
                                         command_form)
    state, state_bytes = _hot_fields("state", _HOT_STATE, _HOT_STATE.head + packed + _SEQ_KEY, state_form)
    tail = _HOT_STATE.tail_key + _packed_uint(flags)
    dtype = np.dtype([*command, *state, ("cstatetail", "u1", (len(tail),))])
    template = command_bytes + state_bytes + tail
    assert dtype.itemsize == len(template)
    return dtype, template


def encode_exchanges(exchanges: Sequence[tuple[Command, State]]) -> bytes:
    """The datagrams of lockstep COMMAND/STATE pairs, one after another: b"".join(encode(c) + encode(s)) byte for
    byte, packed in bulk. Every pair's numbers go into one float64 row (a seq below 2**53 is exact there), the
    rows into numpy records laid out as the hot layout's bytes (one record dtype per run of pairs with the same
    forms of seq, its constants copied from one template record), and those out as bytes. Pairs of more than
    one session or flags value, or with a seq too large for a float row, are packed one by one (no lockstep
    run has them)."""
    if not exchanges:
        return b""
    import numpy as np  # here: the plant process, which encodes one datagram at a time, never loads it for this

    command, state = exchanges[0]
    session, flags = command.session, state.flags
    rows = [(c.seq, c.t, *c.a, c.yaw, s.seq, s.t, *s.pos, *s.vel, *s.att, *s.rates, s.thrust) for c, s in exchanges]
    width = 2 + _COMMAND_VALUES + _STATE_VALUES
    # fromiter over the flat values: a third of np.array's time on a list of tuples
    table = np.fromiter(itertools.chain.from_iterable(rows), np.float64, len(rows) * width).reshape(-1, width)
    seqs = table[:, ::1 + _COMMAND_VALUES][:, :2]  # columns 0 and 6: the COMMAND's seq and the STATE's
    if (seqs.max() >= _EXACT_SEQ or any(c.session != session or s.session != session or s.flags != flags
                                        for c, s in exchanges)):
        return b"".join(encode(c) + encode(s) for c, s in exchanges)
    seqs = seqs.astype(np.uint64)
    kinds = np.searchsorted(_WIDE_LIMITS, seqs, side="right")  # each seq's form: an index into _SEQ_FORMS
    key = kinds[:, 0] * len(_SEQ_FORMS) + kinds[:, 1]  # the pair of forms
    starts = [0, *(np.flatnonzero(key[1:] != key[:-1]) + 1).tolist(), len(exchanges)]
    parts = []
    for start, end in itertools.pairwise(starts):
        block, seq = table[start:end], seqs[start:end]
        dtype, template = _exchange_record(session, _SEQ_FORMS[kinds[start, 0]], _SEQ_FORMS[kinds[start, 1]], flags)
        records = np.frombuffer(bytearray(template * (end - start)), dtype=dtype)
        records["scommandseq"], records["sstateseq"] = seq[:, 0], seq[:, 1]
        for i in range(_COMMAND_VALUES):
            records[f"fcommand{i}"] = block[:, 1 + i]
        for i in range(_STATE_VALUES):
            records[f"fstate{i}"] = block[:, 2 + _COMMAND_VALUES + i]
        parts.append(records.tobytes())
    return b"".join(parts)


def encode(msg: Message) -> bytes:
    """The datagram of `msg`. Raises EncodeError for a non-message or a datagram over MAX_DATAGRAM bytes."""
    kind = type(msg)
    if kind is Command:
        ax, ay, az = msg.a
        return b"".join((_COMMAND_HEAD, _session_and_seq_key(msg.session), _packed_uint(msg.seq),
                         _COMMAND_FLOATS.pack(_C0, msg.t, _C1, ax, _C2, ay, _C3, az, _C4, msg.yaw)))
    if kind is State:
        return _encode_state(msg.session, msg.seq, msg.t, *msg.pos, *msg.vel, *msg.att, *msg.rates, msg.thrust,
                             msg.flags)
    spec = _BY_CLASS.get(kind)
    if spec is None:
        raise EncodeError(f"not a protocol message: {type(msg).__name__}")
    body: dict[str, object] = {VERSION_KEY: PROTOCOL_VERSION, TYPE_KEY: spec.code}
    for name in spec.names:
        body[name] = getattr(msg, name)
    if spec.cls is Hello:
        body["params"] = dict(msg.params)
    data = msgpack.packb(body)
    if len(data) > MAX_DATAGRAM:
        raise EncodeError(f"{spec.code} datagram of {len(data)} bytes exceeds {MAX_DATAGRAM}")
    return data


class _ExtRejected(Exception):
    """Raised by the ext hook: no msgpack ext type is part of the protocol."""


class _DuplicateKey(Exception):
    """Raised by the map hook when a map repeats a key."""


def _reject_ext(code: int, data: bytes) -> object:
    raise _ExtRejected(code)


def _unique_map(pairs: list[tuple[object, object]]) -> dict[object, object]:
    mapping = dict(pairs)
    if len(mapping) != len(pairs):
        raise _DuplicateKey
    return mapping


_UNPACK_OPTIONS = {
    "raw": False,
    "strict_map_key": True,
    "use_list": False,  # arrays come back as tuples, the messages' vector type
    "ext_hook": _reject_ext,
    "max_array_len": MAX_VARIABLES,
    "max_map_len": MAX_PARAMS,
    "max_str_len": 4 * MAX_TEXT_LEN,  # bytes: the longest text field in UTF-8
    "max_bin_len": MAX_DATAGRAM,  # no field is binary: a bin is a wrong type, reported by validation
    "max_ext_len": 0,  # ext values with data are rejected by this limit, empty ones by the hook
}
# Duplicate keys: a Python object_pairs_hook on every map costs as much as the rest of unpacking, so the
# top-level map is checked against the entry count in its header instead, and only a HELLO (the one message
# with a nested map, its params) is unpacked again with the hook.
_CHECKED_UNPACK_OPTIONS = {**_UNPACK_OPTIONS, "object_pairs_hook": _unique_map}
_FIXMAP, _FIXMAP_LAST, _MAP16, _MAP32 = 0x80, 0x8F, 0xDE, 0xDF  # msgpack map headers


def _unpack_failure(text: str) -> DropReason:
    """Reason for a ValueError of msgpack.unpackb, which uses that one class for several failures."""
    if "incomplete input" in text:
        return DropReason.TRUNCATED
    if "max_ext_len" in text or "timestamp" in text:
        return DropReason.EXT_TYPE
    if "exceeds max_" in text:
        return DropReason.TOO_LARGE
    if "map key" in text:
        return DropReason.BAD_KEY
    return DropReason.NOT_MSGPACK


def _declared_map_length(data: bytes) -> int:
    """Entries the header of a datagram that unpacked to a map says it has."""
    first = data[0]
    if _FIXMAP <= first <= _FIXMAP_LAST:
        return first - _FIXMAP
    if first == _MAP16:
        return int.from_bytes(data[1:3], "big")
    if first == _MAP32:
        return int.from_bytes(data[1:5], "big")
    raise AssertionError(f"a map header cannot start with {first:#04x}")


def _unpack(data: bytes, options: dict[str, object] = _UNPACK_OPTIONS) -> object:
    try:
        return msgpack.unpackb(data, **options)
    except _ExtRejected:
        raise DecodeError(DropReason.EXT_TYPE) from None
    except _DuplicateKey:
        raise DecodeError(DropReason.DUPLICATE_KEY) from None
    except msgpack.ExtraData:
        raise DecodeError(DropReason.TRAILING_BYTES) from None
    except msgpack.StackError:
        raise DecodeError(DropReason.TOO_DEEP) from None
    except msgpack.FormatError:
        raise DecodeError(DropReason.NOT_MSGPACK) from None
    except UnicodeDecodeError:
        raise DecodeError(DropReason.BAD_UTF8) from None
    except ValueError as exc:
        raise DecodeError(_unpack_failure(str(exc)), str(exc)) from None
    except Exception as exc:  # msgpack documents that "other exceptions can be raised during unpacking"
        raise DecodeError(DropReason.NOT_MSGPACK, f"{type(exc).__name__}: {exc}") from None


def decode(data: bytes, session: int | None = None) -> Message:
    """The message in one datagram (bytes or any buffer, e.g. a memoryview of a receive buffer).

    With `session` given, a valid message of another session raises DecodeError(WRONG_SESSION).
    Raises DecodeError and nothing else.
    """
    if len(data) > MAX_DATAGRAM:
        raise DecodeError(DropReason.OVERSIZE, f"{len(data)} bytes")
    hot = _decode_hot(data if type(data) is bytes else bytes(data), session)
    if hot is not None:
        return hot
    body = _unpack(data)
    if type(body) is not dict:
        raise DecodeError(DropReason.NOT_A_MAP, type(body).__name__)
    if len(body) != _declared_map_length(data):
        raise DecodeError(DropReason.DUPLICATE_KEY)
    version = body.get(VERSION_KEY)
    if type(version) is not int or version != PROTOCOL_VERSION:
        raise DecodeError(DropReason.UNKNOWN_VERSION, repr(version))
    code = body.get(TYPE_KEY)
    spec = _BY_CODE.get(code) if type(code) is str else None
    if spec is None:
        raise DecodeError(DropReason.UNKNOWN_TYPE, repr(code))
    try:
        values = spec.values(body)
    except KeyError as exc:
        raise DecodeError(DropReason.MISSING_FIELD, f"{spec.code}.{exc.args[0]}") from None
    if len(body) != spec.n_keys:
        extra = set(body) - set(spec.names) - {VERSION_KEY, TYPE_KEY}
        raise DecodeError(DropReason.EXTRA_FIELD, f"{spec.code}: {sorted(map(repr, extra))}")
    if spec.cls is Hello:
        if type(body["params"]) is not dict:
            # The constructor also takes (name, value) pairs; the wire form is a map only.
            raise DecodeError(DropReason.WRONG_TYPE, "HELLO.params: expected a map")
        _unpack(data, _CHECKED_UNPACK_OPTIONS)  # a repeated parameter name
    try:
        msg = spec.cls(*values)
    except InvalidMessage as exc:
        raise DecodeError(exc.reason, f"{spec.code}.{exc}") from None
    if session is not None and msg.session != session:
        raise DecodeError(DropReason.WRONG_SESSION, f"{msg.session:#x}, expected {session:#x}")
    return msg
