"""What a run pays for what users watch: the progress line during the run, recording.rrd after it.

One lockstep route run (the comparison route, 60 s simulated, quadrotor FMU over UDP) flown bare and with the
progress line drawing to a (pretend) terminal, interleaved, REPEATS times each; then recording.rrd written
from one run folder, REPEATS times. Medians, beside the bare run as the baseline of the same session.
"""

from __future__ import annotations

import dataclasses
import io
import statistics
import tempfile
import time
from pathlib import Path

from planner_controller.flight import recording, runtime
from planner_controller.flight.progress import ProgressLine
from planner_controller.scenario import load
from plant_fmu import build
from protocol import new_key

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "routes" / "comparison.toml"
SIM_SECONDS = 60.0
REPEATS = 3


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def main() -> dict[str, float]:
    scenario = load(SCENARIO)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=SIM_SECONDS,
                                                                      hold=SIM_SECONDS + 1.0))
    process = runtime.PlantProcess(build.build("quadrotor"), "lockstep", key=new_key())
    address = process.start()
    bare, watched, writes = [], [], []
    try:
        with tempfile.TemporaryDirectory() as out:
            for _ in range(REPEATS):
                result = runtime.run_route(scenario, Path(out), plant=address, figures=False, key=process.key)
                bare.append(result.metrics["wall_time_s"])
                line = ProgressLine(_Terminal())
                watched.append(runtime.run_route(scenario, Path(out), plant=address, figures=False,
                                                 key=process.key, observer=line).metrics["wall_time_s"])
            for _ in range(REPEATS):
                started = time.perf_counter()
                recording.record(result.folder, scenario)
                writes.append(time.perf_counter() - started)
            size = (result.folder / recording.RECORDING_FILE).stat().st_size
    finally:
        process.stop()
    figures = {"bare_s": statistics.median(bare), "progress_s": statistics.median(watched),
               "recording_s": statistics.median(writes)}
    print(f"watching a run ({SCENARIO.name}, {SIM_SECONDS:.0f} s simulated, lockstep, {result.metrics['ticks']} "
          f"ticks; medians of {REPEATS}):")
    print(f"  run, bare (baseline)          {figures['bare_s']:.2f} s")
    print(f"  run with the progress line    {figures['progress_s']:.2f} s   "
          f"({figures['progress_s'] / figures['bare_s']:.2f}x the baseline)")
    print(f"  recording.rrd after the run   {figures['recording_s']:.2f} s   "
          f"({figures['recording_s'] / figures['bare_s']:.2f}x the baseline; {size / 1e6:.1f} MB)")
    return figures


if __name__ == "__main__":
    main()
