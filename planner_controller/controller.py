"""The 200 Hz control step (DESIGN.md "One control tick"), free of I/O.

Each tick: the route's progress index follows the cell of z; v = field(route, z); u_a = law(v, z, r, r');
then z <- z + v dt (the kinematic model Sigma_k). u_a is held by the plant over [t, t + dt], during which
z moves with v, so z, r, v and u_a of one tick all belong to the same instant t.

A tick works on plain float triples and allocates no numpy array: for a 3-vector numpy's cost per call is
several times the arithmetic. The field of the current route position is looked up only when z changes
cell; the field, the law and Sigma_k each have a per-tick form (`CellField.velocity`,
`AccelerationLaw.tick_command`, `KinematicModel.tick_step`) that gives their array form's numbers bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planner_controller.interface import AccelerationLaw
from planner_controller.kinematic import KinematicModel
from planner_controller.vector_field import Cell, CellField, Route, Vec3, cell_center, cell_of

FloatArray = NDArray[np.float64]


class ExitStatus(Enum):
    """Why a run stopped; checked first in every iteration of the loop."""

    RUNNING = "running"
    GOAL = "goal"  # the route's last cell reached and held
    HELD_SAFE = "held_safe"  # a mission with only a safety obligation left held until the duration ended
    TIMEOUT = "timeout"  # the scenario's duration elapsed first
    COLLISION = "collision"  # the vehicle entered an obstacle cell or left the grid
    NAN_VALUE = "nan_value"  # the plant returned a non-finite state
    PLANT_LOST = "plant_lost"  # the plant stopped answering
    PLANT_ERROR = "plant_error"  # the plant ended the session or failed
    INTERRUPTED = "interrupted"  # the user stopped the run
    BAD_INPUT = "bad_input"  # the plant, its FMU or the run's parameters were refused at start
    INTERNAL_ERROR = "internal_error"  # an exception of ours (a bug) ended the run

    @property
    def completed(self) -> bool:
        return self in (ExitStatus.GOAL, ExitStatus.HELD_SAFE)


@dataclass(frozen=True)
class PlanUpdate:
    """A route handed from the planner to the control loop."""

    cells: tuple[Cell, ...]  # face-adjacent cells of size h; the first is the cell z is in
    h: float  # m, size of those cells (the grid's, or a refined size for a fine-resolution route)
    v_max: float  # m/s, speed bound of Sigma_k on this route (normal, or slow in fine regions)
    mode: str  # which planner mode produced it

    def route(self) -> Route:
        return Route(self.cells, self.v_max, self.h)


class FixedRoute:
    """The planner of a fixed-route scenario: one route, finished once z and the vehicle r have both been in
    its last cell for `hold` seconds."""

    def __init__(self, cells: tuple[Cell, ...], h: float, v_max: float, hold: float):
        self.plan = PlanUpdate(tuple(cells), h, v_max, "fixed_route")
        self.route = self.plan.route()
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


class RouteFollower:
    """Flies Sigma_k along a route and turns it into acceleration commands for the plant."""

    def __init__(self, route: Route, law: AccelerationLaw, dt: float, z0: ArrayLike | None = None):
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a finite number > 0 s, found {dt}")
        self.law = law
        self.dt = dt
        self.route = route
        self.model = KinematicModel(route.v_max)
        self.index = 0
        x, y, w = np.asarray(cell_center(route.cells[0], route.h) if z0 is None else z0, dtype=float).tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(w)):
            raise ValueError(f"z0 must be three finite numbers (m), found {z0!r}")
        self._z: Vec3 = (x, y, w)  # m, the model's position
        self._cell: Cell | None = None  # the cell of z when `_field` was looked up; None: look it up
        self._field: CellField | None = None  # the field of route position `index`

    @property
    def z(self) -> FloatArray:
        """The kinematic model's position (m), as a new array."""
        return np.array(self._z)

    def set_route(self, route: Route) -> None:
        """Follow a new route (from the planner) from where z is now."""
        self.route = route
        self.model = KinematicModel(route.v_max)
        self.index = route.advance(self._z, 0)
        self._cell = None

    @property
    def at_goal_cell(self) -> bool:
        """Whether z is in the route's last cell."""
        return self.index == len(self.route) - 1

    def tick(self, t: float, r: Sequence[float], r_dot: Sequence[float]) -> Tick:
        """One control step at time t (s) with the vehicle at r (m) moving at r_dot (m/s): floats are the
        fast form, numpy arrays work too."""
        z = self._z
        cell = cell_of(z, self.route.h)
        if cell != self._cell:  # the same cell gives the same index: Route.advance is idempotent
            self.index = self.route.advance_to(cell, self.index)
            self._field = self.route.cell_field(self.index)
            self._cell = cell
        v = self._field.velocity(z)
        u_a = self.law.tick_command(v, z, r, r_dot)
        self._z = self.model.tick_step(z, v, self.dt)
        return Tick(t, z, v, r, r_dot, u_a, cell, self.index)
