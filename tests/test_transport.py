"""Transports (UDP on 127.0.0.1 and in-process) and the plant client against in-test responders."""

from __future__ import annotations

import dataclasses
import errno
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import msgpack
import pytest

from protocol import (
    LOST_S,
    RESEND_S,
    RTO_MAX_S,
    Busy,
    Bye,
    Command,
    DropReason,
    EncodeError,
    Hello,
    HelloAck,
    InProcessTransport,
    Message,
    Mode,
    PlantBusy,
    PlantClient,
    PlantClosed,
    PlantLost,
    ProtocolError,
    RetransmitTimer,
    State,
    Transport,
    TransportError,
    UdpEndpoint,
    encode,
    is_loopback,
)
from protocol import transport as transport_module

SESSION = 0xFEED_0000_0000_0001
OTHER_SESSION = 0xFEED_0000_0000_0002
DT = 0.005  # s
STATE = State(SESSION, 3, 0.015, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 9.81)


def udp_pair() -> tuple[Transport, Transport]:
    return UdpEndpoint(), UdpEndpoint()


TRANSPORTS = {"udp": udp_pair, "inprocess": InProcessTransport.pair}


@pytest.fixture(params=sorted(TRANSPORTS))
def link(request: pytest.FixtureRequest) -> Iterator[tuple[Transport, Transport]]:
    """Two connected ends of one transport kind; closed after the test."""
    first, second = TRANSPORTS[request.param]()
    with first, second:
        yield first, second


# ---------------------------------------------------------------- transports


def test_message_round_trips_with_sender_address(link: tuple[Transport, Transport]) -> None:
    a, b = link
    a.send(STATE, b.address)
    got = b.recv(1.0)
    assert got == (STATE, a.address)
    assert (a.counters.sent, b.counters.received, b.counters.total_dropped) == (1, 1, 0)


def test_recv_timeout_returns_none_after_the_deadline(link: tuple[Transport, Transport]) -> None:
    _, b = link
    start = time.monotonic()
    assert b.recv(0.05) is None
    assert time.monotonic() - start >= 0.05  # an absolute deadline is never cut short
    assert b.counters.received == 0


def test_wake_ends_a_waiting_receive_and_the_next_receive_still_gets_its_datagram(
    link: tuple[Transport, Transport],
) -> None:
    a, b = link
    got: list[object] = []
    receiving = threading.Thread(target=lambda: got.append(b.recv(3600.0)), daemon=True)
    receiving.start()
    b.wake()  # in the receive, or just before it: either way it returns None at once
    receiving.join(60.0)
    assert not receiving.is_alive(), "the receive slept on after wake()"
    assert got == [None]
    a.send(STATE, b.address)
    assert b.recv(10.0) == (STATE, a.address)  # the wake is used up
    assert (b.counters.received, b.counters.total_dropped) == (1, 0)


# Garbage sent ahead of one valid message, each with the reason it must be counted under.
GARBAGE = [
    (b"\xc1", DropReason.NOT_MSGPACK),
    (encode(STATE)[:-2], DropReason.TRUNCATED),
    (encode(dataclasses.replace(STATE, session=OTHER_SESSION)), DropReason.WRONG_SESSION),
    (msgpack.packb({**msgpack.unpackb(encode(STATE)), "thrust": float("nan")}), DropReason.NAN),
    (msgpack.packb([1, 2, 3]), DropReason.NOT_A_MAP),
    (bytes(2000), DropReason.OVERSIZE),
    (encode(Bye(OTHER_SESSION, "not yours")), DropReason.WRONG_SESSION),
]


def run_garbage_then_valid(a: Transport, b: Transport) -> tuple[object, Counter[DropReason]]:
    b.expect_session = SESSION
    for data, _ in GARBAGE:
        a.send_raw(data, b.address)
    a.send(STATE, b.address)
    got = b.recv(1.0)
    return got[0] if got else None, b.counters.dropped


def test_garbage_is_counted_per_reason_and_does_not_disturb_a_valid_message(
    link: tuple[Transport, Transport],
) -> None:
    a, b = link
    got, dropped = run_garbage_then_valid(a, b)
    assert got == STATE
    assert dropped == Counter(reason for _, reason in GARBAGE)
    assert b.counters.received == 1
    assert b.recv(0.0) is None  # nothing else was queued


