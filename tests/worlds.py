"""Seeded random worlds and missions for the planner's property test (tests/test_random_worlds.py) and its
benchmark (bench/random_worlds.py), decided by tests/oracle.py.

A world is a grid of 8-20 cells a side and 3-8 high (1 m cells) with random boxes, walls that make U-shapes
and pockets (a cup of walls; a pocket is a cup whose mouth is narrowed to one cell, sometimes sealed, its walls
sometimes a cell short of the ceiling), and curtains (a wall across the whole grid with a gap). Request cells
are placed at random, the goal often inside the pocket. Families of missions:

- ``sequence``: ``F(a & F(b & F c))``;
- ``reach_avoid``: ``!h U g``, h a set of cells, sometimes on the pocket's mouth or in the curtain's gap;
- ``reach_safe``: ``F a & G !d``, d placed the same way;
- ``recurrence``: ``GF a & GF b`` with ``cycles = 2``;
- ``local``: ``F a`` with two or three local requests of distinct priorities near the start, all present from
  t = 0 (within 2 cells of the start, sensor range 4, so each is in sight of the others and of the start);
- ``safety``: ``G !d`` or ``true``, which a flight satisfies by holding.

One more family, ``dead_end`` (DEAD_END), is outside the cycle of FAMILIES (so every seed of the six keeps its
world), and is built with ``world(seed, DEAD_END)``: one to three one-cell-wide dead ends, each a corridor cut
into a solid block and open at one end only, running 1-4 cells straight in and then, at times, turning
sharply (sideways, up or down) for 1-2 cells more. Every corridor is walled on all sides, its diagonal cells
too, unless the grid's edge walls it. A request sits at the end of each, so the vehicle flies in, turns,
reads the request and reverses: ``F a``, ``F(a & F b)``, ``F(a & F(b & F c))``, or ``GF a & GF b`` with
``cycles = 2``; at times the nearest dead end ends in a local request within LOCAL_RADIUS of the start
instead. v_max is in [0.75, 1.0] m/s, the upper part of the range.

The vehicle flies the double-integrator FMU at v_max in [0.6, 1.0] m/s. A scenario's duration is derived from
the oracle's optimal path L (cells, with the local requests served in priority order): DURATION_BASE_S plus the
time to fly 3 L cells at 1.7 h / v_max a cell. Flights on these worlds take about 1.2 h / v_max a cell (the
turns, and the waits for the vehicle at request cells), so a flight inside the property's length bound has
time to spare, and a flight that livelocks is not flown for long. The scenario text (TOML, the format of
scenarios/*.toml) is what `python -m planner_controller run` reads.
"""

from __future__ import annotations

import json
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from tests.oracle import NEIGHBOURS, Cell, Grid, Verdict, decide, distances

FAMILIES = ("sequence", "reach_avoid", "reach_safe", "recurrence", "local", "safety")
DEAD_END = "dead_end"  # the family of one-cell dead ends (module docstring), outside FAMILIES' cycle
DEAD_END_CORRIDORS = 3  # at most this many dead ends in one world
CELL_SIZE = 1.0  # m
DURATION_BASE_S = 15.0  # s, start-up and slack beside the derived flight time
DURATION_S_PER_CELL = 1.7  # s per cell of 1 m at v_max = 1 m/s (flights take about 1.2: turns, waits)
LOCAL_SENSOR_RANGE = 4  # cells, the local family's sensor range
LOCAL_RADIUS = 2  # cells, Chebyshev distance of the local requests from the start

Box = tuple[Cell, Cell]  # lo, hi: inclusive cell corners


@dataclass(frozen=True)
class LocalRequest:
    name: str
    cell: Cell
    appear: float  # s
    priority: int  # lower is more urgent


