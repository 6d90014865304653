"""The codec's fixed-layout path for COMMAND and STATE (protocol/codec.py `_Hot`) against the general one: the
same bytes out, and for any datagram in, the same message or the same drop reason."""

from __future__ import annotations

import dataclasses
import math
import random

import msgpack
import numpy as np
import pytest

from protocol import codec
from protocol.errors import DecodeError, InvalidMessage
from protocol.messages import ANGLE_CAP, POS_CAP, RATE_CAP, THRUST_MAX, TIME_MAX, VEL_CAP, Command, State

SESSION = 0x5EED_0F_C0DE
WIDTHS = (0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 1)  # every msgpack uint width's edges


def mapped(msg: Command | State) -> bytes:
    """msgpack's packing of the message's map, as the codec packs the other messages."""
    spec = codec._BY_CLASS[type(msg)]
    return msgpack.packb({"v": codec.PROTOCOL_VERSION, "type": spec.code,
                          **{name: getattr(msg, name) for name in spec.names}})


def outcome(data: bytes, session: int | None, *, hot: bool, monkeypatch: pytest.MonkeyPatch):
    with monkeypatch.context() as patched:
        if not hot:
            patched.setattr(codec, "_decode_hot", lambda data, session: None)
        try:
            msg = codec.decode(data, session)
        except DecodeError as exc:
            return "dropped", exc.reason
    return "accepted", msg, tuple(type(getattr(msg, name)) for name in codec._BY_CLASS[type(msg)].names)


def messages(rng: random.Random, n: int) -> list[Command | State]:
    def real() -> float:
        return rng.choice([0.0, -0.0, 1.5, rng.uniform(-1e3, 1e3), rng.uniform(-1.0, 1.0)])

    def vec() -> tuple[float, float, float]:
        return (real(), real(), real())

    found: list[Command | State] = []
    for _ in range(n):
        session, seq = rng.choice(WIDTHS + (2**64 - 1,)), rng.choice(WIDTHS)
        if rng.random() < 0.5:
            found.append(Command(session, seq, abs(real()), vec(), real()))
        else:
            found.append(State(session, seq, abs(real()), vec(), vec(), vec(), vec(), abs(real()), rng.choice([0, 1])))
    return found


def test_the_hot_encoding_is_msgpacks_packing_of_the_map() -> None:
    for msg in messages(random.Random(15), 2000):
        assert codec.encode(msg) == mapped(msg)
        assert codec.decode(codec.encode(msg), msg.session) == msg
        assert codec._decode_hot(codec.encode(msg), msg.session) == msg  # taken by the fixed layout, not the map


