"""Wiring of a run: the plant process, the session, the control loop, and the run folder.

The pure parts (fields, interface, follower, metrics) know nothing of this module; here they meet the
socket, the clock and the files. A run always leaves its folder behind: whatever stops it (the goal, the
time limit, a collision, a lost plant, Ctrl-C), the trace and events written so far are flushed and
metrics.json says how it ended.
"""

from __future__ import annotations

import gc
import os
import re
import select
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from planner_controller.control.controller import FixedRoute, RouteFollower, Tick, route_of
from planner_controller.control.vehicle import ClockedPlanner, Planner, RouteSource, Vehicle, planner_ticks
from planner_controller.exits import ExitStatus
from planner_controller.flight import metrics, plant_spawn
from planner_controller.flight.planner_thread import PlannerThread
from planner_controller.flight.realtime_timing import LatenessLog, expected_ticks, wait_until
from planner_controller.flight.runlog import SESSION_FILE, RunLog, dump_json, new_run_dir, read_trace
from planner_controller.grid import Cell, cell_center, cell_of, fine_index
from planner_controller.plan import PlanUpdate
from planner_controller.scenario import Scenario
from planner_controller.stats import percentile_ms
from plant_fmu.contract import frame_offset
from protocol.auth import LinkAuth, new_key
from protocol.client import HELLO_TIMEOUT_S, LOST_S, PlantClient
from protocol.errors import DropReason, PlantBusy, PlantClosed, PlantLost, ProtocolError
from protocol.messages import Command, Hello, HelloAck, Mode, State, StateFlags, new_session_id, seq_window
from protocol.transport import Address, UdpEndpoint

if TYPE_CHECKING:
    from planner_controller.flight.figure_style import FigureStyle
    from planner_controller.flight.inproc import InprocClient
    from planner_controller.planning.mission import CompiledMission

PLANT_START_TIMEOUT_S = 20.0  # s for the plant process to load its FMU and bind
PLANT_STOP_TIMEOUT_S = 5.0  # s for the plant process to exit after SIGTERM
READY = re.compile(r"^plant_fmu: serving .* on udp://([0-9.]+):(\d+)$")
LINKS = ("udp", "inproc")  # how the controller reaches the plant: a plant process, or the FMU in this process


class RunError(RuntimeError):
    """A run could not start or went wrong in a way the user can act on (one-line message)."""


class BadInput(RunError):
    """The run's input was refused: no FMU file, an FMU the plant cannot load, parameters it rejects, or a
    plant address that does not resolve."""


