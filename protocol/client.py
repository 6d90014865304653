"""The controller's side of a plant session: HELLO, lockstep steps, BYE (DESIGN.md "Wire protocol").

A request is sent, resent after the retransmission timeout without its answer, and given up with PlantLost
after LOST_S seconds in which this process ran and heard nothing (HELLO: after its own timeout,
HELLO_TIMEOUT_S by default, longer than the plant's take-over wait LEASE_S, so a controller restarted after a
crash gets the plant once the old session has been silent for LEASE_S). The timeout adapts to the measured
round trip as TCP's does (RFC 6298; see RetransmitTimer). Deadlines are absolute, on the transport's clock.
Answers that are valid but not the one awaited are dropped and counted in the transport's counters: a STATE
of another seq as STALE, any other message type as UNEXPECTED. A HELLO answered only with BUSY ends in
PlantBusy, which says how long the other controller has held the plant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from protocol.codec import encode
from protocol.errors import DropReason, PlantBusy, PlantClosed, PlantLost, ProtocolError
from protocol.messages import LEASE_S, Busy, Bye, Command, Hello, HelloAck, State
from protocol.transport import Address, Transport

RESEND_S = 0.020  # s, the retransmission timeout before any round trip has been measured
RTO_MIN_S = 0.0005  # s, floor of the retransmission timeout (a lockstep round trip on loopback: ~0.1 ms)
# s, ceiling of the retransmission timeout, backoff included: low enough for ~20 tries within LOST_S, so that
# a link losing 30 % each way (a round trip failing 51 % of the time) is given up once in 0.51**20 ~ 1e6 steps
RTO_MAX_S = 0.05
LOST_S = 1.0  # s, give up on a COMMAND after this long without its STATE
HELLO_TIMEOUT_S = LEASE_S + 2.0  # s, default give-up time of hello(): past the plant's take-over wait

_Answer = TypeVar("_Answer", HelloAck, State)


@dataclass
class RetransmitTimer:
    """Retransmission timeout from measured round trips, after RFC 6298 section 2 (Jacobson and Karels).

    First sample R: SRTT = R, RTTVAR = R/2. Later ones: RTTVAR = 3/4 RTTVAR + 1/4 |SRTT - R|, then
    SRTT = 7/8 SRTT + 1/8 R. RTO = SRTT + 4 RTTVAR, clamped to [min_s, max_s] (the RFC's floor of 1 s and
    its clock granularity G are for the Internet; a loopback round trip is ~0.1 ms). Each timeout of a request
    doubles its wait up to max_s (section 5.5, `backed_off`). Karn's rule: the caller samples only requests
    answered without a resend, whose round trip is unambiguous.

    One departure: the backoff belongs to the request, and the next request starts again from the RTO. TCP
    keeps a backed-off RTO until the next sample because a timeout may mean congestion; a lockstep link has
    one datagram in flight, so a timeout means a loss, and carrying the backoff over (with Karn's rule keeping
    samples away while half the requests are resent) would ratchet the wait up to the ceiling at 30 % loss.
    """

    rto: float = RESEND_S  # s, the current timeout
    min_s: float = RTO_MIN_S  # s
    max_s: float = RTO_MAX_S  # s
    srtt: float | None = None  # s, smoothed round trip; None before the first sample
    rttvar: float = 0.0  # s, round-trip variation

    def __post_init__(self) -> None:
        if not 0.0 < self.min_s <= self.max_s:
            raise ValueError(f"need 0 < min_s <= max_s, got min_s={self.min_s}, max_s={self.max_s}")
        self.rto = min(max(self.rto, self.min_s), self.max_s)

    def sample(self, rtt: float) -> None:
        """Take one measured round trip (s)."""
        if self.srtt is None:
            self.srtt, self.rttvar = rtt, rtt / 2.0
        else:
            self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt)
            self.srtt = 0.875 * self.srtt + 0.125 * rtt
        self.rto = min(max(self.srtt + 4.0 * self.rttvar, self.min_s), self.max_s)

    def backed_off(self, wait: float) -> float:
        """The wait after a timeout of `wait` (s): twice as long, up to max_s."""
        return min(2.0 * wait, self.max_s)


class PlantClient:
    """Talks to one plant at `plant_addr` over `transport`, whose peer filter it sets to the plant.

    resend_s: the retransmission timeout until a round trip has been measured; lost_s: give-up time of step();
    rto_min_s: the timeout's floor (a test that counts datagrams exactly raises it, so no answer is late enough
    to be resent on a loaded machine).
    """

    def __init__(
        self, transport: Transport, plant_addr: Address, *, resend_s: float = RESEND_S, lost_s: float = LOST_S,
        rto_min_s: float = RTO_MIN_S,
    ) -> None:
        if not 0.0 < resend_s <= lost_s:
            raise ValueError(f"need 0 < resend_s <= lost_s, got resend_s={resend_s}, lost_s={lost_s}")
        self.transport = transport
        transport.expect_peer = plant_addr
        self.plant_addr: Address = transport.expect_peer
        self.timer = RetransmitTimer(rto=resend_s, min_s=rto_min_s, max_s=max(RTO_MAX_S, rto_min_s))
        self.lost_s = lost_s  # s
        self.session: int | None = None  # set by hello()

    def hello(self, hello: Hello, timeout: float = HELLO_TIMEOUT_S) -> HelloAck:
        """Open `hello.session`; returns the plant's HELLO_ACK. Raises PlantLost after `timeout` s without an
        answer, PlantBusy if the plant only answered BUSY, PlantClosed if it answers BYE, ProtocolError if the
        ack does not echo mode and dt."""
        self.transport.expect_session = hello.session
        self.session = hello.session
        ack = self._request(encode(hello), HelloAck, None, timeout, "HELLO")
        if ack.mode != hello.mode or ack.dt != hello.dt:
            raise ProtocolError(
                f"plant acknowledged mode={ack.mode.value} dt={ack.dt}, asked mode={hello.mode.value} dt={hello.dt}"
            )
        return ack

    def step(self, command: Command, meanwhile: Callable[[], None] | None = None) -> State:
        """Send `command` and return the STATE with its seq. Raises PlantLost after lost_s seconds,
        PlantClosed if the plant says BYE, ProtocolError if the command is not for this session.
        meanwhile: called once the COMMAND is sent, before the wait for its STATE (work that the plant's step
        need not wait for)."""
        if command.session != self.session:
            raise ProtocolError(f"command for session {command.session:#x}, client session is {self.session}")
        return self._request(encode(command), State, command.seq, self.lost_s, "COMMAND", meanwhile)

    @property
    def exchanged(self) -> tuple[bytes, bytes | memoryview]:
        """The datagram bodies of the last step, the COMMAND as sent and its STATE as received (a view into the
        receive buffer, valid until the next receive): what the message log keeps, without encoding again."""
        transport = self.transport
        return transport.last_sent, transport.last_received

    def bye(self, reason: str = "") -> None:
        """End the session (one datagram; the plant's idle timeout covers its loss)."""
        if self.session is None:
            raise ProtocolError("bye() before hello()")
        self.transport.send(Bye(self.session, reason), self.plant_addr)
        self.session = None

    def _request(self, data: bytes, want: type[_Answer], seq: int | None, give_up_s: float, what: str,
                 meanwhile: Callable[[], None] | None = None) -> _Answer:
        """Send `data` until a `want` message (with `seq`, if given) arrives; return it; `meanwhile` is called
        after the first send. Round trips of COMMANDs answered without a resend feed the timer (a HELLO's
        includes the FMU's reset), unless `meanwhile` outlasted the timer's floor: the answer may have waited on
        this process then (a run log's flush), which is no round trip. `what` names the request in PlantLost,
        with `seq` if given."""
        transport = self.transport
        clock = transport.clock
        counters = transport.counters
        timer = self.timer
        addr = self.plant_addr
        start = clock()
        transport.send_encoded(data, addr)
        timed = seq is not None
        if meanwhile is not None:
            meanwhile()
            timed = timed and clock() - start <= timer.min_s
        give_up_at = start + give_up_s
        wait = timer.rto
        resend_at = start + wait
        resent = False
        busy: Busy | None = None
        while True:
            asked = resend_at if resend_at < give_up_at else give_up_at
            got = transport.recv_until(asked)
            if got is not None:
                msg = got[0]
                if type(msg) is want:
                    if seq is None or msg.seq == seq:
                        if timed and not resent:
                            timer.sample(clock() - start)
                        return msg
                    counters.dropped[DropReason.STALE] += 1
                elif type(msg) is Busy and want is HelloAck:
                    busy = msg  # keep asking: the plant takes a HELLO once its owner is silent for LEASE_S
                elif type(msg) is Bye:
                    self.session = None
                    raise PlantClosed(msg.reason)
                else:
                    counters.dropped[DropReason.UNEXPECTED] += 1
                continue
            now = clock()
            # A receive that returned more than a timeout past its deadline means this process did not run (a
            # loaded machine can stall it for a second): that is no silence of the plant, so the request is
            # resent and given one more timeout before it is given up.
            stalled = now - asked > wait
            if now >= give_up_at and not stalled:
                if busy is not None:
                    raise PlantBusy(busy.owner_age, busy.owner_silent, now - start)
                raise PlantLost(what if seq is None else f"{what} {seq}", now - start)
            transport.send_encoded(data, addr)
            counters.resent += 1
            resent = True
            wait = timer.backed_off(wait)
            resend_at = now + wait
            if stalled:
                give_up_at = max(give_up_at, resend_at)
