"""Cost of one control tick through fmpy: set the command, doStep 5 ms, get the outputs; for FMI 2.0
co-simulation in one call of the step library (plant_fmu/native), beside fmpy's three calls in the same run.

Target (issue "Foundation"): quadrotor <= 30 us per tick, median over 20,000 ticks. The double integrator does
almost no work inside doStep, so it is the baseline: the ratio is what the quadrotor's RK4 adds to the fixed cost
of crossing the FMI boundary through fmpy. The FMI 3.0 co-simulation and FMI 2.0 Model Exchange builds of the
same double integrator are printed beside it: what the other kinds cost per tick (Model Exchange: the plant's
own RK4 in Python, four derivative evaluations through fmpy per tick).
"""

from __future__ import annotations

import statistics
import time

from plant_fmu import build, native
from plant_fmu.plant import InitialState, Plant

TICKS = 20_000
DT = 0.005  # s
TARGET_US = 30.0


def tick_cost_us(model: str, ticks: int = TICKS, native_step: bool = True) -> float:
    """Median wall time (us) of Plant.step, i.e. setReal + doStep + getReal (FMI 2.0 co-simulation: in one call
    of the step library, or with `native_step` False through fmpy's three calls)."""
    with Plant(build.build(model), native_step=native_step) as plant:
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
    native = native_step_library()
    quad = tick_cost_us("quadrotor")
    trivial = tick_cost_us("double_integrator")
    three = {model: tick_cost_us(model, native_step=False) for model in ("quadrotor", "double_integrator")}
    verdict = "meets" if quad <= TARGET_US else "MISSES"
    print(f"fmu tick (median of {TICKS} x {DT * 1000:.0f} ms, set+doStep+get, {native}):")
    print(f"  quadrotor          {quad:7.2f} us   target <= {TARGET_US:.0f} us: {verdict}   (fmpy's three calls: "
          f"{three['quadrotor']:.2f} us, {three['quadrotor'] / quad:.2f}x)")
    print(f"  double_integrator  {trivial:7.2f} us   (trivial FMU, baseline; fmpy's three calls: "
          f"{three['double_integrator']:.2f} us, {three['double_integrator'] / trivial:.2f}x)")
    print(f"  ratio quadrotor / trivial: {quad / trivial:.2f}")
    kinds = {"fmi3": tick_cost_us("double_integrator_fmi3"), "me": tick_cost_us("double_integrator_me")}
    print(f"  double_integrator, FMI 3.0 co-simulation  {kinds['fmi3']:7.2f} us   "
          f"ratio to the FMI 2.0 baseline: {kinds['fmi3'] / trivial:.2f}")
    print(f"  double_integrator, FMI 2.0 Model Exchange {kinds['me']:7.2f} us   "
          f"ratio to the FMI 2.0 baseline: {kinds['me'] / trivial:.2f}")
    return {"quadrotor_us": quad, "trivial_us": trivial, "fmi3_us": kinds["fmi3"], "me_us": kinds["me"],
            "quadrotor_three_calls_us": three["quadrotor"], "trivial_three_calls_us": three["double_integrator"]}


def native_step_library() -> str:
    """How an FMI 2.0 co-simulation step is made here: the step library, or (not built) fmpy's three calls."""
    if native.step_function() is None:
        return f"fmpy's three calls ({native.LIBRARY} is not built: make fmu)"
    return "FMI 2.0 co-simulation in one call of the step library"


if __name__ == "__main__":
    main()
