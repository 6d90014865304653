"""The link attacks of issue 14, scripted against live processes on loopback.

Each attack is run against a plant process (`python -m plant_fmu`, started by runtime.PlantProcess) and, where
the attack is on a run, the controller of runtime.run_route. With a key, every forged, replayed or unsigned
datagram is dropped and counted (in the plant's exit line, or the controller's metrics.json), and a lockstep
run ends bit-identical to an undisturbed one. Without a key (a foreign peer's mode), the sequence window still
stops the single forged datagrams that used to end a run.

Forged source addresses: a datagram sent through the relay of bench/loss_proxy.py arrives from the address
the receiver expects of its peer, byte for byte what a spoofer with raw sockets would send; one test also
spoofs with a raw socket where it may (root), and skips otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import msgpack
import numpy as np
import pytest

from bench.loss_proxy import TO_CONTROLLER, TO_PLANT, LossProxy
from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.scenario import Scenario, load
from protocol import (
    LEASE_S,
    Bye,
    Command,
    DropReason,
    Hello,
    HelloAck,
    LinkAuth,
    PlantClient,
    State,
    StateFlags,
    UdpEndpoint,
    encode,
    new_key,
    new_session_id,
)
from protocol.auth import HEADER_SIZE, MARK, TAG_SIZE

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 30.0  # s, generous bound on any wait for an event that must happen
DT = 0.005  # s
STEPS = 400  # lockstep steps of the direct-client attacks
DROPPED = re.compile(r"dropped=\d+ \((?P<reasons>[^)]*)\)")


def short_route(mode: str = "lockstep") -> Scenario:
    """Four cells of Appendix A's straight route at 1.4 m/s: about 4 s of simulated flight."""
    s = load(REPO / "scenarios" / "routes" / "01_straight.toml")
    return dataclasses.replace(
        s, name=f"attack-{mode}", route=s.route[:4],
        vehicle=dataclasses.replace(s.vehicle, v_max=1.4, v_slow=min(s.vehicle.v_slow, 1.4)),
        run=dataclasses.replace(s.run, duration=8.0, mode=mode, hold=0.5))


@contextmanager
def plant_process(fmu: Path, mode: str, key: bytes | None) -> Iterator[runtime.PlantProcess]:
    process = runtime.PlantProcess(fmu, mode, key=key)
    process.start()
    try:
        yield process
    finally:
        process.stop()


def plant_drops(process: runtime.PlantProcess) -> Counter[DropReason]:
    """Drops by reason from the exit line of a stopped plant."""
    match = DROPPED.search(process.output)
    found: Counter[DropReason] = Counter()
    for item in filter(None, (match["reasons"] if match else "").split(", ")):
        name, n = item.split("=")
        found[DropReason(name)] = int(n)
    return found


def readable(data: bytes) -> dict:
    """What an attacker reads in a datagram: a signature authenticates, it does not hide the body."""
    if data[0] == MARK:
        data = data[HEADER_SIZE:-TAG_SIZE]
    return msgpack.unpackb(data)


def controller_drops(result) -> Counter[DropReason]:
    return Counter({DropReason(name): n for name, n in result.metrics["link"]["dropped"].items()})


def trace_bytes(result) -> bytes:
    return (result.folder / "trace.parquet").read_bytes()


@pytest.fixture(scope="module")
def clean_lockstep(quadrotor_fmu, tmp_path_factory) -> bytes:
    """The trace of the undisturbed keyed lockstep run every attacked one must equal."""
    result = runtime.run_route(short_route(), tmp_path_factory.mktemp("clean"), fmu=quadrotor_fmu, figures=False)
    assert result.status is ExitStatus.GOAL, result.fault
    assert result.metrics["link"]["authenticated"] is True
    return trace_bytes(result)


