"""The link under loss and the cost of signing (issue 14, "Benchmark").

1. Lockstep wall time through a seeded loss proxy (bench/loss_proxy.py, in its own process) at 0, 10 and 30 %
   loss in each direction, and the ratio to the 0 % run: the resend timeout adapts to the measured round trip
   (protocol.client.RetransmitTimer), target at 10 %: at most 2x the clean wall time (a fixed 20 ms resend
   cost about 35x). Every lossy run must also end bit-identical to the clean one.
2. The HMAC per tick: one tick signs and checks two datagrams (COMMAND and STATE) on each side, timed here
   against the tick's wall time in the clean signed run; and the clean run signed against unsigned, same
   scenario, same plant build, run alternately (target: under 10 % of the tick).

Runs of the first SIM_SECONDS of the section 6.2 comparison route (lockstep, quadrotor FMU). Medians of
REPEATS runs; the machine is shared, so ratios say more than seconds. A run the controller gave up (no answer
for LOST_S: on a loaded machine a process can stall that long) is counted and left out of the medians.
"""

from __future__ import annotations

import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner_controller import runtime
from planner_controller.scenario import load
from plant_fmu import build
from protocol import Command, LinkAuth, State, encode, new_key

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "routes" / "comparison.toml"
SIM_SECONDS = 20.0
LOSSES = (0.0, 0.10, 0.30)
REPEATS = 3
SEED = 14
TARGET_LOSS_RATIO = 2.0  # at 10 % loss
TARGET_HMAC_SHARE = 0.10  # of a tick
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


def lockstep_run(fmu: Path, loss: float, seed: int, key: bytes | None) -> tuple[float, int, bytes] | None:
    """(wall time s, ticks, trace bytes) of one run through a proxy losing `loss` of the datagrams; None if the
    controller gave up on the plant."""
    scenario = load(SCENARIO)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=SIM_SECONDS))
    with runtime_plant(fmu, key) as address:
        proxy = ProxyProcess(address, loss, seed)
        try:
            with tempfile.TemporaryDirectory() as out:
                result = runtime.run_route(scenario, Path(out), plant=proxy.address, key=key, figures=False)
                trace = (result.folder / "trace.csv").read_bytes()
        finally:
            proxy.close()
    if result.fault is not None:
        print(f"  ({loss:.0%} loss, seed {seed}: {result.fault})")
        return None
    return result.metrics["wall_time_s"], result.metrics["ticks"], trace


class runtime_plant:  # noqa: N801 - a context manager read as a phrase: `with runtime_plant(...) as address`
    def __init__(self, fmu: Path, key: bytes | None) -> None:
        self.process = runtime.PlantProcess(fmu, "lockstep", key=key)

    def __enter__(self) -> tuple[str, int]:
        return self.process.start()

    def __exit__(self, *exc: object) -> None:
        self.process.stop()


def hmac_per_tick_s() -> float:
    """Seconds to sign and check one COMMAND and one STATE (what a tick adds on the two sides together)."""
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
    key = new_key()
    walls: dict[float, list[float]] = {loss: [] for loss in LOSSES}
    given_up = dict.fromkeys(LOSSES, 0)
    unsigned: list[float] = []
    ticks, clean = 0, b""
    identical = True
    for repeat in range(REPEATS):
        for loss in LOSSES:
            run = lockstep_run(fmu, loss, SEED + repeat, key)
            if run is None:
                given_up[loss] += 1
                continue
            wall, ticks, trace = run
            walls[loss].append(wall)
            clean = clean or trace
            identical &= trace == clean
        run = lockstep_run(fmu, 0.0, SEED, None)
        if run is not None:
            unsigned.append(run[0])
    base = statistics.median(walls[0.0])
    print(f"link under loss (lockstep, {SCENARIO.name}, {ticks} ticks, seeded loss proxy in its own process, "
          f"signed; median of {REPEATS}):")
    for loss in LOSSES:
        if not walls[loss]:
            print(f"  {loss:4.0%} loss   every run given up")
            continue
        wall = statistics.median(walls[loss])
        target = f"   target <= {TARGET_LOSS_RATIO:.0f}x: {'meets' if wall / base <= TARGET_LOSS_RATIO else 'MISSES'}" \
            if loss == 0.10 else ""
        print(f"  {loss:4.0%} loss   wall {wall:6.2f} s   {wall / base:5.2f}x clean   given up {given_up[loss]} of "
              f"{REPEATS}{target}")
    print(f"  every lossy trace bit-identical to the clean one: {identical}")
    tick = base / ticks
    hmac_s = hmac_per_tick_s()
    unsigned_tick = statistics.median(unsigned) / ticks
    print("signing cost per tick:")
    print(f"  HMAC-SHA256 sign + check of COMMAND and STATE: {hmac_s * 1e6:.1f} us = {hmac_s / tick:.1%} of the "
          f"signed run's {tick * 1e6:.0f} us tick   target < {TARGET_HMAC_SHARE:.0%}: "
          f"{'meets' if hmac_s / tick < TARGET_HMAC_SHARE else 'MISSES'}")
    print(f"  clean run per tick: signed {tick * 1e6:.0f} us, unsigned {unsigned_tick * 1e6:.0f} us "
          f"({tick / unsigned_tick - 1.0:+.1%}; run-to-run noise on a shared machine is of this order)")
    return {"hmac_share": hmac_s / tick, **{f"ratio_{loss:.0%}": statistics.median(walls[loss]) / base
                                            for loss in LOSSES if walls[loss]}}


if __name__ == "__main__":
    main()