def test_every_mutated_datagram_decodes_as_through_the_map(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = random.Random(16)
    taken = 0
    for msg in messages(rng, 1500):
        data = bytearray(codec.encode(msg))
        for _ in range(rng.randint(1, 3)):
            at = rng.randrange(len(data))
            kind = rng.random()
            if kind < 0.6:
                data[at] = rng.randrange(256)
            elif kind < 0.8:
                del data[at]
            else:
                data.insert(at, rng.randrange(256))
        for session in (None, msg.session, msg.session ^ 1):
            hot = outcome(bytes(data), session, hot=True, monkeypatch=monkeypatch)
            assert hot == outcome(bytes(data), session, hot=False, monkeypatch=monkeypatch)
            taken += hot[0] == "accepted"
    assert taken > 100  # mutations inside a float's bytes keep many datagrams valid: the accepting path is tested


def test_a_non_canonical_but_valid_datagram_is_taken_the_general_way() -> None:
    msg = Command(SESSION, 7, 0.035, (0.5, -0.25, 0.0), 0.0)
    # the same map with the fields in another order, and with an int float: msgpack, not the hot layout
    shuffled = msgpack.packb({"seq": 7, "v": 1, "type": "COMMAND", "session": SESSION, "t": 0.035,
                              "a": [0.5, -0.25, 0], "yaw": 0.0})
    assert codec.decode(shuffled, SESSION) == msg
    assert codec._decode_hot(shuffled, SESSION) is None


def test_encode_state_from_floats_is_the_states_encoding_and_refuses_what_state_refuses() -> None:
    rng = random.Random(17)
    for msg in messages(rng, 2000):
        if type(msg) is State:
            values = [*msg.pos, *msg.vel, *msg.att, *msg.rates, msg.thrust]
            assert codec.encode_state(msg.session, msg.seq, msg.t, values, msg.flags) == mapped(msg)
    values = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, 0.0, 0.0, 0.0, 9.81]
    # an exact int and a numpy float are what State stores as floats: the same bytes as the float
    for at, other in ((0, 1), (12, np.float64(9.81))):
        changed = values.copy()
        changed[at] = other
        assert codec.encode_state(SESSION, 3, 0.5, changed) == codec.encode(
            State(SESSION, 3, 0.5, changed[0:3], changed[3:6], changed[6:9], changed[9:12], changed[12]))
    for at, bad in ((0, math.nan), (4, math.inf), (7, 2e3), (12, -1.0), (5, True), (1, "1")):
        changed = values.copy()
        changed[at] = bad
        with pytest.raises(InvalidMessage) as raised:
            codec.encode_state(SESSION, 3, 0.5, changed)
        with pytest.raises(InvalidMessage) as expected:
            State(SESSION, 3, 0.5, changed[0:3], changed[3:6], changed[6:9], changed[9:12], changed[12])
        assert raised.value.reason is expected.value.reason
    for session, seq, t, flags in ((-1, 3, 0.5, 0), (SESSION, 2**63, 0.5, 0), (SESSION, 3, -0.1, 0),
                                   (SESSION, 3, 0.5, 2)):
        with pytest.raises(InvalidMessage):
            codec.encode_state(session, seq, t, values, flags)
    # at, just inside and just past each cap, and values of other kinds, in every place: encode_state packs what
    # State stores (msgpack's own packing of its map) or refuses it for State's reason
    caps = [POS_CAP] * 3 + [VEL_CAP] * 3 + [ANGLE_CAP] * 3 + [RATE_CAP] * 3 + [THRUST_MAX]
    for at, cap in enumerate(caps):
        low = 0.0 if at == 12 else -cap
        for bad in (cap, math.nextafter(cap, math.inf), low, math.nextafter(low, -math.inf), -0.0, math.nan,
                    3, True, np.float64(0.25), None):
            changed = values.copy()
            changed[at] = bad
            try:
                expected = mapped(State(SESSION, 3, 0.5, changed[0:3], changed[3:6], changed[6:9], changed[9:12],
                                        changed[12]))
            except InvalidMessage as exc:
                with pytest.raises(InvalidMessage) as raised:
                    codec.encode_state(SESSION, 3, 0.5, changed)
                assert raised.value.reason is exc.reason, (at, bad)
            else:
                assert codec.encode_state(SESSION, 3, 0.5, changed) == expected, (at, bad)
    for t in (0.0, TIME_MAX, math.nextafter(TIME_MAX, math.inf), -0.0, math.nextafter(0.0, -1.0), math.nan):
        try:
            expected = mapped(State(SESSION, 3, t, values[0:3], values[3:6], values[6:9], values[9:12], values[12]))
        except InvalidMessage as exc:
            with pytest.raises(InvalidMessage) as raised:
                codec.encode_state(SESSION, 3, t, values)
            assert raised.value.reason is exc.reason, t
        else:
            assert codec.encode_state(SESSION, 3, t, values) == expected, t
    for count in (12, 14):  # State refuses the vectors such a list slices into
        with pytest.raises(InvalidMessage, match="wrong_length"):
            codec.encode_state(SESSION, 3, 0.5, [0.0] * count)


def test_an_expected_session_no_datagram_can_carry_is_a_wrong_session_drop() -> None:
    data = codec.encode(Command(5, 1, 0.0, (0.0, 0.0, 0.0), 0.0))
    for expected in (-1, 2**64):
        with pytest.raises(DecodeError) as raised:
            codec.decode(data, expected)
        assert raised.value.reason.value == "wrong_session"


def exchanges(rng: random.Random, session: int, seqs: range, flags: int) -> list[tuple[Command, State]]:
    def real() -> float:
        return rng.choice([0.0, -0.0, 1.5, rng.uniform(-1e3, 1e3), rng.uniform(-1.0, 1.0)])

    def vec() -> tuple[float, float, float]:
        return (real(), real(), real())

    return [(Command(session, k, abs(real()), vec(), real()),
             State(session, k, abs(real()), vec(), vec(), vec(), vec(), abs(real()), flags)) for k in seqs]


@pytest.mark.parametrize("session", [0, 127, 128, SESSION, 2**64 - 1])
def test_the_bulk_encoding_of_lockstep_steps_is_each_message_s_encoding(session: int) -> None:
    rng = random.Random(session)
    for start in (0, 126, 254, 65534, 2**32 - 2, 2**53 - 2, 2**63 - 4):  # across every width of seq, and 2**53
        for flags in (0, 1):
            pairs = exchanges(rng, session, range(start, start + 4), flags)
            assert codec.encode_exchanges(pairs) == b"".join(codec.encode(c) + codec.encode(s) for c, s in pairs)
    # a COMMAND's seq and its STATE's in different forms, in every pair of forms (lockstep pairs share a seq)
    edges = (5, 200, 70000, 2**32 + 5, 2**40)
    uneven = [(c, dataclasses.replace(st, seq=other)) for (c, st), other in
              zip(exchanges(rng, session, [a for a in edges for _ in edges], 0), [b for _ in edges for b in edges],
                  strict=True)]
    assert codec.encode_exchanges(uneven) == b"".join(codec.encode(c) + codec.encode(s) for c, s in uneven)
    mixed = exchanges(rng, session, range(5), 0) + exchanges(rng, 7, range(5, 9), 1)  # packed one by one
    assert codec.encode_exchanges(mixed) == b"".join(codec.encode(c) + codec.encode(s) for c, s in mixed)
    assert codec.encode_exchanges([]) == b""