def run_through(proxy_tamper, fmu: Path, out: Path, key: bytes | None, mode: str = "lockstep"):
    """Fly the short route against a plant behind a relay that forges with `proxy_tamper`."""
    with plant_process(fmu, mode, key) as process, LossProxy(process.address, tamper=proxy_tamper) as proxy:
        result = runtime.run_route(short_route(mode), out, plant=proxy.address, key=key, figures=False)
    return result, plant_drops(process), proxy


class Once:
    """A tamper that forges once, after the n-th datagram in `direction` of the wanted type."""

    def __init__(self, direction: str, type_code: str, after: int, forge) -> None:
        self.direction, self.type_code, self.after, self.forge = direction, type_code, after, forge
        self.done = False

    def __call__(self, direction: str, n: int, data: bytes) -> list[tuple[str, bytes]]:
        if self.done or direction != self.direction or n < self.after or readable(data)["type"] != self.type_code:
            return []
        self.done = True
        return self.forge(data)


def far_command(data: bytes) -> list[tuple[str, bytes]]:
    """The issue's attack: the next COMMAND's fields, seq + 10**6, a full-scale acceleration."""
    body = readable(data)
    body.update(seq=body["seq"] + 10**6, a=[50.0, 50.0, 50.0])
    return [(TO_PLANT, msgpack.packb(body))]


def replayed(data: bytes) -> list[tuple[str, bytes]]:
    """The very datagram the controller sent, once more (a recorded, validly signed copy)."""
    return [(TO_PLANT, data)]


def next_command(data: bytes) -> list[tuple[str, bytes]]:
    """A COMMAND for the next step, ahead of the controller's own: in the window, so only a key stops it."""
    body = readable(data)
    body.update(seq=body["seq"] + 1, a=[50.0, 0.0, 0.0])
    return [(TO_PLANT, msgpack.packb(body))]


@pytest.mark.parametrize(
    ("forge", "key", "reason"),
    [(far_command, False, DropReason.SEQ_JUMP), (far_command, True, DropReason.UNSIGNED),
     (next_command, True, DropReason.UNSIGNED), (replayed, True, DropReason.REPLAY)],
    ids=["seq+1e6-without-key", "seq+1e6-with-key", "next-seq-with-key", "replay-with-key"],
)
def test_a_forged_command_is_dropped_and_the_lockstep_run_is_bit_identical(
        quadrotor_fmu, tmp_path, clean_lockstep, forge, key, reason):
    tamper = Once(TO_PLANT, "COMMAND", 200, forge)
    result, drops, _ = run_through(tamper, quadrotor_fmu, tmp_path, new_key() if key else None)
    assert tamper.done
    assert result.status is ExitStatus.GOAL, result.fault
    assert drops[reason] == 1
    assert trace_bytes(result) == clean_lockstep


def assert_flew_its_route(result) -> None:
    """A realtime run that ended without a fault, never left its cells and never collided. (Whether it reached
    the goal in time depends on the machine's load: realtime runs on the wall clock.)"""
    assert result.fault is None and result.status in (ExitStatus.GOAL, ExitStatus.TIMEOUT), result.fault
    assert not result.metrics["collided"] and not result.metrics["left_assigned_cells"]
    assert result.metrics["ticks"] > 200


@pytest.mark.parametrize(("key", "reason"), [(False, DropReason.SEQ_JUMP), (True, DropReason.UNSIGNED)])
def test_a_forged_state_with_seq_2_62_does_not_blind_a_realtime_controller(quadrotor_fmu, tmp_path, key, reason):
    def state_far_ahead(data: bytes) -> list[tuple[str, bytes]]:
        body = readable(data)
        body.update(seq=2**62, pos=[0.0, 0.0, -50.0])
        return [(TO_CONTROLLER, msgpack.packb(body))]

    tamper = Once(TO_CONTROLLER, "STATE", 100, state_far_ahead)
    result, _, _ = run_through(tamper, quadrotor_fmu, tmp_path, new_key() if key else None, mode="realtime")
    assert tamper.done
    assert_flew_its_route(result)  # it kept taking the real STATEs: blinded, it would give the plant up
    assert controller_drops(result)[reason] == 1


