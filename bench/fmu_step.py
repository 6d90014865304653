"""Cost of one control tick through fmpy: set the command, doStep 5 ms, get the outputs.

Target (issue "Foundation"): quadrotor <= 30 us per tick, median over 20,000 ticks. The double integrator does
almost no work inside doStep, so it is the baseline: the ratio is what the quadrotor's RK4 adds to the fixed cost
of crossing the FMI boundary through fmpy. The FMI 3.0 co-simulation and FMI 2.0 Model Exchange builds of the
same double integrator are printed beside it: what the other kinds cost per tick (Model Exchange: the plant's
own RK4 in Python, four derivative evaluations through fmpy per tick).
"""

from __future__ import annotations

import statistics
import time

from plant_fmu import build
from plant_fmu.plant import InitialState, Plant

TICKS = 20_000
DT = 0.005  # s
TARGET_US = 30.0


def tick_cost_us(model: str, ticks: int = TICKS) -> float:
    """Median wall time (us) of Plant.step, i.e. setReal + doStep + getReal through fmpy."""
    with Plant(build.build(model)) as plant:
        plant.reset(initial=InitialState(pos=(0.0, 0.0, 10.0)))
        costs = []
        command = (0.1, -0.1, 0.0)
        clock = time.perf_counter_ns
        for n in range(ticks):
            start = clock()
            plant.step(n * DT, DT, command)
            costs.append(clock() - start)
    return statistics.median(costs) / 1000.0


def main() -> dict[str, float]:
    quad = tick_cost_us("quadrotor")
    trivial = tick_cost_us("double_integrator")
    verdict = "meets" if quad <= TARGET_US else "MISSES"
    print(f"fmu tick (median of {TICKS} x {DT * 1000:.0f} ms, set+doStep+get via fmpy):")
    print(f"  quadrotor          {quad:7.2f} us   target <= {TARGET_US:.0f} us: {verdict}")
    print(f"  double_integrator  {trivial:7.2f} us   (trivial FMU, baseline)")
    print(f"  ratio quadrotor / trivial: {quad / trivial:.2f}")
    kinds = {"fmi3": tick_cost_us("double_integrator_fmi3"), "me": tick_cost_us("double_integrator_me")}
    print(f"  double_integrator, FMI 3.0 co-simulation  {kinds['fmi3']:7.2f} us   "
          f"ratio to the FMI 2.0 baseline: {kinds['fmi3'] / trivial:.2f}")
    print(f"  double_integrator, FMI 2.0 Model Exchange {kinds['me']:7.2f} us   "
          f"ratio to the FMI 2.0 baseline: {kinds['me'] / trivial:.2f}")
    return {"quadrotor_us": quad, "trivial_us": trivial, "fmi3_us": kinds["fmi3"], "me_us": kinds["me"]}


if __name__ == "__main__":
    main()
