"""The link under loss and the cost of signing (issue 14, "Benchmark").

1. Whole lockstep runs (runtime.run_route, the first ROUTE_SECONDS of the section 6.2 comparison route) through
   a seeded loss proxy at 0, 10 and 30 % loss: wall time and ratio to the clean run, and how many runs gave the
   plant up (LOST_S = 1 s without an answer: on a loaded machine a stall of one process can do that).
   Then the link alone, through the same proxy (bench/loss_proxy.py, in its own process) at the same losses
   in each direction: the wall time of STEPS lockstep steps of the quadrotor FMU (PlantClient.step, seeded
   commands) and its ratio to the 0 % run. The resend timeout adapts to the measured round trip
   (protocol.client.RetransmitTimer); target at 10 %: at most 2x the clean wall time (a fixed 20 ms resend cost
   about 35x). The loop holds only the link and the plant, none of the controller's own work, so the ratio is
   stricter than a whole run's. Every lossy trajectory must be bit-identical to the clean one.
2. The HMAC per step: signing and checking one COMMAND and one STATE (what a step adds on both sides together),
   timed against the signed clean step; and the clean loop signed against unsigned, alternately, same plant
   build (target: under 10 % of a step).

In the link-alone loop the client gives up only after GIVE_UP_S: on a shared machine a process can be descheduled
for a second, which the protocol's LOST_S would take for a lost plant and which says nothing about the resend
timer. Medians of REPEATS; ratios say more than seconds.
"""

from __future__ import annotations

import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner_controller.flight import runtime
from planner_controller.scenario import load
from plant_fmu import build
from protocol import Command, Hello, LinkAuth, PlantClient, State, UdpEndpoint, encode, new_key, new_session_id

REPO = Path(__file__).resolve().parent.parent
ROUTE = REPO / "scenarios" / "routes" / "comparison.toml"
ROUTE_SECONDS = 20.0  # s simulated of each whole run
STEPS = 4000  # lockstep steps per measured loop (20 s simulated)
DT = 0.005  # s
LOSSES = (0.0, 0.10, 0.30)
REPEATS = 3
SEED = 14
GIVE_UP_S = 30.0  # s, the client's give-up time in this bench (see the module docstring)
TARGET_LOSS_RATIO = 2.0  # at 10 % loss
TARGET_HMAC_SHARE = 0.10  # of a step
HMAC_SAMPLES = 20_000


class ProxyProcess:
    """`python -m bench.loss_proxy` in front of the plant at `plant`."""

    def __init__(self, plant: tuple[str, int], loss: float, seed: int) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.loss_proxy", "--plant", f"{plant[0]}:{plant[1]}",
                                      "--loss", str(loss), "--seed", str(seed)], stdout=subprocess.PIPE, text=True,
                                     cwd=REPO)
        line = self.proc.stdout.readline().strip()
        host, _, port = line.removeprefix("loss_proxy: udp://").rpartition(":")
        self.address = (host, int(port))

    def close(self) -> None:
        self.proc.terminate()
        self.proc.communicate(timeout=10)


def commands(session: int) -> list[Command]:
    rng = np.random.default_rng(SEED)
    accel = rng.uniform(-1.0, 1.0, size=(STEPS, 3))
    return [Command(session, k, k * DT, (float(a[0]), float(a[1]), float(a[2])), 0.0) for k, a in enumerate(accel)]


def lockstep_loop(process: runtime.PlantProcess, loss: float, seed: int) -> tuple[float, bytes, int]:
    """(wall time s, trajectory bytes, resends) of STEPS steps through a proxy losing `loss` of the datagrams."""
    proxy = ProxyProcess(process.address, loss, seed)
    try:
        with UdpEndpoint(auth=None if process.key is None else LinkAuth(process.key)) as endpoint:
            client = PlantClient(endpoint, proxy.address, lost_s=GIVE_UP_S)
            session = new_session_id()
            client.hello(Hello(session, "lockstep", DT, (3.5, 1.5, 2.5), (0.0, 0.0, 0.0), 0.0))
            steps = commands(session)
            started = time.perf_counter()
            states = [client.step(cmd) for cmd in steps]
            wall = time.perf_counter() - started
            client.bye("bench done")
            resent = endpoint.counters.resent
    finally:
        proxy.close()
    rows = [(s.seq, s.t, *s.pos, *s.vel, *s.att, *s.rates, s.thrust) for s in states]
    return wall, np.array(rows).tobytes(), resent


def route_run(process: runtime.PlantProcess, loss: float, seed: int) -> float | None:
    """Wall time (s) of the first ROUTE_SECONDS of the comparison route flown through a proxy losing `loss`;
    None if the run gave the plant up (LOST_S; a stall of the machine can do it)."""
    scenario = load(ROUTE)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=ROUTE_SECONDS))
    proxy = ProxyProcess(process.address, loss, seed)
    try:
        with tempfile.TemporaryDirectory() as out:
            result = runtime.run_route(scenario, Path(out), plant=proxy.address, key=process.key, figures=False)
    finally:
        proxy.close()
    return None if result.fault is not None else result.metrics["wall_time_s"]