@dataclass
class PlantProcess:
    """A `python -m plant_fmu` child process on a free port.

    Its stdout and stderr are drained by two threads for as long as it runs (a plant serving a long sweep
    prints a line per session, and a full pipe would stop it); the last lines of each are kept. Its stdin is a
    pipe that this process holds open: its arguments and the link `key` go down it (plant_spawn.hand_over; the
    key never on the command line, which any local user can read in /proc), and its end of file when this
    process dies, however it dies, stops the plant (`--exit-with-parent`; on Linux the kernel's parent-death
    signal as well).
    """

    fmu: Path
    mode: str
    variables: Mapping[str, str] = field(default_factory=dict)
    idle_timeout: float = 10.0  # s; the child exits by itself once idle this long
    key: bytes | None = field(default=None, repr=False)  # link key (protocol.auth); None: unauthenticated
    single_session: bool = False  # the plant exits when its first session ends (--single-session)
    proc: subprocess.Popen | None = None
    address: Address | None = None
    _out: deque = field(default_factory=lambda: deque(maxlen=20), repr=False)
    _err: deque = field(default_factory=lambda: deque(maxlen=20), repr=False)
    _drains: list = field(default_factory=list, repr=False)
    _lifeline: int | None = field(default=None, repr=False)  # our end of the plant's stdin pipe

    def start(self) -> Address:
        """Start the plant (the command line's spare interpreter if it has one: plant_spawn.py), hand it its
        arguments and key over its stdin, and wait for its ready line; returns the address it serves."""
        command = ["--fmu", str(self.fmu), "--port", "0", "--mode", self.mode,
                   "--idle-timeout", str(self.idle_timeout), "--exit-with-parent"]
        if self.key is not None:
            command.append("--key-stdin")
        if self.single_session:
            command.append("--single-session")
        for contract, name in self.variables.items():
            command += ["--map", f"{contract}={name}"]
        self.proc, self._lifeline = plant_spawn.take_spare() or plant_spawn.spawn()
        with suppress(BrokenPipeError):  # a plant that exited at once: its ready line says why, below
            plant_spawn.hand_over(self._lifeline, command, self.key)
        ready, _, _ = select.select([self.proc.stdout], [], [], PLANT_START_TIMEOUT_S)
        line = self.proc.stdout.readline().strip() if ready else ""
        for stream, tail in ((self.proc.stdout, self._out), (self.proc.stderr, self._err)):
            drain = threading.Thread(target=tail.extend, args=(stream,), daemon=True)
            drain.start()
            self._drains.append(drain)
        match = READY.match(line)
        if match is None:
            code = self.stop()
            err = self.stderr.strip().splitlines()
            message = err[-1] if err else f"plant process did not start: {line or 'no output'}"
            raise (BadInput if code == 2 else RunError)(message)  # the plant exits 2 for a bad FMU or port
        self.address = (match.group(1), int(match.group(2)))
        return self.address

    @property
    def output(self) -> str:
        """The last lines the plant printed after its ready line (its counters, once it has stopped)."""
        return "".join(self._out)

    @property
    def stderr(self) -> str:
        return "".join(self._err)

    def stop(self) -> int | None:
        """SIGTERM, then SIGKILL if it does not exit in time; returns the exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(PLANT_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._lifeline is not None:
            os.close(self._lifeline)
            self._lifeline = None
        for drain in self._drains:
            drain.join(PLANT_STOP_TIMEOUT_S)
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()
        return proc.returncode


@contextmanager
def plant_session(scenario: Scenario, mode: str, fmu: Path | None = None, plant: Address | None = None,
                  key: bytes | None = None, link: str = "udp",
                  inproc: InprocClient | None = None) -> Iterator[tuple[PlantClient | InprocClient, HelloAck, Hello]]:
    """A plant (started here unless `plant` is given), a client and an open session; closed on exit.

    key: the link key. A plant started here always gets one (a fresh one unless `key` is given), handed over
    its stdin. A running plant without `key` is an unauthenticated link: a warning on stderr says so.
    link: "udp", the plant process over the wire protocol, or "inproc", the FMU stepped in this process
    (planner_controller/flight/inproc.py; lockstep only, no `plant`, no key: nothing goes over a wire).
    inproc: with link "inproc", an FMU already loaded by the caller, reused (its HELLO resets it, as a plant
    process resets its FMU between sessions) and left open; otherwise one is loaded here and freed on exit.
    """
    if link not in LINKS:
        raise BadInput(f"link: expected one of {', '.join(LINKS)}, found {link!r}")
    if link == "inproc" and plant is not None:
        raise BadInput(f"link inproc steps the FMU in this process: expected no plant address, found {plant}")
    if inproc is not None and link != "inproc":
        raise BadInput(f"a loaded in-process FMU is for link inproc: found link {link!r}")
    process = None
    owned: InprocClient | None = None  # loaded here, freed on exit
    if plant is None and inproc is None:
        fmu_path = fmu or scenario.plant.fmu
        if not fmu_path.is_file():
            raise BadInput(f"{fmu_path}: FMU file not found (run `make fmu` to build this repo's FMUs)")
        if link == "inproc":  # imported here: a UDP run's controller never loads fmpy
            from planner_controller.flight.inproc import InprocClient
            from plant_fmu.plant import PlantError

            try:
                inproc = owned = InprocClient(fmu_path, scenario.plant.variables)
            except PlantError as exc:
                raise BadInput(str(exc)) from None
        else:
            process = PlantProcess(fmu_path, mode, scenario.plant.variables, key=new_key() if key is None else key,
                                   single_session=True)
            plant = process.start()
            key = process.key
    transport: UdpEndpoint | None = None
    session = new_session_id()
    start = cell_center(scenario.vehicle.start, scenario.environment.cell_size)
    hello = Hello(session, mode, scenario.run.dt, tuple(start), (0.0, 0.0, 0.0), scenario.vehicle.yaw,
                  dict(scenario.plant.parameters))
    try:
        try:
            if inproc is not None:
                client = inproc
            else:
                transport = UdpEndpoint(auth=None if key is None else LinkAuth(key))
                client = PlantClient(transport, plant)
            ack = client.hello(hello)
        except PlantClosed as exc:
            raise BadInput(f"plant refused the session: {exc.reason}") from None
        except PlantBusy as exc:
            raise RunError(f"plant at udp://{plant[0]}:{plant[1]} is busy: {exc}") from None
        except PlantLost:
            hint = "one started with another key or none" if key else "one started with --key drops unsigned HELLOs"
            raise RunError(f"no plant answered at udp://{plant[0]}:{plant[1]} within {HELLO_TIMEOUT_S:g} s "
                           f"({hint})") from None
        except ProtocolError as exc:  # e.g. a plant host name that does not resolve
            raise BadInput(f"cannot talk to a plant at {plant[0]}:{plant[1]}: {exc}") from None
        if key is None and inproc is None:
            print(f"planner_controller: WARNING: unauthenticated link to udp://{plant[0]}:{plant[1]} (no --key): "
                  "any local process can steer or end this run", file=sys.stderr, flush=True)
        try:
            yield client, ack, hello
        finally:
            if client.session is not None:
                with suppress(ProtocolError):
                    client.bye("run finished")
    finally:
        if transport is not None:
            transport.close()
        if owned is not None:
            owned.close()
        if process is not None:
            process.stop()


@dataclass
class RunResult:
    folder: Path
    status: ExitStatus
    metrics: dict[str, Any]
    fault: str | None = None  # one-line message when the run ended by a fault


REALTIME_SWITCH_INTERVAL_S = 0.0005  # s, Python's GIL switch interval while the realtime threads run
REALTIME_GUARD_S = 0.0015  # s before a realtime deadline at which the socket wait stops (it rounds up to 1 ms)
REALTIME_SPIN_S = 0.0003  # s before a realtime deadline from which the loop spins on the clock instead of sleeping


def collides(env, pos) -> bool:
    """Whether a position (m) is outside the grid, in an obstacle cell, or in a fine region's obstacle."""
    cell = cell_of(pos, env.cell_size)
    if not env.in_bounds(cell) or env.is_obstacle(cell):
        return True
    region = env.fine_region(cell)
    if region is None:
        return False
    return fine_index(pos, cell, env.cell_size, region.refinement) in region.obstacles


