"""The 200 Hz control step (DESIGN.md "One control tick"), free of I/O.

Each tick: the route's progress index follows the cell of z; v = field(route, z); u_a = law(v, z, r, r');
then z <- z + v dt (the kinematic model Sigma_k). u_a is held by the plant over [t, t + dt], during which
z moves with v, so z, r, v and u_a of one tick all belong to the same instant t.

A tick works on plain float triples and allocates no numpy array: for a 3-vector numpy's cost per call is
several times the arithmetic. The field of the current route position is looked up only when z changes
cell; the field, the law and Sigma_k each have a per-tick form (`CellField.velocity`,
`AccelerationLaw.tick_command`, `KinematicModel.tick_step`) that gives their array form's numbers bit for bit.

Waiting for the vehicle. z leaves a route cell only while the vehicle r is in that cell or in the next one,
the cell z enters. When the exit field would carry z out while r is in neither, v is the hover field of z's
cell until r is (the field of a route's last cell, vector_field.hover_field), which keeps z in the cell and
brings it to the cell's centre, toward r. Sigma_k is unchanged (z' = v, |v| <= v_max, v one of the cell's two
fields) and z passes through the route's cells in the route's order; only the time z spends in a cell grows.
The argument: the interface pulls r toward z, and two face-adjacent cells make a box, which is convex, so
while r is in the cell z left and z in the next one (or both are in one cell), the straight way from r to z is
free. A route turns, or reverses, inside a cell; if z leaves that cell while r is still a cell or more
behind, r is pulled across the corner, through the cell diagonal to the turn, which may be an obstacle. That
is what the rule stops. Random world 1306 of bench/random_worlds.py: the vehicle served a local request at
the end of a one-cell-wide corridor; z reversed at full speed while r was still flying into the corridor at
0.85 m/s, so the error grew to 0.6 m; z reached the turn cell with r a cell behind, turned, and r crossed the
obstacle at the corner. In steady flight r lags z by 2 alpha |v| / (k (1 + alpha)), 0.31 m at 1 m/s with the
default alpha (docs/math.md), so r enters z's cell long before z reaches its exit facet and the rule does not act:
it acts after what makes the lag large (a reversal, a new route that turns against r's motion). A vehicle
ahead of z, in the cell z enters (the PD law overshoots at turns), is no reason to wait. It is an argument,
not a theorem: r has inertia and does not fly the straight way (tests/test_controller.py and the dead-end
worlds of tests/worlds.py check it in flight). A wait ends when r comes in, which it does since, with z at
rest, the interface brings r to z (a damped oscillator, e ~ exp(-k t / 2) for the ASR). A disturbance (a
steady wind) can hold r off z by more than half a cell, so a wait lasts at most `wait_limit` (WAIT_LIMIT_S =
5 s, when a lag alone would have decayed to exp(-2.5) = 8 % at k = 1 /s); z then flies on as without the
rule.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner_controller.control.interface import AccelerationLaw
from planner_controller.control.kinematic import KinematicModel
from planner_controller.control.vector_field import CellField, Route, Vec3
from planner_controller.grid import Cell, cell_center, cell_of
from planner_controller.plan import PlanUpdate

WAIT_LIMIT_S = 5.0  # s, longest z holds a route cell for the vehicle (module docstring)

FloatArray = NDArray[np.float64]


def route_of(plan: PlanUpdate) -> Route:
    """The route (cells and their fields) that flies a planner's route."""
    return Route(plan.cells, plan.v_max, plan.h)


class FixedRoute:
    """The planner of a fixed-route scenario: one route, finished once z and the vehicle r have both been in
    its last cell for `hold` seconds."""

    def __init__(self, cells: tuple[Cell, ...], h: float, v_max: float, hold: float):
        self.plan = PlanUpdate(tuple(cells), h, v_max, "fixed_route")
        self.route = route_of(self.plan)
        self.index = 0  # progress of z along the route (a closed loop starts in its goal cell)
        self.goal = self.plan.cells[-1]
        self.hold = hold
        self.arrived: float | None = None  # s, since when z and r are both in the goal cell
        self.finished = False
        self.holding = False  # a route has no safety obligation to hold for (MissionPlanner.holding)

    def start(self, t: float) -> PlanUpdate:
        return self.plan

    def update(self, t: float, z: FloatArray, r: FloatArray) -> PlanUpdate | None:
        self.index = self.route.advance(z, self.index)
        if self.index == len(self.route) - 1 and cell_of(r, self.plan.h) == self.goal:
            if self.arrived is None:
                self.arrived = t
            self.finished = t - self.arrived >= self.hold - 1e-9
        else:
            self.arrived = None
        return None

    def events(self) -> list[dict]:
        return []

    def verification(self) -> dict:
        return {}


