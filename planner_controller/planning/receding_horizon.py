"""The receding-horizon local step of Ulusoy & Belta (IJRR 2014), in 3D, on an obstacle-aware cost-to-go.

Sources: thesis section 3.2 and figure 6; Ulusoy & Belta 2014 (algorithm "local planning"); `shared/MATH.md`,
"Planning", "Local step".

At every replan, with the vehicle in cell c and the product automaton in state p:

1. Sensing window: the free cells of the cube of side 2*range + 1 centred on c (clipped to the grid). Its
   *boundary* is the part of the window on the faces of that cube.
2. Serviceable local requests: the sensed ones (cell in the window) whose name the local specification
   enables. If some are reachable, the target is the nearest cell among those of the highest priority
   (lowest number).
3. Otherwise, when p accepts by holding (product.py: only a safety obligation is left), the target is the
   nearest window cell without a request, and the vehicle holds there (kind HOLD).
4. Otherwise, for each successor p' of p allowed by the progress rule (V(p') < V(p), unless V(p) = 0):
   cell(p') itself when the window reaches it, scored local(c, cell(p')) + V(p') (a self-loop of c's own
   request cell counts its weight in T, 1); and every boundary cell b, scored local(c, b) +
   d(b, cell(p')) + V(p'). The least score wins.
5. Routes avoid every request cell but their own target: request cells are entered only as a target, so
   one breadth-first search per replan, with the request cells as sinks, gives every local distance.

d(x, g) is the length of a shortest free path from x to the request cell g in the known environment that
enters no other global request cell: the same sinks as the weights of the transition system (a grid path
a -> b that crosses the request cell c is the path a -> c -> b of T), so the product T ⊗ B plans on the same
paths as the product of the free grid with the automaton. It is one distance field per global request cell,
computed offline (`TransitionSystem.fields`).

Why the local step cannot live-lock in a static known world. Let J(c, p) = min over allowed p' of
d(c, cell(p')) + V(p'), the known cost-to-go (`cost_to_go`), and assume no sensed local request and no
fine-resolution region in the window (both are unknown to d: they are what the fallback and the fine
resolver are for). (i) Every score is >= J(c, p): a window path is a free path, so local(c, x) >= d(c, x),
and d(c, b) + d(b, g) >= d(c, g) because b carries no request (a path through b is a path to g).
(ii) The least score equals J(c, p): take a shortest path from c to g = cell(p'). If it stays in the
window, local(c, g) is its length. If it leaves the window, the cell before it first leaves is a boundary
cell b (a step changes one coordinate by one, and the clipped faces are the grid's, which no path
crosses), its prefix lies in the window and enters no request cell, so local(c, b) + d(b, g) = d(c, g).
(iii) J strictly decreases by >= 1 per cell entered: the route runs along a shortest window path to the
chosen target x with local(c, x) + d(x, g) = d(c, g) (d(g, g) = 0), so its next cell c1 has
d(c1, g) <= d(c, g) - 1, and J(c1, p) <= J(c, p) - 1. J is a non-negative integer, so within J(c, p)
cells the vehicle enters cell(p'), and the product advances to p' with V(p') < V(p) unless p is
accepting (the progress rule): V reaches 0, an accepting or a holding state, in finitely many visits, and
from an accepting state again, so the run is accepting. Ties are broken by (score, kind, cell, Büchi
state), which makes every replan deterministic.

The result is a route for the controller: face-adjacent free cells from c to the target (just [c] when the
target is c: a hold, or a product self-loop that re-reads c's label).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from planner_controller.grid import FACE_STEPS, Cell, add
from planner_controller.planning.environment import Environment, GoalFields, LocalRequest
from planner_controller.planning.product import SELF_LOOP, Product, ProductState


class TargetKind(Enum):
    """What a local plan heads for."""

    LOCAL_REQUEST = "local_request"  # a serviceable local request
    GLOBAL_REQUEST = "global_request"  # cell(p') of a product successor, inside the window
    BOUNDARY = "boundary"  # a boundary cell on the way to cell(p')
    HOLD = "hold"  # a cell without a request to stay in: the mission accepts by holding
    NONE = "none"  # no target is reachable inside the window


@dataclass(frozen=True)
class Window:
    """The sensing cube of side 2*sensor_range + 1 centred on a cell, clipped to the grid."""

    center: Cell
    sensor_range: int  # cells
    lo: Cell  # lowest corner inside the grid
    hi: Cell  # highest corner inside the grid, inclusive

    @classmethod
    def around(cls, env: Environment, center: Cell, sensor_range: int) -> Window:
        if isinstance(sensor_range, bool) or not isinstance(sensor_range, int) or sensor_range < 1:
            raise ValueError(f"sensor range must be an integer >= 1 cell, found {sensor_range!r}")
        (i, j, k), (nx, ny, nz), r = center, env.shape, sensor_range
        lo = (max(0, i - r), max(0, j - r), max(0, k - r))
        hi = (min(nx - 1, i + r), min(ny - 1, j + r), min(nz - 1, k + r))
        return cls(center, sensor_range, lo, hi)

    def contains(self, cell: Cell) -> bool:
        return all(a <= c <= b for a, c, b in zip(self.lo, cell, self.hi, strict=True))

    def is_boundary(self, cell: Cell) -> bool:
        """Whether the cell lies on a face of the (unclipped) sensing cube."""
        return any(abs(c - m) == self.sensor_range for c, m in zip(cell, self.center, strict=True))

    def free_cells(self, env: Environment) -> frozenset[Cell]:
        """The free coarse cells of the window."""
        lo, hi = self.lo, self.hi
        sub = env.blocked[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1]
        return frozenset((int(i) + lo[0], int(j) + lo[1], int(k) + lo[2]) for i, j, k in np.argwhere(~sub))


@dataclass(frozen=True)
class Goals:
    """What the local step may aim at in one replan, before any distance is known.

    Shared by the coarse local step and the fine-resolution resolver, which score them with their own
    local distances and the same cost-to-go d.
    """

    local: tuple[tuple[LocalRequest, ...], ...]  # serviceable local requests, by priority level (urgent first)
    successors: tuple[tuple[ProductState, float], ...]  # allowed successors p' and V(p'), sorted
    hold: bool  # p accepts by holding: stay in a cell without a request
    boundary: tuple[Cell, ...]  # free boundary cells that carry no request, sorted
    sinks: frozenset[Cell]  # request cells in the window: entered only as a target
    cost_to_go: float  # cells: J(c, p), the known cost-to-go from the window's centre (inf: none)
    heading: ProductState | None  # the allowed successor that achieves J(c, p)


@dataclass(frozen=True)
class Choice:
    """The selected target of a replan."""

    kind: TargetKind
    target: Cell | None  # the coarse cell to reach (None for NONE)
    product_target: ProductState | None  # p' the plan heads for (for NONE: the one that achieves J(c, p))
    local_request: LocalRequest | None
    cost: float  # cells: the score of the target (local distance for a local request or a hold), inf for NONE
    cost_to_go: float = math.inf  # cells: J(c, p) of the replan's cell (module docstring)


@dataclass(frozen=True)
class LocalPlan:
    """A route from the vehicle's cell to the chosen target, and what that target is."""

    route: tuple[Cell, ...]  # face-adjacent free cells, route[0] = the current cell; () for NONE
    choice: Choice

    @property
    def kind(self) -> TargetKind:
        return self.choice.kind

    @property
    def target(self) -> Cell | None:
        return self.choice.target

    @property
    def product_target(self) -> ProductState | None:
        return self.choice.product_target