def hmac_per_step_s() -> float:
    """Seconds to sign and check one COMMAND and one STATE (what a step adds on the two sides together)."""
    key = new_key()
    controller, plant = LinkAuth(key), LinkAuth(key)
    command = encode(Command(1, 10, 0.05, (0.1, -0.2, 0.3), 0.0))
    state = encode(State(1, 10, 0.05, (3.5, 1.5, 2.5), (0.1, 0.2, 0.3), (0.01, 0.02, 0.3), (0.0, 0.0, 0.0), 9.8))
    started = time.perf_counter()
    for _ in range(HMAC_SAMPLES):
        plant.open(controller.sign(command))
        controller.open(plant.sign(state))
    return (time.perf_counter() - started) / HMAC_SAMPLES


def main() -> dict[str, float]:
    fmu = build.build("quadrotor")
    walls: dict[float, list[float]] = {loss: [] for loss in LOSSES}
    resends: dict[float, list[int]] = {loss: [] for loss in LOSSES}
    unsigned: list[float] = []
    clean, identical = b"", True
    # both plants serve the whole bench: one idles while the other is measured
    signed_plant = runtime.PlantProcess(fmu, "lockstep", key=new_key(), idle_timeout=3600.0)
    unsigned_plant = runtime.PlantProcess(fmu, "lockstep", idle_timeout=3600.0)
    signed_plant.start()
    unsigned_plant.start()
    try:
        for repeat in range(REPEATS):
            for loss in LOSSES:
                wall, trajectory, resent = lockstep_loop(signed_plant, loss, SEED + repeat)
                walls[loss].append(wall)
                resends[loss].append(resent)
                clean = clean or trajectory
                identical &= trajectory == clean
                if loss == 0.0:  # right after the signed clean loop, so both meet the same load
                    unsigned.append(lockstep_loop(unsigned_plant, 0.0, SEED)[0])
        runs: dict[float, list[float]] = {loss: [] for loss in LOSSES}
        given_up = dict.fromkeys(LOSSES, 0)
        for repeat in range(REPEATS):
            for loss in LOSSES:
                wall = route_run(signed_plant, loss, SEED + repeat)
                if wall is None:
                    given_up[loss] += 1
                else:
                    runs[loss].append(wall)
    finally:
        signed_plant.stop()
        unsigned_plant.stop()
    run_base = statistics.median(runs[0.0]) if runs[0.0] else float("nan")
    print(f"lockstep runs through a seeded loss proxy ({ROUTE.name}, {ROUTE_SECONDS:.0f} s simulated, signed, "
          f"median of the runs that completed, of {REPEATS}):")
    for loss in LOSSES:
        wall = statistics.median(runs[loss]) if runs[loss] else float("nan")
        meets = wall / run_base <= TARGET_LOSS_RATIO
        verdict = f"   target <= {TARGET_LOSS_RATIO:.0f}x: {'meets' if meets else 'MISSES'}"
        print(f"  {loss:4.0%} loss   wall {wall:6.2f} s   {wall / run_base:5.2f}x clean   gave the plant up "
              f"{given_up[loss]} of {REPEATS}{verdict if loss == 0.10 else ''}")
    base = statistics.median(walls[0.0])
    print(f"the link alone: {STEPS} lockstep steps of the quadrotor FMU through a seeded loss proxy in its own "
          f"process, signed, median of {REPEATS}:")
    for loss in LOSSES:
        wall = statistics.median(walls[loss])
        verdict = f"   target <= {TARGET_LOSS_RATIO:.0f}x: {'meets' if wall / base <= TARGET_LOSS_RATIO else 'MISSES'}"
        print(f"  {loss:4.0%} loss   wall {wall:6.2f} s   {wall / base:5.2f}x clean   resends "
              f"{statistics.median(resends[loss]):.0f}{verdict if loss == 0.10 else ''}")
    print(f"  every lossy trajectory bit-identical to the clean one: {identical}")
    step = base / STEPS
    hmac_s = hmac_per_step_s()
    unsigned_step = statistics.median(unsigned) / STEPS
    print("signing cost per step:")
    print(f"  HMAC-SHA256 sign + check of COMMAND and STATE: {hmac_s * 1e6:.1f} us = {hmac_s / step:.1%} of the "
          f"signed clean step of {step * 1e6:.0f} us   target < {TARGET_HMAC_SHARE:.0%}: "
          f"{'meets' if hmac_s / step < TARGET_HMAC_SHARE else 'MISSES'}")
    print(f"  clean step signed {step * 1e6:.0f} us, unsigned {unsigned_step * 1e6:.0f} us "
          f"({step / unsigned_step - 1.0:+.1%}; run-to-run noise on a shared machine is of this order)")
    return {"hmac_share": hmac_s / step, **{f"ratio_{loss:.0%}": statistics.median(walls[loss]) / base
                                            for loss in LOSSES},
            **{f"run_ratio_{loss:.0%}": statistics.median(runs[loss]) / run_base for loss in LOSSES if runs[loss]}}


if __name__ == "__main__":
    main()
