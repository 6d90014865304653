"""Live-lock detection for the receding horizon, and the global A* fallback out of the trap.

Sources: thesis section 3.2 (figures 7 and 8: the local step can oscillate between two plans of equal
score), section 5.4 (the fallback: follow a global A* route to the next target until the vehicle has gained
ground, then resume the receding horizon).

On the obstacle-aware cost-to-go J(c, p) (receding_horizon.py) the local step cannot live-lock in a static
known world: J drops by at least one per cell entered. What d does not know can still trap it: a sensed
local request is a cell the window must not cross (a sink), and a fine-resolution region is blocked at
coarse resolution. The detector watches J in one product state (a visit or a served local request starts
afresh) and declares a live-lock when

- J has not reached a new low for `patience` replans, or
- the vehicle is back in a cell it already replanned in, with the same product state, or
- the local step finds no target at all inside the window.

An *episode* starts at a detection. With the fallback, the vehicle flies a global A* route toward the
successor that achieves J, and the episode ends, back to the receding horizon, only once J is strictly
below the lowest value it had reached before the detection (at most its value in the detection cell), or
the route's goal is reached. J is a non-negative integer and every episode ends at a new low, so a
product state has at most J episodes: the fallback cannot ping-pong with the receding horizon. Without
the fallback an episode ends the same way, when the receding horizon itself beats that value; until then
the detector's further alarms belong to the same episode and are not counted again.

`LivelockPolicy` makes these decisions without state of its own: what it remembers between replans (the
detector's history, the open episode, the episodes) is a `LivelockMemory` the planner owns and passes in,
and the mode is the planner's (modes.py).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from enum import Enum

from planner_controller.grid import Cell, manhattan
from planner_controller.planning.environment import Environment
from planner_controller.planning.mission import DEFAULT_PATIENCE
from planner_controller.planning.product import PlanningError, Product, ProductState
from planner_controller.planning.receding_horizon import LocalPlan, TargetKind, cost_to_go


class LivelockReason(Enum):
    """Why the detector declared a live-lock (the reason code of the mode switch)."""

    NO_PROGRESS = "no_progress"
    REPEATED_STATE = "repeated_state"
    NO_LOCAL_ROUTE = "no_local_route"


@dataclass(frozen=True)
class LivelockParams:
    """Detector settings."""

    patience: int = DEFAULT_PATIENCE  # replans without a decrease of the plan's cost-to-go before declaring a live-lock

    def __post_init__(self) -> None:
        if isinstance(self.patience, bool) or not isinstance(self.patience, int) or self.patience < 1:
            raise ValueError(f"livelock patience must be an integer >= 1 replan, found {self.patience!r}")


@dataclass
class LivelockDetector:
    """Watches successive receding-horizon plans for a live-lock (module docstring)."""

    params: LivelockParams = field(default_factory=LivelockParams)
    _seen: set[tuple[Cell, ProductState]] = field(default_factory=set, init=False)
    _state: ProductState | None = field(default=None, init=False)
    _best: float = field(default=math.inf, init=False)
    _stale: int = field(default=0, init=False)
    _last_cell: Cell | None = field(default=None, init=False)

    @property
    def best(self) -> float:
        """The lowest cost-to-go J seen since the last reset (cells)."""
        return self._best

    def reset(self) -> None:
        """Forget the plans seen so far (a new product state, or a local request served)."""
        self.resume(math.inf)
        self._state = None

    def resume(self, best: float) -> None:
        """Start watching afresh after a fallback episode that ended with the cost-to-go `best` (cells)."""
        self._seen.clear()
        self._best = best
        self._stale = 0
        self._last_cell = None

    def observe(self, cell: Cell, p: ProductState, plan: LocalPlan) -> LivelockReason | None:
        """Record the plan made in `cell` with the product in state `p`; return a reason on a live-lock.

        A replan in the same cell as the previous one (the sensed requests changed) is not a repetition.
        """
        if plan.kind in (TargetKind.LOCAL_REQUEST, TargetKind.HOLD):
            self.reset()
            return None
        if p != self._state:
            self.reset()
            self._state = p
        if plan.kind is TargetKind.NONE:
            return LivelockReason.NO_LOCAL_ROUTE
        if cell == self._last_cell:
            return None
        self._last_cell = cell
        key = (cell, p)
        if key in self._seen:
            return LivelockReason.REPEATED_STATE
        self._seen.add(key)
        if plan.choice.cost_to_go < self._best:
            self._best = plan.choice.cost_to_go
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
class Episode:
    """One detected live-lock (module docstring), for the run's record."""

    cell: Cell  # where it was detected
    product_state: ProductState
    reason: LivelockReason
    cost_to_go: float  # cells: the value J must go strictly below to end the episode


