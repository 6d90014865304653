"""The 60 s comparison route in lockstep over UDP as a real-time factor, beside its limit measured in the same run.

The run goes through the whole two-process path: this process's controller, UDP (signed datagrams), `python -m
plant_fmu`, the quadrotor FMU. Its real-time factor is simulated time over the wall time of the control loop,
from its first tick to its last (the observer hook of runtime.run_route marks both; HELLO, metrics and the
plant's start-up are outside, and printed by the start-up benchmarks).

The limit (issue 15) is what one tick cannot do without: 5 ms / (round trip of a spinning bare msgpack/UDP
ping-pong + one FMU step through fmpy + the control math isolated), each floor measured in the same rounds:

- round trip: bench.plant_roundtrip's bare ping-pong (no validation, FMU or session), both ends spinning
  DEFAULT_SPIN_S before they sleep, as the link's endpoints do;
- FMU step: bench.fmu_step's set + doStep + get, median;
- control math isolated: RouteFollower.tick replayed in a tight loop on the run's own vehicle states, the
  same follower and law the run built, timed the way the run times it (one perf_counter pair per tick);
  beside it the same step through the math's numpy array forms (Route.advance and field, law.command,
  KinematicModel.step), which is how the tick computed before issue 15: its baseline.

Printed beside them: the share of the limit reached (target >= 0.6); the control math in the loop against
isolated (target <= 1.2x); the in-process lockstep tick (`link="inproc"`, the FMU in this process) against the
UDP tick; the controller's and the plant's busy shares of the loop (CPU time over wall time; the spin of both
ends counts as busy); and the mean tick in parts, from one more run per link with its run log behind a timer
(`Timed`): control math and recording timed in the loop, the FMU step (in process) or the controller's codec
with the link's signatures (over UDP, timed isolated on the run's own numbers), and the rest, loop overhead.
Last, what the limit leaves out: the codec and signatures of both ends, isolated, which a signed lockstep tick
pays in series with the floors, and the share of the limit that leaves at most; and a note when the load average
exceeds the cores (the floors are then the scheduler's).
Medians of ROUNDS interleaved rounds (min .. max).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench.fmu_step import tick_cost_us
from bench.plant_roundtrip import bare_rate, child
from planner_controller.api import Run
from planner_controller.control.controller import RouteFollower, route_of
from planner_controller.control.kinematic import KinematicModel
from planner_controller.control.vector_field import Vec3
from planner_controller.flight import runtime
from planner_controller.grid import cell_of
from planner_controller.scenario import Scenario, load
from plant_fmu import build
from protocol import new_key
from protocol.auth import LinkAuth
from protocol.codec import decode, encode
from protocol.messages import Command, State
from protocol.transport import DEFAULT_SPIN_S

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "routes" / "comparison.toml"
SIM_SECONDS = 60.0
TICK_S = 0.005  # s, the tick budget of the limit
ROUNDS = 5
PING_PONGS = 2000  # bare round trips per round
FMU_TICKS = 4000  # FMU steps per round
CODEC_TICKS = 2000  # messages of each kind per round
ATTEMPTS = 3  # runs tried per measurement
PLANT_IDLE_S = 600.0  # s, the plant's idle timeout: it waits out the other steps of a round on a loaded machine
TARGET_RTF = 30.0  # issue "Hybrid controller"
TARGET_SHARE = 0.6  # of the limit (issue 15)
TARGET_MATH_RATIO = 1.2  # control math in the loop over isolated (issue 15)


def sixty_second_route() -> Scenario:
    """The comparison route, hovering at its goal until 60 s: a route run of exactly 60 simulated seconds."""
    scenario = load(SCENARIO)
    return dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=SIM_SECONDS,
                                                                 hold=SIM_SECONDS + 1.0))


def cpu_seconds(pid: int) -> float:
    """CPU time (s) of every thread of process `pid` so far (Linux /proc schedstat, in ns)."""
    tasks = Path(f"/proc/{pid}/task")
    return sum(int((task / "schedstat").read_text().split()[0]) for task in tasks.iterdir()) / 1e9


class LoopClock:
    """A runtime.RunObserver that marks the control loop's first and last tick: wall time, this thread's CPU
    time and the plant process's. With `time_log`, it also puts the run log behind a timer (`log_s`)."""

    def __init__(self, plant_pid: int | None = None, time_log: bool = False):
        self.plant_pid = plant_pid
        self.time_log = time_log
        self.run: runtime.FlightRun | None = None
        self.log: Timed | None = None
        self.wall = self.cpu = self.plant_cpu = 0.0  # s, over the loop

    def started(self, run: runtime.FlightRun) -> None:
        self.run = run
        if self.time_log:
            self.log = Timed(run.log)
            run.log = self.log
        self.plant_cpu = -cpu_seconds(self.plant_pid) if self.plant_pid else 0.0
        self.cpu = -time.thread_time()
        self.wall = -time.perf_counter()

    def stopped(self) -> None:
        self.wall += time.perf_counter()
        self.cpu += time.thread_time()
        if self.plant_pid:
            self.plant_cpu += cpu_seconds(self.plant_pid)

    @property
    def ticks(self) -> int:
        return len(self.run.compute)


