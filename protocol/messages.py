"""The six wire messages, as frozen dataclasses validated on construction.

Field lists follow DESIGN.md "Wire protocol". Every message carries the session id; the protocol version
and the type code are added by the codec. Vectors are tuples of three floats, so messages are hashable
and compare by value. A value the protocol does not allow raises `InvalidMessage` with the `DropReason`
the decoder reports for it: validation lives here, once, for messages built locally and for decoded ones.

Numbers: a float field takes a float (or float subclass such as numpy.float64) or an int that a float
represents exactly (|n| <= 2**53), and stores a float; a bool is never a number. An int field takes an
int (or anything with `__index__`, except bool). A vector takes a tuple or list of three such floats.
"""

from __future__ import annotations

import math
import operator
import secrets
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntFlag, StrEnum
from typing import ClassVar

from protocol.errors import DropReason, InvalidMessage

# Magnitude caps: far beyond any run of this project, small enough that downstream arithmetic stays finite.
POS_CAP = 1e6  # m, |x|, |y|, |z|
VEL_CAP = 1e4  # m/s, |vx|, |vy|, |vz|
ACC_CAP = 1e3  # m/s^2, |ax|, |ay|, |az| of a command
ANGLE_CAP = 1e3  # rad, |yaw| and |phi|, |theta|, |psi| (angles need not be wrapped)
RATE_CAP = 1e4  # rad/s, |p|, |q|, |r|
THRUST_MAX = 1e6  # N, thrust in [0, THRUST_MAX]
TIME_MAX = 1e9  # s, simulated time in [0, TIME_MAX]
DT_MIN = 1e-6  # s, smallest step a HELLO may ask for
DT_MAX = 1.0  # s, largest step a HELLO may ask for
PARAM_CAP = 1e9  # |value| of an FMU parameter override
SEQ_LIMIT = 2**63  # seq in [0, SEQ_LIMIT)
SESSION_LIMIT = 2**64  # session in [0, SESSION_LIMIT)
MAX_PARAMS = 32  # parameter overrides in one HELLO
MAX_VARIABLES = 64  # bound variable names in one HELLO_ACK
MAX_NAME_LEN = 64  # characters of a parameter or variable name
MAX_TEXT_LEN = 200  # characters of a model name, guid, FMI version or BYE reason
LEASE_S = 1.0  # s of silence after which a plant lets a new HELLO take its session over
SEQ_WINDOW_S = 1.0  # s of steps a realtime seq may run ahead of the last one accepted (see seq_window)
AGE_MAX = 1e9  # s, |owner age| and |owner silence| in a BUSY
_EXACT_INT = 2**53  # largest int magnitude a float64 holds exactly
_FLAGS_LIMIT = 2**32  # flags is a 32-bit field on the wire

Vec3 = tuple[float, float, float]


class Mode(StrEnum):
    """Clock mode of a session (DESIGN.md "Two clock modes")."""

    LOCKSTEP = "lockstep"  # the plant steps once per COMMAND
    REALTIME = "realtime"  # the plant steps on its wall clock, holding the last command


class StateFlags(IntFlag):
    """Bits of `State.flags`."""

    FAILSAFE = 1  # the plant is hovering because commands stopped (realtime mode)


_KNOWN_FLAGS = sum(int(flag) for flag in StateFlags)  # every defined bit


def new_session_id() -> int:
    """A fresh random 64-bit unsigned session id from the OS's cryptographic source."""
    return secrets.randbits(64)


def seq_window(mode: Mode, dt: float) -> int:
    """How far (in seq) a COMMAND or STATE may run ahead of the last one accepted; a datagram further ahead is
    dropped (SEQ_JUMP), so one forged seq cannot push the receiver past every genuine one. Lockstep: 1, the
    controller sends COMMAND k + 1 only after STATE k. Realtime: SEQ_WINDOW_S of steps at `dt`, as lost
    datagrams leave gaps; a peer silent for longer has been given up (LOST_S)."""
    if mode is Mode.LOCKSTEP:
        return 1
    return max(1, math.ceil(SEQ_WINDOW_S / dt))


_CONTAINERS = (tuple, list, dict)


