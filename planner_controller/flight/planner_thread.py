"""The 10 Hz planner thread of the realtime mode (DESIGN.md "Two clock modes"; thesis section 6.1).

A thin shell around `MissionPlanner.update`: the control loop writes the latest (t, z, r) with `set_state`
and polls `latest()` for a new route; the thread wakes on absolute deadlines t0 + n*period (never a relative
sleep), runs one update on the state it finds, and publishes the result. Both sides exchange data under one
short lock; the planner itself is touched only by this thread while it runs (its events are moved to the
thread's own queue after each update, so `events()` never waits for a replan).

A wake-up later than the next deadline skips the deadlines it missed (counted in `missed`) instead of
running a burst of updates on stale state; every wake-up records its lateness (s past its deadline).
In lockstep the control loop calls `MissionPlanner.update` itself on simulated-time ticks; this thread is
for realtime only. Usage: fly the route of `planner.start(t)`, then `start()` the thread; each control tick,
`set_state(t, z, r)` and, when `latest()` has a newer version, fly its route; `events()` from time to time;
`stop()` at the end (and check `error`). `poll` does the per-tick part for a `vehicle.Vehicle`, whose route
source the thread is in a realtime run, and raises `error` there.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from planner_controller.control.vehicle import DEFAULT_PLANNER_PERIOD_S
from planner_controller.plan import PlanUpdate

PERIOD_S = DEFAULT_PLANNER_PERIOD_S  # s, the planner period unless the scenario's [run] planner_period_s says


class Planner(Protocol):
    """What the thread needs of a planner (MissionPlanner has it)."""

    def update(self, t: float, z: ArrayLike, r: ArrayLike) -> PlanUpdate | None: ...

    def events(self) -> list[dict[str, Any]]: ...

    @property
    def finished(self) -> bool: ...

    @property
    def holding(self) -> bool: ...


class PlannerThread:
    """Runs `planner.update` every `period` seconds on absolute deadlines (module docstring).

    `clock` (s, monotonic) and `wait` (wait up to a timeout in s; True means stop) are injectable so that a
    test can drive the thread with a fake clock; by default they are `time.monotonic` and the stop event.
    """

    def __init__(
        self,
        planner: Planner,
        period: float = PERIOD_S,
        clock: Callable[[], float] = time.monotonic,
        wait: Callable[[float], bool] | None = None,
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"planner period must be > 0 s, found {period}")
        self.planner = planner
        self.period = period  # s
        self._clock = clock
        self._stop = threading.Event()
        self._wait = wait or self._stop.wait
        self._lock = threading.Lock()
        self._published = threading.Condition(self._lock)
        self._state: tuple[float, np.ndarray, np.ndarray] | None = None
        self._latest: PlanUpdate | None = None
        self._version = 0
        self._done = False  # the thread has ended
        self._finished = planner.finished
        self._holding = planner.holding
        self._events: list[dict[str, Any]] = []
        self._thread = threading.Thread(target=self._run, name="planner", daemon=True)
        self.lateness: list[float] = []  # s, each wake-up's delay past its deadline
        self.missed = 0  # deadlines skipped because an update overran them
        self.updates = 0  # updates run
        self.busy = False  # an update is running now (read without the lock by the realtime loop's timing)
        self.error: Exception | None = None  # what stopped the thread, if it failed
        self._flown = 0  # version of the last route `poll` handed out

    # ---- the control loop's side ------------------------------------------------------------------------

    def set_state(self, t: float, z: ArrayLike, r: ArrayLike) -> None:
        """The newest simulated time (s), kinematic model position z and vehicle position r (m)."""
        state = (float(t), np.array(z, dtype=float), np.array(r, dtype=float))
        with self._lock:
            self._state = state

    def latest(self) -> tuple[int, PlanUpdate | None]:
        """(version, route): the version counts the routes published so far (0: none yet)."""
        with self._lock:
            return self._version, self._latest

    def poll(self, k: int, t: float, z: ArrayLike, r: ArrayLike) -> PlanUpdate | None:
        """The vehicle's side (vehicle.RouteSource): publish tick k's (t, z, r); the route published since the
        last poll, if any. Raises what stopped the thread, so the run ends on the tick after the failure."""
        self.set_state(t, z, r)
        if self.error is not None:
            raise self.error
        version, plan = self.latest()
        if version == self._flown:
            return None
        self._flown = version
        return plan

    def wait_for(self, version: int, timeout: float) -> int:
        """Block until a route newer than `version` is published, the thread ends, or `timeout` (s) passes;
        returns the version then current."""
        with self._published:
            self._published.wait_for(lambda: self._version > version or self._done, timeout)
            return self._version

    def events(self) -> list[dict[str, Any]]:
        """The planner's events since the last call, oldest first."""
        with self._lock:
            out, self._events = self._events, []
        return out

    @property
    def finished(self) -> bool:
        """Whether the planner's mission was finished after the last update."""
        with self._lock:
            return self._finished

    @property
    def holding(self) -> bool:
        """Whether the planner held, only a safety obligation left, after the last update."""
        with self._lock:
            return self._holding

    def start(self) -> None:
        """Start the thread; its first update is one period from now."""
        self._thread.start()

    def stop(self, timeout: float | None = 5.0) -> None:
        """Ask the thread to stop and wait for it (s); safe to call twice or before start."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        """Whether the thread is running."""
        return self._thread.is_alive()

    # ---- the thread --------------------------------------------------------------------------------------

    def _run(self) -> None:
        t0 = self._clock()
        n = 1
        try:
            while not self._stop.is_set():
                deadline = t0 + n * self.period
                remaining = deadline - self._clock()
                if remaining > 0 and self._wait(remaining):
                    break
                if self._stop.is_set():
                    break
                self.lateness.append(self._clock() - deadline)
                self._step()
                now = self._clock()
                due = math.floor((now - t0) / self.period) + 1  # the first deadline still ahead
                self.missed += max(0, due - (n + 1))
                n = max(n + 1, due)
        except Exception as exc:  # handed to the control loop, which ends the run with it
            self.error = exc
        finally:
            with self._published:
                self._done = True
                self._published.notify_all()

    def _step(self) -> None:
        with self._lock:
            state = self._state
            finished = self._finished
        if state is None or finished:
            return
        t, z, r = state
        self.busy = True
        try:
            update = self.planner.update(t, z, r)
        finally:
            self.busy = False
        self.updates += 1
        events = self.planner.events()
        finished = self.planner.finished
        holding = self.planner.holding
        with self._published:
            self._finished = finished
            self._holding = holding
            self._events.extend(events)
            if update is not None:
                self._latest = update
                self._version += 1
                self._published.notify_all()