class Timed:
    """Forwards every method call to `inner` and adds its wall time to `spent` (s)."""

    def __init__(self, inner: Any):
        self._inner = inner
        self.spent = 0.0

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if not callable(attr):
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.spent += time.perf_counter() - started

        setattr(self, name, timed)  # found directly from now on, not through __getattr__
        return timed


def fly(scenario: Scenario, out: Path, clock: LoopClock, **link: Any) -> runtime.RunResult:
    """One run observed by `clock`; a run that faulted (a plant starved on a loaded machine) is flown again,
    up to ATTEMPTS times in all."""
    for _ in range(ATTEMPTS):
        result = runtime.run_route(scenario, out, figures=False, observer=clock, **link)
        if result.fault is None:
            return result
        print(f"  (a run faulted and is flown again: {result.fault})")
    raise RuntimeError(f"benchmark run failed {ATTEMPTS} times: {result.fault}")


def replayed_states(folder: Path) -> tuple[list[float], list[Vec3], list[Vec3], list[Vec3]]:
    """t, r, r_dot and u_a of each tick of the run in `folder`, as floats."""
    trace = Run.open(folder).trace

    def vectors(prefix: str) -> list[Vec3]:
        return list(zip(*(trace[f"{prefix}_{axis}"].tolist() for axis in "xyz"), strict=True))

    return trace["t"].tolist(), vectors("r"), vectors("rdot"), vectors("ua")


def isolated_math_s(scenario: Scenario, folder: Path) -> tuple[float, float]:
    """Median time (s) of one control step replayed on the vehicle states of the run in `folder`, with the
    follower and law the run built: (RouteFollower.tick, the same step through the math's numpy array forms,
    the tick as it was before issue 15). Checks that both replays command what the run commanded."""
    times, r, r_dot, recorded = replayed_states(folder)
    plan = runtime.make_planner(scenario).start(0.0)
    law, dt, route = scenario.controller.law(), scenario.run.dt, route_of(plan)
    follower = RouteFollower(route, law, dt)
    model, z, index = KinematicModel(route.v_max), follower.z, 0
    clock = time.perf_counter
    costs: tuple[list[float], list[float]] = ([], [])
    commanded: tuple[list[Vec3], list[Vec3]] = ([], [])
    for n, t in enumerate(times):
        started = clock()
        tick = follower.tick(t, r[n], r_dot[n])
        costs[0].append(clock() - started)
        commanded[0].append(tick.u_a)
        started = clock()
        index = route.advance(z, index)
        v = route.field(z, index)
        u_a = law.command(v, z, r[n], r_dot[n])
        cell_of(z, route.h)
        z = model.step(z, v, dt)
        costs[1].append(clock() - started)
        commanded[1].append(tuple(u_a.tolist()))
    if commanded[0] != recorded or commanded[1] != recorded:
        raise RuntimeError("a replay did not command what the run commanded")
    return statistics.median(costs[0]), statistics.median(costs[1])


def codec_s(folder: Path, n: int = CODEC_TICKS) -> tuple[float, float]:
    """Mean time (s) per tick of the codec with signatures on each end of the link, on the numbers of the run in
    `folder`: (the controller's, a COMMAND built, encoded and signed and a STATE checked and decoded; the plant's,
    a COMMAND checked and decoded and a STATE built, encoded and signed)."""
    trace = Run.open(folder).trace
    key = new_key()
    controller, plant = LinkAuth(key), LinkAuth(key)
    session = 0x5EED_0F_C0DEC
    columns = [trace[name][:n].tolist() for name in ("t", "ua_x", "ua_y", "ua_z", "r_x", "r_y", "r_z",
                                                     "rdot_x", "rdot_y", "rdot_z", "phi", "theta", "psi")]
    rows = list(zip(*columns, strict=True))

    def state(k: int, row: tuple[float, ...]) -> State:
        t, _, _, _, x, y, z, vx, vy, vz, phi, theta, psi = row
        return State(session, k, t + TICK_S, (x, y, z), (vx, vy, vz), (phi, theta, psi), (0.0, 0.0, 0.0), 9.81)

    states = [plant.sign(encode(state(k, row))) for k, row in enumerate(rows)]
    clock = time.perf_counter
    started = clock()
    commands = [controller.sign(encode(Command(session, k, t, (ax, ay, az), 0.0)))
                for k, (t, ax, ay, az, *_) in enumerate(rows)]
    for data in states:
        decode(controller.open(data), session)
    controller_s = (clock() - started) / len(rows)
    started = clock()
    for k, (data, row) in enumerate(zip(commands, rows, strict=True)):
        decode(plant.open(data), session)
        plant.sign(encode(state(k, row)))
    return controller_s, (clock() - started) / len(rows)