class FlightRun:
    """Flies a scenario against a plant session and records it: one `Vehicle` ticked by a clock driver,
    `lockstep` or `realtime`, with its route source made explicit there: the planner (a fixed route, or the
    mission planner) every `[run] planner_period_s` of simulated time, or that planner in its own thread on
    the wall clock with the same period."""

    def __init__(self, scenario: Scenario, log: RunLog, session: int, planner,
                 offset: tuple[float, float, float] = (0.0, 0.0, 0.0)):
        self.scenario = scenario
        self.offset = np.array(offset)  # m, world minus FMU frame (contract.frame_offset): world = STATE pos + offset
        self._offset = tuple(float(x) for x in offset)  # m, the same as floats, for `world`
        self._clear_cell: Cell | None = None  # the vehicle's last coarse cell: in the grid, free, not fine
        self.log = log
        self.session = session
        self.planner = planner
        self.law = scenario.controller.law(scenario.run.dt)
        self.status = ExitStatus.RUNNING
        self.last_cell = None
        self.timing: LatenessLog | None = None  # realtime: each tick's lateness and what was going on
        self.failsafe_ticks = 0
        self.sim_time = 0.0  # s, time of the last state received
        self.compute: list[float] = []  # s, wall time of each tick's control step (field, interface, Sigma_k)
        self.planner_lateness: list[float] = []  # s, realtime planner wake-ups behind their deadline
        self.assigned: set = set()  # coarse cells of every route flown
        self.loop_wall_clock_s: list[float] = []  # s, Unix time at which the tick loop began and ended
        self.received = False  # whether a STATE has arrived: the collision check waits for the first
        self.error: Exception | None = None  # what the planner raised, when it stopped the run
        self.planner_ticks = planner_ticks(scenario.run.planner_period_s, scenario.run.dt)  # ticks per planner turn
        plan = planner.start(0.0)
        self.follower = RouteFollower(route_of(plan), self.law, scenario.run.dt)
        self.vehicle: Vehicle | None = None  # made by the clock driver, with its route source
        self._fly(plan)
        self._log(planner.events(), 0.0)

    def _vehicle(self, source: RouteSource) -> Vehicle:
        return Vehicle(self.follower, source, self.scenario.run.duration, self._hazard, self._take)

    def check(self, state: State) -> ExitStatus:
        """Why the run must stop on the tick after this STATE, if it must: the vehicle's stop checks
        (Vehicle.check) on its world position, at the run's simulated time."""
        self.received = True
        vehicle = self.vehicle or self._vehicle(ClockedPlanner(self.planner, self.planner_ticks))
        return vehicle.check(self.sim_time, self.world(state.pos))

    def _hazard(self, r: tuple[float, float, float]) -> ExitStatus | None:
        """A collision at world position r (m), once a STATE has arrived."""
        if not self.received:
            return None
        env = self.scenario.environment
        cell = cell_of(r, env.cell_size)
        if cell != self._clear_cell:  # the environment is fixed: a clear coarse cell stays clear
            if collides(env, r):
                return ExitStatus.COLLISION
            if env.fine_region(cell) is None:
                self._clear_cell = cell
        return None

    def _take(self, plan: PlanUpdate, t: float) -> None:
        """The vehicle flies a new route from time t (s): take it, and the planner's events that came with it."""
        self._fly(plan)
        self._events(t)

    def _fly(self, plan: PlanUpdate) -> None:
        """Start flying a new route: its cells become assigned, its speed sets the bound."""
        h, grid = plan.h, self.scenario.environment.cell_size
        for cell in plan.cells:
            self.assigned.add(cell_of((np.array(cell) + 0.5) * h, grid))
        bound = self.law.tracking_bound(plan.v_max)
        self.bound = float("nan") if bound is None else bound
        self.plan_mode = plan.mode  # read by observers (the progress line)

    def _events(self, t: float) -> None:
        self._log(self.vehicle.source.events(), t)

    def _log(self, events: list[dict[str, Any]], t: float) -> None:
        for event in events:
            self.log.event(event.pop("t", t), event.pop("event"), **event)

    def world(self, pos: tuple[float, float, float]) -> tuple[float, float, float]:
        """A STATE's position (m, FMU frame) in the world frame, as floats (no array per tick)."""
        (ox, oy, oz), (x, y, z) = self._offset, pos
        return (ox + x, oy + y, oz + z)

    def control(self, k: int, r: np.ndarray, r_dot: np.ndarray, att) -> Command | None:
        """Tick k of the vehicle (its stop checks, the planner's turn, the control step), its trace row and
        the COMMAND; None once the run must stop (`status` says why)."""
        tick = self._advance(k, r, r_dot)
        if tick is None:
            return None
        self.log.trace(tick, att, self.bound)
        return self._command(k, tick)

    def _advance(self, k: int, r, r_dot) -> Tick | None:
        """Tick k of the vehicle and the planner's events; None once the run must stop (`status` says why)."""
        tick = self.vehicle.step(k, r, r_dot)
        if k % self.planner_ticks == 0:
            self._events(k * self.scenario.run.dt)
        if tick is None:
            self.status, self.error = self.vehicle.status, self.vehicle.error
            return None
        self.compute.append(self.vehicle.compute_s)
        return tick

    def _command(self, k: int, tick: Tick) -> Command:
        """The COMMAND of tick k, and the event of a cell entered."""
        if tick.cell != self.last_cell:
            self.log.event(tick.t, "enter_cell", cell=tick.cell, index=tick.index)
            self.last_cell = tick.cell
        return Command(self.session, k, tick.t, tick.u_a, self.scenario.vehicle.yaw)

    def initial(self) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
        r = np.array(cell_center(self.scenario.vehicle.start, self.scenario.environment.cell_size))
        return r, np.zeros(3), (0.0, 0.0, self.scenario.vehicle.yaw)

    def lockstep(self, client: PlantClient | InprocClient) -> None:
        """Tick, COMMAND, wait for its STATE: the planner runs on every planner_ticks-th tick of simulated time.

        The recording waits for the plant: while the plant steps, the loop logs the last step's COMMAND and STATE
        (the bytes in hand, as they went and came) and writes this tick's trace row, which before the send would
        have made the plant wait for them. Same rows, same bytes, in the same order as recording them before
        the send; whatever ends the loop, what is yet unrecorded is recorded on the way out."""
        self.vehicle = self._vehicle(ClockedPlanner(self.planner, self.planner_ticks))
        dt = self.scenario.run.dt
        r, r_dot, att = self.initial()
        log = self.log
        # The last step's datagram bodies (the STATE's a view, valid until the next receive), or over the
        # in-process link, where no bytes exist, its COMMAND and STATE, which the log encodes at its next flush
        in_process = not isinstance(client, PlantClient)
        keep = log.exchange if in_process else log.datagrams
        exchanged = None
        unrecorded: tuple[Any, Tick, Any, float] | None = None  # (exchanged, tick, att, bound), for `record`

        def record() -> None:
            nonlocal unrecorded
            if unrecorded is not None:
                (pair, tick, tick_att, bound), unrecorded = unrecorded, None
                if pair is not None:
                    keep(*pair)
                log.trace(tick, tick_att, bound)

        ox, oy, oz = self._offset
        k = 0
        try:
            while (tick := self._advance(k, r, r_dot)) is not None:
                unrecorded = (exchanged, tick, att, self.bound)
                state = client.step(self._command(k, tick), record)  # a step calls it once the COMMAND is sent
                exchanged = client.last if in_process else client.exchanged
                self.received = True
                x, y, z = state.pos  # world(): the FMU frame shifted by the offset, in floats
                r, r_dot, att = (ox + x, oy + y, oz + z), state.vel, state.att
                k += 1
                self.sim_time = k * dt
            if exchanged is not None:
                keep(*exchanged)
        finally:
            record()

    def realtime(self, client: PlantClient) -> None:
        """200 Hz on absolute deadlines; the plant streams STATE at its own 200 Hz; the planner runs in its
        own 10 Hz thread on the latest (t, z, r), and a new route is taken at the next tick."""
        thread = PlannerThread(self.planner, self.scenario.run.planner_period_s)
        self.vehicle = self._vehicle(thread)
        # The planner thread holds the GIL for up to the switch interval (5 ms by default) whenever the control
        # loop wakes during a replan: a whole tick. Ask for the GIL to be handed over ten times as often.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        self.timing = LatenessLog(expected_ticks(self.scenario.run.duration, self.scenario.run.dt))
        gc.freeze()  # what exists now (the product automaton, Spot's objects) is never scanned again by a tick
        self.timing.start()
        thread.start()
        try:
            self._realtime(client, thread)
        finally:
            sys.setswitchinterval(switch)
            thread.stop()
            self.timing.stop()
            gc.unfreeze()  # back to the collector: this process may fly again (the API, a batch worker)
            self.planner_lateness = list(thread.lateness)
            self._events(self.sim_time)

    def _realtime(self, client: PlantClient, thread: PlannerThread) -> None:
        transport = client.transport
        dropped = transport.counters.dropped
        dt = self.scenario.run.dt
        window = seq_window(Mode.REALTIME, dt)
        timing = self.timing
        r, r_dot, att = self.initial()
        state: State | None = None
        last_seq = -1  # seq of `state`; the plant's first STATE is seq 0
        heard = time.monotonic()
        t0 = heard
        k = 0
        while True:
            deadline = t0 + k * dt
            # The socket's wait (poll) rounds its timeout up to whole milliseconds: it stops REALTIME_GUARD_S
            # early, a sleep-then-spin wait takes the tick to its deadline, and what arrived meanwhile is taken
            until = deadline - REALTIME_GUARD_S
            while True:  # take every STATE until this tick's deadline; keep the newest within the window
                got = transport.recv_until(until)
                if got is None:
                    if until == deadline:
                        break
                    wait_until(deadline, REALTIME_SPIN_S)
                    until = deadline
                    continue
                msg = got[0]
                if not isinstance(msg, State):
                    dropped[DropReason.UNEXPECTED] += 1
                elif msg.seq <= last_seq:
                    dropped[DropReason.STALE] += 1
                elif msg.seq - last_seq > window:  # one forged seq must not hide every genuine STATE after it
                    dropped[DropReason.SEQ_JUMP] += 1
                else:
                    state, heard, last_seq = msg, time.monotonic(), msg.seq
                    self.received = True
                    self.log.datagram(transport.last_received)
            now = time.monotonic()
            busy = thread.busy
            if now - heard > LOST_S:
                raise PlantLost("realtime STATE stream", now - heard)
            if state is not None:
                r, r_dot, att = self.offset + state.pos, np.array(state.vel), state.att
                if state.flags & StateFlags.FAILSAFE:
                    self.failsafe_ticks += 1
            command = self.control(k, r, r_dot, att)
            if command is None:
                break
            timing.tick(k * dt, now - deadline, busy)  # one lateness per tick flown, as the trace has rows
            transport.send(command, client.plant_addr)
            self.log.datagram(transport.last_sent)
            k += 1
            self.sim_time = k * dt