def test_a_flood_of_bad_datagrams_does_not_hold_a_spinning_receive_past_its_deadline() -> None:
    with UdpEndpoint(spin_s=10.0) as receiver, UdpEndpoint() as sender:
        for _ in range(200):
            sender.send_raw(b"\xc1", receiver.address)
        sender.send(STATE, receiver.address)
        assert receiver.recv_until(time.monotonic() - 1.0) is None  # past its deadline: one drop ends it
        assert receiver.counters.dropped[DropReason.NOT_MSGPACK] == 1


def test_missed_spins_back_off_and_a_spin_that_finds_its_datagram_resets() -> None:
    with UdpEndpoint(spin_s=0.001) as receiver, UdpEndpoint() as sender:
        skips = []
        for _ in range(5):
            assert receiver.recv(0.05) is None  # nothing comes: a spin of 1 ms misses, then poll waits
            skips.append(receiver._spin_skip)
        # miss: skip the next 1 receive; it does not spin; miss: skip 3, and so on
        assert skips == [1, 0, 3, 2, 1]
        for _ in range(2):
            sender.send(STATE, receiver.address)
        assert receiver.recv(0.05) is not None and receiver._spin_skip == 0  # a skipped spin, not a hit
        assert receiver._spin_backoff == 3
        assert receiver.recv(0.05) is not None  # found by the spin
        assert (receiver._spin_skip, receiver._spin_backoff) == (0, 0)


def test_in_process_transport_behaves_as_udp_for_the_same_sequence() -> None:
    outcomes = []
    for make in TRANSPORTS.values():
        a, b = make()
        with a, b:
            got, dropped = run_garbage_then_valid(a, b)
            outcomes.append((got, dict(dropped), a.counters.sent, b.counters.received))
    assert outcomes[0] == outcomes[1]


def test_datagrams_from_an_unexpected_peer_are_dropped(link: tuple[Transport, Transport]) -> None:
    a, b = link
    b.expect_peer = (a.address[0], a.address[1] + 1) if isinstance(a, UdpEndpoint) else ("inprocess", -1)
    a.send(STATE, b.address)
    assert b.recv(0.05) is None
    assert b.counters.dropped == {DropReason.WRONG_PEER: 1}
    b.expect_peer = a.address
    a.send(STATE, b.address)
    assert b.recv(1.0) == (STATE, a.address)


def test_udp_third_party_is_dropped_while_the_peer_gets_through() -> None:
    with UdpEndpoint() as peer, UdpEndpoint() as stranger, UdpEndpoint() as receiver:
        receiver.expect_peer = peer.address
        stranger.send(STATE, receiver.address)
        peer.send(STATE, receiver.address)
        assert receiver.recv(1.0) == (STATE, peer.address)
        assert receiver.counters.dropped == {DropReason.WRONG_PEER: 1}


def test_udp_expected_peer_is_resolved_to_the_form_senders_have() -> None:
    with UdpEndpoint() as a, UdpEndpoint() as b:
        b.expect_peer = ("localhost", a.address[1])
        assert b.expect_peer == a.address
        a.send(STATE, b.address)
        assert b.recv(1.0) == (STATE, a.address)


def test_datagram_to_another_address_is_lost_not_raised() -> None:
    a, b = InProcessTransport.pair()
    a.send(STATE, ("inprocess", -1))
    assert a.counters.sent == 1
    assert b.recv(0.0) is None


def test_unencodable_message_is_not_sent(link: tuple[Transport, Transport]) -> None:
    a, b = link
    names = tuple(f"{i:02d}" + "v" * 62 for i in range(64))
    with pytest.raises(EncodeError):
        a.send(HelloAck(SESSION, "m", "g", "2.0", names, "lockstep", DT), b.address)
    assert a.counters.sent == 0


