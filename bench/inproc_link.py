"""The in-process link against UDP: the same 60 s lockstep route run on the double-integrator FMU, both ways.

Over UDP the run goes through a `python -m plant_fmu` process (its start-up is not counted: it is started
first); in process, `--link inproc` steps the FMU in the controller's process (planner_controller/flight/inproc.py).
Both write the same trace (tests/test_inproc.py); printed: each run's wall time and their ratio.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from bench.route_run import SCENARIO, SIM_SECONDS, sixty_second_route
from planner_controller.flight import runtime
from plant_fmu import build
from protocol import new_key


def main() -> dict[str, float]:
    scenario = sixty_second_route()
    fmu = build.build("double_integrator")
    process = runtime.PlantProcess(fmu, "lockstep", key=new_key())
    address = process.start()
    try:
        with tempfile.TemporaryDirectory() as out:
            udp = runtime.run_route(scenario, Path(out), plant=address, figures=False, key=process.key).metrics
            inproc = runtime.run_route(scenario, Path(out), fmu=fmu, figures=False, link="inproc").metrics
    finally:
        process.stop()
    ratio = udp["wall_time_s"] / inproc["wall_time_s"]
    print(f"lockstep link ({SCENARIO.name}, {SIM_SECONDS:.0f} s simulated, double-integrator FMU):")
    print(f"  udp (plant process) {udp['wall_time_s']:.2f} s   inproc {inproc['wall_time_s']:.2f} s   "
          f"inproc is {ratio:.1f}x faster   ({inproc['ticks']} ticks each)")
    return {"udp_s": udp["wall_time_s"], "inproc_s": inproc["wall_time_s"]}


if __name__ == "__main__":
    main()