def make_planner(scenario: Scenario, compiled: CompiledMission | None = None):
    """The planner of a scenario: the mission planner (receding horizon on the product automaton, `compiled`
    by `Scenario.compile_mission` if the run did already), or the scenario's fixed route."""
    vehicle = scenario.vehicle
    if scenario.mission is not None:
        from planner_controller.planning.planner import MissionPlanner

        return MissionPlanner(scenario.environment, scenario.mission, vehicle.start, vehicle.v_max, vehicle.v_slow,
                              compiled=compiled)
    return FixedRoute(scenario.route, scenario.environment.cell_size, vehicle.v_max, scenario.run.hold)


class RunObserver(Protocol):
    """Watches a run from another thread (a progress line, a live viewer). It only reads the FlightRun's
    attributes and the run folder's files, so the 200 Hz loop pays nothing for it."""

    def started(self, run: FlightRun) -> None: ...

    def stopped(self) -> None: ...


def run_route(scenario: Scenario, out: Path, mode: str | None = None, fmu: Path | None = None,
              plant: Address | None = None, figures: bool = True, key: bytes | None = None,
              observer: RunObserver | None = None, style: FigureStyle | None = None,
              link: str = "udp", planner: Planner | None = None,
              inproc: InprocClient | None = None) -> RunResult:
    """Fly the scenario's route; returns how it ended. The run folder is written whatever happens.

    plant: a running plant to use (otherwise one is started and stopped here); figures: write the figures
    (sweeps skip them), in `style` (default: PNG); key: the link key (see plant_session); observer: told
    when the flight starts and stops; link: "udp" or "inproc" (see plant_session); planner: the route source
    to fly (anything with `start` besides vehicle.Planner), by default `make_planner(scenario)`; inproc: an FMU
    loaded already, reused over link "inproc" (see plant_session).
    """
    mode = mode or scenario.run.mode
    compiled = scenario.compile_mission()  # a mission's meaning checked (ScenarioError) before any folder
    folder = new_run_dir(out, scenario.name)
    # Realtime: pyarrow loaded now, not by the first flush in the loop (runlog.RunLog); lockstep loads it in the
    # background meanwhile, while the plant starts and the first ticks fly
    log = RunLog(folder, scenario.text, run_metadata(scenario, mode), eager=mode == Mode.REALTIME.value)
    wall_start = time.monotonic()
    run: FlightRun | None = None
    ack: HelloAck | None = None
    wire: PlantClient | None = None  # the client over the wire protocol, whose counters go into metrics.json
    status, fault = ExitStatus.RUNNING, None
    log.event(0.0, "start", scenario=scenario.name, mode=mode, controller=scenario.controller.kind,
              v_max=scenario.vehicle.v_max, route=list(scenario.route) if scenario.route else None,
              mission=scenario.mission.formula if scenario.mission else None)
    try:
        with plant_session(scenario, mode, fmu, plant, key, link, inproc) as (client, ack, hello):
            wire = client if isinstance(client, PlantClient) else None
            offset = frame_offset(ack.variables, hello.pos0, ack.pos0)
            dump_json(folder / SESSION_FILE, {
                "fmu": (fmu or scenario.plant.fmu).resolve(), "model_name": ack.model_name, "guid": ack.guid,
                "mode": mode, "dt": hello.dt, "pos0": hello.pos0, "vel0": hello.vel0, "yaw0": hello.yaw0,
                "params": dict(hello.params), "variables": dict(scenario.plant.variables),
                "frame_offset_m": offset})
            if offset != (0.0, 0.0, 0.0):
                log.event(0.0, "frame_offset", offset=offset, fmu_pos0=ack.pos0)
            source = make_planner(scenario, compiled) if planner is None else planner
            run = FlightRun(scenario, log, hello.session, source, offset)
            if observer is not None:
                observer.started(run)
            run.loop_wall_clock_s.append(time.time())  # what comes before is the run's start-up (bench/startup.py)
            try:
                if mode == Mode.REALTIME.value:
                    run.realtime(client)
                else:
                    run.lockstep(client)
                status = run.status
                if run.error is not None:
                    fault = f"planner failed: {type(run.error).__name__}: {run.error}"
            except PlantLost as exc:
                status, fault = ExitStatus.PLANT_LOST, str(exc)
            except PlantClosed as exc:
                status, fault = ExitStatus.PLANT_ERROR, str(exc)
            finally:
                run.loop_wall_clock_s.append(time.time())
    except BadInput as exc:
        status, fault = ExitStatus.BAD_INPUT, str(exc)
    except RunError as exc:
        status, fault = ExitStatus.PLANT_ERROR, str(exc)
    except KeyboardInterrupt:
        status, fault = ExitStatus.INTERRUPTED, "interrupted by the user"
    except Exception as exc:  # our bug: still say in the run folder how the run ended, then let it surface
        status, fault = ExitStatus.INTERNAL_ERROR, f"{type(exc).__name__}: {exc}"
        raise
    finally:
        if observer is not None:
            observer.stopped()
        sim_time = run.sim_time if run is not None else 0.0
        if fault is not None:
            log.event(sim_time, "fault", status=status.value, message=fault)
        log.event(sim_time, "stop", status=status.value)
        log.close()
        summary = write_metrics(scenario, folder, status, mode, ack, run, time.monotonic() - wall_start, wire)
    if figures:
        write_plots(scenario, folder, run.assigned if run else set(scenario.route or ()), status, style)
    return RunResult(folder, status, summary, fault)


