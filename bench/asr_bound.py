"""The approximate-simulation bound as a property over the whole grid: |r - z| <= 2 v_max / k on the double
integrator (r'' = u_a), where it is a theorem (docs: the interface's bound), so one violation is a bug.

Every route of scenarios/routes/ at every (v_max, k) of tests/routes.py's grid, flown lockstep over the
in-process link on the double-integrator FMU; the suite flies a rotating quarter of the routes at each pair.
Printed: the runs, how many reached their goal, how many broke the bound, and the worst ratio of the tracking
error to its bound (below 1 when the theorem holds), with the wall time of the runs.

    python -m bench.asr_bound
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from plant_fmu import build
from tests.routes import BOUND_GAINS, BOUND_SPEEDS, ROUTES, with_speed


def main() -> int:
    fmu = build.build("double_integrator")
    runs = goals = violations = 0
    worst = (0.0, "")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-asr-bound-") as out:
        for v_max in BOUND_SPEEDS:
            for k in BOUND_GAINS:
                for path in ROUTES:
                    scenario = with_speed(path, v_max, "asr", k)
                    result = runtime.run_route(scenario, Path(out), fmu=fmu, figures=False, link="inproc")
                    m = result.metrics
                    runs += 1
                    goals += result.status is ExitStatus.GOAL
                    violations += bool(m["bound_violated"])
                    ratio = m["max_tracking_error_m"] / m["bound_m"]
                    if ratio > worst[0]:
                        worst = (ratio, f"{path.stem} v_max={v_max} k={k}")
    elapsed = time.perf_counter() - started
    print("asr_bound: the interface's bound on the double integrator, every route at every (v_max, k)")
    print(f"  runs {runs} ({len(ROUTES)} routes x {len(BOUND_SPEEDS)} speeds x {len(BOUND_GAINS)} gains), "
          f"goal reached {goals}, bound broken {violations} (target 0), in {elapsed:.1f} s")
    print(f"  worst |r - z| / bound: {worst[0]:.3f} ({worst[1]}; below 1 when the theorem holds)")
    return 0 if violations == 0 and goals == runs else 1


if __name__ == "__main__":
    sys.exit(main())