def test_193_forged_commands_do_not_steer_a_realtime_vehicle_with_a_key(quadrotor_fmu, tmp_path):
    def dive(data: bytes) -> list[tuple[str, bytes]]:
        body = readable(data)
        forged = []
        for i in range(1, 194):  # seqs just ahead of the controller's: each would be taken without a key
            body.update(seq=body["seq"] + 1, a=[0.0, 0.0, -20.0])
            forged.append((TO_PLANT, msgpack.packb(body)))
            del i
        return forged

    tamper = Once(TO_PLANT, "COMMAND", 100, dive)
    result, drops, proxy = run_through(tamper, quadrotor_fmu, tmp_path, new_key(), mode="realtime")
    assert tamper.done and proxy.injected[TO_PLANT] == 193
    assert_flew_its_route(result)  # a second of -20 m/s^2 would have put it into the ground
    assert drops[DropReason.UNSIGNED] == 193


class HelloFlood:
    """A local user who sends the plant a HELLO of its own every 0.5 s, from its own socket."""

    PERIOD_S = 0.5

    def __init__(self, plant: tuple[str, int]) -> None:
        self.plant = plant
        self.endpoint = UdpEndpoint()
        self.sent = 0
        self.answers: list = []
        self.first_answer = threading.Event()
        self._stop = threading.Event()
        self._session = new_session_id()
        self._thread = threading.Thread(target=self._flood, daemon=True)

    def _flood(self) -> None:
        hello = Hello(self._session, "lockstep", DT, (3.5, 1.5, 2.5), (0.0, 0.0, 0.0), 0.0)
        while not self._stop.is_set():
            self.endpoint.send(hello, self.plant)
            self.sent += 1
            got = self.endpoint.recv(self.PERIOD_S)  # the attack's own pace, not a synchronisation
            if got is not None:
                self.answers.append(got[0])
                self.first_answer.set()

    def __enter__(self) -> HelloFlood:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(WAIT_S)
        self.endpoint.close()


def barrier(process: runtime.PlantProcess) -> None:
    """Return once the plant has taken every datagram sent to it before: it answers a HELLO (ACK or BUSY)
    only after those, since one socket queues datagrams in the order they arrive."""
    with UdpEndpoint(auth=None if process.key is None else LinkAuth(process.key)) as probe:
        probe.expect_peer = process.address
        probe.expect_session = session = new_session_id()
        probe.send(hello_for(session, process.mode), process.address)
        answer = probe.recv(WAIT_S)
        assert answer is not None, "the plant did not answer the probe"
        if isinstance(answer[0], HelloAck):
            probe.send(Bye(session, "probe"), process.address)


def test_a_hello_flood_without_the_key_cannot_keep_a_run_from_the_plant(quadrotor_fmu, tmp_path, clean_lockstep):
    key = new_key()
    with plant_process(quadrotor_fmu, "lockstep", key) as process:
        with HelloFlood(process.address) as flood:
            while flood.sent < 2:  # the flood is on before the run asks for the plant
                flood.first_answer.wait(0.05)
            result = runtime.run_route(short_route(), tmp_path, plant=process.address, key=key, figures=False)
        barrier(process)
    assert result.status is ExitStatus.GOAL, result.fault
    assert trace_bytes(result) == clean_lockstep
    assert flood.answers == []  # the plant never answered an unsigned datagram
    assert plant_drops(process)[DropReason.UNSIGNED] == flood.sent


def test_without_a_key_a_flooded_plant_tells_the_controller_it_is_busy(quadrotor_fmu, tmp_path):
    with plant_process(quadrotor_fmu, "lockstep", None) as process, HelloFlood(process.address) as flood:
        assert flood.first_answer.wait(WAIT_S)  # the flooder holds the session
        result = runtime.run_route(short_route(), tmp_path, plant=process.address, figures=False)
    assert isinstance(flood.answers[0], HelloAck)
    assert result.status is ExitStatus.PLANT_ERROR
    assert "is busy" in result.fault and "last heard" in result.fault  # not "no plant answered"


