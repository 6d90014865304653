"""The plant process, live: `python -m plant_fmu` served over loopback UDP (issue 3, "The plant process").

Every test starts its own plant on a free port (--port 0, the port read back from the ready line) and stops it.
Waits are on events (a datagram, a process exit) with generous timeouts; none is a synchronisation by sleep.
What the plant did is read from its own exit line (`plant_fmu: stopped (...); ...; sent=... dropped=N (...)`).
"""

from __future__ import annotations

import ctypes
import math
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import zipfile
from collections import Counter
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import msgpack
import numpy as np
import pytest

from plant_fmu.plant import Plant
from plant_fmu.server import FAILSAFE_ACCEL_MAX, FAILSAFE_TAU_S, PlantServer, StopReason, hover_command
from protocol import (
    LOST_S,
    Busy,
    Bye,
    Command,
    DecodeError,
    DropReason,
    Hello,
    HelloAck,
    LinkAuth,
    PlantClient,
    PlantClosed,
    PlantLost,
    State,
    StateFlags,
    UdpEndpoint,
    decode,
    encode,
    new_key,
    new_session_id,
)

DT = 0.005  # s
START = (0.0, 0.0, 2.0)  # m, where the lockstep runs start
WAIT_S = 20.0  # s, generous bound on any wait for an event that must happen (a line, an answer, an exit)
EXACT = {"rto_min_s": 5.0}  # client options for a test that counts datagrams: no answer is ever late enough to resend
CLEAN_STEPS = 2000

READY = re.compile(r"^plant_fmu: serving (?P<model>\S+) \((?P<mode>\w+)\) on udp://(?P<host>[0-9.]+):(?P<port>\d+)$")
STOPPED = re.compile(
    r"^plant_fmu: stopped \((?P<reason>[^)]*)\); sessions=(?P<sessions>\d+) failsafe_entries=(?P<failsafe>\d+); "
    r"sent=(?P<sent>\d+) resent=\d+ received=(?P<received>\d+) dropped=(?P<dropped>\d+)(?: \((?P<reasons>[^)]*)\))?; "
    r"(?P<lateness>.*)$",
    re.MULTILINE,
)
LATENESS = re.compile(r"lateness ms: p50=[0-9.]+ p99=[0-9.]+ max=[0-9.]+ over (?P<steps>\d+) steps")


@dataclass(frozen=True)
class ExitReport:
    """What the plant printed on exit."""

    reason: str  # "signal" or "idle timeout"
    sessions: int
    failsafe_entries: int
    sent: int  # datagrams
    received: int  # valid messages
    dropped: Counter[DropReason]  # datagrams, by reason
    lateness: str  # the lateness summary

    @classmethod
    def parse(cls, stdout: str) -> ExitReport:
        match = STOPPED.search(stdout)
        assert match is not None, f"no exit line in the plant's output: {stdout!r}"
        dropped: Counter[DropReason] = Counter()
        for item in filter(None, (match["reasons"] or "").split(", ")):
            name, n = item.split("=")
            dropped[DropReason(name)] = int(n)
        assert sum(dropped.values()) == int(match["dropped"])
        return cls(match["reason"], int(match["sessions"]), int(match["failsafe"]), int(match["sent"]),
                   int(match["received"]), dropped, match["lateness"])


