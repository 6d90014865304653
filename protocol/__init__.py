"""Wire protocol shared by the controller and the plant: messages, codec, transports and the client."""

from protocol.client import HELLO_TIMEOUT_S, LOST_S, RESEND_S, PlantClient
from protocol.codec import MAX_DATAGRAM, PROTOCOL_VERSION, decode, encode
from protocol.errors import (
    DecodeError,
    DropReason,
    EncodeError,
    InvalidMessage,
    PlantClosed,
    PlantLost,
    ProtocolError,
    TransportError,
)
from protocol.messages import (
    MESSAGE_TYPES,
    Bye,
    Command,
    Hello,
    HelloAck,
    Message,
    Mode,
    State,
    StateFlags,
    new_session_id,
)
from protocol.transport import Address, Counters, InProcessTransport, Transport, UdpEndpoint, is_loopback

__all__ = [
    "HELLO_TIMEOUT_S",
    "LOST_S",
    "MAX_DATAGRAM",
    "MESSAGE_TYPES",
    "PROTOCOL_VERSION",
    "RESEND_S",
    "Address",
    "Bye",
    "Command",
    "Counters",
    "DecodeError",
    "DropReason",
    "EncodeError",
    "Hello",
    "HelloAck",
    "InProcessTransport",
    "InvalidMessage",
    "Message",
    "Mode",
    "PlantClient",
    "PlantClosed",
    "PlantLost",
    "ProtocolError",
    "State",
    "StateFlags",
    "Transport",
    "TransportError",
    "UdpEndpoint",
    "decode",
    "encode",
    "is_loopback",
    "new_session_id",
]