def seeded_commands(session: int, n: int, seed: int = 14) -> list[Command]:
    rng = np.random.default_rng(seed)
    accel = rng.uniform(-1.0, 1.0, size=(n, 3))
    return [Command(session, k, k * DT, tuple(float(x) for x in accel[k]), 0.0) for k in range(n)]


def hello_for(session: int, mode: str = "lockstep", pos0=(3.5, 1.5, 2.5)) -> Hello:
    return Hello(session, mode, DT, pos0, (0.0, 0.0, 0.0), 0.0)


def positions(states: list[State]) -> bytes:
    return np.array([(s.seq, s.t, *s.pos, *s.vel, *s.att) for s in states]).tobytes()


def fly_direct(address, key: bytes, session: int, commands: list[Command]) -> list[State]:
    with UdpEndpoint(auth=LinkAuth(key)) as endpoint:
        client = PlantClient(endpoint, address)
        client.hello(hello_for(session))
        return [client.step(cmd) for cmd in commands]


def wait_for_silence(since: float, seconds: float) -> None:
    """Let `seconds` of silence pass after `since` (monotonic s): the take-over attack's precondition."""
    remaining = since + seconds - time.monotonic()
    if remaining > 0:
        threading.Event().wait(remaining)


@pytest.mark.parametrize("key", [True, False], ids=["with-key", "without-key"])
def test_taking_over_a_silent_session_needs_the_key(quadrotor_fmu, key):
    link_key = new_key() if key else None
    session = new_session_id()
    commands = seeded_commands(session, STEPS)
    with plant_process(quadrotor_fmu, "lockstep", new_key()) as reference:
        undisturbed = fly_direct(reference.address, reference.key, session, commands)
    with plant_process(quadrotor_fmu, "lockstep", link_key) as process, \
            UdpEndpoint(auth=None if link_key is None else LinkAuth(link_key)) as victim, UdpEndpoint() as attacker:
        client = PlantClient(victim, process.address)
        client.hello(hello_for(session))
        before = [client.step(cmd) for cmd in commands[: STEPS // 2]]
        wait_for_silence(time.monotonic(), 1.5 * LEASE_S)
        attacker.send(hello_for(new_session_id(), pos0=(9.0, 9.0, 5.0)), process.address)
        answer = attacker.recv(1.0 if key else WAIT_S)
        if key:
            after = [client.step(cmd) for cmd in commands[STEPS // 2:]]
    if key:
        assert answer is None
        assert positions(before + after) == positions(undisturbed)
        assert plant_drops(process)[DropReason.UNSIGNED] == 1
    else:  # the hand-over a restarted controller needs, and anyone can use without a key
        assert answer is not None and isinstance(answer[0], HelloAck)


@pytest.mark.parametrize("key", [True, False], ids=["with-key", "without-key"])
def test_binding_a_crashed_controllers_port_gives_no_control_with_a_key(quadrotor_fmu, key):
    link_key = new_key() if key else None
    auth = (lambda: LinkAuth(link_key)) if key else (lambda: None)
    session = new_session_id()
    with plant_process(quadrotor_fmu, "realtime", link_key) as process:
        victim = UdpEndpoint(auth=auth())
        port = victim.address[1]
        client = PlantClient(victim, process.address)
        client.hello(hello_for(session, "realtime"))
        for k in range(20):
            victim.send(Command(session, k, k * DT, (0.0, 0.0, 0.0), 0.0), process.address)
        victim.close()  # the controller crashes; the plant keeps streaming STATEs to its port
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", port))
            attacker.settimeout(WAIT_S)
            stolen = readable(attacker.recv(2048))  # the session id, in clear
            assert stolen["session"] == session and stolen["type"] == "STATE"
            forged = [msgpack.packb({"v": 1, "type": "COMMAND", "session": session, "seq": stolen["seq"] + 1 + i,
                                     "t": 5.0, "a": [0.0, 0.0, 5.0], "yaw": 0.0}) for i in range(50)]
            for data in forged:
                attacker.sendto(data, process.address)
            # the STATEs that follow: a failsafe hover with a key; obeying the attacker without one
            flags = []
            while len(flags) < 120:
                body = readable(attacker.recv(2048))
                if body["type"] == "STATE":
                    flags.append(body["flags"])
        barrier(process)
        process.stop()
    drops = plant_drops(process)
    if key:
        assert drops[DropReason.UNSIGNED] == 50
        assert flags[-1] & StateFlags.FAILSAFE
    else:
        assert drops[DropReason.UNSIGNED] == drops[DropReason.SEQ_JUMP] == 0  # all 50 were taken


def spoofed_udp(src: tuple[str, int], dst: tuple[str, int], payload: bytes) -> bytes:
    """An IPv4 packet carrying one UDP datagram from `src` (any address: that is the forgery) to `dst`."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload  # checksum 0: none (RFC 768)
    header = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                         socket.inet_aton(src[0]), socket.inet_aton(dst[0]))  # the kernel fills the checksum
    return header + udp


def raw_socket() -> socket.socket:
    try:
        return socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
    except PermissionError:
        pytest.skip("a raw socket needs root or CAP_NET_RAW; the relay tests above forge sources without it")


@pytest.mark.parametrize("key", [True, False], ids=["with-key", "without-key"])
def test_a_raw_socket_spoofing_the_controllers_address_is_dropped(quadrotor_fmu, key):
    link_key = new_key() if key else None
    session = new_session_id()
    commands = seeded_commands(session, STEPS)
    with plant_process(quadrotor_fmu, "lockstep", new_key()) as reference:
        undisturbed = fly_direct(reference.address, reference.key, session, commands)
    with raw_socket() as raw, plant_process(quadrotor_fmu, "lockstep", link_key) as process, \
            UdpEndpoint(auth=None if link_key is None else LinkAuth(link_key)) as victim:
        client = PlantClient(victim, process.address)
        client.hello(hello_for(session))
        states = [client.step(cmd) for cmd in commands[:100]]
        forged = encode(Command(session, 100 + 10**6, 0.5, (50.0, 50.0, 50.0), 0.0))
        raw.sendto(spoofed_udp(victim.address, process.address, forged), (process.address[0], 0))
        states += [client.step(cmd) for cmd in commands[100:]]
    assert positions(states) == positions(undisturbed)
    assert plant_drops(process)[DropReason.UNSIGNED if key else DropReason.SEQ_JUMP] == 1


# ---- orphans ----


def children_of(pid: int) -> list[int]:
    """Processes whose parent is `pid` (Linux /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry))
    return found


def exited(pidfd: int, timeout: float) -> bool:
    """Whether the process behind `pidfd` exits within `timeout` s (a pidfd becomes readable on exit)."""
    return bool(select.select([pidfd], [], [], timeout)[0])


needs_pidfd = pytest.mark.skipif(not (sys.platform.startswith("linux") and hasattr(os, "pidfd_open")),
                                 reason="waits on a grandchild through a pidfd and reads /proc (Linux)")


@needs_pidfd
def test_a_plant_started_by_the_controller_ends_when_the_controller_is_killed(tmp_path):
    scenario = tmp_path / "long.toml"
    text = (REPO / "scenarios" / "routes" / "01_straight.toml").read_text()
    scenario.write_text(text.replace('mode = "lockstep"', 'mode = "realtime"') + "\n")
    controller = subprocess.Popen([sys.executable, "-m", "planner_controller", "run", str(scenario), "--mode",
                                   "realtime", "--out", str(tmp_path / "runs")],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    pidfd = None
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:  # the run is flying once its trace grows (polling a condition)
            traces = list((tmp_path / "runs").glob("*/trace.journal.arrows"))
            if traces and traces[0].stat().st_size > 4096:
                break
            assert controller.poll() is None, controller.communicate()
            threading.Event().wait(0.01)
        plants = children_of(controller.pid)
        assert len(plants) == 1 and b"plant_fmu" in Path(f"/proc/{plants[0]}/cmdline").read_bytes()
        pidfd = os.pidfd_open(plants[0])
        assert not exited(pidfd, 0.0)  # alive while its controller is
        controller.send_signal(signal.SIGKILL)
        controller.wait(WAIT_S)
        assert exited(pidfd, WAIT_S)  # and gone after: the event order, with a generous bound
    finally:
        if controller.poll() is None:
            controller.kill()
            controller.wait()
        if pidfd is not None:
            os.close(pidfd)


PARENT_SCRIPT = """
import sys, threading
from pathlib import Path
from planner_controller.flight.runtime import PlantProcess
started = {}
def start():
    started["plant"] = PlantProcess(Path(sys.argv[1]), "lockstep")
    started["address"] = started["plant"].start()
thread = threading.Thread(target=start)
thread.start()
thread.join()  # the thread that forked the plant is gone: Linux sends the parent-death signal now
host, port = started["address"]
print(started["plant"].proc.pid, host, port, flush=True)
sys.stdin.read()
"""


@needs_pidfd
def test_a_plant_outlives_the_thread_that_started_it_but_not_its_parent_process(quadrotor_fmu):
    parent = subprocess.Popen([sys.executable, "-c", PARENT_SCRIPT, str(quadrotor_fmu)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    pidfd = None
    try:
        ready, _, _ = select.select([parent.stdout], [], [], WAIT_S)
        assert ready, "the parent did not start its plant"
        pid, host, port = parent.stdout.readline().split()
        pidfd = os.pidfd_open(int(pid))
        with UdpEndpoint() as endpoint:  # still serving after the signal its starting thread's end brought
            ack = PlantClient(endpoint, (host, int(port))).hello(hello_for(new_session_id()))
        assert ack.model_name == "quadrotor" and not exited(pidfd, 0.0)
        parent.send_signal(signal.SIGKILL)
        parent.wait(WAIT_S)
        assert exited(pidfd, WAIT_S)
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        if pidfd is not None:
            os.close(pidfd)


def test_metrics_json_has_the_controllers_link_counters(tmp_path, quadrotor_fmu):
    result = runtime.run_route(short_route(), tmp_path, fmu=quadrotor_fmu, figures=False)
    link = json.loads((result.folder / "metrics.json").read_text())["link"]
    assert link["authenticated"] is True
    ticks = result.metrics["ticks"]
    # a STATE per tick and the HELLO_ACK, and the plant's answers to resends (dropped once one was in)
    late = link["dropped"].get("stale", 0) + link["dropped"].get("unexpected", 0)
    assert link["received"] == ticks + 1 + late
    assert link["sent"] == 1 + ticks + link["resent"] + 1  # the HELLO, a COMMAND per tick, resends, the BYE
    assert link["dropped_total"] == sum(link["dropped"].values())
    assert link["rto_ms"] >= 0.5 and link["srtt_ms"] > 0.0


def test_a_controller_restarted_after_a_crash_gets_its_plant_back(quadrotor_fmu):
    key = new_key()
    with plant_process(quadrotor_fmu, "lockstep", key) as process:
        crashed = new_session_id()
        with UdpEndpoint(auth=LinkAuth(key)) as endpoint:  # flies, then dies without BYE
            client = PlantClient(endpoint, process.address)
            client.hello(hello_for(crashed))
            for cmd in seeded_commands(crashed, 10):
                client.step(cmd)
        session = new_session_id()
        with UdpEndpoint(auth=LinkAuth(key)) as endpoint:  # at once: BUSY until the old session's lease ends
            ack = PlantClient(endpoint, process.address).hello(hello_for(session))
            busy_answers = endpoint.counters.received - 1
    assert ack.session == session
    assert busy_answers >= 1  # it was told BUSY first, and kept asking within its HELLO timeout
    assert "replaced" in process.output  # the plant says it replaced the silent session