class Served:
    """One `python -m plant_fmu` child process, started on a free port; with `key`, handed over its stdin."""

    def __init__(self, fmu: Path, mode: str = "lockstep", *extra: str, key: bytes | None = None,
                 env: dict[str, str] | None = None) -> None:
        command = [sys.executable, "-m", "plant_fmu", "--fmu", str(fmu), "--port", "0", "--mode", mode, *extra]
        if key is not None:
            command.append("--key-stdin")
        self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=None if env is None else {**os.environ, **env})
        if key is not None:
            self.proc.stdin.buffer.write(key)
        self.proc.stdin.close()
        self.proc.stdin = None  # communicate() must not flush it
        ready, _, _ = select.select([self.proc.stdout], [], [], WAIT_S)
        line = self.proc.stdout.readline().strip() if ready else ""
        match = READY.match(line)
        if match is None:
            self.proc.kill()
            _, err = self.proc.communicate()
            pytest.fail(f"plant did not start: {line!r} {err!r}")
        self.ready_line = line
        self.address = (match["host"], int(match["port"]))
        self.stdout = ""
        self.stderr = ""

    def stop(self, sig: signal.Signals = signal.SIGTERM) -> int:
        """Send `sig` (if still running) and wait for the exit; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            out, err = self.proc.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            pytest.fail(f"plant did not exit on {sig.name}")
        self.stdout += out
        self.stderr += err
        return self.proc.returncode

    def wait(self) -> int:
        """Wait for the process to exit by itself; returns the exit code."""
        try:
            out, err = self.proc.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
            pytest.fail("plant did not exit by itself")
        self.stdout += out
        self.stderr += err
        return self.proc.returncode

    def report(self) -> ExitReport:
        return ExitReport.parse(self.stdout)


@contextmanager
def served(fmu: Path, mode: str = "lockstep", *extra: str, key: bytes | None = None,
           env: dict[str, str] | None = None) -> Iterator[Served]:
    plant = Served(fmu, mode, *extra, key=key, env=env)
    try:
        yield plant
    finally:
        if plant.proc.returncode is None:
            plant.stop()


@contextmanager
def connected(address: tuple[str, int], key: bytes | None = None, **client_options: float) -> Iterator[PlantClient]:
    """A client on its own endpoint, talking to `address`, signing with `key` if given."""
    with UdpEndpoint(auth=None if key is None else LinkAuth(key)) as endpoint:
        yield PlantClient(endpoint, address, **client_options)


def hello(session: int, mode: str = "lockstep", pos0: Sequence[float] = START,
          params: dict[str, float] | None = None) -> Hello:
    return Hello(session, mode, DT, pos0, (0.0, 0.0, 0.0), 0.0, params or {})


def seeded_commands(n: int, seed: int = 3) -> list[tuple[tuple[float, float, float], float]]:
    """(u_a in m/s^2, yaw in rad) per step: bounded random accelerations, a slow yaw sweep."""
    rng = np.random.default_rng(seed)
    accel = rng.uniform(-1.5, 1.5, size=(n, 3))
    yaw = 0.3 * np.sin(np.arange(n) * DT)
    return [((float(a[0]), float(a[1]), float(a[2])), float(psi)) for a, psi in zip(accel, yaw, strict=True)]


COMMANDS = seeded_commands(CLEAN_STEPS)


def command(session: int, k: int) -> Command:
    accel, yaw = COMMANDS[k]
    return Command(session, k, k * DT, accel, yaw)


def fly(client: PlantClient, first: int, last: int) -> list[State]:
    """Steps first..last-1 of COMMANDS through the client's open session."""
    return [client.step(command(client.session, k)) for k in range(first, last)]


def trajectory(states: Sequence[State]) -> bytes:
    """Everything a STATE says but its session id, as raw float64 bytes: equal bytes are equal bits."""
    rows = [(s.seq, s.t, *s.pos, *s.vel, *s.att, *s.rates, s.thrust, s.flags) for s in states]
    return np.array(rows, dtype=np.float64).tobytes()


def next_message(endpoint: UdpEndpoint):
    got = endpoint.recv(WAIT_S)
    assert got is not None, "no answer from the plant"
    return got[0]


@pytest.fixture(scope="module")
def clean_run(quadrotor_fmu: Path) -> list[State]:
    """CLEAN_STEPS lockstep steps of COMMANDS on a fresh plant, undisturbed."""
    with served(quadrotor_fmu) as plant, connected(plant.address) as client:
        client.hello(hello(new_session_id()))
        states = fly(client, 0, CLEAN_STEPS)
    return states


# ---- lockstep ----


def test_two_runs_with_the_same_commands_are_bit_identical(quadrotor_fmu, clean_run):
    with served(quadrotor_fmu) as plant, connected(plant.address) as client:
        client.hello(hello(new_session_id()))
        states = fly(client, 0, CLEAN_STEPS)
    assert trajectory(states) == trajectory(clean_run)
    assert [s.seq for s in states] == list(range(CLEAN_STEPS))
    # the run is not trivially constant: the vehicle moved and turned
    assert np.ptp([s.pos for s in states], axis=0).min() > 0.1
    assert max(abs(s.att[2]) for s in states) > 0.1


