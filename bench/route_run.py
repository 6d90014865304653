"""Real-time factor of a lockstep route run, and the controller's compute time per tick.

Target (issue "Hybrid controller"): a 60 s lockstep route run at >= 30x real time. The run goes through the
whole two-process path: this process's controller, UDP, `python -m plant_fmu`, the quadrotor FMU. The
real-time factor counts the run's wall time from HELLO to the last STATE (the plant process's start-up is
printed separately). Beside it: the control step's own compute per tick against the 5 ms tick budget.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

from planner_controller import runtime
from planner_controller.scenario import Scenario, load
from plant_fmu import build
from protocol import new_key

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "routes" / "comparison.toml"
SIM_SECONDS = 60.0
TARGET_RTF = 30.0


def sixty_second_route() -> Scenario:
    """The comparison route, hovering at its goal until 60 s: a route run of exactly 60 simulated seconds."""
    scenario = load(SCENARIO)
    return dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=SIM_SECONDS,
                                                                 hold=SIM_SECONDS + 1.0))


def main() -> dict[str, float]:
    scenario = sixty_second_route()
    fmu = build.build("quadrotor")
    process = runtime.PlantProcess(fmu, "lockstep", key=new_key())
    started = time.monotonic()
    address = process.start()
    startup = time.monotonic() - started
    try:
        with tempfile.TemporaryDirectory() as out:
            result = runtime.run_route(scenario, Path(out), plant=address, figures=False, key=process.key)
    finally:
        process.stop()
    m = result.metrics
    rtf = m["sim_time_s"] / m["wall_time_s"]
    verdict = "meets" if rtf >= TARGET_RTF else "MISSES"
    print(f"route run ({SCENARIO.name}, {m['sim_time_s']:.0f} s simulated, lockstep, quadrotor FMU over UDP):")
    print(f"  wall time {m['wall_time_s']:.2f} s   real-time factor {rtf:.1f}x   "
          f"target >= {TARGET_RTF:.0f}x: {verdict}")
    print(f"  plant process start-up {startup:.2f} s (not in the factor)")
    print(f"  control step per tick: p50 {m['control_compute_p50_ms'] * 1000:.1f} us   "
          f"p99 {m['control_compute_p99_ms'] * 1000:.1f} us   ({m['ticks']} ticks)")
    print(f"  the 5 ms tick budget over the step's p99: {5.0 / m['control_compute_p99_ms']:.0f}x")
    return {"rtf": rtf}


if __name__ == "__main__":
    main()