def run_metadata(scenario: Scenario, mode: str) -> dict[str, Any]:
    """What the trace's schema says of its run (the run folder's scenario.toml has the rest)."""
    return {"scenario": scenario.name, "mode": mode, "dt_s": scenario.run.dt, "controller": scenario.controller.kind,
            "v_max_m_s": scenario.vehicle.v_max, "cell_size_m": scenario.environment.cell_size}


def link_metrics(client: PlantClient) -> dict[str, Any]:
    """The controller's side of the link: datagrams sent, resent and received, drops by reason, the resend
    timer at the end of the run."""
    counters, timer = client.transport.counters, client.timer
    return {
        "authenticated": client.transport.auth is not None,
        "sent": counters.sent,
        "resent": counters.resent,
        "received": counters.received,
        "dropped": {reason.value: n for reason, n in sorted(counters.dropped.items(), key=lambda item: item[0].value)},
        "dropped_total": counters.total_dropped,
        "rto_ms": timer.rto * 1000.0,
        "srtt_ms": None if timer.srtt is None else timer.srtt * 1000.0,
    }


def write_metrics(scenario: Scenario, folder: Path, status: ExitStatus, mode: str, ack: HelloAck | None,
                  run: FlightRun | None, wall_time: float, wire: PlantClient | None = None) -> dict[str, Any]:
    """metrics.json from the trace on disk, so it describes exactly what was recorded; `wire`: the client
    whose counters go under "link"."""
    trace = read_trace(folder)
    z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
    r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    law = scenario.controller.law(scenario.run.dt)
    bound = law.tracking_bound(scenario.vehicle.v_max)
    assigned = run.assigned if run else set(scenario.route or ())
    found = metrics.route_metrics(trace["t"], z, r, np.inf if bound is None else bound, scenario.environment,
                                  assigned)
    if bound is None:
        found["bound_m"], found["bound_violated"] = None, None
    # The state that ends a run by collision arrives after its tick's trace row, so the trace never holds it
    found["collided"] = found["collided"] or status is ExitStatus.COLLISION
    data: dict[str, Any] = {
        "scenario": scenario.name,
        "completed": status.completed,
        "status": status.value,
        "mode": mode,
        "sim_time_s": run.sim_time if run else 0.0,
        "wall_time_s": wall_time,
        "controller": law.name,
        "v_max": scenario.vehicle.v_max,
        "dt_s": scenario.run.dt,
        "fmu": {"model_name": ack.model_name, "guid": ack.guid} if ack else None,
        "frame_offset_m": [float(v) for v in run.offset] if run else None,
        "ticks": len(trace["t"]),
        **found,
        "lateness_p50_ms": percentile_ms(run.timing.samples, 50) if run and run.timing else None,
        "lateness_p99_ms": percentile_ms(run.timing.samples, 99) if run and run.timing else None,
        "lateness": run.timing.summary() if run and run.timing else None,
        "planner_lateness_p99_ms": percentile_ms(run.planner_lateness, 99) if run else None,
        "failsafe_ticks": run.failsafe_ticks if run else 0,
        "waits_for_vehicle": run.follower.waits if run else 0,  # z held its cell for r (controller.py)
        "wait_for_vehicle_s": run.follower.wait_time if run else 0.0,
        "control_compute_p50_ms": percentile_ms(run.compute, 50) if run else None,
        "control_compute_p99_ms": percentile_ms(run.compute, 99) if run else None,
        "link": link_metrics(wire) if wire is not None else None,
        "loop_wall_clock_s": run.loop_wall_clock_s if run else None,  # [first tick began, last ended], Unix s
    }
    if run is not None:
        data.update(run.planner.verification())
    data["interface"] = law.metrics(scenario.vehicle.v_max)  # the law's parameters and input bounds
    dump_json(folder / "metrics.json", data)
    return data


