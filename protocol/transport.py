"""Datagram transports with one interface: a UDP endpoint and an in-process pair.

Both decode what they receive through `protocol.codec.decode`, drop what fails or does not pass the
peer and session filters, count every drop by `DropReason`, and never raise for a bad datagram. An
endpoint belongs to one thread at a time (a server loop, or a client).

With `auth` (a `protocol.auth.LinkAuth`), every message sent is signed and every datagram received must
carry a valid signature: the peer filter comes first, then the signature (UNSIGNED, BAD_TAG, REPLAY,
STALE_STAMP), then decoding. Without it the endpoint neither signs nor accepts signatures.

Timeouts are absolute deadlines on `time.monotonic()`; `recv(timeout)` is `recv_until(now + timeout)`,
and a receive that drops a datagram keeps waiting until the same deadline.
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import logging
import math
import os
import queue
import select
import signal
import socket
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from time import monotonic
from types import TracebackType
from typing import Self, TypeVar

from protocol.auth import LinkAuth
from protocol.codec import MAX_DATAGRAM, decode, encode
from protocol.errors import DecodeError, DropReason, TransportError
from protocol.messages import Message

Address = tuple[str, int]  # (IPv4 address or in-process name, port)

DEFAULT_RCVBUF = 1 << 20  # bytes asked for the socket receive buffer (the kernel may cap it)
yield_cpu: Callable[[], None] = getattr(os, "sched_yield", lambda: None)  # not on every platform
DEFAULT_SPIN_S = 0.0002  # s a receive busy-polls before it sleeps in poll(), backing off after misses; 0: never
SPIN_BACKOFF_MAX = 64  # receives, the longest run of receives that skip the spin after missed spins

_DONTWAIT = socket.MSG_DONTWAIT
_log = logging.getLogger(__name__)
_T = TypeVar("_T")


def is_loopback(host: str) -> bool:
    """True for "localhost" and loopback IP literals (127.0.0.0/8, ::1). Any other name counts as not
    loopback: the check is for warning about exposure, so it errs towards warning."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class Counters:
    """Traffic of one endpoint. `received` counts valid messages handed to the caller; callers add their
    own drops (STALE, DUPLICATE, UNEXPECTED) with `drop`."""

    sent: int = 0  # datagrams sent, resends included
    resent: int = 0  # of `sent`, the resends of a client waiting for an answer
    received: int = 0  # valid messages returned by recv
    dropped: Counter[DropReason] = field(default_factory=Counter)  # datagrams dropped, by reason

    def drop(self, reason: DropReason) -> None:
        self.dropped[reason] += 1

    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    def summary(self) -> str:
        """One line for a log or an exit message, e.g. `sent=3 resent=0 received=3 dropped=1 (stale=1)`."""
        reasons = ", ".join(f"{reason.value}={n}" for reason, n in sorted(self.dropped.items(), key=_by_value))
        line = f"sent={self.sent} resent={self.resent} received={self.received} dropped={self.total_dropped}"
        return f"{line} ({reasons})" if reasons else line


def _by_value(item: tuple[DropReason, int]) -> str:
    return item[0].value


