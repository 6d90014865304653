"""Live-lock detection and the global A* fallback (thesis figures 7/8 and section 5.4)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from planner_controller.grid import manhattan
from planner_controller.planning.environment import Box, Environment, LocalRequest
from planner_controller.planning.livelock import (
    LivelockDetector,
    LivelockMemory,
    LivelockParams,
    LivelockPolicy,
    LivelockReason,
    global_route,
)
from planner_controller.planning.modes import RECEDING_HORIZON, GlobalFallback, PlannerMode, follow, on_cell, on_replan
from planner_controller.planning.product import build_product
from planner_controller.planning.receding_horizon import Choice, LocalPlan, TargetKind, local_step

# The trap: a cup opening west, its bottom at x = 10, the goal east of it. With a sensing range of 3 and
# the Manhattan distance as the cost-to-go, the best boundary cell seen from (6, 7) lay in the cup, and from
# (7, 7) the best one lay behind: the local step moved back and forth (thesis figures 7 and 8). On the
# obstacle-aware cost-to-go it flies around the cup on a shortest path.
GOAL = (16, 7, 0)
START = (2, 7, 0)
CUP = [Box((10, 3, 0), (10, 11, 0)), Box((4, 3, 0), (10, 3, 0)), Box((4, 11, 0), (10, 11, 0))]
TRAP = Environment((20, 15, 1), obstacle_boxes=CUP, global_requests={"goal": [GOAL]})
RANGE = 3
# What the known map cannot foresee: a wall at x = 10 with gaps at y = 1 and y = 7, and a local request the
# local specification never enables parked in the gap at y = 7, on the shortest way. Routes must not cross
# it, d does not know it: the receding horizon alone moves back and forth in front of it.
PARKED = LocalRequest("assist", (10, 7, 0), 0.0)
GAPS = [Box((10, 0, 0), (10, 0, 0)), Box((10, 2, 0), (10, 6, 0)), Box((10, 8, 0), (10, 14, 0))]
BLOCKED = Environment((20, 15, 1), obstacle_boxes=GAPS, global_requests={"goal": [GOAL]}, local_requests=[PARKED])


def fly(env: Environment, policy: LivelockPolicy | None, steps: int = 80):
    """Move one cell per replan along the current route, as the planner thread would, with the mode machine
    (modes.py) and the live-lock policy when given; returns the cells visited, whether the goal was reached,
    the mode switches and the live-lock memory."""
    product = build_product(env, START, "F goal")
    p = product.initial_state()
    cell = START
    visited = [cell]
    switches = []
    mode = RECEDING_HORIZON
    memory = LivelockMemory(LivelockDetector())
    for _ in range(steps):
        if isinstance(mode, GlobalFallback):
            step = on_cell(mode, cell, p, policy, memory)
            mode = step.mode
            if step.switch:
                switches.append(step.switch)
        if isinstance(mode, GlobalFallback):
            mode, route = follow(mode, cell, policy)
        else:
            plan = local_step(env, product, p, cell, RANGE, env.local_requests, frozenset())
            step = on_replan(mode, cell, p, plan, None, policy, memory) if policy is not None else None
            if step is not None and step.switch:
                switches.append(step.switch)
                mode, route = follow(step.mode, cell, policy)
            else:
                route = plan.route
        assert len(route) >= 2, "stuck"
        cell = route[1]
        assert env.is_free(cell) and cell not in env.request_cells() - {GOAL}
        visited.append(cell)
        if cell == GOAL:
            p = product.advance(p, cell)
            return visited, True, switches, memory
    return visited, False, switches, memory


def test_receding_horizon_alone_flies_around_the_trap_on_a_shortest_path() -> None:
    visited, reached, _, _ = fly(TRAP, policy=None)
    assert reached
    assert len(visited) - 1 == TRAP.shortest_path_length(START, GOAL)


def test_receding_horizon_alone_live_locks_in_front_of_an_unforeseen_blocker() -> None:
    visited, reached, _, _ = fly(BLOCKED, policy=None)
    assert not reached
    assert set(visited[-10:]) == {(6, 7, 0), (7, 7, 0)}  # back and forth between two cells


def test_fallback_gets_past_the_blocker_in_one_episode_and_resumes_the_receding_horizon() -> None:
    policy = LivelockPolicy(BLOCKED, build_product(BLOCKED, START, "F goal"))
    visited, reached, switches, memory = fly(BLOCKED, policy)
    assert reached
    assert [(s.previous, s.mode) for s in switches] == [
        (PlannerMode.RECEDING_HORIZON, PlannerMode.GLOBAL_FALLBACK),
        (PlannerMode.GLOBAL_FALLBACK, PlannerMode.RECEDING_HORIZON),
    ]
    assert len(switches) == 2  # the switches into and out of the fallback (the planner counts them)
    (episode,) = memory.episodes
    enter, leave = switches
    assert enter.reason == LivelockReason.REPEATED_STATE.value and enter.cell == episode.cell == (6, 7, 0)
    # The fallback hands back once the cost-to-go is strictly below its value at the detection, and the rest
    # of its route is too: past the wall, not in front of the blocker where d alone already drops.
    assert leave.reason == "left_trap" and leave.cell != GOAL and leave.cell[0] > 10
    assert BLOCKED.shortest_path_length(leave.cell, GOAL) < episode.cost_to_go == 9
    around = len(global_route(BLOCKED, START, GOAL, frozenset({PARKED.cell}))) - 1  # 26 steps, through y = 1
    assert len(visited) - 1 <= around + 4  # plus the way back and forth before the detection
def _plan(cost: float, target=(1, 0, 0), heading=((9, 9, 0), 1), kind=TargetKind.BOUNDARY) -> LocalPlan:
    return LocalPlan(((0, 0, 0), target), Choice(kind, target, heading, None, cost, cost))


def test_detector_no_progress_after_patience_replans() -> None:
    detector = LivelockDetector(LivelockParams(patience=3))
    p = ((0, 0, 0), 0)
    reasons = [detector.observe((i, 0, 0), p, _plan(cost)) for i, cost in enumerate([10, 9, 9, 9, 8, 8, 8, 8])]
    # best 10 -> 9 (stale 0), 9, 9 (stale 2), 8 resets, then 8, 8, 8 reaches patience 3.
    assert reasons == [None] * 7 + [LivelockReason.NO_PROGRESS]


def test_detector_repeated_cell_and_product_state() -> None:
    detector = LivelockDetector()
    p = ((0, 0, 0), 0)
    assert detector.observe((1, 0, 0), p, _plan(5)) is None
    assert detector.observe((1, 0, 0), p, _plan(5)) is None  # same cell again: a replan for new requests
    assert detector.observe((2, 0, 0), p, _plan(4)) is None
    assert detector.observe((1, 0, 0), p, _plan(5)) is LivelockReason.REPEATED_STATE


P0 = ((0, 0, 0), 0)


@pytest.mark.parametrize(
    ("plan", "state", "expected"),
    [
        (_plan(1.0, kind=TargetKind.LOCAL_REQUEST, heading=None), P0, None),  # a detour to serve: memory cleared
        (_plan(5.0), ((8, 8, 0), 2), None),  # a new product state: a new leg
        (_plan(5.0, heading=((8, 8, 0), 2)), P0, False),  # another heading in the same state: not a new leg
        (
            LocalPlan((), Choice(TargetKind.NONE, None, ((9, 9, 0), 1), None, float("inf"))),
            P0,
            LivelockReason.NO_LOCAL_ROUTE,
        ),
    ],
)
def test_detector_resets_and_no_route(plan: LocalPlan, state, expected) -> None:
    detector = LivelockDetector()
    detector.observe((1, 0, 0), P0, _plan(5))
    detector.observe((2, 0, 0), P0, _plan(4))
    assert detector.observe((3, 0, 0), state, plan) is (expected or None)
    # the memory of (1, 0, 0) survives unless the plan started afresh
    again = LivelockReason.REPEATED_STATE if expected is not None else None
    assert detector.observe((1, 0, 0), P0, _plan(5)) is again


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_global_route_is_shortest_and_avoids_cells(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (15, 15, 3)
    blocked = rng.random(shape) < 0.25
    blocked[0, 0, 0] = blocked[14, 14, 2] = False
    env = Environment(shape, obstacles=[tuple(int(x) for x in c) for c in np.argwhere(blocked)])
    expected = env.shortest_path_length((0, 0, 0), (14, 14, 2))
    route = global_route(env, (0, 0, 0), (14, 14, 2), frozenset())
    if expected is None:
        assert route is None
        return
    assert len(route) - 1 == expected
    assert all(env.is_free(c) for c in route) and all(manhattan(u, v) == 1 for u, v in pairwise(route))
    middle = route[len(route) // 2]
    detour = global_route(env, (0, 0, 0), (14, 14, 2), frozenset({middle}))
    assert detour is None or (middle not in detour and len(detour) >= len(route))