@pytest.mark.parametrize("kind", sorted(TRANSPORTS))
def test_closed_endpoint_raises_transport_error_naming_the_call(kind: str) -> None:
    a, b = TRANSPORTS[kind]()
    with a:
        pass
    with pytest.raises(TransportError) as sending:
        a.send(STATE, b.address)
    assert sending.value.call == "sendto"
    with pytest.raises(TransportError) as receiving:
        a.recv(0.0)
    assert receiving.value.call == "recvfrom_into"
    b.close()


def test_port_in_use_is_a_transport_error_from_bind() -> None:
    with UdpEndpoint() as first, pytest.raises(TransportError) as info:
        UdpEndpoint(port=first.address[1])
    assert info.value.call == "bind"
    assert info.value.errno == errno.EADDRINUSE


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.10.20.30", True),
        ("localhost", True),
        ("::1", True),
        ("0.0.0.0", False),
        ("192.168.1.20", False),
        ("::", False),
        ("plant.example.org", False),
        ("", False),
    ],
)
def test_is_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_non_loopback_bind_logs_a_warning(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    # Binding a real non-loopback address would expose a port; treat 127.0.0.1 as non-loopback instead.
    with caplog.at_level(logging.WARNING, logger="protocol.transport"), UdpEndpoint():
        assert caplog.records == []
    monkeypatch.setattr(transport_module, "is_loopback", lambda host: False)
    with caplog.at_level(logging.WARNING, logger="protocol.transport"), UdpEndpoint() as exposed:
        assert [record.levelno for record in caplog.records] == [logging.WARNING]
        assert f":{exposed.address[1]}" in caplog.records[0].getMessage()


def test_counters_summary_lists_drops_by_reason() -> None:
    a, b = InProcessTransport.pair()
    b.expect_session = SESSION
    a.send_raw(b"\xc1", b.address)
    a.send(Bye(OTHER_SESSION), b.address)
    a.send(STATE, b.address)
    assert b.recv(1.0) is not None
    assert b.counters.summary() == "sent=0 resent=0 received=1 dropped=2 (not_msgpack=1, wrong_session=1)"


# ---------------------------------------------------------------- client against in-test responders

Answer = Callable[[Message, int], list[Message]]


@contextmanager
def responding(endpoint: Transport, answer: Answer) -> Iterator[Counter]:
    """Serve `endpoint` in a thread: each message received for the n-th time (same type and seq) is
    answered with `answer(msg, n)`. Yields the per-(type, seq) receive counts; stops the thread on exit."""
    seen: Counter = Counter()
    stop = threading.Event()
    failures: list[BaseException] = []

    def serve() -> None:
        try:
            while not stop.is_set():
                got = endpoint.recv(0.01)
                if got is None:
                    continue
                msg, sender = got
                key = (type(msg).__name__, getattr(msg, "seq", None))
                seen[key] += 1
                for reply in answer(msg, seen[key]):
                    endpoint.send(reply, sender)
        except BaseException as exc:  # surfaced in the test thread below
            failures.append(exc)

    thread = threading.Thread(target=serve, name="responder", daemon=True)
    thread.start()
    try:
        yield seen
    finally:
        stop.set()
        thread.join(timeout=5.0)
    assert not thread.is_alive()
    if failures:
        raise failures[0]


def ack_for(hello: Hello) -> HelloAck:
    return HelloAck(hello.session, "responder", "{guid}", "2.0", ("ax_cmd", "x"), hello.mode, hello.dt)


def state_for(cmd: Command, session: int | None = None) -> State:
    """A STATE that encodes its command, so a test can check which command it answers."""
    zero = (0.0, 0.0, 0.0)
    return State(SESSION if session is None else session, cmd.seq, cmd.t + DT, cmd.a, zero, zero, zero, 1.0)


def answer_second_send(msg: Message, times: int) -> list[Message]:
    """Answers a HELLO at once, but a COMMAND k only when it arrives the second time."""
    if isinstance(msg, Hello):
        return [ack_for(msg)]
    if isinstance(msg, Command) and times == 2:
        return [state_for(msg)]
    return []


HELLO = Hello(SESSION, Mode.LOCKSTEP, DT, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0, {"mass": 1.0})


def commands(n: int) -> list[Command]:
    return [Command(SESSION, k, k * DT, (0.1 * k, 0.0, -0.2 * k), 0.0) for k in range(n)]


def test_step_resends_the_command_until_its_state_arrives(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)
    with responding(plant, answer_second_send) as seen:
        assert client.hello(HELLO) == ack_for(HELLO)
        states = [client.step(cmd) for cmd in commands(8)]
    assert [s.seq for s in states] == list(range(8))
    assert [s.pos for s in states] == [cmd.a for cmd in commands(8)]
    assert all(seen[("Command", k)] >= 2 for k in range(8))
    assert near.counters.resent >= 8


def test_hello_is_resent_until_acknowledged(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)

    def answer_third_hello(msg: Message, times: int) -> list[Message]:
        return [ack_for(msg)] if isinstance(msg, Hello) and times == 3 else []

    with responding(plant, answer_third_hello) as seen:
        ack = client.hello(HELLO)
    assert ack.session == SESSION and ack.variables == ("ax_cmd", "x")
    assert seen[("Hello", None)] >= 3
    assert near.counters.resent >= 2


def test_states_of_other_seqs_and_sessions_are_dropped_and_counted(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)

    def answer_with_noise(msg: Message, times: int) -> list[Message]:
        if times > 1:
            return []  # a resend: the first answer is on its way, and the counts below stay exact
        if isinstance(msg, Hello):
            return [ack_for(msg)]
        stale = Command(SESSION, msg.seq + 100, msg.t, msg.a, msg.yaw)
        return [state_for(stale), state_for(msg, OTHER_SESSION), ack_for(HELLO), state_for(msg)]

    with responding(plant, answer_with_noise):
        client.hello(HELLO)
        states = [client.step(cmd) for cmd in commands(5)]
    assert [s.seq for s in states] == list(range(5))
    dropped = near.counters.dropped
    assert (dropped[DropReason.STALE], dropped[DropReason.WRONG_SESSION], dropped[DropReason.UNEXPECTED]) == (5, 5, 5)


class SilentLink(Transport):
    """A link on an injected clock to a plant that never answers: a receive moves the clock to its deadline
    and finds nothing; every send is recorded with its time. The client's timing, without the wall clock."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 0.0  # s
        self.clock = lambda: self.now
        self.sent_at: list[float] = []  # s, the clock at each send

    @property
    def address(self) -> tuple[str, int]:
        return ("silent", 0)

    def send_raw(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent_at.append(self.now)
        self.counters.sent += 1

    def recv_until(self, deadline: float) -> None:
        self.now = max(self.now, deadline)
        return None

    def wake(self) -> None:
        """A receive here never waits: there is nothing to wake."""

    def close(self) -> None:
        pass


def backoff_schedule(first_rto: float, give_up: float) -> list[float]:
    """Send times of a request never answered: at 0, then each timeout twice the last, up to RTO_MAX_S."""
    times, rto = [0.0], first_rto
    while times[-1] + rto < give_up:
        times.append(times[-1] + rto)
        rto = min(2.0 * rto, RTO_MAX_S)
    return times


def test_silent_plant_raises_plant_lost_at_lost_s_after_backed_off_resends() -> None:
    link = SilentLink()
    client = PlantClient(link, ("plant", 1))
    client.session = SESSION  # as if hello() had succeeded before the plant died
    with pytest.raises(PlantLost) as info:
        client.step(commands(1)[0])
    assert info.value.waited_s == LOST_S  # on its own clock: not a moment early, not a moment late
    assert link.sent_at == pytest.approx(backoff_schedule(RESEND_S, LOST_S))
    assert link.counters.resent == len(link.sent_at) - 1 >= 5
    assert client.timer.rto == RESEND_S  # the backoff was the request's: the next one starts from the RTO


class StallingLink(SilentLink):
    """A SilentLink whose process stalls once, in its second receive, for `stall` seconds past the deadline;
    with `answers`, a plant that answers every send made after the stall (the answers to earlier ones were
    lost)."""

    def __init__(self, stall: float, answers: bool) -> None:
        super().__init__()
        self.stall = stall
        self.answers = answers
        self.receives = 0
        self.stalled_at: float | None = None
        self.answer: State | None = None

    def send_raw(self, data: bytes, addr: tuple[str, int]) -> None:
        super().send_raw(data, addr)
        if self.answers and self.stalled_at is not None:
            self.answer = STATE

    def recv_until(self, deadline: float):
        self.receives += 1
        if self.answer is not None:
            return self.answer, ("plant", 1)
        self.now = max(self.now, deadline) + (self.stall if self.receives == 2 else 0.0)
        if self.receives == 2:
            self.stalled_at = self.now
        return None


class AnsweringLink(SilentLink):
    """A plant on the injected clock that answers every COMMAND `rtt` seconds after it was sent."""

    def __init__(self, rtt: float) -> None:
        super().__init__()
        self.rtt = rtt

    def recv_until(self, deadline: float):
        self.now = max(self.now, self.sent_at[-1] + self.rtt)
        return STATE, ("plant", 1)


@pytest.mark.parametrize(("busy_s", "sampled"), [(0.0, True), (0.0004, True), (0.002, False)])
def test_a_round_trip_is_timed_unless_the_work_meanwhile_outlasted_the_timer_s_floor(busy_s, sampled) -> None:
    """Work done while the plant steps (the recording) is no part of the round trip; when it outlasts the
    timer's floor, the answer may have waited on it, so that step feeds the timer nothing."""
    link = AnsweringLink(rtt=0.0001)
    client = PlantClient(link, ("plant", 1))
    client.session = SESSION

    def busy() -> None:
        link.now += busy_s

    client.step(Command(SESSION, STATE.seq, 0.0, (0.0, 0.0, 0.0), 0.0), meanwhile=busy)
    assert client.timer.srtt == (pytest.approx(max(busy_s, 0.0001)) if sampled else None)


def test_a_stall_of_the_controller_itself_is_not_taken_for_a_lost_plant() -> None:
    link = StallingLink(stall=1.5, answers=True)
    client = PlantClient(link, ("plant", 1))
    client.session = SESSION
    state = client.step(Command(SESSION, STATE.seq, 0.0, (0.0, 0.0, 0.0), 0.0))
    assert state == STATE  # resent after the stall and answered, though LOST_S had passed on the clock
    assert link.sent_at[-1] == link.stalled_at > LOST_S


def test_a_stalled_controller_still_gives_up_a_plant_that_stays_silent() -> None:
    link = StallingLink(stall=1.5, answers=False)
    client = PlantClient(link, ("plant", 1))
    client.session = SESSION
    with pytest.raises(PlantLost) as info:
        client.step(commands(1)[0])
    # after the stall, one resend and one full (backed-off) timeout of real silence
    assert link.sent_at[-1] == link.stalled_at
    assert link.stalled_at + RESEND_S < info.value.waited_s <= link.stalled_at + RTO_MAX_S


def test_a_busy_only_hello_ends_in_plant_busy_after_its_timeout(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)

    def busy(msg: Message, times: int) -> list[Message]:
        return [Busy(msg.session, 12.5, 0.25)]

    with responding(plant, busy) as seen, pytest.raises(PlantBusy) as info:
        client.hello(HELLO, timeout=0.2)
    assert (info.value.owner_age_s, info.value.owner_silent_s) == (12.5, 0.25)
    assert info.value.waited_s >= 0.2
    assert seen[("Hello", None)] >= 2  # BUSY does not end the wait: the HELLO is resent
    assert "busy" in str(info.value) and "12.5 s" in str(info.value)


def test_the_resend_timeout_follows_rfc_6298() -> None:
    timer = RetransmitTimer(rto=0.02, min_s=0.0005, max_s=0.2)
    timer.sample(0.004)  # first sample: SRTT = R, RTTVAR = R/2, RTO = SRTT + 4 RTTVAR
    assert (timer.srtt, timer.rttvar, timer.rto) == pytest.approx((0.004, 0.002, 0.012))
    timer.sample(0.002)  # RTTVAR = 3/4 * 0.002 + 1/4 * |0.004 - 0.002|; SRTT = 7/8 * 0.004 + 1/8 * 0.002
    assert (timer.srtt, timer.rttvar) == pytest.approx((0.00375, 0.002))
    assert timer.rto == pytest.approx(0.01175)
    for _ in range(200):  # a steady round trip: the variation decays and the RTO settles on it
        timer.sample(0.001)
    assert timer.rto == pytest.approx(0.001, rel=1e-3)
    for _ in range(200):  # a round trip below the floor: the floor holds
        timer.sample(0.0001)
    assert timer.rto == 0.0005
    wait = timer.rto
    for expected in (0.001, 0.002, 0.004):
        wait = timer.backed_off(wait)
        assert wait == pytest.approx(expected)
    for _ in range(10):
        wait = timer.backed_off(wait)
    assert wait == 0.2  # the ceiling
    assert timer.rto == 0.0005  # a request's backoff leaves the estimate alone


def test_resend_timer_refuses_a_floor_above_its_ceiling() -> None:
    with pytest.raises(ValueError, match="min_s"):
        RetransmitTimer(min_s=0.3, max_s=0.2)


def test_hello_without_answer_raises_plant_lost_after_its_timeout(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)
    with pytest.raises(PlantLost) as info:
        client.hello(HELLO, timeout=0.1)
    assert info.value.waited_s >= 0.1
    assert info.value.what == "HELLO"


def test_bye_from_the_plant_raises_plant_closed(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)

    def close_on_command(msg: Message, times: int) -> list[Message]:
        return [ack_for(msg)] if isinstance(msg, Hello) else [Bye(SESSION, "fmu failed")]

    with responding(plant, close_on_command):
        client.hello(HELLO)
        with pytest.raises(PlantClosed, match="fmu failed"):
            client.step(commands(1)[0])
    assert client.session is None


def test_bye_reaches_the_plant(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)
    with responding(plant, lambda msg, times: [ack_for(msg)] if isinstance(msg, Hello) else []):
        client.hello(HELLO)
    client.bye("run complete")
    while (got := plant.recv(1.0)) is not None and not isinstance(got[0], Bye):
        pass  # skip HELLO resends still queued from the handshake
    assert got == (Bye(SESSION, "run complete"), near.address)
    with pytest.raises(ProtocolError):
        client.bye("twice")


def test_ack_that_does_not_echo_mode_is_refused(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)

    def wrong_mode(msg: Message, times: int) -> list[Message]:
        return [HelloAck(msg.session, "m", "g", "2.0", (), Mode.REALTIME, msg.dt)]

    with responding(plant, wrong_mode), pytest.raises(ProtocolError, match="mode=realtime"):
        client.hello(HELLO)


def test_command_of_another_session_is_refused_before_sending(link: tuple[Transport, Transport]) -> None:
    near, plant = link
    client = PlantClient(near, plant.address)
    client.session = SESSION
    with pytest.raises(ProtocolError, match="session"):
        client.step(Command(OTHER_SESSION, 0, 0.0, (0.0, 0.0, 0.0), 0.0))
    assert near.counters.sent == 0


@pytest.mark.parametrize(("resend_s", "lost_s"), [(0.0, 1.0), (-0.02, 1.0), (0.5, 0.1)])
def test_client_timing_must_be_ordered(resend_s: float, lost_s: float) -> None:
    near, plant = InProcessTransport.pair()
    with pytest.raises(ValueError, match="resend_s"):
        PlantClient(near, plant.address, resend_s=resend_s, lost_s=lost_s)


def test_default_timing_matches_the_issue() -> None:
    assert (RESEND_S, LOST_S) == (0.020, 1.0)


@pytest.mark.parametrize(("spin_s", "yields"), [(0.0, False), (0.002, True)])
def test_a_receive_yields_the_core_only_while_it_spins(monkeypatch, spin_s, yields) -> None:
    turns = []
    monkeypatch.setattr(transport_module, "yield_cpu", lambda: turns.append(1))
    with UdpEndpoint(spin_s=spin_s) as endpoint:
        for _ in range(3):
            assert endpoint.recv_until(time.monotonic() + 0.005) is None  # nothing comes
    assert bool(turns) is yields