@dataclass(frozen=True)
class FallbackRoute:
    """The global route the vehicle follows out of a live-lock."""

    route: tuple[Cell, ...]  # face-adjacent free coarse cells, from the cell where the live-lock was found
    target: ProductState  # the product successor p' that achieves the cost-to-go at the detection
    episode: Episode

    @property
    def goal(self) -> Cell:
        """cell(p'), where the route ends."""
        return self.target[0]

    def remaining(self, cell: Cell) -> int:
        """Route steps left from `cell`, a cell of the route."""
        return len(self.route) - 1 - self.route.index(cell)


@dataclass
class LivelockMemory:
    """What live-lock detection remembers between replans: the detector's history and the episodes. The planner
    owns it and passes it to `LivelockPolicy`, which keeps nothing of its own."""

    detector: LivelockDetector
    open: Episode | None = None  # the episode whose cost-to-go has not been beaten yet
    episodes: list[Episode] = field(default_factory=list)  # every episode detected, oldest first

    def resume(self, best: float) -> None:
        """A fallback episode ended with the cost-to-go `best` (cells): the detector watches afresh from there."""
        self.open = None
        self.detector.resume(best)

    def forget(self) -> None:
        """A visit or a served request: what the detector saw belongs to the previous leg."""
        self.detector.reset()


@dataclass(frozen=True)
class FallbackExit:
    """Why the fallback hands back to the receding horizon, and the cost-to-go J there (cells)."""

    reason: str  # "route_done" (the goal reached) or "left_trap"
    cost_to_go: float


@dataclass(frozen=True)
class LivelockPolicy:
    """The decisions between the receding horizon and the global fallback (thesis section 5.4), stateless:
    every answer depends only on the arguments and on the fixed world (the environment, the product and
    whether the fallback is on). The mode itself is the planner's (modes.py).

    `watch` sees each receding-horizon plan; it may start an episode and give a fallback route (only when
    `fallback` is on). `leave` says when the fallback ends: once the cost-to-go is strictly below the
    episode's value (or the goal is reached). The fallback does not serve local requests (as in the
    thesis), but its route, like the local step's, enters no request cell other than its goal: it avoids
    every global and local request cell of the environment.
    """

    env: Environment
    product: Product
    fallback: bool = True
    avoid: frozenset[Cell] = field(init=False, repr=False, compare=False)  # the request cells

    def __post_init__(self) -> None:
        object.__setattr__(self, "avoid", self.env.request_cells())

    def watch(self, memory: LivelockMemory, cell: Cell, p: ProductState,
              plan: LocalPlan) -> tuple[Episode | None, FallbackRoute | None]:
        """Watch a receding-horizon plan, updating `memory`. Returns the episode it starts, if any, and the
        fallback route to switch to, if one is taken."""
        open_ = memory.open
        if open_ is not None and (p != open_.product_state or plan.kind is TargetKind.LOCAL_REQUEST
                                  or plan.choice.cost_to_go < open_.cost_to_go):
            memory.open = None
        reason = memory.detector.observe(cell, p, plan)
        if reason is None or memory.open is not None:
            return None, None
        episode = Episode(cell, p, reason, min(memory.detector.best, plan.choice.cost_to_go))
        memory.episodes.append(episode)
        memory.open = episode
        if not self.fallback:
            return episode, None
        _, heading = cost_to_go(self.product, p, cell)
        if heading is None:
            return episode, None
        route = global_route(self.env, cell, heading[0], self.avoid - {heading[0]})
        if route is None:
            return episode, None
        return episode, FallbackRoute(route, heading, episode)

    def leave(self, fallback: FallbackRoute, cell: Cell, p: ProductState) -> FallbackExit | None:
        """Whether the fallback ends with the vehicle in `cell`: once the goal is reached, or once the cost of the
        rest of the route, steps + V(p'), is strictly below the episode's value: then so is the cost-to-go
        J(cell, p) <= d(cell, cell(p')) + V(p'), and the receding horizon resumes from a cell that what trapped
        it (unknown to d) no longer separates from the goal."""
        j, _ = cost_to_go(self.product, p, cell)
        ahead = fallback.remaining(cell) + self.product.energy(fallback.target) if cell in fallback.route else math.inf
        if cell != fallback.goal and not (j < fallback.episode.cost_to_go and ahead < fallback.episode.cost_to_go):
            return None
        return FallbackExit("route_done" if cell == fallback.goal else "left_trap", j)

    def follow(self, fallback: FallbackRoute, cell: Cell) -> tuple[FallbackRoute, tuple[Cell, ...]]:
        """The fallback to follow from the vehicle's cell (replanned with A* if it left the route), and the
        rest of its route from there."""
        route = fallback.route
        if cell in route:
            return fallback, route[route.index(cell) :]
        replanned = global_route(self.env, cell, fallback.goal, self.avoid - {fallback.goal})
        if replanned is None:
            raise PlanningError(f"no free route from {cell} to the fallback goal {fallback.goal}")
        return FallbackRoute(replanned, fallback.target, fallback.episode), replanned
