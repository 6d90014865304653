"""The local plan resolver: plan on a refined grid when the coarse window has no route (thesis section 5.3).

Sources: thesis section 5.3 (figures 13 and 14) and section 5.4 (Algorithm 2: slow flight mode while a
route cell is high resolution).

When the coarse local step finds no reachable target, or none whose score reaches the known cost-to-go
J(c, p) (receding_horizon.py: a fine region in the window lies on the shortest path, which the coarse window
cannot fly), and a fine-resolution region lies in the sensing window, every coarse cell of the window is
split into R^3 fine cells, R the least common multiple of the refinements of the regions there (2, 3 or
6). A fine cell is free when its coarse cell is free, or when its coarse cell is a fine region and the
fine cell is not one of that region's fine obstacles. The same goals as the coarse step
(receding_horizon.goals) are then scored with fine local distances, counted in coarse cells (fine steps /
R), plus the same cost-to-go d, and the route runs to the first fine cell of the chosen coarse target.

Speed contract: a FineRoute is flown with the same vector fields on cells of size h/R, at the vehicle's
slow speed (the scenario's `slow_speed`): the tracking-error bound 2*v_max/k scales with the speed and must
fit the finer cells (thesis sections 2.5 and 5.3). Switching back: the target is a free coarse cell and the
fine route ends inside it, so once the vehicle's coarse cell is the target, it is out of the fine region and
the receding horizon resumes at normal speed (`FineRoute.ends_in`). The mode itself is the planner's (modes.py):
this module only decides (`fine_route`, `FineRoute.ends_in`) and keeps no state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product as cartesian

from planner_controller.grid import Cell, coarse_of, fine_cells_of
from planner_controller.planning.environment import Environment, LocalRequest
from planner_controller.planning.product import Product, ProductState
from planner_controller.planning.receding_horizon import (
    Choice,
    LocalPlan,
    TargetKind,
    Window,
    choose,
    goals,
    trace,
    window_search,
)


@dataclass(frozen=True)
class FineRoute:
    """A route of fine cells out of a fine region; fly it at the slow speed (module docstring)."""

    cells: tuple[Cell, ...]  # face-adjacent fine cells on the grid refined by `refinement`
    refinement: int  # R: fine cells per coarse cell edge
    cell_size: float  # m, h / R
    target: Cell  # the coarse target cell; the route ends in its first fine cell
    choice: Choice  # the goal chosen, as the coarse step would report it

    def ends_in(self, cell: Cell) -> bool:
        """Whether the vehicle in coarse cell `cell` has flown the route: it is in the coarse target (the guard of
        the switch back to the receding horizon)."""
        return cell == self.target

    def coarse_cells(self) -> tuple[Cell, ...]:
        """The coarse cells the route passes, in order, without repeats."""
        out: list[Cell] = []
        for f in self.cells:
            c = coarse_of(f, self.refinement)
            if not out or out[-1] != c:
                out.append(c)
        return tuple(out)


def refinement_near(env: Environment, window: Window) -> int | None:
    """R for a window: the lcm of the refinements of the fine regions in it, or None if it has none."""
    rs = {region.refinement for region in env.fine_regions if window.contains(region.cell)}
    return math.lcm(*rs) if rs else None


def _fine_free(env: Environment, window: Window, refinement: int) -> frozenset[Cell]:
    """The free fine cells of the window refined by R."""
    free: set[Cell] = set()
    ranges = (range(a, b + 1) for a, b in zip(window.lo, window.hi, strict=True))
    for cell in cartesian(*ranges):
        if env.is_free(cell):
            free.update(fine_cells_of(cell, refinement))
            continue
        region = env.fine_region(cell)
        if region is None:
            continue
        scale = refinement // region.refinement
        for f in fine_cells_of(cell, refinement):
            local = tuple((x - c * refinement) // scale for x, c in zip(f, cell, strict=True))
            if local not in region.obstacles:
                free.add(f)
    return frozenset(free)


def resolve(
    env: Environment,
    product: Product,
    p: ProductState,
    cell: Cell,
    position: Sequence[float],
    sensor_range: int,
    local_requests: Sequence[LocalRequest] = (),
    enabled: frozenset[str] = frozenset(),
) -> FineRoute | None:
    """A fine route toward the receding horizon's goals from the vehicle at `position` (m) in coarse cell
    `cell`, or None when no fine region lies in the window, or the refined grid's best route crosses none."""
    window = Window.around(env, cell, sensor_range)
    r = refinement_near(env, window)
    if r is None:
        return None
    g = goals(env, product, p, window, window.free_cells(env), local_requests, enabled)
    fine_size = env.cell_size / r
    # The fine cell of the vehicle, kept inside its coarse cell against rounding at a facet.
    i, j, k = (min(max(math.floor(x / fine_size), c * r), c * r + r - 1) for x, c in zip(position, cell, strict=True))
    start: Cell = (i, j, k)
    free = _fine_free(env, window, r)
    sinks = frozenset(f for c in g.sinks if c != cell for f in fine_cells_of(c, r))
    dist, parent = window_search(free, start, sinks)
    entry: dict[Cell, Cell] = {}
    for f in sorted(dist, key=lambda f: (dist[f], f)):
        entry.setdefault(coarse_of(f, r), f)
    choice = choose(g, {c: dist[f] / r for c, f in entry.items()}, product.ts.fields)
    if choice.kind in (TargetKind.NONE, TargetKind.HOLD) or choice.target is None:
        return None
    route = FineRoute(trace(parent, start, entry[choice.target]), r, fine_size, choice.target, choice)
    if not any(env.fine_region(c) is not None for c in route.coarse_cells()):
        return None  # a route that crosses no fine region is the coarse step's
    return route


def short_of_cost_to_go(plan: LocalPlan) -> bool:
    """Whether the window found no target, or only ones scored above the known cost-to-go J(c, p): something
    d does not know (a fine region, a sensed local request) lies on the shortest way."""
    if plan.kind in (TargetKind.LOCAL_REQUEST, TargetKind.HOLD):
        return False
    return plan.kind is TargetKind.NONE or plan.choice.cost > plan.choice.cost_to_go


def fine_route(
    env: Environment,
    product: Product,
    p: ProductState,
    cell: Cell,
    position: Sequence[float],
    sensor_range: int,
    plan: LocalPlan,
    local_requests: Sequence[LocalRequest] = (),
    enabled: frozenset[str] = frozenset(),
) -> FineRoute | None:
    """The fine route to fly instead of the coarse `plan` made in `cell` (the guard of the switch to fine
    resolution): when the plan is short of the cost-to-go, the route of `resolve` if it scores below the
    plan; otherwise None. A pure function of its arguments."""
    if not short_of_cost_to_go(plan):
        return None
    fine = resolve(env, product, p, cell, position, sensor_range, local_requests, enabled)
    if fine is None or not fine.choice.cost < plan.choice.cost:
        return None
    return fine