@dataclass(frozen=True)
class World:
    seed: int
    family: str
    shape: Cell  # cells along x, y, z
    boxes: tuple[Box, ...]
    requests: Mapping[str, tuple[Cell, ...]]  # global request name -> cells
    start: Cell
    formula: str
    v_max: float  # m/s
    cycles: int | None = None  # None: the scenario default
    sensor_range: int | None = None  # None: the scenario default
    local: tuple[LocalRequest, ...] = ()
    notes: tuple[str, ...] = field(default=())  # how it was built, for failure messages

    @property
    def blocked(self) -> frozenset[Cell]:
        return frozenset(cells_of(self.boxes))

    @property
    def grid(self) -> Grid:
        labels = {c: name for name, cells in self.requests.items() for c in cells}
        return Grid(self.shape, self.blocked, labels, self.start, frozenset(r.cell for r in self.local))

    @property
    def priority_order(self) -> tuple[LocalRequest, ...]:
        return tuple(sorted(self.local, key=lambda r: r.priority))

    def verdict(self, waypoints: tuple[Cell, ...] = ()) -> Verdict:
        return decide(self.grid, self.formula, self.cycles or 1, waypoints)

    def duration(self, verdict: Verdict) -> float:
        """s: DURATION_BASE_S plus DURATION_S_PER_CELL s per cell at 1 m/s, for 3 x the optimal path (module
        docstring)."""
        return round(DURATION_BASE_S + 3.0 * DURATION_S_PER_CELL * verdict.optimal * CELL_SIZE / self.v_max, 1)

    def describe(self) -> str:
        local = f" local {[(r.name, list(r.cell), r.priority) for r in self.local]}" if self.local else ""
        return (f"seed {self.seed} family {self.family} formula {self.formula!r} shape {list(self.shape)} "
                f"start {list(self.start)} requests { {k: [list(c) for c in v] for k, v in self.requests.items()} }"
                f"{local} ({', '.join(self.notes) or 'no walls'})")

    def toml(self, fmu: Path, duration: float) -> str:
        def cell(c: Cell) -> str:
            return f"[{c[0]}, {c[1]}, {c[2]}]"

        boxes = ",\n".join(f"    {{ lo = {cell(lo)}, hi = {cell(hi)} }}" for lo, hi in self.boxes)
        requests = ", ".join(f"{name} = [{', '.join(cell(c) for c in cells)}]" for name, cells in self.requests.items())
        lines = [
            f'name = "world{self.seed}_{self.family}"',
            f'description = "Random world {self.seed} ({self.family}), tests/worlds.py."',
            "", "[environment]", f"shape = {cell(self.shape)}", f"cell_size = {CELL_SIZE}",
            f"obstacle_boxes = [\n{boxes}\n]" if self.boxes else "obstacle_boxes = []",
            "", "[requests]", f"global = {{ {requests} }}",
        ]
        for r in self.local:
            lines += ["", "[[requests.local]]", f'name = "{r.name}"', f"cell = {cell(r.cell)}",
                      f"appear = {r.appear}", f"priority = {r.priority}"]
        lines += ["", "[mission]", f"formula = {json.dumps(self.formula)}"]
        if self.local:
            lines.append(f'local = "({"|".join(r.name for r in self.local)})*"')
        if self.cycles is not None:
            lines.append(f"cycles = {self.cycles}")
        if self.sensor_range is not None:
            lines.append(f"sensor_range = {self.sensor_range}")
        lines += ["", "[vehicle]", f"start = {cell(self.start)}", f"v_max = {self.v_max}",
                  "", "[plant]", f"fmu = {json.dumps(str(fmu.resolve()))}",  # a TOML basic string
                  "", "[run]", f"duration = {duration}", ""]
        return "\n".join(lines)


def cells_of(boxes) -> set[Cell]:
    return {(i, j, k) for (lo, hi) in boxes for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)
            for k in range(lo[2], hi[2] + 1)}


