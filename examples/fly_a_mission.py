"""Fly a mission built in Python, look at its run, and fly it again faster: the public API end to end.

    python examples/fly_a_mission.py [--fmu PATH] [--out DIR]

The same lines work in a notebook (`run.plot()` then shows the figure). The tests run this script, so it
stays in step with the API.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import planner_controller as pc

REPO = Path(__file__).resolve().parent.parent

# A 6 x 4 x 2 grid of 1 m cells with a wall, two global requests and one local request: visit photo, then
# upload, once; serve the local request "assist" when it is in sensor range. docs/scenarios.md has every key.
MISSION = {
    "name": "example-mission",
    "environment": {"shape": [6, 4, 2], "obstacle_boxes": [{"lo": [2, 1, 0], "hi": [2, 3, 1]}]},
    "mission": {"formula": "F (photo & F upload)", "cycles": 1, "sensor_range": 2},
    "requests": {"global": {"photo": [[0, 3, 0]], "upload": [[5, 3, 1]]},
                 "local": [{"name": "assist", "cell": [3, 0, 0], "appear": 5.0, "priority": 1}]},
    "vehicle": {"start": [0, 0, 0], "v_max": 0.6},
    "controller": {"kind": "asr", "k": 1.0},
    "run": {"duration": 90.0, "mode": "lockstep"},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu", type=Path, default=REPO / "build" / "fmu" / "quadrotor.fmu",
                        help="the plant FMU (default: this repo's quadrotor; `make fmu` builds it)")
    parser.add_argument("--out", type=Path, default=Path("runs"), help="where run folders go (runs/)")
    args = parser.parse_args()

    scenario = pc.load_scenario(MISSION)
    run = pc.fly(scenario, fmu=args.fmu, out=args.out)
    print(f"{run.folder}: {run.status.value}, {run.metrics['ticks']} ticks, "
          f"max |r - z| = {run.trace['error'].max():.3f} m (bound {run.metrics['bound_m']:.2f} m)")
    served = [e["name"] for e in run.events if e["event"] == "served"]
    print(f"  local requests served: {', '.join(served) or 'none'}; recording: {run.recording}")

    faster = pc.fly(pc.load_scenario(MISSION, overrides={"vehicle.v_max": 1.0}), fmu=args.fmu, out=args.out,
                    recording=False, figures=False)
    print(f"at v_max = 1.0 m/s: {faster.status.value} in {faster.metrics['sim_time_s']:.1f} s of simulated time "
          f"(was {run.metrics['sim_time_s']:.1f} s)")
    run.plot("trajectory_xy", args.out / "example_trajectory_xy.png")


if __name__ == "__main__":
    main()