def _holds_container(value: tuple | list | dict) -> bool:
    items = value.values() if isinstance(value, dict) else value
    return any(isinstance(item, _CONTAINERS) for item in items)


def _wrong_type(field: str, value: object, expected: str, inside: bool) -> InvalidMessage:
    # No message nests containers more than one level below the top-level map: a container inside a
    # field's container, or holding one, is reported as nesting rather than as a wrong type.
    if isinstance(value, _CONTAINERS) and (inside or _holds_container(value)):
        return InvalidMessage(DropReason.TOO_DEEP, field, f"nested {type(value).__name__}")
    return InvalidMessage(DropReason.WRONG_TYPE, field, f"expected {expected}, got {type(value).__name__}")


def _as_float(field: str, value: object, inside: bool) -> float:
    """Slow path of the float checks: convert float subclasses and exact ints, reject the rest."""
    if isinstance(value, float):
        return float(value)
    if isinstance(value, int) and not isinstance(value, bool):
        if -_EXACT_INT <= value <= _EXACT_INT:
            return float(value)
        raise InvalidMessage(DropReason.INT_RANGE, field, f"integer {value} is not exactly a float")
    raise _wrong_type(field, value, "float", inside)


def _out_of_range(field: str, value: float, lo: float, hi: float) -> InvalidMessage:
    if math.isnan(value):
        return InvalidMessage(DropReason.NAN, field, "NaN")
    if math.isinf(value):
        return InvalidMessage(DropReason.INF, field, f"{value}")
    return InvalidMessage(DropReason.MAGNITUDE, field, f"{value} outside [{lo}, {hi}]")


def _real(field: str, value: object, lo: float, hi: float, inside: bool = False) -> float:
    """A float in [lo, hi]; NaN fails the comparison, so the fast path is one type test and one compare."""
    if type(value) is not float:
        value = _as_float(field, value, inside)
    if lo <= value <= hi:
        return value
    raise _out_of_range(field, value, lo, hi)


def _vec3(field: str, value: object, cap: float) -> Vec3:
    """Three floats, each in [-cap, cap]; a list is accepted and stored as a tuple."""
    if type(value) is not tuple:
        if not isinstance(value, (tuple, list)):
            raise _wrong_type(field, value, "array of 3 floats", False)
        value = tuple(value)
    if len(value) != 3:
        if _holds_container(value):
            raise _wrong_type(field, value, "array of 3 floats", False)
        raise InvalidMessage(DropReason.WRONG_LENGTH, field, f"{len(value)} entries, expected 3")
    x, y, z = value
    if (
        type(x) is float
        and type(y) is float
        and type(z) is float
        and -cap <= x <= cap
        and -cap <= y <= cap
        and -cap <= z <= cap
    ):
        return value
    return (
        _real(f"{field}[0]", x, -cap, cap, True),
        _real(f"{field}[1]", y, -cap, cap, True),
        _real(f"{field}[2]", z, -cap, cap, True),
    )


def _uint(field: str, value: object, limit: int) -> int:
    """An int in [0, limit)."""
    if type(value) is not int:
        if isinstance(value, bool):
            raise _wrong_type(field, value, "integer", False)
        try:
            value = operator.index(value)
        except TypeError:
            raise _wrong_type(field, value, "integer", False) from None
    if 0 <= value < limit:
        return value
    raise InvalidMessage(DropReason.INT_RANGE, field, f"{value} outside [0, {limit})")


def _text(field: str, value: object, max_len: int, min_len: int = 0, inside: bool = False) -> str:
    """A printable string of min_len..max_len characters."""
    if type(value) is not str:
        if not isinstance(value, str):
            raise _wrong_type(field, value, "string", inside)
        value = str(value)
    if len(value) > max_len:
        raise InvalidMessage(DropReason.WRONG_LENGTH, field, f"{len(value)} characters, at most {max_len}")
    if len(value) < min_len or not value.isprintable():
        raise InvalidMessage(DropReason.BAD_VALUE, field, f"{value!r} is empty or not printable")
    return value


def _mode(value: object) -> Mode:
    if not isinstance(value, str):
        raise _wrong_type("mode", value, "string", False)
    try:
        return Mode(value)
    except ValueError:
        raise InvalidMessage(DropReason.BAD_VALUE, "mode", f"{value!r} is not one of {list(Mode)}") from None