class _Builder:
    """The walls and requests of one world, drawn from one seeded generator."""

    def __init__(self, rng: random.Random, shape: Cell):
        self.rng = rng
        self.shape = shape
        self.boxes: list[Box] = []
        self.notes: list[str] = []
        self.pocket: list[Cell] = []  # free cells inside the pocket, if any
        self.mouth: list[Cell] = []  # the pocket's opening cells (outside its walls)
        self.gap: list[Cell] = []  # the curtain's gap cells
        self.corridors: list[list[Cell]] = []  # dead ends: their cells from the entrance to the end
        self.reserved: set[Cell] = set()  # the dead ends' blocks, corridors and mouths, and around the mouths

    def box(self, lo, hi) -> None:
        """Add the box lo..hi (inclusive), clipped to the grid; an empty range adds nothing."""
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            return
        lo = tuple(max(0, min(int(v), n - 1)) for v, n in zip(lo, self.shape, strict=True))
        hi = tuple(max(0, min(int(v), n - 1)) for v, n in zip(hi, self.shape, strict=True))
        if all(a <= b for a, b in zip(lo, hi, strict=True)):
            self.boxes.append((lo, hi))

    def random_boxes(self) -> None:
        """Boxes of 1-3 x 1-3 x 1-nz cells, none on the curtain's gap or the pocket's mouth or next to them
        (a box there would seal what the walls leave open: the walls decide what is reachable)."""
        nx, ny, nz = self.shape
        keep = {(c[0] + d[0], c[1] + d[1], c[2] + d[2]) for c in self.gap + self.mouth
                for d in ((0, 0, 0), *NEIGHBOURS)} | self.reserved
        for _ in range(self.rng.randint(1, max(1, nx * ny // 30))):
            lo = (self.rng.randrange(nx), self.rng.randrange(ny), self.rng.randrange(nz))
            size = (self.rng.randint(1, 3), self.rng.randint(1, 3), self.rng.randint(1, nz))
            hi = tuple(a + s - 1 for a, s in zip(lo, size, strict=True))
            if not cells_of([(lo, hi)]) & keep:
                self.box(lo, hi)
        self.notes.append("boxes")

    def curtain(self) -> None:
        """A wall across the grid, floor to ceiling, with a gap of 1-2 x 1-2 cells."""
        nx, ny, nz = self.shape
        axis = self.rng.randrange(2)  # the wall is the plane x = c (axis 0) or y = c (axis 1)
        along = ny if axis == 0 else nx
        # across the grid, but not through the cup (whose pocket it would seal as often as not)
        cup = {cell[axis] for cell in self.pocket}
        spots = [c for c in range(2, (nx if axis == 0 else ny) - 2) if not cup or not min(cup) - 2 <= c <= max(cup) + 2]
        if not spots:
            return
        c = self.rng.choice(spots)
        g0 = self.rng.randrange(along - 1)
        g1 = min(along - 1, g0 + self.rng.randint(0, 1))
        z0 = self.rng.randrange(nz)
        z1 = min(nz - 1, z0 + self.rng.randint(0, 1))

        def plane(u0, u1, k0, k1):  # the wall's cells with `along` index in [u0, u1], z in [k0, k1]
            if axis == 0:
                self.box((c, u0, k0), (c, u1, k1))
            else:
                self.box((u0, c, k0), (u1, c, k1))

        plane(0, g0 - 1, 0, nz - 1)
        plane(g1 + 1, along - 1, 0, nz - 1)
        plane(g0, g1, 0, z0 - 1)
        plane(g0, g1, z1 + 1, nz - 1)
        self.gap = [((c, u, k) if axis == 0 else (u, c, k)) for u in range(g0, g1 + 1) for k in range(z0, z1 + 1)]
        self.notes.append(f"curtain {'xy'[axis]} = {c} gap {[list(g) for g in self.gap]}")

    def cup(self) -> None:
        """Three walls round a w x d interior, open on one side; a pocket narrows the open side to one cell
        (sealed at times); the walls stop one cell below the ceiling at times."""
        nx, ny, nz = self.shape
        w, d = self.rng.randint(2, 4), self.rng.randint(2, 4)
        x0 = self.rng.randint(0, nx - w - 2)
        y0 = self.rng.randint(0, ny - d - 2)
        x1, y1 = x0 + w + 1, y0 + d + 1  # the walls' outer corners
        top = nz - 1 if nz < 4 or self.rng.random() < 0.7 else nz - 2
        open_side = self.rng.choice(("-x", "+x", "-y", "+y"))
        sides = {"-x": ((x0, y0, 0), (x0, y1, top)), "+x": ((x1, y0, 0), (x1, y1, top)),
                 "-y": ((x0, y0, 0), (x1, y0, top)), "+y": ((x0, y1, 0), (x1, y1, top))}
        for side, (lo, hi) in sides.items():
            if side != open_side:
                self.box(lo, hi)
        kind = self.rng.choice(("cup", "pocket", "pocket", "pocket", "sealed")) if self.rng.random() < 0.7 else "cup"
        lo, hi = sides[open_side]
        wall = sorted(cells_of([(lo, hi)]))
        if kind != "cup":
            mid = wall[len(wall) // 2]
            mouth = [c for c in wall if c[:2] == mid[:2]] if kind == "pocket" else []
            self.box(lo, hi)
            self.boxes.extend(_minus(self.boxes.pop(), set(mouth)))
            outside = {"-x": (-1, 0), "+x": (1, 0), "-y": (0, -1), "+y": (0, 1)}[open_side]
            ahead = [(c[0] + outside[0], c[1] + outside[1], c[2]) for c in mouth]
            self.mouth = [c for c in ahead if 0 <= c[0] < nx and 0 <= c[1] < ny] + mouth
        self.pocket = [(i, j, k) for i in range(x0 + 1, x1) for j in range(y0 + 1, y1) for k in range(nz)]
        self.notes.append(f"{kind} {list((x0, y0))}-{list((x1, y1))} open {open_side} top {top}")

    def dead_end(self) -> None:
        """A one-cell-wide corridor cut into a solid block, open at its entrance only: 1-4 cells straight in
        along x or y, then (at times) a sharp turn of 1-2 cells sideways, up or down. The block is the
        corridor's cells beyond the entrance grown by one cell on every side (clipped to the grid, whose edge
        then walls it), so the entrance is a one-cell hole in the block's face and the mouth, the cell before
        it, is outside. A draw that leaves the grid or touches a dead end already placed adds nothing."""
        nx, ny, nz = self.shape
        rng = self.rng
        d = rng.choice(NEIGHBOURS[:4])
        entrance = (rng.randrange(nx), rng.randrange(ny), rng.randrange(nz))
        cells = [_plus(entrance, d, i) for i in range(rng.randint(1, 4) + 1)]
        if rng.random() < 0.7:
            turn = rng.choice([t for t in NEIGHBOURS if all(a * b == 0 for a, b in zip(t, d, strict=True))])
            cells += [_plus(cells[-1], turn, i) for i in range(1, rng.randint(1, 2) + 1)]
        mouth = _plus(entrance, d, -1)
        if not all(0 <= v < n for c in [*cells, mouth] for v, n in zip(c, self.shape, strict=True)):
            return
        lo = tuple(max(0, min(c[a] for c in cells[1:]) - 1) for a in range(3))
        hi = tuple(min(n - 1, max(c[a] for c in cells[1:]) + 1) for a, n in enumerate(self.shape))
        block = cells_of([(lo, hi)])
        around = {_plus(mouth, n, 1) for n in NEIGHBOURS} | {mouth}
        if (block | around) & (self.reserved | cells_of(self.boxes)):
            return
        self.boxes.extend(_minus((lo, hi), set(cells)))
        self.corridors.append(cells)
        self.reserved |= block | around
        self.notes.append(f"dead end {[list(c) for c in cells]}")


def _plus(c: Cell, d: Cell, n: int) -> Cell:
    """The cell n steps from c along d."""
    return (c[0] + n * d[0], c[1] + n * d[1], c[2] + n * d[2])


def _minus(box: Box, holes: set[Cell]) -> list[Box]:
    """A box without some of its cells, as one-cell-thick boxes (columns along z)."""
    lo, hi = box
    columns = []
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            ks = [k for k in range(lo[2], hi[2] + 1) if (i, j, k) not in holes]
            runs, run = [], []
            for k in ks:
                if run and k != run[-1] + 1:
                    runs.append(run)
                    run = []
                run.append(k)
            if run:
                runs.append(run)
            columns += [((i, j, r[0]), (i, j, r[-1])) for r in runs]
    return columns


def world(seed: int, family: str | None = None, max_side: int = 20, max_height: int = 8) -> World:
    """The world of a seed; the family cycles with the seed unless given."""
    rng = random.Random(seed)
    family = family or FAMILIES[seed % len(FAMILIES)]
    shape = (rng.randint(8, max_side), rng.randint(8, max_side), rng.randint(3, max_height))
    if family == DEAD_END:
        return _dead_end_world(seed, rng, shape)
    b = _Builder(rng, shape)
    if rng.random() < 0.7:
        b.cup()
    if rng.random() < 0.5:
        b.curtain()
    b.random_boxes()
    blocked = cells_of(b.boxes)
    free = [c for c in _all_cells(shape) if c not in blocked]
    start = rng.choice(_open_space(shape, blocked, [c for c in free if c not in b.pocket] or free))
    taken = {start}

    def pick(near: list[Cell] | None = None, k: int = 1) -> tuple[Cell, ...]:
        pool = [c for c in (near or free) if c not in blocked and c not in taken]
        pool = pool or [c for c in free if c not in taken]
        cells = tuple(rng.sample(pool, min(k, len(pool))))
        taken.update(cells)
        return cells

    def goal() -> tuple[Cell, ...]:
        return pick(b.pocket if b.pocket and rng.random() < 0.6 else None)

    def hazard(name: str, goal: Cell) -> tuple[Cell, ...]:
        """2-6 cells at random; on the mouth of the pocket that holds the goal, or in the curtain's gap, at
        times (which may leave no way to the goal but through the hazard)."""
        cells = list(pick(None, rng.randint(2, 6)))
        for place, where, p in ((b.mouth, "mouth", 0.7 if goal in b.pocket else 0.1), (b.gap, "gap", 0.3)):
            if place and rng.random() < p:
                cells += pick(place, len(place))
                b.notes.append(f"{name} on the {where}")
        return tuple(dict.fromkeys(cells))

    v_max = round(rng.uniform(0.6, 1.0), 2)
    sensor_range = rng.choice((None, None, None, 2, 4))
    local: tuple[LocalRequest, ...] = ()
    cycles = None
    if family == "sequence":
        requests = {"a": goal(), "b": pick(), "c": pick()}
        formula = "F(a & F(b & F c))"
    elif family == "reach_avoid":
        requests = {"g": goal()}
        requests["h"] = hazard("h", requests["g"][0])
        formula = "!h U g"
    elif family == "reach_safe":
        requests = {"a": goal()}
        requests["d"] = hazard("d", requests["a"][0])
        formula = "F a & G !d"
    elif family == "recurrence":
        requests = {"a": goal(), "b": pick()}
        formula, cycles = "GF a & GF b", 2
    elif family == "local":
        requests = {"a": goal()}
        formula, sensor_range = "F a", LOCAL_SENSOR_RANGE
        local = _local_requests(rng, Grid(shape, frozenset(blocked), {}, start), start, taken)
    elif family == "safety":
        requests = {"d": pick(None, rng.randint(1, 3))}
        formula = rng.choice(("G !d", "G !d", "true"))
    else:
        raise ValueError(f"unknown family {family!r}, expected one of {', '.join((*FAMILIES, DEAD_END))}")
    return World(seed, family, shape, tuple(b.boxes), requests, start, formula, v_max, cycles, sensor_range,
                 local, tuple(b.notes))


def _dead_end_world(seed: int, rng: random.Random, shape: Cell) -> World:
    """The family DEAD_END (module docstring): dead ends with a request at the end of each."""
    b = _Builder(rng, shape)
    for _ in range(4 * DEAD_END_CORRIDORS):
        if len(b.corridors) < DEAD_END_CORRIDORS:
            b.dead_end()
    b.random_boxes()
    blocked = cells_of(b.boxes)
    inside = {c for cells in b.corridors for c in cells}
    free = [c for c in _all_cells(shape) if c not in blocked]
    open_cells = _open_space(shape, blocked, [c for c in free if c not in inside] or free)
    ends = [cells[-1] for cells in b.corridors]
    start = rng.choice(open_cells)
    sensor_range = rng.choice((None, None, 2, 4))
    local: tuple[LocalRequest, ...] = ()
    if len(ends) >= 2 and rng.random() < 0.4:
        end = min(ends, key=lambda c: min(_chebyshev(c, o) for o in open_cells))
        # starts from which the end is in sight and reachable inside the cube of LOCAL_RADIUS round the start
        near = [c for c in open_cells if _chebyshev(c, end) <= LOCAL_RADIUS
                and end in _reach_in_cube(Grid(shape, frozenset(blocked), {}, c), c)]
        if near:
            ends.remove(end)
            start = rng.choice(near)
            local, sensor_range = (LocalRequest("l0", end, 0.0, 0),), LOCAL_SENSOR_RANGE
    if not ends:  # no dead end fitted: a request in the open
        ends = [rng.choice([c for c in open_cells if c != start])]
    names = "abc"[:len(ends)]
    requests = {name: (cell,) for name, cell in zip(names, ends, strict=False)}
    cycles = None
    if len(ends) == 2 and rng.random() < 0.3:
        formula, cycles = "GF a & GF b", 2
    else:
        formula = {1: "F a", 2: "F(a & F b)", 3: "F(a & F(b & F c))"}[len(ends)]
    v_max = round(rng.uniform(0.75, 1.0), 2)
    return World(seed, DEAD_END, shape, tuple(b.boxes), requests, start, formula, v_max, cycles, sensor_range,
                 local, tuple(b.notes))


def _chebyshev(a: Cell, b: Cell) -> int:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def _open_space(shape: Cell, blocked: set[Cell], candidates: list[Cell]) -> list[Cell]:
    """The candidates in the largest region of free cells that the walls leave (the vehicle starts in the open)."""
    grid = Grid(shape, frozenset(blocked), {}, candidates[0])
    left = set(candidates)
    best: set[Cell] = set()
    while left:
        region = set(distances(Grid(shape, grid.blocked, {}, next(iter(left))), next(iter(left))))
        best = max(best, region, key=len)
        left -= region
    return sorted(c for c in candidates if c in best)


def _all_cells(shape: Cell) -> list[Cell]:
    return [(i, j, k) for i in range(shape[0]) for j in range(shape[1]) for k in range(shape[2])]


def _local_requests(rng: random.Random, grid: Grid, start: Cell, taken: set[Cell]) -> tuple[LocalRequest, ...]:
    """Two or three local requests within LOCAL_RADIUS of the start, reachable inside that cube."""
    near = sorted(c for c in _reach_in_cube(grid, start) if c not in taken)
    cells = rng.sample(near, min(rng.randint(2, 3), len(near)))
    taken.update(cells)
    priorities = rng.sample(range(len(cells)), len(cells))
    return tuple(LocalRequest(f"l{i}", c, 0.0, p) for i, (c, p) in enumerate(zip(cells, priorities, strict=True)))


def _reach_in_cube(grid: Grid, start: Cell) -> set[Cell]:
    """The free cells reachable from the start without leaving the cube of LOCAL_RADIUS round it."""
    cube = Grid(grid.shape, grid.blocked | {c for c in _all_cells(grid.shape) if _chebyshev(c, start) > LOCAL_RADIUS},
                {}, start)
    return set(distances(cube, start))
