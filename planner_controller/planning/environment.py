"""The decomposed environment: a 3D grid of cubic cells, obstacles, requests and fine-resolution regions.

Sources: thesis section 3.2 (the environment E = (C, S, L_s, D, L_d(t))), section 5.3 (fine resolution);
`shared/MATH.md`, "Conventions" and "Planning".

Conventions: a cell is an integer triple (i, j, k) of a grid of shape (nx, ny, nz); cell (i, j, k) of size h
spans [i*h, (i+1)*h) x [j*h, (j+1)*h) x [k*h, (k+1)*h). Two cells are adjacent when they share a face
(6 neighbours). A coarse cell is *free* when it is neither an obstacle nor a fine-resolution region: a fine
region holds obstacles smaller than a cell, so at coarse resolution it is occupied (thesis figure 13), and
only the fine-resolution resolver plans through it. For the offline distances of the global transition
system a fine region counts as *passable* when its free fine cells connect two different faces of it.

Global requests (S, L_s) are static: a name carried by one or more cells. Local requests (D, L_d(t)) appear
at a time, may disappear, and have a priority (lower number = more urgent). No two requests share a cell.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from planner_controller.grid import FACE_STEPS, Cell, add

FINE_REFINEMENTS = (2, 3)
_NAME = re.compile(r"[a-z][a-z0-9_]*")
_RESERVED_NAMES = frozenset({"true", "false"})


def _label(mask: NDArray[np.bool_]) -> tuple[NDArray[np.int32], int]:
    """The face-connected components of a boolean grid (scipy.ndimage.label): labels 1..count, 0 outside.

    scipy.ndimage is imported here, at the first check that needs it, not with this module: a fixed-route
    run never labels a grid, and the import alone costs a run a quarter of a second.
    """
    from scipy import ndimage

    return ndimage.label(mask)


class Subject(NamedTuple):
    """What a world error is about, in the world's own terms; a loader names its file's field from it."""

    kind: str  # "obstacle", "obstacle_box", "fine_region", "global", "local" or "start"
    key: str | int | None = None  # a request's name, a box's or a fine region's index; None
    cell: Cell | None = None  # the cell at fault, if one is


class WorldError(ValueError):
    """Base of the errors a bad environment description raises; each message is one line.

    `subject` is what the error is about and `other`, for a conflict (two requests on a cell, a fine region
    given twice, a request cut off), what it conflicts with; None where the error concerns no one entry.
    """

    def __init__(self, message: str, subject: Subject | None = None, other: Subject | None = None):
        super().__init__(message)
        self.subject = subject
        self.other = other


class OutOfBoundsError(WorldError):
    """A cell outside the grid."""


class BlockedCellError(WorldError):
    """A request (or the start) on an obstacle or inside a fine-resolution region."""


class OverlappingRequestsError(WorldError):
    """Two requests on the same cell."""


class UnreachableRequestError(WorldError):
    """A request cell that no free path connects to the other request cells (or to the start)."""


class RequestNameError(WorldError):
    """A request name that is not a valid proposition, or used both as a global and a local request."""


class FineRegionError(WorldError):
    """A malformed fine-resolution region."""


def _as_cell(value: Iterable[int], what: str) -> Cell:
    cell = tuple(value)
    if len(cell) != 3 or not all(isinstance(c, int | np.integer) and not isinstance(c, bool) for c in cell):
        raise WorldError(f"{what}: expected a cell of three integers, found {value!r}")
    return (int(cell[0]), int(cell[1]), int(cell[2]))


def is_request_name(name: object) -> bool:
    """Whether a name can be a request, i.e. a proposition of a formula: [a-z][a-z0-9_]*, not true/false."""
    return isinstance(name, str) and _NAME.fullmatch(name) is not None and name not in _RESERVED_NAMES


def _check_name(name: str, what: str, subject: Subject | None = None) -> None:
    if not is_request_name(name):
        raise RequestNameError(
            f"{what}: request name {name!r} must match [a-z][a-z0-9_]* and not be 'true' or 'false'", subject)


@dataclass(frozen=True)
class Box:
    """An axis-aligned block of obstacle cells, from `lo` to `hi` inclusive."""

    lo: Cell  # cell indices
    hi: Cell  # cell indices, inclusive

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", _as_cell(self.lo, "box lo"))
        object.__setattr__(self, "hi", _as_cell(self.hi, "box hi"))
        if any(a > b for a, b in zip(self.lo, self.hi, strict=True)):
            raise WorldError(f"obstacle box: lo {self.lo} must not exceed hi {self.hi} on any axis")


@dataclass(frozen=True)
class LocalRequest:
    """A local dynamic request (thesis section 3.2): active on [appear_t, disappear_t)."""

    name: str
    cell: Cell  # cell indices
    appear_t: float  # s, simulated time at which it appears
    disappear_t: float | None = None  # s; None: it stays until served
    priority: int = 0  # lower number = more urgent (thesis: prio(extinguish) = 0 < prio(assist) = 1)

    def __post_init__(self) -> None:
        _check_name(self.name, "local request")
        object.__setattr__(self, "cell", _as_cell(self.cell, f"local request {self.name!r}"))
        if not math.isfinite(self.appear_t) or self.appear_t < 0:
            raise WorldError(f"local request {self.name!r}: appear_t must be >= 0 s, found {self.appear_t}")
        if self.disappear_t is not None and not self.disappear_t > self.appear_t:
            raise WorldError(
                f"local request {self.name!r}: disappear_t ({self.disappear_t} s) must exceed "
                f"appear_t ({self.appear_t} s)"
            )
        if isinstance(self.priority, bool) or not isinstance(self.priority, int) or self.priority < 0:
            raise WorldError(f"local request {self.name!r}: priority must be an integer >= 0")

    def active_at(self, t: float) -> bool:
        """Whether the request exists at time t (s)."""
        return self.appear_t <= t and (self.disappear_t is None or t < self.disappear_t)


@dataclass(frozen=True)
class FineRegion:
    """A coarse cell decomposed at `refinement` (2 or 3) per axis, with some fine cells occupied.

    Fine obstacles are given by their index inside the coarse cell, each component in [0, refinement).
    """

    cell: Cell  # coarse cell indices
    refinement: int  # fine cells per coarse cell edge (2 or 3)
    obstacles: frozenset[Cell]  # fine indices local to the coarse cell

    def __post_init__(self) -> None:
        object.__setattr__(self, "cell", _as_cell(self.cell, "fine region"))
        if self.refinement not in FINE_REFINEMENTS:
            raise FineRegionError(f"fine region {self.cell}: refinement must be 2 or 3, found {self.refinement}")
        obstacles = frozenset(_as_cell(c, f"fine region {self.cell} obstacle") for c in self.obstacles)
        r = self.refinement
        for c in obstacles:
            if not all(0 <= x < r for x in c):
                raise FineRegionError(f"fine region {self.cell}: fine obstacle {c} is outside [0, {r}) per axis")
        if not obstacles:
            raise FineRegionError(f"fine region {self.cell}: no fine obstacle (use a free cell instead)")
        object.__setattr__(self, "obstacles", obstacles)

    def obstacle_cells(self) -> list[Cell]:
        """The fine obstacles as cells of the whole grid refined `refinement` times (edge cell_size / refinement),
        sorted: coarse cell * refinement + local index."""
        return sorted(tuple(c * self.refinement + o for c, o in zip(self.cell, local, strict=True))
                      for local in self.obstacles)

    def is_traversable(self) -> bool:
        """Whether some connected set of free fine cells touches two different faces of the coarse cell."""
        r = self.refinement
        free = np.ones((r, r, r), dtype=bool)
        for c in self.obstacles:
            free[c] = False
        labels, count = _label(free)
        for component in range(1, count + 1):
            idx = np.argwhere(labels == component)
            faces = sum(int((idx[:, a] == 0).any()) + int((idx[:, a] == r - 1).any()) for a in range(3))
            if faces >= 2:
                return True
        return False


@dataclass(frozen=True, eq=False)
class GoalFields:
    """Obstacle-aware path lengths (cell steps) to each of a set of goal cells, from every cell of the grid.

    Each field is stored in the smallest unsigned integer dtype that holds its longest finite path; the
    dtype's largest value marks a cell that cannot reach the goal.
    """

    shape: tuple[int, int, int]  # cells
    fields: Mapping[Cell, NDArray[np.unsignedinteger]]  # goal -> distances from every cell, shape `shape`

    def distance(self, cell: Cell, goal: Cell) -> float:
        """The path length from `cell` to `goal` (cell steps), inf if there is none."""
        field = self.fields[goal]
        value = field[cell]
        return math.inf if value == np.iinfo(field.dtype).max else float(value)

    def distances(self, cells: tuple[NDArray[np.intp], ...], goal: Cell) -> NDArray[np.float64]:
        """Path lengths to `goal` (cell steps, inf where none) from the cells given as index arrays (i, j, k)."""
        field = self.fields[goal]
        values = field[cells].astype(np.float64)
        values[field[cells] == np.iinfo(field.dtype).max] = np.inf
        return values

    @property
    def nbytes(self) -> int:
        """Memory held by the fields (bytes)."""
        return sum(f.nbytes for f in self.fields.values())


@dataclass(frozen=True, eq=False)
class Environment:
    """The grid world: shape, cell size, obstacles, requests and fine regions; validated on construction.

    `global_requests` maps a proposition name to the cells carrying it. Raises a `WorldError` subclass
    with a one-line message for an out-of-bounds cell, a request on an obstacle, two requests on one cell,
    a request cell that free space does not connect to the others, or a malformed name or fine region.
    """

    shape: tuple[int, int, int]  # (nx, ny, nz) cells
    cell_size: float = 1.0  # m, the edge h of a coarse cell
    obstacles: frozenset[Cell] = frozenset()  # cell indices
    obstacle_boxes: tuple[Box, ...] = ()
    global_requests: Mapping[str, frozenset[Cell]] = field(default_factory=dict)
    local_requests: tuple[LocalRequest, ...] = ()
    fine_regions: tuple[FineRegion, ...] = ()
    _blocked: NDArray[np.bool_] = field(init=False, repr=False)  # occupied at coarse resolution
    _impassable: NDArray[np.bool_] = field(init=False, repr=False)  # occupied for offline distances
    _labels: Mapping[Cell, frozenset[str]] = field(init=False, repr=False)
    _fine: Mapping[Cell, FineRegion] = field(init=False, repr=False)
    _pad_cache: list[NDArray] = field(init=False, repr=False)  # see _padded
    _component_cache: list[NDArray] = field(init=False, repr=False)  # see _components

    def __post_init__(self) -> None:
        shape = tuple(self.shape)
        if len(shape) != 3 or not all(isinstance(n, int) and n >= 1 for n in shape):
            raise WorldError(f"grid shape must be three integers >= 1, found {self.shape!r}")
        set_ = object.__setattr__
        set_(self, "shape", shape)
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise WorldError(f"cell size must be a finite length > 0 m, found {self.cell_size}")
        cells = (_as_cell(c, "obstacle") for c in self.obstacles)
        set_(self, "obstacles", frozenset(self._in_bounds(c, "obstacle", Subject("obstacle", None, c)) for c in cells))
        boxes = tuple(b if isinstance(b, Box) else Box(*b) for b in self.obstacle_boxes)
        for i, b in enumerate(boxes):
            self._in_bounds(b.lo, "obstacle box lo", Subject("obstacle_box", i, b.lo))
            self._in_bounds(b.hi, "obstacle box hi", Subject("obstacle_box", i, b.hi))
        set_(self, "obstacle_boxes", boxes)
        blocked = np.zeros(shape, dtype=bool)
        for c in self.obstacles:
            blocked[c] = True
        for b in boxes:
            blocked[b.lo[0] : b.hi[0] + 1, b.lo[1] : b.hi[1] + 1, b.lo[2] : b.hi[2] + 1] = True
        impassable = blocked.copy()
        fine: dict[Cell, FineRegion] = {}
        index: dict[Cell, int] = {}
        for i, region in enumerate(self.fine_regions):
            here = Subject("fine_region", i, region.cell)
            c = self._in_bounds(region.cell, "fine region", here)
            if c in fine:
                raise FineRegionError(f"fine region {c} is given twice", here, Subject("fine_region", index[c], c))
            if blocked[c]:
                raise FineRegionError(f"fine region {c} is also an obstacle cell", here)
            fine[c], index[c] = region, i
            blocked[c] = True
            impassable[c] = not region.is_traversable()
        set_(self, "fine_regions", tuple(fine.values()))
        set_(self, "_blocked", blocked)
        set_(self, "_impassable", impassable)
        set_(self, "_fine", MappingProxyType(fine))
        set_(self, "_pad_cache", [])
        set_(self, "_component_cache", [])
        self._set_requests()
        self._check_connected()

    # ---- validation -------------------------------------------------------------------------------------

    def _in_bounds(self, value: Iterable[int], what: str, subject: Subject | None = None) -> Cell:
        cell = _as_cell(value, what)
        if not self.in_bounds(cell):
            raise OutOfBoundsError(f"{what} cell {cell} is outside the grid of shape {self.shape}", subject)
        return cell

    def _components(self) -> NDArray[np.int32]:
        """The face-connected components of the passable cells, labelled once per environment."""
        if not self._component_cache:
            self._component_cache.append(_label(~self._impassable)[0])
        return self._component_cache[0]

    def _set_requests(self) -> None:
        owner: dict[Cell, tuple[str, Subject]] = {}
        labels: dict[Cell, frozenset[str]] = {}
        requests: dict[str, frozenset[Cell]] = {}

        def claim(cell: Cell, what: str, subject: Subject) -> None:
            if self._blocked[cell]:
                raise BlockedCellError(f"{what} is on cell {cell}, which is an obstacle or a fine region", subject)
            if cell in owner:
                other, by = owner[cell]
                raise OverlappingRequestsError(f"{what} and {other} are both on cell {cell}", subject, by)
            owner[cell] = (what, subject)

        for name, cells in self.global_requests.items():
            _check_name(name, "global request", Subject("global", name))
            cell_set = frozenset(self._in_bounds(c, f"global request {name!r}", Subject("global", name, tuple(c)))
                                 for c in cells)
            if not cell_set:
                raise WorldError(f"global request {name!r} has no cell", Subject("global", name))
            for cell in sorted(cell_set):
                claim(cell, f"global request {name!r}", Subject("global", name, cell))
                labels[cell] = frozenset({name})
            requests[name] = cell_set
        local = tuple(self.local_requests)
        for req in local:
            if req.name in requests:
                raise RequestNameError(f"request name {req.name!r} is used by both a global and a local request",
                                       Subject("local", req.name), Subject("global", req.name))
            subject = Subject("local", req.name, req.cell)
            self._in_bounds(req.cell, f"local request {req.name!r}", subject)
            claim(req.cell, f"local request {req.name!r}", subject)
        object.__setattr__(self, "global_requests", MappingProxyType(requests))
        object.__setattr__(self, "local_requests", local)
        object.__setattr__(self, "_labels", MappingProxyType(labels))

    def _check_connected(self) -> None:
        cells = sorted(self.request_cells())
        if len(cells) < 2:
            return
        components = self._components()
        home = components[cells[0]]
        for cell in cells[1:]:
            if components[cell] != home:
                raise UnreachableRequestError(
                    f"{self.describe(cell)} at cell {cell} cannot be reached from "
                    f"{self.describe(cells[0])} at cell {cells[0]}: obstacles separate them",
                    self._request_subject(cell), self._request_subject(cells[0]))

    def _request_subject(self, cell: Cell) -> Subject:
        for name in sorted(self.labels(cell)):
            return Subject("global", name, cell)
        for req in self.local_requests:
            if req.cell == cell:
                return Subject("local", req.name, cell)
        raise KeyError(cell)

    def check_start(self, start: Iterable[int]) -> Cell:
        """Validate a start cell: in the grid, free, and connected to every request cell. Returns it.

        The components of the free space are labelled once per environment, so the loader's check and the
        product's are one labelling."""
        cell = _as_cell(start, "start")
        here = Subject("start", None, cell)
        self._in_bounds(cell, "start", here)
        if self._blocked[cell]:
            raise BlockedCellError(f"start cell {cell} is an obstacle or a fine region", here)
        requests = sorted(self.request_cells())
        if requests:
            components = self._components()
            for req in requests:
                if components[req] != components[cell]:
                    raise UnreachableRequestError(
                        f"{self.describe(req)} at cell {req} cannot be reached from the start cell {cell}",
                        self._request_subject(req), here)
        return cell

    def connected(self, a: Cell, b: Cell) -> bool:
        """Whether free space (passable fine regions included) connects cells a and b."""
        components = self._components()
        return bool(components[a] != 0 and components[a] == components[b])

    def describe(self, cell: Cell) -> str:
        """A short name for what is on a request cell (for messages)."""
        for name in sorted(self.labels(cell)):
            return f"global request {name!r}"
        for req in self.local_requests:
            if req.cell == cell:
                return f"local request {req.name!r}"
        return "cell"

    # ---- queries ----------------------------------------------------------------------------------------

    def in_bounds(self, cell: Cell) -> bool:
        """Whether the cell lies in the grid."""
        return all(0 <= c < n for c, n in zip(cell, self.shape, strict=True))

    def is_free(self, cell: Cell) -> bool:
        """Whether a coarse route may use the cell: inside the grid, not an obstacle, not a fine region."""
        return self.in_bounds(cell) and not self._blocked[cell]

    def is_obstacle(self, cell: Cell) -> bool:
        """Whether the cell is a (coarse) obstacle cell; a fine region is not one."""
        return self.in_bounds(cell) and bool(self._blocked[cell]) and cell not in self._fine

    def obstacle_cells(self) -> list[Cell]:
        """Every coarse obstacle cell, from `obstacles` and `obstacle_boxes` (not the fine regions), sorted."""
        return [c for c in (tuple(int(x) for x in idx) for idx in np.argwhere(self._blocked)) if c not in self._fine]

    def fine_region(self, cell: Cell) -> FineRegion | None:
        """The fine-resolution region at a coarse cell, if any."""
        return self._fine.get(cell)

    def neighbours(self, cell: Cell) -> list[Cell]:
        """The free face-adjacent cells, in the fixed order of FACE_STEPS."""
        return [n for n in (add(cell, s) for s in FACE_STEPS) if self.is_free(n)]

    def labels(self, cell: Cell) -> frozenset[str]:
        """L_s(cell): the names of the global requests on the cell (empty for other cells)."""
        return self._labels.get(cell, frozenset())

    def global_request_cells(self) -> frozenset[Cell]:
        """The cells that carry a global request."""
        return frozenset(self._labels)

    def request_cells(self) -> frozenset[Cell]:
        """The cells that carry a global or a local request."""
        return self.global_request_cells() | {r.cell for r in self.local_requests}

    def active_local_requests(self, t: float) -> tuple[LocalRequest, ...]:
        """The local requests that exist at time t (s), before removing the served ones."""
        return tuple(r for r in self.local_requests if r.active_at(t))

    @property
    def blocked(self) -> NDArray[np.bool_]:
        """Read-only occupancy at coarse resolution (obstacles and fine regions), shape `shape`."""
        view = self._blocked.view()
        view.flags.writeable = False
        return view

    # ---- distances --------------------------------------------------------------------------------------

    def shortest_path(self, start: Cell, goal: Cell) -> list[Cell] | None:
        """A shortest route of free cells from start to goal (breadth-first search), or None."""
        if not (self.is_free(start) and self.is_free(goal)):
            return None
        parent: dict[Cell, Cell | None] = {start: None}
        queue = deque([start])
        while queue:
            cell = queue.popleft()
            if cell == goal:
                path = [cell]
                while (prev := parent[path[-1]]) is not None:
                    path.append(prev)
                return path[::-1]
            for n in self.neighbours(cell):
                if n not in parent:
                    parent[n] = cell
                    queue.append(n)
        return None

    def shortest_path_length(self, start: Cell, goal: Cell) -> int | None:
        """Length in cell steps of a shortest free route from start to goal, or None if there is none."""
        path = self.shortest_path(start, goal)
        return None if path is None else len(path) - 1

    def distance_field(self, source: Cell, sinks: frozenset[Cell] = frozenset()) -> NDArray[np.float64]:
        """Obstacle-aware path lengths (cell steps) from `source` to every cell, inf where unreachable.

        Paths run through passable cells (free cells and traversable fine regions) and may end in, but not
        pass through, a cell of `sinks` (the other request cells, for the global transition system).
        """
        steps = self._steps(source, sinks)
        out = steps.astype(np.float64)
        out[steps < 0] = np.inf
        return out

    def _steps(self, source: Cell, sinks: frozenset[Cell]) -> NDArray[np.int32]:
        """`distance_field` as integers, -1 where unreachable: a breadth-first search in waves, each wave
        stepping the whole frontier along the six face directions at once (numpy), on the flat grid padded
        with one layer of impassable cells so that no step leaves it."""
        open_, offsets = self._padded()
        shape = tuple(n + 2 for n in self.shape)
        leaves = open_.copy()  # cells a path may leave: passable and not a sink
        for c in sinks:
            leaves[np.ravel_multi_index(add(c, (1, 1, 1)), shape)] = False
        dist = np.full(open_.size, -1, dtype=np.int32)
        slot = np.empty(open_.size, dtype=np.int64)  # scratch: which entry of a wave claimed a cell
        origin = int(np.ravel_multi_index(add(source, (1, 1, 1)), shape))
        dist[origin] = 0
        frontier = np.array([origin], dtype=np.int64)
        wave = 0
        while frontier.size:
            wave += 1
            reached = (frontier[:, None] + offsets).ravel()
            reached = reached[open_[reached] & (dist[reached] < 0)]
            order = np.arange(reached.size)
            slot[reached] = order
            reached = reached[slot[reached] == order]  # each cell once (the last write of a repeat wins)
            dist[reached] = wave
            frontier = reached[leaves[reached]]
        return dist.reshape(shape)[1:-1, 1:-1, 1:-1].copy()

    def _padded(self) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
        """The passable cells of the grid padded by one impassable layer, flat, and the six face steps as
        flat offsets in it (kept after the first call)."""
        if not self._pad_cache:
            shape = tuple(n + 2 for n in self.shape)
            open_ = np.zeros(shape, dtype=bool)
            open_[1:-1, 1:-1, 1:-1] = ~self._impassable
            strides = (shape[1] * shape[2], shape[2], 1)
            offsets = np.array([sign * strides[axis] for axis in range(3) for sign in (1, -1)], dtype=np.int64)
            self._pad_cache.extend([open_.ravel(), offsets])
        return self._pad_cache[0], self._pad_cache[1]

    def goal_fields(self, goals: Iterable[Cell], sinks: frozenset[Cell] = frozenset()) -> GoalFields:
        """One obstacle-aware distance field *to* each goal cell (`distance_field` from it: the grid graph is
        undirected, so a path from the goal read backwards is a path to it), in a compact integer dtype:
        uint16 holds every finite distance below 65535 steps, and a longer one (a maze) widens that field
        only. The scenario loader caps goals x grid cells (`bounded.FIELD_CELLS`) before this is called.
        """
        goals = tuple(sorted(set(goals)))
        fields = []
        for goal in goals:
            steps = self._steps(goal, sinks)
            dtype = np.uint16 if int(steps.max()) < np.iinfo(np.uint16).max else np.uint32
            compact = steps.astype(dtype)  # -1 wraps to the dtype's largest value: unreachable
            fields.append(compact)
        return GoalFields(self.shape, MappingProxyType({g: f for g, f in zip(goals, fields, strict=True)}))