def rtt_s(address: tuple[str, int]) -> float:
    return 1.0 / bare_rate(address, "timed", DEFAULT_SPIN_S, PING_PONGS)


def span(values: list[float], scale: float = 1.0, fmt: str = ".1f") -> str:
    return (f"{statistics.median(values) * scale:{fmt}}  ({min(values) * scale:{fmt}} .. "
            f"{max(values) * scale:{fmt}})")


def udp_round(scenario: Scenario, out: Path, process: runtime.PlantProcess) -> dict[str, float]:
    """One UDP run: its real-time factor and tick, the control math in its loop and isolated, busy shares."""
    clock = LoopClock(process.proc.pid)
    result = fly(scenario, out, clock, plant=process.address, key=process.key)
    ticks = clock.ticks
    math, array_math = isolated_math_s(scenario, result.folder)
    return {"rtf": ticks * TICK_S / clock.wall, "udp_tick": clock.wall / ticks,
            "math_loop": statistics.median(clock.run.compute), "math": math, "array_math": array_math,
            "controller_busy": clock.cpu / clock.wall, "plant_busy": clock.plant_cpu / clock.wall,
            "controller_cpu": clock.cpu / ticks, "plant_cpu": clock.plant_cpu / ticks}


def inproc_round(scenario: Scenario, out: Path, fmu: Path) -> dict[str, float]:
    clock = LoopClock()
    fly(scenario, out, clock, fmu=fmu, link="inproc")
    return {"inproc_tick": clock.wall / clock.ticks}


def breakdown(scenario: Scenario, out: Path, process: runtime.PlantProcess, fmu: Path,
              floors: dict[str, float]) -> None:
    """The mean tick in parts, from one run per link with its run log behind a timer: in process, the tick's
    wall time; over UDP, the controller's CPU time per tick (its wait for the STATE is the rest of the tick)."""
    inproc, udp = LoopClock(time_log=True), LoopClock(process.proc.pid, time_log=True)
    fly(scenario, out, inproc, fmu=fmu, link="inproc")
    result = fly(scenario, out, udp, plant=process.address, key=process.key)
    codec, plant_codec = codec_s(result.folder)
    fmu_step = floors["fmu"]
    columns = []
    for clock, total, link_part in ((inproc, inproc.wall, ("FMU step (isolated)", fmu_step)),
                                    (udp, udp.cpu, ("codec and signatures (isolated)", codec))):
        ticks = clock.ticks
        parts = {"control math": statistics.fmean(clock.run.compute), "recording": clock.log.spent / ticks,
                 link_part[0]: link_part[1]}
        parts["the rest: loop overhead" + ("" if clock is inproc else ", spin for the STATE")] = \
            total / ticks - sum(parts.values())
        columns.append((total / ticks, parts))
    print("  per tick, mean (us), one run per link with its run log timed:")
    for (total, parts), title in zip(columns, ("in process, wall", "over UDP, controller CPU"), strict=True):
        listed = "   ".join(f"{name} {cost * 1e6:.1f}" for name, cost in parts.items())
        print(f"    {title:26s} {total * 1e6:6.1f} = {listed}")
    wait = udp.wall / udp.ticks - udp.cpu / udp.ticks
    print(f"    over UDP, wall {udp.wall / udp.ticks * 1e6:.1f}: the controller waits {wait * 1e6:.1f} of it "
          f"off the CPU")
    # What the limit leaves out although a signed lockstep tick cannot: each end's codec and signatures, in series
    floor = floors["rtt"] + floors["fmu"] + floors["math"]
    signed = floor + codec + plant_codec
    print(f"  the limit's floors {floor * 1e6:.1f} us leave out the codec and signatures (isolated): controller "
          f"{codec * 1e6:.1f} + plant {plant_codec * 1e6:.1f} us; with them a tick takes at least "
          f"{signed * 1e6:.1f} us, a share of at most {floor / signed:.2f} of the limit (target {TARGET_SHARE})")
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0]
    if load > cores:
        print(f"  load average {load:.1f} on {cores} cores: both processes wait for a core at each hand-over "
              f"(spinning round trip {floors['rtt'] * 1e6:.0f} us here), so the share above measures the machine's "
              "scheduling more than this code; compare it on a machine with a core free per process")


