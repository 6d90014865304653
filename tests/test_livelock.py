"""Live-lock detection and the global A* fallback (thesis figures 7/8 and section 5.4)."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from planner_controller.environment import Box, Environment, manhattan
from planner_controller.livelock import (
    LivelockDetector,
    LivelockParams,
    LivelockReason,
    LivelockSupervisor,
    global_route,
)
from planner_controller.product import build_product
from planner_controller.receding_horizon import Choice, LocalPlan, PlannerMode, TargetKind, local_step

# The trap: a cup opening west, its bottom at x = 10, the goal east of it. With a sensing range of 3 the
# best boundary cell seen from (6, 7) lies in the cup, and from (7, 7) the best one lies behind: the
# local step alone moves back and forth (thesis figures 7 and 8).
GOAL = (16, 7, 0)
START = (2, 7, 0)
CUP = [Box((10, 3, 0), (10, 11, 0)), Box((4, 3, 0), (10, 3, 0)), Box((4, 11, 0), (10, 11, 0))]
TRAP = Environment((20, 15, 1), obstacle_boxes=CUP, global_requests={"goal": [GOAL]})
RANGE = 3


def fly(env: Environment, supervisor: LivelockSupervisor | None, steps: int = 80):
    """Move one cell per replan along the current route, as the planner thread would; returns the cells
    visited, whether the goal was reached, and the mode switches."""
    product = build_product(env, START, "F goal")
    p = product.initial_state()
    cell = START
    visited = [cell]
    switches = []
    for _ in range(steps):
        if supervisor is not None and supervisor.mode is PlannerMode.GLOBAL_FALLBACK:
            switch = supervisor.on_cell(cell)
            if switch:
                switches.append(switch)
        if supervisor is not None and supervisor.mode is PlannerMode.GLOBAL_FALLBACK:
            route = supervisor.route_from(cell)
        else:
            plan = local_step(env, product, p, cell, RANGE)
            switch = supervisor.on_replan(cell, p, plan) if supervisor is not None else None
            if switch:
                switches.append(switch)
                route = supervisor.route_from(cell)
            else:
                route = plan.route
        assert len(route) >= 2, "stuck"
        cell = route[1]
        assert env.is_free(cell)
        visited.append(cell)
        if cell == GOAL:
            p = product.advance(p, cell)
            return visited, True, switches
    return visited, False, switches


def test_receding_horizon_alone_live_locks_in_the_trap() -> None:
    visited, reached, _ = fly(TRAP, supervisor=None)
    assert not reached
    tail = visited[-10:]
    assert set(tail) == {(6, 7, 0), (7, 7, 0)}  # back and forth between two cells


def test_fallback_gets_out_of_the_trap_and_resumes_the_receding_horizon() -> None:
    supervisor = LivelockSupervisor(TRAP)
    visited, reached, switches = fly(TRAP, supervisor)
    assert reached
    assert [(s.previous, s.mode) for s in switches] == [
        (PlannerMode.RECEDING_HORIZON, PlannerMode.GLOBAL_FALLBACK),
        (PlannerMode.GLOBAL_FALLBACK, PlannerMode.RECEDING_HORIZON),
    ]
    enter, leave = switches
    assert enter.reason == LivelockReason.REPEATED_STATE.value and enter.cell == (6, 7, 0)
    # The fallback hands back once the vehicle is closer to the goal than d* (thesis section 5.4), which is
    # outside the cup, not at the goal.
    assert leave.reason == "left_trap" and leave.cell != GOAL
    assert manhattan(leave.cell, GOAL) < manhattan((9, 7, 0), GOAL)
    assert leave.cell[0] > 10 or not (3 <= leave.cell[1] <= 11)
    shortest = TRAP.shortest_path_length(START, GOAL)
    assert len(visited) - 1 < 2 * shortest


def _plan(cost: float, target=(1, 0, 0), heading=((9, 9, 0), 1), kind=TargetKind.BOUNDARY) -> LocalPlan:
    return LocalPlan(((0, 0, 0), target), Choice(kind, target, heading, None, cost))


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


@pytest.mark.parametrize(
    ("plan", "expected"),
    [
        (_plan(1.0, kind=TargetKind.LOCAL_REQUEST, heading=None), None),  # a detour to serve: memory cleared
        (_plan(5.0, heading=((8, 8, 0), 2)), None),  # a new product successor: a new leg
        (
            LocalPlan((), Choice(TargetKind.NONE, None, ((9, 9, 0), 1), None, float("inf"))),
            LivelockReason.NO_LOCAL_ROUTE,
        ),
    ],
)
def test_detector_resets_and_no_route(plan: LocalPlan, expected) -> None:
    detector = LivelockDetector()
    p = ((0, 0, 0), 0)
    detector.observe((1, 0, 0), p, _plan(5))
    detector.observe((2, 0, 0), p, _plan(4))
    assert detector.observe((3, 0, 0), p, plan) is expected
    assert detector.observe((1, 0, 0), p, _plan(5)) is (LivelockReason.REPEATED_STATE if expected else None)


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
