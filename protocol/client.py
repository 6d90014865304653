"""The controller's side of a plant session: HELLO, lockstep steps, BYE (DESIGN.md "Wire protocol").

A request is sent, resent every RESEND_S seconds without its answer, and given up with PlantLost after
LOST_S seconds (HELLO: after its own timeout). Deadlines are absolute, on time.monotonic(). Answers that
are valid but not the one awaited are dropped and counted in the transport's counters: a STATE of
another seq as STALE, any other message type as UNEXPECTED.
"""

from __future__ import annotations

from time import monotonic
from typing import TypeVar

from protocol.codec import encode
from protocol.errors import DropReason, PlantClosed, PlantLost, ProtocolError
from protocol.messages import Bye, Command, Hello, HelloAck, State
from protocol.transport import Address, Transport

RESEND_S = 0.020  # s, resend a request after this long without its answer
LOST_S = 1.0  # s, give up on a COMMAND after this long without its STATE
HELLO_TIMEOUT_S = 1.0  # s, default give-up time of hello()

_Answer = TypeVar("_Answer", HelloAck, State)


class PlantClient:
    """Talks to one plant at `plant_addr` over `transport`, whose peer filter it sets to the plant."""

    def __init__(
        self, transport: Transport, plant_addr: Address, *, resend_s: float = RESEND_S, lost_s: float = LOST_S
    ) -> None:
        if not 0.0 < resend_s <= lost_s:
            raise ValueError(f"need 0 < resend_s <= lost_s, got resend_s={resend_s}, lost_s={lost_s}")
        self.transport = transport
        transport.expect_peer = plant_addr
        self.plant_addr: Address = transport.expect_peer
        self.resend_s = resend_s  # s
        self.lost_s = lost_s  # s
        self.session: int | None = None  # set by hello()

    def hello(self, hello: Hello, timeout: float = HELLO_TIMEOUT_S) -> HelloAck:
        """Open `hello.session`; returns the plant's HELLO_ACK. Raises PlantLost after `timeout` s,
        PlantClosed if the plant answers BYE, ProtocolError if the ack does not echo mode and dt."""
        self.transport.expect_session = hello.session
        self.session = hello.session
        ack = self._request(encode(hello), HelloAck, None, timeout, "HELLO")
        if ack.mode != hello.mode or ack.dt != hello.dt:
            raise ProtocolError(
                f"plant acknowledged mode={ack.mode.value} dt={ack.dt}, asked mode={hello.mode.value} dt={hello.dt}"
            )
        return ack

    def step(self, command: Command) -> State:
        """Send `command` and return the STATE with its seq. Raises PlantLost after lost_s seconds,
        PlantClosed if the plant says BYE, ProtocolError if the command is not for this session."""
        if command.session != self.session:
            raise ProtocolError(f"command for session {command.session:#x}, client session is {self.session}")
        return self._request(encode(command), State, command.seq, self.lost_s, f"COMMAND {command.seq}")

    def bye(self, reason: str = "") -> None:
        """End the session (one datagram; the plant's idle timeout covers its loss)."""
        if self.session is None:
            raise ProtocolError("bye() before hello()")
        self.transport.send(Bye(self.session, reason), self.plant_addr)
        self.session = None

    def _request(self, data: bytes, want: type[_Answer], seq: int | None, give_up_s: float, what: str) -> _Answer:
        """Send `data` until a `want` message (with `seq`, if given) arrives; return it."""
        transport = self.transport
        counters = transport.counters
        addr = self.plant_addr
        transport.send_raw(data, addr)
        start = monotonic()
        give_up_at = start + give_up_s
        resend_at = start + self.resend_s
        while True:
            got = transport.recv_until(resend_at if resend_at < give_up_at else give_up_at)
            if got is not None:
                msg = got[0]
                if type(msg) is want:
                    if seq is None or msg.seq == seq:
                        return msg
                    counters.dropped[DropReason.STALE] += 1
                elif type(msg) is Bye:
                    self.session = None
                    raise PlantClosed(msg.reason)
                else:
                    counters.dropped[DropReason.UNEXPECTED] += 1
                continue
            now = monotonic()
            if now >= give_up_at:
                raise PlantLost(what, now - start)
            transport.send_raw(data, addr)
            counters.resent += 1
            resend_at = now + self.resend_s