def main() -> dict[str, float]:
    scenario = sixty_second_route()
    fmu = build.build("quadrotor")
    rounds: list[dict[str, float]] = []
    process = runtime.PlantProcess(fmu, "lockstep", idle_timeout=PLANT_IDLE_S, key=new_key())
    process.start()
    try:
        with child(["-m", "bench.plant_roundtrip", "--echo", "timed", str(DEFAULT_SPIN_S)]) as echo, \
                tempfile.TemporaryDirectory() as out:
            steps: list[Callable[[], dict[str, float]]] = [
                lambda: udp_round(scenario, Path(out), process),
                lambda: inproc_round(scenario, Path(out), fmu),
                lambda: {"rtt": rtt_s(echo)},
                lambda: {"fmu": tick_cost_us("quadrotor", FMU_TICKS) / 1e6}]
            for n in range(ROUNDS):  # the order rotated each round: a shared machine weighs on all alike
                found: dict[str, float] = {}
                for step in steps[n % len(steps):] + steps[:n % len(steps)]:
                    found.update(step())
                found["limit"] = TICK_S / (found["rtt"] + found["fmu"] + found["math"])
                found["share"] = found["rtf"] / found["limit"]
                found["math_ratio"] = found["math_loop"] / found["math"]
                found["link_ratio"] = found["udp_tick"] / found["inproc_tick"]
                rounds.append(found)
            figures = {k: [r[k] for r in rounds] for k in rounds[0]}
            report(figures)
            breakdown(scenario, Path(out), process, fmu, {k: statistics.median(v) for k, v in figures.items()})
    finally:
        process.stop()
    return {k: statistics.median(v) for k, v in figures.items()}


def report(figures: dict[str, list[float]]) -> None:
    median = {k: statistics.median(v) for k, v in figures.items()}
    share, math_ratio = median["share"], median["math_ratio"]
    print(f"route run ({SCENARIO.name}, {SIM_SECONDS:.0f} s simulated, lockstep, quadrotor FMU over UDP, signed); "
          f"medians of {ROUNDS} interleaved rounds (min .. max), load average {os.getloadavg()[0]:.2f}:")
    print(f"  real-time factor of the loop        {span(figures['rtf'])} x   target >= {TARGET_RTF:.0f}x: "
          f"{'meets' if median['rtf'] >= TARGET_RTF else 'MISSES'}")
    print(f"  limit 5 ms / (floors below)         {span(figures['limit'])} x")
    print(f"    spinning bare round trip          {span(figures['rtt'], 1e6)} us")
    print(f"    FMU step                          {span(figures['fmu'], 1e6)} us")
    print(f"    control math, isolated            {span(figures['math'], 1e6)} us   (baseline: through the "
          f"numpy array forms, as before issue 15, {span(figures['array_math'], 1e6)} us)")
    print(f"  share of the limit reached          {span(figures['share'], 1.0, '.2f')}   target >= {TARGET_SHARE}: "
          f"{'meets' if share >= TARGET_SHARE else 'MISSES'}")
    if share > 1.0:
        print("    (above 1: the machine's load slowed the floors, the spinning round trip above all, more than the "
              "run; this share needs a quiet machine)")
    print(f"  control math in the loop            {span(figures['math_loop'], 1e6)} us   = {math_ratio:.2f}x "
          f"isolated, target <= {TARGET_MATH_RATIO}x: {'meets' if math_ratio <= TARGET_MATH_RATIO else 'MISSES'}")
    print(f"  tick over UDP                       {span(figures['udp_tick'], 1e6)} us")
    print(f"  tick in process (link inproc)       {span(figures['inproc_tick'], 1e6)} us   "
          f"UDP / in process: {span(figures['link_ratio'], 1.0, '.2f')}")
    print(f"  controller busy                     {span(figures['controller_busy'], 100.0, '.0f')} % of the loop, "
          f"CPU per tick {span(figures['controller_cpu'], 1e6)} us")
    print(f"  plant busy                          {span(figures['plant_busy'], 100.0, '.0f')} % of the loop, "
          f"CPU per tick {span(figures['plant_cpu'], 1e6)} us")


if __name__ == "__main__":
    main()
