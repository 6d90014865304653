"""One vehicle's controller tick, the same for every way of flying (DESIGN.md "Two clock modes").

`Vehicle.step(k, r, r_dot)` is tick k of one vehicle: the stop checks on the state just received, the route
source's turn, then the kinematic model and the acceleration law (`RouteFollower.tick`), whose `u_a` is the
command. It serves the lockstep and realtime clock drivers of `runtime.FlightRun` and the tuner's flights
(`tune.fly_route`); a driver owns the clock and the plant link, the vehicle owns neither, so a second
vehicle is a second `Vehicle` on the same driver.

Where routes come from is explicit: a `RouteSource`, either a planner on simulated time (`ClockedPlanner`,
lockstep and tuning: its update every `planner_ticks(period, dt)` ticks) or the realtime planner thread
(`planner_thread.PlannerThread`, on the wall clock with the same period). A source that raises stops the
vehicle at once with `ExitStatus.PLANNER_ERROR`; the exception is kept in `error`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from planner_controller.control.controller import RouteFollower, Tick, route_of
from planner_controller.exits import ExitStatus
from planner_controller.plan import PlanUpdate

FloatArray = NDArray[np.float64]
DEFAULT_PLANNER_PERIOD_S = 0.1  # s, the planner's period: 10 Hz (thesis section 6.1)
DURATION_TOLERANCE_S = 1e-9  # s, k * dt within this of the duration counts as the duration reached


def planner_ticks(period_s: float, dt: float) -> int:
    """Control ticks (of dt s) per planner period (s) in simulated time: the nearest whole number, at least 1."""
    return max(1, round(period_s / dt))


class Planner(Protocol):
    """What a vehicle needs of a planner (MissionPlanner and FixedRoute have it)."""

    def update(self, t: float, z: FloatArray, r: FloatArray) -> PlanUpdate | None: ...

    def events(self) -> list[dict[str, Any]]: ...

    @property
    def finished(self) -> bool: ...

    @property
    def holding(self) -> bool: ...


class RouteSource(Protocol):
    """Where a vehicle's routes come from; `poll` is called once per tick, before the control step."""

    def poll(self, k: int, t: float, z: Sequence[float], r: Sequence[float]) -> PlanUpdate | None:
        """A new route to fly from tick k (time t s, model position z m as three floats, vehicle position r m),
        or None."""

    def events(self) -> list[dict[str, Any]]: ...

    @property
    def finished(self) -> bool: ...

    @property
    def holding(self) -> bool: ...


class ClockedPlanner:
    """A planner on simulated time: its update runs on every `ticks`-th tick after the first."""

    def __init__(self, planner: Planner, ticks: int):
        if ticks < 1:
            raise ValueError(f"planner ticks must be >= 1, found {ticks}")
        self.planner = planner
        self.ticks = ticks

    def poll(self, k: int, t: float, z: Sequence[float], r: Sequence[float]) -> PlanUpdate | None:
        if k == 0 or k % self.ticks:
            return None
        return self.planner.update(t, np.array(z), r)  # the planner's array, made on its turn only

    def events(self) -> list[dict[str, Any]]:
        return self.planner.events()

    @property
    def finished(self) -> bool:
        return self.planner.finished

    @property
    def holding(self) -> bool:
        return self.planner.holding


Hazard = Callable[[Sequence[float]], ExitStatus | None]  # why a vehicle at r (m) must stop, or None


class Vehicle:
    """One vehicle's tick (module docstring): stop checks, the route source's turn, the control step.

    hazard: the driver's check of the vehicle position (a collision in a run, leaving the route's cells in
    tuning); duration: s of simulated time after which the vehicle stops (held safe or timed out);
    on_route: told (plan, t) of every new route, before it is flown.
    """

    def __init__(self, follower: RouteFollower, source: RouteSource, duration: float, hazard: Hazard,
                 on_route: Callable[[PlanUpdate, float], None] | None = None):
        self.follower = follower
        self.source = source
        self.dt = follower.dt  # s
        self.duration = duration  # s
        self.hazard = hazard
        self.on_route = on_route
        self.status = ExitStatus.RUNNING
        self.error: Exception | None = None  # what the route source raised, if it stopped the vehicle
        self.compute_s = 0.0  # s, wall time of the last control step (field, interface, Sigma_k)

    def check(self, t: float, r: Sequence[float]) -> ExitStatus:
        """Why the vehicle must stop at time t (s) at position r (m), if it must."""
        found = self.hazard(r)
        if found is not None:
            return found
        if self.source.finished:
            return ExitStatus.GOAL
        if t >= self.duration - DURATION_TOLERANCE_S:
            return ExitStatus.HELD_SAFE if self.source.holding else ExitStatus.TIMEOUT
        return ExitStatus.RUNNING

    def step(self, k: int, r: Sequence[float], r_dot: Sequence[float]) -> Tick | None:
        """Tick k (at k * dt s) on the vehicle's position r (m) and velocity r_dot (m/s); None once stopped
        (`status` says why)."""
        t = k * self.dt
        if self.status is ExitStatus.RUNNING and k > 0:  # the first tick always flies: a run has a trace
            self.status = self.check(t, r)
        if self.status is not ExitStatus.RUNNING:
            return None
        try:
            plan = self.source.poll(k, t, self.follower.position, r)
        except Exception as exc:  # a planner failure ends the flight now, not at its duration
            self.status, self.error = ExitStatus.PLANNER_ERROR, exc
            return None
        if plan is not None:
            self.follower.set_route(route_of(plan))
            if self.on_route is not None:
                self.on_route(plan, t)
        started = time.perf_counter()
        tick = self.follower.tick(t, r, r_dot)
        self.compute_s = time.perf_counter() - started
        return tick
