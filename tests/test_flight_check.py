"""FlightRun.check, the loop's per-tick stop test: it looks a coarse cell up once while the vehicle stays in
it, and must still stop the run on the tick the vehicle leaves the grid or enters an obstacle, coarse or
fine, whatever the path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner_controller.control.controller import FixedRoute
from planner_controller.exits import ExitStatus
from planner_controller.flight.runlog import RunLog
from planner_controller.flight.runtime import FlightRun, collides
from planner_controller.scenario import load
from protocol.messages import State

FINE_AREA = Path(__file__).resolve().parent.parent / "scenarios" / "fine_area.toml"
SESSION = 0x1234_5678


def state(k: int, pos: np.ndarray) -> State:
    return State(SESSION, k, (k + 1) * 0.005, tuple(pos.tolist()), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                 (0.0, 0.0, 0.0), 9.81)


@pytest.mark.parametrize("seed", range(6))
def test_check_stops_exactly_where_the_position_collides(tmp_path, seed):
    scenario = load(FINE_AREA)
    env = scenario.environment
    log = RunLog(tmp_path)
    run = FlightRun(scenario, log, SESSION, FixedRoute(((5, 4, 2),), env.cell_size, 0.5, 1.0))
    rng = np.random.default_rng(seed)
    pos = np.array([5.5, 4.5, 2.5])
    seen = {True: 0, False: 0}
    for k in range(3000):  # a random walk with small steps (many ticks per cell) and some jumps
        if rng.random() < 0.02:
            pos = rng.uniform([-1.0, -1.0, -1.0], [13.0, 10.0, 6.0])
        elif rng.random() < 0.3:  # toward the fine slot, so that the walk crosses the fine regions
            pos = pos + rng.normal(scale=0.05, size=3) + 0.05 * (np.array([7.0, 4.5, 2.5]) - pos)
        else:
            pos = pos + rng.normal(scale=0.08, size=3)
        expected = collides(env, pos)
        status = run.check(state(k, pos))
        assert (status is ExitStatus.COLLISION) == expected, (k, pos)
        seen[expected] += 1
    log.close()
    assert seen[True] > 50 and seen[False] > 50  # both sides were visited
