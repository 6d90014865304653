"""The obstacle-aware cost-to-go of the receding horizon is a navigation function (receding_horizon.py).

Checked on seeded random worlds (random obstacles, and walls that make pockets and U-shapes) against a plain
breadth-first search written here, independently of the planner: the distance fields, the least score of a
replan (= J(c, p)), the chosen boundary cell (on a shortest free path), the strict decrease of J per cell
entered, and a whole sequencing mission flown cell by cell on an optimal path.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from scipy import ndimage

from planner_controller.planning.environment import Environment
from planner_controller.planning.product import build_product
from planner_controller.planning.receding_horizon import TargetKind, Window, cost_to_go, local_step, progress_allowed

STEPS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
SEQUENCE = "F(r0 & F(r1 & F r2))"


def random_world(seed: int) -> tuple[Environment, tuple[int, int, int], np.ndarray]:
    """A grid of 8-14 cells a side and 2-4 high, 12 % random obstacles and three walls with one gap each
    (pockets and U-shapes), three requests r0, r1, r2 and a start, all in one free component."""
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(8, 15)), int(rng.integers(8, 15)), int(rng.integers(2, 5)))
    blocked = rng.random(shape) < 0.12
    for _ in range(3):
        axis = int(rng.integers(2))  # walls across x or y, floor to ceiling
        at = int(rng.integers(2, shape[axis] - 2))
        wall = [slice(None)] * 3
        wall[axis] = at
        blocked[tuple(wall)] = True
        gap = [at, at, int(rng.integers(shape[2]))]
        gap[1 - axis] = int(rng.integers(shape[1 - axis]))
        blocked[tuple(gap)] = False
    labels, _ = ndimage.label(~blocked, structure=ndimage.generate_binary_structure(3, 1))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    component = np.argwhere(labels == int(np.argmax(sizes)))
    picks = [tuple(int(x) for x in component[i]) for i in rng.choice(len(component), 4, replace=False)]
    obstacles = [tuple(int(x) for x in c) for c in np.argwhere(blocked)]
    env = Environment(shape, obstacles=obstacles, global_requests={f"r{i}": [picks[i]] for i in range(3)})
    return env, picks[3], blocked


def bfs(blocked: np.ndarray, source: tuple[int, int, int], sinks: set) -> dict:
    """Path lengths from `source` over free cells; a cell of `sinks` is reached but not left (unless it is the
    source). On the undirected grid these are also the lengths of the paths to `source`."""
    dist = {source: 0}
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        if cell in sinks and cell != source:
            continue
        for step in STEPS:
            n = tuple(c + s for c, s in zip(cell, step, strict=True))
            if all(0 <= x < m for x, m in zip(n, blocked.shape, strict=True)) and not blocked[n] and n not in dist:
                dist[n] = dist[cell] + 1
                queue.append(n)
    return dist


def optimal_sequence(blocked: np.ndarray, start, targets: list) -> int:
    """The fewest cells entered from start to visit targets[0], then targets[1], ... (BFS over cell x stage;
    crossing any cell is allowed: only the next target advances the stage)."""
    goal = len(targets)
    seen = {(start, 0)}
    queue = deque([(start, 0, 0)])
    while queue:
        cell, stage, d = queue.popleft()
        if stage == goal:
            return d
        for step in STEPS:
            n = tuple(c + s for c, s in zip(cell, step, strict=True))
            if not all(0 <= x < m for x, m in zip(n, blocked.shape, strict=True)) or blocked[n]:
                continue
            state = (n, stage + 1 if n == targets[stage] else stage)
            if state not in seen:
                seen.add(state)
                queue.append((*state, d + 1))
    raise AssertionError("the targets are connected by construction")


@pytest.mark.parametrize("seed", range(6))
def test_distance_fields_match_a_plain_breadth_first_search(seed: int) -> None:
    env, start, blocked = random_world(seed)
    product = build_product(env, start, SEQUENCE)
    sinks = set(env.global_request_cells())
    for goal in sorted(sinks):
        expected = bfs(blocked, goal, sinks)
        for cell in map(tuple, np.argwhere(~blocked)):
            cell = tuple(int(x) for x in cell)
            assert product.ts.fields.distance(cell, goal) == expected.get(cell, math.inf)


@pytest.mark.parametrize("seed", range(6))
def test_every_replan_scores_the_cost_to_go_and_descends_it(seed: int) -> None:
    env, start, blocked = random_world(seed)
    product = build_product(env, start, SEQUENCE)
    sinks = set(env.global_request_cells())
    to = {g: bfs(blocked, g, sinks) for g in sinks}
    rng = np.random.default_rng(1000 + seed)
    free = [tuple(int(x) for x in c) for c in np.argwhere(~blocked) if tuple(int(x) for x in c) not in sinks]
    checked = 0
    for index in rng.choice(len(free), size=min(40, len(free)), replace=False):
        cell = free[index]
        for p in product.states:
            allowed = [q for q in product.successors(p) if progress_allowed(product, p, q)]
            if not allowed or product.holds(p):
                continue
            j = min(to[q[0]].get(cell, math.inf) + product.energy(q) for q in allowed)
            if not math.isfinite(j):
                continue
            rng_cells = int(rng.integers(1, 4))
            plan = local_step(env, product, p, cell, rng_cells)
            assert plan.choice.cost_to_go == j == cost_to_go(product, p, cell)[0]
            assert plan.choice.cost == j  # the least score of the window is the known cost-to-go
            q = plan.product_target
            assert q in allowed
            g = q[0]
            # the target lies on a shortest free path to cell(p'), and the route is a shortest path to it
            assert len(plan.route) - 1 + to[g].get(plan.target, math.inf) == to[g][cell]
            assert len(plan.route) - 1 == bfs(blocked, cell, sinks)[plan.target]
            if plan.kind is TargetKind.BOUNDARY:
                assert Window.around(env, cell, rng_cells).is_boundary(plan.target)
            # J strictly decreases by at least one in the next cell
            nxt = plan.route[1]
            if nxt not in sinks:
                assert min(to[r[0]].get(nxt, math.inf) + product.energy(r) for r in allowed) <= j - 1
            checked += 1
    assert checked > 50


@pytest.mark.parametrize("seed", range(10))
def test_a_sequence_is_flown_on_an_optimal_path(seed: int) -> None:
    env, start, blocked = random_world(seed)
    product = build_product(env, start, SEQUENCE)
    p = product.initial_state()
    cell = start
    entered = 0
    j = cost_to_go(product, p, cell)[0]
    while not product.holds(p):
        plan = local_step(env, product, p, cell, 2)
        assert plan.kind in (TargetKind.BOUNDARY, TargetKind.GLOBAL_REQUEST)
        if plan.route == (cell,):  # a self-loop: re-read the label of the cell
            p = product.advance(p, cell)
            continue
        cell = plan.route[1]
        entered += 1
        assert entered <= blocked.size
        if cell in env.global_request_cells():
            p = product.advance(p, cell)
        else:
            after = cost_to_go(product, p, cell)[0]
            assert after <= j - 1
        j = cost_to_go(product, p, cell)[0]
    targets = [next(iter(env.global_requests[f"r{i}"])) for i in range(3)]
    assert entered == optimal_sequence(blocked, start, targets)
