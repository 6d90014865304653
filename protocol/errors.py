"""Reason codes and the typed exceptions of the wire protocol.

Every datagram a receiver drops is counted under exactly one `DropReason`; every failure the protocol
package raises is a `ProtocolError`, so a caller can catch what it means and nothing else.
"""

from __future__ import annotations

from enum import Enum


class DropReason(Enum):
    """Why a datagram was dropped. The codec assigns the decoding reasons; transports and clients add the
    filtering reasons (peer, session, sequence) to the same counters."""

    # Framing and msgpack level.
    OVERSIZE = "oversize"  # datagram longer than MAX_DATAGRAM bytes
    TRUNCATED = "truncated"  # msgpack object ends before its declared length
    NOT_MSGPACK = "not_msgpack"  # bytes that are not msgpack at all
    TRAILING_BYTES = "trailing_bytes"  # bytes after the first complete msgpack object
    EXT_TYPE = "ext_type"  # a msgpack ext value (timestamps included); none are part of the protocol
    TOO_DEEP = "too_deep"  # containers nested deeper than any message needs
    TOO_LARGE = "too_large"  # an array, map, string or bin over the unpacker's length limits
    BAD_KEY = "bad_key"  # a map key that is not a string
    DUPLICATE_KEY = "duplicate_key"  # the same map key twice
    BAD_UTF8 = "bad_utf8"  # a string that is not valid UTF-8
    # Message level.
    NOT_A_MAP = "not_a_map"  # the top-level object is not a map
    UNKNOWN_VERSION = "unknown_version"  # protocol version missing or not PROTOCOL_VERSION
    UNKNOWN_TYPE = "unknown_type"  # type code missing or not one of the six messages
    MISSING_FIELD = "missing_field"  # a field of the message type is absent
    EXTRA_FIELD = "extra_field"  # a key that is not a field of the message type
    # Field level.
    WRONG_TYPE = "wrong_type"  # e.g. a string where a number is expected; a bool is never a number
    WRONG_LENGTH = "wrong_length"  # a vector not 3 long; a string or collection over its field's maximum
    NAN = "nan"  # a NaN float
    INF = "inf"  # an infinite float
    MAGNITUDE = "magnitude"  # a finite float beyond its field's cap
    INT_RANGE = "int_range"  # an integer outside its field's range (e.g. seq >= 2**63)
    BAD_VALUE = "bad_value"  # a string or flag value that is not allowed (unknown mode, unknown flag bit)
    # Authentication (protocol.auth), with a key.
    UNSIGNED = "unsigned"  # a datagram without a signature, where signatures are required
    BAD_TAG = "bad_tag"  # a signature whose tag is not the one the key gives
    REPLAY = "replay"  # a signed datagram whose stamp is not above the last accepted from its link
    STALE_STAMP = "stale_stamp"  # the first datagram of a link, with a stamp far from the receiver's clock
    # Filtering by receivers.
    WRONG_SESSION = "wrong_session"  # a valid message for another session
    WRONG_PEER = "wrong_peer"  # a datagram from an address other than the expected peer
    STALE = "stale"  # a valid message with an older (or otherwise unwanted) sequence number
    DUPLICATE = "duplicate"  # a valid message repeating a sequence number already handled
    UNEXPECTED = "unexpected"  # a valid message of a type the receiver does not take in its current state
    SEQ_JUMP = "seq_jump"  # a COMMAND or STATE whose seq is ahead of the last one by more than the window


class ProtocolError(Exception):
    """Base class of every error raised by the protocol package."""


class InvalidMessage(ProtocolError, ValueError):
    """A message constructed with a field value the protocol does not allow."""

    def __init__(self, reason: DropReason, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail} ({reason.value})")
        self.reason = reason
        self.field = field
        self.detail = detail


class DecodeError(ProtocolError):
    """A datagram that is not a valid message; `reason` says why. The only exception `decode` raises."""

    def __init__(self, reason: DropReason, detail: str = "") -> None:
        super().__init__(f"{reason.value}: {detail}" if detail else reason.value)
        self.reason = reason
        self.detail = detail


class EncodeError(ProtocolError, ValueError):
    """A message that cannot be sent: not a protocol message, or its datagram would exceed MAX_DATAGRAM."""


class TransportError(ProtocolError):
    """A socket call failed; `call` names it, `errno` is the OSError's (None when the endpoint was closed),
    and the OSError is chained as `__cause__`."""

    def __init__(self, call: str, detail: str, errno: int | None = None) -> None:
        super().__init__(f"{call}: {detail}")
        self.call = call
        self.detail = detail
        self.errno = errno


class PlantLost(ProtocolError):
    """The plant did not answer within the client's give-up time (LOST_S for a COMMAND)."""

    def __init__(self, what: str, waited_s: float) -> None:
        super().__init__(f"plant lost: no answer to {what} after {waited_s:.3f} s")
        self.what = what
        self.waited_s = waited_s  # s, from the first send to giving up


class PlantBusy(ProtocolError):
    """The plant answered every HELLO with BUSY: another controller holds its session."""

    def __init__(self, owner_age_s: float, owner_silent_s: float, waited_s: float) -> None:
        super().__init__(f"plant busy: another controller's session, open {owner_age_s:.1f} s and last heard "
                         f"{owner_silent_s:.1f} s ago, held it for the {waited_s:.1f} s this HELLO waited")
        self.owner_age_s = owner_age_s  # s since the owner's session opened
        self.owner_silent_s = owner_silent_s  # s since the plant last heard the owner
        self.waited_s = waited_s  # s, from the first HELLO to giving up


class PlantClosed(ProtocolError):
    """The plant ended the session with BYE while the client waited for an answer."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"plant closed the session: {reason}" if reason else "plant closed the session")
        self.reason = reason