def progress_allowed(product: Product, p: ProductState, q: ProductState) -> bool:
    """The progress rule of Ulusoy & Belta: V(q) < V(p), unless V(p) = 0 (p accepting)."""
    vp, vq = product.energy(p), product.energy(q)
    return math.isfinite(vq) and (vp == 0 or vq < vp)


def allowed_successors(product: Product, p: ProductState) -> tuple[tuple[ProductState, float], ...]:
    """The successors p' of p that the progress rule allows, with V(p'), sorted."""
    return tuple((q, product.energy(q)) for q in product.successors(p) if progress_allowed(product, p, q))


def cost_to_go(product: Product, p: ProductState, cell: Cell) -> tuple[float, ProductState | None]:
    """J(cell, p) = min over allowed p' of d(cell, cell(p')) + V(p') (cells), and the p' that achieves it
    (ties: the smallest state); (inf, None) when no allowed successor is reachable. 0 when p accepts by
    holding."""
    if product.holds(p):
        return 0.0, None
    fields = product.ts.fields
    scored = [(_steps_to(fields.distance(cell, q[0])) + v, q) for q, v in allowed_successors(product, p)]
    best = min(scored, default=(math.inf, None))
    return (best[0], best[1]) if math.isfinite(best[0]) else (math.inf, None)


def _steps_to(distance: float) -> float:
    """The steps a product transition takes for a path of `distance` cells: 0 means the self-loop of the
    vehicle's own request cell, which T weighs SELF_LOOP."""
    return distance if distance > 0 else SELF_LOOP


