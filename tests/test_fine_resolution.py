"""The local plan resolver on a refined grid (thesis section 5.3, figures 13 and 14)."""

from __future__ import annotations

from itertools import pairwise

import pytest

from planner_controller.grid import coarse_of, manhattan
from planner_controller.planning.environment import Box, Environment, FineRegion
from planner_controller.planning.fine_resolution import (
    refinement_near,
    resolve,
)
from planner_controller.planning.livelock import LivelockDetector, LivelockMemory, LivelockPolicy
from planner_controller.planning.modes import RECEDING_HORIZON, PlannerMode, RecedingHorizon, on_cell, on_replan
from planner_controller.planning.product import build_product
from planner_controller.planning.receding_horizon import TargetKind, Window, local_step

# A wall at x = 4 from y = 0 to 5; at coarse resolution the only way past is the gap at y = 6, outside the
# sensing window of the vehicle at (2, 1, 0). The goal (5, 1, 0) is inside the window, behind the wall.
START = (2, 1, 0)
GOAL = (5, 1, 0)
APERTURE = (4, 1, 0)
POSITION = (2.5, 1.5, 0.5)  # m, the centre of the start cell


def _world(aperture: FineRegion | None) -> Environment:
    walls = [Box((4, 0, 0), (4, 0, 0)), Box((4, 2, 0), (4, 5, 0))]
    return Environment(
        (9, 7, 1),
        obstacles=[] if aperture else [APERTURE],
        obstacle_boxes=walls,
        global_requests={"goal": [GOAL]},
        fine_regions=[aperture] if aperture else [],
    )


def _slot(refinement: int, free: set) -> FineRegion:
    cells = {(a, b, c) for a in range(refinement) for b in range(refinement) for c in range(refinement)}
    return FineRegion(APERTURE, refinement, frozenset(cells - free))


# At refinement 2, a slot along x through the fine cells with y = 0, z = 0 of the aperture cell.
SLOT2 = _slot(2, {(0, 0, 0), (1, 0, 0)})
SLOT3 = _slot(3, {(0, 1, 1), (1, 1, 1), (2, 1, 1)})


@pytest.mark.parametrize("region", [SLOT2, SLOT3], ids=["refinement2", "refinement3"])
def test_fine_route_through_a_cell_blocked_at_coarse_resolution(region: FineRegion) -> None:
    env = _world(region)
    product = build_product(env, START, "F goal")
    p = product.initial_state()
    coarse = local_step(env, product, p, START, 3)
    # the goal is in the window, 3 cells away through the fine region, but the coarse window can only head
    # for the gap at y = 6: its best score falls short of the known cost-to-go
    assert coarse.choice.cost_to_go == 3 and coarse.choice.cost > coarse.choice.cost_to_go
    route = resolve(env, product, p, START, POSITION, 3)
    assert route is not None
    r = region.refinement
    assert route.refinement == r and route.cell_size == pytest.approx(env.cell_size / r)
    assert route.target == GOAL and route.choice.kind is TargetKind.GLOBAL_REQUEST
    assert coarse_of(route.cells[0], r) == START and coarse_of(route.cells[-1], r) == GOAL
    assert all(manhattan(u, v) == 1 for u, v in pairwise(route.cells))
    assert route.coarse_cells() == (START, (3, 1, 0), APERTURE, GOAL)
    for f in route.cells:
        c = coarse_of(f, r)
        if c == APERTURE:
            assert tuple(x - y * r for x, y in zip(f, c, strict=True)) not in region.obstacles
        else:
            assert env.is_free(c)


def test_no_route_without_refinement() -> None:
    # The same wall with a plain obstacle in place of the fine region: the goal is still reachable (the gap
    # at y = 6), and the coarse window heads for it at the known cost-to-go; the resolver has nothing to do.
    env = _world(None)
    product = build_product(env, START, "F goal")
    p = product.initial_state()
    coarse = local_step(env, product, p, START, 3)
    assert coarse.kind is TargetKind.BOUNDARY and coarse.choice.cost == coarse.choice.cost_to_go == 5 + 3 + 5
    assert refinement_near(env, Window.around(env, START, 3)) is None
    assert resolve(env, product, p, START, POSITION, 3) is None


def test_no_route_when_the_fine_obstacles_close_the_slot() -> None:
    # Free fine cells that touch two faces, but not the two the vehicle needs: the x- face is closed.
    env = _world(_slot(2, {(1, 0, 0), (1, 1, 0)}))
    product = build_product(env, START, "F goal")
    assert resolve(env, product, product.initial_state(), START, POSITION, 3) is None


def test_mixed_refinements_use_their_least_common_multiple() -> None:
    env = Environment(
        (6, 3, 1),
        fine_regions=[SLOT2, FineRegion((4, 2, 0), 3, frozenset({(0, 0, 0)}))],
    )
    assert refinement_near(env, Window.around(env, (2, 1, 0), 2)) == 6
    assert refinement_near(env, Window.around(env, (1, 1, 0), 1)) is None


def test_the_mode_switches_to_fine_and_back_after_leaving_the_region() -> None:
    env = _world(SLOT2)
    product = build_product(env, START, "F goal")
    p = product.initial_state()
    route = resolve(env, product, p, START, POSITION, 3)
    policy, memory = LivelockPolicy(env, product), LivelockMemory(LivelockDetector())
    plan = local_step(env, product, p, START, 3, (), frozenset())
    step = on_replan(RECEDING_HORIZON, START, p, plan, route, policy, memory)
    enter = step.switch
    assert (enter.previous, enter.mode, enter.reason) == (
        PlannerMode.RECEDING_HORIZON,
        PlannerMode.FINE_RESOLUTION,
        "no_coarse_route",
    )
    switches = []
    mode = step.mode
    for c in route.coarse_cells():
        step = on_cell(mode, c, p, policy, memory)
        mode = step.mode
        switches.append(step.switch)
    assert switches[:-1] == [None, None, None]  # still fine (and slow) inside and before the region
    leave = switches[-1]
    assert (leave.previous, leave.mode, leave.cell) == (PlannerMode.FINE_RESOLUTION, PlannerMode.RECEDING_HORIZON, GOAL)
    assert mode.kind is PlannerMode.RECEDING_HORIZON and isinstance(mode, RecedingHorizon)  # no fine route held