class Tick(NamedTuple):
    """Everything the controller knew and decided at time t (immutable; a named tuple, not a frozen
    dataclass: one is made every tick, and it costs a third as much)."""

    t: float  # s
    z: Vec3  # m, kinematic model position
    v: Vec3  # m/s, kinematic model velocity (the field at z)
    r: Sequence[float]  # m, vehicle position, as the caller gave it
    r_dot: Sequence[float]  # m/s, vehicle velocity, as the caller gave it
    u_a: Vec3  # m/s^2, acceleration command (clamped)
    cell: Cell  # the cell of z
    index: int  # route progress index

    @property
    def error(self) -> float:
        """Tracking error |r - z| (m)."""
        return float(np.linalg.norm(np.subtract(self.r, self.z)))


_new_tick = tuple.__new__  # what Tick's generated __new__ calls, for the tick to call directly


class RouteFollower:
    """Flies Sigma_k along a route, z waiting in its cell for the vehicle (module docstring), and turns it into
    acceleration commands for the plant."""

    def __init__(self, route: Route, law: AccelerationLaw, dt: float, z0: ArrayLike | None = None,
                 wait_limit: float = WAIT_LIMIT_S):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite number > 0 s, found {dt}")
        if not wait_limit >= 0.0:
            raise ValueError(f"wait_limit must be >= 0 s, found {wait_limit}")
        self.law = law
        self.dt = dt
        self.wait_limit = wait_limit  # s; 0 never waits (Sigma_k flies the route's fields alone)
        self.waited = 0.0  # s, how long z has held its present route position for the vehicle
        self.waiting = False  # whether z held its cell at the last tick
        self.waits = 0  # wait episodes so far
        self.wait_time = 0.0  # s, time z has spent waiting so far
        self.route = route
        self.model = KinematicModel(route.v_max)
        self.index = 0
        x, y, w = np.asarray(cell_center(route.cells[0], route.h) if z0 is None else z0, dtype=float).tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(w)):
            raise ValueError(f"z0 must be three finite numbers (m), found {z0!r}")
        self._z: Vec3 = (x, y, w)  # m, the model's position
        self._z_cell: Cell = cell_of(self._z, route.h)  # the cell of _z, found when _z is set
        self._cell: Cell | None = None  # the cell of z when `_field` was looked up; None: look it up
        self._field: CellField | None = None  # the field of route position `index`

    @property
    def z(self) -> FloatArray:
        """The kinematic model's position (m), as a new array."""
        return np.array(self._z)

    @property
    def position(self) -> Vec3:
        """The kinematic model's position (m), as the three floats the tick keeps (no array)."""
        return self._z

    def set_route(self, route: Route) -> None:
        """Follow a new route (from the planner) from where z is now."""
        self.route = route
        self.model = KinematicModel(route.v_max)
        self.index = route.advance(self._z, 0)
        self._z_cell = cell_of(self._z, route.h)  # a fine route has its own cell size
        self._cell = None
        self.waited = 0.0

    @property
    def at_goal_cell(self) -> bool:
        """Whether z is in the route's last cell."""
        return self.index == len(self.route) - 1

    def tick(self, t: float, r: Sequence[float], r_dot: Sequence[float]) -> Tick:
        """One control step at time t (s) with the vehicle at r (m) moving at r_dot (m/s): floats are the
        fast form, numpy arrays work too."""
        z, route, dt, cell = self._z, self.route, self.dt, self._z_cell
        if cell != self._cell:  # the same cell gives the same index: Route.advance is idempotent
            index = route.advance_to(cell, self.index)
            if index != self.index:
                self.waited = 0.0
            self.index = index
            self._field = route.cell_field(index)
            self._cell = cell
        index = self.index
        v = self._field.velocity(z)
        z_next = self.model.tick_step(z, v, dt)
        next_cell = cell_of(z_next, route.h)  # also the next tick's cell
        here = route.cells[index]
        wait = (index < len(route.cells) - 1 and self.waited < self.wait_limit
                and (self.waiting or next_cell != here)
                and cell_of(r, route.h) not in (here, route.cells[index + 1]))
        if wait:
            v = route.hover_cell_field(index).velocity(z)
            z_next = self.model.tick_step(z, v, dt)
            next_cell = cell_of(z_next, route.h)
            self.waits += not self.waiting
            self.waited += dt
            self.wait_time += dt
        self.waiting = wait
        u_a = self.law.tick_command(v, z, r, r_dot)
        self._z, self._z_cell = z_next, next_cell
        return _new_tick(Tick, (t, z, v, r, r_dot, u_a, cell, index))  # Tick(...) without its Python __new__