def figure_cells(scenario: Scenario, assigned: set) -> dict[str, Any]:
    """What a run's figures draw besides the paths: the assigned cells, the obstacles near them (a whole valley
    would hide the flight), and marked groups: global requests green, local ones cyan, fine obstacles yellow
    (the colours of the thesis's figures 37 and 43)."""
    env = scenario.environment
    blocked = set(env.obstacle_cells())
    offsets = [(a - 1, b - 1, c - 1) for a, b, c in np.ndindex(3, 3, 3)]
    near = {(i + a, j + b, k + c) for i, j, k in assigned for a, b, c in offsets}
    fine: list[Cell] = []
    fine_h = env.cell_size
    for region in env.fine_regions:
        fine_h = env.cell_size / region.refinement
        fine += region.obstacle_cells()
    h = env.cell_size
    return {
        "route": sorted(assigned),
        "obstacles": sorted(blocked & near),
        "marked": [(sorted(env.global_request_cells()), h, "tab:green", "global request cells"),
                   (sorted(req.cell for req in env.local_requests), h, "tab:cyan", "local request cells"),
                   (fine, fine_h, "gold", "fine obstacles")],
        "names": request_names(env),
    }


def request_names(env) -> list[tuple[str, tuple[float, float, float]]]:
    """Each request's name at the centre (m) of each of its cells, for the figures' labels."""
    h = env.cell_size
    named = [(name, cell) for name, cells in env.global_requests.items() for cell in sorted(cells)]
    named += [(req.name, req.cell) for req in env.local_requests]
    return [(name, tuple(cell_center(cell, h))) for name, cell in named]


