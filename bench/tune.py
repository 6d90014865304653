"""Gain tuning: how a worker should step the FMU, and the wall time of `tune` to convergence.

Target (issue "Gain tuning in seconds"): `python -m planner_controller tune --controller pd --objective ramp`
converges in <= 60 s on this project's 2-core machine; the thesis's Simulink Design Optimization run took
about 2 hours, and the ratio is printed. Beside it, the cost per tick of the ramp objective's loop through
the three ways a worker can step the quadrotor FMU: `Plant` in-process (what `tune` uses), `PlantServer`
over `InProcessTransport` in a thread, and a `python -m plant_fmu` process over UDP, each checked to give
the same trajectory.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from planner_controller.control.interface import PdController
from planner_controller.control.laws import PD_TABLE_1
from planner_controller.flight import runtime
from planner_controller.studies import tune
from plant_fmu import build
from plant_fmu.plant import Plant
from plant_fmu.server import PlantServer
from protocol.auth import LinkAuth, new_key
from protocol.client import PlantClient
from protocol.messages import Command, Hello, Mode, new_session_id
from protocol.transport import InProcessTransport, UdpEndpoint

REPO = Path(__file__).resolve().parent.parent
TARGET_S = 60.0
THESIS_S = 2 * 3600.0  # s, "about 2 hours" (thesis section 6.2)
REPEATS = 3  # ramp runs per stepping path; the median is printed


class ClientStepper:
    """The objectives' Stepper over the wire protocol: one lockstep session per reset."""

    def __init__(self, client: PlantClient, dt: float):
        self.client = client
        self.dt = dt
        self.session: int | None = None
        self.seq = 0

    def reset(self, pos0: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        if self.session is not None:
            self.client.bye("next run")
        self.session, self.seq = new_session_id(), 0
        self.client.hello(Hello(self.session, Mode.LOCKSTEP, self.dt, tuple(pos0), (0.0, 0.0, 0.0), 0.0, {}))
        return tuple(pos0), (0.0, 0.0, 0.0)

    def step(self, t: float, dt: float, accel: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        state = self.client.step(Command(self.session, self.seq, t, tuple(float(a) for a in accel), 0.0))
        self.seq += 1
        return state.pos, state.vel

    def close(self) -> None:
        if self.session is not None:
            self.client.bye("bench done")
            self.session = None


@contextmanager
def in_process_server(fmu: Path, dt: float) -> Iterator[ClientStepper]:
    plant = Plant(fmu)
    server_end, client_end = InProcessTransport.pair()
    server = PlantServer(plant, server_end, Mode.LOCKSTEP, log=lambda line: None)
    thread = threading.Thread(target=server.serve, name="bench-plant")
    thread.start()
    stepper = ClientStepper(PlantClient(client_end, server_end.address), dt)
    try:
        yield stepper
    finally:
        stepper.close()
        server.stop()
        thread.join()
        plant.close()


@contextmanager
def plant_process(fmu: Path, dt: float) -> Iterator[ClientStepper]:
    process = runtime.PlantProcess(fmu, "lockstep", key=new_key())
    address = process.start()
    endpoint = UdpEndpoint(auth=LinkAuth(process.key))
    stepper = ClientStepper(PlantClient(endpoint, address), dt)
    try:
        yield stepper
    finally:
        stepper.close()
        endpoint.close()
        process.stop()


def per_tick_us(stepper: tune.Stepper, ramp: tune.Ramp) -> tuple[float, np.ndarray]:
    """Median wall time per tick (us) of the ramp objective's loop, and the trajectory flown."""
    law = PdController(**PD_TABLE_1)
    costs = []
    for _ in range(REPEATS):
        started = time.perf_counter()
        run = tune.fly_ramp(law, ramp, stepper)
        costs.append((time.perf_counter() - started) / ramp.ticks * 1e6)
    return statistics.median(costs), run.r


def stepping_paths(fmu: Path) -> dict[str, float]:
    ramp = tune.Ramp()
    problem = tune.problem_for("pd", "ramp", fmu=fmu, ramp=ramp)
    results = {"Plant in-process (tune's choice)": per_tick_us(problem.stepper(), ramp)}
    tune.close_plants()
    with in_process_server(fmu, ramp.dt) as stepper:
        results["PlantServer over InProcessTransport"] = per_tick_us(stepper, ramp)
    with plant_process(fmu, ramp.dt) as stepper:
        results["plant process over UDP"] = per_tick_us(stepper, ramp)
    direct = next(iter(results.values()))
    print(f"ramp objective loop ({ramp.ticks} ticks of {ramp.dt * 1000:.0f} ms, median of {REPEATS} runs), "
          "per tick:")
    for name, (us, r) in results.items():
        same = "same trajectory" if np.array_equal(r, direct[1]) else "TRAJECTORY DIFFERS"
        print(f"  {name:<38} {us:7.1f} us   {us / direct[0]:5.2f}x   {same}")
    return {name: us for name, (us, _) in results.items()}


def tune_wall_time() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "planner_controller", "tune", "--controller", "pd", "--objective",
                   "ramp", "--out", out]
        started = time.monotonic()
        done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, check=False)
        wall = time.monotonic() - started
        if done.returncode != 0:
            raise SystemExit(f"bench.tune: `{' '.join(command)}` failed: {done.stderr.strip()}")
        (folder,) = Path(out).glob("tune-pd-ramp-*")
        result = json.loads((folder / "result.json").read_text())
    verdict = "meets" if wall <= TARGET_S else "MISSES"
    print(f"tune --controller pd --objective ramp ({result['workers']} workers, seed {result['seed']}):")
    print(f"  wall time {wall:.1f} s for the command (search {result['wall_time_s']:.1f} s, "
          f"{result['nfev']} evaluations, {'converged' if result['converged'] else 'NOT converged'})   "
          f"target <= {TARGET_S:.0f} s: {verdict}")
    print(f"  thesis (Simulink Design Optimization, about 2 h) / this command: {THESIS_S / wall:.0f}x")
    gains = result["gains"]
    print("  gains: " + "  ".join(f"{k} {gains[k]:.3f} (Table 1 {PD_TABLE_1[k]:.3f})" for k in PD_TABLE_1))
    return {"wall_s": wall, "ratio": THESIS_S / wall}


def main() -> dict[str, float]:
    fmu = build.build("quadrotor")
    return {**stepping_paths(fmu), **tune_wall_time()}


if __name__ == "__main__":
    main()
