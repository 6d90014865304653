"""The mission planner: the receding-horizon LTL planner with its livelock fallback and fine resolver.

Sources: thesis sections 3.2 (Ulusoy & Belta's receding horizon), 5.3 (local plan resolver), 5.4 (Algorithms 1
and 2, the global fallback) and 6.1 (the planner re-plans when the vehicle enters a new cell);
`shared/MATH.md`, "Planning"; `shared/DESIGN.md`, "LTL semantics we fix".

Offline (the constructor, thesis Algorithm 1): the product P = T ⊗ B with its energy, the least-cost global
lasso, checked against the formula with Spot, and the local specification's automaton.

Online (`update`, every planner period): the planner works on the coarse cell of the kinematic model z.

- A *visit*: the route toward a request cell ends in it, so z hovers at its centre; the request counts only
  once the vehicle r is inside that cell too. Then the product state advances (a global request) or the
  request is served and the local specification advances (a local request), and a new route is planned.
  While z waits there for r, nothing is replanned.
- Otherwise a replan happens when z entered a new coarse cell, or when the set of sensed local requests
  (active, unserved, inside the sensing cube) changed.
- Modes (modes.py: the state machine, its transition table and precedence): the receding horizon
  (`receding_horizon.local_step`); when it finds no route, or none that reaches the known cost-to-go, and a
  fine region is near, a fine route (`fine_resolution.fine_route`) flown at the slow speed on cells of size
  h/R until its coarse target cell is reached; when the live-lock detector fires, a global A* route
  (`livelock.LivelockPolicy`) followed until the cost-to-go is strictly below its value at the detection.
  Neither the fine route nor the fallback reacts to local requests (thesis 5.4); both enter no request cell
  but their own goal. The planner holds the mode (one `modes.Mode` value) and the live-lock detector's
  history (`LivelockMemory`); the policies keep nothing.
- Completion, by the kind of what is left of the formula:
  - co-safe: *finished* as soon as the visits decide the formula (a good prefix, e.g. for F(a & F b));
  - recurrence: *finished* after `cycles` returns to an accepting product state (the accepting cycle of
    the lasso);
  - safety only (the product state accepts by holding, e.g. `G !a`, or `F a & G !d` once a is visited):
    the vehicle holds in a cell without a request (serving local requests it senses) and reads ∅ for
    ever; `holding` is then true, and the run flies until its duration ends, with the status `held_safe`.
    The word checked with Spot is the visits followed by ∅^ω.

Events (`events`) are plain dicts ready for events.jsonl; wall-clock replan latencies are their only
non-reproducible field (pass a constant `clock` to make the event log reproducible).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from planner_controller.grid import Cell, cell_center, cell_of
from planner_controller.plan import PlanUpdate
from planner_controller.planning.environment import Environment, LocalRequest
from planner_controller.planning.fine_resolution import fine_route
from planner_controller.planning.livelock import LivelockDetector, LivelockMemory, LivelockParams, LivelockPolicy
from planner_controller.planning.ltl import (
    Buchi,
    Letter,
    decided_satisfied,
    lasso_satisfies,
    prefix_consistent,
    translate,
)
from planner_controller.planning.mission import CompiledMission, MissionSpec, MissionSpecError, compile_mission
from planner_controller.planning.modes import (
    RECEDING_HORIZON,
    FineResolution,
    GlobalFallback,
    Mode,
    PlannerMode,
    RecedingHorizon,
    Transition,
    follow,
    on_cell,
    on_replan,
)
from planner_controller.planning.product import Lasso, PlanningError, ProductState
from planner_controller.planning.receding_horizon import TargetKind, Window, local_step
from planner_controller.stats import percentile_ms


@dataclass(frozen=True)
class _Goal:
    """The request cell the current route ends in."""

    cell: Cell
    kind: TargetKind  # GLOBAL_REQUEST or LOCAL_REQUEST
    request: LocalRequest | None  # for a local request


def _cells(cells: Iterable[Cell]) -> list[list[int]]:
    return [list(c) for c in cells]


def _words(letters: Iterable[Letter]) -> list[list[str]]:
    return [sorted(x) for x in letters]


def _state(p: ProductState) -> list[Any]:
    return [list(p[0]), p[1]]


def verify_visits(formula: str, visits: Iterable[Iterable[str]]) -> dict[str, bool | None]:
    """Check a run's visit sequence (L(start) first) against the formula (DESIGN.md, "LTL semantics").

    mission_consistent: some accepting run of the automaton still extends it; mission_satisfied: True for a
    good prefix (every continuation satisfies the formula), False for a bad one, None when undecided.
    """
    word = [frozenset(v) for v in visits]
    return {"mission_consistent": prefix_consistent(translate(formula), word),
            "mission_satisfied": decided_satisfied(formula, word)}


class MissionPlanner:
    """The planner of one mission (module docstring). Pure: no I/O, no threads; `clock` only times replans."""

    def __init__(
        self,
        env: Environment,
        mission: MissionSpec,
        start: Cell,
        v_max: float,
        v_slow: float,
        clock: Callable[[], float] = time.perf_counter,
        compiled: CompiledMission | None = None,
    ) -> None:
        if not (0 < v_slow <= v_max and math.isfinite(v_max)):
            raise MissionSpecError(f"speeds must satisfy 0 < v_slow <= v_max, found {v_slow}, {v_max} m/s")
        self.env = env
        self.mission = mission
        self.v_max = float(v_max)  # m/s
        self.v_slow = float(v_slow)  # m/s
        self._clock = clock
        compiled = compiled or compile_mission(env, mission, start)  # given: built once, by the run
        self.product, self._spec = compiled.product, compiled.local
        self.start_cell = self.product.ts.start
        self.lasso: Lasso = self.product.global_plan()
        self.plan_verified = lasso_satisfies(mission.formula, self.lasso.prefix_word, self.lasso.cycle_word)
        self._negation: Buchi = translate(f"!({mission.formula})")  # a good prefix leaves it no live state
        self._p: ProductState = self.product.initial_state()
        # accepting product states visited since the last completed cycle: one coming back closes a cycle
        self._cycle_seen: set[ProductState] = {self._p} if self._p in self.product.accepting else set()
        # the mode (modes.py) is this one value; the live-lock policy decides from what it is passed, and the
        # detector's history it needs is this planner's `_watch`
        self._mode: Mode = RECEDING_HORIZON
        self._livelock = LivelockPolicy(env, self.product, mission.fallback)
        self._watch = LivelockMemory(LivelockDetector(LivelockParams(mission.patience)))
        self._fallback_switches = 0  # mode switches into and out of the fallback
        self._goal: _Goal | None = None
        self._last_cell: Cell | None = None
        self._sensed: frozenset[LocalRequest] = frozenset()
        self._visits: list[Letter] = []
        self._served: list[dict[str, Any]] = []
        self._served_set: set[LocalRequest] = set()
        self._together: dict[LocalRequest, set[LocalRequest]] = {}  # requests serviceable at the same time
        self._in_priority_order = True
        self._held: ProductState | None = None  # the product state the last "hold" event was for
        self._events: list[dict[str, Any]] = []
        self._latencies: list[float] = []  # s, wall time of each call (start, update) that returned a route
        self._replans = 0
        self._cycles = 0
        self._finished = False
        self._started = False
        self._call_event: dict[str, Any] | None = None  # this call's replan event, for its latency

    # ---- the public interface ----------------------------------------------------------------------------

    @property
    def mode(self) -> PlannerMode:
        """What produces the current route."""
        return self._mode.kind

    @property
    def product_state(self) -> ProductState:
        """The current state of the product automaton."""
        return self._p

    @property
    def holding(self) -> bool:
        """Whether only a safety obligation is left: the vehicle holds, and the run flies to its duration."""
        return not self._finished and self.product.holds(self._p)

    @property
    def finished(self) -> bool:
        """Whether the mission flew its `cycles` accepting cycles (or its visits decided the formula)."""
        return self._finished

    def start(self, t: float) -> PlanUpdate:
        """The first route, from the centre of the start cell at time t (s); records the global plan."""
        if self._started:
            raise PlanningError("the planner has already started")
        self._started = True
        lasso = self.lasso
        prefix, cycle = _cells(p[0] for p in lasso.prefix), _cells(p[0] for p in lasso.cycle)
        self._emit(t, "plan", prefix=prefix, cycle=cycle,
                   prefix_word=_words(lasso.prefix_word), cycle_word=_words(lasso.cycle_word),
                   cost=lasso.prefix_cost + lasso.cycle_cost, holds=lasso.holds, verified=self.plan_verified)
        cell = self.start_cell
        self._record_visit(t, cell, start=True)
        z = cell_center(cell, self.env.cell_size)
        began = self._clock()
        self._call_event = None
        update = self._hover(cell) if self._finished else self._replan(t, z, cell)
        self._timed(began)
        self._last_cell = cell
        return update

    def update(self, t: float, z: ArrayLike, r: ArrayLike) -> PlanUpdate | None:
        """The planner's step at time t (s) with z the kinematic model and r the vehicle (m).

        Returns a new route, or None to keep flying the current one (module docstring).
        """
        if not self._started:
            raise PlanningError("call start() before update()")
        if self._finished:
            return None
        began = self._clock()
        self._call_event = None
        update = self._step(t, np.asarray(z, dtype=float), r)
        if update is not None:
            self._timed(began)
        return update

    def _step(self, t: float, z: np.ndarray, r: ArrayLike) -> PlanUpdate | None:
        h = self.env.cell_size
        cell = cell_of(z, h)
        goal = self._goal
        if goal is not None and cell == goal.cell:
            self._last_cell = cell
            if cell_of(r, h) != cell:
                return None  # z hovers in the request cell until the vehicle is in it too
            self._arrive(t, goal)
            if self._finished:
                return None  # the route ends in this cell: z keeps hovering there
            return self._replan(t, z, cell)
        entered = cell != self._last_cell
        self._last_cell = cell
        mode = self._mode
        if isinstance(mode, FineResolution):
            return self._fine_step(t, z, cell, entered)
        if isinstance(mode, GlobalFallback):
            return self._fallback_step(t, z, cell, entered)
        return self._receding_horizon_step(t, z, cell, entered)

    # ---- one handler per mode (modes.py, the transition table) --------------------------------------------

    def _receding_horizon_step(self, t: float, z: np.ndarray, cell: Cell, entered: bool) -> PlanUpdate | None:
        """Replan when z entered a new cell or the sensed local requests changed."""
        if not entered and self._sensed_at(t, cell) == self._sensed:
            return None
        return self._replan(t, z, cell)

    def _fine_step(self, t: float, z: np.ndarray, cell: Cell, entered: bool) -> PlanUpdate | None:
        """Committed to the fine route until z enters its coarse target cell; then the receding horizon."""
        if entered:
            self._take(t, on_cell(self._mode, cell, self._p, self._livelock, self._watch))
        if isinstance(self._mode, FineResolution):
            return None
        return self._replan(t, z, cell)

    def _fallback_step(self, t: float, z: np.ndarray, cell: Cell, entered: bool) -> PlanUpdate | None:
        """Follow the A* route (replanned when z left it) until the policy hands back to the receding horizon."""
        if not entered:
            return None
        self._take(t, on_cell(self._mode, cell, self._p, self._livelock, self._watch))
        mode = self._mode
        if isinstance(mode, GlobalFallback):
            if cell in mode.fallback.route:
                return None  # still on the A* route: keep flying it
            return self._fallback_route(t, cell)
        return self._replan(t, z, cell)

    def events(self) -> list[dict[str, Any]]:
        """The events since the last call, oldest first; each {"t": s, "event": name, ...}."""
        out, self._events = self._events, []
        return out

    def verification(self) -> dict[str, Any]:
        """What metrics.json reports about the mission (module docstring and `verify_visits`)."""
        checked = verify_visits(self.mission.formula, self._visits)
        if self.holding:  # the run reads ∅ for ever from here: is visits·∅^ω a word of the formula?
            checked["mission_satisfied"] = lasso_satisfies(self.mission.formula, self._visits, (frozenset(),))
        episodes = self._watch.episodes
        return {
            **checked,
            "holding": self.holding,
            "plan_verified": self.plan_verified,
            "visits": [sorted(v) for v in self._visits],
            "cycles": self._cycles,
            "finished": self._finished,
            "local_requests_served": [dict(s) for s in self._served],
            "local_requests_in_priority_order": self._in_priority_order,
            "replans": self._replans,
            "livelocks_detected": len(episodes),
            "livelock_cells": [list(e.cell) for e in episodes],
            "fallback_switches": self._fallback_switches,
            "replan_latency_p50_ms": percentile_ms(self._latencies, 50),
            "replan_latency_p99_ms": percentile_ms(self._latencies, 99),
        }

    # ---- visits -------------------------------------------------------------------------------------------

    def _arrive(self, t: float, goal: _Goal) -> None:
        """z and r are both in the goal's cell: leave the fallback or fine mode, then visit or serve."""
        self._goal = None
        self._take(t, on_cell(self._mode, goal.cell, self._p, self._livelock, self._watch))
        self._watch.forget()
        if goal.kind is TargetKind.GLOBAL_REQUEST:
            self._p = self.product.advance(self._p, goal.cell)
            self._record_visit(t, goal.cell, start=False)
        elif goal.request is not None and goal.request.active_at(t) and goal.request not in self._served_set:
            self._serve(t, goal.request)

    def _record_visit(self, t: float, cell: Cell, start: bool) -> None:
        labels = self.env.labels(cell)
        self._visits.append(labels)
        self._emit(t, "visit", cell=list(cell), labels=sorted(labels), product_state=_state(self._p),
                   start=start)
        p = self._p
        if p in self.product.accepting and not start:
            # A cycle is closed when an accepting state comes back, whichever it is: with several cells for one
            # request, or several accepting automaton states, the run may settle into a cycle that never
            # returns to the first accepting state it met.
            if p in self._cycle_seen:
                self._cycles += 1
                self._cycle_seen = {p}
                self._emit(t, "cycle", count=self._cycles)
            else:
                self._cycle_seen.add(p)
        if self._cycles >= self.mission.cycles:
            self._finish(t, "cycles")
        elif not prefix_consistent(self._negation, self._visits):
            self._finish(t, "decided")

    def _finish(self, t: float, reason: str) -> None:
        self._finished = True
        self._emit(t, "finished", reason=reason, cycles=self._cycles)

    def _serve(self, t: float, request: LocalRequest) -> None:
        pending = [y for y in self._together.get(request, ()) if y.priority < request.priority
                   and y not in self._served_set and y.active_at(t)]
        if pending:
            self._in_priority_order = False
        self._served_set.add(request)
        if self._spec is not None:
            self._spec = self._spec.advance(request.name)
        entry = {"name": request.name, "t": t, "priority": request.priority, "cell": list(request.cell)}
        self._served.append(entry)
        self._emit(t, "served", name=request.name, cell=list(request.cell), priority=request.priority,
                   more_urgent_pending=sorted(y.name for y in pending))

    # ---- planning ----------------------------------------------------------------------------------------

    def _enabled(self) -> frozenset[str]:
        if self._spec is None:
            return frozenset(r.name for r in self.env.local_requests)
        return self._spec.enabled()

    def _pending(self, t: float) -> list[LocalRequest]:
        return [r for r in self.env.active_local_requests(t) if r not in self._served_set]

    def _sensed_at(self, t: float, cell: Cell) -> frozenset[LocalRequest]:
        window = Window.around(self.env, cell, self.mission.sensor_range)
        return frozenset(r for r in self._pending(t) if window.contains(r.cell))

    def _replan(self, t: float, z: np.ndarray, cell: Cell) -> PlanUpdate:
        """A receding-horizon replan from `cell`, or a fine route or the fallback when it fails (modes.py)."""
        if not self.env.is_free(cell):
            raise PlanningError(f"the receding horizon cannot plan from cell {cell}, which is not free")
        if not isinstance(self._mode, RecedingHorizon):
            raise PlanningError(f"a receding-horizon replan in mode {self._mode.kind.value}")
        self._sensed = self._sensed_at(t, cell)
        enabled = self._enabled()
        serviceable = [r for r in self._sensed if r.name in enabled]
        for r in serviceable:
            self._together.setdefault(r, set()).update(serviceable)
        pending = self._pending(t)
        rng = self.mission.sensor_range
        plan = local_step(self.env, self.product, self._p, cell, rng, pending, enabled)
        fine = None
        if self.mission.fine_resolution:
            fine = fine_route(self.env, self.product, self._p, cell, z, rng, plan, pending, enabled)
        self._take(t, on_replan(self._mode, cell, self._p, plan, fine, self._livelock, self._watch))
        mode = self._mode
        if isinstance(mode, FineResolution):
            route = mode.route
            self._set_goal(route.choice.kind, route.target, route.choice.local_request)
            update = PlanUpdate(route.cells, route.cell_size, self.v_slow, mode.kind.value)
            self._replanned(t, cell, route.choice.kind, route.target, update)
            return update
        if isinstance(mode, GlobalFallback):
            return self._fallback_route(t, cell)
        if plan.kind is TargetKind.HOLD and self._held != self._p:
            self._held = self._p
            self._emit(t, "hold", cell=list(plan.target), product_state=_state(self._p))
        if plan.kind is TargetKind.NONE or plan.target is None:
            self._goal = None
            self._call_event = self._emit(t, "no_route", cell=list(cell), product_state=_state(self._p),
                                          latency_ms=None)
            return self._hover(cell)
        self._set_goal(plan.kind, plan.target, plan.choice.local_request)
        update = PlanUpdate(plan.route, self.env.cell_size, self.v_max, mode.kind.value)
        self._replanned(t, cell, plan.kind, plan.target, update)
        return update

    def _fallback_route(self, t: float, cell: Cell) -> PlanUpdate:
        mode = self._mode
        if not isinstance(mode, GlobalFallback):
            raise PlanningError("no fallback route is being followed")
        self._mode, route = follow(mode, cell, self._livelock)
        goal = mode.fallback.goal
        self._goal = _Goal(goal, TargetKind.GLOBAL_REQUEST, None)
        update = PlanUpdate(route, self.env.cell_size, self.v_max, self._mode.kind.value)
        self._replanned(t, cell, TargetKind.GLOBAL_REQUEST, goal, update)
        return update

    def _set_goal(self, kind: TargetKind, target: Cell, request: LocalRequest | None) -> None:
        if kind in (TargetKind.GLOBAL_REQUEST, TargetKind.LOCAL_REQUEST):
            self._goal = _Goal(target, kind, request)
        else:
            self._goal = None

    def _hover(self, cell: Cell) -> PlanUpdate:
        return PlanUpdate((cell,), self.env.cell_size, self.v_max, self._mode.kind.value)

    def _replanned(self, t: float, cell: Cell, kind: TargetKind, target: Cell, update: PlanUpdate) -> None:
        self._replans += 1
        self._call_event = self._emit(t, "replan", cell=list(cell), mode=update.mode, kind=kind.value,
                                      target=list(target), route_length=len(update.cells), h=update.h,
                                      v_max=update.v_max, latency_ms=None)

    def _timed(self, began: float) -> None:
        """Record the wall time of a call that returned a route, in the statistics and its replan event."""
        elapsed = self._clock() - began
        self._latencies.append(elapsed)
        if self._call_event is not None:
            self._call_event["latency_ms"] = elapsed * 1000.0

    def _take(self, t: float, transition: Transition) -> None:
        """Enter the transition's mode; log its live-lock episode, then its switch (modes.py, "Precedence")."""
        episode = transition.episode
        if episode is not None:
            self._emit(t, "livelock", reason=episode.reason.value, cell=list(episode.cell),
                       product_state=_state(episode.product_state), cost_to_go=episode.cost_to_go,
                       episode=len(self._watch.episodes))
        self._mode = transition.mode
        switch = transition.switch
        if switch is None:
            return
        if PlannerMode.GLOBAL_FALLBACK in (switch.previous, switch.mode):
            self._fallback_switches += 1
        self._emit(t, "mode_switch", previous=switch.previous.value, mode=switch.mode.value,
                   reason=switch.reason, cell=list(switch.cell))

    def _emit(self, t: float, event: str, **fields: Any) -> dict[str, Any]:
        entry = {"t": t, "event": event, **fields}
        self._events.append(entry)
        return entry
