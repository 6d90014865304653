"""Gain tuning on the quadrotor FMU: the ramp objective of thesis section 6.2 and the route objective.

The thesis tuned its PD gains (Table 1) with Simulink Design Optimization in about 2 hours: the nonlinear
quadrotor tracked a ramp of slope 0.25 inside upper and lower error bounds (figure 24). Here the same
experiment is a pure cost function of the gains, evaluated on the FMU that flies the missions, through the
controller code that flies them (`AccelerationLaw.command`, and `RouteFollower` for routes).

Objectives (both minimized):

- ``ramp``: the reference z(t) = z0 + s t on each axis (s = 0.25 m/s), the vehicle at rest at z0. Cost =
  integral of |r - z|^2 dt (m^2 s) + penalty_weight * integral of the squared excess of each axis's error
  over an envelope (figure 24's bounds: looser before a settling time, tight after). A run whose error
  passes `divergence` stops there and scores the rest of its ticks as if it stayed at that error, so the
  cost stays finite and ordered.
- ``route``: minus the largest v_max (m/s) at which the scenario's route flies to its goal without the
  vehicle coming closer than `margin` (m) to any cell outside the route, found by bisection. The speed
  returned is the lower end of the final bracket: one that was flown and passed, never a midpoint guess.

Search spaces: each law declares its own box (`laws.Law.search_space`; the PD and ASR boxes, and why they
are what they are, are in laws.py). A law with an input bound (the ASR's) keeps every point of its ramp box
inside it, and its `speed_limit` caps the route bisection's speeds, so no evaluated, let alone returned,
point violates it; `tune` checks the returned one (`Law.input_check`).

Optimizer: `scipy.optimize.differential_evolution`. The costs are not smooth (the clamp |u_a| <= u_max,
the tilt and thrust limits, the envelope's corner, and a step function of the gains for the route's
bisection), so gradient methods stall; the search space is a small box (2 or 4 parameters) with a
plateau where the clamp makes the response minimum-time, so a population method is the safe choice. DE
also evaluates a whole generation at once, which is what parallel workers need, and its only randomness
is its seeded Generator: with ``updating="deferred"`` every generation is scored as a batch and the
result depends only on the seed, not on the number of workers or on which worker finishes first
(`Engine.map` returns results in input order). No polish: L-BFGS-B on these costs stopped at once on its
projected-gradient test (kinks, and the kp bound is active), so it only spent evaluations.

Stepping: each worker process steps its own `plant_fmu.plant.Plant` in-process. Measured on this
project's 2-core machine (`python -m bench.tune`: the 8 s ramp, 1,600 ticks, law and plant together),
13 to 16 us per tick with Plant directly, 45 to 170 us with PlantServer over InProcessTransport in a thread
(the codec and a thread hand-off per message), 84 to 183 us through a `python -m plant_fmu` process over UDP
(two processes per evaluation on two cores), the spread being other load on the machine. All three give
bit-identical trajectories, so the fastest one is used: 3 to 13 times faster than the other two.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from enum import Enum
from multiprocessing.util import Finalize
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from planner_controller.control.controller import FixedRoute, RouteFollower
from planner_controller.control.interface import AccelerationLaw, BoundReport
from planner_controller.control.laws import SearchSpace, kinds, law_class, table_defaults
from planner_controller.control.vector_field import DEFAULT_GAINS, Route
from planner_controller.control.vehicle import DEFAULT_PLANNER_PERIOD_S, ClockedPlanner, Vehicle, planner_ticks
from planner_controller.exits import ExitStatus
from planner_controller.grid import Cell
from planner_controller.scenario import DEFAULT_FMU, Scenario
from plant_fmu.contract import frame_offset
from plant_fmu.plant import InitialState, Plant, PlantError

FloatArray = NDArray[np.float64]

OBJECTIVES = ("ramp", "route")
DEFAULT_MAX_EVALS = {"ramp": 4000, "route": 160}  # evaluations; the ramp converges in about 600
POPSIZE = {"ramp": 8, "route": 5}  # DE population per parameter; a route evaluation is ~7 flights
MIN_MEMBERS = 5  # scipy's smallest DE population
ROUTE_SLACK_S = 10.0  # s a route flight may take beyond its nominal duration


class TuneError(ValueError):
    """A tuning request that cannot run; the message is one line naming the option or file."""


class PlantFailure(RuntimeError):
    """The FMU failed while scoring a point; one string, so it crosses back from a worker process."""


class ConstraintViolation(RuntimeError):
    """A point of the search that breaks its law's input bound (a bug, never a user error)."""