def goals(
    env: Environment,
    product: Product,
    p: ProductState,
    window: Window,
    free: frozenset[Cell],
    local_requests: Sequence[LocalRequest],
    enabled: frozenset[str],
) -> Goals:
    """The candidate targets of one replan (steps 1-4 of the module docstring, without local distances).

    `free` are the window's free cells; `local_requests` are the requests active and not yet served;
    `enabled` is the local specification's enabled set.
    """
    sensed = [r for r in local_requests if window.contains(r.cell)]
    serviceable = sorted((r for r in sensed if r.name in enabled), key=lambda r: (r.priority, r.cell))
    levels: dict[int, list[LocalRequest]] = {}
    for r in serviceable:
        levels.setdefault(r.priority, []).append(r)
    sinks = frozenset(c for c in env.global_request_cells() if window.contains(c)) | {r.cell for r in sensed}
    boundary = tuple(sorted(c for c in free if window.is_boundary(c) and c not in sinks))
    known, heading = cost_to_go(product, p, window.center)
    return Goals(tuple(tuple(v) for _, v in sorted(levels.items())), allowed_successors(product, p),
                 product.holds(p), boundary, sinks, known, heading)


def choose(goals: Goals, distance: Mapping[Cell, float], fields: GoalFields) -> Choice:
    """Select the target from the goals, given local distances (cells; a missing cell is unreachable) and
    the cost-to-go d to each request cell."""
    known = goals.cost_to_go
    for level in goals.local:
        reachable = [(distance[r.cell], r.cell, r) for r in level if r.cell in distance]
        if reachable:
            d, cell, req = min(reachable, key=lambda x: (x[0], x[1]))
            return Choice(TargetKind.LOCAL_REQUEST, cell, None, req, d, known)
    if goals.hold:
        spots = [(d, cell) for cell, d in distance.items() if cell not in goals.sinks]
        if spots:
            d, cell = min(spots)
            return Choice(TargetKind.HOLD, cell, None, None, d, known)
    best: tuple[tuple[float, int, Cell, int], Choice] | None = None

    def offer(score: float, kind: TargetKind, cell: Cell, q: ProductState) -> None:
        nonlocal best
        key = (score, 0 if kind is TargetKind.GLOBAL_REQUEST else 1, cell, q[1])
        if best is None or key < best[0]:
            best = (key, Choice(kind, cell, q, None, score, known))

    reach = np.array([distance.get(b, math.inf) for b in goals.boundary])
    seen = np.isfinite(reach)
    cells = tuple(np.array(goals.boundary, dtype=np.intp)[seen].T) if seen.any() else None
    for q, v in goals.successors:
        if q[0] in distance:
            offer(_steps_to(distance[q[0]]) + v, TargetKind.GLOBAL_REQUEST, q[0], q)
        if cells is not None:
            scores = reach[seen] + fields.distances(cells, q[0]) + v
            i = int(np.argmin(scores))  # the first of equal scores: the smallest cell (boundary is sorted)
            if math.isfinite(scores[i]):
                offer(float(scores[i]), TargetKind.BOUNDARY, (int(cells[0][i]), int(cells[1][i]), int(cells[2][i])), q)
    if best is not None:
        return best[1]
    return Choice(TargetKind.NONE, None, goals.heading, None, math.inf, known)


def window_search(
    free: frozenset[Cell], source: Cell, sinks: frozenset[Cell]
) -> tuple[dict[Cell, float], dict[Cell, Cell]]:
    """Breadth-first search over `free` cells from `source`; a sink cell is entered but not left.

    Returns the distance (cell steps) of every reached cell and each one's predecessor.
    """
    dist: dict[Cell, float] = {source: 0}
    parent: dict[Cell, Cell] = {}
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        if cell in sinks and cell != source:
            continue
        d = dist[cell] + 1
        for step in FACE_STEPS:
            n = add(cell, step)
            if n in free and n not in dist:
                dist[n] = d
                parent[n] = cell
                queue.append(n)
    return dist, parent


def trace(parent: Mapping[Cell, Cell], source: Cell, target: Cell) -> tuple[Cell, ...]:
    """The route source .. target from a search's predecessor map."""
    route = [target]
    while route[-1] != source:
        route.append(parent[route[-1]])
    return tuple(reversed(route))


def local_step(
    env: Environment,
    product: Product,
    p: ProductState,
    cell: Cell,
    sensor_range: int,
    local_requests: Sequence[LocalRequest] = (),
    enabled: frozenset[str] = frozenset(),
) -> LocalPlan:
    """One receding-horizon replan from `cell` in product state `p` (see the module docstring).

    `sensor_range` is in cells; `local_requests` are the active, unserved local requests; `enabled` is the
    local specification's enabled set. Never routes through an obstacle or another request's cell.
    """
    if not env.is_free(cell):
        raise ValueError(f"the vehicle's cell {cell} is not a free cell")
    window = Window.around(env, cell, sensor_range)
    free = window.free_cells(env)
    g = goals(env, product, p, window, free, local_requests, enabled)
    dist, parent = window_search(free, cell, g.sinks)
    choice = choose(g, dist, product.ts.fields)
    route = () if choice.target is None else trace(parent, cell, choice.target)
    return LocalPlan(route, choice)