def _params(value: object) -> tuple[tuple[str, float], ...]:
    """Parameter overrides, from a mapping or from (name, value) pairs, sorted by name."""
    if isinstance(value, Mapping):
        pairs = list(value.items())
    elif isinstance(value, (tuple, list)):
        pairs = list(value)
    else:
        raise _wrong_type("params", value, "map of name to float", False)
    if len(pairs) > MAX_PARAMS:
        raise InvalidMessage(DropReason.WRONG_LENGTH, "params", f"{len(pairs)} entries, at most {MAX_PARAMS}")
    checked = []
    for pair in pairs:
        if not isinstance(pair, (tuple, list)) or len(pair) != 2:
            raise InvalidMessage(DropReason.WRONG_TYPE, "params", f"entry {pair!r} is not a (name, value) pair")
        name = _text("params name", pair[0], MAX_NAME_LEN, 1, True)
        checked.append((name, _real(f"params[{name}]", pair[1], -PARAM_CAP, PARAM_CAP, True)))
    checked.sort()
    if len({name for name, _ in checked}) != len(checked):
        raise InvalidMessage(DropReason.BAD_VALUE, "params", "a parameter name appears twice")
    return tuple(checked)


def _names(field: str, value: object) -> tuple[str, ...]:
    if not isinstance(value, (tuple, list)):
        raise _wrong_type(field, value, "array of strings", False)
    if len(value) > MAX_VARIABLES:
        raise InvalidMessage(DropReason.WRONG_LENGTH, field, f"{len(value)} entries, at most {MAX_VARIABLES}")
    names = tuple(_text(field, name, MAX_NAME_LEN, 1, True) for name in value)
    if len(set(names)) != len(names):
        raise InvalidMessage(DropReason.BAD_VALUE, field, "a name appears twice")
    return names


def _flags(value: object) -> int:
    flags = _uint("flags", value, _FLAGS_LIMIT)
    if flags & ~_KNOWN_FLAGS:
        raise InvalidMessage(DropReason.BAD_VALUE, "flags", f"unknown bits in {flags:#x}")
    return flags


_set = object.__setattr__  # frozen dataclasses store their fields through this

# Each message writes its own __init__ (init=False): it validates and stores every field once, where the
# generated __init__ plus __post_init__ would store each field twice; construction is on the hot path.


@dataclass(frozen=True, slots=True, init=False)
class Hello:
    """Controller -> plant: open a session. `dict(params)` gives the overrides as a mapping."""

    TYPE_CODE: ClassVar[str] = "HELLO"

    session: int  # random 64-bit session id (new_session_id())
    mode: Mode  # clock mode; a plain "lockstep" / "realtime" string is accepted
    dt: float  # s, plant step, in [DT_MIN, DT_MAX]
    pos0: Vec3  # m, initial position x, y, z (world frame)
    vel0: Vec3  # m/s, initial velocity (world frame)
    yaw0: float  # rad, initial yaw
    params: tuple[tuple[str, float], ...]  # FMU parameter overrides (name, value), sorted by name

    def __init__(
        self,
        session: int,
        mode: Mode | str,
        dt: float,
        pos0: Sequence[float],
        vel0: Sequence[float],
        yaw0: float,
        params: Mapping[str, float] | Iterable[tuple[str, float]] = (),
    ) -> None:
        _set(self, "session", _uint("session", session, SESSION_LIMIT))
        _set(self, "mode", _mode(mode))
        _set(self, "dt", _real("dt", dt, DT_MIN, DT_MAX))
        _set(self, "pos0", _vec3("pos0", pos0, POS_CAP))
        _set(self, "vel0", _vec3("vel0", vel0, VEL_CAP))
        _set(self, "yaw0", _real("yaw0", yaw0, -ANGLE_CAP, ANGLE_CAP))
        _set(self, "params", _params(params))


