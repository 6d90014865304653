"""The receding-horizon local step: priorities, the progress rule, scoring, and routes that avoid obstacles."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from planner_controller.grid import manhattan
from planner_controller.planning.environment import Box, Environment, LocalRequest, UnreachableRequestError
from planner_controller.planning.product import build_product
from planner_controller.planning.receding_horizon import TargetKind, Window, local_step, progress_allowed

F8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"
BOTH = frozenset({"extinguish", "assist"})


def _open_world(local: list[LocalRequest], obstacles=()) -> tuple[Environment, object]:
    env = Environment(
        (11, 11, 1), obstacle_boxes=list(obstacles), global_requests={"goal": [(10, 10, 0)]}, local_requests=local
    )
    return env, build_product(env, (5, 5, 0), "F goal")


EXTINGUISH = LocalRequest("extinguish", (5, 8, 0), 0.0, priority=0)  # 3 cells away
ASSIST = LocalRequest("assist", (5, 6, 0), 0.0, priority=1)  # 1 cell away, on the straight way


def test_highest_priority_request_first_even_when_farther() -> None:
    env, product = _open_world([EXTINGUISH, ASSIST])
    plan = local_step(env, product, product.initial_state(), (5, 5, 0), 3, [EXTINGUISH, ASSIST], BOTH)
    assert plan.kind is TargetKind.LOCAL_REQUEST and plan.choice.local_request == EXTINGUISH
    assert plan.route[-1] == EXTINGUISH.cell
    assert ASSIST.cell not in plan.route  # other requests are never crossed
    assert len(plan.route) - 1 == 5 == plan.choice.cost  # the way around assist


@pytest.mark.parametrize(
    ("enabled", "active", "expected"),
    [
        (frozenset({"assist"}), [EXTINGUISH, ASSIST], ASSIST),  # the local spec does not enable extinguish
        (BOTH, [ASSIST], ASSIST),  # extinguish already served
        (BOTH, [LocalRequest("extinguish", (5, 9, 0), 0.0, priority=0), ASSIST], ASSIST),  # outside the window
        (frozenset(), [EXTINGUISH, ASSIST], None),  # nothing enabled: head for the global goal
    ],
)
def test_serviceable_is_sensed_and_enabled(enabled: frozenset, active: list, expected: LocalRequest | None) -> None:
    env, product = _open_world(active)
    plan = local_step(env, product, product.initial_state(), (5, 5, 0), 3, active, enabled)
    if expected is None:
        assert plan.kind is TargetKind.BOUNDARY and plan.product_target[0] == (10, 10, 0)
    else:
        assert plan.kind is TargetKind.LOCAL_REQUEST and plan.choice.local_request == expected


def test_unreachable_urgent_request_yields_to_the_next_priority() -> None:
    # extinguish in a pocket that opens at x = 9, outside the window x in [2, 8]: assist is served instead.
    fire = LocalRequest("extinguish", (8, 5, 0), 0.0, priority=0)
    walls = [Box((7, 4, 0), (7, 6, 0)), Box((8, 4, 0), (8, 4, 0)), Box((8, 6, 0), (8, 6, 0))]
    env = Environment(
        (11, 11, 1), obstacle_boxes=walls, local_requests=[fire, ASSIST], global_requests={"goal": [(0, 0, 0)]}
    )
    product = build_product(env, (5, 5, 0), "F goal")
    plan = local_step(env, product, product.initial_state(), (5, 5, 0), 3, [fire, ASSIST], BOTH)
    assert plan.choice.local_request == ASSIST


def test_nearest_cell_among_equal_priorities() -> None:
    near = LocalRequest("extinguish", (3, 5, 0), 0.0, priority=0)
    env, product = _open_world([EXTINGUISH, near])
    plan = local_step(env, product, product.initial_state(), (5, 5, 0), 3, [EXTINGUISH, near], BOTH)
    assert plan.choice.local_request == near and plan.route == ((5, 5, 0), (4, 5, 0), (3, 5, 0))


def test_boundary_target_scored_by_hand() -> None:
    # 20x5x1 strip, goal 13 cells east: boundary cells are x = 5 (the grid clips the other faces).
    env = Environment((20, 5, 1), global_requests={"goal": [(15, 2, 0)]})
    product = build_product(env, (2, 2, 0), "F goal")
    plan = local_step(env, product, product.initial_state(), (2, 2, 0), 3)
    assert plan.kind is TargetKind.BOUNDARY
    assert plan.target == (5, 2, 0) and plan.choice.cost == 3 + 10 + 0
    assert plan.route == ((2, 2, 0), (3, 2, 0), (4, 2, 0), (5, 2, 0))


def test_window_is_a_cube_in_three_dimensions() -> None:
    env = Environment((11, 11, 11), global_requests={"goal": [(5, 5, 10)]})
    product = build_product(env, (5, 5, 5), "F goal")
    window = Window.around(env, (5, 5, 5), 3)
    assert len(window.free_cells(env)) == 7**3
    plan = local_step(env, product, product.initial_state(), (5, 5, 5), 3)
    assert plan.target == (5, 5, 8) and plan.choice.cost == 3 + 2
    near = local_step(env, product, product.initial_state(), (5, 5, 7), 3)
    assert near.kind is TargetKind.GLOBAL_REQUEST and near.route[-1] == (5, 5, 10)


def test_progress_rule_refuses_a_successor_that_does_not_lower_the_energy() -> None:
    # F(a & F b): b is next to the start but visiting it first does not lower the energy, while a is
    # inside the window yet unreachable in it (the wall's gap at y = 8 is outside). The local step must
    # not fall back on b: it heads for a through the boundary cell on the way to the gap, at the known
    # cost-to-go (an inside target is scored through the boundary too).
    env = Environment(
        (12, 9, 1),
        obstacle_boxes=[Box((4, 0, 0), (4, 7, 0))],
        global_requests={"a": [(5, 4, 0)], "b": [(1, 4, 0)]},
    )
    product = build_product(env, (2, 4, 0), "F(a & F b)")
    p = product.initial_state()
    to_b = next(q for q in product.successors(p) if q[0] == (1, 4, 0))
    to_a = next(q for q in product.successors(p) if q[0] == (5, 4, 0))
    assert not progress_allowed(product, p, to_b) and progress_allowed(product, p, to_a)
    plan = local_step(env, product, p, (2, 4, 0), 3)
    assert plan.kind is TargetKind.BOUNDARY and plan.target == (2, 7, 0)
    assert plan.product_target == to_a
    # (2, 4) -> (2, 7): 3, then up to the gap (2, 8), across to (5, 8) and down to a (5, 4): 1 + 3 + 4
    assert plan.choice.cost == plan.choice.cost_to_go == 3 + 8 + product.energy(to_a)


def test_progress_rule_lets_an_accepting_state_move_on() -> None:
    # In an accepting state (V = 0) every successor has V >= V(p); the rule allows them all.
    env = Environment((10, 3, 1), global_requests={"photo": [(0, 1, 0)], "upload": [(9, 1, 0)]})
    product = build_product(env, (1, 1, 0), F8)
    at_photo = product.advance(product.initial_state(), (0, 1, 0))
    assert product.energy(at_photo) == 0
    plan = local_step(env, product, at_photo, (0, 1, 0), 3)
    assert plan.kind is TargetKind.BOUNDARY and plan.product_target[0] == (9, 1, 0)


def test_self_loop_target_is_a_hold() -> None:
    env = Environment((5, 5, 1), global_requests={"a": [(2, 2, 0)]})
    product = build_product(env, (2, 2, 0), "GF a")
    plan = local_step(env, product, product.initial_state(), (2, 2, 0), 2)
    assert plan.kind is TargetKind.GLOBAL_REQUEST and plan.route == ((2, 2, 0),)


def _random_world(seed: int) -> tuple[Environment, object]:
    rng = np.random.default_rng(seed)
    shape = (12, 12, 4)
    while True:
        blocked = rng.random(shape) < 0.2
        free = [tuple(int(x) for x in c) for c in np.argwhere(~blocked)]
        picks = [free[i] for i in rng.choice(len(free), size=7, replace=False)]
        try:
            env = Environment(
                shape,
                obstacles=[tuple(int(x) for x in c) for c in np.argwhere(blocked)],
                global_requests={f"r{i}": [picks[i]] for i in range(4)},
                local_requests=[
                    LocalRequest(n, c, 0.0, priority=i)
                    for i, (n, c) in enumerate(zip(("extinguish", "assist"), picks[4:6], strict=True))
                ],
            )
            return env, build_product(env, picks[6], "GF r0 & GF r1 & G(r2 -> X r3)")
        except UnreachableRequestError:
            continue


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_routes_never_cross_obstacles_or_other_requests(seed: int) -> None:
    env, product = _random_world(seed)
    rng = np.random.default_rng(100 + seed)
    free = [tuple(int(x) for x in c) for c in np.argwhere(~env.blocked)]
    requests = env.request_cells()
    checked = 0
    for index in rng.choice(len(free), size=25, replace=False):
        cell = free[index]
        for p in product.states:
            plan = local_step(env, product, p, cell, 2, env.local_requests, BOTH)
            if plan.kind is TargetKind.NONE:
                continue
            window = Window.around(env, cell, 2)
            route = plan.route
            assert route[0] == cell and route[-1] == plan.target
            assert all(env.is_free(c) and window.contains(c) for c in route)
            assert all(manhattan(u, v) == 1 for u, v in pairwise(route))
            assert not (set(route[1:-1]) & requests)
            if plan.kind is TargetKind.LOCAL_REQUEST:
                assert plan.target in {r.cell for r in env.local_requests}
            else:
                assert progress_allowed(product, p, plan.product_target)
                if plan.kind is TargetKind.BOUNDARY:
                    assert window.is_boundary(plan.target) and plan.target not in requests
                else:
                    assert plan.target == plan.product_target[0]
            checked += 1
    assert checked > 100


def test_a_mission_left_with_safety_only_holds() -> None:
    # G !a from an unlabelled cell: hold right there. F a & G !d once a is visited: hold next to a, never on
    # a request cell (d is next to a on the other side).
    env = Environment((5, 3, 1), global_requests={"a": [(2, 1, 0)], "d": [(3, 1, 0)]})
    product = build_product(env, (0, 1, 0), "G !a")
    plan = local_step(env, product, product.initial_state(), (0, 1, 0), 2)
    assert plan.kind is TargetKind.HOLD and plan.route == ((0, 1, 0),) and plan.choice.cost == 0
    product = build_product(env, (0, 1, 0), "F a & G !d")
    p = product.initial_state()
    assert not product.holds(p) and local_step(env, product, p, (0, 1, 0), 2).kind is TargetKind.GLOBAL_REQUEST
    at_a = product.advance(p, (2, 1, 0))
    assert product.holds(at_a)
    plan = local_step(env, product, at_a, (2, 1, 0), 2)
    assert plan.kind is TargetKind.HOLD and len(plan.route) == 2
    assert plan.target in {(1, 1, 0), (2, 0, 0), (2, 2, 0)} and not env.labels(plan.target)