class LossyProxy:
    """A UDP relay between one client and the plant that drops every 7th datagram in each direction and sends
    every 11th twice (a datagram that is both is dropped). Runs in its own thread until `close()`."""

    DROP_EVERY = 7
    DUPLICATE_EVERY = 11

    def __init__(self, plant: tuple[str, int]) -> None:
        self.plant = plant
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the client sends here
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the plant sees this as its peer
        self.front.bind(("127.0.0.1", 0))
        self.back.bind(("127.0.0.1", 0))
        self.address = self.front.getsockname()
        self.client: tuple[str, int] | None = None
        self.seen = {"to_plant": 0, "to_client": 0}
        self.dropped = {"to_plant": 0, "to_client": 0}
        self.duplicated = {"to_plant": 0, "to_client": 0}
        self.delivered: dict[str, Counter[str]] = {"to_plant": Counter(), "to_client": Counter()}  # by type code
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, name="lossy-proxy", daemon=True)
        self._thread.start()

    def _forward(self, direction: str, data: bytes, out: socket.socket, to: tuple[str, int]) -> None:
        self.seen[direction] += 1
        n = self.seen[direction]
        if n % self.DROP_EVERY == 0:
            self.dropped[direction] += 1
            return
        copies = 2 if n % self.DUPLICATE_EVERY == 0 else 1
        self.duplicated[direction] += copies - 1
        self.delivered[direction][msgpack.unpackb(data)["type"]] += copies
        for _ in range(copies):
            out.sendto(data, to)

    def _relay(self) -> None:
        poller = select.poll()
        poller.register(self.front, select.POLLIN)
        poller.register(self.back, select.POLLIN)
        while not self._stop.is_set():
            for fd, _ in poller.poll(20):
                if fd == self.front.fileno():
                    data, self.client = self.front.recvfrom(65536)
                    self._forward("to_plant", data, self.back, self.plant)
                elif self.client is not None:
                    data, _ = self.back.recvfrom(65536)
                    self._forward("to_client", data, self.front, self.client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(WAIT_S)
        assert not self._thread.is_alive()
        self.front.close()
        self.back.close()


def test_lossy_duplicating_link_completes_without_a_double_step(quadrotor_fmu, clean_run):
    # The plant exits by its idle timeout once the proxy is gone, so it has taken every datagram delivered.
    with served(quadrotor_fmu, "lockstep", "--idle-timeout", "1") as plant:
        proxy = LossyProxy(plant.address)
        try:
            # resend after 2 ms rather than the default 20 ms: ~570 datagrams are lost on the way
            with connected(proxy.address, resend_s=0.002) as client:
                client.hello(hello(new_session_id()))
                states = fly(client, 0, CLEAN_STEPS)
        finally:
            proxy.close()
        assert plant.wait() == 0
    assert trajectory(states) == trajectory(clean_run)
    assert all(proxy.dropped.values()) and all(proxy.duplicated.values())
    to_plant = proxy.delivered["to_plant"]
    assert set(to_plant) == {"HELLO", "COMMAND"}
    report = plant.report()
    assert report.received == to_plant.total()
    # every COMMAND datagram beyond the first of each seq was answered from memory, never stepped
    assert to_plant["COMMAND"] > CLEAN_STEPS + 100
    assert report.dropped == Counter({DropReason.DUPLICATE: to_plant["COMMAND"] - CLEAN_STEPS})
    assert report.sent >= proxy.seen["to_client"]


# ---- fuzzing a live plant ----

FUZZ_STEPS = 500
FUZZ_PER_STEP = 20  # garbage datagrams before each step: 10,000 in all
WEIRD_VALUES = (
    math.nan, math.inf, -math.inf, 1e308, -1, 2**53 + 1, 2**64 - 1, -(2**63), True, None, "", "lockstep",
    "x" * 300, b"\x00\x01", [], [1.0, 2.0], [1.0] * 4, [[1.0, 2.0, 3.0]], [1.0, math.nan, 0.0], {"a": 1.0}, {1: 2.0},
    msgpack.ExtType(5, b"x"), msgpack.Timestamp(1, 0), 3, 0.5,
)


def random_object(rng: random.Random, depth: int = 0) -> object:
    kind = rng.randrange(7 if depth < 4 else 4)
    if kind == 0:
        return rng.randrange(-(2**63), 2**64)
    if kind == 1:
        return rng.choice((rng.uniform(-1e6, 1e6), math.nan, math.inf))
    if kind == 2:
        return "".join(rng.choice("abcdefgh_tv\u00e9\u2603") for _ in range(rng.randrange(12)))
    if kind == 3:
        return rng.randbytes(rng.randrange(8))
    if kind == 4:
        return [random_object(rng, depth + 1) for _ in range(rng.randrange(5))]
    if kind == 5:
        return {rng.choice(("v", "type", "session", "seq", "t", "a", "yaw", "k")): random_object(rng, depth + 1)
                for _ in range(rng.randrange(5))}
    return msgpack.ExtType(rng.randrange(128), rng.randbytes(rng.randrange(4)))


def fuzz_datagrams(rng: random.Random, session: int, n: int) -> list[bytes]:
    """Seeded random and mutated datagrams aimed at the live `session`, including valid messages of that
    session (a future COMMAND, a BYE, a HELLO): they come from another peer, so they must change nothing."""
    live = [
        encode(Command(session, 10**6, 1.0, (5.0, 0.0, 0.0), 1.0)),
        encode(Bye(session, "hijack")),
        encode(hello(session, pos0=(9.0, 9.0, 9.0))),
        encode(hello(new_session_id())),
        encode(State(session, 3, 0.02, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 9.8)),
        encode(HelloAck(session, "quadrotor", "{guid}", "2.0", ("x", "y"), "lockstep", DT)),
    ]
    bodies = [msgpack.unpackb(data) for data in live]

    def one() -> bytes:
        template = rng.choice(live)
        kind = rng.randrange(9)
        if kind == 0:
            return rng.randbytes(rng.choice((rng.randrange(16), rng.randrange(16, 1400), rng.randrange(1401, 1600))))
        if kind == 1:
            flipped = bytearray(template)
            for _ in range(rng.randint(1, 6)):
                flipped[rng.randrange(len(flipped))] ^= 1 << rng.randrange(8)
            return bytes(flipped)
        if kind == 2:
            return template[: rng.randrange(len(template))]
        if kind == 3:
            i = rng.randrange(len(template))
            return template[:i] + rng.randbytes(rng.randrange(1, 4)) + template[i + rng.randrange(3):]
        if kind == 4:
            return template + rng.choice((rng.randbytes(rng.randint(1, 8)), rng.choice(live)))
        if kind == 5:
            body = dict(rng.choice(bodies))
            key = rng.choice(list(body))
            action = rng.randrange(3)
            if action == 0:
                body[key] = rng.choice(WEIRD_VALUES)
            elif action == 1:
                del body[key]
            else:
                body[rng.choice(("extra", "seq", "t", "k"))] = rng.choice(WEIRD_VALUES)
            return msgpack.packb(body)
        if kind == 6:
            return msgpack.packb(random_object(rng))
        if kind == 7:
            return b"\x91" * rng.randrange(100, 1400) + b"\xc0"  # an array in an array in an array ...
        return template

    return [one() for _ in range(n)]


def valid_or_none(data: bytes):
    """The message in `data`, or None if it is not one."""
    try:
        return decode(data)
    except DecodeError:
        return None


def reason_at_plant(data: bytes) -> DropReason:
    """Why the plant must drop `data` sent from a peer that holds no session."""
    try:
        decode(data)
    except DecodeError as exc:
        return exc.reason
    return DropReason.WRONG_PEER


def test_fuzzed_plant_keeps_the_clean_trajectory_and_counts_every_datagram(quadrotor_fmu, clean_run):
    session = new_session_id()
    garbage = fuzz_datagrams(random.Random(20240603), session, FUZZ_STEPS * FUZZ_PER_STEP)
    expected = Counter(map(reason_at_plant, garbage))
    assert len(expected) >= 15  # the fuzz reaches many distinct checks, valid hijack attempts included
    assert expected[DropReason.WRONG_PEER] > 0

    # The plant exits by its idle timeout after the last step (garbage does not keep it alive), so it has taken
    # every datagram sent; its BYE on exit tells the client.
    with (served(quadrotor_fmu, "lockstep", "--idle-timeout", "1") as plant, connected(plant.address) as client,
          UdpEndpoint() as attacker):
        client.hello(hello(session))
        hello_resends = client.transport.counters.resent
        states = []
        for k in range(FUZZ_STEPS):
            for data in garbage[k * FUZZ_PER_STEP:(k + 1) * FUZZ_PER_STEP]:
                attacker.send_raw(data, plant.address)
            states.append(client.step(command(session, k)))
        command_resends = client.transport.counters.resent - hello_resends
        assert plant.wait() == 0
        farewell = next_message(client.transport)
        leaked = []
        while (got := attacker.recv(0.0)) is not None:
            leaked.append(got[0])

    assert trajectory(states) == trajectory(clean_run[:FUZZ_STEPS])
    assert isinstance(farewell, Bye) and farewell.session == session
    # the plant answered the attacker only to refuse each of its valid HELLOs: BUSY, with the owner's age
    hellos = [msg for msg in map(valid_or_none, garbage) if isinstance(msg, Hello)]
    assert hellos and [type(msg) for msg in leaked] == [Busy] * len(hellos)
    assert [msg.session for msg in leaked] == [msg.session for msg in hellos]
    report = plant.report()
    assert report.reason == "idle timeout"
    expected[DropReason.DUPLICATE] += command_resends  # a client resend is answered, not stepped
    assert report.dropped == +expected
    valid_garbage = expected[DropReason.WRONG_PEER]
    assert report.received == 1 + hello_resends + FUZZ_STEPS + command_resends + valid_garbage
    assert report.sent == 1 + hello_resends + FUZZ_STEPS + command_resends + len(hellos) + 1  # last: BYE on exit
    assert report.sessions == 1


# ---- sessions ----


def test_duplicate_command_gets_the_same_state_and_a_stale_one_is_dropped(quadrotor_fmu, clean_run):
    session = new_session_id()
    with served(quadrotor_fmu) as plant, connected(plant.address, **EXACT) as client:
        endpoint = client.transport
        client.hello(hello(session))
        first = fly(client, 0, 2)
        # COMMAND 1 again, even with another acceleration: the same STATE 1, no second step
        endpoint.send(Command(session, 1, DT, (9.0, 9.0, 9.0), 0.0), plant.address)
        repeated = next_message(endpoint)
        # COMMAND 0 is stale: no answer, so the next datagram to arrive is the answer to COMMAND 2
        endpoint.send(command(session, 0), plant.address)
        endpoint.send(command(session, 2), plant.address)
        after = next_message(endpoint)
        assert plant.stop() == 0
    assert repeated == first[1]
    assert isinstance(after, State) and after.seq == 2
    assert trajectory([*first, after]) == trajectory(clean_run[:3])
    report = plant.report()
    assert report.dropped == Counter({DropReason.DUPLICATE: 1, DropReason.STALE: 1})


def test_second_hello_of_the_session_gets_the_same_ack_without_reset(quadrotor_fmu, clean_run):
    session = new_session_id()
    with served(quadrotor_fmu) as plant, connected(plant.address) as client:
        ack = client.hello(hello(session))
        before = fly(client, 0, 10)
        again = client.hello(hello(session))
        after = fly(client, 10, 20)
        assert plant.stop() == 0
    assert again == ack
    assert ack.session == session and ack.model_name == "quadrotor" and ack.fmi_version == "2.0"
    assert {"ax_cmd", "ay_cmd", "az_cmd", "x", "y", "z", "vx", "vy", "vz"} <= set(ack.variables)
    assert trajectory(before + after) == trajectory(clean_run[:20])  # a reset would restart from t = 0
    assert plant.report().sessions == 1


def test_after_bye_a_new_hello_starts_a_fresh_session_with_the_fmu_reset(quadrotor_fmu, clean_run):
    with served(quadrotor_fmu) as plant, connected(plant.address) as client:
        client.hello(hello(new_session_id()))
        first = fly(client, 0, 50)
        client.bye("first run done")
        # another start, another mass and other commands in between
        other = client.hello(hello(new_session_id(), pos0=(5.0, -3.0, 7.0), params={"mass": 9.0}))
        moved = [client.step(Command(other.session, k, k * DT, (0.0, 1.0, 0.5), 0.0)) for k in range(50)]
        client.bye("second run done")
        client.hello(hello(new_session_id()))
        third = fly(client, 0, 50)
        assert plant.stop() == 0
    assert moved[0].pos == pytest.approx((5.0, -3.0, 7.0), abs=1e-3)
    assert moved[-1].thrust > 2.0 * first[-1].thrust  # the heavier vehicle needs more thrust
    assert trajectory(third) == trajectory(first) == trajectory(clean_run[:50])
    assert plant.report().sessions == 3


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_single_session_plant_exits_zero_on_the_controllers_bye(quadrotor_fmu, mode):
    session, key = new_session_id(), new_key()
    # an hour of idle time left and no signal: only the BYE can end it
    with served(quadrotor_fmu, mode, "--single-session", "--idle-timeout", "3600", key=key) as plant, \
            connected(plant.address, key) as client:
        client.hello(hello(session, mode))
        if mode == "lockstep":
            fly(client, 0, 10)
        client.bye("run finished")
        assert plant.wait() == 0
    report = plant.report()
    assert (report.reason, report.sessions) == ("session ended", 1)
    assert plant.stderr == ""


def test_stop_wakes_a_server_waiting_in_a_receive(quadrotor_fmu):
    """stop() (a signal handler's or the parent watcher's) ends serve() at once, not at the next datagram or at
    the idle timeout (an hour here): the receive it sleeps in is woken."""
    with Plant(quadrotor_fmu) as fmu, UdpEndpoint() as endpoint, connected(endpoint.address) as client:
        server = PlantServer(fmu, endpoint, idle_timeout=3600.0, log=lambda _: None)
        ended: list[StopReason] = []
        serving = threading.Thread(target=lambda: ended.append(server.serve()), daemon=True)
        serving.start()
        client.hello(hello(new_session_id()))  # answered: the loop is back in its receive, or about to be
        server.stop(StopReason.PARENT)
        serving.join(WAIT_S)
        assert not serving.is_alive(), "serve() slept on after stop()"
    assert ended == [StopReason.PARENT]


@pytest.mark.parametrize(("plant_mode", "asked"), [("lockstep", "realtime"), ("realtime", "lockstep")])
def test_hello_with_the_wrong_mode_gets_a_bye(quadrotor_fmu, plant_mode, asked):
    with served(quadrotor_fmu, plant_mode) as plant, connected(plant.address) as client:
        with pytest.raises(PlantClosed, match=f"mode mismatch: this plant serves {plant_mode}"):
            client.hello(hello(new_session_id(), mode=asked))
        assert plant.stop() == 0
    assert plant.report().sessions == 0


# ---- realtime ----

RT_TICKS = 600  # 3 s at 200 Hz
PAUSE = range(200, 300)  # ticks without a COMMAND: 0.5 s, from t = 1 s


def flight_plan(n: int) -> tuple[float, float, float]:
    """u_a (m/s^2) at tick n: speed up along x, climbing in the last 0.25 s before the pause; then slow down."""
    if n >= PAUSE.stop:
        return (-0.5, 0.0, 0.0)
    return (1.0, 0.0, 0.8 if n >= PAUSE.start - 50 else 0.0)


@pytest.mark.parametrize("vel", [(0.5, 0.0, 0.0), (0.0, 0.0, -0.3), (2.0, -1.0, 0.5), (0.0, 6.0, 0.0),
                                 (1.5, 0.5, 0.7)])
def test_hover_command_brakes_altitude_first_to_rest(vel):
    tau, a_max = FAILSAFE_TAU_S, FAILSAFE_ACCEL_MAX
    u = np.array(hover_command(vel))
    assert np.linalg.norm(u) <= a_max + 1e-12
    assert u[2] == pytest.approx(np.clip(-vel[2] / tau, -a_max, a_max))  # the altitude takes what it needs
    v_xy = np.array(vel[:2])
    if v_xy.any():  # the rest brakes straight against the horizontal velocity
        assert abs(u[0] * v_xy[1] - u[1] * v_xy[0]) < 1e-12 and u[:2] @ v_xy < 0.0  # parallel, opposed
    # on r'' = u_a the vehicle comes to rest, and a climb of |vz| <= a_max * tau stops within |vz| * tau
    h, r, v = 1e-4, np.zeros(3), np.array(vel)
    for _ in range(60_000):
        v_next = v + h * np.array(hover_command(tuple(v)))
        r += 0.5 * h * (v + v_next)
        v = v_next
    assert np.linalg.norm(v) < 1e-3 * math.hypot(*vel)
    if abs(vel[2]) <= a_max * tau:
        assert abs(r[2]) == pytest.approx(abs(vel[2]) * tau, rel=0.01)


def test_hover_command_at_rest_is_zero():
    assert hover_command((0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)


def test_realtime_run_enters_and_leaves_failsafe_holding_altitude(quadrotor_fmu):
    session = new_session_id()
    with served(quadrotor_fmu, "realtime") as plant, connected(plant.address) as client:
        endpoint = client.transport
        client.hello(hello(session, mode="realtime"))
        received: list[tuple[float, State]] = []  # (monotonic s at arrival, state)
        last_before_pause = 0.0  # monotonic s at which the last COMMAND before the pause was sent
        t0 = time.monotonic()
        for n in range(RT_TICKS):
            deadline = t0 + n * DT
            while (got := endpoint.recv_until(deadline)) is not None:
                received.append((time.monotonic(), got[0]))
            if n in PAUSE:
                continue
            accel = flight_plan(n)
            endpoint.send(Command(session, n, n * DT, accel, 0.0), plant.address)
            if n == PAUSE.start - 1:
                last_before_pause = time.monotonic()
        client.bye("done")
        assert plant.stop() == 0

    states = [state for _, state in received]
    assert all(isinstance(s, State) for s in states)
    seqs = [s.seq for s in states]
    assert seqs == sorted(set(seqs))
    assert seqs[-1] >= RT_TICKS * 3 // 4  # the plant kept its 200 Hz clock for the 3 s
    failsafe = [(at, s) for at, s in received if s.flags & StateFlags.FAILSAFE]
    assert failsafe, "no STATE had the FAILSAFE flag during the 0.5 s pause"
    # causality: failsafe only once the plant had been without a COMMAND for 0.25 s
    assert min(at for at, _ in failsafe) >= last_before_pause + 0.25
    last_failsafe = states.index(failsafe[-1][1])
    assert len(states) - last_failsafe > 100 and not any(s.flags for s in states[last_failsafe + 1:])
    # hover: the vehicle entered failsafe at over 1 m/s and climbing (the last command, held for 0.25 s);
    # it holds its altitude and brakes both speeds towards rest
    entry, end = failsafe[0][1], failsafe[-1][1]
    assert math.hypot(*entry.vel[:2]) > 1.0 and entry.vel[2] > 0.3
    assert max(abs(s.pos[2] - entry.pos[2]) for _, s in failsafe) <= 0.2
    assert math.hypot(*end.vel[:2]) < 0.7 * math.hypot(*entry.vel[:2])
    assert abs(end.vel[2]) < 0.7 * entry.vel[2]
    report = plant.report()
    assert report.failsafe_entries >= 1
    lateness = LATENESS.search(report.lateness)
    assert lateness is not None and int(lateness["steps"]) >= seqs[-1]


# ---- processes ----


def test_killed_plant_makes_step_raise_plant_lost(quadrotor_fmu):
    session = new_session_id()
    with served(quadrotor_fmu) as plant, connected(plant.address) as client:
        client.hello(hello(session))
        fly(client, 0, 5)
        plant.proc.kill()
        assert plant.wait() == -signal.SIGKILL
        with pytest.raises(PlantLost) as lost:
            client.step(command(session, 5))
    # event order, not speed: it gave up only after LOST_S, having resent with a timeout that backs off to its
    # ceiling (the exact schedule on an injected clock: tests/test_transport.py)
    assert lost.value.waited_s >= LOST_S
    assert client.transport.counters.resent >= 1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_exits_zero_with_a_bye_and_the_counters(quadrotor_fmu, sig):
    session, key = new_session_id(), new_key()
    with served(quadrotor_fmu, key=key) as plant, connected(plant.address, key, **EXACT) as client:
        client.hello(hello(session))
        fly(client, 0, 10)
        assert plant.stop(sig) == 0
        farewell = next_message(client.transport)
    assert farewell == Bye(session, "plant shutting down")
    report = plant.report()
    assert report.reason == "signal"
    assert (report.sessions, report.received, report.sent, sum(report.dropped.values())) == (1, 11, 12, 0)
    assert plant.stderr == ""


def renamed_fmu(source: Path, target: Path, old: str, new: str) -> Path:
    """A copy of `source` whose modelDescription.xml calls variable `old` by the name `new`."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(f'name="{old}"'.encode(), f'name="{new}"'.encode())
            dst.writestr(item, data)
    return target


def test_missing_fmu_variable_exits_2_naming_it(double_integrator_fmu, tmp_path):
    fmu = renamed_fmu(double_integrator_fmu, tmp_path / "no_vz.fmu", "vz", "velocity_z")
    result = subprocess.run([sys.executable, "-m", "plant_fmu", "--fmu", str(fmu), "--port", "0"],
                            capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "no_vz.fmu" in lines[0] and lines[0].endswith("lacks required variable(s): vz")
    # the same FMU serves once --map binds the contract name to its own
    with served(fmu, "lockstep", "--map", "vz=velocity_z") as plant, connected(plant.address) as client:
        ack = client.hello(hello(new_session_id()))
        assert plant.stop() == 0
    assert "vz" in ack.variables


def test_port_in_use_exits_2_with_one_line(quadrotor_fmu):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "plant_fmu", "--fmu", str(quadrotor_fmu), "--port", str(port)],
                                capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 2
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"udp://127.0.0.1:{port}" in lines[0] and "in use" in lines[0]


def test_non_loopback_bind_prints_a_warning(quadrotor_fmu):
    with served(quadrotor_fmu, "lockstep", "--bind", "0.0.0.0", key=new_key()) as plant:
        assert plant.address[0] == "0.0.0.0"
        assert plant.stop() == 0
    lines = plant.stderr.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("plant_fmu: WARNING: ") and "non-loopback address 0.0.0.0" in lines[0]


def test_loopback_bind_with_a_key_prints_no_warning(quadrotor_fmu):
    with served(quadrotor_fmu, key=new_key()) as plant:
        assert plant.address[0] == "127.0.0.1"
        assert plant.stop() == 0
    assert plant.stderr == ""


def test_a_plant_without_a_key_says_so_at_start_up(quadrotor_fmu):
    with served(quadrotor_fmu) as plant:
        assert plant.stop() == 0
    assert plant.stderr.splitlines() == [
        "plant_fmu: WARNING: unauthenticated link (no --key): any local process can open, take over or steer a session"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="tgkill is Linux's")
def test_a_sigterm_that_lands_on_another_thread_still_stops_the_plant(quadrotor_fmu):
    # kill(2) hands a process's signal to any thread that does not block it. numpy's BLAS starts a worker
    # thread at import (two, forced here); a SIGTERM it takes must still end the main thread's poll, or the
    # plant serves on until its idle timeout (CI saw it: "plant did not exit on SIGTERM").
    tgkill = ctypes.CDLL(None, use_errno=True).tgkill
    with served(quadrotor_fmu, "lockstep", "--idle-timeout", "600", env={"OPENBLAS_NUM_THREADS": "2"}) as plant:
        pid = plant.proc.pid
        others = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
        assert others, "the plant has no thread besides the main one"
        assert tgkill(pid, others[0], int(signal.SIGTERM)) == 0, os.strerror(ctypes.get_errno())
        assert plant.wait() == 0
    assert plant.report().reason == "signal"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/PID/task is Linux's")
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no worker thread on one core anyway")
def test_a_plant_starts_no_blas_worker_threads_unless_its_environment_asks(quadrotor_fmu, monkeypatch):
    # the plant does no linear algebra: OpenBLAS's pool (one thread per core) is start-up time for nothing
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    with served(quadrotor_fmu, "lockstep") as plant:
        assert os.listdir(f"/proc/{plant.proc.pid}/task") == [str(plant.proc.pid)]
        assert plant.stop() == 0


def test_idle_timeout_ends_the_session_and_exits_zero(quadrotor_fmu):
    session = new_session_id()
    # idle 2 s: long beside any stall of a loaded machine between two steps, which must not end the session
    with served(quadrotor_fmu, "lockstep", "--idle-timeout", "2") as plant, connected(plant.address) as client:
        client.hello(hello(session))
        fly(client, 0, 3)
        assert plant.wait() == 0
        farewell = next_message(client.transport)
    assert farewell == Bye(session, "plant shutting down")
    report = plant.report()
    assert (report.reason, report.sessions, report.received) == ("idle timeout", 1, 4)
