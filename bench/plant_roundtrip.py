"""Lockstep round trips per second through the plant process, against a bare msgpack-over-UDP ping-pong.

Target (issue 3, "Benchmark"): plant / bare >= 0.6, both measured in the same run.

- plant: `PlantClient.step` against `python -m plant_fmu --mode lockstep` serving the quadrotor FMU. One round
  trip is: build and encode a COMMAND, UDP, strict decode, one doStep (RK4 inside the FMU), build and encode
  the STATE, UDP, strict decode on the client.
- bare: two Python processes; the client packs a COMMAND-shaped map with msgpack and sends it, the echo
  process unpacks it and answers with a STATE-shaped map, which the client unpacks. The same datagrams as the
  protocol's, without validation, FMU or session logic. It waits either with a blocking `recvfrom` without
  timeout, or with a timed wait (`poll` with a timeout, then a non-blocking `recvfrom`), on both sides.

The ratio uses the timed bare ping-pong: both ends of the protocol must wait with a timeout (the client resends
after 20 ms and gives up after 1 s; the plant watches its stop flag, its idle timeout and, in realtime, its
deadlines), so a ping-pong that blocks forever does less than any correct endpoint could. Both are printed:
on an idle machine they are close; under load the blocking one was often the faster (two syscalls per receive
instead of one), so there the ratio against it would be lower.

Waiting dominates on this 2-core VM: waking a process that sleeps in the kernel costs tens of microseconds
when the other core is idle, more than the Python work of a round trip, and little when every core is busy
(no idle core to wake). So every variant is measured twice: on the machine as it is, and with one CPU-bound
competitor process per core. `UdpEndpoint(spin_s=...)` busy-polls up to spin_s before it sleeps, backing off
after spins that miss (protocol/transport.py); the plant takes the same through `--spin-s`, and both ends
use the variant's value. `spin_s=0` is the default; 0.5 ms is the spin first tried, 50 us about the time the
plant takes to answer. The bare ping-pong with a fixed 0.5 ms spin (no backoff) shows what spinning does to a
loaded machine without the backoff.

ROUNDS short rounds interleave the variants, the order rotated each round, so that the other processes of a
shared machine weigh on every variant alike; the medians are reported, with the rounds' range.
"""

from __future__ import annotations

import os
import re
import select
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import msgpack

from plant_fmu import build
from protocol.client import PlantClient
from protocol.codec import encode
from protocol.messages import Command, Hello, State, new_session_id
from protocol.transport import DEFAULT_SPIN_S, Address, UdpEndpoint, yield_cpu

ROUND_TRIPS = 1500  # per variant and round, machine as it is
LOADED_ROUND_TRIPS = 1000  # per variant and round, with competitors
ROUNDS = 9  # short interleaved rounds: the other processes of a shared machine come and go
COMPETITORS = os.cpu_count() or 2  # CPU-bound processes of the loaded measurement: one per core
SPIN_S = 0.0005  # s, the spin measured against the default
SHORT_SPIN_S = 0.00005  # s, a spin about as long as the plant takes to answer
DT = 0.005  # s
TARGET_RATIO = 0.6
START_TIMEOUT_S = 30.0  # s for a child process to print its port
RECV_TIMEOUT_S = 1.0  # s, the timed wait of the bare ping-pong
READY = re.compile(r"udp://([0-9.]+):(\d+)$")
ROOT = Path(__file__).resolve().parent.parent

# The bare ping-pong's datagrams: the protocol's own COMMAND and STATE, as plain msgpack maps.
_SESSION = 0x8F3A_51C2_0D9E_7B64
COMMAND_BODY = msgpack.unpackb(encode(Command(_SESSION, 0, 0.0, (0.1, -0.2, 0.05), 0.1)))
STATE_BODY = msgpack.unpackb(encode(State(_SESSION, 0, 0.005, (1.25, -0.5, 2.0), (0.3, 0.1, -0.05),
                                          (0.01, -0.02, 0.1), (0.001, 0.002, 0.0), 9.81)))


def _wait_function(sock: socket.socket, wait: str, spin_s: float) -> Callable[[], tuple[bytes, Address] | None]:
    """The receive of the bare ping-pong: 'blocking' recvfrom, or 'timed' poll + recvfrom after `spin_s` of
    busy-polling (yielding the core each turn, as the link's endpoints do), which returns None after
    RECV_TIMEOUT_S without a datagram."""
    if wait == "blocking":
        return lambda: sock.recvfrom(2048)
    poller = select.poll()
    poller.register(sock, select.POLLIN)
    timeout_ms = int(RECV_TIMEOUT_S * 1000)

    def timed() -> tuple[bytes, Address] | None:
        spin_until = time.monotonic() + spin_s
        while True:
            try:
                return sock.recvfrom(2048, socket.MSG_DONTWAIT)
            except BlockingIOError:
                if time.monotonic() >= spin_until:
                    break
                yield_cpu()  # as UdpEndpoint's spin does
        while True:
            if not poller.poll(timeout_ms):
                return None
            try:
                return sock.recvfrom(2048, socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue

    return timed


def echo(wait: str, spin_s: float) -> None:
    """The bare ping-pong's far end (a child process): answer each COMMAND-shaped map with a STATE-shaped one."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    print(f"echo on udp://127.0.0.1:{sock.getsockname()[1]}", flush=True)
    receive = _wait_function(sock, wait, spin_s)
    state = dict(STATE_BODY)
    while True:
        got = receive()
        if got is None:  # a timed wait's timeout, where a real endpoint would check its flags
            continue
        data, sender = got
        state["seq"] = msgpack.unpackb(data)["seq"]
        sock.sendto(msgpack.packb(state), sender)


def bare_rate(address: Address, wait: str, spin_s: float, n: int) -> float:
    """Round trips per second of the bare ping-pong against the echo at `address`."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        receive = _wait_function(sock, wait, spin_s)
        command = dict(COMMAND_BODY)
        start = time.perf_counter()
        for k in range(n):
            command["seq"] = k
            sock.sendto(msgpack.packb(command), address)
            got = receive()
            if got is None:
                raise TimeoutError(f"bare ping-pong: no answer from {address} within {RECV_TIMEOUT_S} s")
            msgpack.unpackb(got[0])
        return n / (time.perf_counter() - start)


def plant_rate(address: Address, spin_s: float, n: int) -> float:
    """Lockstep round trips per second of PlantClient.step, in a fresh session of the plant at `address`."""
    with UdpEndpoint(spin_s=spin_s) as endpoint:
        client = PlantClient(endpoint, address)
        session = new_session_id()
        client.hello(Hello(session, "lockstep", DT, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), 0.0))
        commands = [Command(session, k, k * DT, (0.1, -0.1, 0.0), 0.0) for k in range(n)]
        start = time.perf_counter()
        for command in commands:
            client.step(command)
        rate = n / (time.perf_counter() - start)
        client.bye("benchmark round done")
        return rate