def figure_title(name: str, controller: str, v_max: float, status: ExitStatus | None) -> str:
    """A run's figure title; a run that did not complete says how it ended."""
    title = f"{name}: {controller}, v_max = {v_max} m/s"
    return title if status is None or status.completed else f"{title} [{status.value}]"


def write_plots(scenario: Scenario, folder: Path, assigned: set, status: ExitStatus | None = None,
                style: FigureStyle | None = None) -> None:
    """The thesis-style figures of a run folder: 3D trajectory, its XY projection, tracking error, and if the
    style asks, the animation trajectory.gif. A run that did not complete says how it ended in the titles."""
    from planner_controller.flight import plots
    from planner_controller.flight.figure_style import FigureStyle

    style = style or FigureStyle()
    trace = read_trace(folder)
    if len(trace["t"]) < 2:
        return
    z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
    r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    h = scenario.environment.cell_size
    title = figure_title(scenario.name, scenario.controller.kind, scenario.vehicle.v_max, status)
    cells = figure_cells(scenario, assigned)
    plots.trajectory_3d(style.file(folder, "trajectory_3d"), z, r, h, title=title, dpi=style.dpi, **cells)
    plots.trajectory_xy(style.file(folder, "trajectory_xy"), z, r, h, title=title, dpi=style.dpi, **cells)
    bound = trace["bound"][0]
    plots.tracking_error(style.file(folder, "tracking_error"), {"$|r - z|$": (trace["t"], trace["error"])},
                         None if np.isnan(bound) else float(bound), title, dpi=style.dpi)
    if style.gif:
        plots.animation(folder / "trajectory.gif", trace["t"], z, r, h, title=title, **cells)
