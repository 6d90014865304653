"""Sweep throughput on the engine (Dask, 1 and 2 local workers) against a plain serial loop, and the time of
`experiments --quick`.

The grid: a three-cell route with a turn on the double-integrator FMU, 8 speeds x 2 controllers = 16 lockstep
runs. The baseline flies the same 16 scenarios (the sweep's own points, read by the scenario reader) one
after the other in this process against one plant process, with no engine, records or table. The sweeps
are whole `run_sweep` calls into fresh folders: grid, cluster start and stop, records, Parquet, CSV and
figure included, so the overhead per run is everything the engine adds to a run, start-up spread over 16.
The scaling ratio is the 1-worker sweep's wall time over the 2-worker one's (2.0 at best on 2 free cores).
`experiments --quick` is printed beside the sum of its runs' own wall times (what one process flying them
back to back would need for the flights alone).
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from planner_controller.flight import runtime
from planner_controller.scenario import from_data
from planner_controller.studies import experiments, sweep
from plant_fmu import build

SPEEDS = "0.6:2.0:0.2"  # m/s: 8 speeds
KINDS = "asr,pd"
HOP = """\
name = "bench-hop"
[environment]
shape = [4, 3, 2]
[route]
cells = [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
[controller]
kind = "asr"
[plant]
fmu = "{fmu}"
[run]
duration = 15.0
hold = 0.5
"""


def serial(path: Path, points: list[sweep.Point], out: Path, fmu: Path) -> float:
    """Wall time (s) of the points flown one after the other against one plant process."""
    process = runtime.PlantProcess(fmu, "lockstep")
    started = time.monotonic()
    address = process.start()
    try:
        for p in points:
            runtime.run_route(from_data(path, p.text, p.data), out, mode="lockstep", plant=address, figures=False)
    finally:
        process.stop()
    return time.monotonic() - started


def main() -> dict[str, float]:
    fmu = build.build("double_integrator")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        path = root / "hop.toml"
        path.write_text(HOP.format(fmu=fmu))
        settings = [sweep.parse_setting(f"vehicle.v_max={SPEEDS}"), sweep.parse_setting(f"controller.kind={KINDS}")]
        points = sweep.grid(path, settings)
        n = len(points)
        base = serial(path, points, root / "serial", fmu)
        walls = {}
        for workers in (1, 2):
            result = sweep.run_sweep(path, settings, root / f"sweep-{workers}", workers=workers)
            assert result.flown == n, result
            walls[workers] = result.wall_time_s
        started = time.monotonic()
        quick = experiments.run_experiments(root / "experiments", experiments.QUICK, workers=2)
        quick_wall = time.monotonic() - started
        flights = sum(json.loads(p.read_text())["wall_time_s"] for p in quick.folder.rglob("metrics.json"))
    print(f"sweep of {n} lockstep runs (double-integrator FMU, 3-cell route), runs/s:")
    print(f"  serial loop, one plant, no engine (baseline)   {n / base:6.2f}   ({base:.1f} s)")
    for workers, wall in walls.items():
        print(f"  sweep on the engine, {workers} local worker(s)       {n / wall:6.2f}   ({wall:.1f} s, "
              f"{(wall - base) / n * 1000:+.0f} ms per run against the baseline)")
    print(f"  scaling 1 -> 2 workers: {walls[1] / walls[2]:.2f}x (2.00x at best on 2 free cores)")
    print(f"experiments --quick, 2 workers: {quick_wall:.1f} s for {quick.results['run_count']} runs "
          f"(the runs' own wall times add up to {flights:.1f} s)")
    return {"serial_runs_per_s": n / base, "runs_per_s_1": n / walls[1], "runs_per_s_2": n / walls[2],
            "scaling": walls[1] / walls[2], "experiments_quick_s": quick_wall}


if __name__ == "__main__":
    main()