@contextmanager
def child(args: list[str]) -> Iterator[Address]:
    """A Python child process that prints `... udp://HOST:PORT` once bound; stopped (SIGTERM) on exit."""
    proc = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
        match = READY.search(proc.stdout.readline().strip()) if ready else None
        if match is None:
            raise RuntimeError(f"{' '.join(args)}: did not start")
        yield match.group(1), int(match.group(2))
    finally:
        proc.terminate()
        try:
            proc.wait(START_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        proc.stdout.close()


@contextmanager
def competitors(count: int) -> Iterator[None]:
    """`count` CPU-bound processes for as long as the block runs."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


Variant = tuple[str, Callable[[int], float]]  # (label, round trips -> rate)
BARE_TIMED = "bare, timed wait"
PLANT_DEFAULT = f"plant, spin_s={DEFAULT_SPIN_S:g} (default)"


@contextmanager
def variants() -> Iterator[list[Variant]]:
    """Every measured variant, its child processes running."""
    fmu = str(build.build("quadrotor"))
    with ExitStack() as stack:
        def plant(spin_s: float) -> Variant:
            address = stack.enter_context(
                child(["-m", "plant_fmu", "--fmu", fmu, "--port", "0", "--spin-s", str(spin_s)]))
            label = PLANT_DEFAULT if spin_s == DEFAULT_SPIN_S else f"plant, spin_s={spin_s:g}"
            return label, lambda n: plant_rate(address, spin_s, n)

        def bare(label: str, wait: str, spin_s: float) -> Variant:
            address = stack.enter_context(child(["-m", "bench.plant_roundtrip", "--echo", wait, str(spin_s)]))
            return label, lambda n: bare_rate(address, wait, spin_s, n)

        yield [
            bare("bare, blocking recvfrom", "blocking", 0.0),
            bare(BARE_TIMED, "timed", 0.0),
            bare(f"bare, timed wait, fixed spin {SPIN_S:g} s", "timed", SPIN_S),
            plant(DEFAULT_SPIN_S),
            plant(SPIN_S),
            plant(SHORT_SPIN_S),
        ]


def measure(measured: list[Variant], n: int, rounds: int = ROUNDS) -> dict[str, list[float]]:
    """Rates of each variant over `rounds` interleaved rounds of `n` round trips, the order rotated."""
    rates: dict[str, list[float]] = {label: [] for label, _ in measured}
    for r in range(rounds):
        shift = r % len(measured)
        for label, rate in measured[shift:] + measured[:shift]:
            rates[label].append(rate(n))
    return rates


def report(title: str, rates: dict[str, list[float]]) -> float:
    """Print one table (median, min and max of the rounds); returns the ratio default plant / timed bare."""
    medians = {label: statistics.median(values) for label, values in rates.items()}
    print(f"{title}  (load average {os.getloadavg()[0]:.2f})")
    for label, values in rates.items():
        versus = f"  = {medians[label] / medians[BARE_TIMED]:.2f} x bare timed" if label.startswith("plant") else ""
        print(f"  {label:40s} {medians[label]:8,.0f} /s  ({min(values):7,.0f} .. {max(values):7,.0f}){versus}")
    ratio = medians[PLANT_DEFAULT] / medians[BARE_TIMED]
    verdict = "meets" if ratio >= TARGET_RATIO else "MISSES"
    print(f"  ratio plant (default) / bare (timed wait): {ratio:.2f}   target >= {TARGET_RATIO}: {verdict}")
    return ratio


def main() -> dict[str, float]:
    print(f"plant round trips (lockstep, quadrotor FMU, PlantClient.step) vs a bare msgpack/UDP ping-pong; "
          f"medians of {ROUNDS} interleaved rounds (min .. max):")
    with variants() as measured:
        idle = measure(measured, ROUND_TRIPS)
        ratio = report(f" machine as it is, {ROUND_TRIPS} round trips per round", idle)
        with competitors(COMPETITORS):
            loaded = measure(measured, LOADED_ROUND_TRIPS)
            loaded_ratio = report(f" with {COMPETITORS} CPU-bound competitors, {LOADED_ROUND_TRIPS} per round",
                                  loaded)
    return {"ratio": ratio, "loaded_ratio": loaded_ratio}


if __name__ == "__main__":
    if sys.argv[1:2] == ["--echo"]:
        echo(sys.argv[2], float(sys.argv[3]))
    else:
        main()