@dataclass(frozen=True, slots=True, init=False)
class HelloAck:
    """Plant -> controller: the session is open; what the plant loaded and bound."""

    TYPE_CODE: ClassVar[str] = "HELLO_ACK"

    session: int  # the HELLO's session id
    model_name: str  # FMU modelName from modelDescription.xml
    guid: str  # FMU guid
    fmi_version: str  # FMI version of the FMU, e.g. "2.0"
    variables: tuple[str, ...]  # contract names the plant bound (DESIGN.md "FMU contract")
    mode: Mode  # clock mode the plant runs, echoed from the HELLO
    dt: float  # s, plant step, echoed from the HELLO
    pos0: Vec3  # m, where the FMU starts, in its own frame: the HELLO's pos0 on every axis it could be placed

    def __init__(
        self,
        session: int,
        model_name: str,
        guid: str,
        fmi_version: str,
        variables: Sequence[str],
        mode: Mode | str,
        dt: float,
        pos0: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        _set(self, "session", _uint("session", session, SESSION_LIMIT))
        _set(self, "model_name", _text("model_name", model_name, MAX_TEXT_LEN))
        _set(self, "guid", _text("guid", guid, MAX_TEXT_LEN))
        _set(self, "fmi_version", _text("fmi_version", fmi_version, MAX_TEXT_LEN))
        _set(self, "variables", _names("variables", variables))
        _set(self, "mode", _mode(mode))
        _set(self, "dt", _real("dt", dt, DT_MIN, DT_MAX))
        _set(self, "pos0", _vec3("pos0", pos0, POS_CAP))


@dataclass(frozen=True, slots=True, init=False)
class Command:
    """Controller -> plant: the command for step `seq` (DESIGN.md "One control tick")."""

    TYPE_CODE: ClassVar[str] = "COMMAND"

    session: int  # session id
    seq: int  # step number k, in [0, SEQ_LIMIT)
    t: float  # s, simulated time t_k the command applies from
    a: Vec3  # m/s^2, desired acceleration u_a = (ax, ay, az), world frame
    yaw: float  # rad, desired yaw

    def __init__(self, session: int, seq: int, t: float, a: Sequence[float], yaw: float) -> None:
        # The common case in one test (the tick builds one per step): exact types, every value in range, which
        # the per-field checks would store as they are
        if not (
            type(session) is int and type(seq) is int and type(t) is float and type(yaw) is float
            and type(a) is tuple and len(a) == 3 and type(a[0]) is float and type(a[1]) is float
            and type(a[2]) is float and 0 <= session < SESSION_LIMIT and 0 <= seq < SEQ_LIMIT
            and 0.0 <= t <= TIME_MAX and -ANGLE_CAP <= yaw <= ANGLE_CAP and -ACC_CAP <= a[0] <= ACC_CAP
            and -ACC_CAP <= a[1] <= ACC_CAP and -ACC_CAP <= a[2] <= ACC_CAP
        ):
            session = _uint("session", session, SESSION_LIMIT)
            seq = _uint("seq", seq, SEQ_LIMIT)
            t = _real("t", t, 0.0, TIME_MAX)
            a = _vec3("a", a, ACC_CAP)
            yaw = _real("yaw", yaw, -ANGLE_CAP, ANGLE_CAP)
        _set(self, "session", session)
        _set(self, "seq", seq)
        _set(self, "t", t)
        _set(self, "a", a)
        _set(self, "yaw", yaw)


@dataclass(frozen=True, slots=True, init=False)
class State:
    """Plant -> controller: the vehicle state after step `seq`."""

    TYPE_CODE: ClassVar[str] = "STATE"

    session: int  # session id
    seq: int  # step number k this state answers, in [0, SEQ_LIMIT)
    t: float  # s, simulated time of the state
    pos: Vec3  # m, position x, y, z (world frame)
    vel: Vec3  # m/s, velocity (world frame)
    att: Vec3  # rad, attitude (phi, theta, psi)
    rates: Vec3  # rad/s, body rates (p, q, r)
    thrust: float  # N, total thrust, in [0, THRUST_MAX]
    flags: int  # StateFlags bits; test with `state.flags & StateFlags.FAILSAFE`

    def __init__(
        self,
        session: int,
        seq: int,
        t: float,
        pos: Sequence[float],
        vel: Sequence[float],
        att: Sequence[float],
        rates: Sequence[float],
        thrust: float,
        flags: int = 0,
    ) -> None:
        # The common case in one test (the plant builds one per step), as Command's
        if not (
            type(session) is int and type(seq) is int and type(t) is float and type(thrust) is float
            and type(flags) is int and 0 <= session < SESSION_LIMIT and 0 <= seq < SEQ_LIMIT
            and 0.0 <= t <= TIME_MAX and 0.0 <= thrust <= THRUST_MAX and not flags & ~_KNOWN_FLAGS and flags >= 0
            # each vector a tuple of three floats within its cap, what _vec3 stores as it is (no call)
            and type(pos) is tuple and len(pos) == 3 and type(vel) is tuple and len(vel) == 3
            and type(att) is tuple and len(att) == 3 and type(rates) is tuple and len(rates) == 3
            and type(pos[0]) is type(pos[1]) is type(pos[2]) is type(vel[0]) is type(vel[1]) is type(vel[2])
            is type(att[0]) is type(att[1]) is type(att[2]) is type(rates[0]) is type(rates[1]) is type(rates[2])
            is float
            and -POS_CAP <= pos[0] <= POS_CAP and -POS_CAP <= pos[1] <= POS_CAP and -POS_CAP <= pos[2] <= POS_CAP
            and -VEL_CAP <= vel[0] <= VEL_CAP and -VEL_CAP <= vel[1] <= VEL_CAP and -VEL_CAP <= vel[2] <= VEL_CAP
            and -ANGLE_CAP <= att[0] <= ANGLE_CAP and -ANGLE_CAP <= att[1] <= ANGLE_CAP
            and -ANGLE_CAP <= att[2] <= ANGLE_CAP
            and -RATE_CAP <= rates[0] <= RATE_CAP and -RATE_CAP <= rates[1] <= RATE_CAP
            and -RATE_CAP <= rates[2] <= RATE_CAP
        ):
            session = _uint("session", session, SESSION_LIMIT)
            seq = _uint("seq", seq, SEQ_LIMIT)
            t = _real("t", t, 0.0, TIME_MAX)
            pos = _vec3("pos", pos, POS_CAP)
            vel = _vec3("vel", vel, VEL_CAP)
            att = _vec3("att", att, ANGLE_CAP)
            rates = _vec3("rates", rates, RATE_CAP)
            thrust = _real("thrust", thrust, 0.0, THRUST_MAX)
            flags = _flags(flags)
        _set(self, "session", session)
        _set(self, "seq", seq)
        _set(self, "t", t)
        _set(self, "pos", pos)
        _set(self, "vel", vel)
        _set(self, "att", att)
        _set(self, "rates", rates)
        _set(self, "thrust", thrust)
        _set(self, "flags", flags)


@dataclass(frozen=True, slots=True, init=False)
class Bye:
    """Either side: the session ends."""

    TYPE_CODE: ClassVar[str] = "BYE"

    session: int  # session id
    reason: str  # why, for the other side's log; at most MAX_TEXT_LEN characters

    def __init__(self, session: int, reason: str = "") -> None:
        _set(self, "session", _uint("session", session, SESSION_LIMIT))
        _set(self, "reason", _text("reason", reason, MAX_TEXT_LEN))


@dataclass(frozen=True, slots=True, init=False)
class Busy:
    """Plant -> controller: a HELLO refused because another controller holds the session. The HELLO's
    sender may resend it; the plant takes it once the owner has been silent for LEASE_S."""

    TYPE_CODE: ClassVar[str] = "BUSY"

    session: int  # the refused HELLO's session id
    owner_age: float  # s since the owner's session opened
    owner_silent: float  # s since the plant last heard the owner

    def __init__(self, session: int, owner_age: float, owner_silent: float) -> None:
        _set(self, "session", _uint("session", session, SESSION_LIMIT))
        _set(self, "owner_age", _real("owner_age", owner_age, 0.0, AGE_MAX))
        _set(self, "owner_silent", _real("owner_silent", owner_silent, 0.0, AGE_MAX))


Message = Hello | HelloAck | Command | State | Bye | Busy
MESSAGE_TYPES: tuple[type[Message], ...] = (Hello, HelloAck, Command, State, Bye, Busy)