class Transport(ABC):
    """The interface of both transports, and the filtering and counting they share."""

    def __init__(self, auth: LinkAuth | None = None) -> None:
        self.auth = auth  # signs what is sent and checks what is received; None: an unauthenticated link
        self.clock: Callable[[], float] = monotonic  # the clock of recv_until's deadlines
        self.counters = Counters()
        self.expect_session: int | None = None  # when set, messages of other sessions are dropped
        self._expect_peer: Address | None = None
        # The bodies (unsigned) of the last datagram sent and of the last message received, for a message log
        # that keeps the bytes in hand. last_received may be a view into the receive buffer: valid until the
        # next receive.
        self.last_sent: bytes = b""
        self.last_received: bytes | memoryview = b""

    @property
    @abstractmethod
    def address(self) -> Address:
        """The address peers send to."""

    @property
    def expect_peer(self) -> Address | None:
        """When set, datagrams from any other address are dropped (WRONG_PEER)."""
        return self._expect_peer

    @expect_peer.setter
    def expect_peer(self, peer: Address | None) -> None:
        self._expect_peer = None if peer is None else self._normalize(peer)

    def send(self, msg: Message, addr: Address) -> None:
        """Encode `msg` and send it to `addr`, signed with a key. Raises EncodeError or TransportError."""
        self.send_encoded(encode(msg), addr)

    def send_encoded(self, body: bytes, addr: Address) -> None:
        """Send the codec's datagram `body`, signed afresh with a key (so a resend has its own stamp)."""
        auth = self.auth
        self.send_raw(body if auth is None else auth.sign(body), addr)
        self.last_sent = body

    @abstractmethod
    def send_raw(self, data: bytes, addr: Address) -> None:
        """Send these bytes as they are, never signed (a test's garbage or forgery). Raises TransportError."""

    def recv(self, timeout: float) -> tuple[Message, Address] | None:
        """The next valid message and its sender within `timeout` seconds, or None."""
        return self.recv_until(self.clock() + timeout)

    @abstractmethod
    def recv_until(self, deadline: float) -> tuple[Message, Address] | None:
        """The next valid message and its sender before `deadline` (time.monotonic() seconds), or None.
        A deadline already past still takes a datagram that is waiting; past the deadline, a dropped
        datagram ends the receive, so a flood of bad datagrams cannot hold the caller."""

    @abstractmethod
    def wake(self) -> None:
        """Make the receive waiting now, or else the next one, return None at once (safe from a signal handler
        and from another thread): a server loop that sleeps in a receive sees its stop flag without delay."""

    @abstractmethod
    def close(self) -> None:
        """Release the endpoint; later sends and receives raise TransportError."""

    def _normalize(self, peer: Address) -> Address:
        """The form in which this transport reports senders, so that filter comparisons are exact."""
        return peer

    def _accept(self, data: bytes | memoryview, sender: Address) -> Message | None:
        """The decoded message, or None after counting why it was dropped."""
        peer = self._expect_peer
        if peer is not None and sender != peer:
            self.counters.dropped[DropReason.WRONG_PEER] += 1
            return None
        try:
            if self.auth is not None:
                data = self.auth.open(data)
            msg = decode(data, self.expect_session)
        except DecodeError as exc:
            self.counters.dropped[exc.reason] += 1
            return None
        self.counters.received += 1
        self.last_received = data
        return msg

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _socket_call(call: str, fn: Callable[..., _T], *args: object) -> _T | None:
    """The one choke point for socket calls: an OSError becomes TransportError naming the call. A
    non-blocking receive that finds nothing (BlockingIOError) returns None."""
    try:
        return fn(*args)
    except BlockingIOError:
        return None
    except OSError as exc:
        raise TransportError(call, str(exc), exc.errno) from exc


