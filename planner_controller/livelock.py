"""Live-lock detection for the receding horizon, and the global A* fallback out of the trap.

Sources: thesis section 3.2 (figures 7 and 8: the local step can oscillate between two plans of equal
score), section 5.4 (the fallback: record d*, follow a global A* route to the next target until the
distance to it is below d*, then resume the receding horizon). The thesis leaves the detection open; here a
live-lock is declared when, while heading for the same product successor, either

- the plan's cost-to-go (local distance + |b - cell(p')|_1 + V(p'), the receding horizon's own estimate
  of the remaining path to acceptance, in cells) has not decreased for `patience` replans, or
- the vehicle is back in a cell it already replanned in, with the same product state, or
- the local step finds no target at all inside the window.

Serving a local request is a deliberate detour: it clears the detector's memory.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from enum import Enum

from planner_controller.environment import Cell, Environment, manhattan
from planner_controller.product import PlanningError, ProductState
from planner_controller.receding_horizon import LocalPlan, ModeSwitch, PlannerMode, TargetKind


class LivelockReason(Enum):
    """Why the detector declared a live-lock (the reason code of the mode switch)."""

    NO_PROGRESS = "no_progress"
    REPEATED_STATE = "repeated_state"
    NO_LOCAL_ROUTE = "no_local_route"


@dataclass(frozen=True)
class LivelockParams:
    """Detector settings."""

    patience: int = 8  # replans without a decrease of the plan's cost-to-go before declaring a live-lock

    def __post_init__(self) -> None:
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"livelock patience must be an integer >= 1 replan, found {self.patience!r}")


@dataclass
class LivelockDetector:
    """Watches successive receding-horizon plans for a live-lock (module docstring)."""

    params: LivelockParams = field(default_factory=LivelockParams)
    _seen: set[tuple[Cell, ProductState]] = field(default_factory=set, init=False)
    _heading: ProductState | None = field(default=None, init=False)
    _best: float = field(default=math.inf, init=False)
    _stale: int = field(default=0, init=False)
    _last_cell: Cell | None = field(default=None, init=False)

    def reset(self) -> None:
        """Forget the plans seen so far."""
        self._seen.clear()
        self._heading = None
        self._best = math.inf
        self._stale = 0
        self._last_cell = None

    def observe(self, cell: Cell, p: ProductState, plan: LocalPlan) -> LivelockReason | None:
        """Record the plan made in `cell` with the product in state `p`; return a reason on a live-lock.

        A replan in the same cell as the previous one (the sensed requests changed) is not a repetition.
        """
        if plan.kind is TargetKind.LOCAL_REQUEST:
            self.reset()
            return None
        if plan.kind is TargetKind.NONE:
            return LivelockReason.NO_LOCAL_ROUTE
        if plan.product_target != self._heading:
            self.reset()
            self._heading = plan.product_target
        if cell == self._last_cell:
            return None
        self._last_cell = cell
        key = (cell, p)
        if key in self._seen:
            return LivelockReason.REPEATED_STATE
        self._seen.add(key)
        if plan.choice.cost < self._best:
            self._best = plan.choice.cost
            self._stale = 0
        else:
            self._stale += 1
            if self._stale >= self.params.patience:
                return LivelockReason.NO_PROGRESS
        return None


def global_route(env: Environment, start: Cell, goal: Cell, avoid: frozenset[Cell]) -> tuple[Cell, ...] | None:
    """A shortest route of free coarse cells from start to goal that enters no cell of `avoid` (A* with the
    Manhattan heuristic, admissible on the 6-neighbour grid), or None if there is none."""
    if not (env.is_free(start) and env.is_free(goal)):
        return None
    g: dict[Cell, int] = {start: 0}
    parent: dict[Cell, Cell] = {}
    heap = [(manhattan(start, goal), 0, start)]
    closed: set[Cell] = set()
    while heap:
        _, cost, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            route = [goal]
            while route[-1] != start:
                route.append(parent[route[-1]])
            return tuple(reversed(route))
        closed.add(cell)
        for n in env.neighbours(cell):
            if n in avoid and n != goal:
                continue
            if cost + 1 < g.get(n, math.inf):
                g[n] = cost + 1
                parent[n] = cell
                heapq.heappush(heap, (cost + 1 + manhattan(n, goal), cost + 1, n))
    return None


@dataclass(frozen=True)
class FallbackRoute:
    """The global route the vehicle follows out of a live-lock."""

    route: tuple[Cell, ...]  # face-adjacent free coarse cells, from the cell where the live-lock was found
    goal: Cell  # cell(p') of the product successor the receding horizon was heading for
    d_star: int  # cells: leave the fallback once |cell - goal|_1 < d_star (thesis section 5.4)
    reason: LivelockReason


class LivelockSupervisor:
    """The mode machine between the receding horizon and the global fallback (thesis section 5.4).

    In RECEDING_HORIZON mode, call `on_replan` with each local plan; it may switch to GLOBAL_FALLBACK. In
    GLOBAL_FALLBACK mode, call `on_cell` whenever the vehicle enters a cell and fly `route_from(cell)`;
    `on_cell` switches back once the Manhattan distance to the goal is below d* (or the goal is reached).
    The fallback does not serve local requests (as in the thesis), but its route, like the local step's,
    enters no request cell other than its goal: it avoids every global and local request cell of the
    environment. Every switch is returned as a ModeSwitch.
    """

    def __init__(self, env: Environment, params: LivelockParams | None = None) -> None:
        self._env = env
        self.detector = LivelockDetector(params or LivelockParams())
        self.mode = PlannerMode.RECEDING_HORIZON
        self.fallback: FallbackRoute | None = None
        self._avoid = env.request_cells()

    def on_replan(self, cell: Cell, p: ProductState, plan: LocalPlan) -> ModeSwitch | None:
        """Watch a receding-horizon plan; on a live-lock, plan the global route and switch to it.

        d* = min(|target - goal|_1, |cell - goal|_1): the thesis's distance from the local target to the
        next target, capped by the vehicle's own so that following the route always has to gain ground.
        """
        if self.mode is not PlannerMode.RECEDING_HORIZON:
            raise PlanningError("on_replan is for the receding-horizon mode")
        reason = self.detector.observe(cell, p, plan)
        if reason is None or plan.product_target is None:
            return None
        goal = plan.product_target[0]
        route = global_route(self._env, cell, goal, self._avoid - {goal})
        if route is None:
            return None
        local_target = cell if plan.target is None else plan.target
        d_star = min(manhattan(local_target, goal), manhattan(cell, goal))
        self.fallback = FallbackRoute(route, goal, d_star, reason)
        self.mode = PlannerMode.GLOBAL_FALLBACK
        return ModeSwitch(PlannerMode.RECEDING_HORIZON, PlannerMode.GLOBAL_FALLBACK, reason.value, cell)

    def on_cell(self, cell: Cell) -> ModeSwitch | None:
        """In the fallback, switch back to the receding horizon once out of the trap."""
        if self.fallback is None:
            return None
        dist = manhattan(cell, self.fallback.goal)
        if dist < self.fallback.d_star or cell == self.fallback.goal:
            reason = "route_done" if cell == self.fallback.goal else "left_trap"
            self.fallback = None
            self.mode = PlannerMode.RECEDING_HORIZON
            return ModeSwitch(PlannerMode.GLOBAL_FALLBACK, PlannerMode.RECEDING_HORIZON, reason, cell)
        return None

    def route_from(self, cell: Cell) -> tuple[Cell, ...]:
        """The rest of the fallback route from the vehicle's cell (replanned with A* if it left the route)."""
        if self.fallback is None:
            raise PlanningError("route_from is for the global-fallback mode")
        route = self.fallback.route
        if cell in route:
            return route[route.index(cell) :]
        replanned = global_route(self._env, cell, self.fallback.goal, self._avoid - {self.fallback.goal})
        if replanned is None:
            raise PlanningError(f"no free route from {cell} to the fallback goal {self.fallback.goal}")
        self.fallback = FallbackRoute(replanned, self.fallback.goal, self.fallback.d_star, self.fallback.reason)
        return replanned