def _check_choice(option: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise TuneError(f"{option}: expected one of {', '.join(choices)}, found {value!r}")


# ---- the ramp of thesis section 6.2 ------------------------------------------------------------------------


@dataclass(frozen=True)
class Envelope:
    """Symmetric bounds on each axis's tracking error r_i - z_i, after thesis figure 24.

    The thesis shows figure 24 as an image only, without numbers. These defaults are the tightest round
    numbers that Table 1's gains meet on this repo's quadrotor FMU (their peak error is 0.146 m, and
    below 0.04 m after 3 s), since Simulink Design Optimization stops at the first point inside its bounds.
    """

    settle_time: float = 3.0  # s, when the tight bound starts
    start_width: float = 0.15  # m, |r_i - z_i| allowed before settle_time
    final_width: float = 0.05  # m, |r_i - z_i| allowed from settle_time on

    def __post_init__(self) -> None:
        if not (math.isfinite(self.settle_time) and self.settle_time >= 0.0):
            raise TuneError(f"envelope settle_time must be >= 0 s, got {self.settle_time!r}")
        if not (0.0 < self.final_width <= self.start_width < math.inf):
            raise TuneError(f"envelope widths need 0 < final_width <= start_width, got {self.final_width!r} "
                            f"and {self.start_width!r}")

    def width(self, t: FloatArray) -> FloatArray:
        """Allowed |r_i - z_i| (m) at times t (s)."""
        return np.where(np.asarray(t) < self.settle_time, self.start_width, self.final_width)


@dataclass(frozen=True)
class Ramp:
    """The ramp experiment: z(t) = z0 + slope * t on every axis, the vehicle at rest at z0 at t = 0."""

    slope: float = 0.25  # m/s per axis (thesis section 6.2)
    duration: float = 8.0  # s
    dt: float = 0.005  # s, the control tick
    z0: tuple[float, float, float] = (0.0, 0.0, 5.0)  # m, start of the reference and of the vehicle
    envelope: Envelope = field(default_factory=Envelope)
    penalty_weight: float = 100.0  # 1, weight of the squared excess over the envelope against the ISE
    divergence: float = 1.0  # m, an axis error at which a run is stopped and scored as staying there

    def __post_init__(self) -> None:
        for name in ("slope", "duration", "dt", "divergence"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise TuneError(f"ramp {name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.penalty_weight) and self.penalty_weight >= 0.0):
            raise TuneError(f"ramp penalty_weight must be >= 0, got {self.penalty_weight!r}")
        if self.divergence <= self.envelope.start_width:
            raise TuneError("ramp divergence must exceed the envelope's start width")

    @property
    def ticks(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def velocity(self) -> FloatArray:
        """v of the reference (m/s), the same on every axis."""
        return np.full(3, self.slope)

    @property
    def speed(self) -> float:
        """|v| (m/s) of the reference: slope * sqrt(3)."""
        return self.slope * math.sqrt(3.0)

    def times(self) -> FloatArray:
        """t_k = k dt (s) for every tick."""
        return np.arange(self.ticks) * self.dt

    def reference(self, t: FloatArray) -> FloatArray:
        """z(t) (m), shape (len(t), 3)."""
        return np.asarray(self.z0) + np.asarray(t)[:, None] * self.velocity


@dataclass(frozen=True)
class RampCost:
    """The ramp cost and its parts."""

    ise: float  # m^2 s, integral of |r - z|^2
    penalty: float  # m^2 s, penalty_weight * integral of the squared excess over the envelope
    diverged: bool  # the run was stopped at `divergence`

    @property
    def total(self) -> float:
        return self.ise + self.penalty


def ramp_cost(ramp: Ramp, error: FloatArray) -> RampCost:
    """Cost of a ramp run from its error r - z (m) at ticks 0, 1, ... (rows; fewer than ramp.ticks if the
    run was stopped at the divergence limit, and then the missing ticks count at that limit on every axis).

    Rectangle rule over the ticks: the error is sampled when each command is computed.
    """
    error = np.asarray(error, dtype=float).reshape(-1, 3)
    n = ramp.ticks
    if len(error) > n:
        raise TuneError(f"ramp error has {len(error)} rows, the ramp has {n} ticks")
    full = np.full((n, 3), ramp.divergence)
    full[:len(error)] = error
    ise = ramp.dt * float(np.sum(full**2))
    excess = np.maximum(np.abs(full) - ramp.envelope.width(ramp.times())[:, None], 0.0)
    penalty = ramp.penalty_weight * ramp.dt * float(np.sum(excess**2))
    return RampCost(ise=ise, penalty=penalty, diverged=len(error) < n)


class Stepper(Protocol):
    """A plant stepped with held commands: what the objectives need from the FMU."""

    def reset(self, pos0: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        """Start at rest at pos0 (m); returns position (m) and velocity (m/s)."""

    def step(self, t: float, dt: float, accel: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        """Hold accel (m/s^2) over [t, t + dt]; returns position and velocity at t + dt."""


@dataclass(frozen=True)
class RampResponse:
    """One ramp run: the reference z, the vehicle r and the commands u_a at each tick flown."""

    t: FloatArray  # s, (m,)
    z: FloatArray  # m, (m, 3)
    r: FloatArray  # m, (m, 3)
    u_a: FloatArray  # m/s^2, (m, 3)

    @property
    def error(self) -> FloatArray:
        """r - z (m), (m, 3)."""
        return self.r - self.z


def fly_ramp(law: AccelerationLaw, ramp: Ramp, stepper: Stepper) -> RampResponse:
    """Track the ramp with `law` on the plant; stops early where an axis error passes ramp.divergence or the
    state is not finite (that tick is not recorded)."""
    n, dt, limit = ramp.ticks, ramp.dt, ramp.divergence
    t = ramp.times()
    z = ramp.reference(t)
    zs = z.tolist()
    v = ramp.velocity
    pos, vel = stepper.reset(ramp.z0)
    r_hist, u_hist = np.empty((n, 3)), np.empty((n, 3))
    flown = n
    for k in range(n):
        zk = zs[k]
        # plain float comparisons, false for NaN: this check is per tick, and numpy on 3-vectors is slower
        px, py, pz = pos
        if not (abs(px - zk[0]) <= limit and abs(py - zk[1]) <= limit and abs(pz - zk[2]) <= limit):
            flown = k
            break
        u = law.command(v, z[k], pos, vel)
        r_hist[k], u_hist[k] = pos, u
        pos, vel = stepper.step(float(t[k]), dt, u)
    return RampResponse(t[:flown], z[:flown], r_hist[:flown], u_hist[:flown])


# ---- the route ---------------------------------------------------------------------------------------------


def clear_of_unassigned(r: Sequence[float], assigned: frozenset[Cell], h: float, margin: float) -> bool:
    """Whether every point within `margin` (m, per axis) of r (m) lies in an assigned cell of size h (m)."""
    lo = [math.floor((c - margin) / h) for c in r]
    hi = [math.floor((c + margin) / h) for c in r]
    return all((i, j, k) in assigned for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)
               for k in range(lo[2], hi[2] + 1))


class FlightOutcome(Enum):
    """How one route flight of the route objective ended."""

    GOAL = "goal"  # z and r held the goal cell for `hold` s, never within `margin` of another cell
    LEFT_CELLS = "left_cells"  # r came within `margin` of a cell outside the route
    TIMEOUT = "timeout"  # not at the goal within the nominal duration plus ROUTE_SLACK_S
    DIVERGED = "diverged"  # the plant's state stopped being finite


@dataclass(frozen=True)
class SpeedSearch:
    """How the route objective bisects v_max, and the clearance a flight must keep."""

    margin: float = 0.05  # m, clearance the vehicle must keep from every cell outside the route
    v_lo: float = 0.2  # m/s, lowest speed tried
    v_hi: float = 2.5  # m/s, highest speed tried
    tolerance: float = 0.025  # m/s, width of the final bisection bracket

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise TuneError(f"route margin must be a number >= 0 m, got {self.margin!r}")
        if not (0.0 < self.v_lo < self.v_hi < math.inf and self.tolerance > 0.0):
            raise TuneError(f"route bisection needs 0 < v_lo < v_hi and tolerance > 0, got {self.v_lo!r}, "
                            f"{self.v_hi!r}, {self.tolerance!r}")


@dataclass(frozen=True)
class RouteTask:
    """A scenario's fixed route, and how the route objective flies it."""

    cells: tuple[Cell, ...]  # the route, face-adjacent cells
    h: float  # m, cell size
    hold: float  # s, how long z and r must stay in the goal cell
    dt: float  # s, control tick
    search: SpeedSearch = field(default_factory=SpeedSearch)
    planner_period_s: float = DEFAULT_PLANNER_PERIOD_S  # s, the route planner's period, as in a run

    def __post_init__(self) -> None:
        if not self.search.margin < self.h / 2.0:
            raise TuneError(f"route margin must be below h/2 = {self.h / 2.0:g} m, "
                            f"got {self.search.margin!r}")

    def ticks(self, v_max: float) -> int:
        """Ticks allowed for one flight at v_max (m/s): the exit field's time through every cell, the hold
        and ROUTE_SLACK_S."""
        nominal = len(self.cells) * self.h / (DEFAULT_GAINS.exit_ratio * v_max)
        return int(math.ceil((nominal + self.hold + ROUTE_SLACK_S) / self.dt))


# How a vehicle's stop, under fly_route's hazard, ends a route flight
OUTCOMES = {ExitStatus.GOAL: FlightOutcome.GOAL, ExitStatus.COLLISION: FlightOutcome.LEFT_CELLS,
            ExitStatus.NAN_VALUE: FlightOutcome.DIVERGED, ExitStatus.TIMEOUT: FlightOutcome.TIMEOUT}


def fly_route(law: AccelerationLaw, task: RouteTask, v_max: float, stepper: Stepper) -> FlightOutcome:
    """Fly the route at v_max (m/s) on the tick a lockstep run flies (vehicle.Vehicle with a FixedRoute every
    planner period of simulated time), stopped once r leaves the route's cells or stops being finite."""
    assigned = frozenset(task.cells)
    planner = FixedRoute(task.cells, task.h, v_max, task.hold)
    # the law alone is measured: z does not wait for the vehicle (controller.py), or a speed search would
    # find the wait's margin rather than the law's
    follower = RouteFollower(Route(task.cells, v_max, task.h), law, task.dt, wait_limit=0.0)

    def hazard(r: Sequence[float]) -> ExitStatus | None:
        if not (math.isfinite(r[0]) and math.isfinite(r[1]) and math.isfinite(r[2])):
            return ExitStatus.NAN_VALUE
        if not clear_of_unassigned(r, assigned, task.h, task.search.margin):
            return ExitStatus.COLLISION
        return None

    source = ClockedPlanner(planner, planner_ticks(task.planner_period_s, task.dt))
    vehicle = Vehicle(follower, source, task.ticks(v_max) * task.dt, hazard)
    pos, vel = stepper.reset(tuple(follower.z))
    r, r_dot = pos, vel  # the tick takes them as they come (floats), as the lockstep loop does
    k = 0
    while (tick := vehicle.step(k, r, r_dot)) is not None:
        pos, vel = stepper.step(tick.t, task.dt, tick.u_a)
        r, r_dot = pos, vel
        k += 1
    if vehicle.error is not None:
        raise vehicle.error
    return OUTCOMES[vehicle.status]


@dataclass(frozen=True)
class Bisection:
    """The largest safe speed found, and every speed flown on the way."""

    v_safe: float  # m/s, a speed that was flown and passed; 0 when none did
    flights: tuple[tuple[float, bool], ...]  # (v_max m/s, passed), in order


def max_safe_speed(is_safe: Callable[[float], bool], lo: float, hi: float, tolerance: float) -> Bisection:
    """Bisection for the largest speed in [lo, hi] (m/s) that `is_safe`, assuming safety is lost once, at
    one speed. Returns the lower end of the final bracket (width <= tolerance), which was flown and passed.

    The top is flown first and the bottom only if no speed above it passed: the slowest flight is the
    longest one.
    """
    flights: list[tuple[float, bool]] = []

    def fly(v: float) -> bool:
        ok = bool(is_safe(v))
        flights.append((v, ok))
        return ok

    if hi < lo:
        return Bisection(0.0, ())
    if fly(hi):
        return Bisection(hi, tuple(flights))
    passed = False
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        if fly(mid):
            lo, passed = mid, True
        else:
            hi = mid
    if not (passed or fly(lo)):
        return Bisection(0.0, tuple(flights))
    return Bisection(lo, tuple(flights))


# ---- one FMU per process -----------------------------------------------------------------------------------

_PLANTS: dict[tuple[str, tuple[tuple[str, str], ...]], Plant] = {}
_OWNER = 0  # pid of the process whose plants _PLANTS holds


def _plant(fmu: Path, variables: tuple[tuple[str, str], ...]) -> Plant:
    """This process's instance of the FMU, opened on first use and closed when the process exits."""
    global _PLANTS, _OWNER
    if os.getpid() != _OWNER:
        # A forked worker inherits its parent's plants: it forgets them without closing, since their
        # extraction folders belong to the parent.
        _PLANTS, _OWNER = {}, os.getpid()
        Finalize(None, close_plants, exitpriority=0)
    key = (str(fmu), variables)
    plant = _PLANTS.get(key)
    if plant is None:
        plant = _PLANTS[key] = Plant(fmu, dict(variables), instance_name=f"tune-{os.getpid()}")
    return plant


def close_plants() -> None:
    """Close every FMU instance this process opened for tuning."""
    if os.getpid() == _OWNER:
        while _PLANTS:
            _PLANTS.popitem()[1].close()


@dataclass
class PlantStepper:
    """The Stepper of an in-process Plant, with the scenario's parameter overrides and yaw."""

    plant: Plant
    parameters: dict[str, float]
    yaw: float = 0.0  # rad

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, world minus FMU frame (contract.frame_offset)

    def reset(self, pos0: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        s = self.plant.reset(parameters=self.parameters, initial=InitialState(pos=tuple(pos0), yaw=self.yaw))
        self.offset = frame_offset(self.plant.binding.variables, pos0, s.pos)
        return self._world(s.pos), s.vel

    def step(self, t: float, dt: float, accel: Sequence[float]) -> tuple[Sequence[float], Sequence[float]]:
        s = self.plant.step(t, dt, accel, self.yaw)
        return self._world(s.pos), s.vel

    def _world(self, pos: Sequence[float]) -> tuple[float, float, float]:
        return (pos[0] + self.offset[0], pos[1] + self.offset[1], pos[2] + self.offset[2])


# ---- what is tuned, and how it is scored -------------------------------------------------------------------


@dataclass(frozen=True)
class Evaluation:
    """The score of one point of the search space."""

    cost: float  # the objective: m^2 s on the ramp, -v_max (m/s) on a route
    ramp: RampCost | None = None  # ramp objective: the parts of the cost
    v_max: float | None = None  # m/s, route objective: the largest safe speed (0: none)
    flights: tuple[tuple[float, bool], ...] = ()  # route objective: the bisection's flights


@dataclass(frozen=True)
class Problem:
    """One tuning problem: a controller, an objective, the plant it runs on, and the search box.

    Callable on a point x of the box (the cost, for the optimizer) and picklable, so worker processes can
    score points: each opens the FMU once (`_plant`).
    """

    controller: str  # a registered law's name (laws.kinds())
    objective: str  # "ramp" or "route"
    fmu: Path  # plant FMU
    u_max: float  # m/s^2, acceleration limit of the law
    start_gains: tuple[tuple[str, float], ...]  # the scenario's gains (the search starts there)
    parameters: tuple[tuple[str, float], ...] = ()  # FMU parameter overrides
    variables: tuple[tuple[str, str], ...] = ()  # contract name -> FMU variable name
    yaw: float = 0.0  # rad, held yaw command
    bound_speed: float = 0.6  # m/s, v_max at which a law's input bound must hold on the ramp objective
    ramp: Ramp = field(default_factory=Ramp)
    route: RouteTask | None = None  # the route objective's route

    def __post_init__(self) -> None:
        _check_choice("--controller", self.controller, kinds())
        _check_choice("--objective", self.objective, OBJECTIVES)
        for name in ("u_max", "bound_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise TuneError(f"{name} must be a finite number > 0, got {value!r}")
        if self.objective == "route" and self.route is None:
            raise TuneError("the route objective needs a route (a scenario with a [route] section)")

    @property
    def space(self) -> SearchSpace:
        """The law's search space for this objective (`laws.Law.search_space`)."""
        return law_class(self.controller).search_space(self.objective, self.u_max, self.bound_speed)

    @property
    def names(self) -> tuple[str, ...]:
        """The coordinates of the search space."""
        return self.space.names

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return list(self.space.bounds)

    def point(self, gains: dict[str, float]) -> FloatArray:
        """The point of the box for the law's parameters `gains`, clipped into the box."""
        lo, hi = np.array(self.bounds).T
        return np.clip(np.array(self.space.point(gains), dtype=float), lo, hi)

    def start(self) -> FloatArray:
        return self.point(dict(self.start_gains))

    def gains(self, x: Sequence[float]) -> dict[str, float]:
        """The controller keys of a gains file for point x."""
        return self.space.gains(x)

    def law(self, x: Sequence[float]) -> AccelerationLaw:
        """A fresh law for one flight at point x, with the problem's u_max."""
        dt = self.ramp.dt if self.objective == "ramp" else self.route.dt
        return law_class(self.controller).build({**self.gains(x), "u_max": self.u_max}, dt)

    def stepper(self) -> PlantStepper:
        return PlantStepper(_plant(self.fmu, self.variables), dict(self.parameters), self.yaw)

    def evaluate(self, x: Sequence[float]) -> Evaluation:
        stepper = self.stepper()
        if self.objective == "ramp":
            cost = ramp_cost(self.ramp, fly_ramp(self.law(x), self.ramp, stepper).error)
            return Evaluation(cost=cost.total, ramp=cost)
        task, search = self.route, self.route.search
        hi = min(search.v_hi, self.law(x).speed_limit())  # where the law's input bound would break
        found = max_safe_speed(lambda v: fly_route(self.law(x), task, v, stepper) is FlightOutcome.GOAL,
                               search.v_lo, hi, search.tolerance)
        return Evaluation(cost=-found.v_safe, v_max=found.v_safe, flights=found.flights)

    def __call__(self, x: Sequence[float]) -> float:
        """The cost of point x. A PlantError becomes PlantFailure: exceptions with several constructor
        arguments do not survive the trip from a worker process back to the client."""
        try:
            return self.evaluate(x).cost
        except PlantError as exc:
            raise PlantFailure(f"the plant failed at {self.gains(x)}: {exc}") from None

    def bound_report(self, x: Sequence[float], evaluation: Evaluation) -> BoundReport | None:
        """The law's input bounds at the speed the gains are meant for (bound_speed on the ramp, the safe
        v_max on a route); None for a law without one, or for a route point that found no safe speed."""
        speed = self.bound_speed if self.objective == "ramp" else evaluation.v_max
        if not speed:
            return None
        return self.law(x).input_check(speed)


def problem_for(controller: str, objective: str, scenario: Scenario | None = None, fmu: Path | None = None,
                ramp: Ramp | None = None, search: SpeedSearch | None = None,
                names: dict[str, str] | None = None) -> Problem:
    """The tuning problem of a scenario (or of the defaults, for the ramp without one).

    The scenario gives the plant (FMU, parameters, name map, yaw), u_max, the start gains, v_max (the ASR
    bound on the ramp holds at the larger of it and the ramp's speed) and, for the route objective, the route
    with its cell size, hold and dt; `names` (--map) go over its name map. Raises TuneError, one line, for what
    the user can fix.
    """
    _check_choice("--controller", controller, kinds())
    _check_choice("--objective", objective, OBJECTIVES)
    ramp = ramp or Ramp()
    if scenario is None:
        if objective == "route":
            raise TuneError("--objective route: expected --scenario FILE with a [route] section, found none")
        spec, plant_fmu, params, variables, yaw, v_max = None, DEFAULT_FMU, {}, {}, 0.0, ramp.speed
    else:
        spec, plant_fmu = scenario.controller, scenario.plant.fmu
        params, variables = scenario.plant.parameters, scenario.plant.variables
        yaw, v_max = scenario.vehicle.yaw, scenario.vehicle.v_max
    variables = {**variables, **(names or {})}
    fmu = fmu or plant_fmu
    if not fmu.is_file():
        raise TuneError(f"{fmu}: FMU file not found (run `make fmu` to build this repo's FMUs)")
    task = None
    if objective == "route":
        if scenario.route is None:
            raise TuneError(f"{scenario.path}: route: expected a [route] section for the route objective, "
                            "found none")
        task = RouteTask(cells=scenario.route, h=scenario.environment.cell_size, hold=scenario.run.hold,
                         dt=scenario.run.dt, search=search or SpeedSearch(),
                         planner_period_s=scenario.run.planner_period_s)
    start = table_defaults() if spec is None else spec.params
    u_max, bound_speed = start["u_max"], max(v_max, ramp.speed)
    keys = law_class(controller).search_space(objective, u_max, bound_speed).keys
    return Problem(controller=controller, objective=objective, fmu=fmu, u_max=u_max,
                   start_gains=tuple((key, float(start[key])) for key in keys),
                   parameters=tuple(sorted(params.items())), variables=tuple(sorted(variables.items())),
                   yaw=yaw, bound_speed=bound_speed, ramp=ramp, route=task)


# ---- the optimizer -----------------------------------------------------------------------------------------


MAX_WORKERS = 256  # worker processes, each with its own plant: more would exhaust the machine, not speed it up


@dataclass(frozen=True)
class TuneOptions:
    seed: int = 1  # DE's Generator seed
    workers: int = 1  # worker processes (1: score in this process)
    max_evals: int | None = None  # budget of evaluations (None: DEFAULT_MAX_EVALS of the objective)
    popsize: int | None = None  # DE population per parameter (None: POPSIZE of the objective)
    tol: float = 0.01  # DE's relative convergence tolerance on the population's costs

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise TuneError(f"--seed: expected an integer >= 0, found {self.seed!r}")
        if (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                or not 1 <= self.workers <= MAX_WORKERS):
            raise TuneError(f"--workers: expected an integer in [1, {MAX_WORKERS}], found {self.workers!r}")
        least = 2 * MIN_MEMBERS
        if self.max_evals is not None and (not isinstance(self.max_evals, int) or self.max_evals < least):
            raise TuneError(f"--max-evals: expected an integer >= {least}, found {self.max_evals!r}")
        if self.popsize is not None and (not isinstance(self.popsize, int) or self.popsize < 1):
            raise TuneError(f"popsize: expected an integer >= 1, found {self.popsize!r}")
        if not (math.isfinite(self.tol) and self.tol > 0.0):
            raise TuneError(f"tol: expected a number > 0, found {self.tol!r}")


@dataclass(frozen=True)
class Plan:
    """How DE spends a budget: population size and generations after the initial one."""

    members: int  # population size
    popsize: int  # members per parameter, as scipy counts it
    maxiter: int  # generations after the initial population
    budget: int  # evaluations allowed; members * (maxiter + 1) <= budget


def plan(parameters: int, budget: int, popsize: int) -> Plan:
    """The largest population <= popsize per parameter that leaves room for at least one generation."""
    popsize = max(1, min(popsize, budget // (2 * parameters)))
    members = max(MIN_MEMBERS, popsize * parameters)
    return Plan(members=members, popsize=popsize, maxiter=budget // members - 1, budget=budget)


@dataclass(frozen=True)
class Generation:
    """The best point after one DE generation."""

    index: int  # 1, 2, ... (the initial population is scored before generation 1)
    nfev: int  # evaluations so far (not counting the start point's own)
    cost: float
    x: tuple[float, ...]
    convergence: float  # DE's tol / (std / |mean|) of the population's costs; >= 1 ends the search
    wall_time: float  # s since tune() started


@dataclass(frozen=True)
class Scored:
    """One point DE scored."""

    x: tuple[float, ...]
    cost: float
    wall_time: float  # s since tune() started, when its batch came back


@dataclass(frozen=True)
class TuneResult:
    problem: Problem
    options: TuneOptions
    plan: Plan
    x: tuple[float, ...]  # the best point
    best: Evaluation
    start_x: tuple[float, ...]
    start: Evaluation
    generations: tuple[Generation, ...]
    evaluations: tuple[Scored, ...]  # every point DE scored, in the order it asked
    nfev: int  # DE's evaluations (the start point's and the best point's re-evaluation not counted)
    converged: bool  # DE met its tolerance before the budget ran out
    message: str  # DE's
    wall_time: float  # s
    bound: BoundReport | None  # ASR: the input bound at the returned point

    @property
    def gains(self) -> dict[str, float]:
        return self.problem.gains(self.x)


@contextmanager
def evaluation_map(workers: int) -> Iterator[Callable]:
    """A map-like callable scoring points on the engine's `workers` local processes (engine.py, the one the
    sweeps and the experiments fly on; the built-in map for 1). `Engine.map` keeps input order, and each
    worker process opens the FMU once (`_plant`)."""
    if workers == 1:
        yield map
        return
    from planner_controller.studies.engine import Engine

    with Engine(workers) as engine:
        yield engine.map


def plan_for(problem: Problem, options: TuneOptions) -> Plan:
    """How DE spends the options' budget (or the objective's default) on the problem."""
    budget = options.max_evals or DEFAULT_MAX_EVALS[problem.objective]
    return plan(len(problem.bounds), budget, options.popsize or POPSIZE[problem.objective])


def tune(problem: Problem, options: TuneOptions | None = None,
         progress: Callable[[Generation, Plan], None] | None = None) -> TuneResult:
    """Minimize the problem's cost by differential evolution from the scenario's gains (module docstring).

    The start point is scored first, here (a bad FMU fails before any worker starts) and seeds DE's
    population; the returned point is scored again here, and must reproduce the cost DE saw.
    """
    from scipy.optimize import differential_evolution

    options = options or TuneOptions()
    started = time.monotonic()
    start_x = problem.start()
    start = problem.evaluate(start_x)
    how = plan_for(problem, options)
    generations: list[Generation] = []

    def record(intermediate_result) -> None:
        res = intermediate_result
        gen = Generation(int(res.nit), int(res.nfev), float(res.fun), tuple(float(v) for v in res.x),
                         float(res.convergence), time.monotonic() - started)
        generations.append(gen)
        if progress is not None:
            progress(gen, how)

    scored: list[Scored] = []

    with evaluation_map(options.workers) as mapper:

        def scoring_map(func: Callable, points) -> list[float]:
            """The worker map, keeping each batch's points and costs in the order DE asked for them."""
            points = [tuple(float(v) for v in x) for x in points]
            costs = list(mapper(func, points))
            now = time.monotonic() - started
            scored.extend(Scored(x, float(c), now) for x, c in zip(points, costs, strict=True))
            return costs

        found = differential_evolution(
            problem, problem.bounds, rng=options.seed, popsize=how.popsize, maxiter=how.maxiter,
            tol=options.tol, updating="deferred", workers=scoring_map, polish=False, x0=start_x,
            init="latinhypercube", callback=record)
    x = tuple(float(v) for v in found.x)
    best = problem.evaluate(x)
    if best.cost != float(found.fun):
        raise PlantFailure(f"{problem.fmu}: the best point scored {best.cost!r} here and "
                           f"{float(found.fun)!r} in the search: the FMU does not reproduce its runs")
    bound = problem.bound_report(x, best)
    if bound is not None and not bound.tight_holds:
        raise ConstraintViolation(f"tuned point breaks the input bound: {bound.summary()}")
    return TuneResult(problem=problem, options=options, plan=how, x=x, best=best, start_x=tuple(start_x),
                      start=start, generations=tuple(generations), evaluations=tuple(scored),
                      nfev=int(found.nfev),
                      converged=bool(found.success), message=str(found.message),
                      wall_time=time.monotonic() - started, bound=bound)