class UdpEndpoint(Transport):
    """A UDP/IPv4 socket bound to (bind_host, port); port 0 picks a free port, read it from `address`.

    Binding an address that is not loopback is allowed and logs a warning: anyone who can reach the port can
    send to it (and, without `auth`, drive the session).
    """

    def __init__(self, bind_host: str = "127.0.0.1", port: int = 0, *, rcvbuf: int = DEFAULT_RCVBUF,
                 spin_s: float = DEFAULT_SPIN_S, auth: LinkAuth | None = None) -> None:
        super().__init__(auth)
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0 s, got {spin_s}")
        self.spin_s = spin_s  # s, see recv_until
        self._spin_skip = 0  # receives left that do not spin
        self._spin_backoff = 0  # receives to skip after the next missed spin
        sock = _socket_call("socket", socket.socket, socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _socket_call("setsockopt", sock.setsockopt, socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            _socket_call("bind", sock.bind, (bind_host, port))
            address = _socket_call("getsockname", sock.getsockname)
            poller = select.poll()
            _socket_call("poll.register", poller.register, sock, select.POLLIN)
        except TransportError:
            sock.close()
            raise
        # wake(): a byte down this pipe ends the poll of a receive; both ends non-blocking
        self._wake_read, self._wake_write = os.pipe()
        for fd in (self._wake_read, self._wake_write):
            os.set_blocking(fd, False)
        poller.register(self._wake_read, select.POLLIN)
        self._sock = sock
        self._address: Address = (address[0], address[1])
        self._poller = poller
        self._buffer = bytearray(MAX_DATAGRAM + 1)  # one byte more, so an oversize datagram is seen as such
        self._view = memoryview(self._buffer)
        self._closed = False
        if not is_loopback(self._address[0]):
            _log.warning(
                "UDP endpoint bound to non-loopback address %s:%d; anyone who can reach it can send to it",
                *self._address,
            )

    @property
    def address(self) -> Address:
        return self._address

    def _normalize(self, peer: Address) -> Address:
        host, port = peer
        return (_socket_call("gethostbyname", socket.gethostbyname, host), int(port))

    def send_raw(self, data: bytes, addr: Address) -> None:
        try:  # _socket_call's handling, without its call: a send every tick
            self._sock.sendto(data, addr)
        except BlockingIOError:
            pass
        except OSError as exc:
            raise TransportError("sendto", str(exc), exc.errno) from exc
        self.counters.sent += 1

    def recv_until(self, deadline: float) -> tuple[Message, Address] | None:
        if self._closed:
            raise TransportError("recvfrom_into", "endpoint is closed")
        poll = self._poller.poll
        wake_read = self._wake_read
        receive = self._sock.recvfrom_into
        buffer = self._buffer
        # Spin first, when spin_s > 0: on an idle machine a lockstep answer comes within tens of microseconds,
        # and waking a process that sleeps in poll() costs about as much again (bench/plant_roundtrip.py).
        # A spin that ends without a datagram is a miss: the answer was not imminent, or the peer is waiting
        # for the CPU this spin holds (a loaded machine). After a miss the next 1, 3, 7, ... up to
        # SPIN_BACKOFF_MAX receives go straight to poll; a spin that finds its datagram resets the backoff.
        # Each turn of the spin yields the core (sched_yield): on a machine with more runnable processes than
        # cores, the peer that is to answer may be waiting for this very core, and a spin that kept it would
        # delay the answer it waits for; with no one waiting, the yield returns at once.
        spin_s = self.spin_s
        if self._spin_skip:
            self._spin_skip -= 1
            spin_s = 0.0
        started = monotonic()
        spin_until = min(started + spin_s, deadline)
        while True:
            try:  # _socket_call's handling, without its call: every turn of the spin
                got = receive(buffer, 0, _DONTWAIT)
            except BlockingIOError:
                got = None
            except OSError as exc:
                raise TransportError("recvfrom_into", str(exc), exc.errno) from exc
            if got is not None:
                size, sender = got
                msg = self._accept(self._view[:size], sender)
                if msg is not None:
                    if spin_s:
                        self._spin_backoff = 0
                    return msg, sender
                if monotonic() >= deadline:  # a stream of bad datagrams does not hold a receive past its deadline
                    return None
                continue
            now = monotonic()
            if now >= spin_until:
                if spin_s and spin_until > started:  # a spin that had time to find something, and did not
                    self._spin_backoff = min(2 * self._spin_backoff + 1, SPIN_BACKOFF_MAX)
                    self._spin_skip = self._spin_backoff
                break
            yield_cpu()  # a peer waiting for this core runs now, not after the spin (no spin: no yield)
        while True:
            remaining = deadline - monotonic()
            timeout_ms = math.ceil(remaining * 1000.0) if remaining > 0.0 else 0
            events = _socket_call("poll", poll, timeout_ms)
            if events:
                for fd, _ in events:
                    if fd == wake_read:
                        self._drain_wake()
                        return None
                # MSG_DONTWAIT: poll can report a datagram the kernel then discards; never block here.
                got = _socket_call("recvfrom_into", receive, buffer, 0, _DONTWAIT)
                if got is not None:
                    size, sender = got
                    msg = self._accept(self._view[:size], sender)
                    if msg is not None:
                        return msg, sender
            if timeout_ms == 0:
                return None

    def wake(self) -> None:
        if self._closed:  # its pipe is closed, and its descriptors may belong to another file by now
            return
        with contextlib.suppress(BlockingIOError):  # a full pipe: awake already
            os.write(self._wake_write, b"w")

    @contextlib.contextmanager
    def waking_on_signals(self) -> Iterator[None]:
        """Within the block, any signal with a Python handler also ends the receive waiting now
        (signal.set_wakeup_fd on the wake pipe). A process-directed signal (kill, SIGTERM from a supervisor)
        can land on any thread that does not block it, such as a BLAS worker that numpy started; the main
        thread then sleeps on in poll and its handler runs only when the poll times out. With the wake pipe
        as the wakeup fd the C-level handler writes a byte whichever thread took the signal, the poll returns,
        and the handler runs in the main thread before its next receive. Main thread only."""
        previous = signal.set_wakeup_fd(self._wake_write, warn_on_full_buffer=False)
        try:
            yield
        finally:
            signal.set_wakeup_fd(previous)

    def _drain_wake(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while os.read(self._wake_read, 64):
                pass

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._view.release()
            _socket_call("close", self._sock.close)
            os.close(self._wake_read)
            os.close(self._wake_write)


_inprocess_ids = itertools.count()


class InProcessTransport(Transport):
    """One end of an in-process datagram link; make connected ends with `InProcessTransport.pair()`.

    Every message is encoded on send and decoded on receive, so filtering, limits and counters behave as
    over UDP. A datagram sent to an address other than the peer's is lost, as UDP to nowhere is.
    Thread-safe between the two ends (each end in its own thread).
    """

    def __init__(self, address: Address, auth: LinkAuth | None = None) -> None:
        super().__init__(auth)
        self._address = address
        self._inbox: queue.SimpleQueue[tuple[bytes, Address] | None] = queue.SimpleQueue()  # None: wake()
        self._peer: InProcessTransport | None = None
        self._closed = False

    @classmethod
    def pair(cls, key: bytes | None = None) -> tuple[InProcessTransport, InProcessTransport]:
        """Two connected ends, with unique addresses ("inprocess", n) and ("inprocess", n + 1); with `key`,
        both sign and check under it."""
        n = next(_inprocess_ids)
        first, second = (cls(("inprocess", 2 * n + i), None if key is None else LinkAuth(key)) for i in (0, 1))
        first._peer, second._peer = second, first
        return first, second

    @property
    def address(self) -> Address:
        return self._address

    def send_raw(self, data: bytes, addr: Address) -> None:
        if self._closed:
            raise TransportError("sendto", "endpoint is closed")
        peer = self._peer
        if peer is not None and addr == peer._address and not peer._closed:
            peer._inbox.put((bytes(data), self._address))
        self.counters.sent += 1

    def recv_until(self, deadline: float) -> tuple[Message, Address] | None:
        if self._closed:
            raise TransportError("recvfrom_into", "endpoint is closed")
        inbox = self._inbox
        while True:
            remaining = deadline - monotonic()
            try:
                item = inbox.get(timeout=remaining) if remaining > 0.0 else inbox.get_nowait()
            except queue.Empty:
                return None
            if item is None:  # wake()
                return None
            data, sender = item
            msg = self._accept(data, sender)
            if msg is not None:
                return msg, sender
            if remaining <= 0.0:
                return None

    def wake(self) -> None:
        self._inbox.put(None)

    def close(self) -> None:
        self._closed = True
